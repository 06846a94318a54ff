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


def f_top(x, y, s=S):
    return s * (8.0 + 0.8 * np.sin(x / (6.0 * s)) + 0.6 * np.cos(y / (5.0 * s)))


def in_footprint(q, s=S):
    """The part's footprint seen from +Z (closed form): the block minus the hole."""
    L_, W_, (cx, cy), r = 30.0 * s, 20.0 * s, (11.0 * s, 10.0 * s), 3.0 * s
    return (-1e-9 <= q[0] <= L_ + 1e-9 and -1e-9 <= q[1] <= W_ + 1e-9
            and math.hypot(q[0] - cx, q[1] - cy) >= r - 1e-9)


def part(s=S):
    """The part at scale ``s`` of the 30 x 20 mm original (see the module doc)."""
    L, W, HOLE_C, HOLE_R = 30.0 * s, 20.0 * s, (11.0 * s, 10.0 * s), 3.0 * s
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
            x, y = s * (-2 + 34 * i / (n - 1)), s * (-2 + 24 * j / (n - 1))
            arr.SetValue(i + 1, j + 1, gp_Pnt(x, y, float(f_top(x, y, s))))
    surf = GeomAPI_PointsToBSplineSurface(arr, 3, 3).Surface()
    hs = BRepPrimAPI_MakeHalfSpace(BRepBuilderAPI_MakeShell(surf).Shell(),
                                   gp_Pnt(L / 2, W / 2, 0)).Solid()
    p = BRepAlgoAPI_Common(BRepPrimAPI_MakeBox(gp_Pnt(0, 0, 0), L, W, 15 * s).Shape(), hs).Shape()
    a = math.radians(30)
    pln = gp_Pln(gp_Pnt(24 * s, 0, 7.0 * s), gp_Dir(math.sin(a), 0, math.cos(a)))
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


def test_edges_hold_delta_along_the_normal(job):
    """At 41 points on every edge of the two top faces (the footprint's edges, the crease, the
    hole's rim; OCP's points and normals), the depth of missing material along -n (the measure
    ``check`` applies: the ray counts only over the part's footprint, :func:`in_footprint`) by
    the brute-force march of tests/_march.py through the program's swept ball and shank is at
    most delta."""
    from _march import read_moves, thickness

    angle, prog, _, _ = job
    P, N = edge_points(part())
    moves = read_moves(prog.read_text(), skip_leading=True)
    depth = np.array([thickness(p, n, moves, R, gouge=True, t_max=0.1, inside=in_footprint)
                      for p, n in zip(P, N)])
    assert np.all(np.isfinite(depth))
    i = int(np.argmax(depth))
    print(f"angle {angle:g}: {len(depth)} edge points, deepest {depth[i]:.4f} mm at "
          f"{np.round(P[i], 3)}")
    assert depth[i] <= DELTA, (depth[i], P[i])


def test_closed_loop_holds_h_and_delta_on_the_design(job):
    """``check`` (simulation at 0.05 mm, the normal measure on the design: the two faces minus
    the hole, right up to the footprint's edges) holds the scallop h and the gouge delta the
    plan was made for, along x and along y.

    Along y the passes roll in over the B-spline face's y = W edge, where the face rises toward
    the edge (df/dy = 0.09, an 85 degree corner with the side wall): -n there points out of the
    part through the wall, and the ball cuts spare stock beyond the wall.  The measure counts
    the ray only over the part (docs/accuracy.md), so that is no gouge; the reported worst
    gouge's surface point lies over the footprint."""
    angle, _, pr, cr = job
    assert not pr.warnings, pr.warnings
    assert pr.toolpath.predicted_scallop <= H
    rep = cr.simulation.report
    assert rep["scallop_mm"]["max"] <= H
    assert cr.ok, cr.violations
    worst = rep["gouge"]["worst"]
    if worst is not None:
        assert in_footprint(np.array(worst["surface_point"])), worst
        assert worst["depth_mm"] <= DELTA


def face_points_near(shape, xs, y_edge, offsets):
    """Points (M, 3) of the B-spline face and its unit normals (n_z > 0) near its edge
    y = ``y_edge``: OCP's projection of (x, y_edge +- o, f) onto the face's surface for every x
    of ``xs`` and o of ``offsets`` (stepping into the part), kept where they lie on the face
    (OCP's own classification of the projected parameters)."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.BRepClass import BRepClass_FaceClassifier
    from OCP.GeomAbs import GeomAbs_BSplineSurface
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
    from OCP.GeomLProp import GeomLProp_SLProps
    from OCP.TopAbs import TopAbs_FACE, TopAbs_IN
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS
    from OCP.gp import gp_Pnt2d, gp_Pnt

    ex = TopExp_Explorer(shape, TopAbs_FACE)
    while ex.More():
        face = TopoDS.Face(ex.Current())
        ex.Next()
        if BRepAdaptor_Surface(face).GetType() == GeomAbs_BSplineSurface:
            break
    surf = BRep_Tool.Surface_s(face)
    sgn = 1.0 if y_edge < 1.0 else -1.0
    P, N = [], []
    for x in xs:
        for o in offsets:
            y = y_edge + sgn * o
            pr = GeomAPI_ProjectPointOnSurf(gp_Pnt(float(x), y, float(f_top(x, y, 1.0))), surf)
            u, v = pr.LowerDistanceParameters()
            if BRepClass_FaceClassifier(face, gp_Pnt2d(u, v), 1e-9).State() != TopAbs_IN:
                continue
            q = surf.Value(u, v)
            d = GeomLProp_SLProps(surf, u, v, 1, 1e-9).Normal()
            n = np.array([d.X(), d.Y(), d.Z()])
            P.append([q.X(), q.Y(), q.Z()])
            N.append(n * np.sign(n[2]))
    return np.array(P), np.array(N)


def test_check_sees_the_gouge_where_a_ball_rolls_in_over_an_edge(tmp_path):
    """A fixed program (tests/data/trimmed_edge_two_passes.nc: two passes along y of the
    finishing program the planner wrote for the 30 x 20 mm part before its edge fix) rolls the
    ball in over the B-spline face's y = 0 edge with a chord that dips: the part is cut about
    0.09 mm deep along the normal in a band a few tenths of a micrometre to a few micrometres
    wide at the edge, 0.1 mm long.  ``check``'s worst gouge is at least the deepest depth along
    -n that the brute-force march (tests/_march.py, the ray over the footprint only) finds at
    OCP's points of the face near its y = 0 and y = 20 edges around both passes, less 2.5 um:
    the settling's last pattern step on the design is 1e-4 mm, and next to the deepest point
    the depth falls by up to 0.024 mm per um inward (0.0885 mm at 0.15 um, 0.0873 mm at
    0.2 um from the edge at x = 20.637), so the step can stop up to 2.4 um short.  Before the exact surface held only the swept
    moves and the edge's candidates, ``check`` said 0.025 mm."""
    from pathlib import Path

    from _march import read_moves, thickness
    from cam.design.step import write_shape
    from sim import api

    prog = Path(__file__).parent / "data" / "trimmed_edge_two_passes.nc"
    step = tmp_path / "part30.step"
    shape = part(1.0)
    write_shape(shape, step)
    cr = api.check(prog, step, TOOL, max_gouge=DELTA, resolution=0.05)
    worst = cr.simulation.report["gouge"]["worst"]
    moves = read_moves(prog.read_text(), skip_leading=True)
    xs = np.concatenate([20.6368 + np.arange(-0.25, 0.2501, 0.01),
                         1.1114 + np.arange(-0.25, 0.2501, 0.01)])
    offsets = (0.0, 2e-5, 5e-5, 1e-4, 1.3e-4, 1.6e-4, 2e-4, 3e-4, 5e-4, 1e-3, 3e-3)
    best, at = 0.0, None
    for y_edge in (0.0, 20.0):
        P, N = face_points_near(shape, xs, y_edge, offsets)
        for p, n in zip(P, N):
            d = thickness(p, n, moves, R, gouge=True, t_max=0.2,
                          inside=lambda q: in_footprint(q, 1.0))
            if d > best:
                best, at = d, p
    print(f"march: deepest {best:.5f} mm at {np.round(at, 5)}; check: {worst['depth_mm']:.5f} "
          f"mm at ({worst['x']:.4f}, {worst['y']:.5f})")
    assert best > 0.08, best                     # the gouge is there (the reference sees it)
    assert worst["depth_mm"] >= best - 2.5e-3, (worst, best, at)
    assert in_footprint(np.array(worst["surface_point"]), 1.0), worst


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
