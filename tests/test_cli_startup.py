"""The command line's start-up and its JAX compilation cache.

- ``import invlight.cli`` and every ``invlight COMMAND --help`` import no heavy library (JAX,
  SciPy, trimesh, Dask, matplotlib, ...): the help is built from plain-Python vocabularies
  (:mod:`invlight.vocabulary`, :mod:`invlight.fit`'s) and the library loads when a command runs.
  Each check runs in a fresh interpreter, where nothing was imported before.
- Every command's help still lists every option (the lazy start-up changes no help text).
- The vocabularies the help is built from are the library's own.
- ``invlight`` keeps JAX's compiled programs in a cache folder that a second run reads
  (``INVLIGHT_COMPILATION_CACHE``, else ``$XDG_CACHE_HOME/invlight/jax``); ``0`` turns it off.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]
BUNDLED_MAP = REPOSITORY / "invlight" / "data" / "venice_sunset_128x64.exr"

#: Libraries that `invlight --help` must not import: the issue's list, the fit's solver stack,
#: the codecs, and pydantic (typer validates option values through it; the help needs none).
HEAVY = ("jax", "jaxlib", "scipy", "trimesh", "dask", "distributed", "matplotlib", "equinox", "lineax",
         "optimistix", "cv2", "OpenEXR", "PIL", "skimage", "pyarrow", "pydantic")


def _python(code: str, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPOSITORY,
                          env=env, timeout=300)


def _heavy_after(code: str) -> list[str]:
    """The :data:`HEAVY` modules a fresh interpreter holds after running ``code``."""
    probe = code + f"\nimport json, sys\nprint(json.dumps(sorted(m for m in {HEAVY!r} if m in sys.modules)))"
    done = _python(probe)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def _commands():
    """(words, click command) of every command and group of the app, the root first."""
    import typer.main

    from invlight.cli import app

    def walk(words, command):
        yield words, command
        for name, sub in sorted(getattr(command, "commands", {}).items()):
            yield from walk(words + [name], sub)

    yield from walk([], typer.main.get_command(app))


COMMANDS = [words for words, _ in _commands()]


def test_importing_the_cli_imports_no_heavy_library():
    assert _heavy_after("import invlight.cli") == []


@pytest.mark.parametrize("words", COMMANDS, ids=lambda words: " ".join(["invlight", *words, "--help"]))
def test_help_imports_no_heavy_library(words):
    """``invlight [COMMAND] --help`` as the console script runs it (the app, prog name invlight)."""
    code = ("from invlight.cli import app\n"
            f"try:\n    app({[*words, '--help']!r}, prog_name='invlight')\nexcept SystemExit:\n    pass")
    assert _heavy_after(code) == []


@pytest.mark.parametrize("words", COMMANDS, ids=lambda words: " ".join(["invlight", *words]))
def test_help_lists_every_option(words):
    """Each option of the command (every spelling: --output and -o, --resume and --no-resume)
    and each argument appears in its --help."""
    from typer.testing import CliRunner

    from invlight.cli import app
    from invlight.cli import usage_name

    command = next(c for w, c in _commands() if w == words)
    result = CliRunner().invoke(app, [*words, "--help"], prog_name="invlight")
    assert result.exit_code == 0, result.output
    missing = []
    for parameter in command.params:
        if parameter.param_type_name == "option":
            missing += [name for name in [*parameter.opts, *parameter.secondary_opts] if name not in result.output]
        elif usage_name(parameter) not in result.output and not re.search(rf"\b{parameter.name}\b", result.output):
            missing.append(parameter.name)  # named as invlight's usage line does, or as typer's (batch)
    missing += [name for name in getattr(command, "commands", {}) if name not in result.output]
    assert missing == []
    assert "--help" in result.output


def test_the_function_irradiance_is_not_shadowed_by_its_module():
    """``invlight.irradiance`` is the function (eq 7), also after ``invlight.irradiance`` the
    module was imported by something else: the lazy attributes must not let the module win."""
    done = _python("import invlight, invlight.irradiance, invlight.io\n"
                   "print(callable(invlight.irradiance), invlight.irradiance.__module__)")
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["True", "invlight.irradiance"]


def test_the_vocabularies_are_the_library_ones():
    import invlight as il
    from invlight import vocabulary
    from invlight.batch import CAPTURE_OPTIONS, FIT_OPTIONS

    assert il.envmap.FORMATS is vocabulary.ENVMAP_FORMATS
    assert tuple(il.frames.FRAMES) == vocabulary.FRAME_NAMES
    assert il.interop.TARGETS is vocabulary.TARGETS
    assert vocabulary.IMPORT_SOURCES == tuple(n for n, t in il.interop.TARGETS.items() if t.importable)
    assert il.geometry.PRIMITIVES is vocabulary.PRIMITIVES
    assert il.io.COLORSPACES is vocabulary.COLORSPACES
    assert il.synth.RECIPES is vocabulary.RECIPES
    # The manifest's parsers, by column, against the names `invlight batch fit --help` lists.
    assert tuple(FIT_OPTIONS) == vocabulary.BATCH_FIT_COLUMNS
    assert tuple(CAPTURE_OPTIONS) == vocabulary.BATCH_CAPTURE_COLUMNS
    # Every suffix write_image is said to write, it writes.
    for suffix in vocabulary.IMAGE_WRITE_SUFFIXES:
        assert il.io._images._WRITERS[suffix].__name__ == f"write_{suffix[1:]}"


# --- the compilation cache ---------------------------------------------------------------------------


def test_the_cache_folder_follows_the_environment(tmp_path):
    from invlight.cli import compilation_cache_folder

    home = Path.home()
    assert compilation_cache_folder({}) == home / ".cache" / "invlight" / "jax"
    assert compilation_cache_folder({"XDG_CACHE_HOME": ""}) == home / ".cache" / "invlight" / "jax"
    assert compilation_cache_folder({"XDG_CACHE_HOME": str(tmp_path)}) == tmp_path / "invlight" / "jax"
    mine = tmp_path / "mine"
    assert compilation_cache_folder({"INVLIGHT_COMPILATION_CACHE": str(mine), "XDG_CACHE_HOME": "/x"}) == mine
    for off in ("0", "", " "):
        assert compilation_cache_folder({"INVLIGHT_COMPILATION_CACHE": off}) is None


def test_with_jax_imported_the_options_go_to_jax_config(tmp_path, monkeypatch):
    """In a process that has imported JAX (a notebook, these tests) the cache is JAX's config, and
    the environment is left alone; without JAX the subprocess tests below see the other path."""
    import jax

    from invlight.cli import CACHE_OPTIONS, enable_compilation_cache

    saved = {name: getattr(jax.config, name) for name in CACHE_OPTIONS}
    monkeypatch.setenv("INVLIGHT_COMPILATION_CACHE", str(tmp_path / "cache"))
    for name in CACHE_OPTIONS:  # the suite's own cache, for its subprocesses (tests/conftest.py)
        monkeypatch.delenv(name.upper(), raising=False)
    try:
        # The suite's own cache (tests/conftest.py) is a cache JAX was already given, which
        # enable_compilation_cache leaves alone: JAX's defaults instead until `finally` (nothing
        # compiles in between, and JAX opens its cache folder once, at the process's first compile).
        for name, default in {"jax_compilation_cache_dir": None, "jax_persistent_cache_min_compile_time_secs": 1.0,
                              "jax_persistent_cache_min_entry_size_bytes": 0}.items():
            jax.config.update(name, default)
        assert enable_compilation_cache() == tmp_path / "cache"
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "cache")
        assert jax.config.jax_persistent_cache_min_compile_time_secs == 0
        assert jax.config.jax_persistent_cache_min_entry_size_bytes == -1
        assert not [name for name in os.environ if name.startswith("JAX_PERSISTENT_CACHE")]
    finally:
        for name, value in saved.items():
            jax.config.update(name, value)


def _prefilter(tmp_path: Path, **variables) -> subprocess.CompletedProcess:
    """``invlight prefilter`` of the bundled map in a fresh process, JAX logging its compiles and
    persistent-cache hits; ``variables`` set (or, None, unset) environment variables."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_COMPILATION_CACHE", "JAX_PERSISTENT_CACHE"))}
    env.update(PYTHONPATH=str(REPOSITORY), JAX_LOG_COMPILES="1")
    for name, value in variables.items():
        env.pop(name, None) if value is None else env.__setitem__(name, value)
    done = subprocess.run([sys.executable, "-m", "invlight", "prefilter", str(BUNDLED_MAP), "-o",
                           str(tmp_path / "c.json")], capture_output=True, text=True, env=env, timeout=600,
                          cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    return done


HIT = "Persistent compilation cache hit"


@pytest.mark.slow  # three CLI runs, each importing JAX
def test_a_second_run_loads_what_the_first_compiled(tmp_path):
    """The first run fills the folder; the second compiles nothing new and reads every program
    from it (JAX logs a cache hit per program). The default folder is $XDG_CACHE_HOME's."""
    xdg = tmp_path / "xdg"
    folder = xdg / "invlight" / "jax"
    first = _prefilter(tmp_path, INVLIGHT_COMPILATION_CACHE=None, XDG_CACHE_HOME=str(xdg))
    written = sorted(p.name for p in folder.iterdir())
    assert written, "the first run wrote no compiled program"
    assert HIT not in first.stderr
    assert oct(folder.stat().st_mode & 0o777) == oct(0o700)  # JAX runs what it finds there
    second = _prefilter(tmp_path, INVLIGHT_COMPILATION_CACHE=str(folder))
    assert sorted(p.name for p in folder.iterdir()) == written
    assert second.stderr.count(HIT) == len(written)


@pytest.mark.slow  # a CLI run importing JAX
def test_zero_turns_the_cache_off(tmp_path):
    """Nothing is written but the coefficient file: not in the default folder, nor in a folder
    called 0 (the run's working folder is ``tmp_path``)."""
    xdg = tmp_path / "xdg"
    done = _prefilter(tmp_path, INVLIGHT_COMPILATION_CACHE="0", XDG_CACHE_HOME=str(xdg))
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["c.json"]
    assert HIT not in done.stderr
    assert json.loads((tmp_path / "c.json").read_text())["coefficients"]


def test_a_command_that_fails_on_its_arguments_imports_no_jax(tmp_path):
    """The cache is switched on through JAX's environment variables until JAX is imported: an
    error in the arguments is reported without paying for JAX."""
    code = ("import sys\nfrom invlight.cli import app\n"
            f"try:\n    app(['fit', 'a.png', 'n.npy', '-o', {str(tmp_path / 'c.json')!r}, '--robust', 'l1'],"
            " prog_name='invlight')\n"
            "except SystemExit as exit_:\n    print(exit_.code, 'jax' in sys.modules)")
    env = dict(os.environ, INVLIGHT_COMPILATION_CACHE=str(tmp_path / "cache"))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    done = _python(code, env=env)
    assert done.stdout.split()[-2:] == ["2", "False"], done.stdout + done.stderr  # a value --robust does not take
    assert "invlight: error: --robust must be one of" in done.stderr
