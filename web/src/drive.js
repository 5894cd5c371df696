// Drive a user's ARKit-rigged glTF: every morph target whose name is an ARKit name in one of the usual
// spellings follows the generated weights. The name matching is facemotion_runtime.retarget's
// (arkit_key / match_target: "eyeBlinkLeft", "blendShape1.eyeBlink_L", "EyeBlink.L", "mouthSmile" = the
// mean of both sides...), ported so that the page drives the same targets as `facemotion retarget`;
// tests/test_web_page.py checks the two agree on a test character.
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";

const NAMESPACE = /[.:|/\\]/;
const SIDE = /(?:[_.\-\s](?<sep>l|r|left|right)|(?<camel>Left|Right|(?<=[a-z])[LR]))$/i;
const SIDES = new Map([["l", "left"], ["left", "left"], ["r", "right"], ["right", "right"]]);
const NOT_BILATERAL = new Set(["mouth", "jaw"]);

/** [base, side] of a target name (retarget.arkit_key). */
export function arkitKey(name) {
  const parts = name.trim().split(NAMESPACE);
  let tail = parts[parts.length - 1];
  if (parts.length > 1 && SIDES.has(tail.toLowerCase())) tail = parts[parts.length - 2] + "_" + tail;
  let side = null;
  const m = SIDE.exec(tail);
  if (m) {
    const camel = m.groups.camel;
    let token = (m.groups.sep ?? camel).toLowerCase();
    if (camel !== undefined && token.length === 1 && camel !== camel.toUpperCase()) token = "";
    if (SIDES.has(token)) { side = SIDES.get(token); tail = tail.slice(0, m.index); }
  }
  let base = tail.toLowerCase().replace(/[^a-z0-9]/g, "");
  if (base.startsWith("arkit") && base.length > 5) base = base.slice(5);
  return [base, side];
}

/** A matcher name -> ARKit indices whose mean weight drives that target (retarget.match_target). */
export function targetMatcher(arkitNames) {
  const table = new Map(arkitNames.map((n, i) => [arkitKey(n).join("|"), i]));
  return (name) => {
    const [base, side] = arkitKey(name), key = (s) => `${base}|${s ?? ""}`;
    const get = (s) => table.get(s === null ? `${base}|` : key(s));
    if (get(side) !== undefined) return [get(side)];
    if (side !== null && get(null) !== undefined) return [get(null)];
    if (side === null && !NOT_BILATERAL.has(base) && get("left") !== undefined && get("right") !== undefined) {
      return [get("left"), get("right")];
    }
    return [];
  };
}

/** Load a .glb/.gltf ArrayBuffer: {scene, targets: [{mesh, pairs: [[morphIndex, [arkitIndex...]]...]}], matched}. */
export async function loadCharacter(buffer, arkitNames) {
  const gltf = await new GLTFLoader().parseAsync(buffer, "");
  const match = targetMatcher(arkitNames);
  const targets = [], matched = new Set();
  gltf.scene.traverse((o) => {
    if (!o.isMesh || !o.morphTargetDictionary) return;
    const pairs = [];
    for (const [name, m] of Object.entries(o.morphTargetDictionary)) {
      const idx = match(name);
      if (idx.length) { pairs.push([m, idx]); idx.forEach((a) => matched.add(a)); }
    }
    if (pairs.length) targets.push({ mesh: o, pairs });
  });
  if (!targets.length) throw new Error("this glTF has no ARKit morph targets (eyeBlinkLeft, jawOpen, ...)");
  return { scene: gltf.scene, targets, matched: matched.size };
}

/** Set a character's morph influences to frame t of weights (T x 52). */
export function driveCharacter(character, weights, t) {
  for (const { mesh, pairs } of character.targets) {
    for (const [m, idx] of pairs) {
      let acc = 0;
      for (const a of idx) acc += weights[t * 52 + a];
      mesh.morphTargetInfluences[m] = acc / idx.length;
    }
  }
}
