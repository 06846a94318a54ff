"""G5 (cubic), G5.1 (quadratic) and G5.2/G5.3 (NURBS) splines, linearised as LinuxCNC 2.9
emits them.

LinuxCNC's interpreter turns every spline into a NURBS (``convert_spline``/``convert_nurbs``
in interp_convert.cc): G5.1 is the order-3 NURBS through (start, start + IJ, end), G5 the
order-4 one through (start, start + IJ, end + PQ, end), all weights 1; G5.2 blocks collect
control points (X Y, weight P, order L) that G5.3 feeds. The canon call ``NURBS_FEED`` of the
interpreter's preview module (gcodemodule.cc, what ``lcnc_moves.sh`` and AXIS show) cuts the
curve into straight feeds: ``15 * (control points)`` equal steps of the parameter, the last
point replaced by the last control point. :func:`nurbs_points` reproduces that arithmetic
operation for operation (clamped integer knot vector, the recursive Cox-de Boor ``Nmix`` with
its closed order-1 intervals, the rational sum in the same order), so the points agree to
the last bit. (LinuxCNC's motion planner, emccanon.cc, instead fits 4 biarcs per control
point; dexelmill follows the preview, the reference its tests compare with.)
"""
from __future__ import annotations


def knot_vector(n: int, k: int) -> list[int]:
    """LinuxCNC's knot_vector_creator: n+1 control points, order k (clamped, integer)."""
    return [0 if i < k else (i - k + 1 if i <= n else n - k + 2) for i in range(n + k + 1)]


def _basis(u: float, k: int, kv: list[int], m: int) -> list[float]:
    """Nmix(i, k, u) for i in 0..m-1, bottom-up (the same branches as LinuxCNC's recursion,
    so the same floating-point values)."""
    top = len(kv) - 1
    # order 1: closed intervals [kv[i], kv[i+1]] (two of them are 1 at an interior knot)
    row = [1.0 if kv[i] <= u <= kv[i + 1] else 0.0 for i in range(top)]
    for j in range(2, k + 1):
        nxt = []
        for i in range(top - j + 1):
            d1 = kv[i + j - 1] - kv[i]
            d2 = kv[i + j] - kv[i + 1]
            if d1 == 0 and d2 != 0:
                nxt.append(((kv[i + j] - u) * row[i + 1]) / d2)
            elif d2 == 0 and d1 != 0:
                nxt.append(((u - kv[i]) * row[i]) / d1)
            elif d1 == 0 and d2 == 0:
                nxt.append(0.0)
            else:
                nxt.append(((u - kv[i]) * row[i]) / d1 + ((kv[i + j] - u) * row[i + 1]) / d2)
        row = nxt
    return row[:m]


def nurbs_point(u: float, k: int, pts, kv) -> tuple[float, float]:
    """LinuxCNC's nurbs_point: the rational B-spline point at parameter u. ``pts`` holds
    (x, y, weight) triples."""
    n = _basis(u, k, kv, len(pts))
    d = 0.0
    for (_, _, w), b in zip(pts, n):
        d = d + b * w
    x = y = 0.0
    for (px, py, w), b in zip(pts, n):
        x = x + px * b * w / d
        y = y + py * b * w / d
    return x, y


def nurbs_points(pts, k: int) -> list[tuple[float, float]]:
    """The end points of the straight feeds gcodemodule.cc's NURBS_FEED emits for control
    points ``pts`` ((x, y, weight), program units) of order ``k``."""
    n = len(pts) - 1
    umax = float(n - k + 2)
    div = len(pts) * 15
    kv = knot_vector(n, k)
    out = []
    u = 0.0
    step = umax / div
    while u + step < umax:
        out.append(nurbs_point(u + step, k, pts, kv))
        u = u + step
    out.append((pts[n][0], pts[n][1]))
    return out
