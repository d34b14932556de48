"""Griffe extensions of the API reference (mkdocs.yml, mkdocstrings ``extensions``).

- :class:`LazyExports`: the packages load their members on first use (PEP 562). Most list them
  in an ``__init__.pyi`` stub that ``lazy_loader.attach_stub`` reads at run time; griffe merges
  the stub's imports as aliases, but ``__all__`` is computed at run time, so it would count none
  of them public: this makes the stub's names the module's exports. ``invlight.fit`` still has
  a module dict ``_LAZY = {"name": "submodule", ...}``; this adds each of its names as an alias
  of the object it is loaded from, as an import would have.
- :class:`SphinxRoles`: the docstrings name other objects with Sphinx roles
  (``:func:`write_exr```), which Markdown would show as the literal ``:func:``; this keeps the
  name as inline code.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import griffe

_ROLE = re.compile(r":(?:func|class|mod|attr|data|meth|obj):`(~?)([^`]+)`")


def _name(match: re.Match) -> str:
    """The role's target as inline code; ``~a.b.c`` shows ``c``, as in Sphinx."""
    tilde, target = match.groups()
    return f"`{target.rsplit('.', 1)[-1] if tilde else target}`"


def stub_exports(stub: Path) -> dict:
    """Name → submodule of every ``from .submodule import name`` of a package's stub (what
    ``lazy_loader.attach_stub`` reads)."""
    names = {}
    for node in ast.parse(stub.read_text(encoding="utf-8")).body:
        if isinstance(node, ast.ImportFrom) and node.level == 1:
            names.update({alias.name: node.module for alias in node.names})
    return names


class LazyExports(griffe.Extension):
    def on_module_members(self, *, mod: griffe.Module, **kwargs) -> None:
        path = mod.filepath if isinstance(mod.filepath, Path) else None
        stub = path.with_suffix(".pyi") if path is not None and path.name == "__init__.py" else None
        if stub is not None and stub.exists():
            exports = stub_exports(stub)
            for name, submodule in exports.items():
                if submodule is not None and name not in mod.members:  # None: a submodule itself
                    mod.set_member(name, griffe.Alias(name, f"{mod.path}.{submodule}.{name}", parent=mod))
            mod.exports = list(exports)
            return
        lazy = mod.members.get("_LAZY")
        if lazy is None or not isinstance(lazy, griffe.Attribute) or lazy.value is None:
            return
        for name, submodule in ast.literal_eval(str(lazy.value)).items():
            if name not in mod.members:
                mod.set_member(name, griffe.Alias(name, f"{mod.path}.{submodule}.{name}", parent=mod))


class SphinxRoles(griffe.Extension):
    def on_instance(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = _ROLE.sub(_name, obj.docstring.value)
