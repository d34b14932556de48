"""What a worker runs for one item: read, fit (or prefilter), publish ``OUTDIR/<id>.json``, report.

Each function returns the item's record (a dict of plain values, see :data:`RECORD_FIELDS`) and
never raises for a bad item: its error becomes the record's one-line ``error``. The item's file
is written atomically and exclusively (:func:`invlight.io.atomic_write`): an item run a second
time, because the worker of its first run died after writing, finds its file and reports it
instead of writing it again.

Workers are long-lived processes, so JAX's compiled programs stay in them from item to item:
each worker compiles once per input shape, not once per item. :func:`compilation_count` counts
the XLA compilations of this process (JAX's ``/jax/core/compile/backend_compile_duration``
monitoring event), and every record says how many happened during its item.
"""

from __future__ import annotations

import contextlib
import contextvars
import os
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

import invlight.fit as fit_package  # the solvers load on first use, in the worker (PEP 562)
from invlight import envmap as envmaps
from invlight.capture import capture_source, image_normals
from invlight.errors import InvlightError, check_choice
from invlight.frames import FRAMES
from invlight.io import read_coefficients, read_envmap, read_fit_inputs, read_normal_map, write_coefficients
from invlight.prefiltering import prefilter

__all__ = [
    "PrefilterItem",
    "RECORD_FIELDS",
    "STATUSES",
    "compilation_count",
    "fit_item",
    "prefilter_item",
    "run_item",
    "task_scope",
    "worker_name",
    "early_record",
    "error_record",
    "read_fit_item",
    "fit_prepared",
    "fit_outcome",
    "PreparedFit",
    "task_normal_map",
    "finished_record",
    "failed_record",
    "output_path",
    "check_prefilter_options",
    "one_line",
]

#: An item's status in its record and in the summary.
STATUSES = ("ok", "failed", "skipped")

#: The fields of a record: ``coefficients`` and ``standard_errors`` are ((L+1)², 3) lists
#: (standard errors and ``verdict`` for fits only), ``compilations`` the XLA compilations the
#: item's worker did while running it, ``worker`` its ``host:pid``.
RECORD_FIELDS = ("id", "status", "error", "seconds", "coefficients", "standard_errors", "verdict",
                 "compilations", "worker", "output")

#: The JAX monitoring event recorded for every XLA compilation (or persistent-cache load).
COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"

_compilations = [0]  # this process's count: one list, shared by every item the process runs
_listening = [False]


def compilation_count() -> int:
    """The number of XLA compilations this process has done since its first item.

    Returns
    -------
    int
        Counted by a JAX monitoring listener installed on the first call.
    """
    if not _listening[0]:
        import jax

        def count(event: str, duration: float, **kwargs) -> None:
            if event == COMPILE_EVENT:
                _compilations[0] += 1

        jax.monitoring.register_event_duration_secs_listener(count)
        _listening[0] = True
    return _compilations[0]


@dataclass(frozen=True)
class PrefilterItem:
    """One environment map of a batch: ``OUTDIR/<id>.json`` from ``path``.

    Attributes
    ----------
    id : str
        The map's file name without its suffix.
    path : str
        The map file.
    format, frame : str
        As ``invlight prefilter --format/--frame``.
    order : int
        Highest SH degree L.
    """

    id: str
    path: str
    format: str = "auto"
    frame: str = "world"
    order: int = 2
    error: Optional[str] = None

    def fingerprint(self) -> dict:
        """What the output depends on, as JSON values (a rerun skips a file recording it)."""
        return {"map": self.path, "format": self.format, "frame": self.frame, "order": self.order}

    def command(self) -> str:
        """The ``invlight prefilter`` command that writes this item's file on its own."""
        import shlex

        return shlex.join(["invlight", "prefilter", self.path, "--format", self.format, "--frame",
                           self.frame, "--order", str(self.order), "-o", f"{self.id}.json"])


def one_line(error: BaseException) -> str:
    """An exception as the one line of a record's ``error``: the library's message for bad
    input, ``<file>: <reason>`` for OS errors, ``<Type>: <message>`` for anything else."""
    if isinstance(error, InvlightError):
        text = str(error)
    elif isinstance(error, OSError) and error.filename is not None:
        text = f"{error.filename}: {error.strerror or error}"
    else:
        text = f"{type(error).__name__}: {error}"
    return " ".join(text.split())


def output_path(outdir, item_id: str) -> Path:
    """``OUTDIR/<id>.json``."""
    return Path(outdir) / f"{item_id}.json"


def worker_name() -> str:
    """This process as a record's ``worker``: ``host:pid``."""
    return f"{socket.gethostname()}:{os.getpid()}"


def failed_record(item_id: str, error: str, *, seconds: float = 0.0, compilations=None) -> dict:
    """The record of an item that failed with the one-line ``error``."""
    return dict.fromkeys(RECORD_FIELDS) | {"id": item_id, "status": "failed", "error": error,
                                           "seconds": float(seconds), "compilations": compilations}


def finished_record(path, fingerprint: dict, *, status: str = "skipped") -> Optional[dict]:
    """The record of ``path`` if it is a valid item file written for ``fingerprint``, else None.

    Parameters
    ----------
    path : Path
        ``OUTDIR/<id>.json``.
    fingerprint : dict
        The item's :meth:`fingerprint`: a file written for another row (the manifest changed)
        does not count.
    status : str, keyword-only
        The record's status (``skipped`` for a rerun, ``ok`` for a second run of one item).
    """
    path = Path(path)
    if not path.is_file():
        return None
    try:
        coeffs, document = read_coefficients(path, with_document=True)
    except InvlightError:
        return None
    batch = document.get("batch")
    if not isinstance(batch, dict) or batch.get("fingerprint") != fingerprint:
        return None
    fit = document.get("fit") or {}
    return dict.fromkeys(RECORD_FIELDS) | {
        "id": batch.get("id", path.stem), "status": status, "seconds": float(batch.get("seconds", 0.0)),
        "coefficients": coeffs.tolist(), "standard_errors": fit.get("standard_errors"),
        "verdict": fit.get("verdict"), "worker": batch.get("worker"), "output": str(path),
        "compilations": None if status == "skipped" else 0,
    }


def _publish(path: Path, coeffs, frame: str, metadata: dict, fingerprint: dict) -> Optional[dict]:
    """Write the item's file exclusively; the existing file's record if an earlier run of the
    same item wrote it first (None when written here)."""
    try:
        write_coefficients(path, coeffs, frame=frame, metadata=metadata, exclusive=True)
    except FileExistsError:
        existing = finished_record(path, fingerprint, status="ok")
        if existing is None:
            raise InvlightError(f"{path}: exists and is not this item's output; remove it") from None
        return existing
    return None


def run_item(item, outdir: str, work, *, start: Optional[float] = None, compiled: Optional[int] = None,
              checked: bool = False) -> dict:
    """What every item does around its own ``work``: resume, time, count compilations, publish
    ``OUTDIR/<id>.json`` exclusively and turn any error into the item's record (never raises).

    ``work()`` returns ``(coeffs, frame, metadata, fields)``: the (9, C) float64 coefficients,
    their frame, the file's metadata (its ``"batch"`` entry started with the item's id), and the
    record's own fields; the seconds, fingerprint and worker are added here. ``start`` (a
    ``time.perf_counter()``) and ``compiled`` (a :func:`compilation_count`) date the item's
    seconds and compilations from earlier than this call; ``checked``: :func:`early_record` of
    the item was already None.
    """
    start = time.perf_counter() if start is None else start
    compiled = compilation_count() if compiled is None else compiled
    path = output_path(outdir, item.id)
    try:
        done = None if checked else early_record(item, outdir, compiled)
        if done is not None:
            return done
        coeffs, frame, metadata, fields = work()
        seconds = time.perf_counter() - start
        metadata["batch"].update(fingerprint=item.fingerprint(), seconds=seconds, worker=worker_name())
        existing = _publish(path, coeffs, frame, metadata, item.fingerprint())
        if existing is not None:
            return existing | {"compilations": compilation_count() - compiled}
        return dict.fromkeys(RECORD_FIELDS) | {
            "id": item.id, "status": "ok", "seconds": seconds, "coefficients": coeffs.tolist(), **fields,
            "compilations": compilation_count() - compiled, "worker": worker_name(), "output": str(path),
        }
    except Exception as error:  # a bad item never stops the batch: its error is its record
        return error_record(item, error, start, compiled)


def error_record(item, error: BaseException, start: float, compiled: int) -> dict:
    """The failed record of an item that raised ``error``: its one line, the seconds since
    ``start`` (a ``time.perf_counter()``), the compilations since ``compiled``, this worker."""
    return failed_record(item.id, one_line(error), seconds=time.perf_counter() - start,
                         compilations=compilation_count() - compiled) | {"worker": worker_name()}


def early_record(item, outdir: str, compiled: int) -> Optional[dict]:
    """The record of an item that needs no work: the file an earlier run of it wrote (then its
    worker died) as an ``ok`` record; None otherwise. Raises the row's own error (``item.error``).
    ``compiled``: :func:`compilation_count` when the item started."""
    if item.error is not None:
        raise InvlightError(item.error)
    done = finished_record(output_path(outdir, item.id), item.fingerprint(), status="ok")
    return None if done is None else done | {"compilations": compilation_count() - compiled}


@dataclass(frozen=True)
class PreparedFit:
    """A fit item read and checked (:func:`read_fit_item`), not yet fitted.

    Attributes
    ----------
    inputs : invlight.io.FitInputs
    options : dict
        The :func:`invlight.fit.fit_lighting` options left (robust, ridge, ...).
    frame : str
        The output's frame.
    transfer : array or None
        The rows' transfer vectors (a mesh with cast shadows), else None.
    source : dict
        The coefficient file's ``"source"`` entry, without the images and encodings.
    """

    inputs: object
    options: dict
    frame: str
    transfer: object
    source: dict


def read_fit_item(item) -> PreparedFit:
    """Read and check one manifest row's inputs, as ``invlight fit`` does (raises on bad input)."""
    options = item.fit_arguments()
    frame = options.pop("frame", "world")
    images, normals, transfer, label = list(item.images), item.normals, None, "the normal map"
    source = {"normals": item.normals}
    if item.mesh is not None:  # as `invlight fit IMAGES --mesh MESH --cameras FILE`
        capture = item.capture_arguments()
        images, normals, transfer, *_ = image_normals(images, item.mesh, item.cameras, **capture)
        label, source = f"the normals of {item.mesh}", capture_source(item.mesh, item.cameras, **capture)
    inputs = read_fit_inputs(images, normals, mask=options.pop("mask", None), albedo=options.pop("albedo", None),
                             colorspace=options.pop("colorspace", "auto"), clip_level=options.pop("clip_level", None),
                             normals_label=label, read_normals=task_normal_map)
    return PreparedFit(inputs, options, frame, transfer, source)


def fit_groups(options: dict) -> dict:
    """A row's fit options (``robust``, ``robust_scale``, ``ridge``, ``nonnegative``, as the
    manifest names them) as :func:`invlight.fit.fit_lighting`'s ``loss`` and ``priors``."""
    loss = fit_package.loss_named(options.get("robust", "none"), options.get("robust_scale"))
    priors = (((fit_package.Ridge(options["ridge"]),) if options.get("ridge") else ())
              + ((fit_package.NonNegative(),) if options.get("nonnegative") else ()))
    return {"loss": loss, "priors": priors}


def fit_prepared(prepared: PreparedFit):
    """:func:`invlight.fit.fit_lighting` of one prepared item: its FitResult."""
    inputs = prepared.inputs
    return fit_package.fit_lighting(
        inputs.images, inputs.normals, mask=inputs.mask,
        albedo=fit_package.Albedo(inputs.albedo, known=inputs.albedo_known), saturated=inputs.saturated,
        select=fit_package.Selection(clip_level=inputs.clip_level if inputs.saturated is not None else None),
        visibility=prepared.transfer, **fit_groups(prepared.options))


def manifest_hints(item) -> "fit_package.Hints":
    """The verdict's remedies in a manifest's vocabulary: its columns (``robust`` = huber, ...)."""
    shadows = item.mesh is not None and item.capture_arguments()["shadow_samples"] is None
    return fit_package.Hints(robust="the column robust = huber or cauchy", nonnegative="the column nonnegative = true",
                             shadows="the column shadows = true" if shadows else None)


def fit_outcome(item, prepared: PreparedFit, result) -> tuple:
    """``(coeffs, frame, metadata, fields)`` of a fitted item (``work()`` of :func:`run_item`);
    raises for a failed fit or images with no signal, as ``invlight fit`` does."""
    if not bool(np.asarray(result.success)):
        raise InvlightError(f"fit failed: {result.message}")
    statistics = result.statistics(manifest_hints(item))
    if not result.has_signal:  # as `invlight fit`: all-black images are an error, not a lighting
        raise InvlightError(f"{item.images[0]}{' ...' if len(item.images) > 1 else ''}: {statistics['verdict']}")
    inputs = prepared.inputs
    metadata = {
        "fit": statistics,
        "source": {"images": [str(p) for p in inputs.paths], **prepared.source,
                   "encodings": sorted(set(inputs.encodings))},
        "command": item.command(),
        "batch": {"id": item.id, "row": item.row},
    }
    fields = {"standard_errors": statistics["standard_errors"], "verdict": statistics["verdict"]}
    return np.asarray(result.coeffs, np.float64), prepared.frame, metadata, fields


def fit_item(item, outdir: str) -> dict:
    """Fit one manifest row and write ``OUTDIR/<id>.json``; its record (never raises).

    Parameters
    ----------
    item : FitItem
        The row (:func:`invlight.batch.read_manifest`).
    outdir : str
        The batch's output folder.

    Returns
    -------
    dict
        The record (:data:`RECORD_FIELDS`).
    """

    def work():
        prepared = read_fit_item(item)
        return fit_outcome(item, prepared, fit_prepared(prepared))

    return run_item(item, outdir, work)


def prefilter_item(item: PrefilterItem, outdir: str) -> dict:
    """Prefilter one environment map (RH01 eq 10) into ``OUTDIR/<id>.json``; its record.

    Parameters
    ----------
    item : PrefilterItem
    outdir : str
        The batch's output folder.

    Returns
    -------
    dict
        The record (:data:`RECORD_FIELDS`; no standard errors or verdict).
    """

    def work():
        image, map_format = read_envmap(item.path, format=item.format)
        coeffs = np.asarray(prefilter(image, format=map_format, frame=item.frame, order=item.order), np.float64)
        if not np.all(np.isfinite(coeffs)):
            raise InvlightError(f"{item.path}: prefiltering gave NaN or Inf coefficients")
        metadata = {
            "source": item.path, "command": item.command(), "envmap_format": map_format,
            "envmap_shape": list(image.shape[:2]), "sh_order": item.order,
            "batch": {"id": item.id},
        }
        return coeffs, item.frame, metadata, {}

    return run_item(item, outdir, work)


#: The normal maps read so far by the task running in this thread (:func:`task_scope`), by file
#: identity; None outside a task.
_task_normal_maps: contextvars.ContextVar = contextvars.ContextVar("invlight_task_normal_maps", default=None)


def task_normal_map(path: Path) -> np.ndarray:
    """:func:`invlight.io.read_normal_map` of ``path``, read once per Dask task of a batch.

    Inside :func:`task_scope` a map that several items of the task name (one normal map for
    every frame of a video) is read and checked once, then handed to the others read-only;
    outside a task, read every time. A file is the same file while its device, inode, size and
    modification time (ns) are: one rewritten between two items is read again (unless rewritten
    in place to the same size within the file system's timestamp granularity).
    """
    maps = _task_normal_maps.get()
    if maps is None:
        return read_normal_map(path)
    try:
        status = os.stat(path)
    except OSError:
        return read_normal_map(path)  # its own error, naming the file
    key = (os.path.abspath(path), status.st_dev, status.st_ino, status.st_size, status.st_mtime_ns)
    if key not in maps:
        array = read_normal_map(path)
        array.flags.writeable = False
        maps.clear()  # a task's items share one map or none: keep the last only
        maps[key] = array
    return maps[key]


@contextlib.contextmanager
def task_scope():
    """While the block runs, :func:`task_normal_map` reads a map the items share once (one
    Dask task: :func:`invlight.batch._tasks.run_items`)."""
    token = _task_normal_maps.set({})
    try:
        yield
    finally:
        _task_normal_maps.reset(token)


def check_prefilter_options(format: str, frame: str, order: int) -> None:
    """The batch's --format, --frame and --order, checked before any map is read."""
    if format != "auto":
        envmaps.check_format(format, name="format")
    check_choice("frame", frame, tuple(FRAMES))
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 0:
        raise InvlightError(f"order must be a non-negative integer; got {order!r}")
