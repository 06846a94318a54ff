"""The exact machined height at arbitrary points (Taichi): per point, the lowest swept-cutter
envelope over its candidate segments (see :class:`cam.swept.MachinedSurface`).

``segment_table(seg, R, r)`` -> (S, NCOL) float64: per segment the columns the kernel reads
(the segment oriented so that z rises along it, its xy length and direction, slope, tool; the
unoriented start and xy offset for the distance bound), computed in NumPy; the NumPy envelope
(:func:`cam.swept.envelope_pairs`) reads its columns too, so both paths start from the same
bits.

``lowest(table, seg_move, start, entries, x, y, row, cap, want2)`` -> ``(best, arg, arg2)``
per point (float64 mm; int64 segment indices, -1 for none): points in parallel, each looping
over the CSR entries ``entries[start[b]:start[b + 1]]`` of its row ``b = row[p]`` (segments
in program order; ``b < 0``: none) -- the bucket grid of ``MachinedSurface`` (the point's
bucket) or the candidate pairs of thickness rays (the point's ray) -- and evaluating the
exact lower envelope of each segment at (x, y): ball (capsule lower surface), flat (end of
the feasible interval), bull-nose (torus contact: the quartic's root by safeguarded Newton,
bisection fallback, to 1e-13 mm, the iteration of :func:`kernels.reference._bull_root` step
for step), vertical segments (xy length < ``VERTICAL_EPS``: the profile around the lower
end), reach ``d^2 <= R^2 (1 + REACH_REL)``.

* ``best``: the least envelope (+inf where no segment reaches the point);
* ``arg``: the first segment in program order attaining it (strict ``<``);
* ``arg2`` (``want2``): the first segment in program order, other than ``arg``, whose move
  differs from ``arg``'s and whose envelope is within ``TIE`` (1e-7 mm) of ``best``
  (a second pass over the row); -1 without ``want2``.

The candidate set is that of ``MachinedSurface._pairs`` with no extent: a segment counts only
where its lower bound -- lowest tip plus the profile at the xy distance from the point to the
segment -- is at most ``cap + 1e-9`` (``cap``: the stock top there; +inf: every segment).  Segments that cannot
change the result are skipped before their envelope: lowest tip above the current best (the
envelope is the lowest tip plus two non-negative terms, so it is then above the best in
floating point as well), or the distance bound above the best + 1e-9 mm (the bound and the
value differ by rounding only, ~1e-14 mm); in the second pass both against best + TIE.  These
skips change no output bit.

All arithmetic in float64 (constants as ``ti.f64``: a bare literal is float32 in Taichi).
Taichi compiles with fast math (contractions into FMAs, reassociation): values can differ from
the NumPy closed forms by a few ulps.  Parallel over points; no state.
"""

import numpy as np

from kernels import analysis as _KA
from kernels import sweep as _S
from kernels import taichi_runtime as _R
from kernels.reference import REACH_REL, oriented_segments

TIE = 1e-7            # mm: a second move within this of the lowest envelope (a crest)
CAP_SLACK = 1e-9      # mm: the candidate cap's slack (MachinedSurface._pairs)
BULL_TOL = 1e-13      # mm: the bull-nose root's tolerance (kernels.reference._bull_root)
BULL_MAXIT = 60

# columns of the segment table
AX, AY, AZ, DX, DY, DZ, LS, EX, EY, MS, KB, RR, RC, SX0, SY0, SDX, SDY, SL2, VERT, NCOL = range(20)

_k: dict = {}


def segment_table(seg, R, r) -> np.ndarray:
    """(S, NCOL) float64 columns of segments ``seg`` (S, 2, 3) with tool radius ``R`` and
    corner ``r`` (S,): the terms of :func:`cam.swept.envelope_pairs` that depend on the
    segment only, with the same expressions (hence the same bits)."""
    seg = np.asarray(seg, float).reshape(-1, 2, 3)
    R = np.asarray(R, float).reshape(-1)
    r = np.minimum(np.maximum(np.asarray(r, float).reshape(-1), 0.0), R)
    p0, p1 = seg[:, 0], seg[:, 1]
    a, d, _, vert, Ls, m = oriented_segments(p0, p1)
    T = np.empty((len(seg), NCOL))
    T[:, AX], T[:, AY], T[:, AZ] = a[:, 0], a[:, 1], a[:, 2]
    T[:, DX], T[:, DY], T[:, DZ] = d[:, 0], d[:, 1], d[:, 2]
    T[:, LS] = Ls
    T[:, EX], T[:, EY] = d[:, 0] / Ls, d[:, 1] / Ls
    T[:, MS] = m
    T[:, KB] = np.sqrt(1.0 + m * m)
    T[:, RR], T[:, RC] = R, r
    T[:, SX0], T[:, SY0] = p0[:, 0], p0[:, 1]
    T[:, SDX] = p1[:, 0] - p0[:, 0]
    T[:, SDY] = p1[:, 1] - p0[:, 1]
    T[:, SL2] = T[:, SDX] * T[:, SDX] + T[:, SDY] * T[:, SDY]
    T[:, VERT] = vert.astype(float)
    return T


def _build():
    ti = _R._ti
    REACH = 1.0 + REACH_REL
    big = 1e300

    @ti.func
    def profile(rho, R, r):
        """Cutter profile height at radial distance rho <= R (mm)."""
        q = ti.max(rho - (R - r), 0.0)
        h = ti.f64(0.0)
        if r > 0:
            h = r - ti.sqrt(ti.max(r * r - q * q, 0.0))
        return h

    @ti.func
    def bull_root(v2, av, m, R, r):
        """Root q in [max(0, |v| - a), r] of the torus-contact quartic: the iteration of
        kernels.reference._bull_root (safeguarded Newton, bisection fallback)."""
        a = R - r
        M = 1.0 + m * m
        m2r2 = m * m * r * r
        c3 = 2 * a * M
        c2 = M * a * a - v2 - m2r2
        c1 = -2 * a * m2r2
        c0 = -m2r2 * a * a
        lo = ti.min(ti.max(av - a, 0.0), r)
        hi = r
        q = ti.max(lo, r * m / ti.sqrt(M))
        tol = ti.f64(BULL_TOL)
        for _ in range(BULL_MAXIT):
            P = (((M * q + c3) * q + c2) * q + c1) * q + c0
            if P == 0:
                break
            dP = ((4 * M * q + 3 * c3) * q + 2 * c2) * q + c1
            fin = dP != 0
            step = ti.f64(0.0)
            if fin:
                step = P / dP
            if P < 0:
                lo = q
            else:
                hi = q
            qn = q - step
            small = fin and ti.abs(step) <= tol
            if not small and not (fin and qn > lo and qn < hi):
                qn = 0.5 * (lo + hi)
            q = qn
            if small or hi - lo <= tol:
                break
        return q

    @ti.func
    def envelope(T: ti.template(), s, x, y):
        """(in reach, z): the exact lower envelope of segment s above (x, y) -- the closed
        forms of cam.swept.envelope_pairs."""
        R = T[s, RR]
        r = T[s, RC]
        R2 = R * R
        reach = R2 * ti.f64(REACH)
        dxp = x - T[s, AX]
        dyp = y - T[s, AY]
        ok = 0
        z = ti.f64(0.0)
        if T[s, VERT] != 0:
            rho = ti.sqrt(dxp * dxp + dyp * dyp)
            if rho * rho <= reach:
                ok = 1
                z = T[s, AZ] + profile(ti.min(rho, R), R, r)
        else:
            ex = T[s, EX]
            ey = T[s, EY]
            u = dxp * ex + dyp * ey
            v = dyp * ex - dxp * ey
            v2 = v * v
            if v2 <= reach:
                L = T[s, LS]
                m = T[s, MS]
                w = ti.sqrt(ti.max(R2 - v2, 0.0))
                sstar = ti.f64(0.0)
                if r >= R:
                    sstar = m * w / T[s, KB]
                elif r <= 0:
                    sstar = w
                elif m != 0:
                    q = bull_root(v2, ti.abs(v), m, R, r)
                    rho = (R - r) + q
                    sstar = ti.sqrt(ti.max(rho * rho - v2, 0.0))
                sc = ti.min(ti.max(sstar, u - L), u)
                rc2 = v2 + sc * sc
                if rc2 <= reach:
                    ok = 1
                    t = (u - sc) / L
                    z = T[s, AZ] + t * T[s, DZ] + profile(ti.min(ti.sqrt(rc2), R), R, r)
        return ok, z

    @ti.func
    def bound(T: ti.template(), s, x, y, room):
        """Whether segment s's lower bound (lowest tip + profile at the xy distance from
        (x, y) to the segment) is within ``room`` of its lowest tip: the test of
        MachinedSurface._pairs (ext = 0)."""
        ddx = T[s, SDX]
        ddy = T[s, SDY]
        l2 = T[s, SL2]
        wx = x - T[s, SX0]
        wy = y - T[s, SY0]
        t = ti.f64(0.0)
        if l2 > 0:
            t = ti.min(ti.max((wx * ddx + wy * ddy) / l2, 0.0), 1.0)
        gx = wx - t * ddx
        gy = wy - t * ddy
        rho = ti.sqrt(gx * gx + gy * gy)
        R = T[s, RR]
        keep = 0
        if rho <= R and profile(rho, R, T[s, RC]) <= room:
            keep = 1
        return keep

    @ti.kernel
    def lowest(T: ti.types.ndarray(dtype=ti.f64, ndim=2),
               mv: ti.types.ndarray(dtype=ti.i32, ndim=1),
               start: ti.types.ndarray(dtype=ti.i32, ndim=1),
               ent: ti.types.ndarray(dtype=ti.i32, ndim=1),
               xs: ti.types.ndarray(dtype=ti.f64, ndim=1),
               ys: ti.types.ndarray(dtype=ti.f64, ndim=1),
               bk: ti.types.ndarray(dtype=ti.i32, ndim=1),
               cap: ti.types.ndarray(dtype=ti.f64, ndim=1),
               want2: ti.i32,
               obest: ti.types.ndarray(dtype=ti.f64, ndim=1),
               oarg: ti.types.ndarray(dtype=ti.i32, ndim=1),
               oarg2: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        for p in range(xs.shape[0]):
            best = ti.f64(big)
            arg = -1
            arg2 = -1
            b = bk[p]
            if b >= 0:
                x = xs[p]
                y = ys[p]
                cp = cap[p] + ti.f64(CAP_SLACK)
                k0 = start[b]
                k1 = start[b + 1]
                for k in range(k0, k1):
                    s = ent[k]
                    zmin = T[s, AZ]
                    if zmin <= cp and zmin <= best:
                        lim = ti.min(cp, best + ti.f64(CAP_SLACK))
                        if bound(T, s, x, y, lim - zmin) != 0:
                            ok, z = envelope(T, s, x, y)
                            if ok != 0 and z < best:
                                best = z
                                arg = s
                if want2 != 0 and arg >= 0:
                    ma = mv[arg]
                    tl = best + ti.f64(TIE)
                    for k in range(k0, k1):
                        s = ent[k]
                        if s != arg and mv[s] != ma:
                            zmin = T[s, AZ]
                            if zmin <= cp and zmin <= tl:
                                if bound(T, s, x, y, ti.min(cp, tl + ti.f64(CAP_SLACK)) - zmin) != 0:
                                    ok, z = envelope(T, s, x, y)
                                    if ok != 0 and z <= tl:
                                        arg2 = s
                                        break
            obest[p] = best
            oarg[p] = arg
            oarg2[p] = arg2

    return lowest


def lowest(table, seg_move, start, entries, x, y, row, cap, want2=False):
    """See the module docstring.  ``table`` from :func:`segment_table`; ``seg_move``,
    ``start``, ``entries``, ``row`` int32 (or castable); ``x``, ``y``, ``cap`` float64 (N,).
    Returns (best (+inf where none), arg, arg2) as float64 / int64 arrays."""
    kern = _k.get("lowest")
    if kern is None:
        _S.init(_S._state.get("requested") or "cpu")
        kern = _k["lowest"] = _build()
    c = np.ascontiguousarray
    n = int(np.size(x))
    best = np.empty(n)
    arg = np.empty(n, np.int32)
    arg2 = np.empty(n, np.int32)
    # no infinities inside the kernel (fast math): +inf -> 1e300 (no cap), NaN -> -1e300
    # (nothing counts, as ``room >= 0`` fails in MachinedSurface._pairs)
    cap = np.asarray(cap, np.float64)
    cap = np.where(np.isfinite(cap), cap, np.where(cap > 0, 1e300, -1e300))
    if n:
        _KA._first_call("machined_lowest", kern, c(table, np.float64), c(seg_move, np.int32),
                        c(start, np.int32), c(entries, np.int32), c(x, np.float64),
                        c(y, np.float64), c(row, np.int32), c(cap, np.float64),
                        int(bool(want2)), best, arg, arg2)
    best[arg < 0] = np.inf
    return best, arg.astype(np.int64), arg2.astype(np.int64)


def available() -> bool:
    return _KA.available()


__all__ = ["lowest", "segment_table", "available", "TIE"]
