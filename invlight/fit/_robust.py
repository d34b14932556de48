"""Robust losses (Huber, Cauchy): their IRLS weights, the residual scale, and the robust fit by
iteratively reweighted least squares as an optimistix fixed point."""

from __future__ import annotations

import jax.numpy as jnp

from invlight.fit._linalg import cholesky_solve, gram_matrix, jacobi_scaled
from invlight.fit._prior import penalty_matrix
from invlight.fit._result import from_optimistix

#: Tuning constants (in units of the residuals' robust standard deviation) giving 95% efficiency
#: under Gaussian noise: the usual choices (Huber 1964; Holland & Welsch 1977).
HUBER_TUNING = 1.345
CAUCHY_TUNING = 2.3849
#: 1/Φ⁻¹(3/4): the median absolute deviation of Gaussian noise times this is its σ.
MAD_TO_SIGMA = 1.482602218505602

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
    float32 step is a sum over all pixels, and on a real photo (DiLiGenT's cat, 45 000 pixels,
    one view) it jitters by ~1e-5 of the data scale from rounding alone, so coefficients near 0
    could never meet the float32 atol = 1e-7 and every such fit ran out of steps and fell back
    to least squares (768 steps, about a minute); it now stops in about 20 steps at the float64
    fit's answer.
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
