"""The ``invlight`` command line: a thin layer over the library.

Each command lives in its own module of this package and registers itself on :data:`app`.
Results go to files or stdout, progress to stderr; every :class:`~invlight.errors.InvlightError`
becomes one line on stderr and exit code 1 (see :func:`invlight.cli._common.run_command`).
"""

from __future__ import annotations

import importlib

from invlight.cli._common import app, main

__all__ = ["app", "main"]

# Each module adds its command to `app` when imported.
for _name in ("info", "prefilter", "render", "synth", "fit", "normals", "interop", "view", "batch"):
    importlib.import_module(f"invlight.cli.{_name}")
