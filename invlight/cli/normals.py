"""``invlight normals``: the normal maps ``invlight fit`` needs, from a real capture.

Three sources, one at a time:

- ``MESH --cameras FILE``: the mesh seen by every camera of a COLMAP model (text or binary), a
  transforms.json or an OpenCV calibration; (N, H, W, 3) world-frame normals, one map per
  image, sorted by image name (the order ``invlight fit`` reads a folder in) unless
  ``--order file``; ``--mask``/``--depth`` write the coverage and z-depth too;
- ``--depth FILE (--cameras FILE | --intrinsics fx,fy,cx,cy)``: a depth map back-projected;
- ``--sphere cx,cy,r --size W,H [--intrinsics ...]``: a ball in a photo.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import typer

import invlight as il
from invlight.cli._capture import ray_casting_progress
from invlight.cli._common import app, run_command, stderr
from invlight.errors import InvlightError

_ORDERS = ("name", "file")


def _numbers(option: str, text: str, count: int, what: str) -> tuple[float, ...]:
    try:
        values = tuple(float(part) for part in text.split(","))
    except ValueError:
        values = ()
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise InvlightError(f"{option} must be {what}; got {text!r}")
    return values


def _size(text: str) -> tuple[int, int]:
    parts = text.lower().replace("x", ",").split(",")
    try:
        numbers = [int(part) for part in parts]
    except ValueError:
        numbers = []
    if len(numbers) != 2 or min(numbers) < 1:
        raise InvlightError(f"--size must be W,H (two positive integers); got {text!r}")
    return numbers[0], numbers[1]


def _check_images(camera_file: Path, cameras, images: Optional[Path]) -> None:
    """Check the images the cameras name: they exist (under --images, or beside the camera
    file when any of them is there) and each has its camera's size."""
    kind = il.io.detect_camera_format(camera_file)
    if kind == "opencv":
        if images is not None:
            raise InvlightError(f"{camera_file}: an OpenCV calibration names no images, so "
                                f"--images has nothing to check")
        return
    if images is not None:
        if not images.is_dir():
            raise InvlightError(f"{images}: --images folder does not exist")
        root = images
    else:
        root = il.io.image_root_of(camera_file, kind)
        if not any(il.io.resolve_image_path(root, name) is not None for name, _ in cameras):
            return  # no images beside the cameras: nothing to check against
    paths = il.io.check_camera_images(camera_file, cameras, image_root=root)
    il.capture.check_image_sizes(paths, range(len(cameras)), cameras, camera_file)


def _write_all(outputs: list[tuple[Path, object]]) -> None:
    """Write every (path, array) atomically; if one fails, remove those already written."""
    written = []
    try:
        for path, array in outputs:
            il.io.atomic_write(path, il.io.npy_bytes(array))
            written.append(path)
    except BaseException:
        for path in written:
            path.unlink(missing_ok=True)
        raise


def _check_outputs(outputs: dict[str, Optional[Path]], inputs: list[Path]) -> None:
    seen: dict[Path, str] = {}
    resolved_inputs = {path.resolve() for path in inputs}
    for option, path in outputs.items():
        if path is None:
            continue
        if path.suffix.lower() != ".npy":
            raise InvlightError(f"{path}: {option} must be a .npy file")
        if not path.parent.is_dir():
            raise InvlightError(f"{path}: folder {path.parent} does not exist")
        key = path.resolve()
        if key in seen:
            raise InvlightError(f"{path}: given to both {seen[key]} and {option}")
        if key in resolved_inputs:
            raise InvlightError(f"{path}: {option} would overwrite an input")
        seen[key] = option


def _pick_camera(cameras, index: Optional[int], camera_file: Path, what: str):
    if index is None:
        if len(cameras) != 1:
            raise InvlightError(f"{camera_file}: holds {len(cameras)} cameras; choose the one "
                                f"{what} with --index")
        return cameras[0][1]
    if not 0 <= index < len(cameras):
        raise InvlightError(f"--index must be in [0, {len(cameras) - 1}]; got {index}")
    return cameras[index][1]


@app.command()
@run_command
def normals(
    mesh: Optional[str] = typer.Argument(
        None, help="Mesh file (OBJ, PLY, STL, GLB, ...) in the cameras' world frame, or a "
        "primitive name (icosphere, box, ...)."),
    output: Path = typer.Option(..., "--output", "-o", help="Normal maps (.npy): (N, H, W, 3) "
                                "for MESH, (H, W, 3) for one depth map or a ball."),
    cameras: Optional[Path] = typer.Option(
        None, "--cameras", help="COLMAP model folder (text or binary), transforms.json or "
        "OpenCV calibration (YAML/XML/JSON/.npz), told apart by content."),
    depth: Optional[Path] = typer.Option(
        None, "--depth", help="With MESH: where to write the z-depth maps (.npy, 0 = "
        "background). Without MESH: the depth map to read (.npy or .exr, z-depth along the "
        "optical axis; 0, NaN, Inf = hole)."),
    sphere: Optional[str] = typer.Option(None, "--sphere", help="A ball in a photo: its outline "
                                         "circle cx,cy,r in pixels (upper-left pixel centre at 0.5,0.5)."),
    size: Optional[str] = typer.Option(None, "--size", help="Image size W,H (with --sphere)."),
    intrinsics: Optional[str] = typer.Option(
        None, "--intrinsics", help="fx,fy,cx,cy in pixels (upper-left pixel centre at 0.5,0.5; "
        "OpenCV's cx + 0.5): a camera at the origin, OpenCV axes."),
    mask: Optional[Path] = typer.Option(None, "--mask", help="Also write the coverage masks (.npy bool)."),
    flat: bool = typer.Option(False, "--flat", help="Face normals instead of interpolated vertex normals."),
    images: Optional[Path] = typer.Option(
        None, "--images", help="Folder of the images the cameras name: each must exist and "
        "have its camera's size (default: checked when they are beside the camera file)."),
    order: str = typer.Option("name", "--order", help="MESH maps in image-name order (name: "
                              "as invlight fit reads a folder) or in the camera file's (file)."),
    index: Optional[int] = typer.Option(None, "--index", help="Which camera of --cameras an "
                                        "(H, W) depth map or a ball belongs to."),
    max_jump: float = typer.Option(0.05, "--max-jump", help="Depth discontinuity: relative jump "
                                   "between neighbouring pixels."),
) -> None:
    """Normal maps from a mesh and cameras, a depth map, or a ball in a photo."""
    import numpy as np

    if order not in _ORDERS:
        raise InvlightError(f"--order must be one of {', '.join(_ORDERS)}; got {order!r}")
    sources = [name for name, given in (("MESH", mesh is not None),
                                        ("--depth", depth is not None and mesh is None),
                                        ("--sphere", sphere is not None)) if given]
    if len(sources) != 1:
        raise InvlightError("give exactly one of MESH --cameras FILE, --depth FILE or --sphere "
                            f"cx,cy,r; got {' and '.join(sources) if sources else 'none'}")
    if cameras is not None and intrinsics is not None:
        raise InvlightError("give --cameras or --intrinsics, not both")

    if mesh is not None:

        if cameras is None:
            raise InvlightError("MESH needs --cameras FILE (the cameras that see it)")
        for option, value in (("--intrinsics", intrinsics), ("--size", size), ("--index", index)):
            if value is not None:
                raise InvlightError(f"{option} does not apply to MESH (the cameras file gives them)")
        _check_outputs({"--output": output, "--mask": mask, "--depth": depth}, [cameras])
        surface = il.geometry.load_mesh_or_primitive(mesh)
        views = il.io.read_cameras(cameras)
        _check_images(cameras, views, images)
        if order == "name" and all(name is not None for name, _ in views):
            views = sorted(views, key=lambda entry: entry[0])
        with ray_casting_progress() as bar:
            task = bar.add_task("cameras", total=len(views))
            result = il.capture.mesh_normals(surface, views, smooth=not flat,
                                             progress=lambda done, total: bar.update(task, completed=done))
        outputs = [(output, result.normals)]
        outputs += [(mask, result.mask)] if mask is not None else []
        outputs += [(depth, result.depth)] if depth is not None else []
        _write_all(outputs)
        count, height, width = result.mask.shape
        stderr().print(f"wrote {output} ({count} normal maps, {width}x{height}, "
                       f"{'image-name' if order == 'name' else 'camera-file'} order)")
        return

    for option, value in (("--flat", flat or None), ("--images", images)):
        if value is not None:
            raise InvlightError(f"{option} applies to MESH only")
    if depth is not None:

        if size is not None:
            raise InvlightError("--size does not apply to --depth (the depth map has one)")
        _check_outputs({"--output": output, "--mask": mask},
                       [depth] + ([cameras] if cameras is not None else []))
        depth_map = il.io.read_depth_map(depth)
        if cameras is not None:
    
            views = il.io.read_cameras(cameras)
            if depth_map.ndim == 3:
                if len(views) != depth_map.shape[0]:
                    raise InvlightError(f"{depth}: holds {depth_map.shape[0]} depth maps but "
                                        f"{cameras} has {len(views)} cameras")
                if index is not None:
                    raise InvlightError("--index applies to an (H, W) depth map")
                chosen = [camera for _, camera in views]
            else:
                chosen = [_pick_camera(views, index, cameras, "the depth map belongs to")]
        elif intrinsics is not None:
            if index is not None:
                raise InvlightError("--index applies to --cameras")
            values = _numbers("--intrinsics", intrinsics, 4, "four numbers fx,fy,cx,cy")
            chosen = [values] * (depth_map.shape[0] if depth_map.ndim == 3 else 1)
        else:
            raise InvlightError("--depth needs --cameras FILE or --intrinsics fx,fy,cx,cy")
        maps = depth_map if depth_map.ndim == 3 else depth_map[None]
        results = []
        for number, (plane, camera) in enumerate(zip(maps, chosen)):
            try:
                results.append(il.capture.depth_normals(plane, camera, max_relative_jump=max_jump))
            except InvlightError as error:
                where = f" (map {number})" if depth_map.ndim == 3 else ""
                raise InvlightError(f"{depth}{where}: {error}") from None
        normal_maps = np.stack([r.normals for r in results])
        masks = np.stack([r.mask for r in results])
        if depth_map.ndim == 2:
            normal_maps, masks = normal_maps[0], masks[0]
        _write_all([(output, normal_maps)] + ([(mask, masks)] if mask is not None else []))
        stderr().print(f"wrote {output} (normals of {int(masks.sum())} pixels"
                       f"{' in the world frame' if cameras is not None else ', camera frame'})")
        return


    circle = _numbers("--sphere", sphere, 3, "three numbers cx,cy,r (pixels)")
    if circle[2] <= 0:
        raise InvlightError(f"--sphere radius must be > 0 pixels; got {sphere!r}")
    _check_outputs({"--output": output, "--mask": mask}, [cameras] if cameras is not None else [])
    camera = None
    if cameras is not None:

        camera = _pick_camera(il.io.read_cameras(cameras), index, cameras, "the photo was taken with")
    elif intrinsics is not None:
        camera = _numbers("--intrinsics", intrinsics, 4, "four numbers fx,fy,cx,cy")
    if camera is None or not hasattr(camera, "rays"):
        if size is None:
            raise InvlightError("--sphere needs --size W,H (or --cameras, which gives it)")
    result = il.capture.sphere_normals_from_photo(circle[:2], circle[2],
                                                  size=_size(size) if size is not None else None,
                                                  intrinsics=camera)
    _write_all([(output, result.normals)] + ([(mask, result.mask)] if mask is not None else []))
    frame = ("world frame" if cameras is not None else
             "viewer frame: x right, y up, z towards the camera")
    kind = "perspective" if camera is not None else "orthographic"
    stderr().print(f"wrote {output} ({kind} ball of {int(result.mask.sum())} pixels, {frame})")
