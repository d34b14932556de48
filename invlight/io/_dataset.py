"""The file side of fitting: collect a folder of images, normals, a mask and an albedo.

Everything here reads files and checks them (names, shapes, channel counts) so that
:func:`invlight.fit.fit_lighting` receives arrays that fit together; pixel decoding (sRGB
linearisation, saturated pixels) is the image readers' (:func:`invlight.io.read_image`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from invlight.errors import InvlightError, describe_shape
from invlight.io._files import check_readable, load_npy
from invlight.io._images import IMAGE_SUFFIXES, check_some_normal, read_image, read_image_with_info, read_normal_map

__all__ = ["FitInputs", "collect_image_paths", "read_fit_inputs", "read_mask", "parse_albedo"]


@dataclasses.dataclass
class FitInputs:
    """Arrays ready for :func:`invlight.fit.fit_lighting`.

    Attributes
    ----------
    images : (N, H, W, 3) float32
        Linear values.
    normals : (H, W, 3) or (N, H, W, 3) float32
    mask : (H, W) or (N, H, W) bool or None
        The mask file's, and-ed with the images' alpha (see ``alpha_masked``).
    saturated : (N, H, W) bool or None
        Pixels at the top code of an integer image or at/above the clip level.
    albedo : float, (3,) or (H, W[, 3]) float32
    albedo_known : bool
    clip_level : float or None
        Linear value at which the images saturate: the given clip level, else 1.0 (the top
        code) when some image is 8/16-bit, else None. Passed to the fit (see
        :func:`invlight.fit.fit_lighting`).
    paths : list of Path
        The image files, in the order of ``images``.
    encodings : list of str
        Per image: "srgb" (linearised) or "linear".
    alpha_masked : list of (Path, int)
        Images with an alpha channel that is not opaque everywhere, and how many of their
        pixels it leaves out: alpha is a mask (only pixels with alpha 1 are used, see
        :func:`read_fit_inputs`), combined with ``mask``.
    """

    images: np.ndarray
    normals: np.ndarray
    mask: Optional[np.ndarray]
    saturated: Optional[np.ndarray]
    albedo: object
    albedo_known: bool
    clip_level: Optional[float]
    paths: list
    encodings: list
    alpha_masked: list = dataclasses.field(default_factory=list)


def collect_image_paths(sources: Sequence) -> list[Path]:
    """Image files from one folder (its image files in sorted name order) or a list of files.

    Parameters
    ----------
    sources : sequence of str or Path
        One folder, or one or more image files (kept in the order given).

    Returns
    -------
    list of Path
    """
    paths = [Path(s) for s in sources]
    if not paths:
        raise InvlightError("IMAGES: give a folder of images or one or more image files")
    if len(paths) == 1 and paths[0].is_dir():
        folder = paths[0]
        found = sorted(
            (p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES),
            key=lambda p: p.name,
        )
        if not found:
            known = ", ".join(sorted(IMAGE_SUFFIXES))
            raise InvlightError(f"{folder}: folder holds no image files ({known})")
        return found
    for path in paths:
        if not path.exists():
            raise InvlightError(f"{path}: no such file")
        if path.is_dir():
            raise InvlightError(f"{path}: is a folder; give one folder alone, or image files")
    return paths


def read_mask(path) -> np.ndarray:
    """A mask file: a ``.npy`` of bools (or numbers, nonzero = used) or an image (> ½ = used).

    Returns
    -------
    (H, W) or (N, H, W) bool
    """
    path = check_readable(path, "a mask file (.npy or an image)")
    if path.suffix.lower() == ".npy":
        array = load_npy(path)
        if array.ndim not in (2, 3) or not (array.dtype == bool or np.issubdtype(array.dtype, np.number)):
            raise InvlightError(
                f"{path}: a mask must be (H, W) or (N, H, W) bools or numbers; got "
                f"{describe_shape(array.shape)} {array.dtype}"
            )
        if np.issubdtype(array.dtype, np.inexact) and not np.all(np.isfinite(array)):
            # NaN != 0 would silently count as "used"
            bad = np.argwhere(~np.isfinite(array))[0].tolist()
            raise InvlightError(f"{path}: a mask must hold finite numbers; "
                                f"{int((~np.isfinite(array)).sum())} are NaN or Inf (first at "
                                f"index {tuple(bad)})")
        return np.asarray(array != 0)
    # Linear decoding: a mask's codes are labels, not sRGB intensities.
    image = read_image(path, colorspace="linear", channels=1)
    return image[..., 0] > 0.5


def parse_albedo(text: Optional[str]):
    """The CLI's --albedo: "unknown", a number, "r,g,b", or a map file: an image (EXR, PFM, ...;
    8/16-bit codes decoded as any image) or a ``.npy`` of linear values (what ``--albedo-out``
    writes, either format).

    Returns
    -------
    albedo : float, (3,) float32, or (H, W[, C]) float32
    known : bool
    """
    if text is None:
        return 1.0, True
    stripped = text.strip()
    if stripped.lower() == "unknown":
        return 1.0, False
    parts = stripped.split(",")
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = None
    if values is not None:
        if len(values) not in (1, 3):
            raise InvlightError(f"--albedo must be a number, r,g,b, a map file or unknown; got {text!r}")
        if not all(np.isfinite(values)) or any(v <= 0 for v in values):
            raise InvlightError(f"--albedo values must be positive and finite; got {text!r}")
        return (values[0], True) if len(values) == 1 else (np.asarray(values, np.float32), True)
    path = Path(stripped)
    if not path.exists():
        raise InvlightError(f"--albedo {text!r}: not a number, r,g,b, unknown, or an existing map file")
    if path.suffix.lower() == ".npy":
        # The .npy that `invlight fit --albedo-out albedo.npy` writes (float64 (H, W, C)): linear
        # reflectances as stored, 0 on the pixels it did not estimate.
        return read_albedo_npy(path), True
    # An albedo map holds reflectances: read its codes as sRGB when it is an 8/16-bit image, as
    # for any other image (colorspace auto).
    return read_image(path), True


def read_albedo_npy(path) -> np.ndarray:
    """An albedo map stored as ``.npy``: (H, W) or (H, W, C) finite non-negative numbers.

    Returns
    -------
    (H, W) or (H, W, C) float32
    """
    path = check_readable(path, "an albedo map (.npy)")
    array = load_npy(path)
    if not np.issubdtype(array.dtype, np.number) or array.ndim not in (2, 3) or (
            array.ndim == 3 and array.shape[-1] not in (1, 3)):
        raise InvlightError(f"{path}: an albedo map must be (H, W) or (H, W, 3) numbers; got "
                            f"{describe_shape(array.shape)} {array.dtype}")
    bad = ~np.isfinite(array) | (array < 0)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InvlightError(f"{path}: an albedo map must hold finite numbers >= 0; {int(bad.sum())} are "
                            f"negative, NaN or Inf (first at index {first})")
    return np.asarray(array, np.float32)


def read_fit_inputs(
    images: Sequence,
    normals,
    *,
    mask=None,
    albedo: Optional[str] = None,
    colorspace: str = "auto",
    clip_level: Optional[float] = None,
    progress: Optional[Callable[[int, int, Path], None]] = None,
    normals_label: str = "the normal map",
    read_normals: Optional[Callable[[Path], np.ndarray]] = None,
) -> FitInputs:
    """Read and check everything a fit needs.

    Parameters
    ----------
    images : sequence of str or Path
        A folder (sorted file names) or image files (EXR, HDR, PFM, PNG, JPEG, TIFF).
    normals : str, Path or array
        A ``.npy`` or EXR normal map, or the map itself as a float array (for normals computed
        in memory, e.g. by :func:`invlight.capture.mesh_normals`): (H, W, 3) for all images or
        (N, H, W, 3), map i for image i.
    mask : str or Path, optional
        (H, W) mask file (see :func:`read_mask`).
    albedo : str, optional
        As the CLI's ``--albedo`` (see :func:`parse_albedo`).
    colorspace : {"auto", "srgb", "linear"}
        How 8/16-bit images are decoded (see :func:`invlight.io.read_image`).
    clip_level : float, optional
        Linear value at and above which a pixel counts as saturated (e.g. 1.0 for a camera
        that clips at white).
    progress : callable, optional
        Called as ``progress(done, total, path)`` after each image.
    normals_label : str, keyword-only
        How messages name ``normals`` when it is an array (a file is named by its path).
    read_normals : callable, keyword-only, optional
        Reads the normal map file, as :func:`read_normal_map` (the default) does; a batch task
        passes one that reads a map shared by its items once
        (:func:`invlight.batch._tasks.run_items`). What it returns is not written to.

    Notes
    -----
    Grey images are read as R = G = B (one channel of light, repeated). An image with an
    alpha channel (RGBA PNG/TIFF, EXR with ``A``) uses it as a mask: only fully opaque pixels
    (alpha 1) are fitted, since a partly transparent pixel mixes the object with whatever was
    behind it; the mask is combined with ``mask`` and listed in
    :attr:`FitInputs.alpha_masked`.
    """
    paths = collect_image_paths(images)
    if isinstance(normals, np.ndarray):
        # Normals computed in memory (e.g. :func:`invlight.capture.mesh_normals`): no file.
        normals_path, normals_named = normals_label, normals_label
        normal_map = normals
        if not np.issubdtype(normal_map.dtype, np.floating):
            raise InvlightError(f"{normals_path}: a normal map must hold floats; got {normal_map.dtype}")
    else:
        normals_path = check_readable(normals, "a normal map (.npy or .exr)")
        normals_named = f"the normal map {normals_path}"
        normal_map = (read_normals or read_normal_map)(normals_path)
        check_some_normal(normal_map, str(normals_path))
    if normal_map.ndim not in (3, 4) or normal_map.shape[-1] != 3:
        raise InvlightError(
            f"{normals_path}: a normal map must be (H, W, 3) or (N, H, W, 3); got "
            f"{describe_shape(normal_map.shape)}"
        )
    if normal_map.ndim == 4 and normal_map.shape[0] != len(paths):
        raise InvlightError(
            f"{normals_path}: holds {normal_map.shape[0]} normal maps for {len(paths)} images; "
            "give one (H, W, 3) map for all images or one per image"
        )
    height, width = normal_map.shape[-3:-1]
    stack = np.empty((len(paths), height, width, 3), np.float32)
    saturated = np.zeros((len(paths), height, width), bool)
    encodings = []
    integer = False
    opaque_masks = None
    alpha_masked: list = []
    for index, path in enumerate(paths):
        image, info = read_image_with_info(path, colorspace=colorspace, clip_level=clip_level,
                                           allow_nonfinite=True, channels=4)
        # A file without alpha reads as alpha 1 everywhere (OpenEXR's rule): then no mask.
        with np.errstate(invalid="ignore"):
            opaque = image[..., 3] >= 1.0
        image = image[..., :3]
        if not opaque.all():
            if opaque_masks is None:
                opaque_masks = np.ones((len(paths), height, width), bool)
            if opaque.shape == (height, width):
                opaque_masks[index] = opaque
            alpha_masked.append((path, int(np.sum(~opaque))))
        if image.shape[:2] != (height, width):
            raise InvlightError(
                f"{path}: image is {image.shape[1]}×{image.shape[0]} pixels but "
                f"{normals_named} is {width}×{height}"
            )
        stack[index] = image
        if info.saturated is not None:
            saturated[index] = info.saturated
        encodings.append(info.encoding)
        integer = integer or info.bit_depth is not None
        if progress is not None:
            progress(index + 1, len(paths), path)
    mask_array = None
    if mask is not None:
        mask_array = read_mask(mask)
        if mask_array.shape[-2:] != (height, width) or mask_array.ndim == 3 and mask_array.shape[0] != len(paths):
            raise InvlightError(
                f"{mask}: mask is {describe_shape(mask_array.shape)} but the images are "
                f"{len(paths)} × {(height, width)}"
            )
    if opaque_masks is not None:
        mask_array = opaque_masks if mask_array is None else (mask_array & opaque_masks)
    albedo_value, known = parse_albedo(albedo)
    if isinstance(albedo_value, np.ndarray) and albedo_value.ndim >= 2:
        if albedo_value.shape[:2] != (height, width):
            raise InvlightError(
                f"--albedo {albedo}: map is {albedo_value.shape[1]}×{albedo_value.shape[0]} pixels "
                f"but the images are {width}×{height}"
            )
    # Name the file holding a NaN/Inf pixel where the fit would use it (valid normal, in the mask,
    # not saturated); background NaN (as EXR renderers write) is fine.
    # Whole-array finiteness first (one contiguous pass); numpy's reductions over a last axis of
    # 3 cost ten times as much, and were most of this function's time per image.
    valid = None  # the normals' part of the used-pixel rule, computed for the first such image
    for index, path in enumerate(paths):
        if np.isfinite(stack[index]).all():
            continue
        if valid is None:
            valid = (normal_map[..., 0] != 0) | (normal_map[..., 1] != 0) | (normal_map[..., 2] != 0)
            if not np.isfinite(normal_map).all():
                valid &= np.all(np.isfinite(normal_map), axis=-1)
        used = valid if valid.ndim == 2 else valid[index]
        if mask_array is not None:
            used = used & (mask_array if mask_array.ndim == 2 else mask_array[index])
        used = used & ~saturated[index]
        bad = used & ~np.all(np.isfinite(stack[index]), axis=-1)
        if bad.any():
            row, column = (int(a[0]) for a in np.nonzero(bad))
            raise InvlightError(
                f"{path}: {int(bad.sum())} pixels with a valid normal are NaN or Inf (first at row "
                f"{row}, column {column}); mask them out or fix the image"
            )
    return FitInputs(
        images=stack,
        normals=np.asarray(normal_map, np.float32),
        mask=mask_array,
        saturated=saturated if saturated.any() else None,
        albedo=albedo_value,
        albedo_known=known,
        clip_level=clip_level if clip_level is not None else (1.0 if integer else None),
        paths=paths,
        encodings=encodings,
        alpha_masked=alpha_masked,
    )
