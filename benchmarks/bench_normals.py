"""Normals from a mesh and calibrated cameras: 10 cameras of 1024 × 768 of a ~100k-face torus,
against Embree's own ray throughput for the same rays.

:func:`invlight.capture.mesh_normals` (what ``invlight normals`` and ``invlight fit --mesh``
run) builds each camera's rays (lens distortion undone), casts them through trimesh's Embree
intersector, recomputes each hit in float64 on its face's plane and interpolates the vertex
normals. The floor is trimesh's Embree ``intersects_first`` alone on exactly those rays (each
camera's ``rays()``, built before the clock starts), through one intersector whose scene is
built before the clock starts too. The ratio shows what ray building (the undistortion of a
distorted camera's rays included), the float64 hit points and the interpolation add on top of
ray casting (the Embree scene is the mesh's own, built once per mesh by
:func:`invlight.geometry.ray_intersector`, so warm runs do not rebuild it). No target in the issue: the figure is reported. Run:

    python benchmarks/bench_normals.py              # 10 cameras of 1024 x 768
    python benchmarks/bench_normals.py 4 512 384    # fewer, smaller
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import best_time  # noqa: E402

from invlight.cameras import PinholeCamera  # noqa: E402
from invlight.capture import mesh_normals  # noqa: E402


def _mesh():
    """A torus of 2 · 320 · 160 = 102,400 faces (it hides parts of itself from most views)."""
    import trimesh

    return trimesh.creation.torus(major_radius=1.0, minor_radius=0.4, major_sections=320,
                                  minor_sections=160)


def _cameras(count: int, width: int, height: int) -> list:
    """``count`` cameras on a ring around the torus, alternately above and below it, the mesh
    filling most of the frame; one has a little barrel distortion (undone per ray)."""
    views = []
    for index in range(count):
        angle = 2 * np.pi * index / count
        elevation = 1.6 if index % 2 == 0 else -1.1
        eye = (4.0 * np.cos(angle), 4.0 * np.sin(angle), elevation)
        views.append((f"view_{index:02d}.exr", PinholeCamera.look_at(
            eye, width=width, height=height, fx=1.2 * width, k1=-0.05 if index == 1 else 0.0)))
    return views


def main(count: int = 10, width: int = 1024, height: int = 768) -> dict:
    from trimesh.ray import has_embree
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    if not has_embree:
        print("bench_normals: embreex is not installed; nothing to compare against")
        return {}
    mesh = _mesh()
    views = _cameras(count, width, height)
    rays = count * width * height

    t_normals = best_time(lambda: mesh_normals(mesh, views, engine="embree"), repeat=3, warmup=1)
    result = mesh_normals(mesh, views, engine="embree")
    coverage = float(result.mask.mean())

    # The floor: Embree's intersects_first alone on the same rays, prebuilt, one warm scene.
    prebuilt = []
    for _, camera in views:
        origins, directions = camera.rays()
        prebuilt.append((np.ascontiguousarray(origins.reshape(-1, 3)),
                         np.ascontiguousarray(directions.reshape(-1, 3))))
    intersector = RayMeshIntersector(mesh)
    begin = time.perf_counter()
    intersector.intersects_first(*prebuilt[0])  # builds the Embree scene
    t_first_call = time.perf_counter() - begin

    def floor():
        return [intersector.intersects_first(origins, directions) for origins, directions in prebuilt]

    t_floor = best_time(floor, repeat=3, warmup=1)
    hits = sum(int(np.sum(first >= 0)) for first in floor())
    assert hits == int(result.mask.sum()), "the floor must cast the very rays mesh_normals casts"
    t_rays = best_time(lambda: [camera.rays() for _, camera in views], repeat=3, warmup=1)
    t_scene = best_time(lambda: RayMeshIntersector(mesh).intersects_first(
        prebuilt[0][0][:1], prebuilt[0][1][:1]), repeat=5, warmup=1)

    print(f"normals of a {len(mesh.faces):,}-face torus, {count} cameras of {width} x {height} = "
          f"{rays:,} rays ({coverage:.0%} of pixels on the mesh), Embree (embreex)")
    print(f"  mesh_normals                       {t_normals:8.2f} s   {rays / t_normals / 1e6:6.2f} Mrays/s")
    print(f"  intersects_first, the same rays    {t_floor:8.2f} s   {rays / t_floor / 1e6:6.2f} Mrays/s")
    print(f"  ratio to Embree's own throughput   {t_normals / t_floor:8.2f} x")
    print(f"  of which: building the rays        {t_rays:8.2f} s;  Embree scene build "
          f"{t_scene * 1e3:.0f} ms once per mesh (not timed above; first call {t_first_call * 1e3:.0f} ms)")
    return {"normals": t_normals, "floor": t_floor, "ratio": t_normals / t_floor, "rays": rays,
            "build_rays": t_rays, "scene": t_scene}


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:]))
