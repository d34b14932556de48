"""8- and 16-bit rasters (PNG, JPEG, TIFF, also float TIFF) through OpenCV.

Pillow is not used for decoding: it decodes 16-bit RGB PNGs to 8 bits. It reads the PNG and
JPEG headers (its lazy open decodes no pixel), and tifffile the TIFF headers (Pillow cannot open
float RGB TIFFs), so that the claimed size is checked before OpenCV allocates for it.
"""

from __future__ import annotations

import contextlib
from pathlib import Path

import numpy as np

from invlight.color import check_image, linear_to_srgb
from invlight.errors import InvlightError
from invlight.io._files import Decoded, atomic_write
from invlight.io._limits import check_image_size

__all__ = ["quiet_opencv", "raster_header", "read_raster", "png_bytes", "write_png"]


@contextlib.contextmanager
def quiet_opencv():
    """Silence OpenCV's own error printing; failures are reported as InvlightError instead."""
    import cv2

    logging = cv2.utils.logging
    level = logging.getLogLevel()
    logging.setLogLevel(logging.LOG_LEVEL_SILENT)
    try:
        yield cv2
    finally:
        logging.setLogLevel(level)


_EXIF_ORIENTATION = 0x0112


def raster_header(path: Path, kind: str) -> tuple[int, int, int]:
    """(width, height, values per pixel) from a PNG, JPEG or TIFF header, decoding no pixel.

    A JPEG's size is as displayed (its EXIF orientation applied), as :func:`read_raster`
    returns it.

    Raises :class:`InvlightError` when the header cannot be parsed (the file is corrupt or
    truncated).
    """
    try:
        if kind == "tiff":
            import tifffile

            with tifffile.TiffFile(path) as tiff:
                page = tiff.pages[0]
                width, height = int(page.imagewidth), int(page.imagelength)
                # OpenCV expands a palette to colour
                samples = 3 if int(page.photometric) == 3 else int(page.samplesperpixel)
        else:
            # The plugin classes, not Image.open: they parse the header without Pillow's own
            # decompression-bomb limit, which would refuse sizes INVLIGHT_MAX_IMAGE_PIXELS allows.
            from PIL import JpegImagePlugin, PngImagePlugin

            opener = PngImagePlugin.PngImageFile if kind == "png" else JpegImagePlugin.JpegImageFile
            with opener(str(path)) as image:
                (width, height), samples = image.size, len(image.getbands())
                if kind == "jpeg" or image.mode in ("P", "PA"):
                    samples = 4 if image.mode == "PA" else max(samples, 3)  # as OpenCV decodes
                # OpenCV's IMREAD_COLOR applies a JPEG's EXIF orientation; 5 to 8 turn the
                # image a quarter turn, so the decoded image is height × width.
                if kind == "jpeg" and image.getexif().get(_EXIF_ORIENTATION) in (5, 6, 7, 8):
                    width, height = height, width
    except Exception as error:  # Pillow and tifffile raise many types for a broken header
        reason = str(error).strip().splitlines()[0][:200] if str(error).strip() else type(error).__name__
        raise InvlightError(f"{path}: not a readable {kind} file (corrupt or truncated header: "
                            f"{reason})") from None
    return width, height, samples


def read_raster(path: Path, kind: str) -> Decoded:
    """Decode a PNG, JPEG or TIFF with OpenCV: uint8/uint16 codes (or float TIFF values), RGB order."""
    width, height, samples = raster_header(path, kind)
    # read_image makes float32 values of every channel from the codes.
    check_image_size(path, (width, height), channels=max(samples, 1), what=f"{kind} image")
    with quiet_opencv() as cv2:
        # JPEG: IMREAD_COLOR applies the EXIF orientation (row 0 = top as displayed).
        # PNG/TIFF: IMREAD_UNCHANGED keeps 16 bits and alpha.
        flags = cv2.IMREAD_COLOR if kind == "jpeg" else cv2.IMREAD_UNCHANGED
        try:
            array = cv2.imread(str(path), flags)
        except cv2.error as error:  # e.g. its own size assertion (validateInputImageSize)
            reason = str(error).strip().splitlines()[-1][:200]
            raise InvlightError(f"{path}: OpenCV could not decode the {kind} image ({reason})") from None
    if array is None:
        raise InvlightError(f"{path}: OpenCV could not decode the {kind} image (corrupt or truncated file)")
    if array.ndim == 2:
        array = array[..., None]
    count = array.shape[-1]
    if count == 1:
        names = ("Y",)
    elif count == 2:
        names = ("Y", "A")
    elif count == 3:
        array, names = array[..., ::-1], ("R", "G", "B")
    elif count == 4:
        array, names = array[..., [2, 1, 0, 3]], ("R", "G", "B", "A")
    else:
        raise InvlightError(f"{path}: {count}-channel images are not supported (1 to 4)")
    if array.dtype in (np.uint8, np.uint16):
        pixels = np.ascontiguousarray(array)
    elif array.dtype in (np.float32, np.float64):  # float TIFF: linear values
        pixels = array.astype(np.float32)
    else:
        raise InvlightError(f"{path}: {array.dtype} pixels are not supported (8/16-bit or float)")
    return Decoded(pixels, names, {}, names)


def _encode_codes(array: np.ndarray, *, bit_depth: int, encoding: str) -> np.ndarray:
    top = 2**bit_depth - 1
    colour_count = 1 if array.shape[-1] in (1, 2) else 3
    encoded = np.clip(array.astype(np.float64), 0.0, 1.0)
    if encoding == "srgb":
        encoded[..., :colour_count] = linear_to_srgb(encoded[..., :colour_count])
    return np.rint(encoded * top).astype(np.uint8 if bit_depth == 8 else np.uint16)


def png_bytes(path: Path, codes: np.ndarray) -> bytes:
    """PNG file bytes of integer ``codes`` (H, W, C) uint8/uint16, C in {1, 2, 3, 4} (RGB order)."""
    if codes.shape[-1] == 3:
        codes = codes[..., ::-1]
    elif codes.shape[-1] == 4:
        codes = codes[..., [2, 1, 0, 3]]
    with quiet_opencv() as cv2:
        ok, encoded = cv2.imencode(".png", np.ascontiguousarray(codes))
    if not ok:
        raise InvlightError(f"{path}: OpenCV could not encode the PNG")
    return encoded.tobytes()


def write_png(
    path, image, *, bit_depth: int = 8, encoding: str = "srgb", clip: bool = True
) -> Path:
    """Write linear values as an 8- or 16-bit PNG: sRGB-encode and quantise, no tone mapping.

    The image a camera with an sRGB output would record: code = round(top · srgb(v)), v clipped
    to [0, 1] (a value ≥ 1 becomes the top code: saturated, as in a real camera). Alpha (C = 4)
    is stored linearly. Reading it back with :func:`read_image` gives v to within half a code
    step in the encoded domain.

    Parameters
    ----------
    path : str or Path
    image : (H, W) or (H, W, C) float
        Linear values, C in {1, 3, 4}; finite.
    bit_depth : {8, 16}, keyword-only
    encoding : {"srgb", "linear"}, keyword-only
        ``"linear"`` stores round(top · v) (read it back with ``colorspace="linear"``).
    clip : bool, keyword-only
        If False, values outside [0, 1] are an error instead of being clipped.
    """
    if bit_depth not in (8, 16):
        raise InvlightError(f"bit_depth must be 8 or 16; got {bit_depth!r}")
    if encoding not in ("srgb", "linear"):
        raise InvlightError(f"encoding must be 'srgb' or 'linear'; got {encoding!r}")
    path = Path(path)
    array = check_image(image)
    if not clip and (float(array.min()) < 0 or float(array.max()) > 1):
        raise InvlightError(
            f"{path}: values must lie in [0, 1] with clip=False; got [{float(array.min()):g}, "
            f"{float(array.max()):g}]"
        )
    codes = _encode_codes(array, bit_depth=bit_depth, encoding=encoding)
    return atomic_write(path, png_bytes(path, codes))

