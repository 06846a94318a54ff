"""Planner on a trimmed, multi-face B-rep design (issue 12): plan -> G-code -> simulate -> check.

The part is built here with OCP: a 30 x 20 mm block whose top is a B-spline surface
z = f(x, y) (through a 6 x 6 grid of f), cut along x ~ 23..30 by a plane sloping 30 degrees
down (a second used face meeting the first at a convex crease), with a cylindrical through hole
r 3 mm at (11, 10).  Written to STEP and read back with ``load_design``.  The design seen from
+Z is the B-spline face (trimmed by the crease, the block's sides and the hole) and the
chamfer face; the hole is not design.

What a CAM user expects at a through hole (cam.plan.trims): the finishing passes run over it
at the face's own height (the hole capped by the face's surface), never into it, and nothing is
measured in it.  References: f(x, y) in closed form and the hole's circle, independent of the
code under test; the design's trims from OCP's STEP round trip.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

OCP = pytest.importorskip("OCP", reason="needs the dexelmill[cad] extra (cadquery-ocp-novtk)")

TOOL, R = "ball:d=4", 2.0
DELTA, H = 0.02, 0.05
HOLE_C, HOLE_R = (11.0, 10.0), 3.0


def f_top(x, y):
    return 8.0 + 0.8 * np.sin(x / 6.0) + 0.6 * np.cos(y / 5.0)


def part():
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Common, BRepAlgoAPI_Cut
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace, BRepBuilderAPI_MakeShell
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox, BRepPrimAPI_MakeCylinder, \
        BRepPrimAPI_MakeHalfSpace
    from OCP.GeomAPI import GeomAPI_PointsToBSplineSurface
    from OCP.gp import gp_Ax2, gp_Dir, gp_Pln, gp_Pnt
    import OCP.collections as C

    n = 6
    arr = C.Array2_gp_Pnt(1, n, 1, n)
    for i in range(n):
        for j in range(n):
            x, y = -2 + 34 * i / (n - 1), -2 + 24 * j / (n - 1)
            arr.SetValue(i + 1, j + 1, gp_Pnt(x, y, float(f_top(x, y))))
    surf = GeomAPI_PointsToBSplineSurface(arr, 3, 3).Surface()
    hs = BRepPrimAPI_MakeHalfSpace(BRepBuilderAPI_MakeShell(surf).Shell(), gp_Pnt(15, 10, 0)).Solid()
    p = BRepAlgoAPI_Common(BRepPrimAPI_MakeBox(gp_Pnt(0, 0, 0), 30, 20, 15).Shape(), hs).Shape()
    a = math.radians(30)
    pln = gp_Pln(gp_Pnt(24, 0, 7.0), gp_Dir(math.sin(a), 0, math.cos(a)))
    cut = BRepPrimAPI_MakeHalfSpace(BRepBuilderAPI_MakeFace(pln, -100, 100, -100, 100).Face(),
                                    gp_Pnt(40, 10, 30)).Solid()
    p = BRepAlgoAPI_Cut(p, cut).Shape()
    cyl = BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(HOLE_C[0], HOLE_C[1], -1), gp_Dir(0, 0, 1)),
                                   HOLE_R, 30).Shape()
    return BRepAlgoAPI_Cut(p, cyl).Shape()


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    from cam.design.step import write_shape
    from sim import api

    tmp = tmp_path_factory.mktemp("trimmed")
    step = tmp / "part.step"
    write_shape(part(), step)
    design = api.load_design(step)
    prog = tmp / "finish.nc"
    pr = api.plan(design, TOOL, DELTA, H, angle_deg=0.0, out=prog)
    cr = api.check(prog, step, TOOL, max_scallop=H, max_gouge=DELTA, resolution=0.05)
    return design, pr, cr


def test_design_is_two_used_faces_with_the_hole_not_design(job):
    design, pr, _ = job
    from cam.design.heightfield import make_height_field
    assert len(set(design.patch_face.tolist())) == 2          # the B-spline top and the chamfer
    hf = make_height_field(design)
    rng = np.random.default_rng(12)
    t, s = rng.uniform(0, 2 * np.pi, 500), HOLE_R * np.sqrt(rng.uniform(0, 0.95, 500))
    q = hf.query(HOLE_C[0] + s * np.cos(t), HOLE_C[1] + s * np.sin(t))
    assert not q.inside.any()
    # and just outside the hole, on the B-spline face: the face's height
    x, y = HOLE_C[0] + 3.3 * np.cos(t), HOLE_C[1] + 3.3 * np.sin(t)
    q = hf.query(x, y)
    assert q.inside.all()
    assert np.max(np.abs(q.z - f_top(x, y))) < 0.02           # the B-spline through f's grid


def test_passes_run_over_the_through_hole_not_into_it(job):
    """Every CL point whose axis is over the hole, and every point of its moves there, stays at
    the capped face's height (the drop of the ball on z = f over the hole, within the B-spline's
    fit of f and the chord tolerance), never dropping into the hole (a tool dropped onto the
    faces alone would fall R below the rim there, or through)."""
    design, pr, _ = job
    cl = np.concatenate([p.cl for p in pr.toolpath.passes])
    # the moves' points, 10 per segment
    seg = np.concatenate([np.stack([p.cl[:-1], p.cl[1:]], 1) for p in pr.toolpath.passes])
    tt = np.linspace(0, 1, 11)[:, None, None]
    pts = (seg[None, :, 0] * (1 - tt) + seg[None, :, 1] * tt).reshape(-1, 3)
    pts = np.concatenate([cl, pts])
    rho = np.hypot(pts[:, 0] - HOLE_C[0], pts[:, 1] - HOLE_C[1])
    over = rho < HOLE_R - 0.5
    assert over.sum() > 100
    # the ball (centre at tip + R) over a surface whose slope is below 0.2 rests at most
    # R (1/cos - 1) ~ 0.04 mm below the surface at the axis; the cap is the face's surface
    z = pts[over, 2]
    zf = f_top(pts[over, 0], pts[over, 1])
    assert np.all(z >= zf - 0.1), float(np.min(z - zf))
    assert np.all(z <= zf + 0.1), float(np.max(z - zf))


def test_closed_loop_holds_h_and_delta_on_the_design(job):
    """``check`` (simulation at 0.05 mm, the normal measure on the design: the two faces minus
    the hole, right up to the footprint's edges) holds the scallop h and the gouge delta the
    plan was made for."""
    _, pr, cr = job
    assert not pr.warnings, pr.warnings
    assert pr.toolpath.predicted_scallop <= H
    assert cr.ok, cr.violations
    rep = cr.simulation.report
    assert rep is not None
