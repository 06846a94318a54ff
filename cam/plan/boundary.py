"""The footprint boundary of a design (the patches' outer edges) and the contact a tool
reaching over it completes from the edge (``edge_drop``).

Part of :mod:`cam.plan.planner` (see its docstring for the method).
"""
from __future__ import annotations
import numpy as np
from cam.design.nearest import NearestPoints
from cam.plan.cutter_location import (profile_height, xy_newton_step)


def query_on_box(hf, design, x, y, margin: float = 1e-6):
    """``hf.query(x, y)`` (a :class:`cam.design.heightfield.HeightQuery`) where the points
    outside the xy bounds of an untrimmed Bezier design (:attr:`Design.bounds`, exact: never
    inside the surface's extremes) by more than ``margin`` mm are not asked for: they are off
    the footprint (inside False, z, normal, u, w NaN, patch -1, as the query gives there).
    The query's answer at a point does not depend on the other points asked with it.  Other
    designs (trimmed faces, whose bounds are estimated) ask for every point."""
    from cam.design.bezier import Design
    from cam.design.heightfield import HeightQuery

    if type(design) is not Design or getattr(design, "loops", None):
        return hf.query(x, y)
    bounds = design.__dict__.get("_bounds")
    if bounds is None:
        bounds = design.bounds
    x, y = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
    off = ((x < bounds[0, 0] - margin) | (x > bounds[1, 0] + margin)
           | (y < bounds[0, 1] - margin) | (y > bounds[1, 1] + margin))
    if not off.any():
        return hf.query(x, y)
    shape = x.shape
    z = np.full(shape, np.nan)
    nrm = np.full(shape + (3,), np.nan)
    ins = np.zeros(shape, bool)
    pt = np.full(shape, -1, np.int64)
    u = np.full(shape, np.nan)
    w = np.full(shape, np.nan)
    on = ~off
    if on.any():
        q = hf.query(x[on], y[on])
        z[on], nrm[on], ins[on], pt[on], u[on], w[on] = q.z, q.normal, q.inside, q.patch, q.u, q.w
    return HeightQuery(z, nrm, ins, pt, u, w)


def _all_near_other(tree: NearestPoints, owner, k, S, lim: float) -> bool:
    """Whether every point of ``S`` has a point of ``tree`` owned by another patch than ``k``
    (``owner`` per point) within ``lim``."""
    todo = np.arange(len(S))
    kk = 8
    while todo.size:
        kk = min(kk, len(owner))
        d, j = tree.query(S[todo], k=kk)
        d, j = d.reshape(len(todo), -1), j.reshape(len(todo), -1)
        other = owner[j] != k
        if np.any(np.all(~other | (d > lim), axis=1) & (d[:, -1] > lim)):
            return False            # a point whose neighbours within lim are all its own
        found = np.any(other & (d <= lim), axis=1)
        todo = todo[~found]
        if kk == len(owner):
            return todo.size == 0
        kk *= 4
    return True


class _Boundary:
    """The footprint boundary of a design: the outer edges of its patches (edges not shared with
    another patch) sampled about every ``step`` mm, xy in a KD-tree, with their heights."""

    def __init__(self, design, h_rim: float, step: float = 0.05):
        edges = []
        for k, p in enumerate(design.patches):
            P = np.asarray(p.points, float)[..., :3]
            legs = [np.linalg.norm(np.diff(P[0], axis=0), axis=-1).sum(),
                    np.linalg.norm(np.diff(P[-1], axis=0), axis=-1).sum(),
                    np.linalg.norm(np.diff(P[:, 0], axis=0), axis=-1).sum(),
                    np.linalg.norm(np.diff(P[:, -1], axis=0), axis=-1).sum()]
            L = float(np.nanmax(legs)) if np.any(np.isfinite(legs)) else 1.0
            n = int(np.clip(np.ceil(2.0 * L / step), 16, 20000)) + 1
            t = np.linspace(0.0, 1.0, n)
            o, l = np.zeros(n), np.ones(n)
            for uu, ww in ((o, t), (l, t), (t, o), (t, l)):
                S = p.evaluate(uu, ww, order=0).S
                ok = np.all(np.isfinite(S), axis=1)
                S = S[ok]
                if len(S) < 2 or np.linalg.norm(np.diff(S, axis=0), axis=1).sum() < 1e-9:
                    continue                     # a degenerate (collapsed) edge
                edges.append((k, S, np.column_stack([np.full(len(S), k), uu[ok], ww[ok],
                                                     np.full(len(S), 1.0 / (n - 1))])))
        # an edge is shared when all its samples lie on another patch's edges: each sample
        # has another patch's sample within lim (one KD-tree of every edge sample; a sample's
        # k nearest are searched until one of another patch is among them or they reach
        # beyond lim)
        keep, keep_par = [], []
        owner = np.concatenate([np.full(len(S), k) for k, S, _ in edges]) if edges else None
        segmax = [float(np.max(np.linalg.norm(np.diff(S, axis=0), axis=1))) for _, S, _ in edges]
        allpts = NearestPoints(np.concatenate([S for _, S, _ in edges])) if edges else None
        for i, (k, S, par) in enumerate(edges):
            others = [j for j, (kk, _, _) in enumerate(edges) if kk != k]
            shared = False
            if others:
                lim = 0.6 * max(segmax[i], max(segmax[j] for j in others)) + 1e-9
                shared = _all_near_other(allpts, owner, k, S, lim)
            if not shared:
                keep.append(S)
                keep_par.append(par)
        if not keep:                             # (cannot happen for a bounded surface)
            keep = [S for _, S, _ in edges]
            keep_par = [par for _, _, par in edges]
        B = np.concatenate(keep)
        self.xy, self.z = B[:, :2], B[:, 2]
        par = np.concatenate(keep_par)
        # each sample's patch, parameters (u, w) and the parameter step of its edge sampling
        self.patch, self.u, self.w, self.dt = par[:, 0].astype(np.int64), par[:, 1], par[:, 2], par[:, 3]
        self.h_rim = float(h_rim)
        self.tree = NearestPoints(self.xy)
        self.min_floor = float(np.min(self.z) - self.h_rim)

    def nearest(self, x, y):
        """(distance in xy, height) of the nearest boundary point of each (x, y)."""
        dist, j = self.tree.query(np.column_stack([np.ravel(x), np.ravel(y)]))
        return dist, self.z[j]

    def floor(self, x, y):
        """floor(x, y) = z of the nearest boundary point - height(R)."""
        return self.nearest(x, y)[1] - self.h_rim

    def lower_bound(self, x, y, R, r, k: int = 12):
        """Contact heights from the boundary samples alone: (distance to the nearest sample,
        max over the ``k`` nearest of z_b - height(|b_xy - c|) (-inf where none is within R),
        indices (N, k) of those samples (where the nearest is beyond R: its index k times),
        column of the best)."""
        N = np.size(x)
        kk = int(min(k, self.xy.shape[0]))
        xy = np.column_stack([np.ravel(x), np.ravel(y)])
        # the k nearest only where the nearest is within R (beyond, every value is -inf: the
        # k-1 others are farther still, given as inf and the nearest's index)
        d1, j1 = self.tree.query(xy)
        dist = np.full((N, kk), np.inf)
        dist[:, 0] = d1
        j = np.repeat(j1.reshape(N, 1), kk, axis=1)
        near = np.flatnonzero(d1 <= R)
        if near.size:
            dn, jn = self.tree.query(xy[near], k=kk)
            dist[near], j[near] = dn.reshape(-1, kk), jn.reshape(-1, kk)
        j = np.minimum(j, self.xy.shape[0] - 1)
        val = np.where(dist <= R, self.z[j] - profile_height(dist, R, r), -np.inf)
        best = np.argmax(val, axis=1)
        return dist[:, 0], val[np.arange(N), best], j, best

    def edge_drop(self, design, R, r, x, y, hf=None, rounds: int = 40, rim_rounds: int = 24):
        """Drop-cutter contact of a tool whose disc (radius R, centre (x, y)) reaches over the
        footprint boundary, found from the boundary: the highest tip position
        max p_z - height(|p_xy - c|) over the design points p under the disc.  It finds the
        contact however thin the part of the footprint under the disc (a sampled drop-cutter
        misses the sliver that a tool reaching just over the edge covers; on a steep wall at
        the edge that sliver holds a contact far above the floor).

        The maximum lies inside the region under the disc, on the footprint boundary or on the
        disc's rim: a pattern search on the patch parameters (clipped to the patch, so it runs
        along the edge), seeded at the nearest boundary sample and at the best of the nearest
        ones, and a zoom search on the rim's angle about the direction of the nearest sample
        (the rim point found by Newton on the patch; the region ends in a cusp at the rim that
        the pattern search cannot enter).  Returns (z, patch, u, w); z = -inf where no
        boundary sample lies within R."""
        x = np.asarray(x, float).reshape(-1)
        y = np.asarray(y, float).reshape(-1)
        N = x.size
        d0, _, jn, jbest = self.lower_bound(x, y, R, r)
        ar = np.arange(N)
        single = len(design.patches) == 1

        def ev(pp, uu, ww, order=0):
            return (design.patches[0].evaluate(uu, ww, order=order) if single
                    else design.evaluate(pp, uu, ww, order=order))

        def value(xx, yy, pp, uu, ww):
            S = ev(pp, uu, ww).S
            v = S[..., 2] - profile_height(np.hypot(S[..., 0] - xx, S[..., 1] - yy), R, r)
            return np.where(np.isfinite(v), v, -np.inf)

        g = np.linspace(-1.0, 1.0, 5)
        G0, G1 = [a.reshape(-1) for a in np.meshgrid(g, g, indexing="ij")]
        bz = np.full(N, -np.inf)
        bp, bu, bw = np.zeros(N, np.int64), np.zeros(N), np.zeros(N)
        js0 = jn[:, 0]
        # both seeds (the nearest sample, and the best of the nearest where it is another) in
        # one batch: each point's search is its own
        js1 = jn[ar, jbest]
        sel1 = np.nonzero(js1 != js0)[0]
        sel = np.concatenate([ar, sel1])
        js = np.concatenate([js0, js1[sel1]])
        if sel.size:
            xs, ys = x[sel], y[sel]
            pt, u, w = self.patch[js], self.u[js].copy(), self.w[js].copy()
            best = value(xs, ys, pt, u, w)
            du = 2.0 * self.dt[js]
            dw = du.copy()
            act = np.isfinite(best)
            for _ in range(rounds):
                ia = np.nonzero(act)[0]
                if ia.size == 0:
                    break
                cu = np.clip(u[ia, None] + G0[None, :] * du[ia, None], 0.0, 1.0)
                cw = np.clip(w[ia, None] + G1[None, :] * dw[ia, None], 0.0, 1.0)
                v = value(xs[ia, None], ys[ia, None], np.broadcast_to(pt[ia, None], cu.shape), cu, cw)
                jj = np.argmax(v, axis=1)
                ai = np.arange(ia.size)
                vb = v[ai, jj]
                imp = vb > best[ia]
                best[ia] = np.where(imp, vb, best[ia])
                u[ia] = np.where(imp, cu[ai, jj], u[ia])
                w[ia] = np.where(imp, cw[ai, jj], w[ia])
                # keep the step while it improves (it can walk along a thin sliver), halve it
                # when the centre is best
                f = np.where(imp, 1.0, 0.5)
                du[ia] *= f
                dw[ia] *= f
                act[ia] = du[ia] > 1e-10
            for part in (slice(0, N), slice(N, None)):     # the nearest sample's seed first
                s_, b_ = sel[part], best[part]
                better = b_ > bz[s_]
                ib = s_[better]
                bz[ib], bp[ib], bu[ib], bw[ib] = b_[better], pt[part][better], u[part][better], w[part][better]
        # the rim: angle t about the direction of the nearest sample, rim point by Newton
        hR = float(profile_height(R, R, r))
        t = np.arctan2(self.xy[js0, 1] - y, self.xy[js0, 0] - x)
        half = 1.5 * np.arccos(np.clip(d0 / R, -1.0, 1.0)) + 0.02
        pt, u0, w0 = self.patch[js0], self.u[js0].copy(), self.w[js0].copy()
        rz = np.full(N, -np.inf)
        gk = np.linspace(-1.0, 1.0, 9)
        P = np.broadcast_to(pt[:, None], (N, gk.size))
        for it in range(rim_rounds):
            tt = t[:, None] + half[:, None] * gk[None, :]
            tx, ty = x[:, None] + R * np.cos(tt), y[:, None] + R * np.sin(tt)
            if it == 0 and hf is not None:
                # first round from the exact height field (robust on steep walls, where Newton
                # from the edge sample can fail), then Newton from the best point so far
                q = query_on_box(hf, design, tx, ty)
                P = np.where(q.inside, q.patch, P)
                uu = np.where(q.inside, q.u, u0[:, None])
                ww = np.where(q.inside, q.w, w0[:, None])
            else:
                uu = np.broadcast_to(u0[:, None], tt.shape).copy()
                ww = np.broadcast_to(w0[:, None], tt.shape).copy()
                P = np.broadcast_to(pt[:, None], tt.shape)
            for _ in range(2 if (it == 0 and hf is not None) else 4):
                dd = ev(P, uu, ww, order=1)
                su, sw = xy_newton_step(dd.Su, dd.Sw, dd.S[..., 0] - tx, dd.S[..., 1] - ty, 0.1)
                uu = np.clip(uu - su, 0.0, 1.0)
                ww = np.clip(ww - sw, 0.0, 1.0)
            S = ev(P, uu, ww).S
            ok = np.hypot(S[..., 0] - tx, S[..., 1] - ty) < 1e-9
            v = np.where(ok & np.isfinite(S[..., 2]), S[..., 2] - hR, -np.inf)
            jj = np.argmax(v, axis=1)
            vb = v[ar, jj]
            imp = vb > rz
            rz = np.where(imp, vb, rz)
            t = np.where(imp, tt[ar, jj], t)
            pt = np.where(imp, P[ar, jj], pt)
            u0 = np.where(imp, uu[ar, jj], u0)
            w0 = np.where(imp, ww[ar, jj], w0)
            half = np.where(imp & (jj != gk.size // 2), half * 0.7, half * 0.5)
        better = rz > bz
        bz = np.where(better, rz, bz)
        bp = np.where(better, pt, bp)
        bu = np.where(better, u0, bu)
        bw = np.where(better, w0, bw)
        return bz, bp, bu, bw
