"""Pieces shared by the commands that start from a capture (``invlight normals``, ``invlight
fit --mesh``): the ray-casting progress bar. Reading the mesh argument and checking image
sizes are the library's (:func:`invlight.geometry.load_mesh_or_primitive`,
:func:`invlight.capture.check_image_sizes`), shared with batch manifests."""

from __future__ import annotations

from invlight.cli._common import stderr

__all__ = ["ray_casting_progress", "stage_progress"]


def ray_casting_progress():
    """A progress bar over cameras on stderr (shown on a terminal only, gone when done)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(TextColumn("ray casting"), BarColumn(),
                    TextColumn("{task.completed}/{task.total} {task.description}"), TimeElapsedColumn(),
                    TimeRemainingColumn(), console=stderr(), transient=True,
                    disable=not stderr().is_terminal)


def stage_progress(bar):
    """A ``progress(stage, done, total)`` callback (:func:`invlight.capture.image_normals`)
    showing each stage as a task of ``bar``: "cameras" for the normals, "shadows"."""
    tasks: dict = {}

    def update(stage: str, done: int, total: int) -> None:
        if stage not in tasks:
            tasks[stage] = bar.add_task("cameras" if stage == "normals" else stage, total=total)
        bar.update(tasks[stage], completed=done)

    return update
