"""Exact point-in-polygon for a UV trimming loop, or a face's loops together (even-odd), at
raster speed.

A loop is a closed polygon (M vertices, first = last) in a face's (U, V) parameters. Its box
is cut into n x n cells; the cells the polygon passes through, dilated by one, are *near*; every
other cell lies wholly inside or outside (one exact test per connected region of them). A point
in a near cell is classified exactly by the crossing-number rule on an axis-parallel segment
from the point to the centre of the first cell that is not near (in whichever of the four
directions that run of near cells is shortest; past the box counts as outside): the parity of
the polygon edges crossing that segment flips the known state of its end. The edges that can
cross it are those passing through the run's cells, kept per near cell at construction, so a
query tests a few dozen edges per point instead of all M.
"""
from __future__ import annotations

import numpy as np

_PAIRS = 1 << 17


def _unique(a: np.ndarray) -> np.ndarray:
    """Sorted distinct values of an int array (a sort: numpy's hashing unique is slower here)."""
    s = np.sort(a)
    return s[np.concatenate([[True], s[1:] != s[:-1]])] if s.size else s


class LoopClassifier:
    """Inside/outside of one closed UV polygon ``loop`` (M, 2), or the even-odd rule over
    several (a list of them: a face's outer and inner loops in one raster), (module doc);
    ``n`` cells a side."""

    def __init__(self, loop, n: int = 512):
        from matplotlib.path import Path
        from scipy import ndimage

        loops = [loop] if isinstance(loop, np.ndarray) and loop.ndim == 2 else list(loop)
        lps = []
        for lp in loops:
            lp = np.asarray(lp, float)
            if np.any(lp[0] != lp[-1]):
                lp = np.vstack([lp, lp[:1]])
            lps.append(lp)
        self.n = n
        allp = np.concatenate(lps)
        lo, hi = allp.min(0), allp.max(0)
        span = np.maximum(hi - lo, 1e-12)
        self.lo, span = lo - 2e-3 * span, span * 1.004
        self.cell = span / n
        a = np.concatenate([lp[:-1] for lp in lps])
        b = np.concatenate([lp[1:] for lp in lps])
        seg = b - a
        # samples along every edge at most a quarter cell apart (and each loop's last vertex):
        # an edge passing through a cell has a sample in that cell or a neighbour
        m = np.maximum(1, np.ceil(np.max(np.abs(seg) / (0.25 * self.cell), axis=1)).astype(int))
        rep = np.repeat(np.arange(len(seg)), m)
        frac = (np.arange(rep.size) - np.repeat(np.cumsum(m) - m, m)) / np.repeat(m, m)
        ends = np.cumsum([len(lp) - 1 for lp in lps]) - 1      # each loop's last edge
        pts = np.vstack([a[rep] + seg[rep] * frac[:, None], b[ends]])
        sid = np.concatenate([rep, ends])
        ij = np.clip(((pts - self.lo) / self.cell).astype(int), 0, n - 1)
        marks = np.zeros((n, n), bool)
        marks[ij[:, 0], ij[:, 1]] = True
        near = ndimage.binary_dilation(marks, iterations=1)
        lab, nl = ndimage.label(~near)
        cls = np.full((n, n), -1, np.int8)
        if nl:
            reps = []
            for r, sl in enumerate(ndimage.find_objects(lab), start=1):
                sub = np.argwhere(lab[sl] == r)[0]
                reps.append((sl[0].start + sub[0], sl[1].start + sub[1]))
            c = self.lo + (np.array(reps) + 0.5) * self.cell
            par = np.zeros(len(c), bool)
            for lp in lps:                      # even-odd over the loops
                par ^= Path(lp, closed=False).contains_points(c)
            table = np.concatenate([[-1], par.astype(np.int8)])
            cls = table[lab].astype(np.int8)
        self.cls = cls
        self.a, self.b = a.copy(), b.copy()
        self._near_setup(ij, sid, cls == -1)

    def _near_setup(self, ij, sid, near):
        n = self.n
        # edge buckets: every cell of the 3 x 3 block around each sample holds the sample's edge
        off = np.array([(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1)])
        ci = ij[:, None, 0] + off[None, :, 0]
        cj = ij[:, None, 1] + off[None, :, 1]
        ok = (ci >= 0) & (ci < n) & (cj >= 0) & (cj < n)
        key = _unique((ci * n + cj)[ok] * len(self.a) + np.broadcast_to(sid[:, None], ci.shape)[ok])
        bcell, bseg = key // len(self.a), key % len(self.a)
        bstart = np.searchsorted(bcell, np.arange(n * n + 1))
        # runs of near cells in the four directions (-i, +i, -j, +j): length to the first cell
        # that is not near (or past the box), including the cell itself
        ar = np.arange(n)
        last_i = np.maximum.accumulate(np.where(~near, ar[:, None], -1), axis=0)
        next_i = np.minimum.accumulate(np.where(~near, ar[:, None], n)[::-1], axis=0)[::-1]
        last_j = np.maximum.accumulate(np.where(~near, ar[None, :], -1), axis=1)
        next_j = np.minimum.accumulate(np.where(~near, ar[None, :], n)[:, ::-1], axis=1)[:, ::-1]
        I, J = np.nonzero(near)
        L = np.stack([I - last_i[I, J], next_i[I, J] - I, J - last_j[I, J], next_j[I, J] - J], 1)
        d = np.argmin(L, axis=1)
        run = L[np.arange(I.size), d]
        step = np.array([(-1, 0), (1, 0), (0, -1), (0, 1)])[d]
        ti, tj = I + step[:, 0] * run, J + step[:, 1] * run            # the end cell
        inside_box = (ti >= 0) & (ti < n) & (tj >= 0) & (tj < n)
        self.end_state = np.where(inside_box, self.cls[np.clip(ti, 0, n - 1), np.clip(tj, 0, n - 1)], 0) == 1
        axis = d // 2                                                   # 0: ray along U, 1: along V
        self.end_coord = np.where(axis == 0, self.lo[0] + (ti + 0.5) * self.cell[0],
                                  self.lo[1] + (tj + 0.5) * self.cell[1])
        self.axis = axis
        self.near_cells = I * n + J                                     # sorted (row-major)
        # edges of the run's cells per near cell, without repeats
        q = np.repeat(np.arange(I.size), run)
        k = np.arange(q.size) - np.repeat(np.cumsum(run) - run, run)
        rc = (I[q] + step[q, 0] * k) * n + (J[q] + step[q, 1] * k)
        cnt = bstart[rc + 1] - bstart[rc]
        q2 = np.repeat(q, cnt)
        pos = np.arange(q2.size) - np.repeat(np.cumsum(cnt) - cnt, cnt) + np.repeat(bstart[rc], cnt)
        pair = _unique(q2 * len(self.a) + bseg[pos])
        pq, ps = pair // len(self.a), pair % len(self.a)
        # each pair's edge in the ray's frame: t along the ray, o across it (zero-length
        # edges never cross a ray: dropped)
        A, B = self.a[ps], self.b[ps]
        keep = np.any(A != B, axis=1)
        pq, A, B = pq[keep], A[keep], B[keep]
        swap = axis[pq] == 1
        self.pair_t = np.ascontiguousarray(np.where(swap[:, None], np.stack([A[:, 1], B[:, 1]], 1),
                                                    np.stack([A[:, 0], B[:, 0]], 1)))
        self.pair_o = np.ascontiguousarray(np.where(swap[:, None], np.stack([A[:, 0], B[:, 0]], 1),
                                                    np.stack([A[:, 1], B[:, 1]], 1)))
        self.near_start = np.searchsorted(pq, np.arange(I.size + 1))

    def contains(self, U, V) -> np.ndarray:
        """Whether the points (U, V) (1-D arrays) lie inside the loop (boolean array)."""
        U = np.asarray(U, float).ravel()
        V = np.asarray(V, float).ravel()
        n = self.n
        out = np.zeros(U.size, bool)
        i = np.floor((U - self.lo[0]) / self.cell[0])
        j = np.floor((V - self.lo[1]) / self.cell[1])
        inb = np.nonzero((i >= 0) & (i < n) & (j >= 0) & (j < n))[0]
        i, j = i[inb].astype(np.int64), j[inb].astype(np.int64)
        c = self.cls[i, j]
        out[inb[c == 1]] = True
        nb = c == -1
        if nb.any():
            pts = inb[nb]
            out[pts] = self._near(np.searchsorted(self.near_cells, i[nb] * n + j[nb]), U[pts], V[pts])
        return out

    def _near(self, q, u, v) -> np.ndarray:
        """Exact state of points (u, v) lying in the near cells ``q`` (indices into near_cells),
        in chunks of about ``_PAIRS`` (point, edge) tests."""
        cnt = self.near_start[q + 1] - self.near_start[q]
        cut = np.searchsorted(np.cumsum(cnt), np.arange(_PAIRS, int(cnt.sum()) + _PAIRS, _PAIRS))
        out = np.empty(q.size, bool)
        s = 0
        for e in np.unique(np.minimum(cut + 1, q.size)):
            out[s:e] = self._near_chunk(q[s:e], u[s:e], v[s:e])
            s = e
        return out

    def _near_chunk(self, q, u, v) -> np.ndarray:
        cnt = self.near_start[q + 1] - self.near_start[q]
        p = np.repeat(np.arange(q.size, dtype=np.int64), cnt)
        k = np.arange(p.size) + np.repeat(self.near_start[q] - (np.cumsum(cnt) - cnt), cnt)
        along = self.axis[q] == 0
        tp = np.where(along, u, v)        # the point in the ray's frame
        op = np.where(along, v, u)
        po = op[p]
        oa, ob = self.pair_o[k, 0], self.pair_o[k, 1]
        st = np.nonzero((oa > po) != (ob > po))[0]       # edges straddling the ray's line
        ks, ps = k[st], p[st]
        ta, tb = self.pair_t[ks, 0], self.pair_t[ks, 1]
        oa, ob = oa[st], ob[st]
        t = ta + (op[ps] - oa) * (tb - ta) / (ob - oa)
        e, x = self.end_coord[q][ps], tp[ps]
        hit = (np.minimum(e, x) < t) & (t < np.maximum(e, x))
        parity = np.bincount(ps[hit], minlength=q.size) & 1
        return self.end_state[q] ^ (parity == 1)
