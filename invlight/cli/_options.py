"""Option vocabularies of the command line, built from the library's own constants.

The commands take their choices and help texts from here, and validate through the library's
own checks, so that a new map format, frame or colour space reaches every command at once and
the help cannot drift from what the library accepts. The constants come from
:mod:`invlight.vocabulary` (and the fit's from :mod:`invlight.fit`), plain Python: building the
commands' help imports neither numpy nor JAX. The checks load their library module when called.
"""

from __future__ import annotations

import invlight as il
from invlight.cli._common import UsageError, option_values
from invlight.errors import InvlightError
from invlight.errors import check_choice as _check_choice
from invlight.vocabulary import (COLORSPACES, ENVMAP_FORMATS, FRAME_NAMES, IMAGE_WRITE_SUFFIXES,
                                 MESH_OUTPUT_SUFFIXES, PRIMITIVES, PROJECTIONS)

__all__ = [
    "MAP_FORMATS",
    "FRAME_NAMES",
    "FRAME_HELP",
    "COLORSPACES",
    "IMAGE_WRITE_SUFFIXES",
    "MESH_OUTPUT_SUFFIXES",
    "PROJECTIONS",
    "PRIMITIVES",
    "listing",
    "check_choice",
    "check_map_format",
    "check_frame",
]

#: --format of an environment map: "auto" or one of :data:`invlight.envmap.FORMATS`.
MAP_FORMATS = ("auto", *ENVMAP_FORMATS)
# --frame: FRAME_NAMES, the named frames of invlight.frames.FRAMES, world first.


def listing(choices) -> str:
    """``"a, b or c"``: a help-text list of the choices."""
    choices = [str(c) for c in choices]
    return choices[0] if len(choices) == 1 else ", ".join(choices[:-1]) + " or " + choices[-1]


#: The one description of the frames every command's help uses.
FRAME_HELP = (f"{listing(FRAME_NAMES)}; world is right-handed with z up, rh01 the paper's "
              "(docs/conventions.md, frames).")


def check_choice(option: str, value, choices):
    """:func:`invlight.errors.check_choice` for an option: a value not among ``choices`` is a
    :class:`~invlight.cli._common.UsageError` (exit 2, as a value that does not parse)."""
    with option_values():
        return _check_choice(option, value, choices)


def check_map_format(option: str, value: str) -> str:
    """An environment map's --format: ``auto`` or a format the library knows (its own check)."""
    with option_values():
        return value if value == "auto" else il.envmap.check_format(value, name=option)


def check_frame(option: str, value: str) -> str:
    """A --frame value, checked by :func:`invlight.frames.frame_matrix`."""
    try:
        il.frames.frame_matrix(value)
    except InvlightError:
        raise UsageError(f"{option} must be one of {', '.join(FRAME_NAMES)}; got {value!r}") from None
    return value
