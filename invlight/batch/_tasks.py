"""What one Dask task of a batch runs (:func:`run_items`): a group of items, a normal map they
share read once, and their fits that share a normal map, an image size and options stacked:
fitted :data:`STACK_SIZE` at a time in one ``fit_lighting(..., per_image=True)`` call.

Why. In a batch item, ``fit_lighting`` of one 256 × 256 image costs more than its program does
on inputs already in cache: 3.3 ms per item in a loop of items (read, fit, write; one core,
XLA's worker flags), against 1.5 ms for the same call repeated on the same arrays. A stack of 8
costs 15.8 ms a call in the same loop (1.98 ms per item) against 13.8 ms repeated, so stacking
saves that difference per item (the Python side, the input copies and the fresh memory of one
call, paid once per stack) rather than compute. Measured (2026-12-25, AMD EPYC, one core, in one
process, 48 items read from EXR files, each written): a whole item 10.2 ms with
:func:`~invlight.batch.fit_item` one by one, 7.9 ms in tasks of 8, 7.7 in tasks of 16; a task
of 1, padded to 8, 23.4 ms. In ``benchmarks/bench_batch.py`` (200 items on 2 pinned workers,
medians of 9 pairs, five runs) the workers' CPU per item is 8.5–9.9 ms against the loop's
10.5–12.6 (11.3 against 11.5 without stacking), and the batch 2.04–2.24 × the plain loop
(1.64–1.87 × without stacking, the same morning).

Same results. A stacked item's fit is the same program vmapped over the stack's images: its
coefficients and standard errors equal the item's own fit to float32 rounding, its verdict and
pixel count exactly (``tests/test_batch.py``; bitwise at 256 × 256 where checked), and it keeps
its own record, its own error and its own file. A stack that raises (one image making the fit
refuse the inputs) is fitted again one item at a time, so each item gets its own error.

One compiled program. Every stack has :data:`STACK_SIZE` images: a shorter one (a task's last
items) is padded with copies of its last image, whose results are dropped. So a worker compiles
one program per input shape, as unstacked fits did (one compile per shape per worker, not per
item, issue 14), and fit batches group items in tasks of a multiple of :data:`STACK_SIZE`
(:func:`invlight.batch.items_per_task`).

What is stacked: a row with one image (no mesh: a mesh's transfer vectors are per view), no
mask (a file's or an alpha channel's), no saturated pixel, a single number for the albedo (or
none), of at most :data:`STACK_PIXELS` pixels, and no option other than ``ridge`` (and those
of the reading and the output: ``colorspace``, ``clip``, ``frame``); the rest, robust losses
and the non-negativity prior among them, is fitted one by one, as before.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Optional

import numpy as np

import invlight.fit as fit_package
from invlight.batch._items import (
    PreparedFit,
    compilation_count,
    early_record,
    error_record,
    fit_item,
    fit_groups,
    fit_outcome,
    fit_prepared,
    read_fit_item,
    run_item,
    task_scope,
)

__all__ = ["STACK_SIZE", "STACK_PIXELS", "run_items", "fit_items", "stack_key"]

#: Images per stacked fit (on one core, 256 × 256 items, reading, fitting and the statistics:
#: 6.3 ms per item alone, 5.3 in stacks of 4, 4.4 in stacks of 8, no less in 12 or 16).
STACK_SIZE = 8

#: The largest image (H × W) stacked. What stacking saves is a cost per call (measured at
#: 256 × 256), which a larger image's own fit outweighs, while a stack holds :data:`STACK_SIZE`
#: images at once (25 MB of float32 pixels at 512 × 512). Not measured beyond 256 × 256.
STACK_PIXELS = 512 * 512

#: The fit_lighting options a stacked row may set (those of the reading and the output are
#: taken by :func:`invlight.batch._items.read_fit_item`, not left in ``PreparedFit.options``).
STACK_OPTIONS = frozenset({"ridge"})


def run_items(function, items, outdir: str) -> list:
    """``function(item, outdir)`` for each item of a group run as one Dask task: their records.

    Grouping spares each item the scheduling of a task of its own (measured on 2 cores: about
    10 ms of CPU per task in the worker's event loop, the scheduler and the client, against
    about 50 ms for a 256 × 256 fit). Each item still publishes its own file and record. A
    normal map shared by the group's fits is read once (:func:`~invlight.batch._items.
    task_normal_map`: on 256 × 256 fits, ~1 ms of a ~10 ms item), and with
    :func:`~invlight.batch.fit_item` the fits that share it, an image size and options are
    fitted :data:`STACK_SIZE` at a time (:func:`fit_items`).
    """
    with task_scope():
        if function is fit_item:
            return fit_items(items, outdir)
        return [function(item, outdir) for item in items]


@dataclass(frozen=True)
class _Waiting:
    """A read item waiting for its stack: its place in the task, inputs, and what it cost."""

    index: int
    item: object
    prepared: PreparedFit
    seconds: float
    compilations: int


def stack_key(item, prepared: PreparedFit) -> Optional[tuple]:
    """What items must share to be fitted in one stack, or None for an item fitted alone.

    The key holds the normal map itself (the one array the task's items that name the same file
    get, :func:`invlight.batch._items.task_normal_map`), the images' shape and dtype, the albedo
    and the options.
    """
    inputs = prepared.inputs
    images = inputs.images
    if (item.mesh is not None or prepared.transfer is not None or images.shape[0] != 1
            or inputs.normals.ndim != 3 or images.shape[1] * images.shape[2] > STACK_PIXELS or inputs.mask is not None
            or inputs.saturated is not None or np.ndim(inputs.albedo) != 0
            or not set(prepared.options) <= STACK_OPTIONS):
        return None
    return (id(inputs.normals), images.shape, images.dtype.str, float(inputs.albedo), bool(inputs.albedo_known),
            tuple(sorted(prepared.options.items())))


def fit_items(items, outdir: str) -> list:
    """The records of one task's fit items, in order: each read first, then those with a
    :func:`stack_key` fitted in stacks of :data:`STACK_SIZE` (module docstring), the others one
    by one, as :func:`fit_item` fits them.

    Never raises; each item publishes its own ``OUTDIR/<id>.json`` and record, its ``seconds``
    its own reading and finishing plus its share of its stack's fit, its ``compilations`` those
    of its reading (and the stack's, for the stack's first item).
    """
    records: list = [None] * len(items)
    stacks: dict = {}  # key -> the items read for it, in task order
    for index, item in enumerate(items):
        start, compiled = time.perf_counter(), compilation_count()
        try:
            done = early_record(item, outdir, compiled)
            if done is not None:
                records[index] = done
                continue
            prepared = read_fit_item(item)
        except Exception as error:  # as run_item: the item's error is its record
            records[index] = error_record(item, error, start, compiled)
            continue
        key = stack_key(item, prepared)
        if key is None:
            records[index] = run_item(item, outdir, lambda item=item, prepared=prepared: fit_outcome(
                item, prepared, fit_prepared(prepared)), start=start, compiled=compiled, checked=True)
            continue
        waiting = stacks.setdefault(key, [])
        waiting.append(_Waiting(index, item, prepared, time.perf_counter() - start, compilation_count() - compiled))
        if len(waiting) == STACK_SIZE:
            _fit_stack(stacks.pop(key), records, outdir)
    for waiting in stacks.values():
        _fit_stack(waiting, records, outdir)
    return records


def _fit_stack(waiting: list, records: list, outdir: str) -> None:
    """Fit ``waiting`` (1 to :data:`STACK_SIZE` items of one key) in one call, padded to
    :data:`STACK_SIZE` images, and publish each item's record in ``records``."""
    start, compiled = time.perf_counter(), compilation_count()
    first = waiting[0].prepared.inputs
    images = [entry.prepared.inputs.images for entry in waiting]
    images += images[-1:] * (STACK_SIZE - len(images))  # one compiled shape; results dropped
    try:
        result = fit_package.fit_lighting(np.concatenate(images), first.normals,
                                          albedo=fit_package.Albedo(first.albedo, known=first.albedo_known),
                                          per_image=True, **fit_groups(waiting[0].prepared.options))
    except Exception:  # one image refused: each item alone, with its own error
        result = None
    share = (time.perf_counter() - start) / len(waiting)
    stack_compilations = compilation_count() - compiled
    for position, entry in enumerate(waiting):

        def work(entry=entry, position=position):
            if result is None:
                return fit_outcome(entry.item, entry.prepared, fit_prepared(entry.prepared))
            return fit_outcome(entry.item, entry.prepared, result[position])

        spent = entry.compilations + (stack_compilations if position == 0 else 0)
        records[entry.index] = run_item(entry.item, outdir, work, start=time.perf_counter() - entry.seconds - share,
                                         compiled=compilation_count() - spent, checked=True)
