"""Manifests: one row per fit (CSV or JSON lines), read into :class:`FitItem` values.

A row's columns are ``id``, ``images``, ``normals`` (or ``mesh`` and ``cameras``: the normals are
then ray cast through the cameras, as ``invlight fit --mesh --cameras`` does) and any option of
``invlight fit`` under its command-line name without the dashes (``robust``, ``robust-scale`` or
``robust_scale``, ``clip``, ``flat``, ``shadows``, ...). Each value is checked here with the library's own checks and vocabularies, and a bad
value makes that row's item fail with the message; it never stops the others.
"""

from __future__ import annotations

import csv
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping, Optional

from invlight.errors import InvlightError, check_choice, check_clip_level, check_ridge
from invlight.fit import ROBUST_LOSSES
from invlight.frames import FRAMES
from invlight.geometry import PRIMITIVES
from invlight.io import COLORSPACES, check_readable, parse_albedo

__all__ = [
    "FitItem",
    "UnreadableRow",
    "FIT_OPTIONS",
    "CAPTURE_OPTIONS",
    "NOT_PER_ROW",
    "ID_PATTERN",
    "read_manifest",
    "manifest_items",
    "default_id",
]

#: A manifest ``id`` names the file ``OUTDIR/<id>.json``: letters, digits, ``.``, ``_``, ``-``,
#: not starting with a dot (no folders, no hidden files).
ID_PATTERN = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9._-]{0,199}")

#: Separator of several image paths in one CSV ``images`` cell (JSON lines take a list).
IMAGES_SEPARATOR = ";"


def default_id(row: int) -> str:
    """The id of the ``row``-th data row (from 0) without an ``id`` column: ``000042``."""
    return f"{row:06d}"


def _positive(name: str, value) -> float:
    number = _number(name, value)
    if not (math.isfinite(number) and number > 0):
        raise InvlightError(f"{name} must be a positive number; got {value!r}")
    return number


def _number(name: str, value) -> float:
    if isinstance(value, bool):
        raise InvlightError(f"{name} must be a number; got {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise InvlightError(f"{name} must be a number; got {value!r}") from None


def _flag(name: str, value) -> bool:
    """A switch: JSON true/false, or in CSV true/false, yes/no, 1/0 (any case)."""
    if isinstance(value, bool):
        return value
    text = str(value).strip().lower()
    if text in ("true", "yes", "1"):
        return True
    if text in ("false", "no", "0"):
        return False
    raise InvlightError(f"{name} is a switch: true or false (yes/no, 1/0); got {value!r}")


def _text(name: str, value) -> str:
    if not isinstance(value, str):
        raise InvlightError(f"{name} must be a path; got {value!r}")
    return value


def _samples(name: str, value) -> int:
    number = _number(name, value)
    if not (number.is_integer() and number >= 1):
        raise InvlightError(f"{name} must be a positive integer; got {value!r}")
    return int(number)


def _mesh(name: str, value, base: Path) -> str:
    """A mesh file (relative to the manifest) or a primitive's name, as ``--mesh`` takes."""
    text = _text(name, value)
    path = _resolve(text, base)
    return text if text in PRIMITIVES and not path.exists() else str(path)


def _albedo(name: str, value, base: Path):
    """As ``--albedo``: a number, r,g,b, 'unknown' or a map file (relative to the manifest)."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    text = str(value) if number else _text(name, value)
    if text.strip().lower() == "estimate":
        raise InvlightError(f"{name}: 'estimate' is not a batch option: it fits several photos into one shared "
                            "albedo map and writes a file per photo, where a batch item is one fit (use invlight "
                            "fit --albedo estimate)")
    if _looks_like_path(text):
        return str(_resolve(text, base))  # read (and checked) by the worker that fits the row
    try:
        parse_albedo(text)
    except InvlightError as error:
        raise InvlightError(f"{name}: {error}") from None
    return text


def _looks_like_path(text: str) -> bool:
    """Whether an --albedo value names a map file rather than a number, r,g,b or 'unknown'."""
    if text.strip().lower() == "unknown":
        return False
    try:
        [float(part) for part in text.split(",")]
        return False
    except ValueError:
        return True


def _resolve(text: str, base: Path) -> Path:
    path = Path(text).expanduser()
    return path if path.is_absolute() else base / path


#: The options of ``invlight fit`` a manifest row may set: column name (the option's name without
#: the dashes) → ``(parse(column, value, base) -> value, fit argument)``. Values are checked with
#: the library's own vocabularies and checks; ``tests/test_batch.py`` keeps the column names
#: equal to the command's options, less :data:`NOT_PER_ROW`, and to
#: :data:`invlight.vocabulary.BATCH_FIT_COLUMNS` (what ``invlight batch fit --help`` lists).
FIT_OPTIONS: dict[str, tuple[Callable[[str, Any, Path], Any], str]] = {
    "mask": (lambda name, value, base: str(_resolve(_text(name, value), base)), "mask"),
    "albedo": (_albedo, "albedo"),
    "colorspace": (lambda name, value, base: check_choice(name, value, COLORSPACES), "colorspace"),
    "clip": (lambda name, value, base: check_clip_level(_number(name, value), name), "clip_level"),
    "robust": (lambda name, value, base: check_choice(name, value, ROBUST_LOSSES), "robust"),
    "robust-scale": (lambda name, value, base: _positive(name, value), "robust_scale"),
    "ridge": (lambda name, value, base: check_ridge(value, name), "ridge"),
    "nonnegative": (lambda name, value, base: _flag(name, value), "nonnegative"),
    "frame": (lambda name, value, base: check_choice(name, value, tuple(FRAMES)), "frame"),
}

#: The options of ``invlight fit --mesh MESH --cameras FILE`` a row with ``mesh`` and ``cameras``
#: columns may set: column → ``(parse(column, value, base) -> value, argument of
#: :func:`invlight.capture.image_normals`)``; ``mesh`` and ``cameras`` are paths relative to the
#: manifest (``mesh`` may also name a primitive, as ``--mesh`` does); the keys are
#: :data:`invlight.vocabulary.BATCH_CAPTURE_COLUMNS`.
CAPTURE_OPTIONS: dict[str, tuple[Callable[[str, Any, Path], Any], str]] = {
    "mesh": (_mesh, "mesh"),
    "cameras": (lambda name, value, base: str(_resolve(_text(name, value), base)), "cameras"),
    "flat": (lambda name, value, base: _flag(name, value), "smooth"),
    "shadows": (lambda name, value, base: _flag(name, value), "shadow_samples"),
    "samples": (lambda name, value, base: _samples(name, value), "shadow_samples"),
}

#: Visibility rays per pixel of ``shadows`` without ``samples``: ``invlight fit --samples``'s default.
DEFAULT_SAMPLES = 256

#: ``invlight fit`` options a row cannot set, with the reason (the message of the row's error).
NOT_PER_ROW = {
    "output": "a batch item writes OUTDIR/<id>.json",
    "irradiance-map": "a batch item writes its coefficient file only",
    "preview": "a batch item writes its coefficient file only",
    "residuals": "a batch item writes its coefficient file only",
    "report": "a batch item writes its coefficient file only",
    "per-image": "a batch item is one fit: give one row per image",
    "model": "not in batches yet: the summary table has columns for the SH fit only (--model sh)",
    "lights": "not in batches yet (it goes with --model directional)",
    "ambient": "not in batches yet (it goes with --model directional)",
    "erode": "not in batches yet (it goes with --model directional)",
    "shadow-ratio": "not in batches yet (it goes with --model directional)",
    "albedo-out": "a batch item writes its coefficient file only (and --albedo estimate is not a batch option)",
    "albedo-regions": "--albedo estimate is not a batch option (a batch item is one fit of one image set)",
    "albedo-view": "--albedo estimate is not a batch option (a batch item is one fit of one image set)",
    "stream": "a batch item is one fit in memory: split a fit too large for memory with invlight fit --stream",
    "memory-budget": "a batch item is one fit in memory: split a fit too large for memory with invlight fit --stream",
    "light-order": "not in batches yet: the summary table has columns for 9 coefficients (order-2 light) only",
    "exposure": "not in batches yet: the summary table has no columns for the gains of --exposure per-image",
}


@dataclass(frozen=True)
class UnreadableRow:
    """A manifest line that could not be read as a row: its item fails with ``message``."""

    message: str


@dataclass(frozen=True)
class FitItem:
    """One row of a manifest: what to fit, or why it cannot be.

    Attributes
    ----------
    id : str
        The output's name, ``OUTDIR/<id>.json``.
    row : int
        The data row, from 0 (header and blank lines not counted).
    images : tuple of str
        A folder or image files, as absolute paths (relative ones are relative to the manifest).
    normals : str or None
        The normal map file (None when ``mesh`` and ``cameras`` give the normals).
    options : dict
        Checked ``invlight fit`` options by column name (``{"robust": "huber", ...}``).
    error : str or None
        Why the row cannot be fitted (its item then fails with this message).
    mesh, cameras : str or None
        The mesh (a file, or a primitive's name) and the camera file whose rays give the
        normals (:func:`invlight.capture.image_normals`), instead of ``normals``.
    capture : dict
        Checked :data:`CAPTURE_OPTIONS` other than mesh and cameras (``{"flat": True, ...}``).
    """

    id: str
    row: int
    images: tuple = ()
    normals: Optional[str] = None
    options: dict = field(default_factory=dict)
    error: Optional[str] = None
    mesh: Optional[str] = None
    cameras: Optional[str] = None
    capture: dict = field(default_factory=dict)

    def fit_arguments(self) -> dict:
        """The options as keyword arguments of :func:`invlight.fit.fit_lighting` and
        :func:`invlight.io.read_fit_inputs` (``clip`` → ``clip_level``, ...)."""
        return {FIT_OPTIONS[name][1]: value for name, value in self.options.items()}

    def capture_arguments(self) -> dict:
        """``smooth`` and ``shadow_samples`` of :func:`invlight.capture.image_normals` (and of
        :func:`invlight.capture.capture_source`) for a row with ``mesh`` and ``cameras``."""
        shadows = self.capture.get("shadows", False)
        return {"smooth": not self.capture.get("flat", False),
                "shadow_samples": self.capture.get("samples", DEFAULT_SAMPLES) if shadows else None}

    def fingerprint(self) -> dict:
        """What the item's output depends on, as JSON values: a rerun skips an item whose file
        records the same fingerprint."""
        fingerprint = {"images": list(self.images), "normals": self.normals,
                       "options": {name: self.options[name] for name in sorted(self.options)}}
        if self.mesh is not None:  # rows with a normals column keep the fingerprint they had
            fingerprint.update(mesh=self.mesh, cameras=self.cameras, capture=self.capture_arguments())
        return fingerprint

    def command(self) -> str:
        """The ``invlight fit`` command that fits this item on its own."""
        import shlex

        if self.mesh is None:
            words = ["invlight", "fit", *self.images, str(self.normals)]
        else:
            capture = self.capture_arguments()
            words = ["invlight", "fit", *self.images, "--mesh", self.mesh, "--cameras", str(self.cameras)]
            words += [] if capture["smooth"] else ["--flat"]
            if capture["shadow_samples"] is not None:
                words += ["--shadows", "--samples", str(capture["shadow_samples"])]
        for name in sorted(self.options):
            value = self.options[name]
            if isinstance(value, bool):
                words += [f"--{name}"] if value else []
            else:
                words += [f"--{name}", str(value)]
        return shlex.join(words + ["-o", f"{self.id}.json"])


def _column(key) -> str:
    """A column name as the command's option: ``--robust_scale`` → ``robust-scale``."""
    return str(key).strip().lstrip("-").replace("_", "-").lower()


#: The columns a row may have besides the options: what to fit.
ROW_COLUMNS = ("id", "images", "normals")


def known_columns() -> tuple[str, ...]:
    """Every column a manifest may name: :data:`ROW_COLUMNS`, the capture and fit options, and
    the options of ``invlight fit`` a row cannot set (:data:`NOT_PER_ROW`: their rows fail
    saying why)."""
    return (*ROW_COLUMNS, *CAPTURE_OPTIONS, *FIT_OPTIONS, *NOT_PER_ROW)


def check_columns(columns: Iterable, where: str) -> None:
    """An error naming the first unknown column (and the known one it is nearest to, if any):
    ``"unknown column 'normal'; did you mean 'normals'?"``; ``where`` prefixes the message."""
    import difflib

    known = known_columns()
    for raw in columns:
        if raw is None:
            raise InvlightError(f"{where}: a row has more cells than the header has columns")
        name = _column(raw)
        if name in known:
            continue
        close = difflib.get_close_matches(name, known, n=1, cutoff=0.6)
        suggestion = f"; did you mean {close[0]!r}?" if close else (
            f"; a manifest's columns are {', '.join(ROW_COLUMNS)} (or {', '.join(CAPTURE_OPTIONS)}) and "
            f"{', '.join(FIT_OPTIONS)}")
        raise InvlightError(f"{where}: unknown column {str(raw).strip()!r}{suggestion}")


def _where(item_id: str, row: int, line: Optional[int]) -> str:
    """How a row's error names it: its id and its 1-based line in the file (or row, from a list)."""
    return f"id {item_id!r} ({f'line {line}' if line is not None else f'row {row + 1}'})"


def _item(row: int, values: Mapping[str, Any], base: Path, line: Optional[int] = None) -> FitItem:
    """The item of one row (with ``error`` set when the row is bad); ``line``: its line in the file."""
    cells = {_column(k): v for k, v in values.items() if k is not None and v is not None and v != ""}
    raw_id = cells.pop("id", None)
    item_id = default_id(row) if raw_id is None else str(raw_id).strip()
    try:
        if not ID_PATTERN.fullmatch(item_id):
            raise InvlightError(f"id {item_id!r} is not a file name: use letters, digits, '.', '_' "
                                f"and '-' (not starting with '.')")
        images = cells.pop("images", None)
        normals = cells.pop("normals", None)
        if images is None:
            raise InvlightError("no images (a folder, or image files separated by ';')")
        if isinstance(images, str):
            images = [part.strip() for part in images.split(IMAGES_SEPARATOR) if part.strip()]
        elif not (isinstance(images, list) and all(isinstance(p, str) for p in images)):
            raise InvlightError(f"images must be a path or a list of paths; got {images!r}")
        capture = {name: CAPTURE_OPTIONS[name][0](name, cells.pop(name), base)
                   for name in list(cells) if name in CAPTURE_OPTIONS}
        mesh, cameras = capture.pop("mesh", None), capture.pop("cameras", None)
        # The rules of `invlight fit`: NORMALS, or --mesh with --cameras (and their options).
        if mesh is not None and normals is not None:
            raise InvlightError("normals given together with mesh: mesh and cameras give the normals "
                                "(ray cast through the cameras), so give one or the other")
        if mesh is None:
            given = {"cameras": cameras, "flat": capture.get("flat") or None,
                     "shadows": capture.get("shadows") or None, "samples": capture.get("samples")}
            for name, value in given.items():
                if value is not None:
                    raise InvlightError(f"{name} needs a mesh column (the normals are then ray cast)")
            if normals is None:
                raise InvlightError("no normals (a .npy or EXR normal map, or mesh and cameras columns)")
        elif cameras is None:
            raise InvlightError("mesh needs a cameras column (the cameras that took the images)")
        if "samples" in capture and not capture.get("shadows", False):
            raise InvlightError("samples goes with shadows (the visibility rays per pixel)")
        options = {}
        for name, value in cells.items():
            if name in NOT_PER_ROW:
                raise InvlightError(f"{name}: {NOT_PER_ROW[name]}")
            if name not in FIT_OPTIONS:  # (manifest_items refused unknown columns before any row)
                raise InvlightError(f"unknown option {name!r}; a row takes id, images, normals (or "
                                    f"{', '.join(CAPTURE_OPTIONS)}) and {', '.join(FIT_OPTIONS)}")
            options[name] = FIT_OPTIONS[name][0](name, value, base)
        return FitItem(id=item_id, row=row, images=tuple(str(_resolve(p, base)) for p in images),
                       normals=None if normals is None else str(_resolve(_text("normals", normals), base)),
                       options=options, mesh=mesh, cameras=cameras, capture=capture)
    except InvlightError as error:
        return FitItem(id=item_id, row=row, error=f"{_where(item_id, row, line)}: {error}")


def manifest_items(rows: Iterable[Mapping[str, Any]], *, base=".", name: str = "the manifest",
                   lines: Optional[list] = None) -> list[FitItem]:
    """The items of manifest rows (mappings column → value), paths relative to ``base``.

    Parameters
    ----------
    rows : iterable of mapping
        One mapping per fit: ``id`` (optional), ``images``, ``normals`` and options.
    base : str or Path, keyword-only
        Folder that relative paths are relative to.
    name : str, keyword-only
        How messages name the manifest.
    lines : list of int, keyword-only, optional
        Each row's 1-based line in the manifest file, for messages (default: rows are named by
        their 1-based position).

    Returns
    -------
    list of FitItem
        One per row; a bad row gives an item with ``error`` set, naming the row's id and line
        (``"id 'b' (line 3): robust must be one of ..."``).

    Raises
    ------
    InvlightError
        A column no row may have (checked before any row is read: ``"unknown column 'normal';
        did you mean 'normals'?"``), or two rows with one id (they would write one file).
    """
    base = Path(base)
    rows = list(rows)
    lines = [None] * len(rows) if lines is None else list(lines)
    for row, values in enumerate(rows):
        if isinstance(values, Mapping):
            where = f"{name}, line {lines[row]}" if lines[row] is not None else f"{name}, row {row + 1}"
            check_columns(values.keys(), where)
    items = []
    for row, values in enumerate(rows):
        where = _where(default_id(row), row, lines[row])
        if isinstance(values, UnreadableRow):
            items.append(FitItem(id=default_id(row), row=row, error=f"{where}: {values.message}"))
            continue
        if not isinstance(values, Mapping):
            items.append(FitItem(id=default_id(row), row=row,
                                 error=f"{where}: expected an object of columns; got {values!r}"))
            continue
        items.append(_item(row, values, base, lines[row]))
    seen: dict[str, int] = {}
    for item in items:
        if item.id in seen:
            both = (f"lines {lines[seen[item.id]]} and {lines[item.row]}" if lines[item.row] is not None
                    else f"rows {seen[item.id] + 1} and {item.row + 1}")
            raise InvlightError(f"{name}: {both} have the same id {item.id!r} (each id names one output file)")
        seen[item.id] = item.row
    return items


def read_manifest(path) -> list[FitItem]:
    """Read a manifest: CSV with a header row, or JSON lines (``.jsonl``, ``.ndjson``).

    Parameters
    ----------
    path : str or Path
        The manifest. Relative paths in it are relative to its folder. In CSV, several image
        files in one ``images`` cell are separated by ``;``; empty cells are options not set.

    Returns
    -------
    list of FitItem
        One per data row (blank lines skipped); a bad row gives an item with ``error`` set.

    Raises
    ------
    InvlightError
        An unreadable or empty manifest, a CSV without an ``images`` column, or two rows with
        one id.
    """
    path = check_readable(path, "a manifest (CSV or JSON lines)")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as error:
        raise InvlightError(f"{path}: not a text manifest ({error})") from None
    rows: list = []
    lines: list[int] = []  # each row's 1-based line in the file
    if path.suffix.lower() in (".jsonl", ".ndjson", ".json"):
        for line_number, line in enumerate(text.splitlines(), start=1):
            if not line.strip():
                continue
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as error:
                rows.append(UnreadableRow(f"line {line_number} is not JSON ({error.msg})"))
            lines.append(line_number)
    elif path.suffix.lower() == ".csv":
        numbered = [(number, line) for number, line in enumerate(text.splitlines(), start=1) if line.strip()]
        reader = csv.DictReader(line for _, line in numbered)
        columns = [_column(c) for c in (reader.fieldnames or [])]
        if "images" not in columns:
            raise InvlightError(f"{path}: a CSV manifest needs a header row with an images column "
                                f"(and normals); got columns {reader.fieldnames}")
        check_columns(reader.fieldnames, f"{path}, line {numbered[0][0]}")  # the header: before any row
        for values in reader:
            rows.append(values)
            lines.append(numbered[reader.line_num - 1][0])
    else:
        raise InvlightError(f"{path}: a manifest ends in .csv or .jsonl (JSON lines); got {path.suffix!r}")
    if not rows:
        raise InvlightError(f"{path}: the manifest has no rows")
    return manifest_items(rows, base=path.parent, name=str(path), lines=lines)
