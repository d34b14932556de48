"""Pieces shared by the commands that start from a capture (``invlight normals``, ``invlight
fit --mesh``): the mesh argument, the ray-casting progress bar, the image-size check."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

from invlight import geometry
from invlight.capture import camera_label
from invlight.cli._common import stderr
from invlight.errors import InvlightError
from invlight.io import image_size

__all__ = ["load_mesh_argument", "ray_casting_progress", "check_image_sizes"]


def load_mesh_argument(text: str):
    """A mesh file, or a primitive name (icosphere, box, ...) when no such file exists."""
    if Path(text).exists() or text not in geometry.PRIMITIVES:
        return geometry.load_mesh(Path(text))
    return geometry.primitive(text)


def ray_casting_progress():
    """A progress bar over cameras on stderr (shown on a terminal only, gone when done)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    return Progress(TextColumn("ray casting"), BarColumn(),
                    TextColumn("{task.completed}/{task.total} cameras"), TimeElapsedColumn(),
                    TimeRemainingColumn(), console=stderr, transient=True,
                    disable=not stderr.is_terminal)


def check_image_sizes(paths: Sequence[Path], indices: Sequence[int], cameras,
                      camera_file: Path) -> None:
    """Each image ``paths[i]`` has the size of its camera ``cameras[indices[i]]`` (a (name,
    camera) pair); else one line naming the image, both sizes and the camera."""
    for path, index in zip(paths, indices):
        name, camera = cameras[index]
        width, height = image_size(path)
        if (width, height) != (camera.width, camera.height):
            raise InvlightError(f"{path}: image is {width}x{height} but its camera "
                                f"({camera_label(index, name)} in {camera_file}) is "
                                f"{camera.width}x{camera.height}")
