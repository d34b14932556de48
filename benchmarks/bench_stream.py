"""Streamed joint fits larger than memory: ``invlight fit IMAGES NORMALS --stream`` on 48 and
200 views of 1024 × 1024 (5 × 10⁷ and 2 × 10⁸ pixels) from EXR files, normals in one
(N, H, W, 3) ``.npy``.

Measured in the same run, on the same files:

- the fit: ``invlight fit --stream`` in a subprocess (a fresh Python: start-up and imports
  included), its wall time and its peak resident memory (``ru_maxrss`` of that child alone, read
  by a wrapper process); twice, cold (compiling the chunk sums, ~3 s on an idle machine) and
  warm (the command line's persistent compilation cache, a user's next run);
- the read floor: the same files read once each with the same readers
  (:func:`invlight.io.read_image_with_info` for the images, :class:`invlight.io.NpyMaps` for the
  normals), timed inside a subprocess (imports excluded: in the floor's favour).

Targets (issue 14): peak memory ≤ 1 GB for both sizes, wall time ≤ 2 × the read floor.

Last figures (2026-12-17 12:37–12:50, idle 2 cores, every view distinct): 48 views, three runs,
warm 13.65 / 8.17 / 10.03 s = 2.55× / 1.76× / 1.82× the read floor (5.05–5.80 s), cold 2.72× /
2.14× / 2.23×, peak RSS 0.44–0.50 GB; the first run, started right after bench_batch's three
runs, also wrote its files slower (64 s against 45 s) and is the one above 2×. 200 views: warm
30.9 s = 1.40× the 22.1–24.0 s read (cold 1.63×), peak 0.43 / 0.53 GB. Targets ≤ 2×, ≤ 1 GB.
Before (2026-12-17 10:00, idle 2 cores, ``--distinct 48``): 48 views warm 8.73 s = 1.68× the
5.21–5.53 s read (cold 10.63 s = 2.04×), peak RSS 0.41 GB (cold 0.53); 200 views warm 28.57 s =
1.39× the 20.6–22.7 s read (cold 1.45×), 0.44 GB (cold 0.55). Before, idle 2 cores, before the read-ahead thread: 48 views 8.7 s = 2.05× the 4.2 s read
(cold 2.44×), 0.39 GB; 200 views 34.4 s = 1.63× the 21.1 s read, 0.40 GB. With the read-ahead
(``ImageStream(prefetch=)``) and the result's programs compiled during the reading, the same 48
files side by side with the code before at load average 17-19 (CPU-bound, no core free for the
overlap): read 13.9-15.6 s, before 45.3 / 47.9 s, after 44.0 / 44.4 s; not yet measured idle.
``--in-memory`` also runs, on the same files, the plain command ``invlight fit IMAGES NORMALS`` (no
``--stream``: it streams by itself when the in-memory fit would exceed the memory budget, 1 GB at
most by default; issue 31's target: peak ≤ 1 GB for 48 views) and the in-memory fit forced with
``--memory-budget 1TB`` (the memory it needs).

The views: a unit sphere filling the frame, seen from Fibonacci directions, lit by a random
9-term lighting, float32 EXR (ZIP), Gaussian noise σ = 0.01. Files are written into a temporary
folder and removed; ``--distinct K`` writes only K distinct views and links the others to them
(for a short disk; the files read are then fewer distinct inodes but as many reads).

Run: ``python benchmarks/bench_stream.py`` (the lead's full run; 48 and 200 views), or
``--quick`` (8 views) on a busy machine.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPOSITORY = Path(__file__).resolve().parents[1]

READ_FLOOR = """
import sys, time
from pathlib import Path
from invlight.io import NpyMaps, collect_image_paths, read_image_with_info
folder, normals = Path(sys.argv[1]), sys.argv[2]
start = time.perf_counter()
maps = NpyMaps(normals)
total = 0.0
for index, path in enumerate(collect_image_paths([folder])):
    image, _ = read_image_with_info(path, allow_nonfinite=True, channels=4)
    total += float(image[0, 0, 0]) + float(maps[index][0, 0, 0])
print(time.perf_counter() - start)
"""

PEAK = """
import resource, subprocess, sys, time
start = time.perf_counter()
code = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
seconds = time.perf_counter() - start
if code.returncode:
    sys.exit(code.stderr)
print(seconds, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)
"""


def fibonacci_directions(count):
    index = np.arange(count) + 0.5
    z = 1.0 - 2.0 * index / count
    radius = np.sqrt(1.0 - z * z)
    phi = np.pi * (1.0 + math.sqrt(5.0)) * index
    return np.stack([radius * np.cos(phi), radius * np.sin(phi), z], axis=-1)


def sphere_normals(size, direction):
    """(size, size, 3) float32 normals of a unit sphere seen along −direction; 0 off the disc."""
    rows, columns = np.mgrid[0:size, 0:size]
    u = 2 * (columns + 0.5) / size - 1
    v = 1 - 2 * (rows + 0.5) / size
    r2 = u * u + v * v
    local = np.stack([u, v, np.sqrt(np.clip(1 - r2, 0, None))], axis=-1)
    w = np.asarray(direction, np.float64)
    helper = np.array([1.0, 0, 0]) if abs(w[0]) < 0.9 else np.array([0, 1.0, 0])
    a = np.cross(helper, w)
    a /= np.linalg.norm(a)
    b = np.cross(w, a)
    world = local @ np.stack([a, b, w])
    world[r2 >= 1] = 0
    return world.astype(np.float32)


def write_views(folder: Path, count: int, size: int, distinct: int, truth):
    import invlight as il
    from invlight.io import write_exr

    images = folder / "images"
    images.mkdir()
    normals_path = folder / "normals.npy"
    stack = np.lib.format.open_memmap(normals_path, mode="w+", dtype=np.float32, shape=(count, size, size, 3))
    rng = np.random.default_rng(0)
    directions = fibonacci_directions(distinct)
    for index in range(count):
        source = index % distinct
        target = images / f"view_{index:04d}.exr"
        if index < distinct:
            normals = sphere_normals(size, directions[source])
            image = np.asarray(il.shade(truth, normals)) + rng.normal(scale=0.01, size=normals.shape).astype(np.float32)
            image[~np.any(normals != 0, axis=-1)] = 0.0
            write_exr(target, image)
        else:
            os.link(images / f"view_{source:04d}.exr", target)
            normals = stack[source]
        stack[index] = normals
    stack.flush()
    del stack
    return images, normals_path


def measure(count: int, size: int, distinct: int, in_memory: bool, keep: Path | None):
    import invlight as il

    rng = np.random.default_rng(1)
    truth = rng.normal(scale=0.3, size=(9, 3)).astype(np.float32)
    truth[0] += 3.0
    folder = Path(tempfile.mkdtemp(prefix="bench_stream_", dir=keep))
    # The command line keeps its compiled programs (INVLIGHT_COMPILATION_CACHE): a fresh cache
    # here, so the first fit compiles (cold) and the second finds it (warm, a user's next run).
    environment = dict(os.environ, PYTHONPATH=str(REPOSITORY), INVLIGHT_COMPILATION_CACHE=str(folder / "cache"))
    # A user's Python keeps the modules' bytecode (.pyc); with PYTHONDONTWRITEBYTECODE set (as in
    # some sandboxes and containers) and a venv installed without it (uv's default), every run
    # compiled JAX's, SciPy's and invlight's sources again: about 0.8 s of a 10 s fit.
    environment.pop("PYTHONDONTWRITEBYTECODE", None)
    try:
        start = time.perf_counter()
        images, normals = write_views(folder, count, size, min(distinct, count), truth)
        written = time.perf_counter() - start
        gigabytes = sum(p.stat().st_size for p in images.iterdir()) / 1e9 + normals.stat().st_size / 1e9

        def floor():
            out = subprocess.run([sys.executable, "-c", READ_FLOOR, str(images), str(normals)], env=environment,
                                 capture_output=True, text=True, check=True)
            return float(out.stdout.split()[-1])

        def fit(*extra):
            output = folder / "coeffs.json"
            out = subprocess.run([sys.executable, "-c", PEAK, sys.executable, "-m", "invlight", "fit", str(images),
                                  str(normals), *extra, "-o", str(output)], env=environment, capture_output=True,
                                 text=True)
            if out.returncode:
                raise SystemExit(f"invlight fit {' '.join(extra)} failed: {out.stderr.strip()}")
            seconds, kilobytes = out.stdout.split()
            coeffs = il.read_coefficients(output)
            return float(seconds), int(kilobytes) / 1e6, float(np.max(np.abs(coeffs - truth)))

        floor_before = floor()
        cold, cold_peak, _ = fit("--stream")
        seconds, peak, error = fit("--stream")
        floor_after = floor()
        read_floor = min(floor_before, floor_after)
        print(f"{count} views of {size}×{size} ({count * size * size / 1e6:.0f} Mpixels, {gigabytes:.2f} GB of "
              f"files, {min(distinct, count)} distinct; written in {written:.0f} s)")
        print(f"  read floor (images + normal maps, once): {floor_before:.2f} s before the fit, {floor_after:.2f} s "
              "after")
        print(f"  invlight fit --stream, cold (compiles): {cold:.2f} s wall = {cold / read_floor:.2f} × the read "
              f"floor, peak RSS {cold_peak:.2f} GB")
        print(f"  invlight fit --stream, warm (compilation cache): {seconds:.2f} s wall = {seconds / read_floor:.2f} "
              f"× the read floor (target ≤ 2), peak RSS {peak:.2f} GB (target ≤ 1), max |L − truth| {error:.1e}")
        row = {"views": count, "size": size, "stream_seconds": seconds, "cold_seconds": cold, "read_floor": read_floor,
               "ratio": seconds / read_floor, "cold_ratio": cold / read_floor, "peak_gb": max(peak, cold_peak),
               "error": error}
        if in_memory:
            seconds, peak, error = fit()
            print(f"  invlight fit (plain, default memory budget): {seconds:.2f} s wall, peak RSS {peak:.2f} GB "
                  f"(target ≤ 1), max |L − truth| {error:.1e}")
            row.update(plain_seconds=seconds, plain_peak_gb=peak)
            seconds, peak, error = fit("--memory-budget", "1TB")
            print(f"  invlight fit --memory-budget 1TB (in memory): {seconds:.2f} s wall, peak RSS {peak:.2f} GB, "
                  f"max |L − truth| {error:.1e}")
            row.update(memory_seconds=seconds, memory_peak_gb=peak)
        return row
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="8 views (a busy machine)")
    parser.add_argument("--views", type=int, nargs="*", help="view counts (default 48 200)")
    parser.add_argument("--size", type=int, default=1024)
    parser.add_argument("--distinct", type=int, default=10**9, help="distinct views written (the rest linked)")
    parser.add_argument("--in-memory", action="store_true",
                        help="also the plain fit (default memory budget) and the in-memory fit of the same files")
    parser.add_argument("--tmp", type=Path, default=None, help="folder for the temporary files")
    parser.add_argument("--json", type=Path, default=None, help="write the figures here")
    arguments = parser.parse_args()
    views = arguments.views or ([8] if arguments.quick else [48, 200])
    rows = [measure(count, arguments.size, arguments.distinct, arguments.in_memory, arguments.tmp) for count in views]
    if arguments.json:
        arguments.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
