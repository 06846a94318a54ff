"""G-code for LinuxCNC / Fanuc-style 3-axis controls from a planned :class:`cam.plan.planner.ToolPath`.

Layout::

    %
    (dexelmill finishing program: design, cutter, tolerance, scallop)
    G21 G90 G17 G40 G49 G80 G94
    T1 M6
    S10000 M3
    G0 X.. Y..           over the first point (from home, the top of Z travel)
    G0 Z<clearance>
    G1 Z.. F<plunge>     plunge to the first CL point
    G1 X.. Y.. Z.. F<feed>   the passes, zig-zag linked by feed moves outside the footprint
    ...
    G0 Z<clearance>      retract
    M5
    M30
    %

No line numbers, one motion per block, modal G1/F written once per change, coordinates with
``decimals`` places (default 4, 0.1 µm).  Consecutive points that coincide after rounding are
dropped.  Files are written atomically (``cam.fileio.atomic_path``).
"""
from __future__ import annotations

import numpy as np

__all__ = ["gcode_text", "write_gcode"]


def _fmt(v: float, decimals: int) -> str:
    s = f"{v:.{decimals}f}"
    if "." in s:
        s = s.rstrip("0").rstrip(".")
    if s in ("-0", ""):
        s = "0"
    return s


def gcode_text(toolpath, decimals: int = 4, program_name: str | None = None) -> tuple[str, int]:
    """The program text and its number of blocks (lines between the two ``%``)."""
    tp = toolpath
    cut = tp.cutter
    from cam.plan.cutter_location import cutter_spec
    spec = cutter_spec(cut)
    out = ["%"]
    name = program_name or tp.design_name
    safe = "".join(ch if ch not in "()" else " " for ch in str(name))[:60]
    out.append(f"(dexelmill finishing: {safe})")
    out.append(f"(tool {spec}, strategy {tp.strategy}, tolerance {tp.tolerance:g} mm, "
               f"scallop {tp.scallop:g} mm)")
    out.append("G21 G90 G17 G40 G49 G80 G94")
    out.append(f"T{int(tp.tool_number)} M6")
    out.append(f"S{_fmt(tp.spindle, 0)} M3")
    f = lambda v: _fmt(float(v), decimals)  # noqa: E731
    clear = tp.clearance
    first_cl = next((np.asarray(p.cl, float)[0] for p in tp.passes if len(p.cl)), None)
    if first_cl is not None:
        # xy first (from home, at the top of Z travel), then down to the clearance plane:
        # the order CAM systems use (SURFCAM: G00 X Y, then G43 Z)
        out.append(f"G0 X{f(round(first_cl[0], decimals))} Y{f(round(first_cl[1], decimals))}")
    out.append(f"G0 Z{f(clear)}")
    last = None
    modal = None
    feed_now = None
    first = True
    for k, p in enumerate(tp.passes):
        cl = np.round(np.asarray(p.cl, float), decimals)
        if len(cl) == 0:
            continue
        if first:
            out.append(f"G1 Z{f(cl[0, 2])} F{_fmt(tp.plunge_feed, 1)}")
            modal, feed_now = 1, tp.plunge_feed
            last = cl[0].copy()
            first = False
            start = 1
        else:
            start = 0
        for pt in cl[start:]:
            words = []
            for ax, i in (("X", 0), ("Y", 1), ("Z", 2)):
                if last is None or pt[i] != last[i]:
                    words.append(f"{ax}{f(pt[i])}")
            if not words:
                continue
            blk = " ".join(words)
            if modal != 1:
                blk = "G1 " + blk
                modal = 1
            if feed_now != tp.feed:
                blk += f" F{_fmt(tp.feed, 1)}"
                feed_now = tp.feed
            out.append(blk)
            last = pt
    out.append(f"G0 Z{f(clear)}")
    out.append("M5")
    out.append("M30")
    out.append("%")
    text = "\n".join(out) + "\n"
    return text, len(out) - 2


def write_gcode(toolpath, path, decimals: int = 4) -> dict:
    """Write the program atomically; returns {"path", "gcode_blocks", "file_bytes"}."""
    from pathlib import Path

    from cam.fileio import atomic_path

    text, blocks = gcode_text(toolpath, decimals=decimals)
    data = text.encode("ascii", "replace")
    with atomic_path(path) as tmp:
        Path(tmp).write_bytes(data)
    return {"path": str(path), "gcode_blocks": blocks, "file_bytes": len(data)}
