"""``invlight refine`` end to end: its files, and one-line errors that leave no output file."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from invlight.cli import app
from invlight.io import read_coefficients, write_exr, write_image

runner = CliRunner()
H, W = 24, 28


def _invoke(*arguments):
    return runner.invoke(app, ["refine", *map(str, arguments)])


def _assert_error(result, message):
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("invlight: error:"), result.stderr
    assert message in lines[0], lines[0]


@pytest.fixture()
def scene(tmp_path):
    """Two photos (EXR, linear) of a cap seen orthographically (its normals' Lambertian shading
    under two lights from the camera's side), its depth (.npy, 0 off the cap) a little noisy."""
    rows, columns = np.mgrid[0:H, 0:W] + 0.5
    r2 = ((columns - W / 2) ** 2 + (rows - H / 2) ** 2) / 11.0 ** 2
    inside = r2 < 0.9
    height = np.sqrt(np.clip(1 - r2, 0, None)) * 11.0
    normals = np.stack([(columns - W / 2) / 11.0, (rows - H / 2) / 11.0, -height / 11.0], axis=-1)  # OpenCV
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    np.save(tmp_path / "depth.npy", np.where(inside, 60.0 - height + 0.1 * np.sin(7 * rows * columns), 0.0)
            .astype(np.float32))
    for k, light in enumerate([(0.3, -0.2, -1.0), (-0.4, 0.3, -1.0)]):
        light = np.asarray(light) / np.linalg.norm(light)
        value = np.where(inside, 0.1 + 0.8 * np.clip(normals @ light, 0, None), 0.0)
        write_image(tmp_path / f"photo_{k}.exr", np.repeat(value[..., None], 3, axis=-1).astype(np.float32))
    return tmp_path


def _files(folder):
    return sorted(p.name for p in folder.iterdir())


@pytest.mark.slow
def test_refine_writes_depth_normals_lighting_and_report(scene):
    result = _invoke(scene / "photo_0.exr", scene / "photo_1.exr", "--depth", scene / "depth.npy",
                     "--orthographic", "1", "-o", scene / "out.npy", "--normals-out", scene / "n.npy",
                     "--lighting-out", scene / "light.json", "--report", scene / "report.json", "--max-steps", "20")
    assert result.exit_code == 0, result.output
    assert "wrote" in result.stderr
    depth, normals = np.load(scene / "out.npy"), np.load(scene / "n.npy")
    assert depth.shape == (H, W) and depth.dtype == np.float32 and np.all(np.isfinite(depth))
    assert normals.shape == (H, W, 3)
    lengths = np.linalg.norm(normals, axis=-1)
    assert np.allclose(lengths[lengths > 0], 1, atol=1e-5) and np.all(normals[lengths > 0][:, 2] < 0)  # OpenCV: to -z
    for k in range(2):
        assert read_coefficients(scene / f"light_{k:03d}.json").shape == (9, 3)
    report = json.loads((scene / "report.json").read_text())
    assert report["steps"] <= 20 and len(report["objective"]) >= 2
    assert report["objective"][-1] <= report["objective"][0]


def test_the_output_has_the_depths_format(scene):
    """The refined depth is written in the --depth's format: an EXR depth with a .npy -o is refused."""
    write_exr(scene / "depth.exr", np.load(scene / "depth.npy"))
    result = _invoke(scene / "photo_0.exr", "--depth", scene / "depth.exr", "--orthographic", "1",
                     "-o", scene / "out.npy")
    _assert_error(result, "--output must be a .exr file")
    assert "out.npy" not in _files(scene)


@pytest.mark.parametrize(("change", "message"), [
    ("size", "depth.npy: the depth map is 27x24 but the photos are 28x24"),
    ("holes", "depth.npy: the depth map is all holes"),
    ("pixel-zero", "--orthographic must be a pixel size > 0; got 0.0"),
    ("pixel-negative", "--orthographic must be a pixel size > 0; got -2.0"),
    ("intrinsics-text", "--intrinsics must be four numbers fx,fy,cx,cy with fx, fy > 0; got '30,30,14'"),
    ("intrinsics-word", "--intrinsics must be four numbers fx,fy,cx,cy with fx, fy > 0; got 'a,b,c,d'"),
    ("both", "give exactly one of --intrinsics fx,fy,cx,cy or --orthographic PIXEL_SIZE"),
])
def test_bad_input_is_one_line_exit_1_and_no_output(scene, change, message):
    depth = np.load(scene / "depth.npy")
    view = ["--orthographic", "1"]
    if change == "size":
        np.save(scene / "depth.npy", depth[:, :-1])
    elif change == "holes":
        np.save(scene / "depth.npy", np.where(np.arange(W) % 2 == 0, np.nan, 0.0)[None].repeat(H, 0))
    elif change == "pixel-zero":
        view = ["--orthographic", "0"]
    elif change == "pixel-negative":
        view = ["--orthographic", "-2"]
    elif change == "intrinsics-text":
        view = ["--intrinsics", "30,30,14"]
    elif change == "intrinsics-word":
        view = ["--intrinsics", "a,b,c,d"]
    elif change == "both":
        view = ["--intrinsics", "30,30,14,12", "--orthographic", "1"]
    before = _files(scene)
    result = _invoke(scene / "photo_0.exr", scene / "photo_1.exr", "--depth", scene / "depth.npy", *view,
                     "-o", scene / "out.npy", "--normals-out", scene / "n.npy", "--report", scene / "r.json")
    _assert_error(result, message)
    assert _files(scene) == before  # no output file, partial or whole
