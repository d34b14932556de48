"""``Directional(K, ambient)``: K distant lights plus an ambient, fitted by Levenberg–Marquardt.

    min_{ω, I, A}  Σ_p Σ_c ρ(v_pc − a_pc/π (Σ_k I_kc max(0, n_p·ω_k) + Σ_lm Â_l A_lm,c Y_lm(n_p)))

Linear in the intensities I and the ambient A, nonlinear in the directions ω, each parametrised
by two tangent-plane angles around its start (no pole; standard errors in degrees). Starts: the
dominant direction of an l ≤ 1 fit and four rotations of it, each refined on a subsample of
``FitThresholds.start_pixels`` pixels, the best on all pixels (a guard against local minima). A robust loss
runs Levenberg–Marquardt on sign(r)·√(2ρ(r)) from the least-squares fit, falling back Cauchy →
Huber → least squares (``FitResult.fallback``). The ambient's mean radiance A00 is bounded
below by 0 (:func:`bound_start`); a solve out of steps at a :func:`stationary` point is
converged. Why each part and the measurements: docs/design/fit.md ("The directional model").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.flatten_util import ravel_pytree

from invlight.fit._directional_config import DirectionalConfig
from invlight.fit._directional_model import coded_transform, directions_of, linear_part, predict, tangent_basis, transformed
from invlight.fit._options import Selection
from invlight.fit._linalg import stationary
from invlight.fit._result import FitResult, FitStatus, from_optimistix
from invlight.fit._robust import MAD_TO_SIGMA, weighted_median_abs
from invlight.lights import LUMINANCE, Directional, first_order_fit


def least_squares(params, origins, values, weights, normals, albedo, sigma, loss, config, active=None, certify=True,
                  losses=("none",)):
    """One Levenberg–Marquardt solve from ``params``: (params, FitStatus, steps, loss).

    ``loss``: the index in ``losses`` (static) of the loss, a Python or traced integer; ``active``
    (C,) 0/1 or None (:func:`bound_start`). The parameters are solved as one flat vector
    and the residuals as one flat vector: optimistix then traces one array per quantity instead
    of one per pytree leaf (a smaller program, the same iterates). ``certify``: a solve that ran
    out of steps at a :func:`stationary` point is successful (the start search, which ignores
    the status, skips the test)."""
    import optimistix as optx  # heavy: loaded when a nonlinear solver runs

    root = jnp.sqrt(weights)[:, None]
    flat, unflatten = ravel_pytree(params)

    def residual_tree(y):
        model = predict(y, origins, normals, albedo, config.ambient, active)
        pixels = root * coded_transform(values - model, sigma, loss, losses)
        if active is None:
            return pixels
        # A held channel's ambient no longer moves the model: a residual (1 − active)·A pins it
        # at 0 (where it starts, so it costs nothing) and keeps JᵀJ invertible for the implicit
        # adjoint (a zero Jacobian column made the gradient's linear solve non-finite).
        return pixels, (1.0 - active) * y["ambient"]

    def residual_fn(f, args):
        return ravel_pytree(residual_tree(unflatten(f)))[0]

    # The damped steps by Cholesky of the normal equations (JᵀJ + λI) δ = Jᵀr, not optimistix's
    # default QR of [J; √λ I]: on the CPU, XLA's QR of a photo's (3P + p) × p Jacobian costs ~25
    # times its Gram matrix (158 ms against 6 ms for 86 000 pixels, p = 8) and was most of each
    # step. The squared condition number only perturbs the step, not the fixed point (the
    # residuals and Jᵀr are exact): the fits equal the QR ones to float32 rounding
    # (benchmarks/README.md, bench_directional).
    import lineax as lx

    solver = optx.LevenbergMarquardt(rtol=config.rtol, atol=config.atol, linear_solver=lx.Normal(lx.Cholesky()))
    solution = optx.least_squares(residual_fn, solver, flat, max_steps=config.max_steps, throw=False)
    value = unflatten(solution.value)
    loss_value = jnp.sum(residual_fn(solution.value, None) ** 2)
    status = from_optimistix(solution.result)
    if certify:
        # Out of steps at a stationary point is converged (see :func:`stationary`).
        at_rest = stationary(residual_tree, jax.lax.stop_gradient(value))
        status = FitStatus.where((status == FitStatus.nonlinear_max_steps_reached) & at_rest,
                                 FitStatus.successful, status)
    finite = jnp.all(jnp.isfinite(solution.value))
    status = FitStatus.where(finite & jnp.isfinite(loss_value), status, FitStatus.nonfinite)
    return value, status, solution.stats["num_steps"], loss_value


def bound_start(params, active):
    """Hold the ambient at the bound A00 ≥ 0: an ambient's mean radiance cannot be negative.

    On a single view with every light near the viewing direction the ambient's columns (Y00, and
    for ``"linear"`` the Y1m) are nearly the light's cosine: only the thin attached-shadow crescent
    tells them apart, and there (grazing light, silhouette) the Lambertian model is worst, so an
    unconstrained fit trades a negative ambient against a larger intensity (measured on real
    photos: docs/design/fit.md, "Non-negative ambient"). A channel whose A00 comes out negative
    has its whole ambient fixed at 0 (an l ≤ 1 radiance with zero mean and non-negative everywhere
    is zero) and the fit is repeated from there with that channel's ambient masked (an active-set
    step for a bound, one pass: a stage of :func:`solve_directional`). Returns the channels held
    (``active`` (C,) 0/1 less those whose A00 came out negative), the start with their ambient
    at 0, and whether the re-solve is needed.
    """
    dtype = params["ambient"].dtype
    held = active * (params["ambient"][0] >= 0).astype(dtype)
    clamped = {**params, "ambient": params["ambient"] * held}
    return held, clamped, jnp.any(held < active)


def cast_shadow_pixels(params, origins, values, weights, normals, albedo, ambient: str, active, ratio: float,
                       lit_cosine: float = Selection().shadow_lit_cosine):
    """(P,) bool: used pixels that a fitted light reaches at n·ω ≥ ``lit_cosine``
    (``Selection.shadow_lit_cosine``, 72.5° from the light by default: below it the model's value
    is small and a dark pixel is as likely a grazing fall-off) and whose value is below ``ratio``
    times the model's in every channel.

    A cast shadow (an arm or an ear between the lamp and the body) is what makes a pixel facing a
    light far darker than the model of that light: attached shadows are in the model, and neither
    the albedo nor a non-Lambertian fall-off halves a lit pixel's value in every channel. On real
    photos of an object with concavities, few such pixels at ratio 0.5 hold much of the squared
    residual (measured: docs/design/fit.md, "Selection").
    """
    directions = directions_of(params["angles"], origins)
    lit = jnp.max(normals[..., :3] @ directions.T, axis=-1) >= lit_cosine
    model = predict(params, origins, normals, albedo, ambient, active)
    dark = jnp.all(values < ratio * model, axis=-1)
    return lit & dark & (weights > 0)


def start_directions(values, weights, normals, albedo, config):
    """(S, K, 3) start directions: the l ≤ 1 fit's dominant direction and its rotations."""
    coefficients = first_order_fit(values, weights, normals[:, :3], albedo).T  # (C, 4)
    channels = values.shape[-1]
    luminance = jnp.asarray(LUMINANCE, values.dtype) if channels == 3 else jnp.full((channels,), 1.0 / channels, values.dtype)
    band1 = luminance @ coefficients[:, 1:]  # (L1-1, L10, L11) → (y, z, x)
    vector = jnp.stack([band1[2], band1[0], band1[1]])
    # No l = 1 signal (a constant image): start at the mean normal (the view direction).
    mean_normal = jnp.sum(weights[:, None] * normals[:, :3], axis=0)
    vector = jnp.where(jnp.linalg.norm(vector) > 1e-12, vector, mean_normal + jnp.asarray([0.0, 0.0, 1e-12], values.dtype))
    dominant = vector / jnp.linalg.norm(vector)
    t1, t2 = tangent_basis(dominant)

    def rotated(polar_degrees, azimuth):
        polar = jnp.deg2rad(polar_degrees)
        return jnp.cos(polar) * dominant + jnp.sin(polar) * (jnp.cos(azimuth) * t1 + jnp.sin(azimuth) * t2)

    starts = []
    for s in range(config.starts):
        first_polar, first_azimuth = (0.0, 0.0) if s == 0 else (20.0, 2 * jnp.pi * (s - 1) / max(config.starts - 1, 1))
        lights = [rotated(first_polar, first_azimuth)]
        for k in range(1, config.lights):
            lights.append(rotated(40.0, 2 * jnp.pi * (k - 1) / max(config.lights - 1, 1) + 0.7 * s))
        starts.append(jnp.stack(lights))
    return jnp.stack(starts)


def subsample_rows(count, pixels, start_pixels: int, rows: int | None = None):
    """The start search's subsample: every ⌊P / ``start_pixels``⌋-th of the first ``pixels`` = P
    rows (a traced count: the rows past it are a shape bucket's padding,
    ``invlight.fit._parametric.pixel_bucket``) of ``count`` (static) rows. Returns (R,) row
    indices, R = ``rows`` (static, at least ⌈P / ⌊P / s⌋⌉ for every P the program takes; default
    min(count, 2 ``start_pixels``), which always is), and which of them are in the subsample
    (R,) bool (the others are weighted 0)."""
    stride = jnp.maximum(1, pixels // start_pixels)
    rows = min(count, 2 * start_pixels) if rows is None else rows
    index = jnp.arange(rows) * stride
    inside = index < pixels
    return jnp.where(inside, index, 0), inside


def solve_directional(values, weights, normals, albedo, config: DirectionalConfig, origins=None, pixels=None,
                      subsample=None):
    """One problem: values (P, C), weights (P,), normals (P, 3), albedo (P, C) → FitResult.

    ``origins`` (K, 3): one start there instead of the start search (the cast-shadow loop's
    re-solves, :mod:`invlight.fit._visibility`). ``pixels``: the rows that are pixels, a traced
    count (default P; the rest are a shape bucket's padding, weight 0): the start search's
    subsample is taken from them. ``subsample``: the start search's rows given instead, (values
    (R, C), weights (R,), normals (R, 3), albedo (R, C)) as :func:`subsample_rows` takes them
    from the rows of every pixel (``invlight.fit._parametric``'s fit of the used rows alone).

    Every Levenberg–Marquardt solve on all pixels (the least-squares fit, its bound on the
    ambient, its cast-shadow repeat, the robust fit, its repeat at the re-estimated σ, its bound,
    Cauchy's Huber fallback) is one stage of a ``lax.fori_loop`` over the stages the
    configuration has, each stage's start, weights, σ, loss and active ambient chosen from the
    loop's state (``lax.switch``): the program holds one traced solve instead of one per stage
    (with the start search's, two in all)."""
    dtype = values.dtype
    channels = values.shape[-1]
    used = jnp.sum(weights)
    n = jnp.maximum(used, 1.0)
    scale = jnp.sum(weights[:, None] * jnp.abs(values)) / (n * channels)
    scale = jnp.where(scale > jnp.finfo(dtype).tiny / jnp.finfo(dtype).eps, scale, 1.0)
    values = values / scale
    normals = jnp.where(weights[:, None] > 0, normals, 0.0)

    def initial(origins):
        intensities, ambient = linear_part(origins, values, weights, normals, albedo, config.ambient)
        return {"angles": jnp.zeros((config.lights, 2), dtype), "intensities": intensities, "ambient": ambient}

    no_sigma = jnp.ones((channels,), dtype)
    search = origins is None
    if search:
        origins_all = start_directions(values, weights, normals, albedo, config)  # (S, K, 3)

    if search and config.starts > 1:
        # Every start on a regular subsample (the used pixels, in order), the best on all pixels.
        if subsample is None:
            rows, inside = subsample_rows(values.shape[0], values.shape[0] if pixels is None else pixels,
                                          config.start_pixels, config.start_rows)
            sub_values, sub_normals, sub_albedo = values[rows], normals[rows], albedo[rows]
            sub_weights = jnp.where(inside, weights[rows], 0.0)
        else:  # the same rows, prepared as the rows above are
            sub_values, sub_weights, sub_normals, sub_albedo = subsample
            sub_values = sub_values / scale
            sub_normals = jnp.where(sub_weights[:, None] > 0, sub_normals, 0.0)

        def refine_start(origins):
            intensities, ambient = linear_part(origins, sub_values, sub_weights, sub_normals, sub_albedo,
                                               config.ambient)
            start = {"angles": jnp.zeros((config.lights, 2), dtype), "intensities": intensities, "ambient": ambient}
            params, _, _, loss = least_squares(start, origins, sub_values, sub_weights, sub_normals, sub_albedo,
                                               no_sigma, 0, config, certify=False)
            # A start whose solve went non-finite never wins (one that ran out of steps may still).
            return directions_of(params["angles"], origins), jnp.where(jnp.isfinite(loss), loss, jnp.inf)

        # One start after another (lax.map), not vmapped: a vmapped while loop selects every leaf
        # of the solver's state at each step (~35 more kernels to compile, a third of the solve's)
        # and steps every start until the slowest stops; traced, it cost 0.6 s more.
        candidates, losses = jax.lax.map(refine_start, origins_all)
        best = jnp.argmin(losses)
        origins = jax.lax.stop_gradient(candidates[best])
    elif search:
        origins = origins_all[0]

    bounded = Directional(config.lights, config.ambient).ambient_terms > 0
    robust = config.robust != "none"
    losses = ("none",) + ((config.robust,) if robust else ()) + (("huber",) if config.robust == "cauchy" else ())
    robust_code = losses.index(config.robust)
    ones = jnp.ones((channels,), dtype)
    successful = FitStatus.where(True, FitStatus.successful, FitStatus.successful)
    zero_steps = jnp.zeros((), jnp.int32)
    start = initial(origins)

    def slot(params):
        return {"params": params, "status": successful, "steps": zero_steps, "active": ones}

    state = {"current": slot(start), "least": slot(start), "huber": slot(start), "weights": weights,
             "sigma": jnp.full((channels,), jnp.nan, dtype)}

    def mad_sigma(params, active, weights):
        residuals = values - predict(params, origins, normals, albedo, config.ambient, active)
        spread = weighted_median_abs(residuals[None], weights[None], jnp.sum(weights))
        return jnp.maximum(MAD_TO_SIGMA * spread, 1e-4)

    # The stages, each a pair: prepare(state) → (state, solve), solve = (start, weights, σ, loss
    # code, active, run) the arguments of the stage's Levenberg–Marquardt solve, and
    # finish(state, solve, solution) → state, solution = (params, status, steps). A stage whose
    # ``run`` is False keeps its start (``lax.cond``: the solve is skipped).
    stages = []

    def solve_of(start, weights, sigma, code, active, run=True):
        return start, weights, sigma, jnp.asarray(code, jnp.int32), active, jnp.asarray(run)

    def least_prepare(state):
        return state, solve_of(state["current"]["params"], state["weights"], no_sigma, 0, ones)

    def least_finish(state, solve, solution):
        params, status, steps = solution
        return {**state, "current": {**state["current"], "params": params, "status": status, "steps": steps}}

    stages.append((least_prepare, least_finish))

    def bound_stage(code):
        def prepare(state):
            held, clamped, refit = bound_start(state["current"]["params"], state["current"]["active"])
            sigma = state["sigma"] if code else no_sigma
            return state, solve_of(clamped, state["weights"], sigma, code, held, refit)

        def finish(state, solve, solution):
            held, refit = solve[4], solve[5]
            current = state["current"]
            params, status, steps = solution
            params, status = (jax.tree_util.tree_map(lambda a, b: jnp.where(refit, a, b), new, old)
                              for new, old in ((params, current["params"]), (status, current["status"])))
            return {**state, "current": {"params": params, "status": status, "active": held,
                                         "steps": current["steps"] + jnp.where(refit, steps, 0)}}

        return prepare, finish

    if bounded:
        stages.append(bound_stage(0))

    if config.shadow_ratio is not None:
        def shadow_prepare(state):
            current = state["current"]
            # Cast-shadow pixels of the least-squares fit out, and that fit repeated once from there.
            shadowed = cast_shadow_pixels(current["params"], origins, values, state["weights"], normals, albedo,
                                          config.ambient, current["active"], config.shadow_ratio,
                                          config.shadow_lit_cosine)
            state = {**state, "weights": jnp.where(shadowed, 0.0, state["weights"]).astype(dtype)}
            return state, solve_of(current["params"], state["weights"], no_sigma, 0, current["active"])

        def shadow_finish(state, solve, solution):
            params, again_status, again_steps = solution
            current = state["current"]
            status = FitStatus.where(current["status"] == FitStatus.successful, again_status, current["status"])
            return {**state, "current": {**current, "params": params, "status": status,
                                         "steps": current["steps"] + again_steps}}

        stages.append((shadow_prepare, shadow_finish))

    def robust_finish(state, solve, solution):
        params, status, steps = solution
        return {**state, "current": {"params": params, "status": status, "steps": steps, "active": ones}}

    if robust:
        def robust_prepare(state):
            current = state["current"]
            if config.robust_scale is not None:
                sigma = jnp.maximum(jnp.full((channels,), config.robust_scale, dtype) / scale, 1e-4)
            else:
                sigma = mad_sigma(current["params"], current["active"], state["weights"])
            # The robust fits start with every channel's ambient free: the least-squares fit's bound
            # may come from the outliers (a highlight inflates the intensity against the ambient).
            state = {**state, "least": current, "sigma": sigma}
            return state, solve_of(current["params"], state["weights"], sigma, robust_code, ones)

        stages.append((robust_prepare, robust_finish))
        if config.robust_scale is None:
            # The least-squares residuals' scale is inflated by the outliers (highlights): σ is
            # re-estimated once from the robust fit's residuals and the fit repeated from there.
            def again_prepare(state):
                current = state["current"]
                state = {**state, "sigma": mad_sigma(current["params"], ones, state["weights"])}
                return state, solve_of(current["params"], state["weights"], state["sigma"], robust_code, ones)

            def again_finish(state, solve, solution):
                params, again_status, again_steps = solution
                current = state["current"]
                first_ok = current["status"] == FitStatus.successful
                return {**state, "current": {**current, "params": params,
                                             "status": FitStatus.where(first_ok, again_status, current["status"]),
                                             "steps": current["steps"] + again_steps}}

            stages.append((again_prepare, again_finish))
        if bounded:
            stages.append(bound_stage(robust_code))
        if config.robust == "cauchy":
            def huber_prepare(state):
                return state, solve_of(state["least"]["params"], state["weights"], state["sigma"],
                                       losses.index("huber"), ones)

            def huber_finish(state, solve, solution):
                return {**state, "huber": robust_finish(state, solve, solution)["current"]}

            stages.append((huber_prepare, huber_finish))

    def stage(index, state):
        state, solve = jax.lax.switch(index, [prepare for prepare, _ in stages], state)
        begin, weights, sigma, code, active, run = solve

        def solved():
            params, status, steps, _ = least_squares(begin, origins, values, weights, normals, albedo, sigma, code,
                                                     config, active, losses=losses)
            return params, status, jnp.asarray(steps, jnp.int32)

        solution = jax.lax.cond(run, solved, lambda: (begin, successful, zero_steps))
        return jax.lax.switch(index, [finish for _, finish in stages], state, solve, solution)

    state = jax.lax.fori_loop(0, len(stages), stage, state)
    current, weights = state["current"], state["weights"]
    params, status, steps, active = current["params"], current["status"], current["steps"], current["active"]
    used = jnp.sum(weights)
    n = jnp.maximum(used, 1.0)
    sigma = state["sigma"]
    fallback = jnp.asarray(0)
    if robust:
        least = state["least"]
        ok = status == FitStatus.successful
        if config.robust == "cauchy":
            huber = state["huber"]
            huber_ok = huber["status"] == FitStatus.successful
            pick_huber = ~ok & huber_ok
            params = jax.tree_util.tree_map(lambda h, r: jnp.where(pick_huber, h, r), huber["params"], params)
            steps = jnp.where(pick_huber, huber["steps"], steps)
            status = FitStatus.where(pick_huber, huber["status"], status)
            fallback = jnp.where(pick_huber, 1, fallback)
            active = jnp.where(pick_huber, ones, active)
            ok = ok | huber_ok
        # Neither robust fit converged: the least-squares fit, said in ``fallback``.
        params = jax.tree_util.tree_map(lambda r, s: jnp.where(ok, r, s), params, least["params"])
        status = FitStatus.where(ok, status, least["status"])
        steps = jnp.where(ok, steps, least["steps"])
        fallback = jnp.where(ok, fallback, 2)
        # The robust fit's own bound where it is returned, none for a Huber fallback, the
        # least-squares one for the least-squares fallback.
        active = jnp.where(ok, active, least["active"])
    if not bounded:
        active = None
    directions = directions_of(params["angles"], origins)

    # Covariance in coordinates around the solution: Gauss–Newton (JᵀJ)⁻¹ s² of the (transformed)
    # residuals, s² their mean square over m − p degrees of freedom.
    centred = {"angles": jnp.zeros_like(params["angles"]), "intensities": params["intensities"], "ambient": params["ambient"]}
    root = jnp.sqrt(weights)[:, None]
    effective = config.robust
    sigma_used = jnp.where(jnp.isfinite(sigma), sigma, 1.0)

    def residual_vector(y):
        r = values - predict(y, directions, normals, albedo, config.ambient, active)
        if effective != "none":
            r = transformed(r, sigma_used, effective)
        return (root * r).reshape(-1)

    flat, unflatten = ravel_pytree(centred)
    jacobian = jax.jacfwd(lambda f: residual_vector(unflatten(f)))(flat)
    residual = residual_vector(centred)
    count = n * channels
    size = flat.shape[0]
    s2 = jnp.sum(residual**2) / jnp.maximum(count - size, 1.0)
    normal_matrix = jacobian.T @ jacobian
    covariance = jnp.linalg.pinv(normal_matrix, hermitian=True) * s2
    variances = unflatten(jnp.diag(covariance))
    direction_errors = jnp.degrees(jnp.sqrt(jnp.sum(variances["angles"], axis=-1)))
    intensity_errors = jnp.sqrt(variances["intensities"]) * scale
    ambient_errors = jnp.sqrt(variances["ambient"]) * scale

    intensities = params["intensities"] * scale
    ambient = (params["ambient"] if active is None else params["ambient"] * active) * scale
    coeffs = sh_projection(directions, intensities, ambient)

    # The SH projection's standard errors by the delta method: J Σ Jᵀ with J the Jacobian of the
    # projection with respect to the same (angle, intensity, ambient) coordinates.
    def projection(f):
        y = unflatten(f)
        shown = y["ambient"] if active is None else y["ambient"] * active
        return sh_projection(directions_of(y["angles"], directions), y["intensities"], shown).reshape(-1)

    projection_jacobian = jax.jacfwd(projection)(flat)
    coeff_variances = jnp.einsum("ip,pq,iq->i", projection_jacobian, covariance, projection_jacobian)
    coeff_errors = jnp.sqrt(jnp.maximum(coeff_variances, 0.0)).reshape(coeffs.shape) * scale
    plain = values - predict(params, origins, normals, albedo, config.ambient, active)
    rms = jnp.sqrt(jnp.sum(weights[:, None] * plain**2, axis=0) / n) * scale
    mean_value = jnp.sum(weights[:, None] * values, axis=0) / n * scale
    enough = used > size / channels
    status = FitStatus.where(enough, status, FitStatus.too_few_pixels)
    success = status == FitStatus.successful
    return FitResult(
        coeffs=coeffs,
        standard_errors=coeff_errors,
        model_parameters={"directions": directions, "intensities": intensities, "ambient": ambient},
        model_errors={"directions": direction_errors, "intensities": intensity_errors, "ambient": ambient_errors},
        model=Directional(config.lights, config.ambient),
        success=success,
        result=status,
        iterations=steps,
        pixels_used=used.astype(jnp.int32),
        rms=rms,
        mean_value=mean_value,
        robust_scale=sigma * scale,
        fallback=fallback,
        robust=config.robust,
    )


def sh_projection(directions, intensities, ambient):
    """The 9 × C radiance SH coefficients of the model: Σ_k I_k Y_lm(ω_k) (a delta's projection)
    plus the ambient's A_lm (:meth:`invlight.lights.Directional.sh_coefficients`). directions
    (K, 3), intensities (K, C), ambient (A, C) → (9, C)."""
    model = Directional(directions.shape[0], {0: "none", 1: "constant", 4: "linear"}[ambient.shape[0]])
    return model.sh_coefficients({"directions": directions, "intensities": intensities, "ambient": ambient})
