"""File I/O: images, normal maps, masks, coefficient files, environment maps, meshes, datasets.

One private module per format or concern, their public names re-exported here:

==================  ==========================================================================
module              holds
==================  ==========================================================================
``_images``         :func:`read_image`, :func:`read_image_with_info`, :class:`ImageInfo`,
                    :func:`read_normal_map`, :func:`write_image`, :func:`write_preview`: the
                    generic readers and writers, dispatching on the file's kind
``_exr``            OpenEXR (OpenEXR's ``File`` API): :func:`write_exr`
``_hdr``            Radiance RGBE: :func:`write_hdr`
``_pfm``            PFM: :func:`write_pfm`
``_raster``         8/16-bit PNG, JPEG, TIFF through OpenCV: :func:`write_png`
``_coefficients``   the coefficient-file format: :func:`read_coefficients`,
                    :func:`read_lights`, :func:`read_higher_order`, :func:`write_coefficients`,
                    :func:`read_lights`, :func:`read_exposure`, :func:`write_coefficients`,
                    :func:`coefficients_document`
``_dataset``        a fit's inputs from files: :func:`read_fit_inputs`, :class:`FitInputs`, ...
``_stream``         the same files as a stream of fit chunks, one image at a time: :class:`ImageStream`, :class:`NpyMaps`, :func:`prefetched` (read-ahead thread)
``_envmap``         :func:`read_envmap` (an image file plus its map format)
``_mesh``           :func:`load_mesh`, :func:`write_mesh` (trimesh)
``_cameras``        :func:`read_cameras`, :func:`write_cameras`: camera files told apart by
                    content (``_colmap``: COLMAP sparse models, text and binary;
                    ``_transforms``: NeRF / instant-ngp / nerfstudio ``transforms.json``;
                    ``_opencv_calibration``: OpenCV ``FileStorage`` YAML/XML, JSON, npz)
``_depth``          :func:`read_depth_map` (``.npy`` or EXR z-depth)
``_figures``        labelled pictures (titles, colour bars; matplotlib):
                    :func:`write_labelled_panels`, :func:`write_signed_panels` (and
                    the figures themselves)
``_files``          shared helpers: :func:`atomic_write`, :func:`load_npy`,
                    :func:`check_readable`, :func:`write_npy`
``_limits``         the size limits every reader checks against a header before decoding:
                    :func:`size_limits`, :func:`check_image_size`, :func:`check_npy_file`
==================  ==========================================================================

Colour maths (the sRGB transfer function, tone mapping) is :mod:`invlight.color`, re-exported
here for convenience. This layer sits above the forward model (``sh``, ``irradiance``,
``frames``, ``convert``, ``envmap``, ``prefiltering``, ``color``) and below rendering and fitting;
OpenCV, OpenEXR and trimesh are imported only when a file of theirs is read or written.
"""

from __future__ import annotations

from invlight.color import TONEMAP_METHODS, linear_to_srgb, srgb_to_linear, tonemap
from invlight.io._coefficients import (
    COEFFICIENT_FORMAT,
    COEFFICIENT_FORMAT_VERSION,
    coefficients_document,
    json_default,
    read_coefficients,
    read_higher_order,
    read_exposure,
    read_lights,
    write_coefficients,
)
from invlight.io._cameras import (
    CAMERA_FORMATS,
    check_camera_images,
    detect_camera_format,
    image_root_of,
    match_images_to_cameras,
    read_cameras,
    write_cameras,
)
from invlight.io._colmap import find_colmap_model, read_colmap, write_colmap
from invlight.io._depth import read_depth_map
from invlight.io._opencv_calibration import read_opencv_calibration, write_opencv_calibration
from invlight.io._transforms import read_transforms, resolve_image_path, write_transforms
from invlight.io._dataset import FitInputs, collect_image_paths, parse_albedo, read_fit_inputs, read_mask
from invlight.io._stream import ImageStream, NpyMaps, prefetched
from invlight.io._envmap import read_envmap
from invlight.io._exr import write_exr
from invlight.io._figures import labelled_panels_figure, signed_panels_figure, write_labelled_panels, write_signed_panels
from invlight.io._files import atomic_write, check_readable, load_npy, npy_bytes, write_npy
from invlight.io._hdr import RGBE_DECODES, write_hdr
from invlight.io._limits import (MAX_ARRAY_BYTES, MAX_IMAGE_PIXELS, check_array_size,
                                 check_image_size, check_npy_file, size_limits)
from invlight.io._images import (
    COLORSPACES,
    IMAGE_SUFFIXES,
    IMAGE_WRITE_SUFFIXES,
    ImageInfo,
    image_size,
    read_image,
    read_image_with_info,
    read_normal_map,
    write_image,
    write_preview,
)
from invlight.io._mesh import MESH_OUTPUT_SUFFIXES, check_mesh_output, load_mesh, write_mesh
from invlight.io._pfm import write_pfm
from invlight.io._raster import write_png

__all__ = [
    # images
    "ImageInfo",
    "IMAGE_SUFFIXES",
    "IMAGE_WRITE_SUFFIXES",
    "COLORSPACES",
    "RGBE_DECODES",
    "read_image",
    "image_size",
    "read_image_with_info",
    "read_normal_map",
    "write_image",
    "write_exr",
    "write_hdr",
    "write_pfm",
    "write_png",
    "write_preview",
    "write_labelled_panels",
    "write_signed_panels",
    "labelled_panels_figure",
    "signed_panels_figure",
    # colour maths (from invlight.color)
    "tonemap",
    "srgb_to_linear",
    "linear_to_srgb",
    "TONEMAP_METHODS",
    # coefficient files
    "read_coefficients",
    "read_lights",
    "read_higher_order",
    "read_exposure",
    "write_coefficients",
    "json_default",
    "coefficients_document",
    "COEFFICIENT_FORMAT",
    "COEFFICIENT_FORMAT_VERSION",
    # fit datasets
    "FitInputs",
    "collect_image_paths",
    "read_fit_inputs",
    "ImageStream",
    "NpyMaps",
    "prefetched",
    "read_mask",
    "parse_albedo",
    # environment maps, meshes
    "read_envmap",
    "load_mesh",
    "write_mesh",
    "check_mesh_output",
    "MESH_OUTPUT_SUFFIXES",
    # cameras (COLMAP, transforms.json, OpenCV calibrations) and depth maps
    "CAMERA_FORMATS",
    "read_cameras",
    "write_cameras",
    "detect_camera_format",
    "check_camera_images",
    "image_root_of",
    "match_images_to_cameras",
    "read_colmap",
    "write_colmap",
    "find_colmap_model",
    "read_transforms",
    "write_transforms",
    "resolve_image_path",
    "read_opencv_calibration",
    "write_opencv_calibration",
    "read_depth_map",
    # size limits checked against headers before decoding
    "MAX_IMAGE_PIXELS",
    "MAX_ARRAY_BYTES",
    "size_limits",
    "check_image_size",
    "check_array_size",
    "check_npy_file",
    # shared helpers
    "atomic_write",
    "check_readable",
    "load_npy",
    "write_npy",
    "npy_bytes",
]
