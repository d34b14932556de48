"""NeRF / instant-ngp / nerfstudio ``transforms.json`` camera files.

The format (original NeRF's Blender scenes; instant-ngp, docs/nerf_dataset_tips.md and
scripts/colmap2nerf.py; nerfstudio, "Data conventions", docs.nerf.studio/quickstart/
data_conventions.html):

- ``frames``: a list of ``{"file_path": ..., "transform_matrix": 4 × 4}``; the matrix is
  **camera-to-world** in the OpenGL/Blender camera convention (x right, y up, z backward: the
  camera looks along −z). invlight's cameras are OpenCV world-to-camera (x right, y down, z
  forward), so the camera's y and z axes are negated: c2w_opencv = c2w_gl · diag(1, −1, −1, 1),
  then R = R_c2wᵀ and t = −R · centre. The world frame is left as the file has it (instant-ngp's
  colmap2nerf.py also re-orients and rescales the world; that is a property of the data, not
  of the format).
- ``file_path``: relative to the folder of the json, with or without an extension (the
  Blender scenes write ``./train/r_0`` for ``train/r_0.png``).
- intrinsics, at the top level or per frame (a frame's value wins): ``fl_x``, ``fl_y``,
  ``cx``, ``cy``, ``w``, ``h`` in pixels, or the original NeRF's ``camera_angle_x`` (horizontal
  field of view in radians, fl_x = ½ w / tan(½ camera_angle_x), as instant-ngp's
  nerf_loader.cu computes; ``camera_angle_y`` likewise for fl_y, else fl_y = fl_x), the
  principal point defaulting to the image centre (w/2, h/2); ``k1``, ``k2``, ``p1``, ``p2``,
  ``k3`` OpenCV distortion when present. Without ``w``/``h`` the size is read from the image.
  Fisheye cameras (nerfstudio ``camera_model`` OPENCV_FISHEYE, instant-ngp ``is_fisheye``) are
  not supported.
- pixel coordinates: nerfstudio shoots the ray of pixel (i, j) through its centre, i.e. cx, cy
  are in coordinates whose upper-left pixel centre is (0.5, 0.5) (its COLMAP converter copies
  COLMAP's cx, cy unchanged, as does instant-ngp's colmap2nerf.py): invlight's convention, so
  cx, cy are used as is. (The original NeRF code cast rays through integer pixel positions
  with the principal point at W/2, half a pixel off this convention.)
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from invlight.cameras import PinholeCamera
from invlight.errors import InvlightError
from invlight.io._files import atomic_write, check_readable
from invlight.io._images import image_size

__all__ = ["read_transforms", "write_transforms", "resolve_image_path", "IMAGE_EXTENSIONS"]

_GL_TO_CV = np.diag([1.0, -1.0, -1.0, 1.0])
_INTRINSICS = ("fl_x", "fl_y", "cx", "cy", "w", "h", "camera_angle_x", "camera_angle_y",
               "k1", "k2", "k3", "k4", "p1", "p2", "camera_model", "is_fisheye")
IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".exr", ".hdr", ".pfm", ".tif", ".tiff", ".JPG",
                    ".PNG", ".JPEG")


def resolve_image_path(root, name) -> Path | None:
    """The existing image file that ``name`` refers to under ``root``, or ``None``.

    ``name`` may lack its extension (NeRF's ``file_path``); the extensions of
    :data:`IMAGE_EXTENSIONS` are then tried in order.
    """
    path = Path(root) / name
    if path.is_file():
        return path
    for extension in IMAGE_EXTENSIONS:
        candidate = path.with_name(path.name + extension)
        if candidate.is_file():
            return candidate
    return None


def _image_size(path: Path, root: Path, name: str) -> tuple[int, int]:
    image = resolve_image_path(root, name)
    if image is None:
        raise InvlightError(f"{path}: frame {name!r} gives no image size (w, h) and its image "
                            f"does not exist under {root}")
    try:
        return image_size(image)
    except InvlightError as error:
        raise InvlightError(f"{path}: frame {name!r} gives no image size (w, h) and its image "
                            f"cannot be read ({error})") from None


def _number(path: Path, where: str, key: str, value) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InvlightError(f"{path}: {where}: {key} must be a finite number; got {value!r}")
    return float(value)


def _frame_camera(path: Path, root: Path, index: int, top: dict, frame: dict) -> tuple[str, PinholeCamera]:
    where = f"frame {index}"
    if not isinstance(frame, dict):
        raise InvlightError(f"{path}: {where} must be an object; got {type(frame).__name__}")
    name = frame.get("file_path")
    if not isinstance(name, str) or not name:
        raise InvlightError(f"{path}: {where} has no file_path (a string)")
    where = f"frame {index} ({name})"
    values = {key: top[key] for key in _INTRINSICS if key in top}
    values.update({key: frame[key] for key in _INTRINSICS if key in frame})
    model = values.get("camera_model", "OPENCV")
    if model != "OPENCV" or values.get("is_fisheye"):
        raise InvlightError(f"{path}: {where}: camera model "
                            f"{'is_fisheye' if values.get('is_fisheye') else model} is not "
                            f"supported; only the OpenCV pinhole model (camera_model OPENCV) is")
    if "w" in values and "h" in values:
        width, height = values["w"], values["h"]
    elif "w" in values or "h" in values:
        raise InvlightError(f"{path}: {where}: has only one of w and h")
    else:
        width, height = _image_size(path, root, name)
    for key, value in (("w", width), ("h", height)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value != int(value) or value < 1:
            raise InvlightError(f"{path}: {where}: {key} must be a positive integer; got {value!r}")
    width, height = int(width), int(height)
    if "fl_x" in values:
        fx = _number(path, where, "fl_x", values["fl_x"])
    elif "camera_angle_x" in values:
        angle = _number(path, where, "camera_angle_x", values["camera_angle_x"])
        if not 0 < angle < math.pi:
            raise InvlightError(f"{path}: {where}: camera_angle_x must be in (0, π) radians; got {angle!r}")
        fx = 0.5 * width / math.tan(0.5 * angle)
    else:
        raise InvlightError(f"{path}: {where}: no focal length: expected fl_x or camera_angle_x")
    if "fl_y" in values:
        fy = _number(path, where, "fl_y", values["fl_y"])
    elif "camera_angle_y" in values:
        angle = _number(path, where, "camera_angle_y", values["camera_angle_y"])
        if not 0 < angle < math.pi:
            raise InvlightError(f"{path}: {where}: camera_angle_y must be in (0, π) radians; got {angle!r}")
        fy = 0.5 * height / math.tan(0.5 * angle)
    else:
        fy = fx
    cx = _number(path, where, "cx", values["cx"]) if "cx" in values else width / 2
    cy = _number(path, where, "cy", values["cy"]) if "cy" in values else height / 2
    distortion = {key: _number(path, where, key, values[key])
                  for key in ("k1", "k2", "k3", "p1", "p2") if key in values}
    if values.get("k4", 0):
        raise InvlightError(f"{path}: {where}: k4 = {values['k4']!r} (a fisheye coefficient) is "
                            f"not supported")
    try:
        matrix = np.array(frame.get("transform_matrix"), dtype=np.float64)
    except (TypeError, ValueError):
        raise InvlightError(f"{path}: {where}: transform_matrix must be a 4 × 4 array of numbers; "
                            f"got {frame.get('transform_matrix')!r}") from None
    if matrix.shape == (3, 4):
        matrix = np.vstack([matrix, [0.0, 0.0, 0.0, 1.0]])
    if matrix.shape != (4, 4) or not np.all(np.isfinite(matrix)):
        raise InvlightError(f"{path}: {where}: transform_matrix must be a finite 4 × 4 array; got "
                            f"shape {matrix.shape}")
    if not np.allclose(matrix[3], [0.0, 0.0, 0.0, 1.0], atol=1e-9):
        raise InvlightError(f"{path}: {where}: transform_matrix's last row must be [0, 0, 0, 1]; "
                            f"got {matrix[3].tolist()}")
    camera_to_world = matrix @ _GL_TO_CV
    rotation = camera_to_world[:3, :3].T
    try:
        camera = PinholeCamera(fx=fx, fy=fy, cx=cx, cy=cy, width=width, height=height,
                               R=rotation, t=-rotation @ camera_to_world[:3, 3], **distortion)
    except InvlightError as error:
        message = str(error).replace("camera R", "transform_matrix's rotation (transposed)")
        raise InvlightError(f"{path}: {where}: {message}") from None
    return name, camera


def read_transforms(path) -> list[tuple[str, PinholeCamera]]:
    """Read a ``transforms.json`` (conventions: module docstring).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    list of (str, PinholeCamera)
        (file_path as written, camera) in the order of ``frames``.
    """
    path = check_readable(path, "transforms.json camera file")
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InvlightError(f"{path}: not a JSON file ({error})") from None
    if not isinstance(document, dict) or not isinstance(document.get("frames"), list):
        raise InvlightError(f"{path}: a transforms.json needs a 'frames' list")
    if not document["frames"]:
        raise InvlightError(f"{path}: 'frames' is empty")
    return [_frame_camera(path, path.parent, index, document, frame)
            for index, frame in enumerate(document["frames"])]


def _intrinsics(camera: PinholeCamera) -> dict:
    values = {"camera_model": "OPENCV", "w": camera.width, "h": camera.height,
              "fl_x": camera.fx, "fl_y": camera.fy, "cx": camera.cx, "cy": camera.cy,
              # For readers of the original NeRF format, which know only the field of view.
              "camera_angle_x": 2.0 * math.atan(0.5 * camera.width / camera.fx),
              "camera_angle_y": 2.0 * math.atan(0.5 * camera.height / camera.fy)}
    values.update({key: value for key, value in camera.distortion_dict().items() if value != 0})
    return values


def write_transforms(path, cameras) -> Path:
    """Write a ``transforms.json`` (camera-to-world, OpenGL camera axes; intrinsics in pixels).

    Intrinsics shared by every camera are written once at the top level, otherwise per frame.

    Parameters
    ----------
    path : str or Path
    cameras : sequence of (str, PinholeCamera)
        ``file_path`` (relative to the json's folder) and camera of each frame.

    Returns
    -------
    Path
    """
    path = Path(path)
    frames = []
    intrinsics = []
    for index, entry in enumerate(cameras):
        if not (isinstance(entry, tuple) and len(entry) == 2 and isinstance(entry[1], PinholeCamera)):
            raise InvlightError(f"cameras must be (file_path, PinholeCamera) pairs; item {index} is "
                                f"{type(entry).__name__}")
        name, camera = entry
        if not isinstance(name, str) or not name:
            raise InvlightError(f"a transforms.json frame needs a file_path; item {index} has {name!r}")
        intrinsics.append(_intrinsics(camera))
        frames.append({"file_path": name,
                       "transform_matrix": (camera.camera_to_world() @ _GL_TO_CV).tolist()})
    if not frames:
        raise InvlightError(f"{path}: no cameras to write")
    shared = all(values == intrinsics[0] for values in intrinsics)
    document = dict(intrinsics[0]) if shared else {}
    if not shared:
        for frame, values in zip(frames, intrinsics):
            frame.update(values)
    document["frames"] = frames
    return atomic_write(path, json.dumps(document, indent=2, allow_nan=False) + "\n")
