"""Cutter-contact (CC) to cutter-location (CL) conversion for 3-axis ball, flat and bull cutters.

The programmed point (CL) is the tool tip (DESIGN.md).  A cutter is anything with ``radius``
(R) and ``corner`` (r) attributes (``cam.tools.Cutter`` or :class:`CutterShape`): r = R ball,
r = 0 flat end mill, 0 < r < R bull nose.

- Ball: the normal offset, tip = CC + R n - R z (n the unit surface normal toward +Z).
- Flat and bull (and, as a guard, the ball): an exact *drop-cutter* on the design surface: the
  lowest tip height at a given (x, y) at which the tool touches the surface without
  penetrating it, z_tip(x, y) = max over surface points p with |p_xy - c| <= R of
  (p_z - height(|p_xy - c|)), height() being the cutter profile above the tip.  It is computed
  by a vectorised search over a fine sampling of every patch (an xy bucket grid: every sample
  under the tool is a candidate), then refined on the patch parameters (u, w): a few rounds
  of a shrinking pattern search pick the basin, a safeguarded Newton ascent on the exact
  objective (second derivatives of the surface and of the profile; active set on the patch
  bounds; trust box; a step is only taken where it raises the value) finishes the smooth
  maximum, and the pattern search goes on where Newton does not settle (maxima next to a
  ball's or torus's equator, where the profile's slope is unbounded).  At patch seams and
  corners the best samples of the other patches there are refined as well.  A flat end
  mill's maxima on its rim are found by a zoom search on the rim circle with a Newton finish
  along it, and on patch edges crossing the rim by solving |S_xy - c| = R along the edge (a
  ball's or bull's maximum is not on its rim, see ``_drop``).  Every candidate is a point of
  the surface under the tool, so the result never exceeds the true drop; the contact point
  returned is the surface point that attains the maximum.  Results are cached per exact
  (x, y) (the planner drops many points more than once).
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from cam.design.bezier import BezierPatch, Design

try:                                   # np.clip's ufunc itself (np.clip adds only Python checks)
    from numpy._core.umath import clip as _clip
except ImportError:                    # NumPy 1.x
    from numpy.core.umath import clip as _clip

__all__ = ["CutterShape", "cutter_spec", "cutter_kind", "profile_height", "ball_cl", "bull_cl_offset", "xy_newton_step", "DropCutter",
           "DropResult", "as_shape"]


@dataclasses.dataclass(frozen=True)
class CutterShape:
    """Minimal cutter description (radius R, corner radius r) for use without cam.tools."""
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
    """Height of the cutting surface above the tip at radial distance d >= 0 (inf beyond the
    radius, with a relative tolerance of 1e-12 at the rim, so a point found on the rim circle
    to rounding counts as under the tool).  Bull-nose profile: 0 up to a = radius - corner,
    then corner - sqrt(corner^2 - (d - a)^2); corner = radius is a ball, 0 a flat end mill.
    The one implementation of the profile (``cam.tools.Cutter.height`` uses it)."""
    d = np.asarray(d, dtype=float)
    a = radius - corner
    t = np.maximum(d - a, 0.0) if a != 0.0 else np.maximum(d, 0.0)
    if t.ndim:                          # in place: this runs on every candidate of a search
        # (no invalid operation: the square root's argument is clamped at 0, NaN stays NaN)
        q = np.square(t)
        np.subtract(corner * corner, q, out=q)
        np.maximum(q, 0.0, out=q)
        np.sqrt(q, out=q)
        h = np.subtract(corner, q, out=q)
    else:
        with np.errstate(invalid="ignore"):
            h = corner - np.sqrt(np.maximum(corner * corner - t * t, 0.0))
    if a > 0.0:
        h = np.where(d <= a, 0.0, h)
    return np.where(d <= radius * (1 + 1e-12), h, np.inf)


def xy_newton_step(Su, Sw, fx, fy, clip: float):
    """Newton step (du, dw) in patch parameters toward S_xy(u, w) = target, from the residual
    (fx, fy) = S_xy - target and the first derivatives Su, Sw (..., 3); each component clipped
    to +-clip, 0 where the xy Jacobian is singular.  Subtract it from (u, w)."""
    a, b, c, e = Su[..., 0], Sw[..., 0], Su[..., 1], Sw[..., 1]
    det = a * e - b * c
    with np.errstate(invalid="ignore", divide="ignore"):
        du = (e * fx - b * fy) / det
        dw = (-c * fx + a * fy) / det
    du = np.where(np.isfinite(du), np.clip(du, -clip, clip), 0.0)
    dw = np.where(np.isfinite(dw), np.clip(dw, -clip, clip), 0.0)
    return du, dw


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

    #: zoom rounds before Newton, on (u, w) and on the rim angle
    refine_rounds = 3
    #: rounds of the zoom search on a 5 x 5 grid, then 3 x 3 (ball and bull; the flat keeps 5 x 5)
    pattern_wide = 1
    rim_rounds = 2
    #: Newton steps of a flat end mill's interior search
    flat_newton = 5
    #: most points whose drop is kept for exact repeats
    cache_size = 1_000_000

    def __init__(self, design, cutter, spacing: float | None = None):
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
        ok &= self._seed_ok(self.pid, self.us, self.ws)
        self.pts, self.pid, self.us, self.ws = self.pts[ok], self.pid[ok], self.us[ok], self.ws[ok]
        self.pz = np.ascontiguousarray(self.pts[:, 2])
        self.evaluations = 0
        self._cache = {}
        # xy bucket grid of the samples (cells of R/4), samples sorted by (row, column)
        c = R / 4.0
        lo, hi = self.pts[:, :2].min(0), self.pts[:, :2].max(0)
        nc = int(np.floor((hi[0] - lo[0]) / c)) + 1
        nr = int(np.floor((hi[1] - lo[1]) / c)) + 1
        col = np.clip(np.floor((self.pts[:, 0] - lo[0]) / c).astype(np.int64), 0, nc - 1)
        row = np.clip(np.floor((self.pts[:, 1] - lo[1]) / c).astype(np.int64), 0, nr - 1)
        key = row * nc + col
        self._sorder = np.argsort(key, kind="stable")
        self._cell_start = np.searchsorted(key[self._sorder], np.arange(nr * nc + 1))
        self._sx = np.ascontiguousarray(self.pts[self._sorder, 0])
        self._sy = np.ascontiguousarray(self.pts[self._sorder, 1])
        self._sz = np.ascontiguousarray(self.pts[self._sorder, 2])
        self._spid = np.ascontiguousarray(self.pid[self._sorder])
        self._grid = (float(lo[0]), float(lo[1]), c, nr, nc)
        self._stencil_rows = int(np.ceil(2 * R * (1 + 1e-12) / c)) + 2
        # candidates per point of a block (the densest cells times the stencil's area), to
        # size the blocks
        dens = np.diff(self._cell_start).max()
        self._cand_per_point = int(dens * self._stencil_rows * (self._stencil_rows + 1))

    def _seed_ok(self, pid, us, ws):
        """Which samples seed the search (all; :class:`cam.plan.trims.TrimmedDropCutter` keeps
        those on the trimmed faces)."""
        return np.ones(pid.size, bool)

    def _eval(self, patch, u, w, order=0):
        if len(self.design.patches) == 1:
            return self.design.patches[0].evaluate(u, w, order)
        return self.design.evaluate(patch, u, w, order)

    def _eval_rows(self, patch, u, w, order=0):
        """:meth:`_eval` of 1-D arrays as one (nout, N, 3) array (rows S, Su, Sw, Suu, Suw,
        Sww up to ``order``): the same values, the derivatives as rows of one array."""
        ps = self.design.patches
        if len(ps) == 1:
            p = ps[0]
            if isinstance(p, BezierPatch):
                return p.evaluate_flat(u, w, order)
            d = p.evaluate(u, w, order)
        elif type(self.design).evaluate is Design.evaluate:
            return self.design.evaluate_flat(patch, u, w, order)
        else:
            d = self.design.evaluate(patch, u, w, order)
        return np.stack([a for a in d if a is not None])

    # -- objective: surface height minus tool profile at the CL xy ----------------------------
    def _value(self, cx, cy, patch, u, w):
        """Objective at (u, w) (any one shape; cx, cy broadcast against it)."""
        shape = np.shape(u)
        S = self._eval_rows(np.broadcast_to(patch, shape).reshape(-1),
                            np.asarray(u, float).reshape(-1), np.asarray(w, float).reshape(-1))[0]
        S = S.reshape(shape + (3,))
        d = np.hypot(S[..., 0] - cx, S[..., 1] - cy)
        self.evaluations += d.size
        v = S[..., 2] - profile_height(d, self.shape.radius, self.shape.corner)
        return np.where(np.isfinite(v), v, -np.inf)

    def drop(self, x, y, floor: float = -np.inf, refine: bool = True, chunk: int = 1000,
             cache: bool = True) -> DropResult:
        """Tip heights of the tool dropped at (x, y) onto the design (floor where untouched).

        ``floor``: one height, or one per point (an array of the points' shape).  Touched points
        get max(drop, floor), untouched ones the floor.  ``chunk`` bounds the points handled
        per block of the sample search.  ``cache=False``: neither look up nor keep the points'
        results (a caller that keeps its own cache of them; the results are the same)."""
        x = np.atleast_1d(np.asarray(x, dtype=float)).reshape(-1)
        y = np.atleast_1d(np.asarray(y, dtype=float)).reshape(-1)
        N = x.size
        floor = np.broadcast_to(np.asarray(floor, dtype=float).reshape(-1) if np.ndim(floor) else
                                np.asarray(floor, dtype=float), (N,))
        if not refine or not cache:
            z, cc, patch, u, w, touched = self._drop(x, y, refine, chunk)
        else:
            # results per point are independent of the batch (bit for bit in batches of two or
            # more; a one-point batch's surface products sum in another order, a rounding
            # difference): the planner drops many points more than once, so exact (x, y)
            # repeats come from a cache
            cache = self._cache
            keys = list(zip(x.tolist(), y.tolist()))
            miss = np.fromiter((k not in cache for k in keys), dtype=bool, count=N)
            im = np.nonzero(miss)[0]
            rows = np.empty((N, 7))
            ih = np.nonzero(~miss)[0]
            if ih.size:        # the hits first: a full cache is cleared below
                rows[ih] = np.array([cache[keys[i]] for i in ih.tolist()], dtype=float)
            if im.size:
                res = self._drop(x[im], y[im], True, chunk)
                if len(cache) + im.size > self.cache_size:
                    cache.clear()
                new = np.column_stack([res[0], res[1], res[2], res[3], res[4]])
                rows[im] = new
                cache.update(zip(keys if im.size == N else [keys[i] for i in im.tolist()],
                                 map(tuple, new.tolist())))
            z = rows[:, 0]
            cc = np.ascontiguousarray(rows[:, 1:4])
            patch = rows[:, 4].astype(np.int32)
            u, w = rows[:, 5].copy(), rows[:, 6].copy()
            touched = patch >= 0
        z = np.where(touched, np.maximum(z, floor), floor)
        return DropResult(z, cc, patch, u, w, touched)

    def _drop(self, x, y, refine: bool, chunk: int):
        """(z, cc, patch, u, w, touched) of the drop at the points, z = -inf where untouched."""
        N = x.size
        z, patch, u, w, bz, bp, bu, bw, bt, alts = self._search(x, y, chunk)
        touched = patch >= 0
        if refine and np.any(touched):
            idx = np.nonzero(touched)[0]
            z0 = z[idx].copy()
            # patch seams and corners: where the maximum found lies on its patch's edge, or the
            # best sample of another patch ties the best one (a repeated seam sample), the
            # refinement from that patch's best sample decides too (the higher is kept).  Which
            # points need it is known only after their own refinement, but each point's
            # refinement is independent of the others in its batch: every touched point's
            # other-patch samples are refined in the same batch as the points themselves (one
            # pass of the refinement's rounds instead of one per level), the results used
            # where they are needed
            lev = [idx[p2[idx] >= 0] for _, p2, _, _ in alts]
            ii = np.concatenate([idx] + lev)
            src = [(patch, u, w, z)] + [(p2, u2, w2, z2) for z2, p2, u2, w2 in alts]
            zr, ur, wr = self._refine(
                x[ii], y[ii], np.concatenate([s_[0][i_] for s_, i_ in zip(src, [idx] + lev)]),
                np.concatenate([s_[1][i_] for s_, i_ in zip(src, [idx] + lev)]),
                np.concatenate([s_[2][i_] for s_, i_ in zip(src, [idx] + lev)]),
                np.concatenate([s_[3][i_] for s_, i_ in zip(src, [idx] + lev)]))
            z[idx], u[idx], w[idx] = zr[:idx.size], ur[:idx.size], wr[:idx.size]
            o = idx.size
            for (z2, p2, u2, w2), il in zip(alts, lev):
                ui, wi = u[idx], w[idx]
                edge = (ui <= 0.0) | (ui >= 1.0) | (wi <= 0.0) | (wi >= 1.0)
                sel = (p2[idx] >= 0) & (edge | (z2[idx] >= z0))
                i2 = idx[sel]
                if i2.size:
                    k = o + np.searchsorted(il, i2)       # i2's rows of the batch
                    zs, us, ws = zr[k], ur[k], wr[k]
                    bet = zs > z[i2]
                    ib = i2[bet]
                    z[ib], patch[ib], u[ib], w[ib] = zs[bet], p2[ib], us[bet], ws[bet]
                o += il.size
            if self.kind == "flat":
                self._flat_rim(x, y, idx, z, patch, u, w, bz, bp, bu, bw, bt)
            # A ball's or bull's maximum is never on its rim circle d = R except where the
            # surface (or its boundary) is tangent to the tool's cylinder there: the profile's
            # slope is unbounded at the rim, so at any other rim point surface points just
            # inside the disc are higher (for the tool); the interior search approaches such
            # maxima from inside (continuing the zoom search where Newton does not settle), so
            # no rim search is needed (on 2.3e5 planner and 2.6e4 random points the former rim
            # search never raised a ball or bull drop).
        cc = np.full((N, 3), np.nan)
        if np.any(touched):
            cc[touched] = self.design.evaluate(patch[touched], u[touched], w[touched], order=0).S
        return z, cc, patch, u, w, touched

    @property
    def kind(self) -> str:
        return cutter_kind(self.shape)

    def refine_from(self, x, y, patch, u, w):
        """Local maximum of z - height(|S_xy - (x, y)|) on the given patches from the start
        parameters (u, w) (1-D arrays): the drop-cutter's own refinement (zoom search, then
        safeguarded Newton with the patch bounds as an active set, so it runs along an edge
        where the maximum is clipped there).  Returns (z, u, w); z = -inf where the start
        point is out of the tool's reach and no step reaches in."""
        x, y = np.asarray(x, float).reshape(-1), np.asarray(y, float).reshape(-1)
        patch = np.asarray(patch).reshape(-1).astype(np.int32)
        u, w = np.asarray(u, float).reshape(-1), np.asarray(w, float).reshape(-1)
        v0 = self._value(x, y, patch, u, w)
        return self._refine(x, y, patch, u.copy(), w.copy(), v0)

    def _flat_rim(self, x, y, idx, z, patch, u, w, bz, bp, bu, bw, bt):
        """Flat end mill: maxima on the rim circle (in place on z, patch, u, w at idx)."""
        R = self.shape.radius
        Sc = self._eval(patch[idx], u[idx], w[idx], order=0).S
        dcon = np.hypot(Sc[:, 0] - x[idx], Sc[:, 1] - y[idx])
        # the rim can win only if a rim-band sample comes within the sampling error of the
        # refined value (samples are at most ~spacing from any surface point)
        ir = idx[(bp[idx] >= 0) & (bz[idx] + 2.0 * self.spacing > z[idx])]
        # a maximum pinned at the rim: Newton along the circle from the contact
        near = dcon >= R - 3.0 * self.spacing
        ic = idx[near]
        if ic.size:
            t0 = np.arctan2(Sc[near, 1] - y[ic], Sc[near, 0] - x[ic])
            rz, ru, rw = self._rim(x[ic], y[ic], patch[ic], u[ic], w[ic], t0, rounds=1, k=1)
            better = rz > z[ic]
            ib = ic[better]
            z[ib], u[ib], w[ib] = rz[better], ru[better], rw[better]
        # and from the highest sample in the rim band
        if ir.size:
            rz, ru, rw = self._rim(x[ir], y[ir], bp[ir], bu[ir], bw[ir], bt[ir])
            better = rz > z[ir]
            ib = ir[better]
            z[ib], patch[ib], u[ib], w[ib] = rz[better], bp[ib], ru[better], rw[better]

    def _search(self, x, y, chunk: int = 1000):
        """Best sample under the tool at each point (the largest z - height(d) over the samples
        within R; ties to the nearest) and, for a flat end mill (whose rim search reads it), the
        highest sample in the rim band d >= R - 3 spacing (ties to the nearest; -inf, patch -1
        for the other cutters).

        Every sample within R is a candidate: the samples are bucketed on a uniform xy grid
        (sorted by row, then column), so the samples of the cells a tool disk covers in one grid
        row are one contiguous run; the runs of all points are expanded into one flat candidate
        array and reduced per point, with no per-point Python work."""
        N = x.size
        R, r = self.shape.radius, self.shape.corner
        z = np.full(N, -np.inf)
        patch = np.full(N, -1, dtype=np.int32)
        u = np.zeros(N)
        w = np.zeros(N)
        bz = np.full(N, -np.inf)            # best rim-band sample (surface z)
        bp = np.full(N, -1, dtype=np.int32)
        bu = np.zeros(N)
        bw = np.zeros(N)
        bt = np.zeros(N)                    # its angle about the tool axis
        # the best samples of up to three other patches (seams and corners: samples repeat on
        # every patch that meets there)
        alts = [(np.full(N, -np.inf), np.full(N, -1, dtype=np.int32), np.zeros(N), np.zeros(N))
                for _ in range(min(4, len(self.design.patches)) - 1)]
        if N == 0:
            return z, patch, u, w, bz, bp, bu, bw, bt, alts
        band0 = R - 3.0 * self.spacing
        flat = self.kind == "flat"          # the rim band is the flat end mill's only
        ub = R * (1 + 1e-12)
        g0x, g0y, c, nr, nc = self._grid
        start = self._cell_start
        sx, sy, sz = self._sx, self._sy, self._sz
        nrow = self._stencil_rows
        # each point's runs: the grid rows its disk meets, the columns within the disk's chord
        # over each row's band (a few cells wider than the disk, never narrower)
        per = max(1, (1 << 20) // max(1, int(self._cand_per_point)))
        for s0 in range(0, N, per):
            e0 = min(N, s0 + per)
            qx, qy = x[s0:e0], y[s0:e0]
            Q = qx.size
            r0 = np.floor((qy - ub - g0y) / c).astype(np.int64)
            rows = r0[:, None] + np.arange(nrow)[None, :]                      # (Q, nrow)
            yb0 = g0y + rows * c
            dy = np.maximum(np.maximum(yb0 - qy[:, None], qy[:, None] - (yb0 + c)), 0.0)
            hw = np.sqrt(np.maximum(ub * ub - dy * dy, 0.0))
            valid = (dy <= ub) & (rows >= 0) & (rows < nr)
            c0 = np.clip(np.floor((qx[:, None] - hw - g0x) / c).astype(np.int64), 0, nc - 1)
            c1 = np.clip(np.floor((qx[:, None] + hw - g0x) / c).astype(np.int64), 0, nc - 1)
            valid &= (qx[:, None] + hw >= g0x) & (qx[:, None] - hw < g0x + nc * c)
            rr = np.clip(rows, 0, nr - 1)
            a = start[rr * nc + c0]
            b = start[rr * nc + c1 + 1]
            L = np.where(valid, b - a, 0).reshape(-1)
            a = a.reshape(-1)
            M = int(L.sum())
            if M == 0:
                continue
            off = np.cumsum(L) - L
            cand = np.repeat(a - off, L)
            cand += np.arange(M)
            per_q = L.reshape(Q, nrow).sum(axis=1)
            # (in place where a temporary would be as long as the candidates)
            ex = sx[cand]
            ex -= np.repeat(qx, per_q)
            ey = sy[cand]
            ey -= np.repeat(qy, per_q)
            dist = np.multiply(ex, ex, out=ex)    # squared distance (ties and bounds alike)
            dist += np.multiply(ey, ey, out=ey)
            inr = dist < ub * ub
            scz = sz[cand]
            if r >= R:                            # ball: z - (R - sqrt(R^2 - d^2))
                sq = np.subtract(R * R, dist, out=ey)
                np.maximum(sq, 0.0, out=sq)
                np.sqrt(sq, out=sq)
                val = scz - R
                val += sq
            elif r <= 0.0:                        # flat: z
                val = scz.copy()
            else:
                val = scz - profile_height(np.sqrt(dist), R, r)
            val[~inr] = -np.inf
            nz = np.nonzero(per_q)[0]
            seg = (np.cumsum(per_q) - per_q)[nz]
            cnt = per_q[nz]

            def best_of(vv):
                """Per point (of nz): (ok, max, sorted-sample index of the nearest attaining it,
                the first in sample order among equally near ones).  The candidates attaining a
                point's maximum are few (one, bar repeated seam samples): they are ranked by
                (point, distance, position) on their own."""
                vmax = np.maximum.reduceat(vv, seg)
                ok = np.isfinite(vmax)
                tpos = np.flatnonzero(vv == np.repeat(np.where(ok, vmax, np.nan), cnt))
                own = np.searchsorted(seg, tpos, side="right") - 1
                if own.size > 1 and np.any(own[1:] == own[:-1]):
                    o = np.lexsort((tpos, dist[tpos], own))
                    tpos, own = tpos[o], own[o]
                    f = np.r_[True, own[1:] != own[:-1]]
                    tpos, own = tpos[f], own[f]
                first = np.full(seg.size, M - 1)
                first[own] = tpos
                return ok, vmax, cand[first]

            ok, vmax, cj = best_of(val)
            gq = s0 + nz[ok]
            jj = self._sorder[cj[ok]]
            z[gq] = vmax[ok]
            patch[gq], u[gq], w[gq] = self.pid[jj], self.us[jj], self.ws[jj]
            if alts:
                cp = self._spid[cand]
                other = cp != np.repeat(np.where(ok, self._spid[cj], -1), cnt)
                for lev, (za, pa, ua, wa) in enumerate(alts):
                    oka, vma, cja = best_of(np.where(other, val, -np.inf))
                    oka &= ok
                    gq = s0 + nz[oka]
                    jj = self._sorder[cja[oka]]
                    za[gq] = vma[oka]
                    pa[gq], ua[gq], wa[gq] = self.pid[jj], self.us[jj], self.ws[jj]
                    if lev + 1 < len(alts):
                        other &= cp != np.repeat(np.where(oka, self._spid[cja], -1), cnt)
            if not flat:
                continue
            band = np.where(inr & (dist >= band0 * band0 if band0 > 0 else inr), scz, -np.inf)
            ok, vmax, cj = best_of(band)
            gq = s0 + nz[ok]
            jj = self._sorder[cj[ok]]
            bz[gq] = vmax[ok]
            bp[gq], bu[gq], bw[gq] = self.pid[jj], self.us[jj], self.ws[jj]
            bt[gq] = np.arctan2(self.pts[jj, 1] - y[gq], self.pts[jj, 0] - x[gq])
        return z, patch, u, w, bz, bp, bu, bw, bt, alts

    # -- interior maximum: pattern search, then a safeguarded Newton iteration ---------------
    _I1 = np.array([0, 0, 1])         # (ru, ru, rw) x (ru, rw, rw): the Hessian's products
    _J1 = np.array([0, 1, 1])
    _I2 = np.array([1, 1, 2])         # (Su, Su, Sw) . (Su, Sw, Sw)
    _J2 = np.array([1, 2, 2])

    def _fgh(self, cx, cy, X):
        """Objective f = S_z - height(|S_xy - c|), its gradient and Hessian in (u, w) from
        second-order surface derivatives ``X`` (6, N, 3) (rows S, Su, Sw, Suu, Suw, Sww) as the
        rows of one (6, N) array: f, gu, gw, huu, huw, hww (f = -inf outside the tool's reach).

        The profile is taken as a function of rho = |S_xy - c|^2, smooth at the axis."""
        R, r = self.shape.radius, self.shape.corner
        a = R - r
        Xx, Xy, Xz = X[:, :, 0], X[:, :, 1], X[:, :, 2]
        px, py = Xx[0] - cx, Xy[0] - cy
        rho = px * px + py * py
        r1 = px * Xx[1:3]                                  # (ru, rw)
        r1 += py * Xy[1:3]
        r1 *= 2.0
        I2, J2 = self._I2, self._J2
        r2 = Xx[I2] * Xx[J2]                               # (ruu, ruw, rww)
        r2 += Xy[I2] * Xy[J2]
        r2 += px * Xx[3:6]
        r2 += py * Xy[3:6]
        r2 *= 2.0
        F = np.empty((6, px.size))
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            if a <= 0.0:                                   # ball: h = R - sqrt(R^2 - rho)
                sq = np.sqrt(np.maximum(R * R - rho, 0.0))
                h = R - sq
                h1 = 0.5 / sq                              # dh/drho
                h2 = 0.25 / (sq * sq * sq)                 # d2h/drho2
            else:                                          # flat bottom to a = R - r, torus
                dd = np.sqrt(rho)
                t = np.maximum(dd - a, 0.0)
                sq = np.sqrt(np.maximum(r * r - t * t, 0.0))
                on = t > 0
                h = np.where(on, r - sq, 0.0)
                g1 = t / sq                                # dh/dd
                g2 = r * r / (sq * sq * sq)                # d2h/dd2
                h1 = np.where(on, g1 / (2.0 * dd), 0.0)
                h2 = np.where(on, g2 / (4.0 * rho) - g1 / (4.0 * rho * dd), 0.0)
            f = np.where(rho > (R * (1 + 1e-12)) ** 2, -np.inf, Xz[0] - h)
            F[0] = np.where(np.isfinite(f), f, -np.inf)
            np.subtract(Xz[1:3], h1 * r1, out=F[1:3])
            np.subtract(Xz[3:6] - (h2 * r1[self._I1]) * r1[self._J1], h1 * r2, out=F[3:6])
        return F

    #: the zoom search's grids: (2, k * k) offsets (u row, w row) of a k x k grid on [-1, 1]^2
    _GRIDS = {k: np.stack([a.reshape(-1) for a in np.meshgrid(np.linspace(-1.0, 1.0, k),
                                                              np.linspace(-1.0, 1.0, k),
                                                              indexing="ij")])
              for k in (5, 3)}

    def _pattern(self, cx, cy, patch, u, w, best, du, dw, rounds):
        """Zoom search on (u, w): a 5 x 5 grid (3 x 3 after ``pattern_wide`` rounds) of
        half-width (du, dw) about the best point, halved each round ((u, w) pairs as the rows
        of (2, ...) arrays: one operation each for both; the grid points of all points as one
        flat batch, their patches and centres repeated once per grid size)."""
        D = np.stack([du, dw])
        UW = np.stack([u, w])
        n = u.size
        ar = np.arange(n)
        # a flat's maxima sit on its rim (a nonsmooth constraint for the grid): 5 x 5 throughout
        wide = rounds if self.kind == "flat" else self.pattern_wide
        rep = {}
        R, r = self.shape.radius, self.shape.corner
        for it in range(rounds):
            k = 5 if it < wide else 3
            G = self._GRIDS[k]
            C = _clip(UW[:, :, None] + G[:, None, :] * D[:, :, None], 0.0, 1.0)
            if k not in rep:
                rep[k] = (np.repeat(patch, k * k), np.repeat(cx, k * k), np.repeat(cy, k * k))
            pf, cxr, cyr = rep[k]
            S = self._eval_rows(pf, C[0].reshape(-1), C[1].reshape(-1))[0]
            dd = np.hypot(S[:, 0] - cxr, S[:, 1] - cyr)
            self.evaluations += dd.size
            v = S[:, 2] - profile_height(dd, R, r)
            v = np.where(np.isfinite(v), v, -np.inf).reshape(n, k * k)
            j = v.argmax(axis=1)
            vb = v[ar, j]
            imp = vb > best
            best = np.where(imp, vb, best)
            UW = np.where(imp, C[:, ar, j], UW)
            D *= 0.5
        return best, UW[0], UW[1]

    def _refine(self, cx, cy, patch, u, w, best, rounds: int | None = None, newton: int = 12,
                total: int = 18):
        """Maximum of the objective about the sample (u, w) on its patch.

        A zoom search (5 x 5 grid about the best point, from the sampling step, halved each
        round) for ``rounds`` rounds picks the basin; a safeguarded Newton ascent (exact
        second derivatives, active set on the parameter bounds, trust box; steps only accepted
        where they raise the value) converges quadratically on the smooth maximum.  Points
        where Newton has not settled after ``newton`` steps, or is pinned (maxima next to a
        ball's or torus's equator, where the profile's slope grows without bound) continue the
        zoom search to ``total`` rounds in all, as a plain zoom search from the sample would."""
        if rounds is None:
            rounds = self.refine_rounds
        du = self.steps[patch, 0]
        dw = self.steps[patch, 1]
        best, u, w = self._pattern(cx, cy, patch, u, w, best, du, dw, rounds)
        sc = 0.5 ** rounds
        if self.kind == "flat":
            # a flat's maxima off its rim are where the surface is level (Newton settles in a
            # few steps); near the rim its steps only creep toward the rim, which drop()
            # follows along the circle instead
            newton = min(newton, self.flat_newton)
        best, u, w, pinned, rest = self._newton(cx, cy, patch, u, w, best, 2 * sc * du, 2 * sc * dw,
                                                newton)
        rest = np.concatenate([pinned, rest])
        if self.kind == "flat" and rest.size:
            # a flat's unsettled points next to its rim: drop() follows the rim circle there
            S = self._eval(patch[rest], u[rest], w[rest], order=0).S
            R = self.shape.radius
            rest = rest[np.hypot(S[:, 0] - cx[rest], S[:, 1] - cy[rest]) < R - 3.0 * self.spacing]
        if rest.size and total > rounds:
            best[rest], u[rest], w[rest] = self._pattern(
                cx[rest], cy[rest], patch[rest], u[rest], w[rest], best[rest], sc * du[rest],
                sc * dw[rest], total - rounds)
        return best, u, w

    def _newton(self, cx, cy, patch, u, w, best, tu, tw, iters):
        """Safeguarded Newton ascent from (u, w) within a trust box (tu, tw): a step is taken
        only where it raises the value; a rejected step halves the box below the step taken
        (so the next is half as long), an accepted one lets the box grow back.

        Returns (best, u, w, pinned, moving): the points that stopped with a collapsed box
        (their steps kept failing: typically leaving the tool's reach) and those still
        moving after ``iters`` steps.

        The (u, w) pairs of every quantity (parameters, gradient, steps, trust box) are rows of
        one (2, n) array, and the objective with its derivatives one (6, n) array, so that each
        step is a few array operations whatever the number of points (the planner's batches
        are small: the operations' overhead, not the arithmetic, is the cost)."""
        UW = np.stack([u, w])
        best = best.copy()
        act = np.nonzero(np.isfinite(best))[0]
        if act.size == 0 or iters <= 0:
            return best, UW[0], UW[1], act[:0], act
        # the active points' state as the rows of one array (one selection per step):
        # F (f, gu, gw, huu, huw, hww), T, T0 (trust box, its initial size), C, St (the trial
        # point, its step), cx, cy
        Z = np.empty((16, act.size))
        Z[14] = cx[act]
        Z[15] = cy[act]
        Z[0:6] = self._fgh(Z[14], Z[15], self._eval_rows(patch[act], u[act], w[act], order=2))
        self.evaluations += act.size
        Z[6] = tu[act]
        Z[7] = tw[act]
        Z[8:10] = Z[6:8]
        pinned = []
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            for _ in range(iters):
                F, T, T0 = Z[0:6], Z[6:8], Z[8:10]
                G = F[1:3]
                huu, huw, hww = F[3], F[4], F[5]
                P = UW[:, act]
                det = huu * hww - huw * huw
                nd = (huu < 0) & (det > 0)                 # negative definite: Newton step
                gn = np.hypot(*(G * T))                    # otherwise the (box-scaled) gradient
                gn = np.where(gn > 0, gn, 1.0)
                S = np.where(nd, -(F[5:2:-2] * G - huw * G[::-1]) / det, T * T * G / gn)
                # active bounds: a variable at its bound with the ascent pointing out stays,
                # the other takes its 1-D Newton (or gradient) step
                Fx = ((P <= 0.0) & (G <= 0)) | ((P >= 1.0) & (G >= 0))
                fu, fw = Fx[0], Fx[1]
                Hd = F[3::2]                               # huu, hww
                S1 = np.where(Hd < 0, -G / Hd, T * np.sign(G))
                S = np.where(Fx, 0.0, np.where(Fx[::-1], S1, S))
                newt = np.where(fu, hww < 0, np.where(fw, huu < 0, nd))
                S = np.where(np.isfinite(S), S, 0.0)
                # settled: a full Newton step below 1e-9 (the value is then within ~1e-15 of
                # the local maximum), or a corner with the ascent pointing out
                A = np.abs(S)
                done = (newt & (np.maximum(A[0], A[1]) < 1e-9)) | (fu & fw)
                Q = T / np.maximum(A, 1e-300)
                sc = np.minimum(1.0, np.minimum(Q[0], Q[1]))
                C = _clip(P + S * sc, 0.0, 1.0, out=Z[10:12])
                St = np.abs(C - P, out=Z[12:14])
                keep = ((St[0] > 1e-13) | (St[1] > 1e-13)) & ~done
                # a point that stops with its trust box collapsed is pinned (its steps kept
                # leaving the tool's reach or failing), not converged
                Tc = T < 1e-6 * T0
                pin = ~keep & ~done & (Tc[0] | Tc[1])
                pinned.append(act[pin])
                if not np.any(keep):
                    return best, UW[0], UW[1], np.concatenate(pinned), act[keep]
                act = act[keep]
                Z = Z[:, keep]
                F, T, T0, C, St = Z[0:6], Z[6:8], Z[8:10], Z[10:12], Z[12:14]
                Fc = self._fgh(Z[14], Z[15], self._eval_rows(patch[act], C[0], C[1], order=2))
                self.evaluations += act.size
                acc = Fc[0] > np.maximum(F[0], best[act])
                ia = act[acc]
                UW[:, ia] = C[:, acc]
                best[ia] = Fc[0][acc]
                np.copyto(F, Fc, where=acc)
                Rs = St / T
                g = np.where(acc, 2.0, 0.5 * np.maximum(Rs[0], Rs[1]))
                np.minimum(T * g, T0, out=T)
        return best, UW[0], UW[1], np.concatenate(pinned), act

    def _invert(self, patch, u, w, tx, ty, iters: int = 4):
        """Newton solve S_xy(u, w) = (tx, ty) on the given patches from (u, w) (arrays of one
        shape); each step evaluates only the points not yet solved.

        Returns (u, w, z, ok); z is -inf where no solution in the patch was found."""
        shape = np.shape(u)
        u = np.array(u, dtype=float).reshape(-1)
        w = np.array(w, dtype=float).reshape(-1)
        tx = np.broadcast_to(tx, shape).reshape(-1)
        ty = np.broadcast_to(ty, shape).reshape(-1)
        patch = np.broadcast_to(patch, shape).reshape(-1)
        z = np.full(u.size, -np.inf)
        done = np.zeros(u.size, dtype=bool)
        act = np.arange(u.size)
        tol = 1e-10 + 1e-13 * (np.abs(tx) + np.abs(ty))
        for _ in range(iters):
            d = self._eval(patch[act], u[act], w[act], order=1)
            self.evaluations += act.size
            fx, fy = d.S[:, 0] - tx[act], d.S[:, 1] - ty[act]
            okn = np.hypot(fx, fy) < tol[act]
            z[act[okn]] = d.S[okn, 2]
            done[act[okn]] = True
            keep = ~okn
            if not np.any(keep):
                break
            act, fx, fy = act[keep], fx[keep], fy[keep]
            du, dw = xy_newton_step(d.Su[keep], d.Sw[keep], fx, fy, 0.25)
            u[act] = np.clip(u[act] - du, 0.0, 1.0)
            w[act] = np.clip(w[act] - dw, 0.0, 1.0)
        return u.reshape(shape), w.reshape(shape), z.reshape(shape), done.reshape(shape)

    def _rim(self, cx, cy, patch, u, w, t, rounds: int | None = None, k: int = 9, newton: int = 5):
        """Highest surface point on the circle |p_xy - c| = R: a zoom search on the angle for
        ``rounds`` rounds (it picks the basin), then a safeguarded Newton iteration on the angle
        (z'(t) = 0 from second-order derivatives along the circle; steps only accepted where
        they raise z)."""
        R = self.shape.radius
        if rounds is None:
            rounds = self.rim_rounds
        half = np.full(cx.size, 3.0 * self.spacing / R)
        best = np.full(cx.size, -np.inf)
        g = np.linspace(-1.0, 1.0, k) if k > 1 else np.zeros(1)
        P = np.broadcast_to(patch[:, None], (cx.size, k))
        ar = np.arange(cx.size)
        hit = np.zeros(cx.size, dtype=bool)    # an inversion failed (the circle may leave the patch)
        for it in range(rounds):
            tt = t[:, None] + g[None, :] * half[:, None]
            uu = np.broadcast_to(u[:, None], tt.shape)
            ww = np.broadcast_to(w[:, None], tt.shape)
            cu, cw, cz, ok = self._invert(P, uu, ww, cx[:, None] + R * np.cos(tt),
                                          cy[:, None] + R * np.sin(tt), iters=6 if it == 0 else 3)
            j = np.argmax(cz, axis=1)
            zb = cz[ar, j]
            hit |= ~np.all(ok, axis=1)
            imp = zb > best
            best = np.where(imp, zb, best)
            t = np.where(imp, tt[ar, j], t)
            u = np.where(imp, cu[ar, j], u)
            w = np.where(imp, cw[ar, j], w)
            half = half * 0.4
        # Newton on the angle
        act = np.nonzero(np.isfinite(best))[0]
        tau = half[act] * 2.5
        for _ in range(newton):
            if act.size == 0:
                break
            d = self._eval(patch[act], u[act], w[act], order=2)
            self.evaluations += act.size
            ta = t[act]
            qx, qy = -R * np.sin(ta), R * np.cos(ta)           # d target / dt
            a, b, c, e = d.Su[:, 0], d.Sw[:, 0], d.Su[:, 1], d.Sw[:, 1]
            with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                det = a * e - b * c
                vu = (e * qx - b * qy) / det                  # d(u, w)/dt
                vw = (-c * qx + a * qy) / det
                z1 = d.Su[:, 2] * vu + d.Sw[:, 2] * vw
                Q = d.Suu * (vu * vu)[:, None] + 2.0 * d.Suw * (vu * vw)[:, None] + d.Sww * (vw * vw)[:, None]
                rx, ry = -qy - Q[:, 0], qx - Q[:, 1]          # -R e(t) - Q_xy
                au = (e * rx - b * ry) / det                  # d2(u, w)/dt2
                aw = (-c * rx + a * ry) / det
                z2 = Q[:, 2] + d.Su[:, 2] * au + d.Sw[:, 2] * aw
                st = np.where(z2 < 0, -z1 / z2, tau * np.sign(z1))
                st = np.clip(np.where(np.isfinite(st), st, 0.0), -tau, tau)
                pu = u[act] + vu * st + 0.5 * au * st * st
                pw = w[act] + vw * st + 0.5 * aw * st * st
            pu = np.clip(np.where(np.isfinite(pu), pu, u[act]), 0.0, 1.0)
            pw = np.clip(np.where(np.isfinite(pw), pw, w[act]), 0.0, 1.0)
            # settled: a Newton step on the angle below 1e-12 rad
            keep = (st != 0) & (tau > 1e-15) & ~((z2 < 0) & (np.abs(st) < 1e-12))
            if not np.any(keep):
                break
            act, st, pu, pw, tau = act[keep], st[keep], pu[keep], pw[keep], tau[keep]
            tn = t[act] + st
            cu, cw, cz, ok = self._invert(patch[act], pu, pw, cx[act] + R * np.cos(tn),
                                          cy[act] + R * np.sin(tn), iters=3)
            acc = ok & (cz > best[act])
            hit[act[~ok]] = True
            ia = act[acc]
            best[ia], t[ia], u[ia], w[ia] = cz[acc], tn[acc], cu[acc], cw[acc]
            tau = np.where(acc, tau, 0.25 * tau)
        # where the circle leaves the patch the maximum is its crossing with the patch edge:
        # solve |S_xy - c| = R along the two nearest edges (any solution is a point on the rim,
        # kept only if higher), where an inversion failed
        ok = hit
        for fix_u in (True, False):
            if not np.any(ok):
                break
            ia = np.nonzero(ok)[0]
            uu = np.round(u[ia]) if fix_u else u[ia].copy()
            ww = w[ia].copy() if fix_u else np.round(w[ia])
            v = ww if fix_u else uu
            zc = np.full(ia.size, -np.inf)
            for _ in range(6):
                d = self._eval(patch[ia], uu, ww, order=1)
                self.evaluations += ia.size
                px, py = d.S[:, 0] - cx[ia], d.S[:, 1] - cy[ia]
                T = d.Sw if fix_u else d.Su
                gfun = px * px + py * py - R * R
                on = np.abs(np.sqrt(px * px + py * py) - R) < 1e-10 + 1e-13 * R
                zc = np.where(on, d.S[:, 2], zc)
                dg = 2.0 * (px * T[:, 0] + py * T[:, 1])
                with np.errstate(invalid="ignore", divide="ignore"):
                    st = np.where(on, 0.0, np.clip(gfun / dg, -0.25, 0.25))
                st = np.where(np.isfinite(st), st, 0.0)
                v = np.clip(v - st, 0.0, 1.0)
                if fix_u:
                    ww = v
                else:
                    uu = v
            acc = zc > best[ia]
            ib = ia[acc]
            best[ib], u[ib], w[ib] = zc[acc], uu[acc], ww[acc]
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
