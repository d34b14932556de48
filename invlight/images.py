"""Deprecated alias of :mod:`invlight.io` (image files) and :mod:`invlight.color` (sRGB, tone mapping).

Kept so that ``from invlight.images import read_image`` keeps working; new code imports from
:mod:`invlight.io`.
"""

from invlight.color import TONEMAP_METHODS, linear_to_srgb, srgb_to_linear, tonemap
from invlight.io import (
    IMAGE_SUFFIXES,
    ImageInfo,
    read_image,
    read_image_with_info,
    read_normal_map,
    write_exr,
    write_hdr,
    write_image,
    write_pfm,
    write_png,
    write_preview,
)

__all__ = [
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
    "tonemap",
    "srgb_to_linear",
    "linear_to_srgb",
    "TONEMAP_METHODS",
]
