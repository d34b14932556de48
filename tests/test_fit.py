"""fit_lighting: recovery, oracles, options, conditioning report, bad input, jit/vmap, gradients.

Data are rendered in the test with the 9-term forward model (``invlight.shade``) on orthographic
images of a unit sphere, so the truth is known exactly; the oracle for least squares is
``numpy.linalg.lstsq`` in float64 on the same design matrix, built independently here from the
closed forms of the paper (eq 3 and Â_l of eq 8).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import invlight as il
from invlight.errors import InvlightError
from invlight.fit import (COEFFICIENT_NAMES, Albedo, Cauchy, FitResult, FitStatus, Huber, NonNegative, Ridge, Solver,
                          check_fit_inputs, fit_lighting)

from helpers import (
    A_HAT,
    design_numpy,
    directional_derivatives,
    multiview,
    random_lighting,
    render,
    sphere_view,
)

# --- recovery ---------------------------------------------------------------------------


def test_noiseless_multiview_recovers_coefficients_to_float32_precision():
    truth = random_lighting(0)
    normals = multiview(32)
    result = fit_lighting(render(truth, normals), normals)
    assert bool(result.success), result.message
    # float32 solver precision: coefficients of size ~3 to 2e-6 (about 16 ulp).
    np.testing.assert_allclose(np.asarray(result.coeffs), truth, rtol=0, atol=2e-6)
    assert result.coeffs.dtype == jnp.float32
    assert float(np.max(np.asarray(result.rms))) < 1e-6
    assert not np.any(np.asarray(result.weakly_determined))
    assert result.verdict().endswith("all 27 coefficients determined")


def test_noiseless_single_view_recovers_despite_ill_conditioning():
    # One view: the normal equations square the condition number (~1e3 for a hemisphere); the
    # refinement steps bring float32 back to a few ulp of the coefficients.
    truth = random_lighting(1)
    normals = sphere_view(64, (0.3, -0.2, 1.0))
    result = fit_lighting(render(truth, normals), normals)
    assert bool(result.success)
    np.testing.assert_allclose(np.asarray(result.coeffs), truth, rtol=0, atol=2e-5)


def test_noiseless_float64_recovers_to_1e_12():
    with jax.enable_x64(True):
        truth = random_lighting(2, np.float64)
        normals = sphere_view(48, (1.0, 1.0, 0.2), np.float64)
        result = fit_lighting(render(truth, normals), normals)
        assert result.coeffs.dtype == jnp.float64
        np.testing.assert_allclose(np.asarray(result.coeffs), truth, rtol=0, atol=1e-12)


def test_matches_numpy_lstsq_oracle_on_noisy_data():
    rng = np.random.default_rng(3)
    truth = random_lighting(3)
    normals = sphere_view(64, (0.0, 1.0, 1.0))
    image = render(truth, normals) + rng.normal(scale=0.02, size=(64, 64, 3)).astype(np.float32)
    result = fit_lighting(image, normals)
    used = np.any(normals != 0, axis=-1)
    design = design_numpy(normals[used])
    oracle, *_ = np.linalg.lstsq(design, image[used].astype(np.float64), rcond=None)
    # Both minimise the same sum of squares; float32 data, single view: agree to 1e-4.
    np.testing.assert_allclose(np.asarray(result.coeffs), oracle, rtol=0, atol=1e-4)
    # The residual RMS is that of the oracle's residuals.
    rms = np.sqrt(np.mean((image[used] - design @ oracle) ** 2, axis=0))
    np.testing.assert_allclose(np.asarray(result.rms), rms, rtol=1e-4)
    assert int(result.pixels_used) == int(used.sum())


def test_levenberg_marquardt_gives_the_normal_equation_solution():
    # In float64: Levenberg–Marquardt's acceptance test compares objective values, which float32
    # sums over 10⁴ pixels do not resolve once the step is at rounding level (it then reports
    # max_steps with the answer already at float32 precision).
    with jax.enable_x64(True):
        rng = np.random.default_rng(4)
        truth = random_lighting(4, np.float64)
        normals = multiview(24, np.float64)
        images = render(truth, normals) + rng.normal(scale=0.01, size=normals.shape)
        normal = fit_lighting(images, normals, solver=Solver(method="normal-equations"))
        lm = fit_lighting(images, normals, solver=Solver(method="levenberg-marquardt"))
        assert bool(lm.success) and bool(normal.success), lm.message
        assert int(lm.iterations) >= 1
        np.testing.assert_allclose(np.asarray(lm.coeffs), np.asarray(normal.coeffs), rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(lm.standard_errors), np.asarray(normal.standard_errors), rtol=1e-6)


def test_standard_errors_match_the_classical_formula_for_homoscedastic_noise():
    # With equal-variance noise the sandwich estimate agrees with σ² (AᵀA)⁻¹ (to sampling error).
    rng = np.random.default_rng(5)
    truth = random_lighting(5)
    normals = multiview(32)
    images = render(truth, normals) + rng.normal(scale=0.01, size=normals.shape).astype(np.float32)
    result = fit_lighting(images, normals)
    used = np.any(normals != 0, axis=-1)
    design = design_numpy(normals[used])
    residuals = images[used] - design @ np.asarray(result.coeffs, np.float64)
    sigma2 = np.sum(residuals**2, axis=0) / (used.sum() - 9)
    classical = np.sqrt(np.diag(np.linalg.inv(design.T @ design))[:, None] * sigma2[None, :])
    np.testing.assert_allclose(np.asarray(result.standard_errors), classical, rtol=0.05)


def test_per_image_fits_equal_separate_fits_and_are_batched():
    truth = np.stack([random_lighting(10 + i) for i in range(3)])
    normals = sphere_view(32, (0.2, 0.1, 1.0))
    images = np.stack([render(t, normals) for t in truth])
    rng = np.random.default_rng(6)
    images = images + rng.normal(scale=0.01, size=images.shape).astype(np.float32)
    batched = fit_lighting(images, normals, per_image=True)
    assert batched.coeffs.shape == (3, 9, 3)
    assert batched.covariance.shape == (3, 3, 9, 9)
    assert np.asarray(batched.success).shape == (3,)
    for i in range(3):
        single = fit_lighting(images[i], normals)
        np.testing.assert_allclose(np.asarray(batched.coeffs[i]), np.asarray(single.coeffs), atol=1e-5)
        np.testing.assert_allclose(np.asarray(batched[i].rms), np.asarray(single.rms), rtol=1e-4)
    assert "fit 2:" in batched.summary()


def test_per_image_messages_name_each_fits_outcome():
    """A batch with one degenerate view (every normal the same: a singular design): its entry of
    ``message`` and ``result[1].message`` say why (they said "unknown" for an indexed fit), the
    good view's are ""."""
    normals = np.stack([sphere_view(16, (0.2, 0.1, 1.0)), np.broadcast_to(np.float32([0, 0, 1]), (16, 16, 3))])
    images = np.stack([render(random_lighting(3), n) for n in normals])
    batched = fit_lighting(images, normals, per_image=True)
    assert [bool(s) for s in np.asarray(batched.success)] == [True, False]
    degenerate = FitStatus[FitStatus.degenerate_normals]
    assert batched.message == ["", degenerate]
    assert batched[0].message == "" and batched[1].message == degenerate
    assert batched[1].verdict() == f"fit failed: {degenerate}"


def test_shared_normals_equal_repeated_per_image_normals():
    truth = random_lighting(7)
    normals = sphere_view(32, (0.0, 0.0, 1.0))
    rng = np.random.default_rng(7)
    images = np.stack([render(truth, normals)] * 2) + rng.normal(scale=0.01, size=(2, 32, 32, 3)).astype(np.float32)
    shared = fit_lighting(images, normals)
    repeated = fit_lighting(images, np.stack([normals, normals]))
    np.testing.assert_allclose(np.asarray(shared.coeffs), np.asarray(repeated.coeffs), atol=1e-5)
    assert int(shared.pixels_used) == 2 * int(np.sum(np.any(normals != 0, axis=-1)))


def test_excluded_pixels_do_not_matter_whatever_they_hold():
    truth = random_lighting(8)
    normals = sphere_view(48, (0.5, 0.5, 1.0))
    image = render(truth, normals)
    mask = np.ones((48, 48), bool)
    mask[:10] = False
    saturated = np.zeros((48, 48), bool)
    saturated[20:25, 20:30] = True
    garbage = image.copy()
    garbage[~mask] = np.nan
    garbage[saturated] = 1e6
    garbage[np.all(normals == 0, axis=-1)] = np.inf  # background
    clean = fit_lighting(image, normals, mask=mask & ~saturated)
    dirty = fit_lighting(garbage, normals, mask=mask, saturated=saturated)
    assert bool(dirty.success)
    np.testing.assert_array_equal(np.asarray(dirty.coeffs), np.asarray(clean.coeffs))
    np.testing.assert_allclose(np.asarray(dirty.coeffs), truth, atol=3e-5)


@pytest.mark.parametrize("kind", ["per-channel", "grey-map", "colour-map", "per-image-map"])
def test_known_albedo_in_every_layout(kind):
    rng = np.random.default_rng(9)
    truth = random_lighting(9)
    normals = np.stack([sphere_view(32, (1, 0, 0.3)), sphere_view(32, (-1, 0.2, -0.3))])
    albedo = {
        "per-channel": np.array([0.8, 0.5, 0.3], np.float32),
        "grey-map": rng.uniform(0.2, 1.0, size=(32, 32)).astype(np.float32),
        "colour-map": rng.uniform(0.2, 1.0, size=(32, 32, 3)).astype(np.float32),
        "per-image-map": rng.uniform(0.2, 1.0, size=(2, 32, 32, 3)).astype(np.float32),
    }[kind]
    shaped = albedo[..., None] if kind == "grey-map" else albedo
    images = render(truth, normals, albedo=shaped)
    result = fit_lighting(images, normals, albedo=albedo)
    assert bool(result.success) and not result.scale_ambiguous
    np.testing.assert_allclose(np.asarray(result.coeffs), truth, atol=3e-5)


def test_unknown_albedo_gives_albedo_times_lighting_and_says_so():
    truth = random_lighting(11)
    normals = multiview(24)
    albedo = np.array([0.7, 0.4, 0.2], np.float32)
    images = render(truth, normals, albedo=albedo)
    result = fit_lighting(images, normals, albedo=Albedo(known=False))
    assert result.scale_ambiguous
    np.testing.assert_allclose(np.asarray(result.coeffs), truth * albedo, atol=2e-6)
    assert "albedo × lighting" in result.verdict()
    assert result.statistics()["scale_ambiguous"] is True


def test_unknown_exposure_is_a_global_scale():
    truth = random_lighting(12)
    normals = sphere_view(32, (0, 1, 1))
    image = render(truth, normals)
    base = fit_lighting(image, normals)
    brighter = fit_lighting(4.0 * image, normals)
    np.testing.assert_allclose(np.asarray(brighter.coeffs), 4.0 * np.asarray(base.coeffs), rtol=1e-5, atol=1e-6)


def test_ridge_is_the_documented_tikhonov_solution():
    rng = np.random.default_rng(13)
    truth = random_lighting(13)
    normals = sphere_view(40, (0, 0, 1))
    image = render(truth, normals) + rng.normal(scale=0.01, size=(40, 40, 3)).astype(np.float32)
    ridge = 0.01
    result = fit_lighting(image, normals, priors=Ridge(ridge))
    used = np.any(normals != 0, axis=-1)
    design = design_numpy(normals[used])
    values = image[used].astype(np.float64)
    n = used.sum()
    # Objective mean(r²) + λ ‖L‖²  →  (AᵀA + n λ I) L = Aᵀ v.
    expected = np.linalg.solve(design.T @ design + n * ridge * np.eye(9), design.T @ values)
    np.testing.assert_allclose(np.asarray(result.coeffs), expected, atol=1e-4)
    plain = fit_lighting(image, normals)
    assert np.linalg.norm(np.asarray(result.coeffs)) < np.linalg.norm(np.asarray(plain.coeffs))
    # Scale-free: the same ridge on brighter images gives proportionally the same answer.
    brighter = fit_lighting(3.0 * image, normals, priors=Ridge(ridge))
    np.testing.assert_allclose(np.asarray(brighter.coeffs), 3 * np.asarray(result.coeffs), rtol=1e-4, atol=1e-5)


@pytest.mark.slow
def test_nonnegative_prior_removes_negative_irradiance_on_the_unseen_side():
    # One view from +z, lit by a strong lobe from +z: the unconstrained fit is free to make the
    # unseen hemisphere's irradiance strongly negative; the prior keeps it >= 0 (to within 1% of
    # the mean) while fitting the seen pixels almost as well.
    rng = np.random.default_rng(14)
    coeffs = np.zeros((9, 3), np.float32)
    coeffs[0], coeffs[2], coeffs[6] = 1.0, 1.5, 0.9  # L00, L10 (z), L20: a lobe around +z
    normals = sphere_view(48, (0, 0, 1))
    # Noise plus a small model error (a bright band) so the unseen side is not exactly implied.
    image = render(coeffs, normals) + rng.normal(scale=0.02, size=(48, 48, 3)).astype(np.float32)
    image[:8] *= 1.3
    plain = fit_lighting(image, normals)
    prior = fit_lighting(image, normals, priors=NonNegative())
    assert bool(prior.success), prior.message
    grid = il.fit.sphere_grid()
    mean = np.asarray(prior.mean_irradiance)
    plain_min = np.min(np.asarray(il.irradiance(plain.coeffs, grid)), axis=0)
    prior_min = np.min(np.asarray(il.irradiance(prior.coeffs, grid)), axis=0)
    assert np.all(plain_min < -0.05 * mean), plain_min / mean
    assert np.all(prior_min > -0.01 * mean), prior_min / mean
    np.testing.assert_allclose(np.asarray(prior.min_irradiance), prior_min, rtol=1e-4, atol=1e-5)
    assert np.all(np.asarray(prior.rms) < 1.2 * np.asarray(plain.rms))


@pytest.mark.slow
def test_a_robust_nonnegative_fit_that_falls_back_keeps_the_prior():
    # The scene above, Cauchy with NonNegative(), steps too few for the robust rounds: the fit
    # falls back to its least-squares start, which must be the penalised fit (irradiance ≥ 0 on
    # the unseen side, to within the few steps' 1% of the mean), not the plain one (< −5%).
    rng = np.random.default_rng(14)
    coeffs = np.zeros((9, 3), np.float32)
    coeffs[0], coeffs[2], coeffs[6] = 1.0, 1.5, 0.9
    normals = sphere_view(48, (0, 0, 1))
    image = render(coeffs, normals) + rng.normal(scale=0.02, size=(48, 48, 3)).astype(np.float32)
    image[:8] *= 1.3
    # 8 steps: the Huber fit took 12 on one machine and 13 or more on another (where 12 was used
    # here and failed on the first); with 8 the start's minimum is -0.6% of the mean.
    result = fit_lighting(image, normals, priors=NonNegative(), loss=Cauchy(), solver=Solver(max_steps=8))
    assert int(result.fallback) == 2
    minimum = np.min(np.asarray(il.irradiance(result.coeffs, il.fit.sphere_grid())), axis=0)
    assert np.all(minimum > -0.01 * np.asarray(result.mean_irradiance)), minimum


@pytest.mark.parametrize("loss", [Huber(), Cauchy()], ids=["huber", "cauchy"])
def test_robust_fit_resists_outliers_where_least_squares_does_not(loss):
    # 15% of the pixels are outliers the Lambertian model cannot explain: half specular
    # highlights (+0.5 .. +2 above the value), half cast shadows (value × 0 .. 0.3).
    rng = np.random.default_rng(15)
    truth = random_lighting(15)
    normals = multiview(40)
    clean = render(truth, normals)
    images = clean + rng.normal(scale=0.01, size=clean.shape).astype(np.float32)
    used = np.any(normals != 0, axis=-1)
    outlier = used & (rng.random(used.shape) < 0.15)
    highlight = outlier & (rng.random(used.shape) < 0.5)
    shadow = outlier & ~highlight
    images[highlight] += rng.uniform(0.5, 2.0, size=(int(highlight.sum()), 1)).astype(np.float32)
    images[shadow] *= rng.uniform(0.0, 0.3, size=(int(shadow.sum()), 1)).astype(np.float32)
    plain = fit_lighting(images, normals)
    robust_fit = fit_lighting(images, normals, loss=loss)
    assert bool(robust_fit.success), robust_fit.message
    plain_error = np.max(np.abs(np.asarray(plain.coeffs) - truth))
    robust_error = np.max(np.abs(np.asarray(robust_fit.coeffs) - truth))
    # Least squares is off by ~0.1 (L00 ≈ 3); the robust fits by < 0.01 (Cauchy < 0.004). With
    # the adaptive tuning constant (max(c, t), max(c, 2t), t ≈ 2.8–3.8 σ here) each gross outlier
    # weighs more than at the 95%-efficiency constant: measured Huber 0.0088 (0.0034 before it),
    # Cauchy 0.0031 (0.0029).
    assert plain_error > 0.05, plain_error
    assert robust_error < (0.004 if isinstance(loss, Cauchy) else 0.01), robust_error
    # The outlier fraction is seen (Huber also down-weights some noise beyond 1.345 σ).
    fraction = np.asarray(robust_fit.outlier_fraction)
    assert np.all(fraction > 0.12) and np.all(fraction < 0.35), fraction
    # σ is the noise level, not the outliers' spread: the MAD of the residuals, which 15%
    # outliers inflate by Φ⁻¹(0.5/0.85 · ½ + ½)/Φ⁻¹(¾) ≈ 1.22 (0.0122 for noise 0.01).
    np.testing.assert_allclose(np.asarray(robust_fit.robust_scale), 0.0122, rtol=0.1)


def test_robust_fit_on_clean_data_is_least_squares():
    truth = random_lighting(16)
    normals = multiview(40)  # the outlier test's size: its Huber and Cauchy programs, compiled once
    images = render(truth, normals)
    for loss in (Huber(), Cauchy()):
        result = fit_lighting(images, normals, loss=loss)
        assert bool(result.success)
        np.testing.assert_allclose(np.asarray(result.coeffs), truth, atol=1e-5)


def test_given_robust_scale_is_used():
    truth = random_lighting(17)
    normals = multiview(16)
    images = render(truth, normals)
    result = fit_lighting(images, normals, loss=Huber(0.05))
    np.testing.assert_allclose(np.asarray(result.robust_scale), 0.05, rtol=1e-6)


# --- conditioning report ------------------------------------------------------------------


def test_single_view_reports_the_weak_combination_along_the_view_axis():
    truth = random_lighting(18)
    normals = sphere_view(64, (1, 0, 0))  # seen from +x: L00 and L11 (x) mix
    result = fit_lighting(render(truth, normals), normals)
    weak = [name for name, _ in result.weak_coefficients()]
    assert "L00" in weak and "L11" in weak
    assert "L1-1" not in weak and "L10" not in weak
    # Full-sphere coverage of the same pixels would give variance inflation 1; a hemisphere
    # weighted by foreshortening gives ~130 for L00 (computed by numpy below).
    used = np.any(normals != 0, axis=-1)
    basis = design_numpy(normals[used]) * math.pi / A_HAT
    gram = 4 * math.pi * basis.T @ basis / used.sum()
    np.testing.assert_allclose(np.asarray(result.variance_inflation), np.diag(np.linalg.inv(gram)), rtol=1e-3)
    verdict = result.verdict()
    # One sentence: the small residual and the weak coverage, never "good fit" beside "weak".
    assert verdict.startswith("the model explains the pixels (RMS residual"), verdict
    assert f"but {len(weak)} of 9 coefficients per channel are weakly determined (L00" in verdict
    assert "hemisphere" in verdict and "good fit" not in verdict
    explanation = dict(result.weak_coefficients())["L11"]
    assert "L00" in explanation and "full-sphere" in explanation
    # condition number of the design matrix, against numpy
    np.testing.assert_allclose(
        np.asarray(result.condition_number), np.linalg.cond(design_numpy(normals[used])), rtol=1e-2
    )


def test_multiview_inflation_is_near_one():
    normals = multiview(32)
    result = fit_lighting(render(random_lighting(19), normals), normals)
    inflation = np.asarray(result.variance_inflation)
    assert np.all(inflation < 2.0), inflation
    assert result.weak_coefficients() == []


def test_degenerate_normals_fail_with_a_reason():
    normals = np.zeros((8, 8, 3), np.float32)
    normals[..., 2] = 1.0  # every pixel has the same normal: 1 equation per channel
    image = np.ones((8, 8, 3), np.float32)
    result = fit_lighting(image, normals)
    assert not bool(result.success)
    assert "do not determine all 9 coefficients" in result.message
    assert result.verdict().startswith("fit failed:")
    with_ridge = fit_lighting(image, normals, priors=Ridge(1e-3))
    assert bool(with_ridge.success)


# --- pytree, jit, vmap ----------------------------------------------------------------------


def test_result_is_a_pytree_through_jit_and_vmap():
    truth = random_lighting(20)
    normals = sphere_view(24, (0, 0, 1))
    image = render(truth, normals)
    eager = fit_lighting(image, normals)
    jitted = jax.jit(lambda im: fit_lighting(im, normals))(jnp.asarray(image))
    assert isinstance(jitted, FitResult)
    np.testing.assert_allclose(np.asarray(jitted.coeffs), np.asarray(eager.coeffs), atol=1e-5)  # float32: XLA fuses differently under an outer jit
    passed = jax.jit(lambda r: r)(eager)
    assert bool(passed.success)
    stacked = jax.vmap(lambda im: fit_lighting(im, normals))(jnp.stack([image, 2 * image]))
    assert stacked.coeffs.shape == (2, 9, 3)
    np.testing.assert_allclose(np.asarray(stacked.coeffs[1]), 2 * np.asarray(eager.coeffs), rtol=1e-5, atol=1e-5)


def test_traced_non_finite_input_is_reported_not_returned_silently():
    normals = sphere_view(16, (0, 0, 1))
    image = render(random_lighting(21), normals)
    image[8, 8] = np.nan  # a used pixel
    result = jax.jit(lambda im: fit_lighting(im, normals))(jnp.asarray(image))
    assert not bool(result.success)
    assert "Nonfinite" in result.message


def test_statistics_are_json_ready():
    import json

    normals = sphere_view(32, (0, 0, 1))  # tests/test_fit_robust.py's Huber program (one float32 32² view)
    result = fit_lighting(render(random_lighting(22), normals), normals, loss=Huber())
    stats = result.statistics()
    text = json.dumps(stats, allow_nan=False)
    assert '"robust": "huber"' in text
    assert stats["pixels_used"] == int(result.pixels_used)
    assert len(stats["standard_errors"]) == 9
    assert set(stats["weakly_determined"]) <= set(COEFFICIENT_NAMES)
    assert "L00" in str(result)


# --- bad input ----------------------------------------------------------------------------

GOOD_NORMALS = sphere_view(16, (0, 0, 1))
GOOD_IMAGE = render(random_lighting(23), GOOD_NORMALS)


def _nan_image():
    image = GOOD_IMAGE.copy()
    image[8, 8, 1] = np.nan
    return image


BAD_INPUTS = [
    ("2-channel normals", dict(normals=GOOD_NORMALS[..., :2]), r"normals must have shape \(H, W, 3\)"),
    ("4-channel normals", dict(normals=np.concatenate([GOOD_NORMALS, GOOD_NORMALS[..., :1]], -1)), r"got \(16, 16, 4\)"),
    # (A 2-D array is one grey image: tests/test_inputs.py.)
    ("flat image", dict(images=GOOD_IMAGE.reshape(-1)), r"images must have shape \(H, W\) \(one grey image\), \(H, W, C\)"),
    ("pixel list", dict(images=GOOD_IMAGE.reshape(-1, 3)), r"do not match the images' size \(H, W\) = \(256, 3\)"),
    ("size mismatch", dict(normals=sphere_view(12)), r"do not match the images' size"),
    ("count mismatch", dict(images=np.stack([GOOD_IMAGE] * 3), normals=np.stack([GOOD_NORMALS] * 2)), r"hold 2 maps for 3 images"),
    ("mask shape", dict(mask=np.ones((16, 15), bool)), r"mask must have shape"),
    ("saturated shape", dict(saturated=np.ones((3, 16, 16), bool)), r"saturated must have shape"),
    ("albedo shape", dict(albedo=np.ones(2)), r"albedo must be a scalar"),
    ("no valid normal", dict(normals=np.zeros_like(GOOD_NORMALS)), r"no pixel has a valid normal"),
    ("NaN normals only", dict(normals=np.full_like(GOOD_NORMALS, np.nan)), r"no pixel has a valid normal"),
    ("empty mask", dict(mask=np.zeros((16, 16), bool)), r"no pixel with a valid normal is inside the mask"),
    ("all saturated", dict(saturated=np.ones((16, 16), bool)), r"all \d+ pixels with a valid normal are saturated"),
    ("NaN pixel", dict(images=_nan_image()), r"1 used pixels are NaN or Inf \(first: image 0, row 8, column 8\)"),
    ("NaN albedo", dict(albedo=np.full((16, 16), np.nan)), r"albedo: \d+ used pixels have a NaN"),
    ("too few pixels", dict(mask=np.pad(np.ones((2, 2), bool), ((7, 7), (7, 7)))), r"only 4 usable pixels"),
    # A bad value inside an option group (Solver(method="adam"), Ridge(-1.0), Huber(0.0)) raises
    # when the group is built: tests/test_fit_options.py.
    ("unknown loss", dict(loss="tukey"), r"fit_lighting\(loss=\.\.\.\) takes LeastSquares or Huber or Cauchy .*got 'tukey'"),
    ("normal equations + robust", dict(solver=Solver(method="normal-equations"), loss=Huber()), r"linear problem only"),
]


@pytest.mark.parametrize("case, changes, message", BAD_INPUTS, ids=[c[0] for c in BAD_INPUTS])
def test_bad_input_raises_a_clear_error(case, changes, message):
    arguments = dict(images=GOOD_IMAGE, normals=GOOD_NORMALS)
    arguments.update(changes)
    images = arguments.pop("images")
    normals = arguments.pop("normals")
    with pytest.raises(InvlightError, match=message):
        fit_lighting(images, normals, **arguments)


def test_per_image_needs_enough_pixels_in_every_image():
    mask = np.ones((2, 16, 16), bool)
    mask[1] = False
    mask[1, 8, 8] = True
    images = np.stack([GOOD_IMAGE] * 2)
    with pytest.raises(InvlightError, match=r"image 1: only 1 usable pixels"):
        check_fit_inputs(images, GOOD_NORMALS, mask=mask, per_image=True)
    check_fit_inputs(images, GOOD_NORMALS, mask=mask)  # jointly there are enough


# --- gradients ----------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(
    "options",
    [{}, {"loss": Cauchy(0.02)}, {"loss": Huber(0.02)}, {"priors": NonNegative()}, {"priors": Ridge(0.01)}],
    ids=["least-squares", "cauchy", "huber", "nonnegative", "ridge"],
)
def test_gradients_match_central_finite_differences(options):
    # The robust scale is given: the estimated one is a median of |residuals|, only piecewise
    # differentiable (its kinks ~σ/n apart), which central differences can straddle.
    # float64 inside the context only (x64 is global state; the context restores it).
    with jax.enable_x64(True):
        rng = np.random.default_rng(24)
        truth = random_lighting(24, np.float64)
        normals = sphere_view(20, (0.3, 0.2, 1.0), np.float64)
        albedo = rng.uniform(0.5, 1.0, size=(20, 20, 3))
        images = render(truth, normals, albedo) + rng.normal(scale=0.02, size=(20, 20, 3))
        if options.get("priors") == NonNegative():  # make the prior active on the unseen side
            images[:4] *= 1.5
        weights = jnp.asarray(rng.normal(size=(9, 3)))
        options = dict(options, solver=Solver(rtol=1e-12, atol=1e-14))

        def loss(images_, normals_, albedo_):
            return jnp.sum(weights * fit_lighting(images_, normals_, albedo=albedo_, **options).coeffs)

        arguments = (jnp.asarray(images), jnp.asarray(normals), jnp.asarray(albedo))
        assert bool(fit_lighting(*arguments[:2], albedo=arguments[2], **options).success)
        gradients = jax.grad(loss, argnums=(0, 1, 2))(*arguments)
        used = np.any(normals != 0, axis=-1)
        for index, name in enumerate(["images", "normals", "albedo"]):
            gradient = np.asarray(gradients[index])
            assert np.all(np.isfinite(gradient)), name
            # Background pixels do not influence the fit at all.
            assert np.all(gradient[~used] == 0), name
            direction = rng.normal(size=arguments[index].shape) * used[..., None]
            analytic, numeric = directional_derivatives(loss, arguments, index, gradient, direction)
            assert analytic == pytest.approx(numeric, rel=1e-5, abs=1e-8), (name, analytic, numeric)



def test_float32_robust_fit_under_x64():
    """A float32 robust fit with ``jax_enable_x64`` on (as a float64 caller has it): it failed in
    optimistix's fixed point (its state float64, the float32 iterate's norm float32); now it
    succeeds in float32 and equals the same fit without x64 to float32 rounding."""
    normals = multiview(8)
    truth = random_lighting(3)
    images = np.asarray(render(truth, normals), np.float32)
    images[0, 3, 3] += 2.0  # an outlier for the loss to act on
    plain = fit_lighting(images, normals, loss=Huber())
    with jax.enable_x64(True):
        under_x64 = fit_lighting(images, normals, loss=Huber())
    assert bool(under_x64.success) and under_x64.coeffs.dtype == np.float32
    np.testing.assert_allclose(np.asarray(under_x64.coeffs), np.asarray(plain.coeffs), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(np.asarray(under_x64.coeffs), truth, atol=1e-3)
