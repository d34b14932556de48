"""Light models: what the lighting is, as traceable JAX functions of a parameter pytree.

- :class:`LightModel`: the interface (parameters, shading, SH projection, initial guess, file entry);
- :class:`SH`: (order + 1)² radiance SH coefficients per channel (RH01's 9 at order 2);
- :class:`Directional`: K distant lights plus an ambient of order ≤ 1.

A model is a frozen description, validated when built; :mod:`invlight.fit` fits its parameters
(``fit_lighting(images, normals, model=Directional(2))``). A new model is one module here plus its
tests (docs/architecture.md).
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
