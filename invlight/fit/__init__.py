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

from __future__ import annotations

import lazy_loader

#: The public surface, one name per line with the module that defines it: ``__all__``, ``dir()``
#: and the lazy attributes all come from this one table. Nothing loads until a name is asked for
#: (PEP 562, lazy_loader): the command line reads the vocabulary and the option groups (plain
#: Python) at start-up, and equinox, lineax and the solvers cost half a second that
#: ``invlight prefilter`` should not pay.
EXPORTS = {
    # the fit
    "fit_lighting": "_api",
    "fit_stream": "_stream",
    "check_fit_inputs": "_inputs",
    "used_pixels": "_inputs",
    "eroded_mask": "_parametric",
    # option groups (plain Python)
    "LeastSquares": "_options",
    "Huber": "_options",
    "Cauchy": "_options",
    "RobustLoss": "_options",
    "LOSS_TYPES": "_options",
    "check_group": "_options",
    "loss_named": "_options",
    "Ridge": "_options",
    "NonNegative": "_options",
    "Albedo": "_options",
    "Selection": "_options",
    "Solver": "_options",
    "FitThresholds": "_vocabulary",
    # results and reports
    "FitResult": "_result",
    "FitStatus": "_result",
    "format_report": "_report",
    "format_lights": "_report",
    # vocabulary and constants
    "COEFFICIENT_NAMES": "_vocabulary",
    "FLOAT_COUNT_PIXELS": "_vocabulary",
    "AMBIENT_MODELS": "_vocabulary",
    "EXPOSURES": "_vocabulary",
    "FALLBACKS": "_vocabulary",
    "METHODS": "_vocabulary",
    "MODELS": "_vocabulary",
    "REFINE_CONDITION": "_vocabulary",
    "REFINEMENT_STEPS": "_vocabulary",
    "ROBUST_LOSSES": "_vocabulary",
    "SANDWICH_PIXELS": "_vocabulary",
    "SANDWICH_RUN": "_vocabulary",
    "SUM_BLOCK": "_vocabulary",
    "SUM_CHUNK": "_vocabulary",
    "SUMMED_PIXELS": "_vocabulary",
    "WEAK_VARIANCE_INFLATION": "_vocabulary",
    "GRID_SIZE": "_design",
    "sphere_grid": "_design",
    "NONNEGATIVE_WEIGHT": "_prior",
    "CAUCHY_TUNING": "_robust",
    "HUBER_TUNING": "_robust",
    "MAD_TO_SIGMA": "_robust",
    "robust_weights": "_robust",
}

__getattr__, __dir__, __all__ = lazy_loader.attach(
    __name__, submod_attrs={module: [n for n, m in EXPORTS.items() if m == module] for module in set(EXPORTS.values())})
