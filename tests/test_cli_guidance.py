"""Issue 31: what a user touches, second round. Hints in the user's own vocabulary, inputs that
describe themselves, normal maps given the wrong way, clipped renders, manifests, a fit whose
memory does not grow with the views, and the small things (progress, exit codes, outputs)."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import invlight as il
from invlight import geometry
from invlight.cli import app
from invlight.io import write_exr

from helpers import (capture_views, multiview, one_line_error, random_lighting, render, render_capture,
                     write_capture_cameras)

runner = CliRunner()


@pytest.fixture(autouse=True)
def _no_persistent_cache(monkeypatch):
    monkeypatch.setenv("INVLIGHT_COMPILATION_CACHE", "")
    monkeypatch.delenv("INVLIGHT_MEMORY_BUDGET", raising=False)


def invoke(*arguments):
    return runner.invoke(app, [str(a) for a in arguments])


@pytest.fixture(scope="module")
def views(tmp_path_factory):
    """Three 20 × 20 views of a sphere (normals.npy, EXR images) under a known lighting."""
    folder = tmp_path_factory.mktemp("views")
    truth = random_lighting(11).astype(np.float32)
    normals = multiview(20)[[0, 2, 4]]
    images = np.asarray(render(truth, normals), np.float32)
    np.save(folder / "normals.npy", normals)
    paths = []
    for i, image in enumerate(images):
        paths.append(folder / f"view_{i}.exr")
        write_exr(paths[-1], image)
    return folder, paths, normals, images, truth


def shadowed(images, normals):
    """The images with a band of every view at 10 % (a cast shadow the 9-term model cannot
    explain): the least-squares fit is poor (RMS well above 5 % of the mean)."""
    out = images.copy()
    out[:, 6:14, :] *= 0.1
    return np.where(np.any(normals != 0, axis=-1, keepdims=True), out, 0.0).astype(np.float32)


# -- the verdict's hints: Python syntax in Python, command-line syntax on the command line ----------

def test_python_verdict_names_the_fit_arguments(views):
    _, _, normals, images, _ = views
    result = il.fit.fit_lighting(shadowed(images, normals), normals)
    verdict = result.verdict()
    assert verdict.startswith("poor fit"), verdict
    assert "try loss=Huber() or loss=Cauchy()" in verdict and "--robust" not in verdict
    assert "--shadows" not in verdict and "cast shadows of the mesh" not in verdict
    cli = result.verdict(il.fit.Hints(robust="--robust huber", nonnegative="--nonnegative", shadows="--shadows"))
    assert "try --robust huber" in cli and "--shadows models them" in cli and "loss=" not in cli
    assert result.statistics()["verdict"] == verdict


@pytest.mark.slow  # a fit through the command line
def test_cli_verdict_names_the_options_and_no_shadows_without_a_mesh(views, tmp_path):
    folder, _, normals, images, _ = views
    paths = []
    for i, image in enumerate(shadowed(images, normals)):
        paths.append(tmp_path / f"v{i}.exr")
        write_exr(paths[-1], image)
    output = tmp_path / "c.json"
    result = invoke("fit", *paths, folder / "normals.npy", "-o", output)
    assert result.exit_code == 0, result.output
    verdict = result.stdout.strip().splitlines()[-1]
    assert verdict.startswith("poor fit") and "try --robust huber or --robust cauchy" in verdict, verdict
    assert "loss=" not in verdict and "robust='" not in verdict and "--shadows" not in verdict
    _, document = il.read_coefficients(output, with_document=True)
    assert document["fit"]["verdict"] == verdict  # the file says it as the command line did


@pytest.mark.slow  # normals ray cast through the cameras, then a fit
def test_a_poor_fit_of_a_capture_suggests_shadows(tmp_path):
    width, height = 48, 36
    mesh = geometry.primitive("blob", subdivisions=3)
    mesh.export(tmp_path / "blob.ply")
    mesh = geometry.load_mesh(tmp_path / "blob.ply")
    capture = capture_views(width, height)
    write_capture_cameras(tmp_path, capture)
    render_capture(tmp_path / "images", mesh, capture, random_lighting(7).astype(np.float64))
    for path in (tmp_path / "images").iterdir():  # a shadow the model without --shadows cannot explain
        image = il.io.read_image(path)
        image[: height // 2] *= 0.1
        write_exr(path, image)
    output = tmp_path / "c.json"
    result = invoke("fit", tmp_path / "images", "--mesh", tmp_path / "blob.ply", "--cameras",
                    tmp_path / "transforms.json", "-o", output)
    assert result.exit_code == 0, result.output
    verdict = result.stdout.strip().splitlines()[-1]
    assert verdict.startswith("poor fit"), verdict
    assert "--robust huber" in verdict and "cast shadows of the mesh? --shadows models them" in verdict
    from invlight.cli.fit import command_hints

    assert command_hints(mesh="blob.ply", shadows=True).shadows is None  # already modelled: not suggested
    assert command_hints(mesh=None, shadows=False).shadows is None  # no mesh: not possible


# -- invlight import: the tool from the file --------------------------------------------------------

@pytest.mark.parametrize("tool, suffix", [("unity", ".json"), ("gltf", ".glb"), ("gltf", ".gltf"),
                                          ("filament", ".txt"), ("babylon", ".json"), ("threejs", ".json"),
                                          ("threejs", ".js"), ("arkit", ".json")])
def test_import_reads_the_tool_from_the_file(tmp_path, tool, suffix):
    coeffs = random_lighting(3).astype(np.float64)
    source = tmp_path / "c.json"
    il.io.write_coefficients(source, coeffs, frame="world")
    exported = tmp_path / f"light{suffix}"
    assert invoke("export", source, "--to", tool, "-o", exported).exit_code == 0
    back = tmp_path / "back.json"
    result = invoke("import", exported, "-o", back)
    assert result.exit_code == 0, result.output
    assert f"read as {tool}" in result.stderr
    np.testing.assert_allclose(il.read_coefficients(back), coeffs, atol=1e-6)
    assert il.interop.detect_source(exported, exported.read_bytes()) == tool


def test_import_that_cannot_tell_lists_the_from_values_and_from_still_forces(tmp_path):
    numbers = tmp_path / "sh.txt"
    numbers.write_text(" ".join(["0.1"] * 27) + "\n")  # ARCore's or ARKit's float[27]: no tool named
    output = tmp_path / "out.json"
    line = one_line_error(invoke("import", numbers, "-o", output))
    assert "does not say which tool wrote it" in line and "--from" in line
    assert "one of " + ", ".join(il.interop.IMPORT_SOURCES) in line
    assert not output.exists()
    assert invoke("import", numbers, "--from", "arcore", "-o", output).exit_code == 0  # --from decides
    unity = tmp_path / "u.json"
    assert invoke("export", output, "--to", "unity", "-o", unity).exit_code == 0
    wrong = tmp_path / "wrong.json"
    line = one_line_error(invoke("import", unity, "--from", "babylon", "-o", wrong))
    assert "a file of unity" in line and not wrong.exists()  # forcing another tool is still checked


# -- normal maps ------------------------------------------------------------------------------------

def test_normal_map_pictures_get_the_decoding_hint(views, tmp_path):
    from PIL import Image

    folder, paths, normals, _, _ = views
    codes = np.round((normals[0] + 1) / 2 * 255).astype(np.uint8)
    Image.fromarray(codes).save(tmp_path / "normals.png")
    np.save(tmp_path / "codes.npy", codes)
    output = tmp_path / "c.json"
    for source in (tmp_path / "normals.png", tmp_path / "codes.npy"):
        line = one_line_error(invoke("fit", paths[0], source, "-o", output))
        assert str(source) in line and "n = 2 c - 1" in line and "code / 255" in line, line
        assert ".npy (numpy.save) or .exr (invlight.io.write_exr)" in line
    # The same hint where the map is read on its own (invlight render --normals).
    light = tmp_path / "light.json"
    il.io.write_coefficients(light, random_lighting(1), frame="world")
    line = one_line_error(invoke("render", light, "--normals", tmp_path / "normals.png", "-o", tmp_path / "r.exr"))
    assert "normals.png: a PNG image" in line and "n = 2 c - 1" in line
    assert not output.exists() and not (tmp_path / "r.exr").exists()


def test_arguments_in_the_wrong_order_are_recognised(views, tmp_path):
    folder, paths, _, _, _ = views
    output = tmp_path / "c.json"
    line = one_line_error(invoke("fit", folder / "normals.npy", *paths, "-o", output))
    assert "the arguments are in the wrong order" in line
    assert f"invlight fit {paths[0]} {paths[1]} {paths[2]} {folder / 'normals.npy'} -o" in line
    assert not output.exists()


def test_no_valid_normal_names_the_file(views, tmp_path):
    _, paths, _, _, _ = views
    zeros = tmp_path / "zeros.npy"
    np.save(zeros, np.zeros((20, 20, 3), np.float32))
    output = tmp_path / "c.json"
    for extra in ((), ("--stream",)):
        line = one_line_error(invoke("fit", paths[0], zeros, "-o", output, *extra))
        assert f"{zeros}: no pixel has a valid normal" in line
    assert not output.exists()


# -- rendering to 8/16-bit files: clipped pixels counted -------------------------------------------

@pytest.mark.slow  # renders through the command line
def test_render_to_png_counts_the_clipped_object_pixels_and_suggests_an_exposure(views, tmp_path):
    folder, _, normals, _, truth = views
    light = tmp_path / "light.json"
    il.io.write_coefficients(light, truth, frame="world")
    np.save(tmp_path / "n.npy", normals[0])
    result = invoke("render", light, "--normals", tmp_path / "n.npy", "-o", tmp_path / "r.png", "--exposure", 1)
    assert result.exit_code == 0, result.output
    # The count, independently: object pixels with some channel of 2 · E/π at or above 1.
    image = 2.0 * render(truth, normals[0])
    inside = np.any(normals[0] != 0, axis=-1)
    expected = int(np.sum(np.max(image, axis=-1)[inside] >= 1.0))
    assert expected > 0
    note = [line for line in result.stderr.splitlines() if "clipped" in line]
    assert len(note) == 1 and note[0].startswith(f"{expected:,} of {int(inside.sum()):,} object pixels"), result.stderr
    suggested = float(note[0].split("--exposure ")[1].split()[0])
    assert suggested < 1 - math.log2(float(np.max(image[inside])))  # the brightest pixel below the top code
    again = invoke("render", light, "--normals", tmp_path / "n.npy", "-o", tmp_path / "r.png", "--exposure", suggested)
    assert again.exit_code == 0 and "clipped" not in again.stderr
    exr = invoke("render", light, "--normals", tmp_path / "n.npy", "-o", tmp_path / "r.exr", "--exposure", 1)
    assert exr.exit_code == 0 and "clipped" not in exr.stderr  # a float file keeps the values


# -- batch manifests --------------------------------------------------------------------------------

def test_an_unknown_manifest_column_is_named_before_any_row(tmp_path):
    manifest = tmp_path / "m.csv"
    manifest.write_text("id,images,normal\na,x.exr,n.npy\n")
    out = tmp_path / "out"
    line = one_line_error(invoke("batch", "fit", manifest, "-o", out))
    assert line == f"invlight: error: {manifest}, line 1: unknown column 'normal'; did you mean 'normals'?"
    assert not out.exists()
    jsonl = tmp_path / "m.jsonl"
    jsonl.write_text('{"id": "a", "images": "x.exr", "normals": "n.npy"}\n\n'
                     '{"id": "b", "images": "x.exr", "normals": "n.npy", "robst": "huber"}\n')
    line = one_line_error(invoke("batch", "fit", jsonl, "-o", out))
    assert line.endswith(f"{jsonl}, line 3: unknown column 'robst'; did you mean 'robust'?")
    assert not out.exists()


def test_manifest_row_errors_name_the_id_and_the_line(tmp_path):
    manifest = tmp_path / "m.csv"
    manifest.write_text("id,images,normals,robust\n\nfirst,x.exr,n.npy,\n\nsecond,x.exr,n.npy,l2\n")
    first, second = il.batch.read_manifest(manifest)
    assert first.error is None
    assert second.error == "id 'second' (line 5): robust must be one of none, huber, cauchy; got 'l2'"


def test_batch_usage_lines_name_the_arguments():
    for command, usage in ((["batch", "fit"], "MANIFEST"), (["batch", "prefilter"], "MAPS...")):
        result = runner.invoke(app, [*command, "--help"])
        assert result.exit_code == 0
        first = result.stdout.strip().splitlines()[0]
        assert first == f"Usage: invlight {' '.join(command)} [OPTIONS] {usage}", first
        assert "{" not in result.stdout.split("Options")[0]


# -- memory that does not grow with the views -------------------------------------------------------

def test_image_suffixes_of_the_vocabulary_are_the_readers():
    from invlight.vocabulary import IMAGE_READ_SUFFIXES

    assert set(IMAGE_READ_SUFFIXES) == set(il.io.IMAGE_SUFFIXES)


def test_memory_budget_settings():
    from invlight.cli import MemorySettings, available_memory, parse_size

    assert parse_size("512M", "x") == 512 * 10**6 and parse_size("1.5GB", "x") == 1.5e9
    assert parse_size("2GiB", "x") == 2 * 2**30 and parse_size("1000", "x") == 1000
    for bad in ("lots", "-1G", "0", "1XB"):
        with pytest.raises(il.errors.InvlightError, match="x must be a size"):
            parse_size(bad, "x")
    default = MemorySettings().limit()
    available = available_memory()
    assert default <= 10**9 and (available is None or default <= available // 2)
    assert MemorySettings.from_option(None, {"INVLIGHT_MEMORY_BUDGET": "2M"}).limit() == 2 * 10**6
    assert MemorySettings.from_option("3M", {"INVLIGHT_MEMORY_BUDGET": "2M"}).limit() == 3 * 10**6
    # The measured figure it estimates from: 2.99 GB for 48 views of 1024 × 1024 (benchmarks/README.md).
    assert MemorySettings().needed(48, 1024, 1024) > 10**9


@pytest.mark.slow  # three fits through the command line
def test_a_plain_fit_above_the_budget_streams_by_itself(views, tmp_path, monkeypatch):
    folder, paths, _, _, truth = views
    normals = folder / "normals.npy"
    streamed, forced, memory = tmp_path / "s.json", tmp_path / "f.json", tmp_path / "m.json"
    # 3 views of 20 × 20 need 3 · 400 · 58 bytes ≈ 70 kB in memory: above a 10 kB budget.
    result = invoke("fit", *paths, normals, "-o", streamed, "--memory-budget", "10k")
    assert result.exit_code == 0, result.output
    said = [line for line in result.stderr.splitlines() if "as --stream" in line]
    assert said == ["3 images of 20×20 need about 70 kB in memory, above the memory budget of 10 kB "
                    "(--memory-budget): reading them one at a time, as --stream"], result.stderr
    assert invoke("fit", *paths, normals, "-o", forced, "--stream").exit_code == 0
    plain = invoke("fit", *paths, normals, "-o", memory)  # the default budget: in memory, silently
    assert plain.exit_code == 0 and "as --stream" not in plain.stderr
    np.testing.assert_array_equal(il.read_coefficients(streamed), il.read_coefficients(forced))
    np.testing.assert_allclose(il.read_coefficients(streamed), il.read_coefficients(memory), atol=1e-4)
    np.testing.assert_allclose(il.read_coefficients(streamed), truth, atol=1e-3)
    # The environment variable sets it too; an option the stream cannot take keeps the fit in memory.
    monkeypatch.setenv("INVLIGHT_MEMORY_BUDGET", "10k")
    robust = invoke("fit", *paths, normals, "-o", tmp_path / "r.json", "--robust", "huber")
    assert robust.exit_code == 0 and "as --stream" not in robust.stderr
    again = invoke("fit", *paths, normals, "-o", tmp_path / "e.json")
    assert again.exit_code == 0 and "as --stream" in again.stderr


# -- small things ---------------------------------------------------------------------------------

@pytest.mark.parametrize("option", [["--robust", "hubber"], ["--clip", "abc"], ["--clip", "-1"],
                                    ["--colorspace", "rgb"], ["--frame", "up"], ["--model", "phong"],
                                    ["--memory-budget", "lots"]])
def test_a_value_an_option_does_not_take_exits_2(views, tmp_path, option):
    folder, paths, _, _, _ = views
    output = tmp_path / "c.json"
    line = one_line_error(invoke("fit", *paths, folder / "normals.npy", *option, "-o", output), code=2)
    assert option[0] in line and "(see 'invlight fit --help')" in line
    assert not output.exists()


def test_an_unwritable_output_names_the_output_not_a_temporary_file(views, tmp_path, monkeypatch):
    import os

    folder, paths, _, _, _ = views
    output = tmp_path / "c.json"

    def refuse(source, target):
        raise PermissionError(13, "Permission denied", str(source))

    monkeypatch.setattr(os, "replace", refuse)  # the rename of invlight.io.atomic_write
    line = one_line_error(invoke("fit", *paths, folder / "normals.npy", "-o", output))
    assert line == f"invlight: error: {output}: cannot be written (permission denied)"
    assert os.listdir(tmp_path) == []  # neither the output nor the temporary file


def test_progress_on_a_terminal_never_shows_none(views, tmp_path, monkeypatch):
    from rich.console import Console

    import invlight.cli.fit as fit_command

    folder, paths, _, _, _ = views
    buffer = io.StringIO()
    console = Console(file=buffer, force_terminal=True, width=160)
    monkeypatch.setattr(fit_command, "stderr", lambda: console)
    result = invoke("fit", *paths, folder / "normals.npy", "-o", tmp_path / "c.json")
    assert result.exit_code == 0, result.output
    shown = buffer.getvalue()
    assert "reading" in shown and "None" not in shown and "none loss" not in shown, shown
    assert fit_command.solving_label(3, "none") == "solving (3 images, least squares)"
    assert fit_command.solving_label(1, "huber") == "solving (1 image, huber loss)"


def test_prefilter_preview_shows_the_map_at_its_resolution(tmp_path, monkeypatch):
    import invlight.cli.prefilter as prefilter_command

    shapes = []
    monkeypatch.setattr(il.io, "write_labelled_panels", lambda path, panels, **kw: shapes.extend(
        np.shape(p) for p in panels) or path)
    source = Path(il.__file__).parent / "data" / "venice_sunset_128x64.exr"  # the bundled 128 × 64 map
    result = invoke("prefilter", source, "--preview", tmp_path / "p.png")
    assert result.exit_code == 0, result.output
    assert shapes == [(128, 256, 3), (128, 256, 3)]  # not the 32 × 64 of --irradiance-size
    assert prefilter_command.preview_shape(np.zeros((2048, 4096, 3))) == (512, 1024)
