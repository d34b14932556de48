"""Light models: what the lighting is, as traceable JAX functions of a parameter pytree.

- :class:`LightModel`: the interface (parameters, shading, SH projection, initial guess, file entry);
- :class:`SH`: (order + 1)² radiance SH coefficients per channel (RH01's 9 at order 2);
- :class:`Directional`: K distant lights plus an ambient of order ≤ 1.

A model is a frozen description, validated when built; :mod:`invlight.fit` fits its parameters
(``fit_lighting(images, normals, model=Directional(2))``). A new model is one module here plus its
tests (docs/architecture.md).
"""

from __future__ import annotations

import lazy_loader

#: The public surface, one name per line with the module that defines it: ``__all__``, ``dir()``
#: and the (lazy, PEP 562) attributes all come from this one table.
EXPORTS = {
    "LightModel": "_model",
    "first_order_columns": "_model",
    "first_order_fit": "_model",
    "numpy64": "_model",
    "SH": "_sh",
    "Directional": "_directional",
    "AMBIENT_MODELS": "_directional",
    "AMBIENT_TERMS": "_directional",
    "LUMINANCE": "_directional",
    "attached_cosines": "_directional",
    "ambient_columns": "_directional",
}

__getattr__, __dir__, __all__ = lazy_loader.attach(
    __name__, submod_attrs={module: [n for n, m in EXPORTS.items() if m == module] for module in set(EXPORTS.values())})
