// ARKit weights in the page: the box-constrained normal equations of facemotion_runtime.arkit_solve
// (min 1/2 w'Gw - c'w, lo <= w <= hi), solved per frame by the same primal-dual active-set method,
// with projected gradient (FISTA) for a frame whose sets do not settle. G, the right-hand-side map and
// the free unknowns come from web.json (web_export.py); tests/test_web_page.py compares the weights.

const MAX_ACTIVE_SET_ITERS = 25;
const FISTA_ITERS = 3000;
const KKT_TOL = 1e-7;

/** Solve A x = b in place-free form (A: s x s row-major Float64Array), Gaussian elimination with pivoting. */
function solve(A, b, s) {
  const M = Float64Array.from(A), x = Float64Array.from(b);
  for (let c = 0; c < s; c++) {
    let p = c;
    for (let r = c + 1; r < s; r++) if (Math.abs(M[r * s + c]) > Math.abs(M[p * s + c])) p = r;
    if (p !== c) {
      for (let j = 0; j < s; j++) { const t = M[c * s + j]; M[c * s + j] = M[p * s + j]; M[p * s + j] = t; }
      const t = x[c]; x[c] = x[p]; x[p] = t;
    }
    const d = M[c * s + c];
    for (let r = c + 1; r < s; r++) {
      const f = M[r * s + c] / d;
      if (f === 0) continue;
      for (let j = c; j < s; j++) M[r * s + j] -= f * M[c * s + j];
      x[r] -= f * x[c];
    }
  }
  for (let r = s - 1; r >= 0; r--) {
    let acc = x[r];
    for (let j = r + 1; j < s; j++) acc -= M[r * s + j] * x[j];
    x[r] = acc / M[r * s + r];
  }
  return x;
}

function gradient(G, u, c, s) {
  const g = new Float64Array(s);
  for (let i = 0; i < s; i++) { let acc = -c[i]; for (let j = 0; j < s; j++) acc += u[j] * G[j * s + i]; g[i] = acc; }
  return g;
}

function largestEigenvalue(G, s) { // power iteration (G is SPD)
  let v = new Float64Array(s).fill(1 / Math.sqrt(s)), lam = 0;
  for (let it = 0; it < 500; it++) {
    const w = gradient(G, v, new Float64Array(s), s);
    const nrm = Math.hypot(...w);
    if (!(nrm > 0)) return 0;
    if (Math.abs(nrm - lam) <= 1e-12 * nrm) return nrm;
    lam = nrm; v = w.map((x) => x / nrm);
  }
  return lam * 1.01;
}

function fista(G, c, w, lo, hi, s, iters, lmax) {
  const step = 1 / Math.max(lmax, 1e-300), clip = (x, i) => Math.min(Math.max(x, lo[i]), hi[i]);
  let y = Float64Array.from(w), t = 1;
  for (let it = 0; it < iters; it++) {
    const g = gradient(G, y, c, s);
    const next = y.map((yi, i) => clip(yi - step * g[i], i));
    const tn = 0.5 * (1 + Math.sqrt(1 + 4 * t * t));
    y = next.map((x, i) => x + ((t - 1) / tn) * (x - w[i]));
    w = next; t = tn;
  }
  return w;
}

/** A solver of one bundle's system: gram (s x s), lo/hi bounds; solve(c (s)) -> w (s) in the box. */
export function boxQpSolver(gram, s, lo, hi) {
  const scale = new Float64Array(s);
  for (let i = 0; i < s; i++) scale[i] = Math.sqrt(Math.max(gram[i * s + i], 1e-300));
  const G = new Float64Array(s * s);
  for (let i = 0; i < s; i++) for (let j = 0; j < s; j++) G[i * s + j] = gram[i * s + j] / scale[i] / scale[j];
  const loS = scale.map((x) => lo * x), hiS = scale.map((x) => hi * x);
  let lmax = null;
  return function solveFrame(cRaw) {
    const c = cRaw.map((x, i) => x / scale[i]);
    let u = solve(G, c, s);
    let lower = null, upper = null;
    for (let it = 0; it < MAX_ACTIVE_SET_ITERS; it++) {
      const g = gradient(G, u, c, s);
      const nl = new Uint8Array(s), nu = new Uint8Array(s);
      for (let i = 0; i < s; i++) { const guess = u[i] - g[i]; nl[i] = guess <= loS[i]; nu[i] = guess >= hiS[i] && !nl[i]; }
      if (it && nl.every((x, i) => x === lower[i]) && nu.every((x, i) => x === upper[i])) break;
      lower = nl; upper = nu;
      const M = new Float64Array(s * s), rhs = new Float64Array(s);
      const bound = new Float64Array(s);
      for (let i = 0; i < s; i++) bound[i] = nl[i] ? loS[i] : nu[i] ? hiS[i] : 0;
      for (let i = 0; i < s; i++) {
        const fixed = nl[i] || nu[i];
        if (fixed) { M[i * s + i] = 1; rhs[i] = bound[i]; continue; }
        let acc = c[i];
        for (let j = 0; j < s; j++) {
          if (nl[j] || nu[j]) acc -= bound[j] * G[j * s + i]; else M[i * s + j] = G[i * s + j];
        }
        rhs[i] = acc;
      }
      u = solve(M, rhs, s);
    }
    u = u.map((x, i) => Math.min(Math.max(x, loS[i]), hiS[i]));
    const g = gradient(G, u, c, s);
    let viol = 0, cmax = 0;
    for (let i = 0; i < s; i++) {
      viol = Math.max(viol, Math.abs(u[i] - Math.min(Math.max(u[i] - g[i], loS[i]), hiS[i])));
      cmax = Math.max(cmax, Math.abs(c[i]));
    }
    if (viol > KKT_TOL * (1 + cmax)) {
      if (lmax === null) lmax = largestEigenvalue(G, s);
      u = fista(G, c, u, loS, hiS, s, FISTA_ITERS, lmax);
    }
    return u.map((x, i) => x / scale[i]);
  };
}
