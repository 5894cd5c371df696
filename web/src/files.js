// Downloads of the page: the ARKit weights as the runtime's JSON and Live Link Face CSV
// (facemotion_runtime.arkit_files layouts: names, columns and order come from web.json), and a GLB of
// the face with its 52 ARKit shapes as morph targets, played by the decoder's coefficients.
import * as THREE from "three";
import { GLTFExporter } from "three/addons/exporters/GLTFExporter.js";

/** facemotion ARKit JSON text of weights (T x 52). */
export function arkitJson(meta, weights, T, fps, labels) {
  const rows = [];
  for (let t = 0; t < T; t++) {
    rows.push("[" + Array.from(weights.subarray(t * 52, (t + 1) * 52), (x) => String(Number(x.toPrecision(7)))).join(",") + "]");
  }
  const head = JSON.stringify({ format: "facemotion-arkit", version: 1, fps, names: meta.arkit_names }).slice(0, -1);
  return `${head}, "weights": [\n${rows.join(",\n")}\n], "labels": ${JSON.stringify(labels)}, "num_frames": ${T}}\n`;
}

function pad(n, w) { return String(n).padStart(w, "0"); }

/** Live Link Face timecodes HH:MM:SS:FF.mmm of T frames at fps (arkit_files.llf_timecodes). */
export function llfTimecodes(T, fps) {
  const rate = fps <= 30 ? 30 : 60, out = [];
  for (let i = 0; i < T; i++) {
    const milli = Math.round((i / fps) * rate * 1000);
    const whole = Math.floor(milli / 1000), sub = milli % 1000;
    const seconds = Math.floor(whole / rate), ff = whole % rate;
    const hh = Math.floor(seconds / 3600), mm = Math.floor((seconds % 3600) / 60), ss = seconds % 60;
    out.push(`${pad(hh, 2)}:${pad(mm, 2)}:${pad(ss, 2)}:${pad(ff, 2)}.${pad(sub, 3)}`);
  }
  return out;
}

/** Live Link Face take CSV text of weights (T x 52). */
export function arkitCsv(meta, arrays, weights, T, fps) {
  const cols = meta.llf_columns, rotations = cols.length - 2 - 52, order = arrays.llf_to_arkit;
  const codes = llfTimecodes(T, fps), lines = [cols.join(",")];
  for (let t = 0; t < T; t++) {
    const vals = Array.from(order, (a) => weights[t * 52 + a].toFixed(8));
    lines.push(`${codes[t]},${52 + rotations},${vals.join(",")}${",0".repeat(rotations)}`);
  }
  return lines.join("\n") + "\n";
}

const MM = 1e-3; // glTF is in metres, the models in mm

/** A GLB (ArrayBuffer, metres): the face, its 52 ARKit shapes as morph targets, an animation of
 *  `coefficients` (one key per frame plus a key at T / fps holding the last frame, as the runtime's .glb). */
export async function faceGlb(meta, arrays, result, T, fps) {
  const n3 = 3 * meta.num_vertices;
  // an ARKit-rigged face: with a landmark fit (linear kind) the frames are not in the span of the 52 shapes,
  // so the GLB carries the ARKit shapes driven by the ARKit weights (as `facemotion generate --format arkit-glb`);
  // otherwise the decoder's own 52 shapes and coefficients, which replay the page's frames exactly
  const fit = Boolean(meta.landmark_fit);
  const shapes = fit ? arrays.arkit_shapes : arrays.shapes, coefficients = fit ? result.weights : result.coefficients;
  const metres = (a) => Float32Array.from(a, (x) => x * MM);
  const geometry = new THREE.BufferGeometry();
  geometry.setAttribute("position", new THREE.BufferAttribute(metres(arrays.neutral), 3));
  geometry.setIndex(new THREE.BufferAttribute(Uint32Array.from(arrays.faces), 1));
  geometry.morphAttributes.position = meta.arkit_names.map(
    (_, s) => new THREE.BufferAttribute(metres(shapes.subarray(s * n3, (s + 1) * n3)), 3));
  geometry.morphTargetsRelative = true;
  geometry.computeVertexNormals();
  const mesh = new THREE.Mesh(geometry, new THREE.MeshStandardMaterial({ color: 0xd9b8a3 }));
  mesh.name = "face";
  mesh.updateMorphTargets();
  mesh.morphTargetDictionary = Object.fromEntries(meta.arkit_names.map((n, i) => [n, i]));
  const times = Float32Array.from({ length: T + 1 }, (_, t) => t / fps);
  const values = new Float32Array((T + 1) * 52);
  values.set(coefficients.subarray(0, T * 52));
  values.set(coefficients.subarray((T - 1) * 52, T * 52), T * 52);
  const track = new THREE.NumberKeyframeTrack("face.morphTargetInfluences", times, values);
  const clip = new THREE.AnimationClip("facemotion", -1, [track]);
  const scene = new THREE.Scene();
  scene.add(mesh);
  return new GLTFExporter().parseAsync(scene, { binary: true, animations: [clip] });
}

/** Offer `data` (string or ArrayBuffer) as a download named `name`. */
export function download(data, name, type) {
  const url = URL.createObjectURL(new Blob([data], { type }));
  const a = document.createElement("a");
  a.href = url; a.download = name;
  document.body.appendChild(a); a.click(); a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}
