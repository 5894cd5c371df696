"""Spiral neighbourhoods (SpiralNet++ / Neural3DMM) of a triangle mesh.

The spiral of vertex ``v`` is ``v`` itself, then its 1-ring, then its 2-ring, ... each ring walked in
one consistent orientation (the face winding: for a face ``(v, a, b)`` the ring goes ``a -> b``),
truncated to ``length * dilation`` vertices and then strided by ``dilation`` -- exactly the
construction of SpiralNet++'s ``extract_spirals`` (``_next_ring`` starts each next-ring walk just after
the first previous-ring vertex met around each previous-ring vertex). Where a component is too small
to fill a spiral the spiral repeats its own vertices cyclically (no dummy vertex), so every entry is a
real vertex index and a spiral convolution is a plain gather.

Output: ``(N, length)`` int64, row ``i`` starting with ``i``. The first ring of interior vertices
starts at the neighbour with the smallest index (deterministic); at a boundary it starts where the
boundary enters the ring, so the walk never jumps across the hole.
"""

from __future__ import annotations

import numpy as np


def ordered_rings(faces: np.ndarray, num_vertices: int) -> list[list[int]]:
    """The 1-ring of every vertex, ordered by face winding (a cycle inside, a path on the boundary).

    Non-manifold leftovers (neighbours the walk cannot reach) are appended in index order.
    """
    f = np.asarray(faces, dtype=np.int64)
    # For each face corner c with the other two corners (a, b) in winding order: link edge a -> b of c.
    centre = f.reshape(-1)
    src = np.roll(f, -1, axis=1).reshape(-1)
    dst = np.roll(f, -2, axis=1).reshape(-1)
    order = np.lexsort((dst, src, centre))
    centre, src, dst = centre[order], src[order], dst[order]
    bounds = np.searchsorted(centre, np.arange(num_vertices + 1))
    rings: list[list[int]] = []
    for v in range(num_vertices):
        s, d = src[bounds[v]:bounds[v + 1]].tolist(), dst[bounds[v]:bounds[v + 1]].tolist()
        if not s:
            rings.append([])
            continue
        nxt: dict[int, int] = {}
        for a, b in zip(s, d):
            nxt.setdefault(a, b)
        starts = sorted(set(s) - set(d))  # boundary: a ring vertex no link edge enters
        start = starts[0] if starts else min(s)
        ring, seen, cur = [start], {start}, start
        while cur in nxt and nxt[cur] not in seen:
            cur = nxt[cur]
            ring.append(cur)
            seen.add(cur)
        rest = sorted((set(s) | set(d)) - seen)
        rings.append(ring + rest)
    return rings


def _next_ring(rings: list[list[int]], last_ring: list[int], spiral_set: set[int]) -> list[int]:
    """SpiralNet++'s ``_next_ring``: new vertices around ``last_ring``, walked in ring order."""
    last = set(last_ring)
    res: list[int] = []
    taken = set()
    for u in last_ring:
        ring = rings[u]
        first = next((k for k, w in enumerate(ring) if w in last), None)
        walk = ring if first is None else ring[first + 1:] + ring[:first]
        for w in walk:
            if w not in last and w not in spiral_set and w not in taken:
                res.append(w)
                taken.add(w)
    return res


def extract_spirals(faces: np.ndarray, num_vertices: int, length: int = 9, dilation: int = 1) -> np.ndarray:
    """``(num_vertices, length)`` int64 spiral indices (see the module docstring)."""
    if length < 1 or dilation < 1:
        raise ValueError(f"spiral length and dilation must be >= 1, got {length}, {dilation}")
    rings = ordered_rings(faces, num_vertices)
    need = length * dilation
    out = np.empty((num_vertices, length), dtype=np.int64)
    for v in range(num_vertices):
        spiral = [v]
        spiral_set = {v}
        last_ring = rings[v]
        while last_ring and len(spiral) < need:
            spiral.extend(last_ring)
            spiral_set.update(last_ring)
            last_ring = _next_ring(rings, last_ring, spiral_set)
        if len(spiral) < need:  # tiny component: repeat the spiral's own vertices cyclically
            spiral = (spiral * (need // len(spiral) + 1))
        out[v] = spiral[:need][::dilation]
    return out
