"""Planning on trimmed B-rep designs (:class:`cam.design.trimmed.TrimmedDesign`): the drive
surface the drop-cutter follows and the footprint boundary.

The footprint is the union of the used faces minus their holes: the height field
(:class:`cam.design.trimmed.TrimmedHeightField`) says a point in a hole is not design, the side
step and the wall hold measure only design points, and ``check`` measures nothing there.

The tool follows the **drive surface**: every used face within its trimming loops, except that a
**through hole** (an inner loop of a face with no other used face under it seen from above, e.g.
a drilled hole) is capped by the face's own surface, as CAM systems' "cap holes" do: the passes
run over the hole at the face's height instead of dropping into it (no plunge, no cut below the
top, the hole's wall is never touched).  A loop with a used face under it (a pocket's opening
with its floor below) is followed: the tool goes down into the pocket.

The drop-cutter on the drive (:class:`TrimmedDropCutter`): seeds only from samples on the drive,
the exact refinement of :class:`cam.plan.cutter_location.DropCutter` on the patches, a refined
contact kept only where it lies on the drive (else the best seed sample), and the contacts on
the drive's trimming edges: the exact drop of the cutter onto each chord of the loops' 3-D
polylines (the loops are UV polygons within ``trim_tol_mm`` of the 3-D edges), the highest
kept.  Every candidate is a point of the drive (to the loops' tolerance), so the tool never
rests on a face's untrimmed extension beyond its edge, where another face (or nothing) is.

The footprint boundary (:class:`TrimBoundary`) samples the outer chords densely (the floor
outside the reach and the reach test follow the nearest edge point, not the nearest loop
vertex) and gives each kept chord its edge factor kappa (:meth:`TrimBoundary.edge_factor`):
how much deeper than a chord's vertical error the tool can cut along a face normal there,
which the forward step holds where the CL path rolls over an edge
(:func:`cam.plan.forward._edge_gouge`).
"""
from __future__ import annotations

import numpy as np

from cam.plan.boundary import _Boundary
from cam.plan.cutter_location import DropCutter, profile_height


def _face_loops_xyz(design, f, lp):
    """3-D polyline (M, 3) of face ``f``'s UV loop ``lp`` and the loop's patch parameters."""
    S = design.eval_face(f, lp[:, 0], lp[:, 1], order=0)
    return S


class DriveTrims:
    """The drive's trimming loops per face (module doc): ``kept[f]`` the UV polygons honoured
    (outer loops, and inner loops with another used face under them), ``capped`` the through
    holes (face, loop index); ``segs`` (K, 2, 3) the 3-D chords of the kept loops with their
    face and UV ends, ``outer`` (K,) whether a chord is on the footprint's boundary (not shared
    with another used face)."""

    def __init__(self, design, samples_xy):
        from matplotlib.path import Path
        from scipy.spatial import cKDTree

        self.design = design
        self.kept, self.capped, self._paths = {}, [], {}
        polys = {}
        for f, loops in design.loops.items():
            polys[f] = [_face_loops_xyz(design, f, np.asarray(lp, float)) for lp in loops]
        # samples of the used faces, per face (xy), for the through-hole test
        pid_face = design.patch_face
        for f, loops in design.loops.items():
            keep = []
            for i, lp in enumerate(loops):
                if i == 0:
                    keep.append(np.asarray(lp, float))
                    continue
                P = polys[f][i]
                others = samples_xy[1][pid_face[samples_xy[0]] != f]
                under = others.size and np.any(Path(P[:, :2]).contains_points(others))
                if under:
                    keep.append(np.asarray(lp, float))
                else:
                    self.capped.append((f, i))
            self.kept[f] = keep
            self._paths[f] = [Path(lp) for lp in keep]
        segs, face, uv0, uv1 = [], [], [], []
        for f, loops in design.loops.items():
            for i, lp in enumerate(loops):
                if (f, i) in self.capped:
                    continue
                P = polys[f][i]
                lp = np.asarray(lp, float)
                segs.append(np.stack([P[:-1], P[1:]], axis=1))
                face.append(np.full(len(P) - 1, f))
                uv0.append(lp[:-1])
                uv1.append(lp[1:])
        self.segs = np.concatenate(segs) if segs else np.zeros((0, 2, 3))
        self.face = np.concatenate(face) if face else np.zeros(0, np.int64)
        self.uv0 = np.concatenate(uv0) if uv0 else np.zeros((0, 2))
        self.uv1 = np.concatenate(uv1) if uv1 else np.zeros((0, 2))
        mid = 0.5 * (self.segs[:, 0] + self.segs[:, 1])
        self.half = 0.5 * np.linalg.norm(self.segs[:, 1, :2] - self.segs[:, 0, :2], axis=1)
        self._tree = cKDTree(mid[:, :2]) if len(mid) else None
        self._hmax = float(self.half.max()) if len(mid) else 0.0
        # a chord is shared when its midpoint lies on another face's chords (the common edge of
        # two used faces: the loops of both follow it within their tolerance)
        self.outer = np.ones(len(mid), bool)
        for f in np.unique(self.face):
            mine = np.nonzero(self.face == f)[0]
            oth = np.nonzero(self.face != f)[0]
            if oth.size == 0:
                continue
            d = _point_segment_distance(mid[mine], self.segs[oth], cKDTree(
                0.5 * (self.segs[oth, 0, :2] + self.segs[oth, 1, :2])), float(self.half[oth].max()))
            self.outer[mine] = d > 1e-3

    def inside(self, patch, u, w):
        """Whether patch parameters lie on the drive (the faces within their kept loops)."""
        d = self.design
        patch = np.asarray(patch, np.int64).ravel()
        u, w = np.asarray(u, float).ravel(), np.asarray(w, float).ravel()
        out = (patch >= 0) & np.isfinite(u) & np.isfinite(w)
        faces = d.patch_face[np.where(out, patch, 0)]
        for f in np.unique(faces[out]):
            f = int(f)
            if f not in self._paths:
                continue
            sel = np.nonzero(out & (faces == f))[0]
            U, V = d.to_face_uv(patch[sel], u[sel], w[sel])
            q = np.stack([U, V], 1)
            acc = np.zeros(sel.size, bool)
            for path in self._paths[f]:
                acc ^= path.contains_points(q)
            out[sel] = acc
        return out

    def patch_uw(self, face, U, V):
        """(patch, u, w) of face parameters (the patch whose box holds them)."""
        d = self.design
        patch = np.empty(np.size(U), np.int64)
        u, w = np.empty(np.size(U)), np.empty(np.size(U))
        for f in np.unique(face):
            sel = np.nonzero(face == f)[0]
            ks = d.face_patches(int(f))
            b = d.patch_box[ks]
            du = np.maximum(np.maximum(b[None, :, 0] - U[sel, None], U[sel, None] - b[None, :, 1]), 0)
            dv = np.maximum(np.maximum(b[None, :, 2] - V[sel, None], V[sel, None] - b[None, :, 3]), 0)
            j = np.argmin(du + dv, axis=1)
            bb = b[j]
            patch[sel] = ks[j]
            u[sel] = np.clip((U[sel] - bb[:, 0]) / (bb[:, 1] - bb[:, 0]), 0.0, 1.0)
            w[sel] = np.clip((V[sel] - bb[:, 2]) / (bb[:, 3] - bb[:, 2]), 0.0, 1.0)
        return patch, u, w

    def edge_drop(self, R, r, x, y, only=None, floor=None):
        """Exact drop of the cutter (radius R, corner r) at (x, y) onto the kept loops' chords
        (``only``: a mask of chords, e.g. ``outer``): (z, cc (N, 3), patch, u, w); z = -inf
        where no chord is within R.  Along a straight chord the objective z(t) - height(|xy(t)
        - c|) is concave (height is convex and nondecreasing in the distance, the distance
        convex in t), so a golden-section search on the part of the chord under the disc finds
        its maximum.  Only the chords that can be highest are searched: a chord's value is at
        most its higher end under the disc less height() at its least distance from the axis,
        and at least its value there; ``floor`` (N,): a height the result must beat (the drop
        onto the faces), chords that cannot are left out (z = -inf where none can)."""
        x = np.asarray(x, float).ravel()
        y = np.asarray(y, float).ravel()
        N = x.size
        z = np.full(N, -np.inf)
        cc = np.full((N, 3), np.nan)
        patch = np.full(N, -1, np.int64)
        u, w = np.zeros(N), np.zeros(N)
        if self._tree is None or N == 0:
            return z, cc, patch, u, w
        nb = self._tree.query_ball_point(np.column_stack([x, y]), R * (1 + 1e-9) + self._hmax)
        cnt = np.fromiter((len(a) for a in nb), np.int64, N)
        if cnt.sum() == 0:
            return z, cc, patch, u, w
        pi = np.repeat(np.arange(N), cnt)
        si = np.fromiter((j for a in nb for j in a), np.int64, int(cnt.sum()))
        if only is not None:
            m = only[si]
            pi, si = pi[m], si[m]
        a, b = self.segs[si, 0], self.segs[si, 1]
        v = b - a
        # the part of the chord within R of the axis: |a_xy + t v_xy - c|^2 <= R^2
        px, py = a[:, 0] - x[pi], a[:, 1] - y[pi]
        A = v[:, 0] ** 2 + v[:, 1] ** 2
        B = 2.0 * (px * v[:, 0] + py * v[:, 1])
        Cc = px * px + py * py - R * R
        disc = B * B - 4.0 * A * Cc
        ok = (disc >= 0) & (A > 0)
        sq = np.sqrt(np.where(ok, disc, 0.0))
        As = np.where(A > 0, A, 1.0)
        t0 = np.clip((-B - sq) / (2 * As), 0.0, 1.0)
        t1 = np.clip((-B + sq) / (2 * As), 0.0, 1.0)
        ok &= t1 >= t0
        pi, si, a, v, t0, t1 = pi[ok], si[ok], a[ok], v[ok], t0[ok], t1[ok]
        tc = np.clip(-B[ok] / (2 * As[ok]), t0, t1)     # nearest the axis, under the disc

        def val(t):
            q = a + t[:, None] * v
            dd = np.hypot(q[:, 0] - x[pi], q[:, 1] - y[pi])
            out = q[:, 2] - profile_height(np.minimum(dd, R), R, r)
            # a chord whose part under the disc is empty (its line crosses the disc beyond an
            # end: t0 = t1 clipped there) has no contact: its end is out of reach, not a rim
            # contact at height(R)
            return np.where(np.isfinite(out) & (dd <= R * (1 + 1e-9)), out, -np.inf)

        # bounds per chord (module doc): keep the chords whose upper bound reaches the best
        # lower bound of their point (and the floor)
        qc = a + tc[:, None] * v
        dmin = np.hypot(qc[:, 0] - x[pi], qc[:, 1] - y[pi])
        ub = (np.maximum(a[:, 2] + t0 * v[:, 2], a[:, 2] + t1 * v[:, 2])
              - profile_height(np.minimum(dmin, R), R, r))
        lb = val(tc)
        best = np.full(N, -np.inf)
        np.maximum.at(best, pi, lb)
        if floor is not None:
            best = np.maximum(best, np.asarray(floor, float).ravel())
        keep = ub >= best[pi] - 1e-9
        pi, si, a, v, t0, t1 = pi[keep], si[keep], a[keep], v[keep], t0[keep], t1[keep]
        g = 0.5 * (np.sqrt(5.0) - 1.0)
        lo, hi = t0.copy(), t1.copy()
        c1, c2 = hi - g * (hi - lo), lo + g * (hi - lo)
        f1, f2 = val(c1), val(c2)
        # to 1e-10 mm along the chord (one new evaluation per step)
        tol = 1e-10 / np.maximum(np.hypot(v[:, 0], v[:, 1]), 1e-300)
        for _ in range(80):
            left = f1 >= f2
            hi = np.where(left, c2, hi)
            lo = np.where(left, lo, c1)
            tn = np.where(left, hi - g * (hi - lo), lo + g * (hi - lo))
            fn = val(tn)
            c1, c2 = np.where(left, tn, c2), np.where(left, c1, tn)
            f1, f2 = np.where(left, fn, f2), np.where(left, f1, fn)
            if np.all(hi - lo < np.maximum(tol, 1e-15)):
                break
        ts = np.stack([t0, t1, 0.5 * (lo + hi)], 1)
        vs = np.stack([val(t0), val(t1), val(0.5 * (lo + hi))], 1)
        k = np.argmax(vs, axis=1)
        tb = ts[np.arange(ts.shape[0]), k]
        vb = vs[np.arange(ts.shape[0]), k]
        if pi.size == 0:
            return z, cc, patch, u, w
        o = np.lexsort((-vb, pi))
        first = o[np.r_[True, pi[o][1:] != pi[o][:-1]]]
        P = pi[first]
        z[P] = vb[first]
        cc[P] = a[first] + tb[first, None] * v[first]
        s = si[first]
        UV = self.uv0[s] + tb[first, None] * (self.uv1[s] - self.uv0[s])
        patch[P], u[P], w[P] = self.patch_uw(self.face[s], UV[:, 0], UV[:, 1])
        return z, cc, patch, u, w


def _point_segment_distance(p, segs, tree, hmax):
    """Distance in 3-D from points ``p`` (M, 3) to the nearest of ``segs`` (K, 2, 3) (the
    chords whose midpoints lie within the point's nearest midpoint distance + 2 hmax)."""
    d0, _ = tree.query(p[:, :2])
    out = np.full(len(p), np.inf)
    for i, nb in enumerate(tree.query_ball_point(p[:, :2], d0 + 2 * hmax + 1e-9)):
        if not nb:
            continue
        a, b = segs[nb, 0], segs[nb, 1]
        v = b - a
        L2 = np.maximum(np.sum(v * v, axis=1), 1e-300)
        t = np.clip(np.sum((p[i] - a) * v, axis=1) / L2, 0.0, 1.0)
        out[i] = float(np.min(np.linalg.norm(a + t[:, None] * v - p[i], axis=1)))
    return out


class TrimmedDropCutter(DropCutter):
    """The exact drop-cutter on the drive of a trimmed design (module doc)."""

    def __init__(self, design, cutter, spacing=None):
        self._trims = None
        super().__init__(design, cutter, spacing)

    def _seed_ok(self, pid, us, ws):
        if self._trims is None:
            # the through-hole test needs the used faces' samples (xy), before the filter
            ok_all = np.all(np.isfinite(self.pts), axis=1)
            onface = self.design.inside_trim(pid, us, ws) & ok_all
            self._trims = DriveTrims(self.design, (pid[onface], self.pts[onface, :2]))
        return self._trims.inside(pid, us, ws)

    @property
    def trims(self) -> DriveTrims:
        return self._trims

    def _drop(self, x, y, refine: bool, chunk: int):
        z, cc, patch, u, w, touched = super()._drop(x, y, refine, chunk)
        if not refine:
            return z, cc, patch, u, w, touched
        R, r = self.shape.radius, self.shape.corner
        bad = touched & ~self._trims.inside(patch, u, w)
        if np.any(bad):
            # the refined contact left the drive (onto a face's untrimmed extension): the best
            # seed sample (on the drive) instead; the edges below give the constrained maximum
            i = np.nonzero(bad)[0]
            zs, ccs, ps, us, ws, ts = super()._drop(x[i], y[i], False, chunk)
            z[i], cc[i], patch[i], u[i], w[i], touched[i] = zs, ccs, ps, us, ws, ts
        ez, ecc, ep, eu, ew = self._trims.edge_drop(R, r, x, y,
                                                    floor=np.where(touched, z, -np.inf))
        win = ez > np.where(touched, z, -np.inf)
        if np.any(win):
            z[win], cc[win], patch[win], u[win], w[win] = ez[win], ecc[win], ep[win], eu[win], ew[win]
            touched = touched | win
        return z, cc, patch, u, w, touched


class TrimBoundary(_Boundary):
    """The footprint boundary of a trimmed design: the drive's loop chords that are not shared
    between used faces (the outer edges and the followed inner loops), sampled along the
    chords at most ``step`` / 2 apart (as :class:`cam.plan.boundary._Boundary` samples the patch
    edges: a long straight edge has two loop vertices only, and the nearest boundary point, the
    floor z_b - height(R) and the reach test must not jump between them), with their heights and
    patch parameters; ``edge_drop`` is the exact drop onto those chords."""

    def __init__(self, trims: DriveTrims, h_rim: float, step: float = 0.05):
        from scipy.spatial import cKDTree

        m = np.asarray(trims.outer, bool)
        if not m.any():
            m = np.ones(len(trims.segs), bool)
        S = trims.segs[m]
        L = np.linalg.norm(S[:, 1] - S[:, 0], axis=1)
        k = np.maximum(np.ceil(2.0 * L / step).astype(np.int64), 1)
        # every chord's start and k - 1 interior points, and every chord's end
        ci = np.repeat(np.arange(len(S)), k)
        t = (np.arange(int(k.sum())) - np.repeat(np.cumsum(k) - k, k)) / np.repeat(k, k)
        ci = np.concatenate([ci, np.arange(len(S))])
        t = np.concatenate([t, np.ones(len(S))])
        pts = S[ci, 0] + t[:, None] * (S[ci, 1] - S[ci, 0])
        face = trims.face[m][ci]
        uv0, uv1 = trims.uv0[m][ci], trims.uv1[m][ci]
        UV = uv0 + t[:, None] * (uv1 - uv0)
        self.trims = trims
        self.mask = m
        self.xy, self.z = pts[:, :2], pts[:, 2]
        self.patch, self.u, self.w = trims.patch_uw(face, UV[:, 0], UV[:, 1])
        self.dt = np.full(len(pts), 1e-3)
        self.h_rim = float(h_rim)
        self.tree = cKDTree(self.xy)
        self.min_floor = float(np.min(self.z) - self.h_rim)

    def edge_factor(self, xy, rad):
        """kappa (M,) of points ``xy`` (M, 2): the largest edge factor of the drive's kept
        loop chords within ``rad`` (M,) mm in xy (0 where none is), see :meth:`_chord_kappa`
        (:func:`cam.plan.forward._edge_gouge`)."""
        tr = self.trims
        xy = np.asarray(xy, float).reshape(-1, 2)
        rad = np.broadcast_to(np.asarray(rad, float), (len(xy),))
        out = np.zeros(len(xy))
        if tr._tree is None or len(xy) == 0:
            return out
        kap = self._chord_kappa()
        nb = tr._tree.query_ball_point(xy, rad + tr._hmax + 1e-9)
        cnt = np.fromiter((len(a) for a in nb), np.int64, len(xy))
        if cnt.sum() == 0:
            return out
        pi = np.repeat(np.arange(len(xy)), cnt)
        si = np.fromiter((j for a in nb for j in a), np.int64, int(cnt.sum()))
        a, b = tr.segs[si, 0, :2], tr.segs[si, 1, :2]
        v = b - a
        L2 = np.maximum(np.sum(v * v, axis=1), 1e-300)
        t = np.clip(np.sum((xy[pi] - a) * v, axis=1) / L2, 0.0, 1.0)
        dist = np.hypot(*(a + t[:, None] * v - xy[pi]).T)
        np.maximum.at(out, pi, np.where(dist <= rad[pi], kap[si], 0.0))
        return out

    def _chord_kappa(self):
        """Edge factor of every kept loop chord: how much deeper than the vertical distance dz
        a tool lowered by dz from a non-penetrating position can cut along a design normal
        there.  Lowered by dz, the tool removes material to depth t along -n_i at a point p
        only if p - t n_i + dz z is outside the material; at a footprint edge with a vertical
        side wall (or on one face) that gives t <= dz n_iz, at a convex crease of faces i and j
        (material {(q - p) . n_i <= 0, (q - p) . n_j <= 0}) t <= dz max(n_iz, n_jz / (n_i . n_j)),
        either face's normal (the cosine taken at least 0.2, a crease of 78 degrees)."""
        if getattr(self, "_kappa", None) is not None:
            return self._kappa
        from scipy.spatial import cKDTree

        tr = self.trims
        d = tr.design
        mid = 0.5 * (tr.segs[:, 0] + tr.segs[:, 1])
        uv = 0.5 * (tr.uv0 + tr.uv1)
        p, u, w = tr.patch_uw(tr.face, uv[:, 0], uv[:, 1])
        ev = d.evaluate(p, u, w, order=1)
        n = np.cross(ev.Su, ev.Sw)
        n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
        n *= np.where(n[:, 2:3] < 0, -1.0, 1.0)
        kap = np.clip(n[:, 2], 0.0, 1.0)
        shared = np.nonzero(~np.asarray(tr.outer, bool))[0]
        if shared.size:
            # the other face's normal: its nearest chord midpoint
            for f in np.unique(tr.face[shared]):
                mine = shared[tr.face[shared] == f]
                oth = np.nonzero(tr.face != f)[0]
                if oth.size == 0:
                    continue
                _, j = cKDTree(mid[oth]).query(mid[mine])
                nj = n[oth[j]]
                c = np.maximum(np.sum(n[mine] * nj, axis=1), 0.2)
                kap[mine] = np.maximum.reduce([kap[mine], nj[:, 2], nj[:, 2] / c, n[mine, 2] / c])
        self._kappa = kap
        return kap

    def edge_drop(self, design, R, r, x, y, hf=None, **_):
        z, cc, patch, u, w = self.trims.edge_drop(R, r, x, y)
        return z, patch, u, w
