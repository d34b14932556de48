"""Shared fixtures: the location of ../shared/data, skipping cleanly when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]
SHARED_DATA = REPOSITORY.parent / "shared" / "data"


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
