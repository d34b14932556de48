"""How a depth map's pixels become surface points: an orthographic or a pinhole view.

Both are ``point(d) = base + d · slope`` per pixel (affine in the depth, so the normals of
:func:`invlight.capture.surface_normals` are differentiable in it), in OpenCV axes (x right, y
down, z forward along the optical axis; docs/conventions.md).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from invlight.cameras import PinholeCamera
from invlight.errors import InvlightError

__all__ = ["DepthView", "depth_view"]


class DepthView(NamedTuple):
    """The back-projection of an (H, W) depth map: ``point = base + depth · slope``.

    Attributes
    ----------
    base, slope : (H, W, 3) float64
        The point of each pixel at depth 0, and its change per unit of depth.
    directions : (H, W, 3) float64
        Each pixel's unit viewing direction (into the scene).
    footprint : float or None
        Orthographic: the pixel size (depth units per pixel). Perspective: None (the footprint
        is depth / ``focal``).
    focal : float or None
        Perspective: √(fx fy) in pixels.
    """

    base: np.ndarray
    slope: np.ndarray
    directions: np.ndarray
    footprint: float | None
    focal: float | None

    def footprints(self, depth) -> np.ndarray:
        """(H, W) the size of each pixel on the surface at ``depth``, in depth units."""
        if self.footprint is not None:
            return np.full(np.shape(depth), self.footprint)
        return np.asarray(depth, np.float64) / self.focal


def depth_view(shape, *, intrinsics=None, orthographic=None) -> DepthView:
    """The view of a depth map of ``shape`` (H, W): exactly one of the two keywords.

    Parameters
    ----------
    shape : (int, int)
        (H, W).
    intrinsics : PinholeCamera or (fx, fy, cx, cy), keyword-only
        A pinhole camera (invlight's pixel coordinates: the upper-left pixel's centre is (0.5,
        0.5)); four numbers are a distortion-free camera at the origin, so the points and normals
        are in its OpenCV frame (a posed :class:`~invlight.cameras.PinholeCamera`: world frame,
        as :func:`invlight.capture.depth_normals`). The depth is z-depth along the optical axis.
    orthographic : float, keyword-only
        The pixel size in depth units (> 0): pixel (i, j) sees the point ((j + ½) s, (i + ½) s, d).

    Raises
    ------
    InvlightError
        Neither or both keywords, a non-positive or non-finite pixel size, intrinsics that are not
        four finite numbers with positive focal lengths, a camera of another size.
    """
    height, width = shape
    if (intrinsics is None) == (orthographic is None):
        raise InvlightError("give exactly one of intrinsics=(fx, fy, cx, cy) or orthographic=PIXEL_SIZE")
    if orthographic is not None:
        try:
            size = float(orthographic)
        except (TypeError, ValueError):
            size = math.nan
        if isinstance(orthographic, bool) or not (math.isfinite(size) and size > 0):
            raise InvlightError(f"the orthographic pixel size must be a finite number > 0; got {orthographic!r}")
        rows, columns = np.mgrid[0:height, 0:width].astype(np.float64) + 0.5
        base = np.stack([columns * size, rows * size, np.zeros_like(rows)], axis=-1)
        slope = np.broadcast_to(np.array([0.0, 0.0, 1.0]), base.shape).copy()
        return DepthView(base, slope, slope.copy(), size, None)
    if isinstance(intrinsics, PinholeCamera):
        camera = intrinsics
        if (camera.width, camera.height) != (width, height):
            raise InvlightError(f"the depth map is {width}x{height} but its camera is {camera.width}x{camera.height}")
    else:
        try:
            values = [float(v) for v in intrinsics]
        except (TypeError, ValueError):
            values = []
        if len(values) != 4 or not all(math.isfinite(v) for v in values) or min(values[:2]) <= 0:
            raise InvlightError(f"intrinsics must be four finite numbers fx, fy, cx, cy with fx, fy > 0; "
                                f"got {intrinsics!r}")
        camera = PinholeCamera(fx=values[0], fy=values[1], cx=values[2], cy=values[3], width=width, height=height)
    origins, directions = camera.rays()
    origins = np.broadcast_to(np.asarray(origins, np.float64), directions.shape)
    directions = np.asarray(directions, np.float64)
    along = directions @ np.asarray(camera.basis()[2], np.float64)  # the rays' cosines with the optical axis
    return DepthView(origins.copy(), directions / along[..., None], directions, None,
                     math.sqrt(float(camera.fx) * float(camera.fy)))
