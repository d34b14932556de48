"""The import rules of docs/architecture.md, read from the source with ``ast``.

- Layers: forward model ← files (``invlight.io``) ← rendering and fitting ← command line. A
  module imports only from its own layer or below, inside functions too.
- No import cycles between invlight modules (module-level imports), in particular none inside
  the ``invlight.fit`` and ``invlight.io`` packages.
- No module imports a private name (``_name``) from another invlight module, nor a private
  module of another package.
- Function-local imports of invlight's own modules only where the architecture page says why.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "invlight"

#: Layer of each top-level module or package of invlight (higher may import lower).
LAYERS = {
    "errors": 0, "vocabulary": 0,
    "sh": 1, "irradiance": 1, "frames": 1, "convert": 1, "color": 1, "envmap": 1,
    "prefiltering": 1, "cameras": 1,
    "io": 2, "images": 2, "coeffio": 2, "fitio": 2, "interop": 2,
    "geometry": 3, "render": 3, "sensor": 3, "synth": 3, "fit": 3, "capture": 3, "transfer": 3,
    "viewer": 3,
    "batch": 3,
    "cli": 4, "__main__": 4,
}

#: Upward imports that are compatibility aliases (resolved on first use, PEP 562), by module.
ALIASES = {
    ("envmap", "io"): "invlight.envmap.read_envmap is an alias of invlight.io.read_envmap",
}

#: Function-local imports of invlight modules that are allowed, with the reason.
#: (The command line imports none inside functions: it reaches the library through invlight's
#: lazy attributes, ``il.io.read_fit_inputs``, so that its start-up imports no JAX.)
LOCAL_IMPORTS_ALLOWED = {
    ("envmap", "io"): ALIASES[("envmap", "io")],
}


def _modules():
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield ".".join(parts), path


MODULES = dict(_modules())


def _top(name: str) -> str:
    return name.split(".")[1] if name.count(".") >= 1 else ""


def _is_package(name: str) -> bool:
    return (PACKAGE.parent / Path(*name.split(".")) / "__init__.py").exists()


def _resolve(module: str, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    if not _is_package(module):
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _imports(module: str, path: Path):
    """(imported invlight module, names, is_module_level, line) for every import in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    top_level = set(map(id, tree.body))
    # statements under `if TYPE_CHECKING:` or `try:` at module level count as module level
    for node in tree.body:
        if isinstance(node, (ast.If, ast.Try)):
            top_level.update(id(child) for child in ast.walk(node))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith("invlight"):
                    yield alias.name, [], id(node) in top_level, node.lineno
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(module, node)
            if not target.startswith("invlight"):
                continue
            names = [alias.name for alias in node.names]
            # `from invlight import geometry` imports a module
            submodules = [n for n in names if f"{target}.{n}" in MODULES]
            for sub in submodules:
                yield f"{target}.{sub}", [], id(node) in top_level, node.lineno
            rest = [n for n in names if n not in submodules]
            if rest:
                yield target, rest, id(node) in top_level, node.lineno


IMPORTS = [
    (module, target, names, level, line)
    for module, path in MODULES.items()
    for target, names, level, line in _imports(module, path)
]


def test_every_module_has_a_layer():
    tops = {_top(name) for name in MODULES if name != "invlight"}
    assert tops - set(LAYERS) == set(), "add the new module to LAYERS and docs/architecture.md"


def test_layers_only_import_downwards():
    wrong = []
    for module, target, _, _, line in IMPORTS:
        source, destination = _top(module), _top(target)
        if not source or not destination or source == destination:
            continue
        if LAYERS[destination] > LAYERS[source] and (source, destination) not in ALIASES:
            wrong.append(f"{module}:{line} imports {target} (layer {LAYERS[destination]} > {LAYERS[source]})")
    assert wrong == []


def test_no_private_names_across_modules():
    wrong = []
    for module, target, names, _, line in IMPORTS:
        if target == "invlight":
            continue
        same_package = module.rsplit(".", 1)[0] == target.rsplit(".", 1)[0] or target.startswith(
            module.rsplit(".", 1)[0] + "."
        )
        private_module = any(part.startswith("_") and part != "__init__" for part in target.split(".")[1:])
        if private_module and not same_package and _top(module) != _top(target):
            wrong.append(f"{module}:{line} imports the private module {target}")
        for name in names:
            if name.startswith("_") and name != "__version__":
                wrong.append(f"{module}:{line} imports the private name {target}.{name}")
    assert wrong == []


def test_function_local_imports_of_invlight_have_a_reason():
    wrong = []
    for module, target, _, module_level, line in IMPORTS:
        if module_level or target == "invlight" or _top(module) == _top(target) == "":
            continue
        if (_top(module), _top(target)) in LOCAL_IMPORTS_ALLOWED:
            continue
        wrong.append(f"{module}:{line} imports {target} inside a function")
    assert wrong == []


def _cycles(graph):
    seen, stack, found = set(), [], []

    def visit(node):
        if node in stack:
            found.append(stack[stack.index(node):] + [node])
            return
        if node in seen:
            return
        seen.add(node)
        stack.append(node)
        for following in sorted(graph.get(node, ())):
            visit(following)
        stack.pop()

    for node in sorted(graph):
        visit(node)
    return found


def test_no_import_cycles():
    graph: dict[str, set[str]] = {}
    for module, target, _, module_level, _ in IMPORTS:
        if module_level and target in MODULES and target != module:
            # importing a package's own __init__ from inside it is how re-exports work
            if _is_package(target) and module.startswith(target + "."):
                continue
            graph.setdefault(module, set()).add(target)
    assert _cycles(graph) == []


@pytest.mark.parametrize("package", ["invlight.fit", "invlight.io"])
def test_packages_are_split_by_concern(package):
    modules = {name: path for name, path in MODULES.items() if name.startswith(package + ".")}
    assert len(modules) >= 5, f"{package} is expected to hold one module per concern"
    long = {name: len(path.read_text().splitlines()) for name, path in modules.items()}
    assert {name: n for name, n in long.items() if n > 550} == {}


def test_no_test_module_imports_another():
    """Shared fixtures and oracles live in tests/helpers.py (and conftest.py), not in a test."""
    tests = Path(__file__).resolve().parent
    wrong = []
    for path in sorted(tests.glob("test_*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            wrong += [f"{path.name}:{node.lineno} imports {n}" for n in names if n.split(".")[0].startswith("test_")]
    assert wrong == []
