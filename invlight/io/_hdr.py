"""Radiance RGBE ``.hdr`` files: header parsed here, pixels decoded and encoded by OpenCV."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np

from invlight.color import check_image
from invlight.errors import InvlightError, describe_shape
from invlight.io._files import Decoded, atomic_write
from invlight.io._limits import check_image_size
from invlight.io._raster import quiet_opencv

__all__ = ["RGBE_DECODES", "read_hdr", "rgbe_header", "write_hdr"]

RGBE_DECODES = ("radiance", "opencv")
"""How RGBE mantissas are decoded (see :func:`invlight.io.read_image`)."""

_RESOLUTION = re.compile(rb"^([-+])([XY]) (\d{1,12}) ([-+])([XY]) (\d{1,12})$")


def rgbe_header(path: Path) -> dict:
    """The header of a Radiance file as a dict (``height`` and ``width`` from its size line)."""
    with open(path, "rb") as stream:
        head = stream.read(65536)
    lines = head.split(b"\n")
    header: dict[str, Any] = {"comments": []}
    index = 1  # line 0 is the "#?RADIANCE" magic
    header["program"] = lines[0][2:].decode("latin-1")
    while index < len(lines) - 1 and lines[index].strip():
        line = lines[index].decode("latin-1")
        if line.startswith("#"):
            header["comments"].append(line[1:].strip())
        elif "=" in line:
            key, value = line.split("=", 1)
            header[key.strip()] = value.strip()
        index += 1
    if index >= len(lines) - 1:
        raise InvlightError(f"{path}: Radiance header has no end (no blank line before the size)")
    resolution = lines[index + 1].strip()
    match = _RESOLUTION.match(resolution)
    if not match:
        raise InvlightError(
            f"{path}: Radiance image size line must look like '-Y H +X W'; got {resolution[:40]!r}"
        )
    header["resolution"] = resolution.decode("latin-1")
    if match.group(1) + match.group(2) != b"-Y" or match.group(4) + match.group(5) != b"+X":
        raise InvlightError(
            f"{path}: Radiance orientation {header['resolution']!r} is not supported "
            "(only '-Y H +X W', rows from the top)"
        )
    header["height"], header["width"] = int(match.group(3)), int(match.group(6))
    pixel_format = header.get("FORMAT", "32-bit_rle_rgbe")
    if pixel_format != "32-bit_rle_rgbe":
        raise InvlightError(
            f"{path}: Radiance FORMAT={pixel_format} is not supported (only 32-bit_rle_rgbe)"
        )
    return header


def read_hdr(path: Path, *, rgbe: str) -> Decoded:
    """Decode a Radiance file: float32 RGB (``rgbe``: one of :data:`RGBE_DECODES`) and its header."""
    header = rgbe_header(path)
    check_image_size(path, (header["width"], header["height"]), channels=3, what="Radiance image")
    with quiet_opencv() as cv2:
        try:
            bgr = cv2.imread(str(path), cv2.IMREAD_ANYDEPTH | cv2.IMREAD_COLOR)
        except cv2.error as error:
            reason = str(error).strip().splitlines()[-1][:200]
            raise InvlightError(f"{path}: OpenCV could not decode the Radiance pixels ({reason})") from None
    if bgr is None:
        raise InvlightError(
            f"{path}: OpenCV could not decode the Radiance pixels (corrupt or truncated file)"
        )
    if bgr.dtype != np.float32:
        # Never accept an 8-bit decode of an HDR file.
        raise InvlightError(f"{path}: Radiance file decoded to {bgr.dtype}, expected float32")
    if bgr.shape != (header["height"], header["width"], 3):
        raise InvlightError(
            f"{path}: decoded shape {describe_shape(bgr.shape)} does not match the header "
            f"size {header['resolution']!r}"
        )
    pixels = np.ascontiguousarray(bgr[..., ::-1])
    if rgbe == "radiance":
        pixels = _rgbe_centre(pixels)
    header["rgbe_decode"] = rgbe
    return Decoded(pixels, ("R", "G", "B"), header, ("R", "G", "B"))


def _rgbe_centre(pixels: np.ndarray) -> np.ndarray:
    """m·2^(e−136) → (m + ½)·2^(e−136) for every non-zero pixel (normalised RGBE).

    The brightest channel is m_max·2^(e−136) with 128 ≤ m_max ≤ 255, so frexp gives
    e − 136 = exponent − 8; the sum needs 9 significant bits, exact in float32.
    """
    brightest = pixels.max(axis=-1, keepdims=True)
    _, exponent = np.frexp(brightest)
    half_step = np.ldexp(np.float32(0.5), exponent - 8).astype(np.float32)
    return np.where(brightest > 0, pixels + half_step, pixels).astype(np.float32)


def write_hdr(path, image, *, rle: bool = True) -> Path:
    """Write a Radiance RGBE ``.hdr`` file with OpenCV, atomically.

    Parameters
    ----------
    path : str or Path
    image : (H, W, 3) float
        Finite, non-negative (RGBE cannot store negative values). RGBE keeps 8 bits of the
        brightest channel: relative error up to 2^−8 of it (OpenCV truncates).
    rle : bool, keyword-only
        Run-length encoded scanlines (default) or flat pixels.
    """
    path = Path(path)
    array = check_image(image, counts=(3,))
    if float(array.min()) < 0:
        raise InvlightError(f"{path}: RGBE cannot store negative values; image minimum {float(array.min()):g}")
    with quiet_opencv() as cv2:
        compression = cv2.IMWRITE_HDR_COMPRESSION_RLE if rle else cv2.IMWRITE_HDR_COMPRESSION_NONE
        ok, encoded = cv2.imencode(
            ".hdr", np.ascontiguousarray(array[..., ::-1]), [cv2.IMWRITE_HDR_COMPRESSION, compression]
        )
    if not ok:
        raise InvlightError(f"{path}: OpenCV could not encode the image as Radiance .hdr")
    return atomic_write(path, encoded.tobytes())

