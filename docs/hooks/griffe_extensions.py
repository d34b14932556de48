"""Griffe extensions of the API reference (mkdocs.yml, mkdocstrings ``extensions``).

- :class:`LazyExports`: ``invlight`` and ``invlight.fit`` load their heavier members on first
  use (PEP 562): a module dict ``_LAZY = {"name": "submodule", ...}`` and a ``__getattr__`` that
  imports them. Static analysis sees no such member, so the reference would leave out
  ``fit_lighting``; this adds each one as an alias of the object it is loaded from, as an import
  would have.
- :class:`SphinxRoles`: the docstrings name other objects with Sphinx roles
  (``:func:`write_exr```), which Markdown would show as the literal ``:func:``; this keeps the
  name as inline code.
"""

from __future__ import annotations

import ast
import re

import griffe

_ROLE = re.compile(r":(?:func|class|mod|attr|data|meth|obj):`(~?)([^`]+)`")


def _name(match: re.Match) -> str:
    """The role's target as inline code; ``~a.b.c`` shows ``c``, as in Sphinx."""
    tilde, target = match.groups()
    return f"`{target.rsplit('.', 1)[-1] if tilde else target}`"


class LazyExports(griffe.Extension):
    def on_module_members(self, *, mod: griffe.Module, **kwargs) -> None:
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
