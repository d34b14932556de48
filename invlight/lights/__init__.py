"""Light models: what the lighting is, as traceable JAX functions of a parameter pytree.

- :class:`LightModel`: the interface (parameters, shading, SH projection, initial guess, file entry);
- :class:`SH`: (order + 1)² radiance SH coefficients per channel (RH01's 9 at order 2);
- :class:`Directional`: K distant lights plus an ambient of order ≤ 1.

A model is a frozen description, validated when built; :mod:`invlight.fit` fits its parameters
(``fit_lighting(images, normals, model=Directional(2))``). A new model is one module here plus its
tests (docs/architecture.md).
"""

from __future__ import annotations

from invlight.lights._directional import AMBIENT_MODELS, AMBIENT_TERMS, LUMINANCE, Directional, ambient_columns, attached_cosines
from invlight.lights._model import LightModel, first_order_columns, first_order_fit, numpy64
from invlight.lights._sh import SH

__all__ = ["LightModel", "SH", "Directional", "AMBIENT_MODELS", "AMBIENT_TERMS", "LUMINANCE", "attached_cosines",
           "ambient_columns", "first_order_columns", "first_order_fit", "numpy64"]
