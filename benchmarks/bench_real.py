"""Accuracy on real photographs: DiLiGenT's ball, bear, cat and reading figure (issue 11).

1. Light calibration, each photo alone: ``fit_lighting(model=Directional(), per_image=True,
   albedo=Albedo(known=False))`` (the CLI's ``--model directional --per-image --albedo unknown``) on
   every photo of an object (``images_all/``, ``lights_all.json``), normals given, saturated
   pixels (code 65535 in any channel) out; least squares and Cauchy. Reported: mean / median /
   max direction error (degrees) against the calibrated directions, and the scale-invariant
   intensity error (one least-squares scale per object and channel, mean over lights and
   channels of |s Î − I| / I). Targets (issue 11): ball < 1.43°, bear < 1.56°, intensity
   ≤ 0.015; cat and reading are reported. ``--shadow-ratio 0.5`` leaves out the cast-shadow
   pixels (lit, below half the least-squares model). Last runs (loaded machine): ball, 96 photos,
   least squares, ambient constant: 0.75° mean, intensity 0.0132, 0 failed after the stationarity
   certificate (2 before: photos 42 and 92 ran out of steps at their optimum), 1240 s; bear,
   every 4th photo, least squares, ambient none: 1.34° / 0.0213, with shadow ratio 0.5:
   1.27° (median 1.30°, max 1.99°) / 0.0208, 211 s.
   Bear, all 76 photos, Cauchy, ambient none, shadow ratio 0.5: 1.51° mean (median 1.59°, max
   2.47°; target < 1.56°), intensity 0.0149 (target ≤ 0.015), 0 failed, no fallback, 1280 s.
2. Weighted sums of 6–8 photos (seeded): a real photo under several lamps at once, with exactly
   known irradiance E(n) = Σ w_k I_k max(0, n·ω_k). The 9-term fit (albedo unknown; least
   squares, Huber and Cauchy) against the 9-term floor (the best 9-term irradiance fit to the
   exact E on the same normals), both as scale-free relative RMS errors of the irradiance over
   the seen normals, and each robust fit against least squares, with its adaptive tuning
   constant and tail excess (``result.robust_tuning``, ``result.tail_excess``). Target (issue
   11): robust never more than 5% worse than least squares, never a failure. ``--sums-only``
   runs this section alone, ``--seeds 12,13`` picks the sums. Last run (2026-12-17, 11:45–12:10,
   with the judged stage of invlight.fit._robust: weights judged against an order-4 fit; seeds
   11–17, 5 sums each, 35 per object, no failure; seeds 16 and 17 not looked at before the rule
   was chosen), robust ÷ least squares, Huber / Cauchy: ball 0.857–0.920 / 0.848–0.914, bear
   0.967–1.023 / 0.973–1.037, cat 1.012–1.019 / 1.025–1.036, reading 0.809–0.906 / 0.834–0.930:
   every sum within 5% ✓ (least squares × floor: ball 2.05–4.21, bear 2.62–6.75, cat 9.3–22.1,
   reading 15.4–34.1). These are the float64 numpy re-run's figures to the third digit. Before
   the judged stage (the adaptive stage alone, seeds 11–15): bear up to 1.058 / 1.060 (seed 12's
   third sum) and 1.051 / 1.050 (seed 14's fifth) ✗; at the 95%-efficiency constants alone bear
   up to 1.078 / 1.095, cat 1.083 / 1.086. Why the rule (the cast shadows and interreflections
   of the bear, the 9-term truncation on the rim): docs/design/fit.md, "Why the last, judged stage".

3. Shared albedo (``--albedo-estimate``): each object's photos together,
   ``invlight.photos.estimate_albedo(model=Directional(1))`` (the CLI's ``--model directional
   --albedo estimate``): direction and intensity errors as in 1. Targets (issue 11): cat < 4.08°,
   reading < 4.50°, none above 10°; ball and bear within 0.5° of their per-photo figures.
   With the specular-highlight cue (``AlbedoSettings(highlights="auto")``, the default;
   invlight.photos.highlights), last run 2026-12-17 (branch hl, least squares, every 4th photo,
   loaded machine), mean / median / max, intensity error: cat 3.31° / 3.35° / 6.34°, 0.069
   (5.98° without the cue; target < 4.08° ✓, none above 10° ✓), reading 1.98° / 2.14° / 3.43°,
   0.099 (round 4's light fit failed, round 3's lights returned; target < 4.50° ✓), ball 0.49° /
   0.51° / 0.84°, 0.0275 (0.79° / 0.0173 without; ✓), bear 2.57° / 2.78° / 3.66°, 0.053
   (3.83–4.78° without; ✗: its per-photo 1.51° + 0.5°); every photo showed a highlight (24, 24,
   24, 19); 251 / 366 / 218 / 262 s. All photos not run. Since then (branch k, 2026-12-17) the
   number of regions is chosen by the highlights (docs/design/photos.md, "Choosing the number of regions"):
   bear 1.36° / 1.24° / 2.33°, 0.0249 (one region's lights, not mapped; ✓), cat unchanged 3.31°
   (eight regions).
   **Every photo** (the issue's measure), through the CLI (``invlight fit images_all/ normals.npy
   --colorspace linear --model directional --albedo estimate --albedo-view 0,0,1 --per-image -o
   DIR/light.json --albedo-out DIR/albedo.exr``, then ``--lights-files DIR``), least squares,
   2026-12-17 (branch r11, loaded machine): cat 2.66° / 2.17° / 6.37°, 0 above 10°, 0.0568
   (✓ < 4.08°; 96 of 96 photos with a highlight; 540 s), reading 1.86° / 1.56° / 6.62°, 0 above
   10°, 0.0867 (✓ < 4.50°; 96 of 96; 889 s), bear (76) 1.77° / 1.62° / 3.76°, 0.0228 (one region
   chosen, not mapped; ✓ ≤ 1.51° + 0.5°; 173 s), ball 0.63° / 0.62° / 1.18°, 0.0195 (✓ ≤ 0.75° +
   0.5°; 150 s). Their maps' sums (seed 12, 5 sums), × the floor,
   least squares / Huber / Cauchy: cat 1.86–4.37 / 1.79–4.18 / 1.79–4.16, reading 2.16–4.44 /
   1.81–3.86 / 1.79–3.86, bear 2.36–4.61 / 1.91–4.09 / 1.90–4.08: all ≤ 5× ✓; ball 1.35–2.35 /
   1.15–1.83 / 1.14–1.80: ≤ 2× ✓ robust in all 5, least squares in 4 of 5; seed 13: ball 1.58–2.02
   / 1.27–1.46 / 1.25–1.41, bear 2.65–4.83 / 2.38–4.51 / 2.38–4.51, cat 2.19–4.55 / 2.29–4.39 /
   2.33–4.38, reading 2.94–4.88 / 2.54–4.34 / 2.58–4.31 (docs/design/photos.md, last section).
   Then weighted sums as in 2 fitted with that albedo map known (written to an EXR file and read
   back, as ``--albedo albedo.exr``), against the 9-term floor and against plain least squares
   with the albedo unknown, for least squares, Huber and Cauchy. Targets: ≤ 2× the floor for
   the ball, ≤ 5× for the others. ``--albedo-maps DIR`` keeps the maps (``albedo_<object>.exr``)
   and, when an object's map is there, runs only its sums. The estimate passes DiLiGenT's view
   (0, 0, 1) (highlights out of the map) and its map is reported against albedo.pfm (median
   ratio as the scale; median, 99th percentile, share above 1.2× its mean, pixels without an
   estimate). Last run (2026-12-17, branch alb, the robust median map of
   invlight.photos.albedo_map; maps from every 8th photo, least squares; seed 12, 5 sums), × the
   floor with the map known, least squares / Huber / Cauchy (albedo unknown, least squares):
   ball 1.94–2.77 / 1.68–2.58 / 1.67–2.57 (2.05–3.68; lights 0.50°, map 1.1% median and 7.6%
   99th percentile off albedo.pfm, none above 1.2× its mean, 1396 rim pixels without an
   estimate), cat 2.82–6.03 / 3.02–6.20 / 3.03–6.21 (9.3–18.3; lights 5.20°), reading
   8.5–17.6 / 9.1–18.4 / 9.2–18.6 (17.0–27.4; lights 9.97°, not converged): ✗ for the ball in
   4 of 5 sums (2.0–2.8), the cat in 3 of 5 and the reading figure in all 5. Bear (every 4th
   photo; lights 4.78°, converged; map 4.5% median off albedo.pfm): 2.07–5.66 / 1.80–5.42 /
   1.79–5.42 (2.62–6.23), ✗ in 1 of 5; with ``AlbedoSettings(regions=1)`` (lights 1.36°, a
   one-paint object: docs/design/photos.md) 2.31–4.95 / 1.83–4.39 / 1.82–4.39, all ≤ 5.
   Diagnosis (DiLiGenT's calibrated lights, not a result): the ball's map from the calibrated
   lights on the same 12 photos gives 2.04–2.76 / 1.81–2.52 / 1.80–2.49, as the estimate's; on
   all 96 photos (this median then reproduces albedo.pfm: 0.004% median, 1.7% 99th percentile
   off) 1.36–2.30 / 1.15–1.77 / 1.14–1.74: the number of photos is the ball's limit. And the
   estimate from every 2nd photo (48; lights 0.75°, intensity 0.0124, 3 rounds, 464 s; map 0.66%
   median, 4.2% 99th percentile off albedo.pfm, 0 pixels without an estimate): 1.40–2.16 /
   1.23–1.68 / 1.22–1.67, robust ≤ 2× in all 5 sums, least squares in 3 of 5.
   The run before (2026-12-17, main at
   ca27e74, maps from every 8th photo, least squares; seed 12, 5 sums), × the floor with the
   map known, least squares / Huber / Cauchy: ball 7.8–15.8 / 3.0–5.9 / 3.0–5.9 (✗; the albedo
   unknown: 2.1–3.7), cat 3.7–6.8 / 4.1–7.8 / 4.6–8.8 (✗ in 4 of 5), reading 8.5–18.4 /
   9.7–20.0 / 10.3–20.7 (✗; its estimate's lights 9.1° off; the albedo unknown: 17–27); the
   bear not run (each estimate takes 9–25 min on the loaded machine). What limits them,
   measured (numpy, same fits) with DiLiGenT's albedo.pfm in place of the estimate (derived
   from the calibrated lights: a diagnosis only): ball 1.4–2.4 / 1.2–1.85 / 1.2–1.8, cat
   1.8–4.4 / 1.8–4.3 / 1.8–4.2, reading 2.3–5.1 / 1.8–4.0 / 1.8–3.9: the estimate, not the
   fit. The ball's estimate holds wild pixels (0.9% above 1.2× its mean, up to 67×, against
   albedo.pfm's 99th percentile 1.06×) that least squares follows and the robust losses
   discount; the cat's is off by region (its labels: see docs/design/photos.md), a misfit spread
   over the object, where the robust losses lose. The photo's departure from albedo × E (RMS,
   relative to the mean) is twice as large on concave parts (divergence of the normals < 0;
   cat 0.19–0.25) and the silhouette (≤ 3 px; 0.18–0.31) as on convex ones (0.12–0.14), yet
   leaving the concave pixels out of the fit does not help (reading, albedo.pfm: −0.4 to +0.5×
   the floor; ball +0.0 to +0.15×).

4. The one command (issue 28), ``--one-command``: ``invlight fit images_all/ normals.npy
   --colorspace linear --model directional --albedo estimate --albedo-view 0,0,1 -o DIR/lights.json``
   run as a user runs it (a fresh process, the compilation cache in a fresh folder: cold) on every
   photo of each object, its wall time, and the files scored as in 3 (``written_lights``).
   Targets (issue 28): mean direction error below the best published figure and ≤ 2° for each
   object, max ≤ 6°, intensity error ≤ 0.03, ≤ 60 s per object. Figures: benchmarks/README.md.

Run: ``python benchmarks/bench_real.py [--objects ball,bear] [--every K] [--sums 5]
[--seeds 11,12] [--sums-only] [--albedo-estimate [--segmentation segments]] [--albedo-maps DIR]
[--lights-files DIR] [--quick]`` (from the repository); ``--quick`` is every 8th photo and 2 sums
(say which subset a figure used). Skips with a message when ``../shared/data/diligent`` is absent.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

REPOSITORY = Path(__file__).resolve().parents[1]
DATA = REPOSITORY.parent / "shared" / "data" / "diligent"
OBJECTS = ("ball", "bear", "cat", "reading")
TARGETS = {"ball": 1.43, "bear": 1.56, "cat": 4.08, "reading": 4.50}


def load_object(name: str, every: int = 1):
    from invlight.io import read_image

    folder = DATA / name
    records = json.loads((folder / "lights_all.json").read_text())["images"][::every]
    normals = np.load(folder / "normals.npy")
    images, saturated = [], []
    for record in records:
        image = read_image(folder / record["file"], colorspace="linear")
        images.append(image)
        saturated.append(np.any(image >= 1.0, axis=-1))
    directions = np.array([record["direction"] for record in records], np.float64)
    directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
    intensities = np.array([record["intensity_rgb"] for record in records], np.float64)
    return normals, np.stack(images), np.stack(saturated), directions, intensities


def angles_degrees(a, b):
    a = a / np.linalg.norm(a, axis=-1, keepdims=True)
    return np.degrees(np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0)))


def scale_invariant_intensity_error(fitted, true):
    """Mean over lights and channels of |s_c Î − I| / I, s_c fitted by least squares per channel."""
    scale = np.sum(fitted * true, axis=0) / np.sum(fitted * fitted, axis=0)
    return float(np.mean(np.abs(scale * fitted - true) / true))


def calibration(name: str, every: int, robust: str, ambient: str = "constant", erode: int = 0,
                shadow_ratio: float | None = None):
    from invlight.fit import Albedo, Selection, fit_lighting, loss_named
    from invlight.lights import Directional

    normals, images, saturated, directions, intensities = load_object(name, every)
    start = time.perf_counter()
    result = fit_lighting(images, normals, saturated=saturated, model=Directional(ambient=ambient), per_image=True,
                          albedo=Albedo(known=False), loss=loss_named(robust),
                          select=Selection(erode=erode, shadow_ratio=shadow_ratio))
    seconds = time.perf_counter() - start
    errors = angles_degrees(np.asarray(result.params["directions"][:, 0], np.float64), directions)
    intensity = scale_invariant_intensity_error(np.asarray(result.params["intensities"][:, 0], np.float64), intensities)
    fallbacks = np.bincount(np.asarray(result.fallback), minlength=3)
    return {
        "object": name, "robust": robust, "ambient": ambient, "erode": erode, "shadow_ratio": shadow_ratio,
        "photos": len(errors), "failed": int(np.sum(~np.asarray(result.success))),
        "mean": float(errors.mean()), "median": float(np.median(errors)), "max": float(errors.max()),
        "intensity": intensity, "fallbacks": fallbacks.tolist(), "seconds": seconds,
    }


def nine_term_floor(normals, irradiance):
    """The best 9-term irradiance fit Σ Â_l L_lm Y_lm(n) to ``irradiance`` (M, C) on ``normals``."""
    from invlight.sh import clamped_cosine_coefficients, sh_basis

    basis = np.asarray(sh_basis(normals, order=2), np.float64) * np.asarray(
        clamped_cosine_coefficients(2, per_coefficient=True), np.float64)
    solution, *_ = np.linalg.lstsq(basis, irradiance, rcond=None)
    return basis @ solution


def scale_free_error(estimate, truth):
    """min_s ‖s Ê − E‖ / ‖E‖ per channel, averaged over channels."""
    scale = np.sum(estimate * truth, axis=0) / np.sum(estimate * estimate, axis=0)
    return float(np.mean(np.linalg.norm(scale * estimate - truth, axis=0) / np.linalg.norm(truth, axis=0)))


def weighted_sum_photos(images, saturated, count: int, seed: int):
    """``count`` weighted sums of 6–8 of an object's photos (weights 0.3–1, summing to 1), the
    same for a given ``seed``: yields (chosen indices, weights, the float32 photo, its saturated
    pixels: those saturated in any chosen photo)."""
    generator = np.random.default_rng(seed)
    for _ in range(count):
        chosen = generator.choice(len(images), size=int(generator.integers(6, 9)), replace=False)
        weights = generator.uniform(0.3, 1.0, size=len(chosen))
        weights /= weights.sum()
        photo = np.tensordot(weights, images[chosen].astype(np.float64), axes=1).astype(np.float32)
        yield chosen, weights, photo, np.any(saturated[chosen], axis=0)


def weighted_sums(name: str, count: int, seed: int = 11, losses=("none", "huber", "cauchy")):
    """Section 2: ``count`` sums (``seed``), the 9-term fit with the albedo unknown for each loss;
    a row per sum: the floor, each loss's scale-free error (or "failed: ..."), and for the robust
    losses the fit's ``robust_tuning`` and ``tail_excess`` (largest over the channels)."""
    from invlight.fit import Albedo, fit_lighting, loss_named
    from invlight.irradiance import irradiance

    normals, images, saturated, directions, intensities = load_object(name)
    valid = np.any(normals != 0, axis=-1)
    rows = []
    for chosen, weights, photo, out in weighted_sum_photos(images, saturated, count, seed):
        seen = valid & ~out
        n = normals[seen].astype(np.float64)
        exact = sum(w * intensities[k] * np.maximum(n @ directions[k], 0.0)[:, None] for w, k in zip(weights, chosen))
        floor = scale_free_error(nine_term_floor(n, exact), exact)
        row = {"images": len(chosen), "floor": floor}
        for robust in losses:
            result = fit_lighting(photo, normals, saturated=out, albedo=Albedo(known=False), loss=loss_named(robust))
            if not bool(result.success):
                row[robust] = f"failed: {result.message}"
                continue
            fitted = np.asarray(irradiance(np.asarray(result.coeffs), n), np.float64)
            row[robust] = scale_free_error(fitted, exact)
            if robust != "none":
                row[f"{robust} tuning"] = float(np.max(np.asarray(result.robust_tuning)))
                row[f"{robust} tail"] = float(np.max(np.asarray(result.tail_excess)))
        rows.append(row)
    return rows


def report_weighted_sums(name: str, count: int, seed: int, losses) -> None:
    """Section 2's lines: each loss against the floor and, for the robust ones, against least squares."""
    for row in weighted_sums(name, count, seed, losses):
        cells = []
        for robust in losses:
            value = row[robust]
            if isinstance(value, str):
                cells.append(f"{robust} {value}")
                continue
            cell = f"{robust} {value:.4f} ({value / row['floor']:.2f}× floor"
            if robust != "none" and isinstance(row.get("none"), float):
                cell += f", {value / row['none']:.3f}× least squares; tuning {row[f'{robust} tuning']:.2f} σ, " \
                        f"tail excess {100 * row[f'{robust} tail']:.1f}%"
            cells.append(cell + ")")
        print(f"{name:8s} seed {seed} sum of {row['images']}: 9-term floor {row['floor']:.4f}; " + ", ".join(cells),
              flush=True)


def shared_albedo(name: str, every: int, robust: str, sample_pixels: int | None = None, segmentation: str = "kmeans"):
    """Section 3: the object's photos together, one shared albedo map (its regions labelled by
    ``segmentation``); (row, AlbedoResult)."""
    from invlight.fit import loss_named
    from invlight.lights import Directional
    from invlight.photos import AlbedoSettings, estimate_albedo

    normals, images, saturated, directions, intensities = load_object(name, every)
    # DiLiGenT's normals are in the camera frame, +z towards the (orthographic) camera: the view
    # direction the map's highlight rule needs (invlight.photos.albedo_map).
    options = {"segmentation": segmentation, "view": (0.0, 0.0, 1.0)}
    if sample_pixels is not None:
        options["sample_pixels"] = sample_pixels
    start = time.perf_counter()
    estimate = estimate_albedo(images, normals, saturated=saturated, model=Directional(1), loss=loss_named(robust),
                               settings=AlbedoSettings(**options))
    seconds = time.perf_counter() - start
    lighting = estimate.lighting
    errors = angles_degrees(np.asarray(lighting.params["directions"][:, 0], np.float64), directions)
    intensity = scale_invariant_intensity_error(np.asarray(lighting.params["intensities"][:, 0], np.float64),
                                                intensities)
    row = {
        "object": name, "robust": robust, "photos": len(errors), "mean": float(errors.mean()),
        "median": float(np.median(errors)), "max": float(errors.max()), "above_10": int(np.sum(errors > 10)),
        "intensity": intensity, "rounds": estimate.rounds, "converged": estimate.converged, "seconds": seconds,
        **map_against_reference(name, estimate.albedo), "unestimated": estimate.unestimated,
        "regions": estimate.region_count,
        "highlights": ("not tried" if estimate.highlights is None else
                       f"{estimate.highlights.count} photos" if estimate.highlights.used else
                       f"not used: {estimate.highlights.message}"),
    }
    return row, estimate


def map_against_reference(name: str, albedo):
    """The albedo map against DiLiGenT's albedo.pfm (derived from the calibrated lights: a
    diagnosis), per channel scale-free (the median ratio as the scale), over the pixels both estimate:
    relative RMS, median and 99th percentile of |s â / a − 1| (the RMS is dominated by the darkest
    paint: the cat's eyes are 2% of its median albedo), and the share above 1.2× the map's mean."""
    from invlight.io import read_image

    reference = np.asarray(read_image(DATA / name / "albedo.pfm"), np.float64)
    both = np.all(albedo > 0, axis=-1) & np.all(reference > 0, axis=-1)
    estimate, truth = np.asarray(albedo, np.float64)[both], reference[both]
    scale = np.median(truth / estimate, axis=0)  # robust: a few wild pixels must not set it
    relative = np.abs(scale * estimate - truth) / truth
    return {"map_rms": float(np.sqrt(np.mean(relative ** 2))), "map_median": float(np.median(relative)),
            "map_p99": float(np.percentile(relative, 99)),
            "map_wild": float(np.mean(np.any(estimate > 1.2 * estimate.mean(axis=0), axis=-1)))}


def known_albedo_sums(name: str, count: int, albedo_file: Path, seed: int = 12, losses=("none", "huber", "cauchy")):
    """Section 3's sums: 6–8 photos (seeded), the 9-term fit with the albedo map of ``albedo_file``
    known (read as ``--albedo FILE`` reads it), for each loss, and plain least squares with the
    albedo unknown."""
    from invlight.fit import Albedo, fit_lighting, loss_named
    from invlight.io import read_image
    from invlight.irradiance import irradiance

    albedo = np.asarray(read_image(albedo_file), np.float32)
    normals, images, saturated, directions, intensities = load_object(name)
    valid = np.any(normals != 0, axis=-1)
    rows = []
    for chosen, weights, photo, out in weighted_sum_photos(images, saturated, count, seed):
        n = normals[valid & ~out].astype(np.float64)
        exact = sum(w * intensities[k] * np.maximum(n @ directions[k], 0.0)[:, None] for w, k in zip(weights, chosen))
        row = {"images": len(chosen), "floor": scale_free_error(nine_term_floor(n, exact), exact)}
        cases = [("least squares, albedo unknown", {"albedo": Albedo(known=False)})]
        cases += [(f"albedo map known, {robust}", {"albedo": albedo, "loss": loss_named(robust)}) for robust in losses]
        for label, options in cases:
            result = fit_lighting(photo, normals, saturated=out, **options)
            if not bool(result.success):
                row[label] = f"failed: {result.message}"
                continue
            row[label] = scale_free_error(np.asarray(irradiance(np.asarray(result.coeffs), n), np.float64), exact)
        rows.append(row)
    return rows


def report_known_albedo_sums(name: str, count: int, albedo_file: Path, seeds) -> None:
    """Section 3's sum lines: each fit against the 9-term floor."""
    for seed in seeds:
        for cells in known_albedo_sums(name, count, albedo_file, seed):
            text = ", ".join(f"{key} {value:.4f} ({value / cells['floor']:.2f}× floor)" if isinstance(value, float)
                             else f"{key} {value}" for key, value in cells.items() if key not in ("images", "floor"))
            print(f"{name:8s} seed {seed} sum of {cells['images']}: 9-term floor {cells['floor']:.4f}; {text}", flush=True)


def report_shared_albedo(name: str, every: int, robust: str, sums: int, seeds=(12,), maps=None,
                         segmentation: str = "kmeans") -> None:
    import tempfile

    from invlight.io import write_image

    row, estimate = shared_albedo(name, every, robust, segmentation=segmentation)
    print(f"{name:8s} shared albedo, {robust}, regions {segmentation}, {row['photos']} photos (every {every}th of images_all/): direction "
          f"error mean {row['mean']:.2f}° (median {row['median']:.2f}°, max {row['max']:.2f}°, {row['above_10']} above "
          f"10°; best published {TARGETS[name]}°), intensity error {row['intensity']:.4f}, {row['rounds']} rounds"
          f"{'' if row['converged'] else ' (not converged)'}, {row['regions']} regions' lights, highlights {row['highlights']}, "
          f"{row['seconds']:.0f} s; map against albedo.pfm: "
          f"relative RMS {row['map_rms']:.4f}, median {row['map_median']:.4f}, 99th percentile {row['map_p99']:.4f}, "
          f"{100 * row['map_wild']:.2f}% above 1.2x its mean, {row['unestimated']} pixels without an estimate", flush=True)
    if not sums:
        return
    with tempfile.TemporaryDirectory() as folder:
        path = write_image(Path(folder) / "albedo.exr", estimate.albedo.astype(np.float32))
        if maps is not None:
            write_image(Path(maps) / f"albedo_{name}.exr", estimate.albedo.astype(np.float32))
        report_known_albedo_sums(name, sums, path, seeds)


def one_command(name: str) -> None:
    """Section 4: the recommended command on every photo of ``name``, timed, then scored."""
    import os
    import subprocess
    import tempfile

    folder = DATA / name
    with tempfile.TemporaryDirectory() as scratch:
        environment = dict(os.environ, INVLIGHT_COMPILATION_CACHE=str(Path(scratch) / "cache"))
        command = ["invlight", "fit", str(folder / "images_all"), str(folder / "normals.npy"), "--colorspace", "linear",
                   "--model", "directional", "--albedo", "estimate", "--albedo-view", "0,0,1", "-o",
                   str(Path(scratch) / "out" / "lights.json")]
        (Path(scratch) / "out").mkdir()
        start = time.perf_counter()
        done = subprocess.run(command, env=environment, capture_output=True, text=True)
        seconds = time.perf_counter() - start
        if done.returncode != 0:
            print(f"{name:8s} the command failed: {done.stderr.strip().splitlines()[-1]}", flush=True)
            return
        note = json.loads(next((Path(scratch) / "out").glob("*.json")).read_text())["source"]["albedo"]
        print(f"{name:8s} one command, {seconds:.1f} s wall (cold); {note.split('; ', 1)[-1]}", flush=True)
        written_lights(name, Path(scratch) / "out")


def written_lights(name: str, folder: Path):
    """Section 3 through the CLI: the direction and intensity errors of the ``"lights"`` entries of
    the coefficient files ``invlight fit ... --per-image -o FOLDER/NAME.json`` wrote (each matched
    to its photo of ``lights_all.json`` by the file's ``source.images``)."""
    records = {Path(record["file"]).name: record for record in
               json.loads((DATA / name / "lights_all.json").read_text())["images"]}
    fitted, true_directions, true_intensities = [], [], []
    for path in sorted(Path(folder).glob("*.json")):
        content = json.loads(path.read_text())
        record = records[Path(content["source"]["images"][0]).name]
        light = next(entry for entry in content["lights"] if entry["type"] == "directional")
        fitted.append((light["direction"], light["intensity"]))
        true_directions.append(record["direction"])
        true_intensities.append(record["intensity_rgb"])
    if not fitted:
        raise SystemExit(f"--lights-files {folder}: no .json coefficient file there")
    directions = np.array(true_directions, np.float64)
    directions /= np.linalg.norm(directions, axis=-1, keepdims=True)
    errors = angles_degrees(np.array([d for d, _ in fitted], np.float64), directions)
    intensity = scale_invariant_intensity_error(np.array([i for _, i in fitted], np.float64),
                                                np.array(true_intensities, np.float64))
    print(f"{name:8s} coefficient files in {folder}, {len(errors)} photos: direction error mean {errors.mean():.2f}° "
          f"(median {np.median(errors):.2f}°, max {errors.max():.2f}°, {int(np.sum(errors > 10))} above 10°; best "
          f"published {TARGETS[name]}°), intensity error {intensity:.4f}", flush=True)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", default=",".join(OBJECTS))
    parser.add_argument("--every", type=int, default=1, help="use every K-th photo of images_all/")
    parser.add_argument("--sums", type=int, default=5, help="weighted sums per object (0: skip)")
    parser.add_argument("--robust", default="none,cauchy")
    parser.add_argument("--ambient", default="constant",
                        help="section 1: the directional model's ambient (comma-separated: each is run)")
    parser.add_argument("--erode", default="0", help="section 1: erode (pixels off the silhouette; comma-separated)")
    parser.add_argument("--shadow-ratio", default="none",
                        help="section 1: shadow_ratio (cast-shadow pixels out; 'none' or a fraction; comma-separated)")
    parser.add_argument("--albedo-estimate", action="store_true",
                        help="section 3 only: the shared albedo (its robust loss: the first of --robust)")
    parser.add_argument("--segmentation", default="kmeans", choices=("kmeans", "segments"),
                        help="section 3: how the albedo regions are labelled (AlbedoSettings' segmentation)")
    parser.add_argument("--quick", action="store_true", help="every 8th photo and 2 sums per object")
    parser.add_argument("--sums-only", action="store_true",
                        help="section 2 only: the weighted sums with the albedo unknown (least squares, Huber, Cauchy)")
    parser.add_argument("--seeds", default="11", help="sections 2 and 3: the sums' seeds (comma-separated)")
    parser.add_argument("--albedo-maps", default=None,
                        help="section 3: a folder of albedo_<object>.exr; an object whose map is there gets only the "
                             "known-albedo sums (no estimate); --albedo-estimate writes its maps there")
    parser.add_argument("--one-command", action="store_true",
                        help="section 4 only: the recommended invlight fit command on every photo, timed and scored")
    parser.add_argument("--lights-files", default=None,
                        help="section 3 through the CLI: only the errors of the coefficient files in this folder "
                             "(one object: --objects), as invlight fit --per-image wrote them")
    args = parser.parse_args(argv)
    seeds = [int(seed) for seed in args.seeds.split(",")]
    if args.quick:
        args.every, args.sums = 8, min(args.sums, 2)
    if not DATA.is_dir():
        print(f"skipped: the DiLiGenT data are not at {DATA} (see issue 11)")
        return 0
    sys.path.insert(0, str(REPOSITORY))
    if args.lights_files is not None:
        written_lights(args.objects.split(",")[0], Path(args.lights_files))
        return 0
    if args.one_command:
        for name in args.objects.split(","):
            one_command(name)
        return 0
    for name in args.objects.split(","):
        if args.albedo_maps and (Path(args.albedo_maps) / f"albedo_{name}.exr").is_file():
            report_known_albedo_sums(name, args.sums, Path(args.albedo_maps) / f"albedo_{name}.exr", seeds)
            continue
        if args.albedo_estimate:
            report_shared_albedo(name, args.every, args.robust.split(",")[0], args.sums, seeds, args.albedo_maps,
                                 args.segmentation)
            continue
        if args.sums_only:
            for seed in seeds:
                report_weighted_sums(name, args.sums, seed, ("none", "huber", "cauchy"))
            continue
        for robust, ambient, erode, ratio in ((r, a, int(e), None if q == "none" else float(q))
                                              for r in args.robust.split(",") for a in args.ambient.split(",")
                                              for e in args.erode.split(",") for q in args.shadow_ratio.split(",")):
            row = calibration(name, args.every, robust, ambient, erode, ratio)
            print(f"{name:8s} {robust:7s} ambient {ambient}, erode {erode}, shadow_ratio {ratio}, {row['photos']} photos (every "
                  f"{args.every}th): direction error mean {row['mean']:.2f}° "
                  f"(median {row['median']:.2f}°, max {row['max']:.2f}°; best published {TARGETS[name]}°), "
                  f"intensity error {row['intensity']:.4f}, failed {row['failed']}, fallbacks "
                  f"(none, huber, least-squares) {row['fallbacks']}, {row['seconds']:.0f} s", flush=True)
        if args.sums:
            for seed in seeds:
                report_weighted_sums(name, args.sums, seed, ("none", "huber", "cauchy"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
