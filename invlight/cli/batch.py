"""``invlight batch fit MANIFEST -o OUTDIR`` and ``invlight batch prefilter MAPS... -o OUTDIR``:
many items on ``dask.distributed`` (:mod:`invlight.batch`), a progress bar over the items."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import List, Optional

import typer

import invlight as il
from invlight.cli._common import Group, Typer, app, fail, run_command, stderr
from invlight.errors import InvlightError
from invlight.cli._options import FRAME_NAMES, MAP_FORMATS, check_frame, check_map_format, listing
from invlight.vocabulary import BATCH_CAPTURE_COLUMNS, BATCH_FIT_COLUMNS, CONNECT_TIMEOUT

batch_app = Typer(
    name="batch",
    help="Many fits or maps at once on a Dask cluster (local worker processes by default): one "
    "coefficient file per item, summary.parquet and summary.csv.",
    no_args_is_help=True,
    cls=Group,
)
app.add_typer(batch_app, name="batch")

_WORKERS_HELP = ("Worker processes of the local cluster (default: one per core). Not with "
                 "--scheduler.")
_SCHEDULER_HELP = ("Run on an existing Dask cluster, tcp://HOST:PORT (its workers must import "
                   "invlight and see the same paths).")
_TIMEOUT_HELP = "Seconds to wait for --scheduler before giving up."
_RESUME_HELP = "Skip items whose OUTDIR/<id>.json was already written for the same row."


def _progress():
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    # The count is in the description, set with the first item (MofNCompleteColumn would show
    # "0/None" before it); on a terminal only: elsewhere a transient bar leaves a blank line.
    return Progress(TextColumn("items"), BarColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
                    TimeRemainingColumn(), console=stderr(), transient=True, disable=not stderr().is_terminal)


def _run(run) -> None:
    """Run ``run(progress)`` under a progress bar; report, and exit 1 when an item failed."""
    # Dask logs a worker's death, restarts and retries as warnings: the batch handles them, and
    # the summary records what happened to each item.
    logging.getLogger("distributed").setLevel(logging.CRITICAL)
    with _progress() as bar:
        task = bar.add_task("", total=None)

        def progress(done, total, record):
            bar.update(task, completed=done, total=total, description=f"{done}/{total} {record['id']}: {record['status']}")

        result = run(progress)
    ok, skipped, failed = (result.count(status) for status in ("ok", "skipped", "failed"))
    stderr().print(f"{ok} ok, {skipped} skipped, {failed} failed; wrote {result.summary[0]} and "
                   f"{result.summary[1].name}", markup=False, highlight=False)
    if failed:
        first = result.failed[0]
        fail(f"{failed} of {len(result.records)} items failed (first: {first['id']}: {first['error']}); "
             f"see {result.summary[1]}")


@batch_app.command("fit")
@run_command
def fit(
    manifest: Path = typer.Argument(..., help="CSV (header row) or JSON lines (.jsonl): one row per "
                                    "fit with id, images (a folder or files, ';'-separated in CSV), "
                                    "normals (or mesh and cameras, as fit --mesh --cameras) and any "
                                    "`invlight fit` option by name "
                                    f"({', '.join([*BATCH_FIT_COLUMNS, *BATCH_CAPTURE_COLUMNS])})."),
    output: Path = typer.Option(..., "--output", "-o", help="Output folder: <id>.json per item, "
                                "summary.parquet, summary.csv."),
    workers: Optional[int] = typer.Option(None, "--workers", help=_WORKERS_HELP),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help=_SCHEDULER_HELP),
    connect_timeout: float = typer.Option(CONNECT_TIMEOUT, "--connect-timeout", help=_TIMEOUT_HELP),
    resume: bool = typer.Option(True, "--resume/--no-resume", help=_RESUME_HELP),
) -> None:
    """Fit the lighting of every manifest row; exit 1 when an item failed (its error is in the summary)."""
    items = il.batch.read_manifest(manifest)  # a bad manifest fails before a cluster starts
    _run(lambda progress: il.batch.fit_batch(items, output, workers=workers, scheduler=scheduler,
                                             connect_timeout=connect_timeout, resume=resume,
                                             progress=progress))


@batch_app.command("prefilter")
@run_command
def prefilter(
    maps: List[Path] = typer.Argument(..., help="Environment maps; each writes OUTDIR/<file name "
                                      "without suffix>.json."),
    output: Path = typer.Option(..., "--output", "-o", help="Output folder."),
    format: str = typer.Option("auto", "--format", "-f", help=f"Map layout: {listing(MAP_FORMATS)}."),
    frame: str = typer.Option("world", "--frame", help=f"Frame of the coefficients: {listing(FRAME_NAMES)}."),
    order: int = typer.Option(2, "--order", help="Highest SH degree L ((L+1)² coefficients)."),
    workers: Optional[int] = typer.Option(None, "--workers", help=_WORKERS_HELP),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help=_SCHEDULER_HELP),
    connect_timeout: float = typer.Option(CONNECT_TIMEOUT, "--connect-timeout", help=_TIMEOUT_HELP),
    resume: bool = typer.Option(True, "--resume/--no-resume", help=_RESUME_HELP),
) -> None:
    """Prefilter every map into SH coefficients (RH01 eq 10); exit 1 when a map failed."""
    check_map_format("--format", format)
    check_frame("--frame", frame)
    if order < 0:
        raise InvlightError(f"--order must be a non-negative integer; got {order}")
    items = il.batch.prefilter_items(maps, format=format, frame=frame, order=order)
    _run(lambda progress: il.batch.prefilter_batch([item.path for item in items], output, format=format,
                                                   frame=frame, order=order, workers=workers,
                                                   scheduler=scheduler, connect_timeout=connect_timeout,
                                                   resume=resume, progress=progress))
