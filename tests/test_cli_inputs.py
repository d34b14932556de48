"""Bad or unusual input through the command line: one line, the right exit code, no output
left behind; and what the commands say about frames, alpha, grey images and stacks of maps."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

import invlight as il
from invlight.cli import app
from invlight.io import read_image, write_exr

from helpers import multiview, one_line_error, random_lighting, render

runner = CliRunner()


@pytest.fixture(autouse=True)
def _no_persistent_cache(monkeypatch):
    monkeypatch.setenv("INVLIGHT_COMPILATION_CACHE", "")


def invoke(*arguments):
    return runner.invoke(app, [str(a) for a in arguments])


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    """Three 20 × 20 views of a white sphere (normals.npy, linear EXR images) and the truth."""
    folder = tmp_path_factory.mktemp("views")
    truth = random_lighting(11).astype(np.float32)
    normals = multiview(20)[[0, 2, 4]]
    images = np.asarray(render(truth, normals), np.float32)
    np.save(folder / "normals.npy", normals)
    return folder, normals, images, truth


@pytest.mark.slow  # a fit through the command line
def test_all_black_images_are_an_error_not_a_good_fit(views, tmp_path):
    folder, normals, images, _ = views
    paths = []
    for i in range(3):
        paths.append(tmp_path / f"black_{i}.exr")
        write_exr(paths[-1], np.zeros_like(images[i]))
    output = tmp_path / "c.json"
    line = one_line_error(invoke("fit", *paths, folder / "normals.npy", "-o", output))
    assert "black_0.exr, black_1.exr, black_2.exr: no signal: the " in line
    assert "all-black images?" in line and "nothing to fit" in line
    assert not output.exists()


def test_colour_encoded_normals_name_the_file_and_the_decoding(views, tmp_path):
    folder, normals, images, _ = views
    write_exr(tmp_path / "view.exr", images[0])
    encoded = np.where(np.any(normals[0] != 0, axis=-1, keepdims=True), (normals[0] + 1) / 2, 0)
    np.save(tmp_path / "encoded.npy", encoded.astype(np.float32))
    line = one_line_error(invoke("fit", tmp_path / "view.exr", tmp_path / "encoded.npy", "-o", tmp_path / "c.json"))
    assert f"{tmp_path / 'encoded.npy'}: every normal has all three components >= 0" in line
    assert "n = 2 c - 1" in line
    # An image given as NORMALS (an EXR photo in the normals' place) gets the same message.
    write_exr(tmp_path / "photo.exr", images[1] + 0.05)
    line = one_line_error(invoke("fit", tmp_path / "view.exr", tmp_path / "photo.exr", "-o", tmp_path / "c.json"))
    assert "photo.exr: every normal has all three components >= 0" in line and "an image given as the normals" in line
    # render reads normals the same way.
    coefficients = tmp_path / "light.json"
    il.write_coefficients(coefficients, random_lighting(1))
    line = one_line_error(invoke("render", coefficients, "--normals", tmp_path / "encoded.npy", "-o", tmp_path / "r.exr"))
    assert "encoded.npy: every normal" in line and not (tmp_path / "r.exr").exists()


@pytest.mark.slow  # two fits through the command line
def test_rgba_alpha_is_a_mask_and_grey_images_are_r_equals_g_equals_b(views, tmp_path):
    folder, normals, images, truth = views
    # RGBA: the left half of every image is transparent and holds garbage (a bright wall).
    alpha = np.ones(images.shape[:3] + (1,), np.float32)
    alpha[:, :, :10] = 0.0
    rgba_folder = tmp_path / "rgba"
    rgba_folder.mkdir()
    for i, image in enumerate(images):
        spoiled = np.where(alpha[i] > 0, image, 5.0)
        write_exr(rgba_folder / f"v{i}.exr", np.concatenate([spoiled, alpha[i]], axis=-1))
    output = tmp_path / "rgba.json"
    result = invoke("fit", rgba_folder, folder / "normals.npy", "-o", output,
                    "--preview", tmp_path / "p.png", "--residuals", tmp_path / "r.png")
    assert result.exit_code == 0, result.output
    for picture in ("p.png", "r.png"):  # labelled pictures (matplotlib: titles, a colour bar)
        assert b"Matplotlib" in (tmp_path / picture).read_bytes()[:200]
    assert "v0.exr: alpha used as a mask (" in result.stderr and "pixels not opaque, left out)" in result.stderr
    np.testing.assert_allclose(il.read_coefficients(output), truth, atol=1e-4)
    # The fit table names the frame the normals are in, here by default.
    assert "lighting coefficients L_lm (the frame of normals.npy, taken as world; --frame names another)" in result.stdout

    # Grey files: one channel of light, repeated R = G = B; fit_lighting on (H, W) arrays agrees.
    grey_folder = tmp_path / "grey"
    grey_folder.mkdir()
    for i, image in enumerate(images):
        write_exr(grey_folder / f"g{i}.exr", image[..., 1])  # a Y channel
    output = tmp_path / "grey.json"
    result = invoke("fit", grey_folder, folder / "normals.npy", "-o", output, "--frame", "rh01")
    assert result.exit_code == 0, result.output
    grey = il.read_coefficients(output)
    np.testing.assert_array_equal(grey[:, 0], grey[:, 2])
    np.testing.assert_allclose(grey[:, 1], truth[:, 1], atol=1e-4)
    assert "lighting coefficients L_lm (rh01 frame, as --frame says normals.npy is)" in result.stdout


def test_format_auto_refuses_a_photo_and_an_explicit_format_wins(tmp_path):
    rng = np.random.default_rng(3)
    y, x = np.mgrid[0:48, 0:64] / 48
    photo = np.stack([0.3 + 0.4 * y, 0.5 + 0.2 * np.sin(6 * x), 0.4 + 0.1 * x], axis=-1)
    photo = (photo * (1 + 0.05 * rng.standard_normal((48, 64, 1)))).astype(np.float32)
    path = tmp_path / "photo.exr"
    write_exr(path, photo)
    line = one_line_error(invoke("prefilter", path, "-o", tmp_path / "c.json"))
    assert f"{path}: a 64 × 48 image (width × height) fits no environment-map format" in line
    assert "hcross: 4:3 fits, but the cross's six unused cells are not empty" in line
    assert "latlong: needs 2:1" in line and "angular, mirrorball: need a square image" in line
    assert not (tmp_path / "c.json").exists()
    np.save(tmp_path / "normals.npy", multiview(8)[0])
    line = one_line_error(invoke("render", path, "--normals", tmp_path / "normals.npy", "-o", tmp_path / "r.exr"))
    assert f"{path}: a 64 × 48 image (width × height) fits no environment-map format" in line
    assert not (tmp_path / "r.exr").exists()
    assert invoke("prefilter", path, "--format", "hcross").exit_code == 0


def test_format_cube_on_a_latlong_map_is_refused(tmp_path):
    path = tmp_path / "latlong.exr"
    write_exr(path, np.ones((16, 32, 3), np.float32))
    line = one_line_error(invoke("prefilter", path, "--format", "cube", "-o", tmp_path / "c.json"))
    assert f"{path}: a cube map is six square faces" in line and "1:6 (width:height); got 32 × 16" in line
    assert not (tmp_path / "c.json").exists()


@pytest.fixture()
def light(tmp_path):
    path = tmp_path / "light.json"
    il.write_coefficients(path, random_lighting(5))
    return path


@pytest.mark.parametrize("eye, target, expected", [
    ("0,0,0", "0,0,0", "camera eye and target must differ; both are (0, 0, 0)"),
    ("0,0,3", "0,0,0", "camera up (0, 0, 1) must not be parallel to the view direction (0, 0, -1)"),
])
def test_eye_messages_show_plain_numbers(light, tmp_path, eye, target, expected):
    line = one_line_error(invoke("render", light, "--mesh", "icosphere", "--eye", eye, "--target", target,
                                 "-o", tmp_path / "r.png"))
    assert line == f"invlight: error: {expected}"
    assert "np." not in line


def test_synth_refuses_an_existing_folder_before_rendering(tmp_path, monkeypatch):
    from invlight import synth

    def no_rendering(*args, **kwargs):  # pragma: no cover - only if the check comes late
        raise AssertionError("rendered before checking -o")

    monkeypatch.setattr(synth, "make_dataset", no_rendering)
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / "keep.txt").write_text("mine")
    line = one_line_error(invoke("synth", "sphere", "-o", tmp_path / "out"))
    assert line == f"invlight: error: {tmp_path / 'out'}: folder is not empty (use overwrite / --force)"


@pytest.mark.slow  # compiles the shading of three maps
def test_render_renders_every_map_of_a_stack(light, tmp_path):
    normals = multiview(12)[:3]
    np.save(tmp_path / "stack.npy", normals)
    result = invoke("render", light, "--normals", tmp_path / "stack.npy", "-o", tmp_path / "view.exr")
    assert result.exit_code == 0, result.output
    coeffs = il.read_coefficients(light)
    for i in range(3):
        image = read_image(tmp_path / f"view_{i:03d}.exr")
        np.testing.assert_allclose(image, np.asarray(il.shade(coeffs, normals[i])), atol=1e-5)
        # The console wraps long paths at any character: compare without whitespace.
        assert f"wrote{tmp_path / f'view_{i:03d}.exr'}" in "".join(result.stderr.split())
    assert not (tmp_path / "view.exr").exists()
    # --index still picks one map, written to OUTPUT itself.
    assert invoke("render", light, "--normals", tmp_path / "stack.npy", "--index", "1", "-o",
                  tmp_path / "one.exr").exit_code == 0
    np.testing.assert_array_equal(read_image(tmp_path / "one.exr"), read_image(tmp_path / "view_001.exr"))


def test_help_names_the_frames_the_same_way_and_render_says_its_frame():
    frames = "world, rh01, openexr, gltf or unity; world is right-handed with z up, rh01 the paper's"
    for command in ("fit", "prefilter"):
        text = " ".join(runner.invoke(app, [command, "--help"], terminal_width=200).stdout.split())
        assert frames in text, command
    render_help = " ".join(runner.invoke(app, ["render", "--help"], terminal_width=200).stdout.split())
    assert "unit normals in the world frame, the lighting's" in render_help and frames in render_help
    assert "OUTPUT_000.png, OUTPUT_001.png" in render_help
