"""Speed of ``invlight.batch.fit_batch`` on 2 workers against a plain loop in one process.

200 per-image fits of 256 × 256 EXR views of a sphere (normals shared, one ``.npy``), from files:
each item reads its image and the normal map, fits, and writes its coefficient file
(the loop: :func:`invlight.batch.fit_item`, item by item, as a user's own loop would). What
differs is the batch's own: the items of one Dask task read the normal map they share once
(:func:`invlight.batch.task_normal_map`, ~1 ms of a ~10 ms item here), and its fits
that share the map, the image size and options go through one ``fit_lighting(...,
per_image=True)`` call 8 at a time (:func:`invlight.batch.run_items`; the loop fits one image a
call). Both sides are timed warm (the loop after one item has compiled the fit; the cluster
after each worker has run a one-item task, which compiles the stacked program), so the ratio
is the batch's speed-up, not start-up or compilation: the compilations during the timed
batches are counted and printed (0 when warm); the cold batch (cluster start, imports and
compilation in the workers included) is reported beside it. Target: ≥ 1.7× the loop on 2 cores.

The loop is what a user's own loop gets: one process whose XLA may use every core for a fit's
operations (its intra-op pool). The workers are pinned to one core each (``dask_client``'s
default; ``--unpinned`` leaves them free, for comparison): two workers each running XLA's pool
on both cores oversubscribe them.

Each of ``--repeats`` (9; 5 before 2026-12-25, too few for pairs that range 1.4–2.8×) pairs
runs the loop, then the batch on a cluster of its own (started
after the loop, closed before the next pair: no idle cluster shares the loop's cores), each
into a fresh folder, with the page cache's dirty pages written back before each side
(``os.sync``); the median of the pairs' ratios is reported, with every pair's. Before
2026-12-24 22:30 all the loops ran first, then all the batches on one cluster, and their
medians were compared: on a machine whose speed drifts that compared minutes apart.

On this session's machine (2026-12-25, 00:45–01:35, an AMD EPYC with AVX-512, idle 2 cores;
the loop 1.24–2.50 s for the same items), with the stacked fits: five runs, medians of 9 pairs,
**2.24×, 2.09×, 2.04×, 2.05×, 2.14×** ✓ (pairs 1.40–2.82×; CPU per item loop 10.5–12.6 ms, workers
8.5–9.9 + calling process 0.5–0.7 ms; 8 items per task, 96–104 items per worker but once
80 / 120); the cold start per worker 4.2–5.0 s (3.2–3.6 before: the stacked program compiles
longer). The same morning without them (medians of 5 pairs, then 9): 1.65× before the batch
slept until a task finished (a fixed 50 ms poll before: a 200-item batch returned 18–167 ms
after its last item, now 12–33, mostly the summary's write), then 1.87×, 1.82×, 1.64×, 1.81×,
1.82× (5 pairs) and 1.73× (9). A prototype with 20-item tasks, both sides warmed the same way,
medians of 5 pairs: 1.62× unstacked against 2.35× stacked (workers 11.6 against 6.8 ms CPU
per item).

The session before (2026-12-24, 22:35–22:45, the same kind of machine, idle 2 cores;
its speed varies: the same loop took 1.8–2.6 s, single batches 0.97–2.24 s), with the shared
normal map read once per task, medians of 5 pairs: **1.76×, 1.83×, 1.69×, 1.74×** (pairs
1.37–2.16×; CPU per item loop 9.9–11.7 ms, workers 8.8–11.8 + calling process 0.4–1.1 ms),
and at 23:35–23:38, the machine noisier (pairs 1.12–2.05×), **1.67×, 1.60×**; with every task
exactly 12 or 25 items (``--items-per-task``, no smaller tasks at the end), alternated,
23:26–23:34: 1.65×, 1.65×, 1.56× (12) and 1.56×, 1.62×, 1.58× (25): no gain from larger tasks;
before that change, the same hour: 1.58× (medians of 3 pairs), and with the older method
(above) 1.43× and 1.90×. Around the target here (3 of 6 runs at or above it), not over it by
a margin: with the loop on ~1.1 cores (XLA's Eigen threads) and a worker's item costing what
the loop's does, 2 cores give at most ~1.8×. Seen in one instrumented run: a batch started right after the
dataset was written took 2.1 s, its items 1.8 s of wall time each worker for 1.0 s of CPU
(writeback), hence the ``os.sync``.

Earlier on an AMD EPYC with AVX2 and no AVX-512 (2026-12-24, 15:15–15:16, idle 2 cores; the
same code with the lost-worker restarts): three runs, each the medians of 3 of each side:
**1.42×, 1.48×, 1.42×** (67.3–78.0 against 95.2–110.4 items/s), CPU per item loop
15.9–18.5 ms, workers 16.9–19.7 + calling process 0.6–0.7 ms. Target ≥ 1.7× ✗ there. Why, per
thread (/proc, 200 items, 2 runs): the loop's main thread 10.8–11.9 ms per item and XLA's
Eigen threads 3.3–3.6 ms beside it, so the plain loop already ran on 1.24 cores (its 256 × 256
fit alone: 6.0–6.5 ms wall, 8.4–9.6 ms CPU; 8.6–8.9 ms on one core without Eigen threads).
Two pinned workers then give at most 2 / 1.24 × (loop CPU / worker CPU) ≈ 1.5–1.6×: the
target needs a worker's item to cost less CPU than the loop's. On the Xeon of 2026-12-17
(below) the loop ran on ~1.0 core.

Last figures on the Xeon (2026-12-17, 12:33–12:37, idle 2 cores (load average 1.6–1.8 from the benchmark
itself), 200 items, 12 items per task, records gathered together while the workers are busy):
three runs of the benchmark, each the medians of 3 of each side: **1.73×, 1.77×, 1.88×**
(61.9 / 35.8, 57.9 / 32.8, 62.1 / 33.1 items/s; the loop 4.99–6.34 s, the batch 3.03–4.53 s),
CPU per item loop 29.3–29.8 ms, workers 28.5–29.5 ms + calling process 1.6–1.7 ms, items per
worker 94 / 106, 87 / 113, 98 / 102. Target ≥ 1.7× ✓.

Before (2026-12-17, 08:09–08:25, idle 2 cores, 200 items): before the workers' profiler
was really off (its environment variable had no effect: the nannies hand this process's Dask
configuration to the workers) 1.52×, loop 28 ms and workers 32 ms CPU per item, items per
worker 88 / 112; with it off, memory checks at 0.5 s and smaller tasks at the end
(:func:`invlight.batch.task_sizes`): medians of 3, 36.9 against 58.1 items/s = **1.57×**
(loop 5.16–5.59 s, batch 3.37–3.58 s), CPU per item loop 28 ms, workers 31 ms, items per
worker 98 / 102; single runs 1.77× and 1.55× the same quarter hour. An idle worker now costs
12 ms of CPU per second, 52 before. Where the rest goes: the calling process (scheduler,
nannies, client) 2.3 ms of CPU per item, the workers ~2 ms per item more than the same loop
run inside a worker process; at 28 ms of serial work per item the 2 cores then give at most
about 1.75×.

Where the CPU goes, per process and per thread (2026-12-17, 11:20–11:56, psutil; 2 cores
loaded by other jobs, load 4–7, so wall times and single runs mean little): a worker's task
thread does a loop's work at the loop's cost (the same loop run as one task in each worker:
its task thread and XLA's execution thread, ~3–4 ms per item, cost what a batch's do, within
the load's noise). Beyond that are the event loops, the calling process's (scheduler,
nannies, client) and the workers' main threads: ~15–20 ms of CPU per Dask task together, and
~13 ms per second (calling process) and ~6 (each worker) when idle. 50-ms tasks that do
nothing (60, medians of 3): 9.8 ms (calling) + 7.2 ms (worker) per task with each gathered
alone, 5.5 + 5.2 gathered every 0.2 s; Dask's work stealing off, or the client fetching from
the workers directly (``direct_to_workers``): no measurable change, so both stay at Dask's
defaults. In the workers, JAX's CPU async dispatch off (``jax_cpu_enable_async_dispatch``,
set in each worker before its first computation; its environment variable was not read):
XLA's work moves from its thread into the task thread, the sum unchanged (120 items, 3 runs
against 1, load 5); ``intra_op_parallelism_threads`` is no XLA flag (with ``--`` XLA stops
on it as unknown, without, it is ignored). Changed: the records of finished tasks are gathered together, 0.25 s after the last
gather, while tasks are queued (``invlight.batch.BatchTimings.gather_seconds``; the first and the
last at once), and tasks run up to 16 items (12 for 200 items: 24 tasks instead of 31). 200 items,
the schedule before and after alternated on one cluster, medians of 4, CPU per item:
at load 7 (11:55) event loops 4.05 → 3.10 ms (calling process 2.20 → 1.65), all processes
30.0 → 28.8 ms; at load 6.5 (12:07, with the first records at once) event loops 5.55 →
4.20 ms, calling process 3.10 → 2.30, workers 32.8 → 31.1, all processes 35.9 → 33.2 ms
(the task threads' own cost moves by 20–27 ms per item with the load, so compare within a
run). The loop run inside a pinned worker costs what it costs in this process (120 items,
load 5, 3 runs each: task thread and XLA's thread 28.8–29.9 ms against 29.8–30.3 here, whose
XLA also runs ~1.5–2 ms per item of Eigen work on the second core); in unpinned workers
~2–5 ms more (their XLA Eigen threads). An estimate, not a measurement: this morning's idle
28 ms (loop), 31–32 (workers) and 2.3 (calling process) less the savings above would be
about 30–31 + 1.7, at or just under the 33 ms budget; the idle run is still to do. This
benchmark at 12:29 (load 4.4, 200 items, medians of 3): CPU per item loop 27.4 ms, workers
25.4 + calling process 1.5 ms (26.9 in all, under the loop's: its XLA's second thread costs
more than it saves at that load); 46.1 against 36.9 items/s, 1.25× (a wall ratio at load 4
says little); 12 items per task, 98 / 102 items per worker.

Earlier (2026-12-17, 64 items, 4 per task, 2 cores at load 5–6 from other work: the wall
ratio means little there), after the summed solver took over 256² fits (SUMMED_PIXELS 4096, its
sandwich over all pixels fixed): 35.0 / 24.3 items/s in the loop, 17.0 / 18.7 on the workers
(0.49× / 0.77×, two runs); CPU per item loop 28–29 ms, workers 40–41 ms. The same loop run
inside a worker process (``client.run``, no Dask tasks) cost 31.6 ms CPU per item against
25.8 ms in the calling process: about 6 ms per item is the worker process (its threads,
one pinned core), the rest of the gap Dask's tasks. Where the loop's time goes (cProfile,
per item): reading the inputs 21 ms (the EXR decode 10 ms, the shared normal map read and
checked again per item 4 ms), ``fit_lighting`` 17 ms (of which device_put 4 ms), writing
the coefficient file 6 ms (json 4 ms), the statistics 2.5 ms: the fit is no longer most of
it, and all of it is serial Python and numpy, so the loop no longer gets the second core.
Before (idle 2 cores, 8 items per task): 29.3 against 25.6 items/s = 1.14×,
CPU per item 62 ms in the workers, 56 ms in the loop; the code before that day's merges, same
hour: 26.8 against 19.7 items/s = 1.36× (both sides faster, the loop more: its serial input
checks got cheaper). Earlier: idle 2 cores, 8 per task, 1.40×; one item per task: 0.97×
(CPU per item 89 ms in the workers, 72 ms in the loop). Grouped (8 per task), load average 22 on 2 cores: 4.9 against 6.0 items/s, 0.83×,
CPU per item 80 ms against 67 ms (pinned workers share their one core with the other jobs while
the loop's process may run on either: a loaded machine says little about this ratio).

Items are grouped per Dask task (:func:`invlight.batch.items_per_task`: 12 for 200 items on 2
workers, 8 before 2026-12-17 11:50); ``--items-per-task 1`` gives every item its own task, for
comparison.

Run: ``python benchmarks/bench_batch.py [ITEMS] [--quick] [--unpinned] [--items-per-task N]``
(from the repository; default 200 items; ``--quick``: 20, a check that it runs end to end in
about a minute).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

SIZE = 256


def make_dataset(folder: Path, count: int) -> list[dict]:
    """``count`` noisy 256 × 256 EXR renders under random 9-term light and their manifest rows."""
    from invlight.io import write_image
    from invlight.irradiance import quadratic_form_entries, stack_matrix

    rows, columns = np.mgrid[0:SIZE, 0:SIZE]
    u, v = 2 * (columns + 0.5) / SIZE - 1, 1 - 2 * (rows + 0.5) / SIZE
    r2 = u * u + v * v
    normals = np.stack([u, v, np.sqrt(np.clip(1 - r2, 0, None))], axis=-1).astype(np.float32)
    normals[r2 >= 1] = 0
    np.save(folder / "normals.npy", normals)
    homogeneous = np.concatenate([normals, np.ones((SIZE, SIZE, 1), np.float32)], axis=-1)
    rng = np.random.default_rng(0)
    manifest = []
    for i in range(count):
        coeffs = np.zeros((9, 3))
        coeffs[0] = 2 + rng.random(3)
        coeffs[1:] = 0.3 * rng.normal(size=(8, 3))
        matrices = stack_matrix(np, quadratic_form_entries(coeffs))
        image = np.einsum("...i,cij,...j->...c", homogeneous, matrices, homogeneous) / np.pi
        image = image + rng.normal(scale=0.01, size=image.shape)
        image[r2 >= 1] = 0
        write_image(folder / f"view_{i:03d}.exr", image.astype(np.float32))
        manifest.append({"id": f"v{i:03d}", "images": str(folder / f"view_{i:03d}.exr"),
                         "normals": str(folder / "normals.npy")})
    return manifest


def main(count: int = 200, *, pin_cores: bool = True, items_per_task=None, repeats: int = 9) -> None:
    from invlight import batch
    from invlight.batch import STACK_SIZE

    folder = Path(tempfile.mkdtemp(prefix="bench_batch_"))
    try:
        rows = make_dataset(folder, count)
        items = batch.manifest_items(rows)

        batch.fit_item(batch.manifest_items([dict(rows[0], id="warm")])[0], str(folder))  # compile
        # Each repeat is a pair, the loop then the batch, back to back: on a machine whose speed
        # drifts (this one's loop ranged 1.4-2.8 s within minutes), sides timed minutes
        # apart compare the drift as much as the batch. Each batch has a cluster of its own,
        # started after the loop and closed before the next one, so no idle cluster shares the
        # loop's cores.
        # The dataset's ~100 MB of dirty pages are written back first, and each side's output
        # before the other side starts: writeback running under a timed side stalled its items
        # (a first batch of 2.1 s whose items spent 1.8 s each worker for 1.0 s of CPU).
        pairs = []  # (loop wall, loop CPU, batch wall, workers' CPU, calling process's CPU)
        compilations = 0
        for repeat in range(repeats):
            loop_dir = folder / f"loop{repeat}"
            loop_dir.mkdir()
            os.sync()
            start, cpu = time.perf_counter(), time.process_time()
            records = [batch.fit_item(item, str(loop_dir)) for item in items]
            loop = (time.perf_counter() - start, time.process_time() - cpu)
            assert all(r["status"] == "ok" for r in records), [r["error"] for r in records if r["error"]]

            start = time.perf_counter()
            with batch.dask_client(workers=2, pin_cores=pin_cores) as client:
                started = time.perf_counter() - start
                warm = [dict(rows[i], id=f"warm{i}") for i in range(2)]
                batch.fit_batch(warm, folder / f"warm{repeat}", client=client, items_per_task=1)  # one per worker: compile
                cold = time.perf_counter() - start
                os.sync()
                cpu = client.run(time.process_time)  # each worker process's CPU seconds, all threads
                own = time.process_time()  # this process: the scheduler, the nannies, the client
                timed = time.perf_counter()
                result = batch.fit_batch(items, folder / f"batch{repeat}", client=client,
                                         items_per_task=items_per_task)
                parallel = time.perf_counter() - timed
                pairs.append(loop + (parallel, sum(client.run(time.process_time).values()) - sum(cpu.values()),
                                     time.process_time() - own))
                assert result.count("ok") == count, result.failed[:3]
                compilations += sum(record["compilations"] or 0 for record in result.records)
                affinity = sorted(map(tuple, client.run(lambda: sorted(os.sched_getaffinity(0))).values())) \
                    if hasattr(os, "sched_getaffinity") else "n/a"
            if repeat == 0:
                first_start, first_cold = started, cold
        loop, loop_cpu, parallel, worker_cpu, calling_cpu = sorted(pairs, key=lambda p: p[0] / p[2])[len(pairs) // 2]
        ratio = loop / parallel
        per_worker = {}
        for record in result.records:
            per_worker[record["worker"]] = per_worker.get(record["worker"], 0) + 1
        print(f"{count} per-image fits of {SIZE}x{SIZE} from EXR files, {time.strftime('%H:%M UTC', time.gmtime())}")
        print(f"  {repeats} pairs (a loop, then a batch on a fresh cluster), the median pair's figures; all pairs: "
              + ", ".join(f"{lw:.2f} / {bw:.2f} s = {lw / bw:.2f}x" for lw, _, bw, *_ in pairs))
        print(f"  plain loop, one process (warm):  {loop:7.2f} s  {count / loop:6.1f} items/s")
        group = items_per_task or batch.items_per_task(count, 2, STACK_SIZE)
        print(f"  fit_batch, 2 workers (warm, {'pinned to cores ' + str(affinity) if pin_cores else 'unpinned'}, "
              f"{group} item{'s' if group > 1 else ''} per task):")
        print(f"                                   {parallel:7.2f} s  {count / parallel:6.1f} items/s  "
              f"= {ratio:.2f}x the loop (median of the pairs' ratios; target >= 1.7x)")
        # On a machine shared with other jobs the wall-time ratio says more about the load than
        # about the batch; CPU seconds per item say whether a worker does the loop's work at the
        # loop's cost (then, on 2 free cores, 2 workers give ~2x).
        print(f"  CPU per item: loop {1000 * loop_cpu / count:.1f} ms, workers {1000 * worker_cpu / count:.1f} ms "
              f"+ calling process {1000 * calling_cpu / count:.1f} ms "
              f"(load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)")
        print(f"  cluster start {first_start:.1f} s, + first item per worker (imports, compile) {first_cold - first_start:.1f} s; "
              f"items per worker (last batch) {sorted(per_worker.values())}; compilations in the timed batches "
              f"{compilations} (0: warm)")
    finally:
        shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("items", nargs="?", type=int, default=200)
    parser.add_argument("--quick", action="store_true", help="20 items: check that it runs end to end")
    parser.add_argument("--unpinned", action="store_true", help="workers not pinned to one core each")
    parser.add_argument("--items-per-task", type=int, default=None,
                        help="items per Dask task (default: invlight.batch.items_per_task, 12 for 200 items)")
    parser.add_argument("--repeats", type=int, default=9, help="pairs of runs, a loop then a batch (the median ratio is reported)")
    arguments = parser.parse_args()
    main(20 if arguments.quick else arguments.items, pin_cores=not arguments.unpinned,
         items_per_task=arguments.items_per_task, repeats=1 if arguments.quick else arguments.repeats)
