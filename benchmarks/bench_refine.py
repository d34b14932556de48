"""Shading-based depth refinement (issue 29): DiLiGenT accuracy, the 512 × 512 timing, and the
cost of one gradient of the objective against one evaluation.

1. **DiLiGenT** (ball, bear, cat, reading in ``../shared/data/diligent``; orthographic, linear
   16-bit PNGs, normals in DiLiGenT's frame x right, y up, z towards the camera, turned here to
   OpenCV's (x, −y, −z)): the depth is integrated from the true normals (``integrate``: robust,
   discontinuity-preserving least squares on the rule's central differences by default, or
   ``--integration pairs``, the earlier plain least squares over neighbouring pairs; slopes
   clipped to ±``--max-slope``, pixel size 1), then degraded
   as a consumer depth camera would: a Gaussian blur of σ = 3 px inside the mask (normalised
   convolution), white noise of ``--noise`` (0.05) pixel units, quantised to ``--step`` (0.1)
   pixel units. Refined from the 12 photos (albedo 1, or ``--albedo estimate``: profiled per
   pixel) and from the first photo alone (albedo 1), saturated pixels (code 65535) out, with
   ``RefineSettings`` defaults unless ``--depth-blur``/``--depth-weight``/... say otherwise
   (``--photos 12`` or ``1`` runs one of the two), by the bilevel form
   and the alternating baseline. Reported per object: the mean angular error against the true
   normals of the degraded depth's normals, of the refined ones, their ratio (targets ≤ 0.50
   with 12 photos, ≤ 0.75 with one; bilevel ≤ alternating), and the floor (the integrated,
   undegraded depth's normals), over the pixels where the rule gives a normal.
2. **512 × 512 from 12 photos**: one refinement of a synthetic bumpy cap (12 SH lights), its
   wall time (compilation apart, stated) and steps.
3. **Gradient ÷ value**: on the same 512 × 512 problem, the best-of time of one compiled
   evaluation of the objective and of one compiled value-and-gradient (target ≤ 5×).

Run: ``python benchmarks/bench_refine.py [--objects bear,cat] [--skip-speed] [--skip-diligent]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.ndimage
import scipy.sparse
import scipy.sparse.linalg

from invlight.capture import surface_normals
from invlight.io import read_image, read_mask
from invlight.irradiance import shade
from invlight.refine import RefineSettings, refine_depth, refine_problem

sys.path.insert(0, str(Path(__file__).parent))
from _timing import best_time  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "diligent"
OBJECTS = ("ball", "bear", "cat", "reading")


def integrate(normals, mask, max_slope, *, integration="robust", scale=0.2, rounds=20, coupling=0.1):
    """Depth (orthographic, pixel size 1, OpenCV axes) of a normal field, by least squares over the
    mask's pixels with the slopes (−n_x/n_z, −n_y/n_z) clipped to ±``max_slope``.

    ``integration="pairs"`` (the earlier benchmark's): each pair of neighbouring mask pixels'
    difference against the mean slope of the two (forward differences; Quéau, Durou & Aujol,
    "Normal integration: a survey", JMIV 2018, §3's discrete functional). ``"robust"`` (default):
    the central differences z[i+1] − z[i−1] against 2 × the slope at i, the rule's own stencil
    (:func:`invlight.capture.surface_normals`, the metric's), plus the pairs at weight ``coupling``
    (central differences alone leave the odd and even pixels uncoupled: the checkerboard of
    Quéau et al. §3), each equation weighted by Cauchy's IRLS weight 1 / (1 + (e / scale)²) of its
    residual e (``rounds`` re-weightings): a non-quadratic, discontinuity-preserving estimator
    (Quéau et al. §5; Durou, Aujol & Courteille, EMMCVPR 2009), so that the normal field's
    non-integrable parts (occlusion edges, creases) stay where they are instead of being spread
    by least squares over the surface. A tiny pull to 0 fixes the constant."""
    nz = np.minimum(normals[..., 2], -1e-3)
    slopes = (np.clip(normals[..., 1] / -nz, -max_slope, max_slope),  # along the rows (y)
              np.clip(normals[..., 0] / -nz, -max_slope, max_slope))  # along the columns (x)
    index = -np.ones(mask.shape, int)
    index[mask] = np.arange(mask.sum())
    heads, tails, targets, weights = [], [], [], []
    height, width = mask.shape
    for slope, (di, dj) in zip(slopes, ((1, 0), (0, 1))):
        pairs = mask[: height - di, : width - dj] & mask[di:, dj:]
        i, j = np.nonzero(pairs)
        heads.append(index[i + di, j + dj])
        tails.append(index[i, j])
        targets.append(0.5 * (slope[i, j] + slope[i + di, j + dj]))
        weights.append(np.full(len(i), 1.0 if integration == "pairs" else coupling))
        if integration == "pairs":
            continue
        central = np.zeros_like(mask)
        central[di: height - di, dj: width - dj] = (
            mask[di: height - di, dj: width - dj] & mask[: height - 2 * di, : width - 2 * dj] & mask[2 * di:, 2 * dj:])
        i, j = np.nonzero(central)
        heads.append(index[i + di, j + dj])
        tails.append(index[i - di, j - dj])
        targets.append(2.0 * slope[i, j])
        weights.append(np.ones(len(i)))
    heads, tails, targets, base = map(np.concatenate, (heads, tails, targets, weights))
    count = len(targets)
    matrix = scipy.sparse.csr_matrix(
        (np.concatenate([np.ones(count), -np.ones(count)]),
         (np.concatenate([np.arange(count)] * 2), np.concatenate([heads, tails]))),
        shape=(count, int(mask.sum())))
    weights = base
    for _ in range(1 if integration == "pairs" else rounds):
        normal = (matrix.T @ scipy.sparse.diags_array(weights) @ matrix
                  + 1e-8 * scipy.sparse.eye_array(matrix.shape[1])).tocsc()
        z = scipy.sparse.linalg.spsolve(normal, matrix.T @ (weights * targets))
        weights = base / (1.0 + ((matrix @ z - targets) / scale) ** 2)
    depth = np.zeros(mask.shape)
    depth[mask] = z - z.min() + 100.0
    return depth


def degrade(depth, mask, *, sigma, noise, step, seed):
    """Blur (normalised convolution inside the mask), white noise, quantisation."""
    weights = scipy.ndimage.gaussian_filter(mask.astype(float), sigma)
    blurred = scipy.ndimage.gaussian_filter(np.where(mask, depth, 0.0), sigma) / np.maximum(weights, 1e-12)
    noisy = blurred + noise * np.random.default_rng(seed).normal(size=depth.shape)
    return np.where(mask, np.round(noisy / step) * step, 0.0)


def normals_of(depth, mask):
    rows, columns = np.mgrid[0:depth.shape[0], 0:depth.shape[1]] + 0.5
    points = np.stack([columns, rows, depth], axis=-1)
    with jax.enable_x64(True):
        normals, good = surface_normals(points, mask, np.broadcast_to([0.0, 0.0, 1.0], points.shape))
        return np.asarray(normals), np.asarray(good)


def angles(a, b, where):
    return np.degrees(np.arccos(np.clip(np.sum(a[where] * b[where], axis=-1), -1, 1)))


def diligent(objects, arguments):
    rows_out = []
    for name in objects:
        folder = DATA / name
        mask = read_mask(folder / "mask.png")
        truth = np.load(folder / "normals.npy").astype(np.float64) * np.array([1.0, -1.0, -1.0])  # → OpenCV
        lights = json.loads((folder / "lights.json").read_text())
        files = [entry["file"] for entry in lights["images"]] if "images" in lights else sorted(
            p.name for p in (folder / "images").glob("*.png"))
        photos = np.stack([read_image(folder / "images" / Path(f).name, colorspace="linear") for f in files])
        saturated = np.any(photos >= 1.0, axis=-1)
        if arguments.crop:
            r0, r1, c0, c1 = map(int, arguments.crop.split(","))
            mask, truth, photos, saturated = (mask[r0:r1, c0:c1], truth[r0:r1, c0:c1], photos[:, r0:r1, c0:c1],
                                              saturated[:, r0:r1, c0:c1])
        depth = integrate(truth, mask, arguments.max_slope, integration=arguments.integration)
        floor_normals, floor_good = normals_of(depth, mask)
        degraded = degrade(depth, mask, sigma=3.0, noise=arguments.noise, step=arguments.step, seed=29)
        start_normals, _ = normals_of(degraded, mask)
        if arguments.floor_only:
            _, start_good = normals_of(degraded, mask)
            where = floor_good & start_good
            print(json.dumps({"object": name, "integration": arguments.integration, "max slope": arguments.max_slope,
                              "floor": float(angles(floor_normals, truth, where).mean()),
                              "degraded": float(angles(start_normals, truth, where).mean())}), flush=True)
            continue
        for label, images, sat, albedo in (("12 photos", photos, saturated, arguments.albedo),
                                           ("1 photo", photos[:1], saturated[:1], 1.0)):
            if str(images.shape[0]) not in arguments.photos.split(","):
                continue
            line = {"object": name, "photos": label}
            for method in ("bilevel", "alternating"):
                settings = RefineSettings(method=method, depth_weight=arguments.depth_weight,
                                          smooth_weight=arguments.smooth_weight, depth_blur=arguments.depth_blur,
                                          loss=arguments.loss, loss_scale=arguments.loss_scale,
                                          max_steps=arguments.max_steps, solver=arguments.solver,
                                          cg_steps=arguments.cg_steps,
                                          ridge=arguments.ridge if images.shape[0] == 1 else 0.0)
                began = time.perf_counter()
                result = refine_depth(images, degraded, orthographic=1.0, mask=mask, saturated=sat, albedo=albedo,
                                      settings=settings)
                seconds = time.perf_counter() - began
                where = result.mask & floor_good
                line["degraded"] = float(angles(start_normals, truth, where).mean())
                line["floor"] = float(angles(floor_normals, truth, where).mean())
                line[method] = float(angles(result.normals, truth, where).mean())
                line[method + " steps"] = result.steps
                line[method + " F"] = [float(result.objective[0]), float(result.objective[-1])]
                line[method + " converged"] = result.success
                line[method + " s"] = round(seconds, 1)
            line["ratio bilevel"] = line["bilevel"] / line["degraded"]
            line["ratio alternating"] = line["alternating"] / line["degraded"]
            rows_out.append(line)
            print(json.dumps(line), flush=True)
    return rows_out


def synthetic(size, count, seed=3):
    """A bumpy cap filling a size × size view (orthographic, pixel 1) and ``count`` photos of it
    under SH lights from the camera's side; its depth blurred (σ = 3) and noisy (0.05)."""
    rows, columns = np.mgrid[0:size, 0:size] + 0.5
    radius = 0.48 * size
    r2 = (columns - size / 2) ** 2 + (rows - size / 2) ** 2
    inside = r2 < (0.97 * radius) ** 2
    truth = np.where(inside, 2 * size - np.sqrt(np.maximum(radius ** 2 - r2, 0))
                     + 2.0 * np.sin(columns / 9) * np.cos(rows / 11), 0.0)
    normals, _ = normals_of(truth, inside)
    rng = np.random.default_rng(seed)
    images = []
    for _ in range(count):
        d = rng.normal(size=3)
        d[2] = -abs(d[2]) - 1.0
        d /= np.linalg.norm(d)
        light = np.zeros((9, 3))
        light[0], light[1:4] = 1.0, 0.8 * np.array([d[1], d[2], d[0]])[:, None]
        light[4:] = 0.1 * rng.normal(size=(5, 1))
        images.append(np.asarray(shade(jnp.asarray(light, jnp.float32), jnp.asarray(normals, jnp.float32),
                                       albedo=0.7)))
    degraded = degrade(truth, inside, sigma=3.0, noise=0.05, step=0.1, seed=seed)
    return np.stack(images), degraded, inside


def speed(arguments):
    images, depth, inside = synthetic(arguments.size, 12)
    settings = RefineSettings(max_steps=arguments.max_steps)
    problem = refine_problem(images, depth, orthographic=1.0, albedo=0.7, settings=settings)
    x = jnp.zeros(problem.rows.shape, jnp.float32) + 0.01 * jnp.asarray(
        np.random.default_rng(0).normal(size=problem.rows.shape), jnp.float32)
    value = eqx.filter_jit(lambda p, y: p.value(y))
    both = eqx.filter_jit(lambda p, y: jax.value_and_grad(p.value)(y))
    t_value = best_time(lambda: value(problem, x), repeat=5, warmup=1)
    t_both = best_time(lambda: both(problem, x), repeat=5, warmup=1)
    print(json.dumps({"size": arguments.size, "pixels": int(problem.rows.shape[0]), "value s": t_value,
                      "value and gradient s": t_both, "ratio": t_both / t_value}), flush=True)
    steps = []
    began = time.perf_counter()
    result = refine_depth(images, depth, orthographic=1.0, albedo=0.7, settings=settings,
                          progress=lambda done, total, v: steps.append((done, time.perf_counter())))
    total = time.perf_counter() - began
    first = steps[0][1] - began  # compilation and the first step
    print(json.dumps({"size": arguments.size, "photos": 12, "steps": result.steps, "success": result.success,
                      "total s": round(total, 1), "first step (compiling) s": round(first, 1),
                      "per step s": round((steps[-1][1] - steps[0][1]) / max(len(steps) - 1, 1), 3),
                      "objective": [float(result.objective[0]), float(result.objective[-1])]}), flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", default=",".join(OBJECTS))
    parser.add_argument("--noise", type=float, default=0.05)
    parser.add_argument("--step", type=float, default=0.1)
    parser.add_argument("--max-slope", type=float, default=5.0)
    parser.add_argument("--integration", choices=("robust", "pairs"), default="robust",
                        help="how the true normals become the depth (integrate's docstring)")
    parser.add_argument("--floor-only", action="store_true",
                        help="the floor and the degraded error only, no refinement")
    parser.add_argument("--depth-weight", type=float, default=RefineSettings().depth_weight)
    parser.add_argument("--smooth-weight", type=float, default=RefineSettings().smooth_weight)
    parser.add_argument("--depth-blur", type=float, default=RefineSettings().depth_blur)
    parser.add_argument("--loss", default=RefineSettings().loss)
    parser.add_argument("--loss-scale", type=float, default=RefineSettings().loss_scale)
    parser.add_argument("--ridge", type=float, default=0.0, help="the one-photo fits' ridge prior")
    parser.add_argument("--max-steps", type=int, default=RefineSettings().max_steps)
    parser.add_argument("--solver", default=RefineSettings().solver)
    parser.add_argument("--cg-steps", type=int, default=RefineSettings().cg_steps)
    parser.add_argument("--crop", default=None, help="rows and columns r0,r1,c0,c1 of every object (quick checks)")
    parser.add_argument("--albedo", type=lambda t: t if t == "estimate" else float(t), default=1.0,
                        help="12 photos: a constant, or estimate (shared, at the initial normals)")
    parser.add_argument("--photos", default="12,1", help="which runs: 12 photos, 1 photo or both")
    parser.add_argument("--size", type=int, default=512)
    parser.add_argument("--skip-speed", action="store_true")
    parser.add_argument("--skip-diligent", action="store_true")
    arguments = parser.parse_args()
    if not arguments.skip_diligent:
        if not DATA.is_dir():
            sys.exit(f"{DATA}: the DiLiGenT data is absent (../shared/data/diligent)")
        diligent(arguments.objects.split(","), arguments)
    if not arguments.skip_speed:
        speed(arguments)


if __name__ == "__main__":
    main()
