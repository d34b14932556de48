"""The file-I/O package: its public names, the names that moved into it, and its layering.

The alias modules ``invlight.images``, ``invlight.coeffio`` and ``invlight.fitio`` are removed;
docs/migration.md must give every name they offered a row whose new name is that very object.
"""

from __future__ import annotations

import importlib
import inspect
import re
import subprocess
import sys
from pathlib import Path

import pytest

import invlight
import invlight.color
import invlight.io

from helpers import stub_exports

PACKAGE = Path(invlight.__file__).parent
MIGRATION = PACKAGE.parent / "docs" / "migration.md"

#: What the removed alias modules offered (their ``__all__`` and the other names they imported),
#: each with its new name.
_IMAGES = ["ImageInfo", "IMAGE_SUFFIXES", "read_image", "read_image_with_info", "read_normal_map", "write_image",
           "write_exr", "write_hdr", "write_pfm", "write_png", "write_preview"]
_COLOR = ["tonemap", "srgb_to_linear", "linear_to_srgb", "TONEMAP_METHODS"]
_COEFFICIENTS = ["read_coefficients", "write_coefficients", "coefficients_document", "atomic_write", "load_npy",
                 "COEFFICIENT_FORMAT", "COEFFICIENT_FORMAT_VERSION"]
_FIT_INPUTS = ["FitInputs", "collect_image_paths", "read_fit_inputs", "read_mask", "parse_albedo"]
REMOVED = {
    "invlight.images": {**{n: f"invlight.io.{n}" for n in _IMAGES}, **{n: f"invlight.color.{n}" for n in _COLOR}},
    "invlight.coeffio": {
        **{n: f"invlight.io.{n}" for n in _COEFFICIENTS},
        "FORMAT_NAME": "invlight.io.COEFFICIENT_FORMAT",
        "FORMAT_VERSION": "invlight.io.COEFFICIENT_FORMAT_VERSION",
    },
    "invlight.fitio": {n: f"invlight.io.{n}" for n in _FIT_INPUTS},
}


def _migration_rows() -> dict[str, tuple[str, str]]:
    """The ``| `old` | `new` | note |`` rows of docs/migration.md: old name → (new name, note)."""
    text = MIGRATION.read_text(encoding="utf-8")
    return {old: (new, note.strip()) for old, new, note in
            re.findall(r"^\| `([^`]+)` \| `([^`]+)` \|(.*)\|$", text, flags=re.M)}


def _resolve(dotted: str):
    module, _, name = dotted.rpartition(".")
    return getattr(importlib.import_module(module), name)


@pytest.mark.parametrize("alias", sorted(REMOVED))
def test_removed_alias_modules_are_gone_and_each_name_has_a_migration_row(alias):
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module(alias)
    rows = _migration_rows()
    for name, new in REMOVED[alias].items():
        old = f"{alias}.{name}"
        assert rows.get(old, ("",))[0] == new, f"docs/migration.md: no row `{old}` → `{new}`"
        value, note = _resolve(new), rows[old][1]
        # The note offers the top-level name exactly when invlight has that very object.
        short = new.rpartition(".")[2]
        top = getattr(invlight, short, None) is value
        assert (f"also `invlight.{short}`" in note) == top, f"docs/migration.md, row `{old}`: note {note!r}"


def test_readers_live_in_io_and_not_in_the_forward_model():
    """Reading a map is file I/O (invlight.io, above the forward model): envmap offers no reader
    (its alias, an upward import, is gone); geometry, above io, re-exports load_mesh."""
    import invlight.envmap
    from invlight.geometry import load_mesh

    assert not hasattr(invlight.envmap, "read_envmap")
    assert load_mesh is invlight.io.load_mesh


def test_top_level_names_are_the_objects_of_their_homes():
    exports = stub_exports("invlight")
    for name, module_name in exports.items():
        if module_name is None:  # a submodule, reachable as an attribute before it is imported
            assert getattr(invlight, name) is importlib.import_module(f"invlight.{name}"), name
            continue
        module = importlib.import_module(f"invlight.{module_name}")
        assert getattr(invlight, name) is getattr(module, name), name
    for name in ("read_image", "write_image", "read_envmap", "load_mesh", "ImageInfo"):
        assert exports[name] == "io"
    for name in ("srgb_to_linear", "linear_to_srgb", "tonemap"):
        assert exports[name] == "color"
    assert invlight.read_coefficients is invlight.io.read_coefficients


def test_io_names_exist_and_take_options_keyword_only():
    for name in invlight.io.__all__:
        value = getattr(invlight.io, name)
        if not inspect.isfunction(value):
            continue
        assert (inspect.getdoc(value) or "").strip(), f"{name} has no docstring"
        parameters = inspect.signature(value).parameters.values()
        positional_defaults = [
            p.name for p in parameters
            if p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD) and p.default is not p.empty
        ]
        assert positional_defaults == [], name


# The layering of io and color (what they may import) is tests/test_architecture.py's.


def test_importing_io_loads_no_codec():
    code = (
        "import sys, invlight.io, invlight.geometry; "
        "print(sorted(m for m in ('cv2', 'OpenEXR', 'trimesh', 'PIL') if m in sys.modules))"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"


def test_importing_the_fit_loads_no_scipy():
    # SciPy costs about a second of start-up (ndimage, optimize, cluster): only the options that
    # use it (albedo="estimate" and its highlight cue) load it, not every `invlight fit`.
    code = "import sys, invlight.fit, invlight.cli.fit; invlight.fit.fit_lighting; print('scipy' in sys.modules)"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "False"
