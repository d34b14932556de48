"""The joint estimator (``estimate_albedo`` with ``Directional(1)`` and a view): lights, a shared
albedo map and a white GGX lobe recovered from synthetic photos of a known object, its standard
errors against the spread over noise draws, and its refusals."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import sphere_view, unit_vectors
from invlight.errors import InvlightError
from invlight.fit import Cauchy, LeastSquares
from invlight.lights import GGX, Directional
from invlight.photos import AlbedoSettings, SpecularSettings, estimate_albedo

SIZE = 40
VIEW = (0.0, 0.0, 1.0)
TRUTH = {"specular": 0.4, "roughness": 0.08}


def scene(count=10, seed=0):
    """A sphere of two paints under ``count`` lights within 50° of the view, rendered by
    :class:`GGX` (the model under test renders, an independent formula checks it in
    tests/test_lights_ggx.py): normals, noiseless photos (N, H, W, 3), directions, intensities,
    albedo."""
    normals = sphere_view(SIZE, dtype=np.float64)
    rng = np.random.default_rng(seed)
    directions = unit_vectors(400, seed=seed)
    directions = directions[directions[:, 2] > np.cos(np.radians(50))][:count]
    assert len(directions) == count
    intensities = rng.uniform(0.6, 1.4, (count, 3))
    rows = np.arange(SIZE)[:, None] * np.ones((1, SIZE))
    albedo = np.where((rows < SIZE / 2)[..., None], [0.8, 0.5, 0.3], [0.3, 0.6, 0.7])
    model = GGX(1, VIEW)
    inside = np.linalg.norm(normals, axis=-1) > 0
    photos = np.zeros((count, SIZE, SIZE, 3))
    for i in range(count):
        params = {"directions": directions[i:i + 1], "intensities": intensities[i:i + 1], **TRUTH}
        photos[i][inside] = model.shade_numpy(params, normals[inside], albedo=albedo[inside])
    return normals, photos, directions, intensities, albedo


def angles(a, b):
    """Degrees between unit vectors (atan2 of the cross and dot products: exact near 0)."""
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.sum(a * b, axis=-1)))


SETTINGS = AlbedoSettings(view=VIEW, specular=SpecularSettings(solve_pixels=SIZE * SIZE))


def test_the_joint_estimate_recovers_lights_albedo_and_lobe_from_noiseless_photos():
    normals, photos, directions, intensities, albedo = scene()
    result = estimate_albedo(photos, normals, model=Directional(1), settings=SETTINGS)
    fitted = np.asarray(result.lighting.params["directions"][:, 0], np.float64)
    assert angles(fitted, directions).max() < 0.01
    # Intensities, albedo and k_s up to the one overall scale: ratios are exact.
    found = np.asarray(result.lighting.params["intensities"][:, 0], np.float64)
    ratio = found / intensities
    assert np.allclose(ratio / ratio.mean(), 1.0, atol=1e-4)
    reflectance = result.reflectance
    assert reflectance.roughness == pytest.approx(TRUTH["roughness"], rel=1e-3)
    assert reflectance.specular * ratio.mean() == pytest.approx(TRUTH["specular"], rel=1e-3)
    inside = result.used
    assert np.allclose(result.albedo[inside] * ratio.mean(), albedo[inside], rtol=1e-3)
    assert reflectance.converged and reflectance.robust == "huber"
    assert result.lighting.model == Directional(1, "none") and result.lighting.scale_ambiguous


def test_without_the_lobe_the_same_photos_give_worse_lights():
    """The lobe is what the estimate needs on a glossy object: the Lambertian joint fit of the
    same photos (``lobe="none"``) is degrees off, the highlights biasing it."""
    normals, photos, directions, _, _ = scene()
    lambertian = AlbedoSettings(view=VIEW, specular=SpecularSettings(lobe="none", solve_pixels=SIZE * SIZE))
    result = estimate_albedo(photos, normals, model=Directional(1), settings=lambertian)
    fitted = np.asarray(result.lighting.params["directions"][:, 0], np.float64)
    assert angles(fitted, directions).mean() > 0.5
    assert result.reflectance.specular == 0.0


def test_an_albedo_per_region_of_one_pixel_each_is_the_per_pixel_solve():
    """The region form of the projected normal equations (``labels``), with every pixel its own
    region, is the per-pixel form: the same objective, Schur complement and gradient."""
    import jax

    from invlight.photos.joint import normal_equations

    normals, photos, directions, intensities, _ = scene(count=4)
    inside = np.linalg.norm(normals, axis=-1) > 0
    values = photos[:, inside]
    weights = np.ones_like(values)
    with jax.enable_x64(True):
        arguments = (values, weights, normals[inside], directions + 0.01, np.concatenate([intensities, 0.1 * intensities], 1),
                     0.3, np.log(0.1), -0.4, np.array(VIEW))
        per_pixel = normal_equations(*arguments)
        regions = normal_equations(*arguments, labels=np.arange(values.shape[1]), regions=values.shape[1])
    for a, b in zip(per_pixel, regions):
        np.testing.assert_allclose(np.asarray(b), np.asarray(a), rtol=1e-10, atol=1e-12)


def test_the_schur_complement_is_the_dense_jacobians():
    """The compact normal equations against the textbook form of variable projection written
    with a dense Jacobian of the unprojected model (independent of the compact assembly): with
    J_θ and J_a the Jacobians of the pixels with respect to the other parameters and to the
    albedo, S = J_θᵀWJ_θ − J_θᵀWJ_a (J_aᵀWJ_a)⁻¹ J_aᵀWJ_θ and g = J_θᵀW r at the projected
    albedo, for random weights, an ambient, a lobe and a grazing coefficient."""
    import jax
    import jax.numpy as jnp

    from invlight.fit import directions_of
    from invlight.photos.joint import normal_equations

    rng = np.random.default_rng(5)
    count, pixels, channels = 3, 40, 3
    normals = unit_vectors(400, seed=5)
    normals = normals[normals[:, 2] > 0.2][:pixels]
    start = unit_vectors(400, seed=6)
    start = start[start[:, 2] > 0.8][:count]
    values = rng.uniform(0.1, 1.0, (count, pixels, channels))
    weights = rng.uniform(0.2, 1.0, (count, pixels, channels))
    columns = np.concatenate([rng.uniform(0.5, 1.5, (count, channels)), rng.uniform(0.0, 0.1, (count, channels))], 1)
    specular, log_alpha, grazing = 0.3, np.log(0.1), -0.4
    k = 2 + 2 * channels
    model = GGX(1, VIEW)
    with jax.enable_x64(True):
        _, schur, gradient, albedo, residuals = normal_equations(values, weights, normals, start, columns, specular,
                                                                 log_alpha, grazing, np.array(VIEW))

        def pixels_of(theta, albedo):
            local = theta[: count * k].reshape(count, k)
            directions = directions_of(local[:, :2], jnp.asarray(start))
            out = []
            for i in range(count):
                params = {"directions": directions[i:i + 1], "intensities": local[i:i + 1, 2:2 + channels],
                          "specular": theta[-3], "roughness": jnp.exp(theta[-2]), "grazing": theta[-1]}
                out.append(model.shade(params, jnp.asarray(normals), albedo=albedo) + albedo * local[i, 2 + channels:])
            return jnp.stack(out).reshape(-1)

        theta = jnp.concatenate([jnp.concatenate([jnp.zeros((count, 2)), jnp.asarray(columns)], 1).reshape(-1),
                                 jnp.asarray([specular, log_alpha, grazing])])
        a = jnp.asarray(albedo)
        j_theta = np.asarray(jax.jacfwd(pixels_of, 0)(theta, a))
        j_albedo = np.asarray(jax.jacfwd(pixels_of, 1)(theta, a)).reshape(j_theta.shape[0], -1)
        r = values.reshape(-1) - np.asarray(pixels_of(theta, a))
    w = weights.reshape(-1)
    np.testing.assert_allclose(np.asarray(residuals).reshape(-1), r, atol=1e-12)
    np.testing.assert_allclose(j_albedo.T @ (w * r), 0.0, atol=1e-10)  # the albedo is projected
    a_block = j_albedo.T @ (w[:, None] * j_albedo)
    cross = j_theta.T @ (w[:, None] * j_albedo)
    dense = j_theta.T @ (w[:, None] * j_theta) - cross @ np.linalg.solve(a_block, cross.T)
    np.testing.assert_allclose(np.asarray(schur), dense, rtol=1e-9, atol=1e-9 * np.abs(dense).max())
    np.testing.assert_allclose(np.asarray(gradient), j_theta.T @ (w * r), rtol=1e-9,
                               atol=1e-9 * np.abs(j_theta.T @ (w * r)).max())


def test_the_projected_gradient_is_the_objectives_derivative():
    """The gradient side of the normal equations (Jᵀ W r with the albedo projected out, the
    variable-projection gradient) against central differences of the projected objective, in
    every parameter: both tangent angles, I and the ambient T of every photo and channel, k_s,
    log α and the diffuse term's grazing coefficient k."""
    import jax

    from invlight.fit import directions_of
    from invlight.photos.joint import normal_equations, objective_terms

    normals, photos, directions, intensities, _ = scene(count=3)
    inside = np.linalg.norm(normals, axis=-1) > 0
    values = photos[:, inside]
    weights = np.ones_like(values)
    with jax.enable_x64(True):
        start = (directions + 0.02, np.concatenate([intensities, 0.1 * intensities], 1), 0.3, np.log(0.1), -0.4)
        start = (np.asarray(directions_of(np.zeros((3, 2)), start[0])),) + start[1:]
        common = (values, weights, normals[inside])
        _, _, gradient, _, _ = normal_equations(*common, *start, np.array(VIEW))
        count, columns = start[1].shape
        k = 2 + columns

        def objective(theta):
            local = theta[: count * k].reshape(count, k)
            moved = directions_of(local[:, :2], start[0])
            return float(objective_terms(*common, moved, start[1] + local[:, 2:], start[2] + theta[-3],
                                         start[3] + theta[-2], start[4] + theta[-1], np.array(VIEW))[0])

        h = 1e-6
        numeric = np.array([(objective(h * e) - objective(-h * e)) / (2 * h) for e in np.eye(count * k + 3)])
    # S δ = g is the Gauss–Newton step: g = −∂(½ Σ w r²)/∂θ.
    np.testing.assert_allclose(np.asarray(gradient), -numeric, rtol=1e-5, atol=1e-7 * np.abs(numeric).max())


def test_a_constant_ambient_is_fitted_with_the_lights():
    """Photos with an ambient light (pixel += albedo × T_i): with ``ambient="constant"`` the
    lights and the ambients' ratios to the intensities come back exactly; without, the lights
    are off."""
    normals, photos, directions, intensities, albedo = scene()
    inside = np.linalg.norm(normals, axis=-1) > 0
    ambient = 0.05 * intensities[::-1]
    photos = photos + inside[None, ..., None] * albedo[None] * ambient[:, None, None, :]
    settings = AlbedoSettings(view=VIEW, specular=SpecularSettings(solve_pixels=SIZE * SIZE, ambient="constant"))
    result = estimate_albedo(photos, normals, model=Directional(1), settings=settings)
    fitted = np.asarray(result.lighting.params["directions"][:, 0], np.float64)
    assert angles(fitted, directions).max() < 0.01
    assert result.lighting.model == Directional(1, "constant")
    found = np.asarray(result.lighting.params["ambient"][:, 0], np.float64) * (0.5 / np.sqrt(np.pi))
    light = np.asarray(result.lighting.params["intensities"][:, 0], np.float64)
    np.testing.assert_allclose(found / light, ambient / intensities, rtol=2e-3)
    plain = estimate_albedo(photos, normals, model=Directional(1), settings=SETTINGS)
    assert angles(np.asarray(plain.lighting.params["directions"][:, 0], np.float64), directions).mean() > 0.1


def test_a_relative_residual_scale_keeps_an_exact_model_exact():
    """``residual_scale="relative"`` weighs each residual by the model's brightness there; on
    photos the model explains exactly, the lights come back as with the constant scale, and a
    cast shadow (a dark band in some photos) is discounted by a Cauchy loss as with it."""
    normals, photos, directions, _, _ = scene()
    band = np.zeros(photos.shape[1:3], bool)
    band[24:30, 5:35] = True
    shadowed = photos.copy()
    shadowed[::3, band] *= 0.2
    for residual_scale in ("constant", "relative"):
        settings = AlbedoSettings(view=VIEW, specular=SpecularSettings(solve_pixels=SIZE * SIZE,
                                                                       residual_scale=residual_scale))
        exact = estimate_albedo(photos, normals, model=Directional(1), settings=settings)
        error = angles(np.asarray(exact.lighting.params["directions"][:, 0], np.float64), directions)
        assert error.max() < 0.01, (residual_scale, error)
        robust = estimate_albedo(shadowed, normals, model=Directional(1), loss=Cauchy(), settings=settings)
        plain = estimate_albedo(shadowed, normals, model=Directional(1), loss=LeastSquares(), settings=settings)
        robust_error = angles(np.asarray(robust.lighting.params["directions"][:, 0], np.float64), directions)
        plain_error = angles(np.asarray(plain.lighting.params["directions"][:, 0], np.float64), directions)
        assert robust_error.mean() < 0.5 * plain_error.mean(), (residual_scale, robust_error, plain_error)


def test_superpixel_regions_keep_the_lights_of_a_two_paint_object():
    """``segments``: the light solve's albedo is constant on superpixels of a first albedo
    estimate; on an object painted in two flat paints the superpixels follow the paints and the
    lights come back nearly as with a per-pixel albedo."""
    normals, photos, directions, _, _ = scene()
    for segments in (1, 30):
        settings = AlbedoSettings(view=VIEW, specular=SpecularSettings(solve_pixels=SIZE * SIZE, segments=segments))
        result = estimate_albedo(photos, normals, model=Directional(1), settings=settings)
        error = angles(np.asarray(result.lighting.params["directions"][:, 0], np.float64), directions)
        if segments == 1:
            assert error.mean() > 0.02  # one albedo for two paints: the model is wrong
        else:
            # Most lights exact; a superpixel that straddles the paints' border is a wrong model
            # for its pixels, which the (Huber) loss only bounds: 0.05° on one of the ten.
            assert np.median(error) < 1e-3 and error.max() < 0.1, error


@pytest.mark.slow
def test_standard_errors_match_the_spread_over_noise_draws():
    """20 draws of Gaussian noise (σ = 0.5% of the mean pixel): each light's direction error
    components and the lobe's roughness spread as their standard errors say (ratio 0.7–1.3)."""
    normals, photos, directions, _, _ = scene(count=8, seed=3)
    noise = 0.005 * photos[photos > 0].mean()
    inside = np.linalg.norm(normals, axis=-1) > 0
    rng = np.random.default_rng(7)
    settings = AlbedoSettings(view=VIEW, specular=SpecularSettings(solve_pixels=SIZE * SIZE, tolerance_floor=0.0))
    errors, ses, roughness, roughness_se = [], [], [], []
    for _ in range(20):
        noisy = photos + rng.normal(0.0, noise, photos.shape) * inside[None, ..., None]
        result = estimate_albedo(noisy, normals, model=Directional(1), loss=None, settings=settings)
        fitted = np.asarray(result.lighting.params["directions"][:, 0], np.float64)
        errors.append(angles(fitted, directions))
        ses.append(np.asarray(result.lighting.param_errors["directions"][:, 0], np.float64))
        roughness.append(result.reflectance.roughness)
        roughness_se.append(result.reflectance.roughness_error)
    errors, ses = np.array(errors), np.array(ses)
    # The angle between fit and truth is the norm of two tangent components of equal variance:
    # its root mean square over draws is √(var u + var v), what the standard error states.
    ratio = np.sqrt(np.mean(errors**2, axis=0)) / ses.mean(axis=0)
    assert np.all((ratio > 0.7) & (ratio < 1.3)), ratio
    ratio = np.std(roughness) / np.mean(roughness_se)
    assert 0.7 < ratio < 1.3, ratio


@pytest.mark.parametrize("grazing", [-0.6, 0.8])
def test_a_diffuse_falloff_other_than_lamberts_is_fitted_with_the_lights(grazing):
    """Photos whose diffuse term is c (1 + k (1 − c)⁵) (a glazed surface's faster falloff, k < 0,
    or a rough one's slower, k > 0): with ``diffuse="fitted"`` k, the lobe and the lights come
    back exactly and the photos are explained to rounding; Lambert's cosine leaves a residual of
    a few parts in a thousand of the pixel values. (On this sphere the falloff alone moves the
    Lambertian fit's lights by < 0.01°: the term explains pixels, it is not a direction fix.)"""
    normals, _, directions, intensities, albedo = scene()
    inside = np.linalg.norm(normals, axis=-1) > 0
    photos = np.zeros((len(directions), SIZE, SIZE, 3))
    for i in range(len(directions)):
        params = {"directions": directions[i:i + 1], "intensities": intensities[i:i + 1], **TRUTH,
                  "grazing": np.asarray(grazing)}
        photos[i][inside] = GGX(1, VIEW).shade_numpy(params, normals[inside], albedo=albedo[inside])
    fitted_settings = AlbedoSettings(view=VIEW, specular=SpecularSettings(solve_pixels=SIZE * SIZE, diffuse="fitted"))
    result = estimate_albedo(photos, normals, model=Directional(1), settings=fitted_settings)
    fitted = np.asarray(result.lighting.params["directions"][:, 0], np.float64)
    assert angles(fitted, directions).max() < 1e-3
    assert result.reflectance.grazing == pytest.approx(grazing, abs=1e-4)
    assert 0.0 < result.reflectance.grazing_error < 1e-2
    assert result.reflectance.roughness == pytest.approx(TRUTH["roughness"], rel=1e-3)
    mean_value = photos[:, inside].mean()
    assert np.max(result.lighting.rms) < 1e-6 * mean_value
    lambert = estimate_albedo(photos, normals, model=Directional(1), settings=SETTINGS)
    assert lambert.reflectance.grazing == 0.0 and lambert.reflectance.grazing_error == 0.0
    assert np.mean(lambert.lighting.rms) > 1e-3 * mean_value


def test_bad_inputs_are_refused_with_a_clear_error():
    normals, photos, _, _, _ = scene(count=3)
    with pytest.raises(InvlightError, match="N >= 2 images"):
        estimate_albedo(photos[:1], normals, model=Directional(1), settings=SETTINGS)
    with pytest.raises(InvlightError, match="unit direction"):
        AlbedoSettings(view=(0, 0, 2))
    saturated = np.ones(photos.shape[:3], bool)
    with pytest.raises(InvlightError, match="fewer than 8 usable pixels"):
        estimate_albedo(photos, normals, model=Directional(1), saturated=saturated, settings=SETTINGS)
    with pytest.raises(InvlightError, match="SpecularSettings"):
        SpecularSettings(min_roughness=0.2, max_roughness=0.1)
    for bad, message in ((dict(loss="l2"), "loss=...\\) must be cauchy, huber or none; got 'l2'"),
                         (dict(segments=-1), "segments=...\\) must be an integer >= 0; got -1"),
                         (dict(ambient="sky"), "ambient=...\\) must be none or constant; got 'sky'"),
                         (dict(residual_scale="log"), "residual_scale=...\\) must be constant or relative"),
                         (dict(relative_floor=0.0), "relative_floor=...\\) must be a number in \\(0"),
                         (dict(diffuse="oren-nayar"), "diffuse=...\\) must be lambert or fitted; got 'oren-nayar'"),
                         (dict(min_grazing=-1.5), "min_grazing=...\\) must be a number in \\[-1.0, 0.0\\]"),
                         (dict(max_grazing=-0.1), "max_grazing=...\\) must be a number in \\[0.0")):
        with pytest.raises(InvlightError, match=message):
            SpecularSettings(**bad)


def one_command(folder, out):
    from typer.testing import CliRunner

    from invlight.cli import app

    return CliRunner().invoke(app, ["fit", str(folder / "photos"), str(folder / "normals.npy"), "--colorspace",
                                    "linear", "--model", "directional", "--albedo", "estimate", "--albedo-view",
                                    "0,0,1", "-o", str(out / "lights.json")])


@pytest.mark.parametrize("case, message", [
    ("sizes", "image is 40×38 pixels but the normal map"),
    ("saturated", "fewer than 8 usable pixels"),
    ("one photo", "N >= 2 images"),
])
def test_the_one_command_refuses_bad_photos_in_one_line_and_writes_nothing(tmp_path, case, message, monkeypatch):
    from invlight.io import write_exr, write_png

    monkeypatch.setenv("INVLIGHT_COMPILATION_CACHE", "")
    normals, photos, _, _, _ = scene(count=3)
    folder, out = tmp_path / "in", tmp_path / "out"
    (folder / "photos").mkdir(parents=True)
    out.mkdir()
    np.save(folder / "normals.npy", normals.astype(np.float32))
    for i, photo in enumerate(photos[:1] if case == "one photo" else photos):
        if case == "sizes" and i == 1:
            photo = photo[:-2]
        if case == "saturated":
            write_png(folder / "photos" / f"p{i}.png", np.ones_like(photo), bit_depth=16, encoding="linear")
        else:
            write_exr(folder / "photos" / f"p{i}.exr", photo.astype(np.float32))
    result = one_command(folder, out)
    assert result.exit_code == 1, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("invlight: error:") and message in lines[0], result.stderr
    assert list(out.iterdir()) == []
