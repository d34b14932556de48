"""Colour maths on linear image arrays: the sRGB transfer function and tone mapping.

Pure numpy, no files: the image readers and writers (:mod:`invlight.io`), the sensor model and
the mesh colours all use these. The sRGB transfer function is the exact piecewise one of
IEC 61966-2-1; tone mapping turns linear HDR values into 8-bit sRGB codes for display.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from invlight.errors import InvlightError, describe_shape

__all__ = [
    "srgb_to_linear",
    "linear_to_srgb",
    "srgb_decode_table",
    "check_image",
    "tonemap",
    "TONEMAP_METHODS",
]

TONEMAP_METHODS = ("reinhard", "clip", "filmic")
"""The tone-mapping curves of :func:`tonemap`."""


def srgb_to_linear(x):
    """Linear value of sRGB-encoded values: x/12.92 below 0.04045, ((x+0.055)/1.055)^2.4 above.

    Parameters
    ----------
    x : (...) float
        Encoded values, nominally in [0, 1] (values outside are mapped by the same formula,
        odd-symmetrically below zero).

    Returns
    -------
    (...) float
        Same dtype as ``x`` for float input (float64 for integer input).
    """
    x = np.asarray(x)
    if not np.issubdtype(x.dtype, np.floating):
        x = x.astype(np.float64)
    magnitude = np.abs(x)
    linear = np.where(
        magnitude <= 0.04045, magnitude / 12.92, ((magnitude + 0.055) / 1.055) ** 2.4
    )
    return (np.sign(x) * linear).astype(x.dtype)


def linear_to_srgb(x):
    """sRGB encoding of linear values: 12.92 x below 0.0031308, 1.055 x^(1/2.4) − 0.055 above.

    Parameters
    ----------
    x : (...) float
        Linear values (odd-symmetric below zero, unbounded above).

    Returns
    -------
    (...) float
        Same dtype as ``x`` for float input (float64 for integer input).
    """
    x = np.asarray(x)
    if not np.issubdtype(x.dtype, np.floating):
        x = x.astype(np.float64)
    magnitude = np.abs(x)
    encoded = np.where(
        magnitude <= 0.0031308, magnitude * 12.92, 1.055 * magnitude ** (1.0 / 2.4) - 0.055
    )
    return (np.sign(x) * encoded).astype(x.dtype)


@lru_cache(maxsize=None)
def srgb_decode_table(bit_depth: int) -> np.ndarray:
    """The linear value of every ``bit_depth``-bit sRGB code: (2^bit_depth,) float32, read-only.

    Exact in float64, rounded once to float32; ``table[codes]`` decodes an integer image.
    """
    codes = np.arange(2**bit_depth, dtype=np.float64) / (2**bit_depth - 1)
    table = srgb_to_linear(codes).astype(np.float32)
    table.flags.writeable = False
    return table


def check_image(image, *, name: str = "image", counts=(1, 3, 4)) -> np.ndarray:
    """``image`` as a finite float32 (H, W, C) array with C in ``counts``; else raise.

    Parameters
    ----------
    image : (H, W) or (H, W, C) numbers
        A 2-D array is one channel.
    name : str, keyword-only
        What to call it in error messages.
    counts : tuple of int, keyword-only
        Allowed channel counts.

    Returns
    -------
    (H, W, C) float32
        ``image`` itself when it already is float32 and 3-D (no copy).

    Raises
    ------
    InvlightError
        Not numbers, another shape, an empty axis, NaN or Inf values.
    """
    array = np.asarray(image)
    if array.dtype.kind not in "fiub":
        raise InvlightError(f"{name} must be numbers; got dtype {array.dtype}")
    array = array.astype(np.float32) if array.dtype != np.float32 else array
    if array.ndim == 2:
        array = array[..., None]
    if array.ndim != 3 or array.shape[-1] not in counts or 0 in array.shape:
        allowed = ", ".join(str(c) for c in counts)
        raise InvlightError(
            f"{name} must have shape (H, W) or (H, W, C) with C in {{{allowed}}}; got "
            f"{describe_shape(np.shape(image))}"
        )
    if not np.all(np.isfinite(array)):
        raise InvlightError(
            f"{name} contains {int((~np.isfinite(array)).sum())} NaN or Inf values; invlight "
            "never writes non-finite pixels"
        )
    return array


def tonemap(image, *, exposure: float = 0.0, method: str = "reinhard") -> np.ndarray:
    """Map linear HDR values to 8-bit sRGB codes for display.

    v = 2^exposure · x per channel, then ``"clip"``: min(v, 1); ``"reinhard"``: v / (1 + v)
    (Reinhard et al. 2002, eq 3, per channel); ``"filmic"``: Narkowicz's 2015 fit of the ACES
    RRT+ODT curve, v(2.51v + 0.03) / (v(2.43v + 0.59) + 0.14), clipped to [0, 1]; then sRGB
    encoding and rounding. Negative values become 0. Alpha (C = 2 or 4) passes linearly.

    Parameters
    ----------
    image : (H, W) or (H, W, C) float
        Linear values, C in {1, 3, 4}; finite.
    exposure : float, keyword-only
        In stops.
    method : {"reinhard", "clip", "filmic"}, keyword-only

    Returns
    -------
    (H, W, C) uint8
    """
    if method not in TONEMAP_METHODS:
        raise InvlightError(f"method must be one of {', '.join(TONEMAP_METHODS)}; got {method!r}")
    if not math.isfinite(exposure):
        raise InvlightError(f"exposure must be finite; got {exposure!r}")
    array = check_image(image).astype(np.float64)
    colour_count = 1 if array.shape[-1] == 1 else 3
    value = np.maximum(array[..., :colour_count] * 2.0**exposure, 0.0)
    if method == "clip":
        mapped = np.minimum(value, 1.0)
    elif method == "reinhard":
        mapped = value / (1.0 + value)
    else:
        mapped = np.clip(value * (2.51 * value + 0.03) / (value * (2.43 * value + 0.59) + 0.14), 0, 1)
    out = array.copy()
    out[..., :colour_count] = linear_to_srgb(mapped)
    out[..., colour_count:] = np.clip(out[..., colour_count:], 0, 1)
    return np.rint(out * 255).astype(np.uint8)
