"""DXF surface meshes through ezdxf: ``3DFACE``, ``POLYFACE`` and ``POLYMESH`` entities (the
thesis's MATLAB -> DXF -> SURFCAM route) become a :class:`cam.design.mesh.MeshDesign`.

A 3DFACE is a triangle (its third and fourth vertices equal) or a quadrilateral (split along
its 0-2 diagonal). POLYFACE and POLYMESH polylines go through ``ezdxf.render.MeshBuilder``;
their polygons are fanned into triangles. Other entities are skipped with a warning. The
drawing's ``$INSUNITS`` (1 inch, 4 mm, 5 cm, 6 m; 0 or absent: mm assumed) scales to mm.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from cam.design.mesh import MeshError, make_mesh_design

INSUNITS = {0: ("mm (assumed)", 1.0), 1: ("inch", 25.4), 2: ("ft", 304.8), 4: ("mm", 1.0),
            5: ("cm", 10.0), 6: ("m", 1000.0), 13: ("um", 1e-3)}
SURFACE_TYPES = ("3DFACE", "POLYLINE", "MESH")


def load_dxf(path):
    """Read the surface entities of a DXF file's modelspace as a MeshDesign."""
    import ezdxf
    from ezdxf.render import MeshBuilder

    fname = os.fspath(path)
    if not Path(fname).exists():
        raise MeshError("no such design file", file=fname)
    try:
        doc = ezdxf.readfile(fname)
    except (IOError, ezdxf.DXFStructureError, ezdxf.DXFError) as exc:
        raise MeshError(f"not a readable DXF file: {exc}", file=fname) from None
    code = int(doc.header.get("$INSUNITS", 0) or 0)
    if code not in INSUNITS:
        raise MeshError(f"unsupported $INSUNITS {code} (use mm, cm, m, inch or ft)", file=fname)
    units, scale = INSUNITS[code]
    V, F, skipped = [], [], {}
    off = 0

    def add(verts, faces):
        nonlocal off
        V.append(np.asarray(verts, float).reshape(-1, 3))
        F.append(np.asarray(faces, np.int64).reshape(-1, 3) + off)
        off += len(V[-1])

    for e in doc.modelspace():
        t = e.dxftype()
        if t == "3DFACE":
            p = [tuple(e.dxf.get(f"vtx{i}")) for i in range(4)]
            if p[2] == p[3]:
                add(p[:3], [[0, 1, 2]])
            else:
                add(p, [[0, 1, 2], [0, 2, 3]])
        elif t == "POLYLINE" and (e.is_poly_face_mesh or e.is_polygon_mesh):
            mb = MeshBuilder.from_polyface(e)
            tris = [[f[0], f[i], f[i + 1]] for f in mb.faces for i in range(1, len(f) - 1)]
            if tris:
                add([tuple(v) for v in mb.vertices], tris)
        elif t == "MESH":
            mb = MeshBuilder.from_mesh(e)
            tris = [[f[0], f[i], f[i + 1]] for f in mb.faces for i in range(1, len(f) - 1)]
            if tris:
                add([tuple(v) for v in mb.vertices], tris)
        else:
            skipped[t] = skipped.get(t, 0) + 1
    warnings = [f"skipped {n} {t} entit{'y' if n == 1 else 'ies'} (not a surface)"
                for t, n in sorted(skipped.items())]
    if not F:
        raise MeshError("no 3DFACE, POLYFACE or POLYMESH entity in the modelspace"
                        + (f" ({'; '.join(warnings)})" if warnings else ""), file=fname)
    return make_mesh_design(np.concatenate(V) * scale, np.concatenate(F), fname, "DXF",
                            units=units, warnings=warnings)
