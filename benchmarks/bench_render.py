"""Rendering speed: ray casting with Embree vs trimesh's numpy intersector, an image from
9 coefficients vs the brute-force integral over the map it was prefiltered from, and the
brute-force integral against its FLOP floor.

The first two have no target; their ratios show why the defaults are what they are (Embree when
installed; brute force only for ground truth). The third (issue 30): brute-force rendering of a
sphere view under a real light probe (``../shared/data/probes/rnl_probe.hdr``, 900 × 900 angular,
637,900 pixels; the bundled map without it) against the same integral's arithmetic done by numpy:
``einsum("np,pc->nc")`` of the Lambert weights max(n · ω, 0) Ω, precomputed for as many normals as
fit in 256 MB, with the map's radiance, timed in the same run and scaled to all the normals (this
floor reads the weights from memory); and the same einsum on one cache-sized 256 × 1024 block of
weights, repeated, scaled to all the terms (the arithmetic alone; the weights' clamp and the
first product are free in both floors). invlight beats both because it sums only the block pairs
the horizon cuts term by term (``BruteForceSettings``). It prints user and system CPU time and
minor page faults (``resource.getrusage``). Run:

    python benchmarks/bench_render.py                      # all three, a 160 x 120 view
    python benchmarks/bench_render.py --brute-only --size 640x480
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import best_time  # noqa: E402

from invlight import geometry, synth  # noqa: E402
from invlight.envmap import pixel_directions, solid_angles, valid_pixels  # noqa: E402
from invlight.prefiltering import brute_force_irradiance, prefilter  # noqa: E402
from invlight.render import render_image  # noqa: E402


def main(size: int = 256, brute_size=(160, 120), probe: Path = None, brute_only: bool = False) -> dict:
    results = {} if brute_only else ray_casting_and_rendering(size)
    results.update(brute_force_against_floor(brute_size, PROBE if probe is None else probe))
    return results


def ray_casting_and_rendering(size: int = 256) -> dict:
    mesh = geometry.primitive("blob", subdivisions=5)
    camera = geometry.perspective_camera((3.0, -2.0, 1.8), width=size, fov=40.0)
    small = geometry.perspective_camera((3.0, -2.0, 1.8), width=32, fov=40.0)
    t_embree = best_time(lambda: geometry.render_normals(mesh, small, engine="embree"), repeat=5, warmup=1)
    t_triangle = best_time(lambda: geometry.render_normals(mesh, small, engine="triangle"), repeat=1, warmup=0)
    t_embree_full = best_time(lambda: geometry.render_normals(mesh, camera, engine="embree"), repeat=5, warmup=1)

    envmap, format, _ = synth.bundled_envmap()
    coeffs = prefilter(envmap, format=format)
    gbuffer = geometry.render_normals(mesh, camera)
    t_nine = best_time(lambda: render_image(coeffs, gbuffer), repeat=5, warmup=1)
    t_brute = best_time(lambda: render_image(envmap, gbuffer, format=format), repeat=3, warmup=1)
    t_shadow = best_time(lambda: render_image(envmap, gbuffer, format=format, shadows=True, mesh=mesh),
                         repeat=2, warmup=1)
    pixels = int(gbuffer.mask.sum())

    print(f"ray casting a {len(mesh.faces):,}-face mesh (best of several warm runs)")
    print(f"  32 x 32, Embree (embreex)          {t_embree * 1e3:8.1f} ms")
    print(f"  32 x 32, trimesh ray_triangle      {t_triangle * 1e3:8.1f} ms   {t_triangle / t_embree:6.1f}x slower")
    print(f"  {size} x {size}, Embree               {t_embree_full * 1e3:8.1f} ms")
    print(f"rendering {pixels:,} object pixels of {size} x {size} under a {envmap.shape[1]} x {envmap.shape[0]} map")
    print(f"  9 coefficients (eq 7)              {t_nine * 1e3:8.1f} ms")
    print(f"  brute force over the map (eq 1)    {t_brute * 1e3:8.1f} ms   {t_brute / t_nine:6.1f}x slower")
    print(f"  brute force + cast shadows         {t_shadow * 1e3:8.1f} ms   {t_shadow / t_nine:6.1f}x slower")
    return {"embree": t_embree, "triangle": t_triangle, "nine": t_nine, "brute": t_brute, "shadows": t_shadow}


PROBE = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "probes" / "rnl_probe.hdr"


class Usage:
    """Wall, user and system seconds and minor page faults of the block it times (this process)."""

    def __enter__(self):
        self._usage = resource.getrusage(resource.RUSAGE_SELF)
        self._start = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self._start
        usage = resource.getrusage(resource.RUSAGE_SELF)
        self.user = usage.ru_utime - self._usage.ru_utime
        self.system = usage.ru_stime - self._usage.ru_stime
        self.faults = usage.ru_minflt - self._usage.ru_minflt
        return False

    def line(self) -> str:
        share = self.system / self.user if self.user > 0 else float("nan")
        return (f"{self.wall:8.2f} s   user {self.user:7.2f} s  sys {self.system:6.2f} s ({100 * share:4.1f}% of user)"
                f"  {self.faults:>10,} minor faults")


def _einsum_floor(directions, omega, radiance, normals, budget_bytes: int = 256 * 2**20, repeat: int = 3):
    """Seconds numpy's einsum takes for Σ_p A[n, p] R[p, c] over all ``normals``.

    A = max(n · ω_p, 0) Ω_p (float32) is built for the first m normals (m × P under
    ``budget_bytes``), outside the timing; the einsum of those m rows is timed (best of
    ``repeat``) and scaled by len(normals) / m.
    """
    pixels = directions.shape[0]
    rows = int(max(1, min(len(normals), budget_bytes // (4 * pixels))))
    weights = np.maximum(normals[:rows] @ directions.T, 0.0) * omega  # (m, P) float32
    best = float("inf")
    with Usage() as usage:
        for _ in range(repeat):
            start = time.perf_counter()
            np.einsum("np,pc->nc", weights, radiance, optimize=True)
            best = min(best, time.perf_counter() - start)
    scale = len(normals) / rows
    return best * scale, usage, rows, scale / repeat


def _einsum_block_floor(directions, omega, radiance, normals, terms: int, block=(256, 1024), repeat: int = 200):
    """Seconds numpy's einsum takes for ``terms`` terms in cache-sized (n × p) blocks of Lambert
    weights × radiance (p, C): one block's einsum, best of ``repeat``, scaled by terms / (n·p)."""
    rows, columns = block
    weights = np.maximum(normals[:rows] @ directions[:columns].T, 0.0) * omega[:columns]
    part = np.ascontiguousarray(radiance[:columns])
    best = float("inf")
    for _ in range(repeat):
        start = time.perf_counter()
        np.einsum("np,pc->nc", weights, part, optimize=True)
        best = min(best, time.perf_counter() - start)
    return best * terms / weights.size


def brute_force_against_floor(size=(160, 120), probe: Path = PROBE) -> dict:
    """Brute-force rendering of one sphere view vs the einsum floor of the same integral."""
    from invlight.io import read_envmap

    if probe is not None and Path(probe).exists():
        envmap, format = read_envmap(Path(probe), format="angular")
        name = Path(probe).name
    else:
        envmap, format, _ = synth.bundled_envmap()
        name = "the bundled map"
    envmap = np.asarray(envmap, np.float32)
    width, height = size
    camera = geometry.orthographic_camera((3.0, 0.0, 1.0), width=width, height=height)
    gbuffer = geometry.sphere_normals(camera)
    normals = np.asarray(gbuffer.normals[gbuffer.mask], np.float32)
    shape = envmap.shape[:2]
    inside = valid_pixels(shape, format).reshape(-1)
    directions = pixel_directions(shape, format).reshape(-1, 3)[inside].astype(np.float32)
    omega = solid_angles(shape, format).reshape(-1)[inside].astype(np.float32)
    radiance = envmap.reshape(-1, envmap.shape[-1])[inside]
    terms = len(normals) * len(directions)

    with Usage() as cold:
        brute_force_irradiance(envmap, normals, format=format).block_until_ready()
    with Usage() as warm:
        values = np.asarray(brute_force_irradiance(envmap, normals, format=format))
    floor, floor_usage, rows, scale = _einsum_floor(directions, omega, radiance, normals)
    block_floor = _einsum_block_floor(directions, omega, radiance, normals, terms)
    # the same integral in float64 numpy for a few normals: the brute force's accuracy
    check = normals[:: max(1, len(normals) // 64)][:64].astype(np.float64)
    exact = (np.maximum(check @ directions.T.astype(np.float64), 0.0) * omega) @ radiance.astype(np.float64)
    error = float(np.max(np.abs(values[:: max(1, len(normals) // 64)][:64] - exact)) / np.max(np.abs(exact)))

    print(f"brute-force irradiance: {len(normals):,} normals (a sphere, {width} x {height}) x {len(directions):,} "
          f"pixels of {name} ({format}) = {terms:.3g} terms")
    print(f"  invlight, first call (compiles)    {cold.line()}")
    print(f"  invlight, warm                     {warm.line()}   {warm.wall / terms * 1e12:6.1f} ps/term")
    print(f"  numpy einsum floor                 {floor:8.2f} s   (np,pc->nc on ({rows}, {len(directions)}) x "
          f"({len(directions)}, {radiance.shape[1]}) float32, x {len(normals) / rows:.1f}; scaled: "
          f"user {floor_usage.user * scale:.2f} s, sys {floor_usage.system * scale:.2f} s)")
    print(f"  numpy einsum, cache-sized blocks   {block_floor:8.2f} s   (np,pc->nc on (256, 1024) x (1024, "
          f"{radiance.shape[1]}), best of 200, x {terms / (256 * 1024):,.0f})")
    print(f"  invlight / floor                   {warm.wall / floor:8.2f}x    / cache-sized floor "
          f"{warm.wall / block_floor:.2f}x    max error vs float64 numpy {error:.1e} of the largest value")
    return {"brute_warm": warm.wall, "brute_cold": cold.wall, "floor": floor, "block_floor": block_floor,
            "user": warm.user,
            "system": warm.system, "faults": warm.faults, "terms": terms, "error": error}


def _size(text: str) -> tuple[int, int]:
    width, _, height = text.lower().partition("x")
    return int(width), int(height or width)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=_size, default=(160, 120),
                        help="the brute force's sphere view WIDTHxHEIGHT (160x120)")
    parser.add_argument("--probe", type=Path, default=PROBE, help="angular light probe (rnl_probe.hdr)")
    parser.add_argument("--brute-only", action="store_true", help="only the brute force against its floor")
    arguments = parser.parse_args()
    main(brute_size=arguments.size, probe=arguments.probe, brute_only=arguments.brute_only)
