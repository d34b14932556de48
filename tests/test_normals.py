"""Normals of a capture: mesh + camera files, depth maps, a ball in a photo; the CLI.

References are computed independently of :class:`PinholeCamera.rays`: rays from K, R, t with
plain numpy (OpenCV's ``undistortPoints`` for lens distortion), first hits from trimesh's
``ray.intersects_location``.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import trimesh
from skimage.morphology import erosion

from invlight import geometry
from invlight.cameras import PinholeCamera
from invlight.capture import depth_normals, mesh_normals, read_depth_map, sphere_normals_from_photo
from invlight.errors import InvlightError
from invlight.io import read_cameras, write_cameras

WIDTH, HEIGHT = 64, 48


def _capture():
    """Three cameras around a non-convex blob, one with OpenCV distortion, one off-centre."""
    distorted = PinholeCamera.look_at((3.2, 1.0, 1.4), (0.05, -0.1, 0.0), width=WIDTH,
                                      height=HEIGHT, fx=52.0, fy=50.0, cx=31.3, cy=24.6,
                                      k1=-0.12, k2=0.02, p1=0.001, p2=-0.0015)
    plain = PinholeCamera.look_at((-2.5, 2.4, 0.8), width=WIDTH, height=HEIGHT, fx=48.0)
    below = PinholeCamera.look_at((0.4, -3.0, -2.0), (0.0, 0.1, 0.1), width=WIDTH, height=HEIGHT,
                                  fx=55.0, cx=33.0, cy=22.0)
    return [("view_b.png", plain), ("view_a.png", distorted), ("view_c.png", below)]


@pytest.fixture(scope="module")
def blob():
    return geometry.primitive("blob", subdivisions=4)


def _reference_rays(camera: PinholeCamera):
    """World ray origins and directions through every pixel centre, from K, R, t only."""
    u, v = np.meshgrid(np.arange(camera.width) + 0.5, np.arange(camera.height) + 0.5)
    pixels = np.stack([u, v], axis=-1).reshape(-1, 2)
    if camera.has_distortion:
        # OpenCV's pixel centres are integers: its principal point is ours − ½.
        k_opencv = np.array([[camera.fx, 0, camera.cx - 0.5], [0, camera.fy, camera.cy - 0.5],
                             [0, 0, 1.0]])
        normalized = cv2.undistortPoints((pixels - 0.5).reshape(-1, 1, 2), k_opencv,
                                         camera.distortion, criteria=(cv2.TERM_CRITERIA_COUNT
                                                                      | cv2.TERM_CRITERIA_EPS, 100, 1e-14))
        normalized = normalized.reshape(-1, 2)
    else:
        k = np.array([[camera.fx, 0, camera.cx], [0, camera.fy, camera.cy], [0, 0, 1.0]])
        homogeneous = np.concatenate([pixels, np.ones((len(pixels), 1))], axis=1)
        normalized = (np.linalg.inv(k) @ homogeneous.T).T[:, :2]
    camera_rays = np.concatenate([normalized, np.ones((len(normalized), 1))], axis=1)
    rotation = np.asarray(camera.R)
    directions = camera_rays @ rotation  # Rᵀ d
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    origin = -rotation.T @ np.asarray(camera.t)
    return np.broadcast_to(origin, directions.shape).copy(), directions


def _reference_normals(mesh, camera, smooth: bool):
    """First-hit normals by trimesh's intersects_location (nearest hit per ray)."""
    from trimesh.triangles import points_to_barycentric

    origins, directions = _reference_rays(camera)
    locations, ray_index, triangle = mesh.ray.intersects_location(origins, directions,
                                                                  multiple_hits=True)
    distance = np.einsum("ij,ij->i", locations - origins[ray_index], directions[ray_index])
    order = np.lexsort((distance, ray_index))
    first = order[np.r_[True, np.diff(ray_index[order]) != 0]]
    count = camera.width * camera.height
    normals = np.zeros((count, 3))
    mask = np.zeros(count, bool)
    rays, faces, points = ray_index[first], triangle[first], locations[first]
    if smooth:
        weights = points_to_barycentric(mesh.triangles[faces], points)
        values = np.einsum("nk,nkc->nc", weights, mesh.vertex_normals[mesh.faces[faces]])
        values /= np.linalg.norm(values, axis=1, keepdims=True)
    else:
        values = mesh.face_normals[faces]
    normals[rays] = values
    mask[rays] = True
    shape = (camera.height, camera.width)
    return normals.reshape(shape + (3,)), mask.reshape(shape)


def _angles(a, b):
    """Angles in degrees between unit vectors, in float64 (float32 arccos cannot resolve
    angles under 0.02°)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    cross = np.linalg.norm(np.cross(a, b), axis=-1)
    return np.degrees(np.arctan2(cross, np.sum(a * b, axis=-1)))


def _interior(mask):
    """Pixels of ``mask`` whose 8 neighbours are also in it (silhouettes excepted)."""
    return erosion(mask, np.ones((3, 3), bool))


def _camera_file(tmp_path, kind, cameras):
    if kind == "opencv":
        return write_cameras(tmp_path / "calibration.yaml", [cameras[0]])
    if kind == "transforms":
        return write_cameras(tmp_path / "transforms.json", cameras)
    return write_cameras(tmp_path / kind, cameras, format=kind)


@pytest.mark.parametrize("kind", ["colmap-text", "colmap-binary", "transforms", "opencv"])
@pytest.mark.parametrize("smooth", [True, False])
def test_mesh_normals_from_each_camera_format_match_an_independent_ray_cast(tmp_path, blob, kind, smooth):
    """Measured: 100% of the interior pixels within 0.5° (max 2.5e-6°, float32 rounding), and
    the masks equal the reference's everywhere, outline included; required ≥ 99.5% within
    0.5° away from the outline."""
    original = _capture()
    path = _camera_file(tmp_path, kind, original)
    cameras = read_cameras(path)
    expected_names = [name for name, _ in original] if kind != "opencv" else [None]
    assert [name for name, _ in cameras] == expected_names
    result = mesh_normals(blob, cameras, smooth=smooth)
    assert result.normals.shape == (len(cameras), HEIGHT, WIDTH, 3)
    assert result.normals.dtype == np.float32 and result.mask.dtype == bool
    for index, (_, camera) in enumerate(cameras):
        reference, reference_mask = _reference_normals(blob, original[index][1], smooth)
        interior = _interior(reference_mask)
        assert interior.sum() > 300
        assert np.array_equal(result.mask[index][interior], reference_mask[interior])
        within = _angles(result.normals[index][interior], reference[interior]) < 0.5
        assert within.mean() >= 0.995, f"{kind} camera {index}: {within.mean():.4f} within 0.5°"
        assert np.all(result.normals[index][~result.mask[index]] == 0)
        assert np.all(result.depth[index][~result.mask[index]] == 0)
    # The round trip through the file gives the normals of the cameras written.
    direct = mesh_normals(blob, original[: len(cameras)], smooth=smooth)
    assert np.array_equal(direct.mask, result.mask)
    np.testing.assert_array_equal(direct.normals, result.normals)


def test_camera_formats_give_the_same_normals(tmp_path, blob):
    """The poses read back differ from the written ones by rounding (1e-16); the normals,
    masks and depths come out bit for bit the same."""
    results = {kind: mesh_normals(blob, read_cameras(_camera_file(tmp_path, kind, _capture())))
               for kind in ("colmap-text", "colmap-binary", "transforms")}
    first = results["colmap-binary"]
    for kind, result in results.items():
        for field in ("normals", "mask", "depth"):
            np.testing.assert_array_equal(getattr(result, field), getattr(first, field),
                                          err_msg=f"{kind} {field}")


def test_mesh_depth_is_z_along_the_optical_axis(blob):
    name, camera = _capture()[1]
    result = mesh_normals(blob, [camera])
    origins, directions = _reference_rays(camera)
    gbuffer = geometry.render_normals(blob, camera)
    points = gbuffer.points[gbuffer.mask]
    z = (points @ np.asarray(camera.R).T + camera.t)[:, 2]
    np.testing.assert_allclose(result.depth[0][gbuffer.mask], z, rtol=1e-6)


def test_mesh_normals_errors(blob):
    cameras = _capture()
    far_away = PinholeCamera.look_at((0.0, 0.0, 10.0), (0.0, 30.0, 10.0), width=WIDTH,
                                     height=HEIGHT, fx=50.0)
    with pytest.raises(InvlightError, match=r"camera 1 \(image 'away.png'\) sees no part of the mesh"):
        mesh_normals(blob, [cameras[0], ("away.png", far_away)])
    small = cameras[1][1].replace(width=32, height=24)
    with pytest.raises(InvlightError, match="is 32x24 but camera 0 .* is 64x48"):
        mesh_normals(blob, [cameras[0], ("small.png", small)])
    with pytest.raises(InvlightError, match="not a camera"):
        mesh_normals(blob, [object()])


# -- depth maps -------------------------------------------------------------------------------


def test_depth_normals_of_an_analytic_sphere_match_its_normals():
    """Depth (float32, as rendered) of an exact unit sphere about 3.7 units from a distorted
    160 × 120 camera (the sphere is about 80 px across).

    Measured: the pixels kept are 95.4% of the sphere's (the outline ring has no central
    difference); angle error median 0.029°, 99th percentile 1.98°, max 5.5° (the grazing
    pixels just inside the outline, where the surface turns within a pixel); over the pixels
    seen within 60° of face-on: median 0.020°, 99th percentile 0.11°. Bounds: 0.05°, 3°, 0.2°.
    """
    camera = PinholeCamera.look_at((3.0, -2.0, 1.5), (0.1, 0.2, -0.1), width=160, height=120,
                                   fx=150.0, cx=77.7, cy=61.2, k1=-0.08, p1=0.001)
    truth = geometry.sphere_normals(camera, center=(0.1, 0.2, -0.1), radius=1.0)
    depth = np.where(truth.mask, truth.depth, 0.0)
    result = depth_normals(depth, camera)
    assert result.normals.dtype == np.float32 and not np.isnan(result.normals).any()
    assert np.all(result.mask <= truth.mask)
    assert result.mask.sum() > 0.93 * truth.mask.sum()
    angles = _angles(result.normals, truth.normals)
    kept = angles[result.mask]
    assert np.median(kept) < 0.05 and np.percentile(kept, 99) < 3.0, np.percentile(kept, [50, 99])
    _, directions = _reference_rays(camera)
    view = _angles(-directions.reshape(truth.normals.shape), truth.normals)
    face_on = angles[result.mask & (view < 60.0)]
    assert np.percentile(face_on, 99) < 0.2, np.percentile(face_on, [50, 99])
    # The one-sided option keeps the outline ring, at a cost there.
    rim = depth_normals(depth, camera, one_sided=True)
    assert np.array_equal(rim.mask, truth.mask)
    assert not np.isnan(rim.normals).any()


def test_depth_normals_of_a_box_with_holes_and_an_occluder():
    """A rotated box (flat normals) with a plate in front of it and NaN/0/Inf holes.

    Measured, over the pixels whose 3 × 3 window lies on one face (53% of the pixels that see
    the scene): median 0.00014°, 99th percentile 0.00037°, max 0.0005° (float32 depth);
    bound 0.01°. Pixels whose window straddles a crease of the box are not compared (a
    finite difference there mixes two faces). Holes and the pixels within one pixel of a depth
    discontinuity are background, never NaN.
    """
    box = trimesh.creation.box(extents=(1.2, 0.9, 0.7))
    rotation = trimesh.transformations.rotation_matrix(0.5, [0.3, 1.0, 0.2])
    box.apply_transform(rotation)
    plate = trimesh.creation.box(extents=(0.05, 0.4, 0.4))
    plate.apply_translation([1.6, 0.3, 0.5])
    scene = trimesh.util.concatenate([box, plate])
    camera = PinholeCamera.look_at((4.0, 1.0, 1.5), width=96, height=80, fx=170.0)
    truth = geometry.render_normals(scene, camera, smooth=False)
    depth = np.where(truth.mask, truth.depth, 0.0).astype(np.float64)
    rows, columns = np.nonzero(truth.mask)
    holes = [(rows[k], columns[k]) for k in range(0, len(rows), 97)]
    for number, (i, j) in enumerate(holes):
        depth[i, j] = (np.nan, 0.0, np.inf, -1.0)[number % 4]
    result = depth_normals(depth, camera)
    assert not np.isnan(result.normals).any() and not np.isnan(result.depth).any()
    for i, j in holes:
        assert not result.mask[i, j] and np.all(result.normals[i, j] == 0)
    assert np.all(result.normals[~result.mask] == 0)
    # The plate's outline on the box: a jump of ~40% in depth; neither side nor one pixel
    # around it has a normal.
    on_plate = truth.face_index >= len(box.faces)
    outline = (erosion(~on_plate, np.ones((3, 3), bool)) != ~on_plate) & truth.mask
    assert outline.sum() > 20 and not result.mask[outline].any()
    # Only pixels of one flat face whose 3×3 window is all that face are compared.
    face_id = np.where(truth.mask, np.round(truth.normals, 3) @ np.array([1e6, 1e3, 1.0]), np.nan)
    same = np.ones_like(truth.mask)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            same &= np.roll(np.roll(face_id, di, 0), dj, 1) == face_id
    compare = same & result.mask
    assert compare.sum() > 0.4 * truth.mask.sum(), (compare.sum(), truth.mask.sum())
    angles = _angles(result.normals[compare], truth.normals[compare])
    assert np.median(angles) < 0.01 and np.percentile(angles, 99) < 0.01, (
        np.median(angles), np.percentile(angles, 99))


def test_depth_normals_from_intrinsics_are_in_the_camera_frame():
    camera = PinholeCamera(fx=80.0, fy=82.0, cx=40.0, cy=29.0, width=80, height=60)
    # A plane z = 2 + 0.5 x seen by a camera at the origin (OpenCV frame).
    normalized_x = (np.arange(80) + 0.5 - 40.0) / 80.0
    z = np.broadcast_to(2.0 / (1.0 - 0.5 * normalized_x), (60, 80))
    result = depth_normals(z, (80.0, 82.0, 40.0, 29.0), one_sided=True)
    expected = np.array([0.5, 0.0, -1.0]) / math.sqrt(1.25)  # towards the camera
    assert result.mask.all()
    # Without one-sided differences the image border has no normal.
    central = depth_normals(z, (80.0, 82.0, 40.0, 29.0))
    assert not central.mask[[0, -1]].any() and not central.mask[:, [0, -1]].any()
    assert central.mask[1:-1, 1:-1].all()
    np.testing.assert_allclose(result.normals.reshape(-1, 3), np.broadcast_to(expected, (4800, 3)),
                               atol=1e-5)
    same = depth_normals(z, camera, one_sided=True)
    np.testing.assert_array_equal(same.normals, result.normals)


def test_depth_normals_errors():
    with pytest.raises(InvlightError, match="no finite positive depth"):
        depth_normals(np.full((4, 5), np.nan), (5.0, 5.0, 2.5, 2.0))
    with pytest.raises(InvlightError, match="shape"):
        depth_normals(np.ones(5), (5.0, 5.0, 2.5, 2.0))
    with pytest.raises(InvlightError, match="4x3 but its camera is 5x4"):
        depth_normals(np.ones((3, 4)), PinholeCamera(fx=5, fy=5, cx=2.5, cy=2, width=5, height=4))
    with pytest.raises(InvlightError, match="four numbers"):
        depth_normals(np.ones((3, 4)), (1.0, 2.0))
    isolated = np.zeros((5, 5))
    isolated[2, 2] = 1.0
    with pytest.raises(InvlightError, match="no normal"):
        depth_normals(isolated, (5.0, 5.0, 2.5, 2.5))


def test_read_depth_map_exr_and_npy(tmp_path):
    import OpenEXR

    depth = np.linspace(1.0, 3.0, 12, dtype=np.float32).reshape(3, 4)
    depth[0, 0] = np.nan
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, {"Z": depth}) as exr:
        exr.write(str(tmp_path / "depth.exr"))
    np.testing.assert_array_equal(read_depth_map(tmp_path / "depth.exr"), depth)
    np.save(tmp_path / "depth.npy", depth[..., None])
    np.testing.assert_array_equal(read_depth_map(tmp_path / "depth.npy"), depth)
    with pytest.raises(InvlightError, match="no such file"):
        read_depth_map(tmp_path / "missing.npy")


# -- a ball in a photo ------------------------------------------------------------------------


def test_orthographic_ball_is_the_analytic_formula():
    width, height, cx, cy, r = 70, 50, 33.2, 26.9, 17.5
    result = sphere_normals_from_photo((cx, cy), r, size=(width, height))
    x, y = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    inside = (x - cx) ** 2 + (y - cy) ** 2 <= r * r
    assert np.array_equal(result.mask, inside)
    u, v = (x - cx) / r, (cy - y) / r
    expected = np.stack([u, v, np.sqrt(np.clip(1 - u * u - v * v, 0, None))], axis=-1)
    np.testing.assert_allclose(result.normals[inside], expected[inside], atol=1e-6)
    assert np.all(result.normals[~inside] == 0)


def _ball_truth(camera, centre, radius):
    """Ray cast of an actual sphere through the same intrinsics (independent rays)."""
    origins, directions = _reference_rays(camera)
    offset = origins - centre
    b = np.sum(offset * directions, axis=1)
    discriminant = b * b - (np.sum(offset * offset, axis=1) - radius * radius)
    hit = discriminant > 0
    t = -b - np.sqrt(np.where(hit, discriminant, 0))
    normals = (origins + t[:, None] * directions - centre) / radius
    normals[~hit] = 0
    shape = (camera.height, camera.width)
    return normals.reshape(shape + (3,)), hit.reshape(shape)


def test_perspective_ball_on_the_optical_axis_is_exact():
    """A ball 2.5 radii away (half-angle 23.6°) straight ahead: its image is exactly a circle
    of radius f tan α; the normals agree with the ray-cast sphere to 1e-4°. The orthographic
    approximation is off by up to ~20° there (the figure the perspective correction removes)."""
    camera = PinholeCamera(fx=60.0, fy=60.0, cx=40.0, cy=30.0, width=80, height=60)
    distance = 2.5
    alpha = math.asin(1.0 / distance)
    truth, mask = _ball_truth(camera, np.array([0.0, 0.0, distance]), 1.0)
    result = sphere_normals_from_photo((40.0, 30.0), 60.0 * math.tan(alpha), intrinsics=camera)
    interior = _interior(mask)
    assert np.array_equal(result.mask[interior], mask[interior])
    assert _angles(result.normals[interior], truth[interior]).max() < 1e-3  # world = camera here
    # Intrinsics as four numbers: the viewer frame (x right, y up, z towards the viewer).
    viewer = sphere_normals_from_photo((40.0, 30.0), 60.0 * math.tan(alpha),
                                       intrinsics=(60.0, 60.0, 40.0, 30.0), size=(80, 60))
    flipped = truth * np.array([1.0, -1.0, -1.0])
    assert _angles(viewer.normals[interior], flipped[interior]).max() < 1e-3
    orthographic = sphere_normals_from_photo((40.0, 30.0), 60.0 * math.tan(alpha), size=(80, 60))
    both = interior & orthographic.mask
    assert _angles(orthographic.normals[both], flipped[both]).max() > 10.0


def test_perspective_ball_off_axis_with_a_fitted_circle_agrees_with_ray_casting():
    """A ball off the optical axis (its image is an ellipse, axis ratio 1.03) in a posed,
    distorted camera; the circle is fitted to the ray-cast silhouette (centroid and area).
    Measured, two pixels or more inside the outline: median 0.24°, 99th percentile 0.51°,
    max 0.55°; bound 99% within 1°."""
    camera = PinholeCamera.look_at((0.3, -4.0, 0.5), (0.0, 0.0, 0.0), width=120, height=90,
                                   fx=100.0, k1=-0.05)
    centre = np.array([0.8, 0.0, 0.4])
    truth, mask = _ball_truth(camera, centre, 0.6)
    rows, columns = np.nonzero(mask)
    cx, cy = columns.mean() + 0.5, rows.mean() + 0.5
    radius = math.sqrt(mask.sum() / math.pi)
    result = sphere_normals_from_photo((cx, cy), radius, intrinsics=camera)
    interior = erosion(mask, np.ones((5, 5), bool)) & result.mask
    assert interior.sum() > 0.6 * mask.sum()
    angles = _angles(result.normals[interior], truth[interior])  # world frame
    assert np.mean(angles < 1.0) >= 0.99, np.percentile(angles, [50, 99, 100])


def test_ball_errors():
    with pytest.raises(InvlightError, match="radius must be > 0"):
        sphere_normals_from_photo((1, 1), -2.0, size=(8, 8))
    with pytest.raises(InvlightError, match="size"):
        sphere_normals_from_photo((1, 1), 2.0)
    with pytest.raises(InvlightError, match="covers no pixel centre"):
        sphere_normals_from_photo((100, 100), 2.0, size=(8, 8))
