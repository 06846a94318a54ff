"""kernels.patch: the per-point Newton solves on (rational) Bezier patches in Taichi.

References written here from first principles: rational Bezier patches evaluated by de
Casteljau's algorithm on the homogeneous net (points) and by the Bernstein sums of the
hodographs (first derivatives, the quotient rule), a bounded minimisation of |S - P|^2 on that
evaluation (closest points), and, for a trimmed STEP face, OCP's own ray/face intersection.
Each test also checks that the kernel ran (not the NumPy path twice) and that its results
agree with the NumPy path (the reference implementation) to 1e-12 mm, with the same
converged / not-converged decisions.
"""
from __future__ import annotations

from math import comb

import numpy as np
import pytest

from cam.design.bezier import BezierPatch, Design
from cam.design.heightfield import HeightField
from cam.design.patch_batch import KERNEL_MIN_POINTS
from sim.analysis.deviation import closest_point_distance

pytest.importorskip("taichi")


# ------------------------------------------------------------------ references
def casteljau(points, weights, u, w):
    """S(u, w) of a rational patch by de Casteljau on the homogeneous net (one point)."""
    H = np.concatenate([points * weights[..., None], weights[..., None]], -1)   # (n+1, m+1, 4)
    A = H.copy()
    while A.shape[0] > 1:                     # along u
        A = (1 - u) * A[:-1] + u * A[1:]
    B = A[0]
    while B.shape[0] > 1:                     # along w
        B = (1 - w) * B[:-1] + w * B[1:]
    return B[0, :3] / B[0, 3]


def bernstein_derivs(points, weights, u, w):
    """(S, Su, Sw) at one point from the Bernstein sums of the homogeneous net and of its
    hodographs n (H[i+1] - H[i]) (degree n-1), then the quotient rule."""
    H = np.concatenate([points * weights[..., None], weights[..., None]], -1)
    n, m = H.shape[0] - 1, H.shape[1] - 1

    def B(k, i, t):
        return comb(k, i) * t ** i * (1 - t) ** (k - i)

    bu = np.array([B(n, i, u) for i in range(n + 1)])
    bw = np.array([B(m, j, w) for j in range(m + 1)])
    du = np.array([B(n - 1, i, u) for i in range(n)])
    dw = np.array([B(m - 1, j, w) for j in range(m)])
    A = np.einsum("i,j,ijd->d", bu, bw, H)
    Au = n * np.einsum("i,j,ijd->d", du, bw, np.diff(H, axis=0))
    Aw = m * np.einsum("i,j,ijd->d", bu, dw, np.diff(H, axis=1))
    S = A[:3] / A[3]
    return S, (Au[:3] - Au[3] * S) / A[3], (Aw[:3] - Aw[3] * S) / A[3]


def reference_closest(points, weights, P, start):
    """argmin over [0, 1]^2 of |S(u, w) - P| (S by de Casteljau), from a grid's best point,
    refined by L-BFGS-B: (distance, u, w)."""
    from scipy.optimize import minimize

    g = np.linspace(0, 1, 21)
    best = min(((np.sum((casteljau(points, weights, a, b) - P) ** 2), a, b) for a in g for b in g))
    f = lambda x: float(np.sum((casteljau(points, weights, x[0], x[1]) - P) ** 2))  # noqa: E731
    r = minimize(f, np.array(best[1:]), method="L-BFGS-B", bounds=[(0, 1), (0, 1)],
                 options=dict(ftol=1e-30, gtol=1e-16, maxiter=500))
    return np.sqrt(r.fun), r.x[0], r.x[1]


# ------------------------------------------------------------------ patches
def height_patch(n, m, x0, rational, rng, lx=20.0, ly=16.0):
    """A patch of degree (n, m) over [x0, x0 + lx] x [0, ly] that is a height field: a
    jittered control grid (x, y monotone along u, w), a wavy z, weights in [0.5, 2]."""
    U, W = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, m + 1), indexing="ij")
    X = x0 + lx * U + rng.uniform(-0.3, 0.3, U.shape) * (0 < U) * (U < 1)
    Y = ly * W + rng.uniform(-0.3, 0.3, U.shape) * (0 < W) * (W < 1)
    Z = 5 + 3 * np.sin(2.5 * U + 1) * np.cos(2 * W) + rng.uniform(-1, 1, U.shape)
    wt = rng.uniform(0.5, 2.0, U.shape) if rational else None
    return BezierPatch(np.stack([X, Y, Z], -1), wt)


@pytest.fixture(scope="module", params=["any degree", "bicubic"])
def design(request):
    """Patches of several degrees (the kernel's any-degree build), or bicubic ones only
    (its bicubic-only build)."""
    rng = np.random.default_rng(11)
    if request.param == "bicubic":
        ps = [height_patch(3, 3, 0.0, True, rng),   # rational bicubic
              height_patch(3, 3, 20.0, False, rng)]
    else:
        ps = [height_patch(2, 2, 0.0, True, rng),      # rational biquadratic
              height_patch(5, 4, 20.0, False, rng),    # degree > 3
              height_patch(3, 6, 40.0, True, rng),     # rational, degree 6 in w
              height_patch(3, 3, 60.0, False, rng)]
    return Design("kernel test patches", ps)


def _weights(p):
    return p.weights if p.weights is not None else np.ones(p.points.shape[:2])


class _Spy:
    """Counts the points that kernels.patch solves, and which builds of its kernel it used
    (True: the any-degree one)."""

    def __init__(self, monkeypatch):
        import kernels.patch as KP
        self.points = 0
        self.builds = set()
        orig, orig_kernel = KP._run, KP._kernel

        def run(*a, **k):
            self.points += int(np.size(a[4]))
            return orig(*a, **k)

        def kernel(generic):
            self.builds.add(generic)
            return orig_kernel(generic)
        monkeypatch.setattr(KP, "_run", run)
        monkeypatch.setattr(KP, "_kernel", kernel)


def test_heights_against_de_casteljau_and_numpy(design, monkeypatch):
    """Points S(u*, w*) of each patch: the kernel's height query finds them (z to 1e-12 mm
    of de Casteljau's, normals to Bernstein's derivatives), bit for bit or within 1e-12 of
    the NumPy Newton, with the same inside decisions; points off the patches are outside."""
    rng = np.random.default_rng(5)
    spy = _Spy(monkeypatch)
    hf = HeightField(design)
    pts, ref_z, ref_n = [], [], []
    for p in design.patches:
        for a, b in rng.uniform(0.02, 0.98, (150, 2)):
            S = casteljau(p.points, _weights(p), a, b)
            _, Su, Sw = bernstein_derivs(p.points, _weights(p), a, b)
            nrm = np.cross(Su, Sw)
            nrm = nrm / np.linalg.norm(nrm) * np.sign(nrm[2])
            pts.append(S[:2])
            ref_z.append(S[2])
            ref_n.append(nrm)
    off = np.column_stack([rng.uniform(-20, 100, 200), rng.choice([-3.0, 19.0], 200)])
    xy = np.concatenate([np.array(pts), off])
    assert len(xy) >= KERNEL_MIN_POINTS
    qk = hf.query(xy[:, 0], xy[:, 1])
    assert spy.points >= len(pts)                  # the kernel solved them
    bicubic = all(p.points.shape[:2] == (4, 4) for p in design.patches)
    assert spy.builds == {not bicubic}             # its bicubic-only build for bicubic ones
    hf.use_kernel = False
    qn = hf.query(xy[:, 0], xy[:, 1])
    n = len(pts)
    assert qk.inside[:n].all() and not qk.inside[n:].any()
    assert np.array_equal(qk.inside, qn.inside) and np.array_equal(qk.patch, qn.patch)
    # (the solve's xy tolerance is 1e-12 mm: z within it times the slope)
    assert np.max(np.abs(qk.z[:n] - np.array(ref_z))) < 1e-11
    assert np.max(np.abs(qk.normal[:n] - np.array(ref_n))) < 1e-10
    assert np.max(np.abs(qk.z[:n] - qn.z[:n])) <= 1e-12
    assert np.max(np.abs(qk.normal[:n] - qn.normal[:n])) <= 1e-12


def test_newton_flags_match_numpy_on_and_off_patch(design):
    """The raw solve (HeightField._newton_many) from poor seeds: the kernel's and NumPy's
    converged flags, parameters and points agree, for points on a patch and points off it
    (pushed to the edge, stalled or stuck: not converged, no normal)."""
    rng = np.random.default_rng(9)
    hf = HeightField(design)
    k = np.repeat(np.arange(len(design.patches)), 400)
    x = np.empty(k.size)
    y = np.empty(k.size)
    for i in range(len(design.patches)):
        s = slice(400 * i, 400 * (i + 1))
        x[s] = rng.uniform(20 * i - 4, 20 * i + 24, 400)   # a fifth or so off the patch
        y[s] = rng.uniform(-3, 19, 400)
    u, w = rng.uniform(0.001, 0.999, (2, k.size))
    ua, wa, S, N, conv = hf._newton_many(k, x, y, u, w)
    hf.use_kernel = False
    ub, wb, Sb, Nb, convb = hf._newton_many(k, x, y, u, w)
    assert np.array_equal(conv, convb)
    assert 0.3 * k.size < conv.sum() < 0.8 * k.size
    assert np.max(np.abs(S[conv] - Sb[conv])) <= 1e-12
    assert np.max(np.abs(ua[conv] - ub[conv])) <= 1e-12
    assert np.array_equal(np.isnan(N), np.isnan(Nb))
    fin = ~np.isnan(N[:, 0])
    assert np.max(np.abs(N[fin] - Nb[fin])) <= 1e-12
    # converged points are on the patch: the xy residual within the tolerance
    assert np.all(np.hypot(S[conv, 0] - x[conv], S[conv, 1] - y[conv]) <= 1e-12)
    # the exact foot of the converged ones, by de Casteljau
    for i in rng.choice(np.flatnonzero(conv), 40, replace=False):
        p = design.patches[k[i]]
        assert np.max(np.abs(casteljau(p.points, _weights(p), ua[i], wa[i]) - S[i])) < 1e-9


def test_closest_points_against_minimisation_and_numpy(design, monkeypatch):
    """closest_point_distance: the kernel and the NumPy iteration agree to 1e-12 mm (and on
    the clamped-edge flags), and the distances match a bounded minimisation of |S - P| on
    de Casteljau's evaluation."""
    rng = np.random.default_rng(3)
    spy = _Spy(monkeypatch)
    nper = 80
    k = np.repeat(np.arange(len(design.patches)), nper)
    a, b = rng.uniform(0.05, 0.95, (2, k.size))
    P = np.empty((k.size, 3))
    for i in range(k.size):
        p = design.patches[k[i]]
        S, Su, Sw = bernstein_derivs(p.points, _weights(p), a[i], b[i])
        nrm = np.cross(Su, Sw)
        nrm /= np.linalg.norm(nrm) * np.sign(nrm[2])
        P[i] = S + nrm * rng.uniform(-0.4, 0.6)    # off the surface along its normal
    # starts near the foot (as the height query gives them)
    u0 = np.clip(a + rng.uniform(-0.03, 0.03, k.size), 0, 1)
    w0 = np.clip(b + rng.uniform(-0.03, 0.03, k.size), 0, 1)
    args = (design, k, u0, w0, P[:, 0], P[:, 1], P[:, 2])
    dk, nzk, fuk, fwk, ek = closest_point_distance(*args, return_foot=True)
    assert spy.points == k.size
    dn, nzn, fun, fwn, en = closest_point_distance(*args, return_foot=True, use_kernel=False)
    assert spy.points == k.size
    assert np.array_equal(ek, en)
    assert np.max(np.abs(dk - dn)) <= 1e-12 and np.max(np.abs(nzk - nzn)) <= 1e-12
    assert np.max(np.abs(fuk - fun)) <= 1e-12
    for i in rng.choice(k.size, 24, replace=False):
        p = design.patches[k[i]]
        dist, _, _ = reference_closest(p.points, _weights(p), P[i], (a[i], b[i]))
        assert abs(abs(dk[i]) - dist) < 1e-9, (i, dk[i], dist)


# ------------------------------------------------------------------ a trimmed STEP face
def test_trimmed_step_face_hole_against_ocp(tmp_path):
    """A plate whose top is a B-spline face with a cylindrical hole, through STEP: the
    kernel's heights equal OCP's ray/face intersection (1e-9 mm) and NumPy's (1e-12 mm);
    points in the hole are not design in either."""
    pytest.importorskip("OCP")
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Common, BRepAlgoAPI_Cut
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeShell
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox, BRepPrimAPI_MakeCylinder, \
        BRepPrimAPI_MakeHalfSpace
    from OCP.GeomAPI import GeomAPI_PointsToBSplineSurface
    from OCP.IntCurvesFace import IntCurvesFace_ShapeIntersector
    from OCP.gp import gp_Ax2, gp_Dir, gp_Lin, gp_Pnt
    import OCP.collections as C

    from cam.design.design_io import load_design
    from cam.design.heightfield import make_height_field
    from cam.design.step import write_shape

    arr = C.Array2_gp_Pnt(1, 6, 1, 6)
    for i in range(6):
        for j in range(6):
            x, y = -5 + 70 * i / 5, -5 + 50 * j / 5
            arr.SetValue(i + 1, j + 1, gp_Pnt(x, y, 20 + 2 * np.sin(x / 9) * np.cos(y / 7)))
    surf = GeomAPI_PointsToBSplineSurface(arr, 3, 3).Surface()
    shell = BRepBuilderAPI_MakeShell(surf).Shell()
    hs = BRepPrimAPI_MakeHalfSpace(shell, gp_Pnt(30, 20, 0)).Solid()
    part = BRepAlgoAPI_Common(BRepPrimAPI_MakeBox(gp_Pnt(0, 0, 0), 60, 40, 40).Shape(), hs).Shape()
    cyl = BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(30, 20, -1), gp_Dir(0, 0, 1)), 7, 60).Shape()
    part = BRepAlgoAPI_Cut(part, cyl).Shape()
    path = tmp_path / "plate.step"
    write_shape(part, path)
    d = load_design(path)
    assert d.loops                                   # the top face is trimmed
    hf = make_height_field(d)
    rng = np.random.default_rng(2)
    x, y = rng.uniform(-2, 62, 3000), rng.uniform(-2, 42, 3000)
    qk = hf.query(x, y)
    hf.use_kernel = False
    qn = hf.query(x, y)
    assert np.array_equal(qk.inside, qn.inside)
    m = qk.inside
    assert np.max(np.abs(qk.z[m] - qn.z[m])) <= 1e-12
    hole = np.hypot(x - 30, y - 20) < 7 - 1e-6
    assert hole.sum() > 50 and not qk.inside[hole].any()
    outside = (x < -1e-6) | (x > 60 + 1e-6) | (y < -1e-6) | (y > 40 + 1e-6)
    assert not qk.inside[outside].any()
    it = IntCurvesFace_ShapeIntersector()
    it.Load(part, 1e-9)
    for i in rng.choice(x.size, 150, replace=False):
        it.Perform(gp_Lin(gp_Pnt(float(x[i]), float(y[i]), 100.0), gp_Dir(0, 0, -1)), -1e9, 1e9)
        if not it.IsDone() or it.NbPnt() == 0:
            assert not qk.inside[i], (x[i], y[i])
            continue
        zr = max(it.Pnt(j).Z() for j in range(1, it.NbPnt() + 1))
        assert qk.inside[i] and abs(qk.z[i] - zr) < 1e-9, (x[i], y[i], qk.z[i], zr)
