"""The two blocks of :func:`invlight.photos.estimate_albedo`'s alternation, each given the other:
the model's shading per unit albedo given the lights (:func:`unit_shading`), the robust loss's
IRLS weights (:func:`irls_weights`), and the closed-form albedo given the lights with its smooth
factor g(n) fixed by sparse image-grid gradients (:func:`albedo_step`, :func:`smooth_factor`,
over the 4-neighbour pairs of :func:`grid_edges`). Pure numpy: the alternation is not traced by
JAX. Why the smooth factor: docs/design/photos.md.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from invlight.sh import sh_basis
from invlight.photos.regions import normalised
from invlight.fit import robust_weights
from invlight.photos._settings import AlbedoSettings

#: The smooth factor's tunables (``gauge_rounds``, ``gauge_floor``) are fields of AlbedoSettings.
DEFAULTS = AlbedoSettings()


def grid_edges(used, index):
    """(E, 2) pairs of positions in ``index`` (the used pixels, row-major) that are 4-neighbours."""
    height, width = used.shape
    position = np.full(height * width, -1)
    position[index] = np.arange(index.size)
    position = position.reshape(height, width)
    pairs = []
    for a, b in ((position[:, :-1], position[:, 1:]), (position[:-1, :], position[1:, :])):
        keep = (a >= 0) & (b >= 0)
        pairs.append(np.stack([a[keep], b[keep]], axis=-1))
    return np.concatenate(pairs)


def unit_shading(lighting, normals, model=None):
    """(N, M, C) each image's modelled pixel value per unit albedo on ``normals`` (M, 3): the fitted
    model's own shading of its parameters (:meth:`invlight.lights.LightModel.shade_numpy`, float64)."""
    return lighting.light_model.shade_numpy(lighting.params, normals)


def irls_weights(residuals, weights, lighting, robust):
    """(N, M, C) IRLS weights ψ(r)/r of the robust loss at the current residuals (1 for least
    squares): :func:`invlight.fit.robust_weights` in float64, at the light step's σ."""
    if robust == "none":
        return np.ones_like(residuals)
    sigma = np.asarray(lighting.robust_scale, np.float64)[:, None, :]  # (N, 1, C), the light step's σ
    with jax.enable_x64(True):
        return np.asarray(robust_weights(jnp.asarray(residuals, jnp.float64), jnp.asarray(np.maximum(sigma, 1e-30)), robust))


def albedo_step(values, shading, omega, edges, normals, gauge_order, settings: AlbedoSettings = DEFAULTS):
    """The albedo given the lights: the closed-form per-pixel estimate divided by the smooth
    factor g(n) = exp(Σ_j c_j f_j(n)) of the normal (f_j the real SH of orders 1..``gauge_order``)
    that makes its image-grid gradient sparsest (least absolute edge differences of log albedo),
    normalised to mean 1 per channel. values, shading, omega (N, M, C); normals (M, 3); ``settings``
    gives :func:`smooth_factor` its ``gauge_rounds`` and ``gauge_floor``."""
    data = np.sum(omega * shading * shading, axis=0)  # A (M, C)
    rhs = np.sum(omega * values * shading, axis=0)  # A â
    seen = data > 0
    estimate = np.where(seen, rhs / np.where(seen, data, 1.0), np.nan)
    if gauge_order > 0 and edges.size:
        estimate = estimate / smooth_factor(estimate, edges, normals, gauge_order, settings)
    # A pixel lit in no used image has no albedo estimate: it takes the mean (it enters no fit).
    return normalised(np.where(np.isfinite(estimate), estimate, np.nan), seen)


def smooth_factor(estimate, edges, normals, order, settings: AlbedoSettings = DEFAULTS):
    """(M, C) g(n) = exp(F(n) c) with c = argmin Σ_e |Δ log â_e − ΔF_e c| per channel (an L1
    regression of the edge differences by ``settings.gauge_rounds`` IRLS rounds, the residuals
    floored at ``settings.gauge_floor`` × their median): the part of the albedo that is a smooth
    function of the normal, which the data hardly tell from the lighting (docs/design/photos.md)."""
    basis = np.asarray(sh_basis(normals, order=order), np.float64)[:, 1:]  # (M, J): no constant
    difference = basis[edges[:, 0]] - basis[edges[:, 1]]  # (E, J)
    factor = np.ones_like(estimate)
    for c in range(estimate.shape[1]):
        positive = estimate[:, c] > 0
        keep = positive[edges[:, 0]] & positive[edges[:, 1]]
        if np.sum(keep) <= 2 * difference.shape[1]:
            continue
        logs = np.log(np.where(positive, estimate[:, c], 1.0))
        target = logs[edges[keep, 0]] - logs[edges[keep, 1]]
        design = difference[keep]
        floor = settings.gauge_floor * max(float(np.median(np.abs(target))), 1e-12)
        weights = np.ones(target.size)
        coefficients = np.zeros(design.shape[1])
        for _ in range(settings.gauge_rounds):
            weighted = design * weights[:, None]
            coefficients = np.linalg.lstsq(weighted.T @ design, weighted.T @ target, rcond=None)[0]
            weights = 1.0 / np.maximum(np.abs(target - design @ coefficients), floor)
        factor[:, c] = np.exp(basis @ coefficients)
    return factor
