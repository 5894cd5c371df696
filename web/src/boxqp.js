// ARKit weights in the page: the box-constrained normal equations of facemotion_runtime.arkit_solve
// (min 1/2 w'Gw - c'w, lo <= w <= hi), solved per frame by the same primal-dual active-set method,
// with projected gradient (FISTA) for a frame whose sets do not settle. G, the right-hand-side map and
// the free unknowns come from web.json (web_export.py); tests/test_web_page.py compares the weights.

const MAX_ACTIVE_SET_ITERS = 25;
const FISTA_ITERS = 3000;
const KKT_TOL = 1e-7;

/** Cholesky factor L (lower, row-major m x m) of the SPD matrix A, in place in a copy. */
function cholesky(A, m) {
  const L = new Float64Array(m * m);
  for (let i = 0; i < m; i++) {
    for (let j = 0; j <= i; j++) {
      let acc = A[i * m + j];
      for (let k = 0; k < j; k++) acc -= L[i * m + k] * L[j * m + k];
      L[i * m + j] = i === j ? Math.sqrt(Math.max(acc, 1e-300)) : acc / L[j * m + j];
    }
  }
  return L;
}

/** Solve L L' x = b (L from cholesky). */
function cholSolve(L, b, m) {
  const x = Float64Array.from(b);
  for (let i = 0; i < m; i++) { let acc = x[i]; for (let k = 0; k < i; k++) acc -= L[i * m + k] * x[k]; x[i] = acc / L[i * m + i]; }
  for (let i = m - 1; i >= 0; i--) { let acc = x[i]; for (let k = i + 1; k < m; k++) acc -= L[k * m + i] * x[k]; x[i] = acc / L[i * m + i]; }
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
  const full = cholesky(G, s); // the unconstrained start of every frame
  return function solveFrame(cRaw) {
    const c = cRaw.map((x, i) => x / scale[i]);
    let u = cholSolve(full, c, s);
    let lower = null, upper = null;
    for (let it = 0; it < MAX_ACTIVE_SET_ITERS; it++) {
      const g = gradient(G, u, c, s);
      const nl = new Uint8Array(s), nu = new Uint8Array(s);
      for (let i = 0; i < s; i++) { const guess = u[i] - g[i]; nl[i] = guess <= loS[i]; nu[i] = guess >= hiS[i] && !nl[i]; }
      if (it && nl.every((x, i) => x === lower[i]) && nu.every((x, i) => x === upper[i])) break;
      lower = nl; upper = nu;
      // free unknowns: G_FF u_F = c_F - G_FA u_A (a Cholesky solve of the free block); fixed: their bound
      const bound = new Float64Array(s), freeIdx = [];
      for (let i = 0; i < s; i++) { bound[i] = nl[i] ? loS[i] : nu[i] ? hiS[i] : 0; if (!nl[i] && !nu[i]) freeIdx.push(i); }
      const m = freeIdx.length, M = new Float64Array(m * m), rhs = new Float64Array(m);
      for (let a = 0; a < m; a++) {
        const i = freeIdx[a];
        let acc = c[i];
        for (let j = 0; j < s; j++) if (bound[j] !== 0) acc -= bound[j] * G[j * s + i];
        rhs[a] = acc;
        for (let b = 0; b < m; b++) M[a * m + b] = G[i * s + freeIdx[b]];
      }
      const uf = m ? cholSolve(cholesky(M, m), rhs, m) : rhs;
      u = bound;
      for (let a = 0; a < m; a++) u[freeIdx[a]] = uf[a];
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
