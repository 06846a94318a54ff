"""Canonical moves: the move record shared by the G-code interpreter, the planner's
statistics and the simulator, and the pure statistics of a move array.

Moves are a NumPy structured array of :data:`MOVE_DTYPE`, one row per canonical motion, in
machine millimetres (``kind`` one of :data:`RAPID`, :data:`LINEAR`, :data:`CW`, :data:`CCW`).
The G-code interpreter (``sim.gcode``) produces them; the planner (``cam.plan.planner``) times
its own programs with :func:`machining_time` without reaching up into ``sim``.

Machining-time model (:func:`machining_time`): every feed move takes its exact path length
(helices included) divided by its feed rate; every rapid its length divided by the rapid rate
(a straight, coordinated rapid at one rate, as LinuxCNC plans G0 in a line); dwells (G4, G82,
G89) add their time. Acceleration is ignored, so the figure is a lower bound; feed moves with a
zero feed are timed at the rapid rate (LinuxCNC's rs274 rejects them).

``line`` is the 1-based source line in the file numbered ``file`` (0 = the main program,
k > 0 = the k-th subroutine file the interpreter opened; ``sim.gcode.Program.files``).
"""
from __future__ import annotations

import numpy as np

__all__ = ["MOVE_DTYPE", "RAPID", "LINEAR", "CW", "CCW", "arc_geometry", "path_lengths",
           "machining_time", "move_counts"]

MOVE_DTYPE = np.dtype([
    ("kind", "i1"), ("start", "f8", (3,)), ("end", "f8", (3,)), ("center", "f8", (3,)),
    ("plane", "i1"), ("turns", "i4"), ("feed", "f8"), ("tool", "i4"), ("line", "i4"),
    ("offset", "f8", (3,)), ("file", "i2"),
])
RAPID, LINEAR, CW, CCW = 0, 1, 2, 3

# plane -> (first axis, second axis, normal axis): arcs turn counter-clockwise (G3) from the
# first axis toward the second, i.e. positively about the normal (XY: Z, ZX: Y, YZ: X)
_PLANE_AXES = {17: (0, 1, 2), 18: (2, 0, 1), 19: (1, 2, 0)}


# ---------------------------------------------------------------------- arc geometry
def arc_geometry(moves: np.ndarray):
    """For each move: (r0, r1, sweep, axial) — start and end radius in the arc plane, the
    signed sweep angle (positive counter-clockwise about the plane normal; full circles and
    extra turns included, LinuxCNC's convention) and the travel along the normal. Zeros for
    lines."""
    n = len(moves)
    r0 = np.zeros(n)
    r1 = np.zeros(n)
    sweep = np.zeros(n)
    axial = np.zeros(n)
    arcs = moves["kind"] >= CW
    if not arcs.any():
        return r0, r1, sweep, axial
    m = moves[arcs]
    ia = np.empty(len(m), int)
    ib = np.empty(len(m), int)
    inn = np.empty(len(m), int)
    for p, (a, b, c) in _PLANE_AXES.items():
        sel = m["plane"] == p
        ia[sel], ib[sel], inn[sel] = a, b, c
    k = np.arange(len(m))
    s, e, c = m["start"], m["end"], m["center"]
    u0, v0 = s[k, ia] - c[k, ia], s[k, ib] - c[k, ib]
    u1, v1 = e[k, ia] - c[k, ia], e[k, ib] - c[k, ib]
    t0 = np.arctan2(v0, u0)
    t1 = np.arctan2(v1, u1)
    ccw = m["kind"] == CCW
    two_pi = 2 * np.pi
    sw_ccw = np.where(t1 <= t0, t1 + two_pi, t1) - t0 + two_pi * m["turns"]
    sw_cw = np.where(t1 >= t0, t1 - two_pi, t1) - t0 - two_pi * m["turns"]
    r0[arcs] = np.hypot(u0, v0)
    r1[arcs] = np.hypot(u1, v1)
    sweep[arcs] = np.where(ccw, sw_ccw, sw_cw)
    axial[arcs] = e[k, inn] - s[k, inn]
    return r0, r1, sweep, axial


def _lengths(moves):
    d = moves["end"] - moves["start"]
    length = np.sqrt((d * d).sum(axis=1))
    arcs = moves["kind"] >= CW
    if arcs.any():
        r0, r1, sweep, axial = arc_geometry(moves)
        planar = np.abs(sweep) * 0.5 * (r0 + r1)   # exact for circles; spirals: mean radius
        length = np.where(arcs, np.hypot(planar, axial), length)
    return length


def path_lengths(moves: np.ndarray) -> dict:
    """Exact path lengths in mm: ``{"feed": ..., "rapid": ...}`` (arcs and helices exact)."""
    length = _lengths(moves)
    rapid = moves["kind"] == RAPID
    return {"feed": float(length[~rapid].sum()), "rapid": float(length[rapid].sum())}


def machining_time(moves: np.ndarray, rapid_rate_mm_min: float = 5000.0, *,
                   dwell_s: float = 0.0) -> float:
    """Machining time in seconds: sum of length/feed over feed moves, length/rapid rate over
    rapids, plus ``dwell_s`` (pass ``Program.dwell_s``). No acceleration limits (a lower
    bound); zero-feed moves are timed at the rapid rate."""
    if rapid_rate_mm_min <= 0:
        raise ValueError("rapid rate must be positive")
    length = _lengths(moves)
    rate = np.where((moves["kind"] == RAPID) | (moves["feed"] <= 0), rapid_rate_mm_min,
                    moves["feed"])
    return float((length / rate).sum() * 60.0 + dwell_s)


def move_counts(moves: np.ndarray) -> dict:
    """``{"total", "rapid", "linear", "arc"}`` move counts."""
    k = moves["kind"]
    return {"total": int(len(moves)), "rapid": int((k == RAPID).sum()),
            "linear": int((k == LINEAR).sum()), "arc": int((k >= CW).sum())}
