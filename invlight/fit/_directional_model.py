"""The directional model's pieces that its solver (:mod:`invlight.fit._directional`) traces: the
tangent-plane parametrisation of the directions, the shading, the linear part projected out, the
prediction and the robust losses' residual transforms."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import jax.scipy.linalg

from invlight.fit._robust import CAUCHY_TUNING, HUBER_TUNING
from invlight.lights import Directional, ambient_columns, attached_cosines


def tangent_basis(direction):
    """Two unit vectors t₁, t₂ with (t₁, t₂, d) orthonormal, smooth away from d = −z: (3,) → 2 × (3,)."""
    x, y, z = direction[0], direction[1], direction[2]
    # Frisvad's / Duff et al.'s branchless basis (JCGT 2017), with the sign branch for z < 0.
    sign = jnp.where(z >= 0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    t1 = jnp.stack([1.0 + sign * x * x * a, sign * b, -sign * x])
    t2 = jnp.stack([b, sign + y * y * a, -y])
    return t1, t2


def directions_of(angles, origins):
    """ω_k = normalize(ω₀_k + α_k t₁_k + β_k t₂_k): angles (K, 2), origins (K, 3) → (K, 3)."""
    t1, t2 = jax.vmap(tangent_basis)(origins)
    moved = origins + angles[:, :1] * t1 + angles[:, 1:] * t2
    return moved / jnp.linalg.norm(moved, axis=-1, keepdims=True)


def ambient_basis(normals, ambient: str):
    """(P, A) columns Â_l Y_lm(n) of the ambient irradiance (:func:`invlight.lights.ambient_columns`)."""
    return ambient_columns(normals[..., :3], ambient)


def shading(directions, normals):
    """(P, K) attached-shadow cosines max(0, n·ω_k). Rows (P, 3 + K) carry each light's cast-shadow
    visibility V_k after the normal (:mod:`invlight.fit._visibility`): then V_k max(0, n·ω_k)
    (:func:`invlight.lights.attached_cosines`)."""
    return attached_cosines(directions, normals[..., :3], None if normals.shape[-1] == 3 else normals[..., 3:])


def linear_part(directions, values, weights, normals, albedo, ambient: str, robust_weights=None):
    """I (K, C) and A (A, C) of the weighted least-squares fit with the directions fixed."""
    columns = jnp.concatenate([shading(directions, normals), ambient_basis(normals, ambient)], axis=-1) / jnp.pi
    omega = weights[:, None] if robust_weights is None else weights[:, None] * robust_weights
    design = albedo[:, :, None] * columns[:, None, :]  # (P, C, K + A)
    gram = jnp.einsum("pc,pci,pcj->cij", omega, design, design)
    rhs = jnp.einsum("pc,pci,pc->ci", omega, design, values)
    size = gram.shape[-1]
    # A tiny Tikhonov term relative to the diagonal: two lights started at one direction (or an
    # ambient equal to a light's cosine on these normals) would make the system singular.
    jitter = 1e-7 * jnp.trace(gram, axis1=1, axis2=2)[:, None, None] / size * jnp.eye(size, dtype=gram.dtype)
    # Cholesky, not jnp.linalg.solve's LU: the system is symmetric positive definite, and LU's
    # pivoting (a loop over the pivots per system) was ~40 of the program's ~390 kernels.
    factor = jax.scipy.linalg.cho_factor(gram + jitter)
    solution = jax.scipy.linalg.cho_solve(factor, rhs[..., None])[..., 0]  # (C, K + A)
    return solution[:, : directions.shape[0]].T, solution[:, directions.shape[0]:].T


def predict(params, origins, normals, albedo, ambient: str, active=None):
    """(P, C) model values a/π (Σ I max(0, n·ω) + ambient) (:meth:`invlight.lights.Directional.shade`);
    ``active`` (C,) 0/1 zeroes the ambient of the channels held at the bound A00 = 0
    (:func:`bound_start`)."""
    directions = directions_of(params["angles"], origins)
    coefficients = params["ambient"] if active is None else params["ambient"] * active
    model = Directional(directions.shape[0], ambient)
    visibility = None if normals.shape[-1] == 3 else normals[..., 3:]
    return model.shade({"directions": directions, "intensities": params["intensities"], "ambient": coefficients},
                       normals[..., :3], albedo=albedo, visibility=visibility)


#: The losses of :func:`transformed`, by their code in :func:`least_squares` (a traced integer,
#: so that every solve of a fit, whatever its loss, is one traced and compiled program).
LOSSES = ("none", "huber", "cauchy")


def transformed(residuals, sigma, robust: str):
    """sign(r)·√(2ρ(r)) for the loss ρ (σ-scaled), r itself where ρ is quadratic (NaN-free
    derivatives at r = 0: the double ``where`` keeps the other branch's cotangent finite)."""
    if robust == "none":
        return residuals
    u = residuals / sigma
    if robust == "huber":
        k = HUBER_TUNING
        outer = jnp.abs(u) > k
        safe = jnp.where(outer, jnp.abs(u), k + 1.0)
        bent = jnp.sign(u) * sigma * jnp.sqrt(2.0 * k * safe - k * k)
        return jnp.where(outer, bent, residuals)
    c = CAUCHY_TUNING
    small = jnp.abs(u) < 1e-3
    safe = jnp.where(small, 1.0, u)
    bent = jnp.sign(safe) * sigma * c * jnp.sqrt(jnp.log1p((safe / c) ** 2))
    return jnp.where(small, residuals, bent)


def coded_transform(residuals, sigma, code, losses: tuple):
    """:func:`transformed` for the loss ``losses[code]``, ``code`` a traced integer: each of the
    ``losses`` (static, those the program needs) computed and the one of ``code`` kept (a select,
    so every branch's derivative is finite, as in :func:`transformed`)."""
    if len(losses) == 1:
        return transformed(residuals, sigma, losses[0])
    out = transformed(residuals, sigma, losses[0])
    for index, robust in enumerate(losses[1:], start=1):
        out = jnp.where(code == index, transformed(residuals, sigma, robust), out)
    return out
