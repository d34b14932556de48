"""``invlight.lights.GGX``: the lobe against its formulas written out independently, its
normalisation, where its peak sits, gradients, and validation."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from invlight.errors import InvlightError
from invlight.lights import GGX, ggx_distribution, smith_masking, specular_lobe


def test_the_distribution_is_normalised_over_the_half_vectors():
    """∫ D(θ_h) cos θ_h dω_h = 1 (Walter et al. 2007, eq 4), by quadrature in θ."""
    theta = np.linspace(0.0, np.pi / 2, 200001)
    for alpha in (0.03, 0.1, 0.3, 0.8):
        d = np.asarray(ggx_distribution(jnp.asarray(np.cos(theta)), alpha), np.float64)
        integral = np.trapezoid(d * np.cos(theta) * np.sin(theta), theta) * 2 * np.pi
        assert integral == pytest.approx(1.0, rel=1e-4)


def test_the_masking_term_is_one_head_on_symmetric_and_at_most_one():
    assert float(smith_masking(1.0, 1.0, 0.3)) == pytest.approx(1.0, abs=1e-7)
    cl, cv = np.meshgrid(np.linspace(0.01, 1, 30), np.linspace(0.01, 1, 30))
    g = np.asarray(smith_masking(jnp.asarray(cl), jnp.asarray(cv), 0.2))
    assert np.allclose(g, g.T) and np.all(g <= 1 + 1e-6) and np.all(g > 0)


def lobe_by_hand(n, light, view, alpha):
    """Walter et al.'s GGX with Heitz's height-correlated Smith term, written from the papers."""
    h = (light + view) / np.linalg.norm(light + view)
    nl, nv, nh = n @ light, n @ view, n @ h
    a2 = alpha**2
    d = a2 / (np.pi * (nh**2 * (a2 - 1) + 1) ** 2)
    lam_l = (-1 + np.sqrt(1 + a2 * (1 - nl**2) / nl**2)) / 2  # Λ of Heitz (2014), eq 72
    lam_v = (-1 + np.sqrt(1 + a2 * (1 - nv**2) / nv**2)) / 2
    g = 1 / (1 + lam_l + lam_v)
    return np.where(nl > 0, d * g / (4 * nv), 0.0)


def test_shading_is_the_lambertian_term_plus_the_lobe_written_out():
    rng = np.random.default_rng(1)
    n = rng.normal(size=(500, 3))
    n[:, 2] = np.abs(n[:, 2]) + 0.2
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    light = np.array([0.3, -0.2, 0.93])
    light /= np.linalg.norm(light)
    view = np.array([0.0, 0.0, 1.0])
    albedo = rng.uniform(0.2, 0.9, (500, 3))
    params = {"directions": light[None], "intensities": np.array([[1.5, 1.0, 0.7]]), "specular": 0.25,
              "roughness": 0.12}
    shaded = GGX(1, tuple(view)).shade_numpy(params, n, albedo=albedo)
    expected = (albedo * np.maximum(n @ light, 0)[:, None] / np.pi
                + 0.25 * lobe_by_hand(n, light, view, 0.12)[:, None]) * params["intensities"]
    assert np.allclose(shaded, expected, rtol=1e-9, atol=1e-12)
    # A diffuse grazing coefficient k: the cosine becomes c (1 + k (1 − c)⁵) (Burley's light-side
    # factor), the lobe unchanged.
    c = np.maximum(n @ light, 0)
    shaded = GGX(1, tuple(view)).shade_numpy({**params, "grazing": -0.7}, n, albedo=albedo)
    expected = (albedo * (c * (1 - 0.7 * (1 - c) ** 5))[:, None] / np.pi
                + 0.25 * lobe_by_hand(n, light, view, 0.12)[:, None]) * params["intensities"]
    assert np.allclose(shaded, expected, rtol=1e-9, atol=1e-12)


def test_the_lobe_peaks_where_the_normal_is_the_half_vector():
    light = np.array([0.5, 0.1, 0.86])
    light /= np.linalg.norm(light)
    view = np.array([0.0, 0.0, 1.0])
    theta, phi = np.meshgrid(np.radians(np.linspace(0, 60, 601)), np.radians(np.linspace(0, 360, 721)))
    n = np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], -1).reshape(-1, 3)
    lobe = np.asarray(specular_lobe(jnp.asarray(n), jnp.asarray(light[None]), view, 0.05))[:, 0]
    half = (light + view) / np.linalg.norm(light + view)
    peak = n[np.argmax(lobe)]
    assert np.degrees(np.arccos(np.clip(peak @ half, -1, 1))) < 0.3


def test_gradients_match_central_differences():
    with jax.enable_x64(True):
        model = GGX(1, (0.0, 0.0, 1.0))
        n = jnp.asarray(np.random.default_rng(2).normal(size=(50, 3)) * [1, 1, 0.3] + [0, 0, 1.0])
        n = n / jnp.linalg.norm(n, axis=-1, keepdims=True)

        def total(x):
            d = jnp.stack([x[0], x[1], 1.0])
            params = {"directions": (d / jnp.linalg.norm(d))[None], "intensities": jnp.ones((1, 3)),
                      "specular": x[2], "roughness": x[3]}
            return jnp.sum(model.shade(params, n, albedo=0.5) ** 2)

        x = jnp.asarray([0.2, -0.1, 0.3, 0.15])
        gradient = np.asarray(jax.grad(total)(x))
        for i in range(4):
            e = np.zeros(4)
            e[i] = 1e-6
            central = (float(total(x + e)) - float(total(x - e))) / 2e-6
            assert gradient[i] == pytest.approx(central, rel=1e-5, abs=1e-9)


def test_the_model_validates_its_view_and_round_trips_its_entry():
    with pytest.raises(InvlightError, match="unit direction"):
        GGX(1, (0.0, 0.0, 2.0))
    with pytest.raises(InvlightError, match="count"):
        GGX(0)
    model = GGX(1, (0.0, 0.0, 1.0))
    params = {"directions": np.array([[0.0, 0.6, 0.8]]), "intensities": np.array([[1.0, 2.0, 3.0]]),
              "specular": np.asarray(0.2), "roughness": np.asarray(0.1)}
    back = model.from_entry(model.entry(params))
    assert set(back) == set(params)
    for key in params:
        assert np.allclose(back[key], params[key])
    with_grazing = {**params, "grazing": np.asarray(-0.3)}
    errors = {"directions": np.array([0.5]), "intensities": np.array([[0.1, 0.1, 0.1]]), "specular": 0.01,
              "roughness": 0.02, "grazing": 0.005}
    entry = model.entry(with_grazing, errors=errors)
    assert entry["reflectance"]["diffuse_grazing"] == pytest.approx(-0.3)
    assert entry["reflectance"]["diffuse_grazing_error"] == pytest.approx(0.005)
    assert float(model.from_entry(entry)["grazing"]) == pytest.approx(-0.3)
    # The SH projection is the lights' alone: the lobe belongs to the surface.
    coeffs = np.asarray(model.sh_coefficients(params))
    assert coeffs.shape == (9, 3) and coeffs[0, 0] == pytest.approx(0.5 / np.sqrt(np.pi))
