"""Environment-map formats: conventions, exact solid angles, inverse mapping, detection, resampling."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from invlight import envmap as em
from invlight.errors import InvlightError
from invlight.io import read_envmap
from invlight.frames import frame_matrix

from helpers import unit_vectors

# One small shape per format (cube: 6 faces of 8; crosses: faces of 8).
SHAPES = {
    "latlong": (16, 32),
    "exr-latlong": (17, 33),
    "angular": (24, 24),
    "mirrorball": (24, 24),
    "cube": (48, 8),
    "vcross": (32, 24),
    "hcross": (24, 32),
}
ODD = {"angular": (25, 25), "mirrorball": (25, 25), "latlong": (15, 30)}


def angle_between(a, b):
    return np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))


# --- solid angles -------------------------------------------------------------------------------


@pytest.mark.parametrize("format", list(SHAPES))
@pytest.mark.parametrize("scale", [1, 4])
def test_solid_angles_sum_to_four_pi(format, scale):
    shape = tuple(s * scale for s in SHAPES[format])
    if format == "exr-latlong":
        shape = (16 * scale + 1, 32 * scale + 1)
    omega = em.solid_angles(shape, format)
    assert omega.shape == shape
    assert np.all(omega >= 0)
    np.testing.assert_allclose(omega.sum(), 4 * math.pi, rtol=1e-12)


@pytest.mark.parametrize("format,shape", list(ODD.items()))
def test_solid_angles_sum_to_four_pi_odd_sizes(format, shape):
    np.testing.assert_allclose(em.solid_angles(shape, format).sum(), 4 * math.pi, rtol=1e-12)


def _numerical_solid_angles(shape, format, samples=96):
    """Independent reference: midpoint sub-sampling of each format's solid-angle density.

    Densities from the formats' definitions (docs/conventions.md / ImfEnvmap.cpp), not the module.
    """
    height, width = shape
    offsets = (np.arange(samples) + 0.5) / samples
    if format == "latlong":
        theta = np.pi * (np.arange(height)[:, None] + offsets[None, :]) / height  # (H, n)
        band = np.sin(theta).mean(axis=1) * np.pi / height
        return np.repeat(band[:, None] * 2 * np.pi / width, width, axis=1)
    if format == "exr-latlong":
        step = np.pi / (height - 1)
        latitude = np.pi / 2 - step * np.arange(height)
        # a pixel is the cell of half a step around its centre, clipped at the poles
        top = np.minimum(latitude + step / 2, np.pi / 2)
        bottom = np.maximum(latitude - step / 2, -np.pi / 2)
        lat = bottom[:, None] + (top - bottom)[:, None] * offsets[None, :]
        band = np.cos(lat).mean(axis=1) * (top - bottom)
        columns = np.full(width, 2 * np.pi / (width - 1))
        columns[[0, -1]] /= 2
        return band[:, None] * columns[None, :]
    if format in ("angular", "mirrorball"):
        size = height
        j = np.arange(size)[:, None] + offsets[None, :]  # (S, n)
        u = 2 * j / size - 1
        v = 1 - 2 * j / size
        uu = u[None, :, None, :]
        vv = v[:, None, :, None]
        r = np.sqrt(uu**2 + vv**2)
        if format == "angular":
            density = np.where(r < 1, np.pi * np.sin(np.pi * r) / np.where(r > 0, r, 1), 0)
        else:
            density = np.where(r < 1, 4.0, 0.0)
        return density.mean(axis=(2, 3)) * (2 / size) ** 2
    # cube-like: density (1 + a² + b²)^(−3/2) on each face
    if format == "cube":
        size = width
        grid = np.linspace(-1, 1, size)
        step = 2 / (size - 1)
        low = np.maximum(grid - step / 2, -1)
        high = np.minimum(grid + step / 2, 1)
        faces = [(k, 0) for k in range(6)]
    else:
        size = width // (3 if format == "vcross" else 4)
        low = 2 * np.arange(size) / size - 1
        high = low + 2 / size
        tiles = [(0, 1), (1, 0), (1, 1), (1, 2), (2, 1)]
        faces = tiles + ([(3, 1)] if format == "vcross" else [(1, 3)])
    a = low[:, None] + (high - low)[:, None] * offsets[None, :]  # (s, n)
    density = (1 + a[None, :, None, :] ** 2 + a[:, None, :, None] ** 2) ** -1.5
    face = density.mean(axis=(2, 3)) * (high - low)[None, :] * (high - low)[:, None]
    result = np.zeros(shape)
    for tile_row, tile_col in faces:
        result[tile_row * size : (tile_row + 1) * size, tile_col * size : (tile_col + 1) * size] = face
    return result


@pytest.mark.parametrize("format", list(SHAPES))
def test_solid_angles_match_numerical_integration(format):
    shape = SHAPES[format]
    exact = em.solid_angles(shape, format)
    reference = _numerical_solid_angles(shape, format)
    # Midpoint sub-sampling: O(1/n²) inside, O(1/n) for pixels cut by the disc's rim (mirrorball
    # density jumps there). Tolerance relative to the largest pixel.
    tolerance = (3e-3 if format == "mirrorball" else 2e-4) * exact.max()
    np.testing.assert_allclose(exact, reference, atol=tolerance)


def test_cube_solid_angles_are_exact_not_the_differential_approximation():
    # The (1 + a² + b²)^(−3/2) centre approximation misses the exact value by ~1 % at a
    # coarse 4 × 4 face; the exact value is what the atan2 formula gives for that rectangle.
    omega = em.solid_angles((16, 12), "vcross")
    # front face, top-left pixel: a ∈ [−1, −½], b ∈ [½, 1]
    F = lambda a, b: math.atan2(a * b, math.sqrt(1 + a * a + b * b))
    exact = F(-0.5, 1) - F(-1, 1) - F(-0.5, 0.5) + F(-1, 0.5)
    assert omega[4, 4] == pytest.approx(exact, rel=1e-12)
    approximation = 0.25 * (1 + 0.75**2 + 0.75**2) ** -1.5
    assert abs(approximation - exact) / exact > 5e-3


# --- directions: conventions --------------------------------------------------------------------


@pytest.mark.parametrize("format", list(SHAPES))
def test_directions_are_unit_on_valid_pixels_and_zero_elsewhere(format):
    shape = SHAPES[format]
    d = em.pixel_directions(shape, format)
    valid = em.valid_pixels(shape, format)
    assert d.shape == shape + (3,) and d.dtype == np.float64
    np.testing.assert_allclose(np.linalg.norm(d[valid], axis=-1), 1, atol=1e-12)
    assert np.all(d[~valid] == 0)
    assert np.array_equal(valid, em.solid_angles(shape, format) > 0)


def test_latlong_conventions():
    height, width = 64, 128
    rows, cols = em.direction_to_pixel(np.eye(3), (height, width), "latlong")
    # +x: the centre column (between columns 63 and 64), on the horizon
    assert (rows[0], cols[0]) == pytest.approx((height / 2, width / 2))
    assert rows[2] == pytest.approx(0.0)  # +z: the top edge
    d = em.pixel_directions((height, width), "latlong")
    assert d[0, 0, 2] > 0.999  # row 0 is the zenith
    # moving right from the centre turns toward −y; the pixel right of centre looks at −y side
    assert d[height // 2, width // 2, 1] < 0 and d[height // 2, width // 2 - 1, 1] > 0
    # a quarter turn right of the centre looks along −y
    assert (rows[1], cols[1]) == pytest.approx((height / 2, width / 4))  # +y is left of centre


def test_angular_conventions_and_rh01_relation():
    size = 64
    rows, cols = em.direction_to_pixel(np.eye(3), (size, size), "angular")
    assert (rows[0], cols[0]) == pytest.approx((size / 2, size / 2))  # centre looks along +x
    assert cols[2] == pytest.approx(size / 2) and rows[2] < size / 2  # +z is image up
    assert cols[1] < size / 2 and rows[1] == pytest.approx(size / 2)  # +y is left: right is −y
    # +z half way to the rim (θ = π/2 at r = ½): row = S/4
    assert rows[2] == pytest.approx(size / 4)
    d = em.pixel_directions((size, size), "angular")
    valid = em.valid_pixels((size, size), "angular")
    j, i = np.meshgrid(np.arange(size), np.arange(size))
    u = 2 * (j + 0.5) / size - 1
    v = 1 - 2 * (i + 0.5) / size
    r = np.hypot(u, v)
    inside = valid & (r <= 1)
    theta = np.pi * r
    expected_rh01 = np.stack([u / r * np.sin(theta), v / r * np.sin(theta), np.cos(theta)], -1)
    # d_world = F d_rh01, so d_rh01 = Fᵀ d_world
    d_rh01 = d @ frame_matrix("rh01")
    np.testing.assert_allclose(d_rh01[inside], expected_rh01[inside], atol=1e-12)


def test_mirrorball_conventions():
    size = 64
    d = em.pixel_directions((size, size), "mirrorball")
    j, i = np.meshgrid(np.arange(size), np.arange(size))
    u = 2 * (j + 0.5) / size - 1
    v = 1 - 2 * (i + 0.5) / size
    r2 = u * u + v * v
    inside = r2 <= 1
    depth = np.sqrt(np.maximum(1 - r2, 0))
    normal = np.stack([-depth, -u, v], -1)
    expected = 2 * depth[..., None] * normal + np.array([1.0, 0, 0])
    np.testing.assert_allclose(d[inside], expected[inside], atol=1e-12)
    rows, cols = em.direction_to_pixel(np.array([[-1.0, 0, 0], [0, 0, 1]]), (size, size), "mirrorball")
    assert (rows[0], cols[0]) == pytest.approx((size / 2, size / 2))  # the centre reflects −x
    # +z reflects off the normal (−1, 0, 1)/√2: v = 1/√2 above the centre
    assert rows[1] == pytest.approx((1 - 1 / math.sqrt(2)) * size / 2)


def _exr_latlong_direction(shape, x, y):
    """LatLongMap::direction of ImfEnvmap.cpp, transcribed (OpenEXR's y-up frame)."""
    height, width = shape
    latitude = -np.pi * (y / (height - 1) - 0.5)
    longitude = -2 * np.pi * (x / (width - 1) - 0.5)
    return np.array(
        [np.sin(longitude) * np.cos(latitude), np.sin(latitude), np.cos(longitude) * np.cos(latitude)]
    )


def _exr_cube_direction(size, face, px, py):
    """CubeMap::direction of ImfEnvmap.cpp, with pixelPosition inverted, transcribed (y up).

    (px, py) is the pixel column and row *within the face's tile* of the image.
    """
    top = size - 1
    # pixelPosition: image (x, y) from position-in-face (pif.x, pif.y), per face
    pif = {
        0: (top - py, px),  # +X: x = pif.y, y = max − pif.x
        1: (top - py, top - px),  # −X: x = max − pif.y, y = max − pif.x
        2: (px, top - py),  # +Y: x = pif.x, y = max − pif.y
        3: (px, py),  # −Y: x = pif.x, y = pif.y
        4: (top - px, top - py),  # +Z: x = max − pif.x, y = max − pif.y
        5: (px, top - py),  # −Z
    }[face]
    a, b = (2 * p / top - 1 for p in pif)
    return {
        0: (1, a, b),
        1: (-1, a, b),
        2: (a, 1, b),
        3: (a, -1, b),
        4: (a, b, 1),
        5: (a, b, -1),
    }[face]


def test_exr_latlong_follows_imfenvmap():
    shape = (9, 17)
    d = em.pixel_directions(shape, "exr-latlong")
    to_world = frame_matrix("openexr")
    for y in range(shape[0]):
        for x in range(shape[1]):
            np.testing.assert_allclose(d[y, x], to_world @ _exr_latlong_direction(shape, x, y), atol=1e-12)
    # same orientation as latlong: row 0 the zenith, centre column +x, right turns to −y
    assert d[0, 0] == pytest.approx([0, 0, 1], abs=1e-12)
    assert d[4, 8] == pytest.approx([1, 0, 0], abs=1e-12)
    assert d[4, 9, 1] < 0


def test_exr_cube_follows_imfenvmap():
    size = 5
    d = em.pixel_directions((6 * size, size), "cube")
    to_world = frame_matrix("openexr")
    for face in range(6):
        for py in range(size):
            for px in range(size):
                expected = np.asarray(_exr_cube_direction(size, face, px, py), float)
                expected = to_world @ (expected / np.linalg.norm(expected))
                np.testing.assert_allclose(d[face * size + py, px], expected, atol=1e-12)


def test_crosses_are_continuous_across_face_seams():
    # Unfolded cube: neighbouring pixels across every seam of the layout look in nearby
    # directions (less than two pixel widths apart), and the front face is centred on +x.
    for format, shape in (("vcross", (64, 48)), ("hcross", (48, 64))):
        d = em.pixel_directions(shape, format)
        valid = em.valid_pixels(shape, format)
        s = 16
        assert d[s + s // 2, s + s // 2] @ [1, 0, 0] > 0.99  # front centre ≈ +x
        assert d[s // 2, s + s // 2] @ [0, 0, 1] > 0.99  # top ≈ +z
        assert d[s + s // 2, 2 * s + s // 2] @ [0, -1, 0] > 0.99  # right ≈ −y
        limit = 2 * (2 / s)
        for axis in (0, 1):
            a = d[:-1] if axis == 0 else d[:, :-1]
            b = d[1:] if axis == 0 else d[:, 1:]
            both = (valid[:-1] & valid[1:]) if axis == 0 else (valid[:, :-1] & valid[:, 1:])
            assert angle_between(a[both], b[both]).max() < limit
        # the back face of the vertical cross continues the bottom face (it is upside down)
        if format == "vcross":
            assert angle_between(d[3 * s - 1, s:2 * s], d[3 * s, s:2 * s]).max() < limit
            assert angle_between(d[0, s:2 * s], d[4 * s - 1, s:2 * s]).max() < limit  # top ↔ back
        else:
            assert angle_between(d[s:2 * s, 0], d[s:2 * s, 4 * s - 1]).max() < limit  # left ↔ back


# --- inverse mapping ----------------------------------------------------------------------------


@pytest.mark.parametrize("format", list(SHAPES) + ["angular-odd"])
def test_pixel_direction_pixel_round_trip(format):
    shape = ODD["angular"] if format == "angular-odd" else SHAPES[format]
    format = format.replace("-odd", "")
    d = em.pixel_directions(shape, format)
    valid = em.valid_pixels(shape, format)
    rows, cols = em.direction_to_pixel(np.where(valid[..., None], d, [1.0, 0, 0]), shape, format)
    i, j = np.nonzero(valid)
    if format in ("angular", "mirrorball"):
        # rim pixels centred outside the disc take the circle's direction: leave them out
        u = 2 * (j + 0.5) / shape[1] - 1
        v = 1 - 2 * (i + 0.5) / shape[0]
        keep = u * u + v * v < 1
    elif format == "cube":
        # edge pixels lie on two faces at once: the round trip lands on one of them, so check
        # that it lands on a pixel of the same direction
        keep = np.ones(i.shape, bool)
        found = d[np.floor(rows[valid]).astype(int), np.floor(cols[valid]).astype(int)]
        np.testing.assert_allclose(found, d[valid], atol=1e-12)
        interior = ((i % shape[1]) > 0) & ((i % shape[1]) < shape[1] - 1) & (j > 0) & (j < shape[1] - 1)
        keep = interior
    else:
        keep = np.ones(i.shape, bool)
    np.testing.assert_allclose(rows[valid][keep], i[keep] + 0.5, atol=1e-9)
    np.testing.assert_allclose(cols[valid][keep], j[keep] + 0.5, atol=1e-9)


@pytest.mark.parametrize("format", list(SHAPES))
def test_direction_lands_in_the_pixel_that_contains_it(format):
    shape = tuple(4 * s for s in SHAPES[format])
    if format == "exr-latlong":
        shape = (65, 129)
    d = unit_vectors(2000, seed=3)
    rows, cols = em.direction_to_pixel(d, shape, format)
    i = np.clip(np.floor(rows).astype(int), 0, shape[0] - 1)
    j = np.clip(np.floor(cols).astype(int), 0, shape[1] - 1)
    assert em.valid_pixels(shape, format)[i, j].all()
    centres = em.pixel_directions(shape, format)[i, j]
    # the pixel's centre is within about one pixel's angular size of the direction
    size = np.sqrt(em.solid_angles(shape, format).max())
    # a mirror ball's pixels stretch without bound toward its rim (the +x direction behind the
    # ball): there the bound does not apply
    keep = d[:, 0] < 0.5 if format == "mirrorball" else np.ones(len(d), bool)
    assert angle_between(centres, d)[keep].max() < 1.5 * size


def test_direction_to_pixel_rejects_bad_directions():
    with pytest.raises(InvlightError, match="directions"):
        em.direction_to_pixel(np.zeros((2, 3)), (8, 16), "latlong")
    with pytest.raises(InvlightError, match=r"\(\.\.\., 3\)"):
        em.direction_to_pixel(np.zeros((2, 2)), (8, 16), "latlong")


# --- detection and validation -------------------------------------------------------------------


def test_detect_format_from_aspect_and_header():
    assert em.detect_format((512, 1024)) == "latlong"
    assert em.detect_format((1024, 768, 3)) == "vcross"
    assert em.detect_format((768, 1024)) == "hcross"
    assert em.detect_format((1536, 256)) == "cube"
    assert em.detect_format((500, 1000), header={"envmap": "latlong"}) == "exr-latlong"
    assert em.detect_format((1536, 256), header={"envmap": "cube"}) == "cube"
    with pytest.raises(InvlightError, match="--format"):
        em.detect_format((1000, 1000))
    with pytest.raises(InvlightError, match=r"700 × 500 image \(width × height\)"):
        em.detect_format((500, 700))


def test_bad_formats_and_shapes_are_named():
    with pytest.raises(InvlightError, match="format must be one of"):
        em.pixel_directions((8, 16), "equirect")
    with pytest.raises(InvlightError, match="square"):
        em.solid_angles((8, 16), "angular")
    with pytest.raises(InvlightError, match="3:4"):
        em.solid_angles((30, 24), "vcross")
    with pytest.raises(InvlightError, match="cube"):
        em.solid_angles((6, 1), "cube")


def test_tables_are_cached_and_read_only():
    a = em.pixel_directions((8, 16), "latlong")
    assert em.pixel_directions((8, 16, 3), "latlong") is a
    with pytest.raises(ValueError):
        a[0, 0, 0] = 1.0


# --- resampling ---------------------------------------------------------------------------------


def _smooth_map(shape, format):
    """A smooth positive map: 1 + a low-order polynomial in the direction, per channel."""
    d = em.pixel_directions(shape, format)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    image = np.stack([2 + x + 0.5 * y * z, 2 + y - 0.3 * x * x, 2 + z + 0.2 * x * y], -1)
    return np.where(em.valid_pixels(shape, format)[..., None], image, 0).astype(np.float32)


@pytest.mark.parametrize(
    "target,shape",
    [("cube", (6 * 48, 48)), ("vcross", (192, 144)), ("hcross", (144, 192)), ("angular", (128, 128)),
     ("mirrorball", (128, 128)), ("exr-latlong", (97, 193)), ("latlong", (64, 128))],
)
def test_resampling_round_trip(target, shape):
    source_shape = (96, 192)
    image = _smooth_map(source_shape, "latlong")
    there = em.resample(image, source_format="latlong", target_format=target, shape=shape)
    expected = _smooth_map(shape, target)
    valid = em.valid_pixels(shape, target)
    # bilinear interpolation of a smooth function: error O(h²) of the source pixel size
    np.testing.assert_allclose(np.asarray(there)[valid], expected[valid], atol=2e-3)
    assert np.all(np.asarray(there)[~valid] == 0)
    back = em.resample(there, source_format=target, target_format="latlong", shape=source_shape)
    if target in ("angular", "mirrorball"):
        # the back hemisphere is squeezed onto the rim of a disc map: compare away from it
        d = em.pixel_directions(source_shape, "latlong")
        keep = d[..., 0] > -0.5 if target == "angular" else d[..., 0] < 0.5
    else:
        keep = np.ones(source_shape, bool)
    np.testing.assert_allclose(np.asarray(back)[keep], image[keep], atol=6e-3)


def test_resampling_is_a_differentiable_jax_function():
    image = jnp.asarray(_smooth_map((16, 32), "latlong"))
    f = lambda im: em.resample(im, source_format="latlong", target_format="vcross", shape=(32, 24)).sum()
    np.testing.assert_allclose(jax.jit(f)(image), f(image), rtol=1e-6)
    gradient = jax.grad(f)(image)
    # every target pixel's weights sum to 1: the gradient of the sum is the pixel's "use count"
    np.testing.assert_allclose(gradient.sum() / 3, em.valid_pixels((32, 24), "vcross").sum(), rtol=1e-5)


def test_supersampled_resampling_averages_a_checkerboard():
    # 2 × 2 pixel checkerboard of 0 and 1 shrunk by 2 with 2 × 2 samples: every output pixel
    # sees two of each, so it is ½; without supersampling it aliases.
    i, j = np.meshgrid(np.arange(32), np.arange(64), indexing="ij")
    board = ((i + j) % 2).astype(np.float32)[..., None].repeat(3, -1)
    shrunk = em.resample(board, source_format="latlong", target_format="latlong", shape=(16, 32), samples=2)
    np.testing.assert_allclose(np.asarray(shrunk), 0.5, atol=1e-5)


# --- reading ------------------------------------------------------------------------------------


@pytest.mark.shared_data
def test_read_envmap_detects_real_formats(shared_data):
    envmaps = shared_data / "envmaps"
    image, format = read_envmap(envmaps / "StageEnvLatLong.exr")
    assert (format, image.shape, image.dtype) == ("exr-latlong", (500, 1000, 3), np.float32)
    assert read_envmap(envmaps / "StageEnvCube.exr").format == "cube"
    assert read_envmap(envmaps / "grace_cross.exr").format == "vcross"
    with pytest.raises(InvlightError, match="grace_probe.hdr.*--format"):
        read_envmap(shared_data / "probes" / "grace_probe.hdr")
    assert read_envmap(shared_data / "probes" / "grace_probe.hdr", format="angular").format == "angular"
    with pytest.raises(InvlightError, match="grace_cross.exr.*square"):
        read_envmap(envmaps / "grace_cross.exr", format="angular")


def test_read_envmap_rejects_non_finite_pixels(tmp_path):
    import OpenEXR

    image = np.ones((8, 16, 3), np.float32)
    image[2, 3, 1] = np.nan
    # invlight never writes NaN: write the file with OpenEXR itself
    with OpenEXR.File({"type": OpenEXR.scanlineimage}, {"RGB": image}) as exr:
        exr.write(str(tmp_path / "nan.exr"))
    with pytest.raises(InvlightError, match="nan.exr"):
        read_envmap(tmp_path / "nan.exr")
