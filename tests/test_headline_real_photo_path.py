"""The headline real-photo path end to end, on a synthetic object with known lights:

    invlight fit photos/ normals.npy --colorspace linear --model directional --albedo estimate \
        --albedo-view 0,0,1 -o lights.json

A painted sphere (three paints) seen orthographically along +z under 12 distant lights, each
photo Lambertian plus a dielectric Blinn–Phong highlight (white, exponent 60) at the light's
mirror direction and a weak ambient: the joint estimator's white GGX lobe is *not* the lobe
that made the photos, nor is the ambient in its model (the robust loss takes what the model does
not explain). Checked: every photo's light direction against the truth, the intensities in the
estimate's gauge (relative to the first photo, as LCNet normalises them), the albedo map against
the true paints up to its scale, the joint estimator's note in every file, and that the Python API
gives the same lights.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import sphere_normals
from invlight.cli import app
from invlight.io import write_exr
from invlight.lights import Directional
from invlight.photos import AlbedoSettings, estimate_albedo

SIZE, PHOTOS = 48, 12
runner = CliRunner()


def sphere():
    """The sphere's normals, float64, its outer rim (x² + y² >= 0.97) left out."""
    return sphere_normals(SIZE, inside=0.97, dtype=np.float64)


def lights():
    polar = np.radians(np.linspace(20, 45, PHOTOS))
    azimuth = np.linspace(0, 2 * np.pi, PHOTOS, endpoint=False)
    directions = np.stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], -1)
    intensities = np.stack([np.linspace(2.0, 3.0, PHOTOS), np.linspace(2.2, 2.6, PHOTOS),
                            np.linspace(2.4, 1.8, PHOTOS)], -1)
    return directions, intensities


def paints(normals):
    albedo = np.empty(normals.shape[:2] + (3,))
    albedo[...] = (0.75, 0.6, 0.45)
    albedo[normals[..., 0] > 0.35] = (0.35, 0.5, 0.7)
    albedo[normals[..., 1] < -0.4] = (0.6, 0.25, 0.2)
    return albedo


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    normals = sphere()
    valid = np.any(normals != 0, axis=-1)
    albedo = paints(normals)
    directions, intensities = lights()
    view = np.array([0.0, 0.0, 1.0])
    flat = normals.reshape(-1, 3)
    folder = tmp_path_factory.mktemp("headline")
    (folder / "photos").mkdir()
    rng = np.random.default_rng(0)
    images = []
    for k in range(PHOTOS):
        params = {"directions": directions[k:k + 1], "intensities": intensities[k:k + 1],
                  "ambient": np.full((1, 3), 0.05)}
        diffuse = Directional(1).shade_numpy(params, flat).reshape(SIZE, SIZE, 3) * albedo
        half = directions[k] + view
        half /= np.linalg.norm(half)
        lit = np.maximum(flat @ directions[k], 0.0) > 0
        specular = (0.25 * np.maximum(flat @ half, 0.0) ** 60 * lit).reshape(SIZE, SIZE, 1) * intensities[k] / np.pi
        image = np.where(valid[..., None], diffuse + specular, 0.0)
        image = image + rng.normal(scale=0.002, size=image.shape) * valid[..., None]
        images.append(image.astype(np.float32))
        write_exr(folder / "photos" / f"photo_{k:02d}.exr", images[-1])
    np.save(folder / "normals.npy", normals.astype(np.float32))
    return folder, np.stack(images), normals.astype(np.float32), albedo, valid


def angle(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


@pytest.mark.slow  # the joint estimator's programs, twice (CLI and Python)
def test_the_headline_command_recovers_known_lights_albedo_and_reports_its_choices(capture):
    folder, images, normals, albedo, valid = capture
    result = runner.invoke(app, ["fit", str(folder / "photos"), str(folder / "normals.npy"), "--colorspace", "linear",
                                 "--model", "directional", "--albedo", "estimate", "--albedo-view", "0,0,1",
                                 "--albedo-out", str(folder / "albedo.npy"), "-o", str(folder / "lights.json")])
    assert result.exit_code == 0, result.output
    directions, intensities = lights()
    found, strengths = [], []
    for k in range(PHOTOS):
        document = json.loads((folder / f"lights_{k:03d}.json").read_text())
        light = [item for item in document["lights"] if item["type"] == "directional"]
        assert len(light) == 1
        found.append(light[0]["direction"])
        strengths.append(light[0]["intensity"])
        note = document["source"]["albedo"]
        assert note.startswith("estimate") and "white GGX lobe fitted jointly" in note
    errors = [angle(found[k], directions[k]) for k in range(PHOTOS)]
    assert np.mean(errors) < 1.5 and np.max(errors) < 3.0, errors
    # Intensities in the estimate's gauge: each channel relative to the first photo.
    relative_found = np.asarray(strengths) / np.asarray(strengths)[:1]
    relative_true = intensities / intensities[:1]
    assert np.max(np.abs(relative_found - relative_true)) < 0.05, relative_found
    # The albedo map: the true paints up to one scale per channel (the median ratio).
    estimated = np.load(folder / "albedo.npy")
    used = valid & np.all(estimated > 0, axis=-1)
    assert used.sum() > 0.8 * valid.sum()
    scale = np.median(albedo[used] / estimated[used], axis=0)
    assert np.median(np.abs(estimated[used] * scale - albedo[used]) / albedo[used]) < 0.03
    # The same estimate from Python: the joint estimator ran, its lobe found and its rounds reported.
    python = estimate_albedo(images, normals, model=Directional(1), settings=AlbedoSettings(view=(0, 0, 1)))
    reflectance = python.reflectance
    assert python.highlights is None and reflectance is not None and reflectance.specular > 0
    assert reflectance.rounds >= 1 and len(reflectance.objective) == reflectance.rounds + 1
    np.testing.assert_allclose(np.asarray(python.lighting.params["directions"])[:, 0], np.asarray(found), atol=2e-3)
