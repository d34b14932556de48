"""COLMAP sparse models: ``cameras.txt``/``images.txt`` and ``cameras.bin``/``images.bin``.

The layout follows COLMAP's own reader and writer, scripts/python/read_write_model.py, and its
documentation (doc/format.rst, "Output Format"):

- ``cameras.txt``: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]`` per line, ``#`` comments;
  ``cameras.bin``: uint64 count, then per camera int32 id, int32 model id, uint64 width,
  uint64 height, float64 params; little endian.
- ``images.txt``: two lines per image, ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` and the
  keypoints ``POINTS2D[] as (X, Y, POINT3D_ID)`` (ignored here); ``images.bin``: uint64 count,
  then per image int32 id, 4 float64 quaternion, 3 float64 translation, int32 camera id, the
  name as a NUL-terminated string, uint64 keypoint count and 24 bytes per keypoint.
- The pose is world-to-camera, the quaternion Hamilton (scalar first): x_cam = R x_world + t,
  the OpenCV camera frame (x right, y down, z forward), as :class:`PinholeCamera`.
- Pixel coordinates: "the upper left pixel center has coordinate (0.5, 0.5)"
  (src/colmap/sensor/models.h), which is invlight's own convention: cx, cy are copied as is.
- ``points3D.txt``/``.bin`` are not read; the writers write empty ones, so that the folder is
  a complete model COLMAP can import.

Camera models: SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV, and FULL_OPENCV when its
rational coefficients k4, k5, k6 are zero (models.h gives each parameter order).
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from invlight.cameras import PinholeCamera, quaternion_from_rotation, rotation_from_quaternion
from invlight.errors import InvlightError
from invlight.io._files import atomic_write, check_readable

__all__ = ["read_colmap", "write_colmap", "find_colmap_model", "COLMAP_MODEL_IDS"]

# model name -> (COLMAP model id, parameter names in COLMAP's order); "f" is fx = fy.
_COLMAP_MODELS = {
    "SIMPLE_PINHOLE": (0, ("f", "cx", "cy")),
    "PINHOLE": (1, ("fx", "fy", "cx", "cy")),
    "SIMPLE_RADIAL": (2, ("f", "cx", "cy", "k1")),
    "RADIAL": (3, ("f", "cx", "cy", "k1", "k2")),
    "OPENCV": (4, ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2")),
    "FULL_OPENCV": (6, ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")),
}
# Every model COLMAP defines, so that an unsupported one is named rather than "unknown".
COLMAP_MODEL_IDS = {0: "SIMPLE_PINHOLE", 1: "PINHOLE", 2: "SIMPLE_RADIAL", 3: "RADIAL",
                    4: "OPENCV", 5: "OPENCV_FISHEYE", 6: "FULL_OPENCV", 7: "FOV",
                    8: "SIMPLE_RADIAL_FISHEYE", 9: "RADIAL_FISHEYE", 10: "THIN_PRISM_FISHEYE"}
_NUM_PARAMS = {"OPENCV_FISHEYE": 8, "FOV": 5, "SIMPLE_RADIAL_FISHEYE": 4, "RADIAL_FISHEYE": 5,
               "THIN_PRISM_FISHEYE": 12}
_SUPPORTED = ", ".join(_COLMAP_MODELS)


def find_colmap_model(path) -> tuple[Path, str] | None:
    """The folder holding a COLMAP model at or under ``path`` and its kind ("bin" or "txt").

    Looks in ``path``, ``path/sparse/0`` and ``path/sparse``, in that order; binary files are
    preferred when both are present, as COLMAP does. ``None`` when there is no model.
    """
    path = Path(path)
    for folder in (path, path / "sparse" / "0", path / "sparse"):
        for kind in ("bin", "txt"):
            if (folder / f"cameras.{kind}").is_file() and (folder / f"images.{kind}").is_file():
                return folder, kind
    return None


def _camera_from_params(source: Path, where: str, model: str, width, height, params):
    if model not in _COLMAP_MODELS:
        raise InvlightError(f"{source}: {where}: camera model {model} is not supported "
                            f"(supported: {_SUPPORTED})")
    names = _COLMAP_MODELS[model][1]
    values = dict(zip(names, params))
    if "f" in values:
        values["fx"] = values["fy"] = values.pop("f")
    if model == "FULL_OPENCV":
        rational = [values.pop(name) for name in ("k4", "k5", "k6")]
        if any(value != 0 for value in rational):
            raise InvlightError(f"{source}: {where}: FULL_OPENCV camera with rational distortion "
                                f"(k4, k5, k6) = {tuple(rational)} is not supported; only k4 = k5 "
                                f"= k6 = 0 is")
    try:
        return PinholeCamera(width=width, height=height, model=model, **values)
    except InvlightError as error:
        raise InvlightError(f"{source}: {where}: {error}") from None


def _params_of(camera: PinholeCamera) -> tuple[str, list[float]]:
    model = camera.model
    values = {"f": camera.fx, **{name: getattr(camera, name) for name in
                                 ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")},
              "k4": 0.0, "k5": 0.0, "k6": 0.0}
    return model, [values[name] for name in _COLMAP_MODELS[model][1]]


# -- text ------------------------------------------------------------------------------------

def _read_text(path: Path, what: str) -> list[str]:
    check_readable(path, what)
    try:
        return path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as error:
        raise InvlightError(f"{path}: {what} is not UTF-8 text ({error})") from None


def _number(path: Path, number: int, text: str, kind):
    try:
        return kind(text)
    except ValueError:
        raise InvlightError(f"{path}: line {number}: expected {'an integer' if kind is int else 'a number'}"
                            f", got {text!r}") from None


def _read_cameras_text(path: Path) -> dict[int, PinholeCamera]:
    cameras = {}
    for number, line in enumerate(_read_text(path, "COLMAP cameras.txt"), start=1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split()
        if len(fields) < 4:
            raise InvlightError(f"{path}: line {number}: expected CAMERA_ID MODEL WIDTH HEIGHT "
                                f"PARAMS[], got {len(fields)} fields")
        camera_id = _number(path, number, fields[0], int)
        model = fields[1]
        width, height = (_number(path, number, text, int) for text in fields[2:4])
        params = [_number(path, number, text, float) for text in fields[4:]]
        expected = len(_COLMAP_MODELS[model][1]) if model in _COLMAP_MODELS else _NUM_PARAMS.get(model)
        if expected is None:
            raise InvlightError(f"{path}: line {number}: unknown camera model {model!r} "
                                f"(supported: {_SUPPORTED})")
        if len(params) != expected:
            raise InvlightError(f"{path}: line {number}: camera model {model} has {expected} "
                                f"parameters ({4 + expected} fields); got {len(params)} "
                                f"({len(fields)} fields)")
        if camera_id in cameras:
            raise InvlightError(f"{path}: line {number}: camera id {camera_id} appears twice")
        cameras[camera_id] = _camera_from_params(path, f"line {number}", model, width, height, params)
    return cameras


def _read_images_text(path: Path) -> list[tuple[int, str, np.ndarray, np.ndarray, int, str]]:
    lines = _read_text(path, "COLMAP images.txt")
    images = []
    index = 0
    while index < len(lines):
        line = lines[index].strip()
        number = index + 1
        index += 1
        if not line or line.startswith("#"):
            continue
        fields = line.split()
        if len(fields) != 10:
            raise InvlightError(f"{path}: line {number}: expected 10 fields IMAGE_ID QW QX QY QZ "
                                f"TX TY TZ CAMERA_ID NAME, got {len(fields)}")
        image_id = _number(path, number, fields[0], int)
        quaternion = np.array([_number(path, number, text, float) for text in fields[1:5]])
        translation = np.array([_number(path, number, text, float) for text in fields[5:8]])
        camera_id = _number(path, number, fields[8], int)
        images.append((image_id, fields[9], quaternion, translation, camera_id, f"line {number}"))
        # The POINTS2D line (possibly empty), skipped as COLMAP's reader does; it has 3k fields,
        # so a 10-field line is the next image (a file written without keypoint lines).
        if index < len(lines) and len(lines[index].split()) != 10:
            index += 1
    return images


def _cameras_text(cameras: dict[int, PinholeCamera]) -> str:
    lines = ["# Camera list with one line of data per camera:",
             "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
             f"# Number of cameras: {len(cameras)}"]
    for camera_id, camera in cameras.items():
        model, params = _params_of(camera)
        lines.append(" ".join([str(camera_id), model, str(camera.width), str(camera.height),
                               *(repr(float(p)) for p in params)]))
    return "\n".join(lines) + "\n"


def _images_text(images) -> str:
    lines = ["# Image list with two lines of data per image:",
             "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
             "#   POINTS2D[] as (X, Y, POINT3D_ID)",
             f"# Number of images: {len(images)}, mean observations per image: 0"]
    for image_id, name, quaternion, translation, camera_id in images:
        lines.append(" ".join([str(image_id), *(repr(float(v)) for v in quaternion),
                               *(repr(float(v)) for v in translation), str(camera_id), name]))
        lines.append("")
    return "\n".join(lines) + "\n"


# -- binary ----------------------------------------------------------------------------------

class _Reader:
    """Little-endian struct reads that name the file and say where a file was cut short."""

    def __init__(self, path: Path, what: str):
        self.path = check_readable(path, what)
        self.data = path.read_bytes()
        self.offset = 0

    def read(self, fmt: str, what: str):
        size = struct.calcsize("<" + fmt)
        if self.offset + size > len(self.data):
            raise InvlightError(f"{self.path}: truncated COLMAP binary file: {what} needs {size} "
                                f"bytes at offset {self.offset}, the file has {len(self.data)}")
        values = struct.unpack_from("<" + fmt, self.data, self.offset)
        self.offset += size
        return values

    def string(self, what: str) -> str:
        end = self.data.find(b"\x00", self.offset)
        if end < 0:
            raise InvlightError(f"{self.path}: truncated COLMAP binary file: {what} has no "
                                f"terminating NUL after offset {self.offset}")
        raw = self.data[self.offset:end]
        self.offset = end + 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise InvlightError(f"{self.path}: {what} is not UTF-8: {raw!r}") from None

    def finish(self):
        if self.offset != len(self.data):
            raise InvlightError(f"{self.path}: {len(self.data) - self.offset} unexpected bytes "
                                f"after the last record (offset {self.offset})")


def _read_cameras_binary(path: Path) -> dict[int, PinholeCamera]:
    reader = _Reader(path, "COLMAP cameras.bin")
    (count,) = reader.read("Q", "the camera count")
    cameras = {}
    for index in range(count):
        camera_id, model_id, width, height = reader.read("iiQQ", f"camera {index}")
        model = COLMAP_MODEL_IDS.get(model_id)
        if model is None:
            raise InvlightError(f"{path}: camera {camera_id}: unknown camera model id {model_id} "
                                f"(supported: {_SUPPORTED})")
        if model not in _COLMAP_MODELS:
            raise InvlightError(f"{path}: camera {camera_id}: camera model {model} is not "
                                f"supported (supported: {_SUPPORTED})")
        params = reader.read("d" * len(_COLMAP_MODELS[model][1]), f"camera {camera_id}'s parameters")
        if camera_id in cameras:
            raise InvlightError(f"{path}: camera id {camera_id} appears twice")
        cameras[camera_id] = _camera_from_params(path, f"camera {camera_id}", model, width,
                                                 height, params)
    reader.finish()
    return cameras


def _read_images_binary(path: Path):
    reader = _Reader(path, "COLMAP images.bin")
    (count,) = reader.read("Q", "the image count")
    images = []
    for index in range(count):
        record = reader.read("idddddddi", f"image {index}")
        image_id, camera_id = record[0], record[8]
        name = reader.string(f"image {image_id}'s name")
        (points,) = reader.read("Q", f"image {image_id}'s keypoint count")
        size = 24 * points
        if reader.offset + size > len(reader.data):
            raise InvlightError(f"{path}: truncated COLMAP binary file: image {image_id}'s "
                                f"{points} keypoints need {size} bytes at offset {reader.offset}, "
                                f"the file has {len(reader.data)}")
        reader.offset += size
        images.append((image_id, name, np.array(record[1:5]), np.array(record[5:8]), camera_id,
                       f"image {image_id}"))
    reader.finish()
    return images


def _cameras_binary(cameras: dict[int, PinholeCamera]) -> bytes:
    chunks = [struct.pack("<Q", len(cameras))]
    for camera_id, camera in cameras.items():
        model, params = _params_of(camera)
        chunks.append(struct.pack("<iiQQ", camera_id, _COLMAP_MODELS[model][0], camera.width,
                                  camera.height))
        chunks.append(struct.pack("<" + "d" * len(params), *params))
    return b"".join(chunks)


def _images_binary(images) -> bytes:
    chunks = [struct.pack("<Q", len(images))]
    for image_id, name, quaternion, translation, camera_id in images:
        chunks.append(struct.pack("<idddddddi", image_id, *quaternion, *translation, camera_id))
        chunks.append(name.encode("utf-8") + b"\x00")
        chunks.append(struct.pack("<Q", 0))
    return b"".join(chunks)


# -- public ----------------------------------------------------------------------------------

def read_colmap(path) -> list[tuple[str, PinholeCamera]]:
    """Read a COLMAP sparse model (text or binary).

    Parameters
    ----------
    path : str or Path
        The model folder (holding cameras.bin and images.bin, or cameras.txt and images.txt),
        a workspace holding it in ``sparse/0`` or ``sparse``, or one of the model's files.

    Returns
    -------
    list of (str, PinholeCamera)
        (image name, camera) in increasing IMAGE_ID order (COLMAP's ids need not be contiguous
        or in file order; sorting makes the order independent of text vs binary). Names are as
        in the file, relative to the project's image folder.
    """
    path = Path(path)
    if path.is_file() and path.name in ("cameras.txt", "images.txt", "points3D.txt",
                                        "cameras.bin", "images.bin", "points3D.bin"):
        kind = path.suffix[1:]
        folder = path.parent
    else:
        found = find_colmap_model(path)
        if found is None:
            if not path.exists():
                raise InvlightError(f"{path}: COLMAP model folder does not exist")
            raise InvlightError(f"{path}: no COLMAP model: expected cameras.txt and images.txt, "
                                f"or cameras.bin and images.bin, here or in sparse/0 or sparse")
        folder, kind = found
    if kind == "txt":
        cameras = _read_cameras_text(folder / "cameras.txt")
        images = _read_images_text(folder / "images.txt")
        images_path = folder / "images.txt"
    else:
        cameras = _read_cameras_binary(folder / "cameras.bin")
        images = _read_images_binary(folder / "images.bin")
        images_path = folder / "images.bin"
    result = {}
    for image_id, name, quaternion, translation, camera_id, where in images:
        if camera_id not in cameras:
            raise InvlightError(f"{images_path}: {where}: image {name!r} refers to camera "
                                f"{camera_id}, which is not in cameras.{kind} (ids "
                                f"{sorted(cameras)})")
        if image_id in result:
            raise InvlightError(f"{images_path}: {where}: image id {image_id} appears twice")
        try:
            rotation = rotation_from_quaternion(quaternion)
            camera = cameras[camera_id].replace(R=rotation, t=translation,
                                                model=cameras[camera_id].model)
        except InvlightError as error:
            raise InvlightError(f"{images_path}: {where}: {error}") from None
        result[image_id] = (name, camera)
    return [result[image_id] for image_id in sorted(result)]


def write_colmap(path, cameras, *, binary: bool = False) -> Path:
    """Write a COLMAP sparse model: cameras, images and an empty points3D file.

    Parameters
    ----------
    path : str or Path
        The model folder (created if missing; its parent must exist).
    cameras : sequence of (str, PinholeCamera)
        Image names and cameras; IMAGE_IDs are 1, 2, … in this order, and cameras with equal
        intrinsics share one CAMERA_ID.
    binary : bool, keyword-only
        Write ``.bin`` files instead of ``.txt``.

    Returns
    -------
    Path
        The folder.
    """
    path = Path(path)
    entries = list(cameras)
    intrinsics: dict[tuple, int] = {}
    camera_table: dict[int, PinholeCamera] = {}
    images = []
    for index, entry in enumerate(entries, start=1):
        if not (isinstance(entry, tuple) and len(entry) == 2 and isinstance(entry[1], PinholeCamera)):
            raise InvlightError(f"cameras must be (image name, PinholeCamera) pairs; item "
                                f"{index - 1} is {type(entry).__name__}")
        name, camera = entry
        if not isinstance(name, str) or not name or any(c.isspace() for c in name):
            raise InvlightError(f"COLMAP image names must be non-empty and without spaces; "
                                f"got {name!r}")
        key = (camera.model, camera.width, camera.height, *_params_of(camera)[1])
        if key not in intrinsics:
            intrinsics[key] = len(intrinsics) + 1
            camera_table[intrinsics[key]] = camera
        images.append((index, name, quaternion_from_rotation(camera.R), camera.t, intrinsics[key]))
    if not path.parent.is_dir() and str(path.parent):
        raise InvlightError(f"{path}: folder {path.parent} does not exist")
    path.mkdir(exist_ok=True)
    if binary:
        atomic_write(path / "cameras.bin", _cameras_binary(camera_table))
        atomic_write(path / "images.bin", _images_binary(images))
        atomic_write(path / "points3D.bin", struct.pack("<Q", 0))
    else:
        atomic_write(path / "cameras.txt", _cameras_text(camera_table))
        atomic_write(path / "images.txt", _images_text(images))
        atomic_write(path / "points3D.txt",
                     "# 3D point list with one line of data per point:\n"
                     "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n"
                     "# Number of points: 0, mean track length: 0\n")
    return path
