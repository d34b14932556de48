"""The ``invlight`` command line: a thin layer over the library.

Each command lives in its own module of this package and registers itself on :data:`app`.
Results go to files or stdout, progress to stderr; every :class:`~invlight.errors.InvlightError`
becomes one line on stderr and exit code 1 (see :func:`run_command`). The public names are
listed once, in ``__init__.pyi``.
"""

import importlib as _importlib

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)

# Each module adds its command to `app` when imported.
for _name in ("info", "prefilter", "render", "synth", "fit", "normals", "interop", "view", "batch", "refine"):
    _importlib.import_module(f"invlight.cli.{_name}")
