"""Shape buckets of model=Directional(...): photos of different sizes share one compiled solve.

The directional solve is compiled per pixel-count bucket (``FitThresholds.pixel_buckets`` sizes per
doubling), the rows past a photo's pixels padded with weight 0. Checks: two sizes in one bucket
compile the solve once (XLA compilations counted from JAX's compile log, by program name), a
size in the next bucket compiles it again; the padding is exact: a bucketed fit equals the fit
at the exact pixel count (``pixel_buckets=0``) to float32 rounding, and the fit of a photo
equals that of the same photo with a border of background pixels around it.
"""

from __future__ import annotations

import logging

import jax
import numpy as np

from invlight.fit import FitThresholds, Solver, fit_lighting
from invlight.lights import Directional

LIGHT = np.array([0.3, -0.2, 0.93]) / np.linalg.norm([0.3, -0.2, 0.93])
#: An unusual step limit: no other test compiles this configuration, so the first fit here compiles.
SOLVER = Solver(max_steps=57)
#: The directional fit's programs: on the used rows alone (a concrete joint fit), or on every row.
SOLVE_PROGRAMS = ("fit_used_rows_jit", "fit_directional_jit")


def sphere_photo(height, width, seed=0):
    """A lit sphere filling an (height, width) view: Lambertian, one light, an ambient, noise."""
    y, x = np.meshgrid(-((np.arange(height) + 0.5) / height * 2 - 1), (np.arange(width) + 0.5) / width * 2 - 1,
                       indexing="ij")
    r2 = x * x + y * y
    normals = np.stack([x, y, np.sqrt(np.clip(1 - r2, 0, None))], -1)
    normals[r2 >= 1] = 0
    shading = np.clip(normals @ LIGHT, 0, None)[..., None] * [0.9, 0.7, 0.5] / np.pi + [0.03, 0.02, 0.04]
    noise = np.random.default_rng(seed).normal(0, 0.002, shading.shape)
    image = np.where(r2[..., None] < 1, shading + noise, 0.0)
    return image.astype(np.float32), normals.astype(np.float32)


class CompileLog(logging.Handler):
    """The names of the programs XLA compiles while installed (JAX's ``jax_log_compiles`` log)."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.names = []

    def emit(self, record):
        message = record.getMessage()
        if message.startswith("Finished XLA compilation of "):
            self.names.append(message.split(" of ", 1)[1].rsplit(" in ", 1)[0])

    def __enter__(self):
        self._saved = jax.config.jax_log_compiles
        jax.config.update("jax_log_compiles", True)
        logging.getLogger("jax").addHandler(self)
        return self

    def __exit__(self, *exc):
        logging.getLogger("jax").removeHandler(self)
        jax.config.update("jax_log_compiles", self._saved)

    def solves(self):
        return sum(any(program in name for program in SOLVE_PROGRAMS) for name in self.names)


def fit(image, normals, **thresholds):
    return fit_lighting(image, normals, model=Directional(), solver=Solver(max_steps=SOLVER.max_steps,
                                                                           thresholds=FitThresholds(**thresholds)))


def test_two_sizes_in_one_bucket_compile_the_solve_once():
    # 21 × 20 = 420 and 22 × 20 = 440 pixels: both in the bucket of 448 rows (7 · 2⁶, 4 per
    # doubling), and their used pixels (the sphere: 328 and 344) in the bucket of 384, the rows a
    # concrete fit solves on; 24 × 24 = 576 (448 used) is in other buckets.
    first, second, third = sphere_photo(21, 20), sphere_photo(22, 20, seed=1), sphere_photo(24, 24, seed=2)
    with CompileLog() as log:
        a = fit(*first)
        compiled_first = log.solves()
        b = fit(*second)
        compiled_second = log.solves() - compiled_first
        c = fit(*third)
        compiled_third = log.solves() - compiled_first - compiled_second
    assert compiled_first == 1, log.names
    assert compiled_second == 0, log.names  # the second size loaded the first's program
    assert compiled_third == 1, log.names  # a size in another bucket is another program
    for result in (a, b, c):
        assert bool(result.success)
        assert np.degrees(np.arccos(np.clip(np.asarray(result.params["directions"])[0] @ LIGHT, -1, 1))) < 0.5


def test_padding_is_exact():
    """The bucketed fit (420 rows padded to 448) against the fit at the exact pixel count and
    against the same photo in a frame one row of background taller (440 rows, the same bucket):
    equal to float32 rounding."""
    image, normals = sphere_photo(21, 20, seed=3)
    bucketed = fit(image, normals)
    exact = fit(image, normals, pixel_buckets=0)
    framed = fit(np.pad(image, ((1, 0), (0, 0), (0, 0))), np.pad(normals, ((1, 0), (0, 0), (0, 0))))
    for other in (exact, framed):
        for name in ("directions", "intensities", "ambient"):
            np.testing.assert_allclose(np.asarray(bucketed.params[name]), np.asarray(other.params[name]),
                                       rtol=2e-4, atol=1e-5, err_msg=name)
        np.testing.assert_allclose(np.asarray(bucketed.param_errors["directions"]),
                                   np.asarray(other.param_errors["directions"]), rtol=1e-3)
        np.testing.assert_allclose(np.asarray(bucketed.rms), np.asarray(other.rms), rtol=1e-4)
        assert int(bucketed.pixels_used) == int(other.pixels_used)
