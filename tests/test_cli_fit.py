"""``invlight fit`` end to end (typer's CliRunner): outputs, options, and every bad input."""

from __future__ import annotations

import json

import numpy as np
import OpenEXR
import pytest
from typer.testing import CliRunner

import invlight as il
from invlight.cli import app
from invlight.io import read_image, write_exr, write_png

from helpers import multiview, random_lighting, render, sphere_view

runner = CliRunner()


@pytest.fixture(autouse=True)
def _no_persistent_cache(monkeypatch):
    # The CLI keeps compiled programs in ~/.cache; tests must not write there.
    monkeypatch.setenv("INVLIGHT_COMPILATION_CACHE", "")


def invoke(*arguments):
    return runner.invoke(app, ["fit", *map(str, arguments)])


@pytest.fixture(scope="module")
def exr_dataset(tmp_path_factory):
    """Four views (EXR, float32) of a white sphere under known 9-term lighting."""
    folder = tmp_path_factory.mktemp("exr")
    truth = random_lighting(40).astype(np.float64)
    normals = multiview(24)[[0, 2, 4, 5]]
    (folder / "images").mkdir()
    for index, image in enumerate(render(truth.astype(np.float32), normals)):
        # Names out of creation order: the CLI must take them sorted.
        write_exr(folder / "images" / f"view_{3 - index}.exr", image)
    np.save(folder / "normals.npy", normals[::-1].copy())
    return folder, truth


def test_fit_on_exr_folder_writes_the_coefficient_file(exr_dataset, tmp_path):
    folder, truth = exr_dataset
    output = tmp_path / "coeffs.json"
    result = invoke(folder / "images", folder / "normals.npy", "-o", output)
    assert result.exit_code == 0, result.output
    coeffs, document = il.read_coefficients(output, with_document=True)
    np.testing.assert_allclose(coeffs, truth, atol=2e-5)  # float32 data, noiseless
    assert document["frame"] == "world"
    fit = document["fit"]
    assert fit["success"] is True and fit["pixels_used"] > 1000
    assert len(fit["standard_errors"]) == 9 and fit["weakly_determined"] == []
    assert fit["verdict"].startswith("good fit")
    assert document["source"]["images"][0].endswith("view_0.exr")
    assert document["command"].startswith("invlight fit")
    # The table and the verdict are on stdout.
    assert "L2-2" in result.stdout and "± standard error" in result.stdout
    assert "all 27 coefficients determined" in result.stdout


def test_optional_outputs(exr_dataset, tmp_path):
    folder, truth = exr_dataset
    paths = {name: tmp_path / name for name in ("c.json", "irradiance.exr", "sphere.png", "residuals.exr")}
    result = invoke(
        folder / "images", folder / "normals.npy", "-o", paths["c.json"],
        "--irradiance-map", paths["irradiance.exr"], "--preview", paths["sphere.png"],
        "--residuals", paths["residuals.exr"],
    )
    assert result.exit_code == 0, result.output
    irradiance = read_image(paths["irradiance.exr"])
    assert irradiance.shape == (32, 64, 3)
    # The map's mean over solid angle is the mean irradiance √π/2 L00 (latlong rows weighted by sin θ).
    theta = np.pi * (np.arange(32) + 0.5) / 32
    weights = np.sin(theta)[:, None, None] * np.ones((32, 64, 1))
    mean = np.sum(irradiance * weights, axis=(0, 1)) / np.sum(weights)
    np.testing.assert_allclose(mean, np.sqrt(np.pi) / 2 * truth[0], rtol=2e-3)
    preview = read_image(paths["sphere.png"])
    # A labelled picture (two spheres, titles, a colour bar): wider than tall, and lit.
    assert preview.shape[2] == 3 and preview.shape[1] > preview.shape[0] >= 128 and preview.max() > 0.1
    residuals = read_image(paths["residuals.exr"])
    assert residuals.shape == (24, 4 * 24, 3)
    assert np.max(np.abs(residuals)) < 1e-5  # noiseless data: residuals at float32 rounding


def test_srgb_png_with_clipped_highlights(tmp_path):
    # 8-bit sRGB PNGs; the brightest pixels clip at code 255 and must be excluded. Accuracy of
    # the coefficients: 8-bit quantisation alone, 4 views: within 0.01 of L00 ≈ 3.
    truth = random_lighting(41)
    normals = multiview(32)[[0, 1, 2, 4]]
    visible = np.any(normals != 0, axis=-1)
    linear = render(truth, normals)
    gain = 1.0 / np.quantile(np.max(linear[visible], axis=-1), 0.93)  # 7% of pixels clip
    truth = truth * gain
    images = linear * gain
    assert 0.05 < np.mean(np.any(images[visible] >= 1.0, axis=-1)) < 0.1
    (tmp_path / "png").mkdir()
    for index, image in enumerate(images):
        write_png(tmp_path / "png" / f"{index}.png", np.clip(image, 0, None))
    np.save(tmp_path / "normals.npy", normals)
    result = invoke(tmp_path / "png", tmp_path / "normals.npy", "-o", tmp_path / "c.json")
    assert result.exit_code == 0, result.output
    coeffs, document = il.read_coefficients(tmp_path / "c.json", with_document=True)
    np.testing.assert_allclose(coeffs, truth, atol=0.01)
    assert document["source"]["encodings"] == ["srgb"]
    # Saturated: code 255 in some channel, i.e. sRGB(v) ≥ 254.5/255.
    top = il.srgb_to_linear(254.5 / 255)
    clipped = int(np.sum(np.any(images >= top, axis=-1) & visible))
    unsaturated = int(visible.sum()) - clipped
    # Integer images clip at 1.0: the fit also drops the pixels it predicts within 3 RMS of it.
    assert 0.8 * unsaturated < document["fit"]["pixels_used"] < unsaturated
    # Read as linear codes instead, the fit is wrong: the option matters.
    wrong = invoke(tmp_path / "png", tmp_path / "normals.npy", "-o", tmp_path / "w.json", "--colorspace", "linear")
    assert wrong.exit_code == 0
    assert np.max(np.abs(il.read_coefficients(tmp_path / "w.json") - truth)) > 0.1


def test_per_image_writes_one_file_per_image(exr_dataset, tmp_path):
    folder, truth = exr_dataset
    result = invoke(folder / "images", folder / "normals.npy", "-o", tmp_path / "c.json", "--per-image")
    assert result.exit_code == 0, result.output
    for index in range(4):
        coeffs, document = il.read_coefficients(tmp_path / f"c_{index:03d}.json", with_document=True)
        # One view each: noiseless, so still exact, but flagged weak.
        np.testing.assert_allclose(coeffs, truth, atol=5e-4)
        assert document["fit"]["weakly_determined"]
        assert document["source"]["images"] == [str(folder / "images" / f"view_{index}.exr")]
    assert not (tmp_path / "c.json").exists()


def test_albedo_options(exr_dataset, tmp_path):
    folder, truth = exr_dataset
    grey = invoke(folder / "images", folder / "normals.npy", "-o", tmp_path / "a.json", "--albedo", "0.5")
    assert grey.exit_code == 0
    np.testing.assert_allclose(il.read_coefficients(tmp_path / "a.json"), 2 * truth, atol=5e-5)
    colour = invoke(folder / "images", folder / "normals.npy", "-o", tmp_path / "b.json", "--albedo", "1,0.5,0.25")
    assert colour.exit_code == 0
    np.testing.assert_allclose(il.read_coefficients(tmp_path / "b.json"), truth * [1, 2, 4], atol=1e-4)
    unknown = invoke(folder / "images", folder / "normals.npy", "-o", tmp_path / "u.json", "--albedo", "unknown")
    assert unknown.exit_code == 0
    assert "albedo × lighting" in unknown.stdout
    document = il.read_coefficients(tmp_path / "u.json", with_document=True)[1]
    assert document["fit"]["scale_ambiguous"] is True


def test_robust_and_mask_options(exr_dataset, tmp_path):
    folder, truth = exr_dataset
    mask = np.ones((24, 24), np.float32)
    mask[:4] = 0
    write_png(tmp_path / "mask.png", mask, encoding="linear")
    result = invoke(folder / "images", folder / "normals.npy", "-o", tmp_path / "c.json",
                    "--mask", tmp_path / "mask.png", "--robust", "huber", "--ridge", "0", "--nonnegative")
    assert result.exit_code == 0, result.output
    document = il.read_coefficients(tmp_path / "c.json", with_document=True)[1]
    assert document["fit"]["robust"] == "huber"
    full = il.read_coefficients(tmp_path / "c.json")
    np.testing.assert_allclose(full, truth, atol=1e-3)


@pytest.mark.slow
def test_sample_dataset_end_to_end(repository, tmp_path):
    # The bundled sample (data_synth/sample): rendered by brute force from a real map, so the
    # 9-term fit differs from the prefiltered truth by the l >= 4 terms the 4 views alias.
    sample = repository / "data_synth" / "sample"
    if not (sample / "truth.json").exists():
        from invlight.synth import generate

        sample = generate("sample", tmp_path / "sample")
    files = json.loads((sample / "truth.json").read_text())["files"]
    arguments = [sample / "images", sample / files["normals"], "-o", tmp_path / "c.json"]
    if "mask" in files:
        arguments += ["--mask", sample / files["mask"]]
    result = invoke(*arguments)
    assert result.exit_code == 0, result.output
    truth = il.read_coefficients(sample / "truth.json")
    document_truth = json.loads((sample / "truth.json").read_text())
    observed = np.asarray(document_truth.get("observed_coefficients", truth))
    coeffs = il.read_coefficients(tmp_path / "c.json")
    # Irradiance over the sphere: recovered vs prefiltered truth, relative to the mean.
    grid = il.fit.sphere_grid()
    recovered = np.asarray(il.irradiance(coeffs, grid))
    expected = np.asarray(il.irradiance(observed, grid))
    error = np.sqrt(np.mean((recovered - expected) ** 2)) / np.mean(expected)
    assert error < 0.02, error
    assert "good fit" in result.stdout


# --- bad input: each case its message, exit code 1, one line, no output file --------------


def _write_two_channel_exr(path):
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    channels = {"R": np.ones((8, 8), np.float32), "G": np.ones((8, 8), np.float32)}
    OpenEXR.File(header, channels).write(str(path))


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory):
    root = tmp_path_factory.mktemp("bad")
    normals = sphere_view(8, (0, 0, 1))
    image = render(random_lighting(42), normals)
    files = {}

    def folder(name, images):
        path = root / name
        path.mkdir()
        for index, picture in enumerate(images):
            write_exr(path / f"{index}.exr", picture)
        return path

    files["good"] = folder("good", [image])
    np.save(root / "normals.npy", normals)
    files["normals"] = root / "normals.npy"
    files["empty"] = root / "empty"
    files["empty"].mkdir()
    (files["empty"] / "notes.txt").write_text("no images here")
    files["big"] = folder("big", [render(random_lighting(42), sphere_view(10))])
    np.save(root / "normals2.npy", np.stack([normals, normals]))
    files["normals2"] = root / "normals2.npy"
    np.save(root / "zero.npy", np.zeros_like(normals))
    files["zero"] = root / "zero.npy"
    np.save(root / "four.npy", np.concatenate([normals, normals[..., :1]], axis=-1))
    files["four"] = root / "four.npy"
    nan_image = image.copy()
    nan_image[4, 4] = np.nan
    files["nan"] = root / "nan"
    files["nan"].mkdir()
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    OpenEXR.File(header, {"RGB": nan_image}).write(str(files["nan"] / "0.exr"))
    files["white"] = root / "white"
    files["white"].mkdir()
    write_png(files["white"] / "0.png", np.full((8, 8, 3), 2.0, np.float32))  # all at code 255
    files["two"] = root / "two"
    files["two"].mkdir()
    _write_two_channel_exr(files["two"] / "0.exr")
    write_png(root / "mask.png", np.ones((6, 6), np.float32), encoding="linear")
    files["mask"] = root / "mask.png"
    return files


BAD_CLI = [
    ("missing image", ["{good}/nope.exr", "{normals}"], "nope.exr: no such file"),
    ("missing normals", ["{good}", "{good}/../missing.npy"], "missing.npy: no such file"),
    ("only one path", ["{good}"], "give IMAGES (a folder or image files) and then NORMALS"),
    ("empty folder", ["{empty}", "{normals}"], "folder holds no image files"),
    ("image vs normals size", ["{big}", "{normals}"], "image is 10×10 pixels but the normal map"),
    ("normal map count", ["{good}", "{normals2}"], "holds 2 normal maps for 1 images"),
    ("no valid normal", ["{good}", "{zero}"], "no pixel has a valid normal"),
    ("4-channel normals", ["{good}", "{four}"], "(H, W, 3) or (N, H, W, 3); got (8, 8, 4)"),
    ("2-channel image", ["{two}", "{normals}"], "expected R, G, B or Y channels"),
    ("NaN pixel", ["{nan}", "{normals}"], "pixels with a valid normal are NaN or Inf (first at row 4, column 4)"),
    ("all saturated", ["{white}", "{normals}"], "are saturated; nothing to fit"),
    ("mask size", ["{good}", "{normals}", "--mask", "{mask}"], "mask is (6, 6) but the images are"),
    ("unknown robust", ["{good}", "{normals}", "--robust", "tukey"], "--robust must be one of none, huber, cauchy; got 'tukey'"),
    ("unknown colorspace", ["{good}", "{normals}", "--colorspace", "rec709"], "--colorspace must be one of auto, srgb, linear"),
    ("unknown frame", ["{good}", "{normals}", "--frame", "y-up"], "--frame must be one of"),
    ("bad albedo", ["{good}", "{normals}", "--albedo", "1,2"], "--albedo must be a number, r,g,b"),
    ("negative albedo", ["{good}", "{normals}", "--albedo", "-1"], "--albedo values must be positive"),
    ("srgb on EXR", ["{good}", "{normals}", "--colorspace", "srgb"], "srgb"),
    ("bad clip", ["{good}", "{normals}", "--clip", "0"], "--clip must be a positive linear value"),
    ("output suffix", ["{good}", "{normals}", "-o", "{root}/c.txt"], "must end in .json or .npy"),
    ("output folder", ["{good}", "{normals}", "-o", "{root}/nowhere/c.json"], "does not exist"),
]


@pytest.mark.parametrize("case, arguments, message", BAD_CLI, ids=[c[0] for c in BAD_CLI])
def test_bad_input_gives_one_line_and_no_output(case, arguments, message, bad_inputs, tmp_path):
    names = dict(bad_inputs, root=tmp_path)
    arguments = [a.format(**names) for a in arguments]
    output = tmp_path / "out.json"
    if "-o" not in arguments:
        arguments += ["-o", str(output), "--preview", str(tmp_path / "p.png")]
    result = runner.invoke(app, ["fit", *arguments])
    assert result.exit_code != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("invlight: error:"), result.stderr
    assert message in lines[0], lines[0]
    assert "Traceback" not in result.output
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # nothing written, no temporaries


def test_failed_fit_exits_non_zero_without_output(tmp_path):
    # Every pixel has the same normal: the fit cannot determine 9 coefficients.
    normals = np.zeros((8, 8, 3), np.float32)
    normals[..., 2] = 1
    (tmp_path / "images").mkdir()
    write_exr(tmp_path / "images" / "0.exr", np.ones((8, 8, 3), np.float32))
    np.save(tmp_path / "n.npy", normals)
    result = invoke(tmp_path / "images", tmp_path / "n.npy", "-o", tmp_path / "c.json")
    assert result.exit_code == 1
    assert "fit failed: the normals do not determine all 9 coefficients" in result.stderr
    assert not (tmp_path / "c.json").exists()


def test_preview_views_are_not_mirrored():
    """--preview's spheres are seen by invlight.geometry.Camera (right = forward × up,
    docs/conventions.md's world frame, z up): from +x the image's right edge is the +y side of
    the sphere and its top +z; from −x the right edge is −y. A hand-made view that put −y on
    the right from +x (as the preview once did) fails here."""
    from invlight.cli.fit import preview_views
    from invlight.geometry import sphere_normals

    expected = {"+x": ((1, 0, 0), (0, 1, 0)), "−x": ((-1, 0, 0), (0, -1, 0))}
    assert [title.split()[2] for title, _ in preview_views()] == list(expected)
    for (title, camera), (centre, right) in zip(preview_views(), expected.values()):
        normals = sphere_normals(camera).normals
        size = normals.shape[0]
        middle = normals[size // 2]
        edge = middle[np.flatnonzero(np.any(middle != 0, axis=-1))[-1]]  # rightmost sphere pixel
        np.testing.assert_allclose(edge, right, atol=0.2, err_msg=title)
        top = normals[np.flatnonzero(np.any(normals[:, size // 2] != 0, axis=-1))[0], size // 2]
        np.testing.assert_allclose(top, (0, 0, 1), atol=0.2, err_msg=title)
        np.testing.assert_allclose(normals[size // 2, size // 2], centre, atol=0.02, err_msg=title)
