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
from pathlib import Path, PurePosixPath
from typing import Sequence

from invlight.cameras import PinholeCamera
from invlight.errors import InvlightError
from invlight.io._colmap import find_colmap_model, read_colmap, write_colmap
from invlight.io._opencv_calibration import (is_filestorage, read_opencv_calibration,
                                             write_opencv_calibration)
from invlight.io._transforms import (IMAGE_EXTENSIONS, read_transforms, resolve_image_path,
                                     write_transforms)

__all__ = ["read_cameras", "write_cameras", "detect_camera_format", "check_camera_images", "image_root_of",
           "match_images_to_cameras", "CAMERA_FORMATS"]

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


def _name_parts(name: str) -> tuple[str, ...]:
    """A camera's image name as path components ("./images/a.png" → ("images", "a.png"))."""
    return tuple(part for part in PurePosixPath(str(name).replace("\\", "/")).parts
                 if part not in (".", "/"))


def _names_file(parts: tuple[str, ...], image: Path) -> bool:
    """Whether the image name ``parts`` names the file ``image`` by its file name: the same
    name, or (NeRF's extension-less ``file_path``) the name plus an image extension."""
    name = parts[-1]
    if image.name == name:
        return True
    extensions = {extension.lower() for extension in IMAGE_EXTENSIONS}
    return (PurePosixPath(name).suffix.lower() not in extensions
            and image.suffix.lower() in extensions and image.name == name + image.suffix)


def match_images_to_cameras(images: Sequence, cameras, *, camera_file, require_all: bool = False,
                            images_label: str = "the images given") -> list[int]:
    """The camera of each image file, matched by file name.

    A camera matches an image when the last component of the name it gives (``images.txt``'s
    NAME, a transforms.json's ``file_path``) is the image's file name, extension-less names
    completed by any image extension as :func:`resolve_image_path` does. Several cameras with
    the same file name (COLMAP names such as ``left/0001.png`` and ``right/0001.png``) are told
    apart by the folders above it: the camera whose name shares the most trailing folders with
    the image's path wins.

    Parameters
    ----------
    images : sequence of str or Path
        The image files (e.g. :func:`invlight.io.collect_image_paths`).
    cameras : sequence of (str or None, PinholeCamera)
        As :func:`read_cameras` returns them.
    camera_file : str or Path, keyword-only
        The camera file (for messages).
    require_all : bool, keyword-only
        Also require every camera's image to be among ``images`` (a whole capture folder).
    images_label : str, keyword-only
        How messages name ``images`` (e.g. the folder).

    Returns
    -------
    list of int
        For image i, the index of its camera in ``cameras``.

    Raises
    ------
    InvlightError
        An image no camera names (or that two cameras name equally well), two images for one
        camera, cameras that name no images (an OpenCV calibration matches one image only), or
        with ``require_all`` a camera whose image is not among ``images``.
    """
    path = Path(camera_file)
    images = [Path(image) for image in images]
    cameras = list(cameras)
    if all(name is None for name, _ in cameras):
        if len(cameras) == 1 and len(images) == 1:
            return [0]
        raise InvlightError(f"{path}: its cameras name no images, so {len(images)} images cannot "
                            f"be matched to them (a camera file without image names, such as an "
                            f"OpenCV calibration, fits one image with its one camera)")
    named = [(index, _name_parts(name)) for index, (name, _) in enumerate(cameras)
             if name is not None and _name_parts(name)]
    matches: list[int] = []
    owner: dict[int, Path] = {}
    for image in images:
        candidates = [(index, parts) for index, parts in named if _names_file(parts, image)]
        if not candidates:
            examples = ", ".join(repr(cameras[index][0]) for index, _ in named[:3])
            raise InvlightError(f"{image}: no camera in {path} names this image (its "
                                f"{len(cameras)} cameras name {examples}"
                                f"{', ...' if len(named) > 3 else ''})")
        folders = Path(image).resolve().parent.parts[::-1]

        def shared(parts: tuple[str, ...]) -> int:
            count = 0
            for mine, theirs in zip(folders, parts[-2::-1]):
                if mine != theirs:
                    break
                count += 1
            return count

        best = max(shared(parts) for _, parts in candidates)
        winners = [index for index, parts in candidates if shared(parts) == best]
        if len(winners) > 1:
            shown = " and ".join(repr(cameras[index][0]) for index in winners[:2])
            raise InvlightError(f"{image}: cameras {shown} in {path} both name this image; give "
                                f"the images in folders that match the cameras' names")
        if winners[0] in owner:
            raise InvlightError(f"{image} and {owner[winners[0]]}: both are the image of camera "
                                f"{winners[0]} ({cameras[winners[0]][0]!r} in {path}); give one")
        owner[winners[0]] = image
        matches.append(winners[0])
    if require_all:
        missing = [name for index, (name, _) in enumerate(cameras) if index not in owner]
        if missing:
            shown = ", ".join(repr(name) for name in missing[:3])
            more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
            raise InvlightError(f"{path}: {len(missing)} of {len(cameras)} images named by the "
                                f"cameras are not among {images_label}: {shown}{more}")
    return matches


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
