"""The summed linear solver (constant albedo) against the design-matrix solver, large images.

``fit_lighting`` with a constant (or per-channel) albedo and no robust loss sums over the pixels
without a design matrix: the Gram matrix from 25 moments of the normals, the sums in one fused
pass over the pixels that also selects them (``invlight.fit._summed.blocked_sums``). With an albedo *map* it builds
the (M, 9) design and multiplies it out (``invlight.fit._linear.solve``). An albedo map holding the same
constant everywhere is the same problem, so every number the two report must agree; the sizes
here are above the summed solver's threshold.
Paths below the default sizes are reached with explicit :class:`invlight.fit.FitThresholds`.
"""

from __future__ import annotations

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from invlight.errors import InvlightError
from invlight.fit import SUM_BLOCK, SUMMED_PIXELS, FitThresholds, Selection, Solver, fit_lighting

from helpers import A_HAT, design_numpy, directional_derivatives, eq3_exact, random_lighting, render, sphere_view

#: 2 views of 300 × 300: 180 000 pixels, above SUMMED_PIXELS per image too.
LARGE = 300
STATISTICS = ("coeffs", "covariance", "rms", "mean_value", "condition_number", "variance_inflation",
              "coverage_eigenvalues", "min_irradiance", "mean_irradiance")


def _two_views(size, dtype, seed):
    rng = np.random.default_rng(seed)
    truth = random_lighting(seed, dtype)
    normals = np.stack([sphere_view(size, (0.4, 0.1, 1.0), dtype), sphere_view(size, (-0.5, 0.3, -1.0), dtype)])
    albedo = np.array([0.9, 0.6, 0.4], dtype)
    images = render(truth, normals, albedo=albedo)
    images = images + rng.normal(scale=0.01, size=images.shape).astype(dtype)
    return truth, normals, albedo, images


def _loop_lengths(images, normals, thresholds, **options):
    """The trip counts of the loops in the traced fit."""
    solver = Solver(thresholds=thresholds)
    jaxpr = str(jax.make_jaxpr(lambda v: fit_lighting(v, normals, solver=solver, **options).coeffs)(images))
    return [int(n) for n in re.findall(r"\b(?:scan|while)\[.*?length=(\d+)", jaxpr, flags=re.S)]


def _per_pixel_outputs(hlo: str, pixels: int) -> list:
    """The fusions of a compiled program's entry computation with an output of at least
    ``pixels`` elements: what it writes out per pixel."""
    entry = hlo[hlo.index("ENTRY"):]
    found = []
    for line in entry.splitlines():
        if " fusion(" not in line:
            continue
        shapes = re.findall(r"\b(?:pred|s32|f32|f64)\[([\d,]+)\]", line.split(" fusion(")[0])
        if any(np.prod([int(d) for d in shape.split(",")]) >= pixels for shape in shapes):
            found.append(line.split(" = ")[0].strip())
    return found


@pytest.mark.slow  # compiles the LARGE fit (its HLO is inspected) and two small float64 ones
def test_large_problem_is_one_pass_over_the_pixels():
    assert FitThresholds().summed_pixels == SUMMED_PIXELS
    assert LARGE * LARGE > SUMMED_PIXELS  # summed, per image too
    # The LARGE problem at the default thresholds: no loop over chunks, and the compiled program
    # (XLA's fusions) writes nothing per pixel: the selection (valid normals, the mask), the unit
    # normals and their products are made inside the one reduction that reads the inputs.
    _, normals, albedo, images = _two_views(LARGE, np.float32, seed=30)
    assert _loop_lengths(images, normals, FitThresholds(), albedo=albedo) == []
    mask = np.ones(images.shape[:3], bool)
    mask[0, :10] = False
    lowered = jax.jit(lambda v, n, m: fit_lighting(v, n, albedo=albedo, mask=m).coeffs).lower(images, normals, mask)
    assert _per_pixel_outputs(lowered.compile().as_text(), 2 * LARGE * LARGE) == []
    # Blocks that do not divide the pixels: 2 views of 41 × 41 (3362 = 2 · 41² pixels, no
    # divisor within 4× of 400) in 8 blocks of 400 and a last one of 162, against the default
    # blocks (2 of 1681); the same numbers.
    with jax.enable_x64(True):
        _, normals, albedo, images = _two_views(41, np.float64, seed=30)
        # 3362 = 2 · 41 · 41 has no divisor within 4× of 400 (so 8 blocks of 400 and one of 162), and
        # 1681 = 41² divides it (the default target's blocks): the uneven case is really uneven.
        assert not [d for d in range(100, 1601) if 3362 % d == 0] and 3362 % 1681 == 0 and SUM_BLOCK <= 1681 * 4
        uneven = fit_lighting(images, normals, albedo=albedo,
                              solver=Solver(thresholds=FitThresholds(summed_pixels=0, sum_block=400)))
        even = fit_lighting(images, normals, albedo=albedo, solver=Solver(thresholds=FitThresholds(summed_pixels=0)))
        assert int(uneven.pixels_used) == int(even.pixels_used) == int(np.sum(np.any(normals != 0, -1)))
        assert int(uneven.iterations) == int(even.iterations) == 1  # float64 sums: no refinement
        for name in STATISTICS:
            np.testing.assert_allclose(
                np.asarray(getattr(uneven, name)), np.asarray(getattr(even, name)), rtol=1e-10, atol=1e-14,
                err_msg=name,
            )


@pytest.mark.slow  # compiles one summed fit (its HLO is inspected)
def test_sandwich_over_all_pixels_writes_nothing_per_pixel():
    # At most sandwich_pixels pixels (stride 1): the sandwich's scores are summed over all of
    # them in a second pass, which computes the same unit normals and moments from the same
    # inputs as the first. XLA's CSE merged the two, and shared by two reductions those values
    # were written out per pixel (some 40 arrays: a 256² fit took 5-10x as long as with the
    # subsample). The per-image subsample's fallback to all pixels (a lax.cond, a select under
    # vmap) is the same pass. Its agreement with the design-matrix solver is checked below
    # (test_summed_solver_equals_the_design_matrix_solver, all pixels in the sandwich).
    _, normals, albedo, images = _two_views(64, np.float32, seed=32)
    thresholds = FitThresholds(summed_pixels=0)
    assert 2 * 64 * 64 <= thresholds.sandwich_pixels
    solver = Solver(thresholds=thresholds)
    hlo = jax.jit(lambda v, n: fit_lighting(v, n, albedo=albedo, solver=solver).covariance).lower(
        images, normals).compile().as_text()
    assert _per_pixel_outputs(hlo, 2 * 64 * 64) == []


@pytest.mark.slow
@pytest.mark.parametrize("size", [40, LARGE], ids=["small", "large"])
def test_summed_solver_equals_the_design_matrix_solver(size):
    # All pixels in the sandwich for both (their subsamples differ by design: runs vs stride),
    # and the summed solver for the small size too (it takes over above summed_pixels).
    thresholds = FitThresholds(sandwich_pixels=10**8, summed_pixels=0)
    with jax.enable_x64(True):
        truth, normals, albedo, images = _two_views(size, np.float64, seed=31)
        mask = np.ones(images.shape[:3], bool)
        mask[0, : size // 5] = False
        summed = fit_lighting(images, normals, albedo=albedo, mask=mask, solver=Solver(thresholds=thresholds))
        as_map = np.broadcast_to(albedo, images.shape).copy()
        designed = fit_lighting(images, normals, albedo=as_map, mask=mask, solver=Solver(thresholds=thresholds))
        assert bool(summed.success) and bool(designed.success)
        assert int(summed.pixels_used) == int(designed.pixels_used) == int(np.sum(mask & np.any(normals != 0, -1)))
        # One float64 solve (the summed solver), against the design-matrix solver's two
        # refinement steps.
        assert int(summed.iterations) == 1 and int(designed.iterations) == 3
        for name in STATISTICS:
            np.testing.assert_allclose(
                np.asarray(getattr(summed, name)), np.asarray(getattr(designed, name)), rtol=1e-9, atol=1e-13,
                err_msg=name,
            )
        # And both are the least-squares solution: numpy's, on the design built independently
        # (with the paper's constants to 6 digits, hence the tolerance).
        used = (mask & np.any(normals != 0, -1)).reshape(-1)
        design = design_numpy(normals.reshape(-1, 3)[used])
        values = images.reshape(-1, 3)[used] / albedo
        reference, *_ = np.linalg.lstsq(design, values, rcond=None)
        np.testing.assert_allclose(np.asarray(summed.coeffs), reference, rtol=5e-6, atol=1e-8)


@pytest.mark.slow
def test_large_float32_single_view_recovers_to_solver_precision():
    # 640 × 640: 322 000 used pixels of float32 data, summed in float64 over 5 chunks; one view
    # is ill-conditioned (the float32 sums needed two refinement passes there). Noiseless, so
    # the residuals are summed again directly (their from-sums difference would cancel).
    truth = random_lighting(32)
    normals = sphere_view(640, (0.3, -0.2, 1.0))
    result = fit_lighting(render(truth, normals), normals)
    assert bool(result.success), result.message
    assert int(result.iterations) == 1
    np.testing.assert_allclose(np.asarray(result.coeffs), truth, rtol=0, atol=2e-5)
    assert float(np.max(np.asarray(result.rms))) < 2e-6


@pytest.mark.slow
def test_large_per_image_fits_equal_separate_fits():
    # vmap over images of the one-pass sums and of the conditional second pass of the residuals.
    truth, normals, albedo, images = _two_views(LARGE, np.float32, seed=33)
    batched = fit_lighting(images, normals, albedo=albedo, per_image=True)
    for i in range(2):
        single = fit_lighting(images[i], normals[i], albedo=albedo)
        np.testing.assert_allclose(np.asarray(batched.coeffs[i]), np.asarray(single.coeffs), rtol=0, atol=2e-5)
        np.testing.assert_allclose(np.asarray(batched[i].rms), np.asarray(single.rms), rtol=1e-4)
        assert int(batched.iterations[i]) == int(single.iterations) == 1


@pytest.mark.slow
def test_large_clip_level_drops_the_pixels_predicted_near_the_clip():
    truth, normals, albedo, images = _two_views(LARGE, np.float32, seed=34)
    clip = float(np.quantile(images[np.any(normals != 0, -1)], 0.9))
    clipped = np.minimum(images, clip)
    saturated = np.any(clipped >= clip, axis=-1)
    result = fit_lighting(clipped, normals, albedo=albedo, saturated=saturated, select=Selection(clip_level=clip))
    as_map = np.broadcast_to(albedo, images.shape).copy()
    reference = fit_lighting(clipped, normals, albedo=as_map, saturated=saturated, select=Selection(clip_level=clip))
    assert int(result.pixels_used) == int(reference.pixels_used)
    assert int(result.pixels_used) < int(np.sum(np.any(normals != 0, -1) & ~saturated))
    np.testing.assert_allclose(np.asarray(result.coeffs), np.asarray(reference.coeffs), rtol=0, atol=2e-5)
    np.testing.assert_allclose(np.asarray(result.coeffs), truth, rtol=0, atol=0.02)


@pytest.mark.slow
def test_gradients_of_the_summed_solver_equal_the_design_matrix_solver():
    # Large (the default thresholds' summed solver); the design-matrix solver's gradients are checked against
    # finite differences in test_fit.py.
    with jax.enable_x64(True):
        truth, normals, albedo, images = _two_views(LARGE, np.float64, seed=35)
        weights = jnp.asarray(np.random.default_rng(35).normal(size=(9, 3)))
        as_map = jnp.broadcast_to(jnp.asarray(albedo), images.shape)

        def loss(images_, normals_, albedo_):
            return jnp.sum(weights * fit_lighting(images_, normals_, albedo=albedo_).coeffs)

        def loss_map(images_, normals_, albedo_):
            return loss(images_, normals_, jnp.broadcast_to(albedo_, images.shape))

        arguments = (jnp.asarray(images), jnp.asarray(normals), jnp.asarray(albedo))
        summed = jax.grad(loss, argnums=(0, 1, 2))(*arguments)
        designed = jax.grad(loss_map, argnums=(0, 1, 2))(*arguments)
        assert as_map.shape == images.shape
        for name, a, b in zip(["images", "normals", "albedo"], summed, designed):
            a, b = np.asarray(a), np.asarray(b)
            assert np.all(np.isfinite(a)), name
            np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-12 * np.max(np.abs(b)), err_msg=name)


@pytest.mark.slow
def test_gradients_of_the_summed_solver_match_central_finite_differences():
    with jax.enable_x64(True):
        rng = np.random.default_rng(36)
        truth, normals, albedo, images = _two_views(16, np.float64, seed=36)
        weights = jnp.asarray(rng.normal(size=(9, 3)))

        def loss(images_, normals_, albedo_):
            return jnp.sum(weights * fit_lighting(images_, normals_, albedo=albedo_).coeffs)

        arguments = (jnp.asarray(images), jnp.asarray(normals), jnp.asarray(albedo))
        gradients = jax.grad(loss, argnums=(0, 1, 2))(*arguments)
        used = np.any(normals != 0, axis=-1)
        for index, name in enumerate(["images", "normals", "albedo"]):
            gradient = np.asarray(gradients[index])
            assert np.all(np.isfinite(gradient)), name
            if index < 2:
                assert np.all(gradient[~used] == 0), name  # background pixels do not matter
                direction = rng.normal(size=arguments[index].shape) * used[..., None]
            else:
                direction = rng.normal(size=3)
            analytic, numeric = directional_derivatives(loss, arguments, index, gradient, direction)
            assert analytic == pytest.approx(numeric, rel=1e-6, abs=1e-9), (name, analytic, numeric)


def test_integer_count_above_float32_exactness():
    # Above 2²⁴ pixels the float32 count would round; the integer count then used must agree.
    truth, normals, albedo, images = _two_views(LARGE, np.float32, seed=38)
    mask = np.ones(images.shape[:3], bool)
    mask[1, ::3] = False  # a count that is not a multiple of anything convenient
    expected = int(np.sum(mask & np.any(normals != 0, -1)))
    counted = fit_lighting(images, normals, albedo=albedo, mask=mask)
    recount = FitThresholds(float_count_pixels=0)
    recounted = fit_lighting(images, normals, albedo=albedo, mask=mask, solver=Solver(thresholds=recount))
    # The threshold reaches the traced program (an integer count of the selection).
    def program(thresholds):
        solver = Solver(thresholds=thresholds)
        return str(jax.make_jaxpr(lambda v: fit_lighting(v, normals, albedo=albedo, mask=mask, solver=solver).coeffs)(images))

    assert program(recount) != program(FitThresholds())
    assert int(counted.pixels_used) == int(recounted.pixels_used) == expected
    np.testing.assert_array_equal(np.asarray(counted.coeffs), np.asarray(recounted.coeffs))


def test_half_precision_data_are_fitted_in_float32():
    # float16 sums over more than 65 504 pixels would overflow (the count alone).
    truth, normals, albedo, images = _two_views(LARGE, np.float32, seed=37)
    half = fit_lighting(images.astype(np.float16), normals.astype(np.float16), albedo=albedo)
    assert half.coeffs.dtype == jnp.float32
    assert bool(half.success), half.message
    assert int(half.pixels_used) == int(np.sum(np.any(normals != 0, -1)))
    # The data's own rounding (float16: 3 decimal digits) is what is left.
    np.testing.assert_allclose(np.asarray(half.coeffs), truth, rtol=0, atol=5e-3)


@pytest.mark.parametrize("brightness, noise", [(1e4, 0.01), (1e4, 0.0), (1e-12, 0.01), (1e-12, 0.0)],
                         ids=["bright-noisy", "bright-noiseless", "dim-noisy", "dim-noiseless"])
def test_residuals_from_the_sums_equal_the_direct_ones(brightness, noise):
    # float32 data, the summed solver on two small views (summed_pixels=0: one compiled shape for
    # all four cases). With 1% noise the residual sum of squares comes from the float64 sums,
    # Σ v² − 2 L·b + Lᵀ G L; noiseless, the residuals are the data's float32 rounding, ~1e-8 of
    # the values, whose square (1e-16 Σ v²) that difference cannot hold, and the residuals are
    # summed again directly. Either way the RMS must be numpy's at its float64 least-squares
    # solution (the design from the closed-form constants of eq 3, independent of invlight),
    # at 10⁴ and at 10⁻¹² times the brightness (the data scale).
    rng = np.random.default_rng(40)
    truth = random_lighting(40)
    normals = np.stack([sphere_view(48, (0.4, 0.1, 1.0)), sphere_view(48, (-0.5, 0.3, -1.0))])
    clean = np.asarray(render(truth, normals), np.float64)
    images = (brightness * (clean + noise * rng.normal(size=clean.shape))).astype(np.float32)
    result = fit_lighting(images, normals, solver=Solver(thresholds=FitThresholds(summed_pixels=0)))
    assert bool(result.success), result.message
    assert int(result.iterations) == 1 and result.rms.dtype == np.float32
    used = np.any(normals != 0, axis=-1).reshape(-1)
    unit = normals.reshape(-1, 3)[used].astype(np.float64)
    design = eq3_exact(unit / np.linalg.norm(unit, axis=-1, keepdims=True)) * A_HAT / np.pi
    values = images.reshape(-1, 3)[used].astype(np.float64)
    solution, *_ = np.linalg.lstsq(design, values, rcond=None)
    reference = np.sqrt(np.mean((values - design @ solution) ** 2, axis=0))
    assert np.all(reference > 0)
    np.testing.assert_allclose(np.asarray(result.rms), reference, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(result.coeffs), solution, rtol=0, atol=1e-6 * brightness)


@pytest.mark.slow  # two compilations of the small summed fit (its gradient too)
def test_non_finite_normals_are_background_inside_the_pass():
    # The summed solver selects pixels inside its pass (valid normal, mask): NaN and Inf normals
    # are background there, exactly as zero normals (the same sums, bit for bit), whatever the
    # images hold on them; their gradients are 0, not NaN; a NaN value on a used pixel is still
    # an error that names it (never a silent number).
    with jax.enable_x64(True):
        _, normals, albedo, images = _two_views(16, np.float64, seed=41)
        solver = Solver(thresholds=FitThresholds(summed_pixels=0))
        background = ~np.any(normals != 0, axis=-1)
        spoilt, zeroed = normals.copy(), normals.copy()
        for index, bad in zip(np.argwhere(background)[:3], ([np.nan, 0, 1], [np.inf, 0, 0], [0, -np.inf, np.nan])):
            spoilt[tuple(index)] = bad
        used = tuple(np.argwhere(~background)[5])
        spoilt[used], zeroed[used] = [np.inf, 1.0, 0.0], 0.0  # a used pixel's normal made infinite
        garbage = images.copy()
        garbage[background] = np.nan
        garbage[used] = np.inf
        got = fit_lighting(garbage, spoilt, albedo=albedo, solver=solver)
        expected = fit_lighting(images, zeroed, albedo=albedo, solver=solver)
        assert bool(got.success) and int(got.pixels_used) == int(np.sum(~background)) - 1
        for name in STATISTICS + ("pixels_used", "standard_errors"):
            np.testing.assert_array_equal(np.asarray(getattr(got, name)), np.asarray(getattr(expected, name)), name)
        weights = jnp.asarray(np.random.default_rng(41).normal(size=(9, 3)))

        def loss(normals_):
            return jnp.sum(weights * fit_lighting(images, normals_, albedo=albedo, solver=solver).coeffs)

        gradient = np.asarray(jax.grad(loss)(jnp.asarray(spoilt)))
        assert np.all(np.isfinite(gradient))
        assert np.all(gradient[background] == 0) and np.all(gradient[used] == 0)
        assert np.any(gradient[~background] != 0)
        nan_value = images.copy()
        nan_value[used] = np.nan
        with pytest.raises(InvlightError, match=r"1 used pixels are NaN or Inf"):
            fit_lighting(nan_value, normals, albedo=albedo, solver=solver)
