"""Prefiltering (eq 10), irradiance maps, the brute-force integral (eq 1), errors and windowing."""

from __future__ import annotations

import importlib
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import invlight as il
from invlight import envmap as em
from invlight.errors import InvlightError
from invlight.io import read_envmap

from helpers import delta_response_minimum

# The module itself: ``invlight.prefiltering`` may also be re-exported as the function.
pf = importlib.import_module("invlight.prefiltering")

# RH01's published coefficients for Grace Cathedral (rh01 frame), at the paper's exposure.
GRACE_RH01 = np.array(
    [
        [0.078908, 0.043710, 0.054161],
        [0.039499, 0.034989, 0.060488],
        [-0.033974, -0.018236, -0.026940],
        [-0.029213, -0.005562, 0.000944],
        [-0.011141, -0.005090, -0.012231],
        [-0.026240, -0.022401, -0.047479],
        [-0.015570, -0.009471, -0.014733],
        [0.056014, 0.021444, 0.013915],
        [0.021205, -0.005432, -0.030374],
    ]
)


# --- an independent, slow reference -------------------------------------------------------------


def closed_form_basis(x, y, z):
    """The nine Y_lm of eq 3 from their closed forms (docs/conventions.md), not through invlight."""
    return np.array(
        [
            0.5 / math.sqrt(math.pi),
            math.sqrt(3 / (4 * math.pi)) * y,
            math.sqrt(3 / (4 * math.pi)) * z,
            math.sqrt(3 / (4 * math.pi)) * x,
            0.5 * math.sqrt(15 / math.pi) * x * y,
            0.5 * math.sqrt(15 / math.pi) * y * z,
            0.25 * math.sqrt(5 / math.pi) * (3 * z * z - 1),
            0.5 * math.sqrt(15 / math.pi) * x * z,
            0.25 * math.sqrt(15 / math.pi) * (x * x - y * y),
        ]
    )


def slow_pixels(shape, format):
    """(i, j, direction, solid angle) per pixel from the format formulas of docs/conventions.md.

    A plain loop, written from the definitions: latlong's exact band, angular's
    (2π/S)² sin θ/θ at the pixel centre (pixels with r ≤ 1), the vertical cross's exact
    rectangle solid angle.
    """
    height, width = shape
    if format == "latlong":
        for i in range(height):
            theta = math.pi * (i + 0.5) / height
            omega = 2 * math.pi / width * (math.cos(math.pi * i / height) - math.cos(math.pi * (i + 1) / height))
            for j in range(width):
                phi = math.pi - 2 * math.pi * (j + 0.5) / width
                d = (math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta))
                yield i, j, d, omega
    elif format == "angular":
        for i in range(height):
            for j in range(width):
                u = 2 * (j + 0.5) / width - 1
                v = 1 - 2 * (i + 0.5) / height
                r = math.hypot(u, v)
                if r > 1:
                    continue
                theta = math.pi * r
                d = (math.cos(theta), -(u / r) * math.sin(theta), (v / r) * math.sin(theta))
                yield i, j, d, (2 * math.pi / width) ** 2 * math.sin(theta) / theta
    elif format == "vcross":
        s = width // 3
        # face tile → (centre, right, up) with front +x, up +z, right −y
        faces = {
            (0, 1): ((0, 0, 1), (0, -1, 0), (-1, 0, 0)),
            (1, 0): ((0, 1, 0), (1, 0, 0), (0, 0, 1)),
            (1, 1): ((1, 0, 0), (0, -1, 0), (0, 0, 1)),
            (1, 2): ((0, -1, 0), (-1, 0, 0), (0, 0, 1)),
            (2, 1): ((0, 0, -1), (0, -1, 0), (1, 0, 0)),
            (3, 1): ((-1, 0, 0), (0, -1, 0), (0, 0, -1)),
        }
        corner = lambda a, b: math.atan2(a * b, math.sqrt(1 + a * a + b * b))
        for (tile_row, tile_col), (c, r, u) in faces.items():
            for ti in range(s):
                for tj in range(s):
                    a0, a1 = 2 * tj / s - 1, 2 * (tj + 1) / s - 1
                    b0, b1 = 1 - 2 * (ti + 1) / s, 1 - 2 * ti / s
                    a, b = (a0 + a1) / 2, (b0 + b1) / 2
                    d = np.array(c) + a * np.array(r) + b * np.array(u)
                    d = d / np.linalg.norm(d)
                    omega = corner(a1, b1) - corner(a0, b1) - corner(a1, b0) + corner(a0, b0)
                    yield tile_row * s + ti, tile_col * s + tj, tuple(d), omega
    else:
        raise ValueError(format)


def slow_prefilter(image, format):
    coeffs = np.zeros((9, image.shape[-1]))
    for i, j, d, omega in slow_pixels(image.shape[:2], format):
        coeffs += np.outer(closed_form_basis(*d), image[i, j]) * omega
    return coeffs


def smooth_random_map(shape, format, seed=0):
    rng = np.random.default_rng(seed)
    d = em.pixel_directions(shape, format)
    image = 1.0 + 0.5 * rng.random(shape + (3,)) + np.maximum(d @ rng.normal(size=(3, 3)), 0)
    return np.where(em.valid_pixels(shape, format)[..., None], image, 0).astype(np.float32)


@pytest.mark.parametrize(
    "format,shape,tolerance",
    [
        ("latlong", (16, 32), 1e-5),  # the same exact formulas: float32 rounding only
        ("vcross", (32, 24), 1e-5),
        # exact cells vs the centre-point formula (2π/S)² sin θ/θ: they differ at the rim
        ("angular", (48, 48), 4e-3),
    ],
)
def test_prefilter_matches_slow_numpy_reference(format, shape, tolerance):
    image = smooth_random_map(shape, format)
    fast = np.asarray(pf.prefilter(image, format=format), np.float64)
    slow = slow_prefilter(image.astype(np.float64), format)
    scale = np.abs(slow[0])  # per channel, as the paper's table is judged
    assert np.max(np.abs(fast - slow) / scale) < tolerance


def test_exact_cells_converge_to_the_centre_point_formula():
    # the angular difference above is the centre-point formula's error: it shrinks with size
    differences = []
    for size in (24, 48):
        image = smooth_random_map((size, size), "angular")
        fast = np.asarray(pf.prefilter(image, format="angular"), np.float64)
        slow = slow_prefilter(image.astype(np.float64), "angular")
        differences.append(np.max(np.abs(fast - slow)) / np.abs(slow[0]).max())
    assert differences[1] < 0.6 * differences[0]


@pytest.mark.parametrize(
    "format,shape",
    [("latlong", (16, 32)), ("exr-latlong", (17, 33)), ("angular", (24, 24)), ("mirrorball", (24, 24)),
     ("cube", (48, 8)), ("vcross", (32, 24)), ("hcross", (24, 32))],
)
def test_prefilter_equals_weights_table(format, shape):
    # both paths (separable for lat-long, dense otherwise) equal Wᵀ image in float64
    image = smooth_random_map(shape, format)
    weights = pf.prefilter_weights(shape, format=format, order=3)
    expected = weights.T @ image.reshape(-1, 3).astype(np.float64)
    got = np.asarray(pf.prefilter(image, format=format, order=3), np.float64)
    np.testing.assert_allclose(got, expected, atol=2e-6 * np.abs(expected).max())


# --- known coefficients -------------------------------------------------------------------------


@pytest.mark.parametrize(
    "format,shape,tolerance",
    # measured: 7e-5 (lat-long, angular), 1.3e-4 (cubes), 7e-4 (mirror ball) of the largest
    [("latlong", (128, 256), 2e-4), ("exr-latlong", (129, 257), 2e-4), ("cube", (6 * 64, 64), 3e-4),
     ("vcross", (256, 192), 3e-4), ("hcross", (192, 256), 3e-4), ("angular", (256, 256), 2e-4),
     ("mirrorball", (256, 256), 1.5e-3)],
)
def test_map_from_known_coefficients_prefilters_back(format, shape, tolerance):
    rng = np.random.default_rng(1)
    order = 4
    known = rng.normal(size=((order + 1) ** 2, 3))
    d = em.pixel_directions(shape, format)
    with jax.enable_x64(True):
        image = np.asarray(il.sh_basis(d, order=order)) @ known  # Σ L_lm Y_lm on the pixels
    recovered = np.asarray(pf.prefilter(image.astype(np.float32), format=format, order=order))
    # the quadrature error of the pixel grid, O(pixel²); mirror balls are coarse at the rim
    np.testing.assert_allclose(recovered, known, atol=tolerance * np.abs(known).max())


def test_constant_map_gives_l00_only():
    # uniform unit radiance: L00 = 4π · Y00 = 2√π, for every format (the Ω sum to 4π exactly)
    for format, shape in (("cube", (48, 8)), ("vcross", (32, 24)), ("angular", (32, 32))):
        coeffs = np.asarray(pf.prefilter(np.ones(shape + (3,), np.float32), format=format))
        np.testing.assert_allclose(coeffs[0], 2 * math.sqrt(math.pi), rtol=5e-6)  # float32 sums


# --- JAX properties -----------------------------------------------------------------------------


def test_prefilter_is_jittable_and_differentiable():
    image = jnp.asarray(smooth_random_map((16, 32), "latlong"))
    jitted = jax.jit(lambda im: pf.prefilter(im, format="latlong"))
    np.testing.assert_allclose(jitted(image), pf.prefilter(image, format="latlong"), atol=1e-6)
    # ∂L00/∂pixel = Y00 · Ω(pixel)
    gradient = jax.grad(lambda im: pf.prefilter(im, format="latlong")[0, 1])(image)
    expected = 0.5 / math.sqrt(math.pi) * em.solid_angles((16, 32), "latlong")
    np.testing.assert_allclose(gradient[..., 1], expected, rtol=1e-5)
    assert np.all(gradient[..., 0] == 0)
    # the dense path too
    cube = jnp.asarray(smooth_random_map((48, 8), "cube"))
    gradient = jax.grad(lambda im: pf.prefilter(im, format="cube").sum())(cube)
    assert np.all(np.isfinite(gradient))


def test_prefilter_vmaps_over_a_batch_of_maps():
    images = np.stack([smooth_random_map((16, 32), "latlong", seed=s) for s in range(3)])
    batched = jax.vmap(lambda im: pf.prefilter(im, format="latlong"))(images)
    assert batched.shape == (3, 9, 3)
    for index in range(3):
        np.testing.assert_allclose(batched[index], pf.prefilter(images[index], format="latlong"), atol=1e-6)


def test_prefilter_dtypes():
    image = smooth_random_map((16, 32), "latlong")
    assert pf.prefilter(image, format="latlong").dtype == jnp.float32
    with jax.enable_x64(True):
        coeffs = pf.prefilter(image.astype(np.float64), format="latlong")
        assert coeffs.dtype == jnp.float64
        np.testing.assert_allclose(
            coeffs, slow_prefilter(image.astype(np.float64), "latlong"), rtol=1e-10, atol=1e-12
        )


def test_rh01_frame_is_change_frame_of_world():
    image = smooth_random_map((24, 24), "angular")
    world = pf.prefilter(image, format="angular")
    rh01 = pf.prefilter(image, format="angular", frame="rh01")
    np.testing.assert_allclose(rh01, il.change_frame(world, source="world", target="rh01"), atol=1e-5)


def test_non_finite_pixels_raise_at_the_boundary():
    image = smooth_random_map((16, 32), "latlong")
    image[3, 4, 2] = np.inf
    with pytest.raises(InvlightError, match=r"1 pixel.*row 3, column 4"):
        pf.prefilter(image, format="latlong")
    # under jit there is no check: the NaN/Inf shows in the coefficients, never hidden
    coeffs = jax.jit(lambda im: pf.prefilter(im, format="latlong"))(image)
    assert not np.all(np.isfinite(np.asarray(coeffs)))
    with pytest.raises(InvlightError, match="NaN or Inf"):
        pf.brute_force_irradiance(image, np.array([0.0, 0, 1]), format="latlong")


def test_bad_arguments_are_named():
    with pytest.raises(InvlightError, match=r"image must have shape \(H, W, C\)"):
        pf.prefilter(np.ones((16, 32)), format="latlong")
    with pytest.raises(InvlightError, match="frame"):
        pf.prefilter(np.ones((16, 32, 3)), format="latlong", frame="y-up")
    with pytest.raises(InvlightError, match="order"):
        pf.prefilter(np.ones((16, 32, 3)), format="latlong", order=-1)
    with pytest.raises(InvlightError, match="square"):
        pf.prefilter(np.ones((16, 32, 3)), format="angular")


# --- brute force and irradiance maps ------------------------------------------------------------


def test_brute_force_uniform_light_is_pi():
    for format, shape in (("angular", (64, 64)), ("cube", (96, 16)), ("exr-latlong", (33, 65))):
        normals = np.random.default_rng(0).normal(size=(50, 3))
        normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
        E = np.asarray(pf.brute_force_irradiance(np.ones(shape + (3,), np.float32), normals, format=format))
        # the pixel grid's quadrature of max(cos, 0): ~1e-3 at these sizes
        np.testing.assert_allclose(E, math.pi, rtol=3e-3)


def test_brute_force_matches_a_numpy_loop_and_chunking_does_not_matter():
    shape = (12, 24)
    image = smooth_random_map(shape, "latlong")
    normals = np.random.default_rng(2).normal(size=(7, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    expected = np.zeros((7, 3))
    for i, j, d, omega in slow_pixels(shape, "latlong"):
        expected += np.maximum(normals @ np.array(d), 0)[:, None] * image[i, j] * omega
    calls = []
    got = pf.brute_force_irradiance(image, normals, format="latlong", chunk=3, progress=lambda *a: calls.append(a))
    np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-5)
    assert calls == [(3, 7), (6, 7), (7, 7)]
    one = pf.brute_force_irradiance(image, normals.reshape(7, 1, 3), format="latlong")
    assert one.shape == (7, 1, 3)
    np.testing.assert_allclose(np.asarray(one)[:, 0], expected, rtol=1e-5)


def test_brute_force_blocks_padding_and_steps_do_not_change_the_result():
    # Blocks far smaller than the map and the normals: many pixel blocks, a padded last pixel
    # block (288 valid pixels in blocks of 7), padded normal blocks and short last steps; each
    # against the plain numpy loop of the definition (slow_pixels).
    shape = (12, 24)
    image = smooth_random_map(shape, "latlong")
    normals = np.random.default_rng(5).normal(size=(23, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    normals[4] = 0.0  # a zero normal gives 0
    expected = np.zeros((23, 3))
    for i, j, d, omega in slow_pixels(shape, "latlong"):
        expected += np.maximum(normals @ np.array(d), 0)[:, None] * image[i, j] * omega
    assert np.all(expected[4] == 0)
    for settings, chunk in ((pf.BruteForceSettings(normals_per_block=2, pixels_per_block=7), None),
                            (pf.BruteForceSettings(normals_per_block=4, pixels_per_block=64,
                                                   entries_per_step=9 * 288), None),
                            (pf.BruteForceSettings(normals_per_block=3, pixels_per_block=288), 5),
                            (pf.BruteForceSettings(pixels_per_block=1000), None)):
        calls = []
        got = pf.brute_force_irradiance(image, normals, format="latlong", chunk=chunk, settings=settings,
                                        progress=lambda *a: calls.append(a))
        np.testing.assert_allclose(np.asarray(got), expected, rtol=1e-5, atol=1e-7)
        assert calls[-1] == (23, 23) and [done for done, _ in calls] == sorted({done for done, _ in calls})
    with pytest.raises(InvlightError, match="pixels_per_block must be a positive integer; got 0"):
        pf.BruteForceSettings(pixels_per_block=0)
    with pytest.raises(InvlightError, match="chunk must be a positive integer; got 0"):
        pf.brute_force_irradiance(image, normals, format="latlong", chunk=0)


def test_brute_force_is_differentiable_and_jit_able():
    # d/dL_p Σ_n E(n) = Σ_n max(n · ω_p, 0) Ω_p per channel: the Lambert weights (slow_pixels)
    shape = (8, 16)
    image = smooth_random_map(shape, "latlong")
    normals = np.random.default_rng(6).normal(size=(5, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    settings = pf.BruteForceSettings(normals_per_block=2, pixels_per_block=16)
    gradient = jax.grad(lambda im: pf.brute_force_irradiance(im, normals, format="latlong", settings=settings).sum())(
        jnp.asarray(image))
    expected = np.zeros(shape)
    for i, j, d, omega in slow_pixels(shape, "latlong"):
        expected[i, j] = np.maximum(normals @ np.array(d), 0).sum() * omega
    np.testing.assert_allclose(np.asarray(gradient), np.repeat(expected[..., None], 3, axis=-1), rtol=1e-5, atol=1e-9)
    eager = pf.brute_force_irradiance(image, normals, format="latlong", settings=settings)
    jitted = jax.jit(lambda im, n: pf.brute_force_irradiance(im, n, format="latlong", settings=settings))(
        image, normals)
    np.testing.assert_allclose(np.asarray(jitted), np.asarray(eager), rtol=1e-6)


def test_nine_term_irradiance_of_a_directional_source_misses_by_three_32nds():
    # A single bright pixel: the 9-term irradiance differs from the exact clamped cosine by at
    # most 3/32 of the peak, at the terminator (PAPER.md); and it goes negative behind.
    shape = (64, 128)
    image = np.zeros(shape + (3,), np.float32)
    image[20, 40] = 1.0
    normals = em.pixel_directions((128, 256), "latlong")
    exact = np.asarray(pf.brute_force_irradiance(image, normals, format="latlong"))[..., 0]
    nine = np.asarray(il.irradiance(pf.prefilter(image, format="latlong"), normals))[..., 0]
    peak = exact.max()
    assert np.max(np.abs(nine - exact)) / peak == pytest.approx(3 / 32, rel=0.02)
    assert nine.min() < -0.03 * peak  # the negative lobe: 1/4 + x/2 + 5/32 (3x² − 1) < 0


def test_irradiance_map_formats_and_frames():
    image = smooth_random_map((32, 64), "latlong")
    coeffs = pf.prefilter(image, format="latlong")
    for format, shape in (("angular", (32, 32)), ("vcross", (32, 24)), ("latlong", (8, 16))):
        E = np.asarray(pf.irradiance_map(coeffs, format=format, shape=shape))
        valid = em.valid_pixels(shape, format)
        expected = np.asarray(il.irradiance(coeffs, em.pixel_directions(shape, format).astype(np.float32)))
        np.testing.assert_allclose(E[valid], expected[valid], rtol=1e-5)
        assert np.all(E[~valid] == 0)
    rh01 = pf.prefilter(image, format="latlong", frame="rh01")
    np.testing.assert_allclose(
        pf.irradiance_map(rh01, format="latlong", shape=(8, 16), frame="rh01"),
        pf.irradiance_map(coeffs, format="latlong", shape=(8, 16)),
        rtol=1e-4,
    )


@pytest.mark.slow
def test_prefiltered_irradiance_matches_brute_force_on_a_smooth_map():
    image = smooth_random_map((48, 96), "latlong")
    result = pf.irradiance_error(image, format="latlong", orders=(0, 2, 4), shape=(16, 32))
    assert result.average[1] < 1e-2 and result.average[2] < result.average[1] < result.average[0]
    assert set(result.as_dict()) == {0, 2, 4}


# --- real maps (../shared/data) -----------------------------------------------------------------


@pytest.fixture(scope="module")
def grace(shared_data):
    image, _ = read_envmap(shared_data / "probes" / "grace_probe.hdr", format="angular")
    return image


@pytest.mark.shared_data
@pytest.mark.slow
def test_grace_cathedral_reproduces_the_papers_coefficients(grace):
    coeffs = np.asarray(pf.prefilter(grace / 32, format="angular", frame="rh01"), np.float64)
    relative = (coeffs - GRACE_RH01) / GRACE_RH01[0]
    print("Grace (rh01) − paper, in units of L00 per channel:\n", np.round(relative, 4))
    assert np.max(np.abs(relative)) < 0.01


@pytest.mark.shared_data
@pytest.mark.slow
def test_grace_probe_and_vertical_cross_agree_up_to_exposure(grace, shared_data):
    cross, format = read_envmap(shared_data / "envmaps" / "grace_cross.exr")
    assert format == "vcross"
    probe = np.asarray(pf.prefilter(grace, format="angular"), np.float64)
    crossed = np.asarray(pf.prefilter(cross, format=format), np.float64)
    scale = np.sum(probe * crossed) / np.sum(crossed * crossed)  # least-squares exposure
    print(f"grace_probe / grace_cross exposure: {scale:.5f} (2^{math.log2(scale):.3f})")
    assert math.log2(scale) == pytest.approx(-2.0, abs=0.02)  # 2^5 vs 2^7 (SOURCES.md)
    assert np.max(np.abs(scale * crossed - probe) / probe[0]) < 0.005


@pytest.mark.shared_data
@pytest.mark.slow
def test_grace_probe_and_pbrt_latlong_agree_after_the_mirror(grace, shared_data):
    image, format = read_envmap(shared_data / "envmaps" / "grace_latlong.exr")
    assert format == "latlong"
    probe = np.asarray(pf.prefilter(grace, format="angular"), np.float64)
    # pbrt's map is a mirror image of ours: upside down (θ → π − θ, a reflection z → −z)
    mirrored = np.asarray(pf.prefilter(image[::-1], format=format), np.float64)
    scale = np.sum(probe * mirrored) / np.sum(mirrored * mirrored)
    assert math.log2(scale) == pytest.approx(5.0, abs=0.02)  # the probe is 2^5 brighter
    assert np.max(np.abs(scale * mirrored - probe) / probe[0]) < 0.005
    unmirrored = np.asarray(pf.prefilter(image, format=format), np.float64)
    assert np.max(np.abs(scale * unmirrored - probe) / probe[0]) > 0.1


@pytest.mark.shared_data
@pytest.mark.slow
def test_stage_latlong_and_cube_give_the_same_coefficients(shared_data):
    envmaps = shared_data / "envmaps"
    latlong, latlong_format = read_envmap(envmaps / "StageEnvLatLong.exr")
    cube, cube_format = read_envmap(envmaps / "StageEnvCube.exr")
    assert (latlong_format, cube_format) == ("exr-latlong", "cube")
    a = np.asarray(pf.prefilter(latlong, format=latlong_format), np.float64)
    b = np.asarray(pf.prefilter(cube, format=cube_format), np.float64)
    relative = np.abs(a - b) / a[0]
    print("Stage latlong vs cube, |difference| / L00:", relative.max())
    assert relative.max() < 2e-3
    assert np.max(np.abs(b[0] / a[0] - 1)) < 1e-3  # SOURCES.md: L00 agree to 0.1 %


@pytest.mark.shared_data
@pytest.mark.slow
@pytest.mark.parametrize(
    "name,format,average",
    [
        ("probes/campus_probe.hdr", "angular", 0.011),
        ("envmaps/venice_sunset_1k.hdr", "auto", 0.01),
        # The two maps with the strongest small sources: measured 1.58 % and 1.97 % of the peak
        # on average, above the paper's "about 1 %", while their residual energy (0.15 %, 0.23 %)
        # stays well under the 0.78 % of a directional source.
        ("probes/grace_probe.hdr", "angular", 0.017),
        ("envmaps/StageEnvLatLong.exr", "auto", 0.021),
    ],
)
def test_nine_term_irradiance_of_real_maps_is_within_about_one_percent(shared_data, name, format, average):
    image, format = read_envmap(shared_data / name, format=format)
    result = pf.irradiance_error(image, format=format, orders=(0, 1, 2, 4))
    figures = {order: {k: round(100 * v, 3) for k, v in values.items()} for order, values in result.as_dict().items()}
    print(f"{name}: errors in % by order: {figures}")
    nine = result.orders.index(2)
    # the paper's measure: errors as fractions of the peak irradiance (average ~1 %, max < 5 %)
    assert result.average_of_peak[nine] < average
    assert result.maximum_of_peak[nine] < 0.07
    assert result.energy[nine] ** 2 < 0.0078  # residual energy below the 0.78 % worst case
    # more terms, less error (odd l > 1 add nothing: Â_3 = 0)
    assert result.average[3] < result.average[2] < result.average[1] < result.average[0]


@pytest.mark.shared_data
def test_brute_force_on_a_real_probe_matches_the_plain_float64_sum(shared_data):
    # The culled blocks (k-d leaves of a 900 × 900 angular probe, pairs summed in closed form)
    # against the plain Σ_p max(n · ω_p, 0) Ω_p L_p in float64 numpy over the same pixels.
    image, format = read_envmap(shared_data / "probes" / "rnl_probe.hdr", format="angular")
    normals = np.random.default_rng(7).normal(size=(300, 3))
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    inside = em.valid_pixels(image.shape[:2], format).reshape(-1)
    directions = em.pixel_directions(image.shape[:2], format).reshape(-1, 3)[inside]
    weighted = image.reshape(-1, 3)[inside].astype(np.float64) * em.solid_angles(image.shape[:2], format).reshape(-1)[
        inside, None]
    expected = np.concatenate([np.maximum(part @ directions.T, 0.0) @ weighted for part in np.split(normals, 10)])
    got = np.asarray(pf.brute_force_irradiance(image, normals, format=format), np.float64)
    np.testing.assert_allclose(got, expected, rtol=2e-5)


# --- windowing ----------------------------------------------------------------------------------


def test_window_factors_follow_sloans_definitions():
    np.testing.assert_allclose(pf.window_factors(2, window="hanning", width=4), [1, (1 + math.cos(math.pi / 4)) / 2, 0.5])
    lanczos = pf.window_factors(2, window="lanczos", width=3)
    np.testing.assert_allclose(lanczos, [1, math.sin(math.pi / 3) / (math.pi / 3), math.sin(2 * math.pi / 3) / (2 * math.pi / 3)])
    np.testing.assert_allclose(pf.window_factors(2, window="hanning", width=1.5), [1, 0.25, 0])  # l ≥ width → 0
    with pytest.raises(InvlightError, match="window"):
        pf.window_factors(2, window="gauss")


@pytest.mark.parametrize("window", ["hanning", "lanczos"])
def test_windowing_removes_the_negative_irradiance_of_a_bright_source(window):
    # a very bright small source over a dim sky: the 9-term irradiance is negative behind it
    shape = (64, 128)
    image = np.full(shape + (3,), 0.01, np.float32)
    image[10:12, 30:32] = 1e4
    coeffs = pf.prefilter(image, format="latlong")
    E = np.asarray(pf.irradiance_map(coeffs, format="latlong", shape=(64, 128)))
    assert E.min() < 0
    windowed = pf.window_coefficients(coeffs, window=window)
    E = np.asarray(pf.irradiance_map(windowed, format="latlong", shape=(64, 128)))
    assert E.min() >= -1e-6 * E.max()
    # L00 (the total power) is never changed by a window
    np.testing.assert_allclose(windowed[0], coeffs[0])


def test_default_width_is_the_widest_non_negative_window():
    # the delta response Σ w_l Â_l (2l+1)/4π P_l(cos γ) is ≥ 0 at the chosen width and
    # negative somewhere just beyond it
    for order in (2, 4):
        width = pf.widest_non_negative_width(order, window="lanczos")
        at = delta_response_minimum(pf.window_factors(order, window="lanczos", width=width))
        beyond = delta_response_minimum(pf.window_factors(order, window="lanczos", width=width * 1.01))
        assert at >= -1e-12 and beyond < 0
        np.testing.assert_array_equal(pf.window_factors(order, window="lanczos"),
                                      pf.window_factors(order, window="lanczos", width=width))
