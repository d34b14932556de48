"""The public names of ``invlight``: the package's one export list.

At run time ``lazy_loader.attach_stub`` (``__init__.py``) reads the imports below and makes each
name an attribute loaded from its module on first use; ``__all__`` and ``dir()`` are these names.
Type checkers and the API reference read the file as the package's stub (``X as X``: a
re-export). A new public name is one line here.
"""

# the subpackages and modules, reachable as attributes before they are imported
# (``invlight.fit.fit_lighting`` after a bare ``import invlight``); not ``irradiance``, which is the
# function of that name (the module is ``import invlight.irradiance``)
from . import (
    batch as batch,
    cameras as cameras,
    capture as capture,
    color as color,
    convert as convert,
    envmap as envmap,
    errors as errors,
    fit as fit,
    frames as frames,
    geometry as geometry,
    interop as interop,
    io as io,
    lights as lights,
    photos as photos,
    prefiltering as prefiltering,
    refine as refine,
    render as render,
    sensor as sensor,
    sh as sh,
    synth as synth,
    transfer as transfer,
    viewer as viewer,
    vocabulary as vocabulary,
)
# errors
from .errors import (
    InvlightError as InvlightError,
)
# the forward model: the SH basis and Â_l
from .sh import (
    sh_basis as sh_basis,
    sh_index as sh_index,
    sh_degree_order as sh_degree_order,
    num_coefficients as num_coefficients,
    clamped_cosine_coefficient as clamped_cosine_coefficient,
    clamped_cosine_coefficients as clamped_cosine_coefficients,
)
# E(n), its quadratic form, shading
from .irradiance import (
    irradiance as irradiance,
    irradiance_coefficients as irradiance_coefficients,
    irradiance_matrix as irradiance_matrix,
    irradiance_from_matrix as irradiance_from_matrix,
    irradiance_polynomial as irradiance_polynomial,
    shade as shade,
    valid_normals as valid_normals,
)
# named frames, rotations
from .frames import (
    FRAMES as FRAMES,
    frame_matrix as frame_matrix,
    rotation_matrix as rotation_matrix,
    sh_rotation_matrix as sh_rotation_matrix,
    rotate_coefficients as rotate_coefficients,
    change_frame as change_frame,
)
# other tools' scalings
from .convert import (
    to_convention as to_convention,
    from_convention as from_convention,
)
# colour maths
from .color import (
    tonemap as tonemap,
    srgb_to_linear as srgb_to_linear,
    linear_to_srgb as linear_to_srgb,
)
# environment-map formats
from .envmap import (
    FORMATS as FORMATS,
    EnvironmentMap as EnvironmentMap,
    detect_format as detect_format,
    direction_to_pixel as direction_to_pixel,
    pixel_directions as pixel_directions,
    resample as resample,
    solid_angles as solid_angles,
    valid_pixels as valid_pixels,
)
# prefiltering (eq 10), irradiance maps, the brute-force reference
from .prefiltering import (
    IrradianceError as IrradianceError,
    BruteForceSettings as BruteForceSettings,
    brute_force_irradiance as brute_force_irradiance,
    brute_force_irradiance_map as brute_force_irradiance_map,
    irradiance_error as irradiance_error,
    irradiance_map as irradiance_map,
    prefilter as prefilter,
    prefilter_weights as prefilter_weights,
    window_coefficients as window_coefficients,
    window_factors as window_factors,
)
# the calibrated camera model
from .cameras import (
    PinholeCamera as PinholeCamera,
)
# files
from .io import (
    read_coefficients as read_coefficients,
    write_coefficients as write_coefficients,
    ImageInfo as ImageInfo,
    read_image as read_image,
    read_image_with_info as read_image_with_info,
    read_normal_map as read_normal_map,
    write_image as write_image,
    write_exr as write_exr,
    write_hdr as write_hdr,
    write_pfm as write_pfm,
    write_png as write_png,
    write_preview as write_preview,
    read_envmap as read_envmap,
    load_mesh as load_mesh,
    read_cameras as read_cameras,
    write_cameras as write_cameras,
)
# cameras and normals by ray casting
from .geometry import (
    Camera as Camera,
    GBuffer as GBuffer,
    orthographic_camera as orthographic_camera,
    perspective_camera as perspective_camera,
    render_normals as render_normals,
    sphere_normals as sphere_normals,
    vertex_irradiance as vertex_irradiance,
    vertex_shading as vertex_shading,
)
# rendering
from .render import (
    render_image as render_image,
)
# normals of a real capture
from .capture import (
    mesh_normals as mesh_normals,
    depth_normals as depth_normals,
)
# cast-shadow transfer
from .transfer import (
    pixel_transfer as pixel_transfer,
)
# the inverse problem
from .fit import (
    FitResult as FitResult,
    FitStatus as FitStatus,
    check_fit_inputs as check_fit_inputs,
    fit_lighting as fit_lighting,
)
from .lights import (
    SH as SH,
    Directional as Directional,
)
from .photos import (
    estimate_albedo as estimate_albedo,
)
# shading-based depth refinement (jax.grad through the fit)
from .refine import (
    refine_depth as refine_depth,
)
# the viewer page
from .viewer import (
    viewer_page as viewer_page,
    write_viewer as write_viewer,
    photo_comparisons as photo_comparisons,
)
