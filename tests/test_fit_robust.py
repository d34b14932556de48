"""The robust SH fit (iteratively reweighted least squares) against a slow numpy oracle (issue 11).

The oracle is written from the documented behaviour of ``fit_lighting(loss=...)``, not from the
code: start from least squares, σ = 1.4826 × median |r| per channel (at least 1e-4 of the mean
|value|), iterate the IRLS weights of the loss to convergence in float64, re-estimate σ from the
robust residuals once, iterate again; then the adaptive stage: Gervini & Yohai's tail excess d
and cutoff t of the residuals (a direct loop over the sorted |r|/σ), the tuning constant raised
to max(c, t) (Huber) or max(c, 2t) (Cauchy), iterate again with σ kept; then the judged stage:
the same IRLS at that c σ over all polynomials of the normal of degree ≤ 4 (on the sphere the
span of the SH up to l = 4), from their least-squares fit, and the 9 terms fitted by weighted
least squares under the loss's weights of its residuals.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from helpers import A_HAT, eq3_exact, render, sphere_view
from invlight.fit import Cauchy, Huber, fit_lighting

MAD_TO_SIGMA = 1.482602218505602  # 1/Φ⁻¹(3/4)
TUNING = {"huber": 1.345, "cauchy": 2.3849}


def irls_oracle(values, normals, robust):
    """(9, C) float64: the robust fit of ``values`` (P, C) on unit ``normals`` (P, 3), in numpy."""
    design = eq3_exact(normals) * A_HAT / math.pi
    values = np.asarray(values, np.float64)
    floor = 1e-4 * np.mean(np.abs(values))

    def loss_weights(basis, coeffs, sigma, tuning):
        u = np.abs(values - basis @ coeffs) / sigma
        if robust == "cauchy":
            return 1.0 / (1.0 + (u / tuning) ** 2)
        return np.minimum(1.0, tuning / np.maximum(u, 1e-30))

    def weighted(basis, weights):  # per channel, least squares of √w rows (any rank)
        return np.stack([np.linalg.lstsq(np.sqrt(weights[:, c, None]) * basis,
                                         np.sqrt(weights[:, c]) * values[:, c], rcond=1e-10)[0]
                         for c in range(values.shape[1])], 1)

    def iterate(basis, coeffs, sigma, tuning):
        for _ in range(2000):
            new = weighted(basis, loss_weights(basis, coeffs, sigma, tuning))
            done = np.max(np.abs(basis @ (new - coeffs))) < 1e-12 * np.max(np.abs(basis @ new))
            coeffs = new
            if done:
                return coeffs
        return coeffs

    coeffs = np.linalg.lstsq(design, values, rcond=None)[0]
    for _ in range(2):
        sigma = np.maximum(MAD_TO_SIGMA * np.median(np.abs(values - design @ coeffs), axis=0), floor)
        coeffs = iterate(design, coeffs, sigma, TUNING[robust])
    cutoff = np.array([tail_cutoff(u) for u in (np.abs(values - design @ coeffs) / sigma).T])
    tuning = np.maximum(TUNING[robust], cutoff if robust == "huber" else 2 * cutoff)
    x, y, z = (normals / np.linalg.norm(normals, axis=-1, keepdims=True)).T  # the span needs |n| = 1
    polynomials = np.stack([x**a * y**b * z**c for a in range(5) for b in range(5 - a) for c in range(5 - a - b)], 1)
    smooth = iterate(polynomials, np.linalg.lstsq(polynomials, values, rcond=1e-10)[0], sigma, tuning)
    return weighted(design, loss_weights(polynomials, smooth, sigma, tuning))


def tail_cutoff(u, start=2.5):
    """Gervini & Yohai's cutoff: the largest |r|/σ once the n·d largest are set aside, d the
    largest excess of |N(0, 1)|'s distribution over the empirical one (just below each u ≥ 2.5)."""
    u = np.sort(u)
    n = len(u)
    excess = max([math.erf(value / math.sqrt(2)) - i / n for i, value in enumerate(u) if value >= start] + [0.0])
    return u[n - 1 - math.floor(n * excess + 1e-9)]


def painted_sphere_with_highlights(seed, size=64):
    """One float32 view of a sphere, albedo 0.6–1.4 per pixel and 10% highlights (+1), both
    mirror-symmetric in x, under a light symmetric in x: L11, L2-2 and L21 are 0, their fits
    float32 rounding only (the case where a per-coefficient absolute tolerance cannot be met)."""
    rng = np.random.default_rng(seed)
    normals = sphere_view(size, (0.0, 0.0, 1.0))
    truth = np.zeros((9, 3), np.float32)
    truth[0], truth[1], truth[2], truth[6] = [3.0, 2.5, 2.0], [0.6, 0.5, 0.4], [1.0, 0.8, 0.6], [-0.3, -0.2, -0.1]
    used = np.any(normals != 0, axis=-1)
    left = np.arange(size)[None, :] < size // 2
    albedo = rng.uniform(0.6, 1.4, size=(size, size)).astype(np.float32)
    albedo = np.where(left, albedo, albedo[:, ::-1])
    highlight = used & (rng.random((size, size)) < 0.1)
    highlight = np.where(left, highlight, highlight[:, ::-1])
    image = render(truth, normals) * albedo[..., None]
    image[highlight] += 1.0
    return image, normals, used


@pytest.mark.slow  # one float32 Cauchy program (with its Huber fallback): ~10 s to compile on 2 cores
def test_float32_robust_fit_stops_at_the_oracle_in_few_steps():
    """Five float32 Cauchy fits of 3228 pixels each (one compiled program) meet the oracle to
    1e-5 of the largest coefficient in ≤ 30 IRLS steps (two rounds, the adaptive stage and the
    judged stage's order-4 fit: measured 20–23 in all; 9–20 before the judged stage). With the stopping test
    atol + rtol |L| per coefficient (float32: 1e-7 + 1e-5 |L|), measured before the change,
    these took 17–58 steps (43, 24, 17, 21, 58): the zero coefficients jitter at float32
    rounding, above 1e-7; on DiLiGenT's cat (45 000 pixels) every such fit ran out of steps."""
    steps = []
    for seed in range(1, 6):
        image, normals, used = painted_sphere_with_highlights(seed)
        result = fit_lighting(image, normals, loss=Cauchy())
        assert bool(result.success) and int(result.fallback) == 0, (seed, result.message, int(result.fallback))
        reference = irls_oracle(image[used], normals[used].astype(np.float64), "cauchy")
        error = np.max(np.abs(np.asarray(result.coeffs, np.float64) - reference)) / np.max(np.abs(reference))
        assert error < 1e-5, (seed, error)
        steps.append(int(result.iterations))
    assert max(steps) <= 30, steps


def lamp_and_ambient(outliers: bool):
    """A 32² sphere view under one lamp (3 × max(0, n·ω), ω 36° off the view) and an ambient
    0.5, float32 noise σ = 0.002: its residuals from any 9-term fit are the truncation misfit
    of the lamp's clamped cosine, spread over the whole disc (floor 3.6% of E), light-tailed;
    ``outliers``: 10% of the pixels get highlights of +0.3..+1 (150–500 σ)."""
    rng = np.random.default_rng(1)
    normals = sphere_view(32)
    used = np.any(normals != 0, axis=-1)
    light = np.array([0.5, 0.3, 0.81]) / np.linalg.norm([0.5, 0.3, 0.81])
    exact = 3.0 * np.maximum(normals.astype(np.float64) @ light, 0.0) + 0.5  # E(n), all channels
    image = np.repeat((exact / math.pi)[..., None], 3, axis=-1) + rng.normal(0.0, 0.002, (32, 32, 3))
    if outliers:
        image += ((rng.random((32, 32)) < 0.1) * rng.uniform(0.3, 1.0, (32, 32)))[..., None]
    image = np.where(used[..., None], image, 0.0).astype(np.float32)
    return image, normals, used, exact[used]


@pytest.mark.slow  # one robust program of 32² pixels per loss: ~20 s each on a loaded 2-core machine
@pytest.mark.parametrize("loss", [Huber(), Cauchy()], ids=["huber", "cauchy"])
def test_misfit_spread_over_the_object_keeps_the_least_squares_projection(loss):
    """Misfit spread over the object: the robust fit within 5% of least squares' irradiance error
    (at the 95%-efficiency constants alone, a float64 numpy re-run of the former stages on the
    same set-up was about 16% (Huber) and 84% (Cauchy) worse: trimming the misfit's larger half
    biases the fit); gross outliers: far better than least squares. Least
    squares is numpy's (an independent oracle), the error the relative RMS of E over the disc."""
    design = eq3_exact(sphere_view(32)[np.any(sphere_view(32) != 0, axis=-1)].astype(np.float64)) * A_HAT

    def error(coeffs):
        return np.linalg.norm(design @ np.asarray(coeffs, np.float64)[:, 1] - exact) / np.linalg.norm(exact)

    for outliers in (False, True):
        image, normals, used, exact = lamp_and_ambient(outliers)
        least_squares = np.linalg.lstsq(design / math.pi, image[used][:, 1].astype(np.float64), rcond=None)[0]
        plain = np.linalg.norm(design @ least_squares - exact) / np.linalg.norm(exact)
        result = fit_lighting(image, normals, loss=loss)
        assert bool(result.success) and int(result.fallback) == 0, result.message
        if not outliers:
            assert error(result.coeffs) < 1.05 * plain, (error(result.coeffs), plain)
            # Measured: Huber 1.029 × least squares at c = 2.7–2.8 σ, the constant well above 1.345.
            assert np.all(np.asarray(result.robust_tuning) > 1.5 * TUNING[loss.name]), result.robust_tuning
        else:
            # Measured: least squares 9.6%, Huber 3.8%, Cauchy 3.6% (the 3.6% floor).
            assert error(result.coeffs) < 0.5 * plain, (error(result.coeffs), plain)
            # The highlights are seen: 10% of the pixels, plus the misfit's own tail (measured
            # 0.075–0.08 without them): 0.12 (Huber), 0.13 (Cauchy).
            fraction = np.asarray(result.tail_excess)
            assert np.all((fraction > 0.09) & (fraction < 0.2)), fraction
