"""Cast shadows in ``model=Directional()``: ``fit_lighting(..., visibility=V)`` and
``invlight fit --mesh M --cameras C --model directional --shadows``.

A ball on a ground plane under a sun plus a constant sky ambient, rendered by brute force: the
sun's irradiance I max(0, n·ω) minus what the mesh blocks (:func:`invlight.render.blocked_irradiance`,
render.py's own ray cast), plus the ambient's π c. The ball's shadow on the ground is dark where
the plain directional model says the sun shines: it tilts the plain fit's light; the
shadow-aware fit, which re-casts the sun's visibility at its current direction, recovers it.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from invlight.errors import InvlightError

SIZE = 32
EYES = {"a.exr": (2.5, 0.5, 2.0), "b.exr": (-1.0, 2.4, 2.2)}
SUN = np.array([0.6, -0.3, 0.75]) / np.linalg.norm([0.6, -0.3, 0.75])
INTENSITY = np.array([3.0, 2.6, 2.0])  # the sun's irradiance on a surface facing it
SKY = np.array([0.10, 0.12, 0.16])  # the ambient's constant radiance c: A00 = 2√π c
NOISE = 0.002


def angle_degrees(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))))


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """The mesh (PLY), the cameras (transforms.json) and the brute-force images (EXR)."""
    trimesh = pytest.importorskip("trimesh")
    from invlight.cameras import PinholeCamera
    from invlight.geometry import load_mesh, render_normals
    from invlight.io import write_cameras, write_image
    from invlight.render import blocked_irradiance

    root = tmp_path_factory.mktemp("cast")
    ground = trimesh.creation.box(extents=(4.0, 4.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    ball.apply_translation((0.0, 0.0, 0.5))
    trimesh.util.concatenate([ground, ball]).export(root / "scene.ply")
    mesh = load_mesh(root / "scene.ply")  # what the command line reads
    views = [(name, PinholeCamera.look_at(eye, (0.0, 0.0, 0.3), width=SIZE, height=SIZE, fx=float(SIZE)))
             for name, eye in EYES.items()]
    write_cameras(root / "transforms.json", [(f"images/{name[:-4]}", camera) for name, camera in views])
    (root / "images").mkdir()
    rng = np.random.default_rng(0)
    shadowed = []
    for name, camera in views:
        gbuffer = render_normals(mesh, camera)
        seen = gbuffer.mask
        normals = gbuffer.normals[seen].astype(np.float64)
        blocked = blocked_irradiance(mesh, gbuffer.points[seen], normals, gbuffer.face_index[seen], SUN[None],
                                     INTENSITY[None])
        irradiance = np.maximum(normals @ SUN, 0.0)[:, None] * INTENSITY - blocked + np.pi * SKY
        image = np.zeros((SIZE, SIZE, 3))
        image[seen] = irradiance / np.pi + rng.normal(scale=NOISE, size=irradiance.shape)
        write_image(root / "images" / name, image.astype(np.float32))
        mask = np.zeros((SIZE, SIZE), bool)
        mask[seen] = blocked[:, 0] > 0
        shadowed.append(mask)
    return root, mesh, np.stack(shadowed)


@pytest.mark.slow  # one compiled directional solve (float32), shared by the API and CLI fits
def test_the_sun_is_recovered_through_its_cast_shadow(capture, tmp_path):
    """Measured (2 views of 32 × 32, 1362 seen pixels, 100 of them in the ball's shadow, noise
    σ = 0.002): shadow-aware 0.007° and intensities within 0.02% (4 re-solves, converged, RMS
    residual at the noise); the plain directional fit (V ≡ 1, the same solves as
    ``model=Directional()`` without ``visibility``: step 0 of the loop) 6.2° and −3.4%.
    Asserted: shadow-aware ≤ 0.5° and ≤ 1% with the loop converged; plain ≥ 2° and ≥ 2% off;
    the visibility is 0 exactly at the pixels the brute-force render darkened; the command line
    writes the same light and, as its coefficients, the unshadowed light's SH projection."""
    from invlight.capture import image_normals
    from invlight.cli import app
    from invlight.fit import fit_lighting
    from invlight.io import read_coefficients, read_image
    from invlight.lights import Directional
    from invlight.sh import sh_basis

    root, mesh, shadowed = capture
    captured = image_normals(root / "images", root / "scene.ply", root / "transforms.json", visibility=True)
    images = np.stack([read_image(path) for path in captured.paths])
    normals = captured.normals
    # The light's visibility at the true direction: 0 exactly where the oracle blocked it.
    seen = np.any(normals != 0, axis=-1)
    facing = seen & (np.einsum("nhwc,c->nhw", normals, SUN) > 0)
    visible = captured.visibility(SUN[None])[..., 0]
    assert np.array_equal(visible[facing] == 0, shadowed[facing]) and 50 < shadowed.sum() < 0.2 * seen.sum()

    result = fit_lighting(images, normals, model=Directional(), visibility=captured.visibility)
    plain = fit_lighting(images, normals, model=Directional(), visibility=lambda d: np.ones(normals.shape[:3] + (1,)))
    errors = {name: (angle_degrees(r.params["directions"][0], SUN), np.max(np.abs(np.asarray(r.params["intensities"][0]) / INTENSITY - 1)))
              for name, r in (("shadow-aware", result), ("plain", plain))}
    print("sun: (direction error in degrees, largest relative intensity error)", errors,
          "re-solves", int(result.shadow_iterations))
    assert bool(result.success) and int(result.shadow_changes) == 0 and int(result.shadow_iterations) >= 1
    assert errors["shadow-aware"][0] <= 0.5 and errors["shadow-aware"][1] <= 0.01
    assert errors["plain"][0] >= 2.0 and errors["plain"][1] >= 0.02
    assert "cast shadows:" in str(result) and "converged" in str(result)
    # A visibility that never settles (it flips the shadow at every call): the loop stops after
    # Solver().shadow_iterations re-solves and says it did not converge (the same compiled solve).
    from invlight.fit import Solver

    SHADOW_ITERATIONS = Solver().shadow_iterations

    calls = []

    def flipping(directions):
        calls.append(None)
        return np.where(shadowed[..., None] & (len(calls) % 2 == 0), 0.0, 1.0)

    restless = fit_lighting(images, normals, model=Directional(), visibility=flipping)
    assert int(restless.shadow_iterations) == SHADOW_ITERATIONS and int(restless.shadow_changes) > 0
    assert "not converged" in restless.verdict() and restless.statistics()["cast_shadows"]["converged"] is False

    output = tmp_path / "sun.json"
    run = CliRunner().invoke(app, ["fit", str(root / "images"), "--mesh", str(root / "scene.ply"), "--cameras",
                                   str(root / "transforms.json"), "--model", "directional", "--shadows", "-o",
                                   str(output)])
    assert run.exit_code == 0, run.output
    coeffs, document = read_coefficients(output, with_document=True)
    light = document["lights"][0]
    assert angle_degrees(light["direction"], SUN) <= 0.5
    np.testing.assert_allclose(light["intensity"], INTENSITY, rtol=0.01)
    assert document["fit"]["cast_shadows"]["converged"] is True
    assert document["source"]["shadows"].startswith("visibility of each light")
    # The file's coefficients: the light itself, I Y_lm(ω) + A_lm, not its shadows.
    ambient = np.asarray(document["lights"][1]["coefficients"])
    projection = np.asarray(sh_basis(np.asarray(light["direction"]), order=2))[:, None] * np.asarray(light["intensity"])
    projection[0] += ambient[0]
    np.testing.assert_allclose(coeffs, projection, rtol=1e-5, atol=1e-6)


def test_bad_visibility_and_options(capture, tmp_path):
    """A visibility of the wrong shape or range, with the SH model, and the command line's
    --shadows with --albedo estimate: one clear error, no output file (nothing compiled)."""
    from invlight.cli import app
    from invlight.fit import fit_lighting
    from invlight.lights import Directional

    images = np.ones((2, SIZE, SIZE, 3))
    normals = np.zeros((2, SIZE, SIZE, 3))
    normals[:, 8:24, 8:24, 2] = 1.0
    with pytest.raises(InvlightError, match=r"visibility\(directions\) must return \(N, H, W, K\) = \(2, 32, 32, 1\)"):
        fit_lighting(images, normals, model=Directional(), visibility=lambda d: np.ones((SIZE, SIZE)))
    with pytest.raises(InvlightError, match=r"values in \[0, 1\]"):
        fit_lighting(images, normals, model=Directional(), visibility=lambda d: np.full((2, SIZE, SIZE, 1), np.nan))
    with pytest.raises(InvlightError, match=r"a callable light visibility is for model=Directional\(\.\.\.\)"):
        fit_lighting(images, normals, visibility=lambda d: np.ones((2, SIZE, SIZE, 1)))
    with pytest.raises(InvlightError, match=r"model=Directional\(\.\.\.\) takes a callable visibility\(directions\)"):
        fit_lighting(images, normals, model=Directional(), visibility=np.ones((2, SIZE, SIZE, 1)))
    root, _, _ = capture
    output = tmp_path / "x.json"
    run = CliRunner().invoke(app, ["fit", str(root / "images"), "--mesh", str(root / "scene.ply"), "--cameras",
                                   str(root / "transforms.json"), "--model", "directional", "--shadows",
                                   "--albedo", "estimate", "-o", str(output)])
    assert run.exit_code == 1
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("invlight: error: ") and "--shadows" in lines[0], run.stderr
    assert not output.exists()


def test_light_visibility_rays():
    """One ray per point and light: a point under a box sees no light from above, one beside it
    does; directions below the shading normal are not cast (visible); bad shapes are errors."""
    trimesh = pytest.importorskip("trimesh")
    from invlight.transfer import light_visibility

    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    box.apply_translation((0.0, 0.0, 2.0))
    points = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    up = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    directions = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    visible = light_visibility(box, points, directions, normals=up)
    assert visible.tolist() == [[False, True], [True, True]]
    with pytest.raises(InvlightError, match=r"directions must have shape \(K, 3\) or \(P, K, 3\)"):
        light_visibility(box, points, np.ones((3, 2, 3)), normals=up)
    with pytest.raises(InvlightError, match=r"needs face_index or normals"):
        light_visibility(box, points, directions)


def test_penumbra_is_the_blocked_fraction_of_the_light_disc():
    """A disc light straight above (radius 10°) and a box from 1.5 to 2.5 above the ground that
    ends at x = 0: the visibility of ground points near x = 0 equals the fraction of the cap's
    directions whose ray passes beside the box, x + h tan θ cos φ ≥ 0 with h the height of the
    edge it passes (the lower one, 1.5, from under the box; the upper one, 2.5, from beside it),
    computed here without rays (10⁵ directions uniform in solid angle). 256 rays per pixel:
    within 0.02; without a penumbra the same points get 0 or 1."""
    trimesh = pytest.importorskip("trimesh")
    from invlight.geometry import GBuffer
    from invlight.transfer import LightVisibility

    ground = trimesh.creation.box(extents=(10.0, 10.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    box = trimesh.creation.box(extents=(2.0, 4.0, 1.0))
    box.apply_translation((-1.0, 0.0, 2.0))
    mesh = trimesh.util.concatenate([ground, box])
    xs = np.array([-1.0, -0.2, -0.05, 0.0, 0.05, 0.2, 1.0])
    points = np.stack([xs, np.zeros_like(xs), np.zeros_like(xs)], axis=-1)
    _, _, faces = trimesh.proximity.closest_point(mesh, points)
    up = np.tile([0.0, 0.0, 1.0], (len(xs), 1)).astype(np.float32)
    gbuffer = GBuffer(normals=up[None], mask=np.ones((1, len(xs)), bool), depth=np.ones((1, len(xs)), np.float32),
                      points=points[None], face_index=np.asarray(faces, np.int64)[None])
    radius = 10.0
    soft = LightVisibility(mesh, [gbuffer], penumbra_degrees=radius, penumbra_rays=256)([[0.0, 0.0, 1.0]])
    sharp = LightVisibility(mesh, [gbuffer])([[0.0, 0.0, 1.0]])
    rng = np.random.default_rng(0)
    cos_theta = 1.0 - (1.0 - np.cos(np.radians(radius))) * rng.random(100_000)
    phi = 2.0 * np.pi * rng.random(100_000)
    slope = np.sqrt(1.0 - cos_theta**2) / cos_theta * np.cos(phi)
    reference = np.array([np.mean(x + (1.5 if x <= 0 else 2.5) * slope >= 0.0) for x in xs])
    np.testing.assert_allclose(soft[0, 0, :, 0], reference, atol=0.02)
    assert reference[0] == 0.0 and reference[-1] == 1.0 and 0.4 < reference[3] < 0.6
    assert set(np.unique(sharp)) <= {0.0, 1.0} and sharp[0, 0, 0, 0] == 0.0 and sharp[0, 0, -1, 0] == 1.0
    with pytest.raises(InvlightError, match=r"penumbra_degrees must be a number in \[0, 90\)"):
        LightVisibility(mesh, [gbuffer], penumbra_degrees=-1.0)
