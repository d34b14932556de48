"""The one domain exception of invlight.

Every check of user input (a shape, a file, an option) raises :class:`InvlightError` with a
message that names the argument or file, what was expected and what arrived. It subclasses
``ValueError`` so that code catching ``ValueError`` keeps working; the CLI turns it into one
line on stderr and a non-zero exit code.
"""

from __future__ import annotations

import math
import numbers
import re

__all__ = ["InvlightError", "check_choice", "check_clip_level", "check_last_axis", "check_ridge", "describe_shape",
           "plain_numbers"]

# numpy >= 2 writes scalars as np.float64(0.5), np.int64(3), np.True_ in repr (and so in tuples
# and lists of them); a message shows the number.
_NUMPY_SCALAR_REPR = re.compile(r"np\.(?:float|int|uint|complex)(?:16|32|64|128)?\(([^()]*)\)")
_NUMPY_BOOL_REPR = re.compile(r"np\.(True|False)_")


class InvlightError(ValueError):
    """Bad input to invlight: the message says which argument or file, and why.

    Numbers in the message read as numbers: numpy scalar reprs (``np.float64(0.0)``, which
    ``f"{value!r}"`` or a tuple of numpy scalars produces) are written plainly (``0.0``).
    """

    def __init__(self, message="", *args):
        if isinstance(message, str):
            message = _NUMPY_BOOL_REPR.sub(r"\1", _NUMPY_SCALAR_REPR.sub(r"\1", message))
        super().__init__(message, *args)


def plain_numbers(values) -> str:
    """``(0, 0, 1.5)``: a vector or number as a message shows it (shortest round-trip digits,
    integral values without a decimal point), whatever its numpy type."""
    def one(value) -> str:
        number = float(value)
        return str(int(number)) if number.is_integer() and abs(number) < 1e15 else repr(number)

    if isinstance(values, numbers.Number) or getattr(values, "ndim", None) == 0:
        return one(values)
    return "(" + ", ".join(one(v) for v in values) + ")"


def describe_shape(shape) -> str:
    """Format a shape the way numpy prints it: ``(480, 640)``, ``()``, ``(3,)``."""
    return str(tuple(int(s) for s in shape))


def check_last_axis(name: str, shape, size: int, what: str = "") -> None:
    """Raise :class:`InvlightError` unless ``shape`` is ``(..., size)``.

    Parameters
    ----------
    name : str
        Argument name quoted in the message.
    shape : tuple of int
        The shape that arrived.
    size : int
        The required length of the last axis.
    what : str, optional
        Extra words for the message, e.g. ``"(unit vectors)"``.
    """
    if len(shape) == 0 or shape[-1] != size:
        extra = f" {what}" if what else ""
        raise InvlightError(
            f"{name} must have shape (..., {size}){extra}; got {describe_shape(shape)}"
        )


def check_choice(option: str, value, choices):
    """``value`` if it is one of ``choices``, else an error naming ``option`` and the choices.

    Parameters
    ----------
    option : str
        How the caller calls the option in the message (``--robust``, ``robust``).
    value : object
        The value that arrived.
    choices : sequence
        The library's own vocabulary (``ROBUST_LOSSES``, ``COLORSPACES``, ...).
    """
    if value not in choices:
        raise InvlightError(f"{option} must be one of {', '.join(map(str, choices))}; got {value!r}")
    return value


def check_clip_level(value, name: str = "clip_level"):
    """``value`` as a float if it is a clip level (a finite linear value > 0), None for None.

    Parameters
    ----------
    value : float or None
        The linear pixel value at and above which a pixel counts as saturated.
    name : str
        How the caller calls it in the message (``clip_level``, ``--clip``).
    """
    if value is None:
        return None
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (
        math.isfinite(value) and value > 0
    ):
        raise InvlightError(f"{name} must be a positive linear value (a finite number > 0); got {value!r}")
    return float(value)


def check_ridge(value, name: str = "ridge") -> float:
    """``value`` as a float if it is a ridge weight (a finite number ≥ 0).

    Parameters
    ----------
    value : float
        The ridge λ of the fit, relative to the mean squared residual.
    name : str
        How the caller calls it in the message (``ridge``, ``--ridge``).
    """
    try:
        ridge = float(value)
    except (TypeError, ValueError):
        raise InvlightError(f"{name} must be a finite number >= 0; got {value!r}") from None
    if not (math.isfinite(ridge) and ridge >= 0):
        raise InvlightError(f"{name} must be a finite number >= 0; got {value!r}")
    return ridge
