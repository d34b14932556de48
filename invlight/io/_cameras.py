"""Camera files of any supported format, told apart by their content.

- a folder (or one of its files) holding a COLMAP sparse model, text or binary, possibly in
  ``sparse/0`` or ``sparse``: :func:`invlight.io._colmap.read_colmap`;
- a JSON object with ``frames``: a NeRF ``transforms.json``,
  :func:`invlight.io._transforms.read_transforms` (a folder holding ``transforms.json`` too);
- a ``cv::FileStorage`` YAML/XML/JSON, a JSON object with ``K``/``camera_matrix``, or an
  ``.npz`` with ``K``: an OpenCV calibration,
  :func:`invlight.io._opencv_calibration.read_opencv_calibration`.

Each format's pixel-centre convention is in its module; every camera comes back in invlight's
(the upper-left pixel's centre is (0.5, 0.5)).
"""

from __future__ import annotations

import json
from pathlib import Path

from invlight.cameras import PinholeCamera
from invlight.errors import InvlightError
from invlight.io._colmap import find_colmap_model, read_colmap, write_colmap
from invlight.io._opencv_calibration import (is_filestorage, read_opencv_calibration,
                                             write_opencv_calibration)
from invlight.io._transforms import read_transforms, resolve_image_path, write_transforms

__all__ = ["read_cameras", "write_cameras", "detect_camera_format", "check_camera_images", "image_root_of",
           "CAMERA_FORMATS"]

CAMERA_FORMATS = ("colmap-text", "colmap-binary", "transforms", "opencv")
_COLMAP_FILES = ("cameras.txt", "images.txt", "points3D.txt", "cameras.bin", "images.bin",
                 "points3D.bin")


def detect_camera_format(path) -> str:
    """The format of the camera file or folder ``path``: "colmap-text", "colmap-binary",
    "transforms" or "opencv", judged by content (not by the file name's extension)."""
    path = Path(path)
    if not path.exists():
        raise InvlightError(f"{path}: camera file does not exist")
    if path.is_dir():
        found = find_colmap_model(path)
        if found is not None:
            return "colmap-binary" if found[1] == "bin" else "colmap-text"
        if (path / "transforms.json").is_file():
            return "transforms"
        raise InvlightError(f"{path}: no cameras in this folder: expected a COLMAP model "
                            f"(cameras.txt and images.txt, or cameras.bin and images.bin, here "
                            f"or in sparse/0) or a transforms.json")
    if path.name in _COLMAP_FILES:
        found = find_colmap_model(path.parent)
        if found is None or found[0] != path.parent:
            raise InvlightError(f"{path}: a COLMAP model needs both cameras and images files in "
                                f"{path.parent}")
        return "colmap-binary" if path.suffix == ".bin" else "colmap-text"
    try:
        with open(path, "rb") as stream:
            head = stream.read(4096)
    except OSError as error:
        raise InvlightError(f"{path}: cannot read the camera file ({error.strerror})") from None
    if head.startswith(b"PK") or is_filestorage(head):
        return "opencv"
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise InvlightError(f"{path}: not a camera file: expected a COLMAP model folder, a "
                            f"transforms.json, or an OpenCV calibration (YAML, XML, JSON or "
                            f".npz)") from None
    if isinstance(document, dict) and "frames" in document:
        return "transforms"
    if isinstance(document, dict) and any(name in document for name in
                                          ("K", "camera_matrix", "cameraMatrix")):
        return "opencv"
    raise InvlightError(f"{path}: JSON file is neither a transforms.json (no 'frames') nor an "
                        f"OpenCV calibration (no 'K' or 'camera_matrix')")


def image_root_of(path: Path, kind: str) -> Path:
    """The folder where the images a camera file names are looked for.

    Parameters
    ----------
    path : Path
        The camera file (or COLMAP model folder).
    kind : str
        Its format, one of :data:`CAMERA_FORMATS`: a transforms.json's own folder; for COLMAP,
        ``images/`` beside ``sparse/`` when it exists, else the model's workspace.
    """
    if kind == "transforms":
        return path if path.is_dir() else path.parent
    model = find_colmap_model(path if path.is_dir() else path.parent)[0]
    # COLMAP's workspace: images/ beside sparse/ (doc/format.rst, "Dense Reconstruction").
    workspace = model.parent.parent if model.parent.name == "sparse" else model.parent
    return workspace / "images" if (workspace / "images").is_dir() else workspace


def check_camera_images(path, cameras, *, image_root=None) -> list[Path]:
    """The image files named by ``cameras`` (read from ``path``); an error names missing ones.

    Parameters
    ----------
    path : str or Path
        The camera file the names came from (for the default root and the message).
    cameras : sequence of (str or None, PinholeCamera)
    image_root : str or Path, optional
        Folder the names are relative to. Default: a transforms.json's folder; for COLMAP the
        workspace's ``images`` folder (beside ``sparse``), else the workspace.

    Returns
    -------
    list of Path
        One existing file per camera, in order (an extension-less name is completed).
    """
    path = Path(path)
    kind = detect_camera_format(path)
    if kind == "opencv":
        raise InvlightError(f"{path}: an OpenCV calibration names no images")
    root = Path(image_root) if image_root is not None else image_root_of(path, kind)
    found, missing = [], []
    for name, _ in cameras:
        image = resolve_image_path(root, name)
        (missing.append(name) if image is None else found.append(image))
    if missing:
        shown = ", ".join(repr(name) for name in missing[:3])
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        raise InvlightError(f"{path}: {len(missing)} of {len(found) + len(missing)} images named "
                            f"by the cameras do not exist under {root}: {shown}{more}")
    return found


def read_cameras(path, *, check_images: bool = False, image_root=None
                 ) -> list[tuple[str | None, PinholeCamera]]:
    """Read cameras from a COLMAP model, a transforms.json or an OpenCV calibration.

    Parameters
    ----------
    path : str or Path
        File or folder; the format is told apart by content (:func:`detect_camera_format`).
    check_images : bool, keyword-only
        Raise :class:`InvlightError` if an image the cameras name does not exist.
    image_root : str or Path, optional, keyword-only
        Where the image names are relative to (:func:`check_camera_images`).

    Returns
    -------
    list of (str or None, PinholeCamera)
        (image name as written in the file, camera): COLMAP in IMAGE_ID order, transforms.json
        in ``frames`` order; an OpenCV calibration gives one camera and the name ``None``.
    """
    path = Path(path)
    kind = detect_camera_format(path)
    if kind.startswith("colmap"):
        cameras = read_colmap(path)
    elif kind == "transforms":
        cameras = read_transforms(path / "transforms.json" if path.is_dir() else path)
    else:
        cameras = read_opencv_calibration(path)
    if not cameras:
        raise InvlightError(f"{path}: the file holds no cameras")
    if check_images:
        check_camera_images(path, cameras, image_root=image_root)
    return cameras


def write_cameras(path, cameras, *, format: str | None = None) -> Path:
    """Write cameras in one of :data:`CAMERA_FORMATS`.

    Parameters
    ----------
    path : str or Path
        A folder for COLMAP, a ``.json`` for transforms, a ``.yaml``/``.yml``/``.xml`` for
        OpenCV.
    cameras : sequence of (str or None, PinholeCamera)
        (image name, camera) pairs; OpenCV takes exactly one camera and ignores the name.
    format : str, optional, keyword-only
        Default from ``path``: ``.json`` → "transforms", ``.yaml``/``.yml``/``.xml`` →
        "opencv", anything else → "colmap-text".

    Returns
    -------
    Path
    """
    path = Path(path)
    if format is None:
        suffix = path.suffix.lower()
        format = ("transforms" if suffix == ".json" else
                  "opencv" if suffix in (".yaml", ".yml", ".xml") else "colmap-text")
    if format not in CAMERA_FORMATS:
        raise InvlightError(f"camera format must be one of {', '.join(CAMERA_FORMATS)}; got "
                            f"{format!r}")
    cameras = list(cameras)
    if format == "opencv":
        if len(cameras) != 1:
            raise InvlightError(f"{path}: an OpenCV calibration holds one camera; got "
                                f"{len(cameras)}")
        entry = cameras[0]
        camera = entry[1] if isinstance(entry, tuple) else entry
        return write_opencv_calibration(path, camera)
    if format == "transforms":
        return write_transforms(path, cameras)
    return write_colmap(path, cameras, binary=format == "colmap-binary")
