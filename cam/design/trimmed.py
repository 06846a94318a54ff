"""Trimmed B-rep designs: Bezier patches that belong to trimmed faces, and their height field.

A :class:`TrimmedDesign` is a :class:`cam.design.bezier.Design` whose patches are the exact
rational Bezier pieces of CAD faces (see :mod:`cam.design.step`). Patch ``k`` covers the box
``patch_box[k] = (U0, U1, V0, V1)`` of its face's (U, V) parameters: ``U = U0 + u (U1 - U0)``.
Each trimmed face keeps its trimming loops as closed UV polygons (outer and inner wires,
sampled so that the surface along each chord stays within ``trim_tol_mm`` of the 3-D edge);
a point belongs to the face when it lies inside an odd number of its loops.

Every query that the analysis makes honours the loops: :class:`TrimmedHeightField` (heights,
normals, footprint: a hole or pocket in a face is not that face) and :meth:`inside_trim`
(closest points, extremes). Area and bounds are of the trimmed faces.
"""
from __future__ import annotations

import dataclasses
from typing import Optional

import numpy as np

from cam.design.bezier import Design
from cam.design.heightfield import HeightField, _nine_grids, _param_grid, _tess_counts


@dataclasses.dataclass
class TrimmedDesign(Design):
    """Design made of the Bezier pieces of trimmed faces (module doc).

    ``patch_face`` (P,) face index of each patch; ``patch_box`` (P, 4) its (U0, U1, V0, V1);
    ``loops``: {face: [UV polygon (M, 2), ...]} for trimmed faces (outer first);
    ``edge_points``: (E, 3) points on the used faces' 3-D boundary edges (for bounds);
    ``info``: what the reader reports (units, faces, skin, conversion checks)."""
    patch_face: np.ndarray = None
    patch_box: np.ndarray = None
    loops: dict = dataclasses.field(default_factory=dict)
    edge_points: Optional[np.ndarray] = None
    info: dict = dataclasses.field(default_factory=dict)
    trim_tol_mm: float = 1e-5
    kind: str = "brep"

    def __post_init__(self):
        self.patch_face = np.asarray(self.patch_face, np.int64)
        self.patch_box = np.asarray(self.patch_box, float).reshape(-1, 4)
        self._paths = {}

    # ----------------------------------------------------------------- trims
    def to_face_uv(self, patch, u, w):
        b = self.patch_box[np.asarray(patch, np.int64)]
        return b[..., 0] + np.asarray(u) * (b[..., 1] - b[..., 0]), b[..., 2] + np.asarray(w) * (b[..., 3] - b[..., 2])

    #: cells a side of a face's trim raster (:class:`cam.design.uvloop.LoopClassifier`)
    trim_cells = 1024

    def _loop_classifiers(self, f):
        """The classifiers of face ``f``'s loops, even-odd together (cached): one
        :class:`cam.design.uvloop.LoopClassifier` over all of them (one raster for the face,
        not one per loop: a face with many holes builds in a fraction of the time)."""
        d = self._paths.setdefault(f, {})
        if "loops" not in d:
            from cam.design.uvloop import LoopClassifier
            d["loops"] = [LoopClassifier(list(self.loops[f]), n=self.trim_cells)]
        return d["loops"]

    def inside_face(self, face: int, U, V) -> np.ndarray:
        """Whether face-UV points lie inside the face's trimming loops (even-odd rule over the
        UV polygons, by the face's exact raster classifier, :mod:`cam.design.uvloop`)."""
        U = np.asarray(U, float).ravel()
        V = np.asarray(V, float).ravel()
        if face not in self.loops:
            return np.ones(U.size, bool)
        out = np.zeros(U.size, bool)
        for c in self._loop_classifiers(face):
            lo, hi = c.lo, c.lo + c.n * c.cell     # the loop's raster box: outside it, out
            i = np.nonzero((U >= lo[0]) & (U < hi[0]) & (V >= lo[1]) & (V < hi[1]))[0]
            if i.size:
                out[i] ^= c.contains(U[i], V[i])
        return out

    #: each patch's parameter square is cut into this many sub-squares a side for
    #: :meth:`_patch_states`
    state_split = 4

    def _patch_states(self) -> np.ndarray:
        """(P, G, G) int8, G = ``state_split``: 1 when every parameter point (u, w) of the
        sub-square [a/G, (a+1)/G] x [b/G, (b+1)/G] of a patch lies on its trimmed face, 0 when
        none does, -1 when the trim runs near (cached). Decided on the loops' rasters: the
        raster cells that the sub-square's UV box (widened by a few ulps) covers are all
        wholly inside (or all outside) a loop, and every point of the box falls in one of them
        (the raster index is monotone in U, V), so :meth:`inside_face` gives the same answer
        at every such point."""
        st = getattr(self, "_states", None)
        if st is not None:
            return st
        G = self.state_split
        st = np.ones((len(self.patch_box), G, G), np.int8)
        t = np.arange(G + 1) / G
        for f in self.loops:
            ks = self.face_patches(f)
            b = self.patch_box[ks]
            su, sv = b[:, 1] - b[:, 0], b[:, 3] - b[:, 2]
            eps = (1e-9 * (np.abs(b).max(1) + 1.0))[:, None, None]
            # sub-square (k, a, c): U in [lo_u, hi_u], V in [lo_v, hi_v]
            lo_u = (b[:, 0, None] + t[None, :-1] * su[:, None])[:, :, None] - eps
            hi_u = (b[:, 0, None] + t[None, 1:] * su[:, None])[:, :, None] + eps
            lo_v = (b[:, 2, None] + t[None, :-1] * sv[:, None])[:, None, :] - eps
            hi_v = (b[:, 2, None] + t[None, 1:] * sv[:, None])[:, None, :] + eps
            lo_u, hi_u, lo_v, hi_v = (np.broadcast_to(x, (ks.size, G, G)).ravel()
                                      for x in (lo_u, hi_u, lo_v, hi_v))
            state = np.zeros(lo_u.size, np.int8)    # parity of the loops wholly around a box
            known = np.ones(lo_u.size, bool)
            for c in self._loop_classifiers(f):
                n = c.n
                hi = c.lo + n * c.cell
                apart = (hi_u < c.lo[0]) | (lo_u >= hi[0]) | (hi_v < c.lo[1]) | (lo_v >= hi[1])
                q = np.flatnonzero(known & ~apart)
                if q.size == 0:
                    continue
                i0 = np.floor((lo_u[q] - c.lo[0]) / c.cell[0])
                i1 = np.floor((hi_u[q] - c.lo[0]) / c.cell[0])
                j0 = np.floor((lo_v[q] - c.lo[1]) / c.cell[1])
                j1 = np.floor((hi_v[q] - c.lo[1]) / c.cell[1])
                within = ((lo_u[q] >= c.lo[0]) & (hi_u[q] < hi[0]) & (lo_v[q] >= c.lo[1])
                          & (hi_v[q] < hi[1]) & (i0 >= 0) & (i1 < n) & (j0 >= 0) & (j1 < n))
                # cells of the box clipped to the raster: all outside the loop counts wherever
                # the box lies; all inside only when the box is within the raster
                I0, I1 = np.clip(i0, 0, n - 1).astype(int), np.clip(i1, 0, n - 1).astype(int)
                J0, J1 = np.clip(j0, 0, n - 1).astype(int), np.clip(j1, 0, n - 1).astype(int)
                for r, qq in enumerate(q):
                    cells = c.cls[I0[r]:I1[r] + 1, J0[r]:J1[r] + 1]
                    if not cells.any():          # cls: 0 outside, 1 inside, -1 near
                        continue
                    if within[r] and cells.min() == 1:
                        state[qq] ^= 1
                    else:
                        known[qq] = False
            st[ks] = np.where(known, state, -1).reshape(ks.size, G, G)
        self._states = st
        return st

    def inside_trim(self, patch, u, w) -> np.ndarray:
        """Whether patch parameters (arrays) lie on the trimmed face (not in a hole)."""
        patch = np.asarray(patch, np.int64).ravel()
        u = np.asarray(u, float).ravel()
        w = np.asarray(w, float).ravel()
        patch, u, w = np.broadcast_arrays(patch, u, w)
        out = np.ones(patch.size, bool)
        ok = (patch >= 0) & np.isfinite(u) & np.isfinite(w)
        out &= ok
        if not self.loops:
            return out
        # points in [0, 1]^2 of a patch that the trim does not come near: its known state
        G = self.state_split
        inb = ok & (u >= 0) & (u <= 1) & (w >= 0) & (w <= 1)
        with np.errstate(invalid="ignore"):
            a = np.minimum(np.where(inb, u, 0) * G, G - 1).astype(np.int64)
            c = np.minimum(np.where(inb, w, 0) * G, G - 1).astype(np.int64)
        st = self._patch_states()[np.where(ok, patch, 0), a, c]
        known = inb & (st >= 0)
        out[known] = st[known] == 1
        rest = ok & ~known
        faces = self.patch_face[np.where(rest, patch, 0)]
        for f in np.unique(faces[rest]):
            f = int(f)
            if f not in self.loops:
                continue
            sel = np.nonzero(rest & (faces == f))[0]
            U, V = self.to_face_uv(patch[sel], u[sel], w[sel])
            out[sel] = self.inside_face(f, U, V)
        return out

    def patch_neighbours(self) -> np.ndarray:
        """(P, 4) int64: the patch across each edge of patch k (0: u = 0, 1: u = 1, 2: w = 0,
        3: w = 1) on the same face's span grid, -1 where none (the face's boundary, or a
        face whose patch boxes do not form a grid) (cached).  Across an edge u = 1 the
        neighbour's u = 0 is the same curve with the same w (the spans share their V range),
        and so on for the others."""
        nb = getattr(self, "_neighbours", None)
        if nb is not None:
            return nb
        from cam.design.footprint import _face_grid
        nb = np.full((len(self.patch_box), 4), -1, np.int64)
        for f in np.unique(self.patch_face):
            ks = self.face_patches(int(f))
            fg = _face_grid(self.patch_box[ks])
            if fg is None:
                continue
            g = ks[fg[2]]                                    # (nU, nV) patch indices
            nb[g[1:, :], 0] = g[:-1, :]
            nb[g[:-1, :], 1] = g[1:, :]
            nb[g[:, 1:], 2] = g[:, :-1]
            nb[g[:, :-1], 3] = g[:, 1:]
        self._neighbours = nb
        return nb

    def face_patches(self, face: int) -> np.ndarray:
        return np.nonzero(self.patch_face == face)[0]

    def eval_face(self, face: int, U, V, order: int = 0):
        """S (and derivatives with respect to the face's U, V) at face parameters."""
        U = np.asarray(U, float).ravel()
        V = np.asarray(V, float).ravel()
        ks = self.face_patches(face)
        b = self.patch_box[ks]
        # the patch whose box holds (U, V) (nearest box for points just outside)
        du = np.maximum(np.maximum(b[None, :, 0] - U[:, None], U[:, None] - b[None, :, 1]), 0)
        dv = np.maximum(np.maximum(b[None, :, 2] - V[:, None], V[:, None] - b[None, :, 3]), 0)
        j = np.argmin(du + dv, axis=1)
        k = ks[j]
        bb = b[j]
        su, sv = bb[:, 1] - bb[:, 0], bb[:, 3] - bb[:, 2]
        d = self.evaluate(k, (U - bb[:, 0]) / su, (V - bb[:, 2]) / sv, order=max(order, 0))
        if order == 0:
            return d.S
        return d.S, d.Su / su[:, None], d.Sw / sv[:, None]

    # ----------------------------------------------------------------- measures
    @property
    def area(self) -> float:
        """Area of the trimmed faces (mm^2): Gauss quadrature over untrimmed faces, Green's
        theorem over the UV trimming loops of trimmed ones (module :func:`trimmed_face_area`)."""
        if getattr(self, "_area", None) is None:
            tot = 0.0
            for f in np.unique(self.patch_face):
                tot += face_area(self, int(f))
            self._area = tot
        return self._area

    @property
    def bounds(self) -> np.ndarray:
        if getattr(self, "_bounds", None) is None:
            if not self.loops:
                return Design.bounds.fget(self)
            self._bounds = _trimmed_bounds(self)
        return self._bounds.copy()

    def height_field(self):
        """The height field: trims honoured, or the plain one when no used face is trimmed."""
        hf = TrimmedHeightField(self) if self.loops else HeightField(self)
        hf._hf_report = skin_report(self)
        return hf


_GL = {}


def _gauss(n):
    if n not in _GL:
        _GL[n] = np.polynomial.legendre.leggauss(n)
    return _GL[n]


def _area_element(design, k, u, w):
    d = design.patches[int(k)].evaluate(u, w, order=1)
    return np.linalg.norm(np.cross(d.Su, d.Sw), axis=-1)


def face_area(design: TrimmedDesign, face: int, n: int = 16) -> float:
    """Area of one face (mm^2). Untrimmed: n x n Gauss-Legendre per patch. Trimmed: for each
    loop the line integral of G(U, V) dV with G = int_{U_min}^{U} |S_U x S_V| dU (Green), the
    inner integral by Gauss-Legendre per patch span, 4 Gauss points per polygon chord; the
    face is |outer| - sum |inner| (loops' orientation does not matter)."""
    ks = design.face_patches(face)
    x, wt = _gauss(n)
    t = 0.5 * (x + 1.0)
    if face not in design.loops:
        U, W = np.meshgrid(t, t, indexing="ij")
        WW = np.outer(wt, wt) * 0.25
        return float(sum(np.sum(_area_element(design, k, U, W) * WW) for k in ks))
    box = design.patch_box[ks]
    vmin, vmax = float(box[:, 2].min()), float(box[:, 3].max())
    xg, wg = _gauss(4)
    vals = []
    for lp in design.loops[face]:
        p0, p1 = lp[:-1], lp[1:]
        tq = 0.5 * (xg + 1.0)
        Q = p0[:, None, :] + (p1 - p0)[:, None, :] * tq[None, :, None]       # (S, 4, 2)
        dV = (p1[:, 1] - p0[:, 1])[:, None] * (0.5 * wg)[None, :]             # (S, 4)
        Uq, Vq = Q[..., 0].ravel(), Q[..., 1].ravel()
        Vc = np.clip(Vq, vmin, vmax)
        G = np.zeros(Uq.size)
        for k, bx in zip(ks, box):
            # half-open V spans so that a point on a break belongs to one row of patches
            inv = (Vc >= bx[2]) & ((Vc < bx[3]) | ((bx[3] >= vmax) & (Vc <= bx[3])))
            hi = np.minimum(Uq, bx[1])
            m = inv & (hi > bx[0])
            if not m.any():
                continue
            idx = np.nonzero(m)[0]
            a, b = bx[0], hi[idx]
            su, sv = bx[1] - bx[0], bx[3] - bx[2]
            s = a + (b - a)[:, None] * t[None, :]                               # (m, n)
            wl = np.broadcast_to(((Vc[idx] - bx[2]) / sv)[:, None], s.shape)
            g = _area_element(design, k, (s - bx[0]) / su, wl) / (su * sv)
            G[idx] += np.sum(g * wt[None, :], axis=1) * 0.5 * (b - a)
        vals.append(abs(float(np.sum(G.reshape(dV.shape) * dV))))
    return vals[0] - sum(vals[1:])


def _trimmed_bounds(design: TrimmedDesign) -> np.ndarray:
    """Bounds of the trimmed faces: interior extremes (grid samples inside the trims, then a
    bounded local optimisation kept if it stays inside) and the 3-D boundary edge points."""
    from scipy.optimize import minimize

    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    if design.edge_points is not None and len(design.edge_points):
        lo = np.minimum(lo, design.edge_points.min(0))
        hi = np.maximum(hi, design.edge_points.max(0))
    for k, p in enumerate(design.patches):
        U, W, d = p.grid(41, 41, order=0)
        ins = design.inside_trim(np.full(U.size, k), U.ravel(), W.ravel()).reshape(U.shape)
        if not ins.any():
            continue
        S = d.S
        for c in range(3):
            for sign in (1.0, -1.0):
                vals = np.where(ins, sign * S[..., c], np.inf)
                i, j = np.unravel_index(np.argmin(vals), vals.shape)
                best = vals[i, j]

                def f(x, c=c, sign=sign, p=p):
                    dd = p.evaluate(np.array([x[0]]), np.array([x[1]]), order=1)
                    return sign * dd.S[0, c], sign * np.array([dd.Su[0, c], dd.Sw[0, c]])

                r = minimize(f, np.array([U[i, j], W[i, j]]), jac=True, method="L-BFGS-B",
                             bounds=[(0, 1), (0, 1)], options=dict(ftol=1e-15, gtol=1e-13, maxiter=50))
                if design.inside_trim([k], [r.x[0]], [r.x[1]])[0]:
                    best = min(best, float(r.fun))
                if sign > 0:
                    lo[c] = min(lo[c], best)
                else:
                    hi[c] = max(hi[c], -best)
    return np.array([lo, hi])


def skin_report(design) -> Optional[dict]:
    """The height-field report of a B-rep design from its reader's skin analysis (faces that
    face +Z under another face: undercuts, and the footprint area they lose), or None."""
    skin = design.info.get("skin")
    if skin is None:
        return None
    return dict(height_field=not skin["undercut_faces"], folds=[], overlaps=[],
                checked_points=skin["checked_points"], undercut_faces=skin["undercut_faces"],
                footprint_area_lost_mm2=skin["footprint_area_lost_mm2"])


class TrimmedHeightField(HeightField):
    """z(x, y) of a trimmed design: :class:`HeightField` with the trims honoured.

    The seed tessellation keeps the grid quads of each patch that touch its trimmed face (a
    quad is kept when it or a neighbour has a vertex inside the loops); a vertical ray from
    above on that 3-D tessellation seeds the face met first (the skin seen from +Z); Newton
    on the patch is exact and its solution counts only if it lies inside the trim, otherwise
    the other patches under the point are tried."""

    block = 1 << 19  # many patches: larger blocks amortise the per-patch Newton overhead
    tess = dict(lo=8, hi=128, target_mm=1.0)
    margin_pad = 1e-3  # trim loops are polygons: a boundary point can be a chord's sag away

    def __init__(self, design: TrimmedDesign, tol: float = 1e-12, max_iter: int = 40):
        # the trim test of every patch's seed grid in one call (not one per patch)
        grids = []
        self._nine = _nine_grids(design, 1)     # read again by HeightField.__init__
        self._tess_counts = _tess_counts(design, self._nine, **self.tess)
        for k, (nu, nw) in enumerate(self._tess_counts):
            U, W = _param_grid(nu, nw)
            grids.append((np.full(U.size, k), U.ravel(), W.ravel()))
        ins = design.inside_trim(*(np.concatenate(g) for g in zip(*grids)))
        cut = np.cumsum([0] + [g[1].size for g in grids])
        self._grid_inside = [ins[a:b] for a, b in zip(cut[:-1], cut[1:])]
        super().__init__(design, tol, max_iter)
        o3d = self._o3d
        self._scene3 = o3d.t.geometry.RaycastingScene()
        self._scene3.add_triangles(o3d.core.Tensor(self._verts3d.astype(np.float32)),
                                   o3d.core.Tensor(self._tris.astype(np.uint32)))
        self._top = float(self._verts3d[:, 2].max()) + 1.0

    def _quad_filter(self, k, U, W):
        """The grid quads that touch patch ``k``'s trimmed face: a quad is kept when it or
        a neighbour has a vertex inside the loops."""
        ins = self._grid_inside[k].reshape(U.shape)
        q = ins[:-1, :-1] | ins[1:, :-1] | ins[1:, 1:] | ins[:-1, 1:]
        qd = q.copy()
        qd[1:] |= q[:-1]
        qd[:-1] |= q[1:]
        qd[:, 1:] |= q[:, :-1]
        qd[:, :-1] |= q[:, 1:]
        return qd

    def _seed(self, x, y):
        o3d = self._o3d
        rays = np.zeros((x.size, 6), np.float32)
        rays[:, 0], rays[:, 1], rays[:, 2], rays[:, 5] = x, y, self._top, -1.0
        r = self._scene3.cast_rays(o3d.core.Tensor(rays))
        hit = np.isfinite(r["t_hit"].numpy())
        patch = np.full(x.size, -1, np.int64)
        u = np.full(x.size, 0.5)
        w = np.full(x.size, 0.5)
        if hit.any():
            prim = r["primitive_ids"].numpy()[hit].astype(np.int64)
            uv = r["primitive_uvs"].numpy()[hit].astype(np.float64)
            patch[hit], u[hit], w[hit] = self._tri_seed(prim, uv)
        miss = np.nonzero(~hit)[0]
        if miss.size:  # flat projection, then the nearest triangle within the margin
            patch[miss], u[miss], w[miss] = super()._seed(x[miss], y[miss])
        return patch, u, w

    def _newton(self, k, x, y, u, w):
        ua, wa, S, Nrm, conv = super()._newton(k, x, y, u, w)
        if conv.any():
            i = np.nonzero(conv)[0]
            conv[i] = self.design.inside_trim(np.full(i.size, k), ua[i], wa[i])
        return ua, wa, S, Nrm, conv

    def _newton_own(self, pk, x, y, u, w):
        ua, wa, S, Nrm, conv = super()._newton_own(pk, x, y, u, w)
        if conv.any():
            i = np.nonzero(conv)[0]
            conv[i] = self.design.inside_trim(pk[i], ua[i], wa[i])
        return ua, wa, S, Nrm, conv

    def _solve(self, x, y):
        """As HeightField._solve, with the trim test once over all converged points; the
        points it rejects are retried on the other patches under them."""
        patch, z, normal, inside, uo, wo, po, sel, conv = self._first_pass(x, y)
        i = np.nonzero(inside)[0]
        ok = self.design.inside_trim(po[i], uo[i], wo[i])
        out = i[~ok]
        inside[out], z[out], normal[out], po[out], uo[out], wo[out] = False, np.nan, np.nan, -1, np.nan, np.nan
        retry = np.nonzero(~inside & (patch >= 0))[0]
        if retry.size and len(self.design.patches) > 1:
            self._retry_other_patches(retry, patch, x, y, z, normal, inside, uo, wo, po)
        flip = normal[:, 2] < 0
        normal[flip] *= -1
        return z, normal, inside, po, uo, wo

    def height_field_report(self, n: int = 65, samples: int = 200_000) -> dict:
        if self._hf_report is None:
            self._hf_report = skin_report(self.design) or super().height_field_report(n, samples)
        return self._hf_report
