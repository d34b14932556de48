"""Depth maps: ``.npy`` arrays or EXR files with a depth channel, read as float32 z-depth."""

from __future__ import annotations


import numpy as np

from invlight.errors import InvlightError, describe_shape
from invlight.io._exr import check_exr_size
from invlight.io._files import check_readable, load_npy

__all__ = ["read_depth_map"]


def read_depth_map(path) -> np.ndarray:
    """A depth map from a ``.npy`` ((H, W), (N, H, W) or (H, W, 1)) or an OpenEXR file.

    An EXR's depth channel is ``Z`` (or ``<layer>.Z``, ``depth``, ``<layer>.V``, ``Y``), or
    ``R`` of an image whose R, G and B are equal (a grey depth written as colour). NaN and Inf
    are kept (they mark holes).

    Returns
    -------
    (H, W) or (N, H, W) float32
    """
    path = check_readable(path, "depth map")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        depth = load_npy(path)
        if depth.ndim == 3 and depth.shape[-1] == 1:
            depth = depth[..., 0]
        if depth.ndim not in (2, 3) or not np.issubdtype(depth.dtype, np.number):
            raise InvlightError(f"{path}: a depth map must be numbers of shape (H, W) or (N, H, W); "
                                f"got {depth.dtype} {describe_shape(depth.shape)}")
        return depth.astype(np.float32)
    if suffix != ".exr":
        raise InvlightError(f"{path}: depth map must be .npy or .exr")
    import OpenEXR

    try:
        check_exr_size(path, OpenEXR.File(str(path), header_only=True))
        with OpenEXR.File(str(path), separate_channels=True) as exr:
            channels = {name: np.asarray(channel.pixels) for name, channel in exr.channels(0).items()}
    except InvlightError:
        raise
    except Exception as error:  # the bindings raise several types for a broken file
        message = str(error).strip().splitlines()[0][:200] if str(error).strip() else type(error).__name__
        raise InvlightError(f"{path}: not a readable OpenEXR file ({message})") from None
    names = sorted(channels)
    preferred = ["Z", "depth", "Depth", "Y"]
    preferred += [n for n in names if n.rsplit(".", 1)[-1] in ("Z", "V", "depth", "Depth")]
    for name in preferred:
        if name in channels:
            return channels[name].astype(np.float32)
    if {"R", "G", "B"} <= set(channels):
        r, g, b = (channels[c].astype(np.float32) for c in "RGB")
        if np.array_equal(r, g, equal_nan=True) and np.array_equal(r, b, equal_nan=True):
            return r
        raise InvlightError(f"{path}: R, G, B differ: not a depth map (expected a Z channel)")
    if len(channels) == 1:
        return next(iter(channels.values())).astype(np.float32)
    raise InvlightError(f"{path}: no depth channel (Z, depth, Y, <layer>.Z or <layer>.V); the "
                        f"file has {', '.join(names)}")
