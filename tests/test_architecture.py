"""The import rules of docs/architecture.md, read from the source with ``ast``.

- Layers, per package: errors ← forward ← io ← scene ← fit ← photos ← batch / interop / viewer
  ← cli (:data:`LAYERS`). A package imports from a lower layer; from another package of its own
  layer only where :data:`SIDEWAYS` says so, with the reason; never from a higher one. Inside
  functions too, and in the lazy export stubs (``__init__.pyi``).
- No library module takes a name from the top-level facade ``invlight`` (it re-exports every
  layer) but ``__version__``.
- No import cycles between invlight modules (module-level imports).
- No module imports a private name (``_name``) from another module, nor a private module of
  another package (``invlight.capture`` may not import ``invlight.fit._inputs``: the package of
  a top-level module is the module itself, not ``invlight``).
- Function-local imports of invlight's own modules only where :data:`LOCAL_IMPORTS_ALLOWED`
  says why.
- ``tests/`` and ``benchmarks/`` import only public names: no private module of invlight, no
  ``_name``; shared oracles live in ``tests/helpers.py``, not in another test module.

Each rule is a function of a source tree; the ``test_planted_*`` tests run it on a small
synthetic tree holding one violation of it and check that it is reported.
"""

from __future__ import annotations

import ast
import textwrap
from dataclasses import dataclass
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]

#: The layers, lowest first, and the top-level modules and packages of each (``lights`` and
#: ``photos`` are issue 27's new packages; ``images``, ``coeffio`` and ``fitio`` are deprecated
#: aliases of ``io``, listed until they are removed). A name here need not exist yet.
LAYERS = {
    "errors": ("errors", "vocabulary"),
    "forward": ("sh", "irradiance", "frames", "convert", "color", "envmap", "prefiltering", "cameras", "lights"),
    "io": ("io",),
    "scene": ("geometry", "render", "sensor", "synth", "capture", "transfer"),
    "fit": ("fit",),
    "photos": ("photos", "refine"),
    "tools": ("batch", "interop", "viewer"),
    "cli": ("cli", "__main__"),
}

#: Imports between two packages of one layer, each with its reason. Any other import inside a
#: layer is an error (so neither ``batch → viewer`` nor ``viewer → batch`` can creep in). An
#: entry whose two packages exist must be used (tested), so the table stays what the code does.
SIDEWAYS = {
    ("irradiance", "sh"): "E(n) is a sum over the SH basis weighted by Â_l (eq 7)",
    ("frames", "sh"): "rotating coefficients evaluates the basis at rotated directions",
    ("convert", "sh"): "other tools' scalings are per-band factors of Â_l",
    ("envmap", "frames"): "each map format is defined in a named frame",
    ("prefiltering", "sh"): "eq 10 projects a map onto the basis",
    ("prefiltering", "irradiance"): "the brute-force reference (eq 1) is checked against E(n)",
    ("prefiltering", "envmap"): "eq 10 integrates over a map's pixels (directions, solid angles)",
    ("prefiltering", "frames"): "a map is prefiltered into a named frame",
    ("lights", "sh"): "a light model's SH projection uses the basis",
    ("render", "geometry"): "rendering ray casts the mesh's G-buffer",
    ("transfer", "geometry"): "transfer vectors ray cast the mesh",
    ("capture", "geometry"): "normals of a capture are the mesh ray cast from its cameras",
    ("capture", "transfer"): "a capture's shadow transfer is ray cast with it",
    ("synth", "geometry"): "a synthetic dataset renders primitives",
    ("synth", "render"): "a synthetic dataset's images are rendered",
    ("synth", "sensor"): "a synthetic dataset's images go through the sensor model",
    ("refine", "photos"): "an unknown albedo shared by the photos is estimate_albedo's, at the initial normals",
    ("__main__", "cli"): "`python -m invlight` runs the command line",
}

#: Function-local imports of invlight modules that are allowed, with the reason.
#: (The command line imports none inside functions: it reaches the library through invlight's
#: lazy attributes, ``il.io.read_fit_inputs``, so that its start-up imports no JAX.)
LOCAL_IMPORTS_ALLOWED = {
    # The command line reaches the library through the facade's lazy attributes (il.fit, il.io,
    # ...) so that `invlight --help` imports no JAX; the module invlight.irradiance is the one it
    # cannot reach so, since the facade's `irradiance` is the function of that name.
    ("cli", "irradiance"): "the facade's `irradiance` is the function; the module (JAX) loads when a command runs",
}

#: Private imports into ``invlight.fit`` by tests and benchmarks that may wait for a later change,
#: (file, module) pairs (an entry no longer imported fails the test). The kept programs' tests
#: count the traces of the directional fit's jitted function and build its configuration.
PENDING_FIT_SPLIT: set = {("tests/test_fit_programs.py", "invlight.fit._parametric"),
                          ("tests/test_fit_programs.py", "invlight.fit._directional_config")}


# --- reading the imports --------------------------------------------------------------------


@dataclass(frozen=True)
class Import:
    """One imported module: ``names`` taken from it (empty: the module itself)."""

    source: str  # the importing module, "invlight.io._exr", or a file "tests/test_cli.py"
    target: str  # the imported module, "invlight.io" ("invlight.io._exr" for a submodule)
    names: tuple
    module_level: bool  # False inside a function (and in a stub: its imports are lazy)
    line: int
    stub: bool = False


def _is_package(root: Path, name: str) -> bool:
    return (root / Path(*name.split(".")) / "__init__.py").exists()


def library_modules(root: Path, package: str = "invlight") -> dict:
    """Dotted name → path of every module of ``root/package`` (a stub ``__init__.pyi`` as its package)."""
    modules = {}
    for path in sorted((root / package).rglob("*.py*")):
        if path.suffix not in (".py", ".pyi"):
            continue
        parts = path.relative_to(root).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules.setdefault(".".join(parts), []).append(path)
    return modules


def top(name: str) -> str:
    """The package a module belongs to: ``invlight.fit._api`` → ``fit``, ``invlight.capture`` →
    ``capture``, ``invlight`` → ``""`` (the facade)."""
    return name.split(".")[1] if name.count(".") >= 1 else ""


def _resolve(root: Path, source: str, node: ast.ImportFrom) -> str:
    if node.level == 0:
        return node.module or ""
    base = source.split(".")
    if not _is_package(root, source):
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def read_imports(root: Path, source: str, path: Path, modules, package: str = "invlight") -> list:
    """Every import of ``package`` in the file ``path`` (module ``source``, or a test file)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    stub = path.suffix == ".pyi"
    top_level = set(map(id, tree.body))
    # statements under `if TYPE_CHECKING:` or `try:` at module level count as module level
    for node in tree.body:
        if isinstance(node, (ast.If, ast.Try)):
            top_level.update(id(child) for child in ast.walk(node))
    found, bound = [], {}  # bound: local name → (module it names, module level, line)
    for node in ast.walk(tree):
        level = id(node) in top_level and not stub
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name == package or alias.name.startswith(package + "."):
                    found.append(Import(source, alias.name, (), level, node.lineno, stub))
                    # `import invlight.io` binds invlight; `import invlight.io as io`, invlight.io
                    bound[alias.asname or package] = (alias.name if alias.asname else package, level, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(root, source, node)
            if not (target == package or target.startswith(package + ".")):
                continue
            names = [alias.name for alias in node.names]
            # `from invlight import geometry` imports a module
            submodules = [n for n in names if f"{target}.{n}" in modules]
            for sub in submodules:
                found.append(Import(source, f"{target}.{sub}", (), level, node.lineno, stub))
            bound.update({alias.asname or alias.name: (f"{target}.{alias.name}", level, node.lineno)
                          for alias in node.names if alias.name in submodules})
            rest = tuple(n for n in names if n not in submodules)
            if rest:
                found.append(Import(source, target, rest, level, node.lineno, stub))
    # `pf = importlib.import_module("invlight.prefiltering")` imports (and binds) a module too
    for node in ast.walk(tree):
        if (isinstance(node, ast.Assign) and len(node.targets) == 1 and isinstance(node.targets[0], ast.Name)
                and isinstance(node.value, ast.Call) and node.value.args
                and isinstance(node.value.args[0], ast.Constant) and isinstance(node.value.args[0].value, str)
                and ast.unparse(node.value.func) in ("importlib.import_module", "import_module")):
            name = node.value.args[0].value
            if name == package or name.startswith(package + "."):
                level = id(node) in top_level and not stub
                found.append(Import(source, name, (), level, node.lineno, stub))
                bound[node.targets[0].id] = (name, level, node.lineno)
    # Names reached through an imported module count as imported from it: a submodule
    # (`invlight.fit.fit_lighting` after `import invlight`), any name of the facade (`il.shade`),
    # a private name (`run._completed`).
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id in bound:
            module, level, _ = bound[node.value.id]
            if f"{module}.{node.attr}" in modules:
                found.append(Import(source, f"{module}.{node.attr}", (), level, node.lineno, stub))
            elif module == package or _private(node.attr):
                found.append(Import(source, module, (node.attr,), level, node.lineno, stub))
    return found


@dataclass(frozen=True)
class Tree:
    root: Path
    modules: dict  # dotted name → [paths]
    imports: list  # of Import, the library's
    clients: list  # of Import, those of tests/ and benchmarks/ (source: the file)


def read_tree(root: Path, package: str = "invlight", clients=("tests", "benchmarks")) -> Tree:
    modules = library_modules(root, package)
    imports = [found for name, paths in modules.items() for path in paths
               for found in read_imports(root, name, path, modules, package)]
    client_imports = []
    for folder in clients:
        for path in sorted((root / folder).rglob("*.py")):
            name = path.relative_to(root).as_posix()
            client_imports += read_imports(root, name, path, modules, package)
    return Tree(root, modules, imports, client_imports)


# --- the rules: each returns the violations it finds, one line each ----------------------------


def _dunder(name: str) -> bool:
    return name.startswith("__") and name.endswith("__")  # __version__, __file__, __all__


def _private(name: str) -> bool:
    return name.startswith("_") and not _dunder(name)


def layer_of(package: str, layers=LAYERS):
    for rank, (_, members) in enumerate(layers.items()):
        if package in members:
            return rank
    return None


def unplaced_modules(tree: Tree, layers=LAYERS) -> list:
    tops = {top(name) for name in tree.modules if top(name)}
    return [f"invlight.{name} has no layer: add it to LAYERS and docs/architecture.md"
            for name in sorted(tops) if layer_of(name, layers) is None]


def layer_violations(tree: Tree, layers=LAYERS, sideways=SIDEWAYS) -> list:
    wrong = []
    for found in tree.imports:
        source, target = top(found.source), top(found.target)
        if not source or not target or source == target:
            continue
        below, above = layer_of(target, layers), layer_of(source, layers)
        if below is None or above is None:
            continue  # unplaced_modules reports it
        where = f"{found.source}:{found.line} imports {found.target}"
        if below > above:
            wrong.append(f"{where}: layer {list(layers)[below]} is above {list(layers)[above]}")
        elif below == above and (source, target) not in sideways:
            wrong.append(f"{where}: same layer ({list(layers)[above]}) and not in SIDEWAYS")
    return wrong


def sideways_problems(tree: Tree, layers=LAYERS, sideways=SIDEWAYS) -> list:
    """SIDEWAYS entries across layers, in a circle, or unused while both packages exist."""
    tops = {top(name) for name in tree.modules}
    used = {(top(f.source), top(f.target)) for f in tree.imports}
    wrong = []
    for source, target in sideways:
        if layer_of(source, layers) != layer_of(target, layers):
            wrong.append(f"SIDEWAYS {source} → {target}: not one layer")
        elif source in tops and target in tops and (source, target) not in used:
            wrong.append(f"SIDEWAYS {source} → {target}: no such import (delete the entry)")
    graph: dict = {}
    for source, target in sideways:
        graph.setdefault(source, set()).add(target)
    wrong += [f"SIDEWAYS circle: {' → '.join(cycle)}" for cycle in find_cycles(graph)]
    return wrong


def facade_imports(tree: Tree, package: str = "invlight") -> list:
    return [f"{f.source}:{f.line} takes {name} from the facade {package} (import it from its module)"
            for f in tree.imports if f.target == package and f.source != package
            for name in f.names if not _dunder(name)]


def private_imports(tree: Tree) -> list:
    wrong = []
    for found in tree.imports:
        where = f"{found.source}:{found.line}"
        private_module = any(_private(part) for part in found.target.split(".")[1:])
        if private_module and (top(found.source) != top(found.target) or not top(found.source)):
            wrong.append(f"{where} imports the private module {found.target} of another package")
        wrong += [f"{where} imports the private name {found.target}.{name}"
                  for name in found.names if _private(name)]
    return wrong


def client_private_imports(tree: Tree, pending=PENDING_FIT_SPLIT) -> list:
    """Private modules or names of invlight imported by tests and benchmarks, beyond ``pending``;
    ``pending`` entries no longer imported, and any that is not a private module of invlight.fit."""
    wrong = [f"PENDING_FIT_SPLIT {file} → {module}: only private modules of invlight.fit may wait here"
             for file, module in sorted(pending) if not module.startswith("invlight.fit._")]
    pending = {(file, module) for file, module in pending if module.startswith("invlight.fit._")}
    seen = set()
    for found in tree.clients:
        where = f"{found.source}:{found.line}"
        if any(_private(part) for part in found.target.split(".")[1:]):
            if (found.source, found.target) in pending:
                seen.add((found.source, found.target))
            else:
                wrong.append(f"{where} imports the private module {found.target}")
        wrong += [f"{where} imports the private name {found.target}.{name}"
                  for name in found.names if _private(name)]
    wrong += [f"PENDING_FIT_SPLIT {file} → {module}: no longer imported (delete the entry)"
              for file, module in sorted(pending - seen)]
    return wrong


def local_imports(tree: Tree, allowed=LOCAL_IMPORTS_ALLOWED) -> list:
    return [f"{f.source}:{f.line} imports {f.target} inside a function"
            for f in tree.imports
            if not f.module_level and not f.stub and f.target != "invlight"
            and (top(f.source) or top(f.target)) and (top(f.source), top(f.target)) not in allowed]


def find_cycles(graph) -> list:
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


def import_cycles(tree: Tree) -> list:
    graph: dict = {}
    for f in tree.imports:
        if f.module_level and f.target in tree.modules and f.target != f.source:
            # importing a package's own __init__ from inside it is how re-exports work
            if tree.modules[f.target][0].name == "__init__.py" and f.source.startswith(f.target + "."):
                continue
            graph.setdefault(f.source, set()).add(f.target)
    return [" → ".join(cycle) for cycle in find_cycles(graph)]


def test_module_imports(root: Path) -> list:
    """Test modules importing another test module (shared code goes in tests/helpers.py)."""
    wrong = []
    for path in sorted((root / "tests").glob("test_*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            names = []
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            wrong += [f"{path.name}:{node.lineno} imports {n}" for n in names if n.split(".")[0].startswith("test_")]
    return wrong


test_module_imports.__test__ = False  # a rule, not a test (pytest collects `test_*` functions)


# --- the rules on invlight ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def tree():
    return read_tree(REPOSITORY)


def test_every_module_has_a_layer(tree):
    assert unplaced_modules(tree) == []


def test_layers_only_import_downwards(tree):
    assert layer_violations(tree) == []


def test_the_sideways_table_is_what_the_code_does(tree):
    assert sideways_problems(tree) == []


def test_no_module_takes_names_from_the_facade(tree):
    assert facade_imports(tree) == []


def test_no_private_names_across_modules(tree):
    assert private_imports(tree) == []


def test_tests_and_benchmarks_import_public_names_only(tree):
    assert client_private_imports(tree) == []


def test_function_local_imports_of_invlight_have_a_reason(tree):
    assert local_imports(tree) == []


def test_no_import_cycles(tree):
    assert import_cycles(tree) == []


def test_no_test_module_imports_another():
    assert test_module_imports(REPOSITORY) == []


@pytest.mark.parametrize("package", ["invlight.fit", "invlight.io"])
def test_packages_are_split_by_concern(tree, package):
    modules = {name: paths[0] for name, paths in tree.modules.items() if name.startswith(package + ".")}
    assert len(modules) >= 5, f"{package} is expected to hold one module per concern"
    long = {name: len(path.read_text().splitlines()) for name, path in modules.items()}
    assert {name: n for name, n in long.items() if n > 550} == {}


# --- each rule fails on a planted violation -----------------------------------------------------

PLANTED = {
    "invlight/__init__.py": "",
    "invlight/__init__.pyi": "from .io import read_image\nfrom .io._images import read_image_with_info\n",
    "invlight/errors.py": "",
    "invlight/sh.py": "from invlight.errors import InvlightError\n",
    "invlight/color.py": "from invlight.cameras import PinholeCamera\n",  # same layer, no SIDEWAYS entry
    "invlight/cameras.py": "",
    "invlight/io/__init__.py": "",
    "invlight/io/_images.py": "from invlight.io._files import _helper\n",  # a private name
    "invlight/io/_files.py": "from invlight.io._images import reader\n",  # a cycle with _images
    "invlight/io/_limits.py": "",
    "invlight/geometry.py": "def f():\n    from invlight import io\n",  # a local import without reason
    "invlight/capture.py": "from invlight.fit._inputs import used_pixels\n",  # the hole of a top-level module
    "invlight/render.py": "import invlight\nshade = invlight.shade\n",  # the facade
    "invlight/fit/__init__.py": "",
    "invlight/fit/_inputs.py": "from invlight.batch import fit_batch\nfrom invlight.fit._api import x\n",  # upward
    "invlight/fit/_api.py": "",
    "invlight/batch/__init__.py": "",
    "invlight/viewer.py": "from invlight.batch import fit_batch\n",  # same layer
    "invlight/newthing.py": "",  # no layer
    "tests/helpers.py": "from invlight.io import read_image\n",
    "tests/test_a.py": "from invlight.io._files import reader\nfrom invlight.io import _limits, read_image\n"
                       "import test_b\nfrom invlight.fit._inputs import used_pixels\n",
    "tests/test_b.py": "import importlib\nfrom invlight.io import read_image\n"
                       "io = importlib.import_module('invlight.io')\nio._hidden(1)\n",
    "benchmarks/bench_a.py": "import invlight.fit._api as api\nfrom invlight.fit import _private_name\n",
}


@pytest.fixture
def planted(tmp_path):
    for name, text in PLANTED.items():
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text(textwrap.dedent(text), encoding="utf-8")
    return read_tree(tmp_path)


def test_planted_module_without_a_layer(planted):
    assert unplaced_modules(planted) == ["invlight.newthing has no layer: add it to LAYERS and docs/architecture.md"]


def test_planted_upward_and_sideways_imports(planted):
    assert set(layer_violations(planted)) == {
        "invlight.color:1 imports invlight.cameras: same layer (forward) and not in SIDEWAYS",
        "invlight.fit._inputs:1 imports invlight.batch: layer tools is above fit",
        "invlight.capture:1 imports invlight.fit._inputs: layer fit is above scene",
        "invlight.viewer:1 imports invlight.batch: same layer (tools) and not in SIDEWAYS",
    }
    # with the entry (and its reason) the sideways import is allowed
    assert "invlight.color:1" not in " ".join(
        layer_violations(planted, sideways={**SIDEWAYS, ("color", "cameras"): "a reason"}))


def test_planted_sideways_table_problems(planted):
    table = {("color", "sh"): "unused, both exist", ("sh", "io"): "across layers",
             ("lights", "sh"): "lights does not exist: kept", ("cameras", "color"): "a", ("color", "cameras"): "b"}
    assert set(sideways_problems(planted, sideways=table)) == {
        "SIDEWAYS color → sh: no such import (delete the entry)",
        "SIDEWAYS sh → io: not one layer",
        "SIDEWAYS cameras → color: no such import (delete the entry)",
        "SIDEWAYS circle: cameras → color → cameras",
    }


def test_planted_facade_import(planted):
    assert facade_imports(planted) == [
        "invlight.render:2 takes shade from the facade invlight (import it from its module)"]


def test_planted_private_imports(planted):
    assert set(private_imports(planted)) == {
        "invlight:2 imports the private module invlight.io._images of another package",
        "invlight.io._images:1 imports the private name invlight.io._files._helper",
        "invlight.capture:1 imports the private module invlight.fit._inputs of another package",
    }  # and invlight.fit._inputs → invlight.fit._api, inside one package, is fine


def test_planted_private_imports_in_tests_and_benchmarks(planted):
    pending = {("tests/test_a.py", "invlight.fit._inputs"), ("tests/test_gone.py", "invlight.fit._x"),
               ("tests/test_b.py", "invlight.fit._summed"), ("tests/test_a.py", "invlight.io._files")}
    assert set(client_private_imports(planted, pending)) == {
        "tests/test_a.py:1 imports the private module invlight.io._files",
        "tests/test_a.py:2 imports the private module invlight.io._limits",
        "benchmarks/bench_a.py:1 imports the private module invlight.fit._api",
        "benchmarks/bench_a.py:2 imports the private name invlight.fit._private_name",
        "PENDING_FIT_SPLIT tests/test_b.py → invlight.fit._summed: no longer imported (delete the entry)",
        "PENDING_FIT_SPLIT tests/test_gone.py → invlight.fit._x: no longer imported (delete the entry)",
        "PENDING_FIT_SPLIT tests/test_a.py → invlight.io._files: only private modules of invlight.fit may wait here",
        "tests/test_b.py:4 imports the private name invlight.io._hidden",
    }
    assert "tests/test_a.py:4 imports the private module invlight.fit._inputs" in client_private_imports(planted, set())


def test_planted_local_import(planted):
    assert local_imports(planted) == ["invlight.geometry:2 imports invlight.io inside a function"]
    assert local_imports(planted, {("geometry", "io"): "a reason"}) == []


def test_planted_cycle(planted):
    assert import_cycles(planted) == ["invlight.io._files → invlight.io._images → invlight.io._files"]


def test_planted_test_module_import(planted):
    assert test_module_imports(planted.root) == ["test_a.py:3 imports test_b"]
