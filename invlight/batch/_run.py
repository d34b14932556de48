"""Running a batch on ``dask.distributed``: the cluster, resuming, the items, the summary.

Dask does the scheduling, the retries of the items of a worker that died (its
``distributed.scheduler.allowed-failures``, 3 by default: an item that kills three workers fails
with ``KilledWorker``) and the transport; this module only decides what to run and collects the
records.
"""

from __future__ import annotations

import contextlib
import itertools
import logging
import os
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional, Sequence

from invlight.batch._items import (
    PrefilterItem,
    check_prefilter_options,
    failed_record,
    finished_record,
    fit_item,
    one_line,
    output_path,
    prefilter_item,
)
from invlight.batch._manifest import FitItem, ID_PATTERN, manifest_items, read_manifest
from invlight.batch._tasks import STACK_SIZE, run_items
from invlight.batch._summary import write_summary
from invlight.errors import InvlightError
# CONNECT_TIMEOUT: seconds to wait for an existing scheduler (scheduler=) before giving up.
from invlight.vocabulary import CONNECT_TIMEOUT

__all__ = ["BatchResult", "BatchTimings", "fit_batch", "prefilter_batch", "prefilter_items", "run_batch",
           "completed_batches", "dask_client", "default_workers", "pin_workers_to_cores", "items_per_task",
           "task_sizes", "CONNECT_TIMEOUT", "WORKER_ENVIRONMENT", "MAX_ITEMS_PER_TASK"]




@dataclass(frozen=True)
class BatchTimings:
    """How long a batch waits for its cluster, in seconds (the defaults suit every batch; tests
    shorten them).

    Attributes
    ----------
    gather_seconds : float
        Between two gathers of finished tasks' records while more tasks are pending than the
        cluster has threads (the first records, and the last ones, are fetched as they finish:
        :func:`completed_batches` wakes when a task does). Each gather is a round trip from the
        client through the scheduler to every worker holding a result, and the tasks held since
        the last one share it: gathered alone, a task cost the calling process ~10 ms and its
        worker's event loop ~7 ms of CPU, gathered every 0.2 s ~5 and ~5 (measured on 2 loaded
        cores, tasks of 50 ms). The progress bar moves at this pace.
    poll_seconds : float
        The longest :func:`completed_batches` sleeps between two looks at its futures (it is
        woken sooner when one finishes, :func:`_wait_for_finished`).
    no_worker_seconds : float
        How long a batch on a cluster of this process (``dask_client``'s own, or a client of a
        ``LocalCluster`` passed in) waits with no worker at all before its remaining items fail.
        Such a cluster closes a worker's nanny when the worker it lost has not come back within
        Dask's ``distributed.deploy.lost-worker-timeout`` (an item that kills workers again and
        again can do this to every nanny: seen in CI), and a closed nanny stays closed. So while
        a batch runs, a cluster whose spec names workers it no longer has is asked to start them
        again once a second (``SpecCluster.scale`` to its own size, :func:`_start_missing`); only
        when they do not come (a nanny that fails to start is kept, closed, and not tried again)
        does this timeout end the batch, where Dask would wait for a worker forever. A batch on
        an existing scheduler (``scheduler=``, or a client of a remote cluster) waits as Dask
        does: its workers may still be coming (an adaptive cluster, a job queue). Not counted:
        the fetch of a finished task's records that were on a worker lost since, which waits (as
        Dask's gather does) until the task has run again; the restarted workers run it.
    """

    gather_seconds: float = 0.25
    poll_seconds: float = 0.05
    no_worker_seconds: float = 60.0

    def __post_init__(self):
        for name in ("gather_seconds", "poll_seconds", "no_worker_seconds"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not 0 < value < float("inf"):
                raise InvlightError(f"BatchTimings.{name} must be a finite number of seconds > 0; got {value!r}")

#: Environment of the local cluster's workers: no multi-threaded Eigen in XLA's kernels (Dask
#: already sets OMP/MKL/OpenBLAS to one thread in the processes it starts). No XLA flag bounds
#: the CPU client's intra-op pool (measured with jaxlib 0.10: with this flag two
#: ``tf_XLAEigen`` threads still ran 55% of a 256 × 256 fit's CPU time), so the workers are
#: also pinned to one core each (:func:`pin_workers_to_cores`).
WORKER_ENVIRONMENT = {"XLA_FLAGS": "--xla_cpu_multi_thread_eigen=false"}


#: Dask settings of the local cluster, set in this process while it starts: its nannies hand
#: this process's Dask configuration to the workers (it overrides their environment: a
#: ``DASK_DISTRIBUTED__…`` variable there has no effect). The scheduler, in this process, runs
#: its event-loop tick and system monitor at a slower pace (they only feed the dashboard and
#: loop-latency warnings). The workers run no statistical profiler (Dask's default samples
#: every busy worker's stacks every 10 ms, for the dashboard this cluster does not have: an
#: idle worker cost 52 ms of CPU per second with it, 12 without) and check their memory every
#: 0.5 s instead of 0.1 s (6 ms per second), still well inside a fit's lifetime.
SCHEDULER_CONFIG = {"distributed.admin.tick.interval": "500ms", "distributed.admin.system-monitor.interval": "5s",
                    "distributed.worker.profile.enabled": False, "distributed.worker.memory.monitor-interval": "500ms"}


def pin_workers_to_cores(client) -> None:
    """Pin every worker of ``client``'s local cluster, now and restarted, to one core of this
    process's CPU set (worker ``i`` to core ``i mod cores``), on Linux; elsewhere, nothing.

    XLA's CPU client sizes its intra-op thread pool by the cores its process may use
    (``sched_getaffinity``), so a worker pinned before its first computation runs its fits on
    one core: without pinning, 2 workers on 2 cores each ran 3 busy threads. The plugin runs at
    each worker's start, before any item.
    """
    if not hasattr(os, "sched_getaffinity"):
        return
    from distributed import WorkerPlugin

    cores = sorted(os.sched_getaffinity(0))

    class OneCore(WorkerPlugin):  # pickled by value (cloudpickle): a local class is fine
        name = "invlight-one-core"

        def setup(self, worker) -> None:
            index = worker.name if isinstance(worker.name, int) else abs(hash(worker.name))
            os.sched_setaffinity(0, {cores[index % len(cores)]})

    client.register_plugin(OneCore())


@dataclass
class BatchResult:
    """What a batch did: one record per item, in manifest order.

    Attributes
    ----------
    records : list of dict
        ``id``, ``status`` (ok / failed / skipped), ``error``, ``seconds``, ``coefficients``,
        ``standard_errors``, ``verdict``, ``compilations``, ``worker``, ``output``.
    outdir : Path
    summary : list of Path
        ``summary.parquet`` and ``summary.csv``.
    """

    records: list
    outdir: Path
    summary: list = field(default_factory=list)

    def count(self, status: str) -> int:
        """How many items have ``status`` (``"ok"``, ``"failed"`` or ``"skipped"``)."""
        return sum(record["status"] == status for record in self.records)

    @property
    def failed(self) -> list:
        """The records of the failed items."""
        return [record for record in self.records if record["status"] == "failed"]


def default_workers() -> int:
    """The local cluster's size: one single-threaded worker process per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def dask_client(*, client=None, scheduler: Optional[str] = None, workers: Optional[int] = None,
                connect_timeout: float = CONNECT_TIMEOUT, pin_cores: bool = True):
    """A ``dask.distributed.Client``: ``client`` itself, one connected to ``scheduler``, or one of
    a local cluster of ``workers`` worker processes (default :func:`default_workers`), closed
    on exit (the local cluster with it).

    Parameters
    ----------
    client : dask.distributed.Client, keyword-only, optional
        Used as it is, and left open.
    scheduler : str, keyword-only, optional
        Address of a running scheduler, ``tcp://HOST:PORT``; its workers must import invlight
        and see the manifest's files under the same paths.
    workers : int, keyword-only, optional
        Size of the local cluster (one thread each: a JAX fit keeps one core busy).
    connect_timeout : float, keyword-only
        Seconds to wait for ``scheduler``.
    pin_cores : bool, keyword-only
        Pin each local worker to one core (:func:`pin_workers_to_cores`; default). False
        leaves XLA's intra-op pool free to use every core in every worker (for comparison).

    Raises
    ------
    InvlightError
        Both ``scheduler`` and ``workers``, a bad ``workers``, or no scheduler reachable at
        ``scheduler`` within ``connect_timeout`` seconds.
    """
    if client is not None:
        yield client
        return
    if scheduler is not None and workers is not None:
        raise InvlightError("give workers (a local cluster) or scheduler (an existing one), not both")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, int) or workers < 1):
        raise InvlightError(f"workers must be a positive integer; got {workers!r}")
    if not (isinstance(connect_timeout, (int, float)) and connect_timeout > 0):
        raise InvlightError(f"connect_timeout must be a positive number of seconds; got {connect_timeout!r}")
    from dask.distributed import Client, LocalCluster

    if scheduler is not None:
        try:
            connected = Client(scheduler, timeout=connect_timeout, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as error:
            raise InvlightError(f"scheduler {scheduler}: no Dask scheduler reachable within "
                                f"{connect_timeout:g} s ({one_line(error)})") from None
        try:
            yield connected
        finally:
            connected.close()
        return
    import dask

    # Dask sets MALLOC_TRIM_THRESHOLD_=65536 in its workers (to hand memory back sooner); setting
    # it at all turns off glibc's dynamic mmap threshold, so every image-sized array is a fresh
    # mmap and its pages are faulted in again: a fit then costs ~1.6x the CPU it costs in a
    # plain process. None unsets it (Dask's own rule for pre-spawn-environ). The scheduler, in
    # this process, runs its event loop's latency tick (20 ms) and its system monitor (0.5 s, for
    # the dashboard this cluster does not have) at a slower pace: at Dask's defaults an idle
    # cluster cost this process 60-80 ms of CPU per second, 15 ms so (measured on 2 loaded
    # cores), CPU the workers' fits need.
    # Dask's nannies also write their pre-spawn variables into this process's environment as
    # they start workers (distributed 2026.11, Nanny.start), where any later worker inherits
    # them: after a Dask cluster of another library (or a test) the variable would be back, and
    # in a worker restarted after a crash. So Dask's own value is taken out of the environment
    # (those clusters' nannies set it again when they start workers); a value of the user's own
    # is kept.
    if os.environ.get("MALLOC_TRIM_THRESHOLD_") == str(
            dask.config.get("distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_", None)):
        del os.environ["MALLOC_TRIM_THRESHOLD_"]
    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
                          **SCHEDULER_CONFIG}):
        cluster = LocalCluster(n_workers=workers or default_workers(), threads_per_worker=1,
                               processes=True, dashboard_address=None, silence_logs=logging.ERROR,
                               env=_worker_environment())
    try:
        local = Client(cluster, set_as_default=False)
        try:
            if pin_cores:
                pin_workers_to_cores(local)
            yield local
        finally:
            local.close()
    finally:
        cluster.close()


#: The most items one Dask task runs (:func:`items_per_task`).
MAX_ITEMS_PER_TASK = 16


def items_per_task(items: int, workers: int, granule: int = 1) -> int:
    """How many items each Dask task of a batch runs: ``items / (8 × workers)``, between 1 and
    :data:`MAX_ITEMS_PER_TASK`, rounded to a multiple of ``granule`` (at least ``granule``).

    A task costs the event loops of the calling process (scheduler, nannies, client) and of its
    worker ~15–20 ms of CPU together (measured on 2 cores, 256 × 256 fits: 3.2–4.7 ms per item
    in 8-item tasks, 2.7–3.3 in 16-item ones), more than half a 256 × 256 fit (~28 ms):
    grouped, that cost is shared. At least 8 tasks per worker keep the workers evenly busy to
    the end (a task is not split, and the last ones are smaller, :func:`task_sizes`); a group
    of at most 16 keeps the progress bar moving; small batches run one item per task. Fit
    batches pass ``granule`` :data:`~invlight.batch._tasks.STACK_SIZE`: a task's fits are
    stacked that many at a time (a task of 12 would fit 8, then 4 padded to 8; one of 1, 7
    padded), so their tasks hold a multiple of it, small batches included (on one core, 256 ×
    256: 7.9 ms per item in a task of 8, 23.4 ms for a task of 1).
    """
    size = max(1, min(MAX_ITEMS_PER_TASK, items // (8 * max(1, workers))))
    return max(granule, size // granule * granule)


def task_sizes(items: int, size: int, workers: int, granule: int = 1) -> list:
    """The items of each Dask task, in submission order: ``size`` each, then smaller at the end.

    A task is not split, so the workers finish up to one task apart: with 8-item tasks of a
    256 × 256 fit (~0.2 s) one core idles for ~0.1 s on average at the end of a 3 s batch.
    The last ``2 × size × workers`` items therefore go in tasks of half of what is left per
    worker, down to 1 (guided self-scheduling), which bounds that idle time by one short
    task at a few more tasks' cost. With ``granule`` > 1 (stacked fits) every task is rounded
    up to a multiple of it, but the last, which holds what is left.
    """
    sizes, left, tail = [], items, 2 * size * max(1, workers)
    while left:
        take = size if left > tail else max(1, min(size, -(-left // (2 * max(1, workers)))))
        take = min(left, -(-take // granule) * granule)
        sizes.append(take)
        left -= take
    return sizes


def _worker_environment() -> dict:
    """:data:`WORKER_ENVIRONMENT`, XLA flags of this process's environment kept (before ours)."""
    flags = " ".join(filter(None, [os.environ.get("XLA_FLAGS", ""), WORKER_ENVIRONMENT["XLA_FLAGS"]]))
    return dict(WORKER_ENVIRONMENT, XLA_FLAGS=flags)


def _remove_leftovers(outdir: Path, ids) -> None:
    """Remove the temporary files of item writes that a killed worker left (``.<id>.json.*.tmp``)."""
    wanted = {f"{item_id}.json" for item_id in ids}
    for path in outdir.glob(".*.tmp"):
        name = path.name[1:].rsplit(".", 2)[0]
        if name in wanted:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()


def run_batch(items: Sequence, outdir, function: Callable, *, kind: str, resume: bool = True,
              progress: Optional[Callable] = None, client=None, scheduler: Optional[str] = None,
              workers: Optional[int] = None, connect_timeout: float = CONNECT_TIMEOUT,
              standard_errors: bool = True, group_size: Optional[int] = None,
              timings: BatchTimings = BatchTimings()) -> BatchResult:
    """Run ``function(item, outdir)`` for every item on a Dask cluster: what :func:`fit_batch`
    (``function`` :func:`fit_item`) and :func:`prefilter_batch` (:func:`prefilter_item`) do.

    Parameters
    ----------
    items : sequence of FitItem or PrefilterItem
        The items (:func:`manifest_items`, :func:`prefilter_items`); one with an ``error`` is a
        failed record at once.
    outdir : str or Path
        Output folder (created); ``function`` writes ``OUTDIR/<id>.json``.
    function : callable
        ``function(item, outdir) -> record`` (a dict of :data:`RECORD_FIELDS`), run by
        :func:`run_items` on a worker, a group of items per task; sent by value (cloudpickle).
    kind : str, keyword-only
        Names the Dask tasks: ``invlight-<kind>-<first id>-<items>-<run>``.
    resume, progress, client, scheduler, workers, connect_timeout : keyword-only
        As :func:`fit_batch`.
    standard_errors : bool, keyword-only
        The summary has standard-error columns.
    group_size : int, keyword-only, optional
        Items per task (``items_per_task`` of :func:`fit_batch`).
    timings : BatchTimings, keyword-only
        How long to wait for the cluster.

    Returns
    -------
    BatchResult
    """
    if group_size is not None and (isinstance(group_size, bool) or not isinstance(group_size, int)
                                   or group_size < 1):
        raise InvlightError(f"items_per_task must be a positive integer; got {group_size!r}")
    outdir = Path(outdir)
    if outdir.exists() and not outdir.is_dir():
        raise InvlightError(f"{outdir}: exists and is not a folder (the batch's output folder)")
    if not outdir.parent.is_dir():
        raise InvlightError(f"{outdir}: folder {outdir.parent} does not exist")
    ids = [item.id for item in items]
    if outdir.is_dir():
        _remove_leftovers(outdir, ids)
    # The folder's names, listed once: an item's file is looked at only if it is there (three
    # stats and two Paths per item before: the calling thread's CPU per item of a fresh 200-item
    # batch went from 0.33 to 0.30 ms, of a rerun that skips all from 1.6 to 0.9).
    present = set(os.listdir(outdir)) if outdir.is_dir() else set()
    records: dict[str, dict] = {}
    todo = []
    for item in items:
        if item.error is not None:
            records[item.id] = failed_record(item.id, item.error)
            continue
        there = f"{item.id}.json" in present
        done = finished_record(output_path(outdir, item.id), item.fingerprint()) if resume and there else None
        if done is not None:
            records[item.id] = done
            continue
        todo.append(item)
    total = len(items)
    finished = [0]

    def report(record):
        finished[0] += 1
        if progress is not None:
            progress(finished[0], total, record)

    for item in items:
        if item.id in records:
            report(records[item.id])
    if todo:
        from dask.distributed import as_completed

        # The cluster first: a batch that cannot run (no scheduler) leaves no folder or file.
        with dask_client(client=client, scheduler=scheduler, workers=workers,
                         connect_timeout=connect_timeout) as session, _keeping_workers(session):
            outdir.mkdir(exist_ok=True)
            for item in todo:
                if f"{item.id}.json" in present:  # stale: another row's output, a broken file, or resume=False
                    with contextlib.suppress(FileNotFoundError):
                        output_path(outdir, item.id).unlink()
            run = uuid.uuid4().hex[:8]
            threads = sum(session.nthreads().values())
            if group_size:
                sizes = [group_size] * (-(-len(todo) // group_size))
            else:
                granule = STACK_SIZE if function is fit_item else 1  # fits stacked per task
                sizes = task_sizes(len(todo), items_per_task(len(todo), threads, granule), threads, granule)

            def key(group, again=False):  # names the group's first item (the killed-worker test reads it)
                # A lone item run again gets its own key (Dask would return the lost future).
                return f"invlight-{kind}-{group[0].id}-{len(group)}-{run}{'r' if again else ''}"

            def submit(group, again=False):
                return session.submit(run_items, function, group, str(outdir), pure=False, key=key(group, again))

            # One graph for all groups, and the finished ones' records gathered together: Dask
            # costs the calling process (client and scheduler) ~7 ms of CPU per task submitted
            # and fetched one by one, ~3 ms so (measured on 2 cores), CPU the workers need.
            groups = [todo[i : i + n] for i, n in zip(itertools.accumulate([0] + sizes[:-1]), sizes)]
            submitted = session.map(run_items, [function] * len(groups), groups, [str(outdir)] * len(groups),
                                    pure=False, key=[key(group) for group in groups])
            futures = dict(zip(submitted, groups))
            running = as_completed(futures, loop=session.loop)
            retried = set()  # ids of the items already run again alone after a worker loss
            suspects: list = []  # items waiting to run alone, one at a time
            alone = None  # the suspect run in flight
            try:
                for completed in completed_batches(running, session, threads=threads, timings=timings):
                    ready = [future for future in completed if future.status == "finished"]
                    gathered = dict(zip(ready, session.gather(ready, errors="skip") if ready else []))
                    for future in completed:
                        group = futures.pop(future)
                        if future is alone:
                            alone = None
                        try:
                            done = gathered[future] if future in gathered else future.result()
                        except Exception as error:  # KilledWorker, a lost scheduler
                            # One item may be what kills workers, and Dask also counts a death
                            # against the tasks queued on that worker (a task waiting behind the bad
                            # one is given up with it). So each item of a lost group, and once more a
                            # lone item lost for the first time, runs again on its own, and these
                            # suspects run one at a time (two of them queued on one worker had an
                            # innocent one given up with a bad one in CI): only an item that kills
                            # workers every time fails (items already written are found and
                            # reported, not fitted again).
                            again = [item for item in group if len(group) > 1 or item.id not in retried]
                            if again:
                                for item in again:
                                    if len(group) == 1:
                                        retried.add(item.id)
                                    suspects.append(item)
                                done = []
                            else:
                                done = [failed_record(group[0].id, one_line(error))]
                        if suspects and alone is None:
                            item = suspects.pop(0)
                            alone = submit([item], again=item.id in retried)  # its second run alone
                            futures[alone] = [item]
                            running.add(alone)
                        for record in done:
                            records[record["id"]] = record
                            report(record)
                        future.release()
            except _NoWorker as error:  # every item not yet recorded fails, with the reason
                lost = [item for group in futures.values() for item in group] + suspects
                session.cancel(list(futures))
                for item in lost:
                    if item.id not in records:
                        records[item.id] = failed_record(item.id, str(error))
                        report(records[item.id])
    outdir.mkdir(exist_ok=True)
    _remove_leftovers(outdir, ids)
    ordered = [records[item_id] for item_id in ids]
    summary = write_summary(outdir, ordered, standard_errors=standard_errors)
    return BatchResult(records=ordered, outdir=outdir, summary=summary)


def completed_batches(running, session, *, threads: int = 1, timings: BatchTimings = BatchTimings()):
    """The batches of finished futures of ``running`` (an ``as_completed``), as its
    ``batches()`` yields them; raises :class:`_NoWorker` when a cluster of this process has had
    no worker for ``timings.no_worker_seconds`` while futures are pending.

    The first finished futures are yielded at once; after that, while more futures are pending
    than the cluster's ``threads`` (every worker busy, more queued), those finished are held and
    yielded together ``timings.gather_seconds`` after the last batch; with no more queued, at
    once. Between batches it sleeps until a future finishes (:func:`_wait_for_finished`), a held
    batch is due, or, on a cluster of this process (``session.cluster``), the once-a-second
    count of its workers.

    Parameters
    ----------
    running : distributed.as_completed
        Or any object with its ``next_batch(block=False)``, ``is_empty()`` and ``count()``.
    session : distributed.Client
        Its ``cluster`` (if any) and ``nthreads()``.
    threads : int, keyword-only
        The cluster's worker threads.
    timings : BatchTimings, keyword-only
    """
    local = getattr(session, "cluster", None) is not None
    since, counted, last, ready = None, 0.0, None, []
    while True:
        finished = running.next_batch(block=False)
        if finished:
            since = None
            ready += finished
        now = time.monotonic()
        if ready and (last is None or now - last >= timings.gather_seconds or running.count() <= threads):
            last = now
            batch, ready = ready, []
            yield batch
            continue
        if not ready and running.is_empty():
            return
        if local and now - counted >= 1.0:
            counted = now
            if session.nthreads():
                since = None
            elif since is None:
                since = now
            elif now - since >= timings.no_worker_seconds:
                raise _NoWorker(f"no Dask worker for {timings.no_worker_seconds:g} s: the cluster lost its workers")
        due = [counted + 1.0 - now] if local else []
        if ready:
            due.append(last + timings.gather_seconds - now)
        _wait_for_finished(running, min(due + [timings.poll_seconds]), timings.poll_seconds)


def _wait_for_finished(running, timeout: float, poll: float) -> None:
    """Sleep until a future of ``running`` (an ``as_completed``) finishes, or ``timeout`` s.

    ``as_completed`` has no wait with a timeout (``next_batch(block=True)`` waits for ever), but
    it notifies its ``thread_condition`` after queueing each finished future: waiting on it,
    after looking at the queue under its lock, misses none. With a fixed 50 ms poll before
    (2026-12-25, 200 items of 256 × 256 on 2 workers, ~1 s) a batch returned 18–167 ms after
    its last item's file was written, now 12–33 ms (the summary's write ~10 of them). Without
    that attribute (another ``distributed``), a poll of ``poll`` s.
    """
    timeout = max(0.0, timeout)
    condition = getattr(running, "thread_condition", None)
    if condition is None:
        time.sleep(min(timeout, poll))
        return
    with condition:
        if not running.has_ready():
            condition.wait(timeout)


@contextlib.contextmanager
def _keeping_workers(session):
    """While the block runs, a ``SpecCluster`` of this process (``session.cluster``: a
    ``LocalCluster``) is checked once a second, on its own event loop, for workers its spec names
    and it has closed, and asked to start them (:func:`_start_missing`). On the loop, not in the
    batch's loop over finished tasks: a gather of a result that was on a lost worker waits in the
    calling thread until the task has run again, which needs a worker (with a lost-worker-timeout
    of 0.2 s, an item killing workers hung the batch so in 1 of 3 runs)."""
    cluster = getattr(session, "cluster", None)
    if cluster is None or not isinstance(getattr(cluster, "worker_spec", None), dict):
        yield
        return
    from tornado.ioloop import PeriodicCallback

    check = PeriodicCallback(lambda: _start_missing(cluster), 1000.0)
    cluster.loop.add_callback(check.start)  # start and stop on the loop's own thread
    try:
        yield
    finally:
        with contextlib.suppress(RuntimeError):  # the loop is already closed
            cluster.loop.add_callback(check.stop)


def _start_missing(cluster) -> None:
    """Asks a ``SpecCluster`` (a ``LocalCluster``) to start again the workers its spec names and
    it does not have (their nannies closed, see :attr:`BatchTimings.no_worker_seconds`); runs on the
    cluster's event loop, where ``workers`` and ``worker_spec`` change. ``scale`` to the spec's
    own size changes no spec: it runs the cluster's ``_correct_state``, which starts the missing
    ones under a lock (a call made while workers are starting waits for it, then finds none
    missing). Only :func:`_keeping_workers` calls it, for a ``SpecCluster``."""
    if cluster.status.name == "running" and set(cluster.worker_spec) - set(cluster.workers):
        cluster.scale(len(cluster.worker_spec))


class _NoWorker(Exception):
    """The cluster of this process has had no worker for ``BatchTimings.no_worker_seconds``."""


def fit_batch(manifest, outdir, *, client=None, scheduler: Optional[str] = None,
              workers: Optional[int] = None, connect_timeout: float = CONNECT_TIMEOUT,
              resume: bool = True, progress: Optional[Callable] = None,
              items_per_task: Optional[int] = None, timings: BatchTimings = BatchTimings()) -> BatchResult:
    """Fit every row of ``manifest`` on a Dask cluster: ``OUTDIR/<id>.json`` and the summary.

    Parameters
    ----------
    manifest : str, Path, or sequence of mapping or FitItem
        A manifest file (CSV or JSON lines, :func:`read_manifest`), or its rows (relative paths
        relative to the current folder).
    outdir : str or Path
        Output folder (created): one coefficient file per item (the ``invlight fit`` file with
        a ``"batch"`` entry), ``summary.parquet`` and ``summary.csv``.
    client, scheduler, workers, connect_timeout : keyword-only
        Where to run (:func:`dask_client`): default a local cluster sized to the machine.
    resume : bool, keyword-only
        Skip items whose file exists and was written for the same row (status ``skipped``);
        False refits everything.
    progress : callable, keyword-only, optional
        ``progress(done, total, record)`` after each item.
    items_per_task : int, keyword-only, optional
        Items run by one Dask task; default :func:`items_per_task` of the batch's size and the
        cluster's worker threads. A group whose worker dies is run again item by item.
    timings : BatchTimings, keyword-only
        How long to wait for the cluster (gathers, polls, a cluster without workers).

    Returns
    -------
    BatchResult
        One record per row; a bad row is a failed record, never an exception.

    Raises
    ------
    InvlightError
        An unreadable manifest, two rows with one id, an output folder that is a file, or no
        cluster (an unreachable ``scheduler``).
    """
    if isinstance(manifest, (str, os.PathLike)):
        items = read_manifest(manifest)
    else:
        rows = list(manifest)
        items = rows if rows and all(isinstance(r, FitItem) for r in rows) else manifest_items(rows)
    return run_batch(items, Path(outdir), fit_item, kind="fit", resume=resume, progress=progress,
                     client=client, scheduler=scheduler, workers=workers, connect_timeout=connect_timeout,
                     standard_errors=True, group_size=items_per_task, timings=timings)


def prefilter_items(maps: Sequence, *, format: str = "auto", frame: str = "world", order: int = 2) -> list:
    """One :class:`PrefilterItem` per map, named by its file name without the suffix.

    Raises
    ------
    InvlightError
        Bad options, or two maps with one name (they would write one file).
    """
    check_prefilter_options(format, frame, order)
    items, seen = [], {}
    for path in maps:
        path = Path(path)
        item_id = path.stem
        if item_id in seen:
            raise InvlightError(f"{seen[item_id]} and {path} would both write {item_id}.json; "
                                f"give maps with different file names")
        seen[item_id] = path
        error = None if ID_PATTERN.fullmatch(item_id) else (
            f"{path}: its name {item_id!r} is not an item id (letters, digits, '.', '_', '-')")
        items.append(PrefilterItem(id=item_id, path=str(path.absolute()), format=format, frame=frame,
                                   order=int(order), error=error))
    if not items:
        raise InvlightError("no environment maps given")
    return items


def prefilter_batch(maps: Sequence, outdir, *, format: str = "auto", frame: str = "world",
                    order: int = 2, client=None, scheduler: Optional[str] = None,
                    workers: Optional[int] = None, connect_timeout: float = CONNECT_TIMEOUT,
                    resume: bool = True, progress: Optional[Callable] = None,
                    items_per_task: Optional[int] = None, timings: BatchTimings = BatchTimings()) -> BatchResult:
    """Prefilter every map (RH01 eq 10) on a Dask cluster: ``OUTDIR/<name>.json`` and the summary.

    Parameters
    ----------
    maps : sequence of str or Path
        Environment map files; each writes ``OUTDIR/<file name without suffix>.json``.
    outdir : str or Path
        Output folder (created).
    format, frame : str, keyword-only
        As ``invlight prefilter --format/--frame``.
    order : int, keyword-only
        Highest SH degree L.
    client, scheduler, workers, connect_timeout, resume, progress, items_per_task, timings : keyword-only
        As :func:`fit_batch`.

    Returns
    -------
    BatchResult
    """
    items = prefilter_items(maps, format=format, frame=frame, order=order)
    return run_batch(items, Path(outdir), prefilter_item, kind="prefilter", resume=resume,
                     progress=progress, client=client, scheduler=scheduler, workers=workers,
                     connect_timeout=connect_timeout, standard_errors=False, group_size=items_per_task,
                     timings=timings)

