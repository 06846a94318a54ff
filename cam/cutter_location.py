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

__all__ = ["CutterShape", "cutter_spec", "cutter_kind", "profile_height", "ball_cl", "bull_cl_offset", "DropCutter",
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


def cutter_spec(cutter) -> str:
    """Tool spec string (DESIGN.md) of a cutter: ``ball:d=5``, ``flat:d=6``, ``bull:d=10,r=1``."""
    sp = getattr(cutter, "spec", None)
    if callable(sp):
        sp = sp()
    if isinstance(sp, str):
        return sp
    R, r = float(cutter.radius), float(cutter.corner)
    k = cutter_kind(cutter)
    return f"bull:d={2 * R:g},r={r:g}" if k == "bull" else f"{k}:d={2 * R:g}"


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

    ``spacing``: xy spacing of the initial sampling (default R/6, at most 0.5 mm).
    """

    def __init__(self, design, cutter, spacing: float | None = None):
        from scipy.spatial import cKDTree

        self.design = design
        self.shape = as_shape(cutter)
        R = self.shape.radius
        self.spacing = float(spacing) if spacing else min(R / 6.0, 0.5)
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
        # the most samples any tool disk can hold (probe a grid of tool positions)
        lo, hi = self.pts[:, :2].min(0), self.pts[:, :2].max(0)
        gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], 40), np.linspace(lo[1], hi[1], 40))
        cnt = self.tree.query_ball_point(np.column_stack([gx.ravel(), gy.ravel()]), R,
                                         return_length=True)
        self.kmax = int(max(16, 2 * int(np.max(cnt))))

    def _eval(self, patch, u, w, order=0):
        if len(self.design.patches) == 1:
            return self.design.patches[0].evaluate(u, w, order)
        return self.design.evaluate(patch, u, w, order)

    # -- objective: surface height minus tool profile at the CL xy ----------------------------
    def _value(self, cx, cy, patch, u, w):
        S = self._eval(patch, u, w, order=0).S
        d = np.hypot(S[..., 0] - cx, S[..., 1] - cy)
        self.evaluations += d.size
        v = S[..., 2] - profile_height(d, self.shape.radius, self.shape.corner)
        return np.where(np.isfinite(v), v, -np.inf)

    def drop(self, x, y, floor: float = -np.inf, refine: bool = True, chunk: int = 1000) -> DropResult:
        """Tip heights of the tool dropped at (x, y) onto the design (floor where untouched).

        ``floor``: one height, or one per point (an array of the points' shape).  Touched points
        get max(drop, floor), untouched ones the floor."""
        x = np.atleast_1d(np.asarray(x, dtype=float)).reshape(-1)
        y = np.atleast_1d(np.asarray(y, dtype=float)).reshape(-1)
        N = x.size
        floor = np.broadcast_to(np.asarray(floor, dtype=float).reshape(-1) if np.ndim(floor) else
                                np.asarray(floor, dtype=float), (N,))
        z = np.full(N, -np.inf)
        patch = np.full(N, -1, dtype=np.int32)
        u = np.zeros(N)
        w = np.zeros(N)
        bz = np.full(N, -np.inf)            # best rim-band sample (surface z)
        bp = np.full(N, -1, dtype=np.int32)
        bu = np.zeros(N)
        bw = np.zeros(N)
        bt = np.zeros(N)                    # its angle about the tool axis
        R, r = self.shape.radius, self.shape.corner
        band0 = R - 3.0 * self.spacing
        K = self.kmax
        for s in range(0, N, chunk):
            e = min(N, s + chunk)
            dist, nb = self.tree.query(np.column_stack([x[s:e], y[s:e]]), k=K,
                                       distance_upper_bound=R * (1 + 1e-12))
            okm = np.isfinite(dist)
            if not okm.any():
                continue
            nbc = np.where(okm, nb, 0)
            p = self.pts[nbc]                                   # (n, K, 3)
            val = np.where(okm, p[..., 2] - profile_height(dist, R, r), -np.inf)
            band = np.where(okm & (dist >= band0), p[..., 2], -np.inf)
            ar = np.arange(e - s)
            j = np.argmax(val, axis=1)
            has = np.isfinite(val[ar, j])
            g = s + ar[has]
            jj = nbc[ar, j][has]
            z[g] = val[ar, j][has]
            patch[g], u[g], w[g] = self.pid[jj], self.us[jj], self.ws[jj]
            j = np.argmax(band, axis=1)
            has = np.isfinite(band[ar, j])
            g = s + ar[has]
            jj = nbc[ar, j][has]
            bz[g] = band[ar, j][has]
            bp[g], bu[g], bw[g] = self.pid[jj], self.us[jj], self.ws[jj]
            bt[g] = np.arctan2(self.pts[jj, 1] - y[g], self.pts[jj, 0] - x[g])
        touched = patch >= 0
        if refine and np.any(touched):
            idx = np.nonzero(touched)[0]
            z[idx], u[idx], w[idx] = self._refine(x[idx], y[idx], patch[idx], u[idx], w[idx], z[idx])
            # maxima on the tool's rim (flat rim; ball/bull equator on walls): 1-D zoom search
            # on the circle, where the rim can matter
            Sc = self._eval(patch[idx], u[idx], w[idx], order=0).S
            dcon = np.hypot(Sc[:, 0] - x[idx], Sc[:, 1] - y[idx])
            hR = float(profile_height(R, R, r))
            # the rim can win only if a rim-band sample comes within the sampling error of the
            # refined value (samples are at most ~spacing from any surface point)
            need = (bp[idx] >= 0) & (bz[idx] - hR + 2.0 * self.spacing > z[idx])
            if self.kind != "flat":
                need &= dcon >= R - 3.0 * self.spacing
            ir = idx[need]
            if ir.size:
                rz, ru, rw = self._rim(x[ir], y[ir], bp[ir], bu[ir], bw[ir], bt[ir])
                rz = rz - float(profile_height(R, R, r))
                better = rz > z[ir]
                ib = ir[better]
                z[ib], patch[ib], u[ib], w[ib] = rz[better], bp[ib], ru[better], rw[better]
        cc = np.full((N, 3), np.nan)
        if np.any(touched):
            cc[touched] = self.design.evaluate(patch[touched], u[touched], w[touched], order=0).S
        z = np.where(touched, np.maximum(z, floor), floor)
        return DropResult(z, cc, patch, u, w, touched)

    @property
    def kind(self) -> str:
        return cutter_kind(self.shape)

    def _refine(self, cx, cy, patch, u, w, best, rounds: int = 18):
        """Zoom search on (u, w): a 5 x 5 grid about the best point, halved each round."""
        du = self.steps[patch, 0].copy()
        dw = self.steps[patch, 1].copy()
        g = np.linspace(-1.0, 1.0, 5)
        G0, G1 = [a.reshape(-1) for a in np.meshgrid(g, g, indexing="ij")]
        for _ in range(rounds):
            cu = np.clip(u[:, None] + G0[None, :] * du[:, None], 0.0, 1.0)
            cw = np.clip(w[:, None] + G1[None, :] * dw[:, None], 0.0, 1.0)
            pp = np.broadcast_to(patch[:, None], cu.shape)
            v = self._value(cx[:, None], cy[:, None], pp, cu, cw)
            j = np.argmax(v, axis=1)
            ar = np.arange(u.size)
            vb = v[ar, j]
            imp = vb > best
            best = np.where(imp, vb, best)
            u = np.where(imp, cu[ar, j], u)
            w = np.where(imp, cw[ar, j], w)
            du *= 0.5
            dw *= 0.5
        return best, u, w

    def _invert(self, patch, u, w, tx, ty, iters: int = 4):
        """Newton solve S_xy(u, w) = (tx, ty) on the given patches from (u, w).

        Returns (u, w, z, ok); z is -inf where no solution in the patch was found."""
        u, w = u.copy(), w.copy()
        z = np.full(u.shape, -np.inf)
        done = np.zeros(u.shape, dtype=bool)
        for _ in range(iters):
            d = self._eval(patch, u, w, order=1)
            self.evaluations += u.size
            fx, fy = d.S[..., 0] - tx, d.S[..., 1] - ty
            res = np.hypot(fx, fy)
            okn = (res < 1e-10 + 1e-13 * (np.abs(tx) + np.abs(ty))) & ~done
            z = np.where(okn, d.S[..., 2], z)
            done |= okn
            if np.all(done):
                break
            a, b, c, e = d.Su[..., 0], d.Sw[..., 0], d.Su[..., 1], d.Sw[..., 1]
            det = a * e - b * c
            with np.errstate(invalid="ignore", divide="ignore"):
                du = (e * fx - b * fy) / det
                dw = (-c * fx + a * fy) / det
            du = np.where(np.isfinite(du) & ~done, np.clip(du, -0.25, 0.25), 0.0)
            dw = np.where(np.isfinite(dw) & ~done, np.clip(dw, -0.25, 0.25), 0.0)
            u = np.clip(u - du, 0.0, 1.0)
            w = np.clip(w - dw, 0.0, 1.0)
        return u, w, z, done

    def _rim(self, cx, cy, patch, u, w, t, rounds: int = 12, k: int = 9):
        """Highest surface point on the circle |p_xy - c| = R (zoom search on the angle)."""
        R = self.shape.radius
        half = np.full(cx.size, 3.0 * self.spacing / R)
        best = np.full(cx.size, -np.inf)
        g = np.linspace(-1.0, 1.0, k)
        P = np.broadcast_to(patch[:, None], (cx.size, k))
        for it in range(rounds):
            tt = t[:, None] + g[None, :] * half[:, None]
            uu = np.broadcast_to(u[:, None], tt.shape)
            ww = np.broadcast_to(w[:, None], tt.shape)
            cu, cw, cz, ok = self._invert(P, uu, ww, cx[:, None] + R * np.cos(tt),
                                          cy[:, None] + R * np.sin(tt), iters=6 if it == 0 else 3)
            j = np.argmax(cz, axis=1)
            ar = np.arange(cx.size)
            zb = cz[ar, j]
            imp = zb > best
            best = np.where(imp, zb, best)
            t = np.where(imp, tt[ar, j], t)
            u = np.where(imp, cu[ar, j], u)
            w = np.where(imp, cw[ar, j], w)
            half = half * 0.4
        return best, u, w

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
