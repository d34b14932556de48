"""``invlight export`` / ``invlight import``: coefficient files to and from other tools' files."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

import invlight as il
from invlight.cli._common import app, option_values, run_command, stderr
from invlight.cli._options import check_frame, FRAME_NAMES, listing
from invlight.errors import InvlightError
from invlight.vocabulary import IMPORT_SOURCES, TARGETS

_TARGET_HELP = "; ".join(f"{name}: {spec.description} ({'/'.join(spec.suffixes)})"
                         for name, spec in TARGETS.items())


@app.command("export")
@run_command
def export_command(
    coeffs: Path = typer.Argument(..., help="Coefficient file (.json or .npy, order 2)."),
    to: str = typer.Option(..., "--to", help=f"Target tool: {listing(TARGETS)}."),
    output: Path = typer.Option(..., "--output", "-o", help="File to write; its suffix picks the kind. " + _TARGET_HELP),
    frame: Optional[str] = typer.Option(
        None, "--frame", help=f"Write in this frame instead of the tool's own: {listing(FRAME_NAMES)}."
    ),
) -> None:
    """Write COEFFS as a file of another tool (three.js, Babylon.js, glTF, Filament, Unity, AR, shaders)."""
    with option_values():
        spec = il.interop.check_target(to, option="--to")
    if frame is not None:
        check_frame("--frame", frame)
    if output.suffix.lower() not in spec.suffixes:
        raise InvlightError(f"-o {output}: a {to} file ends in {' or '.join(spec.suffixes)}")
    world, lights = il.interop.world_lighting(coeffs)
    light = il.interop.strongest_light(lights) if to in il.interop.MAIN_LIGHT_KEYS else None
    il.interop.export_lighting(output, world, target=to, frame=frame, light=light)
    carried = f", main light of {len(lights)}" if light is not None else ""
    stderr().print(f"wrote {output} ({spec.description}, frame {frame or spec.frame}{carried})")


@app.command("import")
@run_command
def import_command(
    file: Path = typer.Argument(..., help="A file of another tool."),
    source: Optional[str] = typer.Option(
        None, "--from", help=f"The tool that wrote FILE: {listing(IMPORT_SOURCES)}. Default: the tool the file "
        "names (its \"tool\", the glTF extension, Filament's sh.txt lines); needed for a bare list of numbers."),
    output: Path = typer.Option(..., "--output", "-o", help="Coefficient file to write (.json or .npy), world frame."),
) -> None:
    """Read another tool's lighting FILE back into an invlight coefficient file (world frame)."""
    if source is not None:
        with option_values():
            il.interop.check_target(source, option="--from", importing=True)
    else:
        file = il.io.check_readable(file, "a lighting file of another tool")
        source = il.interop.detect_source(file, file.read_bytes())
    coeffs, light = il.interop.import_lighting(file, source=source, with_light=True)
    metadata = None
    if output.suffix.lower() == ".json":
        metadata = {"source": str(file), "tool": source,
                    "command": f"invlight import {file} --from {source} -o {output}"}
        if light is not None:  # docs/conventions.md "Coefficient files": the lights entry, world frame
            metadata["lights"] = [{"type": "directional", "direction": light["direction"].tolist(),
                                   "intensity": light["intensity"].tolist()}]
    il.io.write_coefficients(output, coeffs, frame="world", metadata=metadata)
    stderr().print(f"wrote {output} (read as {source}: {TARGETS[source].description})", markup=False,
                   highlight=False, soft_wrap=True)

