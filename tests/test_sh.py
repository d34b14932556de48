"""The SH basis and the clamped-cosine kernel: the paper's constants, orthonormality, oracles."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.special

import invlight as il
from helpers import eq3_basis, unit_vectors
from invlight import sh


def sphere_quadrature(degree):
    """Gauss–Legendre in z × uniform azimuth: exact for polynomials of degree ≤ ``degree``."""
    count_z = degree // 2 + 1
    count_phi = degree + 1
    z, wz = np.polynomial.legendre.leggauss(count_z)
    phi = 2 * np.pi * (np.arange(count_phi) + 0.25) / count_phi
    s = np.sqrt(1 - z * z)
    nodes = np.stack(
        [np.outer(s, np.cos(phi)).ravel(), np.outer(s, np.sin(phi)).ravel(), np.repeat(z, count_phi)],
        axis=-1,
    )
    return nodes, np.repeat(wz, count_phi) * 2 * np.pi / count_phi


# --- the paper's constants (PAPER.md), to the six digits it prints ------------------------------

PAPER_Y = {"Y00": 0.282095, "Y1": 0.488603, "Y2_XY": 1.092548, "Y20": 0.315392, "Y22": 0.546274}
PAPER_C = {"C1": 0.429043, "C2": 0.511664, "C3": 0.743125, "C4": 0.886227, "C5": 0.247708}
PAPER_A = [3.141593, 2.094395, 0.785398, 0.0, -0.130900, 0.0, 0.049087]


@pytest.mark.parametrize("name", sorted(PAPER_Y))
def test_basis_constants_match_paper(name):
    # Six printed digits: half a unit in the last place.
    assert getattr(sh, name) == pytest.approx(PAPER_Y[name], abs=5e-7)


@pytest.mark.parametrize("name", sorted(PAPER_C))
def test_quadratic_form_constants_match_paper(name):
    # The paper computed c2 and c3 from rounded constants: 0.5116634 and 0.7431238 exactly,
    # printed as 0.511664 and 0.743125. Allow 1.5 units in the sixth digit.
    assert getattr(sh, name) == pytest.approx(PAPER_C[name], abs=1.5e-6)


def test_closed_forms_of_constants():
    assert sh.Y00 == pytest.approx(1 / (2 * math.sqrt(math.pi)), rel=1e-15)
    assert sh.Y1 == pytest.approx(math.sqrt(3 / (4 * math.pi)), rel=1e-15)
    assert sh.Y2_XY == pytest.approx(0.5 * math.sqrt(15 / math.pi), rel=1e-15)
    assert sh.Y20 == pytest.approx(0.25 * math.sqrt(5 / math.pi), rel=1e-15)
    assert sh.Y22 == pytest.approx(0.25 * math.sqrt(15 / math.pi), rel=1e-15)
    assert sh.C3 == pytest.approx(3 / 16 * math.sqrt(5 * math.pi), rel=1e-15)


@pytest.mark.parametrize("l", range(7))
def test_clamped_cosine_matches_paper(l):
    assert il.clamped_cosine_coefficient(l) == pytest.approx(PAPER_A[l], abs=5e-7)


def test_clamped_cosine_exact_values():
    assert il.clamped_cosine_coefficient(0) == math.pi
    assert il.clamped_cosine_coefficient(2) == pytest.approx(math.pi / 4, rel=1e-15)
    assert il.clamped_cosine_coefficient(4) == pytest.approx(-math.pi / 24, rel=1e-15)
    assert il.clamped_cosine_coefficient(6) == pytest.approx(math.pi / 64, rel=1e-15)
    for l in (3, 5, 7, 9, 21):
        assert il.clamped_cosine_coefficient(l) == 0.0


@pytest.mark.parametrize("l", range(0, 13))
def test_clamped_cosine_equals_numerical_projection(l):
    """Â_l = √(4π/(2l+1)) · 2π ∫_0^1 z Y_l0(z) dz, integrated numerically (scipy quad)."""
    def integrand(z):
        y_l0 = math.sqrt((2 * l + 1) / (4 * math.pi)) * scipy.special.eval_legendre(l, z)
        return z * y_l0

    projection, _ = scipy.integrate.quad(integrand, 0.0, 1.0, epsabs=1e-13, epsrel=1e-13)
    expected = math.sqrt(4 * math.pi / (2 * l + 1)) * 2 * math.pi * projection
    assert il.clamped_cosine_coefficient(l) == pytest.approx(expected, abs=1e-11)


def test_clamped_cosine_decays_like_l_to_minus_five_halves():
    # |Â_l| l^(5/2) tends to a constant (PAPER.md): check it settles within 2% over l = 40 … 80.
    values = [abs(il.clamped_cosine_coefficient(l)) * l**2.5 for l in range(40, 82, 2)]
    assert max(values) / min(values) < 1.02


def test_clamped_cosine_coefficients_per_coefficient_layout():
    per = il.clamped_cosine_coefficients(2, per_coefficient=True)
    assert per.shape == (9,)
    np.testing.assert_array_equal(per[1:4], [2 * math.pi / 3] * 3)
    np.testing.assert_array_equal(per[4:], [math.pi / 4] * 5)


# --- the basis ----------------------------------------------------------------------------------


def test_nine_basis_functions_are_eq3():
    d = unit_vectors(50)
    np.testing.assert_allclose(np.asarray(il.sh_basis(d)), eq3_basis(d), atol=2e-6)


def test_general_order_agrees_with_nine_term_fast_path():
    d = unit_vectors(200)
    general = np.asarray(il.sh_basis(d, order=6))
    np.testing.assert_allclose(general[:, :9], np.asarray(il.sh_basis(d)), atol=1e-6)
    assert general.shape == (200, 49)


def real_sh_scipy(l, m, directions):
    """Oracle: scipy's complex SH (with Condon–Shortley phase) turned into invlight's real SH."""
    x, y, z = directions.T
    theta = np.arccos(np.clip(z, -1, 1))
    phi = np.arctan2(y, x)
    ylm = scipy.special.sph_harm_y(l, abs(m), theta, phi)
    condon_shortley = (-1.0) ** abs(m)  # remove scipy's phase
    if m > 0:
        return condon_shortley * math.sqrt(2) * ylm.real
    if m < 0:
        return condon_shortley * math.sqrt(2) * ylm.imag
    return ylm.real


@pytest.mark.parametrize("order", [2, 5, 8])
def test_basis_against_scipy_oracle(order):
    d = unit_vectors(300, seed=order)
    ours = np.asarray(il.sh_basis(d.astype(np.float32), order=order), dtype=np.float64)
    for l in range(order + 1):
        for m in range(-l, l + 1):
            np.testing.assert_allclose(
                ours[:, il.sh_index(l, m)], real_sh_scipy(l, m, d), atol=5e-5,
                err_msg=f"Y_{l},{m}",
            )


def test_orthonormal_up_to_order_8_by_quadrature():
    order = 8
    nodes, weights = sphere_quadrature(2 * order + 2)
    basis = np.asarray(il.sh_basis(nodes.astype(np.float32), order=order), dtype=np.float64)
    gram = (basis * weights[:, None]).T @ basis
    np.testing.assert_allclose(gram, np.eye(81), atol=2e-5)


def test_orthonormal_in_float64():
    with jax.enable_x64(True):
        nodes, weights = sphere_quadrature(18)
        basis = np.asarray(il.sh_basis(jnp.asarray(nodes), order=8))
        assert basis.dtype == np.float64
        gram = (basis * weights[:, None]).T @ basis
        np.testing.assert_allclose(gram, np.eye(81), atol=1e-12)


def test_index_helpers():
    assert [il.sh_index(l, m) for l in range(3) for m in range(-l, l + 1)] == list(range(9))
    assert [il.sh_degree_order(k) for k in range(9)] == [
        (0, 0), (1, -1), (1, 0), (1, 1), (2, -2), (2, -1), (2, 0), (2, 1), (2, 2)
    ]
    assert il.num_coefficients(8) == 81


def test_basis_is_finite_with_finite_gradients_at_poles():
    poles = jnp.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    values = il.sh_basis(poles, order=8)
    assert bool(jnp.all(jnp.isfinite(values)))
    grads = jax.jacfwd(lambda d: il.sh_basis(d, order=8))(poles)
    assert bool(jnp.all(jnp.isfinite(grads)))


def test_basis_shapes_and_dtype():
    for shape in [(), (4,), (2, 3), (2, 3, 5)]:
        d = jnp.ones(shape + (3,), jnp.float32)
        assert il.sh_basis(d).shape == shape + (9,)
        assert il.sh_basis(d, order=3).shape == shape + (16,)
        assert il.sh_basis(d).dtype == jnp.float32


def test_basis_rejects_wrong_shape():
    with pytest.raises(il.InvlightError, match=r"directions must have shape \(\.\.\., 3\); got \(4, 2\)"):
        il.sh_basis(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="order"):
        il.sh_basis(np.zeros((4, 3)), order=-1)
