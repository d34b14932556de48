"""Per-photo directional fits: invlight against a plain SciPy Levenberg–Marquardt fit, compile
time and run time apart.

On DiLiGenT photos (``../shared/data/diligent/OBJECT``, 16-bit linear PNGs, their normal maps; the
objects found there), each photo fitted on its own with ``Directional()`` (one distant light and
a constant ambient, attached shadows), timed in the same run:

- invlight: ``fit_lighting(image, normals, model=Directional())``. Its first call in the process
  is split by JAX's compile log (``jax_log_compiles``) into tracing, lowering to StableHLO and
  XLA compilation (what a persistent cache would load instead) and the rest (the run); the other
  photos of the object reuse the compiled program (one per pixel-count bucket). Warm time: best
  of ``--repeats`` calls per photo;
- SciPy: ``scipy.optimize.least_squares(method="lm")`` (MINPACK's Levenberg–Marquardt, its
  Jacobian by forward differences: the plain use) of the same model on the same used pixels,
  from invlight's first start (the dominant direction of an l ≤ 1 fit, computed in the timed
  part), parametrised by the light's spherical angles, its RGB intensity and the RGB ambient;
  best of ``--repeats``.

Wall and CPU times (this process's, every thread) are both given: on a shared machine the CPU
time is the steadier one.

Printed per object: the photos' median warm time of each and their ratio, and the largest angle
between the two fits' directions (they fit the same model: a large angle is a different minimum,
invlight's start search being the difference).

``--fresh``: issue 30's three waits, each in a fresh process on the first photo of the first
object, alternating this tree with ``--baseline TREE`` (another checkout, e.g. main's, run by
this interpreter with ``PYTHONPATH=TREE``) ``--rounds`` times: ``invlight fit PHOTO NORMALS
--model directional --colorspace linear`` cold (an empty ``INVLIGHT_COMPILATION_CACHE`` folder)
and then warm (the same folder), and the first ``fit_lighting(model=Directional())`` call of a
Python process (no cache: the library's own first call), with the machine's load beside each.
Compiled Python bytecode is used (``PYTHONDONTWRITEBYTECODE`` unset, as an installed tool runs).
Run:

    python benchmarks/bench_directional.py                 # 4 photos of each object
    python benchmarks/bench_directional.py --photos 12 --objects cat
    python benchmarks/bench_directional.py --fresh --baseline ../main --objects cat

``--agreement --baseline TREE``: the fits of this tree against those of TREE (each in its own
process): photos 0 and 5 of each object, least squares, and on the first object also Huber and
a linear ambient; the largest relative difference of the SH coefficients, intensities, ambient
and direction components (relative to the largest magnitude of each), and the largest
difference of the intensities and ambient in units of their standard errors.
"""

from __future__ import annotations

import argparse
import logging
import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPOSITORY = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("INVLIGHT_SHARED_DATA") or REPOSITORY.parent / "shared" / "data")
DILIGENT = SHARED / "diligent"

_LOGGED = re.compile(r"Finished (tracing|jaxpr to MLIR module conversion|XLA compilation) .* in ([0-9.eE+-]+) sec")


class CompileLog(logging.Handler):
    """Seconds JAX logs for tracing, lowering and XLA compilation while installed."""

    def __init__(self):
        super().__init__(logging.DEBUG)
        self.seconds = {"tracing": 0.0, "jaxpr to MLIR module conversion": 0.0, "XLA compilation": 0.0}

    def emit(self, record):
        for kind, seconds in _LOGGED.findall(record.getMessage()):
            self.seconds[kind] += float(seconds)


def read_photo(path: Path, normals_path: Path):
    from invlight.io import read_fit_inputs

    return read_fit_inputs([path], normals_path, colorspace="linear")


def invlight_fit(inputs):
    from invlight.fit import fit_lighting
    from invlight.lights import Directional

    return fit_lighting(inputs.images, inputs.normals, model=Directional(), mask=inputs.mask,
                        saturated=inputs.saturated)


def scipy_problem(inputs):
    """The used pixels' values (M, 3), unit normals (M, 3) and constant-ambient column (M,), in numpy."""
    from invlight.fit import used_pixels
    from invlight.lights import ambient_columns

    normals = np.asarray(inputs.normals, np.float64)
    used = np.asarray(used_pixels(normals, mask=inputs.mask, saturated=inputs.saturated, count=1))[0]
    values = np.asarray(inputs.images, np.float64)[0][used]
    unit = normals[used] / np.linalg.norm(normals[used], axis=-1, keepdims=True)
    column = np.asarray(ambient_columns(unit, "constant"))[:, 0]
    return values, unit, column


def scipy_fit(values, normals, column):
    """The plain SciPy fit: (direction (3,), intensity (3,), ambient (3,))."""
    from scipy.optimize import least_squares

    # The start: the dominant direction of the l ≤ 1 fit (columns Â_l Y_lm(n) / π, l ≤ 1), as invlight's first.
    first = np.concatenate([column[:, None], normals * (2.0 * np.pi / 3.0) * np.sqrt(3.0 / (4.0 * np.pi))], axis=1)
    coefficients = np.linalg.lstsq(first / np.pi, values, rcond=None)[0]  # (4, 3): constant, x, y, z
    vector = coefficients[1:] @ np.array([0.2126, 0.7152, 0.0722])
    start = vector / np.linalg.norm(vector)
    theta, phi = np.arccos(np.clip(start[2], -1, 1)), np.arctan2(start[1], start[0])

    def direction(x):
        return np.array([np.sin(x[0]) * np.cos(x[1]), np.sin(x[0]) * np.sin(x[1]), np.cos(x[0])])

    def residuals(x):
        cosine = np.maximum(normals @ direction(x), 0.0)
        model = (cosine[:, None] * x[2:5] + column[:, None] * x[5:8]) / np.pi
        return (values - model).ravel()

    shading = np.maximum(normals @ start, 0.0)
    linear = np.linalg.lstsq(np.stack([shading, column], axis=1) / np.pi, values, rcond=None)[0]  # (2, 3)
    solution = least_squares(residuals, np.concatenate([[theta, phi], linear[0], linear[1]]), method="lm")
    return direction(solution.x), solution.x[2:5], solution.x[5:8]


def best_times(function, repeats: int) -> tuple[float, float]:
    """Best wall and best CPU seconds (this process, every thread) of ``repeats`` calls after one
    warm-up: on a shared machine the CPU time is the steadier figure."""
    import jax

    jax.block_until_ready(function())
    walls, cpus = [], []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        jax.block_until_ready(function())
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    return min(walls), min(cpus)


def angle(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1.0, 1.0))))


def bench_object(name: str, photos: int, repeats: int) -> dict:
    import jax

    folder = DILIGENT / name
    paths = sorted((folder / "images").glob("*.png"))[:photos]
    inputs = [read_photo(path, folder / "normals.npy") for path in paths]
    log = CompileLog()
    jax.config.update("jax_log_compiles", True)
    logging.getLogger("jax").addHandler(log)
    start, cpu = time.perf_counter(), time.process_time()
    jax.block_until_ready(invlight_fit(inputs[0]))
    first, first_cpu = time.perf_counter() - start, time.process_time() - cpu
    logging.getLogger("jax").removeHandler(log)
    jax.config.update("jax_log_compiles", False)
    ours, theirs, angles = [], [], []
    for photo in inputs:
        ours.append(best_times(lambda photo=photo: invlight_fit(photo), repeats))
        problem = scipy_problem(photo)
        theirs.append(best_times(lambda problem=problem: scipy_fit(*problem), repeats))
        result = invlight_fit(photo)
        angles.append(angle(np.asarray(result.params["directions"])[0], scipy_fit(*problem)[0]))
    split = log.seconds
    compiled = sum(split.values())
    shape = inputs[0].images.shape[1:3]
    print(f"\n{name}: {len(inputs)} photos of {shape[0]} × {shape[1]} (load {os.getloadavg()[0]:.1f})")
    print(f"  invlight first call {first:6.2f} s wall, {first_cpu:.2f} s CPU: compilation {compiled:.2f} s "
          f"(trace {split['tracing']:.2f}, lower "
          f"{split['jaxpr to MLIR module conversion']:.2f}, XLA {split['XLA compilation']:.2f}), run "
          f"{first - compiled:.2f} s")
    figures = {"first": first, "first CPU": first_cpu, "compile": dict(split), "angle": max(angles)}
    for index, kind in enumerate(("wall", "CPU")):
        ours_median = statistics.median(t[index] for t in ours)
        theirs_median = statistics.median(t[index] for t in theirs)
        print(f"  warm per photo, median {kind}: invlight {ours_median:.3f} s, scipy LM {theirs_median:.3f} s: "
              f"invlight = {ours_median / theirs_median:.2f}× scipy "
              f"({'faster' if ours_median < theirs_median else 'slower'})")
        figures[kind] = {"invlight": ours_median, "scipy": theirs_median}
    print(f"  largest angle between the two fits' directions: {max(angles):.4f}°")
    return figures


#: The first ``fit_lighting`` call of a fresh process (``--fresh``): its wall and CPU seconds as JSON.
FIRST_CALL = """
import json, sys, time
from invlight.io import read_fit_inputs
from invlight.fit import fit_lighting
from invlight.lights import Directional
inputs = read_fit_inputs([sys.argv[1]], sys.argv[2], colorspace="linear")
wall, cpu = time.perf_counter(), time.process_time()
result = fit_lighting(inputs.images, inputs.normals, model=Directional(), mask=inputs.mask, saturated=inputs.saturated)
result.coeffs.block_until_ready()
print(json.dumps({"wall": time.perf_counter() - wall, "cpu": time.process_time() - cpu,
                  "direction": [float(v) for v in result.params["directions"][0]]}))
"""


#: The fits that ``--agreement`` compares, written as an npz (one entry per fit and quantity).
AGREEMENT_FITS = """
import sys
import numpy as np
from invlight.io import read_fit_inputs
from invlight.fit import Huber, fit_lighting
from invlight.lights import Directional
objects, folder, out = sys.argv[1].split(","), sys.argv[2], sys.argv[3]
arrays = {}
for index, name in enumerate(objects):
    for photo in (0, 5):
        path = sorted(__import__("pathlib").Path(folder, name, "images").glob("*.png"))[photo]
        inputs = read_fit_inputs([path], f"{folder}/{name}/normals.npy", colorspace="linear")
        variants = {"least squares": {}}
        if index == 0:
            variants.update({"huber": {"loss": Huber()}, "linear ambient": {"model": Directional(1, "linear")}})
        for label, options in variants.items():
            options = {"model": Directional(), **options}
            result = fit_lighting(inputs.images, inputs.normals, mask=inputs.mask, saturated=inputs.saturated,
                                  **options)
            key = f"{name}/{path.name}/{label}"
            arrays[key + "/coeffs"] = np.asarray(result.coeffs)
            for quantity, value in result.model_parameters.items():
                arrays[f"{key}/{quantity}"] = np.asarray(value)
            for quantity in ("intensities", "ambient"):
                arrays[f"{key}/se/{quantity}"] = np.asarray(result.model_errors[quantity])
np.savez(out, **arrays)
"""


def agreement(objects, baseline: Path) -> dict:
    """This tree's fits against ``baseline``'s (``AGREEMENT_FITS``): the largest differences."""
    fits = {}
    with tempfile.TemporaryDirectory(prefix="invlight-bench-agreement-") as scratch:
        for label, tree in (("this tree", REPOSITORY), ("baseline", baseline.resolve())):
            out = Path(scratch) / f"{label.replace(' ', '_')}.npz"
            _run([sys.executable, "-c", AGREEMENT_FITS, ",".join(objects), str(DILIGENT), str(out)], _environment(tree))
            with np.load(out) as data:
                fits[label] = dict(data)
    ours, theirs = fits["this tree"], fits["baseline"]
    worst = {}

    def record(quantity, figure, fit):
        if figure > worst.get(quantity, (-1.0, ""))[0]:
            worst[quantity] = (figure, fit)

    for key, value in theirs.items():
        if "/se/" in key:
            continue
        fit, quantity = key.rsplit("/", 1)
        if value.size:
            record(quantity, float(np.max(np.abs(ours[key] - value)) / max(float(np.max(np.abs(value))), 1e-30)), fit)
            if quantity in ("intensities", "ambient"):
                se = theirs[f"{fit}/se/{quantity}"]
                shown = se > 0  # a channel held at the bound A00 = 0 has none
                if np.any(shown):
                    record(f"{quantity} / se", float(np.max(np.abs(ours[key] - value)[shown] / se[shown])), fit)
    print(f"\nagreement with {baseline} ({len({k.rsplit('/', 1)[0] for k in theirs if '/se/' not in k})} fits):")
    for quantity, (figure, fit) in sorted(worst.items()):
        kind = "standard errors" if quantity.endswith("/ se") else "relative"
        print(f"  {quantity:18s} largest difference {figure:.2e} {kind} ({fit})")
    return worst


def _environment(tree: Path, **variables) -> dict:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("JAX_COMPILATION_CACHE", "JAX_PERSISTENT_CACHE", "INVLIGHT_COMPILATION_CACHE"))}
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # an installed tool runs from bytecode
    env.update(PYTHONPATH=str(tree), **variables)
    return env


def _run(command: list[str], env: dict) -> dict:
    """Wall and CPU seconds (user + system) of a child process; its stdout."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, env=env, cwd=env["PYTHONPATH"])
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed: {done.stderr.strip().splitlines()[-3:]}")
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    return {"wall": wall, "cpu": cpu, "stdout": done.stdout, "load": os.getloadavg()[0]}


def fresh(name: str, baseline: Path | None, rounds: int) -> dict:
    """Issue 30's three waits in fresh processes, this tree and ``baseline`` alternately."""
    import json

    folder = DILIGENT / name
    photo = str(sorted((folder / "images").glob("*.png"))[0])
    normals = str(folder / "normals.npy")
    trees = {"this tree": REPOSITORY} | ({"baseline": baseline.resolve()} if baseline is not None else {})
    for tree in trees.values():  # the bytecode written once, outside the timings
        _run([sys.executable, "-c", "import invlight.cli, invlight.io, invlight.fit._api"], _environment(tree))
    figures = {label: {"cold": [], "warm": [], "first call": []} for label in trees}
    print(f"\nfresh processes: {Path(photo).parent.parent.name}/{Path(photo).name} ({os.cpu_count()} cores)")
    for round_ in range(rounds):
        for label, tree in trees.items():
            with tempfile.TemporaryDirectory(prefix="invlight-bench-directional-") as scratch:
                env = _environment(tree, INVLIGHT_COMPILATION_CACHE=str(Path(scratch) / "cache"))
                command = [sys.executable, "-m", "invlight", "fit", photo, normals, "--model", "directional",
                           "--colorspace", "linear", "-o", str(Path(scratch) / "lights.json")]
                cold, warm = _run(command, env), _run(command, env)
            first = _run([sys.executable, "-c", FIRST_CALL, photo, normals], _environment(tree))
            call = json.loads(first["stdout"].strip().splitlines()[-1])
            for kind, run in (("cold", cold), ("warm", warm)):
                figures[label][kind].append(run)
            figures[label]["first call"].append(dict(call, load=first["load"], process_cpu=first["cpu"]))
            print(f"  round {round_ + 1}, {label:9s}: CLI cold {cold['wall']:5.2f} s wall {cold['cpu']:5.2f} s CPU "
                  f"(load {cold['load']:.1f}); warm {warm['wall']:5.2f} s wall {warm['cpu']:5.2f} s CPU (load "
                  f"{warm['load']:.1f}); first fit_lighting call {call['wall']:5.2f} s wall {call['cpu']:5.2f} s CPU "
                  f"(load {first['load']:.1f}; its process {first['cpu']:.2f} s CPU)")
    for label, runs in figures.items():
        medians = {kind: (statistics.median(r["wall"] for r in runs[kind]),
                          statistics.median(r["cpu"] for r in runs[kind])) for kind in runs}
        print(f"  median, {label:9s}: " + ", ".join(f"{kind} {wall:.2f} s wall / {cpu:.2f} s CPU"
                                                     for kind, (wall, cpu) in medians.items()))
    return figures


def main(objects=("ball", "bear", "cat", "reading"), photos: int = 4, repeats: int = 3) -> dict:
    figures = {}
    for name in objects:
        if not (DILIGENT / name / "normals.npy").is_file():
            print(f"{DILIGENT / name} not found: skipped")
            continue
        figures[name] = bench_object(name, photos, repeats)
    return figures


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--photos", type=int, default=4, help="photos of each object")
    parser.add_argument("--repeats", type=int, default=3, help="timed calls per photo and fit (the best is kept)")
    parser.add_argument("--objects", default="ball,bear,cat,reading", help="comma-separated DiLiGenT objects")
    parser.add_argument("--fresh", action="store_true",
                        help="issue 30's waits in fresh processes (CLI cold and warm, the first library call)")
    parser.add_argument("--baseline", type=Path, default=None, help="with --fresh: another checkout timed alternately")
    parser.add_argument("--rounds", type=int, default=2, help="with --fresh: rounds of the alternation")
    parser.add_argument("--agreement", action="store_true", help="this tree's fits against --baseline's")
    options = parser.parse_args()
    if options.agreement:
        agreement(options.objects.split(","), options.baseline)
    elif options.fresh:
        fresh(options.objects.split(",")[0], options.baseline, options.rounds)
    else:
        main(options.objects.split(","), options.photos, options.repeats)
