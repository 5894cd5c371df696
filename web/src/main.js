// The page: controls, the three.js view, playback, downloads, a user's avatar; `window.facemotion` is
// the handle the tests (tests/test_web_page.py through web/test/drive_page.mjs) use.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";
import { loadModels, wasmThreads } from "./pipeline.js";
import { arkitCsv, arkitJson, download, faceGlb } from "./files.js";
import { driveCharacter, loadCharacter } from "./drive.js";
import { composeTrack } from "./srvf.js";

const FPS = 30;
const $ = (id) => document.getElementById(id);
const state = { result: null, frame: 0, playing: false, character: null, last: 0 };

// ----------------------------------------------------------------------------------------- view
const canvas = $("view");
const renderer = new THREE.WebGLRenderer({ canvas, antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(Math.min(2, window.devicePixelRatio || 1));
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x1e2124);
const camera = new THREE.PerspectiveCamera(30, 1, 1, 5000);
const controls = new OrbitControls(camera, canvas);
scene.add(new THREE.HemisphereLight(0xffffff, 0x404040, 1.6));
const key = new THREE.DirectionalLight(0xffffff, 2.0);
key.position.set(200, 300, 600);
scene.add(key);
let face = null;

function resize() {
  const w = canvas.clientWidth || 640, h = canvas.clientHeight || 480;
  renderer.setSize(w, h, false);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
}
window.addEventListener("resize", () => { resize(); render(); });

function render() { renderer.render(scene, camera); }

function buildFace(p) {
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.BufferAttribute(Float32Array.from(p.a.neutral), 3));
  geometry.setIndex(new THREE.BufferAttribute(Uint32Array.from(p.a.faces), 1));
  geometry.computeVertexNormals();
  face = new THREE.Mesh(geometry, new THREE.MeshStandardMaterial({ color: 0xd9b8a3, roughness: 0.6 }));
  scene.add(face);
  const lm = p.neutralLandmarks, c = [0, 1, 2].map((a) => lm.filter((_, i) => i % 3 === a).reduce((x, y) => x + y) / p.K);
  controls.target.set(c[0], c[1], c[2]);
  camera.position.set(c[0], c[1] + 20, c[2] + 640);
  controls.update();
}

// ----------------------------------------------------------------------------------------- frames
function setFrame(t) {
  const r = state.result;
  if (!r) return;
  t = Math.max(0, Math.min(r.T - 1, Math.round(t)));
  state.frame = t;
  const n3 = 3 * pipeline.N, pos = face.geometry.attributes.position;
  pos.array.set(r.vertices.subarray(t * n3, (t + 1) * n3));
  pos.needsUpdate = true;
  face.geometry.computeVertexNormals();
  if (state.character) driveCharacter(state.character, r.weights, t);
  $("scrub").value = String(t);
  $("frame").textContent = `${t + 1}/${r.T} ${r.labels[t]}`;
  render();
}

function loop(now) {
  if (state.playing && state.result) {
    if (now - state.last >= 1000 / FPS) {
      state.last = now;
      setFrame((state.frame + 1) % state.result.T);
    }
  }
  requestAnimationFrame(loop);
}

// ----------------------------------------------------------------------------------------- actions
function sequence() { return $("sequence").value.split(",").map((s) => s.trim()).filter(Boolean); }

async function generate(opts = {}) {
  const labels = opts.labels || sequence();
  const frames = opts.frames || parseInt($("frames").value, 10);
  const seed = opts.seed ?? parseInt($("seed").value, 10);
  $("sequence").value = labels.join(",");
  $("frames").value = String(frames);
  const r = await pipeline.generate({ labels, frames, seed, z: opts.z || null });
  state.result = r;
  for (const id of ["play", "scrub", "glb", "csv", "json"]) $(id).disabled = false;
  $("scrub").max = String(r.T - 1);
  $("status").textContent = `${r.T} frames in ${r.ms.total.toFixed(0)} ms (generator ${r.ms.generator.toFixed(0)}, ` +
    `SRVF ${r.ms.srvf.toFixed(1)}, ARKit weights ${r.ms.weights.toFixed(0)}, dense frames ${r.ms.vertices.toFixed(0)} ms)` +
    (r.numpyNoise === false ? "; this seed's noise is the page's own (Python's seeds 0-63 match)" : "");
  setFrame(0);
  return r;
}

async function onCharacter(file) {
  const ch = await loadCharacter(await file.arrayBuffer(), pipeline.meta.arkit_names);
  if (state.character) scene.remove(state.character.scene);
  const box = new THREE.Box3().setFromObject(ch.scene), size = box.getSize(new THREE.Vector3());
  const s = 250 / Math.max(size.x, size.y, size.z, 1e-9);
  ch.scene.scale.setScalar(s);
  const centre = box.getCenter(new THREE.Vector3()).multiplyScalar(s);
  ch.scene.position.set(260 - centre.x, controls.target.y - centre.y, controls.target.z - centre.z);
  scene.add(ch.scene);
  state.character = ch;
  $("status").textContent = `avatar: ${ch.matched} ARKit shapes on ${ch.targets.length} mesh(es)`;
  controls.target.x = 130; camera.position.x = 130; camera.position.z += 250; controls.update();
  setFrame(state.frame);
  return ch;
}

function wire() {
  for (const l of pipeline.labels) $("label").add(new Option(l, l));
  $("add").onclick = () => { const s = sequence(); s.push($("label").value); $("sequence").value = s.join(","); };
  $("clear").onclick = () => { $("sequence").value = ""; };
  $("generate").onclick = () => generate().catch((e) => { $("status").textContent = e.message; });
  $("play").onclick = () => { state.playing = !state.playing; $("play").textContent = state.playing ? "Pause" : "Play"; };
  $("scrub").oninput = (e) => { state.playing = false; $("play").textContent = "Play"; setFrame(+e.target.value); };
  const r = () => state.result;
  $("csv").onclick = () => download(arkitCsv(pipeline.meta, pipeline.a, r().weights, r().T, FPS), "facemotion.csv", "text/csv");
  $("json").onclick = () => download(arkitJson(pipeline.meta, r().weights, r().T, FPS, r().labels), "facemotion.json", "application/json");
  $("glb").onclick = async () => download(await faceGlb(pipeline.meta, pipeline.a, r(), r().T, FPS), "facemotion.glb", "model/gltf-binary");
  $("character").onchange = (e) => e.target.files[0] && onCharacter(e.target.files[0]).catch((err) => { $("status").textContent = err.message; });
  $("generate").disabled = false;
}

// ----------------------------------------------------------------------------------------- start
let pipeline = null;
function b64(typed) { // typed array -> base64 of its bytes (for the tests)
  const bytes = new Uint8Array(typed.buffer, typed.byteOffset, typed.byteLength);
  let s = "";
  for (let i = 0; i < bytes.length; i += 0x8000) s += String.fromCharCode.apply(null, bytes.subarray(i, i + 0x8000));
  return btoa(s);
}

const ready = (async () => {
  resize();
  pipeline = await loadModels();
  buildFace(pipeline);
  wire();
  const threads = wasmThreads();
  $("threads").textContent = globalThis.crossOriginIsolated
    ? `cross-origin isolated: onnxruntime-web on ${threads} WASM threads`
    : "not cross-origin isolated: onnxruntime-web runs on a single thread";
  $("status").textContent = `models loaded (decoder: ${pipeline.meta.decoder}, ${pipeline.labels.length} labels)`;
  render();
  requestAnimationFrame(loop);
  return pipeline;
})();

window.facemotion = {
  ready, generate, setFrame, b64, onCharacter,
  get pipeline() { return pipeline; }, get result() { return state.result; }, get character() { return state.character; },
  files: { arkitCsv, arkitJson, faceGlb }, composeTrack,
};
ready.catch((e) => { $("status").textContent = `could not start: ${e.message}`; console.error(e); });
