"""The specular-highlight cue of invlight.photos.estimate_albedo (invlight.photos.highlights).

Checks, on a sphere with a painted albedo, Lambertian shading plus a white Blinn–Phong lobe
(exponent 150) and a little noise, 12 lights 10°–35° from the view: given lights that are off
by a common linear map of the light vectors (the near-degenerate family the Lambertian data
leave, ALBEDO.md) and the albedo that fits them, the cue finds each photo's highlight within a
degree of its light and the common map puts the lights back within half a degree; a photo
without a highlight is rejected, not used; with fewer than MIN_PHOTOS highlights the lights are
returned unchanged, saying why; saturated pixels count as highlight pixels; a bad option value
is one clear error. Numpy only (no compiled fit: the whole ``fit_lighting(model="directional",
albedo="estimate")`` on a 40-pixel sphere took 75 s here, over this file's CI budget; the real
photos are measured in benchmarks/bench_real.py, section 3).
"""

from __future__ import annotations

import numpy as np
import pytest

from helpers import sphere_normals
from invlight.errors import InvlightError
from invlight.lights import Directional
from invlight.photos import AlbedoSettings, HighlightSettings
from invlight.photos.highlights import (NO_VIEW, angles, apply_highlights, cue_status, highlight_directions,
                                      lambert_shading)

MIN_PHOTOS = HighlightSettings().min_photos  # the cue's default

SIZE = 64
LIGHTS = 12


def sphere(size=SIZE):
    return sphere_normals(size, inside=0.95, dtype=np.float64)


def scene(no_highlight=(), size=SIZE, count=LIGHTS, seed=0):
    """(values (N, M, C), used (H, W), index (M,), normals (M, 3), directions (N, 3), intensities (N, C))."""
    normals = sphere(size)
    used = np.any(normals != 0, -1)
    index = np.flatnonzero(used)
    n = normals.reshape(-1, 3)[index]
    rows, columns = np.divmod(index, size)
    albedo = np.where(((rows // 12 + columns // 12) % 2 == 1)[:, None], [0.4, 0.5, 0.6], [0.8, 0.6, 0.5])
    polar = np.radians(np.linspace(10, 35, count))
    azimuth = 2 * np.pi * np.arange(count) * 0.38
    directions = np.stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], -1)
    intensities = np.array([3.0, 2.6, 2.2]) * (1 + 0.1 * np.arange(count))[:, None]
    ambient = np.full((count, 1, 3), 0.3)
    diffuse = albedo * lambert_shading(directions, intensities, ambient, n, "constant")
    halves = directions + [0.0, 0.0, 1.0]
    halves /= np.linalg.norm(halves, axis=-1, keepdims=True)
    lobe = 0.4 * np.maximum(n @ halves.T, 0).T ** 150  # (N, M), white: the same per unit intensity
    lobe[list(no_highlight)] = 0
    values = diffuse + lobe[..., None] * intensities[:, None, :] / np.pi
    values += np.random.default_rng(seed).normal(0, 0.002, values.shape)
    return values, used, index, n, directions, intensities


def biased(directions):
    """The true light vectors through a common map: a shear towards +x and +y, 5–6° here."""
    vectors = directions @ np.array([[1.0, 0.0, 0.10], [0.0, 1.0, -0.04], [0.0, 0.0, 1.0]]).T
    return vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)


def closed_form_albedo(values):
    """The alternation's albedo given the lights (least squares per pixel and channel, mean 1)."""
    def estimate(shading):
        albedo = np.sum(values * shading, axis=0) / np.sum(shading * shading, axis=0)
        return albedo / albedo.mean(axis=0)
    return estimate


def run_cue(values, used, index, n, directions, intensities):
    count = values.shape[0]
    weights = np.ones(values.shape[:2], bool)
    saturated = np.zeros_like(weights)
    return apply_highlights(values, weights, saturated, n, (used, index), directions, intensities,
                            np.full((count, 1, 3), 0.3), "constant", closed_form_albedo(values))


def test_common_map_puts_shifted_lights_back_from_the_highlights():
    values, used, index, n, truth, intensities = scene()
    start = biased(truth)
    before = angles(start, truth)
    assert before.min() > 4.0  # the Lambertian-like estimate is off by 4–7°
    cue, directions, fitted, _, albedo = run_cue(values, used, index, n, start, intensities)
    assert cue.used and cue.count == LIGHTS and cue.message == ""
    # Each highlight: the mirror direction of its peak, to a fraction of the 3.6° mirror-direction step
    # between neighbouring pixels of this 64-pixel sphere.
    assert np.max(angles(cue.directions, truth)) < 1.5
    after = angles(directions, truth)
    assert np.mean(after) < 0.5 and np.max(after) < 1.0
    # Intensities re-solved with the corrected directions: the true ones up to one scale per channel.
    ratio = fitted / intensities
    assert np.max(np.abs(ratio / ratio.mean(axis=0) - 1)) < 0.02


def test_a_photo_without_highlight_is_rejected_not_used():
    values, used, index, n, truth, intensities = scene(no_highlight=(3, 7))
    cue, directions, _, _, _ = run_cue(values, used, index, n, biased(truth), intensities)
    assert cue.found.tolist() == [i not in (3, 7) for i in range(LIGHTS)]
    assert np.all(np.isnan(cue.directions[[3, 7]]))
    # Photos 3 and 7 are still corrected: by the map fitted to the others.
    assert cue.used and np.max(angles(directions, truth)) < 1.0


def test_too_few_highlights_leave_the_lights_unchanged_and_say_why():
    hidden = tuple(range(LIGHTS - MIN_PHOTOS + 1))
    values, used, index, n, truth, intensities = scene(no_highlight=hidden)
    start = biased(truth)
    cue, directions, fitted, _, _ = run_cue(values, used, index, n, start, intensities)
    assert not cue.used and cue.count == MIN_PHOTOS - 1
    assert f"{MIN_PHOTOS - 1} of {LIGHTS} photos" in cue.message
    np.testing.assert_array_equal(directions, start)
    np.testing.assert_array_equal(fitted, intensities)


def test_saturated_pixels_count_as_highlight_pixels():
    values, used, index, n, truth, intensities = scene()
    weights = np.ones(values.shape[:2], bool)
    # Clip photo 0 at 90% of its highlight's peak: those pixels' values are unknown, their positions not.
    peak = np.argmax(values[0, :, 0])
    saturated = np.zeros_like(weights)
    saturated[0] = values[0, :, 0] > values[0, peak, 0] - 0.1 * (values[0, peak, 0] - np.median(values[0, :, 0]))
    assert saturated[0].sum() >= 3
    weights[0] = ~saturated[0]
    values = np.where(weights[..., None], values, 0.0)
    shading = lambert_shading(truth, intensities, np.full((LIGHTS, 1, 3), 0.3), n, "constant")
    found, highlights = highlight_directions(values, weights, saturated, shading, closed_form_albedo(values)(shading),
                                             intensities, truth, n, (used, index))
    assert found[0] and angles(highlights[0], truth[0]) < 1.5


def test_bad_highlights_option_is_an_invlight_error_naming_it():
    with pytest.raises(InvlightError, match="highlights=.... must be one of auto, off; got 'on'"):
        AlbedoSettings(highlights="on")


def test_the_coefficient_files_source_says_whether_the_highlights_were_used():
    from invlight.cli.fit import highlights_note

    values, used, index, n, truth, intensities = scene()
    cue = run_cue(values, used, index, n, biased(truth), intensities)[0]
    assert highlights_note(cue, LIGHTS) == (f"; lights corrected by a common map fitted to the specular highlights of "
                                            f"12 of 12 photos (median misfit {cue.spread:.2f} degrees)")
    hidden = scene(no_highlight=range(LIGHTS))
    unused = run_cue(*hidden[:4], biased(hidden[4]), hidden[5])[0]
    assert highlights_note(unused, LIGHTS) == ("; specular highlights not used: 0 of 12 photos show a clear highlight; "
                                               "8 are needed")
    assert highlights_note(None, LIGHTS) == ""


def test_without_a_view_the_cue_does_not_run_and_the_result_says_why():
    # fit_shared_albedo asks cue_status whether to run the cue (the whole estimate is too dear here:
    # module docstring). One directional light, highlights "auto", no view: not run, and said so.
    from invlight.cli.fit import highlights_note

    run, cue = cue_status("directional", 1, "auto", None, 5)
    assert not run and not cue.used and cue.count == 0
    assert cue.message == NO_VIEW and "no view direction given" in NO_VIEW and "--albedo-view x,y,z" in NO_VIEW
    assert cue.directions.shape == (5, 3) and np.all(np.isnan(cue.directions))
    assert highlights_note(cue, 5) == ("; specular highlights not used: no view direction given (AlbedoSettings view, "
                                       "--albedo-view x,y,z)")
    # With the view it runs; where it does not apply (SH model, two lights, "off") nothing is reported.
    assert cue_status("directional", 1, "auto", np.array([0.0, 0.0, 1.0]), 5) == (True, None)
    for model, lights, highlights in (("sh", 0, "auto"), ("directional", 2, "auto"), ("directional", 1, "off")):
        assert cue_status(model, lights, highlights, None, 5) == (False, None)
        assert cue_status(model, lights, highlights, np.array([0.0, 0.0, 1.0]), 5) == (False, None)


def noisy_highlights(directions, degrees, seed):
    """Unit vectors each ``degrees`` (RMS per axis of the tangent plane) off ``directions``."""
    noise = np.random.default_rng(seed).normal(0, np.radians(degrees), directions.shape)
    noise -= np.sum(noise * directions, axis=-1, keepdims=True) * directions  # tangent to each direction
    moved = directions + noise
    return moved / np.linalg.norm(moved, axis=-1, keepdims=True)


def test_the_map_is_significant_only_when_it_moves_the_lights_beyond_the_highlights_scatter():
    # 20 photos whose highlights scatter 3° (DiLiGenT's bear: 4° median) around the true lights.
    from invlight.photos.highlights import common_map, map_uncertainty

    SIGNIFICANCE = HighlightSettings().significance  # the cue's default

    truth = scene(count=20)[4]
    found = np.ones(20, bool)
    for seed in range(3):
        highlights = noisy_highlights(truth, 3.0, seed)
        # Lights already right: the map fitted to the highlights only follows their scatter.
        shift, uncertainty = map_uncertainty(truth, highlights, found, common_map(truth, highlights, found))
        assert 0 < shift <= SIGNIFICANCE * uncertainty
        # Lights off by a common map (5–6°): the map's shift is far beyond its uncertainty.
        start = biased(truth)
        shift, uncertainty = map_uncertainty(start, highlights, found, common_map(start, highlights, found))
        assert shift > 4.0 and shift > 2 * SIGNIFICANCE * uncertainty


def test_lights_already_right_are_kept_not_moved_by_the_highlights_noise():
    values, used, index, n, truth, intensities = scene()
    cue, directions, fitted, _, _ = run_cue(values, used, index, n, truth, intensities)
    assert not cue.used and cue.count == LIGHTS
    assert "the Lambertian lights are kept" in cue.message and np.isfinite(cue.uncertainty)
    np.testing.assert_array_equal(directions, truth)
    np.testing.assert_array_equal(fitted, intensities)


def test_the_highlight_misfit_prefers_the_lights_the_highlights_agree_with():
    # The choice of the number of regions (ALBEDO.md): of two candidate lightings, the one whose
    # uncorrected lights are nearer the photos' highlights.
    from types import SimpleNamespace

    from invlight.photos.highlights import highlight_misfit, lights_misfit

    values, used, index, n, truth, intensities = scene()
    weights = np.ones(values.shape[:2], bool)

    def candidate(directions):
        params = {"directions": directions[:, None], "intensities": intensities[:, None],
                  "ambient": np.full((LIGHTS, 1, 3), 0.3)}
        return SimpleNamespace(params=params, model=Directional(1, "constant"))

    right = lights_misfit(candidate(truth), values, weights, ~weights, n, (used, index), closed_form_albedo(values))[2]
    wrong = lights_misfit(candidate(biased(truth)), values, weights, ~weights, n, (used, index),
                          closed_form_albedo(values))[2]
    assert right < 1.5 and wrong > 4.0  # the biased lights are 4–7° off
    # The median over the photos with a highlight; NaN with fewer than MIN_PHOTOS.
    highlights = noisy_highlights(truth, 2.0, 0)
    expected = np.median(angles(highlights, truth))
    assert highlight_misfit(truth, highlights, np.ones(LIGHTS, bool)) == pytest.approx(expected)
    assert np.isnan(highlight_misfit(truth, highlights, np.arange(LIGHTS) < MIN_PHOTOS - 1))
