"""G-code in, canonical moves out: the public face of dexelmill's RS274NGC interpreter.

>>> prog = parse_string("G21 G90\\nG0 X0 Y0 Z5\\nG1 Z-1 F100\\nG2 X10 I5\\nM2\\n")
>>> move_counts(prog.moves)
{'total': 3, 'rapid': 1, 'linear': 1, 'arc': 1}

Meaning follows LinuxCNC 2.9's interpreter (``../shared/tools/lcnc``), the reference the
conformance tests compare against row for row. Moves are a NumPy structured array of
:data:`MOVE_DTYPE`, one row per canonical motion (canned cycles and G28/G30 expanded), in
machine millimetres: coordinates = program coordinates + ``offset`` (the active G5x + G92
origin). Arcs stay exact (centre, plane, direction, extra turns; ``center`` is (0, 0, 0) for
lines and rapids, ``feed`` is 0 for rapids); :func:`linearize` turns them into chords for
consumers that need straight segments. ``tool`` is the T number in the spindle (after M6 /
M61), -1 for none (also after ``T0 M6``, LinuxCNC's empty spindle).

Machining-time model (:func:`machining_time`): every feed move takes its exact path length
(helices included) divided by its feed rate; every rapid its length divided by the rapid rate
(a straight, coordinated rapid at one rate, as LinuxCNC plans G0 in a line); dwells (G4, G82,
G89) add their time. Acceleration is ignored, so the figure is a lower bound; feed moves with a
zero feed are timed at the rapid rate (LinuxCNC's rs274 rejects them).

The package: ``lexer`` (words, expressions, parameters, errors with FILE:LINE:COL),
``scan`` (the vectorised scan of plain G0/G1 runs), ``interp`` (machine state and block
execution); this module is their public face. The move record and its statistics live in
:mod:`cam.moves` (the planner times its programs with them) and are re-exported here.
May import: ``cam.moves``, ``cam.errors``; nothing else of dexelmill.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cam.moves import (_PLANE_AXES, CCW, CW, LINEAR, MOVE_DTYPE, RAPID, arc_geometry,  # noqa: F401
                       machining_time, move_counts, path_lengths)
from sim.gcode.interp import MAX_BLOCKS, Interpreter
from sim.gcode.lexer import GcodeError

__all__ = ["MOVE_DTYPE", "RAPID", "LINEAR", "CW", "CCW", "GcodeError", "Program",
           "parse_file", "parse_string", "linearize", "path_lengths", "machining_time",
           "move_counts", "arc_geometry", "KIND_NAMES", "PLANE_NAMES"]

KIND_NAMES = {RAPID: "rapid", LINEAR: "linear", CW: "cw", CCW: "ccw"}
PLANE_NAMES = {17: "xy", 18: "zx", 19: "yz"}


@dataclass
class Program:
    """An interpreted program: ``moves`` (MOVE_DTYPE array), ``warnings`` (one line each),
    ``source`` (file name), ``tools_used`` (T numbers loaded by M6/M61, in order; T0 is
    LinuxCNC's empty spindle, tool -1 in the moves, and is not listed),
    ``dwell_s`` (total G4/G82/G89 dwell), ``lines`` (source line count), ``files`` (the
    program then every subroutine file opened; a move's ``file`` field indexes it)."""
    moves: np.ndarray
    warnings: list = field(default_factory=list)
    source: str = "<string>"
    tools_used: list = field(default_factory=list)
    dwell_s: float = 0.0
    lines: int = 0
    files: list = field(default_factory=list)


def parse_string(text: str, filename: str = "<string>", *, block_delete: bool = False,
                 lenient: bool = False, keep_going: bool = False, units: str = "mm",
                 subroutines=(), max_blocks: int = MAX_BLOCKS, tools=None) -> Program:
    """Interpret G-code ``text``. ``units`` is the start-up unit ("mm" = G21, "inch" = G20).

    Raises :class:`GcodeError` (``FILE:LINE:COL: message``); with ``keep_going`` it reads on
    and the error's ``errors`` lists all of them. With ``lenient``, recognised but
    unsimulated features (cutter compensation, o-word subroutines, tapping...) give warnings
    instead of errors. ``block_delete`` skips blocks starting with ``/``. ``subroutines``:
    directories searched, in order, for ``NAME.ngc`` when ``O<NAME> call`` names a
    subroutine the program does not define (LinuxCNC's SUBROUTINE_PATH). ``max_blocks``:
    executed blocks after which a looping program stops with an error. ``tools``: tool
    number -> diameter in mm (or -> a cutter with ``diameter``) for G41/G42 cutter radius
    compensation; without it every tool has diameter 0, as in the reference's default table."""
    interp = Interpreter(filename, block_delete=block_delete, lenient=lenient,
                         keep_going=keep_going, units=units, subroutines=subroutines,
                         max_blocks=max_blocks, tool_diameters=tool_diameters(tools))
    moves = interp.run(text)
    return Program(moves=moves, warnings=interp.warnings, source=str(filename),
                   tools_used=list(interp.tools_used), dwell_s=interp.dwell,
                   lines=text.count("\n") + (0 if text.endswith("\n") or not text else 1),
                   files=[s.name for s in interp.sources])


def parse_file(path, *, block_delete: bool = False, lenient: bool = False,
               keep_going: bool = False, units: str = "mm", subroutines=(),
               max_blocks: int = MAX_BLOCKS, tools=None) -> Program:
    """Interpret the G-code file at ``path`` (see :func:`parse_string`)."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise GcodeError(f"cannot read G-code file: {exc.strerror or exc}", str(path)) from None
    text = data.decode("utf-8", errors="replace")
    return parse_string(text, str(path), block_delete=block_delete, lenient=lenient,
                        keep_going=keep_going, units=units, subroutines=subroutines,
                        max_blocks=max_blocks, tools=tools)


def tool_diameters(tools):
    """{tool number: diameter mm} from a mapping of numbers to diameters or cutters."""
    if tools is None:
        return None
    return {int(k): float(getattr(v, "diameter", v)) for k, v in dict(tools).items()}


def linearize(moves: np.ndarray, chord_tol: float = 1e-3):
    """Straight segments for the moves: ``(segments (N, 2, 3) float64, move_index (N,) int32)``.

    Lines and rapids give one segment each; arcs (helices and spirals included) are split
    into equal-angle chords whose chord error is at most ``chord_tol`` mm. Segments are in
    move order and each ends exactly where the next begins."""
    if chord_tol <= 0:
        raise ValueError("chord_tol must be positive")
    n = len(moves)
    arcs = moves["kind"] >= CW
    counts = np.ones(n, np.int64)
    if arcs.any():
        r0, r1, sweep, axial = arc_geometry(moves)
        rmax = np.maximum(r0, r1)
        ratio = np.clip(1.0 - chord_tol / np.maximum(rmax, 1e-300), -1.0, 1.0)
        step = 2.0 * np.arccos(ratio)          # largest angle with sagitta <= chord_tol
        step = np.where(step > 0, step, np.pi / 2)
        step = np.minimum(step, np.pi / 2)
        na = np.ceil(np.abs(sweep) / step - 1e-9).astype(np.int64)
        counts = np.where(arcs, np.maximum(na, 1), 1)
    total = int(counts.sum())
    move_index = np.repeat(np.arange(n, dtype=np.int32), counts)
    seg = np.empty((total, 2, 3))
    lines = ~arcs
    first = np.concatenate(([0], np.cumsum(counts)[:-1]))
    seg[first[lines], 0] = moves["start"][lines]
    seg[first[lines], 1] = moves["end"][lines]
    if arcs.any():
        ai = np.flatnonzero(arcs)
        m = moves[ai]
        cnt = counts[ai]
        # parameter t of every arc point (start and ends of each chord)
        owner = np.repeat(np.arange(len(ai)), cnt)
        local = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        t_end = (local + 1) / cnt[owner]
        t_start = local / cnt[owner]
        pts = []
        for t in (t_start, t_end):
            pts.append(_arc_points(m, owner, t, r0[ai], r1[ai], sweep[ai], axial[ai]))
        rows = np.repeat(first[ai], cnt) + local
        seg[rows, 0] = pts[0]
        seg[rows, 1] = pts[1]
        # exact end points (no drift): first chord starts at start, last ends at end
        seg[first[ai], 0] = m["start"]
        seg[first[ai] + cnt - 1, 1] = m["end"]
    return seg, move_index


def _arc_points(m, owner, t, r0, r1, sweep, axial):
    out = np.empty((len(t), 3))
    plane = m["plane"][owner]
    c = m["center"][owner]
    s = m["start"][owner]
    for p, (a, b, nrm) in _PLANE_AXES.items():
        sel = plane == p
        if not sel.any():
            continue
        o = owner[sel]
        tt = t[sel]
        t0 = np.arctan2(s[sel, b] - c[sel, b], s[sel, a] - c[sel, a])
        ang = t0 + sweep[o] * tt
        rad = r0[o] + (r1[o] - r0[o]) * tt
        out[sel, a] = c[sel, a] + rad * np.cos(ang)
        out[sel, b] = c[sel, b] + rad * np.sin(ang)
        out[sel, nrm] = s[sel, nrm] + axial[o] * tt
    return out


def moves_to_rows(moves: np.ndarray, files=None):
    """CSV lines (DESIGN.md ``moves`` columns, header first): end point and arc centre in mm
    relative to the active origin (as LinuxCNC reports them); centre and feed columns are
    empty for lines and rapids respectively; ``file`` is empty for the main program and the
    subroutine file's path (``files``, :attr:`Program.files`) for blocks read from one."""
    out = ["line,kind,x,y,z,cx,cy,cz,plane,turns,feed,tool,file"]
    names = [""] + [str(f) for f in (files or [])[1:]]
    rel = (moves["end"] - moves["offset"]).tolist()
    cen = (moves["center"] - moves["offset"]).tolist()
    cols = zip(moves["line"].tolist(), moves["kind"].tolist(), rel, cen,
               moves["plane"].tolist(), moves["turns"].tolist(), moves["feed"].tolist(),
               moves["tool"].tolist(), moves["file"].tolist())
    for line, kind, (x, y, z), (cx, cy, cz), plane, turns, feed, tool, fi in cols:
        c = f"{cx:.6f},{cy:.6f},{cz:.6f}" if kind >= CW else ",,"
        fd = "" if kind == RAPID else f"{feed:.10g}"
        out.append(f"{line},{KIND_NAMES[kind]},{x:.6f},{y:.6f},{z:.6f},{c},"
                   f"{PLANE_NAMES[plane]},{turns},{fd},{tool},{_csv_field(names[fi])}")
    return out


def _csv_field(text: str) -> str:
    if any(c in text for c in ',"\n'):
        return '"' + text.replace('"', '""') + '"'
    return text
