"""Normal maps of a real capture: from a mesh and calibrated cameras, a depth map, or a grey ball.

Three ways to the per-pixel normals that :func:`invlight.fit_lighting` needs:

- :func:`mesh_normals`: a mesh (scanned or modelled) seen by each camera of a capture
  (:class:`invlight.cameras.PinholeCamera`, e.g. from :func:`invlight.io.read_cameras`), by ray
  casting through :func:`invlight.geometry.render_normals`;
- :func:`depth_normals`: a depth map (an RGB-D sensor, a renderer, a multi-view-stereo depth
  map) back-projected through its camera, normals from the back-projected surface;
- :func:`sphere_normals_from_photo`: a sphere (a grey or white ball) whose outline is a circle in
  the photo, orthographic or perspective-correct.

Conventions (docs/conventions.md): normals are float32 unit vectors, (0, 0, 0) on the
background, never NaN; pixel (row i, column j) is sampled at its centre, which is the point
(u, v) = (j + ½, i + ½) in invlight's (COLMAP's) pixel coordinates (the upper-left pixel's
centre is (0.5, 0.5)). Depth is **z-depth**: the distance of a point along the camera's optical
axis (camera z in the OpenCV frame), not the distance along the ray; 0 on the background of a
depth this module returns, and 0, negative, NaN or Inf mark holes in a depth it reads.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, NamedTuple, Optional, Sequence

import numpy as np

from invlight.cameras import PinholeCamera
from invlight.errors import InvlightError, describe_shape
from invlight.geometry import check_mesh, load_mesh_or_primitive, render_normals
from invlight.io import collect_image_paths, image_size, match_images_to_cameras, read_cameras, read_depth_map
from invlight.transfer import LightVisibility, pixel_transfer

__all__ = [
    "CaptureNormals",
    "ImageNormals",
    "SphereNormals",
    "mesh_normals",
    "image_normals",
    "capture_source",
    "check_image_sizes",
    "depth_normals",
    "surface_normals",
    "sphere_normals_from_photo",
    "read_depth_map",
    "camera_label",
]


class CaptureNormals(NamedTuple):
    """Normal maps with their coverage and depth.

    Attributes
    ----------
    normals : (..., H, W, 3) float32
        World-frame unit normals; (0, 0, 0) on the background.
    mask : (..., H, W) bool
        True where the normal is valid.
    depth : (..., H, W) float32
        z-depth (along the camera's optical axis) of the surface; 0 on the background.
    """

    normals: np.ndarray
    mask: np.ndarray
    depth: np.ndarray


class ImageNormals(NamedTuple):
    """The normals (and cast-shadow transfer) of a capture's images, in the images' order.

    Attributes
    ----------
    paths : list of Path
        The image files, as :func:`invlight.io.collect_image_paths` lists them.
    normals : (N, H, W, 3) float32
        World-frame unit normals of image i's pixels; (0, 0, 0) on the background.
    transfer : (N, H, W, 9) float32 or None
        Transfer vectors with the mesh's visibility (:func:`invlight.transfer.pixel_transfer`),
        or None without ``shadow_samples``.
    cameras : list of int
        For image i, the index of its camera in the camera file.
    visibility : LightVisibility or None
        The visibility of distant lights from every pixel's point
        (:class:`invlight.transfer.LightVisibility`: the cast shadows of ``model=Directional()``),
        or None without ``visibility=True``.
    """

    paths: list
    normals: np.ndarray
    transfer: Optional[np.ndarray]
    cameras: list
    visibility: Optional[LightVisibility] = None


class SphereNormals(NamedTuple):
    """Normals of a ball in a photo.

    Attributes
    ----------
    normals : (H, W, 3) float32
        Unit normals in the frame stated by :func:`sphere_normals_from_photo`; 0 off the ball.
    mask : (H, W) bool
        True on the ball.
    """

    normals: np.ndarray
    mask: np.ndarray


def camera_label(index: int, name) -> str:
    """How messages name camera ``index`` (0-based) and its image: "camera 3 (image 'a.png')"."""
    return f"camera {index}" + (f" (image {name!r})" if name is not None else "")


def _split_cameras(cameras) -> tuple[list, list]:
    """(names, cameras) from a sequence of cameras or of (name, camera) pairs."""
    if cameras is None or isinstance(cameras, (str, bytes, Path)):
        raise InvlightError("cameras must be a sequence of cameras or of (image name, camera) pairs")
    if hasattr(cameras, "rays"):
        cameras = [cameras]
    names, result = [], []
    for index, entry in enumerate(cameras):
        if isinstance(entry, tuple) and len(entry) == 2 and hasattr(entry[1], "rays"):
            name, camera = entry
        else:
            name, camera = None, entry
        for attribute in ("rays", "width", "height", "eye", "basis"):
            if not hasattr(camera, attribute):
                raise InvlightError(f"{camera_label(index, name)} is a {type(camera).__name__}, "
                                    f"not a camera (it has no {attribute})")
        names.append(name)
        result.append(camera)
    if not result:
        raise InvlightError("cameras is empty: give at least one camera")
    return names, result


def mesh_normals(mesh, cameras, *, smooth: bool = True, engine: str = "auto",
                 progress: Callable[[int, int], None] | None = None) -> CaptureNormals:
    """The normals of ``mesh`` seen by every camera of a capture, by ray casting.

    Each pixel centre's ray (lens distortion undone for a
    :class:`~invlight.cameras.PinholeCamera`) is cast against the mesh with trimesh's engine
    (:func:`invlight.geometry.render_normals`): Embree when installed, else trimesh's numpy
    intersector.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        In the cameras' world frame; normals keep its orientation (outward for a watertight,
        consistently wound mesh).
    cameras : sequence of camera or of (str or None, camera)
        Cameras with ``rays()``, ``width``, ``height``, ``eye`` and ``basis()``:
        :class:`~invlight.cameras.PinholeCamera` or :class:`invlight.geometry.Camera`, or the
        (image name, camera) pairs that :func:`invlight.io.read_cameras` returns (names are
        used in messages). All must have the same image size, so that the maps stack; group
        cameras of different sizes and call once per group.
    smooth : bool, keyword-only
        Barycentric interpolation of the vertex normals (default) or face normals.
    engine : {"auto", "embree", "triangle"}, keyword-only
    progress : callable(done, total), optional, keyword-only
        Called after each camera.

    Returns
    -------
    CaptureNormals
        ``normals`` (N, H, W, 3) float32, ``mask`` (N, H, W) bool, ``depth`` (N, H, W)
        float32: z-depth along each camera's optical axis (``basis()[2]``, camera +z for a
        PinholeCamera; for an orthographic look-at camera the distance from its image plane),
        0 on the background. Map i is camera i's, in the order given.

    Raises
    ------
    InvlightError
        Cameras of different sizes; a camera that sees no part of the mesh (named by index and
        image name).
    """

    mesh = check_mesh(mesh)
    names, cameras = _split_cameras(cameras)
    size = (cameras[0].width, cameras[0].height)
    for index, (name, camera) in enumerate(zip(names, cameras)):
        if (camera.width, camera.height) != size:
            raise InvlightError(
                f"{camera_label(index, name)} is {camera.width}x{camera.height} but "
                f"{camera_label(0, names[0])} is {size[0]}x{size[1]}: normal maps of one call "
                f"must share a size (call once per image size)")
    count, (width, height) = len(cameras), size
    normals = np.zeros((count, height, width, 3), np.float32)
    mask = np.zeros((count, height, width), bool)
    depth = np.zeros((count, height, width), np.float32)
    for index, (name, camera) in enumerate(zip(names, cameras)):
        gbuffer = render_normals(mesh, camera, smooth=smooth, engine=engine)
        if not gbuffer.mask.any():
            raise InvlightError(
                f"{camera_label(index, name)} sees no part of the mesh (camera at "
                f"{np.round(np.asarray(camera.eye, np.float64), 4).tolist()} looking along "
                f"{np.round(camera.basis()[2], 4).tolist()}; mesh bounds "
                f"{np.round(np.asarray(mesh.bounds), 4).tolist()})")
        normals[index] = gbuffer.normals
        mask[index] = gbuffer.mask
        depth[index] = np.where(gbuffer.mask, gbuffer.depth, 0.0)
        if progress is not None:
            progress(index + 1, count)
    return CaptureNormals(normals, mask, depth)


def check_image_sizes(paths: Sequence, indices: Sequence[int], cameras, camera_file) -> None:
    """Each image ``paths[i]`` has the size of its camera ``cameras[indices[i]]``.

    Parameters
    ----------
    paths : sequence of str or Path
        Image files (only their headers are read).
    indices : sequence of int
        For image i, the index of its camera.
    cameras : sequence of (str or None, camera)
        As :func:`invlight.io.read_cameras` returns them.
    camera_file : str or Path
        The camera file (for messages).

    Raises
    ------
    InvlightError
        One line naming the image, both sizes and the camera.
    """
    for path, index in zip(paths, indices):
        name, camera = cameras[index]
        width, height = image_size(path)
        if (width, height) != (camera.width, camera.height):
            raise InvlightError(f"{path}: image is {width}x{height} but its camera "
                                f"({camera_label(index, name)} in {camera_file}) is "
                                f"{camera.width}x{camera.height}")


def image_normals(images: Sequence, mesh, cameras, *, smooth: bool = True,
                  shadow_samples: Optional[int] = None, order: int = 2, visibility: bool = False,
                  progress: Optional[Callable[[str, int, int], None]] = None) -> ImageNormals:
    """The normals of ``mesh`` in every image of a capture, through the camera that took it.

    What ``invlight fit IMAGES --mesh MESH --cameras FILE`` (and a batch manifest's ``mesh``
    and ``cameras`` columns) fit with: each image is matched to its camera by file name
    (:func:`invlight.io.match_images_to_cameras`), its size checked against the camera's
    (:func:`check_image_sizes`), and the mesh ray cast through each camera
    (:func:`mesh_normals`).

    Parameters
    ----------
    images : sequence of str or Path
        One folder (the capture: every camera's image must be in it, in sorted file-name
        order) or image files (a choice of the capture's images: each needs its camera, and
        the other cameras are left out).
    mesh : trimesh.Trimesh, str or Path
        The mesh, in the cameras' world frame, or a file or primitive name
        (:func:`invlight.geometry.load_mesh_or_primitive`).
    cameras : str or Path
        A COLMAP model folder (text or binary), a transforms.json or an OpenCV calibration
        (:func:`invlight.io.read_cameras`).
    smooth : bool, keyword-only
        Interpolated vertex normals (default), or face normals.
    shadow_samples : int, optional, keyword-only
        Also ray cast the transfer vectors of the mesh's cast shadows, with this many
        visibility rays per pixel (:func:`invlight.transfer.pixel_transfer`, its fixed seed).
    order : int, keyword-only
        SH order of the transfer vectors (``--light-order``): (order + 1)² entries per pixel.
    visibility : bool, keyword-only
        Also return the visibility of distant lights from each pixel's point
        (:class:`invlight.transfer.LightVisibility`), what ``fit_lighting(...,
        model=Directional(), visibility=...)`` re-casts at its light directions
        (``invlight fit --model directional --shadows``).
    progress : callable(stage, done, total), optional, keyword-only
        Called after each camera; ``stage`` is ``"normals"``, then ``"shadows"``.

    Returns
    -------
    ImageNormals
        ``paths``, ``normals`` (N, H, W, 3), ``transfer`` (N, H, W, (order + 1)²) or None, ``cameras``,
        ``visibility`` (a LightVisibility, or None).

    Raises
    ------
    InvlightError
        An image without a camera, a camera of the folder without its image, an image of
        another size than its camera, a camera that sees no part of the mesh, a bad file.
    """
    sources = [Path(source) for source in ([images] if isinstance(images, (str, Path)) else images)]
    if shadow_samples is not None and (isinstance(shadow_samples, bool) or not isinstance(shadow_samples, (int, np.integer))
                                       or shadow_samples < 1):
        raise InvlightError(f"shadow_samples must be a positive integer; got {shadow_samples!r}")
    paths = collect_image_paths(sources)
    views = read_cameras(cameras)
    folder = len(sources) == 1 and sources[0].is_dir()
    indices = match_images_to_cameras(paths, views, camera_file=cameras, require_all=folder,
                                      images_label=f"the images in {sources[0]}" if folder
                                      else "the image files given")
    check_image_sizes(paths, indices, views, cameras)
    surface = mesh if hasattr(mesh, "faces") else load_mesh_or_primitive(mesh)
    chosen = [views[i] for i in indices]
    normals = mesh_normals(surface, chosen, smooth=smooth,
                           progress=None if progress is None else lambda done, total: progress("normals", done, total))
    if shadow_samples is None and not visibility:
        return ImageNormals(paths, normals.normals, None, list(indices))
    transfer = []

    def gbuffers():
        """One camera's GBuffer at a time (memory): mesh_normals keeps only the normals, and
        shadows need each pixel's point and face."""
        for done, (_, camera) in enumerate(chosen):
            gbuffer = render_normals(surface, camera, smooth=smooth)
            if shadow_samples is not None:
                transfer.append(pixel_transfer(surface, gbuffer, samples=int(shadow_samples), order=order))
                if progress is not None:
                    progress("shadows", done + 1, len(chosen))
            yield gbuffer

    lights = LightVisibility(surface, gbuffers()) if visibility else None
    if not visibility:
        for _ in gbuffers():
            pass
    return ImageNormals(paths, normals.normals, np.stack(transfer) if transfer else None, list(indices), lights)


def capture_source(mesh, cameras, *, smooth: bool = True, shadow_samples: Optional[int] = None,
                   visibility: bool = False) -> dict:
    """The ``"source"`` entries of a coefficient file fitted from a mesh and cameras.

    Parameters
    ----------
    mesh : str or Path
    cameras : str or Path
    smooth, shadow_samples, visibility : as for :func:`image_normals`

    Returns
    -------
    dict
        ``mesh``, ``cameras``, ``normals`` (which normals) and ``shadows`` (None without).
    """
    return {"mesh": str(mesh), "cameras": str(cameras),
            "normals": "interpolated vertex normals" if smooth else "face normals",
            "shadows": "visibility of each light, ray cast along its fitted direction" if visibility
            else None if shadow_samples is None else f"transfer vectors, {shadow_samples} rays per pixel"}


def _intrinsics_camera(intrinsics, width: int, height: int, what: str):
    """A PinholeCamera (identity pose) from (fx, fy, cx, cy), or the camera itself."""

    if hasattr(intrinsics, "rays"):
        return intrinsics
    try:
        values = [float(v) for v in intrinsics]
    except (TypeError, ValueError):
        values = []
    if len(values) != 4:
        raise InvlightError(f"{what} must be a camera or four numbers (fx, fy, cx, cy); got "
                            f"{intrinsics!r}")
    fx, fy, cx, cy = values
    return PinholeCamera(fx=fx, fy=fy, cx=cx, cy=cy, width=width, height=height)


def depth_normals(depth, camera, *, max_relative_jump: float = 0.05, grow: int = 1,
                  one_sided: bool = False) -> CaptureNormals:
    """Normals of the surface a depth map sees, by back-projection and finite differences.

    Each pixel centre is back-projected along its camera ray (lens distortion undone) to the
    point at the given z-depth; the normal is the cross product of the central differences of
    those points along the image rows and columns, oriented towards camera
    (:func:`surface_normals`, the one rule, shared with :mod:`invlight.refine`). A pixel
    whose left or right (upper or lower) neighbour is missing is background by default: a
    one-sided difference there is first-order and at a silhouette, where the surface is seen
    edge-on, it is off by degrees (``one_sided=True`` keeps such pixels). The normal is in
    the world frame when ``camera`` has a pose (a :class:`~invlight.cameras.PinholeCamera`
    from a camera file), else in the OpenCV camera frame (x right, y down, z forward).

    Holes (depth 0, negative, NaN or Inf) are background. So are depth discontinuities
    (occlusion boundaries, where finite differences would join a foreground and a background
    surface): two neighbouring pixels whose depths differ by more than ``max_relative_jump``
    times the smaller one are both marked, and the marks are grown by ``grow`` pixels
    (``skimage.morphology.dilation``).

    Parameters
    ----------
    depth : (H, W) float
        z-depth, the distance along the optical axis (camera z), not along the ray.
    camera : PinholeCamera, invlight.geometry.Camera or (fx, fy, cx, cy)
        Four numbers are a distortion-free pinhole camera at the origin (identity pose),
        principal point in invlight's pixel coordinates (the upper-left pixel's centre is
        (0.5, 0.5); OpenCV's cx is this one − ½). A look-at camera's depth is measured along
        its view axis from its eye (as :func:`invlight.geometry.render_normals` gives it).
    max_relative_jump : float, keyword-only
        Discontinuity threshold, > 0. The default (5%) keeps a surface seen at up to about
        85° from its normal at a pixel footprint of 1/200 of the depth, and cuts any jump
        between objects more than 5% apart.
    grow : int, keyword-only
        How many pixels around a discontinuity are background too (≥ 0).
    one_sided : bool, keyword-only
        Use a one-sided difference where a pixel has only one neighbour along an axis,
        instead of making it background.

    Returns
    -------
    CaptureNormals
        ``normals`` (H, W, 3) float32, ``mask`` (H, W) bool, ``depth`` (H, W) float32 (the
        input where the normal is valid, 0 elsewhere).

    Raises
    ------
    InvlightError
        Wrong shape, a depth map of another size than the camera, no finite positive depth,
        no pixel with a normal.
    """
    import jax
    from skimage.morphology import dilation

    depth = np.asarray(depth)
    if depth.ndim == 3 and depth.shape[-1] == 1:
        depth = depth[..., 0]
    if depth.ndim != 2:
        raise InvlightError(f"depth must have shape (H, W); got {describe_shape(depth.shape)}")
    if not np.issubdtype(depth.dtype, np.number) or np.issubdtype(depth.dtype, np.complexfloating):
        raise InvlightError(f"depth must hold real numbers; got dtype {depth.dtype}")
    if not (math.isfinite(max_relative_jump) and max_relative_jump > 0):
        raise InvlightError(f"max_relative_jump must be > 0; got {max_relative_jump!r}")
    if isinstance(grow, bool) or int(grow) != grow or grow < 0:
        raise InvlightError(f"grow must be a non-negative integer; got {grow!r}")
    height, width = depth.shape
    camera = _intrinsics_camera(camera, width, height, "camera")
    if (camera.width, camera.height) != (width, height):
        raise InvlightError(f"depth map is {width}x{height} but its camera is "
                            f"{camera.width}x{camera.height}")
    z = depth.astype(np.float64)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z) & (z > 0)
    if not valid.any():
        raise InvlightError(f"depth map has no finite positive depth (all {width}x{height} "
                            f"pixels are 0, negative, NaN or Inf)")
    z = np.where(valid, z, 0.0)

    # Discontinuities: |z_a − z_b| > jump · min(z_a, z_b) between valid neighbours.
    edge = np.zeros_like(valid)
    for axis in (0, 1):
        a = [slice(None)] * 2
        b = [slice(None)] * 2
        a[axis], b[axis] = slice(None, -1), slice(1, None)
        a, b = tuple(a), tuple(b)
        both = valid[a] & valid[b]
        jump = both & (np.abs(z[a] - z[b]) > max_relative_jump * np.minimum(z[a], z[b]))
        edge[a] |= jump
        edge[b] |= jump
    if grow and edge.any():
        edge = dilation(edge, np.ones((2 * grow + 1,) * 2, bool))
    valid &= ~edge

    origins, directions = camera.rays()
    forward = np.asarray(camera.basis()[2], np.float64)
    along = directions @ forward  # cosine of each ray with the optical axis
    with np.errstate(divide="ignore", invalid="ignore"):
        distance = np.where(valid, z / along, 0.0)
    points = origins + distance[..., None] * directions

    with jax.enable_x64(True):  # the shared rule, in float64 as the points are
        normals, good = surface_normals(points, valid, directions, one_sided=one_sided)
        normals, good = np.asarray(normals), np.asarray(good)
    if not good.any():
        raise InvlightError(f"depth map gives no normal: no pixel has a valid neighbour along "
                            f"both image axes ({int(valid.sum())} valid depths after removing "
                            f"discontinuities)")
    return CaptureNormals(normals.astype(np.float32), good,
                          np.where(good, depth, 0.0).astype(np.float32))


def surface_normals(points, valid, directions, *, one_sided: bool = False):
    """Normals of a surface sampled on the pixel grid: the one finite-difference rule.

    The rule of :func:`depth_normals` (and so of ``invlight normals --depth`` and ``invlight
    refine``), written once in ``jax.numpy`` so that it is traceable and differentiable w.r.t.
    ``points`` (``jax.grad``, ``jax.jit``; :mod:`invlight.refine` differentiates through it).
    The tangent along the image rows (downwards) and along the columns (to the right) is the
    central difference of the neighbouring points, ``p[i+1] − p[i−1]``; where only one
    neighbour is valid it is the one-sided difference with ``one_sided=True``, else the pixel has
    no normal. The normal is rows × columns, normalised and turned against the viewing direction
    (towards the camera).

    Parameters
    ----------
    points : (H, W, 3) float
        The surface point each pixel sees (any value where ``valid`` is False).
    valid : (H, W) bool
        Pixels with a point (not a hole, not a discontinuity).
    directions : (H, W, 3) float
        Each pixel's viewing direction (from the camera into the scene); only its sign against
        the normal is used.
    one_sided : bool, keyword-only
        One-sided differences where a pixel has a neighbour on one side only along an axis.

    Returns
    -------
    normals : (H, W, 3) jax array
        Unit normals of the dtype of ``points``, (0, 0, 0) where ``good`` is False.
    good : (H, W) bool jax array
        Pixels with a normal: valid, a difference along both axes, a non-degenerate cross product.
    """
    import jax.numpy as jnp
    from jax import lax

    points = jnp.asarray(points)
    valid = jnp.asarray(valid, bool)
    directions = jnp.asarray(directions)

    def length(vectors):
        # |v| with a finite gradient at v = 0 (the background's zero vectors)
        square = jnp.sum(vectors * vectors, axis=-1)
        return jnp.where(square > 0, jnp.sqrt(jnp.where(square > 0, square, 1.0)), 0.0)

    def difference(axis: int):
        """Central difference of the points along ``axis``, one-sided where needed."""
        size = valid.shape[axis]
        padded_valid = jnp.pad(valid, [(1, 1) if k == axis else (0, 0) for k in range(2)])
        padded = jnp.pad(points, [(1, 1) if k == axis else (0, 0) for k in range(3)])
        before_ok = lax.slice_in_dim(padded_valid, 0, size, axis=axis)
        after_ok = lax.slice_in_dim(padded_valid, 2, size + 2, axis=axis)
        before = lax.slice_in_dim(padded, 0, size, axis=axis)
        after = lax.slice_in_dim(padded, 2, size + 2, axis=axis)
        central = before_ok & after_ok
        result = jnp.where(central[..., None], after - before,
                           jnp.where(after_ok[..., None], after - points,
                                     jnp.where(before_ok[..., None], points - before, 0.0)))
        return result, valid & ((before_ok | after_ok) if one_sided else central)

    along_rows, ok_rows = difference(0)  # downwards in the image (OpenCV +y)
    along_columns, ok_columns = difference(1)  # to the right (OpenCV +x)
    normals = jnp.cross(along_rows, along_columns)  # +y × +x = −z: towards the camera
    size = length(normals)
    scale = jnp.where(valid, length(along_rows) * length(along_columns), 0.0)
    good = ok_rows & ok_columns & (size > 1e-12 * scale) & (size > 0)
    normals = jnp.where(good[..., None], normals / jnp.where(size > 0, size, 1.0)[..., None], 0.0)
    # Towards the camera: against the viewing ray (a mirrored pixel grid flips the cross product).
    flip = jnp.sum(normals * directions, axis=-1) > 0
    return jnp.where(flip[..., None], -normals, normals), good


def _positive_size(size, what: str = "size") -> tuple[int, int]:
    try:
        width, height = size
        if (isinstance(width, bool) or isinstance(height, bool) or int(width) != width
                or int(height) != height):
            raise ValueError
        width, height = int(width), int(height)
    except (TypeError, ValueError):
        raise InvlightError(f"{what} must be two positive integers (width, height); got {size!r}") from None
    if width < 1 or height < 1:
        raise InvlightError(f"{what} must be two positive integers (width, height); got {size!r}")
    return width, height


def sphere_normals_from_photo(center_xy, radius_px: float, *, size=None, intrinsics=None,
                              samples: int = 720) -> SphereNormals:
    """Normals of a ball whose outline in a photo is the circle (``center_xy``, ``radius_px``).

    **Orthographic** (``intrinsics=None``): pixel centre (x, y) inside the circle has normal
    ((x − cx)/r, −(y − cy)/r, √(1 − …)), the distant-camera approximation.

    **Perspective-correct** (``intrinsics`` given): the rays through the circle's outline form
    the silhouette cone of the ball; its axis a (the direction of the ball's centre) and
    half-angle α are the least-squares fit of a · d = cos α over ``samples`` outline rays
    (exact when the outline is the true image of a sphere, which is a circle only for a ball
    on the optical axis of a camera with fx = fy and no distortion; elsewhere the outline is
    an ellipse, and a circle fitted to it gives a cone close to the true one). The ball is
    then the sphere of radius R = 1 centred at distance 1/sin α along a (normals do not
    depend on its scale); each pixel ray (lens distortion undone) is intersected with it and
    the normal is (hit − centre)/R.

    Frames: the **viewer frame**, x right, y up, z towards the viewer (OpenGL's camera frame),
    when ``intrinsics`` is None or four numbers; the **world frame** when ``intrinsics`` is a
    :class:`~invlight.cameras.PinholeCamera` (its pose maps the OpenCV camera frame to the
    world). Lighting fitted to viewer-frame normals is in the viewer frame.

    Parameters
    ----------
    center_xy : (2,) float
        Circle centre (x, y) in invlight's pixel coordinates: x to the right, y down, the
        upper-left pixel's centre at (0.5, 0.5) (a pixel at column j, row i is at (j + ½, i + ½)).
    radius_px : float
        Circle radius in pixels, > 0.
    size : (int, int), optional, keyword-only
        Image (width, height). Required unless ``intrinsics`` is a camera (then it must match).
    intrinsics : PinholeCamera or (fx, fy, cx, cy), optional, keyword-only
        Four numbers are a distortion-free camera; cx, cy in the pixel coordinates above.
    samples : int, keyword-only
        Outline rays for the cone fit (perspective only).

    Returns
    -------
    SphereNormals
        ``normals`` (H, W, 3) float32 (0 off the ball), ``mask`` (H, W) bool.

    Raises
    ------
    InvlightError
        Bad numbers; a circle the camera cannot see as a ball (its cone would be 90° wide or
        more); a ball that covers no pixel centre.
    """
    try:
        cx, cy = (float(v) for v in center_xy)
        radius = float(radius_px)
    except (TypeError, ValueError):
        raise InvlightError(f"sphere centre must be two numbers (x, y) and its radius a number; "
                            f"got {center_xy!r} and {radius_px!r}") from None
    if not (math.isfinite(cx) and math.isfinite(cy)):
        raise InvlightError(f"sphere centre must be finite; got {center_xy!r}")
    if not (math.isfinite(radius) and radius > 0):
        raise InvlightError(f"sphere radius must be > 0 pixels; got {radius_px!r}")
    camera = None
    if intrinsics is not None and hasattr(intrinsics, "rays"):
        camera = intrinsics
        if size is not None and _positive_size(size) != (camera.width, camera.height):
            raise InvlightError(f"size {tuple(size)} differs from the camera's "
                                f"{camera.width}x{camera.height}")
        width, height = camera.width, camera.height
    else:
        if size is None:
            raise InvlightError("size (width, height) is required unless intrinsics is a camera")
        width, height = _positive_size(size)
        if intrinsics is not None:
            camera = _intrinsics_camera(intrinsics, width, height, "intrinsics")
    if camera is None:
        x, y = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
        u, v = (x - cx) / radius, -(y - cy) / radius
        rho2 = u * u + v * v
        mask = rho2 <= 1.0
        normals = np.stack([u, v, np.sqrt(np.clip(1.0 - rho2, 0.0, None))], axis=-1)
    else:
        if not hasattr(camera, "pixel_rays"):
            raise InvlightError("intrinsics must be a PinholeCamera or (fx, fy, cx, cy)")
        if isinstance(samples, bool) or int(samples) != samples or samples < 8:
            raise InvlightError(f"samples must be an integer ≥ 8; got {samples!r}")
        angle = 2.0 * math.pi * (np.arange(int(samples)) + 0.5) / int(samples)
        outline = np.stack([cx + radius * np.cos(angle), cy + radius * np.sin(angle)], axis=-1)
        rotation = np.asarray(camera.R, np.float64)
        # Work in the OpenCV camera frame: rays in world are Rᵀ d_cam, so d_cam = R d_world.
        rays = camera.pixel_rays(outline) @ rotation.T
        # a/cos α solves rays · b = 1 in the least-squares sense (exact for a circular cone).
        b, *_ = np.linalg.lstsq(rays, np.ones(len(rays)), rcond=None)
        cos_alpha = 1.0 / float(np.linalg.norm(b))
        axis = b * cos_alpha
        if not (0.0 < cos_alpha < 1.0) or axis[2] <= 0:
            raise InvlightError(f"the circle centre ({cx:g}, {cy:g}), radius {radius:g} px is "
                                f"not the outline of a ball in front of this camera")
        sin_alpha = math.sqrt(1.0 - cos_alpha * cos_alpha)
        centre = axis / sin_alpha  # unit sphere, |centre| = 1/sin α
        _, directions = camera.rays()
        directions = directions @ rotation.T
        b = directions @ centre
        discriminant = b * b - (centre @ centre - 1.0)
        mask = discriminant >= 0
        t = b - np.sqrt(np.where(mask, discriminant, 0.0))
        normals = t[..., None] * directions - centre
        if intrinsics is camera:
            normals = normals @ rotation  # Rᵀ n: OpenCV camera frame → world
        else:
            normals = normals * np.array([1.0, -1.0, -1.0])  # → viewer frame (x right, y up)
    if not mask.any():
        raise InvlightError(f"the ball (centre ({cx:g}, {cy:g}), radius {radius:g} px) covers no "
                            f"pixel centre of the {width}x{height} image")
    length = np.linalg.norm(normals, axis=-1, keepdims=True)
    normals = np.where(mask[..., None], normals / np.where(length > 0, length, 1.0), 0.0)
    return SphereNormals(normals.astype(np.float32), mask)


