"""The public API follows the house style (STYLE.md): data first, options keyword-only."""

from __future__ import annotations

import inspect

import pytest

import invlight

PUBLIC = sorted(
    name for name in invlight.__all__ if inspect.isfunction(getattr(invlight, name, None))
)


def test_everything_in_all_exists():
    missing = [name for name in invlight.__all__ if not hasattr(invlight, name)]
    assert missing == []


@pytest.mark.parametrize("name", PUBLIC)
def test_options_are_keyword_only(name):
    """A parameter with a default is an option: it must be keyword-only (dm_pix's rule)."""
    signature = inspect.signature(getattr(invlight, name))
    positional_with_default = [
        p.name
        for p in signature.parameters.values()
        if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.default is not p.empty
    ]
    assert positional_with_default == [], f"{name}: make {positional_with_default} keyword-only"


@pytest.mark.parametrize("name", PUBLIC)
def test_public_functions_have_docstrings_with_shapes_or_types(name):
    """numpydoc: a summary line, and every parameter of the signature documented by name.

    A parameter counts as documented when a line of the docstring starts with its name (the
    numpydoc ``name : type`` line, or ``x, y, z : ...`` for several). Functions without
    parameters need only the summary.
    """
    function = getattr(invlight, name)
    doc = inspect.getdoc(function) or ""
    assert doc.strip(), f"{name} has no docstring"
    summary = doc.strip().splitlines()[0]
    assert len(summary.split()) >= 3, f"{name}: the summary line {summary!r} says too little"
    parameters = [
        p.name for p in inspect.signature(function).parameters.values()
        if p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    ]
    if not parameters:
        return
    documented = set()
    for line in doc.splitlines():
        head = line.strip().split(" : ")[0]
        if " : " in line or line.strip().endswith(":"):
            documented.update(part.strip().lstrip("*") for part in head.split(","))
    in_prose = {p for p in parameters if f"``{p}``" in doc}
    missing = [p for p in parameters if p not in documented and p not in in_prose]
    assert missing == [], f"{name}: parameters {missing} are not documented"
