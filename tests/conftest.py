"""Shared fixtures: the location of ../shared/data, skipping cleanly when it is absent; the
command line's compilation cache off unless the run names a folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]
SHARED_DATA = REPOSITORY.parent / "shared" / "data"

# The command line keeps JAX's compiled programs in the user's cache folder
# (~/.cache/invlight/jax) unless told otherwise; the suite's commands, in this process and in the
# subprocesses that inherit its environment, keep none there. A suite run with
# INVLIGHT_COMPILATION_CACHE set (a folder, e.g. CI's cache) uses that folder.
os.environ.setdefault("INVLIGHT_COMPILATION_CACHE", "0")


def shared_data_path() -> Path | None:
    """``../shared/data`` next to the repository (or $INVLIGHT_SHARED_DATA), if it exists."""
    override = os.environ.get("INVLIGHT_SHARED_DATA")
    path = Path(override) if override else SHARED_DATA
    return path if path.is_dir() else None


@pytest.fixture(scope="session")
def shared_data() -> Path:
    """Path of the shared HDR data; the test is skipped when it is not there."""
    path = shared_data_path()
    if path is None:
        pytest.skip("../shared/data is not present")
    return path


@pytest.fixture(scope="session")
def repository() -> Path:
    return REPOSITORY
