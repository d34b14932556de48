"""Recover the 27 lighting coefficients from images of a Lambertian object (the inverse problem).

    L̂ = argmin_L  Σ_p w_p ρ(v_p − a_p E_L(n_p) / π)  +  n λ ‖L‖²  [+ (μ n / G) Σ_g min(a̅ E_L(g) / π, 0)²]

for pixel values v_p (linear, CONVENTIONS.md), albedo a_p, normals n_p, the 9-term irradiance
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
sum accumulated chunk by chunk in one loop over the pixels (:func:`_solve_summed`); one
refinement step, a second where the system is ill-conditioned. An albedo map builds the design
(:func:`_solve`), with two refinement steps; tests check the two give the same numbers. A robust
loss (Huber, Cauchy) makes the problem nonlinear; it is solved by
iteratively reweighted least squares written as an ``optimistix.fixed_point`` (see
:func:`_reweighted_least_squares` for why not Levenberg–Marquardt on √(2ρ) residuals). The
non-negativity prior alone makes the residuals piecewise linear (hinges that switch on and
off): ``optimistix.least_squares`` with Levenberg–Marquardt, whose damping keeps a step from
overshooting when the active set changes, started from the linear solution. (With a robust loss
too, the active hinges enter each reweighted solve.) ``method="levenberg-marquardt"`` forces
Levenberg–Marquardt for the linear problem as well (tests check both give the same answer).
Gradients flow through all of them: lineax differentiates its linear solves, and optimistix's
``ImplicitAdjoint`` differentiates the nonlinear solutions implicitly.

Statistics. The covariance is the sandwich (heteroscedasticity-consistent) estimate; with a
``clip_level`` a second solve also drops the pixels the model predicts near the clip, which
removes the bias of dropping only the pixels observed there (see :func:`fit_lighting`).

Validation. Data-dependent checks (non-finite pixel values, no usable pixel) need concrete
values. On concrete inputs :func:`fit_lighting` runs :func:`check_fit_inputs` when the fit failed
(bad data always make it fail: every used value enters its sums), or first with ``throw=True``,
to raise an error that names the input. Under ``jax.jit``/``vmap``/``grad`` tracing it cannot:
a non-finite input then shows up as a failed :attr:`FitResult.result`, never as a silent number
(call :func:`check_fit_inputs` first).

Scale ambiguities. Only albedo × lighting is observable: with ``albedo_known=False`` the result
is the lighting times the (unknown, per channel) albedo scale relative to ``albedo`` and says so
(:attr:`FitResult.scale_ambiguous`). An unknown camera exposure is the same global scale: pixel
values scaled by k give coefficients scaled by k.

Conditioning. One view sees at most a hemisphere of normals; there the 9 Y_lm are no longer
orthogonal and some combinations of coefficients are weakly determined (Ramamoorthi, PAMI 2002).
The result reports, per coefficient, its variance inflation: the variance of that coefficient
relative to what the same number of pixels with normals spread uniformly over the sphere would
give (the diagonal of the inverse of the normals' SH Gram matrix normalised to the identity for
full coverage); above :data:`WEAK_VARIANCE_INFLATION` it is flagged weakly determined.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from functools import lru_cache, partial

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np

from invlight.errors import InvlightError, describe_shape
from invlight.irradiance import safe_unit_normals, valid_normals
from invlight.sh import basis_order2, clamped_cosine_coefficients

__all__ = [
    "fit_lighting",
    "check_fit_inputs",
    "FitResult",
    "FitStatus",
    "COEFFICIENT_NAMES",
    "ROBUST_LOSSES",
    "METHODS",
    "WEAK_VARIANCE_INFLATION",
    "NONNEGATIVE_WEIGHT",
    "sphere_grid",
]

#: Names of the 9 coefficients in CONVENTIONS.md order.
COEFFICIENT_NAMES = ("L00", "L1-1", "L10", "L11", "L2-2", "L2-1", "L20", "L21", "L22")
ROBUST_LOSSES = ("none", "huber", "cauchy")
METHODS = ("auto", "normal-equations", "levenberg-marquardt")
#: Tuning constants (in units of the residuals' robust standard deviation) giving 95% efficiency
#: under Gaussian noise: the usual choices (Huber 1964; Holland & Welsch 1977).
HUBER_TUNING = 1.345
CAUCHY_TUNING = 2.3849
#: 1/Φ⁻¹(3/4): the median absolute deviation of Gaussian noise times this is its σ.
MAD_TO_SIGMA = 1.482602218505602
#: A coefficient whose variance is this many times what full-sphere coverage gives is "weak"
#: (its standard error is > √10 ≈ 3.2× larger). A hemisphere seen head-on gives about 130 for L00
#: and the coefficient along the view axis, 20 for L22; several views around an object give ≈ 1.
WEAK_VARIANCE_INFLATION = 10.0
#: Weight μ of the non-negativity penalty relative to a pixel's squared residual (per grid point,
#: times n/G): large enough that the recovered irradiance is non-negative to within a small
#: fraction of its mean, small enough for Levenberg–Marquardt to converge in a few steps.
NONNEGATIVE_WEIGHT = 1000.0
#: Iterative-refinement steps after the normal-equation solve (see the module docstring). The
#: summed solver (constant albedo) takes the second only when the Jacobi-scaled normal
#: equations' condition number exceeds REFINE_CONDITION (one view: about 10³; a sphere: 4).
REFINEMENT_STEPS = 2
REFINE_CONDITION = 100.0
GRID_SIZE = 512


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
        "fewer than 9 usable pixels: a fit of 9 coefficients per channel needs at least 9 pixels "
        "with a valid normal, inside the mask and not saturated"
    )
    degenerate_normals = (
        "the normals do not determine all 9 coefficients (singular design matrix): add views "
        "with other normals, or pass ridge > 0"
    )


@lru_cache(maxsize=None)
def sphere_grid(count: int = GRID_SIZE) -> np.ndarray:
    """A Fibonacci lattice of ``count`` nearly uniform unit directions, (count, 3) float64."""
    index = np.arange(count) + 0.5
    z = 1.0 - 2.0 * index / count
    radius = np.sqrt(1.0 - z * z)
    phi = np.pi * (1.0 + math.sqrt(5.0)) * index
    return np.stack([radius * np.cos(phi), radius * np.sin(phi), z], axis=-1)


@lru_cache(maxsize=None)
def _grid_design() -> np.ndarray:
    """Â_k Y_k(g) / π on :func:`sphere_grid`: (G, 9) float64 (numpy: a constant under jit)."""
    x, y, z = sphere_grid().T
    return np.stack(_monomials(x, y, z, np.ones_like(x)), axis=-1) * np.asarray(_monomial_scales())


def _kernel_over_pi(dtype):
    return jnp.asarray(clamped_cosine_coefficients(2, per_coefficient=True) / np.pi, dtype)


class FitResult(eqx.Module):
    """The outcome of :func:`fit_lighting`: coefficients, how the solver stopped, and statistics.

    A pytree (equinox Module): it passes through ``jax.jit`` and ``jax.vmap``; a batched fit
    (``per_image=True``) has one leading axis on every array.

    Attributes
    ----------
    coeffs : (..., 9, C) float
        Radiance coefficients L_lm in the frame of the normals (with ``scale_ambiguous``: times
        the unknown albedo scale).
    result : FitStatus
        Why the solver stopped; ``success`` and ``message`` read it.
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
    covariance : (..., C, 9, 9) float
        Covariance of each channel's coefficients: the sandwich (heteroscedasticity-consistent,
        HC1) estimate H⁻¹ B H⁻¹ n/(n − 9) from the residuals (and the robust weights); above
        :data:`SANDWICH_PIXELS` pixels, B is summed over a regular subsample and rescaled.
    condition_number : (..., C) float
        Condition number of each channel's (weighted) design matrix.
    variance_inflation : (..., 9) float
        Per coefficient: variance relative to full-sphere coverage with the same pixel count.
    coverage_eigenvalues : (..., 9) float
        Eigenvalues (ascending) of the normals' SH Gram matrix, normalised so that uniform
        full-sphere coverage gives all ones.
    coverage_eigenvectors : (..., 9, 9) float
        The matching eigenvectors (columns): combinations of coefficients, weakest first.
    min_irradiance : (..., C) float
        The smallest recovered irradiance E over a grid of directions covering the sphere.
    mean_irradiance : (..., C) float
        The mean recovered irradiance over the sphere, Â_0 Y00 L00 = (√π / 2) L00.
    robust : str
        The loss used (static).
    scale_ambiguous : bool
        True when the albedo was not known: ``coeffs`` is albedo × lighting (static).
    """

    coeffs: jax.Array
    result: FitStatus
    iterations: jax.Array
    pixels_used: jax.Array
    rms: jax.Array
    mean_value: jax.Array
    robust_scale: jax.Array
    outlier_fraction: jax.Array
    covariance: jax.Array
    condition_number: jax.Array
    variance_inflation: jax.Array
    coverage_eigenvalues: jax.Array
    coverage_eigenvectors: jax.Array
    min_irradiance: jax.Array
    mean_irradiance: jax.Array
    robust: str = eqx.field(static=True, default="none")
    scale_ambiguous: bool = eqx.field(static=True, default=False)

    # --- derived values -------------------------------------------------------------------
    @property
    def success(self):
        """(...) bool: the solver converged and the result is usable."""
        return self.result == FitStatus.successful

    @property
    def message(self) -> str:
        """Why the solver stopped ("" when it succeeded); one message per fit when batched."""
        return FitStatus[self.result]

    @property
    def standard_errors(self):
        """(..., 9, C) float: the square roots of the covariance diagonals."""
        diagonal = jnp.diagonal(self.covariance, axis1=-2, axis2=-1)  # (..., C, 9)
        return jnp.swapaxes(jnp.sqrt(jnp.maximum(diagonal, 0.0)), -1, -2)

    @property
    def weakly_determined(self):
        """(..., 9) bool: coefficients whose variance inflation exceeds the threshold."""
        return self.variance_inflation > WEAK_VARIANCE_INFLATION

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(self.coeffs.shape[:-2])

    # Host-side (numpy) views for reports: no JAX dispatch, so nothing compiles for a printout.
    def _successful_numpy(self) -> np.ndarray:
        return np.asarray(self.result._value) == np.asarray(FitStatus.successful._value)

    def _standard_errors_numpy(self) -> np.ndarray:
        covariance = np.asarray(self.covariance, np.float64)
        diagonal = np.diagonal(covariance, axis1=-2, axis2=-1)
        return np.swapaxes(np.sqrt(np.maximum(diagonal, 0.0)), -1, -2)

    def _single(self, index=None) -> "FitResult":
        if index is None:
            if self.batch_shape:
                raise InvlightError(
                    f"this result holds {self.batch_shape} fits; pick one with result[i] "
                    "(or use summary(), which lists them all)"
                )
            return self
        return jax.tree_util.tree_map(lambda leaf: np.asarray(leaf)[index], self)

    def __getitem__(self, index) -> "FitResult":
        """The ``index``-th fit of a batched (``per_image=True``) result."""
        if not self.batch_shape:
            raise InvlightError("this result holds a single fit; it cannot be indexed")
        return self._single(index)

    def weak_coefficients(self) -> list[tuple[str, str]]:
        """(name, explanation) for each weakly determined coefficient of a single fit."""
        single = self._single()
        inflation = np.asarray(single.variance_inflation, dtype=np.float64)
        vectors = np.asarray(single.coverage_eigenvectors, dtype=np.float64)
        values = np.asarray(single.coverage_eigenvalues, dtype=np.float64)
        out = []
        for k in np.flatnonzero(inflation > WEAK_VARIANCE_INFLATION):
            # The weak combination that involves this coefficient most.
            share = vectors[k, :] ** 2 / np.maximum(values, 1e-30)
            j = int(np.argmax(share))
            combination = " ".join(
                f"{'+' if vectors[i, j] >= 0 else '−'}{abs(vectors[i, j]):.2f} {COEFFICIENT_NAMES[i]}"
                for i in np.argsort(-np.abs(vectors[:, j]))
                if abs(vectors[i, j]) > 0.2
            ).lstrip("+")
            out.append(
                (
                    COEFFICIENT_NAMES[k],
                    f"{COEFFICIENT_NAMES[k]}: standard error {math.sqrt(inflation[k]):.1f}× that of "
                    f"full-sphere coverage; the normals barely constrain {combination} "
                    f"(coverage eigenvalue {values[j]:.3g} of 1)",
                )
            )
        return out

    def verdict(self) -> str:
        """One line: whether the fit succeeded, how well it explains the data, what is weak."""
        single = self._single()
        if not bool(single._successful_numpy()):
            return f"fit failed: {single.message}"
        rms = np.asarray(single.rms, dtype=np.float64)
        mean = np.asarray(single.mean_value, dtype=np.float64)
        relative = float(np.max(rms / np.maximum(np.abs(mean), 1e-30)))
        channels = single.coeffs.shape[-1]
        weak = [name for name, _ in single.weak_coefficients()]
        parts = []
        quality = "good fit" if relative < 0.05 else "poor fit"
        parts.append(f"{quality}: RMS residual {100 * relative:.2g}% of mean")
        if single.robust != "none":
            outliers = float(np.max(np.asarray(single.outlier_fraction)))
            parts.append(f"{100 * outliers:.3g}% of pixels down-weighted ({single.robust})")
        elif relative >= 0.05:
            parts.append("outliers or shadows? try robust='huber' or 'cauchy'")
        if weak:
            parts.append(
                f"weakly determined: {', '.join(weak)} (the normals cover only part of the "
                "sphere, e.g. one view sees a hemisphere)"
            )
        else:
            parts.append(f"all {9 * channels} coefficients determined")
        low = float(np.min(np.asarray(single.min_irradiance) / np.maximum(np.asarray(single.mean_irradiance), 1e-30)))
        if low < -0.05:
            parts.append(
                f"recovered irradiance negative in some directions (min {100 * low:.2g}% of mean; "
                "nonnegative=True adds a prior)"
            )
        if single.scale_ambiguous:
            parts.append("albedo unknown: coefficients are albedo × lighting")
        return "; ".join(parts)

    def statistics(self) -> dict:
        """The fit statistics as plain JSON-ready Python values (for coefficient files)."""
        def plain(array):
            return np.asarray(array, dtype=np.float64).tolist()

        success = self._successful_numpy()
        out = {
            "success": success.tolist() if self.batch_shape else bool(success),
            "message": self.message,
            "robust": self.robust,
            "scale_ambiguous": self.scale_ambiguous,
            "iterations": np.asarray(self.iterations).tolist(),
            "pixels_used": np.asarray(self.pixels_used).tolist(),
            "rms": plain(self.rms),
            "mean_value": plain(self.mean_value),
            "standard_errors": self._standard_errors_numpy().tolist(),
            "condition_number": plain(self.condition_number),
            "variance_inflation": plain(self.variance_inflation),
            "weakly_determined": [
                [COEFFICIENT_NAMES[k] for k in np.flatnonzero(row)]
                for row in (np.asarray(self.variance_inflation) > WEAK_VARIANCE_INFLATION).reshape(-1, 9)
            ],
            "min_irradiance": plain(self.min_irradiance),
            "mean_irradiance": plain(self.mean_irradiance),
        }
        if self.robust != "none":
            out["robust_scale"] = plain(self.robust_scale)
            out["outlier_fraction"] = plain(self.outlier_fraction)
        if not self.batch_shape:
            out["weakly_determined"] = out["weakly_determined"][0]
            out["verdict"] = self.verdict()
        return out

    def summary(self) -> str:
        """A human-readable table: coefficients ± standard errors, statistics and the verdict."""
        if self.batch_shape:
            count = int(np.prod(self.batch_shape))
            flat = jax.tree_util.tree_map(
                lambda leaf: np.asarray(leaf).reshape((count,) + np.shape(leaf)[len(self.batch_shape):]), self
            )
            return "\n\n".join(f"fit {i}:\n{flat[i].summary()}" for i in range(count))
        coeffs = np.asarray(self.coeffs, dtype=np.float64)
        errors = self._standard_errors_numpy()
        channels = coeffs.shape[-1]
        labels = "RGB" if channels == 3 else [str(c) for c in range(channels)]
        weak = set(np.flatnonzero(np.asarray(self.variance_inflation) > WEAK_VARIANCE_INFLATION))
        lines = ["coeff " + "".join(f"{labels[c]:>22}" for c in range(channels))]
        for k, name in enumerate(COEFFICIENT_NAMES):
            cells = "".join(f"{coeffs[k, c]:>12.5g} ± {errors[k, c]:<7.2g}" for c in range(channels))
            lines.append(f"{name:<6}{cells}{'  (weak)' if k in weak else ''}")
        lines.append(
            f"pixels used {int(self.pixels_used)}, iterations {int(self.iterations)}, "
            f"RMS residual {', '.join(f'{v:.4g}' for v in np.asarray(self.rms))}, "
            f"condition number {float(np.max(np.asarray(self.condition_number))):.3g}"
        )
        lines.append(self.verdict())
        return "\n".join(lines)

    def __str__(self) -> str:
        return self.summary()


# --- input checks ------------------------------------------------------------------------


def _to_jax(array):
    """A JAX array of ``array``: numpy arrays through ``jax.device_put``, which on the CPU can
    alias them instead of copying (jnp.asarray copies: 5 ms for a 10⁶-pixel fit's inputs)."""
    if isinstance(array, np.ndarray) and not array.dtype == object:
        return jax.device_put(array)
    return jnp.asarray(array)


def _is_traced(*arrays) -> bool:
    return any(isinstance(a, jax.core.Tracer) for a in arrays)


def _layout(images, normals, mask, saturated, albedo):
    """Shapes: (N, H, W, C) images, normals shared or per image; static checks, no data."""
    image_shape = tuple(np.shape(images))
    normal_shape = tuple(np.shape(normals))
    if len(image_shape) not in (3, 4):
        raise InvlightError(
            f"images must have shape (H, W, C) or (N, H, W, C); got {describe_shape(image_shape)}"
        )
    if len(image_shape) == 3:
        image_shape = (1,) + image_shape
    count, height, width, channels = image_shape
    if channels < 1:
        raise InvlightError(f"images must have at least one channel; got {describe_shape(image_shape)}")
    if len(normal_shape) not in (3, 4) or normal_shape[-1] != 3:
        raise InvlightError(
            f"normals must have shape (H, W, 3) or (N, H, W, 3); got {describe_shape(normal_shape)}"
        )
    if normal_shape[-3:-1] != (height, width):
        raise InvlightError(
            f"normals {describe_shape(normal_shape)} do not match the images' size "
            f"(H, W) = {(height, width)}"
        )
    per_image_normals = len(normal_shape) == 4
    if per_image_normals and normal_shape[0] != count:
        raise InvlightError(
            f"normals {describe_shape(normal_shape)} hold {normal_shape[0]} maps for {count} images; "
            "give one (H, W, 3) map for all images or one per image"
        )
    for name, value in (("mask", mask), ("saturated", saturated)):
        if value is None:
            continue
        shape = tuple(np.shape(value))
        if shape not in ((height, width), (count, height, width)):
            raise InvlightError(
                f"{name} must have shape (H, W) = {(height, width)} or (N, H, W) = "
                f"{(count, height, width)}; got {describe_shape(shape)}"
            )
    albedo_shape = tuple(np.shape(albedo))
    allowed = {
        (): (1, 1, 1),
        (channels,): (1, 1, channels),
        (height, width): (1, height * width, 1),
        (height, width, channels): (1, height * width, channels),
        (height, width, 1): (1, height * width, 1),
        (count, height, width): (count, height * width, 1),
        (count, height, width, channels): (count, height * width, channels),
        (count, height, width, 1): (count, height * width, 1),
    }
    if albedo_shape not in allowed:
        raise InvlightError(
            f"albedo must be a scalar, ({channels},), a map (H, W[, C]) = {(height, width)} or "
            f"per image (N, H, W[, C]) = {(count, height, width)}; got {describe_shape(albedo_shape)}"
        )
    return count, height, width, channels, per_image_normals, allowed[albedo_shape]


def _used_pixels_numpy(images, normals, mask, saturated):
    count = images.shape[0]
    normals = np.asarray(normals)
    # Valid: finite and not zero, as in valid_normals. (einsum: numpy's fast path for
    # reductions over a last axis of 3; a non-finite component makes the sum non-finite.)
    with np.errstate(all="ignore"):
        finite = np.isfinite(np.einsum("...i->...", normals.astype(np.float64, copy=False) if normals.dtype == np.float16 else normals))
        valid = finite & (np.einsum("...i,...i->...", normals, normals) > 0)
    used = np.broadcast_to(valid, (count,) + images.shape[1:3]).copy()
    if mask is not None:
        used &= np.broadcast_to(np.asarray(mask, dtype=bool), used.shape)
    return valid, used


def check_fit_inputs(images, normals, *, mask=None, saturated=None, albedo=1.0, per_image=False):
    """Check the data of a fit (not only shapes), raising :class:`InvlightError` on bad input.

    Checks that some pixel has a valid normal (in the mask), that some of them are not
    saturated, that the used pixels' values and albedos are finite, and that each fit has at
    least 9 pixels. :func:`fit_lighting` calls this on concrete inputs when the fit failed (or
    first, with ``throw=True``); call it yourself before fitting under ``jax.jit``, where data
    cannot be inspected.

    Parameters
    ----------
    images : (H, W, C) or (N, H, W, C) float
    normals : (H, W, 3) or (N, H, W, 3) float
    mask, saturated : (H, W) or (N, H, W) bool, optional
    albedo : float, (C,) or a map, optional
    per_image : bool
        Check that each image on its own has enough pixels.
    """
    _layout(images, normals, mask, saturated, albedo)
    images = np.asarray(images)
    if images.ndim == 3:
        images = images[None]
    count = images.shape[0]
    normals = np.asarray(normals)
    valid, used = _used_pixels_numpy(images, normals, mask, saturated)
    if not np.any(valid):
        raise InvlightError(
            f"normals: no pixel has a valid normal (all {valid.size} are zero or not finite)"
        )
    if not np.any(used):
        raise InvlightError(
            f"mask: no pixel with a valid normal is inside the mask ({int(np.sum(valid))} valid normals)"
        )
    candidates = int(np.sum(used))
    if saturated is not None:
        used &= ~np.broadcast_to(np.asarray(saturated, dtype=bool), used.shape)
        if not np.any(used):
            raise InvlightError(
                f"images: all {candidates} pixels with a valid normal are saturated; nothing to fit "
                "(lower the exposure, or raise the clip level)"
            )
    with np.errstate(all="ignore"):
        total = np.sum(np.einsum("...c->...", images), where=used)  # fast path: one sum
    bad = used & ~np.isfinite(images).all(axis=-1) if not np.isfinite(total) else None
    if bad is not None and np.any(bad):
        image_index, row, column = (int(i[0]) for i in np.nonzero(bad))
        raise InvlightError(
            f"images: {int(np.sum(bad))} used pixels are NaN or Inf (first: image {image_index}, "
            f"row {row}, column {column}); mask them out or fix the input"
        )
    albedo_array = np.asarray(albedo)
    if albedo_array.ndim >= 2:
        _, height, width, channels, _, layout = _layout(images, normals, mask, saturated, albedo)
        per_pixel = np.broadcast_to(albedo_array.reshape(layout), (count, height * width, layout[2]))
        bad_albedo = used.reshape(count, -1) & ~np.all(np.isfinite(per_pixel), axis=-1)
        if np.any(bad_albedo):
            raise InvlightError(f"albedo: {int(np.sum(bad_albedo))} used pixels have a NaN or Inf albedo")
    elif not np.all(np.isfinite(albedo_array)):
        raise InvlightError(f"albedo must be finite; got {albedo_array.tolist()}")
    per_fit = used.reshape(count, -1).sum(axis=1) if per_image else np.array([used.sum()])
    if np.any(per_fit < 9):
        which = int(np.argmin(per_fit))
        where = f"image {which}" if per_image else "the images"
        raise InvlightError(
            f"{where}: only {int(per_fit[which])} usable pixels; fitting 9 coefficients per channel "
            "needs at least 9 (valid normal, in the mask, not saturated)"
        )


# --- the public entry point ----------------------------------------------------------------


def fit_lighting(
    images,
    normals,
    *,
    mask=None,
    albedo=1.0,
    albedo_known: bool = True,
    saturated=None,
    clip_level: float | None = None,
    robust: str = "none",
    robust_scale: float | None = None,
    ridge: float = 0.0,
    nonnegative: bool = False,
    per_image: bool = False,
    method: str = "auto",
    max_steps: int = 256,
    rtol: float | None = None,
    atol: float | None = None,
    throw: bool = False,
) -> FitResult:
    """L̂ = argmin_L Σ_p ρ(v_p − a_p E_L(n_p)/π) (+ priors): SH lighting from Lambertian images.

    Parameters
    ----------
    images : (H, W, C) or (N, H, W, C) float
        Linear pixel values (CONVENTIONS.md: a point of albedo a has value a E(n)/π). Decode
        sRGB first (``invlight.images`` readers do). Values of unused pixels are ignored, NaN
        included.
    normals : (H, W, 3) or (N, H, W, 3) float
        One normal map for all images, or one per image; normalised here. Zero or non-finite
        normals are background. The lighting comes out in the frame of the normals.
    mask : (H, W) or (N, H, W) bool, keyword-only, optional
        Pixels to use (True); background normals are excluded regardless.
    albedo : float, (C,), (H, W[, C]) or (N, H, W[, C]) float, keyword-only
        Known albedo: a constant, per channel, or a map. Default 1.
    albedo_known : bool, keyword-only
        False when the albedo is known only up to a scale (per channel): the result is then
        lighting × that scale and says so (``scale_ambiguous``). The arithmetic is the same.
    saturated : (H, W) or (N, H, W) bool, keyword-only, optional
        Saturated pixels (clipped: no information), excluded.
    clip_level : float, keyword-only, optional
        The linear value at which the camera saturates (1.0 for an integer image's top code).
        Dropping only the pixels observed at the clip biases the fit: near the clip, a pixel
        stays only when its noise pushed it down. With ``clip_level`` a second solve also drops
        every pixel whose fitted value in any channel is within 3 RMS residuals of the clip,
        a selection by the model rather than by the noise, which removes that bias.
    robust : {"none", "huber", "cauchy"}, keyword-only
        Loss for outliers the Lambertian model cannot explain (highlights, cast shadows).
    robust_scale : float, keyword-only, optional
        Residual scale σ of the robust loss in pixel units; by default estimated from the
        residuals (1.4826 × their median absolute value, re-estimated once after a first robust
        fit). The loss bends at 1.345 σ (Huber) or 2.385 σ (Cauchy).
    ridge : float, keyword-only
        λ of the ridge penalty λ ‖L‖² added to the mean (over the n used pixels) of the squared
        residuals, i.e. (AᵀA + n λ I) L = Aᵀ v for least squares. Scale-free: images k times
        brighter give k times the coefficients.
    nonnegative : bool, keyword-only
        Add a penalty keeping the recovered irradiance E ≥ 0 on a grid of 512 directions over
        the sphere (weight :data:`NONNEGATIVE_WEIGHT`; real light is never negative). It acts
        where the data do not constrain E, e.g. the hemisphere a single view does not see.
    per_image : bool, keyword-only
        One fit per image (batched with ``jax.vmap``; every result array gets a leading N
        axis) instead of one joint fit over all images.
    method : {"auto", "normal-equations", "levenberg-marquardt"}, keyword-only
        "auto" solves the linear problem (no robust loss, no non-negativity) by the normal
        equations and the others by Levenberg–Marquardt.
    max_steps : int, keyword-only
        Levenberg–Marquardt step limit.
    rtol, atol : float, keyword-only, optional
        Levenberg–Marquardt tolerances on the coefficients normalised by the data scale
        (default 1e-5 and 1e-7 in float32, 1e-10 and 1e-12 in float64).
    throw : bool, keyword-only
        Raise when the solver fails instead of returning a result with ``success`` False.

    Returns
    -------
    FitResult
        ``coeffs`` (9, C) (or (N, 9, C) with ``per_image``), ``success``, ``message``,
        ``standard_errors``, conditioning and residual statistics.

    Raises
    ------
    InvlightError
        Shapes that do not fit together, unknown option values, and (for concrete inputs, see
        :func:`check_fit_inputs`) no usable pixel or non-finite used values.
    """
    if robust not in ROBUST_LOSSES:
        raise InvlightError(f"robust must be one of {', '.join(ROBUST_LOSSES)}; got {robust!r}")
    if method not in METHODS:
        raise InvlightError(f"method must be one of {', '.join(METHODS)}; got {method!r}")
    if method == "normal-equations" and (robust != "none" or nonnegative):
        raise InvlightError(
            "method='normal-equations' solves the linear problem only; robust losses and "
            "nonnegative=True need method='auto' or 'levenberg-marquardt'"
        )
    ridge = float(ridge)
    if not (math.isfinite(ridge) and ridge >= 0):
        raise InvlightError(f"ridge must be a finite number >= 0; got {ridge}")
    if robust_scale is not None:
        robust_scale = float(robust_scale)
        if not (math.isfinite(robust_scale) and robust_scale > 0):
            raise InvlightError(f"robust_scale must be a positive number; got {robust_scale}")
    if clip_level is not None:
        clip_level = float(clip_level)
        if not (math.isfinite(clip_level) and clip_level > 0):
            raise InvlightError(f"clip_level must be a positive number; got {clip_level}")
    if int(max_steps) < 1:
        raise InvlightError(f"max_steps must be >= 1; got {max_steps}")
    count, height, width, channels, per_image_normals, albedo_layout = _layout(
        images, normals, mask, saturated, albedo
    )
    inputs = dict(images=images, normals=normals, mask=mask, saturated=saturated, albedo=albedo)
    concrete = not _is_traced(*inputs.values())
    if concrete and throw:  # before a solver can raise an error of its own
        check_fit_inputs(**inputs, per_image=per_image)
    images = _to_jax(images)
    normals = _to_jax(normals)
    if not jnp.issubdtype(images.dtype, jnp.floating):
        images = images.astype(jnp.result_type(float))
    if not jnp.issubdtype(normals.dtype, jnp.floating):
        normals = normals.astype(jnp.result_type(float))
    # A Python number stays weakly typed: it never promotes float32 data to float64.
    if not isinstance(albedo, (int, float)):
        albedo = jnp.asarray(albedo)
    dtype = jnp.result_type(images, normals, albedo)
    if jnp.finfo(dtype).bits < 32:
        # Half-precision data (EXR half) are fitted in float32: float16 sums over more than
        # 65 504 pixels overflow, and its 3 digits would not hold the normal equations.
        dtype = jnp.float32
    finfo = jnp.finfo(dtype)
    single_precision = finfo.bits <= 32
    if rtol is None:
        rtol = 1e-5 if single_precision else 1e-10
    if atol is None:
        atol = 1e-7 if single_precision else 1e-12
    config = _Config(
        robust=robust,
        robust_scale=robust_scale,
        ridge=ridge,
        nonnegative=bool(nonnegative),
        method=method,
        max_steps=int(max_steps),
        rtol=float(rtol),
        atol=float(atol),
        throw=bool(throw),
        per_image=bool(per_image),
        per_image_normals=per_image_normals,
        summed=_summable(robust, bool(nonnegative), method, albedo_layout, height * width * (1 if per_image else count)),
        albedo_layout=albedo_layout,
        clip_level=clip_level,
    )
    mask = None if mask is None else _to_jax(mask).astype(bool)
    saturated = None if saturated is None else _to_jax(saturated).astype(bool)
    result = _fit_jit(images.astype(dtype), normals.astype(dtype), mask, saturated, jnp.asarray(albedo, dtype), config)
    # Every used value, albedo and normal enters the fit's sums, so bad data (no usable pixel,
    # NaN or Inf) always make it fail: only then are the inputs checked, to raise an error that
    # names the culprit (on 10⁶ pixels the numpy checks cost a third of the fit).
    if concrete and not throw and not np.all(result._successful_numpy()):
        check_fit_inputs(**inputs, per_image=per_image)
    if concrete:
        # Numpy inputs may be aliased, not copied (_to_jax): done before the caller can change them.
        jax.block_until_ready(result)
    if not albedo_known:
        result = dataclasses.replace(result, scale_ambiguous=True)
    return result


class _Config(eqx.Module):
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


@partial(jax.jit, static_argnames=("config",))
def _fit_jit(images, normals, mask, saturated, albedo, config: _Config) -> FitResult:
    if images.ndim == 3:
        images = images[None]
    count, height, width, channels = images.shape
    pixels = height * width
    valid = valid_normals(normals)
    weights = jnp.broadcast_to(valid, (count, height, width))
    if mask is not None:
        weights = weights & jnp.broadcast_to(mask, weights.shape)
    if saturated is not None:
        weights = weights & ~jnp.broadcast_to(saturated, weights.shape)
    weights = weights.reshape(count, pixels)
    values = images.reshape(count, pixels, channels)
    albedo = jnp.broadcast_to(albedo.reshape(config.albedo_layout), config.albedo_layout)
    normals_shape = (count, pixels, 3) if config.per_image_normals else (pixels, 3)
    normals = normals.reshape(normals_shape)

    if config.summed:
        # The plain linear fit with a constant albedo: sums over the pixels, no design matrix.
        albedo = jnp.broadcast_to(albedo[0, 0], (channels,))
        if config.per_image:
            solve = jax.vmap(
                lambda v, w, n: _summed_censored(v[None], w[None], n, albedo, config),
                in_axes=(0, 0, 0 if config.per_image_normals else None),
            )
            return solve(values, weights, normals)
        return _summed_censored(values, weights, normals, albedo, config)

    # Unused pixels may hold anything (NaN background in an EXR): they must not reach the sums.
    # The double where keeps their cotangents zero too.
    terms, _ = _design_terms(normals)
    values = jnp.where(weights[..., None], values, 0.0)
    weights = weights.astype(images.dtype)
    basis = jnp.stack(terms, axis=-1)  # (M, 9) or (N, M, 9)
    if config.per_image:
        albedo_axis = 0 if config.albedo_layout[0] > 1 else None
        basis_axis = 0 if config.per_image_normals else None
        solve = jax.vmap(
            lambda v, w, b, a: _solve_censored(v[None], w[None], b, a[None], config),
            in_axes=(0, 0, basis_axis, albedo_axis),
        )
        albedo_one = albedo if albedo_axis is not None else albedo[0]
        return solve(values, weights, basis, albedo_one)
    if config.per_image_normals:
        # One joint problem over all pixels of all images: stack them as one image.
        values = values.reshape(1, count * pixels, channels)
        weights = weights.reshape(1, count * pixels)
        basis = basis.reshape(count * pixels, 9)
        if config.albedo_layout[1] > 1 or config.albedo_layout[0] > 1:
            albedo = jnp.broadcast_to(albedo, (count, pixels, albedo.shape[-1])).reshape(1, count * pixels, -1)
    return _solve_censored(values, weights, basis, albedo, config)


#: Pixels per fit above which the constant-albedo linear fit is summed (:func:`_solve_summed`);
#: smaller fits build the design matrix, whose program compiles in 0.4 s less (a command-line
#: fit of a few small images is mostly compilation) and runs in a few ms at that size anyway.
SUMMED_PIXELS = 65536


def _summable(robust: str, nonnegative: bool, method: str, albedo_layout: tuple, pixels: int) -> bool:
    """Whether a fit is the plain linear one with a constant albedo and large enough to be
    solved from sums over the pixels (:func:`_solve_summed`)."""
    return (
        robust == "none"
        and not nonnegative
        and method != "levenberg-marquardt"
        and albedo_layout[:2] == (1, 1)
        and pixels > SUMMED_PIXELS
    )


def _solve_censored(values, weights, basis, albedo, config: _Config) -> FitResult:
    """:func:`_solve`, and with a clip level a second solve without the pixels near it."""
    first = _solve(values, weights, basis, albedo, config)
    if config.clip_level is None:
        return first
    prediction = jnp.broadcast_to(albedo, albedo.shape[:2] + (values.shape[-1],)) * (basis @ first.coeffs)[None]
    return _solve(values, weights * _below_clip(prediction, first.rms, config), basis, albedo, config)


def _below_clip(prediction, rms, config: _Config):
    """1 where every channel's fitted value (N, M, C) is more than 3 RMS residuals below the clip."""
    threshold = config.clip_level - 3.0 * rms  # (C,)
    return jnp.all(prediction < threshold, axis=-1).astype(prediction.dtype)


# --- the solver for one problem ------------------------------------------------------------


def _design_terms(normals):
    """The 9 columns Â_k Y_k(n)/π of the design (pixel value per unit L_k, white albedo).

    normals (..., 3) → a list of 9 (...) arrays and the valid mask (:func:`valid_normals`),
    the kernel folded into the closed forms of eq 3. Background pixels get the basis of +z
    (:func:`invlight.irradiance.safe_unit_normals`: their cotangents stay zero).
    """
    unit, valid = safe_unit_normals(normals)
    terms = basis_order2(unit[..., 0], unit[..., 1], unit[..., 2])
    kernel = clamped_cosine_coefficients(2, per_coefficient=True) / np.pi
    return [float(k) * term for k, term in zip(kernel, terms)], valid


@lru_cache(maxsize=None)
def _monomial_scales() -> tuple:
    """c_k with column k of the design = c_k q_k for the q_k of :func:`_monomials`."""
    from invlight import sh

    normalisation = (sh.Y00, sh.Y1, sh.Y1, sh.Y1, sh.Y2_XY, sh.Y2_XY, sh.Y20, sh.Y2_XY, sh.Y22)
    kernel = clamped_cosine_coefficients(2, per_coefficient=True) / np.pi
    return tuple(float(a * b) for a, b in zip(kernel, normalisation))


def _unit_components(normals, selected):
    """x, y, z of the unit normals on selected pixels and 0 elsewhere, and the selection as 0/1.

    normals (..., 3), selected (...) bool (valid normals only) → 4 arrays (...). The double
    ``where`` keeps the cotangents of unselected pixels zero (no NaN from NaN normals). Written
    per component rather than with :func:`invlight.irradiance.safe_unit_normals`: its (..., 3)
    form, inside the summed solver's loop, doubled the time of a 10⁶-pixel fit.
    """
    x, y, z = (jnp.where(selected, normals[..., i], 0.0) for i in range(3))
    inverse_length = jax.lax.rsqrt(jnp.where(selected, x * x + y * y + z * z, 1.0))
    return x * inverse_length, y * inverse_length, z * inverse_length, selected.astype(x.dtype)


def _monomials(x, y, z, one):
    """The design's columns up to the constant factors of :func:`_monomial_scales`:
    q = (1, y, z, x, xy, yz, 3z² − 1, xz, x² − y²) of the unit normal, with the constants
    written as ``one`` (the selection), so that q = 0 outside it."""
    return [one, y, z, x, x * y, y * z, 3.0 * z * z - one, x * z, x * x - y * y]


def _polynomial_product(a: dict, b: dict) -> dict:
    """The product of polynomials in (x, y, z) written as {exponents: coefficient}."""
    out: dict = {}
    for ea, ca in a.items():
        for eb, cb in b.items():
            e = tuple(i + j for i, j in zip(ea, eb))
            out[e] = out.get(e, 0.0) + ca * cb
    return out


@lru_cache(maxsize=None)
def _moment_map():
    """The monomials m of degree 3 and 4, and T (9, 9, 25) with Σ q_i q_j = Σ_m T_ijm Σ m.

    On unit vectors each product q_i q_j of :func:`_monomials` (a polynomial of degree ≤ 4) is
    a combination of the 25 monomials of degree 3 and 4: multiply its terms of degree d by
    (x² + y² + z²)^((4 − d)/2) or ^((3 − d)/2), which is 1 there. So the Gram matrix needs 25
    sums over the pixels instead of 45 (the polynomials of degree ≤ 4 on the sphere span 25
    dimensions, l ≤ 4). Exact tables, computed once in float64.
    """
    x, y, z, one = {(1, 0, 0): 1.0}, {(0, 1, 0): 1.0}, {(0, 0, 1): 1.0}, {(0, 0, 0): 1.0}

    def combination(*terms):
        out: dict = {}
        for coefficient, polynomial in terms:
            for e, c in polynomial.items():
                out[e] = out.get(e, 0.0) + coefficient * c
        return out

    square = _polynomial_product
    q = [one, y, z, x, square(x, y), square(y, z), combination((3.0, square(z, z)), (-1.0, one)),
         square(x, z), combination((1.0, square(x, x)), (-1.0, square(y, y)))]
    radius_squared = {(2, 0, 0): 1.0, (0, 2, 0): 1.0, (0, 0, 2): 1.0}
    exponents = [
        e for d in (3, 4) for e in sorted((e for e in itertools.product(range(d + 1), repeat=3) if sum(e) == d), reverse=True)
    ]
    index = {e: k for k, e in enumerate(exponents)}
    table = np.zeros((9, 9, len(exponents)))
    for i in range(9):
        for j in range(9):
            for e, c in _polynomial_product(q[i], q[j]).items():
                degree = sum(e)
                term = {e: c}
                for _ in range(((4 if degree % 2 == 0 else 3) - degree) // 2):
                    term = _polynomial_product(term, radius_squared)
                for e2, c2 in term.items():
                    table[i, j, index[e2]] += c2
    return tuple(exponents), table


def _moment_terms(x, y, z):
    """The monomials of :func:`_moment_map` (degree 3 and 4) of per-pixel x, y, z: 25 arrays,
    each one multiplication from a lower one (shared by XLA within the fusing sum)."""
    components = (x, y, z)
    cache: dict = {}

    def monomial(e):
        if e not in cache:
            axis = next(i for i in range(3) if e[i])
            lower = tuple(v - (i == axis) for i, v in enumerate(e))
            cache[e] = components[axis] if sum(lower) == 0 else monomial(lower) * components[axis]
        return cache[e]

    return [monomial(e) for e in _moment_map()[0]]


#: Pixels per block of :func:`_pixel_sums`: each block is summed first, then the block sums.
SUM_BLOCK = 1024


def _variadic_sum(arrays, axis: int):
    zeros = tuple(jnp.zeros((), array.dtype) for array in arrays)
    return list(jax.lax.reduce(tuple(arrays), zeros, lambda a, b: tuple(x + y for x, y in zip(a, b)), (axis,)))


def _block_size(size: int) -> int:
    """The divisor of ``size`` in [SUM_BLOCK/4, 4 SUM_BLOCK] nearest SUM_BLOCK, else SUM_BLOCK."""
    divisors = [d for d in range(SUM_BLOCK // 4, 4 * SUM_BLOCK + 1) if size % d == 0]
    return min(divisors, key=lambda d: abs(math.log(d / SUM_BLOCK))) if divisors else SUM_BLOCK


def _pixel_sums(arrays):
    """The sums over all elements of many arrays of one shape (see :func:`_variadic_pixel_sums`)."""
    return list(_variadic_pixel_sums(tuple(arrays)))


@jax.custom_jvp
def _variadic_pixel_sums(arrays):
    """The sums over all elements of many arrays of one shape, in a single pass over the pixels.

    One variadic ``lax.reduce``: XLA fuses the per-pixel products (Gram matrix, right-hand
    sides, residuals) into one loop instead of writing each of them out (on the CPU, building
    the (M, 9) design and multiplying it costs several times as much, and separate sums each
    read the inputs again). Summing blocks of about SUM_BLOCK pixels first, then the block
    sums, keeps the float32 rounding error near 1e-6 relative (a running sum over 10⁶ pixels
    loses 1e-2). The block divides the size when it can: a separate sum over a remainder
    would be a second user of every per-pixel product, which XLA then writes out in full.
    Returns a tuple of scalars.
    """
    flat = [jnp.ravel(array) for array in arrays]
    size = flat[0].shape[0]
    block = _block_size(size)
    blocks = size // block
    head = blocks * block
    totals = None
    if blocks:
        totals = _variadic_sum(_variadic_sum([a[:head].reshape(blocks, block) for a in flat], 1), 0)
    if head < size:
        tail = _variadic_sum([a[head:] for a in flat], 0)
        totals = tail if totals is None else [x + y for x, y in zip(totals, tail)]
    return tuple(totals)


@_variadic_pixel_sums.defjvp
def _variadic_pixel_sums_jvp(primals, tangents):
    # Sums are linear: the tangents' sums, as plain sums (JAX cannot transpose a variadic
    # reduce whose operands have symbolic-zero tangents, e.g. the selection's, under a loop).
    (arrays,), (dots,) = primals, tangents
    return _variadic_pixel_sums(arrays), tuple(jnp.sum(d) for d in dots)


#: A float32 sum counts exactly up to 2²⁴: above that many pixels the count is taken again.
FLOAT_COUNT_PIXELS = 2**24

#: Pixels per step of :func:`_looped_sums`.
SUM_CHUNK = 65536


def _looped_sums(operands_of, inputs):
    """Σ over pixels of ``operands_of(*rows)`` for flat per-pixel inputs (P, ...), the last of
    them the selection (P,) bool, chunk by chunk in a ``lax.fori_loop`` for large P.

    XLA writes out the per-pixel intermediates that several sums share (unit normals,
    products); over a whole 10⁶-pixel image those are tens of MB of fresh memory on every call,
    and the page faults cost more than the arithmetic. Chunks of SUM_CHUNK pixels keep them
    small and in cache. The last chunk starts early to stay inside the arrays (no padded copy)
    and deselects the pixels the one before it counted.
    """
    pixels = inputs[0].shape[0]
    if pixels <= 2 * SUM_CHUNK:
        return _pixel_sums(operands_of(*inputs))

    def at(index):
        start = jnp.minimum(index * SUM_CHUNK, pixels - SUM_CHUNK)
        rows = [jax.lax.dynamic_slice_in_dim(a, start, SUM_CHUNK, axis=0) for a in inputs]
        rows[-1] = rows[-1] & (start + jnp.arange(SUM_CHUNK) >= index * SUM_CHUNK)
        return _pixel_sums(operands_of(*rows))

    def add(index, totals):  # one vector: one addition per step, not one per sum
        return totals + jnp.stack(at(index))

    # Zeros to start from, not the first chunk: with a constant start XLA hoists the first
    # chunk's slicing out of it and writes out whole-image components.
    first = jax.eval_shape(lambda: at(0))
    totals = jax.lax.fori_loop(0, -(-pixels // SUM_CHUNK), add, jnp.zeros(len(first), first[0].dtype))
    return list(totals)


def _summed_censored(values, selected, normals, albedo, config: _Config) -> FitResult:
    """:func:`_solve_summed`, and with a clip level a second solve without the pixels near it."""
    first = _solve_summed(values, selected, normals, albedo, config)
    if config.clip_level is None:
        return first
    q = _monomials(*_unit_components(normals, valid_normals(normals)))
    weights = first.coeffs * jnp.asarray(_monomial_scales(), first.coeffs.dtype)[:, None]  # (9, C)
    prediction = jnp.stack(
        [albedo[c] * sum(m * weights[k, c] for k, m in enumerate(q)) for c in range(values.shape[-1])], axis=-1
    )
    keep = _below_clip(jnp.broadcast_to(prediction, values.shape), first.rms, config) > 0
    return _solve_summed(values, selected & keep, normals, albedo, config)


def _solve_summed(values, selected, normals, albedo, config: _Config) -> FitResult:
    """The linear fit with a constant albedo, from sums over the pixels (:func:`_pixel_sums`).

    values (N, M, C) (unselected pixels may hold anything, NaN included), selected (N, M)
    bool (valid normals only), normals (M, 3) or (N, M, 3), albedo (C,). The same solution and
    statistics as :func:`_solve` (tests compare them), in two or three passes over the pixels
    (:func:`_looped_sums`): one for the Gram matrix (from 25 moments of the normals, see
    :func:`_moment_map`) and the right-hand sides, and one per refinement step, which also
    gives the residual sum of squares. The sums are over the design's columns up to constant
    factors (:func:`_monomials`), rescaled afterwards.
    """
    dtype = values.dtype
    channels = values.shape[-1]
    eps = jnp.finfo(dtype).eps
    factors = jnp.asarray(_monomial_scales(), dtype)  # design column k = factors[k] q_k
    outer = factors[:, None] * factors[None, :]
    # Flat per-pixel inputs (P = N·M pixels), the normals repeated per image when shared.
    flat_normals = jnp.broadcast_to(normals, selected.shape + (3,)).reshape(-1, 3)
    flat_values = values.reshape(-1, channels)
    flat_selected = jnp.ravel(selected)
    inputs = (flat_normals, flat_values, flat_selected)

    def rows_of(rows_normals, rows_values, rows_selected):
        """The unit normals' components (x, y, z, 1), the monomials q (9 arrays) and the channel
        values (C arrays) of some pixels, all 0 outside the selection."""
        components = _unit_components(rows_normals, rows_selected)
        # The double where keeps cotangents of unused pixels zero (and NaN out of the sums).
        values_of = [jnp.where(rows_selected, rows_values[:, c], 0.0) for c in range(channels)]
        return components, _monomials(*components), values_of

    exponents, moment_table = _moment_map()
    moments = len(exponents)

    def first_operands(*rows):
        (x, y, z, one), q, v = rows_of(*rows)
        return (
            [one]  # the count (exact in float32 up to 2²⁴ pixels; counted again above that)
            + _moment_terms(x, y, z)  # the Gram matrix (see _moment_map)
            + [m * value for value in v for m in q]
            + [jnp.abs(value) for value in v]
        )

    sums = _looped_sums(first_operands, inputs)
    used = sums[0]
    if flat_selected.shape[0] > FLOAT_COUNT_PIXELS:
        used = jnp.sum(flat_selected, dtype=jnp.int32).astype(dtype)
    n = jnp.maximum(used, 1.0)
    shared = jnp.asarray(moment_table, dtype) @ jnp.stack(sums[1 : 1 + moments]) * outer
    rhs_start = 1 + moments
    rhs_q = jnp.stack(sums[rhs_start : rhs_start + 9 * channels]).reshape(channels, 9)
    rhs_raw = rhs_q * factors
    absolute = jnp.stack(sums[rhs_start + 9 * channels :])
    mean_value = rhs_q[:, 0] / n  # q_0 = 1 on the selection
    # Work in units of the data scale s (as _solve): coefficients O(1), ridge scale-free.
    scale = jnp.sum(absolute) / (n * channels)
    scale = jnp.where(scale > jnp.finfo(dtype).tiny / eps, scale, 1.0)
    gram = shared[None] * (albedo**2)[:, None, None]
    ridge = config.ridge * n
    linear_solve, system = _normal_equations(gram, ridge)
    inverse_scale = 1.0 / scale

    def residuals_of(rows, rows_values, coeffs_t):
        """r_c = v_c/s − a_c d·L_c (0 outside the selection) from monomial rows."""
        weights = coeffs_t * factors  # (C, 9): the coefficients of the monomials
        return [
            v * inverse_scale - albedo[c] * sum(m * weights[c, k] for k, m in enumerate(rows))
            for c, v in enumerate(rows_values)
        ]

    def residual_sums(coeffs_t):
        """a_c Σ d r_c (C, 9) and Σ r_c² (C,) for the residuals r = v/s − a d·L."""

        def operands(*rows):
            _, q, v = rows_of(*rows)
            residuals = residuals_of(q, v, coeffs_t)
            return [m * r for r in residuals for m in q] + [r * r for r in residuals]

        parts = _looped_sums(operands, inputs)
        gradient = jnp.stack(parts[: 9 * channels]).reshape(channels, 9) * factors * albedo[:, None]
        return gradient, jnp.stack(parts[9 * channels :])

    def refine(coeffs_t):
        gradient, squares = residual_sums(coeffs_t)
        correction = linear_solve(gradient - ridge * coeffs_t)
        return coeffs_t + correction, gradient, squares, correction

    coeffs_t, gradient, squares, correction = refine(linear_solve(albedo[:, None] * rhs_raw * inverse_scale))
    # The second refinement step only where the first cannot be enough: an ill-conditioned
    # system (one view), where the rounding of the float32 sums is amplified.
    eigenvalues = jnp.linalg.eigvalsh(jax.lax.stop_gradient(system))  # (C, 9); a decision only
    needed = ~jnp.all(eigenvalues[:, -1] / eigenvalues[:, 0] <= REFINE_CONDITION)  # NaN refines too
    coeffs_t, gradient, squares, correction = jax.lax.cond(
        needed, lambda: refine(coeffs_t), lambda: (coeffs_t, gradient, squares, correction)
    )
    # The residual sum of squares at the refined L without another pass over the pixels:
    # Σ (r − a d·δ)² = Σ r² − 2 δ·(a Aᵀ r) + δᵀ G δ.
    squares = (
        squares
        - 2.0 * jnp.sum(correction * gradient, axis=-1)
        + jnp.einsum("ck,ckj,cj->c", correction, gram, correction)
    )
    rms = jnp.sqrt(jnp.maximum(squares, 0.0) / n) * scale
    # The sandwich's scores, over a subsample of large problems, recomputed there from the
    # inputs (had the subsample come from the monomials, XLA would write those out in full).
    def subsample_scores(pick):
        _, rows, picked_values = rows_of(*(pick(a) for a in inputs))
        residuals = residuals_of(rows, picked_values, coeffs_t)
        design = jnp.stack(rows, axis=-1) * factors  # (S, 9)
        return jnp.stack([design.T @ (design * ((albedo[c] * r) ** 2)[:, None]) for c, r in enumerate(residuals)])

    scores = _sandwich_scores_subsampled(subsample_scores, flat_selected, used)
    return _result(
        coeffs_t.T,
        gram=gram,
        hessian=gram + ridge * jnp.eye(9, dtype=dtype),
        scores=scores,
        shared=shared,
        used=used,
        scale=scale,
        rms=rms,
        mean_value=mean_value,
        robust_scale=jnp.full((channels,), jnp.nan, dtype),
        outlier_fraction=jnp.full((channels,), jnp.nan, dtype),
        status=FitStatus.successful,
        iterations=jnp.where(needed, 3, 2),
        robust=config.robust,
        ridge=config.ridge,
    )


def _jacobi_scaled(matrices):
    """(d, D M D) for symmetric matrices M (C, 9, 9), D = diag(d), d = diag(M)^(−1/2): a unit
    diagonal, which keeps a Cholesky factorisation well scaled (the Â_l differ by 4×)."""
    diagonal = jnp.diagonal(matrices, axis1=-2, axis2=-1)
    jacobi = 1.0 / jnp.sqrt(jnp.where(diagonal > 0, diagonal, 1.0))  # (C, 9)
    return jacobi, jacobi[:, :, None] * matrices * jacobi[:, None, :]


def _normal_equations(gram, ridge):
    """A solver of (G + n λ I) x = b per channel for gram (C, 9, 9): (C, 9) → (C, 9), and the
    Jacobi-scaled system it factorises (:func:`_jacobi_scaled`).

    One Cholesky factorisation, reused by every call (the refinement steps). A failed
    factorisation shows as non-finite coefficients, caught by :func:`_result` with the reason.
    """
    jacobi, system = _jacobi_scaled(gram + ridge * jnp.eye(9, dtype=gram.dtype))
    factorisation = _cholesky_factor(system)

    def solve(vector):
        return jacobi * _cholesky_solve(system, jacobi * vector, factorisation)

    return solve, system


def _gram(design, omega):
    """Σ_m ω_m d_m d_mᵀ: (9, 9) for ω (M,), (C, 9, 9) for ω (M, C)."""
    if omega.ndim == 1:
        return design.T @ (design * omega[:, None])
    # One product per channel (an einsum of the three lowers to slow broadcasts on the CPU).
    return jnp.stack([design.T @ (design * omega[:, c : c + 1]) for c in range(omega.shape[-1])])


#: The score outer products of the sandwich covariance are summed over every k-th pixel when a
#: problem has more than this many (k the smallest stride leaving at most this many), and
#: rescaled: the covariance's relative sampling error from that is about 1/√SANDWICH_PIXELS
#: (0.4%), and a 10⁶-pixel fit saves three 9 × 9 weighted Gram matrices over all pixels.
SANDWICH_PIXELS = 65536


def _sandwich_scores(design, weights, squared_scores, used):
    """Σ_p w_p s_pc d_p d_pᵀ per channel (C, 9, 9), over a strided subsample of large problems.

    design (M, 9), weights (N, M), squared_scores (N, M, C). Falls back to all pixels when the
    subsample holds fewer than 1024 used pixels (a small object in a large image).
    """
    pixels = design.shape[0]
    stride = max(1, -(-pixels // SANDWICH_PIXELS))

    def over(step):
        w = weights[:, ::step]
        omega = jnp.sum(w[..., None] * squared_scores[:, ::step], axis=0)
        return _gram(design[::step], omega), jnp.sum(w)

    if stride == 1:
        return over(1)[0]
    return _rescaled(*over(stride), used, lambda: over(1)[0])


def _rescaled(subsample, count, used, everything):
    """A sum over a subsample of ``count`` used pixels scaled to ``used``, or ``everything()``
    when the subsample holds fewer than 1024 used pixels."""
    return jax.lax.cond(
        count >= jnp.minimum(1024.0, used),
        lambda: subsample * (used / jnp.maximum(count, 1.0)),
        everything,
    )


#: Contiguous pixels per run of the subsample of :func:`_sandwich_scores_subsampled`.
SANDWICH_RUN = 16


def _sandwich_scores_subsampled(scores_of, selected, used):
    """:func:`_sandwich_scores` for the summed solver: ``scores_of(pick)`` computes the scores
    of the pixels ``pick`` selects from flat (M, ...) arrays; selected (M,) bool.

    The subsample is every k-th run of SANDWICH_RUN contiguous pixels (a strided subsample
    would read every cache line of the image), about SANDWICH_PIXELS pixels in all.
    """
    pixels = selected.shape[0]
    stride = -(-pixels // SANDWICH_PIXELS)
    if stride == 1:
        return scores_of(lambda a: a)
    runs = pixels // SANDWICH_RUN

    def pick(array):
        trailing = array.shape[1:]
        runs_of = array[: runs * SANDWICH_RUN].reshape((runs, SANDWICH_RUN) + trailing)
        return runs_of[::stride].reshape((-1,) + trailing)

    count = jnp.sum(pick(selected), dtype=jnp.int32).astype(used.dtype)
    return _rescaled(scores_of(pick), count, used, lambda: scores_of(lambda a: a))


def _robust_weights(residuals, sigma, robust):
    """IRLS weights ψ(r)/r of the loss, in (0, 1]."""
    if robust == "none":
        return jnp.ones_like(residuals)
    u = jnp.abs(residuals) / sigma
    if robust == "huber":
        return jnp.minimum(1.0, HUBER_TUNING / jnp.maximum(u, 1e-30))
    t = (u / CAUCHY_TUNING) ** 2
    return 1.0 / (1.0 + t)


def _weighted_median_abs(residuals, weights, used):
    """Median of |r| over the used entries, per channel: residuals (N, M, C), weights (N, M)."""
    channels = residuals.shape[-1]
    flat = jnp.abs(residuals).reshape(-1, channels)
    inside = (weights.reshape(-1) > 0)[:, None]
    ordered = jnp.sort(jnp.where(inside, flat, jnp.inf), axis=0)
    middle = jnp.clip((used - 1) // 2, 0, flat.shape[0] - 1).astype(jnp.int32)
    upper = jnp.clip(used // 2, 0, flat.shape[0] - 1).astype(jnp.int32)
    return 0.5 * (ordered[middle] + ordered[upper])


def _solve(values, weights, design, albedo, config: _Config) -> FitResult:
    """One problem: values (N, M, C), weights (N, M), design (M, 9), albedo (Na, Ma, C or 1)."""
    dtype = values.dtype
    channels = values.shape[-1]
    eps = jnp.finfo(dtype).eps
    used = jnp.sum(weights)
    n = jnp.maximum(used, 1.0)
    # Work in units of the data scale s: coefficients O(1), tolerances and ridge scale-free.
    scale = jnp.sum(weights[..., None] * jnp.abs(values)) / (n * channels)
    scale = jnp.where(scale > jnp.finfo(dtype).tiny / eps, scale, 1.0)
    values = values / scale
    constant_albedo = albedo.shape[0] == 1 and albedo.shape[1] == 1
    albedo = jnp.broadcast_to(albedo, albedo.shape[:2] + (channels,))

    def omega_of(per_pixel):
        """Σ_n over images of weights × per_pixel (broadcast to (N, M, C)) → (M, C)."""
        return jnp.sum(weights[..., None] * per_pixel, axis=0)

    # Normal equations: G_c L_c = b_c.
    shared = _gram(design, jnp.sum(weights, axis=0))  # also gives the coverage below
    if constant_albedo:
        gram = shared[None] * (albedo[0, 0] ** 2)[:, None, None]
    else:
        gram = _gram(design, omega_of(albedo**2))
    ridge = config.ridge * n

    def rhs(residual_values):
        return (design.T @ omega_of(albedo * residual_values)).T  # (C, 9)

    def predict(coeffs):  # coeffs (9, C) → (N, M, C)
        return albedo * (design @ coeffs)[None]

    linear_solve, _ = _normal_equations(gram, ridge)

    coeffs_t = linear_solve(rhs(values))
    for _ in range(REFINEMENT_STEPS):
        coeffs_t = coeffs_t + linear_solve(rhs(values - predict(coeffs_t.T)) - ridge * coeffs_t)
    coeffs = coeffs_t.T  # (9, C)
    iterations = 1 + REFINEMENT_STEPS
    status = FitStatus.successful

    grid_design = jnp.asarray(_grid_design(), dtype)  # (G, 9), a constant
    mean_albedo = jnp.sum(weights[..., None] * albedo, axis=(0, 1)) / n

    sigma = jnp.full((channels,), jnp.nan, dtype)
    if config.robust != "none":
        if config.robust_scale is not None:
            sigma = jnp.full((channels,), config.robust_scale, dtype) / scale
            rounds = 1
        else:
            sigma = MAD_TO_SIGMA * _weighted_median_abs(values - predict(coeffs), weights, used)
            rounds = 2  # the scale of least-squares residuals is inflated by the outliers
        # Noiseless data give σ = 0; a floor keeps the loss defined (1e-4 of the mean value).
        sigma = jnp.maximum(sigma, 1e-4)
        total_steps = jnp.asarray(0)
        for round_index in range(rounds):
            coeffs, robust_status, steps = _reweighted_least_squares(
                coeffs, values, weights, design, albedo, sigma, grid_design, mean_albedo, n, config
            )
            total_steps = total_steps + steps
            if round_index + 1 < rounds:
                sigma = jnp.maximum(
                    MAD_TO_SIGMA * _weighted_median_abs(values - predict(coeffs), weights, used), 1e-4
                )
        status = FitStatus.where(status == FitStatus.successful, robust_status, status)
        iterations = total_steps
    elif config.nonnegative or config.method == "levenberg-marquardt":
        coeffs, lm_status, steps = _levenberg_marquardt(
            coeffs, values, weights, design, albedo, grid_design, mean_albedo, n, config
        )
        status = FitStatus.where(status == FitStatus.successful, lm_status, status)
        iterations = steps

    # Statistics, in the data's units.
    residuals = values - predict(coeffs)
    rms = jnp.sqrt(jnp.sum(weights[..., None] * residuals**2, axis=(0, 1)) / n) * scale
    mean_value = jnp.sum(weights[..., None] * values, axis=(0, 1)) / n * scale
    if config.robust != "none":
        robust_weights = _robust_weights(residuals, sigma[None, None, :], config.robust)
        tuning = HUBER_TUNING if config.robust == "huber" else CAUCHY_TUNING
        outliers = jnp.abs(residuals) > tuning * sigma
        outlier_fraction = jnp.sum(weights[..., None] * outliers, axis=(0, 1)) / n
        robust_scale = sigma * scale
    else:
        robust_weights = 1.0  # no (N, M, C) array of ones over all pixels
        outlier_fraction = jnp.full((channels,), jnp.nan, dtype)
        robust_scale = sigma
    # Sandwich covariance H⁻¹ B H⁻¹ n/(n − 9): H the (IRLS-weighted) Gauss–Newton matrix, B the
    # outer products of the per-pixel scores; consistent under heteroscedastic noise (8-bit
    # quantisation and shot noise grow with brightness), where σ² G⁻¹ is not.
    if config.robust == "none" and constant_albedo:
        hessian = gram
    else:
        hessian = _gram(design, omega_of(albedo**2 * robust_weights))
    hessian = hessian + ridge * jnp.eye(9, dtype=dtype)
    if config.nonnegative:
        hessian = hessian + _penalty_matrix(coeffs, grid_design, mean_albedo, n)
    scores = _sandwich_scores(design, weights, (albedo * robust_weights * residuals) ** 2, used)
    return _result(
        coeffs,
        gram=gram,
        hessian=hessian,
        scores=scores,
        shared=shared,
        used=used,
        scale=scale,
        rms=rms,
        mean_value=mean_value,
        robust_scale=robust_scale,
        outlier_fraction=outlier_fraction,
        status=status,
        iterations=iterations,
        robust=config.robust,
        ridge=config.ridge,
    )


def _result(coeffs, *, gram, hessian, scores, shared, used, scale, rms, mean_value, robust_scale,
            outlier_fraction, status, iterations, robust, ridge) -> FitResult:
    """The :class:`FitResult` from a solution and its sums over the pixels (both solvers').

    coeffs (9, C) in units of the data scale ``scale``; gram (C, 9, 9) the data Gram matrices,
    hessian (C, 9, 9) the Gauss–Newton matrix with its priors, scores (C, 9, 9) the sandwich's
    middle, shared (9, 9) the weights-only Gram of the design, used the number of used pixels.
    """
    dtype = coeffs.dtype
    channels = coeffs.shape[-1]
    eps = jnp.finfo(dtype).eps
    n = jnp.maximum(used, 1.0)
    # Coverage: the normals' SH Gram matrix, normalised so uniform full-sphere coverage is I
    # (the weights-only Gram of the design with the kernel Â_k/π divided out).
    kernel = _kernel_over_pi(dtype)
    coverage = 4.0 * jnp.pi * shared / (kernel[:, None] * kernel[None, :]) / n
    # One batched eigendecomposition for all the small symmetric matrices (one XLA kernel to
    # compile): the data Gram matrices (conditioning), H (its inverse), and the coverage.
    stacked = jnp.concatenate([gram, hessian, coverage[None]], axis=0)
    eigenvalues, eigenvectors = jnp.linalg.eigh(stacked)
    tiny = jnp.finfo(dtype).tiny
    gram_eigenvalues = eigenvalues[:channels]
    condition = jnp.sqrt(gram_eigenvalues[:, -1] / jnp.maximum(gram_eigenvalues[:, 0], tiny))
    hessian_values = eigenvalues[channels : 2 * channels]
    hessian_vectors = eigenvectors[channels : 2 * channels]
    hessian_inverse = jnp.einsum(
        "cij,cj,ckj->cik", hessian_vectors, 1.0 / jnp.maximum(hessian_values, tiny), hessian_vectors
    )
    dof = n / jnp.maximum(n - 9.0, 1.0)
    covariance = hessian_inverse @ scores @ hessian_inverse * dof * scale**2
    covariance = 0.5 * (covariance + jnp.swapaxes(covariance, -1, -2))
    coverage_values, coverage_vectors = eigenvalues[-1], eigenvectors[-1]
    inflation = jnp.sum(coverage_vectors**2 / jnp.maximum(coverage_values, tiny), axis=-1)

    coeffs = coeffs * scale
    grid_design = jnp.asarray(_grid_design(), dtype)  # (G, 9), a constant
    irradiance_grid = grid_design @ coeffs * jnp.pi  # E = π × (pixel value per unit albedo)
    min_irradiance = jnp.min(irradiance_grid, axis=0)
    mean_irradiance = 0.5 * jnp.sqrt(jnp.pi) * coeffs[0]  # the sphere average of E: Â_0 Y00 L00

    # Failures the solvers do not see: too few pixels, a singular system, non-finite output.
    singular = jnp.any(gram_eigenvalues[:, 0] <= gram_eigenvalues[:, -1] * eps * 10.0) & (ridge == 0)
    status = FitStatus.where(singular, FitStatus.degenerate_normals, status)
    status = FitStatus.where(used < 9, FitStatus.too_few_pixels, status)
    finite = jnp.all(jnp.isfinite(coeffs)) & jnp.all(jnp.isfinite(covariance))
    status = FitStatus.where(finite | (used < 9) | singular, status, FitStatus.nonfinite)
    return FitResult(
        coeffs=coeffs,
        result=status,
        iterations=jnp.asarray(iterations, jnp.int32),
        pixels_used=jnp.asarray(used, jnp.int32),
        rms=rms,
        mean_value=mean_value,
        robust_scale=robust_scale,
        outlier_fraction=outlier_fraction,
        covariance=covariance,
        condition_number=condition,
        variance_inflation=inflation,
        coverage_eigenvalues=coverage_values,
        coverage_eigenvectors=coverage_vectors,
        min_irradiance=min_irradiance,
        mean_irradiance=mean_irradiance,
        robust=robust,
    )


def _penalty_matrix(coeffs, grid_design, mean_albedo, n):
    """μ n/G Σ_{g: E(g) < 0} a̅² d_g d_gᵀ per channel: the Hessian of the active penalty terms."""
    active = (grid_design @ (mean_albedo * coeffs) < 0).astype(coeffs.dtype)  # (G, C)
    weight = NONNEGATIVE_WEIGHT * n / grid_design.shape[0]
    return weight * jnp.einsum("gk,gc,gj->ckj", grid_design, active * mean_albedo**2, grid_design)


def _reweighted_least_squares(coeffs, values, weights, design, albedo, sigma, grid_design, mean_albedo, n, config):
    """The robust fit: iteratively reweighted least squares, as an optimistix fixed point.

    y ↦ argmin_L Σ ω(r(y)) r(L)² (+ ridge, + the active non-negativity terms at y), with the
    IRLS weights ω = ψ(r)/r of the loss. For Huber and Cauchy every step lowers the robust
    objective (it minimises a quadratic majoriser), so it converges without a step-size control;
    its fixed points satisfy the M-estimator's equations Σ ψ(r) a d = 0 exactly, and
    optimistix's implicit adjoint differentiates through them. (Levenberg–Marquardt on the
    residuals sign(r)√(2ρ(r)) reaches the same point in float64, but in float32 it did not meet
    its termination test for the Huber loss within 256 steps, and each step costs a Jacobian
    and a QR factorisation over all pixels, against one 9 × 9 solve per channel here.)
    """
    dtype = values.dtype
    ridge = config.ridge * n
    eye = jnp.eye(9, dtype=dtype)

    def step(y, args):
        channel_sigma = sigma  # closed over: see the note at the solve
        residuals = values - albedo * (design @ y)[None]
        omega = weights[..., None] * _robust_weights(residuals, channel_sigma[None, None, :], config.robust)
        full_albedo = jnp.broadcast_to(albedo, values.shape)
        matrix = _gram(design, jnp.sum(omega * full_albedo**2, axis=0)) + ridge * eye
        # The step in residual form, y + H⁻¹(Aᵀ W r − ridge y − penalty gradient): the same fixed
        # point as solving H y = Aᵀ W v, without the cancellation that costs float32 digits.
        gradient = (design.T @ jnp.sum(omega * full_albedo * residuals, axis=0)).T - ridge * y.T
        if config.nonnegative:
            penalty = _penalty_matrix(y, grid_design, mean_albedo, n)
            matrix = matrix + penalty
            gradient = gradient - jnp.einsum("ckj,jc->ck", penalty, y)
        jacobi, system = _jacobi_scaled(matrix)
        return y + (jacobi * _cholesky_solve(system, jacobi * gradient)).T

    import optimistix as optx

    solver = optx.FixedPointIteration(rtol=config.rtol, atol=config.atol)
    solution = optx.fixed_point(
        step, solver, coeffs, args=None, max_steps=config.max_steps, throw=config.throw
    )
    return solution.value, _from_optimistix(solution.result), solution.stats["num_steps"]


def _levenberg_marquardt(coeffs, values, weights, design, albedo, grid_design, mean_albedo, n, config):
    """The penalised (non-negative) fit by Levenberg–Marquardt, one problem per channel.

    The residuals are the pixels' and the hinges min(a̅ E(g)/π, 0) on the grid: piecewise
    linear, so the Gauss–Newton matrix changes when a grid point enters or leaves the active
    set; the damping keeps such a step from overshooting.
    """
    dtype = values.dtype
    sqrt_weights = jnp.sqrt(weights)
    ridge_root = jnp.sqrt(config.ridge * n)
    penalty_root = jnp.sqrt(NONNEGATIVE_WEIGHT * n / grid_design.shape[0])
    import optimistix as optx

    solver = optx.LevenbergMarquardt(rtol=config.rtol, atol=config.atol)

    def residual_function(y, args):
        channel_values, channel_albedo, channel_mean_albedo = args
        prediction = channel_albedo * (design @ y)[None]
        parts = [sqrt_weights * (channel_values - prediction)]
        if config.ridge > 0:
            parts.append(ridge_root * y)
        if config.nonnegative:
            parts.append(penalty_root * jnp.minimum(channel_mean_albedo * (grid_design @ y), 0.0))
        return tuple(parts)

    def one_channel(y0, channel_values, channel_albedo, channel_mean_albedo):
        solution = optx.least_squares(
            residual_function,
            solver,
            y0,
            args=(channel_values, channel_albedo, channel_mean_albedo),
            max_steps=config.max_steps,
            throw=config.throw,
        )
        return solution.value, solution.result, solution.stats["num_steps"]

    values_c = jnp.moveaxis(values, -1, 0)  # (C, N, M)
    albedo_c = jnp.moveaxis(jnp.broadcast_to(albedo, albedo.shape[:2] + (values.shape[-1],)), -1, 0)
    solution, results, steps = jax.vmap(one_channel)(coeffs.T, values_c, albedo_c, mean_albedo)
    return solution.T, _first_failure(results, values.shape[-1]), jnp.max(steps)


def _operator(matrix):
    return lx.MatrixLinearOperator(matrix, lx.positive_semidefinite_tag)


def _cholesky_factor(matrices):
    """lineax Cholesky states of (C, 9, 9) symmetric positive definite matrices."""
    return jax.vmap(lambda matrix: lx.Cholesky().init(_operator(matrix), {}))(matrices)


def _cholesky_solve(matrices, vectors, factorisation=None):
    """Solve M x = b per channel for symmetric positive definite 9 × 9 M: (C, 9, 9), (C, 9).

    lineax's Cholesky solver, which differentiates the solution with respect to M and b; a
    factorisation from :func:`_cholesky_factor` is reused when given.
    """
    def one(matrix, vector, state):
        if state is None:
            return lx.linear_solve(_operator(matrix), vector, lx.Cholesky(), throw=False).value
        return lx.linear_solve(_operator(matrix), vector, lx.Cholesky(), state=state, throw=False).value

    if factorisation is None:
        return jax.vmap(lambda m, v: one(m, v, None))(matrices, vectors)
    return jax.vmap(one)(matrices, vectors, factorisation)


def _from_optimistix(result) -> FitStatus:
    """An ``optimistix.RESULTS`` item as a :class:`FitStatus` (same names, same messages)."""
    import optimistix as optx

    status = FitStatus.where(result == optx.RESULTS.successful, FitStatus.successful, FitStatus.nonlinear_divergence)
    for name in ("nonlinear_max_steps_reached", "nonfinite", "singular", "max_steps_reached", "breakdown", "stagnation"):
        if hasattr(optx.RESULTS, name) and hasattr(FitStatus, name):
            status = FitStatus.where(result == getattr(optx.RESULTS, name), getattr(FitStatus, name), status)
    return status


def _first_failure(results, channels: int) -> FitStatus:
    """Combine per-channel outcomes (a vmapped enumeration item): the first failure wins."""
    def pick(index):
        return _from_optimistix(jax.tree_util.tree_map(lambda leaf: leaf[index], results))

    status = pick(0)
    for c in range(1, channels):
        status = FitStatus.where(status == FitStatus.successful, pick(c), status)
    return status

