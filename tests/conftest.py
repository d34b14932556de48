"""Shared fixtures: the location of ../shared/data, skipping cleanly when it is absent."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]
SHARED_DATA = REPOSITORY.parent / "shared" / "data"


#: Compile time (s) from which a program goes in the test run's JAX compilation cache.
CACHE_MIN_COMPILE_SECONDS = "0.2"


def pytest_configure(config):
    """One JAX persistent compilation cache per test run, in a fresh temporary folder, shared
    by the run's xdist workers and the processes they start (CLI subprocesses, notebook
    kernels): a program one of them compiled (a robust fit at a test's shape compiles for 8 s)
    the others load. Set in the environment before any test imports JAX, in the controller,
    whose workers inherit it; JAX_COMPILATION_CACHE_DIR of the caller's own is kept. Loads are
    counted as compilations by the batch records' listener (the same JAX event), so the tests'
    compile counts do not change."""
    if os.environ.get("PYTEST_XDIST_WORKER") is not None or "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return
    folder = tempfile.mkdtemp(prefix="invlight-test-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = folder
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", CACHE_MIN_COMPILE_SECONDS)
    config.stash[_CACHE] = folder


def pytest_unconfigure(config):
    folder = config.stash.get(_CACHE, None)
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)


_CACHE = pytest.StashKey[str]()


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
