"""``GGX(count, view)``: K distant lights on a surface with a Lambertian albedo **and** a white
microfacet specular lobe, seen from a known view direction (a dielectric: paint, plastic, glaze).

A pixel of normal n, albedo a and view v under lights (ω_k, I_k) is

    pixel = Σ_k V_k I_k [ a max(0, n·ω_k) / π  +  k_s D(n·h_k) G₂(n·ω_k, n·v) / (4 n·v) ]

with h_k = (ω_k + v)/|ω_k + v| the half vector, D the GGX (Trowbridge–Reitz) distribution of
roughness α (Walter et al., EGSR 2007), G₂ Smith's height-correlated masking–shadowing (Heitz,
JCGT 2014), and k_s the specular albedo (Fresnel taken constant, F₀ folded into k_s). The lobe is
*white*: a dielectric's highlight has the light's colour whatever the paint, so the same I_k
(RGB) multiplies both terms; this is what lets highlights pin each light's direction and colour
independently of the albedo. Attached shadows are exact (both terms vanish for n·ω ≤ 0), V_k is
the cast-shadow visibility when given. No ambient: one light per photograph in a dark room.

Parameters: ``{"directions": (K, 3) unit, towards the light; "intensities": (K, C);
"specular": () k_s; "roughness": () α}`` and, optionally, ``"grazing": ()``: the diffuse term's
grazing coefficient k, which replaces max(0, n·ω_k) by :func:`diffuse_of_cosines` (0, Lambert's,
when absent; :mod:`invlight.photos` fits it with ``SpecularSettings(diffuse="fitted")``). The
Lambertian part alone is :meth:`irradiance` (what a light probe would record); :meth:`shade` adds
the lobe. :mod:`invlight.photos` fits it to many photographs of one view (``estimate_albedo``).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from invlight.errors import InvlightError
from invlight.lights._directional import attached_cosines, dominant_direction, light_entries
from invlight.lights._model import LightModel
from invlight.sh import sh_basis

#: cos θ_v below which the view is taken as grazing: 1/(4 n·v) is bounded there (silhouette
#: normals are the least accurate ones, and a rim pixel's lobe would otherwise be unbounded).
GRAZING_COSINE = 1e-2


def diffuse_of_cosines(cos_l, grazing):
    """The diffuse term's shape d(n·ω) = c (1 + k (1 − c)⁵), c = max(0, n·ω), k = ``grazing``
    (broadcast together): Lambert's cosine for k = 0; the light-side factor of Burley's diffuse
    model (Burley 2012, "Physically Based Shading at Disney", §5.3: k = F_D90 − 1, > 0 for a rough
    surface, brighter towards the shadow edge) and, for k = −1, Schlick's form of the Fresnel
    transmission 1 − F(θ_l) of a smooth dielectric coat (Wolff 1994: light entering a glaze or
    a plastic is partly reflected, the more so at grazing incidence; the constant 1 − F₀ is
    the albedo's). Affine in k; the view-side factor depends on the pixel alone and is the
    albedo's."""
    c = jnp.maximum(cos_l, 0.0)
    return c * (1.0 + grazing * (1.0 - jnp.minimum(c, 1.0)) ** 5)


def ggx_distribution(cos_h, roughness):
    """D(n·h) of GGX, normalised (∫ D (n·h) dω_h = 1): α² / (π ((n·h)² (α² − 1) + 1)²)."""
    a2 = roughness * roughness
    return a2 / (jnp.pi * (cos_h * cos_h * (a2 - 1.0) + 1.0) ** 2)


def smith_masking(cos_l, cos_v, roughness):
    """Smith's height-correlated G₂ for GGX (Heitz 2014, eq 99): 2 (n·l)(n·v) /
    ((n·l) √(α² + (1 − α²)(n·v)²) + (n·v) √(α² + (1 − α²)(n·l)²)), for n·l, n·v ≥ 0."""
    a2 = roughness * roughness
    denominator = cos_l * jnp.sqrt(a2 + (1.0 - a2) * cos_v**2) + cos_v * jnp.sqrt(a2 + (1.0 - a2) * cos_l**2)
    return 2.0 * cos_l * cos_v / jnp.maximum(denominator, 1e-30)


def specular_lobe(normals, directions, view, roughness):
    """(..., K) the lobe D G₂ / (4 n·v) of unit ``normals`` (..., 3) for unit light ``directions``
    (K, 3), the unit ``view`` (3,) and ``roughness`` α: the radiance per unit light intensity and
    unit specular albedo. Zero where the light is below the surface (n·ω ≤ 0); n·v is clamped
    at :data:`GRAZING_COSINE`."""
    view = jnp.asarray(view, normals.dtype)
    half = directions + view
    half = half / jnp.linalg.norm(half, axis=-1, keepdims=True)
    cos_v = jnp.clip(normals @ view, GRAZING_COSINE, 1.0)[..., None]
    return lobe_of_cosines(normals @ directions.T, normals @ half.T, cos_v, roughness)


def lobe_of_cosines(cos_l, cos_h, cos_v, roughness):
    """:func:`specular_lobe` from its cosines (broadcast together): n·ω, n·h (clipped to [0, 1]
    here) and n·v (already clamped at :data:`GRAZING_COSINE`); zero where n·ω ≤ 0."""
    lit = cos_l > 0.0
    lobe = ggx_distribution(jnp.clip(cos_h, 0.0, 1.0), roughness) \
        * smith_masking(jnp.where(lit, cos_l, 0.0), cos_v, roughness) / (4.0 * cos_v)
    return jnp.where(lit, lobe, 0.0)


@dataclasses.dataclass(frozen=True)
class GGX(LightModel):
    """``count`` distant lights on a Lambertian surface with a white GGX specular lobe seen from
    ``view`` (the unit direction from the surface towards an orthographic camera, in the frame of
    the normals; (0, 0, 1) for camera-frame normals with +z towards the camera).

    Parameters: ``{"directions": (K, 3), "intensities": (K, C), "specular": (), "roughness": ()}``
    (module docstring). ``visibility`` is (..., K) as for :class:`Directional`.
    """

    count: int = 1
    view: tuple = (0.0, 0.0, 1.0)
    name = "ggx"

    def __post_init__(self):
        if isinstance(self.count, bool) or not isinstance(self.count, (int, np.integer)) or self.count < 1:
            raise InvlightError(f"GGX(count) takes an integer count >= 1 of lights; got {self.count!r}")
        try:
            view = np.asarray(self.view, np.float64)
        except (TypeError, ValueError):
            view = np.zeros(0)
        if view.shape != (3,) or not np.all(np.isfinite(view)) or abs(np.linalg.norm(view) - 1.0) > 1e-3:
            raise InvlightError(f"GGX(view) must be a unit direction (x, y, z) from the surface towards the camera; "
                                f"got {self.view!r}" + (f" (length {np.linalg.norm(view):.4g})" if view.shape == (3,)
                                                        else ""))
        object.__setattr__(self, "count", int(self.count))
        object.__setattr__(self, "view", tuple(float(v) for v in view / np.linalg.norm(view)))

    def parameter_shapes(self, channels: int = 3):
        return {"directions": (self.count, 3), "intensities": (self.count, channels), "specular": (),
                "roughness": ()}

    def irradiance(self, params, normals, *, visibility=None):
        """The Lambertian part's irradiance Σ_k V_k I_k max(0, n·ω_k) (the lobe is not irradiance)."""
        return attached_cosines(params["directions"], normals, visibility) @ params["intensities"]

    def specular(self, params, normals, *, visibility=None):
        """(..., C) the lobe's radiance Σ_k V_k I_k k_s D G₂ / (4 n·v) at ``normals`` (..., 3)."""
        lobe = specular_lobe(normals, params["directions"], self.view, params["roughness"])
        if visibility is not None:
            lobe = lobe * visibility
        return params["specular"] * (lobe @ params["intensities"])

    def diffuse(self, params, normals, *, visibility=None):
        """(..., C) Σ_k V_k I_k d(n·ω_k; k) of the diffuse term (:func:`diffuse_of_cosines`; the
        irradiance when ``params`` has no "grazing" or it is 0)."""
        if "grazing" not in params:
            return self.irradiance(params, normals, visibility=visibility)
        cosines = diffuse_of_cosines(normals @ params["directions"].T, params["grazing"])
        if visibility is not None:
            cosines = cosines * visibility
        return cosines @ params["intensities"]

    def shade(self, params, normals, *, albedo=1.0, visibility=None):
        """(..., C) albedo · (the diffuse term)/π plus the specular lobe (module docstring)."""
        return (albedo * self.diffuse(params, normals, visibility=visibility) / jnp.pi
                + self.specular(params, normals, visibility=visibility))

    def sh_coefficients(self, params, order: int = 2):
        """Σ_k I_k Y_lm(ω_k): the lights' radiance projection (the lobe belongs to the surface)."""
        return sh_basis(params["directions"], order=order).T @ params["intensities"]

    def initial(self, first_order):
        """Every light at the l ≤ 1 fit's dominant direction, intensity 0, no lobe (k_s 0, α 0.1)."""
        first_order = jnp.asarray(first_order)
        direction = dominant_direction(first_order[1:4], first_order.shape[1])
        return {"directions": jnp.tile(direction, (self.count, 1)),
                "intensities": jnp.zeros((self.count, first_order.shape[1]), first_order.dtype),
                "specular": jnp.zeros((), first_order.dtype), "roughness": jnp.asarray(0.1, first_order.dtype)}

    def entry(self, params, errors=None) -> dict:
        """``{"model": "ggx", "view", "lights": [{"type": "directional", ...}, ...],
        "reflectance": {"type": "ggx", "specular_albedo", "roughness"[, their "_error"s]}}``."""
        lights = light_entries(params, errors)
        reflectance = {"type": "ggx", "specular_albedo": float(params["specular"]),
                       "roughness": float(params["roughness"])}
        if "grazing" in params:
            reflectance["diffuse_grazing"] = float(params["grazing"])
        if errors is not None:
            reflectance["specular_albedo_error"] = float(errors["specular"])
            reflectance["roughness_error"] = float(errors["roughness"])
            if "grazing" in params and "grazing" in errors:
                reflectance["diffuse_grazing_error"] = float(errors["grazing"])
        return {"model": self.name, "view": list(self.view), "lights": lights, "reflectance": reflectance}

    def from_entry(self, entry: dict) -> dict:
        lights = [item for item in entry["lights"] if item.get("type") == "directional"]
        if len(lights) != self.count:
            raise InvlightError(f"a GGX(count={self.count}) entry holds {self.count} lights; got {len(lights)}")
        reflectance = entry.get("reflectance") or {}
        if "specular_albedo" not in reflectance or "roughness" not in reflectance:
            raise InvlightError("a GGX entry needs a 'reflectance' object with 'specular_albedo' and 'roughness'")
        params = {"directions": np.asarray([item["direction"] for item in lights], np.float64),
                  "intensities": np.asarray([item["intensity"] for item in lights], np.float64),
                  "specular": np.asarray(reflectance["specular_albedo"], np.float64),
                  "roughness": np.asarray(reflectance["roughness"], np.float64)}
        if "diffuse_grazing" in reflectance:
            params["grazing"] = np.asarray(reflectance["diffuse_grazing"], np.float64)
        return params
