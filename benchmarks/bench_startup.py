"""Start-up of the command line and its compile-once cache, in fresh processes, against baselines
timed in the same run.

1. ``invlight --help`` and every ``invlight COMMAND --help`` against ``python -c pass`` (the
   interpreter alone): median wall and CPU time of ``--repeats`` runs each. Target: ≤ 0.5 s.
2. ``invlight fit`` cold (an empty compilation cache folder, ``INVLIGHT_COMPILATION_CACHE``) and
   warm (the same command again, the folder filled by the cold run), on
   - one DiLiGenT photo, ``--model directional`` (``../shared/data/diligent/cat``, 16-bit
     linear PNG, ``--colorspace linear``; skipped when the data are absent). Targets: cold
     ≤ 8 s, warm ≤ 3 s;
   - the bundled sample, ``data_synth/sample/images data_synth/sample/normals.npy`` (the SH fit).
   Each run's wall time is split with JAX's own log (``JAX_LOG_COMPILES=1``: the seconds it
   reports for tracing, for lowering to MLIR and for XLA compilation, which on a cache hit is
   the load from the folder; nested traces may count twice) into compilation and the rest
   (interpreter, imports, reading, solving, writing), beside the import floor timed in the same
   run: ``python -c`` importing what ``invlight fit`` imports before it computes anything.

Run: ``python benchmarks/bench_startup.py [--repeats N] [--warm N] [--no-fits]``.
"""

from __future__ import annotations

import os
import re
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("INVLIGHT_SHARED_DATA") or REPOSITORY.parent / "shared" / "data")
DILIGENT = SHARED / "diligent" / "cat"

COMMANDS = ([], ["info"], ["prefilter"], ["render"], ["synth"], ["fit"], ["normals"], ["export"], ["import"],
            ["view"], ["batch"], ["batch", "fit"], ["batch", "prefilter"])

#: What `invlight fit` imports before it computes anything (JAX, the io readers, the solvers).
IMPORT_FLOOR = "import invlight.cli, invlight.io, invlight.fit; invlight.fit.fit_lighting"

_LOGGED = re.compile(r"Finished (tracing|jaxpr to MLIR module conversion|XLA compilation) .* in ([0-9.eE+-]+) sec")


def _environment(**variables) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_COMPILATION_CACHE", "JAX_PERSISTENT_CACHE"))}
    env.update(PYTHONPATH=str(REPOSITORY), **variables)
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # the installed tool runs from bytecode
    return env


def run(command: list[str], env: dict) -> dict:
    """One run of ``command``: wall and CPU seconds (user + system), its stderr."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True, env=env, cwd=REPOSITORY)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(command)} failed: {done.stderr.strip().splitlines()[-1:]}")
    cpu = after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime
    return {"wall": wall, "cpu": cpu, "stderr": done.stderr}


def medians(command: list[str], env: dict, repeats: int) -> tuple[float, float]:
    runs = [run(command, env) for _ in range(repeats)]
    return statistics.median(r["wall"] for r in runs), statistics.median(r["cpu"] for r in runs)


def compile_seconds(stderr: str) -> dict:
    """Seconds JAX logged for tracing, lowering and XLA compilation (or cache loads); cache hits."""
    totals = {"tracing": 0.0, "jaxpr to MLIR module conversion": 0.0, "XLA compilation": 0.0}
    for kind, seconds in _LOGGED.findall(stderr):
        totals[kind] += float(seconds)
    return {"trace": totals["tracing"], "lower": totals["jaxpr to MLIR module conversion"],
            "xla": totals["XLA compilation"], "hits": stderr.count("Persistent compilation cache hit")}


def startup(repeats: int) -> dict:
    env = _environment(INVLIGHT_COMPILATION_CACHE="0")
    base_wall, base_cpu = medians([sys.executable, "-c", "pass"], env, repeats)
    print(f"start-up, median of {repeats} runs (load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
    print(f"  python -c pass (baseline)            {base_wall:6.3f} s wall  {base_cpu:6.3f} s CPU")
    figures = {"baseline": (base_wall, base_cpu)}
    for words in COMMANDS:
        wall, cpu = medians([sys.executable, "-m", "invlight", *words, "--help"], env, repeats)
        name = " ".join(["invlight", *words, "--help"])
        figures[name] = (wall, cpu)
        print(f"  {name:36s} {wall:6.3f} s wall  {cpu:6.3f} s CPU  = {wall / base_wall:5.1f}× the baseline"
              f"{'' if wall <= 0.5 else '  (over 0.5 s)'}")
    return figures


def cold_and_warm(label: str, arguments: list[str], warm_runs: int) -> dict:
    """``invlight fit ARGUMENTS`` with an empty cache folder, then ``warm_runs`` times with it
    filled, and with the cache off; the import floor in between."""
    with tempfile.TemporaryDirectory(prefix="invlight-bench-startup-") as folder:
        cache = Path(folder) / "cache"
        command = [sys.executable, "-m", "invlight", "fit", *arguments, "-o", str(Path(folder) / "out.json")]
        env = _environment(INVLIGHT_COMPILATION_CACHE=str(cache), JAX_LOG_COMPILES="1")
        results = {"cold": run(command, env)}
        entries = len(list(cache.iterdir()))
        for i in range(warm_runs):
            results[f"warm {i + 1}"] = run(command, env)
        floor = run([sys.executable, "-c", IMPORT_FLOOR], _environment(INVLIGHT_COMPILATION_CACHE="0"))
    print(f"\n{label}: invlight fit {' '.join(arguments)} (load {os.getloadavg()[0]:.1f})")
    print(f"  import floor ({IMPORT_FLOOR}): {floor['wall']:.2f} s wall, {floor['cpu']:.2f} s CPU")
    print(f"  the cold run wrote {entries} compiled programs")
    figures = {"floor": floor["wall"], "entries": entries}
    for name, result in results.items():
        split = compile_seconds(result["stderr"])
        compiled = split["trace"] + split["lower"] + split["xla"]
        print(f"  {name:7s} {result['wall']:6.2f} s wall ({result['cpu']:6.2f} s CPU): compilation "
              f"{compiled:6.2f} s (trace {split['trace']:.2f}, lower {split['lower']:.2f}, XLA compile or "
              f"cache load {split['xla']:.2f}; {split['hits']} cache hits), "
              f"rest {result['wall'] - compiled:5.2f} s")
        figures[name] = dict(split, wall=result["wall"], cpu=result["cpu"])
    return figures


def main(repeats: int = 5, warm_runs: int = 2, fits: bool = True) -> dict:
    figures = {"startup": startup(repeats)}
    if not fits:
        return figures
    if (DILIGENT / "normals.npy").is_file():
        photo = sorted((DILIGENT / "images").glob("*.png"))[0]
        figures["directional"] = cold_and_warm(
            f"one DiLiGenT photo ({photo.parent.parent.name}/{photo.name}), directional", [
                str(photo), str(DILIGENT / "normals.npy"), "--model", "directional", "--colorspace", "linear"],
            warm_runs)
    else:
        print(f"\n{DILIGENT} not found: the directional fit of a DiLiGenT photo is skipped")
    sample = REPOSITORY / "data_synth" / "sample"
    figures["sample"] = cold_and_warm("the bundled sample, SH fit", [
        str(sample / "images"), str(sample / "normals.npy")], warm_runs)
    return figures


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=5, help="runs of each --help (the median is shown)")
    parser.add_argument("--warm", type=int, default=2, help="warm runs of each fit")
    parser.add_argument("--no-fits", action="store_true", help="time the --help start-up only")
    options = parser.parse_args()
    main(options.repeats, options.warm, not options.no_fits)
