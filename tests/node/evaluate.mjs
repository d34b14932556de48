// Evaluates invlight's exported lighting with the peers' own code, for tests/test_interop_peers.py.
// Reads a job (JSON) on stdin: {normals: {gltf: [[x, y, z], ...], unity: [...]}, files: {...}};
// prints one JSON object of results. One process serves a whole test module.
import { readFileSync } from 'node:fs';
import { ObjectLoader, Vector3 } from 'three';
import { SphericalHarmonics, SphericalPolynomial } from '@babylonjs/core/Maths/sphericalPolynomial.js';
import { NodeIO } from '@gltf-transform/core';
import { WgslExec, WgslParser } from 'wgsl_reflect/wgsl_reflect.module.js';

const job = JSON.parse(readFileSync(0, 'utf8'));
const out = {};

// three.js: SphericalHarmonics3.getIrradianceAt (src/math/SphericalHarmonics3.js), times the
// probe's intensity as WebGLLights does (state.probe[j].addScaledVector(sh.coefficients[j], intensity)).
function threeIrradiance(probe, normals) {
  const target = new Vector3();
  return normals.map(([x, y, z]) => {
    probe.sh.getIrradianceAt(new Vector3(x, y, z), target);
    return [target.x * probe.intensity, target.y * probe.intensity, target.z * probe.intensity];
  });
}

// Babylon's computeEnvironmentIrradiance, both branches, transcribed from
// Shaders/ShadersInclude/harmonicsFunctions.js, with the uniforms set as
// Materials/materialHelper.functions.js does (vSphericalXX_ZZ = xx - zz, ...).
const v3 = (v) => [v.x, v.y, v.z];
function babylonPolynomialIrradiance(p, normals) {
  return normals.map(([Nx, Ny, Nz]) => [0, 1, 2].map((c) => {
    const g = (v) => v3(v)[c];
    const C1 = g(p.zz), Cx = g(p.x), Cy = g(p.y), Cz = g(p.z);
    const Cxx_zz = g(p.xx) - g(p.zz), Cyy_zz = g(p.yy) - g(p.zz);
    const Cxy = g(p.xy), Cyz = g(p.yz), Czx = g(p.zx);
    const a1 = Cyy_zz * Ny + Cy, a2 = Cyz * Nz + a1;
    const b1 = Czx * Nz + Cx, b2 = Cxy * Ny + b1, b3 = Cxx_zz * Nx + b2;
    const t1 = Cz * Nz + C1, t2 = a2 * Ny + t1, t3 = b3 * Nx + t2;
    return t3;
  }));
}
function babylonHarmonicsIrradiance(h, normals) {
  return normals.map(([x, y, z]) => [0, 1, 2].map((c) => {
    const g = (v) => v3(v)[c];
    return g(h.l00) + g(h.l1_1) * y + g(h.l10) * z + g(h.l11) * x + g(h.l2_2) * (y * x)
      + g(h.l2_1) * (y * z) + g(h.l20) * (3 * z * z - 1) + g(h.l21) * (z * x)
      + g(h.l22) * (x * x - y * y);
  }));
}
const babylonNames = ['l00', 'l1_1', 'l10', 'l11', 'l2_2', 'l2_1', 'l20', 'l21', 'l22'];
const polynomialNames = ['x', 'y', 'z', 'xx', 'yy', 'zz', 'yz', 'zx', 'xy'];

const files = job.files;
if (files.threejs_json) {
  const probe = new ObjectLoader().parse(JSON.parse(readFileSync(files.threejs_json, 'utf8')));
  out.threejs_json = { type: probe.type, irradiance: threeIrradiance(probe, job.normals.gltf) };
}
if (files.threejs_js) {
  const module = await import(files.threejs_js);
  out.threejs_js = { type: module.lightProbe.type, irradiance: threeIrradiance(module.lightProbe, job.normals.gltf) };
}
if (files.babylon) {
  const doc = JSON.parse(readFileSync(files.babylon, 'utf8'));
  const harmonics = SphericalHarmonics.FromArray(babylonNames.map((n) => doc.sphericalHarmonics[n]));
  const fromHarmonics = SphericalPolynomial.FromHarmonics(harmonics);
  const exported = SphericalPolynomial.FromArray(polynomialNames.map((n) => doc.sphericalPolynomial[n]));
  out.babylon = {
    // PBR's default branch (SPHERICAL_HARMONICS): the polynomial's preScaledHarmonics
    prescaled: babylonHarmonicsIrradiance(fromHarmonics.preScaledHarmonics, job.normals.unity),
    exported_prescaled: babylonHarmonicsIrradiance(exported.preScaledHarmonics, job.normals.unity),
    // the other branch: the polynomial itself
    from_harmonics: babylonPolynomialIrradiance(fromHarmonics, job.normals.unity),
    exported_polynomial: babylonPolynomialIrradiance(exported, job.normals.unity),
  };
}
for (const key of ['gltf', 'glb']) {
  if (!files[key]) continue;
  const io = new NodeIO();
  const document = await io.readAsJSON(files[key]);
  const json = document.json;
  const light = json.extensions.EXT_lights_image_based.lights[json.scenes[json.scene ?? 0].extensions.EXT_lights_image_based.light];
  // Babylon's loader (loaders glTF/2.0/Extensions/EXT_lights_image_based.ts):
  // FromArray, scaleInPlace(intensity), convertIrradianceToLambertianRadiance, FromHarmonics.
  const sh = SphericalHarmonics.FromArray(light.irradianceCoefficients);
  sh.scaleInPlace(light.intensity);
  sh.convertIrradianceToLambertianRadiance();
  const polynomial = SphericalPolynomial.FromHarmonics(sh);
  out[key] = {
    asset: json.asset, extensionsUsed: json.extensionsUsed,
    irradianceCoefficients: light.irradianceCoefficients,
    babylon_loader: babylonHarmonicsIrradiance(polynomial.preScaledHarmonics, job.normals.gltf),
    babylon_loader_polynomial: babylonPolynomialIrradiance(polynomial, job.normals.gltf),
  };
}
if (files.wgsl) {
  // wgsl_reflect parses the source and runs it on the CPU as a compute dispatch would
  const kernel = `
@group(0) @binding(0) var<storage, read> invlight_normals: array<vec4<f32>>;
@group(0) @binding(1) var<storage, read_write> invlight_result: array<vec4<f32>>;
@compute @workgroup_size(1) fn invlight_test(@builtin(global_invocation_id) id: vec3<u32>) {
  invlight_result[id.x] = vec4<f32>(invlight_irradiance(invlight_normals[id.x].xyz), 0.0);
}`;
  const normals = job.normals.gltf;
  const input = new Float32Array(normals.flatMap(([x, y, z]) => [x, y, z, 0]));
  const result = new Float32Array(4 * normals.length);
  const exec = new WgslExec(new WgslParser().parse(readFileSync(files.wgsl, 'utf8') + kernel));
  exec.dispatchWorkgroups('invlight_test', normals.length, { 0: { 0: input, 1: result } });
  out.wgsl = normals.map((_, i) => [result[4 * i], result[4 * i + 1], result[4 * i + 2]]);
}
process.stdout.write(JSON.stringify(out));
