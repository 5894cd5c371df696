// The generation pipeline of the page: generator.onnx (onnxruntime-web) -> SRVF re-sampling and
// integration (srvf.js) -> the bundle's decoder as matrix products -> ARKit weights (boxqp.js).
// Data: models/web.json + models/web.bin, written by facemotion_runtime.web_export.
import * as ort from "onnxruntime-web";
import { composeTrack } from "./srvf.js";
import { boxQpSolver } from "./boxqp.js";
import { gaussianNoise } from "./noise.js";

const TYPES = { float64: Float64Array, float32: Float32Array, int32: Int32Array, uint32: Uint32Array };

/** The number of WASM threads the page can use: 1 unless it is cross-origin isolated. */
export function wasmThreads() {
  if (!globalThis.crossOriginIsolated) return 1;
  return Math.max(1, Math.min(4, navigator.hardwareConcurrency || 1));
}

export async function loadModels(base = "models/") {
  const meta = await (await fetch(base + "web.json")).json();
  const blob = await (await fetch(base + "web.bin")).arrayBuffer();
  const a = {};
  for (const [name, { dtype, shape, offset }] of Object.entries(meta.arrays)) {
    a[name] = new TYPES[dtype](blob, offset, shape.reduce((x, y) => x * y, 1));
  }
  ort.env.wasm.wasmPaths = new URL("vendor/ort/", document.baseURI).href;
  ort.env.wasm.numThreads = wasmThreads();
  const options = { executionProviders: ["wasm"] };
  const session = await ort.InferenceSession.create(base + meta.generator, options);
  const decodeSession = await ort.InferenceSession.create(base + meta.decode_graph, options);
  return new Pipeline(meta, a, session, decodeSession);
}

export class Pipeline {
  constructor(meta, arrays, session, decodeSession) {
    this.meta = meta; this.a = arrays; this.session = session; this.decodeSession = decodeSession;
    this.labels = meta.labels;
    this.N = meta.num_vertices;
    this.K = arrays.landmarks.length;
    this.D = 3 * this.K;
    const nl = new Float64Array(this.D);
    arrays.landmarks.forEach((v, i) => { for (let c = 0; c < 3; c++) nl[3 * i + c] = arrays.neutral[3 * v + c]; });
    this.neutralLandmarks = nl;
    this.free = arrays.weights_free;
    this.shapesTensor = new ort.Tensor("float32", arrays.shapes, [52, 3 * this.N]);
    this.neutralTensor = new ort.Tensor("float32", arrays.neutral, [1, 3 * this.N]);
    // the linear kind's landmark fit: dense = c D' + W x (shapes are D', spread is W^T, K x N)
    this.fit = Boolean(meta.landmark_fit);
    if (this.fit) this.spreadTensor = new ort.Tensor("float32", arrays.spread, [this.K, this.N]);
    this.solve = boxQpSolver(arrays.weights_gram, this.free.length, meta.weights_lo, meta.weights_hi);
  }

  labelIds(names) {
    return names.map((n) => {
      const i = this.labels.indexOf(n);
      if (i < 0) throw new Error(`unknown label '${n}'; valid labels: ${this.labels.join(", ")}`);
      return i;
    });
  }

  /** Latent vectors (k x latent) of a seed: numpy's (from web.bin) where exported, else the page's own draw. */
  noise(seed, k) {
    const L = this.meta.latent_dim, m = this.meta;
    if (seed < m.noise_seeds && k <= m.noise_transitions) {
      const off = seed * m.noise_transitions * L;
      return { z: this.a.noise.slice(off, off + k * L), numpy: true };
    }
    return { z: gaussianNoise(seed, k * L), numpy: false };
  }

  async motions(ids, z) {
    const k = ids.length - 1, L = this.meta.latent_dim;
    const feeds = {
      z: new ort.Tensor("float32", Float32Array.from(z), [k, L]),
      start: new ort.Tensor("int64", BigInt64Array.from(ids.slice(0, -1).map(BigInt)), [k]),
      end: new ort.Tensor("int64", BigInt64Array.from(ids.slice(1).map(BigInt)), [k]),
    };
    const out = await this.session.run(feeds);
    const [srvfName, ampName] = this.session.outputNames;
    const srvf = out[srvfName], amp = out[ampName];
    const samples = srvf.dims[1], per = samples * this.D;
    return { srvfs: Array.from({ length: k }, (_, i) => srvf.data.subarray(i * per, (i + 1) * per)),
             amps: Array.from(amp.data), samples };
  }

  /** Per frame: the decoder's coefficients on the 52 shapes and the ARKit weights. */
  decodeFrames(track, T) {
    const { D } = this, S = 52, map = this.a.linear_map, rhs = this.a.weights_rhs, nf = this.free.length;
    const coefficients = new Float32Array(T * S), weights = new Float32Array(T * S);
    const displacements = new Float32Array(T * D), rl = this.a.weights_rhs_landmarks;
    for (let t = 0; t < T; t++) {
      const ld = displacements.subarray(t * D, (t + 1) * D);
      for (let j = 0; j < D; j++) ld[j] = track[t * D + j] - this.neutralLandmarks[j]; // float32, as Python
      let input = ld;
      if (this.meta.decoder === "linear") {
        const c = coefficients.subarray(t * S, (t + 1) * S);
        for (let s = 0; s < S; s++) { let acc = 0; for (let j = 0; j < D; j++) acc += ld[j] * map[j * S + s]; c[s] = acc; }
        if (this.meta.weights_from === "coefficients") input = c;
      }
      const b = new Float64Array(nf), M = input.length;
      for (let f = 0; f < nf; f++) { let acc = 0; for (let r = 0; r < M; r++) acc += input[r] * rhs[r * nf + f]; b[f] = acc; }
      if (this.fit) for (let f = 0; f < nf; f++) { let acc = 0; for (let j = 0; j < D; j++) acc += ld[j] * rl[j * nf + f]; b[f] += acc; }
      const w = this.solve(b);
      for (let f = 0; f < nf; f++) weights[t * S + this.free[f]] = w[f];
      if (this.meta.decoder === "rig") coefficients.set(weights.subarray(t * S, (t + 1) * S), t * S);
    }
    return { coefficients, weights, displacements };
  }

  /** The landmark displacements (T x 68 x 3) one row per coordinate (T x 3 x 68), as decode.onnx reads them. */
  byCoordinate(displacements, T) {
    const K = this.K, out = new Float32Array(T * 3 * K);
    for (let t = 0; t < T; t++) for (let k = 0; k < K; k++) for (let j = 0; j < 3; j++)
      out[(t * 3 + j) * K + k] = displacements[(t * K + k) * 3 + j];
    return out;
  }

  /** Frame vertices (T x N x 3, float32 mm) by decode.onnx: coefficients @ shapes + neutral. */
  async verticesOnnx(coefficients, T, displacements) {
    const feeds = { coefficients: new ort.Tensor("float32", coefficients, [T, 52]),
                    shapes: this.shapesTensor, neutral: this.neutralTensor };
    if (this.fit) {
      feeds.landmarks = new ort.Tensor("float32", this.byCoordinate(displacements, T), [T, 3, this.K]);
      feeds.spread = this.spreadTensor;
    }
    return (await this.decodeSession.run(feeds)).vertices.data;
  }

  /** The same in JavaScript (four frames per pass over a shape). */
  verticesJs(coefficients, T, displacements) {
    const n3 = 3 * this.N, S = 52, shapes = this.a.shapes, neutral = this.a.neutral, B = 4;
    const out = new Float32Array(T * n3), acc = Array.from({ length: B }, () => new Float64Array(n3));
    for (let t0 = 0; t0 < T; t0 += B) {
      const nb = Math.min(B, T - t0);
      for (let b = 0; b < nb; b++) acc[b].fill(0);
      const [a0, a1, a2, a3] = acc;
      for (let s = 0; s < S; s++) {
        const row = shapes.subarray(s * n3, (s + 1) * n3);
        const c = (b) => (b < nb ? coefficients[(t0 + b) * S + s] : 0);
        const c0 = c(0), c1 = c(1), c2 = c(2), c3 = c(3);
        for (let i = 0; i < n3; i++) {
          const r = row[i];
          a0[i] += c0 * r; a1[i] += c1 * r; a2[i] += c2 * r; a3[i] += c3 * r;
        }
      }
      if (this.fit) this.spreadJs(acc, displacements, t0, nb);
      for (let b = 0; b < nb; b++) {
        const o = out.subarray((t0 + b) * n3, (t0 + b + 1) * n3), a = acc[b];
        for (let i = 0; i < n3; i++) o[i] = Math.fround(a[i]) + neutral[i];
      }
    }
    return out;
  }

  /** acc[b] += W x of frame t0 + b (the landmark fit's spread, W = spread^T). */
  spreadJs(acc, displacements, t0, nb) {
    const K = this.K, N = this.N, W = this.a.spread, D = this.D;
    for (let b = 0; b < nb; b++) {
      const a = acc[b], x = displacements.subarray((t0 + b) * D, (t0 + b + 1) * D);
      for (let k = 0; k < K; k++) {
        const row = W.subarray(k * N, (k + 1) * N), x0 = x[3 * k], x1 = x[3 * k + 1], x2 = x[3 * k + 2];
        for (let v = 0; v < N; v++) { const w = row[v]; a[3 * v] += w * x0; a[3 * v + 1] += w * x1; a[3 * v + 2] += w * x2; }
      }
    }
  }

  /** Generate a label sequence: {track (Float64 T x 68 x 3), vertices, coefficients, weights, frames, ms};
   *  decode: "onnx" (decode.onnx in onnxruntime-web, the default) or "js" (the same product in JavaScript). */
  async generate({ labels, frames = this.meta.frames, seed = 0, z = null, decode = "onnx" }) {
    const t0 = performance.now();
    const ids = this.labelIds(labels);
    if (ids.length < 2) throw new Error("give at least two labels (one transition)");
    if (!(frames >= 2)) throw new Error(`frames per transition must be >= 2, got ${frames}`);
    const k = ids.length - 1;
    const drawn = z ? { z, numpy: null } : this.noise(seed, k);
    const m = await this.motions(ids, drawn.z);
    const t1 = performance.now();
    const track = composeTrack({ ...m, ids, labels: this.labels, prototypes: this.a.prototypes,
                                 neutral: this.neutralLandmarks, frames });
    const T = k * (frames - 1) + 1;
    const t2 = performance.now();
    const { coefficients, weights, displacements } = this.decodeFrames(track, T);
    const t3 = performance.now();
    const vertices = decode === "js" ? this.verticesJs(coefficients, T, displacements)
      : await this.verticesOnnx(coefficients, T, displacements);
    const t4 = performance.now();
    const names = labels;
    const frameLabels = [names[0]];
    const half = (frames - 1) / 2;
    for (let i = 0; i < k; i++) for (let t = 1; t < frames; t++) frameLabels.push(t < half ? names[i] : names[i + 1]);
    return { track, vertices, coefficients, weights, T, frames, labels: frameLabels, numpyNoise: drawn.numpy,
             ms: { generator: t1 - t0, srvf: t2 - t1, weights: t3 - t2, vertices: t4 - t3, total: t4 - t0 } };
  }
}
