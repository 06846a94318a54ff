"""Swept-tool kernels against an independent brute force, the NumPy reference and closed forms."""
import math

import numpy as np
import pytest

from kernels.reference import segment_envelope, sweep_segments_numpy
from kernels.sweep import sweep_segments
from cam.tools import BallCutter, BullCutter, FlatCutter

TOOLS = {"ball": BallCutter(2.0), "flat": FlatCutter(2.0), "bull": BullCutter(3.0, 0.5)}
DX = 0.1
X0, Y0 = -0.03, -0.07          # grid not aligned with the paths
N = 48


def _grid():
    xs = X0 + DX * np.arange(N)
    ys = Y0 + DX * np.arange(N)
    return np.meshgrid(xs, ys)


def _arc(center, radius, axes, th0, th1, axial=0.0, n=None, chord_tol=None):
    """Points on an arc in the plane of ``axes`` (a, b, normal) from angle th0 to th1 (CCW
    positive from a to b), rising ``axial`` along the normal; dense (n) or chords (chord_tol)."""
    if n is None:
        step = 2 * math.acos(1 - chord_tol / radius)
        n = max(1, math.ceil(abs(th1 - th0) / step))
        n = n + 1
    th = np.linspace(th0, th1, n)
    a, b, c = axes
    pts = np.zeros((n, 3))
    pts[:] = center
    pts[:, a] += radius * np.cos(th)
    pts[:, b] += radius * np.sin(th)
    pts[:, c] += axial * (th - th0) / (th1 - th0)
    return pts


def _line(p0, p1, n):
    t = np.linspace(0, 1, n)[:, None]
    return np.asarray(p0) * (1 - t) + np.asarray(p1) * t


def _dense(pts):
    """Resample a polyline/arc description at >= 1e4 points per mm (exact positions given)."""
    return pts


PATHS = {
    # name: (exact dense tip positions, kernel segments)  -- built lazily below
    "sloped line": lambda: ("line", (0.7, 1.1, 0.2), (3.9, 3.4, 1.3)),
    "descending ramp": lambda: ("line", (3.6, 0.9, 1.5), (1.0, 3.7, 0.1)),
    "steep ramp": lambda: ("line", (2.3, 2.2, 0.0), (2.34, 2.23, 2.0)),
    "plunge": lambda: ("line", (2.2, 2.4, 1.5), (2.2, 2.4, -0.2)),
    "zero length": lambda: ("line", (2.5, 2.1, 0.3), (2.5, 2.1, 0.3)),
    "xy arc": lambda: ("arc", (2.4, 2.3, 0.2), 1.4, (0, 1, 2), 0.3, 2.4, 0.0),
    "helix": lambda: ("arc", (2.4, 2.3, 0.2), 1.3, (0, 1, 2), -0.5, 2.5, 0.8),
    "g18 arc": lambda: ("arc", (2.3, 2.4, 2.2), 1.9, (2, 0, 1), 3.6, 5.6, 0.0),
    "g19 arc": lambda: ("arc", (2.3, 2.4, 2.2), 1.9, (1, 2, 0), 3.8, 5.6, 0.0),
}


def _build(name):
    d = PATHS[name]()
    if d[0] == "line":
        p0, p1 = np.array(d[1]), np.array(d[2])
        length = np.linalg.norm(p1 - p0)
        dense = _line(p0, p1, max(2, int(length * 4e4) + 1))     # >= 1e4 per mm
        segs = np.array([[p0, p1]])
    else:
        _, c, rad, axes, th0, th1, axial = d
        length = math.hypot(rad * abs(th1 - th0), axial)
        dense = _arc(np.array(c), rad, axes, th0, th1, axial, n=int(length * 3e4) + 2)
        pts = _arc(np.array(c), rad, axes, th0, th1, axial, chord_tol=1e-6)
        segs = np.stack([pts[:-1], pts[1:]], axis=1)
    return dense, segs


def _brute(X, Y, dense, cutter):
    out = np.full(X.shape, np.inf)
    xf, yf = X.ravel(), Y.ravel()
    best = np.full(xf.shape, np.inf)
    R = cutter.radius
    for k in range(0, len(dense), 2000):
        p = dense[k:k + 2000]
        lo, hi = p[:, :2].min(0) - R, p[:, :2].max(0) + R
        near = np.flatnonzero((xf >= lo[0]) & (xf <= hi[0]) & (yf >= lo[1]) & (yf <= hi[1]))
        if len(near) == 0:
            continue
        d = np.hypot(xf[near, None] - p[None, :, 0], yf[near, None] - p[None, :, 1])
        best[near] = np.minimum(best[near], (p[None, :, 2] + cutter.height(d)).min(axis=1))
    out[...] = best.reshape(X.shape)
    return out


def _dist_polyline(X, Y, segs):
    best = np.full(X.shape, np.inf)
    for p0, p1 in segs[:, :, :2]:
        d = p1 - p0
        ll = d @ d
        px, py = X - p0[0], Y - p0[1]
        t = np.clip((px * d[0] + py * d[1]) / ll, 0, 1) if ll > 0 else 0.0
        best = np.minimum(best, np.hypot(px - t * d[0], py - t * d[1]))
    return best


def _run(fn, segs, cutter, dtype=np.float64, top=10.0, move_ids=None):
    z = np.full((N, N), top, dtype)
    mv = np.full((N, N), -1, np.int32)
    ids = np.zeros(len(segs), np.int32) if move_ids is None else move_ids
    fn(z, mv, X0, Y0, DX, segs, ids, cutter.radius, cutter.corner)
    return z, mv


_CACHE = {}


def _case(name):
    if name not in _CACHE:
        _CACHE[name] = _build(name)
    return _CACHE[name]


@pytest.mark.parametrize("tool", sorted(TOOLS))
@pytest.mark.parametrize("path", list(PATHS))
def test_kernel_vs_brute_force_and_numpy(tool, path):
    cutter = TOOLS[tool]
    dense, segs = _case(path)
    X, Y = _grid()
    zk, mk = _run(sweep_segments, segs, cutter)
    zn, mn = _run(sweep_segments_numpy, segs, cutter)
    dist = _dist_polyline(X, Y, segs)
    # brute force only where it is meaningful: off the rim of reach (the vertical tool wall)
    sel = dist <= cutter.radius - 0.02
    assert sel.sum() > 100
    zb = _brute(X[sel], Y[sel], dense, cutter)
    err = np.abs(zk[sel] - np.minimum(zb, 10.0))
    assert err.max() <= 1e-4, (tool, path, err.max())
    far = dist > cutter.radius * (1 + 1e-9)
    assert (zk[far] == 10.0).all() and (mk[far] == -1).all()
    near = ~far & (np.abs(dist - cutter.radius) > 1e-6)
    assert np.abs(zk[near] - zn[near]).max() <= 1e-6
    assert (mk[near] == mn[near]).all()
    # float32 kernel within its stated bound (2e-6 mm + 8 ulp(|z|) off the last 0.1% of R)
    z32, _ = _run(sweep_segments, segs, cutter, np.float32)
    in32 = dist <= 0.999 * cutter.radius
    d = segs[:, 1] - segs[:, 0]
    lxy = np.hypot(d[:, 0], d[:, 1])
    slope = np.where(lxy > 1e-9, np.abs(d[:, 2]) / np.maximum(lxy, 1e-9), 0.0).max()
    size = cutter.radius + lxy.max()
    bound = (2e-6 + 8 * np.spacing(np.abs(zn[in32]).astype(np.float32)).astype(float)
             + 8 * 2.0 ** -24 * size * slope)
    assert (np.abs(z32[in32] - zn[in32]) <= bound).all()


def test_segment_envelope_matches_profile():
    for cutter in TOOLS.values():
        x = np.linspace(-3, 3, 61)
        z = segment_envelope(x, np.zeros_like(x), (0, 0, 1), (0, 0, 1), cutter.radius, cutter.corner)
        assert np.allclose(z, 1 + cutter.height(np.abs(x)), atol=1e-12)


def test_ball_groove_closed_form():
    R, depth = 1.0, 0.6
    z = np.full((N, N), 1.0)
    mv = np.full((N, N), -1, np.int32)
    zc = 1.0 - depth
    sweep_segments(z, mv, X0, Y0, DX, [[(-2, 2.0, zc), (8, 2.0, zc)]], [3], R, R)
    ys = Y0 + DX * np.arange(N)
    v = ys - 2.0
    exp = np.where(np.abs(v) <= R, zc + R - np.sqrt(np.clip(R * R - v * v, 0, None)), np.inf)
    exp = np.minimum(exp, 1.0)
    assert np.abs(z - exp[:, None]).max() < 1e-12
    half_width = math.sqrt(R * R - (R - depth) ** 2)
    cut_rows = np.flatnonzero((mv == 3).all(axis=1))
    assert np.all(np.abs(v[cut_rows]) < half_width + 1e-12)
    assert np.all(np.abs(np.delete(v, cut_rows)) >= half_width - 1e-12)
    assert z.min() == pytest.approx(zc + R - math.sqrt(R * R - v[np.argmin(np.abs(v))] ** 2))


def test_flat_ramp_rows_are_straight_lines():
    """A flat end on a ramp rising at slope m leaves z = z0 + m (x - sqrt(R^2 - y^2)) beyond
    the start disc: in every row a straight line of the ramp's slope (the plane of the ramp
    shifted back by the chord half-length)."""
    R, m = 1.0, 0.25
    z = np.full((N, N), 5.0)
    mv = np.full((N, N), -1, np.int32)
    p0 = np.array([0.5, 2.0, 0.0])
    p1 = np.array([4.5, 2.0, 4 * m])
    sweep_segments(z, mv, X0, Y0, DX, [[p0, p1]], [0], R, 0.0)
    X, Y = _grid()
    yy = Y - 2.0
    w = np.sqrt(np.clip(R * R - yy * yy, 0, None))
    inside = (np.abs(yy) < R - 1e-9) & (X - w >= p0[0]) & (X - w <= p1[0])
    exp = m * (X - p0[0] - w)
    assert inside.sum() > 300
    assert np.abs(z[inside] - exp[inside]).max() < 1e-12
    start = (np.hypot(X - p0[0], yy) <= R - 1e-9) & (X - w < p0[0])
    assert np.abs(z[start] - p0[2]).max() < 1e-12
    # horizontal flat pass: an exact plane
    z2 = np.full((N, N), 5.0)
    sweep_segments(z2, mv, X0, Y0, DX, [[(-3, 2.0, 0.4), (8, 2.0, 0.4)]], [0], R, 0.0)
    assert (z2[np.abs(Y[:, 0] - 2.0) <= R - 1e-9] == 0.4).all()


def test_bull_groove_torus_section():
    c = BullCutter(3.0, 0.5)
    z = np.full((N, N), 5.0)
    mv = np.full((N, N), -1, np.int32)
    sweep_segments(z, mv, X0, Y0, DX, [[(-3, 2.3, 0.1), (8, 2.3, 0.1)]], [0], c.radius, c.corner)
    v = np.abs(Y0 + DX * np.arange(N) - 2.3)
    a, r = c.radius - c.corner, c.corner
    exp = np.where(v <= a, 0.1, 0.1 + r - np.sqrt(np.clip(r * r - (v - a) ** 2, 0, None)))
    exp = np.where(v <= c.radius, exp, 5.0)
    assert np.abs(z - exp[:, None]).max() < 1e-12


def test_parallel_ball_passes_crest():
    R, s = 2.5, 1.3
    dx = 0.013
    ny, nx = 240, 40
    z = np.full((ny, nx), 1.0)
    mv = np.full((ny, nx), -1, np.int32)
    y0 = -0.0071
    yc = 1.5
    segs = [[(-1, yc, 0.0), (2, yc, 0.0)], [(2, yc + s, 0.0), (-1, yc + s, 0.0)]]
    sweep_segments(z, mv, -0.5, y0, dx, segs, [0, 1], R, R)
    h = R - math.sqrt(R * R - (s / 2) ** 2)
    ys = y0 + dx * np.arange(ny)
    between = (ys > yc) & (ys < yc + s)
    crest = z[between].max(axis=1).max()
    slope = (s / 2) / math.sqrt(R * R - (s / 2) ** 2)
    bound = slope * dx / 2          # nodes sample the crest within dx/2
    assert h - bound <= crest <= h + 1e-12
    # provenance: each side of the crest comes from the nearer pass
    col = mv[between, 5]
    yb = ys[between]
    assert (col[yb < yc + s / 2 - 1e-9] == 0).all() and (col[yb > yc + s / 2 + 1e-9] == 1).all()
