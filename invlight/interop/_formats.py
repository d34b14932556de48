"""Each tool's file: encoding (coefficients → bytes) and decoding (bytes → coefficients).

Files name their tool (``"tool"`` in the JSON ones, the extension in glTF, cmgen's comments in
``sh.txt``), so that a file of the wrong tool is refused with a message saying what it is.
"""

from __future__ import annotations

import json
import math
import re
import uuid
from pathlib import Path

import jax
import numpy as np

from invlight.convert import to_convention
from invlight.errors import InvlightError
from invlight.frames import FRAMES, frame_matrix
from invlight.interop._conventions import (
    IMPORT_SOURCES,
    MAIN_LIGHT_KEYS,
    TARGETS,
    check_target,
    flatten,
    from_main_light_values,
    from_tool_values,
    main_light_values,
    tool_values,
    unflatten,
)
from invlight.irradiance import quadratic_form_entries, stack_matrix
from invlight.sh import sh_basis

__all__ = ["encode", "decode", "detect_source", "irradiance_matrices", "rgbd_encode", "specular_faces", "SPECULAR_SIZE", "BABYLON_HARMONICS", "BABYLON_POLYNOMIAL",
           "UNITY_CONSTANTS", "GLTF_EXTENSION"]

GENERATOR = "invlight"
#: Babylon's SphericalHarmonics fields, in invlight's order (Maths/sphericalPolynomial.ts).
BABYLON_HARMONICS = ("l00", "l1_1", "l10", "l11", "l2_2", "l2_1", "l20", "l21", "l22")
#: Babylon's SphericalPolynomial fields (Maths/sphericalPolynomial.ts, FromArray order).
BABYLON_POLYNOMIAL = ("x", "y", "z", "xx", "yy", "zz", "yz", "zx", "xy")
#: The seven shader constants Unity sets for ShadeSH9 (UnityShaderVariables.cginc).
UNITY_CONSTANTS = ("unity_SHAr", "unity_SHAg", "unity_SHAb", "unity_SHBr", "unity_SHBg",
                   "unity_SHBb", "unity_SHC")
GLTF_EXTENSION = "EXT_lights_image_based"


def irradiance_matrices(coeffs, frame: str) -> np.ndarray:
    """(3, 4, 4) float64: the eq-12 matrices of world-frame ``coeffs`` expressed in ``frame``."""
    moved = tool_values(coeffs, target="glsl", frame=frame)  # radiance scaling, frame moved
    return stack_matrix(np, quadratic_form_entries(moved))


def _number(value: float) -> str:
    return format(float(value), ".9e")  # 9 digits: any float32 read back exactly


def _json(document) -> str:
    return json.dumps(document, indent=1, allow_nan=False) + "\n"


# ----------------------------------------------------------------------------------- encoders


def _threejs(coeffs, frame, suffix):
    numbers = flatten(tool_values(coeffs, target="threejs", frame=frame), "interleaved")
    if suffix == ".js":
        body = ", ".join(repr(v) for v in numbers)
        return (
            f"// invlight: three.js LightProbe (radiance SH, three's right-handed y-up world, {frame} frame)\n"
            "import { LightProbe, SphericalHarmonics3 } from 'three';\n\n"
            f"export const coefficients = [{body}];\n"
            "export const lightProbe = new LightProbe(new SphericalHarmonics3().fromArray(coefficients), 1);\n"
        )
    # Object3D.toJSON / LightProbe.toJSON (src/lights/LightProbe.js toJSON): ObjectLoader reads it
    probe_id = str(uuid.uuid5(uuid.NAMESPACE_URL, "invlight:" + ",".join(map(repr, numbers))))
    return _json({
        "metadata": {"version": 4.7, "type": "Object", "generator": "Object3D.toJSON"},
        "object": {
            "uuid": probe_id, "type": "LightProbe", "name": "invlight", "layers": 1,
            "matrix": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], "up": [0, 1, 0],
            "color": 16777215, "intensity": 1, "sh": numbers,
        },
        "userData_invlight": {"tool": "threejs", "frame": frame},
    })


def _babylon(coeffs, frame, suffix):
    harmonics = tool_values(coeffs, target="babylon", frame=frame)
    # Babylon's SphericalPolynomial of those harmonics, exactly as its FromHarmonics computes it
    # (Maths/sphericalPolynomial.ts updateFromHarmonics: RH01's eq 13 on the harmonics, / π),
    # without its rounded constants: the eq-12 form of the harmonics taken as radiance, / π.
    with jax.enable_x64(True):
        lambertian = np.asarray(to_convention(np.asarray(coeffs, np.float64), convention="diffuse"))
    m = np.moveaxis(irradiance_matrices(lambertian, frame) / math.pi, 0, -1)  # (4, 4, 3)
    # p_x x + … + p_xy xy with the constant M33 in the squares (x² + y² + z² = 1), as
    # updateFromHarmonics puts l00 into xx, yy and zz.
    polynomial = {
        "x": 2 * m[0, 3], "y": 2 * m[1, 3], "z": 2 * m[2, 3],
        "xx": m[0, 0] + m[3, 3], "yy": m[1, 1] + m[3, 3], "zz": m[2, 2] + m[3, 3],
        "yz": 2 * m[1, 2], "zx": 2 * m[0, 2], "xy": 2 * m[0, 1],
    }
    return _json({
        "tool": "babylon", "frame": frame,
        "sphericalHarmonics": {name: row.tolist() for name, row in zip(BABYLON_HARMONICS, harmonics)},
        "sphericalPolynomial": {name: polynomial[name].tolist() for name in BABYLON_POLYNOMIAL},
    })


#: Size of the one specular cube level written into glTF files (the extension's "say, 16x16").
SPECULAR_SIZE = 16


def _cube_directions(size: int) -> np.ndarray:
    """(6, size, size, 3) unit directions of the faces +X, −X, +Y, −Y, +Z, −Z, row 0 first.

    The OpenGL cube-map convention the extension's figure shows (OpenGL 4.6 §8.13, Table 8.19:
    major axis and (s_c, t_c) per face), then each face flipped about its vertical axis, as
    EXT_lights_image_based asks ("flipped about its vertical axis to correspond with the way
    glTF references texture space"). Hand-written: no library here maps glTF cube texels.
    """
    coords = 2.0 * (np.arange(size) + 0.5) / size - 1.0
    t, s = np.meshgrid(coords, coords[::-1], indexing="ij")  # s mirrored: the vertical-axis flip
    one = np.ones_like(s)
    faces = [
        (one, -t, -s), (-one, -t, s),  # +X, −X
        (s, one, t), (s, -one, -t),  # +Y, −Y
        (s, -t, one), (-s, -t, -one),  # +Z, −Z
    ]
    directions = np.stack([np.stack(face, axis=-1) for face in faces])
    return directions / np.linalg.norm(directions, axis=-1, keepdims=True)


def rgbd_encode(radiance: np.ndarray) -> np.ndarray:
    """(..., 3) linear values → (..., 4) uint8 RGBD, Babylon's toRGBD (helperFunctions.fx).

    D = floor(max(255 / max(r, g, b), 1)) / 255 (clamped to 1), rgb = (value · D)^(1/2.2);
    decoding is rgb^2.2 / D.
    """
    peak = np.maximum(radiance.max(axis=-1, keepdims=True), 1e-8)
    d = np.clip(np.floor(np.maximum(255.0 / peak, 1.0)) / 255.0, 0.0, 1.0)
    rgb = np.clip((radiance * d) ** (1.0 / 2.2), 0.0, 1.0)
    return np.round(np.concatenate([rgb, d], axis=-1) * 255.0).astype(np.uint8)


def specular_faces(coeffs, frame: str, size: int = SPECULAR_SIZE) -> np.ndarray:
    """(6, size, size, 3) radiance Σ L_k Y_k(d) (≥ 0) of world-frame ``coeffs`` on ``frame``'s cube."""
    world = _cube_directions(size) @ frame_matrix(frame).T  # d_world = F d_frame
    with jax.enable_x64(True):
        radiance = np.asarray(sh_basis(world), np.float64) @ np.asarray(coeffs, np.float64)
    return np.maximum(radiance, 0.0)


def _png(rgba: np.ndarray) -> bytes:
    import io

    from PIL import Image

    buffer = io.BytesIO()
    Image.fromarray(rgba, "RGBA").save(buffer, format="PNG")
    return buffer.getvalue()


def _gltf_document(coeffs, frame, binary: bool):
    import base64

    import pygltflib

    values = tool_values(coeffs, target="gltf", frame=frame)
    # The extension requires a specular cube map (PNG RGBD); all invlight knows of the light is
    # its 9 terms, so the cube holds their radiance, one 16 × 16 level (roughness 0 … 1 alike).
    images = [_png(rgbd_encode(face)) for face in specular_faces(coeffs, frame)]
    blob, views = b"", []
    for image in images:
        views.append(pygltflib.BufferView(buffer=0, byteOffset=len(blob), byteLength=len(image)))
        blob += image + b"\0" * (-len(image) % 4)
    buffer = pygltflib.Buffer(byteLength=len(blob))
    if not binary:
        buffer.uri = "data:application/octet-stream;base64," + base64.b64encode(blob).decode("ascii")
    light = {"name": "invlight", "intensity": 1.0, "rotation": [0.0, 0.0, 0.0, 1.0],
             "irradianceCoefficients": values.tolist(),
             "specularImageSize": SPECULAR_SIZE, "specularImages": [list(range(6))]}
    document = pygltflib.GLTF2(
        asset=pygltflib.Asset(version="2.0", generator=GENERATOR),
        scene=0,
        scenes=[pygltflib.Scene(nodes=[], extensions={GLTF_EXTENSION: {"light": 0}})],
        extensionsUsed=[GLTF_EXTENSION],
        extensions={GLTF_EXTENSION: {"lights": [light]}},
        buffers=[buffer], bufferViews=views,
        images=[pygltflib.Image(mimeType="image/png", bufferView=i) for i in range(6)],
    )
    if binary:
        document.set_binary_blob(blob)
    return document


def _gltf(coeffs, frame, suffix):
    document = _gltf_document(coeffs, frame, binary=suffix == ".glb")
    if suffix == ".glb":
        return b"".join(document.save_to_bytes())  # header, JSON chunk, BIN chunk (pygltflib pads)
    return document.gltf_to_json() + "\n"


def _filament(coeffs, frame, suffix):
    values = tool_values(coeffs, target="filament", frame=frame)
    names = ("L00", "L1-1", "L10", "L11", "L2-2", "L2-1", "L20", "L21", "L22")
    # cmgen's outputSh: "(" r ", " g ", " b "); // L" l m ", irradiance, pre-scaled base"
    return "".join(
        f"({r:18.15f}, {g:18.15f}, {b:18.15f}); // {name}, irradiance, pre-scaled base\n"
        for name, (r, g, b) in zip(names, values)
    )


def _unity_constants(sh):  # sh: (3, 9) = SphericalHarmonicsL2 sh[rgb, k]
    constants = {}
    for c, channel in enumerate("rgb"):
        constants[f"unity_SHA{channel}"] = [sh[c, 3], sh[c, 1], sh[c, 2], sh[c, 0] - sh[c, 6]]
        constants[f"unity_SHB{channel}"] = [sh[c, 4], sh[c, 5], 3.0 * sh[c, 6], sh[c, 7]]
    constants["unity_SHC"] = [sh[0, 8], sh[1, 8], sh[2, 8], 1.0]
    return {name: [float(v) for v in constants[name]] for name in UNITY_CONSTANTS}


def _unity(coeffs, frame, suffix):
    sh = tool_values(coeffs, target="unity", frame=frame).T  # (3, 9): sh[rgb, coefficient]
    return _json({
        "tool": "unity", "frame": frame,
        "SphericalHarmonicsL2": sh.tolist(),
        "shader_constants": _unity_constants(sh),
    })


def _ar(name, key):
    def encode(coeffs, frame, suffix, light=None):
        spec = TARGETS[name]
        if light is None:
            return _json({
                "tool": name, "frame": frame, "layout": spec.layout,
                key: flatten(tool_values(coeffs, target=name, frame=frame), spec.layout),
            })
        values, direction, intensity = main_light_values(coeffs, light, target=name, frame=frame)
        direction_key, intensity_key = MAIN_LIGHT_KEYS[name]
        return _json({
            "tool": name, "frame": frame, "layout": spec.layout,
            key: flatten(values, spec.layout),
            direction_key: direction.tolist(),
            intensity_key: intensity.tolist() if isinstance(intensity, np.ndarray) else intensity,
        })
    return encode


def _shader(language):
    def encode(coeffs, frame, suffix):
        matrices = irradiance_matrices(coeffs, frame)
        header = (
            f"// invlight: irradiance E(n) = [n, 1]^T M [n, 1] (Ramamoorthi & Hanrahan 2001, eq 12),\n"
            f"// n a unit normal in the '{frame}' frame (docs/conventions.md); E/pi times the albedo\n"
            "// is the outgoing radiance of a Lambertian surface.\n"
        )
        blocks = []
        for channel, matrix in zip("RGB", matrices):
            numbers = ", ".join(_number(v) for v in matrix.reshape(-1))  # symmetric: any order
            if language == "glsl":
                blocks.append(f"const mat4 INVLIGHT_M_{channel} = mat4({numbers});")
            elif language == "hlsl":
                blocks.append(f"static const float4x4 INVLIGHT_M_{channel} = {{{numbers}}};")
            else:
                blocks.append(f"const INVLIGHT_M_{channel} = mat4x4<f32>({numbers});")
        if language == "glsl":
            body = (
                "vec3 invlightIrradiance(vec3 n) {\n    vec4 v = vec4(n, 1.0);\n"
                "    return vec3(dot(v, INVLIGHT_M_R * v), dot(v, INVLIGHT_M_G * v), dot(v, INVLIGHT_M_B * v));\n}\n\n"
                "vec3 invlightDiffuse(vec3 n) {\n    return invlightIrradiance(n) * 0.318309886;  // E / pi\n}\n"
            )
        elif language == "hlsl":
            body = (
                "float3 invlightIrradiance(float3 n) {\n    float4 v = float4(n, 1.0);\n"
                "    return float3(dot(v, mul(INVLIGHT_M_R, v)), dot(v, mul(INVLIGHT_M_G, v)), dot(v, mul(INVLIGHT_M_B, v)));\n}\n\n"
                "float3 invlightDiffuse(float3 n) {\n    return invlightIrradiance(n) * 0.318309886;  // E / pi\n}\n"
            )
        else:
            body = (
                "fn invlight_irradiance(n: vec3<f32>) -> vec3<f32> {\n    let v = vec4<f32>(n, 1.0);\n"
                "    return vec3<f32>(dot(v, INVLIGHT_M_R * v), dot(v, INVLIGHT_M_G * v), dot(v, INVLIGHT_M_B * v));\n}\n\n"
                "fn invlight_diffuse(n: vec3<f32>) -> vec3<f32> {\n    return invlight_irradiance(n) * 0.318309886;  // E / pi\n}\n"
            )
        return header + "\n".join(blocks) + "\n\n" + body
    return encode


_ENCODERS = {
    "threejs": _threejs, "babylon": _babylon, "gltf": _gltf, "filament": _filament,
    "unity": _unity, "arcore": _ar("arcore", "ambientSphericalHarmonics"),
    "arkit": _ar("arkit", "sphericalHarmonicsCoefficients"),
    "glsl": _shader("glsl"), "hlsl": _shader("hlsl"), "wgsl": _shader("wgsl"),
}


def encode(coeffs, *, target: str, suffix: str | None = None, frame: str | None = None, light=None):
    """The file contents (str or bytes) of world-frame ``coeffs`` for ``target``.

    Parameters
    ----------
    coeffs : (9, 3) float
        Radiance coefficients L_lm, world frame.
    target : str, keyword-only
    suffix : str, keyword-only, optional
        Which of the target's file kinds (``.gltf`` or ``.glb``, ``.json`` or ``.js``); default
        its first.
    frame : str, keyword-only, optional
        Override the tool's frame (a named frame of :data:`invlight.frames.FRAMES`).
    light : dict, keyword-only, optional
        The main light ``{"direction": (3,) towards the light, "intensity": (3,)}`` in the world
        frame, for the targets of :data:`MAIN_LIGHT_KEYS` (ARCore, ARKit); ``coeffs`` are then
        the whole model's projection (light included).
    """
    spec = check_target(target)
    if light is not None and target not in MAIN_LIGHT_KEYS:
        raise InvlightError(f"only {', '.join(MAIN_LIGHT_KEYS)} files carry a main light; got target {target!r}")
    suffix = (suffix or spec.suffixes[0]).lower()
    if suffix not in spec.suffixes:
        raise InvlightError(
            f"a {target} file ends in {' or '.join(spec.suffixes)}; got {suffix!r}"
        )
    frame = frame or spec.frame
    if frame != spec.frame and spec.importable and (target, suffix) in _FIXED_FRAME:
        raise InvlightError(
            f"a {target} {suffix} file has no place to record a frame: it is always in the "
            f"{spec.frame!r} frame; got frame {frame!r}"
        )
    if light is not None:
        return _ENCODERS[target](coeffs, frame, suffix, light)
    return _ENCODERS[target](coeffs, frame, suffix)


#: Files whose format has no field for invlight's frame name (the JSON ones record it).
_FIXED_FRAME = {("threejs", ".js"), ("gltf", ".gltf"), ("gltf", ".glb"), ("filament", ".txt")}


# ----------------------------------------------------------------------------------- decoders

_NUMBER = r"[-+]?(?:\d+\.?\d*(?:[eE][-+]?\d+)?|\.\d+(?:[eE][-+]?\d+)?|nan|inf|-nan|-inf)"
_SH_LINE = re.compile(
    rf"^\(\s*({_NUMBER})\s*,\s*({_NUMBER})\s*,\s*({_NUMBER})\s*\)\s*;\s*//\s*L(\d)(-?\d)(.*)$",
    re.IGNORECASE,
)


def _load_json(path: Path, data: bytes, expected: str):
    if data[:4] == b"glTF":
        raise InvlightError(f"{path}: a binary glTF (.glb) file; expected {expected}")
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise InvlightError(f"{path}: not a JSON file ({error}); expected {expected}") from None


def _tool_of(document) -> str | None:
    if isinstance(document, dict):
        if isinstance(document.get("tool"), str):
            return document["tool"]
        if document.get("format") == "invlight-sh":
            return "invlight"
        if isinstance(document.get("object"), dict) and "metadata" in document:
            return "threejs"
        if "asset" in document:
            return "gltf"
    return None


def _wrong_tool(path, found, source):
    what = f"a file of {found}" if found else "not a file of a known tool"
    return InvlightError(f"{path}: {what}; expected {TARGETS[source].description}")


def _decode_threejs(path, data, document=None):
    expected = TARGETS["threejs"].description
    if path.suffix.lower() == ".js":
        text = data.decode("utf-8", errors="replace")
        match = re.search(r"coefficients\s*=\s*\[([^\]]*)\]", text) or re.search(
            r"fromArray\(\s*\[([^\]]*)\]", text)
        if not match:
            raise InvlightError(f"{path}: no 'coefficients = [...]' or 'fromArray([...])' array; expected {expected}")
        try:
            numbers = [float(v) for v in match.group(1).replace("\n", " ").split(",") if v.strip()]
        except ValueError:
            raise InvlightError(f"{path}: the coefficient array holds something other than numbers") from None
        return unflatten(numbers, "interleaved", source=str(path)), "gltf"
    document = _load_json(path, data, expected)
    tool = _tool_of(document)
    if tool != "threejs":
        raise _wrong_tool(path, tool, "threejs")
    obj = document["object"]
    if obj.get("type") != "LightProbe" or "sh" not in obj:
        raise InvlightError(f"{path}: a three.js {obj.get('type')!r} object without 'sh'; expected a LightProbe")
    frame = document.get("userData_invlight", {}).get("frame", "gltf")
    values = unflatten(obj["sh"], "interleaved", source=str(path))
    intensity = obj.get("intensity", 1)
    if not (isinstance(intensity, (int, float)) and math.isfinite(intensity)):
        raise InvlightError(f"{path}: LightProbe intensity must be a finite number; got {intensity!r}")
    return values * float(intensity), frame


def _decode_babylon(path, data):
    document = _load_json(path, data, TARGETS["babylon"].description)
    tool = _tool_of(document)
    if tool != "babylon" or not isinstance(document.get("sphericalHarmonics"), dict):
        raise _wrong_tool(path, tool, "babylon")
    harmonics = document["sphericalHarmonics"]
    missing = [name for name in BABYLON_HARMONICS if name not in harmonics]
    if missing:
        raise InvlightError(f"{path}: sphericalHarmonics lacks {', '.join(missing)}; expected l00 … l22")
    rows = [harmonics[name] for name in BABYLON_HARMONICS]
    return unflatten(rows, "rows", source=f"{path}: sphericalHarmonics"), document.get("frame", "unity")


def _decode_gltf(path, data):
    import pygltflib

    expected = TARGETS["gltf"].description
    try:
        if data[:4] == b"glTF":
            document = pygltflib.GLTF2.load_from_bytes(data)
        else:
            document = pygltflib.GLTF2.gltf_from_json(data.decode("utf-8"))
    except Exception as error:  # pygltflib raises many kinds for a broken file
        raise InvlightError(f"{path}: not a readable glTF file ({type(error).__name__}: {error}); expected {expected}") from None
    extension = (document.extensions or {}).get(GLTF_EXTENSION)
    if not isinstance(extension, dict) or not extension.get("lights"):
        raise InvlightError(
            f"{path}: a glTF file without the {GLTF_EXTENSION} extension (no image-based light); "
            f"expected {expected}"
        )
    light_index = 0
    scenes = document.scenes or []
    scene_index = document.scene or 0
    if scene_index < len(scenes):
        light_index = ((scenes[scene_index].extensions or {}).get(GLTF_EXTENSION) or {}).get("light", 0)
    lights = extension["lights"]
    if not isinstance(light_index, int) or not 0 <= light_index < len(lights):
        raise InvlightError(f"{path}: the scene's light {light_index!r} is not in the {len(lights)} lights")
    light = lights[light_index]
    if "irradianceCoefficients" not in light:
        raise InvlightError(f"{path}: {GLTF_EXTENSION} light {light_index} has no irradianceCoefficients")
    values = unflatten(light["irradianceCoefficients"], "rows", source=f"{path}: irradianceCoefficients")
    intensity = light.get("intensity", 1.0)
    if not (isinstance(intensity, (int, float)) and math.isfinite(intensity)):
        raise InvlightError(f"{path}: light intensity must be a finite number; got {intensity!r}")
    rotation = light.get("rotation", [0.0, 0.0, 0.0, 1.0])
    if not np.allclose(rotation, [0.0, 0.0, 0.0, 1.0]):
        raise InvlightError(f"{path}: light rotation {rotation} is not supported (only the identity)")
    return values * float(intensity), "gltf"


def _decode_filament(path, data):
    expected = "Filament cmgen --sh-shader output (9 lines '(r, g, b); // Llm, irradiance, pre-scaled base')"
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise InvlightError(f"{path}: not a text file; expected {expected}") from None
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    rows, names = [], []
    for number, line in enumerate(lines, 1):
        match = _SH_LINE.match(line)
        if not match:
            raise InvlightError(f"{path}: line {number} {line[:50]!r} is not a cmgen SH line; expected {expected}")
        if "pre-scaled" not in match.group(6):
            raise InvlightError(
                f"{path}: line {number} is not pre-scaled for the shader (cmgen without --sh-shader); "
                f"expected {expected}"
            )
        rows.append([float(match.group(i)) for i in (1, 2, 3)])
        names.append((int(match.group(4)), int(match.group(5))))
    order = [(l, m) for l in range(3) for m in range(-l, l + 1)]
    if len(rows) != 9:
        raise InvlightError(f"{path}: {len(rows)} coefficient lines; expected 9 (3 bands) of {expected}")
    if names != order:
        raise InvlightError(f"{path}: coefficients in the order {names}; expected {order}")
    return unflatten(rows, "rows", source=str(path)), "gltf"


def _decode_unity(path, data):
    document = _load_json(path, data, TARGETS["unity"].description)
    tool = _tool_of(document)
    if tool != "unity":
        raise _wrong_tool(path, tool, "unity")
    frame = document.get("frame", "unity")
    if "SphericalHarmonicsL2" in document:
        return _unity_matrix(path, document["SphericalHarmonicsL2"]), frame
    constants = document.get("shader_constants")
    if not isinstance(constants, dict):
        raise InvlightError(f"{path}: neither SphericalHarmonicsL2 nor shader_constants; expected {TARGETS['unity'].description}")
    missing = [name for name in UNITY_CONSTANTS if name not in constants]
    if missing:
        raise InvlightError(f"{path}: shader_constants lacks {', '.join(missing)}")
    vectors = {name: unflatten_vector(path, name, constants[name]) for name in UNITY_CONSTANTS}
    sh = np.zeros((3, 9))
    for c, channel in enumerate("rgb"):
        a, b = vectors[f"unity_SHA{channel}"], vectors[f"unity_SHB{channel}"]
        sh[c, 3], sh[c, 1], sh[c, 2] = a[0], a[1], a[2]
        sh[c, 4], sh[c, 5], sh[c, 6], sh[c, 7] = b[0], b[1], b[2] / 3.0, b[3]
        sh[c, 0] = a[3] + sh[c, 6]
        sh[c, 8] = vectors["unity_SHC"][c]
    return sh.T.copy(), frame


def unflatten_vector(path, name, value):
    """A float4 shader constant as a (4,) array, or an error naming the file and constant."""
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvlightError(f"{path}: {name} must be 4 numbers; got {value!r}") from None
    if array.shape != (4,) or not np.all(np.isfinite(array)):
        raise InvlightError(f"{path}: {name} must be 4 finite numbers; got {value!r}")
    return array


def _unity_matrix(path, value):
    try:
        array = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvlightError(f"{path}: SphericalHarmonicsL2 must be numbers") from None
    if array.shape != (3, 9):
        raise InvlightError(
            f"{path}: SphericalHarmonicsL2 must be 3 rows (R, G, B) of 9 coefficients; got shape {array.shape}"
        )
    return unflatten(array.T, "rows", source=f"{path}: SphericalHarmonicsL2")


def _decode_ar(name, key):
    def decode(path, data):
        spec = TARGETS[name]
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError:
            raise InvlightError(f"{path}: not a text or JSON file; expected {spec.description}") from None
        stripped = text.strip()
        frame, light = spec.frame, None
        if stripped.startswith("{"):
            document = _load_json(path, data, spec.description)
            tool = _tool_of(document)
            if tool != name or key not in document:
                raise _wrong_tool(path, tool, name)
            numbers, frame = document[key], document.get("frame", spec.frame)
            if document.get("layout", spec.layout) != spec.layout:
                raise InvlightError(f"{path}: layout {document.get('layout')!r}; {name} stores {spec.layout}")
            light = _main_light_fields(path, document, name)
        elif stripped.startswith("["):
            numbers = _load_json(path, data, spec.description)
        else:  # a plain dump of the float[27]: whitespace or commas
            try:
                numbers = [float(v) for v in re.split(r"[\s,;]+", stripped) if v]
            except ValueError:
                raise InvlightError(f"{path}: not a list of numbers; expected {spec.description}") from None
        return unflatten(numbers, spec.layout, source=str(path)), frame, light
    return decode


def _main_light_fields(path, document, name):
    """(direction, intensity) as stored, or None when the file has neither field."""
    direction_key, intensity_key = MAIN_LIGHT_KEYS[name]
    present = [key for key in (direction_key, intensity_key) if key in document]
    if not present:
        return None
    if len(present) == 1:
        missing = intensity_key if present[0] == direction_key else direction_key
        raise InvlightError(f"{path}: {present[0]} without {missing}; a main light needs both")
    values = []
    for key in (direction_key, intensity_key):
        try:
            values.append(np.asarray(document[key], dtype=np.float64))
        except (TypeError, ValueError):
            raise InvlightError(f"{path}: {key} must be numbers; got {str(document[key])[:60]!r}") from None
    return tuple(values)


_DECODERS = {
    "threejs": _decode_threejs, "babylon": _decode_babylon, "gltf": _decode_gltf,
    "filament": _decode_filament, "unity": _decode_unity,
    "arcore": _decode_ar("arcore", "ambientSphericalHarmonics"),
    "arkit": _decode_ar("arkit", "sphericalHarmonicsCoefficients"),
}


def detect_source(path, data: bytes) -> str:
    """The tool that wrote a file, where the file says it; an error listing the tools otherwise.

    A binary glTF (``glTF`` magic) or a JSON glTF (``"asset"``) with the
    :data:`GLTF_EXTENSION` extension is ``gltf``; a JSON file naming its ``"tool"`` (as invlight's
    exports do: Babylon.js, Unity, ARCore, ARKit) is that tool; a three.js ``Object3D.toJSON``
    document (``"metadata"`` and ``"object"``) or a ``.js`` module with a ``coefficients`` array
    is ``threejs``; nine cmgen lines ``(r, g, b); // Llm`` are ``filament``. A bare list of 27
    numbers (ARCore or ARKit, the same layout of different conventions) says no tool.

    Parameters
    ----------
    path : Path
        The file's name, for messages.
    data : bytes

    Returns
    -------
    str
        One of :data:`invlight.vocabulary.IMPORT_SOURCES`.

    Raises
    ------
    InvlightError
        The file does not say its tool (or names one that cannot be read): the message lists the
        ``--from`` values.
    """
    def unknown(what: str) -> InvlightError:
        return InvlightError(f"{path}: {what}; give the tool that wrote it (invlight import --from, "
                             f"source= in Python): "
                             f"one of {', '.join(IMPORT_SOURCES)}")

    if data[:4] == b"glTF":
        return "gltf"
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise unknown("not a text, JSON or glTF file, so it does not say which tool wrote it") from None
    stripped = text.strip()
    if stripped.startswith("{"):
        try:
            document = json.loads(stripped)
        except json.JSONDecodeError:
            raise unknown("not valid JSON, so it does not say which tool wrote it") from None
        tool = _tool_of(document)
        if tool == "invlight":
            raise InvlightError(f"{path}: already an invlight coefficient file (read it with invlight.read_coefficients, "
                                "or use it as it is)")
        if tool in IMPORT_SOURCES:
            return tool
        if tool is not None:
            raise unknown(f"names the tool {tool!r}, which invlight does not import")
        raise unknown("a JSON file that does not name its tool (no \"tool\" field, no glTF \"asset\")")
    lines = [line.strip() for line in stripped.splitlines() if line.strip()]
    if lines and all(_SH_LINE.match(line) for line in lines):
        return "filament"
    if re.search(r"coefficients\s*=\s*\[", text) or re.search(r"fromArray\(\s*\[", text):
        return "threejs"
    raise unknown("a file that does not say which tool wrote it (a bare list of numbers is ARCore's or ARKit's)")


def decode(path, data: bytes, *, source: str, with_light: bool = False):
    """World-frame radiance coefficients (9, 3) from the bytes of a ``source`` tool's file.

    Parameters
    ----------
    path : Path
        The file's name, for messages.
    data : bytes
    source : str, keyword-only
        A tool of :data:`TARGETS` whose files can be read (not the shader languages).
    with_light : bool, keyword-only
        Also return the file's main light (ARCore, ARKit; else None).

    Returns
    -------
    coeffs : (9, 3) float64
        World-frame radiance of the whole lighting (for ARCore: ambient + main light).
    light : dict or None, only with ``with_light=True``
        ``{"direction": (3,), "intensity": (3,)}`` in the world frame.
    """
    check_target(source, option="source", importing=True)
    if data[:4] == b"glTF" and source != "gltf":
        raise InvlightError(f"{path}: a binary glTF (.glb) file; expected {TARGETS[source].description}")
    values, frame, *rest = _DECODERS[source](Path(path), data)
    if frame not in FRAMES:
        raise InvlightError(f"{path}: unknown frame {frame!r}; expected one of {', '.join(FRAMES)}")
    stored = rest[0] if rest else None
    if stored is None:
        coeffs, light = from_tool_values(values, target=source, frame=frame), None
    else:
        coeffs, light = from_main_light_values(values, *stored, target=source, frame=frame, source=str(path))
    return (coeffs, light) if with_light else coeffs
