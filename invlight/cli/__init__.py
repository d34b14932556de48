"""The ``invlight`` command line: a thin layer over the library.

Each command lives in its own module of this package and registers itself on :data:`app`.
Results go to files or stdout, progress to stderr; every :class:`~invlight.errors.InvlightError`
becomes one line on stderr and exit code 1 (see :func:`invlight.cli._common.run_command`).
"""

from __future__ import annotations

import importlib

from invlight.cli._common import app, main

__all__ = ["app", "main"]

# Each module adds its command(s) to `app` when imported. A module that does not exist yet
# (a command still being built) is skipped, so the CLI keeps working while it grows.
for _name in ("info", "prefilter", "render", "synth", "fit", "normals"):
    try:
        importlib.import_module(f"invlight.cli.{_name}")
    except ModuleNotFoundError as _error:
        if _error.name != f"invlight.cli.{_name}":
            raise
