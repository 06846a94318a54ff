"""The exact machined surface and the thickness along the design normal: re-exported from
:mod:`cam.swept` (which the planner uses too), plus :func:`from_moves` (it reads G-code moves,
so it lives here, above ``cam``)."""
from __future__ import annotations

import numpy as np

from cam.swept import (RAY_SAMPLES, RAY_TOL, MachinedSurface, Thickness,  # noqa: F401
                       envelope_pairs)


def from_moves(moves, radius_per_move, corner_per_move, top, chord_tol=1e-3, **kw):
    """A :class:`MachinedSurface` of parsed moves (arcs as chords within ``chord_tol`` mm);
    the cutter radius / corner (mm) of each move."""
    from sim import gcode
    segs, seg_move = gcode.linearize(moves, chord_tol=chord_tol)
    R = np.asarray(radius_per_move, float)[seg_move]
    r = np.asarray(corner_per_move, float)[seg_move]
    return MachinedSurface(segs, seg_move, R, r, top, **kw)


__all__ = ["MachinedSurface", "Thickness", "envelope_pairs", "from_moves"]
