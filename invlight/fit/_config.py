"""The fit's static configuration: the jit static argument of the fitted program."""

from __future__ import annotations

import equinox as eqx

from invlight.fit._vocabulary import FitThresholds


class FitConfig(eqx.Module):
    """Static configuration of a fit (hashable: it is a jit static argument)."""

    robust: str = eqx.field(static=True)
    robust_scale: float | None = eqx.field(static=True)
    ridge: float = eqx.field(static=True)
    nonnegative: bool = eqx.field(static=True)
    method: str = eqx.field(static=True)
    max_steps: int = eqx.field(static=True)
    rtol: float = eqx.field(static=True)
    atol: float = eqx.field(static=True)
    throw: bool = eqx.field(static=True)
    per_image: bool = eqx.field(static=True)
    per_image_normals: bool = eqx.field(static=True)
    albedo_layout: tuple = eqx.field(static=True)
    clip_level: float | None = eqx.field(static=True, default=None)
    summed: bool = eqx.field(static=True, default=False)
    thresholds: FitThresholds = eqx.field(static=True, default=FitThresholds())
    #: The order L of the fitted light: (L + 1)² coefficients per channel (> 2 with transfer only).
    light_order: int = eqx.field(static=True, default=2)
    exposure: str = eqx.field(static=True, default="shared")
