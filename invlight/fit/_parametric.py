"""``fit_lighting(model="directional")``'s entry: the model's option checks, the silhouette's
erosion (``erode``, :func:`eroded_mask`), and the dispatch to the plain solve
(:mod:`invlight.fit._directional`) or to the one with cast shadows (:mod:`invlight.fit._visibility`).
"""

from __future__ import annotations

import dataclasses
import functools
from functools import partial

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from invlight.errors import InvlightError
from invlight.fit._result import FitResult, FitStatus
from invlight.fit._directional import solve_directional
from invlight.fit._directional_config import DirectionalConfig, directional_inputs
from invlight.fit._inputs import check_fit_inputs, check_light_options, input_layout, is_traced, to_jax, used_pixels
from invlight.fit._options import Selection
from invlight.fit.programs import cached_call, compiler_options
from invlight.fit._visibility import fit_shadowed_directional
from invlight.fit._vocabulary import PIXEL_BUCKETS, START_PIXELS
from invlight.lights import Directional


def eroded_mask(normals, mask=None, *, erode: int):
    """The used region (a valid normal, inside ``mask``) less the pixels within ``erode`` pixels of
    its border: a binary erosion by a disk of radius ``erode`` (scikit-image).

    Parameters
    ----------
    normals : (H, W, 3) or (N, H, W, 3) float
        Normal maps; zero or non-finite normals are background.
    mask : (H, W) or (N, H, W) bool, optional
    erode : int
        Radius in pixels (≥ 0; 0 returns the region itself).

    Returns
    -------
    (H, W) or (N, H, W) bool
        The eroded region, one per normal map or mask (the larger batch). Pixels beyond the
        image's edge count as inside the region (an object cut by the crop keeps its cut edge).
    """
    from skimage.morphology import disk, erosion  # the morphology of masks: scikit-image's

    normals = np.asarray(normals)
    region = np.all(np.isfinite(normals), axis=-1) & np.any(np.where(np.isfinite(normals), normals, 0) != 0, axis=-1)
    if mask is not None:
        region = region & np.asarray(mask).astype(bool)
    if erode == 0:
        return region
    footprint = disk(int(erode))
    flat = region.reshape((-1,) + region.shape[-2:])
    eroded = np.stack([erosion(item, footprint) for item in flat])
    return eroded.reshape(region.shape)


def fit_directional(images, normals, *, mask=None, albedo=1.0, albedo_known=True, saturated=None, robust="none",
                    robust_scale=None, per_image=False, lights=1, ambient="constant", starts=5, max_steps=256,
                    rtol=None, atol=None, throw=False, erode=0, shadow_ratio=None,
                    shadow_lit_cosine=Selection().shadow_lit_cosine, start_pixels=START_PIXELS,
                    image_group=8, pixel_buckets=PIXEL_BUCKETS) -> FitResult:
    """``fit_lighting(..., model="directional")``: see :func:`invlight.fit.fit_lighting`.

    The option checks common to both models are :func:`fit_lighting`'s; these are the model's.
    ``shadow_lit_cosine`` is ``Selection.shadow_lit_cosine``, ``start_pixels``
    ``FitThresholds.start_pixels``, ``pixel_buckets`` ``FitThresholds.pixel_buckets``.
    """
    if isinstance(erode, bool) or not isinstance(erode, (int, np.integer)) or int(erode) < 0:
        raise InvlightError(f"erode must be a non-negative integer (pixels taken off the silhouette); got {erode!r}")
    if shadow_ratio is not None and (isinstance(shadow_ratio, bool) or not isinstance(shadow_ratio, (int, float, np.floating))
                                     or not 0.0 < float(shadow_ratio) < 1.0):
        raise InvlightError(f"shadow_ratio must be a number between 0 and 1 (lit pixels darker than this fraction of "
                            f"the model are cast shadows), or None; got {shadow_ratio!r}")
    check_light_options(lights, ambient, starts)
    if normals is None:
        raise InvlightError("model=Directional(...) needs normals (its cast shadows come through a callable visibility=; transfer vectors are the SH model's)")
    count, height, width, channels, per_image_normals, albedo_layout = input_layout(
        images, normals, mask, saturated, albedo
    )
    if erode:
        if is_traced(normals, mask):
            raise InvlightError("Selection(erode=...) needs concrete normals and mask (the erosion runs before the fit, with "
                                "scikit-image); erode the mask outside jit and pass it as mask=")
        mask = eroded_mask(normals, mask, erode=int(erode))
        if not np.any(mask):
            raise InvlightError(f"Selection(erode={int(erode)}): no pixel of the normal map (in the mask) is more than "
                                f"{int(erode)} pixels from the silhouette; use a smaller erode")
    inputs = dict(images=images, normals=normals, mask=mask, saturated=saturated, albedo=albedo)
    concrete = not is_traced(*inputs.values())
    if concrete and throw:
        check_fit_inputs(**inputs, per_image=per_image)
    images, normals, albedo, config = directional_inputs(
        images, normals, albedo, rtol=rtol, atol=atol, lights=lights, ambient=ambient, robust=robust,
        robust_scale=robust_scale, per_image=per_image, per_image_normals=per_image_normals,
        albedo_layout=albedo_layout, max_steps=max_steps, starts=starts, shadow_ratio=shadow_ratio,
        shadow_lit_cosine=shadow_lit_cosine, start_pixels=start_pixels, batch=image_group)
    mask = None if mask is None else to_jax(mask).astype(bool)
    saturated = None if saturated is None else to_jax(saturated).astype(bool)
    if jax.config.jax_enable_x64 and images.dtype != jnp.float64:
        # With x64 on, optimistix's Levenberg–Marquardt keeps its step size in float64 and so
        # promotes the damping rows of float32 parameters, which lineax then refuses ("vector and
        # operator structures do not match"): the model is solved in float64 (as numpy would).
        images, normals, albedo = (leaf.astype(jnp.float64) for leaf in (images, normals, albedo))
    count = 1 if images.ndim == 3 else images.shape[0]
    pixels = height * width * (1 if per_image else count)
    bucket = pixel_bucket(pixels, pixel_buckets)
    program_config = solve_config(config, bucket_floor(bucket, pixel_buckets), bucket)
    decode = partial(decode_fit, model=Directional(program_config.lights, program_config.ambient),
                     robust=program_config.robust)
    arguments = None
    if concrete and not per_image and pixel_buckets > 0:
        # The used rows alone (used_rows; None when there are none).
        arguments = used_rows(directional_rows(images, normals, mask, saturated, albedo, config, pixels), pixels,
                              program_config, pixel_buckets)
    if arguments is not None:
        # Its lowered program kept on disk within the command line's cache (invlight.fit.programs).
        result = cached_call("fit_used_rows", fit_used_rows_jit, jitted_used_rows(), program_config, arguments,
                             encode_fit, decode)
    else:
        rows = directional_rows(images, normals, mask, saturated, albedo, config, bucket)
        arguments = (*rows, jnp.asarray(pixels, jnp.int32))
        if concrete:
            result = cached_call("fit_directional", fit_directional_jit, jitted_directional(), program_config,
                                 arguments, encode_fit, decode)
        else:
            result = jitted_directional(top_level=False)(*arguments, program_config)
    if concrete and not np.all(np.asarray(result.success)):
        check_fit_inputs(**inputs, per_image=per_image)
        if throw:
            raise InvlightError(f"directional fit failed: {result.message if not per_image else 'see result.message'}")
    if concrete:
        jax.block_until_ready(result)
    if not albedo_known:
        result = dataclasses.replace(result, scale_ambiguous=True)
    if erode:
        result = dataclasses.replace(result, erode=int(erode))
    return result


def fit_directional_model(images, normals, *, visibility, erode, sh_options: bool, max_steps, shadow_ratio=None,
                          shadow_lit_cosine=Selection().shadow_lit_cosine, start_pixels=START_PIXELS,
                          image_group=8, pixel_buckets=PIXEL_BUCKETS, shadow_loop=None, **options):
    """``fit_lighting(model="directional")`` after its shared checks: the SH model's options
    refused (``sh_options``: any of them given), then the fit with cast shadows
    (:func:`fit_shadowed_directional`, ``visibility`` given; ``shadow_loop``, a dict of its
    ``shadow_iterations``, ``shadow_band``, ``shadow_band_directions`` or None for their
    defaults) or without (:func:`fit_directional`, ``erode``, ``shadow_ratio``,
    ``shadow_lit_cosine`` and ``start_pixels`` apply)."""
    if sh_options:
        raise InvlightError(
            "model='directional' does not take transfer, ridge, nonnegative, clip_level, method or "
            "light_order (options of the SH model; its cast shadows come through visibility=)"
        )
    if int(max_steps) < 1:
        raise InvlightError(f"max_steps must be >= 1; got {max_steps}")
    if visibility is not None:
        if shadow_ratio is not None:
            raise InvlightError("Selection(shadow_ratio=...) (cast shadows guessed from dark pixels) and visibility (cast shadows "
                                "ray cast) are two ways to the same pixels: give one")
        return fit_shadowed_directional(images, normals, visibility, max_steps=max_steps, **(shadow_loop or {}),
                                        **options)
    return fit_directional(images, normals, max_steps=max_steps, erode=erode, shadow_ratio=shadow_ratio,
                           shadow_lit_cosine=shadow_lit_cosine, start_pixels=start_pixels, image_group=image_group,
                           pixel_buckets=pixel_buckets,
                           **options)


def pixel_bucket(pixels: int, steps: int = PIXEL_BUCKETS) -> int:
    """The row count of the compiled program for ``pixels`` rows: the smallest m·2^e ≥ ``pixels``
    with ``steps`` ≤ m < 2 ``steps`` (``steps`` sizes per doubling; ``FitThresholds.pixel_buckets``),
    ``pixels`` itself for ``steps`` 0 or below 2 ``steps`` rows."""
    pixels, steps = int(pixels), int(steps)
    if steps < 1 or pixels <= 2 * steps:
        return pixels
    exponent = (pixels - 1).bit_length() - steps.bit_length()  # 2^e · steps ≤ pixels - 1 < 2^e · 2 steps
    while steps << exponent > pixels - 1:
        exponent -= 1
    unit = 1 << exponent
    return -(-pixels // unit) * unit


def bucket_floor(bucket: int, steps: int = PIXEL_BUCKETS) -> int:
    """The smallest pixel count whose :func:`pixel_bucket` is ``bucket`` (a bisection)."""
    low, high = 1, bucket
    while low < high:
        middle = (low + high) // 2
        if pixel_bucket(middle, steps) >= bucket:
            high = middle
        else:
            low = middle + 1
    return low


def subsample_size(low: int, high: int, start_pixels: int) -> int:
    """The most rows ⌈P / s⌉, s = max(1, ⌊P / ``start_pixels``⌋), of the start search's
    subsample over the pixel counts P in [``low``, ``high``] (a bucket's): the static row count of
    its gather (``invlight.fit._directional.subsample_rows``). Within one stride s the rows grow
    with P, so each stride's largest P in the range is a candidate."""
    most = 0
    for stride in range(max(1, low // start_pixels), max(1, high // start_pixels) + 1):
        largest = min(high, (stride + 1) * start_pixels - 1) if stride > 1 else min(high, 2 * start_pixels - 1)
        if largest >= low:
            most = max(most, -(-largest // stride))
    return most


def solve_config(config: DirectionalConfig, low: int, high: int) -> DirectionalConfig:
    """``config`` less what does not change the solve's program, so that it is not in the compiled
    program's cache key (the albedo's layout, which the rows carry; the image group of a joint
    fit; the lit cosine without ``shadow_ratio``), with the start search's subsample size for the
    pixel counts [``low``, ``high``] of the bucket (:func:`subsample_size`)."""
    return dataclasses.replace(
        config, albedo_layout=(), batch=config.batch if config.per_image else 1,
        start_rows=subsample_size(low, high, config.start_pixels),
        shadow_lit_cosine=(config.shadow_lit_cosine if config.shadow_ratio is not None
                           else Selection().shadow_lit_cosine))


@partial(jax.jit, static_argnames=("config", "bucket"))
def directional_rows(images, normals, mask, saturated, albedo, config: DirectionalConfig, bucket: int):
    """The solve's rows, padded to ``bucket`` rows (:func:`pixel_bucket`) with rows of weight 0:
    values (G, B, C) (0 where unused), weights (G, B) 0/1, unit normals (B, 3) or (G, B, 3) (0 where
    unused), albedo (1 or G, B, C); G the images of a ``per_image`` fit, 1 for a joint fit (every
    image's pixels stacked). A small program per input shape; the solve's is per bucket."""
    if images.ndim == 3:
        images = images[None]
    count, height, width, channels = images.shape
    pixels = height * width
    weights = used_pixels(normals, mask=mask, saturated=saturated, count=count).reshape(count, pixels)
    values = images.reshape(count, pixels, channels)
    values = jnp.where(weights[..., None], values, 0.0)
    weights = weights.astype(images.dtype)
    normals = normals.reshape(normals.shape[:-3] + (pixels, 3))
    length = jnp.linalg.norm(jnp.where(jnp.isfinite(normals), normals, 0.0), axis=-1, keepdims=True)
    normals = normals / jnp.maximum(length, 1e-30)
    normals = jnp.where(jnp.isfinite(normals), normals, 0.0)
    albedo = jnp.broadcast_to(albedo.reshape(config.albedo_layout), config.albedo_layout)
    albedo = jnp.broadcast_to(albedo, (albedo.shape[0], pixels, channels))
    if not config.per_image:
        # One joint problem over all images: their pixels stacked.
        normals = jnp.broadcast_to(normals, (count, pixels, 3)).reshape(count * pixels, 3)
        albedo = jnp.broadcast_to(albedo, (count, pixels, channels)).reshape(1, count * pixels, channels)
        values, weights = values.reshape(1, count * pixels, channels), weights.reshape(1, count * pixels)
    extra = bucket - values.shape[1]

    def pad(array, axis):
        widths = [(0, 0)] * array.ndim
        widths[axis] = (0, extra)
        return jnp.pad(array, widths)

    return pad(values, 1), pad(weights, 1), pad(normals, normals.ndim - 2), pad(albedo, 1)


def per_image_fits(values, weights, normals, albedo, config: DirectionalConfig, pixels=None) -> FitResult:
    """One :func:`solve_directional` per image, ``config.batch`` images vectorised at a time.

    values (N, P, C), weights (N, P), normals (N, P, 3) or (P, 3), albedo (N, P, C) or (1, P, C)
    → a FitResult with a leading axis N. The images are independent problems: ``jax.lax.map``
    loops over groups of ``batch`` (one compiled body, vmapped over the group's images). A
    single vmap over all N held every image's Levenberg–Marquardt state at once (2.7 GB for 96
    real photos: docs/design/fit.md), and a vmapped ``while_loop`` steps every image until the
    slowest one stops (and a vmapped ``cond`` runs both branches), so one hard photo made all of
    them pay its steps; a group bounds both. N is padded to a multiple of the group with copies of
    the last image (their fits are dropped), so there is one compiled shape, not a second one for
    the remainder. ``pixels``: :func:`solve_directional`'s (a bucket's pixel rows).
    """
    count = values.shape[0]
    batch = max(1, min(config.batch, count))
    padded = -(-count // batch) * batch

    def pad(array):
        if padded == count:
            return array
        return jnp.concatenate([array, jnp.repeat(array[-1:], padded - count, axis=0)])

    mapped = {"values": pad(values), "weights": pad(weights)}
    if config.per_image_normals:
        mapped["normals"] = pad(normals)
    if albedo.shape[0] > 1:
        mapped["albedo"] = pad(albedo)

    def one(item):
        return solve_directional(item["values"], item["weights"], item.get("normals", normals),
                                 item.get("albedo", albedo[0]), config, pixels=pixels)

    # The groups by hand, not jax.lax.map(batch_size=): its reshape of the outputs infers a -1
    # axis, which fails on the zero-size ambient of ambient="none".
    groups = padded // batch
    grouped = jax.tree_util.tree_map(lambda leaf: leaf.reshape((groups, batch) + leaf.shape[1:]), mapped)
    result = jax.lax.map(jax.vmap(one), grouped)
    return jax.tree_util.tree_map(lambda leaf: leaf.reshape((padded,) + leaf.shape[2:])[:count], result)


def fit_directional_jit(values, weights, normals, albedo, pixels, config: DirectionalConfig) -> FitResult:
    """The directional fit of :func:`directional_rows`' rows (the program :func:`jitted_directional`
    compiles); ``pixels`` (traced) the rows of each problem that are pixels (the rest are the
    bucket's padding)."""
    if config.per_image:
        return per_image_fits(values, weights, normals, albedo, config, pixels)
    return solve_directional(values[0], weights[0], normals, albedo[0], config, pixels=pixels)


def used_rows(rows, pixels: int, config: DirectionalConfig, pixel_buckets: int):
    """A joint fit's rows (:func:`directional_rows`, unpadded: ``pixels`` rows) less those of weight
    0 (background, masked, saturated), padded to their own bucket (:func:`pixel_bucket`), and
    the start search's subsample taken from all ``pixels`` rows as :func:`solve_directional`
    takes it (``_directional.subsample_rows``, ``config.start_rows`` rows): the arguments of
    :func:`fit_used_rows_jit`, numpy arrays; None when no row is used.

    The same fit as on all rows (the rows of weight 0 add 0 to every sum and the start search
    sees the same rows) for half the work on a photo whose object covers half the view."""
    values, weights, normals, albedo = (np.asarray(array) for array in rows)
    used = np.flatnonzero(weights[0] > 0)
    if used.size == 0:
        return None
    stride = max(1, pixels // config.start_pixels)
    index = np.arange(config.start_rows) * stride
    inside = index < pixels
    index = np.where(inside, index, 0)
    subsample = (values[0][index], np.where(inside, weights[0][index], 0).astype(weights.dtype), normals[index],
                 albedo[0][index])
    extra = pixel_bucket(used.size, pixel_buckets) - used.size

    def padded(array):
        return np.pad(array[used], [(0, extra)] + [(0, 0)] * (array.ndim - 1))

    return (padded(values[0]), padded(weights[0]), padded(normals), padded(albedo[0])) + subsample


def fit_used_rows_jit(values, weights, normals, albedo, sub_values, sub_weights, sub_normals, sub_albedo,
                      config: DirectionalConfig) -> FitResult:
    """The joint directional fit of :func:`used_rows`' rows: values (B, C), weights (B,),
    normals (B, 3), albedo (B, C) and the start search's subsample (R rows of each)."""
    return solve_directional(values, weights, normals, albedo, config,
                             subsample=(sub_values, sub_weights, sub_normals, sub_albedo))


@functools.cache
def jitted_used_rows():
    """:func:`fit_used_rows_jit` jitted (``config`` static), with ``_programs.compiler_options``."""
    options = compiler_options()
    return jax.jit(fit_used_rows_jit, static_argnames=("config",), compiler_options=options or None)


def encode_fit(result: FitResult) -> dict:
    """A FitResult as what ``jax.export`` serializes (``programs.cached_call``): its array fields
    by name (nested dicts and None kept), the status (an equinox enumeration item) as its integer."""
    fields = {f.name: getattr(result, f.name) for f in dataclasses.fields(result) if not f.metadata.get("static")}
    fields["result"] = fields["result"]._value
    return fields


def decode_fit(fields: dict, **static) -> FitResult:
    """:func:`encode_fit`'s inverse; ``static`` the result's static fields (``model``, ``robust``:
    what the configuration says, not in the program's output)."""
    status = eqx.tree_at(lambda item: item._value, FitStatus.successful, fields["result"])
    return FitResult(**{**fields, "result": status}, **static)


@functools.cache
def jitted_directional(top_level: bool = True):
    """:func:`fit_directional_jit` jitted (``config`` static), with ``programs.compiler_options``
    (known once JAX's backend is: hence made at the first call) where it is compiled on its own
    (``top_level``); inside another trace (``jax.jit``, ``jax.grad`` of ``fit_lighting``) JAX takes
    compiler options only from the outermost program, so there it has none."""
    options = compiler_options() if top_level else {}
    return jax.jit(fit_directional_jit, static_argnames=("config",), compiler_options=options or None)
