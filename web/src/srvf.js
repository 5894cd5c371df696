// The SRVF re-sampling and integration of facemotion_runtime (srvf.py, motion.py, normalise.py,
// compose.py), ported to JavaScript: the one sanctioned second copy of that maths, kept small.
// tests/test_web_page.py checks it against the numpy runtime (landmark tracks within 1e-4 mm).
//
// A track is a Float64Array of T frames of D = 3k numbers (k landmarks, frame-major); a SRVF has
// n = T - 1 samples of D numbers. Conventions and formulas: see srvf.py (rectangle rule, ||q||^2 = length).

const TINY_NORM = 1e-300; // srvf._TINY
const TINY_SCALE = 1e-12; // normalise._TINY

/** Centre (3) and Frobenius scale of one configuration (k*3), as normalise.normalise. */
export function normaliseConfig(x) {
  const k = x.length / 3;
  const c = [0, 0, 0];
  for (let i = 0; i < k; i++) for (let a = 0; a < 3; a++) c[a] += x[3 * i + a];
  for (let a = 0; a < 3; a++) c[a] /= k;
  let ss = 0;
  for (let i = 0; i < k; i++) for (let a = 0; a < 3; a++) { const d = x[3 * i + a] - c[a]; ss += d * d; }
  const s = Math.sqrt(ss);
  return { centre: c, scale: s > TINY_SCALE ? s : 1.0 };
}

/** Sum of squares / n over a whole SRVF: the curve length (srvf.curve_length, sphere.inner(q, q)). */
export function curveLength(q, n) {
  let ss = 0;
  for (let i = 0; i < q.length; i++) ss += q[i] * q[i];
  return ss / n;
}

/** q scaled onto the unit Hilbert sphere (sphere.normalise_point). */
export function normalisePoint(q, n) {
  const norm = Math.sqrt(Math.max(curveLength(q, n), 0));
  const out = new Float64Array(q.length);
  for (let i = 0; i < q.length; i++) out[i] = q[i] / norm;
  return out;
}

/** A unit SRVF and an amplitude joined into a SRVF (srvf.from_unit). */
export function fromUnit(unit, amplitude) {
  const r = Math.sqrt(amplitude);
  const out = new Float64Array(unit.length);
  for (let i = 0; i < unit.length; i++) out[i] = unit[i] * r;
  return out;
}

/** Split a SRVF into (unit SRVF, amplitude) (srvf.to_unit). */
export function toUnit(q, n) {
  const length = curveLength(q, n);
  const norm = Math.sqrt(length);
  const unit = new Float64Array(q.length);
  if (norm > TINY_NORM) for (let i = 0; i < q.length; i++) unit[i] = q[i] / norm;
  return { unit, amplitude: length };
}

function frameNorm(x, off, D) {
  let ss = 0;
  for (let j = 0; j < D; j++) ss += x[off + j] * x[off + j];
  return Math.sqrt(ss);
}

/** Integrate a SRVF (n x D) from start (D): a track of n+1 frames (srvf.curve_from_srvf, eq. 7). */
export function curveFromSrvf(q, n, D, start) {
  const out = new Float64Array((n + 1) * D);
  for (let j = 0; j < D; j++) out[j] = start[j];
  for (let i = 0; i < n; i++) {
    const f = frameNorm(q, i * D, D) / n;
    for (let j = 0; j < D; j++) out[(i + 1) * D + j] = out[i * D + j] + f * q[i * D + j];
  }
  return out;
}

/** SRVF (T-1 x D) of a track (T x D) (srvf.srvf). */
export function srvfOf(track, T, D) {
  const n = T - 1;
  const q = new Float64Array(n * D);
  const v = new Float64Array(D);
  for (let i = 0; i < n; i++) {
    for (let j = 0; j < D; j++) v[j] = (track[(i + 1) * D + j] - track[i * D + j]) * n;
    const root = Math.sqrt(frameNorm(v, 0, D));
    if (root > 0) for (let j = 0; j < D; j++) q[i * D + j] = v[j] / root;
  }
  return q;
}

/** A track (T x D) re-sampled to `frames` frames, linearly in time (srvf.resample_track). */
export function resampleTrack(track, T, D, frames) {
  const out = new Float64Array(frames * D);
  const step = (T - 1) / (frames - 1);
  for (let f = 0; f < frames; f++) {
    const pos = f === frames - 1 ? T - 1 : f * step; // numpy.linspace: i * step, the last exactly the stop
    const lo = Math.min(Math.floor(pos), T - 2);
    const w = pos - lo;
    for (let j = 0; j < D; j++) out[f * D + j] = track[lo * D + j] * (1 - w) + track[(lo + 1) * D + j] * w;
  }
  return out;
}

/** A SRVF (n x D) re-sampled to `samples` samples (srvf.resample_srvf). */
export function resampleSrvf(q, n, D, samples) {
  const curve = curveFromSrvf(q, n, D, new Float64Array(D));
  return srvfOf(resampleTrack(curve, n + 1, D, samples + 1), samples + 1, D);
}

/** Play (unit, amplitude) from `start` in the normalised frame of `reference` (motion.landmark_track). */
export function landmarkTrack(unit, amplitude, n, D, start, reference) {
  const { centre, scale } = normaliseConfig(reference);
  const local0 = new Float64Array(D);
  for (let j = 0; j < D; j++) local0[j] = (start[j] - centre[j % 3]) / scale;
  const local = curveFromSrvf(fromUnit(unit, amplitude), n, D, local0);
  for (let j = 0; j < local.length; j++) local[j] = local[j] * scale + centre[j % 3];
  return local;
}

/**
 * The landmark track of a label sequence from the generator's outputs (compose.compose for one sample).
 * srvfs[i]: transition i's generator SRVF (samples x D, any float array), amps[i] its amplitude;
 * ids: label ids; returns a Float64Array of (k*(frames-1)+1) x D mm.
 */
export function composeTrack({ srvfs, amps, samples, ids, labels, prototypes, neutral, frames, anchorNeutral = true,
                               anchorApex = true }) {
  const D = neutral.length;
  const k = ids.length - 1;
  const { scale } = normaliseConfig(neutral);
  // compose.start_landmarks: the neutral, or the label's prototype apex on this face
  const apexOf = (id) => (labels[id] === "neutral" ? Float64Array.from(neutral)
    : Float64Array.from(neutral, (v, j) => v + prototypes[id * D + j] * scale));
  let cur = apexOf(ids[0]);
  const total = k * (frames - 1) + 1;
  const out = new Float64Array(total * D);
  out.set(cur, 0);
  for (let i = 0; i < k; i++) {
    const unit0 = normalisePoint(srvfs[i], samples);
    let q = fromUnit(unit0, Math.max(amps[i], 0));
    let n = samples;
    if (frames - 1 !== samples) { q = resampleSrvf(q, samples, D, frames - 1); n = frames - 1; }
    const { unit, amplitude } = toUnit(q, n);
    const track = landmarkTrack(unit, amplitude, n, D, cur, neutral);
    if (anchorApex) { // compose.apex_correction: the start's offset from its label's apex, removed linearly
      const apex = apexOf(ids[i]), off = new Float64Array(D);
      for (let j = 0; j < D; j++) off[j] = apex[j] - track[j];
      for (let f = 0; f < frames; f++) {
        const r = f === frames - 1 ? 1 : f * (1 / (frames - 1)); // numpy.linspace(0, 1, frames)
        for (let j = 0; j < D; j++) track[f * D + j] += r * off[j];
      }
    }
    if (anchorNeutral && labels[ids[i + 1]] === "neutral") {
      const last = (frames - 1) * D;
      const off = new Float64Array(D);
      for (let j = 0; j < D; j++) off[j] = neutral[j] - track[last + j];
      for (let f = 0; f < frames; f++) {
        const r = f === frames - 1 ? 1 : f * (1 / (frames - 1)); // numpy.linspace(0, 1, frames)
        for (let j = 0; j < D; j++) track[f * D + j] += r * off[j];
      }
    }
    out.set(track.subarray(D), (1 + i * (frames - 1)) * D);
    cur = track.slice((frames - 1) * D);
  }
  return out;
}
