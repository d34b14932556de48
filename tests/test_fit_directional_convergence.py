"""When a directional fit has converged (invlight.fit.stationary).

Levenberg–Marquardt stops on small changes between accepted steps; at the optimum of a float32
problem every trial step can be rejected (the loss's rounding noise exceeds the decrease it
predicts), and the solve runs out of steps at a point that is already the answer (DiLiGenT's
ball: 2 of 96 photos). Checks: the certificate accepts a least-squares optimum and refuses a
point one tenth of a standard error away (a linear problem whose optimum numpy gives); a fit
whose tolerances cannot be met (rtol = atol = 0) runs out of steps at its optimum and says
success, with the light within its noise of the truth; the same fit stopped after one step
says why it failed.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from invlight.fit import FitStatus, FitThresholds, Solver, fit_lighting, stationary
from invlight.lights import Directional


def test_stationary_accepts_the_optimum_and_refuses_a_tenth_of_a_standard_error():
    generator = np.random.default_rng(4)
    design = generator.normal(size=(400, 3))
    target = design @ np.array([1.0, -2.0, 0.5]) + 0.1 * generator.normal(size=400)
    optimum, *_ = np.linalg.lstsq(design, target, rcond=None)
    s2 = np.sum((design @ optimum - target) ** 2) / (400 - 3)
    covariance = s2 * np.linalg.inv(design.T @ design)

    def residual_fn(y):
        return {"pixels": jnp.asarray(design, jnp.float32) @ y["x"] - jnp.asarray(target, jnp.float32)}

    def at(point):
        return bool(stationary(residual_fn, {"x": jnp.asarray(point, jnp.float32)}))

    assert at(optimum)
    # Moved along the first parameter by a multiple of its standard error: the Gauss–Newton step
    # back is that many standard errors of that combination (≥ the fraction 0.01 at 0.1, below at 0.001).
    error = np.sqrt(covariance[0, 0])
    assert not at(optimum + [0.1 * error, 0.0, 0.0])
    assert at(optimum + [0.001 * error, 0.0, 0.0])


def noisy_sphere(size=24, seed=5):
    c = (np.arange(size) + 0.5) / size * 2 - 1
    x, y = np.meshgrid(c, -c)
    r2 = x * x + y * y
    normals = np.stack([x, y, np.sqrt(np.clip(1 - r2, 0, None))], -1)
    normals[r2 >= 1] = 0
    light = np.array([0.45, 0.3, 0.84]) / np.linalg.norm([0.45, 0.3, 0.84])
    valid = r2 < 1
    image = np.maximum(normals @ light, 0)[..., None] * np.array([2.0, 1.6, 1.2]) / np.pi
    image = image + 0.01 * np.random.default_rng(seed).normal(size=image.shape)
    return (np.where(valid[..., None], image, 0).astype(np.float32), normals.astype(np.float32), light)


@pytest.mark.slow
@pytest.mark.parametrize("max_steps", [1, 24])
def test_a_fit_out_of_steps_says_success_only_at_its_optimum(max_steps):
    image, normals, light = noisy_sphere()
    # rtol = atol = 0: Levenberg–Marquardt's own test can never pass, every solve runs out of steps.
    zero = 0.0
    result = fit_lighting(image, normals, model=Directional(ambient="none"),
                          solver=Solver(starts=1, rtol=zero, atol=zero, max_steps=max_steps))
    error = np.degrees(np.arccos(np.clip(np.asarray(result.params["directions"][0], np.float64) @ light, -1, 1)))
    if max_steps == 1:
        # One step from the l ≤ 1 start: not at the optimum, and the result says why.
        assert not bool(result.success)
        assert result.result == FitStatus.nonlinear_max_steps_reached
        assert "maximum number of steps" in result.message
    else:
        assert bool(result.success), result.message
        assert int(result.iterations) == max_steps  # it did run out of steps
        # The light within 3 standard errors of the truth (the noise's own scatter).
        assert error < 3 * float(result.param_errors["directions"][0]) + 1e-3, (error, result.param_errors["directions"])


@pytest.mark.slow
def test_per_image_groups_pad_to_one_shape_and_keep_each_photo_its_light():
    """3 photos in groups of 2 (padded to 4 with a copy of the last), ambient "none" (whose
    zero-size ambient arrays once broke the groups' reshape): each photo gets its own light."""
    size = 16
    c = (np.arange(size) + 0.5) / size * 2 - 1
    x, y = np.meshgrid(c, -c)
    r2 = x * x + y * y
    normals = np.stack([x, y, np.sqrt(np.clip(1 - r2, 0, None))], -1)
    normals[r2 >= 1] = 0
    lights = np.array([[0.3, 0.2, 0.93], [-0.4, 0.1, 0.91], [0.1, -0.5, 0.86]])
    lights /= np.linalg.norm(lights, axis=-1, keepdims=True)
    images = np.stack([np.maximum(normals @ d, 0)[..., None] * [1.0, 0.8, 0.6] / np.pi for d in lights])
    # Groups of 2 images (FitThresholds.image_group): 3 photos are 2 groups, the second padded.
    result = fit_lighting(images.astype(np.float32), normals.astype(np.float32), model=Directional(1, "none"),
                          per_image=True,
                          solver=Solver(max_steps=64, rtol=1e-4, atol=1e-6, thresholds=FitThresholds(image_group=2)))
    assert result.params["directions"].shape == (3, 1, 3) and result.params["ambient"].shape == (3, 0, 3)
    assert np.all(np.asarray(result.success))
    errors = np.degrees(np.arccos(np.clip(np.sum(np.asarray(result.params["directions"][:, 0]) * lights, -1), -1, 1)))
    assert np.all(errors < 0.05), errors  # float32 at rtol 1e-4; the three lights are 25–40° apart
