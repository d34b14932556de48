"""What each tool stores: frame, per-coefficient scaling (signs included), channel layout.

Every tool stores "the same nine numbers" per channel, as value_k = s_k · L_k, where L_k are
invlight's radiance coefficients re-expressed in the tool's frame (:func:`invlight.change_frame`)
and s_k a per-coefficient factor built from the scalings of :mod:`invlight.convert`:

- ``radiance``: s_k = 1 (RH01's basis, no Condon–Shortley sign);
- ``radiance_cs``: s_k = (−1)^m for m odd: the Condon–Shortley basis of Babylon.js and ARCore,
  whose Y_1−1, Y_11, Y_2−1, Y_21 carry a minus sign;
- ``irradiance_cs``: s_k = (−1)^m Â_l, the irradiance coefficients E_lm in that basis;
- ``diffuse_cs``: s_k = (−1)^m Â_l / π, the coefficients of E/π (the outgoing radiance of a
  white Lambertian surface) in that basis: Babylon's "Lambertian radiance";
- ``polynomial``: s_k = Â_l N_k / π, where N_k is the constant of the paper's eq 3 in front of
  Y_k's polynomial: the coefficients of E(n)/π written as
  c_0 + c_1 y + c_2 z + c_3 x + c_4 xy + c_5 yz + c_6 (3z² − 1) + c_7 xz + c_8 (x² − y²),
  which Filament's, Unity's and ARCore's shaders evaluate directly.

The sources (file and line) of each tool's choice are in the comments of :data:`TARGETS`
(:mod:`invlight.vocabulary`) and in docs/conventions.md, "Export conventions".
"""

from __future__ import annotations

import jax
import numpy as np

from invlight.convert import to_convention
from invlight.errors import InvlightError, describe_shape
from invlight.frames import change_frame, frame_matrix
from invlight.sh import Y00, Y1, Y2_XY, Y20, Y22
# Target, TARGETS: each tool's convention, plain Python (the command line reads it at start-up).
# IMPORT_SOURCES: the tools whose files can be read back (every target but the shader languages).
from invlight.vocabulary import IMPORT_SOURCES, TARGETS, Target

__all__ = [
    "TARGETS",
    "SHADER_TARGETS",
    "IMPORT_SOURCES",
    "Target",
    "check_target",
    "tool_values",
    "from_tool_values",
    "flatten",
    "unflatten",
    "POLYNOMIAL_CONSTANTS",
    "CONDON_SHORTLEY",
    "LUMINANCE",
    "MAIN_LIGHT_KEYS",
    "strongest_light",
    "main_light_values",
    "from_main_light_values",
]

#: N_k of the paper's eq 3: Y_k(n) = N_k · (1, y, z, x, xy, yz, 3z² − 1, xz, x² − y²)_k
#: (invlight.sh's constants, docs/conventions.md).
POLYNOMIAL_CONSTANTS = np.array([Y00, Y1, Y1, Y1, Y2_XY, Y2_XY, Y20, Y2_XY, Y22])

#: (−1)^m for odd m, else 1, in invlight's order k = l(l + 1) + m: the sign between RH01's basis
#: and the Condon–Shortley basis (Babylon's SH3ylmBasisConstants, ARCore's sample factors).
CONDON_SHORTLEY = np.array([1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0, -1.0, 1.0])

SCALINGS = ("radiance", "radiance_cs", "irradiance_cs", "diffuse_cs", "polynomial")


SHADER_TARGETS = ("glsl", "hlsl", "wgsl")



def check_target(name: str, *, option: str = "target", importing: bool = False) -> Target:
    """The :class:`Target` called ``name``, or an error listing the names.

    Parameters
    ----------
    name : str
    option : str, keyword-only
        How the caller calls it in the message (``target``, ``--to``, ``--from``).
    importing : bool, keyword-only
        Also require that the tool's files can be read back.
    """
    choices = [t for t in TARGETS if TARGETS[t].importable or not importing]
    if name not in choices:
        extra = " (shader sources are export-only)" if importing and name in TARGETS else ""
        raise InvlightError(f"{option} must be one of {', '.join(choices)}; got {name!r}{extra}")
    return TARGETS[name]


def _scale(scaling: str) -> np.ndarray:
    ones = np.ones((9, 1))
    if scaling == "radiance":
        return ones[:, 0]
    if scaling == "radiance_cs":
        return CONDON_SHORTLEY.copy()
    if scaling == "irradiance_cs":
        return CONDON_SHORTLEY * np.asarray(to_convention(ones, convention="irradiance"))[:, 0]
    if scaling == "diffuse_cs":
        return CONDON_SHORTLEY * np.asarray(to_convention(ones, convention="diffuse"))[:, 0]
    if scaling == "polynomial":
        return POLYNOMIAL_CONSTANTS * np.asarray(to_convention(ones, convention="diffuse"))[:, 0]
    raise InvlightError(f"scaling must be one of {', '.join(SCALINGS)}; got {scaling!r}")


def _check_nine(coeffs, name: str) -> np.ndarray:
    array = np.asarray(coeffs, dtype=np.float64)
    if array.shape != (9, 3):
        raise InvlightError(f"{name} must have shape (9, 3) (order-2 RGB); got {describe_shape(array.shape)}")
    if not np.all(np.isfinite(array)):
        raise InvlightError(f"{name} contains NaN or Inf")
    return array


def _frame_change(coeffs: np.ndarray, source: str, target: str) -> np.ndarray:
    if source == target:
        return coeffs.copy()
    # float64 end to end: a round trip through a tool's frame must give the numbers back
    with jax.enable_x64(True):
        return np.asarray(change_frame(coeffs, source=source, target=target), np.float64)


def tool_values(coeffs, *, target: str, frame: str | None = None) -> np.ndarray:
    """World-frame radiance coefficients → the (9, 3) numbers a tool stores, s_k · L_k(frame).

    Parameters
    ----------
    coeffs : (9, 3) float
        invlight's radiance coefficients L_lm, world frame.
    target : str, keyword-only
        A name of :data:`TARGETS`.
    frame : str, keyword-only, optional
        The frame to express them in; default the tool's own (``TARGETS[target].frame``).

    Returns
    -------
    (9, 3) float64
        Rows in invlight's order k = l(l + 1) + m (which every tool here shares), columns R, G, B.
    """
    spec = check_target(target)
    coeffs = _check_nine(coeffs, "coeffs")
    moved = _frame_change(coeffs, "world", frame or spec.frame)
    return moved * _scale(spec.scaling)[:, None]


def from_tool_values(values, *, target: str, frame: str | None = None) -> np.ndarray:
    """The inverse of :func:`tool_values`: a tool's (9, 3) numbers → world-frame L_lm.

    Parameters
    ----------
    values : (9, 3) float
    target : str, keyword-only
    frame : str, keyword-only, optional

    Returns
    -------
    (9, 3) float64
    """
    spec = check_target(target)
    values = _check_nine(values, "values")
    radiance = values / _scale(spec.scaling)[:, None]
    return _frame_change(radiance, frame or spec.frame, "world")


def flatten(values, layout: str) -> list[float]:
    """(9, 3) → 27 floats in ``layout`` (``interleaved`` or ``planar``); ``rows`` gives 9 lists."""
    values = np.asarray(values, np.float64)
    if layout == "interleaved":
        return values.reshape(27).tolist()
    if layout == "planar":
        return values.T.reshape(27).tolist()
    return values.tolist()


def unflatten(numbers, layout: str, *, source: str) -> np.ndarray:
    """27 floats in ``layout`` → (9, 3); ``source`` names the file or argument in errors."""
    try:
        array = np.asarray(numbers, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvlightError(f"{source}: expected numbers; got {str(numbers)[:60]!r}") from None
    if layout == "rows":
        if array.shape != (9, 3):
            raise InvlightError(f"{source}: expected 9 rows of [r, g, b]; got shape {describe_shape(array.shape)}")
    else:
        if array.shape != (27,):
            raise InvlightError(
                f"{source}: expected 27 floats (9 coefficients × RGB); got {array.size} "
                f"(shape {describe_shape(array.shape)})"
            )
        array = array.reshape(9, 3) if layout == "interleaved" else array.reshape(3, 9).T
    if not np.all(np.isfinite(array)):
        index = int(np.flatnonzero(~np.isfinite(array.reshape(-1)))[0])
        raise InvlightError(f"{source}: value {index} is {array.reshape(-1)[index]} (NaN and Inf are refused)")
    return np.ascontiguousarray(array)


# --------------------------------------------------------------------------- the main light

#: Rec. 709 / sRGB relative luminance weights (ITU-R BT.709-6, item 3.2): how the strongest of
#: several lights is chosen, and ARKit's scalar ``primaryLightIntensity`` made from RGB.
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])

#: The main-light fields of the AR targets: (direction key, intensity key).
#: ARCore: ArLightEstimate_getEnvironmentalHdrMainLightDirection / ...MainLightIntensity (3 floats
#: each); ARKit: ARDirectionalLightEstimate.primaryLightDirection (simd_float3) and
#: primaryLightIntensity (one CGFloat).
MAIN_LIGHT_KEYS = {
    "arcore": ("mainLightDirection", "mainLightIntensity"),
    "arkit": ("primaryLightDirection", "primaryLightIntensity"),
}


def strongest_light(lights):
    """The light of largest luminance ``LUMINANCE · intensity`` (the first of equals), or None.

    Parameters
    ----------
    lights : list of dict
        ``{"direction": (3,), "intensity": (3,)}`` items (:func:`invlight.io.read_lights`).
    """
    if not lights:
        return None
    strengths = [float(LUMINANCE @ np.asarray(light["intensity"], np.float64)) for light in lights]
    return lights[int(np.argmax(strengths))]


def _basis_at(direction: np.ndarray) -> np.ndarray:
    # numpy float64, not invlight.sh_basis: an export must not pay for JAX dispatch, and the
    # round trip must be exact; the same eq-3 polynomial (N_k of POLYNOMIAL_CONSTANTS).
    x, y, z = direction
    return POLYNOMIAL_CONSTANTS * np.array([1.0, y, z, x, x * y, y * z, 3 * z * z - 1, x * z, x * x - y * y])


def _check_light(direction, intensity, source: str):
    direction = np.asarray(direction, np.float64)
    intensity = np.asarray(intensity, np.float64)
    if direction.shape != (3,) or not np.all(np.isfinite(direction)):
        raise InvlightError(f"{source}: the main light's direction must be 3 finite numbers; got {direction.tolist()}")
    norm = float(np.linalg.norm(direction))
    if abs(norm - 1.0) > 1e-5:
        raise InvlightError(
            f"{source}: the main light's direction must be a unit vector (towards the light); "
            f"got {direction.tolist()} of length {norm:.6g}"
        )
    if intensity.shape not in ((), (3,)) or not np.all(np.isfinite(intensity)):
        raise InvlightError(f"{source}: the main light's intensity must be finite; got {intensity.tolist()}")
    return direction, intensity


def main_light_values(coeffs, light, *, target: str, frame: str | None = None):
    """World-frame coefficients and main light → what ARCore / ARKit store.

    ARCore's ambient harmonics are the light *without* the main light: hello_ar's
    environmental_hdr.frag states "E(spherical harmonics) + E(main light) == E(cubemap)" and adds
    the two (``Pbr_CalculateMainLightRadiance`` + ``Pbr_CalculateEnvironmentalRadiance``), so the
    ambient written is ``coeffs − I ⊗ Y(ω)``. ARKit's harmonics "represent the influence of
    multiple light sources" and ``primaryLightDirection``/``primaryLightIntensity`` are a summary
    for renderers without environment lighting (ARDirectionalLightEstimate documentation), so its
    harmonics are ``coeffs`` unchanged and its scalar intensity is ``LUMINANCE · I``.

    Parameters
    ----------
    coeffs : (9, 3) float
        Radiance coefficients L_lm of the whole model, world frame.
    light : dict
        ``{"direction": (3,) unit vector towards the light, "intensity": (3,)}``, world frame.
    target : {"arcore", "arkit"}, keyword-only
    frame : str, keyword-only, optional
        Default the tool's own.

    Returns
    -------
    values : (9, 3) float64
        The harmonics the tool stores (:func:`tool_values` of the ambient or of ``coeffs``).
    direction : (3,) float64
        Towards the light, in ``frame``.
    intensity : (3,) float64 (ARCore) or float (ARKit)
    """
    spec = check_target(target)
    if target not in MAIN_LIGHT_KEYS:
        raise InvlightError(f"only {', '.join(MAIN_LIGHT_KEYS)} files carry a main light; got target {target!r}")
    coeffs = _check_nine(coeffs, "coeffs")
    direction, intensity = _check_light(light["direction"], light["intensity"], "light")
    if intensity.shape != (3,):
        raise InvlightError(f"light: intensity must be 3 numbers (r, g, b); got {intensity.tolist()}")
    moved = frame_matrix(frame or spec.frame).T @ direction  # d_frame = Fᵀ d_world
    if target == "arcore":
        ambient = coeffs - np.outer(_basis_at(direction), intensity)
        return tool_values(ambient, target=target, frame=frame), moved, intensity.copy()
    return tool_values(coeffs, target=target, frame=frame), moved, float(LUMINANCE @ intensity)


def from_main_light_values(values, direction, intensity, *, target: str, frame: str | None = None,
                           source: str = "values"):
    """The inverse of :func:`main_light_values`: world-frame coefficients and light.

    Parameters
    ----------
    values : (9, 3) float
    direction : (3,) float
        Towards the light, in ``frame``.
    intensity : (3,) float (ARCore) or float (ARKit: read back as grey, [s, s, s])
    target : {"arcore", "arkit"}, keyword-only
    frame : str, keyword-only, optional
    source : str, keyword-only
        The file or argument, for messages.

    Returns
    -------
    coeffs : (9, 3) float64
        World-frame radiance of the whole model (for ARCore: ambient + I ⊗ Y(ω)).
    light : dict
        ``{"direction": (3,), "intensity": (3,)}`` in the world frame.
    """
    spec = check_target(target, option="source", importing=True)
    direction, intensity = _check_light(direction, intensity, source)
    if target == "arcore" and intensity.shape != (3,):
        raise InvlightError(f"{source}: mainLightIntensity must be 3 numbers (r, g, b); got {intensity.tolist()}")
    if target == "arkit" and intensity.shape != ():
        raise InvlightError(f"{source}: primaryLightIntensity must be one number; got {intensity.tolist()}")
    world = frame_matrix(frame or spec.frame) @ direction
    intensity = np.broadcast_to(intensity, (3,)).astype(np.float64)
    coeffs = from_tool_values(values, target=target, frame=frame)
    if target == "arcore":
        coeffs = coeffs + np.outer(_basis_at(world), intensity)
    return coeffs, {"direction": world, "intensity": intensity}
