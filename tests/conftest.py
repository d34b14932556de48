"""Shared fixtures: the location of ../shared/data, skipping cleanly when it is absent; the
rule that every test reading it carries the ``shared_data`` marker; the command line's
compilation cache off unless the run names a folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# pytester runs planted test files against this conftest (tests/test_shared_data_marker.py).
pytest_plugins = ["pytester"]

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
def shared_data_if_present() -> Path | None:
    """Path of the shared data, or None when it is not there: for work that adds the shared
    files when they are present (the fuzz corpus). Every other test takes ``shared_data``.
    Tests are given the shared data by this fixture alone (directly, or through ``shared_data``):
    a test that takes it without the ``shared_data`` marker fails (:func:`pytest_runtest_setup`),
    and tests/test_shared_data_marker.py keeps tests from building the path themselves."""
    return shared_data_path()


@pytest.fixture(scope="session")
def shared_data(shared_data_if_present) -> Path:
    """Path of the shared HDR data; the test is skipped when it is not there."""
    if shared_data_if_present is None:
        pytest.skip("../shared/data is not present")
    return shared_data_if_present


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item):
    """A test whose fixtures (its own or theirs, at any depth) include the shared data fails
    unless it carries ``@pytest.mark.shared_data`` (on it, its class or its module), before any
    fixture runs: so also where the data is absent and the test would have been skipped."""
    if "shared_data_if_present" in getattr(item, "fixturenames", ()) and item.get_closest_marker("shared_data") is None:
        pytest.fail(f"{item.nodeid} reads ../shared/data (through the shared_data fixtures) but has no "
                    "@pytest.mark.shared_data marker", pytrace=False)


@pytest.fixture(scope="session")
def repository() -> Path:
    return REPOSITORY
