"""The interface every light model implements (:class:`LightModel`), and what the models share:
the l ≤ 1 linear fit their initial guesses start from, and a float64 numpy wrapper of their shading.

A model is a frozen, hashable description (how many lights, which ambient, which order): it can be
a ``jax.jit`` static argument, and building it validates it. Its *parameters* are a separate pytree
(a dict of arrays), so that ``jax.grad``, ``vmap`` and the solvers of :mod:`invlight.fit` act on
them and never on the description.
"""

from __future__ import annotations

import abc
import math

import jax
import jax.numpy as jnp
import numpy as np

from invlight.sh import basis_order2

#: Â_0, Â_1 (RH01 eq 8): the clamped cosine's first two SH coefficients, π and 2π/3.
A0, A1 = math.pi, 2.0 * math.pi / 3.0


def first_order_columns(normals):
    """(..., 4) irradiance of unit radiance coefficients L_00, L_1-1, L_10, L_11 at ``normals``
    (..., 3): Â_l Y_lm(n), the columns of an l ≤ 1 linear fit (RH01 eq 7 truncated at l = 1)."""
    x, y, z = normals[..., 0], normals[..., 1], normals[..., 2]
    y_lm = basis_order2(x, y, z)
    return jnp.stack([A0 * y_lm[0]] + [A1 * y_lm[k] for k in (1, 2, 3)], axis=-1)


def first_order_fit(values, weights, normals, albedo=1.0):
    """The l ≤ 1 radiance coefficients (4, C) of the weighted linear least-squares fit of
    ``values`` (P, C) ≈ albedo · Σ Â_l L_lm Y_lm(n) / π over pixels with ``weights`` (P,) > 0.

    The start of every model's initial guess (:meth:`LightModel.initial`): on one view the
    l = 1 band of an order-2 fit is biased by the unseen hemisphere, an l ≤ 1 fit much less so
    (docs/design/fit.md, "Starts"). A tiny Tikhonov term relative to the Gram matrix's trace
    keeps a constant image (no l = 1 signal) solvable.
    """
    values = jnp.asarray(values)
    albedo = jnp.broadcast_to(jnp.asarray(albedo, values.dtype), values.shape)
    basis = first_order_columns(normals) / jnp.pi  # (P, 4)
    design = albedo[:, :, None] * basis[:, None, :]  # (P, C, 4)
    omega = jnp.asarray(weights, values.dtype)[:, None]
    gram = jnp.einsum("pc,pci,pcj->cij", omega, design, design)
    rhs = jnp.einsum("pc,pci,pc->ci", omega, design, values)
    jitter = 1e-9 * jnp.eye(4, dtype=gram.dtype) * jnp.trace(gram, axis1=1, axis2=2)[:, None, None]
    return jnp.linalg.solve(gram + jitter, rhs[..., None])[..., 0].T  # (4, C)


class LightModel(abc.ABC):
    """A model of distant lighting for Lambertian shading: pixel = albedo · E(n) / π.

    Subclasses are frozen dataclasses (hashable: a jit static argument) and implement

    - :meth:`parameter_shapes`: the pytree of parameters for C colour channels;
    - :meth:`irradiance`: E at each normal, traceable (JAX), with an optional visibility;
    - :meth:`sh_coefficients`: the radiance SH projection of the lighting, any order;
    - :meth:`initial`: parameters from an l ≤ 1 fit (:func:`first_order_fit`), a solver's start;
    - :meth:`entry` / :meth:`from_entry`: the model's part of a coefficient file (JSON-ready).

    :meth:`shade` (the Lambertian pixel value) and :meth:`shade_numpy` (a float64 numpy
    evaluation for code outside a trace) are written once here, on top of :meth:`irradiance`.
    Where a model goes and how it is fitted: docs/architecture.md.
    """

    #: The model's name in files and on the command line ("sh", "directional").
    name: str = ""

    @abc.abstractmethod
    def parameter_shapes(self, channels: int = 3) -> dict[str, tuple[int, ...]]:
        """The shape of each parameter array for ``channels`` colour channels."""

    @abc.abstractmethod
    def irradiance(self, params, normals, *, visibility=None):
        """(..., C) irradiance E at unit ``normals`` (..., 3); ``visibility`` as the model says."""

    @abc.abstractmethod
    def sh_coefficients(self, params, order: int = 2):
        """((order + 1)², C) radiance SH coefficients of the lighting (docs/conventions.md order)."""

    @abc.abstractmethod
    def initial(self, first_order):
        """Parameters from the l ≤ 1 radiance coefficients ``first_order`` (4, C) of a linear fit."""

    @abc.abstractmethod
    def entry(self, params, errors=None) -> dict:
        """The model's JSON-ready part of a coefficient file (``errors``: the parameters' standard
        errors, the same pytree, optional)."""

    @abc.abstractmethod
    def from_entry(self, entry: dict) -> dict:
        """Parameters (numpy arrays) from :meth:`entry`'s output."""

    def zeros(self, channels: int = 3, dtype=jnp.float32) -> dict:
        """Parameters of the right shapes, all zero."""
        return {key: jnp.zeros(shape, dtype) for key, shape in self.parameter_shapes(channels).items()}

    def shade(self, params, normals, *, albedo=1.0, visibility=None):
        """(..., C) Lambertian pixel values albedo · E(n) / π (docs/conventions.md).

        ``normals`` (..., 3) must be unit length (the fit normalises them before); ``albedo`` a
        number, (C,) or broadcastable against (..., C). Traceable: jit, vmap and grad pass
        through it, with respect to the parameters, the normals and the albedo.
        """
        return albedo * self.irradiance(params, normals, visibility=visibility) / jnp.pi

    def shade_numpy(self, params, normals, *, albedo=1.0, visibility=None) -> np.ndarray:
        """:meth:`shade` of numpy inputs in float64, as a numpy array: for the code that is not
        traced (the real-photo alternation), so that it uses the one written form of the model.

        Parameters with extra leading axes (N, ...) (one lighting per image) give (N, ..., C):
        each image's lighting on the same normals (and its own ``visibility`` row, if given).
        """
        with jax.enable_x64(True):
            params = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), params)
            visibility = None if visibility is None else jnp.asarray(visibility, jnp.float64)
            albedo = albedo if isinstance(albedo, (int, float)) else jnp.asarray(albedo, jnp.float64)
            values = _shade_jit(self, params, jnp.asarray(normals, jnp.float64), albedo, visibility)
            return np.asarray(values)


def numpy64(function, *arrays, **options) -> np.ndarray:
    """``function(*arrays, **options)`` of one of this package's traceable functions (e.g.
    :func:`~invlight.lights.attached_cosines`) evaluated in float64 on numpy ``arrays``, as numpy:
    numpy callers use the one written form, not a copy."""
    with jax.enable_x64(True):
        return np.asarray(function(*(jnp.asarray(a, jnp.float64) for a in arrays), **options))


def _shade(model, params, normals, albedo, visibility):
    key, shape = next(iter(model.parameter_shapes(1).items()))
    leading = params[key].ndim - len(shape)

    def one(p, v):
        return model.shade(p, normals, albedo=albedo, visibility=v)

    for _ in range(leading):
        one = jax.vmap(one, in_axes=(0, None if visibility is None else 0))
    return one(params, visibility)


_shade_jit = jax.jit(_shade, static_argnums=0)
