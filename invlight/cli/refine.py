"""``invlight refine``: shading-based refinement of a depth map from photos of its view.

Photos (each under its own lighting) and a coarse depth map (``.npy``/``.exr``, z-depth along
the optical axis; 0, NaN or Inf are holes) of one view, its camera given by ``--intrinsics
fx,fy,cx,cy`` (as ``invlight normals --depth``) or ``--orthographic PIXEL_SIZE``; writes the
refined depth (``-o``, the input's format), optionally its normals (camera frame, OpenCV axes),
each photo's fitted lighting and a report of the objective per step. The method:
:func:`invlight.refine.refine_depth` (docs/guide/refine.md).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import List, Optional

import typer

import invlight as il
from invlight.cli._common import app, run_command, stderr
from invlight.cli._options import COLORSPACES, check_choice, listing
from invlight.cli._progress import ProgressReport
from invlight.errors import InvlightError
from invlight.refine import LOSSES, METHODS, SOLVERS, RefineSettings

_DEFAULTS = RefineSettings()


def _intrinsics(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4 or not all(math.isfinite(v) for v in values) or min(values[:2], default=0) <= 0:
        raise InvlightError(f"--intrinsics must be four numbers fx,fy,cx,cy with fx, fy > 0; got {text!r}")
    return values


def _indexed(path: Path, index: int, count: int) -> Path:
    """``light.json`` → ``light_003.json`` for one file per photo (unchanged for one photo)."""
    return path if count == 1 else path.with_name(f"{path.stem}_{index:03d}{path.suffix}")


def _check_outputs(outputs: dict, inputs: list) -> None:
    seen: dict = {}
    resolved = {Path(path).resolve() for path in inputs}
    for option, (path, suffixes) in outputs.items():
        if path is None:
            continue
        if path.suffix.lower() not in suffixes:
            raise InvlightError(f"{path}: {option} must be a {' or '.join(suffixes)} file")
        if not path.parent.is_dir():
            raise InvlightError(f"{path}: folder {path.parent} does not exist")
        key = path.resolve()
        if key in seen:
            raise InvlightError(f"{path}: given to both {seen[key]} and {option}")
        if key in resolved:
            raise InvlightError(f"{path}: {option} would overwrite an input")
        seen[key] = option


def _albedo(text: str, colorspace: str):
    """A number, "estimate", or a map file (an image or a .npy)."""
    import numpy as np

    if text == "estimate":
        return text
    try:
        value = float(text)
    except ValueError:
        path = Path(text)
        if path.suffix.lower() == ".npy":
            return np.asarray(il.io.load_npy(il.io.check_readable(path, "albedo map")), np.float32)
        return il.io.read_image(path, colorspace=colorspace)
    if not (math.isfinite(value) and value > 0):
        raise InvlightError(f"--albedo must be a number > 0, 'estimate' or a map file; got {text!r}")
    return value


@app.command()
@run_command
def refine(
    images: List[Path] = typer.Argument(..., help="Photos of the view (a folder or image files), each "
                                        "under its own lighting."),
    depth: Path = typer.Option(..., "--depth", help="The coarse depth map (.npy or .exr, z-depth along "
                               "the optical axis; 0, NaN, Inf = hole)."),
    output: Path = typer.Option(..., "--output", "-o", help="The refined depth (the --depth's format)."),
    intrinsics: Optional[str] = typer.Option(
        None, "--intrinsics", help="fx,fy,cx,cy in pixels (upper-left pixel centre at 0.5,0.5): a "
        "camera at the origin, OpenCV axes (as invlight normals --depth)."),
    orthographic: Optional[float] = typer.Option(
        None, "--orthographic", help="An orthographic view: the pixel size in depth units."),
    mask: Optional[Path] = typer.Option(None, "--mask", help="Pixels to refine (.npy bools or an image)."),
    colorspace: str = typer.Option("auto", "--colorspace", help=f"8/16-bit images: {listing(COLORSPACES)} "
                                   "(auto and srgb linearise). EXR/HDR/PFM are linear."),
    albedo: str = typer.Option("1", "--albedo", help="A constant (> 0), 'estimate' (each pixel's "
                               "least-squares albedo of the current shading, 2+ photos) or a map file "
                               "(image or .npy)."),
    clip: Optional[float] = typer.Option(None, "--clip", help="Pixels with a channel at or above this "
                                         "value are saturated (left out)."),
    normals_out: Optional[Path] = typer.Option(None, "--normals-out", help="Also write the refined "
                                               "normals (.npy (H, W, 3), camera frame, OpenCV axes)."),
    lighting_out: Optional[Path] = typer.Option(None, "--lighting-out", help="Also write each photo's "
                                                "lighting (.json; NAME_000.json ... for several photos)."),
    report: Optional[Path] = typer.Option(None, "--report", help="Also write the objective per step "
                                          "and how the solve ended (.json)."),
    method: str = typer.Option(_DEFAULTS.method, "--method", help=f"{listing(METHODS)}: the lighting "
                               "re-fitted inside the objective, or fixed from the initial normals."),
    depth_weight: float = typer.Option(_DEFAULTS.depth_weight, "--depth-weight",
                                       help="Pull to the measured depth, per squared pixel footprint."),
    smooth_weight: float = typer.Option(_DEFAULTS.smooth_weight, "--smooth-weight",
                                        help="Penalty on the depth's Laplacian, per squared pixel footprint."),
    depth_blur: float = typer.Option(_DEFAULTS.depth_blur, "--depth-blur",
                                     help="The depth camera's blur, a Gaussian sigma in pixels: the depth term "
                                     "compares the refined depth so blurred with the measured one (0: pointwise)."),
    loss: str = typer.Option(_DEFAULTS.loss, "--loss", help=f"The data term's loss: {listing(LOSSES)}."),
    ridge: float = typer.Option(_DEFAULTS.ridge, "--ridge", help="Ridge prior of each photo's lighting fit "
                                "(0: none; steadies a fit whose normals span a narrow range)."),
    solver: str = typer.Option(_DEFAULTS.solver, "--solver", help=f"{listing(SOLVERS)}: damped Gauss-Newton "
                               "steps on the residuals, or L-BFGS on the objective."),
    max_steps: int = typer.Option(_DEFAULTS.max_steps, "--max-steps", help="Solver steps (L-BFGS needs ~10x "
                                  "more than Levenberg-Marquardt)."),
) -> None:
    """Refine a depth map from photos of its view (shading-based refinement)."""
    import numpy as np

    check_choice("--colorspace", colorspace, COLORSPACES)
    check_choice("--method", method, METHODS)
    check_choice("--loss", loss, LOSSES)
    check_choice("--solver", solver, SOLVERS)
    if (intrinsics is None) == (orthographic is None):
        raise InvlightError("give exactly one of --intrinsics fx,fy,cx,cy or --orthographic PIXEL_SIZE")
    camera = _intrinsics(intrinsics) if intrinsics is not None else None
    if orthographic is not None and not (math.isfinite(orthographic) and orthographic > 0):
        raise InvlightError(f"--orthographic must be a pixel size > 0; got {orthographic!r}")
    if clip is not None and not (math.isfinite(clip) and clip > 0):
        raise InvlightError(f"--clip must be a number > 0; got {clip!r}")
    settings = RefineSettings(method=method, depth_weight=depth_weight, smooth_weight=smooth_weight,
                              depth_blur=depth_blur, loss=loss, ridge=ridge, max_steps=max_steps, solver=solver)
    suffix = depth.suffix.lower()
    if suffix not in (".npy", ".exr"):
        raise InvlightError(f"{depth}: --depth must be a .npy or .exr file")
    image_paths = il.io.collect_image_paths(images)
    inputs = list(image_paths) + [depth] + ([mask] if mask is not None else [])
    _check_outputs({"--output": (output, (suffix,)), "--normals-out": (normals_out, (".npy",)),
                    "--lighting-out": (lighting_out, (".json",)), "--report": (report, (".json",))}, inputs)
    depth_map = il.io.read_depth_map(depth)
    if depth_map.ndim != 2:
        raise InvlightError(f"{depth}: holds {depth_map.shape[0]} depth maps; refine takes one (H, W) map")
    photos = np.stack([il.io.read_image(path, colorspace=colorspace) for path in image_paths])
    height, width = photos.shape[1:3]
    if depth_map.shape != (height, width):
        raise InvlightError(f"{depth}: the depth map is {depth_map.shape[1]}x{depth_map.shape[0]} but the "
                            f"photos are {width}x{height}")
    with np.errstate(invalid="ignore"):
        if not np.any(np.isfinite(depth_map) & (depth_map > 0)):
            raise InvlightError(f"{depth}: the depth map is all holes (every pixel 0, negative, NaN or Inf)")
    chosen_mask = None
    if mask is not None:
        chosen_mask = il.io.read_mask(mask)
        if chosen_mask.shape != (height, width):
            raise InvlightError(f"{mask}: the mask is {chosen_mask.shape[-1]}x{chosen_mask.shape[-2]} "
                                f"{'(several maps) ' if chosen_mask.ndim == 3 else ''}but the photos are "
                                f"{width}x{height}")
    saturated = None if clip is None else np.any(photos >= clip, axis=-1)
    known = _albedo(albedo, colorspace)

    with ProgressReport("refine") as progress:
        def step(done, total, value):
            progress.update(done / total, f"step {done}/{total}, objective {value:.6g}")

        try:
            result = il.refine.refine_depth(photos, depth_map, intrinsics=camera, orthographic=orthographic,
                                            mask=chosen_mask, saturated=saturated, albedo=known, settings=settings,
                                            progress=step)
        except InvlightError as error:
            raise InvlightError(f"{depth}: {error}") from None

    written = []
    try:
        refined = result.depth
        if suffix == ".exr":  # an EXR holds finite values: holes are 0 there
            written.append(il.io.write_exr(output, np.where(np.isfinite(refined), refined, 0.0).astype(np.float32)))
        else:
            written.append(il.io.write_npy(output, refined))
        if normals_out is not None:
            written.append(il.io.write_npy(normals_out, result.normals))
        if lighting_out is not None:
            for index, path in enumerate(image_paths):
                metadata = {"refine": {"photo": path.name, "method": method,
                                       "frame": "the refined normals' frame: the camera's, OpenCV axes "
                                                "(x right, y down, z forward)"}}
                written.append(il.io.write_coefficients(_indexed(lighting_out, index, len(image_paths)),
                                                        result.coeffs[index], metadata=metadata))
        if report is not None:
            document = {"method": method, "steps": result.steps, "success": result.success,
                        "message": result.message, "objective": [float(v) for v in result.objective],
                        "pixels": int(result.mask.sum()), "photos": [p.name for p in image_paths],
                        "settings": {name: getattr(settings, name) for name in settings.__dataclass_fields__}}
            written.append(il.io.atomic_write(report, (json.dumps(document, indent=2) + "\n").encode()))
    except BaseException:
        for path in written:  # no partial set of outputs
            if Path(path).exists():
                os.unlink(path)
        raise
    stderr().print(f"wrote {output} ({int(result.mask.sum())} pixels refined from {len(image_paths)} "
                   f"photo{'s' if len(image_paths) > 1 else ''}, {result.steps} steps, objective "
                   f"{result.objective[0]:.4g} → {result.objective[-1]:.4g}"
                   f"{'' if result.success else ', not converged: ' + result.message})")
