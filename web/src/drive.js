// Drive a user's ARKit-rigged glTF: every mesh whose morph target names are ARKit names
// (case-insensitive, with or without a prefix such as "blendShape1.") follows the generated weights.
import { GLTFLoader } from "three/addons/loaders/GLTFLoader.js";

function arkitKey(name) {
  const tail = name.split(/[.:|]/).pop();
  return tail.replace(/_/g, "").toLowerCase();
}

/** Load a .glb/.gltf ArrayBuffer: {scene, targets: [{mesh, pairs: [[morphIndex, arkitIndex]...]}], matched}. */
export async function loadCharacter(buffer, arkitNames) {
  const gltf = await new GLTFLoader().parseAsync(buffer, "");
  const index = new Map(arkitNames.map((n, i) => [arkitKey(n), i]));
  const targets = [];
  const matched = new Set();
  gltf.scene.traverse((o) => {
    if (!o.isMesh || !o.morphTargetDictionary) return;
    const pairs = [];
    for (const [name, m] of Object.entries(o.morphTargetDictionary)) {
      const a = index.get(arkitKey(name));
      if (a !== undefined) { pairs.push([m, a]); matched.add(a); }
    }
    if (pairs.length) targets.push({ mesh: o, pairs });
  });
  if (!targets.length) throw new Error("this glTF has no ARKit morph targets (eyeBlinkLeft, jawOpen, ...)");
  return { scene: gltf.scene, targets, matched: matched.size };
}

/** Set a character's morph influences to frame t of weights (T x 52). */
export function driveCharacter(character, weights, t) {
  for (const { mesh, pairs } of character.targets) {
    for (const [m, a] of pairs) mesh.morphTargetInfluences[m] = weights[t * 52 + a];
  }
}
