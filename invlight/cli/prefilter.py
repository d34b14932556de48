"""``invlight prefilter``: an environment map → its SH lighting coefficients (RH01 eq 10)."""

from __future__ import annotations

import shlex
from pathlib import Path
from typing import Optional

import typer

import invlight as il
from invlight.cli._common import UsageError, app, option_values, run_command, stderr, stdout
from invlight.cli._progress import ProgressReport
from invlight.cli._options import check_frame, check_map_format, FRAME_HELP, listing, MAP_FORMATS
from invlight.errors import InvlightError


def _parse_size(text: str) -> tuple[int, int]:
    """'64x32' (width × height, as image sizes are usually written) → (H, W) = (32, 64)."""
    try:
        width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise UsageError(
            f"--irradiance-size must be WIDTHxHEIGHT, e.g. 64x32; got {text!r}"
        ) from None
    if width < 1 or height < 1:
        raise UsageError(f"--irradiance-size must be positive; got {text!r}")
    return height, width


@app.command()
@run_command
def prefilter(
    envmap: Path = typer.Argument(..., help="Environment map (.exr, .hdr, .pfm, .png, ...)."),
    format: str = typer.Option(
        "auto",
        "--format",
        "-f",
        help="Map layout: auto (EXR envmap attribute, else aspect ratio: 2:1 latlong, 3:4 "
        f"vcross, 4:3 hcross, 1:6 cube), {listing(MAP_FORMATS[1:])}.",
    ),
    frame: str = typer.Option(
        "world", "--frame", help=f"Frame of the coefficients: {FRAME_HELP}"
    ),
    order: int = typer.Option(2, "--order", help="Highest SH degree L ((L+1)² coefficients)."),
    output: Optional[Path] = typer.Option(
        None, "--output", "-o", help="Write the coefficients here (.json or .npy)."
    ),
    irradiance_map_path: Optional[Path] = typer.Option(
        None, "--irradiance-map", help="Write the irradiance map from the coefficients (.exr, .pfm, .hdr)."
    ),
    irradiance_size: str = typer.Option(
        "64x32", "--irradiance-size", help="Size WIDTHxHEIGHT of --irradiance-map and --reference."
    ),
    irradiance_format: str = typer.Option(
        "latlong", "--irradiance-format", help="Format of --irradiance-map and --reference."
    ),
    reference: Optional[Path] = typer.Option(
        None, "--reference", help="Write the brute-force irradiance map (eq 1 over the full map; slow)."
    ),
    preview: Optional[Path] = typer.Option(
        None, "--preview", help="Write a PNG: the map and E/π side by side (lat-long, at the "
        "map's own resolution between 256×128 and 1024×512), titled, with a colour bar."
    ),
    matrices: bool = typer.Option(
        False, "--matrices", help="Also print the three 4×4 matrices M of eq 12 (order 2 only)."
    ),
) -> None:
    """Prefilter ENVMAP into SH lighting coefficients and print them (RH01 eq 10)."""
    import numpy as np
    from rich.markup import escape
    from rich.table import Table


    check_map_format("--format", format)
    check_frame("--frame", frame)
    if order < 0:
        raise InvlightError(f"--order must be a non-negative integer; got {order}")
    if matrices and order != 2:
        raise InvlightError(f"--matrices needs --order 2 (the quadratic form of eq 12); got {order}")
    with option_values():
        il.envmap.check_format(irradiance_format, name="--irradiance-format")
    size = _parse_size(irradiance_size)
    for path in (output, irradiance_map_path, reference, preview):
        if path is not None and not path.parent.is_dir():
            raise InvlightError(f"{path}: folder {path.parent} does not exist")

    image, map_format = il.io.read_envmap(envmap, format=format)
    coeffs = np.asarray(
        il.prefiltering.prefilter(image, format=map_format, frame=frame, order=order), np.float64
    )

    table = Table(title=escape(f"{envmap.name}: {map_format}, frame {frame}, radiance L_lm"))
    for column in ("l", "m", "R", "G", "B"):
        table.add_column(column, justify="right")
    for k, row in enumerate(coeffs):
        l, m = il.sh.sh_degree_order(k)
        table.add_row(str(l), str(m), *(f"{value:.6f}" for value in row))
    stdout().print(table)
    if matrices:
        from invlight.irradiance import irradiance_matrix  # the facade's `irradiance` is the function

        for name, matrix in zip("RGB", np.asarray(irradiance_matrix(coeffs))):
            block = Table(title=escape(f"M ({name}): E = [n, 1]ᵀ M [n, 1]"), show_header=False)
            for _ in range(4):
                block.add_column(justify="right")
            for row in matrix:
                block.add_row(*(f"{value:.6f}" for value in row))
            stdout().print(block)

    if output is not None:
        il.io.write_coefficients(
            output,
            coeffs,
            frame=frame,
            metadata={
                "source": str(envmap),
                "command": _command_line(envmap, format, frame, order, output),
                "envmap_format": map_format,
                "envmap_shape": list(image.shape[:2]),
                "sh_order": order,
            },
        )
        stderr().print(f"wrote {output}")

    world = coeffs if frame == "world" else np.asarray(
        _to_world(coeffs, frame), np.float64
    )
    irradiance_values = None
    if irradiance_map_path is not None or preview is not None:
        irradiance_values = np.asarray(
            il.prefiltering.irradiance_map(world, format=irradiance_format, shape=size), np.float32
        )
    if irradiance_map_path is not None:
        il.io.write_image(irradiance_map_path, irradiance_values)
        stderr().print(f"wrote {irradiance_map_path}")
    if reference is not None:
        normals = il.envmap.pixel_directions(size, irradiance_format)
        with ProgressReport("brute-force irradiance") as report:
            values = il.prefiltering.brute_force_irradiance(image, normals, format=map_format,
                                                            progress=report.callback())
        il.io.write_image(reference, np.asarray(values, np.float32))
        stderr().print(f"wrote {reference}")
    if preview is not None:
        latlong = preview_shape(image)
        shown_map = il.envmap.resample(
            image, source_format=map_format, target_format="latlong", shape=latlong,
            samples=max(1, min(4, image.shape[0] // latlong[0])),
        )
        shown_irradiance = il.prefiltering.irradiance_map(world, format="latlong", shape=latlong)
        # One colour bar for both: a Lambertian surface under the map has the values E/π.
        il.io.write_labelled_panels(
            preview, [np.asarray(shown_map), np.asarray(shown_irradiance) / np.pi],
            titles=[f"the map ({map_format}, shown lat-long)", f"E/π from the {len(coeffs)} coefficients"],
            title=f"{envmap.name}: radiance and the irradiance it gives (frame world, z up)",
            value_label="linear value (white: the 99.5th percentile)")
        stderr().print(f"wrote {preview}")


def preview_shape(image) -> tuple[int, int]:
    """(H, W) of the lat-long panels of ``--preview``: the map's own rows (a lat-long map's
    height, a cube cross's or angular map's side), kept between 128 and 512 rows so that a small
    map is not shown as blocks and a large one not as a huge PNG; 2 H columns."""
    rows = int(min(512, max(128, image.shape[0])))
    return rows, 2 * rows


def _command_line(envmap, format, frame, order, output) -> str:
    """The command that reproduces the coefficient file (the options that change it)."""
    words = ["invlight", "prefilter", str(envmap), "--format", format, "--frame", frame]
    words += ["--order", str(order), "-o", str(output)]
    return shlex.join(words)


def _to_world(coeffs, frame: str):

    return il.frames.change_frame(coeffs, source=frame, target="world")
