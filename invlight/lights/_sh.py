"""``SH(order)``: the lighting as (order + 1)² radiance spherical-harmonic coefficients per channel.

E(n) = Σ_l Â_l Σ_m L_lm Y_lm(n) (RH01 eq 7; Â_l of eq 8, zero for odd l ≥ 3), or with cast
shadows E(x) = Σ_k T_k(x) L_k for transfer vectors T (:mod:`invlight.transfer`) given as the
``visibility``. Linear in its parameters: :mod:`invlight.fit` solves it by linear least squares.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from invlight.errors import InvlightError
from invlight.lights._model import LightModel
from invlight.sh import clamped_cosine_coefficients, num_coefficients, sh_basis


@dataclasses.dataclass(frozen=True)
class SH(LightModel):
    """(order + 1)² radiance SH coefficients L_lm per channel; order 2 is RH01's 9 (default).

    Parameters: ``{"coeffs": ((order + 1)², C)}`` in docs/conventions.md order (k = l(l + 1) + m).
    Without cast shadows only orders ≤ 2 are observable in a Lambertian image (Â_3 = 0 and Â_l
    for even l ≥ 4 is small), so a fit above order 2 needs transfer vectors.
    """

    order: int = 2
    name = "sh"

    def __post_init__(self):
        if isinstance(self.order, bool) or not isinstance(self.order, (int, np.integer)) or self.order < 0:
            raise InvlightError(f"SH(order) takes an integer order >= 0; got {self.order!r}")
        object.__setattr__(self, "order", int(self.order))

    @property
    def size(self) -> int:
        """(order + 1)², the coefficients per channel."""
        return num_coefficients(self.order)

    def parameter_shapes(self, channels: int = 3):
        return {"coeffs": (self.size, channels)}

    def irradiance(self, params, normals, *, visibility=None):
        """Without ``visibility``: Σ Â_l L_lm Y_lm(n). With transfer vectors ``visibility``
        (..., K ≥ (order + 1)²): Σ_{k < (order + 1)²} T_k L_k, the shadowed irradiance."""
        coeffs = params["coeffs"]
        if visibility is not None:
            return visibility[..., : self.size] @ coeffs
        weights = jnp.asarray(clamped_cosine_coefficients(self.order, per_coefficient=True), coeffs.dtype)
        return sh_basis(normals, order=self.order) @ (weights[:, None] * coeffs)

    def sh_coefficients(self, params, order: int = 2):
        coeffs = params["coeffs"]
        size = num_coefficients(order)
        if size <= coeffs.shape[0]:
            return coeffs[:size]
        return jnp.concatenate([coeffs, jnp.zeros((size - coeffs.shape[0],) + coeffs.shape[1:], coeffs.dtype)])

    def initial(self, first_order):
        return {"coeffs": self.sh_coefficients({"coeffs": jnp.asarray(first_order)}, self.order)}

    def entry(self, params, errors=None) -> dict:
        entry = {"model": self.name, "order": self.order, "coefficients": np.asarray(params["coeffs"]).tolist()}
        if errors is not None:
            entry["coefficient_errors"] = np.asarray(errors["coeffs"]).tolist()
        return entry

    def from_entry(self, entry: dict) -> dict:
        coeffs = np.asarray(entry["coefficients"], np.float64)
        if coeffs.ndim != 2 or coeffs.shape[0] != self.size:
            raise InvlightError(f"an SH({self.order}) entry holds ({self.size}, C) coefficients; "
                                f"got shape {coeffs.shape}")
        return {"coeffs": coeffs}
