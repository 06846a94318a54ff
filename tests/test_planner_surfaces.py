"""Analytic test surfaces for the planner tests (plane, convex and concave rational cylinders).

Imported by the other tests/test_planner*.py and tests/test_cutter_location.py; the tests here
check that the surfaces are what they claim (radius of curvature, heights).
"""
import numpy as np

from cam.design.bezier import BezierPatch, Design


def plane(x0=0.0, y0=0.0, x1=20.0, y1=16.0, z0=5.0, slope_x=0.0, slope_y=0.0) -> Design:
    P = np.array([[[x, y, z0 + slope_x * (x - x0) + slope_y * (y - y0)] for y in (y0, y1)]
                  for x in (x0, x1)], float)
    return Design("test plane", [BezierPatch(P)])


def cylinder(rho=10.0, half_angle_deg=40.0, length=16.0, convex=True, zbase=2.0) -> Design:
    """Exact circular cylinder, axis along y, as a rational quadratic x linear patch.

    Convex: a dome section z = zc + sqrt(rho^2 - x^2); concave: a trough z = zc - sqrt(...),
    both over x in [-rho sin(phi), rho sin(phi)] shifted so that x >= 0, z >= zbase.
    """
    phi = np.radians(half_angle_deg)
    xs = rho * np.sin(phi)
    if convex:
        zc = zbase - rho * np.cos(phi)
        prof = [(-xs, zbase), (0.0, zc + rho / np.cos(phi)), (xs, zbase)]
    else:
        zc = zbase + rho
        prof = [(-xs, zc - rho * np.cos(phi)), (0.0, zc - rho / np.cos(phi)), (xs, zc - rho * np.cos(phi))]
    P = np.array([[[x + xs, y, z] for y in (0.0, length)] for (x, z) in prof], float)
    Wt = np.array([[1.0, 1.0], [np.cos(phi), np.cos(phi)], [1.0, 1.0]])
    d = Design(f"{'convex' if convex else 'concave'} cylinder rho={rho}", [BezierPatch(P, Wt)])
    d.test_axis_x = xs
    d.test_centre_z = zc
    d.test_rho = rho
    d.test_convex = convex
    return d


def cylinder_height(d, x):
    """Exact height of a test cylinder at x."""
    dx = np.asarray(x, float) - d.test_axis_x
    root = np.sqrt(np.maximum(d.test_rho ** 2 - dx * dx, 0.0))
    return d.test_centre_z + root if d.test_convex else d.test_centre_z - root


def test_cylinders_are_circular():
    for convex in (True, False):
        d = cylinder(convex=convex)
        u = np.linspace(0, 1, 41)
        S = d.patches[0].evaluate(u, np.full_like(u, 0.3), order=0).S
        assert np.allclose(S[:, 2], cylinder_height(d, S[:, 0]), atol=1e-9)
