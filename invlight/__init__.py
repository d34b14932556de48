"""invlight: differentiable spherical-harmonic lighting (Ramamoorthi & Hanrahan 2001) in JAX.

Modules by concept, their public functions re-exported here:

- forward model: ``sh`` (``sh_basis``, Â_l), ``irradiance`` (``irradiance``, ``irradiance_matrix``,
  ``shade``), ``frames`` (``rotate_coefficients``, ``change_frame``), ``convert``;
- environment maps: ``envmap`` (formats, directions, solid angles, resampling) and
  ``prefiltering`` (``prefilter``, irradiance maps, the brute-force reference, error analysis);
- colour maths: ``color`` (the sRGB transfer function, tone mapping);
- files: ``io`` (images EXR/HDR/PFM/PNG/JPEG/TIFF, normal maps, coefficient files, environment
  maps, meshes, camera files, depth maps, fit datasets); ``images``, ``coeffio`` and ``fitio``
  are deprecated aliases of it;
- cameras: ``cameras`` (``PinholeCamera``: intrinsics, OpenCV extrinsics and distortion);
- objects: ``geometry`` (look-at cameras, normals by ray casting), ``capture`` (normals of a real
  capture: mesh and cameras, depth maps, a ball), ``transfer`` (cast-shadow transfer vectors),
  ``render``, ``sensor``, ``synth``;
- the inverse problem: ``fit`` (``fit_lighting``);
- the viewer page: ``viewer`` (``write_viewer``: one self-contained WebGL HTML file).

Conventions (frames, coefficient order, pixel values, cameras, files): docs/conventions.md.
The package map and its import rules: docs/architecture.md.
"""

from __future__ import annotations

__version__ = "0.1.0"

import lazy_loader

from invlight.errors import InvlightError
from invlight.sh import (
    clamped_cosine_coefficient,
    clamped_cosine_coefficients,
    num_coefficients,
    sh_basis,
    sh_degree_order,
    sh_index,
)
from invlight.irradiance import (
    irradiance,
    irradiance_coefficients,
    irradiance_from_matrix,
    irradiance_matrix,
    irradiance_polynomial,
    shade,
    valid_normals,
)
from invlight.frames import (
    FRAMES,
    change_frame,
    frame_matrix,
    rotate_coefficients,
    rotation_matrix,
    sh_rotation_matrix,
)
from invlight.convert import from_convention, to_convention
# The heavier parts (image codecs, trimesh, optimistix) load on first use (PEP 562), so that
# `import invlight` and the command line start fast. (invlight.io also keeps OpenCV, OpenEXR and
# trimesh inside the functions that need them.)
_LAZY = {
    "read_coefficients": "io",
    "write_coefficients": "io",
    "ImageInfo": "io",
    "linear_to_srgb": "color",
    "read_image": "io",
    "read_image_with_info": "io",
    "read_normal_map": "io",
    "srgb_to_linear": "color",
    "tonemap": "color",
    "write_exr": "io",
    "write_hdr": "io",
    "write_image": "io",
    "write_pfm": "io",
    "write_png": "io",
    "write_preview": "io",
    "FORMATS": "envmap",
    "EnvironmentMap": "envmap",
    "detect_format": "envmap",
    "direction_to_pixel": "envmap",
    "pixel_directions": "envmap",
    "read_envmap": "io",
    "resample": "envmap",
    "solid_angles": "envmap",
    "valid_pixels": "envmap",
    "IrradianceError": "prefiltering",
    "BruteForceSettings": "prefiltering",
    "brute_force_irradiance": "prefiltering",
    "brute_force_irradiance_map": "prefiltering",
    "irradiance_error": "prefiltering",
    "irradiance_map": "prefiltering",
    "prefilter": "prefiltering",
    "prefilter_weights": "prefiltering",
    "window_coefficients": "prefiltering",
    "window_factors": "prefiltering",
    "Camera": "geometry",
    "GBuffer": "geometry",
    "load_mesh": "io",
    "orthographic_camera": "geometry",
    "perspective_camera": "geometry",
    "render_normals": "geometry",
    "sphere_normals": "geometry",
    "vertex_irradiance": "geometry",
    "vertex_shading": "geometry",
    "render_image": "render",
    "PinholeCamera": "cameras",
    "read_cameras": "io",
    "write_cameras": "io",
    "mesh_normals": "capture",
    "depth_normals": "capture",
    "pixel_transfer": "transfer",
    "FitResult": "fit",
    "FitStatus": "fit",
    "check_fit_inputs": "fit",
    "fit_lighting": "fit",
    "viewer_page": "viewer",
    "write_viewer": "viewer",
    "photo_comparisons": "viewer",
}


__all__ = [
    "__version__",
    "InvlightError",
    "sh_basis",
    "sh_index",
    "sh_degree_order",
    "num_coefficients",
    "clamped_cosine_coefficient",
    "clamped_cosine_coefficients",
    "irradiance",
    "irradiance_coefficients",
    "irradiance_matrix",
    "irradiance_from_matrix",
    "irradiance_polynomial",
    "shade",
    "valid_normals",
    "FRAMES",
    "frame_matrix",
    "rotation_matrix",
    "sh_rotation_matrix",
    "rotate_coefficients",
    "change_frame",
    "read_coefficients",
    "write_coefficients",
    "to_convention",
    "from_convention",
    "ImageInfo",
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
    "FORMATS",
    "EnvironmentMap",
    "detect_format",
    "direction_to_pixel",
    "pixel_directions",
    "read_envmap",
    "resample",
    "solid_angles",
    "valid_pixels",
    "IrradianceError",
    "BruteForceSettings",
    "brute_force_irradiance",
    "brute_force_irradiance_map",
    "irradiance_error",
    "irradiance_map",
    "prefilter",
    "prefilter_weights",
    "window_coefficients",
    "window_factors",
    "Camera",
    "GBuffer",
    "load_mesh",
    "orthographic_camera",
    "perspective_camera",
    "render_normals",
    "sphere_normals",
    "vertex_irradiance",
    "vertex_shading",
    "render_image",
    "PinholeCamera",
    "read_cameras",
    "write_cameras",
    "mesh_normals",
    "depth_normals",
    "pixel_transfer",
    "FitResult",
    "FitStatus",
    "check_fit_inputs",
    "fit_lighting",
    "viewer_page",
    "write_viewer",
    "photo_comparisons",
]


# lazy_loader (scikit-image's): the one lazy-attribute mechanism of invlight and invlight.fit.
__getattr__ = lazy_loader.attach(
    __name__, submod_attrs={module: [n for n, m in _LAZY.items() if m == module] for module in set(_LAZY.values())})[0]


def __dir__():
    return sorted(set(globals()) | set(__all__))
