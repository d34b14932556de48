"""Shading-based depth refinement (invlight.refine): convergence on a known shape and lighting,
the objective's gradient (through fit_lighting) against central differences, the input checks."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.ndimage

from invlight.capture import depth_normals, surface_normals
from invlight.errors import InvlightError
from invlight.fit import fit_lighting
from invlight.irradiance import shade
from invlight.refine import RefineSettings, depth_view, refine_depth, refine_problem

from helpers import directional_derivatives


def _scene(size, dtype=np.float32):
    """A bumpy cap (orthographic, pixel size 1, depth ~100 pixel units) and four photos of it
    under known SH lighting (lights from the camera's side, OpenCV axes: towards the camera is −z)."""
    rows, columns = np.mgrid[0:size, 0:size] + 0.5
    centre, radius = size / 2, 0.45 * size
    r2 = (columns - centre) ** 2 + (rows - centre) ** 2
    inside = r2 < (0.95 * radius) ** 2
    truth = 100.0 - np.sqrt(np.maximum(radius ** 2 - r2, 0)) + np.sin(columns / 3) * np.cos(rows / 4)
    truth = np.where(inside, truth, 0.0)
    points = np.stack([columns, rows, truth], axis=-1)
    with jax.enable_x64(True):
        normals, good = surface_normals(points, inside, np.broadcast_to([0.0, 0.0, 1.0], points.shape))
        normals, good = np.asarray(normals), np.asarray(good)
    rng = np.random.default_rng(7)
    coeffs = []
    for _ in range(4):
        direction = rng.normal(size=3)
        direction[2] = -abs(direction[2]) - 1.0
        direction /= np.linalg.norm(direction)
        light = np.zeros((9, 3))
        light[0] = 1.0
        light[1:4] = 0.8 * np.array([direction[1], direction[2], direction[0]])[:, None]  # (y, z, x) rows
        light[4:] = 0.1 * rng.normal(size=(5, 1))
        coeffs.append(light)
    images = np.stack([np.asarray(shade(jnp.asarray(c, dtype), jnp.asarray(normals, dtype), albedo=0.7))
                       for c in coeffs]).astype(dtype)
    return truth, inside, normals, good, images, rng


def _angles(a, b, where):
    return np.degrees(np.arccos(np.clip(np.sum(a[where] * b[where], axis=-1), -1, 1)))


@pytest.mark.slow
def test_refined_depth_converges_to_the_truth():
    """L-BFGS (RefineSettings(solver="lbfgs")): a noisy depth (σ = 0.3 pixel footprints, white)
    of a known bumpy cap and four noiseless photos under known lighting, the lighting not given:
    the bilevel refinement brings the depth to the truth. Measured (48 × 48): normals 11° → 0.2°
    mean error, depth RMS 0.30 → 0.02 footprints (15× closer); the alternating baseline, its
    lighting from the noisy normals, stops at 1.7°. Asserted with margins: ≤ 0.5° and ≤ 1/5 of
    the input's depth error."""
    truth, inside, normals, good, images, rng = _scene(48)
    noisy = np.where(inside, truth + 0.3 * rng.normal(size=truth.shape), 0.0)
    settings = RefineSettings(depth_weight=1e-4, smooth_weight=0.0, depth_blur=0.0, max_steps=200, solver="lbfgs")
    result = refine_depth(images, noisy, orthographic=1.0, albedo=0.7, settings=settings)
    before = _angles(result.initial_normals, normals, good).mean()
    after = _angles(result.normals, normals, good).mean()
    depth_before = np.sqrt(np.mean((noisy - truth)[good] ** 2))
    depth_after = np.sqrt(np.mean((result.depth - truth)[good] ** 2))
    assert before > 8.0
    assert after < 0.5, (before, after)
    assert depth_after < 0.2 * depth_before, (depth_before, depth_after)
    assert result.objective[-1] < 0.05 * result.objective[0]
    assert np.all(np.diff(result.objective) <= 1e-6 * result.objective[0])  # accepted steps only go down
    # the holes stay holes, the lighting found is the truth's shading
    assert np.all(result.depth[~inside] == 0)
    alternating = refine_depth(images, noisy, orthographic=1.0, albedo=0.7,
                               settings=RefineSettings(method="alternating", depth_weight=1e-4, smooth_weight=0.0,
                                                       depth_blur=0.0, max_steps=200, solver="lbfgs"))
    assert after < _angles(alternating.normals, normals, good).mean()


@pytest.mark.slow
def test_levenberg_marquardt_converges_to_the_truth():
    """The same noisy cap as above, refined by the Levenberg–Marquardt solver (RefineSettings(
    solver="levenberg-marquardt")): the bilevel refinement brings the depth to the truth in
    fewer steps than L-BFGS's. Measured (48 × 48, 25 steps): normals 9.9° → 0.34°, depth RMS
    0.30 → 0.05 footprints, F 0.744 → 0.011376 (L-BFGS converged at 0.011377 in 126 steps);
    asserted: ≤ 0.5°, ≤ 1/4 of the input's depth error, and F falls at every accepted step."""
    truth, inside, normals, good, images, rng = _scene(48)
    noisy = np.where(inside, truth + 0.3 * rng.normal(size=truth.shape), 0.0)
    settings = RefineSettings(depth_weight=1e-4, smooth_weight=0.0, depth_blur=0.0, max_steps=25,
                              solver="levenberg-marquardt")
    result = refine_depth(images, noisy, orthographic=1.0, albedo=0.7, settings=settings)
    after = _angles(result.normals, normals, good).mean()
    depth_before = np.sqrt(np.mean((noisy - truth)[good] ** 2))
    depth_after = np.sqrt(np.mean((result.depth - truth)[good] ** 2))
    assert _angles(result.initial_normals, normals, good).mean() > 8.0
    assert after < 0.5, after
    assert depth_after < 0.25 * depth_before, (depth_before, depth_after)
    assert result.steps <= 25 and len(result.objective) >= 2
    assert np.all(np.diff(result.objective) < 0)
    assert result.objective[-1] < 0.05 * result.objective[0]


@pytest.mark.slow
def test_a_levenberg_marquardt_step_is_the_damped_least_squares_step():
    """One step of the Levenberg–Marquardt solver from offsets y with damping μ is the minimiser
    of ‖r + J δ‖² + μ ‖δ‖², here solved densely (numpy's lstsq of [J; √μ I] δ = [−r; 0], J by
    jax.jacfwd of the residuals) against the solver's matrix-free LSMR (iterations enough to
    converge), and the damping falls after a step that lowers F (Nielsen's rule, μ ≥ μ/3)."""
    from invlight.refine import levenberg_marquardt_step

    with jax.enable_x64(True):
        truth, inside, normals, good, images, rng = _scene(12, np.float64)
        depth = np.where(inside, truth + 0.2 * rng.normal(size=truth.shape), 0.0)
        settings = RefineSettings(depth_weight=1e-2, smooth_weight=1e-3, depth_blur=0.0, levels=1,
                                  solver="levenberg-marquardt", cg_steps=400, cg_rtol=1e-13)
        problem = refine_problem(images.astype(np.float64), depth, orthographic=1.0, albedo=0.7, settings=settings)
        y = (jnp.zeros(problem.valid.shape, jnp.float64),)
        flat = lambda z: jnp.concatenate([r.ravel() for r in problem.residuals(problem.combine(z))])  # noqa: E731
        jacobian = np.asarray(jax.jacfwd(lambda v: flat((v.reshape(problem.valid.shape),)))(y[0].ravel()))
        residual = np.asarray(flat(y))
        damping = 0.05
        stacked = np.vstack([jacobian, np.sqrt(damping) * np.eye(jacobian.shape[1])])
        expected = np.linalg.lstsq(stacked, np.concatenate([-residual, np.zeros(jacobian.shape[1])]), rcond=None)[0]
        moved, value, new_damping, _, accept, iterations, before = levenberg_marquardt_step(
            problem, y, jnp.asarray(damping), jnp.asarray(2.0))
    assert bool(accept) and float(value) < float(before)
    assert float(before) == pytest.approx(0.5 * np.sum(residual ** 2), rel=1e-12)
    step = np.asarray(moved[0]).ravel()
    assert np.abs(expected).max() > 1e-3  # a real step
    np.testing.assert_allclose(step, expected, rtol=1e-6, atol=1e-8 * np.abs(expected).max())
    assert damping / 3 - 1e-15 <= float(new_damping) < damping


@pytest.mark.slow
@pytest.mark.parametrize(("method", "blur", "albedo"), [("bilevel", 0.0, 0.7), ("alternating", 0.0, 0.7),
                                                        ("bilevel", 2.0, "estimate")])
def test_objective_gradient_matches_central_differences(method, blur, albedo):
    """The gradient of the refinement objective w.r.t. the depth (bilevel: through the fit's
    implicit adjoint and the finite-difference normals; with the camera's blur in the depth term
    and the profiled albedo) against central differences of the objective, in float64, along
    random directions over the valid pixels."""
    with jax.enable_x64(True):
        truth, inside, normals, good, images, rng = _scene(20, np.float64)
        depth = np.where(inside, truth + 0.2 * rng.normal(size=truth.shape), 0.0)
        settings = RefineSettings(method=method, depth_weight=1e-3, smooth_weight=1e-3, depth_blur=blur, loss="cauchy")
        problem = refine_problem(images.astype(np.float64), depth, orthographic=1.0, albedo=albedo, settings=settings)
        objective = problem.objective
        arguments = (jnp.asarray(depth),)
        gradient = np.asarray(jax.grad(objective)(*arguments))
        assert np.all(np.isfinite(gradient))
        assert np.all(gradient[~inside] == 0)  # holes do not move
        assert np.abs(gradient).max() > 0
        for seed in range(3):
            direction = np.random.default_rng(seed).normal(size=depth.shape) * inside
            analytic, numeric = directional_derivatives(objective, arguments, 0, gradient, direction, step=1e-5)
            assert analytic == pytest.approx(numeric, rel=1e-5, abs=1e-10), (analytic, numeric)


def test_the_blurred_depth_term_is_zero_where_the_camera_blur_of_the_depth_is_the_measurement():
    """depth_blur = σ: the depth term compares G_σ ∗ d (normalised over the valid pixels) with the
    measured d0. For d0 made from a shape t by scipy's Gaussian filter (the same normalised
    convolution, an independent implementation), the term vanishes at t and not at d0 itself."""
    truth, inside, normals, good, images, rng = _scene(40)
    weight = scipy.ndimage.gaussian_filter(inside.astype(float), 2.5, mode="constant")
    measured = np.where(inside, scipy.ndimage.gaussian_filter(np.where(inside, truth, 0.0), 2.5, mode="constant")
                        / np.maximum(weight, 1e-12), 0.0)
    with jax.enable_x64(True):
        problem = refine_problem(images.astype(np.float64), measured, orthographic=1.0, albedo=0.7,
                                 settings=RefineSettings(depth_blur=2.5))
        at = {name: float(jnp.sum(problem.residuals(problem.offsets(jnp.asarray(d)))[1] ** 2))
              for name, d in (("truth", truth), ("measured", measured))}
    assert at["truth"] < 1e-20 and at["measured"] > 1e-4, at


def test_the_profiled_albedo_is_the_least_squares_albedo_of_each_pixel():
    """albedo="estimate": the data term's albedo is Σ_i v_i E_i / Σ_i E_i² per pixel and channel
    (E_i the photo's shading), so photos of a painted surface are explained at the true shape and
    lighting: there the profiled albedo is the paint and the data residuals vanish."""
    truth, inside, normals, good, images, rng = _scene(32, np.float64)
    paint = 0.4 + 0.5 * rng.random(images.shape[1:])
    painted = images / 0.7 * paint  # the scene's photos are rendered with albedo 0.7
    with jax.enable_x64(True):
        problem = refine_problem(painted, truth, orthographic=1.0, albedo="estimate",
                                 settings=RefineSettings(method="alternating", depth_blur=0.0))
        normals_ = problem.normals(problem.depth0)
        # The true lighting: the unpainted photos' exact fit (noiseless 9-term renders).
        coeffs = fit_lighting(images, normals_, albedo=0.7, per_image=True, mask=problem.used).coeffs
        albedo = np.asarray(problem.profile_albedo(coeffs, normals_))
        problem = eqx.tree_at(lambda p: p.fixed_coeffs, problem, coeffs)
        data = np.asarray(problem.residuals(jnp.zeros(problem.rows.shape))[0])
    used = np.asarray(problem.used[0])
    np.testing.assert_allclose(albedo[used], paint[used], rtol=1e-6)
    assert np.max(np.abs(data)) < 1e-6


def test_the_normals_are_those_of_invlight_normals_depth():
    """The refinement's normals of a perspective depth are depth_normals' (one rule)."""
    rows, columns = np.mgrid[0:30, 0:40]
    depth = 2.0 + 0.01 * columns + 0.2 * np.sin(rows / 5.0)
    camera = (40.0, 41.0, 20.0, 15.0)
    problem = refine_problem(np.ones((30, 40, 3), np.float32), depth, intrinsics=camera)
    expected = depth_normals(depth, camera)
    ours = np.asarray(problem.normals(problem.depth0))
    np.testing.assert_array_equal(np.any(ours != 0, axis=-1), expected.mask)
    np.testing.assert_allclose(ours, expected.normals, atol=1e-5)  # float32 points against float64


@pytest.mark.parametrize(("arguments", "message"), [
    ({"orthographic": 0.0}, "pixel size must be a finite number > 0"),
    ({"orthographic": -1.0}, "pixel size must be a finite number > 0"),
    ({"intrinsics": (1.0, 2.0)}, "intrinsics must be four finite numbers"),
    ({"intrinsics": (0.0, 2.0, 1.0, 1.0)}, "fx, fy > 0"),
    ({}, "give exactly one of"),
    ({"orthographic": 1.0, "intrinsics": (1.0, 1.0, 1.0, 1.0)}, "give exactly one of"),
])
def test_bad_views(arguments, message):
    with pytest.raises(InvlightError, match=message):
        depth_view((4, 5), **arguments)


def test_bad_inputs():
    images = np.ones((2, 10, 12, 3), np.float32)
    with pytest.raises(InvlightError, match="the depth map is 11x10 but the photos are 12x10"):
        refine_problem(images, np.ones((10, 11)), orthographic=1.0)
    with pytest.raises(InvlightError, match="no valid pixel"):
        refine_problem(images, np.full((10, 12), np.nan), orthographic=1.0)
    with pytest.raises(InvlightError, match="gives no normal"):
        refine_problem(images, np.eye(10, 12), orthographic=1.0)
    with pytest.raises(InvlightError, match="linear float"):
        refine_problem(images.astype(np.uint8), np.ones((10, 12)), orthographic=1.0)
    with pytest.raises(InvlightError, match="needs two or more photos"):
        refine_problem(images[0], np.ones((10, 12)), orthographic=1.0, albedo="estimate")
    with pytest.raises(InvlightError, match="method"):
        RefineSettings(method="newton")
    with pytest.raises(InvlightError, match="depth_weight"):
        RefineSettings(depth_weight=-1.0)
    with pytest.raises(InvlightError, match=r"solver=\.\.\.\) must be one of lbfgs, levenberg-marquardt; got 'newton'"):
        RefineSettings(solver="newton")
    with pytest.raises(InvlightError, match=r"cg_steps=\.\.\.\) must be an integer >= 1; got 0"):
        RefineSettings(cg_steps=0)
    for name in ("damping", "cg_rtol"):
        with pytest.raises(InvlightError, match=name + r"=\.\.\.\) must be a number > 0"):
            RefineSettings(**{name: 0.0})
