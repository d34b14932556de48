"""Prefiltering a 2048×1024 lat-long map (eq 10) against reading it, and against brute force.

Targets (issue 3), measured in the same run on the same in-memory float32 map:

- prefiltering, warm (jitted, tables precomputed), within 3× of numpy's ``img.sum()`` (the time
  to read the map once);
- prefiltering at least 1000× faster than the brute-force integral (eq 1 over the full map)
  producing a 64×32 irradiance map — the paper's "three orders of magnitude".

Also times the dense-table path (the one non-lat-long formats use) on the same map. Run:

    python benchmarks/bench_prefilter.py
    env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE python benchmarks/bench_prefilter.py  # numpy at its best
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import best_time  # noqa: E402

import importlib  # noqa: E402

# the module (``invlight.prefiltering`` may also be re-exported as the function)
pf = importlib.import_module("invlight.prefiltering")


def main(height: int = 1024, width: int = 2048, brute_repeat: int = 1) -> dict:
    rng = np.random.default_rng(0)
    image_np = rng.random((height, width, 3), dtype=np.float32)
    image = jax.device_put(image_np)
    shape = (height, width)

    start = time.perf_counter()
    pf.prefilter(image, format="latlong").block_until_ready()  # builds the tables, compiles
    t_cold = time.perf_counter() - start

    t_sum = best_time(lambda: image_np.sum())
    t_prefilter = best_time(lambda: pf.prefilter(image, format="latlong"))

    # the dense (H·W, 9) float32 table path, as for angular / cube / cross maps
    weights = jax.device_put(pf.prefilter_weights(shape, format="latlong").astype(np.float32))
    t_dense = best_time(lambda: pf.apply_prefilter_weights(image, weights), repeat=10)

    # brute force: eq 1 for each of the 64×32 output directions over all 2 097 152 pixels
    pf.brute_force_irradiance_map(image[:64, :128], format="latlong", shape=(32, 64))  # compile
    t_brute = best_time(
        lambda: pf.brute_force_irradiance_map(image, format="latlong", shape=(32, 64)),
        repeat=brute_repeat,
        warmup=1,
    )

    print(f"prefiltering a {width}×{height} lat-long map (float32, {jax.default_backend()})")
    print(f"  first call (tables + compile)   {t_cold * 1e3:9.2f} ms")
    print(f"  numpy img.sum()                 {t_sum * 1e3:9.2f} ms   baseline")
    print(f"  prefilter, warm (separable)     {t_prefilter * 1e3:9.2f} ms   ratio {t_prefilter / t_sum:6.2f}x  (target <= 3x)")
    print(f"  dense (H·W, 9) table matmul     {t_dense * 1e3:9.2f} ms   ratio {t_dense / t_sum:6.2f}x")
    print(f"  brute force, 64×32 map (eq 1)   {t_brute * 1e3:9.2f} ms   prefilter is {t_brute / t_prefilter:8.0f}x faster  (target >= 1000x)")
    return {
        "sum_s": t_sum,
        "prefilter_s": t_prefilter,
        "dense_s": t_dense,
        "brute_force_s": t_brute,
        "ratio_to_sum": t_prefilter / t_sum,
        "speedup_over_brute_force": t_brute / t_prefilter,
    }


if __name__ == "__main__":
    main()
