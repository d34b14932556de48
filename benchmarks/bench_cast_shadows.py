"""Cast shadows in ``model=Directional()`` (``visibility=``): what the loop costs.

A ball on a ground plane under a sun and a sky ambient (as ``tests/test_fit_cast_shadows.py``,
rendered by ``invlight.render.blocked_irradiance``), four views of SIZE × SIZE. Timed warm, in
the same run:

- the shadow-aware fit (the start search, then re-casts and re-solves until the shadowed pixels
  stop changing) against the plain directional fit of the same pixels (the baseline: the ratio
  is what the shadows cost);
- one re-cast of the visibility with its band (1 + 6 directions per light,
  ``invlight.fit.visibility_and_band``) against Embree's ``intersects_any``
  alone on the same rays, pre-built (the ray-cast floor).

Also printed: the direction and intensity errors of both fits. Run:

    python benchmarks/bench_cast_shadows.py          # 4 views of 128 × 128
    python benchmarks/bench_cast_shadows.py 64       # smaller
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import best_time  # noqa: E402

SUN = np.array([0.6, -0.3, 0.75]) / np.linalg.norm([0.6, -0.3, 0.75])
INTENSITY = np.array([3.0, 2.6, 2.0])
SKY = np.array([0.10, 0.12, 0.16])
EYES = [(2.5, 0.5, 2.0), (-1.0, 2.4, 2.2), (-1.5, -2.4, 2.0), (0.3, 0.2, 3.5)]


def scene(size: int):
    import trimesh

    from invlight.cameras import PinholeCamera
    from invlight.geometry import render_normals
    from invlight.render import blocked_irradiance

    ground = trimesh.creation.box(extents=(4.0, 4.0, 0.2))
    ground.apply_translation((0.0, 0.0, -0.1))
    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    ball.apply_translation((0.0, 0.0, 0.5))
    mesh = trimesh.util.concatenate([ground, ball])
    gbuffers = [render_normals(mesh, PinholeCamera.look_at(eye, (0.0, 0.0, 0.3), width=size, height=size,
                                                           fx=float(size))) for eye in EYES]
    images = np.zeros((len(EYES), size, size, 3), np.float32)
    rng = np.random.default_rng(0)
    for index, g in enumerate(gbuffers):
        seen = g.mask
        normals = g.normals[seen].astype(np.float64)
        blocked = blocked_irradiance(mesh, g.points[seen], normals, g.face_index[seen], SUN[None], INTENSITY[None])
        irradiance = np.maximum(normals @ SUN, 0.0)[:, None] * INTENSITY - blocked + np.pi * SKY
        images[index][seen] = irradiance / np.pi + rng.normal(scale=0.002, size=irradiance.shape)
    return mesh, gbuffers, images, np.stack([g.normals for g in gbuffers])


def angle_degrees(a, b):
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))))


def main(size: int = 128) -> None:
    from invlight.fit import Solver, fit_lighting
    from invlight.fit import cone_directions, visibility_and_band
    from invlight.geometry import ray_intersector
    from invlight.lights import Directional
    from invlight.transfer import LightVisibility

    mesh, gbuffers, images, normals = scene(size)
    visibility = LightVisibility(mesh, gbuffers)
    seen = int(np.any(normals != 0, axis=-1).sum())
    print(f"{len(EYES)} views of {size} x {size}, {seen} seen pixels, {len(mesh.faces)} faces")

    start = time.perf_counter()
    plain = fit_lighting(images, normals, model=Directional())
    shadowed = fit_lighting(images, normals, model=Directional(), visibility=visibility)
    print(f"first calls (compilation included): {time.perf_counter() - start:.1f} s")
    for name, result in (("plain", plain), ("shadow-aware", shadowed)):
        print(f"  {name}: direction {angle_degrees(np.asarray(result.params['directions'][0]), SUN):.3f} deg off, intensity "
              f"{100 * np.max(np.abs(np.asarray(result.params['intensities'][0]) / INTENSITY - 1)):.2f}% off")
    print(f"  shadow-aware: {int(shadowed.shadow_iterations)} re-solves, "
          f"{'converged' if int(shadowed.shadow_changes) == 0 else 'not converged'}")

    plain_time = best_time(lambda: fit_lighting(images, normals, model=Directional()).params["directions"], repeat=3,
                           warmup=0)
    shadow_time = best_time(lambda: fit_lighting(images, normals, model=Directional(),
                                                 visibility=visibility).params["directions"], repeat=3, warmup=0)
    print(f"shadow-aware fit {1e3 * shadow_time:.0f} ms vs plain directional fit {1e3 * plain_time:.0f} ms: "
          f"{shadow_time / plain_time:.1f}x")

    directions = np.broadcast_to(np.asarray(shadowed.params["directions"], np.float64), (len(EYES), 1, 3))
    radius = np.full(len(EYES), Solver().shadow_band[0])  # the band's smallest radius
    shape = images.shape[:3] + (1,)
    cast_time = best_time(lambda: visibility_and_band(visibility, directions, radius, shape), repeat=3, warmup=1)
    # The floor: the same rays (the pixels' points lifted along their faces, towards the 7
    # directions, only where they face the light), pre-built, Embree alone.
    intersector = ray_intersector(mesh, "auto")
    rays = []
    every = np.concatenate([directions[None], cone_directions(directions, radius)])  # (7, N, 1, 3)
    for index, g in enumerate(gbuffers):
        valid = g.mask
        faces = np.asarray(mesh.face_normals, np.float64)[g.face_index[valid]]
        origins = g.points[valid] + 1e-4 * float(mesh.scale) * faces
        for direction in every[:, index, 0]:
            cast = (g.normals[valid] @ direction > 0) & (faces @ direction > 0)
            rays.append((origins[cast], np.broadcast_to(direction, (int(cast.sum()), 3))))
    count = sum(len(o) for o, _ in rays)
    floor = best_time(lambda: [intersector.intersects_any(o, d) for o, d in rays], repeat=3, warmup=1)
    print(f"one re-cast with its band ({count} rays): {1e3 * cast_time:.1f} ms vs Embree alone "
          f"{1e3 * floor:.1f} ms: {cast_time / floor:.2f}x")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 128)
