"""Statistical behaviour of fit_lighting on realistic data.

- Real environment maps, irradiance by brute force (eq 1, no truncation), normals covering the
  sphere: the fit recovers the prefiltered (eq 10) coefficients and the 9-term irradiance.
- One view, 8-bit sRGB, sensor noise and clipped highlights, over many seeds (one vmapped
  per-image fit): the documented accuracy, and standard errors that match the actual errors.
"""

from __future__ import annotations

import numpy as np
import pytest

import invlight as il
from invlight.color import srgb_to_linear
from invlight.fit import Selection, fit_lighting, sphere_grid
from invlight.sensor import quantize_codes

from helpers import multiview, render, sphere_view

# --- brute-force renderings of real maps ------------------------------------------------


def _brute_force_fit(envmap, format):
    from invlight.prefiltering import brute_force_irradiance, prefilter

    truth = np.asarray(prefilter(envmap, format=format), np.float64)
    normals = multiview(32)  # six views: every direction of the sphere is seen
    used = np.any(normals != 0, axis=-1)
    irradiance = np.zeros(normals.shape, np.float32)
    irradiance[used] = np.asarray(brute_force_irradiance(envmap, normals[used], format=format))
    images = irradiance / np.pi  # white Lambertian sphere: value = E/π
    result = fit_lighting(images, normals)
    assert bool(result.success), result.message
    coeffs = np.asarray(result.coeffs, np.float64)
    grid = sphere_grid()
    exact = np.asarray(brute_force_irradiance(envmap, grid.astype(np.float32), format=format), np.float64)
    fitted = np.asarray(il.irradiance(coeffs, grid), np.float64)
    prefiltered = np.asarray(il.irradiance(truth, grid), np.float64)
    mean = np.mean(exact, axis=0)
    return {
        "coefficient_error": np.max(np.abs(coeffs - truth)) / truth[0].max(),
        # recovered vs prefiltered 9-term irradiance (what the fit should reproduce)
        "fit_vs_prefiltered": np.max(np.sqrt(np.mean((fitted - prefiltered) ** 2, axis=0)) / mean),
        # both vs the exact irradiance: the paper's ~1% truncation error
        "fit_vs_exact": np.max(np.mean(np.abs(fitted - exact), axis=0) / mean),
        "prefiltered_vs_exact": np.max(np.mean(np.abs(prefiltered - exact), axis=0) / mean),
    }


def test_bundled_map_rendered_by_brute_force_is_recovered():
    from invlight.io import read_envmap
    from invlight.synth import bundled_envmap_path

    envmap, format = read_envmap(bundled_envmap_path())  # Venice sunset, 128 × 64 (CC0), a sun and a sky
    errors = _brute_force_fit(envmap, format)
    # Six views sample the sphere almost evenly, so the l >= 4 part of E (which Â_l leaves
    # small) barely leaks into the 9 coefficients: 0.5% of L00 at most.
    assert errors["coefficient_error"] < 5e-3, errors
    # Recovered vs prefiltered 9-term irradiance: well under the paper's ~1% (measured 0.11%).
    assert errors["fit_vs_prefiltered"] < 2e-3, errors
    # Against the exact irradiance the fit is as good as the prefiltered truth (truncation).
    assert errors["fit_vs_exact"] < errors["prefiltered_vs_exact"] + 2e-3, errors
    assert errors["prefiltered_vs_exact"] < 0.03, errors


@pytest.mark.shared_data
@pytest.mark.slow
@pytest.mark.parametrize("name", ["grace_latlong.exr", "StageEnvLatLong.exr"])
def test_shared_maps_rendered_by_brute_force_are_recovered(shared_data, name):
    from invlight.io import read_envmap
    from invlight.synth import downsample_latlong

    path = shared_data / "envmaps" / name
    if not path.exists():
        pytest.skip(f"{name} not in shared data")
    image, format = read_envmap(path)
    if format == "latlong":
        while image.shape[0] > 128:  # keep the brute force quick; the integral is preserved
            image = downsample_latlong(image, 2)
    errors = _brute_force_fit(np.asarray(image, np.float32), format)
    assert errors["coefficient_error"] < 1e-2, errors
    # Measured: Grace 0.27%, Stage 0.19% (RMS over the sphere, relative to the mean).
    assert errors["fit_vs_prefiltered"] < 4e-3, errors
    assert errors["fit_vs_exact"] < errors["prefiltered_vs_exact"] + 3e-3, errors


# --- one view, 8-bit sRGB, noise, clipping: accuracy and calibrated standard errors ----------

SEEDS = 150
NOISE = 0.01  # linear sensor noise, about 1% of the mean pixel value


def _one_view_experiment(clip_level):
    truth = np.zeros((9, 3), np.float32)
    truth[0] = [2.0, 1.8, 1.6]
    truth[1] = [0.3, 0.2, 0.1]
    truth[2] = [1.2, 1.0, 0.8]  # bright from +z: the top of the sphere clips in red
    truth[3] = [0.4, 0.5, 0.6]
    truth[4] = [0.2, 0.1, 0.0]
    truth[6] = [0.5, 0.4, 0.3]
    truth[8] = [-0.2, -0.1, 0.1]
    normals = sphere_view(48, (0.3, 0.2, 1.0))
    clean = render(truth, normals)
    rng = np.random.default_rng(2001)
    noisy = clean[None] + rng.normal(scale=NOISE, size=(SEEDS,) + clean.shape).astype(np.float32)
    codes = np.stack([quantize_codes(image) for image in noisy])  # 8-bit sRGB, as a camera writes
    saturated = np.any(codes == 255, axis=-1)
    images = np.asarray(srgb_to_linear(codes.astype(np.float32) / 255), np.float32)
    result = fit_lighting(images, normals, saturated=saturated, per_image=True, select=Selection(clip_level=clip_level))
    assert np.all(np.asarray(result.success))
    visible = np.any(normals != 0, axis=-1)
    return truth, normals, visible, saturated, result


@pytest.fixture(scope="module")
def one_view():
    return _one_view_experiment(clip_level=1.0)


def test_one_view_srgb_documented_accuracy(one_view):
    truth, normals, visible, saturated, result = one_view
    # About 19% of the visible pixels clip (code 255 in some channel).
    assert 0.15 < saturated[:, visible].mean() < 0.25
    coeffs = np.asarray(result.coeffs)
    seen = normals[visible]
    exact = np.asarray(il.irradiance(truth, seen))
    errors = [
        np.sqrt(np.mean((np.asarray(il.irradiance(c, seen)) - exact) ** 2)) / np.mean(exact)
        for c in coeffs
    ]
    # Documented (README): the irradiance over the seen hemisphere is recovered to 0.2% RMS
    # (median over seeds; 95th percentile 0.3%), while single coefficients along weak directions
    # are off by up to ~0.1 (L00 = 2): their standard errors say so.
    assert np.median(errors) < 2e-3, np.median(errors)
    assert np.quantile(errors, 0.95) < 3e-3
    assert np.max(np.abs(coeffs - truth)) < 0.15


def test_one_view_standard_errors_match_the_actual_errors(one_view):
    truth, _, _, _, result = one_view
    coeffs = np.asarray(result.coeffs, np.float64)
    errors = np.asarray(result.standard_errors)
    z = (coeffs - truth) / errors  # (seeds, 9, 3)
    # With 150 seeds a z-score's standard deviation is estimated to ±0.06 and its mean to
    # ±0.08 (1σ). Every coefficient's z spread within 0.8–1.2 (±3.4σ), pooled within ±0.07;
    # means within ±0.35 (4σ), pooled |mean| < 0.1: no bias from clipping or quantisation.
    spread = z.std(axis=0)
    assert np.all((spread > 0.8) & (spread < 1.2)), spread
    assert abs(z.std() - 1.0) < 0.07, z.std()
    assert np.all(np.abs(z.mean(axis=0)) < 0.35), z.mean(axis=0)
    assert abs(z.mean()) < 0.1


@pytest.mark.slow
def test_dropping_only_observed_saturated_pixels_would_bias_the_fit():
    # The reason for clip_level: without the model-based exclusion the red channel (which
    # clips) is biased by about 2 standard errors, far beyond what the errors allow.
    truth, _, _, _, result = _one_view_experiment(clip_level=None)
    z = (np.asarray(result.coeffs, np.float64) - truth) / np.asarray(result.standard_errors)
    assert np.max(np.abs(z.mean(axis=0)[:, 0])) > 1.0
