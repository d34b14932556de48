"""Helpers every file format shares: atomic writes, a guarded ``np.load``, readability checks."""

from __future__ import annotations

import errno
import io
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from invlight.errors import InvlightError
from invlight.io._limits import check_npy_file

__all__ = ["Decoded", "atomic_write", "check_readable", "load_npy", "npy_bytes", "write_npy"]


@dataclass
class Decoded:
    """A pixel reader's raw result: pixels (H, W, C) as stored, and what the channels are."""

    pixels: np.ndarray  # float32, uint8 or uint16
    names: tuple  # ("R", "G", "B"[, "A"]) or ("Y"[, "A"]): the channels of ``pixels``
    header: dict
    original_channels: tuple


def atomic_write(path, data: bytes | str, *, exclusive: bool = False) -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename (no partial file).

    The temporary file is in the same folder (a rename within one file system is atomic) and the
    result gets the permissions a plain ``open()`` would give it (0666 minus the umask).

    Parameters
    ----------
    path : str or Path
    data : bytes or str
        A str is written as UTF-8.
    exclusive : bool, keyword-only
        Never replace an existing ``path``: the complete temporary file is published with a
        hard link, which fails when ``path`` exists (then ``FileExistsError``, and ``path`` is
        left as it was). Batches use it so that an item run twice (its first worker died after
        writing) is never written twice. On a file system without hard links, an existence
        check and a rename.

    Returns
    -------
    Path

    Raises
    ------
    FileExistsError
        With ``exclusive=True``, when ``path`` already exists.
    """
    path = Path(path)
    if isinstance(data, str):
        data = data.encode("utf-8")
    directory = path.parent if str(path.parent) else Path(".")
    if not directory.is_dir():
        raise InvlightError(f"{path}: folder {directory} does not exist")
    try:
        handle, temporary = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    except OSError as error:  # the folder cannot take a file: name the output, not the temporary
        raise _not_writable(path, error) from None
    try:
        with os.fdopen(handle, "wb") as stream:
            stream.write(data)
        # mkstemp creates 0600; give the file the permissions a plain open() would (umask).
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(temporary, 0o666 & ~umask)
        if exclusive:
            _publish_exclusive(temporary, path)
        else:
            os.replace(temporary, path)
    except BaseException as error:
        if os.path.exists(temporary):
            os.unlink(temporary)
        if isinstance(error, OSError) and not isinstance(error, FileExistsError):
            raise _not_writable(path, error) from None
        raise
    return path


def _not_writable(path: Path, error: OSError) -> InvlightError:
    """``"<path>: cannot be written (<reason>)"``: the output's name, whatever file the OS named."""
    reason = error.strerror or type(error).__name__
    return InvlightError(f"{path}: cannot be written ({reason.lower()})")


def _publish_exclusive(temporary: str, path: Path) -> None:
    """Give the complete ``temporary`` the name ``path`` unless ``path`` exists (then raise)."""
    try:
        os.link(temporary, path)  # atomic, and fails with FileExistsError when path exists
    except FileExistsError:
        raise FileExistsError(errno.EEXIST, "file exists", str(path)) from None
    except OSError:  # no hard links here (some network or FAT file systems)
        if path.exists():
            raise FileExistsError(errno.EEXIST, "file exists", str(path)) from None
        os.replace(temporary, path)
        return
    os.unlink(temporary)


def check_readable(path, what: str) -> Path:
    """``Path(path)`` if it is a file this process can open; else raise naming the file.

    Parameters
    ----------
    path : str or Path
    what : str
        What the file should be, for the message (e.g. ``"an image file"``).

    Raises
    ------
    InvlightError
        ``"<path>: no such file"``, ``"<path>: is a folder, expected <what>"`` or
        ``"<path>: cannot be opened (<reason>)"``.
    """
    path = Path(path)
    if not path.exists():
        raise InvlightError(f"{path}: no such file")
    if path.is_dir():
        raise InvlightError(f"{path}: is a folder, expected {what}")
    try:
        with open(path, "rb"):
            pass
    except OSError as error:
        raise InvlightError(f"{path}: cannot be opened ({error.strerror})") from None
    return path


def load_npy(path) -> np.ndarray:
    """``np.load`` of a ``.npy`` file without pickles; a broken file raises InvlightError.

    The header is checked first (:func:`invlight.io.check_npy_file`): a claimed size beyond the
    byte limit or beyond the file's length is refused before anything is allocated.
    """
    check_npy_file(path)
    try:
        return np.load(path, allow_pickle=False)
    except Exception as error:  # numpy raises several types for a broken file
        raise InvlightError(f"{path}: not a readable .npy file ({error})") from None


def npy_bytes(array) -> bytes:
    """The bytes of ``array`` as a ``.npy`` file (what ``np.save`` writes)."""
    buffer = io.BytesIO()
    np.save(buffer, np.asarray(array), allow_pickle=False)
    return buffer.getvalue()


def write_npy(path, array) -> Path:
    """Write ``array`` as a ``.npy`` file (no pickles), atomically."""
    return atomic_write(path, npy_bytes(array))
