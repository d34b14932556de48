"""Irradiance (eqs 7, 12, 13) and Lambertian shading: references, properties, autodiff, batching."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

import invlight as il
from invlight import sh

from helpers import unit_vectors

UNIFORM = np.zeros((9, 3), np.float32)
UNIFORM[0] = 2 * math.sqrt(math.pi)  # uniform unit radiance: L00 = ∫ 1 · Y00 = 4π · 1/(2√π)


def random_coeffs(seed=0, rows=9, dtype=np.float32):
    return np.random.default_rng(seed).normal(size=(rows, 3)).astype(dtype)


# --- references ---------------------------------------------------------------------------------


def test_uniform_unit_radiance_gives_pi_everywhere():
    n = unit_vectors(1000, dtype=np.float32)
    np.testing.assert_allclose(il.irradiance(UNIFORM, n), math.pi, rtol=1e-6)
    np.testing.assert_allclose(
        il.irradiance_from_matrix(il.irradiance_matrix(UNIFORM), n), math.pi, rtol=1e-6
    )
    higher = np.zeros((25, 3), np.float32)
    higher[0] = UNIFORM[0]
    np.testing.assert_allclose(il.irradiance(higher, n), math.pi, rtol=1e-6)


def test_white_surface_under_uniform_light_has_value_one():
    n = unit_vectors(100, dtype=np.float32)
    np.testing.assert_allclose(il.shade(UNIFORM, n), 1.0, rtol=1e-6)
    np.testing.assert_allclose(il.shade(UNIFORM, n, albedo=0.25), 0.25, rtol=1e-6)


def test_eq7_equals_eq12_equals_eq13():
    with jax.enable_x64(True):
        n = unit_vectors(500, dtype=np.float64)
        c = random_coeffs(dtype=np.float64)
        basis = np.asarray(il.sh_basis(n))
        kernel = il.clamped_cosine_coefficients(2, per_coefficient=True)
        eq7 = basis @ (c * kernel[:, None])  # written out, independently of irradiance()
        eq12 = np.asarray(il.irradiance_from_matrix(il.irradiance_matrix(c), n))
        eq13 = np.asarray(il.irradiance_polynomial(c, n))
        np.testing.assert_allclose(eq12, eq7, atol=1e-12)
        np.testing.assert_allclose(eq13, eq7, atol=1e-12)
        np.testing.assert_allclose(np.asarray(il.irradiance(c, n)), eq7, atol=1e-12)


def test_eq7_equals_eq12_in_float32():
    n = unit_vectors(500, dtype=np.float32)
    c = random_coeffs()
    a = il.irradiance(c, n)
    b = il.irradiance_from_matrix(il.irradiance_matrix(c), n)
    np.testing.assert_allclose(a, b, atol=2e-5)


def test_matrix_layout_is_eq11():
    c = np.arange(1, 28, dtype=np.float64).reshape(9, 3) / 10
    M = np.asarray(il.irradiance_matrix(c), np.float64)
    assert M.shape == (3, 4, 4)
    np.testing.assert_allclose(M, np.swapaxes(M, 1, 2))
    L = {name: c[k] for k, name in enumerate(["00", "1-1", "10", "11", "2-2", "2-1", "20", "21", "22"])}
    c1, c2, c3, c4, c5 = 0.429043, 0.511664, 0.743125, 0.886227, 0.247708
    np.testing.assert_allclose(M[:, 0, 0], c1 * L["22"], rtol=3e-6)
    np.testing.assert_allclose(M[:, 1, 1], -c1 * L["22"], rtol=3e-6)
    np.testing.assert_allclose(M[:, 0, 1], c1 * L["2-2"], rtol=3e-6)
    np.testing.assert_allclose(M[:, 0, 2], c1 * L["21"], rtol=3e-6)
    np.testing.assert_allclose(M[:, 1, 2], c1 * L["2-1"], rtol=3e-6)
    np.testing.assert_allclose(M[:, 2, 2], c3 * L["20"], rtol=3e-6)
    np.testing.assert_allclose(M[:, 0, 3], c2 * L["11"], rtol=3e-6)
    np.testing.assert_allclose(M[:, 1, 3], c2 * L["1-1"], rtol=3e-6)
    np.testing.assert_allclose(M[:, 2, 3], c2 * L["10"], rtol=3e-6)
    np.testing.assert_allclose(M[:, 3, 3], c4 * L["00"] - c5 * L["20"], rtol=3e-6)


def exact_directional_irradiance(normals, direction):
    return np.maximum(normals @ direction, 0.0)


def directional_coeffs(direction, order=2):
    """A unit directional source δ(ω − d): L_lm = Y_lm(d)."""
    values = np.asarray(il.sh_basis(np.asarray(direction, np.float64)[None], order=order), np.float64)[0]
    return np.repeat(values[:, None], 3, axis=1)


def test_directional_light_worst_case_is_three_thirty_seconds_at_terminator():
    with jax.enable_x64(True):
        d = np.array([0.0, 0.0, 1.0])
        theta = np.linspace(0.0, np.pi, 20001)
        n = np.stack([np.sin(theta), np.zeros_like(theta), np.cos(theta)], axis=-1)
        approx = np.asarray(il.irradiance(directional_coeffs(d), n))[:, 0]
        error = np.abs(approx - exact_directional_irradiance(n, d))
        peak = 1.0  # exact irradiance at n = d
        assert error.max() / peak == pytest.approx(3 / 32, abs=1e-9)
        assert theta[np.argmax(error)] == pytest.approx(np.pi / 2, abs=1e-3)  # the terminator


def test_directional_light_residual_energy_is_078_percent():
    # ∫ (E − E9)² / ∫ E² over the sphere, by a 1-D quadrature in cos θ (the source is on z):
    # Gauss–Legendre on each side of the kink at z = 0 is exact for these piecewise polynomials.
    with jax.enable_x64(True):
        half, half_w = np.polynomial.legendre.leggauss(8)
        z = np.concatenate([(half - 1) / 2, (half + 1) / 2])
        w = np.concatenate([half_w, half_w]) / 2
        n = np.stack([np.sqrt(1 - z * z), np.zeros_like(z), z], axis=-1)
        approx = np.asarray(il.irradiance(directional_coeffs(np.array([0.0, 0.0, 1.0])), n))[:, 0]
        exact = np.maximum(z, 0)
        ratio = np.sum(w * (exact - approx) ** 2) / np.sum(w * exact**2)
        assert ratio == pytest.approx(0.0078, abs=0.00005)  # the paper's 0.78%
        assert ratio == pytest.approx(1 / 128, rel=1e-9)  # which is exactly 1/128


def test_higher_orders_converge_to_exact_clamped_cosine():
    with jax.enable_x64(True):
        d = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
        n = unit_vectors(2000, dtype=np.float64)
        exact = exact_directional_irradiance(n, d)
        errors = [
            np.abs(np.asarray(il.irradiance(directional_coeffs(d, order), n))[:, 0] - exact).max()
            for order in (2, 4, 8, 16)
        ]
        assert errors[0] == pytest.approx(3 / 32, abs=2e-3)
        assert all(b < a for a, b in zip(errors, errors[1:]))
        assert errors[-1] < 0.02  # slow pointwise convergence at the kink of max(cos, 0)


@pytest.mark.parametrize("order", [2, 3, 6, 10])
def test_any_order_matches_addition_theorem(order):
    """Σ_m Y_lm(d) Y_lm(n) = (2l+1)/(4π) P_l(d·n): E_L(n) = Σ_l Â_l (2l+1)/(4π) P_l(d·n)."""
    import scipy.special

    with jax.enable_x64(True):
        d = np.array([-0.6, 0.2, 0.3]) / np.linalg.norm([-0.6, 0.2, 0.3])
        n = unit_vectors(300, seed=order, dtype=np.float64)
        cosine = n @ d
        expected = sum(
            il.clamped_cosine_coefficient(l) * (2 * l + 1) / (4 * np.pi) * scipy.special.eval_legendre(l, cosine)
            for l in range(order + 1)
        )
        ours = np.asarray(il.irradiance(directional_coeffs(d, order), n))
        np.testing.assert_allclose(ours, np.repeat(expected[:, None], 3, axis=1), atol=1e-10)


def test_irradiance_is_linear_in_coefficients():
    n = unit_vectors(64, dtype=np.float32)
    a, b = random_coeffs(1), random_coeffs(2)
    np.testing.assert_allclose(
        il.irradiance(2.0 * a - 3.0 * b, n), 2.0 * il.irradiance(a, n) - 3.0 * il.irradiance(b, n),
        atol=1e-4,
    )


# --- shading: albedo, background ----------------------------------------------------------------


def test_shade_is_albedo_times_irradiance_over_pi():
    n = unit_vectors(12, dtype=np.float32).reshape(3, 4, 3)
    c = random_coeffs(3)
    e = np.asarray(il.irradiance(c, n))
    per_channel = np.array([0.2, 0.5, 0.9], np.float32)
    grey_map = np.linspace(0.1, 1.0, 12, dtype=np.float32).reshape(3, 4)
    colour_map = np.random.default_rng(0).uniform(size=(3, 4, 3)).astype(np.float32)
    np.testing.assert_allclose(il.shade(c, n, albedo=0.7), 0.7 * e / np.pi, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(il.shade(c, n, albedo=per_channel), per_channel * e / np.pi, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(il.shade(c, n, albedo=grey_map), grey_map[..., None] * e / np.pi, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(il.shade(c, n, albedo=colour_map), colour_map * e / np.pi, rtol=1e-5, atol=1e-6)


def test_shade_normalises_normals():
    n = unit_vectors(10, dtype=np.float32)
    c = random_coeffs(4)
    np.testing.assert_allclose(il.shade(c, 3.5 * n), il.shade(c, n), rtol=1e-5, atol=1e-6)


def background_normals():
    n = unit_vectors(6, dtype=np.float32)
    n[1] = 0.0
    n[3] = np.nan
    n[4] = [np.inf, 0.0, 0.0]
    return n


def test_background_pixels_are_zero():
    n = background_normals()
    values = np.asarray(il.shade(random_coeffs(5), n))
    assert np.all(np.isfinite(values))
    np.testing.assert_array_equal(values[[1, 3, 4]], 0.0)
    assert np.all(values[[0, 2, 5]] != 0.0)
    np.testing.assert_array_equal(np.asarray(il.valid_normals(n)), [True, False, True, False, False, True])


@pytest.mark.parametrize("argument", ["coeffs", "normals", "albedo"])
def test_no_nan_gradients_at_background(argument):
    n = jnp.asarray(background_normals())
    c = jnp.asarray(random_coeffs(6))
    albedo = jnp.full((6, 3), 0.5, jnp.float32)

    def loss(c, n, albedo):
        return jnp.sum(il.shade(c, n, albedo=albedo) ** 2)

    index = ["coeffs", "normals", "albedo"].index(argument)
    grad = jax.grad(loss, argnums=index)(c, n, albedo)
    assert bool(jnp.all(jnp.isfinite(grad)))
    if argument == "normals":
        np.testing.assert_array_equal(np.asarray(grad)[[1, 3, 4]], 0.0)


# --- autodiff -----------------------------------------------------------------------------------


def test_check_grads_irradiance():
    with jax.enable_x64(True):
        n = jnp.asarray(unit_vectors(8, dtype=np.float64))
        c = jnp.asarray(random_coeffs(7, dtype=np.float64))
        check_grads(lambda c: il.irradiance(c, n), (c,), order=2, modes=("fwd", "rev"))
        check_grads(lambda n: il.irradiance(c, n), (n,), order=2, modes=("fwd", "rev"))
        c4 = jnp.asarray(random_coeffs(8, rows=25, dtype=np.float64))
        check_grads(lambda c, n: il.irradiance(c, n), (c4, n), order=1, modes=("fwd", "rev"))


def test_check_grads_shade():
    with jax.enable_x64(True):
        n = jnp.asarray(unit_vectors(8, dtype=np.float64) * 1.3)
        c = jnp.asarray(random_coeffs(9, dtype=np.float64))
        check_grads(lambda a: il.shade(c, n, albedo=a), (jnp.asarray(0.6),), order=2)
        check_grads(lambda a: il.shade(c, n, albedo=a), (jnp.asarray([0.2, 0.4, 0.8]),), order=2)
        check_grads(lambda a: il.shade(c, n, albedo=a), (jnp.full((8, 3), 0.3),), order=1)
        check_grads(lambda n: il.shade(c, n), (n,), order=1)


def test_float32_gradients_match_float64():
    n32 = unit_vectors(16, dtype=np.float32)
    c32 = random_coeffs(10)
    g32 = jax.grad(lambda c: jnp.sum(il.shade(c, n32) ** 2))(c32)
    with jax.enable_x64(True):
        g64 = jax.grad(lambda c: jnp.sum(il.shade(c, n32.astype(np.float64)) ** 2))(c32.astype(np.float64))
    np.testing.assert_allclose(g32, g64, rtol=1e-4, atol=1e-5)


# --- jit, vmap, batching, dtype -----------------------------------------------------------------


@pytest.mark.parametrize("shape", [(), (7,), (5, 6), (2, 5, 6)])
def test_batch_shapes_and_jit_equals_eager(shape):
    n = unit_vectors(int(np.prod(shape, dtype=int)) or 1, dtype=np.float32).reshape(shape + (3,))
    c = random_coeffs(11)
    for function in (il.irradiance, il.shade, il.irradiance_polynomial):
        eager = function(c, n)
        jitted = jax.jit(function)(c, n)
        assert eager.shape == shape + (3,)
        np.testing.assert_allclose(eager, jitted, rtol=1e-6, atol=1e-6)
    m = il.irradiance_matrix(c)
    np.testing.assert_allclose(jax.jit(il.irradiance_from_matrix)(m, n), il.irradiance(c, n), atol=2e-5)


def test_vmap_over_lightings_and_images():
    n = unit_vectors(20, dtype=np.float32).reshape(4, 5, 3)
    cs = np.stack([random_coeffs(s) for s in range(3)])
    batched = jax.vmap(lambda c: il.shade(c, n))(cs)
    for k in range(3):
        np.testing.assert_allclose(batched[k], il.shade(cs[k], n), rtol=1e-6, atol=1e-6)
    ns = np.stack([n, -n])
    batched = jax.vmap(lambda nn: il.irradiance(cs[0], nn))(ns)
    np.testing.assert_allclose(batched[1], il.irradiance(cs[0], -n), rtol=1e-6)


def test_dtype_preserved():
    n = unit_vectors(4, dtype=np.float32)
    c = random_coeffs(12)
    for function in (il.irradiance, il.shade):
        assert function(c, n).dtype == jnp.float32
    assert il.irradiance_matrix(c).dtype == jnp.float32
    with jax.enable_x64(True):
        n64, c64 = n.astype(np.float64), c.astype(np.float64)
        for function in (il.irradiance, il.shade):
            assert function(c64, n64).dtype == jnp.float64
            assert function(c, n).dtype == jnp.float32  # float32 inputs stay float32 in x64 mode
        assert il.irradiance_matrix(c64).dtype == jnp.float64
        assert il.irradiance(np.zeros((25, 3)), n64).dtype == jnp.float64


def test_float32_close_to_float64():
    n = unit_vectors(100, dtype=np.float32)
    c = random_coeffs(13)
    e32 = np.asarray(il.irradiance(c, n))
    with jax.enable_x64(True):
        e64 = np.asarray(il.irradiance(c.astype(np.float64), n.astype(np.float64)))
    np.testing.assert_allclose(e32, e64, atol=1e-5)


# --- errors -------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: il.irradiance(np.zeros((8, 3)), np.zeros((4, 3))), r"coeffs must have \(L\+1\)\^2 rows .* got 8"),
        (lambda: il.irradiance(np.zeros((9,)), np.zeros((4, 3))), r"coeffs must have shape .*got \(9,\)"),
        (lambda: il.irradiance(np.zeros((9, 3)), np.zeros((4, 2))), r"normals must have shape \(\.\.\., 3\); got \(4, 2\)"),
        (lambda: il.shade(np.zeros((9, 3)), np.zeros((480, 640))), r"normals must have shape \(\.\.\., 3\); got \(480, 640\)"),
        (lambda: il.shade(np.zeros((9, 3)), np.zeros((4, 5, 3)), albedo=np.ones((2,))), r"albedo must be .*got \(2,\)"),
        (lambda: il.shade(np.zeros((9, 3)), np.zeros((4, 5, 3)), albedo=np.ones((4, 6))), r"albedo must be .*got \(4, 6\)"),
        (lambda: il.irradiance_matrix(np.zeros((16, 3))), r"coeffs must have shape \(9, C\).*got \(16, 3\)"),
        (lambda: il.irradiance_from_matrix(np.zeros((3, 3, 3)), np.zeros((2, 3))), r"matrices must have shape \(C, 4, 4\); got \(3, 3, 3\)"),
    ],
)
def test_clear_errors_for_wrong_shapes(call, message):
    with pytest.raises(ValueError, match=message):
        call()
    with pytest.raises(il.InvlightError):
        call()
