"""A coefficient file's world-frame lighting, and another tool's file written and read back
(the conversions are :mod:`~invlight.interop._formats`' and :mod:`~invlight.interop._conventions`')."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from invlight.errors import InvlightError
from invlight.frames import change_frame, frame_matrix
from invlight.interop._conventions import check_target
from invlight.interop._formats import decode, detect_source, encode
from invlight.io import atomic_write, check_readable, read_coefficients, read_lights

__all__ = ["world_coefficients", "world_lighting", "export_text", "export_lighting", "import_lighting"]


def world_coefficients(path) -> np.ndarray:
    """The (9, 3) world-frame radiance coefficients of a coefficient file (any frame it is in).

    Parameters
    ----------
    path : str or Path
        A coefficient file of docs/conventions.md (``.json`` or ``.npy``).
    """
    import jax

    coeffs, document = read_coefficients(path, with_document=True)
    if coeffs.shape != (9, 3):
        raise InvlightError(f"{path}: export needs order-2 coefficients (9, 3); got {coeffs.shape}")
    frame = document.get("frame", "world")
    if frame == "world":
        return coeffs
    with jax.enable_x64(True):
        return np.asarray(change_frame(coeffs, source=frame, target="world"), np.float64)


def world_lighting(path):
    """The world-frame coefficients and directional lights of a coefficient file.

    Parameters
    ----------
    path : str or Path
        A coefficient file (``.json`` or ``.npy``); its ``"lights"`` entry is read by
        :func:`invlight.io.read_lights` (unit, finite directions, or an error naming the file).

    Returns
    -------
    coeffs : (9, 3) float64
        Radiance L_lm of the whole model, world frame (:func:`world_coefficients`).
    lights : list of dict
        ``{"direction": (3,) towards the light, "intensity": (3,)}``, world frame; ``[]`` for a
        file without lights.
    """
    coeffs = world_coefficients(path)
    _, document = read_coefficients(path, with_document=True)
    matrix = frame_matrix(document.get("frame", "world"))  # d_world = F d_frame
    lights = [{"direction": matrix @ light["direction"], "intensity": light["intensity"]}
              for light in read_lights(path, document)]
    return coeffs, lights


def export_text(coeffs, *, target: str, suffix: str | None = None, frame: str | None = None,
                light=None):
    """The contents of ``target``'s file for world-frame ``coeffs`` (str, or bytes for .glb).

    Parameters
    ----------
    coeffs : (9, 3) float
        Radiance coefficients L_lm in the world frame.
    target : str, keyword-only
        One of :data:`TARGETS`.
    suffix : str, keyword-only, optional
        The file kind (``.gltf``/``.glb``, ``.json``/``.js``, ...); default the target's first.
    frame : str, keyword-only, optional
        A named frame to write in instead of the tool's own (the shaders take any).
    light : dict, keyword-only, optional
        The main light (``{"direction", "intensity"}``, world frame) for ``arcore``/``arkit``;
        ``coeffs`` then hold the whole model, light included (see :func:`main_light_values`).
    """
    return encode(coeffs, target=target, suffix=suffix, frame=frame, light=light)


def export_lighting(path, coeffs, *, target: str, frame: str | None = None, light=None) -> Path:
    """Write ``coeffs`` as ``target``'s file (kind chosen by the suffix), atomically.

    Parameters
    ----------
    path : str or Path
    coeffs : (9, 3) float
        Radiance coefficients L_lm in the world frame.
    target : str, keyword-only
    frame : str, keyword-only, optional
    light : dict, keyword-only, optional
        The main light, world frame (``arcore``, ``arkit``; see :func:`export_text`).

    Returns
    -------
    Path
    """
    path = Path(path)
    spec = check_target(target)
    suffix = path.suffix.lower()
    if suffix not in spec.suffixes:
        raise InvlightError(f"{path}: a {target} file ends in {' or '.join(spec.suffixes)}; got {suffix or 'no suffix'!r}")
    return atomic_write(path, encode(coeffs, target=target, suffix=suffix, frame=frame, light=light))


def import_lighting(path, *, source: str | None = None, with_light: bool = False):
    """Read a ``source`` tool's file back into world-frame radiance coefficients.

    Parameters
    ----------
    path : str or Path
    source : str or None, keyword-only
        One of :data:`IMPORT_SOURCES`; None (default): the tool the file names
        (:func:`detect_source`: its ``"tool"``, the glTF extension, cmgen's layout), an error
        listing the tools when it names none.
    with_light : bool, keyword-only
        Also return the file's main light (ARCore, ARKit), or None.

    Returns
    -------
    coeffs : (9, 3) float64
        Radiance coefficients L_lm in the world frame, of the whole lighting (an ARCore file's
        ambient plus its main light's projection I ⊗ Y(ω)).
    light : dict or None, only with ``with_light=True``
        ``{"direction": (3,) towards the light, "intensity": (3,)}``, world frame.
    """
    if source is not None:
        check_target(source, option="source", importing=True)
    path = check_readable(path, f"a {source} file" if source is not None else "a lighting file of another tool")
    data = path.read_bytes()
    if source is None:
        source = detect_source(path, data)
    return decode(path, data, source=source, with_light=with_light)
