"""``invlight render``: an image (or a vertex-coloured mesh) of a Lambertian object under lighting.

LIGHTING is a coefficient file (.json / .npy: the 9-term model, eq 7) or an environment map
(the brute-force integral of eq 1 over the whole map). The object is a normal map (--normals)
or a mesh (--mesh FILE or a primitive name) seen by a camera.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import typer

import invlight as il
from invlight.cli._common import UsageError, app, run_command, stderr
from invlight.cli._progress import ProgressReport
from invlight.cli._options import (FRAME_HELP, IMAGE_WRITE_SUFFIXES, MAP_FORMATS, MESH_OUTPUT_SUFFIXES, PRIMITIVES,
                                   PROJECTIONS, check_choice, check_map_format, listing)
from invlight.errors import InvlightError


def parse_vector(option: str, text: str) -> tuple[float, float, float]:
    """'1,2,3' → (1.0, 2.0, 3.0), with an error naming ``option``."""
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise UsageError(f"{option} must be three numbers x,y,z; got {text!r}")
    return values


def parse_size(text: str) -> tuple[int, int]:
    """'128' or '160x120' (width × height) → (width, height)."""
    parts = text.lower().split("x")
    try:
        numbers = [int(part) for part in parts]
    except ValueError:
        numbers = []
    if len(numbers) not in (1, 2) or min(numbers, default=0) < 1:
        raise UsageError(f"--size must be N or WIDTHxHEIGHT (positive integers); got {text!r}")
    return (numbers[0], numbers[-1])


def _albedo(text: str, pixel_shape):
    import numpy as np

    parts = text.split(",")
    try:
        values = [float(part) for part in parts]
    except ValueError:
        values = None
    if values is not None:
        if len(values) not in (1, 3) or not all(math.isfinite(v) for v in values):
            raise InvlightError(f"--albedo must be a number, r,g,b, or an image file; got {text!r}")
        return values[0] if len(values) == 1 else np.asarray(values, np.float32)

    texture = il.io.read_image(Path(text))
    if texture.shape[:2] != tuple(pixel_shape):
        raise InvlightError(
            f"{text}: albedo image is {texture.shape[1]}x{texture.shape[0]} but the rendering is "
            f"{pixel_shape[1]}x{pixel_shape[0]}"
        )
    return texture


def _read_lighting(path: Path, format: str):

    if path.suffix.lower() in (".json", ".npy"):
        if format != "auto":
            raise InvlightError(f"--format applies to environment maps; {path} is a coefficient file")
        coeffs, document = il.io.read_coefficients(path, with_document=True)
        frame = document.get("frame", "world")
        if frame != "world":
            import numpy as np

            coeffs = np.asarray(il.frames.change_frame(coeffs, source=frame, target="world"), np.float64)
        return coeffs, None
    image, map_format = il.io.read_envmap(path, format=format)
    return image, map_format


def _camera(mesh, projection, eye, target, up, size, fov, view_height):
    import numpy as np


    centre = np.asarray(mesh.bounds, np.float64).mean(axis=0)
    # The sphere about the bounding box's centre that holds every vertex: the view must fit it.
    radius = float(np.max(np.linalg.norm(np.asarray(mesh.vertices) - centre, axis=1)))
    target = centre if target is None else np.asarray(parse_vector("--target", target))
    if eye is None:
        direction = np.array([0.8, -0.45, 0.4])
        eye = target + 3.0 * radius * direction / np.linalg.norm(direction)
    else:
        eye = np.asarray(parse_vector("--eye", eye))
    width, height = parse_size(size)
    if fov is None:
        distance = float(np.linalg.norm(eye - centre))
        fov = 2.1 * math.degrees(math.asin(min(radius / distance, 0.99))) if distance > radius else 90.0
    return il.geometry.Camera(eye=tuple(eye), target=tuple(target), up=parse_vector("--up", up), width=width,
                              height=height, projection=projection,
                              view_height=2.1 * radius if view_height is None else view_height, fov=min(fov, 170.0))


def clipped_pixels(image, normals) -> tuple[int, int, float]:
    """(object pixels with a channel at or above 1, object pixels, their brightest value) of a
    linear ``image`` (H, W, 3) about to be written as PNG codes, which clip at 1 (the top code);
    object pixels are those with a normal (``normals`` (H, W, 3), (0, 0, 0) elsewhere)."""
    import numpy as np

    inside = np.any(np.asarray(normals) != 0, axis=-1)
    values = np.asarray(image)[inside]
    top = np.max(values, axis=-1) if values.size else np.zeros(0)
    return int(np.count_nonzero(top >= 1.0)), int(inside.sum()), float(top.max(initial=0.0))


def clipping_note(clipped, exposure: float, bit_depth: int) -> str:
    """The line after writing PNGs whose object pixels clipped: how many, and the ``--exposure``
    that brings the brightest to just below the top code; "" when none clipped."""
    count, total = sum(c for c, _, _ in clipped), sum(t for _, t, _ in clipped)
    if not count:
        return ""
    brightest = max(b for _, _, b in clipped)
    # 2^(e' - e) · brightest = 0.99: the brightest pixel just below the top code, rounded down.
    suggested = math.floor(100 * (exposure - math.log2(brightest / 0.99))) / 100
    return (f"{count:,} of {total:,} object pixels ({100 * count / total:.2g}%) reached the top {bit_depth}-bit "
            f"code and were clipped (brightest {brightest:.3g} × the top); --exposure {suggested:g} keeps them "
            "all below it, or write .exr for the linear values")


@app.command()
@run_command
def render(
    lighting: Path = typer.Argument(..., help="Coefficient file (.json/.npy) or environment map (.exr, .hdr, ...)."),
    output: Path = typer.Option(..., "--output", "-o",
                                help="Image (.exr linear, .png sRGB, .pfm, .hdr) or, with --mesh, a vertex-coloured .ply/.glb."),
    normals: Optional[Path] = typer.Option(None, "--normals", help="Normal map (.npy or .exr), (H, W, 3) or (N, H, W, 3): "
                                           "unit normals in the world frame, the lighting's (a coefficient file in "
                                           f"another frame is rotated to world first; frames: {FRAME_HELP}) "
                                           "An (N, H, W, 3) file renders every map: OUTPUT_000.png, OUTPUT_001.png, ..."),
    index: Optional[int] = typer.Option(None, "--index", help="Render only this map of an (N, H, W, 3) normal file (to OUTPUT)."),
    mesh: Optional[str] = typer.Option(None, "--mesh", help="Mesh file (OBJ, PLY, STL, GLB) or a primitive: "
                                       f"{listing(PRIMITIVES)}."),
    format: str = typer.Option("auto", "--format", "-f", help=f"Layout of an environment map: auto (from the file), {listing(MAP_FORMATS[1:])}."),
    camera: str = typer.Option("orthographic", "--camera", help=f"{listing(PROJECTIONS)} (with --mesh)."),
    eye: Optional[str] = typer.Option(None, "--eye", help="Camera position x,y,z (default: in front, above)."),
    target: Optional[str] = typer.Option(None, "--target", help="Point looked at x,y,z (default: the mesh's centre)."),
    up: str = typer.Option("0,0,1", "--up", help="Camera up direction x,y,z."),
    size: str = typer.Option("256", "--size", help="Image size N or WIDTHxHEIGHT."),
    fov: Optional[float] = typer.Option(None, "--fov", help="Perspective vertical field of view, degrees (default: fits the mesh)."),
    view_height: Optional[float] = typer.Option(None, "--view-height", help="Orthographic view height, world units (default: fits the mesh)."),
    flat: bool = typer.Option(False, "--flat", help="Face normals instead of interpolated vertex normals."),
    shadows: bool = typer.Option(False, "--shadows", help="Cast shadows (ray-traced visibility; with --mesh)."),
    albedo: str = typer.Option("1", "--albedo", help="Albedo: a number, r,g,b, an image of the output's size, or 'mesh' "
                                "(the mesh's vertex colours / texture)."),
    exposure: float = typer.Option(0.0, "--exposure", help="Scale by 2^EXPOSURE before writing."),
    bit_depth: int = typer.Option(8, "--bit-depth", help="PNG bit depth (8 or 16)."),
) -> None:
    """Render a Lambertian object (albedo · E / π) lit by coefficients or an environment map."""
    import numpy as np


    check_map_format("--format", format)
    if (normals is None) == (mesh is None):
        raise InvlightError("give exactly one of --normals FILE or --mesh FILE|PRIMITIVE")
    if bit_depth not in (8, 16):
        raise InvlightError(f"--bit-depth must be 8 or 16; got {bit_depth}")
    if not math.isfinite(exposure):
        raise InvlightError(f"--exposure must be finite; got {exposure}")
    suffix = output.suffix.lower()
    mesh_output = suffix in MESH_OUTPUT_SUFFIXES
    if suffix not in IMAGE_WRITE_SUFFIXES + MESH_OUTPUT_SUFFIXES:
        raise InvlightError(f"{output}: output must end in {', '.join(IMAGE_WRITE_SUFFIXES + MESH_OUTPUT_SUFFIXES)}")
    if mesh_output and mesh is None:
        raise InvlightError(f"{output}: a .ply/.glb output needs --mesh")
    if not output.parent.is_dir():
        raise InvlightError(f"{output}: folder {output.parent} does not exist")
    light, map_format = _read_lighting(lighting, format)

    gbuffer = None
    surface = None
    if mesh is not None:
        if Path(mesh).exists() or mesh not in PRIMITIVES:
            surface = il.geometry.load_mesh(Path(mesh))
        else:
            surface = il.geometry.primitive(mesh)
    if mesh_output:
        if shadows:
            raise InvlightError("--shadows applies to images, not to vertex colours")
        vertex_normals = np.asarray(surface.vertex_normals, np.float32)
        if albedo == "mesh":
            raise InvlightError("--albedo mesh applies to images; a .ply/.glb output takes a number or r,g,b")
        albedo_value = _albedo(albedo, (len(vertex_normals),))
        with ProgressReport("brute-force irradiance") as report:
            colors = il.render.render_image(light, vertex_normals, albedo=albedo_value, format=map_format,
                                            progress=report.callback(unit="vertices"))
        il.geometry.export_shaded_mesh(output, surface, colors, exposure=exposure)
        stderr().print(f"wrote {output} ({len(vertex_normals)} vertex colours)")
        return

    if surface is not None:
        check_choice("--camera", camera, PROJECTIONS)
        view = _camera(surface, camera, eye, target, up, size, fov, view_height)
        gbuffer = il.geometry.render_normals(surface, view, smooth=not flat)
        normal_map = gbuffer.normals
    else:
        if shadows:
            raise InvlightError("--shadows needs --mesh (the geometry that casts them)")
        normal_map = il.io.read_normal_map(normals)
        if normal_map.ndim == 4:
            if index is None:
                # Every map, one image each: OUTPUT_000.png, OUTPUT_001.png, ...
                targets = [output.with_name(f"{output.stem}_{i:03d}{output.suffix}")
                           for i in range(normal_map.shape[0])]
            elif not 0 <= index < normal_map.shape[0]:
                raise InvlightError(f"--index must be in [0, {normal_map.shape[0] - 1}]; got {index}")
            else:
                normal_map = normal_map[index]
        elif index is not None:
            raise InvlightError(f"--index applies to (N, H, W, 3) normal files; {normals} holds one map")
    if albedo == "mesh":
        if surface is None:
            raise InvlightError("--albedo mesh needs --mesh (a mesh with vertex colours or a texture)")
        albedo_value = il.geometry.surface_albedo(surface, gbuffer)
    else:
        albedo_value = _albedo(albedo, normal_map.shape[-3:-1])
    maps = [gbuffer if gbuffer is not None else normal_map] if normal_map.ndim == 3 else list(normal_map)
    if normal_map.ndim == 3:
        targets = [output]
    options = {"bit_depth": bit_depth} if suffix == ".png" else {}
    written: list[Path] = []
    clipped: list[tuple[int, int, float]] = []  # per .png: (clipped, object pixels, brightest value)
    try:
        # One report over all the maps; only the brute-force integral over an environment map calls it.
        with ProgressReport("brute-force irradiance") as report:
            for part, (target, source) in enumerate(zip(targets, maps)):
                image = il.render.render_image(light, source, albedo=albedo_value, format=map_format,
                                               shadows=shadows, mesh=surface, progress=report.callback(part, len(maps)))
                image = image * np.float32(2.0 ** exposure)
                written.append(il.io.write_image(target, image, **options))
                if suffix == ".png":
                    clipped.append(clipped_pixels(image, source.normals if gbuffer is not None else source))
    except BaseException:
        for path in written:  # all the maps or none
            Path(path).unlink(missing_ok=True)
        raise
    for path in written:
        stderr().print(f"wrote {path} ({image.shape[1]}x{image.shape[0]})")
    if clipped:
        note = clipping_note(clipped, exposure, bit_depth)
        if note:
            stderr().print(note, markup=False, highlight=False, soft_wrap=True)
