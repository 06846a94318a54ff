"""STEP and IGES designs (cam.design.step), checked against OpenCascade's own geometry.

The parts are built here with OCP: a box whose top is a B-spline surface z = f(x, y) with a
cylindrical through hole and a blind pocket; a die half-cavity revolved about a horizontal
axis (cylinder, sphere and cone faces, periodic, cut in half); the first part written in
inches. Each is written to STEP and IGES and read back; heights and normals are compared with
OCP's ray/face intersection (IntCurvesFace_ShapeIntersector, the first face met by a vertical
ray from above) at random points, area with BRepGProp, bounds with BRepBndLib.AddOptimal.
"""
from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

OCP = pytest.importorskip("OCP", reason="needs the dexelmill[cad] extra (cadquery-ocp-novtk)")

from OCP.BRepAlgoAPI import BRepAlgoAPI_Common, BRepAlgoAPI_Cut  # noqa: E402
from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeEdge, BRepBuilderAPI_MakeFace, \
    BRepBuilderAPI_MakeShell, BRepBuilderAPI_MakeWire  # noqa: E402
from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox, BRepPrimAPI_MakeCylinder, \
    BRepPrimAPI_MakeHalfSpace, BRepPrimAPI_MakeRevol  # noqa: E402
from OCP.GeomAPI import GeomAPI_PointsToBSplineSurface  # noqa: E402
from OCP.gp import gp_Ax1, gp_Ax2, gp_Dir, gp_Lin, gp_Pnt  # noqa: E402
import OCP.collections as C  # noqa: E402

from cam.design.design_io import load_design  # noqa: E402
from cam.design.heightfield import make_height_field  # noqa: E402
from cam.design.step import write_shape  # noqa: E402
from _cli import run_cli  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
N_POINTS = 10_000  # random points per file against OCP's ray intersection (issue 12: 10^4)


def f_top(x, y):
    return 20.0 + 3.0 * np.sin(x / 30.0) + 2.0 * np.cos(y / 25.0)


def _bspline_top_box():
    """100 x 60 box cut by the top z = f(x, y) (B-spline through an 8 x 8 grid)."""
    n = 8
    arr = C.Array2_gp_Pnt(1, n, 1, n)
    for i in range(n):
        for j in range(n):
            x, y = -5 + 110 * i / (n - 1), -5 + 70 * j / (n - 1)
            arr.SetValue(i + 1, j + 1, gp_Pnt(x, y, float(f_top(x, y))))
    surf = GeomAPI_PointsToBSplineSurface(arr, 3, 3).Surface()
    hs = BRepPrimAPI_MakeHalfSpace(BRepBuilderAPI_MakeShell(surf).Shell(), gp_Pnt(50, 30, 0)).Solid()
    return BRepAlgoAPI_Common(BRepPrimAPI_MakeBox(gp_Pnt(0, 0, 0), 100, 60, 40).Shape(), hs).Shape()


def box_part():
    """100 x 60 box, top z = f(x, y) (B-spline through an 8 x 8 grid), hole r 6 at (25, 30),
    pocket 30 x 30 to z = 12 at (55..85, 15..45)."""
    part = _bspline_top_box()
    cyl = BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(25, 30, -1), gp_Dir(0, 0, 1)), 6, 60).Shape()
    part = BRepAlgoAPI_Cut(part, cyl).Shape()
    pocket = BRepPrimAPI_MakeBox(gp_Pnt(55, 15, 12), 30, 30, 40).Shape()
    return BRepAlgoAPI_Cut(part, pocket).Shape()


def cavity_part():
    """Block 0..70 x -20..20 x -25..0 with a half-cavity revolved about the x axis (z = 0):
    a cone r 4 -> 10 over x 5..15, a cylinder r 10 to x 45, a sphere cap r 10 to x 55."""
    pts = [gp_Pnt(5, 0, 0), gp_Pnt(5, 0, -4), gp_Pnt(15, 0, -10), gp_Pnt(45, 0, -10)]
    edges = [BRepBuilderAPI_MakeEdge(pts[i], pts[i + 1]).Edge() for i in range(3)]
    from OCP.GC import GC_MakeArcOfCircle
    arc = GC_MakeArcOfCircle(pts[3], gp_Pnt(45 + 10 * math.cos(math.pi / 4), 0,
                                             -10 * math.sin(math.pi / 4)), gp_Pnt(55, 0, 0)).Value()
    edges.append(BRepBuilderAPI_MakeEdge(arc).Edge())
    edges.append(BRepBuilderAPI_MakeEdge(gp_Pnt(55, 0, 0), pts[0]).Edge())
    wb = BRepBuilderAPI_MakeWire()
    for e in edges:
        wb.Add(e)
    face = BRepBuilderAPI_MakeFace(wb.Wire()).Face()
    rev = BRepPrimAPI_MakeRevol(face, gp_Ax1(gp_Pnt(0, 0, 0), gp_Dir(1, 0, 0)), 2 * math.pi).Shape()
    block = BRepPrimAPI_MakeBox(gp_Pnt(0, -20, -25), 70, 40, 25).Shape()
    return BRepAlgoAPI_Cut(block, rev).Shape()


def ocp_faces(shape):
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS
    out, e = [], TopExp_Explorer(shape, TopAbs_FACE)
    while e.More():
        out.append(TopoDS.Face(e.Current()))
        e.Next()
    return out


def read_back(path):
    """The shape as OCP reads it (independent of cam.design.step)."""
    if path.suffix in (".step", ".stp"):
        from OCP.STEPControl import STEPControl_Reader
        r = STEPControl_Reader()
    else:
        from OCP.IGESControl import IGESControl_Reader
        r = IGESControl_Reader()
    r.ReadFile(str(path))
    r.TransferRoots()
    return r.OneShape()


def ray_reference(shape, x, y, top):
    """First hit of a vertical ray from above: (z, unit normal with n_z >= 0) or NaN."""
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.BRepLProp import BRepLProp_SLProps
    from OCP.IntCurvesFace import IntCurvesFace_ShapeIntersector

    it = IntCurvesFace_ShapeIntersector()
    it.Load(shape, 1e-9)
    z = np.full(x.size, np.nan)
    n = np.full((x.size, 3), np.nan)
    props = []   # one BRepLProp_SLProps per face met (its adaptor built once)
    for i, (xi, yi) in enumerate(zip(x, y)):
        it.Perform(gp_Lin(gp_Pnt(float(xi), float(yi), top), gp_Dir(0, 0, -1)), -1e9, 1e9)
        if not it.IsDone() or it.NbPnt() == 0:
            continue
        k = min(range(1, it.NbPnt() + 1), key=lambda j: it.WParameter(j))
        z[i] = it.Pnt(k).Z()
        face = it.Face(k)
        pr = next((p for f, p in props if f.IsSame(face)), None)
        if pr is None:
            pr = BRepLProp_SLProps(BRepAdaptor_Surface(face), 1, 1e-9)
            props.append((face, pr))
        pr.SetParameters(it.UParameter(k), it.VParameter(k))
        if pr.IsNormalDefined():
            d = pr.Normal()
            v = np.array([d.X(), d.Y(), d.Z()])
            n[i] = v if v[2] >= 0 else -v
    return z, n


def area_bounds_reference(shape, faces):
    from OCP.Bnd import Bnd_Box
    from OCP.BRepBndLib import BRepBndLib
    from OCP.BRepGProp import BRepGProp
    from OCP.GProp import GProp_GProps

    area = 0.0
    box = Bnd_Box()
    for k in faces:
        g = GProp_GProps()
        BRepGProp.SurfaceProperties_s(ocp_faces(shape)[k], g, 1e-12)
        area += g.Mass()
        BRepBndLib.AddOptimal_s(ocp_faces(shape)[k], box, False, False)
    lo, hi = box.CornerMin(), box.CornerMax()
    return area, np.array([[lo.X(), lo.Y(), lo.Z()], [hi.X(), hi.Y(), hi.Z()]])


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cad")
    box, cav = box_part(), cavity_part()
    out = {}
    for name, shape in (("box", box), ("cavity", cav)):
        for ext in (".step", ".igs"):
            p = d / f"{name}{ext}"
            write_shape(shape, p)
            out[name + ext] = p
    p = d / "box_inch.step"
    write_shape(box, p, unit="INCH")
    out["box_inch.step"] = p
    return out


_DESIGNS = {}


def _load(path):
    if path not in _DESIGNS:
        _DESIGNS[path] = load_design(path)
    return _DESIGNS[path]


def _compare(path, xy_box, rng, top):
    design = _load(path)
    shape = read_back(path)
    x = rng.uniform(xy_box[0], xy_box[1], N_POINTS)
    y = rng.uniform(xy_box[2], xy_box[3], N_POINTS)
    q = make_height_field(design).query(x, y)
    zr, nr = ray_reference(shape, x, y, top)
    return design, shape, x, y, q, zr, nr


@pytest.mark.parametrize("name", ["box.step", "box.igs", "box_inch.step"])
def test_box_heights_normals_holes(files, name):
    rng = np.random.default_rng(7)
    design, shape, x, y, q, zr, nr = _compare(files[name], (-3, 103, -3, 63), rng, 100.0)
    hit = np.isfinite(zr)
    assert np.array_equal(q.inside, hit), np.count_nonzero(q.inside != hit)
    # the hole (r 6 at (25, 30)) and outside the box are not design; the pocket is its floor
    in_hole = np.hypot(x - 25, y - 30) < 6 - 1e-6
    assert not q.inside[in_hole].any() and in_hole.sum() > 20
    in_pocket = (x > 55 + 1e-6) & (x < 85 - 1e-6) & (y > 15 + 1e-6) & (y < 45 - 1e-6)
    assert np.allclose(q.z[in_pocket], 12.0, atol=1e-9, rtol=0) and in_pocket.sum() > 200
    on_top = q.inside & ~in_pocket
    assert on_top.sum() > 2000
    assert np.max(np.abs(q.z[hit] - zr[hit])) < 1e-6
    assert np.max(np.linalg.norm(q.normal[hit] - nr[hit], axis=1)) < 1e-6
    # the B-spline interpolates f at its grid only: f is no reference, OCP's surface is
    assert np.max(np.abs(q.z[on_top] - f_top(x[on_top], y[on_top]))) < 0.2
    info = design.info
    assert info["file_units"] == ("inch" if "inch" in name else "mm")
    assert len(info["trimmed_faces"]) == 1 and info["conversion_error_mm"] < 1e-9


@pytest.mark.parametrize("name", ["box.step", "box.igs", "box_inch.step", "cavity.step", "cavity.igs"])
def test_area_and_bounds_against_brepgprop(files, name):
    design = _load(files[name])
    shape = read_back(files[name])
    area, bounds = area_bounds_reference(shape, design.info["used_faces"])
    assert abs(design.area - area) <= 1e-6 * area, (design.area, area)
    diag = np.linalg.norm(bounds[1] - bounds[0])
    assert np.max(np.abs(design.bounds - bounds)) <= 1e-6 * diag, (design.bounds, bounds)


@pytest.mark.parametrize("name", ["cavity.step"])
def test_cavity_heights_normals(files, name):
    rng = np.random.default_rng(11)
    design, shape, x, y, q, zr, nr = _compare(files[name], (-2, 72, -22, 22), rng, 50.0)
    hit = np.isfinite(zr)
    assert np.array_equal(q.inside, hit), np.count_nonzero(q.inside != hit)
    # near the cavity's rim the surface is vertical and z is ill-conditioned in xy: compare
    # along the normal (the distance between the surfaces), and the normals
    d = np.abs(q.z[hit] - zr[hit]) * nr[hit, 2]
    assert np.max(d) < 1e-6
    steep = nr[hit, 2] > 0.05
    assert np.max(np.linalg.norm(q.normal[hit][steep] - nr[hit][steep], axis=1)) < 1e-6
    # the cavity: closed forms of the cylinder (x 15..45) and the sphere cap
    cyl = hit & (x > 15) & (x < 45) & (np.abs(y) < 9.9)
    assert np.max(np.abs(q.z[cyl] + np.sqrt(100 - y[cyl] ** 2))) < 1e-9 and cyl.sum() > 500
    kinds = {f["surface"] for f in design.info["faces"] if f["used"]}
    assert {"Geom_CylindricalSurface", "Geom_SphericalSurface", "Geom_ConicalSurface",
            "Geom_Plane"} <= kinds
    assert design.info["analytic_distance_mm"] < 1e-9


def test_inch_part_is_converted_to_mm(files):
    a = _load(files["box.step"])
    b = _load(files["box_inch.step"])
    assert np.allclose(a.bounds, b.bounds, atol=1e-9, rtol=0)
    assert np.allclose(a.bounds[1, :2], [100, 60], atol=1e-9, rtol=0)


def test_design_json_keys(files):
    r = run_cli("design", files["box.step"], "--json")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    for k in ("bounds", "area_mm2", "patches", "triangles", "faces", "trimmed_faces",
              "height_field", "height_field_report", "units", "min_radius_of_curvature_mm",
              "min_concave_radius_mm"):
        assert k in rep, k
    assert rep["units"] == "mm" and rep["file_units"] == "mm"
    assert rep["height_field"] is True and rep["height_field_report"]["footprint_area_lost_mm2"] == 0
    assert rep["trimmed_faces"] == [2] and rep["patches"] >= 2 and rep["triangles"] is None


def test_bad_step_exits_2_one_line(tmp_path, files):
    bad = tmp_path / "cut.step"
    bad.write_bytes(files["box.step"].read_bytes()[:3000])
    curves = tmp_path / "curves.step"   # a file with no surfaces: one edge
    write_shape(BRepBuilderAPI_MakeEdge(gp_Pnt(0, 0, 0), gp_Pnt(1, 2, 3)).Edge(), curves)
    junk = tmp_path / "junk.igs"
    junk.write_text("this is not IGES\n")
    for p in (bad, tmp_path / "missing.step", curves, junk):
        r = run_cli("design", p)
        assert r.returncode == 2
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and str(p) in lines[0] and "Traceback" not in r.stderr, r.stderr


def test_missing_ocp_exits_2_saying_how_to_install(files):
    code = ("import sys; sys.modules['OCP'] = None; from sim.cli import main; "
            f"sys.exit(main(['design', {str(files['box.step'])!r}]))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "pip install 'dexelmill[cad]'" in lines[0], r.stderr


def test_undercut_is_reported_and_the_skin_is_the_first_face_from_above(tmp_path):
    """A 40 x 40 x 20 block with a slot 10..30 x 0..20 x 5..10 cut in from its side: the slot's
    floor (z = 5) faces +Z but lies under the top (z = 20): 400 mm^2 of footprint is undercut."""
    block = BRepPrimAPI_MakeBox(gp_Pnt(0, 0, 0), 40, 40, 20).Shape()
    slot = BRepPrimAPI_MakeBox(gp_Pnt(10, -1, 5), 20, 21, 5).Shape()
    p = tmp_path / "slot.step"
    write_shape(BRepAlgoAPI_Cut(block, slot).Shape(), p)
    r = run_cli("design", p, "--json")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    hf = rep["height_field_report"]
    assert rep["height_field"] is False
    assert abs(hf["footprint_area_lost_mm2"] - 400.0) <= 1e-6 * 400
    floor = [f["face"] for f in rep["face_list"] if f["surface"] == "Geom_Plane"
             and f["face"] in [u["face"] for u in hf["undercut_faces"]]]
    assert len(floor) == 1
    design = load_design(p)
    rng = np.random.default_rng(2)
    x, y = rng.uniform(0, 40, 500), rng.uniform(0, 40, 500)
    q = make_height_field(design).query(x, y)
    zr, _ = ray_reference(read_back(p), x, y, 100.0)
    assert np.allclose(q.z, zr, atol=1e-9, rtol=0) and np.allclose(q.z, 20.0, atol=1e-9, rtol=0)


def _two_holes_part(land, r=4.0, yc=30.3):
    """The box's B-spline top with two through holes of radius ``r`` side by side, ``land``
    mm of top face between them: (shape, x of the land's middle)."""
    part = _bspline_top_box()
    for cx in (40.0, 40.0 + 2 * r + land):
        cyl = BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(cx, yc, -1), gp_Dir(0, 0, 1)), r, 60).Shape()
        part = BRepAlgoAPI_Cut(part, cyl).Shape()
    return part, 40.0 + r + land / 2


@pytest.mark.parametrize("land", [0.2, 0.05])
def test_a_thin_land_between_holes_is_design(tmp_path, land):
    """A land far narrower than the seed tessellation's quads (about 1 mm) is found: every
    point that OCP's ray meets on it is design, with OCP's height; the holes are not."""
    shape, xc = _two_holes_part(land)
    path = tmp_path / "land.step"
    write_shape(shape, path)
    rng = np.random.default_rng(3)
    x = np.concatenate([np.full(401, xc), xc + rng.uniform(-land / 2 - 0.8, land / 2 + 0.8, 1500)])
    y = np.concatenate([np.linspace(26.3, 34.3, 401), 30.3 + rng.uniform(-4, 4, 1500)])
    q = make_height_field(load_design(path)).query(x, y)
    zr, _ = ray_reference(read_back(path), x, y, 100.0)
    hit = np.isfinite(zr)
    assert hit.sum() > 900 and (~hit).sum() > 300      # both the land and the holes sampled
    assert np.array_equal(q.inside, hit), np.count_nonzero(q.inside != hit)
    assert np.max(np.abs(q.z[hit] - zr[hit])) < 1e-6


def test_normal_deviation_goes_on_across_the_top_faces_seams(files):
    """Points above and below the box's B-spline top near the edges between its Bezier
    pieces: the signed distance is OCP's own projection on the face's surface
    (GeomAPI_ProjectPointOnSurf, signed by the upward normal), and no point's closest point
    stays clamped on an edge between two pieces of the face (the solve goes on across it)."""
    from OCP.BRep import BRep_Tool
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
    from OCP.GeomLProp import GeomLProp_SLProps

    from sim.analysis.deviation import _signed_distance_query

    path = files["box.step"]
    design = _load(path)
    top = max(ocp_faces(read_back(path)),
              key=lambda f: BRep_Tool.Surface_s(f).DynamicType().Name() == "Geom_BSplineSurface")
    surf = BRep_Tool.Surface_s(top)
    assert surf.DynamicType().Name() == "Geom_BSplineSurface"
    nb = design.patch_neighbours()
    rng = np.random.default_rng(11)
    # points of the edges u = 1 and w = 1 between two pieces, offset along the normal by
    # -0.5 .. 0.5 mm and across the edge by up to 0.2 mm
    ks = [k for k in range(len(design.patches)) if nb[k, 1] >= 0 or nb[k, 3] >= 0]
    assert len(ks) >= 10
    P = []
    for k in ks:
        for e in (1, 3):
            if nb[k, e] < 0:
                continue
            t = rng.uniform(0.05, 0.95, 12)
            u, w = (np.ones_like(t), t) if e == 1 else (t, np.ones_like(t))
            d = design.evaluate(np.full(t.size, k), u, w)
            n = np.cross(d.Su, d.Sw)
            n /= np.linalg.norm(n, axis=1, keepdims=True)
            n *= np.sign(n[:, 2:3])
            across = d.Su if e == 1 else d.Sw
            across = across / np.linalg.norm(across, axis=1, keepdims=True)
            P.append(d.S + n * rng.uniform(-0.5, 0.5, (t.size, 1))
                     + across * rng.uniform(-0.2, 0.2, (t.size, 1)))
    P = np.concatenate(P)
    # on the top face: away from the hole (r 6 at (25, 30)), the pocket and the box's sides
    x, y = P[:, 0], P[:, 1]
    on_top = (np.hypot(x - 25, y - 30) > 7) & ~((x > 54) & (x < 86) & (y > 14) & (y < 46)) \
        & (x > 1) & (x < 99) & (y > 1) & (y < 59)
    P = P[on_top]
    edge = np.zeros(len(P), bool)
    d, ins, _ = _signed_distance_query(design, make_height_field(design), P[:, 0], P[:, 1],
                                       P[:, 2], edge_out=edge)
    assert ins.all() and len(P) > 150, len(P)
    ref = np.empty(len(P))
    for i, p in enumerate(P):
        pr = GeomAPI_ProjectPointOnSurf(gp_Pnt(*map(float, p)), surf)
        f = pr.NearestPoint()
        uu, vv = pr.LowerDistanceParameters()
        sl = GeomLProp_SLProps(surf, uu, vv, 1, 1e-9)
        nz = sl.Normal()
        s = (p[0] - f.X()) * nz.X() + (p[1] - f.Y()) * nz.Y() + (p[2] - f.Z()) * nz.Z()
        ref[i] = math.copysign(pr.LowerDistance(), s * (1 if nz.Z() >= 0 else -1))
    assert not edge.any(), np.count_nonzero(edge)
    assert np.max(np.abs(d - ref)) < 1e-7, np.max(np.abs(d - ref))
