"""Bezier patch evaluation against independent references (de Casteljau, the thesis's matrix
forms eq. 3-11 / 3-17, finite differences, brute-force bounds)."""
import numpy as np
import pytest

from cam.design.bezier import BezierPatch, Design, bernstein
from cam.design.design_io import load_design
from conftest import ROOT

CASE = ROOT / "data" / "designs" / "case_study_corrected.json"


def casteljau_curve(P, t):
    """Plain de Casteljau on a list of points (any dimension)."""
    P = [np.array(p, dtype=float) for p in P]
    while len(P) > 1:
        P = [(1 - t) * a + t * b for a, b in zip(P[:-1], P[1:])]
    return P[0]


def casteljau_patch(P, W, u, w):
    """Independent tensor-product de Casteljau, rational via homogeneous coordinates."""
    n1, m1 = P.shape[:2]
    H = np.concatenate([P * W[..., None], W[..., None]], axis=2)
    rows = [casteljau_curve([H[i, j] for j in range(m1)], w) for i in range(n1)]
    h = casteljau_curve(rows, u)
    return h[:3] / h[3]


@pytest.mark.parametrize("n,m,rational", [(3, 3, False), (1, 4, False), (5, 2, True), (2, 2, True), (4, 3, True)])
def test_evaluate_matches_de_casteljau(n, m, rational):
    rng = np.random.default_rng(n * 10 + m)
    P = rng.uniform(-20, 20, (n + 1, m + 1, 3))
    W = rng.uniform(0.3, 3.0, (n + 1, m + 1)) if rational else np.ones((n + 1, m + 1))
    patch = BezierPatch(P, W if rational else None)
    u = np.concatenate([[0.0, 1.0, 0.0, 1.0], rng.random(60)])
    w = np.concatenate([[0.0, 0.0, 1.0, 1.0], rng.random(60)])
    S = patch.evaluate(u, w, order=0).S
    ref = np.array([casteljau_patch(P, W, a, b) for a, b in zip(u, w)])
    assert np.max(np.abs(S - ref)) < 1e-12


def test_bernstein_partition_of_unity_and_derivative_sums():
    t = np.linspace(0, 1, 11)
    for n in range(1, 8):
        B, dB, ddB = bernstein(n, t, 2)
        assert np.allclose(B.sum(1), 1.0, atol=1e-14)
        assert np.allclose(dB.sum(1), 0.0, atol=1e-12)
        assert np.allclose(ddB.sum(1), 0.0, atol=1e-10)


MB = np.array([[-1, 3, -3, 1], [3, -6, 3, 0], [-3, 3, 0, 0], [1, 0, 0, 0]], dtype=float)  # eq. 3-11


def test_cubic_curve_matches_thesis_matrix_form_3_11():
    rng = np.random.default_rng(7)
    P = rng.uniform(-5, 5, (4, 3))
    # a curve as a degree (3, 1) patch with equal columns
    patch = BezierPatch(np.stack([P, P], axis=1))
    for u in rng.random(20):
        ref = np.array([u ** 3, u ** 2, u, 1.0]) @ MB @ P  # P(u) = U M_B P
        assert np.max(np.abs(patch.evaluate(np.array([u]), np.array([0.3]), 0).S[0] - ref)) < 1e-12


def test_bicubic_patch_matches_thesis_matrix_form_3_17():
    d = load_design(CASE)
    P = d.patches[0].points
    rng = np.random.default_rng(3)
    u, w = rng.random(50), rng.random(50)
    S = d.patches[0].evaluate(u, w, order=0).S
    for k in range(50):
        V = np.array([u[k] ** 3, u[k] ** 2, u[k], 1.0])
        Wv = np.array([w[k] ** 3, w[k] ** 2, w[k], 1.0])
        ref = np.array([V @ MB @ P[:, :, c] @ MB.T @ Wv for c in range(3)])  # V M_B P M_B^T W^T
        assert np.max(np.abs(S[k] - ref)) < 1e-12


@pytest.mark.parametrize("rational", [False, True])
def test_derivatives_match_finite_differences(rational):
    rng = np.random.default_rng(11 + rational)
    P = rng.uniform(-10, 10, (4, 3, 3))
    W = rng.uniform(0.5, 2.0, (4, 3)) if rational else None
    patch = BezierPatch(P, W)
    u = rng.uniform(0.05, 0.95, 40)
    w = rng.uniform(0.05, 0.95, 40)
    d = patch.evaluate(u, w, order=2)
    h = 1e-5

    def S(a, b):
        return patch.evaluate(a, b, order=0).S

    fu = (S(u + h, w) - S(u - h, w)) / (2 * h)
    fw = (S(u, w + h) - S(u, w - h)) / (2 * h)
    h2 = 1e-4
    fuu = (S(u + h2, w) - 2 * S(u, w) + S(u - h2, w)) / h2 ** 2
    fww = (S(u, w + h2) - 2 * S(u, w) + S(u, w - h2)) / h2 ** 2
    fuw = (S(u + h2, w + h2) - S(u + h2, w - h2) - S(u - h2, w + h2) + S(u - h2, w - h2)) / (4 * h2 ** 2)
    scale = np.max(np.abs(P))
    assert np.max(np.abs(d.Su - fu)) < 1e-7 * scale
    assert np.max(np.abs(d.Sw - fw)) < 1e-7 * scale
    for a, b in ((d.Suu, fuu), (d.Suw, fuw), (d.Sww, fww)):
        assert np.max(np.abs(a - b)) < 1e-4 * scale


def test_order_and_shapes():
    p = load_design(CASE).patches[0]
    u = np.random.default_rng(0).random((5, 7))
    d = p.evaluate(u, u.T.T, order=1)
    assert d.S.shape == (5, 7, 3) and d.Su.shape == (5, 7, 3) and d.Suu is None
    d0 = p.evaluate(u, u, order=0)
    assert d0.Su is None
    assert p.degree == (3, 3) and not p.rational


def test_bounds_are_surface_bounds_not_hull():
    d = load_design(CASE)
    U, W = np.meshgrid(np.linspace(0, 1, 801), np.linspace(0, 1, 801), indexing="ij")
    S = d.patches[0].evaluate(U, W, order=0).S.reshape(-1, 3)
    b = d.bounds
    assert np.all(b[0] <= S.min(0) + 1e-12) and np.all(b[1] >= S.max(0) - 1e-12)
    assert np.allclose(b, [S.min(0), S.max(0)], atol=1e-5)
    assert b[1, 2] == pytest.approx(15.0, abs=1e-9)  # hull would say 20
    assert d.hull_bounds()[1, 2] == 20.0
    # multi-patch evaluate groups by patch
    d2 = Design("two", [d.patches[0], d.patches[0]])
    e = d2.evaluate(np.array([0, 1, 1]), np.array([0.2, 0.2, 0.7]), np.array([0.4, 0.4, 0.1]), order=0)
    assert np.allclose(e.S[0], e.S[1])
