"""The design: the 9 columns Â_k Y_k(n)/π, their monomials, the moment map, the sphere grid.

Column k of the design matrix (pixel value per unit L_k, white albedo) is c_k q_k for a
polynomial q_k of the unit normal (:func:`monomials`) and a constant c_k
(:func:`monomial_scales`); on unit vectors the products q_i q_j are combinations of 25
monomials of degree 3 and 4 (:func:`moment_map`), from which the summed solver builds its Gram
matrix.
"""

from __future__ import annotations

import itertools
import math
from functools import lru_cache, partial

import jax
import jax.numpy as jnp
import numpy as np

from invlight import sh
from invlight.irradiance import safe_unit_normals, valid_normals
from invlight.sh import basis_order2, clamped_cosine_coefficients

GRID_SIZE = 512


@lru_cache(maxsize=None)
def sphere_grid(count: int = GRID_SIZE) -> np.ndarray:
    """A Fibonacci lattice of ``count`` nearly uniform unit directions, (count, 3) float64."""
    index = np.arange(count) + 0.5
    z = 1.0 - 2.0 * index / count
    radius = np.sqrt(1.0 - z * z)
    phi = np.pi * (1.0 + math.sqrt(5.0)) * index
    return np.stack([radius * np.cos(phi), radius * np.sin(phi), z], axis=-1)


@lru_cache(maxsize=None)
def sphere_grid_design(order: int = 2) -> np.ndarray:
    """Â_k Y_k(g) / π on :func:`sphere_grid`: (G, (order + 1)²) float64 (numpy: a constant under
    jit), the unshadowed pixel value per unit L_k of a white point facing g; its columns of odd
    l ≥ 3 are zero (Â_l = 0)."""
    x, y, z = sphere_grid().T
    order2 = np.stack(monomials(x, y, z, np.ones_like(x)), axis=-1) * np.asarray(monomial_scales())
    if order == 2:
        return order2
    kernel = clamped_cosine_coefficients(order, per_coefficient=True) / np.pi
    # Evaluated once, in float64, eagerly even when first asked for inside a caller's jax.jit
    # (a constant of the program, like the order-2 closed forms above).
    with jax.ensure_compile_time_eval(), jax.enable_x64(True):
        higher = np.asarray(sh.sh_basis(np.asarray(sphere_grid()), order=order), np.float64) * kernel
    # The first 9 columns from the closed forms, as at order 2 (the same values to rounding).
    return np.concatenate([order2, higher[:, 9:]], axis=-1)


def coverage_scales(order: int = 2) -> np.ndarray:
    """s_k / π, the per-coefficient scales the coverage divides the design's rows by: ((order + 1)²,).

    For l ≤ 2, s_l = Â_l, so that unshadowed rows Â_l Y_lm(n) become Y_lm(n) and uniform
    full-sphere coverage gives the identity (the order-2 meaning, unchanged). For l ≥ 3 there is
    no unshadowed reference (Â_l is 0 for odd l and small for even l: without shadows these
    coefficients are unobservable), so s_l = Â_2 = π/4: a transfer row T_lm, l ≥ 3, as large
    as an unshadowed l = 2 row counts as full coverage, and a variance inflation of 10 means a
    standard error √10 times that of an l = 2 coefficient under full-sphere coverage.
    """
    kernel = np.asarray(clamped_cosine_coefficients(order, per_coefficient=True), np.float64)
    degree = np.repeat(np.arange(order + 1), 2 * np.arange(order + 1) + 1)
    return np.where(degree <= 2, kernel, kernel[4] if order >= 2 else np.pi / 4) / np.pi


def kernel_over_pi(dtype, order: int = 2):
    """:func:`coverage_scales` as a JAX array of ``dtype`` (Â_k/π for order 2)."""
    return jnp.asarray(coverage_scales(order), dtype)


def design_terms(normals):
    """The 9 columns Â_k Y_k(n)/π of the design (pixel value per unit L_k, white albedo).

    normals (..., 3) → a list of 9 (...) arrays and the valid mask (:func:`valid_normals`),
    the kernel folded into the closed forms of eq 3. Background pixels get the basis of +z
    (:func:`invlight.irradiance.safe_unit_normals`: their cotangents stay zero).
    """
    unit, valid = safe_unit_normals(normals)
    terms = basis_order2(unit[..., 0], unit[..., 1], unit[..., 2])
    kernel = clamped_cosine_coefficients(2, per_coefficient=True) / np.pi
    return [float(k) * term for k, term in zip(kernel, terms)], valid


def judge_design(design, normals, order: int = 4):
    """The judged stage's basis (:func:`invlight.fit._robust.judged_least_squares`): the
    (..., 9) ``design`` of ``normals`` (..., 3) followed by the SH of degrees 3 … ``order`` of
    the unit normals (+z on background, as :func:`design_terms`): (..., (order + 1)²)."""
    unit, _ = safe_unit_normals(normals)
    return jnp.concatenate([design, sh.sh_basis(unit, order=order)[..., design.shape[-1]:]], axis=-1)


@lru_cache(maxsize=None)
def monomial_scales() -> tuple:
    """c_k with column k of the design = c_k q_k for the q_k of :func:`monomials`."""
    normalisation = (sh.Y00, sh.Y1, sh.Y1, sh.Y1, sh.Y2_XY, sh.Y2_XY, sh.Y20, sh.Y2_XY, sh.Y22)
    kernel = clamped_cosine_coefficients(2, per_coefficient=True) / np.pi
    return tuple(float(a * b) for a, b in zip(kernel, normalisation))


def unit_components(normals, selected):
    """x, y, z of the unit normals on selected pixels and 0 elsewhere, and the selection as 0/1.

    normals (..., 3), selected (...) bool (valid normals only) → 4 arrays (...). The double
    ``where`` keeps the cotangents of unselected pixels zero (no NaN from NaN normals). Written
    per component rather than with :func:`invlight.irradiance.safe_unit_normals`: its (..., 3)
    form, inside the summed solver's loop, doubled the time of a 10⁶-pixel fit.
    """
    x, y, z = (jnp.where(selected, normals[..., i], 0.0) for i in range(3))
    inverse_length = jax.lax.rsqrt(jnp.where(selected, x * x + y * y + z * z, 1.0))
    return x * inverse_length, y * inverse_length, z * inverse_length, selected.astype(x.dtype)


@partial(jax.custom_jvp, nondiff_argnums=(2,))
def valid_unit_components(normals, selected, dtype):
    """:func:`unit_components` of the pixels with a valid normal: the selection made here.

    normals (..., 3), selected (...) bool or None (the mask and saturation: pixels that may be
    used), dtype the components' float type → x, y, z (...) of the unit normals on the selected
    pixels whose normal is valid (:func:`invlight.irradiance.valid_normals`, the used-pixel
    rule, on the normals as given) and 0 elsewhere, and that selection as 0/1.

    For the summed solver's one pass over the pixels: the rule evaluated inside the pass, so
    that no (P,) selection is written out and read again. The primal is written so that XLA:CPU
    fuses it into the pixel sums (one square root per pixel, no selected copy of the normals
    feeding it: the double ``where`` of :func:`unit_components` makes XLA write the components
    out); the derivative of the unit normal, (dn − u (u·dn)) / |n|, is this rule, 0 outside
    the selection (never NaN from a NaN or infinite background normal).
    """
    ok = valid_normals(normals)
    if selected is not None:
        ok = ok & selected
    x, y, z = (normals[..., i].astype(dtype) for i in range(3))
    inverse_length = jax.lax.rsqrt(jnp.where(ok, x * x + y * y + z * z, 1.0))
    return tuple(jnp.where(ok, c, 0.0) * inverse_length for c in (x, y, z)) + (ok.astype(dtype),)


@valid_unit_components.defjvp
def _valid_unit_components_jvp(dtype, primals, tangents):
    normals, selected = primals
    x, y, z, one = valid_unit_components(normals, selected, dtype)
    ok = one > 0
    components = (jnp.where(ok, normals[..., i].astype(dtype), 0.0) for i in range(3))
    inverse_length = jax.lax.rsqrt(jnp.where(ok, sum(c * c for c in components), 1.0))
    dx, dy, dz = (jnp.where(ok, tangents[0][..., i].astype(dtype), 0.0) for i in range(3))
    radial = x * dx + y * dy + z * dz
    out = tuple((d - u * radial) * inverse_length for d, u in ((dx, x), (dy, y), (dz, z)))
    return (x, y, z, one), out + (jnp.zeros_like(one),)


def monomials(x, y, z, one):
    """The design's columns up to the constant factors of :func:`monomial_scales`:
    q = (1, y, z, x, xy, yz, 3z² − 1, xz, x² − y²) of the unit normal, with the constants
    written as ``one`` (the selection), so that q = 0 outside it."""
    return [one, y, z, x, x * y, y * z, 3.0 * z * z - one, x * z, x * x - y * y]


def polynomial_product(a: dict, b: dict) -> dict:
    """The product of polynomials in (x, y, z) written as {exponents: coefficient}."""
    out: dict = {}
    for ea, ca in a.items():
        for eb, cb in b.items():
            e = tuple(i + j for i, j in zip(ea, eb))
            out[e] = out.get(e, 0.0) + ca * cb
    return out


@lru_cache(maxsize=None)
def moment_map():
    """The monomials m of degree 3 and 4, and T (9, 9, 25) with Σ q_i q_j = Σ_m T_ijm Σ m.

    On unit vectors each product q_i q_j of :func:`monomials` (a polynomial of degree ≤ 4) is
    a combination of the 25 monomials of degree 3 and 4: multiply its terms of degree d by
    (x² + y² + z²)^((4 − d)/2) or ^((3 − d)/2), which is 1 there. So the Gram matrix needs 25
    sums over the pixels instead of 45 (the polynomials of degree ≤ 4 on the sphere span 25
    dimensions, l ≤ 4). Exact tables, computed once in float64.
    """
    x, y, z, one = {(1, 0, 0): 1.0}, {(0, 1, 0): 1.0}, {(0, 0, 1): 1.0}, {(0, 0, 0): 1.0}

    def combination(*terms):
        out: dict = {}
        for coefficient, polynomial in terms:
            for e, c in polynomial.items():
                out[e] = out.get(e, 0.0) + coefficient * c
        return out

    square = polynomial_product
    q = [one, y, z, x, square(x, y), square(y, z), combination((3.0, square(z, z)), (-1.0, one)),
         square(x, z), combination((1.0, square(x, x)), (-1.0, square(y, y)))]
    radius_squared = {(2, 0, 0): 1.0, (0, 2, 0): 1.0, (0, 0, 2): 1.0}
    exponents = [
        e for d in (3, 4) for e in sorted((e for e in itertools.product(range(d + 1), repeat=3) if sum(e) == d), reverse=True)
    ]
    index = {e: k for k, e in enumerate(exponents)}
    table = np.zeros((9, 9, len(exponents)))
    for i in range(9):
        for j in range(9):
            for e, c in polynomial_product(q[i], q[j]).items():
                degree = sum(e)
                term = {e: c}
                for _ in range(((4 if degree % 2 == 0 else 3) - degree) // 2):
                    term = polynomial_product(term, radius_squared)
                for e2, c2 in term.items():
                    table[i, j, index[e2]] += c2
    return tuple(exponents), table


def moment_terms(x, y, z):
    """The monomials of :func:`moment_map` (degree 3 and 4) of per-pixel x, y, z: 25 arrays,
    each one multiplication from a lower one (shared by XLA within the fusing sum)."""
    components = (x, y, z)
    cache: dict = {}

    def monomial(e):
        if e not in cache:
            axis = next(i for i in range(3) if e[i])
            lower = tuple(v - (i == axis) for i, v in enumerate(e))
            cache[e] = components[axis] if sum(lower) == 0 else monomial(lower) * components[axis]
        return cache[e]

    return [monomial(e) for e in moment_map()[0]]
