"""What a fit returns: :class:`FitStatus` (why it stopped), :class:`FitResult` (plain data),
and the conversion of optimistix's outcomes (optimistix imported only when a nonlinear solver
ran, so that the linear path and the command line start without it)."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import lineax as lx
import numpy as np

from invlight.errors import InvlightError
from invlight.fit._vocabulary import WEAK_VARIANCE_INFLATION
from invlight.fit._report import (PYTHON_HINTS, Hints, exposure_entry, format_report, has_signal, lights_entry, one_fit,
                                  statistics, verdict, weak_coefficients)
from invlight.lights import SH, LightModel


class FitStatus(lx.RESULTS):  # pyright: ignore
    """Why a fit stopped: lineax's and optimistix's outcomes plus the fit's own failures.

    It extends lineax's enumeration with optimistix's messages (copied, so that the linear path
    never imports optimistix: a command-line fit starts faster) and the fit's own.
    """

    nonlinear_max_steps_reached = (
        "The maximum number of steps was reached in the nonlinear solver. "
        "The problem may not be solveable (e.g., a root-find on a function that has no "
        "roots), or you may need to increase `max_steps`."
    )
    nonlinear_divergence = "Nonlinear solve diverged."
    nonfinite = "Nonfinite (inf or nan) values detected during solve."

    too_few_pixels = (
        "fewer than 9 usable pixels (with light_order L: (L + 1)^2): a fit of 9 coefficients per "
        "channel needs at least 9 pixels with a valid normal, inside the mask and not saturated"
    )
    degenerate_normals = (
        "the normals do not determine all 9 coefficients (singular design matrix): add views "
        "with other normals, or pass ridge > 0 (with light_order L > 2: the transfer vectors do "
        "not determine all (L + 1)^2; a ridge or a lower light_order)"
    )



def index_fit(result, index):
    """The ``index``-th fit of a batched result, as numpy arrays. Each leaf stays an ndarray
    (a 0-d one for scalars): equinox reads an enumeration item's message only from an array, and
    a numpy scalar made the message of ``result[i]`` "unknown"."""
    return jax.tree_util.tree_map(lambda leaf: np.asarray(np.asarray(leaf)[index]), result)


def status_message(status: FitStatus, batch_shape: tuple[int, ...]):
    """The message of a fit's ``result`` (``FitStatus``): str, or a list of str over a 1-D batch
    (nested lists over more axes); "" for success."""
    if not batch_shape:
        return FitStatus[status]
    return [status_message(index_fit(status, i), batch_shape[1:]) for i in range(batch_shape[0])]


class FitResult(eqx.Module):
    """The outcome of :func:`fit_lighting`, for every light model: the lighting's SH coefficients
    and their standard errors, the model's own parameters and theirs, how the solver stopped, and
    statistics.

    The same fields for every model (:mod:`invlight.lights`): ``coeffs`` is always the radiance
    SH projection of the fitted lighting (what every SH reader of a coefficient file uses),
    ``params`` / ``param_errors`` the model's parameter pytree and its standard errors (for
    ``SH`` the coefficients themselves; for ``Directional`` ``{"directions" (K, 3), "intensities"
    (K, C), "ambient" (A, C)}`` with the directions' errors in degrees, √(var α + var β) of two
    tangent-plane angles). Statistics that a model's solver does not compute (the SH
    conditioning, the sphere-grid irradiance, the exposure gains) are None.

    Plain data: a pytree (equinox Module) that passes through ``jax.jit`` and ``jax.vmap``; a
    batched fit (``per_image=True``) has one leading axis on every array. Its reports
    (``str(result)``, :meth:`summary`, :meth:`verdict`, :meth:`statistics`) read host-side
    copies of the arrays (:func:`invlight.fit.format_report`): printing compiles nothing.

    Attributes
    ----------
    model : LightModel
        The fitted model (static): ``SH(order)`` or ``Directional(count, ambient)``.
    params, param_errors : dict of arrays (properties)
        The model's parameters and their standard errors (see above).
    coeffs : (..., K, C) float
        Radiance coefficients L_lm in the frame of the normals (with ``scale_ambiguous``: times
        the unknown albedo scale). K = 9 (order-2 light, the default) or (L + 1)² for a
        shadow-aware fit with ``light_order=L``; its first 9 rows are then the order-2 part of
        that light (``coeffs[..., :9, :]``, what order-2 tools read). Every statistic below has
        K where the order-2 fit has 9: it describes the one joint estimate of all K coefficients
        (the covariance of the first 9 is the leading block of ``covariance``).
    result : FitStatus
        Why the solver stopped; ``message`` reads it.
    success : (...) bool
        The solver converged and the result is usable (``result`` is ``FitStatus.successful``).
    iterations : (...) int
        Levenberg–Marquardt steps, or for the linear solver the number of linear solves
        (1 + refinement steps).
    pixels_used : (...) int
        Pixels (over all images) that entered the fit.
    rms : (..., C) float
        Root mean square of the residuals v − a E/π over the used pixels (pixel units).
    mean_value : (..., C) float
        Mean pixel value over the used pixels (to read ``rms`` relative to it).
    robust_scale : (..., C) float
        The residual scale σ the robust loss used (pixel units); NaN without a robust loss.
    outlier_fraction : (..., C) float
        Fraction of used pixels the robust loss down-weighted (|r| > tuning · σ); NaN without.
    covariance : (..., C, K, K) float
        Covariance of each channel's coefficients: the sandwich (heteroscedasticity-consistent,
        HC1) estimate H⁻¹ B H⁻¹ n/(n − K) from the residuals (and the robust weights); above
        :data:`SANDWICH_PIXELS` pixels (:class:`FitThresholds`), B is summed over a regular
        subsample and rescaled.
    standard_errors : (..., K, C) float
        The square roots of the covariance diagonals.
    condition_number : (..., C) float
        Condition number of each channel's (weighted) design matrix.
    variance_inflation : (..., K) float
        Per coefficient: variance relative to full-sphere coverage with the same pixel count
        (for l ≥ 3, relative to rows as large as the unshadowed l = 2 ones:
        :func:`invlight.fit._design.coverage_scales`, since without shadows they are unobservable).
    coverage_eigenvalues : (..., K) float
        Eigenvalues (ascending) of the normals' SH Gram matrix, normalised so that uniform
        full-sphere coverage gives all ones.
    coverage_eigenvectors : (..., K, K) float
        The matching eigenvectors (columns): combinations of coefficients, weakest first.
    min_irradiance : (..., C) float
        The smallest recovered irradiance E over a grid of directions covering the sphere.
    mean_irradiance : (..., C) float
        The mean recovered irradiance over the sphere, Â_0 Y00 L00 = (√π / 2) L00.
    fallback : (...) int
        For a robust loss, index into :data:`FALLBACKS`: 0 it converged; 1 a Cauchy fit did not
        (its iteratively reweighted least squares reached ``max_steps``) and the Huber fit is
        returned; 2 neither did and the least-squares fit (the robust fits' start) is returned.
        0 without a robust loss.
    exposure : (..., N) float or None
        With ``exposure="per-image"``: the fitted gain g_i of each image relative to the first
        (g_0 = 1 exactly: only g_i × lighting is observable, so ``coeffs`` is the lighting at the
        first image's exposure). None otherwise.
    exposure_errors : (..., N) float or None
        Standard errors of the gains (0 for the first), from the joint sandwich covariance of
        lighting and log gains (delta method); ``covariance`` and ``standard_errors`` then
        include the gains' uncertainty. None without ``exposure="per-image"``.
    exposure_linked : (..., N) bool or None
        Whether image i shares normal directions with the first image, directly or through
        other images (:func:`invlight.fit._exposure.linked_images`): an image that is not has an
        unobservable gain (its value rests on the 9-term model's extrapolation), which the
        verdict says. None without ``exposure="per-image"``.
    robust_tuning : (..., C) float or None
        With a robust loss: the tuning constant c of the returned fit, in units of
        ``robust_scale`` (Huber's weights fall below 1, Cauchy's below 1/2, beyond c σ): the
        loss's 95%-efficiency constant raised to the residuals' Gaussian-tail cutoff
        (:func:`invlight.fit._robust.adaptive_tuning`). None without a robust loss.
    tail_excess : (..., C) float or None
        With a robust loss: the fraction of used pixels by which the residuals' tail beyond
        2.5 σ exceeds a Gaussian's (Gervini & Yohai's d, the estimated outlier fraction;
        :func:`invlight.fit._robust.gaussian_tail_excess`); near 0 for Gaussian residuals.
        None without a robust loss.
    model_parameters, model_errors : dict or None
        The stored parameters of a model other than SH (read them as ``params`` and
        ``param_errors``); None for SH, whose parameters are ``coeffs``.
    shadow_iterations, shadow_changes : (...) int or None
        Directional model with a visibility: the re-solves with the visibility re-cast, and the
        pixel visibilities that still changed in the last one (0: converged). None otherwise.
    robust : str
        The loss used (static).
    scale_ambiguous : bool
        True when the albedo was not known: ``coeffs`` is albedo × lighting (static).
    erode : int
        Pixels taken off the silhouette before the fit (static; ``Selection(erode=...)``).
    """

    coeffs: jax.Array
    result: FitStatus
    success: jax.Array
    iterations: jax.Array
    pixels_used: jax.Array
    rms: jax.Array
    mean_value: jax.Array
    robust_scale: jax.Array
    standard_errors: jax.Array
    fallback: jax.Array
    outlier_fraction: jax.Array | None = None
    covariance: jax.Array | None = None
    condition_number: jax.Array | None = None
    variance_inflation: jax.Array | None = None
    coverage_eigenvalues: jax.Array | None = None
    coverage_eigenvectors: jax.Array | None = None
    min_irradiance: jax.Array | None = None
    mean_irradiance: jax.Array | None = None
    exposure: jax.Array | None = None
    exposure_errors: jax.Array | None = None
    exposure_linked: jax.Array | None = None
    robust_tuning: jax.Array | None = None
    tail_excess: jax.Array | None = None
    model_parameters: dict | None = None
    model_errors: dict | None = None
    shadow_iterations: jax.Array | None = None
    shadow_changes: jax.Array | None = None
    model: LightModel | None = eqx.field(static=True, default=None)
    robust: str = eqx.field(static=True, default="none")
    scale_ambiguous: bool = eqx.field(static=True, default=False)
    erode: int = eqx.field(static=True, default=0)

    @property
    def light_model(self) -> LightModel:
        """The fitted model: ``model``, or ``SH(order)`` of the coefficients when not recorded."""
        return self.model if self.model is not None else SH(self.light_order)

    @property
    def params(self) -> dict:
        """The model's parameters (a dict of arrays; for SH ``{"coeffs": coeffs}``)."""
        return self.model_parameters if self.model_parameters is not None else {"coeffs": self.coeffs}

    @property
    def param_errors(self) -> dict:
        """The standard errors of :attr:`params`, the same keys (directions in degrees)."""
        return self.model_errors if self.model_errors is not None else {"coeffs": self.standard_errors}

    def lights(self) -> list[dict]:
        """The coefficient file's ``"lights"`` entry of a single fit of a model with lights
        (:meth:`invlight.lights.LightModel.entry`); [] for the SH model."""
        return lights_entry(self)

    # --- derived values and reports (invlight.fit._report) ------------------------------------
    @property
    def message(self):
        """Why the solver stopped ("" when it succeeded): str, or a list of one str per fit when
        batched."""
        return status_message(self.result, self.batch_shape)

    @property
    def light_order(self) -> int:
        """The order L of the fitted light: ``coeffs`` has (L + 1)² rows (2 unless a shadow-aware
        fit asked for more)."""
        return math.isqrt(self.coeffs.shape[-2]) - 1

    @property
    def weakly_determined(self):
        """(..., K) bool: coefficients whose variance inflation exceeds the threshold (all False
        for a model whose solver does not compute it)."""
        if self.variance_inflation is None:
            return np.zeros(self.coeffs.shape[:-1], bool)
        return self.variance_inflation > WEAK_VARIANCE_INFLATION

    @property
    def has_signal(self):
        """Whether the used pixels hold a signal (some channel's mean value above 0): bool, or
        (N,) bool when batched. False for all-black images; the verdict then says so."""
        value = has_signal(self)
        return bool(value) if value.ndim == 0 else value

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(self.coeffs.shape[:-2])

    def __getitem__(self, index) -> "FitResult":
        """The ``index``-th fit of a batched (``per_image=True``) result (numpy arrays)."""
        if not self.batch_shape:
            raise InvlightError("this result holds a single fit; it cannot be indexed")
        return index_fit(self, index)

    def weak_coefficients(self) -> list[tuple[str, str]]:
        """(name, explanation) for each weakly determined coefficient of a single fit."""
        return weak_coefficients(self)

    def verdict(self, hints: Hints = PYTHON_HINTS) -> str:
        """One line: whether the fit succeeded, how well it explains the data, what is weak;
        remedies in the vocabulary of ``hints`` (:class:`~invlight.fit.Hints`, default Python's)."""
        return verdict(one_fit(self), hints)

    def statistics(self, hints: Hints = PYTHON_HINTS) -> dict:
        """The fit statistics as plain JSON-ready Python values (for coefficient files); the
        verdict's remedies in the vocabulary of ``hints``."""
        return statistics(self, hints)

    def exposure_entry(self, names=None) -> dict:
        """The coefficient file's ``"per_image_exposure"`` entry of a single ``exposure="per-image"`` fit:
        gains, standard errors and ``linked`` in image order (:func:`invlight.fit._report.exposure_entry`)."""
        return exposure_entry(self, names)

    def summary(self) -> str:
        """A human-readable table: coefficients ± standard errors, statistics and the verdict."""
        return format_report(self)

    def __str__(self) -> str:
        return format_report(self)


def from_optimistix(result) -> FitStatus:
    """An ``optimistix.RESULTS`` item as a :class:`FitStatus` (same names, same messages)."""
    import optimistix as optx

    status = FitStatus.where(result == optx.RESULTS.successful, FitStatus.successful, FitStatus.nonlinear_divergence)
    for name in ("nonlinear_max_steps_reached", "nonfinite", "singular", "max_steps_reached", "breakdown", "stagnation"):
        if hasattr(optx.RESULTS, name) and hasattr(FitStatus, name):
            status = FitStatus.where(result == getattr(optx.RESULTS, name), getattr(FitStatus, name), status)
    return status


def first_failure(results, channels: int) -> FitStatus:
    """Combine per-channel outcomes (a vmapped enumeration item): the first failure wins."""
    def pick(index):
        return from_optimistix(jax.tree_util.tree_map(lambda leaf: leaf[index], results))

    status = pick(0)
    for c in range(1, channels):
        status = FitStatus.where(status == FitStatus.successful, pick(c), status)
    return status
