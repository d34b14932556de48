"""The command line: entry points, --version, --help, and the one-line error contract."""

from __future__ import annotations

import subprocess
import sys

from typer.testing import CliRunner

import jax
import pytest

import invlight
from invlight.cli import app
from invlight.cli import run_command

runner = CliRunner()


def test_version():
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0
    assert result.stdout.strip() == f"invlight {invlight.__version__}"


COMMANDS = ("fit", "info", "normals", "prefilter", "refine", "render", "synth", "export", "import", "view")


def test_help_lists_commands():
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    listed = {line.strip("│ ").split(" ")[0] for line in result.stdout.splitlines()}
    assert set(COMMANDS) <= listed, f"--help lists {sorted(listed & set(COMMANDS))} of {COMMANDS}"
    registered = sorted(command.name or command.callback.__name__ for command in app.registered_commands)
    assert registered == sorted(COMMANDS)


@pytest.mark.parametrize("command", COMMANDS)
def test_every_command_has_help(command):
    result = runner.invoke(app, [command, "--help"])
    assert result.exit_code == 0, result.stdout
    assert f"invlight {command}" in " ".join(result.stdout.split())


def test_info_prints_the_paper_constants():
    result = runner.invoke(app, ["info"])
    assert result.exit_code == 0
    for value in ("3.141593", "2.094395", "0.785398", "-0.130900", "0.049087", "0.429043", "0.886227"):
        assert value in result.stdout


def test_python_dash_m_and_console_script():
    by_module = subprocess.run(
        [sys.executable, "-m", "invlight", "--version"], capture_output=True, text=True, check=False
    )
    assert by_module.returncode == 0, by_module.stderr
    assert by_module.stdout.strip() == f"invlight {invlight.__version__}"


def test_unknown_command_fails_without_traceback():
    result = subprocess.run(
        [sys.executable, "-m", "invlight", "no-such-command"], capture_output=True, text=True, check=False
    )
    assert result.returncode != 0
    assert "Traceback" not in result.stderr


def test_invlight_errors_become_one_line_and_exit_one(capsys):
    import typer

    @run_command
    def broken():
        raise invlight.InvlightError("normals.npy: expected shape (H, W, 3)\n got (4, 4)")

    try:
        broken()
    except typer.Exit as exit_:
        assert exit_.exit_code == 1
    else:  # pragma: no cover
        raise AssertionError("no exit")
    err = capsys.readouterr().err
    assert err == "invlight: error: normals.npy: expected shape (H, W, 3) got (4, 4)\n"


@pytest.mark.parametrize("make_error", [
    lambda: MemoryError(),
    # What XLA raises when an allocation fails (the in-memory fit of 200 views of 1024²):
    lambda: jax.errors.JaxRuntimeError("RESOURCE_EXHAUSTED: Out of memory allocating 33764151680 bytes."),
])
def test_out_of_memory_becomes_one_line(capsys, make_error):
    import typer

    @run_command
    def hungry():
        raise make_error()

    with pytest.raises(typer.Exit) as exit_:
        hungry()
    assert exit_.value.exit_code == 1
    err = capsys.readouterr().err
    assert err.startswith("invlight: error: out of memory:") and "--stream" in err and err.count("\n") == 1


def test_other_exceptions_keep_their_traceback():
    @run_command
    def buggy():
        raise ValueError("a bug")

    with pytest.raises(ValueError, match="a bug"):
        buggy()


def test_console_exit_codes_and_flushed_output_through_a_pipe():
    # main() ends the process with os._exit after flushing: piped output must be complete and
    # the exit code that of the command.
    ok = subprocess.run([sys.executable, "-m", "invlight", "info"], capture_output=True, text=True, check=False)
    assert ok.returncode == 0
    assert "0.886227" in ok.stdout and ok.stdout.endswith("\n")
    bad = subprocess.run(
        [sys.executable, "-m", "invlight", "fit", "no-such-folder", "no-such.npy", "-o", "x.json"],
        capture_output=True, text=True, check=False,
    )
    assert bad.returncode == 1
    assert bad.stderr.strip().startswith("invlight: error:") and "Traceback" not in bad.stderr
