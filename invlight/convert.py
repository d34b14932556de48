"""Converting coefficients to and from the scalings other tools use.

invlight stores radiance coefficients L_lm (docs/conventions.md). Other code stores the same nine
numbers pre-multiplied, and mixing them up is a factor of π or of Â_l off. Each convention is a
per-band scale s_l, so that stored_lm = s_l L_lm:

- ``"radiance"``: s_l = 1. RH01's published tables, three.js ``SphericalHarmonics3`` as filled by
  its ``LightProbeGenerator`` and evaluated by its ``getIrradianceAt`` (which applies the c1…c5
  of eq 13 itself), Sloan's "Stupid SH tricks" projections.
- ``"irradiance"``: s_l = Â_l, the coefficients E_lm of the irradiance (eq 6), for code that
  evaluates E(n) = Σ E_lm Y_lm(n) directly.
- ``"diffuse"``: s_l = Â_l / π, the coefficients of the outgoing radiance of a white Lambertian
  surface (E/π): what a shader multiplies by the albedo.

Frames are a separate matter: see :func:`invlight.frames.change_frame` (``"gltf"`` is the y-up
world of glTF and three.js).
"""

from __future__ import annotations

import math

import jax.numpy as jnp

from invlight.errors import InvlightError
from invlight.sh import check_coefficients, clamped_cosine_coefficients

__all__ = ["CONVENTIONS", "to_convention", "from_convention"]

CONVENTIONS = ("radiance", "irradiance", "diffuse")


def _band_scale(convention: str, order: int):
    if convention not in CONVENTIONS:
        raise InvlightError(
            f"convention must be one of {', '.join(CONVENTIONS)}; got {convention!r}"
        )
    kernel = clamped_cosine_coefficients(order, per_coefficient=True)
    if convention == "radiance":
        return kernel * 0.0 + 1.0
    if convention == "irradiance":
        return kernel
    return kernel / math.pi


def to_convention(coeffs, *, convention: str):
    """Radiance coefficients → the scaling of ``convention`` (s_l L_lm).

    Parameters
    ----------
    coeffs : ((L+1)², C) float
        Radiance coefficients L_lm.
    convention : {"radiance", "irradiance", "diffuse"}, keyword-only

    Returns
    -------
    ((L+1)², C) float
    """
    coeffs, order = check_coefficients(coeffs)
    scale = jnp.asarray(_band_scale(convention, order), coeffs.dtype)
    return coeffs * scale[:, None]


def from_convention(values, *, convention: str):
    """The inverse of :func:`to_convention`: stored values → radiance coefficients L_lm.

    Bands the convention annihilates (odd l > 1, where Â_l = 0) cannot be recovered and raise
    :class:`~invlight.errors.InvlightError`.

    Parameters
    ----------
    values : ((L+1)², C) float
    convention : {"radiance", "irradiance", "diffuse"}, keyword-only

    Returns
    -------
    ((L+1)², C) float
    """
    values, order = check_coefficients(values, "values")
    scale = _band_scale(convention, order)
    if (scale == 0).any():
        raise InvlightError(
            f"values of order {order} in the {convention!r} convention: the bands with Â_l = 0 "
            "(odd l > 1) carry no information and cannot be converted back to radiance"
        )
    return values / jnp.asarray(scale, values.dtype)[:, None]
