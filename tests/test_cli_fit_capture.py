"""``invlight fit IMAGES --mesh MESH --cameras FILE``: normals ray cast on the fly.

A mesh and cameras written as COLMAP text and as transforms.json, images rendered with the
9-term model from known coefficients through those cameras, written as EXR under the names the
cameras give. The fit recovers the coefficients and equals ``invlight normals`` followed by
``invlight fit IMAGES NORMALS`` exactly; every bad input is one line and no output file.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

import invlight as il
from invlight import geometry
from invlight.cli import app
from invlight.io import write_cameras, write_image

from helpers import capture_views, random_lighting, render_capture, write_capture_cameras

runner = CliRunner()
W, H = 48, 36
#: Noiseless float32 images and the very normals they were rendered with: the recovered
#: coefficients agree with the truth to float32 rounding (observed 5e-7 for |L| <= 3.1).
TOLERANCE = 1e-5


@pytest.fixture(autouse=True)
def _no_persistent_cache(monkeypatch):
    monkeypatch.setenv("INVLIGHT_COMPILATION_CACHE", "")


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """A COLMAP workspace (sparse/0 text, images/) and a transforms.json beside it."""
    root = tmp_path_factory.mktemp("capture")
    mesh = geometry.primitive("blob", subdivisions=3)
    mesh.export(root / "blob.ply")
    mesh = geometry.load_mesh(root / "blob.ply")  # exactly what the CLI will read
    truth = random_lighting(7).astype(np.float64)
    views = capture_views(W, H)
    write_capture_cameras(root, views)
    render_capture(root / "images", mesh, views, truth)
    return root, truth


def _invoke(*arguments):
    return runner.invoke(app, ["fit", *map(str, arguments)])


def _assert_error(result, message, *absent):
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("invlight: error: "), result.stderr
    assert message in lines[0], lines[0]
    for path in absent:
        assert not path.exists()


@pytest.mark.parametrize("cameras", ["sparse/0", "transforms.json"])
def test_fit_with_mesh_recovers_the_lighting_and_equals_normals_then_fit(capture, tmp_path, cameras):
    root, truth = capture
    output = tmp_path / "mesh.json"
    result = _invoke(root / "images", "--mesh", root / "blob.ply", "--cameras", root / cameras, "-o", output)
    assert result.exit_code == 0, result.output
    coeffs, document = il.read_coefficients(output, with_document=True)
    np.testing.assert_allclose(coeffs, truth, atol=TOLERANCE)
    source = document["source"]
    assert source["mesh"] == str(root / "blob.ply") and source["cameras"] == str(root / cameras)
    assert source["normals"] == "interpolated vertex normals"
    assert [p.rsplit("/", 1)[-1] for p in source["images"]] == ["a.exr", "b.exr", "c.exr", "d.exr"]
    assert "--mesh" in document["command"] and "--cameras" in document["command"]

    # The same through a normals file: identical numbers.
    normals = tmp_path / "normals.npy"
    made = runner.invoke(app, ["normals", str(root / "blob.ply"), "--cameras", str(root / cameras), "-o", str(normals)])
    assert made.exit_code == 0, made.output
    two_step = tmp_path / "two_step.json"
    result = _invoke(root / "images", normals, "-o", two_step)
    assert result.exit_code == 0, result.output
    again, other = il.read_coefficients(two_step, with_document=True)
    np.testing.assert_array_equal(coeffs, again)
    assert document["fit"] == other["fit"]


def test_image_files_flat_and_fit_options(capture, tmp_path):
    """Image files (a subset of the cameras' images), --flat, --per-image, --robust, --albedo, --mask."""
    root, truth = capture
    output = tmp_path / "c.json"
    mask = np.ones((2, H, W), bool)
    mask[:, : H // 3] = False
    np.save(tmp_path / "mask.npy", mask)
    result = _invoke(root / "images" / "c.exr", root / "images" / "a.exr", "--mesh", root / "blob.ply",
                     "--cameras", root / "transforms.json", "--per-image", "--robust", "huber",
                     "--albedo", "1", "--mask", tmp_path / "mask.npy", "-o", output)
    assert result.exit_code == 0, result.output
    for index, name in enumerate(["c.exr", "a.exr"]):  # the order given
        coeffs, document = il.read_coefficients(tmp_path / f"c_{index:03d}.json", with_document=True)
        assert document["source"]["images"][0].endswith(name)
        assert document["fit"]["success"] is True
    # Face normals differ from the interpolated ones the images were rendered with: a worse
    # (but still successful) fit, and the file says which normals were used.
    flat = tmp_path / "flat.json"
    result = _invoke(root / "images", "--mesh", root / "blob.ply", "--cameras", root / "sparse" / "0",
                     "--flat", "-o", flat)
    assert result.exit_code == 0, result.output
    coeffs, document = il.read_coefficients(flat, with_document=True)
    assert document["source"]["normals"] == "face normals"
    assert 10 * TOLERANCE < np.max(np.abs(coeffs - truth)) < 0.1


@pytest.fixture()
def copy(capture, tmp_path):
    """A private copy of the capture, to break."""
    root, _ = capture
    target = tmp_path / "capture"
    shutil.copytree(root, target)
    return target


def test_an_image_without_a_camera(copy):
    shutil.copy(copy / "images" / "a.exr", copy / "images" / "extra.exr")
    output = copy / "out.json"
    result = _invoke(copy / "images", "--mesh", copy / "blob.ply", "--cameras", copy / "sparse" / "0", "-o", output)
    _assert_error(result, "extra.exr: no camera in", output)


def test_a_camera_whose_image_is_missing(copy):
    (copy / "images" / "b.exr").unlink()
    output = copy / "out.json"
    result = _invoke(copy / "images", "--mesh", copy / "blob.ply", "--cameras", copy / "transforms.json", "-o", output)
    _assert_error(result, "1 of 4 images named by the cameras are not among the images in", output)
    assert "'images/b'" in result.stderr


def test_an_image_of_the_wrong_size(copy):
    write_image(copy / "images" / "c.exr", np.full((H, W + 2, 3), 0.5, np.float32))
    output = copy / "out.json"
    result = _invoke(copy / "images", "--mesh", copy / "blob.ply", "--cameras", copy / "sparse" / "0", "-o", output)
    _assert_error(result, f"c.exr: image is {W + 2}x{H} but its camera (camera 0 (image 'c.exr') in", output)
    assert f"is {W}x{H}" in result.stderr


def test_a_mesh_the_cameras_do_not_see(copy):
    far = geometry.primitive("icosphere", subdivisions=2)
    far.apply_translation((100.0, 0.0, 0.0))
    far.export(copy / "far.ply")
    output = copy / "out.json"
    result = _invoke(copy / "images", "--mesh", copy / "far.ply", "--cameras", copy / "sparse" / "0", "-o", output)
    _assert_error(result, "sees no part of the mesh", output)


@pytest.mark.parametrize("extra", [
    lambda root: [root / "images", root / "normals.npy", "--mesh", root / "blob.ply", "--cameras", root / "sparse" / "0"],
    lambda root: [root / "images" / "a.exr", root / "normals.npy", "--mesh", root / "blob.ply", "--cameras",
                  root / "sparse" / "0"],
])
def test_normals_given_together_with_mesh(copy, extra):
    np.save(copy / "normals.npy", np.zeros((4, H, W, 3), np.float32))
    output = copy / "out.json"
    result = _invoke(*extra(copy), "-o", output)
    _assert_error(result, "normals.npy: NORMALS given together with --mesh", output)


@pytest.mark.parametrize("arguments, message", [
    (lambda root: [root / "images", root / "normals.npy", "--cameras", root / "sparse" / "0"],
     "--cameras needs --mesh MESH"),
    (lambda root: [root / "images", root / "normals.npy", "--flat"], "--flat needs --mesh MESH"),
    (lambda root: [root / "images", "--mesh", root / "blob.ply"], "--mesh needs --cameras FILE"),
    (lambda root: [root / "images", "--mesh", root / "blob.ply", "--cameras", root / "missing"],
     "missing: camera file does not exist"),
])
def test_capture_options_that_do_not_fit_together(copy, arguments, message):
    np.save(copy / "normals.npy", np.zeros((4, H, W, 3), np.float32))
    output = copy / "out.json"
    _assert_error(_invoke(*arguments(copy), "-o", output), message, output)


def test_transforms_names_without_extension_are_matched_by_file_name(copy):
    """file_path 'images/a' (NeRF) names images/a.exr; images elsewhere still match by name."""
    shutil.move(copy / "images", copy / "photos")
    output = copy / "out.json"
    result = _invoke(copy / "photos", "--mesh", copy / "blob.ply", "--cameras", copy / "transforms.json", "-o", output)
    assert result.exit_code == 0, result.output
    document = json.loads(output.read_text())
    assert document["fit"]["success"] is True


@pytest.mark.slow
def test_shadows_model_the_cast_shadows_that_bias_the_plain_fit(tmp_path):
    """Images with the blob's own cast shadows (pixel = T·L/π, T ray cast at 64 samples, the
    seed the CLI uses): ``--shadows --samples 64`` recovers the lighting to float32 rounding,
    the plain fit, which models no shadow, is off by far more (observed: 2e-6 against 0.1)."""
    mesh_path = tmp_path / "blob.ply"
    geometry.primitive("blob", subdivisions=3).export(mesh_path)
    mesh = geometry.load_mesh(mesh_path)
    truth = random_lighting(11).astype(np.float64)
    views = capture_views(W, H)
    write_cameras(tmp_path / "transforms.json", [(f"images/{name[:-4]}", camera) for name, camera in views])
    render_capture(tmp_path / "images", mesh, views, truth, shadow_samples=64)
    arguments = [tmp_path / "images", "--mesh", mesh_path, "--cameras", tmp_path / "transforms.json"]
    shadowed, plain = tmp_path / "shadowed.json", tmp_path / "plain.json"
    report = tmp_path / "report.html"
    result = _invoke(*arguments, "--shadows", "--samples", "64", "-o", shadowed, "--report", report)
    assert result.exit_code == 0, result.output
    assert _invoke(*arguments, "-o", plain).exit_code == 0
    coeffs, document = il.read_coefficients(shadowed, with_document=True)
    np.testing.assert_allclose(coeffs, truth, atol=TOLERANCE)
    assert document["source"]["shadows"] == "transfer vectors, 64 rays per pixel"
    assert np.max(np.abs(il.read_coefficients(plain) - truth)) > 100 * TOLERANCE
    # The report's re-renderings are the shadow model's (a·T·L/π): they explain the photos.
    page = report.read_text()
    data = json.loads(page.split('id="invlight-data">', 1)[1].split("</script>", 1)[0])
    assert len(data["photos"]) == len(views) and data["mesh"]["face_count"] == len(mesh.faces)
    assert max(max(photo["rms"]) for photo in data["photos"]) < 1e-4


def test_shadows_need_the_mesh(capture, tmp_path):
    root, _ = capture
    normals = tmp_path / "n.npy"
    np.save(normals, np.zeros((H, W, 3), np.float32))
    _assert_error(_invoke(root / "images", normals, "--shadows", "-o", tmp_path / "x.json"),
                  "--shadows needs --mesh", tmp_path / "x.json")


@pytest.mark.slow
def test_light_order_fits_higher_order_light_through_the_shadows(tmp_path):
    """Images of the blob under order-3 light through its own order-3 transfer (64 samples, the
    CLI's seed): ``--shadows --samples 64 --light-order 3`` recovers all 16 × 3 coefficients
    ("higher_order_coefficients"; "coefficients" its first 9 rows) where an order-2 fit of the
    same images cannot (it reads the order-3 light as model error). Measured: largest coefficient
    error 2.6e-6 at order 3 (float32 images), 8.6e-3 at order 2."""
    from invlight.transfer import pixel_transfer, shade_transfer

    mesh_path = tmp_path / "blob.ply"
    geometry.primitive("blob", subdivisions=3).export(mesh_path)
    mesh = geometry.load_mesh(mesh_path)
    rng = np.random.default_rng(12)
    truth = np.concatenate([random_lighting(11).astype(np.float64), rng.normal(scale=0.3, size=(7, 3))])
    views = capture_views(W, H)
    write_cameras(tmp_path / "transforms.json", [(f"images/{name[:-4]}", camera) for name, camera in views])
    (tmp_path / "images").mkdir()
    for name, camera in views:
        transfer = pixel_transfer(mesh, geometry.render_normals(mesh, camera), samples=64, order=3)
        write_image(tmp_path / "images" / name, np.asarray(shade_transfer(truth, transfer), np.float32))
    arguments = [tmp_path / "images", "--mesh", mesh_path, "--cameras", tmp_path / "transforms.json", "--shadows",
                 "--samples", "64"]
    higher, order2 = tmp_path / "higher.json", tmp_path / "order2.json"
    result = _invoke(*arguments, "--light-order", "3", "-o", higher)
    assert result.exit_code == 0, result.output
    assert "L3-3" in result.stdout and "L33" in result.stdout
    assert _invoke(*arguments, "-o", order2).exit_code == 0
    coeffs, document = il.read_coefficients(higher, with_document=True)
    light = il.io.read_higher_order(higher, document)
    errors = {"order 3": float(np.max(np.abs(light - truth))),
              "order 2": float(np.max(np.abs(il.read_coefficients(order2) - truth[:9])))}
    print("blob, order-3 light: max coefficient error", errors)
    np.testing.assert_array_equal(coeffs, light[:9])
    assert document["fit"]["light_order"] == 3 and "--light-order" in document["command"]
    assert errors["order 3"] < 1e-4 and errors["order 2"] > 100 * errors["order 3"]


@pytest.mark.parametrize("extra, message", [
    (["--light-order", "3"], "--light-order 3 needs --shadows"),
    (["--shadows", "--light-order", "1"], "--light-order must be an integer >= 2"),
    (["--shadows", "--light-order", "4", "--report", "r.html"], "--report shows order-2 light"),
])
def test_light_order_errors(capture, tmp_path, extra, message):
    root, _ = capture
    output = tmp_path / "x.json"
    arguments = [root / "images", "--mesh", root / "blob.ply", "--cameras", root / "sparse" / "0"]
    _assert_error(_invoke(*arguments, *[tmp_path / e if e.endswith(".html") else e for e in extra], "-o", output),
                  message, output)


def test_light_order_needs_a_json_output(capture, tmp_path):
    root, _ = capture
    output = tmp_path / "x.npy"
    _assert_error(_invoke(root / "images", "--mesh", root / "blob.ply", "--cameras", root / "sparse" / "0",
                          "--shadows", "--light-order", "3", "-o", output), "a .npy holds one 9 × 3 array", output)
