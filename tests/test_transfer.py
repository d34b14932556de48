"""Transfer vectors (invlight.transfer): exact without occlusion, converging with the sample
count against references that cast no rays, and consistent with the brute-force shadowed
renderer.

References used here, none of them from the code under test:

- **Closed form without occlusion**: T_lm = Â_l Y_lm(n) (eq 7).
- **Open-top box, analytic visibility**: from a point on the floor of a box open at the top,
  a direction escapes exactly when it passes through the top opening (the walls are vertical),
  so T_lm = ∫∫_opening Y_lm(ω) cos θ dω over the opening's plane: with the opening at height h
  above the ray origin and ρ = |(X, Y, h)|, ω = (X, Y, h)/ρ, cos θ = h/ρ and dω = h/ρ³ dX dY.
  The integrand is smooth (no visibility edge left), so a 96 × 96 Gauss–Legendre rule is exact
  to ~1e-12. T_00 at the centre of the floor is also the classic point-to-parallel-square form
  factor (checked against its closed form).
- **Inside a closed box** every direction is blocked: T = 0 exactly, so the estimate measures
  the sample set's own quadrature error on the smooth integrand Y_lm(ω) cos θ.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

import invlight
from invlight import geometry
from invlight.errors import InvlightError
from invlight.sh import sh_basis
from invlight.transfer import (
    pixel_transfer,
    shade_transfer,
    transfer_vectors,
    unshadowed_transfer,
    vertex_transfer,
)

HEIGHT = 1.0  # wall height of the open box; floor [-1, 1]²


def open_box(height: float = HEIGHT) -> trimesh.Trimesh:
    """A floor [-1, 1]² at z = 0 and four vertical walls up to ``height``; no lid."""
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
    vertices = np.concatenate([np.c_[corners, np.zeros(4)], np.c_[corners, np.full(4, height)]])
    faces = [[0, 1, 2], [0, 2, 3]]
    for a in range(4):
        b = (a + 1) % 4
        faces += [[a, b, b + 4], [a, b + 4, a + 4]]
    return trimesh.Trimesh(vertices, faces, process=False)


def opening_reference(points, height, order=2, nodes=96):
    """T_lm of floor points of :func:`open_box`, by Gauss–Legendre over the opening's plane.

    ``height`` is the opening's height above the ray origins.
    """
    x, w = np.polynomial.legendre.leggauss(nodes)
    weights = np.outer(w, w)
    result = []
    for x0, y0 in np.asarray(points)[:, :2]:
        # the opening [-1, 1]² seen from (x0, y0): X in [-1 - x0, 1 - x0], Jacobian 1 × 1
        xx, yy = np.meshgrid(x - x0, x - y0, indexing="ij")
        rho = np.sqrt(xx**2 + yy**2 + height**2)
        directions = np.stack([xx, yy, np.full_like(xx, height)], -1) / rho[..., None]
        with jax.enable_x64(True):
            basis = np.asarray(sh_basis(jnp.asarray(directions, jnp.float64), order=order))
        result.append(np.einsum("ij,ijk->k", weights * height * height / rho**4, basis))
    return np.array(result)


def parallel_square_form_factor(half_side: float, height: float) -> float:
    """Form factor from a point to a parallel square (side 2 · half_side, centred above it).

    Four times the corner formula F = 1/(2π) [A/√(1+A²) atan(B/√(1+A²)) + B/√(1+B²) atan(A/√(1+B²))],
    A = B = half_side/height (e.g. Howell's catalogue of configuration factors, B-3).
    """
    a = half_side / height
    s = math.sqrt(1 + a * a)
    return 4 * (2 * a / s * math.atan(a / s)) / (2 * math.pi)


@pytest.fixture(scope="module")
def floor_points():
    rng = np.random.default_rng(1)
    points = np.c_[rng.uniform(-0.9, 0.9, (200, 2)), np.zeros(200)]
    normals = np.tile([0.0, 0.0, 1.0], (200, 1))
    return points, normals


def _origin_height(mesh):
    return HEIGHT - 1e-4 * float(mesh.scale)  # rays start ε = 1e-4 × scale above the floor


# --- without occlusion ---------------------------------------------------------------------


def test_convex_mesh_gives_the_closed_form_exactly():
    """An icosphere: no ray above a vertex's (or a pixel face's) plane meets the mesh, so the
    control-variate estimator returns Â_l Y_lm(n) exactly (float32 rounding), at any count."""
    mesh = geometry.primitive("icosphere", subdivisions=3)
    expected = np.asarray(unshadowed_transfer(mesh.vertex_normals))
    for samples in (1, 64, 256):
        got = vertex_transfer(mesh, samples=samples)
        np.testing.assert_allclose(got, expected, atol=2e-7)
    camera = geometry.orthographic_camera((3.0, 1.0, 2.0), width=24)
    gbuffer = geometry.render_normals(mesh, camera)
    got = pixel_transfer(mesh, gbuffer, samples=64)
    np.testing.assert_allclose(got, np.asarray(unshadowed_transfer(gbuffer.normals)), atol=2e-7)
    assert got.shape == (24, 24, 9) and got.dtype == np.float32
    assert np.all(got[~gbuffer.mask] == 0)


def test_unshadowed_transfer_is_the_kernel_times_the_basis():
    normals = np.array([[0.0, 0.0, 1.0], [0.3, -0.4, 0.5], [0.0, 0.0, 0.0], [np.nan, 0.0, 1.0]])
    got = np.asarray(unshadowed_transfer(normals))
    unit = normals[1] / np.linalg.norm(normals[1])
    a_hat = np.array([math.pi] + [2 * math.pi / 3] * 3 + [math.pi / 4] * 5)
    np.testing.assert_allclose(got[1], a_hat * np.asarray(sh_basis(unit)), rtol=1e-6)
    np.testing.assert_allclose(got[0, 0], math.pi * 0.5 / math.sqrt(math.pi), rtol=1e-6)
    assert np.all(got[2:] == 0)
    gradient = jax.grad(lambda n: unshadowed_transfer(n).sum())(jnp.asarray(normals, jnp.float32))
    assert np.all(np.isfinite(np.asarray(gradient)))


def test_sample_set_integrates_the_smooth_integrand():
    """Points inside a closed box: every ray is blocked, T = 0 exactly, and the estimate
    Â_l Y_lm(n) − (π/N) Σ_i Y_lm(ω_i) is the sample set's quadrature error for the smooth
    integrand Y_lm(ω) cos θ. RMS over 200 random points and normals, all 9 entries (measured):
    64 samples 9.5e-3, 256: 2.4e-3, 1024: 5.9e-4 — N^-1, against N^-1/2 for independent
    random directions (which would give 4x from 64 to 1024, not 16x)."""
    mesh = trimesh.creation.box(extents=(2.0, 2.0, 2.0))
    rng = np.random.default_rng(0)
    points = rng.uniform(-0.5, 0.5, (200, 3))
    normals = rng.normal(size=(200, 3))
    errors = {n: float(np.sqrt(np.mean(transfer_vectors(mesh, points, normals, samples=n) ** 2)))
              for n in (64, 256, 1024)}
    assert errors[1024] < 1e-3
    assert errors[256] < errors[64] / 3 and errors[1024] < errors[256] / 3
    assert errors[1024] < errors[64] / 10


# --- with occlusion: the open-top box --------------------------------------------------------


def test_reference_matches_the_form_factor():
    """The Gauss–Legendre reference reproduces the closed-form T_00 = Y00 · π F at the centre."""
    height = 0.8
    expected = 0.5 / math.sqrt(math.pi) * math.pi * parallel_square_form_factor(1.0, height)
    got = opening_reference(np.zeros((1, 3)), height)[0]
    assert abs(got[0] - expected) < 1e-12
    # symmetric point: only the m = 0 entries and (none else) survive
    assert np.all(np.abs(got[[1, 3, 4, 5, 7, 8]]) < 1e-12)


def test_open_box_converges_to_the_analytic_visibility(floor_points):
    """RMS error over 200 floor points and the 9 entries (T_00 is about 0.3–0.5), measured:
    64 samples 1.7e-2, 256: 5.7e-3, 1024: 1.9e-3 (4096: 6.9e-4): about N^-3/4, the rate of
    low-discrepancy sampling of a 2D integrand with a discontinuity (the walls' top edges),
    against N^-1/2 for independent random directions."""
    points, normals = floor_points
    mesh = open_box()
    reference = opening_reference(points, _origin_height(mesh))
    errors = {}
    for samples in (64, 256, 1024):
        got = transfer_vectors(mesh, points, normals, samples=samples, seed=3)
        errors[samples] = float(np.sqrt(np.mean((got - reference) ** 2)))
    assert errors[1024] < 3e-3
    assert errors[256] < errors[64] / 2 and errors[1024] < errors[256] / 2
    assert errors[1024] < errors[64] / 6
    # the occlusion is large: the unshadowed closed form is far off
    unshadowed = np.asarray(unshadowed_transfer(normals))
    assert np.sqrt(np.mean((unshadowed - reference) ** 2)) > 50 * errors[1024]


def test_higher_orders_extend_order_two_and_converge(floor_points):
    points, normals = floor_points[0][:50], floor_points[1][:50]
    mesh = open_box()
    low = transfer_vectors(mesh, points, normals, samples=1024, order=2)
    high = transfer_vectors(mesh, points, normals, samples=1024, order=4)
    assert high.shape == (50, 25)
    np.testing.assert_allclose(high[:, :9], low, atol=3e-7)  # same rays; the bases round apart
    reference = opening_reference(points, _origin_height(mesh), order=4)
    assert np.sqrt(np.mean((high - reference) ** 2)) < 3e-3
    # visibility makes the l = 3, 4 entries far from their unshadowed values (0 for l = 3)
    assert np.abs(reference[:, 9:16]).max() > 0.05


def test_numpy_engine_agrees_with_embree(floor_points):
    pytest.importorskip("embreex")
    points, normals = floor_points[0][:20], floor_points[1][:20]
    mesh = open_box()
    embree = transfer_vectors(mesh, points, normals, samples=256, engine="embree")
    numpy_engine = transfer_vectors(mesh, points, normals, samples=256, engine="triangle")
    # the same rays; at most a ray grazing an edge may differ (π/256 · |Y| ≈ 4e-3 each)
    assert np.mean(np.abs(embree - numpy_engine) > 1e-6) < 0.01
    np.testing.assert_allclose(embree, numpy_engine, atol=1e-2)


def test_chunking_seed_and_progress(floor_points):
    points, normals = floor_points[0][:8], floor_points[1][:8]
    mesh = open_box()
    whole = transfer_vectors(mesh, points, normals, samples=100, seed=7)
    calls = []
    for chunk in (1000, 64, 1):
        calls.clear()
        part = transfer_vectors(mesh, points, normals, samples=100, seed=7, chunk_rays=chunk,
                                progress=lambda done, total: calls.append((done, total)))
        np.testing.assert_array_equal(part, whole)
        assert calls[-1] == (8, 8)
        assert [d for d, _ in calls] == sorted(d for d, _ in calls)
    assert len(calls) == 8  # chunk_rays=1: one point per block (its 100 rays one at a time)
    assert not np.array_equal(transfer_vectors(mesh, points, normals, samples=100, seed=8), whole)


def test_face_index_culls_directions_below_the_face():
    """With face_index, rays start along the face normal and directions below the face plane
    are never blocked: a floor point with a tilted shading normal sees the open sky only."""
    mesh = trimesh.Trimesh([[-5, -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]], [[0, 1, 2], [0, 2, 3]],
                           process=False)
    point = np.array([[0.0, 0.0, 0.0]])
    tilted = np.array([[0.6, 0.0, 0.8]])
    culled = transfer_vectors(mesh, point, tilted, face_index=np.array([0]), samples=256)
    np.testing.assert_allclose(culled, np.asarray(unshadowed_transfer(tilted)), atol=2e-7)
    # without the face, the rays below the plane hit the plane itself (a 10 × 10 square)
    plain = transfer_vectors(mesh, point, tilted, samples=256)
    assert plain[0, 0] < culled[0, 0] - 0.05


# --- against the brute-force shadowed renderer ------------------------------------------------


def _box_on_plane():
    plane = trimesh.creation.box(extents=(4.0, 4.0, 0.1))
    plane.apply_translation((0.0, 0.0, -0.05))
    box = trimesh.creation.box(extents=(0.6, 0.6, 1.5))
    box.apply_translation((0.3, 0.2, 0.75))
    return trimesh.util.concatenate([plane, box])


@pytest.mark.slow
def test_shaded_transfer_matches_the_shadowed_renderer():
    """A tall box on a plane under the bundled map's 9 prefiltered coefficients L.

    What is exactly comparable: with coefficients as lighting, ``render_image(...,
    shadows=True)`` computes albedo/π · [E_9(n) − Σ_k I_k (1 − V_k) max(n·ω_k, 0)] with
    I_k = L_9(ω_k) dω_k on a lat-long grid, and T·L/π is albedo/π · [E_9(n) − ∫ (1 − V)
    max(n·ω, 0) L_9(ω) dω]: the same integral of the same band-limited radiance L_9 with the same
    visibility and the same face-plane convention, by two quadratures (a midpoint grid there, the
    golden-ratio lattice here). Rendering the map itself would not be comparable: with shadows,
    the map's bands above 2 reach the pixels (visibility is not band-limited) and 9 coefficients
    cannot carry them. Measured (48 × 48 image, 1024 samples): RMS difference 1.5e-3 at grid
    resolution 64, 9e-4 at 128, against a shadow effect of 6.5e-2 RMS on values near 0.75.
    """
    from invlight import synth
    from invlight.prefiltering import prefilter
    from invlight.render import render_image

    mesh = _box_on_plane()
    camera = geometry.perspective_camera((3.0, -2.5, 3.0), target=(0.0, 0.0, 0.3), width=24, fov=50)
    gbuffer = geometry.render_normals(mesh, camera, smooth=False)
    envmap, format, _ = synth.bundled_envmap()
    coeffs = np.asarray(prefilter(envmap, format=format))
    transfer = pixel_transfer(mesh, gbuffer, samples=1024)
    shaded = np.asarray(shade_transfer(coeffs, transfer))
    rendered = render_image(coeffs, gbuffer, shadows=True, mesh=mesh, shadow_resolution=64)
    unshadowed = render_image(coeffs, gbuffer)
    mask = gbuffer.mask
    difference = np.sqrt(np.mean((shaded - rendered)[mask] ** 2))
    shadow_effect = np.sqrt(np.mean((unshadowed - rendered)[mask] ** 2))
    assert shadow_effect > 0.03
    assert difference < 0.05 * shadow_effect
    assert np.all(shaded[~mask] == 0)


def test_convex_mesh_shaded_transfer_equals_shade():
    mesh = geometry.primitive("icosphere", subdivisions=3)
    gbuffer = geometry.render_normals(mesh, geometry.orthographic_camera((0.0, -3.0, 1.0), width=16))
    coeffs = np.random.default_rng(2).normal(size=(9, 3)).astype(np.float32)
    coeffs[0] += 3.0
    shaded = np.asarray(shade_transfer(coeffs, pixel_transfer(mesh, gbuffer, samples=32), albedo=0.7))
    expected = np.asarray(invlight.shade(coeffs, gbuffer.normals, albedo=0.7))
    np.testing.assert_allclose(shaded, expected, atol=1e-5)


# --- shade_transfer -------------------------------------------------------------------------


def test_shade_transfer_gradient_is_the_transfer_over_pi():
    rng = np.random.default_rng(4)
    transfer = jnp.asarray(rng.normal(size=(5, 7, 16)), jnp.float32)
    coeffs = jnp.asarray(rng.normal(size=(9, 3)), jnp.float32)
    albedo = jnp.asarray(rng.uniform(0.2, 0.9, size=(5, 7)), jnp.float32)
    values = shade_transfer(coeffs, transfer, albedo=albedo)
    assert values.shape == (5, 7, 3)
    np.testing.assert_allclose(values, albedo[..., None] * (transfer[..., :9] @ coeffs) / np.pi, rtol=1e-5,
                               atol=1e-6)
    # d(pixel[i, j, c]) / d(coeffs[k, c]) = albedo · T_k / π: the sum over pixels of one channel
    gradient = jax.grad(lambda c: shade_transfer(c, transfer, albedo=albedo)[..., 1].sum())(coeffs)
    expected = np.einsum("ij,ijk->k", albedo, transfer[..., :9]) / np.pi
    assert np.all(np.isfinite(np.asarray(gradient)))
    np.testing.assert_allclose(gradient[:, 1], expected, rtol=1e-5)
    assert np.all(np.asarray(gradient[:, [0, 2]]) == 0)
    jitted = jax.jit(lambda c, t: shade_transfer(c, t, albedo=0.5))(coeffs, transfer)
    np.testing.assert_allclose(jitted, 0.5 * (transfer[..., :9] @ coeffs) / np.pi, rtol=1e-5, atol=1e-6)


def test_white_surface_under_unit_radiance_is_one():
    coeffs = np.zeros((9, 1), np.float32)
    coeffs[0, 0] = 2 * math.sqrt(math.pi)  # uniform unit radiance
    value = shade_transfer(coeffs, unshadowed_transfer(np.array([[0.2, 0.3, -0.9]])))
    np.testing.assert_allclose(value, [[1.0]], rtol=1e-6)


# --- bad input ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "change, words",
    [
        (dict(points=np.zeros((3, 2))), "points must have shape (P, 3)"),
        (dict(normals=np.ones((2, 3))), "normals must have the shape of points (3, 3)"),
        (dict(points=np.array([[0, 0, 0], [np.nan, 0, 0], [0, 0, 0]])), "points must be finite"),
        (dict(normals=np.array([[0, 0, 1], [0, 0, np.inf], [0, 0, 1]])), "normals must be finite"),
        (dict(normals=np.array([[0, 0, 1], [0, 0, 0], [0, 0, 1]])), "normals must be non-zero"),
        (dict(samples=0), "samples must be an integer >= 1; got 0"),
        (dict(samples=True), "samples must be an integer >= 1"),
        (dict(samples=2.5), "samples must be an integer >= 1"),
        (dict(chunk_rays=0), "chunk_rays must be an integer >= 1"),
        (dict(order=-1), "order must be an integer >= 0"),
        (dict(face_index=np.array([0, 1])), "face_index must be (3,) integers"),
        (dict(face_index=np.array([0, 1, 99])), "face_index must name faces of the mesh"),
        (dict(offset=0.0), "offset must be a finite number > 0"),
        (dict(engine="optix"), "engine must be one of"),
    ],
)
def test_bad_input_names_the_argument(change, words):
    arguments = dict(points=np.zeros((3, 3)), normals=np.tile([0.0, 0.0, 1.0], (3, 1)))
    arguments.update(change)
    points, normals = arguments.pop("points"), arguments.pop("normals")
    with pytest.raises(InvlightError) as error:
        transfer_vectors(open_box(), points, normals, **arguments)
    assert words in str(error.value)


def test_bad_input_elsewhere():
    with pytest.raises(InvlightError, match="mesh must be a trimesh.Trimesh"):
        transfer_vectors("mesh.obj", np.zeros((1, 3)), np.ones((1, 3)))
    with pytest.raises(InvlightError, match="gbuffer must be the GBuffer"):
        pixel_transfer(open_box(), np.zeros((4, 4, 3)))
    sphere = geometry.sphere_normals(geometry.orthographic_camera((0.0, -3.0, 0.0), width=8))
    with pytest.raises(InvlightError, match="gbuffer must come from render_normals of this mesh"):
        pixel_transfer(open_box(), sphere)
    with pytest.raises(InvlightError, match=r"transfer must have shape \(\.\.\., K\) with K >= 9"):
        shade_transfer(np.zeros((9, 3)), np.zeros((4, 4)))
    with pytest.raises(InvlightError, match="albedo must be"):
        shade_transfer(np.zeros((9, 3)), np.zeros((4, 9)), albedo=np.ones(5))
    assert transfer_vectors(open_box(), np.zeros((0, 3)), np.zeros((0, 3))).shape == (0, 9)
