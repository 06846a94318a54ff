"""Cutter-contact (CC) to cutter-location (CL) conversion for 3-axis ball, flat and bull cutters.

The programmed point (CL) is the tool tip (DESIGN.md).  A cutter is anything with ``radius``
(R) and ``corner`` (r) attributes (``sim.tools.Cutter`` or :class:`CutterShape`): r = R ball,
r = 0 flat end mill, 0 < r < R bull nose.

- Ball: the normal offset, tip = CC + R n - R z (n the unit surface normal toward +Z).
- Flat and bull (and, as a guard, the ball): an exact *drop-cutter* on the design surface: the
  lowest tip height at a given (x, y) at which the tool touches the surface without
  penetrating it, z_tip(x, y) = max over surface points p with |p_xy - c| <= R of
  (p_z - height(|p_xy - c|)), height() being the cutter profile above the tip.  It is computed
  by a vectorised search over a fine sampling of every patch (KD-tree in xy), then refined
  on the patch parameters (u, w) by a shrinking pattern search on the exact surface, which
  also handles maxima on the tool rim and on patch boundaries.  The contact point returned is
  the surface point that attains the maximum.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

__all__ = ["CutterShape", "profile_height", "ball_cl", "bull_cl_offset", "DropCutter",
           "DropResult", "as_shape"]


@dataclasses.dataclass(frozen=True)
class CutterShape:
    """Minimal cutter description (radius R, corner radius r) for use without sim.tools."""
    radius: float
    corner: float

    @property
    def kind(self) -> str:
        return cutter_kind(self)


def as_shape(cutter) -> CutterShape:
    R = float(cutter.radius)
    r = float(min(max(float(cutter.corner), 0.0), R))
    return CutterShape(R, r)


def cutter_kind(cutter) -> str:
    R, r = float(cutter.radius), float(cutter.corner)
    if r >= R * (1 - 1e-12):
        return "ball"
    if r <= 0:
        return "flat"
    return "bull"


def profile_height(d, radius: float, corner: float):
    """Height of the cutting surface above the tip at radial distance d (inf beyond radius)."""
    d = np.asarray(d, dtype=float)
    a = radius - corner
    t = np.maximum(d - a, 0.0)
    with np.errstate(invalid="ignore"):
        h = corner - np.sqrt(np.maximum(corner * corner - t * t, 0.0))
    h = np.where(d <= a, 0.0, h)
    return np.where(d <= radius * (1 + 1e-12), h, np.inf)


def ball_cl(cc, normal, radius: float):
    """Ball end mill: tip = CC + R n - R z (normal toward +Z, unit)."""
    cc = np.asarray(cc, dtype=float)
    n = np.asarray(normal, dtype=float)
    out = cc + radius * n
    out[..., 2] -= radius
    return out


def bull_cl_offset(cc, normal, radius: float, corner: float):
    """Local (first-order) CL of a bull/flat cutter touching at cc with normal n.

    tip = CC + r n + (R - r) n_h/|n_h| - r z.  Where n is vertical the flat bottom touches and
    the horizontal offset is undefined; the CC's xy is returned there.  Used only to place CL
    xy positions; heights always come from the drop-cutter.
    """
    cc = np.asarray(cc, dtype=float)
    n = np.asarray(normal, dtype=float)
    nh = n.copy()
    nh[..., 2] = 0
    ln = np.linalg.norm(nh, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.where(ln > 1e-9, nh / np.where(ln > 0, ln, 1), 0.0)
    out = cc + corner * n + (radius - corner) * e
    out[..., 2] -= corner
    return out


class DropResult(NamedTuple):
    z: np.ndarray        # tip height (floor where nothing under the tool)
    cc: np.ndarray       # (N, 3) contact point (NaN where nothing touched)
    patch: np.ndarray    # (N,) patch index of the contact (-1 none)
    u: np.ndarray
    w: np.ndarray
    touched: np.ndarray  # bool


class DropCutter:
    """Exact drop-cutter of one cutter on a design (see the module docstring).

    ``spacing``: xy spacing of the initial sampling (default R/10, at most 0.5 mm).
    """

    def __init__(self, design, cutter, spacing: float | None = None):
        from scipy.spatial import cKDTree

        self.design = design
        self.shape = as_shape(cutter)
        R = self.shape.radius
        self.spacing = float(spacing) if spacing else min(R / 10.0, 0.5)
        pts, pid, us, ws, steps = [], [], [], [], []
        for k, p in enumerate(design.patches):
            # parameter resolution from the control-net leg lengths (an upper bound on arc length)
            P = p.points
            lu = np.linalg.norm(np.diff(P, axis=0), axis=-1).sum(axis=0).max()
            lw = np.linalg.norm(np.diff(P, axis=1), axis=-1).sum(axis=1).max()
            nu = int(np.clip(np.ceil(lu / self.spacing), 8, 3000)) + 1
            nw = int(np.clip(np.ceil(lw / self.spacing), 8, 3000)) + 1
            U, W, d = p.grid(nu, nw, order=0)
            pts.append(d.S.reshape(-1, 3))
            pid.append(np.full(U.size, k, dtype=np.int32))
            us.append(U.reshape(-1))
            ws.append(W.reshape(-1))
            steps.append((1.0 / (nu - 1), 1.0 / (nw - 1)))
        self.pts = np.concatenate(pts)
        self.pid = np.concatenate(pid)
        self.us = np.concatenate(us)
        self.ws = np.concatenate(ws)
        self.steps = np.array(steps)
        ok = np.all(np.isfinite(self.pts), axis=1)
        self.pts, self.pid, self.us, self.ws = self.pts[ok], self.pid[ok], self.us[ok], self.ws[ok]
        self.tree = cKDTree(self.pts[:, :2])
        self.evaluations = 0

    # -- objective: surface height minus tool profile at the CL xy ----------------------------
    def _value(self, cx, cy, patch, u, w):
        S = self.design.evaluate(patch, u, w, order=0).S
        d = np.hypot(S[..., 0] - cx, S[..., 1] - cy)
        self.evaluations += d.size
        v = S[..., 2] - profile_height(d, self.shape.radius, self.shape.corner)
        return np.where(np.isfinite(v), v, -np.inf)

    def drop(self, x, y, floor: float = -np.inf, refine: bool = True, chunk: int = 4000) -> DropResult:
        x = np.atleast_1d(np.asarray(x, dtype=float)).reshape(-1)
        y = np.atleast_1d(np.asarray(y, dtype=float)).reshape(-1)
        N = x.size
        z = np.full(N, -np.inf)
        patch = np.full(N, -1, dtype=np.int32)
        u = np.zeros(N)
        w = np.zeros(N)
        R, r = self.shape.radius, self.shape.corner
        for s in range(0, N, chunk):
            e = min(N, s + chunk)
            lists = self.tree.query_ball_point(np.column_stack([x[s:e], y[s:e]]), R * (1 + 1e-12))
            lens = np.fromiter((len(l) for l in lists), dtype=np.int64, count=e - s)
            if lens.sum() == 0:
                continue
            flat = np.fromiter((i for l in lists for i in l), dtype=np.int64, count=int(lens.sum()))
            grp = np.repeat(np.arange(e - s), lens)
            p = self.pts[flat]
            dd = np.hypot(p[:, 0] - x[s:e][grp], p[:, 1] - y[s:e][grp])
            val = p[:, 2] - profile_height(dd, R, r)
            order = np.lexsort((-val, grp))
            first = np.ones(order.size, dtype=bool)
            first[1:] = grp[order][1:] != grp[order][:-1]
            sel = order[first]
            g = grp[sel]
            z[s + g] = val[sel]
            patch[s + g] = self.pid[flat[sel]]
            u[s + g] = self.us[flat[sel]]
            w[s + g] = self.ws[flat[sel]]
        touched = patch >= 0
        if refine and np.any(touched):
            idx = np.nonzero(touched)[0]
            z[idx], u[idx], w[idx] = self._refine(x[idx], y[idx], patch[idx], u[idx], w[idx], z[idx])
            # maxima on the tool's rim (flat/bull rim, ball equator): a 1-D search on the circle
            rz, rp, ru, rw = self._rim(x[idx], y[idx])
            better = rz > z[idx]
            ib = idx[better]
            z[ib], patch[ib], u[ib], w[ib] = rz[better], rp[better], ru[better], rw[better]
        cc = np.full((N, 3), np.nan)
        if np.any(touched):
            cc[touched] = self.design.evaluate(patch[touched], u[touched], w[touched], order=0).S
        z = np.where(touched, np.maximum(z, floor), floor)
        return DropResult(z, cc, patch, u, w, touched)

    def _refine(self, cx, cy, patch, u, w, best, iters: int = 60):
        """Shrinking pattern search on (u, w) maximising the objective, all points at once."""
        du = self.steps[patch, 0].copy()
        dw = self.steps[patch, 1].copy()
        dirs = np.array([[1, 0], [-1, 0], [0, 1], [0, -1], [1, 1], [1, -1], [-1, 1], [-1, -1]], float)
        active = np.ones(u.size, dtype=bool)
        for _ in range(iters):
            ia = np.nonzero(active)[0]
            if ia.size == 0:
                break
            cu = np.clip(u[ia, None] + dirs[None, :, 0] * du[ia, None], 0.0, 1.0)
            cw = np.clip(w[ia, None] + dirs[None, :, 1] * dw[ia, None], 0.0, 1.0)
            pp = np.broadcast_to(patch[ia, None], cu.shape)
            v = self._value(cx[ia, None], cy[ia, None], pp, cu, cw)
            j = np.argmax(v, axis=1)
            vb = v[np.arange(ia.size), j]
            imp = vb > best[ia] + 1e-15
            ii = ia[imp]
            best[ii] = vb[imp]
            u[ii] = cu[imp, j[imp]]
            w[ii] = cw[imp, j[imp]]
            ni = ia[~imp]
            du[ni] *= 0.5
            dw[ni] *= 0.5
            active[ia] = np.maximum(du[ia], dw[ia]) > 1e-10
        return best, u, w

    def _invert(self, patch, u, w, tx, ty, iters: int = 8):
        """Newton solve S_xy(u, w) = (tx, ty) on the given patches from (u, w); returns
        (u, w, z, ok)."""
        u, w = u.copy(), w.copy()
        for _ in range(iters):
            d = self.design.evaluate(patch, u, w, order=1)
            self.evaluations += u.size
            fx, fy = d.S[..., 0] - tx, d.S[..., 1] - ty
            a, b, c, e = d.Su[..., 0], d.Sw[..., 0], d.Su[..., 1], d.Sw[..., 1]
            det = a * e - b * c
            with np.errstate(invalid="ignore", divide="ignore"):
                du = (e * fx - b * fy) / det
                dw = (-c * fx + a * fy) / det
            du = np.where(np.isfinite(du), np.clip(du, -0.25, 0.25), 0.0)
            dw = np.where(np.isfinite(dw), np.clip(dw, -0.25, 0.25), 0.0)
            u = np.clip(u - du, 0.0, 1.0)
            w = np.clip(w - dw, 0.0, 1.0)
        S = self.design.evaluate(patch, u, w, order=0).S
        err = np.hypot(S[..., 0] - tx, S[..., 1] - ty)
        ok = err < 1e-9 + 1e-12 * (abs(tx) + abs(ty))
        return u, w, np.where(ok, S[..., 2], -np.inf), ok

    def _rim(self, cx, cy, iters: int = 50):
        """Highest surface point on the circle |p_xy - c| = R, minus height(R)."""
        R, r = self.shape.radius, self.shape.corner
        n = cx.size
        hR = float(profile_height(R, R, r))
        # start: best sample in the rim band
        lists = self.tree.query_ball_point(np.column_stack([cx, cy]), R * (1 + 1e-12))
        lens = np.fromiter((len(l) for l in lists), dtype=np.int64, count=n)
        outz = np.full(n, -np.inf)
        outp = np.full(n, -1, dtype=np.int32)
        outu = np.zeros(n)
        outw = np.zeros(n)
        if lens.sum() == 0:
            return outz, outp, outu, outw
        flat = np.fromiter((i for l in lists for i in l), dtype=np.int64, count=int(lens.sum()))
        grp = np.repeat(np.arange(n), lens)
        p = self.pts[flat]
        dd = np.hypot(p[:, 0] - cx[grp], p[:, 1] - cy[grp])
        band = dd >= R - 3.0 * self.spacing
        val = np.where(band, p[:, 2], -np.inf)
        order = np.lexsort((-val, grp))
        first = np.ones(order.size, dtype=bool)
        first[1:] = grp[order][1:] != grp[order][:-1]
        sel = order[first]
        g = grp[sel]
        has = np.isfinite(val[sel])
        g, sel = g[has], sel[has]
        if g.size == 0:
            return outz, outp, outu, outw
        X, Y = cx[g], cy[g]
        P = self.pid[flat[sel]]
        U, W = self.us[flat[sel]].copy(), self.ws[flat[sel]].copy()
        t = np.arctan2(p[sel, 1] - Y, p[sel, 0] - X)
        U, W, best, ok = self._invert(P, U, W, X + R * np.cos(t), Y + R * np.sin(t))
        step = np.full(g.size, 2.0 * self.spacing / R)
        for _ in range(iters):
            cand = []
            for sgn in (1.0, -1.0):
                tt = t + sgn * step
                uu, ww, zz, okk = self._invert(P, U, W, X + R * np.cos(tt), Y + R * np.sin(tt), iters=4)
                cand.append((tt, uu, ww, zz))
            z1, z2 = cand[0][3], cand[1][3]
            pick = np.where(z1 >= z2, 0, 1)
            zb = np.where(pick == 0, z1, z2)
            imp = zb > best + 1e-15
            for k in (0, 1):
                m = imp & (pick == k)
                t[m], U[m], W[m] = cand[k][0][m], cand[k][1][m], cand[k][2][m]
            best = np.where(imp, zb, best)
            step = np.where(imp, step, step * 0.5)
            if np.all(step < 1e-11):
                break
        outz[g] = best - hR
        outp[g] = np.where(np.isfinite(best), P, -1)
        outu[g], outw[g] = U, W
        return outz, outp, outu, outw

    def normals(self, res: DropResult) -> np.ndarray:
        """Unit normals (toward +Z) at the contact points of a drop result (NaN where none)."""
        n = np.full((res.patch.size, 3), np.nan)
        t = res.touched
        if np.any(t):
            d = self.design.evaluate(res.patch[t], res.u[t], res.w[t], order=1)
            c = np.cross(d.Su, d.Sw)
            c *= np.where(c[:, 2:3] < 0, -1.0, 1.0)
            n[t] = c / np.linalg.norm(c, axis=1, keepdims=True)
        return n


def tessellate(design, n: int = 60):
    """Triangles (T, 3, 3) of a regular n x n parameter tessellation of every patch."""
    tris = []
    for p in design.patches:
        U, W, d = p.grid(n + 1, n + 1, order=0)
        S = d.S
        a, b, c, e = S[:-1, :-1], S[1:, :-1], S[1:, 1:], S[:-1, 1:]
        tris.append(np.stack([a, b, c], axis=-2).reshape(-1, 3, 3))
        tris.append(np.stack([a, c, e], axis=-2).reshape(-1, 3, 3))
    return np.concatenate(tris)
