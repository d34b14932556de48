"""The public entry point :func:`fit_lighting`: the option groups checked, the model's type
choosing its solver (:func:`solve_model`, one registration per light model), and the call of
the solvers' keyword form (:func:`invlight.fit._solve.fit_with_options`)."""

from __future__ import annotations

import functools
import inspect

from invlight.errors import InvlightError
from invlight.fit._options import (LOSS_TYPES, Albedo, LeastSquares, NonNegative, Ridge, Selection, Solver, check_group,
                                   priors_tuple)
from invlight.fit._solve import fit_with_options
from invlight.fit._stream import is_chunk_source
from invlight.lights import SH, Directional, LightModel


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
    return run_model(images, normals, model=model, albedo=albedo, loss=loss, priors=priors, exposure=exposure,
                     per_image=per_image, mask=mask, saturated=saturated, visibility=visibility, select=select,
                     solver=solver)


def run_model(images, normals, *, model, albedo, loss, priors, exposure, per_image, mask, saturated, visibility,
              select, solver, program_only=False):
    """:func:`fit_lighting`'s body: the option groups checked and translated, the model's solver
    called (``program_only``: its compiled program and arguments, :func:`fit_program`)."""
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
                  **({"program_only": True} if program_only else {}),
                  robust=loss.name, robust_scale=loss.scale, per_image=per_image, max_steps=solver.max_steps,
                  rtol=solver.rtol, atol=solver.atol, throw=solver.throw)
    return solve_model(model, images, normals, common, priors=priors, exposure=exposure, visibility=visibility,
                       select=select, solver=solver)


def fit_program(images, normals, **options):
    """The compiled program :func:`fit_lighting` runs for these inputs and options, and its
    prepared arguments: ``program(*arguments)`` is the fit without its Python side (option
    checks, layout, dtype casts, the input checks after a failure). For ahead-of-time
    compilation, profiling and benchmarks (``benchmarks/bench_fit_floor.py``); the SH model's
    in-memory fits only.

    Returns
    -------
    (callable, tuple)
        ``program(*arguments)`` returns the same :class:`FitResult` as ``fit_lighting(images,
        normals, **options)`` (before ``scale_ambiguous`` is set for an albedo known up to scale).
    """
    bound = inspect.signature(fit_lighting).bind(images, normals, **options)
    bound.apply_defaults()
    arguments = dict(bound.arguments)
    model = arguments["model"]
    if not isinstance(model, SH) or is_chunk_source(images):
        raise InvlightError("fit_program returns the compiled program of the SH model's in-memory fits; "
                            f"got model={model!r}{' and a stream of chunks' if is_chunk_source(images) else ''}")
    return run_model(arguments.pop("images"), arguments.pop("normals"), **arguments, program_only=True)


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
                            shadow_ratio=select.shadow_ratio, shadow_lit_cosine=select.shadow_lit_cosine,
                            thresholds=solver.thresholds, shadow_iterations=solver.shadow_iterations,
                            shadow_band=solver.shadow_band, shadow_band_directions=solver.shadow_band_directions,
                            **common)
