"""One result type for every light model (invlight.fit.FitResult): the same fields, the model's
parameters and their standard errors, the SH projection's standard errors for a nonlinear
model (delta method) checked against the spread over noise draws, reports by model."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from invlight.fit import FitResult, fit_lighting
from invlight.lights import SH, Directional

LIGHT = np.array([[0.3, 0.2, 0.93]]) / np.linalg.norm([0.3, 0.2, 0.93])
PARAMS = {"directions": LIGHT, "intensities": np.array([[2.0, 1.5, 1.0]]), "ambient": np.array([[0.3, 0.3, 0.3]])}


def scene(draws, noise=0.02, seed=0):
    rng = np.random.default_rng(seed)
    normals = rng.normal(size=(40, 40, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    clean = Directional(1).shade_numpy(PARAMS, normals.reshape(-1, 3)).reshape(40, 40, 3)
    images = clean[None] + rng.normal(scale=noise, size=(draws, 40, 40, 3))
    return images.astype(np.float32), normals.astype(np.float32)


@pytest.mark.slow  # the directional program compiles (~20 s on 2 loaded cores)
def test_every_model_returns_a_fit_result_with_the_same_fields_and_calibrated_errors():
    images, normals = scene(64)
    lights = fit_lighting(images, normals, model=Directional(1), per_image=True)
    sh = fit_lighting(images[0], normals)
    assert type(lights) is type(sh) is FitResult
    assert {f.name for f in dataclasses.fields(lights)} == {f.name for f in dataclasses.fields(sh)}
    assert set(sh.params) == {"coeffs"} and sh.param_errors["coeffs"] is sh.standard_errors
    assert set(lights.params) == set(lights.param_errors) == {"directions", "intensities", "ambient"}
    assert lights.params["directions"].shape == (64, 1, 3) and lights.param_errors["directions"].shape == (64, 1)
    assert lights.model == Directional(1) and sh.light_model == SH(2)
    # The SH projection's standard errors (delta method through the Gauss–Newton covariance)
    # against the spread of the coefficients over 64 noise draws: a ratio near 1 (sampling
    # error of a standard deviation from 64 draws: ~9%).
    ratio = np.mean(np.asarray(lights.standard_errors), axis=0) / np.std(np.asarray(lights.coeffs), axis=0)
    assert 0.75 < ratio.min() and ratio.max() < 1.3, ratio
    # The same for the direction itself, in degrees.
    truth = LIGHT[0]
    angles = np.degrees(np.arccos(np.clip(np.asarray(lights.params["directions"])[:, 0] @ truth, -1, 1)))
    direction_ratio = np.mean(np.asarray(lights.param_errors["directions"])) / np.sqrt(np.mean(angles**2))
    assert 0.75 < direction_ratio < 1.3
    # Reports by model: the lights' table, and a file entry that is the model's own.
    single = lights[0]
    assert str(single).startswith("directional lights") and "light 0: direction" in str(single)
    entry = single.lights()
    assert entry == Directional(1).entry({k: np.asarray(v) for k, v in single.params.items()},
                                         {k: np.asarray(v) for k, v in single.param_errors.items()})["lights"]
    assert single.statistics()["model"] == "directional" and sh.lights() == []
    assert "condition number" in str(sh) and sh.statistics()["verdict"] == sh.verdict()


def test_fit_program_is_the_program_fit_lighting_runs():
    from invlight.errors import InvlightError
    from invlight.fit import Huber, fit_program

    images, normals = scene(2)
    program, arguments = fit_program(images, normals, loss=Huber())
    ran, direct = program(*arguments), fit_lighting(images, normals, loss=Huber())
    np.testing.assert_array_equal(np.asarray(ran.coeffs), np.asarray(direct.coeffs))
    np.testing.assert_array_equal(np.asarray(ran.standard_errors), np.asarray(direct.standard_errors))
    with pytest.raises(InvlightError, match="SH model's in-memory fits"):
        fit_program(images, normals, model=Directional(1))
    with pytest.raises(TypeError, match="robust"):
        fit_program(images, normals, robust="huber")
