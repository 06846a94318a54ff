"""Scallop map and statistics, with crests reconstructed between grid nodes.

Scallop = the material left between passes inside the region the program finishes, measured
along the design normal (the normal deviation of :mod:`sim.analysis.deviation`, positive part).

Finished region: nodes inside the design footprint whose final height was produced by a feed
move (provenance >= 0 and not a rapid), eroded by an optional boundary ``margin`` (mm) from the
edge of that region.

Crest reconstruction (why the maximum does not depend on where the nodes fall): a scallop crest
is where the envelopes of two neighbouring moves meet, and it almost never falls on a node, so
the node maximum underestimates the scallop by up to ``slope * dx``.  For every pair of
adjacent nodes (along x and along y) that are both in the finished region and were produced by
different moves ``a`` and ``b`` (the provenance map says which), we know that at the first node
``env_a <= env_b`` and at the second ``env_b <= env_a``, where ``env_m(x, y)`` is the exact lower
envelope of the tool swept along move ``m`` (the tool of that move, the move's straight
segments from ``sim.gcode.linearize``).  The crest point on that grid edge is the root of
``env_a - env_b``, found by the Illinois (regula falsi) method to 1e-12 mm; its height is
``min(env_a, env_b)`` there, and its normal deviation is computed exactly like the nodes'
(closest point on the design).  The reported ``max`` is the largest of the node values and the
crest values.  Every crest line crosses grid edges at a spacing of at most ``dx * sqrt(2)``
along it, so the maximum over a crest is sampled with a relative error ~ (dx * crest
curvature)^2, independent of the grid offset; for the straight and circular crests of raster
finishing it is exact.  On grids finer than 0.04 mm the edges are sampled every
``0.04 / dx``-th along each crest (all edges across it are still crossed at that spacing, and
every edge next to a node in the top 0.1 % of the scallop map is kept), so the crest maximum is
sampled every 0.04 mm along the crest.  Assumption: between the two nodes no third move is lower than both
(true for rasters; a third move there would only lower the crest, making the estimate an
upper bound).
"""
from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from cam.arrays import nonzero_2d


# ---------------------------------------------------------------- envelopes per point

def ball_segment_envelope(x, y, p0, p1, R):
    """Lowest z of a ball of radius R (tip positions p0 -> p1) above points (x, y).

    Vectorised per point: ``p0``, ``p1`` arrays (N, 3), ``R`` scalar or (N,).  +inf out of reach.
    Exact: lowest point of the capsule (centres p + R z) on the vertical line through (x, y).
    """
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    R = np.broadcast_to(np.asarray(R, float), x.shape)
    c0 = np.array(p0, float, copy=True)
    c1 = np.array(p1, float, copy=True)
    c0[..., 2] += R
    c1[..., 2] += R
    R2 = R * R
    best = np.full(x.shape, np.inf)
    for c in (c0, c1):
        d2 = (x - c[..., 0]) ** 2 + (y - c[..., 1]) ** 2
        ok = d2 <= R2
        best = np.where(ok, np.minimum(best, c[..., 2] - np.sqrt(np.where(ok, R2 - d2, 0.0))),
                        best)
    d = c1 - c0
    L = np.sqrt(np.einsum("...i,...i->...", d, d))
    Ls = np.where(L > 0, L, 1.0)
    ex, ey, ez = d[..., 0] / Ls, d[..., 1] / Ls, d[..., 2] / Ls
    wx = x - c0[..., 0]
    wy = y - c0[..., 1]
    a = 1.0 - ez * ez
    bxy = wx * ex + wy * ey
    # a s^2 - 2 s ez bxy + (wx^2 + wy^2 - bxy^2 - R^2) = 0, s = z - c0z
    cc = wx * wx + wy * wy - bxy * bxy - R2
    disc = (ez * bxy) ** 2 - a * cc
    okc = (L > 0) & (a > 1e-14) & (disc >= 0)
    asafe = np.where(okc, a, 1.0)
    s = (ez * bxy - np.sqrt(np.where(okc, disc, 0.0))) / asafe
    t = (bxy + s * ez) / Ls
    okc &= (t >= 0) & (t <= 1)
    best = np.where(okc, np.minimum(best, c0[..., 2] + s), best)
    return best


@dataclass
class MoveGeometry:
    """Straight segments per move (CSR) and the tool of each move."""

    segments: np.ndarray   # (N, 2, 3) tool-tip positions
    start: np.ndarray      # (n_moves,) first segment of each move
    count: np.ndarray      # (n_moves,) number of segments
    radius: np.ndarray     # (n_moves,) tool radius per move (NaN: no tool)
    corner: np.ndarray     # (n_moves,) corner radius per move

    @classmethod
    def build(cls, n_moves, segments, seg_move, radius, corner):
        seg_move = np.asarray(seg_move, np.int64)
        order = np.argsort(seg_move, kind="stable")
        segments = np.asarray(segments, float)[order]
        seg_move = seg_move[order]
        count = np.bincount(seg_move, minlength=n_moves)[:n_moves]
        start = np.concatenate([[0], np.cumsum(count)[:-1]])
        return cls(segments, start.astype(np.int64), count.astype(np.int64),
                   np.broadcast_to(np.asarray(radius, float), (n_moves,)).copy(),
                   np.broadcast_to(np.asarray(corner, float), (n_moves,)).copy())

    def envelope(self, x, y, mv):
        """Exact envelope height of move ``mv[k]`` at ``(x[k], y[k])`` (vectorised)."""
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        mv = np.asarray(mv, np.int64)
        out = np.full(x.shape, np.inf)
        cnt = self.count[mv]
        st = self.start[mv]
        R = self.radius[mv]
        r = self.corner[mv]
        ball = np.isclose(r, R)
        kmax = int(cnt.max()) if cnt.size else 0
        for k in range(kmax):
            sel = np.nonzero(cnt > k)[0]
            if sel.size == 0:
                break
            seg = self.segments[st[sel] + k]
            b = ball[sel]
            if b.all():
                e = ball_segment_envelope(x[sel], y[sel], seg[:, 0], seg[:, 1], R[sel])
            else:
                e = np.full(sel.size, np.inf)
                bi = np.nonzero(b)[0]
                if bi.size:
                    e[bi] = ball_segment_envelope(x[sel][bi], y[sel][bi], seg[bi, 0],
                                                  seg[bi, 1], R[sel][bi])
                e[~b] = _generic_envelope(x[sel][~b], y[sel][~b], seg[~b], R[sel][~b],
                                          r[sel][~b])
            out[sel] = np.minimum(out[sel], e)
        return out


def _generic_envelope(x, y, seg, R, r):
    """Flat/bull envelope via kernels.reference.segment_envelope, grouped by segment."""
    from kernels.reference import segment_envelope

    out = np.full(x.shape, np.inf)
    key = np.ascontiguousarray(np.concatenate([seg.reshape(len(seg), 6), R[:, None], r[:, None]],
                                              axis=1))
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    inv = np.asarray(inv).ravel()
    for g in range(len(uniq)):
        sel = np.nonzero(inv == g)[0]
        k = uniq[g]
        out[sel] = segment_envelope(x[sel], y[sel], k[0:3], k[3:6], float(k[6]), float(k[7]))
    return out


# ---------------------------------------------------------------- finished region

def finished_region(inside, move_map, move_kind, margin_mm: float = 0.0, dx: float = 1.0):
    """Nodes in the design footprint finished by a feed move, eroded by ``margin_mm``."""
    mv = np.asarray(move_map)
    kind = np.asarray(move_kind)
    # one gather through a lookup table (index -1, nothing cut, maps to its last entry)
    lut = np.append(kind != 0, False)
    feed = lut[mv]
    region = np.asarray(inside, bool) & feed
    if margin_mm and margin_mm > 0:
        try:
            from scipy.ndimage import distance_transform_edt
            region = distance_transform_edt(region) * dx > margin_mm
        except ImportError:  # pragma: no cover - scipy is in the test extras
            k = int(np.ceil(margin_mm / dx))
            reg = region.copy()
            for _ in range(k):
                nxt = reg.copy()
                nxt[1:] &= reg[:-1]
                nxt[:-1] &= reg[1:]
                nxt[:, 1:] &= reg[:, :-1]
                nxt[:, :-1] &= reg[:, 1:]
                nxt[0] = nxt[-1] = False
                nxt[:, 0] = nxt[:, -1] = False
                reg = nxt
            region = reg
    return region


# ---------------------------------------------------------------- crests

@dataclass
class Crests:
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    move_a: np.ndarray
    move_b: np.ndarray


def reconstruct_crests(move_map, region, x0, y0, dx, geom: MoveGeometry,
                       max_iter: int = 60, tol: float = 1e-12, every: int = 1,
                       hot=None, origin=(0, 0), box=None) -> Crests:
    """Crest points on the grid edges between nodes of different moves (see module doc).

    ``every`` > 1 keeps only every ``every``-th edge *along* each crest (edges across crests
    running along x are taken in every ``every``-th column, and vice versa), plus every edge
    touching a ``hot`` node (bool map); the crossing of each kept edge is still exact.
    A window of a larger grid: ``origin`` (j0, i0), multiples of ``every``, is its first
    node (coordinates as on the whole grid), ``box`` (j0, j1, i0, i1; window indices) keeps
    the edges whose first node lies in it (a tile's edges, once each over the tiles).
    """
    mv = np.asarray(move_map)
    region = np.asarray(region, bool)
    ny, nx = mv.shape
    xa, ya, xb, yb, ma, mb = [], [], [], [], [], []
    hj = hi = None
    if every > 1 and hot is not None:
        hj, hi = nonzero_2d(hot)            # sparse: the top 0.1 % of the scallop map
    for axis in (0, 1):
        # edges (ja, ia) -> (ja + (axis == 0), ia + (axis == 1)); the kept lines first (every
        # ``every``-th line across the edge direction), evaluated on those lines only
        if axis == 1:
            Rg, Mv = region[::every, :], mv[::every, :]
            cand = Rg[:, :-1] & Rg[:, 1:] & (Mv[:, :-1] != Mv[:, 1:]) \
                & (Mv[:, :-1] >= 0) & (Mv[:, 1:] >= 0)
            jj, ii = nonzero_2d(cand)
            jj = jj * every
        else:
            Rg, Mv = region[:, ::every], mv[:, ::every]
            cand = Rg[:-1, :] & Rg[1:, :] & (Mv[:-1, :] != Mv[1:, :]) \
                & (Mv[:-1, :] >= 0) & (Mv[1:, :] >= 0)
            jj, ii = nonzero_2d(cand)
            ii = ii * every
        if hj is not None and hj.size:
            # plus every edge touching a hot node (not on a kept line already)
            if axis == 1:
                ej = np.concatenate([hj, hj])
                ei = np.concatenate([hi - 1, hi])
                ok = (ei >= 0) & (ei < nx - 1) & (ej % every != 0)
            else:
                ej = np.concatenate([hj - 1, hj])
                ei = np.concatenate([hi, hi])
                ok = (ej >= 0) & (ej < ny - 1) & (ei % every != 0)
            ej, ei = ej[ok], ei[ok]
            bj, bi = (ej + 1, ei) if axis == 0 else (ej, ei + 1)
            ok = region[ej, ei] & region[bj, bi] & (mv[ej, ei] != mv[bj, bi]) \
                & (mv[ej, ei] >= 0) & (mv[bj, bi] >= 0)
            lin = np.unique(ej[ok].astype(np.int64) * nx + ei[ok])
            jj = np.concatenate([jj, lin // nx])
            ii = np.concatenate([ii, lin % nx])
        if box is not None:
            keep = (jj >= box[0]) & (jj < box[1]) & (ii >= box[2]) & (ii < box[3])
            jj, ii = jj[keep], ii[keep]
        if axis == 1:
            ja, ia, jb, ib = jj, ii, jj, ii + 1
        else:
            ja, ia, jb, ib = jj, ii, jj + 1, ii
        oj, oi = origin
        xa.append(x0 + (ia + oi) * dx)
        ya.append(y0 + (ja + oj) * dx)
        xb.append(x0 + (ib + oi) * dx)
        yb.append(y0 + (jb + oj) * dx)
        ma.append(mv[ja, ia])
        mb.append(mv[jb, ib])
    xa, ya, xb, yb = (np.concatenate(v).astype(float) for v in (xa, ya, xb, yb))
    ma, mb = (np.concatenate(v).astype(np.int64) for v in (ma, mb))
    empty = np.zeros(0)
    if xa.size == 0:
        return Crests(empty, empty, empty, ma, mb)
    # each edge's root depends on that edge alone, whichever way it is found, so a tile's
    # crests are the whole map's: the ball tools' edges go to the kernel (when it runs),
    # the others to the NumPy iteration, and the results are joined in edge order
    ball = _ball_edges(ma, mb, geom)
    use_k = ball & _crest_kernel_ok()
    parts = []
    for sel, fn in ((use_k, _crest_roots_kernel), (~use_k, _crest_roots_numpy)):
        e = np.flatnonzero(sel)
        if e.size:
            *vals, pos = fn(xa[e], ya[e], xb[e], yb[e], ma[e], mb[e], geom, max_iter, tol)
            parts.append((e[pos], vals))
    if len(parts) == 1:
        return Crests(*parts[0][1])
    order = np.argsort(np.concatenate([p[0] for p in parts]), kind="stable")
    return Crests(*(np.concatenate([p[1][k] for p in parts])[order] for k in range(5)))


def _crest_roots_numpy(xa, ya, xb, yb, ma, mb, geom, max_iter, tol):
    """:func:`_crest_roots` with the edges split between threads in contiguous ranges (NumPy
    releases the GIL) and the results joined in order -- the same values as one pass."""
    n = xa.size
    threads = 2 if (n >= CREST_THREAD_EDGES and (os.cpu_count() or 1) > 1) else 1
    parts = max(threads, -(-n // CREST_CHUNK_EDGES))   # cache-sized ranges, in order
    cuts = [n * k // parts for k in range(parts + 1)]
    args = [tuple(v[c0:c1] for v in (xa, ya, xb, yb, ma, mb)) + (geom, max_iter, tol)
            for c0, c1 in zip(cuts[:-1], cuts[1:])]
    if threads > 1:
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(max_workers=threads) as ex:
            res = list(ex.map(lambda a_: _crest_roots(*a_), args))
    else:
        res = [_crest_roots(*a_) for a_ in args]
    for r, c0 in zip(res, cuts):
        r[5] += c0
    return tuple(np.concatenate([r[k] for r in res]) for k in range(6))


def crest_candidates(design, heightfield, feet, c: Crests, floor: float):
    """The crests ``c`` that can hold a scallop above ``floor`` (mm), as two candidate sets
    ((points (M, 3), upper bounds (M,)) or (None, None)): over the footprint, the signed
    distance to the design (a point over a height field is no farther from it than from its
    vertical foot, and the thickness at its foot is no larger than that distance: the
    vertical excess bounds it, so only crests above ``floor`` vertically are measured);
    outside it (the steep edge's band), the distance to the design at interior feet
    (``feet``: :class:`sim.analysis.extremes.DesignFeet`)."""
    from sim.analysis.deviation import _query_threads, signed_distance_points
    q = _query_threads(heightfield, c.x, c.y, min(2, os.cpu_count() or 1))
    ins = np.asarray(q.inside, bool)
    vert = c.z - np.where(ins, np.asarray(q.z, float), np.nan)
    with np.errstate(invalid="ignore"):
        inn = np.nonzero(ins & (vert > floor))[0]
    out = np.nonzero(~ins)[0]
    res = [(None, None), (None, None)]
    if inn.size:
        # their heights are known from the query above (the same values as a new query)
        d, _ = signed_distance_points(design, heightfield, c.x[inn], c.y[inn], c.z[inn],
                                      query=_subquery(q, inn))
        ok = np.isfinite(d) & (d > floor)
        res[0] = (np.stack([c.x[inn][ok], c.y[inn][ok], c.z[inn][ok]], axis=1), d[ok])
    if out.size:
        Po = np.stack([c.x[out], c.y[out], c.z[out]], axis=1)
        _, _, _, do, eo = feet.feet(Po, k=2)
        oko = np.isfinite(do) & (do > floor) & ~eo
        res[1] = (Po[oko], do[oko])
    return res


def _subquery(q, idx):
    """The height query ``q`` (raveled fields) at the points ``idx``."""
    return type(q)(*(np.asarray(f)[idx] for f in q))


#: crest roots of ball tools in the parallel kernel (False: the NumPy iteration for all)
CREST_KERNEL = True


def _ball_edges(ma, mb, geom):
    """Edges whose two moves both have a ball tool (the crest kernel's case)."""
    R, r = geom.radius, geom.corner
    ball = np.isfinite(R) & np.isclose(r, R)
    return ball[ma] & ball[mb]


def _crest_kernel_ok() -> bool:
    if not CREST_KERNEL:
        return False
    from sim.analysis.deviation import _kernel_ok
    return _kernel_ok(np.zeros((1, 1)), min_nodes=0)


def _crest_roots_kernel(xa, ya, xb, yb, ma, mb, geom, max_iter, tol):
    """:func:`_crest_roots` of ball-tool edges in one row-parallel Taichi kernel
    (``kernels.analysis.crest_roots``: the same terms and iteration; each edge's result is
    that edge's alone): (x, y, z, move_a, move_b, edge position) of the crests found."""
    from kernels import analysis as KA
    # per segment: the ball centres at both ends with the move's radius, as
    # ball_segment_envelope forms them, the unit direction and the length
    seg_move = np.repeat(np.arange(geom.count.size), geom.count)
    Rs = geom.radius[seg_move]
    c0 = np.array(geom.segments[:, 0], float, copy=True)
    c1 = np.array(geom.segments[:, 1], float, copy=True)
    c0[:, 2] += Rs
    c1[:, 2] += Rs
    d = c1 - c0
    L = np.sqrt(np.einsum("...i,...i->...", d, d))
    Ls = np.where(L > 0, L, 1.0)
    segs = np.concatenate([c0, c1, d / Ls[:, None], Ls[:, None], L[:, None]], axis=1)
    seglen = np.hypot(xb - xa, yb - ya)
    t, z, state = KA.crest_roots(xa, ya, xb, yb, ma, mb, seglen, segs, geom.start,
                                 geom.count, geom.radius * geom.radius, max_iter, tol)
    good = state == 1
    t = t[good]
    px = xa[good] + t * (xb[good] - xa[good])
    py = ya[good] + t * (yb[good] - ya[good])
    return px, py, z[good], ma[good], mb[good], np.flatnonzero(good)


CREST_THREAD_EDGES = 50_000   # two threads from this many edges
CREST_CHUNK_EDGES = 1 << 15    # edges per range (the working set stays in cache)


def _crest_roots(xa, ya, xb, yb, ma, mb, geom, max_iter, tol):
    """Illinois root of env_a - env_b on each edge (a -> b); [x, y, z, move_a, move_b, edge
    position] of the crests found."""

    def g(t, idx):
        px = xa[idx] + t * (xb[idx] - xa[idx])
        py = ya[idx] + t * (yb[idx] - ya[idx])
        ea = geom.envelope(px, py, ma[idx])
        eb = geom.envelope(px, py, mb[idx])
        return ea - eb, np.minimum(ea, eb)

    allidx = np.arange(xa.size)
    f0, _ = g(np.zeros(xa.size), allidx)
    f1, _ = g(np.ones(xa.size), allidx)
    # keep edges with a sign change (a lower at A, b lower at B)
    ok = (f0 <= 0) & (f1 >= 0) & ~(np.isinf(f0) & np.isinf(f1))
    idx = np.nonzero(ok)[0]
    lo = np.zeros(idx.size)
    hi = np.ones(idx.size)
    flo = f0[idx].copy()
    fhi = f1[idx].copy()
    t = np.full(idx.size, 0.5)
    zc = np.full(idx.size, np.nan)
    side = np.zeros(idx.size, np.int8)
    active = np.ones(idx.size, bool)
    for _ in range(max_iter):
        a = np.nonzero(active)[0]
        if a.size == 0:
            break
        fl, fh = flo[a], fhi[a]
        finite = np.isfinite(fl) & np.isfinite(fh) & (fh - fl > 0)
        with np.errstate(invalid="ignore"):   # inf * 0 where an end is out of reach
            tt = np.where(finite, (lo[a] * fh - hi[a] * fl) / np.where(finite, fh - fl, 1.0),
                          0.5 * (lo[a] + hi[a]))
        tt = np.clip(tt, lo[a], hi[a])
        ft, zt = g(tt, idx[a])
        t[a] = tt
        zc[a] = zt
        neg = ft < 0
        # Illinois: halve the retained end's value when the same side is kept twice
        lo_new = np.where(neg, tt, lo[a])
        hi_new = np.where(neg, hi[a], tt)
        flo_new = np.where(neg, ft, np.where(side[a] == 1, flo[a] * 0.5, flo[a]))
        fhi_new = np.where(neg, np.where(side[a] == -1, fhi[a] * 0.5, fhi[a]), ft)
        side[a] = np.where(neg, -1, 1)
        lo[a], hi[a], flo[a], fhi[a] = lo_new, hi_new, flo_new, fhi_new
        seglen = np.hypot(xb[idx[a]] - xa[idx[a]], yb[idx[a]] - ya[idx[a]])
        done = (np.abs(ft) < tol) | ((hi[a] - lo[a]) * seglen < tol)
        active[a[done]] = False
    px = xa[idx] + t * (xb[idx] - xa[idx])
    py = ya[idx] + t * (yb[idx] - ya[idx])
    good = np.isfinite(zc)
    return [px[good], py[good], zc[good], ma[idx][good], mb[idx][good], idx[good]]


# ---------------------------------------------------------------- analysis

@dataclass
class ScallopResult:
    map: np.ndarray          # (ny, nx) scallop along the normal (>= 0) in the region, NaN out
    region: np.ndarray       # bool
    max: float | None
    max_xy: tuple | None
    max_nodes: float | None  # node-only maximum, for comparison
    max_moves: tuple         # move indices whose envelopes form the maximum
    mean: float | None
    rms: float | None
    p99: float | None
    crests: int
    margin_mm: float
    region_nodes: int | None = None   # region.sum(), when known
    extreme: object = None            # sim.analysis.extremes.Extreme of the maximum, when exact
    candidates: int = 0               # points handed to the exact step
    # (count, min, max) of the finite normal deviations in the region (min/max None when
    # there are none), when the scallop pass found them (the scallop image's histogram)
    normal_range: tuple | None = None

    def _max_at(self):
        if self.max_xy is None:
            return None
        e = self.extreme
        if e is None:
            return {"x": self.max_xy[0], "y": self.max_xy[1]}
        return {"x": e.point[0], "y": e.point[1], "z": e.point[2], "normal": list(e.normal),
                "thickness_mm": e.value, "surface_point": list(e.hit)}

    def to_json(self) -> dict:
        return {"max": self.max, "p99": self.p99, "mean": self.mean, "rms": self.rms,
                "max_at": self._max_at(),
                "max_nodes_only": self.max_nodes, "max_moves": list(self.max_moves), "crest_points": self.crests,
                "margin_mm": self.margin_mm,
                "region_nodes": int(self.region.sum() if self.region_nodes is None
                                    else self.region_nodes),
                "method": ("thickness along the design normal on the exact machined surface "
                           "(candidates: nodes and crests between nodes; best exact value, "
                           "refined between samples)" if self.extreme is not None else
                           "normal deviation at nodes + crests reconstructed between nodes "
                           "from the two neighbouring moves' exact envelopes")}


def _sums(a):
    """(count, sum, sum of squares) of the non-NaN values of map ``a``, in row blocks."""
    rows = max(1, (1 << 20) // max(a.shape[1], 1))
    n, s1, s2 = 0, 0.0, 0.0
    for j0 in range(0, a.shape[0], rows):
        b = a[j0:j0 + rows]
        b = b[~np.isnan(b)]
        n += b.size
        s1 += float(b.sum())
        s2 += float(np.dot(b, b))
    return n, s1, s2


def _high_percentiles(a, n, qs):
    """``np.percentile`` (linear) of the ``n`` non-NaN values of map ``a`` at the high ``qs``
    (>= 90), from the values above a threshold taken on a strided sample (exact: the upper
    tail is the set of the largest values); the whole set when the tail comes out short."""
    flat = a.reshape(-1)
    qmin = min(qs)
    if n < 200_000 or qmin < 90:
        v = flat[~np.isnan(flat)]
        return tuple(float(x) for x in np.percentile(v, qs))
    samp = flat[:: max(1, flat.size // 200_000)]
    samp = samp[~np.isnan(samp)]
    ranks = []
    for q in qs:
        pos = (n - 1) * (q / 100.0)
        r0 = int(np.floor(pos))
        ranks.append((r0, min(r0 + 1, n - 1), pos - r0))
    lo_rank = min(r[0] for r in ranks)
    tail = None
    if samp.size > 1000:
        t = np.percentile(samp, max(0.0, qmin - 1.0))
        with np.errstate(invalid="ignore"):
            tail = flat[flat >= t]
        if tail.size < n - lo_rank:
            tail = None
    if tail is None:
        v = flat[~np.isnan(flat)]
        return tuple(float(x) for x in np.percentile(v, qs))
    off = n - tail.size        # rank (ascending, among all n) of the tail's smallest value
    kth = sorted({k - off for r in ranks for k in r[:2]})
    part = np.partition(tail, kth)
    out = []
    for r0, r1, frac in ranks:
        lo, hi = part[r0 - off], part[r1 - off]
        out.append(float(lo + (hi - lo) * frac))
    return tuple(out)


CREST_SPACING_MM = 0.04   # along-crest sampling of the crest reconstruction on fine grids


def _crest_sampling(crest_spacing_mm, dx, region, smap, p999):
    """(every, hot): the crest edges kept along each crest (every ``every``-th) and the nodes
    in the top 0.1 % of the scallop map whose edges are all kept (None when every edge is)."""
    every = max(1, int(round(crest_spacing_mm / dx)))
    hot = None
    if every > 1:
        with np.errstate(invalid="ignore"):
            hot = region & (smap >= p999)
    return every, hot


def analyse_scallop(dev_maps, move_map, moves, x0, y0, dx, design, heightfield,
                    geom: MoveGeometry | None, margin_mm: float = 0.0,
                    crests: bool = True, crest_spacing_mm: float = CREST_SPACING_MM,
                    min_kernel_nodes=None, exact=None) -> ScallopResult:
    """Scallop map and statistics (mm) from deviation maps and provenance (maps of at least
    ``min_kernel_nodes`` nodes, default ``sim.analysis.deviation.KERNEL_STATS_NODES``, in one
    row-parallel kernel pass; the same values, sums rounded in another order)."""
    from sim.analysis.deviation import signed_distance_points

    from sim.analysis.deviation import _kernel_ok
    nd = dev_maps.normal
    nrange = None
    if _kernel_ok(nd, min_nodes=min_kernel_nodes) and np.shape(move_map) == nd.shape:
        # one row-parallel pass: region, scallop map, sums and the first maximum per row
        from kernels import analysis as KA
        if margin_mm and margin_mm > 0:
            region = finished_region(dev_maps.inside, move_map, moves["kind"], margin_mm, dx)
            inside, lut = region, np.ones(len(moves) + 1, bool)
        else:
            inside, lut = dev_maps.inside, np.append(np.asarray(moves["kind"]) != 0, False)
        smap, region, rows, arg = KA.scallop_rows(nd, inside, move_map, lut)
        nf = rows[:, 4] > 0
        nrange = (int(rows[:, 4].sum()), float(rows[nf, 5].min()) if nf.any() else None,
                  float(rows[nf, 6].max()) if nf.any() else None)
        n_reg = int(rows[:, 0].sum())
        s1, s2 = float(rows[:, 1].sum()), float(rows[:, 2].sum())
        if n_reg:
            rmax = rows[:, 3]
            jk = int(np.flatnonzero(rmax == rmax.max())[0])
            ik = int(arg[jk])
    else:
        region = finished_region(dev_maps.inside, move_map, moves["kind"], margin_mm, dx)
        # positive part of the normal deviation in the region (NaN counts as 0 there)
        smap = np.fmax(nd, 0.0)
        np.copyto(smap, np.nan, where=~region)
        n_reg, s1, s2 = _sums(smap)
        if n_reg:
            # first largest node in C order (smap is NaN exactly outside the region)
            from sim.analysis.deviation import nan_argext
            kf = nan_argext(smap, largest=True)
            jk, ik = np.unravel_index(kf, smap.shape)
    if n_reg == 0:
        return ScallopResult(smap, region, None, None, None, (), None, None, None, 0,
                             float(margin_mm), 0, normal_range=nrange)
    best = float(smap[jk, ik])
    best_xy = (float(x0 + ik * dx), float(y0 + jk * dx))
    node_max = best
    best_moves = (int(np.asarray(move_map)[jk, ik]),)
    p99, p999 = _high_percentiles(smap, n_reg, (99.0, 99.9))
    ncrest = 0
    if exact is not None:
        res = _exact_scallop(smap, region, dev_maps, move_map, moves, x0, y0, dx, design,
                             heightfield, geom, margin_mm, crests, crest_spacing_mm, exact,
                             node_max, (jk, ik), n_reg, s1, s2, p99, p999)
        res.normal_range = nrange
        return res
    if crests and geom is not None:
        every, hot = _crest_sampling(crest_spacing_mm, dx, region, smap, p999)
        c = reconstruct_crests(move_map, region, x0, y0, dx, geom, every=every, hot=hot)
        ncrest = int(c.x.size)
        if ncrest:
            # the normal distance of a point above the surface never exceeds its vertical
            # offset, so only crests whose vertical excess beats the node maximum need the
            # (costlier) closest-point computation
            from sim.analysis.deviation import _query_threads
            q = _query_threads(heightfield, c.x, c.y, min(2, os.cpu_count() or 1))
            vert = c.z - np.where(np.asarray(q.inside, bool), np.asarray(q.z, float), np.nan)
            with np.errstate(invalid="ignore"):
                cand = np.nonzero(vert > best)[0]
            if cand.size:
                d, _ = signed_distance_points(design, heightfield, c.x[cand], c.y[cand],
                                              c.z[cand], query=_subquery(q, cand))
                if np.isfinite(d).any():
                    kc = int(np.nanargmax(d))
                    if d[kc] > best:
                        best = float(d[kc])
                        best_xy = (float(c.x[cand][kc]), float(c.y[cand][kc]))
                        best_moves = (int(c.move_a[cand][kc]), int(c.move_b[cand][kc]))
    return ScallopResult(smap, region, best, best_xy, node_max, best_moves, s1 / n_reg,
                         float(np.sqrt(s2 / n_reg)), p99,
                         ncrest, float(margin_mm), n_reg, normal_range=nrange)


# Beyond the footprint's edge where the design is steep there (n_z < STEEP_EDGE_NZ), finished
# nodes and crests are candidates too, this far (mm, at least 2 nodes) outside: on a steep wall
# the machined surface over the design points next to the edge stands off the wall, beyond the
# edge in xy (by about the thickness times sin(slope)), so no node inside sees it
EDGE_BAND_MM = 0.1
STEEP_EDGE_NZ = 0.9
NODE_CANDIDATES = 4096     # largest region nodes handed to the exact step


def steep_edge_band(inside, normal_z, move_map, move_kind, dx):
    """Finished nodes outside the footprint within EDGE_BAND_MM of its steep edge (bool map),
    or None when the edge is nowhere steep."""
    ins = np.asarray(inside, bool)
    nz = np.asarray(normal_z)
    with np.errstate(invalid="ignore"):
        if not (np.fmin.reduce(nz, axis=None) < STEEP_EDGE_NZ):   # nowhere steep: no band
            return None
    edge = np.zeros_like(ins)
    edge[1:] |= ins[1:] & ~ins[:-1]
    edge[:-1] |= ins[:-1] & ~ins[1:]
    edge[:, 1:] |= ins[:, 1:] & ~ins[:, :-1]
    edge[:, :-1] |= ins[:, :-1] & ~ins[:, 1:]
    with np.errstate(invalid="ignore"):
        edge &= nz < STEEP_EDGE_NZ
    if not edge.any():
        return None
    k = max(2, int(np.ceil(EDGE_BAND_MM / dx)))
    jj, ii = nonzero_2d(edge)
    j0, j1 = max(0, jj.min() - k), min(ins.shape[0], jj.max() + k + 1)
    i0, i1 = max(0, ii.min() - k), min(ins.shape[1], ii.max() + k + 1)
    from scipy.ndimage import maximum_filter
    band = np.zeros_like(ins)
    band[j0:j1, i0:i1] = maximum_filter(edge[j0:j1, i0:i1].astype(np.uint8),
                                        size=2 * k + 1) > 0
    lut = np.append(np.asarray(move_kind) != 0, False)
    band &= ~ins & lut[np.asarray(move_map)]
    return band if band.any() else None


def _node_candidates(smap, node_max, p999=None, hot=None):
    """Flat indices of the region nodes handed to the exact step: those with a scallop of at
    least half the node maximum, the NODE_CANDIDATES largest of them when there are more, in
    decreasing order of value (ties in index order).

    The largest NODE_CANDIDATES are all at or above their smallest value, so when at least
    that many nodes reach ``p999`` (the map's 99.9th percentile; a raster's crests put
    millions of nodes above half the maximum) only those are ranked: the same set as ranking
    every node above half the maximum, without a partition of millions of values."""
    flat = smap.reshape(-1)
    if not node_max > 0:
        return np.zeros(0, np.int64)
    half = 0.5 * node_max
    cand = None
    if p999 is not None and p999 > half:
        # ``hot``, when given, is ``region & (smap >= p999)``: the same nodes (smap is NaN
        # outside the region)
        with np.errstate(invalid="ignore"):
            cand = np.flatnonzero(hot if hot is not None else flat >= p999)
        if cand.size < NODE_CANDIDATES:
            cand = None
    if cand is None:
        with np.errstate(invalid="ignore"):
            cand = np.flatnonzero(flat >= half)
    vals = flat[cand]
    if cand.size > NODE_CANDIDATES:
        # those above the NODE_CANDIDATES-th largest value, then the ones equal to it in
        # index order (the same nodes whichever superset was ranked)
        kth = -np.partition(-vals, NODE_CANDIDATES - 1)[NODE_CANDIDATES - 1]
        above = vals > kth
        tie = np.flatnonzero(vals == kth)[:NODE_CANDIDATES - int(above.sum())]
        keep = np.flatnonzero(above)
        keep = np.sort(np.concatenate([keep, tie]))
        cand, vals = cand[keep], vals[keep]
    # a canonical order (value descending, then index): the exact step's stable sort by
    # bound then sees the same sequence however the candidates were found
    return cand[np.lexsort((cand, -vals))]


def _exact_scallop(smap, region, dev_maps, move_map, moves, x0, y0, dx, design, heightfield,
                   geom, margin_mm, crests, crest_spacing_mm, exact, node_max, jk_ik, n_reg,
                   s1, s2, p99, p999) -> ScallopResult:
    """The scallop maximum settled on the exact surface (:mod:`sim.analysis.extremes`): region nodes and
    crest points (also those just outside the footprint) are candidates whose closest-point
    distances bound the thickness at their feet; the best exact value wins."""
    mv = np.asarray(move_map)
    ny, nx = mv.shape
    # node candidates: the largest values of the scallop map (machined points on the surface)
    every = hot = None
    if crests and geom is not None:
        every, hot = _crest_sampling(crest_spacing_mm, dx, region, smap, p999)
    cand = _node_candidates(smap, node_max, p999, hot)
    cj, ci = np.divmod(cand, nx)
    zc = dev_maps.design_z[cj, ci] + dev_maps.vertical[cj, ci]   # machined z at the nodes
    P = [np.stack([x0 + ci * dx, y0 + cj * dx, zc], axis=1)]
    B = [smap.reshape(-1)[cand]]
    band = None
    if not (margin_mm and margin_mm > 0):
        band = steep_edge_band(dev_maps.inside, dev_maps.normal_z, mv, moves["kind"], dx)
    if band is not None:
        # machined points over the steep edge's band: their closest design points bound the
        # thickness there (interior feet); feet clamped on the edge are evaluated exactly
        bj, bi = nonzero_2d(band)
        zb = np.asarray(exact.surface.height(x0 + bi * dx, y0 + bj * dx)[0])
        Pb = np.stack([x0 + bi * dx, y0 + bj * dx, zb], axis=1)
        _, _, _, db, eb = exact.feet.feet(Pb, k=2)
        # interior feet only: a foot clamped on the edge is no design point's normal through
        # that machined point (the refinement reaches the edge from the interior ones)
        okb = np.isfinite(db) & (db > 0) & ~eb
        P.append(Pb[okb])
        B.append(db[okb])
    ncrest = 0
    if crests and geom is not None:
        # the crest region: finished nodes in the footprint and the steep edge's band
        creg = region if band is None else (region | band)
        c = reconstruct_crests(mv, creg, x0, y0, dx, geom, every=every, hot=hot)
        ncrest = int(c.x.size)
    # the nodes (and the band's machined points) first: their best exact value is the floor
    # below which no crest needs its (costlier) closest point
    P = np.concatenate(P)
    B = np.concatenate(B)
    found = exact.evaluate(P, B, +1)
    floor = max([f[0] for f in found], default=0.0)
    ncand = int(P.shape[0])
    if ncrest:
        P, B = [], []
        for pts, bound in crest_candidates(design, heightfield, exact.feet, c, floor):
            if pts is not None:
                P.append(pts)
                B.append(bound)
        if P:
            P = np.concatenate(P)
            ncand += int(P.shape[0])
            found = exact.evaluate(P, np.concatenate(B), +1, floor, found=found)
    ext = exact.refine(found, +1)
    if ext is None or not ext.value > 0:
        best, best_xy, best_moves = node_max, (float(x0 + jk_ik[1] * dx),
                                               float(y0 + jk_ik[0] * dx)), \
            (int(mv[jk_ik]),)
        ext = None
    else:
        best, best_xy, best_moves = ext.value, (ext.point[0], ext.point[1]), ext.moves
    res = ScallopResult(smap, region, best, best_xy, node_max, best_moves, s1 / n_reg,
                        float(np.sqrt(s2 / n_reg)), p99, ncrest, float(margin_mm), n_reg)
    res.extreme = ext
    res.candidates = ncand
    return res
