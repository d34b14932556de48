"""Recover the 27 lighting coefficients from images of a Lambertian object (the inverse problem).

    L̂ = argmin_L  Σ_p w_p ρ(v_p − a_p E_L(n_p) / π)  +  n λ ‖L‖²  [+ (μ n / G) Σ_g min(a̅ E_L(g) / π, 0)²]

for pixel values v_p (linear, docs/conventions.md), albedo a_p, normals n_p, the 9-term irradiance
E_L(n) = Σ Â_l L_lm Y_lm(n) (RH01 eq 7), a loss ρ (squared, Huber or Cauchy), ``n`` used pixels,
an optional ridge λ (relative to the mean squared residual, so it does not depend on the number
of pixels or, both terms being quadratic, on the brightness) and an optional penalty keeping the
recovered irradiance non-negative on a fixed grid of G directions g over the sphere (a̅ the mean
albedo). Each colour channel is an independent 9-parameter problem. Internally the data are
divided by their mean absolute value s, so that tolerances act on coefficients of order 1.

Solvers. Without a robust loss or the non-negativity prior the problem is linear in L: its exact
solution is one Gauss–Newton step, here a 9 × 9 Cholesky solve per channel of the normal
equations (lineax), followed by iterative refinement with the residuals recomputed over all
pixels (corrected semi-normal equations): forming AᵀA squares the condition number of the
design matrix, and a single view is ill-conditioned (PAPER.md), so without it float32 would lose
digits. With a constant (or per-channel) albedo the normal equations come from sums over the
pixels, never forming the (M, 9) design: the Gram matrix from 25 moments of the normals, every
sum accumulated in float64 chunk by chunk in one loop over the pixels (``_summed``), then one
float64 solve (no refinement needed) and the residual sum of squares from the same sums. An
albedo map builds the design
(``_linear``), with two refinement steps; tests check the two give the same numbers. A robust
loss (Huber, Cauchy) makes the problem nonlinear; it is solved by
iteratively reweighted least squares written as an ``optimistix.fixed_point`` (see
``_robust.reweighted_least_squares`` for why not Levenberg–Marquardt on √(2ρ) residuals). The
non-negativity prior alone makes the residuals piecewise linear (hinges that switch on and
off): ``optimistix.least_squares`` with Levenberg–Marquardt, whose damping keeps a step from
overshooting when the active set changes, started from the linear solution. (With a robust loss
too, the active hinges enter each reweighted solve.) ``method="levenberg-marquardt"`` forces
Levenberg–Marquardt for the linear problem as well (tests check both give the same answer).
Gradients flow through all of them: lineax differentiates its linear solves, and optimistix's
``ImplicitAdjoint`` differentiates the nonlinear solutions implicitly.

Cast shadows. With transfer vectors T (:mod:`invlight.transfer`) instead of normals,
``fit_lighting(images, None, visibility=T)``, E_L(n_p) above becomes Σ_{k<9} T_k(x_p) L_k: still
linear in L, solved on the (M, 9) design T/π (the summed solver's 25 moments are moments of
normals and have no counterpart for T); robust losses, priors, per-image fits, the clip level,
statistics and gradients are those of the design-matrix path.

Statistics. The covariance is the sandwich (heteroscedasticity-consistent) estimate; with a
``clip_level`` a second solve also drops the pixels the model predicts near the clip, which
removes the bias of dropping only the pixels observed there (see :func:`fit_lighting`).

Validation. Data-dependent checks (non-finite pixel values, no usable pixel) need concrete
values. On concrete inputs :func:`fit_lighting` runs :func:`check_fit_inputs` when the fit failed
(bad data always make it fail: every used value enters its sums), or first with ``throw=True``,
to raise an error that names the input. Under ``jax.jit``/``vmap``/``grad`` tracing it cannot:
a non-finite input then shows up as a failed :attr:`FitResult.result`, never as a silent number
(call :func:`check_fit_inputs` first).

Scale ambiguities. Only albedo × lighting is observable: with ``albedo=Albedo(a, known=False)`` the result
is the lighting times the (unknown, per channel) albedo scale relative to ``albedo`` and says so
(:attr:`FitResult.scale_ambiguous`). An unknown camera exposure is the same global scale: pixel
values scaled by k give coefficients scaled by k. Exposures that differ between the images of a
joint fit are fitted with ``exposure="per-image"`` (``_exposure``): a gain per image, the
first's 1.

Conditioning. One view sees at most a hemisphere of normals; there the 9 Y_lm are no longer
orthogonal and some combinations of coefficients are weakly determined (Ramamoorthi, PAMI 2002).
The result reports, per coefficient, its variance inflation: the variance of that coefficient
relative to what the same number of pixels with normals spread uniformly over the sphere would
give (the diagonal of the inverse of the normals' SH Gram matrix normalised to the identity for
full coverage); above :data:`WEAK_VARIANCE_INFLATION` it is flagged weakly determined.


Package layout (one private module per concern; each imports only those above it in this list):
``_vocabulary`` (option values, names, :class:`FitThresholds`; no JAX), ``_config`` (the
static ``FitConfig``), ``_design`` (design
terms, monomials, moment map, sphere grid), ``_report`` (report text from a result's numpy
copies), ``_inputs`` (layouts, the used-pixel rule :func:`used_pixels`, :func:`check_fit_inputs`),
``_result`` (:class:`FitStatus`, :class:`FitResult`), ``_linalg`` (Gram, Jacobi, Cholesky),
``_prior`` (non-negativity, Levenberg–Marquardt), ``_robust`` (losses, IRLS), ``_statistics``
(sandwich covariance, the result's statistics), ``_summed`` and ``_linear`` (the two solvers),
``_exposure`` (a gain per image), ``_visibility`` (cast shadows of the directional model), ``_parametric`` (the directional model's entry and ``erode``), ``_chunk_sums`` (one chunk's sums), ``_stream`` (:func:`fit_stream`: the joint fit over a stream of chunks, float64 normal
equations accumulated chunk by chunk), ``_api`` (:func:`fit_lighting`). ``tests/test_fit_package.py`` keeps the graph free of circles.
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
