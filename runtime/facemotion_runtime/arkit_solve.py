"""Bounded least squares for blendshape weights, vectorised over frames (numpy only).

Each frame ``t`` solves

    w_t = argmin_{lo <= w <= hi} ||A w - b_t||^2 + ridge * ||w||^2

for a fixed design matrix ``A`` (M, S) (the rig's shape deltas at the observed coordinates) and the
frame's observation ``b_t`` (M,). Everything runs on the precomputed normal equations ``G = A^T A +
ridge I`` (S, S) and ``c_t = A^T b_t``: a box-constrained quadratic programme per frame,

    min 1/2 w^T G w - c^T w   subject to   lo <= w <= hi,

solved by the primal-dual active-set method (semi-smooth Newton on ``w = clip(w - g / diag(G))``,
``g = G w - c``): every iteration guesses each frame's lower/upper/free sets from the last iterate,
then solves all frames' reduced systems in batched ``np.linalg.solve`` calls, each frame the smaller of its
free variables' system and its fixed set's multipliers' system (:class:`BoxQP`). It usually stops after 3-8
iterations; frames whose sets have not settled after :data:`MAX_ACTIVE_SET_ITERS` (the method may cycle
on ill-conditioned ``G``) finish with accelerated projected gradient (FISTA) from that point. The
result satisfies the KKT conditions to :data:`KKT_TOL` (relative), which the tests check against
``scipy.optimize.lsq_linear``.
"""

from __future__ import annotations

import numpy as np

MAX_ACTIVE_SET_ITERS = 25
FISTA_ITERS = 3000
KKT_TOL = 1e-7


def _kkt_violation(w: np.ndarray, g: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Per-frame max |w - clip(w - g)| (0 exactly at a KKT point), on the gradient's scale."""
    return np.abs(w - np.clip(w - g, lo, hi)).max(axis=1, initial=0.0)


def _fista(gram: np.ndarray, c: np.ndarray, w: np.ndarray, lo: float, hi: float, iters: int) -> np.ndarray:
    """Accelerated projected gradient on the box QP from ``w`` (T, S); step 1/L, L = largest eigenvalue."""
    step = 1.0 / max(float(np.linalg.eigvalsh(gram)[-1]), 1e-300)
    y, t = w.copy(), 1.0
    for _ in range(iters):
        w_next = np.clip(y - step * (y @ gram - c), lo, hi)
        t_next = 0.5 * (1.0 + np.sqrt(1.0 + 4.0 * t * t))
        y = w_next + ((t - 1.0) / t_next) * (w_next - w)
        w, t = w_next, t_next
    return w


def _with_spares(matrix: np.ndarray, spares: int) -> np.ndarray:
    """``matrix`` (S, S) bordered by an identity of ``spares`` rows and columns: a padded index ``S + k`` of a
    gathered sub-system is then an identity row and column, and multiplies nothing."""
    s = len(matrix)
    out = np.eye(s + spares)
    out[:s, :s] = matrix
    return out


class BoxQP:
    """``argmin_{lo<=w<=hi} 1/2 w^T G w - c^T w`` for one SPD ``G`` (S, S) and many rows ``c`` (T, S).

    ``G`` is Jacobi-scaled (``u = scale * w``) once, and its inverse ``H`` kept, so that each active-set step
    solves the smaller of two systems per frame: with the fixed set ``A`` (the variables at a bound ``b_A``),
    either the free variables' ``G_FF u_F = c_F - G_FA b_A`` or, when fewer variables are fixed than free, the
    multipliers' ``H_AA mu = b_A - (H c)_A`` with ``u = H (c + E_A mu)``: at most ``S / 2`` unknowns. On the
    bundled face's 30-frame calls (``S = 51``) a solve took 2.3-2.4 ms, against 3.3-3.6 ms for one ``S``-sized
    system with identity rows per frame, the solver before: 1.4-1.5x in two runs of ``python -m benchmarks.box_qp``
    (docs/results/box_qp.json holds the last), the weights within 8e-14.
    """

    def __init__(self, gram: np.ndarray):
        g = np.asarray(gram, dtype=np.float64)
        if g.ndim != 2 or g.shape[0] != g.shape[1]:
            raise ValueError(f"gram must be square (S, S), got {g.shape}")
        s = self.num_unknowns = len(g)
        self.scale = np.sqrt(np.maximum(np.diag(g), 1e-300))
        self.g = g / self.scale[:, None] / self.scale[None, :]
        self.h = np.linalg.inv(self.g) if s else np.zeros((0, 0))
        self._g_spares, self._h_spares = _with_spares(self.g, s), _with_spares(self.h, s)

    def _sub_solve(self, bordered: np.ndarray, rhs: np.ndarray, members: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per row, ``bordered[m][:, m] x = rhs[m]`` over its ``members`` (T, S) bool: the indices ``m`` (T, K)
        (members first, then spares) and ``x`` (T, K) (0 at the spares)."""
        t, s = members.shape
        count = members.sum(1)
        width = int(count.max())
        order = np.argsort(~members, axis=1, kind="stable")[:, :width]
        idx = np.where(np.arange(width)[None, :] < count[:, None], order, s + np.arange(width)[None, :])
        padded_rhs = np.concatenate([rhs, np.zeros((t, width))], 1)
        b = np.take_along_axis(padded_rhs, idx, 1)
        if width:
            b = np.linalg.solve(bordered[idx[:, :, None], idx[:, None, :]], b[..., None])[..., 0]
        return idx, b

    def _fixed_step(self, c: np.ndarray, fixed: np.ndarray, bound: np.ndarray) -> np.ndarray:
        """Each row's minimiser with its ``fixed`` variables at ``bound`` (scaled units), (T, S)."""
        s = self.num_unknowns
        a = fixed.sum(1)
        u = np.empty_like(c)
        few_fixed = a <= s - a
        if few_fixed.any():  # multipliers of the fixed set: H_AA mu = b_A - (H c)_A
            t = np.nonzero(few_fixed)[0]
            hc = c[t] @ self.h
            idx, mu = self._sub_solve(self._h_spares, bound[t] - hc, fixed[t])
            u[t] = hc + np.einsum("tk,tks->ts", mu, self._h_spares[idx, :s])
        if not few_fixed.all():  # the free variables: G_FF u_F = c_F - G_FA b_A
            t = np.nonzero(~few_fixed)[0]
            idx, x = self._sub_solve(self._g_spares, c[t] - bound[t] @ self.g, ~fixed[t])
            part = np.zeros((len(t), s + idx.shape[1]))
            np.put_along_axis(part, idx, x, 1)
            u[t] = part[:, :s]
        return np.where(fixed, bound, u)

    def solve(self, c: np.ndarray, lo: float = 0.0, hi: float = 1.0,
              max_iters: int = MAX_ACTIVE_SET_ITERS) -> np.ndarray:
        """Weights (T, S) float64 for the rows of ``c`` (T, S)."""
        c = np.atleast_2d(np.asarray(c, dtype=np.float64))
        t_count, s = c.shape
        if s != self.num_unknowns:
            raise ValueError(f"gram must be ({s}, {s}) for {s} unknowns, got {self.g.shape}")
        if t_count == 0:
            return np.zeros((0, s))
        c_s = c / self.scale[None, :]
        lo_s, hi_s = lo * self.scale, hi * self.scale
        u = c_s @ self.h  # unconstrained start: the free sets of the first guess
        lower = np.zeros((t_count, s), bool)
        upper = np.zeros((t_count, s), bool)
        todo = np.arange(t_count)
        for it in range(max_iters):
            guess = u[todo] - (u[todo] @ self.g - c_s[todo])
            new_lower = guess <= lo_s
            new_upper = (guess >= hi_s) & ~new_lower
            if it:
                moved = ~((new_lower == lower[todo]).all(1) & (new_upper == upper[todo]).all(1))
                todo, new_lower, new_upper = todo[moved], new_lower[moved], new_upper[moved]
                if len(todo) == 0:
                    break
            lower[todo], upper[todo] = new_lower, new_upper
            bound = np.where(new_lower, lo_s, np.where(new_upper, hi_s, 0.0))
            u[todo] = self._fixed_step(c_s[todo], new_lower | new_upper, bound)
        u = np.clip(u, lo_s, hi_s)
        grad = u @ self.g - c_s
        bad = np.nonzero(_kkt_violation(u, grad, lo_s, hi_s) > KKT_TOL * (1.0 + np.abs(c_s).max(1)))[0]
        if len(bad):
            u[bad] = _fista(self.g, c_s[bad], u[bad], lo_s, hi_s, FISTA_ITERS)
        return u / self.scale[None, :]


def solve_box_qp(gram: np.ndarray, c: np.ndarray, lo: float = 0.0, hi: float = 1.0,
                 max_iters: int = MAX_ACTIVE_SET_ITERS) -> np.ndarray:
    """``argmin_{lo<=w<=hi} 1/2 w^T G w - c^T w`` for every row of ``c`` (T, S); ``G`` (S, S) SPD.

    Returns (T, S) float64. (A solver used many times keeps its :class:`BoxQP`.)
    """
    return BoxQP(gram).solve(c, lo, hi, max_iters)


class BoundedLeastSquares:
    """Precomputed normal equations of ``min_{lo<=w<=hi} ||A w - b||^2 + ridge ||w||^2``.

    ``design`` (M, S); ``fixed_zero`` (S,) bool marks unknowns pinned to 0 (shapes the observations
    cannot see). :meth:`solve` takes observations (T, M) and returns weights (T, S) float32.
    """

    def __init__(self, design: np.ndarray, ridge: float = 0.0, lo: float = 0.0, hi: float = 1.0,
                 fixed_zero: np.ndarray | None = None):
        a = np.asarray(design, dtype=np.float64)
        if a.ndim != 2:
            raise ValueError(f"design must be (M, S), got {a.shape}")
        self.num_unknowns = a.shape[1]
        self.lo, self.hi, self.ridge = float(lo), float(hi), float(ridge)
        self.fixed_zero = (np.zeros(a.shape[1], bool) if fixed_zero is None
                           else np.asarray(fixed_zero, bool).reshape(a.shape[1]))
        self.free = np.nonzero(~self.fixed_zero)[0]
        self.design = a[:, self.free]
        self.gram = self.design.T @ self.design + self.ridge * np.eye(len(self.free))
        self._qp: BoxQP | None = None

    @classmethod
    def from_gram(cls, gram: np.ndarray, ridge: float = 0.0, lo: float = 0.0, hi: float = 1.0,
                  fixed_zero: np.ndarray | None = None) -> BoundedLeastSquares:
        """The solver of the normal equations ``gram`` = ``A^T A`` (S, S) alone (no design kept, so only
        :meth:`solve_normal`; for a tall ``A`` such as the dense shapes, whose float64 copy is large)."""
        g = np.asarray(gram, dtype=np.float64)
        if g.ndim != 2 or g.shape[0] != g.shape[1]:
            raise ValueError(f"gram must be (S, S), got {g.shape}")
        self = cls.__new__(cls)
        self.num_unknowns = g.shape[0]
        self.lo, self.hi, self.ridge = float(lo), float(hi), float(ridge)
        self.fixed_zero = (np.zeros(g.shape[0], bool) if fixed_zero is None
                           else np.asarray(fixed_zero, bool).reshape(g.shape[0]))
        self.free = np.nonzero(~self.fixed_zero)[0]
        self.design = None
        self.gram = g[np.ix_(self.free, self.free)] + self.ridge * np.eye(len(self.free))
        self._qp = None
        return self

    @property
    def qp(self) -> BoxQP:
        """The scaled normal equations and their inverse, built on first use and kept."""
        if self._qp is None:
            self._qp = BoxQP(self.gram)
        return self._qp

    def solve_normal(self, c: np.ndarray) -> np.ndarray:
        """Weights (T, S) from ``A^T b`` rows (T, S_free) of the free unknowns."""
        w = np.zeros((len(c), self.num_unknowns), np.float32)
        if len(self.free):
            w[:, self.free] = self.qp.solve(c, self.lo, self.hi)
        return w

    def solve(self, observations: np.ndarray) -> np.ndarray:
        """Weights (T, S) float32 for observations (T, M) (or (M,) -> (1, S))."""
        if self.design is None:
            raise ValueError("this solver was built from its normal equations only; use solve_normal")
        b = np.atleast_2d(np.asarray(observations, dtype=np.float64))
        if b.shape[1] != self.design.shape[0]:
            raise ValueError(f"observations must have {self.design.shape[0]} columns, got {b.shape}")
        return self.solve_normal(b @ self.design)
