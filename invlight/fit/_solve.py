"""The package's internal entry point: :func:`fit_with_options` (one keyword per option, as the
solvers take them), its option checks, and the jitted body that lays the data out and hands them
to the summed or the design-matrix solver. The public :func:`invlight.fit.fit_lighting`
(``_api``) groups these options into objects and calls it."""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from invlight.errors import InvlightError
from invlight.irradiance import check_normal_encoding
from invlight.fit._config import COMPILER_OPTIONS, FitConfig
from invlight.fit._options import Selection, Solver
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
    shadow_lit_cosine: float = Selection().shadow_lit_cosine,
    shadow_iterations: int = Solver().shadow_iterations,
    shadow_band: tuple = Solver().shadow_band,
    shadow_band_directions: int = Solver().shadow_band_directions,
    program_only: bool = False,
):
    """:func:`fit_lighting` with its options as the solvers take them (one keyword each).

    Kept for the package's own callers (the shared-albedo alternation calls it per image); the
    public entry point is :func:`fit_lighting`, whose option groups map onto these keywords.

    With ``transfer`` (cast shadows, :mod:`invlight.transfer`) the model is
    E_L(x_p) = Σ_{k<K} T_k(x_p) L_k instead, pixel = a_p T(x_p)·L / π, K = (``light_order`` + 1)².

    The options are documented one by one in docs/design/fit.md ("The solver keywords");
    :func:`fit_lighting`'s option groups map onto them (``loss`` → ``robust``,
    ``robust_scale``; ``priors`` → ``ridge``, ``nonnegative``; ``select`` → ``erode``,
    ``shadow_ratio``, ``clip_level``, ``shadow_lit_cosine``; ``solver`` → ``method``, ``max_steps``,
    ``rtol``, ``atol``, ``throw``, ``starts``, ``thresholds``, ``shadow_iterations``, ``shadow_band``,
    ``shadow_band_directions``; ``visibility`` → ``transfer`` or
    ``visibility``; the model → ``model``, ``light_order``, ``lights``, ``ambient``).
    ``program_only``: return ``(program, arguments)``, the compiled program and its prepared
    arguments, instead of running it (:func:`invlight.fit.fit_program`).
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
            images, normals, visibility=visibility, erode=erode, shadow_ratio=shadow_ratio,
            shadow_lit_cosine=shadow_lit_cosine,
            start_pixels=(FitThresholds() if thresholds is None else thresholds).start_pixels,
            image_group=(FitThresholds() if thresholds is None else thresholds).image_group,
            pixel_buckets=(FitThresholds() if thresholds is None else thresholds).pixel_buckets,
            shadow_loop=dict(shadow_iterations=shadow_iterations, shadow_band=shadow_band,
                             shadow_band_directions=shadow_band_directions),
            mask=mask, albedo=albedo, albedo_known=albedo_known,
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
    arguments = (as_dtype(images, dtype), normals, mask, saturated, jnp.asarray(albedo, dtype), config, transfer)
    if program_only:
        return solve, arguments
    result = solve(*arguments)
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
