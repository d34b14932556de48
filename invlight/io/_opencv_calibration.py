"""OpenCV camera calibrations: ``cv::FileStorage`` YAML/XML/JSON, and a plain JSON or ``.npz``.

Entries (the names OpenCV's calibration sample, samples/cpp/calibration.cpp, writes, and the
short names of the plain form):

- intrinsics: ``camera_matrix`` (or ``K``, ``cameraMatrix``), 3 × 3;
- distortion: ``distortion_coefficients`` (or ``dist``, ``D``, ``distCoeffs``, ``dist_coeffs``):
  OpenCV's order (k1, k2, p1, p2[, k3[, k4, k5, k6, …]]); only 4 or 5 coefficients are
  supported, or more when the rest are zero;
- image size: ``image_width`` and ``image_height`` (or ``width`` and ``height``);
- pose, world-to-camera (``cv2.solvePnP``'s and ``cv2.projectPoints``'s ``rvec``, ``tvec``):
  ``R`` (3 × 3) or ``rvec`` (a Rodrigues vector), and ``t`` (or ``tvec``, ``T``). Without a pose
  the camera frame is the world frame (R = I, t = 0).

Pixel coordinates: OpenCV puts pixel centres at integer coordinates (the upper-left pixel's
centre is (0, 0); e.g. calibrateCamera's documented default principal point is
((width − 1)/2, (height − 1)/2)), half a pixel off invlight's (COLMAP's) convention: reading
adds ½ to the file's cx, cy and writing subtracts it (COLMAP FAQ: cx_colmap = cx_opencv + 0.5).
"""

from __future__ import annotations

import json
import math
import re
import zipfile
from pathlib import Path

import numpy as np

from invlight.cameras import PinholeCamera
from invlight.errors import InvlightError
from invlight.io._files import atomic_write, check_readable
from invlight.io._limits import npy_header

__all__ = ["read_opencv_calibration", "write_opencv_calibration", "is_filestorage"]

_NAMES = {
    "K": ("camera_matrix", "K", "cameraMatrix"),
    "dist": ("distortion_coefficients", "dist", "D", "distCoeffs", "dist_coeffs"),
    "R": ("R", "rotation_matrix"),
    "rvec": ("rvec",),
    "t": ("t", "tvec", "T"),
    "width": ("image_width", "width"),
    "height": ("image_height", "height"),
}


def is_filestorage(head: bytes) -> bool:
    """Whether a file starting with ``head`` is a ``cv::FileStorage`` YAML or XML document."""
    text = head.lstrip(b"\xef\xbb\xbf").lstrip()
    return (text.startswith(b"%YAML") or text.startswith(b"<?xml") or b"opencv_storage" in text
            or b"!!opencv-matrix" in text or b"opencv-matrix" in text)


# The largest entry of a calibration is 14 distortion coefficients; more is a damaged file.
_MAX_ENTRY_VALUES = 64


def _read_filestorage(path: Path) -> dict:
    import cv2

    try:
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as error:  # a parse error surfaces as either
        cause = error.__cause__ or error.__context__ or error
        message = str(cause).strip().splitlines()[-1] if str(cause).strip() else type(cause).__name__
        raise InvlightError(f"{path}: not a readable OpenCV FileStorage file ({message})") from None
    try:
        if not storage.isOpened():
            raise InvlightError(f"{path}: not a readable OpenCV FileStorage file")
        values = {}
        for key, names in _NAMES.items():
            for name in names:
                node = storage.getNode(name)
                if node.empty() or node.isNone():
                    continue
                if node.isInt() or node.isReal():
                    values[key] = node.real()
                elif node.isSeq():
                    if node.size() > _MAX_ENTRY_VALUES:
                        raise InvlightError(f"{path}: entry {name} holds {node.size()} values; a "
                                            f"calibration entry has at most {_MAX_ENTRY_VALUES}")
                    values[key] = [node.at(i).real() for i in range(node.size())]
                else:
                    _check_matrix_node(path, name, node)
                    matrix = node.mat()
                    if matrix is None:
                        raise InvlightError(f"{path}: entry {name} is not a matrix or a number")
                    values[key] = matrix
                values[f"{key}_name"] = name
                break
        return values
    except (cv2.error, UnicodeDecodeError) as error:
        # A damaged node: OpenCV asserts while reading it, or its text is not UTF-8.
        raise InvlightError(f"{path}: not a readable OpenCV FileStorage file "
                            f"({_cv_reason(error)})") from None
    finally:
        storage.release()


def _cv_reason(error: BaseException) -> str:
    """The useful line of an OpenCV error ("... error: (-215:Assertion failed) ... in function")."""
    text = str(error).strip()
    line = text.splitlines()[-1] if text else type(error).__name__
    return line.split(" error: ", 1)[-1][:200]


def _check_matrix_node(path: Path, name: str, node) -> None:
    """Refuse an ``opencv-matrix`` whose rows × cols × channels is not a calibration's size.

    ``node.mat()`` allocates what the header claims before it reads the data, so a damaged
    ``rows: 4000000000`` would ask for gigabytes.
    """
    if not node.isMap():
        raise InvlightError(f"{path}: entry {name} is not a matrix or a number")
    sizes = []
    for field in ("rows", "cols"):
        child = node.getNode(field)
        if child.empty() or not child.isInt():
            raise InvlightError(f"{path}: entry {name}: the matrix has no integer {field}")
        sizes.append(int(child.real()))
    type_node = node.getNode("dt")
    type_text = type_node.string() if not type_node.empty() and type_node.isString() else ""
    channels = int(type_text[:-1]) if re.fullmatch(r"[0-9]{1,4}.", type_text) else 1
    count = sizes[0] * sizes[1] * channels
    if min(sizes) < 0 or count > _MAX_ENTRY_VALUES:
        raise InvlightError(f"{path}: entry {name} claims a {sizes[0]} × {sizes[1]} matrix "
                            f"({channels} channels); a calibration entry has at most "
                            f"{_MAX_ENTRY_VALUES} values")


def _read_npz(path: Path) -> dict:
    """The arrays of an ``.npz`` whose names a calibration uses, each header checked first.

    Only those members are read, and each only after its ``.npy`` header says it holds at most
    :data:`_MAX_ENTRY_VALUES` numbers: a member's header (or its compressed data) can claim
    gigabytes.
    """
    wanted = {name for names in _NAMES.values() for name in names}
    document = {}
    try:
        with zipfile.ZipFile(path) as archive:
            for member in archive.namelist():
                name = member[:-4] if member.endswith(".npy") else member
                if name not in wanted:
                    continue
                with archive.open(member) as stream:
                    shape, _ = npy_header(f"{path}[{member}]", stream)
                if math.prod(shape) > _MAX_ENTRY_VALUES:
                    raise InvlightError(f"{path}: entry {name} holds a {shape} array; a "
                                        f"calibration entry has at most {_MAX_ENTRY_VALUES} values")
                with archive.open(member) as stream:
                    # read_array reads the header's count of values, never the whole member.
                    document[name] = np.lib.format.read_array(stream, allow_pickle=False)
    except InvlightError:
        raise
    except Exception as error:  # zipfile, zlib and numpy raise several types for a broken archive
        text = str(error).strip()
        reason = text.splitlines()[0][:200] if text else type(error).__name__
        raise InvlightError(f"{path}: not a readable .npz file ({reason})") from None
    return document


def _read_plain(path: Path, document) -> dict:
    if not isinstance(document, dict):
        raise InvlightError(f"{path}: an OpenCV calibration must be an object with K; got "
                            f"{type(document).__name__}")
    values = {}
    for key, names in _NAMES.items():
        for name in names:
            if name in document:
                values[key] = document[name]
                values[f"{key}_name"] = name
                break
    return values


def _matrix(path: Path, values: dict, key: str, shapes, what: str) -> np.ndarray:
    name = values.get(f"{key}_name", key)
    try:
        array = np.asarray(values[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise InvlightError(f"{path}: {name} must be numbers ({what}); got {values[key]!r}") from None
    for shape in shapes:
        if array.size == math.prod(shape):
            array = array.reshape(shape)
            break
    else:
        raise InvlightError(f"{path}: {name} must be {what}; got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise InvlightError(f"{path}: {name} must be finite; got {array.tolist()}")
    return array


def _size(path: Path, values: dict, key: str):
    if key not in values:
        raise InvlightError(f"{path}: no image size: expected image_width and image_height "
                            f"(or width and height)")
    value = np.asarray(values[key], dtype=np.float64).reshape(-1)
    if value.size != 1 or not math.isfinite(value[0]) or value[0] != int(value[0]) or value[0] < 1:
        raise InvlightError(f"{path}: {values[f'{key}_name']} must be a positive integer; got "
                            f"{values[key]!r}")
    return int(value[0])


def _camera(path: Path, values: dict) -> PinholeCamera:
    import cv2

    if "K" not in values:
        raise InvlightError(f"{path}: no camera matrix: expected camera_matrix or K (3 × 3)")
    matrix = _matrix(path, values, "K", [(3, 3)], "a 3 × 3 camera matrix")
    if abs(matrix[0, 1]) > 1e-12 * abs(matrix[0, 0]) or np.any(matrix[2] != [0.0, 0.0, 1.0]) \
            or matrix[1, 0] != 0:
        raise InvlightError(f"{path}: {values['K_name']} must be [[fx, 0, cx], [0, fy, cy], "
                            f"[0, 0, 1]] (no skew); got {matrix.tolist()}")
    distortion = {}
    if "dist" in values:
        coefficients = np.asarray(values["dist"], dtype=np.float64).reshape(-1)
        if coefficients.size not in (0, 4, 5, 8, 12, 14) or not np.all(np.isfinite(coefficients)):
            raise InvlightError(f"{path}: {values['dist_name']} must be 4, 5, 8, 12 or 14 finite "
                                f"OpenCV coefficients (k1, k2, p1, p2[, k3, …]); got "
                                f"{coefficients.tolist()}")
        if np.any(coefficients[5:] != 0):
            raise InvlightError(f"{path}: {values['dist_name']}: only k1, k2, p1, p2, k3 are "
                                f"supported; got non-zero rational or thin-prism coefficients "
                                f"{coefficients[5:].tolist()}")
        distortion = dict(zip(("k1", "k2", "p1", "p2", "k3"), coefficients[:5].tolist()))
    if "R" in values:
        rotation = _matrix(path, values, "R", [(3, 3)], "a 3 × 3 rotation matrix")
    elif "rvec" in values:
        rotation = cv2.Rodrigues(_matrix(path, values, "rvec", [(3, 1)], "a Rodrigues vector "
                                                                         "(3 numbers)"))[0]
    else:
        rotation = np.eye(3)
    translation = (_matrix(path, values, "t", [(3,)], "a translation (3 numbers)")
                   if "t" in values else np.zeros(3))
    try:
        return PinholeCamera(fx=matrix[0, 0], fy=matrix[1, 1], cx=matrix[0, 2] + 0.5,
                             cy=matrix[1, 2] + 0.5, width=_size(path, values, "width"),
                             height=_size(path, values, "height"), R=rotation, t=translation,
                             **distortion)
    except InvlightError as error:
        raise InvlightError(f"{path}: {error}") from None


def read_opencv_calibration(path) -> list[tuple[None, PinholeCamera]]:
    """Read an OpenCV calibration (conventions: module docstring).

    Parameters
    ----------
    path : str or Path
        A ``cv::FileStorage`` file (YAML, XML, or JSON with ``opencv-matrix`` nodes), a plain
        JSON object, or a ``.npz``.

    Returns
    -------
    list of (None, PinholeCamera)
        One camera; the file names no image.
    """
    path = check_readable(path, "OpenCV calibration file")
    head = path.read_bytes()[:4096]
    if head.startswith(b"PK"):
        values = _read_plain(path, _read_npz(path))
    elif is_filestorage(head):
        values = _read_filestorage(path)
    else:
        try:
            document = json.loads(path.read_text(encoding="utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as error:
            raise InvlightError(f"{path}: not an OpenCV calibration (YAML, XML, JSON or .npz): "
                                f"{error}") from None
        if isinstance(document, dict) and any(isinstance(value, dict) and "type_id" in value
                                              for value in document.values()):
            values = _read_filestorage(path)  # cv::FileStorage's own JSON form
        else:
            values = _read_plain(path, document)
    return [(None, _camera(path, values))]


def write_opencv_calibration(path, camera: PinholeCamera) -> Path:
    """Write one camera as a ``cv::FileStorage`` YAML (or XML for a ``.xml`` path).

    Entries: image_width, image_height, camera_matrix (OpenCV pixel coordinates, cx − ½),
    distortion_coefficients (1 × 5), R (3 × 3), rvec and t (world-to-camera).

    Returns
    -------
    Path
    """
    import cv2

    if not isinstance(camera, PinholeCamera):
        raise InvlightError(f"camera must be a PinholeCamera; got {type(camera).__name__}")
    path = Path(path)
    suffix = ".xml" if path.suffix.lower() == ".xml" else ".yaml"
    storage = cv2.FileStorage(f"calibration{suffix}",
                              cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    storage.write("image_width", camera.width)
    storage.write("image_height", camera.height)
    storage.write("camera_matrix", camera.opencv_camera_matrix())
    storage.write("distortion_coefficients", camera.distortion.reshape(1, 5))
    storage.write("R", np.ascontiguousarray(camera.R))
    storage.write("rvec", cv2.Rodrigues(np.ascontiguousarray(camera.R))[0])
    storage.write("t", camera.t.reshape(3, 1).copy())
    return atomic_write(path, storage.releaseAndGetString())
