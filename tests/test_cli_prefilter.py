"""``invlight prefilter``: the coefficient table, files it writes, and one-line errors."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from invlight import envmap as em
from invlight.cli import app
from invlight.io import read_coefficients, read_image, write_exr

# The module itself: ``invlight.prefiltering`` may also be re-exported as the function.
pf = importlib.import_module("invlight.prefiltering")

runner = CliRunner()


@pytest.fixture(scope="module")
def latlong_map(tmp_path_factory):
    """A small lat-long map with a bright patch, as a float EXR file."""
    shape = (32, 64)
    d = em.pixel_directions(shape, "latlong")
    image = 0.2 + np.maximum(d @ np.array([[0.5, 0.2, 0.1], [0.1, 0.4, 0.2], [0.3, 0.3, 0.9]]), 0)
    path = tmp_path_factory.mktemp("maps") / "sky.exr"
    write_exr(path, image.astype(np.float32))
    return path, read_image(path)


def test_prefilter_prints_the_table_and_writes_the_coefficient_file(latlong_map, tmp_path):
    path, image = latlong_map
    output = tmp_path / "coeffs.json"
    result = runner.invoke(app, ["prefilter", str(path), "-o", str(output), "--frame", "rh01"])
    assert result.exit_code == 0, result.output
    coeffs = np.asarray(pf.prefilter(image, format="latlong", frame="rh01"), np.float64)
    # the table shows each coefficient to 6 decimals
    for value in coeffs[:, 0]:
        assert f"{value:.6f}" in result.stdout
    stored, document = read_coefficients(output, with_document=True)
    np.testing.assert_allclose(stored, coeffs, rtol=1e-6)
    assert document["frame"] == "rh01"
    assert document["source"] == str(path)
    assert document["envmap_format"] == "latlong"
    assert document["command"] == f"invlight prefilter {path} --format auto --frame rh01 --order 2 -o {output}"
    assert np.asarray(document["irradiance_matrix"]).shape == (3, 4, 4)


def test_prefilter_writes_irradiance_reference_and_preview(latlong_map, tmp_path, monkeypatch):
    path, image = latlong_map
    monkeypatch.setenv("INVLIGHT_PROGRESS_AFTER", "0")  # progress from the start (default: after 2 s)
    irradiance, reference, preview = tmp_path / "E.exr", tmp_path / "ref.exr", tmp_path / "p.png"
    result = runner.invoke(
        app,
        ["prefilter", str(path), "--irradiance-map", str(irradiance), "--reference", str(reference),
         "--preview", str(preview), "--irradiance-size", "32x16", "--matrices"],
    )
    assert result.exit_code == 0, result.output
    E = read_image(irradiance)
    assert E.shape == (16, 32, 3)
    coeffs = pf.prefilter(image, format="latlong")
    np.testing.assert_allclose(E, pf.irradiance_map(coeffs, format="latlong", shape=(16, 32)), rtol=1e-5)
    brute = read_image(reference)
    np.testing.assert_allclose(brute, pf.brute_force_irradiance_map(image, format="latlong", shape=(16, 32)), rtol=1e-5)
    # the map's clamped-cosine lobes have l > 2 content: the 9-term irradiance is within 3 %
    # everywhere (measured 2.4 %), and on average within 1 %
    relative = np.abs(E - brute) / brute
    assert relative.max() < 0.03 and relative.mean() < 0.01
    assert preview.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "E = [n, 1]ᵀ M [n, 1]" in result.stdout and "M (B)" in result.stdout
    # stderr is not a terminal here: plain progress lines, the last at 100 % of the 16 × 32 normals
    progress = [line for line in result.stderr.splitlines() if line.startswith("brute-force irradiance: ")]
    assert progress and progress[-1].startswith("brute-force irradiance: 100% (512/512 normals), ")


@pytest.mark.parametrize(
    "arguments,message",
    [
        (["--format", "sphere"], "--format must be one of"),  # values the options do not take: exit 2
        (["--frame", "y-up"], "--frame must be one of"),
        (["--order", "3", "--matrices"], "--matrices needs --order 2"),
        (["--irradiance-size", "big"], "--irradiance-size must be WIDTHxHEIGHT"),
        (["--format", "angular"], "must be square"),
        (["-o", "/no/such/folder/c.json"], "/no/such/folder"),
    ],
)
def test_bad_input_is_one_line_and_exit_one(latlong_map, arguments, message):
    path, _ = latlong_map
    result = runner.invoke(app, ["prefilter", str(path), *arguments])
    usage = message.startswith(("--format must", "--frame must", "--irradiance-size must"))
    assert result.exit_code == (2 if usage else 1)
    assert message in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert "Traceback" not in result.output


def test_square_map_without_format_asks_for_it(tmp_path):
    path = tmp_path / "probe.exr"
    # A probe: light inside the disc, empty corners (a square with full corners is no probe).
    centres = 2 * (np.arange(16) + 0.5) / 16 - 1
    inside = np.hypot(centres[None, :], centres[:, None]) < 1
    write_exr(path, np.where(inside[..., None], 1.0, 0.0).astype(np.float32) * np.ones((16, 16, 3), np.float32))
    result = runner.invoke(app, ["prefilter", str(path)])
    assert result.exit_code == 1 and "--format angular" in result.stderr
    result = runner.invoke(app, ["prefilter", str(path), "--format", "angular"])
    assert result.exit_code == 0, result.output


def test_no_partial_output_on_failure(tmp_path):
    broken = tmp_path / "broken.exr"
    broken.write_bytes(b"v/1\x01" + b"\x00" * 20)  # EXR magic, then nothing
    output = tmp_path / "c.json"
    result = runner.invoke(app, ["prefilter", str(broken), "-o", str(output)])
    assert result.exit_code == 1 and "broken.exr" in result.stderr
    assert not output.exists()
    assert list(tmp_path.iterdir()) == [broken]


@pytest.mark.slow
def test_subprocess_run(latlong_map, tmp_path):
    path, image = latlong_map
    output = tmp_path / "c.npy"
    run = subprocess.run(
        [sys.executable, "-m", "invlight", "prefilter", str(path), "--order", "1", "-o", str(output)],
        capture_output=True, text=True, check=False,
    )
    assert run.returncode == 0, run.stderr
    np.testing.assert_allclose(np.load(output), pf.prefilter(image, format="latlong", order=1), rtol=1e-6)
    missing = subprocess.run(
        [sys.executable, "-m", "invlight", "prefilter", str(tmp_path / "none.exr")],
        capture_output=True, text=True, check=False,
    )
    assert missing.returncode == 1
    assert missing.stderr.strip().splitlines() == [f"invlight: error: {tmp_path / 'none.exr'}: no such file"]
