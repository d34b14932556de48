"""The library's option vocabularies: plain Python (no numpy, no JAX), at the bottom of the layers.

The command line builds its choices, help texts and defaults from these names when it starts,
so that ``invlight --help`` and ``invlight COMMAND --help`` import neither JAX nor the file
codecs; each library module re-exports its own (``invlight.envmap.FORMATS`` is
:data:`ENVMAP_FORMATS`, ``invlight.frames.FRAMES`` holds a matrix for each of
:data:`FRAME_NAMES`, ...) and checks values against them. The fit's vocabulary is
``invlight.fit``'s own (``invlight.fit._vocabulary``, re-exported by ``invlight.fit``).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = [
    "ENVMAP_FORMATS",
    "FRAME_NAMES",
    "COLORSPACES",
    "IMAGE_WRITE_SUFFIXES",
    "IMAGE_READ_SUFFIXES",
    "NORMAL_MAP_DECODING",
    "MESH_OUTPUT_SUFFIXES",
    "PROJECTIONS",
    "PRIMITIVES",
    "RECIPES",
    "RENDERERS",
    "Target",
    "TARGETS",
    "IMPORT_SOURCES",
    "BATCH_FIT_COLUMNS",
    "BATCH_CAPTURE_COLUMNS",
    "CONNECT_TIMEOUT",
]

# --- environment maps and frames (invlight.envmap, invlight.frames) ---

#: Environment-map format name → one-line description (the values accepted by every
#: ``format=`` argument; ``invlight.envmap.FORMATS``).
ENVMAP_FORMATS: dict[str, str] = {
    "latlong": "equirectangular, 2:1, row 0 the zenith, centre column +x",
    "exr-latlong": "OpenEXR's lat-long (envmap=latlong): rows and columns on pole/seam grid",
    "angular": "Debevec's angular light probe, square, centre +x",
    "mirrorball": "orthographic photo of a mirrored sphere, square, camera along +x",
    "cube": "OpenEXR's cube map (envmap=cube): faces +X −X +Y −Y +Z −Z stacked, 1:6",
    "vcross": "vertical cross (HDR Shop), 3:4",
    "hcross": "horizontal cross, 4:3",
}

#: The named frames, world first: the keys of ``invlight.frames.FRAMES`` (which holds each
#: frame's 3 × 3 matrix), in this order.
FRAME_NAMES = ("world", "rh01", "openexr", "gltf", "unity")

# --- files (invlight.io) ---

#: How the image readers decode 8/16-bit codes (``colorspace=``).
COLORSPACES = ("auto", "srgb", "linear")
#: The suffixes ``invlight.io.write_image`` writes.
IMAGE_WRITE_SUFFIXES = (".exr", ".pfm", ".hdr", ".png")
#: The suffixes ``invlight.io.read_image`` reads (the keys of ``invlight.io.IMAGE_SUFFIXES``).
IMAGE_READ_SUFFIXES = (".exr", ".hdr", ".pic", ".rgbe", ".pfm", ".png", ".jpg", ".jpeg", ".tif", ".tiff")
#: How a normal-map image becomes a normal map invlight reads (the end of the messages that find
#: one: a picture given as NORMALS, a .npy of integer codes).
NORMAL_MAP_DECODING = (
    "decode it with n = 2 c - 1 (8-bit codes: c = code / 255, 16-bit: code / 65535), set the background to "
    "(0, 0, 0), and save the unit vectors as float32 .npy (numpy.save) or .exr (invlight.io.write_exr) "
    "(docs/conventions.md, normal maps)")
#: The suffixes ``invlight.io.write_mesh`` writes (meshes with 8-bit RGBA vertex colours).
MESH_OUTPUT_SUFFIXES = (".ply", ".glb")

# --- geometry and synthetic datasets (invlight.geometry, invlight.synth) ---

#: Camera projections of ``invlight.geometry.Camera``.
PROJECTIONS = ("orthographic", "perspective")
#: Names accepted by ``invlight.geometry.primitive``.
PRIMITIVES = ("icosphere", "uv_sphere", "box", "capsule", "cylinder", "cone", "torus", "blob")
#: The dataset recipes of ``invlight.synth.generate``. Append new recipes at the end: a
#: recipe's index seeds its random stream.
RECIPES = ("sphere", "multiview", "hard", "sample", "noisy")
#: The renderers of ``invlight.synth.generate``: name → what a pixel is.
RENDERERS = {
    "brute-force": "irradiance by the integral of eq 1 over the full map; pixel = albedo E / pi",
    "nine-term": "irradiance of the truth coefficients by the 9-term model (eq 7); pixel = albedo E / pi",
}

# --- other tools' lighting files (invlight.interop) ---

# What each tool stores (Target); the sources (file and line) of each choice are in the comments
# of TARGETS and in docs/conventions.md, "Export conventions".

@dataclass(frozen=True)
class Target:
    """One tool's convention.

    Attributes
    ----------
    name : str
    frame : str
        One of :data:`FRAME_NAMES`.
    scaling : str
        One of ``invlight.interop``'s scalings: ``radiance``, ``radiance_cs``, ``irradiance_cs``,
        ``diffuse_cs``, ``polynomial`` (``invlight.interop._conventions``' docstring).
    layout : str
        How 27 floats are laid out: ``interleaved`` (r, g, b of coefficient 0, then of 1, ...),
        ``planar`` (9 red, 9 green, 9 blue) or ``rows`` (9 rows of [r, g, b]).
    suffixes : tuple of str
        File suffixes ``export`` writes (the first is the default).
    importable : bool
    description : str
    """

    name: str
    frame: str
    scaling: str
    layout: str
    suffixes: tuple
    importable: bool
    description: str


TARGETS: dict[str, Target] = {
    # three.js: SphericalHarmonics3 holds radiance in the basis 0.282095, 0.488603 y, z, x, ...
    # (src/math/SphericalHarmonics3.js:84-109 getAt) and getIrradianceAt applies Â_l itself
    # (:119-144); toArray/fromArray are coefficient-major, RGB interleaved (:274-300); three's
    # world is right-handed y-up; the shader returns that irradiance and multiplies it by
    # BRDF_Lambert = diffuseColor/π (ShaderChunk/lights_pars_begin.glsl.js getLightProbeIrradiance,
    # bsdfs.glsl.js BRDF_Lambert).
    "threejs": Target("threejs", "gltf", "radiance", "interleaved", (".json", ".js"), True,
                      "three.js LightProbe (toJSON object) or a JS module"),
    # Babylon.js: SphericalHarmonics l00 … l22 in the Condon–Shortley basis
    # (Maths/sphericalPolynomial.ts SH3ylmBasisConstants, lines 40-50 of the built .pure.js),
    # holding "Lambertian radiance" E/π: its cube-map tool applies convertIncidentRadianceTo-
    # Irradiance and convertIrradianceToLambertianRadiance before FromHarmonics
    # (Misc/HighDynamicRange/cubemapToSphericalPolynomial.js lines 263-266), and PBR's default
    # shader branch (SPHERICAL_HARMONICS, pbrBRDFConfiguration DEFAULT_USE_SPHERICAL_HARMONICS)
    # evaluates Σ h_k Y_k(n) of those harmonics (harmonicsFunctions.fx); left-handed y-up.
    "babylon": Target("babylon", "unity", "diffuse_cs", "rows", (".json",), True,
                      "Babylon.js SphericalHarmonics and SphericalPolynomial (JSON)"),
    # glTF EXT_lights_image_based: "spherical harmonic coefficients for irradiance up to l=2",
    # 9 × 3 (extensions/2.0/Vendor/EXT_lights_image_based/README.md, Irradiance Coefficients);
    # read by Babylon's loader into its Condon–Shortley SphericalHarmonics
    # (loaders glTF/2.0/Extensions/EXT_lights_image_based.ts, lines 99-102 of the .pure.js).
    "gltf": Target("gltf", "gltf", "irradiance_cs", "rows", (".gltf", ".glb"), True,
                   "glTF 2.0 with EXT_lights_image_based irradianceCoefficients"),
    # Filament cmgen --sh-shader: "pre-scaled base" values for the shader polynomial of
    # shaders/src/light_indirect.fs Irradiance_SphericalHarmonics (E/π; the 1/π of Lambert is
    # folded in, libs/ibl/src/CubemapSH.cpp preprocessSHForShader); one line per coefficient
    # "(r, g, b); // Llm, irradiance, pre-scaled base" (tools/cmgen/src/cmgen.cpp outputSh).
    # Filament's world is right-handed y-up.
    "filament": Target("filament", "gltf", "polynomial", "rows", (".txt",), True,
                       "Filament cmgen sh.txt (--sh-shader, pre-scaled for the shader)"),
    # Unity: SphericalHarmonicsL2 sh[rgb, k] are the coefficients of ShadeSH9's polynomial
    # (UnityCG.cginc SHEvalLinearL0L1 / SHEvalLinearL2 on unity_SHA*/SHB*/SHC), i.e. the raw
    # coefficients × N_k / π (the "Unity convention" of pema99's SHTools, SHTools.cs
    # RawCoefficientsToUnityConvention); ShadeSH9 is multiplied by the albedo: E/π.
    "unity": Target("unity", "unity", "polynomial", "planar", (".json",), True,
                    "Unity SphericalHarmonicsL2 and the unity_SHA*/SHB*/SHC constants (JSON)"),
    # ARCore: 27 floats, coefficient-major RGB interleaved, in the Condon–Shortley basis: the
    # hello_ar sample multiplies coefficient i by sphericalHarmonicFactors[i / 3] =
    # (0.282095, −0.325735, 0.325735, −0.325735, 0.273137, −0.273137, 0.078848, −0.273137,
    # 0.136569) = (−1)^m Â_l N_k / π (HelloArActivity.java updateSphericalHarmonicsCoefficients),
    # in ARCore's OpenGL world (right-handed, y up). With a main light (MAIN_LIGHT_KEYS,
    # main_light_values) the harmonics exclude it, as hello_ar's environmental_hdr.frag adds them.
    "arcore": Target("arcore", "gltf", "radiance_cs", "interleaved", (".json",), True,
                     "ARCore getEnvironmentalHdrAmbientSphericalHarmonics (27 floats)"),
    # ARKit: "3 sets of 9 coefficients", "separate red, green, and blue data planes"
    # (ARDirectionalLightEstimate.sphericalHarmonicsCoefficients); Apple documents neither the
    # basis nor the scaling: invlight writes radiance in RH01's basis, ARKit's world is
    # right-handed y-up (gravity). primaryLightDirection/Intensity are extra (main_light_values).
    "arkit": Target("arkit", "gltf", "radiance", "planar", (".json",), True,
                    "ARKit sphericalHarmonicsCoefficients (27 floats, planar)"),
    # Shaders: the eq-12 matrices of E(n) = [n, 1]ᵀ M [n, 1] in the engine's frame.
    "glsl": Target("glsl", "gltf", "radiance", "rows", (".glsl", ".frag"), False,
                   "GLSL function (OpenGL/WebGL, right-handed y-up)"),
    "hlsl": Target("hlsl", "unity", "radiance", "rows", (".hlsl",), False,
                   "HLSL function (Direct3D/Unity, left-handed y-up)"),
    "wgsl": Target("wgsl", "gltf", "radiance", "rows", (".wgsl",), False,
                   "WGSL function (WebGPU, right-handed y-up)"),
}

#: The tools whose files can be read back (every target but the shader languages).
IMPORT_SOURCES = tuple(name for name, spec in TARGETS.items() if spec.importable)

# --- batches (invlight.batch) ---

#: The ``invlight fit`` options a batch manifest row may set, by column name (the option's name
#: without the dashes): the keys of ``invlight.batch.FIT_OPTIONS``, in this order.
BATCH_FIT_COLUMNS = ("mask", "albedo", "colorspace", "clip", "robust", "robust-scale", "ridge", "nonnegative",
                     "frame")
#: The ``invlight fit --mesh MESH --cameras FILE`` options a row with ``mesh`` and ``cameras``
#: may set: the keys of ``invlight.batch.CAPTURE_OPTIONS``, in this order.
BATCH_CAPTURE_COLUMNS = ("mesh", "cameras", "flat", "shadows", "samples")
#: Seconds a batch waits for an existing scheduler (``scheduler=``) before giving up.
CONNECT_TIMEOUT = 10.0
