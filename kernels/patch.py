"""Exact point queries on (rational) Bezier patches in parallel (Taichi): per point, Newton on
its own patch for the height z(x, y) (:meth:`cam.design.heightfield.HeightField._newton_chunk`)
and for the closest point (:func:`sim.analysis.deviation.closest_point_distance`).

``table(mats, degrees, rational)`` -> ``(M1, M2, head)``: every patch's order-2 evaluation
matrix (:meth:`cam.design.bezier.BezierPatch._matrix`: the homogeneous point and first and
second partial derivatives, each in the patch's own degree-(n, m) Bernstein basis, binomials
folded in) as two flat float64 tables of columns, patch ``k``'s ``(n+1)(m+1)`` columns from
row ``head[k, 0]`` on: ``M1`` (C, 12) S, Su, Sw and ``M2`` (C, 12) Suu, Suw, Sww, each as 4
homogeneous coordinates x, y, z, h (h zero for polynomial patches); ``head`` (P, 4) int32:
offset, n, m, rational.  Any degree up to ``MAXDEG``; rational or not.

One kernel (``solve``, mode 0: heights, 1: closest points) serves both solves, so that the
patch evaluation is compiled once (a process loads it from Taichi's offline cache in about
half a second); where every patch of the table is bicubic, its build without the any-degree
path does (about 0.3 s; the bicubic path is the same code in both).  It evaluates a patch at
(u, w) as NumPy does (:func:`cam.design.bezier._products`, ``_apply``, ``_finish``): the
unscaled products u^i (1-u)^(n-i) w^j (1-w)^(m-j) (powers by repeated multiplication; bicubic
patches unrolled), one sum over the columns per homogeneous value, then the quotient rule
(for a polynomial patch with h = 0 + 1, exact).  Taichi compiles with fast math (contractions
into FMAs, reassociation), so values may differ from NumPy's by a few ulps.

``newton_xy(M1, M2, head, patch, x, y, u, w, tol, max_iter)`` -> ``(u, w, S, Su, Sw, flag)``: the
iteration of ``HeightField._newton_chunk`` per point, step for step: Newton on
(x(u, w), y(u, w)) = (x, y); converged when the xy residual^2 <= tol^2; a singular Jacobian
(a step that is not finite) takes the gradient step on |r|^2; steps limited to 0.5 in the
parameters; a step that leaves [0, 1] goes 90 % of the way to the bound; a point stops when
it has not moved (|du| + |dw| <= 1e-15) 3 times in a row, or when clamped with a residual
that did not halve 3 times in a row, or after ``max_iter``.  ``S`` is the last evaluation,
``(u, w)`` the parameters after the last step (as there), ``Su``, ``Sw`` where the iteration
ended by convergence or ``max_iter``; ``flag`` bit 0 converged, bit 1 ``Su``/``Sw`` set.
The one departure: NumPy's "step not finite" is tested here as det == 0 or
|numerator| > 1e300 |det| (no infinities inside a fast-math kernel), the same unless a step
lies between 1e300 and 1.8e308.

``closest(M1, M2, head, patch, px, py, pz, u, w, iters, tol)`` -> ``(u, w, S, Su, Sw)``: the
Gauss-Newton (first 4 iterations) then Newton iteration of ``closest_point_distance`` on
|S(u, w) - P|^2 from (u, w) clipped to [0, 1], each step clipped to [0, 1], a step with
|det| <= 1e-30 of zero length, until |du| + |dw| < ``tol`` or ``iters`` iterations; then
S, Su, Sw at the final (u, w).

All arithmetic in float64 (constants as ``ti.f64``).  Parallel over points; no state.
"""

import numpy as np

from kernels import analysis as _KA
from kernels import sweep as _S
from kernels import taichi_runtime as _R

MAXDEG = 15            # highest degree in u or w the kernels take (NumPy above)
BAD_STEP = 1e300       # |numerator| / |det| above this: a step that is not finite
CONV = 1               # flag bits of newton_xy
ENDED = 2

_k: dict = {}


def table(mats, degrees, rational):
    """``(M1, M2, head)`` (module doc): ``mats[k]`` patch k's order-2 evaluation matrix
    (6 D, (n+1)(m+1)) with D = 4 where ``rational[k]`` else 3, ``degrees[k]`` its (n, m)."""
    P = len(mats)
    head = np.zeros((max(P, 1), 4), np.int32)
    cols = []
    off = 0
    for k, (Mk, (n, m), rat) in enumerate(zip(mats, degrees, rational)):
        Mk = np.asarray(Mk, np.float64)
        D = 4 if rat else 3
        K = (n + 1) * (m + 1)
        if Mk.shape != (6 * D, K):
            raise ValueError(f"patch {k}: evaluation matrix {Mk.shape}, expected {(6 * D, K)}")
        if max(n, m) > MAXDEG:
            raise ValueError(f"patch {k}: degree {(n, m)} above {MAXDEG}")
        T = np.zeros((K, 6, 4))
        T[:, :, :D] = Mk.reshape(6, D, K).transpose(2, 0, 1)
        cols.append(T.reshape(K, 24))
        head[k] = (off, n, m, int(bool(rat)))
        off += K
    T = np.concatenate(cols) if cols else np.zeros((1, 24))
    return np.ascontiguousarray(T[:, :12]), np.ascontiguousarray(T[:, 12:]), head


def _build(generic: bool):
    ti = _R._ti
    V12 = ti.types.vector(12, ti.f64)
    V3 = ti.types.vector(3, ti.f64)

    @ti.func
    def unscaled(t, n):
        """t^i (1-t)^(n-i), i = 0..n (the arithmetic of _unscaled: powers by repeated
        multiplication), in a vector of MAXDEG + 1 (the rest zero)."""
        tp = ti.Vector.zero(ti.f64, MAXDEG + 1)
        sp = ti.Vector.zero(ti.f64, MAXDEG + 1)
        s = ti.f64(1.0) - t
        tp[0] = 1.0
        sp[n] = 1.0
        a = ti.f64(1.0)
        b = ti.f64(1.0)
        for i in range(1, n + 1):
            a *= t
            b *= s
            tp[i] = a
            sp[n - i] = b
        for i in range(n + 1):
            tp[i] *= sp[i]
        return tp

    @ti.func
    def cubic(t):
        """unscaled(t, 3) in registers: t^i (1-t)^(3-i) with the same products."""
        s = ti.f64(1.0) - t
        t2 = t * t
        s2 = s * s
        return ti.Vector([s2 * s, t * s2, t2 * s, t2 * t])

    @ti.func
    def derivs(M1: ti.template(), M2: ti.template(), Hd: ti.template(), k, u, w, second):
        """S, Su, Sw (and, where ``second``, Suu, Suw, Sww; else zeros) of patch k at (u, w):
        the sums over the columns of M1 (M2) times the unscaled Bernstein products, then the
        quotient rule of _finish where the patch is rational."""
        off = Hd[k, 0]
        n = Hd[k, 1]
        m = Hd[k, 2]
        A = ti.Vector.zero(ti.f64, 12)
        B = ti.Vector.zero(ti.f64, 12)
        if n == 3 and m == 3:       # bicubic (most CAD faces): unrolled, in registers
            cu = cubic(u)
            cw = cubic(w)
            for i in ti.static(range(4)):
                for j in ti.static(range(4)):
                    e = cu[i] * cw[j]
                    A += M1[off + 4 * i + j] * e
                    if second:
                        B += M2[off + 4 * i + j] * e
        elif ti.static(generic):     # (the bicubic-only build leaves this path out)
            eu = unscaled(u, n)
            ew = unscaled(w, m)
            col = off
            for i in range(n + 1):
                for j in range(m + 1):
                    e = eu[i] * ew[j]
                    A += M1[col] * e
                    if second:
                        B += M2[col] * e
                    col += 1
        S = V3(A[0], A[1], A[2])
        Su = V3(A[4], A[5], A[6])
        Sw = V3(A[8], A[9], A[10])
        Suu = V3(B[0], B[1], B[2])
        Suw = V3(B[4], B[5], B[6])
        Sww = V3(B[8], B[9], B[10])
        # the quotient rule, without a branch: a polynomial patch's h rows are zero, so there
        # h = 0 + 1 and every term below is exact (x * 1, x - 0 * y)
        inv = ti.f64(1.0) / (A[3] + ti.cast(1 - Hd[k, 3], ti.f64))
        S = S * inv
        Su = (Su - A[7] * S) * inv
        Sw = (Sw - A[11] * S) * inv
        if second:
            # Suu = (A_uu - h_uu S - 2 h_u Su) / h, Suw = (A_uw - h_uw S - (h_u Sw + h_w Su))
            # / h, Sww = (A_ww - h_ww S - 2 h_w Sw) / h (the order of _finish)
            Suu = ((Suu - B[3] * S) - (ti.f64(2.0) * A[7]) * Su) * inv
            Suw = ((Suw - B[7] * S) - (A[7] * Sw + A[11] * Su)) * inv
            Sww = ((Sww - B[11] * S) - (ti.f64(2.0) * A[11]) * Sw) * inv
        return S, Su, Sw, Suu, Suw, Sww

    @ti.func
    def to_domain(old, new):
        r = new
        if new < 0.0:
            r = ti.f64(0.1) * old
        elif new > 1.0:
            r = ti.f64(1.0) - ti.f64(0.1) * (ti.f64(1.0) - old)
        return r

    @ti.func
    def dot(a, b):
        return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]

    @ti.func
    def clip01(t):
        return ti.min(ti.max(t, ti.f64(0.0)), ti.f64(1.0))

    @ti.kernel
    def solve(M1: ti.types.ndarray(dtype=V12, ndim=1),
              M2: ti.types.ndarray(dtype=V12, ndim=1),
              Hd: ti.types.ndarray(dtype=ti.i32, ndim=2),
              pk: ti.types.ndarray(dtype=ti.i32, ndim=1),
              P: ti.types.ndarray(dtype=ti.f64, ndim=2),
              ua: ti.types.ndarray(dtype=ti.f64, ndim=1),
              wa: ti.types.ndarray(dtype=ti.f64, ndim=1),
              mode: ti.i32, tol: ti.f64, max_iter: ti.i32,
              oS: ti.types.ndarray(dtype=ti.f64, ndim=2),
              oSu: ti.types.ndarray(dtype=ti.f64, ndim=2),
              oSw: ti.types.ndarray(dtype=ti.f64, ndim=2),
              flag: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        """mode 0: newton_xy (P's x, y; tol: the squared xy tolerance); 1: closest."""
        for p in range(pk.shape[0]):
            k = pk[p]
            Q = V3(P[p, 0], P[p, 1], P[p, 2])
            U = ua[p]
            W = wa[p]
            if mode == 1:
                U = clip01(U)
                W = clip01(W)
            stall = 0
            stuck = 0
            clipped = 0
            r2_old = ti.f64(1e300)
            fl = 0
            final = 0
            Sl = V3(0.0, 0.0, 0.0)
            Sul = V3(0.0, 0.0, 0.0)
            Swl = V3(0.0, 0.0, 0.0)
            for it in range(max_iter + 1):
                if it == max_iter:
                    final = 1
                full = mode == 1 and it >= 4 and final == 0
                S, Su, Sw, Suu, Suw, Sww = derivs(M1, M2, Hd, k, U, W, full)
                Sl = S
                if mode == 1:
                    # closest point: Gauss-Newton first, Newton from the 5th evaluation on;
                    # the final evaluation after the last step, or one shorter than tol
                    if final != 0:
                        Sul = Su
                        Swl = Sw
                        fl = ENDED
                        break
                    r = S - Q
                    gu = dot(r, Su)
                    gw = dot(r, Sw)
                    huu = dot(Su, Su)
                    huw = dot(Su, Sw)
                    hww = dot(Sw, Sw)
                    if full:
                        huu = huu + dot(r, Suu)
                        huw = huw + dot(r, Suw)
                        hww = hww + dot(r, Sww)
                    det = huu * hww - huw * huw
                    du = ti.f64(0.0)
                    dw = ti.f64(0.0)
                    if ti.abs(det) > ti.f64(1e-30):
                        du = -(hww * gu - huw * gw) / det
                        dw = -(-huw * gu + huu * gw) / det
                    nu = clip01(U + du)
                    nw = clip01(W + dw)
                    step = ti.abs(nu - U) + ti.abs(nw - W)
                    U = nu
                    W = nw
                    if step < tol:
                        final = 1
                else:
                    # height: Newton on (x, y)(u, w) = (x, y)
                    rx = S[0] - Q[0]
                    ry = S[1] - Q[1]
                    r2 = rx * rx + ry * ry
                    done = r2 <= tol
                    if clipped != 0 and r2 >= ti.f64(0.5) * r2_old:
                        stuck += 1
                    else:
                        stuck = 0
                    r2_old = r2
                    if done or final != 0:
                        Sul = Su
                        Swl = Sw
                        fl = ENDED
                        if done:
                            fl |= CONV
                    if final != 0:      # the last evaluation: no step
                        break
                    a = Su[0]
                    b = Sw[0]
                    c_ = Su[1]
                    e = Sw[1]
                    det = a * e - b * c_
                    n0 = e * rx - b * ry
                    n1 = a * ry - c_ * rx
                    d0 = ti.f64(0.0)
                    d1 = ti.f64(0.0)
                    big = ti.f64(BAD_STEP) * ti.abs(det)
                    if det != 0.0 and ti.abs(n0) <= big and ti.abs(n1) <= big:
                        d0 = n0 / det
                        d1 = n1 / det
                    else:  # singular Jacobian: gradient step on |r|^2 instead
                        gu = a * rx + c_ * ry
                        gw = b * rx + e * ry
                        gg = gu * gu + gw * gw
                        s = ti.f64(0.0)
                        if gg > 0.0:
                            s = r2 / gg
                        d0 = s * gu
                        d1 = s * gw
                    mm = ti.max(ti.abs(d0), ti.abs(d1))
                    if mm > 0.5:
                        f = ti.f64(0.5) / mm
                        d0 *= f
                        d1 *= f
                    t0 = U - d0
                    t1 = W - d1
                    n0u = to_domain(U, t0)
                    n1w = to_domain(W, t1)
                    clipped = 0
                    if n0u != t0 or n1w != t1:
                        clipped = 1
                    if ti.abs(n0u - U) + ti.abs(n1w - W) > ti.f64(1e-15):
                        stall = 0
                    else:
                        stall += 1
                    U = n0u
                    W = n1w
                    if done or stall >= 3 or stuck >= 3:
                        break
            for c in ti.static(range(3)):
                oS[p, c] = Sl[c]
                oSu[p, c] = Sul[c]
                oSw[p, c] = Swl[c]
            ua[p] = U
            wa[p] = W
            flag[p] = fl

    return solve


def _kernel(generic: bool):
    key = "solve" if generic else "solve_bicubic"
    kern = _k.get(key)
    if kern is None:
        _S.init(_S._state.get("requested") or "cpu")
        kern = _k[key] = _build(generic)
    return kern


def _run(name, M1, M2, head, patch, P, u, w, mode, tol, max_iter):
    # every patch bicubic: the build without the any-degree path (its load from Taichi's
    # offline cache is about 0.2 s shorter); the same arithmetic for bicubic patches
    hd = np.asarray(head)
    generic = bool(np.any((hd[:, 1] != 3) | (hd[:, 2] != 3)))
    kern = _kernel(generic)
    name = name if generic else name + "_bicubic"
    c = np.ascontiguousarray
    patch = c(patch, np.int32).reshape(-1)
    if patch.size and (patch.min() < 0 or patch.max() >= head.shape[0]):
        raise IndexError("patch index out of range")
    n = patch.size
    ua = np.array(u, np.float64, copy=True).reshape(-1)
    wa = np.array(w, np.float64, copy=True).reshape(-1)
    S = np.empty((n, 3))
    Su = np.empty((n, 3))
    Sw = np.empty((n, 3))
    flag = np.zeros(n, np.int32)
    if n:
        _KA._first_call(name, kern, c(M1, np.float64), c(M2, np.float64), c(head, np.int32),
                        patch, P, ua, wa, int(mode), float(tol), int(max_iter), S, Su, Sw, flag)
    return ua, wa, S, Su, Sw, flag


def newton_xy(M1, M2, head, patch, x, y, u, w, tol, max_iter):
    """See the module docstring.  ``patch`` (N,) >= 0; ``x``, ``y``, ``u``, ``w`` (N,) float64;
    ``tol`` mm.  Returns (u, w, S (N, 3), Su (N, 3), Sw (N, 3), flag (N,) int32); Su, Sw
    NaN where flag has no ENDED bit."""
    n = np.size(patch)
    P = np.zeros((n, 3))
    P[:, 0], P[:, 1] = np.ravel(x), np.ravel(y)
    ua, wa, S, Su, Sw, flag = _run("patch_solve", M1, M2, head, patch, P, u, w, 0,
                                   float(tol) ** 2, max_iter)
    no = (flag & ENDED) == 0
    Su[no] = np.nan
    Sw[no] = np.nan
    return ua, wa, S, Su, Sw, flag


def closest(M1, M2, head, patch, px, py, pz, u, w, iters, tol):
    """See the module docstring.  Returns (u, w, S (N, 3), Su (N, 3), Sw (N, 3))."""
    n = np.size(patch)
    P = np.empty((n, 3))
    P[:, 0], P[:, 1], P[:, 2] = np.ravel(px), np.ravel(py), np.ravel(pz)
    ua, wa, S, Su, Sw, _ = _run("patch_solve", M1, M2, head, patch, P, u, w, 1, tol, iters)
    return ua, wa, S, Su, Sw


def _build_locate():
    ti = _R._ti

    @ti.kernel
    def locate(px: ti.types.ndarray(dtype=ti.f64, ndim=1),
               py: ti.types.ndarray(dtype=ti.f64, ndim=1),
               grid: ti.types.ndarray(dtype=ti.f64, ndim=1),
               dims: ti.types.ndarray(dtype=ti.i32, ndim=1),
               start: ti.types.ndarray(dtype=ti.i32, ndim=1),
               tri: ti.types.ndarray(dtype=ti.i32, ndim=1),
               txy: ti.types.ndarray(dtype=ti.f64, ndim=2),
               tuv: ti.types.ndarray(dtype=ti.f64, ndim=2),
               tpatch: ti.types.ndarray(dtype=ti.i32, ndim=1),
               eps: ti.f64,
               opk: ti.types.ndarray(dtype=ti.i32, ndim=1),
               ou: ti.types.ndarray(dtype=ti.f64, ndim=1),
               ow: ti.types.ndarray(dtype=ti.f64, ndim=1)):
        """See :func:`locate_seeds`."""
        for p in range(px.shape[0]):
            x = px[p]
            y = py[p]
            found = -1
            su = ti.f64(0.5)
            sw = ti.f64(0.5)
            fx = (x - grid[0]) * grid[2]
            fy = (y - grid[1]) * grid[2]
            if fx >= 0.0 and fy >= 0.0 and fx < ti.cast(dims[0], ti.f64) \
                    and fy < ti.cast(dims[1], ti.f64):
                c = ti.cast(fy, ti.i32) * dims[0] + ti.cast(fx, ti.i32)
                for s in range(start[c], start[c + 1]):
                    if found < 0:
                        t = tri[s]
                        x1 = txy[t, 0]
                        y1 = txy[t, 1]
                        x2 = txy[t, 2]
                        y2 = txy[t, 3]
                        x3 = txy[t, 4]
                        y3 = txy[t, 5]
                        det = (y2 - y3) * (x1 - x3) + (x3 - x2) * (y1 - y3)
                        if det != 0.0:
                            l1 = ((y2 - y3) * (x - x3) + (x3 - x2) * (y - y3)) / det
                            l2 = ((y3 - y1) * (x - x3) + (x1 - x3) * (y - y3)) / det
                            l3 = ti.f64(1.0) - l1 - l2
                            if l1 >= -eps and l2 >= -eps and l3 >= -eps:
                                found = tpatch[t]
                                su = l1 * tuv[t, 0] + l2 * tuv[t, 2] + l3 * tuv[t, 4]
                                sw = l1 * tuv[t, 1] + l2 * tuv[t, 3] + l3 * tuv[t, 5]
            opk[p] = found
            ou[p] = ti.min(ti.max(su, ti.f64(1e-3)), ti.f64(1.0 - 1e-3))
            ow[p] = ti.min(ti.max(sw, ti.f64(1e-3)), ti.f64(1.0 - 1e-3))

    return locate


def locate_seeds(x, y, grid, dims, start, tri, txy, tuv, tpatch, eps=1e-9):
    """Newton seeds (patch, u, w) at points (x, y) from a flat seed tessellation binned on a
    grid: ``grid`` (x0, y0, 1 / h) mm, ``dims`` (nx, ny) cells, cell ``iy * nx + ix`` holding
    triangles ``tri[start[c]:start[c + 1]]`` (ascending); ``txy`` (T, 6) the triangles' xy
    corners, ``tuv`` (T, 6) their (u, w), ``tpatch`` (T,) their patch.  The first triangle of
    the point's cell whose barycentric coordinates are all >= -``eps`` gives patch and the
    barycentric (u, w), clipped to [1e-3, 1 - 1e-3]; patch -1 where none does.  Points in
    parallel."""
    kern = _k.get("locate")
    if kern is None:
        _S.init(_S._state.get("requested") or "cpu")
        kern = _k["locate"] = _build_locate()
    c = np.ascontiguousarray
    x = c(x, np.float64).reshape(-1)
    y = c(y, np.float64).reshape(-1)
    n = x.size
    pk = np.empty(n, np.int32)
    u = np.empty(n)
    w = np.empty(n)
    if n:
        _KA._first_call("patch_locate", kern, x, y, c(grid, np.float64), c(dims, np.int32),
                        c(start, np.int32), c(tri, np.int32), c(txy, np.float64),
                        c(tuv, np.float64), c(tpatch, np.int32), float(eps), pk, u, w)
    return pk, u, w


def available() -> bool:
    return _KA.available()


__all__ = ["table", "newton_xy", "closest", "locate_seeds", "available", "CONV", "ENDED"]
