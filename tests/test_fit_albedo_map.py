"""The albedo map albedo="estimate" returns (invlight.fit._albedo_map): a robust per-pixel
estimate given the lights, and how a pixel without an estimate is reported and then used.

Checks, on a sphere with a painted albedo, 8 distant lights 10°–38° from the view and a
specular lobe around each light's mirror direction (numpy only, given the true lights): the
median of the usable images' ratios with the highlight left out (``view`` given) is within
1% of the truth (after the per-channel scale), several times better than the same median with
the highlight kept, and the alternation's least-squares ratio is off by over 10%; a pixel lit
by no light, or only at grazing angles, has no estimate; a known-albedo fit leaves the pixels
of albedo 0 out (one small SH fit, the same coefficients as with those pixels masked out).
"""

from __future__ import annotations

import numpy as np
import pytest

from invlight.errors import InvlightError
from invlight.fit import fit_lighting
from invlight.photos import AlbedoSettings
from invlight.photos.albedo_map import robust_albedo_map
from invlight.sh import sh_basis

SIZE = 48
VIEW = np.array([0.0, 0.0, 1.0])


@pytest.fixture(scope="module")
def sphere():
    """(normals (M, 3), albedo (M, 3), directions (8, 3), shading (8, M, 3), diffuse + lobe values)."""
    c = (np.arange(SIZE) + 0.5) / SIZE * 2 - 1
    x, y = np.meshgrid(c, -c)
    inside = x * x + y * y < 1
    normals = np.stack([x, y, np.sqrt(np.clip(1 - x * x - y * y, 0, None))], -1)[inside]
    rows, columns = np.mgrid[0:SIZE, 0:SIZE]
    paint = np.empty((SIZE, SIZE, 3))
    paint[...] = (0.8, 0.6, 0.5)
    paint[(rows // 12 + columns // 12) % 2 == 1] = (0.4, 0.5, 0.6)
    albedo = paint[inside]
    polar, azimuth = np.radians(10 + 4 * np.arange(8)), 2 * np.pi * np.arange(8) / 8
    directions = np.stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)], -1)
    intensity = np.array([3.0, 2.5, 2.0])
    shading = np.maximum(directions @ normals.T, 0.0)[..., None] * intensity / np.pi  # (8, M, 3)
    mirror = 2 * (normals @ VIEW)[:, None] * normals - VIEW  # r = 2(n·v)n − v
    lobe = np.maximum(directions @ mirror.T, 0.0) ** 60  # Phong lobe, exponent 60
    values = albedo * shading + 0.3 * lobe[..., None] * intensity / np.pi
    return normals, albedo, directions, shading, values


def scaled_error(estimate, truth):
    """max |â/a − 1| over the estimated pixels after the best per-channel scale (unobservable)."""
    known = np.all(np.isfinite(estimate), axis=-1)
    ratio = estimate[known] / truth[known]
    return float(np.max(np.abs(ratio / np.median(ratio, axis=0) - 1)))


def test_highlights_left_out_of_the_median_give_the_albedo_to_one_percent(sphere):
    normals, albedo, directions, shading, values = sphere
    used = np.ones(shading.shape[:2], bool)
    excluded, counts = robust_albedo_map(values, shading, used, normals, directions=directions[:, None], view=VIEW)
    included, _ = robust_albedo_map(values, shading, used, normals, directions=directions[:, None], view=None)
    # The alternation's closed form Σ v m / Σ m² over every lit image (what the map was before).
    least_squares = np.sum(values * shading, axis=0) / np.sum(shading * shading, axis=0)
    # Measured: 0.75%, 3.4%, 19%.
    assert scaled_error(excluded, albedo) < 0.01
    assert scaled_error(included, albedo) > 3 * scaled_error(excluded, albedo)
    assert scaled_error(least_squares, albedo) > 0.10
    # Without the lights, the SH model's rule (the most brightly shaded normal) finds the same.
    by_peak, _ = robust_albedo_map(values, shading, used, normals, view=VIEW)
    np.testing.assert_allclose(by_peak, excluded, rtol=0.005)
    assert counts.max() <= 8 and counts.min() >= 0


def test_pixels_lit_by_no_light_or_only_grazing_have_no_estimate(sphere):
    normals, albedo, directions, shading, values = sphere
    used = np.ones(shading.shape[:2], bool)
    estimate, counts = robust_albedo_map(values, shading, used, normals, view=None)
    # Shading below 0.3 × each image's peak over the pixels (the largest n·ω: ≈ I/π) is not usable.
    cosines = directions @ normals.T
    usable = np.sum(cosines >= 0.3 * cosines.max(axis=1, keepdims=True), axis=0)
    np.testing.assert_array_equal(counts[:, 0], usable)
    np.testing.assert_array_equal(np.all(np.isnan(estimate), axis=-1), usable < 3)
    assert 0 < np.sum(usable < 3) < len(usable) // 4  # a rim of grazing pixels
    # One image saturated at a pixel leaves it out of that pixel's median only.
    saturated = used.copy()
    saturated[:, 0] = False
    dark, counts = robust_albedo_map(values, shading, saturated, normals, view=None)
    assert np.all(np.isnan(dark[0])) and counts[0].sum() == 0
    np.testing.assert_array_equal(dark[1:], estimate[1:])


def test_bad_map_options_are_invlight_errors():
    for arguments, message in (((1.0, 20, 3, None), "min_shading"), ((0.3, 95, 3, None), "mirror_degrees"),
                               ((0.3, 20, 0, None), "min_observations"), ((0.3, 20, 3, (0, 0, 0)), "view"),
                               ((0.3, 20, 3, (0, 1)), "view")):
        min_shading, mirror_degrees, min_observations, view = arguments
        with pytest.raises(InvlightError, match=f"AlbedoSettings\\({message}=...\\)"):
            AlbedoSettings(min_shading=min_shading, mirror_degrees=mirror_degrees, min_observations=min_observations,
                           view=view)


@pytest.mark.slow  # one SH fit program compiled (30 s on the loaded 2-core machine, 2 workers)
def test_known_albedo_fit_leaves_the_pixels_of_albedo_zero_out():
    size = 24
    c = (np.arange(size) + 0.5) / size * 2 - 1
    x, y = np.meshgrid(c, -c)
    normals = np.stack([x, y, np.sqrt(np.clip(1 - x * x - y * y, 0, None))], -1)
    normals[x * x + y * y >= 1] = 0
    coeffs = np.outer(np.asarray(sh_basis(np.array([0.3, 0.2, 0.93]), order=2)), [2.0, 1.5, 1.0])
    coeffs[0] += 0.4
    from invlight import shade

    albedo = np.full((size, size, 3), 0.5)
    image = np.asarray(shade(coeffs, normals), np.float64) * albedo
    albedo[:, : size // 3] = 0.0  # no estimate in the left third; the photo is not black there
    image[:, : size // 3] += 0.2
    valid = np.any(normals != 0, axis=-1)
    result = fit_lighting(image, normals, albedo=albedo)
    masked = fit_lighting(image, normals, albedo=np.where(albedo > 0, albedo, 0.5), mask=valid & (albedo[..., 0] > 0))
    assert int(result.pixels_used) == int(np.sum(valid & (albedo[..., 0] > 0))) == int(masked.pixels_used)
    np.testing.assert_allclose(np.asarray(result.coeffs), np.asarray(masked.coeffs), rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(np.asarray(result.coeffs), coeffs, rtol=1e-4, atol=1e-6)
