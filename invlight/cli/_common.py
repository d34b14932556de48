"""Shared pieces of the command line: the typer app, --version, and clean error exits."""

from __future__ import annotations

import contextlib
import functools
import os
import sys
from pathlib import Path
from typing import Callable, Optional

import typer
import typer.core

import invlight as il
from invlight import __version__
from invlight.errors import InvlightError

try:  # typer >= 0.22 carries its own copy of click
    from typer._click.exceptions import ClickException, NoArgsIsHelpError
    from typer._click.globals import get_current_context
except ImportError:  # pragma: no cover - older typer, on the click package
    from click import get_current_context
    from click.exceptions import ClickException, NoArgsIsHelpError

#: Exit codes of the command line (README "Exit codes").
EXIT_OK, EXIT_ERROR, EXIT_USAGE, EXIT_INTERRUPTED = 0, 1, 2, 130


def usage_name(parameter) -> str:
    """How the usage line and the help name a positional argument: its metavar as written
    (``IMAGES... [NORMALS]``), else NAME, [NAME] when optional, NAME... when it repeats."""
    if parameter.metavar is not None:
        return parameter.metavar
    name = parameter.name.upper()
    name = name if parameter.required else f"[{name}]"
    return name + ("..." if parameter.nargs != 1 else "")


class Command(typer.core.TyperCommand):
    """A command whose help reads as plain text in the usual Unix style.

    typer's own layout writes required arguments as ``{NAME}...``, repeats a metavar's ``...``
    and shows every option's Python type, flags included (``--nonnegative <bool>``); here the
    usage line and the argument list use :func:`usage_name`, options keep typer's value
    placeholders (``--clip <float>``) and flags show none (typer already omits them in plain
    mode, which the app uses: ``rich_markup_mode=None``).
    """

    def collect_usage_pieces(self, ctx) -> list[str]:
        pieces = [self.options_metavar] if self.options_metavar else []
        for parameter in self.get_params(ctx):
            if parameter.param_type_name == "argument":
                pieces.append(usage_name(parameter))
            else:
                pieces.extend(parameter.get_usage_pieces(ctx))
        return pieces

    def format_options(self, ctx, formatter) -> None:
        arguments, options = [], []
        for parameter in self.get_params(ctx):
            record = parameter.get_help_record(ctx)
            if record is None:
                continue
            if parameter.param_type_name == "argument":
                # The name as the usage line writes it, without typer's "<list[Path]>".
                arguments.append((usage_name(parameter), record[1]))
            else:
                options.append(record)
        for title, records in (("Arguments", arguments), ("Options", options)):
            if records:
                with formatter.section(title):
                    formatter.write_dl(records)


class Group(typer.core.TyperGroup):
    """The ``invlight`` group: usage errors as one line ``invlight: error: ...``, exit 2.

    typer prints a parse error (``--clip abc``, a missing argument, an unknown option) as a
    usage block and a boxed panel; here it is one line on stderr, as for every other error,
    with a pointer to the command's ``--help``. ``invlight`` alone still prints the help.
    (Also the class of ``invlight batch``, whose :meth:`main` is never called: a subgroup runs
    inside the root's.)
    """

    def get_help_option(self, ctx):
        # The group's --help is a flag whose value is None when it is not given; typer checks any
        # value but a bool through a pydantic model, and importing pydantic would cost every
        # `invlight COMMAND --help` 0.2-0.5 s. False is what an absent flag means.
        option = super().get_help_option(ctx)
        if option is not None and option.default is None:
            option.default = False
        return option

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        try:
            result = super().main(args=args, prog_name=prog_name, complete_var=complete_var,
                                  standalone_mode=False, **extra)
        except NoArgsIsHelpError as error:
            typer.echo(error.ctx.get_help() if error.ctx is not None else str(error))
            result = EXIT_OK
        except ClickException as error:
            command = error.ctx.command_path if getattr(error, "ctx", None) is not None else "invlight"
            message = " ".join(error.format_message().split())
            parameter = getattr(error, "param", None)
            if parameter is not None and parameter.param_type_name == "argument":
                # Name the argument as the usage line does (LIGHTING, not 'lighting').
                message = message.replace(f"'{parameter.name}'", f"'{usage_name(parameter)}'")
            hint = f" (see '{command} --help')" if getattr(error, "ctx", None) is not None else ""
            typer.echo(f"invlight: error: {message}{hint}", err=True)
            result = error.exit_code
        except typer.Abort:
            typer.echo("invlight: error: aborted", err=True)
            result = EXIT_ERROR
        if not standalone_mode:
            return result
        sys.exit(result if isinstance(result, int) else EXIT_OK)


class Typer(typer.Typer):
    """The app: every command is a :class:`Command` unless it names another class."""

    def command(self, *args, cls=None, **kwargs):
        return super().command(*args, cls=cls or Command, **kwargs)


app = Typer(
    name="invlight",
    help="Spherical-harmonic irradiance: prefilter environment maps, render, and recover "
    "lighting from images of Lambertian objects (Ramamoorthi & Hanrahan 2001).",
    cls=Group,
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,
)

# Progress bars and messages go to stderr, results to stdout or files: rich Consoles, made on
# first use (importing rich costs `invlight COMMAND --help` a third of its time).
@functools.cache
def stderr():
    """The rich ``Console`` of stderr: progress bars and messages."""
    from rich.console import Console

    return Console(stderr=True)


@functools.cache
def stdout():
    """The rich ``Console`` of stdout: results printed rather than written to a file."""
    from rich.console import Console

    return Console()


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"invlight {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    # A plain bool flag (not Optional[bool] = None): typer checks any other value through a
    # pydantic model, and importing pydantic would cost every `invlight COMMAND --help` 0.2-0.5 s.
    version: bool = typer.Option(
        False,
        "--version",
        callback=_version_callback,
        is_eager=True,
        help="Print the version and exit.",
    ),
) -> None:
    """invlight command line."""


class UsageError(InvlightError):
    """A value the option does not take (``--robust hubber``, ``--frame up``, ``--clip -1``): like a
    value that does not parse (``--clip abc``, typer's own check), exit code 2 (:data:`EXIT_USAGE`)."""


@contextlib.contextmanager
def option_values():
    """Checks of option values inside this block fail as :class:`UsageError` (exit 2)."""
    try:
        yield
    except UsageError:
        raise
    except InvlightError as error:
        raise UsageError(str(error)) from None


def _help_hint() -> str:
    context = get_current_context(silent=True)
    return f" (see '{context.command_path} --help')" if context is not None else ""


def fail(message: str, code: int = 1) -> None:
    """Print one line ``invlight: error: <message>`` to stderr and exit with ``code``."""
    message = " ".join(str(message).split())  # one line, whatever the exception held
    typer.echo(f"invlight: error: {message}", err=True)
    raise typer.Exit(code)


#: The one line of a command that ran out of memory.
OUT_OF_MEMORY = ("out of memory: the inputs do not fit in this machine's memory (invlight fit --stream reads "
                 "one image at a time; invlight batch fit splits the work into items)")


#: The environment variable that moves the command line's JAX compilation cache (a folder) or,
#: as ``0`` (or empty), turns it off.
COMPILATION_CACHE_VARIABLE = "INVLIGHT_COMPILATION_CACHE"


def compilation_cache_folder(environ=os.environ) -> Optional[Path]:
    """Where the command line keeps JAX's compiled programs, or None when the cache is off.

    ``$INVLIGHT_COMPILATION_CACHE`` when it names a folder; off when it is ``0`` or empty;
    otherwise the user's cache folder, ``$XDG_CACHE_HOME/invlight/jax`` (``~/.cache/invlight/jax``
    when XDG_CACHE_HOME is unset or empty, as the XDG base-directory specification says).
    """
    location = environ.get(COMPILATION_CACHE_VARIABLE)
    if location is not None:
        return None if location.strip() in ("", "0") else Path(location).expanduser()
    base = environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "invlight" / "jax"


#: JAX's options that :func:`enable_compilation_cache` sets: the folder (filled in), and every
#: program kept (compile time 0 s, no size threshold): the command line's programs are few and small.
CACHE_OPTIONS = {"jax_compilation_cache_dir": None, "jax_persistent_cache_min_compile_time_secs": 0.0,
                 "jax_persistent_cache_min_entry_size_bytes": -1}


def enable_compilation_cache() -> Optional[Path]:
    """Turn on JAX's persistent compilation cache in :func:`compilation_cache_folder`; that folder.

    Compiling is most of a cold command (a directional fit compiles for seconds); with the cache
    a second run of the same command loads the programs instead. Once JAX is imported the
    options are set with ``jax.config.update``; before, as the environment variables JAX reads
    them from when it is imported (``JAX_COMPILATION_CACHE_DIR``, ...), so that a command that
    fails on its arguments does not import JAX first, and the worker processes of ``invlight
    batch`` inherit the cache. A cache JAX was already given (``JAX_COMPILATION_CACHE_DIR``,
    ``jax.config``) is left alone and returned, and a folder that cannot be created means no
    cache, not an error. The folder is made accessible to its owner only: JAX runs what it
    finds there (its documentation: the cache is trusted).
    """
    jax = sys.modules.get("jax")
    given = jax.config.jax_compilation_cache_dir if jax is not None else os.environ.get("JAX_COMPILATION_CACHE_DIR")
    if given:
        return Path(given)
    folder = compilation_cache_folder()
    if folder is None:
        return None
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
    except OSError:
        return None
    options = dict(CACHE_OPTIONS, jax_compilation_cache_dir=str(folder))
    for name, value in options.items():
        if jax is not None:
            jax.config.update(name, value)
        else:
            os.environ[name.upper()] = str(value)
    return folder


def run_command(function: Callable) -> Callable:
    """Decorate a command so that bad input ends in one line and a non-zero exit.

    The command runs with JAX's persistent compilation cache on (:func:`enable_compilation_cache`)
    and, in the same folder unless ``$INVLIGHT_COMPILATION_CACHE`` turns the cache off, the
    directional fit's lowered programs kept (``invlight.fit.programs.program_cache``);
    ``--help`` and usage errors end before it, so they import no JAX.

    :class:`InvlightError` (bad input, failed fit) and the OS errors of reading/writing files
    are turned into one line on stderr, exit code 1, never a traceback (a :class:`UsageError`, a
    value an option does not take: exit code 2, as typer's own parse errors); so is running out of
    memory (numpy's MemoryError, XLA's RESOURCE_EXHAUSTED). Other exceptions are bugs and keep
    their traceback.
    """

    @functools.wraps(function)
    def wrapper(*args, **kwargs):
        try:
            folder = enable_compilation_cache()
            # The directional fit's traced program kept beside the compiled ones (off with them).
            with il.fit.program_cache(folder if compilation_cache_folder() is not None else None):
                return function(*args, **kwargs)
        except UsageError as error:
            fail(f"{error}{_help_hint()}", code=EXIT_USAGE)
        except InvlightError as error:
            fail(str(error))
        except FileNotFoundError as error:
            fail(f"{error.filename}: no such file")
        except IsADirectoryError as error:
            fail(f"{error.filename}: is a directory")
        except PermissionError as error:
            fail(f"{error.filename}: permission denied")
        except KeyboardInterrupt:
            fail("interrupted", code=130)
        except MemoryError:
            fail(OUT_OF_MEMORY)
        except Exception as error:
            # XLA's allocation failure (jax.errors.JaxRuntimeError, RESOURCE_EXHAUSTED): matched by
            # name, so that the CLI's start does not import JAX. Other exceptions are bugs.
            if type(error).__name__ == "JaxRuntimeError" and "RESOURCE_EXHAUSTED" in str(error):
                fail(f"{OUT_OF_MEMORY} ({str(error).split(':', 1)[-1].strip().splitlines()[0]})")
            raise

    return wrapper


def main() -> None:
    """Console-script entry point.

    The process ends with ``os._exit`` once the command has finished and its output is flushed:
    tearing down the interpreter with JAX, XLA, OpenCV and OpenEXR loaded takes a large part of
    a second, and every file the commands write is complete (closed, renamed) by then.
    """
    import os

    try:
        app(prog_name="invlight")
        code = 0
    except SystemExit as exit_:
        if exit_.code is None or isinstance(exit_.code, int):
            code = exit_.code or 0
        else:  # sys.exit("message"): print it, as the interpreter would
            print(exit_.code, file=sys.stderr)
            code = 1
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
