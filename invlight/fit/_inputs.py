"""The fit's inputs: shapes and albedo layouts, the one used-pixel rule, and the data checks.

A pixel is *used* by a fit when its normal is valid (finite and not zero,
:func:`invlight.irradiance.valid_normals`), or, for a shadow-aware fit, its transfer vector is
(:func:`valid_transfer`: the (L + 1)² entries that enter the model of order-L light, 9 by
default, finite and not all zero; with both given, both must be), it is inside the mask and it is not saturated:
:func:`used_pixels`, the one place that rule is written (the jitted fit, :func:`check_fit_inputs`
and the command line's residual image call it; the summed solver evaluates the same
:func:`invlight.irradiance.valid_normals` inside its pass over the pixels, on
:func:`selectable_pixels`). With a ``clip_level`` the fit's second solve also drops the pixels
the model predicts near the clip (:func:`below_clip`).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from invlight.errors import InvlightError, check_clip_level, check_ridge, describe_shape
from invlight.irradiance import valid_normals
from invlight.fit._vocabulary import AMBIENT_MODELS, EXPOSURES, METHODS, MODELS, ROBUST_LOSSES


def to_jax(array):
    """A JAX array of ``array``: numpy arrays through ``jax.device_put``, which on the CPU
    aliases them instead of copying when their data are 64-byte aligned (jnp.asarray always
    copies). numpy's own large arrays start 16 bytes into a page, so they are copied: on a
    10⁶-pixel fit, 12 MB per input, about the time numpy takes to read it
    (benchmarks/bench_fit_floor.py, its Python side)."""
    if isinstance(array, np.ndarray) and not array.dtype == object:
        return jax.device_put(array)
    return jnp.asarray(array)


def is_traced(*arrays) -> bool:
    return any(isinstance(a, jax.core.Tracer) for a in arrays)


def check_image_values(images):
    """``images`` as fit_lighting takes them: floats, a 2-D (H, W) grey image as (H, W, 1).

    Integer arrays are codes of an 8/16-bit file, not linear values: fitted as they are they
    give lighting 255 (or 65535) times too bright and, in sRGB, bent. They are refused with
    the way to decode them. Only the dtype and the shape are looked at (no pass over the data).
    """
    if not hasattr(images, "dtype"):
        images = np.asarray(images)
    if jnp.issubdtype(images.dtype, jnp.integer) or jnp.issubdtype(images.dtype, jnp.bool_):
        top = f" (0-{np.iinfo(images.dtype).max})" if jnp.issubdtype(images.dtype, jnp.integer) else ""
        raise InvlightError(
            f"images: got integer codes ({images.dtype}{top}), but a fit needs linear values; read "
            "files with invlight.io.read_image (it decodes sRGB and 16-bit codes), or decode "
            "arrays yourself: invlight.color.srgb_to_linear(codes / 255.0) for 8-bit sRGB, "
            "codes / 65535.0 for linear 16-bit"
        )
    if images.ndim == 2:
        return images[..., None]
    return images


def input_layout(images, normals, mask, saturated, albedo, transfer=None, light_order: int = 2):
    """Shapes: (N, H, W, C) images, normals (or transfer vectors) shared or per image; static
    checks, no data. ``per_image_normals`` says whether the design (from ``transfer`` when
    given, else from ``normals``) is per image. ``light_order`` L > 2 needs ``transfer`` with
    K ≥ (L + 1)² entries."""
    light_order = check_light_order(light_order)
    if light_order > 2 and transfer is None:
        raise InvlightError(
            f"model=SH({light_order}) needs transfer vectors (visibility=..., of order >= {light_order}): "
            "without cast shadows the irradiance of light above order 2 is Â_l L_lm Y_lm(n) with "
            "Â_l = 0 for odd l and tiny for even l, so normals alone cannot determine it"
        )
    image_shape = tuple(np.shape(images))
    if normals is None and transfer is None:
        raise InvlightError("normals are needed (or transfer vectors, transfer=, for a shadow-aware fit)")
    if len(image_shape) not in (3, 4):
        raise InvlightError(
            f"images must have shape (H, W) (one grey image), (H, W, C) or (N, H, W, C); got "
            f"{describe_shape(image_shape)}"
        )
    if len(image_shape) == 3:
        image_shape = (1,) + image_shape
    count, height, width, channels = image_shape
    if channels < 1:
        raise InvlightError(f"images must have at least one channel; got {describe_shape(image_shape)}")
    per_image_normals = None
    for name, value in (("normals", normals), ("transfer", transfer)):
        if value is None:
            continue
        shape = tuple(np.shape(value))
        if name == "normals":
            good, what = len(shape) in (3, 4) and shape[-1] == 3, "(H, W, 3) or (N, H, W, 3)"
        else:
            good, what = len(shape) in (3, 4) and shape[-1] >= 9, "(H, W, K) or (N, H, W, K) with K >= 9"
        if not good:
            raise InvlightError(f"{name} must have shape {what}; got {describe_shape(shape)}")
        needed = (light_order + 1) ** 2
        if name == "transfer" and shape[-1] < needed:
            raise InvlightError(
                f"transfer {describe_shape(shape)} is of order {math.isqrt(shape[-1]) - 1} "
                f"({shape[-1]} entries), but model=SH({light_order}) needs transfer of order >= "
                f"{light_order} ((L + 1)^2 = {needed} entries): compute it with "
                f"invlight.transfer.pixel_transfer(..., order={light_order})"
            )
        if shape[-3:-1] != (height, width):
            grey_stack = np.ndim(images) == 3 and shape[-3:-1] == tuple(np.shape(images))[1:3]
            raise InvlightError(
                f"{name} {describe_shape(shape)} do not match the images' size (H, W) = {(height, width)}"
                + ("; if the images are a stack of N grey (H, W) images, give them a channel "
                   "axis: images[..., None]" if grey_stack else "")
            )
        if len(shape) == 4 and shape[0] != count:
            raise InvlightError(
                f"{name} {describe_shape(shape)} hold {shape[0]} maps for {count} images; "
                f"give one (H, W, {shape[-1] if name == 'normals' else 'K'}) map for all images or one per image"
            )
        per_image_normals = len(shape) == 4  # the transfer's layout wins: it makes the design
    for name, value in (("mask", mask), ("saturated", saturated)):
        if value is None:
            continue
        shape = tuple(np.shape(value))
        if shape not in ((height, width), (count, height, width)):
            raise InvlightError(
                f"{name} must have shape (H, W) = {(height, width)} or (N, H, W) = "
                f"{(count, height, width)}; got {describe_shape(shape)}"
            )
    albedo_shape = tuple(np.shape(albedo))
    allowed = {
        (): (1, 1, 1),
        (channels,): (1, 1, channels),
        (height, width): (1, height * width, 1),
        (height, width, channels): (1, height * width, channels),
        (height, width, 1): (1, height * width, 1),
        (count, height, width): (count, height * width, 1),
        (count, height, width, channels): (count, height * width, channels),
        (count, height, width, 1): (count, height * width, 1),
    }
    if albedo_shape not in allowed:
        raise InvlightError(
            f"albedo must be a scalar, ({channels},), a map (H, W[, C]) = {(height, width)} or "
            f"per image (N, H, W[, C]) = {(count, height, width)}; got {describe_shape(albedo_shape)}"
        )
    return count, height, width, channels, per_image_normals, allowed[albedo_shape]


def valid_normals_numpy(normals) -> np.ndarray:
    """:func:`invlight.irradiance.valid_normals` on the host: finite and not zero, (...) bool."""
    normals = np.asarray(normals)
    # (einsum: numpy's fast path for reductions over a last axis of 3; a non-finite component
    # makes the sum non-finite.)
    with np.errstate(all="ignore"):
        wide = normals.astype(np.float64, copy=False) if normals.dtype == np.float16 else normals
        finite = np.isfinite(np.einsum("...i->...", wide))
        return finite & (np.einsum("...i,...i->...", normals, normals) > 0)


def check_light_order(light_order) -> int:
    """``light_order`` as an int >= 2, or an error naming what arrived."""
    if isinstance(light_order, bool) or not isinstance(light_order, (int, np.integer)) or light_order < 2:
        raise InvlightError(f"model=SH({light_order!r}): the fit's light order must be an integer >= 2 (the 9 "
                            f"order-2 coefficients at least); got {light_order!r}")
    return int(light_order)


def valid_transfer(transfer, light_order: int = 2):
    """Transfer rows a fit can use: the first (L + 1)² entries (those a fit of order-L light
    reads, 9 by default) finite and not all zero. transfer (..., K) → (...) bool; numpy in,
    numpy out, JAX in, JAX out."""
    xp = jnp if isinstance(transfer, (jax.Array, jax.core.Tracer)) else np
    entering = transfer[..., : (light_order + 1) ** 2]
    with np.errstate(all="ignore"):
        return xp.all(xp.isfinite(entering), axis=-1) & xp.any(entering != 0, axis=-1)


def used_pixels(normals, *, mask=None, saturated=None, count=None, valid=None, transfer=None,
                light_order: int = 2):
    """The pixels a fit uses: a valid normal (or transfer vector), inside the mask, not saturated.

    Numpy inputs give a numpy array (no JAX dispatch), JAX arrays or tracers a JAX array.

    Parameters
    ----------
    normals : (H, W, 3) or (N, H, W, 3) float, or None
        Zero or non-finite normals are background, never used. None with ``transfer``.
    transfer : (H, W, K) or (N, H, W, K) float, keyword-only, optional
        Transfer vectors of a shadow-aware fit: a row is used only when :func:`valid_transfer`
        (its first (L + 1)² entries finite, not all zero) and, if ``normals`` are given too,
        the normal is valid.
    mask, saturated : (H, W) or (N, H, W) bool, keyword-only, optional
        Pixels to use (True), and saturated pixels (excluded).
    count : int, keyword-only, optional
        The number N of images, when the normals (and mask) are shared by all of them.
    valid : (H, W) or (N, H, W) bool, keyword-only, optional
        The normals' validity when already computed (then ``normals`` is not read).
    light_order : int, keyword-only
        The order L of the fitted light (2, or more with ``transfer``).

    Returns
    -------
    (N, H, W) bool
        (H, W) for a single (H, W, 3) map without ``count`` and per-image mask or saturation.
    """
    arrays = (normals, mask, saturated, valid, transfer)
    traced = any(isinstance(a, (jax.Array, jax.core.Tracer)) for a in arrays if a is not None)
    xp = jnp if traced else np
    if valid is None and normals is not None:
        valid = valid_normals(normals) if traced else valid_normals_numpy(normals)
    if transfer is not None:
        rows = valid_transfer(transfer if traced else np.asarray(transfer), light_order)
        if valid is None:
            valid = rows
        else:
            both = np.broadcast_shapes(tuple(valid.shape), tuple(rows.shape))
            valid = xp.broadcast_to(valid, both) & xp.broadcast_to(rows, both)
    shape = tuple(valid.shape)
    for extra in (mask, saturated):
        if extra is not None and np.ndim(extra) > len(shape):
            shape = tuple(np.shape(extra))
    if count is not None:
        shape = (count,) + shape[-2:]
    used = xp.broadcast_to(valid, shape)
    if mask is not None:
        used = used & xp.broadcast_to(xp.asarray(mask).astype(bool), shape)
    if saturated is not None:
        used = used & ~xp.broadcast_to(xp.asarray(saturated).astype(bool), shape)
    return used


def selectable_pixels(mask, saturated, shape, flat: bool = False):
    """The used-pixel rule without the normals: inside the mask and not saturated, (N, H, W)
    bool (``shape``; with ``flat``, (N, H·W) for masks (H, W) or (N, H, W)), or None when
    neither is given (every pixel). The summed solver takes this and evaluates the normals'
    validity inside its pass over the pixels (:func:`invlight.fit._design.valid_unit_components`),
    so that the full rule of :func:`used_pixels` is not a pass of its own."""
    used = None
    for extra, keep in ((mask, True), (saturated, False)):
        if extra is None:
            continue
        extra = jnp.asarray(extra).astype(bool)
        extra = extra.reshape(extra.shape[:-2] + (-1,)) if flat else extra
        extra = jnp.broadcast_to(extra if keep else ~extra, shape)
        used = extra if used is None else used & extra
    return used


def check_fit_inputs(images, normals, *, mask=None, saturated=None, albedo=1.0, per_image=False,
                     transfer=None, light_order: int = 2):
    """Check the data of a fit (not only shapes), raising :class:`InvlightError` on bad input.

    Checks that some pixel has a valid normal (in the mask), that some of them are not
    saturated, that the used pixels' values and albedos are finite, and that each fit has at
    least as many pixels as coefficients per channel (9 for order-2 light). :func:`fit_lighting` calls this on concrete inputs when the fit failed (or
    first, with ``throw=True``); call it yourself before fitting under ``jax.jit``, where data
    cannot be inspected.

    Parameters
    ----------
    images : (H, W, C) or (N, H, W, C) float
    normals : (H, W, 3) or (N, H, W, 3) float, or None (with ``transfer``)
    mask, saturated : (H, W) or (N, H, W) bool, optional
    albedo : float, (C,) or a map, optional
    per_image : bool
        Check that each image on its own has enough pixels.
    transfer : (H, W, K) or (N, H, W, K) float, optional
        Transfer vectors of a shadow-aware fit (:func:`valid_transfer` rows are used).
    light_order : int, optional
        The order L of the fitted light ((L + 1)² coefficients per channel; > 2 with ``transfer``).
    """
    input_layout(images, normals, mask, saturated, albedo, transfer, light_order)
    light_order = int(light_order)
    size = (light_order + 1) ** 2
    images = np.asarray(images)
    if images.ndim == 3:
        images = images[None]
    count = images.shape[0]
    valid = None
    if normals is not None:
        normals = np.asarray(normals)
        valid = valid_normals_numpy(normals)
        if not np.any(valid):
            raise InvlightError(
                f"normals: no pixel has a valid normal (all {valid.size} are zero or not finite)"
            )
    if transfer is not None:
        rows = valid_transfer(np.asarray(transfer), light_order)
        if not np.any(rows):
            raise InvlightError(
                f"transfer: no pixel has a usable transfer vector (all {rows.size} rows are zero or "
                f"not finite in their first {size} entries)"
            )
        valid = used_pixels(None, valid=valid, transfer=transfer, light_order=light_order) if valid is not None else rows
        if not np.any(valid):
            raise InvlightError("transfer: no pixel has both a valid normal and a usable transfer vector")
    what = "a valid normal" if transfer is None else "a usable transfer vector"
    used = used_pixels(None, mask=mask, count=count, valid=valid)
    if not np.any(used):
        raise InvlightError(
            f"mask: no pixel with {what} is inside the mask ({int(np.sum(valid))} such pixels)"
        )
    candidates = int(np.sum(used))
    if saturated is not None:
        used = used_pixels(None, mask=mask, saturated=saturated, count=count, valid=valid)
        if not np.any(used):
            raise InvlightError(
                f"images: all {candidates} pixels with {what} are saturated; nothing to fit "
                "(lower the exposure, or raise the clip level)"
            )
    with np.errstate(all="ignore"):
        total = np.sum(np.einsum("...c->...", images), where=used)  # fast path: one sum
    bad = used & ~np.isfinite(images).all(axis=-1) if not np.isfinite(total) else None
    if bad is not None and np.any(bad):
        image_index, row, column = (int(i[0]) for i in np.nonzero(bad))
        raise InvlightError(
            f"images: {int(np.sum(bad))} used pixels are NaN or Inf (first: image {image_index}, "
            f"row {row}, column {column}); mask them out or fix the input"
        )
    albedo_array = np.asarray(albedo)
    if albedo_array.ndim >= 2:
        _, height, width, channels, _, layout = input_layout(images, normals, mask, saturated, albedo, transfer,
                                                             light_order)
        per_pixel = np.broadcast_to(albedo_array.reshape(layout), (count, height * width, layout[2]))
        bad_albedo = used.reshape(count, -1) & ~np.all(np.isfinite(per_pixel), axis=-1)
        if np.any(bad_albedo):
            raise InvlightError(f"albedo: {int(np.sum(bad_albedo))} used pixels have a NaN or Inf albedo")
    elif not np.all(np.isfinite(albedo_array)):
        raise InvlightError(f"albedo must be finite; got {albedo_array.tolist()}")
    per_fit = used.reshape(count, -1).sum(axis=1) if per_image else np.array([used.sum()])
    if np.any(per_fit < size):
        which = int(np.argmin(per_fit))
        where = f"image {which}" if per_image else "the images"
        raise InvlightError(
            f"{where}: only {int(per_fit[which])} usable pixels; fitting {size} coefficients per channel "
            f"needs at least {size} ({what}, in the mask, not saturated)"
        )


def below_clip(prediction, rms, config):
    """1 where every channel's fitted value (N, M, C) is more than 3 RMS residuals below the clip."""
    threshold = config.clip_level - 3.0 * rms  # (C,)
    return jnp.all(prediction < threshold, axis=-1).astype(prediction.dtype)


def check_options(*, robust, method, nonnegative, ridge, robust_scale, clip_level, model):
    """The scalar options of ``fit_lighting``, checked: (robust_scale as float or None, ridge,
    clip_level), or an :class:`InvlightError` naming the option, what it takes and what came."""
    if robust not in ROBUST_LOSSES:
        raise InvlightError(f"robust must be one of {', '.join(ROBUST_LOSSES)}; got {robust!r}")
    if method not in METHODS:
        raise InvlightError(f"method must be one of {', '.join(METHODS)}; got {method!r}")
    if method == "normal-equations" and (robust != "none" or nonnegative):
        raise InvlightError(
            "method='normal-equations' solves the linear problem only; robust losses and "
            "nonnegative=True need method='auto' or 'levenberg-marquardt'"
        )
    if robust_scale is not None:
        robust_scale = float(robust_scale)
        if not (math.isfinite(robust_scale) and robust_scale > 0):
            raise InvlightError(f"robust_scale must be a positive number; got {robust_scale}")
    if model not in MODELS:
        raise InvlightError(f"model must be one of {', '.join(MODELS)}; got {model!r}")
    return robust_scale, check_ridge(ridge), check_clip_level(clip_level)


def check_exposure(exposure, *, model: str, per_image: bool, nonnegative: bool, method: str,
                   light_order: int = 2) -> None:
    """The ``exposure`` option and the options it does not combine with (clear errors)."""
    if exposure not in EXPOSURES:
        raise InvlightError(f"exposure must be one of {', '.join(EXPOSURES)}; got {exposure!r}")
    if exposure == "shared":
        return
    if model != "sh":
        raise InvlightError("exposure='per-image' is not supported with model=Directional(...) (SH model only)")
    if per_image:
        raise InvlightError(
            "exposure='per-image' fits one gain per image of a joint fit; with per_image=True each "
            "image is fitted alone and its gain is the lighting's scale: use one or the other"
        )
    if nonnegative:
        raise InvlightError("exposure='per-image' is not supported with priors=NonNegative()")
    if method != "auto":
        raise InvlightError(f"exposure='per-image' has its own solver; it is not supported with Solver(method={method!r})")
    if light_order != 2:
        raise InvlightError(f"exposure='per-image' fits order-2 light (9 coefficients); it is not supported with "
                            f"model=SH({light_order})")


def check_exposure_inputs(images, normals, mask, saturated, albedo, transfer) -> None:
    """An image without a used pixel has no gain to fit: name it (concrete inputs)."""
    count = 1 if np.ndim(images) == 3 else np.shape(images)[0]
    used = used_pixels(normals, mask=mask, saturated=saturated, count=count, transfer=transfer)
    used = np.asarray(used).reshape(count, -1).sum(axis=1)
    empty = np.flatnonzero(used == 0)
    if empty.size:
        which = f"images {', '.join(map(str, empty))} have" if empty.size > 1 else f"image {empty[0]} has"
        raise InvlightError(
            f"{which} no usable pixel (valid normal, in the mask, not saturated): exposure='per-image' "
            "cannot fit a gain there; leave such images out"
        )


def check_light_options(lights, ambient, starts) -> None:
    """The directional model's ``lights``, ``ambient`` and ``starts`` (plain and shadowed fits)."""
    if isinstance(lights, bool) or not isinstance(lights, (int, np.integer)) or int(lights) < 1:
        raise InvlightError(f"lights must be a positive integer (the number of distant lights); got {lights!r}")
    if ambient not in AMBIENT_MODELS:
        raise InvlightError(f"ambient must be one of {', '.join(AMBIENT_MODELS)}; got {ambient!r}")
    if isinstance(starts, bool) or not isinstance(starts, (int, np.integer)) or int(starts) < 1:
        raise InvlightError(f"starts must be a positive integer; got {starts!r}")


def albedo_mask(images, normals, mask, saturated, albedo, transfer=None, light_order: int = 2):
    """``mask`` with the pixels whose known albedo map is 0 in every channel left out: pixel =
    0 · E says nothing about the lighting, and ``invlight.photos.estimate_albedo`` writes 0 where it has no
    estimate (docs/conventions.md). Unchanged (the same object) for a scalar or per-channel
    albedo, a traced one, or a map without such a pixel.

    Returns
    -------
    (H, W) or (N, H, W) bool, or ``mask`` itself
    """
    if isinstance(albedo, (int, float, str)) or is_traced(albedo, mask) or np.ndim(albedo) < 2:
        return mask
    array = np.asarray(albedo)
    if not np.any(array == 0):
        return mask
    count, height, width, _, _, layout = input_layout(images, normals, mask, saturated, albedo, transfer, light_order)
    known = np.any(array.reshape(layout) != 0, axis=-1).reshape(layout[0], height, width)
    known = known[0] if layout[0] == 1 else known
    return known if mask is None else np.logical_and(np.asarray(mask) != 0, known)
