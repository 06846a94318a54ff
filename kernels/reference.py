"""Plain NumPy reference of the swept-tool lower envelope (same contract as kernels.sweep).

``segment_envelope(x, y, p0, p1, radius, corner)`` is the exact lower envelope of a cutter
(radius R, corner radius r; r = R ball, r = 0 flat, else bull-nose) whose tip moves along the
straight segment p0 -> p1: at each point (x, y) the minimum over t in [0, 1] of
``tip_z(t) + height(d_xy(t))``, where d_xy(t) is the horizontal distance of (x, y) from the
tool axis at t and ``height`` the cutter profile (``cam.tools``).  The result is an absolute
z (mm), ``+inf`` where the point is farther than R from the segment's xy projection.

Method (orient the segment so that z rises along it, slope m = dz / L_xy >= 0, and write
s = along-track offset of the point ahead of the tool axis, v = its cross-track distance;
the function of s is convex, so its constrained minimum is its free minimiser clamped into the
feasible interval):

* ball: the free minimiser of z0 + R + m (u - s) - sqrt(R^2 - v^2 - s^2) is
  s* = m w / sqrt(1 + m^2), w = sqrt(R^2 - v^2) (lower surface of the capsule);
* flat: the feasible interval |s| <= w ends at s = w, the lowest tip height there;
* bull-nose: the free minimiser has its contact point on the torus at q = rho - a
  (a = R - r) solving the quartic  q^2 (rho^2 - v^2) = m^2 (r^2 - q^2) rho^2, which has one
  root in [max(0, |v| - a), r]; found by safeguarded Newton (bisection fallback) to 1e-13 mm.

``sweep_segments_numpy`` applies this per segment to the nodes of its xy bounding box
(+ R), lowering ``z`` and setting provenance with strict ``<`` in segment order (ties keep the
lowest move index).
"""
from __future__ import annotations

import numpy as np

VERTICAL_EPS = 1e-9  # mm: segments shorter than this in xy are treated as vertical
REACH_REL = 1e-12    # a point is in reach when d_xy^2 <= R^2 (1 + REACH_REL)


def _profile(rho, R, r):
    a = R - r
    q = np.clip(rho - a, 0.0, None)
    if r > 0:
        h = r - np.sqrt(np.clip(r * r - q * q, 0.0, None))
    else:
        h = np.zeros_like(q)
    return np.where(rho <= R, h, np.inf)


def _bull_root(v2, av, m, R, r, tol=1e-13, maxit=60):
    """Root q in [max(0,|v|-a), r] of P(q) = M q^4 + 2aM q^3 + (M a^2 - v^2 - m^2 r^2) q^2
    - 2 a m^2 r^2 q - m^2 a^2 r^2 (vectorised safeguarded Newton)."""
    a = R - r
    M = 1.0 + m * m
    m2r2 = m * m * r * r
    c3 = 2 * a * M
    c2 = M * a * a - v2 - m2r2
    c1 = -2 * a * m2r2
    c0 = -m2r2 * a * a
    lo = np.clip(av - a, 0.0, r)
    hi = np.broadcast_to(np.asarray(r, dtype=lo.dtype), lo.shape).copy()
    q = np.maximum(lo, r * m / np.sqrt(M))
    active = np.ones(q.shape, bool)
    for _ in range(maxit):
        P = (((M * q + c3) * q + c2) * q + c1) * q + c0
        dP = ((4 * M * q + 3 * c3) * q + 2 * c2) * q + c1
        with np.errstate(divide="ignore", invalid="ignore"):
            step = P / dP
        neg = P < 0
        lo = np.where(active & neg, q, lo)
        hi = np.where(active & ~neg, q, hi)
        qn = q - step
        bad = ~((qn > lo) & (qn < hi))
        small = np.abs(step) <= tol
        qn = np.where(bad & ~small, 0.5 * (lo + hi), qn)
        done = (P == 0) | small | (hi - lo <= tol)
        q = np.where(active & (P != 0), qn, q)
        active &= ~done
        if not active.any():
            break
    return q


def oriented_segments(p0, p1):
    """Tip segments ``p0 -> p1`` ((N, 3) each) oriented so that z rises along them:
    ``(a, d, L, vert, Ls, m)`` -- the lower end, the offset to the upper end, the xy length,
    whether it is vertical (L < VERTICAL_EPS), the xy length used as divisor (1 where
    vertical) and the slope dz / L (0 where vertical).  The vectorised envelopes' segment
    columns come from it (``kernels.machined.segment_table``, which ``cam.swept.envelope_pairs``
    reads too), so that every path computes the same bits."""
    p0 = np.asarray(p0, float)
    p1 = np.asarray(p1, float)
    swap = p0[:, 2] > p1[:, 2]
    a = np.where(swap[:, None], p1, p0)
    b = np.where(swap[:, None], p0, p1)
    d = b - a
    L = np.hypot(d[:, 0], d[:, 1])
    vert = L < VERTICAL_EPS
    Ls = np.where(vert, 1.0, L)
    m = np.where(vert, 0.0, d[:, 2] / Ls)
    return a, d, L, vert, Ls, m


def segment_envelope(x, y, p0, p1, radius, corner):
    """Lowest z of the tool swept along p0 -> p1 (tip positions) above points (x, y); +inf out
    of reach.  Vectorised over x, y (any equal shapes); float64."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    p0 = np.asarray(p0, dtype=np.float64)
    p1 = np.asarray(p1, dtype=np.float64)
    R = float(radius)
    r = min(max(float(corner), 0.0), R)
    if p0[2] > p1[2]:
        p0, p1 = p1, p0
    d = p1 - p0
    L = float(np.hypot(d[0], d[1]))
    dxp = x - p0[0]
    dyp = y - p0[1]
    if L < VERTICAL_EPS:
        rho = np.hypot(dxp, dyp)
        z = p0[2] + _profile(np.minimum(rho, R), R, r)
        return np.where(rho * rho <= R * R * (1 + REACH_REL), z, np.inf)
    ex, ey = d[0] / L, d[1] / L
    u = dxp * ex + dyp * ey
    v = dyp * ex - dxp * ey
    v2 = v * v
    m = d[2] / L
    R2 = R * R
    with np.errstate(invalid="ignore"):
        w = np.sqrt(np.clip(R2 - v2, 0.0, None))
    if r >= R:                                   # ball: capsule lower surface
        k = np.sqrt(1.0 + m * m)
        s_star = m * w / k
    elif r <= 0:                                 # flat: lowest tip on the feasible interval
        s_star = w
    elif m == 0:
        s_star = np.zeros_like(u)
    else:                                        # bull-nose: torus contact (quartic root)
        q = _bull_root(v2, np.abs(v), m, R, r)
        rho = (R - r) + q
        s_star = np.sqrt(np.clip(rho * rho - v2, 0.0, None))
    sc = np.clip(s_star, u - L, u)
    rc2 = v2 + sc * sc
    t = (u - sc) / L
    h = _profile(np.minimum(np.sqrt(rc2), R), R, r)
    z = p0[2] + t * d[2] + h
    reach = R2 * (1 + REACH_REL)
    return np.where((rc2 <= reach) & (v2 <= reach), z, np.inf)


def segment_footprint(segments, radius, x0, y0, dx, ny, nx):
    """Per segment, the node index box (j0, j1, i0, i1) of its xy bounding box + R (clipped)."""
    seg = np.asarray(segments, dtype=np.float64)
    lo = np.minimum(seg[:, 0, :2], seg[:, 1, :2]) - radius
    hi = np.maximum(seg[:, 0, :2], seg[:, 1, :2]) + radius
    i0 = np.maximum(np.ceil((lo[:, 0] - x0) / dx - 1e-9), 0).astype(np.int64)
    i1 = np.minimum(np.floor((hi[:, 0] - x0) / dx + 1e-9), nx - 1).astype(np.int64)
    j0 = np.maximum(np.ceil((lo[:, 1] - y0) / dx - 1e-9), 0).astype(np.int64)
    j1 = np.minimum(np.floor((hi[:, 1] - y0) / dx + 1e-9), ny - 1).astype(np.int64)
    return j0, j1, i0, i1


def footprint_nodes(segments, radius, x0, y0, dx, ny, nx) -> int:
    """The nodes of all segments' :func:`segment_footprint` boxes, summed: the work of
    :func:`sweep_segments_numpy` (envelope evaluations)."""
    j0, j1, i0, i1 = segment_footprint(np.asarray(segments, float).reshape(-1, 2, 3), radius,
                                       x0, y0, dx, ny, nx)
    return int(np.sum(np.maximum(j1 - j0 + 1, 0) * np.maximum(i1 - i0 + 1, 0)))


def sweep_segments_numpy(z, move, x0, y0, dx, segments, seg_move, radius, corner, arch=None,
                         removed=None, progress=None, origin=(0, 0)) -> int:
    """Same contract as ``kernels.sweep.sweep_segments``, plain NumPy, one segment at a time.

    ``z`` is lowered in place (computed in float64, stored in z's dtype, compared with strict
    ``<`` so ties keep the earlier segment); ``move`` gets ``seg_move`` of the producing segment.
    ``removed`` (per segment, optional): the largest depth (mm) each segment removed from the
    map as it was before it (0 where it removed nothing); ``progress(n)``: called with the
    segments done since the last call.  ``origin`` (j0, i0): ``z`` is the window of a larger
    grid (origin ``x0, y0``) that starts at node (j0, i0); node coordinates and segment boxes
    are computed as on the whole grid, so a window gets bit for bit the whole grid's values.
    Returns the nodes evaluated (the segments' boxes within the window).
    """
    segments = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 3)
    seg_move = np.asarray(seg_move, dtype=np.int32).reshape(-1)
    ny, nx = z.shape
    oj, oi = int(origin[0]), int(origin[1])
    # the boxes in the whole grid's node indices, then clipped to the window
    j0, j1, i0, i1 = segment_footprint(segments, radius, x0, y0, dx, 1 << 62, 1 << 62)
    j0, j1 = np.maximum(j0, oj), np.minimum(j1, oj + ny - 1)
    i0, i1 = np.maximum(i0, oi), np.minimum(i1, oi + nx - 1)
    if removed is not None:
        removed[:] = 0
    for s in range(len(segments)):
        if progress is not None and s and s % 256 == 0:
            progress(256)
        if i0[s] > i1[s] or j0[s] > j1[s]:
            continue
        xs = x0 + dx * np.arange(i0[s], i1[s] + 1)
        ys = y0 + dx * np.arange(j0[s], j1[s] + 1)
        env = segment_envelope(xs[None, :], ys[:, None], segments[s, 0], segments[s, 1],
                               radius, corner).astype(z.dtype)
        win = (slice(j0[s] - oj, j1[s] - oj + 1), slice(i0[s] - oi, i1[s] - oi + 1))
        zs = z[win]
        mask = env < zs
        if removed is not None:
            removed[s] = np.max(zs[mask] - env[mask]) if mask.any() else 0.0
        zs[mask] = env[mask]
        move[win][mask] = seg_move[s]
    if progress is not None and len(segments):
        progress(len(segments) % 256 or 256)
    return int(np.sum(np.maximum(j1 - j0 + 1, 0) * np.maximum(i1 - i0 + 1, 0)))


__all__ = ["segment_envelope", "sweep_segments_numpy", "segment_footprint", "footprint_nodes",
           "oriented_segments"]
