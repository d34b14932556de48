"""jax.grad of a float32 fit through the summed solver (x64 off), against the design-matrix solver.

The summed solver computes in float64 inside a float32 program (``jax.enable_x64`` inside the
trace). JAX builds the derivative later, outside that block; without
``invlight.fit._summed.float64_derivatives`` the gradient failed on the dtypes (a custom JVP
rule's float32 primal, then a float32/float64 scatter in the backward pass). The design-matrix
solver (below ``FitThresholds.summed_pixels``) solves the same least-squares problem, so the
gradients of the two must agree; a float64 central difference checks the direction of one.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from invlight.fit import FitThresholds, Solver, fit_lighting

from helpers import random_lighting, render, sphere_view

SUMMED = Solver(thresholds=FitThresholds(summed_pixels=0))  # the summed solver at every size
DESIGNED = Solver(thresholds=FitThresholds(summed_pixels=2 ** 62))  # the design-matrix solver at every size


def _problem(size, seed):
    rng = np.random.default_rng(seed)
    normals = np.stack([sphere_view(size, (0.4, 0.1, 1.0)), sphere_view(size, (-0.5, 0.3, 1.0))])
    albedo = np.array([0.9, 0.6, 0.4], np.float32)
    images = render(random_lighting(seed), normals, albedo=albedo)
    images = (images + rng.normal(scale=0.01, size=images.shape)).astype(np.float32)
    mask = rng.random(images.shape[:3]) > 0.1
    weights = rng.normal(size=(2, 9, 3)).astype(np.float32)
    return images, normals, albedo, mask, weights


@pytest.mark.parametrize("per_image", [False, True])
def test_float32_gradients_of_the_summed_solver_equal_the_design_matrix_solvers(per_image):
    assert not jax.config.jax_enable_x64  # the float32 program, as a caller without x64 runs it
    images, normals, albedo, mask, weights = _problem(24, seed=41)
    weights = weights if per_image else weights[0]

    def loss(solver):
        def of(images_, normals_, albedo_):
            fit = fit_lighting(images_, normals_, albedo=albedo_, mask=mask, per_image=per_image, solver=solver)
            return jnp.sum(weights * fit.coeffs)
        return of

    arguments = tuple(jnp.asarray(a) for a in (images, normals, albedo))
    # The two thresholds do give two programs (the summed solver's sums, the design's matrix).
    assert str(jax.make_jaxpr(loss(SUMMED))(*arguments)) != str(jax.make_jaxpr(loss(DESIGNED))(*arguments))
    summed = jax.jit(jax.grad(loss(SUMMED), argnums=(0, 1, 2)))(*arguments)
    designed = jax.jit(jax.grad(loss(DESIGNED), argnums=(0, 1, 2)))(*arguments)
    for name, a, b in zip(["images", "normals", "albedo"], summed, designed):
        a, b = np.asarray(a), np.asarray(b)
        assert a.dtype == np.float32 and np.all(np.isfinite(a)), name
        # float32 solves of a 9 x 9 system: agreement to ~1e-4 of the gradient's scale.
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-4 * np.max(np.abs(b)), err_msg=name)


def test_float32_gradient_of_the_summed_solver_equals_a_float64_central_difference():
    images, normals, albedo, mask, weights = _problem(24, seed=42)

    def loss(images_, normals_):
        return jnp.sum(weights[0] * fit_lighting(images_, normals_, albedo=albedo, mask=mask, solver=SUMMED).coeffs)

    gradient = np.asarray(jax.grad(loss, argnums=1)(jnp.asarray(images), jnp.asarray(normals)), np.float64)
    direction = np.random.default_rng(42).normal(size=normals.shape) * np.any(normals != 0, -1, keepdims=True)
    with jax.enable_x64(True):  # the same loss in float64, differenced
        wide = (images.astype(np.float64), normals.astype(np.float64))

        def along(t):
            return float(jnp.sum(weights[0] * fit_lighting(wide[0], wide[1] + t * direction, albedo=albedo, mask=mask,
                                                           solver=SUMMED).coeffs))

        step = 1e-5
        numeric = (along(step) - along(-step)) / (2 * step)
    assert float(np.sum(gradient * direction)) == pytest.approx(numeric, rel=2e-3)
