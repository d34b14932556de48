"""``fit_lighting(..., exposure="per-image")``: a gain per image of a joint fit.

One small float64 problem (six 10 × 10 views of a sphere, an albedo map, a mask) serves most
tests, so that its program compiles once: gains ×0.3–3 recovered, unit gains against the plain
joint fit (numpy least squares), standard errors against Monte Carlo, gradients against
central differences, and gains that are unobservable. The command line's test is also the
robust one (float32, Cauchy, outliers); the bad options follow.
"""

from __future__ import annotations

import functools
import json

import jax
import numpy as np
import pytest
from typer.testing import CliRunner

import invlight as il
from invlight.cli import app
from invlight.errors import InvlightError
from invlight.fit import NonNegative, Solver, fit_lighting
from invlight.io import read_coefficients, read_exposure, write_image
from invlight.lights import Directional

from helpers import design_numpy, directional_derivatives, multiview, random_lighting, render

GAINS = np.array([1.0, 0.3, 3.0, 0.7, 2.0, 1.4])
NOISE = 0.005
SIZE = 10


@functools.lru_cache(maxsize=None)
def scene():
    """Six views of a sphere (N, H, W, 3), the lighting, an albedo map (H, W) and the used pixels."""
    normals = multiview(SIZE, np.float64)
    truth = random_lighting(7, np.float64)
    albedo = np.random.default_rng(99).uniform(0.5, 1.0, (SIZE, SIZE))
    inside = np.linalg.norm(normals, axis=-1) > 0
    with jax.enable_x64(True):  # cached: rendered in float64 whoever asks first
        clean = np.stack([render(truth, n, albedo=albedo[..., None]) for n in normals])
    return clean, normals, albedo, truth, inside


def problem(seed=0, gains=GAINS, noise=NOISE):
    """The scene's views, each times its gain, plus Gaussian noise of σ = ``noise`` on used pixels."""
    clean, normals, albedo, truth, inside = scene()
    rng = np.random.default_rng(seed)
    images = clean * np.asarray(gains)[:, None, None, None] + noise * rng.standard_normal(clean.shape) * inside[..., None]
    return images, normals, albedo, truth, inside


def fit(images, normals, albedo, mask, **options):
    return fit_lighting(images, normals, albedo=albedo, mask=mask, exposure="per-image", **options)


def test_gains_of_0_3_to_3_are_recovered_to_half_a_percent():
    with jax.enable_x64(True):
        images, normals, albedo, truth, inside = problem()
        result = fit(images, normals, albedo, inside)
        assert bool(result.success), result.message
        gains = np.asarray(result.exposure)
        assert gains[0] == 1.0
        np.testing.assert_allclose(gains, GAINS, rtol=5e-3)
        # The lighting, at image 0's exposure, within 4 of its (joint) standard errors.
        errors = np.asarray(result.standard_errors)
        assert np.all(np.abs(np.asarray(result.coeffs) - truth) < 4 * errors + 1e-12)
        assert np.all(np.asarray(result.exposure_linked))
        assert "exposure gains: 0 1 (reference), 1 0.3" in result.summary()
        assert "exposure per image" in result.verdict()
        # Noiseless: the linear start is exact, so is the fit.
        exact = fit(*problem(noise=0.0)[:3], inside)
        np.testing.assert_allclose(np.asarray(exact.exposure), GAINS, rtol=1e-9)
        np.testing.assert_allclose(np.asarray(exact.coeffs), truth, atol=1e-9)


def plain_joint_fit(images, normals, albedo, inside):
    """The plain joint fit (one shared exposure) in numpy: least squares on the design built from
    the paper (helpers.design_numpy), per channel, and its homoscedastic standard errors."""
    rows = design_numpy(normals[inside]) * np.broadcast_to(albedo, inside.shape)[inside][:, None]
    values = images[inside]  # (P, 3)
    coeffs, *_ = np.linalg.lstsq(rows, values, rcond=None)
    residuals = values - rows @ coeffs
    variance = np.sum(residuals**2, axis=0) / (len(rows) - 9)
    errors = np.sqrt(np.diag(np.linalg.inv(rows.T @ rows))[:, None] * variance[None, :])
    return coeffs, errors


def test_unit_gains_give_the_plain_joint_fit():
    with jax.enable_x64(True):
        ones = np.ones(6)
        exact, normals, albedo, truth, inside = problem(gains=ones, noise=0.0)
        joint = fit(exact, normals, albedo, inside)
        np.testing.assert_allclose(np.asarray(joint.exposure), ones, atol=1e-10)
        # (The oracle's basis has the paper's printed 6-digit constants: agreement to 1e-5.)
        np.testing.assert_allclose(np.asarray(joint.coeffs), plain_joint_fit(exact, normals, albedo, inside)[0],
                                   rtol=1e-5, atol=1e-6)
        # With noise: gains within 4 standard errors of 1, and the lighting within 3 standard
        # errors of the plain fit's: both are unbiased, the plain one efficient when the gains
        # are 1, so their difference has variance var(joint) − var(plain) < var(joint) (Hausman).
        noisy = problem(seed=3, gains=ones)[0]
        plain, plain_errors = plain_joint_fit(noisy, normals, albedo, inside)
        joint = fit(noisy, normals, albedo, inside)
        gains, gain_errors = np.asarray(joint.exposure), np.asarray(joint.exposure_errors)
        assert np.all(np.abs(gains[1:] - 1) < 4 * gain_errors[1:])
        joint_errors = np.asarray(joint.standard_errors)
        assert np.all(np.abs(np.asarray(joint.coeffs) - plain) < 3 * joint_errors)
        # The gains trade scale with the light's brightness: L00 is less certain than with known
        # gains; the other coefficients' errors are about the same (noise is homoscedastic here).
        assert np.all(joint_errors[0] > 1.5 * plain_errors[0])
        np.testing.assert_allclose(joint_errors[1:], plain_errors[1:], rtol=0.25)


def test_standard_errors_match_monte_carlo():
    """The reported (sandwich) standard errors of the gains and of L00 against the spread of
    the estimates over 80 independent noise draws (sampling error of that spread ≈ 8%)."""
    with jax.enable_x64(True):
        draws = []
        reported = []
        for seed in range(80):
            images, normals, albedo, _, inside = problem(seed=100 + seed)
            result = fit(images, normals, albedo, inside)
            draws.append(np.concatenate([np.asarray(result.exposure)[1:], np.asarray(result.coeffs)[0]]))
            reported.append(np.concatenate([np.asarray(result.exposure_errors)[1:],
                                            np.asarray(result.standard_errors)[0]]))
        spread = np.std(np.array(draws), axis=0, ddof=1)
        mean_reported = np.mean(np.array(reported), axis=0)
        np.testing.assert_allclose(mean_reported, spread, rtol=0.3)
        # Spread of the draws about the truth: no bias beyond a third of a standard error.
        bias = np.abs(np.mean(np.array(draws), axis=0)[:5] - GAINS[1:])
        assert np.all(bias < 0.35 * spread[:5])


def test_gradients_with_respect_to_the_images_match_central_differences():
    with jax.enable_x64(True):
        images, normals, albedo, _, inside = problem()
        rng = np.random.default_rng(5)
        weights_gain = rng.normal(size=6)
        weights_light = rng.normal(size=(9, 3))

        def loss(values):
            result = fit(values, normals, albedo, inside)
            return jax.numpy.sum(result.exposure * weights_gain) + jax.numpy.sum(result.coeffs * weights_light)

        gradient = np.asarray(jax.jit(jax.grad(loss))(images))  # one program: half the compile time
        assert np.all(np.isfinite(gradient))
        assert np.all(gradient[~inside] == 0)  # unused pixels do not enter
        direction = rng.normal(size=images.shape) * inside[..., None]
        analytic, numeric = directional_derivatives(loss, [images], 0, gradient, direction, step=1e-5)
        assert analytic == pytest.approx(numeric, rel=1e-5)


def test_gains_of_images_that_share_no_normals_are_said_to_be_unobservable():
    """Image 0 keeps its normals within 53° of +x, image 1 within 53° of −x, the others
    |x| < 0.2: no 30° cell is shared with image 0, so no gain but its own is observable."""
    with jax.enable_x64(True):
        images, normals, albedo, _, inside = problem()
        x = normals[..., 0]
        mask = inside.copy()
        mask[0] &= x[0] > 0.6
        mask[1] &= x[1] < -0.6
        mask[2:] &= np.abs(x[2:]) < 0.2
        result = fit(images, normals, albedo, mask)
        assert np.asarray(result.exposure_linked).tolist() == [True] + [False] * 5
        assert np.all(np.isfinite(np.asarray(result.exposure_errors)))
        assert np.all(np.isfinite(np.asarray(result.exposure)))
        assert "gains of images 1, 2, 3, 4, 5 are unobservable" in result.verdict()
        # An image without any used pixel has no gain at all: an error naming it.
        mask[3] = False
        with pytest.raises(InvlightError, match="image 3 has no usable pixel"):
            fit(images, normals, albedo, mask)


def test_options_the_exposure_does_not_combine_with_are_refused():
    images, normals, _, _, _ = problem()
    cases = [
        (dict(exposure="per-frame"), "exposure must be one of shared, per-image"),
        (dict(exposure="per-image", per_image=True), "use one or the other"),
        (dict(exposure="per-image", model=Directional()), r"model=Directional\(\.\.\.\) does not take exposure"),
        (dict(exposure="per-image", priors=NonNegative()), r"not supported with priors=NonNegative\(\)"),
        (dict(exposure="per-image", solver=Solver(method="levenberg-marquardt")),
         r"not supported with Solver\(method='levenberg-marquardt'\)"),
    ]
    for options, message in cases:
        with pytest.raises(InvlightError, match=message):
            fit_lighting(images, normals, **options)


runner = CliRunner()


@pytest.fixture(autouse=True)
def _no_persistent_cache(monkeypatch):
    monkeypatch.setenv("INVLIGHT_COMPILATION_CACHE", "")


def test_command_line_writes_the_exposure_entry_and_a_robust_fit_ignores_outliers(tmp_path):
    """float32 EXR views with gains ×0.4–2.5 and 3% highlights (+1, values ≈ 0.3–3): a Cauchy
    fit (the robust test of this file: one compiled program for both) recovers the gains."""
    truth = random_lighting(40).astype(np.float64)
    normals = multiview(16)[[0, 2, 4, 5]]
    gains = [1.0, 0.4, 2.5, 1.3]
    inside = np.linalg.norm(normals, axis=-1) > 0
    highlights = (np.random.default_rng(8).random(inside.shape) < 0.03) & inside
    (tmp_path / "images").mkdir()
    for index, (image, gain) in enumerate(zip(render(truth.astype(np.float32), normals), gains)):
        image = image * np.float32(gain) + np.float32(1.0) * highlights[index][..., None]
        write_image(tmp_path / "images" / f"view_{index}.exr", image)
    np.save(tmp_path / "normals.npy", normals)
    output = tmp_path / "c.json"
    result = runner.invoke(app, ["fit", str(tmp_path / "images"), str(tmp_path / "normals.npy"), "-o", str(output),
                                 "--exposure", "per-image", "--robust", "cauchy", "--residuals", str(tmp_path / "r.exr"),
                                 "--report", str(tmp_path / "report.html")])
    assert result.exit_code == 0, result.output
    coeffs, document = read_coefficients(output, with_document=True)
    entry = read_exposure(output, document)
    assert entry["images"] == [f"view_{i}.exr" for i in range(4)] and entry["reference"] == "view_0.exr"
    # Least squares on these images is 3.2% off in the gains and 0.12 in the coefficients
    # (measured); the Cauchy fit is exact to float32 rounding.
    np.testing.assert_allclose(entry["gains"], gains, rtol=1e-4)
    assert entry["standard_errors"][0] == 0 and np.all(entry["standard_errors"] >= 0)
    assert entry["linked"].tolist() == [True] * 4
    np.testing.assert_allclose(coeffs, truth, atol=1e-3)
    fit_entry = document["fit"]
    assert fit_entry["fallback"] == "none" and 0.01 < max(fit_entry["outlier_fraction"]) < 0.1
    assert fit_entry["exposure_gains"] == entry["gains"].tolist()
    assert "exposure gains: view_0.exr 1 (reference), view_1.exr 0.4" in result.stdout
    assert "--exposure per-image" in document["command"]
    # The residuals are those of g_i a E/π: near zero but at the highlights.
    residuals = il.io.read_image(tmp_path / "r.exr")
    clean = np.concatenate(list(inside & ~highlights), axis=1)
    assert float(np.median(np.abs(residuals[clean]))) < 1e-2 * float(np.max(gains))
    assert float(np.min(np.max(residuals, axis=-1)[np.concatenate(list(highlights), axis=1)])) > 0.5
    # The report shows each photo at the reference exposure, named so.
    page = (tmp_path / "report.html").read_text()
    data = json.loads(page.split('id="invlight-data">', 1)[1].split("</script>", 1)[0])
    assert [photo["name"] for photo in data["photos"]] == ["view_0.exr", "view_1.exr ÷ gain 0.4", "view_2.exr ÷ gain 2.5",
                                                           "view_3.exr ÷ gain 1.3"]

    # A malformed entry is refused by the reader, naming the key.
    for key, value, message in [("gains", [1.0, 0.4], "exposure.gains must be 4 numbers"),
                                ("gains", [2.0, 0.4, 2.5, 1.3], r"exposure.gains\[0\] must be 1"),
                                ("standard_errors", [0, -1, 0, 0], "must be >= 0"),
                                ("images", "view_0.exr", "non-empty list of image names")]:
        bad = dict(document, per_image_exposure=dict(document["per_image_exposure"], **{key: value}))
        path = tmp_path / "bad.json"
        path.write_text(json.dumps(bad))
        with pytest.raises(InvlightError, match=message):
            read_coefficients(path)


@pytest.mark.parametrize("extra, message, code", [
    (["--exposure", "per-image", "--per-image"], "does not combine with --per-image", 1),
    (["--exposure", "per-image", "--model", "directional"], "not supported with --model directional", 1),
    (["--exposure", "sometimes"], "--exposure", 2),  # a value the option does not take: a usage error
])
def test_command_line_bad_exposure_options_give_one_line(tmp_path, extra, message, code):
    normals = multiview(8)[:2]
    (tmp_path / "images").mkdir()
    for index in range(2):  # refused before any fit: the values do not matter
        write_image(tmp_path / "images" / f"v{index}.exr", np.full((8, 8, 3), 0.5, np.float32))
    np.save(tmp_path / "normals.npy", normals)
    output = tmp_path / "c.json"
    result = runner.invoke(app, ["fit", str(tmp_path / "images"), str(tmp_path / "normals.npy"), "-o", str(output),
                                 *extra])
    assert result.exit_code == code
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("invlight: error:") and message in lines[0], result.output
    assert not output.exists()
