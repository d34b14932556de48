"""Shading-based depth refinement: ``jax.grad`` through :func:`invlight.fit.fit_lighting`.

A coarse depth map (a depth camera's, smooth and noisy) and one or more photos of its view, each
under its own lighting, give back the fine shape: :func:`refine_depth` minimises the photos'
misfit to ``albedo · E_L(n(depth)) / π`` plus a pull to the measured depth and a smoothness term,
with L each photo's 9-coefficient lighting fitted inside the objective (the bilevel form, its
gradient through the fit) or once from the initial normals (the alternating baseline).

- :func:`refine_depth`: the refinement, :class:`RefineResult` its outcome;
- :class:`RefineSettings`: every tunable, documented with its default;
- :func:`refine_problem`, :class:`RefineProblem`: the objective itself, a pytree with
  ``jax.jit``-able methods (for a caller's own optimiser, or its gradient);
- :func:`depth_view`: an orthographic or pinhole view's back-projection.

The normals from depth are :func:`invlight.capture.surface_normals`, the finite-difference rule of
``invlight normals --depth``. Above :mod:`invlight.fit` in the layers (docs/architecture.md),
beside :mod:`invlight.photos` (whose ``estimate_albedo`` gives a shared albedo).
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
