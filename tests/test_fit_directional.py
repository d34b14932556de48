"""model=Directional(count, ambient): distant lights + ambient (invlight.fit._directional).

Checks: a brute-force sun + sky render gives the sun's direction within 1°; exact renders of two
lights are recovered; the SH projection is Σ I Y(ω) + A (an independent sh_basis evaluation);
per-image fits with unknown albedo; a robust loss ignores highlights that bias least squares;
gradients (an exact property: d/dt of the intensities of t·images at t = 1 is the intensities);
coefficient files keep the SH projection and gain "lights"; bad options are InvlightErrors.
Each distinct configuration compiles an optimistix program (tens of seconds on a loaded
machine), so the tests share a few fits.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import sphere_normals  # float32, +z towards the camera
from invlight.envmap import pixel_directions, solid_angles
from invlight.errors import InvlightError
from invlight.fit import FALLBACKS, Albedo, Cauchy, FitResult, Ridge, Solver, fit_lighting
from invlight.io import read_coefficients, write_coefficients
from invlight.lights import Directional
from invlight.render import render_image
from invlight.sh import sh_basis
from invlight.synth import add_sun


def angle_degrees(a, b):
    a = np.asarray(a, np.float64) / np.linalg.norm(a)
    b = np.asarray(b, np.float64) / np.linalg.norm(b)
    return float(np.degrees(np.arccos(np.clip(a @ b, -1, 1))))


def point_lights_render(normals, directions, intensities, ambient_irradiance, albedo=1.0):
    """a/π (Σ I max(0, n·ω) + E_ambient), 0 on the background (the model, written directly)."""
    valid = np.any(normals != 0, axis=-1)
    shade = sum(np.maximum(normals @ d, 0)[..., None] * np.asarray(i) for d, i in zip(directions, intensities))
    image = np.asarray(albedo) * (shade + np.asarray(ambient_irradiance)) / np.pi
    return np.where(valid[..., None], image, 0).astype(np.float32)


@pytest.mark.slow
def test_sun_and_sky_brute_force_gives_the_sun_within_one_degree():
    shape = (64, 128)
    directions = np.asarray(pixel_directions(shape, "latlong"), np.float64)
    up = np.nan_to_num(directions[..., 1])
    # A bluish sky brighter towards the zenith, zero below the horizon (not of order 1: its
    # l >= 2 part is model error here, the reason for the 1° tolerance).
    sky = ((0.15 + 0.1 * np.clip(up, 0, None)) * (up > -0.2))[..., None] * np.array([0.6, 0.8, 1.0])
    sun = np.array([0.5, 0.4, 0.75]) / np.linalg.norm([0.5, 0.4, 0.75])
    envmap, _ = add_sun(sky.astype(np.float32), "latlong", direction=sun, irradiance=[3.0, 2.7, 2.2],
                        angular_radius=2.0)
    # The painted sun covers whole pixels: its true direction is their radiance-weighted mean.
    weights = np.asarray(solid_angles(shape, "latlong"))[..., None] * (envmap - sky)
    true_sun = np.nansum(weights[..., 1:2] * np.nan_to_num(directions), axis=(0, 1))
    normals = sphere_normals(40)
    image = np.asarray(render_image(envmap, normals, format="latlong"), np.float32)  # eq 1, brute force
    result = fit_lighting(image, normals, model=Directional(ambient="linear"))
    assert isinstance(result, FitResult)
    assert bool(result.success), result.message
    error = angle_degrees(result.params["directions"][0], true_sun)
    assert error < 1.0, error
    # The sun's irradiance (3.0, 2.7, 2.2) within 3% (the sky's l >= 2 part again).
    np.testing.assert_allclose(result.params["intensities"][0], [3.0, 2.7, 2.2], rtol=0.03)


@pytest.fixture(scope="module")
def two_lights():
    normals = sphere_normals(32)
    directions = [np.array([0.3, 0.2, 0.93]), np.array([-0.6, 0.1, 0.79])]
    directions = [d / np.linalg.norm(d) for d in directions]
    intensities = [np.array([2.0, 1.6, 1.2]), np.array([0.7, 0.8, 1.0])]
    ambient = np.array([0.3, 0.35, 0.4])  # irradiance of a constant radiance A00: E = √π/2 · A00
    image = point_lights_render(normals, directions, intensities, ambient)
    noise = np.random.default_rng(0).normal(0, 1e-3, image.shape).astype(np.float32)
    image = np.where(image > 0, image + noise, 0).astype(np.float32)  # 0.3-1% of the pixel values
    result = fit_lighting(image, normals, model=Directional(2))
    return normals, directions, intensities, ambient, image, result


@pytest.mark.slow
def test_two_exact_lights_are_recovered(two_lights):
    normals, directions, intensities, ambient, image, result = two_lights
    assert bool(result.success), result.message
    found = np.asarray(result.params["directions"])
    pairs = [(0, 0), (1, 1)] if angle_degrees(found[0], directions[0]) < 5 else [(0, 1), (1, 0)]
    for fitted, true in pairs:
        assert angle_degrees(found[fitted], directions[true]) < 0.05
        # Noise 1e-3: within 4 standard errors, and those are small (< 0.3% of the intensity).
        error = np.abs(np.asarray(result.params["intensities"][fitted]) - intensities[true])
        standard_error = np.asarray(result.param_errors["intensities"][fitted])
        assert np.all(error < 4 * standard_error), (error, standard_error)
        assert np.all(standard_error < 3e-3 * intensities[true])
    np.testing.assert_allclose(np.asarray(result.params["ambient"][0]) * np.sqrt(np.pi) / 2, ambient, rtol=1e-2)
    assert np.all(np.asarray(result.param_errors["directions"]) < 0.05)
    assert int(result.fallback) == 0 and FALLBACKS[0] == "none"


@pytest.mark.slow
def test_sh_projection_and_coefficient_file(two_lights, tmp_path):
    _, _, _, _, _, result = two_lights
    directions = np.asarray(result.params["directions"], np.float64)
    # Independent evaluation: a delta light's radiance coefficients are I Y_lm(ω).
    expected = np.asarray(sh_basis(jnp.asarray(directions), order=2), np.float64).T @ np.asarray(result.params["intensities"])
    expected[0] += np.asarray(result.params["ambient"][0])
    np.testing.assert_allclose(result.coeffs, expected, rtol=1e-5, atol=1e-6)
    path = write_coefficients(tmp_path / "lights.json", np.asarray(result.coeffs),
                              metadata={"lights": result.lights(), "fit": result.statistics()})
    np.testing.assert_allclose(read_coefficients(path), expected, rtol=1e-5, atol=1e-6)
    document = json.loads(path.read_text())
    assert [entry["type"] for entry in document["lights"]] == ["directional", "directional", "ambient"]
    assert np.allclose(document["lights"][0]["direction"], directions[0])
    assert document["fit"]["fallback"] == "none" and document["fit"]["model"] == "directional"
    assert "light 1: direction" in str(result)


@pytest.mark.slow
def test_per_image_unknown_albedo_robust_and_gradient():
    normals = sphere_normals(32)
    valid = np.any(normals != 0, axis=-1)
    lights = [np.array([0.2, -0.3, 0.93]), np.array([-0.4, 0.5, 0.77])]
    lights = [d / np.linalg.norm(d) for d in lights]
    albedo = np.array([0.5, 0.6, 0.7])
    images = np.stack([point_lights_render(normals, [d], [np.array([1.0, 1.0, 1.0])], 0.1, albedo) for d in lights])
    # Highlights: a bright blob around each light's mirror direction (what a shiny ball shows).
    for image, light in zip(images, lights):
        half = light + np.array([0, 0, 1.0])
        half /= np.linalg.norm(half)
        image[(normals @ half > 0.97) & valid] += 0.6
    # Noise (1% of the mean value) gives the robust loss a scale.
    noise = np.random.default_rng(1).normal(0, 2e-3, images.shape).astype(np.float32)
    images = np.where(valid[..., None], images + noise, 0).astype(np.float32)
    plain = fit_lighting(images, normals, model=Directional(), per_image=True, albedo=Albedo(known=False))
    robust = fit_lighting(images, normals, model=Directional(), per_image=True, albedo=Albedo(known=False),
                          loss=Cauchy())
    assert robust.scale_ambiguous and "albedo unknown" in robust[0].verdict()
    for i, light in enumerate(lights):
        assert bool(robust.success[i]), robust[i].message
        assert angle_degrees(robust.params["directions"][i, 0], light) < 0.3, (robust.fallback, robust.robust_scale)
        # The unknown albedo scale rides on the intensity: albedo × I = albedo here.
        np.testing.assert_allclose(robust.params["intensities"][i, 0], albedo, rtol=0.01)
        assert angle_degrees(plain.params["directions"][i, 0], light) > 2 * angle_degrees(robust.params["directions"][i, 0], light)

    # Gradients: the intensities scale with the images, the directions do not, so at t = 1
    # d/dt Σ I(t v) = Σ I and d/dt ω(t v) = 0 (exact; implicit differentiation through LM).
    def intensities_of(t):
        return jnp.sum(fit_lighting(t * jnp.asarray(images[0]), normals, model=Directional()).params["intensities"])

    def direction_of(t):
        return fit_lighting(t * jnp.asarray(images[0]), normals, model=Directional()).params["directions"][0, 0]

    value, slope = jax.value_and_grad(intensities_of)(1.0)
    np.testing.assert_allclose(slope, value, rtol=1e-3)
    assert abs(float(jax.grad(direction_of)(1.0))) < 1e-3


@pytest.mark.slow
def test_a_negative_ambient_is_held_at_zero_in_its_channel_only():
    # Channel 0 has an unphysical negative offset (an ambient of negative radiance), channels 1
    # and 2 a real ambient; float32, 32², default options: the CLI test's compiled program.
    normals = sphere_normals(32)
    valid = np.any(normals != 0, axis=-1)
    light = np.array([0.3, 0.2, 0.9]) / np.linalg.norm([0.3, 0.2, 0.9])
    image = point_lights_render(normals, [light], [np.array([1.0, 0.9, 0.8])], np.array([-0.05, 0.1, 0.15]))
    result = fit_lighting(image, normals, model=Directional())
    assert bool(result.success), result.message
    ambient, errors = np.asarray(result.params["ambient"][0]), np.asarray(result.param_errors["ambient"][0])
    assert ambient[0] == 0.0 and errors[0] == 0.0
    assert np.all(ambient[1:] > 0) and np.all(errors[1:] > 0)
    # At the returned direction the linear parameters are numpy's least squares: channel 0
    # without the ambient column, channels 1 and 2 with it (E = I max(0, n·ω) + √π/2 A00).
    n, v = normals[valid].astype(np.float64), image[valid].astype(np.float64)
    cosine = np.maximum(n @ np.asarray(result.params["directions"][0], np.float64), 0.0) / np.pi
    alone, *_ = np.linalg.lstsq(cosine[:, None], v[:, 0], rcond=None)
    np.testing.assert_allclose(result.params["intensities"][0, 0], alone[0], rtol=2e-3)
    with_ambient, *_ = np.linalg.lstsq(np.stack([cosine, np.full_like(cosine, 0.5 / np.sqrt(np.pi))], 1), v[:, 1:],
                                       rcond=None)
    np.testing.assert_allclose(result.params["intensities"][0, 1:], with_ambient[0], rtol=2e-3)
    np.testing.assert_allclose(ambient[1:], with_ambient[1], rtol=2e-2)


@pytest.mark.slow
def test_float32_inputs_with_x64_enabled_are_solved_in_float64():
    # With jax_enable_x64 on, optimistix's Levenberg–Marquardt keeps its step size in float64;
    # float32 parameters then made lineax refuse the damped system ("vector and operator
    # structures do not match"). The fit now runs in float64 and recovers the light exactly.
    normals = sphere_normals(16)
    light = np.array([0.3, 0.2, 0.9]) / np.linalg.norm([0.3, 0.2, 0.9])
    image = point_lights_render(normals, [light], [np.array([1.0, 0.8, 0.6])], np.zeros(3))
    assert image.dtype == np.float32
    with jax.enable_x64(True):
        result = fit_lighting(image, normals, model=Directional(ambient="none"), solver=Solver(starts=1))
    assert bool(result.success), result.message
    assert result.params["directions"].dtype == np.float64
    assert angle_degrees(result.params["directions"][0], light) < 1e-3
    np.testing.assert_allclose(result.params["intensities"][0], [1.0, 0.8, 0.6], rtol=1e-4)


def test_bad_options_are_clear_errors():
    normals = sphere_normals(8)
    image = np.zeros((8, 8, 3), np.float32)
    with pytest.raises(InvlightError, match=r"Directional\(count\) takes an integer count >= 1 of lights; got 0"):
        fit_lighting(image, normals, model=Directional(0))
    with pytest.raises(InvlightError, match=r"Directional\(ambient\) must be one of constant, linear, none; got 'sky'"):
        fit_lighting(image, normals, model=Directional(ambient="sky"))
    with pytest.raises(InvlightError, match=r"fit_lighting\(model=\.\.\.\) takes LightModel .*got 'spot'"):
        fit_lighting(image, normals, model="spot")
    with pytest.raises(InvlightError, match=r"model=Directional\(\.\.\.\) does not take priors"):
        fit_lighting(image, normals, model=Directional(), priors=Ridge(0.1))


@pytest.mark.slow
def test_cli_model_directional_writes_lights_and_the_sh_projection(tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from invlight.cli import app
    from invlight.io import write_exr

    monkeypatch.setenv("INVLIGHT_COMPILATION_CACHE", "")
    normals = sphere_normals(32)
    light = np.array([0.2, -0.3, 0.93]) / np.linalg.norm([0.2, -0.3, 0.93])
    image = point_lights_render(normals, [light], [np.array([1.0, 0.9, 0.8])], np.array([0.2, 0.2, 0.2]))
    write_exr(tmp_path / "photo.exr", image)
    np.save(tmp_path / "normals.npy", normals)
    runner = CliRunner()
    output = tmp_path / "light.json"
    result = runner.invoke(app, ["fit", str(tmp_path / "photo.exr"), str(tmp_path / "normals.npy"), "-o", str(output),
                                 "--model", "directional"])
    assert result.exit_code == 0, result.output
    document = json.loads(output.read_text())
    assert angle_degrees(document["lights"][0]["direction"], light) < 0.05
    assert document["fit"]["model"] == "directional" and "--model directional" in document["command"]
    coeffs = read_coefficients(output)
    expected = np.asarray(sh_basis(jnp.asarray(document["lights"][0]["direction"]), order=2))[:, None] * np.asarray(
        document["lights"][0]["intensity"])
    expected[0] += np.asarray(document["lights"][1]["coefficients"][0])
    np.testing.assert_allclose(coeffs, expected, rtol=1e-4, atol=1e-6)
    assert "light 0: direction" in result.stdout
    refused = runner.invoke(app, ["fit", str(tmp_path / "photo.exr"), str(tmp_path / "normals.npy"), "-o",
                                  str(tmp_path / "x.json"), "--model", "directional", "--residuals", str(tmp_path / "r.exr")])
    assert refused.exit_code == 1 and "--residuals is an option of --model sh" in refused.output
    assert not (tmp_path / "x.json").exists()
