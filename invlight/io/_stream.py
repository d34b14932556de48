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
import queue
import threading
from pathlib import Path
from typing import Callable, Iterable, Iterator, Optional, Sequence

import numpy as np

from invlight.errors import InvlightError, describe_shape
from invlight.io._dataset import collect_image_paths, parse_albedo, read_mask
from invlight.io._files import check_readable
from invlight.io._images import check_some_normal, read_image_with_info, read_normal_map
from invlight.io._limits import check_array_size

__all__ = ["ImageStream", "NpyMaps", "prefetched", "PREFETCH_BYTES"]

#: The memory :class:`ImageStream`'s read-ahead may hold by default (images read, waiting to be
#: summed): enough to keep reading while the fit compiles its sums at the start.
PREFETCH_BYTES = 256 * 2**20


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
        ``progress(done, total, path)`` after each image (in the iterating thread).
    prefetch : int, optional
        Images read ahead by a background thread while the caller works on the current one
        (:func:`prefetched`); 0 reads in the iterating thread. Default: as many as fit in
        :data:`PREFETCH_BYTES` (at least 1, at most 8; 8 for 1024 × 1024 images).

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
                 progress: Optional[Callable[[int, int, Path], None]] = None,
                 prefetch: Optional[int] = None):
        if prefetch is not None and (isinstance(prefetch, bool) or not isinstance(prefetch, int) or prefetch < 0):
            raise InvlightError(f"prefetch must be a non-negative integer (images read ahead); got {prefetch!r}")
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
            check_some_normal(maps, str(normals) if not isinstance(normals, np.ndarray) else self.normals_name)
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
        if prefetch is None:  # a read chunk: RGBA float32 as decoded, (H, W, 3) float32 normals, mask
            chunk_bytes = self.height * self.width * (4 * 4 + 3 * 4 + 1)
            prefetch = max(1, min(8, PREFETCH_BYTES // max(chunk_bytes, 1)))
        self.prefetch = prefetch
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

    def read_chunk(self, index: int):
        """Read and check image ``index`` and its normals: ``(chunk, facts)``, the chunk
        ``(images (1, H, W, 3), normals (H, W, 3), used (1, H, W) bool, albedo)`` and what the
        pass records of it (``encoding``, ``masked`` pixels left out by alpha, ``saturated``,
        ``integer``). Touches no state of the stream: the prefetch thread calls it."""
        path = self.paths[index]
        image, info = read_image_with_info(path, colorspace=self.colorspace, clip_level=self.given_clip_level,
                                           allow_nonfinite=True, channels=4)
        if image.shape[:2] != (self.height, self.width):
            raise InvlightError(f"{path}: image is {image.shape[1]}×{image.shape[0]} pixels but "
                                f"{self.normals_name} is {self.width}×{self.height}")
        with np.errstate(invalid="ignore"):
            used = image[..., 3] >= 1.0  # alpha is a mask (a file without alpha reads as 1)
        image = image[..., :3]
        masked = 0 if used.all() else int(np.sum(~used))
        if self.mask is not None:
            used &= self.mask if self.mask.ndim == 2 else self.mask[index]
        saturated = False
        if info.saturated is not None:
            used &= ~info.saturated
            saturated = bool(info.saturated.any())
        facts = {"encoding": info.encoding, "masked": masked, "saturated": saturated,
                 "integer": info.bit_depth is not None}
        return (image[None], self.normals_of(index), used[None], self.albedo), facts

    def __iter__(self):
        encodings, alpha_masked = [], []
        # The next image is read (decoded, checked) by a thread while the fit sums this one:
        # OpenEXR's decoding and numpy release the GIL. ``prefetch`` images ahead at most, so
        # memory stays at a few images.
        chunks = prefetched(map(self.read_chunk, range(len(self.paths))), depth=self.prefetch) \
            if self.prefetch else map(self.read_chunk, range(len(self.paths)))
        try:
            for index, (chunk, facts) in enumerate(chunks):
                path = self.paths[index]
                if facts["masked"]:
                    alpha_masked.append((path, facts["masked"]))
                self.saturated_seen = self.saturated_seen or facts["saturated"]
                self.integer_seen = self.integer_seen or facts["integer"]
                encodings.append(facts["encoding"])
                yield chunk
                if self.progress is not None:
                    self.progress(index + 1, len(self.paths), path)
        finally:
            if hasattr(chunks, "close"):
                chunks.close()  # a pass left early (an error in the fit) stops the reading thread
        self.encodings, self.alpha_masked = encodings, alpha_masked

def prefetched(items: Iterable, *, depth: int = 1) -> Iterator:
    """The items of ``items`` in order, produced by a background thread up to ``depth`` ahead.

    For reading files while the caller computes: the producer runs ``next(iter(items))`` in its
    own thread (OpenEXR's decoding and numpy's work release the GIL, so they run beside the
    caller's), and blocks once ``depth`` items wait, so at most ``depth`` + 1 items are alive
    beyond the caller's. An exception raised while producing an item is raised here, in the
    caller's thread, in that item's place. Closing the returned generator (or leaving a ``for``
    loop over it by an exception) stops the producer: the thread ends after the item it is
    producing, and ``items`` is closed if it is a generator.

    Hand-written: ``concurrent.futures`` maps eagerly (it would read every file at once, the
    memory a stream avoids), and no maintained library has a bounded, closable read-ahead.

    Parameters
    ----------
    items : iterable
    depth : int, keyword-only
        Items produced ahead of the caller (≥ 1).

    Returns
    -------
    iterator
        The items of ``items``, in order; its ``close()`` stops the producer.
    """
    if isinstance(depth, bool) or not isinstance(depth, int) or depth < 1:
        raise InvlightError(f"depth must be a positive integer; got {depth!r}")
    waiting: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()
    done = object()

    def put(entry) -> bool:
        while not stop.is_set():
            try:
                waiting.put(entry, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        source = iter(items)
        try:
            while not stop.is_set():
                try:
                    item = next(source)
                except StopIteration:
                    put((done, None))
                    return
                except BaseException as error:  # raised in the caller's thread, in order
                    put((None, error))
                    return
                if not put((item, None)):
                    return
        finally:
            close = getattr(source, "close", None)
            if close is not None:
                close()

    thread = threading.Thread(target=produce, name="invlight-prefetch", daemon=True)
    thread.start()
    return _Prefetched(waiting, stop, thread, done)


class _Prefetched:
    """The caller's side of :func:`prefetched`: an iterator with ``close``."""

    def __init__(self, waiting: queue.Queue, stop: threading.Event, thread: threading.Thread, done):
        self.waiting, self.stop, self.thread, self.done = waiting, stop, thread, done

    def __iter__(self):
        return self

    def __next__(self):
        if self.stop.is_set():
            raise StopIteration
        item, error = self.waiting.get()
        if error is not None:
            self.close()
            raise error
        if item is self.done:
            self.close()
            raise StopIteration
        return item

    def close(self) -> None:
        """Stop the producer and wait for its thread (it ends after the item it is producing)."""
        self.stop.set()
        while self.thread.is_alive():  # unblock a producer waiting on a full queue
            try:
                self.waiting.get(timeout=0.05)
            except queue.Empty:
                pass
        self.thread.join()

    def __del__(self):
        self.stop.set()  # a producer blocked on a full queue sees it within 50 ms and ends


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
