"""One pass at the chord tolerance: the planning context (design, drop-cutter, limits) and
the adaptive forward step along a line (segments halved until within delta of the true
CL curve).

Part of :mod:`cam.plan.planner` (see its docstring for the method).
"""
from __future__ import annotations
import math
import numpy as np
from cam.plan.boundary import query_on_box
from cam.plan.cutter_location import (DropResult, cutter_kind, profile_height)


class _Ctx:
    def __init__(self, design, shape, hf, dc, delta, h, floor, Lmax, overrun, warnings, boundary):
        self.design, self.shape, self.hf, self.dc = design, shape, hf, dc
        self.boundary = boundary
        self.delta, self.h, self.floor, self.Lmax, self.overrun = delta, h, floor, Lmax, overrun
        self.warnings = warnings
        self.R, self.r = shape.radius, shape.corner
        self.kind = cutter_kind(shape)
        self.gouge_budget = 0.95 * delta
        self.excess_budget = 0.95 * min(delta, 0.1 * h)
        self.min_seg = 1e-6
        self.worst_dev = 0.0
        self.worst_gouge = 0.0
        self.worst_excess = 0.0
        self.wall_excess = None      # exact worst excess on steep walls along the pass (mm)

    def H(self, d):
        return profile_height(d, self.R, self.r)

    def query(self, x, y):
        """``self.hf.query(x, y)``, the points off the design's xy bounds not asked for
        (:func:`cam.plan.boundary.query_on_box`)."""
        return query_on_box(self.hf, self.design, x, y)

    #: most points whose CL result is kept for exact repeats
    cache_size = 1_000_000

    # true CL height (drop-cutter; where the tool reaches nothing, the per-point floor)
    def cl_z(self, x, y):
        """DropResult of the CL at points (x, y) (flattened).  Every point's result depends on
        that point alone (the drop-cutter, the boundary search and the floor are per point),
        and the planner asks for many points more than once (the pass ends, the side-step
        search's candidates, the verification), so exact (x, y) repeats come from a cache."""
        x = np.atleast_1d(np.asarray(x, float)).reshape(-1)
        y = np.atleast_1d(np.asarray(y, float)).reshape(-1)
        N = x.size
        cache = self.__dict__.setdefault("_cl_cache", {})
        keys = list(zip(x.tolist(), y.tolist()))
        get = cache.get
        rows = [get(k) for k in keys]
        im = [i for i, r in enumerate(rows) if r is None]
        if not im:
            return _rows_result(np.array(rows, dtype=float).reshape(N, 8))
        im = np.array(im, dtype=np.int64)
        res = self._cl_z(x[im], y[im])
        new = np.column_stack([res.z, res.cc, res.patch, res.u, res.w, res.touched])
        if im.size == N:
            out = new
        else:
            out = np.empty((N, 8))
            hit = np.ones(N, bool)
            hit[im] = False
            out[hit] = np.array([r for r in rows if r is not None], dtype=float)
            out[im] = new
        if len(cache) + im.size > self.cache_size:
            cache.clear()
        for i, row in zip(im.tolist(), new.tolist()):
            cache[keys[i]] = row
        return _rows_result(out)

    def _cl_z(self, x, y):
        fl = np.full(x.size, self.floor)
        res = self.dc.drop(x, y, floor=fl, cache=False)     # (cl_z keeps the cache)
        # where the disc reaches over the footprint boundary by less than a few samples of the
        # drop-cutter, its sampling can miss the contact (or the whole sliver of design under
        # the disc): the contact found from the boundary is taken where it is higher
        dist, lb, jn, _ = self.boundary.lower_bound(x, y, self.R, self.r)
        zb = self.boundary.z[jn[:, 0]]
        near = (dist < self.R) & (~res.touched | (lb > res.z + 1e-12))
        if np.any(near):
            i = np.nonzero(near)[0]
            ez, ep, eu, ew = self.boundary.edge_drop(self.design, self.R, self.r, x[i], y[i], self.hf)
            win = ez > np.where(res.touched[i], res.z[i], -np.inf)
            if np.any(win):
                iw = i[win]
                z, patch, u, w = res.z.copy(), res.patch.copy(), res.u.copy(), res.w.copy()
                touched, cc = res.touched.copy(), res.cc.copy()
                z[iw], patch[iw], u[iw], w[iw] = np.maximum(ez[win], fl[iw]), ep[win], eu[win], ew[win]
                touched[iw] = True
                cc[iw] = self.design.evaluate(patch[iw], u[iw], w[iw], order=0).S
                res = res._replace(z=z, patch=patch, u=u, w=w, touched=touched, cc=cc)
        off = ~res.touched
        if np.any(off):
            # out of reach: the boundary is farther than R, so the tool touches nothing at
            # any height; within reach the drop is >= this floor (the nearest boundary point
            # is within R and height() grows with the distance)
            fl[off] = zb[off] - self.boundary.h_rim
            res = res._replace(z=np.where(off, fl, res.z))
        return res

    def reaches(self, x, y, inside):
        """Whether the tool at (x, y) reaches into the design (more than grazing its boundary
        at distance R)."""
        dist, _ = self.boundary.nearest(x, y)
        return np.asarray(inside, bool) | (dist < self.R * (1.0 - 1e-9) - 1e-9)


def _take(res, sel):
    """The rows ``sel`` of a DropResult."""
    return DropResult(*(a[sel] for a in res))


def _rows_result(rows):
    """DropResult from cached rows (z, cc x y z, patch, u, w, touched)."""
    return DropResult(rows[:, 0].copy(), np.ascontiguousarray(rows[:, 1:4]),
                      rows[:, 4].astype(np.int32), rows[:, 5].copy(), rows[:, 6].copy(),
                      rows[:, 7] != 0)


# ---------------------------------------------------------------------------- forward step
def _chord_dev(pa, za, pb, zb, pt, zt):
    """Distance of true CL points (pt, zt) (rows: segments) from the straight segments
    (pa, za)-(pb, zb) in the pass plane, split into (below the true path: gouge side,
    above: excess side).  Euclidean, so a vertical move at a jump of the CL curve counts as
    the small horizontal distance it really has."""
    ax, az = pa[:, None], za[:, None]
    vx, vz = (pb - pa)[:, None], (zb - za)[:, None]
    L2 = vx * vx + vz * vz
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.clip(((pt - ax) * vx + (zt - az) * vz) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    dist = np.hypot(pt - (ax + t * vx), zt - (az + t * vz))
    with np.errstate(invalid="ignore", divide="ignore"):
        zc = az + vz * np.where(vx != 0, (pt - ax) / np.where(vx != 0, vx, 1.0), 0.5)
    below = zt > zc
    return np.where(below, dist, 0.0), np.where(below, 0.0, dist)


def _edge_gouge(ctx: _Ctx, pa, za, pb, zb, pt, zt, cc, touched, xy, perp):
    """The gouge of the straight CL moves along the design normal where the true tool rests
    on or near a trimming edge (a footprint edge or a crease between used faces), as
    ``check`` measures it: kappa dz, dz the vertical distance of the chord below the true CL at
    the same xy, kappa the largest edge factor (the face's n_z at a footprint edge, the crease
    factor at a crease: :meth:`cam.plan.trims.TrimBoundary.edge_factor`) of the edges within
    the lowered tool's reach around the contact.  Where the CL path rolls over an edge the CL curve
    is steep and the chord's Euclidean distance from it (:func:`_chord_dev`) is far below
    dz n_z: entering a part over its edge the ball was measured cutting 0.055 mm along the
    face normal at the edge with a 0.018 mm Euclidean chord error.  Elsewhere the CL surface
    is parallel to the design and the Euclidean distance already bounds dz n_z; there 0.

    pa, za, pb, zb (S,); pt, zt (S, F) the test points' pass parameters and true CL heights;
    cc (S, F, 3), touched (S, F) their contacts; xy(p) -> (x, y); perp (S, F) the Euclidean
    gouge.  Returns (S, F) mm."""
    out = np.zeros(pt.shape)
    kappa_fn = getattr(ctx.boundary, "edge_factor", None)
    if kappa_fn is None:
        return out
    with np.errstate(invalid="ignore", divide="ignore"):
        zc = za[:, None] + (zb - za)[:, None] * (pt - pa[:, None]) / np.where(
            pb != pa, pb - pa, 1.0)[:, None]
    dz = np.maximum(zt - zc, 0.0)
    X, Y = xy(pt)
    reach = np.hypot(cc[..., 0] - X, cc[..., 1] - Y) <= ctx.R * (1 + 1e-9)
    # kappa <= 1 / 0.2: only where kappa dz could exceed the Euclidean gouge
    cand = (touched & reach & (5.0 * dz > perp) & (dz > 0.02 * ctx.gouge_budget)
            & np.all(np.isfinite(cc), axis=-1))
    if not np.any(cand):
        return out
    i = np.nonzero(cand.ravel())[0]
    d = dz.ravel()[i]
    c = cc.reshape(-1, 3)[i]
    # the lowered tool reaches the design where its clearance above it is below kappa dz:
    # within (R - r) + sqrt(2 r kappa dz) of the contact (a flat bottom: its whole disc)
    rad = np.minimum(ctx.R, (ctx.R - ctx.r) + np.sqrt(2.0 * max(ctx.r, 1e-9) * 5.0 * d))
    kap = kappa_fn(c[:, :2], np.maximum(rad, 0.02))
    flat = out.reshape(-1)
    flat[i] = kap * d
    return flat.reshape(pt.shape)


def _insert_points(P, Z, CC, T, pm, rt, j):
    """Insert pass parameters ``pm`` (drop results ``rt`` at indices ``j``) into the sorted CL
    polyline (P, Z, CC, T); returns the new arrays and the sorting permutation used."""
    newP = np.concatenate([P, pm])
    order = np.argsort(newP, kind="stable")
    return (newP[order], np.concatenate([Z, rt.z[j]])[order],
            np.concatenate([CC, rt.cc[j]])[order],
            np.concatenate([T, rt.touched[j]])[order], order)


def _adaptive_line(ctx: _Ctx, origin, d, q_dir, q, p0, p1):
    """Adaptive CL polyline along the line origin + p d + q c, p in [p0, p1]."""
    n0 = max(int(math.ceil((p1 - p0) / ctx.Lmax)), 1)
    P = np.linspace(p0, p1, n0 + 1)

    def xy(p):
        return origin[0] + p * d[0] + q * q_dir[0], origin[1] + p * d[1] + q * q_dir[1]

    todo = np.ones(P.size - 1, dtype=bool)
    fr = np.array([0.25, 0.5, 0.75])
    # the first round tests every segment: its test points are dropped with the line's
    # points in one batch (each point's result is its own, whatever the batch)
    pt0 = P[:-1, None] + (P[1:] - P[:-1])[:, None] * fr[None, :]
    first = ctx.cl_z(*xy(np.concatenate([P, pt0.reshape(-1)])))
    res = _take(first, slice(0, P.size))
    Z, CC, T = res.z, res.cc, res.touched
    for it in range(64):
        idx = np.nonzero(todo)[0]
        if idx.size == 0:
            break
        a, bb = P[idx], P[idx + 1]
        pt = a[:, None] + (bb - a)[:, None] * fr[None, :]
        rt = (_take(first, slice(P.size, None)) if it == 0 else ctx.cl_z(*xy(pt.reshape(-1))))
        zt = rt.z.reshape(pt.shape)
        gouge, excess = _chord_dev(P[idx], Z[idx], P[idx + 1], Z[idx + 1], pt, zt)
        gouge = np.maximum(gouge, _edge_gouge(ctx, P[idx], Z[idx], P[idx + 1], Z[idx + 1], pt, zt,
                                              rt.cc.reshape(pt.shape + (3,)),
                                              rt.touched.reshape(pt.shape), xy, gouge))
        gouge, excess = gouge.max(axis=1), excess.max(axis=1)
        bad = ((gouge > ctx.gouge_budget) | (excess > ctx.excess_budget)) & ((bb - a) > 2 * ctx.min_seg)
        if not np.any(bad):
            break
        j = np.nonzero(bad)[0] * 3 + 1          # the midpoint results, already computed
        pm = pt.reshape(-1)[j]
        P, Z, CC, T, order = _insert_points(P, Z, CC, T, pm, rt, j)
        flag = np.concatenate([np.zeros(Z.size - pm.size, bool), np.ones(pm.size, bool)])[order]
        todo = np.zeros(P.size - 1, dtype=bool)
        pos = np.nonzero(flag)[0]
        todo[pos - 1] = True
        todo[np.minimum(pos, P.size - 2)] = True
    # final verification at 7 interior points of every segment; split any that fail
    fr7 = np.arange(1, 8) / 8.0
    check = np.ones(P.size - 1, dtype=bool)
    G = np.zeros(P.size - 1)
    E = np.zeros(P.size - 1)
    for _ in range(12):
        idx = np.nonzero(check)[0]
        a, bb = P[idx], P[idx + 1]
        pt = a[:, None] + (bb - a)[:, None] * fr7[None, :]
        rt = ctx.cl_z(*xy(pt.reshape(-1)))
        zt = rt.z.reshape(pt.shape)
        gg, ee = _chord_dev(P[idx], Z[idx], P[idx + 1], Z[idx + 1], pt, zt)
        gg = np.maximum(gg, _edge_gouge(ctx, P[idx], Z[idx], P[idx + 1], Z[idx + 1], pt, zt,
                                        rt.cc.reshape(pt.shape + (3,)),
                                        rt.touched.reshape(pt.shape), xy, gg))
        G[idx], E[idx] = gg.max(axis=1), ee.max(axis=1)
        bad = ((G[idx] > ctx.gouge_budget) | (E[idx] > ctx.excess_budget / 0.95)) & ((bb - a) > 2 * ctx.min_seg)
        if not np.any(bad):
            break
        j = np.nonzero(bad)[0] * 7 + 3
        pm = pt.reshape(-1)[j]
        P, Z, CC, T, order = _insert_points(P, Z, CC, T, pm, rt, j)
        nold = Z.size - pm.size
        inv = np.empty(order.size, dtype=np.int64)
        inv[order] = np.arange(order.size)
        G2 = np.zeros(P.size - 1)
        E2 = np.zeros(P.size - 1)
        old_seg = np.arange(nold - 1)
        G2[inv[old_seg]] = G        # unsplit segments keep their verified values
        E2[inv[old_seg]] = E
        G, E = G2, E2
        flag = np.zeros(P.size, dtype=bool)
        flag[inv[nold:]] = True
        check = np.zeros(P.size - 1, dtype=bool)
        pos = np.nonzero(flag)[0]
        check[pos - 1] = True
        check[np.minimum(pos, P.size - 2)] = True
    g = float(np.max(G)) if G.size else 0.0
    e = float(np.max(E)) if E.size else 0.0
    ctx.worst_gouge = max(ctx.worst_gouge, g)
    ctx.worst_excess = max(ctx.worst_excess, e)
    ctx.worst_dev = max(ctx.worst_dev, g, e)
    X, Y = xy(P)
    CL = np.column_stack([X, Y, Z])
    # the excess that matters for the scallop: where the tool axis is over the design
    ins = ctx.query(X, Y).inside
    ctx.last_inside = ins
    segin = ins[:-1] & ins[1:]
    ctx.last_excess = float(np.max(E[segin], initial=0.0))
    return P, CL, CC, T, max(e, 0.0)
