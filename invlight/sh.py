"""Real spherical harmonics in the convention of RH01 (eq 3), and the clamped-cosine kernel Â_l.

Y_lm(x, y, z) for unit (x, y, z) = (sin θ cos φ, sin θ sin φ, cos θ), z the pole; real,
orthonormal over the sphere, no Condon–Shortley sign; coefficient index k = l(l+1) + m
(docs/conventions.md). For l ≤ 2:

    Y00 = 1/(2√π),  (Y1-1, Y10, Y11) = √(3/4π) (y, z, x),
    (Y2-2, Y2-1, Y21) = ½√(15/π) (xy, yz, xz),  Y20 = ¼√(5/π) (3z² − 1),  Y22 = ¼√(15/π) (x² − y²).

The basis is evaluated as polynomials in (x, y, z) -- Re/Im of (x + iy)^m times the reduced
associated Legendre polynomial in z -- never through θ and φ: no atan2, no division by sin θ, so
the values and their gradients are finite everywhere, poles included.
"""

from __future__ import annotations

import math
from fractions import Fraction
from functools import lru_cache

import jax.numpy as jnp
import numpy as np

from invlight.errors import InvlightError, check_last_axis, describe_shape

__all__ = [
    "sh_basis",
    "sh_index",
    "sh_degree_order",
    "num_coefficients",
    "order_from_num_coefficients",
    "clamped_cosine_coefficient",
    "clamped_cosine_coefficients",
    "sh_normalisation",
    "Y00",
    "Y1",
    "Y2_XY",
    "Y20",
    "Y22",
    "A_HAT",
    "C1",
    "C2",
    "C3",
    "C4",
    "C5",
]


def sh_index(l: int, m: int) -> int:
    """Row of coefficient (l, m) in a coefficient array: k = l(l+1) + m.

    Parameters
    ----------
    l : int
        Degree, l ≥ 0.
    m : int
        Order, |m| ≤ l.
    """
    if l < 0 or abs(m) > l:
        raise InvlightError(f"(l, m) must satisfy l >= 0 and |m| <= l; got ({l}, {m})")
    return l * (l + 1) + m


def sh_degree_order(k: int) -> tuple[int, int]:
    """Inverse of :func:`sh_index`: the (l, m) of row k.

    Parameters
    ----------
    k : int
        Row of a coefficient array, k ≥ 0.

    Returns
    -------
    (l, m) : tuple of int
    """
    if k < 0:
        raise InvlightError(f"coefficient index must be >= 0; got {k}")
    l = math.isqrt(k)
    return l, k - l * (l + 1)


def num_coefficients(order: int) -> int:
    """Number of SH coefficients up to and including degree ``order``: (order + 1)²."""
    if int(order) != order or order < 0:
        raise InvlightError(f"order must be a non-negative integer; got {order!r}")
    return (int(order) + 1) ** 2


def order_from_num_coefficients(count: int, name: str = "coeffs") -> int:
    """The order L with (L + 1)² == count; error naming ``name`` otherwise."""
    order = math.isqrt(int(count)) - 1
    if count < 1 or (order + 1) ** 2 != count:
        raise InvlightError(
            f"{name} must have (L+1)^2 rows (1, 4, 9, 16, ...) for some order L; got {count}"
        )
    return order


@lru_cache(maxsize=None)
def sh_normalisation(l: int, m: int) -> float:
    """The constant in front of Y_lm's polynomial: √2 K_l|m| for m ≠ 0, K_l0 for m = 0.

    K_lm = √((2l + 1)/(4π) · (l − m)!/(l + m)!), computed in exact rational arithmetic before the
    final square root so that high orders keep full float64 precision.
    """
    m = abs(m)
    ratio = Fraction(2 * l + 1, 1) * Fraction(math.factorial(l - m), math.factorial(l + m))
    if m != 0:
        ratio *= 2
    return math.sqrt(float(ratio) / (4.0 * math.pi))


def clamped_cosine_coefficient(l: int) -> float:
    """Â_l of eq 8 (exact): the SH transform of max(cos θ, 0), scaled by √(4π/(2l + 1)).

    Â_0 = π, Â_1 = 2π/3, Â_l = 0 for odd l > 1, and for even l
    Â_l = 2π (−1)^(l/2 − 1) / ((l + 2)(l − 1)) · l! / (2^l ((l/2)!)²).
    The factorial ratio is evaluated as the exact rational C(l, l/2) / 2^l.

    Parameters
    ----------
    l : int
        Degree, l ≥ 0.

    Returns
    -------
    float
    """
    if int(l) != l or l < 0:
        raise InvlightError(f"l must be a non-negative integer; got {l!r}")
    l = int(l)
    if l == 0:
        return math.pi
    if l == 1:
        return 2.0 * math.pi / 3.0
    if l % 2 == 1:
        return 0.0
    sign = -1 if (l // 2 - 1) % 2 else 1
    ratio = Fraction(sign * math.comb(l, l // 2), ((l + 2) * (l - 1)) * 2**l)
    return 2.0 * math.pi * float(ratio)


def clamped_cosine_coefficients(order: int, *, per_coefficient: bool = False) -> np.ndarray:
    """Â_0 … Â_order as a float64 array of shape (order + 1,).

    With ``per_coefficient=True`` the array has shape ((order + 1)²,), Â_l repeated for each m,
    ready to multiply a coefficient array row by row.

    Parameters
    ----------
    order : int
        Highest degree L.
    per_coefficient : bool, keyword-only
        Repeat Â_l for each of the 2l + 1 orders m.

    Returns
    -------
    (order + 1,) or ((order + 1)²,) float64
    """
    values = np.array([clamped_cosine_coefficient(l) for l in range(int(order) + 1)])
    if per_coefficient:
        return np.repeat(values, [2 * l + 1 for l in range(int(order) + 1)])
    return values


# The constants of eq 3 and eq 12/13, from their closed forms (docs/conventions.md: full precision).
Y00 = sh_normalisation(0, 0)  # 0.282095
Y1 = sh_normalisation(1, 1)  # 0.488603
# Each is the normalisation times the leading coefficient of its reduced Legendre polynomial:
# Q_2^1 = 3z, Q_2^0 = (3z² − 1)/2, Q_2^2 = 3, and Re/Im (x + iy)² = x² − y², 2xy.
Y2_XY = sh_normalisation(2, 1) * 3.0  # 1.092548 (xy, yz, xz)
Y20 = sh_normalisation(2, 0) * 0.5  # 0.315392, times (3z² − 1)
Y22 = sh_normalisation(2, 2) * 3.0  # 0.546274, times (x² − y²)
A_HAT = tuple(clamped_cosine_coefficient(l) for l in range(3))
C1 = A_HAT[2] * Y22  # 0.429043
C2 = A_HAT[1] * Y1 / 2.0  # 0.511664 (eq 13 has 2 c2)
C3 = A_HAT[2] * Y20 * 3.0  # 0.743124 (the paper rounds to 0.743125)
C4 = A_HAT[0] * Y00  # 0.886227
C5 = A_HAT[2] * Y20  # 0.247708


def _legendre_reduced_coefficients(l: int, m: int) -> list[float]:
    """Coefficients (ascending powers of z) of Q_l^m(z) = P_l^m(z) / (1 − z²)^(m/2).

    P_l^m without the Condon–Shortley phase. Built by the standard three-term recurrence in exact
    rationals: Q_m^m = (2m − 1)!!, Q_{m+1}^m = (2m + 1) z Q_m^m,
    (l − m) Q_l^m = (2l − 1) z Q_{l−1}^m − (l + m − 1) Q_{l−2}^m.
    """
    double_factorial = 1
    for k in range(1, 2 * m, 2):
        double_factorial *= k
    previous = [Fraction(double_factorial)]
    if l == m:
        return [float(c) for c in previous]
    current = [Fraction(0), Fraction((2 * m + 1) * double_factorial)]
    for degree in range(m + 2, l + 1):
        shifted = [Fraction(0)] + [c * (2 * degree - 1) for c in current]
        lower = [c * (degree + m - 1) for c in previous] + [Fraction(0)] * 2
        new = [(a - b) / (degree - m) for a, b in zip(shifted, lower)]
        previous, current = current, new
    return [float(c) for c in current]


@lru_cache(maxsize=None)
def _basis_tables(order: int) -> tuple[tuple[int, int, float, tuple[float, ...]], ...]:
    """Per coefficient k: (l, m, normalisation, Legendre polynomial coefficients in z)."""
    table = []
    for l in range(order + 1):
        for m in range(-l, l + 1):
            table.append(
                (l, m, sh_normalisation(l, m), tuple(_legendre_reduced_coefficients(l, abs(m))))
            )
    return tuple(table)


def _polyval(coefficients, z):
    result = jnp.zeros_like(z) + coefficients[-1]
    for c in reversed(coefficients[:-1]):
        result = result * z + c
    return result


def basis_order2(x, y, z):
    """The nine closed forms of eq 3 as a list of arrays (the fast path of irradiance and fitting).

    Parameters
    ----------
    x, y, z : (...) float
        Components of unit directions in the world frame.

    Returns
    -------
    list of 9 (...) float
        Y_00, Y_1-1, Y_10, Y_11, Y_2-2, Y_2-1, Y_20, Y_21, Y_22 (k = l(l+1) + m).
    """
    one = jnp.ones_like(x)
    return [
        Y00 * one,
        Y1 * y,
        Y1 * z,
        Y1 * x,
        Y2_XY * x * y,
        Y2_XY * y * z,
        Y20 * (3.0 * z * z - 1.0),
        Y2_XY * x * z,
        Y22 * (x * x - y * y),
    ]


def sh_basis(directions, *, order: int = 2):
    """Real SH basis Y_k(d), k = l(l+1) + m, for l = 0 … order.

    Parameters
    ----------
    directions : (..., 3) float
        Unit vectors in the world frame. The basis is evaluated as polynomials in (x, y, z), so
        a non-unit vector gives the polynomial's value, not that of the normalised direction.
    order : int, keyword-only
        Highest degree L (static). Default 2: the 9 functions of eq 3.

    Returns
    -------
    (..., (order + 1)²) float
        Same floating dtype as ``directions`` (float32 stays float32).
    """
    directions = jnp.asarray(directions)
    check_last_axis("directions", directions.shape, 3)
    if not jnp.issubdtype(directions.dtype, jnp.floating):
        directions = directions.astype(jnp.result_type(float))
    order = int(order)
    if order < 0:
        raise InvlightError(f"order must be a non-negative integer; got {order}")
    x, y, z = directions[..., 0], directions[..., 1], directions[..., 2]
    if order <= 2:
        values = basis_order2(x, y, z)[: num_coefficients(order)]
        return jnp.stack(values, axis=-1)

    # Re and Im of (x + iy)^m: cos(mφ) sin^m θ and sin(mφ) sin^m θ, as polynomials.
    cos_terms = [jnp.ones_like(x)]
    sin_terms = [jnp.zeros_like(x)]
    for _ in range(order):
        c, s = cos_terms[-1], sin_terms[-1]
        cos_terms.append(x * c - y * s)
        sin_terms.append(x * s + y * c)
    values = []
    for l, m, normalisation, legendre in _basis_tables(order):
        radial = _polyval(legendre, z) * normalisation
        if m > 0:
            values.append(radial * cos_terms[m])
        elif m < 0:
            values.append(radial * sin_terms[-m])
        else:
            values.append(radial)
    return jnp.stack(values, axis=-1)


def check_coefficients(coeffs, name: str = "coeffs"):
    """Validate a coefficient array ((L+1)², C); return it as a float array and its order."""
    coeffs = jnp.asarray(coeffs)
    if coeffs.ndim != 2:
        raise InvlightError(
            f"{name} must have shape ((L+1)^2, C), e.g. (9, 3); got {describe_shape(coeffs.shape)}"
        )
    order = order_from_num_coefficients(coeffs.shape[0], name)
    if not jnp.issubdtype(coeffs.dtype, jnp.floating):
        coeffs = coeffs.astype(jnp.result_type(float))
    return coeffs, order
