"""Triangles of B-rep faces from OpenCascade's mesher (``BRepMesh``), trims included.

:func:`triangulate` meshes faces with ``BRepMesh_IncrementalMesh`` at a linear deflection
(mm, absolute) and returns their triangles in millimetres, oriented with the faces (a
reversed face's triangles are flipped, so normals point out of a solid). The mesher meshes
each face inside its trimming loops, with its boundary vertices on the 3-D edges, so a hole or
pocket is a hole in the mesh. The deflection it reports is the largest of the faces'
``Poly_Triangulation.Deflection()``: the distance it measured between triangles and surface.

:func:`mesh_used_faces` does this for the faces a STEP/IGES design uses (its +Z skin, as
:func:`cam.design.step.load_cad` chose them), read again from the design's source file.
"""
from __future__ import annotations

import numpy as np


def triangulate(shape, faces, deflection_mm: float, angular_rad: float = 0.5):
    """Mesh ``shape`` at ``deflection_mm``; (V (N, 3) mm, T (M, 3) int, owner (M,) index into
    ``faces`` of each triangle, largest face deflection in mm). Faces that get no
    triangulation (degenerate) contribute nothing."""
    from OCP.BRep import BRep_Tool
    from OCP.BRepMesh import BRepMesh_IncrementalMesh
    from OCP.TopAbs import TopAbs_REVERSED
    from OCP.TopLoc import TopLoc_Location

    mesher = BRepMesh_IncrementalMesh(shape, float(deflection_mm), False, float(angular_rad), True)
    mesher.Perform()
    V, T, owner = [], [], []
    off = 0
    defl = 0.0
    for k, f in enumerate(faces):
        loc = TopLoc_Location()
        tri = BRep_Tool.Triangulation_s(f, loc)
        if tri is None or tri.NbTriangles() == 0:
            continue
        tr = loc.Transformation()
        nodes = np.empty((tri.NbNodes(), 3))
        for i in range(tri.NbNodes()):
            p = tri.Node(i + 1).Transformed(tr)
            nodes[i] = p.X(), p.Y(), p.Z()
        tt = np.array([tri.Triangle(i + 1).Get() for i in range(tri.NbTriangles())], np.int64) - 1
        if f.Orientation() == TopAbs_REVERSED:
            tt = tt[:, ::-1]
        defl = max(defl, float(tri.Deflection()))
        V.append(nodes)
        T.append(tt + off)
        owner.append(np.full(len(tt), k))
        off += len(nodes)
    if not T:
        return np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int64), 0.0
    return np.concatenate(V), np.concatenate(T), np.concatenate(owner), defl


def mesh_used_faces(design, chord_tol: float):
    """(V, T, owner face, measured deflection mm) of the used faces of a STEP/IGES design,
    meshed within ``chord_tol`` mm by OpenCascade from ``design.source``."""
    from OCP.BRep import BRep_Builder
    from OCP.TopoDS import TopoDS_Compound

    from cam.design.step import faces_of, read_shape

    shape, _ = read_shape(design.source)
    faces = faces_of(shape)
    used = [int(k) for k in design.info.get("used_faces", [])]
    comp = TopoDS_Compound()
    b = BRep_Builder()
    b.MakeCompound(comp)
    for k in used:
        b.Add(comp, faces[k])
    V, T, own, defl = triangulate(comp, [faces[k] for k in used], chord_tol)
    return V, T, np.asarray(used, np.int64)[own] if len(own) else own, defl


__all__ = ["triangulate", "mesh_used_faces"]
