"""Evaluate many Bezier patches at once, each point on its own patch.

:meth:`cam.design.bezier.Design.evaluate` finds each patch's points with one full pass over
all points per patch, which dominates with hundreds of patches. Here the points are sorted by
patch once (a no-op when they come sorted, as in the height field's Newton solves) and, per
degree and kind and in blocks, the Bernstein products of all the block's points are formed
once; each run of points on one patch then takes its patch's evaluation matrix
(:meth:`BezierPatch._matrix`) in one product, the same arithmetic as
:meth:`BezierPatch.evaluate`. When the patches hold only a few points each, the points of
short runs have their own patch's matrix gathered and applied in one product instead.

The exact per-point solves on the patches -- Newton for the height z(x, y)
(:meth:`PatchBatch.newton_xy`) and for the closest point (:meth:`PatchBatch.closest`) -- run
in parallel in :mod:`kernels.patch` on a flat table of the patches' evaluation matrices
(:meth:`PatchBatch.table`), for batches of at least ``KERNEL_MIN_POINTS`` points where Taichi
is available (:meth:`PatchBatch.kernel_ok`); the NumPy iterations of
:meth:`cam.design.heightfield.HeightField._newton_chunk` and
:func:`sim.analysis.deviation.closest_point_distance` are their reference.
"""
from __future__ import annotations

import numpy as np

from cam.design.bezier import SurfaceDerivs, _apply, _finish, _nout, _products

#: fewer points than this per solve stay in NumPy (no kernel launch)
KERNEL_MIN_POINTS = 64


class PatchBatch:
    """The patches of a design evaluated together (module doc); ``order`` 0, 1 or 2."""

    #: below this many points per patch on average, every point's own patch matrix is
    #: gathered and applied in one product (per degree and kind) instead of a loop over patches
    few = 128
    #: in the gathered evaluation, runs of at least this many points on one patch (per
    #: ``order``) take the patch's matrix in one product (about 15 us a run) instead of the
    #: matrix gathered per point (about 0.5 us a point for order 1, 1 us for order 2, measured
    #: on a 454-patch bicubic design; order 0 gathers cheaply enough never to pay)
    run_min = {0: 1 << 62, 1: 32, 2: 16}
    #: False: the solves stay in NumPy (:meth:`kernel_ok`), for every batch (benchmarks)
    use_kernel = True

    def __init__(self, patches, order: int = 1):
        self.patches = list(patches)
        self.order = int(order)
        self._kinds = None
        self._table = None

    def _kind_stacks(self):
        """Per patch its kind index and index within the kind; per kind (degree, rational,
        stacked evaluation matrices (K, C, nb))."""
        if self._kinds is None:
            groups = {}
            for k, p in enumerate(self.patches):
                groups.setdefault((p.degree, p.rational), []).append(k)
            kind_of = np.empty(len(self.patches), np.int64)
            local = np.empty(len(self.patches), np.int64)
            kinds = []
            for c, ((deg, rat), ks) in enumerate(groups.items()):
                kind_of[ks] = c
                local[ks] = np.arange(len(ks))
                kinds.append((deg, rat, np.stack([self.patches[k]._matrix(self.order) for k in ks])))
            self._kinds = (kind_of, local, kinds)
        return self._kinds

    def _gathered(self, patch, u, w, out, run_min=None):
        """Points sorted by patch, few per patch: each run of at least ``run_min`` points on
        one patch takes its patch's matrix in one product, the other points their own
        gathered matrices in one product; every product on C-contiguous operands, so that
        each point's sums run in the same order as in :meth:`BezierPatch._eval_block`
        (einsum sums in another order on other layouts). A kind that holds all the points
        (the common case) works on slices, without gathering its points first."""
        kind_of, local, kinds = self._kind_stacks()
        if run_min is None:
            run_min = self.run_min[self.order]
        N = patch.size
        lp = local[patch]
        if len(kinds) == 1:
            groups = [(0, None)]
        else:
            kind = kind_of[patch]
            present = np.flatnonzero(np.bincount(kind, minlength=len(kinds)))
            groups = ([(int(present[0]), None)] if present.size == 1 else
                      [(int(c), np.flatnonzero(kind == c)) for c in present])
        for c, sel in groups:
            deg, rat, M = kinds[c]
            n = N if sel is None else sel.size
            for s in range(0, n, 4096):
                t = min(n, s + 4096)
                if sel is None:
                    i = slice(s, t)
                    uu, ww, p = u[s:t], w[s:t], lp[s:t]
                else:
                    i = sel[s:t]
                    uu, ww, p = u[i], w[i], lp[i]
                m = t - s
                E = _products(uu, ww, deg)                                       # (nb, m)
                if run_min <= m:
                    cut = np.flatnonzero(p[1:] != p[:-1]) + 1
                    bounds = np.concatenate([[0], cut, [m]])
                    lens = np.diff(bounds)
                    islong = lens >= run_min
                    long = np.flatnonzero(islong)
                else:
                    long = ()
                if len(long) == 0:
                    H = _apply("pck,kp->cp", M[p], E)
                elif len(bounds) == 2:              # one run: the whole block on its patch
                    H = np.einsum("ck,kp->cp", M[p[0]], E, optimize=False)
                else:
                    H = np.empty((M.shape[1], m))
                    bl = bounds.tolist()
                    for r in long.tolist():
                        a, b = bl[r], bl[r + 1]
                        H[:, a:b] = np.einsum("ck,kp->cp", M[p[a]],
                                              np.ascontiguousarray(E[:, a:b]), optimize=False)
                    if long.size < lens.size:
                        j = np.flatnonzero(np.repeat(~islong, lens))
                        H[:, j] = _apply("pck,kp->cp", M[p[j]],
                                         np.ascontiguousarray(E[:, j]))
                if sel is None:
                    _finish(H, self.order, rat, out[:, s:t])
                else:
                    o = np.empty((out.shape[0], m, 3))
                    _finish(H, self.order, rat, o)
                    out[:, i] = o

    def evaluate(self, patch, u, w) -> SurfaceDerivs:
        """S (and derivatives up to ``order``) at 1-D arrays (patch index >= 0, u, w): each
        (N, 3)."""
        patch = np.asarray(patch, np.int64).ravel()
        u = np.asarray(u, np.float64).ravel()
        w = np.asarray(w, np.float64).ravel()
        nout = _nout(self.order)
        N = u.size
        out = np.empty((nout, N, 3))
        if N:
            srt = bool(np.all(patch[1:] >= patch[:-1]))
            if not srt:
                order = np.argsort(patch, kind="stable")
                patch, u, w = patch[order], u[order], w[order]
            res = out if srt else np.empty_like(out)
            runs = int(np.count_nonzero(patch[1:] != patch[:-1])) + 1
            # few points per patch: each point's own matrix gathered, bar long runs; many:
            # every run of two or more takes its patch's matrix (the powers and the quotient
            # rule formed once per kind and block, not once per patch)
            self._gathered(patch, u, w, res, None if runs * self.few > N else 2)
            if not srt:
                out[:, order] = res
        return SurfaceDerivs(*([out[i] for i in range(nout)] + [None] * (6 - nout)))

    # ------------------------------------------------------------------ kernel
    def table(self):
        """The patches' order-2 evaluation matrices as :func:`kernels.patch.table`'s flat
        table ``(M, head)`` (cached)."""
        if self._table is None:
            from kernels import patch as KP
            ps = self.patches
            self._table = KP.table([p._matrix(2) for p in ps], [p.degree for p in ps],
                                   [p.rational for p in ps])
        return self._table

    def kernel_ok(self, n: int) -> bool:
        """Whether a solve of ``n`` points runs in :mod:`kernels.patch`: ``use_kernel``, at
        least ``KERNEL_MIN_POINTS`` points, Bezier patches of degree <= ``kernels.patch.MAXDEG``,
        Taichi available."""
        if not self.use_kernel or n < KERNEL_MIN_POINTS or not self.patches:
            return False
        ok = self.__dict__.get("_kernel_patches")
        if ok is None:
            try:
                from kernels import patch as KP
                ok = all(hasattr(p, "_matrix") and max(p.degree) <= KP.MAXDEG
                         for p in self.patches) and KP.available()
            except Exception:  # noqa: BLE001 - the NumPy path otherwise
                ok = False
            self._kernel_patches = ok
        return ok

    def newton_xy(self, patch, x, y, u, w, tol, max_iter):
        """Per point Newton on its own patch for (x(u, w), y(u, w)) = (x, y) from (u, w), in
        the kernel (:func:`kernels.patch.newton_xy`, the iteration of
        ``HeightField._newton_chunk``): (u, w, S, Su, Sw, flag) (mm; flag bit 0 converged,
        bit 1 Su, Sw set)."""
        from kernels import patch as KP
        return KP.newton_xy(*self.table(), patch, x, y, u, w, tol, max_iter)

    def closest(self, patch, px, py, pz, u, w, iters, tol):
        """Per point the closest-point iteration of ``closest_point_distance`` on its own
        patch from (u, w), in the kernel (:func:`kernels.patch.closest`): (u, w, S, Su, Sw)
        at the final parameters (mm)."""
        from kernels import patch as KP
        return KP.closest(*self.table(), patch, px, py, pz, u, w, iters, tol)


def patch_batch(design, order: int) -> PatchBatch:
    """The :class:`PatchBatch` of ``design``'s patches for ``order``, cached on the design
    (rebuilt when its patch list changes)."""
    cache = design.__dict__.setdefault("_patch_batches", {})
    key = (order, tuple(id(p) for p in design.patches))
    if key not in cache:
        if len(cache) > 8:
            cache.clear()
        cache[key] = PatchBatch(design.patches, order)
    return cache[key]
