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

from invlight.fit._vocabulary import REFINE_CONDITION
from invlight.fit._design import monomial_scales, moment_map, moment_terms, monomials, unit_components
from invlight.fit._inputs import below_clip
from invlight.fit._linalg import normal_equations
from invlight.fit._result import FitResult, FitStatus
from invlight.fit._statistics import assemble_result, sandwich_scores_subsampled
from invlight.irradiance import valid_normals


def variadic_sum(arrays, axis: int):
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


def solve_summed(values, selected, normals, albedo, config, sum_pixels=looped_sums) -> FitResult:
    """The linear fit with a constant albedo, from sums over the pixels (:func:`pixel_sums`).

    values (N, M, C) (unselected pixels may hold anything, NaN included), selected (N, M)
    bool (valid normals only), normals (M, 3) or (N, M, 3), albedo (C,). The same solution and
    statistics as :func:`invlight.fit._linear.solve` (tests compare them), in two or three
    passes over the pixels (:func:`looped_sums`): one for the Gram matrix (from 25 moments of
    the normals, see :func:`invlight.fit._design.moment_map`) and the right-hand sides, and one
    per refinement step, which also gives the residual sum of squares. The sums are over the
    design's columns up to constant factors (:func:`invlight.fit._design.monomials`), rescaled
    afterwards.

    ``sum_pixels`` takes the passes' sums (:func:`looped_sums` by default; for pixels sharded
    over devices, per-device sums added by ``psum``: :mod:`invlight.fit._sharded`).
    """
    dtype = values.dtype
    channels = values.shape[-1]
    eps = jnp.finfo(dtype).eps
    thresholds = config.thresholds
    factors = jnp.asarray(monomial_scales(), dtype)  # design column k = factors[k] q_k
    outer = factors[:, None] * factors[None, :]
    # Flat per-pixel inputs (P = N·M pixels), the normals repeated per image when shared.
    flat_normals = jnp.broadcast_to(normals, selected.shape + (3,)).reshape(-1, 3)
    flat_values = values.reshape(-1, channels)
    flat_selected = jnp.ravel(selected)
    inputs = (flat_normals, flat_values, flat_selected)

    def rows_of(rows_normals, rows_values, rows_selected):
        """The unit normals' components (x, y, z, 1), the monomials q (9 arrays) and the channel
        values (C arrays) of some pixels, all 0 outside the selection."""
        components = unit_components(rows_normals, rows_selected)
        # The double where keeps cotangents of unused pixels zero (and NaN out of the sums).
        values_of = [jnp.where(rows_selected, rows_values[:, c], 0.0) for c in range(channels)]
        return components, monomials(*components), values_of

    _, moment_table = moment_map()

    def first_operands(*rows):
        (x, y, z, one), q, v = rows_of(*rows)
        return {
            "count": one,  # exact in float32 up to 2²⁴ pixels; counted again above that
            "moments": moment_terms(x, y, z),  # the Gram matrix (see moment_map)
            "rhs": [[m * value for m in q] for value in v],  # Σ q_k v_c: [channel][k]
            "absolute": [jnp.abs(value) for value in v],  # Σ |v_c|: the data scale
        }

    sums = sum_pixels(first_operands, inputs, thresholds)
    used = sums["count"]
    if flat_selected.shape[0] > thresholds.float_count_pixels:
        used = jnp.sum(flat_selected, dtype=jnp.int32).astype(dtype)
    n = jnp.maximum(used, 1.0)
    shared = jnp.asarray(moment_table, dtype) @ jnp.stack(sums["moments"]) * outer
    rhs_q = jnp.stack([jnp.stack(row) for row in sums["rhs"]])  # (C, 9)
    rhs_raw = rhs_q * factors
    absolute = jnp.stack(sums["absolute"])
    mean_value = rhs_q[:, 0] / n  # q_0 = 1 on the selection
    # Work in units of the data scale s (as the design-matrix solver): coefficients O(1),
    # ridge scale-free.
    scale = jnp.sum(absolute) / (n * channels)
    scale = jnp.where(scale > jnp.finfo(dtype).tiny / eps, scale, 1.0)
    gram = shared[None] * (albedo**2)[:, None, None]
    ridge = config.ridge * n
    linear_solve, system = normal_equations(gram, ridge)
    inverse_scale = 1.0 / scale

    def residuals_of(rows, rows_values, coeffs_t):
        """r_c = v_c/s − a_c d·L_c (0 outside the selection) from monomial rows."""
        weights = coeffs_t * factors  # (C, 9): the coefficients of the monomials
        return [
            v * inverse_scale - albedo[c] * sum(m * weights[c, k] for k, m in enumerate(rows))
            for c, v in enumerate(rows_values)
        ]

    def residual_sums(coeffs_t):
        """a_c Σ d r_c (C, 9) and Σ r_c² (C,) for the residuals r = v/s − a d·L."""

        def operands(*rows):
            _, q, v = rows_of(*rows)
            residuals = residuals_of(q, v, coeffs_t)
            return {
                "gradient": [[m * r for m in q] for r in residuals],  # Σ q_k r_c: [channel][k]
                "squares": [r * r for r in residuals],
            }

        parts = sum_pixels(operands, inputs, thresholds)
        gradient = jnp.stack([jnp.stack(row) for row in parts["gradient"]]) * factors * albedo[:, None]
        return gradient, jnp.stack(parts["squares"])

    def refine(coeffs_t):
        gradient, squares = residual_sums(coeffs_t)
        correction = linear_solve(gradient - ridge * coeffs_t)
        return coeffs_t + correction, gradient, squares, correction

    coeffs_t, gradient, squares, correction = refine(linear_solve(albedo[:, None] * rhs_raw * inverse_scale))
    # The second refinement step only where the first cannot be enough: an ill-conditioned
    # system (one view), where the rounding of the float32 sums is amplified.
    eigenvalues = jnp.linalg.eigvalsh(jax.lax.stop_gradient(system))  # (C, 9); a decision only
    needed = ~jnp.all(eigenvalues[:, -1] / eigenvalues[:, 0] <= REFINE_CONDITION)  # NaN refines too
    coeffs_t, gradient, squares, correction = jax.lax.cond(
        needed, lambda: refine(coeffs_t), lambda: (coeffs_t, gradient, squares, correction)
    )
    # The residual sum of squares at the refined L without another pass over the pixels:
    # Σ (r − a d·δ)² = Σ r² − 2 δ·(a Aᵀ r) + δᵀ G δ.
    squares = (
        squares
        - 2.0 * jnp.sum(correction * gradient, axis=-1)
        + jnp.einsum("ck,ckj,cj->c", correction, gram, correction)
    )
    rms = jnp.sqrt(jnp.maximum(squares, 0.0) / n) * scale

    # The sandwich's scores, over a subsample of large problems, recomputed there from the
    # inputs (had the subsample come from the monomials, XLA would write those out in full).
    def subsample_scores(pick):
        _, rows, picked_values = rows_of(*(pick(a) for a in inputs))
        residuals = residuals_of(rows, picked_values, coeffs_t)
        design = jnp.stack(rows, axis=-1) * factors  # (S, 9)
        return jnp.stack([design.T @ (design * ((albedo[c] * r) ** 2)[:, None]) for c, r in enumerate(residuals)])

    scores = sandwich_scores_subsampled(subsample_scores, flat_selected, used, thresholds)
    return assemble_result(
        coeffs_t.T,
        gram=gram,
        hessian=gram + ridge * jnp.eye(9, dtype=dtype),
        scores=scores,
        shared=shared,
        used=used,
        scale=scale,
        rms=rms,
        mean_value=mean_value,
        robust_scale=jnp.full((channels,), jnp.nan, dtype),
        outlier_fraction=jnp.full((channels,), jnp.nan, dtype),
        status=FitStatus.successful,
        iterations=jnp.where(needed, 3, 2),
        robust=config.robust,
        ridge=config.ridge,
    )
