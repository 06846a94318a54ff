"""Planned ball side steps on exact cylinders equal the closed-form convex / concave formulas.

Reference (DESIGN.md, written out here independently of cam.plan.scallop_formulas): for a ball of
radius R on a cylinder of radius rho, scallop h,
  convex:  cos t = [(rho+R)^2 + (rho+h)^2 - R^2] / [2 (rho+R)(rho+h)],  s = 2 rho t
  concave: cos t = [(rho-R)^2 + (rho-h)^2 - R^2] / [2 (rho-R)(rho-h)],  s = 2 rho t
where s is the arc length between adjacent contact points.  Passes run along the cylinder's
axis (y), so the cross-feed curvature is 1/rho; the ball centre of the pass at x = q sits at
distance rho +- R from the axis, so its contact angle is phi = asin((q - axis) / (rho +- R)) and
adjacent contacts are rho * dphi apart along the surface.
"""
import math

import numpy as np
import pytest

from cam.plan.planner import plan
from cam.tools import BallCutter
from tests.test_planner_surfaces import cylinder


def _formula(R, rho, h, convex):
    a = rho + R if convex else rho - R
    b = rho + h if convex else rho - h
    cos_t = (a * a + b * b - R * R) / (2 * a * b)
    return 2 * rho * math.acos(cos_t)


@pytest.mark.parametrize("convex", [True, False])
def test_ball_side_step_on_cylinder_equals_formula(convex):
    R, rho, h = 2.5, 20.0, 0.03
    d = cylinder(rho=rho, half_angle_deg=25.0, length=6.0, convex=convex)
    tp = plan(d, BallCutter(2 * R), tolerance=0.01, scallop=h, angle_deg=90.0)
    # x of each pass plane (passes run along y at angle 90)
    q = np.sort([float(np.median(p.cl[:, 0])) for p in tp.passes])
    centre_r = rho + R if convex else rho - R
    # passes whose ball touches the cylinder away from its edges (|phi| < 15 deg)
    phi = np.arcsin(np.clip((q - d.test_axis_x) / centre_r, -1, 1))
    keep = np.abs(phi) < math.radians(15.0)
    arcs = rho * np.diff(phi)[keep[1:] & keep[:-1]]
    assert arcs.size >= 5
    expect = _formula(R, rho, h, convex)
    # the planner takes the widest spacing whose scallop stays <= h (bisection on the swept
    # envelope): the arcs equal the closed form within 1 %
    assert np.median(arcs) == pytest.approx(expect, rel=1e-2)
    assert arcs.max() <= expect * 1.02
