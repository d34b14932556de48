"""shadow_ratio: lit pixels far darker than the least-squares model are cast shadows, left out.

Checks: on an exact render of a sphere with a cast-shadow patch (lit pixels at 10% of their
value), the fit with Selection(shadow_ratio=0.5) leaves out exactly the patch's pixels (pixels_used) and
recovers the light exactly, where the same pixels bias a least-squares intensity by over 5%
(numpy, calibrated direction); bad values and other models are clear errors.
"""

from __future__ import annotations

import numpy as np
import pytest

from helpers import sphere_normals
from invlight.errors import InvlightError
from invlight.fit import Selection, fit_lighting
from invlight.lights import Directional


def shadowed_sphere(size=32):
    normals = sphere_normals(size, dtype=np.float64)
    c = (np.arange(size) + 0.5) / size * 2 - 1
    x, y = np.meshgrid(c, -c)
    r2 = x * x + y * y
    light = np.array([0.3, 0.2, 0.93]) / np.linalg.norm([0.3, 0.2, 0.93])
    intensity = np.array([2.0, 1.6, 1.2])
    image = np.maximum(normals @ light, 0)[..., None] * intensity / np.pi
    patch = np.zeros(r2.shape, bool)
    patch[8:16, 14:24] = True  # well lit: n·ω > 0.5 over the whole patch
    patch &= r2 < 1
    image[patch] *= 0.1
    return image.astype(np.float32), normals.astype(np.float32), light, intensity, patch


@pytest.mark.slow
def test_cast_shadow_pixels_are_left_out_and_the_light_is_exact():
    image, normals, light, intensity, patch = shadowed_sphere()
    valid = np.any(normals != 0, axis=-1)
    assert np.all(normals[patch] @ light > 0.5)
    # The patch biases a plain least-squares intensity (the true direction known) by over 5%.
    cosine = np.maximum(normals[valid] @ light, 0)
    plain = cosine @ image[valid][:, 1] / (cosine @ cosine) * np.pi
    assert abs(plain / intensity[1] - 1) > 0.05
    result = fit_lighting(image, normals, model=Directional(ambient="none"), select=Selection(shadow_ratio=0.5))
    assert bool(result.success), result.message
    assert int(result.pixels_used) == int(valid.sum() - patch.sum())
    error = np.degrees(np.arccos(np.clip(np.asarray(result.params["directions"][0], np.float64) @ light, -1, 1)))
    assert error < 0.05, error
    np.testing.assert_allclose(result.params["intensities"][0], intensity, rtol=1e-3)


def test_bad_shadow_ratio_is_a_clear_error():
    image, normals, *_ = shadowed_sphere(8)
    for bad in (0.0, 1.0, 1.5, True, "half"):
        with pytest.raises(InvlightError, match="shadow_ratio"):
            fit_lighting(image, normals, model=Directional(), select=Selection(shadow_ratio=bad))
    with pytest.raises(InvlightError, match="shadow_ratio"):
        fit_lighting(image, normals, select=Selection(shadow_ratio=0.5))


@pytest.mark.slow
def test_cli_shadow_ratio_leaves_the_patch_out(tmp_path):
    """``invlight fit --model directional --ambient none --shadow-ratio 0.5``: the coefficient
    file's fit counts exactly the pixels off the patch, and the light is exact; without
    --model directional the option is a one-line error."""
    import json

    from typer.testing import CliRunner

    from invlight.cli import app
    from invlight.io import write_image

    image, normals, light, intensity, patch = shadowed_sphere()
    write_image(tmp_path / "a.exr", image)
    np.save(tmp_path / "n.npy", normals)
    out = tmp_path / "c.json"
    args = ["fit", str(tmp_path / "a.exr"), str(tmp_path / "n.npy"), "-o", str(out), "--model", "directional",
            "--ambient", "none", "--shadow-ratio", "0.5"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    stored = json.loads(out.read_text())
    valid = np.any(normals != 0, axis=-1)
    assert stored["fit"]["pixels_used"] == int(valid.sum() - patch.sum())
    direction = np.asarray(stored["lights"][0]["direction"], np.float64)
    assert np.degrees(np.arccos(np.clip(direction @ light, -1, 1))) < 0.05
    bad = CliRunner().invoke(app, args[:5] + ["--shadow-ratio", "0.5"])
    assert bad.exit_code != 0 and "--shadow-ratio need --model directional" in bad.output
    assert "Traceback" not in bad.output
