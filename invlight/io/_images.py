"""Image files, whatever their format: reading into linear float32 arrays, and writing.

Every reader returns a float32 ``(H, W, C)`` array, linear (docs/conventions.md), row 0 at the top
of the image as displayed, without clamping and without any float16 arithmetic:

=========  ===========================================  =======================================
kind       suffixes                                     decoded by
=========  ===========================================  =======================================
``exr``    ``.exr``                                     OpenEXR's own bindings (``OpenEXR.File``)
``hdr``    ``.hdr``, ``.pic``, ``.rgbe``                OpenCV (float32), header parsed here
``pfm``    ``.pfm``                                     invlight (why: see ``_pfm.py``)
``png``    ``.png``                                     OpenCV (keeps 16-bit PNGs 16-bit)
``jpeg``   ``.jpg``, ``.jpeg``                          OpenCV
``tiff``   ``.tif``, ``.tiff``                          OpenCV
=========  ===========================================  =======================================

EXR, HDR and PFM (and float TIFF) are linear. 8- and 16-bit PNG/JPEG/TIFF are sRGB-encoded
unless the caller says ``colorspace="linear"``; they are linearised with the exact piecewise sRGB
transfer function (IEC 61966-2-1) and :class:`ImageInfo` ``.saturated`` marks the pixels with a
colour channel at the top code (they carry no information and a fit excludes them).

This module dispatches on the kind; each format has its own module (``_exr``, ``_hdr``,
``_pfm``, ``_raster``). Pillow is not used for reading: it decodes 16-bit RGB PNGs to 8 bits.
Writers are atomic (temporary file in the same folder, then a rename) and refuse NaN and Inf.
Any unreadable, corrupt, truncated or mislabelled file raises
:class:`~invlight.errors.InvlightError` naming the file.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from invlight.color import srgb_decode_table, tonemap
from invlight.errors import InvlightError, check_clip_level, describe_shape
from invlight.irradiance import check_normal_encoding
from invlight.io._exr import read_exr, read_exr_vectors, write_exr
from invlight.io._files import atomic_write, check_readable, load_npy
from invlight.io._hdr import RGBE_DECODES, read_hdr, rgbe_header, write_hdr
from invlight.io._pfm import read_pfm, write_pfm
from invlight.io._raster import png_bytes, raster_header, read_raster, write_png
# COLORSPACES: how the readers decode 8/16-bit codes (colorspace=); IMAGE_WRITE_SUFFIXES: what write_image writes.
from invlight.vocabulary import COLORSPACES, IMAGE_WRITE_SUFFIXES, NORMAL_MAP_DECODING

__all__ = [
    "image_size",
    "ImageInfo",
    "IMAGE_SUFFIXES",
    "read_image",
    "read_image_with_info",
    "read_normal_map",
    "write_image",
    "write_exr",
    "write_hdr",
    "write_pfm",
    "write_png",
    "write_preview",
    "check_some_normal",
    "COLORSPACES",
    "IMAGE_WRITE_SUFFIXES",
]

IMAGE_SUFFIXES = {
    ".exr": "exr",
    ".hdr": "hdr",
    ".pic": "hdr",
    ".rgbe": "hdr",
    ".pfm": "pfm",
    ".png": "png",
    ".jpg": "jpeg",
    ".jpeg": "jpeg",
    ".tif": "tiff",
    ".tiff": "tiff",
}
"""File suffix (lower case) → image kind."""


_KIND_NAMES = {
    "exr": "an OpenEXR",
    "hdr": "a Radiance .hdr",
    "pfm": "a PFM",
    "png": "a PNG",
    "jpeg": "a JPEG",
    "tiff": "a TIFF",
}

# First bytes of each kind, to tell a mislabelled file from a corrupt one.
_MAGIC = {
    "exr": (b"\x76\x2f\x31\x01",),
    "hdr": (b"#?",),
    "pfm": (b"PF", b"Pf"),
    "png": (b"\x89PNG\r\n\x1a\n",),
    "jpeg": (b"\xff\xd8",),
    "tiff": (b"II*\x00", b"MM\x00*"),
}


@dataclass(frozen=True, eq=False)
class ImageInfo:
    """What a file held, besides its pixels.

    Attributes
    ----------
    path : Path
        The file read.
    kind : str
        ``"exr"``, ``"hdr"``, ``"pfm"``, ``"png"``, ``"jpeg"`` or ``"tiff"``.
    bit_depth : int or None
        8 or 16 for integer images, None for float formats.
    encoding : str
        ``"srgb"`` (the codes were linearised when read) or ``"linear"``.
    saturated : (H, W) bool or None
        Pixels with any colour channel at the top integer code (255 or 65535), or at or above
        the ``clip_level`` given to the reader; None for float formats read without
        ``clip_level``.
    header : dict
        Plain Python values. EXR: the part-0 header attributes (enums as names, arrays as
        lists; ``envmap`` as ``"latlong"`` or ``"cube"`` when present; ``"parts"``: number of
        parts). HDR: the header lines (``FORMAT``, ``EXPOSURE``, ..., ``"resolution"``,
        ``"comments"``). PFM: ``"scale"`` and ``"byte_order"``.
    original_channels : tuple of str
        The channel names in the file (EXR: all of them; others: ``R G B``, ``R G B A``,
        ``Y`` or ``Y A``).
    """

    path: Path
    kind: str
    bit_depth: int | None
    encoding: str
    saturated: np.ndarray | None
    header: dict = field(default_factory=dict)
    original_channels: tuple = ()


# --------------------------------------------------------------------------------------------
# Reading


def read_image(
    path,
    *,
    colorspace: str = "auto",
    channels: int = 3,
    allow_nonfinite: bool = False,
    rgbe: str = "radiance",
    kind: str | None = None,
    clip_level: float | None = None,
) -> np.ndarray:
    """Read an image file into a linear float32 array (row 0 at the top).

    Parameters
    ----------
    path : str or Path
        An ``.exr``, ``.hdr`` (``.pic``, ``.rgbe``), ``.pfm``, ``.png``, ``.jpg``/``.jpeg`` or
        ``.tif``/``.tiff`` file. The suffix chooses the decoder; the file's first bytes must
        match it.
    colorspace : {"auto", "srgb", "linear"}, keyword-only
        How integer (8/16-bit) codes become values: ``"auto"`` and ``"srgb"`` linearise them
        with the sRGB transfer function, ``"linear"`` divides by the top code. Float formats
        are linear by definition: ``"srgb"`` for them is an error (nothing is decoded twice).
    channels : {3, 4, 1}, keyword-only
        3: colour (a grey ``Y`` image is replicated to R = G = B; alpha is dropped). 4: colour
        and alpha (1.0 where the file has no alpha, as OpenEXR defines a missing ``A``).
        1: a grey image as is (an RGB file is an error: no luminance weights are invented).
    allow_nonfinite : bool, keyword-only
        By default a file with NaN or Inf values (EXR, PFM can hold them) is an error; True
        returns them as they are.
    rgbe : {"radiance", "opencv"}, keyword-only
        Radiance .hdr decoding. OpenCV decodes an RGBE pixel as m·2^(e−136) (as Bruce Walter's
        rgbe.c and stb_image do); Radiance itself (``colr_color``) as (m + ½)·2^(e−136), the
        centre of the quantisation interval of its truncating encoder; the two differ by up to
        0.4% (1/256 of the brightest channel). ``"radiance"`` (default) adds the half step to
        OpenCV's result, exactly for every pixel written by a normalising encoder (Radiance,
        HDR Shop, Photoshop, stb, OpenCV: brightest mantissa ≥ 128); ``"opencv"`` returns
        OpenCV's values unchanged. All-zero pixels (e = 0) stay 0 in both.
    kind : {"exr", "hdr", "pfm", "png", "jpeg", "tiff"} or None, keyword-only
        Decode as this kind whatever the suffix (for files without one); default: from the
        suffix (:data:`IMAGE_SUFFIXES`).
    clip_level : float or None, keyword-only
        Only in :attr:`ImageInfo.saturated`: a pixel with a colour channel ≥ ``clip_level``
        (in the returned linear units) is also saturated (a camera's clip level); for a float
        format this makes ``saturated`` an array instead of None.

    Returns
    -------
    (H, W, C) float32
        Linear values, C = ``channels``.

    Raises
    ------
    InvlightError
        Missing, unreadable, corrupt, truncated or mislabelled file; unsupported content
        (deep EXR, subsampled or integer channels, luminance/chroma EXR, XYZE .hdr); NaN/Inf
        values without ``allow_nonfinite``; a header claiming more pixels or bytes than
        :func:`invlight.io.size_limits` allows (checked before decoding).

    Notes
    -----
    Values are never rescaled by header fields: a Radiance ``EXPOSURE=`` and the magnitude of
    a PFM scale are reported in :attr:`ImageInfo.header`, not applied (all files here have
    1.0). An EXR is read from its first part, data window only (``dataWindow`` and
    ``displayWindow`` are in the header), mip-mapped files at level 0; deep files are refused.
    """
    image, _ = read_image_with_info(
        path,
        colorspace=colorspace,
        channels=channels,
        allow_nonfinite=allow_nonfinite,
        rgbe=rgbe,
        kind=kind,
        clip_level=clip_level,
    )
    return image


def read_image_with_info(
    path,
    *,
    colorspace: str = "auto",
    channels: int = 3,
    allow_nonfinite: bool = False,
    rgbe: str = "radiance",
    kind: str | None = None,
    clip_level: float | None = None,
) -> tuple[np.ndarray, ImageInfo]:
    """Read an image as :func:`read_image` does, and describe it.

    Parameters
    ----------
    path : str or Path
    colorspace : {"auto", "srgb", "linear"}, keyword-only
        How 8/16-bit images decode: ``auto`` and ``srgb`` linearise them with the sRGB transfer
        function, ``linear`` divides the codes by the top code. EXR/HDR/PFM are always linear.
    channels : {1, 3, 4}, keyword-only
        Channels of the result, as for :func:`read_image` (1 needs a grey file: no luminance
        weights are invented).
    allow_nonfinite : bool, keyword-only
        Accept NaN/Inf pixel values instead of raising.
    rgbe : {"radiance", "opencv"}, keyword-only
        How Radiance RGBE pixels decode: (m + ½)·2^(e−136) or OpenCV's m·2^(e−136).
    kind : str, keyword-only, optional
        The file kind (``exr``, ``hdr``, ``pfm``, ``png``, ``jpeg``, ``tiff``) instead of the
        suffix's.
    clip_level : float, keyword-only, optional
        Linear value at and above which a pixel counts as saturated in :attr:`ImageInfo.saturated`.

    Returns
    -------
    image : (H, W, C) float32
        As :func:`read_image`.
    info : ImageInfo
        Kind, bit depth, the encoding applied, the saturated-pixel mask, header and the file's
        channel names.
    """
    if colorspace not in COLORSPACES:
        raise InvlightError(f"colorspace must be one of {', '.join(COLORSPACES)}; got {colorspace!r}")
    if channels not in (1, 3, 4):
        raise InvlightError(f"channels must be 1, 3 or 4; got {channels!r}")
    if rgbe not in RGBE_DECODES:
        raise InvlightError(f"rgbe must be one of {', '.join(RGBE_DECODES)}; got {rgbe!r}")
    clip_level = check_clip_level(clip_level)
    path = Path(path)
    if kind is None:
        kind = _kind_of(path)
    elif kind not in _MAGIC:
        raise InvlightError(f"kind must be one of {', '.join(_MAGIC)} or None; got {kind!r}")
    check_readable(path, "an image file")
    _check_magic(path, kind)
    if kind == "exr":
        decoded = read_exr(path)
    elif kind == "hdr":
        decoded = read_hdr(path, rgbe=rgbe)
    elif kind == "pfm":
        decoded = read_pfm(path)
    else:
        decoded = read_raster(path, kind)
    pixels = decoded.pixels
    names = decoded.names
    if np.issubdtype(pixels.dtype, np.integer):
        bit_depth = 8 if pixels.dtype == np.uint8 else 16
        top = 2**bit_depth - 1
        colour_count = 1 if names[0] == "Y" else 3
        saturated = np.any(pixels[..., :colour_count] == top, axis=-1)
        encoding = "linear" if colorspace == "linear" else "srgb"
        values = np.empty(pixels.shape, np.float32)
        if encoding == "srgb":
            table = srgb_decode_table(bit_depth)
            values[..., :colour_count] = table[pixels[..., :colour_count]]
        else:
            values[..., :colour_count] = pixels[..., :colour_count] / np.float32(top)
        # Alpha is coverage, never sRGB-encoded.
        values[..., colour_count:] = pixels[..., colour_count:] / np.float32(top)
    else:
        if colorspace == "srgb":
            raise InvlightError(
                f"{path}: colorspace='srgb' applies to 8/16-bit images; a {kind} file holds "
                "linear float values (use 'auto' or 'linear')"
            )
        bit_depth, saturated, encoding = None, None, "linear"
        values = pixels.astype(np.float32, copy=False)
    if clip_level is not None:
        colour_count = 1 if names[0] == "Y" else 3
        clipped = np.any(values[..., :colour_count] >= clip_level, axis=-1)
        saturated = clipped if saturated is None else saturated | clipped
    image = _select_channels(path, values, names, channels)
    if not allow_nonfinite:
        _check_finite_read(path, image)
    info = ImageInfo(
        path=path,
        kind=kind,
        bit_depth=bit_depth,
        encoding=encoding,
        saturated=saturated,
        header=decoded.header,
        original_channels=tuple(decoded.original_channels),
    )
    return image, info


def _kind_of(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in IMAGE_SUFFIXES:
        known = ", ".join(sorted(IMAGE_SUFFIXES))
        raise InvlightError(f"{path}: unknown image file suffix {suffix!r}; expected one of {known}")
    return IMAGE_SUFFIXES[suffix]


def _check_magic(path: Path, kind: str) -> None:
    with open(path, "rb") as stream:
        start = stream.read(8)
    if not start:
        raise InvlightError(f"{path}: file is empty")
    if any(start.startswith(magic) for magic in _MAGIC[kind]):
        return
    looks_like = [
        other for other, magics in _MAGIC.items() if any(start.startswith(m) for m in magics)
    ]
    found = (
        f"its content looks like {_KIND_NAMES[looks_like[0]]} file"
        if looks_like
        else f"it starts with {start!r}"
    )
    raise InvlightError(f"{path}: not {_KIND_NAMES[kind]} file ({found})")


def _select_channels(path: Path, values: np.ndarray, names: tuple, channels: int) -> np.ndarray:
    grey = names[0] == "Y"
    colour_count = 1 if grey else 3
    has_alpha = len(names) > colour_count
    colour = values[..., :colour_count]
    if channels == 1:
        if not grey:
            raise InvlightError(
                f"{path}: channels=1 needs a grey (Y) image; the file has {', '.join(names)}"
            )
        return np.ascontiguousarray(colour)
    if grey:
        colour = np.repeat(colour, 3, axis=-1)
    if channels == 3:
        return np.ascontiguousarray(colour)
    alpha = values[..., colour_count : colour_count + 1] if has_alpha else None
    if alpha is None:
        alpha = np.ones(colour.shape[:-1] + (1,), np.float32)
    return np.concatenate([colour, alpha], axis=-1)


def _check_finite_read(path: Path, image: np.ndarray) -> None:
    finite = np.isfinite(image)
    if finite.all():
        return
    bad = np.argwhere(~finite.all(axis=-1))
    row, column = (int(v) for v in bad[0][:2])
    raise InvlightError(
        f"{path}: {int((~finite).sum())} values are NaN or Inf (first at row {row}, column "
        f"{column}); pass allow_nonfinite=True to read them anyway"
    )


# ---- normal maps


def read_normal_map(path) -> np.ndarray:
    """Read a normal map: a ``.npy`` of floats or an EXR with R,G,B / X,Y,Z / <layer>.x,y,z.

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    (H, W, 3) or (N, H, W, 3) float32
        As stored (no normalisation). Zero or non-finite normals mark background pixels
        (docs/conventions.md), so NaN is allowed here.
    """
    path = check_readable(path, "a normal map (.npy or .exr)")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        array = load_npy(path)
        if not np.issubdtype(array.dtype, np.floating):
            raise InvlightError(f"{path}: normal map must hold floats; got dtype {array.dtype}"
                                + (f": integer codes look like a normal-map image; {NORMAL_MAP_DECODING}"
                                   if np.issubdtype(array.dtype, np.integer) else ""))
        array = array.astype(np.float32)
    elif suffix == ".exr":
        _check_magic(path, "exr")
        array = read_exr_vectors(path)
    elif suffix in IMAGE_SUFFIXES:
        # A PNG/JPEG/TIFF (8/16-bit codes) or HDR/PFM normal map: colours c = (n + 1)/2, not vectors.
        raise InvlightError(f"{path}: a {IMAGE_SUFFIXES[suffix].upper()} image, and normal maps are .npy or .exr "
                            f"files of unit vectors; if it holds normals stored as colours c = (n + 1)/2 (a "
                            f"normal-map image), {NORMAL_MAP_DECODING}")
    else:
        raise InvlightError(f"{path}: normal maps are .npy or .exr files; got suffix {suffix!r}")
    if array.ndim not in (3, 4) or array.shape[-1] != 3:
        raise InvlightError(
            f"{path}: normal map must have shape (H, W, 3) or (N, H, W, 3); got "
            f"{describe_shape(array.shape)}"
        )
    check_normal_encoding(array, name=str(path))
    return array


def check_some_normal(normals, name: str) -> None:
    """An error naming ``name`` (a file) when no pixel of ``normals`` (..., 3) has a valid normal."""
    array = np.asarray(normals)
    with np.errstate(all="ignore"):
        valid = np.isfinite(array).all(axis=-1) & np.any(array != 0, axis=-1)
    if not valid.any():
        raise InvlightError(f"{name}: no pixel has a valid normal (all {valid.size} are (0, 0, 0) or not finite): "
                            "normals mark the background with (0, 0, 0); is this the normal map?")


def write_preview(path, image, *, exposure: float = 0.0, method: str = "reinhard") -> Path:
    """Write a tone-mapped 8-bit sRGB PNG of a linear HDR image, for a person to look at.

    Parameters
    ----------
    path : str or Path
        A ``.png`` file, written atomically.
    image : (H, W, 3) float
        Linear values.
    exposure, method : keyword-only
        See :func:`invlight.color.tonemap`.
    """
    path = Path(path)
    codes = tonemap(image, exposure=exposure, method=method)
    return atomic_write(path, png_bytes(path, codes))


def write_image(path, image, **options) -> Path:
    """Write ``image`` in the format its suffix names: .exr, .pfm, .hdr or .png.

    Parameters
    ----------
    path : str or Path
        The suffix picks the writer; written atomically.
    image : (H, W) or (H, W, C) float
        Linear values (NaN and Inf are refused).
    **options
        Passed to :func:`write_exr`, :func:`write_pfm`, :func:`write_hdr` or
        :func:`write_png`.
    """
    path = Path(path)
    writers = _WRITERS
    writer = writers.get(path.suffix.lower())
    if writer is None:
        raise InvlightError(
            f"{path}: cannot write images with suffix {path.suffix!r}; use one of "
            f"{', '.join(writers)}"
        )
    accepted = [
        name
        for name, parameter in inspect.signature(writer).parameters.items()
        if parameter.kind == parameter.KEYWORD_ONLY
    ]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        raise InvlightError(
            f"{path}: {writer.__name__} does not take {', '.join(unknown)}; its options are "
            f"{', '.join(accepted)}"
        )
    return writer(path, image, **options)


# The writer of each of IMAGE_WRITE_SUFFIXES (invlight.vocabulary: the suffixes :func:`write_image`
# writes, ``(".exr", ".pfm", ".hdr", ".png")``), in that order.
_WRITERS = dict(zip(IMAGE_WRITE_SUFFIXES, (write_exr, write_pfm, write_hdr, write_png), strict=True))


def image_size(path, *, kind: str | None = None) -> tuple[int, int]:
    """(width, height) of an image file, from its header (PFM: by reading it).

    Parameters
    ----------
    path : str or Path
    kind : str, keyword-only, optional
        As for :func:`read_image`; default from the suffix.

    Returns
    -------
    (width, height) : tuple of int

    Raises
    ------
    InvlightError
        The file is missing, of another kind, or its header is corrupt.
    """
    path = check_readable(path, "an image file")
    kind = _kind_of(path) if kind is None else kind
    if kind not in _MAGIC:
        raise InvlightError(f"kind must be one of {', '.join(_MAGIC)} or None; got {kind!r}")
    _check_magic(path, kind)
    if kind in ("png", "jpeg", "tiff"):
        width, height, _ = raster_header(path, kind)
        return width, height
    if kind == "hdr":
        header = rgbe_header(path)
        return header["width"], header["height"]
    if kind == "exr":
        import OpenEXR

        try:
            window = OpenEXR.File(str(path), header_only=True).header(0)["dataWindow"]
            return (int(window[1][0]) - int(window[0][0]) + 1,
                    int(window[1][1]) - int(window[0][1]) + 1)
        except Exception as error:  # the bindings raise several types for a broken file
            message = str(error).strip().splitlines()[0][:200] if str(error).strip() else type(error).__name__
            raise InvlightError(f"{path}: not a readable OpenEXR file ({message})") from None
    image = read_image(path, allow_nonfinite=True, kind=kind)
    return image.shape[1], image.shape[0]
