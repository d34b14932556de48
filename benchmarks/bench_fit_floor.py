"""The in-memory fit against the read floor (issue 14), measured side by side in one run.

1. One joint fit of 10⁶ pixels (1000 × 1000, RGB float32, one normal map), warm (compiled
   once, then timed), against the read floor: numpy's ``sum`` of the images and of the normals,
   once each (the least any fit must do: read every input byte). Target ≤ 5× the floor.
2. 100 per-image fits of 100 × 100 in one call (``per_image=True``, (100, 100, 100, 3) images
   and normals), against the same kind of floor for those arrays. Reported.

The floor, the fit and the parts below are timed in rounds, one of each per round in turn
(``--repeat`` rounds, 20), so that they are measured side by side; the ratio is best against
best, and the median of the rounds' own ratios is printed beside it (before 2026-12-24 23:20
each was timed in a block of its own, one after the other). Each is split into where the time
goes: the whole ``fit_lighting`` call, its compiled program alone (``fit_jit_fast``, or
``fit_jit`` for the design-matrix solver (:func:`invlight.fit.fit_program`), on device arrays already
converted: the XLA-CPU part), and ``fit_lighting`` on 64-byte aligned copies of the same arrays
(``jax.device_put`` aliases those; numpy's own large arrays start 16 bytes into a page and are
copied on the way in, 12 MB per input here). Best of the rounds, and the median.

Run: ``python benchmarks/bench_fit_floor.py`` (``--repeat 5`` on a busy machine). The CPU time
of the process is printed too: on a machine loaded by other work it is the steadier figure.

On an AMD EPYC with AVX-512 (2026-12-24, 23:15–23:20, idle 2 cores, 20 interleaved rounds,
four runs): joint fit 4.6–6.4 ms = **3.1–4.4×** the 1.45–1.53 ms floor (the median of the
rounds' ratios 4.2–4.5×; target ≤ 5× ✓), its compiled program 3.1–4.0 ms = 2.1–2.7×, on
64-byte aligned copies 2.7–3.8×: the rest is mostly ``device_put``'s copy of numpy's unaligned
arrays. 100 per-image fits 43.6–56.4 ms = 30–39× (reported). Timed in blocks instead (the
method before, 22:20–22:58, nine runs): 3.6–6.1× (median 5.0×, six runs ≤ 5×). The fit took
about what it takes interleaved (3.7–7.7 ms); the difference is mostly the floor, which then
read 1.0–1.5 ms: 20 reads in a row can find part of its 24 MB still in this CPU's 32 MB L3
cache (a separate check: best 1.31–1.40 ms in a row, 1.45 ms each after reading 64 MB
elsewhere), while interleaved with the fit and its aligned copies they come from memory, as
a read "once" does. Tried, not kept: numpy copying unaligned inputs into aligned buffers
that ``device_put`` then aliases (0.4 ms against 0.7–1.5 ms for ``device_put``'s own copy of
12 MB alone, but inside the fit, alternated in one process, median 8.7 against 7.3 ms); a
jitted concatenation of the unaligned first pixels and the aligned rest, which ``device_put``
aliases (identical results, but 4.7 against 4.2 ms: XLA copies the concatenation);
``sum_block`` 256–16384 and ``sandwich_pixels`` 4096–65536 moved the fit by less than the
run-to-run noise.

Earlier on an AMD EPYC with AVX2 but no AVX-512 (2026-12-24, 15:18, idle 2
cores, best of 3, two runs): joint fit 24.4–28.2 ms wall = **12.2–18.1×** the 1.6–2.0 ms floor
(its compiled program 19.2–20.6 ms, 37–39 ms CPU on both cores; Python side 5.2–7.6 ms); 100
per-image fits 113 ms = 81× (reported). Target ≤ 5× ✗ there: that machine reads memory 2–3×
faster than the Xeon below (the floor) and runs the summed pass ~2.5× slower (its 56 float64
sums per pixel in 256-bit vectors, not 512).

Last run on the Xeon, 2026-12-17, 2 cores at load ~5 from other work, best of 3, after SUMMED_PIXELS
became 4096 (the 100 per-image fits are now summed): joint fit 39.5 ms wall = 7.9× the 5.0 ms
floor (CPU 26.8 ms = 5.4×; unchanged code, the load); 100 per-image fits 294 ms wall = 56×
(CPU 219 ms = 51×, compiled program 197 ms CPU), against 364 ms = 107× idle and 596–721 ms
CPU loaded before. Their compiled program makes two fused passes over the 10⁶ pixels and
writes nothing per pixel; the second is the sandwich's scores over all pixels of each image
(10⁴ pixels, below SANDWICH_PIXELS: no subsample), with the direct residual pass of
``lax.cond`` fused into it under vmap. Why a pass costs several times the joint one was
not found.
Before, idle 2 cores, best of 7 (wall): joint fit 15.1–15.4 ms = 4.6–4.7× the
3.3 ms floor, its compiled program 8.2–9.3 ms = 2.5–2.8×, on aligned arrays 3.0–3.5×; 100
per-image fits 364 ms = 107×. Earlier runs (2 cores at load 10–12 from other work, so wall times are inflated 2–3×; CPU times,
best of 5, two runs each, side by side with the code before, this branch's base ca27e74):
joint fit 25.9–26.0 ms CPU = 5.3–5.6× the 4.6–4.8 ms floor, its compiled program 15.2–18.6 ms
= 3.1–4.0×, on aligned arrays 18.0–22.8 ms = 3.7–4.9×; before: 96.9–100.8 ms = 18.7–26.7×
(program 74.7–99.8 ms). The summed solver now makes one fused pass over the pixels that selects
them too (valid normals, mask, saturation inside the pass; inputs cut into blocks before the
per-pixel products, which XLA:CPU otherwise writes out; no chunk loop), the sandwich's scores
are 25 moment sums per channel over the subsample (its (S, 9) products had cost more than the
pass), and it is compiled with 512-bit vectors (AVX-512). What is left beyond the program is
the copy of numpy inputs. 100 per-image fits (the design-matrix solver, unchanged):
596–721 ms CPU = 141–174× the floor, before 608–627 ms; the summed solver there
(``summed_pixels=0``) measured 602 ms against 660 ms: not worth switching.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def timed_rounds(functions, repeat):
    """Each of ``functions`` (name → callable) run once per round, in turn, for ``repeat`` rounds:
    name → (wall times, CPU times of the process) over the rounds. Interleaved, so that the
    floor and the fit are timed side by side (on a machine whose speed drifts, a block of
    floor runs and then a block of fit runs compare the drift as much as the fit). CPU time is
    all the process's threads: on a machine loaded by other work it is the steadier figure."""
    times = {name: ([], []) for name in functions}
    for _ in range(repeat):
        for name, function in functions.items():
            start, start_cpu = time.perf_counter(), time.process_time()
            out = function()
            if hasattr(out, "coeffs"):
                out.coeffs.block_until_ready()
            times[name][0].append(time.perf_counter() - start)
            times[name][1].append(time.process_time() - start_cpu)
    return {name: (np.array(wall), np.array(cpu)) for name, (wall, cpu) in times.items()}


def problem(count, height, width, seed=0):
    import invlight as il

    rng = np.random.default_rng(seed)
    normals = rng.normal(size=(count, height, width, 3)).astype(np.float32)
    normals /= np.linalg.norm(normals, axis=-1, keepdims=True)
    truth = rng.normal(scale=0.3, size=(9, 3)).astype(np.float32)
    truth[0] += 3.0
    images = np.asarray(il.shade(truth, normals)) + rng.normal(scale=0.01, size=normals.shape).astype(np.float32)
    return images.astype(np.float32), normals, truth


def aligned_copy(array, alignment=64):
    """``array`` copied into memory aligned to ``alignment`` bytes: what ``jax.device_put`` on the
    CPU aliases instead of copying (numpy's own large arrays start 16 bytes into a page)."""
    raw = np.empty(array.nbytes + alignment, np.uint8)
    start = (-raw.ctypes.data) % alignment
    out = raw[start : start + array.nbytes].view(array.dtype).reshape(array.shape)
    out[...] = array
    return out


def measure(title, images, normals, repeat, **options):
    import jax

    from invlight.fit import fit_lighting, fit_program

    fit_lighting(images, normals, **options)  # compile
    # The compiled program alone, as fit_lighting calls it (same static configuration):
    # invlight.fit.fit_program gives it and its prepared arguments.
    original, arguments = fit_program(images, normals, **options)
    keywords = {}
    arguments = tuple(jax.device_put(a) if isinstance(a, (np.ndarray, jax.Array)) else a for a in arguments)
    # The same call on 64-byte aligned copies of the arrays: no copy on the way in.
    aligned_images, aligned_normals = aligned_copy(images), aligned_copy(normals)
    functions = {
        "floor": lambda: (images.sum(), normals.sum()),
        "fit": lambda: fit_lighting(images, normals, **options),
        "program": lambda: jax.block_until_ready(original(*arguments, **keywords)),
        "aligned": lambda: fit_lighting(aligned_images, aligned_normals, **options),
    }
    for function in functions.values():
        function()
    rounds = timed_rounds(functions, repeat)
    best = {name: wall.min() for name, (wall, _) in rounds.items()}
    median = {name: float(np.median(wall)) for name, (wall, _) in rounds.items()}
    cpu = {name: processor.min() for name, (_, processor) in rounds.items()}
    floor, whole, program, aligned = (best[name] for name in ("floor", "fit", "program", "aligned"))
    median_ratio = float(np.median(rounds["fit"][0] / rounds["floor"][0]))
    print(f"{title}")
    print(f"  read floor (numpy sum of images and normals, once): {floor * 1e3:.2f} ms (median {median['floor'] * 1e3:.2f})")
    print(f"  fit_lighting: {whole * 1e3:.2f} ms (median {median['fit'] * 1e3:.2f}) = {whole / floor:.1f} × the floor "
          f"(best against best; the median of the {repeat} rounds' ratios {median_ratio:.1f} ×)")
    print(f"    of which the compiled program: {program * 1e3:.2f} ms = {program / floor:.1f} × the floor; "
          f"Python side (checks, conversions, dispatch): {(whole - program) * 1e3:.2f} ms")
    print(f"  fit_lighting on 64-byte aligned arrays (device_put aliases them, no input copy): {aligned * 1e3:.2f} ms = "
          f"{aligned / floor:.1f} × the floor")
    print(f"  CPU time (process, best): floor {cpu['floor'] * 1e3:.2f} ms, fit_lighting {cpu['fit'] * 1e3:.2f} ms = "
          f"{cpu['fit'] / cpu['floor']:.1f} ×, compiled program {cpu['program'] * 1e3:.2f} ms = "
          f"{cpu['program'] / cpu['floor']:.1f} ×, aligned {cpu['aligned'] * 1e3:.2f} ms = {cpu['aligned'] / cpu['floor']:.1f} ×")
    return {"floor": floor, "fit": whole, "program": program, "ratio": whole / floor,
            "median_ratio": median_ratio}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=20)
    arguments = parser.parse_args()
    images, normals, _ = problem(1, 1000, 1000)
    measure("joint fit of 10⁶ pixels (1000 × 1000 RGB float32), target ≤ 5× the floor", images[0], normals[0],
            arguments.repeat)
    images, normals, _ = problem(100, 100, 100, seed=1)
    measure("100 per-image fits of 100 × 100 in one call (reported)", images, normals, arguments.repeat,
            per_image=True)


if __name__ == "__main__":
    main()
