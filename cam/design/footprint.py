"""Inside-only footprint test of a Bezier height field at raster speed, with the height field's
own answer (:meth:`cam.design.heightfield.HeightField.query`'s ``inside``) everywhere.

The footprint F is the union of the patches' xy images (of their parts inside the trim loops,
for trimmed faces).  Its boundary lies on the xy images of the patches' four edges, of the
trim polygons (mapped through their faces) and of the points where a patch's xy Jacobian
vanishes (vertical tangent planes): an interior parameter point with a regular xy Jacobian
maps to an interior point of F, and so does a point of an edge that two patches of one face
share on its span grid when both patches' xy Jacobians are proven of one sign (the two sides
land on opposite sides of the edge's image): those inner edges are left out.

A raster over the patches' control nets' box marks as *near* every cell that such a curve can
pass through: the curves are sampled so that every point of them lies within 0.9 of a cell of
a sample (from a proven bound on the xy speed of each patch along u and w: a polynomial
patch's hodograph net, 2 n (w_max / w_min) times the net's xy diagonal for a rational one),
the samples' cells are marked and dilated by one cell; a patch whose xy Jacobian is not proven
free of zeros (its Bernstein coefficients of one sign; rational patches are not tried) marks
its control net's whole xy box.  A 4-connected region of the other cells meets no boundary
point, so it lies wholly inside or wholly outside F, and so does each run of such cells along
a raster row: three of its cells' centres (first, middle, last) are tested with the exact
query, and the run takes their common answer (a run whose three answers differ is left
near).  A point in a near cell is tested with the exact query; a point off the
raster (beyond every patch's control net, whose convex hull holds the patch) is outside.

The same curves (a patch edge, or a trim polygon's segment through its face) predict where a
ray leaves the footprint (:meth:`FootprintRaster.crossing`): the ray's bracket is met with the
chords between the curves' samples, and Newton on each curve met (its xy against the ray's)
gives the crossing to ~1e-11 mm.  The prediction is only a guess that spares exact tests; the
footprint stays the exact query's (:func:`sim.analysis.inpart._bracket` checks it).
"""
from __future__ import annotations

from math import comb

import numpy as np

from cam.arrays import nonzero_2d

MAX_CELLS = 1 << 21     # raster cells at most
SPAN = 0.9              # every boundary point within SPAN cells of a sample


def _net(patch):
    """(control points (n+1, m+1, 3), weights or None) of a :class:`BezierPatch`."""
    return patch.points, patch.weights


def speed_bounds(patch) -> tuple[float, float]:
    """Upper bounds (mm per unit parameter) on |d S_xy / du| and |d S_xy / dw| over the patch.

    Polynomial: the hodograph's net, n max |P_{i+1, j} - P_{i, j}|_xy (the derivative is a convex
    combination of those differences).  Rational (weights w > 0): 2 n (w_max / w_min) D, D the
    xy diagonal of the net's box (S_u = sum_i (omega_i B_i)' (Q_i - S) / W with the Q_i in the
    net's hull and sum_i |B_i'| <= 2 n)."""
    P, W = _net(patch)
    n, m = P.shape[0] - 1, P.shape[1] - 1
    xy = P[..., :2]
    if W is None or np.all(W == W.flat[0]):
        bu = n * float(np.max(np.linalg.norm(np.diff(xy, axis=0), axis=-1))) if n else 0.0
        bw = m * float(np.max(np.linalg.norm(np.diff(xy, axis=1), axis=-1))) if m else 0.0
        return bu, bw
    D = float(np.linalg.norm(xy.reshape(-1, 2).max(0) - xy.reshape(-1, 2).min(0)))
    r = float(W.max() / W.min())
    return 2 * n * r * D, 2 * m * r * D


def _bern_mul(f, g):
    """Bernstein coefficients of the products of tensor Bernstein polynomials ``f`` (K, a1+1,
    b1+1) and ``g`` (K, a2+1, b2+1), K at once."""
    a1, b1 = f.shape[1] - 1, f.shape[2] - 1
    a2, b2 = g.shape[1] - 1, g.shape[2] - 1

    def c(n):
        return np.array([comb(n, k) for k in range(n + 1)], float)

    fs = f * c(a1)[:, None] * c(b1)[None, :]
    gs = g * c(a2)[:, None] * c(b2)[None, :]
    h = np.zeros((f.shape[0], a1 + a2 + 1, b1 + b2 + 1))
    for i in range(a1 + 1):
        for j in range(b1 + 1):
            h[:, i:i + a2 + 1, j:j + b2 + 1] += fs[:, i, j, None, None] * gs
    return h / (c(a1 + a2)[:, None] * c(b1 + b2)[None, :])


def jacobian_sign(patches) -> np.ndarray:
    """Per patch the sign (+1, -1) of its xy Jacobian det (x_u y_w - x_w y_u) where it is
    proven non-zero on the whole parameter square, else 0: a polynomial patch whose det's
    Bernstein coefficients are all of one sign, away from zero (rational patches: 0, not
    tried).  Patches of one degree in one batch."""
    out = np.zeros(len(patches), np.int8)
    groups = {}
    for k, p in enumerate(patches):
        P, W = _net(p)
        if W is not None and not np.all(W == W.flat[0]):
            continue
        if P.shape[0] < 2 or P.shape[1] < 2:
            continue
        groups.setdefault(P.shape[:2], []).append(k)
    for (n1, m1), ks in groups.items():
        n, m = n1 - 1, m1 - 1
        P = np.stack([patches[k].points for k in ks])
        X, Y = P[..., 0], P[..., 1]
        xu, yu = n * np.diff(X, axis=1), n * np.diff(Y, axis=1)      # degree (n-1, m)
        xw, yw = m * np.diff(X, axis=2), m * np.diff(Y, axis=2)      # degree (n, m-1)
        det = (_bern_mul(xu, yw) - _bern_mul(yu, xw)).reshape(len(ks), -1)
        scale = np.max(np.abs(det), axis=1) + 1e-300
        out[ks] = np.where(det.min(1) > 1e-9 * scale, 1, np.where(det.max(1) < -1e-9 * scale, -1, 0))
    return out


def dilate3x3(m):
    """Binary dilation of the bool raster ``m`` by a 3 x 3 square (cells off the raster are
    false)."""
    r = m.copy()
    r[1:] |= m[:-1]
    r[:-1] |= m[1:]
    c = r.copy()
    c[:, 1:] |= r[:, :-1]
    c[:, :-1] |= r[:, 1:]
    return c


def _curve_params(bound, g):
    """Parameters 0..1 along an edge at most 2 SPAN g / bound apart (every point of the edge
    then within SPAN g of one)."""
    k = int(np.ceil(bound / (2 * SPAN * g))) if bound > 0 else 1
    return np.linspace(0.0, 1.0, max(k, 1) + 1)


def _face_grid(b):
    """(U breaks, V breaks, grid (nU, nV) of indices into ``b``) when the patch boxes ``b``
    (K, 4) tile their rectangle as a tensor grid (a B-spline face's spans), else None."""
    ub = np.unique(np.concatenate([b[:, 0], b[:, 1]]))
    vb = np.unique(np.concatenate([b[:, 2], b[:, 3]]))
    if len(b) != (len(ub) - 1) * (len(vb) - 1):
        return None
    grid = np.full((len(ub) - 1, len(vb) - 1), -1, np.int64)
    for r, bx in enumerate(b):
        i0, i1 = np.searchsorted(ub, bx[:2])
        j0, j1 = np.searchsorted(vb, bx[2:])
        if i1 != i0 + 1 or j1 != j0 + 1 or grid[i0, j0] >= 0:
            return None
        grid[i0, j0] = r
    return ub, vb, grid


def _eval_face(design, f, ks, b, U, V):
    """S at face parameters (U, V) of face ``f`` (patches ``ks``, boxes ``b``): by the grid of
    the boxes' breaks when they form one, else ``eval_face``."""
    fg = _face_grid(b)
    if fg is None:
        return np.concatenate([design.eval_face(f, U[s:s + 8192], V[s:s + 8192])
                               for s in range(0, U.size, 8192)])
    ub, vb, grid = fg
    i = np.clip(np.searchsorted(ub, U, side="right") - 1, 0, len(ub) - 2)
    j = np.clip(np.searchsorted(vb, V, side="right") - 1, 0, len(vb) - 2)
    k = ks[grid[i, j]]
    bb = design.patch_box[k]
    u = (U - bb[:, 0]) / (bb[:, 1] - bb[:, 0])
    w = (V - bb[:, 2]) / (bb[:, 3] - bb[:, 2])
    order = np.argsort(k, kind="stable")
    S = np.empty((U.size, 3))
    S[order] = design.evaluate(k[order], u[order], w[order], order=0).S
    return S


def _inner_edges(design, sign):
    """{(patch, edge)} (edge 0: u = 0, 1: u = 1, 2: w = 0, 3: w = 1) of the edges that two
    patches of one face share on its span grid, both with a proven xy Jacobian of the same
    sign: the face maps a neighbourhood of such an edge's points (off the trims) one to one
    onto a neighbourhood of their image (the two sides land on opposite sides of the edge's
    image), so they are not on the footprint's boundary."""
    out = set()
    pf = getattr(design, "patch_face", None)
    if pf is None:
        return out
    for f in np.unique(pf):
        ks = np.flatnonzero(pf == f)
        fg = _face_grid(design.patch_box[ks])
        if fg is None:
            continue
        grid = ks[fg[2]]
        nu, nv = grid.shape
        for i in range(nu):
            for j in range(nv):
                k = grid[i, j]
                if sign[k] == 0:
                    continue
                for e, (a, c) in enumerate(((i - 1, j), (i + 1, j), (i, j - 1), (i, j + 1))):
                    if 0 <= a < nu and 0 <= c < nv and sign[grid[a, c]] == sign[k]:
                        out.add((int(k), e))
    return out


class FootprintRaster:
    """The raster of a :class:`cam.design.heightfield.HeightField` (module doc): ``state``
    (ny, nx) int8: 1 inside, 0 outside, -1 near; cell (j, i) covers x in [x0 + i g, x0 +
    (i+1) g) and y likewise."""

    def __init__(self, hf, max_cells: int = MAX_CELLS):
        design = hf.design
        patches = list(design.patches)
        nets = [p.points[..., :2].reshape(-1, 2) for p in patches]
        lo = np.min([a.min(0) for a in nets], axis=0)
        hi = np.max([a.max(0) for a in nets], axis=0)
        span = np.maximum(hi - lo, 1e-9)
        g = float(max(np.sqrt(span[0] * span[1] / max_cells), 1e-6))
        nx = int(np.ceil(span[0] / g)) + 4
        ny = int(np.ceil(span[1] / g)) + 4
        self.g, self.x0, self.y0 = g, float(lo[0] - 2 * g), float(lo[1] - 2 * g)
        self.nx, self.ny = nx, ny
        marks = np.zeros((ny, nx), bool)
        bounds = [speed_bounds(p) for p in patches]
        sign = jacobian_sign(patches)
        inner = _inner_edges(design, sign)
        # the patches' edges (but the inner ones), all patches in one batched evaluation
        pk, uu, ww = [], [], []
        for k, (bu, bw) in enumerate(bounds):
            tu, tw = _curve_params(bu, g), _curve_params(bw, g)
            for e, (a, b) in enumerate(((np.zeros_like(tw), tw), (np.ones_like(tw), tw),
                                        (tu, np.zeros_like(tu)), (tu, np.ones_like(tu)))):
                if (k, e) in inner:
                    continue
                pk.append(np.full(a.size, k, np.int64))
                uu.append(a)
                ww.append(b)
        S = hf._batch.evaluate(np.concatenate(pk), np.concatenate(uu), np.concatenate(ww)).S
        self._mark(marks, S[:, 0], S[:, 1])
        # the boundary curves, each a segment A + tau E (tau in 0..1) of one patch's (u, w)
        # (cpatch >= 0) or of one face's (U, V) (cface >= 0), and their samples (xy, curve,
        # tau): the exits' predictor (:meth:`crossing`)
        # chords: consecutive samples of one curve (xy ends, curve, tau at both ends)
        # the patch edges, all at once: edge c holds samples first[c] .. first[c] + size[c] - 1
        size = np.array([a_.size for a_ in uu], np.int64)
        first = np.cumsum(size) - size
        last = first + size - 1
        ua, wa = np.concatenate(uu), np.concatenate(ww)
        A = np.column_stack([ua[first], wa[first]])
        cp = [np.array([int(k_[0]) for k_ in pk], np.int64)]
        cf = [np.full(len(uu), -1, np.int64)]
        cA, cE = [A], [np.column_stack([ua[last], wa[last]]) - A]
        c0 = len(uu)
        # chords j -> j + 1 within each edge, at tau = loc * step (np.linspace's values: its
        # step 1 / (size - 1), the last end exactly 1)
        cid = np.repeat(np.arange(c0), size - 1)
        loc = np.arange(cid.size) - np.repeat(np.cumsum(size - 1) - (size - 1), size - 1)
        j = first[cid] + loc
        step = 1.0 / (size - 1)[cid]
        t1 = (loc + 1) * step
        t1[loc + 1 == (size - 1)[cid]] = 1.0
        ch = [(S[j, :2], S[j + 1, :2], cid, loc * step, t1)]
        # the trim polygons' images (trimmed designs)
        for f, fx, fy, segs in self._trim_samples(design, bounds, g):
            if fx is None:              # not bounded: every patch of the face is near
                for k in np.flatnonzero(design.patch_face == f):
                    self._mark_box(marks, nets[k])
            else:
                self._mark(marks, fx, fy)
                A, E, rows, trow = segs
                cp.append(np.full(len(A), -1, np.int64))
                cf.append(np.full(len(A), int(f), np.int64))
                cA.append(np.asarray(A, float).reshape(-1, 2))
                cE.append(np.asarray(E, float).reshape(-1, 2))
                xy = np.column_stack([fx, fy])
                j = np.flatnonzero(rows[:-1] >= 0)
                t1 = np.where(rows[j + 1] == rows[j], trow[j + 1], 1.0)
                ch.append((xy[j], xy[j + 1], c0 + rows[j], trow[j], t1))
                c0 += len(A)
        self._cpatch = np.concatenate(cp)
        self._cface = np.concatenate(cf)
        self._cA = np.concatenate(cA)
        self._cE = np.concatenate(cE)
        self._ch = tuple(np.concatenate([c[i] for c in ch]) for i in range(5))
        self._tree = None
        self._design = design
        self._grids = {}
        for f in np.unique(self._cface[self._cface >= 0]):
            ks = np.flatnonzero(design.patch_face == f)
            fg = _face_grid(design.patch_box[ks])
            if fg is not None:
                self._grids[int(f)] = (ks,) + fg
        self._hf = hf
        near = dilate3x3(marks)
        # patches whose xy Jacobian may vanish: their whole box
        for k in np.flatnonzero(sign == 0):
            self._mark_box(near, nets[k], pad=2)
        self.state = self._free_runs_state(hf, ~near)

    def _free_runs_state(self, hf, free):
        """The raster's state from the cells that no boundary curve comes near (``free``):
        each row's runs of them (a run lies in one 4-connected region of such cells, wholly
        inside or outside the footprint) take the common answer of the exact query at the
        centres of their first, middle and last cells (-1 where the three differ)."""
        ny, nx = free.shape
        g = self.g
        state = np.full((ny, nx), -1, np.int8)
        edge = np.diff(np.pad(free, ((0, 0), (1, 1))).view(np.int8), axis=1)
        j0, i0 = nonzero_2d(edge == 1)        # run starts, row by row (C order) ...
        j1, i1 = nonzero_2d(edge == -1)       # ... and their ends (exclusive), paired
        if j0.size == 0:
            return state
        reps_i = np.stack([i0, (i0 + i1 - 1) // 2, i1 - 1], 1).ravel()
        reps_j = np.repeat(j0, 3)
        q = hf.query(self.x0 + (reps_i + 0.5) * g, self.y0 + (reps_j + 0.5) * g)
        ins = np.asarray(q.inside, bool).reshape(-1, 3)
        val = np.where(ins.all(1) | ~ins.any(1), ins[:, 0].astype(np.int8), -1).astype(np.int8)
        n = i1 - i0
        at = np.repeat(j0 * nx + i0 - (np.cumsum(n) - n), n) + np.arange(int(n.sum()))
        state.reshape(-1)[at] = np.repeat(val, n)
        return state

    def _cells(self, x, y):
        i = np.floor((np.asarray(x, float) - self.x0) / self.g)
        j = np.floor((np.asarray(y, float) - self.y0) / self.g)
        return j, i

    def _mark(self, marks, x, y):
        j, i = self._cells(x, y)
        ok = np.isfinite(i) & np.isfinite(j)
        j = np.clip(j[ok], 0, self.ny - 1).astype(np.int64)
        i = np.clip(i[ok], 0, self.nx - 1).astype(np.int64)
        marks[j, i] = True

    def _mark_box(self, marks, xy, pad=1):
        (j0, j1), (i0, i1) = (self._cells(xy[:, 0].min(), xy[:, 1].min()),
                              self._cells(xy[:, 0].max(), xy[:, 1].max()))
        j0, j1 = max(int(j0) - pad, 0), min(int(j1) + pad, self.ny - 1)
        i0, i1 = max(int(i0) - pad, 0), min(int(i1) + pad, self.nx - 1)
        marks[j0:j1 + 1, i0:i1 + 1] = True

    @staticmethod
    def _trim_samples(design, bounds, g):
        """Per trimmed face (face, x, y, (A, E, rep, t)) of points on its trim polygons' xy
        image, every point of the image within SPAN g of one (the polygons' segments A + t E in
        face (U, V), and each point's segment and t, the loops' closing vertices last); (face,
        None, None, None) where the face's patch boxes do not tile its parameter rectangle (no
        bound)."""
        loops = getattr(design, "loops", None) or {}
        for f, lps in loops.items():
            ks = np.flatnonzero(design.patch_face == f)
            b = design.patch_box[ks]
            su, sv = b[:, 1] - b[:, 0], b[:, 3] - b[:, 2]
            U0, U1, V0, V1 = b[:, 0].min(), b[:, 1].max(), b[:, 2].min(), b[:, 3].max()
            if np.any(su <= 0) or np.any(sv <= 0) or \
                    abs(np.sum(su * sv) - (U1 - U0) * (V1 - V0)) > 1e-9 * (U1 - U0) * (V1 - V0):
                yield f, None, None, None
                continue
            bu = max(bounds[k][0] / s for k, s in zip(ks, su))      # |dS_xy / dU| <= bu
            bv = max(bounds[k][1] / s for k, s in zip(ks, sv))
            pts, sA, sE, sr, stt = [], [], [], [], []
            nseg = 0
            for lp in lps:
                lp = np.asarray(lp, float)
                if np.any(lp[0] != lp[-1]):
                    lp = np.vstack([lp, lp[:1]])
                a, d = lp[:-1], np.diff(lp, axis=0)
                rho = 0.5 * (np.abs(d[:, 0]) * bu + np.abs(d[:, 1]) * bv)   # chord: to an end
                m = np.maximum(1, np.ceil(rho / (SPAN * g))).astype(np.int64)
                rep = np.repeat(np.arange(len(a)), m)
                t = (np.arange(rep.size) - np.repeat(np.cumsum(m) - m, m)) / np.repeat(m, m)
                pts.append(np.vstack([a[rep] + d[rep] * t[:, None], lp[-1:]]))
                sA.append(a), sE.append(d), sr.append(nseg + rep), stt.append(t)
                nseg += len(a)
            P = np.concatenate(pts)
            # each row's segment and t (-1: a loop's closing vertex, the t = 1 end of its last
            # segment): the predictor's chords join consecutive rows
            rows = np.concatenate([np.r_[r, -1] for r in sr])
            trow = np.concatenate([np.r_[t, 1.0] for t in stt])
            # clamped to the face's rectangle (the patches' boxes tile it): a 1-Lipschitz
            # map, and the parts of a chord outside the rectangle are on no patch
            U = np.clip(P[:, 0], U0, U1)
            V = np.clip(P[:, 1], V0, V1)
            S = _eval_face(design, int(f), ks, b, U, V)
            yield f, S[:, 0], S[:, 1], (np.concatenate(sA), np.concatenate(sE), rows, trow)

    NEWTON_STEPS = 12
    NEWTON_TOL_MM = 1e-11
    MIN_SINE = 1e-3
    NEAR_CHORDS = 12

    def _curve_eval(self, c, tau):
        """(C (N, 2), dC/dtau (N, 2)): the xy of boundary curves ``c`` at ``tau`` (one batched
        evaluation: a face's (U, V) on its span grid's patch, NaN off a grid)."""
        design = self._design
        A, E = self._cA[c], self._cE[c]
        uv = A + tau[:, None] * E
        k = self._cpatch[c].copy()
        u = np.clip(uv[:, 0], 0, 1)
        w = np.clip(uv[:, 1], 0, 1)
        su = np.ones(c.size)
        sv = np.ones(c.size)
        fc = self._cface[c]
        for f in np.unique(fc[fc >= 0]):
            m = np.flatnonzero(fc == f)
            fg = self._grids.get(int(f))
            if fg is None:
                continue                          # (not a span grid: no prediction)
            ks, ub, vb, grid = fg
            U, V = uv[m, 0], uv[m, 1]
            i = np.clip(np.searchsorted(ub, U, side="right") - 1, 0, len(ub) - 2)
            j = np.clip(np.searchsorted(vb, V, side="right") - 1, 0, len(vb) - 2)
            kk = ks[grid[i, j]]
            bb = design.patch_box[kk]
            su[m], sv[m] = bb[:, 1] - bb[:, 0], bb[:, 3] - bb[:, 2]
            k[m], u[m], w[m] = kk, (U - bb[:, 0]) / su[m], (V - bb[:, 2]) / sv[m]
        C = np.full((c.size, 2), np.nan)
        D = np.full((c.size, 2), np.nan)
        ok = np.flatnonzero(k >= 0)
        if ok.size:
            d = self._hf._batch.evaluate(k[ok], u[ok], w[ok])
            C[ok] = d.S[:, :2]
            D[ok] = ((d.Su[:, :2] / su[ok, None]) * E[ok, 0:1]
                     + (d.Sw[:, :2] / sv[ok, None]) * E[ok, 1:2])
        return C, D

    def crossing(self, o, d, lo, hi):
        """Where the rays ``o + s d`` (xy, (N, 2) each) meet the footprint's boundary curves
        (the patches' outer edges and the trim polygons' images) for s in [lo, hi]: the
        smallest such s per ray (NaN where none is found; lo where the crossing is less than
        half a bracket before lo: a ray from a point on the boundary).  A prediction only (the curves'
        samples near each bracket seed a Newton solve of C(tau) = o + s d): the caller checks
        it with the exact test (:func:`sim.analysis.inpart._bracket`)."""
        o = np.asarray(o, float).reshape(-1, 2)
        d = np.asarray(d, float).reshape(-1, 2)
        lo = np.asarray(lo, float).ravel()
        hi = np.asarray(hi, float).ravel()
        out = np.full(len(o), np.nan)
        ca, cb, cc, ct0, ct1 = self._ch
        if len(o) == 0 or len(cc) == 0:
            return out
        if self._tree is None:
            from cam.design.nearest import NearestPoints
            self._tree = NearestPoints(0.5 * (ca + cb))
            self._half = 0.5 * float(np.max(np.hypot(*(cb - ca).T)))
        mid = o + (0.5 * (lo + hi))[:, None] * d
        dl = np.hypot(d[:, 0], d[:, 1])
        # the NEAR_CHORDS chords nearest to each bracket's middle that can meet it
        rad = 0.5 * (hi - lo) * dl + self._half + 1e-9
        k = min(self.NEAR_CHORDS, len(cc))
        dist, chd = self._tree.query(mid, k=k, distance_upper_bound=float(rad.max()))
        dist, chd = dist.reshape(len(o), k), chd.reshape(len(o), k)
        m = dist <= rad[:, None]
        if not m.any():
            return out
        ray = np.nonzero(m)[0]
        chd = chd[m]
        # the ray's bracket against each chord (widened a little at both: the curve bends
        # away from its chord): o + s d = a + lam (b - a)
        dd = d[ray]
        e = cb[chd] - ca[chd]
        w = ca[chd] - o[ray]
        with np.errstate(invalid="ignore", divide="ignore"):
            den = dd[:, 0] * -e[:, 1] + e[:, 0] * dd[:, 1]
            s = (w[:, 0] * -e[:, 1] + e[:, 0] * w[:, 1]) / den
            lam = (dd[:, 0] * w[:, 1] - dd[:, 1] * w[:, 0]) / den
            W = (hi - lo)[ray]
            pad = np.hypot(e[:, 0], e[:, 1]) * 0.1 / np.maximum(dl[ray], 1e-300)
            m = (lam >= -0.1) & (lam <= 1.1) & (s >= lo[ray] - 0.5 * W - pad) & \
                (s <= hi[ray] + pad)
        ray, chd, s, lam = ray[m], chd[m], s[m], lam[m]
        if ray.size == 0:
            return out
        cur = cc[chd]
        # one seed per (ray, curve)
        key = np.lexsort((np.abs(lam - 0.5), cur, ray))
        ray, chd, s, lam, cur = ray[key], chd[key], s[key], lam[key], cur[key]
        first = np.ones(ray.size, bool)
        first[1:] = (ray[1:] != ray[:-1]) | (cur[1:] != cur[:-1])
        ray, chd, s, lam, cur = ray[first], chd[first], s[first], lam[first], cur[first]
        tau = ct0[chd] + np.clip(lam, 0, 1) * (ct1[chd] - ct0[chd])
        dd = d[ray]
        dn2 = np.maximum(np.einsum("ij,ij->i", dd, dd), 1e-300)
        # Newton on C(tau) = o + s d, each seed until it converges (NEWTON_STEPS at most)
        res = np.full(ray.size, np.inf)
        D = np.full((ray.size, 2), np.nan)
        act = np.arange(ray.size)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            for it in range(self.NEWTON_STEPS + 1):
                Ca, Da = self._curve_eval(cur[act], tau[act])
                da = dd[act]
                F = Ca - (o[ray[act]] + s[act, None] * da)
                r = np.hypot(F[:, 0], F[:, 1])
                res[act], D[act] = r, Da
                go = ~(r <= 0.1 * self.NEWTON_TOL_MM) & np.isfinite(r)
                if it == self.NEWTON_STEPS or not go.any():
                    break
                act, Da, da, F = act[go], Da[go], da[go], F[go]
                # [D, -d] (dtau, ds) = -F
                det = -Da[:, 0] * da[:, 1] + da[:, 0] * Da[:, 1]
                dt = (F[:, 0] * da[:, 1] - da[:, 0] * F[:, 1]) / det
                ds = (-Da[:, 0] * F[:, 1] + Da[:, 1] * F[:, 0]) / det
                tau[act] = np.clip(tau[act] + np.where(np.isfinite(dt), dt, 0.0), -0.5, 1.5)
                s[act] = s[act] + np.where(np.isfinite(ds), ds, 0.0)
            # crossing at an angle (sine >= MIN_SINE): a ray along the boundary (a lattice
            # line on a straight edge) or tangent to it is left to the exact test
            sine = np.abs(D[:, 0] * dd[:, 1] - D[:, 1] * dd[:, 0]) / np.maximum(
                np.hypot(D[:, 0], D[:, 1]) * np.sqrt(dn2), 1e-300)
            ok = (res <= self.NEWTON_TOL_MM) & (tau >= 0) & (tau <= 1) \
                & (s >= lo[ray] - 0.5 * (hi - lo)[ray]) & (s <= hi[ray]) \
                & (sine >= self.MIN_SINE)
        if ok.any():
            best = np.full(len(o), np.inf)
            np.minimum.at(best, ray[ok], s[ok])
            # (a crossing just before lo, a ray from a point on the boundary: at lo)
            out = np.where(np.isfinite(best), np.maximum(best, lo), np.nan)
        return out

    def lookup(self, x, y):
        """State (int8: 1 inside, 0 outside, -1 not known here) of points (x, y) (1-D): off
        the raster (beyond the patches' control nets, which hold the footprint) outside."""
        j, i = self._cells(x, y)
        ok = (i >= 0) & (i < self.nx) & (j >= 0) & (j < self.ny)
        out = np.where(np.isfinite(i) & np.isfinite(j), 0, -1).astype(np.int8)
        out[ok] = self.state[j[ok].astype(np.int64), i[ok].astype(np.int64)]
        return out
