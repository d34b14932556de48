"""Transfer vectors (cast shadows): 10⁵ surface points at 256 samples each, against the raw
ray-cast floor.

The floor is trimesh's Embree ``intersects_any`` alone on pre-built rays, in blocks of the
size transfer_vectors uses, built before the clock starts: (a) exactly the rays
transfer_vectors casts (built by its private ray builder, so that Embree sees the same
coherence: a point's samples sweep from its normal towards its horizon), and (b) as many
independent random cosine-weighted rays about the same normals (built here, by numpy alone). The ratio shows what the
sampling, the frames, the spherical harmonics of the blocked rays and the sums add on top of
ray casting. Target (issue 10): ≤ 2×. Run:

    python benchmarks/bench_transfer.py            # 10⁵ points
    python benchmarks/bench_transfer.py 20000      # fewer points
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import best_time  # noqa: E402

from invlight import geometry  # noqa: E402
from invlight.transfer import DEFAULT_CHUNK_RAYS, transfer_vectors  # noqa: E402


def _floor(intersector, origins, normals, samples: int, chunk_rays: int, seed: int = 0) -> float:
    """Seconds spent in intersects_any alone on len(origins) × samples pre-built rays."""
    rng = np.random.default_rng(seed)
    per_block = max(1, chunk_rays // samples)
    total = 0.0
    for start in range(0, len(origins), per_block):
        part = slice(start, start + per_block)
        n = normals[part]
        # cosine-weighted directions about n (Malley), built independently of invlight
        u, v = rng.random((2, len(n), samples))
        helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
        t = np.cross(n, helper)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        b = np.cross(n, t)
        r, phi = np.sqrt(u), 2 * np.pi * v
        directions = ((r * np.cos(phi))[..., None] * t[:, None] + (r * np.sin(phi))[..., None] * b[:, None]
                      + np.sqrt(1 - u)[..., None] * n[:, None]).reshape(-1, 3).astype(np.float32)
        ray_origins = np.repeat(origins[part], samples, axis=0).astype(np.float32)
        begin = time.perf_counter()
        intersector.intersects_any(ray_origins, directions)
        total += time.perf_counter() - begin
    return total


def _floor_same_rays(intersector, origins, normals, samples: int, chunk_rays: int, seed: int = 0) -> float:
    """Seconds in intersects_any alone on exactly the rays transfer_vectors casts."""
    from invlight.transfer import block_rays, tangent_frames

    shifts = np.random.default_rng(seed).random((len(origins), 2))
    tangents, bitangents = tangent_frames(normals)
    per_block = max(1, chunk_rays // samples)
    total = 0.0
    for start in range(0, len(origins), per_block):
        part = slice(start, start + per_block)
        ray_origins, directions = block_rays(origins[part], normals[part], tangents[part], bitangents[part],
                                              shifts[part], 0, samples, samples)
        ray_origins, directions = ray_origins.reshape(-1, 3), directions.reshape(-1, 3)
        begin = time.perf_counter()
        intersector.intersects_any(ray_origins, directions)
        total += time.perf_counter() - begin
    return total


def main(points: int = 100_000, samples: int = 256) -> dict:
    import trimesh

    mesh = geometry.primitive("blob", subdivisions=6)  # non-convex: it shadows itself
    surface, face_index = trimesh.sample.sample_surface(mesh, points, seed=0)
    normals = np.asarray(mesh.face_normals, np.float64)[face_index]
    from trimesh.ray import has_embree

    engine = "embree" if has_embree else "triangle"  # the numpy engine would take hours here
    rays = points * samples

    # warm: JAX compiles the padded spherical-harmonic batches once per process
    transfer_vectors(mesh, surface[:2000], normals[:2000], samples=samples, face_index=face_index[:2000])
    t_transfer = best_time(lambda: transfer_vectors(mesh, surface, normals, samples=samples,
                                                    face_index=face_index, engine=engine),
                           repeat=1, warmup=0)
    intersector = geometry.ray_intersector(mesh, engine)
    origins = surface + 1e-4 * float(mesh.scale) * normals
    t_floor = _floor_same_rays(intersector, origins, normals, samples, DEFAULT_CHUNK_RAYS)
    t_random = _floor(intersector, origins, normals, samples, DEFAULT_CHUNK_RAYS)
    transfer = transfer_vectors(mesh, surface[:5000], normals[:5000], samples=samples, face_index=face_index[:5000])
    shadowed = float(np.mean(np.abs(transfer[:, 0] - np.pi * 0.5 / np.sqrt(np.pi)) > 1e-6))

    print(f"transfer vectors on a {len(mesh.faces):,}-face blob ({engine}), {points:,} points x {samples} "
          f"samples = {rays:,} rays ({shadowed:.0%} of points partly shadowed)")
    print(f"  transfer_vectors                   {t_transfer:8.2f} s   {rays / t_transfer / 1e6:6.2f} Mrays/s")
    print(f"  intersects_any, the same rays      {t_floor:8.2f} s   {rays / t_floor / 1e6:6.2f} Mrays/s")
    print(f"  intersects_any, random rays        {t_random:8.2f} s   {rays / t_random / 1e6:6.2f} Mrays/s")
    print(f"  ratio to the floor (same rays)     {t_transfer / t_floor:8.2f} x   (target <= 2)")
    print(f"  ratio to random rays               {t_transfer / t_random:8.2f} x")
    return {"transfer": t_transfer, "floor": t_floor, "random_floor": t_random,
            "ratio": t_transfer / t_floor, "rays": rays}


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:]))
