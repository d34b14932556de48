"""Prefiltering environment maps (RH01 eq 10), irradiance maps, and the brute-force reference.

L_lm = ∫ L(ω) Y_lm(ω) dω ≈ Σ_pixels L_p Y_lm(ω_p) Ω_p  (eq 10), per colour channel, with the
exact per-pixel solid angles Ω_p of :mod:`invlight.envmap`. The weights Y_lm(ω_p) Ω_p depend
only on the map's (H, W), format, order and frame: they are built once in float64 numpy,
cached, and applied as one JAX contraction with the image (s2fft's split of static tables and
traced data), so :func:`prefilter` is jit-able and differentiable in the image.

Two equivalent paths evaluate the contraction:

- lat-long formats (``"latlong"``, ``"exr-latlong"``) are separable, Y_lm Ω =
  (N_lm Q_l^|m|(cos θ) sin^|m| θ · band(θ)) × (trig(m φ) · width(φ)): one matrix product of the
  image rows with a small (W·C, (2L+1)·C) table of cosines and sines, then a sum over rows. It
  reads the image once and no per-pixel table, so it runs at the speed of reading the map.
- every other format: one (H·W, C)ᵀ × (H·W, (L+1)²) matrix product with the dense weight table.

The brute-force reference is the integral the paper replaces, eq 1 over the full map:
E(n) = Σ_pixels L_p max(n · ω_p, 0) Ω_p, exact to float rounding. Normals and map pixels are cut
into blocks of nearby directions; block pairs wholly above the horizon are the linear n · Σ ω L Ω,
pairs wholly below it 0, and the rest are summed term by term as small float32 matrix products in
one compiled loop (:class:`BruteForceSettings`).

Non-finite pixels: prefiltering and the brute-force integral run unchecked inside JAX (a NaN
or Inf pixel makes coefficients NaN/Inf: they never pass silently). Called on concrete arrays
(not under ``jit``/``grad``), both check their result and raise :class:`InvlightError` counting
the non-finite pixels, and naming the first one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from invlight.envmap import check_format, map_shape, pixel_directions, solid_angles, valid_pixels
from invlight.errors import InvlightError, check_last_axis, describe_shape
from invlight.frames import FRAMES, change_frame
from invlight.irradiance import irradiance
from invlight.sh import (
    check_coefficients,
    clamped_cosine_coefficients,
    num_coefficients,
    sh_basis,
    sh_degree_order,
)

__all__ = [
    "prefilter",
    "prefilter_weights",
    "irradiance_map",
    "brute_force_irradiance",
    "brute_force_irradiance_map",
    "BruteForceSettings",
    "irradiance_error",
    "IrradianceError",
    "window_coefficients",
    "window_factors",
    "widest_non_negative_width",
    "apply_prefilter_weights",
]

_SEPARABLE = ("latlong", "exr-latlong")


# --- static tables (float64 numpy, cached) ------------------------------------------------------


def _basis64(directions: np.ndarray, order: int) -> np.ndarray:
    """sh_basis in float64 whatever the global JAX precision (tables are built once)."""
    with jax.enable_x64(True), jax.ensure_compile_time_eval():
        return np.asarray(sh_basis(np.asarray(directions, np.float64), order=order))


@lru_cache(maxsize=16)
def _frame_rotation(order: int, frame: str) -> np.ndarray:
    """D with coeffs_frame = D @ coeffs_world, via :func:`invlight.frames.change_frame`."""
    if frame not in FRAMES:
        raise InvlightError(f"frame must be one of {', '.join(sorted(FRAMES))}; got {frame!r}")
    count = num_coefficients(order)
    with jax.enable_x64(True), jax.ensure_compile_time_eval():
        rotation = np.asarray(
            change_frame(np.eye(count), source="world", target=frame), np.float64
        )
    rotation.setflags(write=False)
    return rotation


def _check_order(order) -> int:
    if isinstance(order, bool) or int(order) != order or order < 0:
        raise InvlightError(f"order must be a non-negative integer; got {order!r}")
    return int(order)


@lru_cache(maxsize=2)  # (H·W, K) float64: 150 MB for a 2048 × 1024 map
def _dense_weights64(shape, format, order, frame) -> np.ndarray:
    directions = pixel_directions(shape, format).reshape(-1, 3)
    omega = solid_angles(shape, format).reshape(-1)
    weights = _basis64(directions, order) * omega[:, None]
    weights = weights @ _frame_rotation(order, frame).T
    weights.setflags(write=False)
    return weights


def prefilter_weights(shape, *, format: str, order: int = 2, frame: str = "world") -> np.ndarray:
    """The weights of eq 10, W[p, k] = Y_k(ω_p) Ω_p (in ``frame``), so that L = Wᵀ image.

    Parameters
    ----------
    shape : (H, W) or (H, W, C) tuple of int
    format : str, keyword-only
    order : int, keyword-only
    frame : str, keyword-only

    Returns
    -------
    (H·W, (order + 1)²) float64
        Read-only, cached.
    """
    return _dense_weights64(
        map_shape(shape), check_format(format), _check_order(order), _check_frame(frame)
    )


def _check_frame(frame: str) -> str:
    if frame not in FRAMES:
        raise InvlightError(f"frame must be one of {', '.join(sorted(FRAMES))}; got {frame!r}")
    return frame


def _trig_index(m: int) -> int:
    # columns of the φ table: 1, cos φ, sin φ, cos 2φ, sin 2φ, ...
    return 0 if m == 0 else (2 * m - 1 if m > 0 else 2 * (-m))


@lru_cache(maxsize=8)
def _separable_tables64(shape, format, order):
    """(rows (H·(2L+1), K), columns (W, 2L+1)) with Y_k Ω = rows-factor × column-factor."""
    height, width = shape
    directions = pixel_directions(shape, format)
    omega = solid_angles(shape, format)
    z = directions[:, 0, 2]  # every row has one polar angle
    sin_theta = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    middle = directions[height // 2]  # row 0 may lie on the pole (exr-latlong): use a middle row
    phi = np.arctan2(middle[:, 1], middle[:, 0])
    # Ω is separable: band(row) × column width
    column_weight = omega[height // 2] / omega[height // 2].sum() * (2.0 * np.pi)
    band = omega.sum(axis=1) / (2.0 * np.pi)
    count = num_coefficients(order)
    # Row factor: Y_lm at azimuth where the trig factor is 1 (φ = 0 for m ≥ 0, π/(2|m|) for m < 0)
    row_factor = np.zeros((height, count))
    for k in range(count):
        l, m = sh_degree_order(k)
        azimuth = 0.0 if m >= 0 else np.pi / (2 * -m)
        probe = np.stack(
            [sin_theta * np.cos(azimuth), sin_theta * np.sin(azimuth), z], axis=-1
        )
        row_factor[:, k] = _basis64(probe, order)[:, k] * band
    trig = np.zeros((width, 2 * order + 1))
    trig[:, 0] = 1.0
    for m in range(1, order + 1):
        trig[:, 2 * m - 1] = np.cos(m * phi)
        trig[:, 2 * m] = np.sin(m * phi)
    trig *= column_weight[:, None]
    rows = np.zeros((height, 2 * order + 1, count))
    for k in range(count):
        rows[:, _trig_index(sh_degree_order(k)[1]), k] = row_factor[:, k]
    return rows.reshape(height * (2 * order + 1), count), trig


@lru_cache(maxsize=4)
def _device_tables(shape, format, order, frame, channels, dtype_name):
    """The tables of one path as device arrays of the image's dtype (cast once, cached).

    Built eagerly even when first asked for under ``jit`` (a cached tracer would leak).
    """
    dtype = jnp.dtype(dtype_name)
    if format in _SEPARABLE:
        rows, trig = _separable_tables64(shape, format, order)
        rows = rows @ _frame_rotation(order, frame).T
        # (W·C, (2L+1)·C): the φ table applied to each channel of an image row, padded with
        # zero columns to a multiple of 8: XLA's CPU matrix kernels run 15 columns more than
        # twice as slowly as 16 (benchmarks/bench_prefilter.py)
        column_table = np.kron(trig, np.eye(channels))
        padding = -column_table.shape[1] % 8
        tables = (np.pad(column_table, ((0, 0), (0, padding))), rows)
    else:
        tables = (_dense_weights64(shape, format, order, frame),)
    with jax.ensure_compile_time_eval():
        return tuple(jax.device_put(np.asarray(table, dtype)) for table in tables)


@jax.jit
def _apply_dense(image, weights):
    flat = image.reshape(-1, image.shape[-1])
    return jnp.einsum("pk,pc->kc", weights, flat)


def apply_prefilter_weights(image, weights):
    """Σ_p W_pk L_p: the coefficients of a map from a dense table of :func:`prefilter_weights`,
    what :func:`prefilter` computes for the formats that are not separable (angular, mirror
    ball, cube, crosses; the lat-long formats go through two smaller tables instead).

    Parameters
    ----------
    image : (H, W, C) float
        Radiance of the map.
    weights : (H·W, K) float
        ``prefilter_weights(image.shape[:2], format=...)``, K = (order + 1)².

    Returns
    -------
    (K, C) jax array, of ``weights``' and ``image``'s result dtype.
    """
    image, weights = jnp.asarray(image), jnp.asarray(weights)
    if image.ndim != 3 or weights.ndim != 2 or weights.shape[0] != image.shape[0] * image.shape[1]:
        raise InvlightError(f"weights must be (H·W, K) for an (H, W, C) image; got image "
                            f"{describe_shape(image.shape)} and weights {describe_shape(weights.shape)}")
    return _apply_dense(image, weights)


@jax.jit
def _all_finite(values):
    return jnp.all(jnp.isfinite(values))


@jax.jit
def _apply_separable(image, column_table, rows):
    height, width, channels = image.shape
    per_row = image.reshape(height, width * channels) @ column_table  # (H, (2L+1)·C + pad)
    terms = rows.shape[0] // height  # 2L + 1
    per_row = per_row[:, : terms * channels].reshape(-1, channels)  # (H·(2L+1), C)
    return rows.T @ per_row


def _is_concrete(array) -> bool:
    return not isinstance(array, jax.core.Tracer)


def _check_image(image, name: str = "image", *, batched: bool = False):
    image = jnp.asarray(image)
    if image.ndim != 3 and not (batched and image.ndim == 4):
        expected = "(H, W, C) or (N, H, W, C)" if batched else "(H, W, C)"
        raise InvlightError(
            f"{name} must have shape {expected}; got {describe_shape(image.shape)}"
        )
    if not jnp.issubdtype(image.dtype, jnp.floating):
        image = image.astype(jnp.result_type(float))
    return image


def _raise_non_finite(image, name: str, what: str) -> None:
    values = np.asarray(image)
    bad = ~np.isfinite(values).all(axis=-1)
    count = int(bad.sum())
    if count:
        row, col = (int(i) for i in np.argwhere(bad)[0])
        raise InvlightError(
            f"{name} has {count} pixel(s) with NaN or Inf values (first at row {row}, "
            f"column {col}); {what} needs finite pixels: replace them (e.g. with 0) first"
        )


def prefilter(image, *, format: str, frame: str = "world", order: int = 2):
    """L_lm = Σ_p L_p Y_lm(ω_p) Ω_p (eq 10): the SH coefficients of an environment map.

    Parameters
    ----------
    image : (H, W, C) or (N, H, W, C) float
        Linear radiance (C channels, usually RGB), or a batch of N maps of one format and size
        (``jax.vmap``; a batch sharded over devices on its first axis, a
        ``jax.sharding.NamedSharding``, keeps that sharding in the result). Pixels outside the
        map (disc, cross) have zero weight.
    format : str, keyword-only
        One of :data:`invlight.envmap.FORMATS`.
    frame : str, keyword-only
        Frame of the coefficients: ``"world"`` (default) or any of :data:`invlight.frames.FRAMES`,
        e.g. ``"rh01"`` for the paper's published numbers (via
        :func:`invlight.frames.change_frame`).
    order : int, keyword-only
        Highest SH degree L (static).

    Returns
    -------
    ((order + 1)², C) or (N, (order + 1)², C) float
        Radiance coefficients L_lm, dtype of ``image`` (float32 stays float32).

    Raises
    ------
    InvlightError
        Bad shape or option; on concrete input, non-finite pixels (under ``jit`` they make
        the coefficients NaN instead).
    """
    image = _check_image(image, batched=True)
    shape = map_shape(image.shape[-3:], name="image")
    format = check_format(format)
    order = _check_order(order)
    frame = _check_frame(frame)
    tables = _device_tables(shape, format, order, frame, image.shape[-1], image.dtype.name)
    apply = _apply_separable if format in _SEPARABLE else _apply_dense
    if image.ndim == 4:
        coeffs = jax.vmap(apply, in_axes=(0,) + (None,) * len(tables))(image, *tables)
    else:
        coeffs = apply(image, *tables)
    if _is_concrete(coeffs) and not bool(_all_finite(coeffs)):
        if image.ndim == 3:
            _raise_non_finite(image, "image", "prefiltering")
        for index in range(image.shape[0]):
            if not bool(_all_finite(coeffs[index])):
                _raise_non_finite(image[index], f"image[{index}]", "prefiltering")
    return coeffs


# --- irradiance maps ----------------------------------------------------------------------------


def irradiance_map(coeffs, *, format: str, shape, frame: str = "world"):
    """The irradiance environment map E(n) = Σ Â_l L_lm Y_lm(n) (eq 7) of coefficients.

    Parameters
    ----------
    coeffs : ((L+1)², C) float
        Radiance coefficients in ``frame``.
    format : str, keyword-only
        Format of the output map.
    shape : (H, W) tuple of int, keyword-only
        Size of the output map.
    frame : str, keyword-only
        Frame of ``coeffs`` (converted to the world frame first).

    Returns
    -------
    (H, W, C) float
        Irradiance per pixel direction (not divided by π); 0 outside the map.
    """
    coeffs, _ = check_coefficients(coeffs)
    frame = _check_frame(frame)
    if frame != "world":
        coeffs = change_frame(coeffs, source=frame, target="world")
    shape = map_shape(shape)
    normals = jnp.asarray(pixel_directions(shape, check_format(format)), coeffs.dtype)
    values = irradiance(coeffs, normals)
    return jnp.where(jnp.asarray(valid_pixels(shape, format))[..., None], values, 0.0)


@dataclass(frozen=True)
class BruteForceSettings:
    """How :func:`brute_force_irradiance` blocks its work (speed only: every setting gives the same
    result to float rounding).

    The integral E(n) = Σ_p max(n · ω_p, 0) Ω_p L_p is cut into blocks of normals × blocks of map
    pixels, each block a patch of nearby directions (a leaf of a k-d tree on the unit vectors),
    with a cone that holds them. For a pair of blocks whose cones lie wholly on
    one side of the horizon the clamp does nothing: if every n · ω > 0 the pair's sum is the
    linear n · Σ_p ω_p Ω_p L_p (a 3 × C matrix per pixel block, summed in float64), if every
    n · ω < 0 it is 0. Only the pairs the horizon cuts through are summed term by term, as two
    small float32 matrix products (normals × directions, clamp, × radiance · Ω) whose (normals ×
    pixels) intermediate stays in the processor's cache, in one compiled loop over the pairs of
    a call (``entries_per_call``): its buffers are allocated once per call, never per block.
    Under ``jit`` or ``grad`` (no concrete normals to sort) every pair is summed term by term,
    in the same blocks, one compiled loop per step.

    Attributes
    ----------
    normals_per_block : int
        Normals in a block (fewer when a call has fewer normals, or a smaller ``chunk``).
    pixels_per_block : int
        Map pixels in a block; the last block is padded with zero-weight pixels.
    entries_per_step : int
        Normals × map pixels of one step (one ``progress`` call) when ``chunk`` is not given:
        2³¹, well under a second of work on 2 cores.
    entries_per_call : int
        Normals × pixels of the block pairs summed term by term in one call of the compiled
        program (2²⁶: 2048 pairs of the default blocks); a step's last call has a power of two
        of pairs, so that a few shapes, each compiled once, serve every call.

    The default blocks (32 normals × 1024 pixels, a 128 KB float32 intermediate) were the
    fastest of those tried on a 2-core AMD EPYC: as fast as 256 × 1024 for 75,000 normals under
    a 900 × 900 probe, 1.3× faster for 9,000 and 2.4× for 2,048 (the sparser the normals, the
    wider a block's cone, the more pairs the horizon cuts).
    """

    normals_per_block: int = 32
    pixels_per_block: int = 1024
    entries_per_step: int = 2**31
    entries_per_call: int = 2**26

    def __post_init__(self):
        for name in ("normals_per_block", "pixels_per_block", "entries_per_step", "entries_per_call"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise InvlightError(f"BruteForceSettings.{name} must be a positive integer; got {value!r}")


def _spatial_order(directions: np.ndarray, leaf: int) -> np.ndarray:
    """A permutation that cuts the directions into runs of ``leaf`` nearby ones.

    A balanced k-d tree on the unit vectors: each node splits at a multiple of ``leaf`` along its
    widest axis (``np.argpartition``), so every run of ``leaf`` in the result is one leaf of the
    tree, a compact patch of the sphere; only the last leaf is short. Zero vectors go anywhere.
    """
    vectors = np.asarray(directions, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        vectors = np.nan_to_num(vectors / np.linalg.norm(vectors, axis=-1, keepdims=True))
    runs, pending = [], [np.arange(len(vectors))]
    while pending:
        members = pending.pop()
        if len(members) <= leaf:
            runs.append(members)
            continue
        points = vectors[members]
        axis = int(np.argmax(points.max(axis=0) - points.min(axis=0)))
        split = (-(-len(members) // leaf) // 2) * leaf  # whole leaves on the left
        parts = np.argpartition(points[:, axis], split)
        pending += [members[parts[split:]], members[parts[:split]]]  # the left half is taken next
    return np.concatenate(runs) if runs else np.zeros(0, np.int64)


def _cones(blocks: np.ndarray):
    """(centres (G, 3), half-angles (G,)) of blocks (G, n, 3) of directions, zero vectors left out.

    Every non-zero direction of block g is within half-angle[g] radians of centre[g]; a block
    without one gets half-angle −inf (nothing to cover), one whose mean vanishes gets π.
    """
    vectors = np.asarray(blocks, np.float64)
    length = np.linalg.norm(vectors, axis=-1, keepdims=True)
    present = length[..., 0] > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        unit = np.where(present[..., None], vectors / length, 0.0)
        mean = unit.sum(axis=1)
        centres = mean / np.linalg.norm(mean, axis=-1, keepdims=True)
        cosines = np.einsum("gnk,gk->gn", unit, centres)
        spread = np.arccos(np.clip(np.where(present, cosines, 1.0), -1.0, 1.0)).max(axis=1)
    spread = np.where(np.isfinite(spread), spread, np.pi)  # a vanishing mean or NaN: covers all
    spread = np.where(present.any(axis=1), spread, -np.inf)
    return np.nan_to_num(centres), spread


@lru_cache(maxsize=4)
def _brute_tables(shape, format, dtype_name, pixels_per_block):
    """The map's valid pixels in blocks of nearby directions.

    Returns indices (P,) of the valid pixels in block order, directions (B + 1, 3, p) on the
    device, Ω (B·p,) in float64, and the blocks' cones (centres (B, 3), half-angles (B,)). The
    last real block is padded with zero directions and solid angles, and block B is all zeros
    (the target of padded block pairs): both add exactly 0.
    """
    valid = valid_pixels(shape, format).reshape(-1)
    indices = np.flatnonzero(valid)  # pixels outside the map carry no light
    directions = pixel_directions(shape, format).reshape(-1, 3)[indices]
    order = _spatial_order(directions, pixels_per_block)
    indices, directions = indices[order], directions[order]
    omega = solid_angles(shape, format).reshape(-1)[indices]
    padding = -len(indices) % pixels_per_block
    directions = np.pad(directions, ((0, padding), (0, 0)))
    omega = np.pad(omega, (0, padding))
    blocks = directions.reshape(-1, pixels_per_block, 3)
    centres, spread = _cones(blocks)
    padded = np.concatenate([blocks, np.zeros((1,) + blocks.shape[1:])]).transpose(0, 2, 1)
    dtype = jnp.dtype(dtype_name)
    with jax.ensure_compile_time_eval():  # concrete even when first built under jit
        device = jax.device_put(np.ascontiguousarray(padded, dtype))
    for table in (indices, omega, centres, spread):
        table.setflags(write=False)
    return indices, device, omega, centres, spread


def _block_sums(block, directions, weighted):
    """max(block · directions, 0) @ weighted: (n, 3), (3, p), (p, C) → (n, C)."""
    return jnp.maximum(block @ directions, 0.0) @ weighted


@jax.jit
def _brute_blocks(normals, directions, weighted):
    """Every pair of blocks term by term: normals (G, n, 3), directions (B, 3, p), weighted
    (B, p, C) → (G, n, C), summed over the B pixel blocks.

    The loops are inside one program (``lax.map`` over normal blocks, ``lax.scan`` over pixel
    blocks): XLA allocates the (n, p) intermediate once per call and reuses it for every block.
    """

    def per_block(block):
        def add(total, tables):
            return total + _block_sums(block, *tables), None

        start = jnp.zeros((block.shape[0], weighted.shape[-1]), weighted.dtype)
        # checkpointed: under grad the backward pass recomputes each (n, p) block instead of
        # keeping all of them (the whole normals × pixels matrix)
        total, _ = jax.lax.scan(jax.checkpoint(add), start, (directions, weighted))
        return total

    return jax.lax.map(per_block, normals)


@jax.jit
def _brute_pairs(normals, normal_index, pixel_index, directions, weighted):
    """The listed pairs of blocks term by term: normals (G, n, 3), indices (T,) into G and B
    → (T, n, C), one pair's sums per row (one program, its intermediate allocated once)."""

    def pair(indices):
        i, j = indices
        return _block_sums(normals[i], directions[j], weighted[j])

    return jax.lax.map(pair, (normal_index, pixel_index))


def _default_step(pixels: int, block: int, settings: BruteForceSettings) -> int:
    """Normals per step: about ``entries_per_step`` normals × pixels, whole blocks."""
    blocks = max(1, settings.entries_per_step // (max(pixels, 1) * block))
    return int(blocks * block)


def _padded_blocks(part, block: int, blocks: int):
    """Normals (count, 3) padded with zero normals to (blocks, block, 3)."""
    count = part.shape[0]
    return jnp.pad(part, ((0, blocks * block - count), (0, 0))).reshape(blocks, block, 3)


# Angles within this margin (radians) of the horizon count as cut by it: the float32 rounding of
# n · ω is ~1e-7, so a pair counted as wholly lit or unlit has the same clamp in float32.
_HORIZON_MARGIN = 1e-5


def _culled_step(part, block, blocks, tables, weighted, moments, batch):
    """One step on concrete normals (count, 3) in k-d order: (count, C) float64."""
    count = part.shape[0]
    normal_blocks = np.zeros((blocks * block, 3), part.dtype)
    normal_blocks[:count] = part
    normal_blocks = normal_blocks.reshape(blocks, block, 3)
    with np.errstate(invalid="ignore", over="ignore"):  # NaN/Inf show in the result: checked there
        return _culled_sums(normal_blocks, count, tables, weighted, moments, batch)


def _culled_sums(normal_blocks, count, tables, weighted, moments, batch):
    """Normal blocks (G, n, 3) against every pixel block: wholly lit pairs in closed form, wholly
    unlit ones skipped, the cut ones by :func:`_brute_pairs` in calls of ``batch`` pairs."""
    _, directions, _, centres, spread = tables
    blocks = normal_blocks.shape[0]
    normal_centres, normal_spread = _cones(normal_blocks)
    # angle between the cones' centres, ± both half-angles: the range of every pair's angles
    gap = np.arccos(np.clip(normal_centres @ centres.T, -1.0, 1.0))  # (G, B)
    reach = normal_spread[:, None] + spread[None, :]
    empty = np.isneginf(reach)
    lit = (gap + reach < np.pi / 2 - _HORIZON_MARGIN) & ~empty
    unlit = (gap - reach > np.pi / 2 + _HORIZON_MARGIN) | empty
    cut = ~(lit | unlit)
    # wholly lit pairs: Σ_p max(n · ω_p, 0) Ω_p L_p = n · Σ_p ω_p Ω_p L_p, in float64
    linear = (lit.astype(np.float64) @ moments.reshape(len(moments), -1)).reshape(blocks, 3, -1)
    result = np.einsum("gnk,gkc->gnc", normal_blocks.astype(np.float64), linear)
    normal_index, pixel_index = np.nonzero(cut)  # sorted by normal block
    device_blocks = jnp.asarray(normal_blocks)
    zero_block = directions.shape[0] - 1
    calls = []
    for first in range(0, len(normal_index), batch):
        rows, columns = normal_index[first : first + batch], pixel_index[first : first + batch]
        pairs = len(rows)
        # a full batch, or a power of two of pairs, so that the program's shapes recur; padding
        # pairs point at the all-zero pixel block
        size = min(batch, 1 << (pairs - 1).bit_length())
        calls.append((rows, _brute_pairs(device_blocks, np.pad(rows, (0, size - pairs)),
                                         np.pad(columns, (0, size - pairs), constant_values=zero_block),
                                         directions, weighted)))
    for rows, sums in calls:  # dispatched above, so that the device runs while this adds
        sums = np.asarray(sums, np.float64)[: len(rows)]
        starts = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])  # rows are sorted
        result[rows[starts]] += np.add.reduceat(sums, starts, axis=0)
    return result.reshape(-1, result.shape[-1])[:count]


def brute_force_irradiance(
    image,
    normals,
    *,
    format: str,
    progress: Optional[Callable[[int, int], None]] = None,
    chunk: Optional[int] = None,
    settings: Optional[BruteForceSettings] = None,
):
    """E(n) = Σ_pixels L_p max(n · ω_p, 0) Ω_p: eq 1 over the full map, no truncation.

    The method the paper replaces, as the reference for accuracy and speed. Exact to float
    rounding: block pairs wholly above or below the horizon are summed in closed form, the
    others term by term as blocked float32 matrix products (:class:`BruteForceSettings`;
    speed against numpy's einsum of the same integral: ``benchmarks/bench_render.py``).

    Parameters
    ----------
    image : (H, W, C) float
        The environment map.
    normals : (..., 3) float
        Normals in the world frame, unit (a zero normal gives 0; E scales with the length).
    format : str, keyword-only
    progress : callable, keyword-only, optional
        Called as ``progress(done, total)`` (numbers of normals) after each step.
    chunk : int, keyword-only, optional
        Normals per step (rounded up to whole blocks of ``settings.normals_per_block``, or a
        single block of ``chunk`` normals when it is smaller); by default about
        ``settings.entries_per_step`` normals × map pixels.
    settings : BruteForceSettings, keyword-only, optional
        Block sizes (speed only).

    Returns
    -------
    (..., C) float
        Irradiance, dtype of ``image``. Differentiable in ``image`` and ``normals`` (under
        ``grad`` or ``jit`` every block pair is summed term by term).
    """
    settings = BruteForceSettings() if settings is None else settings
    if not isinstance(settings, BruteForceSettings):
        raise InvlightError(f"settings must be a BruteForceSettings; got {type(settings).__name__}")
    image = _check_image(image)
    shape = map_shape(image.shape, name="image")
    format = check_format(format)
    normals = jnp.asarray(normals)
    check_last_axis("normals", normals.shape, 3)
    if chunk is not None and (isinstance(chunk, bool) or int(chunk) != chunk or chunk < 1):
        raise InvlightError(f"chunk must be a positive integer; got {chunk!r}")
    pixels_per_block = settings.pixels_per_block
    tables = _brute_tables(shape, format, image.dtype.name, pixels_per_block)
    indices, directions, omega = tables[:3]
    channels = image.shape[-1]
    batch_shape = normals.shape[:-1]
    normals = normals.reshape(-1, 3).astype(image.dtype)
    total = normals.shape[0]
    block = min(settings.normals_per_block, max(total, 1))
    if chunk is not None:
        block = min(block, int(chunk))
        step = -(-int(chunk) // block) * block
    else:
        step = _default_step(indices.shape[0], block, settings)
    concrete = _is_concrete(image) and _is_concrete(normals)
    flat = image.reshape(-1, channels)
    padding = ((0, omega.shape[0] - indices.shape[0]), (0, 0))
    if concrete:
        radiance = np.pad(np.asarray(flat)[indices], padding)  # (B·p, C) in block order
        weighted = radiance * omega[:, None].astype(radiance.dtype)
        # Σ_p ω_p Ω_p L_p per pixel block, for the wholly lit pairs: (B, 3, C) float64
        unit = np.asarray(directions[:-1]).astype(np.float64)  # (B, 3, p)
        moments = np.einsum("bkp,bpc->bkc", unit, (radiance.astype(np.float64) * omega[:, None]).reshape(
            -1, pixels_per_block, channels))
        weighted = jnp.asarray(np.concatenate([weighted, np.zeros((pixels_per_block, channels), weighted.dtype)])
                               .reshape(-1, pixels_per_block, channels))
        host = np.asarray(normals)
        order = _spatial_order(host, block)
        host = host[order]
        result = np.zeros((total, channels), np.float64)
    else:
        weighted = jnp.pad(flat[indices], padding) * jnp.asarray(omega, image.dtype)[:, None]
        weighted = weighted.reshape(-1, pixels_per_block, channels)  # (B, p, C)
        pieces = []
    for start in range(0, total, step):
        count = min(step, total - start)
        # whole blocks; a short last step is rounded up to a power of two of blocks, so that
        # its shape (one compilation each) recurs across calls
        blocks = min(1 << (-(-count // block) - 1).bit_length(), step // block)
        if concrete:
            result[order[start : start + count]] = _culled_step(
                host[start : start + count], block, blocks, tables, weighted, moments,
                max(1, settings.entries_per_call // (block * pixels_per_block)))
        else:
            part = _padded_blocks(normals[start : start + count], block, blocks)
            pieces.append(_brute_blocks(part, directions[:-1], weighted).reshape(-1, channels)[:count])
        if progress is not None:
            progress(start + count, total)
    if concrete:
        result = jnp.asarray(result.astype(image.dtype))
    elif pieces:
        result = jnp.concatenate(pieces, axis=0)
    else:
        result = jnp.zeros((0, channels), image.dtype)
    result = result.reshape(batch_shape + (channels,))
    if concrete and not bool(jnp.all(jnp.isfinite(result))):
        _raise_non_finite(image, "image", "the brute-force irradiance")
        raise InvlightError("normals contain NaN or Inf values")
    return result


def brute_force_irradiance_map(
    image,
    *,
    format: str,
    shape,
    out_format: Optional[str] = None,
    progress: Optional[Callable[[int, int], None]] = None,
    chunk: Optional[int] = None,
    settings: Optional[BruteForceSettings] = None,
):
    """The brute-force irradiance (eq 1) at every pixel direction of an output map.

    Parameters
    ----------
    image : (H, W, C) float
    format : str, keyword-only
        Format of ``image``.
    shape : (H', W') tuple of int, keyword-only
        Size of the output map.
    out_format : str, keyword-only, optional
        Format of the output map (default: ``format``).
    progress, chunk, settings : see :func:`brute_force_irradiance`.

    Returns
    -------
    (H', W', C) float
        0 outside the output map.
    """
    out_format = check_format(format if out_format is None else out_format, name="out_format")
    shape = map_shape(shape)
    normals = pixel_directions(shape, out_format)  # (0, 0, 0) outside the map: E = 0 there
    return brute_force_irradiance(
        image, normals, format=format, progress=progress, chunk=chunk, settings=settings
    )


# --- error analysis -----------------------------------------------------------------------------


@dataclass(frozen=True)
class IrradianceError:
    """Accuracy of the order-L irradiance against the brute-force integral (eq 1).

    For an output lat-long grid of directions n with solid angles Ω(n), reference E(n) and
    order-L irradiance E_L(n), per channel c:

    - ``average[i]``: Σ_n Ω(n) |E_L − E| / E over directions and channels / (C · Σ_n Ω(n)),
      the solid-angle-weighted mean relative error;
    - ``maximum[i]``: max over directions and channels of |E_L − E| / E;
    - ``energy[i]``: √(Σ Ω (E_L − E)² / Σ Ω E²), the relative L2 error;
    - ``per_channel[i]``: the average per channel;
    - ``average_of_peak[i]``: Σ_n Ω(n) |E_L − E| / Σ_n Ω(n) / max_n E, averaged over channels,
      and ``maximum_of_peak[i]``: max over n and c of |E_L − E| / max_n E: the errors as
      fractions of the peak irradiance, the measure of the paper's claims (average about 1 %,
      maximum under 5 % on real maps; at most 3/32 ≈ 9.4 % for a directional source).

    Directions where the reference is ≤ 10⁻⁶ of its maximum (unlit) are left out of the
    relative errors; ``excluded`` counts them.
    """

    orders: tuple[int, ...]
    average: np.ndarray
    maximum: np.ndarray
    energy: np.ndarray
    per_channel: np.ndarray
    average_of_peak: np.ndarray
    maximum_of_peak: np.ndarray
    shape: tuple[int, int]
    excluded: int = 0
    reference: np.ndarray = field(default=None, repr=False, compare=False)

    def as_dict(self) -> dict:
        """Plain JSON-able numbers, one entry per order."""
        return {
            int(order): {
                "average": float(self.average[i]),
                "maximum": float(self.maximum[i]),
                "energy": float(self.energy[i]),
                "average_of_peak": float(self.average_of_peak[i]),
                "maximum_of_peak": float(self.maximum_of_peak[i]),
            }
            for i, order in enumerate(self.orders)
        }


def irradiance_error(
    image,
    *,
    format: str,
    orders=(0, 1, 2, 3, 4),
    shape=(32, 64),
    progress: Optional[Callable[[int, int], None]] = None,
) -> IrradianceError:
    """Average and maximum relative error of the order-L irradiance against brute force.

    Parameters
    ----------
    image : (H, W, C) float
        Environment map (with positive irradiance everywhere, as real maps have).
    format : str, keyword-only
    orders : sequence of int, keyword-only
        SH orders L to evaluate (the paper's model is L = 2).
    shape : (H', W') tuple of int, keyword-only
        The lat-long grid of output normals.
    progress : callable, optional
        Passed to :func:`brute_force_irradiance`.

    Returns
    -------
    IrradianceError
        Definitions in :class:`IrradianceError`.
    """
    image = _check_image(image)
    shape = map_shape(shape)
    orders = tuple(_check_order(order) for order in orders)
    if not orders:
        raise InvlightError("orders must name at least one SH order")
    reference = np.asarray(
        brute_force_irradiance_map(
            image, format=format, shape=shape, out_format="latlong", progress=progress
        ),
        np.float64,
    )
    omega = solid_angles(shape, "latlong")[..., None] * np.ones(reference.shape[-1])
    lit = reference > 1e-6 * np.max(reference)
    normals = pixel_directions(shape, "latlong")
    average, maximum, energy, per_channel, average_peak, maximum_peak = [], [], [], [], [], []
    peak = np.max(reference, axis=(0, 1))
    safe_peak = np.where(peak > 0, peak, 1.0)
    for order in orders:
        coeffs = np.asarray(prefilter(image, format=format, order=order), np.float64)
        with jax.enable_x64(True):
            approx = np.asarray(irradiance(coeffs, normals))
        difference = approx - reference
        relative = np.where(lit, np.abs(difference) / np.where(lit, reference, 1.0), 0.0)
        weight = omega * lit
        average.append(float(np.sum(weight * relative) / np.sum(weight)))
        maximum.append(float(np.max(relative)))
        energy.append(float(np.sqrt(np.sum(omega * difference**2) / np.sum(omega * reference**2))))
        per_channel.append(np.sum(weight * relative, axis=(0, 1)) / np.sum(weight, axis=(0, 1)))
        absolute = np.abs(difference)
        mean_absolute = np.sum(omega * absolute, axis=(0, 1)) / np.sum(omega, axis=(0, 1))
        average_peak.append(float(np.mean(mean_absolute / safe_peak)))
        maximum_peak.append(float(np.max(np.max(absolute, axis=(0, 1)) / safe_peak)))
    return IrradianceError(
        orders=orders,
        average=np.array(average),
        maximum=np.array(maximum),
        energy=np.array(energy),
        per_channel=np.array(per_channel),
        average_of_peak=np.array(average_peak),
        maximum_of_peak=np.array(maximum_peak),
        shape=shape,
        excluded=int(np.sum(~lit)),
        reference=reference,
    )


# --- windowing ----------------------------------------------------------------------------------

_WINDOWS = ("hanning", "lanczos")


def _window_values(window: str, width: float, order: int) -> np.ndarray:
    l = np.arange(order + 1, dtype=np.float64)
    ratio = l / width
    if window == "hanning":
        values = 0.5 * (1.0 + np.cos(np.pi * ratio))
    else:
        values = np.sinc(ratio)  # sin(π l/w) / (π l/w)
    return np.where(ratio < 1.0, values, 0.0)


def _delta_response_minimum(factors: np.ndarray) -> float:
    """min over γ of Σ_l w_l Â_l (2l+1)/(4π) P_l(cos γ): the irradiance of a unit delta light."""
    order = factors.shape[0] - 1
    kernel = clamped_cosine_coefficients(order)
    series = factors * kernel * (2 * np.arange(order + 1) + 1) / (4 * np.pi)
    x = np.cos(np.linspace(0.0, np.pi, 4097))
    return float(np.min(np.polynomial.legendre.legval(x, series)))


@lru_cache(maxsize=None)
def _widest_non_negative(window: str, order: int) -> float:
    """The largest width (to 1e-6) whose windowed delta response is ≥ 0 everywhere."""
    if _delta_response_minimum(_window_values(window, 1e9, order)) >= 0:
        return math.inf
    low, high = 1e-3, float(order + 1)
    while _delta_response_minimum(_window_values(window, high, order)) >= 0:
        high *= 2.0
    # scan down from `high` for the first feasible width, then refine the boundary
    candidates = np.linspace(high, low, 2000)
    feasible = [w for w in candidates if _delta_response_minimum(_window_values(window, w, order)) >= -1e-12]
    low = feasible[0]
    high = candidates[max(0, int(np.searchsorted(-candidates, -low)) - 1)]
    for _ in range(60):
        middle = 0.5 * (low + high)
        if _delta_response_minimum(_window_values(window, middle, order)) >= -1e-12:
            low = middle
        else:
            high = middle
    return low


def widest_non_negative_width(order: int, *, window: str = "hanning") -> float:
    """The width :func:`window_factors` uses by default: the largest (to 1e-6) whose windowed
    delta-light irradiance Σ_l w_l Â_l (2l+1)/(4π) P_l(cos γ) is ≥ 0 for every γ.

    Parameters
    ----------
    order : int
        Highest degree L.
    window : {"hanning", "lanczos"}, keyword-only

    Returns
    -------
    float
        ``inf`` when the unwindowed series is already non-negative (no windowing needed).
    """
    order = _check_order(order)
    if window not in _WINDOWS:
        raise InvlightError(f"window must be one of {', '.join(_WINDOWS)}; got {window!r}")
    return _widest_non_negative(window, order)


def window_factors(order: int, *, window: str = "hanning", width: Optional[float] = None):
    """The per-band factors w_0 … w_L of a window (Sloan 2008, "Stupid SH Tricks", §windowing).

    Hanning: w_l = (1 + cos(π l / width)) / 2; Lanczos σ factors: w_l = sinc(l / width) =
    sin(π l / width) / (π l / width); both 0 for l ≥ width. With ``width=None`` the widest
    window whose delta-light irradiance Σ_l w_l Â_l (2l+1)/(4π) P_l(cos γ) is non-negative for
    all γ: then every non-negative environment map (a positive sum of deltas) gets a
    non-negative windowed irradiance.

    Parameters
    ----------
    order : int
        Highest degree L.
    window : {"hanning", "lanczos"}, keyword-only
    width : float, keyword-only, optional
        The band at which the window reaches 0 (``inf``: no windowing).

    Returns
    -------
    (order + 1,) float64
    """
    order = _check_order(order)
    if window not in _WINDOWS:
        raise InvlightError(f"window must be one of {', '.join(_WINDOWS)}; got {window!r}")
    if width is None:
        width = _widest_non_negative(window, order)
    elif not (width > 0):
        raise InvlightError(f"width must be positive; got {width!r}")
    if math.isinf(width):
        return np.ones(order + 1)
    return _window_values(window, float(width), order)


def window_coefficients(coeffs, *, window: str = "hanning", width: Optional[float] = None):
    """Coefficients with each band l scaled by a window factor w_l (deringing; off by default).

    Cited from P.-P. Sloan, "Stupid Spherical Harmonics (SH) Tricks", GDC 2008 (windowing
    section): Hanning or Lanczos-σ factors. ``width=None`` picks the widest window that keeps
    the irradiance of any non-negative map non-negative (see :func:`window_factors`); it
    trades sharpness for the absence of negative lobes around very bright sources.

    Parameters
    ----------
    coeffs : ((L+1)², C) float
    window : {"hanning", "lanczos"}, keyword-only
    width : float, keyword-only, optional

    Returns
    -------
    ((L+1)², C) float
    """
    coeffs, order = check_coefficients(coeffs)
    factors = window_factors(order, window=window, width=width)
    per_coefficient = np.repeat(factors, [2 * l + 1 for l in range(order + 1)])
    return coeffs * jnp.asarray(per_coefficient, coeffs.dtype)[:, None]
