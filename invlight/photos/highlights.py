"""The specular-highlight cue of :func:`invlight.photos.estimate_albedo` (one directional light
per photo, a known view): an albedo-free correction of the Lambertian light directions.

Why: the Lambertian lights of several photos of one view are off by a common linear map of the
light vectors (the albedo's smooth factor g(n) moves every light alike), and a dielectric's
highlight is the light's colour and peaks where the normal is the half-vector, whatever the
paint. :func:`highlight_directions` finds each photo's highlight direction (a filtered residual, a
gate around the Lambertian light, a mode in mirror-direction space), :func:`common_map` fits one
3 × 3 map of the light vectors to them (a rotation first, then the linear map, Cauchy loss),
:func:`map_uncertainty` says whether the map moves the lights by more than its own noise, and
:func:`lights_misfit` judges candidate lights by the highlights (the choice of the number of
regions).

Assumes dielectric surfaces (a white highlight), the light's colour the same in the highlight as
in the diffuse part, an orthographic view along the given v, one light per image. Pure numpy and
SciPy (``ndimage``, ``optimize.least_squares``): no gradients, as the alternation. The steps, the
reason for each and the measurements: docs/design/photos.md ("The specular-highlight cue").
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from invlight.lights import Directional, ambient_columns, attached_cosines, numpy64
from invlight.photos._settings import HighlightSettings

# Every tunable of the cue is a field of HighlightSettings (invlight.photos._settings), passed
# down from AlbedoSettings.highlight; the default of each function's ``settings`` is its defaults.
DEFAULTS = HighlightSettings()

VIEW = np.array([0.0, 0.0, 1.0])


@dataclasses.dataclass(frozen=True)
class Highlights:
    """The highlight cue of ``albedo="estimate"`` (``AlbedoResult.highlights``).

    Attributes
    ----------
    used : bool
        The lights were corrected by the common map (enough photos had a highlight).
    found : (N,) bool
        Photos with a highlight (the others were rejected and did not enter the map).
    directions : (N, 3) float
        Each photo's highlight direction (the mirror direction of its peak), NaN where none.
    transform : (3, 3) float
        The common map A of the light vectors as fitted (also when not applied for lack of
        significance); the identity when none was fitted.
    spread : float
        Median angle (degrees) between the found highlights and the lights returned (corrected or
        kept).
    message : str
        Why the cue was not used ("" when it was).
    shift : float
        Mean angle (degrees) by which the fitted map moves the lights (NaN when none was fitted).
    uncertainty : float
        Its uncertainty (degrees, the linearised standard error of :func:`map_uncertainty`); the map
        is applied only when
        ``shift`` exceeds :attr:`HighlightSettings.significance` × ``uncertainty``.
    """

    used: bool
    found: np.ndarray
    directions: np.ndarray
    transform: np.ndarray
    spread: float
    message: str = ""
    shift: float = float("nan")
    uncertainty: float = float("nan")

    @property
    def count(self) -> int:
        return int(np.sum(self.found))


#: ``Highlights.message`` when the cue would apply but no view direction was given.
NO_VIEW = "no view direction given (AlbedoSettings view, --albedo-view x,y,z)"


def cue_status(model: str, light_count: int, highlights: str, view, count: int):
    """Whether ``albedo="estimate"`` runs the highlight cue: (run, skipped).

    The cue applies to ``model="directional"`` with one light and ``highlights="auto"``; it
    needs the view direction (the mirror direction of a normal depends on it, and invlight never
    guesses a frame). Returns (True, None) when it runs; (False, None) when it does not apply
    (``AlbedoResult.highlights`` None: not tried); (False, a :class:`Highlights` with ``used``
    False and :data:`NO_VIEW` as its message) when it applies but ``view`` is None, so that the
    result says why the lights were not corrected.

    Parameters
    ----------
    model : str
        The light model, ``"sh"`` or ``"directional"``.
    light_count : int
        Distant lights per image (``lights``; anything for ``"sh"``).
    highlights : {"auto", "off"}
    view : (3,) float or None
    count : int
        Images N: the skipped result's ``found`` is (N,), its ``directions`` (N, 3).
    """
    if model != "directional" or int(light_count) != 1 or highlights != "auto":
        return False, None
    if view is None:
        return False, Highlights(False, np.zeros(count, bool), np.full((count, 3), np.nan), np.eye(3), np.nan, NO_VIEW)
    return True, None


def mirror_directions(normals, view=VIEW):
    """(M, 3) r = 2 (n·v) n − v for the unit view direction v (default (0, 0, 1)): where a light
    must be for normal n to be the half-vector of it and the view (the highlight's peak)."""
    view = np.asarray(view, np.float64)
    return 2.0 * (normals @ view)[:, None] * normals - view


def highlight_directions(values, weights, saturated, shading, albedo, intensities, directions, normals, grid,
                         gate=None, view=VIEW, settings: HighlightSettings = DEFAULTS):
    """Each photo's highlight direction (docs/design/photos.md, steps 1–4).

    Parameters
    ----------
    values : (N, M, C) float
        The used pixels' values (anything where ``weights`` is False).
    weights : (N, M) bool
        Pixel used in that image.
    saturated : (N, M) bool
        Saturated in that image (highlight pixels of unknown value).
    shading : (N, M, C) float
        The Lambertian model per unit albedo.
    albedo : (M, C) float
    intensities : (N, C) float
        Each photo's light intensity (the unit of the specular part).
    directions : (N, 3) float
        Each photo's current light direction (the gate's centre).
    normals : (M, 3) float
        Unit normals of the used pixels.
    grid : ((H, W) bool, (M,) int)
        The used region and the used pixels' flat indices in it (row-major).
    gate : float, optional
        Largest angle (degrees) between a candidate's mirror direction and ``directions[i]``;
        None: ``settings.gate``.
    view : (3,) float
        Unit direction from the surface to the orthographic camera, in the normals' frame.
    settings : HighlightSettings
        The cue's tunables (filter size, border, detection thresholds, mode window).

    Returns
    -------
    found : (N,) bool
    highlights : (N, 3) float, NaN where not found
    """
    from scipy import ndimage  # SciPy loads in ~1 s: only when the cue runs
    used, index = grid
    gate = settings.gate if gate is None else gate
    # binary_erosion repeats until nothing changes for iterations < 1: border 0 is no erosion.
    eroded = ndimage.binary_erosion(used, iterations=settings.border) if settings.border > 0 else used
    interior = eroded.ravel()[index]
    mirror = mirror_directions(normals, view)
    count = values.shape[0]
    found = np.zeros(count, bool)
    highlights = np.full((count, 3), np.nan)
    scale = np.maximum(np.abs(intensities), 1e-30)[:, None, :]
    model = albedo * shading
    # The albedo's scale is a convention (mean 1) and the lights' is the map's: the model's
    # per-image, per-channel scale is fitted to the values (least squares) before the residual.
    used_weights = weights[..., None]
    model = model * (np.sum(used_weights * values * model, axis=1, keepdims=True)
                     / np.maximum(np.sum(used_weights * model * model, axis=1, keepdims=True), 1e-300))
    residuals = np.min((values - model) / scale, axis=-1)  # (N, M)
    diffuse = np.mean(model / scale, axis=-1)
    for i in range(count):
        image = np.zeros(used.shape)
        image.ravel()[index] = np.where(weights[i], residuals[i], 0.0)
        # Hand-written: a window median and components are SciPy's; the rest is this cue's logic.
        score = residuals[i] - ndimage.median_filter(image, size=settings.filter_size).ravel()[index]
        seen = interior & weights[i]
        if not np.any(seen):
            continue
        noise = 1.4826 * float(np.median(np.abs(score[seen])))
        eligible = interior & (mirror @ directions[i] > np.cos(np.radians(gate))) & (mirror @ np.asarray(view) > 0)
        score = np.where(eligible & weights[i], score, -np.inf)
        if not np.any(np.isfinite(score)):
            continue
        peak = float(np.max(score))
        if peak <= max(settings.detection * noise, settings.relative * float(np.mean(diffuse[i][seen]))):
            continue  # no clear highlight: rejected
        score = np.where(eligible & saturated[i], peak, score)
        candidates = score > settings.candidate_fraction * peak
        labels = np.zeros(used.shape, int)
        labels.ravel()[index] = np.where(candidates, 1, 0)
        labels, components = ndimage.label(labels, structure=np.ones((3, 3)))
        labels = labels.ravel()[index]
        strength = np.where(candidates, score, 0.0)
        totals = ndimage.sum_labels(strength, labels, index=np.arange(1, components + 1))
        chosen = labels == 1 + int(np.argmax(totals))
        direction = unit(strength[chosen] @ mirror[chosen])
        for _ in range(settings.mode_iterations):
            near = candidates & (mirror @ direction > np.cos(np.radians(settings.radius)))
            if np.sum(strength[near]) <= 0:
                break  # a curved component whose mean direction no candidate is near: kept
            direction = unit(strength[near] @ mirror[near])
        if np.all(np.isfinite(direction)):
            found[i] = True
            highlights[i] = direction
    return found, highlights


def unit(vector):
    return vector / np.linalg.norm(vector, axis=-1, keepdims=True)


def angles(a, b):
    """Angles in degrees between rows of unit vectors."""
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def common_map(directions, highlights, found, settings: HighlightSettings = DEFAULTS):
    """(3, 3) A minimising Σ_i ρ(|A ω_i / |A ω_i| − h_i| in degrees) over the found photos, ρ
    Cauchy (scale ``settings.cauchy_degrees``), in two stages (docs/design/photos.md): a common
    rotation first (3 numbers: robust to a few wrong highlights even with 20-odd photos), the
    photos more than ``settings.inlier`` × the rotation's median misfit (at least
    ``settings.inlier_floor``°) away left out, then the linear map started from that rotation
    (only with at least ``settings.min_photos`` inliers: the rotation otherwise)."""
    from scipy.optimize import least_squares  # SciPy loads in ~1 s: only when the cue runs
    chosen, target = directions[found], highlights[found]

    def misfit(matrix):
        return unit(chosen @ matrix.T) - target

    def rotation(p):
        angle = np.linalg.norm(p)
        if angle < 1e-12:
            return np.eye(3)
        k = p / angle
        cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        return np.eye(3) + np.sin(angle) * cross + (1 - np.cos(angle)) * cross @ cross  # Rodrigues

    scale = 180.0 / np.pi
    turn = rotation(least_squares(lambda p: misfit(rotation(p)).ravel() * scale, np.zeros(3), loss="cauchy",
                                  f_scale=settings.cauchy_degrees).x)
    errors = np.linalg.norm(misfit(turn), axis=-1) * scale
    inliers = errors <= max(settings.inlier * float(np.median(errors)), settings.inlier_floor)
    if inliers.sum() < settings.min_photos:
        return turn
    chosen, target = chosen[inliers], target[inliers]
    solution = least_squares(lambda p: misfit(turn + p.reshape(3, 3)).ravel() * scale, np.zeros(9), loss="cauchy",
                             f_scale=settings.cauchy_degrees).x
    return turn + solution.reshape(3, 3)


def highlight_misfit(directions, highlights, found, settings: HighlightSettings = DEFAULTS):
    """Median angle (degrees) between the photos' highlight directions and their lights (N, 3),
    over the ``found`` photos; NaN when fewer than ``settings.min_photos`` have a highlight. The
    highlights do not depend on the albedo, so this judges lights the Lambertian data cannot."""
    if int(np.sum(found)) < settings.min_photos:
        return float("nan")
    return float(np.median(angles(highlights[found], directions[found])))


def lights_misfit(lighting, values, weights, saturated, normals, grid, estimate_albedo, view=VIEW,
                  settings: HighlightSettings = DEFAULTS):
    """:func:`highlight_misfit` of a per-image one-light :class:`~invlight.fit.FitResult` of the directional model: the highlights
    found around its lights (:func:`highlight_directions`, the albedo ``estimate_albedo`` gives
    them) against those lights, uncorrected. Arguments as :func:`corrected_fit`. Returns
    (found (N,) bool, highlights (N, 3), misfit in degrees)."""
    directions = np.asarray(lighting.params["directions"], np.float64)[:, 0]
    intensities = np.asarray(lighting.params["intensities"], np.float64)[:, 0]
    shading = lambert_shading(directions, intensities, np.asarray(lighting.params["ambient"], np.float64), normals,
                              lighting.model.ambient)
    found, highlights = highlight_directions(values, weights, saturated, shading, estimate_albedo(shading),
                                             intensities, directions, normals, grid, view=view, settings=settings)
    return found, highlights, highlight_misfit(directions, highlights, found, settings)


def map_uncertainty(directions, highlights, found, transform, settings: HighlightSettings = DEFAULTS):
    """(shift, uncertainty) in degrees: the mean over the photos of the angle by which
    ``transform`` moves each light (N, 3), and the mean over the photos of the standard error of
    the moved light from the highlights' scatter (docs/design/photos.md, "Significance").

    The standard error is the linearised least-squares one of the map's 9 numbers: photo i's
    moved light u_i = A ω_i / |A ω_i| has the Jacobian J_i = (I − u_i u_iᵀ) / |A ω_i| ⊗ ω_iᵀ
    (3 × 9) in A, the covariance of A is σ² (Σ_j J_jᵀ J_j)⁺ over the inlier photos j (the
    pseudo-inverse: A's overall scale moves no direction), and photo i's standard error is
    σ (trace J_i (Σ J_jᵀ J_j)⁺ J_iᵀ)^½; σ, the highlights' scatter per axis, is robust: the median
    misfit of the found photos over 1.1774 (the median of a 2-D Gaussian's radius, in σ). The
    inliers are those of :func:`common_map` (within ``settings.inlier`` × the median misfit, at
    least ``settings.inlier_floor``°). Not a bootstrap over the photos: with few photos its resamples hold
    too few distinct ones for the map's 8 numbers (measured: docs/design/photos.md)."""
    vectors = directions @ transform.T
    length = np.linalg.norm(vectors, axis=-1)
    moved = vectors / length[:, None]
    shift = float(np.mean(angles(moved, directions)))
    errors = angles(moved[found], highlights[found])
    if errors.size == 0:
        return shift, float("inf")
    median = float(np.median(errors))
    sigma = median / 1.1774
    projector = (np.eye(3)[None] - moved[:, :, None] * moved[:, None, :]) / length[:, None, None]  # (N, 3, 3)
    jacobian = np.einsum("nab,nc->nabc", projector, directions).reshape(-1, 3, 9) * (180.0 / np.pi)
    inliers = errors <= max(settings.inlier * median, settings.inlier_floor)
    chosen = jacobian[found][inliers]
    information = np.einsum("nai,naj->ij", chosen, chosen)
    covariance = np.linalg.pinv(information, rcond=1e-10, hermitian=True)
    variance = np.einsum("nai,ij,naj->n", jacobian, covariance, jacobian)
    return shift, float(sigma * np.mean(np.sqrt(np.maximum(variance, 0.0))))


def corrected_lights(transform, directions, intensities):
    """The light vectors through A: unit directions (N, 3) and intensities (N, C) × |A ω_i| (over
    its mean: the map's overall scale is free)."""
    vectors = directions @ transform.T
    length = np.linalg.norm(vectors, axis=-1)
    # A's overall scale is not fixed by the directions: the mean length is kept at 1.
    return vectors / length[:, None], intensities * (length / np.mean(length))[:, None]


def lambert_shading(directions, intensities, ambient, normals, ambient_model):
    """(N, M, C) (I_i max(0, n·ω_i) + ambient) / π of one light per image: the directional model's
    own shading (:meth:`invlight.lights.Directional.shade_numpy`)."""
    params = {"directions": directions[:, None], "intensities": intensities[:, None], "ambient": ambient}
    return Directional(1, ambient_model).shade_numpy(params, normals)


def resolve_intensities(values, weights, albedo, directions, normals, ambient, ambient_model):
    """Per image and channel, the intensity and ambient given the direction and the albedo:
    linear least squares over the used pixels. Returns intensities (N, C), ambient (N, A, C)."""
    count, channels = values.shape[0], values.shape[2]
    terms = ambient.shape[1]
    basis = numpy64(ambient_columns, normals, ambient=ambient_model)[:, :terms]
    intensities = np.zeros((count, channels))
    ambient = np.zeros((count, terms, channels))
    for i in range(count):
        cosines = numpy64(attached_cosines, directions[i][None], normals)[:, 0]
        rows = weights[i]
        for c in range(channels):
            design = np.column_stack([cosines, basis])[rows] * albedo[rows, c:c + 1] / np.pi
            solution = np.linalg.lstsq(design, values[i, rows, c], rcond=None)[0]
            intensities[i, c], ambient[i, :, c] = solution[0], solution[1:]
    return intensities, ambient


def apply_highlights(values, weights, saturated, normals, grid, directions, intensities, ambient, ambient_model,
                     estimate_albedo, view=VIEW, settings: HighlightSettings = DEFAULTS):
    """The whole cue (docs/design/photos.md): find the highlights, fit the common map, refine, and
    return (Highlights, directions (N, 3), intensities (N, C), ambient (N, A, C), albedo (M, C)).

    ``estimate_albedo(shading)`` is the albedo given the lights' (N, M, C) shading (the
    alternation's closed form, without the smooth-factor gauge: the map now fixes the lights).
    When fewer than ``settings.min_photos`` photos have a highlight the inputs are returned and
    ``Highlights.used`` is False, with the reason. ``settings``: the cue's tunables
    (:class:`~invlight.photos.HighlightSettings`).
    """
    min_photos, significance = settings.min_photos, settings.significance
    count = directions.shape[0]
    identity = np.eye(3)
    shading = lambert_shading(directions, intensities, ambient, normals, ambient_model)
    albedo = estimate_albedo(shading)
    found, highlights = highlight_directions(values, weights, saturated, shading, albedo, intensities, directions,
                                             normals, grid, view=view, settings=settings)
    if found.sum() < min_photos:
        return (Highlights(False, found, highlights, identity, float("nan"),
                           f"{int(found.sum())} of {count} photos show a clear highlight; {min_photos} are needed"),
                directions, intensities, ambient, albedo)
    transform = common_map(directions, highlights, found, settings)
    if not np.all(np.isfinite(transform)):
        return (Highlights(False, found, highlights, identity, float("nan"), "the common map is not finite"),
                directions, intensities, ambient, albedo)
    for _ in range(settings.refinements):
        moved, scaled = corrected_lights(transform, directions, intensities)
        shading = lambert_shading(moved, scaled, ambient, normals, ambient_model)
        albedo_moved = estimate_albedo(shading)
        again, refined = highlight_directions(values, weights, saturated, shading, albedo_moved, scaled, moved,
                                              normals, grid, gate=settings.refine_gate, view=view, settings=settings)
        if again.sum() < min_photos:
            break
        refitted = common_map(directions, refined, again, settings)
        if not np.all(np.isfinite(refitted)):
            break
        found, highlights, transform = again, refined, refitted
    shift, uncertainty = map_uncertainty(directions, highlights, found, transform, settings)
    if not shift > significance * uncertainty:
        # The Lambertian lights already agree with the highlights within the map's own noise
        # (as on a one-paint object fitted with one region): kept, not moved by that noise.
        return (Highlights(False, found, highlights, transform, highlight_misfit(directions, highlights, found, settings),
                           f"the common map moves the lights by {shift:.2f} degrees, not more than {significance:g} x "
                           f"its uncertainty {uncertainty:.2f} degrees: the Lambertian lights are kept",
                           shift, uncertainty),
                directions, intensities, ambient, albedo)
    moved, scaled = corrected_lights(transform, directions, intensities)
    albedo = estimate_albedo(lambert_shading(moved, scaled, ambient, normals, ambient_model))
    scaled, ambient = resolve_intensities(values, weights, albedo, moved, normals, ambient, ambient_model)
    albedo = estimate_albedo(lambert_shading(moved, scaled, ambient, normals, ambient_model))
    spread = float(np.median(angles(highlights[found], moved[found])))
    return Highlights(True, found, highlights, transform, spread, "", shift, uncertainty), moved, scaled, ambient, albedo


def corrected_fit(lighting, values, weights, saturated, normals, grid, estimate_albedo, view=VIEW,
                  settings: HighlightSettings = DEFAULTS):
    """:func:`apply_highlights` on a per-image one-light :class:`~invlight.fit.FitResult` of the directional model: (the result with
    the corrected directions, intensities, ambient and SH projection, or unchanged; the albedo
    (M, C) given its lights, or None when unchanged; :class:`Highlights`). The standard errors
    stay those of the Lambertian light step (docs/design/photos.md, "The common map")."""
    dtype = np.asarray(lighting.params["directions"]).dtype
    cue, directions, intensities, ambient, albedo = apply_highlights(
        values, weights, saturated, normals, grid, np.asarray(lighting.params["directions"], np.float64)[:, 0],
        np.asarray(lighting.params["intensities"], np.float64)[:, 0], np.asarray(lighting.params["ambient"], np.float64),
        lighting.model.ambient, estimate_albedo, view, settings)
    if not cue.used:
        return lighting, None, cue
    directions, intensities = directions[:, None].astype(dtype), intensities[:, None].astype(dtype)
    ambient = ambient.astype(dtype)
    model = Directional(1, lighting.model.ambient)
    coeffs = jax.vmap(lambda d, i, a: model.sh_coefficients({"directions": d, "intensities": i, "ambient": a}))(
        directions, intensities, ambient)
    parameters = {"directions": directions, "intensities": intensities, "ambient": ambient}
    lighting = dataclasses.replace(lighting, model_parameters=parameters, coeffs=np.asarray(coeffs, dtype))
    return lighting, albedo, cue
