"""Camera files: COLMAP (text, binary), transforms.json, OpenCV calibrations; conventions pinned
by projecting points to the pixels each format's documentation implies, round trips, errors."""

from __future__ import annotations

import json
import math
import struct

import cv2
import numpy as np
import pytest

from invlight.cameras import PinholeCamera, rotation_from_quaternion
from invlight.errors import InvlightError
from invlight.io import (check_camera_images, detect_camera_format, read_cameras,
                                  write_cameras)
from invlight.io import read_colmap, write_colmap
from invlight.io import read_opencv_calibration
from invlight.io import read_transforms, write_transforms

# COLMAP's own example (doc/format.rst), with an identity pose for image 2.
CAMERAS_TXT = """\
# Camera list with one line of data per camera:
#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]
# Number of cameras: 3
1 SIMPLE_PINHOLE 3072 2304 2559.81 1536 1152
2 PINHOLE 3072 2304 2560.56 2560.56 1536 1152
3 SIMPLE_RADIAL 3072 2304 2559.69 1536 1152 -0.0218531
"""
IMAGES_TXT = """\
# Image list with two lines of data per image:
#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME
#   POINTS2D[] as (X, Y, POINT3D_ID)
# Number of images: 2, mean observations per image: 2
5 0.851773 0.0165051 0.503764 -0.142941 -0.737434 1.02973 3.74354 3 P1180141.JPG
2362.39 248.498 58396 1784.7 268.254 59027 1784.7 268.254 -1
2 1 0 0 0 0 0 0 1 P1180142.JPG

"""


def _colmap_folder(tmp_path, cameras=CAMERAS_TXT, images=IMAGES_TXT):
    folder = tmp_path / "sparse" / "0"
    folder.mkdir(parents=True)
    (folder / "cameras.txt").write_text(cameras)
    (folder / "images.txt").write_text(images)
    (folder / "points3D.txt").write_text("# empty\n")
    return folder


def _cameras():
    distorted = PinholeCamera.look_at((3.0, 1.0, 2.0), (0.1, -0.2, 0.3), width=64, height=48,
                                      fx=60.0, fy=58.0, cx=31.3, cy=24.9, k1=-0.21, k2=0.048,
                                      p1=0.0013, p2=-0.0021)
    radial = PinholeCamera.look_at((-2.0, 3.0, 1.0), width=64, height=48, fx=55.0, k1=0.05)
    plain = PinholeCamera.look_at((0.5, -4.0, -1.0), width=32, height=40, fx=40.0)
    full = distorted.replace(k3=0.01, R=distorted.R.T, t=[0.1, 0.2, 3.0])
    return [("a.png", distorted), ("b.png", radial), ("c.png", plain), ("d.png", full),
            ("e.png", radial.replace(t=[1.0, 2.0, 3.0], model="SIMPLE_RADIAL"))]


def _assert_same(got, expected, atol=1e-12):
    assert [name for name, _ in got] == [name for name, _ in expected]
    for (_, a), (_, b) in zip(got, expected):
        assert (a.model, a.width, a.height) == (b.model, b.width, b.height)
        np.testing.assert_allclose([a.fx, a.fy, a.cx, a.cy], [b.fx, b.fy, b.cx, b.cy], atol=atol)
        np.testing.assert_allclose(a.distortion, b.distortion, atol=atol)
        np.testing.assert_allclose(a.R, b.R, atol=atol)
        np.testing.assert_allclose(a.t, b.t, atol=atol)


# -- COLMAP -------------------------------------------------------------------------------------

def test_colmap_text_follows_the_documentation(tmp_path):
    folder = _colmap_folder(tmp_path)
    cameras = read_cameras(tmp_path)  # the workspace: the model is found in sparse/0
    assert [name for name, _ in cameras] == ["P1180142.JPG", "P1180141.JPG"]  # IMAGE_ID order
    identity = cameras[0][1]
    assert identity.model == "SIMPLE_PINHOLE" and (identity.width, identity.height) == (3072, 2304)
    # COLMAP: the upper-left pixel centre is (0.5, 0.5), a centred principal point (W/2, H/2).
    f = 2559.81
    point = np.array([(0.5 - 1536) / f, (0.5 - 1152) / f, 1.0])
    np.testing.assert_allclose(identity.project(point)[0], [0.5, 0.5], atol=1e-9)
    np.testing.assert_allclose(identity.project([0.0, 0.0, 4.0])[0], [1536.0, 1152.0])
    # World-to-camera pose from a Hamilton quaternion; the projection centre is −Rᵀ t.
    posed = cameras[1][1]
    q = np.array([0.851773, 0.0165051, 0.503764, -0.142941])
    rotation = rotation_from_quaternion(q)
    t = np.array([-0.737434, 1.02973, 3.74354])
    np.testing.assert_allclose(posed.R, rotation, atol=1e-12)
    np.testing.assert_allclose(posed.center, -rotation.T @ t, atol=1e-12)
    assert posed.model == "SIMPLE_RADIAL" and posed.k1 == -0.0218531
    # A world point at camera coordinates (0.1, −0.2, 1) lands at f (1 + k r²) (x, y) + c.
    world = rotation.T @ (np.array([0.1, -0.2, 1.0]) - t)
    r2 = 0.1**2 + 0.2**2
    expected = 2559.69 * (1 - 0.0218531 * r2) * np.array([0.1, -0.2]) + [1536, 1152]
    np.testing.assert_allclose(posed.project(world)[0], expected, atol=1e-8)
    assert read_cameras(folder / "images.txt")[0][0] == "P1180142.JPG"


@pytest.mark.parametrize("binary", [False, True])
def test_colmap_round_trip(tmp_path, binary):
    cameras = _cameras()
    folder = write_colmap(tmp_path / "model", cameras, binary=binary)
    kind = "bin" if binary else "txt"
    assert sorted(p.name for p in folder.iterdir()) == sorted(
        f"{name}.{kind}" for name in ("cameras", "images", "points3D"))
    assert detect_camera_format(folder) == f"colmap-{'binary' if binary else 'text'}"
    _assert_same(read_cameras(folder), cameras, atol=1e-12)
    # Equal intrinsics share one CAMERA_ID: 4 distinct cameras for 5 images.
    if not binary:
        lines = [l for l in (folder / "cameras.txt").read_text().splitlines() if not l.startswith("#")]
        assert len(lines) == 4 and lines[3].split()[1] == "FULL_OPENCV"


def test_colmap_binary_layout(tmp_path):
    # read_write_model.py: cameras.bin is uint64 count, then int32 id, int32 model id, uint64
    # width, uint64 height, float64 params; images.bin int32 id, 7 float64, int32 camera id,
    # NUL-terminated name, uint64 keypoint count.
    camera = PinholeCamera(fx=100.0, fy=100.0, cx=32.0, cy=24.0, width=64, height=48)
    folder = write_colmap(tmp_path / "m", [("x.png", camera)], binary=True)
    data = (folder / "cameras.bin").read_bytes()
    assert data == struct.pack("<QiiQQddd", 1, 1, 0, 64, 48, 100.0, 32.0, 24.0)
    images = (folder / "images.bin").read_bytes()
    assert images == struct.pack("<Qidddddddi", 1, 1, 1.0, 0, 0, 0, 0, 0, 0, 1) + b"x.png\x00" + \
        struct.pack("<Q", 0)


def test_colmap_binary_with_keypoints_and_text_agree(tmp_path):
    folder = _colmap_folder(tmp_path)
    text = read_colmap(folder)
    binary = tmp_path / "bin"
    binary.mkdir()
    chunks = [struct.pack("<Q", 2)]
    chunks.append(struct.pack("<iiQQddd", 1, 0, 3072, 2304, 2559.81, 1536, 1152))
    chunks.append(struct.pack("<iiQQdddd", 3, 2, 3072, 2304, 2559.69, 1536, 1152, -0.0218531))
    (binary / "cameras.bin").write_bytes(b"".join(chunks))
    records = [struct.pack("<Qidddddddi", 2, 5, 0.851773, 0.0165051, 0.503764, -0.142941,
                           -0.737434, 1.02973, 3.74354, 3),
               b"P1180141.JPG\x00", struct.pack("<Q", 2), struct.pack("<ddqddq", 1, 2, 3, 4, 5, -1),
               struct.pack("<idddddddi", 2, 1, 0, 0, 0, 0, 0, 0, 1), b"P1180142.JPG\x00",
               struct.pack("<Q", 0)]
    (binary / "images.bin").write_bytes(b"".join(records))
    _assert_same(read_colmap(binary), text, atol=0)


def test_colmap_images_without_keypoint_lines(tmp_path):
    images = ("1 1 0 0 0 0 0 1 1 a.png\n"
              "2 1 0 0 0 0 0 2 1 b.png\n")
    folder = _colmap_folder(tmp_path, images=images)
    assert [name for name, _ in read_colmap(folder)] == ["a.png", "b.png"]


# -- transforms.json ----------------------------------------------------------------------------

def _write_json(path, document):
    path.write_text(json.dumps(document))
    return path


def test_transforms_follow_the_opengl_convention(tmp_path):
    # An identity camera-to-world matrix: the OpenGL camera sits at the origin looking along
    # −z with +y up, so (0, 0, −2) is on the optical axis at depth 2 and +y is image up.
    path = _write_json(tmp_path / "transforms.json", {
        "fl_x": 50.0, "fl_y": 50.0, "cx": 20.0, "cy": 15.0, "w": 40, "h": 30,
        "frames": [{"file_path": "images/0.png", "transform_matrix": np.eye(4).tolist()}]})
    ((name, camera),) = read_cameras(path)
    assert name == "images/0.png"
    pixels, depth = camera.project([[0.0, 0.0, -2.0], [0.0, 1.0, -2.0], [1.0, 0.0, -2.0]])
    np.testing.assert_allclose(pixels[0], [20.0, 15.0])
    np.testing.assert_allclose(depth, 2.0)
    np.testing.assert_allclose(pixels[1], [20.0, 15.0 - 25.0])  # up: v = cy − f · ½
    np.testing.assert_allclose(pixels[2], [45.0, 15.0])  # right: u = cx + f · ½
    # nerfstudio: the ray of pixel (0, 0) goes through its centre, (0.5, 0.5) in these units.
    ray = camera.rays()[1][0, 0]
    np.testing.assert_allclose(ray / -ray[2], [(0.5 - 20.0) / 50.0, -(0.5 - 15.0) / 50.0, -1.0])


def test_transforms_camera_angle_x_equals_fl_x(tmp_path):
    matrix = [[0.0, 0.0, 1.0, 4.0], [1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.5], [0, 0, 0, 1]]
    angle = 0.6911112070083618  # the NeRF Blender scenes' value
    by_angle = _write_json(tmp_path / "angle.json", {
        "camera_angle_x": angle, "w": 800, "h": 600,
        "frames": [{"file_path": "./r_0", "transform_matrix": matrix}]})
    focal = 0.5 * 800 / math.tan(0.5 * angle)
    by_focal = _write_json(tmp_path / "focal.json", {
        "fl_x": focal, "fl_y": focal, "cx": 400, "cy": 300, "w": 800, "h": 600,
        "frames": [{"file_path": "./r_0", "transform_matrix": matrix}]})
    _assert_same(read_transforms(by_angle), read_transforms(by_focal), atol=1e-12)
    camera = read_transforms(by_angle)[0][1]
    np.testing.assert_allclose(camera.center, [4.0, 0.0, 0.5])
    # The field of view: the image's left and right edges are camera_angle_x apart.
    left, right = camera.pixel_rays([[0.0, 300.0], [800.0, 300.0]])
    assert math.acos(left @ right) == pytest.approx(angle, abs=1e-12)


def test_transforms_size_from_the_image_and_per_frame_intrinsics(tmp_path):
    from PIL import Image

    (tmp_path / "train").mkdir()
    Image.new("RGB", (24, 18)).save(tmp_path / "train" / "r_0.png")
    path = _write_json(tmp_path / "transforms_train.json", {
        "camera_angle_x": 1.0,
        "frames": [{"file_path": "./train/r_0", "transform_matrix": np.eye(4).tolist()},
                   {"file_path": "./train/r_1", "transform_matrix": np.eye(4).tolist(),
                    "fl_x": 30.0, "w": 10, "h": 12, "k1": 0.01}]})
    first, second = (camera for _, camera in read_transforms(path))
    assert (first.width, first.height) == (24, 18)
    assert first.fx == pytest.approx(12.0 / math.tan(0.5))
    assert (second.width, second.height, second.fx, second.fy, second.k1) == (10, 12, 30.0, 30.0, 0.01)
    assert (second.cx, second.cy) == (5.0, 6.0)
    with pytest.raises(InvlightError, match=r"1 of 2 images.*do not exist.*r_1"):
        read_cameras(path, check_images=True)
    assert check_camera_images(path, [("./train/r_0", first)]) == [tmp_path / "train" / "r_0.png"]


def test_transforms_round_trip(tmp_path):
    cameras = [(name, camera) for name, camera in _cameras()]
    path = write_transforms(tmp_path / "transforms.json", cameras)
    _assert_same(read_cameras(path), [(n, c.replace()) for n, c in cameras], atol=1e-12)
    # Shared intrinsics go to the top level.
    shared = [(f"{i}.png", PinholeCamera.look_at((3.0, i, 1.0), width=8, height=6, fx=7.0))
              for i in range(3)]
    document = json.loads(write_transforms(tmp_path / "shared.json", shared).read_text())
    assert document["fl_x"] == 7.0 and "fl_x" not in document["frames"][0]
    _assert_same(read_transforms(tmp_path / "shared.json"), shared)


def test_same_pose_from_colmap_and_transforms(tmp_path):
    # One pose: camera at (1, −3, 2) looking at the origin, written by hand in both formats.
    camera = PinholeCamera.look_at((1.0, -3.0, 2.0), width=40, height=30, fx=35.0, fy=36.0,
                                   cx=19.5, cy=15.25, k1=0.02, k2=-0.001, p1=0.0005, p2=0.0002)
    from invlight.cameras import quaternion_from_rotation

    q, t = quaternion_from_rotation(camera.R), camera.t
    colmap = tmp_path / "colmap"
    colmap.mkdir()
    (colmap / "cameras.txt").write_text("1 OPENCV 40 30 35 36 19.5 15.25 0.02 -0.001 0.0005 0.0002\n")
    (colmap / "images.txt").write_text(" ".join(map(repr, [1, *q.tolist(), *t.tolist(), 1]))
                                       + " view.png\n\n")
    c2w_gl = np.eye(4)
    c2w_gl[:3, 0], c2w_gl[:3, 1], c2w_gl[:3, 2] = camera.R[0], -camera.R[1], -camera.R[2]
    c2w_gl[:3, 3] = [1.0, -3.0, 2.0]
    nerf = _write_json(tmp_path / "transforms.json", {
        "fl_x": 35, "fl_y": 36, "cx": 19.5, "cy": 15.25, "w": 40, "h": 30, "k1": 0.02,
        "k2": -0.001, "p1": 0.0005, "p2": 0.0002,
        "frames": [{"file_path": "view.png", "transform_matrix": c2w_gl.tolist()}]})
    _assert_same(read_cameras(colmap), [("view.png", camera)], atol=1e-12)
    _assert_same(read_cameras(nerf), [("view.png", camera)], atol=1e-12)


# -- OpenCV ------------------------------------------------------------------------------------

OPENCV_YAML = """%YAML:1.0
---
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 500., 0., 319.5, 0., 510., 239.5, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ -0.2, 0.05, 0.001, -0.002, 0.01 ]
rvec: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ 0.1, -0.2, 0.3 ]
tvec: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ 0.5, -0.1, 4.0 ]
"""


def test_opencv_yaml_matches_cv2_project_points(tmp_path):
    path = tmp_path / "calibration.yml"
    path.write_text(OPENCV_YAML)
    assert detect_camera_format(path) == "opencv"
    ((name, camera),) = read_cameras(path)
    assert name is None
    # OpenCV's principal point (319.5, 239.5) is the centre of a 640 × 480 image in its
    # integer-centre pixels; in invlight's it is (320, 240).
    assert (camera.cx, camera.cy) == (320.0, 240.0)
    rng = np.random.default_rng(3)
    points = rng.uniform([-1, -1, 1], [1, 1, 3], size=(100, 3))
    K = np.array([[500.0, 0.0, 319.5], [0.0, 510.0, 239.5], [0.0, 0.0, 1.0]])
    expected, _ = cv2.projectPoints(points, np.array([0.1, -0.2, 0.3]), np.array([0.5, -0.1, 4.0]),
                                    K, np.array([-0.2, 0.05, 0.001, -0.002, 0.01]))
    np.testing.assert_allclose(camera.project(points)[0], expected.reshape(-1, 2) + 0.5, atol=1e-9)


def test_opencv_round_trips(tmp_path):
    camera = _cameras()[3][1]
    for name in ("c.yaml", "c.xml"):
        path = write_cameras(tmp_path / name, [(None, camera)])
        assert detect_camera_format(path) == "opencv"
        _assert_same(read_opencv_calibration(path), [(None, camera)], atol=1e-12)
    # The plain JSON and .npz forms, with OpenCV's K (cx − ½) and a Rodrigues vector.
    plain = {"K": camera.opencv_camera_matrix().tolist(), "dist": camera.distortion.tolist(),
             "rvec": cv2.Rodrigues(camera.R)[0].ravel().tolist(), "t": camera.t.tolist(),
             "width": camera.width, "height": camera.height}
    _assert_same(read_cameras(_write_json(tmp_path / "k.json", plain)), [(None, camera)], atol=1e-12)
    np.savez(tmp_path / "k.npz", **{k: np.asarray(v) for k, v in plain.items()})
    _assert_same(read_cameras(tmp_path / "k.npz"), [(None, camera)], atol=1e-12)


# -- errors ------------------------------------------------------------------------------------

def _error(function, *args, **kwargs) -> str:
    with pytest.raises(InvlightError) as info:
        function(*args, **kwargs)
    return str(info.value)


def test_missing_file(tmp_path):
    path = tmp_path / "nothing.json"
    assert str(path) in _error(read_cameras, path)
    assert "no cameras in this folder" in _error(read_cameras, tmp_path)


def test_unknown_camera_model(tmp_path):
    folder = _colmap_folder(tmp_path, cameras="1 OPENCV_FISHEYE 64 48 50 50 32 24 0 0 0 0\n",
                            images="1 1 0 0 0 0 0 0 1 a.png\n\n")
    message = _error(read_cameras, folder)
    assert str(folder / "cameras.txt") in message and "OPENCV_FISHEYE is not supported" in message
    folder2 = _colmap_folder(tmp_path / "x", cameras="1 MAGIC 64 48 50\n", images="")
    assert "unknown camera model 'MAGIC'" in _error(read_cameras, folder2)


def test_wrong_number_of_fields(tmp_path):
    folder = _colmap_folder(tmp_path, cameras=CAMERAS_TXT.replace("1536 1152 -0.0218531", "1536"))
    message = _error(read_colmap, folder)
    assert str(folder / "cameras.txt") in message and "line 6" in message and "4 parameters" in message
    folder = _colmap_folder(tmp_path / "b", images="1 1 0 0 0 0 0 1 a.png\n\n")
    message = _error(read_colmap, folder)
    assert str(folder / "images.txt") in message and "line 1" in message and "10 fields" in message


def test_image_with_a_missing_camera(tmp_path):
    folder = _colmap_folder(tmp_path, images="1 1 0 0 0 0 0 0 9 a.png\n\n")
    message = _error(read_colmap, folder)
    assert str(folder / "images.txt") in message and "camera 9" in message


def test_non_orthonormal_rotation(tmp_path):
    matrix = np.diag([1.0, 2.0, 1.0, 1.0]).tolist()
    path = _write_json(tmp_path / "transforms.json", {
        "fl_x": 10, "w": 8, "h": 8, "frames": [{"file_path": "a.png", "transform_matrix": matrix}]})
    message = _error(read_cameras, path)
    assert str(path) in message and "frame 0 (a.png)" in message and "orthonormal" in message
    calibration = _write_json(tmp_path / "k.json", {"K": np.eye(3).tolist(), "R": matrix[0][:3] * 3,
                                                   "width": 4, "height": 4})
    message = _error(read_cameras, calibration)
    assert str(calibration) in message and "orthonormal" in message


def test_truncated_binary(tmp_path):
    folder = write_colmap(tmp_path / "m", _cameras(), binary=True)
    data = (folder / "images.bin").read_bytes()
    (folder / "images.bin").write_bytes(data[:-30])
    message = _error(read_cameras, folder)
    assert str(folder / "images.bin") in message and "truncated" in message
    data = (folder / "cameras.bin").read_bytes()
    (folder / "cameras.bin").write_bytes(data[:20])
    message = _error(read_cameras, folder)
    assert str(folder / "cameras.bin") in message and "truncated" in message


def test_missing_images_when_checked(tmp_path):
    folder = write_colmap(tmp_path / "sparse", _cameras()[:2])
    (tmp_path / "images").mkdir()
    (tmp_path / "images" / "a.png").write_bytes(b"")
    assert len(read_cameras(folder)) == 2  # not checked by default
    message = _error(read_cameras, tmp_path, check_images=True)
    assert str(tmp_path) in message and "'b.png'" in message and "1 of 2" in message
    (tmp_path / "images" / "b.png").write_bytes(b"")
    assert len(read_cameras(tmp_path, check_images=True)) == 2


def test_not_a_camera_file(tmp_path):
    path = _write_json(tmp_path / "x.json", {"hello": 1})
    assert str(path) in _error(read_cameras, path)
    path = tmp_path / "x.txt"
    path.write_text("not json")
    assert str(path) in _error(read_cameras, path)
    broken = tmp_path / "broken.yaml"
    broken.write_text("%YAML:1.0\n---\ncamera_matrix: [1, 2\n")
    assert str(broken) in _error(read_cameras, broken)
    no_size = tmp_path / "nosize.json"
    _write_json(no_size, {"K": np.eye(3).tolist()})
    assert "image_width" in _error(read_cameras, no_size)


def test_writer_errors(tmp_path):
    camera = _cameras()[0][1]
    assert "one camera" in _error(write_cameras, tmp_path / "a.yaml", _cameras())
    assert "without spaces" in _error(write_colmap, tmp_path / "m", [("a b.png", camera)])
    assert "file_path" in _error(write_transforms, tmp_path / "t.json", [(None, camera)])
    assert "format must be one of" in _error(write_cameras, tmp_path / "m", [], format="ply")
