"""The machined surface, exactly, and the thickness of material along the design normal.

In ``cam`` (it needs only numpy and :mod:`kernels.reference`) so that the planner can measure
the swept envelope of the passes it plans; :mod:`sim.analysis.surface` re-exports it.

The machined surface is the height field

    M(x, y) = min( top(x, y), min over every segment s that reaches (x, y) of env_s(x, y) )

where ``env_s`` is the exact lower envelope of the cutter swept along the straight segment
``s`` (ball, flat or bull-nose; the shank above the profile is a vertical cylinder of the tool
radius, so the lowest point of the tool over a point is its profile height) and ``top`` the
stock's top before the program (a box's top face; an ``--initial`` height map bilinearly
between its nodes).  The segments are the moves' straight pieces (arcs as chords within the
job's chord tolerance, 1 µm by default).  A bucket grid over the segments' xy reach (built once)
gives the candidates of any point, so ``M`` is exact at *any* xy, not only at the grid's nodes:
the grid plays no part in it.

**Thickness along the normal** (DESIGN.md's normal measure).  At a design point ``p`` with unit
normal ``n`` (the tool side, ``n_z >= 0``):

* excess: ``p`` is under the machined surface (material left); the thickness is the smallest
  ``t >= 0`` at which ``p + t n`` leaves the material, ``(p + t n)_z >= M((p + t n)_xy)``;
* gouge: ``p`` is above the machined surface (material missing); the depth is the smallest
  ``t >= 0`` at which ``p - t n`` meets the material, ``(p - t n)_z <= M((p - t n)_xy)``.

Both are one-dimensional roots of ``f(t) = sigma ((p + sigma t n)_z - M(...))`` (``sigma`` = +1
excess, -1 gouge): the first sign change on a few samples of the bracket, then the Illinois
method on the exact ``M`` to 1e-10 mm.  They hold on walls up to vertical and right to the
footprint's edge.  The move whose envelope is lowest at the hit point is the one that left
that surface (its G-code line is the one responsible).

**Evaluation.**  ``height`` and the thickness root's evaluations (``_f``, the hit's move) run
in :mod:`kernels.machined` (Taichi, points in parallel; ``use_kernel``,
``use_kernel_thickness``) where Taichi is available, the NumPy functions below otherwise: the
same candidates, the same selection (first segment in program order attaining the minimum),
values within a few ulps (Taichi's fast math).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from kernels.reference import REACH_REL, _bull_root

RAY_TOL = 1e-10          # mm: bracket width at which a thickness root is final
RAY_SAMPLES = 8          # samples of the bracket before the root (first sign change)
KERNEL_MIN_POINTS = 64   # fewer points (ray samples) stay in NumPy (no kernel launch)


def _profile_v(rho, R, r):
    """Cutter profile height at radial distance rho (arrays; inf beyond R)."""
    a = R - r
    q = np.clip(rho - a, 0.0, None)
    with np.errstate(invalid="ignore"):
        h = np.where(r > 0, r - np.sqrt(np.clip(r * r - q * q, 0.0, None)), 0.0)
    return np.where(rho <= R, h, np.inf)


def envelope_pairs(x, y, p0, p1, R, r):
    """Exact lower envelope of the cutter (radius ``R``, corner ``r``) swept along tip segment
    ``p0 -> p1`` above point ``(x, y)``, one value per pair (all arrays of one length N; ``p0``,
    ``p1`` (N, 3)); +inf out of reach.  The same closed forms as
    :func:`kernels.reference.segment_envelope`, vectorised over segments as well as points."""
    from kernels.machined import segment_table
    seg = np.stack([np.asarray(p0, float), np.asarray(p1, float)], axis=1)
    R = np.broadcast_to(np.asarray(R, float), (len(seg),))
    return _envelope_columns(x, y, _env_columns(segment_table(seg, R, r)))


def _env_columns(table):
    """The columns of :func:`kernels.machined.segment_table` ``table`` (S, NCOL) that
    :func:`_envelope_columns` reads, as rows (11, S): the oriented lower end's x, y, z, the
    rise dz, the divisor Ls (the xy length; 1 where vertical), the slope, the unit xy
    direction, whether vertical, the tool's R and corner."""
    from kernels import machined as KM
    cols = [KM.AX, KM.AY, KM.AZ, KM.DZ, KM.LS, KM.MS, KM.EX, KM.EY, KM.VERT, KM.RR, KM.RC]
    return np.ascontiguousarray(table[:, cols].T)


def _envelope_columns(x, y, cols):
    """:func:`envelope_pairs` of the pairs' segment columns ``cols`` (:func:`_env_columns`,
    gathered per pair): the one per-segment table of the NumPy path and the kernel's."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    ax, ay, az, dz, Ls, m, ex, ey, vf, R, r = cols
    vert = vf != 0
    dxp = x - ax
    dyp = y - ay
    u = dxp * ex + dyp * ey
    v = dyp * ex - dxp * ey
    v2 = v * v
    R2 = R * R
    w = np.sqrt(np.clip(R2 - v2, 0.0, None))
    ball = r >= R
    flat = r <= 0
    s_star = np.where(ball, m * w / np.sqrt(1.0 + m * m), np.where(flat, w, 0.0))
    bull = ~ball & ~flat & (m != 0) & ~vert
    if bull.any():
        q = _bull_root(v2[bull], np.abs(v[bull]), m[bull], R[bull], r[bull])
        rho = (R[bull] - r[bull]) + q
        s_star[bull] = np.sqrt(np.clip(rho * rho - v2[bull], 0.0, None))
    sc = np.clip(s_star, u - Ls, u)        # Ls = L but where vertical (replaced below)
    rc2 = v2 + sc * sc
    t = (u - sc) / Ls
    h = _profile_v(np.minimum(np.sqrt(rc2), R), R, r)
    z = az + t * dz + h
    reach = R2 * (1 + REACH_REL)
    z = np.where((rc2 <= reach) & (v2 <= reach), z, np.inf)
    if vert.any():
        rho = np.hypot(dxp[vert], dyp[vert])
        zv = az[vert] + _profile_v(np.minimum(rho, R[vert]), R[vert], r[vert])
        z[vert] = np.where(rho * rho <= R2[vert] * (1 + REACH_REL), zv, np.inf)
    return z


def _group_min(e, pi, N):
    """Per point, the smallest of the pair values ``e`` (pairs sorted by point ``pi``)."""
    out = np.full(N, np.inf)
    if pi.size:
        starts = np.flatnonzero(np.r_[True, pi[1:] != pi[:-1]])
        out[pi[starts]] = np.minimum.reduceat(e, starts)
    return out


def _top_wins(zt, best, arg, arg2):
    """The stock's top ``zt`` where it is below the lowest envelope ``best``: (height, segment
    or -1, second segment or -1) per point."""
    above = zt < best
    return np.where(above, zt, best), np.where(above, -1, arg), np.where(above, -1, arg2)


@dataclass
class Thickness:
    """Thickness along the normal at design points (all arrays of the points' length)."""

    t: np.ndarray        # mm, >= 0; NaN where no hit within the bracket cap
    move: np.ndarray     # index of the move whose envelope is lowest at the hit; -1: stock top
    moves2: np.ndarray   # a second move within 1e-7 mm of the hit height (a crest), or -1
    hit: np.ndarray      # (N, 3) the hit point on the machined surface


class MachinedSurface:
    """Exact machined surface of a job (see module doc).

    ``segments`` (N, 2, 3) tip positions, ``seg_move`` (N,) move index of each, ``radius`` /
    ``corner`` (N,) the cutter of each segment (mm); ``top``: the stock's top, a number or a
    callable ``top(x, y)``; ``pad``: the largest horizontal reach of a thickness ray (mm).
    ``use_kernel`` / ``use_kernel_thickness`` (default True): :meth:`height` / the thickness
    root's evaluations in :mod:`kernels.machined` where Taichi is available (started on first
    use, also in a planning process); False keeps them in NumPy."""

    use_kernel = True
    use_kernel_thickness = True

    def __init__(self, segments, seg_move, radius, corner, top, pad: float = 0.3,
                 cell: float | None = None):
        seg = np.asarray(segments, float).reshape(-1, 2, 3)
        R = np.broadcast_to(np.asarray(radius, float), (len(seg),))
        ok = np.isfinite(R) & (R > 0)
        self.seg = np.ascontiguousarray(seg[ok])
        self.seg_move = np.asarray(seg_move, np.int64).reshape(-1)[ok]
        self.R = np.ascontiguousarray(R[ok])
        self.r = np.ascontiguousarray(np.broadcast_to(np.asarray(corner, float),
                                                      (len(seg),))[ok])
        self.zmin = np.minimum(self.seg[:, 0, 2], self.seg[:, 1, 2])
        # xy of each segment as columns (the pruning reads these per candidate pair)
        self._sx0 = np.ascontiguousarray(self.seg[:, 0, 0])
        self._sy0 = np.ascontiguousarray(self.seg[:, 0, 1])
        self._sdx = np.ascontiguousarray(self.seg[:, 1, 0] - self.seg[:, 0, 0])
        self._sdy = np.ascontiguousarray(self.seg[:, 1, 1] - self.seg[:, 0, 1])
        self._sl2 = self._sdx * self._sdx + self._sdy * self._sdy
        self.top = top
        self.pad = float(pad)
        n = len(self.seg)
        Rmax = float(self.R.max()) if n else 1.0
        self.cell = float(cell or min(max(Rmax / 4, 0.25), 1.0))
        lo = np.minimum(self.seg[:, 0, :2], self.seg[:, 1, :2]) - (self.R + self.pad)[:, None]
        hi = np.maximum(self.seg[:, 0, :2], self.seg[:, 1, :2]) + (self.R + self.pad)[:, None]
        if n == 0:
            self.origin = np.zeros(2)
            self.shape = (1, 1)
            self.start = np.zeros(2, np.int64)
            self.entries = np.zeros(0, np.int64)
            return
        self.origin = lo.min(axis=0)
        c = self.cell
        i0 = np.floor((lo[:, 0] - self.origin[0]) / c).astype(np.int64)
        j0 = np.floor((lo[:, 1] - self.origin[1]) / c).astype(np.int64)
        i1 = np.floor((hi[:, 0] - self.origin[0]) / c).astype(np.int64)
        j1 = np.floor((hi[:, 1] - self.origin[1]) / c).astype(np.int64)
        ncx, ncy = int(i1.max()) + 1, int(j1.max()) + 1
        self.shape = (ncy, ncx)
        wi, wj = i1 - i0 + 1, j1 - j0 + 1
        cnt = wi * wj
        rep = np.repeat(np.arange(n), cnt)
        k = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        bucket = (j0[rep] + k // wi[rep]) * ncx + (i0[rep] + k % wi[rep])
        order = np.argsort(bucket, kind="stable")      # segments in program order per bucket
        self.entries = rep[order]
        per = np.bincount(bucket, minlength=ncx * ncy)
        self.start = np.concatenate([[0], np.cumsum(per)]).astype(np.int64)

    # ------------------------------------------------------------------ candidates
    def _top(self, x, y):
        if callable(self.top):
            return np.asarray(self.top(x, y), float)
        return np.full(np.shape(x), float(self.top))

    def _bucket(self, x, y):
        """Bucket index of each point (int64; -1 outside the grid or NaN)."""
        c = self.cell
        ncy, ncx = self.shape
        with np.errstate(invalid="ignore"):
            bi = np.floor((x - self.origin[0]) / c).astype(np.int64)
            bj = np.floor((y - self.origin[1]) / c).astype(np.int64)
        inb = (bi >= 0) & (bi < ncx) & (bj >= 0) & (bj < ncy)
        return np.where(inb, bj * ncx + bi, -1)

    def _pairs(self, x, y, ext, zcap):
        """(point index, segment index) pairs that can matter: segments registered in the
        point's bucket whose lower bound (lowest tip + profile at the least horizontal distance
        to the points within ``ext`` of (x, y)) is at most ``zcap``.  Sorted by point."""
        N = x.size
        if len(self.seg) == 0 or N == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        b = self._bucket(x, y)
        inb = b >= 0
        b = np.maximum(b, 0)
        cnt = np.where(inb, self.start[b + 1] - self.start[b], 0)
        total = int(cnt.sum())
        pi = np.repeat(np.arange(N), cnt)
        k = np.arange(total) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        si = self.entries[self.start[b][pi] + k]
        # lower bound: the lowest tip plus the profile at the least distance (below); the
        # profile is >= 0, so a segment whose lowest tip is above zcap is out at once (most of
        # a bucket's segments on a steep wall: they pass above or below the point)
        room = zcap[pi] + 1e-9 - self.zmin[si]
        up = np.flatnonzero(room >= 0.0)
        pi, si, room = pi[up], si[up], room[up]
        # least horizontal distance from the points within ext of (x, y) to the segment
        ddx, ddy, l2 = self._sdx[si], self._sdy[si], self._sl2[si]
        wx = x[pi] - self._sx0[si]
        wy = y[pi] - self._sy0[si]
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.clip((wx * ddx + wy * ddy) / l2, 0.0, 1.0)
        t = np.where(l2 > 0, t, 0.0)
        rho = np.hypot(wx - t * ddx, wy - t * ddy) - ext[pi]
        R = self.R[si]
        # lower bound: the lowest tip plus the profile at that distance (inf beyond R)
        keep = rho <= R
        if keep.any():
            q = np.maximum(rho, 0.0)
            r = self.r[si]
            a = R - r
            qq = np.clip(q - a, 0.0, None)
            h = np.where(r > 0, r - np.sqrt(np.clip(r * r - qq * qq, 0.0, None)), 0.0)
            keep &= h <= room
        return pi[keep], si[keep]

    def _lowest(self, x, y, pi, si, N):
        """Per point: (lowest envelope over its pairs, segment index of it or -1, second
        lowest segment within 1e-7 mm or -1)."""
        zt = self._top(x, y)
        if pi.size == 0:
            m1 = np.full(N, -1, np.int64)
            return zt, m1, m1.copy()
        if self._kernel_ok(N, thickness=True):
            return _top_wins(zt, *self._kernel_pairs(x, y, pi, si, N, np.full(N, np.inf), True))
        e = _envelope_columns(x[pi], y[pi], self._columns()[:, si])
        best = _group_min(e, pi, N)
        # the first (program order) segment attaining the minimum; and another move tying it
        at = e <= best[pi]
        arg = np.full(N, -1, np.int64)
        first = np.nonzero(at)[0]
        # pairs are sorted by point, segments in program order: the first hit per point
        _, idx = np.unique(pi[first], return_index=True)
        arg[pi[first][idx]] = si[first][idx]
        tie = (e <= best[pi] + 1e-7) & (si != arg[pi])
        tie &= self.seg_move[si] != np.where(arg[pi] >= 0, self.seg_move[np.maximum(arg[pi], 0)], -2)
        arg2 = np.full(N, -1, np.int64)
        tf = np.nonzero(tie)[0]
        if tf.size:
            _, idx = np.unique(pi[tf], return_index=True)
            arg2[pi[tf][idx]] = si[tf][idx]
        return _top_wins(zt, best, arg, arg2)

    def _table(self):
        """:func:`kernels.machined.segment_table` of the segments (cached): the kernel's
        columns, whose envelope terms the NumPy path reads too (:meth:`_columns`)."""
        t = self.__dict__.get("_segtable")
        if t is None:
            from kernels import machined as KM
            t = self._segtable = KM.segment_table(self.seg, self.R, self.r)
        return t

    def _columns(self):
        """The envelope's columns of :meth:`_table`, as rows (:func:`_env_columns`) (cached)."""
        c = self.__dict__.get("_cols")
        if c is None:
            c = self._cols = _env_columns(self._table())
        return c

    # ------------------------------------------------------------------ kernel
    def _kernel_ok(self, N, thickness=False) -> bool:
        """Whether :func:`kernels.machined.lowest` serves ``N`` points: ``use_kernel``
        (``use_kernel_thickness`` for the thickness root), enough points to pay a launch
        (``KERNEL_MIN_POINTS``), Taichi available, indices in int32."""
        if not (self.use_kernel_thickness if thickness else self.use_kernel):
            return False
        if N < KERNEL_MIN_POINTS or len(self.seg) == 0:
            return False
        if self.entries.size >= 2 ** 31 - 1:
            return False
        try:
            from kernels import machined as KM
        except Exception:  # noqa: BLE001 - the NumPy path otherwise
            return False
        return KM.available()

    def _kdata_get(self):
        kd = self.__dict__.get("_kdata")
        if kd is None:
            kd = self._kdata = (self._table(), self.seg_move.astype(np.int32),
                                self.start.astype(np.int32), self.entries.astype(np.int32))
        return kd

    def _kernel_pairs(self, x, y, pi, si, N, cap, want2, S=1):
        """(best, arg, arg2) per point of ``x``, ``y`` (N * S: S samples per pair point) over
        the pairs ``pi`` (sorted), ``si``, in the kernel, the pairs as its CSR rows; segments
        whose distance bound is above ``cap`` + 1e-9 skipped (``cap`` +inf: none)."""
        from kernels import machined as KM
        tab, mv, _, _ = self._kdata_get()
        pstart = np.searchsorted(pi, np.arange(N + 1)).astype(np.int32)
        row = np.repeat(np.arange(N, dtype=np.int32), S)
        return KM.lowest(tab, mv, pstart, si.astype(np.int32), x, y, row, cap, want2)

    def _kernel_lowest(self, x, y, zt, want2=False):
        """``_lowest`` over the candidates of ``_pairs`` (no extent, cap ``zt``), in the
        Taichi kernel: (best, arg, arg2) per point, the stock top combined as there."""
        from kernels import machined as KM
        best, arg, arg2 = KM.lowest(*self._kdata_get(), x, y, self._bucket(x, y), zt, want2)
        return _top_wins(zt, best, arg, arg2)

    # ------------------------------------------------------------------ queries
    def height(self, x, y):
        """``(M(x, y), move)``: exact machined height and the move that left it (-1: the
        stock's top) at arbitrary points.  In parallel in :mod:`kernels.machined` where Taichi
        is available (``use_kernel``), else in NumPy (the same candidates and selection)."""
        x = np.asarray(x, float).ravel()
        y = np.asarray(y, float).ravel()
        zt = self._top(x, y)
        if self._kernel_ok(x.size):
            z, arg, _ = self._kernel_lowest(x, y, np.broadcast_to(zt, x.shape))
        else:
            pi, si = self._pairs(x, y, np.zeros(x.size), zt)
            z, arg, _ = self._lowest(x, y, pi, si, x.size)
        if len(self.seg) == 0:
            return z, np.full(x.size, -1, np.int64)
        mv = np.where(arg >= 0, self.seg_move[np.maximum(arg, 0)], -1)
        return z, mv

    def thickness(self, p, n, sigma, t_hint=None, t_cap: float | None = None) -> Thickness:
        """Thickness of material along ``sigma * n`` from design points ``p`` (see module doc).

        ``p``, ``n`` (N, 3); ``sigma`` +1 (excess) or -1 (gouge), scalar or (N,); ``t_hint``
        (N,) an estimate of the root (e.g. a closest-point distance, which bounds it from
        above when the point it came from is on or outside the material); the bracket grows
        from it up to ``t_cap`` (default ``pad``).  Points where ``p`` is on the other side
        (f(0) >= 0) get t = 0."""
        p = np.asarray(p, float).reshape(-1, 3)
        n = np.asarray(n, float).reshape(-1, 3)
        N = len(p)
        sig = np.broadcast_to(np.asarray(sigma, float), (N,))
        cap = float(self.pad if t_cap is None else min(t_cap, self.pad))
        hint = (np.full(N, 0.01) if t_hint is None
                else np.clip(np.abs(np.asarray(t_hint, float)), 1e-6, cap))
        hint = np.where(np.isfinite(hint), hint, 0.01)
        out_t = np.full(N, np.nan)
        out_m = np.full(N, -1, np.int64)
        out_m2 = np.full(N, -1, np.int64)
        out_hit = np.full((N, 3), np.nan)
        # blocks of points so that the pair arrays stay bounded
        blk = max(64, min(N, 20_000))
        for s0 in range(0, N, blk):
            sl = slice(s0, min(N, s0 + blk))
            t, m, m2, hit = self._thickness_block(p[sl], n[sl], sig[sl], hint[sl], cap)
            out_t[sl], out_m[sl], out_m2[sl], out_hit[sl] = t, m, m2, hit
        return Thickness(out_t, out_m, out_m2, out_hit)

    def _thickness_block(self, p, n, sig, hint, cap):
        N = len(p)
        dirv = n * sig[:, None]
        nxy = np.hypot(dirv[:, 0], dirv[:, 1])
        t_hi = hint * (1 + 1e-9) + 1e-9
        t = np.full(N, np.nan)
        lo = np.zeros(N)
        flo = np.full(N, np.nan)
        hi = np.full(N, np.nan)
        fhi = np.full(N, np.nan)
        pend = np.arange(N)
        # the candidate pairs of each point, from the round that bracketed it: they hold every
        # segment that can be below the ray anywhere on [0, t_hi], hence at the root too
        PP, PS = [], []
        while pend.size:
            tp = t_hi[pend]
            ext = nxy[pend] * tp
            zcap = p[pend, 2] + np.maximum(dirv[pend, 2], 0.0) * tp
            pi, si = self._pairs(p[pend, 0], p[pend, 1], ext, zcap)
            # samples 0, tp/S, ..., tp: the first sign change brackets the first crossing
            ts = tp[:, None] * (np.arange(RAY_SAMPLES + 1) / RAY_SAMPLES)[None, :]
            fs = self._f(p[pend], dirv[pend], sig[pend], ts, pi, si)
            pos = fs >= 0
            first = np.argmax(pos, axis=1)
            has = pos.any(axis=1)
            at0 = has & (first == 0)
            t[pend[at0]] = 0.0          # p already on the other side: thickness 0
            br = has & (first > 0)
            k = first[br]
            rows = np.nonzero(br)[0]
            lo[pend[br]] = ts[rows, k - 1]
            flo[pend[br]] = fs[rows, k - 1]
            hi[pend[br]] = ts[rows, k]
            fhi[pend[br]] = fs[rows, k]
            keep = has[pi]
            PP.append(pend[pi[keep]])
            PS.append(si[keep])
            grow = ~has & (tp < cap * (1 - 1e-12))
            t_hi[pend[grow]] = np.minimum(tp[grow] * 4, cap)
            pend = pend[grow]
        gp = np.concatenate(PP) if PP else np.zeros(0, np.int64)
        gs = np.concatenate(PS) if PS else np.zeros(0, np.int64)
        if len(PP) > 1:
            o = np.argsort(gp, kind="stable")
            gp, gs = gp[o], gs[o]
        todo = np.nonzero(np.isfinite(hi) & np.isnan(t))[0]
        if todo.size:
            remap = np.full(N, -1, np.int64)
            remap[todo] = np.arange(todo.size)
            sel = remap[gp] >= 0
            pi, si = remap[gp[sel]], gs[sel]
            a, b = lo[todo].copy(), hi[todo].copy()
            fa, fb = flo[todo].copy(), fhi[todo].copy()
            side = np.zeros(todo.size, np.int8)
            act = np.ones(todo.size, bool)
            nact = todo.size
            for _ in range(80):
                ia = np.nonzero(act)[0]
                if ia.size == 0:
                    break
                if ia.size < nact:
                    # the active points' pairs, from the last round's (the same pairs in the
                    # same order as from all of them)
                    m = act[pi]
                    pi, si = pi[m], si[m]
                    nact = ia.size
                den = fb[ia] - fa[ia]
                with np.errstate(invalid="ignore", divide="ignore"):
                    tt = np.where(np.isfinite(den) & (den > 0),
                                  (a[ia] * fb[ia] - b[ia] * fa[ia]) / np.where(den > 0, den, 1),
                                  0.5 * (a[ia] + b[ia]))
                tt = np.where(np.isfinite(tt), np.clip(tt, a[ia], b[ia]), 0.5 * (a[ia] + b[ia]))
                if ia.size == todo.size:
                    qi, qs = pi, si
                else:
                    rm = np.full(todo.size, -1, np.int64)
                    rm[ia] = np.arange(ia.size)
                    qi, qs = rm[pi], si
                ft = self._f(p[todo[ia]], dirv[todo[ia]], sig[todo[ia]], tt[:, None],
                             qi, qs)[:, 0]
                neg = ft < 0
                na, nb = np.where(neg, tt, a[ia]), np.where(neg, b[ia], tt)
                # Illinois: halve the retained end's value when the same side is kept twice
                nfa = np.where(neg, ft, np.where(side[ia] == 1, fa[ia] * 0.5, fa[ia]))
                nfb = np.where(neg, np.where(side[ia] == -1, fb[ia] * 0.5, fb[ia]), ft)
                side[ia] = np.where(neg, -1, 1)
                a[ia], b[ia], fa[ia], fb[ia] = na, nb, nfa, nfb
                act[ia[(nb - na < RAY_TOL) | (ft == 0)]] = False
            t[todo] = b
        # the hit: the move that is lowest there (from the same candidate pairs)
        ok = np.isfinite(t)
        mv = np.full(N, -1, np.int64)
        mv2 = np.full(N, -1, np.int64)
        hit = np.full((N, 3), np.nan)
        if ok.any():
            k = np.nonzero(ok)[0]
            q = p[k] + t[k, None] * dirv[k]
            remap = np.full(N, -1, np.int64)
            remap[k] = np.arange(k.size)
            sel = remap[gp] >= 0
            z, arg, arg2 = self._lowest(q[:, 0], q[:, 1], remap[gp[sel]], gs[sel], k.size)
            zero = t[k] == 0     # points on the other side: their own pairs were not kept
            if zero.any():
                kz = np.nonzero(zero)[0]
                pz, sz = self._pairs(q[kz, 0], q[kz, 1], np.zeros(kz.size), q[kz, 2] + 1e-6)
                _, az, az2 = self._lowest(q[kz, 0], q[kz, 1], pz, sz, kz.size)
                arg[kz], arg2[kz] = az, az2
            mv[k] = np.where(arg >= 0, self.seg_move[np.maximum(arg, 0)], -1)
            mv2[k] = np.where(arg2 >= 0, self.seg_move[np.maximum(arg2, 0)], -1)
            hit[k] = q
        return t, mv, mv2, hit

    def _f(self, p, dirv, sig, ts, pi, si):
        """f(t) = sigma ((p + t d)_z - M((p + t d)_xy)) at ts (N, S) for the pairs given."""
        N, S = ts.shape
        qx = p[:, 0:1] + ts * dirv[:, 0:1]
        qy = p[:, 1:2] + ts * dirv[:, 1:2]
        qz = p[:, 2:3] + ts * dirv[:, 2:3]
        M = self._top(qx, qy).reshape(N, S)
        if pi.size and self._kernel_ok(N * S, thickness=True):
            # the same minimum; segments whose distance bound is above the top are skipped
            # (their envelope is above it: min(top, .) is the same)
            best, _, _ = self._kernel_pairs(qx.ravel(), qy.ravel(), pi, si, N,
                                            np.ascontiguousarray(M.ravel()), False, S)
            M = np.minimum(M, best.reshape(N, S))
        elif pi.size:
            k = pi.size
            e = _envelope_columns(qx[pi].ravel(), qy[pi].ravel(),
                                  self._columns()[:, np.repeat(si, S)]).reshape(k, S)
            starts = np.flatnonzero(np.r_[True, pi[1:] != pi[:-1]])
            M[pi[starts]] = np.minimum(M[pi[starts]], np.minimum.reduceat(e, starts, axis=0))
        return sig[:, None] * (qz - M)


__all__ = ["MachinedSurface", "Thickness", "envelope_pairs"]
