"""What a directional-light fit returns: :class:`LightsResult` (plain data) and its report and
JSON entries (functions of the result's numpy copies, so printing compiles nothing)."""

from __future__ import annotations

import equinox as eqx
import jax
import numpy as np

from invlight.errors import InvlightError
from invlight.fit._report import has_signal
from invlight.fit._result import FitStatus, index_fit, status_message
from invlight.fit._vocabulary import FALLBACKS

#: Ambient models of ``model="directional"``: how many radiance SH coefficients per channel.
AMBIENT_TERMS = {"none": 0, "constant": 1, "linear": 4}


class LightsResult(eqx.Module):
    """The outcome of ``fit_lighting(..., model=Directional(K, ambient))``: K distant lights and an ambient.

    Model (radiance): L(ω') = Σ_k I_k δ(ω' − ω_k) + Σ_{lm} A_lm Y_lm(ω'), so a point of albedo a
    and normal n has value a/π (Σ_k I_k max(0, n·ω_k) + Σ_{lm} Â_l A_lm Y_lm(n)): attached
    shadows exact, the ambient (l ≤ 1, so exact too) with ``ambient`` "constant" (A_00) or
    "linear" (l ≤ 1). A pytree; ``per_image=True`` adds one leading axis to every array.

    Attributes
    ----------
    directions : (..., K, 3) float
        Unit light directions ω_k in the frame of the normals (towards the light).
    intensities : (..., K, C) float
        I_k per channel: the irradiance the light gives a surface facing it (with
        ``scale_ambiguous``: times the unknown albedo scale of that channel).
    ambient : (..., A, C) float
        Radiance SH coefficients A_lm of the ambient (A = 0, 1 or 4: rows (0,0), (1,−1), (1,0),
        (1,1)).
    coeffs : (..., 9, C) float
        The 9 × C SH projection of the whole model's radiance: Σ_k I_k Y_lm(ω_k) + A_lm (what
        every SH reader of a coefficient file uses). Its order-2 irradiance differs from the
        model's exact one by the clamped cosine's l > 2 part.
    direction_errors : (..., K) float
        Standard error of each direction in degrees: √(var α + var β) of the two tangent-plane
        angles (the RMS angular error to first order), from the Gauss–Newton covariance.
    intensity_errors : (..., K, C) float
        Standard errors of the intensities.
    ambient_errors : (..., A, C) float
    success : (...) bool
        Converged (for a robust loss: possibly through a fallback, see ``fallback``).
    result : FitStatus
        The outcome of the solve whose value is returned.
    iterations : (...) int
        Levenberg–Marquardt steps of the returned solve.
    pixels_used : (...) int
    rms, mean_value, robust_scale : (..., C) float
        RMS residual, mean used value (pixel units), the robust loss's σ (NaN without one).
    fallback : (...) int
        Index into :data:`FALLBACKS`: 0 the requested loss converged; 1 a Cauchy fit did not and
        Huber's is returned; 2 the robust fits did not and the least-squares fit is returned.
    robust, ambient_model : str (static)
    scale_ambiguous : bool (static)
        The albedo was known only up to a per-channel scale: intensities and ambient are times it
        (directions are not affected).
    shadow_iterations : (...) int or None
        With cast shadows (``visibility=``, :mod:`invlight.fit._visibility`): the re-solves with
        the visibility re-cast at the current directions; None without cast shadows.
    shadow_changes : (...) int or None
        Used pixels × lights whose visibility at the returned directions differs from the
        visibility the returned solve held fixed: 0 when the loop converged (the lights are the
        fit under their own shadows).
    erode : int (static)
        Pixels within this distance of the silhouette were left out (``erode`` of the fit; 0:
        none).
    """

    directions: jax.Array
    intensities: jax.Array
    ambient: jax.Array
    coeffs: jax.Array
    direction_errors: jax.Array
    intensity_errors: jax.Array
    ambient_errors: jax.Array
    success: jax.Array
    result: FitStatus
    iterations: jax.Array
    pixels_used: jax.Array
    rms: jax.Array
    mean_value: jax.Array
    robust_scale: jax.Array
    fallback: jax.Array
    robust: str = eqx.field(static=True, default="none")
    ambient_model: str = eqx.field(static=True, default="constant")
    scale_ambiguous: bool = eqx.field(static=True, default=False)
    shadow_iterations: jax.Array | None = None
    shadow_changes: jax.Array | None = None
    erode: int = eqx.field(static=True, default=0)

    @property
    def message(self):
        """Why the solver stopped ("" when it succeeded): str, or a list of one str per fit when
        batched."""
        return status_message(self.result, self.batch_shape)

    @property
    def batch_shape(self) -> tuple[int, ...]:
        return tuple(self.coeffs.shape[:-2])

    @property
    def has_signal(self):
        """Whether the used pixels hold a signal (some channel's mean value above 0), as
        :attr:`FitResult.has_signal`: bool, or (N,) bool when batched."""
        value = has_signal(self)
        return bool(value) if value.ndim == 0 else value

    def __getitem__(self, index) -> "LightsResult":
        """The ``index``-th fit of a batched (``per_image=True``) result (numpy arrays)."""
        if not self.batch_shape:
            raise InvlightError("this result holds a single fit; it cannot be indexed")
        return index_fit(self, index)

    def lights(self) -> list[dict]:
        """The coefficient file's ``"lights"`` entry of a single fit (:func:`lights_entry`)."""
        return lights_entry(self)

    def statistics(self) -> dict:
        """The fit statistics as JSON-ready values (the coefficient file's ``"fit"``)."""
        return lights_statistics(self)

    def verdict(self) -> str:
        return lights_verdict(self)

    def summary(self) -> str:
        return format_lights(self)

    def __str__(self) -> str:
        return format_lights(self)


def _single(result: LightsResult) -> LightsResult:
    if result.batch_shape:
        raise InvlightError("a report describes one fit: index a batched result first (result[i])")
    return jax.tree_util.tree_map(np.asarray, result)


def lights_entry(result: LightsResult) -> list[dict]:
    """``[{"direction", "intensity", "direction_error_degrees", "intensity_error"}, ...]`` plus one
    ``{"ambient": A_lm rows, "ambient_error"}`` item: JSON-ready, in the frame of the normals."""
    single = _single(result)
    entries = [
        {
            "type": "directional",
            "direction": single.directions[k].tolist(),
            "intensity": single.intensities[k].tolist(),
            "direction_error_degrees": float(single.direction_errors[k]),
            "intensity_error": single.intensity_errors[k].tolist(),
        }
        for k in range(single.directions.shape[0])
    ]
    if single.ambient.shape[0]:
        entries.append({
            "type": "ambient",
            "model": result.ambient_model,
            "coefficients": single.ambient.tolist(),
            "coefficient_errors": single.ambient_errors.tolist(),
        })
    return entries


def lights_statistics(result: LightsResult) -> dict:
    single = _single(result)
    return {
        "model": "directional",
        "success": bool(single.success),
        "message": FitStatus[result.result] if bool(single.success) is False else "",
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
        "verdict": lights_verdict(result),
    }


def lights_verdict(result: LightsResult) -> str:
    single = _single(result)
    if not bool(single.success):
        return f"failed: {FitStatus[result.result]}"
    if not bool(has_signal(single)):
        return (f"no signal: the {int(single.pixels_used)} used pixels average 0 or less in every channel "
                "(all-black images? check the exposure and the files); the lights say nothing")
    relative = float(np.mean(single.rms) / max(float(np.mean(np.abs(single.mean_value))), 1e-30))
    parts = [f"{'good' if relative < 0.1 else 'poor'} fit: RMS residual {100 * relative:.2g}% of mean"]
    fallback = FALLBACKS[int(single.fallback)]
    if fallback != "none":
        parts.append(f"the {result.robust} fit did not converge: the {fallback} fit is returned")
    if result.scale_ambiguous:
        parts.append("albedo unknown: intensities and ambient are albedo × lighting (directions are not)")
    if single.shadow_changes is not None and int(single.shadow_changes):
        parts.append(f"cast shadows not converged: {int(single.shadow_changes)} pixel visibilities still changed "
                     f"after {int(single.shadow_iterations)} re-solves")
    return "; ".join(parts)


def format_lights(result: LightsResult, *, title: str | None = None) -> str:
    """A table of the lights (direction, angles, intensity ± standard errors) and the verdict."""
    single = _single(result)
    lines = [title or f"directional lights (frame of the normals), {int(single.pixels_used)} pixels"]
    for k in range(single.directions.shape[0]):
        x, y, z = single.directions[k]
        polar = np.degrees(np.arccos(np.clip(z, -1.0, 1.0)))
        azimuth = np.degrees(np.arctan2(y, x))
        intensity = ", ".join(
            f"{i:.5g} ± {e:.2g}" for i, e in zip(single.intensities[k], single.intensity_errors[k])
        )
        lines.append(
            f"light {k}: direction ({x:+.4f}, {y:+.4f}, {z:+.4f}) ± {single.direction_errors[k]:.2g}°"
            f" (polar {polar:.2f}°, azimuth {azimuth:.2f}°), intensity {intensity}"
        )
    for row, name in zip(single.ambient, ("A00", "A1-1", "A10", "A11")):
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
    lines.append(lights_verdict(result))
    return "\n".join(lines)
