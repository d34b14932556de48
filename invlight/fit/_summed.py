"""The summed solver: the plain linear fit with a constant albedo from sums over the pixels.

No (M, 9) design matrix: the Gram matrix from 25 moments of the normals
(:func:`invlight.fit._design.moment_map`), the right-hand sides and the residual sums of squares
accumulated in one variadic reduction per pass over the pixels (:func:`pixel_sums`), chunk by
chunk in a loop for large images (:func:`looped_sums`). The sums of a pass are a named
structure (a dict of lists of per-pixel operands), flattened with ``jax.tree_util`` for the
reduction and read back by name.
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import jax.scipy.linalg

from invlight.fit._vocabulary import FROM_SUMS_FRACTION
from invlight.fit._design import monomial_scales, moment_map, moment_terms, monomials, unit_components
from invlight.fit._inputs import below_clip
from invlight.fit._linalg import jacobi_scaled
from invlight.fit._result import FitResult, FitStatus
from invlight.fit._statistics import assemble_result, sandwich_scores_subsampled
from invlight.irradiance import valid_normals


def is_wide(arrays) -> bool:
    """Whether any of ``arrays`` is 64-bit (the float64 sums of a float32 program)."""
    return any(jnp.dtype(array.dtype).itemsize == 8 for array in arrays)


def variadic_sum(arrays, axis: int):
    # float64 operands keep float64 zeros even where JAX's x64 mode is off (a custom_jvp rule
    # runs outside the solver's enable_x64 block).
    with jax.enable_x64(is_wide(arrays)):
        zeros = tuple(jnp.zeros((), array.dtype) for array in arrays)
        return list(jax.lax.reduce(tuple(arrays), zeros, lambda a, b: tuple(x + y for x, y in zip(a, b)), (axis,)))


def block_size(size: int, target: int) -> int:
    """The divisor of ``size`` in [target/4, 4 target] nearest ``target``, else ``target``."""
    divisors = [d for d in range(max(1, target // 4), 4 * target + 1) if size % d == 0]
    return min(divisors, key=lambda d: abs(math.log(d / target))) if divisors else target


def pixel_sums(operands, block: int):
    """The sums over all elements of a pytree of arrays of one shape (see
    :func:`variadic_pixel_sums`), as the same pytree of scalars; ``block`` the target block."""
    leaves, treedef = jax.tree_util.tree_flatten(operands)
    return jax.tree_util.tree_unflatten(treedef, list(variadic_pixel_sums(block, tuple(leaves))))


@partial(jax.custom_jvp, nondiff_argnums=(0,))
def variadic_pixel_sums(block_target: int, arrays):
    """The sums over all elements of many arrays of one shape, in a single pass over the pixels.

    One variadic ``lax.reduce``: XLA fuses the per-pixel products (Gram matrix, right-hand
    sides, residuals) into one loop instead of writing each of them out (on the CPU, building
    the (M, 9) design and multiplying it costs several times as much, and separate sums each
    read the inputs again). Summing blocks of about ``block_target`` pixels first
    (:attr:`FitThresholds.sum_block <invlight.fit.FitThresholds>`), then the block sums, keeps
    the float32 rounding error near 1e-6 relative (a running sum over 10⁶ pixels loses 1e-2).
    The block divides the size when it can: a separate sum over a remainder would be a second
    user of every per-pixel product, which XLA then writes out in full. Returns a tuple of
    scalars.
    """
    flat = [jnp.ravel(array) for array in arrays]
    size = flat[0].shape[0]
    block = block_size(size, block_target)
    blocks = size // block
    head = blocks * block
    totals = None
    if blocks:
        totals = variadic_sum(variadic_sum([a[:head].reshape(blocks, block) for a in flat], 1), 0)
    if head < size:
        tail = variadic_sum([a[head:] for a in flat], 0)
        totals = tail if totals is None else [x + y for x, y in zip(totals, tail)]
    return tuple(totals)


@variadic_pixel_sums.defjvp
def _variadic_pixel_sums_jvp(block_target, primals, tangents):
    # Sums are linear: the tangents' sums, as plain sums (JAX cannot transpose a variadic
    # reduce whose operands have symbolic-zero tangents, e.g. the selection's, under a loop).
    (arrays,), (dots,) = primals, tangents
    with jax.enable_x64(is_wide(arrays)):
        return variadic_pixel_sums(block_target, arrays), tuple(jnp.sum(d) for d in dots)


def looped_sums(operands_of, inputs, thresholds):
    """Σ over pixels of ``operands_of(*rows)`` (a pytree of per-pixel arrays) for flat per-pixel
    inputs (P, ...), the last of them the selection (P,) bool: the same pytree of sums, chunk
    by chunk in a ``lax.fori_loop`` when P > 2 ``thresholds.sum_chunk``.

    XLA writes out the per-pixel intermediates that several sums share (unit normals,
    products); over a whole 10⁶-pixel image those are tens of MB of fresh memory on every call,
    and the page faults cost more than the arithmetic. Chunks keep them small and in cache. The
    last chunk starts early to stay inside the arrays (no padded copy) and deselects the pixels
    the one before it counted.
    """
    pixels = inputs[0].shape[0]
    chunk, block = thresholds.sum_chunk, thresholds.sum_block
    if pixels <= 2 * chunk:
        return pixel_sums(operands_of(*inputs), block)

    def at(index):
        start = jnp.minimum(index * chunk, pixels - chunk)
        rows = [jax.lax.dynamic_slice_in_dim(a, start, chunk, axis=0) for a in inputs]
        rows[-1] = rows[-1] & (start + jnp.arange(chunk) >= index * chunk)
        return jax.tree_util.tree_leaves(pixel_sums(operands_of(*rows), block))

    def add(index, totals):  # one vector: one addition per step, not one per sum
        return totals + jnp.stack(at(index))

    # Zeros to start from, not the first chunk: with a constant start XLA hoists the first
    # chunk's slicing out of it and writes out whole-image components.
    treedef = jax.tree_util.tree_structure(jax.eval_shape(lambda: operands_of(*inputs)))
    first = jax.eval_shape(lambda: at(0))
    totals = jax.lax.fori_loop(0, -(-pixels // chunk), add, jnp.zeros(len(first), first[0].dtype))
    return jax.tree_util.tree_unflatten(treedef, list(totals))


def summed_censored(values, selected, normals, albedo, config, sum_pixels=looped_sums) -> FitResult:
    """:func:`solve_summed`, and with a clip level a second solve without the pixels near it."""
    first = solve_summed(values, selected, normals, albedo, config, sum_pixels)
    if config.clip_level is None:
        return first
    q = monomials(*unit_components(normals, valid_normals(normals)))
    weights = first.coeffs * jnp.asarray(monomial_scales(), first.coeffs.dtype)[:, None]  # (9, C)
    prediction = jnp.stack(
        [albedo[c] * sum(m * weights[k, c] for k, m in enumerate(q)) for c in range(values.shape[-1])], axis=-1
    )
    keep = below_clip(jnp.broadcast_to(prediction, values.shape), first.rms, config) > 0
    return solve_summed(values, selected & keep, normals, albedo, config, sum_pixels)


def wide_cholesky_solve(matrices, vectors):
    """Solve M x = b per channel, float64 (C, K, K), (C, K) → (C, K), Jacobi-scaled Cholesky.

    JAX's own Cholesky and triangular solves rather than lineax's (:func:`normal_equations`):
    lineax's ``custom_jvp`` rules are traced when the fit is differentiated, outside the
    solver's float64 block, and then fail on float64 operands. A singular system gives
    non-finite coefficients, which :func:`assemble_result` reports.
    """
    jacobi, system = jacobi_scaled(matrices)
    factor = jnp.linalg.cholesky(system)
    scaled = (jacobi * vectors)[..., None]
    half = jax.scipy.linalg.solve_triangular(factor, scaled, lower=True)
    return jacobi * jax.scipy.linalg.solve_triangular(factor, half, lower=True, trans="T")[..., 0]


def solve_summed(values, selected, normals, albedo, config, sum_pixels=looped_sums) -> FitResult:
    """The linear fit with a constant albedo, from float64 sums over the pixels (:func:`pixel_sums`).

    values (N, M, C) (unselected pixels may hold anything, NaN included), selected (N, M)
    bool (valid normals only), normals (M, 3) or (N, M, 3), albedo (C,). The same solution and
    statistics as :func:`invlight.fit._linear.solve` (tests compare them), in one pass over the
    pixels (:func:`looped_sums`) that accumulates, in float64 whatever the data's dtype, the
    count, 25 moments of the normals (the Gram matrix, :func:`invlight.fit._design.moment_map`),
    the right-hand sides Σ q_k v_c and the squares Σ v_c². The 9 × 9 solves are float64 too, so
    no refinement pass is needed, and the residual sum of squares comes from the same sums,
    Σ r² = Σ v² − 2 L·b + Lᵀ G L (exact to ~1e-16 Σ v² × the summation's growth); only when the
    residuals are below 10⁻³ of the values' RMS (``FROM_SUMS_FRACTION``: noiseless or badly
    offset data, where that cancellation would cost digits) is Σ r² summed again directly, in a
    second pass (``lax.cond``; under ``vmap`` both run). The sums are over the design's columns
    up to constant factors (:func:`invlight.fit._design.monomials`), rescaled afterwards.

    ``sum_pixels`` takes the passes' sums (:func:`looped_sums` by default; for pixels sharded
    over devices, per-device sums added by ``psum``: :mod:`invlight.fit._sharded`).
    """
    dtype = values.dtype
    channels = values.shape[-1]
    eps = jnp.finfo(dtype).eps
    tiny = jnp.finfo(dtype).tiny
    thresholds = config.thresholds
    # Flat per-pixel inputs (P = N·M pixels), the normals repeated per image when shared.
    flat_normals = jnp.broadcast_to(normals, selected.shape + (3,)).reshape(-1, 3)
    flat_values = values.reshape(-1, channels)
    flat_selected = jnp.ravel(selected)
    inputs = (flat_normals, flat_values, flat_selected)
    # float64 inside a float32 program (jax.enable_x64 inside the trace: the data stay float32,
    # only what is computed here is wide). float32 sums over 10⁶ pixels keep ~6 digits, which
    # needed a refinement pass over the pixels and a second pass for the residuals.
    with jax.enable_x64(True):
        wide = jnp.float64
        factors = jnp.asarray(monomial_scales(), wide)  # design column k = factors[k] q_k
        outer = factors[:, None] * factors[None, :]
        wide_albedo = albedo.astype(wide)

        def rows_of(rows_normals, rows_values, rows_selected):
            """The unit normals' components (x, y, z, 1), the monomials q (9 arrays) and the
            channel values (C arrays) of some pixels, float64, all 0 outside the selection."""
            components = unit_components(rows_normals.astype(wide), rows_selected)
            # The double where keeps cotangents of unused pixels zero (and NaN out of the sums).
            values_of = [jnp.where(rows_selected, rows_values[:, c].astype(wide), 0.0) for c in range(channels)]
            return components, monomials(*components), values_of

        _, moment_table = moment_map()

        def operands(*rows):
            (x, y, z, one), q, v = rows_of(*rows)
            return {
                "count": one,
                "moments": moment_terms(x, y, z),  # the Gram matrix (see moment_map)
                "rhs": [[m * value for m in q] for value in v],  # Σ q_k v_c: [channel][k]
                "squares": [value * value for value in v],  # Σ v_c²: the residuals from the sums
            }

        sums = sum_pixels(operands, inputs, thresholds)
        used = sums["count"]
        if flat_selected.shape[0] > thresholds.float_count_pixels:  # an integer count as well
            used = jnp.sum(flat_selected, dtype=jnp.int32).astype(wide)
        n = jnp.maximum(used, 1.0)
        shared = jnp.asarray(moment_table, wide) @ jnp.stack(sums["moments"]) * outer
        rhs_q = jnp.stack([jnp.stack(row) for row in sums["rhs"]])  # (C, 9)
        squares = jnp.stack(sums["squares"])  # (C,)
        mean_value = rhs_q[:, 0] / n  # q_0 = 1 on the selection
        gram = shared[None] * (wide_albedo**2)[:, None, None]
        rhs = wide_albedo[:, None] * rhs_q * factors  # (C, 9): Σ a d v
        ridge = config.ridge * n
        coeffs_t = wide_cholesky_solve(gram + ridge * jnp.eye(9, dtype=wide), rhs)  # (C, 9), data units
        # Σ (v − a d·L)² = Σ v² − 2 L·(Σ a d v) + Lᵀ G L, G without the ridge.
        from_sums = (squares - 2.0 * jnp.sum(coeffs_t * rhs, axis=-1)
                     + jnp.einsum("ck,ckj,cj->c", coeffs_t, gram, coeffs_t))

        def residuals_of(q, v):
            """r_c = v_c − a_c d·L_c (0 outside the selection) from monomial rows."""
            weights = coeffs_t * factors  # (C, 9): the coefficients of the monomials
            return [value - wide_albedo[c] * sum(m * weights[c, k] for k, m in enumerate(q))
                    for c, value in enumerate(v)]

        def direct_squares():
            def residual_operands(*rows):
                _, q, v = rows_of(*rows)
                return {"squares": [r * r for r in residuals_of(q, v)]}

            return jnp.stack(sum_pixels(residual_operands, inputs, thresholds)["squares"])

        exact_enough = jnp.all(from_sums > FROM_SUMS_FRACTION**2 * squares)  # NaN: summed again
        squares = jax.lax.cond(exact_enough, lambda: from_sums, direct_squares)
        rms = jnp.sqrt(jnp.maximum(squares, 0.0) / n)

        # The result in the data's dtype, its coefficients in units of the data scale s (the
        # values' RMS) as assemble_result takes them: O(1), so float32 neither under- nor overflows.
        scale = jnp.sqrt(jnp.stack(sums["squares"]).sum() / (n * channels))
        scale = jnp.where(scale > tiny / eps, scale, 1.0)
        coeffs_t = (coeffs_t / scale).astype(dtype)
        gram, shared = gram.astype(dtype), shared.astype(dtype)
        hessian = gram + (ridge * jnp.eye(9, dtype=wide)).astype(dtype)
        used, scale, rms, mean_value = (a.astype(dtype) for a in (used, scale, rms, mean_value))

    # The sandwich's scores, over a subsample of large problems, recomputed there from the
    # inputs (had the subsample come from the monomials, XLA would write those out in full), in
    # the data's dtype: the scores need a few digits (their sampling error is 1/√sandwich_pixels),
    # and float64 products there cost as much as the float64 pass over all the pixels.
    narrow_factors = jnp.asarray(monomial_scales(), dtype)

    def subsample_scores(pick):
        rows_normals, rows_values, rows_selected = (pick(a) for a in inputs)
        q = monomials(*unit_components(rows_normals, rows_selected))
        weights = coeffs_t * narrow_factors  # (C, 9): the coefficients of the monomials
        design = jnp.stack(q, axis=-1) * narrow_factors  # (S, 9)
        scores = []
        for c in range(channels):
            value = jnp.where(rows_selected, rows_values[:, c], 0.0) / scale
            residual = value - albedo[c] * sum(m * weights[c, k] for k, m in enumerate(q))
            scores.append(design.T @ (design * ((albedo[c] * residual) ** 2)[:, None]))
        return jnp.stack(scores)

    scores = sandwich_scores_subsampled(subsample_scores, flat_selected, used, thresholds)
    return assemble_result(
        coeffs_t.T,
        gram=gram,
        hessian=hessian,
        scores=scores,
        shared=shared,
        used=used,
        scale=scale,
        rms=rms,
        mean_value=mean_value,
        robust_scale=jnp.full((channels,), jnp.nan, dtype),
        outlier_fraction=jnp.full((channels,), jnp.nan, dtype),
        status=FitStatus.successful,
        iterations=1,
        robust=config.robust,
        ridge=config.ridge,
    )
