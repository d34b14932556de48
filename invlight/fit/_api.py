"""The entry point: :func:`fit_lighting`, its option checks, and the jitted body that lays the
data out and hands them to the summed or the design-matrix solver."""

from __future__ import annotations

import dataclasses
import functools
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from invlight.errors import InvlightError
from invlight.irradiance import check_normal_encoding
from invlight.fit._config import COMPILER_OPTIONS, FitConfig
from invlight.fit._options import (LOSS_TYPES, Albedo, LeastSquares, NonNegative, Ridge, Selection, Solver, check_group,
                                   priors_tuple)
from invlight.lights import SH, Directional, LightModel
from invlight.fit._vocabulary import FitThresholds
from invlight.fit._parametric import fit_directional_model
from invlight.fit._exposure import solve_exposure_censored
from invlight.fit._design import design_terms, judge_design, sphere_grid_design
from invlight.fit._inputs import (
    albedo_mask, check_exposure, check_exposure_inputs, check_fit_inputs, check_image_values, check_options, check_light_order, input_layout, is_traced, selectable_pixels,
    to_jax, used_pixels, valid_transfer)
from invlight.fit._linear import solve_censored
from invlight.fit._result import FitResult
from invlight.fit._summed import summed_censored
from invlight.fit._stream import is_chunk_source, streamed_fit_lighting
from invlight.fit._sharded import fit_sharded, sharded_batch_axis


def fit_lighting(
    images,
    normals,
    *,
    model: LightModel = SH(),
    albedo=1.0,
    loss=LeastSquares(),
    priors=(),
    exposure: str = "shared",
    per_image: bool = False,
    mask=None,
    saturated=None,
    visibility=None,
    select: Selection = Selection(),
    solver: Solver = Solver(),
):
    """The lighting of ``model`` that best explains Lambertian ``images`` of known ``normals``.

        L̂ = argmin_L Σ_p ρ(v_p − a_p E_L(n_p) / π)  (+ priors)

    for pixel values v_p (linear, docs/conventions.md), albedo a_p, the model's irradiance E_L
    (:mod:`invlight.lights`: ``SH(2)``, RH01's 9 coefficients per channel, or ``Directional(K)``,
    K distant lights and an ambient) and the loss ρ. The model decides how it is solved: the SH
    model is linear (normal equations, or iteratively reweighted least squares for a robust
    loss, Levenberg–Marquardt with the non-negativity prior), the directional model nonlinear
    in its directions (Levenberg–Marquardt from several starts). docs/design/fit.md says why
    each solver; the guide (docs/guide/fit.md) shows each option.

    Parameters
    ----------
    images : (H, W), (H, W, C) or (N, H, W, C) float, or an iterable of chunks
        Linear pixel values (docs/conventions.md: a point of albedo a has value a E(n)/π). Decode
        sRGB first (``invlight.io`` readers do): integer arrays are refused. A 2-D array is one
        grey image (C = 1). Values of unused pixels are ignored, NaN included. An iterable of
        chunks ``(images, normals[, mask[, albedo]])`` with ``normals=None`` is a streamed joint
        fit of the SH model (:func:`invlight.fit.fit_stream`).
    normals : (H, W, 3) or (N, H, W, 3) float, or None
        One normal map for all images, or one per image; normalised here. Zero or non-finite
        normals are background. Normals encoded as colours (every component ≥ 0, lengths far
        from 1) are refused. The lighting comes out in the frame of the normals. May be None with
        transfer vectors as the ``visibility`` of the SH model.
    model : LightModel, keyword-only
        ``SH(order)`` (default ``SH(2)``; an order above 2 needs transfer vectors) or
        ``Directional(count, ambient)``.
    albedo : float, (C,), (H, W[, C]) or (N, H, W[, C]) float, or Albedo, keyword-only
        The known albedo (default 1). A map's pixels that are 0 in every channel are left out.
        ``Albedo(value, known=False)``: known up to one scale per channel (the result is the
        lighting × that scale, ``scale_ambiguous``). An unknown albedo shared by several photos
        of one view: :func:`invlight.photos.estimate_albedo`.
    loss : LeastSquares, Huber or Cauchy, keyword-only
        The loss ρ, with its residual scale (``Huber(scale=0.01)``; default from the residuals).
    priors : Ridge, NonNegative or a tuple of them, keyword-only
        SH model: ``Ridge(λ)`` adds λ ‖L‖² to the mean squared residual; ``NonNegative()`` keeps
        the irradiance ≥ 0 over the sphere.
    exposure : {"shared", "per-image"}, keyword-only
        SH model: "per-image" fits an unknown gain per image of a joint fit (the first's 1).
    per_image : bool, keyword-only
        One fit per image (a leading N axis on every result array) instead of one joint fit.
    mask : (H, W) or (N, H, W) bool, keyword-only, optional
        Pixels to use (True); background normals are excluded regardless.
    saturated : (H, W) or (N, H, W) bool, keyword-only, optional
        Saturated pixels (clipped: no information), excluded.
    visibility : keyword-only, optional
        Cast shadows. SH model: transfer vectors (H, W, K) or (N, H, W, K), K = (L_T + 1)² ≥
        (order + 1)² (:func:`invlight.transfer.pixel_transfer`): pixel = a T·L / π. Directional
        model: a callable ``visibility(directions (N, K, 3)) → (N, H, W, K)``
        (:class:`invlight.transfer.LightVisibility`), re-cast at the fitted directions until the
        shadowed pixels stop changing.
    select : Selection, keyword-only
        Pixel rules: ``erode`` (silhouette, directional model), ``shadow_ratio`` (cast shadows
        without geometry, directional model), ``clip_level`` (the camera's clip, SH model).
    solver : Solver, keyword-only
        Method, steps, tolerances, starts, ``throw`` and :class:`FitThresholds`.

    Returns
    -------
    FitResult
        The same fields for every model: ``coeffs`` (the radiance SH projection of the lighting,
        9 × C; (L + 1)² rows for ``SH(L)``) and ``standard_errors``, ``params`` and
        ``param_errors`` (the model's parameters: for ``Directional`` directions, intensities
        and ambient), ``success``, ``message``, residual statistics, and for the SH model its
        conditioning statistics.

    Raises
    ------
    InvlightError
        Shapes that do not fit together, an option the model does not take (the message names
        it), and (for concrete inputs, see :func:`check_fit_inputs`) no usable pixel or
        non-finite used values.
    """
    check_group("model", model, (LightModel,), "SH(2) or Directional(1)")
    loss = check_group("loss", loss, LOSS_TYPES, "Huber()")
    priors = priors_tuple(priors)
    select = check_group("select", select, (Selection,), "Selection(erode=2)")
    solver = check_group("solver", solver, (Solver,), "Solver(max_steps=64)")
    if isinstance(albedo, str):
        raise InvlightError(f"fit_lighting(albedo=...) takes a number, an array or Albedo(...); got {albedo!r}. "
                            "An unknown albedo shared by several photos: invlight.photos.estimate_albedo(images, normals)")
    known = albedo if isinstance(albedo, Albedo) else Albedo(albedo)
    common = dict(mask=mask, albedo=known.value, albedo_known=known.known, saturated=saturated,
                  robust=loss.name, robust_scale=loss.scale, per_image=per_image, max_steps=solver.max_steps,
                  rtol=solver.rtol, atol=solver.atol, throw=solver.throw)
    return solve_model(model, images, normals, common, priors=priors, exposure=exposure, visibility=visibility,
                       select=select, solver=solver)


@functools.singledispatch
def solve_model(model, images, normals, common, **options):
    """The fit of one kind of :class:`~invlight.lights.LightModel` (registered per model type)."""
    raise InvlightError(f"fit_lighting has no solver for the model {model!r} (invlight.lights: SH, Directional)")


@solve_model.register
def _(model: SH, images, normals, common, *, priors, exposure, visibility, select, solver):
    if select.erode or select.shadow_ratio is not None:
        raise InvlightError("Selection(erode=..., shadow_ratio=...) apply to model=Directional(...); for SH, erode "
                            "the mask yourself (invlight.fit.eroded_mask)")
    if visibility is not None and callable(visibility):
        raise InvlightError("model=SH(...) takes transfer vectors as its visibility (invlight.transfer.pixel_transfer);"
                            " a callable light visibility is for model=Directional(...)")
    ridge = next((p.weight for p in priors if isinstance(p, Ridge)), 0.0)
    nonnegative = any(isinstance(p, NonNegative) for p in priors)
    return fit_with_options(images, normals, transfer=visibility, light_order=model.order, clip_level=select.clip_level,
                            ridge=ridge, nonnegative=nonnegative, method=solver.method, thresholds=solver.thresholds,
                            model="sh", exposure=exposure, **common)


@solve_model.register
def _(model: Directional, images, normals, common, *, priors, exposure, visibility, select, solver):
    wrong = [name for name, given in (("priors", bool(priors)), ("exposure", exposure != "shared"),
                                      ("Selection(clip_level=...)", select.clip_level is not None),
                                      ("Solver(method=...)", solver.method != "auto")) if given]
    if wrong:
        raise InvlightError(f"model=Directional(...) does not take {', '.join(wrong)} (options of the SH model)")
    if visibility is not None and not callable(visibility):
        raise InvlightError("model=Directional(...) takes a callable visibility(directions) (invlight.transfer."
                            "LightVisibility); transfer vectors are the visibility of model=SH(...)")
    return fit_with_options(images, normals, model="directional", lights=model.count, ambient=model.ambient,
                            starts=solver.starts, visibility=visibility, erode=select.erode,
                            shadow_ratio=select.shadow_ratio, **common)


def fit_with_options(
    images,
    normals,
    *,
    transfer=None,
    light_order: int = 2,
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
    thresholds: FitThresholds | None = None,
    model: str = "sh",
    lights: int = 1,
    ambient: str = "constant",
    starts: int = 5,
    exposure: str = "shared",
    visibility=None,
    erode: int = 0,
    shadow_ratio: float | None = None,
):
    """:func:`fit_lighting` with its options as the solvers take them (one keyword each).

    Kept for the package's own callers (the shared-albedo alternation calls it per image); the
    public entry point is :func:`fit_lighting`, whose option groups map onto these keywords.

    With ``transfer`` (cast shadows, :mod:`invlight.transfer`) the model is
    E_L(x_p) = Σ_{k<K} T_k(x_p) L_k instead, pixel = a_p T(x_p)·L / π, K = (``light_order`` + 1)².

    Parameters
    ----------
    images : (H, W), (H, W, C) or (N, H, W, C) float, or an iterable of chunks
        Linear pixel values (docs/conventions.md: a point of albedo a has value a E(n)/π). Decode
        sRGB first (``invlight.io`` readers do): integer arrays (8/16-bit codes) are refused. A
        2-D (H, W) array is one grey image, fitted as one channel (C = 1), as the command line
        fits a grey file (its coefficient file repeats that channel as R = G = B). Values of
        unused pixels are ignored, NaN included. An iterable of chunks ``(images, normals[,
        mask[, albedo]])`` (a list of such tuples, a generator, or a reader such as
        :class:`invlight.io.ImageStream`) with ``normals=None`` is a streamed joint fit
        (:func:`invlight.fit.fit_stream`): memory does not grow with the number of images.
    normals : (H, W, 3) or (N, H, W, 3) float, or None
        One normal map for all images, or one per image; normalised here. Zero or non-finite
        normals are background. Normals that are colours, c = (n + 1)/2 (every component ≥ 0,
        lengths far from 1: :func:`invlight.irradiance.check_normal_encoding`), are refused. The lighting comes out in the frame of the normals. May be
        None with ``transfer``; given with it, the normals only select pixels (a background
        normal is not used) and do not enter the model.
    transfer : (H, W, K) or (N, H, W, K) float, keyword-only, optional
        Transfer vectors T_lm(x) = ∫ V(x, ω) max(0, n·ω) Y_lm(ω) dω per pixel, K = (L_T + 1)²
        ≥ 9, in the frame of the lighting (:func:`invlight.transfer.pixel_transfer`), shared by
        all images or one map per image: the shadow-aware fit, pixel = albedo · Σ_{k<9} T_k L_k / π
        (with ``light_order`` L: Σ_{k<(L+1)²}). A pixel is used when the entries that enter are
        finite and not all zero (and it is in the mask, not saturated). By default only the first
        9 columns enter: the lighting is fitted to order 2, and
        E = Σ T_lm L_lm of order-2 light involves T's first 9 entries exactly, so entries for
        l > 2 (a higher-order T) change nothing. What they describe, light of order > 2
        reaching a shadowed point, is model error of this fit, larger than without shadows
        (visibility is sharp, so T_lm for l > 2 is not small where Â_l Y_lm(n) is). With
        T = :func:`invlight.transfer.unshadowed_transfer` (normals) the fit equals the plain
        normals fit. Always solved on the (M, K) design matrix (never the summed solver, whose
        25 moments are moments of normals and do not exist for transfer vectors).
        Statistics keep their meaning: ``coverage_eigenvalues`` and ``variance_inflation``
        are relative to the unshadowed full-sphere design (n pixels whose unshadowed normals
        are spread uniformly over the sphere give the identity and inflation 1), so shadowing,
        which removes light and makes the rows T_k / Â_k smaller than Y_k(n), shows as more
        inflation.
    light_order : int, keyword-only
        The order L of the fitted light, (L + 1)² coefficients per channel: 2 (default, the
        9 of RH01), or with ``transfer`` of order L_T any 2 ≤ L ≤ L_T. Cast shadows make light
        above order 2 observable: a shadow edge is sharp, so T_lm for l > 2 is not small, and
        a shadowed scene under a real map (a sun) is fitted better with L = 4 to 8 than with 2
        (tests/test_fit_transfer.py: the shadowed irradiance's RMS error falls from 2.1% at
        L = 2 to 0.58% at L = 8, T at 1024 samples; T's Monte Carlo noise then matters: 0.78%
        at 256 samples). Higher orders are less well determined: the normals of the seen
        points and the occluders around them decide which combinations are seen
        (``variance_inflation``, the verdict's weak coefficients), and light from directions
        no seen point receives (below a ground plane) is not seen at all. ``ridge`` (e.g.
        1e-6) pulls what the data do not decide to 0; a design that is singular without it
        fails (``success`` False, the message says so) rather than return a result. Without transfer
        vectors the light stays of order 2 (Â_l = 0 for odd l ≥ 3: normals alone cannot see
        it), and a larger value is an error. ``coeffs`` then has (L + 1)² rows, the first 9 its
        order-2 part, and every statistic describes the whole vector.
    mask : (H, W) or (N, H, W) bool, keyword-only, optional
        Pixels to use (True); background normals are excluded regardless.
    albedo : float, (C,), (H, W[, C]) or (N, H, W[, C]) float, keyword-only
        Known albedo: a constant, per channel, or a map. Default 1. A map's pixels that are 0
        in every channel are left out (pixel = 0 · E says nothing about the light; an
        estimated map holds 0 where it has no estimate), so ``pixels_used`` does not count them.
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
        Residual scale σ of the robust loss in pixel units; by default 1.4826 × the residuals'
        median absolute value, re-estimated once after a first robust fit. The loss bends at c σ,
        c = 1.345 (Huber) or 2.385 (Cauchy), then raised to the residuals' Gaussian-tail cutoff
        (``result.robust_tuning``, docs/guide/fit.md).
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
        (default 1e-5 and 1e-7 in float32, 1e-10 and 1e-12 in float64). A robust fit's
        iteratively reweighted least squares stops when no coefficient moves by more than
        max(atol, rtol) + rtol |L| in units of its channel's largest coefficient (float32
        rounding of sums over many pixels cannot resolve the per-coefficient 1e-7).
    throw : bool, keyword-only
        Raise when the solver fails instead of returning a result with ``success`` False.
    thresholds : FitThresholds, keyword-only, optional
        The sizes at which the fit changes how it computes (summed solver, sandwich subsample,
        loop chunks): the same answer to rounding, another program. Default ``FitThresholds()``.

    model : {"sh", "directional"}, keyword-only
        "sh": the 9 coefficients per channel above. "directional": ``lights`` distant lights
        (direction, intensity per channel; attached shadows max(0, n·ω) exact) plus an
        ``ambient`` term, fitted by Levenberg–Marquardt from several starts
        (:mod:`invlight.fit._directional`); returns a :class:`FitResult` whose ``params`` hold the lights. With it ``mask``,
        ``albedo``, ``albedo_known``, ``saturated``, ``robust``, ``robust_scale``,
        ``per_image``, ``max_steps``, ``rtol``, ``atol``, ``throw`` and ``visibility`` (cast
        shadows) apply; ``transfer``,
        ``ridge``, ``nonnegative``, ``clip_level`` and ``method`` are SH-model options.
    lights : int, keyword-only
        Number K of distant lights of ``model="directional"``.
    visibility : callable, keyword-only, optional
        Cast shadows of ``model="directional"``: ``visibility(directions)``, directions (N, K, 3)
        (image i's lights) → (N, H, W, K) in [0, 1], the visibility V(x_p, ω_k) of each light
        from each pixel's surface point, ray cast along the light itself
        (:class:`invlight.transfer.LightVisibility` from a mesh and the images' GBuffers;
        :func:`invlight.capture.image_normals` with ``visibility=True``). The model becomes
        a/π (Σ_k V I_k max(0, n·ω_k) + ambient); V has no gradient, so it is solved by re-casting
        V at the current directions and re-solving with V fixed until the shadowed pixels no longer
        change (:mod:`invlight.fit._visibility`; ``shadow_iterations`` and ``shadow_changes`` of the
        result). ``coeffs`` stays the unshadowed light's SH projection. Not traceable.
    ambient : {"constant", "linear", "none"}, keyword-only
        The directional model's ambient: a constant radiance A_00, radiance of order l ≤ 1
        (A_00 … A_11), or none.
    starts : int, keyword-only
        Starts of the directional model's solve (the best is kept): a guard against local minima.
    erode : int, keyword-only
        ``model="directional"``: leave out the pixels within ``erode`` pixels of the silhouette
        (the border of the valid normals within ``mask``; a binary erosion by a disk,
        scikit-image), where a normal map registered to a photo is least accurate and the
        normals graze the view. 0 (default): every pixel. Needs concrete (not traced) normals
        and mask. Measured on real photos: docs/design/fit.md ("Selection").
    shadow_ratio : float, keyword-only
        ``model="directional"`` without ``visibility``: after the least-squares fit, the pixels a
        fitted light reaches at n·ω ≥ 0.3 whose value is below ``shadow_ratio`` times the model's
        in every channel are taken as cast shadows, left out, and the fit repeated once
        (before a robust loss). None (default): none. 0.5 for real photos of objects with
        concavities and no shadow geometry (docs/design/fit.md, "Selection").
    exposure : {"shared", "per-image"}, keyword-only
        "shared": one exposure for all images (its scale is the lighting's). "per-image": each
        image i of the joint fit has its own unknown gain g_i (auto-exposure, shutter, ISO),
        pixel = g_i a E/π, fitted with the lighting; g_0 = 1 (only g_i × lighting is observable:
        ``coeffs`` is the lighting at the first image's exposure). The result's ``exposure``,
        ``exposure_errors`` and ``exposure_linked`` hold the gains, their standard errors and
        whether each is observable (:mod:`invlight.fit._exposure`: a linear start, then
        Gauss–Newton on (L, log g) with the robust loss's weights). SH model only; not with
        ``per_image``, ``nonnegative`` or ``method`` other than "auto".

    Returns
    -------
    FitResult
        ``coeffs`` (9, C) (or (N, 9, C) with ``per_image``; (L + 1)² rows with ``light_order``
        L), ``success``, ``message``,
        ``standard_errors``, conditioning and residual statistics; for ``model="directional"``
        ``params`` (directions, intensities, ambient), ``param_errors``, and
        ``coeffs``: the SH projection of the whole model).

    Raises
    ------
    InvlightError
        Shapes that do not fit together, unknown option values, and (for concrete inputs, see
        :func:`check_fit_inputs`) no usable pixel or non-finite used values.
    """
    if erode and (model != "directional" or isinstance(albedo, str) or is_chunk_source(images) or visibility is not None):
        raise InvlightError(f"Selection(erode={erode!r}) applies to model=Directional(...) fitted in memory with a given or "
                            "unknown albedo and no visibility; erode the mask yourself (invlight.fit.eroded_mask) for other fits")
    if is_chunk_source(images):  # a stream of (images, normals[, mask[, albedo]]) chunks
        if exposure != "shared" or light_order != 2 or isinstance(albedo, str) or visibility is not None:
            raise InvlightError(
                "a streamed fit (images given as chunks) fits order-2 light at one shared exposure; "
                f"it does not take exposure={exposure!r}, model=SH({light_order!r}), albedo={albedo!r} or visibility")
        return streamed_fit_lighting(
            images, normals, albedo=albedo, albedo_known=albedo_known, clip_level=clip_level, ridge=ridge,
            throw=throw, thresholds=thresholds, transfer=transfer, mask=mask, saturated=saturated, robust=robust,
            robust_scale=robust_scale, nonnegative=nonnegative, per_image=per_image, method=method, model=model)
    robust_scale, ridge, clip_level = check_options(robust=robust, method=method, nonnegative=nonnegative, ridge=ridge,
                                                    robust_scale=robust_scale, clip_level=clip_level, model=model)
    light_order = check_light_order(light_order)
    if shadow_ratio is not None and (model != "directional" or isinstance(albedo, str) or is_chunk_source(images)):
        raise InvlightError(f"Selection(shadow_ratio={shadow_ratio!r}) applies to model=Directional(...) fitted in memory with a "
                            "given or unknown albedo")
    if visibility is not None and (model != "directional" or isinstance(albedo, str)):
        raise InvlightError("a callable visibility (cast shadows of distant lights) is for model=Directional(...) with a "
                            "known albedo; the SH model takes cast shadows as transfer vectors")
    check_exposure(exposure, model=model, per_image=per_image, nonnegative=nonnegative, method=method,
                   light_order=light_order)
    if isinstance(albedo, str):
        raise InvlightError(f"albedo must be a number or an array; got {albedo!r} (an unknown albedo shared by "
                            "several photos: invlight.photos.estimate_albedo)")
    # A known map's pixels of albedo 0 (no estimate) carry no information: left out of the mask.
    mask = albedo_mask(images, normals, mask, saturated, albedo, transfer, light_order)
    if model == "directional":
        return fit_directional_model(
            images, normals, visibility=visibility, erode=erode, shadow_ratio=shadow_ratio, mask=mask, albedo=albedo, albedo_known=albedo_known,
            saturated=saturated, robust=robust, robust_scale=robust_scale, per_image=per_image, lights=lights,
            ambient=ambient, starts=starts, max_steps=max_steps, rtol=rtol, atol=atol, throw=throw,
            sh_options=(transfer is not None or ridge or nonnegative or clip_level is not None or method != "auto"
                        or light_order != 2))
    if thresholds is None:
        thresholds = FitThresholds()
    elif not isinstance(thresholds, FitThresholds):
        raise InvlightError(f"thresholds must be a FitThresholds; got {type(thresholds).__name__}")
    if int(max_steps) < 1:
        raise InvlightError(f"Solver(max_steps=...) must be >= 1; got {max_steps}")
    images = check_image_values(images)
    count, height, width, channels, per_image_normals, albedo_layout = input_layout(
        images, normals, mask, saturated, albedo, transfer, light_order
    )
    if normals is not None and not is_traced(normals):
        check_normal_encoding(normals, name="normals")
    inputs = dict(images=images, normals=normals, mask=mask, saturated=saturated, albedo=albedo, transfer=transfer)
    concrete = not is_traced(*inputs.values())
    if concrete and throw:  # before a solver can raise an error of its own
        check_fit_inputs(**inputs, per_image=per_image, light_order=light_order)
    images = to_jax(images)
    if not jnp.issubdtype(images.dtype, jnp.floating):
        images = images.astype(jnp.result_type(float))
    normals, transfer = (floating(to_jax(a)) if a is not None else None for a in (normals, transfer))
    # A Python number stays weakly typed: it never promotes float32 data to float64.
    if not isinstance(albedo, (int, float)):
        albedo = jnp.asarray(albedo)
    # The model's geometry is the transfer when given (the normals then only select pixels).
    geometry = normals if transfer is None else transfer
    dtype = jnp.result_type(images, geometry, albedo)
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
    config = FitConfig(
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
        summed=summable(
            robust, bool(nonnegative), method, albedo_layout, height * width * (1 if per_image else count), thresholds
        ) and transfer is None and exposure == "shared",
        albedo_layout=albedo_layout,
        clip_level=clip_level,
        thresholds=thresholds,
        light_order=light_order,
        exposure=exposure,
    )
    sphere_grid_design(light_order)  # a numpy constant of the program, computed outside the trace
    mask = None if mask is None else to_jax(mask).astype(bool)
    saturated = None if saturated is None else to_jax(saturated).astype(bool)
    normals, transfer = (None if a is None else as_dtype(a, dtype) for a in (normals, transfer))
    # Reassociation only where it pays, the summed solver's pixel sums: every other solver keeps
    # the traced program's exact arithmetic (fast math moved exposure's linked-images histogram).
    solve = fit_jit_fast if concrete and config.summed else fit_jit
    axis = sharded_batch_axis(images) if config.summed and not config.per_image else None
    if axis is not None:  # a joint fit of images sharded over devices: per-device sums, psum
        solve = partial(fit_sharded, axis=axis)
    result = solve(as_dtype(images, dtype), normals, mask, saturated, jnp.asarray(albedo, dtype), config, transfer)
    # Every used value, albedo and normal enters the fit's sums, so bad data (no usable pixel,
    # NaN or Inf) always make it fail: only then are the inputs checked, to raise an error that
    # names the culprit (on 10⁶ pixels the numpy checks cost a third of the fit).
    if concrete and not throw and not np.all(np.asarray(result.success)):
        check_fit_inputs(**inputs, per_image=per_image, light_order=light_order)
        if exposure == "per-image":
            check_exposure_inputs(**inputs)
    if concrete:
        # Numpy inputs may be aliased, not copied (to_jax): done before the caller can change them.
        jax.block_until_ready(result)
    if not albedo_known:
        result = dataclasses.replace(result, scale_ambiguous=True)
    return result


def as_dtype(array, dtype):
    """``array.astype(dtype)``, or ``array`` itself when it already has that dtype (JAX's astype
    dispatches a conversion even then: ~0.06 ms a call outside a trace)."""
    return array if array.dtype == dtype else array.astype(dtype)


def summable(robust: str, nonnegative: bool, method: str, albedo_layout: tuple, pixels: int, thresholds) -> bool:
    """Whether a fit is the plain linear one with a constant albedo and large enough to be
    solved from sums over the pixels (:func:`invlight.fit._summed.solve_summed`): above
    ``thresholds.summed_pixels`` pixels."""
    return (
        robust == "none"
        and not nonnegative
        and method != "levenberg-marquardt"
        and albedo_layout[:2] == (1, 1)
        and pixels > thresholds.summed_pixels
    )


def floating(array):
    """``array`` as a floating-point JAX array (integers become the default float)."""
    return array if jnp.issubdtype(array.dtype, jnp.floating) else array.astype(jnp.result_type(float))


def fit_body(images, normals, mask, saturated, albedo, config: FitConfig, transfer=None) -> FitResult:
    if images.ndim == 3:
        images = images[None]
    count, height, width, channels = images.shape
    pixels = height * width
    values = images.reshape(count, pixels, channels)
    albedo = jnp.broadcast_to(albedo.reshape(config.albedo_layout), config.albedo_layout)
    leading = (count, pixels) if config.per_image_normals else (pixels,)
    grid_normals = normals  # (H, W, 3) or (N, H, W, 3), as the used-pixel rule takes them
    if normals is not None:
        normals = normals.reshape(normals.shape[:-3] + (pixels, 3))

    if config.summed:
        # The plain linear fit with a constant albedo: sums over the pixels, no design matrix
        # (the normals' part of the used-pixel rule is evaluated inside its pass).
        albedo = jnp.broadcast_to(albedo[0, 0], (channels,))
        selected = selectable_pixels(mask, saturated, (count, pixels), flat=True)
        if config.per_image:
            solve = jax.vmap(
                lambda v, w, n: summed_censored(v[None], None if w is None else w[None], n, albedo, config),
                in_axes=(0, 0, 0 if config.per_image_normals else None),
            )
            return solve(values, selected, normals)
        return summed_censored(values, selected, normals, albedo, config)

    weights = used_pixels(grid_normals, mask=mask, saturated=saturated, count=count, transfer=transfer,
                          light_order=config.light_order)
    weights = weights.reshape(count, pixels)

    # Unused pixels may hold anything (NaN background in an EXR): they must not reach the sums.
    # The double where keeps their cotangents zero too.
    if transfer is None:
        terms, _ = design_terms(normals)
        basis = jnp.stack(terms, axis=-1)  # (M, 9) or (N, M, 9)
    else:
        # Column k: pixel value per unit L_k, white albedo, T_k / π; the first (L + 1)² entries only.
        size = (config.light_order + 1) ** 2
        entering = transfer.reshape(leading + (transfer.shape[-1],))[..., :size]
        rows = valid_transfer(entering, config.light_order)
        basis = jnp.where(rows[..., None], jnp.where(rows[..., None], entering, 0.0) / jnp.pi, 0.0)
    values = jnp.where(weights[..., None], values, 0.0)
    weights = weights.astype(images.dtype)
    if config.exposure == "per-image":
        return solve_exposure_censored(values, weights, basis, albedo, config)
    # A robust fit's weights are judged against the SH up to l = 4 (_robust.judged_least_squares);
    # with a transfer, its 9 columns and the normals' degrees 3 and 4, when the normals are given.
    judged = config.robust != "none" and normals is not None and basis.shape[-1] == 9
    judge = judge_design(basis, normals) if judged and normals.shape[:-1] == basis.shape[:-1] else None
    if config.per_image:
        albedo_axis = 0 if config.albedo_layout[0] > 1 else None
        basis_axis = 0 if config.per_image_normals else None
        solve = jax.vmap(
            lambda v, w, b, a, j: solve_censored(v[None], w[None], b, a[None], config, j),
            in_axes=(0, 0, basis_axis, albedo_axis, None if judge is None else basis_axis),
        )
        albedo_one = albedo if albedo_axis is not None else albedo[0]
        return solve(values, weights, basis, albedo_one, judge)
    if config.per_image_normals:
        # One joint problem over all pixels of all images: stack them as one image.
        values = values.reshape(1, count * pixels, channels)
        weights = weights.reshape(1, count * pixels)
        basis = basis.reshape(count * pixels, basis.shape[-1])
        judge = None if judge is None else judge.reshape(count * pixels, judge.shape[-1])
        if config.albedo_layout[1] > 1 or config.albedo_layout[0] > 1:
            albedo = jnp.broadcast_to(albedo, (count, pixels, albedo.shape[-1])).reshape(1, count * pixels, -1)
    return solve_censored(values, weights, basis, albedo, config, judge)


#: The fitted program. ``fit_lighting`` calls :data:`fit_jit_fast` (the same program compiled
#: with :data:`~invlight.fit._config.COMPILER_OPTIONS`) for the summed solver on concrete inputs; under a caller's
#: ``jax.jit``, ``grad`` or ``vmap`` JAX takes compiler options from the outermost program only,
#: so there it is this one.
fit_jit = jax.jit(fit_body, static_argnames=("config",))
fit_jit_fast = jax.jit(fit_body, static_argnames=("config",), compiler_options=COMPILER_OPTIONS)
