"""Recover the lighting from images of a Lambertian object of known normals (the inverse problem).

    L̂ = argmin_L  Σ_p ρ(v_p − a_p E_L(n_p) / π)  (+ priors)

for pixel values v_p (linear, docs/conventions.md), albedo a_p, normals n_p and the irradiance
E_L of a light model of :mod:`invlight.lights` (``SH(2)``: RH01's 9 coefficients per channel;
``Directional(K)``: K distant lights and an ambient). :func:`fit_lighting` takes its options as
small frozen groups (a loss, priors, ``Albedo``, ``Selection``, ``Solver``) and the model picks
the solver: the linear SH fit by normal equations (from float64 sums over the pixels for a
constant albedo), a robust loss by iteratively reweighted least squares, the non-negativity prior
and the directional model by Levenberg–Marquardt; gradients flow through all of them (lineax,
optimistix's implicit adjoint). :func:`fit_stream` fits a stream of chunks with bounded memory.
Results are plain data (:class:`FitResult`, one type for every model: coefficients, sandwich
standard errors, conditioning, a status); :func:`format_report` writes them out.

Only albedo × lighting is observable: an albedo known up to scale, or an unknown exposure, scales
the lighting, and the result says so. One view sees at most a hemisphere of normals, so some
coefficients are weakly determined; the result flags them (:data:`WEAK_VARIANCE_INFLATION`).

Why each solver, the measurements behind the defaults, and the package's modules:
docs/design/fit.md. An unknown albedo shared by several photos: :mod:`invlight.photos`.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
