"""What the input checks of issue 12 add to a fit: against the warm fit of the same 10⁶ pixels.

:func:`invlight.fit.fit_lighting` now looks at its inputs before solving: the dtype of the
images (integer codes refused: no pass over the data) and a 4096-normal subsample of the normals
(:func:`invlight.irradiance.check_normal_encoding`, colour-encoded normals refused). Both run on
every concrete call, so their cost is timed here against the warm fit itself, in the same run,
on the same data. No target in the issue: the ratio is reported (a few percent is the aim).
Run:

    python benchmarks/bench_inputs.py          # 10⁶ pixels
    python benchmarks/bench_inputs.py 250000
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _timing import best_time  # noqa: E402

from invlight.fit import fit_lighting  # noqa: E402
from invlight.irradiance import check_normal_encoding  # noqa: E402


def main() -> None:
    pixels = int(sys.argv[1]) if len(sys.argv) > 1 else 1_000_000
    side = int(round(pixels ** 0.5))
    rng = np.random.default_rng(0)
    normals = rng.standard_normal((side, side, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    images = rng.uniform(0.1, 1.0, (side, side, 3)).astype(np.float32)

    fit = best_time(lambda: fit_lighting(images, normals).coeffs, repeat=10)
    encoding = best_time(lambda: check_normal_encoding(normals), repeat=50)
    print(f"{side * side} pixels")
    print(f"  fit_lighting, warm (checks included): {1e3 * fit:.2f} ms")
    print(f"  check_normal_encoding (4096-normal subsample): {1e3 * encoding:.3f} ms "
          f"= {100 * encoding / fit:.2f}% of the fit")


if __name__ == "__main__":
    main()
