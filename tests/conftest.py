"""Shared fixtures: the location of ../shared/data, skipping cleanly when it is absent; the
rule that every test reading it carries the ``shared_data`` marker; JAX's persistent compilation
cache for the whole run (this process, the xdist workers, and the subprocesses they start)."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# pytester runs planted test files against this conftest (tests/test_shared_data_marker.py).
pytest_plugins = ["pytester"]

REPOSITORY = Path(__file__).resolve().parents[1]
SHARED_DATA = REPOSITORY.parent / "shared" / "data"

#: Most of the suite's time is XLA compiling the fits' programs, and the same programs are compiled
#: by both xdist workers, by the CLI subprocesses, the notebook kernels, ... and by every run. The
#: run keeps them in one folder, JAX's persistent compilation cache: $INVLIGHT_COMPILATION_CACHE
#: when it names a folder (.ci/run gives CI's cache folder, kept between runs), else
#: $XDG_CACHE_HOME/invlight/tests-jax (~/.cache/...): not the command line's own folder
#: (~/.cache/invlight/jax), which the suite never writes. INVLIGHT_COMPILATION_CACHE=0 (or empty)
#: runs the suite without any cache. The cache changes no result: a loaded program is the program
#: XLA compiled for the same key (the module's text, the compile options, the devices, JAX's and
#: XLA's versions). tests/test_cli_startup.py's cache tests give their commands their own folders.
TEST_CACHE_VARIABLE = "INVLIGHT_COMPILATION_CACHE"


def suite_cache_folder(environ=os.environ) -> Path | None:
    """The suite's compilation cache folder (see above), or None when the run turns it off."""
    location = environ.get(TEST_CACHE_VARIABLE)
    if location is not None:
        return None if location.strip() in ("", "0") else Path(location).expanduser()
    return Path(environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "invlight" / "tests-jax"




def _use_compilation_cache() -> None:
    """Every program in the cache folder (no compile-time or size threshold, as the command line
    keeps them), for this process (jax.config) and, through the environment JAX and
    ``invlight``'s commands read, for every subprocess; or the cache off everywhere."""
    folder = suite_cache_folder()
    if folder is not None:
        try:
            folder.mkdir(mode=0o700, parents=True, exist_ok=True)  # JAX runs what it finds there
        except OSError:
            folder = None
    if folder is None:
        os.environ[TEST_CACHE_VARIABLE] = "0"
        return
    options = {"jax_compilation_cache_dir": str(folder), "jax_persistent_cache_min_compile_time_secs": 0.0,
               "jax_persistent_cache_min_entry_size_bytes": -1}
    os.environ[TEST_CACHE_VARIABLE] = str(folder)
    for name, value in options.items():
        os.environ[name.upper()] = str(value)
    import jax

    for name, value in options.items():
        jax.config.update(name, value)


_use_compilation_cache()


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
