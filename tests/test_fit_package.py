"""The structure of the ``invlight.fit`` package: a layering without circles, small modules, no
private names across modules, and the public names of the former single module."""

from __future__ import annotations

import ast
import importlib
from pathlib import Path

import jax
import numpy as np
import pytest

import invlight.fit

PACKAGE = Path(invlight.fit.__file__).parent
MODULES = {path.stem: ast.parse(path.read_text(encoding="utf-8")) for path in sorted(PACKAGE.glob("*.py"))}

#: Everything ``invlight.fit`` defined when it was one module (its own names, not its imports).
FORMER_PUBLIC_NAMES = [
    "CAUCHY_TUNING", "COEFFICIENT_NAMES", "FLOAT_COUNT_PIXELS", "FitResult", "FitStatus", "GRID_SIZE",
    "HUBER_TUNING", "MAD_TO_SIGMA", "METHODS", "NONNEGATIVE_WEIGHT", "REFINEMENT_STEPS", "REFINE_CONDITION",
    "ROBUST_LOSSES", "SANDWICH_PIXELS", "SANDWICH_RUN", "SUMMED_PIXELS", "SUM_BLOCK", "SUM_CHUNK",
    "WEAK_VARIANCE_INFLATION", "check_fit_inputs", "fit_lighting", "sphere_grid",
]


def _imports(tree):
    """(module, names, inside a function) for every import statement of a module."""
    out = []

    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            nested = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.ImportFrom) and child.level == 0:
                out.append((child.module, [a.name for a in child.names], nested))
            elif isinstance(child, ast.Import):
                out.extend((a.name, [], nested) for a in child.names)
            visit(child, nested)

    visit(tree, False)
    return out


def _graph():
    graph = {}
    for name, tree in MODULES.items():
        edges = set()
        for module, names, _ in _imports(tree):
            if module and module.startswith("invlight.fit._"):
                edges.add(module.split(".")[2])
            elif module == "invlight.fit":
                edges.update(n for n in names if n in MODULES)
        graph[name] = edges
    return graph


def test_the_import_graph_has_no_cycles():
    graph = _graph()
    assert all(target in MODULES for edges in graph.values() for target in edges)
    state: dict = {}

    def visit(node, path):
        if state.get(node) == "done":
            return
        assert state.get(node) != "open", f"import cycle: {' → '.join(path + [node])}"
        state[node] = "open"
        for target in sorted(graph[node]):
            visit(target, path + [node])
        state[node] = "done"

    for node in sorted(graph):
        visit(node, [])
    # The entry point is on top: nothing in the package imports it (__init__ loads it lazily).
    assert [name for name, edges in graph.items() if "_api" in edges] == []
    # The vocabulary is at the bottom: it imports nothing of the package.
    assert graph["_vocabulary"] == set()


@pytest.mark.parametrize("name", sorted(MODULES))
def test_modules_are_small(name):
    lines = (PACKAGE / f"{name}.py").read_text(encoding="utf-8").count("\n")
    assert lines <= 500, f"{name}.py has {lines} lines"


@pytest.mark.parametrize("name", sorted(MODULES))
def test_no_private_names_across_modules(name):
    for module, names, in_function in _imports(MODULES[name]):
        if not module or not module.startswith("invlight"):
            continue
        assert not in_function, f"{name}: function-local import of {module} (only heavy optional libraries)"
        private = [n for n in names if n.startswith("_") and n not in MODULES]
        assert private == [], f"{name}: imports private {private} from {module}"
        outside = module.split(".")[1:2] != ["fit"] and any(part.startswith("_") for part in module.split("."))
        assert not outside, f"{name}: imports a private module of another package: {module}"


def test_former_public_names_are_still_importable():
    missing = [name for name in FORMER_PUBLIC_NAMES if not hasattr(invlight.fit, name)]
    assert missing == []
    for name in invlight.fit.__all__:
        assert getattr(invlight.fit, name) is getattr(importlib.import_module("invlight.fit"), name)


def test_a_result_is_plain_data_and_printing_it_compiles_nothing():
    import invlight as il

    u, v = np.meshgrid(np.linspace(-1, 1, 24), np.linspace(1, -1, 24))
    normals = np.stack([u, v, np.sqrt(np.clip(1 - u * u - v * v, 0, None))], -1).astype(np.float32)
    normals[u * u + v * v >= 1] = 0
    coeffs = np.random.default_rng(3).normal(scale=0.3, size=(9, 3)).astype(np.float32)
    coeffs[0] += 2.0
    result = invlight.fit.fit_lighting(np.asarray(il.shade(coeffs, normals)), normals)
    names = {field.name for field in __import__("dataclasses").fields(result)}
    assert {"success", "standard_errors"} <= names  # stored once, not recomputed per call
    errors = np.sqrt(np.diagonal(np.asarray(result.covariance, np.float64), axis1=-2, axis2=-1)).T
    np.testing.assert_allclose(np.asarray(result.standard_errors), errors, rtol=1e-6)
    assert bool(result.success) is (result.message == "")
    compiled = []
    import logging

    class Catch(logging.Handler):
        def emit(self, record):
            if "Compiling" in record.getMessage() or "compil" in record.getMessage().lower():
                compiled.append(record.getMessage())

    handler = Catch()
    logger = logging.getLogger("jax")
    logger.addHandler(handler)
    try:
        with jax.log_compiles(True):
            text = str(result)
            result.statistics()
            invlight.fit.format_report(result, title="title")
    finally:
        logger.removeHandler(handler)
    assert compiled == []
    with jax.log_compiles(True):  # the check itself sees a compilation when there is one
        logger.addHandler(handler)
        try:
            jax.jit(lambda x: x * 3.0 + 1.0)(result.coeffs)  # a new function: always compiles
        finally:
            logger.removeHandler(handler)
    assert compiled
    assert text == result.summary() == invlight.fit.format_report(result)
    assert text.splitlines()[1].startswith("L00") and "± standard error" in text.splitlines()[0]
