"""The summed solver: the plain linear fit with a constant albedo from sums over the pixels.

No (M, 9) design matrix: the Gram matrix from 25 moments of the normals
(:func:`invlight.fit._design.moment_map`), the right-hand sides and the residual sums of squares
accumulated in one variadic reduction per pass over the pixels (:func:`blocked_sums`), which
also makes the selection (valid normals, mask, saturation, the clip rule) pixel by pixel: one
fused loop that reads each input once and writes nothing per pixel. The sums of a pass are a
named structure (a dict of lists of per-pixel operands), flattened with ``jax.tree_util`` for
the reduction and read back by name."""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import jax.scipy.linalg

from invlight.fit._design import monomial_scales, moment_map, moment_terms, monomials, valid_unit_components
from invlight.fit._linalg import jacobi_scaled
from invlight.fit._result import FitResult, FitStatus
from invlight.fit._statistics import assemble_result, sandwich_scores_subsampled


def is_wide(arrays) -> bool:
    """Whether any of ``arrays`` is 64-bit (the float64 sums of a float32 program)."""
    return any(jnp.dtype(array.dtype).itemsize == 8 for array in arrays)


def float64_derivatives(function):
    """``function`` (arrays → a pytree of arrays of the data's dtype, float64 inside) with its
    derivatives taken inside ``jax.enable_x64`` when the caller's x64 mode is off.

    A float32 program that computes in float64 inside an ``enable_x64`` block (the summed
    solver) is differentiated later, outside that block: JAX traces custom JVP rules, the
    linearisation of a ``jit`` and every transpose rule (a gather's scatter, the identity of a
    Cholesky's JVP) when ``jax.grad`` runs, where x64 is off, and their float64 constants come out
    float32 (a dtype error, or silently narrowed values). Here the derivative is a ``custom_vjp``
    whose forward pass (``jax.vjp`` of ``function``) and backward pass both run under x64, so
    everything JAX builds for the derivative is built in float64 mode. Reverse mode only
    (``jax.grad``, ``jax.vjp``) when x64 is off; with x64 on, ``function`` itself, forward mode included.
    """
    def wide(*args):
        with jax.enable_x64(True):
            return function(*args)

    @jax.custom_vjp
    def differentiable(*args):
        return wide(*args)

    def forward(*args):
        with jax.enable_x64(True):
            return jax.vjp(function, *args)

    def backward(pullback, cotangents):
        with jax.enable_x64(True):
            return pullback(cotangents)

    differentiable.defvjp(forward, backward)

    def call(*args):
        return wide(*args) if jax.config.jax_enable_x64 else differentiable(*args)

    return call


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


@jax.custom_jvp
def variadic_block_sums(arrays):
    """The sums over all elements of many (B, K) arrays (blocks of K pixels), in one pass.

    One variadic ``lax.reduce`` over each block, then over the block sums: XLA fuses the
    per-pixel products (Gram matrix, right-hand sides, residuals) into that one loop instead of
    writing each of them out (on the CPU, building the (M, 9) design and multiplying it costs
    several times as much, and separate sums each read the inputs again). Returns a tuple of
    scalars.
    """
    return tuple(variadic_sum(variadic_sum(list(arrays), 1), 0))


@variadic_block_sums.defjvp
def _variadic_block_sums_jvp(primals, tangents):
    # Sums are linear: the tangents' sums, as plain sums (JAX cannot transpose a variadic
    # reduce whose operands have symbolic-zero tangents, e.g. the selection's).
    (arrays,), (dots,) = primals, tangents
    with jax.enable_x64(is_wide(arrays)):
        return variadic_block_sums(arrays), tuple(jnp.sum(d) for d in dots)


def blocked_sums(operands_of, inputs, thresholds):
    """Σ over pixels of ``operands_of(*rows)`` (a pytree of per-pixel arrays) for flat per-pixel
    inputs (P, ...): the same pytree of sums, in one fused pass over the pixels.

    The inputs are cut into blocks first, (P, ...) → (B, K, ...) with K ≈
    ``thresholds.sum_block`` a divisor of P when there is one (a free reshape), and
    ``operands_of`` computes its per-pixel operands on those (B, K) rows: summed over each block,
    then over the blocks (:func:`variadic_block_sums`). Had the flat (P,) operands been reshaped
    into blocks instead, every operand would index its inputs through a reshape of its own, and
    XLA:CPU, counting those as duplicated code, writes the shared per-pixel values (the unit
    normals) out in full: 6 passes over the pixels instead of 1. No loop over chunks: nothing
    per-pixel is written, so the memory is the inputs' and B block sums per operand. Pixels
    left over by the blocks (P prime) are one more block of their own.
    """
    pixels = inputs[0].shape[0]
    block = block_size(pixels, thresholds.sum_block)
    blocks = pixels // block
    head = blocks * block
    parts = []
    if blocks:
        rows = [(a if head == pixels else a[:head]).reshape((blocks, block) + a.shape[1:]) for a in inputs]
        parts.append(pytree_sums(operands_of(*rows)))
    if head < pixels:
        parts.append(pytree_sums(operands_of(*(a[head:][None] for a in inputs))))
    return parts[0] if len(parts) == 1 else jax.tree_util.tree_map(lambda a, b: a + b, *parts)


def pytree_sums(operands):
    """:func:`variadic_block_sums` of a pytree of (B, K) arrays, as the same pytree of scalars."""
    leaves, treedef = jax.tree_util.tree_flatten(operands)
    return jax.tree_util.tree_unflatten(treedef, list(variadic_block_sums(tuple(leaves))))


def summed_censored(values, selected, normals, albedo, config, sum_pixels=blocked_sums) -> FitResult:
    """:func:`solve_summed`, and with a clip level a second solve without the pixels near it
    (the rule of :func:`invlight.fit._inputs.below_clip`, evaluated inside that solve's pass)."""
    first = solve_summed(values, selected, normals, albedo, config, sum_pixels)
    if config.clip_level is None:
        return first
    return solve_summed(values, selected, normals, albedo, config, sum_pixels, clip_rule=(first.coeffs, first.rms))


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


def solve_summed(values, selected, normals, albedo, config, sum_pixels=blocked_sums, clip_rule=None) -> FitResult:
    """The linear fit with a constant albedo, from float64 sums over the pixels (:func:`blocked_sums`).

    values (N, M, C) (unselected pixels may hold anything, NaN included), selected (N, M)
    bool or None (the mask and saturation: the pixels that may be used; the normals' validity
    is evaluated here, inside the pass: :func:`invlight.fit._design.valid_unit_components`),
    normals (M, 3) or (N, M, 3), albedo (C,); ``clip_rule`` (coeffs (9, C), rms (C,)) of a
    first solve drops the pixels it predicts within 3 RMS of ``config.clip_level``
    (:func:`invlight.fit._inputs.below_clip`'s rule, in float64, inside the pass too). The same
    solution and statistics as :func:`invlight.fit._linear.solve` (tests compare them), in one
    pass over the pixels that accumulates, in float64 whatever the data's dtype, the count, 25
    moments of the normals (the Gram matrix, :func:`invlight.fit._design.moment_map`), the
    right-hand sides Σ q_k v_c and the squares Σ v_c². The 9 × 9 solves are float64 too, so
    no refinement pass is needed, and the residual sum of squares comes from the same sums,
    Σ r² = Σ v² − 2 L·b + Lᵀ G L (exact to ~1e-16 Σ v² × the summation's growth); only when the
    residuals are below 10⁻³ of the values' RMS (``FitThresholds.from_sums_fraction``: noiseless or badly
    offset data, where that cancellation would cost digits) is Σ r² summed again directly, in a
    second pass (``lax.cond``; under ``vmap`` both run). The sums are over the design's columns
    up to constant factors (:func:`invlight.fit._design.monomials`), rescaled afterwards.

    A NaN or Inf value on a used pixel makes the sums, and so the fit, non-finite (reported,
    never returned as a number); a NaN or Inf normal is background, as everywhere.

    ``sum_pixels`` takes the passes' sums (:func:`blocked_sums` by default; for pixels sharded
    over devices, per-device sums added by ``psum``: :mod:`invlight.fit._sharded`).
    """
    parts = float64_derivatives(partial(_summed_parts, config=config, sum_pixels=sum_pixels))(
        values, selected, normals, albedo, clip_rule)
    coeffs_t, gram, hessian, scores, shared, used, scale, rms, mean_value = parts
    channels, dtype = values.shape[-1], values.dtype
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


def _summed_parts(values, selected, normals, albedo, clip_rule, *, config, sum_pixels):
    """The arrays of :func:`solve_summed`'s result, in the data's dtype: coefficients (C, 9) in units of the
    scale, Gram matrix, Hessian, scores, shared Gram (9, 9), count, scale, RMS (C,), mean value (C,)."""
    dtype = values.dtype
    channels = values.shape[-1]
    eps = jnp.finfo(dtype).eps
    tiny = jnp.finfo(dtype).tiny
    thresholds = config.thresholds
    # Flat per-pixel inputs (P = N·M pixels), the normals repeated per image when shared; the
    # selection (mask, saturation) only when there is one.
    flat_normals = jnp.broadcast_to(normals, values.shape[:2] + (3,)).reshape(-1, 3)
    flat_values = values.reshape(-1, channels)
    inputs = (flat_normals, flat_values) + (() if selected is None else (jnp.ravel(selected),))
    pixels = flat_values.shape[0]
    # float64 inside a float32 program (jax.enable_x64 inside the trace: the data stay float32,
    # only what is computed here is wide). float32 sums over 10⁶ pixels keep ~6 digits, which
    # needed a refinement pass over the pixels and a second pass for the residuals.
    with jax.enable_x64(True):
        wide = jnp.float64
        factors = jnp.asarray(monomial_scales(), wide)  # design column k = factors[k] q_k
        outer = factors[:, None] * factors[None, :]
        wide_albedo = albedo.astype(wide)
        if clip_rule is not None:
            clip_weights = clip_rule[0].astype(wide).T * factors  # (C, 9): of the monomials
            clip_threshold = config.clip_level - 3.0 * clip_rule[1].astype(wide)  # (C,)

    def components_of(rows_normals, rows_values, *rows_selected):
        """The unit normals' components x, y, z and the selection 0/1 of some pixels (rows of
        the inputs), float64, 0 outside the selection: the used-pixel rule (mask, saturation,
        valid normal), and with a clip rule only the pixels predicted below it."""
        with jax.enable_x64(True):
            x, y, z, one = valid_unit_components(rows_normals, rows_selected[0] if rows_selected else None, wide)
            if clip_rule is None:
                return x, y, z, one
            q = monomials(x, y, z, one)
            keep = True
            for c in range(channels):
                keep = keep & (wide_albedo[c] * sum(m * clip_weights[c, k] for k, m in enumerate(q)) < clip_threshold[c])
            return tuple(jnp.where(keep, t, 0.0) for t in (x, y, z, one))

    with jax.enable_x64(True):

        def rows_of(*rows):
            """The components (x, y, z, 1), the monomials q (9 arrays) and the channel values
            (C arrays) of some pixels, float64, all 0 outside the selection."""
            components = components_of(*rows)
            used_here = components[3] > 0
            # The where keeps NaN out of the sums and the cotangents of unused pixels zero.
            values_of = [jnp.where(used_here, rows[1][..., c].astype(wide), 0.0) for c in range(channels)]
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
        used = sums["count"]  # float64: exact to 2⁵³ pixels
        if pixels > thresholds.float_count_pixels:  # an integer count as well (a pass of its own)
            used = jnp.sum(components_of(*inputs)[3] > 0, dtype=jnp.int32).astype(wide)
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

        exact_enough = jnp.all(from_sums > thresholds.from_sums_fraction**2 * squares)  # NaN: summed again
        squares = jax.lax.cond(exact_enough, lambda: from_sums, direct_squares)
        rms = jnp.sqrt(jnp.maximum(squares, 0.0) / n)

        # The result in the data's dtype, its coefficients in units of the data scale s (the
        # values' RMS) as assemble_result takes them: O(1), so float32 neither under- nor overflows.
        scale = jnp.sqrt(jnp.stack(sums["squares"]).sum() / (n * channels))
        scale = jnp.where(scale > tiny / eps, scale, 1.0)

        # The sandwich's scores Σ_p (a r_pc)² d_p d_pᵀ, over a subsample of large problems
        # (:func:`sandwich_scores_subsampled`): d_i d_j = c_i c_j q_i q_j is a combination of
        # the 25 moments of the unit normal (moment_map), so the scores are 25 sums per channel,
        # Σ r_pc² m_p, in one fused pass over the subsample like the pass above (as products of
        # the (S, 9) design, XLA wrote out a dozen arrays over the subsample, which cost more than
        # the pass over all the pixels).
        def score_operands(*rows):
            (x, y, z, one), q, v = rows_of(*rows)
            moments = moment_terms(x, y, z)
            squared = [r * r for r in residuals_of(q, v)]
            return {"count": one, "scores": [[m * r2 for m in moments] for r2 in squared]}

        def subsample_scores(pick):
            picked = [pick(a) for a in inputs]
            if any(p is a for p, a in zip(picked, inputs)):
                # All the pixels (stride 1, or the fallback when the subsample holds too few
                # used ones): the barrier makes this pass read its own copy of the inputs.
                # Without it the unit normals, monomials and moments here are the same
                # expressions of the same arrays as in the first pass: XLA's CSE merged them,
                # and shared by two reductions they were written out per pixel (some 40 (P,)
                # float64 arrays: 40 ms for a 256² fit against 4.4 ms with the barrier).
                picked = list(jax.lax.optimization_barrier(tuple(picked)))
            picked = blocked_sums(score_operands, picked, thresholds)
            table = jnp.asarray(moment_table, wide)  # (9, 9, 25)
            scores = jnp.stack([table @ jnp.stack(row) for row in picked["scores"]])  # (C, 9, 9)
            return scores * outer * (wide_albedo**2 / scale**2)[:, None, None], picked["count"]  # r in units of s

        scores = sandwich_scores_subsampled(subsample_scores, pixels, used, thresholds).astype(dtype)
        coeffs_t = (coeffs_t / scale).astype(dtype)
        gram, shared = gram.astype(dtype), shared.astype(dtype)
        hessian = gram + (ridge * jnp.eye(9, dtype=wide)).astype(dtype)
        used, scale, rms, mean_value = (a.astype(dtype) for a in (used, scale, rms, mean_value))

    return coeffs_t, gram, hessian, scores, shared, used, scale, rms, mean_value
