"""The exposure per image (issue 11): its warm fit against the plain joint fit of the same pixels.

Six views of a sphere (per-image normal maps, float32) under a random 9-term lighting, each
times a gain in ×0.3–3, with Gaussian noise of 0.5% of the mean value. Timed in the same run:
``fit_lighting(..., exposure="per-image")`` and the plain joint fit of the same images divided
by their true gains (the baseline: what a known exposure costs); printed with their ratio and
the gains' largest relative error (target 0.5%). Run:

    python benchmarks/bench_exposure.py          # six views of 256 × 256
    python benchmarks/bench_exposure.py 128
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import best_time  # noqa: E402

import invlight as il  # noqa: E402
from invlight.fit import fit_lighting  # noqa: E402

GAINS = np.array([1.0, 0.3, 3.0, 0.7, 2.0, 1.4], np.float32)
VIEWS = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]


def sphere_views(size: int) -> np.ndarray:
    """(6, size, size, 3) normals of a unit sphere seen from the six axis directions."""
    rows, columns = np.mgrid[0:size, 0:size]
    u = 2 * (columns + 0.5) / size - 1
    v = 1 - 2 * (rows + 0.5) / size
    r2 = u * u + v * v
    local = np.stack([u, v, np.sqrt(np.clip(1 - r2, 0, None))], axis=-1)
    local[r2 >= 1] = 0
    out = []
    for direction in VIEWS:
        d = np.asarray(direction, np.float64)
        helper = np.array([0.0, 1.0, 0.0]) if abs(d[0]) > 0.9 else np.array([1.0, 0.0, 0.0])
        a = np.cross(helper, d)
        a /= np.linalg.norm(a)
        b = np.cross(d, a)
        out.append(local @ np.stack([a, b, d], axis=1).T)
    return np.stack(out).astype(np.float32)


def main() -> None:
    size = int(sys.argv[1]) if len(sys.argv) > 1 else 256
    rng = np.random.default_rng(0)
    normals = sphere_views(size)
    truth = rng.normal(scale=0.3, size=(9, 3)).astype(np.float32)
    truth[0] += 3.0
    clean = np.stack([np.asarray(il.shade(truth, n)) for n in normals])
    inside = (np.linalg.norm(normals, axis=-1) > 0)[..., None]
    noise = 0.005 * float(np.mean(clean[np.broadcast_to(inside, clean.shape)]))
    images = (clean + noise * rng.standard_normal(clean.shape) * inside).astype(np.float32)
    exposed = images * GAINS[:, None, None, None]

    result = fit_lighting(exposed, normals, exposure="per-image")
    error = float(np.max(np.abs(np.asarray(result.exposure) / GAINS - 1)))
    joint = best_time(lambda: fit_lighting(exposed, normals, exposure="per-image").coeffs, repeat=5, warmup=1)
    plain = best_time(lambda: fit_lighting(images, normals).coeffs, repeat=5, warmup=1)
    print(f"6 views of {size} × {size} ({int(result.pixels_used)} pixels used), float32")
    print(f"  exposure='per-image', warm: {1e3 * joint:.1f} ms ({int(result.iterations)} Gauss–Newton steps); "
          f"gains' largest relative error {100 * error:.3f}% (target 0.5%)")
    print(f"  plain joint fit of the same pixels at known exposure: {1e3 * plain:.1f} ms")
    print(f"  ratio: {joint / plain:.1f}×")


if __name__ == "__main__":
    main()
