"""OpenEXR files, through OpenEXR's own bindings (the ``OpenEXR.File`` API).

Images are read from the first part, data window only, mip-mapped files at level 0; deep,
subsampled, integer and luminance/chroma files are refused. Writers store scanline images with
ZIP compression (by default), float32 or half, atomically.
"""

from __future__ import annotations

import contextlib
import io
from pathlib import Path
from typing import Any

import numpy as np

from invlight.color import check_image
from invlight.errors import InvlightError, describe_shape
from invlight.io._files import Decoded, atomic_write
from invlight.io._limits import check_array_size, check_image_size

__all__ = ["check_exr_size", "read_exr", "read_exr_vectors", "write_exr"]

_HALF_MAX = 65504.0
_EXR_STRUCTURAL = frozenset(
    {"channels", "dataWindow", "displayWindow", "type", "tiles", "lineOrder", "chunkCount",
     "version", "parts", "layer", "name"}
)


def _plain(value):
    """An OpenEXR header value as plain Python (enums by name, arrays as lists)."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, bytes):
        return value.decode("latin-1")
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (tuple, list)):
        return [_plain(item) for item in value]
    if isinstance(value, dict):
        return {str(key): _plain(item) for key, item in value.items()}
    name = getattr(value, "name", None)
    if isinstance(name, str):  # pybind11 enums and OpenEXR.Channel
        return name
    if hasattr(value, "xSize") and hasattr(value, "roundingMode"):  # TileDescription
        return {
            "x_size": int(value.xSize),
            "y_size": int(value.ySize),
            "mode": _plain(value.mode),
            "rounding": _plain(value.roundingMode),
        }
    try:
        return str(value)
    except Exception:  # a damaged attribute whose text is not UTF-8 (the bindings decode it)
        return f"<unreadable {type(value).__name__}>"


def _exr_header(header: dict) -> dict:
    """An OpenEXR header as plain Python values (``envmap`` as ``"latlong"``/``"cube"``)."""
    plain = {str(key): _plain(value) for key, value in header.items()}
    if "envmap" in plain:
        plain["envmap"] = {"ENVMAP_LATLONG": "latlong", "ENVMAP_CUBE": "cube"}.get(
            plain["envmap"], str(plain["envmap"]).lower()
        )
    return plain


def _exr_error(path: Path, error: BaseException) -> InvlightError:
    message = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    return InvlightError(f"{path}: not a readable OpenEXR file ({type(error).__name__}: {message})")


def _name_list(names) -> str:
    """Channel names for a message, on one line."""
    # Damaged files hold names with control characters: keep the message on one line.
    return ", ".join(repr(name)[1:-1] for name in names) if names else "no channels"


def _choose_exr_channels(path: Path, names: list[str]) -> tuple[str, list[str], list[str]]:
    """Which channels hold the image: (layer prefix, colour names, alpha names)."""
    available = set(names)

    def choice(prefix: str):
        rgb = [prefix + c for c in "RGB"]
        if available.issuperset(rgb):
            return rgb
        if prefix + "Y" in available:
            if prefix + "RY" in available or prefix + "BY" in available:
                raise InvlightError(
                    f"{path}: luminance/chroma EXR (Y, RY, BY channels) is not supported; "
                    "convert it to RGB"
                )
            return [prefix + "Y"]
        return None

    colour = choice("")
    prefix = ""
    if colour is None:
        layers = sorted({name.rsplit(".", 1)[0] + "." for name in names if "." in name})
        candidates = [layer for layer in layers if choice(layer) is not None]
        if len(candidates) != 1:
            what = (
                f"several layers have them ({', '.join(c[:-1] for c in candidates)})"
                if candidates
                else f"the file has {_name_list(names)}"
            )
            raise InvlightError(f"{path}: expected R, G, B or Y channels (or one layer of them); {what}")
        prefix = candidates[0]
        colour = choice(prefix)
    alpha = [prefix + "A"] if prefix + "A" in available else []
    return prefix, colour, alpha


def check_exr_size(path: Path, head) -> None:
    """Check the data windows of every part of an EXR header against the size limits.

    ``head`` is ``OpenEXR.File(path, header_only=True)``. The bindings decode every channel of
    every part, so the byte limit counts all of them (as float32: the widest pixel type).
    """
    total = 0
    for index, part in enumerate(head.parts):
        header = part.header
        window = header.get("dataWindow")
        if window is None:
            raise InvlightError(f"{path}: part {index} of the OpenEXR file has no dataWindow")
        width = int(window[1][0]) - int(window[0][0]) + 1
        height = int(window[1][1]) - int(window[0][1]) + 1
        channels = len(header.get("channels", []))
        check_image_size(path, (width, height), channels=channels,
                         what=f"OpenEXR image (part {index}, {channels} channels)")
        total += width * height * channels
    check_array_size(path, (total,), itemsize=4, what="set of OpenEXR channel values")


def _exr_planes(path: Path, choose) -> tuple[dict, list[str], list[np.ndarray], Any]:
    """Read the channels ``choose(names)`` of part 0 as float32 planes, with every check.

    Returns the raw part-0 header, all channel names, the planes and what ``choose`` returned
    (its first item must be the list of channel names to read).
    """
    import OpenEXR

    # The header first: cheap, and lets deep files be refused before their pixels are
    # decoded (some damaged deep files take seconds to fail).
    try:
        head = OpenEXR.File(str(path), header_only=True)
        part_count = len(head.parts)
        header = head.header(0)
        channel_list = list(header.get("channels", []))
        names = [channel.name for channel in channel_list]
        check_exr_size(path, head)
    except InvlightError:
        raise
    except Exception as error:  # the bindings raise RuntimeError, ValueError, UnicodeDecodeError
        raise _exr_error(path, error) from None
    storage = _plain(header.get("type", "scanlineimage"))
    if isinstance(storage, str) and storage.startswith("deep"):
        raise InvlightError(f"{path}: deep OpenEXR images ({storage}) are not supported")
    choice = choose(names)
    chosen = choice[0]
    for channel in channel_list:
        if channel.name in chosen and (channel.xSampling != 1 or channel.ySampling != 1):
            raise InvlightError(
                f"{path}: channel {channel.name} is subsampled ({channel.xSampling}×"
                f"{channel.ySampling}); only full-resolution channels are supported"
            )
    try:
        printed = io.StringIO()
        # The bindings drop a part whose pixels fail to decode and print a warning saying why.
        with contextlib.redirect_stdout(printed):
            exr = OpenEXR.File(str(path), separate_channels=True)
        if len(exr.parts) < part_count:
            reason = printed.getvalue().strip().splitlines()
            reason = reason[0].split(" - ", 1)[-1].replace(str(path), "")[:200] if reason else ""
            raise InvlightError(
                f"{path}: the pixel data of part {len(exr.parts)} could not be decoded "
                f"(corrupt or truncated OpenEXR file{': ' + reason if reason else ''})"
            )
        pixel_channels = exr.channels(0)
        arrays = [pixel_channels[name].pixels for name in chosen]
        window = header["dataWindow"]
        width = int(window[1][0]) - int(window[0][0]) + 1
        height = int(window[1][1]) - int(window[0][1]) + 1
    except InvlightError:
        raise
    except Exception as error:
        raise _exr_error(path, error) from None
    planes = []
    for name, array in zip(chosen, arrays):
        if not isinstance(array, np.ndarray) or array.dtype not in (np.float16, np.float32):
            kind = getattr(array, "dtype", type(array).__name__)
            raise InvlightError(
                f"{path}: channel {name} holds {kind} values; expected half or float pixels"
            )
        if array.shape != (height, width):
            raise InvlightError(
                f"{path}: channel {name} has shape {describe_shape(array.shape)}, but the data "
                f"window is {height}×{width} (corrupt file)"
            )
        planes.append(array.astype(np.float32))  # half → float32 is exact
    header = dict(header)
    header["parts"] = part_count
    return header, names, planes, choice


def read_exr(path: Path) -> Decoded:
    """Decode part 0 of an OpenEXR image: its R,G,B[,A] or Y[,A] channels (or one layer's)."""
    def choose(names):
        prefix, colour, alpha = _choose_exr_channels(path, names)
        return colour + alpha, prefix

    header, names, planes, (chosen, prefix) = _exr_planes(path, choose)
    plain_header = _exr_header(header)
    if prefix:
        plain_header["layer"] = prefix[:-1]
    logical = tuple(name[len(prefix):] for name in chosen)
    return Decoded(np.stack(planes, axis=-1), logical, plain_header, tuple(names))


def read_exr_vectors(path: Path) -> np.ndarray:
    """(H, W, 3) float32 vectors of an EXR: channels R,G,B or X,Y,Z or <layer>.x,y,z (one set)."""
    def choose(names):
        available = set(names)
        for triple in (("R", "G", "B"), ("X", "Y", "Z"), ("x", "y", "z")):
            layers = {""} | {name.rsplit(".", 1)[0] + "." for name in names if "." in name}
            found = sorted(layer for layer in layers if all(layer + c in available for c in triple))
            if len(found) == 1:
                return ([found[0] + c for c in triple],)
        raise InvlightError(
            f"{path}: expected normal channels R,G,B or X,Y,Z or <layer>.x,y,z (one set); the "
            f"file has {_name_list(names)}"
        )

    _, _, planes, _ = _exr_planes(path, choose)
    return np.stack(planes, axis=-1)


def write_exr(path, image, *, half: bool = False, header: dict | None = None) -> Path:
    """Write an OpenEXR file (scanline, ZIP) with OpenEXR's bindings, atomically.

    Parameters
    ----------
    path : str or Path
    image : (H, W) or (H, W, C) float
        C = 1 (channel ``Y``), 3 (``R G B``) or 4 (``R G B A``); finite.
    half : bool, keyword-only
        Store float16 (values beyond ±65504 are an error, not Inf); default float32.
    header : dict, keyword-only
        Extra attributes: ``envmap`` (``"latlong"`` or ``"cube"``), ``compression`` (a name:
        ``"zip"`` (default), ``"piz"``, ``"none"``, ...), and any others as str, int or float.
        The keys the image determines (channels, windows, type, tiles, ...) are refused.

    Returns
    -------
    Path
    """
    import OpenEXR

    path = Path(path)
    array = check_image(image)
    if half:
        peak = float(np.abs(array).max())
        if peak > _HALF_MAX:
            raise InvlightError(
                f"{path}: image peak {peak:g} exceeds the float16 maximum {_HALF_MAX:g}; write "
                "float32 (half=False) or scale the image"
            )
        array = array.astype(np.float16)
    names = {1: ("Y",), 3: ("R", "G", "B"), 4: ("R", "G", "B", "A")}[array.shape[-1]]
    # Contiguous copies: the 3.5 bindings ignore the strides of a view and scramble pixels.
    channels = {name: np.ascontiguousarray(array[..., k]) for k, name in enumerate(names)}
    attributes: dict[str, Any] = {
        "compression": OpenEXR.ZIP_COMPRESSION,
        "type": OpenEXR.scanlineimage,
    }
    for key, value in (header or {}).items():
        if key in _EXR_STRUCTURAL:
            raise InvlightError(
                f"{path}: header[{key!r}] is set by write_exr from the image; remove it"
            )
        if key == "envmap":
            envmaps = {"latlong": OpenEXR.ENVMAP_LATLONG, "cube": OpenEXR.ENVMAP_CUBE}
            if value not in envmaps:
                raise InvlightError(f"header envmap must be 'latlong' or 'cube'; got {value!r}")
            value = envmaps[value]
        elif key == "compression":
            name = str(value).upper()
            name = "NO" if name == "NONE" else name  # OpenEXR calls it NO_COMPRESSION
            name = name if name.endswith("_COMPRESSION") else name + "_COMPRESSION"
            value = getattr(OpenEXR, name, None)
            if not isinstance(value, OpenEXR.Compression):
                raise InvlightError(
                    f"header compression must name an OpenEXR compression ('zip', 'piz', "
                    f"'none', ...); got {header['compression']!r}"
                )
        elif isinstance(value, bool) or not isinstance(value, (str, int, float)):
            # The bindings silently drop values of other types.
            raise InvlightError(
                f"header[{key!r}] must be a str, int or float; got {type(value).__name__}"
            )
        attributes[key] = value
    buffer = io.BytesIO()
    try:
        OpenEXR.File(attributes, channels).write(buffer)
    except Exception as error:  # a header value the bindings cannot store
        raise InvlightError(f"{path}: OpenEXR could not write the file ({error})") from None
    return atomic_write(path, buffer.getvalue())

