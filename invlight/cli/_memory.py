"""The memory budget of ``invlight fit``: when a plain joint fit streams by itself.

A plain least-squares SH fit of ``invlight fit IMAGES NORMALS`` (the options ``--stream`` takes)
gives the same coefficients read into memory or streamed (:class:`invlight.io.ImageStream`
accumulates the same normal equations one image at a time), and the streamed fit is not slower
(benchmarks/bench_stream.py). So when the in-memory fit would need more than the budget, the
command streams and says so in one line; ``--stream`` streams whatever the size.

The budget (docs/conventions.md, "Memory"): ``--memory-budget SIZE``, else the environment
variable ``INVLIGHT_MEMORY_BUDGET``, else half of the machine's available memory, at most
:attr:`MemorySettings.ceiling` (1 GB). A size is bytes, or a number with a unit: ``512M``,
``1.5GB``, ``2GiB`` (K/M/G/T are powers of 1000, KiB/MiB/GiB/TiB of 1024).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from typing import Optional

from invlight.errors import InvlightError

__all__ = ["MEMORY_BUDGET_VARIABLE", "MemorySettings", "parse_size", "available_memory", "format_bytes"]

#: The environment variable of the budget (a size, as ``--memory-budget``).
MEMORY_BUDGET_VARIABLE = "INVLIGHT_MEMORY_BUDGET"

_UNITS = {"": 1, "b": 1, "k": 10**3, "kb": 10**3, "m": 10**6, "mb": 10**6, "g": 10**9, "gb": 10**9,
          "t": 10**12, "tb": 10**12, "kib": 2**10, "mib": 2**20, "gib": 2**30, "tib": 2**40}
_SIZE = re.compile(r"\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*([a-zA-Z]*)\s*")


def parse_size(text: str, name: str) -> int:
    """Bytes of a size ``"512M"``, ``"1.5GB"``, ``"2GiB"``, ``"1000000"``; an error naming ``name``."""
    match = _SIZE.fullmatch(str(text))
    unit = match.group(2).lower() if match else None
    if match is None or unit not in _UNITS:
        raise InvlightError(f"{name} must be a size such as 512M, 1.5GB or 2GiB (bytes without a unit); "
                            f"got {text!r}")
    value = float(match.group(1)) * _UNITS[unit]
    if not (math.isfinite(value) and value > 0):
        raise InvlightError(f"{name} must be a size > 0; got {text!r}")
    return int(value)


def format_bytes(value: float) -> str:
    """``2.9 GB``, ``512 MB``: a size for a message (powers of 1000)."""
    for unit, size in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if value >= size:
            return f"{value / size:.2g} {unit}" if value < 10 * size else f"{value / size:.0f} {unit}"
    return f"{int(value)} bytes"


def available_memory() -> Optional[int]:
    """The machine's available memory in bytes (Linux ``MemAvailable``, else free pages), or None."""
    try:
        with open("/proc/meminfo", encoding="ascii") as stream:
            for line in stream:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


@dataclass(frozen=True)
class MemorySettings:
    """When a plain ``invlight fit IMAGES NORMALS`` streams by itself.

    Attributes
    ----------
    budget : int or None
        Bytes the in-memory fit may use; None: the default, half of :func:`available_memory`
        at most :attr:`ceiling`.
    ceiling : int
        The default budget's upper end (1 GB): streaming costs nothing in speed, so the
        default does not hold gigabytes of images that a stream reads one at a time.
    bytes_per_pixel : float
        What the in-memory joint fit holds per image pixel at its peak: measured 58 bytes
        (2.9 GB for 48 views of 1024 × 1024 with an (N, H, W, 3) normal map,
        benchmarks/bench_stream.py ``--in-memory``): the float32 image and normals (24 bytes),
        the mask and saturation flags, and the fit's own float32 copies of both.
    """

    budget: Optional[int] = None
    ceiling: int = 10**9
    bytes_per_pixel: float = 58.0

    def __post_init__(self):
        if self.budget is not None and not self.budget > 0:
            raise InvlightError(f"MemorySettings.budget must be a number of bytes > 0 or None; got {self.budget!r}")

    @classmethod
    def from_option(cls, value: Optional[str], environ=None) -> "MemorySettings":
        """``--memory-budget`` when given, else ``INVLIGHT_MEMORY_BUDGET`` when set, else the default."""
        environ = os.environ if environ is None else environ
        if value is not None:
            return cls(budget=parse_size(value, "--memory-budget"))
        text = environ.get(MEMORY_BUDGET_VARIABLE, "").strip()
        return cls(budget=parse_size(text, MEMORY_BUDGET_VARIABLE)) if text else cls()

    def limit(self) -> int:
        """The budget in bytes (the default worked out on this machine now)."""
        if self.budget is not None:
            return self.budget
        available = available_memory()
        return self.ceiling if available is None else min(self.ceiling, available // 2)

    def needed(self, count: int, width: int, height: int) -> int:
        """The in-memory fit's estimated peak for ``count`` images of ``width`` × ``height``."""
        return int(self.bytes_per_pixel * count * width * height)
