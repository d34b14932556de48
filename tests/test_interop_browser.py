"""The exported shaders run in a real browser: Debian's headless Chromium (driven by Playwright,
as in tests/test_viewer.py), WebGL 2 and WebGPU both on SwiftShader (no GPU here).

``invlight export coeffs.json --to glsl -o light.glsl`` (and ``--to wgsl``) writes the source;
the test reads that file back unchanged and embeds it in a small program of its own:

- **GLSL**: a WebGL 2 fragment shader (``#version 300 es``) that reads one unit normal per
  pixel from an RGBA32F texture (``texelFetch``), calls ``invlightIrradiance(n)`` or
  ``invlightDiffuse(n)`` and writes the result, unclamped, into an RGBA32F framebuffer
  (``EXT_color_buffer_float``), read back as floats (``readPixels(…, FLOAT)`` into a
  pixel-pack buffer, then ``getBufferSubData`` after a fence): no encoding.
- **WGSL**: a WebGPU compute shader that calls ``invlight_irradiance(n)`` and
  ``invlight_diffuse(n)`` for each normal of a storage buffer and writes a storage buffer,
  copied to a mappable buffer and read back.

The normals are drawn in the world frame and rotated into the exporter's frame (``gltf`` for
GLSL and WGSL, docs/conventions.md: n_frame = Fᵀ n_world); the page gets them as float32, and
the reference is ``invlight.irradiance`` (float64) at exactly those float32 normals taken back
to the world frame (F is a signed permutation: exact). A shader that does not compile or link
fails the test with the browser's info log; any console message fails it too.

Chromium and Playwright are installed by ``.ci/run`` / the ``test`` extra; on a developer
machine without them the tests skip and say so, under CI (``CI`` set) they fail instead.
"""

from __future__ import annotations

import json
import os
import shutil

import jax
import numpy as np
import pytest
from typer.testing import CliRunner

import invlight as il
from invlight import interop
from invlight.cli import app
from invlight.frames import frame_matrix
from invlight.io import write_coefficients

#: a browser start (2–4 s on a loaded 2-core machine) and JAX's first compilations
pytestmark = pytest.mark.slow

runner = CliRunner()
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
#: 64 normals: one per pixel of an 8 × 8 target
SIDE = 8
#: WebGL 2 on ANGLE's SwiftShader; WebGPU on Dawn's SwiftShader (Vulkan) adapter, which
#: Chromium offers only with --enable-unsafe-webgpu, and only to a secure context (file:// is).
BROWSER_ARGS = ["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--enable-unsafe-webgpu"]


def _missing(reason: str):
    if os.environ.get("CI"):
        pytest.fail(f"{reason}; .ci/run installs it")
    pytest.skip(reason)


def _world_irradiance(coeffs, normals):
    with jax.enable_x64(True):
        return np.asarray(il.irradiance(coeffs, normals), np.float64)


# The page: a vertex shader covering the 8 × 8 target with one triangle, and the two programs'
# drivers. The shader sources arrive as arguments of page.evaluate, exactly as the test built them.
PAGE = r"""<!doctype html>
<html><head><meta charset="utf-8"><title>invlight shader check</title></head>
<body><script>
"use strict";
const VERTEX = `#version 300 es
void main() {
    vec2 corner = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
    gl_Position = vec4(corner * 2.0 - 1.0, 0.0, 1.0);
}`;

function compile(gl, type, source) {
    const shader = gl.createShader(type);
    gl.shaderSource(shader, source);
    gl.compileShader(shader);
    return {shader, ok: gl.getShaderParameter(shader, gl.COMPILE_STATUS), log: gl.getShaderInfoLog(shader)};
}

// One RGBA32F texel per normal in, one RGBA32F pixel per result out, for each value of `mode`.
window.runGlsl = async (fragmentSource, normals, side) => {
    const canvas = document.createElement("canvas");
    canvas.width = canvas.height = side;
    const gl = canvas.getContext("webgl2");
    if (!gl) return {stage: "context", log: "no WebGL 2 context"};
    if (!gl.getExtension("EXT_color_buffer_float")) return {stage: "context", log: "no EXT_color_buffer_float"};
    const renderer = gl.getExtension("WEBGL_debug_renderer_info");
    const info = renderer ? gl.getParameter(renderer.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER);
    const vertex = compile(gl, gl.VERTEX_SHADER, VERTEX);
    if (!vertex.ok) return {stage: "vertex", log: vertex.log};
    const fragment = compile(gl, gl.FRAGMENT_SHADER, fragmentSource);
    if (!fragment.ok) return {stage: "compile", log: fragment.log};
    const program = gl.createProgram();
    gl.attachShader(program, vertex.shader);
    gl.attachShader(program, fragment.shader);
    gl.linkProgram(program);
    if (!gl.getProgramParameter(program, gl.LINK_STATUS)) return {stage: "link", log: gl.getProgramInfoLog(program)};

    const input = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, input);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA32F, side, side, 0, gl.RGBA, gl.FLOAT, new Float32Array(normals));
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MIN_FILTER, gl.NEAREST);
    gl.texParameteri(gl.TEXTURE_2D, gl.TEXTURE_MAG_FILTER, gl.NEAREST);
    const target = gl.createTexture();
    gl.activeTexture(gl.TEXTURE1);
    gl.bindTexture(gl.TEXTURE_2D, target);
    gl.texStorage2D(gl.TEXTURE_2D, 1, gl.RGBA32F, side, side);
    const framebuffer = gl.createFramebuffer();
    gl.bindFramebuffer(gl.FRAMEBUFFER, framebuffer);
    gl.framebufferTexture2D(gl.FRAMEBUFFER, gl.COLOR_ATTACHMENT0, gl.TEXTURE_2D, target, 0);
    const status = gl.checkFramebufferStatus(gl.FRAMEBUFFER);
    if (status !== gl.FRAMEBUFFER_COMPLETE) return {stage: "framebuffer", log: `status 0x${status.toString(16)}`};

    gl.viewport(0, 0, side, side);
    gl.useProgram(program);
    gl.uniform1i(gl.getUniformLocation(program, "normals"), 0);
    const results = {};
    for (const [mode, name] of [[0, "irradiance"], [1, "diffuse"]]) {
        gl.uniform1i(gl.getUniformLocation(program, "mode"), mode);
        gl.drawArrays(gl.TRIANGLES, 0, 3);
        // Read back through a pixel-pack buffer once a fence has passed: a synchronous
        // readPixels into client memory makes Chromium log "GPU stall due to ReadPixels".
        const pack = gl.createBuffer();
        gl.bindBuffer(gl.PIXEL_PACK_BUFFER, pack);
        gl.bufferData(gl.PIXEL_PACK_BUFFER, 16 * side * side, gl.STREAM_READ);
        gl.readPixels(0, 0, side, side, gl.RGBA, gl.FLOAT, 0);
        const fence = gl.fenceSync(gl.SYNC_GPU_COMMANDS_COMPLETE, 0);
        gl.flush();
        while (gl.clientWaitSync(fence, 0, 0) === gl.TIMEOUT_EXPIRED) {
            await new Promise((resolve) => setTimeout(resolve, 1));
        }
        gl.deleteSync(fence);
        const pixels = new Float32Array(4 * side * side);
        gl.getBufferSubData(gl.PIXEL_PACK_BUFFER, 0, pixels);
        gl.bindBuffer(gl.PIXEL_PACK_BUFFER, null);
        results[name] = Array.from(pixels);
    }
    const error = gl.getError();
    if (error !== gl.NO_ERROR) return {stage: "draw", log: `GL error 0x${error.toString(16)}`};
    return {stage: "done", log: fragment.log, renderer: info, ...results};
};

// WGSL: the same values from a compute shader, storage buffers in and out.
window.runWgsl = async (source, normals) => {
    if (!navigator.gpu) return {stage: "context", log: "navigator.gpu is undefined"};
    const adapter = await navigator.gpu.requestAdapter();
    if (!adapter) return {stage: "context", log: "requestAdapter() returned null"};
    const device = await adapter.requestDevice();
    device.pushErrorScope("validation");
    const module = device.createShaderModule({code: source});
    const messages = (await module.getCompilationInfo()).messages
        .map((m) => `${m.type} ${m.lineNum}:${m.linePos} ${m.message}`);
    if (messages.some((m) => m.startsWith("error"))) return {stage: "compile", log: messages.join("\n")};
    const count = normals.length / 4;
    const input = device.createBuffer({size: 16 * count, usage: GPUBufferUsage.STORAGE | GPUBufferUsage.COPY_DST});
    device.queue.writeBuffer(input, 0, new Float32Array(normals));
    const output = device.createBuffer({size: 32 * count, usage: GPUBufferUsage.STORAGE | GPUBufferUsage.COPY_SRC});
    const readback = device.createBuffer({size: 32 * count, usage: GPUBufferUsage.MAP_READ | GPUBufferUsage.COPY_DST});
    const pipeline = device.createComputePipeline({layout: "auto", compute: {module, entryPoint: "main"}});
    const group = device.createBindGroup({layout: pipeline.getBindGroupLayout(0), entries: [
        {binding: 0, resource: {buffer: input}}, {binding: 1, resource: {buffer: output}}]});
    const encoder = device.createCommandEncoder();
    const pass = encoder.beginComputePass();
    pass.setPipeline(pipeline);
    pass.setBindGroup(0, group);
    pass.dispatchWorkgroups(Math.ceil(count / 64));
    pass.end();
    encoder.copyBufferToBuffer(output, 0, readback, 0, 32 * count);
    device.queue.submit([encoder.finish()]);
    const error = await device.popErrorScope();
    if (error) return {stage: "validation", log: error.message};
    await readback.mapAsync(GPUMapMode.READ);
    const values = Array.from(new Float32Array(readback.getMappedRange()));
    readback.unmap();
    const info = adapter.info || {};
    return {stage: "done", log: messages.join("\n"), renderer: `${info.vendor} ${info.description}`,
            irradiance: values.slice(0, 4 * count), diffuse: values.slice(4 * count)};
};
</script></body></html>
"""

GLSL_PRELUDE = "#version 300 es\nprecision highp float;\nprecision highp int;\n"
GLSL_MAIN = """
uniform highp sampler2D normals;
uniform int mode;  // 0: invlightIrradiance, 1: invlightDiffuse
out vec4 color;
void main() {
    vec3 n = texelFetch(normals, ivec2(gl_FragCoord.xy), 0).xyz;
    color = vec4(mode == 0 ? invlightIrradiance(n) : invlightDiffuse(n), 1.0);
}
"""
WGSL_MAIN = """
@group(0) @binding(0) var<storage, read> normals: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read_write> results: array<vec4<f32>>;  // E, then E/pi

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) id: vec3<u32>) {
    let count = arrayLength(&normals);
    if (id.x >= count) { return; }
    let n = normals[id.x].xyz;
    results[id.x] = vec4<f32>(invlight_irradiance(n), 1.0);
    results[id.x + count] = vec4<f32>(invlight_diffuse(n), 1.0);
}
"""


@pytest.fixture(scope="module")
def lighting():
    """World-frame coefficients, E well above 0 everywhere (so 1e-5 relative is 1e-5 of the
    light), and 64 random world-frame unit normals."""
    rng = np.random.default_rng(1313)
    coeffs = rng.normal(scale=0.3, size=(9, 3))
    coeffs[0] += (3.0, 2.6, 2.2)
    normals = rng.normal(size=(SIDE * SIDE, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    values = _world_irradiance(coeffs, normals)
    assert values.min() > 0.2 * values.max()
    return coeffs, normals


@pytest.fixture(scope="module")
def exported(lighting, tmp_path_factory):
    """The files ``invlight export`` writes for the lighting: {target: source text}."""
    coeffs, _ = lighting
    folder = tmp_path_factory.mktemp("shaders")
    write_coefficients(folder / "coeffs.json", coeffs)
    sources = {}
    for key, target, options in (("glsl", "glsl", []), ("wgsl", "wgsl", []),
                                 ("glsl unity", "glsl", ["--frame", "unity"])):
        path = folder / f"light-{key.replace(' ', '-')}.{target}"
        result = runner.invoke(app, ["export", str(folder / "coeffs.json"), "--to", target,
                                     "-o", str(path), *options])
        assert result.exit_code == 0, result.output
        sources[key] = path.read_text()
    return sources


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    """A page of PAGE opened from file:// (a secure context: WebGPU needs one), network off, and
    the console and page errors it printed."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _missing("Playwright for Python is not installed (pip install -e '.[test]')")
    if CHROMIUM is None:
        _missing("Debian's chromium is not installed (apt-get install chromium)")
    path = tmp_path_factory.mktemp("browser") / "shaders.html"
    path.write_text(PAGE)
    messages = []
    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=BROWSER_ARGS)
        try:
            page = browser.new_context(offline=True).new_page()
            page.on("console", lambda message: messages.append(f"{message.type}: {message.text}"))
            page.on("pageerror", lambda error: messages.append(f"page error: {error}"))
            page.goto(path.as_uri())
            yield page, messages
        finally:
            browser.close()


def _frame_normals(normals_world, frame):
    """The normals in ``frame`` as the page gets them (float32 RGBA, w = 0), and those same
    float32 vectors taken back to the world frame in float64 for the reference."""
    in_frame = (normals_world @ frame_matrix(frame)).astype(np.float32)  # n_frame = Fᵀ n_world
    texels = np.concatenate([in_frame, np.zeros((len(in_frame), 1), np.float32)], axis=1)
    return texels.ravel().tolist(), in_frame.astype(np.float64) @ frame_matrix(frame).T


def _check_result(result, messages, reference, count):
    """The page's E and E/π against the reference (count, 3): the largest relative errors."""
    assert result["stage"] == "done", f"{result['stage']} failed:\n{result['log']}"
    assert messages == []
    errors = {}
    for name, expected in (("irradiance", reference), ("diffuse", reference / np.pi)):
        values = np.asarray(result[name], np.float64).reshape(count, 4)
        np.testing.assert_array_equal(values[:, 3], 1.0)
        errors[name] = float(np.max(np.abs(values[:, :3] - expected) / np.abs(expected)))
    print(result["renderer"], errors)
    assert max(errors.values()) < 1e-5, errors
    return errors


def test_glsl_export_evaluated_in_webgl2_equals_invlights_irradiance(lighting, exported, browser):
    """invlightIrradiance(n) and invlightDiffuse(n) of the exported light.glsl, run by WebGL 2
    on SwiftShader in float32, at 64 normals in the gltf frame: E(n) and E(n)/π of
    ``invlight.irradiance`` to 1e-5 relative (measured 1.3e-7 for E, 1.9e-7 for E/π)."""
    page, messages = browser
    messages.clear()  # only this test's messages
    coeffs, normals = lighting
    texels, normals_world = _frame_normals(normals, interop.TARGETS["glsl"].frame)
    source = GLSL_PRELUDE + exported["glsl"] + GLSL_MAIN
    result = page.evaluate("([source, normals, side]) => runGlsl(source, normals, side)",
                           [source, texels, SIDE])
    _check_result(result, messages, _world_irradiance(coeffs, normals_world), SIDE * SIDE)
    # The frame matters: an export in the world frame, fed these normals, would be this far off.
    assert not np.allclose(_world_irradiance(coeffs, normals @ frame_matrix("gltf")),
                           _world_irradiance(coeffs, normals_world), rtol=1e-3)


def test_glsl_export_in_another_frame_takes_normals_in_that_frame(lighting, exported, browser):
    """``--frame unity`` (left-handed, a reflection of the world): the same check with the
    normals in the unity frame."""
    page, messages = browser
    messages.clear()
    coeffs, normals = lighting
    texels, normals_world = _frame_normals(normals, "unity")
    source = GLSL_PRELUDE + exported["glsl unity"] + GLSL_MAIN
    result = page.evaluate("([source, normals, side]) => runGlsl(source, normals, side)",
                           [source, texels, SIDE])
    _check_result(result, messages, _world_irradiance(coeffs, normals_world), SIDE * SIDE)


def test_glsl_that_does_not_compile_fails_with_the_browsers_info_log(exported, browser):
    """The check above would see a compile error: a misspelt call comes back with its log."""
    page, _ = browser
    source = GLSL_PRELUDE + exported["glsl"] + GLSL_MAIN.replace("invlightDiffuse(n)", "invlightDifuse(n)")
    result = page.evaluate("([source, normals, side]) => runGlsl(source, normals, side)",
                           [source, [0.0] * (4 * SIDE * SIDE), SIDE])
    assert result["stage"] == "compile" and "invlightDifuse" in result["log"], result


def _webgpu_or_skip(page):
    available = page.evaluate("async () => !!(navigator.gpu && await navigator.gpu.requestAdapter())")
    if not available:
        _missing("this Chromium offers no WebGPU adapter (SwiftShader's Vulkan, with "
                 "--enable-unsafe-webgpu)")


def test_wgsl_export_evaluated_in_webgpu_equals_invlights_irradiance(lighting, exported, browser):
    """invlight_irradiance(n) and invlight_diffuse(n) of the exported light.wgsl, in a WebGPU
    compute shader on SwiftShader (f32), at the same kind of normals: E and E/π to 1e-5
    relative (measured 1.3e-7 and 1.9e-7, as WebGL 2's)."""
    page, messages = browser
    _webgpu_or_skip(page)
    messages.clear()
    coeffs, normals = lighting
    texels, normals_world = _frame_normals(normals, interop.TARGETS["wgsl"].frame)
    result = page.evaluate("([source, normals]) => runWgsl(source, normals)",
                           [exported["wgsl"] + WGSL_MAIN, texels])
    _check_result(result, messages, _world_irradiance(coeffs, normals_world), SIDE * SIDE)


def test_wgsl_that_does_not_compile_fails_with_the_compilation_messages(exported, browser):
    page, _ = browser
    _webgpu_or_skip(page)
    source = exported["wgsl"] + WGSL_MAIN.replace("invlight_diffuse(n)", "invlight_difuse(n)")
    result = page.evaluate("([source, normals]) => runWgsl(source, normals)", [source, [0.0] * 256])
    assert result["stage"] == "compile" and "invlight_difuse" in result["log"], result
