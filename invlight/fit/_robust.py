"""Robust losses (Huber, Cauchy): their IRLS weights, the residual scale, and the robust fit by
iteratively reweighted least squares as an optimistix fixed point.

A robust SH fit runs in three stages: IRLS at the loss's 95%-efficiency tuning constant, an
adaptive stage whose constant is raised to the residuals' Gaussian-tail cutoff
(:func:`adaptive_tuning`), and a last, judged stage (:func:`judged_least_squares`, not with the
non-negativity prior): the 9 terms by least squares under the loss's weights judged against an
order-4 fit, so that the clamped cosine's l = 4 part, signal the 9 terms cannot fit, is not taken
for outliers. Why each stage and what was measured on real photos: docs/design/fit.md
("Robust losses").
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import jax.scipy.special as special

from invlight.fit._linalg import cholesky_solve, gram_matrix, jacobi_scaled, normal_equations
from invlight.fit._prior import penalty_matrix
from invlight.fit._result import from_optimistix

#: Tuning constants (in units of the residuals' robust standard deviation) giving 95% efficiency
#: under Gaussian noise: the usual choices (Huber 1964; Holland & Welsch 1977). These four stay
#: module constants, not settings: each is a property of the Gaussian or the cited method's own
#: choice (the adaptive stage moves the tuning constant from the data, _linear.py).
HUBER_TUNING = 1.345
CAUCHY_TUNING = 2.3849
#: 1/Φ⁻¹(3/4): the median absolute deviation of Gaussian noise times this is its σ (mathematical).
MAD_TO_SIGMA = 1.482602218505602
#: Where the comparison of the residuals' tail with the Gaussian one starts (|r|/σ ≥ η): Gervini
#: & Yohai (2002)'s choice; below it a Gaussian's own tail mass is too large to tell outliers.
TAIL_START = 2.5


def robust_weights(residuals, sigma, robust):
    """IRLS weights ψ(r)/r of the loss, in (0, 1]."""
    if robust == "none":
        return jnp.ones_like(residuals)
    u = jnp.abs(residuals) / sigma
    if robust == "huber":
        return jnp.minimum(1.0, HUBER_TUNING / jnp.maximum(u, 1e-30))
    t = (u / CAUCHY_TUNING) ** 2
    return 1.0 / (1.0 + t)


def weighted_median_abs(residuals, weights, used):
    """Median of |r| over the used entries, per channel: residuals (N, M, C), weights (N, M)."""
    channels = residuals.shape[-1]
    flat = jnp.abs(residuals).reshape(-1, channels)
    inside = (weights.reshape(-1) > 0)[:, None]
    ordered = jnp.sort(jnp.where(inside, flat, jnp.inf), axis=0)
    middle = jnp.clip((used - 1) // 2, 0, flat.shape[0] - 1).astype(jnp.int32)
    upper = jnp.clip(used // 2, 0, flat.shape[0] - 1).astype(jnp.int32)
    return 0.5 * (ordered[middle] + ordered[upper])


def gaussian_tail_excess(residuals, weights, sigma, *, start=TAIL_START):
    """The residuals' tail mass in excess of a Gaussian's, and the adaptive cutoff it implies.

    Gervini & Yohai (2002, "A class of robust and fully efficient regression estimators", Ann.
    Statist. 30): with u = |r|/σ over the n used pixels, F⁺_n their empirical distribution and
    F⁺(t) = erf(t/√2) that of |N(0, 1)|, the excess is d = sup_{t ≥ η} (F⁺(t) − F⁺_n(t⁻))⁺, an
    estimate of the fraction of pixels that do not follow the Gaussian model, and the cutoff
    t = u_(n − ⌊n d⌋), the largest u once the ⌊n d⌋ largest are set aside. Under Gaussian
    residuals d → 0 (the cutoff is then the largest |u|); gross outliers give d ≈ their
    fraction and t the edge of the Gaussian bulk. Hand-written: no maintained library computes
    it (statsmodels' robust linear models have fixed tuning constants).

    Parameters
    ----------
    residuals : (N, M, C) float
    weights : (N, M) float
        Pixels with a positive weight are used.
    sigma : (C,) float
        The residual scale of each channel.
    start : float
        η, in units of σ.

    Returns
    -------
    excess : (C,) float
        d, in [0, 1).
    cutoff : (C,) float
        t, in units of σ.
    """
    channels = residuals.shape[-1]
    flat = (jnp.abs(residuals) / sigma).reshape(-1, channels)
    inside = (weights.reshape(-1) > 0)[:, None]
    count = jnp.sum(inside)
    ordered = jnp.sort(jnp.where(inside, flat, jnp.inf), axis=0)  # used first, ascending
    rank = jnp.arange(flat.shape[0], dtype=flat.dtype)[:, None]
    gaussian = special.erf(jnp.where(jnp.isfinite(ordered), ordered, 0.0) / jnp.sqrt(2.0).astype(flat.dtype))
    in_tail = (rank < count) & (ordered >= start)
    # n d in pixel counts, n F⁺(u_(i)) − i: exact where F⁺ rounds to 1 (a lone gross outlier
    # gives exactly 1, where n × (1/n) may round below it and keep the outlier in).
    total = jnp.maximum(count, 1).astype(flat.dtype)
    outlying = jnp.maximum(jnp.max(jnp.where(in_tail, total * gaussian - rank, 0.0), axis=0), 0.0)
    excess = outlying / total
    kept = count - jnp.floor(outlying).astype(count.dtype)
    index = jnp.clip(kept - 1, 0, flat.shape[0] - 1).astype(jnp.int32)
    cutoff = ordered[index, jnp.arange(channels)]
    return excess, jnp.where(jnp.isfinite(cutoff), cutoff, 0.0)


def adaptive_tuning(robust, cutoff):
    """(C,) The tuning constant of the loss (units of σ) for a Gaussian-tail ``cutoff`` (C,).

    The loss's influence on the fit, sup |ψ| (its gross-error sensitivity, in units of σ), is
    bounded at the cutoff t (:func:`gaussian_tail_excess`) and never below the loss's own at the
    95%-efficiency constant: Huber's ψ is capped at c, so c = max(1.345, t); Cauchy's peaks at
    |r| = cσ with the value c/2, so c = max(2.3849, 2t). Pixels inside the Gaussian bulk then
    keep weights near 1 (Huber exactly 1), so misfit spread over the object, which the data
    cannot tell from noise, gets least squares' projection instead of one biased by trimming
    its larger half; pixels beyond the bulk keep the loss's bounded (Huber) or vanishing
    (Cauchy) influence.
    """
    if robust == "huber":
        return jnp.maximum(HUBER_TUNING, cutoff)
    return jnp.maximum(CAUCHY_TUNING, 2.0 * cutoff)


def fixed_point_solver(config, *, atol=None):
    """optimistix's FixedPointIteration at the fit's tolerances (``atol`` replaces the
    configuration's), its error norm in JAX's default float type.

    The solver starts its state's relative error as ``jnp.array(inf)``: float64 when
    ``jax_enable_x64`` is on, while the max norm of a float32 iterate is float32, so a float32
    fit under x64 failed in ``lax.while_loop`` ("body_fun must have the same input and output
    structure"). The norm cast to the default float type keeps the two alike.
    """
    import optimistix as optx

    def norm(tree):
        return optx.max_norm(tree).astype(jnp.result_type(float))

    return optx.FixedPointIteration(rtol=config.rtol, atol=config.atol if atol is None else atol, norm=norm)


def reweighted_least_squares(coeffs, values, weights, design, albedo, sigma, grid_design, mean_albedo, n, config):
    """The robust fit: iteratively reweighted least squares, as an optimistix fixed point.

    y ↦ argmin_L Σ ω(r(y)) r(L)² (+ ridge, + the active non-negativity terms at y), with the
    IRLS weights ω = ψ(r)/r of the loss. For Huber and Cauchy every step lowers the robust
    objective (it minimises a quadratic majoriser), so it converges without a step-size control;
    its fixed points satisfy the M-estimator's equations Σ ψ(r) a d = 0 exactly, and
    optimistix's implicit adjoint differentiates through them. (Levenberg–Marquardt on the
    residuals sign(r)√(2ρ(r)) reaches the same point in float64, but in float32 it did not meet
    its termination test for the Huber loss within 256 steps, and each step costs a Jacobian
    and a QR factorisation over all pixels, against one 9 × 9 solve per channel here.)

    Stopping: the iterate is z = L / s_c, s_c the start's largest |coefficient| of channel c, and
    the fixed point stops when every |Δz| ≤ max(atol, rtol) + rtol |z|, i.e. no coefficient moves
    by more than about rtol × the channel's largest one. Why not atol + rtol |L| on L itself: a
    float32 step is a sum over all pixels, and on a real photo it jitters by ~1e-5 of the data
    scale from rounding alone, so coefficients near 0 could never meet the float32 atol = 1e-7
    and such fits ran out of steps (measured: docs/design/fit.md, "Robust losses").
    """
    dtype = values.dtype
    ridge = config.ridge * n
    eye = jnp.eye(design.shape[-1], dtype=dtype)
    size = jnp.max(jnp.abs(coeffs), axis=0)  # (C,): the unit of the iterate z
    size = jnp.where(size > jnp.finfo(dtype).tiny, size, 1.0)

    def step(z, args):
        y = z * size
        channel_sigma = sigma  # closed over: see the note at the solve
        residuals = values - albedo * (design @ y)[None]
        omega = weights[..., None] * robust_weights(residuals, channel_sigma[None, None, :], config.robust)
        full_albedo = jnp.broadcast_to(albedo, values.shape)
        matrix = gram_matrix(design, jnp.sum(omega * full_albedo**2, axis=0)) + ridge * eye
        # The step in residual form, y + H⁻¹(Aᵀ W r − ridge y − penalty gradient): the same fixed
        # point as solving H y = Aᵀ W v, without the cancellation that costs float32 digits.
        gradient = (design.T @ jnp.sum(omega * full_albedo * residuals, axis=0)).T - ridge * y.T
        if config.nonnegative:
            penalty = penalty_matrix(y, grid_design, mean_albedo, n)
            matrix = matrix + penalty
            gradient = gradient - jnp.einsum("ckj,jc->ck", penalty, y)
        jacobi, system = jacobi_scaled(matrix)
        return (y + (jacobi * cholesky_solve(system, jacobi * gradient)).T) / size

    import optimistix as optx

    solver = fixed_point_solver(config, atol=max(config.atol, config.rtol))
    solution = optx.fixed_point(
        step, solver, coeffs / size, args=None, max_steps=config.max_steps, throw=config.throw
    )
    return solution.value * size, from_optimistix(solution.result), solution.stats["num_steps"]


def judged_least_squares(values, weights, design, judge, albedo, sigma, n, config):
    """The judged stage: the 9 terms by least squares under weights judged against order 4.

    With c σ the adaptive stage's (``sigma``, (C,), already stretched by c / c₀), the pixels'
    weights are the loss's IRLS weights of the residuals from an IRLS fit of the SH of the normal
    up to l = 4 (``judge`` (M, 25): the next irradiance band, the 9-term design's columns
    first), started from its least-squares fit, at that same c σ; the 9 terms (``design``
    (M, 9)) are then fitted by weighted least squares under those weights, fixed. So the
    truncation misfit of the clamped cosine (its l = 4 part, largest on the rim) is not judged
    an outlier, and the weights are not re-fitted against the 9-term residuals that they bias.
    σ is not re-estimated from the smaller order-4 residuals (that shrinks c σ and put the
    misfit of l ≥ 6 in the tail: docs/design/fit.md says why the stage). values (N, M, C), weights
    (N, M), albedo broadcastable to values. Returns the (9, C) coefficients, the loss weights
    (N, M, C) in (0, 1], the order-4 IRLS status and its steps. Without the non-negativity
    prior (the caller keeps the adaptive fit then).
    """
    dtype = values.dtype
    ridge = config.ridge * n
    full_albedo = jnp.broadcast_to(albedo, values.shape)

    def weighted_fit(basis, omega, refinements):
        """argmin Σ ω r² (+ ridge) over (M, K) ``basis``, omega (N, M, C): (K, C), with
        ``refinements`` steps in residual form on one Cholesky factorisation (as the plain fit)."""
        linear_solve, _ = normal_equations(gram_matrix(basis, jnp.sum(omega * full_albedo**2, axis=0)), ridge)
        coeffs = linear_solve((basis.T @ jnp.sum(omega * full_albedo * values, axis=0)).T).T
        for _ in range(refinements):
            residuals = values - full_albedo * (basis @ coeffs)[None]
            gradient = (basis.T @ jnp.sum(omega * full_albedo * residuals, axis=0)).T - ridge * coeffs.T
            coeffs = coeffs + linear_solve(gradient).T
        return coeffs

    # Whitened: on the half of the sphere one view sees, the SH up to l = 4 are nearly dependent
    # (condition ~1e3 on a real photo, 1e6 for their Gram matrix: docs/design/fit.md), and float32
    # IRLS steps jittered by 1e-3 of the largest coefficient, never converging. B V S⁻¹ (from the SVD of
    # the used rows) spans the same functions with orthonormal columns; its fits are the same
    # (it converges in ~6 steps), so the basis change carries no gradient.
    rows = jnp.sqrt(jnp.sum(weights, axis=0))[:, None] * judge
    _, singular, right = jnp.linalg.svd(rows, full_matrices=False)
    whitening = jax.lax.stop_gradient(right.T / jnp.maximum(singular, 1e-6 * singular[0]))
    judge = judge @ whitening
    plain = jnp.broadcast_to(weights[..., None], values.shape).astype(dtype)
    start = weighted_fit(judge, plain, 1)  # orthonormal columns: one refinement is plenty
    smooth, status, steps = reweighted_least_squares(
        start, values, weights, judge, albedo, sigma, None, None, n, dataclasses.replace(config, nonnegative=False))
    loss_weights = robust_weights(values - full_albedo * (judge @ smooth)[None], sigma[None, None, :], config.robust)
    refinements = config.thresholds.refinement_steps
    return weighted_fit(design, weights[..., None] * loss_weights, refinements), loss_weights, status, steps
