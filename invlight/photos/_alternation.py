"""``estimate_albedo``: one albedo map shared by N photos of one view, each photo with its own
lighting (photometric-stereo, light-stage and OLAT captures, a time-lapse).

    min_{a, L_1..L_N}  Σ_i Σ_p Σ_c ρ(v_ipc − a_pc m_c(n_p; L_i))

m(n; L_i) is photo i's pixel value per unit albedo under the light model. An alternation (block
coordinate descent, each block exact): the lights given the albedo by
:func:`invlight.fit.fit_lighting` per photo, the albedo given the lights in closed form
(:mod:`invlight.photos.steps`). Why more than that: albedo × a smooth function g(n) of the normal,
with every light moved to make up for it, fits almost as well, so g is fixed by a sparse-gradient
prior, the light steps use an albedo constant over a few regions (:mod:`invlight.photos.regions`),
and with one directional light per photo the specular highlights correct the lights and choose
between one region and several (:mod:`invlight.photos.highlights`). The map returned is the robust
per-pixel median of :mod:`invlight.photos.albedo_map`. No gradients: numpy, not traced by JAX.

The method, the reason for each part and the measurements: docs/design/photos.md.
"""

from __future__ import annotations

import dataclasses

import jax
import numpy as np

from invlight.errors import InvlightError
from invlight.photos.steps import albedo_step, grid_edges, irls_weights, unit_shading
from invlight.photos.albedo_map import light_directions, robust_albedo_map
from invlight.photos.highlights import Highlights, corrected_fit, cue_status, lights_misfit
from invlight.fit import LeastSquares, Solver, fit_lighting, used_pixels
from invlight.fit import LOSS_TYPES, check_group
from invlight.lights import SH, Directional, LightModel
from invlight.photos.joint import estimate_joint
from invlight.photos._result import AlbedoResult
from invlight.photos._settings import AlbedoSettings
from invlight.photos.regions import albedo_regions, normalised, region_albedo

def estimate_albedo(images, normals, *, model: LightModel = SH(), loss=None, priors=(), mask=None,
                    saturated=None, solver: Solver = Solver(), settings: AlbedoSettings = AlbedoSettings()) -> AlbedoResult:
    """One albedo map shared by N ≥ 2 photos of one view, and each photo's own lighting.

    With ``model=Directional(1)`` (and ``settings.method="joint"``, the default) the joint
    estimator: the lights, the albedo and a white GGX specular lobe by one robust objective
    (:mod:`invlight.photos.joint`; the lobe needs ``settings.view``). Otherwise the alternation of
    the module docstring: per-photo light fits (:func:`invlight.fit.fit_lighting` with
    ``per_image=True``) given the albedo, and the albedo in closed form given the lights (the
    methods and their measurements: docs/design/photos.md).

    Parameters
    ----------
    images : (N, H, W, C) float
        N ≥ 2 linear images of one view under different lighting.
    normals : (H, W, 3) float
        The view's normal map (one for all images: the albedo is a map of its pixels).
    model : SH(2) or Directional(count, ambient)
        The light model of each photo.
    loss : LeastSquares, Huber or Cauchy, optional
        None (default): the method's own, Cauchy for the joint estimator (``Directional(1)``,
        ``settings.method="joint"``) and least squares for the alternation. The alternation's
        light steps use it (and its albedo step the IRLS weights).
    priors, solver : Ridge/NonNegative, Solver
        The alternation's: as :func:`invlight.fit.fit_lighting` (priors for the SH model; after the
        first round the directional fits use ``settings.later_starts`` starts).
    mask : (H, W) or (N, H, W) bool, optional
    saturated : (H, W) or (N, H, W) bool, optional
        Saturated pixels, left out of both steps for that image.
    settings : AlbedoSettings
        Every tunable of the estimate, documented there with its default.

    Returns
    -------
    AlbedoResult
    """
    check_group("model", model, (SH, Directional), "SH(2) or Directional(1)")
    settings = check_group("settings", settings, (AlbedoSettings,), "AlbedoSettings(regions=1)")
    if settings.method == "joint" and isinstance(model, Directional) and model.count == 1:
        if loss is not None:
            loss = check_group("loss", loss, LOSS_TYPES, "Cauchy()")
        check_images(images, normals)
        return estimate_joint(images, normals, mask=mask, saturated=saturated, loss=loss, settings=settings)
    loss = LeastSquares() if loss is None else loss
    if isinstance(model, SH) and model.order != 2:
        raise InvlightError(f"estimate_albedo fits order-2 light per image; got model=SH({model.order})")
    loss = check_group("loss", loss, LOSS_TYPES, "Huber()")
    solver = check_group("solver", solver, (Solver,), "Solver(max_steps=64)")
    return fit_shared_albedo(images, normals, mask=mask, saturated=saturated, model=model, loss=loss, priors=priors,
                             solver=solver, settings=settings)


def fit_shared_albedo(images, normals, *, mask, saturated, model, loss, priors, solver, settings) -> AlbedoResult:
    """:func:`estimate_albedo` after its arguments' types are checked."""
    light_model, model = model, model.name
    robust = loss.name
    gauge_order, regions, segmentation = settings.gauge_order, settings.regions, settings.segmentation
    iterations, tolerance, sample_pixels = settings.iterations, settings.tolerance, settings.sample_pixels
    highlights, view = settings.highlights, settings.view_vector
    min_shading, mirror_degrees, min_observations = settings.min_shading, settings.mirror_degrees, settings.min_observations
    images, normals = check_images(images, normals)
    choose = regions is None
    if choose:
        regions = settings.candidate_regions
    count, height, width, channels = images.shape
    weights = np.asarray(used_pixels(normals, mask=mask, saturated=saturated, count=count)).reshape(count, -1)
    used = weights.any(axis=0)
    if not np.any(used):
        raise InvlightError("estimate_albedo: no usable pixel (every normal is background, masked out or saturated)")
    index = np.flatnonzero(used)
    values = images.reshape(count, -1, channels)[:, index].astype(np.float64)
    weights = weights[:, index]
    values = np.where(weights[..., None], values, 0.0)
    if not np.all(np.isfinite(values)):
        bad = int(np.sum(~np.isfinite(values)))
        raise InvlightError(f"estimate_albedo: {bad} used pixel values are NaN or Inf")
    n = normals.reshape(-1, 3)[index].astype(np.float64)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    pixels = index.size
    sample = np.unique(np.linspace(0, pixels - 1, min(pixels, int(sample_pixels))).round().astype(int))
    edges = grid_edges(used.reshape(height, width), index)
    dtype = images.dtype if np.issubdtype(images.dtype, np.floating) and images.dtype.itemsize >= 4 else np.float32

    def light_step(albedo, first, chosen=slice(None), reduced=True):
        step_solver = solver
        if reduced and not first and isinstance(light_model, Directional):
            step_solver = dataclasses.replace(solver, starts=min(solver.starts, settings.later_starts))
        result = chunked_fits(values[chosen][:, sample].astype(dtype), n[sample].astype(dtype),
                              ~weights[chosen][:, sample], albedo[sample].astype(dtype), settings.chunk,
                              model=light_model, loss=loss, priors=priors, solver=step_solver)
        failed = np.flatnonzero(~np.asarray(result.success))
        if failed.size and step_solver != solver:
            # One start failed where the full search may not: those images again with the
            # solver's own starts.
            again = light_step(albedo, first, np.arange(values.shape[0])[chosen][failed], reduced=False)
            result = jax.tree_util.tree_map(lambda whole, part: replaced(whole, failed, part), result, again)
        return result

    albedo = np.ones((pixels, channels))
    labels = None
    change, converged, rounds = np.inf, False, 0
    first = None  # round 1's lighting (albedo 1)
    good = None  # the last round whose light fits all succeeded: (lighting, albedo it was fitted with)
    for rounds in range(1, int(iterations) + 1):
        lighting = light_step(albedo, rounds == 1)
        if not np.all(np.asarray(lighting.success)):
            failed = np.flatnonzero(~np.asarray(lighting.success))
            if good is not None:
                # A later round's light fit failed (seen on real photos, docs/design/photos.md): the
                # last round whose fits all succeeded is returned, not converged, rather than an error.
                lighting, albedo = good
                rounds -= 1
                break
            raise InvlightError(f"estimate_albedo: the light fit of image(s) {failed.tolist()} failed in round "
                                f"{rounds}: {lighting[int(failed[0])].message}")
        good = (lighting, albedo)
        if rounds == 1:
            first = lighting  # the lights of a uniform albedo: one region's (docs/design/photos.md)
        shading = unit_shading(lighting, n, model)  # (N, M, C)
        robust_weights = irls_weights(values - albedo * shading, weights, lighting, robust)
        omega = weights[..., None] * robust_weights
        new = albedo_step(values, shading, omega, edges, n, gauge_order, settings)
        if regions:
            if labels is None:
                labels = albedo_regions(new, int(regions), segmentation, used.reshape(height, width), index, settings)
            new = region_albedo(values, shading, omega, labels, new)
        change = float(np.sqrt(np.mean((new - albedo) ** 2)))
        albedo = new
        if change < tolerance:
            converged = True
            break
    if converged or rounds == int(iterations):
        lighting = light_step(albedo, False)
        if not np.all(np.asarray(lighting.success)):
            lighting, albedo = good
            converged = False
    region_count, misfits = int(regions), ()
    # Without a view the cue does not run and the result says so (cue_status).
    run_cue, cue = cue_status(model, np.asarray(lighting.params["directions"]).shape[1] if model == "directional" else 0,
                              highlights, view, count)
    if run_cue:
        lit = weights[..., None] * np.ones((1, 1, channels))
        clipped = np.zeros((count, height, width), bool) if saturated is None else np.broadcast_to(
            np.asarray(saturated, bool), (count, height, width))
        clipped = clipped.reshape(count, -1)[:, index]
        grid = (used.reshape(height, width), index)

        def cue_albedo(shading):
            return albedo_step(values, shading, lit, edges, n, 0, settings)

        one = None
        if choose and regions > 1:
            # One region or candidate_regions: the lights the albedo-free highlights agree with
            # better (docs/design/photos.md, "Choosing the number of regions").
            one = lights_misfit(first, values, weights, clipped, n, grid, cue_albedo, view=view,
                                settings=settings.highlight)
            several = lights_misfit(lighting, values, weights, clipped, n, grid, cue_albedo, view=view,
                                    settings=settings.highlight)
            misfits = ((1, one[2]), (int(regions), several[2]))
        if one is not None and one[2] < several[2]:
            # One paint: a uniform albedo has no smooth factor g(n) for the common map to undo,
            # so its lights are kept as they are; the map would fit only the cue's own bias
            # (measured: docs/design/photos.md, "Choosing the number of regions").
            lighting, region_count = first, 1
            labels = np.zeros(pixels, int)
            cue = Highlights(False, one[0], one[1], np.eye(3), one[2],
                             "one region chosen (the highlights agree better with the lights of a uniform albedo, "
                             f"median {one[2]:.2f} against {several[2]:.2f} degrees with {int(regions)} regions): "
                             "its lights are kept, not mapped")
        else:
            # The corrected lights; the map below is computed from them (the cue's own albedo, a
            # least-squares ratio, only serves its refinement pass).
            lighting, _, cue = corrected_fit(lighting, values, weights, clipped, n, grid, cue_albedo, view=view,
                                             settings=settings.highlight)
    # The map returned is the robust per-pixel estimate given the final lights (median of the
    # usable images' ratios, invlight.photos.albedo_map), not the alternation's own albedo: that
    # one is a least-squares ratio that grazing, highlight and interreflection pixels make wild.
    shading = unit_shading(lighting, n, model)
    albedo, _ = robust_albedo_map(values, shading, weights, n, directions=light_directions(lighting, model),
                                  view=view, min_shading=min_shading, mirror_degrees=mirror_degrees,
                                  min_observations=min_observations)
    known = np.all(np.isfinite(albedo), axis=-1)
    if not np.any(known):
        raise InvlightError(
            f"estimate_albedo: no pixel has an albedo estimate: none is unsaturated with shading >= {min_shading} x its "
            f"image's peak{' and away from the highlight' if view is not None else ''} in at least "
            f"{min(min_observations, count)} of the {count} images (AlbedoSettings min_shading, min_observations)")
    albedo = np.where(known[:, None], normalised(albedo, np.broadcast_to(known[:, None], albedo.shape)), 0.0)
    lighting = dataclasses.replace(lighting, scale_ambiguous=True)
    full = np.zeros((height * width, channels))
    full[index] = albedo
    estimated = np.zeros(height * width, bool)
    estimated[index] = known
    label_map = None
    if labels is not None:
        label_map = np.full(height * width, -1)
        label_map[index] = labels
        label_map = label_map.reshape(height, width)
    return AlbedoResult(lighting=lighting, albedo=full.reshape(height, width, channels),
                        used=estimated.reshape(height, width), unestimated=int(np.sum(~known)), rounds=rounds, change=change, converged=converged,
                        gauge_order=int(gauge_order), regions=label_map, highlights=cue,
                        region_count=region_count, region_misfits=misfits)


def check_images(images, normals):
    """The images (N ≥ 2, H, W, C) and the one (H, W, 3) normal map as arrays, or a clear error."""
    images = np.asarray(images)
    if images.ndim != 4 or images.shape[0] < 2:
        raise InvlightError(
            f"estimate_albedo needs N >= 2 images of one view as an (N, H, W, C) array; got shape {images.shape}")
    normals = np.asarray(normals)
    if normals.ndim != 3 or normals.shape != images.shape[1:3] + (3,):
        raise InvlightError(
            f"estimate_albedo needs one (H, W, 3) normal map for all images (one view), H, W = "
            f"{images.shape[1:3]}; got normals of shape {normals.shape}")
    return images, normals


def replaced(whole, rows, part):
    """A copy of the array ``whole`` with its ``rows`` (first axis) set to ``part``."""
    whole = np.array(whole)
    whole[rows] = np.asarray(part)
    return whole


def chunked_fits(values, normals, saturated, albedo, chunk, **options):
    """Each image's light fit (``fit_lighting(..., per_image=True)``) in chunks of ``chunk``
    images, the last padded with copies of its last image (dropped): values (N, M, C), normals
    (M, 3), saturated (N, M), albedo (M, C) → one result with a leading N axis."""
    count = values.shape[0]
    parts = []
    for start in range(0, count, chunk):
        chosen = np.minimum(np.arange(start, start + chunk), count - 1)
        result = fit_lighting(values[chosen, None], normals[None], saturated=saturated[chosen, None],
                              albedo=albedo[None], per_image=True, **options)
        keep = min(chunk, count - start)
        parts.append(jax.tree_util.tree_map(lambda leaf: np.asarray(leaf)[:keep], result))
    return jax.tree_util.tree_map(lambda *leaves: np.concatenate(leaves), *parts)
