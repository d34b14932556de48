"""The shadow-aware fit: ``fit_lighting(images, None, transfer=T)``, pixel = albedo · T·L / π.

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
from invlight.fit import check_fit_inputs, fit_lighting, used_pixels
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
    {}, {"per_image": True}, {"robust": "huber"}, {"nonnegative": True, "clip_level": 2.5},
], ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()) or "plain")
def test_unshadowed_transfer_equals_the_normals_fit(options):
    """T = Â_l Y_lm(n) (of order 3: the 7 extra entries must not enter) gives the normals fit
    to 1e-9 relative in float64: coefficients, standard errors, RMS, conditioning, coverage."""
    with jax.enable_x64(True):
        images, normals = noisy_multiview()
        transfer = np.asarray(unshadowed_transfer(normals, order=3))
        plain = fit_lighting(images, normals, **options)
        shadowed = fit_lighting(images, None, transfer=transfer, **options)
        both = fit_lighting(images, normals, transfer=transfer, **options)
        assert np.all(np.asarray(shadowed.success))
        for result in (shadowed, both):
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
        b = fit_lighting(images, None, transfer=transfer, mask=mask)
        assert relative(b.coeffs, a.coeffs) < 1e-9
        one = sphere_view(16, dtype=np.float64)
        image = render(random_lighting(3, np.float64), one)
        shared = fit_lighting(np.stack([image, image]), None, transfer=np.asarray(unshadowed_transfer(one)),
                              albedo=np.array([1.0, 1.0, 1.0]))
        assert relative(shared.coeffs, fit_lighting(np.stack([image, image]), one).coeffs) < 1e-9


def test_bad_transfer_inputs():
    images, normals = noisy_multiview(size=8)
    with pytest.raises(InvlightError, match=r"K >= 9"):
        fit_lighting(images, None, transfer=np.ones(images.shape[:3] + (4,)))
    with pytest.raises(InvlightError, match=r"normals are needed"):
        fit_lighting(images, None)
    with pytest.raises(InvlightError, match=r"do not match the images' size"):
        fit_lighting(images, None, transfer=np.ones((6, 7, 8, 9)))
    with pytest.raises(InvlightError, match=r"no pixel has a usable transfer vector"):
        fit_lighting(images, None, transfer=np.zeros(images.shape[:3] + (9,)), throw=True)
    with pytest.raises(InvlightError, match=r"usable transfer vector, in the mask"):
        check_fit_inputs(images, None, transfer=np.asarray(unshadowed_transfer(normals)),
                         mask=np.zeros(images.shape[:3], bool) | (np.arange(8) == 0)[:, None], per_image=True)


@pytest.mark.slow  # compiles the fit and its gradient in float64 (about 20 s on 2 cores)
@pytest.mark.parametrize("options", [{}, {"robust": "huber"}, {"per_image": True}], ids=["plain", "huber", "per_image"])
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
            coeffs = fit_lighting(images, None, transfer=transfer, albedo=albedo, **options).coeffs
            return jnp.sum(jnp.mean(jnp.reshape(coeffs, (-1, 9, 3)), axis=0) * weights)

        arguments = (jnp.asarray(images), jnp.asarray(transfer), jnp.asarray(albedo))
        gradients = jax.grad(loss, argnums=(0, 1, 2))(*arguments)
        for index, gradient in enumerate(gradients):
            direction = rng.normal(size=arguments[index].shape)
            if index == 1:
                # Perturbing a background row (T = 0) would make it a used pixel: a jump, not a
                # derivative. Move only the rows the fit uses.
                direction = direction * np.any(normals != 0, axis=-1)[..., None]
            analytic, numeric = directional_derivatives(loss, arguments, index, np.asarray(gradient), direction)
            assert analytic == pytest.approx(numeric, rel=1e-5, abs=1e-9), index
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
    return dict(
        mesh=mesh, gbuffers=gbuffers, envmap=envmap, format=format, normals=normals,
        seen=np.any(normals != 0, axis=-1),
        truth=np.asarray(prefilter(envmap, format=format), np.float64),
        transfer=lambda samples: np.stack([pixel_transfer(mesh, g, samples=samples) for g in gbuffers]).astype(np.float64),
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
        shadowed = fit_lighting(images, None, transfer=scene["transfer"](256))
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

    Measured (4 views of 32 × 32, T at 256 samples): shadow-aware fit 2.17%, plain fit 15.2%,
    unshadowed sphere fit 1.23% (the order-2 truncation of this map's irradiance); with
    48 × 48 views 2.1%, 15.3%, 1.2%, and T_ref·L_true (the prefiltered truth through a
    4096-sample T) 3.8%: the 0.5% bound holds for order-2 light (test above), not for the
    shadows of this map's sun, which no 9-coefficient light can reproduce.
    Asserted: shadow-aware < plain / 4 and < 3 × sphere.
    """
    from invlight.irradiance import irradiance
    from invlight.render import render_image

    images = np.stack([
        render_image(scene["envmap"], g, format=scene["format"], shadows=True, mesh=scene["mesh"],
                     shadow_resolution=32)
        for g in scene["gbuffers"]
    ]).astype(np.float64)
    normals, seen = scene["normals"], scene["seen"]
    transfer = scene["transfer"](256)
    with jax.enable_x64(True):
        shadowed = fit_lighting(images, None, transfer=transfer)
        plain = fit_lighting(images, normals)
        sphere, sphere_normals, sphere_images = sphere_fit(scene)
    measured = np.pi * images[seen]
    shadow_error = rms_relative(transfer[seen][:, :9] @ np.asarray(shadowed.coeffs), measured)
    plain_error = rms_relative(np.asarray(irradiance(np.asarray(plain.coeffs), normals[seen])), measured)
    on_sphere = np.any(sphere_normals != 0, axis=-1)
    sphere_error = rms_relative(
        np.asarray(irradiance(np.asarray(sphere.coeffs), sphere_normals[on_sphere])), np.pi * sphere_images[on_sphere])
    print(f"full map, shadowed irradiance: shadow-aware {shadow_error:.4%}, plain {plain_error:.4%}, "
          f"sphere {sphere_error:.4%}")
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
