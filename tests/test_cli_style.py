"""One command-line style: plain help, usage lines, one-line usage errors with exit 2."""

from __future__ import annotations

import subprocess
import sys

import pytest
from typer.testing import CliRunner

from invlight.cli import app

runner = CliRunner()

COMMANDS = ("fit", "info", "normals", "prefilter", "render", "synth")


@pytest.mark.parametrize("arguments, option", [
    (["fit", "a", "b", "-o", "x.json", "--clip", "abc"], "--clip"),
    (["prefilter", "map.exr", "--order", "two"], "--order"),
    (["render", "light.json", "-o", "x.png", "--no-such-option"], "--no-such-option"),
])
def test_usage_errors_are_one_line_exit_two(arguments, option):
    result = runner.invoke(app, arguments)
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("invlight: error: ") and option in lines[0]
    assert f"invlight {arguments[0]} --help" in lines[0]
    assert not any(box in result.output for box in "╭╰│─")


def test_missing_argument_and_unknown_command_through_the_console_script():
    missing = subprocess.run([sys.executable, "-m", "invlight", "render", "-o", "x.png"],
                             capture_output=True, text=True, check=False)
    assert missing.returncode == 2
    assert missing.stderr.splitlines() == [
        "invlight: error: Missing argument 'LIGHTING'. (see 'invlight render --help')"]
    unknown = subprocess.run([sys.executable, "-m", "invlight", "no-such-command"],
                             capture_output=True, text=True, check=False)
    assert unknown.returncode == 2
    assert unknown.stderr.startswith("invlight: error: No such command 'no-such-command'")
    assert len(unknown.stderr.splitlines()) == 1


def test_no_arguments_prints_the_help_and_exits_zero():
    result = runner.invoke(app, [])
    assert result.exit_code == 0
    assert result.stdout.startswith("Usage: invlight [OPTIONS] COMMAND [ARGS]...")


@pytest.mark.parametrize("command", COMMANDS)
def test_help_is_plain_and_flags_take_no_value(command):
    result = runner.invoke(app, [command, "--help"], terminal_width=100)
    assert result.exit_code == 0
    text = result.stdout
    assert not any(box in text for box in "╭╰│"), "help is plain text, no panels"
    assert "<bool>" not in text and "list[" not in text, text
    usage = text.splitlines()[0]
    assert usage.startswith(f"Usage: invlight {command} [OPTIONS]")
    assert "{" not in usage and "]..." not in usage, usage
    assert "--help" in text and "Show this message and exit." in text


def test_usage_lines_read_as_written():
    def usage(command):
        return runner.invoke(app, [command, "--help"]).stdout.splitlines()[0]

    assert usage("fit") == "Usage: invlight fit [OPTIONS] IMAGES... [NORMALS]"
    assert usage("render") == "Usage: invlight render [OPTIONS] LIGHTING"
    assert usage("prefilter") == "Usage: invlight prefilter [OPTIONS] ENVMAP"
    fit_help = runner.invoke(app, ["fit", "--help"], terminal_width=100).stdout
    assert "  --nonnegative  " in fit_help and "  --clip <float>  " in fit_help
