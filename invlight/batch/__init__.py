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
(the cluster, resuming, collecting the records). The public names are listed once, in
``__init__.pyi``, and load on first use (the command line imports this package at start-up:
it loads neither Dask nor the fit).
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)
