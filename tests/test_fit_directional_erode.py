"""``Selection(erode=...)`` of model=Directional(): the pixels near the silhouette left out (scikit-image erosion).

Checks: the eroded region is the pixels whose whole disk of radius K lies in the region (an
independent numpy loop); on a sphere whose normal map is wrong in its outer two pixels (rim
normals bent towards the view, as a smoothed or mis-registered scan's are) the plain fit's
intensity is several per cent off and the fit with ``Selection(erode=2)`` recovers it; bad values are
InvlightErrors (library and command line). One small float64 problem, one compiled program.
"""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from helpers import sphere_normals
from invlight.cli import app
from invlight.errors import InvlightError
from invlight.fit import Selection, Solver, eroded_mask, fit_lighting
from invlight.lights import Directional


def sphere(size):
    """Unit-sphere normals (size, size, 3) float64, +z towards the camera, zero outside the disc."""
    return sphere_normals(size, dtype=np.float64)


def test_eroded_mask_is_the_pixels_whose_disk_is_inside():
    normals = sphere(20)
    mask = np.ones((20, 20), bool)
    mask[:, :6] = False  # a cut: the mask's edge is a border too
    region = np.any(normals != 0, axis=-1) & mask
    eroded = eroded_mask(normals, mask, erode=2)
    expected = np.zeros_like(region)
    for row in range(20):
        for column in range(20):
            inside = True
            for dr in range(-2, 3):
                for dc in range(-2, 3):
                    r, c = row + dr, column + dc
                    # skimage's disk(2): offsets with dr² + dc² ≤ 4; beyond the image counts as inside.
                    if dr * dr + dc * dc <= 4 and 0 <= r < 20 and 0 <= c < 20 and not region[r, c]:
                        inside = False
            expected[row, column] = region[row, column] and inside
    np.testing.assert_array_equal(eroded, expected)
    assert 0 < eroded.sum() < region.sum()
    np.testing.assert_array_equal(eroded_mask(normals, mask, erode=0), region)
    # One region per normal map: a stack of two maps erodes each.
    stacked = eroded_mask(np.stack([normals, normals]), None, erode=2)
    assert stacked.shape == (2, 20, 20)
    np.testing.assert_array_equal(stacked[1], eroded_mask(normals, erode=2))


@pytest.mark.slow
def test_erode_removes_the_bias_of_wrong_rim_normals():
    size = 40
    true = sphere(size)
    valid = np.any(true != 0, axis=-1)
    direction = np.array([np.sin(np.radians(30)), 0.0, np.cos(np.radians(30))])
    intensity = np.array([0.9, 0.7, 0.5])
    photo = np.maximum(true @ direction, 0)[..., None] * intensity / np.pi * valid[..., None]
    # The normal map's outer two pixels are bent halfway to the view direction.
    rim = valid & ~eroded_mask(true, erode=2)
    normals = true.copy()
    bent = true[rim] + np.array([0.0, 0.0, 1.0])
    normals[rim] = bent / np.linalg.norm(bent, axis=-1, keepdims=True)
    options = dict(model=Directional(ambient="none"), solver=Solver(starts=1))
    # Both fits pass a mask of the same shape: one compiled program.
    plain = fit_lighting(photo, normals, mask=valid, **options)
    eroded = fit_lighting(photo, normals, mask=valid, select=Selection(erode=2), **options)
    assert plain.success and eroded.success
    plain_error = np.abs(np.asarray(plain.params["intensities"][0]) / intensity - 1)
    eroded_error = np.abs(np.asarray(eroded.params["intensities"][0]) / intensity - 1)
    # The rim is 11% of the pixels and each is predicted too bright: the plain fit is ≥ 3% low.
    assert np.all(plain_error > 0.03), plain_error
    assert np.all(eroded_error < 1e-3), eroded_error
    cosine = float(np.asarray(eroded.params["directions"][0]) @ direction)
    assert np.degrees(np.arccos(min(cosine, 1.0))) < 0.05
    assert eroded.erode == 2 and plain.erode == 0
    assert eroded.statistics()["erode"] == 2
    assert "within 2 px of the silhouette left out" in eroded.summary()
    assert "silhouette" not in plain.summary()
    assert int(eroded.pixels_used) == int(np.sum(eroded_mask(normals, erode=2)))


def test_bad_erode_values_are_clear_errors():
    normals = sphere(8)
    image = np.zeros((8, 8, 3))
    with pytest.raises(InvlightError, match=r"Selection\(erode=\.\.\.\) is an integer number of pixels >= 0; got -1"):
        fit_lighting(image, normals, model=Directional(), select=Selection(erode=-1))
    with pytest.raises(InvlightError, match=r"Selection\(erode=\.\.\.\) is an integer number of pixels >= 0; got 1.5"):
        fit_lighting(image, normals, model=Directional(), select=Selection(erode=1.5))
    with pytest.raises(InvlightError, match=r"apply to model=Directional\(\.\.\.\)"):
        fit_lighting(image, normals, select=Selection(erode=2))
    with pytest.raises(InvlightError, match="no pixel of the normal map"):
        fit_lighting(image, normals, model=Directional(), select=Selection(erode=5))


def test_cli_erode_needs_the_directional_model(tmp_path):
    result = CliRunner().invoke(app, ["fit", str(tmp_path / "a.exr"), str(tmp_path / "n.npy"), "-o",
                                      str(tmp_path / "c.json"), "--erode", "2"])
    assert result.exit_code != 0
    assert "--erode and --shadow-ratio need --model directional" in result.output
    assert "Traceback" not in result.output
    assert not (tmp_path / "c.json").exists()
