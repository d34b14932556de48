"""The tunables of the real-photo estimate and of the directional fit as fields of frozen settings
objects (issue 27): ``HighlightSettings`` (nested in ``AlbedoSettings.highlight``), the region and
smooth-factor fields of ``AlbedoSettings``, ``Selection.shadow_lit_cosine``, ``Solver``'s
cast-shadow loop fields and ``FitThresholds.start_pixels``.

Checks that each field's default is the value of the module constant it replaced (written here
as literals, so that a changed default fails), that each field refuses a bad value with an
InvlightError naming it, and that a changed field reaches its use: the highlight cue's
``min_photos`` and ``refinements``, the smooth factor's IRLS rounds (one round is the ordinary
least-squares regression, computed here independently), the segments' smallest size, and the fit
options handed to the directional solvers (captured before any program is compiled), the
design-matrix solver's refinement steps. Numpy only but for the last two tests (two small
compiled SH fits; one small compiled cast-shadow loop, marked slow).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from helpers import sphere_normals
from invlight.errors import InvlightError
from invlight.fit import FitThresholds, Selection, Solver, fit_lighting
from invlight.lights import Directional
from invlight.photos import AlbedoSettings, HighlightSettings
from invlight.photos.highlights import angles, apply_highlights, lambert_shading
from invlight.photos.regions import albedo_regions
from invlight.photos.steps import grid_edges, smooth_factor
from invlight.sh import sh_basis

# The photos' public step modules above hold what the settings reach (the cue's steps, the smooth
# factor, the regions): the whole estimate_albedo would compile light fits.

#: The former module constants of invlight/photos/_highlights.py (and the cue's two unnamed
#: literals, the candidate fraction 0.5 and the 3 mode steps).
HIGHLIGHT_DEFAULTS = dict(filter_size=11, gate=25.0, refine_gate=12.0, detection=8.0, relative=0.1,
                          candidate_fraction=0.5, radius=5.0, mode_iterations=3, cauchy_degrees=2.0, inlier=3.0,
                          inlier_floor=3.0, min_photos=8, refinements=1, border=3, significance=2.0)
#: The former constants of _regions.py (SEGMENT_*, the log clip 1e-3, k-means seed 0) and
#: _steps.py (IRLS_ROUNDS, the 1e-3 floor).
ALBEDO_DEFAULTS = dict(region_floor=1e-3, kmeans_seed=0, segment_scale=30.0, segment_sigma=0.8, segment_min_size=20,
                       gauge_rounds=30, gauge_floor=1e-3)


def test_defaults_are_the_former_constants():
    assert dataclasses.asdict(HighlightSettings()) == HIGHLIGHT_DEFAULTS
    settings = AlbedoSettings()
    assert {name: getattr(settings, name) for name in ALBEDO_DEFAULTS} == ALBEDO_DEFAULTS
    assert settings.highlight == HighlightSettings()
    # invlight/fit: _directional.SHADOW_LIT_COSINE and START_PIXELS, _visibility.SHADOW_ITERATIONS,
    # BAND_MIN_DEGREES, BAND_MAX_DEGREES and BAND_DIRECTIONS.
    assert Selection().shadow_lit_cosine == 0.3
    assert FitThresholds().start_pixels == 4096
    # _vocabulary.REFINEMENT_STEPS and FROM_SUMS_FRACTION (still the public defaults' names).
    assert (FitThresholds().refinement_steps, FitThresholds().from_sums_fraction) == (2, 1e-3)
    solver = Solver()
    assert (solver.shadow_iterations, solver.shadow_band, solver.shadow_band_directions) == (12, (0.05, 5.0), 6)


BAD_HIGHLIGHT = [("filter_size", 0), ("filter_size", 2.5), ("gate", 0.0), ("gate", 200.0), ("refine_gate", -1.0),
                 ("detection", 0.0), ("relative", -0.1), ("candidate_fraction", 1.0), ("radius", float("nan")),
                 ("mode_iterations", -1), ("cauchy_degrees", 0.0), ("inlier", "3"), ("inlier_floor", -1.0),
                 ("min_photos", 3), ("refinements", -1), ("border", True), ("significance", float("inf"))]


@pytest.mark.parametrize("name, value", BAD_HIGHLIGHT)
def test_a_bad_highlight_setting_is_an_error_naming_it(name, value):
    with pytest.raises(InvlightError, match=rf"^HighlightSettings\({name}=\.\.\.\) must be .*; got {value!r}"):
        HighlightSettings(**{name: value})


BAD_ALBEDO = [("highlight", "auto"), ("region_floor", 0.0), ("region_floor", 2.0), ("kmeans_seed", -1),
              ("segment_scale", 0.0), ("segment_sigma", -0.5), ("segment_min_size", 0), ("gauge_rounds", 0),
              ("gauge_floor", 0.0)]


@pytest.mark.parametrize("name, value", BAD_ALBEDO)
def test_a_bad_albedo_setting_is_an_error_naming_it(name, value):
    with pytest.raises(InvlightError, match=rf"^AlbedoSettings\({name}=\.\.\.\) must be .*; got {value!r}"):
        AlbedoSettings(**{name: value})


@pytest.mark.parametrize("make, text", [
    (lambda: Selection(shadow_lit_cosine=0.0), r"Selection\(shadow_lit_cosine=\.\.\.\) must be a cosine in \(0, 1\]"),
    (lambda: Selection(shadow_lit_cosine=1.5), r"Selection\(shadow_lit_cosine=\.\.\.\) must be a cosine in \(0, 1\]"),
    (lambda: Solver(shadow_iterations=-1), r"Solver\(shadow_iterations=\.\.\.\) must be an integer >= 0"),
    (lambda: Solver(shadow_band_directions=0), r"Solver\(shadow_band_directions=\.\.\.\) must be an integer >= 1"),
    (lambda: Solver(shadow_band=(5.0, 1.0)), r"Solver\(shadow_band=\.\.\.\) must be \(smallest, largest\)"),
    (lambda: Solver(shadow_band=(0.0, 1.0)), r"Solver\(shadow_band=\.\.\.\) must be \(smallest, largest\)"),
    (lambda: Solver(shadow_band=3.0), r"Solver\(shadow_band=\.\.\.\) must be \(smallest, largest\)"),
    (lambda: FitThresholds(start_pixels=0), r"FitThresholds\.start_pixels must be >= 1"),
    (lambda: FitThresholds(refinement_steps=-1), r"FitThresholds\.refinement_steps must be an integer >= 0"),
    (lambda: FitThresholds(from_sums_fraction=1.5), r"FitThresholds\.from_sums_fraction must be a number in \[0, 1\]"),
    (lambda: FitThresholds(from_sums_fraction="0"), r"FitThresholds\.from_sums_fraction must be a number in \[0, 1\]"),
])
def test_a_bad_fit_setting_is_an_error_naming_it(make, text):
    with pytest.raises(InvlightError, match=text):
        make()


def test_settings_are_frozen_and_hashable():
    with pytest.raises(dataclasses.FrozenInstanceError):
        HighlightSettings().min_photos = 3
    assert hash(AlbedoSettings(highlight=HighlightSettings(min_photos=6))) != hash(AlbedoSettings())
    assert hash(Solver(shadow_iterations=3)) != hash(Solver())


# -- a changed setting reaches its use ------------------------------------------------------------

def highlight_scene(count=12, size=64):
    """A painted sphere under ``count`` lights 10°–35° from the view, Lambertian plus a white
    Blinn–Phong lobe (the scene of tests/test_fit_highlights.py): (values (N, M, C), used (H, W),
    index (M,), normals (M, 3), directions (N, 3), intensities (N, C))."""
    c = (np.arange(size) + 0.5) / size * 2 - 1
    x, y = np.meshgrid(c, -c)
    r2 = x * x + y * y
    used = r2 < 0.95
    index = np.flatnonzero(used)
    n = np.stack([x, y, np.sqrt(np.clip(1 - r2, 0, None))], -1).reshape(-1, 3)[index]
    rows, columns = np.divmod(index, size)
    albedo = np.where(((rows // 12 + columns // 12) % 2 == 1)[:, None], [0.4, 0.5, 0.6], [0.8, 0.6, 0.5])
    polar = np.radians(np.linspace(10, 35, count))
    azimuth = 2 * np.pi * np.arange(count) * 0.38
    directions = np.stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], -1)
    intensities = np.array([3.0, 2.6, 2.2]) * (1 + 0.1 * np.arange(count))[:, None]
    diffuse = albedo * lambert_shading(directions, intensities, np.full((count, 1, 3), 0.3), n, "constant")
    halves = directions + [0.0, 0.0, 1.0]
    halves /= np.linalg.norm(halves, axis=-1, keepdims=True)
    lobe = 0.4 * np.maximum(n @ halves.T, 0).T ** 150
    values = diffuse + lobe[..., None] * intensities[:, None, :] / np.pi
    values += np.random.default_rng(0).normal(0, 0.002, values.shape)
    return values, used, index, n, directions, intensities


def run_cue(settings, start_shear=0.1):
    """The whole highlight cue (``apply_highlights``) from lights off by a common shear."""
    values, used, index, n, truth, intensities = highlight_scene()
    count = values.shape[0]
    vectors = truth @ np.array([[1.0, 0.0, start_shear], [0.0, 1.0, -0.04], [0.0, 0.0, 1.0]]).T
    start = vectors / np.linalg.norm(vectors, axis=-1, keepdims=True)

    def albedo(shading):
        estimate = np.sum(values * shading, axis=0) / np.sum(shading * shading, axis=0)
        return estimate / estimate.mean(axis=0)

    weights = np.ones(values.shape[:2], bool)
    return apply_highlights(values, weights, ~weights, n, (used, index), start, intensities,
                            np.full((count, 1, 3), 0.3), "constant", albedo, settings=settings), truth, start


def test_min_photos_above_the_photos_with_a_highlight_stops_the_cue():
    (cue, directions, _, _, _), _, start = run_cue(HighlightSettings(min_photos=13))
    # All 12 photos show their highlight, 13 are asked for: the lights are returned unchanged.
    assert cue.count == 12 and not cue.used
    assert cue.message == "12 of 12 photos show a clear highlight; 13 are needed"
    np.testing.assert_array_equal(directions, start)
    # The defaults (8) let the same photos correct the lights.
    (cue, directions, _, _, _), truth, _ = run_cue(HighlightSettings())
    assert cue.used


def test_refinements_reach_the_cue():
    # With no refinement pass the map is the first detection's; the default pass re-detects
    # within refine_gate of the corrected lights and refits: two different maps.
    (plain, directions, _, _, _), truth, _ = run_cue(HighlightSettings(refinements=0))
    (refined, _, _, _, _), _, _ = run_cue(HighlightSettings())
    assert plain.used and refined.used and np.max(angles(directions, truth)) < 1.5
    assert not np.array_equal(plain.transform, refined.transform)


def test_one_gauge_round_is_the_least_squares_regression():
    # smooth_factor's first IRLS round has unit weights: with gauge_rounds=1 its coefficients are
    # the ordinary least-squares fit of the edge differences of log albedo by those of the SH.
    _, used, index, n, _, _ = highlight_scene(size=24)
    rng = np.random.default_rng(1)
    estimate = np.exp(0.3 * n[:, :1] - 0.2 * n[:, 1:2] ** 2 + rng.normal(0, 0.05, (n.shape[0], 1)))
    edges = grid_edges(used, index)
    basis = np.asarray(sh_basis(n, order=2), np.float64)[:, 1:]
    design = basis[edges[:, 0]] - basis[edges[:, 1]]
    target = np.log(estimate[edges[:, 0], 0]) - np.log(estimate[edges[:, 1], 0])
    expected = np.exp(basis @ np.linalg.lstsq(design, target, rcond=None)[0])
    one = smooth_factor(estimate, edges, n, 2, AlbedoSettings(gauge_rounds=1))[:, 0]
    np.testing.assert_allclose(one, expected, rtol=1e-9)
    default = smooth_factor(estimate, edges, n, 2, AlbedoSettings())[:, 0]
    assert np.max(np.abs(default / expected - 1)) > 1e-3  # 30 rounds: the L1 fit, another answer


def test_segment_min_size_reaches_the_segmentation():
    _, used, index, n, _, _ = highlight_scene(size=32)
    rows, columns = np.divmod(index, 32)
    albedo = np.where((columns < 16)[:, None], [0.3, 0.3, 0.3], [0.9, 0.8, 0.7])
    split = albedo_regions(albedo, 2, "segments", used, index)
    assert len(np.unique(split)) == 2
    # Segments at least as large as the image: one segment, so one region whatever K.
    whole = albedo_regions(albedo, 2, "segments", used, index, AlbedoSettings(segment_min_size=32 * 32))
    assert len(np.unique(whole)) == 1


def sphere_image(size=16):
    normals = sphere_normals(size, inside=0.95, dtype=np.float64)
    light = np.array([0.3, 0.2, 0.93]) / np.linalg.norm([0.3, 0.2, 0.93])
    image = (2.0 * np.maximum(normals @ light, 0.0) + 0.2)[..., None] * np.ones(3) / np.pi
    return image * np.any(normals != 0, -1)[..., None], normals


@pytest.mark.slow  # two small compiled directional fits
def test_the_lit_cosine_of_the_shadow_ratio_rule_reaches_the_fit():
    # A band of pixels the light reaches at 0.35 < n·ω < 0.6, darkened to a tenth (a cast
    # shadow): with the default lit cosine 0.3 they are taken as shadowed and left out; with 0.7
    # they are not candidates, and every pixel is used.
    image, normals = sphere_image(32)
    light = np.array([0.3, 0.2, 0.93]) / np.linalg.norm([0.3, 0.2, 0.93])
    cosine = normals @ light
    valid = np.any(normals != 0, -1)
    band = valid & (cosine > 0.35) & (cosine < 0.6)
    image = np.where(band[..., None], 0.1 * image, image).astype(np.float32)
    default = fit_lighting(image, normals.astype(np.float32), model=Directional(1), select=Selection(shadow_ratio=0.5))
    narrow = fit_lighting(image, normals.astype(np.float32), model=Directional(1),
                          select=Selection(shadow_ratio=0.5, shadow_lit_cosine=0.7))
    assert band.sum() > 20
    assert int(narrow.pixels_used) == int(valid.sum())
    assert int(valid.sum()) - int(default.pixels_used) >= 0.9 * band.sum()


def test_refinement_steps_reach_the_design_matrix_solver():
    # The design-matrix solver's iterations are its solve and its refinement steps.
    image, normals = sphere_image()
    assert int(fit_lighting(image, normals).iterations) == 3
    fewer = fit_lighting(image, normals, solver=Solver(thresholds=FitThresholds(refinement_steps=0)))
    assert int(fewer.iterations) == 1


@pytest.mark.slow  # one small compiled directional re-solve
def test_shadow_iterations_bounds_the_cast_shadow_loop():
    image, normals = sphere_image()
    shadowed = np.zeros(image.shape[:2], bool)
    shadowed[:, :8] = True
    calls = []

    def flipping(directions):  # a visibility that never settles: the loop runs to its limit
        calls.append(None)
        return np.where(shadowed[None, ..., None] & (len(calls) % 2 == 0), 0.0, 1.0)

    result = fit_lighting(image, normals, model=Directional(1), visibility=flipping,
                          solver=Solver(shadow_iterations=2, starts=1))
    assert int(result.shadow_iterations) == 2 and int(result.shadow_changes) > 0
