"""``invlight render`` and ``invlight synth`` end to end, and their one-line errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

from invlight import geometry, synth
from invlight.cli import app
from invlight.io import read_coefficients, read_image, write_coefficients
from invlight.irradiance import irradiance

runner = CliRunner()


@pytest.fixture()
def coefficient_file(tmp_path):
    coeffs = np.zeros((9, 3))
    coeffs[0] = [3.0, 2.5, 2.0]
    coeffs[2] = [1.0, 0.8, 0.5]  # brighter from above
    coeffs[3] = [0.3, 0.2, 0.1]
    return write_coefficients(tmp_path / "light.json", coeffs), coeffs


def test_render_coefficients_on_a_normal_map_is_albedo_irradiance_over_pi(tmp_path, coefficient_file):
    path, coeffs = coefficient_file
    gbuffer = geometry.sphere_normals(geometry.orthographic_camera((3.0, 0.0, 1.0), width=32))
    np.save(tmp_path / "normals.npy", gbuffer.normals)
    result = runner.invoke(app, ["render", str(path), "--normals", str(tmp_path / "normals.npy"),
                                 "--albedo", "0.5,0.5,0.25", "--exposure", "1", "-o", str(tmp_path / "out.exr")])
    assert result.exit_code == 0, result.output
    image = read_image(tmp_path / "out.exr")
    expected = 2 * np.array([0.5, 0.5, 0.25]) * np.asarray(irradiance(coeffs, gbuffer.normals[gbuffer.mask])) / math.pi
    np.testing.assert_allclose(image[gbuffer.mask], expected, rtol=1e-5)
    assert np.all(image[~gbuffer.mask] == 0)


def test_render_map_on_a_mesh_with_shadows_to_png(tmp_path):
    output = tmp_path / "torus.png"
    result = runner.invoke(app, ["render", str(synth.bundled_envmap_path()), "--mesh", "torus", "--shadows",
                                 "--camera", "perspective", "--size", "40x30", "--exposure", "-1", "-o", str(output)])
    assert result.exit_code == 0, result.output
    image = read_image(output)
    assert image.shape == (30, 40, 3)
    assert image.max() > 0.05 and image[0, 0].max() == 0  # an object on a black background


def test_render_mesh_file_to_a_vertex_coloured_ply(tmp_path, coefficient_file):
    path, coeffs = coefficient_file
    mesh = geometry.primitive("icosphere", subdivisions=2)
    mesh.export(tmp_path / "ball.obj")
    result = runner.invoke(app, ["render", str(path), "--mesh", str(tmp_path / "ball.obj"), "-o", str(tmp_path / "ball.ply")])
    assert result.exit_code == 0, result.output
    loaded = trimesh.load(tmp_path / "ball.ply", process=False)
    assert len(loaded.vertices) == len(mesh.vertices)
    # Brighter on top (L10 > 0): the topmost vertex is brighter than the bottom one.
    colours = loaded.visual.vertex_colors[:, :3].astype(int).sum(axis=1)
    assert colours[np.argmax(loaded.vertices[:, 2])] > colours[np.argmin(loaded.vertices[:, 2])]


def test_synth_command_writes_a_dataset(tmp_path):
    result = runner.invoke(app, ["synth", "sphere", "-o", str(tmp_path / "ds"), "--size", "24", "--seed", "2"])
    assert result.exit_code == 0, result.output
    truth, document = read_coefficients(tmp_path / "ds" / "truth.json", with_document=True)
    assert document["seed"] == 2 and document["size"] == 24 and truth.shape == (9, 3)
    assert read_image(tmp_path / "ds" / "images" / "view_000.exr").shape == (24, 24, 3)


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["render", "missing.json", "--normals", "n.npy", "-o", "out.exr"], "missing.json: no such file"),
        (["render", "LIGHT", "-o", "out.exr"], "exactly one of --normals"),
        (["render", "LIGHT", "--normals", "NORMALS", "--mesh", "box", "-o", "out.exr"], "exactly one of --normals"),
        # (An (N, H, W, 3) file without --index renders every map: tests/test_cli_inputs.py.)
        (["render", "LIGHT", "--normals", "NORMALS4", "--index", "5", "-o", "out.exr"], "--index must be in [0, 1]; got 5"),
        (["render", "LIGHT", "--normals", "NORMALS", "--albedo", "1,2", "-o", "out.exr"], "--albedo"),
        (["render", "LIGHT", "--normals", "NORMALS", "-o", "out.jpg"], "output must end in"),
        (["render", "LIGHT", "--mesh", "box", "--eye", "1,2", "-o", "out.exr"], "--eye must be three numbers"),
        (["render", "LIGHT", "--mesh", "no_such_mesh.obj", "-o", "out.exr"], "no_such_mesh.obj: no such file"),
        (["render", "LIGHT", "--normals", "NORMALS", "--shadows", "-o", "out.exr"], "--shadows needs --mesh"),
        (["render", "LIGHT", "--normals", "NORMALS", "--format", "latlong", "-o", "out.exr"], "--format applies"),
        (["synth", "teapot", "-o", "ds"], "recipe must be one of"),
    ],
)
def test_bad_input_gives_one_line_and_no_output(tmp_path, monkeypatch, coefficient_file, arguments, message):
    monkeypatch.chdir(tmp_path)
    np.save("normals.npy", np.zeros((4, 4, 3), np.float32))
    np.save("normals4.npy", np.zeros((2, 4, 4, 3), np.float32))
    names = {"LIGHT": str(coefficient_file[0]), "NORMALS": "normals.npy", "NORMALS4": "normals4.npy"}
    result = runner.invoke(app, [names.get(argument, argument) for argument in arguments])
    # A value the option does not take (--eye 1,2, an unknown recipe) is a wrong command line: exit 2.
    assert result.exit_code == (2 if message in ("--eye must be three numbers", "recipe must be one of") else 1)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("invlight: error:") and message in lines[0], result.stderr
    assert not (tmp_path / "out.exr").exists() and not (tmp_path / "ds").exists()


def test_render_with_the_meshs_own_colours_as_albedo(tmp_path, coefficient_file):
    path, coeffs = coefficient_file
    box = geometry.primitive("box")
    box.visual.vertex_colors = [200, 50, 50, 255]
    box.export(tmp_path / "red.ply")
    result = runner.invoke(app, ["render", str(path), "--mesh", str(tmp_path / "red.ply"), "--albedo", "mesh",
                                 "--size", "32", "-o", str(tmp_path / "red.exr")])
    assert result.exit_code == 0, result.output
    image = read_image(tmp_path / "red.exr")
    lit = image.max(axis=-1) > 0
    # albedo = srgb_to_linear(200/255, 50/255, 50/255) = (0.578, 0.0319, 0.0319), light R/G = 3/2.5 at most
    ratio = image[lit][:, 0] / image[lit][:, 1]
    assert np.all(ratio > 0.578 / 0.0319 * 0.9)


def test_progress_report_waits_then_prints_a_plain_line_per_tenth():
    # Not a terminal (a StringIO): plain lines. The clock advances 0.1 s per hundredth of the work,
    # so the 2 s delay passes at 20 %: lines at 20 %, 30 %, ..., 100 % and none before.
    import io
    import re

    from rich.console import Console

    from invlight.cli import ProgressReport, ProgressSettings

    for settings, shown in ((ProgressSettings(), list(range(20, 101, 10))),
                            (ProgressSettings(after=0.0), [1] + list(range(10, 101, 10))),
                            (ProgressSettings(after=11.0), [])):
        now = [0.0]
        text = io.StringIO()
        with ProgressReport("work", settings=settings, console=Console(file=text), clock=lambda: now[0]) as report:
            for step in range(1, 101):
                now[0] = step / 10
                report.update(step / 100, detail=f"{step}/100 things")
        lines = text.getvalue().splitlines()
        assert [int(re.match(r"work: (\d+)% \(\d+/100 things\), ", line).group(1)) for line in lines] == shown
        if shown:
            assert lines[0].endswith("left") and lines[-1] == "work: 100% (100/100 things), 10.0 s elapsed"


def test_render_map_prints_progress_lines_when_stderr_is_not_a_terminal(tmp_path, monkeypatch):
    # INVLIGHT_PROGRESS_AFTER=0: progress from the start; CliRunner's stderr is not a terminal.
    from invlight.io import write_image
    from invlight.prefiltering import brute_force_irradiance

    envmap = np.ones((16, 32, 3), np.float32)
    envmap[:8] = [2.0, 1.0, 0.5]  # brighter above
    write_image(tmp_path / "map.exr", envmap)
    gbuffer = geometry.sphere_normals(geometry.orthographic_camera((3.0, 0.0, 1.0), width=8))
    np.save(tmp_path / "normals.npy", np.stack([gbuffer.normals, gbuffer.normals[::-1]]))
    count = int(gbuffer.mask.sum())
    arguments = ["render", str(tmp_path / "map.exr"), "--format", "latlong", "--normals", str(tmp_path / "normals.npy"),
                 "-o", str(tmp_path / "out.exr")]
    monkeypatch.setenv("INVLIGHT_PROGRESS_AFTER", "0")
    result = runner.invoke(app, arguments)
    assert result.exit_code == 0, result.output
    progress = [line for line in result.stderr.splitlines() if line.startswith("brute-force irradiance: ")]
    assert [line.split(" elapsed")[0].rsplit(",", 1)[0] for line in progress] == [
        f"brute-force irradiance: 50% (map 1 of 2, {count}/{count} normals)",
        f"brute-force irradiance: 100% (map 2 of 2, {count}/{count} normals)"]
    image = read_image(tmp_path / "out_000.exr")
    expected = np.asarray(brute_force_irradiance(envmap, gbuffer.normals[gbuffer.mask], format="latlong")) / math.pi
    np.testing.assert_allclose(image[gbuffer.mask], expected, rtol=1e-5)

    monkeypatch.setenv("INVLIGHT_PROGRESS_AFTER", "soon")
    result = runner.invoke(app, arguments[:-1] + [str(tmp_path / "other.exr")])
    assert result.exit_code == 1
    assert result.stderr.strip() == ("invlight: error: INVLIGHT_PROGRESS_AFTER must be a number of seconds >= 0; "
                                     "got 'soon'")
    assert not list(tmp_path.glob("other*"))
