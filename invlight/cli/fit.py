"""``invlight fit``: images of a Lambertian object with known normals → SH lighting coefficients.

Two ways to the normals: ``IMAGES... NORMALS`` (a normal map file), or ``IMAGES... --mesh MESH
--cameras FILE`` (a real capture: each image is matched to its camera by file name, its size
checked against the camera's, and the mesh's normals ray cast through every camera on the fly,
as ``invlight normals`` would write them).
"""

from __future__ import annotations

import functools
import os
import shlex
import sys
from pathlib import Path
from typing import List, Optional

import typer

import invlight as il
from invlight.cli._capture import ray_casting_progress, stage_progress
from invlight.cli._common import app, option_values, run_command, stderr, stdout
from invlight.cli._memory import MemorySettings, format_bytes
from invlight.cli._options import COLORSPACES, FRAME_HELP, check_choice, check_frame, listing
from invlight.cli.render import parse_vector
from invlight.errors import InvlightError, check_clip_level, check_ridge
from invlight.fit import AMBIENT_MODELS, EXPOSURES, MODELS, ROBUST_LOSSES
from invlight.vocabulary import IMAGE_READ_SUFFIXES, NORMAL_MAP_DECODING

_PREVIEW_SIZE = 128


def _check_output(option: str, path: Optional[Path], suffixes) -> None:
    """Fail before any work when an output could not be written."""
    if path is None:
        return
    if path.suffix.lower() not in suffixes:
        raise InvlightError(f"{option} {path}: must end in {' or '.join(suffixes)}; got {path.suffix!r}")
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise InvlightError(f"{option} {path}: folder {folder} does not exist")


def _indexed(path: Path, index: int, count: int) -> Path:
    """``out.json`` → ``out_003.json`` for per-image outputs (unchanged for a single fit)."""
    return path if count == 1 else path.with_name(f"{path.stem}_{index:03d}{path.suffix}")


def _split_paths(paths: List[Path], mesh: Optional[str]) -> tuple[list[Path], Optional[Path]]:
    """(image sources, normal map file): the last path is NORMALS unless --mesh computes them."""
    if mesh is None:
        if len(paths) < 2:
            raise InvlightError("give IMAGES (a folder or image files) and then NORMALS, or "
                                "IMAGES with --mesh MESH --cameras FILE")
        *image_sources, normals_path = paths
        _check_order(image_sources, normals_path)
        return image_sources, normals_path
    # With --mesh every positional path is an image; a normal map among them is a mistake.
    for index, path in enumerate(paths):
        after_folder = index > 0 and paths[0].is_dir()
        if path.suffix.lower() == ".npy" or after_folder:
            raise InvlightError(f"{path}: NORMALS given together with --mesh; --mesh MESH "
                                f"--cameras FILE computes the normals, so give IMAGES only (a "
                                f"folder or image files)")
    return list(paths), None


def _check_order(image_sources: list[Path], normals_path: Path) -> None:
    """IMAGES then NORMALS: a .npy among the images, or an image file (not .exr, which can be
    either) as NORMALS, is the arguments in the wrong order (or a normal-map picture), said so."""
    maps = [path for path in image_sources if path.suffix.lower() == ".npy"]
    image_last = normals_path.suffix.lower() in IMAGE_READ_SUFFIXES and normals_path.suffix.lower() != ".exr"
    if maps and (image_last or normals_path.suffix.lower() == ".exr"):
        others = [str(path) for path in image_sources if path is not maps[0]] + [str(normals_path)]
        raise InvlightError(
            f"{maps[0]} is a normal map and {normals_path} an image: the arguments are in the wrong order; give "
            f"IMAGES first and NORMALS last ({shlex.join(['invlight', 'fit', *others, str(maps[0])])} -o ...)")
    if maps:
        raise InvlightError(f"{maps[0]}: a .npy among IMAGES; NORMALS (the normal map) comes last, after the images")
    if image_last:
        raise InvlightError(
            f"{normals_path}: NORMALS (the last path) must be a normal map (.npy or .exr of unit vectors); got a "
            f"{normals_path.suffix.lower()[1:].upper()} image. If it is a normal-map picture (colours c = (n + 1)/2), "
            f"{NORMAL_MAP_DECODING}")


#: The two views of ``--preview``: (panel title, eye of an orthographic camera looking at the
#: unit sphere's centre); :func:`preview_views` makes the cameras.
PREVIEW_EYES = (("seen from +x (world)", (3.0, 0.0, 0.0)), ("seen from −x (world), z up", (-3.0, 0.0, 0.0)))


@functools.cache
def preview_views():
    """The views of ``--preview``: (panel title, orthographic camera of the unit sphere) for each
    of :data:`PREVIEW_EYES`, the cameras of :class:`invlight.geometry.Camera` (right = forward ×
    up: seen from +x, +y is on the right), so the preview is not mirrored against the renders
    and normal maps. (A function: building them loads invlight.geometry, which `invlight fit
    --help` does not need.)"""
    return tuple((title, il.geometry.orthographic_camera(eye, width=_PREVIEW_SIZE, view_height=2.0))
                 for title, eye in PREVIEW_EYES)


def _sphere_preview(coeffs, frame: str):
    """The :func:`preview_views` (H, W, 3) of a white unit sphere lit by ``coeffs``."""
    import numpy as np

    from invlight.irradiance import shade  # the facade's `irradiance` is the function of that name

    views = []
    for _, camera in preview_views():
        world = il.geometry.sphere_normals(camera).normals  # world frame; (0, 0, 0) off the sphere
        normals = world @ il.frames.frame_matrix(frame)  # into the frame of the coefficients (F orthogonal)
        views.append(np.asarray(shade(coeffs, normals.astype(np.float32))))
    return views


def _residual_image(inputs, result, per_image: bool, transfer=None, light_order: int = 2):
    """Per image v − a E/π (with ``transfer``: v − a T·L/π) over the used pixels (0 elsewhere):
    a list of N (H, W, 3) arrays."""
    import numpy as np

    from invlight.irradiance import shade  # the facade's `irradiance` is the function of that name

    count = inputs.images.shape[0]
    normals = inputs.normals if inputs.normals.ndim == 4 else np.broadcast_to(inputs.normals, inputs.images.shape)
    albedo = inputs.albedo
    # The fit's own rule: a valid normal, inside the mask, not saturated.
    used = il.fit.used_pixels(inputs.normals, mask=inputs.mask, saturated=inputs.saturated, count=count,
                              transfer=transfer, light_order=light_order)
    tiles = []
    for i in range(count):
        coeffs = np.asarray(result.coeffs[i] if per_image else result.coeffs)
        if transfer is None:
            model = np.asarray(shade(coeffs, normals[i], albedo=albedo))
        else:
            model = np.asarray(il.transfer.shade_transfer(coeffs, transfer[i], albedo=albedo))
        if getattr(result, "exposure", None) is not None:  # exposure per image: g_i a E/π
            model = model * float(np.asarray(result.exposure)[i])
        residual = np.where(used[i][..., None], np.nan_to_num(inputs.images[i] - model), 0.0)
        tiles.append(residual.astype(np.float32))
    return tiles


def _write_residuals(path: Path, tiles, rms, names) -> None:
    import numpy as np

    if path.suffix.lower() == ".png":
        # A picture: per image and channel, blue below the model and red above, ±4 RMS.
        spread = 4.0 * max(float(np.max(rms)), 1e-12)
        il.io.write_signed_panels(path, tiles, titles=names, spread=spread,
                                  title="residuals v − a E/π over the used pixels (0 elsewhere)",
                                  value_label=f"pixel value − model (linear; ends at ±4 RMS = ±{spread:.3g})")
    else:  # the numbers: the images side by side, (H, N·W, 3)
        il.io.write_image(path, np.concatenate(tiles, axis=1))


def _write_report(path: Path, coeffs, frame: str, metadata: dict, inputs, transfer, index, mesh):
    """The viewer page of one fit: its images (all, or image ``index`` of a per-image fit)."""
    import numpy as np

    chosen = slice(None) if index is None else slice(index, index + 1)
    count = inputs.images.shape[0]
    used = il.fit.used_pixels(inputs.normals, mask=inputs.mask, saturated=inputs.saturated, count=count,
                              transfer=transfer)[chosen]
    normals = inputs.normals if inputs.normals.ndim == 3 else inputs.normals[chosen]
    photos, names = inputs.images[chosen], [p.name for p in inputs.paths[chosen]]
    if "per_image_exposure" in metadata:
        # Exposure per image: each photo is shown at the reference exposure (divided by its
        # gain), beside the one re-rendering of the coefficients, and named so.
        gains = np.asarray(metadata["per_image_exposure"]["gains"], np.float32)[chosen]
        photos = photos / gains[:, None, None, None]
        names = [name if i == 0 else f"{name} ÷ gain {gain:.4g}" for i, (name, gain) in enumerate(zip(names, gains))]
    comparisons = il.viewer.photo_comparisons(coeffs, photos, None if transfer is not None else normals,
                                              albedo=inputs.albedo, used=used,
                                              transfer=None if transfer is None else transfer[chosen],
                                              names=names)
    return il.viewer.write_viewer(path, coeffs, frame=frame, fit=metadata["fit"], comparisons=comparisons,
                                  mesh=None if mesh is None else il.geometry.load_mesh_or_primitive(mesh),
                                  title=f"invlight fit: {path.stem}", source=metadata["command"])


def _check_light_order(light_order: int, *, shadows: bool, model: str, output: Path, report_page) -> None:
    """--light-order: an order >= 2; above 2 only with --shadows, --model sh, a .json output and no --report."""
    if light_order < 2:
        raise InvlightError(f"--light-order must be an integer >= 2; got {light_order}")
    if light_order == 2:
        return
    if not shadows:
        raise InvlightError(
            f"--light-order {light_order} needs --shadows (with --mesh and --cameras): without cast shadows "
            "light above order 2 does not change a Lambertian image enough to be fitted (Â_l = 0 for odd l)")
    if model != "sh":
        raise InvlightError("--light-order is an option of --model sh")
    if output.suffix.lower() != ".json":
        raise InvlightError(
            f"--output {output}: --light-order {light_order} writes its (L+1)² × 3 light as the "
            "\"higher_order_coefficients\" of a .json coefficient file; a .npy holds one 9 × 3 array")
    if report_page is not None:
        raise InvlightError("--report shows order-2 light; it does not take --light-order > 2 (yet)")


def _reading_progress():
    """A bar over the files read, on a terminal only (elsewhere a transient bar leaves a blank
    line); the caller's updates write "done/total name" as the description (never "0/None")."""
    from rich.progress import BarColumn, Progress, TextColumn

    return Progress(TextColumn("reading"), BarColumn(), TextColumn("{task.description}"),
                    console=stderr(), transient=True, disable=not stderr().is_terminal)


def _read_update(progress, task):
    """The ``progress(done, total, path)`` callback of the readers, on ``task`` of ``progress``."""
    return lambda done, total, path: progress.update(task, completed=done, total=total,
                                                     description=f"{done}/{total} {path.name}")


def solving_label(count: int, robust: str) -> str:
    """The status line of the solve: "solving (4 images, least squares)", "(…, huber loss)"."""
    loss = "least squares" if robust == "none" else f"{robust} loss"
    return f"solving ({count} image{'s' if count > 1 else ''}, {loss})"


def _report_alpha(alpha_masked) -> None:
    for path, transparent in alpha_masked:
        stderr().print(f"{path.name}: alpha used as a mask ({transparent} pixels not opaque, left out)",
                       markup=False, highlight=False, soft_wrap=True)


def _fit_in_memory(image_paths, normals, *, mesh, mask, albedo, colorspace, clip, robust, robust_scale, ridge,
                   nonnegative, per_image, transfer, model, lights, ambient, light_order=2, exposure="shared",
                   estimate=False, visibility=None, albedo_options=None, erode=0, shadow_ratio=None):
    """Every image read into memory (:func:`invlight.io.read_fit_inputs`), then one fit."""
    with _reading_progress() as progress:
        task = progress.add_task("", total=None)
        inputs = il.io.read_fit_inputs(
            image_paths,
            normals,
            mask=mask,
            albedo=None if estimate else albedo,
            colorspace=colorspace,
            clip_level=clip,
            progress=_read_update(progress, task),
            normals_label=f"the normals of {mesh}" if mesh is not None else "the normal map",
        )
    count = inputs.images.shape[0]
    _report_alpha(inputs.alpha_masked)

    with stderr().status(solving_label(count, robust)):
        fit, models = il.fit, il.lights
        light_model = models.SH(light_order) if model == "sh" else models.Directional(lights, ambient)
        loss = fit.loss_named(robust, robust_scale)
        priors = ((fit.Ridge(ridge),) if ridge else ()) + ((fit.NonNegative(),) if nonnegative else ())
        if estimate:
            # The joint estimator's own loss (SpecularSettings.loss, Huber's) unless one is asked for.
            loss = None if robust == "none" and model == "directional" else loss
            result = il.photos.estimate_albedo(inputs.images, inputs.normals, model=light_model, loss=loss,
                                               priors=priors, mask=inputs.mask, saturated=inputs.saturated,
                                               settings=il.photos.AlbedoSettings(**(albedo_options or {})))
        else:
            clip_level = inputs.clip_level if inputs.saturated is not None and model == "sh" else None
            result = fit.fit_lighting(
                inputs.images,
                inputs.normals,
                model=light_model,
                mask=inputs.mask,
                albedo=fit.Albedo(inputs.albedo, known=inputs.albedo_known),
                saturated=inputs.saturated,
                loss=loss,
                priors=priors,
                per_image=per_image,
                exposure=exposure,
                visibility=transfer if model == "sh" else visibility,
                select=fit.Selection(erode=erode, shadow_ratio=shadow_ratio, clip_level=clip_level),
            )
    return inputs, result


def _check_streamable(**options) -> None:
    """--stream fits the plain least-squares SH model from sums: name an option it cannot take."""
    flags = {"mesh": "--mesh", "robust": "--robust", "robust_scale": "--robust-scale", "nonnegative": "--nonnegative",
             "per_image": "--per-image", "residuals": "--residuals", "report_page": "--report", "model": "--model",
             "exposure": "--exposure per-image", "estimate": "--albedo estimate"}
    for name, value in options.items():
        if value is not None:
            raise InvlightError(
                f"{flags[name]} does not work with --stream: a streamed fit accumulates the normal equations of "
                "the plain least-squares SH fit one image at a time (robust losses and the prior would need a pass "
                "over the files per iteration; residuals and the report page need the images in memory; per-image "
                "fits of many files: invlight batch fit)")


def _fit_streamed(image_paths, normals_path, *, mask, albedo, colorspace, clip, ridge):
    """The joint fit over the images read one at a time (:class:`invlight.io.ImageStream`).

    As in memory, the clip level's second solve runs when some pixel was saturated: known after
    a first pass, so then the fit makes two more passes (the clipped fit's own two).
    """
    with _reading_progress() as progress:
        task = progress.add_task("", total=None)
        stream = il.io.ImageStream(
            image_paths, normals_path, mask=mask, albedo=albedo, colorspace=colorspace, clip_level=clip,
            progress=_read_update(progress, task))
        albedo = il.fit.Albedo(1.0, known=stream.albedo_known)
        result = il.fit.fit_lighting(stream, None, albedo=albedo, priors=il.fit.Ridge(ridge))
        if stream.saturated_seen and stream.clip_level is not None:
            progress.reset(task)
            result = il.fit.fit_lighting(stream, None, albedo=albedo, priors=il.fit.Ridge(ridge),
                                         select=il.fit.Selection(clip_level=stream.clip_level))
    _report_alpha(stream.alpha_masked)
    return stream, result


def _streams_by_itself(image_paths, memory: MemorySettings) -> bool:
    """Whether a plain fit's images would exceed the memory budget (the first image's size
    times their number: all must share it); if so, one line on stderr says it streams."""
    width, height = il.io.image_size(image_paths[0])
    needed, limit = memory.needed(len(image_paths), width, height), memory.limit()
    if needed <= limit:
        return False
    stderr().print(f"{len(image_paths)} images of {width}×{height} need about {format_bytes(needed)} in memory, above "
                   f"the memory budget of {format_bytes(limit)} (--memory-budget): reading them one at a time, as "
                   "--stream", markup=False, highlight=False, soft_wrap=True)
    return True


@app.command()
@run_command
def fit(
    paths: List[Path] = typer.Argument(
        ...,
        metavar="IMAGES... [NORMALS]",
        help="A folder of images (taken in sorted file-name order) or image files (EXR, HDR, "
        "PFM, PNG, JPEG, TIFF), then the normal map (.npy or EXR; (H, W, 3) for all images or "
        "(N, H, W, 3), map i for image i); no NORMALS with --mesh.",
    ),
    output: Path = typer.Option(..., "--output", "-o", help="Coefficient file to write (.json or .npy)."),
    mesh: Optional[str] = typer.Option(
        None, "--mesh", help="Mesh (OBJ, PLY, STL, GLB, ...) in the cameras' world frame: the "
        "normals are ray cast through --cameras instead of read from NORMALS."),
    cameras: Optional[Path] = typer.Option(
        None, "--cameras", help="With --mesh: COLMAP model folder (text or binary) or "
        "transforms.json naming the images; each image is matched to its camera by file name "
        "and must have its size."),
    flat: bool = typer.Option(False, "--flat", help="With --mesh: face normals instead of "
                              "interpolated vertex normals."),
    shadows: bool = typer.Option(False, "--shadows", help="With --mesh: model the mesh's cast "
                                 "shadows (transfer vectors ray cast per pixel, pixel = a T·L/π; with --model "
                                 "directional: each light's visibility, ray cast along it at the fitted direction)."),
    samples: int = typer.Option(256, "--samples", help="With --shadows (SH model): visibility rays per pixel."),
    light_order: int = typer.Option(
        2, "--light-order", help="With --shadows: fit the light to this SH order L >= 2, (L+1)² "
        "coefficients per channel (the transfer vectors are computed to order L). Cast shadows make "
        "light above order 2 observable; the file keeps the 9 × 3 order-2 part as \"coefficients\" "
        "and gains \"higher_order_coefficients\" (.json only)."),
    mask: Optional[Path] = typer.Option(None, "--mask", help="Mask image or .npy: pixels to use (nonzero)."),
    albedo: Optional[str] = typer.Option(
        None,
        "--albedo",
        help="Known albedo: a number (0.8), r,g,b, a map file (H, W[, 3]), 'unknown' (the "
        "result is then albedo × lighting), or 'estimate' (the images, one view under different "
        "lighting, share one unknown albedo map, estimated with each image's lighting: one "
        "coefficient file per image, as --per-image). Default 1.",
    ),
    albedo_out: Optional[Path] = typer.Option(
        None, "--albedo-out", help="With --albedo estimate: write the estimated albedo map (.exr or .npy; "
        "(H, W, 3), mean 1 over the estimated pixels per channel, 0 where there is no estimate)."),
    albedo_regions: Optional[int] = typer.Option(
        None, "--albedo-regions", help="With --albedo estimate: the number of albedo regions (paints) the "
        "light fits use, k-means of the first round's albedo (default 8, or 1 when --model directional "
        "with --albedo-view finds the photos' highlights nearer the lights of one paint); 0: a free albedo per pixel, for "
        "a texture with no few distinct paints. The map written is per pixel either way."),
    albedo_view: Optional[str] = typer.Option(
        None, "--albedo-view", help="With --albedo estimate: the direction x,y,z from the surface to the "
        "(orthographic) camera in the normals' frame (0,0,1 for camera-frame normals, +z to the camera): the "
        "lights, albedo and a white specular (GGX) lobe are then fitted together (--model directional, one light), "
        "the highlights pinning each light; without it the model is Lambertian. Must be unit length."),
    colorspace: str = typer.Option(
        "auto", "--colorspace", help=f"8/16-bit images: {listing(COLORSPACES)} (auto and srgb linearise). EXR/HDR/PFM are linear."
    ),
    clip: Optional[float] = typer.Option(
        None, "--clip", help="Linear value at or above which a pixel is saturated and excluded "
        "(integer images: the top code always is)."
    ),
    robust: str = typer.Option(
        "none", "--robust", help=f"Loss for outliers (highlights, cast shadows): {listing(ROBUST_LOSSES)}. With --albedo "
        "estimate --model directional, none is the joint estimator's own loss (Huber's)."
    ),
    robust_scale: Optional[float] = typer.Option(
        None, "--robust-scale", help="Residual scale of the robust loss (pixel units); default estimated."
    ),
    ridge: float = typer.Option(0.0, "--ridge", help="Ridge λ (relative to the mean squared residual)."),
    nonnegative: bool = typer.Option(
        False, "--nonnegative", help="Prior keeping the recovered irradiance ≥ 0 over the whole sphere."
    ),
    per_image: bool = typer.Option(
        False, "--per-image", help="One fit per image (writes OUTPUT_000.json, ...) instead of one joint fit."
    ),
    exposure: str = typer.Option(
        "shared", "--exposure", help=f"Exposure of the images of a joint fit: {listing(EXPOSURES)} (an unknown "
        "gain per image, fitted with the lighting; the first image's is 1; the file gains \"exposure\")."
    ),
    frame: Optional[str] = typer.Option(
        None, "--frame", help=f"Frame the normals are in, and so the coefficients: {FRAME_HELP} "
        "Default world (with --mesh: the cameras' world frame)."
    ),
    irradiance_map: Optional[Path] = typer.Option(
        None, "--irradiance-map", help="Also write the recovered irradiance as a 64×32 lat-long map (.exr, .pfm, .hdr)."
    ),
    preview: Optional[Path] = typer.Option(
        None, "--preview", help="Also write a PNG of a white sphere under the recovered lighting, from +x and −x, "
        "titled, with a colour bar of the linear values."
    ),
    residuals: Optional[Path] = typer.Option(
        None, "--residuals", help="Also write the residuals v − aE/π: .exr/.pfm the signed values (images side "
        "by side), .png a picture per image and channel with a colour bar (blue −, red +, ±4 RMS)."
    ),
    report_page: Optional[Path] = typer.Option(
        None, "--report", help="Also write the viewer page of the fit (.html, as invlight view): "
        "the lighting in WebGL, the coefficients ± standard errors, the photos beside their re-rendering."
    ),
    model: str = typer.Option(
        "sh", "--model", help=f"Lighting model: {listing(MODELS)} (distant lights + ambient; the file "
        "gains \"lights\" and keeps the 9 × 3 SH projection)."
    ),
    lights: int = typer.Option(1, "--lights", help="With --model directional: the number of distant lights."),
    ambient: str = typer.Option(
        "constant", "--ambient", help=f"With --model directional: the ambient, {listing(AMBIENT_MODELS)}."
    ),
    erode: int = typer.Option(
        0, "--erode", help="With --model directional: leave out the pixels within this many pixels of the "
        "silhouette (where a normal map registered to a photo is least accurate); 0: none."
    ),
    shadow_ratio: Optional[float] = typer.Option(
        None, "--shadow-ratio", help="With --model directional: leave out, as cast shadows, lit pixels (n·ω ≥ 0.3) "
        "below this fraction of the least-squares model in every channel, then fit again (e.g. 0.5; default: none)."
    ),
    stream: bool = typer.Option(
        False, "--stream", help="Read the images one at a time (and an (N, H, W, 3) .npy map by map), "
        "accumulating the fit's normal equations: memory does not grow with the number of images. The plain "
        "least-squares SH fit only (no --robust, --nonnegative, --per-image, --residuals, --report, --mesh). "
        "Such a fit streams by itself when the images would not fit in --memory-budget."
    ),
    memory_budget: Optional[str] = typer.Option(
        None, "--memory-budget", help="Memory a plain fit (one --stream takes) may use before it streams by itself: "
        "a size such as 512M, 1.5GB or 2GiB. Default $INVLIGHT_MEMORY_BUDGET, else half of the available memory, "
        "at most 1 GB (docs/conventions.md, memory)."
    ),
) -> None:
    """Recover the 9 × 3 lighting coefficients from images of a Lambertian object of known normals."""

    if mesh is None:
        for option, value in (("--cameras", cameras), ("--flat", flat or None), ("--shadows", shadows or None)):
            if value is not None:
                raise InvlightError(f"{option} needs --mesh MESH (the normals are then ray cast)")
    elif cameras is None:
        raise InvlightError("--mesh needs --cameras FILE (the cameras that took the images)")
    image_sources, normals_path = _split_paths(paths, mesh)
    check_choice("--robust", robust, ROBUST_LOSSES)
    check_choice("--model", model, MODELS)
    check_choice("--ambient", ambient, AMBIENT_MODELS)
    check_choice("--exposure", exposure, EXPOSURES)
    if exposure == "per-image":
        if per_image:
            raise InvlightError("--exposure per-image fits one gain per image of a joint fit; it does not "
                                "combine with --per-image (each image alone: its gain is the lighting's scale)")
        for option, value in (("--model directional", model == "directional" or None),
                              ("--nonnegative", nonnegative or None)):
            if value is not None:
                raise InvlightError(f"--exposure per-image is not supported with {option}")
    if lights < 1:
        raise InvlightError(f"--lights must be a positive integer; got {lights}")
    if model == "directional":
        for option, value in (("--ridge", ridge or None),
                              ("--nonnegative", nonnegative or None), ("--residuals", residuals)):
            if value is not None:
                raise InvlightError(f"{option} is an option of --model sh; it does not apply to --model directional")
    elif lights != 1 or ambient != "constant" or erode or shadow_ratio is not None:
        raise InvlightError("--lights, --ambient, --erode and --shadow-ratio need --model directional")
    if erode < 0:
        raise InvlightError(f"--erode must be a non-negative number of pixels; got {erode}")
    check_choice("--colorspace", colorspace, COLORSPACES)
    frame_given = frame is not None
    frame = check_frame("--frame", frame) if frame_given else "world"
    with option_values():
        check_clip_level(clip, "--clip")
        check_ridge(ridge, "--ridge")
        if memory_budget is not None:
            memory = MemorySettings.from_option(memory_budget)
    if memory_budget is None:  # the environment's budget: a bad value is bad input (exit 1), not usage
        memory = MemorySettings.from_option(None)
    _check_output("--output", output, (".json", ".npy"))
    _check_output("--irradiance-map", irradiance_map, (".exr", ".pfm", ".hdr"))
    _check_output("--preview", preview, (".png",))
    _check_output("--residuals", residuals, (".exr", ".pfm", ".png"))
    _check_output("--report", report_page, (".html",))
    estimate = albedo is not None and albedo.strip().lower() == "estimate"
    if albedo_out is not None and not estimate:
        raise InvlightError("--albedo-out needs --albedo estimate (it writes the estimated albedo map)")
    if albedo_regions is not None and not estimate:
        raise InvlightError("--albedo-regions needs --albedo estimate")
    if albedo_view is not None and not estimate:
        raise InvlightError("--albedo-view needs --albedo estimate")
    albedo_options = {}
    if albedo_regions is not None:  # regions belong to the Lambertian alternation
        albedo_options["regions"] = albedo_regions
        albedo_options["method"] = "alternation"
    if albedo_view is not None:
        albedo_options["view"] = parse_vector("--albedo-view", albedo_view)
        length = sum(v * v for v in albedo_options["view"]) ** 0.5
        if abs(length - 1.0) > 1e-3:
            raise InvlightError(f"--albedo-view must be a unit direction x,y,z (e.g. 0,0,1); got {albedo_view!r} "
                                f"(length {length:.4g})")
    if albedo_regions is not None and albedo_regions < 0:
        raise InvlightError(f"--albedo-regions must be an integer >= 0 (0: a per-pixel albedo); got {albedo_regions}")
    _check_output("--albedo-out", albedo_out, (".exr", ".npy"))
    if estimate:
        if shadows:
            raise InvlightError("--albedo estimate does not take --shadows (the estimate needs one normal map)")
        per_image = True  # each image its own lighting, one coefficient file per image


    _check_light_order(light_order, shadows=shadows, model=model, output=output, report_page=report_page)

    unstreamable = dict(mesh=mesh, robust=robust if robust != "none" else None, robust_scale=robust_scale,
                        nonnegative=nonnegative or None, per_image=per_image or None, residuals=residuals,
                        report_page=report_page, model=model if model != "sh" else None,
                        exposure=exposure if exposure != "shared" else None, estimate=estimate or None)
    if stream:
        _check_streamable(**unstreamable)
    if shadows and samples < 1:
        raise InvlightError(f"--samples must be a positive integer; got {samples}")
    normals, transfer, visibility = normals_path, None, None
    if mesh is None:
        image_paths = il.io.collect_image_paths(image_sources)
        if not stream and all(value is None for value in unstreamable.values()):
            stream = _streams_by_itself(image_paths, memory)
    else:
        with ray_casting_progress() as bar:
            # --model directional --shadows: each light's visibility, re-cast at the fit's directions.
            image_paths, normals, transfer, _, visibility = il.capture.image_normals(
                image_sources, mesh, cameras, smooth=not flat,
                shadow_samples=samples if shadows and model == "sh" else None,
                order=light_order, visibility=shadows and model == "directional",
                progress=stage_progress(bar))

    import numpy as np

    if stream:
        inputs, result = _fit_streamed(image_paths, normals_path, mask=mask, albedo=albedo, colorspace=colorspace,
                                       clip=clip, ridge=ridge)
        count = len(inputs)
    else:
        inputs, result = _fit_in_memory(image_paths, normals, mesh=mesh, mask=mask, albedo=albedo,
                                        colorspace=colorspace, clip=clip, robust=robust, robust_scale=robust_scale,
                                        ridge=ridge, nonnegative=nonnegative, per_image=per_image, transfer=transfer,
                                        model=model, lights=lights, ambient=ambient, light_order=light_order,
                                        exposure=exposure, estimate=estimate, visibility=visibility,
                                        albedo_options=albedo_options or None,
                                        erode=erode, shadow_ratio=shadow_ratio)
        count = inputs.images.shape[0]
    success = np.atleast_1d(np.asarray(result.success))
    estimated = None
    if estimate:  # the albedo map joins the inputs: residuals and reports use it
        import dataclasses

        estimated, result = result, result.lighting
        inputs = dataclasses.replace(inputs, albedo=estimated.albedo.astype(np.float32), albedo_known=False)
    fits = [result[i] for i in range(count)] if per_image else [result]
    for i, single in enumerate(fits):
        if not bool(success[i]):
            where = f"{inputs.paths[i].name}: " if per_image else ""
            raise InvlightError(f"{where}fit failed: {single.message}")
        if not single.has_signal:
            names = [inputs.paths[i].name] if per_image else [p.name for p in inputs.paths]
            shown = ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")
            raise InvlightError(
                f"{shown}: no signal: the {int(single.pixels_used)} used pixels average 0 or less in every "
                "channel (all-black images? check the exposure and the files); nothing to fit")

    if Path(sys.argv[0]).name in ("invlight", "__main__.py") and sys.argv[1:2] == ["fit"]:
        command = shlex.join(["invlight", *sys.argv[1:]])
    else:  # called in-process (tests, notebooks): the essentials
        capture = [] if mesh is None else ["--mesh", mesh, "--cameras", str(cameras)] + (["--flat"] if flat else []) + (
            ["--shadows", "--samples", str(samples)] if shadows else []) + (
            ["--light-order", str(light_order)] if light_order != 2 else [])
        if model != "sh":
            capture += ["--model", model, "--lights", str(lights), "--ambient", ambient]
            if erode:
                capture += ["--erode", str(erode)]
        if exposure != "shared":
            capture += ["--exposure", exposure]
        command = shlex.join(["invlight", "fit", *map(str, paths), *capture, "-o", str(output)])
    normals_source = ({"normals": str(normals_path)} if mesh is None else
                      il.capture.capture_source(mesh, cameras, smooth=not flat,
                                                shadow_samples=samples if shadows and model == "sh" else None,
                                                visibility=shadows and model == "directional"))
    source = {
        "images": [str(p) for p in inputs.paths],
        **normals_source,
        "mask": None if mask is None else str(mask),
        "albedo": ("estimate: one map shared by the images, " + estimated.scale
                   + f", {estimated.unestimated} used pixels without an estimate (0 in the map)"
                   + (f", written to {albedo_out}" if albedo_out is not None else "")
                   + highlights_note(estimated.highlights, len(inputs.paths))
                   + reflectance_note(estimated.reflectance)) if estimated is not None
        else "unknown" if not inputs.albedo_known else (albedo or "1"),
        "encodings": sorted(set(inputs.encodings)),
    }
    # The frame is the normals': name where that comes from, not only the label.
    if mesh is not None:
        frame_title = f"{frame} frame: the frame of the cameras in {cameras.name}"
    elif frame_given:
        frame_title = f"{frame} frame, as --frame says {normals_path.name} is"
    else:
        frame_title = f"the frame of {normals_path.name}, taken as world; --frame names another"
    hints = command_hints(mesh=mesh, shadows=shadows)
    written: list[Path] = []
    try:
        for i, single in enumerate(fits):
            title = f"{inputs.paths[i].name}" if per_image else f"{count} image{'s' if count > 1 else ''}, {int(single.pixels_used)} pixels"
            # Plain text (no rich markup or highlighting): the library's report, as str(result).
            if model == "sh":
                report = il.fit.format_report(single, title=f"lighting coefficients L_lm ({frame_title}), {title}",
                                              image_names=[p.name for p in inputs.paths], hints=hints)
            else:
                report = il.fit.format_lights(single, title=f"directional lights ({frame_title}), {title}",
                                              hints=hints)
            stdout().print(report, markup=False, highlight=False, soft_wrap=True)
            # Light of order > 2 (--light-order): the file's "coefficients" are its order-2 part,
            # what every reader of 9 × 3 files takes; the whole light is an entry of its own.
            light = np.asarray(single.coeffs, np.float64)
            coeffs = light[:9]
            higher_order = light if light.shape[0] > 9 else None
            if irradiance_map is not None:

                target = _indexed(irradiance_map, i, len(fits))
                values = il.prefiltering.irradiance_map(light, format="latlong", shape=(32, 64), frame=frame)
                written.append(il.io.write_image(target, np.asarray(values, np.float32)))
            if preview is not None:

                # A labelled figure, not io.write_preview's tone-mapped PNG: its colour bar
                # reads the linear values, which a tone curve would not keep.
                written.append(il.io.write_labelled_panels(
                    _indexed(preview, i, len(fits)), _sphere_preview(light, frame),
                    titles=[title for title, _ in preview_views()],
                    title=f"a white sphere under the recovered lighting ({title})",
                    value_label="radiance a E/π of albedo 1 (linear, per channel)"))
            metadata = {
                **({} if model == "sh" else {"lights": single.lights()}),
                **({} if exposure == "shared" else {"per_image_exposure": single.exposure_entry([p.name for p in inputs.paths])}),
                "fit": single.statistics(hints),
                "source": source if not per_image else dict(source, images=[source["images"][i]]),
                "command": command,
            }
            written.append(il.io.write_coefficients(_indexed(output, i, len(fits)), coeffs, frame=frame,
                                                    metadata=metadata, higher_order=higher_order))
            if report_page is not None:
                written.append(_write_report(_indexed(report_page, i, len(fits)), coeffs, frame, metadata, inputs,
                                             transfer, i if per_image else None, mesh))
        if albedo_out is not None:
            written.append(il.io.write_image(albedo_out, estimated.albedo.astype(np.float32))
                           if albedo_out.suffix.lower() == ".exr" else il.io.write_npy(albedo_out, estimated.albedo))
        if residuals is not None:
            tiles = _residual_image(inputs, result, per_image, transfer, light_order)
            _write_residuals(residuals, tiles, np.asarray(result.rms), [p.name for p in inputs.paths])
            written.append(residuals)
    except BaseException:
        for path in written:  # no partial set of outputs
            if Path(path).exists():
                os.unlink(path)
        raise
    for path in written:
        stderr().print(f"wrote {path}")


def reflectance_note(reflectance) -> str:
    """What ``source.albedo`` says of the joint estimator ("" for the alternation)."""
    if reflectance is None:
        return ""
    return (f"; lights, albedo and a white GGX lobe fitted jointly (specular albedo {reflectance.specular:.4g}, "
            f"roughness {reflectance.roughness:.3g}; {reflectance.robust} loss, {reflectance.rounds} rounds on "
            f"{reflectance.pixels} pixels: {reflectance.message})")


def command_hints(*, mesh, shadows: bool):
    """The verdict's remedies as this command's options (:class:`invlight.fit.Hints`): a robust
    loss, the prior, and ``--shadows`` when the images came with ``--mesh`` and ``--cameras``
    (so cast shadows can be modelled) and were fitted without it."""
    return il.fit.Hints(robust="--robust huber or --robust cauchy", nonnegative="--nonnegative",
                        shadows="--shadows" if mesh is not None and not shadows else None)


def highlights_note(highlights, count: int) -> str:
    """What the coefficient file's ``source.albedo`` says of the highlight cue ("" when not tried)."""
    if highlights is None:
        return ""
    if highlights.used:
        return (f"; lights corrected by a common map fitted to the specular highlights of {highlights.count} of "
                f"{count} photos (median misfit {highlights.spread:.2f} degrees)")
    return f"; specular highlights not used: {highlights.message}"
