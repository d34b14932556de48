"""Cast shadows in ``model="directional"``: pixel = a/π (Σ_k V(x_p, ω_k) I_k max(0, n_p·ω_k) + ambient).

V(x, ω) is 1 where a ray from the surface point x towards the light ω escapes the mesh and 0
where the mesh blocks it, ray cast along ω itself (a ``visibility`` callable such as
:class:`invlight.transfer.LightVisibility`). V is piecewise constant in ω, so no gradient solver
moves a light by its cast shadow: the solve alternates between ray casting V at the current
directions and a Levenberg–Marquardt re-solve with V fixed (left out: the pixels whose visibility
of a light changes within twice the last step of its direction, cast on a cone of
``Solver.shadow_band_directions`` directions), until the shadowed set no longer changes or after
``Solver.shadow_iterations`` re-solves. The standard errors hold the shadowed set fixed; the
ambient is not shadowed; the coefficient file's SH projection is the unshadowed light's. The ray
casts run in numpy, so this fit is not traceable. Why the outer loop and the band, and what they
were measured to do: docs/design/fit.md ("Cast shadows of the directional model").
"""

from __future__ import annotations

import dataclasses
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from invlight.errors import InvlightError, describe_shape
from invlight.fit._result import FitResult
from invlight.fit._directional import solve_directional, start_directions
from invlight.fit._directional_config import DirectionalConfig, directional_inputs
from invlight.fit._inputs import check_fit_inputs, check_light_options, input_layout, is_traced, to_jax, used_pixels
from invlight.fit._options import Solver

# The loop's tunables are fields of Solver (documented there): shadow_iterations, the most
# re-solves with re-cast visibility before the loop stops unconverged; shadow_band, the bounds
# (degrees) of the band of pixels left out of a re-solve, those whose visibility of a light
# changes within twice the last step's change of its direction (the shadow edge is not decided
# there at the directions' current precision); shadow_band_directions, the directions on the
# band's cone where the visibility is cast.
DEFAULTS = Solver()


def layout(images, normals, visibility, mask, saturated, albedo, config: DirectionalConfig):
    """The solver's rows, per image: values (N, P, C), weights (N, P), surface (N, P, 3 + K) (each
    pixel's unit normal, then each light's visibility from its point), albedo (1 or N, P, C)."""
    count, height, width, channels = images.shape
    pixels = height * width
    weights = used_pixels(normals, mask=mask, saturated=saturated, count=count).reshape(count, pixels)
    values = jnp.where(weights[..., None], images.reshape(count, pixels, channels), 0.0)
    weights = weights.astype(images.dtype)
    normals = normals.reshape(normals.shape[:-3] + (pixels, 3))
    # The directional fit's own normalisation (_parametric.directional_rows): background rows become 0.
    normals = normals / jnp.maximum(jnp.linalg.norm(jnp.where(jnp.isfinite(normals), normals, 0.0), axis=-1,
                                                    keepdims=True), 1e-30)
    normals = jnp.where(jnp.isfinite(normals), normals, 0.0)
    surface = jnp.concatenate([jnp.broadcast_to(normals, (count, pixels, 3)),
                               visibility.reshape(count, pixels, -1).astype(images.dtype)], axis=-1)
    albedo = jnp.broadcast_to(albedo.reshape(config.albedo_layout), config.albedo_layout)
    albedo = jnp.broadcast_to(albedo, (albedo.shape[0], pixels, channels))
    return values, weights, surface, albedo


def joint(values, weights, surface, albedo):
    """One problem over all images: their pixels stacked."""
    count, pixels, channels = values.shape
    albedo = jnp.broadcast_to(albedo, (count, pixels, channels)).reshape(count * pixels, channels)
    return (values.reshape(count * pixels, channels), weights.reshape(-1), surface.reshape(count * pixels, -1),
            albedo)


@partial(jax.jit, static_argnames=("config",))
def shadowed_jit(images, normals, visibility, mask, saturated, albedo, origins, config: DirectionalConfig):
    """One solve with the visibility fixed, from one start: images (N, H, W, C), visibility
    (N, H, W, K), origins (K, 3) ((N, K, 3) per image) → FitResult."""
    values, weights, surface, albedo = layout(images, normals, visibility, mask, saturated, albedo, config)
    if config.per_image:
        albedo_axis = 0 if albedo.shape[0] > 1 else None
        return jax.vmap(
            lambda v, w, s, a, o: solve_directional(v, w, s, a, config, o), in_axes=(0, 0, 0, albedo_axis, 0),
        )(values, weights, surface, albedo if albedo_axis is not None else albedo[0], origins)
    return solve_directional(*joint(values, weights, surface, albedo), config, origins)


@partial(jax.jit, static_argnames=("config",))
def starts_jit(images, normals, visibility, mask, saturated, albedo, config: DirectionalConfig):
    """The directional model's start directions (:func:`start_directions`): (S, K, 3), per image
    (N, S, K, 3)."""
    values, weights, surface, albedo = layout(images, normals, visibility, mask, saturated, albedo, config)
    if config.per_image:
        albedo_axis = 0 if albedo.shape[0] > 1 else None
        return jax.vmap(lambda v, w, s, a: start_directions(v, w, s, a, config), in_axes=(0, 0, 0, albedo_axis))(
            values, weights, surface, albedo if albedo_axis is not None else albedo[0])
    return start_directions(*joint(values, weights, surface, albedo), config)


def angles_degrees(a, b):
    """Angles between unit vectors (..., 3) in degrees."""
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def cone_directions(directions, radius_degrees, count: int = DEFAULTS.shadow_band_directions):
    """``count`` directions at ``radius_degrees`` (N,) around each of directions (N, K, 3):
    (count, N, K, 3), evenly spread in azimuth."""
    directions = np.asarray(directions, np.float64)
    helper = np.where(np.abs(directions[..., 2:3]) < 0.9, [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    first = np.cross(directions, helper)
    first /= np.linalg.norm(first, axis=-1, keepdims=True)
    second = np.cross(directions, first)
    radius = np.radians(np.asarray(radius_degrees, np.float64))[:, None, None]
    result = []
    for j in range(count):
        azimuth = 2.0 * np.pi * j / count
        result.append(np.cos(radius) * directions
                      + np.sin(radius) * (np.cos(azimuth) * first + np.sin(azimuth) * second))
    return np.stack(result)


def visibility_and_band(visibility, directions, radius_degrees, shape, count: int = DEFAULTS.shadow_band_directions):
    """V at ``directions`` (N, K, 3), and the band (N, H, W) of pixels whose visibility of some
    light changes within ``radius_degrees`` (N,) of its direction (a shadow edge passes them), cast
    on ``count`` directions of that cone (:func:`cone_directions`)."""
    cast = checked_visibility(visibility, directions, shape)
    band = np.zeros(shape[:3], bool)
    for around in cone_directions(directions, radius_degrees, count):
        band |= np.any(checked_visibility(visibility, around, shape) != cast, axis=-1)
    return cast, band


def checked_visibility(visibility, directions, shape) -> np.ndarray:
    """``visibility(directions)`` as (N, H, W, K) float, checked: its shape, finite, in [0, 1]."""
    values = np.asarray(visibility(np.asarray(directions, np.float64)))
    if values.shape == shape[1:] and shape[0] == 1:
        values = values[None]
    if values.shape != shape:
        raise InvlightError(f"visibility(directions) must return (N, H, W, K) = {shape} (one value per image, "
                            f"pixel and light); got {describe_shape(values.shape)}")
    if not np.all(np.isfinite(values)) or np.any(values < 0) or np.any(values > 1):
        raise InvlightError("visibility(directions) must return values in [0, 1] (1: the light is seen); got "
                            "values outside it or NaN/Inf")
    return values


def fit_shadowed_directional(images, normals, visibility, *, mask=None, albedo=1.0, albedo_known=True,
                             saturated=None, robust="none", robust_scale=None, per_image=False, lights=1,
                             ambient="constant", starts=5, max_steps=256, rtol=None, atol=None,
                             throw=False, shadow_iterations=DEFAULTS.shadow_iterations,
                             shadow_band=DEFAULTS.shadow_band,
                             shadow_band_directions=DEFAULTS.shadow_band_directions) -> FitResult:
    """``fit_lighting(..., model="directional", visibility=V)``: the outer loop of the module
    docstring. ``visibility(directions)``: directions (N, K, 3) → (N, H, W, K) in [0, 1];
    ``shadow_iterations``, ``shadow_band`` (smallest, largest degrees), ``shadow_band_directions``:
    :class:`~invlight.fit.Solver`'s fields of those names."""
    if not callable(visibility):
        raise InvlightError("visibility must be a callable V(directions) → (N, H, W, K), e.g. "
                            f"invlight.transfer.LightVisibility(mesh, gbuffers); got {type(visibility).__name__}")
    check_light_options(lights, ambient, starts)
    if normals is None:
        raise InvlightError("model=Directional(...) with visibility needs normals (the shading of each light)")
    if is_traced(images, normals, mask, saturated, albedo):
        raise InvlightError("visibility= ray casts between solves: the fit cannot run under jax.jit or jax.grad "
                            "(call it with concrete arrays)")
    count, height, width, channels, _, albedo_layout = input_layout(images, normals, mask, saturated, albedo)
    inputs = dict(images=images, normals=normals, mask=mask, saturated=saturated, albedo=albedo)
    check_fit_inputs(**inputs, per_image=per_image)
    images, normals, albedo, config = directional_inputs(
        images, normals, albedo, rtol=rtol, atol=atol, lights=lights, ambient=ambient, robust=robust,
        robust_scale=robust_scale, per_image=per_image, per_image_normals=np.ndim(normals) == 4,
        albedo_layout=albedo_layout, max_steps=max_steps, starts=starts)
    if images.ndim == 3:
        images = images[None]
    dtype = images.dtype
    mask = None if mask is None else to_jax(mask).astype(bool)
    saturated = None if saturated is None else to_jax(saturated).astype(bool)
    arrays = (images, normals)
    shape = (count, height, width, int(lights))
    used = np.asarray(used_pixels(normals, mask=mask, saturated=saturated, count=count))[..., None]
    # A callable that does not fit the images fails here, before anything is compiled.
    checked_visibility(visibility, np.broadcast_to([0.0, 0.0, 1.0], (count, int(lights), 3)), shape)

    def per_image_directions(result):
        directions = np.asarray(result.params["directions"], np.float64)
        return directions if per_image else np.broadcast_to(directions, (count,) + directions.shape)

    current = np.ones(shape, np.float32)
    # Always a mask array (all True at first): one compiled program for every re-solve.
    user_mask = np.ones((count, height, width), bool) if mask is None else np.broadcast_to(
        np.asarray(mask, bool), (count, height, width))
    current_band = np.zeros((count, height, width), bool)
    solve = lambda visible, band, origins: shadowed_jit(
        *arrays, jnp.asarray(visible, dtype), jnp.asarray(user_mask & ~band), saturated, albedo, origins, config)
    # Step 0: unshadowed, from each of the directional model's starts (the guard against local
    # minima), the best kept per fit. Each start is one run of the one compiled re-solve (the
    # start search of fit_directional would be a second, larger program: 21 s of compilation
    # against 9 s on 2 cores).
    candidates = np.asarray(starts_jit(*arrays, jnp.asarray(current, dtype), jnp.asarray(user_mask), saturated,
                                       albedo, config))
    result, best = None, None
    for index in range(candidates.shape[-3]):
        trial = solve(current, current_band, jnp.asarray(candidates[..., index, :, :], dtype))
        loss = np.sum(np.asarray(trial.rms, np.float64) ** 2, axis=-1)
        loss = np.where(np.asarray(trial.success) & np.isfinite(loss), loss, np.inf)
        if result is None:
            result, best = trial, loss
            continue
        better = loss < best  # () or (N,): per image of a per-image fit
        result = jax.tree_util.tree_map(
            lambda t, r: jnp.where(better.reshape(better.shape + (1,) * (r.ndim - better.ndim)), t, r), trial, result)
        best = np.minimum(best, loss)
    groups = count if per_image else 1
    iterations = np.zeros(groups, np.int32)
    changed = np.zeros(groups, np.int64)
    band_min, band_max = shadow_band
    radius = np.full(count, band_max)
    for step in range(shadow_iterations + 1):
        if not np.all(np.asarray(result.success)):
            break  # a failed solve: its directions say nothing about the shadows
        directions = per_image_directions(result)
        cast, band = visibility_and_band(visibility, directions, radius, shape, shadow_band_directions)
        differ = used & ((cast != current) | (band != current_band)[..., None])
        changed = differ.reshape(count, -1).sum(axis=1) if per_image else np.array([differ.sum()])
        if not np.any(changed) or step == shadow_iterations:
            break
        iterations += changed > 0
        current, current_band = cast, band
        result = solve(current, current_band, jnp.asarray(result.params["directions"], dtype))
        moved = np.max(angles_degrees(per_image_directions(result), directions), axis=-1)  # (N,)
        if not per_image:
            moved = np.full(count, np.max(moved))
        # The band is the directions' uncertainty: twice the last step, within its bounds.
        radius = np.clip(2.0 * moved, band_min, band_max)
    jax.block_until_ready(result)
    scalar = not per_image
    result = dataclasses.replace(
        result,
        shadow_iterations=jnp.asarray(iterations[0] if scalar else iterations),
        shadow_changes=jnp.asarray((changed[0] if scalar else changed).astype(np.int32)),
    )
    if not np.all(np.asarray(result.success)) and throw:
        raise InvlightError(f"directional fit failed: {result.message if not per_image else 'see result.message'}")
    if not albedo_known:
        result = dataclasses.replace(result, scale_ambiguous=True)
    return result
