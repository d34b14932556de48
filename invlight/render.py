"""Images of Lambertian objects: pixel = albedo · E(n) / π (docs/conventions.md).

The lighting is either SH coefficients (the truncated model of eq 7 through
:func:`invlight.shade`) or a full environment map, whose irradiance is the brute-force integral
of eq 1 over every pixel of the map (:func:`invlight.prefiltering.brute_force_irradiance`): no
truncation, the ground truth the 9-term model approximates.

Optionally cast shadows, the effect RH01 neglects: for each surface point of a mesh, the light
arriving from directions that the mesh itself blocks is subtracted,

    E_shadowed(n, p) = E(n) − Σ_k I_k (1 − V(p, ω_k)) max(n · ω_k, 0),

over a coarse lat-long grid of directions ω_k with I_k = ∫_cell L(ω) dω (a map's pixels binned
into the cell, each cell's direction the intensity-weighted mean of its pixels'; or the SH
radiance at the cell centre times the cell's solid angle), and V the ray-traced visibility.
Directions below the hit face's plane are never counted as blocked (the surface's own cosine
falloff already accounts for them), so a convex mesh casts no shadow at all and its shadowed
image equals the unshadowed one exactly.
"""

from __future__ import annotations

import math

import numpy as np

from invlight.errors import InvlightError, check_last_axis, describe_shape
from invlight.envmap import detect_format, pixel_directions, solid_angles
from invlight.geometry import GBuffer, check_mesh, ray_intersector
from invlight.irradiance import albedo_shape, irradiance, valid_normals
from invlight.prefiltering import brute_force_irradiance
from invlight.sh import check_coefficients, sh_basis

__all__ = ["render_image", "shadow_directions", "blocked_irradiance"]


def _unpack_normals(normals):
    if isinstance(normals, GBuffer):
        return np.asarray(normals.normals), normals
    array = np.asarray(normals)
    check_last_axis("normals", array.shape, 3)
    return array, None


def _albedo(albedo, pixel_shape, channels: int):
    """Albedo broadcast to (..., C) float32, or a Python float; the rules of invlight.shade."""
    if isinstance(albedo, (int, float)) and not isinstance(albedo, bool):
        if not math.isfinite(albedo):
            raise InvlightError(f"albedo must be finite; got {albedo!r}")
        return float(albedo)
    array = np.asarray(albedo, np.float32)
    array = array.reshape(albedo_shape(array.shape, pixel_shape, channels))
    if not np.all(np.isfinite(array)):
        raise InvlightError("albedo contains NaN or Inf")
    return array


def _is_coefficients(lighting, format) -> bool:
    if format is not None:
        return False
    array = np.asarray(lighting)
    if array.ndim == 3:
        raise InvlightError(
            f"lighting of shape {describe_shape(array.shape)} looks like an environment map: "
            "give its format (latlong, angular, mirrorball, ...)"
        )
    if array.ndim != 2:
        raise InvlightError(
            f"lighting must be coefficients ((L+1)^2, C) or an environment map (H, W, 3) with a "
            f"format; got {describe_shape(array.shape)}"
        )
    return True


def render_image(lighting, normals, *, albedo=1.0, mask=None, format=None, shadows=False,
                 mesh=None, shadow_resolution: int = 16, engine: str = "auto", progress=None):
    """Render albedo · E(n) / π at every valid normal; 0 on the background.

    Parameters
    ----------
    lighting : ((L+1)², C) float or (H', W', 3) float
        Radiance coefficients in the normals' frame (rendered with eq 7 via
        :func:`invlight.shade`), or an environment map (needs ``format``; rendered with the
        brute-force integral of eq 1, no truncation).
    normals : (..., 3) float or GBuffer
        World-space normals (normalised here; zero or non-finite = background), or the
        :class:`~invlight.geometry.GBuffer` of :func:`~invlight.geometry.render_normals`
        (needed for shadows).
    albedo : float, (C,), (...) or (..., C) float, keyword-only
        Constant, per channel, or a grey / colour map over the pixels (a texture in image
        space).
    mask : (...) bool, optional, keyword-only
        Pixels to render; others are 0.
    format : str, optional, keyword-only
        The environment map's format (``latlong``, ``angular``, ...; see
        :mod:`invlight.envmap`; ``"auto"``: from the aspect ratio); None for coefficients.
    shadows : bool, keyword-only
        Subtract the light the mesh blocks (needs ``mesh`` and a GBuffer of it).
    mesh : trimesh.Trimesh, optional, keyword-only
    shadow_resolution : int, keyword-only
        Rows of the lat-long grid of shadow directions (columns: twice as many).
    engine : {"auto", "embree", "triangle"}, keyword-only
        Ray engine for the shadow rays (see :func:`invlight.geometry.render_normals`).
    progress : callable, optional, keyword-only
        Passed to :func:`invlight.prefiltering.brute_force_irradiance` for a map.

    Returns
    -------
    (..., C) float32
        Linear pixel values.
    """
    normals, gbuffer = _unpack_normals(normals)
    pixel_shape = normals.shape[:-1]
    valid = np.asarray(valid_normals(np.asarray(normals, np.float32)))
    if mask is not None:
        mask = np.asarray(mask, bool)
        if mask.shape != pixel_shape:
            raise InvlightError(
                f"mask must have shape {describe_shape(pixel_shape)} (the normals' pixels); got "
                f"{describe_shape(mask.shape)}"
            )
        valid = valid & mask
    safe = np.where(valid[..., None], np.nan_to_num(np.asarray(normals, np.float64)), 0.0)
    length = np.linalg.norm(safe, axis=-1, keepdims=True)
    unit = np.where(valid[..., None], safe / np.where(length > 0, length, 1.0), 0.0)
    if shadows and (mesh is None or gbuffer is None):
        raise InvlightError("shadows need the mesh (mesh=) and its GBuffer from render_normals as normals")

    coefficients = _is_coefficients(lighting, format)
    if coefficients:
        coeffs = np.asarray(lighting, np.float64)
        check_coefficients(coeffs)
        if not np.all(np.isfinite(coeffs)):
            raise InvlightError("lighting coefficients contain NaN or Inf")
        channels = coeffs.shape[1]
        albedo = _albedo(albedo, pixel_shape, channels)
        energy = np.zeros(pixel_shape + (channels,), np.float64)
        energy[valid] = np.asarray(irradiance(coeffs.astype(np.float32), unit[valid].astype(np.float32)))
    else:
        image = np.asarray(lighting, np.float32)
        if format == "auto":
            format = detect_format(image.shape, image=image)
        channels = image.shape[-1]
        albedo = _albedo(albedo, pixel_shape, channels)
        energy = np.zeros(pixel_shape + (channels,), np.float64)
        energy[valid] = np.asarray(
            brute_force_irradiance(image, unit[valid].astype(np.float32), format=format, progress=progress),
            np.float64,
        )
    if shadows:
        directions, intensities = shadow_directions(lighting, format=format, resolution=shadow_resolution)
        if tuple(gbuffer.normals.shape[:-1]) != pixel_shape:
            raise InvlightError("the GBuffer's image size does not match the normals")
        energy[valid] -= blocked_irradiance(
            mesh, gbuffer.points[valid], unit[valid], gbuffer.face_index[valid], directions,
            intensities, engine=engine)
    values = np.where(valid[..., None], albedo * energy / math.pi, 0.0)
    return values.astype(np.float32)


def shadow_directions(lighting, *, format=None, resolution: int = 16):
    """Light directions and intensities on a coarse lat-long grid, for shadow rays.

    Parameters
    ----------
    lighting : ((L+1)², C) float or (H, W, 3) float
        Coefficients (radiance evaluated at the cell centres) or an environment map of
        ``format`` (its pixels binned into the cells: I_k = Σ L dω, direction the
        intensity-weighted mean direction of the cell's pixels).
    format : str, optional, keyword-only
    resolution : int, keyword-only
        Grid rows R (2R columns).

    Returns
    -------
    directions : (K, 3) float64
        Unit directions, K = 2R².
    intensities : (K, C) float64
        ∫_cell L(ω) dω per channel; Σ_k I_k max(n · ω_k, 0) approximates E(n).
    """
    if isinstance(resolution, bool) or int(resolution) != resolution or resolution < 2:
        raise InvlightError(f"shadow_resolution must be an integer >= 2; got {resolution!r}")
    grid = (int(resolution), 2 * int(resolution))
    centres = np.asarray(pixel_directions(grid, "latlong"), np.float64).reshape(-1, 3)
    cells = np.asarray(solid_angles(grid, "latlong"), np.float64).reshape(-1)
    if _is_coefficients(lighting, format):
        coeffs, order = check_coefficients(np.asarray(lighting, np.float64))
        radiance = np.asarray(sh_basis(centres, order=order), np.float64) @ np.asarray(coeffs, np.float64)
        return centres, radiance * cells[:, None]
    image = np.asarray(lighting, np.float64)
    if format == "auto":
        format = detect_format(image.shape, image=image)
    directions = np.asarray(pixel_directions(image.shape[:2], format), np.float64)
    weights = np.asarray(solid_angles(image.shape[:2], format), np.float64)
    inside = np.isfinite(weights) & (weights > 0) & np.all(np.isfinite(directions), axis=-1)
    directions, weights, radiance = directions[inside], weights[inside], image[inside]
    theta = np.arccos(np.clip(directions[:, 2], -1.0, 1.0))
    phi = np.arctan2(directions[:, 1], directions[:, 0])
    # The latlong convention (docs/conventions.md): θ = π (i + ½)/H, φ = π − 2π (j + ½)/W.
    row = np.clip((theta / math.pi * grid[0]).astype(int), 0, grid[0] - 1)
    column = np.clip((np.mod(math.pi - phi, 2 * math.pi) / (2 * math.pi) * grid[1]).astype(int), 0, grid[1] - 1)
    cell = row * grid[1] + column
    count = grid[0] * grid[1]
    intensities = np.stack(
        [np.bincount(cell, weights=radiance[:, c] * weights, minlength=count) for c in range(radiance.shape[1])],
        axis=-1,
    )
    strength = np.abs(radiance).sum(axis=-1) * weights
    mean = np.stack([np.bincount(cell, weights=strength * directions[:, k], minlength=count) for k in range(3)], -1)
    length = np.linalg.norm(mean, axis=-1, keepdims=True)
    directions = np.where(length > 0, mean / np.where(length > 0, length, 1.0), centres)
    return directions, intensities


def blocked_irradiance(mesh, points, normals, face_index, directions, intensities, *,
                       engine: str = "auto", chunk: int = 1_000_000):
    """Σ_k I_k (1 − V(p, ω_k)) max(n · ω_k, 0): the irradiance the mesh blocks at each point.

    Rays start at p offset by 10⁻⁴ × the mesh's size along the hit face's normal and are cast
    only for directions above both the shading normal and the face's plane.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    points : (P, 3) float
        Surface points on ``mesh``.
    normals : (P, 3) float
        Unit shading normals.
    face_index : (P,) int
        The face each point lies on.
    directions : (K, 3) float
    intensities : (K, C) float
    engine : {"auto", "embree", "triangle"}, keyword-only
    chunk : int, keyword-only
        Rays per call of the ray engine (memory bound).

    Returns
    -------
    (P, C) float64
    """
    mesh = check_mesh(mesh)
    intersector = ray_intersector(mesh, engine)
    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    face_index = np.asarray(face_index)
    if np.any(face_index < 0) or np.any(face_index >= len(mesh.faces)):
        raise InvlightError("face_index must name faces of the mesh (the GBuffer of this mesh)")
    face_normals = np.asarray(mesh.face_normals, np.float64)[face_index]
    directions = np.asarray(directions, np.float64)
    intensities = np.asarray(intensities, np.float64)
    origins = points + (1e-4 * float(mesh.scale)) * face_normals
    result = np.zeros((points.shape[0], intensities.shape[1]), np.float64)
    step = max(1, int(chunk) // max(len(directions), 1))
    # Chunks of points keep the (points, directions) tables and the ray batches bounded.
    for start in range(0, points.shape[0], step):
        part = slice(start, start + step)
        shading = normals[part] @ directions.T  # (P', K)
        candidate = (shading > 0) & (face_normals[part] @ directions.T > 0)
        point_index, direction_index = np.nonzero(candidate)
        if point_index.size == 0:
            continue
        blocked = np.asarray(intersector.intersects_any(
            origins[part][point_index], directions[direction_index]), bool)
        weight = np.zeros(shading.shape, np.float64)
        chosen = point_index[blocked], direction_index[blocked]
        weight[chosen] = shading[chosen]
        result[part] = weight @ intensities
    return result
