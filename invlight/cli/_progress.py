"""Progress of a long computation on stderr, on a terminal or not (``invlight render``, the
brute-force ``invlight prefilter --reference``).

Nothing is shown for the first :attr:`ProgressSettings.after` seconds (2 by default: a quick run
stays quiet). After that, a terminal gets a rich progress bar (gone when done); anything else (a
log file, a pipe, a CI job) gets one plain line each time the work passes another
:attr:`ProgressSettings.every` (10 %), as tools do in logs::

    brute-force irradiance: 40% (59,821/149,552 normals), 12.4 s elapsed, about 18.6 s left

The delay is the environment variable ``INVLIGHT_PROGRESS_AFTER`` (seconds; ``0`` shows progress
from the start), read by :meth:`ProgressSettings.from_environment`.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from typing import Callable, Optional

from invlight.cli._common import stderr
from invlight.errors import InvlightError

__all__ = ["ProgressSettings", "ProgressReport"]

#: The environment variable of :attr:`ProgressSettings.after`.
PROGRESS_AFTER_VARIABLE = "INVLIGHT_PROGRESS_AFTER"


@dataclass(frozen=True)
class ProgressSettings:
    """When and how often progress is shown.

    Attributes
    ----------
    after : float
        Seconds of work before anything is shown (``INVLIGHT_PROGRESS_AFTER``; 0: from the start).
    every : float
        Fraction of the work between two plain lines when stderr is not a terminal (0.1: a line
        per 10 %).
    """

    after: float = 2.0
    every: float = 0.1

    def __post_init__(self):
        if not (math.isfinite(self.after) and self.after >= 0):
            raise InvlightError(f"{PROGRESS_AFTER_VARIABLE} must be a number of seconds >= 0; got {self.after!r}")
        if not (0 < self.every <= 1):
            raise InvlightError(f"ProgressSettings.every must be in (0, 1]; got {self.every!r}")

    @classmethod
    def from_environment(cls, environ=None) -> "ProgressSettings":
        """The defaults, with ``after`` from ``INVLIGHT_PROGRESS_AFTER`` when it is set."""
        environ = os.environ if environ is None else environ
        text = environ.get(PROGRESS_AFTER_VARIABLE, "").strip()
        if not text:
            return cls()
        try:
            after = float(text)
        except ValueError:
            raise InvlightError(f"{PROGRESS_AFTER_VARIABLE} must be a number of seconds >= 0; got {text!r}") from None
        return cls(after=after)


def _seconds(value: float) -> str:
    return f"{value:.1f} s" if value < 60 else f"{int(value // 60)} min {value % 60:02.0f} s"


class ProgressReport:
    """Reports the progress of one computation on stderr (see the module docstring).

    Use as a context manager; call :meth:`update` with the fraction done, or the callback of
    :meth:`callback` from a library function's ``progress(done, total)``.

    Parameters
    ----------
    label : str
        What runs, e.g. ``"brute-force irradiance"``.
    settings : ProgressSettings, optional
        Default: :meth:`ProgressSettings.from_environment`.
    console : rich.console.Console, optional
        Default: the CLI's stderr console.
    clock : callable, optional
        Seconds (``time.monotonic``).
    """

    def __init__(self, label: str, *, settings: Optional[ProgressSettings] = None, console=None,
                 clock: Callable[[], float] = time.monotonic):
        self.label = label
        self.settings = ProgressSettings.from_environment() if settings is None else settings
        self.console = stderr() if console is None else console
        self.clock = clock
        self._start = None
        self._bar = None
        self._task = None
        self._level = None  # the last line's whole steps of `every`; None before the first line

    def __enter__(self) -> "ProgressReport":
        self._start = self.clock()
        return self

    def __exit__(self, *exc) -> bool:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
        return False

    def update(self, fraction: float, detail: str = "") -> None:
        """Record that ``fraction`` (0 to 1) of the work is done; ``detail`` goes in the line."""
        if self._start is None:
            self._start = self.clock()
        fraction = min(max(float(fraction), 0.0), 1.0)
        elapsed = self.clock() - self._start
        if elapsed < self.settings.after:
            return
        if self.console.is_terminal:
            self._update_bar(fraction, detail)
            return
        level = math.floor(fraction / self.settings.every + 1e-9)  # whole steps of `every` done
        if self._level is not None and level <= self._level:
            return
        self._level = level
        line = f"{self.label}: {100 * fraction:.0f}%"
        if detail:
            line += f" ({detail})"
        line += f", {_seconds(elapsed)} elapsed"
        if 0 < fraction < 1:
            line += f", about {_seconds(elapsed * (1 - fraction) / fraction)} left"
        self.console.file.write(line + "\n")
        self.console.file.flush()

    def _update_bar(self, fraction: float, detail: str) -> None:
        if self._bar is None:
            from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

            self._bar = Progress(TextColumn(self.label), BarColumn(), TextColumn("{task.description}"),
                                 TimeElapsedColumn(), TimeRemainingColumn(), console=self.console, transient=True)
            self._bar.start()
            self._task = self._bar.add_task(detail, total=1.0)
        self._bar.update(self._task, completed=fraction, description=detail)

    def callback(self, part: int = 0, parts: int = 1, unit: str = "normals") -> Callable[[int, int], None]:
        """A ``progress(done, total)`` callback for part ``part`` of ``parts`` equal parts of the work.

        The detail reads ``done/total unit`` (and ``map i of n`` when there are several parts).
        """

        def progress(done: int, total: int) -> None:
            within = done / total if total else 1.0
            detail = f"{done:,}/{total:,} {unit}"
            if parts > 1:
                detail = f"map {part + 1} of {parts}, {detail}"
            self.update((part + within) / parts, detail)

        return progress
