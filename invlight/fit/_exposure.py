"""Unknown exposure per image: one joint fit of the lighting and a gain g_i per image,

    v_ipc = g_i a_pc d_p·L_c,   g_0 = 1,

for pixel values v (N images, M pixels, C channels), albedo a, design rows d_p (Â_k Y_k(n_p)/π,
or T_k(x_p)/π with transfer vectors) and the 9 × C coefficients L. Only the products g_i L are
observable, so L is the lighting at the first image's exposure (stated in the result).

The bilinear model is solved from a linear start, exact on noiseless data (h_i = 1/g_i makes it
linear in (L, h): one Cholesky solve), by Gauss–Newton on (L, log g) with the robust loss's IRLS
weights, written as an ``optimistix.fixed_point`` (implicit gradients; its matrix gives the
standard errors). The gains are observable only through normals seen in more than one image:
:func:`linked_images` says which are. Why this method and not variable projection, alternation
or Levenberg–Marquardt: docs/design/fit.md ("Exposure per image").
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from invlight.fit._inputs import below_clip
from invlight.fit._linalg import cholesky_solve, gram_matrix, jacobi_scaled
from invlight.fit._result import FitResult, FitStatus, from_optimistix
from invlight.fit._robust import (
    CAUCHY_TUNING,
    HUBER_TUNING,
    MAD_TO_SIGMA,
    fixed_point_solver,
    robust_weights,
    weighted_median_abs,
)
from invlight.fit._statistics import assemble_result, rescaled

#: Cells of the direction histogram of :func:`linked_images`: 12 × 6 in longitude × latitude
#: (30° cells). Two images are linked when some cell holds at least OVERLAP_PIXELS of each's
#: used pixels.
OVERLAP_CELLS = (12, 6)
OVERLAP_PIXELS = 3


def solve_exposure_censored(values, weights, basis, albedo, config) -> FitResult:
    """:func:`solve_exposure`, and with a clip level a second solve without the pixels whose
    fitted value (gain included) is near it (as :func:`invlight.fit._linear.solve_censored`)."""
    first = solve_exposure(values, weights, basis, albedo, config)
    if config.clip_level is None:
        return first
    design = broadcast_design(basis, values.shape[0])
    gains = first.exposure
    prediction = gains[:, None, None] * full_albedo(albedo, values.shape) * unit_prediction(design, first.coeffs)
    return solve_exposure(values, weights * below_clip(prediction, first.rms, config), basis, albedo, config)


def broadcast_design(basis, count):
    """The design (N, M, 9) from a shared (M, 9) or per-image (N, M, 9) one."""
    return jnp.broadcast_to(basis, (count,) + basis.shape[-2:])


def full_albedo(albedo, shape):
    """The albedo of layout (Na, Ma, Ca) broadcast to the values' (N, M, C)."""
    return jnp.broadcast_to(albedo, shape)


def unit_prediction(design, coeffs):
    """d_p·L_c per image, pixel and channel at unit gain and albedo: (N, M, 9), (9, C) → (N, M, C)."""
    return design @ coeffs


def linked_images(design, weights):
    """(N,) bool: the images connected to the first through shared normal directions.

    Each used pixel's direction is read from its design row (columns L1-1, L10, L11 are
    proportional to y, z, x of the normal, or of the transfer vector's visibility-weighted
    mean normal) and counted in a 30° longitude-latitude cell; images i and j are linked when a
    cell holds at least :data:`OVERLAP_PIXELS` used pixels of each, and the result is the
    connected component of image 0 in that graph.

    Parameters
    ----------
    design : (N, M, 9) float
    weights : (N, M) float
        Used pixels (> 0).
    """
    count = design.shape[0]
    longitudes, latitudes = OVERLAP_CELLS
    x, y, z = design[..., 3], design[..., 1], design[..., 2]
    length = jnp.sqrt(x * x + y * y + z * z)
    safe = jnp.where(length > 0, length, 1.0)
    longitude = jnp.arctan2(y, x)  # (−π, π]
    latitude = jnp.arcsin(jnp.clip(z / safe, -1.0, 1.0))  # [−π/2, π/2]
    column = jnp.clip(jnp.floor((longitude + jnp.pi) / (2 * jnp.pi) * longitudes), 0, longitudes - 1)
    row = jnp.clip(jnp.floor((latitude + 0.5 * jnp.pi) / jnp.pi * latitudes), 0, latitudes - 1)
    cells = longitudes * latitudes
    cell = (row * longitudes + column).astype(jnp.int32) + cells * jnp.arange(count, dtype=jnp.int32)[:, None]
    used = ((weights > 0) & (length > 0)).astype(jnp.int32)
    histogram = jax.ops.segment_sum(used.reshape(-1), cell.reshape(-1), num_segments=count * cells)
    seen = histogram.reshape(count, cells) >= OVERLAP_PIXELS
    adjacent = jnp.any(seen[:, None, :] & seen[None, :, :], axis=-1)  # (N, N)
    reached = jnp.arange(count) == 0
    for _ in range(max(count - 1, 0)):
        reached = reached | jnp.any(adjacent & reached[:, None], axis=0)
    return reached


def _blocks(design, omega, albedo, unit, gains, residuals):
    """The Gauss–Newton matrix and gradient of Σ Ω r², r = v − g a d·L, in (L, log g).

    design (N, M, 9), omega (N, M, C) weights (used × IRLS), albedo (N, M, C), unit = d·L
    (N, M, C), gains (N,), residuals (N, M, C). Returns the full (9C + N) matrix and gradient,
    L entries first (channel-major: L_c, k at c · 9 + k), then one per log gain.
    """
    count, pixels, channels = unit.shape
    flat = design.reshape(count * pixels, 9)
    gains_sq = gains**2
    # L–L: per channel Σ_i g_i² Σ_p Ω a² d dᵀ (block diagonal across channels).
    light_light = gram_matrix(flat, (omega * albedo**2 * gains_sq[:, None, None]).reshape(-1, channels))
    # L–log g: ∂r/∂L_ck = −g_i a d_k, ∂r/∂φ_i = −g_i a d·L.
    light_gain = jnp.einsum("ipk,ipc->cki", design, omega * albedo**2 * unit) * gains_sq  # (C, 9, N)
    gain_gain = gains_sq * jnp.sum(omega * (albedo * unit) ** 2, axis=(1, 2))  # (N,)
    # An image without a used pixel would make the matrix singular (NaN everywhere): its gain
    # stays where it is (a unit diagonal, zero gradient) and the result says too_few_pixels.
    gain_gain = jnp.where(jnp.sum(omega, axis=(1, 2)) > 0, gain_gain, 1.0)
    light_gradient = jnp.einsum("ipk,ipc->ck", design, omega * albedo * residuals * gains[:, None, None])
    gain_gradient = gains * jnp.sum(omega * albedo * unit * residuals, axis=(1, 2))
    size = 9 * channels
    matrix = jnp.zeros((size + count, size + count), unit.dtype)
    matrix = matrix.at[:size, :size].set(jax.scipy.linalg.block_diag(*light_light))
    cross = light_gain.reshape(size, count)
    matrix = matrix.at[:size, size:].set(cross).at[size:, :size].set(cross.T)
    matrix = matrix.at[size:, size:].set(jnp.diag(gain_gain))
    return matrix, jnp.concatenate([light_gradient.reshape(-1), gain_gradient]), light_light


def _free(matrix, vector, size):
    """Drop the first image's log gain (index ``size``: fixed at 0) from a matrix and vector."""
    keep = jnp.concatenate([jnp.arange(size), jnp.arange(size + 1, matrix.shape[0])])
    return matrix[jnp.ix_(keep, keep)], vector[keep]


def _solve_spd(matrix, vector):
    """M x = b for one symmetric positive definite M (Jacobi-scaled lineax Cholesky)."""
    jacobi, system = jacobi_scaled(matrix[None])
    return (jacobi * cholesky_solve(system, jacobi * vector[None]))[0]


def linear_start(values, weights, design, albedo):
    """The exact-on-noiseless start: least squares of h_i v − a d·L with h_0 = 1, g = 1/h.

    values (N, M, C) in data-scale units, weights (N, M), design (N, M, 9), albedo (N, M, C).
    Returns coeffs (9, C) and log gains (N − 1,).
    """
    count, pixels, channels = values.shape
    size = 9 * channels
    flat = design.reshape(count * pixels, 9)
    omega = jnp.broadcast_to(weights[..., None], values.shape)
    light_light = gram_matrix(flat, (omega * albedo**2).reshape(-1, channels))
    light_gain = -jnp.einsum("ipk,ipc->cki", design, omega * albedo * values).reshape(size, count)
    gain_gain = jnp.sum(omega * values**2, axis=(1, 2))
    gain_gain = jnp.where(jnp.sum(weights, axis=1) > 0, gain_gain, 1.0)  # as in _blocks
    matrix = jnp.zeros((size + count, size + count), values.dtype)
    matrix = matrix.at[:size, :size].set(jax.scipy.linalg.block_diag(*light_light))
    matrix = matrix.at[:size, size:].set(light_gain).at[size:, :size].set(light_gain.T)
    matrix = matrix.at[size:, size:].set(jnp.diag(gain_gain))
    # Minimise zᵀ M z with z_size (h_0) = 1: M_ff z_f = −M_f0.
    reduced, column = _free(matrix, matrix[:, size], size)
    solution = _solve_spd(reduced, -column)
    inverse_gains = solution[size:]
    tiny = jnp.finfo(values.dtype).tiny
    # A non-positive h (no signal in an image) starts that gain at 1 instead of a NaN log.
    log_gains = jnp.where(inverse_gains > tiny, -jnp.log(jnp.where(inverse_gains > tiny, inverse_gains, 1.0)), 0.0)
    return solution[:size].reshape(channels, 9).T, log_gains


def gauss_newton(start, values, weights, design, albedo, sigma, robust, config):
    """The joint fit from ``start`` = (coeffs (9, C), log gains (N − 1,)): IRLS Gauss–Newton
    as an optimistix fixed point (see the module docstring). ``robust`` is a traced bool: the
    loss's weights (scale ``sigma`` (C,)) or least squares, so that one traced solve serves
    every round. Returns the solution, its status and the number of steps."""
    import optimistix as optx

    count, _, channels = values.shape
    size = 9 * channels
    ridge = config.ridge * jnp.maximum(jnp.sum(weights), 1.0)

    def unpack(y):
        return y[:size].reshape(channels, 9).T, y[size:]

    def step(y, args):
        coeffs, log_gains = unpack(y)
        gains = jnp.exp(jnp.concatenate([jnp.zeros((1,), values.dtype), log_gains]))
        unit = unit_prediction(design, coeffs)
        residuals = values - gains[:, None, None] * albedo * unit
        loss_weights = robust_weights(residuals, sigma[None, None, :], config.robust)
        omega = weights[..., None] * jnp.where(robust, loss_weights, 1.0)
        matrix, gradient, _ = _blocks(design, omega, albedo, unit, gains, residuals)
        matrix = matrix.at[:size, :size].add(ridge * jnp.eye(size, dtype=values.dtype))
        gradient = gradient.at[:size].add(-ridge * coeffs.T.reshape(-1))
        reduced, reduced_gradient = _free(matrix, gradient, size)
        return y + _solve_spd(reduced, reduced_gradient)

    # One flat vector: L channel-major, then the log gains (the layout of _blocks).
    packed = jnp.concatenate([start[0].T.reshape(-1), start[1]])
    solver = fixed_point_solver(config)
    solution = optx.fixed_point(step, solver, packed, args=None, max_steps=config.max_steps, throw=config.throw)
    return unpack(solution.value), from_optimistix(solution.result), solution.stats["num_steps"]


def fit_rounds(start, values, weights, design, albedo, used, scale, config):
    """Least squares from ``start``, then for a robust loss one round at a given scale or two
    at the scale re-estimated from the previous round's residuals (as the lighting-only fit).

    The rounds run in one ``lax.scan`` over the same traced solve (one compiled fixed point,
    not three). Returns the solution, the least-squares status, whether every robust round
    converged, the robust scale σ (C,) in data-scale units (NaN without a loss), the total
    number of steps, and the least-squares solution (the robust fit's fallback).
    """
    dtype = values.dtype
    channels = values.shape[-1]
    given = config.robust_scale is not None
    if config.robust == "none":
        rounds = [False]
    else:
        rounds = [False, True] if given else [False, True, True]

    def residuals_of(solution):
        coeffs, log_gains = solution
        gains = jnp.exp(jnp.concatenate([jnp.zeros((1,), dtype), log_gains]))
        return values - gains[:, None, None] * albedo * unit_prediction(design, coeffs)

    def one_round(carry, robust):
        solution, least_squares, status, converged, steps, sigma = carry
        if given:
            new_sigma = jnp.full((channels,), config.robust_scale, dtype) / scale
        else:
            # Noiseless data give σ = 0; a floor keeps the loss defined (1e-4 of the mean value).
            new_sigma = jnp.maximum(MAD_TO_SIGMA * weighted_median_abs(residuals_of(solution), weights, used), 1e-4)
        sigma = jnp.where(robust, new_sigma, sigma)
        solution, round_status, round_steps = gauss_newton(
            solution, values, weights, design, albedo, sigma, robust, config)
        ok = round_status == FitStatus.successful
        least_squares = jax.tree_util.tree_map(lambda a, b: jnp.where(robust, b, a), solution, least_squares)
        status = FitStatus.where(robust, status, round_status)
        converged = converged & (ok | ~robust)
        return (solution, least_squares, status, converged, steps + round_steps, sigma), None

    ones = jnp.ones((channels,), dtype)
    carry = (start, start, FitStatus.successful, jnp.asarray(True), jnp.asarray(0, jnp.int32), ones)
    if len(rounds) == 1:
        carry, _ = one_round(carry, jnp.asarray(False))
    else:
        carry, _ = jax.lax.scan(one_round, carry, jnp.asarray(rounds))
    solution, least_squares, status, converged, steps, sigma = carry
    if config.robust == "none":
        sigma = jnp.full((channels,), jnp.nan, dtype)
    return solution, status, converged, sigma, steps, least_squares


def solve_exposure(values, weights, basis, albedo, config) -> FitResult:
    """One joint problem with a gain per image.

    Parameters
    ----------
    values : (N, M, C) float
        Pixel values (unused pixels zero).
    weights : (N, M) float
        1 for used pixels, 0 otherwise.
    basis : (M, 9) or (N, M, 9) float
        Design rows, shared by the images or one set per image.
    albedo : (Na, Ma, Ca) float
        The albedo layout (Na ∈ {1, N}, Ma ∈ {1, M}, Ca ∈ {1, C}).
    config : FitConfig

    Returns
    -------
    FitResult
        With ``exposure``, ``exposure_errors`` and ``exposure_linked`` (N,).
    """
    dtype = values.dtype
    count, pixels, channels = values.shape
    size = 9 * channels
    eps = jnp.finfo(dtype).eps
    tiny = jnp.finfo(dtype).tiny
    used = jnp.sum(weights)
    n = jnp.maximum(used, 1.0)
    scale = jnp.sum(weights[..., None] * jnp.abs(values)) / (n * channels)
    scale = jnp.where(scale > tiny / eps, scale, 1.0)
    values = values / scale
    design = broadcast_design(basis, count)
    albedo = full_albedo(albedo, values.shape)

    start = linear_start(values, weights, design, albedo)
    solution, status, converged, sigma, iterations, least_squares = fit_rounds(
        start, values, weights, design, albedo, used, scale, config)
    # A robust fit that does not converge falls back to the least-squares one (and says so),
    # as the lighting-only fit does.
    fallback = jnp.where(converged, 0, 2)
    solution = jax.tree_util.tree_map(lambda a, b: jnp.where(converged, a, b), solution, least_squares)

    coeffs, log_gains = solution
    log_gains_all = jnp.concatenate([jnp.zeros((1,), dtype), log_gains])
    gains = jnp.exp(log_gains_all)
    unit = unit_prediction(design, coeffs)
    residuals = values - gains[:, None, None] * albedo * unit
    if config.robust != "none":
        loss_weights = robust_weights(residuals, sigma[None, None, :], config.robust)
        loss_weights = jnp.where(fallback == 2, 1.0, loss_weights)
        tuning = HUBER_TUNING if config.robust == "huber" else CAUCHY_TUNING
        outliers = jnp.abs(residuals) > tuning * sigma
        outlier_fraction = jnp.sum(weights[..., None] * outliers, axis=(0, 1)) / n
        robust_scale = sigma * scale
    else:
        loss_weights = jnp.ones_like(residuals)
        outlier_fraction = jnp.full((channels,), jnp.nan, dtype)
        robust_scale = sigma
    omega = weights[..., None] * loss_weights
    matrix, _, light_gram = _blocks(design, omega, albedo, unit, gains, residuals)
    ridge = config.ridge * n
    matrix = matrix.at[:size, :size].add(ridge * jnp.eye(size, dtype=dtype))
    hessian, _ = _free(matrix, jnp.zeros(matrix.shape[0], dtype), size)
    scores = _score_products(design, omega, albedo, unit, gains, residuals, weights, used, config)
    covariance = _sandwich(hessian, scores, n * channels)

    rms = jnp.sqrt(jnp.sum(weights[..., None] * residuals**2, axis=(0, 1)) / n) * scale
    mean_value = jnp.sum(weights[..., None] * values, axis=(0, 1)) / n * scale
    # The data Gram matrix of the lighting at the fitted gains (conditioning), the weights-only
    # Gram of all images' design rows (coverage); the covariance is replaced by the joint one.
    data_gram = gram_matrix(design.reshape(-1, 9), (weights[..., None] * albedo**2 * gains[:, None, None] ** 2
                                                     ).reshape(-1, channels))
    shared = gram_matrix(design.reshape(-1, 9), weights.reshape(-1))
    light_hessian = light_gram + ridge * jnp.eye(9, dtype=dtype)
    result = assemble_result(
        coeffs, gram=data_gram, hessian=light_hessian, scores=jnp.zeros_like(light_hessian), shared=shared,
        used=used, scale=scale, rms=rms, mean_value=mean_value, robust_scale=robust_scale,
        outlier_fraction=outlier_fraction, status=status, iterations=iterations, robust=config.robust,
        ridge=config.ridge, fallback=fallback,
    )
    light_covariance = covariance[:size, :size].reshape(channels, 9, channels, 9)
    light_covariance = jnp.stack([light_covariance[c, :, c, :] for c in range(channels)]) * scale**2
    log_gain_variance = jnp.concatenate([jnp.zeros((1,), dtype), jnp.diagonal(covariance)[size:]])
    gain_errors = gains * jnp.sqrt(jnp.maximum(log_gain_variance, 0.0))  # the delta method
    linked = linked_images(design, weights)
    image_used = jnp.sum(weights, axis=1)
    status = FitStatus.where(jnp.any(image_used < 1) & (result.result == FitStatus.successful),
                             FitStatus.too_few_pixels, result.result)
    finite = jnp.all(jnp.isfinite(gains)) & jnp.all(jnp.isfinite(gain_errors))
    status = FitStatus.where(finite | (status != FitStatus.successful), status, FitStatus.nonfinite)
    return dataclasses.replace(
        result,
        result=status,
        success=status == FitStatus.successful,
        covariance=light_covariance,
        standard_errors=jnp.sqrt(jnp.maximum(jnp.diagonal(light_covariance, axis1=-2, axis2=-1), 0.0)).T,
        exposure=gains,
        exposure_errors=gain_errors,
        exposure_linked=linked,
    )


def _score_products(design, omega, albedo, unit, gains, residuals, weights, used, config):
    """B = Σ_{i,p} s_ip s_ipᵀ (P × P, the first log gain dropped): s_ip the score of pixel p of
    image i, its channels summed (one observation per pixel, as a cluster). Over a strided
    subsample of the pixels above ``thresholds.sandwich_pixels`` per image, rescaled."""
    count, pixels, channels = unit.shape
    stride = max(1, -(-pixels // config.thresholds.sandwich_pixels))

    def over(step):
        d, o, a, u, r, w = (x[:, ::step] for x in (design, omega, albedo, unit, residuals, weights))
        weighted = o * r * gains[:, None, None]  # Ω r g
        light = (weighted * a)[..., :, None] * d[..., None, :]  # (N, M', C, 9)
        light = light.reshape(count, -1, 9 * channels)
        gain = jnp.sum(weighted * a * u, axis=-1)  # (N, M')
        gain_columns = gain[..., None] * jnp.eye(count, dtype=gain.dtype)[:, None, 1:]  # (N, M', N − 1)
        scores = jnp.concatenate([light, gain_columns], axis=-1)
        return jnp.einsum("ipa,ipb->ab", scores, scores), jnp.sum(w)

    if stride == 1:
        return over(1)[0]
    return rescaled(*over(stride), used, lambda: over(1)[0])


def _sandwich(hessian, scores, observations):
    """H⁻¹ B H⁻¹ · m/(m − P) (HC1) with H's inverse from its Jacobi-scaled eigendecomposition,
    eigenvalues floored at eps × the largest: an unobservable direction gets a huge, finite
    variance (never NaN), which the verdict reads."""
    size = hessian.shape[0]
    eps = jnp.finfo(hessian.dtype).eps
    diagonal = jnp.diagonal(hessian)
    jacobi = 1.0 / jnp.sqrt(jnp.where(diagonal > 0, diagonal, 1.0))
    scaled = jacobi[:, None] * hessian * jacobi[None, :]
    values, vectors = jnp.linalg.eigh(scaled)
    floor = eps * jnp.maximum(values[-1], jnp.finfo(hessian.dtype).tiny)
    inverse = (vectors / jnp.maximum(values, floor)) @ vectors.T
    inverse = jacobi[:, None] * inverse * jacobi[None, :]
    covariance = inverse @ scores @ inverse * observations / jnp.maximum(observations - size, 1.0)
    return 0.5 * (covariance + covariance.T)
