"""invlight.lights: the light models' shading, SH projection, initial guess and file entry,
each against an independent form (the irradiance module's polynomial, quadrature of the
rendering integral, the Legendre expansion of a clamped cosine)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from invlight.errors import InvlightError
from invlight.irradiance import shade
from invlight.lights import SH, Directional, LightModel, first_order_fit
from invlight.sh import clamped_cosine_coefficients, sh_basis


def unit(rng, count):
    v = rng.normal(size=(count, 3))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def quadrature(size=400):
    """Directions and weights of a midpoint rule over the sphere (θ, φ)."""
    theta = (np.arange(size) + 0.5) * np.pi / size
    phi = (np.arange(2 * size) + 0.5) * np.pi / size
    t, p = np.meshgrid(theta, phi, indexing="ij")
    directions = np.stack([np.sin(t) * np.cos(p), np.sin(t) * np.sin(p), np.cos(t)], axis=-1).reshape(-1, 3)
    weights = (np.sin(t) * (np.pi / size) ** 2).reshape(-1)
    return directions, weights


def test_sh_order_2_shading_is_the_irradiance_modules_polynomial():
    rng = np.random.default_rng(0)
    normals, coeffs = unit(rng, 200), rng.normal(size=(9, 3))
    with jax.enable_x64(True):
        ours = SH(2).shade({"coeffs": jnp.asarray(coeffs)}, jnp.asarray(normals), albedo=0.7)
        reference = shade(jnp.asarray(coeffs), jnp.asarray(normals), albedo=0.7)
        np.testing.assert_allclose(ours, reference, rtol=1e-12, atol=1e-12)


def test_sh_order_4_irradiance_is_the_rendering_integral():
    # E(n) = ∫ L(ω) max(0, n·ω) dω with L = Σ L_k Y_k: an independent quadrature.
    rng = np.random.default_rng(1)
    normals, coeffs = unit(rng, 12), rng.normal(size=(25, 2))
    directions, weights = quadrature()
    radiance = np.asarray(sh_basis(directions, order=4), np.float64) @ coeffs
    cosines = np.maximum(normals @ directions.T, 0.0)
    reference = (cosines * weights) @ radiance
    with jax.enable_x64(True):
        ours = np.asarray(SH(4).irradiance({"coeffs": jnp.asarray(coeffs)}, jnp.asarray(normals)))
    np.testing.assert_allclose(ours, reference, atol=2e-4 * np.abs(reference).max())


def test_sh_with_transfer_vectors_is_their_dot_product_and_ignores_higher_entries():
    rng = np.random.default_rng(2)
    coeffs, transfer = rng.normal(size=(9, 3)), rng.normal(size=(5, 16))
    ours = SH(2).irradiance({"coeffs": jnp.asarray(coeffs)}, None, visibility=jnp.asarray(transfer))
    np.testing.assert_allclose(ours, transfer[:, :9] @ coeffs, rtol=1e-5, atol=1e-5)


def test_directional_shading_is_the_sum_of_clamped_cosines_and_the_ambient():
    rng = np.random.default_rng(3)
    normals = unit(rng, 100)
    model = Directional(2, "linear")
    params = {"directions": unit(rng, 2), "intensities": rng.uniform(0.5, 2, (2, 3)),
              "ambient": rng.normal(size=(4, 3)) * 0.2}
    visibility = rng.uniform(0, 1, (100, 2))
    expected = np.zeros((100, 3))
    for k in range(2):
        expected += visibility[:, k:k + 1] * np.maximum(normals @ params["directions"][k], 0)[:, None] \
            * params["intensities"][k]
    # the ambient's irradiance: Â_l A_lm Y_lm(n), l <= 1, from the SH basis and Â_l directly
    a_hat = clamped_cosine_coefficients(1, per_coefficient=True)
    with jax.enable_x64(True):
        basis = np.asarray(sh_basis(jnp.asarray(normals), order=1))
    expected += basis @ (a_hat[:, None] * params["ambient"])
    ours = model.shade_numpy(params, normals, albedo=0.5, visibility=visibility)
    np.testing.assert_allclose(ours, 0.5 * expected / np.pi, rtol=1e-12, atol=1e-12)
    assert ours.dtype == np.float64


def test_a_lights_sh_projection_shades_as_the_clamped_cosines_order_2_truncation():
    # Σ_{l<=2} Â_l (2l+1)/(4π) P_l(n·ω) is the order-2 part of max(0, n·ω) (addition theorem).
    rng = np.random.default_rng(4)
    normals, direction = unit(rng, 50), unit(rng, 1)
    model = Directional(1, "none")
    params = {"directions": direction, "intensities": np.array([[2.0]]), "ambient": np.zeros((0, 1))}
    with jax.enable_x64(True):
        projected = model.sh_coefficients(jax.tree_util.tree_map(jnp.asarray, params))
        ours = np.asarray(SH(2).irradiance({"coeffs": projected}, jnp.asarray(normals)))[:, 0]
    x = normals @ direction[0]
    a_hat = clamped_cosine_coefficients(2)
    legendre = [np.ones_like(x), x, (3 * x**2 - 1) / 2]
    expected = 2.0 * sum(a_hat[l] * (2 * l + 1) / (4 * np.pi) * legendre[l] for l in range(3))
    np.testing.assert_allclose(ours, expected, rtol=1e-10, atol=1e-10)
    # An ambient-only model's projection is exact: the same shading through SH(2).
    ambient = Directional(1, "linear")
    params = {"directions": direction, "intensities": np.zeros((1, 3)), "ambient": rng.normal(size=(4, 3))}
    coeffs = np.asarray(ambient.sh_coefficients(jax.tree_util.tree_map(jnp.asarray, params)))
    np.testing.assert_allclose(SH(2).shade_numpy({"coeffs": coeffs}, normals), ambient.shade_numpy(params, normals),
                               atol=1e-6)


def test_the_first_order_fit_and_the_initial_guess():
    rng = np.random.default_rng(5)
    # Fibonacci points: normals spread evenly over the sphere, so that the fit's l <= 1 band is
    # the clamped cosine's own (no aliasing of its l = 2, 4, ... bands).
    k = np.arange(2000) + 0.5
    z, phi = 1 - 2 * k / 2000, np.pi * (1 + 5**0.5) * k
    normals = np.stack([np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), z], axis=-1)
    truth = rng.normal(size=(4, 3))
    truth[0] = 3.0
    values = SH(1).shade_numpy({"coeffs": truth}, normals, albedo=0.8)
    with jax.enable_x64(True):
        fitted = np.asarray(first_order_fit(jnp.asarray(values), jnp.ones(2000), jnp.asarray(normals), 0.8))
    np.testing.assert_allclose(fitted, truth, rtol=1e-6, atol=1e-6)
    # A light seen from every side: the l = 1 band of max(0, n·ω) points at ω exactly.
    light = np.array([0.3, -0.5, 0.81])
    light /= np.linalg.norm(light)
    model = Directional(2, "constant")
    params = {"directions": np.stack([light, light]), "intensities": np.full((2, 3), 0.5), "ambient": np.zeros((1, 3))}
    values = model.shade_numpy(params, normals)
    with jax.enable_x64(True):
        start = model.initial(first_order_fit(jnp.asarray(values), jnp.ones(2000), jnp.asarray(normals)))
    assert np.degrees(np.arccos(np.clip(np.asarray(start["directions"]) @ light, -1, 1))).max() < 0.1
    assert start["intensities"].shape == (2, 3) and start["ambient"].shape == (1, 3)
    assert SH(3).initial(np.ones((4, 3)))["coeffs"].shape == (16, 3)


def test_shading_is_traceable_and_its_gradient_is_central_differences():
    rng = np.random.default_rng(6)
    normals = jnp.asarray(unit(rng, 30))
    model = Directional(1, "constant")
    with jax.enable_x64(True):
        params = {"directions": jnp.asarray([[0.2, 0.3, 0.93]]) / jnp.linalg.norm(jnp.asarray([0.2, 0.3, 0.93])),
                  "intensities": jnp.asarray([[1.0, 2.0, 0.5]]), "ambient": jnp.asarray([[0.1, 0.2, 0.3]])}
        normals = normals.astype(jnp.float64)

        def loss(p):
            return jnp.sum(model.shade(p, normals) ** 2)

        gradient = jax.jit(jax.grad(loss))(params)
        step = 1e-6
        for key in params:
            flat = np.asarray(params[key]).ravel()
            for i in range(flat.size):
                up, down = flat.copy(), flat.copy()
                up[i] += step
                down[i] -= step
                shape = params[key].shape
                plus = loss({**params, key: jnp.asarray(up.reshape(shape))})
                minus = loss({**params, key: jnp.asarray(down.reshape(shape))})
                np.testing.assert_allclose(np.asarray(gradient[key]).ravel()[i], (plus - minus) / (2 * step),
                                           rtol=1e-6, atol=1e-8)
        doubled = {**params, "intensities": 2 * params["intensities"], "ambient": 2 * params["ambient"]}
        stacked = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b]), params, doubled)
        batched = jax.vmap(lambda p: model.shade(p, normals))(stacked)
        np.testing.assert_allclose(batched[1][:, 0], 2 * batched[0][:, 0], rtol=1e-12)


def test_file_entries_round_trip_and_models_validate_when_built():
    rng = np.random.default_rng(7)
    model = Directional(2, "linear")
    params = {"directions": unit(rng, 2), "intensities": rng.uniform(size=(2, 3)), "ambient": rng.normal(size=(4, 3))}
    errors = {"directions": np.array([0.5, 0.7]), "intensities": np.full((2, 3), 0.01), "ambient": np.full((4, 3), 0.1)}
    entry = model.entry(params, errors)
    assert entry["model"] == "directional" and entry["lights"][0]["direction_error_degrees"] == 0.5
    back = model.from_entry(entry)
    for key in params:
        np.testing.assert_array_equal(back[key], params[key])
    sh = SH(2)
    coeffs = rng.normal(size=(9, 3))
    np.testing.assert_array_equal(sh.from_entry(sh.entry({"coeffs": coeffs}))["coeffs"], coeffs)
    with pytest.raises(InvlightError, match="holds .9, C. coefficients"):
        sh.from_entry({"coefficients": np.zeros((16, 3)).tolist()})
    with pytest.raises(InvlightError, match="holds 2 lights; got 1"):
        model.from_entry({"lights": entry["lights"][1:]})
    for bad, message in ((lambda: SH(-1), "SH.order. takes an integer order >= 0"),
                         (lambda: SH(2.5), "SH.order."), (lambda: Directional(0), "count >= 1"),
                         (lambda: Directional(1, "cubic"), "must be one of constant, linear, none")):
        with pytest.raises(InvlightError, match=message):
            bad()
    assert isinstance(sh, LightModel) and hash(SH(2)) == hash(SH()) and SH(2) == SH()
    assert model.zeros(3)["ambient"].shape == (4, 3)
