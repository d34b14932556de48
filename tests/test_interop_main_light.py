"""ARCore / ARKit exports carrying the main light of a directional-model coefficient file.

The coefficient files are written by hand through invlight's writer (no fit is compiled): K
distant lights I_k δ(ω′ − ω_k) plus a linear ambient A_lm, whose "coefficients" are the SH
projection Σ_k I_k Y_lm(ω_k) + A_lm (docs/conventions.md, "Coefficient files"). The reference
irradiance is the model's exact one, Σ_k I_k max(0, n·ω_k) + Σ_lm Â_l A_lm Y_lm(n), computed here
from the lights and ambient directly.
"""

from __future__ import annotations

import json
import re

import jax
import numpy as np
import pytest
from typer.testing import CliRunner

import invlight as il
from invlight import interop
from invlight.cli import app
from invlight.errors import InvlightError
from invlight.frames import frame_matrix

runner = CliRunner()

#: hello_ar's HelloArActivity.sphericalHarmonicFactors (coefficient i / 3 of the 27 floats).
HELLO_AR_FACTORS = np.array([0.282095, -0.325735, 0.325735, -0.325735, 0.273137, -0.273137,
                             0.078848, -0.273137, 0.136569])
#: Rec. 709 luminance weights (ITU-R BT.709-6 item 3.2).
REC709 = np.array([0.2126, 0.7152, 0.0722])


def _unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


def _basis(directions):
    with jax.enable_x64(True):
        return np.asarray(il.sh_basis(np.asarray(directions, np.float64)), np.float64)


def _model(directions, intensities, ambient):
    """The "coefficients" of the model: Σ_k I_k Y(ω_k) + A (A padded to 9 rows)."""
    coeffs = np.zeros((9, 3))
    coeffs[: len(ambient)] = ambient
    for direction, intensity in zip(directions, intensities):
        coeffs += np.outer(_basis(direction), intensity)
    return coeffs


def _exact_irradiance(directions, intensities, ambient, normals):
    """Σ_k I_k max(0, n·ω_k) + Σ Â_l A_lm Y_lm(n), Â_0 = π, Â_1 = 2π/3 (l ≤ 1: exact)."""
    value = np.zeros((len(normals), 3))
    for direction, intensity in zip(directions, intensities):
        value += np.maximum(0.0, normals @ direction)[:, None] * intensity
    scale = np.array([np.pi, 2 * np.pi / 3, 2 * np.pi / 3, 2 * np.pi / 3])[: len(ambient)]
    return value + _basis(normals)[:, : len(ambient)] @ (scale[:, None] * ambient)


def _write_model(path, frame, directions, intensities, ambient):
    lights = [{"type": "directional", "direction": list(d), "intensity": list(i),
               "direction_error_degrees": 0.1, "intensity_error": [0.01] * 3}
              for d, i in zip(np.asarray(directions).tolist(), np.asarray(intensities).tolist())]
    lights.append({"type": "ambient", "model": "linear", "coefficients": np.asarray(ambient).tolist(),
                   "coefficient_errors": [[0.0] * 3] * len(ambient)})
    coeffs = _model(directions, intensities, ambient)
    return il.write_coefficients(path, coeffs, frame=frame, metadata={"lights": lights}), coeffs


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(13)
    ambient = np.array([[0.9, 0.8, 0.7], [0.05, -0.02, 0.03], [0.1, 0.12, 0.08], [-0.04, 0.0, 0.02]])
    normals = rng.normal(size=(64, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return ambient, normals


def _export(tmp_path, source, target):
    out = tmp_path / f"{target}.json"
    result = runner.invoke(app, ["export", str(source), "--to", target, "-o", str(out)])
    assert result.exit_code == 0, result.output
    return out, json.loads(out.read_text())


@pytest.mark.parametrize("frame", ["world", "rh01", "unity"])
def test_arcore_ambient_plus_main_light_in_hello_ars_shader_is_the_models_irradiance(scene, tmp_path, frame):
    """hello_ar's environmental_hdr.frag: Pbr_CalculateMainLightRadiance gives diffuse/π ·
    u_LightIntensity · clamp(n·l, 0, 1), l the world mainLightDirection unchanged (towards the
    light: it is the L of the halfway vector normalize(view + light)), and
    Pbr_CalculateDiffuseEnvironmentalRadiance gives max(Σ c_k poly_k(n), 0) · diffuse, c_k the
    27 floats × sphericalHarmonicFactors (E/π): their sum is albedo · E_model/π."""
    ambient, normals = scene
    direction = _unit([0.4, -0.3, 0.85])  # in the file's frame
    intensity = np.array([2.0, 1.7, 1.2])
    source, _ = _write_model(tmp_path / "c.json", frame, [direction], [intensity], ambient)
    _, document = _export(tmp_path, source, "arcore")
    assert document["frame"] == "gltf"
    c = np.asarray(document["ambientSphericalHarmonics"]).reshape(9, 3) * HELLO_AR_FACTORS[:, None]
    light_dir, light_intensity = np.asarray(document["mainLightDirection"]), np.asarray(document["mainLightIntensity"])
    n_file = normals @ frame_matrix(frame)  # the normals in the file's frame: Fᵀ n_world
    n_gl = normals @ frame_matrix("gltf")  # and in ARCore's OpenGL world
    x, y, z = n_gl.T
    poly = np.stack([np.ones_like(x), y, z, x, x * y, y * z, 3 * z * z - 1, x * z, x * x - y * y], axis=1)
    shaded = (np.maximum(poly @ c, 0.0)
              + np.clip(n_gl @ light_dir, 0.0, 1.0)[:, None] * light_intensity / np.pi)
    expected = _exact_irradiance([direction], [intensity], ambient, n_file) / np.pi
    # 1e-5: hello_ar's factors are printed to 6 digits
    np.testing.assert_allclose(shaded, expected, rtol=1e-5)
    np.testing.assert_allclose(light_intensity, intensity, rtol=0, atol=0)
    # the ambient is the rest: the model's projection minus I·Y(ω), i.e. A_lm alone here
    back = interop.from_tool_values(np.asarray(document["ambientSphericalHarmonics"]).reshape(9, 3), target="arcore")
    expected_ambient = np.zeros((9, 3))
    expected_ambient[:4] = ambient
    with jax.enable_x64(True):
        expected_ambient = np.asarray(il.change_frame(expected_ambient, source=frame, target="world"))
    np.testing.assert_allclose(back, expected_ambient, atol=1e-12)


def test_the_strongest_light_by_luminance_is_the_main_light(scene, tmp_path):
    """K = 3: light 1 (green 1.2, luminance 0.86) beats light 0 (red 3, luminance 0.64, the
    largest channel) and light 2; ARKit writes the same light, its intensity Rec. 709 luminance."""
    ambient, _ = scene
    directions = [_unit([1, 0, 0.2]), _unit([-0.2, 0.5, 0.8]), _unit([0, -1, 0.3])]
    intensities = [np.array([3.0, 0.0, 0.0]), np.array([0.0, 1.2, 0.0]), np.array([0.5, 0.5, 0.5])]
    source, coeffs = _write_model(tmp_path / "c.json", "world", directions, intensities, ambient)
    gl = frame_matrix("gltf").T @ directions[1]
    _, arcore = _export(tmp_path, source, "arcore")
    np.testing.assert_allclose(arcore["mainLightDirection"], gl, atol=1e-15)
    np.testing.assert_allclose(arcore["mainLightIntensity"], intensities[1], atol=0)
    _, arkit = _export(tmp_path, source, "arkit")
    np.testing.assert_allclose(arkit["primaryLightDirection"], gl, atol=1e-15)
    assert arkit["primaryLightIntensity"] == pytest.approx(0.7152 * 1.2, rel=1e-15)
    # ARKit's harmonics are the whole lighting (Apple: they "represent the influence of multiple
    # light sources"): the model's projection, unchanged
    planes = np.asarray(arkit["sphericalHarmonicsCoefficients"]).reshape(3, 9).T
    np.testing.assert_allclose(interop.from_tool_values(planes, target="arkit"), coeffs, atol=1e-12)
    # ARCore's ambient keeps the other two lights: ambient + light 1 is the whole projection again
    values = np.asarray(arcore["ambientSphericalHarmonics"]).reshape(9, 3)
    rest = interop.from_tool_values(values, target="arcore")
    np.testing.assert_allclose(rest + np.outer(_basis(directions[1]), intensities[1]), coeffs, atol=1e-12)


@pytest.mark.parametrize("target", ["arcore", "arkit"])
def test_import_of_export_with_a_main_light_is_the_identity(scene, tmp_path, target):
    ambient, _ = scene
    direction, intensity = _unit([0.3, 0.6, -0.2]), np.array([1.5, 1.1, 0.9])
    source, coeffs = _write_model(tmp_path / "c.json", "rh01", [direction], [intensity], ambient)
    out, _ = _export(tmp_path, source, target)
    result = runner.invoke(app, ["import", str(out), "--from", target, "-o", str(tmp_path / "back.json")])
    assert result.exit_code == 0, result.output
    back, document = il.read_coefficients(tmp_path / "back.json", with_document=True)
    world = frame_matrix("rh01") @ direction
    with jax.enable_x64(True):
        world_coeffs = np.asarray(il.change_frame(coeffs, source="rh01", target="world"))
    np.testing.assert_allclose(back, world_coeffs, atol=1e-12)  # the sum again
    (light,) = il.io.read_lights(tmp_path / "back.json", document)
    np.testing.assert_allclose(light["direction"], world, atol=1e-15)
    # ARKit stores one scalar: it comes back grey, Rec. 709 luminance in every channel
    expected = intensity if target == "arcore" else np.full(3, REC709 @ intensity)
    np.testing.assert_allclose(light["intensity"], expected, rtol=1e-15)


def test_a_file_without_lights_exports_no_main_light(scene, tmp_path):
    ambient, _ = scene
    coeffs = _model([], [], ambient)
    source = il.write_coefficients(tmp_path / "c.json", coeffs)
    for target in ("arcore", "arkit"):
        _, document = _export(tmp_path, source, target)
        key = "ambientSphericalHarmonics" if target == "arcore" else "sphericalHarmonicsCoefficients"
        assert set(document) == {"tool", "frame", "layout", key}
        assert json.dumps(document, indent=1) + "\n" == interop.export_text(coeffs, target=target)
    coeffs_back, light = interop.import_lighting(tmp_path / "arcore.json", source="arcore", with_light=True)
    assert light is None
    np.testing.assert_allclose(coeffs_back, coeffs, atol=1e-12)


@pytest.mark.parametrize("direction, message", [
    ([0.0, 0.0, 2.0], r"c\.json: lights\[0\]\.direction must be a unit vector .*length 2"),
    ([float("nan"), 0.0, 1.0], r"c\.json: lights\[0\]\.direction contains NaN or Inf"),
    ([0.0, 1.0], r"c\.json: lights\[0\]\.direction must be 3 numbers"),
])
def test_cli_bad_light_direction_is_one_line_and_no_file(tmp_path, direction, message):
    document = il.io.coefficients_document(np.eye(9, 3), metadata={
        "lights": [{"type": "directional", "direction": direction, "intensity": [1.0, 1.0, 1.0]}]})
    (tmp_path / "c.json").write_text(json.dumps(document))  # allow_nan: a hand-edited file
    result = runner.invoke(app, ["export", str(tmp_path / "c.json"), "--to", "arcore", "-o", str(tmp_path / "out.json")])
    assert result.exit_code == 1
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("invlight: error:"), result.output
    assert re.search(message, lines[0]), lines[0]
    assert not list(tmp_path.glob("out.*"))


def test_an_ar_file_with_a_bad_main_light_is_refused(tmp_path):
    floats = [0.1] * 27
    cases = [
        ({"mainLightDirection": [0, 0, 3], "mainLightIntensity": [1, 1, 1]}, r"a\.json: .*unit vector .*length 3"),
        ({"mainLightDirection": [0, float("nan"), 1], "mainLightIntensity": [1, 1, 1]}, r"a\.json: .*3 finite numbers"),
        ({"mainLightDirection": [0, 0, 1]}, r"a\.json: mainLightDirection without mainLightIntensity"),
        ({"mainLightDirection": [0, 0, 1], "mainLightIntensity": 2.0}, r"a\.json: mainLightIntensity must be 3 numbers"),
    ]
    for fields, message in cases:
        path = tmp_path / "a.json"
        path.write_text(json.dumps({"tool": "arcore", "ambientSphericalHarmonics": floats, **fields}))
        with pytest.raises(InvlightError, match=message):
            interop.import_lighting(path, source="arcore")
    path.write_text(json.dumps({"tool": "arkit", "sphericalHarmonicsCoefficients": floats,
                                "primaryLightDirection": [0, 1, 0], "primaryLightIntensity": [1, 1, 1]}))
    with pytest.raises(InvlightError, match=r"a\.json: primaryLightIntensity must be one number"):
        interop.import_lighting(path, source="arkit")
    with pytest.raises(InvlightError, match="only arcore, arkit files carry a main light"):
        interop.export_text(np.eye(9, 3), target="unity", light={"direction": [0, 0, 1], "intensity": [1, 1, 1]})


def test_other_targets_export_the_whole_projection_of_a_file_with_lights(scene, tmp_path):
    """Only ARCore and ARKit have a main-light field: the others write the file's coefficients
    (the whole model, lights included) exactly as for a file without lights."""
    ambient, _ = scene
    source, coeffs = _write_model(tmp_path / "c.json", "world", [_unit([0, 1, 1])], [np.ones(3)], ambient)
    result = runner.invoke(app, ["export", str(source), "--to", "unity", "-o", str(tmp_path / "u.json")])
    assert result.exit_code == 0, result.output
    assert (tmp_path / "u.json").read_text() == interop.export_text(coeffs, target="unity")
