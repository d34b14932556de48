"""The streamed joint fit (``fit_lighting(chunks, None)``, ``invlight fit --stream``): the
in-memory fit's numbers from float64 normal equations accumulated chunk by chunk.

The oracle is the in-memory fit of the same data (float64: agreement to 1e-10 relative); small
problems, so that the in-memory reference compiles once per shape.
"""

from __future__ import annotations

import json

import jax
import numpy as np
import OpenEXR
import pytest
from typer.testing import CliRunner

import invlight as il
from invlight.cli import app
from invlight.errors import InvlightError
from invlight.fit import FitThresholds, Huber, Ridge, Selection, Solver, fit_lighting, fit_stream
from invlight.io import ImageStream, NpyMaps, write_exr

from helpers import design_numpy, multiview, random_lighting, render

FIELDS = ("coeffs", "standard_errors", "rms", "mean_value", "condition_number", "variance_inflation",
          "coverage_eigenvalues", "min_irradiance", "mean_irradiance")


@pytest.fixture(autouse=True)
def _no_persistent_cache(monkeypatch):
    # The CLI keeps compiled programs in ~/.cache; tests must not write there.
    monkeypatch.setenv("INVLIGHT_COMPILATION_CACHE", "")


@pytest.fixture(scope="module")
def data():
    """Six 16 × 16 views (float64) of a sphere under known lighting, with noise."""
    with jax.enable_x64(True):
        normals = multiview(16, np.float64)
        images = render(random_lighting(3, np.float64), normals)
    images += np.random.default_rng(0).normal(scale=0.02, size=images.shape)
    return images, normals


def assert_same(streamed, reference, rtol=1e-9):
    assert bool(streamed.success) and bool(reference.success)
    assert int(streamed.pixels_used) == int(reference.pixels_used)
    for name in FIELDS:
        np.testing.assert_allclose(np.asarray(getattr(streamed, name)), np.asarray(getattr(reference, name)),
                                   rtol=rtol, atol=1e-12, err_msg=name)


def chunks_of(size, *arrays):
    count = arrays[0].shape[0]
    return [tuple(a[i : i + size] for a in arrays) for i in range(0, count, size)]


@pytest.fixture(scope="module")
def references(data):
    """The in-memory fits the streamed ones must equal (one compilation each)."""
    images, normals = data
    clip = float(np.quantile(images[np.any(normals != 0, axis=-1)], 0.8))
    with jax.enable_x64(True):
        return {"plain": fit_lighting(images, normals),
                "clip": (clip, fit_lighting(images, normals, select=Selection(clip_level=clip)))}


def least_squares(images, normals, albedo=1.0, ridge=0.0, mask=True):
    """An independent oracle: numpy's (D̃ᵀD̃ + nλI) L = D̃ᵀ v per channel, D̃ = a D."""
    used = np.any(normals != 0, axis=-1) & mask
    design = design_numpy(normals[used])
    values = images[used]
    albedo = np.broadcast_to(albedo, images.shape)[used]
    coeffs = []
    for c in range(images.shape[-1]):
        weighted = design * albedo[:, c : c + 1]
        system = weighted.T @ weighted + ridge * len(values) * np.eye(9)
        coeffs.append(np.linalg.solve(system, weighted.T @ values[:, c]))
    return np.stack(coeffs, axis=-1)


@pytest.mark.parametrize("size", [1, 4, 6])
def test_stream_equals_the_in_memory_fit(data, references, size):
    images, normals = data
    with jax.enable_x64(True):
        streamed = fit_lighting(chunks_of(size, images, normals), None)
        # A one-shot generator is a stream too.
        generated = fit_lighting((chunk for chunk in chunks_of(size, images, normals)), None)
    assert streamed.coeffs.dtype == np.float64
    assert_same(streamed, references["plain"])
    assert_same(generated, references["plain"])


def test_stream_ridge_and_per_channel_albedo_equal_least_squares(data):
    images, normals = data
    colour = np.array([0.5, 0.7, 0.9])
    with jax.enable_x64(True):
        streamed = fit_stream(chunks_of(2, images * colour, normals), albedo=colour, priors=Ridge(1e-3))
        # One (H, W, 3) normal map shared by the images of a chunk.
        shared = fit_stream([(images[:1], normals[0]), (images[1:2], normals[1])])
    # The oracle's basis has the paper's 6-digit constants: agreement to ~1e-6.
    np.testing.assert_allclose(np.asarray(streamed.coeffs), least_squares(images * colour, normals, colour, 1e-3),
                               rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(shared.coeffs), least_squares(images[:2], normals[:2]), rtol=1e-5,
                               atol=1e-6)


def test_stream_of_masks_and_albedo_maps_equals_least_squares(data):
    images, normals = data
    rng = np.random.default_rng(1)
    mask = rng.random(images.shape[:3]) > 0.3
    albedo = rng.uniform(0.3, 0.9, size=images.shape)
    with jax.enable_x64(True):
        streamed = fit_lighting(chunks_of(2, images * albedo, normals, mask, albedo), None)
    np.testing.assert_allclose(np.asarray(streamed.coeffs), least_squares(images * albedo, normals, albedo, mask=mask),
                               rtol=1e-5, atol=1e-6)
    assert int(streamed.pixels_used) == int(np.sum(np.any(normals != 0, axis=-1) & mask))


def test_stream_clip_level_second_pass_equals_the_in_memory_fit(data, references):
    images, normals = data
    clip, reference = references["clip"]
    with jax.enable_x64(True):
        streamed = fit_lighting(chunks_of(1, images, normals), None, select=Selection(clip_level=clip))
    assert int(streamed.pixels_used) < int(references["plain"].pixels_used)  # the second pass dropped pixels
    assert_same(streamed, reference)
    with pytest.raises(InvlightError, match="second pass.*one-shot iterator"):
        fit_lighting(iter(chunks_of(1, images, normals)), None, select=Selection(clip_level=clip))


@pytest.mark.slow  # two compilations of the float64 loop
def test_compiled_chunk_sums_equal_the_numpy_ones(data):
    """Chunks above ``summed_pixels`` are summed by one compiled float64 loop (here with steps
    of 256 pixels), smaller ones in numpy: the same numbers."""
    images, normals = data
    rng = np.random.default_rng(4)
    mask = rng.random(images.shape[:3]) > 0.2
    albedo = rng.uniform(0.3, 0.9, size=images.shape)
    clip = float(np.quantile(images[np.any(normals != 0, axis=-1)], 0.8))
    compiled = FitThresholds(summed_pixels=100, sum_chunk=256)
    with jax.enable_x64(True):
        # (a constant albedo with a clip level: the compiled chunks' clip rule must include it)
        for chunks, options in [([(images, normals)], {}),
                                ([(images * albedo, normals, mask, albedo)], {"select": Selection(clip_level=clip)}),
                                ([(images * 0.5, normals)], {"select": Selection(clip_level=0.5 * clip), "albedo": 0.5})]:
            assert_same(fit_stream(chunks, solver=Solver(thresholds=compiled), **options), fit_stream(chunks, **options),
                        rtol=1e-12)


def test_bounded_sandwich_subsample(data):
    """Above ``sandwich_pixels`` used pixels a regular subsample (every 2^k-th) of at most twice
    that many is kept: the coefficients are unchanged, the standard errors a sampling estimate."""
    images, normals = data
    with jax.enable_x64(True):
        reference = fit_lighting(chunks_of(1, images, normals), None)
        small = fit_lighting(chunks_of(1, images, normals), None,
                             solver=Solver(thresholds=FitThresholds(sandwich_pixels=200)))
    np.testing.assert_allclose(np.asarray(small.coeffs), np.asarray(reference.coeffs), rtol=1e-12)
    # ~400 of 1200 pixels: a relative sampling error of the variances near 1/√400 per entry.
    ratio = np.asarray(small.standard_errors) / np.asarray(reference.standard_errors)
    assert np.all(np.abs(ratio - 1) < 0.35) and abs(np.median(ratio) - 1) < 0.1, ratio


def test_bad_chunks_are_named(data):
    images, normals = data
    good = (images[:1], normals[:1])
    cases = [
        ([good, (images[:1], normals[:1, :8])], "chunk 1: normals must be"),
        ([good, (images[:1, ..., :2], normals[:1])], "chunk 1: images have 2 channels"),
        ([good, (images[:2], normals[:2], np.ones((3, 16, 16), bool))], "chunk 1: mask must be"),
        ([good, ((images[:1] * 255).astype(np.uint8), normals[:1])], "chunk 1: images: got integer codes"),
        ([good, (images[:1], (normals[:1] + 1) / 2)], "chunk 1: normals"),
        ([good, images[:1]], "chunk 1: a chunk must be a tuple"),
        ([], "empty"),
    ]
    nan = images[1:2].copy()
    nan[0, 8, 8] = np.nan
    cases.append(([good, (nan, normals[1:2])], "chunk 1: 1 used pixels .* NaN or Inf"))
    for chunks, message in cases:
        with pytest.raises(InvlightError, match=message):
            fit_stream(chunks)
    # Options of other fits are refused by name; so are normals outside the chunks.
    with pytest.raises(InvlightError, match="does not take robust, per_image"):
        fit_lighting([good], None, loss=Huber(), per_image=True)
    with pytest.raises(InvlightError, match="normals come in the chunks"):
        fit_lighting([good], normals)


def test_npy_maps_reads_one_map_at_a_time(tmp_path, data):
    _, normals = data
    path = tmp_path / "normals.npy"
    np.save(path, normals.astype(np.float32))
    maps = NpyMaps(path)
    assert maps.shape == normals.shape and len(maps) == 6
    for index in (0, 5):
        np.testing.assert_array_equal(maps[index], normals[index].astype(np.float32))
    np.save(tmp_path / "fortran.npy", np.asfortranarray(normals))
    with pytest.raises(InvlightError, match="Fortran-ordered"):
        NpyMaps(tmp_path / "fortran.npy")
    (tmp_path / "short.npy").write_bytes(path.read_bytes()[:-100])
    with pytest.raises(InvlightError, match="truncated"):
        NpyMaps(tmp_path / "short.npy")


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """Four EXR views and their (4, 16, 16, 3) normals."""
    folder = tmp_path_factory.mktemp("stream")
    normals = multiview(16)[:4]
    images = render(random_lighting(5), normals)
    images += np.random.default_rng(2).normal(scale=0.01, size=images.shape).astype(np.float32)
    (folder / "images").mkdir()
    for index, image in enumerate(images):
        write_exr(folder / "images" / f"view_{index}.exr", image)
    np.save(folder / "normals.npy", normals)
    return folder


def test_image_stream_equals_read_fit_inputs(files):
    """The files read one at a time give the chunks of read_fit_inputs' arrays."""
    stream = ImageStream([files / "images"], files / "normals.npy")
    inputs = il.io.read_fit_inputs([files / "images"], files / "normals.npy")
    streamed = fit_lighting(stream, None)
    reference = fit_stream(chunks_of(1, inputs.images, inputs.normals))
    np.testing.assert_array_equal(np.asarray(streamed.coeffs), np.asarray(reference.coeffs))
    assert int(streamed.pixels_used) == int(reference.pixels_used) == int(np.sum(np.any(inputs.normals != 0, -1)))
    assert stream.encodings == ["linear"] * 4 and not stream.saturated_seen


def test_cli_stream_writes_the_in_memory_coefficients(files, tmp_path):
    runner = CliRunner()
    arguments = ["fit", str(files / "images"), str(files / "normals.npy")]
    plain = runner.invoke(app, arguments + ["-o", str(tmp_path / "plain.json")])
    streamed = runner.invoke(app, arguments + ["--stream", "-o", str(tmp_path / "stream.json")])
    assert plain.exit_code == 0 and streamed.exit_code == 0, streamed.output
    a, b = (json.loads((tmp_path / name).read_text()) for name in ("plain.json", "stream.json"))
    # float32 in memory (refined sums) against float64 sums of the same float32 data.
    np.testing.assert_allclose(b["coefficients"] if "coefficients" in b else il.read_coefficients(tmp_path / "stream.json"),
                               il.read_coefficients(tmp_path / "plain.json"), rtol=1e-4, atol=1e-5)
    assert b["fit"]["pixels_used"] == a["fit"]["pixels_used"]
    np.testing.assert_allclose(b["fit"]["standard_errors"], a["fit"]["standard_errors"], rtol=1e-3)
    assert b["fit"]["verdict"] == a["fit"]["verdict"]
    # Options a streamed fit cannot take: one line, exit 1, no output file.
    refused = runner.invoke(app, arguments + ["--stream", "--robust", "huber", "-o", str(tmp_path / "r.json")])
    assert refused.exit_code == 1 and "--robust does not work with --stream" in refused.output
    assert not (tmp_path / "r.json").exists()


def test_cli_stream_names_a_bad_file(files, tmp_path):
    folder = tmp_path / "images"
    folder.mkdir()
    for path in sorted((files / "images").iterdir()):
        (folder / path.name).write_bytes(path.read_bytes())
    image = il.io.read_image(folder / "view_2.exr")
    image[8, 8] = np.nan  # (invlight's writers refuse NaN: OpenEXR's own)
    OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage},
                 {"RGB": image}).write(str(folder / "view_2.exr"))
    result = CliRunner().invoke(app, ["fit", str(folder), str(files / "normals.npy"), "--stream",
                                      "-o", str(tmp_path / "c.json")])
    assert result.exit_code == 1 and "view_2.exr, map 2 of the normal map" in result.output
    assert "1 used pixels (valid normal, in the mask) are NaN or Inf" in result.output
    assert not (tmp_path / "c.json").exists()
    np.save(tmp_path / "three.npy", np.zeros((3, 16, 16, 3), np.float32))
    result = CliRunner().invoke(app, ["fit", str(folder), str(tmp_path / "three.npy"), "--stream",
                                      "-o", str(tmp_path / "c.json")])
    assert result.exit_code == 1 and "holds 3 normal maps for 4 images" in result.output


def test_cli_stream_clip_second_pass_equals_in_memory(files, tmp_path):
    """--clip with saturated pixels: a first pass finds them, then the clipped fit's two passes."""
    images = np.stack([il.io.read_image(p) for p in sorted((files / "images").iterdir())])
    normals = np.load(files / "normals.npy")
    clip = float(np.quantile(images[np.any(normals != 0, axis=-1)], 0.85))
    runner = CliRunner()
    arguments = ["fit", str(files / "images"), str(files / "normals.npy"), "--clip", str(clip)]
    plain = runner.invoke(app, arguments + ["-o", str(tmp_path / "plain.json")])
    streamed = runner.invoke(app, arguments + ["--stream", "-o", str(tmp_path / "stream.json")])
    assert plain.exit_code == 0 and streamed.exit_code == 0, streamed.output
    a, b = (json.loads((tmp_path / name).read_text()) for name in ("plain.json", "stream.json"))
    assert b["fit"]["pixels_used"] == a["fit"]["pixels_used"] < int(np.sum(np.any(normals != 0, axis=-1)))
    np.testing.assert_allclose(il.read_coefficients(tmp_path / "stream.json"),
                               il.read_coefficients(tmp_path / "plain.json"), rtol=1e-4, atol=1e-5)
