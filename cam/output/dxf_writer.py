"""DXF export (ezdxf) of a planned tool path: CC and CL polylines on separate layers.

Layers: ``CC`` (cutter-contact points on the design, one 3-D polyline per run of contact along a
pass), ``CL`` (tool-tip path, one 3-D polyline per pass), ``LINKS`` (the moves joining passes).
This is how the thesis carried its MATLAB paths into SURFCAM.
"""
from __future__ import annotations

import numpy as np

__all__ = ["write_dxf"]


def _runs(mask):
    """(start, stop) index ranges of the True runs of a boolean array."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]))


def write_dxf(toolpath, path) -> dict:
    import ezdxf
    from pathlib import Path

    from cam.fileio import atomic_path

    doc = ezdxf.new("R2010")
    doc.units = ezdxf.units.MM
    doc.layers.add("CC", color=1)
    doc.layers.add("CL", color=5)
    doc.layers.add("LINKS", color=8)
    msp = doc.modelspace()
    n_cc = n_cl = 0
    prev_end = None
    for p in toolpath.passes:
        cl = np.asarray(p.cl, float)
        if len(cl) >= 2:
            msp.add_polyline3d([tuple(map(float, v)) for v in cl], dxfattribs={"layer": "CL"})
            n_cl += 1
        if prev_end is not None and len(cl):
            msp.add_line(tuple(map(float, prev_end)), tuple(map(float, cl[0])),
                         dxfattribs={"layer": "LINKS"})
        if len(cl):
            prev_end = cl[-1]
        cc = np.asarray(p.cc, float)
        ok = np.all(np.isfinite(cc), axis=1) & np.asarray(p.on_design, bool)
        for a, b in _runs(ok):
            if b - a >= 2:
                msp.add_polyline3d([tuple(map(float, v)) for v in cc[a:b]], dxfattribs={"layer": "CC"})
                n_cc += 1
            elif b - a == 1:
                msp.add_point(tuple(map(float, cc[a])), dxfattribs={"layer": "CC"})
                n_cc += 1
    with atomic_path(path) as tmp:
        doc.saveas(str(Path(tmp)))
    return {"path": str(path), "cc_polylines": n_cc, "cl_polylines": n_cl}
