"""``Directional(count, ambient)``: K distant lights (a sun, lamps) plus a low-order ambient.

Radiance L(ω') = Σ_k I_k δ(ω' − ω_k) + Σ_lm A_lm Y_lm(ω'), so a surface of normal n receives

    E(n) = Σ_k V_k I_k max(0, n·ω_k) + Σ_lm Â_l A_lm Y_lm(n)

with the attached shadows max(0, ·) exact, the ambient of order l ≤ 1 (exact too: Â_l Y_lm is its
whole irradiance) and V_k the cast-shadow visibility of light k when given. Linear in I and A,
nonlinear in ω: :mod:`invlight.fit` solves it by Levenberg–Marquardt over the directions with the
linear part projected out.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from invlight.errors import InvlightError
from invlight.lights._model import LightModel, first_order_columns
from invlight.sh import num_coefficients, sh_basis

#: Ambient terms of :class:`Directional`: how many radiance SH coefficients per channel.
AMBIENT_TERMS = {"none": 0, "constant": 1, "linear": 4}
#: The ambient choices, in the command line's order.
AMBIENT_MODELS = ("constant", "linear", "none")
#: Rec. 709 luminance weights: the colour-free direction of an RGB lighting.
LUMINANCE = (0.2126, 0.7152, 0.0722)


def attached_cosines(directions, normals, visibility=None):
    """(..., K) max(0, n·ω_k) of unit ``normals`` (..., 3) and ``directions`` (K, 3), times the
    visibility V_k (..., K) in [0, 1] of each light when given."""
    cosines = jnp.maximum(normals @ directions.T, 0.0)
    return cosines if visibility is None else cosines * visibility


def ambient_columns(normals, ambient: str):
    """(..., A) irradiance Â_l Y_lm(n) of each unit ambient coefficient (A = 0, 1 or 4)."""
    terms = AMBIENT_TERMS[ambient]
    if terms == 0:
        return jnp.zeros(normals.shape[:-1] + (0,), normals.dtype)
    return first_order_columns(normals)[..., :terms]


def dominant_direction(band1, channels: int):
    """The unit direction of the luminance-weighted l = 1 radiance ``band1`` (3, C) (rows L1-1,
    L10, L11, i.e. y, z, x); +z when there is no l = 1 signal."""
    luminance = (jnp.asarray(LUMINANCE, band1.dtype) if channels == 3
                 else jnp.full((channels,), 1.0 / channels, band1.dtype))
    y, z, x = band1 @ luminance
    vector = jnp.stack([x, y, z])
    length = jnp.linalg.norm(vector)
    fallback = jnp.asarray([0.0, 0.0, 1.0], band1.dtype)
    return jnp.where(length > 1e-12, vector / jnp.maximum(length, 1e-30), fallback)


def light_entries(params, errors=None) -> list[dict]:
    """The ``{"type": "directional", "direction", "intensity"[, "direction_error_degrees",
    "intensity_error"]}`` entries of a coefficient file for the lights of ``params``
    ("directions" (K, 3), "intensities" (K, C)); ``errors`` the same keys, directions in degrees."""
    lights = []
    for k in range(len(params["directions"])):
        item = {"type": "directional", "direction": np.asarray(params["directions"][k]).tolist(),
                "intensity": np.asarray(params["intensities"][k]).tolist()}
        if errors is not None:
            item["direction_error_degrees"] = float(np.asarray(errors["directions"])[k])
            item["intensity_error"] = np.asarray(errors["intensities"][k]).tolist()
        lights.append(item)
    return lights


@dataclasses.dataclass(frozen=True)
class Directional(LightModel):
    """``count`` distant lights (direction ω_k, intensity I_k per channel) plus an ``ambient``:
    "constant" (A_00), "linear" (l ≤ 1: A_00 … A_11) or "none".

    Parameters: ``{"directions": (K, 3) unit, towards the light, in the frame of the normals;
    "intensities": (K, C), the irradiance a surface facing the light receives;
    "ambient": (A, C) radiance SH coefficients}``. ``visibility`` of :meth:`irradiance` is
    (..., K): each light's cast-shadow visibility at each point.
    """

    count: int = 1
    ambient: str = "constant"
    name = "directional"

    def __post_init__(self):
        if isinstance(self.count, bool) or not isinstance(self.count, (int, np.integer)) or self.count < 1:
            raise InvlightError(f"Directional(count) takes an integer count >= 1 of lights; got {self.count!r}")
        if self.ambient not in AMBIENT_TERMS:
            raise InvlightError(f"Directional(ambient) must be one of {', '.join(AMBIENT_MODELS)}; got {self.ambient!r}")
        object.__setattr__(self, "count", int(self.count))

    @property
    def ambient_terms(self) -> int:
        return AMBIENT_TERMS[self.ambient]

    def parameter_shapes(self, channels: int = 3):
        return {"directions": (self.count, 3), "intensities": (self.count, channels),
                "ambient": (self.ambient_terms, channels)}

    def irradiance(self, params, normals, *, visibility=None):
        lit = attached_cosines(params["directions"], normals, visibility) @ params["intensities"]
        if not self.ambient_terms:
            return lit
        return lit + ambient_columns(normals, self.ambient) @ params["ambient"]

    def sh_coefficients(self, params, order: int = 2):
        """Σ_k I_k Y_lm(ω_k) (a delta's projection) plus the ambient's A_lm: ((order + 1)², C)."""
        y_lm = sh_basis(params["directions"], order=order)  # (K, (order + 1)²)
        coeffs = y_lm.T @ params["intensities"]
        terms = min(self.ambient_terms, num_coefficients(order))
        return coeffs.at[:terms].add(params["ambient"][:terms])

    def initial(self, first_order):
        """Every light at the l ≤ 1 fit's dominant direction (a solver spreads its starts from
        there), intensity 0, ambient the fit's l ≤ 1 part (A_00 for "constant")."""
        first_order = jnp.asarray(first_order)
        channels = first_order.shape[1]
        direction = dominant_direction(first_order[1:4], channels)
        return {"directions": jnp.tile(direction, (self.count, 1)),
                "intensities": jnp.zeros((self.count, channels), first_order.dtype),
                "ambient": first_order[: self.ambient_terms]}

    def entry(self, params, errors=None) -> dict:
        """``{"model": "directional", "lights": [{"type": "directional", "direction",
        "intensity"[, "direction_error_degrees", "intensity_error"]}, ...,
        {"type": "ambient", "model", "coefficients"[, "coefficient_errors"]}]}``; ``errors``
        holds "directions" as (K,) degrees."""
        lights = light_entries(params, errors)
        if self.ambient_terms:
            item = {"type": "ambient", "model": self.ambient, "coefficients": np.asarray(params["ambient"]).tolist()}
            if errors is not None:
                item["coefficient_errors"] = np.asarray(errors["ambient"]).tolist()
            lights.append(item)
        return {"model": self.name, "lights": lights}

    def from_entry(self, entry: dict) -> dict:
        lights = [item for item in entry["lights"] if item.get("type") == "directional"]
        ambient = [item for item in entry["lights"] if item.get("type") == "ambient"]
        if len(lights) != self.count:
            raise InvlightError(f"a Directional(count={self.count}) entry holds {self.count} lights; got {len(lights)}")
        directions = np.asarray([item["direction"] for item in lights], np.float64)
        intensities = np.asarray([item["intensity"] for item in lights], np.float64)
        coefficients = (np.asarray(ambient[0]["coefficients"], np.float64) if ambient and self.ambient_terms
                        else np.zeros((self.ambient_terms, intensities.shape[1])))
        if coefficients.shape != (self.ambient_terms, intensities.shape[1]):
            raise InvlightError(f"a Directional(ambient={self.ambient!r}) entry holds ({self.ambient_terms}, C) "
                                f"ambient coefficients; got shape {coefficients.shape}")
        return {"directions": directions, "intensities": intensities, "ambient": coefficients}
