"""DESIGN.md scallop / step formulas: inverses, limits, and a brute-force geometric check."""
import numpy as np
import pytest

from cam.plan import scallop_formulas as sf


def test_flat_roundtrip():
    R, h = 2.5, 0.06
    s = sf.side_step_flat(R, h)
    assert s == pytest.approx(2 * np.sqrt(2 * R * h - h * h))
    assert sf.scallop_height_flat(R, s) == pytest.approx(h, rel=1e-12)
    assert sf.side_step(R, h, 0.0) == pytest.approx(s)


@pytest.mark.parametrize("rho", [3.0, 10.0, 50.0])
def test_convex_concave_roundtrip_and_limits(rho):
    R, h = 2.5, 0.02
    sv = sf.side_step_convex(R, rho, h)
    sc = sf.side_step_concave(R, rho, h)
    assert sf.scallop_height_convex(R, rho, sv) == pytest.approx(h, rel=1e-9)
    assert sf.scallop_height_concave(R, rho, sc) == pytest.approx(h, rel=1e-9)
    # the arc step between contacts: smaller on convex, larger on concave ground
    assert sv < sf.side_step_flat(R, h) < sc  # arc step: convex tighter, concave looser
    # signed dispatch
    assert sf.side_step(R, h, 1 / rho) == pytest.approx(sv)
    assert sf.side_step(R, h, -1 / rho) == pytest.approx(sc)
    assert sf.scallop_height(R, sv, 1 / rho) == pytest.approx(h, rel=1e-9)
    # the approximation is close for small h
    assert sf.side_step_approx(R, h, rho, True) == pytest.approx(sv, rel=0.02)
    assert sf.side_step_approx(R, h, rho, False) == pytest.approx(sc, rel=0.02)
    # large radius tends to flat
    assert sf.side_step(R, h, 1e-7) == pytest.approx(sf.side_step_flat(R, h), rel=1e-5)


def test_concave_too_tight_is_nan():
    assert np.isnan(sf.side_step_concave(2.5, 2.0, 0.01))


@pytest.mark.parametrize("kappa", [1 / 8.0, -1 / 8.0])
def test_brute_force_circle(kappa):
    """Two balls touching a circle at arc distance s: cusp distance from the circle equals h."""
    R, h = 2.5, 0.03
    rho = 1 / abs(kappa)
    s = sf.side_step(R, h, kappa)
    t = s / (2 * rho)
    sign = 1 if kappa > 0 else -1
    # circle centred at origin, contact points at angles +-t; ball centres offset by R outward
    # (convex) / inward (concave, tool inside the bowl)
    cs = [(rho + sign * R) * np.array([np.sin(a), np.cos(a)]) for a in (-t, t)]
    # cusp: on the bisector (x = 0), distance R from both centres, nearest the circle
    y = cs[1][1] + sign * np.sqrt(R * R - cs[1][0] ** 2) * (-1)
    assert abs(abs(y) - rho) == pytest.approx(h, rel=1e-9)


def test_forward_step():
    rho, d = 5.0, 0.01
    L = sf.forward_step(rho, d)
    assert sf.chord_deviation(rho, L) == pytest.approx(d, rel=1e-9)
    assert np.isinf(sf.forward_step(np.inf, d))


def test_effective_radius_and_torus_curvature():
    R, r = 5.0, 1.0
    th = np.radians(30)
    assert sf.effective_radius(R, r, th) == pytest.approx(4 / 0.5 + 1)
    # ball: 1/R in every direction
    assert sf.cutter_normal_curvature(R, R, th, 0.3) == pytest.approx(1 / R)
    # along the tube 1/r, horizontal 1/R_eff
    assert sf.cutter_normal_curvature(R, r, th, 0.0) == pytest.approx(1 / r)
    assert sf.cutter_normal_curvature(R, r, th, np.pi / 2) == pytest.approx(1 / 9.0)
    # brute force: horizontal section of the torus through its contact point at tilt th
    phi = th  # contact on the tube where the normal is tilted th
    rc = (R - r) + r * np.sin(phi)  # distance of contact from the axis
    # the horizontal circle of radius rc has normal curvature rc^-1 * sin(phi) (Meusnier)
    assert 1 / (np.sin(phi) / rc) == pytest.approx(sf.effective_radius(R, r, th))


def test_staircase():
    assert sf.staircase_side_step(0.01, 0.5, 1.0) == pytest.approx(0.02)
