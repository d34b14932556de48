"""The summary table of a batch: ``summary.parquet`` (pyarrow) and ``summary.csv``, one row per item."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

import numpy as np

from invlight.io import atomic_write
from invlight.sh import sh_degree_order

__all__ = ["SUMMARY_FILES", "coefficient_columns", "summary_table", "write_summary"]

#: The two files a batch writes beside its items.
SUMMARY_FILES = ("summary.parquet", "summary.csv")

_CHANNELS = "RGB"


def coefficient_columns(count: int = 9, *, prefix: str = "") -> list[str]:
    """Column names of ``count`` coefficients × 3 channels: ``L00_R, L00_G, ..., L22_B``.

    Parameters
    ----------
    count : int
        (L+1)² coefficients, in the order of docs/conventions.md (``L1-1`` is l = 1, m = −1).
    prefix : str, keyword-only
        ``"se_"`` for the standard errors.
    """
    names = []
    for k in range(count):
        degree, order = sh_degree_order(k)
        names += [f"{prefix}L{degree}{order}_{channel}" for channel in _CHANNELS]
    return names


def summary_table(records: Sequence[dict], *, standard_errors: bool = True):
    """The ``pyarrow.Table`` of ``records``: ``id``, ``status``, ``error``, ``seconds``, the
    coefficients, (for fits) their standard errors and the verdict, then ``compilations`` and
    ``worker``. A failed item has nulls where its numbers would be."""
    import pyarrow as pa

    count = max((len(r["coefficients"]) for r in records if r.get("coefficients")), default=9)
    columns: dict[str, list] = {
        "id": [r["id"] for r in records],
        "status": [r["status"] for r in records],
        "error": [r.get("error") for r in records],
        "seconds": [r.get("seconds") for r in records],
    }
    types = {"id": pa.string(), "status": pa.string(), "error": pa.string(), "seconds": pa.float64()}
    fields = [("coefficients", "")] + ([("standard_errors", "se_")] if standard_errors else [])
    for key, prefix in fields:
        values = np.full((len(records), count * 3), np.nan)
        present = np.zeros(len(records), bool)
        for index, record in enumerate(records):
            if record.get(key) is not None and len(record[key]) == count:
                values[index] = np.asarray(record[key], np.float64).reshape(-1)
                present[index] = True
        for column, name in enumerate(coefficient_columns(count, prefix=prefix)):
            columns[name] = pa.array(values[:, column], mask=~present)
            types[name] = pa.float64()
    if standard_errors:
        columns["verdict"] = [r.get("verdict") for r in records]
        types["verdict"] = pa.string()
    columns["compilations"] = [r.get("compilations") for r in records]
    types["compilations"] = pa.int64()
    columns["worker"] = [r.get("worker") for r in records]
    types["worker"] = pa.string()
    return pa.table({name: pa.array(values, type=types[name]) if isinstance(values, list) else values
                     for name, values in columns.items()})


def write_summary(outdir, records: Sequence[dict], *, standard_errors: bool = True) -> list[Path]:
    """Write ``OUTDIR/summary.parquet`` and ``OUTDIR/summary.csv`` atomically.

    Parameters
    ----------
    outdir : str or Path
    records : sequence of dict
        One record per item, in manifest order.
    standard_errors : bool, keyword-only
        Whether the items are fits (standard errors and verdict columns).

    Returns
    -------
    list of Path
        The two files.
    """
    import pyarrow.csv as pa_csv
    import pyarrow.parquet as pq

    table = summary_table(records, standard_errors=standard_errors)
    parquet, text = io.BytesIO(), io.BytesIO()
    pq.write_table(table, parquet)
    pa_csv.write_csv(table, text)
    outdir = Path(outdir)
    return [atomic_write(outdir / SUMMARY_FILES[0], parquet.getvalue()),
            atomic_write(outdir / SUMMARY_FILES[1], text.getvalue())]
