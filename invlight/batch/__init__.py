"""Batches beyond one process: many fits, or many maps prefiltered, on ``dask.distributed``.

``fit_batch(manifest, outdir)`` fits every row of a manifest (CSV or JSON lines: ``id``,
``images``, ``normals`` and any ``invlight fit`` option) and ``prefilter_batch(maps, outdir)``
prefilters every map, each item on a worker of a Dask cluster (by default a local cluster of
single-threaded worker processes, one per core; ``workers=N``; or ``scheduler="tcp://HOST:PORT"``
for a running one). Every item writes ``OUTDIR/<id>.json`` atomically (the coefficient file of
``invlight fit`` / ``invlight prefilter`` with a ``"batch"`` entry), and ``OUTDIR/summary.parquet``
and ``summary.csv`` have one row per item: ``id``, ``status`` (ok / failed / skipped), ``error``,
``seconds``, the coefficients, standard errors and verdict. A bad item never stops the batch; a
rerun skips the items whose file is already there for the same row.

Modules: ``_manifest`` (rows → :class:`FitItem`), ``_items`` (what a worker runs for one item),
``_tasks`` (for one Dask task: its items, their fits stacked), ``_summary`` (the table), ``_run``
(the cluster, resuming, collecting the records).
"""

from __future__ import annotations

from invlight.batch._items import (
    RECORD_FIELDS,
    STATUSES,
    PrefilterItem,
    compilation_count,
    fit_item,
    prefilter_item,
)
from invlight.batch._manifest import (
    CAPTURE_OPTIONS,
    FIT_OPTIONS,
    NOT_PER_ROW,
    FitItem,
    manifest_items,
    read_manifest,
)
from invlight.batch._run import (
    CONNECT_TIMEOUT,
    BatchResult,
    dask_client,
    default_workers,
    fit_batch,
    items_per_task,
    pin_workers_to_cores,
    task_sizes,
    prefilter_batch,
    prefilter_items,
)
from invlight.batch._summary import SUMMARY_FILES, coefficient_columns, summary_table, write_summary

__all__ = [
    "fit_batch",
    "prefilter_batch",
    "read_manifest",
    "manifest_items",
    "prefilter_items",
    "fit_item",
    "prefilter_item",
    "compilation_count",
    "dask_client",
    "default_workers",
    "pin_workers_to_cores",
    "items_per_task",
    "task_sizes",
    "summary_table",
    "write_summary",
    "coefficient_columns",
    "BatchResult",
    "FitItem",
    "PrefilterItem",
    "FIT_OPTIONS",
    "CAPTURE_OPTIONS",
    "NOT_PER_ROW",
    "RECORD_FIELDS",
    "STATUSES",
    "SUMMARY_FILES",
    "CONNECT_TIMEOUT",
]
