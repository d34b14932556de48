"""Batches on dask.distributed (invlight.batch, `invlight batch`): manifests, bad rows, resuming,
the summary, warm workers, a worker killed mid-batch, an unreachable scheduler.

One local cluster of two single-threaded worker processes serves the whole module (starting
workers and compiling the fit in them is most of the cost); images are 16 × 16 (a capture's,
fitted from a mesh and cameras, 24 × 18).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from invlight import batch, geometry
from invlight.errors import InvlightError
from invlight.io import read_coefficients, write_coefficients, write_image
from invlight.irradiance import quadratic_form_entries, stack_matrix

from helpers import capture_views, random_lighting, render_capture, sphere_normals, write_capture_cameras

SIZE = 16


def make_views(folder: Path, count: int, size: int, *, seed: int) -> list[np.ndarray]:
    """``count`` EXR renders of a white sphere under random 9-term lighting; the lightings."""
    normals = sphere_normals(size)
    np.save(folder / f"normals{size}.npy", normals)
    rng = np.random.default_rng(seed)
    truths = []
    for i in range(count):
        coeffs = np.zeros((9, 3))
        coeffs[0] = 2 + rng.random(3)
        coeffs[1:4] = 0.3 * rng.normal(size=(3, 3))
        # E(n) = [n, 1]ᵀ M [n, 1] (RH01 eq 12) in numpy: no JAX compilation in the test process.
        matrices = stack_matrix(np, quadratic_form_entries(coeffs))  # (3, 4, 4)
        homogeneous = np.concatenate([normals, np.ones(normals.shape[:-1] + (1,))], axis=-1)
        irradiance = np.einsum("...i,cij,...j->...c", homogeneous, matrices, homogeneous)
        image = np.where(np.any(normals != 0, axis=-1, keepdims=True), irradiance / np.pi, 0).astype(np.float32)
        write_image(folder / f"view{size}_{i}.exr", image)
        truths.append(coeffs)
    return truths


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    folder = tmp_path_factory.mktemp("batch_data")
    truths = make_views(folder, 10, SIZE, seed=1)
    make_views(folder, 2, 20, seed=2)
    return folder, truths


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    """A local cluster of 2 worker processes, sharing a JAX compilation cache (so that a worker
    restarted after the kill test loads the fit instead of compiling it again): the suite's
    (tests/conftest.py, warm from earlier runs), or a fresh one when the suite runs without."""
    from dask.distributed import Client, LocalCluster

    suite = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    on = suite and os.environ.get("INVLIGHT_COMPILATION_CACHE") == suite
    cache = suite if on else tmp_path_factory.mktemp("jax_cache")
    env = {"JAX_COMPILATION_CACHE_DIR": str(cache), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
           "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0"}
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.CRITICAL, env=env)
    session = Client(cluster, set_as_default=False)
    yield session
    session.close()
    cluster.close()


def rows(folder: Path, ids, size: int = SIZE) -> list[dict]:
    return [{"id": f"{name}", "images": str(folder / f"view{size}_{i}.exr"),
             "normals": str(folder / f"normals{size}.npy")} for i, name in ids]


def assert_clean(outdir: Path, ids) -> None:
    """Exactly one readable file per id, the summary, and no temporary file."""
    names = sorted(p.name for p in outdir.iterdir())
    assert [n for n in names if n.endswith(".tmp")] == []
    assert sorted(n for n in names if n.endswith(".json")) == sorted(f"{i}.json" for i in ids)
    assert {"summary.parquet", "summary.csv"} <= set(names)


# -- manifests (no cluster) -----------------------------------------------------------------

def test_manifest_columns_are_the_fit_commands_options():
    """A row takes every `invlight fit` option (named as on the command line) but the per-run
    outputs: the vocabulary is the command's, and cannot drift from it."""
    import typer.main

    from invlight.cli import app

    command = typer.main.get_command(app).commands["fit"]
    options = {name.lstrip("-") for param in command.params if param.param_type_name == "option"
               for name in param.opts if name.startswith("--")}
    assert options == set(batch.FIT_OPTIONS) | set(batch.CAPTURE_OPTIONS) | set(batch.NOT_PER_ROW)


def test_manifest_rows_are_checked_row_by_row(tmp_path):
    text = "\n".join([
        "id,images,normals,robust,robust_scale,clip,nonnegative,frame,albedo",
        "a,x.exr,n.npy,huber,0.1,1.0,yes,rh01",      # good, relative paths
        "b,x.exr;y.exr,n.npy,l2,,,,",                # unknown loss
        "c,x.exr,n.npy,,-1,,,",                      # bad scale
        "d,x.exr,n.npy,,,,maybe,",                   # bad switch
        "e,x.exr,n.npy,,,,,up",                      # bad frame
        "../f,x.exr,n.npy,,,,,",                     # id is not a file name
        ",x.exr,,,,,,",                              # no normals; id defaults to the row number
        "h,x.exr,n.npy,,,,,,estimate",               # albedo estimate: not one fit
    ]) + "\n"
    manifest = tmp_path / "m.csv"
    manifest.write_text(text)
    items = batch.read_manifest(manifest)
    assert [item.id for item in items] == ["a", "b", "c", "d", "e", "../f", "000006", "h"]
    good = items[0]
    assert good.error is None
    assert good.images == (str(tmp_path / "x.exr"),) and good.normals == str(tmp_path / "n.npy")
    assert good.fit_arguments() == {"robust": "huber", "robust_scale": 0.1, "clip_level": 1.0,
                                    "nonnegative": True, "frame": "rh01"}
    assert "--robust huber" in good.command() and "--nonnegative" in good.command()
    assert items[1].error == "id 'b' (line 3): robust must be one of none, huber, cauchy; got 'l2'"
    assert "robust-scale must be a positive number" in items[2].error
    assert "nonnegative is a switch" in items[3].error
    assert "frame must be one of world" in items[4].error
    assert "is not a file name" in items[5].error
    assert "no normals" in items[6].error
    assert "'estimate' is not a batch option" in items[7].error


def test_manifest_capture_columns_follow_the_fit_commands_rules(tmp_path):
    """mesh + cameras instead of normals, as `invlight fit --mesh --cameras`: the same pairings
    are required, and the item's command and fingerprint say how its normals were made."""
    (tmp_path / "scan.ply").write_text("ply")  # only the path matters here
    text = "\n".join([
        "id,images,normals,mesh,cameras,flat,shadows,samples",
        "a,photos,,scan.ply,sparse/0,yes,true,64",   # good: relative paths, face normals, shadows
        "b,photos,,icosphere,cams.json,,,",          # a primitive's name, as --mesh takes
        "c,photos,n.npy,scan.ply,sparse/0,,,",       # normals and mesh
        "d,photos,,scan.ply,,,,",                    # mesh without cameras
        "e,photos,n.npy,,sparse/0,,,",               # cameras without mesh
        "f,photos,,scan.ply,sparse/0,,,8",           # samples without shadows
        "g,photos,,scan.ply,sparse/0,,true,0",       # bad samples
        "h,photos,n.npy,,,no,,",                     # flat: no is not given
    ]) + "\n"
    manifest = tmp_path / "m.csv"
    manifest.write_text(text)
    a, b, c, d, e, f, g, h = batch.read_manifest(manifest)
    assert a.error is None and a.normals is None
    assert (a.mesh, a.cameras) == (str(tmp_path / "scan.ply"), str(tmp_path / "sparse" / "0"))
    assert a.capture_arguments() == {"smooth": False, "shadow_samples": 64}
    assert a.command() == (f"invlight fit {tmp_path / 'photos'} --mesh {tmp_path / 'scan.ply'} --cameras "
                           f"{tmp_path / 'sparse' / '0'} --flat --shadows --samples 64 -o a.json")
    assert a.fingerprint()["capture"] == {"smooth": False, "shadow_samples": 64}
    assert b.error is None and b.mesh == "icosphere" and b.capture_arguments() == {"smooth": True, "shadow_samples": None}
    assert "normals given together with mesh" in c.error
    assert "mesh needs a cameras column" in d.error
    assert "cameras needs a mesh column" in e.error
    assert "samples goes with shadows" in f.error
    assert "samples must be a positive integer; got '0'" in g.error
    assert h.error is None and "mesh" not in h.fingerprint()  # rows with normals keep their fingerprint


def test_manifest_json_lines_and_whole_manifest_errors(tmp_path):
    manifest = tmp_path / "m.jsonl"
    manifest.write_text('{"id": "a", "images": ["x.exr", "y.exr"], "normals": "n.npy", "ridge": 0.01}\n'
                        "\n{not json\n"
                        '{"id": "b", "images": "x.exr", "normals": "n.npy", "per-image": true}\n')
    a, broken, b = batch.read_manifest(manifest)
    assert a.images == (str(tmp_path / "x.exr"), str(tmp_path / "y.exr")) and a.options == {"ridge": 0.01}
    assert broken.id == "000001" and "line 3 is not JSON" in broken.error
    assert b.error == "id 'b' (line 4): per-image: a batch item is one fit: give one row per image"
    twice = tmp_path / "twice.csv"
    twice.write_text("id,images,normals\nx,a.exr,n.npy\nx,b.exr,n.npy\n")
    with pytest.raises(InvlightError, match="lines 2 and 3 have the same id 'x'"):
        batch.read_manifest(twice)
    with pytest.raises(InvlightError, match="needs a header row with an images column"):
        (tmp_path / "no_header.csv").write_text("a.exr,n.npy\n")
        batch.read_manifest(tmp_path / "no_header.csv")
    with pytest.raises(InvlightError, match="no such file"):
        batch.read_manifest(tmp_path / "missing.csv")


def test_exclusive_write_never_replaces(tmp_path):
    path = tmp_path / "a.json"
    write_coefficients(path, np.zeros((9, 3)), exclusive=True)
    with pytest.raises(FileExistsError):
        write_coefficients(path, np.ones((9, 3)), exclusive=True)
    assert np.all(read_coefficients(path) == 0) and [p.name for p in tmp_path.iterdir()] == ["a.json"]


def test_an_item_run_twice_reports_its_file_and_does_not_write_it_again(tmp_path):
    """What a worker does when the first run of its item wrote the file and then died."""
    item = batch.manifest_items(rows(tmp_path, [(0, "a")]))[0]
    path = tmp_path / "a.json"
    coeffs = np.arange(27.0).reshape(9, 3)
    write_coefficients(path, coeffs, metadata={"fit": {"standard_errors": np.ones((9, 3)).tolist(), "verdict": "v"},
                                               "batch": {"id": "a", "fingerprint": item.fingerprint(), "seconds": 1.5}})
    before = path.stat()
    record = batch.fit_item(item, str(tmp_path))
    assert record["status"] == "ok" and record["coefficients"] == coeffs.tolist() and record["seconds"] == 1.5
    assert path.stat().st_ino == before.st_ino and path.stat().st_mtime_ns == before.st_mtime_ns


def test_cluster_arguments_are_checked_before_anything_starts():
    for arguments, message in (({"workers": 0}, "workers must be a positive integer; got 0"),
                               ({"workers": 2, "scheduler": "tcp://127.0.0.1:1"}, "not both"),
                               ({"scheduler": "tcp://127.0.0.1:1", "connect_timeout": -1}, "connect_timeout")):
        with pytest.raises(InvlightError, match=message):
            with batch.dask_client(**arguments):
                pass


# -- batches on the cluster -------------------------------------------------------------------

def test_batch_fits_every_good_row_and_records_the_bad_ones(client, data, tmp_path):
    folder, truths = data
    good = rows(folder, [(i, f"good{i}") for i in range(4)])
    bad = [
        {"id": "missing", "images": str(folder / "nope.exr"), "normals": str(folder / "normals16.npy")},
        {"id": "shape", "images": str(folder / "view16_0.exr"), "normals": str(folder / "normals20.npy")},
        {"id": "option", "images": str(folder / "view16_0.exr"), "normals": str(folder / "normals16.npy"),
         "robust": "l2"},
        {"id": "black", "images": str(tmp_path / "black.exr"), "normals": str(folder / "normals16.npy")},
    ]
    write_image(tmp_path / "black.exr", np.zeros((SIZE, SIZE, 3), np.float32))
    outdir = tmp_path / "out"
    seen = []
    result = batch.fit_batch(good[:2] + bad + good[2:], outdir, client=client,
                             progress=lambda done, total, record: seen.append((done, total, record["id"])))
    assert [done for done, _, _ in seen] == list(range(1, 9)) and {total for _, total, _ in seen} == {8}
    status = {r["id"]: r["status"] for r in result.records}
    assert status == {"good0": "ok", "good1": "ok", "missing": "failed", "shape": "failed",
                      "option": "failed", "black": "failed", "good2": "ok", "good3": "ok"}
    errors = {r["id"]: r["error"] for r in result.failed}
    assert errors["missing"] == f"{folder / 'nope.exr'}: no such file"
    assert "view16_0.exr: image is 16×16 pixels but the normal map" in errors["shape"]
    assert errors["option"] == "id 'option' (row 5): robust must be one of none, huber, cauchy; got 'l2'"
    assert errors["black"].startswith(f"{tmp_path / 'black.exr'}: no signal: the ")  # as invlight fit
    assert not (outdir / "black.json").exists()
    for i in range(4):
        coeffs, document = read_coefficients(outdir / f"good{i}.json", with_document=True)
        np.testing.assert_allclose(coeffs, truths[i], atol=2e-4)  # noise-free 9-term renders
        assert document["batch"]["id"] == f"good{i}" and document["fit"]["success"] is True
    assert_clean(outdir, [f"good{i}" for i in range(4)])

    # The summary: one row per item in manifest order, the records' numbers.
    import pyarrow.csv as pa_csv
    import pyarrow.parquet as pq

    table = pq.read_table(outdir / "summary.parquet")
    assert table.column("id").to_pylist() == [r["id"] for r in result.records]
    assert table.column("status").to_pylist() == [r["status"] for r in result.records]
    assert table.column("error").to_pylist() == [r["error"] for r in result.records]
    ok = [i for i, r in enumerate(result.records) if r["status"] == "ok"]
    l21 = table.column("L21_G").to_pylist()
    assert [l21[i] for i in ok] == [result.records[i]["coefficients"][7][1] for i in ok]
    assert table.column("se_L00_R").null_count == 4 and table.column("verdict").null_count == 4
    assert all(table.column("seconds").to_pylist()[i] > 0 for i in ok)
    csv = pa_csv.read_csv(outdir / "summary.csv")
    assert csv.column_names == table.column_names and csv.column("status").to_pylist() == table.column("status").to_pylist()
    np.testing.assert_allclose(csv.column("L21_G").to_pylist()[ok[0]], l21[ok[0]], rtol=1e-15)

    # A rerun resumes: the items with files are skipped (their files untouched), the failed
    # ones run again; a changed row is fitted again.
    stamps = {p.name: p.stat().st_mtime_ns for p in outdir.glob("*.json")}
    changed = good[:2] + bad + [dict(good[2], images=str(folder / "view16_9.exr")), good[3]]
    again = batch.fit_batch(changed, outdir, client=client)
    assert [r["status"] for r in again.records] == ["skipped", "skipped", "failed", "failed", "failed", "failed",
                                                    "ok", "skipped"]
    assert again.records[0]["coefficients"] == result.records[0]["coefficients"]
    for name in ("good0.json", "good1.json", "good3.json"):
        assert (outdir / name).stat().st_mtime_ns == stamps[name]
    np.testing.assert_allclose(read_coefficients(outdir / "good2.json"), truths[9], atol=2e-4)


def test_items_per_task_groups_large_batches_only():
    """Small batches run one item per task (fit batches: one stack of 8); large ones share a
    task's cost among up to 16."""
    assert [batch.items_per_task(n, 2) for n in (1, 10, 15, 16, 40, 200, 256, 10**6)] == [1, 1, 1, 1, 2, 12, 16, 16]
    assert batch.items_per_task(200, 0) == 16 and batch.items_per_task(200, 32) == 1
    # Fit batches (granule STACK_SIZE = 8): a multiple of the stack, small batches included.
    assert [batch.items_per_task(n, 2, 8) for n in (1, 40, 200, 256, 10**6)] == [8, 8, 8, 16, 16]


def test_task_sizes_shrink_at_the_end_only():
    """Full tasks first, then smaller ones (never larger than the one before) for the last
    2 × size × workers items; every item in exactly one task."""
    for items, size, workers in ((200, 8, 2), (1000, 8, 4), (40, 2, 2), (7, 1, 2), (1, 1, 1), (33, 8, 2)):
        sizes = batch.task_sizes(items, size, workers)
        assert sum(sizes) == items and all(1 <= n <= size for n in sizes)
        assert all(a >= b for a, b in zip(sizes, sizes[1:]))
        full = [n for n in sizes if n == size]
        assert items - size * len(full) <= 2 * size * workers + size
    assert batch.task_sizes(200, 8, 2) == [8] * 21 + [8, 6, 5, 4, 3, 2, 1, 1, 1, 1]
    # With a granule, every task but the last holds a multiple of it.
    for items, size, workers in ((200, 8, 2), (1000, 16, 2), (30, 8, 2), (5, 8, 2), (203, 16, 4)):
        sizes = batch.task_sizes(items, size, workers, 8)
        assert sum(sizes) == items and all(n % 8 == 0 for n in sizes[:-1]) and all(n <= size for n in sizes), sizes
    assert batch.task_sizes(1000, 16, 2, 8) == [16] * 61 + [8] * 3


def test_finished_tasks_are_gathered_together_while_the_workers_are_busy():
    """The first finished task is yielded at once; then, while more tasks are pending than the
    cluster has threads, those finished are yielded together gather_seconds after the last batch
    (one gather, a round trip through the scheduler to the workers, for all of them); with no
    more queued, at once. Every future is yielded once."""
    timings = batch.BatchTimings(gather_seconds=0.2)

    class Running:  # as_completed's calls in completed_batches: a task finishes before every poll
        def __init__(self, tasks):
            self.pending, self.polls = list(range(tasks)), 0

        def next_batch(self, block):
            self.polls += 1
            return [self.pending.pop(0)] if self.pending else []

        def is_empty(self):
            return not self.pending

        def count(self):
            return len(self.pending)

    running = Running(10)
    batches = []
    for batch_ in batch.completed_batches(running, session=object(), threads=2, timings=timings):  # not local
        batches.append((time.monotonic(), running.count(), batch_))
    assert sorted(f for _, _, b in batches for f in b) == list(range(10))
    assert batches[0][2] == [0] and running.polls >= 10
    queued = [when for when, pending, _ in batches if pending > 2]
    # The test reads the wall clock after each yield, so a pause of this thread can shorten an
    # interval by its length: 0.05 s of the 0.2 s gather allowed for that, against 0 without gathering.
    assert len(queued) >= 2 and all(b - a >= 0.15 for a, b in zip(queued, queued[1:])), batches
    assert all(len(b) == 1 for _, pending, b in batches[-2:]), batches  # the last ones, one by one


def test_a_finished_task_wakes_the_batch_at_once(client):
    """Between batches, completed_batches sleeps until one of distributed's own as_completed
    futures finishes (its thread_condition), not a fixed poll: with the poll made 20 s long, the
    tasks finishing 0.3 s and 0.6 s in are each yielded after they finished (their futures done)
    and well before the poll would have ended (a poll yields the first 19.7 s after it finished)."""
    from dask.distributed import as_completed

    def finish_after(delay):  # the time the task ended, on the machine-wide monotonic clock
        time.sleep(delay)
        return time.monotonic()

    timings = batch.BatchTimings(poll_seconds=20.0)
    futures = [client.submit(finish_after, delay, pure=False) for delay in (0.3, 0.6)]
    running = as_completed(futures, loop=client.loop)
    seen = []
    for batch_ in batch.completed_batches(running, session=object(), threads=2, timings=timings):  # not local
        seen.append((time.monotonic(), [future.done() for future in batch_], batch_))
    assert sorted(future.key for _, _, b in seen for future in b) == sorted(f.key for f in futures), seen
    for yielded, done, batch_ in seen:
        assert all(done), seen  # it did wait for the tasks
        # Half the poll: a bound no load on the machine reaches (the tasks take 0.6 s), which a
        # batch woken by the poll instead of the task exceeds.
        late = yielded - max(future.result() for future in batch_)
        assert 0 <= late < 10, f"a batch of {len(batch_)} yielded {late:.2f} s after its last task ended"


def test_grouped_items_each_get_their_record_and_file(client, data, tmp_path):
    """Groups of 3 items per task: every item its own record (a bad one failed, the others
    ok), its own file, in manifest order; the items of a group ran on one worker, in order."""
    folder, truths = data
    items = rows(folder, [(i, f"g{i}") for i in range(7)])
    items[4] = dict(items[4], images=str(folder / "nope.exr"))
    seen = []
    result = batch.fit_batch(items, tmp_path / "out", client=client, items_per_task=3,
                             progress=lambda done, total, record: seen.append(record["id"]))
    assert [r["id"] for r in result.records] == [f"g{i}" for i in range(7)]
    assert [r["status"] for r in result.records] == ["ok"] * 4 + ["failed"] + ["ok"] * 2
    assert sorted(seen) == sorted(f"g{i}" for i in range(7))
    for group in ([0, 1, 2], [3, 4, 5], [6]):
        assert len({result.records[i]["worker"] for i in group}) == 1
        assert seen.index(f"g{group[0]}") <= seen.index(f"g{group[-1]}")
    for i in (0, 6):
        np.testing.assert_allclose(read_coefficients(tmp_path / "out" / f"g{i}.json"), truths[i], atol=2e-4)
    assert_clean(tmp_path / "out", [f"g{i}" for i in range(7) if i != 4])
    with pytest.raises(InvlightError, match="items_per_task must be a positive integer; got 0"):
        batch.fit_batch(items, tmp_path / "out", client=client, items_per_task=0)


def test_a_task_reads_a_normal_map_its_items_share_once(data, tmp_path, monkeypatch):
    """In one task (run_items, here in this process) items naming one normal map read it once
    and get what they get alone; a map rewritten between two items is read again; outside a
    task every item reads it; the shared copy is read-only."""
    from invlight.batch import run_items, task_normal_map

    folder, truths = data
    shared = tmp_path / "normals.npy"
    shared.write_bytes((folder / f"normals{SIZE}.npy").read_bytes())
    reads = []  # the file reads of the map: invlight.io reads a .npy with np.load
    real = np.load
    monkeypatch.setattr(np, "load", lambda path, *a, **k: reads.append(Path(path).name) or real(path, *a, **k))
    items = batch.manifest_items([dict(row, normals=str(shared)) for row in rows(folder, [(i, f"s{i}") for i in range(4)])])
    for name in ("task", "alone", "rewritten"):
        (tmp_path / name).mkdir()

    records = run_items(batch.fit_item, items[:3], str(tmp_path / "task"))
    assert [r["status"] for r in records] == ["ok"] * 3 and reads == ["normals.npy"]
    alone = [batch.fit_item(item, str(tmp_path / "alone")) for item in items[:3]]
    assert reads == ["normals.npy"] * 4  # outside a task: each item reads it
    for one, other in zip(records, alone):  # stacked in the task: float32 rounding apart (1.05e-6 seen), as
        # the stacking test's rtol 1e-5; another map would differ by orders of magnitude more
        np.testing.assert_allclose(one["coefficients"], other["coefficients"], rtol=1e-5, atol=1e-5)

    def rewrite_then_fit(item, outdir):
        record = batch.fit_item(item, outdir)
        if item.id == "s0":  # the map is replaced under the task (as tools save): half background
            normals = real(shared)
            normals[: SIZE // 2] = 0
            np.save(tmp_path / "new.npy", normals)
            os.replace(tmp_path / "new.npy", shared)
        return record

    def used(outdir, item_id):
        return read_coefficients(outdir / f"{item_id}.json", with_document=True)[1]["fit"]["pixels_used"]

    reads.clear()
    records = run_items(rewrite_then_fit, items[:2], str(tmp_path / "rewritten"))
    assert reads == ["normals.npy"] * 2
    assert [r["status"] for r in records] == ["ok", "ok"]
    assert used(tmp_path / "rewritten", "s0") == used(tmp_path / "alone", "s0")  # the whole disc
    assert used(tmp_path / "rewritten", "s1") < 0.6 * used(tmp_path / "alone", "s1")  # its lower half only
    np.testing.assert_allclose(records[1]["coefficients"], truths[1], atol=2e-3)
    reads.clear()
    first, second = run_items(lambda item, outdir: task_normal_map(shared), [0, 1], str(tmp_path))
    assert first is second and not first.flags.writeable and reads == ["normals.npy"]


def test_a_task_stacks_the_fits_that_share_inputs_and_each_keeps_its_own_result(tmp_path, monkeypatch):
    """In one task (run_items, here in this process), the fits that share a normal map, an image
    size and options go through fit_lighting(per_image=True) STACK_SIZE at a time, a short stack
    padded to that size: each item's record, file and error are what it gets fitted alone (its
    coefficients and standard errors to float32 rounding, its verdict and pixel count exactly).
    Rows with another map, a mask or a robust loss are fitted alone; an all-black image and a
    missing file fail on their own; an item an earlier run wrote is reported, not fitted."""
    import invlight.fit
    from invlight.batch import STACK_SIZE, run_items
    from invlight.irradiance import quadratic_form_entries as entries

    size, count = 72, 11  # 5184 pixels: the summed solver's size
    normals = sphere_normals(size)
    np.save(tmp_path / "normals.npy", normals)
    np.save(tmp_path / "other.npy", normals[::-1].copy())
    rng = np.random.default_rng(5)
    homogeneous = np.concatenate([normals, np.ones((size, size, 1), np.float32)], axis=-1)
    disc = np.any(normals != 0, axis=-1, keepdims=True)
    for i in range(count):
        coeffs = np.zeros((9, 3))
        coeffs[0], coeffs[1:] = 2 + rng.random(3), 0.3 * rng.normal(size=(8, 3))
        image = np.einsum("...i,cij,...j->...c", homogeneous, stack_matrix(np, entries(coeffs)), homogeneous) / np.pi
        image = image + rng.normal(scale=0.02, size=image.shape)  # noise: standard errors to compare
        write_image(tmp_path / f"v{i}.exr", np.where(disc, image, 0).astype(np.float32))
    write_image(tmp_path / "black.exr", np.zeros((size, size, 3), np.float32))
    mask = tmp_path / "mask.npy"
    np.save(mask, np.ones((size, size), bool))
    manifest = [{"id": f"v{i}", "images": str(tmp_path / f"v{i}.exr"), "normals": str(tmp_path / "normals.npy")}
                for i in range(count)]
    manifest[2] = dict(manifest[2], normals=str(tmp_path / "other.npy"))  # another map: alone
    manifest[3] = dict(manifest[3], mask=str(mask))  # a mask: alone
    manifest[4] = dict(manifest[4], robust="huber")  # a robust loss: alone
    manifest[5] = dict(manifest[5], images=str(tmp_path / "black.exr"))  # stacked, fails alone
    manifest[6] = dict(manifest[6], images=str(tmp_path / "missing.exr"))  # fails at its read
    manifest[7] = dict(manifest[7], ridge=0.01)  # stacked with its own options
    items = batch.manifest_items(manifest)
    for name in ("task", "alone"):
        (tmp_path / name).mkdir()
    earlier = batch.fit_item(items[8], str(tmp_path / "task"))  # written by an earlier run of the task
    stacks = []
    real = invlight.fit.fit_lighting  # the batch calls the solvers through invlight.fit's attribute
    monkeypatch.setattr(invlight.fit, "fit_lighting",
                        lambda images, *a, **k: (k.get("per_image") and stacks.append(
                            (images.shape, sum(p.weight for p in k.get("priors", ()) if hasattr(p, "weight")))))
                        or real(images, *a, **k))

    records = run_items(batch.fit_item, items, str(tmp_path / "task"))
    alone = [batch.fit_item(item, str(tmp_path / "alone")) for item in items]
    stack = STACK_SIZE
    # Stacks (each padded to STACK_SIZE): v0 v1; v2 (its own map); v5 v9 v10 (after v3 read the
    # first map again: the task keeps one map, so a new array); v7 (its ridge). v8 was written.
    assert stacks == [((stack, size, size, 3), 0.0)] * 3 + [((stack, size, size, 3), 0.01)], stacks
    assert [r["id"] for r in records] == [item.id for item in items]
    assert [r["status"] for r in records] == [r["status"] for r in alone] == ["ok"] * 5 + ["failed"] * 2 + ["ok"] * 4
    assert records[5]["error"] == alone[5]["error"] and "black.exr" in records[5]["error"]
    assert records[6]["error"] == alone[6]["error"] and "missing.exr" in records[6]["error"]
    assert records[8]["compilations"] == 0 and records[8]["seconds"] == earlier["seconds"]  # reported, not fitted
    for index in (0, 1, 2, 3, 4, 7, 8, 9, 10):
        one, other = records[index], alone[index]
        np.testing.assert_allclose(one["coefficients"], other["coefficients"], rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(one["standard_errors"], other["standard_errors"], rtol=1e-3)
        assert one["verdict"] == other["verdict"] and one["seconds"] > 0
        stored = read_coefficients(tmp_path / "task" / f"{items[index].id}.json", with_document=True)[1]["fit"]
        assert stored["pixels_used"] == read_coefficients(
            tmp_path / "alone" / f"{items[index].id}.json", with_document=True)[1]["fit"]["pixels_used"]
    assert np.min(np.abs(records[0]["standard_errors"])) > 1e-5  # a noise that the errors measure
    assert sorted(p.name for p in (tmp_path / "task").iterdir()) == sorted(
        f"{item.id}.json" for i, item in enumerate(items) if i not in (5, 6))


def test_workers_compile_once_per_input_shape(client, data, tmp_path):
    """Counted with JAX's compilation monitoring event, per item on its worker: of the items of
    one shape, only each worker's first compiles anything; a new shape compiles again."""
    folder, _ = data
    items = rows(folder, [(i, f"s{i}") for i in range(8)])
    result = batch.fit_batch(items, tmp_path / "warm", client=client)
    assert {r["status"] for r in result.records} == {"ok"}
    by_worker: dict[str, list] = {}
    for record in result.records:
        by_worker.setdefault(record["worker"], []).append(record["compilations"])
    for counts in by_worker.values():
        assert sum(count > 0 for count in counts) <= 1, by_worker  # warm from earlier tests: 0
    warm_worker = max(by_worker, key=lambda w: len(by_worker[w]))
    # 20 × 20 images: another program. One item at a time, so the count is unambiguous.
    bigger = batch.fit_batch(rows(folder, [(0, "b0"), (1, "b1")], size=20), tmp_path / "bigger",
                             client=client)
    counts = {r["worker"]: [] for r in bigger.records}
    for record in bigger.records:
        counts[record["worker"]].append(record["compilations"])
    assert all(c[0] > 0 and all(x == 0 for x in c[1:]) for c in counts.values()), counts
    assert warm_worker  # the workers report who they are (host:pid)


CAPTURE_W, CAPTURE_H = 24, 18


@pytest.fixture(scope="module")
def capture(tmp_path_factory):
    """A blob mesh, its 4 cameras as COLMAP text and as transforms.json, and its images under
    known lighting: plain (E/π) in plain/, with the blob's cast shadows (T·L/π, 8 rays per
    pixel) in shadowed/; in bad/, an image of the wrong size."""
    root = tmp_path_factory.mktemp("capture")
    geometry.primitive("blob", subdivisions=3).export(root / "blob.ply")
    mesh = geometry.load_mesh(root / "blob.ply")  # exactly what the items read
    views = capture_views(CAPTURE_W, CAPTURE_H)
    write_capture_cameras(root, views)
    truth = random_lighting(7).astype(np.float64)
    render_capture(root / "plain", mesh, views, truth)
    render_capture(root / "shadowed", mesh, views, truth, shadow_samples=8)
    (root / "bad").mkdir()
    write_image(root / "bad" / "a.exr", np.full((CAPTURE_H, CAPTURE_W + 2, 3), 0.5, np.float32))
    return root, truth


def test_batch_items_from_a_mesh_and_cameras(client, capture, tmp_path):
    """Rows with mesh and cameras columns fit as `invlight fit --mesh --cameras` does: the
    noiseless renders give back their lighting (observed 5e-7; float32 rounding), with shadows
    too; an image whose size is not its camera's is that item's error."""
    root, truth = capture
    manifest = tmp_path / "m.jsonl"
    rows_ = [
        {"id": "plain", "images": str(root / "plain"), "mesh": str(root / "blob.ply"),
         "cameras": str(root / "sparse" / "0")},
        {"id": "shadowed", "images": str(root / "shadowed"), "mesh": str(root / "blob.ply"),
         "cameras": str(root / "transforms.json"), "shadows": True, "samples": 8},
        {"id": "size", "images": [str(root / "bad" / "a.exr")], "mesh": str(root / "blob.ply"),
         "cameras": str(root / "sparse" / "0")},
    ]
    manifest.write_text("".join(json.dumps(row) + "\n" for row in rows_))
    result = batch.fit_batch(manifest, tmp_path / "out", client=client)
    records = {r["id"]: r for r in result.records}
    assert [records[i]["status"] for i in ("plain", "shadowed", "size")] == ["ok", "ok", "failed"], result.failed
    assert records["size"]["error"] == (f"{root / 'bad' / 'a.exr'}: image is {CAPTURE_W + 2}x{CAPTURE_H} but its "
                                        f"camera (camera 1 (image 'a.exr') in {root / 'sparse' / '0'}) is "
                                        f"{CAPTURE_W}x{CAPTURE_H}")
    for name, shadows in (("plain", None), ("shadowed", "transfer vectors, 8 rays per pixel")):
        coeffs, document = read_coefficients(tmp_path / "out" / f"{name}.json", with_document=True)
        np.testing.assert_allclose(coeffs, truth, atol=1e-5)
        source = document["source"]
        assert source["mesh"] == str(root / "blob.ply") and source["shadows"] == shadows
        assert [Path(p).name for p in source["images"]] == ["a.exr", "b.exr", "c.exr", "d.exr"]
        assert "--mesh" in document["command"] and "--cameras" in document["command"]
    assert_clean(tmp_path / "out", ["plain", "shadowed"])


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="CPU affinity is Linux's")
def test_local_workers_are_pinned_to_one_core_each(client):
    """What dask_client does to its local cluster: XLA's intra-op pool is sized by the cores a
    process may use, so each worker gets one core (distinct ones while there are enough)."""
    batch.pin_workers_to_cores(client)
    affinities = list(client.run(lambda: sorted(os.sched_getaffinity(0))).values())
    assert all(len(cores) == 1 for cores in affinities), affinities
    if len(os.sched_getaffinity(0)) >= len(affinities):
        assert len({cores[0] for cores in affinities}) == len(affinities), affinities


def test_local_cluster_workers_get_its_settings():
    """dask_client's own cluster: its workers see the settings it gives them (through the
    nannies' copy of this process's Dask configuration, not the environment, which the copy
    overrides), run no statistical profiler, and keep glibc's dynamic mmap threshold."""
    import dask

    def settings():
        return (dask.config.get("distributed.worker.profile.enabled"),
                dask.config.get("distributed.worker.memory.monitor-interval"),
                os.environ.get("MALLOC_TRIM_THRESHOLD_"), os.environ.get("XLA_FLAGS", ""))

    with batch.dask_client(workers=1, pin_cores=False) as session:
        (profile, interval, trim, flags), = session.run(settings).values()
    assert profile is False and interval == "500ms" and trim is None, (profile, interval, trim)
    assert "--xla_cpu_multi_thread_eigen=false" in flags


def test_a_cluster_without_workers_fails_the_items_instead_of_waiting(data, tmp_path):
    """A cluster of this process that has no worker (here none ever started; in a batch, every
    nanny closed) fails the remaining items with one line after no_worker_seconds, instead of
    Dask's wait for a worker that cannot come; no item file is left."""
    from dask.distributed import Client, LocalCluster

    folder, _ = data
    cluster = LocalCluster(n_workers=0, processes=True, dashboard_address=None, silence_logs=logging.CRITICAL)
    try:
        with Client(cluster, set_as_default=False) as session:
            start = time.perf_counter()
            result = batch.fit_batch(rows(folder, [(0, "a"), (1, "b")]), tmp_path / "out", client=session,
                                     timings=batch.BatchTimings(no_worker_seconds=1.5))
            waited = time.perf_counter() - start
    finally:
        cluster.close()
    assert [r["status"] for r in result.records] == ["failed", "failed"]
    assert all(r["error"] == "no Dask worker for 1.5 s: the cluster lost its workers" for r in result.records)
    # Not before the timeout; after it, within a bound no load reaches (the batch has nothing else
    # to do) and that a batch waiting its default 60 s instead, or as Dask does for ever, exceeds.
    assert 1.5 <= waited < 30, waited
    assert_clean(tmp_path / "out", [])


def test_a_worker_whose_nanny_the_cluster_closed_is_started_again(data, tmp_path):
    """A local cluster closes a worker's nanny when the worker it lost has not come back within
    Dask's lost-worker-timeout (what an item that kills workers again and again did to every
    nanny in CI), and a closed nanny stays closed: the cluster has no worker, for good. Here the
    timeout is 0 s and the only worker is killed, so its nanny is closed at once; then a batch
    starts the worker again from the cluster's spec and both items end ok, before the no-worker
    timeout (which would fail them; 60 s, as by default, a bound far above a worker's start)."""
    import dask
    from dask.distributed import Client, LocalCluster

    folder, _ = data
    cluster = LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=logging.CRITICAL)
    try:
        with Client(cluster, set_as_default=False) as session:
            (name,), (pid,) = list(cluster.workers), session.run(os.getpid).values()
            with dask.config.set({"distributed.deploy.lost-worker-timeout": "0s"}):
                os.kill(pid, signal.SIGKILL)
                deadline = time.monotonic() + 60  # a bound for a loaded machine: the loop ends when they close
                while (cluster.workers or session.nthreads()) and time.monotonic() < deadline:
                    time.sleep(0.1)
                assert not cluster.workers and not session.nthreads(), "the cluster kept its nanny"
                time.sleep(1.0)
                assert not cluster.workers and not session.nthreads(), "the nanny came back by itself"
            # 60 s, as by default: a bound far above a worker's start, which would fail the items
            result = batch.fit_batch(rows(folder, [(0, "a"), (1, "b")]), tmp_path / "out", client=session,
                                     timings=batch.BatchTimings(no_worker_seconds=60.0))
            assert list(cluster.workers) == [name] and len(session.nthreads()) == 1
    finally:
        cluster.close()
    # ok, not "no Dask worker for 60 s": the worker came back before the timeout.
    assert [r["status"] for r in result.records] == ["ok", "ok"], result.failed
    assert_clean(tmp_path / "out", ["a", "b"])


def test_cli_batch_fit_exit_code_and_summary(client, data, tmp_path):
    from invlight.cli import app

    folder, _ = data
    manifest = tmp_path / "m.csv"
    manifest.write_text("id,images,normals,colorspace\n"
                        f"one,{folder / 'view16_0.exr'},{folder / 'normals16.npy'},linear\n"
                        f"two,{folder / 'view16_1.exr'},{folder / 'missing.npy'},\n")
    outdir = tmp_path / "out"
    address = client.scheduler.address
    run = CliRunner().invoke(app, ["batch", "fit", str(manifest), "-o", str(outdir), "--scheduler", address])
    assert run.exit_code == 1
    last = run.output.strip().splitlines()[-1]
    assert last.startswith("invlight: error: 1 of 2 items failed (first: two: ") and "missing.npy: no such file" in last
    assert (outdir / "one.json").exists() and not (outdir / "two.json").exists()
    manifest.write_text("id,images,normals,colorspace\n"
                        f"one,{folder / 'view16_0.exr'},{folder / 'normals16.npy'},linear\n")
    run = CliRunner().invoke(app, ["batch", "fit", str(manifest), "-o", str(outdir), "--scheduler", address])
    assert run.exit_code == 0, run.output
    assert "0 ok, 1 skipped, 0 failed" in run.output


def test_batch_prefilter_equals_prefilter(client, tmp_path):
    from invlight.io import read_envmap
    from invlight.prefiltering import prefilter

    rng = np.random.default_rng(3)
    maps = []
    for name in ("sky", "room"):
        shape = (8, 16)
        maps.append(tmp_path / f"{name}.exr")
        write_image(maps[-1], rng.random(shape + (3,)).astype(np.float32))
    broken = tmp_path / "broken.exr"
    broken.write_text("not an image")
    result = batch.prefilter_batch(maps + [broken], tmp_path / "out", frame="rh01", client=client)
    assert [r["status"] for r in result.records] == ["ok", "ok", "failed"]
    assert "broken.exr" in result.records[2]["error"]
    for path in maps:
        image, format = read_envmap(path)
        expected = np.asarray(prefilter(image, format=format, frame="rh01"), np.float64)
        np.testing.assert_allclose(read_coefficients(tmp_path / "out" / f"{path.stem}.json"), expected, rtol=1e-6, atol=1e-7)
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "out" / "summary.parquet")
    assert "se_L00_R" not in table.column_names and table.column("L22_B").null_count == 1
    with pytest.raises(InvlightError, match="would both write sky.json"):
        batch.prefilter_items([maps[0], tmp_path / "other" / "sky.hdr"])


def test_unreachable_scheduler_is_one_line_and_exit_1_within_the_timeout(data, tmp_path):
    """Nothing listens on the port: the connection is refused until --connect-timeout (2 s)."""
    import dask.distributed  # noqa: F401  (imported before the clock starts: 3-4 s cold on 2 loaded cores)

    folder, _ = data
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    manifest = tmp_path / "m.csv"
    manifest.write_text(f"images,normals\n{folder / 'view16_0.exr'},{folder / 'normals16.npy'}\n")
    started = time.perf_counter()
    with pytest.raises(InvlightError, match=rf"scheduler tcp://127.0.0.1:{port}: no Dask scheduler reachable within 2 s"):
        batch.fit_batch(manifest, tmp_path / "out", scheduler=f"tcp://127.0.0.1:{port}", connect_timeout=2)
    # The call takes 2.0 s once distributed is imported (measured on 2 loaded cores): a bound with
    # 5 s to spare, which a batch waiting invlight's default 10 s (or Dask's 30 s) instead exceeds.
    assert time.perf_counter() - started < 2 + 5
    assert not (tmp_path / "out").exists()
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    run = subprocess.run([sys.executable, "-m", "invlight", "batch", "fit", str(manifest), "-o", str(tmp_path / "out"),
                          "--scheduler", f"tcp://127.0.0.1:{port}", "--connect-timeout", "2"],
                         capture_output=True, text=True, env=env, timeout=120)
    assert run.returncode == 1
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"invlight: error: scheduler tcp://127.0.0.1:{port}: no Dask "
                                                   "scheduler reachable within 2 s"), run.stderr
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
@pytest.mark.parametrize("group", [1, 5])
def test_a_worker_killed_mid_batch_loses_no_item(client, data, tmp_path, group):
    """SIGKILL to a worker process that is fitting: Dask runs its items again elsewhere; every
    item ends ok with one file, no file written before the kill is written again, and the
    temporary file a killed write leaves (planted here) is gone. With 5 items per task the
    killed group's items run again one by one (the group-rerun path): each still ends ok once.
    The ids hold '-', as the task keys do. The kill comes with the first record, so a worker
    must still be busy then: 4 tasks or more on the 2 workers (10 items of 5 were 2 tasks that
    could end together, and then no worker was left to kill). Each item also sleeps 0.2 s
    before its fit: warm 16 × 16 fits are so quick that a 10-task batch could end before its
    first record was reported, and then no worker was busy to be killed (seen when the test
    file runs alone)."""
    from invlight.batch import run_batch

    folder, _ = data
    ids = [f"k-{i}" for i in range(max(10, 4 * group))]
    items = rows(folder, [(i % 10, name) for i, name in enumerate(ids)])  # the fixture has 10 views
    outdir = tmp_path / "out"
    outdir.mkdir()
    leftover = outdir / ".k-3.json.x1y2z3.tmp"
    leftover.write_text('{"format": "invlight-sh", "coeff')
    killed: dict = {}

    def progress(done, total, record):
        if killed:
            return
        busy = {address: keys for address, keys in client.processing().items() if keys}
        if not busy:
            return
        address, keys = next(iter(busy.items()))
        pid = client.run(os.getpid, workers=[address])[address]
        killed.update(pid=pid, keys=list(keys),
                      files={p.name: p.stat().st_ino for p in outdir.glob("*.json")})
        os.kill(pid, signal.SIGKILL)

    def slow_fit(item, outdir):  # a closure: cloudpickle sends it to the workers by value
        time.sleep(0.2)
        return batch.fit_item(item, outdir)

    result = run_batch(batch.manifest_items(items), outdir, slow_fit, kind="fit", resume=True, progress=progress,
                  client=client, scheduler=None, workers=None, connect_timeout=30.0, standard_errors=True,
                  group_size=group)
    assert killed, "no worker was busy to be killed"
    assert [r["status"] for r in result.records] == ["ok"] * len(ids), result.failed
    assert_clean(outdir, ids)
    for name, inode in killed["files"].items():
        assert (outdir / name).stat().st_ino == inode  # written once, before the kill
    # Keys are invlight-fit-<first id>-<items>-<run>.
    killed_ids = {key.removeprefix("invlight-fit-").rsplit("-", 2)[0] for key in killed["keys"]}
    assert killed_ids <= set(ids), killed_ids
    assert killed_ids and all((outdir / f"{i}.json").exists() for i in killed_ids)
    with pytest.raises(ProcessLookupError):  # the kill did happen
        os.kill(killed["pid"], 0)


@pytest.mark.slow
def test_an_item_that_kills_every_worker_fails_alone(client, data, tmp_path):
    """A group of 3 items whose middle one kills any worker that runs it: Dask gives the group
    up (KilledWorker, after the scheduler's allowed failures, 1 here), the batch runs its items
    again one task each, and only that item fails; the rest of the batch, its group's other
    two items included, ends ok with one file each."""
    from invlight.batch import run_batch

    folder, _ = data
    ids = [f"p-{i}" for i in range(6)]
    items = batch.manifest_items(rows(folder, list(enumerate(ids))))
    poison = "p-1"

    def fit_or_die(item, outdir):  # a closure: cloudpickle sends it to the workers by value
        if item.id == poison:
            os._exit(1)
        return batch.fit_item(item, outdir)

    def set_allowed_failures(value):
        def set_on(dask_scheduler):
            previous, dask_scheduler.allowed_failures = dask_scheduler.allowed_failures, value
            return previous
        return client.run_on_scheduler(set_on)

    previous = set_allowed_failures(1)
    try:
        result = run_batch(items, tmp_path / "out", fit_or_die, kind="fit", resume=True, progress=None, client=client,
                      scheduler=None, workers=None, connect_timeout=30.0, standard_errors=True, group_size=3)
    finally:
        set_allowed_failures(previous)
    statuses = {record["id"]: record["status"] for record in result.records}
    assert statuses == {i: ("failed" if i == poison else "ok") for i in ids}, result.failed
    assert "KilledWorker" in result.records[1]["error"] or "worker" in result.records[1]["error"].lower()
    assert_clean(tmp_path / "out", [i for i in ids if i != poison])


def test_batch_timings_are_checked():
    """Each of BatchTimings' waits is a finite number of seconds > 0, or an error naming it."""
    assert batch.BatchTimings() == batch.BatchTimings(gather_seconds=0.25, poll_seconds=0.05, no_worker_seconds=60.0)
    for field, value in (("gather_seconds", 0), ("poll_seconds", -1.0), ("no_worker_seconds", float("nan")),
                         ("gather_seconds", float("inf")), ("poll_seconds", True), ("no_worker_seconds", "60")):
        with pytest.raises(InvlightError, match=f"BatchTimings.{field} must be a finite number of seconds > 0; got"):
            batch.BatchTimings(**{field: value})
