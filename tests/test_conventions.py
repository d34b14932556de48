"""One test per convention of docs/conventions.md for the forward model and coefficient files.

The environment-map conventions (latlong, angular, mirrorball, cube, crosses, OpenEXR frame) are
pinned in tests/test_envmap.py; the image conventions (sRGB, row order) in tests/test_images.py.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import invlight as il


def test_frame_is_z_up_with_theta_from_z():
    # (x, y, z) = (sin θ cos φ, sin θ sin φ, cos θ): Y10 ∝ z is largest at θ = 0, Y11 ∝ x at φ = 0.
    theta, phi = 0.7, 1.1
    d = np.array([math.sin(theta) * math.cos(phi), math.sin(theta) * math.sin(phi), math.cos(theta)])
    y = np.asarray(il.sh_basis(d), np.float64)
    assert y[2] == pytest.approx(0.488603 * math.cos(theta), rel=1e-5)
    assert y[3] == pytest.approx(0.488603 * math.sin(theta) * math.cos(phi), rel=1e-5)
    assert y[1] == pytest.approx(0.488603 * math.sin(theta) * math.sin(phi), rel=1e-5)


def test_no_condon_shortley_sign():
    # With the phase, Y11 would be −0.488603 x; the paper's convention has +x.
    assert float(il.sh_basis(np.array([1.0, 0.0, 0.0]))[3]) == pytest.approx(0.488603, rel=1e-6)
    assert float(il.sh_basis(np.array([0.0, 1.0, 0.0]))[1]) == pytest.approx(0.488603, rel=1e-6)


def test_coefficient_order_is_l_l_plus_one_plus_m():
    assert [il.sh_index(l, m) for l, m in
            [(0, 0), (1, -1), (1, 0), (1, 1), (2, -2), (2, -1), (2, 0), (2, 1), (2, 2)]] == list(range(9))
    # Each row k responds to its own basis function: coefficient (2, −2) lights E ∝ xy.
    c = np.zeros((9, 3))
    c[il.sh_index(2, -2)] = 1.0
    n = np.array([[1, 1, 0], [1, -1, 0]]) / math.sqrt(2)
    e = np.asarray(il.irradiance(c, n))[:, 0]
    assert e[0] == pytest.approx(-e[1]) and e[0] > 0


def test_coefficients_are_radiance_not_prescaled():
    # Radiance L(ω) = 1 has L00 = ∫ Y00 dω = 2√π; a prescaled convention would store Â_0 L00 or E/π.
    c = np.zeros((9, 3))
    c[0] = 2 * math.sqrt(math.pi)
    np.testing.assert_allclose(il.irradiance(c, np.array([0.0, 0.0, 1.0])), math.pi, rtol=1e-6)


def test_irradiance_is_not_divided_by_pi_but_pixels_are():
    c = np.zeros((9, 3))
    c[0] = 2 * math.sqrt(math.pi)
    n = np.array([0.0, 1.0, 0.0])
    assert float(il.irradiance(c, n)[0]) == pytest.approx(math.pi, rel=1e-6)
    assert float(il.shade(c, n, albedo=0.5)[0]) == pytest.approx(0.5, rel=1e-6)  # ρ E / π


def test_arrays_are_nine_by_three_and_matrices_three_by_four_by_four():
    c = np.random.default_rng(0).normal(size=(9, 3))
    assert il.irradiance_matrix(c).shape == (3, 4, 4)
    # columns are R, G, B: scaling only the green column scales only the green irradiance.
    scaled = c.copy()
    scaled[:, 1] *= 2
    n = np.array([0.3, 0.4, 0.866])
    a, b = np.asarray(il.irradiance(c, n)), np.asarray(il.irradiance(scaled, n))
    assert b[0] == pytest.approx(a[0]) and b[1] == pytest.approx(2 * a[1], rel=1e-6) and b[2] == pytest.approx(a[2])


def test_background_is_zero_or_non_finite_normal():
    n = np.array([[0.0, 0.0, 0.0], [np.nan, 0, 0], [0, 0, 1.0], [0, -np.inf, 1.0], [0, 2.0, 0]])
    np.testing.assert_array_equal(np.asarray(il.valid_normals(n)), [False, False, True, False, True])


def test_rh01_frame_relation():
    np.testing.assert_array_equal(il.frame_matrix("rh01") @ np.array([1.0, 2.0, 3.0]), [3.0, -1.0, 2.0])


def test_coefficient_file_holds_radiance_in_named_frame(tmp_path):
    c = np.random.default_rng(1).normal(size=(9, 3))
    path = il.write_coefficients(tmp_path / "c.json", c, frame="rh01")
    back, document = il.read_coefficients(path, with_document=True)
    assert document["frame"] == "rh01"
    np.testing.assert_array_equal(back, c)


def test_the_conventions_page_is_in_the_repository_and_every_reference_points_at_it(repository):
    """docs/conventions.md exists, states what the code follows, and nothing cites a page that
    is not in the repository (the old ``CONVENTIONS.md`` lived outside it)."""
    page = (repository / "docs" / "conventions.md").read_text(encoding="utf-8")
    for heading in ("## Frames", "## Spherical harmonics", "## Pixel values", "## Normal maps",
                    "## Environment-map formats", "## Cameras", "## Coefficient files"):
        assert heading in page
    for frame in il.FRAMES:
        assert f"`{frame}`" in page, f"frame {frame} is not on the conventions page"
    from invlight.envmap import FORMATS

    for layout in FORMATS:
        assert f"**{layout}**" in page, f"map format {layout} is not on the conventions page"
    stale = []
    for path in sorted(repository.rglob("*")):
        if ".git" in path.parts or ".venv" in path.parts or not path.is_file():
            continue
        if path.suffix not in (".py", ".md", ".ipynb", ".toml") or path.name == "test_conventions.py":
            continue
        if "CONVENTIONS.md" in path.read_text(encoding="utf-8", errors="replace"):
            stale.append(str(path.relative_to(repository)))
    assert stale == []
