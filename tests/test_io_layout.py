"""The file-I/O package: its aliases, its public names, and its place in the layering.

``invlight.images``, ``invlight.coeffio`` and ``invlight.fitio`` are deprecated aliases of
:mod:`invlight.io` (and :mod:`invlight.color`): every name they offer must be the very object of
its new home, so that old code gets the same functions, not copies that could drift.
"""

from __future__ import annotations

import importlib
import inspect
import subprocess
import sys
from pathlib import Path

import pytest

import invlight
import invlight.color
import invlight.io

from helpers import stub_exports

PACKAGE = Path(invlight.__file__).parent

ALIASES = {
    "invlight.images": [
        "ImageInfo", "IMAGE_SUFFIXES", "read_image", "read_image_with_info", "read_normal_map",
        "write_image", "write_exr", "write_hdr", "write_pfm", "write_png", "write_preview",
        "tonemap", "srgb_to_linear", "linear_to_srgb", "TONEMAP_METHODS",
    ],
    "invlight.coeffio": [
        "read_coefficients", "write_coefficients", "coefficients_document", "atomic_write",
        "load_npy",
    ],
    "invlight.fitio": ["FitInputs", "collect_image_paths", "read_fit_inputs", "read_mask", "parse_albedo"],
}

COLOR_NAMES = {"tonemap", "srgb_to_linear", "linear_to_srgb", "TONEMAP_METHODS"}


@pytest.mark.parametrize("alias", sorted(ALIASES))
def test_alias_modules_expose_the_objects_of_the_new_homes(alias):
    module = importlib.import_module(alias)
    names = ALIASES[alias]
    # Everything the alias lists is offered, and nothing the old module listed is lost.
    assert set(module.__all__) <= set(names)
    for name in names:
        home = invlight.color if name in COLOR_NAMES else invlight.io
        assert getattr(module, name) is getattr(home, name), f"{alias}.{name}"
    assert "deprecated alias" in module.__doc__.lower()


def test_coeffio_alias_keeps_the_format_constants():
    import invlight.coeffio as coeffio

    assert coeffio.FORMAT_NAME == invlight.io.COEFFICIENT_FORMAT == "invlight-sh"
    assert coeffio.FORMAT_VERSION == invlight.io.COEFFICIENT_FORMAT_VERSION == 1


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
        "import sys, invlight.io, invlight.geometry, invlight.images, invlight.coeffio, invlight.fitio; "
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
