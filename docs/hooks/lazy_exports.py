"""Griffe extension (mkdocs.yml, mkdocstrings ``extensions``): the lazily loaded public names.

``invlight`` and ``invlight.fit`` load their heavier members on first use (PEP 562): a module
dict ``_LAZY = {"name": "submodule", ...}`` and a ``__getattr__`` that imports them. Static
analysis sees no such member, so the API reference would leave out ``fit_lighting``. This adds
each one as an alias of the object it is loaded from, as an import would have.
"""

from __future__ import annotations

import ast

import griffe


class LazyExports(griffe.Extension):
    def on_module_members(self, *, mod: griffe.Module, **kwargs) -> None:
        lazy = mod.members.get("_LAZY")
        if lazy is None or not isinstance(lazy, griffe.Attribute) or lazy.value is None:
            return
        for name, submodule in ast.literal_eval(str(lazy.value)).items():
            if name not in mod.members:
                mod.set_member(name, griffe.Alias(name, f"{mod.path}.{submodule}.{name}", parent=mod))
