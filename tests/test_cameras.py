"""PinholeCamera: projection, rays, distortion against OpenCV, conversions, validation."""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from invlight.cameras import (CAMERA_MODELS, PinholeCamera, quaternion_from_rotation,
                              rotation_from_quaternion)
from invlight.errors import InvlightError
from invlight.geometry import perspective_camera, primitive, render_normals

DISTORTION = dict(k1=-0.21, k2=0.048, p1=0.0013, p2=-0.0021, k3=0.011)


def _camera(**changes):
    parameters = dict(width=64, height=48, fx=60.0, fy=58.0, cx=31.3, cy=24.9)
    parameters.update(changes)
    return PinholeCamera.look_at((3.0, 1.0, 2.0), (0.1, -0.2, 0.3), **parameters)


def _pixel_centres(camera):
    u, v = np.meshgrid(np.arange(camera.width) + 0.5, np.arange(camera.height) + 0.5)
    return np.stack([u, v], axis=-1)


def _random_rotation(rng):
    q = rng.normal(size=4)
    return rotation_from_quaternion(q)


# -- the pixel-centre convention -------------------------------------------------------------

def test_optical_axis_lands_on_the_principal_point():
    camera = _camera(**DISTORTION)
    for depth in (0.5, 2.0, 7.0):
        pixel, z = camera.project(camera.center + depth * camera.forward)
        np.testing.assert_allclose(pixel, [camera.cx, camera.cy], atol=1e-12)
        np.testing.assert_allclose(z, depth, rtol=1e-12)


def test_upper_left_pixel_centre_is_half_half():
    # Identity pose, no distortion: the ray of pixel (0, 0) passes through
    # ((0.5 − cx)/fx, (0.5 − cy)/fy, 1), and that point projects to (0.5, 0.5).
    camera = PinholeCamera(fx=100.0, fy=80.0, cx=32.0, cy=24.0, width=64, height=48)
    point = np.array([(0.5 - 32.0) / 100.0, (0.5 - 24.0) / 80.0, 1.0])
    _, directions = camera.rays()
    np.testing.assert_allclose(directions[0, 0], point / np.linalg.norm(point), atol=1e-15)
    np.testing.assert_allclose(camera.project(point)[0], [0.5, 0.5], atol=1e-12)
    # The lower-right pixel's centre is (W − ½, H − ½); a centred principal point is (W/2, H/2).
    corner = np.array([(63.5 - 32.0) / 100.0, (47.5 - 24.0) / 80.0, 1.0])
    np.testing.assert_allclose(camera.project(corner)[0], [63.5, 47.5], atol=1e-12)
    np.testing.assert_allclose(directions[23:25, 31:33].mean(axis=(0, 1)) /
                               np.linalg.norm(directions[23:25, 31:33].mean(axis=(0, 1))),
                               [0, 0, 1], atol=1e-4)


def test_camera_axes_are_opencv():
    # x right, y down, z forward: a point right of the axis has u > cx, one below has v > cy.
    camera = PinholeCamera(fx=50.0, fy=50.0, cx=20.0, cy=15.0, width=40, height=30)
    (u, v), _ = camera.project([[0.1, 0.0, 1.0], [0.0, 0.1, 1.0]])
    assert u[0] > 20.0 and abs(u[1] - 15.0) < 1e-12
    assert abs(v[0] - 20.0) < 1e-12 and v[1] > 15.0


def test_points_behind_the_camera_are_nan():
    camera = _camera()
    pixels, depth = camera.project([camera.center - camera.forward, camera.center + camera.forward])
    assert np.all(np.isnan(pixels[0])) and depth[0] < 0
    assert np.all(np.isfinite(pixels[1])) and depth[1] > 0


# -- against OpenCV ---------------------------------------------------------------------------

@pytest.mark.parametrize("distortion", [{}, {"k1": -0.3}, DISTORTION])
def test_project_matches_cv2_project_points(distortion):
    camera = _camera(**distortion)
    rng = np.random.default_rng(0)
    points = camera.center + 3.0 * camera.forward + rng.uniform(-1.0, 1.0, size=(200, 3))
    pixels, _ = camera.project(points)
    rvec, _ = cv2.Rodrigues(camera.R)
    expected, _ = cv2.projectPoints(points.reshape(-1, 1, 3), rvec, camera.t,
                                    camera.opencv_camera_matrix(), camera.distortion)
    # OpenCV's integer pixel centres sit half a pixel before invlight's.
    np.testing.assert_allclose(pixels, expected.reshape(-1, 2) + 0.5, atol=1e-9)


def test_rays_match_cv2_undistort_points():
    camera = _camera(**DISTORTION)
    _, directions = camera.rays()
    centres = _pixel_centres(camera).reshape(-1, 1, 2) - 0.5  # into OpenCV's pixel coordinates
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 200, 1e-15)
    normalized = cv2.undistortPoints(centres, camera.opencv_camera_matrix(), camera.distortion,
                                     criteria=criteria).reshape(camera.height, camera.width, 2)
    in_camera = directions @ camera.R.T
    np.testing.assert_allclose(in_camera[..., :2] / in_camera[..., 2:], normalized, atol=1e-9)


def test_distortion_moves_rays_the_way_opencv_says():
    # With barrel distortion (k1 < 0) the corner pixel sees farther out than without it.
    plain, barrel = _camera(), _camera(k1=-0.3)
    corner_plain = (plain.rays()[1][0, 0] @ plain.R.T)
    corner_barrel = (barrel.rays()[1][0, 0] @ barrel.R.T)
    assert np.linalg.norm(corner_barrel[:2] / corner_barrel[2]) > \
        np.linalg.norm(corner_plain[:2] / corner_plain[2])


@pytest.mark.parametrize("distortion", [{}, DISTORTION, {"k1": 0.4, "k2": 0.2}])
def test_rays_project_back_to_pixel_centres(distortion):
    camera = _camera(**distortion)
    origins, directions = camera.rays()
    assert origins.shape == directions.shape == (48, 64, 3)
    assert origins.dtype == directions.dtype == np.float64
    np.testing.assert_allclose(np.linalg.norm(directions, axis=-1), 1.0, atol=1e-14)
    np.testing.assert_allclose(origins, np.broadcast_to(camera.center, origins.shape))
    pixels, depth = camera.project(origins + 2.5 * directions)
    np.testing.assert_allclose(pixels, _pixel_centres(camera), atol=1e-9)
    assert np.all(depth > 0)


def test_distortion_that_folds_over_is_an_error():
    camera = PinholeCamera(fx=20.0, fy=20.0, cx=32.0, cy=24.0, width=64, height=48, k1=-0.5)
    with pytest.raises(InvlightError, match="no inverse"):
        camera.rays()


# -- the look-at camera ------------------------------------------------------------------------

@pytest.mark.parametrize("eye, size, fov", [((3.0, 1.0, 2.0), (40, 30), 50.0),
                                            ((0.0, -4.0, 0.5), (17, 33), 20.0),
                                            ((0.2, 0.1, 5.0), (32, 32), 90.0)])
def test_from_look_at_camera_has_the_same_rays(eye, size, fov):
    look_at = perspective_camera(eye, target=(0.1, 0.0, -0.2), width=size[0], height=size[1],
                                 fov=fov)
    pinhole = PinholeCamera.from_look_at_camera(look_at)
    for mine, theirs in zip(pinhole.rays(), look_at.rays()):
        np.testing.assert_allclose(mine, theirs, atol=1e-14)
    np.testing.assert_allclose(pinhole.center, eye, atol=1e-14)
    for mine, theirs in zip(pinhole.basis(), look_at.basis()):
        np.testing.assert_allclose(mine, theirs, atol=1e-14)


def test_render_normals_takes_a_pinhole_camera():
    mesh = primitive("icosphere", subdivisions=2)
    look_at = perspective_camera((0.0, -4.0, 1.0), width=24, height=20, fov=40.0)
    expected = render_normals(mesh, look_at)
    got = render_normals(mesh, PinholeCamera.from_look_at_camera(look_at))
    np.testing.assert_array_equal(got.mask, expected.mask)
    np.testing.assert_allclose(got.normals, expected.normals, atol=1e-6)
    np.testing.assert_allclose(got.depth, expected.depth, atol=1e-5)


def test_look_at_pose():
    camera = PinholeCamera.look_at((0.0, -5.0, 0.0), (0.0, 0.0, 0.0), width=40, height=30, fx=30.0)
    np.testing.assert_allclose(camera.center, [0.0, -5.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(camera.forward, [0.0, 1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(camera.project([0.0, 0.0, 0.0])[0], [20.0, 15.0], atol=1e-12)
    # World +z (up) is image up (smaller v); forward × up = +x is image right.
    (above, right), _ = camera.project([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    assert above[1] < 15.0 and right[0] > 20.0
    assert np.linalg.det(camera.R) == pytest.approx(1.0)


def test_orthographic_look_at_camera_is_refused():
    from invlight.geometry import orthographic_camera

    with pytest.raises(InvlightError, match="perspective"):
        PinholeCamera.from_look_at_camera(orthographic_camera((0.0, -3.0, 0.0)))


# -- rotations ----------------------------------------------------------------------------------

def test_quaternion_round_trip():
    rng = np.random.default_rng(1)
    rotations = [_random_rotation(rng) for _ in range(50)]
    # Near-half-turns, where the trace is −1 and a naive formula divides by ~0.
    rotations += [rotation_from_quaternion([1e-9, *axis]) for axis in np.eye(3)]
    rotations += [rotation_from_quaternion([0.0, 1.0, 1.0, 0.0])]
    for rotation in rotations:
        q = quaternion_from_rotation(rotation)
        assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-15
        np.testing.assert_allclose(rotation_from_quaternion(q), rotation, atol=1e-14)


def test_quaternion_is_hamilton():
    # 90° about +z (qw = qz = √½) maps x to y, as Eigen's (Hamilton) convention has it.
    rotation = rotation_from_quaternion([math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5)])
    np.testing.assert_allclose(rotation, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    rvec = cv2.Rodrigues(rotation)[0].ravel()
    np.testing.assert_allclose(rvec, [0.0, 0.0, math.pi / 2], atol=1e-12)


# -- models, dictionaries, validation -----------------------------------------------------------

def test_smallest_model_is_inferred():
    base = dict(cx=10.0, cy=10.0, width=20, height=20)
    assert PinholeCamera(fx=5.0, fy=5.0, **base).model == "SIMPLE_PINHOLE"
    assert PinholeCamera(fx=5.0, fy=6.0, **base).model == "PINHOLE"
    assert PinholeCamera(fx=5.0, fy=5.0, k1=0.1, **base).model == "SIMPLE_RADIAL"
    assert PinholeCamera(fx=5.0, fy=5.0, k1=0.1, k2=0.01, **base).model == "RADIAL"
    assert PinholeCamera(fx=5.0, fy=6.0, k1=0.1, **base).model == "OPENCV"
    assert PinholeCamera(fx=5.0, fy=5.0, p1=0.001, **base).model == "OPENCV"
    assert PinholeCamera(fx=5.0, fy=5.0, k3=0.001, **base).model == "FULL_OPENCV"
    assert PinholeCamera(fx=5.0, fy=5.0, model="OPENCV", **base).model == "OPENCV"
    assert set(CAMERA_MODELS) >= {"SIMPLE_PINHOLE", "PINHOLE", "SIMPLE_RADIAL", "RADIAL", "OPENCV"}


def test_dict_round_trip_through_json():
    camera = _camera(**DISTORTION)
    back = PinholeCamera.from_dict(json.loads(json.dumps(camera.to_dict())))
    assert back == camera
    assert back != camera.replace(cx=camera.cx + 1)


def test_arrays_are_read_only():
    camera = _camera()
    with pytest.raises(ValueError):
        camera.R[0, 0] = 2.0
    with pytest.raises(ValueError):
        camera.t[0] = 2.0


@pytest.mark.parametrize("changes, message", [
    ({"fx": -1.0}, "fx must be a positive focal length"),
    ({"fy": 0.0}, "fy must be a positive focal length"),
    ({"cx": float("nan")}, "cx must be a finite number"),
    ({"k1": float("inf")}, "k1 must be a finite number"),
    ({"width": 10.5}, "width must be a positive integer"),
    ({"height": 0}, "height must be a positive integer"),
    ({"width": True}, "width must be a positive integer"),
    ({"R": np.diag([1.0, 1.0, 1.1])}, "orthonormal"),
    ({"R": np.diag([1.0, 1.0, -1.0])}, "determinant"),
    ({"R": np.eye(2)}, r"shape \(2, 2\)"),
    ({"t": [0.0, 1.0]}, "t must be 3 finite numbers"),
    ({"model": "FISHEYE"}, "model must be one of"),
    ({"model": "SIMPLE_RADIAL", "fy": 61.0}, "one focal length"),
    ({"model": "PINHOLE", "k1": 0.1}, r"non-zero \['k1'\]"),
    ({"model": "OPENCV", "k3": 0.1}, r"non-zero \['k3'\]"),
])
def test_validation(changes, message):
    parameters = dict(fx=60.0, fy=60.0, cx=32.0, cy=24.0, width=64, height=48)
    parameters.update(changes)
    with pytest.raises(InvlightError, match=message):
        PinholeCamera(**parameters)


def test_nearly_orthonormal_rotation_is_made_exact():
    rotation = np.round(_random_rotation(np.random.default_rng(2)), 6)
    camera = PinholeCamera(fx=1.0, fy=1.0, cx=0.0, cy=0.0, width=1, height=1, R=rotation)
    np.testing.assert_allclose(camera.R @ camera.R.T, np.eye(3), atol=1e-15)
    np.testing.assert_allclose(camera.R, rotation, atol=2e-6)


def test_from_dict_errors():
    with pytest.raises(InvlightError, match="unknown entries"):
        PinholeCamera.from_dict({"fx": 1.0, "focal": 2.0})
    with pytest.raises(InvlightError, match="missing"):
        PinholeCamera.from_dict({"fx": 1.0})
