"""``invlight synth``: write a synthetic dataset (images, normals, truth) that ``invlight fit`` reads."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

import invlight as il
from invlight.cli._common import app, run_command, stderr, stdout
from invlight.cli._options import check_choice, check_map_format, listing, MAP_FORMATS
from invlight.errors import InvlightError
from invlight.vocabulary import RECIPES, RENDERERS


@app.command()
@run_command
def synth(
    recipe: str = typer.Argument(..., help=f"{listing(RECIPES)} (see data_synth/README.md)."),
    output: Path = typer.Option(..., "--output", "-o", help="Dataset folder to create."),
    seed: int = typer.Option(0, "--seed", help="Seed of every random choice (same seed, same bytes)."),
    size: Optional[int] = typer.Option(None, "--size", help="Image width and height in pixels (default per recipe)."),
    envmap: Optional[Path] = typer.Option(None, "--envmap", help="Environment map to light with (default: the bundled "
                                          "128x64 CC0 Venice Sunset)."),
    format: str = typer.Option("auto", "--format", "-f", help=f"Layout of --envmap: auto (from the file), {listing(MAP_FORMATS[1:])}."),
    renderer: str = typer.Option("brute-force", "--renderer", help="; ".join(f"{name}: {what}" for name, what in RENDERERS.items()) + "."),
    force: bool = typer.Option(False, "--force", help="Replace an existing dataset folder."),
) -> None:
    """Render a dataset of RECIPE by brute force from a full environment map, with its truth."""
    import numpy as np
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn


    check_choice("recipe", recipe, RECIPES)
    check_map_format("--format", format)
    if seed < 0:
        raise InvlightError(f"--seed must be >= 0; got {seed}")
    with Progress(TextColumn(f"{recipe}: brute-force irradiance"), BarColumn(),
                  TextColumn("{task.description}"), TimeElapsedColumn(),
                  console=stderr(), transient=True, disable=not stderr().is_terminal) as bar:
        task = bar.add_task("", total=None)
        directory = il.synth.generate(
            recipe, output, seed=seed, size=size, envmap=envmap, envmap_format=format, renderer=renderer, overwrite=force,
            progress=lambda done, total: bar.update(task, completed=done, total=total,
                                                   description=f"{done:,}/{total:,} normals"))
    coeffs, document = il.io.read_coefficients(directory / "truth.json", with_document=True)
    files = document["files"]
    stdout().print(f"wrote {directory}: {len(files['images'])} image(s) ({document['image_format']}), "
                   f"normals {tuple(document['normals_shape'])}" + (", mask.png" if "mask" in files else ""),
                   soft_wrap=True)
    stdout().print(f"truth L00 (RGB) = {np.array2string(coeffs[0], precision=4)}; "
                   f"envmap {document['envmap']['name']} ({document['envmap']['format']})", soft_wrap=True)
