"""Robust fits that do not converge fall back instead of failing (issue 11).

The iteratively reweighted least squares of a robust SH fit converges linearly; a fit that runs
out of steps (DiLiGenT's reading figure, image 052, did, under the float32 stopping test that
rounding could not meet: it now converges) falls back: Cauchy to Huber (from the
least-squares start), then to the least-squares fit, succeeds, and says so in ``fallback``, the
verdict and the statistics.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from helpers import sphere_normals
from invlight.fit import FALLBACKS, Albedo, Cauchy, Solver, fit_lighting
from invlight.irradiance import shade


def outlier_image(size=32, seed=3):
    """One float32 view (32²: tests/test_fit_robust.py's Cauchy program) with 15% highlights."""
    generator = np.random.default_rng(seed)
    normals = sphere_normals(size)
    coeffs = np.zeros((9, 3), np.float32)
    coeffs[0] = 1.5
    coeffs[1:4] = [[0.3, 0.2, 0.1], [0.6, 0.5, 0.4], [0.2, 0.3, 0.2]]
    image = np.asarray(shade(coeffs, normals), np.float32) / np.pi
    image += generator.normal(0, 0.005, image.shape).astype(np.float32)
    image[generator.random(image.shape[:2]) < 0.15] += 0.5  # highlights
    return np.where(np.any(normals != 0, -1)[..., None], image, 0).astype(np.float32), normals


def test_a_robust_fit_out_of_steps_falls_back_to_least_squares():
    image, normals = outlier_image()
    plain = fit_lighting(image, normals, solver=Solver(method="levenberg-marquardt"))
    robust = fit_lighting(image, normals, loss=Cauchy(), solver=Solver(max_steps=1))  # cannot converge in 1 step
    assert bool(robust.success), robust.message
    assert FALLBACKS[int(robust.fallback)] == "least-squares"
    np.testing.assert_allclose(robust.coeffs, fit_lighting(image, normals).coeffs, rtol=1e-5, atol=1e-6)
    del plain
    assert "the cauchy fit did not converge within max_steps: the least-squares fit is returned" in robust.verdict()
    assert robust.statistics()["fallback"] == "least-squares"
    converged = fit_lighting(image, normals, loss=Cauchy())
    assert int(converged.fallback) == 0 and bool(converged.success)
    assert converged.statistics()["fallback"] == "none"


@pytest.mark.slow
@pytest.mark.shared_data
def test_the_reading_figure_cauchy_fit_no_longer_fails(shared_data):
    from invlight.io import read_image

    reading = shared_data / "diligent" / "reading"
    if not reading.is_dir():
        pytest.skip(f"the DiLiGenT reading figure is not at {reading}")
    normals = np.load(reading / "normals.npy")
    image = read_image(reading / "images" / "052.png", colorspace="linear")
    result = fit_lighting(image, normals, saturated=np.any(image >= 1.0, axis=-1), loss=Cauchy(),
                          albedo=Albedo(known=False))
    assert bool(result.success), result.message
    # Before the fallback this fit ended with "The maximum number of steps was reached"; then it
    # fell back to least squares. Both were the float32 stopping test (per-coefficient atol 1e-7,
    # below the rounding jitter of the IRLS step): with the test in units of each channel's
    # largest coefficient the Cauchy fit itself converges, in a few dozen steps.
    assert FALLBACKS[int(result.fallback)] == "none", FALLBACKS[int(result.fallback)]
    assert int(result.iterations) < 100, int(result.iterations)
    print("reading 052 cauchy:", FALLBACKS[int(result.fallback)], int(result.iterations))
