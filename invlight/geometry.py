"""Geometry to normals: cameras, analytic spheres, meshes, and per-vertex shading.

A :class:`Camera` (orthographic or perspective, look-at, image size) turns pixels into rays;
:func:`sphere_normals` intersects them with an analytic sphere, :func:`render_normals` with a
trimesh mesh through trimesh's ray engine (Embree when ``embreex`` is installed, trimesh's
pure-numpy triangle intersector otherwise). Both return a :class:`GBuffer`: world-space unit
normals (H, W, 3) float32 with zero normals on the background (docs/conventions.md), a mask, the
depth along the view axis and the hit points.

Pixel (row i, column j) is sampled at its centre (i + ½, j + ½); row 0 is the top of the image.
For a camera looking along ``forward`` with ``up`` projected to the image's up direction, image
right is ``forward × up``.

:func:`vertex_irradiance` and :func:`vertex_shading` are the paper's per-vertex procedural
shading; :func:`export_shaded_mesh` writes the result as a coloured PLY or GLB.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np

from invlight.color import linear_to_srgb, srgb_to_linear
from invlight.errors import InvlightError, describe_shape, plain_numbers
from invlight.io import check_mesh_output, load_mesh, write_mesh
from invlight.irradiance import irradiance, shade
# PRIMITIVES: the names primitive() accepts; PROJECTIONS: Camera's (plain Python, read by the CLI at start-up).
from invlight.vocabulary import PRIMITIVES, PROJECTIONS

__all__ = [
    "Camera",
    "GBuffer",
    "orthographic_camera",
    "perspective_camera",
    "orbit_cameras",
    "camera_from_dict",
    "sphere_normals",
    "render_normals",
    "ray_intersector",
    "ChunkedIntersector",
    "ENGINES",
    "primitive",
    "PRIMITIVES",
    "load_mesh",
    "load_mesh_or_primitive",
    "surface_albedo",
    "vertex_irradiance",
    "vertex_shading",
    "export_shaded_mesh",
]



def _vector(name: str, value) -> np.ndarray:
    array = np.asarray(value, dtype=np.float64)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise InvlightError(f"{name} must be 3 finite numbers (x, y, z); got {value!r}")
    return array


@dataclasses.dataclass(frozen=True)
class Camera:
    """A pinhole (perspective) or orthographic camera looking from ``eye`` at ``target``.

    Attributes
    ----------
    eye, target, up : (3,) float
        World-space position, the point looked at, and the approximate up direction (it is
        made orthogonal to the view direction; it must not be parallel to it).
    width, height : int
        Image size in pixels.
    projection : {"orthographic", "perspective"}
    view_height : float
        Orthographic only: the height of the view in world units (its width is
        ``view_height · width / height``).
    fov : float
        Perspective only: the vertical field of view in degrees, in (0, 180).
    """

    eye: tuple
    target: tuple = (0.0, 0.0, 0.0)
    up: tuple = (0.0, 0.0, 1.0)
    width: int = 128
    height: int = 128
    projection: str = "orthographic"
    view_height: float = 2.2
    fov: float = 40.0

    def __post_init__(self):
        eye = _vector("eye", self.eye)
        target = _vector("target", self.target)
        up = _vector("up", self.up)
        object.__setattr__(self, "eye", tuple(float(v) for v in eye))
        object.__setattr__(self, "target", tuple(float(v) for v in target))
        object.__setattr__(self, "up", tuple(float(v) for v in up))
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise InvlightError(f"camera {name} must be a positive integer; got {value!r}")
            object.__setattr__(self, name, int(value))
        if self.projection not in PROJECTIONS:
            raise InvlightError(
                f"camera projection must be one of {', '.join(PROJECTIONS)}; got {self.projection!r}"
            )
        if not (math.isfinite(self.view_height) and self.view_height > 0):
            raise InvlightError(f"camera view_height must be > 0; got {self.view_height!r}")
        if not (math.isfinite(self.fov) and 0 < self.fov < 180):
            raise InvlightError(f"camera fov must be in (0, 180) degrees; got {self.fov!r}")
        forward = target - eye
        if np.linalg.norm(forward) == 0:
            raise InvlightError(f"camera eye and target must differ; both are {plain_numbers(eye)}")
        forward = forward / np.linalg.norm(forward)
        if np.linalg.norm(np.cross(forward, up)) < 1e-6 * max(np.linalg.norm(up), 1e-300):
            raise InvlightError(
                f"camera up {plain_numbers(up)} must not be parallel to the view direction "
                f"{plain_numbers(np.round(forward, 6))}"
            )

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, up, forward): the camera's orthonormal axes in the world frame, float64."""
        eye, target, up = (np.asarray(v, np.float64) for v in (self.eye, self.target, self.up))
        forward = (target - eye) / np.linalg.norm(target - eye)
        right = np.cross(forward, up)
        right /= np.linalg.norm(right)
        return right, np.cross(right, forward), forward

    def rays(self) -> tuple[np.ndarray, np.ndarray]:
        """Ray origins and unit directions through every pixel centre.

        Returns
        -------
        origins : (H, W, 3) float64
        directions : (H, W, 3) float64
        """
        right, up, forward = self.basis()
        aspect = self.width / self.height
        u = (2.0 * (np.arange(self.width) + 0.5) / self.width - 1.0) * aspect
        v = 1.0 - 2.0 * (np.arange(self.height) + 0.5) / self.height
        u, v = np.meshgrid(u, v)  # (H, W): columns vary along u, rows along v
        eye = np.asarray(self.eye, np.float64)
        if self.projection == "orthographic":
            half = 0.5 * self.view_height
            origins = eye + half * (u[..., None] * right + v[..., None] * up)
            directions = np.broadcast_to(forward, origins.shape).copy()
        else:
            half = math.tan(math.radians(self.fov) / 2)
            directions = forward + half * (u[..., None] * right + v[..., None] * up)
            directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
            origins = np.broadcast_to(eye, directions.shape).copy()
        return origins, directions

    def to_dict(self) -> dict:
        """A JSON-serialisable description (for dataset metadata); inverse of
        :func:`camera_from_dict`."""
        return dataclasses.asdict(self) | {"eye": list(self.eye), "target": list(self.target),
                                           "up": list(self.up)}


def camera_from_dict(document: dict) -> Camera:
    """The :class:`Camera` described by ``document`` (as written by :meth:`Camera.to_dict`)."""
    names = {field.name for field in dataclasses.fields(Camera)}
    unknown = set(document) - names
    if unknown:
        raise InvlightError(f"camera has unknown entries {sorted(unknown)}; expected {sorted(names)}")
    return Camera(**document)


def orthographic_camera(eye, *, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0), width=128,
                        height=None, view_height=2.2) -> Camera:
    """An orthographic camera at ``eye`` looking at ``target``; ``height`` defaults to ``width``.

    Parameters
    ----------
    eye, target, up : (3,) float
        Position, the point looked at, the approximate up direction (see :class:`Camera`).
    width, height : int, keyword-only
        Image size in pixels.
    view_height : float, keyword-only
        Height of the view in world units.
    """
    return Camera(eye=tuple(eye), target=tuple(target), up=tuple(up), width=width,
                  height=width if height is None else height, projection="orthographic",
                  view_height=float(view_height))


def perspective_camera(eye, *, target=(0.0, 0.0, 0.0), up=(0.0, 0.0, 1.0), width=128,
                       height=None, fov=40.0) -> Camera:
    """A perspective camera at ``eye`` looking at ``target`` with vertical field of view ``fov``
    degrees; ``height`` defaults to ``width``.

    Parameters
    ----------
    eye, target, up : (3,) float
        Position, the point looked at, the approximate up direction (see :class:`Camera`).
    width, height : int, keyword-only
        Image size in pixels.
    fov : float, keyword-only
        Vertical field of view in degrees.
    """
    return Camera(eye=tuple(eye), target=tuple(target), up=tuple(up), width=width,
                  height=width if height is None else height, projection="perspective",
                  fov=float(fov))


def orbit_cameras(directions, *, distance=4.0, target=(0.0, 0.0, 0.0), width=128, height=None,
                  projection="orthographic", view_height=2.2, fov=40.0) -> list[Camera]:
    """Cameras at ``target + distance · d`` looking at ``target``, one per direction ``d``.

    The up vector is +z, or +y for a view within 0.1° of the pole (where +z would be parallel
    to the view direction).

    Parameters
    ----------
    directions : (N, 3) float
        View positions relative to ``target`` (normalised here).
    """
    directions = np.asarray(directions, dtype=np.float64)
    if directions.ndim != 2 or directions.shape[1] != 3:
        raise InvlightError(f"directions must have shape (N, 3); got {describe_shape(directions.shape)}")
    lengths = np.linalg.norm(directions, axis=1)
    if not np.all(np.isfinite(lengths)) or np.any(lengths == 0):
        raise InvlightError("directions must be finite and non-zero")
    target = _vector("target", target)
    cameras = []
    for direction in directions / lengths[:, None]:
        up = (0.0, 1.0, 0.0) if abs(direction[2]) > math.cos(math.radians(0.1)) else (0.0, 0.0, 1.0)
        cameras.append(Camera(eye=tuple(target + distance * direction), target=tuple(target), up=up,
                              width=width, height=width if height is None else height,
                              projection=projection, view_height=float(view_height), fov=float(fov)))
    return cameras


class GBuffer(NamedTuple):
    """What a camera sees of a surface, per pixel.

    Attributes
    ----------
    normals : (H, W, 3) float32
        World-space unit normals; (0, 0, 0) on the background.
    mask : (H, W) bool
        True where a ray hit the surface.
    depth : (H, W) float32
        Distance of the hit point from the eye along the view axis; +inf on the background.
    points : (H, W, 3) float64
        World-space hit points (0 on the background); float64 so that shadow rays can start
        a tiny, scale-relative offset away from the surface.
    face_index : (H, W) int64
        The mesh face hit (-1 on the background, and everywhere for an analytic sphere).
    """

    normals: np.ndarray
    mask: np.ndarray
    depth: np.ndarray
    points: np.ndarray
    face_index: np.ndarray


def _gbuffer(camera: Camera, hit, points, normals, face_index) -> GBuffer:
    shape = (camera.height, camera.width)
    _, _, forward = camera.basis()
    full_points = np.zeros(shape + (3,), np.float64)
    full_normals = np.zeros(shape + (3,), np.float32)
    depth = np.full(shape, np.inf, np.float32)
    faces = np.full(shape, -1, np.int64)
    full_points[hit] = points
    full_normals[hit] = normals.astype(np.float32)
    depth[hit] = ((points - np.asarray(camera.eye)) @ forward).astype(np.float32)
    faces[hit] = face_index
    return GBuffer(full_normals, hit, depth, full_points, faces)


def sphere_normals(camera: Camera, *, center=(0.0, 0.0, 0.0), radius: float = 1.0) -> GBuffer:
    """Normals of an analytic sphere seen by ``camera``: exact ray–sphere intersection.

    Parameters
    ----------
    camera : Camera
    center : (3,) float, keyword-only
    radius : float, keyword-only

    Returns
    -------
    GBuffer
        ``face_index`` is -1 everywhere.
    """
    center = _vector("center", center)
    if not (math.isfinite(radius) and radius > 0):
        raise InvlightError(f"radius must be > 0; got {radius!r}")
    origins, directions = camera.rays()
    offset = origins - center
    # |o + t d - c|² = r² with |d| = 1: t² + 2 b t + c = 0
    b = np.sum(offset * directions, axis=-1)
    c = np.sum(offset * offset, axis=-1) - radius * radius
    discriminant = b * b - c
    hit = discriminant > 0
    root = np.sqrt(np.where(hit, discriminant, 0.0))
    near = -b - root
    far = -b + root
    # The nearest intersection in front of the eye (an eye inside the sphere sees its inside).
    t = np.where(near > 0, near, far)
    hit &= t > 0
    points = origins[hit] + t[hit, None] * directions[hit]
    normals = (points - center) / radius
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    return _gbuffer(camera, hit, points, normals, np.full(points.shape[0], -1))


ENGINES = ("auto", "embree", "triangle")


class ChunkedIntersector:
    """trimesh's pure-numpy intersector, fed at most :attr:`RAYS_PER_CALL` rays per call (what
    :func:`ray_intersector` returns for ``engine="triangle"``).

    ``ray_triangle`` builds arrays of (ray, candidate triangle) pairs for all rays at once: a
    few hundred thousand rays against a mesh of thousands of faces take gigabytes (a 24 GB
    machine ran out of memory in the test suite). Chunks keep it to tens of megabytes; the
    results are the same, call by call.
    """

    RAYS_PER_CALL = 8192

    def __init__(self, intersector):
        self.ray_intersector = intersector

    def _chunked(self, method, origins, directions):
        origins = np.asarray(origins)
        directions = np.asarray(directions)
        parts = [
            np.asarray(method(origins[start : start + self.RAYS_PER_CALL], directions[start : start + self.RAYS_PER_CALL]))
            for start in range(0, len(origins), self.RAYS_PER_CALL)
        ]
        return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)

    def intersects_first(self, origins, directions):
        return self._chunked(self.ray_intersector.intersects_first, origins, directions)

    def intersects_any(self, origins, directions):
        return self._chunked(self.ray_intersector.intersects_any, origins, directions).astype(bool)


def _has_embree() -> bool:
    try:
        import trimesh.ray.ray_pyembree  # noqa: F401
    except ImportError:
        return False
    from trimesh.ray import has_embree

    return bool(has_embree)


def ray_intersector(mesh, engine: str):
    """A trimesh ray intersector for ``mesh``: Embree when ``engine`` is "embree" (or "auto" and
    embreex is installed), else trimesh's numpy engine fed in chunks of 8192 rays.

    The Embree intersector is the mesh's own (``mesh.ray``, kept in the mesh's cache until the
    mesh changes), so that its scene, a few hundred milliseconds to build for 10⁵ faces, is
    built once per mesh rather than once per call (per camera in
    :func:`invlight.capture.mesh_normals`).
    """
    if engine not in ENGINES:
        raise InvlightError(f"engine must be one of {', '.join(ENGINES)}; got {engine!r}")
    if engine == "embree" or (engine == "auto" and _has_embree()):
        try:
            from trimesh.ray.ray_pyembree import RayMeshIntersector
        except ImportError:
            raise InvlightError("engine 'embree' needs the embreex package (pip install embreex)") from None
        own = getattr(mesh, "ray", None)
        return own if isinstance(own, RayMeshIntersector) else RayMeshIntersector(mesh)
    from trimesh.ray.ray_triangle import RayMeshIntersector

    return ChunkedIntersector(RayMeshIntersector(mesh))


def check_mesh(mesh, name: str = "mesh"):
    """Return ``mesh`` if it is a trimesh.Trimesh with faces and finite vertices; else raise."""
    import trimesh

    if not isinstance(mesh, trimesh.Trimesh):
        raise InvlightError(f"{name} must be a trimesh.Trimesh; got {type(mesh).__name__}")
    if len(mesh.faces) == 0:
        raise InvlightError(f"{name} has no faces")
    if not np.all(np.isfinite(mesh.vertices)):
        raise InvlightError(f"{name} has vertices that are NaN or Inf")
    return mesh


def render_normals(mesh, camera: Camera, *, smooth: bool = True, engine: str = "auto") -> GBuffer:
    """Per-pixel world-space normals of ``mesh`` seen by ``camera``, by ray casting.

    The first hit of each pixel's ray comes from trimesh's ray engine; the hit point is then
    recomputed in float64 on the hit face's plane (Embree works in float32), and the normal is
    the barycentric interpolation of the face's vertex normals (``smooth=True``, shading
    normals) or the face normal (``smooth=False``). Normals keep the mesh's orientation (outward
    for a watertight, consistently wound mesh).

    Parameters
    ----------
    mesh : trimesh.Trimesh
    camera : Camera
    smooth : bool, keyword-only
        Interpolated vertex normals (default) or flat face normals.
    engine : {"auto", "embree", "triangle"}, keyword-only
        trimesh's Embree intersector (needs ``embreex``) or its pure-numpy one; ``auto`` takes
        Embree when it is installed.

    Returns
    -------
    GBuffer
    """
    from trimesh.triangles import points_to_barycentric

    mesh = check_mesh(mesh)
    origins, directions = camera.rays()
    origins_flat = origins.reshape(-1, 3)
    directions_flat = directions.reshape(-1, 3)
    first = np.asarray(ray_intersector(mesh, engine).intersects_first(origins_flat, directions_flat))
    hit_flat = first >= 0
    face_index = first[hit_flat]
    origin = origins_flat[hit_flat]
    direction = directions_flat[hit_flat]
    face_normals = np.asarray(mesh.face_normals, np.float64)[face_index]
    triangles = np.asarray(mesh.triangles, np.float64)[face_index]
    denominator = np.sum(face_normals * direction, axis=-1)
    # A hit reported on a face seen exactly edge-on has no plane intersection; keep the
    # engine's hit by falling back to the projection of the origin on the plane.
    safe = np.where(np.abs(denominator) > 1e-12, denominator, 1.0)
    t = np.sum(face_normals * (triangles[:, 0] - origin), axis=-1) / safe
    points = origin + t[:, None] * direction
    if smooth:
        weights = points_to_barycentric(triangles, points)
        # Hits on an edge can come out a hair outside the triangle: clamp and renormalise.
        weights = np.clip(weights, 0.0, 1.0)
        weights /= np.sum(weights, axis=-1, keepdims=True)
        corner_normals = np.asarray(mesh.vertex_normals, np.float64)[mesh.faces[face_index]]
        normals = np.einsum("nk,nkc->nc", weights, corner_normals)
        length = np.linalg.norm(normals, axis=-1, keepdims=True)
        # Opposite vertex normals can cancel (a knife edge); the face normal is then the answer.
        normals = np.where(length > 1e-8, normals / np.where(length > 0, length, 1.0), face_normals)
    else:
        normals = face_normals
    hit = hit_flat.reshape(camera.height, camera.width)
    return _gbuffer(camera, hit, points, normals, face_index)


def _blob(subdivisions: int = 5, amplitude: float = 0.35):
    """An icosphere pushed in and out along its normals: r = 1 + a · 5 x y z, plus a dent.

    Non-convex for the default amplitude (it shadows itself), yet star-shaped, so its normals
    still cover the whole sphere.
    """
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=subdivisions)
    x, y, z = sphere.vertices.T
    radius = 1.0 + amplitude * (5.0 * x * y * z + 0.5 * (x * x - y * y))
    return trimesh.Trimesh(sphere.vertices * radius[:, None], sphere.faces, process=False)


def _primitive_builders():
    import trimesh

    creation = trimesh.creation
    return {
        "icosphere": lambda subdivisions=4, radius=1.0: creation.icosphere(
            subdivisions=subdivisions, radius=radius),
        "uv_sphere": lambda radius=1.0, count=(64, 64): creation.uv_sphere(radius=radius, count=count),
        "box": lambda extents=(1.4, 1.4, 1.4): creation.box(extents=extents),
        "capsule": lambda height=1.0, radius=0.5: creation.capsule(height=height, radius=radius,
                                                                   count=(48, 48)),
        "cylinder": lambda radius=0.7, height=1.4: creation.cylinder(radius=radius, height=height,
                                                                     sections=64),
        "cone": lambda radius=0.8, height=1.5: creation.cone(radius=radius, height=height,
                                                             sections=64),
        "torus": lambda major_radius=0.7, minor_radius=0.3: creation.torus(
            major_radius=major_radius, minor_radius=minor_radius, major_sections=64,
            minor_sections=32),
        "blob": _blob,
    }



def primitive(name: str, **parameters):
    """A mesh from trimesh's primitives, centred on the origin, fitting in about [-1, 1]³.

    Parameters
    ----------
    name : {"icosphere", "uv_sphere", "box", "capsule", "cylinder", "cone", "torus", "blob"}
        ``blob`` is an icosphere displaced into a non-convex, star-shaped body.
    **parameters
        Passed to the trimesh constructor (e.g. ``subdivisions``, ``radius``, ``extents``,
        ``major_radius``).

    Returns
    -------
    trimesh.Trimesh
    """
    builders = _primitive_builders()
    if name not in builders:
        raise InvlightError(f"primitive must be one of {', '.join(PRIMITIVES)}; got {name!r}")
    try:
        return builders[name](**parameters)
    except TypeError as error:
        raise InvlightError(f"primitive {name!r}: bad parameters {sorted(parameters)} ({error})") from None


def load_mesh_or_primitive(text):
    """A mesh file, or a primitive's name (:data:`PRIMITIVES`) when no such file exists.

    How every mesh argument is read (``invlight fit --mesh``, ``invlight normals MESH``, a
    batch manifest's ``mesh`` column): a file named ``box`` wins over the primitive.

    Parameters
    ----------
    text : str or Path
        A mesh file (OBJ, PLY, STL, GLB, ...) or ``icosphere``, ``box``, ...

    Returns
    -------
    trimesh.Trimesh
    """
    if Path(text).exists() or str(text) not in PRIMITIVES:
        return load_mesh(Path(text))
    return primitive(str(text))


def _barycentric(mesh, gbuffer: GBuffer):
    from trimesh.triangles import points_to_barycentric

    faces = gbuffer.face_index[gbuffer.mask]
    if np.any(faces < 0) or np.any(faces >= len(mesh.faces)):
        raise InvlightError("gbuffer must come from render_normals of this mesh (face indices out of range)")
    weights = points_to_barycentric(np.asarray(mesh.triangles, np.float64)[faces], gbuffer.points[gbuffer.mask])
    weights = np.clip(weights, 0.0, 1.0)
    return faces, weights / np.sum(weights, axis=-1, keepdims=True)


def surface_albedo(mesh, gbuffer: GBuffer) -> np.ndarray:
    """The mesh's own colours at each pixel, as a linear albedo map for rendering.

    Vertex colours are interpolated barycentrically; a texture is sampled (nearest texel) at the
    interpolated UV coordinates (v = 0 at the image's bottom row, as in OBJ/glTF, wrapped into
    [0, 1)). Both are 8-bit sRGB in mesh files and are linearised here.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        With vertex colours or a UV texture.
    gbuffer : GBuffer
        From :func:`render_normals` of this mesh.

    Returns
    -------
    (H, W, 3) float32
        0 on the background.
    """
    mesh = check_mesh(mesh)
    faces, weights = _barycentric(mesh, gbuffer)
    visual = mesh.visual
    albedo = np.zeros(gbuffer.mask.shape + (3,), np.float32)
    if visual.kind == "texture" and getattr(visual, "uv", None) is not None:
        image = getattr(visual.material, "image", None) or getattr(visual.material, "baseColorTexture", None)
        if image is None:
            raise InvlightError("mesh has UV coordinates but no texture image")
        texels = np.asarray(image.convert("RGB"), np.float64) / 255.0
        uv = np.einsum("nk,nkc->nc", weights, np.asarray(visual.uv, np.float64)[mesh.faces[faces]])
        uv = np.mod(uv, 1.0)
        height, width = texels.shape[:2]
        column = np.clip((uv[:, 0] * width).astype(int), 0, width - 1)
        row = np.clip(((1.0 - uv[:, 1]) * height).astype(int), 0, height - 1)
        colours = texels[row, column]
    elif visual.kind == "vertex":
        corner = np.asarray(visual.vertex_colors, np.float64)[:, :3] / 255.0
        colours = np.einsum("nk,nkc->nc", weights, corner[mesh.faces[faces]])
    elif visual.kind == "face":
        colours = np.asarray(visual.face_colors, np.float64)[faces, :3] / 255.0
    else:
        raise InvlightError("mesh has no vertex colours, face colours or texture to take an albedo from")
    # Interpolating the encoded values and then decoding is what a rasteriser with an sRGB
    # texture does per texel; for vertex colours the difference is second order.
    albedo[gbuffer.mask] = np.asarray(srgb_to_linear(colours), np.float32)
    return albedo


def vertex_irradiance(mesh, coeffs) -> np.ndarray:
    """E(n) at every vertex normal (eq 7): the paper's per-vertex irradiance.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    coeffs : ((L+1)², C) float
        Radiance coefficients in the mesh's frame.

    Returns
    -------
    (V, C) float32
    """
    mesh = check_mesh(mesh)
    normals = np.asarray(mesh.vertex_normals, np.float32)
    return np.asarray(irradiance(np.asarray(coeffs, np.float32), normals), np.float32)


def vertex_shading(mesh, coeffs, *, albedo=1.0) -> np.ndarray:
    """Lambertian vertex colours albedo · E(n) / π: procedural shading from 9 coefficients.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    coeffs : ((L+1)², C) float
    albedo : float, (C,) or (V, C) float, keyword-only

    Returns
    -------
    (V, C) float32
        Linear values.
    """
    mesh = check_mesh(mesh)
    normals = np.asarray(mesh.vertex_normals, np.float32)
    albedo = albedo if isinstance(albedo, (int, float)) else np.asarray(albedo, np.float32)
    return np.asarray(shade(np.asarray(coeffs, np.float32), normals, albedo=albedo), np.float32)


def export_shaded_mesh(path, mesh, colors, *, exposure: float = 0.0) -> Path:
    """Write ``mesh`` with linear vertex ``colors`` as a coloured ``.ply`` or ``.glb``.

    Colours are scaled by 2^exposure, clipped to [0, 1] and stored as 8-bit: sRGB-encoded in
    PLY (viewers show PLY vertex colours as display values), linear in GLB (glTF 2.0 defines
    COLOR_0 as linear). Written atomically.

    Parameters
    ----------
    path : str or Path
    mesh : trimesh.Trimesh
    colors : (V, 3) float
        Linear vertex colours, e.g. from :func:`vertex_shading`.
    exposure : float, keyword-only
        Stops.
    """
    mesh = check_mesh(mesh)
    path = check_mesh_output(path)
    suffix = path.suffix.lower()
    colors = np.asarray(colors, np.float64)
    if colors.shape != (len(mesh.vertices), 3):
        raise InvlightError(
            f"colors must have shape ({len(mesh.vertices)}, 3), one RGB per vertex; got {describe_shape(colors.shape)}"
        )
    if not np.all(np.isfinite(colors)):
        raise InvlightError("colors contain NaN or Inf")
    values = np.clip(colors * 2.0 ** exposure, 0.0, 1.0)
    if suffix == ".ply":
        values = np.asarray(linear_to_srgb(values), np.float64)
    codes = np.round(np.clip(values, 0.0, 1.0) * 255).astype(np.uint8)
    rgba = np.concatenate([codes, np.full((len(codes), 1), 255, np.uint8)], axis=1)
    coloured = mesh.copy()
    coloured.visual.vertex_colors = rgba
    return write_mesh(path, coloured)
