"""Rendering: the 9-term model, the brute-force integral, and cast shadows.

References: albedo · E / π through ``invlight.irradiance`` (not ``shade``, which the renderer
uses); the paper's error bounds for the 9-term model (about 1% on real maps; 3/32 of the peak
for a directional source); a convex mesh casts no shadow; a sphere's shadow on a floor where a
ray to the sun meets the sphere (closed form).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from invlight import geometry, synth
from invlight.errors import InvlightError
from invlight.irradiance import irradiance
from invlight.prefiltering import prefilter
from invlight.render import render_image, shadow_directions


@pytest.fixture(scope="module")
def venice():
    image, format, _ = synth.bundled_envmap()  # bundled CC0 map, 128 x 64 lat-long
    return image, format


def fibonacci_normals(count):
    return synth.fibonacci_directions(count).astype(np.float32)


def test_coefficient_rendering_is_albedo_irradiance_over_pi():
    coeffs = np.random.default_rng(0).normal(size=(9, 3)).astype(np.float32)
    coeffs[0] += 4.0
    gbuffer = geometry.sphere_normals(geometry.orthographic_camera((2.0, 1.0, 1.0), width=48))
    albedo = np.array([0.9, 0.5, 0.25], np.float32)
    image = render_image(coeffs, gbuffer.normals, albedo=albedo)
    expected = albedo * np.asarray(irradiance(coeffs, gbuffer.normals[gbuffer.mask])) / math.pi
    np.testing.assert_allclose(image[gbuffer.mask], expected, rtol=1e-5, atol=1e-6)
    assert np.all(image[~gbuffer.mask] == 0)
    assert image.dtype == np.float32 and image.shape == (48, 48, 3)
    # An albedo texture (per-pixel colour map) multiplies pixel by pixel; a mask blanks pixels.
    texture = np.random.default_rng(1).uniform(0, 1, (48, 48, 3)).astype(np.float32)
    mask = np.zeros((48, 48), bool)
    mask[:, :24] = True
    textured = render_image(coeffs, gbuffer.normals, albedo=texture, mask=mask)
    inside = gbuffer.mask & mask
    np.testing.assert_allclose(textured[inside],
                               texture[inside] * np.asarray(irradiance(coeffs, gbuffer.normals[inside])) / math.pi,
                               rtol=1e-5, atol=1e-6)
    assert np.all(textured[~inside] == 0)


def test_uniform_white_light_renders_value_one():
    # docs/conventions.md: a white surface under uniform unit radiance has value 1 (both paths).
    normals = fibonacci_normals(200)
    coeffs = np.zeros((9, 3), np.float32)
    coeffs[0] = 2 * math.sqrt(math.pi)
    np.testing.assert_allclose(render_image(coeffs, normals), 1.0, rtol=1e-6)
    uniform = np.ones((32, 64, 3), np.float32)
    # Brute force on a 32 x 64 grid: pixels straddling each normal's horizon give ~0.1% error.
    np.testing.assert_allclose(render_image(uniform, normals, format="latlong"), 1.0, rtol=2e-3)


def test_brute_force_matches_nine_terms_on_a_real_map_within_the_papers_bounds(venice):
    from invlight.envmap import solid_angles

    image, format = venice
    normals = fibonacci_normals(4000)
    exact = render_image(image, normals, format=format)
    nine = render_image(prefilter(image, format=format), normals)
    relative = np.abs(nine - exact) / exact
    # RH01 reports about 1% average error on its probes. Venice Sunset has a strong sun (a
    # near-directional source, the model's worst case): measured 1.95% mean relative error over
    # the sphere, 1.4% relative RMS (the same on the full 1024 x 512 map, so not a resolution
    # effect).
    assert relative.mean() < 0.025
    assert np.sqrt(np.mean((nine - exact) ** 2) / np.mean(exact**2)) < 0.02
    # The hard bound: the 9-term clamped cosine is never off by more than 3/32 of its peak, so
    # for any non-negative map |ΔE| <= 3/32 ∫ L dω, i.e. |Δpixel| <= 3/32 ∫ L dω / π.
    power = np.einsum("hwc,hw->c", image.astype(np.float64), solid_angles(image.shape[:2], format))
    assert np.all(np.abs(nine - exact) <= 3 / 32 * power / math.pi)


def test_directional_light_error_is_at_most_three_32nds_of_the_peak():
    # A single bright pixel: the irradiance is I max(n·d, 0), the 9-term model misses it by at
    # most 3/32 of the peak I (at the terminator, RH01 / PAPER.md).
    image = np.zeros((128, 256, 3), np.float32)
    image[35, 100] = 1.0e4
    normals = fibonacci_normals(6000)
    exact = render_image(image, normals, format="latlong")
    nine = render_image(prefilter(image, format="latlong"), normals)
    peak = exact.max()
    worst = np.abs(nine - exact).max() / peak
    assert 0.090 < worst <= 3 / 32 + 1e-3


@pytest.mark.parametrize("name", ["icosphere", "box", "capsule"])
def test_convex_mesh_with_shadows_equals_without(venice, name):
    image, format = venice
    mesh = geometry.primitive(name)
    camera = geometry.perspective_camera((2.5, -1.5, 1.5), width=48, fov=50.0)
    gbuffer = geometry.render_normals(mesh, camera)
    for lighting, options in ((image, {"format": format}), (prefilter(image, format=format), {})):
        plain = render_image(lighting, gbuffer, **options)
        shadowed = render_image(lighting, gbuffer, shadows=True, mesh=mesh, **options)
        np.testing.assert_array_equal(shadowed, plain)


def test_torus_shadows_only_remove_light(venice):
    image, format = venice
    mesh = geometry.primitive("torus")
    camera = geometry.orthographic_camera((2.0, -1.0, 2.5), width=64)
    gbuffer = geometry.render_normals(mesh, camera)
    plain = render_image(image, gbuffer, format=format)
    shadowed = render_image(image, gbuffer, format=format, shadows=True, mesh=mesh)
    assert np.all(shadowed <= plain + 1e-6)
    darker = (plain - shadowed).max(axis=-1) > 0.02 * plain.max()
    assert 0.02 < darker[gbuffer.mask].mean() < 0.6  # the inside of the ring is shadowed


def test_sphere_shadow_on_a_floor_is_where_the_sun_ray_meets_the_sphere():
    sphere = geometry.primitive("icosphere", subdivisions=4)
    sphere.apply_translation((0.0, 0.0, 1.2))
    floor = trimesh.Trimesh([[-3, -3, 0], [3, -3, 0], [3, 3, 0], [-3, 3, 0]], [[0, 1, 2], [0, 2, 3]])
    scene = trimesh.util.concatenate([sphere, floor])
    # One lit pixel of a lat-long map: the sun. No other light, so a shadowed floor point is 0.
    sky = np.zeros((64, 128, 3), np.float32)
    sky[20, 40] = 500.0
    directions, intensities = shadow_directions(sky, format="latlong", resolution=16)
    sun = directions[np.argmax(intensities[:, 0])]
    camera = geometry.orthographic_camera((0.0, 0.0, 8.0), up=(0.0, 1.0, 0.0), width=96, view_height=6.0)
    gbuffer = geometry.render_normals(scene, camera, smooth=False)
    image = render_image(sky, gbuffer, format="latlong", shadows=True, mesh=scene)
    on_floor = gbuffer.mask & (np.abs(gbuffer.points[..., 2]) < 1e-9)
    points = gbuffer.points[on_floor]
    # Closed form: the ray p + t·sun (t > 0) passes within the sphere's radius of its centre.
    centre = np.array([0.0, 0.0, 1.2])
    t = np.clip((centre - points) @ sun, 0, None)
    distance = np.linalg.norm(points + t[:, None] * sun - centre, axis=-1)
    # Shadowed floor points are 0 up to float32 rounding of the brute-force sum they cancel.
    lit = image[on_floor][:, 0] > 1e-4 * image.max()
    clear = distance > 1.0 + 0.02  # away from the penumbra of the faceted sphere
    blocked = distance < 1.0 - 0.05  # well inside (the icosphere is inscribed)
    assert blocked.sum() > 50 and clear.sum() > 1000
    assert np.all(lit[clear]) and not np.any(lit[blocked])


def test_bad_lighting_and_options_raise_clear_errors(venice):
    image, _ = venice
    normals = fibonacci_normals(10)
    with pytest.raises(InvlightError, match="format"):
        render_image(image, normals)
    with pytest.raises(InvlightError, match="shadows need"):
        render_image(np.zeros((9, 3)), normals, shadows=True)
    with pytest.raises(InvlightError, match="albedo"):
        render_image(np.zeros((9, 3)), normals, albedo=np.ones((4, 3)))
    with pytest.raises(InvlightError, match="normals must have shape"):
        render_image(np.zeros((9, 3)), np.zeros((5, 2)))
    with pytest.raises(InvlightError, match="NaN"):
        render_image(np.full((9, 3), np.nan), normals)
