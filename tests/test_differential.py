"""Normals, principal curvatures and their signs against closed forms and brute force."""
import math

import numpy as np
import pytest

from cam.design.bezier import BezierPatch, Design
from cam.design.design_io import load_design
from cam.design.differential import (CONCAVE, CONVEX, SADDLE, analyze_design, find_creases,
                              surface_properties)
from conftest import ROOT

DESIGNS = ROOT / "data" / "designs"
S2 = math.sqrt(0.5)


def quadric_patch(a, b, half=1.0):
    """z = a x^2 + b y^2 on [-half, half]^2 exactly, as a biquadratic Bezier patch."""
    t = np.array([-half, 0.0, half])
    zc = np.array([half * half, -half * half, half * half])  # controls of x^2 on [-h, h]
    P = np.empty((3, 3, 3))
    P[..., 0] = t[:, None]
    P[..., 1] = t[None, :]
    P[..., 2] = a * zc[:, None] + b * zc[None, :]
    return BezierPatch(P)


def props(patch, u, w):
    return surface_properties(patch.evaluate(np.asarray(u, float), np.asarray(w, float), order=2))


def test_sign_convention_dome_bowl_saddle():
    # dome z = -x^2 - y^2: convex seen from +Z, k = +2 at the apex
    p = props(quadric_patch(-1, -1), [0.5], [0.5])
    assert p.k1[0] == pytest.approx(2.0, abs=1e-12) and p.k2[0] == pytest.approx(2.0, abs=1e-12)
    assert p.classification()[0] == CONVEX and p.mean[0] > 0
    assert np.allclose(p.normal[0], [0, 0, 1])
    # bowl z = x^2 + y^2: concave, k = -2
    p = props(quadric_patch(1, 1), [0.5], [0.5])
    assert p.k1[0] == pytest.approx(-2.0, abs=1e-12) and p.classification()[0] == CONCAVE
    # saddle z = x^2 - 3 y^2: k1 = +6 along y (ridge direction convex), k2 = -2 along x
    p = props(quadric_patch(1, -3), [0.5], [0.5])
    assert p.k1[0] == pytest.approx(6.0, abs=1e-12) and p.k2[0] == pytest.approx(-2.0, abs=1e-12)
    assert abs(p.dir1[0] @ [0, 1, 0]) == pytest.approx(1.0, abs=1e-12)
    assert abs(p.dir2[0] @ [1, 0, 0]) == pytest.approx(1.0, abs=1e-12)
    assert p.gaussian[0] == pytest.approx(-12.0) and p.classification()[0] == SADDLE
    # normals point to +Z whatever the parameter orientation (swap u and w)
    q = quadric_patch(-1, -1)
    q2 = BezierPatch(np.swapaxes(q.points, 0, 1))
    rng = np.random.default_rng(0)
    u, w = rng.random(20), rng.random(20)
    a, b = props(q, u, w), props(q2, w, u)
    assert np.all(a.normal[:, 2] > 0) and np.allclose(a.normal, b.normal, atol=1e-14)
    assert np.allclose(a.k1, b.k1, atol=1e-12)


def paraboloid_off_apex_reference(a, x, y):
    """Closed-form principal curvatures of the graph z = a (x^2 + y^2), signed + convex."""
    # graph z = f(x, y): K = det(Hess f) / (1+|grad|^2)^2, H_up = div-form; upward normal
    fx, fy, fxx, fyy = 2 * a * x, 2 * a * y, 2 * a, 2 * a
    g = 1 + fx * fx + fy * fy
    K = fxx * fyy / g ** 2
    H_up = ((1 + fy * fy) * fxx + (1 + fx * fx) * fyy) / (2 * g ** 1.5)  # + for a bowl
    d = math.sqrt(max(H_up * H_up - K, 0.0))
    # our sign: positive convex seen from +Z -> negate
    return sorted([-(H_up + d), -(H_up - d)], reverse=True)


def test_principal_curvatures_off_axis_closed_form():
    p = quadric_patch(-0.3, -0.3, half=2.0)
    for (u, w) in [(0.1, 0.2), (0.8, 0.35), (0.95, 0.95)]:
        pr = props(p, [u], [w])
        x, y = pr.normal, None
        S = p.evaluate(np.array([u]), np.array([w]), 0).S[0]
        k1, k2 = paraboloid_off_apex_reference(-0.3, S[0], S[1])
        assert pr.k1[0] == pytest.approx(k1, abs=1e-12) and pr.k2[0] == pytest.approx(k2, abs=1e-12)
        assert pr.mean[0] == pytest.approx((k1 + k2) / 2, abs=1e-12)


def rational_cylinder(rho, length, upper):
    """Half cylinder of radius rho along x, two exact rational quadratic quarter arcs."""
    s = 1.0 if upper else -1.0
    arcs = [([(rho, 0), (rho, s * rho), (0, s * rho)]), ([(0, s * rho), (-rho, s * rho), (-rho, 0)])]
    patches = []
    for arc in arcs:
        P = np.empty((2, 3, 3))
        for i, x in enumerate((0.0, length)):
            for j, (y, z) in enumerate(arc):
                P[i, j] = (x, y, z)
        patches.append(BezierPatch(P, np.array([[1, S2, 1], [1, S2, 1]])))
    return Design("cylinder", patches)


@pytest.mark.parametrize("upper", [True, False])
def test_rational_cylinder_curvature_is_exactly_one_over_rho(upper):
    rho = 7.0
    d = rational_cylinder(rho, 10.0, upper)
    rng = np.random.default_rng(5)
    for p in d.patches:
        u, w = rng.random(200), rng.uniform(0.01, 0.99, 200)
        e = p.evaluate(u, w, order=2)
        # points are on the circle
        assert np.max(np.abs(np.hypot(e.S[:, 1], e.S[:, 2]) - rho)) < 1e-12
        pr = surface_properties(e)
        if upper:   # convex dome seen from +Z
            assert np.max(np.abs(pr.k1 - 1 / rho)) < 1e-12 and np.max(np.abs(pr.k2)) < 1e-12
            assert np.all(pr.classification() == CONVEX)
            along = pr.dir2
        else:       # concave trough
            assert np.max(np.abs(pr.k2 + 1 / rho)) < 1e-12 and np.max(np.abs(pr.k1)) < 1e-12
            assert np.all(pr.classification() == CONCAVE)
            along = pr.dir1
        # the zero-curvature direction is the axis
        assert np.max(1 - np.abs(along[:, 0])) < 1e-10
        assert np.all(pr.normal[:, 2] >= 0)


@pytest.mark.parametrize("deg", [3, 5])
def test_polynomial_sphere_fit_curvature_within_fit_error(deg):
    """Least-squares degree-(deg, deg) fit of a spherical cap (rho = 10 mm, +-20 deg).

    The fit error e = max | |S| - rho | is measured on a dense grid. The curvature of the fit
    must be 1/rho (convex) within the error e allows: by Markov's inequality a degree-n
    polynomial deviation of amplitude e on [-h, h] has second derivative <= n^2 (n^2-1)/3 e/h^2;
    we allow twice that (two parameter directions), h = the cap's half-width. Higher degree:
    smaller e and proportionally smaller curvature error.
    """
    from cam.design.bezier import bernstein

    rho, half = 10.0, math.radians(20)
    a = np.linspace(-half, half, 41)
    A, Bg = np.meshgrid(a, a, indexing="ij")
    X, Y = rho * np.sin(A), rho * np.sin(Bg)
    Z = np.sqrt(rho ** 2 - X ** 2 - Y ** 2)
    Bt = bernstein(deg, (a + half) / (2 * half))[0]
    M = np.kron(Bt, Bt)
    P = np.linalg.lstsq(M, np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1), rcond=None)[0]
    patch = BezierPatch(P.reshape(deg + 1, deg + 1, 3))
    U, W = np.meshgrid(np.linspace(0, 1, 81), np.linspace(0, 1, 81), indexing="ij")
    e = patch.evaluate(U, W, order=2)
    fit_err = np.max(np.abs(np.linalg.norm(e.S, axis=-1) - rho))
    assert fit_err < (2e-3 if deg == 3 else 2e-5)
    pr = surface_properties(e)
    h = rho * math.sin(half)
    bound = 2 * deg ** 2 * (deg ** 2 - 1) / 3 * fit_err / h ** 2
    assert np.max(np.abs(pr.k1 - 1 / rho)) <= bound
    assert np.max(np.abs(pr.k2 - 1 / rho)) <= bound
    assert np.all(pr.classification() == CONVEX)


def test_printed_case_study_degenerate_corner_reported_not_nan():
    d = load_design(DESIGNS / "case_study_printed.json")
    e = d.patches[0].evaluate(np.array([1.0, 0.5]), np.array([1.0, 0.5]), order=2)
    pr = surface_properties(e)
    assert pr.degenerate.tolist() == [True, False]
    assert np.all(np.isfinite(pr.normal[0])) and abs(np.linalg.norm(pr.normal[0]) - 1) < 1e-12
    assert pr.normal[0, 2] >= 0
    assert np.isnan(pr.k1[0]) and pr.classification()[0] == 4  # flagged DEGENERATE
    a = analyze_design(d, grid=33)
    assert a["degenerate_count"] >= 1
    pt = a["degenerate_points"][0]
    assert (pt["u"], pt["w"]) == (1.0, 1.0) and np.allclose(pt["xyz"], [27.5, 6.5, 0])
    assert a["extremes_exclude_degenerate_neighbourhood"]
    assert np.isfinite(a["min_radius_of_curvature_mm"])
    assert analyze_design(load_design(DESIGNS / "case_study_corrected.json"), grid=33)["degenerate_count"] == 0


def test_corrected_case_study_min_radius_vs_brute_force():
    """Independent: positions from the thesis matrix form (eq. 3-17, valid slightly outside
    [0,1] too), derivatives by central differences, curvature by the classical formulas, on a
    dense grid; compared with analyze_design (grid + local refinement)."""
    d = load_design(DESIGNS / "case_study_corrected.json")
    P = d.patches[0].points
    MB = np.array([[-1, 3, -3, 1], [3, -6, 3, 0], [-3, 3, 0, 0], [1, 0, 0, 0]], float)
    C = [MB @ P[:, :, c] @ MB.T for c in range(3)]

    def S(u, w):
        U = np.stack([u ** 3, u ** 2, u, np.ones_like(u)], -1)
        W = np.stack([w ** 3, w ** 2, w, np.ones_like(w)], -1)
        return np.stack([np.einsum("...i,ij,...j->...", U, c, W) for c in C], -1)

    g = np.linspace(0, 1, 241)
    u, w = np.meshgrid(g, g, indexing="ij")
    h = 1e-4
    Su = (S(u + h, w) - S(u - h, w)) / (2 * h)
    Sw = (S(u, w + h) - S(u, w - h)) / (2 * h)
    Suu = (S(u + h, w) - 2 * S(u, w) + S(u - h, w)) / h ** 2
    Sww = (S(u, w + h) - 2 * S(u, w) + S(u, w - h)) / h ** 2
    Suw = (S(u + h, w + h) - S(u + h, w - h) - S(u - h, w + h) + S(u - h, w - h)) / (4 * h * h)
    n = np.cross(Su, Sw)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    E, F, G = (Su * Su).sum(-1), (Su * Sw).sum(-1), (Sw * Sw).sum(-1)
    L, M, N = (Suu * n).sum(-1), (Suw * n).sum(-1), (Sww * n).sum(-1)
    K = (L * N - M * M) / (E * G - F * F)
    H = (E * N - 2 * F * M + G * L) / (2 * (E * G - F * F))
    kmax = np.max(np.abs(H) + np.sqrt(np.maximum(H * H - K, 0)))
    a = analyze_design(d)
    assert a["min_radius_of_curvature_mm"] == pytest.approx(1 / kmax, rel=1e-5)
    # and the closed form: the u = 0 section is the cubic (3.75,0),(3.75,20),(23.75,20),(23.75,0)
    # in xz, whose curvature at t = 1/2 is |z''| / x'^2 = 120 / 30^2 -> radius 7.5 mm
    assert a["min_radius_of_curvature_mm"] == pytest.approx(7.5, abs=1e-9)
    assert a["min_concave_radius_mm"] > a["min_radius_of_curvature_mm"]


def test_area_fractions_and_die_classification():
    d = rational_cylinder(5.0, 10.0, upper=False)
    a = analyze_design(d, grid=21)
    assert a["area_fractions"]["concave"] == pytest.approx(1.0)
    assert a["area_mm2"] == pytest.approx(math.pi * 5 * 10, rel=1e-3)
    assert a["min_concave_radius_mm"] == pytest.approx(5.0, rel=1e-9)
    assert a["min_radius_of_curvature_mm"] == pytest.approx(5.0, rel=1e-9)
    up = analyze_design(rational_cylinder(5.0, 10.0, upper=True), grid=21)
    assert up["min_concave_radius_mm"] is None and up["area_fractions"]["convex"] == pytest.approx(1.0)


def test_compound_die_creases_found():
    cr = find_creases(load_design(DESIGNS / "compound_crhs_die.json"))
    xs = sorted({round(c["xyz"][0], 6) for c in cr})
    assert xs == [4.0, 8.0]  # the ACRHS/UCRHS and UCRHS/DCRHS zone boundaries
    kinds = {round(c["xyz"][0]): c["kind"] for c in cr}
    assert kinds == {4: "convex", 8: "concave"}
    assert find_creases(load_design(DESIGNS / "cubic_bezier_die.json")) == []
