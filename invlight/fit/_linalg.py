"""Small dense linear algebra of the normal equations: Gram matrices, Jacobi scaling, and
lineax Cholesky solves of the per-channel K × K systems (K = 9 for order-2 light) (differentiable in matrix and vector)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import lineax as lx


def jacobi_scaled(matrices):
    """(d, D M D) for symmetric matrices M (C, K, K), D = diag(d), d = diag(M)^(−1/2): a unit
    diagonal, which keeps a Cholesky factorisation well scaled (the Â_l differ by 4×)."""
    diagonal = jnp.diagonal(matrices, axis1=-2, axis2=-1)
    jacobi = 1.0 / jnp.sqrt(jnp.where(diagonal > 0, diagonal, 1.0))  # (C, K)
    return jacobi, jacobi[:, :, None] * matrices * jacobi[:, None, :]


def normal_equations(gram, ridge):
    """A solver of (G + n λ I) x = b per channel for gram (C, K, K): (C, K) → (C, K), and the
    Jacobi-scaled system it factorises (:func:`jacobi_scaled`).

    One Cholesky factorisation, reused by every call (the refinement steps). A failed
    factorisation shows as non-finite coefficients, caught by :func:`assemble_result` with the reason.
    """
    jacobi, system = jacobi_scaled(gram + ridge * jnp.eye(gram.shape[-1], dtype=gram.dtype))
    factorisation = cholesky_factor(system)

    def solve(vector):
        return jacobi * cholesky_solve(system, jacobi * vector, factorisation)

    return solve, system


def gram_matrix(design, omega):
    """Σ_m ω_m d_m d_mᵀ: (K, K) for ω (M,), (C, K, K) for ω (M, C)."""
    if omega.ndim == 1:
        return design.T @ (design * omega[:, None])
    # One product per channel (an einsum of the three lowers to slow broadcasts on the CPU).
    return jnp.stack([design.T @ (design * omega[:, c : c + 1]) for c in range(omega.shape[-1])])


def _operator(matrix):
    return lx.MatrixLinearOperator(matrix, lx.positive_semidefinite_tag)


def cholesky_factor(matrices):
    """lineax Cholesky states of (C, K, K) symmetric positive definite matrices."""
    return jax.vmap(lambda matrix: lx.Cholesky().init(_operator(matrix), {}))(matrices)


def cholesky_solve(matrices, vectors, factorisation=None):
    """Solve M x = b per channel for symmetric positive definite K × K M: (C, K, K), (C, K).

    lineax's Cholesky solver, which differentiates the solution with respect to M and b; a
    factorisation from :func:`cholesky_factor` is reused when given.
    """
    def one(matrix, vector, state):
        if state is None:
            return lx.linear_solve(_operator(matrix), vector, lx.Cholesky(), throw=False).value
        return lx.linear_solve(_operator(matrix), vector, lx.Cholesky(), state=state, throw=False).value

    if factorisation is None:
        return jax.vmap(lambda m, v: one(m, v, None))(matrices, vectors)
    return jax.vmap(one)(matrices, vectors, factorisation)
