// invlight viewer page (BSD-3-Clause, part of invlight). Hand-written WebGL 2: the sphere is
// ray cast per pixel (the exact normals invlight.geometry.sphere_normals computes at pixel
// centres), the mesh rasterised; both shaded by E(n) = [n, 1]^T M [n, 1] (RH01 eq 12).
"use strict";
(function () {
  const data = JSON.parse(document.getElementById("invlight-data").textContent);
  const PI = Math.PI;

  function warn(text) {
    const element = document.getElementById("warning");
    element.hidden = false;
    element.textContent += (element.textContent ? " " : "") + text;
  }

  // ---- data decoding -------------------------------------------------------------------
  function bytesOf(text) {
    const binary = atob(text);
    const bytes = new Uint8Array(binary.length);
    for (let i = 0; i < binary.length; i++) bytes[i] = binary.charCodeAt(i);
    return bytes;
  }
  let halfTable = null;
  function halfToFloat(h) {
    const sign = h & 0x8000 ? -1 : 1, exponent = (h >> 10) & 0x1f, mantissa = h & 0x3ff;
    if (exponent === 0) return sign * mantissa * Math.pow(2, -24);
    if (exponent === 31) return mantissa ? NaN : sign * Infinity;
    return sign * (1 + mantissa / 1024) * Math.pow(2, exponent - 15);
  }
  function decodeHalf(entry) {  // {shape, scale, float16} -> {shape, values: Float32Array}
    if (!halfTable) {
      halfTable = new Float32Array(65536);
      for (let h = 0; h < 65536; h++) halfTable[h] = halfToFloat(h);
    }
    const bytes = bytesOf(entry.float16);
    const halves = new Uint16Array(bytes.buffer, 0, bytes.length / 2);  // little-endian hosts
    const values = new Float32Array(halves.length);
    for (let i = 0; i < halves.length; i++) values[i] = halfTable[halves[i]] * entry.scale;
    return { shape: entry.shape, values: values };
  }

  // ---- the display transform (the shader's, for the 2-D panels) ------------------------
  function srgb(x) { return x <= 0.0031308 ? 12.92 * x : 1.055 * Math.pow(x, 1 / 2.4) - 0.055; }
  function displayCode(value, gain) {
    const v = Math.min(Math.max(value * gain, 0), 1);
    return Math.round(srgb(v) * 255);
  }

  // ---- state: the view, from the URL hash ----------------------------------------------
  const state = Object.assign({}, data.view);
  const LIMITS = { azimuth: [-1e6, 1e6], elevation: [-89, 89], view: [0.2, 20], exposure: [-8, 8] };
  function readHash() {
    const hash = window.location.hash.replace(/^#/, "");
    if (!hash) return;
    for (const part of hash.split("&")) {
      const [key, text] = part.split("=");
      if (!(key in LIMITS)) { warn(`URL hash: unknown entry "${key}" ignored.`); continue; }
      const value = Number(text);
      const [low, high] = LIMITS[key];
      if (text === undefined || text === "" || !Number.isFinite(value) || value < low || value > high) {
        warn(`URL hash: ${key}=${text} is not a number in [${low}, ${high}]; ignored.`);
        continue;
      }
      state[key] = value;
    }
  }
  readHash();

  function cameraBasis() {
    const a = state.azimuth * PI / 180, e = state.elevation * PI / 180;
    const d = [Math.cos(e) * Math.cos(a), Math.cos(e) * Math.sin(a), Math.sin(e)];
    const forward = [-d[0], -d[1], -d[2]];
    // right = forward x up (up = +z), image up = right x forward: invlight.geometry.Camera
    let right = [forward[1], -forward[0], 0];
    const length = Math.hypot(right[0], right[1]);
    right = [right[0] / length, right[1] / length, 0];
    const up = [right[1] * forward[2] - right[2] * forward[1], right[2] * forward[0] - right[0] * forward[2],
                right[0] * forward[1] - right[1] * forward[0]];
    const distance = 4;
    return { right, up, forward, eye: [distance * d[0], distance * d[1], distance * d[2]] };
  }

  // ---- WebGL ---------------------------------------------------------------------------
  const COMMON = `#version 300 es
precision highp float;
uniform mat4 uM[3];
uniform float uGain;
const float PI = 3.14159265358979;
float srgb(float x) { return x <= 0.0031308 ? 12.92 * x : 1.055 * pow(x, 1.0 / 2.4) - 0.055; }
vec4 shadeNormal(vec3 n) {
  vec4 h = vec4(n, 1.0);
  vec3 E = vec3(dot(h, uM[0] * h), dot(h, uM[1] * h), dot(h, uM[2] * h));
  vec3 v = clamp(E / PI * uGain, 0.0, 1.0);
  return vec4(srgb(v.r), srgb(v.g), srgb(v.b), 1.0);
}
`;
  const QUAD_VERTEX = `#version 300 es
in vec2 aPosition;
void main() { gl_Position = vec4(aPosition, 0.0, 1.0); }`;
  const SPHERE_FRAGMENT = COMMON + `
uniform vec3 uRight, uUp, uForward, uEye;
uniform vec2 uSize;
uniform float uHalf;
out vec4 colour;
void main() {
  // Pixel (row i, column j) has gl_FragCoord = (j + 1/2, H - i - 1/2): u, v as docs/conventions.md.
  float u = (2.0 * gl_FragCoord.x / uSize.x - 1.0) * uSize.x / uSize.y;
  float v = 2.0 * gl_FragCoord.y / uSize.y - 1.0;
  vec3 origin = uEye + uHalf * (u * uRight + v * uUp);
  float b = dot(origin, uForward);
  float c = dot(origin, origin) - 1.0;
  float discriminant = b * b - c;
  if (discriminant <= 0.0) discard;
  float t = -b - sqrt(discriminant);
  colour = shadeNormal(normalize(origin + t * uForward));
}`;
  const MESH_VERTEX = `#version 300 es
in vec3 aPosition;
in vec3 aNormal;
uniform vec3 uRight, uUp, uForward, uEye;
uniform vec2 uScale;
out vec3 vNormal;
void main() {
  vec3 p = aPosition - uEye;
  float depth = dot(p, uForward);
  gl_Position = vec4(dot(p, uRight) * uScale.x, dot(p, uUp) * uScale.y, (depth - 4.0) / 2.5, 1.0);
  vNormal = aNormal;
}`;
  const MESH_FRAGMENT = COMMON + `
in vec3 vNormal;
out vec4 colour;
void main() {
  vec3 n = normalize(vNormal);
  colour = shadeNormal(gl_FrontFacing ? n : -n);
}`;

  function compile(gl, vertexSource, fragmentSource) {
    function shader(type, source) {
      const object = gl.createShader(type);
      gl.shaderSource(object, source);
      gl.compileShader(object);
      if (!gl.getShaderParameter(object, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(object));
      return object;
    }
    const program = gl.createProgram();
    gl.attachShader(program, shader(gl.VERTEX_SHADER, vertexSource));
    gl.attachShader(program, shader(gl.FRAGMENT_SHADER, fragmentSource));
    gl.linkProgram(program);
    if (!gl.getProgramParameter(program, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(program));
    return program;
  }

  function context(canvas, antialias) {
    const dpr = window.devicePixelRatio || 1;
    canvas.width = Math.round(canvas.clientWidth * dpr);
    canvas.height = Math.round(canvas.clientHeight * dpr);
    const gl = canvas.getContext("webgl2", { antialias: antialias, alpha: false, premultipliedAlpha: false,
                                             preserveDrawingBuffer: true });
    if (!gl) throw new Error("this browser has no WebGL 2");
    return gl;
  }

  function setCommon(gl, program, basis) {
    const matrices = new Float32Array(48);
    data.matrices.forEach((m, c) => matrices.set(m, 16 * c));
    gl.uniformMatrix4fv(gl.getUniformLocation(program, "uM"), false, matrices);
    gl.uniform1f(gl.getUniformLocation(program, "uGain"), Math.pow(2, state.exposure));
    for (const name of ["right", "up", "forward", "eye"]) {
      const key = "u" + name[0].toUpperCase() + name.slice(1);
      gl.uniform3fv(gl.getUniformLocation(program, key), basis[name]);
    }
  }

  const renderers = [];

  function sphereRenderer() {
    const canvas = document.getElementById("sphere");
    const gl = context(canvas, false);
    const program = compile(gl, QUAD_VERTEX, SPHERE_FRAGMENT);
    const buffer = gl.createBuffer();
    gl.bindBuffer(gl.ARRAY_BUFFER, buffer);
    gl.bufferData(gl.ARRAY_BUFFER, new Float32Array([-1, -1, 3, -1, -1, 3]), gl.STATIC_DRAW);
    const position = gl.getAttribLocation(program, "aPosition");
    return function draw(basis) {
      gl.viewport(0, 0, canvas.width, canvas.height);
      gl.clearColor(48 / 255, 49 / 255, 52 / 255, 1);
      gl.clear(gl.COLOR_BUFFER_BIT);
      gl.useProgram(program);
      setCommon(gl, program, basis);
      gl.uniform2f(gl.getUniformLocation(program, "uSize"), canvas.width, canvas.height);
      gl.uniform1f(gl.getUniformLocation(program, "uHalf"), state.view / 2);
      gl.bindBuffer(gl.ARRAY_BUFFER, buffer);
      gl.enableVertexAttribArray(position);
      gl.vertexAttribPointer(position, 2, gl.FLOAT, false, 0, 0);
      gl.drawArrays(gl.TRIANGLES, 0, 3);
      return gl;
    };
  }

  function meshRenderer() {
    document.getElementById("mesh-figure").hidden = false;
    const canvas = document.getElementById("mesh");
    const gl = context(canvas, true);
    const program = compile(gl, MESH_VERTEX, MESH_FRAGMENT);
    const mesh = data.mesh;
    function buffer(target, array) {
      const object = gl.createBuffer();
      gl.bindBuffer(target, object);
      gl.bufferData(target, array, gl.STATIC_DRAW);
      return object;
    }
    const vertices = buffer(gl.ARRAY_BUFFER, new Float32Array(bytesOf(mesh.vertices).buffer));
    const normals = buffer(gl.ARRAY_BUFFER, new Float32Array(bytesOf(mesh.normals).buffer));
    const faces = buffer(gl.ELEMENT_ARRAY_BUFFER, new Uint32Array(bytesOf(mesh.faces).buffer));
    const position = gl.getAttribLocation(program, "aPosition");
    const normal = gl.getAttribLocation(program, "aNormal");
    return function draw(basis) {
      gl.viewport(0, 0, canvas.width, canvas.height);
      gl.clearColor(48 / 255, 49 / 255, 52 / 255, 1);
      gl.clearDepth(1);
      gl.enable(gl.DEPTH_TEST);
      gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
      gl.useProgram(program);
      setCommon(gl, program, basis);
      const half = state.view / 2;
      gl.uniform2f(gl.getUniformLocation(program, "uScale"), canvas.height / (canvas.width * half), 1 / half);
      gl.bindBuffer(gl.ARRAY_BUFFER, vertices);
      gl.enableVertexAttribArray(position);
      gl.vertexAttribPointer(position, 3, gl.FLOAT, false, 0, 0);
      gl.bindBuffer(gl.ARRAY_BUFFER, normals);
      gl.enableVertexAttribArray(normal);
      gl.vertexAttribPointer(normal, 3, gl.FLOAT, false, 0, 0);
      gl.bindBuffer(gl.ELEMENT_ARRAY_BUFFER, faces);
      gl.drawElements(gl.TRIANGLES, 3 * mesh.face_count, gl.UNSIGNED_INT, 0);
      return gl;
    };
  }

  try {
    renderers.push(sphereRenderer());
    if (data.mesh) renderers.push(meshRenderer());
  } catch (error) {
    warn(`WebGL is not available (${error.message}): the sphere cannot be shown.`);
  }

  // ---- 2-D panels: lat-long irradiance, photos ------------------------------------------
  function imageCanvas(decoded, code) {  // code(value, channel) -> 0..255 or null (blank)
    const [height, width] = decoded.shape;
    const canvas = document.createElement("canvas");
    canvas.width = width;
    canvas.height = height;
    paint(canvas, decoded, code);
    return canvas;
  }
  function paint(canvas, decoded, code) {
    const [height, width] = decoded.shape;
    const context2d = canvas.getContext("2d");
    const image = context2d.createImageData(width, height);
    const values = decoded.values;
    for (let p = 0; p < width * height; p++) {
      let blank = false;
      for (let c = 0; c < 3; c++) {
        const value = values[3 * p + c];
        if (Number.isNaN(value)) { blank = true; break; }
        image.data[4 * p + c] = code(value, c);
      }
      if (blank) { image.data[4 * p] = 48; image.data[4 * p + 1] = 49; image.data[4 * p + 2] = 52; }
      image.data[4 * p + 3] = 255;
    }
    context2d.putImageData(image, 0, 0);
  }

  const latlong = decodeHalf(data.latlong);
  const latlongCanvas = document.getElementById("latlong");
  let low = Infinity, high = -Infinity;
  for (const value of latlong.values) { low = Math.min(low, value); high = Math.max(high, value); }
  document.getElementById("latlong-range").textContent = `E/\u03c0 from ${low.toPrecision(4)} to ${high.toPrecision(4)}.`;
  if (low < 0) warn(`The irradiance is negative in some directions (min E/\u03c0 = ${low.toPrecision(3)}).`);

  const photos = data.photos.map((entry) => ({
    name: entry.name, rms: entry.rms, photo: decodeHalf(entry.photo),
    rendering: decodeHalf(entry.rendering), residual: decodeHalf(entry.residual), canvases: [],
  }));
  if (photos.length) {
    document.getElementById("photos-section").hidden = false;
    const container = document.getElementById("photos");
    for (const item of photos) {
      const row = document.createElement("div");
      row.className = "photo-row";
      const caption = document.createElement("p");
      caption.className = "mono";
      caption.textContent = `${item.name}: RMS residual ${item.rms.map((v) => v.toPrecision(3)).join(", ")} (R, G, B)`;
      row.appendChild(caption);
      for (const key of ["photo", "rendering", "residual"]) {
        const canvas = imageCanvas(item[key], () => 0);
        canvas.title = key;
        item.canvases.push(canvas);
        row.appendChild(canvas);
      }
      const residualCanvas = item.canvases[2];
      paint(residualCanvas, item.residual, (value, c) => {
        const spread = 4 * Math.max(item.rms[c], 1e-12);
        return Math.round(255 * Math.min(Math.max(0.5 + 0.5 * value / spread, 0), 1));
      });
      container.appendChild(row);
    }
  }

  // ---- coefficient table, verdict -------------------------------------------------------
  const table = document.getElementById("coefficients");
  const hasErrors = data.coefficients.some((row) => row.errors);
  const head = table.insertRow();
  for (const text of ["", "R", "G", "B"]) {
    const cell = document.createElement("th");
    cell.textContent = text && hasErrors ? `${text} \u00b1 standard error` : text;
    head.appendChild(cell);
  }
  for (const row of data.coefficients) {
    const line = table.insertRow();
    if (row.weak) line.className = "weak";
    line.insertCell().textContent = row.name + (row.weak ? " (weak)" : "");
    row.values.forEach((value, c) => {
      const text = (value >= 0 ? "+" : "") + value.toFixed(5);
      line.insertCell().textContent = row.errors ? `${text} \u00b1 ${row.errors[c].toExponential(1)}` : text;
    });
  }
  const verdict = document.getElementById("verdict");
  const statistics = document.getElementById("statistics");
  if (data.fit) {
    verdict.textContent = data.fit.verdict || data.fit.message || "";
    const parts = [];
    if ("pixels_used" in data.fit) parts.push(`pixels used ${data.fit.pixels_used}`);
    if ("iterations" in data.fit) parts.push(`iterations ${data.fit.iterations}`);
    if (data.fit.rms) parts.push(`RMS residual ${[].concat(data.fit.rms).map((v) => v.toPrecision(4)).join(", ")}`);
    if (data.fit.condition_number) parts.push(`condition number ${[].concat(data.fit.condition_number).map((v) => v.toPrecision(3)).join(", ")}`);
    if (data.fit.robust) parts.push(`loss ${data.fit.robust}`);
    statistics.textContent = parts.join("; ");
  } else {
    verdict.textContent = "No fit statistics in this coefficient file (no standard errors, no verdict).";
  }

  // ---- drawing and controls -------------------------------------------------------------
  const exposure = document.getElementById("exposure");
  const exposureValue = document.getElementById("exposure-value");
  const readout = document.getElementById("view-readout");
  function draw() {
    const basis = cameraBasis();
    const contexts = renderers.map((render) => render(basis));
    for (const gl of contexts) {
      const error = gl.getError();
      if (error !== gl.NO_ERROR) console.error(`WebGL error ${error}`);
    }
    const gain = Math.pow(2, state.exposure);
    paint(latlongCanvas, latlong, (value) => displayCode(value, gain));
    for (const item of photos) {
      paint(item.canvases[0], item.photo, (value) => displayCode(value, gain));
      paint(item.canvases[1], item.rendering, (value) => displayCode(value, gain));
    }
    exposure.value = state.exposure;
    exposureValue.textContent = state.exposure.toFixed(1);
    readout.textContent = `#azimuth=${state.azimuth.toFixed(1)}&elevation=${state.elevation.toFixed(1)}` +
      `&view=${state.view.toFixed(2)}&exposure=${state.exposure.toFixed(1)}`;
    // A frame counter, for tests and automation waiting for a redraw.
    document.body.dataset.frames = String(Number(document.body.dataset.frames || 0) + 1);
    return contexts;
  }
  let pending = false;
  function redraw() {
    if (pending) return;
    pending = true;
    window.requestAnimationFrame(() => { pending = false; draw(); });
  }

  exposure.addEventListener("input", () => { state.exposure = Number(exposure.value); redraw(); });
  document.getElementById("reset").addEventListener("click", () => {
    Object.assign(state, data.view, { exposure: state.exposure });
    redraw();
  });
  // Drawn at once (not on the next animation frame, which a hidden page may never get).
  window.addEventListener("hashchange", () => { readHash(); draw(); });
  for (const id of ["sphere", "mesh"]) {
    const canvas = document.getElementById(id);
    let last = null;
    canvas.tabIndex = 0;
    canvas.addEventListener("pointerdown", (event) => {
      last = [event.clientX, event.clientY];
      canvas.setPointerCapture(event.pointerId);
    });
    canvas.addEventListener("pointermove", (event) => {
      if (!last) return;
      state.azimuth -= 0.5 * (event.clientX - last[0]);
      state.elevation = Math.min(89, Math.max(-89, state.elevation + 0.5 * (event.clientY - last[1])));
      last = [event.clientX, event.clientY];
      redraw();
    });
    canvas.addEventListener("pointerup", () => { last = null; });
    canvas.addEventListener("wheel", (event) => {
      event.preventDefault();
      state.view = Math.min(20, Math.max(0.2, state.view * Math.exp(0.001 * event.deltaY)));
      redraw();
    }, { passive: false });
    canvas.addEventListener("keydown", (event) => {
      const steps = { ArrowLeft: [5, 0], ArrowRight: [-5, 0], ArrowUp: [0, 5], ArrowDown: [0, -5] };
      if (!(event.key in steps)) return;
      event.preventDefault();
      state.azimuth += steps[event.key][0];
      state.elevation = Math.min(89, Math.max(-89, state.elevation + steps[event.key][1]));
      redraw();
    });
  }

  for (const gl of draw()) gl.finish();
  document.body.dataset.ready = "1";  // the first frame is drawn (tests wait for this)
})();
