"""Coefficient files: the JSON format of docs/conventions.md and ((L+1)², 3) ``.npy`` arrays.

JSON files hold radiance coefficients L_lm in a named frame, the three 4 × 4 matrices of eq 12,
and free-form metadata (what produced the file: source, command, fit statistics). They are
written atomically: a temporary file in the same folder, then a rename, so a crash never leaves a
half-written file behind.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from invlight.errors import InvlightError, describe_shape
from invlight.frames import FRAMES
from invlight.io._files import atomic_write, check_readable, load_npy, npy_bytes
from invlight.irradiance import quadratic_form_entries, stack_matrix
from invlight.sh import order_from_num_coefficients, sh_degree_order

__all__ = [
    "read_coefficients",
    "read_lights",
    "read_higher_order",
    "read_exposure",
    "write_coefficients",
    "coefficients_document",
    "json_default",
    "COEFFICIENT_FORMAT",
    "COEFFICIENT_FORMAT_VERSION",
]

COEFFICIENT_FORMAT = "invlight-sh"
"""The ``"format"`` of a JSON coefficient file."""
COEFFICIENT_FORMAT_VERSION = 1
"""The ``"version"`` this invlight writes and reads."""


def _as_coefficient_array(coeffs, name: str = "coeffs") -> np.ndarray:
    array = np.asarray(coeffs, dtype=np.float64)
    if array.ndim != 2:
        raise InvlightError(
            f"{name} must have shape ((L+1)^2, 3), e.g. (9, 3); got {describe_shape(array.shape)}"
        )
    order_from_num_coefficients(array.shape[0], name)
    if not np.all(np.isfinite(array)):
        raise InvlightError(f"{name} contains NaN or Inf values")
    return array


#: The entry of a coefficient file holding a light of order > 2 (a shadow-aware fit's
#: ``light_order``): its ((L+1)², 3) coefficients, whose first 9 rows are ``"coefficients"``.
HIGHER_ORDER_KEY = "higher_order_coefficients"
#: The entry of an ``exposure="per-image"`` fit: its images, gains and their standard errors
#: (not "exposure", which a synthetic truth file uses for its exposure in stops).
EXPOSURE_KEY = "per_image_exposure"


def _check_higher_order(where: str, higher, coeffs: np.ndarray) -> np.ndarray:
    """``higher`` as a ((L+1)², 3) float64 array, L ≥ 3, whose first 9 rows match ``coeffs``."""
    try:
        array = np.asarray(higher, dtype=np.float64)
    except (TypeError, ValueError, OverflowError, RecursionError):
        raise InvlightError(f"{where} must be a list of [r, g, b] rows; got {_short(higher)}") from None
    if (array.ndim != 2 or array.shape[1] != coeffs.shape[1] or array.shape[0] <= 9
            or math.isqrt(array.shape[0]) ** 2 != array.shape[0]):
        raise InvlightError(
            f"{where} must have shape ((L+1)^2, {coeffs.shape[1]}) with L >= 3, e.g. (16, 3) or (81, 3); "
            f"got {describe_shape(array.shape)}"
        )
    if not np.all(np.isfinite(array)):
        raise InvlightError(f"{where} contains NaN or Inf values")
    if coeffs.shape[0] != 9:
        raise InvlightError(f"{where} goes with 9 \"coefficients\" (their order-2 part); got {coeffs.shape[0]}")
    tolerance = 1e-9 * max(float(np.max(np.abs(coeffs))), 1e-300)
    if not np.all(np.abs(array[:9] - coeffs) <= tolerance):
        raise InvlightError(
            f"{where}: its first 9 rows must equal \"coefficients\" (the light's order-2 part); "
            f"they differ by up to {float(np.max(np.abs(array[:9] - coeffs))):.3g}"
        )
    return array


def coefficients_document(
    coeffs, *, frame: str = "world", metadata: Mapping[str, Any] | None = None, higher_order=None,
) -> dict:
    """The JSON document (a dict) of docs/conventions.md for ``coeffs``.

    Parameters
    ----------
    coeffs : ((L+1)², C) float
        Radiance coefficients L_lm in ``frame``.
    frame : str, keyword-only
        A named frame of :data:`invlight.frames.FRAMES`.
    metadata : mapping, keyword-only
        Extra JSON-serialisable entries (source file, command, fit statistics).
    higher_order : ((L+1)², C) float, L ≥ 3, keyword-only, optional
        The whole light of a fit of order L > 2 (``fit_lighting(..., model=SH(L))``), stored
        as ``"higher_order_coefficients"``; ``coeffs`` must be its first 9 rows (order-2
        readers read those).
    """
    array = _as_coefficient_array(coeffs)
    if frame not in FRAMES:
        raise InvlightError(f"frame must be one of {', '.join(sorted(FRAMES))}; got {frame!r}")
    order = [list(sh_degree_order(k)) for k in range(array.shape[0])]
    document: dict[str, Any] = {
        "format": COEFFICIENT_FORMAT,
        "version": COEFFICIENT_FORMAT_VERSION,
        "frame": frame,
        "order": order,
        "coefficients": array.tolist(),
    }
    if array.shape[0] == 9:
        # numpy, not JAX: writing a file should not pay for JAX dispatch and compilation
        document["irradiance_matrix"] = stack_matrix(np, quadratic_form_entries(array)).tolist()
    if higher_order is not None:
        document[HIGHER_ORDER_KEY] = _check_higher_order("higher_order", higher_order, array).tolist()
    reserved = set(document) | {HIGHER_ORDER_KEY}
    for key, value in (metadata or {}).items():
        if key in reserved:
            raise InvlightError(f"metadata key {key!r} is reserved by the coefficient format")
        document[key] = value
    return document


def json_default(value):
    """The ``default=`` of :func:`json.dumps` for the values invlight's documents hold.

    Parameters
    ----------
    value : numpy scalar, numpy or JAX array, Path
        A value :mod:`json` cannot write itself.

    Returns
    -------
    int, float, bool, str or list
        NumPy scalars as Python numbers (``np.bool_`` as bool), arrays (anything with
        ``__array__``) as nested lists, paths as strings.

    Raises
    ------
    TypeError
        Any other type (as :func:`json.dumps` expects of ``default``).
    """
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "__array__"):
        return np.asarray(value).tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def write_coefficients(
    path, coeffs, *, frame: str = "world", metadata: Mapping[str, Any] | None = None,
    exclusive: bool = False, higher_order=None,
) -> Path:
    """Write a coefficient file: ``.json`` (docs/conventions.md) or ``.npy`` ((L+1)², 3) float64.

    Written atomically. ``frame`` and ``metadata`` are stored in JSON files only; a ``.npy``
    holds world-frame coefficients unless you say otherwise when reading it.

    Parameters
    ----------
    path : str or Path
    coeffs : ((L+1)², 3) float
        Radiance coefficients L_lm in ``frame``.
    frame : str, keyword-only
    metadata : mapping, keyword-only, optional
        Extra JSON entries (see :func:`coefficients_document`).
    exclusive : bool, keyword-only
        Never replace an existing file: raise ``FileExistsError`` instead (see
        :func:`invlight.io.atomic_write`).
    higher_order : ((L+1)², 3) float, L ≥ 3, keyword-only, optional
        JSON only: the whole light of a fit of order L > 2, whose first 9 rows are ``coeffs``
        (see :func:`coefficients_document`; read back with :func:`read_higher_order`).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".npy":
        if higher_order is not None:
            raise InvlightError(
                f"{path}: a .npy coefficient file holds one array; write the light of order > 2 to a "
                ".json file (its \"higher_order_coefficients\"), or its whole array to the .npy"
            )
        return atomic_write(path, npy_bytes(_as_coefficient_array(coeffs)), exclusive=exclusive)
    if suffix != ".json":
        raise InvlightError(f"{path}: coefficient files end in .json or .npy; got {suffix!r}")
    document = coefficients_document(coeffs, frame=frame, metadata=metadata, higher_order=higher_order)
    try:
        text = json.dumps(document, indent=1, default=json_default, allow_nan=False)
    except (TypeError, ValueError) as error:  # NaN/Inf or an object JSON cannot hold, in metadata
        raise InvlightError(f"{path}: metadata cannot be written as JSON ({error})") from None
    return atomic_write(path, text + "\n", exclusive=exclusive)


def read_coefficients(path, *, with_document: bool = False):
    """Read a coefficient file (``.json`` of docs/conventions.md, or a ((L+1)², 3) ``.npy``).

    Parameters
    ----------
    path : str or Path
    with_document : bool, keyword-only
        Also return the whole JSON document (for a ``.npy``: ``{"frame": "world"}``).

    Returns
    -------
    coeffs : ((L+1)², 3) float64
        Radiance coefficients in the file's frame (``document["frame"]``).
    document : dict, only with ``with_document=True``
    """
    path = check_readable(path, "a coefficient file (.json or .npy)")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        array = _check_read_array(path, load_npy(path))
        return (array, {"frame": "world"}) if with_document else array
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as error:
        # ValueError: a JSON syntax error, or an integer of more than 4300 digits;
        # RecursionError: arrays nested thousands deep.
        raise InvlightError(f"{path}: not a JSON coefficient file ({_first_line(error)})") from None
    if not isinstance(document, dict) or document.get("format") != COEFFICIENT_FORMAT:
        raise InvlightError(f"{path}: not an invlight coefficient file (no \"format\": \"{COEFFICIENT_FORMAT}\")")
    if document.get("version") != COEFFICIENT_FORMAT_VERSION:
        raise InvlightError(
            f"{path}: coefficient file version {_short(document.get('version'))} is not supported "
            f"(this invlight reads version {COEFFICIENT_FORMAT_VERSION})"
        )
    frame = document.get("frame", "world")
    if not isinstance(frame, str) or frame not in FRAMES:
        raise InvlightError(
            f"{path}: unknown frame {_short(frame)}; expected one of {', '.join(sorted(FRAMES))}"
        )
    try:
        array = np.asarray(document["coefficients"], dtype=np.float64)
    except (KeyError, TypeError, ValueError, OverflowError, RecursionError):
        raise InvlightError(f"{path}: \"coefficients\" must be a list of [r, g, b] rows") from None
    array = _check_read_array(path, array)
    order = document.get("order")
    expected = [list(sh_degree_order(k)) for k in range(array.shape[0])]
    if order is not None and order != expected:
        raise InvlightError(f"{path}: \"order\" must list (l, m) as {expected[:3]}...; got {_short(order)}")
    if HIGHER_ORDER_KEY in document:  # checked here, so that no reader accepts a broken file
        _check_higher_order(f"{path}: \"{HIGHER_ORDER_KEY}\"", document[HIGHER_ORDER_KEY], array)
    if EXPOSURE_KEY in document:
        read_exposure(path, document)  # a malformed entry is refused, not passed on
    return (array, document) if with_document else array


def read_higher_order(path, document: Mapping[str, Any]):
    """The light of order > 2 of a coefficient file's ``"higher_order_coefficients"``, checked.

    Parameters
    ----------
    path : str or Path
        The file the document came from, for messages.
    document : mapping
        The document :func:`read_coefficients` returns with ``with_document=True``.

    Returns
    -------
    ((L+1)², 3) float64 or None
        Radiance coefficients of order L ≥ 3 in the file's frame (their first 9 rows are its
        ``"coefficients"``), or None when the file holds order-2 light only.
    """
    entry = document.get(HIGHER_ORDER_KEY)
    if entry is None:
        return None
    try:
        coeffs = np.asarray(document["coefficients"], dtype=np.float64)
    except (KeyError, TypeError, ValueError, OverflowError, RecursionError):
        raise InvlightError(f"{path}: \"coefficients\" must be a list of [r, g, b] rows") from None
    return _check_higher_order(f"{path}: \"{HIGHER_ORDER_KEY}\"", entry, _check_read_array(Path(path), coeffs))


def _first_line(error: BaseException) -> str:
    text = str(error).strip()
    return text.splitlines()[0][:200] if text else type(error).__name__


def _short(value) -> str:
    """``repr(value)`` cut to 60 characters, for a message about a document's entry."""
    try:
        text = repr(value)
    except RecursionError:
        return "a deeply nested value"
    return text if len(text) <= 60 else text[:57] + "..."


def _check_read_array(path: Path, array: np.ndarray) -> np.ndarray:
    if array.ndim != 2 or array.shape[1] != 3 or math.isqrt(array.shape[0]) ** 2 != array.shape[0]:
        raise InvlightError(
            f"{path}: coefficients must have shape (9, 3) (or ((L+1)^2, 3)); got {describe_shape(array.shape)}"
        )
    if not np.issubdtype(array.dtype, np.number):
        raise InvlightError(f"{path}: coefficients must be numbers; got dtype {array.dtype}")
    array = array.astype(np.float64)
    if not np.all(np.isfinite(array)):
        raise InvlightError(f"{path}: coefficients contain NaN or Inf")
    return array


#: How far from 1 the norm of a stored light direction may be (a fit's float32 normalisation
#: written as JSON is within 1e-7).
UNIT_TOLERANCE = 1e-5


def read_lights(path, document: Mapping[str, Any]) -> list[dict]:
    """The directional lights of a coefficient file's ``"lights"`` entry, checked.

    Parameters
    ----------
    path : str or Path
        The file the document came from, for messages.
    document : mapping
        The document :func:`read_coefficients` returns with ``with_document=True``.

    Returns
    -------
    list of dict
        One ``{"direction": (3,) float64 unit vector towards the light, "intensity": (3,)
        float64}`` per ``"type": "directional"`` item, in the file's frame and order; ``[]``
        when the file has no ``"lights"``. Ambient items are not returned: the file's
        ``"coefficients"`` already hold them (docs/conventions.md, "Coefficient files").
    """
    entry = document.get("lights")
    if entry is None:
        return []
    if not isinstance(entry, list):
        raise InvlightError(f"{path}: \"lights\" must be a list of light objects; got {_short(entry)}")
    lights = []
    for index, item in enumerate(entry):
        if not isinstance(item, dict) or item.get("type") not in ("directional", "ambient"):
            raise InvlightError(
                f"{path}: lights[{index}] must be an object with \"type\" \"directional\" or "
                f"\"ambient\"; got {_short(item)}"
            )
        if item["type"] != "directional":
            continue
        direction = _light_vector(path, index, item, "direction")
        norm = float(np.linalg.norm(direction))
        if abs(norm - 1.0) > UNIT_TOLERANCE:
            raise InvlightError(
                f"{path}: lights[{index}].direction must be a unit vector (towards the light); "
                f"got {direction.tolist()} of length {norm:.6g}"
            )
        lights.append({"direction": direction, "intensity": _light_vector(path, index, item, "intensity")})
    return lights


def _light_vector(path, index: int, item: Mapping[str, Any], key: str) -> np.ndarray:
    value = item.get(key)
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError, OverflowError, RecursionError):
        array = None
    if array is None or array.shape != (3,):
        raise InvlightError(f"{path}: lights[{index}].{key} must be 3 numbers; got {_short(value)}")
    if not np.all(np.isfinite(array)):
        raise InvlightError(f"{path}: lights[{index}].{key} contains NaN or Inf: {array.tolist()}")
    return array


def read_exposure(path, document: Mapping[str, Any]) -> dict | None:
    """The gains of a coefficient file's ``"per_image_exposure"`` entry (an ``exposure="per-image"``
    fit), checked.

    Parameters
    ----------
    path : str or Path
        The file the document came from, for messages.
    document : mapping
        The document :func:`read_coefficients` returns with ``with_document=True``.

    Returns
    -------
    dict or None
        ``{"reference": str, "images": list of N str, "gains": (N,) float64, "standard_errors":
        (N,) float64, "linked": (N,) bool}`` in the fit's image order (the first image's gain
        is 1: the coefficients are the lighting at its exposure); None when the file has no
        ``"per_image_exposure"``.
    """
    entry = document.get(EXPOSURE_KEY)
    if entry is None:
        return None
    if not isinstance(entry, dict):
        raise InvlightError(f"{path}: \"{EXPOSURE_KEY}\" must be an object with images, gains and standard_errors; "
                            f"got {_short(entry)}")
    images = entry.get("images")
    if not isinstance(images, list) or not images or not all(isinstance(name, str) for name in images):
        raise InvlightError(f"{path}: {EXPOSURE_KEY}.images must be a non-empty list of image names; got {_short(images)}")
    count = len(images)
    reference = entry.get("reference", images[0])
    if reference != images[0]:
        raise InvlightError(f"{path}: {EXPOSURE_KEY}.reference must be the first image, {images[0]!r}; got {_short(reference)}")
    out = {"reference": reference, "images": list(images)}
    for key in ("gains", "standard_errors"):
        value = entry.get(key)
        try:
            array = np.asarray(value, dtype=np.float64)
        except (TypeError, ValueError, OverflowError, RecursionError):
            array = None
        if array is None or array.shape != (count,):
            raise InvlightError(f"{path}: {EXPOSURE_KEY}.{key} must be {count} numbers (one per image); got {_short(value)}")
        if not np.all(np.isfinite(array)):
            raise InvlightError(f"{path}: {EXPOSURE_KEY}.{key} contains NaN or Inf: {array.tolist()}")
        out[key] = array
    if not np.all(out["gains"] > 0):
        raise InvlightError(f"{path}: {EXPOSURE_KEY}.gains must be positive; got {out['gains'].tolist()}")
    if abs(out["gains"][0] - 1.0) > 1e-9:
        raise InvlightError(f"{path}: {EXPOSURE_KEY}.gains[0] must be 1 (the reference image); got {out['gains'][0]}")
    if not np.all(out["standard_errors"] >= 0):
        raise InvlightError(f"{path}: {EXPOSURE_KEY}.standard_errors must be >= 0; got {out['standard_errors'].tolist()}")
    linked = entry.get("linked", [True] * count)
    if not isinstance(linked, list) or len(linked) != count or not all(isinstance(v, bool) for v in linked):
        raise InvlightError(f"{path}: {EXPOSURE_KEY}.linked must be {count} booleans (one per image); got {_short(linked)}")
    out["linked"] = np.asarray(linked, bool)
    return out
