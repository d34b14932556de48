"""Synthetic datasets: deterministic bytes, read back by the readers ``invlight fit`` uses,
metadata complete enough to rebuild them, and consistent with their truth (within the paper's
bound of the 9-term model, since images are rendered by brute force)."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest

from invlight import geometry, synth
from invlight.io import read_coefficients
from invlight.errors import InvlightError
from invlight.io import read_image, read_image_with_info, read_normal_map
from invlight.irradiance import shade

SAMPLE = Path(__file__).resolve().parents[1] / "data_synth" / "sample"


def file_bytes(directory: Path) -> dict:
    return {str(path.relative_to(directory)): path.read_bytes()
            for path in sorted(directory.rglob("*")) if path.is_file()}


def read_dataset(directory: Path):
    """What invlight fit reads: images in sorted name order, normals, mask, truth."""
    paths = sorted((directory / "images").iterdir())
    images = [read_image(path) for path in paths]
    normals = read_normal_map(directory / "normals.npy")
    mask = read_image(directory / "mask.png", colorspace="linear")[..., 0] > 0 if (directory / "mask.png").exists() else None
    truth, document = read_coefficients(directory / "truth.json", with_document=True)
    return images, normals, mask, truth, document


def power(image, format):
    from invlight.envmap import solid_angles

    return np.einsum("hwc,hw->c", image.astype(np.float64), solid_angles(image.shape[:2], format))


SIZES = {"sphere": 40, "multiview": 32, "hard": 48, "sample": 32, "noisy": 40}


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("datasets")
    made = {}
    for recipe in synth.RECIPES:
        made[recipe] = synth.generate(recipe, root / recipe, seed=4, size=SIZES[recipe])
    return made


@pytest.mark.parametrize("recipe", synth.RECIPES)
def test_same_seed_gives_the_same_bytes(datasets, tmp_path, recipe):
    again = synth.generate(recipe, tmp_path / recipe, seed=4, size=SIZES[recipe])
    assert file_bytes(again) == file_bytes(datasets[recipe])


def test_another_seed_changes_the_noisy_and_the_randomised_recipes(datasets, tmp_path):
    for recipe in ("hard", "multiview", "noisy"):
        other = synth.generate(recipe, tmp_path / recipe, seed=5, size=SIZES[recipe])
        assert file_bytes(other)["images/view_000." + ("exr" if recipe == "multiview" else "png")] != \
            file_bytes(datasets[recipe])["images/view_000." + ("exr" if recipe == "multiview" else "png")]


@pytest.mark.parametrize("recipe", synth.RECIPES)
def test_datasets_read_back_with_the_fit_readers_and_match_their_truth(datasets, recipe):
    images, normals, mask, truth, document = read_dataset(datasets[recipe])
    assert document["recipe"] == recipe and document["seed"] == 4 and document["frame"] == "world"
    assert len(images) == len(document["cameras"]) == len(document["files"]["images"])
    if normals.ndim == 4:
        assert normals.shape[0] == len(images)
    per_image = normals if normals.ndim == 4 else [normals] * len(images)
    # The bundled map is the source, named by md5.
    assert document["envmap"]["md5"] == hashlib.md5(synth.bundled_envmap_path().read_bytes()).hexdigest()
    envmap, format, _ = synth.bundled_envmap()
    observed = np.asarray(document["observed_coefficients"])
    if recipe not in ("hard", "noisy"):
        from invlight.prefiltering import prefilter

        np.testing.assert_allclose(truth, np.asarray(prefilter(envmap, format=format)), rtol=1e-6, atol=1e-6)
        # Brute-force images vs the 9-term model of the truth: |Δ| <= 3/32 ∫ L dω / π (paper's
        # bound), mean relative error of the order of the paper's 1% (Venice: ~2%).
        bound = 3 / 32 * power(envmap, format) / math.pi
        valid = [np.linalg.norm(normal_map, axis=-1) > 0 for normal_map in per_image]
        values = np.concatenate([image[v] for image, v in zip(images, valid)])
        model = np.asarray(shade(observed, np.concatenate([n[v] for n, v in zip(per_image, valid)])))
        tolerance = 2e-3 * values if document["image_format"] == "exr-half" else 1e-6
        assert np.all(np.abs(values - model) <= bound + tolerance)
        assert np.mean(np.abs(values - model) / model) < 0.04
        assert all(np.all(image[~v] == 0) for image, v in zip(images, valid))
    else:
        assert mask is not None and mask.shape == normals.shape[:2]
        np.testing.assert_array_equal(mask, np.linalg.norm(normals, axis=-1) > 0)
        image, info = read_image_with_info(datasets[recipe] / "images" / "view_000.png")
        # 8-bit sRGB: 256 levels at most; highlights clipped (saturated pixels exist).
        assert len(np.unique(image)) <= 256
        assert info.saturated[mask].sum() > 0
        assert document["sensor"]["bit_depth"] == 8
        from invlight.prefiltering import prefilter

        bare = np.asarray(prefilter(envmap, format=format))
        if recipe == "hard":
            # The sun is part of the truth: L00 exceeds the bare map's.
            assert document["sun"]["pixels"] >= 1 and np.all(truth[0] > bare[0])
        else:
            # No outliers: the unsaturated pixels are the 9-term image of the observed
            # coefficients up to noise, quantisation and the model's ~2% truncation.
            np.testing.assert_allclose(truth, bare, rtol=1e-6, atol=1e-6)
            use = mask & ~info.saturated
            model = np.asarray(shade(observed, normals[use]))
            assert np.median(np.abs(image[use] - model) / model) < 0.05
            assert 0.005 < info.saturated[mask].mean() < 0.08  # about 3% (data_synth/README.md)


@pytest.mark.parametrize("recipe", ["sphere", "multiview", "hard", "noisy"])
def test_metadata_rebuilds_the_normals(datasets, recipe):
    _, normals, _, _, document = read_dataset(datasets[recipe])
    cameras = [geometry.camera_from_dict(c) for c in document["cameras"]]
    if document["object"]["kind"] == "analytic sphere":
        rebuilt = [geometry.sphere_normals(c, radius=document["object"]["radius"]).normals for c in cameras]
    else:
        mesh = geometry.primitive(document["object"]["primitive"], **document["object"]["parameters"])
        rebuilt = [geometry.render_normals(mesh, c).normals for c in cameras]
    np.testing.assert_array_equal(np.stack(rebuilt) if len(rebuilt) > 1 else rebuilt[0], normals)


def test_multiview_normals_cover_the_sphere(datasets):
    _, normals, _, _, _ = read_dataset(datasets["multiview"])
    seen = normals[np.linalg.norm(normals, axis=-1) > 0]
    probes = synth.fibonacci_directions(500)
    # Every direction has a pixel whose normal is within 15° (at 32 px per view).
    assert np.min(np.max(probes @ seen.T, axis=1)) > math.cos(math.radians(15))


def test_writer_refuses_to_clobber_and_leaves_nothing_behind(datasets, tmp_path):
    folder = tmp_path / "busy"
    folder.mkdir()
    (folder / "notes.txt").write_text("mine")
    dataset = synth.make_dataset("sphere", size=16)
    with pytest.raises(InvlightError, match="not empty"):
        synth.write_dataset(dataset, folder)
    with pytest.raises(InvlightError, match="not an invlight dataset"):
        synth.write_dataset(dataset, folder, overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["busy"]  # no staging folder left
    with pytest.raises(InvlightError, match="recipe must be one of"):
        synth.make_dataset("teapot")
    with pytest.raises(InvlightError, match="size"):
        synth.make_dataset("sphere", size=2)


def test_committed_sample_is_small_well_covered_and_consistent():
    total = sum(path.stat().st_size for path in SAMPLE.rglob("*") if path.is_file())
    assert total < 1_000_000
    images, normals, mask, truth, document = read_dataset(SAMPLE)
    assert len(images) == 4 and normals.shape == (4, 96, 96, 3) and mask is None
    assert document["envmap"]["name"] == "venice_sunset_1k.hdr"
    assert document["envmap"]["md5"] == "704548cc835be5bb43bbb280395869e7"  # ../shared/data/SOURCES.md
    seen = normals[np.linalg.norm(normals, axis=-1) > 0]
    probes = synth.fibonacci_directions(500)
    assert np.min(np.max(probes @ seen.T, axis=1)) > math.cos(math.radians(3))
    # The 9-term model of the truth explains the images to the paper's accuracy (~1-2%).
    relative = []
    for image, normal_map in zip(images, normals):
        valid = np.linalg.norm(normal_map, axis=-1) > 0
        model = np.asarray(shade(truth, normal_map[valid]))
        relative.append(np.abs(image[valid] - model) / model)
    assert np.mean(np.concatenate(relative)) < 0.03


@pytest.mark.shared_data
def test_sample_comes_from_the_shared_venice_map(shared_data):
    from invlight.io import read_envmap
    from invlight.prefiltering import brute_force_irradiance, prefilter

    path = shared_data / "envmaps" / "venice_sunset_1k.hdr"
    image, format = read_envmap(path)
    images, normals, _, truth, _ = read_dataset(SAMPLE)
    np.testing.assert_allclose(truth, np.asarray(prefilter(image, format=format)), rtol=1e-5, atol=1e-6)
    # 300 pixels of view 2, recomputed by brute force from the full map (half-float storage).
    valid = np.argwhere(np.linalg.norm(normals[2], axis=-1) > 0)
    chosen = valid[np.random.default_rng(0).choice(len(valid), 300, replace=False)]
    picked = normals[2][chosen[:, 0], chosen[:, 1]]
    expected = np.asarray(brute_force_irradiance(image, picked, format=format)) / math.pi
    np.testing.assert_allclose(images[2][chosen[:, 0], chosen[:, 1]], expected, rtol=1e-3)
    # And the bundled 128 x 64 map is its solid-angle-weighted 8 x 8 block average.
    bundled, _, _ = synth.bundled_envmap()
    np.testing.assert_allclose(bundled, synth.downsample_latlong(image, 8), rtol=1e-3, atol=1e-4)


def test_nine_term_renderer_gives_the_models_image_of_the_truth(tmp_path):
    clean = synth.make_dataset("sphere", size=32, renderer="nine-term")
    valid = np.linalg.norm(clean.normals, axis=-1) > 0
    observed = np.asarray(clean.metadata["observed_coefficients"])
    np.testing.assert_allclose(clean.images[0][valid], np.asarray(shade(observed, clean.normals[valid])),
                               rtol=1e-5, atol=1e-6)
    assert clean.metadata["renderer"] == "nine-term"
    # Through the sensor, the unsaturated residuals are shot noise + read noise + quantisation:
    # their spread matches sqrt(v / photons + read²) (quantisation adds < 10% at these levels).
    noisy = synth.make_dataset("noisy", size=64, renderer="nine-term", seed=3)
    settings = noisy.metadata["sensor"]
    exposed = np.asarray(shade(np.asarray(noisy.metadata["observed_coefficients"]), noisy.normals[noisy.mask]))
    values = noisy.images[0][noisy.mask]
    use = np.all(values < 0.95, axis=-1) & np.all(exposed > 0.05, axis=-1)
    predicted = np.sqrt(exposed[use] / settings["photons"] + settings["read_noise"] ** 2)
    normalised = (values[use] - exposed[use]) / predicted
    assert abs(normalised.mean()) < 0.1
    assert 0.9 < normalised.std() < 1.15
    with pytest.raises(InvlightError, match="renderer must be one of"):
        synth.make_dataset("sphere", renderer="raytraced")
