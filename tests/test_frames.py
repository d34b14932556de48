"""Moving coefficients between frames: rotations, reflections, named frames."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import invlight as il

from helpers import unit_vectors


def random_orthogonal(seed, reflect=False):
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q = q * np.sign(np.diag(r))
    if np.linalg.det(q) < 0:
        q[:, 0] *= -1
    if reflect:
        q = q @ np.diag([1.0, 1.0, -1.0])
    return q


def directional(direction, order=2):
    """Coefficients of a unit directional source at ``direction``: L_lm = Y_lm(d)."""
    y = np.asarray(il.sh_basis(np.asarray(direction, np.float64)[None], order=order), np.float64)[0]
    return np.repeat(y[:, None], 3, axis=1)


@pytest.mark.parametrize("reflect", [False, True])
@pytest.mark.parametrize("order", [2, 4])
def test_rotating_lighting_and_normals_together_leaves_irradiance_unchanged(reflect, order):
    with jax.enable_x64(True):
        R = random_orthogonal(1 + order, reflect)
        c = np.random.default_rng(order).normal(size=((order + 1) ** 2, 3))
        n = unit_vectors(200)
        before = il.irradiance(c, n)
        after = il.irradiance(il.rotate_coefficients(c, R), n @ R.T)
        np.testing.assert_allclose(after, before, atol=1e-10)


@pytest.mark.parametrize("reflect", [False, True])
def test_moved_directional_source_is_the_source_at_the_moved_direction(reflect):
    # Independent of the quadrature: δ(ω − d) moved by R is δ(ω − R d), whose coefficients are Y(R d).
    with jax.enable_x64(True):
        R = random_orthogonal(7, reflect)
        d = np.array([0.2, -0.7, 0.4]) / np.linalg.norm([0.2, -0.7, 0.4])
        for order in (2, 3, 6):
            np.testing.assert_allclose(
                il.rotate_coefficients(directional(d, order), R), directional(R @ d, order), atol=1e-10
            )


def test_rotation_matrices_compose_and_are_orthogonal():
    with jax.enable_x64(True):
        A, B = random_orthogonal(2), random_orthogonal(3, reflect=True)
        DA, DB = il.sh_rotation_matrix(A), il.sh_rotation_matrix(B)
        np.testing.assert_allclose(il.sh_rotation_matrix(A @ B), DA @ DB, atol=1e-12)
        np.testing.assert_allclose(DA @ DA.T, np.eye(9), atol=1e-12)
        np.testing.assert_allclose(il.sh_rotation_matrix(A.T), DA.T, atol=1e-12)
        np.testing.assert_allclose(il.sh_rotation_matrix(np.eye(3), order=5), np.eye(36), atol=1e-12)


def test_rotation_matrix_is_block_diagonal():
    D = np.asarray(il.sh_rotation_matrix(random_orthogonal(4), order=3))
    bands = np.repeat(np.arange(4), [1, 3, 5, 7])
    off_band = bands[:, None] != bands[None, :]
    assert np.all(D[off_band] == 0.0)
    assert D[0, 0] == pytest.approx(1.0, abs=1e-6)  # L00 never changes


def test_reflection_flips_odd_band_under_inversion():
    # The point reflection −I maps Y_lm to (−1)^l Y_lm.
    D = np.asarray(il.sh_rotation_matrix(-np.eye(3), order=3))
    signs = np.repeat([1.0, -1.0, 1.0, -1.0], [1, 3, 5, 7])
    np.testing.assert_allclose(D, np.diag(signs), atol=1e-6)


@settings(max_examples=25, deadline=None)
@given(
    axis=st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 3).filter(lambda a: np.linalg.norm(a) > 1e-3),
    angle=st.floats(-np.pi, np.pi, allow_nan=False),
)
def test_rotation_about_any_axis_preserves_irradiance(axis, angle):
    R = np.asarray(il.rotation_matrix(np.asarray(axis), angle), np.float64)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-5)
    c = np.random.default_rng(0).normal(size=(9, 3)).astype(np.float32)
    n = unit_vectors(30).astype(np.float32)
    np.testing.assert_allclose(
        il.irradiance(il.rotate_coefficients(c, R), n @ R.T.astype(np.float32)),
        il.irradiance(c, n),
        atol=5e-5,
    )


def test_rotation_is_differentiable():
    with jax.enable_x64(True):
        c = jnp.asarray(np.random.default_rng(1).normal(size=(9, 3)))

        def loss(angle):
            R = il.rotation_matrix(jnp.array([0.0, 0.0, 1.0]), angle)
            return jnp.sum(il.rotate_coefficients(c, R) ** 2 * jnp.arange(9.0)[:, None])

        grad = jax.grad(loss)(0.3)
        numeric = (loss(0.3 + 1e-6) - loss(0.3 - 1e-6)) / 2e-6
        assert float(grad) == pytest.approx(float(numeric), rel=1e-6)


# --- named frames (docs/conventions.md) --------------------------------------------------------------


def test_rh01_frame_is_the_stated_reflection():
    F = il.frame_matrix("rh01")
    d = np.array([0.1, 0.2, 0.3])
    np.testing.assert_array_equal(F @ d, [0.3, -0.1, 0.2])  # d_world = (d.z, −d.x, d.y)
    assert np.linalg.det(F) == pytest.approx(-1.0)


def test_openexr_frame_is_the_stated_rotation():
    F = il.frame_matrix("openexr")
    np.testing.assert_array_equal(F @ np.array([0.1, 0.2, 0.3]), [0.3, 0.1, 0.2])
    assert np.linalg.det(F) == pytest.approx(1.0)


@pytest.mark.parametrize("frame", ["rh01", "openexr"])
def test_change_frame_moves_a_source_to_the_right_direction(frame):
    with jax.enable_x64(True):
        d_frame = np.array([0.6, 0.0, 0.8])
        d_world = il.frame_matrix(frame) @ d_frame
        world = il.change_frame(directional(d_frame), source=frame, target="world")
        np.testing.assert_allclose(world, directional(d_world), atol=1e-12)
        back = il.change_frame(world, source="world", target=frame)
        np.testing.assert_allclose(back, directional(d_frame), atol=1e-12)


def test_rh01_irradiance_seen_from_the_world():
    # A normal n_rh01 in the rh01 frame is F n_rh01 in the world: same irradiance both ways.
    with jax.enable_x64(True):
        c_rh01 = np.random.default_rng(5).normal(size=(9, 3))
        n_rh01 = unit_vectors(50, seed=5)
        c_world = il.change_frame(c_rh01, source="rh01", target="world")
        np.testing.assert_allclose(
            il.irradiance(c_world, n_rh01 @ il.frame_matrix("rh01").T), il.irradiance(c_rh01, n_rh01), atol=1e-12
        )


def test_errors():
    with pytest.raises(il.InvlightError, match=r"frame must be one of .*got 'blender'"):
        il.change_frame(np.zeros((9, 3)), source="blender")
    with pytest.raises(il.InvlightError, match=r"matrix must have shape \(3, 3\); got \(2, 2\)"):
        il.sh_rotation_matrix(np.eye(2))
    with pytest.raises(il.InvlightError, match="orthogonal"):
        il.rotate_coefficients(np.zeros((9, 3)), np.diag([1.0, 2.0, 1.0]))
