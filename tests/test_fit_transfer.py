"""The shadow-aware fit: ``fit_lighting(images, None, visibility=T)``, pixel = albedo · T·L / π.

Equality with the normals fit when T is unshadowed, its gradients, and a shadowed scene (a torus
and a ball on a ground plane under the bundled map, rendered by brute force with visibility)
where the shadow-aware fit recovers the lighting and the plain fit is biased.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import directional_derivatives, multiview, random_lighting, render, sphere_view
from invlight.errors import InvlightError
from invlight.fit import Huber, NonNegative, Ridge, Selection, Solver, check_fit_inputs, fit_lighting, used_pixels
from invlight.lights import SH, Directional
from invlight.transfer import unshadowed_transfer


def relative(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / np.max(np.abs(np.asarray(b))))


def noisy_multiview(size=12, seed=0):
    normals = multiview(size, np.float64)
    rng = np.random.default_rng(seed)
    images = render(random_lighting(seed, np.float64), normals) + rng.normal(scale=0.01, size=normals.shape)
    return images, normals


@pytest.mark.slow  # each option compiles three float64 fits (about 20 s on 2 cores)
@pytest.mark.parametrize("options", [
    {}, {"per_image": True}, {"loss": Huber()}, {"priors": NonNegative(), "select": Selection(clip_level=2.5)},
], ids=["plain", "per_image=True", "robust=huber", "nonnegative=True,clip_level=2.5"])
def test_unshadowed_transfer_equals_the_normals_fit(options):
    """T = Â_l Y_lm(n) (of order 3: the 7 extra entries must not enter) gives the normals fit
    to 1e-9 relative in float64: coefficients, standard errors, RMS, conditioning, coverage.
    A robust fit's judged stage needs the normals' SH of degrees 3 and 4: given the transfer
    alone, the adaptive stage's fit is returned, which differs from the normals fit (by 3.9e-5 of
    the largest coefficient here, measured); given both, it is the normals fit."""
    with jax.enable_x64(True):
        images, normals = noisy_multiview()
        transfer = np.asarray(unshadowed_transfer(normals, order=3))
        plain = fit_lighting(images, normals, **options)
        shadowed = fit_lighting(images, None, visibility=transfer, **options)
        both = fit_lighting(images, normals, visibility=transfer, **options)
        assert np.all(np.asarray(shadowed.success))
        robust = "loss" in options
        if robust:
            assert 1e-9 < relative(shadowed.coeffs, plain.coeffs) < 1e-3
        for result in (both,) if robust else (shadowed, both):
            for field in ("coeffs", "standard_errors", "rms", "condition_number", "variance_inflation"):
                assert relative(getattr(result, field), getattr(plain, field)) < 1e-9, field
            assert np.array_equal(np.asarray(result.pixels_used), np.asarray(plain.pixels_used))


@pytest.mark.slow  # three float64 fits
def test_transfer_layouts_and_used_pixels():
    """Shared (H, W, K) transfer with per-image albedo and mask; NaN or zero rows are unused."""
    with jax.enable_x64(True):
        images, normals = noisy_multiview(size=10)
        transfer = np.array(unshadowed_transfer(normals))  # (6, H, W, 9), writable
        transfer[0, 0, 0] = np.nan  # background of view 0, NaN: unused and harmless
        mask = np.ones(images.shape[:3], bool)
        mask[1, 4:6] = False
        used = used_pixels(None, transfer=transfer, mask=mask)
        assert np.array_equal(used, np.any(normals != 0, axis=-1) & mask)
        a = fit_lighting(images, normals, mask=mask)
        b = fit_lighting(images, None, visibility=transfer, mask=mask)
        assert relative(b.coeffs, a.coeffs) < 1e-9
        one = sphere_view(16, dtype=np.float64)
        image = render(random_lighting(3, np.float64), one)
        shared = fit_lighting(np.stack([image, image]), None, visibility=np.asarray(unshadowed_transfer(one)),
                              albedo=np.array([1.0, 1.0, 1.0]))
        assert relative(shared.coeffs, fit_lighting(np.stack([image, image]), one).coeffs) < 1e-9


def test_bad_transfer_inputs():
    images, normals = noisy_multiview(size=8)
    with pytest.raises(InvlightError, match=r"K >= 9"):
        fit_lighting(images, None, visibility=np.ones(images.shape[:3] + (4,)))
    with pytest.raises(InvlightError, match=r"normals are needed"):
        fit_lighting(images, None)
    with pytest.raises(InvlightError, match=r"do not match the images' size"):
        fit_lighting(images, None, visibility=np.ones((6, 7, 8, 9)))
    with pytest.raises(InvlightError, match=r"no pixel has a usable transfer vector"):
        fit_lighting(images, None, visibility=np.zeros(images.shape[:3] + (9,)), solver=Solver(throw=True))
    with pytest.raises(InvlightError, match=r"usable transfer vector, in the mask"):
        check_fit_inputs(images, None, transfer=np.asarray(unshadowed_transfer(normals)),
                         mask=np.zeros(images.shape[:3], bool) | (np.arange(8) == 0)[:, None], per_image=True)


def check_against_differences(loss, arguments, gradients, normals, rng):
    """Each gradient is finite and its derivative along a random direction equals the central
    difference of ``loss`` (float64). ``arguments[1]`` is the transfer: perturbing a background
    row (T = 0) would make it a used pixel, a jump rather than a derivative, so only the rows the
    fit uses move."""
    for index, gradient in enumerate(gradients):
        assert np.all(np.isfinite(np.asarray(gradient))), index
        direction = rng.normal(size=arguments[index].shape)
        if index == 1:
            direction = direction * np.any(normals != 0, axis=-1)[..., None]
        analytic, numeric = directional_derivatives(loss, arguments, index, np.asarray(gradient), direction)
        assert analytic == pytest.approx(numeric, rel=1e-5, abs=1e-9), index


@pytest.mark.slow  # compiles the fit and its gradient in float64 (about 20 s on 2 cores)
@pytest.mark.parametrize("options", [{}, {"loss": Huber()}, {"per_image": True}], ids=["plain", "huber", "per_image"])
def test_gradients_wrt_transfer_images_and_albedo(options):
    """Central differences (float64) of a scalar of the fitted coefficients."""
    with jax.enable_x64(True):
        images, normals = noisy_multiview(size=8, seed=2)
        rng = np.random.default_rng(5)
        # A shadowed-looking transfer: the unshadowed one dimmed per pixel (visibility < 1).
        transfer = np.asarray(unshadowed_transfer(normals, order=3)) * rng.uniform(0.5, 1.0, normals.shape[:3] + (1,))
        albedo = rng.uniform(0.6, 1.0, images.shape[:3] + (1,))
        weights = jnp.asarray(rng.normal(size=(9, 3)))

        def loss(images, transfer, albedo):
            coeffs = fit_lighting(images, None, visibility=transfer, albedo=albedo, **options).coeffs
            return jnp.sum(jnp.mean(jnp.reshape(coeffs, (-1, 9, 3)), axis=0) * weights)

        arguments = (jnp.asarray(images), jnp.asarray(transfer), jnp.asarray(albedo))
        gradients = jax.grad(loss, argnums=(0, 1, 2))(*arguments)
        check_against_differences(loss, arguments, gradients, normals, rng)
        # The 7 entries of order 3 do not enter: their gradient is exactly zero.
        assert np.all(np.asarray(gradients[1])[..., 9:] == 0)


# --- the shadowed scene ---------------------------------------------------------------------

SIZE = 32
EYES = [(3.0, 0.0, 2.2), (-1.5, 2.6, 2.2), (-1.5, -2.6, 2.2), (0.3, 0.2, 3.8)]


def scene_mesh():
    """A torus (concave: its hole) around a ball, on a ground plane (a thin box): the ground
    is shadowed by both, the torus's inside and the ball by each other and by the ground."""
    trimesh = pytest.importorskip("trimesh")
    ground = trimesh.creation.box(extents=(6.0, 6.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    torus = trimesh.creation.torus(major_radius=0.8, minor_radius=0.35, major_sections=48, minor_sections=24)
    torus.apply_translation((0.0, 0.0, 0.35))
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.35)
    ball.apply_translation((0.0, 0.0, 0.35))
    return trimesh.util.concatenate([ground, torus, ball])


@pytest.fixture(scope="module")
def scene():
    from invlight.cameras import PinholeCamera
    from invlight.geometry import render_normals
    from invlight.prefiltering import prefilter
    from invlight.synth import bundled_envmap
    from invlight.transfer import pixel_transfer

    mesh = scene_mesh()
    cameras = [PinholeCamera.look_at(eye, (0.0, 0.0, 0.3), width=SIZE, height=SIZE, fx=1.1 * SIZE) for eye in EYES]
    gbuffers = [render_normals(mesh, camera) for camera in cameras]
    envmap, format, _ = bundled_envmap()
    normals = np.stack([g.normals for g in gbuffers]).astype(np.float64)
    computed = {}

    def transfer(samples, order=2):
        """T at ``samples`` rays per pixel, of ``order``: cut from a higher order computed
        before with the same rays when there is one (T of order L starts with T of order 2)."""
        for (done_samples, done_order), value in computed.items():
            if done_samples == samples and done_order >= order:
                return value[..., : (order + 1) ** 2]
        computed[samples, order] = np.stack(
            [pixel_transfer(mesh, g, samples=samples, order=order) for g in gbuffers]).astype(np.float64)
        return computed[samples, order]

    return dict(
        mesh=mesh, gbuffers=gbuffers, envmap=envmap, format=format, normals=normals,
        seen=np.any(normals != 0, axis=-1),
        truth=np.asarray(prefilter(envmap, format=format), np.float64),
        transfer=transfer,
    )


def rms_relative(estimate, reference):
    return float(np.sqrt(np.mean((estimate - reference) ** 2)) / np.sqrt(np.mean(reference**2)))


def irradiance_error(coeffs, normals, truth):
    """RMS of E_L(n) − E_truth(n) over ``normals`` (P, 3), relative to the RMS of E_truth."""
    from invlight.irradiance import irradiance

    return rms_relative(np.asarray(irradiance(np.asarray(coeffs), normals)), np.asarray(irradiance(truth, normals)))


def sphere_fit(scene):
    """The unshadowed reference: a unit sphere seen orthographically from the scene's four view
    directions, rendered by brute force from the full map (eq 1), fitted from its normals."""
    from invlight.render import render_image

    normals = np.stack([sphere_view(SIZE, np.asarray(e) / np.linalg.norm(e), np.float64) for e in EYES])
    images = np.asarray(render_image(scene["envmap"], normals, format=scene["format"]), np.float64)
    return fit_lighting(images, normals), normals, images


@pytest.mark.slow
def test_shadowed_scene_order2_lighting_is_recovered(scene):
    """The bundled map's order-2 lighting (its prefiltered coefficients L_true as the light),
    rendered by brute force with visibility (render_image(..., shadows=True), 32 × 64 shadow
    directions). Error: the RMS over the seen pixels' normals of the recovered unshadowed
    irradiance E_L(n) = Σ Â_l L_lm Y_lm(n) minus E_true(n), relative to the RMS of E_true(n).

    Measured (4 views of 32 × 32, T at 256 samples): shadow-aware fit 0.094%; plain normals fit
    9.9% (biased: it reads shadowed pixels as darker light); the unshadowed sphere fit of the
    full map, on the same normals, 0.127% (48 × 48 views: 0.07%, 10.0%, 0.14%). Asserted: shadow-aware ≤ 0.5% and ≤ max(sphere, 0.2%)·2,
    plain ≥ 20 × shadow-aware.
    """
    from invlight.render import render_image

    truth = scene["truth"]
    images = np.stack([
        render_image(truth, g, shadows=True, mesh=scene["mesh"], shadow_resolution=32) for g in scene["gbuffers"]
    ]).astype(np.float64)
    normals, seen = scene["normals"], scene["seen"]
    with jax.enable_x64(True):
        shadowed = fit_lighting(images, None, visibility=scene["transfer"](256))
        plain = fit_lighting(images, normals)
        sphere, _, _ = sphere_fit(scene)
    assert bool(shadowed.success) and bool(plain.success)
    shadow_error = irradiance_error(shadowed.coeffs, normals[seen], truth)
    plain_error = irradiance_error(plain.coeffs, normals[seen], truth)
    sphere_error = irradiance_error(sphere.coeffs, normals[seen], truth)
    print(f"order-2 light: shadow-aware {shadow_error:.4%}, plain {plain_error:.4%}, sphere {sphere_error:.4%}")
    assert shadow_error <= 0.005
    assert shadow_error <= 2 * max(sphere_error, 0.002)
    assert plain_error >= 20 * shadow_error


@pytest.mark.slow
def test_shadowed_scene_full_map(scene):
    """The full bundled map (a sunset: a sun near the horizon), rendered by brute force with
    visibility. Its light above order 2 reaches the shadowed points through sharp visibility
    (the model error the fit's docstring describes), and the ground hides the lower hemisphere
    from every point, so the figure that means something is the **shadowed** irradiance at the
    seen points: RMS of the prediction T(x)·L̂ (plain fit: E_L̂(n)) minus the brute-force
    π · pixel, relative to the RMS of π · pixel; for the sphere, its own E_L̂(n) against its
    brute-force pixels.

    The images are exact brute force: ``shadow_resolution=64`` makes every pixel of the
    128 × 64 map its own shadow direction (a 32-row grid merges them and moves the images by
    0.32% RMS, more than the effect measured here; 128 rows give the same images as 64).

    Measured (4 views of 32 × 32, 3288 seen pixels, T of order 10 at 1024 samples): the
    shadow-aware fit of order-10 light (``model=SH(10)``, 121 coefficients) 0.46%; order 8
    0.52%, order 12 0.41%; of order-2 light 2.09%; plain fit 15.2%; unshadowed order-2 sphere fit
    1.23% (the order-2 truncation of this map's irradiance; a sphere cannot see light above
    order 2). Against the former 32-row images the light orders 2 / 4 / 6 / 8 gave
    2.12 / 0.98 / 0.69 / 0.58% (T at 1024 samples; 4096 samples change them by < 0.03%: the
    transfer's Monte Carlo noise is not what limits). The sharp shadows of this sun need light
    of high order: the map's own coefficients of order L through T miss by 0.70% at L = 8,
    0.56% at L = 14. What the higher light means: it is the light that reproduces these
    shadows at these points, not a better estimate of the map above order 2 in general
    (leaving one view out and predicting it from the other three, with the 32-row images:
    0.76% at L = 8, 0.70% at L = 12). The unshadowed irradiance E_L̂(n) of the full map over
    the seen normals is not a meaningful figure here (the ground hides the lower hemisphere
    from every point: 11.1% at L = 2, 3.4% at L = 8 against the brute-force E(n), plain fit
    8.4%; with Ridge(1e-6) at L = 8, 0.78%: the ridge pulls the light no seen point receives
    to 0).
    Asserted: order 10 ≤ 0.5% (the issue's target), < order 2 / 3, < the sphere fit / 2;
    order 2 < plain / 4 and < 3 × sphere.
    """
    from invlight.irradiance import irradiance
    from invlight.render import render_image

    images = np.stack([
        render_image(scene["envmap"], g, format=scene["format"], shadows=True, mesh=scene["mesh"],
                     shadow_resolution=64)
        for g in scene["gbuffers"]
    ]).astype(np.float64)
    normals, seen = scene["normals"], scene["seen"]
    transfer = scene["transfer"](1024, 10)  # its first 9 entries: T of order 2 (float32 rounding)
    with jax.enable_x64(True):
        shadowed = fit_lighting(images, None, visibility=transfer)
        higher = fit_lighting(images, None, visibility=transfer, model=SH(10))
        plain = fit_lighting(images, normals)
        sphere, sphere_normals, sphere_images = sphere_fit(scene)
    assert bool(higher.success) and higher.coeffs.shape == (121, 3)
    measured = np.pi * images[seen]
    shadow_error = rms_relative(transfer[seen][:, :9] @ np.asarray(shadowed.coeffs), measured)
    higher_error = rms_relative(transfer[seen] @ np.asarray(higher.coeffs), measured)
    plain_error = rms_relative(np.asarray(irradiance(np.asarray(plain.coeffs), normals[seen])), measured)
    on_sphere = np.any(sphere_normals != 0, axis=-1)
    sphere_error = rms_relative(
        np.asarray(irradiance(np.asarray(sphere.coeffs), sphere_normals[on_sphere])), np.pi * sphere_images[on_sphere])
    print(f"full map, shadowed irradiance: shadow-aware order 10 {higher_error:.4%}, order 2 {shadow_error:.4%}, "
          f"plain {plain_error:.4%}, sphere {sphere_error:.4%}")
    assert higher_error <= 0.005
    assert higher_error < shadow_error / 3 and higher_error < sphere_error / 2
    assert shadow_error < plain_error / 4
    assert shadow_error < 3 * sphere_error


@pytest.mark.slow
def test_transfer_converges_with_samples(scene):
    """Error of the shadowed irradiance T·L_true over the seen pixels at 64, 256 and 1024
    samples against a 4096-sample reference, relative to the reference's RMS. Measured (4 views
    of 32 × 32; the same at 48 × 48): 1.23%, 0.43%, 0.15% (about N^(-3/4): the golden-ratio
    lattice). Asserted: each
    quadrupling at least halves the error, and 1024 samples are within 0.3%."""
    truth, seen = scene["truth"], scene["seen"]
    reference = scene["transfer"](4096)[seen][:, :9] @ truth
    errors = [rms_relative(scene["transfer"](s)[seen][:, :9] @ truth, reference) for s in (64, 256, 1024)]
    print("transfer error at 64, 256, 1024 samples:", [f"{e:.4%}" for e in errors])
    assert errors[1] < errors[0] / 2 and errors[2] < errors[1] / 2
    assert errors[2] < 0.003


# --- light of order > 2 (light_order) ------------------------------------------------------------

def shadowed_random_transfer(normals, order, seed=0):
    """A transfer of order ``order`` whose rows l >= 3 are not small (as sharp visibility makes
    them): the unshadowed one plus random entries for l >= 3 on the seen pixels."""
    rng = np.random.default_rng(seed)
    transfer = np.asarray(unshadowed_transfer(normals, order=order))
    seen = np.any(normals != 0, axis=-1)[..., None]
    return transfer + seen * rng.normal(scale=0.3, size=transfer.shape) * (np.arange(transfer.shape[-1]) >= 9)


def test_light_order_recovers_the_light_and_its_statistics():
    """Order-3 light through an order-4 transfer, with noise: the coefficients, the sandwich
    standard errors (HC1, n/(n − 16)) and the variance inflation equal those of an independent
    numpy least-squares fit of the same (M, 16) design to 1e-8; noiseless data give the light to
    1e-12; the report names all 16 coefficients."""
    with jax.enable_x64(True):
        normals = multiview(8, np.float64)
        transfer = shadowed_random_transfer(normals, 4)
        rng = np.random.default_rng(1)
        light = rng.normal(size=(16, 3))
        light[0] += 6.0
        exact = transfer[..., :16] @ light / np.pi
        noisy = exact + rng.normal(scale=0.01, size=exact.shape)
        result = fit_lighting(noisy, None, visibility=transfer, model=SH(3))
        clean = fit_lighting(exact, None, visibility=transfer, model=SH(3))
        # Under the caller's jit, at an order no other test fits (so its statistics' grid, a
        # constant, is first made inside that trace): order-3 light is order-4 light with l = 4 zero.
        jitted = jax.jit(lambda v, t: fit_lighting(v, None, visibility=t, model=SH(4)).coeffs)
        padded = np.concatenate([light, np.zeros((9, 3))])
        assert np.max(np.abs(np.asarray(jitted(exact, transfer)) - padded)) < 1e-11
    assert bool(result.success) and result.light_order == 3 and result.coeffs.shape == (16, 3)
    assert np.max(np.abs(np.asarray(clean.coeffs) - light)) < 1e-12
    seen = np.any(normals != 0, axis=-1)
    design, values = transfer[seen][:, :16] / np.pi, noisy[seen]
    coeffs, *_ = np.linalg.lstsq(design, values, rcond=None)
    assert relative(result.coeffs, coeffs) < 1e-8
    n = design.shape[0]
    bread = np.linalg.inv(design.T @ design)
    residuals = values - design @ coeffs
    errors = np.stack([np.sqrt(np.diag(bread @ (design.T * residuals[:, c] ** 2) @ design @ bread) * n / (n - 16))
                       for c in range(3)], axis=-1)
    assert relative(result.standard_errors, errors) < 1e-8
    # Coverage rows T_k / s_k, s_l = Â_l for l <= 2 and Â_2 = π/4 above; inflation diag(C⁻¹).
    scales = np.array([np.pi] + [2 * np.pi / 3] * 3 + [np.pi / 4] * 12)
    rows = transfer[seen][:, :16] / scales
    coverage = 4 * np.pi * rows.T @ rows / n
    assert relative(result.variance_inflation, np.diag(np.linalg.inv(coverage))) < 1e-8
    report = str(result)
    assert "L3-3" in report and "L33" in report and ("all 48 coefficients" in report or "of 16 coefficients" in report)
    assert result.statistics()["light_order"] == 3 and np.shape(result.statistics()["standard_errors"]) == (16, 3)


@pytest.mark.slow  # two float64 fits of order 3, each its own program
@pytest.mark.parametrize("options", [
    {"loss": Huber(), "per_image": True},
    {"priors": (NonNegative(), Ridge(1e-9)), "select": Selection(clip_level=1e6), "albedo": "map", "mask": True},
], ids=["huber,per_image", "nonnegative,clip,ridge,albedo-map,mask"])
def test_light_order_options(options):
    """Noiseless order-3 light: every option of the shadow-aware fit recovers it at order 3
    (robust losses, per image, the non-negativity prior, the clip level, albedo maps, masks)."""
    with jax.enable_x64(True):
        normals = multiview(8, np.float64)
        transfer = shadowed_random_transfer(normals, 3, seed=3)
        rng = np.random.default_rng(4)
        light = rng.normal(scale=0.3, size=(16, 3))
        light[0] += 6.0
        options = dict(options)
        albedo = rng.uniform(0.5, 1.0, normals.shape[:3] + (1,)) if options.pop("albedo", None) else 1.0
        mask = rng.uniform(size=normals.shape[:3]) > 0.2 if options.pop("mask", None) else None
        images = albedo * (transfer @ light) / np.pi
        result = fit_lighting(images, None, visibility=transfer, model=SH(3), albedo=albedo, mask=mask, **options)
    assert np.all(np.asarray(result.success))
    coeffs = np.asarray(result.coeffs).reshape(-1, 16, 3)
    assert np.max(np.abs(coeffs - light)) < 1e-6
    assert np.all(np.isfinite(np.asarray(result.standard_errors)))


@pytest.mark.slow  # compiles an order-3 fit and its gradient in float64
def test_gradients_at_light_order_3():
    """Central differences (float64) of a scalar of the 16 fitted coefficients, with respect to
    the images and the transfer (whose entries beyond 16 do not enter: zero gradient)."""
    with jax.enable_x64(True):
        normals = multiview(8, np.float64)
        transfer = shadowed_random_transfer(normals, 4, seed=6)
        rng = np.random.default_rng(7)
        images = transfer[..., :16] @ rng.normal(size=(16, 3)) / np.pi + rng.normal(scale=0.01, size=normals.shape)
        weights = jnp.asarray(rng.normal(size=(16, 3)))

        def loss(images, transfer):
            return jnp.sum(fit_lighting(images, None, visibility=transfer, model=SH(3)).coeffs * weights)

        arguments = (jnp.asarray(images), jnp.asarray(transfer))
        gradients = jax.grad(loss, argnums=(0, 1))(*arguments)
        check_against_differences(loss, arguments, gradients, normals, rng)
        assert np.all(np.asarray(gradients[1])[..., 16:] == 0)


def test_light_order_errors():
    """light_order above the transfer's order, without transfer, of the wrong type, or with the
    directional model: one clear error naming the argument."""
    images, normals = noisy_multiview(size=8)
    transfer = np.asarray(unshadowed_transfer(normals, order=3))
    with pytest.raises(InvlightError, match=r"transfer \(6, 8, 8, 16\) is of order 3 .* model=SH\(4\) needs transfer of order >= 4"):
        fit_lighting(images, None, visibility=transfer, model=SH(4))
    with pytest.raises(InvlightError, match=r"model=SH\(3\) needs transfer vectors \(visibility=\.\.\."):
        fit_lighting(images, normals, model=SH(3))
    # SH(order) refuses what is not an integer >= 0 when built (tests/test_fit_options.py); an order
    # below 2 is refused by the fit, which always fits the 9 order-2 coefficients.
    with pytest.raises(InvlightError, match=r"model=SH\(1\): the fit's light order must be an integer >= 2"):
        fit_lighting(images, None, visibility=transfer, model=SH(1))
    for bad in (2.5, True, "3"):
        with pytest.raises(InvlightError, match=r"SH\(order\) takes an integer order >= 0"):
            fit_lighting(images, None, visibility=transfer, model=SH(bad))
    # The directional model has no light order: transfer vectors (an SH visibility) are refused.
    with pytest.raises(InvlightError, match=r"model=Directional\(\.\.\.\) takes a callable visibility"):
        fit_lighting(images, normals, model=Directional(), visibility=transfer)
    with pytest.raises(InvlightError, match=r"fitting 16 coefficients per channel needs at least 16"):
        check_fit_inputs(images, None, transfer=transfer, light_order=3,
                         mask=np.zeros(images.shape[:3], bool) | (np.arange(8) == 0)[:, None], per_image=True)


@pytest.mark.slow  # two float64 fits (a ridge is static: its own program)
def test_unobservable_higher_order_light_fails_clearly():
    """Unshadowed transfer of order 3 (T_3m = Â_3 Y_3m = 0: nothing to see): the fit fails
    with the singular-design message (success False), it does not return NaN as a result; a
    ridge makes it succeed, with the order-3 coefficients 0 and the order-2 ones the light the
    images were rendered with (to their noise)."""
    with jax.enable_x64(True):
        images, normals = noisy_multiview(size=8)
        transfer = np.asarray(unshadowed_transfer(normals, order=3))
        failed = fit_lighting(images, None, visibility=transfer, model=SH(3))
        ridged = fit_lighting(images, None, visibility=transfer, model=SH(3), priors=Ridge(1e-12))
    assert not bool(failed.success) and "singular design matrix" in failed.message
    assert "fit failed" in failed.verdict()
    assert bool(ridged.success) and np.all(np.isfinite(np.asarray(ridged.coeffs)))
    assert np.max(np.abs(np.asarray(ridged.coeffs)[9:])) < 1e-12
    # The order-2 part: the light the images were rendered with, to the noise (σ = 0.01 per pixel).
    assert relative(np.asarray(ridged.coeffs)[:9], random_lighting(0, np.float64)) < 0.02


@pytest.mark.slow  # one float64 fit of order 4 with a ridge (its own program)
def test_an_unobservable_band_leaves_the_others_variance_inflation_alone():
    """Unshadowed transfer of order 4 with a ridge: band 3 is invisible (Â_3 = 0), so its 7
    coefficients are unobservable (infinite inflation); bands 0–2 stay about 1, as without the
    band (the design's rounding-level directions made every coefficient ~1e270, L00 included),
    and band 4 is finite (weak: its rows are Â_4 Y_4m, normalised by Â_2)."""
    with jax.enable_x64(True):
        normals = multiview(8, np.float64)
        transfer = np.asarray(unshadowed_transfer(normals, order=4))
        light = np.zeros((25, 3))
        light[:9] = random_lighting(0, np.float64)
        result = fit_lighting(transfer @ light / np.pi, None, visibility=transfer, model=SH(4), priors=Ridge(1e-12))
    inflation = np.asarray(result.variance_inflation)
    assert np.all(inflation[:9] < 1.2), inflation[:9]
    assert np.all(np.isinf(inflation[9:16]))
    assert np.all(np.isfinite(inflation[16:])) and np.all(inflation[16:] > 10)
    assert "16 of 25 coefficients per channel are weakly determined (bands 3–4: all 16)" in result.verdict()


def test_verdict_groups_many_weak_coefficients_by_band():
    """A transfer whose rows l = 3, 4 are small (weak shadows) leaves those 16 coefficients weak
    (variance inflation 26–157, against about 1 for l ≤ 2): the verdict counts them per band
    instead of naming all 16, and the count it gives is the number of weak coefficients."""
    with jax.enable_x64(True):
        normals = multiview(8, np.float64)
        rng = np.random.default_rng(2)
        seen = np.any(normals != 0, axis=-1)[..., None]
        transfer = np.asarray(unshadowed_transfer(normals, order=4))
        transfer = transfer + seen * rng.normal(scale=0.02, size=transfer.shape) * (np.arange(25) >= 9)
        light = rng.normal(size=(25, 3))
        light[0] += 6.0
        result = fit_lighting(transfer @ light / np.pi, None, visibility=transfer, model=SH(4))
    weak = [name for name, _ in result.weak_coefficients()]
    assert len(weak) == 16 and weak[0] == "L3-3" and weak[-1] == "L44"
    assert "16 of 25 coefficients per channel are weakly determined (bands 3–4: all 16)" in result.verdict()
