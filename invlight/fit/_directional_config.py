"""The directional model's static configuration (:class:`DirectionalConfig`, a jit static
argument) and its inputs' preparation (:func:`directional_inputs`), shared by the plain solve
(:mod:`invlight.fit._directional`, :mod:`invlight.fit._parametric`) and the one with cast shadows
(:mod:`invlight.fit._visibility`)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

from invlight.fit._inputs import to_jax
from invlight.fit._options import Selection
from invlight.fit._vocabulary import START_PIXELS


class DirectionalConfig(eqx.Module):
    """Static configuration (a jit static argument)."""

    lights: int = eqx.field(static=True)
    ambient: str = eqx.field(static=True)
    robust: str = eqx.field(static=True)
    robust_scale: float | None = eqx.field(static=True)
    per_image: bool = eqx.field(static=True)
    per_image_normals: bool = eqx.field(static=True)
    albedo_layout: tuple = eqx.field(static=True)
    max_steps: int = eqx.field(static=True)
    rtol: float = eqx.field(static=True)
    atol: float = eqx.field(static=True)
    starts: int = eqx.field(static=True, default=5)
    #: ``per_image``: images fitted vectorised together (``_parametric.per_image_fits``).
    batch: int = eqx.field(static=True, default=8)
    #: Cast-shadow pixels left out: lit at n·ω ≥ ``shadow_lit_cosine`` and below this fraction
    #: of the least-squares model in every channel (:func:`cast_shadow_pixels`); None: none.
    shadow_ratio: float | None = eqx.field(static=True, default=None)
    #: ``Selection.shadow_lit_cosine``.
    shadow_lit_cosine: float = eqx.field(static=True, default=Selection().shadow_lit_cosine)
    #: ``FitThresholds.start_pixels``: the start search's subsample.
    start_pixels: int = eqx.field(static=True, default=START_PIXELS)
    #: Rows of the start search's subsample (:func:`subsample_rows`): the most any pixel count of
    #: the shape bucket takes (``invlight.fit._parametric.subsample_size``); None: 2 ``start_pixels``.
    start_rows: int | None = eqx.field(static=True, default=None)


def directional_inputs(images, normals, albedo, *, rtol, atol, lights, ambient, robust, robust_scale, per_image,
                       per_image_normals, albedo_layout, max_steps, starts, shadow_ratio=None,
                       shadow_lit_cosine=Selection().shadow_lit_cosine, start_pixels=START_PIXELS, batch=8):
    """The images, normals and albedo as JAX arrays of the fit's float type (at least float32),
    and the :class:`DirectionalConfig` with its default tolerances: the preparation the plain
    and the shadowed directional fits share."""
    images, normals = (to_jax(a) for a in (images, normals))
    images, normals = (a if jnp.issubdtype(a.dtype, jnp.floating) else a.astype(jnp.result_type(float))
                       for a in (images, normals))
    if not isinstance(albedo, (int, float)):
        albedo = jnp.asarray(albedo)
    dtype = jnp.result_type(images, normals, albedo)
    if jnp.finfo(dtype).bits < 32:
        dtype = jnp.float32
    single_precision = jnp.finfo(dtype).bits <= 32
    config = DirectionalConfig(
        lights=int(lights), ambient=ambient, robust=robust, robust_scale=robust_scale, per_image=bool(per_image),
        per_image_normals=bool(per_image_normals), albedo_layout=albedo_layout, max_steps=int(max_steps),
        # Looser than the SH fit's defaults in float32: Levenberg–Marquardt's steps on the
        # direction angles jitter at ~1e-7 from rounding (docs/design/fit.md, "Float32 tolerances").
        rtol=float(rtol if rtol is not None else (1e-4 if single_precision else 1e-10)),
        atol=float(atol if atol is not None else (1e-6 if single_precision else 1e-12)),
        starts=int(starts),
        shadow_ratio=None if shadow_ratio is None else float(shadow_ratio),
        shadow_lit_cosine=float(shadow_lit_cosine),
        start_pixels=int(start_pixels),
        batch=int(batch),
    )
    return images.astype(dtype), normals.astype(dtype), jnp.asarray(albedo, dtype), config
