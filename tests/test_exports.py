"""One export list per package: the ``__init__.pyi`` stub that ``lazy_loader.attach_stub`` reads.

For every package with a stub, ``__all__``, ``dir()``, the names ``from package import *``
gives, and the public names the package actually holds once every export is loaded are the
stub's names, each the very object of the module the stub names; importing the package loads
none of those modules (they load on first use).
"""

from __future__ import annotations

import importlib
import subprocess
import sys
import types
from pathlib import Path

import pytest

import invlight

from helpers import stub_exports

ROOT = Path(invlight.__file__).parent

#: The packages whose export list is a stub (issue 27). invlight.fit follows when its
#: __init__ does (it still lists its names three times: imports, _LAZY, __all__).
REQUIRED = ["invlight", "invlight.io", "invlight.batch", "invlight.interop", "invlight.cli"]

PACKAGES = sorted(
    {".".join(path.relative_to(ROOT.parent).parent.parts) for path in ROOT.rglob("__init__.pyi")} | set(REQUIRED)
)

#: Packages that import their modules when imported: the command line registers its commands.
EAGER = {"invlight.cli"}


@pytest.mark.parametrize("package", PACKAGES)
def test_the_stub_is_all_and_dir(package):
    module = importlib.import_module(package)
    names = stub_exports(package)
    assert names, f"{package}: no __init__.pyi export list"
    assert sorted(module.__all__) == sorted(names)
    assert sorted(dir(module)) == sorted(names)
    assert [name for name in names if name.startswith("_")] == []


@pytest.mark.parametrize("package", PACKAGES)
def test_every_name_is_the_object_of_its_module(package):
    module = importlib.import_module(package)
    for name, submodule in stub_exports(package).items():
        if submodule is None:  # a submodule exported as itself
            assert getattr(module, name) is importlib.import_module(f"{package}.{name}"), f"{package}.{name}"
            continue
        home = importlib.import_module(f"{package}.{submodule}")
        assert getattr(module, name) is getattr(home, name), f"{package}.{name}"
    with pytest.raises(AttributeError):
        getattr(module, "no_such_name")


@pytest.mark.parametrize("package", PACKAGES)
def test_the_importable_names_are_the_list(package):
    """Once every export is loaded, the package holds no other public name but its submodules
    (which the import system sets); a star import gives exactly the list."""
    module = importlib.import_module(package)
    names = stub_exports(package)
    for name in names:
        getattr(module, name)
    extra = {
        name for name, value in vars(module).items()
        if not name.startswith("_") and name not in names
        and not (isinstance(value, types.ModuleType) and value.__name__ == f"{package}.{name}")
    }
    assert extra == set(), f"{package} holds public names outside its __init__.pyi"
    namespace: dict = {}
    exec(f"from {package} import *", namespace)  # noqa: S102 - the star import under test
    assert set(namespace) - {"__builtins__"} == set(names)


def test_importing_a_package_loads_none_of_its_modules():
    lazy = [package for package in PACKAGES if package not in EAGER]
    code = (
        "import importlib, sys\n"
        f"for package in {lazy!r}:\n"
        "    importlib.import_module(package)\n"
        "print(sorted(m for m in sys.modules if m.startswith('invlight.') and m not in " + repr(lazy) + "))\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"
