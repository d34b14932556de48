"""``invlight normals`` end to end: each mode's file, and one-line errors with no output."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from invlight import geometry
from invlight.cameras import PinholeCamera
from invlight.capture import depth_normals, mesh_normals, sphere_normals_from_photo
from invlight.cli import app
from invlight.io import write_cameras

runner = CliRunner()
W, H = 40, 30


def _views():
    # Deliberately not in name order: the file order is c, a, b.
    return [("c.png", PinholeCamera.look_at((0.5, -3.0, 1.0), width=W, height=H, fx=38.0)),
            ("a.png", PinholeCamera.look_at((3.0, 1.0, 1.0), width=W, height=H, fx=40.0, k1=-0.05)),
            ("b.png", PinholeCamera.look_at((-3.0, 1.0, -0.5), width=W, height=H, fx=42.0))]


def _images(folder, views, sizes=None):
    folder.mkdir(exist_ok=True)
    for name, camera in views:
        size = (sizes or {}).get(name, (camera.width, camera.height))
        Image.new("RGB", size, (128, 128, 128)).save(folder / name)


@pytest.fixture()
def workspace(tmp_path):
    """A COLMAP workspace: sparse/0 (text) and images/ beside it; a mesh file."""
    (tmp_path / "sparse").mkdir()
    write_cameras(tmp_path / "sparse" / "0", _views(), format="colmap-text")
    _images(tmp_path / "images", _views())
    mesh = geometry.primitive("blob", subdivisions=3)
    mesh.export(tmp_path / "blob.ply")
    return tmp_path, mesh


def _invoke(*arguments):
    return runner.invoke(app, ["normals", *map(str, arguments)])


def _assert_error(result, message):
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("invlight: error:"), result.stderr
    assert message in lines[0], lines[0]


def _npy_files(folder):
    return sorted(p.name for p in folder.glob("*.npy"))


def test_mesh_mode_writes_normals_mask_and_depth_in_image_name_order(workspace):
    folder, mesh = workspace
    result = _invoke(folder / "blob.ply", "--cameras", folder, "-o", folder / "n.npy",
                     "--mask", folder / "m.npy", "--depth", folder / "d.npy")
    assert result.exit_code == 0, result.output
    normals = np.load(folder / "n.npy")
    mask, depth = np.load(folder / "m.npy"), np.load(folder / "d.npy")
    by_name = sorted(_views(), key=lambda entry: entry[0])
    expected = mesh_normals(mesh, by_name)
    assert normals.shape == (3, H, W, 3) and normals.dtype == np.float32 and mask.dtype == bool
    np.testing.assert_allclose(normals, expected.normals, atol=1e-5)
    np.testing.assert_array_equal(mask, expected.mask)
    np.testing.assert_allclose(depth, expected.depth, rtol=1e-5)
    # --order file keeps the camera file's order; --flat gives face normals.
    result = _invoke(folder / "blob.ply", "--cameras", folder / "sparse" / "0", "--order", "file",
                     "--flat", "-o", folder / "file_order.npy")
    assert result.exit_code == 0, result.output
    np.testing.assert_allclose(np.load(folder / "file_order.npy"),
                               mesh_normals(mesh, _views(), smooth=False).normals, atol=1e-5)


def test_mesh_mode_with_transforms_json_and_an_opencv_calibration(tmp_path):
    views = _views()
    write_cameras(tmp_path / "transforms.json", views)
    _images(tmp_path, views)
    result = _invoke("icosphere", "--cameras", tmp_path / "transforms.json", "--images", tmp_path,
                     "-o", tmp_path / "n.npy")
    assert result.exit_code == 0, result.output
    assert np.load(tmp_path / "n.npy").shape == (3, H, W, 3)
    write_cameras(tmp_path / "calibration.yaml", [views[1]])
    result = _invoke("icosphere", "--cameras", tmp_path / "calibration.yaml", "-o", tmp_path / "one.npy")
    assert result.exit_code == 0, result.output
    mesh = geometry.primitive("icosphere")
    np.testing.assert_allclose(np.load(tmp_path / "one.npy"), mesh_normals(mesh, [views[1]]).normals,
                               atol=1e-5)


def test_depth_mode_npy_with_cameras_and_exr_with_intrinsics(workspace):
    folder, mesh = workspace
    assert _invoke(folder / "blob.ply", "--cameras", folder, "-o", folder / "n.npy", "--depth",
                   folder / "d.npy").exit_code == 0
    # (N, H, W) depths with the N cameras, in the same (name) order.
    by_name = sorted(_views(), key=lambda entry: entry[0])
    depth = np.load(folder / "d.npy")
    sorted_model = folder / "sorted"
    write_cameras(sorted_model, by_name, format="colmap-binary")
    result = _invoke("--depth", folder / "d.npy", "--cameras", sorted_model, "-o",
                     folder / "dn.npy", "--mask", folder / "dm.npy")
    assert result.exit_code == 0, result.output
    got, got_mask = np.load(folder / "dn.npy"), np.load(folder / "dm.npy")
    assert got.shape == (3, H, W, 3) and not np.isnan(got).any()
    for k, (_, camera) in enumerate(by_name):
        expected = depth_normals(depth[k], camera)
        np.testing.assert_array_equal(got[k], expected.normals)
        np.testing.assert_array_equal(got_mask[k], expected.mask)
    # One depth map as EXR, a camera at the origin given by its intrinsics.
    import OpenEXR

    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    plane = depth[0].copy()
    plane[plane == 0] = np.inf
    with OpenEXR.File(header, {"Z": plane}) as exr:
        exr.write(str(folder / "depth.exr"))
    result = _invoke("--depth", folder / "depth.exr", "--intrinsics", "40,40,20,15", "-o",
                     folder / "camera_frame.npy")
    assert result.exit_code == 0, result.output
    np.testing.assert_array_equal(np.load(folder / "camera_frame.npy"),
                                  depth_normals(plane, (40.0, 40.0, 20.0, 15.0)).normals)


def test_sphere_mode_orthographic_and_perspective(tmp_path):
    result = _invoke("--sphere", "20,15,9.5", "--size", "40,30", "-o", tmp_path / "ortho.npy",
                     "--mask", tmp_path / "ortho_mask.npy")
    assert result.exit_code == 0, result.output
    expected = sphere_normals_from_photo((20, 15), 9.5, size=(40, 30))
    np.testing.assert_array_equal(np.load(tmp_path / "ortho.npy"), expected.normals)
    np.testing.assert_array_equal(np.load(tmp_path / "ortho_mask.npy"), expected.mask)
    result = _invoke("--sphere", "22,14,8", "--size", "40x30", "--intrinsics", "35,35,20,15",
                     "-o", tmp_path / "persp.npy")
    assert result.exit_code == 0, result.output
    expected = sphere_normals_from_photo((22, 14), 8, size=(40, 30), intrinsics=(35, 35, 20, 15))
    np.testing.assert_array_equal(np.load(tmp_path / "persp.npy"), expected.normals)


def test_missing_images_are_named(workspace):
    folder, _ = workspace
    (folder / "images" / "b.png").unlink()
    result = _invoke(folder / "blob.ply", "--cameras", folder, "-o", folder / "n.npy", "--mask",
                     folder / "m.npy")
    _assert_error(result, "1 of 3 images named by the cameras do not exist")
    assert "'b.png'" in result.stderr
    empty = folder / "elsewhere"
    empty.mkdir()
    result = _invoke(folder / "blob.ply", "--cameras", folder, "--images", empty, "-o", folder / "n.npy")
    _assert_error(result, "3 of 3 images")
    assert _npy_files(folder) == []


def test_image_of_the_wrong_size_is_named(workspace):
    folder, _ = workspace
    _images(folder / "images", _views(), sizes={"a.png": (80, 60)})
    result = _invoke(folder / "blob.ply", "--cameras", folder, "-o", folder / "n.npy")
    _assert_error(result, "a.png: image is 80x60 but its camera")
    assert "is 40x30" in result.stderr
    assert _npy_files(folder) == []


def test_a_mesh_the_cameras_do_not_see(workspace):
    folder, mesh = workspace
    mesh.apply_translation([0.0, 0.0, 50.0])
    mesh.export(folder / "far.ply")
    result = _invoke(folder / "far.ply", "--cameras", folder, "-o", folder / "n.npy", "--depth",
                     folder / "d.npy")
    _assert_error(result, "sees no part of the mesh")
    assert "(image 'a.png')" in result.stderr
    assert _npy_files(folder) == []


def test_non_finite_depths_only(tmp_path):
    np.save(tmp_path / "depth.npy", np.full((30, 40), np.nan, np.float32))
    result = _invoke("--depth", tmp_path / "depth.npy", "--intrinsics", "40,40,20,15", "-o",
                     tmp_path / "n.npy")
    _assert_error(result, "no finite positive depth")
    assert _npy_files(tmp_path) == ["depth.npy"]


@pytest.mark.parametrize("text", ["20,15", "20,15,x", "20,15,-3", "a,b,c", "20,15,nan"])
def test_bad_sphere_text(tmp_path, text):
    result = _invoke("--sphere", text, "--size", "40,30", "-o", tmp_path / "n.npy")
    _assert_error(result, "--sphere")
    assert _npy_files(tmp_path) == []


@pytest.mark.parametrize("arguments, message", [
    ([], "give exactly one of"),
    (["--sphere", "1,1,1"], "--sphere needs --size"),
    (["--sphere", "1,1,1", "--size", "4"], "--size must be W,H"),
    (["--depth", "missing.npy", "--intrinsics", "1,1,1,1"], "missing.npy: no such file"),
    (["--sphere", "1,1,1", "--size", "4,4", "--intrinsics", "1,2,3"], "--intrinsics must be four numbers"),
    (["icosphere"], "MESH needs --cameras"),
])
def test_bad_options(tmp_path, monkeypatch, arguments, message):
    monkeypatch.chdir(tmp_path)
    result = _invoke(*arguments, "-o", tmp_path / "n.npy")
    _assert_error(result, message)
    assert _npy_files(tmp_path) == []


def test_a_failed_later_output_removes_the_earlier_ones(workspace):
    folder, _ = workspace
    (folder / "d.npy").mkdir()  # the depth output cannot replace a folder
    result = _invoke(folder / "blob.ply", "--cameras", folder, "-o", folder / "n.npy", "--mask",
                     folder / "m.npy", "--depth", folder / "d.npy")
    assert result.exit_code == 1
    assert result.stderr.startswith("invlight: error:") and len(result.stderr.strip().splitlines()) == 1
    assert not (folder / "n.npy").exists() and not (folder / "m.npy").exists()
