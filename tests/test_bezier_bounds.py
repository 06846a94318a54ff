"""Design.bounds (cam.design.bezier._exact_bounds, branch and bound on the Bernstein nets)
against closed-form extremes of patches built here, and against dense sampling."""
from math import comb

import numpy as np
import pytest

from cam.design.bezier import BezierPatch, Design

#: the documented contract (Design.bounds): at most 1e-15 of the extreme's magnitude (at
#: least 1 mm) outside the surface's extremes, never inside
RTOL = 1e-15


def power_to_bernstein(a, n):
    """Bernstein coefficients (degree n) of sum_k a_k t^k: b_i = sum_k C(i, k) / C(n, k) a_k."""
    a = list(a) + [0.0] * (n + 1 - len(a))
    return np.array([sum(comb(i, k) / comb(n, k) * a[k] for k in range(i + 1)) for i in range(n + 1)])


def tensor_net(fu, fw, n, m):
    """Net of the separable sum f(u) + g(w) (power coefficients fu, fw) at degree (n, m)."""
    return power_to_bernstein(fu, n)[:, None] + power_to_bernstein(fw, m)[None, :]


def poly_patch(z_u, z_w, n=3, m=3):
    """x = 10 u + 2 w, y = -3 u + 8 w (affine: extremes at corners), z = f(u) + g(w)."""
    x = tensor_net([0, 10], [0, 2], n, m)
    y = tensor_net([0, -3], [0, 8], n, m)
    z = tensor_net(z_u, z_w, n, m)
    return BezierPatch(np.stack([x, y, z], -1))


def affine_xy_bounds():
    c = np.array([[0, 0], [10, -3], [2, 8], [12, 5]], float)   # corners (u, w) = 00 10 01 11
    return c.min(0), c.max(0)


def arc(a0, a1):
    """Rational quadratic arc of the unit circle from angle a0 to a1 (< pi): points, weights."""
    h = 0.5 * (a1 - a0)
    mid = 0.5 * (a0 + a1)
    P = np.array([[np.cos(a0), np.sin(a0)], [np.cos(mid) / np.cos(h), np.sin(mid) / np.cos(h)],
                  [np.cos(a1), np.sin(a1)]])
    return P, np.array([1.0, np.cos(h), 1.0])


def torus_patch(R0, r, phi0, phi1, th0, th1):
    """Surface of revolution about z of the circle (R0 + r sin phi, r cos phi): the profile arc
    phi in [phi0, phi1] along u, the revolution theta in [th0, th1] along w (rational 2 x 2)."""
    Pa, wa = arc(phi0, phi1)          # (cos phi, sin phi) as (z / r, (rho - R0) / r)
    Pb, wb = arc(th0, th1)
    rho = R0 + r * Pa[:, 1]           # control radii: affine image of the profile arc
    z = r * Pa[:, 0]
    pts = np.empty((3, 3, 3))
    pts[..., 0] = rho[:, None] * Pb[None, :, 0]
    pts[..., 1] = rho[:, None] * Pb[None, :, 1]
    pts[..., 2] = z[:, None]
    return BezierPatch(pts, np.outer(wa, wb))


def dense_bounds(p, n=801):
    S = p.grid(n, n, order=0)[2].S.reshape(-1, 3)
    return np.array([S.min(0), S.max(0)])


def check(p, exact):
    b = Design("t", [p]).bounds
    tol = RTOL * np.maximum(1.0, np.abs(exact))
    # the closed forms' and the surface evaluation's own rounding: a few ulp of the largest
    # control coordinate (a rational patch's net reaches far outside its surface)
    rnd = 8 * np.finfo(float).eps * np.max(np.abs(p.points))
    # never inside the surface's extremes (bar rounding), at most the tolerance outside
    assert np.all(b[0] <= exact[0] + rnd) and np.all(b[1] >= exact[1] - rnd), (b - exact)
    assert np.all(np.abs(b - exact) <= tol + rnd), (b - exact, tol + rnd)
    # every dense sample inside the bounds, and the closed form agrees with the samples
    d = dense_bounds(p)
    assert np.all(d[0] >= b[0] - 1e-12) and np.all(d[1] <= b[1] + 1e-12)
    assert np.max(np.abs(d - exact)) < 1e-4
    return b


def test_interior_maximum_polynomial():
    # z = 3 - 2 (u - u0)^2 - 5 (w - w0)^2: maximum 3 at (u0, w0) inside, minimum at a corner
    u0, w0 = 1 / np.sqrt(7), np.pi / 5
    p = poly_patch([3 - 2 * u0 ** 2, 4 * u0, -2], [-5 * w0 ** 2, 10 * w0, -5])
    zc = [3 - 2 * (u - u0) ** 2 - 5 * (w - w0) ** 2 for u in (0, 1) for w in (0, 1)]
    lo, hi = affine_xy_bounds()
    check(p, np.array([[lo[0], lo[1], min(zc)], [hi[0], hi[1], 3.0]]))


def test_edge_maximum_and_cubic_minimum():
    # z = (u - u0)^2 (cubic in u: u^3 - a u) + w: along w the maximum is on the edge w = 1;
    # g(u) = u^3 - 1.2 u has its minimum at u = sqrt(0.4) inside (0, 1), maximum at u = 0 or 1
    p = poly_patch([0, -1.2, 0, 1], [0, 1], n=4, m=2)
    um = np.sqrt(0.4)
    gmin = um ** 3 - 1.2 * um
    gmax = max(0.0, 1 - 1.2)
    lo, hi = affine_xy_bounds()
    check(p, np.array([[lo[0], lo[1], gmin], [hi[0], hi[1], gmax + 1.0]]))


def test_rational_torus_interior_extremes():
    # profile phi in [-0.4, 2.3] (z = r cos phi peaks at phi = 0, rho = R0 + r sin phi at pi/2),
    # revolution theta in [-0.7, 1.9]: x = rho cos theta peaks at theta = 0, y at pi/2
    R0, r = 20.0, 6.0
    ph0, ph1, th0, th1 = -0.4, 2.3, -0.7, 1.9
    p = torus_patch(R0, r, ph0, ph1, th0, th1)
    rho_max = R0 + r
    rho_min = R0 + r * min(np.sin(ph0), np.sin(ph1))
    xs = [rho * np.cos(t) for rho in (rho_min, rho_max) for t in (th0, th1)]
    exact = np.array([[min(xs), min(rho_max * np.sin(th0), rho_min * np.sin(th0)), r * np.cos(ph1)],
                      [rho_max, rho_max, r]])
    check(p, exact)


def test_ridge_terminates():
    # an extruded arc (degree 1 along w): its top is a whole line at a non-dyadic u
    Pa, wa = arc(-0.3, 1.9)
    pts = np.empty((3, 2, 3))
    pts[..., 0] = 5 * Pa[:, 1][:, None]
    pts[..., 1] = np.array([0.0, 40.0])[None, :]
    pts[..., 2] = 5 * Pa[:, 0][:, None]
    p = BezierPatch(pts, np.repeat(wa[:, None], 2, 1))
    exact = np.array([[5 * np.sin(-0.3), 0, 5 * np.cos(1.9)], [5, 40, 5]])
    check(p, exact)


def test_bounds_over_several_patches():
    # the extremes of a design are those of its patches; a patch wholly inside another's
    # range changes nothing
    u0, w0 = 1 / np.sqrt(7), np.pi / 5
    a = poly_patch([3 - 2 * u0 ** 2, 4 * u0, -2], [-5 * w0 ** 2, 10 * w0, -5])
    b = torus_patch(20.0, 6.0, -0.4, 2.3, -0.7, 1.9)
    ba, bb = Design("a", [a]).bounds, Design("b", [b]).bounds
    both = Design("ab", [a, b]).bounds
    assert np.array_equal(both, np.array([np.minimum(ba[0], bb[0]), np.maximum(ba[1], bb[1])]))
