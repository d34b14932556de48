"""The joint estimator of many photographs of one view: each photo's light (direction, RGB
intensity), one albedo map shared by the photos and a white GGX specular lobe
(:class:`invlight.lights.GGX`), all at once.

    min  Σ_i Σ_p Σ_c  ρ( y_ipc − I_ic [ a_pc d(n_p·ω_i; k)/π + k_s f(n_p, ω_i, v; α) ] )

over the lights (ω_i, I_i), the albedo a (one value per pixel and channel), the specular albedo
k_s, the roughness α and the diffuse term's grazing coefficient k (d(c; k) = c⁺ (1 + k (1 − c⁺)⁵),
:func:`invlight.lights.diffuse_of_cosines`; k = 0 is Lambert's cosine, and is held there unless
``SpecularSettings.diffuse`` is "fitted"); ρ is a robust loss (Huber's by default,
``SpecularSettings.loss``: cast shadows and interreflections are outliers of this model, not
rules), solved by iteratively reweighted Gauss–Newton.

Why hand-written and not ``optimistix.LevenbergMarquardt`` on the whole problem: the albedo is
3P unknowns (P pixels) beside 5N + 3 others, and optimistix solves the normal equations through a
lineax operator of the full Jacobian ((N·P·C) × (3P + 5N + 3): 1.7 M × 18 k for 96 photos of 6000
pixels). Here the albedo enters linearly and each a_pc only its own pixel's residuals, so it is
*projected out* (variable projection, Golub & Pereyra 1973): for given lights and lobe it has a
closed form, and the Gauss–Newton system of the rest is the Schur complement of its diagonal block
(as bundle adjustment eliminates the points), a dense (5N + 3)² matrix that lineax's Cholesky
solves. A Levenberg–Marquardt damping and step acceptance on the projected objective make each
reweighted round a descent; what every round did is kept (:class:`JointFit`), and a round that
does not lower the objective is reported in the result's message, never replaced by another.

Standard errors: σ̂² times the inverse of the Schur complement (the albedo marginalised out), with
σ̂² the weighted residual variance over the degrees of freedom left (residuals − 3P − the other
free parameters: 5N + 2, or 5N + 3 with k fitted).
The overall scale (albedo × s, intensities / s, k_s × s) is not observable: the pseudo-inverse
takes the least-norm gauge, which leaves every scale-free quantity (directions, intensity ratios
between photos, the lobe's roughness) exact.

Float64 throughout (the Schur complement of a near-degenerate problem needs it); numpy in, numpy
out. The method's measurements: docs/design/photos.md ("The joint estimator").
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
# jaxlib's CPU linear algebra calls SciPy's LAPACK, whose OpenBLAS loads on first use: loaded
# here, so that joint_fit's limit on BLAS threads reaches it.
import scipy.linalg  # noqa: F401
import threadpoolctl

import lineax as lx

from invlight.errors import InvlightError
from invlight.fit import (CAUCHY_TUNING, HUBER_TUNING, MAD_TO_SIGMA, FitResult, FitStatus, directions_of, robust_weights,
                          tangent_basis, used_pixels)
from invlight.lights import GGX, GRAZING_COSINE, Directional, diffuse_of_cosines, first_order_fit, lobe_of_cosines
from invlight.photos._result import AlbedoResult

#: A pixel and channel whose projected normal-equation entry Σ_i w (I_ic cos/π)² is below this
#: (in units of the largest) has no albedo estimate: it is never lit where it is unsaturated.
UNLIT = 1e-10
#: Y_00 = 1 / (2 √π): a constant ambient radiance A_00 Y_00 gives the pixel albedo × A_00 Y_00.
Y00 = 0.5 / math.sqrt(math.pi)


@dataclasses.dataclass(frozen=True)
class JointFit:
    """What :func:`joint_fit` found (numpy, float64).

    Attributes
    ----------
    directions : (N, 3)
        Each photo's unit light direction, towards the light, in the frame of the normals.
    intensities : (N, C)
        Each photo's light intensity per channel (times the unobservable overall scale).
    specular, roughness : float
        The lobe's k_s (times the inverse of that scale) and α.
    direction_errors : (N,) degrees
        √(var u + var v) of the two tangent-plane angles of each direction.
    intensity_errors : (N, C), specular_error, roughness_error : float
        Standard errors in the least-norm gauge (module docstring).
    covariance : (kN + 3, kN + 3)
        The parameters' covariance in the order (u_i, v_i, I_i0..I_iC-1[, T_i0..T_iC-1] for each
        photo: k = 2 + C, or 2 + 2C with an ambient), k_s, log α, k (zero rows and columns for
        the parameters held: the lobe's without a view, k's with a Lambertian diffuse term).
    objective : tuple of float
        The robust objective after each round (round 0: least squares), each at its round's scale.
    rounds : int
        Reweighted rounds run after the least-squares one.
    converged : bool
        The last round moved no direction by more than the tolerance.
    steps : int
        Gauss–Newton steps accepted, in all.
    sigma : (C,)
        The robust loss's residual scale (pixel units) in the last round.
    message : str
        How the fit ended, and any round that did not lower its objective.
    ambient, ambient_errors : (N, C) or None
        Each photo's constant ambient T (pixel += albedo × T: the ambient's irradiance / π) and
        its standard errors, when fitted (``SpecularSettings.ambient``).
    grazing, grazing_error : float
        The diffuse term's grazing coefficient k (:func:`invlight.lights.diffuse_of_cosines`; 0:
        Lambert's) and its standard error (0 when held, ``SpecularSettings.diffuse``).
    """

    directions: np.ndarray
    intensities: np.ndarray
    specular: float
    roughness: float
    direction_errors: np.ndarray
    intensity_errors: np.ndarray
    specular_error: float
    roughness_error: float
    covariance: np.ndarray
    objective: tuple
    rounds: int
    converged: bool
    steps: int
    sigma: np.ndarray
    message: str
    ambient: np.ndarray | None = None
    ambient_errors: np.ndarray | None = None
    grazing: float = 0.0
    grazing_error: float = 0.0

    @property
    def light_columns(self) -> np.ndarray:
        """(N, C) intensities, or (N, 2C) intensities then ambient when it is fitted: the
        array the model functions take."""
        return self.intensities if self.ambient is None else np.concatenate([self.intensities, self.ambient], 1)


def _dots(vectors, normals):
    """(N, P) n_p · x_i of ``vectors`` (N, 3) and ``normals`` (P, 3), written out (a matrix
    product with an inner size of 3 is slow in XLA on the CPU; this fuses with what follows)."""
    return sum(vectors[:, None, j] * normals[None, :, j] for j in range(3))


def _shading_terms(normals, directions, log_roughness, view, derivatives=False, grazing=0.0):
    """The diffuse term d = cos⁺ (1 + k (1 − cos⁺)⁵)/π (N, P) (k = ``grazing``,
    :func:`~invlight.lights.diffuse_of_cosines`) and the lobe f (N, P) of each photo's light, and
    (with ``derivatives``) their derivatives with respect to the photo's two tangent angles,
    (2, N, P) and (2, N, P), the lobe's with respect to log α (N, P) and the diffuse term's with
    respect to k (N, P). The lobe is :func:`~invlight.lights.specular_lobe`'s formula as a
    function of n·ω, n·h and log α, so that each derivative is one forward-mode pass of an
    elementwise function."""
    view = jnp.asarray(view, normals.dtype)
    cos_v = jnp.clip(normals @ view, GRAZING_COSINE, 1.0)[None, :]
    cos_l = _dots(directions, normals)
    raw_half = directions + view
    length = jnp.linalg.norm(raw_half, axis=-1, keepdims=True)  # (N, 1)
    half = raw_half / length
    cos_h = _dots(half, normals)

    def lobe_of(cl, ch, log_alpha):
        return lobe_of_cosines(cl, ch, cos_v, jnp.exp(log_alpha))

    def diffuse_of(cl):
        return diffuse_of_cosines(cl, grazing) / jnp.pi

    diffuse = diffuse_of(cos_l)
    lobe = lobe_of(cos_l, cos_h, log_roughness)
    if not derivatives:
        return diffuse, lobe
    # ω moves as ω + u t₁ + v t₂ (normalised; invlight.fit.directions_of): d(n·ω) = n·t and
    # d(n·h) = (n·t − (n·h)(h·t)) / |ω + v|.
    tangents = jax.vmap(tangent_basis)(directions)
    lit = cos_l > 0.0
    zero = jnp.zeros((), cos_l.dtype)
    d_diffuse, d_lobe = [], []
    for t in tangents:
        along = _dots(t, normals)
        d_half = (along - cos_h * jnp.sum(half * t, axis=-1, keepdims=True)) / length
        d_diffuse.append(jax.jvp(diffuse_of, (cos_l,), (along,))[1])
        d_lobe.append(jax.jvp(lobe_of, (cos_l, cos_h, log_roughness), (along, d_half, zero))[1])
    d_alpha = jax.jvp(lambda a: lobe_of(cos_l, cos_h, a), (log_roughness,), (jnp.ones((), cos_l.dtype),))[1]
    d_grazing = diffuse_of_cosines(cos_l, 1.0) / jnp.pi - diffuse_of_cosines(cos_l, 0.0) / jnp.pi  # d is affine in k
    return diffuse, lobe, jnp.stack(d_diffuse), jnp.stack(d_lobe), d_alpha, d_grazing


def _by_region(x, labels, regions, axis):
    """Sums of ``x`` over the pixels (its ``axis``) of each albedo region: (…, R, …); per pixel
    (``regions`` None) ``x`` itself."""
    if regions is None:
        return x
    moved = jnp.moveaxis(x, axis, 0)
    return jnp.moveaxis(jax.ops.segment_sum(moved, labels, num_segments=regions), 0, axis)


def _project(values, weights, diffuse, lobe, intensities, specular, labels=None, regions=None):
    """The albedo (P, C) that minimises the weighted squared residuals for given lights and lobe
    (one value per pixel, or per region of ``labels`` (P,) in [0, ``regions``)), the residuals
    (N, P, C), the diagonal normal-equation block A (R, C) and which of its entries are lit."""
    channels = values.shape[-1]
    light, ambient = intensities[:, None, :channels], intensities[:, None, channels:]
    a = light * diffuse[..., None]  # ∂ model / ∂ albedo
    if ambient.shape[-1]:
        a = a + ambient  # a constant ambient's irradiance / π per photo and channel
    b = specular * light * lobe[..., None]  # the lobe's part
    block = _by_region(jnp.sum(weights * a * a, axis=0), labels, regions, 0)
    lit = block > UNLIT * jnp.max(block)
    numerator = _by_region(jnp.sum(weights * a * (values - b), axis=0), labels, regions, 0)
    albedo = jnp.where(lit, numerator / jnp.where(lit, block, 1.0), 0.0)
    if regions is not None:
        albedo = albedo[labels]
    return albedo, values - a * albedo - b, block, lit, a


@functools.partial(jax.jit, static_argnames=("regions",))
def objective_terms(values, weights, normals, directions, intensities, specular, log_roughness, grazing, view,
                    labels=None, regions=None):
    """½ Σ w r² at the projected albedo, and the residuals (N, P, C)."""
    diffuse, lobe = _shading_terms(normals, directions, log_roughness, view, grazing=grazing)
    _, residuals, _, _, _ = _project(values, weights, diffuse, lobe, intensities, specular, labels, regions)
    return 0.5 * jnp.sum(weights * residuals**2), residuals


@functools.partial(jax.jit, static_argnames=("regions",))
def normal_equations(values, weights, normals, directions, intensities, specular, log_roughness, grazing, view,
                     labels=None, regions=None):
    """The Gauss–Newton system of the projected problem: ½ Σ w r², the Schur complement S
    (5N + 3)², the gradient side g (5N + 3) (S δ = g is the step), the albedo (P, C) and the
    residuals (N, P, C). Parameter order: (u_i, v_i, I_i0..) per photo, k_s, log α, k (the
    diffuse term's grazing coefficient)."""
    count, pixels, channels = values.shape
    diffuse, lobe, d_diffuse, d_lobe, d_alpha, d_grazing = _shading_terms(normals, directions, log_roughness, view,
                                                                          True, grazing)
    albedo, residuals, block, lit, a = _project(values, weights, diffuse, lobe, intensities, specular, labels, regions)
    e = intensities[:, None, :channels]
    ambient = intensities.shape[1] > channels
    # The Jacobian in compact form: each residual (i, p, c) depends on its photo's two angles, on
    # I_ic and (with an ambient) T_ic of its own channel only, and on k_s and log α. Its nonzero
    # entries, (N, P, C) each: ∂/∂(u, v) = I (a ∂diffuse + k_s ∂lobe), ∂/∂I_c = a diffuse + k_s
    # lobe, ∂/∂T_c = a; ∂/∂k_s = I lobe, ∂/∂log α = I k_s ∂lobe/∂log α, ∂/∂k = I a ∂diffuse/∂k.
    # The normal equations are sums of their products (a dense (N, P, C, k) Jacobian would be
    # mostly zeros).
    columns = [e * (albedo[None] * d_diffuse[j][..., None] + specular * d_lobe[j][..., None]) for j in range(2)]
    columns.append(albedo[None] * diffuse[..., None] + specular * lobe[..., None])
    if ambient:
        columns.append(jnp.broadcast_to(albedo[None], values.shape))
    shared = [e * lobe[..., None], e * specular * d_alpha[..., None], e * albedo[None] * d_grazing[..., None]]
    m = len(columns)
    k = 2 + intensities.shape[1]
    eye = jnp.eye(channels, dtype=values.dtype)

    def per_photo(q):
        """(N, m, C) → (N, k): the angle rows summed over channels, the channel rows as they are."""
        return jnp.concatenate([jnp.sum(q[:, :2], axis=-1)] + [q[:, j] for j in range(2, m)], axis=-1)

    weighted = [weights * q for q in columns]
    gram = jnp.stack([jnp.stack([jnp.sum(weighted[i] * columns[j], axis=1) for j in range(m)], 1)
                      for i in range(m)], 1)  # (N, m, m, C)
    # The θθ block of photo i from its channel sums: angle × angle over all channels, angle ×
    # I_c / T_c per channel, and channel × channel diagonal in c.
    angle_angle = jnp.sum(gram[:, :2, :2], axis=-1)  # (N, 2, 2)
    angle_channel = jnp.concatenate([gram[:, :2, j] for j in range(2, m)], axis=-1)  # (N, 2, (m-2)C)
    channel_channel = jnp.concatenate([jnp.concatenate([gram[:, i, j][..., None] * eye for j in range(2, m)], -1)
                                       for i in range(2, m)], 1)  # (N, (m-2)C, (m-2)C)
    d_local = jnp.concatenate([jnp.concatenate([angle_angle, angle_channel], -1),
                               jnp.concatenate([jnp.swapaxes(angle_channel, 1, 2), channel_channel], -1)], 1)
    d_cross = jnp.stack([per_photo(jnp.stack([jnp.sum(w * s_, axis=1) for w in weighted], 1)) for s_ in shared],
                        -1).reshape(count * k, len(shared))
    d_shared = jnp.stack([jnp.stack([jnp.sum(weights * s1 * s2) for s2 in shared]) for s1 in shared])
    size = count * k + len(shared)
    matrix = jnp.zeros((size, size), values.dtype)
    index = (jnp.arange(count)[:, None] * k + jnp.arange(k)[None]).reshape(count, k)
    matrix = matrix.at[index[:, :, None], index[:, None, :]].set(d_local)
    matrix = matrix.at[: count * k, count * k:].set(d_cross)
    matrix = matrix.at[count * k:, : count * k].set(d_cross.T)
    matrix = matrix.at[count * k:, count * k:].set(d_shared)
    # … minus the albedo's part (B A⁻¹ Bᵀ, A diagonal): S = D − Wᵀ W, W = B A^-1/2, one row of W
    # per albedo unknown (region r, channel c): its photo i's angle columns, and I_ic, T_ic.
    scale = jnp.where(lit, jax.lax.rsqrt(jnp.where(lit, block, 1.0)), 0.0)  # (R, C)
    wa = weights * a
    cross = [_by_region(wa * q, labels, regions, 1) * scale[None] for q in columns]  # m × (N, R, C)
    cross_shared = jnp.stack([_by_region(jnp.sum(wa * s_, axis=0), labels, regions, 0) for s_ in shared],
                             -1) * scale[..., None]  # (R, C, 3)
    schur = matrix - _coupling_gram(jnp.stack(cross), cross_shared)
    gradient = jnp.concatenate([per_photo(jnp.stack([jnp.sum(w * residuals, axis=1) for w in weighted], 1)).reshape(-1),
                                jnp.stack([jnp.sum(weights * s_ * residuals) for s_ in shared])])
    return 0.5 * jnp.sum(weights * residuals**2), schur, gradient, albedo, residuals


def _coupling_gram(cross, cross_shared):
    """WᵀW of the albedo's coupling W (one row per albedo unknown (r, c); columns: each photo's
    k parameters, then the shared ones), from its nonzero entries: ``cross`` (m, N, R, C), the
    entry of photo i's column type t (the two angles, then I and, with an ambient, T) at (r, c)
    — a channel parameter I_ic' or T_ic' couples only to the rows of its channel c = c' — and
    ``cross_shared`` (R, C, S). The dense W would be (R C) × (N k + S) and mostly zeros; this is
    one batched product per channel, (m N)² R C operations instead of (N k + S)² R C."""
    types, count, _, channels = cross.shape
    k = 2 + (types - 2) * channels
    products = jnp.einsum("pirc,qjrc->pqijc", cross, cross)  # (m, m, N, N, C)
    kinds = [(slot, None) if slot < 2 else (2 + (slot - 2) // channels, (slot - 2) % channels) for slot in range(k)]
    blocks = []
    for kind_a, channel_a in kinds:
        row = []
        for kind_b, channel_b in kinds:
            h = products[kind_a, kind_b]
            if channel_a is None and channel_b is None:
                row.append(jnp.sum(h, axis=-1))
            elif channel_a is None or channel_b is None:
                row.append(h[..., channel_b if channel_a is None else channel_a])
            elif channel_a == channel_b:
                row.append(h[..., channel_a])
            else:
                row.append(jnp.zeros((count, count), cross.dtype))
        blocks.append(jnp.stack(row))
    local = jnp.stack(blocks).transpose(2, 0, 3, 1).reshape(count * k, count * k)  # (N k, N k)
    with_shared = jnp.einsum("pirc,rcs->pics", cross, cross_shared)  # (m, N, C, S)
    columns = [jnp.sum(with_shared[kind], axis=1) if channel is None else with_shared[kind][:, channel]
               for kind, channel in kinds]  # k × (N, S)
    local_shared = jnp.stack(columns, 1).reshape(count * k, -1)
    shared_shared = jnp.einsum("rcs,rct->st", cross_shared, cross_shared)
    return jnp.concatenate([jnp.concatenate([local, local_shared], 1),
                            jnp.concatenate([local_shared.T, shared_shared], 1)], 0)


@jax.jit
def damped_step(schur, gradient, hold, damping, directions, intensities, specular, log_roughness, grazing):
    """One Levenberg–Marquardt trial: (S + λ diag S) δ = g with the ``hold`` (bool, 5N + 3)
    parameters fixed, solved by lineax's Cholesky, and the parameters it leads to."""
    matrix = jnp.where(hold[:, None] | hold[None, :], 0.0, schur)
    diagonal = jnp.diag(matrix)
    matrix = matrix + jnp.diag(damping * diagonal + 1e-12 * jnp.max(diagonal) + hold.astype(matrix.dtype))
    operator = lx.MatrixLinearOperator(matrix, lx.positive_semidefinite_tag)
    step = lx.linear_solve(operator, jnp.where(hold, 0.0, gradient), lx.Cholesky(), throw=False).value
    count, channels = intensities.shape
    k = 2 + channels
    local = step[: count * k].reshape(count, k)
    return (directions_of(local[:, :2], directions), intensities + local[:, 2:], specular + step[count * k],
            log_roughness + step[count * k + 1], grazing + step[count * k + 2])


def residual_spread(values, residuals, weights, floor):
    """(N, P, C) the relative residual scale's spread s: the model's value max(0, y − r) plus
    ``floor`` × the photo's mean observed value (per channel), over its mean on the observed
    entries (so that s is 1 on average). Residuals in units of s are the model's relative
    errors, with the floor standing for the noise of the darkest pixels."""
    seen = weights > 0
    mean_value = jnp.sum(jnp.where(seen, values, 0.0), axis=1, keepdims=True) / jnp.maximum(
        jnp.sum(seen, axis=1, keepdims=True), 1)
    spread = jnp.maximum(values - residuals, 0.0) + floor * mean_value
    return spread / (jnp.sum(jnp.where(seen, spread, 0.0)) / jnp.maximum(jnp.sum(seen), 1))


def robust_scale(residuals, weights):
    """MAD_TO_SIGMA × the median |r| over the observed entries, per channel (C,)."""
    channels = residuals.shape[-1]
    flat = np.abs(residuals).reshape(-1, channels)
    seen = weights.reshape(-1, channels) > 0
    return np.array([MAD_TO_SIGMA * np.median(flat[seen[:, c], c]) for c in range(channels)])


@jax.jit
def lambertian_start(values, weights, normals):
    """Each photo's light from its own l ≤ 1 fit with a uniform albedo (:func:`first_order_fit`
    over its observed pixels): the dominant direction, and the intensity of a unit albedo under
    it; values, weights (N, P, C), normals (P, 3) → (N, 3), (N, C)."""
    model = Directional(1, "none")
    seen = jnp.all(weights > 0, axis=-1).astype(values.dtype)  # (N, P)

    def one(photo, observed):
        direction = model.initial(first_order_fit(photo, observed, normals))["directions"][0]
        cosine = jnp.maximum(normals @ direction, 0.0) / jnp.pi * observed
        return direction, (cosine @ photo) / jnp.maximum(cosine @ cosine, 1e-30)

    return jax.vmap(one)(values, seen)


def joint_fit(values, weights, normals, *, view, settings, loss_name: str = "cauchy", scale=None,
              progress=None, labels=None, regions=None) -> JointFit:
    """The joint estimate (module docstring) on ``values`` (N, P, C) with ``weights`` (N, P, C)
    (0: not observed, e.g. saturated), unit ``normals`` (P, 3) and the unit ``view`` (3,) (None:
    no lobe, k_s = 0). ``settings`` is a :class:`~invlight.photos.SpecularSettings`; ``scale`` the
    robust loss's σ in pixel units (None: estimated, ``SpecularSettings.scale_rounds``)."""
    # One BLAS thread for the dense (5N + 3)² solves (lineax's Cholesky is LAPACK's, through
    # jaxlib) and eigendecompositions (numpy's pinv): OpenBLAS's own threads made a 483² Cholesky
    # 0.24 s against 2 ms single-threaded, a pinv 2.2 s against 0.04 s, on 2 busy cores.
    with jax.enable_x64(True), threadpoolctl.threadpool_limits(1, user_api="blas"):
        return _joint_fit(values, weights, normals, view, settings, loss_name, scale, progress, labels, regions)


def _joint_fit(values, weights, normals, view, settings, loss_name, scale, progress, labels, regions):
    count, _, channels = values.shape
    grouping = {} if regions is None else {"labels": jnp.asarray(labels, jnp.int32), "regions": int(regions)}
    normal_equations_at = functools.partial(normal_equations, **grouping)
    objective_terms_at = functools.partial(objective_terms, **grouping)
    albedo_unknowns = (values.shape[1] if regions is None else int(regions)) * channels
    lobe_on = view is not None and settings.lobe == "ggx"
    view_array = jnp.asarray(view if view is not None else (0.0, 0.0, 1.0), jnp.float64)
    values, weights, normals = (jnp.asarray(a, jnp.float64) for a in (values, weights, normals))
    directions, intensities = lambertian_start(values, weights, normals)
    ambient_on = settings.ambient == "constant"
    columns = 2 * channels if ambient_on else channels
    if ambient_on:
        intensities = jnp.concatenate([intensities, jnp.zeros_like(intensities)], axis=1)
    low, high = math.log(settings.min_roughness), math.log(settings.max_roughness)
    specular = jnp.zeros(())
    log_roughness = jnp.asarray(min(max(math.log(settings.initial_roughness), low), high), jnp.float64)
    grazing_on = settings.diffuse == "fitted"
    grazing_low, grazing_high = settings.min_grazing, settings.max_grazing
    grazing = jnp.zeros((), jnp.float64)
    size = count * (2 + columns) + 3
    fixed = np.zeros(size, bool)
    if not lobe_on:
        fixed[-3:-1] = True
    if not grazing_on:
        fixed[-1] = True

    def step_round(weights_now, steps, state):
        """Up to ``steps`` damped Gauss–Newton steps at fixed weights; the accepted count."""
        nonlocal damping
        directions, intensities, specular, log_roughness, grazing = state
        accepted = 0
        for _ in range(steps):
            cost, schur, gradient, _, _ = normal_equations_at(values, weights_now, normals, directions, intensities,
                                                           specular, log_roughness, grazing, view_array)
            free = fixed.copy()
            for _attempt in range(12):
                new = damped_step(schur, gradient, jnp.asarray(free), jnp.asarray(damping, jnp.float64), directions,
                                  intensities, specular, log_roughness, grazing)
                # Bounds (k_s ≥ 0, α and k in [min, max]): a parameter that would leave them is held there.
                leaving = np.zeros(size, bool)
                if lobe_on:
                    leaving[-3] = float(new[2]) < 0.0
                    leaving[-2] = not low <= float(new[3]) <= high
                if grazing_on:
                    leaving[-1] = not grazing_low <= float(new[4]) <= grazing_high
                if leaving.any() and not (free | ~leaving).all():
                    free |= leaving
                    if leaving[-3]:
                        specular = jnp.zeros(())
                    if leaving[-2]:
                        log_roughness = jnp.asarray(np.clip(float(log_roughness), low, high), jnp.float64)
                    if leaving[-1]:
                        grazing = jnp.asarray(np.clip(float(grazing), grazing_low, grazing_high), jnp.float64)
                    continue
                trial, _ = objective_terms_at(values, weights_now, normals, *new, view_array)
                if float(trial) < float(cost):
                    directions, intensities, specular, log_roughness, grazing = new
                    damping = max(damping / 3.0, 1e-9)
                    accepted += 1
                    break
                damping *= 4.0
            else:
                break
            if float(cost - trial) <= settings.step_tolerance * float(cost):
                break
        return (directions, intensities, specular, log_roughness, grazing), accepted, schur

    damping = 1e-3
    state = (directions, intensities, specular, log_roughness, grazing)
    if lobe_on:
        # The lobe's start: k_s by linear least squares at the start's lights for each roughness of
        # a coarse grid, the best kept (at k_s = 0 the roughness has no gradient).
        best = None
        for alpha in np.geomspace(settings.min_roughness, settings.max_roughness, 5)[1:]:
            log_alpha = jnp.asarray(math.log(alpha), jnp.float64)
            _, residuals = objective_terms_at(values, weights, normals, directions, intensities, jnp.zeros(()), log_alpha,
                                              grazing, view_array)
            # The residual is affine in k_s (the albedo projected out): r(k_s) = r(0) − k_s (r(0) − r(1)).
            _, with_lobe = objective_terms_at(values, weights, normals, directions, intensities, jnp.ones(()), log_alpha,
                                              grazing, view_array)
            column = residuals - with_lobe  # the projected lobe column for k_s = 1
            k_s = max(float(jnp.sum(weights * column * residuals) / jnp.maximum(jnp.sum(weights * column**2), 1e-30)),
                      0.0)
            cost, _ = objective_terms_at(values, weights, normals, directions, intensities, jnp.asarray(k_s, jnp.float64),
                                         log_alpha, grazing, view_array)
            if best is None or float(cost) < best[0]:
                best = (float(cost), k_s, log_alpha)
        state = (directions, intensities, jnp.asarray(best[1], jnp.float64), best[2], grazing)
    state, steps, _ = step_round(weights, settings.first_steps, state)
    cost, residuals = objective_terms_at(values, weights, normals, *state, view_array)
    objective = [float(cost)]
    messages = []
    rounds, converged = 0, False
    sigma = robust_scale(np.asarray(residuals), np.asarray(weights))
    robust = loss_name if loss_name in ("huber", "cauchy") else "none"
    spread = jnp.ones(())
    for rounds in range(1, settings.rounds + 1 if robust != "none" else 1):
        if settings.residual_scale == "relative":
            spread = residual_spread(values, residuals, weights, settings.relative_floor)
        if scale is not None:
            sigma = np.full(channels, float(scale))
        elif rounds <= settings.scale_rounds:
            # The residual scale from the least-squares residuals, re-estimated after the first
            # robust round, then held (as invlight.fit's robust fits): a scale that kept shrinking
            # with the fit would discount the highlights the lobe does not fit exactly.
            sigma = robust_scale(np.asarray(residuals / spread), np.asarray(weights))
        weights_now = weights * robust_weights(residuals / spread, jnp.asarray(sigma), robust) / spread**2
        before = robust_objective(residuals / spread, weights, sigma, robust)
        previous = state[0]
        state, accepted, schur = step_round(weights_now, settings.round_steps, state)
        steps += accepted
        # The albedo projected at this round's weights: the reweighted objective majorises the
        # robust one there, so a round's steps cannot raise it unless the steps failed.
        _, residuals = objective_terms_at(values, weights_now, normals, *state, view_array)
        after = robust_objective(residuals / spread, weights, sigma, robust)
        objective.append(after)
        if after > before * (1.0 + 1e-9):
            messages.append(f"round {rounds} raised the robust objective ({before:.6g} → {after:.6g})")
        moves = angles_degrees(np.asarray(previous), np.asarray(state[0]))
        if rounds <= settings.scale_rounds:
            # The tolerance's standard errors, from the rounds whose scale is re-estimated; then
            # held, as the scale is (they change little between rounds, and each costs an
            # eigendecomposition of S).
            errors = direction_errors(covariance_of(schur, weights_now, residuals, fixed, albedo_unknowns),
                                      count, columns)
        change = float(np.max(moves))
        if progress is not None:
            progress(rounds, settings.rounds, change)
        if np.all(moves < np.maximum(settings.tolerance * errors, settings.tolerance_floor)):
            converged = True
            break
    if robust == "none":
        converged = True
    directions, intensities, specular, log_roughness, grazing = state
    if robust == "none":
        _, schur, _, _, residuals = normal_equations_at(values, weights, normals, *state, view_array)
        covariance = covariance_of(schur, weights, residuals, fixed, albedo_unknowns)
    else:
        # An M-estimator's covariance (Huber 1981, eq 7.6.4): σ² E[ψ²] / E[ψ']² (JᵀJ)⁻¹, the
        # Gauss–Newton matrix of the plain residuals (the albedo projected out), ψ in units of σ.
        # With a relative residual scale, of the residuals in units of their spread s (weights w / s²).
        _, schur, _, _, plain = normal_equations_at(values, weights / spread**2, normals, *state, view_array)
        covariance = covariance_of(schur, weights, plain, fixed, albedo_unknowns,
                                   inflation=m_estimator_inflation(residuals / spread, weights, sigma, robust))
    variances = np.diag(covariance)
    k = 2 + columns
    local = variances[: count * k].reshape(count, k)
    roughness = float(np.exp(log_roughness))
    message = ("converged" if converged else f"stopped after {rounds} rounds (a direction still moved by "
               f"{change:.3g} degrees in the last)") + ("; " + "; ".join(messages) if messages else "")
    columns_found = np.asarray(intensities)
    return JointFit(
        directions=np.asarray(directions), intensities=columns_found[:, :channels], specular=float(specular),
        roughness=roughness, direction_errors=direction_errors(covariance, count, columns),
        intensity_errors=np.sqrt(local[:, 2:2 + channels]), specular_error=float(np.sqrt(variances[-3])),
        roughness_error=float(roughness * np.sqrt(variances[-2])), grazing=float(grazing),
        grazing_error=float(np.sqrt(variances[-1])), covariance=covariance, objective=tuple(objective),
        rounds=int(rounds), converged=bool(converged), steps=int(steps), sigma=np.asarray(sigma), message=message,
        ambient=columns_found[:, channels:] if ambient_on else None,
        ambient_errors=np.sqrt(local[:, 2 + channels:]) if ambient_on else None)


def covariance_of(schur, weights, residuals, fixed, albedo_unknowns, inflation=None):
    """σ̂² S⁺ over the free parameters (zero rows and columns for the ``fixed`` ones): σ̂² the
    weighted residual variance over the degrees of freedom left after the albedo's
    ``albedo_unknowns`` and the free parameters, or ``inflation`` (an M-estimator's σ² E[ψ²]/E[ψ']²,
    :func:`m_estimator_inflation`) times the same degrees-of-freedom correction."""
    schur, weights, residuals = (np.asarray(a) for a in (schur, weights, residuals))
    keep = ~fixed
    observed = float(np.sum(weights > 0))
    freedom = max(observed - albedo_unknowns - int(keep.sum()), 1.0)
    if inflation is None:
        variance = float(np.sum(weights * residuals**2)) / freedom
    else:
        variance = inflation * observed / freedom
    covariance = np.zeros_like(schur)
    covariance[np.ix_(keep, keep)] = np.linalg.pinv(schur[np.ix_(keep, keep)], hermitian=True) * variance
    return covariance


def m_estimator_inflation(residuals, weights, sigma, robust):
    """σ² mean(ψ(u)²) / mean(ψ'(u))² over the observed entries, u = r/σ per channel: the variance
    factor of an M-estimator (1 for least squares and Gaussian residuals)."""
    seen = np.asarray(weights) > 0
    sigma = np.broadcast_to(np.asarray(sigma), np.shape(residuals))
    u = (np.asarray(residuals) / sigma)[seen]
    scale = sigma[seen]
    if robust == "cauchy":
        t = (u / CAUCHY_TUNING) ** 2
        psi, slope = u / (1.0 + t), (1.0 - t) / (1.0 + t) ** 2
    else:
        psi, slope = np.clip(u, -HUBER_TUNING, HUBER_TUNING), (np.abs(u) <= HUBER_TUNING).astype(float)
    return float(np.mean((scale * psi) ** 2) / max(np.mean(slope), 1e-12) ** 2)


def direction_errors(covariance, count, columns):
    """(N,) degrees: √(var u + var v) of each photo's two tangent angles (``columns`` intensity
    and ambient parameters per photo after them)."""
    local = np.diag(covariance)[: count * (2 + columns)].reshape(count, 2 + columns)
    return np.degrees(np.sqrt(np.maximum(local[:, 0] + local[:, 1], 0.0)))


def angles_degrees(a, b):
    """Degrees between the unit vectors of ``a`` and ``b`` (..., 3) (atan2: exact near 0)."""
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


def robust_objective(residuals, weights, sigma, robust):
    """Σ w ρ(r) of the loss at scale ``sigma`` (C,): r²/2, Huber's or Cauchy's (invlight.fit's constants)."""
    r = np.asarray(residuals) / np.asarray(sigma)
    w = np.asarray(weights)
    if robust == "cauchy":
        c = CAUCHY_TUNING
        rho = 0.5 * c * c * np.log1p((r / c) ** 2)
    elif robust == "huber":
        c = HUBER_TUNING
        rho = np.where(np.abs(r) <= c, 0.5 * r * r, c * np.abs(r) - 0.5 * c * c)
    else:
        rho = 0.5 * r * r
    return float(np.sum(w * rho * np.asarray(sigma) ** 2))


@jax.jit
def shading_terms(normals, directions, view, roughness, grazing=0.0):
    """The diffuse term cos⁺ (1 + k (1 − cos⁺)⁵)/π (k = ``grazing``) and the lobe f, both (N, P),
    of unit ``normals`` (P, 3) under each of the ``directions`` (N, 3)."""
    return _shading_terms(normals, directions, jnp.log(roughness), view, grazing=grazing)


@functools.partial(jax.jit, static_argnums=(7, 8, 9))
def _albedo_iterations(values, weights, diffuse, lobe, intensities, specular, sigma, iterations, robust,
                       relative_floor=None):
    weights_now = weights
    for _ in range(iterations):
        albedo, residuals, _, lit, _ = _project(values, weights_now, diffuse, lobe, intensities, specular)
        if robust != "none":
            if relative_floor is None:
                weights_now = weights * robust_weights(residuals, sigma, robust)
            else:
                # The fit's relative residual scale: residuals in units of their spread s, weights w / s².
                spread = residual_spread(values, residuals, weights, relative_floor)
                weights_now = weights * robust_weights(residuals / spread, sigma, robust) / spread**2
    return albedo, lit, jnp.sum((weights[..., 0] > 0) & (diffuse > 1e-3), axis=0)


def albedo_map(values, weights, normals, fit: JointFit, *, view, robust: str, min_observations: int,
               relative_floor=None):
    """The albedo (P, C) of every pixel given the fitted lights and lobe, by a few reweighted
    closed-form steps (the fit's loss at its final scale; with ``relative_floor``, on the
    residuals in units of the relative scale's spread, as ``SpecularSettings(residual_scale=
    "relative")`` fits them), and which pixels have one (P,): at least ``min_observations``
    observed photos light them."""
    with jax.enable_x64(True):
        values, weights, normals = (jnp.asarray(a, jnp.float64) for a in (values, weights, normals))
        directions = jnp.asarray(fit.directions)
        view_array = jnp.asarray(view if view is not None else (0.0, 0.0, 1.0), jnp.float64)
        diffuse, lobe = shading_terms(normals, directions, view_array, jnp.asarray(fit.roughness),
                                      jnp.asarray(fit.grazing))
        albedo, lit, observations = _albedo_iterations(values, weights, diffuse, lobe, jnp.asarray(fit.light_columns),
                                                       jnp.asarray(fit.specular), jnp.asarray(fit.sigma),
                                                       3 if robust != "none" else 1, robust, relative_floor)
        known = np.asarray(jnp.all(lit, axis=-1) & (observations >= min_observations))
        return np.asarray(albedo), known


@dataclasses.dataclass(frozen=True)
class Reflectance:
    """The surface part of a joint estimate (:attr:`AlbedoResult.reflectance`).

    Attributes
    ----------
    model : GGX
        The reflectance model (its ``view``); ``lobe="none"`` or no view: k_s = 0.
    specular, roughness : float
        The lobe's specular albedo k_s (relative to the albedo map's scale) and GGX roughness α.
    specular_error, roughness_error : float
        Their standard errors.
    grazing, grazing_error : float
        The diffuse term's grazing coefficient k (pixel = I [a cos⁺ (1 + k (1 − cos⁺)⁵)/π + k_s f]:
        0 Lambert's, < 0 darker towards the shadow edge (a glazed or smooth dielectric surface),
        > 0 brighter (a rough one); :func:`invlight.lights.diffuse_of_cosines`) and its standard
        error (0 when held: ``SpecularSettings.diffuse``).
    objective : tuple of float
        The objective after each round (round 0: least squares; then the robust loss's).
    rounds, steps : int
        Reweighted rounds and Gauss–Newton steps run.
    converged : bool
    robust : str
        The loss: "cauchy", "huber" or "none".
    robust_scale : (C,) float
        Its residual scale in the last round (pixel units).
    pixels : int
        Pixels the lights and lobe were solved on (``SpecularSettings.solve_pixels``).
    message : str
        How the fit ended (and any round that did not lower its objective).
    """

    model: object
    specular: float
    roughness: float
    specular_error: float
    roughness_error: float
    objective: tuple
    rounds: int
    steps: int
    converged: bool
    robust: str
    robust_scale: np.ndarray
    pixels: int
    message: str
    grazing: float = 0.0
    grazing_error: float = 0.0


@jax.jit
def _light_statistics(values, weights, normals, directions, intensities, specular, roughness, grazing, blocks, view):
    """Each photo's SH projection (N, 9, C) and its standard errors by the delta method through
    the photo's (u, v, I[, T]) covariance block, the residuals' RMS and mean value (N, C), pixels used (N,)."""
    count, _, channels = values.shape
    ambient = intensities.shape[1] > channels
    model = Directional(1, "constant" if ambient else "none")

    def coefficients(direction, local):
        return model.sh_coefficients({"directions": directions_of(local[None, :2], direction[None]),
                                      "intensities": local[None, 2:2 + channels],
                                      "ambient": local[None, 2 + channels:] / Y00})

    local = jnp.concatenate([jnp.zeros((count, 2)), intensities], axis=1)
    coeffs = jax.vmap(coefficients)(directions, local)  # (N, 9, C)
    jacobian = jax.vmap(jax.jacfwd(lambda d, x: coefficients(d, x).reshape(-1), argnums=1))(directions, local)
    coeff_errors = jnp.sqrt(jnp.maximum(jnp.einsum("nip,npq,niq->ni", jacobian, blocks, jacobian),
                                        0.0)).reshape(coeffs.shape)
    diffuse, lobe = shading_terms(normals, directions, view, roughness, grazing)
    _, residuals, _, _, _ = _project(values, weights, diffuse, lobe, intensities, specular)
    seen = weights > 0
    used = jnp.maximum(jnp.sum(seen, axis=1), 1)
    rms = jnp.sqrt(jnp.sum(jnp.where(seen, residuals**2, 0.0), axis=1) / used)
    mean_value = jnp.sum(jnp.where(seen, values, 0.0), axis=1) / used
    return coeffs, coeff_errors, rms, mean_value, jnp.sum(jnp.all(seen, axis=-1), axis=1)


def lighting_result(fit: JointFit, values, weights, normals, *, robust: str, view):
    """The lights of ``fit`` as one batched :class:`~invlight.fit.FitResult` (leading N) of
    ``Directional(1, "none")`` (``"constant"`` when an ambient was fitted: its A_00 = T / Y_00): what
    a per-photo fit returns, so that files and reports are the same."""
    count, _, channels = values.shape
    k = 2 + fit.light_columns.shape[1]
    blocks = np.stack([fit.covariance[i * k:(i + 1) * k, i * k:(i + 1) * k] for i in range(count)])
    with jax.enable_x64(True):
        view_array = jnp.asarray(view if view is not None else (0.0, 0.0, 1.0), jnp.float64)
        coeffs, coeff_errors, rms, mean_value, used = _light_statistics(
            *(jnp.asarray(a, jnp.float64) for a in (values, weights, normals, fit.directions, fit.light_columns,
                                                     fit.specular, fit.roughness, fit.grazing, blocks)), view_array)
        status = jax.vmap(lambda _: FitStatus.successful)(jnp.arange(count))
        model = Directional(1, "none" if fit.ambient is None else "constant")
        no_ambient = np.zeros((count, 0, channels), np.float32)
        return FitResult(
            coeffs=np.asarray(coeffs, np.float32), standard_errors=np.asarray(coeff_errors, np.float32),
            model_parameters={"directions": fit.directions[:, None, :].astype(np.float32),
                              "intensities": fit.intensities[:, None, :].astype(np.float32),
                              "ambient": no_ambient if fit.ambient is None
                              else (fit.ambient[:, None, :] / Y00).astype(np.float32)},
            model_errors={"directions": fit.direction_errors[:, None].astype(np.float32),
                          "intensities": fit.intensity_errors[:, None, :].astype(np.float32),
                          "ambient": no_ambient if fit.ambient is None
                          else (fit.ambient_errors[:, None, :] / Y00).astype(np.float32)},
            model=model, success=np.ones(count, bool), result=status, iterations=np.full(count, fit.steps, np.int32),
            pixels_used=np.asarray(used, np.int32),
            rms=np.asarray(rms, np.float32), mean_value=np.asarray(mean_value, np.float32),
            robust_scale=np.tile(np.asarray(fit.sigma, np.float32), (count, 1)),
            fallback=np.zeros(count, np.int32), robust=robust, scale_ambiguous=True)


def albedo_segments(values, weights, normals, index, shape, segments, sample):
    """The albedo regions of the light solve: (labels (S,), R) for the ``sample`` pixels, or
    (None, None) per pixel (``segments`` 0). The regions are SLIC superpixels (scikit-image) of
    a first albedo estimate (the Lambertian start's lights, each pixel's closed form)."""
    if segments == 0:
        return None, None
    if segments == 1:
        return np.zeros(sample.size, np.int32), 1
    import skimage.segmentation

    with jax.enable_x64(True):
        v, w, n = (jnp.asarray(a, jnp.float64) for a in (values, weights, normals))
        directions, intensities = lambertian_start(v, w, n)
        diffuse, _ = shading_terms(n, directions, jnp.asarray((0.0, 0.0, 1.0)), jnp.asarray(0.1), jnp.zeros(()))
        albedo, lit, _ = _albedo_iterations(v, w, diffuse, jnp.zeros_like(diffuse), intensities, jnp.zeros(()),
                                            jnp.ones(v.shape[-1]), 1, "none")
    albedo = np.asarray(albedo)
    height, width = shape
    image = np.zeros((height * width, albedo.shape[-1]))
    image[index] = albedo / max(float(np.mean(albedo[np.all(np.asarray(lit), axis=-1)])), 1e-30)
    inside = np.zeros(height * width, bool)
    inside[index] = True
    labels = skimage.segmentation.slic(image.reshape(height, width, -1), n_segments=segments, compactness=0.1,
                                       mask=inside.reshape(height, width), channel_axis=-1, start_label=0,
                                       enforce_connectivity=True)
    chosen = labels.reshape(-1)[index[sample]]
    _, relabelled = np.unique(chosen, return_inverse=True)
    return relabelled.astype(np.int32), int(relabelled.max()) + 1


def estimate_joint(images, normals, *, mask, saturated, loss, settings):
    """:func:`invlight.photos.estimate_albedo` by the joint estimator: an
    :class:`~invlight.photos.AlbedoResult` whose ``reflectance`` is set."""
    images = np.asarray(images)
    count, height, width, channels = images.shape
    weights = np.asarray(used_pixels(normals, mask=mask, saturated=saturated, count=count)).reshape(count, -1)
    used = weights.any(axis=0)
    index = np.flatnonzero(used)
    values = images.reshape(count, -1, channels)[:, index].astype(np.float64)
    weights = weights[:, index]
    if not np.all(np.isfinite(values[weights])):
        raise InvlightError(f"estimate_albedo: {int(np.sum(~np.isfinite(values[weights])))} used pixel values are "
                            "NaN or Inf")
    values = np.where(weights[..., None], values, 0.0)
    n = np.asarray(normals).reshape(-1, 3)[index].astype(np.float64)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    observed = np.broadcast_to(weights[..., None], values.shape).astype(np.float64)
    per_photo = weights.sum(axis=1)
    if np.any(per_photo < 8):
        bad = np.flatnonzero(per_photo < 8)
        raise InvlightError(f"estimate_albedo: image(s) {bad.tolist()} have fewer than 8 usable pixels (every pixel "
                            "saturated, masked out or without a normal): a light needs more")
    specular = settings.specular
    sample = np.unique(np.linspace(0, index.size - 1, min(index.size, specular.solve_pixels)).round().astype(int))
    view = settings.view_vector
    robust = specular.loss if loss is None else loss.name
    labels, regions = albedo_segments(values, observed, n, index, (height, width), specular.segments, sample)
    fit = joint_fit(values[:, sample], observed[:, sample], n[sample], view=view, settings=specular,
                    loss_name=robust, scale=None if loss is None else loss.scale, labels=labels, regions=regions)
    relative_floor = specular.relative_floor if specular.residual_scale == "relative" else None
    albedo, known = albedo_map(values, observed, n, fit, view=view, robust=robust, relative_floor=relative_floor,
                               min_observations=min(settings.min_observations, count))
    if not np.any(known):
        raise InvlightError("estimate_albedo: no pixel has an albedo estimate (none is lit and unsaturated in "
                            f"{min(settings.min_observations, count)} photos: AlbedoSettings min_observations)")
    # The overall scale: mean albedo 1 over the estimated pixels and channels (intensities × t, k_s / t).
    scale = float(np.mean(albedo[known]))
    albedo = np.where(known[:, None], albedo / scale, 0.0)
    if fit.ambient is not None:
        fit = dataclasses.replace(fit, ambient=fit.ambient * scale, ambient_errors=fit.ambient_errors * scale)
    fit = dataclasses.replace(fit, intensities=fit.intensities * scale, intensity_errors=fit.intensity_errors * scale,
                              specular=fit.specular / scale, specular_error=fit.specular_error / scale)
    lighting = lighting_result(fit, values[:, sample], observed[:, sample], n[sample], robust=robust, view=view)
    full = np.zeros((height * width, channels))
    full[index] = albedo
    estimated = np.zeros(height * width, bool)
    estimated[index] = known
    model = GGX(1, tuple(view) if view is not None else (0.0, 0.0, 1.0))
    reflectance = Reflectance(
        model=model, specular=fit.specular, roughness=fit.roughness, specular_error=fit.specular_error,
        roughness_error=fit.roughness_error, objective=fit.objective, rounds=fit.rounds, steps=fit.steps,
        converged=fit.converged, robust=robust, robust_scale=fit.sigma, pixels=int(sample.size),
        grazing=fit.grazing, grazing_error=fit.grazing_error,
        message=fit.message if view is not None else fit.message + "; no view direction given: no specular lobe")
    return AlbedoResult(lighting=lighting, albedo=full.reshape(height, width, channels),
                        used=estimated.reshape(height, width), unestimated=int(np.sum(~known)), rounds=fit.rounds,
                        change=float("nan"), converged=fit.converged, gauge_order=0, regions=None, highlights=None,
                        region_count=0, region_misfits=(), scale="mean albedo over the estimated pixels and channels = 1",
                        reflectance=reflectance)
