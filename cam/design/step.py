"""STEP and IGES designs through OpenCascade (the ``dexelmill[cad]`` extra, import ``OCP``).

Reading (:func:`load_cad`):

1. The file is read by ``STEPControl_Reader`` / ``IGESControl_Reader``; OpenCascade converts
   lengths to millimetres (the file's unit is reported).
2. Every face is converted exactly: ``BRepBuilderAPI_NurbsConvert`` (which converts the UV
   trims too), ``GeomConvert.SurfaceToBSplineSurface_s``, periodic directions opened,
   ``Segment`` to the face's UV box, then ``GeomConvert_BSplineSurfaceToBezierSurface``: one
   rational Bezier patch per knot span. The patches are checked against OpenCascade's own
   evaluation of the B-spline (and, by distance, of the original analytic surface).
3. Each face keeps its trimming loops (outer and inner wires, in wire order, through each
   edge's pcurve), sampled until the surface at every UV chord's midpoint is within
   ``TRIM_TOL_MM`` of the 3-D edge; a face whose only loop is its UV box is untrimmed.
4. The 3-axis design is the skin seen from +Z: the shape is meshed (``BRepMesh``), and a face
   is used when a vertical ray from above meets one of its upward-facing triangles first
   (outward normals of solids; either side for open shells). Upward-facing triangles that
   a ray meets after another face are undercut: their faces and projected area are reported.

Writing (:func:`write_step`): each Bezier patch of a design as a face (``Geom_BezierSurface``).
"""
from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np

from cam.errors import InputError

TRIM_TOL_MM = 1e-5
INSTALL_HINT = ("reading STEP/IGES needs OpenCascade: pip install 'dexelmill[cad]' "
                "(the cadquery-ocp-novtk wheel; Debian also needs libgl1 libx11-6)")


class CadError(InputError):
    """A STEP/IGES file that cannot be used."""


def _ocp(fname):
    try:
        import OCP  # noqa: F401
        from OCP.STEPControl import STEPControl_Reader  # noqa: F401
    except ImportError as exc:
        raise CadError(f"{INSTALL_HINT} ({exc})", file=fname) from None


@contextlib.contextmanager
def quiet():
    """Silence OpenCascade's C-level stdout/stderr (the transfer statistics)."""
    import sys
    sys.stdout.flush()
    sys.stderr.flush()
    saved = os.dup(1), os.dup(2)
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, null):
            os.close(fd)


# ------------------------------------------------------------------------------ reading
def read_shape(fname: str):
    """(TopoDS_Shape, file length unit name) of a STEP or IGES file."""
    from OCP.IFSelect import IFSelect_RetDone

    ext = Path(fname).suffix.lower()
    if not Path(fname).exists():
        raise CadError("no such design file", file=fname)
    if ext in (".step", ".stp"):
        from OCP.STEPControl import STEPControl_Reader
        reader = STEPControl_Reader()
    else:
        from OCP.IGESControl import IGESControl_Reader
        reader = IGESControl_Reader()
    with quiet():
        status = reader.ReadFile(fname)
    if status != IFSelect_RetDone:
        raise CadError(f"not a readable {'STEP' if ext in ('.step', '.stp') else 'IGES'} file "
                       f"(truncated or corrupt?): reader status {status.name}", file=fname)
    units = "mm"
    try:
        if ext in (".step", ".stp"):
            import OCP.collections as C
            a, b, c = (C.Sequence_TCollection_AsciiString() for _ in range(3))
            reader.FileUnits(a, b, c)
            if a.Length():
                units = a.Value(1).ToCString()
        else:
            units = reader.Model().GlobalSection().UnitName().ToCString()
    except Exception:  # unit names are informative only; lengths are converted by the reader
        pass
    units = _unit_name(units)
    with quiet():
        n = reader.TransferRoots()
    if n == 0:
        raise CadError("no shape could be transferred from the file", file=fname)
    shape = reader.OneShape()
    if shape is None or shape.IsNull():
        raise CadError("the file holds no shape", file=fname)
    return shape, units


def _unit_name(name: str) -> str:
    """Canonical length unit name of a file ("mm", "inch", "m", ... as written otherwise)."""
    n = name.strip().strip("'").lower()
    table = {"mm": "mm", "millimetre": "mm", "millimeter": "mm", "in": "inch", "inch": "inch",
             "inches": "inch", "m": "m", "metre": "m", "meter": "m", "cm": "cm",
             "centimetre": "cm", "ft": "ft", "foot": "ft", "um": "um", "micrometre": "um"}
    return table.get(n, n)


def faces_of(shape) -> list:
    from OCP.TopAbs import TopAbs_FACE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    out = []
    e = TopExp_Explorer(shape, TopAbs_FACE)
    while e.More():
        out.append(TopoDS.Face(e.Current()))
        e.Next()
    return out


_KEEP: list = []


def convert_face(face):
    """Exact rational Bezier patches of a face: (nurbs face, [(BezierPatch, (U0, U1, V0, V1))],
    B-spline surface, UV bounds, surface type name)."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepBuilderAPI import BRepBuilderAPI_NurbsConvert
    from OCP.BRepTools import BRepTools
    from OCP.Geom import Geom_BSplineSurface
    from OCP.GeomConvert import GeomConvert, GeomConvert_BSplineSurfaceToBezierSurface
    from OCP.TopoDS import TopoDS
    import OCP.collections as C

    from cam.design.bezier import BezierPatch

    kind = BRep_Tool.Surface_s(face).DynamicType().Name()
    if kind in ("Geom_BSplineSurface", "Geom_BezierSurface"):
        # already polynomial/rational in its own parameters: NurbsConvert would only rebuild
        # the edges' curves (seconds for a face with many trimming edges), the same surface
        nf = face
    else:
        conv = BRepBuilderAPI_NurbsConvert(face, True)
        nf = TopoDS.Face(conv.Shape())  # (OCP returns a reference into conv: keep conv alive)
        _KEEP.append(conv)
    bs = GeomConvert.SurfaceToBSplineSurface_s(BRep_Tool.Surface_s(nf))
    bs = bs.Copy()  # (OCP returns it as Geom_BSplineSurface)
    u0, u1, v0, v1 = BRepTools.UVBounds_s(nf)
    if bs.IsUPeriodic():
        bs.SetUNotPeriodic()
    if bs.IsVPeriodic():
        bs.SetVNotPeriodic()
    su0, su1, sv0, sv1 = bs.Bounds()
    cu0, cu1, cv0, cv1 = max(u0, su0), min(u1, su1), max(v0, sv0), min(v1, sv1)
    eps = 1e-12 * max(1.0, abs(su1 - su0), abs(sv1 - sv0))
    if cu0 > su0 + eps or cu1 < su1 - eps or cv0 > sv0 + eps or cv1 < sv1 - eps:
        bs.Segment(cu0, cu1, cv0, cv1)
    cv = GeomConvert_BSplineSurfaceToBezierSurface(bs)
    nu, nv = cv.NbUPatches(), cv.NbVPatches()
    uk = C.Array1_double(1, nu + 1)
    vk = C.Array1_double(1, nv + 1)
    cv.UKnots(uk)
    cv.VKnots(vk)
    uk = [uk.Value(i + 1) for i in range(nu + 1)]
    vk = [vk.Value(i + 1) for i in range(nv + 1)]
    out = []
    for i in range(nu):
        for j in range(nv):
            p = cv.Patch(i + 1, j + 1)
            a, b = p.NbUPoles(), p.NbVPoles()
            P = np.empty((a, b, 3))
            W = np.empty((a, b))
            for ia in range(a):
                for jb in range(b):
                    q = p.Pole(ia + 1, jb + 1)
                    P[ia, jb] = q.X(), q.Y(), q.Z()
                    W[ia, jb] = p.Weight(ia + 1, jb + 1)
            rational = not np.allclose(W, W.flat[0], rtol=0, atol=1e-15)
            out.append((BezierPatch(P, W if rational else None), (uk[i], uk[i + 1], vk[j], vk[j + 1])))
    return nf, out, bs, (cu0, cu1, cv0, cv1), kind


def _face_eval(pl, U, V):
    """Points of a face at face parameters (U, V), through its Bezier patches ``pl`` (a grid
    of knot spans: the span of each point by binary search, clamped at the ends)."""
    U = np.asarray(U, float)
    V = np.asarray(V, float)
    box = np.array([b for _, b in pl])
    ub, vb = np.unique(box[:, 0]), np.unique(box[:, 2])
    i = np.clip(np.searchsorted(ub, U, side="right") - 1, 0, len(ub) - 1)
    j = np.clip(np.searchsorted(vb, V, side="right") - 1, 0, len(vb) - 1)
    cell = {(int(a), int(c)): k for k, (a, c) in enumerate(zip(np.searchsorted(ub, box[:, 0]),
                                                              np.searchsorted(vb, box[:, 2])))}
    key = i * len(vb) + j
    out = np.empty((U.size, 3))
    for kk in np.unique(key):
        m = key == kk
        p, (u0, u1, v0, v1) = pl[cell[(int(kk // len(vb)), int(kk % len(vb)))]]
        out[m] = p.evaluate((U[m] - u0) / (u1 - u0), (V[m] - v0) / (v1 - v0), order=0).S
    return out


def _bspline_numpy(curve):
    """A NumPy evaluator ts -> (N, D) of a non-periodic (rational) B-spline curve (OCP
    ``Geom_BSplineCurve`` or ``Geom2d_BSplineCurve``), or None for any other curve."""
    name = curve.DynamicType().Name() if curve is not None else ""
    if name not in ("Geom_BSplineCurve", "Geom2d_BSplineCurve") or curve.IsPeriodic():
        return None
    from scipy.interpolate import BSpline

    D = 3 if name == "Geom_BSplineCurve" else 2
    ks = curve.KnotSequence()
    knots = np.array([ks.Value(i) for i in range(ks.Lower(), ks.Upper() + 1)])
    xyz = (lambda p: (p.X(), p.Y(), p.Z())) if D == 3 else (lambda p: (p.X(), p.Y()))
    P = np.array([xyz(curve.Pole(i)) for i in range(1, curve.NbPoles() + 1)])
    w = (np.array([curve.Weight(i) for i in range(1, curve.NbPoles() + 1)]) if curve.IsRational()
         else np.ones(len(P)))
    f = BSpline(knots, np.hstack([P * w[:, None], w[:, None]]), curve.Degree(), extrapolate=False)

    def ev(ts):
        h = f(np.asarray(ts, float))
        return h[:, :D] / h[:, D:]
    return ev


def _vectorised(curve, ocp_eval, probe):
    """The NumPy evaluator of ``curve`` when it reproduces OCP's own adaptor ``ocp_eval`` at the
    parameters ``probe`` within 1e-12 (relative to the coordinates), else ``ocp_eval``."""
    try:
        ev = _bspline_numpy(curve)
    except Exception:  # an OCP binding without one of the accessors: OCP's adaptor then
        ev = None
    if ev is None:
        return ocp_eval
    ref = ocp_eval(probe)
    got = ev(probe)
    scale = 1.0 + float(np.max(np.abs(ref)))
    if not np.all(np.isfinite(got)) or float(np.max(np.abs(got - ref))) > 1e-12 * scale:
        return ocp_eval
    return ev


def _edge_samples(edge, face, pl, tol: float):
    """UV polygon of one oriented edge on a face (wire order) and its 3-D points: uniform in
    the edge's parameter, as many as make the surface at every UV chord's midpoint lie within
    ``tol`` of the 3-D edge (the sag falls as 1/n^2: one predicted jump, then doubling)."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepAdaptor import BRepAdaptor_Curve, BRepAdaptor_Curve2d
    from OCP.TopAbs import TopAbs_REVERSED

    c2 = BRepAdaptor_Curve2d(edge, face)
    t0, t1 = c2.FirstParameter(), c2.LastParameter()
    if edge.Orientation() == TopAbs_REVERSED:
        t0, t1 = t1, t0
    degenerate = BRep_Tool.Degenerated_s(edge)
    c3 = None if degenerate else BRepAdaptor_Curve(edge)

    def uv_ocp(ts):
        return np.array([(lambda p: (p.X(), p.Y()))(c2.Value(t)) for t in ts])

    def xyz_ocp(ts):
        return np.array([(lambda p: (p.X(), p.Y(), p.Z()))(c3.Value(t)) for t in ts])

    probe = np.linspace(t0, t1, 7)
    uv = _vectorised(BRep_Tool.CurveOnSurface_s(edge, face, 0.0, 0.0), uv_ocp, probe)
    xyz = None if degenerate else _vectorised(BRep_Tool.Curve_s(edge, 0.0, 0.0), xyz_ocp, probe)

    if degenerate:
        ts = np.linspace(t0, t1, 9)
        return uv(ts), None
    n = 16
    for _ in range(12):
        ts = np.linspace(t0, t1, n + 1)
        P2 = uv(ts)
        mid = 0.5 * (P2[:-1] + P2[1:])
        err = float(np.max(np.linalg.norm(_face_eval(pl, mid[:, 0], mid[:, 1])
                                          - xyz(0.5 * (ts[:-1] + ts[1:])), axis=1)))
        if err <= tol or n >= 1 << 15:
            break
        n = int(min(1 << 15, max(2 * n, np.ceil(n * np.sqrt(err / tol) * 1.2))))
    P3 = xyz(ts)
    # the edge's extremes in x, y, z, refined between samples (for the design's bounds)
    from scipy.optimize import minimize_scalar

    lo_t, hi_t = min(t0, t1), max(t0, t1)
    extra = []
    for c in range(3):
        for sign in (1.0, -1.0):
            i = int(np.argmin(sign * P3[:, c]))
            a, b = ts[max(i - 1, 0)], ts[min(i + 1, len(ts) - 1)]
            a, b = max(min(a, b), lo_t), min(max(a, b), hi_t)
            if b > a:
                r = minimize_scalar(lambda t: sign * c3.Value(t).Coord(c + 1), bounds=(a, b),
                                    method="bounded", options=dict(xatol=1e-9 * (b - a), maxiter=60))
                extra.append(xyz_ocp([r.x])[0])
    return P2, np.vstack([P3] + extra) if extra else P3


def face_loops(nface, pl, tol: float = TRIM_TOL_MM):
    """Closed UV polygons of a face's wires (outer first) and the 3-D edge points; ``pl`` the
    face's Bezier patches (the surface the polygons are checked on)."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepTools import BRepTools, BRepTools_WireExplorer
    from OCP.TopAbs import TopAbs_WIRE
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopoDS import TopoDS

    outer = BRepTools.OuterWire_s(nface)
    loops, pts3 = [], []
    e = TopExp_Explorer(nface, TopAbs_WIRE)
    while e.More():
        wire = TopoDS.Wire(e.Current())
        ex = BRepTools_WireExplorer(wire, nface)
        poly = []
        while ex.More():
            P2, P3 = _edge_samples(ex.Current(), nface, pl, tol)
            poly.append(P2 if not poly else P2[1:])
            if P3 is not None:
                pts3.append(P3)
            ex.Next()
        if poly:
            lp = np.concatenate(poly)
            lp = np.vstack([lp, lp[:1]])
            if wire.IsSame(outer):
                loops.insert(0, lp)
            else:
                loops.append(lp)
        e.Next()
    return loops, (np.concatenate(pts3) if pts3 else np.zeros((0, 3)))


def _is_box(loop, box, rtol=1e-9) -> bool:
    u0, u1, v0, v1 = box
    area_box = (u1 - u0) * (v1 - v0)
    x, y = loop[:, 0], loop[:, 1]
    a = 0.5 * abs(float(np.sum(x[:-1] * y[1:] - x[1:] * y[:-1])))
    on = ((np.abs(x - u0) <= rtol * (1 + abs(u0)) * 1e3) | (np.abs(x - u1) <= rtol * (1 + abs(u1)) * 1e3)
          | (np.abs(y - v0) <= rtol * (1 + abs(v0)) * 1e3) | (np.abs(y - v1) <= rtol * (1 + abs(v1)) * 1e3))
    return bool(on.all()) and abs(a - area_box) <= 1e-7 * area_box


def skin(shape, faces, diag: float):
    """Which faces a vertical ray from above meets first (module doc, step 4).

    Returns (used face indices, report dict)."""
    from cam.open3d_stub import load as _load_open3d
    o3d = _load_open3d()
    from OCP.BRep import BRep_Tool
    from OCP.BRepMesh import BRepMesh_IncrementalMesh
    from OCP.TopAbs import TopAbs_REVERSED, TopAbs_SOLID
    from OCP.TopExp import TopExp_Explorer
    from OCP.TopLoc import TopLoc_Location

    from OCP.BRepBuilderAPI import BRepBuilderAPI_Copy

    solid = TopExp_Explorer(shape, TopAbs_SOLID).More()
    defl = max(1e-3 * diag, 1e-4)
    # mesh a copy: converting faces of a meshed shape crashes OCP 8 (NurbsConvert)
    cp = BRepBuilderAPI_Copy(shape)
    _KEEP.append(cp)
    shape = cp.Shape()
    faces = faces_of(shape)
    mesher = BRepMesh_IncrementalMesh(shape, defl, False, 0.2, True)
    _KEEP.append(mesher)
    V, T, owner = [], [], []
    off = 0
    for k, f in enumerate(faces):
        loc = TopLoc_Location()
        tri = BRep_Tool.Triangulation_s(f, loc)
        if tri is None:
            continue
        tr = loc.Transformation()
        nodes = np.array([(lambda p: (p.X(), p.Y(), p.Z()))(tri.Node(i + 1).Transformed(tr))
                          for i in range(tri.NbNodes())])
        tt = np.array([tri.Triangle(i + 1).Get() for i in range(tri.NbTriangles())], np.int64) - 1
        if f.Orientation() == TopAbs_REVERSED:
            tt = tt[:, ::-1]
        V.append(nodes)
        T.append(tt + off)
        owner.append(np.full(len(tt), k))
        off += len(nodes)
    if not T:
        return [], dict(checked_points=0, undercut_faces=[], footprint_area_lost_mm2=0.0,
                        solid=solid, mesh_deflection_mm=defl)
    V = np.concatenate(V)
    T = np.concatenate(T)
    owner = np.concatenate(owner)
    a, b, c = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    nrm = np.cross(b - a, c - a)
    nn = np.linalg.norm(nrm, axis=1)
    nz = np.where(nn > 0, nrm[:, 2] / np.where(nn > 0, nn, 1), 0.0)
    up = nz > 1e-6 if solid else np.abs(nz) > 1e-6
    cen = (a + b + c) / 3.0
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)), o3d.core.Tensor(T.astype(np.uint32)))
    iu = np.nonzero(up)[0]
    top = float(V[:, 2].max()) + 1.0
    rays = np.zeros((iu.size, 6), np.float32)
    rays[:, 0], rays[:, 1], rays[:, 2], rays[:, 5] = cen[iu, 0], cen[iu, 1], top, -1.0
    r = scene.cast_rays(o3d.core.Tensor(rays))
    prim = r["primitive_ids"].numpy().astype(np.int64)
    t = r["t_hit"].numpy().astype(float)
    hitok = np.isfinite(t)
    zhit = top - t
    first = np.where(hitok, owner[np.where(hitok, prim, 0)], -1)
    visible = (first == owner[iu]) | (zhit <= cen[iu, 2] + 4 * defl)
    used = sorted({int(k) for k in owner[iu[visible]]})
    hidden = iu[~visible]
    parea = 0.5 * np.abs(nrm[:, 2])
    lost = {}
    for i in hidden:
        lost[int(owner[i])] = lost.get(int(owner[i]), 0.0) + float(parea[i])
    over = {}
    for i, j in zip(hidden, first[~visible]):
        over.setdefault(int(owner[i]), set()).add(int(j))
    uc = [dict(face=k, hidden_by=sorted(over[k]), area_mm2=v) for k, v in sorted(lost.items())]
    return used, dict(checked_points=int(iu.size), undercut_faces=uc,
                      footprint_area_lost_mm2=float(sum(lost.values())), solid=bool(solid),
                      mesh_deflection_mm=defl)


def _check_patches(bs, orig_surf, patches, n: int = 4):
    """Largest distance (mm) of the patches from OCP's B-spline (same parameters) and from the
    original surface (by projection: analytic faces change parameterisation)."""
    from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf
    from OCP.gp import gp_Pnt

    e_bs = e_orig = 0.0
    t = (np.arange(n) + 0.5) / n
    U, W = np.meshgrid(t, t, indexing="ij")
    for p, (u0, u1, v0, v1) in patches:
        S = p.evaluate(U, W, order=0).S.reshape(-1, 3)
        for (uu, ww), s in zip(zip(U.ravel(), W.ravel()), S):
            q = bs.Value(u0 + uu * (u1 - u0), v0 + ww * (v1 - v0))
            e_bs = max(e_bs, float(np.linalg.norm(s - (q.X(), q.Y(), q.Z()))))
            if orig_surf is not None:
                pr = GeomAPI_ProjectPointOnSurf(gp_Pnt(*map(float, s)), orig_surf)
                if pr.NbPoints():
                    e_orig = max(e_orig, float(pr.LowerDistance()))
    return e_bs, e_orig


def _analytic_wall(face) -> bool:
    """A vertical wall known from its analytic type: a plane
    whose normal is horizontal, a cylinder whose axis is vertical (no area seen from +Z)."""
    from OCP.BRepAdaptor import BRepAdaptor_Surface
    from OCP.GeomAbs import GeomAbs_Cylinder, GeomAbs_Plane

    s = BRepAdaptor_Surface(face, True)
    t = s.GetType()
    if t == GeomAbs_Plane:
        return abs(s.Plane().Axis().Direction().Z()) < 1e-12
    if t == GeomAbs_Cylinder:
        return abs(abs(s.Cylinder().Axis().Direction().Z()) - 1.0) < 1e-12
    return False


def _vertical(pl, n: int = 9) -> bool:
    """Whether every patch of a face is a vertical wall (|n_z| < 1e-9 on an n x n grid):
    such faces have no area seen from +Z."""
    for p, _ in pl:
        _, _, d = p.grid(n, n, order=1)
        c = np.cross(d.Su, d.Sw)
        nn = np.linalg.norm(c, axis=-1)
        ok = nn > 0
        if ok.any() and np.max(np.abs(c[..., 2][ok]) / nn[ok]) > 1e-9:
            return False
    return True


def load_cad(path):
    """Read a STEP/IGES file as a :class:`cam.design.trimmed.TrimmedDesign` (module doc)."""
    fname = os.fspath(path)
    if not Path(fname).exists():
        raise CadError("no such design file", file=fname)
    _ocp(fname)
    from OCP.BRep import BRep_Tool
    from OCP.Bnd import Bnd_Box
    from OCP.BRepBndLib import BRepBndLib

    from cam.design.trimmed import TrimmedDesign

    shape, units = read_shape(fname)
    faces = faces_of(shape)
    if not faces:
        raise CadError("the file holds no surfaces (no faces)", file=fname)
    box = Bnd_Box()
    BRepBndLib.Add_s(shape, box)
    diag = float(box.CornerMin().Distance(box.CornerMax()))
    used, skin_report = skin(shape, faces, diag)
    if not used:
        raise CadError("no face of the shape faces +Z (nothing a 3-axis tool could cut)", file=fname)
    patches, pface, pbox, loops, edges, finfo = [], [], [], {}, [], []
    warnings = []
    e_bs = e_orig = 0.0
    for k, f in enumerate(faces):
        entry = dict(face=k, used=k in used)
        try:
            kind = BRep_Tool.Surface_s(f).DynamicType().Name()
        except Exception:
            kind = "unknown"
        entry["surface"] = kind
        if k not in used:
            finfo.append(entry)
            continue
        if _analytic_wall(f):
            entry.update(used=False, vertical=True)
            finfo.append(entry)
            continue
        try:
            nf, pl, bs, uvbox, kind = convert_face(f)
            lps, p3 = face_loops(nf, pl)
        except Exception as exc:  # OCP raises Standard_Failure subclasses
            warnings.append(f"face {k} ({kind}) skipped: cannot convert it ({exc})")
            entry["used"] = False
            entry["skipped"] = str(exc)
            finfo.append(entry)
            continue
        if _vertical(pl):
            entry.update(used=False, vertical=True)
            finfo.append(entry)
            continue
        orig = None if kind.startswith("Geom_BSpline") or kind.startswith("Geom_Bezier") \
            else BRep_Tool.Surface_s(f)
        eb, eo = _check_patches(bs, orig, pl)
        e_bs, e_orig = max(e_bs, eb), max(e_orig, eo)
        trimmed = not (len(lps) == 1 and _is_box(lps[0], uvbox))
        if trimmed and lps:
            loops[k] = lps
        entry.update(patches=len(pl), trimmed=trimmed, loops=len(lps),
                     inner_loops=max(0, len(lps) - 1))
        finfo.append(entry)
        for p, b in pl:
            patches.append(p)
            pface.append(k)
            pbox.append(b)
        if len(p3):
            edges.append(p3)
    if not patches:
        raise CadError("no usable face (every +Z face failed to convert)", file=fname)
    info = dict(format="STEP" if Path(fname).suffix.lower() in (".step", ".stp") else "IGES",
                file_units=units, faces=finfo, face_count=len(faces), used_faces=sorted(set(pface)),
                trimmed_faces=sorted(loops), skin=skin_report, warnings=warnings,
                conversion_error_mm=e_bs, analytic_distance_mm=e_orig,
                trim_tolerance_mm=TRIM_TOL_MM)
    return TrimmedDesign(name=Path(fname).stem, patches=patches, source=fname,
                         patch_face=np.array(pface), patch_box=np.array(pbox), loops=loops,
                         edge_points=np.concatenate(edges) if edges else None, info=info,
                         trim_tol_mm=TRIM_TOL_MM)


# ------------------------------------------------------------------------------ writing
def bezier_face(patch):
    """A TopoDS_Face of one BezierPatch (rational when it has weights)."""
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeFace
    from OCP.Geom import Geom_BezierSurface
    from OCP.gp import gp_Pnt
    import OCP.collections as C

    n, m = patch.degree
    P = C.Array2_gp_Pnt(1, n + 1, 1, m + 1)
    for i in range(n + 1):
        for j in range(m + 1):
            P.SetValue(i + 1, j + 1, gp_Pnt(*map(float, patch.points[i, j])))
    if patch.weights is None:
        s = Geom_BezierSurface(P)
    else:
        W = C.Array2_double(1, n + 1, 1, m + 1)
        for i in range(n + 1):
            for j in range(m + 1):
                W.SetValue(i + 1, j + 1, float(patch.weights[i, j]))
        s = Geom_BezierSurface(P, W)
    return BRepBuilderAPI_MakeFace(s, 1e-9).Face()


def write_shape(shape, path, unit: str = "MM") -> None:
    """Write a shape to STEP or IGES (by suffix) atomically, quietly; ``unit`` "MM" or "INCH"."""
    from OCP.IFSelect import IFSelect_RetDone
    from OCP.Interface import Interface_Static

    from cam.fileio import atomic_path

    ext = Path(path).suffix.lower()
    with atomic_path(path) as tmp, quiet():
        if ext in (".step", ".stp"):
            from OCP.STEPControl import STEPControl_AsIs, STEPControl_Writer
            w = STEPControl_Writer()
            Interface_Static.SetCVal_s("write.step.unit", unit)
            w.Transfer(shape, STEPControl_AsIs)
            ok = w.Write(str(tmp)) == IFSelect_RetDone
        else:
            from OCP.IGESControl import IGESControl_Writer
            w = IGESControl_Writer(unit, 1)
            w.AddShape(shape)
            w.ComputeModel()
            ok = bool(w.Write(str(tmp)))
        if not ok:
            raise OSError(f"{path}: OpenCascade could not write the file")


def write_step(design, path) -> None:
    """Write a Bezier design's patches as faces of a STEP (or IGES) file."""
    from OCP.BRep import BRep_Builder
    from OCP.TopoDS import TopoDS_Compound

    _ocp(os.fspath(path))
    comp = TopoDS_Compound()
    bld = BRep_Builder()
    bld.MakeCompound(comp)
    for p in design.patches:
        bld.Add(comp, bezier_face(p))
    write_shape(comp, path)
