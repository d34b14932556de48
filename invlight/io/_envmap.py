"""Environment-map files: an image file read and its map format determined."""

from __future__ import annotations

from invlight.envmap import EnvironmentMap, check_format, detect_format, solid_angles
from invlight.errors import InvlightError
from invlight.io._images import read_image_with_info

__all__ = ["read_envmap"]


def read_envmap(path, *, format: str = "auto") -> EnvironmentMap:
    """Read an environment map and determine its format.

    Parameters
    ----------
    path : str or Path
        Any image :func:`invlight.io.read_image` reads (EXR, HDR, PFM, PNG, ...).
    format : str, keyword-only
        ``"auto"`` (default): from the EXR ``envmap`` attribute, or else the shape and the
        content (a cross's unused cells, a probe's corners must be empty:
        :func:`invlight.envmap.detect_format`); or one of :data:`invlight.envmap.FORMATS`,
        checked against the image's shape only (an explicit format wins over the content).

    Returns
    -------
    EnvironmentMap
        ``image`` (H, W, 3) float32 linear, ``format`` a name of :data:`invlight.envmap.FORMATS`.
    """
    image, info = read_image_with_info(path)
    header = getattr(info, "header", None) or {}
    try:
        if format == "auto":
            format = detect_format(image.shape, header=header, image=image)
        else:
            solid_angles(image.shape, check_format(format))  # checks the shape fits the format
    except InvlightError as error:
        raise InvlightError(f"{path}: {error}") from None
    return EnvironmentMap(image, format)
