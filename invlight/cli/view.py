"""``invlight view``: a coefficient file → one self-contained HTML page (WebGL, works offline).

The page (:mod:`invlight.viewer`) shows a white sphere (and ``--mesh``) under the lighting with
orbit controls and an exposure slider, the lat-long irradiance, the coefficient table with the
fit's standard errors and verdict, and with ``--normals N --images I`` the photos beside their
re-rendering and residuals.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

import invlight as il
from invlight.cli._common import app, run_command, stderr
from invlight.cli._options import COLORSPACES, check_choice, listing
from invlight.errors import InvlightError


def check_page_output(option: str, path: Path) -> None:
    """Fail before any work when the page could not be written where asked."""
    if path.suffix.lower() not in (".html", ".htm"):
        raise InvlightError(f"{option} {path}: the viewer page must end in .html; got {path.suffix!r}")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InvlightError(f"{option} {path}: folder {folder} does not exist")


@app.command()
@run_command
def view(
    coeffs: Path = typer.Argument(..., metavar="COEFFS", help="Coefficient file (.json or .npy; 9 × 3)."),
    output: Path = typer.Option(..., "--output", "-o", help="The page to write (.html)."),
    mesh: Optional[str] = typer.Option(None, "--mesh", help="A mesh (OBJ, PLY, STL, GLB, ...) in the "
                                       "coefficients' frame, shown beside the sphere."),
    normals: Optional[Path] = typer.Option(None, "--normals", help="With --images: the fit's normal "
                                           "map (.npy or EXR), to show the photos beside their re-rendering."),
    images: Optional[List[Path]] = typer.Option(None, "--images", help="With --normals: the fit's "
                                                "images (a folder or files; repeat the option)."),
    mask: Optional[Path] = typer.Option(None, "--mask", help="With --images: the fit's mask."),
    albedo: Optional[str] = typer.Option(
        None, "--albedo", help="With --images: the albedo of the re-rendering (as for invlight fit); "
        "default the one the coefficient file records, else 1."),
    colorspace: str = typer.Option("auto", "--colorspace", help=f"8/16-bit images: {listing(COLORSPACES)}."),
) -> None:
    """Write a self-contained HTML page showing the lighting (and its fit) in WebGL."""
    check_page_output("--output", output)
    check_choice("--colorspace", colorspace, COLORSPACES)
    if (normals is None) != (not images):
        raise InvlightError("--normals and --images go together (the photos and the normals of the fit)")
    if images is None and (mask is not None or albedo is not None):
        raise InvlightError("--mask and --albedo apply to --images")
    values, document = il.io.read_coefficients(coeffs, with_document=True)
    if values.shape[0] != 9:
        raise InvlightError(f"{coeffs}: the viewer shows order-2 lighting (9 coefficients, eq 12); "
                            f"this file has {values.shape[0]}")
    frame = document.get("frame", "world")
    fit = document.get("fit") if isinstance(document.get("fit"), dict) else None
    comparisons = ()
    if images:
        if albedo is None:
            recorded = (document.get("source") or {}).get("albedo") if isinstance(document.get("source"), dict) else None
            albedo = recorded if isinstance(recorded, str) else None
        inputs = il.io.read_fit_inputs(images, normals, mask=mask, albedo=albedo, colorspace=colorspace)
        used = il.fit.used_pixels(inputs.normals, mask=inputs.mask, saturated=inputs.saturated,
                                  count=inputs.images.shape[0])
        comparisons = il.viewer.photo_comparisons(values, inputs.images, inputs.normals, albedo=inputs.albedo,
                                                  used=used, names=[p.name for p in inputs.paths])
    surface = il.geometry.load_mesh_or_primitive(mesh) if mesh is not None else None
    il.viewer.write_viewer(output, values, frame=frame, fit=fit, mesh=surface, comparisons=comparisons,
                           title=f"invlight: {coeffs.name}", source=str(document.get("command") or coeffs))
    stderr().print(f"wrote {output}")
