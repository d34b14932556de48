"""Cast shadows as transfer vectors: T_lm(x) = ∫ V(x, ω) max(0, n·ω) Y_lm(ω) dω.

With V the visibility of the distant lighting from the surface point x (1 where a ray from x
towards ω escapes the mesh, 0 where the mesh blocks it) and n the shading normal, the shadowed
irradiance under radiance coefficients L_lm is the dot product

    E(x) = Σ_lm T_lm(x) L_lm,    pixel = albedo · T(x)·L / π    (docs/conventions.md),

which is linear in L exactly like the unshadowed model, so a fit can use T where it used the
nine Y_lm(n) Â_l. Without occlusion (V ≡ 1) T_lm = Â_l Y_lm(n) (eq 7), which
:func:`unshadowed_transfer` evaluates in closed form.

**Order.** T is computed to any order L_T ((L_T + 1)² entries from the same rays: T of order
4 starts with T of order 2, equal to float32 rounding). When the lighting is
band-limited to order 2 (the nine coefficients of RH01), E = Σ T_lm L_lm involves only T's
first 9 entries, exactly: a higher-order T changes nothing. It matters only for higher-order
light, and then more than without shadows: unshadowed, Â_l falls off fast (Â_3 = 0,
Â_4 = −π/24), but visibility is sharp, so T_lm for l > 2 is not small, and lighting above
order 2 reaches a shadowed point. A 9-coefficient fit of shadowed pixels therefore sees that
light as model error; fitting order L_L light needs T to order L_L
(``fit_lighting(images, None, model=SH(L_L), visibility=T)``, ``invlight fit --shadows
--light-order L_L``).

**Estimator.** Per point, ``samples`` directions ω_i cosine-weighted over the hemisphere of n
(pdf cos θ / π) and the control variate Â_l Y_lm(n) (the exact V ≡ 1 integral):

    T_lm(x) ≈ Â_l Y_lm(n) − (π / N) Σ_i (1 − V(x, ω_i)) Y_lm(ω_i).

Unbiased (the sampled set is randomised per point, below), exact where nothing is blocked (a
convex mesh, the open sky), and the spherical harmonics are evaluated only for the blocked rays.

**Samples.** A golden-ratio (Fibonacci) lattice in the unit square, u_i = (i + s)/N,
v_i = frac(i g + t) with g = (√5 − 1)/2, mapped to the hemisphere by the area-preserving
polar map and Malley's method: sin θ = √u, φ = 2π v, cos θ = √(1 − u). The polar map and the
projection up from the disc both preserve (projected) area, so a set well spread in the square
is well spread in projected solid angle: each of the N bands of cos²θ holds exactly one sample
and the angles interleave by the golden ratio. Its error for the discontinuous visibility
integrand falls like N^(−3/4) (against N^(−1/2) for independent random samples) and faster
for smooth parts. The two random numbers (s, t) of each point (a Cranley–Patterson shift in u,
a random rotation about n in φ; seeded, one pair per point) make the estimator unbiased and
decorrelate neighbouring pixels, so the residual error is fine-grained noise, not bands that
repeat from pixel to pixel.

**Rays.** From x + ε n with ε = ``offset`` × ``mesh.scale`` (the diagonal of the mesh's
bounding box; 10⁻⁴ by default, as :func:`invlight.render.blocked_irradiance`): far above
Embree's float32 rounding for a mesh near the origin, far below any feature that could cast a
shadow. Occlusion by :func:`invlight.geometry.ray_intersector` (Embree through trimesh when
``embreex`` is installed). With the faces the points lie on (``face_index``, which
:func:`pixel_transfer` passes from the GBuffer) the rays start along the face normal instead,
and directions below the face's plane are never counted as blocked (the convention of
:func:`invlight.render.render_image`): interpolated normals of a tessellated surface tilt
away from the face they sit on, and rays just above the shading plane would otherwise hit the
surface's own neighbourhood and darken a convex mesh (the "shadow terminator" artefact).

**Memory.** Rays go to the engine in blocks of at most ``chunk_rays`` (2²⁰ by default): about
140 bytes per ray in flight (float32 origins and directions, trimesh's copies of them, the hit
and blocked masks; measured peak 143 MB at the default), whatever the number of points.
"""

from __future__ import annotations

import math
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from invlight.errors import InvlightError, check_last_axis, describe_shape
from invlight.geometry import GBuffer, check_mesh, ray_intersector
from invlight.irradiance import albedo_shape, safe_unit_normals
from invlight.sh import check_coefficients, clamped_cosine_coefficients, num_coefficients, sh_basis

__all__ = [
    "transfer_vectors",
    "pixel_transfer",
    "vertex_transfer",
    "unshadowed_transfer",
    "shade_transfer",
    "light_visibility",
    "LightVisibility",
    "DEFAULT_CHUNK_RAYS",
    "tangent_frames",
    "block_rays",
]

#: Rays handed to the ray engine per call (and held in memory at once).
DEFAULT_CHUNK_RAYS = 1 << 20

#: The golden-ratio step of the lattice's second coordinate, (√5 − 1)/2.
_GOLDEN = (math.sqrt(5.0) - 1.0) / 2.0


def _positive_int(name: str, value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise InvlightError(f"{name} must be an integer >= 1; got {value!r}")
    return int(value)


def _order(value) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise InvlightError(f"order must be an integer >= 0; got {value!r}")
    return int(value)


def _points_and_normals(points, normals):
    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InvlightError(f"points must have shape (P, 3); got {describe_shape(points.shape)}")
    if normals.shape != points.shape:
        raise InvlightError(
            f"normals must have the shape of points {describe_shape(points.shape)}; got "
            f"{describe_shape(normals.shape)}"
        )
    for name, array in (("points", points), ("normals", normals)):
        bad = ~np.all(np.isfinite(array), axis=1)
        if np.any(bad):
            raise InvlightError(
                f"{name} must be finite; {int(bad.sum())} of {len(array)} rows contain NaN or Inf "
                f"(first: row {int(np.argmax(bad))})"
            )
    length = np.linalg.norm(normals, axis=1)
    if np.any(length == 0):
        raise InvlightError(
            f"normals must be non-zero; {int((length == 0).sum())} of {len(normals)} are (0, 0, 0) "
            f"(first: row {int(np.argmax(length == 0))})"
        )
    return points, normals / length[:, None]


def tangent_frames(normals: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents t, b with (t, b, n) right-handed orthonormal; no branch on n's direction.

    Duff et al., "Building an orthonormal basis, revisited" (JCGT 2017). The frames the
    transfer vectors' hemisphere samples are drawn in (public for benchmarks/bench_transfer.py,
    which times the ray engine on exactly these rays).

    Parameters
    ----------
    normals : (P, 3) float
        Unit normals.

    Returns
    -------
    tangent, bitangent : (P, 3) float
    """
    x, y, z = normals[:, 0], normals[:, 1], normals[:, 2]
    sign = np.where(z >= 0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    tangent = np.stack([1.0 + sign * x * x * a, sign * b, -sign * x], axis=1)
    bitangent = np.stack([b, sign + y * y * a, -y], axis=1)
    return tangent, bitangent


def unshadowed_transfer(normals, *, order: int = 2):
    """The transfer vector without occlusion, in closed form: T_lm = Â_l Y_lm(n).

    The V ≡ 1 limit of :func:`transfer_vectors`; ``shade_transfer(L, unshadowed_transfer(n))``
    equals ``invlight.shade(L, n)``.

    Parameters
    ----------
    normals : (..., 3) float
        Normals, normalised here; a zero or non-finite normal is background and gets a zero row
        (with zero, finite gradients).
    order : int, keyword-only
        Highest degree L_T; the result has (L_T + 1)² entries.

    Returns
    -------
    (..., (order + 1)²) float
        A JAX array, differentiable in ``normals``; the dtype of ``normals`` (float32 stays
        float32).
    """
    order = _order(order)
    normals = jnp.asarray(normals)
    check_last_axis("normals", normals.shape, 3)
    if not jnp.issubdtype(normals.dtype, jnp.floating):
        normals = normals.astype(jnp.result_type(float))
    return _jit_unshadowed(normals, order)


def _unshadowed(normals, order):
    unit, valid = safe_unit_normals(normals)
    kernel = jnp.asarray(clamped_cosine_coefficients(order, per_coefficient=True), unit.dtype)
    values = sh_basis(unit, order=order) * kernel
    return jnp.where(valid[..., None], values, jnp.zeros((), unit.dtype))


# Jitted: eager JAX compiles each of the dozen operations for every new shape (seconds).
_jit_unshadowed = jax.jit(_unshadowed, static_argnames="order")


def _basis(directions, order):
    return sh_basis(directions, order=order)


_jit_basis = jax.jit(_basis, static_argnames="order")

#: Sizes the blocked directions are padded to for the jitted basis: eager JAX would compile
#: each operation anew for every new count of blocked rays (about 1 s each time), so each call
#: uses one of four compiled shapes, padding at most 4x (and at most 65 536 directions).
_BASIS_BATCHES = (1 << 10, 1 << 12, 1 << 14, 1 << 16)


def _blocked_basis(directions: np.ndarray, order: int) -> np.ndarray:
    """sh_basis of (B, 3) float32 directions in padded batches of fixed sizes; (B, K) float64."""
    parts = []
    for start in range(0, len(directions), _BASIS_BATCHES[-1]):
        batch = directions[start : start + _BASIS_BATCHES[-1]]
        size = next(size for size in _BASIS_BATCHES if size >= len(batch))
        padded = np.zeros((size, 3), np.float32)
        padded[: len(batch)] = batch
        parts.append(np.asarray(_jit_basis(padded, order), np.float64)[: len(batch)])
    return np.concatenate(parts) if parts else np.zeros((0, num_coefficients(order)))


def block_rays(origins, normals, tangents, bitangents, shifts, first, count, samples):
    """Origins and directions, (P', count, 3) float32, of samples first … first + count − 1.

    Sample i of a point with shifts (s, t): u = (i + s)/N, azimuth 2π (i g + t). The azimuth
    is split into the per-sample 2π i g (a table) and the per-point 2π t (a rotation of the
    point's tangent frame), so no trigonometry runs per ray. The rays :func:`transfer_vectors`
    casts for a block of points.

    Parameters
    ----------
    origins, normals, tangents, bitangents : (P', 3) float
        The points (already offset along their normals), their normals and
        :func:`tangent_frames`.
    shifts : (P', 2) float
        Each point's lattice shifts (s, t) in [0, 1).
    first, count : int
        The samples taken: first … first + count − 1.
    samples : int
        N, the number of samples per point.
    """
    index = np.arange(first, first + count, dtype=np.float64)
    angle = (2.0 * math.pi) * np.mod(index * _GOLDEN, 1.0)
    cos_i = np.cos(angle).astype(np.float32)[None, :]
    sin_i = np.sin(angle).astype(np.float32)[None, :]
    rotation = (2.0 * math.pi) * shifts[:, 1]
    cos_p, sin_p = np.cos(rotation)[:, None], np.sin(rotation)[:, None]
    rotated_t = (cos_p * tangents + sin_p * bitangents).astype(np.float32)
    rotated_b = (cos_p * bitangents - sin_p * tangents).astype(np.float32)
    u = ((index.astype(np.float32)[None, :] + shifts[:, :1].astype(np.float32)) * np.float32(1.0 / samples))
    u = np.minimum(u, np.float32(1.0))  # float32 rounding of (N − 1 + s)/N
    sin_theta = np.sqrt(u)
    cos_theta = np.sqrt(np.float32(1.0) - u)
    normals32 = normals.astype(np.float32)
    directions = np.empty(u.shape + (3,), np.float32)
    for axis in range(3):
        column = cos_i * rotated_t[:, axis : axis + 1]
        column += sin_i * rotated_b[:, axis : axis + 1]
        column *= sin_theta
        column += cos_theta * normals32[:, axis : axis + 1]
        directions[..., axis] = column
    ray_origins = np.broadcast_to(origins.astype(np.float32)[:, None, :], directions.shape)
    return ray_origins, directions


def transfer_vectors(mesh, points, normals, *, order: int = 2, samples: int = 256,
                     engine: str = "auto", seed: Optional[int] = 0, face_index=None,
                     offset: float = 1e-4, progress: Optional[Callable[[int, int], None]] = None,
                     chunk_rays: int = DEFAULT_CHUNK_RAYS) -> np.ndarray:
    """Shadowed transfer vectors T_lm(x) = ∫ V(x, ω) max(0, n·ω) Y_lm(ω) dω by ray casting.

    The sampling, the estimator, the ray offset and the meaning of higher orders are described
    in the module's docstring (:mod:`invlight.transfer`). The shadowed irradiance under radiance
    coefficients L ((L+1)², C) with L ≤ ``order`` is ``T[:, :(L+1)²] @ L``; pixel values are
    :func:`shade_transfer`.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The occluders (usually the object the points lie on, plus anything around it).
    points : (P, 3) float
        Surface points, world frame.
    normals : (P, 3) float
        Shading normals at the points (normalised here; must be finite and non-zero).
    order : int, keyword-only
        Highest degree L_T of T; (L_T + 1)² entries per point.
    samples : int, keyword-only
        Directions per point, N ≥ 1. The error falls roughly like N^(−3/4) where the horizon is
        partly blocked; it is zero where nothing is.
    engine : {"auto", "embree", "triangle"}, keyword-only
        Ray engine (:func:`invlight.geometry.ray_intersector`).
    seed : int or None, keyword-only
        Seed of the per-point random shift and rotation of the sample set (None: fresh
        entropy). The same seed gives the same T for any ``chunk_rays``.
    face_index : (P,) int, optional, keyword-only
        The face of ``mesh`` each point lies on. Rays then start along the face normal, and
        directions below the face's plane count as unblocked (see the module docstring).
    offset : float, keyword-only
        Ray start offset ε relative to ``mesh.scale`` (the bounding box diagonal).
    progress : callable, optional, keyword-only
        Called as ``progress(done, total)`` (numbers of points finished) after each block of
        rays.
    chunk_rays : int, keyword-only
        The most rays generated and cast at once (memory bound; about 140 bytes per ray).

    Returns
    -------
    (P, (order + 1)²) float32
        Rows in the coefficient order k = l(l + 1) + m.

    Raises
    ------
    InvlightError
        Shapes that do not match, non-finite points or normals, zero normals, ``samples`` or
        ``chunk_rays`` < 1, a ``face_index`` outside the mesh, a bad engine.
    """
    mesh = check_mesh(mesh)
    order = _order(order)
    samples = _positive_int("samples", samples)
    chunk_rays = _positive_int("chunk_rays", chunk_rays)
    points, normals = _points_and_normals(points, normals)
    if not (isinstance(offset, (int, float)) and not isinstance(offset, bool) and math.isfinite(offset)
            and offset > 0):
        raise InvlightError(f"offset must be a finite number > 0 (relative to the mesh size); got {offset!r}")
    count = len(points)
    face_normals = None
    if face_index is not None:
        face_index = np.asarray(face_index)
        if face_index.shape != (count,) or not np.issubdtype(face_index.dtype, np.integer):
            raise InvlightError(
                f"face_index must be ({count},) integers, one face per point; got "
                f"{describe_shape(face_index.shape)} {face_index.dtype}"
            )
        if np.any(face_index < 0) or np.any(face_index >= len(mesh.faces)):
            raise InvlightError(f"face_index must name faces of the mesh (0 … {len(mesh.faces) - 1})")
        face_normals = np.asarray(mesh.face_normals, np.float64)[face_index]
    intersector = ray_intersector(mesh, engine)
    shifts = np.random.default_rng(seed).random((count, 2))
    epsilon = float(offset) * float(mesh.scale)
    origins = points + epsilon * (normals if face_normals is None else face_normals)
    tangents, bitangents = tangent_frames(normals)
    # Â_l Y_lm(n) through the batched jitted basis (a fixed shape: no compilation per P).
    base = _blocked_basis(normals.astype(np.float32), order) * clamped_cosine_coefficients(
        order, per_coefficient=True) if count else np.zeros((0, num_coefficients(order)))
    if count == 0:
        return base.astype(np.float32)
    blocked_sum = np.zeros_like(base)

    # Blocks of whole points when a point's samples fit in the budget, else of one point's
    # samples: rays in flight never exceed chunk_rays.
    per_block = max(1, chunk_rays // samples)
    sample_block = min(samples, chunk_rays)
    for start in range(0, count, per_block):
        stop = min(start + per_block, count)
        part = slice(start, stop)
        for first in range(0, samples, sample_block):
            number = min(sample_block, samples - first)
            ray_origins, directions = block_rays(origins[part], normals[part], tangents[part],
                                                  bitangents[part], shifts[part], first, number, samples)
            cast = None
            if face_normals is not None:
                cast = np.einsum("pic,pc->pi", directions, face_normals[part].astype(np.float32)) > 0
                if np.all(cast):  # flat shading: every sample is above the face; no copies
                    cast = None
            if cast is None:
                hit = intersector.intersects_any(ray_origins.reshape(-1, 3), directions.reshape(-1, 3))
                blocked = np.asarray(hit, bool).reshape(directions.shape[:2])
            else:
                blocked = np.zeros(cast.shape, bool)
                if np.any(cast):
                    blocked[cast] = np.asarray(intersector.intersects_any(ray_origins[cast], directions[cast]), bool)
            rows = np.nonzero(blocked)[0]  # row-major: sorted by point
            if rows.size == 0:
                continue
            basis = _blocked_basis(directions[blocked], order)
            starts = np.flatnonzero(np.r_[True, rows[1:] != rows[:-1]])
            blocked_sum[start + rows[starts]] += np.add.reduceat(basis, starts, axis=0)
        if progress is not None:
            progress(stop, count)
    return (base - (math.pi / samples) * blocked_sum).astype(np.float32)


def pixel_transfer(mesh, gbuffer: GBuffer, *, order: int = 2, samples: int = 256,
                   engine: str = "auto", seed: Optional[int] = 0, offset: float = 1e-4,
                   progress: Optional[Callable[[int, int], None]] = None,
                   chunk_rays: int = DEFAULT_CHUNK_RAYS) -> np.ndarray:
    """Transfer vectors of every pixel a camera sees: :func:`transfer_vectors` on a GBuffer.

    The points, shading normals and faces come from ``gbuffer``; rays start along each pixel's
    face normal and directions below its face's plane count as unblocked, as in
    :func:`invlight.render.render_image` with ``shadows=True``.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The mesh ``gbuffer`` was rendered from (and the occluders).
    gbuffer : GBuffer
        From :func:`invlight.geometry.render_normals` of ``mesh``.
    order, samples, engine, seed, offset, progress, chunk_rays : see :func:`transfer_vectors`
        ``seed`` draws the per-pixel shifts in raster order of the object pixels.

    Returns
    -------
    (H, W, (order + 1)²) float32
        Zero rows on the background (zero or non-finite normal, or outside the mask).
    """
    if not isinstance(gbuffer, GBuffer):
        raise InvlightError(f"gbuffer must be the GBuffer of render_normals; got {type(gbuffer).__name__}")
    mesh = check_mesh(mesh)
    order = _order(order)
    normals = np.asarray(gbuffer.normals, np.float64)
    check_last_axis("gbuffer.normals", normals.shape, 3)
    shape = normals.shape[:-1]
    mask = np.asarray(gbuffer.mask, bool)
    if mask.shape != shape:
        raise InvlightError(
            f"gbuffer.mask must have shape {describe_shape(shape)}; got {describe_shape(mask.shape)}"
        )
    valid = mask & np.all(np.isfinite(normals), axis=-1) & np.any(normals != 0, axis=-1)
    faces = np.asarray(gbuffer.face_index)[valid]
    if np.any(faces < 0) or np.any(faces >= len(mesh.faces)):
        raise InvlightError("gbuffer must come from render_normals of this mesh (face indices out of range)")
    result = np.zeros(shape + (num_coefficients(order),), np.float32)
    result[valid] = transfer_vectors(
        mesh, np.asarray(gbuffer.points, np.float64)[valid], normals[valid], order=order,
        samples=samples, engine=engine, seed=seed, face_index=faces, offset=offset,
        progress=progress, chunk_rays=chunk_rays)
    return result


def vertex_transfer(mesh, *, order: int = 2, samples: int = 256, engine: str = "auto",
                    seed: Optional[int] = 0, offset: float = 1e-4,
                    progress: Optional[Callable[[int, int], None]] = None,
                    chunk_rays: int = DEFAULT_CHUNK_RAYS) -> np.ndarray:
    """Transfer vectors at the mesh's vertices, along its vertex normals (per-vertex PRT).

    Rays start at each vertex offset along its vertex normal. For a convex vertex that normal
    (the area-weighted mean of the faces' normals) lies inside the cone of the face normals, so
    no ray above its plane meets the vertex's own faces: a convex mesh gives exactly
    :func:`unshadowed_transfer`.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    order, samples, engine, seed, offset, progress, chunk_rays : see :func:`transfer_vectors`

    Returns
    -------
    (V, (order + 1)²) float32
        Zero rows for vertices without a normal (not used by any face).
    """
    mesh = check_mesh(mesh)
    order = _order(order)
    normals = np.asarray(mesh.vertex_normals, np.float64)
    vertices = np.asarray(mesh.vertices, np.float64)
    valid = np.all(np.isfinite(normals), axis=1) & (np.linalg.norm(normals, axis=1) > 0)
    result = np.zeros((len(vertices), num_coefficients(order)), np.float32)
    result[valid] = transfer_vectors(mesh, vertices[valid], normals[valid], order=order, samples=samples,
                                     engine=engine, seed=seed, offset=offset, progress=progress,
                                     chunk_rays=chunk_rays)
    return result


def shade_transfer(coeffs, transfer, *, albedo=1.0):
    """Lambertian pixel values with shadows: albedo · T(x)·L / π, in JAX (differentiable).

    Parameters
    ----------
    coeffs : ((L+1)², C) float
        Radiance coefficients in the frame the transfer vectors were computed in.
    transfer : (..., K) float
        Transfer vectors with K ≥ (L+1)² (e.g. from :func:`pixel_transfer`); only the first
        (L+1)² entries are used, which is exact for lighting of order L (module docstring).
        Background rows are zero and shade to 0.
    albedo : float, (C,), (...) or (..., C) float, keyword-only
        As for :func:`invlight.shade`: a constant, per channel, a grey or a colour map.

    Returns
    -------
    (..., C) float
        The gradient with respect to ``coeffs[k, c]`` is albedo · T_k / π.
    """
    coeffs, _ = check_coefficients(coeffs)
    transfer = jnp.asarray(transfer)
    terms = coeffs.shape[0]
    if transfer.ndim == 0 or transfer.shape[-1] < terms:
        raise InvlightError(
            f"transfer must have shape (..., K) with K >= {terms} (the rows of coeffs); got "
            f"{describe_shape(transfer.shape)}"
        )
    if not jnp.issubdtype(transfer.dtype, jnp.floating):
        transfer = transfer.astype(jnp.result_type(float))
    channels = coeffs.shape[1]
    pixel_shape = transfer.shape[:-1]
    scalar = isinstance(albedo, (int, float)) and not isinstance(albedo, bool)
    if not scalar:
        albedo = jnp.asarray(albedo)
        if not jnp.issubdtype(albedo.dtype, jnp.floating):
            albedo = albedo.astype(jnp.result_type(float))
        albedo = albedo.reshape(albedo_shape(albedo.shape, pixel_shape, channels))
    dtype = jnp.result_type(coeffs.dtype, transfer.dtype, *(() if scalar else (albedo.dtype,)))
    energy = transfer[..., :terms].astype(dtype) @ coeffs.astype(dtype)
    return (albedo if scalar else albedo.astype(dtype)) * energy / jnp.pi


def light_visibility(mesh, points, directions, *, face_index=None, normals=None, engine: str = "auto",
                     offset: float = 1e-4, chunk_rays: int = DEFAULT_CHUNK_RAYS) -> np.ndarray:
    """V(x_p, ω_k): whether a ray from each point towards each distant light escapes the mesh.

    The visibility of a point light at infinity (a sun, a lamp far away), by one ray per point
    and direction: the sharp cast shadow of ``model=Directional()``
    (:func:`invlight.fit.fit_lighting` with ``visibility=``). A transfer vector cannot stand
    in for it: Σ_lm T_lm(x) Y_lm(ω) is a band-limited, smoothed visibility (7–16% off the
    ray-cast one at orders 8 to 2, and it would lose the exact attached shadow max(0, n·ω)).
    The rays follow :func:`invlight.render.blocked_irradiance`: they start at x + ε × the face
    normal (ε = ``offset`` × ``mesh.scale``), and a direction below the point's face plane or
    its shading normal is not cast and counts as visible (the cosine max(0, n·ω) already
    removes it, and a ray there would hit the surface's own neighbourhood).

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The occluders.
    points : (P, 3) float
        Surface points, world frame (float64 keeps the offset meaningful).
    directions : (K, 3) or (P, K, 3) float
        Unit directions towards the lights, one set for all points or one per point.
    face_index : (P,) int, optional, keyword-only
        The face of ``mesh`` each point lies on: rays start along its face normal, and
        directions below its plane are visible. Without it, along ``normals``.
    normals : (P, 3) float, optional, keyword-only
        Shading normals: directions with n·ω ≤ 0 are not cast (visible). Needed without
        ``face_index``.
    engine : {"auto", "embree", "triangle"}, keyword-only
    offset : float, keyword-only
        Ray start offset relative to ``mesh.scale``.
    chunk_rays : int, keyword-only
        The most rays cast at once (memory bound).

    Returns
    -------
    (P, K) bool
        True where the light is seen (not blocked).
    """
    mesh = check_mesh(mesh)
    chunk_rays = _positive_int("chunk_rays", chunk_rays)
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise InvlightError(f"points must have shape (P, 3); got {describe_shape(points.shape)}")
    count = len(points)
    directions = np.asarray(directions, np.float64)
    if directions.ndim == 2 and directions.shape[-1] == 3:
        directions = np.broadcast_to(directions[None], (count,) + directions.shape)
    if directions.ndim != 3 or directions.shape[0] != count or directions.shape[2] != 3:
        raise InvlightError(f"directions must have shape (K, 3) or (P, K, 3) with P = {count}; got "
                            f"{describe_shape(directions.shape)}")
    if not np.all(np.isfinite(directions)):
        raise InvlightError("directions must be finite")
    if not (isinstance(offset, (int, float)) and not isinstance(offset, bool) and math.isfinite(offset)
            and offset > 0):
        raise InvlightError(f"offset must be a finite number > 0 (relative to the mesh size); got {offset!r}")
    directions = directions / np.maximum(np.linalg.norm(directions, axis=-1, keepdims=True), 1e-300)
    if face_index is not None:
        face_index = np.asarray(face_index)
        if face_index.shape != (count,) or not np.issubdtype(face_index.dtype, np.integer):
            raise InvlightError(f"face_index must be ({count},) integers, one face per point; got "
                                f"{describe_shape(face_index.shape)} {face_index.dtype}")
        if count and (np.any(face_index < 0) or np.any(face_index >= len(mesh.faces))):
            raise InvlightError(f"face_index must name faces of the mesh (0 … {len(mesh.faces) - 1})")
        lift = np.asarray(mesh.face_normals, np.float64)[face_index]
    elif normals is None:
        raise InvlightError("light_visibility needs face_index or normals (where the rays start from)")
    else:
        lift = None
    cast = np.ones(directions.shape[:2], bool)
    if normals is not None:
        normals = np.asarray(normals, np.float64)
        if normals.shape != points.shape:
            raise InvlightError(f"normals must have the shape of points {describe_shape(points.shape)}; got "
                                f"{describe_shape(normals.shape)}")
        cast &= np.einsum("pkc,pc->pk", directions, normals) > 0
        if lift is None:
            lift = normals / np.maximum(np.linalg.norm(normals, axis=-1, keepdims=True), 1e-300)
    if face_index is not None:
        cast &= np.einsum("pkc,pc->pk", directions, lift) > 0
    visible = np.ones(directions.shape[:2], bool)
    origins = points + (float(offset) * float(mesh.scale)) * lift
    point_index, light_index = np.nonzero(cast)
    if point_index.size:
        intersector = ray_intersector(mesh, engine)
        for start in range(0, point_index.size, chunk_rays):
            rows, lights = point_index[start:start + chunk_rays], light_index[start:start + chunk_rays]
            hit = np.asarray(intersector.intersects_any(origins[rows], directions[rows, lights]), bool)
            visible[rows[hit], lights[hit]] = False
    return visible


class LightVisibility:
    """The visibility of distant lights from every pixel of a capture: ``V(directions)``.

    What ``fit_lighting(..., model=Directional(), visibility=V)`` calls to re-cast the shadow
    rays at its current light directions (:func:`light_visibility` on each image's surface
    points). Made by :func:`invlight.capture.image_normals` (``visibility=True``) from a mesh
    and cameras, or from GBuffers directly.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The mesh the GBuffers were rendered from (and the occluders).
    gbuffers : iterable of GBuffer
        One per image, from :func:`invlight.geometry.render_normals`, all of one size (H, W);
        read once, one at a time.
    engine, offset : see :func:`light_visibility`
    penumbra_degrees : float, keyword-only
        0 (default): a point light, one ray per pixel and light, sharp shadows. Above 0: a disc
        light of this angular radius (the sun's is 0.27°), V the fraction of ``penumbra_rays``
        directions spread uniformly over its cone (a golden-angle spiral on the spherical cap)
        that escape: a soft penumbra. The cosine max(0, n·ω) stays the centre's (exact to
        1 − cos r, 1e-5 for the sun).
    penumbra_rays : int, keyword-only
        Rays per pixel and light of the penumbra (the error of V is about 1/``penumbra_rays``).

    Notes
    -----
    ``V(directions)`` with directions (K, 3) (the same lights for every image) or (N, K, 3)
    (image i's lights) returns (N, H, W, K) float32: 1 where light k is seen from the pixel's
    point, 0 where the mesh blocks it (in between in a penumbra), 1 on the background (unused
    there).
    """

    def __init__(self, mesh, gbuffers, *, engine: str = "auto", offset: float = 1e-4,
                 penumbra_degrees: float = 0.0, penumbra_rays: int = 32):
        self.mesh = check_mesh(mesh)
        self.engine, self.offset = engine, offset
        if not (isinstance(penumbra_degrees, (int, float)) and not isinstance(penumbra_degrees, bool)
                and 0 <= penumbra_degrees < 90):
            raise InvlightError(f"penumbra_degrees must be a number in [0, 90) (the light's angular radius); "
                                f"got {penumbra_degrees!r}")
        self.penumbra_degrees = float(penumbra_degrees)
        self.penumbra_rays = _positive_int("penumbra_rays", penumbra_rays) if penumbra_degrees > 0 else 1
        # Only the used pixels' points, normals and faces are kept (an iterable of GBuffers is
        # read one at a time).
        self._valid, self._points, self._normals, self._faces = [], [], [], []
        size = None
        for g in gbuffers:
            if not isinstance(g, GBuffer):
                raise InvlightError(f"gbuffers must hold GBuffers from render_normals; got {type(g).__name__}")
            if size is not None and np.shape(g.normals)[:2] != size:
                raise InvlightError(f"gbuffers must share one image size; got {size} and {np.shape(g.normals)[:2]}")
            size = np.shape(g.normals)[:2]
            normals = np.asarray(g.normals, np.float64)
            valid = np.asarray(g.mask, bool) & np.all(np.isfinite(normals), axis=-1) & np.any(normals != 0, axis=-1)
            faces = np.asarray(g.face_index)[valid]
            if np.any(faces < 0) or np.any(faces >= len(self.mesh.faces)):
                raise InvlightError("gbuffers must come from render_normals of this mesh (face indices out of range)")
            self._valid.append(valid)
            self._points.append(np.asarray(g.points, np.float64)[valid])
            self._normals.append(normals[valid])
            self._faces.append(faces)
        if size is None:
            raise InvlightError("gbuffers is empty: give one GBuffer per image")
        self.shape = (len(self._valid),) + tuple(size)

    def __call__(self, directions) -> np.ndarray:
        directions = np.asarray(directions, np.float64)
        count = self.shape[0]
        if directions.ndim == 2:
            directions = np.broadcast_to(directions, (count,) + directions.shape)
        if directions.ndim != 3 or directions.shape[0] != count or directions.shape[2] != 3:
            raise InvlightError(f"directions must have shape (K, 3) or ({count}, K, 3); got "
                                f"{describe_shape(directions.shape)}")
        lights = directions.shape[1]
        result = np.ones(self.shape + (lights,), np.float32)
        for i in range(count):
            cone = self._cone(directions[i])  # (K × rays, 3)
            seen = light_visibility(self.mesh, self._points[i], cone, face_index=self._faces[i],
                                    normals=self._normals[i], engine=self.engine, offset=self.offset)
            result[i][self._valid[i]] = seen.reshape(-1, lights, self.penumbra_rays).mean(axis=-1)
        return result

    def _cone(self, directions):
        """(K, 3) light directions → (K × rays, 3): each one's cone of rays (itself without a penumbra)."""
        directions = directions / np.linalg.norm(directions, axis=-1, keepdims=True)
        if self.penumbra_rays == 1:
            return directions
        rays = self.penumbra_rays
        index = np.arange(rays) + 0.5
        # Uniform in solid angle over the cap: cos θ uniform in [cos r, 1]; azimuths by the golden angle.
        cos_theta = 1.0 - (1.0 - math.cos(math.radians(self.penumbra_degrees))) * index / rays
        sin_theta = np.sqrt(np.maximum(1.0 - cos_theta**2, 0.0))
        azimuth = (2.0 * math.pi * _GOLDEN) * np.arange(rays)
        tangent, bitangent = tangent_frames(directions)
        cone = (cos_theta[None, :, None] * directions[:, None, :]
                + (sin_theta * np.cos(azimuth))[None, :, None] * tangent[:, None, :]
                + (sin_theta * np.sin(azimuth))[None, :, None] * bitangent[:, None, :])
        return cone.reshape(-1, 3)
