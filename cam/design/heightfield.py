"""Height-field view of a design: z(x, y) and the +Z normal at arbitrary xy points.

Method: every patch is tessellated on a parameter grid and projected flat onto z = 0; the
triangle under each query point (the first of its bin whose barycentric coordinates are all
>= -1e-9, :func:`kernels.patch.locate_seeds`, where Taichi runs; open3d's RaycastingScene's
vertical ray with ``use_kernel`` False) or, for points just outside the tessellation (the true
boundary can bulge out past its chords), the nearest triangle (open3d) gives through its
barycentric coordinates a seed (patch, u, w); Newton's method on the patch, solving
(x(u, w), y(u, w)) = (x, y) with the parameters clamped to [0, 1], makes it exact: a point is
inside when the xy residual is below ``tol`` (1e-12 mm by default), and then z is exact to the
same order times the slope. Points whose seed patch fails are retried on the other patches.
Near vertical walls (n_z -> 0) z is ill-conditioned in xy by nature (dz = dxy / tan), so there
the 1e-9 mm holds only for the solved (u, w), not for the slope-amplified xy.  Every point's
seed and iteration are its own: a point gets the same answer in any batch.

The Newton solves of ``cam.design.patch_batch.KERNEL_MIN_POINTS`` points or more run in
parallel in :mod:`kernels.patch` (the iteration of :meth:`HeightField._newton_chunk`, step
for step; ``HeightField.use_kernel`` / ``PatchBatch.use_kernel`` False: NumPy always, and the
seeds from open3d, so that Taichi is not started).  A query of ``kernel_seed_min`` points or
more (the analysis's lattices and crests) seeds and solves all its points in the two kernels
at once, in place, and passes only the points not solved there (no triangle under them, or
Newton failed on the seed's patch) to the per-block path (the same seeds again, then the
nearest triangle and the other patches): the same answers as the per-block path, without its
ordering, gathers and scatters.
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cam.design.differential import normal_curvature, patch_orientation

_BLOCK = 1 << 16


def _to_domain(old, new):
    """Keep a Newton update inside [0, 1]: a step that leaves goes 90 % of the way to the
    bound (landing exactly on a bound can stall on a singular Jacobian at vertical walls)."""
    new = np.where(new < 0.0, 0.1 * old, new)
    new = np.where(new > 1.0, 1.0 - 0.1 * (1.0 - old), new)
    return new


def _spatial_order(x, y, per_cell: float = 16.0) -> np.ndarray:
    """An order of the points (x, y) by cells of about ``per_cell`` points, row by row, so
    that consecutive points are close (the ray casts and gathers of the seeds then stay in
    cache); non-finite points last. Every point's answer is independent of the order."""
    n = x.size
    ok = np.isfinite(x) & np.isfinite(y)
    if n < 4096 or not ok.any():
        return np.arange(n)
    x0, x1, y0, y1 = x[ok].min(), x[ok].max(), y[ok].min(), y[ok].max()
    h = max(np.sqrt(max(x1 - x0, 1e-9) * max(y1 - y0, 1e-9) * per_cell / n), 1e-9)
    nx = int((x1 - x0) / h) + 1
    with np.errstate(invalid="ignore"):
        key = np.floor((y - y0) / h) * nx + np.floor((x - x0) / h)
    key = np.where(ok, key, np.inf)
    return np.argsort(key)


def _normals(Nrm, f_, Su, Sw, o):
    """``Nrm[f_] = (Su x Sw) * o`` (unnormalised), component by component."""
    Nrm[f_, 0] = (Su[:, 1] * Sw[:, 2] - Su[:, 2] * Sw[:, 1]) * o
    Nrm[f_, 1] = (Su[:, 2] * Sw[:, 0] - Su[:, 0] * Sw[:, 2]) * o
    Nrm[f_, 2] = (Su[:, 0] * Sw[:, 1] - Su[:, 1] * Sw[:, 0]) * o


class HeightQuery(NamedTuple):
    z: np.ndarray        # (...) mm, NaN outside
    normal: np.ndarray   # (..., 3) unit, n_z >= 0 (NaN outside)
    inside: np.ndarray   # (...) bool
    patch: np.ndarray    # (...) int, -1 outside
    u: np.ndarray        # (...) NaN outside
    w: np.ndarray        # (...)


def _tess_count(patch, lo=8, hi=96, target_mm=1.0, S=None) -> tuple[int, int]:
    """Seed grid points (nu, nw) of ``patch``: about ``target_mm`` apart along its 9 x 9
    sample grid (``S``: that grid's points, when already evaluated)."""
    if S is None:
        S = patch.grid(9, 9, order=0)[2].S
    lu = np.max(np.sum(np.linalg.norm(np.diff(S, axis=0), axis=-1), axis=0))
    lw = np.max(np.sum(np.linalg.norm(np.diff(S, axis=1), axis=-1), axis=1))
    nu = int(np.clip(np.ceil(lu / target_mm), lo, hi)) + 1
    nw = int(np.clip(np.ceil(lw / target_mm), lo, hi)) + 1
    return nu, nw


_GRIDS: dict = {}


def _param_grid(nu: int, nw: int):
    """``np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nw), indexing="ij")``, shared
    between patches and height fields (read only)."""
    g = _GRIDS.get((nu, nw))
    if g is None:
        if len(_GRIDS) > 4096:
            _GRIDS.clear()
        g = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nw), indexing="ij")
        for a in g:
            a.flags.writeable = False
        g = _GRIDS[(nu, nw)] = tuple(g)
    return g


def _bezier(design) -> bool:
    return bool(design.patches) and all(hasattr(p, "_matrix") for p in design.patches)


def _nine_grids(design, order: int):
    """Per patch the derivatives (order 0: S; 1: S, Su, Sw; each (9, 9, 3)) on its 9 x 9
    parameter grid, as :meth:`BezierPatch.grid` gives them, all patches in one batched
    evaluation (:mod:`cam.design.patch_batch`); None for designs of other patches."""
    if not _bezier(design):
        return None
    from cam.design.patch_batch import patch_batch

    U, W = np.meshgrid(np.linspace(0, 1, 9), np.linspace(0, 1, 9), indexing="ij")
    n = len(design.patches)
    d = patch_batch(design, order).evaluate(np.repeat(np.arange(n), 81), np.tile(U.ravel(), n),
                                            np.tile(W.ravel(), n))
    keys = ("S",) if order == 0 else ("S", "Su", "Sw")
    parts = [getattr(d, k).reshape(n, 9, 9, 3) for k in keys]
    return [tuple(np.ascontiguousarray(a[k]) for a in parts) for k in range(n)]


def _tess_counts(design, grids=None, **tess) -> list:
    """:func:`_tess_count` of every patch of ``design`` (``grids``: its :func:`_nine_grids`
    of order 1, when already evaluated: their S is the order-0 evaluation's, bit for bit)."""
    g = grids if grids is not None else _nine_grids(design, 0)
    if g is None:
        return [_tess_count(p, **tess) for p in design.patches]
    return [_tess_count(p, S=gk[0], **tess) for p, gk in zip(design.patches, g)]


def _orientations(design, grids=None) -> np.ndarray:
    """:func:`patch_orientation` of every patch (the same vote, from batched grids;
    ``grids``: :func:`_nine_grids` of order 1, when already evaluated)."""
    g = grids if grids is not None else _nine_grids(design, 1)
    if g is None:
        return np.array([patch_orientation(p) for p in design.patches])
    # the z component of np.cross(Su, Sw) of all patches at once (np.cross's arithmetic,
    # and its layout: each patch's sum runs over the same strided view as before)
    Su = np.stack([a[1] for a in g])
    Sw = np.stack([a[2] for a in g])
    cp = np.zeros(Su.shape)
    cz = cp[..., 2]
    np.multiply(Su[..., 0], Sw[..., 1], out=cz)
    cz -= Su[..., 1] * Sw[..., 0]
    return np.array([1.0 if np.sum(c[..., 2]) >= 0 else -1.0 for c in cp])


def _seed_grids(design, counts):
    """Per patch its seed grid (U, W, S (nu, nw, 3)) for ``counts`` [(nu, nw)], and the
    points of its four edges at 2 nw - 1 (u = 0, 1) and 2 nu - 1 (w = 0, 1) parameters, as
    :meth:`BezierPatch.grid` and ``evaluate`` give them; Bezier patches all in one batched
    evaluation (:mod:`cam.design.patch_batch`, the same arithmetic per point)."""
    patches = list(design.patches)
    params = []
    lin = {}

    def ls(m):   # np.linspace(0, 1, m), shared between patches (read only)
        if m not in lin:
            lin[m] = np.linspace(0, 1, m)
        return lin[m]

    for (nu, nw) in counts:
        U, W = _param_grid(nu, nw)
        ew, eu = ls(2 * nw - 1), ls(2 * nu - 1)
        params.append((U, W, [(np.full(ew.size, 0.0), ew), (np.full(ew.size, 1.0), ew),
                              (eu, np.full(eu.size, 0.0)), (eu, np.full(eu.size, 1.0))]))
    if not _bezier(design):
        grids = [(U, W, p.evaluate(U, W, 0).S) for p, (U, W, _) in zip(patches, params)]
        edges = [p.evaluate(a, b, 0).S for p, (_, _, e) in zip(patches, params) for a, b in e]
        return grids, edges
    from cam.design.patch_batch import patch_batch

    pk, uu, ww, sizes = [], [], [], []
    for k, (U, W, e) in enumerate(params):
        for a, b in [(U.ravel(), W.ravel())] + e:
            pk.append(np.full(a.size, k, np.int64))
            uu.append(a)
            ww.append(b)
            sizes.append(a.size)
    S = patch_batch(design, 0).evaluate(np.concatenate(pk), np.concatenate(uu),
                                        np.concatenate(ww)).S
    parts = np.split(S, np.cumsum(sizes)[:-1])
    grids, edges = [], []
    for k, (U, W, _) in enumerate(params):
        grids.append((U, W, parts[5 * k].reshape(U.shape + (3,))))
        edges.extend(parts[5 * k + 1:5 * k + 5])
    return grids, edges


class HeightField:
    """z(x, y) of a design that is a height field over its xy footprint (see module doc)."""

    block = _BLOCK  # points per solve (per-patch work is vectorised within a block)
    newton_chunk = 1 << 14  # points per batched Newton solve (temporaries stay in cache)
    #: Newton solves of ``cam.design.patch_batch.KERNEL_MIN_POINTS`` points or more run in
    #: :mod:`kernels.patch` (the same iteration per point, in parallel); False: NumPy always
    use_kernel = True
    #: seed tessellation: grid steps per patch (:func:`_tess_count`)
    tess = dict(lo=8, hi=96, target_mm=1.0)
    #: added to the chord-sag margin (mm) within which a point off the tessellation is seeded
    margin_pad = 1e-6

    def __init__(self, design, tol: float = 1e-12, max_iter: int = 40):
        from cam.open3d_stub import load as _load_open3d
        o3d = _load_open3d()

        from cam.design.patch_batch import patch_batch

        self.design = design
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        # the 9 x 9 grids of every patch (S, Su, Sw) in one batched evaluation: the
        # orientation vote and the seed tessellation's counts both read them
        grids = getattr(self, "_nine", None)
        if grids is None:
            grids = self._nine = _nine_grids(design, 1)
        self.orientation = _orientations(design, grids)
        self._batch = patch_batch(design, 1)
        self._o3d = o3d
        self._build_seed_mesh()
        Vf = self._verts3d.copy()
        Vf[:, 2] = 0.0
        # triangles that collapse in xy (vertical walls) are kept: harmless for the scene
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(Vf.astype(np.float32)),
                                  o3d.core.Tensor(self._tris.astype(np.uint32)))
        self._hf_report = None

    def _quad_filter(self, k, U, W):
        """Which grid quads (nu-1, nw-1) of patch ``k``'s seed grid to keep (None: all)."""
        return None

    def _build_seed_mesh(self):
        """The seed tessellation: per patch a parameter grid (``tess``), its quads kept by
        :meth:`_quad_filter`, as ``_verts3d`` (V, 3), ``_tris`` (T, 3), ``_params`` (V, 3:
        patch, u, w), ``_patch_bbox`` (xy box of each patch's grid) and ``margin`` (mm, how
        far a patch's true boundary can lie outside its chords in xy, with ``margin_pad``)."""
        verts, tris, params = [], [], []
        off = 0
        self._patch_bbox = []
        patches = list(self.design.patches)
        counts = getattr(self, "_tess_counts", None)
        if counts is None:
            counts = _tess_counts(self.design, getattr(self, "_nine", None), **self.tess)
        grids, edge_pts = _seed_grids(self.design, counts)
        for k, p in enumerate(patches):
            nu, nw = counts[k]
            U, W, S = grids[k]
            keep = self._quad_filter(k, U, W)
            idx = np.arange(nu * nw).reshape(nu, nw) + off
            a, b, c, e = idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]
            if keep is None:
                a, b, c, e = a.ravel(), b.ravel(), c.ravel(), e.ravel()
            else:
                a, b, c, e = a[keep], b[keep], c[keep], e[keep]
            tris.append(np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, e], 1)]))
            verts.append(S.reshape(-1, 3))
            params.append(np.stack([np.full(U.size, k, float), U.ravel(), W.ravel()], 1))
            off += nu * nw
            self._patch_bbox.append((S[..., :2].reshape(-1, 2).min(0), S[..., :2].reshape(-1, 2).max(0)))
        # how far the true boundary can lie outside the chords, in xy: the sag of each chord
        # of the patch edges (points 2i, 2i+2) at its midpoint 2i+1
        margin = 0.0
        for t_edge in edge_pts:
            mid = 0.5 * (t_edge[:-2:2, :2] + t_edge[2::2, :2])
            margin = max(margin, float(np.max(np.linalg.norm(t_edge[1:-1:2, :2] - mid, axis=-1))))
        V = np.concatenate(verts)
        T = np.concatenate(tris).astype(np.int64)
        P = np.concatenate(params)
        hit = np.zeros(len(V), bool)
        hit[T.ravel()] = True
        used = np.flatnonzero(hit)   # np.unique(T), without the sort
        if used.size < len(V):  # drop the vertices of filtered-out quads
            remap = np.full(len(V), -1, np.int64)
            remap[used] = np.arange(used.size)
            V, T, P = V[used], remap[T], P[used]
        self._verts3d = V
        self._tris = T
        self._params = P
        self._tri_patch = P[T[:, 0], 0].astype(np.int64)
        self._tri_uv = np.ascontiguousarray(P[T][:, :, 1:])          # (T, 3 vertices, u w)
        self._bbox = np.array([[lo[0], hi[0], lo[1], hi[1]] for lo, hi in self._patch_bbox]).reshape(-1, 4)
        self.margin = 1.5 * margin + self.margin_pad

    # ------------------------------------------------------------------ seeds
    def _tri_seed(self, prim, uv):
        """(patch, u, w) at barycentric ``uv`` (N, 2) of seed triangles ``prim`` (N,)."""
        b1 = np.ascontiguousarray(uv[:, 0])
        b2 = np.ascontiguousarray(uv[:, 1])
        b0 = 1.0 - b1 - b2
        # the corners' (u, w) as rows u0 w0 u1 w1 u2 w2 (one gather, then contiguous rows)
        t = np.take(self._tri_uv.reshape(-1, 6), prim, axis=0).T.copy()   # (6, N)
        su = b0 * t[0] + b1 * t[2] + b2 * t[4]
        sw = b0 * t[1] + b1 * t[3] + b2 * t[5]
        # seeds strictly inside: on a vertical wall edge the xy Jacobian is singular
        np.clip(su, 1e-3, 1 - 1e-3, out=su)
        np.clip(sw, 1e-3, 1 - 1e-3, out=sw)
        return self._tri_patch[prim], su, sw

    def _seed(self, x, y):
        """Newton seeds (patch (-1: none), u, w) at points (x, y): the seed triangle under
        the point (:func:`kernels.patch.locate_seeds`, where Taichi runs), else, and for the
        points under none, :meth:`_seed_scene`.  Every point's seed is its own (the same in
        any batch)."""
        if not self._locate_ok():
            return self._seed_scene(x, y)
        from kernels import patch as KP
        pk, u, w = KP.locate_seeds(x, y, *self._seed_bins())
        patch = pk.astype(np.int64)
        miss = np.flatnonzero(pk < 0)
        if miss.size:
            patch[miss], u[miss], w[miss] = self._seed_scene(x[miss], y[miss])
        return patch, u, w

    def _locate_ok(self) -> bool:
        """Whether :func:`kernels.patch.locate_seeds` seeds here: ``use_kernel`` (False: the
        ray-casting seeds, and Taichi is not started) and Taichi available (cached)."""
        if not self.use_kernel:
            return False
        ok = self.__dict__.get("_locate")
        if ok is None:
            try:
                from kernels import patch as KP
                ok = bool(KP.available())
            except Exception:  # noqa: BLE001 - the ray-casting seeds otherwise
                ok = False
            self._locate = ok
        return ok

    def _seed_scene(self, x, y):
        """Seeds from open3d's ray-casting scene over the flat tessellation: the triangle a
        vertical ray hits, else the nearest one within ``margin`` (patch -1 beyond)."""
        o3d = self._o3d
        N = x.size
        rays = np.zeros((N, 6), np.float32)
        rays[:, 0], rays[:, 1], rays[:, 2], rays[:, 5] = x, y, 1.0, -1.0
        r = self._scene.cast_rays(o3d.core.Tensor(rays))
        hit = np.isfinite(r["t_hit"].numpy())
        prim = r["primitive_ids"].numpy().astype(np.int64)
        uv = r["primitive_uvs"].numpy().astype(np.float64)
        miss = np.nonzero(~hit)[0]
        ok = hit.copy()
        if miss.size:
            q = np.zeros((miss.size, 3), np.float32)
            q[:, 0], q[:, 1] = x[miss], y[miss]
            c = self._scene.compute_closest_points(o3d.core.Tensor(q))
            pts = c["points"].numpy().astype(np.float64)
            dist = np.hypot(pts[:, 0] - x[miss], pts[:, 1] - y[miss])
            near = dist <= self.margin
            prim[miss] = c["primitive_ids"].numpy().astype(np.int64)
            uv[miss] = c["primitive_uvs"].numpy()
            ok[miss] = near
        prim = np.where(ok, prim, 0)
        patch, u, w = self._tri_seed(prim, uv)
        return np.where(ok, patch, -1), u, w

    # ----------------------------------------------------------------- Newton
    def _newton(self, k, x, y, u, w):
        """Newton on patch k for all points; returns (u, w, S, normal, converged)."""
        return self._newton_many(np.full(x.size, int(k), np.int64), x, y, u, w)

    def _newton_many(self, pk, x, y, u, w, normal_out=None):
        """Newton for each point on its own patch ``pk`` (best sorted by patch): in
        :mod:`kernels.patch` where :meth:`PatchBatch.kernel_ok`, else all patches batched
        (:class:`cam.design.patch_batch.PatchBatch`), in chunks of ``newton_chunk`` points;
        returns (u, w, S, normal, converged); the normal (NaN where the iteration stopped
        early) is written into ``normal_out`` (n, 3) when given."""
        n = x.size
        Nrm = np.empty((n, 3)) if normal_out is None else normal_out
        if self.use_kernel and self._batch.kernel_ok(n):
            ua, wa, S, SU, SW, flag = self._batch.newton_xy(pk, x, y, u, w, self.tol,
                                                            self.max_iter)
            conv = (flag & 1) != 0
            # (Su, Sw are NaN where the iteration did not end: so is the normal there)
            _normals(Nrm, slice(None), SU, SW, self.orientation[pk])
        else:
            S = np.empty((n, 3))
            Nrm[...] = np.nan
            conv = np.zeros(n, bool)
            ua, wa = np.array(u, float), np.array(w, float)
            for s in range(0, n, self.newton_chunk):
                sl = slice(s, min(n, s + self.newton_chunk))
                self._newton_chunk(pk[sl], x[sl], y[sl], ua[sl], wa[sl], S[sl], Nrm[sl], conv[sl])
        with np.errstate(invalid="ignore", divide="ignore"):
            Nrm /= np.linalg.norm(Nrm, axis=1, keepdims=True)
        return ua, wa, S, Nrm, conv

    def _newton_chunk(self, pk, x, y, ua, wa, S, Nrm, conv):
        """One chunk of :meth:`_newton_many`, in place on (ua, wa, S, Nrm, conv).

        The points still iterating are kept in compact arrays (removed when they finish), and
        each point's results are written out once, when it leaves: the same arithmetic per
        point as iterating on the whole chunk. (u, w) and the step (du, dw) are held as the
        rows of (2, n) arrays, so that the operations on both run as one."""
        n = x.size
        idx = np.arange(n)
        tol2 = self.tol ** 2
        orient = self.orientation[pk]
        # Su, Sw where each point's iteration ends (the normal is formed from them at the end)
        SU = np.empty((n, 3))
        SW = np.empty((n, 3))
        ended = np.zeros(n, bool)
        pk, x, y = pk.copy(), x.copy(), y.copy()
        UW = np.empty((2, n))
        UW[0], UW[1] = ua, wa
        stall = np.zeros(n, np.int32)
        # a point held at the domain's bound whose residual does not fall is outside the patch
        # (Newton pushes it across the edge; the clamp only creeps toward it): it stops after
        # 3 such steps instead of running to max_iter
        clipped = np.zeros(n, bool)
        r2_old = np.full(n, np.inf)
        stuck = np.zeros(n, np.int32)
        with np.errstate(divide="ignore", invalid="ignore"):
            for it in range(self.max_iter + 1):
                d = self._batch.evaluate(pk, UW[0], UW[1])
                rx = d.S[:, 0] - x
                ry = d.S[:, 1] - y
                r2 = rx * rx + ry * ry
                done = r2 <= tol2
                stuck = np.where(clipped & (r2 >= 0.5 * r2_old), stuck + 1, 0)
                r2_old = r2
                last = it == self.max_iter
                fin = np.ones_like(done) if last else done
                if fin.any():  # normals only where the iteration ends
                    f_ = idx[fin]
                    SU[f_], SW[f_] = d.Su[fin], d.Sw[fin]
                    ended[f_] = True
                    conv[idx[done]] = True
                if last:
                    S[idx] = d.S
                    ua[idx], wa[idx] = UW[0], UW[1]
                    break
                a, b = d.Su[:, 0], d.Sw[:, 0]
                c, e = d.Su[:, 1], d.Sw[:, 1]
                det = a * e - b * c
                D = np.empty((2, idx.size))          # (du, dw)
                np.multiply(e, rx, out=D[0])
                D[0] -= b * ry
                np.multiply(a, ry, out=D[1])
                D[1] -= c * rx
                D /= det
                bad = ~np.isfinite(D)
                bad = bad[0] | bad[1]
                if bad.any():  # singular Jacobian: gradient step on |r|^2 instead
                    gu = a * rx + c * ry
                    gw = b * rx + e * ry
                    gg = gu * gu + gw * gw
                    s = np.where(gg > 0, r2 / gg, 0.0)
                    D[0] = np.where(bad, s * gu, D[0])
                    D[1] = np.where(bad, s * gw, D[1])
                # limit the step to the parameter domain size
                A = np.abs(D)
                m = np.maximum(A[0], A[1])
                f = np.where(m > 0.5, 0.5 / np.where(m > 0, m, 1), 1.0)
                D *= f
                T = UW - D
                NW = _to_domain(UW, T)
                ne = NW != T
                clipped = ne[0] | ne[1]
                A = np.abs(NW - UW)
                moved = (A[0] + A[1]) > 1e-15
                stall = np.where(moved, 0, stall + 1)
                UW = NW
                # stalled or stuck outside: no normal (not converged, unused)
                keep = ~done & (stall < 3) & (stuck < 3)
                if keep.all():
                    continue
                out = ~keep          # leaving now: the last evaluation and the updated (u, w)
                io = idx[out]
                S[io] = d.S[out]
                ua[io], wa[io] = UW[0, out], UW[1, out]
                idx = idx[keep]
                if idx.size == 0:
                    break
                pk, x, y, UW = pk[keep], x[keep], y[keep], UW[:, keep]
                stall, clipped = stall[keep], clipped[keep]
                r2_old, stuck = r2_old[keep], stuck[keep]
        f_ = np.flatnonzero(ended)
        if f_.size:
            _normals(Nrm, f_, SU[f_], SW[f_], orient[f_])

    @staticmethod
    def _by_patch(patch):
        """Indices of the points with patch >= 0, sorted by patch."""
        valid = np.nonzero(patch >= 0)[0]
        return valid[np.argsort(patch[valid])]

    def _first_pass(self, x, y):
        """Seed every point, Newton on its seed patch: (patch, z, normal, inside, u, w,
        patch used, the seeded points sorted by patch, converged among them)."""
        n = x.size
        patch, u, w = self._seed(x, y)
        z = np.full(n, np.nan)
        normal = np.full((n, 3), np.nan)
        inside = np.zeros(n, bool)
        uo = np.full(n, np.nan)
        wo = np.full(n, np.nan)
        po = np.full(n, -1, np.int64)
        sel = self._by_patch(patch)
        ua, wa, S, Nr, conv = self._newton_many(patch[sel], x[sel], y[sel], u[sel], w[sel])
        good = sel[conv]
        z[good], normal[good], inside[good] = S[conv, 2], Nr[conv], True
        uo[good], wo[good], po[good] = ua[conv], wa[conv], patch[good]
        return patch, z, normal, inside, uo, wo, po, sel, conv

    def _solve(self, x, y):
        patch, z, normal, inside, uo, wo, po, sel, conv = self._first_pass(x, y)
        retry = sel[~conv]
        if retry.size and len(self.design.patches) > 1:
            self._retry_other_patches(np.sort(retry), patch, x, y, z, normal, inside, uo, wo, po)
        # the +Z orientation per point (the patch orientation may disagree where n_z ~ 0)
        flip = normal[:, 2] < 0
        normal[flip] *= -1
        return z, normal, inside, po, uo, wo

    def _patch_tree(self, k):
        """KD-tree over patch ``k``'s seed-grid vertices in xy (None where it has none), and their
        (u, w) (cached)."""
        from cam.design.nearest import NearestPoints

        trees = self.__dict__.setdefault("_trees", {})
        if k not in trees:
            m = self._params[:, 0] == k
            trees[k] = (NearestPoints(self._verts3d[m, :2]) if m.any() else None,
                        self._params[m, 1:])
        return trees[k]

    #: cells a side of the grid over the patches' xy boxes that :meth:`_retry_other_patches`
    #: finds each point's candidate patches in
    box_cells = 64

    def _box_grid(self):
        """The patches' xy boxes widened by the margin (lo_x, hi_x, lo_y, hi_y, each (P,)),
        and a grid of ``box_cells`` a side over them: the patches whose widened box meets
        each cell, ascending (CSR: ``start`` (cells + 1,), ``pat``) (cached). A point in a
        widened box lies in one of the box's cells (the cell index is monotone in x, y)."""
        g = self.__dict__.get("_boxgrid")
        if g is not None:
            return g
        b, mg, n = self._bbox, self.margin, self.box_cells
        lo_x, hi_x, lo_y, hi_y = b[:, 0] - mg, b[:, 1] + mg, b[:, 2] - mg, b[:, 3] + mg
        x0, y0 = float(lo_x.min()), float(lo_y.min())
        hx = max((float(hi_x.max()) - x0) / n, 1e-9)
        hy = max((float(hi_y.max()) - y0) / n, 1e-9)
        i0, i1 = self._cell(lo_x, x0, hx, n), self._cell(hi_x, x0, hx, n)
        j0, j1 = self._cell(lo_y, y0, hy, n), self._cell(hi_y, y0, hy, n)
        cells, pats = [], []
        for k in range(b.shape[0]):
            ii, jj = np.meshgrid(np.arange(i0[k], i1[k] + 1), np.arange(j0[k], j1[k] + 1),
                                 indexing="ij")
            cells.append((ii * n + jj).ravel())
            pats.append(np.full(ii.size, k, np.int64))
        cell, pat = np.concatenate(cells), np.concatenate(pats)
        o = np.lexsort((pat, cell))
        start = np.searchsorted(cell[o], np.arange(n * n + 1))
        g = self._boxgrid = (lo_x, hi_x, lo_y, hi_y, x0, y0, hx, hy, n, start, pat[o])
        return g

    @staticmethod
    def _cell(v, v0, h, n):
        with np.errstate(invalid="ignore"):
            c = np.floor((v - v0) / h)
        return np.clip(np.nan_to_num(c), 0, n - 1).astype(np.int64)

    def _newton_own(self, pk, x, y, u, w):
        """Newton for each point on its own patch ``pk`` (sorted by patch), as
        :meth:`_newton` gives it patch by patch: (u, w, S, normal, converged)."""
        return self._newton_many(pk, x, y, u, w)

    def _retry_other_patches(self, idx, seedpatch, x, y, z, normal, inside, uo, wo, po):
        """Points ``idx`` not solved on their seed patch: Newton on every other patch whose
        xy box (plus the margin) holds them, from the patch's nearest seed-grid vertex, in
        patch order; the first that converges (on its trimmed face) is the point's. Every
        candidate pair is solved in one batched Newton (each pair's arithmetic is that of a
        solve on its patch alone); the candidates come from the grid of :meth:`_box_grid`."""
        lo_x, hi_x, lo_y, hi_y, x0, y0, hx, hy, n, start, pat = self._box_grid()
        xp, yp = x[idx], y[idx]
        c = self._cell(xp, x0, hx, n) * n + self._cell(yp, y0, hy, n)
        a0 = start[c]
        cnt = start[c + 1] - a0
        pt = np.repeat(np.arange(idx.size), cnt)           # pairs (point, patch), by point
        first = np.cumsum(cnt) - cnt
        k = pat[np.repeat(a0 - first, cnt) + np.arange(pt.size)]
        xq, yq = xp[pt], yp[pt]
        ok = ((xq >= lo_x[k]) & (xq <= hi_x[k]) & (yq >= lo_y[k]) & (yq <= hi_y[k])
              & (k != seedpatch[idx][pt]) & ~inside[idx][pt])
        pt, k = pt[ok], k[ok]
        if pt.size == 0:
            return
        g0 = np.flatnonzero(np.concatenate([[True], pt[1:] != pt[:-1]]))
        rank = np.arange(pt.size) - np.repeat(g0, np.diff(np.append(g0, pt.size)))
        # every candidate pair solved in one batched Newton (each pair's arithmetic is its
        # own), then each point takes its first converged candidate in rank order: what
        # trying the ranks in rounds, each on the points still unsolved, would give
        o = np.argsort(k, kind="stable")
        todo, ks, rk = idx[pt[o]], k[o], rank[o]
        cut = np.concatenate([[0], np.flatnonzero(ks[1:] != ks[:-1]) + 1, [ks.size]])
        keep = np.ones(ks.size, bool)
        su = np.empty(ks.size)
        sw = np.empty(ks.size)
        for a, e in zip(cut[:-1], cut[1:]):
            tree, par = self._patch_tree(int(ks[a]))
            if len(par) == 0:  # every seed quad of the patch filtered out
                keep[a:e] = False
                continue
            t = todo[a:e]
            _, j = tree.query(np.stack([x[t], y[t]], 1))
            su[a:e] = np.clip(par[j, 0], 1e-3, 1 - 1e-3)
            sw[a:e] = np.clip(par[j, 1], 1e-3, 1 - 1e-3)
        if not keep.all():
            todo, ks, rk, su, sw = todo[keep], ks[keep], rk[keep], su[keep], sw[keep]
            if todo.size == 0:
                return
        ua, wa, S, Nr, conv = self._newton_own(ks, x[todo], y[todo], su, sw)
        c = np.flatnonzero(conv)
        if c.size == 0:
            return
        # the converged pairs by point, lowest rank first: the first of each point wins
        c = c[np.lexsort((rk[c], todo[c]))]
        c = c[np.concatenate([[True], todo[c][1:] != todo[c][:-1]])]
        good = todo[c]
        z[good], normal[good], inside[good] = S[c, 2], Nr[c], True
        uo[good], wo[good], po[good] = ua[c], wa[c], ks[c]

    # ------------------------------------------------------------ kernel seeds
    #: queries of this many points or more seed in :func:`kernels.patch.locate_seeds` and
    #: solve in one batched Newton before the per-block path (:meth:`_query_kernel`)
    kernel_seed_min = 4096
    #: the seed kernel's chunk of points (its temporaries stay small)
    kernel_seed_chunk = 1 << 20
    #: triangles per bin cell aimed at by :meth:`_seed_bins`
    bin_tris = 2.0

    def _seed_bins(self):
        """The seed tessellation's triangles binned on a square grid in xy for
        :func:`kernels.patch.locate_seeds` (cached): (grid (x0, y0, 1 / h), dims (nx, ny),
        start, tri, txy, tuv, tpatch).  Triangles of zero area in xy (vertical walls) are
        left out (no point lies strictly in them)."""
        b = self.__dict__.get("_bins")
        if b is not None:
            return b
        V = self._verts3d[:, :2]
        T = self._tris
        txy = np.ascontiguousarray(V[T].reshape(-1, 6))
        x1, y1, x2, y2, x3, y3 = txy.T
        det = (y2 - y3) * (x1 - x3) + (x3 - x2) * (y1 - y3)
        keep = np.flatnonzero(det != 0.0)
        lo_x = np.minimum(np.minimum(x1, x2), x3)[keep]
        hi_x = np.maximum(np.maximum(x1, x2), x3)[keep]
        lo_y = np.minimum(np.minimum(y1, y2), y3)[keep]
        hi_y = np.maximum(np.maximum(y1, y2), y3)[keep]
        x0, y0 = float(lo_x.min(initial=0.0)), float(lo_y.min(initial=0.0))
        wx = max(float(hi_x.max(initial=1.0)) - x0, 1e-9)
        wy = max(float(hi_y.max(initial=1.0)) - y0, 1e-9)
        # cells of about bin_tris triangles' area (at most 4096 a side)
        h = max(np.sqrt(wx * wy * self.bin_tris / max(keep.size, 1)),
                max(wx, wy) / 4096.0, 1e-9)
        nx, ny = int(wx / h) + 1, int(wy / h) + 1
        i0 = np.floor((lo_x - x0) / h).astype(np.int64)
        i1 = np.minimum(np.floor((hi_x - x0) / h).astype(np.int64), nx - 1)
        j0 = np.floor((lo_y - y0) / h).astype(np.int64)
        j1 = np.minimum(np.floor((hi_y - y0) / h).astype(np.int64), ny - 1)
        ci, cj = i1 - i0 + 1, j1 - j0 + 1
        cnt = ci * cj
        t = np.repeat(np.arange(keep.size), cnt)
        r = np.arange(t.size) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        dj, di = np.divmod(r, ci[t])
        cell = (j0[t] + dj) * nx + (i0[t] + di)
        o = np.lexsort((t, cell))                       # by cell, triangles ascending
        start = np.searchsorted(cell[o], np.arange(nx * ny + 1)).astype(np.int32)
        tri = keep[t[o]].astype(np.int32)
        tuv = np.ascontiguousarray(self._tri_uv.reshape(-1, 6))
        b = self._bins = (np.array([x0, y0, 1.0 / h]), np.array([nx, ny], np.int32), start,
                          tri, txy, tuv, self._tri_patch.astype(np.int32))
        return b

    def _kernel_seeds_ok(self, n: int) -> bool:
        """Whether a query of ``n`` points takes :meth:`_query_kernel`: ``kernel_seed_min``
        points or more, the seed kernel (:meth:`_locate_ok`: ``use_kernel`` and Taichi) and the
        Newton kernel available (:meth:`PatchBatch.kernel_ok`), the seeds :meth:`_seed`'s."""
        return (type(self)._seed is HeightField._seed and n >= self.kernel_seed_min
                and self._locate_ok() and self._batch.kernel_ok(n))

    def _query_kernel(self, xf, yf, z, nr, ins, po, uo, wo):
        """The points whose seed (:func:`kernels.patch.locate_seeds`: the triangle under the
        point, as :meth:`_seed` gives it) converges on its patch, solved in one batched
        Newton and written in place (every field of every point; the others' are written
        again by the caller); returns the indices of the others (no triangle under them, or
        Newton failed on the seed's patch), which the per-block path solves (the same seed,
        then the nearest triangle within the margin, the other patches)."""
        from kernels import patch as KP
        bins = self._seed_bins()
        n = xf.size
        rest = []
        for s in range(0, n, self.kernel_seed_chunk):
            e = min(n, s + self.kernel_seed_chunk)
            pk, u, w = KP.locate_seeds(xf[s:e], yf[s:e], *bins)
            found = pk >= 0
            # every point of the chunk in one solve, written in place (no gathers or
            # scatters); a point without a seed triangle runs on patch 0 and is not taken
            pk = np.where(found, pk, 0)
            ua, wa, S, Nr, conv = self._newton_many(pk, xf[s:e], yf[s:e], u, w,
                                                    normal_out=nr[s:e])
            conv &= found
            Nr[Nr[:, 2] < 0] *= -1               # turned to +Z, as _solve turns it
            z[s:e], ins[s:e] = S[:, 2], conv
            uo[s:e], wo[s:e], po[s:e] = ua, wa, pk
            # the others: solved (every field written) by the per-block path
            rest.append(s + np.flatnonzero(~conv))
        return np.concatenate(rest) if rest else np.zeros(0, np.int64)

    # ------------------------------------------------------------------ public
    def query(self, x, y) -> HeightQuery:
        """Design height and +Z normal at points (x, y) (arrays of equal shape)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        x, y = np.broadcast_arrays(x, y)
        shape = x.shape
        xf, yf = x.reshape(-1), y.reshape(-1)
        n = xf.size
        z = np.empty(n)
        nr = np.empty((n, 3))
        ins = np.empty(n, bool)
        po = np.empty(n, np.int64)
        uo = np.empty(n)
        wo = np.empty(n)
        if self._kernel_seeds_ok(n):
            idx = self._query_kernel(xf, yf, z, nr, ins, po, uo, wo)
        else:
            idx = None
        m = n if idx is None else idx.size
        if m:
            xs, ys = (xf, yf) if idx is None else (xf[idx], yf[idx])
            order = _spatial_order(xs, ys)
            if idx is not None:
                order = idx[order]
            for s in range(0, m, self.block):
                i = order[s:s + self.block]
                z[i], nr[i], ins[i], po[i], uo[i], wo[i] = self._solve(xf[i], yf[i])
        return HeightQuery(z.reshape(shape), nr.reshape(shape + (3,)), ins.reshape(shape),
                           po.reshape(shape), uo.reshape(shape), wo.reshape(shape))

    def inside(self, x, y) -> np.ndarray:
        """Whether points (x, y) lie on the footprint: ``query(x, y).inside``, answered from
        the footprint's raster (:mod:`cam.design.footprint`, built on the first call) where
        the point's cell is known to lie wholly inside or outside, by the query elsewhere."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        x, y = np.broadcast_arrays(x, y)
        shape = x.shape
        xf, yf = x.reshape(-1), y.reshape(-1)
        r = self.__dict__.get("_footprint")
        if r is None:
            from cam.design.footprint import FootprintRaster
            # (Bezier patches only: the raster's bounds read their control nets)
            r = self._footprint = FootprintRaster(self) if _bezier(self.design) else False
        if r is False:
            return self.query(x, y).inside
        st = r.lookup(xf, yf)
        out = st == 1
        rest = np.flatnonzero(st < 0)
        if rest.size:
            out[rest] = self.query(xf[rest], yf[rest]).inside
        return out.reshape(shape)

    def __call__(self, x, y):
        return self.query(x, y).z

    def curvature_across(self, x, y, direction_xy) -> np.ndarray:
        """Normal curvature (1/mm, + convex seen from +Z) in the vertical plane through each
        point containing the horizontal direction ``direction_xy`` (..., 2); NaN outside."""
        q = self.query(x, y)
        dxy = np.broadcast_to(np.asarray(direction_xy, dtype=np.float64), q.z.shape + (2,))
        out = np.full(q.z.shape, np.nan)
        for k in np.unique(q.patch[q.inside]):
            m = q.inside & (q.patch == k)
            d = self.design.patches[int(k)].evaluate(q.u[m], q.w[m], order=2)
            nrm = q.normal[m]
            dd = dxy[m]
            with np.errstate(divide="ignore", invalid="ignore"):
                tz = -(nrm[:, 0] * dd[:, 0] + nrm[:, 1] * dd[:, 1]) / nrm[:, 2]
            t = np.stack([dd[:, 0], dd[:, 1], tz], 1)
            out[m] = normal_curvature(d, t, orientation=self.orientation[int(k)])
        return out

    # ----------------------------------------------------------- height-field check
    @property
    def is_height_field(self) -> bool:
        return self.height_field_report()["height_field"]

    def height_field_report(self, n: int = 65, samples: int = 200_000) -> dict:
        """Where the design is not a height field over xy.

        Folds: the xy Jacobian det(x_u, x_w; y_u, y_w) changes sign inside a patch (the
        surface turns over; zero only on vertical walls or at degenerate points is fine).
        Overlaps: a vertical line meets the surface more than once, found by counting the
        crossings of jittered vertical rays with the 3-D tessellation and confirming each
        candidate exactly by Newton on every patch (two solutions with distinct z).
        Returns {height_field, folds: [...], overlaps: [...], checked_points}.
        """
        if self._hf_report is not None:
            return self._hf_report
        folds = []
        for k, p in enumerate(self.design.patches):
            U, W, d = p.grid(n, n, order=1)
            det = d.Su[..., 0] * d.Sw[..., 1] - d.Sw[..., 0] * d.Su[..., 1]
            scale = np.max(np.abs(det)) + 1e-300
            pos = det > 1e-7 * scale
            neg = det < -1e-7 * scale
            if pos.any() and neg.any():
                minority = neg if pos.sum() >= neg.sum() else pos
                for (i, j) in np.argwhere(minority)[:10]:
                    folds.append(dict(patch=k, u=float(U[i, j]), w=float(W[i, j]),
                                      xyz=d.S[i, j].tolist()))
        o3d = self._o3d
        scene3 = o3d.t.geometry.RaycastingScene()
        scene3.add_triangles(o3d.core.Tensor(self._verts3d.astype(np.float32)),
                             o3d.core.Tensor(self._tris.astype(np.uint32)))
        b = self.design.bounds
        rng = np.random.default_rng(12345)
        xs = rng.uniform(b[0, 0], b[1, 0], samples)
        ys = rng.uniform(b[0, 1], b[1, 1], samples)
        rays = np.zeros((samples, 6), np.float32)
        rays[:, 0], rays[:, 1], rays[:, 2], rays[:, 5] = xs, ys, b[1, 2] + 1.0, -1.0
        cnt = scene3.count_intersections(o3d.core.Tensor(rays)).numpy()
        cand = np.nonzero(cnt > 1)[0][:2000]
        overlaps = []
        if cand.size:
            sols = [[] for _ in cand]
            for k in range(len(self.design.patches)):
                m = self._params[:, 0] == k
                if not m.any():
                    continue
                from cam.design.nearest import NearestPoints
                tree = NearestPoints(self._verts3d[m, :2])
                par = self._params[m, 1:]
                _, j = tree.query(np.stack([xs[cand], ys[cand]], 1), k=4)
                for col in range(j.shape[1]):
                    ua, wa, S, Nr, conv = self._newton(k, xs[cand], ys[cand],
                                                       np.clip(par[j[:, col], 0], 1e-3, 1 - 1e-3),
                                                       np.clip(par[j[:, col], 1], 1e-3, 1 - 1e-3))
                    interior = conv & (ua > 1e-7) & (ua < 1 - 1e-7) & (wa > 1e-7) & (wa < 1 - 1e-7)
                    for t in np.nonzero(interior)[0]:
                        sols[t].append((k, float(S[t, 2])))
            for t, s in enumerate(sols):
                zs = sorted({round(v, 6) for _, v in s})
                if len(zs) >= 2:
                    overlaps.append(dict(x=float(xs[cand[t]]), y=float(ys[cand[t]]), z=zs,
                                         patches=sorted({k for k, _ in s})))
                    if len(overlaps) >= 20:
                        break
        self._hf_report = dict(height_field=not folds and not overlaps, folds=folds,
                               overlaps=overlaps, checked_points=int(samples))
        return self._hf_report


def make_height_field(design):
    """The height field of any design: the design's own (trimmed B-rep, mesh) when it has one,
    else :class:`HeightField`."""
    own = getattr(design, "height_field", None)
    return own() if callable(own) else HeightField(design)
