"""The design-matrix solver: normal equations with iterative refinement on the (M, 9) design,
then, for a robust loss, iteratively reweighted least squares (:mod:`invlight.fit._robust`), or
for the non-negativity prior (or ``method="levenberg-marquardt"``) Levenberg–Marquardt
(:mod:`invlight.fit._prior`). Any albedo layout; the summed solver covers the plain linear fit
with a constant albedo on large images."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp

from invlight.fit._design import sphere_grid_design
from invlight.fit._inputs import below_clip
from invlight.fit._linalg import gram_matrix, normal_equations
from invlight.fit._prior import levenberg_marquardt, penalty_matrix
from invlight.fit._result import FitResult, FitStatus
from invlight.fit._robust import (
    CAUCHY_TUNING,
    HUBER_TUNING,
    MAD_TO_SIGMA,
    adaptive_tuning,
    gaussian_tail_excess,
    judged_least_squares,
    reweighted_least_squares,
    robust_weights,
    weighted_median_abs,
)
from invlight.fit._statistics import assemble_result, sandwich_scores


def solve_censored(values, weights, basis, albedo, config, judge=None) -> FitResult:
    """:func:`solve`, and with a clip level a second solve without the pixels near it."""
    first = solve(values, weights, basis, albedo, config, judge)
    if config.clip_level is None:
        return first
    prediction = jnp.broadcast_to(albedo, albedo.shape[:2] + (values.shape[-1],)) * (basis @ first.coeffs)[None]
    return solve(values, weights * below_clip(prediction, first.rms, config), basis, albedo, config, judge)


def solve(values, weights, design, albedo, config, judge=None) -> FitResult:
    """One problem: values (N, M, C), weights (N, M), design (M, K), albedo (Na, Ma, C or 1).

    K = 9 columns for order-2 light, (L + 1)² for a shadow-aware fit of order-L light. ``judge``
    (M, 25), the SH of the normal up to l = 4 (the 9 design columns first), or None: a robust
    fit without the non-negativity prior ends with :func:`invlight.fit._robust.judged_least_squares`."""
    dtype = values.dtype
    size = design.shape[-1]
    channels = values.shape[-1]
    eps = jnp.finfo(dtype).eps
    used = jnp.sum(weights)
    n = jnp.maximum(used, 1.0)
    # Work in units of the data scale s: coefficients O(1), tolerances and ridge scale-free.
    scale = jnp.sum(weights[..., None] * jnp.abs(values)) / (n * channels)
    scale = jnp.where(scale > jnp.finfo(dtype).tiny / eps, scale, 1.0)
    values = values / scale
    constant_albedo = albedo.shape[0] == 1 and albedo.shape[1] == 1
    albedo = jnp.broadcast_to(albedo, albedo.shape[:2] + (channels,))

    def omega_of(per_pixel):
        """Σ_n over images of weights × per_pixel (broadcast to (N, M, C)) → (M, C)."""
        return jnp.sum(weights[..., None] * per_pixel, axis=0)

    # Normal equations: G_c L_c = b_c.
    shared = gram_matrix(design, jnp.sum(weights, axis=0))  # also gives the coverage below
    if constant_albedo:
        gram = shared[None] * (albedo[0, 0] ** 2)[:, None, None]
    else:
        gram = gram_matrix(design, omega_of(albedo**2))
    ridge = config.ridge * n

    def rhs(residual_values):
        return (design.T @ omega_of(albedo * residual_values)).T  # (C, 9)

    def predict(coeffs):  # coeffs (K, C) → (N, M, C)
        return albedo * (design @ coeffs)[None]

    linear_solve, _ = normal_equations(gram, ridge)

    coeffs_t = linear_solve(rhs(values))
    for _ in range(config.thresholds.refinement_steps):
        coeffs_t = coeffs_t + linear_solve(rhs(values - predict(coeffs_t.T)) - ridge * coeffs_t)
    coeffs = coeffs_t.T  # (K, C)
    iterations = 1 + config.thresholds.refinement_steps
    status = FitStatus.successful
    fallback = jnp.asarray(0)

    grid_design = jnp.asarray(sphere_grid_design(math.isqrt(size) - 1), dtype)  # (G, K), a constant
    mean_albedo = jnp.sum(weights[..., None] * albedo, axis=(0, 1)) / n

    sigma = jnp.full((channels,), jnp.nan, dtype)
    if config.robust != "none":
        if config.robust_scale is not None:
            sigma = jnp.full((channels,), config.robust_scale, dtype) / scale
            rounds = 1
        else:
            sigma = MAD_TO_SIGMA * weighted_median_abs(values - predict(coeffs), weights, used)
            rounds = 2  # the scale of least-squares residuals is inflated by the outliers
        # Noiseless data give σ = 0; a floor keeps the loss defined (1e-4 of the mean value).
        sigma = jnp.maximum(sigma, 1e-4)
        total_steps = jnp.asarray(0)
        if config.nonnegative:
            # The start and the fallback keep the prior: the penalised least-squares fit, not the
            # plain one (a robust fit that fell back would otherwise drop nonnegative=True).
            coeffs, status, total_steps = levenberg_marquardt(
                coeffs, values, weights, design, albedo, grid_design, mean_albedo, n, config)
        least_squares_coeffs = coeffs
        converged = jnp.asarray(True)
        for round_index in range(rounds):
            coeffs, robust_status, steps = reweighted_least_squares(
                coeffs, values, weights, design, albedo, sigma, grid_design, mean_albedo, n, config
            )
            converged = converged & (robust_status == FitStatus.successful)
            total_steps = total_steps + steps
            if round_index + 1 < rounds:
                sigma = jnp.maximum(
                    MAD_TO_SIGMA * weighted_median_abs(values - predict(coeffs), weights, used), 1e-4
                )
        # The adaptive stage (_robust.adaptive_tuning says why): from the 95%-efficiency fit, the
        # tuning constant raised to the residuals' Gaussian-tail cutoff, σ kept. The losses
        # depend on c σ only, so the stage runs the same IRLS with σ stretched by c / c₀.
        nominal = HUBER_TUNING if config.robust == "huber" else CAUCHY_TUNING
        tail_excess, cutoff = gaussian_tail_excess(values - predict(coeffs), weights, sigma)
        tuning = adaptive_tuning(config.robust, cutoff)
        coeffs, robust_status, steps = reweighted_least_squares(
            coeffs, values, weights, design, albedo, sigma * tuning / nominal, grid_design, mean_albedo, n, config
        )
        converged = converged & (robust_status == FitStatus.successful)
        total_steps = total_steps + steps
        huber_tuning = adaptive_tuning("huber", cutoff)
        # IRLS converges linearly, and slowly when many pixels sit where the loss bends (a
        # specular object with interreflections, one ill-conditioned view: ~400 Cauchy steps,
        # docs/design/fit.md, "Fallback"). A fit that does not converge falls back rather than
        # fail on valid data: Cauchy to Huber (convex: one minimum) from the least-squares start,
        # then to the least-squares fit itself, and the result says which (``fallback``).
        fallback = jnp.where(converged, 0, 2)
        if config.robust == "cauchy":
            huber_config = dataclasses.replace(config, robust="huber")

            def huber_fit(_):
                return reweighted_least_squares(
                    least_squares_coeffs, values, weights, design, albedo, sigma * huber_tuning / HUBER_TUNING,
                    grid_design, mean_albedo, n, huber_config)

            huber_coeffs, huber_status, huber_steps = jax.lax.cond(
                converged, lambda _: (coeffs, robust_status, jnp.asarray(0, total_steps.dtype)), huber_fit, None)
            use_huber = ~converged & (huber_status == FitStatus.successful)
            coeffs = jnp.where(use_huber, huber_coeffs, coeffs)
            total_steps = total_steps + jnp.where(converged, 0, huber_steps)
            fallback = jnp.where(use_huber, 1, fallback)
        coeffs = jnp.where(fallback == 2, least_squares_coeffs, coeffs)
        judged = None
        if judge is not None and not config.nonnegative:
            judged_coeffs, judged_weights, judged_status, steps = judged_least_squares(
                values, weights, design, judge, albedo, sigma * tuning / nominal, n, config)
            # Only after the loss's own adaptive fit converged; otherwise its fallback stands.
            judged = (fallback == 0) & (judged_status == FitStatus.successful)
            coeffs = jnp.where(judged, judged_coeffs, coeffs)
            total_steps = total_steps + steps
        iterations = total_steps
    elif config.nonnegative or config.method == "levenberg-marquardt":
        coeffs, lm_status, steps = levenberg_marquardt(
            coeffs, values, weights, design, albedo, grid_design, mean_albedo, n, config
        )
        status = FitStatus.where(status == FitStatus.successful, lm_status, status)
        iterations = steps

    # Statistics, in the data's units.
    residuals = values - predict(coeffs)
    rms = jnp.sqrt(jnp.sum(weights[..., None] * residuals**2, axis=(0, 1)) / n) * scale
    mean_value = jnp.sum(weights[..., None] * values, axis=(0, 1)) / n * scale
    if config.robust != "none":
        # The weights of the loss whose fit is returned (a fallback's, ones for least squares).
        loss_weights = robust_weights(residuals, (sigma * tuning / nominal)[None, None, :], config.robust)
        if config.robust == "cauchy":
            huber_weights = robust_weights(residuals, (sigma * huber_tuning / HUBER_TUNING)[None, None, :], "huber")
            loss_weights = jnp.where(fallback == 1, huber_weights, loss_weights)
        loss_weights = jnp.where(fallback == 2, 1.0, loss_weights)
        if judged is not None:
            loss_weights = jnp.where(judged, judged_weights, loss_weights)
        tuning = jnp.where(fallback == 1, huber_tuning, tuning)
        outliers = jnp.abs(residuals) > tuning * sigma
        outlier_fraction = jnp.sum(weights[..., None] * outliers, axis=(0, 1)) / n
        robust_scale = sigma * scale
        robust_tuning = tuning
    else:
        loss_weights = 1.0  # no (N, M, C) array of ones over all pixels
        outlier_fraction = jnp.full((channels,), jnp.nan, dtype)
        robust_scale = sigma
        robust_tuning = tail_excess = None
    # Sandwich covariance H⁻¹ B H⁻¹ n/(n − 9): H the (IRLS-weighted) Gauss–Newton matrix, B the
    # outer products of the per-pixel scores; consistent under heteroscedastic noise (8-bit
    # quantisation and shot noise grow with brightness), where σ² G⁻¹ is not.
    if config.robust == "none" and constant_albedo:
        hessian = gram
    else:
        hessian = gram_matrix(design, omega_of(albedo**2 * loss_weights))
    hessian = hessian + ridge * jnp.eye(size, dtype=dtype)
    if config.nonnegative:
        hessian = hessian + penalty_matrix(coeffs, grid_design, mean_albedo, n)
    scores = sandwich_scores(design, weights, (albedo * loss_weights * residuals) ** 2, used, config.thresholds)
    return assemble_result(
        coeffs,
        gram=gram,
        hessian=hessian,
        scores=scores,
        shared=shared,
        used=used,
        scale=scale,
        rms=rms,
        mean_value=mean_value,
        robust_scale=robust_scale,
        outlier_fraction=outlier_fraction,
        status=status,
        iterations=iterations,
        robust=config.robust,
        ridge=config.ridge,
        fallback=fallback,
        robust_tuning=robust_tuning,
        tail_excess=tail_excess,
    )
