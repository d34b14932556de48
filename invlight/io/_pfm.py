"""PFM files (``PF`` colour, ``Pf`` grey): a 3-line text header and raw float32 rows, bottom-up."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from invlight.color import check_image
from invlight.errors import InvlightError
from invlight.io._files import Decoded, atomic_write
from invlight.io._limits import check_image_size

__all__ = ["read_pfm", "write_pfm"]

# Hand-written: a 3-line text header and raw float32 rows. Pillow cannot open colour PFM and
# imageio returns it as uint8; OpenCV 5 decodes it correctly for scale ±1 but divides the values
# by |scale|, a meaning the format leaves to the application, and gives no reason when it
# fails. Reading it here keeps the checks explicit (exact length, byte order, rows bottom-up);
# the tests use OpenCV as the oracle for scale ±1.

_PFM_HEADER = re.compile(rb"\A(PF|Pf)\s+(\d+)\s+(\d+)\s+([-+]?[0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s")


def read_pfm(path: Path) -> Decoded:
    """Decode a PFM file: float32 pixels, rows top-down, header ``scale`` and ``byte_order``."""
    with open(path, "rb") as stream:
        head = stream.read(256)
    match = _PFM_HEADER.match(head)
    if not match:
        raise InvlightError(
            f"{path}: PFM header must be 'PF' or 'Pf', width, height, scale; got {head[:40]!r}"
        )
    colour = match.group(1) == b"PF"
    width, height = int(match.group(2)), int(match.group(3))
    scale = float(match.group(4))
    if not np.isfinite(scale):
        raise InvlightError(f"{path}: PFM scale must be a finite number; got {match.group(4)[:40]!r}")
    if scale == 0 or width == 0 or height == 0:
        raise InvlightError(f"{path}: PFM width, height and scale must be non-zero; got {width} {height} {scale}")
    count = 3 if colour else 1
    check_image_size(path, (width, height), channels=count, what="PFM image")
    expected = width * height * count * 4
    found = path.stat().st_size - match.end()
    if found != expected:
        state = "truncated" if found < expected else "longer than its header says"
        raise InvlightError(
            f"{path}: PFM file is {state}: {width}×{height}×{count} float32 need {expected} "
            f"bytes after the header, found {found}"
        )
    body = path.read_bytes()[match.end():]
    if len(body) != expected:  # the file changed while it was read
        raise InvlightError(f"{path}: PFM file changed while it was read")
    byte_order = "<" if scale < 0 else ">"  # negative scale: little-endian
    values = np.frombuffer(body, dtype=np.dtype(byte_order + "f4")).reshape(height, width, count)
    pixels = values[::-1].astype(np.float32)  # rows are stored bottom-up
    names = ("R", "G", "B") if colour else ("Y",)
    header = {"scale": abs(scale), "byte_order": "little" if scale < 0 else "big"}
    return Decoded(pixels, names, header, names)


def write_pfm(path, image, *, byte_order: str = "little") -> Path:
    """Write a PFM file (``PF`` colour or ``Pf`` grey, rows bottom-up), atomically.

    Parameters
    ----------
    path : str or Path
    image : (H, W), (H, W, 1) or (H, W, 3) float
        Finite values; stored as float32.
    byte_order : {"little", "big"}, keyword-only
        Written as scale −1.0 (little-endian) or 1.0 (big-endian).
    """
    if byte_order not in ("little", "big"):
        raise InvlightError(f"byte_order must be 'little' or 'big'; got {byte_order!r}")
    path = Path(path)
    array = check_image(image, counts=(1, 3))
    height, width, count = array.shape
    magic = b"PF" if count == 3 else b"Pf"
    scale = b"-1.0" if byte_order == "little" else b"1.0"
    dtype = np.dtype(("<" if byte_order == "little" else ">") + "f4")
    body = np.ascontiguousarray(array[::-1], dtype=dtype).tobytes()
    return atomic_write(path, magic + b"\n%d %d\n" % (width, height) + scale + b"\n" + body)

