"""Shading-based depth refinement: a coarse depth map and photos of its view give back fine shape.

The objective of :class:`~invlight.refine.RefineSettings` is minimised over the depth of the
valid pixels by Levenberg–Marquardt on its residuals (LSMR inside each step, lineax) or by L-BFGS
(optimistix), ``RefineSettings.solver``, one compiled step at a time (so that a caller can show
progress). In the bilevel form the lighting of each photo is ``fit_lighting(images, n(d),
per_image=True).coeffs`` inside the objective, and its gradient w.r.t. the depth comes through
the fit (its normal equations' implicit adjoint) and through :func:`invlight.capture.surface_normals`,
the finite-difference rule ``invlight normals --depth`` uses.
"""

from __future__ import annotations

import math
from typing import Callable, NamedTuple, Optional

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import lineax as lx
import optimistix as optx

from invlight.capture import surface_normals
from invlight.errors import InvlightError, describe_shape
from invlight.fit import FitThresholds, LeastSquares, Ridge, Solver, fit_lighting
from invlight.irradiance import shade
from invlight.photos import estimate_albedo
from invlight.refine._settings import RefineSettings
from invlight.refine._views import depth_view

__all__ = ["RefineProblem", "RefineResult", "refine_problem", "refine_depth"]


class RefineResult(NamedTuple):
    """The outcome of :func:`refine_depth`.

    Attributes
    ----------
    depth : (H, W) float32
        The refined depth at the valid pixels, the input elsewhere (holes as they were).
    normals : (H, W, 3) float32
        The refined depth's normals (:func:`invlight.capture.surface_normals`), OpenCV camera
        frame (a posed camera's world frame), (0, 0, 0) off ``mask``.
    mask : (H, W) bool
        The pixels with a normal (and so in the data term).
    initial_normals : (H, W, 3) float32
        The input depth's normals, the same rule.
    coeffs : (N, 9, C) float32
        Each photo's lighting, radiance SH, in the frame of the normals: fitted from the refined
        normals (both methods).
    albedo : float or (H, W, C) float32
        The albedo used (``albedo="estimate"``: the profiled albedo at the refined normals and lighting).
    objective : (K,) float64
        The objective after each accepted step, the initial value first.
    steps : int
        Solver steps (L-BFGS: objective and gradient evaluations; Levenberg–Marquardt: damped
        Gauss–Newton steps, accepted or not), over all rounds.
    success : bool
        The solve met its tolerances before ``max_steps``.
    message : str
        How the solve ended.
    """

    depth: np.ndarray
    normals: np.ndarray
    mask: np.ndarray
    initial_normals: np.ndarray
    coeffs: np.ndarray
    albedo: object
    objective: np.ndarray
    steps: int
    success: bool
    message: str


def _robust_residual(loss: str, scale: float, r):
    """The residual whose half square is the loss ρ(r) of the relative residual r: r itself
    (least squares), or r·√(2ρ(r)/r²) (Huber, Cauchy; ½ r² near 0, so that ratio → 1 there)."""
    if loss == "least-squares":
        return r
    square = r * r
    small = square < 1e-12
    safe = jnp.where(small, 1.0, square)
    if loss == "huber":
        size = jnp.sqrt(safe)
        rho = jnp.where(size <= scale, 0.5 * safe, scale * (size - 0.5 * scale))
    else:
        rho = 0.5 * scale * scale * jnp.log1p(safe / (scale * scale))
    return r * jnp.where(small, 1.0, jnp.sqrt(2 * rho / safe))


class RefineProblem(eqx.Module):
    """The refinement objective of one view, its arrays as a pytree (``jax.jit``-able methods).

    Built by :func:`refine_problem`. ``objective(depth)`` takes a full (H, W) depth map (only the
    valid pixels count); ``value(x)`` the same over x, the (V,) offsets of the valid pixels'
    depths from the input, in pixel footprints (what the solver moves).
    """

    images: jax.Array  # (N, H, W, C), 0 where unused
    used: jax.Array  # (N, H, W) bool: the data term's pixels
    albedo: object  # float or (H, W, C)
    depth0: jax.Array  # (H, W), 0 at holes
    valid: jax.Array  # (H, W) bool: pixels with a depth
    rows: jax.Array  # (V,) the valid pixels
    columns: jax.Array
    footprint: jax.Array  # (V,) depth units per footprint
    base: jax.Array  # (H, W, 3)
    slope: jax.Array
    directions: jax.Array
    laplacian_ok: jax.Array  # (H, W) bool: all four neighbours valid
    laplacian_footprint: jax.Array  # (H, W), 1 where not laplacian_ok
    scale: jax.Array  # the mean used pixel value
    blur_kernel: Optional[jax.Array]  # (K,): the depth camera's Gaussian (settings.depth_blur), or None
    blur_weight: Optional[jax.Array]  # (H, W): the blur of the valid pixels' indicator (the normalisation)
    fixed_coeffs: Optional[jax.Array]  # (N, 9, C): the alternating method's lighting
    settings: RefineSettings = eqx.field(static=True)
    profiled: bool = eqx.field(static=True, default=False)  # albedo="estimate": the data term's albedo per pixel

    def depth(self, x):
        """(H, W) the depth map of the offsets x (V,)."""
        return self.depth0.at[self.rows, self.columns].add(x * self.footprint)

    def offsets(self, depth):
        """(V,) the offsets of a full depth map."""
        return (depth[self.rows, self.columns] - self.depth0[self.rows, self.columns]) / self.footprint

    def normals(self, depth):
        """(H, W, 3) the normals of a depth map, (0, 0, 0) where the input's have none."""
        points = self.base + depth[..., None] * self.slope
        normals, _ = surface_normals(points, self.valid, self.directions)
        return jnp.where(jnp.any(self.used, axis=0)[..., None], normals, 0.0)

    def lighting(self, normals):
        """(N, 9, C) each photo's least-squares lighting for these normals."""
        priors = (Ridge(self.settings.ridge),) if self.settings.ridge > 0 else ()
        # The design-matrix solver at every size: differentiable in float32 through either solver
        # (tests/test_fit_summed_gradient.py), but inside this objective the design's is the faster,
        # of the value and more so of the gradient (12 photos of 128²: 0.15 s and 0.70 s for value and
        # value-and-gradient against the summed solver's 0.31 s and 1.62 s; at 512² the summed one's
        # gradient cost 14 evaluations). The answer is the same to rounding (FitThresholds).
        solver = Solver(throw=False, thresholds=FitThresholds(summed_pixels=2 ** 62))
        fit = fit_lighting(self.images, normals, albedo=self.albedo, per_image=True, mask=self.used,
                           loss=LeastSquares(), priors=priors, solver=solver)
        return fit.coeffs

    def shading(self, coeffs, normals):
        """(N, H, W, C) the predicted photos: albedo · E_L(n)/π per photo. With a profiled albedo
        (``albedo="estimate"``) the albedo of each pixel and channel is the least-squares one of
        its used photos for this shading, Σ_i v_i E_i / Σ_i E_i² (so the data term sees only how
        the photos' shading varies from photo to photo, not a painted pattern's brightness)."""
        if not self.profiled:
            return jax.vmap(lambda c: shade(c, normals, albedo=self.albedo))(coeffs)
        white = jax.vmap(lambda c: shade(c, normals))(coeffs)
        return white * self._albedo_of(white)[None]

    def profile_albedo(self, coeffs, normals):
        """(H, W, C) the least-squares albedo of each pixel for the lighting ``coeffs`` (profiled
        albedo), the fixed albedo where no photo's shading is positive."""
        return self._albedo_of(jax.vmap(lambda c: shade(c, normals))(coeffs))

    def _albedo_of(self, white):
        """:meth:`profile_albedo` of the photos' shading at albedo 1, ``white`` (N, H, W, C)."""
        used = self.used[..., None]
        numerator = jnp.sum(jnp.where(used, self.images * white, 0.0), axis=0)
        denominator = jnp.sum(jnp.where(used, white * white, 0.0), axis=0)
        fallback = jnp.broadcast_to(jnp.asarray(self.albedo, numerator.dtype), numerator.shape)
        ok = denominator > 1e-6 * jnp.max(denominator)
        return jnp.where(ok, numerator / jnp.where(ok, denominator, 1.0), fallback)

    def residuals(self, x):
        """The objective's residuals at offsets x (V,): ``value(x) = ½ Σ residuals²`` (a tuple:
        the data term's (N, H, W, C), the depth term's (V,), the smoothness term's (H, W))."""
        settings = self.settings
        depth = self.depth(x)
        normals = self.normals(depth)
        coeffs = self.fixed_coeffs if self.fixed_coeffs is not None else self.lighting(normals)
        shading = self.shading(coeffs, normals)
        residual = jnp.where(self.used[..., None], (self.images - shading) / self.scale, 0.0)
        # Summed over the pixels (and averaged over photos and channels per pixel), so that the
        # gradient per pixel does not shrink with the image size (the solver's tolerances).
        weight = 1.0 / math.sqrt(self.images.shape[0] * self.images.shape[-1])
        data = weight * _robust_residual(settings.loss, settings.loss_scale, residual)
        if self.blur_kernel is None:
            prior = math.sqrt(2 * settings.depth_weight) * x
        else:  # the camera's view of this depth, G ∗ d over the valid pixels, against the measured depth
            inside = jnp.where(self.valid, depth, 0.0)
            seen = _blurred(inside, self.blur_kernel) / self.blur_weight
            prior = (math.sqrt(2 * settings.depth_weight) * (seen - self.depth0)[self.rows, self.columns]
                     / self.footprint)
        padded = jnp.pad(depth, 1, mode="edge")
        laplacian = (padded[:-2, 1:-1] + padded[2:, 1:-1] + padded[1:-1, :-2] + padded[1:-1, 2:] - 4 * depth)
        smooth = math.sqrt(2 * settings.smooth_weight) * jnp.where(self.laplacian_ok,
                                                                   laplacian / self.laplacian_footprint, 0.0)
        return data, prior, smooth

    def value(self, x):
        """The objective at offsets x (V,): a scalar, ½ Σ residuals²."""
        return 0.5 * sum(jnp.sum(r * r) for r in self.residuals(x))

    def levels(self):
        """The (h, w) grids of the hierarchical basis the solver moves: the image's, then halved
        while both sides stay ≥ 4 pixels, at most ``settings.levels`` of them."""
        shapes, (height, width) = [], self.valid.shape
        while min(height, width) >= 4 and len(shapes) < self.settings.levels:
            shapes.append((height, width))
            height, width = (height + 1) // 2, (width + 1) // 2
        return shapes or [self.valid.shape]

    def combine(self, coefficients):
        """(V,) the offsets of a hierarchical basis' coefficients (a tuple of (h, w) grids, each
        bilinearly upsampled to the image and summed): Szeliski's preconditioner (1990), which
        lets a gradient step move smooth shape as easily as fine detail."""
        full = sum(jax.image.resize(grid, self.valid.shape, "linear") for grid in coefficients)
        return full[self.rows, self.columns]

    def objective(self, depth):
        """The objective of a full (H, W) depth map (only its valid pixels count): a scalar."""
        return self.value(self.offsets(depth))


def _images(images) -> np.ndarray:
    images = np.asarray(images)
    if not np.issubdtype(images.dtype, np.floating):
        raise InvlightError(f"images must be linear float values; got dtype {images.dtype} (decode them first)")
    if images.ndim == 2:
        images = images[None, ..., None]
    elif images.ndim == 3:
        images = images[None]
    if images.ndim != 4:
        raise InvlightError(f"images must have shape (H, W), (H, W, C) or (N, H, W, C); got {describe_shape(images.shape)}")
    return images


def _gaussian_kernel(sigma: float) -> np.ndarray:
    """The 1-D Gaussian of σ pixels, to ±4σ, summing to 1."""
    offsets = np.arange(-math.ceil(4 * sigma), math.ceil(4 * sigma) + 1)
    kernel = np.exp(-0.5 * (offsets / sigma) ** 2)
    return kernel / kernel.sum()


def _blurred(image, kernel):
    """(H, W) ``image`` convolved with the separable ``kernel`` (K,) along both axes, zero beyond
    the edges (``lax.conv``: O(H W K), differentiable)."""
    size = kernel.shape[0]
    out = image[None, None]
    for shape in ((size, 1), (1, size)):
        out = jax.lax.conv_general_dilated(out, kernel.reshape((1, 1) + shape), (1, 1), "SAME")
    return out[0, 0]


def refine_problem(images, depth, *, intrinsics=None, orthographic=None, mask=None, saturated=None, albedo=1.0,
                   settings: RefineSettings = RefineSettings()) -> RefineProblem:
    """The refinement objective of a view, checked and laid out (what :func:`refine_depth` minimises).

    Parameters
    ----------
    images : (H, W), (H, W, C) or (N, H, W, C) float
        Linear photos of one view, each under its own lighting (docs/conventions.md).
    depth : (H, W) float
        z-depth along the optical axis; 0, negative, NaN or Inf are holes.
    intrinsics, orthographic : keyword-only
        The view, exactly one: (fx, fy, cx, cy) (or a :class:`~invlight.cameras.PinholeCamera`)
        or the pixel size (:func:`invlight.refine.depth_view`).
    mask : (H, W) bool, keyword-only, optional
        Pixels to refine (True); holes are left out regardless.
    saturated : (H, W) or (N, H, W) bool, keyword-only, optional
        Clipped pixels, left out of that photo's data term and fit.
    albedo : float, (C,), (H, W[, C]) float or "estimate", keyword-only
        Known albedo, or "estimate" (N ≥ 2 photos): in the data term each pixel's least-squares
        albedo of the current shading (profiled, :meth:`RefineProblem.shading`); the lighting fits
        use one map, :func:`invlight.photos.estimate_albedo` at the initial normals.
    settings : RefineSettings, keyword-only

    Returns
    -------
    RefineProblem

    Raises
    ------
    InvlightError
        A depth of another size than the photos, no valid depth, a bad view (see
        :func:`depth_view`), no pixel with a normal, non-finite used pixel values.
    """
    if not isinstance(settings, RefineSettings):
        raise InvlightError(f"settings must be a RefineSettings; got {type(settings).__name__}")
    images = _images(images)
    count, height, width, channels = images.shape
    depth = np.asarray(depth)
    if depth.ndim == 3 and depth.shape[-1] == 1:
        depth = depth[..., 0]
    if depth.ndim != 2 or not np.issubdtype(depth.dtype, np.number):
        raise InvlightError(f"depth must be an (H, W) array of numbers; got {describe_shape(depth.shape)} {depth.dtype}")
    if depth.shape != (height, width):
        raise InvlightError(f"the depth map is {depth.shape[1]}x{depth.shape[0]} but the photos are {width}x{height}")
    view = depth_view(depth.shape, intrinsics=intrinsics, orthographic=orthographic)
    dtype = np.float64 if jax.config.jax_enable_x64 and images.dtype == np.float64 else np.float32
    z = depth.astype(np.float64)
    with np.errstate(invalid="ignore"):
        valid = np.isfinite(z) & (z > 0)
    if mask is not None:
        mask = np.asarray(mask, bool)
        if mask.shape != (height, width):
            raise InvlightError(f"mask must have shape ({height}, {width}); got {describe_shape(mask.shape)}")
        valid &= mask
    if not valid.any():
        raise InvlightError(f"the depth map has no valid pixel (all {width}x{height} are holes: 0, negative, "
                            f"NaN or Inf{', or outside the mask' if mask is not None else ''})")
    z = np.where(valid, z, 0.0)
    points = view.base + z[..., None] * view.slope
    with jax.enable_x64(True):
        _, good = surface_normals(points, valid, view.directions)
        good = np.asarray(good)
    if not good.any():
        raise InvlightError("the depth map gives no normal: no valid pixel has a valid neighbour on both sides "
                            "along both image axes")
    if saturated is None:
        saturated = np.zeros((count, height, width), bool)
    saturated = np.broadcast_to(np.asarray(saturated, bool), (count, height, width))
    used = good[None] & ~saturated
    finite = np.all(np.isfinite(images), axis=-1)
    if not np.all(finite[used]):
        raise InvlightError(f"images hold {int(np.sum(used & ~finite))} NaN or Inf values at used pixels")
    if not np.all(np.any(used, axis=(1, 2))):
        raise InvlightError("a photo has no used pixel (all saturated where the depth gives normals)")
    clean = np.where(used[..., None], images, 0.0)
    scale = float(np.mean(clean[used]))
    if not scale > 0:
        raise InvlightError("the photos are black (mean 0) at the pixels with a normal")
    profiled = isinstance(albedo, str) and albedo == "estimate"
    if isinstance(albedo, str):
        if albedo != "estimate":
            raise InvlightError(f"albedo must be a number, an array or 'estimate'; got {albedo!r}")
        if count < 2:
            raise InvlightError("albedo='estimate' needs two or more photos (one photo: give the albedo)")
        with jax.enable_x64(True):
            normals0, _ = surface_normals(points, valid, view.directions)
            normals0 = np.asarray(normals0, np.float32)
        estimate = estimate_albedo(images.astype(np.float32), normals0, mask=good, saturated=saturated)
        albedo = np.asarray(estimate.albedo, dtype)
        used &= estimate.used[None]
    elif not isinstance(albedo, (int, float)):
        albedo = np.asarray(albedo, dtype)
    rows, columns = np.nonzero(valid)
    footprint = view.footprints(z)
    four = np.zeros_like(valid)
    four[1:-1, 1:-1] = valid[1:-1, 1:-1] & valid[:-2, 1:-1] & valid[2:, 1:-1] & valid[1:-1, :-2] & valid[1:-1, 2:]
    cast = lambda array: jnp.asarray(np.asarray(array, dtype))  # noqa: E731
    kernel = _gaussian_kernel(settings.depth_blur) if settings.depth_blur > 0 else None
    # The normalised convolution's denominator: the blur of the valid pixels' indicator.
    blur_weight = None if kernel is None else np.where(
        valid, np.maximum(np.asarray(_blurred(jnp.asarray(valid, dtype), jnp.asarray(kernel, dtype))), 1e-12), 1.0)
    problem = RefineProblem(
        images=cast(clean), used=jnp.asarray(used), albedo=albedo if isinstance(albedo, (int, float)) else cast(albedo),
        depth0=cast(z), valid=jnp.asarray(valid), rows=jnp.asarray(rows), columns=jnp.asarray(columns),
        footprint=cast(footprint[rows, columns]), base=cast(view.base), slope=cast(view.slope),
        directions=cast(view.directions), laplacian_ok=jnp.asarray(four),
        laplacian_footprint=cast(np.where(four, footprint, 1.0)), scale=cast(scale),
        blur_kernel=None if kernel is None else cast(kernel), blur_weight=None if kernel is None else cast(blur_weight),
        fixed_coeffs=None, settings=settings, profiled=profiled)
    if settings.method == "alternating":
        problem = eqx.tree_at(lambda p: p.fixed_coeffs, problem,
                              problem.lighting(problem.normals(problem.depth0)), is_leaf=lambda v: v is None)
    return problem


def _lbfgs(problem: RefineProblem, start, settings: RefineSettings, steps_left: int, progress, done: int):
    """L-BFGS (optimistix) over the hierarchical basis from ``start``, one compiled step at a time:
    (coefficients, objective values, steps, success, message)."""
    solver = optx.LBFGS(rtol=settings.rtol, atol=settings.atol, history_length=settings.history)
    fn = lambda y, args: (args.value(args.combine(y)), None)  # noqa: E731 - optimistix's fn(y, args) -> (f, aux)
    options, tags = {}, frozenset()
    f_struct = jax.ShapeDtypeStruct((), problem.depth0.dtype)
    init = eqx.filter_jit(lambda y, p: solver.init(fn, y, p, options, f_struct, None, tags))
    step = eqx.filter_jit(lambda y, p, s: solver.step(fn, y, p, options, s, tags))
    terminate = eqx.filter_jit(lambda y, p, s: solver.terminate(fn, y, p, options, s, tags))
    y = start
    state = init(y, problem)
    history = [_first_value(problem, y)]
    accepted, steps = 0, 0
    success, message = False, f"stopped after {steps_left} steps (max_steps) before the tolerances were met"
    while steps < steps_left:
        y, state, _ = step(y, problem, state)
        steps += 1
        if int(state.num_accepted_steps) > accepted:
            accepted = int(state.num_accepted_steps)
            history.append(float(state.f_info.f))
        if progress is not None:
            progress(done + steps, history[-1])
        finished, result = terminate(y, problem, state)
        if bool(finished):
            success = bool(result == optx.RESULTS.successful)
            message = "converged" if success else "the solver stopped without meeting its tolerances"
            break
    return y, history, steps, success, message


def _first_value(problem: RefineProblem, y) -> float:
    value = float(eqx.filter_jit(lambda y, p: p.value(p.combine(y)))(y, problem))
    if not math.isfinite(value):
        raise InvlightError("the objective is not finite at the input depth: a photo's lighting cannot be fitted "
                            "from the initial normals (too narrow a range of directions for 9 coefficients; "
                            "a ridge prior, RefineSettings(ridge=...), steadies it)")
    return value


def _squares(tree):
    return sum(jnp.sum(leaf * leaf) for leaf in jax.tree_util.tree_leaves(tree))


@eqx.filter_jit
def levenberg_marquardt_step(problem: RefineProblem, y, damping, growth):
    """One Levenberg–Marquardt step of :func:`refine_depth`'s solver (public, so that a caller
    can run its own loop around it) from the offsets y (a tuple of arrays of the hierarchical
    basis, ``problem.combine(y)`` the depth) with damping μ and growth ν, scalar arrays
    (Nielsen's update, Madsen, Nielsen & Tingleff, "Methods for non-linear least squares
    problems", 2004, §3.2): the step δ minimises ‖r + J δ‖² + μ ‖δ‖², solved matrix-free by LSMR
    on [J; √μ I] δ = [−r; 0] (lineax: one JVP and one VJP of the residuals per LSMR iteration, J
    never formed), truncated at ``cg_steps`` iterations (an inexact Gauss–Newton step); accepted
    if F falls. Returns (y, F, μ, ν, accepted,
    LSMR iterations, F at the start)."""
    settings = problem.settings
    residuals = lambda z: problem.residuals(problem.combine(z))  # noqa: E731
    r, jvp = jax.linearize(residuals, y)
    before = 0.5 * _squares(r)
    root = jnp.sqrt(damping)
    operator = lx.FunctionLinearOperator(lambda d: (jvp(d), jax.tree_util.tree_map(lambda v: root * v, d)),
                                         jax.eval_shape(lambda: y))
    target = (jax.tree_util.tree_map(jnp.negative, r), jax.tree_util.tree_map(jnp.zeros_like, y))
    lsmr = lx.LSMR(rtol=settings.cg_rtol, atol=0.0, max_steps=settings.cg_steps)
    solution = lx.linear_solve(operator, target, lsmr, throw=False)
    delta = solution.value
    trial = jax.tree_util.tree_map(jnp.add, y, delta)
    after = 0.5 * _squares(residuals(trial))
    # the reduction the linear model predicts, F − ½‖r + Jδ‖² − ½μ‖δ‖² (≥ 0 at its minimiser)
    model = 0.5 * _squares(jax.tree_util.tree_map(jnp.add, r, jvp(delta))) + 0.5 * damping * _squares(delta)
    predicted = before - model
    gain = (before - after) / jnp.maximum(predicted, jnp.finfo(before.dtype).tiny)
    accept = jnp.isfinite(after) & (after < before) & (predicted > 0)
    new_damping = jnp.where(accept, damping * jnp.maximum(1 / 3, 1 - (2 * gain - 1) ** 3), damping * growth)
    new_growth = jnp.where(accept, 2.0, 2 * growth)
    y = jax.tree_util.tree_map(lambda a, b: jnp.where(accept, a, b), trial, y)
    return (y, jnp.where(accept, after, before), jnp.clip(new_damping, 1e-12, 1e12), jnp.minimum(new_growth, 1e6),
            accept, solution.stats["num_steps"], before)


def _levenberg_marquardt(problem: RefineProblem, start, settings: RefineSettings, steps_left: int, progress,
                         done: int):
    """Levenberg–Marquardt over the hierarchical basis from ``start`` (:func:`levenberg_marquardt_step`), one
    compiled step at a time: (coefficients, objective values, steps, success, message).

    Hand-written around lineax's LSMR rather than ``optimistix.LevenbergMarquardt``: optimistix's
    first step tests its trust region on the zero-filled linearisation its ``init`` makes, and
    through the lighting fit inside the residuals that is a singular linear solve, whose JVP lineax
    checks unconditionally (it raises). Stops when an accepted step lowers F by less than
    ``rtol`` · F (the step's size then below ``atol`` too, in the basis' coefficients)."""
    y = start
    history = [_first_value(problem, y)]
    damping = jnp.asarray(settings.damping, problem.depth0.dtype)
    growth = jnp.asarray(2.0, problem.depth0.dtype)
    steps, success = 0, False
    message = f"stopped after {steps_left} steps (max_steps) before the tolerances were met"
    while steps < steps_left:
        previous = y
        y, value, damping, growth, accept, _, before = levenberg_marquardt_step(problem, y, damping, growth)
        steps += 1
        if bool(accept):
            history.append(float(value))
        if progress is not None:
            progress(done + steps, history[-1])
        if bool(accept):
            size = max(float(jnp.max(jnp.abs(a - b))) for a, b in zip(jax.tree_util.tree_leaves(y),
                                                                     jax.tree_util.tree_leaves(previous)))
            if float(before) - float(value) <= settings.rtol * float(before) and size <= settings.atol + \
                    settings.rtol * max(float(jnp.max(jnp.abs(a))) for a in jax.tree_util.tree_leaves(y)):
                success, message = True, "converged"
                break
        elif float(damping) >= 1e12:
            message = "the solver stopped without meeting its tolerances (no step lowers the objective)"
            break
    return y, history, steps, success, message


def _solve(problem: RefineProblem, start, settings: RefineSettings, steps_left: int, progress, done: int):
    """The solver of ``settings.solver`` from ``start``: (coefficients, objective values, steps,
    success, message)."""
    solve = _lbfgs if settings.solver == "lbfgs" else _levenberg_marquardt
    return solve(problem, start, settings, steps_left, progress, done)


def refine_depth(images, depth, *, intrinsics=None, orthographic=None, mask=None, saturated=None, albedo=1.0,
                 settings: RefineSettings = RefineSettings(),
                 progress: Optional[Callable[[int, int, float], None]] = None) -> RefineResult:
    """Refine a coarse depth map from photos of its view (shading-based refinement).

    Minimises the objective of :class:`RefineSettings` over the depth of the valid pixels, by
    ``settings.solver`` (Levenberg–Marquardt on the objective's residuals, each damped
    Gauss–Newton step solved matrix-free by lineax's LSMR, or ``optimistix.LBFGS``; each step
    compiled) over a hierarchical basis of the depth offsets (:meth:`RefineProblem.combine`).
    Bilevel (default): each photo's lighting is ``invlight.fit.fit_lighting(images, n(depth),
    per_image=True)`` inside the objective, its gradient through the fit; alternating: the
    lighting fitted from the current normals and held fixed during each depth solve
    (``settings.rounds`` of them).

    Parameters
    ----------
    images : (H, W), (H, W, C) or (N, H, W, C) float
        Linear photos of one view, each under its own lighting.
    depth : (H, W) float
        z-depth along the optical axis; 0, negative, NaN or Inf are holes.
    intrinsics, orthographic : keyword-only
        The view, exactly one: (fx, fy, cx, cy) or the pixel size (as :func:`refine_problem`).
    mask : (H, W) bool, keyword-only, optional
        Pixels to refine (True).
    saturated : (H, W) or (N, H, W) bool, keyword-only, optional
        Clipped pixels, left out of that photo's data term and fit.
    albedo : float, (C,), (H, W[, C]) float or "estimate", keyword-only
        Known albedo, or "estimate" (as :func:`refine_problem`).
    settings : RefineSettings, keyword-only
        The objective's weights, the method and the solver's limits.
    progress : callable, keyword-only, optional
        ``progress(step, max_steps, objective)`` after every solver step.

    Returns
    -------
    RefineResult

    Raises
    ------
    InvlightError
        As :func:`refine_problem`.
    """
    problem = refine_problem(images, depth, intrinsics=intrinsics, orthographic=orthographic, mask=mask,
                             saturated=saturated, albedo=albedo, settings=settings)
    total = settings.max_steps * (settings.rounds if settings.method == "alternating" else 1)
    report = None if progress is None else (lambda done, value: progress(done, total, value))
    y = tuple(jnp.zeros(shape, problem.depth0.dtype) for shape in problem.levels())
    history, steps, success, message = [], 0, False, ""
    rounds = settings.rounds if settings.method == "alternating" else 1
    for round_ in range(rounds):
        if round_ > 0:  # re-fit the lighting from the current normals, then solve the depth again
            coeffs = eqx.filter_jit(lambda p, y: p.lighting(p.normals(p.depth(p.combine(y)))))(problem, y)
            problem = eqx.tree_at(lambda p: p.fixed_coeffs, problem, coeffs)
        y, values, taken, success, message = _solve(problem, y, settings, settings.max_steps, report, steps)
        history += values if not history else values[1:]
        steps += taken
    final = eqx.filter_jit(lambda p, d: (d, p.normals(d), p.lighting(p.normals(d)), p.normals(p.depth0)))
    refined, normals, coeffs, initial = final(problem, problem.depth(problem.combine(y)))
    good = np.asarray(jnp.any(problem.used, axis=0))
    output = np.array(depth, dtype=np.float32, copy=True)
    valid = np.asarray(problem.valid)
    output[valid] = np.asarray(refined)[valid]
    values = np.asarray(history, np.float64)
    if not np.all(np.isfinite(output)[valid]) or not np.all(np.isfinite(values)):
        raise InvlightError("the refinement diverged (non-finite depth or objective); try larger depth_weight "
                            "or smooth_weight")
    if problem.profiled:  # the data term's albedo at the refined shape and its lighting
        albedo_used = np.asarray(eqx.filter_jit(lambda p, c, n: p.profile_albedo(c, n))(problem, coeffs, normals),
                                 np.float32)
    else:
        albedo_used = problem.albedo if isinstance(problem.albedo, float) else np.asarray(problem.albedo, np.float32)
    return RefineResult(output, np.asarray(normals, np.float32), good, np.asarray(initial, np.float32),
                        np.asarray(coeffs, np.float32), albedo_used, values, steps, success, message)
