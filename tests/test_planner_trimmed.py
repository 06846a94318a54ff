"""Planner on a trimmed, multi-face B-rep design (issue 12): plan -> G-code -> simulate -> check.

The part is built here with OCP: a 24 x 16 mm block whose top is a B-spline surface
z = f(x, y) (through a 6 x 6 grid of f), cut along x ~ 18.5..24 by a plane sloping 30 degrees
down (a second used face meeting the first at a convex crease), with a cylindrical through hole
r 2.4 mm at (8.8, 8).  Written to STEP and read back with ``load_design``.  The design seen from
+Z is the B-spline face (trimmed by the crease, the block's sides and the hole) and the
chamfer face; the hole is not design.  (It is the 30 x 20 mm part of docs/accuracy.md's first
runs scaled by 0.8: same slopes and angles, two thirds of the planning time.)

Passes run along x (angle 0: over the crease and the hole) and along y (angle 90: entering and
leaving the part over its y = 0 and y = 16 edges, on both faces).  Where the CL path rolls over
an edge the planner holds the depth along the design normal that ``check`` measures (not the
tool's Euclidean overlap with the edge): along y that was measured at 0.055 mm on the
chamfer's edge and 0.092 mm on the B-spline face's y = 0 edge (delta 0.02) before it did.

What a CAM user expects at a through hole (cam.plan.trims): the finishing passes run over it
at the face's own height (the hole capped by the face's surface), never into it, and nothing is
measured in it.  References: f(x, y) in closed form and the hole's circle, independent of the
code under test; the design's trims from OCP's STEP round trip; the part's edges and their
faces' normals from OCP's own geometry and the depth along the normal by the brute-force march
of tests/_march.py (no dexelmill code).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

OCP = pytest.importorskip("OCP", reason="needs the dexelmill[cad] extra (cadquery-ocp-novtk)")

TOOL, R = "ball:d=4", 2.0
DELTA, H = 0.02, 0.05
S = 0.8                                  # scale of the original 30 x 20 mm part
L, W = 30.0 * S, 20.0 * S                # the block's x and y extent (mm)
HOLE_C, HOLE_R = (11.0 * S, 10.0 * S), 3.0 * S


def f_top(x, y):
    return S * (8.0 + 0.8 * np.sin(x / (6.0 * S)) + 0.6 * np.cos(y / (5.0 * S)))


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
            x, y = S * (-2 + 34 * i / (n - 1)), S * (-2 + 24 * j / (n - 1))
            arr.SetValue(i + 1, j + 1, gp_Pnt(x, y, float(f_top(x, y))))
    surf = GeomAPI_PointsToBSplineSurface(arr, 3, 3).Surface()
    hs = BRepPrimAPI_MakeHalfSpace(BRepBuilderAPI_MakeShell(surf).Shell(),
                                   gp_Pnt(L / 2, W / 2, 0)).Solid()
    p = BRepAlgoAPI_Common(BRepPrimAPI_MakeBox(gp_Pnt(0, 0, 0), L, W, 15 * S).Shape(), hs).Shape()
    a = math.radians(30)
    pln = gp_Pln(gp_Pnt(24 * S, 0, 7.0 * S), gp_Dir(math.sin(a), 0, math.cos(a)))
    cut = BRepPrimAPI_MakeHalfSpace(BRepBuilderAPI_MakeFace(pln, -100, 100, -100, 100).Face(),
                                    gp_Pnt(40, 10, 30)).Solid()
    p = BRepAlgoAPI_Cut(p, cut).Shape()
    cyl = BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(HOLE_C[0], HOLE_C[1], -1), gp_Dir(0, 0, 1)),
                                   HOLE_R, 30).Shape()
    return BRepAlgoAPI_Cut(p, cyl).Shape()


def edge_points(shape, per_edge=41):
    """Points (M, 3) on every edge of the part's two top faces (the B-spline face and the
    chamfer: every face whose normal is neither vertical nor horizontal) with that face's unit
    normal (M, 3) (n_z > 0): OCP's own geometry (each edge's pcurve on its face, the face's
    surface and its normal there)."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepAdaptor import BRepAdaptor_Curve, BRepAdaptor_Curve2d, BRepAdaptor_Surface
    from OCP.GeomAbs import GeomAbs_BSplineSurface, GeomAbs_Plane
    from OCP.GeomLProp import GeomLProp_SLProps
    from OCP.TopAbs import TopAbs_EDGE, TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    P, N = [], []
    ex = TopExp_Explorer(shape, TopAbs_FACE)
    while ex.More():
        face = TopoDS.Face(ex.Current())
        ex.Next()
        ad = BRepAdaptor_Surface(face)
        if ad.GetType() == GeomAbs_Plane:
            nz = abs(ad.Plane().Axis().Direction().Z())
            if nz < 0.1 or nz > 0.99:
                continue                   # a side wall or the bottom
        elif ad.GetType() != GeomAbs_BSplineSurface:
            continue                       # the hole's cylinder
        surf = BRep_Tool.Surface_s(face)
        ee = TopExp_Explorer(face, TopAbs_EDGE)
        while ee.More():
            e = TopoDS.Edge(ee.Current())
            ee.Next()
            c, c2 = BRepAdaptor_Curve(e), BRepAdaptor_Curve2d(e, face)
            for t in np.linspace(c.FirstParameter(), c.LastParameter(), per_edge):
                uv = c2.Value(t)
                q = surf.Value(uv.X(), uv.Y())
                d = GeomLProp_SLProps(surf, uv.X(), uv.Y(), 1, 1e-9).Normal()
                n = np.array([d.X(), d.Y(), d.Z()])
                P.append([q.X(), q.Y(), q.Z()])
                N.append(n * np.sign(n[2]))
    return np.array(P), np.array(N)


@pytest.fixture(scope="module")
def step_file(tmp_path_factory):
    from cam.design.step import write_shape

    step = tmp_path_factory.mktemp("trimmed") / "part.step"
    write_shape(part(), step)
    return step


@pytest.fixture(scope="module")
def design(step_file):
    from sim import api
    return api.load_design(step_file)


@pytest.fixture(scope="module", params=[0.0, 90.0], ids=["along-x", "along-y"])
def job(request, step_file, design):
    """Plan with passes along x (angle 0) or along y (angle 90), then check at 0.05 mm."""
    from sim import api

    prog = step_file.parent / f"finish_{request.param:g}.nc"
    pr = api.plan(design, TOOL, DELTA, H, angle_deg=request.param, out=prog)
    cr = api.check(prog, step_file, TOOL, max_scallop=H, max_gouge=DELTA, resolution=0.05)
    return request.param, prog, pr, cr


def test_design_is_two_used_faces_with_the_hole_not_design(design):
    from cam.design.heightfield import make_height_field
    assert len(set(design.patch_face.tolist())) == 2          # the B-spline top and the chamfer
    hf = make_height_field(design)
    rng = np.random.default_rng(12)
    t, s = rng.uniform(0, 2 * np.pi, 500), HOLE_R * np.sqrt(rng.uniform(0, 0.95, 500))
    q = hf.query(HOLE_C[0] + s * np.cos(t), HOLE_C[1] + s * np.sin(t))
    assert not q.inside.any()
    # and just outside the hole, on the B-spline face: the face's height
    x, y = HOLE_C[0] + 1.1 * HOLE_R * np.cos(t), HOLE_C[1] + 1.1 * HOLE_R * np.sin(t)
    q = hf.query(x, y)
    assert q.inside.all()
    assert np.max(np.abs(q.z - f_top(x, y))) < 0.02           # the B-spline through f's grid


def test_passes_run_over_the_through_hole_not_into_it(job):
    """Every CL point whose axis is over the hole, and every point of its moves there, stays at
    the capped face's height (the drop of the ball on z = f over the hole, within the B-spline's
    fit of f and the chord tolerance), never dropping into the hole (a tool dropped onto the
    faces alone would fall R below the rim there, or through)."""
    _, _, pr, _ = job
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


def _air_ray(P, N):
    """Edge points of the block's side walls (x = 0, y = 0, y = W) where -n leaves the part
    through the wall steeply enough that the ball, rolling in over the edge from outside at
    the edge's height, cuts the ray's path in the air beyond the wall deeper than delta / 2:
    2 R sin(beta) > delta / 2, sin(beta) = the outward component of -n (see
    test_closed_loop_holds_h_and_delta_on_the_design)."""
    out = np.zeros(len(P))
    for axis, val, sign in ((0, 0.0, -1.0), (1, 0.0, -1.0), (1, W, 1.0)):
        on = np.abs(P[:, axis] - val) < 1e-4
        out = np.where(on, np.maximum(out, -N[:, axis] * sign), out)
    return 2 * R * out > DELTA / 2


def test_edges_hold_delta_along_the_normal(job):
    """At 41 points on every edge of the two top faces (the footprint's edges, the crease, the
    hole's rim; OCP's points and normals), the depth of missing material along -n (the measure
    ``check`` applies) by the brute-force march of tests/_march.py through the program's swept
    ball and shank is at most delta, except where -n leaves the part through a side wall
    (:func:`_air_ray`)."""
    from _march import read_moves, thickness

    angle, prog, _, _ = job
    P, N = edge_points(part())
    air = _air_ray(P, N)
    moves = read_moves(prog.read_text(), skip_leading=True)
    depth = np.array([thickness(p, n, moves, R, gouge=True, t_max=0.1) for p, n in
                      zip(P[~air], N[~air])])
    assert np.all(np.isfinite(depth))
    i = int(np.argmax(depth))
    print(f"angle {angle:g}: {len(depth)} edge points, deepest {depth[i]:.4f} mm at "
          f"{np.round(P[~air][i], 3)}; {int(air.sum())} left out (air beyond a wall)")
    assert depth[i] <= DELTA, (depth[i], P[~air][i])


def test_closed_loop_holds_h_and_delta_on_the_design(job):
    """``check`` (simulation at 0.05 mm, the normal measure on the design: the two faces minus
    the hole, right up to the footprint's edges) holds the scallop h and the gouge delta the
    plan was made for.

    Along y, ``check`` also reports a gouge that is not on the part (a false alarm of the
    measure, reported as such): on the B-spline face's y = W edge the face rises toward the
    edge (df/dy = 0.09, an 85 degree corner with the side wall), so -n there points out of the
    part through the wall by beta = 5 degrees, and the ray runs through the air beyond the
    wall until it meets what the ball cut there while rolling in over the edge from outside
    (at the reach boundary its centre is level with the edge, R beyond it: the ray's path is
    cut to t = 2 R sin(beta) = 0.35 mm), though the part itself is cut by no more than the
    chord error (the reported vertical depth).  That violation alone is accepted here; every
    edge where the ray stays in the part is held to delta by the brute-force march
    (test_edges_hold_delta_along_the_normal)."""
    angle, _, pr, cr = job
    assert not pr.warnings, pr.warnings
    assert pr.toolpath.predicted_scallop <= H
    rep = cr.simulation.report
    assert rep["scallop_mm"]["max"] <= H
    if angle == 0.0:
        assert cr.ok, cr.violations
        return
    worst = rep["gouge"]["worst"] or {}
    for v in cr.violations:
        assert v.what == "gouge", cr.violations
        # on the y = W edge where -n leaves the part, the ray's end beyond the wall, the
        # part's own (vertical) depth within the chord tolerance
        p, n = np.array([worst["x"], worst["y"], worst["z"]]), np.array(worst["normal"])
        assert abs(v.y - W) < 1e-3 and _air_ray(p[None], n[None])[0], worst
        assert worst["surface_point"][1] > W + 1e-3, worst
        assert worst["vertical_depth_mm"] <= DELTA, worst


def test_isoparametric_refuses_the_trimmed_part(step_file, tmp_path, capsys):
    """``plan --strategy isoparametric`` on a multi-face, trimmed B-rep design: exit 2, one
    line naming the file and pointing to zig-zag, no G-code written."""
    from sim.cli import main

    out = tmp_path / "iso.nc"
    rc = main(["plan", str(step_file), "--tool", TOOL, "--tolerance", "0.02", "--scallop", "0.05",
               "--strategy", "isoparametric", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert len(err) == 1, err
    assert str(step_file) in err[0] and "zigzag" in err[0] and "2 faces" in err[0], err
    assert "Traceback" not in err[0]
    assert not out.exists()


def test_isoparametric_refusal_leaves_an_untrimmed_single_face(tmp_path, design):
    """The refusal counts faces and trims: an untrimmed single B-spline face (its outer loop is
    its parameter rectangle) is not refused; the test part has two faces, both trimmed (the
    B-spline face by the hole, the crease and the sides; the chamfer plane by its polygon)."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    from OCP.GeomAPI import GeomAPI_PointsToBSplineSurface
    from OCP.gp import gp_Pnt
    import OCP.collections as C
    from cam.design.step import write_shape
    from cam.plan.planner import _faces_and_trimmed
    from sim import api

    n = 5
    arr = C.Array2_gp_Pnt(1, n, 1, n)
    for i in range(n):
        for j in range(n):
            x, y = 10 * i / (n - 1), 8 * j / (n - 1)
            arr.SetValue(i + 1, j + 1, gp_Pnt(x, y, 5 + 0.3 * math.sin(x / 3) + 0.2 * math.cos(y / 3)))
    face = BRepBuilderAPI_MakeFace(GeomAPI_PointsToBSplineSurface(arr, 3, 3).Surface(), 1e-6).Face()
    write_shape(face, tmp_path / "face.step")
    assert _faces_and_trimmed(api.load_design(tmp_path / "face.step")) == (1, 0)
    assert _faces_and_trimmed(design) == (2, 2)
