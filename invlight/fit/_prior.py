"""The non-negativity prior: the penalty on negative recovered irradiance over the sphere grid,
and the penalised fit by Levenberg–Marquardt (also the solver of ``method="levenberg-marquardt"``).

    (μ n / G) Σ_g min(a̅ E_L(g) / π, 0)²

over the G directions g of :func:`invlight.fit.sphere_grid`, a̅ the mean albedo.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from invlight.fit._result import first_failure

#: Weight μ of the non-negativity penalty relative to a pixel's squared residual (per grid point,
#: times n/G): large enough that the recovered irradiance is non-negative to within a small
#: fraction of its mean, small enough for Levenberg–Marquardt to converge in a few steps.
NONNEGATIVE_WEIGHT = 1000.0

def penalty_matrix(coeffs, grid_design, mean_albedo, n):
    """μ n/G Σ_{g: E(g) < 0} a̅² d_g d_gᵀ per channel: the Hessian of the active penalty terms."""
    active = (grid_design @ (mean_albedo * coeffs) < 0).astype(coeffs.dtype)  # (G, C)
    weight = NONNEGATIVE_WEIGHT * n / grid_design.shape[0]
    return weight * jnp.einsum("gk,gc,gj->ckj", grid_design, active * mean_albedo**2, grid_design)


def levenberg_marquardt(coeffs, values, weights, design, albedo, grid_design, mean_albedo, n, config):
    """The penalised (non-negative) fit by Levenberg–Marquardt, one problem per channel.

    The residuals are the pixels' and the hinges min(a̅ E(g)/π, 0) on the grid: piecewise
    linear, so the Gauss–Newton matrix changes when a grid point enters or leaves the active
    set; the damping keeps such a step from overshooting.
    """
    sqrt_weights = jnp.sqrt(weights)
    ridge_root = jnp.sqrt(config.ridge * n)
    penalty_root = jnp.sqrt(NONNEGATIVE_WEIGHT * n / grid_design.shape[0])
    import optimistix as optx

    solver = optx.LevenbergMarquardt(rtol=config.rtol, atol=config.atol)

    def residual_function(y, args):
        channel_values, channel_albedo, channel_mean_albedo = args
        prediction = channel_albedo * (design @ y)[None]
        parts = [sqrt_weights * (channel_values - prediction)]
        if config.ridge > 0:
            parts.append(ridge_root * y)
        if config.nonnegative:
            parts.append(penalty_root * jnp.minimum(channel_mean_albedo * (grid_design @ y), 0.0))
        return tuple(parts)

    def one_channel(y0, channel_values, channel_albedo, channel_mean_albedo):
        solution = optx.least_squares(
            residual_function,
            solver,
            y0,
            args=(channel_values, channel_albedo, channel_mean_albedo),
            max_steps=config.max_steps,
            throw=config.throw,
        )
        return solution.value, solution.result, solution.stats["num_steps"]

    values_c = jnp.moveaxis(values, -1, 0)  # (C, N, M)
    albedo_c = jnp.moveaxis(jnp.broadcast_to(albedo, albedo.shape[:2] + (values.shape[-1],)), -1, 0)
    solution, results, steps = jax.vmap(one_channel)(coeffs.T, values_c, albedo_c, mean_albedo)
    return solution.T, first_failure(results, values.shape[-1]), jnp.max(steps)
