"""Environment-map formats: pixel ↔ direction mappings, exact solid angles, detection, resampling.

Every format maps pixel (row i, column j) to a unit world direction (z up, docs/conventions.md) and
to the exact solid angle of the region of the sphere that the pixel represents; the solid angles
of a full map sum to 4π. The tables depend only on the map's (H, W) and its format (static
configuration), so they are computed once in float64 numpy and cached.

Formats (names are the values of ``format=``):

``"latlong"``
    Equirectangular, H × W: θ = π (i + ½)/H, φ = π − 2π (j + ½)/W. Row 0 is the zenith (+z),
    the centre column looks along +x, moving right turns toward −y. Pixel (i, j) is the cell
    θ ∈ [π i/H, π (i + 1)/H], φ over 2π/W: Ω = (2π/W)(cos θ_top − cos θ_bottom).
``"exr-latlong"``
    OpenEXR's lat-long (ImfEnvmap.cpp): pixel *centres* on a grid with row 0 exactly on the
    north pole and row H − 1 on the south pole (latitude +π/2 … −π/2 over H − 1 steps), and
    column 0 and column W − 1 both on longitude ±π (longitude +π … −π over W − 1 steps).
    Directions are OpenEXR's, y up, mapped to the world frame by d_world = (d.z, d.x, d.y), which
    makes the map look the same way as ``"latlong"``. Each pixel represents the cell of
    half a grid step around its centre, clipped to the sphere: the first and last rows are polar
    caps of half a step (split into W − 1 full and 2 half columns), and the duplicated columns 0
    and W − 1 each represent half a column (the half on their own side of the ±π seam), so the
    cells tile the sphere exactly once.
``"angular"``
    Debevec's light-probe format, S × S: u = 2(j + ½)/S − 1, v = 1 − 2(i + ½)/S, r = √(u² + v²),
    θ = π r from +x, d = (cos θ, −(u/r) sin θ, (v/r) sin θ). The solid-angle density is
    π sin(π r)/r per unit (u, v) area; Ω of a pixel is its integral over the pixel ∩ the unit
    disc (exact, see below), 0 outside the disc.
``"mirrorball"``
    An orthographic photo of a mirrored sphere filling S × S, the camera looking along +x:
    n = (−√(1 − r²), −u, v), d = 2 √(1 − r²) n + (1, 0, 0). The density is 4 per unit (u, v)
    area; Ω = 4 · area(pixel ∩ unit disc).
``"cube"``
    OpenEXR's cube map (ImfEnvmap.cpp): six square faces of size s = min(W, H/6) stacked
    vertically in the order +X, −X, +Y, −Y, +Z, −Z of OpenEXR's y-up frame, with the per-face
    orientation of ``CubeMap::pixelPosition``/``direction``; pixel centres lie on a grid
    of s points from −1 to +1 across each face, so the outermost pixels lie on the cube's edges.
    Each pixel represents half a grid step around its centre, clipped to its face (edge pixels
    half a cell, corner pixels a quarter), so the six faces tile the sphere exactly.
``"vcross"`` / ``"hcross"``
    HDR Shop's vertical cross (3 faces wide, 4 tall: top; left, front, right; bottom; back
    upside down) and horizontal cross (4 × 3: left, front, right, back in the middle row; top
    and bottom above and below the front), front = +x, up = +z, right = −y, as seen from inside.
    Pixel centres at (i + ½, j + ½) of each face; pixels outside the faces are not part of the
    map.

Exact solid angles: for cube-like formats each pixel is a rectangle [a0, a1] × [b0, b1] on a
face plane at unit distance, whose solid angle is
F(a1, b1) − F(a0, b1) − F(a1, b0) + F(a0, b0) with F(a, b) = atan2(a b, √(1 + a² + b²)) (not
the (1 + a² + b²)^(−3/2) approximation). For the disc formats a density ρ(r) = f′(r)/r on the
(u, v) plane integrates over a pixel by Green's theorem to ∮ f(min(r, 1)) dψ around its
boundary; each straight pixel edge is integrated in its polar angle, split where it crosses
the unit circle, with Gauss–Legendre quadrature on the part inside (smooth) and exactly
outside (f constant), so rim pixels get exactly the solid angle of their part inside the disc.

Pixels with zero solid angle (outside the disc or the cross) are not valid: their direction is
(0, 0, 0). Rim pixels of the disc formats whose centre lies just outside the unit circle but
which overlap the disc are valid; their direction is that of the nearest point of the circle.

Continuous pixel coordinates (:func:`direction_to_pixel`, :func:`resample`) follow
docs/conventions.md: pixel (i, j) covers [i, i + 1) × [j, j + 1) and has its centre at
(i + ½, j + ½), for every format (for the OpenEXR formats too, whose own ``pixelPosition`` is
this minus ½).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from invlight.errors import InvlightError, describe_shape
from invlight.frames import frame_matrix
from invlight.vocabulary import ENVMAP_FORMATS

__all__ = [
    "FORMATS",
    "EnvironmentMap",
    "check_format",
    "map_shape",
    "pixel_directions",
    "solid_angles",
    "valid_pixels",
    "direction_to_pixel",
    "detect_format",
    "resample",
]

#: Format name → one-line description (the values accepted by every ``format=`` argument):
#: :data:`invlight.vocabulary.ENVMAP_FORMATS`, plain Python that the command line reads at start-up.
FORMATS: dict[str, str] = ENVMAP_FORMATS


def check_format(format: str, *, name: str = "format") -> str:
    """Return ``format`` if it is a known format name; :class:`InvlightError` otherwise."""
    if format not in FORMATS:
        raise InvlightError(f"{name} must be one of {', '.join(FORMATS)}; got {format!r}")
    return format


def map_shape(shape, *, name: str = "shape") -> tuple[int, int]:
    """(H, W) from a shape (H, W) or (H, W, C), checked to be positive integers."""
    try:
        dims = tuple(int(s) for s in shape)
    except TypeError:
        raise InvlightError(f"{name} must be (H, W) or (H, W, C); got {shape!r}") from None
    if len(dims) not in (2, 3) or min(dims[:2]) < 1:
        raise InvlightError(f"{name} must be (H, W) or (H, W, C); got {describe_shape(dims)}")
    return dims[0], dims[1]


# --- cube-like layouts --------------------------------------------------------------------------


@dataclass(frozen=True)
class _Face:
    """One square face: its tile in the image and its frame (world directions).

    A point of the face with image-right coordinate a and image-up coordinate b (both in
    [−1, 1]) looks along ``centre + a · right + b · up``.
    """

    tile_row: int
    tile_col: int
    centre: tuple[float, float, float]
    right: tuple[float, float, float]
    up: tuple[float, float, float]


def _exr_to_world(vector) -> tuple[float, float, float]:
    return tuple(float(x) for x in frame_matrix("openexr") @ np.asarray(vector, float))


# OpenEXR's cube (ImfEnvmap.cpp, CubeMap::pixelPosition and CubeMap::direction), in its y-up
# frame. With a = image right and b = image up of a face tile, the two functions give:
#   +X: (1, b, a)   −X: (−1, b, −a)   +Y: (a, 1, b)   −Y: (a, −1, −b)   +Z: (−a, b, 1)   −Z: (a, b, −1)
_EXR_CUBE = tuple(
    _Face(index, 0, _exr_to_world(c), _exr_to_world(r), _exr_to_world(u))
    for index, (c, r, u) in enumerate(
        [
            ((1, 0, 0), (0, 0, 1), (0, 1, 0)),
            ((-1, 0, 0), (0, 0, -1), (0, 1, 0)),
            ((0, 1, 0), (1, 0, 0), (0, 0, 1)),
            ((0, -1, 0), (1, 0, 0), (0, 0, -1)),
            ((0, 0, 1), (-1, 0, 0), (0, 1, 0)),
            ((0, 0, -1), (1, 0, 0), (0, 1, 0)),
        ]
    )
)

# The crosses, in the world frame: front +x, up +z, right −y, as seen from inside; each face
# continues its neighbours across the shared edges of the unfolded cube.
_FRONT = _Face(1, 1, (1, 0, 0), (0, -1, 0), (0, 0, 1))
_LEFT = _Face(1, 0, (0, 1, 0), (1, 0, 0), (0, 0, 1))
_RIGHT = _Face(1, 2, (0, -1, 0), (-1, 0, 0), (0, 0, 1))
_TOP = _Face(0, 1, (0, 0, 1), (0, -1, 0), (-1, 0, 0))
_BOTTOM = _Face(2, 1, (0, 0, -1), (0, -1, 0), (1, 0, 0))
_VCROSS = (_TOP, _LEFT, _FRONT, _RIGHT, _BOTTOM, _Face(3, 1, (-1, 0, 0), (0, -1, 0), (0, 0, -1)))
_HCROSS = (_TOP, _LEFT, _FRONT, _RIGHT, _BOTTOM, _Face(1, 3, (-1, 0, 0), (0, 1, 0), (0, 0, 1)))


def _cube_layout(shape: tuple[int, int], format: str):
    """(faces, face size s, edge_grid) of a cube-like format; checks the shape."""
    height, width = shape
    if format == "cube":
        # OpenEXR's CubeMap::sizeOfFace takes min(W, H / 6) of any image; a shape that is not
        # 1:6 is not a cube map (a 2:1 lat-long map read as one gives wrong numbers), so refuse.
        if height != 6 * width or width < 2:
            raise InvlightError(
                f"a cube map is six square faces of at least 2 × 2 pixels stacked vertically, "
                f"1:6 (width:height); got {width} × {height}"
            )
        return _EXR_CUBE, width, True
    columns, rows = (3, 4) if format == "vcross" else (4, 3)
    if width * rows != height * columns:
        raise InvlightError(
            f"a {format} map must be {columns}:{rows} (width:height); got {width} × {height}"
        )
    size = width // columns
    if size * columns != width:
        raise InvlightError(
            f"a {format} map's width must be a multiple of {columns}; got {width}"
        )
    return (_VCROSS if format == "vcross" else _HCROSS), size, False


def _face_grid(size: int, edge_grid: bool):
    """Per in-face index: centre coordinate and cell bounds along one axis, in [−1, 1].

    Returned increasing with the index (image right for columns; for rows the caller flips).
    """
    k = np.arange(size, dtype=np.float64)
    if edge_grid:
        # OpenEXR: centres on s points from −1 to 1; a cell is half a step either side, clipped.
        step = 2.0 / (size - 1)
        centre = k * step - 1.0
        lower = np.maximum(centre - step / 2, -1.0)
        upper = np.minimum(centre + step / 2, 1.0)
    else:
        centre = 2.0 * (k + 0.5) / size - 1.0
        lower = 2.0 * k / size - 1.0
        upper = 2.0 * (k + 1.0) / size - 1.0
    return centre, lower, upper


def _rectangle_solid_angle(a0, a1, b0, b1):
    """Exact solid angle of [a0, a1] × [b0, b1] on a plane at unit distance."""

    def corner(a, b):
        return np.arctan2(a * b, np.sqrt(1.0 + a * a + b * b))

    return corner(a1, b1) - corner(a0, b1) - corner(a1, b0) + corner(a0, b0)


def _cube_tables(shape, format):
    faces, size, edge_grid = _cube_layout(shape, format)
    height, width = shape
    directions = np.zeros((height, width, 3))
    solid = np.zeros((height, width))
    centre, lower, upper = _face_grid(size, edge_grid)
    # Image rows run downward, the face's "up" coordinate b upward: b of in-face row t is minus
    # the grid coordinate of index t.
    b_centre, b_lower, b_upper = -centre, -upper, -lower
    a = centre[None, :]
    b = b_centre[:, None]
    omega = _rectangle_solid_angle(
        lower[None, :], upper[None, :], b_lower[:, None], b_upper[:, None]
    )
    for face in faces:
        vectors = (
            np.asarray(face.centre)[None, None, :]
            + a[..., None] * np.asarray(face.right)
            + b[..., None] * np.asarray(face.up)
        )
        vectors /= np.linalg.norm(vectors, axis=-1, keepdims=True)
        rows = slice(face.tile_row * size, (face.tile_row + 1) * size)
        cols = slice(face.tile_col * size, (face.tile_col + 1) * size)
        directions[rows, cols] = vectors
        solid[rows, cols] = omega
    return directions, solid


# --- disc formats (angular, mirrorball) ---------------------------------------------------------

# f(r) with f'(r) = r · density(r) and f(0) = 0, so that Ω(region) = ∮ f(min(r, 1)) dψ.
_DISC_POTENTIAL = {
    "angular": lambda r: 1.0 - np.cos(np.pi * r),  # density π sin(π r)/r
    "mirrorball": lambda r: 2.0 * r * r,  # density 4
}
_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(16)


def _edge_integrals(offset, start, end, potential):
    """∫ f(min(r, 1)) dα along the line {x = offset} from y = start to y = end, α = atan(y/offset).

    With r = |offset| / cos α. Arrays broadcast; 0 where offset == 0 (a radial line: dψ = 0).
    The part of the edge inside the unit circle, |α| ≤ acos|offset|, is integrated by 16-point
    Gauss–Legendre (the integrand is analytic there); outside f(1) is constant.
    """
    offset, start, end = np.broadcast_arrays(offset, start, end)
    safe = np.where(offset == 0.0, 1.0, offset)
    alpha0 = np.arctan(start / safe)
    alpha1 = np.arctan(end / safe)
    low, high = np.minimum(alpha0, alpha1), np.maximum(alpha0, alpha1)
    limit = np.arccos(np.minimum(np.abs(safe), 1.0))
    inside_low = np.maximum(low, -limit)
    inside_high = np.minimum(high, limit)
    inside = np.maximum(inside_high - inside_low, 0.0)
    middle = 0.5 * (inside_low + inside_high)
    alpha = middle[..., None] + 0.5 * inside[..., None] * _GAUSS_NODES
    radius = np.minimum(np.abs(safe)[..., None] / np.cos(alpha), 1.0)
    quadrature = 0.5 * inside * np.sum(_GAUSS_WEIGHTS * potential(radius), axis=-1)
    total = quadrature + potential(1.0) * ((high - low) - inside)
    return np.where(offset == 0.0, 0.0, np.sign(alpha1 - alpha0) * total)


def _disc_solid_angles(size: int, format: str) -> np.ndarray:
    potential = _DISC_POTENTIAL[format]
    grid = 2.0 * np.arange(size + 1) / size - 1.0  # pixel edges: u of column edges
    v_edges = -grid  # v of row edges (row 0's top edge is v = 1)
    # Line u = c, going up (v increasing): dψ = c dv/(c² + v²) = +dα, α = atan(v/c).
    # Line v = c, going right (u increasing): dψ = −c du/(c² + u²) = −dα, α = atan(u/c).
    # Counter-clockwise boundary of pixel (i, j): bottom edge rightward, right edge upward,
    # top edge leftward, left edge downward.
    vertical = np.empty((size, size + 1))  # [i, k]: line u = grid[k] from v_edges[i+1] to v_edges[i]
    horizontal = np.empty((size + 1, size))  # [k, j]: line v = v_edges[k] from grid[j] to grid[j+1]
    block = 64  # rows per batch: bounds the (block, size, 16) temporaries
    for first in range(0, size + 1, block):
        rows = slice(first, min(first + block, size + 1))
        horizontal[rows] = -_edge_integrals(
            v_edges[rows, None], grid[None, :-1], grid[None, 1:], potential
        )
    for first in range(0, size, block):
        rows = slice(first, min(first + block, size))
        vertical[rows] = _edge_integrals(
            grid[None, :], v_edges[rows.start + 1 : rows.stop + 1, None],
            v_edges[rows, None], potential,
        )
    solid = horizontal[1:, :] + vertical[:, 1:] - horizontal[:-1, :] - vertical[:, :-1]
    # Pixels entirely outside the disc come out as rounding noise around 0.
    corner = np.minimum(np.abs(grid[:-1]), np.abs(grid[1:]))
    corner = np.where(grid[:-1] * grid[1:] <= 0, 0.0, corner)
    outside = corner[:, None] ** 2 + corner[None, :] ** 2 >= 1.0
    return np.where(outside, 0.0, np.maximum(solid, 0.0))


def _disc_tables(shape, format):
    height, width = shape
    if height != width:
        raise InvlightError(f"a {format} map must be square; got {height} × {width}")
    size = height
    centres = 2.0 * (np.arange(size) + 0.5) / size - 1.0
    u = centres[None, :]
    v = -centres[:, None]
    u, v = np.broadcast_arrays(u, v)
    radius = np.hypot(u, v)
    solid = _disc_solid_angles(size, format)
    # Rim pixels centred just outside the circle: the direction of the nearest circle point.
    scale = np.where(radius > 1.0, 1.0 / np.where(radius > 0, radius, 1.0), 1.0)
    u, v, radius = u * scale, v * scale, np.minimum(radius, 1.0)
    if format == "angular":
        theta = np.pi * radius
        # (u/r) sin θ = u · π sinc(r): finite at the centre, no division by r.
        ratio = np.pi * np.sinc(radius)
        directions = np.stack([np.cos(theta), -u * ratio, v * ratio], axis=-1)
    else:
        depth = np.sqrt(np.maximum(1.0 - radius * radius, 0.0))
        directions = np.stack(
            [2.0 * radius * radius - 1.0, -2.0 * depth * u, 2.0 * depth * v], axis=-1
        )
        directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
    directions = np.where((solid > 0)[..., None], directions, 0.0)
    return directions, solid


# --- lat-long formats ---------------------------------------------------------------------------


def _latlong_tables(shape):
    height, width = shape
    theta = np.pi * (np.arange(height) + 0.5) / height
    phi = np.pi - 2.0 * np.pi * (np.arange(width) + 0.5) / width
    directions = np.stack(
        np.broadcast_arrays(
            np.sin(theta)[:, None] * np.cos(phi)[None, :],
            np.sin(theta)[:, None] * np.sin(phi)[None, :],
            np.cos(theta)[:, None],
        ),
        axis=-1,
    )
    top = np.pi * np.arange(height) / height
    bottom = np.pi * (np.arange(height) + 1.0) / height
    # cos θ_top − cos θ_bottom, written as a product to keep precision near the poles.
    band = 2.0 * np.sin(0.5 * (top + bottom)) * np.sin(0.5 * (bottom - top))
    solid = np.broadcast_to((2.0 * np.pi / width) * band[:, None], (height, width)).copy()
    return directions, solid


def _exr_latlong_tables(shape):
    height, width = shape
    if height < 2 or width < 2:
        raise InvlightError(
            f"an OpenEXR lat-long map needs at least 2 × 2 pixels; got {height} × {width}"
        )
    lat_step = np.pi / (height - 1)
    lon_step = 2.0 * np.pi / (width - 1)
    latitude = np.pi / 2 - lat_step * np.arange(height)
    longitude = np.pi - lon_step * np.arange(width)
    directions = np.stack(
        np.broadcast_arrays(
            np.cos(latitude)[:, None] * np.cos(longitude)[None, :],
            np.cos(latitude)[:, None] * np.sin(longitude)[None, :],
            np.sin(latitude)[:, None],
        ),
        axis=-1,
    )
    upper = np.minimum(latitude + lat_step / 2, np.pi / 2)
    lower = np.maximum(latitude - lat_step / 2, -np.pi / 2)
    band = 2.0 * np.cos(0.5 * (upper + lower)) * np.sin(0.5 * (upper - lower))
    columns = np.full(width, lon_step)
    columns[0] = columns[-1] = lon_step / 2  # the ±π seam is shared by columns 0 and W − 1
    solid = band[:, None] * columns[None, :]
    return directions, solid


# --- public tables ------------------------------------------------------------------------------


@lru_cache(maxsize=8)  # 64 MB per 2048 × 1024 map
def _tables(shape: tuple[int, int], format: str):
    if format == "latlong":
        directions, solid = _latlong_tables(shape)
    elif format == "exr-latlong":
        directions, solid = _exr_latlong_tables(shape)
    elif format in ("angular", "mirrorball"):
        directions, solid = _disc_tables(shape, format)
    else:
        directions, solid = _cube_tables(shape, format)
    directions.setflags(write=False)
    solid.setflags(write=False)
    return directions, solid


def pixel_directions(shape, format: str) -> np.ndarray:
    """World unit direction of every pixel centre.

    Parameters
    ----------
    shape : (H, W) or (H, W, C) tuple of int
    format : str
        One of :data:`FORMATS`.

    Returns
    -------
    (H, W, 3) float64
        Read-only, cached per (H, W, format). (0, 0, 0) for pixels outside the map.
    """
    return _tables(map_shape(shape), check_format(format))[0]


def solid_angles(shape, format: str) -> np.ndarray:
    """Exact solid angle (steradians) of the region of the sphere each pixel represents.

    Parameters
    ----------
    shape : (H, W) or (H, W, C) tuple of int
    format : str

    Returns
    -------
    (H, W) float64
        Read-only, cached; sums to 4π; 0 outside the map (disc, cross).
    """
    return _tables(map_shape(shape), check_format(format))[1]


def valid_pixels(shape, format: str) -> np.ndarray:
    """Pixels that are part of the map (solid angle > 0).

    Parameters
    ----------
    shape : (H, W) or (H, W, C) tuple of int
    format : str
        One of :data:`FORMATS`.

    Returns
    -------
    (H, W) bool
    """
    return solid_angles(shape, format) > 0


# --- inverse mapping ----------------------------------------------------------------------------


def _as_directions(directions) -> np.ndarray:
    directions = np.asarray(directions, dtype=np.float64)
    if directions.ndim == 0 or directions.shape[-1] != 3:
        raise InvlightError(
            f"directions must have shape (..., 3); got {describe_shape(directions.shape)}"
        )
    norm = np.linalg.norm(directions, axis=-1, keepdims=True)
    if not np.all(np.isfinite(norm)) or np.any(norm == 0):
        raise InvlightError("directions must be finite and non-zero")
    return directions / norm


def direction_to_pixel(directions, shape, format: str):
    """Continuous pixel coordinates (rows, cols) where each direction lies in the map.

    Pixel (i, j) covers [i, i + 1) × [j, j + 1), its centre at (i + ½, j + ½) (docs/conventions.md),
    so ``floor`` of the result is the pixel index.

    Parameters
    ----------
    directions : (..., 3) float
        World directions (normalised here; must be non-zero).
    shape : (H, W) or (H, W, C) tuple of int
    format : str

    Returns
    -------
    rows, cols : (...) float64
    """
    shape = map_shape(shape)
    format = check_format(format)
    d = _as_directions(directions)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    height, width = shape
    if format == "latlong":
        theta = np.arctan2(np.hypot(x, y), z)
        phi = np.arctan2(y, x)
        rows = theta * height / np.pi
        cols = np.mod((np.pi - phi) * width / (2.0 * np.pi), width)
        return rows, cols
    if format == "exr-latlong":
        _tables(shape, format)  # shape checks
        latitude = np.arctan2(z, np.hypot(x, y))
        longitude = np.arctan2(y, x)
        rows = (np.pi / 2 - latitude) * (height - 1) / np.pi + 0.5
        cols = (np.pi - longitude) * (width - 1) / (2.0 * np.pi) + 0.5
        return rows, cols
    if format in ("angular", "mirrorball"):
        _tables(shape, format)
        lateral = np.hypot(y, z)
        if format == "angular":
            radius = np.arctan2(lateral, x) / np.pi
            # unit vector of (u, v) = (−y, z)/|(y, z)|; on the ±x axis any direction will do
            safe = np.where(lateral > 0, lateral, 1.0)
            u = np.where(lateral > 0, -y / safe, 1.0) * radius
            v = np.where(lateral > 0, z / safe, 0.0) * radius
        else:
            # the ball normal bisects the view direction (+x) and d reversed: n ∝ d − (1, 0, 0)
            normal = d - np.array([1.0, 0.0, 0.0])
            length = np.linalg.norm(normal, axis=-1)
            safe = np.where(length > 0, length, 1.0)
            u = np.where(length > 0, -normal[..., 1] / safe, 1.0)
            v = np.where(length > 0, normal[..., 2] / safe, 0.0)
        return (1.0 - v) * height / 2.0, (u + 1.0) * width / 2.0
    faces, size, edge_grid = _cube_layout(shape, format)
    which, a, b = _cube_face_coordinates(d, faces)
    tile_rows = np.array([face.tile_row for face in faces])[which]
    tile_cols = np.array([face.tile_col for face in faces])[which]
    if edge_grid:
        col, row = (a + 1.0) * (size - 1) / 2.0 + 0.5, (1.0 - b) * (size - 1) / 2.0 + 0.5
    else:
        col, row = (a + 1.0) * size / 2.0, (1.0 - b) * size / 2.0
    return tile_rows * size + row, tile_cols * size + col


def _cube_face_coordinates(d, faces):
    """Face index (...) and face-plane coordinates a (right), b (up) of unit directions d."""
    centres = np.array([face.centre for face in faces], dtype=np.float64)
    rights = np.array([face.right for face in faces], dtype=np.float64)
    ups = np.array([face.up for face in faces], dtype=np.float64)
    along = d @ centres.T  # (..., 6)
    which = np.argmax(along, axis=-1)  # ties: the first face, as OpenEXR's order does
    depth = np.take_along_axis(along, which[..., None], axis=-1)[..., 0]
    a = np.sum(d * rights[which], axis=-1) / depth
    b = np.sum(d * ups[which], axis=-1) / depth
    return which, a, b


# --- detection ----------------------------------------------------------------------------------


#: The fraction of the used pixels' mean value below which unused cells or corners count as
#: empty in :func:`detect_format` (real maps: 0 to 1.5 %; a photograph: tens of percent).
EMPTY_FRACTION = 0.05


def _cells_unused(format: str):
    """(row, column) tiles of a cross that hold no face."""
    faces = _VCROSS if format == "vcross" else _HCROSS
    rows, columns = (4, 3) if format == "vcross" else (3, 4)
    used = {(face.tile_row, face.tile_col) for face in faces}
    return [(r, c) for r in range(rows) for c in range(columns) if (r, c) not in used]


def _emptiness(image, format: str) -> float:
    """How full the parts of ``image`` that ``format`` leaves unused are: the largest mean
    |value| of a cross's unused cells, or the mean of a disc format's corners (pixel centres
    5 % of the radius outside the disc: rim pixels blur into them), over the used pixels' mean."""
    magnitude = np.max(np.abs(np.nan_to_num(np.asarray(image, np.float64), posinf=0, neginf=0)), axis=-1)
    height, width = magnitude.shape
    if format in ("vcross", "hcross"):
        size = width // (3 if format == "vcross" else 4)
        unused = np.zeros(magnitude.shape, bool)
        fullest = 0.0
        for r, c in _cells_unused(format):
            cell = magnitude[r * size:(r + 1) * size, c * size:(c + 1) * size]
            unused[r * size:(r + 1) * size, c * size:(c + 1) * size] = True
            fullest = max(fullest, float(cell.mean()))
        used_mean = float(magnitude[~unused].mean())
    else:
        centres = 2.0 * (np.arange(height) + 0.5) / height - 1.0
        radius = np.hypot(centres[None, :], centres[:, None])
        fullest = float(magnitude[radius > 1.05].mean())
        used_mean = float(magnitude[radius < 1.0].mean())
    return fullest / used_mean if used_mean > 0 else (0.0 if fullest == 0 else math.inf)


def detect_format(shape, *, header=None, image=None) -> str:
    """The format of a map from its EXR ``envmap`` header attribute, or else its shape and,
    given the pixels, its content.

    The aspect ratio alone takes any 4:3 photograph for a horizontal cross. With ``image``,
    a cross is accepted only if its six unused cells are empty, and a square image is called
    a probe or mirror ball only if its corners (outside the disc) are empty, as in every real
    map (empty: a mean below :data:`EMPTY_FRACTION` of the used pixels'). Otherwise the error
    lists each format considered and why it did not fit.

    Parameters
    ----------
    shape : (H, W) or (H, W, C) tuple of int
    header : mapping, optional
        An image header; its ``"envmap"`` entry (OpenEXR's attribute: latlong or cube) decides
        when present: latlong → ``"exr-latlong"``, cube → ``"cube"``.
    image : (H, W, C) array, optional, keyword-only
        The map's pixels, for the content checks (without it, the shape decides alone).

    Returns
    -------
    str
        ``"latlong"`` for 2:1, ``"vcross"`` for 3:4, ``"hcross"`` for 4:3, ``"cube"`` for 1:6.

    Raises
    ------
    InvlightError
        For a square map (angular or mirrorball: say which with ``format=``) and for a shape
        or content no format fits, naming each format and why.
    """
    height, width = map_shape(shape)
    envmap = None if header is None else header.get("envmap")
    if envmap is not None:
        text = str(getattr(envmap, "name", envmap)).lower()
        if "latlong" in text or "lat_long" in text:
            return "exr-latlong"
        if "cube" in text:
            return "cube"
        raise InvlightError(f"unknown OpenEXR envmap attribute {envmap!r}: expected latlong or cube")
    if image is not None and tuple(np.shape(image)[:2]) != (height, width):
        raise InvlightError(f"image {describe_shape(np.shape(image))} does not have the shape {(height, width)}")
    if width == 2 * height:
        return "latlong"
    if height == 6 * width:
        return "cube"
    reasons = {
        "latlong": "needs 2:1 (width:height)",
        "cube": "needs 1:6 (OpenEXR's six faces stacked)",
    }
    for format, (columns, rows) in (("vcross", (3, 4)), ("hcross", (4, 3))):
        if width * rows != height * columns or width % columns:
            reasons[format] = f"needs {columns}:{rows} with a width divisible by {columns}"
            continue
        if image is None:
            return format
        fullness = _emptiness(image, format)
        if fullness <= EMPTY_FRACTION:
            return format
        reasons[format] = (f"{columns}:{rows} fits, but the cross's six unused cells are not empty "
                           f"(the fullest holds {100 * fullness:.3g}% of the faces' mean value)")
    if height == width:
        corners = None if image is None else _emptiness(image, "angular")
        if corners is None or corners <= EMPTY_FRACTION:
            raise InvlightError(
                f"a square map ({height} × {width}) is angular or mirrorball: give the format "
                "(--format angular or --format mirrorball)"
            )
        reasons["angular, mirrorball"] = (f"square, but the corners outside the disc are not empty "
                                          f"({100 * corners:.3g}% of the disc's mean value)")
    else:
        reasons["angular, mirrorball"] = "need a square image"
    listed = "; ".join(f"{name}: {why}" for name, why in reasons.items())
    raise InvlightError(
        f"a {width} × {height} image (width × height) fits no environment-map format ({listed}); "
        "it may not be an environment map; give --format to read it as one anyway"
    )


# --- resampling ---------------------------------------------------------------------------------


@lru_cache(maxsize=4)
def _resampling_plan(source_shape, source_format, target_shape, target_format, samples):
    """Flat source indices (T, 4·k²) and weights of bilinear interpolation, k² samples per pixel."""
    width = source_shape[1]
    count = target_shape[0] * target_shape[1]
    if samples == 1:
        directions = pixel_directions(target_shape, target_format).reshape(count, 1, 3)
    else:
        directions = _supersample_directions(target_shape, target_format, samples)
    directions = directions.reshape(count, samples * samples, 3)
    present = np.linalg.norm(directions, axis=-1) > 0  # samples outside a disc or cross
    safe = np.where(present[..., None], directions, np.array([1.0, 0.0, 0.0]))
    rows, cols = direction_to_pixel(safe, source_shape, source_format)
    # bilinear between the four nearest pixel centres (centres at index + ½)
    rows, cols = rows - 0.5, cols - 0.5
    row0, col0 = np.floor(rows), np.floor(cols)
    frac_row, frac_col = rows - row0, cols - col0
    row0, col0 = row0.astype(np.int64), col0.astype(np.int64)
    source_valid = valid_pixels(source_shape, source_format)
    if source_format in _CUBE_FORMATS:
        neighbours = _cube_neighbours(safe, source_shape, source_format)
    else:
        neighbours = None
    indices, weights = [], []
    for dr, wr in ((0, 1.0 - frac_row), (1, frac_row)):
        for dc, wc in ((0, 1.0 - frac_col), (1, frac_col)):
            if neighbours is None:
                r, c = _wrap(row0 + dr, col0 + dc, source_shape, source_format)
            else:
                r, c, wr, wc = neighbours[(dr, dc)]
            indices.append(r * width + c)
            weights.append(wr * wc * source_valid[r, c] * present)
    indices = np.concatenate(indices, axis=-1)
    weights = np.concatenate(weights, axis=-1)
    total = weights.sum(axis=-1, keepdims=True)
    weights = np.where(total > 0, weights / np.where(total > 0, total, 1.0), 0.0)
    weights *= valid_pixels(target_shape, target_format).reshape(-1, 1)
    return indices, weights


_CUBE_FORMATS = ("cube", "vcross", "hcross")


def _cube_neighbours(directions, shape, format):
    """Bilinear neighbours on a cube: the four pixel centres around each direction on its face.

    A neighbour beyond the face's edge is the pixel of the adjacent face that contains the
    direction of that (extrapolated) centre, so interpolation continues across the seams.
    Returns {(dr, dc): (rows, cols, row weight, column weight)}.
    """
    faces, size, edge_grid = _cube_layout(shape, format)
    which, a, b = _cube_face_coordinates(directions, faces)
    if edge_grid:
        to_index = lambda t: (t + 1.0) * (size - 1) / 2.0
        to_coordinate = lambda k: 2.0 * k / (size - 1) - 1.0
    else:
        to_index = lambda t: (t + 1.0) * size / 2.0 - 0.5
        to_coordinate = lambda k: 2.0 * (k + 0.5) / size - 1.0
    along_a, along_b = to_index(a), to_index(-b)  # index units, centres at integers
    a0, b0 = np.floor(along_a), np.floor(along_b)
    frac_a, frac_b = along_a - a0, along_b - b0
    centres = np.array([face.centre for face in faces], dtype=np.float64)[which]
    rights = np.array([face.right for face in faces], dtype=np.float64)[which]
    ups = np.array([face.up for face in faces], dtype=np.float64)[which]
    result = {}
    for dr, wr in ((0, 1.0 - frac_b), (1, frac_b)):
        for dc, wc in ((0, 1.0 - frac_a), (1, frac_a)):
            point = (
                centres
                + to_coordinate(a0 + dc)[..., None] * rights
                - to_coordinate(b0 + dr)[..., None] * ups
            )
            rows, cols = direction_to_pixel(point, shape, format)
            rows = np.clip(np.floor(rows).astype(np.int64), 0, shape[0] - 1)
            cols = np.clip(np.floor(cols).astype(np.int64), 0, shape[1] - 1)
            result[(dr, dc)] = (rows, cols, wr, wc)
    return result


def _wrap(rows, cols, shape, format):
    """Neighbour indices inside the image: wrap around the lat-long seam and over the poles."""
    height, width = shape
    if format == "latlong":
        over = rows < 0
        under = rows >= height
        # crossing a pole lands on the same row, half way around
        cols = np.where(over | under, cols + width // 2, cols)
        rows = np.where(over, -1 - rows, np.where(under, 2 * height - 1 - rows, rows))
        return np.clip(rows, 0, height - 1), np.mod(cols, width)
    if format == "exr-latlong":
        # columns 0 and W − 1 are the same longitude: wrap over W − 1 columns
        return np.clip(rows, 0, height - 1), np.mod(cols, width - 1)
    # disc and cube formats: clamp to the image (cube faces: to the tile's nearest pixel)
    return np.clip(rows, 0, height - 1), np.clip(cols, 0, width - 1)


def _supersample_directions(shape, format, samples):
    """Directions of a k × k grid of sample points inside each pixel (..., k², 3)."""
    height, width = shape
    # The pixel centres of a k-times finer map of the same format: for every format but the
    # OpenEXR grids these are the centres of a k × k subdivision of each pixel.
    fine = pixel_directions((height * samples, width * samples), format)
    fine = fine.reshape(height, samples, width, samples, 3).transpose(0, 2, 1, 3, 4)
    return fine.reshape(height, width, samples * samples, 3)


def resample(image, *, source_format: str, target_format: str, shape, samples: int = 1):
    """Resample a map into another format and/or resolution.

    Each target pixel takes the bilinear interpolation of the four source pixel centres around
    the source position of its direction (:func:`direction_to_pixel`), averaged over a
    ``samples × samples`` grid of directions inside the target pixel (anti-aliasing when
    shrinking a map). Lat-long sources wrap across the ±π seam and over the poles; on cube-like
    sources a neighbour beyond a face's edge is the adjacent face's pixel in that direction,
    so interpolation continues across the seams; disc formats clamp to the image. Only valid
    source pixels take part (a neighbour outside the disc gets weight 0 and the others are
    renormalised). Pixels outside the target map are 0. The interpolation weights depend only on the shapes and formats: they are computed
    once (numpy) and applied as a JAX gather, so the result is jit-able and differentiable in
    ``image``.

    Parameters
    ----------
    image : (H, W, C) float
    source_format, target_format : str, keyword-only
    shape : (H', W') tuple of int, keyword-only
        Target size.
    samples : int, keyword-only
        Samples per target pixel along each axis (1: the pixel centre only). Exact for
        ``samples > 1`` only when the finer grid of the target format is a subdivision of its
        pixels (all formats here, except the OpenEXR pole/seam grids, where it is close).

    Returns
    -------
    (H', W', C) float
        dtype of ``image``.
    """
    import jax.numpy as jnp

    image = jnp.asarray(image)
    if image.ndim != 3:
        raise InvlightError(f"image must have shape (H, W, C); got {describe_shape(image.shape)}")
    source_shape = map_shape(image.shape, name="image")
    target_shape = map_shape(shape)
    check_format(source_format, name="source_format")
    check_format(target_format, name="target_format")
    if int(samples) != samples or samples < 1:
        raise InvlightError(f"samples must be a positive integer; got {samples!r}")
    indices, weights = _resampling_plan(
        source_shape, source_format, target_shape, target_format, int(samples)
    )
    flat = image.reshape(-1, image.shape[-1])
    gathered = flat[jnp.asarray(indices)]  # (T, n, C)
    result = jnp.einsum("tn,tnc->tc", jnp.asarray(weights, image.dtype), gathered)
    return result.reshape(target_shape + (image.shape[-1],))


# --- reading ------------------------------------------------------------------------------------


class EnvironmentMap(NamedTuple):
    """A map read from a file: ``image, format = invlight.io.read_envmap(path)``."""

    image: np.ndarray
    format: str
