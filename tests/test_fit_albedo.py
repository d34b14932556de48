"""invlight.photos.estimate_albedo: one albedo map shared by several lightings of a view.

Checks: a piecewise-constant albedo (patches of three colours on a sphere) is recovered to 1%
(up to its per-channel scale) from 6 exact renders under different SH lightings, and each
image's lighting with it; the naive estimate (no smooth-factor gauge) is not (the degeneracy the
method exists for); the CLI's --albedo estimate writes one coefficient file per image and the map
(--albedo-out, EXR) equal to the library's; bad options are one clear line. The SH model is
used (linear light steps: the whole file compiles a handful of small programs); the
directional model's light step is the tested ``model="directional"`` fit.
"""

from __future__ import annotations

import re

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import sphere_normals
import invlight as il
from invlight.cli import app
from invlight.errors import InvlightError
from invlight.fit import fit_lighting
from invlight.photos import AlbedoResult, AlbedoSettings, estimate_albedo
from invlight.io import read_image, write_exr
from invlight.sh import sh_basis

SIZE = 40
runner = CliRunner()


@pytest.fixture(autouse=True)
def _no_persistent_cache(monkeypatch):
    monkeypatch.setenv("INVLIGHT_COMPILATION_CACHE", "")


def sphere():
    return sphere_normals(SIZE)


@pytest.fixture(scope="module")
def scene():
    """(images (6, H, W, 3) float32, normals, true albedo (H, W, 3), lighting (6, 9, 3))."""
    normals = sphere()
    rows, columns = np.mgrid[0:SIZE, 0:SIZE]
    albedo = np.empty((SIZE, SIZE, 3))
    albedo[...] = (0.8, 0.6, 0.5)
    albedo[(rows // 10 + columns // 10) % 2 == 1] = (0.4, 0.5, 0.6)
    albedo[(rows > 24) & (columns > 12) & (columns < 28)] = (0.7, 0.3, 0.2)
    lightings = []
    for k in range(6):
        polar, azimuth = np.radians(15 + 5 * k), 2 * np.pi * k / 6
        direction = np.array([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)])
        coeffs = np.outer(np.asarray(sh_basis(direction, order=2)), [3.0, 2.5, 2.0 + 0.1 * k])
        coeffs[0] += 0.3  # a constant sky
        lightings.append(coeffs)
    valid = np.any(normals != 0, axis=-1)
    images = np.stack([np.where(valid[..., None], np.asarray(il.shade(c.astype(np.float32), normals)) * albedo, 0.0)
                       for c in lightings]).astype(np.float32)
    return images, normals, albedo, np.stack(lightings)


@pytest.fixture(scope="module")
def estimate(scene):
    images, normals, _, _ = scene
    return estimate_albedo(images, normals)


@pytest.fixture(scope="module")
def per_pixel_estimate(scene):
    images, normals, _, _ = scene
    return estimate_albedo(images, normals, settings=AlbedoSettings(regions=0))


def relative_albedo_error(estimated, truth, used):
    """max |â/a − 1| over the used pixels after the best per-channel scale (the unobservable one)."""
    ratio = estimated[used] / truth[used]
    return float(np.max(np.abs(ratio / np.median(ratio, axis=0) - 1)))


def test_piecewise_constant_albedo_is_recovered_to_one_percent(scene, estimate):
    images, normals, albedo, lightings = scene
    assert isinstance(estimate, AlbedoResult)
    used = estimate.used
    # The map's pixels: every valid normal has an estimate except a rim lit in fewer than 3
    # images at ≥ 0.3 × the peak shading (invlight.fit._albedo_map), 0 in the map and counted.
    valid = np.any(normals != 0, axis=-1)
    assert not np.any(used & ~valid) and 0 < estimate.unestimated == np.sum(valid & ~used) < 0.1 * valid.sum()
    assert np.all(estimate.albedo[~used] == 0)
    assert relative_albedo_error(estimate.albedo, albedo, used) < 0.01
    # The scale is fixed as said: mean 1 per channel over the used pixels.
    np.testing.assert_allclose(estimate.albedo[used].mean(axis=0), 1.0, rtol=1e-9)
    assert estimate.lighting.scale_ambiguous and estimate.converged
    # Each image's lighting, times the albedo's per-channel scale (mean true albedo).
    coeffs = np.asarray(estimate.coeffs, np.float64)
    truth = lightings * albedo[used].mean(axis=0)
    assert coeffs.shape == (6, 9, 3)
    assert np.max(np.abs(coeffs - truth)) < 0.02 * np.max(np.abs(truth))


def test_per_pixel_estimate_needs_the_gauge_of_the_smooth_factor(scene, per_pixel_estimate):
    # regions=0: a free albedo per pixel in the light steps. With the smooth factor g(n) fixed
    # by sparse gradients it is recovered to 1% (measured 0.2%); the naive estimate
    # (gauge_order 0) drifts along the near-degenerate direction albedo × g(n) (measured 5.6%).
    images, normals, albedo, _ = scene
    gauged = per_pixel_estimate
    naive = estimate_albedo(images, normals, settings=AlbedoSettings(regions=0, gauge_order=0, iterations=6))
    assert gauged.regions is None
    gauged_error = relative_albedo_error(gauged.albedo, albedo, gauged.used)
    assert gauged_error < 0.01
    assert relative_albedo_error(naive.albedo, albedo, naive.used) > 3 * gauged_error


def test_regions_lie_within_one_paint(scene, estimate):
    # The default light steps use 8 k-means regions of the albedo: with three paints each region
    # must lie within one (then the region-constant albedo is exact, hence the 1% above).
    _, normals, albedo, _ = scene
    used, labels = np.any(normals != 0, axis=-1), estimate.regions  # regions: every pixel the fit used
    assert labels.shape == used.shape and np.all(labels[~used] == -1) and np.all(labels[used] >= 0)
    for label in np.unique(labels[used]):
        paints = np.unique(albedo[labels == label].round(6), axis=0)
        assert len(paints) == 1, (label, paints)


def test_segments_keep_a_paints_outlier_pixels_in_its_region():
    # The regions' labelling alone (no fit: milliseconds). Two paints split by a line across a
    # smooth ramp of the albedo, and 8% of the pixels brightened 1.8× (a highlight's residue in a
    # per-pixel estimate): a dark-paint pixel × 1.8 is as bright as the light paint, so k-means of
    # single pixels puts it there (measured 96.1% of pixels in their paint's region); a
    # Felzenszwalb segment is a connected patch, so the outliers take their patch's label
    # (measured 99.6%).
    from invlight.photos.regions import albedo_regions

    c = (np.arange(SIZE) + 0.5) / SIZE * 2 - 1
    x, y = np.meshgrid(c, -c)
    used = x * x + y * y < 1
    index = np.flatnonzero(used.ravel())
    dark = (x + 0.5 * y > 0.1)[used]
    albedo = np.where(dark, 0.55, 1.0)[:, None] * np.array([1.0, 0.9, 0.8]) * np.exp(0.15 * x[used])[:, None]
    albedo = albedo * np.where(np.random.default_rng(3).random(dark.size) < 0.08, 1.8, 1.0)[:, None]

    def purity(labels):
        """Fraction of pixels whose region's majority paint is their own."""
        return sum(max(np.sum(dark[labels == k]), np.sum(~dark[labels == k])) for k in np.unique(labels)) / dark.size

    segments = albedo_regions(albedo, 2, "segments", used, index)
    kmeans = albedo_regions(albedo, 2, "kmeans", used, index)
    assert segments.shape == (index.size,) and set(np.unique(segments)) == {0, 1}
    assert purity(segments) > 0.99
    assert purity(kmeans) < 0.97


@pytest.mark.parametrize("suffix", [".exr", ".npy"])
def test_cli_writes_one_file_per_image_and_the_albedo_map_that_albedo_reads(scene, estimate, per_pixel_estimate,
                                                                            tmp_path, suffix):
    # Round trip: every format --albedo-out writes is read back by --albedo FILE: the CLI's fit
    # of photo 0 with that map known is the library's fit with the map in memory. The .npy case
    # also passes --albedo-regions 0: the library's regions=0 estimate.
    images, normals, _, _ = scene
    (tmp_path / "images").mkdir()
    for index, image in enumerate(images):
        write_exr(tmp_path / "images" / f"photo_{index}.exr", image)
    np.save(tmp_path / "normals.npy", normals)
    albedo_file = tmp_path / f"albedo{suffix}"
    regions = ["--albedo-regions", "0"] if suffix == ".npy" else []
    estimate = per_pixel_estimate if suffix == ".npy" else estimate
    result = runner.invoke(app, ["fit", str(tmp_path / "images"), str(tmp_path / "normals.npy"), "--albedo",
                                 "estimate", *regions, "--albedo-out", str(albedo_file), "-o",
                                 str(tmp_path / "c.json")])
    assert result.exit_code == 0, result.output
    written = np.load(albedo_file) if suffix == ".npy" else np.asarray(read_image(albedo_file), np.float64)
    np.testing.assert_allclose(written, estimate.albedo, rtol=1e-5, atol=1e-6)
    for index in range(6):
        coeffs, document = il.read_coefficients(tmp_path / f"c_{index:03d}.json", with_document=True)
        np.testing.assert_allclose(coeffs, np.asarray(estimate.coeffs[index]), rtol=1e-4, atol=1e-5)
        assert document["source"]["albedo"].startswith("estimate")
        assert f"{estimate.unestimated} used pixels without an estimate (0 in the map)" in document["source"]["albedo"]
    result = runner.invoke(app, ["fit", str(tmp_path / "images" / "photo_0.exr"), str(tmp_path / "normals.npy"),
                                 "--albedo", str(albedo_file), "-o", str(tmp_path / "known.json")])
    assert result.exit_code == 0, result.output
    known = il.read_coefficients(tmp_path / "known.json")
    library = np.asarray(fit_lighting(images[0], normals, albedo=estimate.albedo.astype(np.float32)).coeffs)
    np.testing.assert_allclose(known, library, rtol=1e-4, atol=1e-5)
    # Close to the estimate's own light (fitted with the region-constant albedo, not this map).
    assert np.max(np.abs(known - np.asarray(estimate.coeffs[0]))) < 0.01 * np.max(np.abs(known))


@pytest.mark.parametrize("array, message", [
    (np.ones((SIZE, SIZE, 2), np.float32), "must be .H, W. or .H, W, 3. numbers"),
    (np.full((SIZE, SIZE, 3), -1.0), "are negative, NaN or Inf"),
    (np.ones((SIZE + 1, SIZE, 3)), "map is 40.41 pixels"),
])
def test_bad_albedo_npy_is_one_line_naming_the_file(scene, tmp_path, array, message):
    images, normals, _, _ = scene
    write_exr(tmp_path / "one.exr", images[0])
    np.save(tmp_path / "normals.npy", normals)
    np.save(tmp_path / "albedo.npy", array)
    result = runner.invoke(app, ["fit", str(tmp_path / "one.exr"), str(tmp_path / "normals.npy"), "--albedo",
                                 str(tmp_path / "albedo.npy"), "-o", str(tmp_path / "c.json")])
    assert result.exit_code == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "albedo" in lines[0], result.stderr
    assert re.search(message, lines[0]), lines[0]
    assert not (tmp_path / "c.json").exists()


@pytest.mark.parametrize("arguments, message", [
    (["--albedo-out", "{root}/a.exr"], "--albedo-out needs --albedo estimate"),
    (["--albedo", "estimate", "--albedo-out", "{root}/a.png"], "must end in .exr or .npy"),
    (["--albedo", "estimate"], "needs N >= 2 images"),
    (["--albedo-regions", "3"], "--albedo-regions needs --albedo estimate"),
    (["--albedo", "estimate", "--albedo-regions", "-1"], "--albedo-regions must be an integer >= 0"),
    (["--albedo-view", "0,0,1"], "--albedo-view needs --albedo estimate"),
    (["--albedo", "estimate", "--albedo-view", "0,1"], "--albedo-view must be three numbers x,y,z"),
    (["--albedo", "estimate", "--albedo-view", "0,0,0"], "--albedo-view must be a unit direction"),
    (["--albedo", "estimate", "--albedo-view", "0,0,2"], "--albedo-view must be a unit direction x,y,z (e.g. 0,0,1); got '0,0,2' (length 2)"),
])
def test_bad_cli_options_give_one_line_and_no_output(scene, tmp_path, arguments, message):
    images, normals, _, _ = scene
    inputs = tmp_path / "inputs"
    inputs.mkdir()
    write_exr(inputs / "one.exr", images[0])
    np.save(inputs / "normals.npy", normals)
    out = tmp_path / "out"
    out.mkdir()
    arguments = [a.format(root=out) for a in arguments]
    result = runner.invoke(app, ["fit", str(inputs / "one.exr"), str(inputs / "normals.npy"), *arguments,
                                 "-o", str(out / "c.json")])
    assert result.exit_code != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("invlight: error:") and message in lines[0], result.stderr
    assert list(out.iterdir()) == []


def test_bad_library_options_are_invlight_errors(scene):
    images, normals, _, _ = scene
    with pytest.raises(InvlightError, match=r"fit_lighting\(albedo=...\) takes a number, an array or Albedo"):
        fit_lighting(images, normals, albedo="guess")
    with pytest.raises(InvlightError, match="invlight.photos.estimate_albedo"):
        fit_lighting(images, normals, albedo="estimate")
    with pytest.raises(TypeError, match="smooth"):
        AlbedoSettings(smooth=1)
    with pytest.raises(InvlightError, match="one .H, W, 3. normal map"):
        estimate_albedo(images, np.broadcast_to(normals, images.shape))
    with pytest.raises(InvlightError, match=r"AlbedoSettings\(gauge_order=...\) must be an integer from 0 to 4; got 9"):
        AlbedoSettings(gauge_order=9)
    with pytest.raises(InvlightError, match=r"AlbedoSettings\(regions=...\) must be an integer >= 0; got -1"):
        AlbedoSettings(regions=-1)
    with pytest.raises(InvlightError, match="segmentation=.... must be one of kmeans, segments; got 'slic'"):
        AlbedoSettings(segmentation="slic")
    with pytest.raises(InvlightError, match=r"settings=...\) takes AlbedoSettings"):
        estimate_albedo(images, normals, settings={"regions": 1})
    with pytest.raises(InvlightError, match=r"fit_lighting\(model=...\) takes SH or Directional"):
        estimate_albedo(images, normals, model="directional")
    bad = images.copy()
    bad[0, SIZE // 2, SIZE // 2, 0] = np.nan
    with pytest.raises(InvlightError, match="NaN or Inf"):
        estimate_albedo(bad, normals)


def test_no_pixel_with_an_estimate_is_an_error_not_an_empty_map(scene):
    # Shading within 0.1% of its image's peak in all 6 images (lights 15-40 deg apart): no pixel.
    images, normals, _, _ = scene
    with pytest.raises(InvlightError, match="no pixel has an albedo estimate"):
        estimate_albedo(images, normals, settings=AlbedoSettings(min_shading=0.999, min_observations=6, iterations=1))
