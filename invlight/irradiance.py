"""Irradiance from SH lighting coefficients (RH01 eqs 7, 11–13) and Lambertian shading.

E(n) = Σ_{l ≤ L, |m| ≤ l} Â_l L_lm Y_lm(n)  (eq 7), or for L = 2 the quadratic form
E(n) = [n, 1]ᵀ M [n, 1]  (eq 12), one symmetric 4 × 4 M per colour channel.

All functions are pure JAX: jit-able, vmap-able, differentiable in every array argument, and
they broadcast over any leading axes of ``normals``. Coefficients are radiance coefficients
L_lm of shape ((L+1)², C), usually (9, 3) (docs/conventions.md).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from invlight.errors import InvlightError, check_last_axis, describe_shape
from invlight.sh import (
    C1,
    C2,
    C3,
    C4,
    C5,
    check_coefficients,
    clamped_cosine_coefficients,
    sh_basis,
)

__all__ = [
    "irradiance",
    "irradiance_coefficients",
    "irradiance_matrix",
    "irradiance_from_matrix",
    "irradiance_polynomial",
    "shade",
    "valid_normals",
    "check_normal_encoding",
    "albedo_shape",
]


def _as_float(array, dtype=None):
    array = jnp.asarray(array)
    if dtype is not None:
        return array.astype(dtype)
    if not jnp.issubdtype(array.dtype, jnp.floating):
        return array.astype(jnp.result_type(float))
    return array


def _check_normals(normals, name: str = "normals"):
    normals = _as_float(normals)
    check_last_axis(name, normals.shape, 3)
    return normals


def irradiance_coefficients(coeffs):
    """E_lm = Â_l L_lm (eq 6): the SH coefficients of the irradiance.

    Parameters
    ----------
    coeffs : ((L+1)², C) float
        Radiance coefficients L_lm.

    Returns
    -------
    ((L+1)², C) float
    """
    coeffs, order = check_coefficients(coeffs)
    kernel = jnp.asarray(clamped_cosine_coefficients(order, per_coefficient=True), coeffs.dtype)
    return coeffs * kernel[:, None]


def irradiance(coeffs, normals):
    """E(n) = Σ Â_l L_lm Y_lm(n) (eq 7), for coefficients of any order.

    Parameters
    ----------
    coeffs : ((L+1)², C) float
        Radiance coefficients in the frame of ``normals``; (9, 3) for the paper's model.
    normals : (..., 3) float
        Unit normals. Not normalised here: the result is the polynomial of eq 7 (eq 13 for
        L = 2) evaluated at the given vectors; :func:`shade` normalises and masks background.

    Returns
    -------
    (..., C) float
        Irradiance (not divided by π), dtype of the inputs.
    """
    coeffs, order = check_coefficients(coeffs)
    normals = _check_normals(normals)
    dtype = jnp.result_type(coeffs.dtype, normals.dtype)
    coeffs, normals = coeffs.astype(dtype), normals.astype(dtype)
    if order == 2:
        # The 9-term model: the closed polynomial of eq 13 is the cheapest exact evaluation.
        return irradiance_polynomial(coeffs, normals)
    basis = sh_basis(normals, order=order)
    return basis @ irradiance_coefficients(coeffs)


def irradiance_polynomial(coeffs, normals):
    """The closed polynomial of eq 13 for 9 coefficients.

    E(n) = c1 L22 (x² − y²) + c3 L20 z² + c4 L00 − c5 L20
           + 2 c1 (L2−2 xy + L21 xz + L2−1 yz) + 2 c2 (L11 x + L1−1 y + L10 z).

    Parameters
    ----------
    coeffs : (9, C) float
    normals : (..., 3) float

    Returns
    -------
    (..., C) float
    """
    coeffs, order = check_coefficients(coeffs)
    if order != 2:
        raise InvlightError(
            f"coeffs must have shape (9, C) for eq 13; got {describe_shape(coeffs.shape)}"
        )
    normals = _check_normals(normals)
    dtype = jnp.result_type(coeffs.dtype, normals.dtype)
    coeffs, normals = coeffs.astype(dtype), normals.astype(dtype)
    x = normals[..., 0:1]
    y = normals[..., 1:2]
    z = normals[..., 2:3]
    L00, L1m1, L10, L11, L2m2, L2m1, L20, L21, L22 = coeffs
    return (
        C1 * L22 * (x * x - y * y)
        + C3 * L20 * (z * z)
        + (C4 * L00 - C5 * L20)
        + 2.0 * C1 * (L2m2 * (x * y) + L21 * (x * z) + L2m1 * (y * z))
        + 2.0 * C2 * (L11 * x + L1m1 * y + L10 * z)
    )


def irradiance_matrix(coeffs):
    """The symmetric 4 × 4 matrices M of eq 12, one per channel: E(n) = [n, 1]ᵀ M [n, 1].

    Parameters
    ----------
    coeffs : (9, C) float

    Returns
    -------
    (C, 4, 4) float
        Usually (3, 4, 4): R, G, B.
    """
    coeffs, order = check_coefficients(coeffs)
    if order != 2:
        raise InvlightError(
            "coeffs must have shape (9, C) for the quadratic form; "
            f"got {describe_shape(coeffs.shape)}"
        )
    return stack_matrix(jnp, quadratic_form_entries(coeffs))


def quadratic_form_entries(coeffs):
    """The 4 × 4 entries of eq 11 as nested lists of (C,) arrays: plain arithmetic on the rows
    of ``coeffs``, so it serves numpy arrays (files, no JAX dispatch) and JAX arrays alike."""
    L00, L1m1, L10, L11, L2m2, L2m1, L20, L21, L22 = coeffs
    return [
        [C1 * L22, C1 * L2m2, C1 * L21, C2 * L11],
        [C1 * L2m2, -C1 * L22, C1 * L2m1, C2 * L1m1],
        [C1 * L21, C1 * L2m1, C3 * L20, C2 * L10],
        [C2 * L11, C2 * L1m1, C2 * L10, C4 * L00 - C5 * L20],
    ]


def stack_matrix(xp, rows):
    """Stack the nested rows of :func:`quadratic_form_entries` into (C, 4, 4) with ``xp`` (numpy or jnp)."""
    return xp.moveaxis(xp.stack([xp.stack(row, axis=0) for row in rows], axis=0), -1, 0)


def irradiance_from_matrix(matrices, normals):
    """E(n) = [n, 1]ᵀ M [n, 1] (eq 12).

    Parameters
    ----------
    matrices : (C, 4, 4) float
        From :func:`irradiance_matrix`.
    normals : (..., 3) float

    Returns
    -------
    (..., C) float
    """
    matrices = _as_float(matrices)
    if matrices.ndim != 3 or matrices.shape[1:] != (4, 4):
        raise InvlightError(
            f"matrices must have shape (C, 4, 4); got {describe_shape(matrices.shape)}"
        )
    normals = _check_normals(normals)
    dtype = jnp.result_type(matrices.dtype, normals.dtype)
    m = matrices.astype(dtype)
    normals = normals.astype(dtype)
    # h = (x, y, z, 1): Σ_ij h_i M_ij h_j written as elementwise terms over the 10 distinct
    # products (an einsum over a (..., 4) homogeneous array is ~20× slower on CPU).
    x, y, z = normals[..., 0:1], normals[..., 1:2], normals[..., 2:3]
    symmetric = 0.5 * (m + jnp.swapaxes(m, 1, 2))
    entry = lambda i, j: symmetric[:, i, j]  # noqa: E731  (C,), broadcast over the pixels
    return (
        entry(0, 0) * (x * x)
        + entry(1, 1) * (y * y)
        + entry(2, 2) * (z * z)
        + entry(3, 3)
        + 2.0 * (entry(0, 1) * (x * y) + entry(0, 2) * (x * z) + entry(1, 2) * (y * z))
        + 2.0 * (entry(0, 3) * x + entry(1, 3) * y + entry(2, 3) * z)
    )


def valid_normals(normals):
    """Mask of pixels that carry a normal: finite and not zero (docs/conventions.md: background).

    Parameters
    ----------
    normals : (..., 3) float

    Returns
    -------
    (...) bool
    """
    normals = _check_normals(normals)
    # Component by component, not reductions over the last axis: XLA then fuses it into its
    # consumers instead of writing out (..., 3) intermediates (a 10⁶-pixel fit spent 15 ms so).
    x, y, z = normals[..., 0], normals[..., 1], normals[..., 2]
    finite = jnp.isfinite(x) & jnp.isfinite(y) & jnp.isfinite(z)
    return finite & (jnp.where(finite, x * x + y * y + z * z, 0.0) > 0)


#: How many normals :func:`check_normal_encoding` looks at (a regular subsample of larger maps).
ENCODING_SAMPLES = 4096


def check_normal_encoding(normals, *, name: str = "normals") -> None:
    """Refuse normals that are colours: every component ≥ 0 and lengths far from 1.

    A normal map saved as an image stores c = (n + 1)/2 (every channel in [0, 1]); an image
    passed where normals belong looks the same. Real unit normals seen by a camera point both
    left and right, so some component is negative, and their lengths are 1. Such input would
    otherwise reach the fit as a "singular design matrix". Host-side numpy on a regular
    subsample of at most :data:`ENCODING_SAMPLES` normals (cheap on any map).

    Parameters
    ----------
    normals : (..., 3) float
        Zero or non-finite normals (background) are ignored.
    name : str, keyword-only
        How the message names them (a file name, "normals").

    Raises
    ------
    InvlightError
        When the valid normals all have components ≥ 0 and 1% of their lengths lie outside
        [0.95, 1.05]; the message says how to decode them.
    """
    array = np.asarray(normals)
    if array.ndim < 1 or array.shape[-1] != 3 or array.size == 0:
        return
    flat = array.reshape(-1, 3)
    sample = flat[:: max(1, len(flat) // ENCODING_SAMPLES)].astype(np.float64)
    x, y, z = sample.T  # per component: numpy's reductions over a last axis of 3 cost ~10x as much
    sample = sample[np.isfinite(x) & np.isfinite(y) & np.isfinite(z) & ((x != 0) | (y != 0) | (z != 0))]
    if len(sample) < 2 or np.any(sample < 0):
        return
    lengths = np.sqrt(np.sum(sample * sample, axis=1))
    low, high = np.percentile(lengths, [1, 99])
    if 0.95 <= low and high <= 1.05:
        return
    raise InvlightError(
        f"{name}: every normal has all three components >= 0 and their lengths run from "
        f"{low:.3g} to {high:.3g}, not 1: these look like normals stored as colours "
        "c = (n + 1)/2 (a normal-map image), or an image given as the normals; decode them with "
        "n = 2 c - 1 (8-bit codes: c = code / 255 first), set the background to (0, 0, 0) and "
        "give unit vectors, saved as float32 .npy (numpy.save) or .exr (invlight.io.write_exr) "
        "(docs/conventions.md, normal maps)"
    )


def safe_unit_normals(normals):
    """Normalised normals with background replaced by +z, and the valid mask.

    The double ``where`` keeps gradients finite: background entries never reach the square root
    or the division, so their cotangent is exactly zero instead of NaN.
    """
    valid = valid_normals(normals)
    substitute = jnp.zeros_like(normals).at[..., 2].set(1.0)
    safe = jnp.where(valid[..., None], normals, substitute)
    unit = safe / jnp.sqrt(jnp.sum(safe * safe, axis=-1, keepdims=True))
    return unit, valid


def albedo_shape(shape, pixel_shape, channels: int) -> tuple:
    """The shape an albedo array of ``shape`` takes to broadcast against (pixels..., C).

    A constant, a (C,) colour and a colour map (..., C) keep their shape; a grey map of exactly
    the pixel shape gets a trailing axis of 1. Anything else raises :class:`InvlightError`.
    Shared by :func:`shade` and the renderers, so that every albedo means the same everywhere.
    """
    shape, pixel_shape = tuple(shape), tuple(pixel_shape)
    if len(shape) >= 1 and shape == pixel_shape and shape != (channels,):
        shape = shape + (1,)  # a grey map of the pixel shape: (...) -> (..., 1)
    target = pixel_shape + (channels,)
    try:
        broadcast = jnp.broadcast_shapes(target, shape)
    except ValueError:
        broadcast = None
    if broadcast != target:
        raise InvlightError(
            f"albedo must be a scalar, ({channels},), a grey map {describe_shape(pixel_shape)} "
            f"or a colour map {describe_shape(target)}; got {describe_shape(shape)}"
        )
    return shape


def shade(coeffs, normals, *, albedo=1.0):
    """Lambertian pixel values: albedo · E(n) / π (docs/conventions.md), background 0.

    Parameters
    ----------
    coeffs : ((L+1)², C) float
        Radiance coefficients in the frame of ``normals``.
    normals : (..., 3) float
        Normals, normalised here. A normal that is zero or not finite is background: its pixel
        is 0, and so is every gradient through it (no NaN).
    albedo : float, (C,) or (..., C) or (...) float, keyword-only
        A constant, one value per channel, or a map broadcastable against the pixels
        (``(..., C)``, or ``(...)`` for a grey map). Default 1 (white).

    Returns
    -------
    (..., C) float
        A white surface under uniform unit radiance (L00 = 2√π) has value 1.
    """
    coeffs, _ = check_coefficients(coeffs)
    normals = _check_normals(normals)
    channels = coeffs.shape[1]
    pixel_shape = normals.shape[:-1]
    # A Python number stays weakly typed, so it never promotes float32 inputs to float64.
    scalar = isinstance(albedo, (int, float))
    albedo = albedo if scalar else _as_float(albedo)
    if not scalar:
        albedo = albedo.reshape(albedo_shape(albedo.shape, pixel_shape, channels))
    dtypes = (coeffs.dtype, normals.dtype) + (() if scalar else (albedo.dtype,))
    dtype = jnp.result_type(*dtypes)
    unit, valid = safe_unit_normals(normals.astype(dtype))
    albedo = albedo if scalar else albedo.astype(dtype)
    values = albedo * irradiance(coeffs.astype(dtype), unit) / jnp.pi
    return jnp.where(valid[..., None], values, jnp.zeros((), dtype))
