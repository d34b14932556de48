"""Image files as a stream of fit chunks: one image read at a time, for a joint fit larger than
memory (:func:`invlight.fit.fit_stream`, ``invlight fit --stream``).

The normals of an (N, H, W, 3) ``.npy`` are read map by map from the file (:class:`NpyMaps`):
not ``np.load(mmap_mode="r")``, whose pages, once touched, stay in the process's resident set
until the whole map is unmapped, so that a pass over 200 maps of 1024² would hold 2.4 GB of
page cache as resident memory; an explicit read of one map into a fresh buffer keeps the
resident set at one map.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, Optional, Sequence

import numpy as np

from invlight.errors import InvlightError, describe_shape
from invlight.io._dataset import collect_image_paths, parse_albedo, read_mask
from invlight.io._files import check_readable
from invlight.io._images import read_image_with_info, read_normal_map
from invlight.io._limits import check_array_size

__all__ = ["ImageStream", "NpyMaps"]


class NpyMaps:
    """The maps ``array[i]`` of an (N, ...) ``.npy`` file, read one at a time from disk.

    Parameters
    ----------
    path : str or Path
        A C-ordered ``.npy`` of numbers; its header is checked against the file's length (the
        whole array is never allocated, so only one map counts against the byte limit,
        ``INVLIGHT_MAX_ARRAY_BYTES``).

    Attributes
    ----------
    shape : tuple of int
    dtype : numpy.dtype
    """

    def __init__(self, path):
        self.path = check_readable(path, "a .npy file")
        fmt = np.lib.format
        with open(self.path, "rb") as stream:
            try:
                version = fmt.read_magic(stream)
                reader = fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
                shape, fortran_order, dtype = reader(stream)
            except Exception as error:  # numpy raises ValueError, EOFError, SyntaxError, ...
                text = str(error).strip().splitlines()[0][:200] if str(error).strip() else type(error).__name__
                raise InvlightError(f"{self.path}: not a readable .npy file ({text})") from None
            self.offset = stream.tell()
        if dtype.hasobject or not (np.issubdtype(dtype, np.number) or dtype == bool):
            raise InvlightError(f"{self.path}: .npy holds {dtype}; only numbers are read (no pickles)")
        if len(shape) < 2:
            raise InvlightError(f"{self.path}: expected a stack of maps (N, ...); got {describe_shape(shape)}")
        if fortran_order:
            raise InvlightError(f"{self.path}: a Fortran-ordered .npy cannot be read map by map; save it "
                                "with np.save(np.ascontiguousarray(array))")
        self.shape, self.dtype = tuple(int(s) for s in shape), dtype
        self.map_size = math.prod(self.shape[1:])
        check_array_size(self.path, self.shape[1:], itemsize=dtype.itemsize, what="map")
        needed = self.shape[0] * self.map_size * dtype.itemsize
        actual = self.path.stat().st_size - self.offset
        if actual < needed:
            raise InvlightError(f"{self.path}: truncated .npy file: a {describe_shape(self.shape)} {dtype} "
                                f"array needs {needed} bytes after the header, the file has {actual}")

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, index: int) -> np.ndarray:
        """Map ``index`` (shape[1:]) as a fresh array."""
        if not 0 <= index < self.shape[0]:
            raise IndexError(f"{self.path}: map {index} of {self.shape[0]}")
        offset = self.offset + index * self.map_size * self.dtype.itemsize
        return np.fromfile(self.path, dtype=self.dtype, count=self.map_size, offset=offset).reshape(self.shape[1:])


class ImageStream:
    """Image files and their normals as chunks ``(images, normals, mask, albedo)``, one image each.

    An iterable that can be iterated again (each pass reads the files again): give it to
    :func:`invlight.fit.fit_lighting` (``fit_lighting(stream, None)``) for a joint fit whose
    memory does not grow with the number of images. Files are read and checked as
    :func:`invlight.io.read_fit_inputs` reads them (the same decoding, alpha as a mask,
    saturation), one at a time; the fit's checks of a chunk (a NaN or Inf used pixel, normals
    that are colours) name its file (:meth:`chunk_name`).

    Parameters
    ----------
    images : sequence of str or Path
        A folder (sorted file names) or image files.
    normals : str, Path or array
        A ``.npy`` (H, W, 3) or (N, H, W, 3) (read map by map: :class:`NpyMaps`), an EXR normal
        map (H, W, 3), or an array.
    mask : str or Path, optional
        (H, W) or (N, H, W) mask file (:func:`invlight.io.read_mask`).
    albedo : str, optional
        As the CLI's ``--albedo`` (:func:`invlight.io.parse_albedo`).
    colorspace : {"auto", "srgb", "linear"}
    clip_level : float, optional
        Linear value at and above which a pixel is saturated (left out of its chunk's mask).
    progress : callable, optional
        ``progress(done, total, path)`` after each image.

    Attributes
    ----------
    paths : list of Path
    albedo, albedo_known
        From :func:`invlight.io.parse_albedo`.
    encodings : list of str
        Per image, after a pass: "srgb" or "linear".
    alpha_masked : list of (Path, int)
        After a pass: images whose alpha leaves pixels out, and how many.
    saturated_seen : bool
        After a pass: some pixel was saturated (at the top code of an integer image, or at or
        above ``clip_level``).
    clip_level : float or None
        The given clip level, else 1.0 once an 8/16-bit image was read, else None.
    """

    def __init__(self, images: Sequence, normals, *, mask=None, albedo: Optional[str] = None,
                 colorspace: str = "auto", clip_level: Optional[float] = None,
                 progress: Optional[Callable[[int, int, Path], None]] = None):
        self.paths = collect_image_paths(images)
        if isinstance(normals, np.ndarray):
            self.normals_name = "the normal map"
            maps = normals
        else:
            path = check_readable(normals, "a normal map (.npy or .exr)")
            self.normals_name = f"the normal map {path}"
            maps = NpyMaps(path) if path.suffix.lower() == ".npy" and _is_stack(path) else read_normal_map(path)
            if isinstance(maps, NpyMaps) and not np.issubdtype(maps.dtype, np.floating):
                raise InvlightError(f"{path}: normal map must hold floats; got dtype {maps.dtype}")
        shape = tuple(maps.shape)
        if len(shape) not in (3, 4) or shape[-1] != 3:
            raise InvlightError(f"{self.normals_name}: a normal map must be (H, W, 3) or (N, H, W, 3); got "
                                f"{describe_shape(shape)}")
        if len(shape) == 4 and shape[0] != len(self.paths):
            raise InvlightError(f"{self.normals_name}: holds {shape[0]} normal maps for {len(self.paths)} images; "
                                "give one (H, W, 3) map for all images or one per image")
        if len(shape) == 3:
            maps = np.asarray(maps, np.float32)
        self.maps, self.height, self.width = maps, shape[-3], shape[-2]
        self.mask = None
        if mask is not None:
            self.mask = read_mask(mask)
            if self.mask.shape[-2:] != (self.height, self.width) or (
                    self.mask.ndim == 3 and self.mask.shape[0] != len(self.paths)):
                raise InvlightError(f"{mask}: mask is {describe_shape(self.mask.shape)} but the images are "
                                    f"{len(self.paths)} × {(self.height, self.width)}")
        self.albedo, self.albedo_known = parse_albedo(albedo)
        if isinstance(self.albedo, np.ndarray) and self.albedo.ndim == 3 and \
                self.albedo.shape[:2] != (self.height, self.width):
            raise InvlightError(f"--albedo {albedo}: map is {self.albedo.shape[1]}×{self.albedo.shape[0]} pixels "
                                f"but the images are {self.width}×{self.height}")
        self.colorspace, self.given_clip_level, self.progress = colorspace, clip_level, progress
        self.encodings: list = []
        self.alpha_masked: list = []
        self.saturated_seen = False
        self.integer_seen = False

    def __len__(self) -> int:
        return len(self.paths)

    def chunk_name(self, index: int) -> str:
        """How errors name chunk ``index``: its image file (and normal map)."""
        which = f", map {index} of {self.normals_name}" if len(self.maps.shape) == 4 else ""
        return f"{self.paths[index]}{which}"

    @property
    def clip_level(self) -> Optional[float]:
        if self.given_clip_level is not None:
            return self.given_clip_level
        return 1.0 if self.integer_seen else None

    def normals_of(self, index: int) -> np.ndarray:
        """The (H, W, 3) float32 normals of image ``index``."""
        if len(self.maps.shape) == 3:
            return self.maps
        return np.asarray(self.maps[index], np.float32)

    def __iter__(self):
        encodings, alpha_masked = [], []
        for index, path in enumerate(self.paths):
            image, info = read_image_with_info(path, colorspace=self.colorspace, clip_level=self.given_clip_level,
                                               allow_nonfinite=True, channels=4)
            if image.shape[:2] != (self.height, self.width):
                raise InvlightError(f"{path}: image is {image.shape[1]}×{image.shape[0]} pixels but "
                                    f"{self.normals_name} is {self.width}×{self.height}")
            with np.errstate(invalid="ignore"):
                used = image[..., 3] >= 1.0  # alpha is a mask (a file without alpha reads as 1)
            image = image[..., :3]
            if not used.all():
                alpha_masked.append((path, int(np.sum(~used))))
            if self.mask is not None:
                used &= self.mask if self.mask.ndim == 2 else self.mask[index]
            if info.saturated is not None:
                used &= ~info.saturated
                self.saturated_seen = self.saturated_seen or bool(info.saturated.any())
            self.integer_seen = self.integer_seen or info.bit_depth is not None
            encodings.append(info.encoding)
            normals = self.normals_of(index)
            yield image[None], normals, used[None], self.albedo
            if self.progress is not None:
                self.progress(index + 1, len(self.paths), path)
        self.encodings, self.alpha_masked = encodings, alpha_masked


def _is_stack(path: Path) -> bool:
    """Whether a ``.npy`` holds a stack (N, H, W, 3) of maps (read map by map)."""
    with open(path, "rb") as stream:
        try:
            version = np.lib.format.read_magic(stream)
            reader = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            shape = reader(stream)[0]
        except Exception:
            return False  # read_normal_map names what is wrong with it
    return len(shape) == 4
