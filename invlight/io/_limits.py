"""Size limits every reader checks against a file's header before it decodes anything.

A header can claim any size: a 100-byte PNG may say it is 300000 × 300000 pixels, and a decoder
that believes it allocates hundreds of gigabytes (or, in OpenCV, fails with an assertion).
Every reader of invlight reads the header first (PIL's lazy open for PNG/JPEG/TIFF, the
resolution line of a Radiance file, the PFM header, the EXR header's data windows, the ``.npy``
header) and checks the claimed size here:

- ``INVLIGHT_MAX_IMAGE_PIXELS`` (default :data:`MAX_IMAGE_PIXELS` = 2^28 = 16384 × 16384): the
  width × height of one image (of one map of a normal-map stack);
- ``INVLIGHT_MAX_ARRAY_BYTES`` (default :data:`MAX_ARRAY_BYTES` = 2^32, 4 GiB): the bytes of
  the array a reader builds (float32 pixels times channels; a ``.npy``'s data).

Both are read from the environment at each call, so a user with bigger files (and the memory
for them) raises them without touching the code.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from invlight.errors import InvlightError, describe_shape

__all__ = ["MAX_IMAGE_PIXELS", "MAX_ARRAY_BYTES", "size_limits", "check_image_size",
           "check_array_size", "npy_header", "check_npy_file"]

MAX_IMAGE_PIXELS = 2**28
"""Default largest width × height of one image a reader accepts (16384 × 16384)."""
MAX_ARRAY_BYTES = 2**32
"""Default largest array (in bytes) a reader builds: 4 GiB."""

_ENVIRONMENT = {"pixels": "INVLIGHT_MAX_IMAGE_PIXELS", "bytes": "INVLIGHT_MAX_ARRAY_BYTES"}


def _limit(kind: str, default: int) -> int:
    name = _ENVIRONMENT[kind]
    text = os.environ.get(name, "").strip()
    if not text:
        return default
    try:
        value = int(text)
    except ValueError:
        raise InvlightError(f"{name} must be a positive integer; got {text!r}") from None
    if value < 1:
        raise InvlightError(f"{name} must be a positive integer; got {text!r}")
    return value


def size_limits() -> tuple[int, int]:
    """The limits in force: (largest width × height, largest array in bytes).

    Returns
    -------
    (max_pixels, max_bytes) : tuple of int
        From ``INVLIGHT_MAX_IMAGE_PIXELS`` and ``INVLIGHT_MAX_ARRAY_BYTES`` when set, else
        :data:`MAX_IMAGE_PIXELS` and :data:`MAX_ARRAY_BYTES`.
    """
    return _limit("pixels", MAX_IMAGE_PIXELS), _limit("bytes", MAX_ARRAY_BYTES)


def check_image_size(path, size, *, channels: int = 3, value_bytes: int = 4,
                     what: str = "image") -> None:
    """Raise :class:`InvlightError` unless a header's claimed size is within the limits.

    Parameters
    ----------
    path : str or Path
        The file, for the message.
    size : (width, height) of int
        The size the header claims.
    channels : int, keyword-only
        Values per pixel of the array the reader will build.
    value_bytes : int, keyword-only
        Bytes per value of that array (4 for float32).
    what : str, keyword-only
        What the file holds, for the message.
    """
    max_pixels, max_bytes = size_limits()
    width, height = (int(value) for value in size)
    if width < 1 or height < 1:
        raise InvlightError(f"{path}: the header claims a {width} × {height} {what}; width and "
                            f"height must be at least 1")
    pixels = width * height
    size = pixels * max(int(channels), 1) * int(value_bytes)
    if pixels > max_pixels or size > max_bytes:
        raise InvlightError(
            f"{path}: the header claims a {width} × {height} {what} ({_count(pixels)} pixels, "
            f"{_bytes(size)} decoded); the limit is {_count(max_pixels)} pixels and "
            f"{_bytes(max_bytes)} (set INVLIGHT_MAX_IMAGE_PIXELS / INVLIGHT_MAX_ARRAY_BYTES "
            "to read larger files)")


def check_array_size(path, shape, *, itemsize: int, what: str = "array") -> None:
    """Raise :class:`InvlightError` if an array of ``shape`` would exceed the byte limit.

    Parameters
    ----------
    path : str or Path
        The file, for the message.
    shape : tuple of int
        The shape a header claims.
    itemsize : int, keyword-only
        Bytes per element.
    what : str, keyword-only
        What the file holds, for the message.
    """
    _, max_bytes = size_limits()
    size = math.prod(int(s) for s in shape) * int(itemsize)
    if size > max_bytes:
        raise InvlightError(f"{path}: the header claims a {describe_shape(shape)} {what} "
                            f"({_bytes(size)}); the limit is {_bytes(max_bytes)} (set "
                            "INVLIGHT_MAX_ARRAY_BYTES to read larger files)")


def npy_header(path, stream) -> tuple[tuple, np.dtype]:
    """Read and check a ``.npy`` header from ``stream``; (shape, dtype), the data next.

    The claimed data must fit the byte limit and, for a file on disk, the file's length, so
    that ``np.load`` never allocates for data the file does not hold.

    Parameters
    ----------
    path : str or Path
        The file (or archive member), for the message.
    stream : binary file
        Positioned at the start of the ``.npy`` data; left after its header.

    Returns
    -------
    shape : tuple of int
    dtype : numpy.dtype
    """
    fmt = np.lib.format
    try:
        version = fmt.read_magic(stream)
        if version == (1, 0):
            shape, _, dtype = fmt.read_array_header_1_0(stream)
        elif version in ((2, 0), (3, 0)):
            shape, _, dtype = fmt.read_array_header_2_0(stream)
        else:
            raise ValueError(f"unsupported .npy version {version}")
    except Exception as error:  # numpy raises ValueError, EOFError, SyntaxError, ...
        message = str(error).strip().splitlines()[0][:200] if str(error).strip() else type(error).__name__
        raise InvlightError(f"{path}: not a readable .npy file ({message})") from None
    if dtype.hasobject:
        raise InvlightError(f"{path}: .npy holds Python objects (dtype {dtype}); only numbers "
                            "are read (no pickles)")
    check_array_size(path, shape, itemsize=dtype.itemsize)
    return tuple(int(s) for s in shape), dtype


def check_npy_file(path) -> tuple[tuple, np.dtype]:
    """:func:`npy_header` of a ``.npy`` file, and its length checked against the header.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    shape : tuple of int
    dtype : numpy.dtype

    Raises
    ------
    InvlightError
        Not a ``.npy``, objects (pickles), a claim beyond the byte limit, or a file shorter
        than its header claims.
    """
    path = Path(path)
    with open(path, "rb") as stream:
        shape, dtype = npy_header(path, stream)
        offset = stream.tell()
    needed = math.prod(shape) * dtype.itemsize
    actual = path.stat().st_size - offset
    if actual < needed:
        raise InvlightError(f"{path}: truncated .npy file: a {describe_shape(shape)} {dtype} "
                            f"array needs {needed} bytes after the header, the file has {actual}")
    return shape, dtype


def _count(value: int) -> str:
    return f"{value:,}".replace(",", " ")


def _bytes(value: int) -> str:
    for unit, size in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if value >= size:
            scaled = value / size
            return f"{scaled:.0f} {unit}" if scaled >= 100 else f"{scaled:.3g} {unit}"
    return f"{value} bytes"
