"""invlight.interop without the peers' code: round trips, the documented formulas of the tools
that cannot run here (Unity, Filament, ARCore, ARKit), bad input, and the command line.

The checks against three.js, Babylon.js, @gltf-transform and glslang are in
tests/test_interop_peers.py.
"""

from __future__ import annotations

import json

import jax
import numpy as np
import pytest
from typer.testing import CliRunner

import invlight as il
from invlight import interop
from invlight.cli import app
from invlight.errors import InvlightError
from invlight.frames import frame_matrix

from helpers import random_lighting, unit_vectors

runner = CliRunner()


@pytest.fixture(scope="module")
def lighting():
    coeffs, normals = random_lighting(7, np.float64), unit_vectors(40, seed=7)
    return coeffs, normals


def _irradiance(coeffs, normals):
    with jax.enable_x64(True):
        return np.asarray(il.irradiance(coeffs, normals), np.float64)


def _in_frame(normals, frame):
    return normals @ frame_matrix(frame)  # d_frame = Fᵀ d_world


CASES = [(name, suffix) for name, spec in interop.TARGETS.items() if spec.importable
         for suffix in spec.suffixes]


@pytest.mark.parametrize("target, suffix", CASES)
def test_import_of_export_is_the_identity(lighting, tmp_path, target, suffix):
    coeffs, _ = lighting
    path = interop.export_lighting(tmp_path / f"light{suffix}", coeffs, target=target)
    back = interop.import_lighting(path, source=target)
    np.testing.assert_allclose(back, coeffs, rtol=0, atol=1e-12)


@pytest.mark.parametrize("frame", ["world", "rh01", "gltf", "unity"])
def test_a_frame_override_is_read_back(lighting, tmp_path, frame):
    coeffs, _ = lighting
    path = interop.export_lighting(tmp_path / "u.json", coeffs, target="unity", frame=frame)
    assert json.loads(path.read_text())["frame"] == frame
    np.testing.assert_allclose(interop.import_lighting(path, source="unity"), coeffs, atol=1e-12)


@pytest.mark.parametrize("target, suffix", [("gltf", ".glb"), ("filament", ".txt"), ("threejs", ".js")])
def test_a_frame_override_is_refused_where_the_file_cannot_record_it(lighting, target, suffix):
    coeffs, _ = lighting
    with pytest.raises(InvlightError, match="no place to record a frame"):
        interop.export_text(coeffs, target=target, suffix=suffix, frame="world")


def test_unity_shadesh9_of_the_seven_constants_is_e_over_pi(lighting):
    """UnityCG.cginc: ShadeSH9 = SHEvalLinearL0L1 + SHEvalLinearL2, i.e.
    dot(unity_SHA, (n, 1)) + dot(unity_SHB, n.xyzz * n.yzzx) + unity_SHC.rgb (n.x² − n.y²),
    in Unity's left-handed y-up frame; Unity multiplies it by the albedo: E/π."""
    coeffs, normals = lighting
    document = json.loads(interop.export_text(coeffs, target="unity"))
    constants = {k: np.asarray(v) for k, v in document["shader_constants"].items()}
    n = _in_frame(normals, "unity")
    n4 = np.concatenate([n, np.ones((len(n), 1))], axis=1)
    b = n[:, [0, 1, 2, 2]] * n[:, [1, 2, 2, 0]]
    shade = np.stack([n4 @ constants[f"unity_SHA{c}"] + b @ constants[f"unity_SHB{c}"] for c in "rgb"], axis=1)
    shade += constants["unity_SHC"][:3] * (n[:, 0] ** 2 - n[:, 1] ** 2)[:, None]
    np.testing.assert_allclose(shade, _irradiance(coeffs, normals) / np.pi, rtol=1e-7)


def test_unity_uniform_light_is_the_ambient_colour():
    """SphericalHarmonicsL2.AddAmbientLight(c) adds c to coefficient 0 only, and ShadeSH9 then
    returns c: uniform radiance c (L00 = 2√π c) must export as sh[rgb, 0] = c, all else 0."""
    colour = np.array([0.5, 1.0, 2.0])
    coeffs = np.zeros((9, 3))
    coeffs[0] = 2.0 * np.sqrt(np.pi) * colour
    sh = np.asarray(json.loads(interop.export_text(coeffs, target="unity"))["SphericalHarmonicsL2"])
    np.testing.assert_allclose(sh[:, 0], colour, rtol=1e-12)
    np.testing.assert_allclose(sh[:, 1:], 0.0, atol=1e-12)


def test_unity_shader_constants_alone_are_read_back(lighting, tmp_path):
    coeffs, _ = lighting
    document = json.loads(interop.export_text(coeffs, target="unity"))
    del document["SphericalHarmonicsL2"]
    path = tmp_path / "constants.json"
    path.write_text(json.dumps(document))
    np.testing.assert_allclose(interop.import_lighting(path, source="unity"), coeffs, atol=1e-12)


def test_filament_sh_txt_in_filaments_shader_formula_is_e_over_pi(lighting):
    """shaders/src/light_indirect.fs Irradiance_SphericalHarmonics:
    sh0 + sh1 y + sh2 z + sh3 x + sh4 yx + sh5 yz + sh6 (3z² − 1) + sh7 zx + sh8 (x² − y²),
    right-handed y-up; Filament multiplies it by the diffuse colour (1/π folded in)."""
    coeffs, normals = lighting
    text = interop.export_text(coeffs, target="filament")
    lines = text.splitlines()
    assert len(lines) == 9 and lines[0].endswith("// L00, irradiance, pre-scaled base")
    assert lines[1].endswith("// L1-1, irradiance, pre-scaled base")
    sh = np.array([[float(v) for v in line[1:line.index(")")].split(",")] for line in lines])
    x, y, z = _in_frame(normals, "gltf").T
    terms = np.stack([np.ones_like(x), y, z, x, y * x, y * z, 3 * z * z - 1, z * x, x * x - y * y], axis=1)
    np.testing.assert_allclose(terms @ sh, _irradiance(coeffs, normals) / np.pi, rtol=1e-7)


def test_arcore_coefficients_with_the_hello_ar_factors_give_e_over_pi(lighting):
    """ARCore's hello_ar sample (HelloArActivity.java, sphericalHarmonicFactors) multiplies the
    27 interleaved floats by these factors per coefficient and its shader evaluates
    Σ c_k (1, y, z, x, xy, yz, 3z² − 1, xz, x² − y²)_k times the albedo: E/π, OpenGL y-up."""
    coeffs, normals = lighting
    factors = np.array([0.282095, -0.325735, 0.325735, -0.325735, 0.273137, -0.273137,
                        0.078848, -0.273137, 0.136569])
    floats = np.asarray(json.loads(interop.export_text(coeffs, target="arcore"))["ambientSphericalHarmonics"])
    assert floats.shape == (27,)
    c = floats.reshape(9, 3) * factors[:, None]  # i / 3 is the coefficient: RGB interleaved
    x, y, z = _in_frame(normals, "gltf").T
    terms = np.stack([np.ones_like(x), y, z, x, x * y, y * z, 3 * z * z - 1, x * z, x * x - y * y], axis=1)
    np.testing.assert_allclose(terms @ c, _irradiance(coeffs, normals) / np.pi, rtol=1e-5)


def test_arkit_coefficients_are_three_planes_of_radiance(lighting):
    """ARKit's 27 floats are "separate red, green, and blue data planes" of 9 (Apple's
    ARDirectionalLightEstimate.sphericalHarmonicsCoefficients): plane c, evaluated in RH01's
    basis at y-up directions, is the radiance of channel c."""
    coeffs, normals = lighting
    floats = np.asarray(json.loads(interop.export_text(coeffs, target="arkit"))["sphericalHarmonicsCoefficients"])
    planes = floats.reshape(3, 9)
    with jax.enable_x64(True):
        radiance = np.asarray(il.sh_basis(normals)) @ coeffs
        tool = np.asarray(il.sh_basis(_in_frame(normals, "gltf"))) @ planes.T
    np.testing.assert_allclose(tool, radiance, rtol=1e-7)


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_gltf_carries_the_required_specular_cube_in_rgbd(lighting, tmp_path, suffix):
    """EXT_lights_image_based requires specularImages (PNG, RGBD when 4 channels): six 16 × 16
    faces of the 9-term radiance. Decoded as Babylon's fromRGBD (rgb^2.2 / a), they hold the
    radiance to the 8-bit precision; the centre of face +X, −X, +Y, … looks along that glTF axis."""
    import io

    import pygltflib
    from PIL import Image

    coeffs, _ = lighting
    path = interop.export_lighting(tmp_path / f"light{suffix}", coeffs, target="gltf")
    document = pygltflib.GLTF2.load(str(path))
    light = document.extensions[interop.GLTF_EXTENSION]["lights"][0]
    assert light["specularImageSize"] == 16 and len(light["specularImages"]) == 1
    blob = document.binary_blob() if suffix == ".glb" else document.get_data_from_buffer_uri(document.buffers[0].uri)
    faces = []
    for index in light["specularImages"][0]:
        view = document.bufferViews[document.images[index].bufferView]
        image = Image.open(io.BytesIO(blob[view.byteOffset:view.byteOffset + view.byteLength]))
        assert image.format == "PNG" and image.mode == "RGBA" and image.size == (16, 16)
        rgbd = np.asarray(image, np.float64) / 255.0
        faces.append(rgbd[..., :3] ** 2.2 / rgbd[..., 3:])
    faces = np.stack(faces)
    expected = interop.specular_faces(coeffs, "gltf")
    np.testing.assert_allclose(faces, expected, rtol=0.03)
    axes = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)
    with jax.enable_x64(True):
        along = np.asarray(il.sh_basis(axes @ frame_matrix("gltf").T)) @ coeffs
    centre = faces[:, 7:9, 7:9].mean(axis=(1, 2))
    np.testing.assert_allclose(centre, along, rtol=0.03)


# ------------------------------------------------------------------------------ bad input


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text) if isinstance(text, str) else path.write_bytes(text)
    return path


def test_a_file_of_another_tool_is_refused_saying_what_it_is(lighting, tmp_path):
    coeffs, _ = lighting
    unity = interop.export_lighting(tmp_path / "unity.json", coeffs, target="unity")
    with pytest.raises(InvlightError, match=r"unity\.json: a file of unity; expected Babylon"):
        interop.import_lighting(unity, source="babylon")
    glb = interop.export_lighting(tmp_path / "light.glb", coeffs, target="gltf")
    with pytest.raises(InvlightError, match=r"light\.glb: a binary glTF .* expected ARCore"):
        interop.import_lighting(glb, source="arcore")


def test_26_floats_are_refused(tmp_path):
    path = _write(tmp_path, "sh.json", json.dumps({"tool": "arcore", "ambientSphericalHarmonics": [0.1] * 26}))
    with pytest.raises(InvlightError, match=r"sh\.json: expected 27 floats .*got 26"):
        interop.import_lighting(path, source="arcore")
    dump = _write(tmp_path, "sh.txt", " ".join(["0.1"] * 26))
    with pytest.raises(InvlightError, match=r"sh\.txt: expected 27 floats .*got 26"):
        interop.import_lighting(dump, source="arkit")


def test_nan_is_refused(tmp_path):
    values = ["0.1"] * 27
    values[4] = "nan"
    path = _write(tmp_path, "sh.txt", ", ".join(values))
    with pytest.raises(InvlightError, match=r"sh\.txt: value 4 is nan"):
        interop.import_lighting(path, source="arcore")
    with pytest.raises(InvlightError, match="NaN or Inf"):
        interop.export_text(np.full((9, 3), np.nan), target="threejs")


def test_a_gltf_without_the_extension_is_refused(tmp_path):
    import pygltflib

    plain = pygltflib.GLTF2(asset=pygltflib.Asset(version="2.0"), scenes=[pygltflib.Scene(nodes=[])], scene=0)
    path = _write(tmp_path, "plain.gltf", plain.gltf_to_json())
    with pytest.raises(InvlightError, match=r"plain\.gltf: a glTF file without the EXT_lights_image_based"):
        interop.import_lighting(path, source="gltf")


def test_cmgen_output_that_is_not_pre_scaled_is_refused(lighting, tmp_path):
    coeffs, _ = lighting
    text = interop.export_text(coeffs, target="filament").replace(", pre-scaled base", "")
    path = _write(tmp_path, "sh.txt", text)
    with pytest.raises(InvlightError, match=r"sh\.txt: line 1 is not pre-scaled .*--sh-shader"):
        interop.import_lighting(path, source="filament")


# ------------------------------------------------------------------------------ command line


def test_cli_export_and_import(lighting, tmp_path):
    coeffs, _ = lighting
    source = il.write_coefficients(tmp_path / "c.json", coeffs)
    result = runner.invoke(app, ["export", str(source), "--to", "gltf", "-o", str(tmp_path / "light.glb")])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["import", str(tmp_path / "light.glb"), "--from", "gltf", "-o", str(tmp_path / "back.json")])
    assert result.exit_code == 0, result.output
    back, document = il.read_coefficients(tmp_path / "back.json", with_document=True)
    assert document["frame"] == "world" and document["source"].endswith("light.glb")
    np.testing.assert_allclose(back, coeffs, atol=1e-12)


@pytest.mark.parametrize("arguments, message, code", [
    (["import", "{tmp}/sh.json", "--from", "arcore", "-o", "{tmp}/out.json"], "expected 27 floats", 1),
    (["import", "{tmp}/sh.json", "--from", "glsl", "-o", "{tmp}/out.json"], "export-only", 2),  # not a --from value
    (["export", "{tmp}/c.json", "--to", "unity", "-o", "{tmp}/out.txt"], "a unity file ends in .json", 1),
    (["export", "{tmp}/c.json", "--to", "vray", "-o", "{tmp}/out.json"], "--to must be one of", 2),
])
def test_cli_bad_input_is_one_line_and_no_file(lighting, tmp_path, arguments, message, code):
    coeffs, _ = lighting
    il.write_coefficients(tmp_path / "c.json", coeffs)
    (tmp_path / "sh.json").write_text(json.dumps([0.5] * 26))
    result = runner.invoke(app, [a.format(tmp=tmp_path) for a in arguments])
    assert result.exit_code == code
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("invlight: error:") and message in lines[0]
    assert not list(tmp_path.glob("out.*"))
