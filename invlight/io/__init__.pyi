"""The public names of ``invlight.io``: the package's one export list.

At run time ``lazy_loader.attach_stub`` (``__init__.py``) reads the imports below and makes each
name an attribute loaded from its module on first use; ``__all__`` and ``dir()`` are these names.
Type checkers and the API reference read the file as the package's stub (``X as X``: a
re-export). A new public name is one line here.
"""

# images: the generic readers and writers, dispatching on the file's kind
from ._images import (
    ImageInfo as ImageInfo,
    IMAGE_SUFFIXES as IMAGE_SUFFIXES,
    IMAGE_WRITE_SUFFIXES as IMAGE_WRITE_SUFFIXES,
    COLORSPACES as COLORSPACES,
    read_image as read_image,
    image_size as image_size,
    read_image_with_info as read_image_with_info,
    read_normal_map as read_normal_map,
    check_some_normal as check_some_normal,
    write_image as write_image,
    write_preview as write_preview,
)
# OpenEXR
from ._exr import (
    write_exr as write_exr,
)
# Radiance RGBE
from ._hdr import (
    RGBE_DECODES as RGBE_DECODES,
    write_hdr as write_hdr,
)
# PFM
from ._pfm import (
    write_pfm as write_pfm,
)
# 8/16-bit PNG, JPEG, TIFF
from ._raster import (
    write_png as write_png,
)
# labelled pictures (matplotlib)
from ._figures import (
    write_labelled_panels as write_labelled_panels,
    write_signed_panels as write_signed_panels,
    labelled_panels_figure as labelled_panels_figure,
    signed_panels_figure as signed_panels_figure,
)
# coefficient files
from ._coefficients import (
    read_coefficients as read_coefficients,
    read_lights as read_lights,
    read_higher_order as read_higher_order,
    read_exposure as read_exposure,
    write_coefficients as write_coefficients,
    json_default as json_default,
    coefficients_document as coefficients_document,
    COEFFICIENT_FORMAT as COEFFICIENT_FORMAT,
    COEFFICIENT_FORMAT_VERSION as COEFFICIENT_FORMAT_VERSION,
)
# fit datasets, read at once
from ._dataset import (
    FitInputs as FitInputs,
    collect_image_paths as collect_image_paths,
    read_fit_inputs as read_fit_inputs,
    read_mask as read_mask,
    parse_albedo as parse_albedo,
)
# fit datasets as a stream of chunks, one image at a time
from ._stream import (
    ImageStream as ImageStream,
    NpyMaps as NpyMaps,
    prefetched as prefetched,
)
# environment maps
from ._envmap import (
    read_envmap as read_envmap,
)
# meshes
from ._mesh import (
    load_mesh as load_mesh,
    write_mesh as write_mesh,
    check_mesh_output as check_mesh_output,
    MESH_OUTPUT_SUFFIXES as MESH_OUTPUT_SUFFIXES,
)
# camera files, told apart by content
from ._cameras import (
    CAMERA_FORMATS as CAMERA_FORMATS,
    read_cameras as read_cameras,
    write_cameras as write_cameras,
    detect_camera_format as detect_camera_format,
    check_camera_images as check_camera_images,
    image_root_of as image_root_of,
    match_images_to_cameras as match_images_to_cameras,
)
# COLMAP sparse models
from ._colmap import (
    read_colmap as read_colmap,
    write_colmap as write_colmap,
    find_colmap_model as find_colmap_model,
)
# NeRF / instant-ngp / nerfstudio transforms.json
from ._transforms import (
    read_transforms as read_transforms,
    write_transforms as write_transforms,
    resolve_image_path as resolve_image_path,
)
# OpenCV calibrations
from ._opencv_calibration import (
    read_opencv_calibration as read_opencv_calibration,
    write_opencv_calibration as write_opencv_calibration,
)
# depth maps
from ._depth import (
    read_depth_map as read_depth_map,
)
# size limits checked against headers before decoding
from ._limits import (
    MAX_IMAGE_PIXELS as MAX_IMAGE_PIXELS,
    MAX_ARRAY_BYTES as MAX_ARRAY_BYTES,
    size_limits as size_limits,
    check_image_size as check_image_size,
    check_array_size as check_array_size,
    check_npy_file as check_npy_file,
)
# shared helpers
from ._files import (
    atomic_write as atomic_write,
    check_readable as check_readable,
    load_npy as load_npy,
    write_npy as write_npy,
    npy_bytes as npy_bytes,
)
