"""Small dense linear algebra of the normal equations: Gram matrices, Jacobi scaling, and
lineax Cholesky solves of the per-channel K × K systems (K = 9 for order-2 light) (differentiable in matrix and vector)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import lineax as lx
from jax.flatten_util import ravel_pytree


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


#: A solve that ran out of steps is converged when the Gauss–Newton step still left is below
#: this fraction of the estimate's standard error (:func:`stationary`).
STATIONARY_FRACTION = 0.01


def stationary(residual_fn, value, *, fraction: float = STATIONARY_FRACTION):
    """Whether ``value`` is a minimum of Σ r(y)² to well within the estimate's noise.

        gᵀ (JᵀJ)⁻¹ g ≤ fraction² s²,   g = Jᵀr,  s² = Σ r² / (m − p)

    The left side is the loss decrease the Gauss–Newton step from ``value`` predicts, Δᵀ(JᵀJ)Δ
    for Δ = (JᵀJ)⁻¹g: the step measured in the metric of the estimate's covariance s²(JᵀJ)⁻¹, so
    the test says that the step still left moves every combination of the parameters by less than
    ``fraction`` of its standard error. Levenberg–Marquardt stops on small changes of y and of every
    residual between accepted steps; at the optimum of a float32 problem every trial step can be
    rejected, because the loss's rounding noise is larger than the decrease it predicts, and the
    solve then runs out of steps at a point that is already the answer (seen on real photos:
    docs/design/fit.md, "Converged at a stationary point"). This certifies such a point;
    a solve stopped away from the optimum keeps its max-steps status.

    ``residual_fn(y)`` returns a pytree of residuals; y a pytree of parameters. Returns a bool.
    """
    flat, unflatten = ravel_pytree(value)

    def residual_vector(f):
        return ravel_pytree(residual_fn(unflatten(f)))[0]

    residual = residual_vector(flat)
    jacobian = jax.jacfwd(residual_vector)(flat)
    gradient = jacobian.T @ residual
    normal_matrix = jacobian.T @ jacobian
    step = jnp.linalg.pinv(normal_matrix, hermitian=True) @ gradient
    decrease = gradient @ step
    # Unused pixels (weight 0) have residual exactly 0: not counted as degrees of freedom.
    s2 = jnp.sum(residual**2) / jnp.maximum(jnp.sum(residual != 0) - flat.shape[0], 1)
    return jnp.isfinite(decrease) & (decrease <= fraction**2 * s2)
