"""Shared file helpers (temporary shim: the io package's own _files.py replaces it at merge)."""

from __future__ import annotations

from pathlib import Path

from invlight.coeffio import atomic_write
from invlight.errors import InvlightError

__all__ = ["atomic_write", "check_readable"]


def check_readable(path, what: str) -> Path:
    """``Path(path)`` if it is an existing file; otherwise an InvlightError naming ``what``."""
    path = Path(path)
    if not path.exists():
        raise InvlightError(f"{path}: {what} does not exist")
    if not path.is_file():
        raise InvlightError(f"{path}: {what} is not a file")
    return path
