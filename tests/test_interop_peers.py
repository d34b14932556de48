"""Exported lighting checked against the peers' own code: three.js, Babylon.js,
@gltf-transform/core and wgsl_reflect (a WGSL parser and CPU interpreter) run in node (one
process for the whole module, tests/node/evaluate.mjs), GLSL and HLSL compiled by glslang.

The npm packages (tests/node/package.json, pinned) live in ``$INVLIGHT_NODE_CACHE`` (default
``~/.cache/invlight/npm``), installed there by ``.ci/run``; ``glslangValidator`` is Debian's
``glslang-tools``, also installed by ``.ci/run``. On a developer machine without them the tests
skip and say what is missing; under CI (``CI`` set) they fail instead.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import uuid
from pathlib import Path

import jax
import numpy as np
import pytest

import invlight as il
from invlight import interop
from invlight.frames import frame_matrix

from helpers import random_lighting, unit_vectors

#: one node process (~10 s with JAX's first compilations) for the whole module
pytestmark = pytest.mark.slow

HERE = Path(__file__).resolve().parent
PACKAGES = ("three", "@babylonjs/core", "@gltf-transform/core", "wgsl_reflect")
#: π Y00 as Babylon's SphericalPolynomial.updateFromHarmonics writes it
#: (Maths/sphericalPolynomial.pure.js line 386: 0.886277), against π Y00 = 0.886227.
BABYLON_PI_Y00 = 0.886277


def _missing(reason: str):
    if os.environ.get("CI"):
        pytest.fail(f"{reason} (.ci/run installs it)")
    pytest.skip(reason)


def _node_cache() -> Path:
    cache = Path(os.environ.get("INVLIGHT_NODE_CACHE", Path.home() / ".cache" / "invlight" / "npm"))
    if shutil.which("node") is None:
        _missing("node is not on PATH")
    absent = [name for name in PACKAGES if not (cache / "node_modules" / name / "package.json").exists()]
    if absent:
        _missing(f"npm packages {', '.join(absent)} are not installed in {cache} "
                 f"(npm install --prefix {cache} as .ci/run does)")
    return cache


def _world_irradiance(coeffs, normals):
    with jax.enable_x64(True):
        return np.asarray(il.irradiance(coeffs, normals), np.float64)


def _in_frame(normals_world, frame):
    return normals_world @ frame_matrix(frame)  # d_frame = Fᵀ d_world, row vectors


@pytest.fixture(scope="module")
def lighting():
    coeffs, normals = random_lighting(13, np.float64), unit_vectors(64, seed=13)
    # E well above 0 everywhere, so that 1e-5 relative means 1e-5 of the light
    assert _world_irradiance(coeffs, normals).min() > 0.2 * _world_irradiance(coeffs, normals).max()
    return coeffs, normals


@pytest.fixture(scope="module")
def peers(lighting, tmp_path_factory):
    """Every exported file, evaluated once by the peers' code in one node process."""
    cache = _node_cache()
    coeffs, normals = lighting
    folder = tmp_path_factory.mktemp("peers")
    files = {
        "threejs_json": interop.export_lighting(folder / "probe.json", coeffs, target="threejs"),
        "babylon": interop.export_lighting(folder / "babylon.json", coeffs, target="babylon"),
        "gltf": interop.export_lighting(folder / "light.gltf", coeffs, target="gltf"),
        "glb": interop.export_lighting(folder / "light.glb", coeffs, target="gltf"),
        "wgsl": interop.export_lighting(folder / "light.wgsl", coeffs, target="wgsl"),
    }
    # the JS module and the script import 'three' etc.: they must sit beside the cache's node_modules
    tag = uuid.uuid4().hex[:8]
    snippet = cache / f".invlight-test-{tag}-probe.js"
    script = cache / f".invlight-test-{tag}-evaluate.mjs"
    try:
        interop.export_lighting(snippet, coeffs, target="threejs")
        shutil.copyfile(HERE / "node" / "evaluate.mjs", script)
        job = {
            "normals": {frame: _in_frame(normals, frame).tolist() for frame in ("gltf", "unity")},
            "files": {**{key: str(path) for key, path in files.items()}, "threejs_js": str(snippet)},
        }
        run = subprocess.run(["node", str(script)], input=json.dumps(job), capture_output=True,
                             text=True, timeout=120, cwd=cache)
    finally:
        snippet.unlink(missing_ok=True)
        script.unlink(missing_ok=True)
    assert run.returncode == 0, run.stderr[-2000:]
    return json.loads(run.stdout)


def test_threejs_light_probe_json_is_loaded_by_object_loader_and_get_irradiance_at_agrees(lighting, peers):
    """three's ObjectLoader.parse → LightProbe; sh.getIrradianceAt(n) × intensity = E(n)."""
    coeffs, normals = lighting
    expected = _world_irradiance(coeffs, normals)
    assert peers["threejs_json"]["type"] == "LightProbe"
    np.testing.assert_allclose(peers["threejs_json"]["irradiance"], expected, rtol=1e-5)


def test_threejs_js_module_builds_the_same_light_probe(lighting, peers):
    coeffs, normals = lighting
    assert peers["threejs_js"]["type"] == "LightProbe"
    np.testing.assert_allclose(peers["threejs_js"]["irradiance"], _world_irradiance(coeffs, normals), rtol=1e-5)


def _lambertian(coeffs):
    with jax.enable_x64(True):
        return np.asarray(il.to_convention(coeffs, convention="diffuse"), np.float64)


@pytest.mark.parametrize("route", ["prescaled", "exported_prescaled"])
def test_babylon_default_shader_branch_renders_e_over_pi(lighting, peers, route):
    """Babylon PBR's default branch (SPHERICAL_HARMONICS): SphericalPolynomial.FromHarmonics of
    our SphericalHarmonics (or FromArray of our SphericalPolynomial), its preScaledHarmonics,
    and computeEnvironmentIrradiance of harmonicsFunctions.fx give E/π to 1e-5 (measured: 1e-8
    through FromHarmonics, whose rounded constants FromPolynomial undoes; 7e-6 from our
    polynomial, through FromPolynomial's 6-digit constants)."""
    coeffs, normals = lighting
    expected = _world_irradiance(coeffs, normals) / np.pi
    np.testing.assert_allclose(peers["babylon"][route], expected, rtol=1e-5)


def test_babylon_polynomial_branch_convolves_once_more(lighting, peers):
    """The other branch evaluates the polynomial itself, which Babylon builds by RH01's eq 13
    from harmonics that already hold E/π: the irradiance of Â_l L_lm / π, over π (bands 1 and 2
    weakened by 2/3 and 1/4): Babylon's own behaviour for every environment, pinned here. Our
    exported polynomial is exact; Babylon's carries its 0.886277."""
    coeffs, normals = lighting
    blurred = _world_irradiance(_lambertian(coeffs), normals) / np.pi
    np.testing.assert_allclose(peers["babylon"]["exported_polynomial"], blurred, rtol=1e-9)
    offset = (BABYLON_PI_Y00 - np.pi * il.sh.Y00) * _lambertian(coeffs)[0] / np.pi
    np.testing.assert_allclose(peers["babylon"]["from_harmonics"], blurred + offset, rtol=1e-5)


@pytest.mark.parametrize("kind", ["gltf", "glb"])
def test_gltf_file_is_read_by_gltf_transform_and_holds_irradiance_coefficients(lighting, peers, kind):
    """@gltf-transform/core's NodeIO reads the .gltf/.glb; its irradianceCoefficients are the
    SH coefficients of the irradiance in the glTF frame (Condon–Shortley signs, as Babylon's
    loader reads them): Σ_k c_k (−1)^m Y_k(n_gltf) = E(n)."""
    coeffs, normals = lighting
    result = peers[kind]
    assert result["asset"]["version"] == "2.0"
    assert interop.GLTF_EXTENSION in result["extensionsUsed"]
    values = np.asarray(result["irradianceCoefficients"])
    assert values.shape == (9, 3)
    with jax.enable_x64(True):
        basis = np.asarray(il.sh_basis(_in_frame(normals, "gltf"))) * interop.CONDON_SHORTLEY
    np.testing.assert_allclose(basis @ values, _world_irradiance(coeffs, normals), rtol=1e-7)


def test_babylons_gltf_loader_renders_e_over_pi_from_the_irradiance_coefficients(lighting, peers):
    """Babylon's EXT_lights_image_based loader on the coefficients @gltf-transform read
    (FromArray, ×intensity, convertIrradianceToLambertianRadiance, FromHarmonics), then the
    default shader branch (preScaledHarmonics): E/π to 1e-5; its polynomial branch: the once
    more convolved light, with Babylon's 0.886277."""
    coeffs, normals = lighting
    expected = _world_irradiance(coeffs, normals) / np.pi
    for kind in ("gltf", "glb"):
        np.testing.assert_allclose(peers[kind]["babylon_loader"], expected, rtol=1e-5)
    blurred = _world_irradiance(_lambertian(coeffs), normals) / np.pi
    offset = (BABYLON_PI_Y00 - np.pi * il.sh.Y00) * _lambertian(coeffs)[0] / np.pi
    np.testing.assert_allclose(peers["gltf"]["babylon_loader_polynomial"], blurred + offset, rtol=1e-5)


# ------------------------------------------------------------------------------ shaders (glslang)


def _glslang() -> str:
    path = shutil.which("glslangValidator")
    if path is None:
        _missing("glslangValidator is not installed (Debian package glslang-tools)")
    return path


@pytest.fixture(scope="module")
def shader_sources(lighting):
    coeffs, _ = lighting
    return {target: interop.export_text(coeffs, target=target) for target in ("glsl", "hlsl", "wgsl")}


def test_glsl_compiles_with_glslang(shader_sources, tmp_path):
    source = ("#version 300 es\nprecision highp float;\n" + shader_sources["glsl"]
              + "in vec3 vNormal;\nout vec4 color;\n"
              "void main() { color = vec4(invlightDiffuse(normalize(vNormal)), 1.0); }\n")
    path = tmp_path / "light.frag"
    path.write_text(source)
    run = subprocess.run([_glslang(), str(path)], capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr


def test_hlsl_compiles_with_glslang(shader_sources, tmp_path):
    source = (shader_sources["hlsl"]
              + "float4 main(float3 normal : NORMAL) : SV_Target {\n"
              "    return float4(invlightDiffuse(normalize(normal)), 1.0);\n}\n")
    path = tmp_path / "light.hlsl"
    path.write_text(source)
    spirv = tmp_path / "light.spv"  # glslang's HLSL front end needs a SPIR-V target
    run = subprocess.run([_glslang(), "-D", "-V", "-e", "main", "-S", "frag", "-o", str(spirv), str(path)],
                         capture_output=True, text=True, timeout=60)
    assert run.returncode == 0, run.stdout + run.stderr
    assert spirv.stat().st_size > 0


_FLOAT = r"[-+]?\d\.\d+e[-+]\d+"


def test_wgsl_runs_in_wgsl_reflects_interpreter_and_gives_the_irradiance(lighting, peers):
    """The WGSL source, with a compute kernel calling invlight_irradiance, parsed and executed
    on the CPU by wgsl_reflect's WgslExec (f32 arithmetic): E(n) at gltf-frame normals."""
    coeffs, normals = lighting
    np.testing.assert_allclose(peers["wgsl"], _world_irradiance(coeffs, normals), rtol=1e-5)


@pytest.mark.parametrize("target", ["glsl", "hlsl", "wgsl"])
def test_shader_matrices_evaluate_to_the_irradiance_in_the_engines_frame(lighting, shader_sources, target):
    """The 48 numbers embedded in the source, read back as three 4 × 4 matrices M: for normals in
    the engine's frame (gltf for GLSL/WGSL, unity for HLSL), [n, 1]ᵀ M [n, 1] = E(n)."""
    coeffs, normals = lighting
    numbers = [float(v) for v in re.findall(_FLOAT, shader_sources[target])]
    assert len(numbers) == 48
    matrices = np.asarray(numbers).reshape(3, 4, 4)
    frame = interop.TARGETS[target].frame
    homogeneous = np.concatenate([_in_frame(normals, frame), np.ones((len(normals), 1))], axis=1)
    values = np.einsum("ni,cij,nj->nc", homogeneous, matrices, homogeneous)
    np.testing.assert_allclose(values, _world_irradiance(coeffs, normals), rtol=1e-7)
