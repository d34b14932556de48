"""Reports of a fit: the coefficient table, the verdict, the weak coefficients, the statistics.

Everything here reads a :class:`~invlight.fit.FitResult` through numpy (host-side copies of
its arrays, no JAX operation), so a printout never compiles a kernel. The functions take a
result and do not import its class: :mod:`invlight.fit._result` delegates ``str(result)``,
``summary()``, ``verdict()``, ``weak_coefficients()`` and ``statistics()`` to them.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from invlight.errors import InvlightError
from invlight.fit._vocabulary import FALLBACKS, WEAK_GAIN_ERROR, WEAK_VARIANCE_INFLATION, coefficient_names


@dataclasses.dataclass(frozen=True)
class Hints:
    """How the verdict names the remedies it suggests: in the vocabulary of whoever fitted.

    The default is Python's, the arguments of :func:`invlight.fit.fit_lighting`; the command
    line passes its own options (``--robust huber``, ``--nonnegative``, ``--shadows``).

    Attributes
    ----------
    robust : str
        A robust loss, for a poor least-squares fit (outliers: highlights, shadows).
    nonnegative : str
        The prior keeping the irradiance >= 0, for a fit negative in some directions.
    shadows : str or None
        How to model the mesh's cast shadows, when the fit could (images of a mesh through
        its cameras, fitted without them); None: not possible, not suggested.
    """

    robust: str = "loss=Huber() or loss=Cauchy()"
    nonnegative: str = "priors=(NonNegative(),)"
    shadows: str | None = None


#: The verdict's remedies in Python (:func:`invlight.fit.fit_lighting`'s arguments).
PYTHON_HINTS = Hints()


def one_fit(result):
    """``result`` when it holds a single fit; an error naming the way out when it is batched."""
    if result.batch_shape:
        raise InvlightError(
            f"this result holds {result.batch_shape} fits; pick one with result[i] "
            "(or use summary(), which lists them all)"
        )
    return result


def _host(array, dtype=np.float64) -> np.ndarray:
    return np.asarray(array, dtype=dtype)


def names_of(result) -> tuple[str, ...]:
    """The names of a result's coefficients: 9 (order-2 light) or (L + 1)² (``model=SH(L)``)."""
    return coefficient_names(math.isqrt(np.shape(result.coeffs)[-2]) - 1)


def weak_coefficients(result) -> list[tuple[str, str]]:
    """(name, explanation) for each weakly determined coefficient of a single fit."""
    single = one_fit(result)
    inflation = _host(single.variance_inflation)
    vectors = _host(single.coverage_eigenvectors)
    values = _host(single.coverage_eigenvalues)
    names = names_of(single)
    out = []
    for k in np.flatnonzero(inflation > WEAK_VARIANCE_INFLATION):
        # The weak combination that involves this coefficient most.
        share = vectors[k, :] ** 2 / np.maximum(values, 1e-30)
        j = int(np.argmax(share))
        combination = " ".join(
            f"{'+' if vectors[i, j] >= 0 else '−'}{abs(vectors[i, j]):.2f} {names[i]}"
            for i in np.argsort(-np.abs(vectors[:, j]))
            if abs(vectors[i, j]) > 0.2
        ).lstrip("+")
        out.append(
            (
                names[k],
                f"{names[k]}: standard error {math.sqrt(inflation[k]):.1f}× that of "
                f"full-sphere coverage; the normals barely constrain {combination} "
                f"(coverage eigenvalue {values[j]:.3g} of 1)",
            )
        )
    return out


def weak_list(weak: list[str], names: tuple[str, ...]) -> str:
    """The weak coefficients' names for the verdict: all of them when there are few (≤ 9), else
    per band, so that an order-10 fit's 80 weak names do not fill a line ("band 3: L3-3, L30;
    band 5: 9 of 11; bands 6–10: all 85").

    ``weak`` holds names out of ``names``, the fit's coefficient names in the order of
    docs/conventions.md (index k = l(l + 1) + m).
    """
    if len(weak) <= 9:
        return ", ".join(weak)
    bands: dict[int, list[str]] = {}
    for name in weak:
        bands.setdefault(math.isqrt(names.index(name)), []).append(name)
    parts, runs = [], []
    for band, members in sorted(bands.items()):
        if len(members) == 2 * band + 1:
            # Runs of consecutive complete bands read as one "bands a–b: all n".
            if runs and runs[-1][-1] == band - 1:
                runs[-1].append(band)
            else:
                runs.append([band])
        elif len(members) <= 3:
            parts.append(f"band {band}: {', '.join(members)}")
        else:
            parts.append(f"band {band}: {len(members)} of {2 * band + 1}")
    for run in runs:
        label = f"band {run[0]}" if len(run) == 1 else f"bands {run[0]}–{run[-1]}"
        parts.append(f"{label}: all {sum(2 * band + 1 for band in run)}")
    return "; ".join(parts)


def has_signal(result) -> np.ndarray:
    """Whether the used pixels hold a signal: some channel's mean value is above 0, per fit.

    Lit Lambertian pixels are never negative, so images whose used pixels average 0 or less in
    every channel (all black: a wrong exposure, an empty render, the wrong file) say nothing
    about the lighting, however well 0 coefficients "fit" them.

    Returns
    -------
    (...) bool
        One value per fit (batch shape).
    """
    return np.any(_host(result.mean_value) > 0, axis=-1)


def has_lights(result) -> bool:
    """Whether the result is of a model with lights (directions, intensities, an ambient)."""
    return getattr(result.model, "name", "sh") == "directional"


def _shadows_note(hints: Hints) -> list[str]:
    """The note of a poor fit that could model the mesh's cast shadows (none otherwise)."""
    return [] if hints.shadows is None else [f"cast shadows of the mesh? {hints.shadows} models them"]


def verdict(result, hints: Hints = PYTHON_HINTS) -> str:
    """One sentence: whether the fit succeeded, how well it explains the data, what is weak.

    The residual and the coverage are two halves of one sentence ("good fit: ..., and all 27
    coefficients determined" or "the model explains the pixels ..., but k of 9 coefficients
    per channel are weakly determined (...)"), so that a small residual on a single view never
    reads as a verdict on the whole lighting. Remedies (a robust loss, the non-negative prior,
    cast shadows) are named in the vocabulary of ``hints`` (:class:`Hints`; default Python's).
    """
    if has_lights(result):
        return lights_verdict(result, hints)
    single = one_fit(result)
    if not bool(np.asarray(single.success)):
        return f"fit failed: {single.message}"
    if not bool(has_signal(single)):
        return (f"no signal: the {int(single.pixels_used)} used pixels average 0 or less in every channel "
                "(all-black images? check the exposure and the files); the coefficients say "
                "nothing about the lighting")
    rms = _host(single.rms)
    mean = _host(single.mean_value)
    relative = float(np.max(rms / np.maximum(np.abs(mean), 1e-30)))
    size, channels = single.coeffs.shape[-2:]
    weak = [name for name, _ in weak_coefficients(single)]
    good = relative < 0.05
    fallback_note = None
    residual = f"RMS residual {100 * relative:.2g}% of mean"
    if single.robust != "none":
        outliers = float(np.max(np.asarray(single.outlier_fraction)))
        residual += f", {100 * outliers:.3g}% of pixels down-weighted ({single.robust}"
        if single.robust_tuning is not None:
            residual += (f" at {float(np.max(np.asarray(single.robust_tuning))):.3g} σ; tail beyond 2.5 σ "
                         f"{100 * float(np.max(np.asarray(single.tail_excess))):.2g}% above a Gaussian's")
        residual += ")"
        fallback = FALLBACKS[int(np.asarray(single.fallback))]
        if fallback != "none":
            fallback_note = f"the {single.robust} fit did not converge within max_steps: the {fallback} fit is returned"
    elif not good:
        residual += f"; outliers or shadows? try {hints.robust}"
    coverage = (f"{len(weak)} of {size} coefficients per channel are weakly determined ({weak_list(weak, names_of(single))}): "
                "the normals cover only part of the sphere (e.g. one view sees a hemisphere), so "
                "the lighting is known only where they point")
    if not weak:
        sentence = f"{'good' if good else 'poor'} fit: {residual}, and all {size * channels} coefficients determined"
    elif good:
        sentence = f"the model explains the pixels ({residual}), but {coverage}"
    else:
        sentence = f"poor fit ({residual}), and {coverage}"
    notes = [] if fallback_note is None else [fallback_note]
    if not good:
        notes.extend(_shadows_note(hints))
    low = float(np.min(np.asarray(single.min_irradiance) / np.maximum(np.asarray(single.mean_irradiance), 1e-30)))
    if low < -0.05:
        notes.append(
            f"recovered irradiance negative in some directions (min {100 * low:.2g}% of mean; "
            f"{hints.nonnegative} adds a prior)"
        )
    if single.scale_ambiguous:
        notes.append("albedo unknown: coefficients are albedo × lighting")
    notes.extend(exposure_notes(single))
    return "; ".join([sentence, *notes])


def exposure_notes(result) -> list[str]:
    """The verdict's notes on the gains of an ``exposure="per-image"`` fit (none otherwise):
    the scale convention, unobservable gains (images not linked to the first by shared
    normals) and weakly determined ones (standard error above :data:`WEAK_GAIN_ERROR`)."""
    if result.exposure is None:
        return []
    gains = _host(result.exposure)
    errors = _host(result.exposure_errors)
    linked = np.asarray(result.exposure_linked, bool)
    notes = [f"exposure per image: {len(gains)} gains relative to image 0's (coefficients at its exposure)"]
    unlinked = [str(i) for i in np.flatnonzero(~linked)]
    if unlinked:
        notes.append(
            f"the gain{'s' if len(unlinked) > 1 else ''} of image{'s' if len(unlinked) > 1 else ''} "
            f"{', '.join(unlinked)} {'are' if len(unlinked) > 1 else 'is'} unobservable: no normal direction "
            "is seen both there and in image 0 (or in an image linked to it), so the value rests on the "
            "9-term model's extrapolation; add views that overlap")
    relative = errors / np.maximum(np.abs(gains), 1e-300)
    weak = [str(i) for i in np.flatnonzero(linked & ~(relative <= WEAK_GAIN_ERROR))]
    if weak:
        notes.append(f"gains of images {', '.join(weak)} weakly determined (standard error above "
                     f"{100 * WEAK_GAIN_ERROR:.0f}% of the gain)")
    return notes


def exposure_entry(result, names=None) -> dict:
    """The coefficient file's ``"per_image_exposure"`` entry of a single ``exposure="per-image"`` fit.

    Parameters
    ----------
    result : FitResult
    names : sequence of str, optional
        The images' names, in the fit's order (default "0", "1", ...).

    Returns
    -------
    dict
        ``{"reference": names[0], "images": names, "gains": (N,), "standard_errors": (N,),
        "linked": (N,) bool}`` as plain lists (docs/conventions.md, "Coefficient files").
    """
    single = one_fit(result)
    if single.exposure is None:
        raise InvlightError("this fit has no exposure per image (fit with exposure='per-image')")
    gains = _host(single.exposure).tolist()
    names = [str(i) for i in range(len(gains))] if names is None else [str(name) for name in names]
    if len(names) != len(gains):
        raise InvlightError(f"names: expected {len(gains)} image names (one per gain); got {len(names)}")
    return {
        "reference": names[0],
        "images": names,
        "gains": gains,
        "standard_errors": _host(single.exposure_errors).tolist(),
        "linked": np.asarray(single.exposure_linked, bool).tolist(),
    }


def statistics(result, hints: Hints = PYTHON_HINTS) -> dict:
    """The fit statistics as plain JSON-ready Python values (for coefficient files); the
    verdict's remedies in the vocabulary of ``hints``."""
    if has_lights(result):
        return lights_statistics(result, hints)

    def plain(array):
        return _host(array).tolist()

    success = np.asarray(result.success)
    names = names_of(result)
    out = {
        "success": success.tolist() if result.batch_shape else bool(success),
        "message": result.message,
        "robust": result.robust,
        "scale_ambiguous": result.scale_ambiguous,
        "iterations": np.asarray(result.iterations).tolist(),
        "pixels_used": np.asarray(result.pixels_used).tolist(),
        "rms": plain(result.rms),
        "mean_value": plain(result.mean_value),
        "standard_errors": plain(result.standard_errors),
        "condition_number": plain(result.condition_number),
        "variance_inflation": plain(result.variance_inflation),
        "weakly_determined": [
            [names[k] for k in np.flatnonzero(row)]
            for row in (np.asarray(result.variance_inflation) > WEAK_VARIANCE_INFLATION).reshape(-1, len(names))
        ],
        "min_irradiance": plain(result.min_irradiance),
        "mean_irradiance": plain(result.mean_irradiance),
    }
    if len(names) > 9:
        out["light_order"] = math.isqrt(len(names)) - 1
    if result.robust != "none":
        out["fallback"] = [FALLBACKS[int(code)] for code in np.ravel(result.fallback)]
        if not result.batch_shape:
            out["fallback"] = out["fallback"][0]
        out["robust_scale"] = plain(result.robust_scale)
        out["outlier_fraction"] = plain(result.outlier_fraction)
        if result.robust_tuning is not None:
            out["robust_tuning"] = plain(result.robust_tuning)
            out["tail_excess"] = plain(result.tail_excess)
    if result.exposure is not None:
        out["exposure_gains"] = plain(result.exposure)
        out["exposure_standard_errors"] = plain(result.exposure_errors)
    if not result.batch_shape:
        out["weakly_determined"] = out["weakly_determined"][0]
        out["verdict"] = verdict(result, hints)
    return out


def coefficient_table(result) -> list[str]:
    """The lines of a single fit's coefficient table: a header, then per coefficient its value
    ± standard error in each channel, weakly determined ones marked "(weak)"."""
    single = one_fit(result)
    coeffs = _host(single.coeffs)
    errors = _host(single.standard_errors)
    channels = coeffs.shape[-1]
    labels = "RGB" if channels == 3 else [str(c) for c in range(channels)]
    weak = set(np.flatnonzero(np.asarray(single.variance_inflation) > WEAK_VARIANCE_INFLATION))
    # Fixed point (aligned decimals) unless the magnitudes call for exponents.
    largest = float(np.max(np.abs(coeffs), initial=0.0)) if np.all(np.isfinite(coeffs)) else 0.0
    style = "+.5f" if 1e-2 <= largest < 1e5 else "+.4e"
    lines = ["L_lm  " + "".join(f"{labels[c] + ' ± standard error':>22}" for c in range(channels))]
    for k, name in enumerate(names_of(single)):
        cells = "".join(f"{f'{coeffs[k, c]:{style}} ± {errors[k, c]:.1e}':>22}" for c in range(channels))
        lines.append(f"{name:<6}{cells}{'  (weak)' if k in weak else ''}".rstrip())
    return lines


def format_report(result, *, title: str | None = None, image_names=None, hints: Hints = PYTHON_HINTS) -> str:
    """A human-readable report of a fit: coefficients ± standard errors, statistics, verdict.

    Parameters
    ----------
    result : FitResult
        A single fit, or a batched (``per_image=True``) one: then one report per fit, each
        headed "fit i:".
    image_names : sequence of str, keyword-only, optional
        Names of the images of an ``exposure="per-image"`` fit, for its line of gains.
    title : str, keyword-only, optional
        A first line (e.g. what was fitted, in which frame).
    hints : Hints, keyword-only, optional
        The vocabulary of the verdict's remedies (default Python's; the command line its options).

    Returns
    -------
    str
        Lines: the title, the coefficient table (:func:`coefficient_table`), pixels used,
        iterations, RMS residual and condition number, with ``exposure="per-image"`` the gains
        ± standard errors, then the verdict (:func:`verdict`).
    """
    if has_lights(result) and not result.batch_shape:
        return format_lights(result, title=title, hints=hints)
    if result.batch_shape:
        count = int(np.prod(result.batch_shape))
        reports = (format_report(result[np.unravel_index(i, result.batch_shape)], hints=hints) for i in range(count))
        body = "\n\n".join(f"fit {i}:\n{report}" for i, report in enumerate(reports))
        return body if title is None else f"{title}\n{body}"
    lines = [] if title is None else [title]
    lines += coefficient_table(result)
    lines.append(
        f"pixels used {int(result.pixels_used)}, iterations {int(result.iterations)}, "
        f"RMS residual {', '.join(f'{v:.4g}' for v in np.asarray(result.rms))}, "
        f"condition number {float(np.max(np.asarray(result.condition_number))):.3g}"
    )
    if result.exposure is not None:
        gains, errors = _host(result.exposure), _host(result.exposure_errors)
        names = [str(i) for i in range(len(gains))] if image_names is None else list(image_names)
        cells = [f"{names[0]} 1 (reference)"] + [
            f"{names[i]} {gains[i]:.5g} ± {errors[i]:.2g}" for i in range(1, len(gains))]
        lines.append("exposure gains: " + ", ".join(cells))
    lines.append(verdict(result, hints))
    return "\n".join(lines)


# --- models with lights (Directional): the lights' table, statistics and verdict ----------

def _single(result):
    if result.batch_shape:
        raise InvlightError("a report describes one fit: index a batched result first (result[i])")
    return result


def lights_entry(result) -> list[dict]:
    """``[{"type": "directional", "direction", "intensity", "direction_error_degrees",
    "intensity_error"}, ..., {"type": "ambient", "model", "coefficients", "coefficient_errors"}]``:
    JSON-ready, in the frame of the normals (the model's own file entry); [] for the SH model."""
    if not has_lights(result):
        return []
    single = _single(result)
    to_host = lambda tree: {key: _host(value) for key, value in tree.items()}  # noqa: E731
    return result.model.entry(to_host(single.params), to_host(single.param_errors))["lights"]


def lights_statistics(result, hints: Hints = PYTHON_HINTS) -> dict:
    single = _single(result)
    return {
        "model": result.model.name,
        "success": bool(single.success),
        "message": single.message if bool(single.success) is False else "",
        "iterations": int(single.iterations),
        "pixels_used": int(single.pixels_used),
        "rms_residual": single.rms.tolist(),
        "mean_value": single.mean_value.tolist(),
        "robust": result.robust,
        "robust_scale": [None if not np.isfinite(v) else float(v) for v in single.robust_scale],
        "fallback": FALLBACKS[int(single.fallback)],
        "scale_ambiguous": result.scale_ambiguous,
        **({} if single.shadow_iterations is None else {"cast_shadows": {
            "iterations": int(single.shadow_iterations), "converged": int(single.shadow_changes) == 0,
            "changed_pixels": int(single.shadow_changes)}}),
        "erode": result.erode,
        "verdict": lights_verdict(result, hints),
    }


def lights_verdict(result, hints: Hints = PYTHON_HINTS) -> str:
    """The verdict of a model with lights; a poor fit names its remedies in ``hints``' vocabulary."""
    single = _single(result)
    if not bool(single.success):
        return f"failed: {single.message}"
    if not bool(has_signal(single)):
        return (f"no signal: the {int(single.pixels_used)} used pixels average 0 or less in every channel "
                "(all-black images? check the exposure and the files); the lights say nothing")
    relative = float(np.mean(single.rms) / max(float(np.mean(np.abs(single.mean_value))), 1e-30))
    good = relative < 0.1
    parts = [f"{'good' if good else 'poor'} fit: RMS residual {100 * relative:.2g}% of mean"]
    if not good and result.robust == "none":
        parts.append(f"outliers or shadows? try {hints.robust}")
    if not good and single.shadow_iterations is None:
        parts.extend(_shadows_note(hints))
    fallback = FALLBACKS[int(single.fallback)]
    if fallback != "none":
        parts.append(f"the {result.robust} fit did not converge: the {fallback} fit is returned")
    if result.scale_ambiguous:
        parts.append("albedo unknown: intensities and ambient are albedo × lighting (directions are not)")
    if single.shadow_changes is not None and int(single.shadow_changes):
        parts.append(f"cast shadows not converged: {int(single.shadow_changes)} pixel visibilities still changed "
                     f"after {int(single.shadow_iterations)} re-solves")
    return "; ".join(parts)


def format_lights(result, *, title: str | None = None, hints: Hints = PYTHON_HINTS) -> str:
    """A table of the lights (direction, angles, intensity ± standard errors) and the verdict."""
    single = _single(result)
    params, errors = ({key: _host(value) for key, value in tree.items()} for tree in (single.params, single.param_errors))
    lines = [title or f"directional lights (frame of the normals), {int(single.pixels_used)} pixels"]
    for k in range(params["directions"].shape[0]):
        x, y, z = params["directions"][k]
        polar = np.degrees(np.arccos(np.clip(z, -1.0, 1.0)))
        azimuth = np.degrees(np.arctan2(y, x))
        intensity = ", ".join(
            f"{i:.5g} ± {e:.2g}" for i, e in zip(params["intensities"][k], errors["intensities"][k])
        )
        lines.append(
            f"light {k}: direction ({x:+.4f}, {y:+.4f}, {z:+.4f}) ± {errors['directions'][k]:.2g}°"
            f" (polar {polar:.2f}°, azimuth {azimuth:.2f}°), intensity {intensity}"
        )
    for row, name in zip(params["ambient"], ("A00", "A1-1", "A10", "A11")):
        lines.append(f"ambient {name}: " + ", ".join(f"{v:+.5g}" for v in row))
    lines.append(
        f"pixels used {int(single.pixels_used)}"
        + (f" (those within {result.erode} px of the silhouette left out)" if result.erode else "")
        + f", iterations {int(single.iterations)}, RMS residual "
        + ", ".join(f"{v:.4g}" for v in single.rms)
    )
    if single.shadow_iterations is not None:
        lines.append(f"cast shadows: {int(single.shadow_iterations)} re-solves with the visibility re-cast, "
                     + ("converged (the shadowed pixels no longer change)" if int(single.shadow_changes) == 0
                        else f"not converged ({int(single.shadow_changes)} pixel visibilities still changed)"))
    lines.append(lights_verdict(result, hints))
    return "\n".join(lines)
