"""The RS274NGC interpreter behind :mod:`sim.gcode`: machine state, block execution and a
vectorised fast path for runs of plain ``G0``/``G1`` blocks.

Semantics follow LinuxCNC 2.9's interpreter (the reference the tests compare against):
positions are kept, as LinuxCNC keeps them, in program units relative to the active origin
(G5x + G92); moves are emitted in machine millimetres (program coordinates + origin).

Execution order inside a block is LinuxCNC's: comment, feed mode, F, S, T, M6/M61, spindle,
coolant, G4, plane, units, cutter compensation, tool length, coordinate system, path control,
distance modes, retract mode, G10/G28/G30/G92 (group 0), motion, then M0/M1/M2/M30.
"""
from __future__ import annotations

import math
import os
import re

import numpy as np

from cam.moves import CCW, CW, LINEAR, MOVE_DTYPE, RAPID  # noqa: F401
from sim.gcode.compiled import FastReader
from sim.gcode.cutcomp import CutterComp
from sim.gcode.lexer import G_GROUP, M_GROUP, BlockError, GcodeError, clean_line, column_of
from sim.gcode.oword import Flow
from sim.gcode.params import SystemParams
from sim.gcode.scan import scan
from sim.gcode.splines import nurbs_points


MM_PER_INCH = 25.4
# LinuxCNC interp_internal.hh tolerances (program units)
RADIUS_TOL = {1.0: 0.00005 * MM_PER_INCH, MM_PER_INCH: 0.00005}
SPIRAL_ABS_TOL = {1.0: 2 * 0.01 * math.sqrt(2), MM_PER_INCH: 2 * 0.001 * math.sqrt(2)}
SPIRAL_REL_TOL = 0.001
TINY = 1e-12
G83_RAPID_DELTA_INCH = 0.010

UNSUPPORTED_G = {
    70: "lathe diameter mode",
    80: "lathe radius mode", 171: "UVW plane", 181: "UVW plane", 191: "UVW plane",
    331: "rigid tapping",
    760: "threading cycle",
    740: "left-hand tapping cycle", 840: "tapping cycle", 860: "boring cycle",
    870: "back boring cycle", 880: "boring cycle",
    950: "feed per revolution",
}
CYCLES = {730, 810, 820, 830, 850, 890}
PROBES = {382, 383, 384, 385}
AXIS_USERS = {100, 280, 300, 920, 431}       # non-motion codes that take the axis words
SPLINES = {50, 51, 52}
MOTION_SIMULATED = {0, 10, 20, 30, 330, 800} | CYCLES | SPLINES
UNSUPPORTED_M = {19: "spindle orientation"}

# plane -> (first axis, second axis, normal axis), offset letters (LinuxCNC's arc order)
PLANES = {17: (0, 1, 2, "I", "J", "K"), 18: (2, 0, 1, "K", "I", "J"), 19: (1, 2, 0, "J", "K", "I")}
AXES = "XYZ"
FAST_MIN_RUN = 12
CHUNK_LINES = 1 << 15
MAX_BLOCKS = 10 ** 8
_N_WORD = re.compile(r"N[0-9.]*")
_QUICK = frozenset("XYZF")                   # the words of a block _quick() can run


class Source:
    """One G-code file: its name, raw lines, and the vectorised scan of each chunk of
    CHUNK_LINES lines (computed when first needed, the last one kept)."""

    def __init__(self, name: str, text: str):
        self.name = name
        lines = text.split("\n")
        if lines and lines[-1] == "":
            lines.pop()
        self.lines = lines
        self.eof_line = max(text.count("\n") + (0 if text.endswith("\n") or not text else 1), 1)
        self._scan_k = -1
        self._scan = None
        self._complex = None

    def scan(self, k: int):
        if k != self._scan_k:
            part = self.lines[k * CHUNK_LINES:(k + 1) * CHUNK_LINES]
            self._scan = scan("\n".join(part) + "\n", len(part))
            # run[j]: how many plain lines start at line j of the chunk (0: j is complex)
            cx = np.asarray(self._scan["complex"], dtype=np.int64)
            at = np.arange(len(part))
            ends = np.append(cx, len(part))[np.searchsorted(cx, at)]
            self._complex = (ends - at).tolist()
            self._scan_k = k
        return self._scan, self._complex


def _gname(code: int) -> str:
    return f"G{code // 10}" + (f".{code % 10}" if code % 10 else "")


class Interpreter:
    def __init__(self, filename="<string>", block_delete=False, lenient=False,
                 keep_going=False, units="mm", subroutines=(), max_blocks=MAX_BLOCKS,
                 tool_diameters=None):
        if units not in ("mm", "inch"):
            raise ValueError("units must be 'mm' or 'inch'")
        self.file = str(filename)
        self.subroutines = [str(d) for d in subroutines]
        self.max_blocks = int(max_blocks)
        self.blocks = 0
        self.sources = []
        self.src = 0
        self.pc = 0
        self.flow = Flow()
        self.spindle_dir = 0                 # 0 off, 1 cw, -1 ccw
        self.mist = self.flood = False
        self.block_delete = block_delete
        self.lenient = lenient
        self.keep_going = keep_going
        self.scale = MM_PER_INCH if units == "inch" else 1.0
        self.cur = [0.0, 0.0, 0.0]           # program units, relative to the active origin
        self.mpos = (0.0, 0.0, 0.0)          # machine mm of the current point
        self.coord = [[0.0, 0.0, 0.0] for _ in range(9)]   # G54..G59.3 offsets, mm
        self.cs = 0
        self.g92 = [0.0, 0.0, 0.0]           # mm
        self.g92_saved = [0.0, 0.0, 0.0]     # mm (#5211..#5213)
        self.origin = (0.0, 0.0, 0.0)        # mm, coord[cs] + g92
        self.home = {280: [0.0, 0.0, 0.0], 300: [0.0, 0.0, 0.0]}   # machine mm
        self.plane = 17
        self.absolute = True
        self.ijk_absolute = False
        self.motion = None                   # None = G80
        self.feed = 0.0                      # program units / min
        self.feed_unset = True               # no F yet: LinuxCNC then allows feed moves
        self.inverse_time = False
        self.spindle = 0.0
        self.css = False                     # G96 constant surface speed (G97: rpm)
        self.selected = 0
        self.selected_set = False
        self.tool = -1
        self.tools_used = []
        self.retract_r = True                # G99 (R plane) is LinuxCNC's start-up mode
        self.cycle_r = self.cycle_cc = self.cycle_p = self.cycle_q = None
        self.cycle_il = None
        self.spline_ij = (0.0, 0.0)          # G5 without I/J: the last G5's -P/-Q
        self.nurbs = []                      # G5.2 control points (x, y, weight)
        self.nurbs_order = 3
        self.dwell = 0.0
        self.params = {}
        self.named = {}
        self.sys = SystemParams(self)
        self.reader = FastReader(self.params, self.named, self.sys.lookup, self.sys.numbered)
        self.rows = []
        self.chunks = []
        self._skip_cache = {}                # raw line -> (text, O index) or False
        self.warnings = []
        self.errors = []
        self.ended = False
        self.percent_mode = False
        self.zero_feed_warned = False
        # tool number -> diameter (mm) for G41/G42; None: every tool has diameter 0 (the
        # reference's default table)
        self.tool_diameters = None if tool_diameters is None else dict(tool_diameters)
        self.comp = CutterComp(self)
        # tool table writes (G10 L1/L10/L11): tool -> [x, y, z] offsets mm, tool -> diameter mm
        self.tool_offsets = {}
        self.tool_written_diameter = {}
        self.tlo = [0.0, 0.0, 0.0]           # tool length offset in force (G43...), mm

    # ------------------------------------------------------------------ driving
    def run(self, text: str):
        """Interpret ``text`` (the main program): lines are read one after another as
        LinuxCNC reads them, runs of plain G0..G3 lines at once through the vectorised scan,
        and O-word flow moves the read position (:mod:`sim.gcode.oword`)."""
        self.sources.append(Source(self.file, text))
        self.src, self.pc = 0, 0
        self.line_base = 0
        try:
            self._loop()
        finally:
            self._flush()
        self.eof_line = self.sources[0].eof_line
        if self.errors:
            first = self.errors[0]
            raise GcodeError(first.message, first.file, first.line, first.col, errors=self.errors)
        moves = np.concatenate(self.chunks) if self.chunks else np.zeros(0, MOVE_DTYPE)
        return moves

    # ---- read position (used by sim.gcode.oword)
    def position(self):
        """(source index, next line index, current 1-based line) of the reader."""
        return self.src, self.pc, self.lineno

    def jump(self, src: int, index: int):
        """Continue reading at 0-based line ``index`` of source ``src``."""
        self.src = src
        self.pc = index
        self.file = self.sources[src].name

    def source_name(self, src: int) -> str:
        return self.sources[src].name

    def open_sub(self, name: str):
        """Index of the source NAME.ngc found on the subroutine path (read once), or None."""
        for k, s in enumerate(self.sources):
            if k and os.path.basename(s.name) == f"{name}.ngc":
                return k
        for d in self.subroutines:
            path = os.path.join(d, f"{name}.ngc")
            if os.path.isfile(path):
                try:
                    with open(path, "rb") as fh:
                        text = fh.read().decode("utf-8", errors="replace")
                except OSError:
                    continue
                self.sources.append(Source(path, text))
                return len(self.sources) - 1
        return None

    def _loop(self):
        flow, comp, sources = self.flow, self.comp, self.sources
        while not self.ended:
            src = sources[self.src]
            i = self.pc
            lines = src.lines
            if i >= len(lines):
                self._eof(src)
                return
            if (flow.skipping_o is None and i > 0 and not self.inverse_time
                    and not comp.side and not comp.arc_not_allowed):
                k = i // CHUNK_LINES
                base = k * CHUNK_LINES
                fast, run = (src._scan, src._complex) if k == src._scan_k else src.scan(k)
                local = i - base
                if run[local] >= FAST_MIN_RUN:
                    self.line_base = base
                    done = self._fast_run(fast, local, local + run[local])
                    if done:
                        self.pc = i + done
                        self.blocks += done
                        if self.blocks > self.max_blocks:
                            self._too_many_blocks()
                        continue
            self.pc = i + 1
            self.blocks += 1
            if self.blocks > self.max_blocks:
                self.lineno = i + 1
                self._too_many_blocks()
            self._line(lines[i], i + 1)

    def _too_many_blocks(self):
        stack = " <- ".join(f"O<{f.sub_name}>" for f in reversed(self.flow.frames[1:]))
        where = f" (in {stack})" if stack else ""
        err = GcodeError(f"more than {self.max_blocks} blocks executed (--max-blocks): the "
                         f"program loops{where}", self.file, self.lineno, None)
        self.errors.append(err)
        self._flush()
        raise GcodeError(err.message, err.file, err.line, err.col, errors=self.errors)

    def _eof(self, src):
        flow = self.flow
        if flow.skipping_to_sub is not None:
            msg = (f"end of file while seeking o-word O<{flow.skipping_to_sub}> from line "
                   f"{flow.skipping_start} (not defined, and no {flow.skipping_to_sub}.ngc on "
                   f"the subroutine path)")
            line = flow.skipping_start     # LinuxCNC reports the line of the call
        else:
            msg = "file ended with no program end (M2/M30)"
            line = src.eof_line
        self._record_error(GcodeError(msg, src.name, line, None))
        self.ended = True

    def _record_error(self, err: GcodeError):
        self.errors.append(err)
        if not self.keep_going:
            self._flush()
            raise GcodeError(err.message, err.file, err.line, err.col, errors=self.errors)

    def _skipped_line(self, raw: str):
        """While LinuxCNC skips to a label it reads only O-word lines."""
        o = self._skip_cache.get(raw)
        if o is None:
            o = self._o_word(raw)
            if len(self._skip_cache) >= 1 << 16:
                self._skip_cache.clear()
            self._skip_cache[raw] = o
        if o:
            text, i = o
            ol = self.flow.read(self.reader, text, i)
            self.flow.control(self, ol, self.src, self.pc - 1, self.lineno)

    def _o_word(self, raw: str):
        """(cleaned text, index of its O) of an O-word line, else False."""
        text, _, _ = clean_line(raw)
        if not text:
            return False
        i = 0
        if text[0] == "/":
            if self.block_delete:
                return False
            i = 1
        if i < len(text) and text[i] == "N":
            i = _N_WORD.match(text, i).end()
        if i < len(text) and text[i] == "O":
            return text, i
        return False

    def _line(self, raw: str, lineno: int):
        self.lineno = lineno
        self.raw = raw
        try:
            if self.flow.skipping_o is not None:
                self._skipped_line(raw)
                return
            b = self.reader.read(raw, self.block_delete)
            if lineno == 1 and b.percent:
                self.percent_mode = True
                return
            if b.deleted:
                return
            if b.percent:
                if self.percent_mode:           # the closing '%' ends the program
                    self.ended = True
                    return
                raise BlockError("bad character '%' used (a '%' line is only allowed "
                                 "first and last)", 0)
            self._execute(b)
        except BlockError as exc:
            msg = exc.message
            if self.flow.level:
                msg += (f" (in O<{self.flow.frames[-1].sub_name}>, called from line "
                        f"{self.flow.frames[0].ret_line})")
            self._record_error(GcodeError(msg, self.file, lineno, column_of(raw, exc.pos)))
        except (OverflowError, ValueError, ZeroDivisionError) as exc:
            self._record_error(GcodeError(f"numeric error: {exc}", self.file, lineno, None))
        except RecursionError:
            self._record_error(GcodeError("expression nested too deeply", self.file, lineno,
                                          None))
        except GcodeError:
            raise
        except Exception as exc:    # safety net: never a traceback for bad input
            self._record_error(GcodeError(f"cannot interpret this block (internal error: "
                                          f"{type(exc).__name__}: {exc})", self.file, lineno,
                                          None))

    def _unsupported(self, word: str, what: str, pos):
        col = column_of(self.raw, pos)
        if self.lenient:
            self.warnings.append(f"{self.file}:{self.lineno}:{col}: warning: {word} ({what}) "
                                 "is not simulated; ignored")
            return
        raise BlockError(f"{word} ({what}) is not simulated; --lenient ignores it with a warning",
                         pos)

    # ------------------------------------------------------------------ output
    def _flush(self):
        if self.rows:
            self.chunks.append(np.array(self.rows, dtype=MOVE_DTYPE))
            self.rows = []

    def emit_queued(self, kind, end, center, turns, feed, line):
        """A move from the cutter-compensation queue (plane coordinates, program units) with
        the line it came from; the current point is the compensation's business."""
        a, b, n = PLANES[self.plane][:3]
        e = [0.0, 0.0, 0.0]
        e[a], e[b], e[n] = end
        c = None
        if center is not None:
            c = [0.0, 0.0, 0.0]
            c[a], c[b] = center
            c[n] = (self.mpos[n] - self.origin[n]) / self.scale
        self._emit(kind, e, c, turns, feed, line=line, set_cur=False)

    def _emit(self, kind, end, center=None, turns=0, feed=0.0, line=None, set_cur=True):
        s = self.scale
        o = self.origin
        e = (end[0] * s + o[0], end[1] * s + o[1], end[2] * s + o[2])
        c = (0.0, 0.0, 0.0) if center is None else (
            center[0] * s + o[0], center[1] * s + o[1], center[2] * s + o[2])
        if kind != RAPID and feed <= 0.0 and not self.zero_feed_warned:
            self.zero_feed_warned = True
            self.warnings.append(f"{self.file}:{self.lineno}: warning: feed move with zero feed "
                                 "rate (LinuxCNC's rs274 rejects this)")
        self.rows.append((kind, self.mpos, e, c, self.plane, turns, feed, self.tool,
                          self.lineno if line is None else line, o, self.src))
        self.mpos = e
        if set_cur:
            self.cur = [end[0], end[1], end[2]]

    def _set_origin(self):
        """Recompute the active origin and keep the tool where it is (LinuxCNC does too)."""
        old = self.origin
        c = self.coord[self.cs]
        new = (c[0] + self.g92[0], c[1] + self.g92[1], c[2] + self.g92[2])
        s = self.scale
        self.cur = [self.cur[i] + (old[i] - new[i]) / s for i in range(3)]
        self.origin = new

    # ------------------------------------------------------------------ fast path
    def _fast_columns(self, text, nlines):
        return scan(text, nlines)

    def _fast_run(self, fast, i, j):
        """Execute plain blocks i..j-1 (0-based line indices) at once; returns how many were
        done (0: let the general path take line i). Anything LinuxCNC would reject (zero feed,
        a bad arc, an I word without G2/G3...) ends the run before that line, so that the
        block reader reports it exactly."""
        if self.inverse_time:
            return 0
        g = fast["g"][i:j]
        cols = {k: (fast[k][0][i:j], fast[k][1][i:j]) for k in "XYZFIJKR"}
        has_axis = cols["X"][0] | cols["Y"][0] | cols["Z"][0]
        stop = j - i
        if self.motion not in (0, 10, 20, 30):
            touched = np.flatnonzero((g >= 0) | has_axis)
            if len(touched) and g[touched[0]] < 0:
                stop = int(touched[0])
        if stop < FAST_MIN_RUN:
            return 0
        n = stop
        idx = np.arange(n)
        g = g[:n]
        has_axis = has_axis[:n]
        # modal motion: forward fill of the G word (-1 = none)
        gi = np.maximum.accumulate(np.where(g >= 0, idx, -1))
        m0 = {10: 1, 20: 2, 30: 3}.get(self.motion, 0)
        mode = np.where(gi >= 0, g[np.maximum(gi, 0)], m0)
        pos = []
        for letter, c0 in zip(AXES, self.cur):
            p, v = cols[letter][0][:n], cols[letter][1][:n]
            if self.absolute:
                fi = np.maximum.accumulate(np.where(p, idx, -1))
                pos.append(np.where(fi >= 0, v[np.maximum(fi, 0)], c0))
            else:
                acc = np.cumsum(np.concatenate(([c0], np.where(p, v, 0.0))))
                pos.append(acc[1:])
        pf, vf = cols["F"][0][:n], cols["F"][1][:n]
        fi = np.maximum.accumulate(np.where(pf, idx, -1))
        feed = np.where(fi >= 0, vf[np.maximum(fi, 0)], self.feed)
        rows = np.flatnonzero(has_axis | (g >= 0))   # G0/G1 alone: a zero-length move
        arcwords = (cols["I"][0] | cols["J"][0] | cols["K"][0] | cols["R"][0])[:n]
        cand = [n]
        moving = has_axis | (g >= 0)
        badword = np.flatnonzero(arcwords & ((mode < 2) | ~moving))  # I/J/K/R, no G2/G3
        if len(badword):
            cand.append(int(badword[0]))
        kind = mode[rows]
        zero = (kind >= 1) & (feed[rows] == 0) & ((fi[rows] >= 0) | (not self.feed_unset))
        if zero.any():
            cand.append(int(rows[np.argmax(zero)]))
        stop = min(cand)
        # arcs: LinuxCNC's centre computation and checks, row by row (exact same code)
        centers = {}
        arc_rows = rows[(kind >= 2) & (rows < stop)]
        if len(arc_rows):
            px_, py_, pz_ = pos
            for r in arc_rows.tolist():
                if r == 0:
                    start = list(self.cur)
                else:
                    start = [float(px_[r - 1]), float(py_[r - 1]), float(pz_[r - 1])]
                end = [float(px_[r]), float(py_[r]), float(pz_[r])]
                words = {k: (float(cols[k][1][r]), None) for k in "XYZIJKR" if cols[k][0][r]}
                try:
                    centers[r] = self._arc_center(20 if mode[r] == 2 else 30, start, end,
                                                  words, None)[0]
                except BlockError:
                    stop = r
                    break
        if stop == 0:
            return 0
        if stop < n:
            n = stop
            mode, feed, fi, gi = mode[:n], feed[:n], fi[:n], gi[:n]
            pos = [p_[:n] for p_ in pos]
            rows = rows[rows < n]
        if len(rows):
            self.cycle_il = None                      # a G0..G3 move ends the cycle level
            self._flush()
            m = len(rows)
            arr = np.zeros(m, MOVE_DTYPE)
            s = self.scale
            o = self.origin
            end = np.empty((m, 3))
            for a in range(3):
                end[:, a] = pos[a][rows] * s + o[a]
            arr["end"] = end
            arr["start"][0] = self.mpos
            arr["start"][1:] = end[:-1]
            kind = mode[rows].astype(np.int8)
            arr["kind"] = kind
            arr["feed"] = np.where(kind >= 1, feed[rows] * s, 0.0)
            if centers:
                where = np.searchsorted(rows, np.fromiter(centers, np.int64))
                c = np.array(list(centers.values()), dtype=np.float64)
                arr["center"][where] = c * s + np.asarray(o)
            arr["plane"] = self.plane
            arr["tool"] = self.tool
            arr["line"] = rows + (self.line_base + i + 1)
            arr["file"] = self.src
            arr["offset"] = o
            if not self.zero_feed_warned and np.any((kind >= 1) & (feed[rows] <= 0)):
                self.lineno = (int(rows[np.argmax((kind >= 1) & (feed[rows] <= 0))])
                               + self.line_base + i + 1)
                self.zero_feed_warned = True
                self.warnings.append(f"{self.file}:{self.lineno}: warning: feed move with zero "
                                     "feed rate (LinuxCNC's rs274 rejects this)")
            self.chunks.append(arr)
            self.mpos = tuple(float(v) for v in end[-1])
        self.cur = [float(pos[a][-1]) for a in range(3)]
        if gi[-1] >= 0:
            self.motion = (0, 10, 20, 30)[int(mode[-1])]
        self.feed = float(feed[-1])
        if fi[-1] >= 0:
            self.feed_unset = False
        self.lineno = self.line_base + i + n
        return n

    # ------------------------------------------------------------------ one block
    def _execute(self, b):
        if b.oword is not None:
            ol = self.flow.read(self.reader, b.text, b.opos)
            self.flow.control(self, ol, self.src, self.pc - 1, self.lineno)
            return
        if not b.g and not b.m and not b.words:         # assignments only (and N)
            for key, value in b.assigns:
                if isinstance(key, str):
                    self.sys.assign(key, value)
                else:
                    self.params[key] = value
            return
        if (not b.m and not b.assigns and len(b.g) <= 1 and self.motion in (None, 0, 10)
                and _QUICK.issuperset(b.words) and not self.comp.side
                and not self.inverse_time and self._quick(b)):
            return
        for key, value in b.assigns:
            if isinstance(key, str):
                self.sys.assign(key, value)
            else:
                self.params[key] = value
        words = b.words
        for code, pos in b.m:
            if code in (98, 99) and self._fanuc(b, code, pos):
                return
        for letter in "ABCUVW":
            if letter in words:
                self._unsupported(f"{letter}{words[letter][0]:g}", "rotary/extra axis",
                                  words[letter][1])
                del words[letter]
        groups = {}
        for code, pos in b.g:
            grp = G_GROUP.get(code)
            if grp is None:
                raise BlockError(f"unknown G code {_gname(code)}", pos)
            if grp == 1 and grp in groups and 800 in (code, groups[1][0]):
                if code == 800:
                    continue                    # LinuxCNC: G80 beside another motion code
                groups.pop(1)                   # is dropped, the other one wins
            if grp in groups:
                raise BlockError(f"two G codes from the same modal group: "
                                 f"{_gname(groups[grp][0])} and {_gname(code)}", pos)
            if code in UNSUPPORTED_G:
                self._unsupported(_gname(code), UNSUPPORTED_G[code], pos)
                if grp == 1:
                    groups[grp] = (-1, pos)     # motion not simulated (lenient)
                continue
            groups[grp] = (code, pos)
        mcodes = {}
        for code, pos in b.m:
            grp = M_GROUP.get(code)
            if grp is None and 100 <= code <= 199:
                self._unsupported(f"M{code}", "user-defined M code", pos)
                continue
            if grp is None:
                raise BlockError(f"unknown M code M{code}", pos)
            if grp in mcodes and grp != 8:
                raise BlockError(f"two M codes from the same modal group: "
                                 f"M{mcodes[grp][0]} and M{code}", pos)
            if code in UNSUPPORTED_M:
                self._unsupported(f"M{code}", UNSUPPORTED_M[code], pos)
                continue
            mcodes.setdefault(grp, (code, pos))
        g0 = groups.get(0, (None, None))[0]
        gmot = groups.get(1, (None, None))[0]
        if g0 == 53 and gmot not in (None, 52):
            raise BlockError("between G5.2 and G5.3 codes, only additional G5.2 codes are "
                             "allowed", groups[0][1])
        axis_words = any(a in words for a in AXES)
        if "@" in words or "^" in words:
            w = words.get("@") or words.get("^")
            if self.plane != 17:
                raise BlockError("cannot use polar coordinate except in G17 plane", w[1])
            if "X" in words:
                raise BlockError("cannot specify both polar coordinate and X word", w[1])
            if "Y" in words:
                raise BlockError("cannot specify both polar coordinate and Y word", w[1])
            axis_words = True
        if (not axis_words and self.motion in (20, 30) and 1 not in groups
                and any(k in words for k in "IJK")):
            axis_words = True       # LinuxCNC: I/J/K alone repeat the modal arc (full circle)
        if groups.get(8, (None,))[0] == 431:
            g0 = g0 if g0 is not None else 431     # G43.1 takes the axis words (offsets)
        if g0 in AXIS_USERS and gmot is not None and gmot >= 0 and axis_words:
            raise BlockError(f"cannot use {_gname(g0)} and {_gname(gmot)} on one line "
                             "(both use axis words)", groups[1][1])
        if gmot == 800 and axis_words and g0 not in AXIS_USERS | {530}:
            raise BlockError("cannot use axis values with G80", groups[1][1])

        # 2. feed mode, 3. F
        fm = groups.get(5)
        if fm:
            if fm[0] in (930, 940):              # LinuxCNC zeroes the feed rate on G93/G94
                self.feed = 0.0
                self.feed_unset = False
            self.inverse_time = fm[0] == 930
        if "F" in words:
            f, pos = words["F"]
            if f < 0:
                raise BlockError("negative F word", pos)
            self.feed = f
            self.feed_unset = False
        # 4. S, 5. T, 6. M6 / M61
        if "S" in words:
            if words["S"][0] < 0:
                raise BlockError("negative spindle speed", words["S"][1])
            self.spindle = words["S"][0]
        if "T" in words:
            t, pos = words["T"]
            if t < 0 or t > 2 ** 31 - 1 or abs(t - round(t)) > 1e-4:
                raise BlockError("T word must be a non-negative integer", pos)
            self.selected = int(round(t))
            self.selected_set = True
        mt = mcodes.get(6)
        if mt:
            if mt[0] == 6:
                if self.comp.side:
                    raise BlockError("cannot change tools with cutter radius compensation on",
                                     mt[1])
                self.tool = self.selected
            else:   # M61 Qn
                if "Q" not in words:
                    raise BlockError("Q word missing with M61", mt[1])
                q = words["Q"][0]
                if q < 0 or q > 2 ** 31 - 1 or abs(q - round(q)) > 1e-4:
                    raise BlockError("Q word must be a non-negative integer with M61", mt[1])
                self.tool = int(round(q))
            if self.tool == 0:
                self.tool = -1                  # T0 is LinuxCNC's empty spindle
            if self.tool >= 0 and self.tool not in self.tools_used:
                self.tools_used.append(self.tool)

        # 7. spindle and M70..M73 (LinuxCNC's group 7), 8. coolant
        ms7 = mcodes.get(7)
        if ms7:
            code = ms7[0]
            if code in (3, 4, 5):
                self.spindle_dir = {3: 1, 4: -1, 5: 0}[code]
            elif code in (70, 73):
                frame = self.flow.frames[-1]
                frame.context = self._context()
                frame.context_valid = True
                if code == 73 and self.flow.level:
                    frame.restore_on_return = True
            elif code == 71:
                self.flow.frames[-1].context_valid = False
            elif code == 72:
                frame = self.flow.frames[-1]
                if not frame.context_valid:
                    raise BlockError("cannot restore context from invalid stack frame - "
                                     "missing M70/M73?", ms7[1])
                self.restore_context(frame.context)
        for code, _ in b.m:
            if code == 7:
                self.mist = True
            elif code == 8:
                self.flood = True
            elif code == 9:
                self.mist = self.flood = False
        # 10. dwell
        if g0 == 40:
            if "P" not in words:
                raise BlockError("dwell time P word missing with G4", groups[0][1])
            if words["P"][0] < 0:
                raise BlockError("negative P word used with G4", words["P"][1])
            self.dwell += words["P"][0]
        if 14 in groups:
            self.css = groups[14][0] == 960
        # 11. plane
        if 2 in groups:
            code, pos = groups[2]
            if self.comp.side:
                if code // 10 != self.plane:
                    raise BlockError("cannot change planes with cutter radius compensation on",
                                     pos)
                if code == 190:
                    raise BlockError("cutter radius compensation allowed only in XY, XZ planes",
                                     pos)
            self.plane = code // 10
        # 12. units
        if 6 in groups:
            new = MM_PER_INCH if groups[6][0] == 200 else 1.0
            if new != self.scale:
                k = self.scale / new
                self.cur = [v * k for v in self.cur]
                self.feed *= k      # (LinuxCNC keeps the canned-cycle R/Z numbers as they are)
                self.comp.scale(k)
                self.scale = new
        # 13. cutter radius compensation (sim.gcode.cutcomp)
        if 7 in groups:
            code, pos = groups[7]
            if code == 400:
                self.comp.turn_off(pos)
            else:
                self.comp.turn_on(code, words, pos, self._tool_diameter)
        # 14. tool length offset (no effect on the tip path)
        if 8 in groups and self.comp.side:
            raise BlockError("cannot change tool offset with cutter radius compensation on",
                             groups[8][1])
        if 8 in groups:
            self._tool_length(groups[8][0], words, groups[8][1])
        # 15. coordinate system
        if 12 in groups and self.comp.side:
            raise BlockError("cannot change coordinate systems with cutter radius "
                             "compensation on", groups[12][1])
        if 13 in groups and self.comp.side:
            raise BlockError("cannot change control mode with cutter radius compensation on",
                             groups[13][1])
        if 10 in groups and self.comp.side:
            raise BlockError("cannot change retract mode with cutter radius compensation on",
                             groups[10][1])
        if 12 in groups:
            code = groups[12][0]
            self.cs = (code - 540) // 10 if code % 10 == 0 else 5 + code % 10
            self._set_origin()
        # 17-18. distance modes, retract mode
        if 3 in groups:
            self.absolute = groups[3][0] == 900
        if 4 in groups:
            self.ijk_absolute = groups[4][0] == 901
        if 10 in groups:
            self.retract_r = groups[10][0] == 990
        # check stray words
        self._check_words(words, g0, gmot if gmot is not None else
                          (self.motion if axis_words and g0 not in AXIS_USERS else None),
                          groups)
        # 19. group 0
        g53 = g0 == 530
        modal = self.motion         # the block's motion as read (G5.3 below ends G5.2)
        if self.comp.side and g0 is not None:
            why = {280: "cannot use G28 or G30 with cutter radius comp",
                   300: "cannot use G28 or G30 with cutter radius comp",
                   281: "cannot set reference point with cutter compensation in effect",
                   301: "cannot set reference point with cutter compensation in effect",
                   920: "cannot change axis offsets with cutter radius comp",
                   921: "cannot change axis offsets with cutter radius comp",
                   922: "cannot change axis offsets with cutter radius comp",
                   923: "cannot change axis offsets with cutter radius comp"}.get(g0)
            if why:
                raise BlockError(why, groups[0][1])
        if g0 == 100:
            self._g10(words, groups[0][1])
        elif g0 in (280, 300):
            self._home(g0, words)
        elif g0 in (281, 301):
            self.home[g0 - 1] = list(self.mpos)
            base = 5161 if g0 == 281 else 5181
            for a in range(3):
                self.params[base + a] = self.mpos[a] / self.scale
        elif g0 in (920, 921, 922, 923):
            self._g92(g0, words, groups[0][1])
        elif g0 == 53:
            self._nurbs_end(groups[0][1])
        # 20. motion
        mot = gmot
        if mot is None and axis_words and g0 not in AXIS_USERS:
            mot = modal
            if mot is None:
                raise BlockError("cannot use axis values without a G code that uses them "
                                 "(G80 is active)", words[next(a for a in AXES + "@^" if a in words)][1])
        if g53:
            if mot not in (0, 10):
                raise BlockError("must use G0 or G1 with G53", groups[0][1])
            if not self.absolute:
                raise BlockError("cannot use G53 incremental", groups[0][1])
        if mot is not None:
            if mot == -1:
                pass                                   # unsupported motion, lenient: skipped
            elif mot == 800:
                self.motion = None
                self.cycle_il = None
            else:
                if mot in SPLINES:
                    self.cycle_il = None
                    if mot == 52:
                        if self.comp.side:
                            self._unsupported(_gname(mot), "NURBS with cutter compensation",
                                              groups[1][1] if 1 in groups else None)
                        else:
                            self._nurbs_point(words, groups[1][1] if 1 in groups else None)
                    else:
                        self._spline(mot, words, groups[1][1] if 1 in groups else None)
                        mot = self.motion       # LinuxCNC: G5/G5.1 leave the motion mode be
                elif mot in CYCLES:
                    if self.comp.side:
                        raise BlockError("cannot use canned cycles with cutter compensation on",
                                         groups[1][1] if 1 in groups else None)
                    self._cycle(mot, words, groups)
                else:
                    self.cycle_il = None
                    self._motion(mot, words, g53, groups)
                self.motion = mot
        # 21. stops
        ms = mcodes.get(4)
        if ms and self.comp.side:
            if ms[0] in (2, 30, 99):
                self.comp.program_end(ms[1])
            else:
                cx, cy, _ = self.comp.current()
                self.comp.move_endpoint_and_flush(cx, cy, ms[1])
                self.comp.dequeue()
        if ms and ms[0] in (2, 30, 99):
            self.ended = True

    def _quick(self, b) -> bool:
        """A block of only X/Y/Z/F words (and N), with G0 or G1 or in G0/G1 mode, without
        compensation or G93: what the general path below does with it, without its checks
        (none can fail here). False, with nothing changed, where one might (a negative or
        zero feed) or where it is something else (another G code, no axis word and no G)."""
        words = b.words
        mot = self.motion
        if b.g:
            mot = b.g[0][0]
            if mot != 0 and mot != 10:
                return False
        elif mot is None or not ("X" in words or "Y" in words or "Z" in words):
            return False
        f = words.get("F")
        if f is not None and f[0] < 0.0:
            return False
        if mot == 10 and (self.feed if f is None else f[0]) == 0.0 \
                and (f is not None or not self.feed_unset):
            return False
        if f is not None:
            self.feed = f[0]
            self.feed_unset = False
        t = list(self.cur)
        for a, letter in enumerate(AXES):
            w = words.get(letter)
            if w is not None:
                t[a] = w[0] if self.absolute else t[a] + w[0]
        self.cycle_il = None
        self.comp.arc_not_allowed = False
        if mot == 0:
            self._emit(RAPID, t)
        else:
            self._emit(LINEAR, t, feed=self.feed * self.scale)
        self.motion = mot
        return True

    # ---- M98 / M99 (Fanuc-style subprograms, sim.gcode.oword)
    def _fanuc(self, b, code, pos):
        """M98/M99 as LinuxCNC 2.9 reads them: an O-word-like line only when the M word
        comes first (after / and N); M99 in the main program ends it like M2. True when
        the line was a call or a return (nothing else on it runs)."""
        text = b.text
        start = 1 if text.startswith("/") else 0
        if text.startswith("N", start):
            start = _N_WORD.match(text, start).end()
        first = pos == start
        if code == 98:
            if not first:
                raise BlockError("unknown M code used: M98 (M98 must start its line)", pos)
            if "P" not in b.words:
                raise BlockError("found 'M98' code with no P-word", pos)
            pv = b.words["P"][0]
            n = math.floor(pv)
            if pv - n > 0.9999:
                n = math.ceil(pv)
            elif pv - n > 0.0001:
                raise BlockError("non-integer value for integer", b.words["P"][1])
            loops = None
            if "L" in b.words:
                loops = int(math.floor(b.words["L"][0] + 0.5))
            self.flow.m98(self, int(n), loops, self.lineno)
            return True
        if self.flow.level == 0:
            return False                        # M99 in the main program: M2 (below)
        if not first:
            raise BlockError("M99 returns from a subprogram only at the start of its line",
                             pos)
        self.flow.m99(self)
        return True

    # ---- M70..M73 modal state
    def _context(self) -> dict:
        """The modal state M70/M73 save (LinuxCNC's save_settings; motion mode excluded)."""
        return {"units": 200 if self.scale != 1.0 else 210, "feed": self.feed,
                "speed": self.spindle, "plane": self.plane * 10,
                "distance": 900 if self.absolute else 910,
                "feed_mode": 930 if self.inverse_time else 940,
                "coord": 540 + 10 * self.cs if self.cs < 6 else 590 + self.cs - 5,
                "retract": 990 if self.retract_r else 980,
                "ijk": 901 if self.ijk_absolute else 911,
                "spindle": {1: 3, -1: 4, 0: 5}[self.spindle_dir],
                "mist": 7 if self.mist else 9, "flood": 8 if self.flood else 9}

    def restore_context(self, saved: dict):
        """LinuxCNC's restore_settings: G20/G21 first, then one block of the F, S and G codes
        that differ (F printed with one decimal, as LinuxCNC does), then the M codes."""
        now = self._context()
        line, raw = self.lineno, self.raw
        blocks = []
        if saved["units"] != now["units"]:
            blocks.append(_gname(saved["units"]))
        cmd = ""
        if saved["feed"] != now["feed"]:
            cmd += f" F{saved['feed']:.1f}"
        if saved["speed"] != now["speed"]:
            cmd += f" S{saved['speed']:.0f}"
        for key in ("plane", "distance", "feed_mode", "coord", "retract", "ijk"):
            if saved[key] != now[key]:
                cmd += " " + _gname(saved[key])
        if cmd:
            blocks.append(cmd)
        for key in ("spindle", "mist", "flood"):
            if saved[key] != now[key]:
                blocks.append(f"M{saved[key]}")
        for text in blocks:
            self._execute(self.reader.read(text, False))
        self.lineno, self.raw = line, raw

    def _check_words(self, words, g0, mot, groups):
        if mot == -1:
            return                              # unsupported motion (lenient): words unused
        arc = mot in (20, 30)
        cyc = mot in CYCLES
        for letter in "IJK":
            if letter in words and not arc and not (letter != "K" and mot in (50, 51)) \
                    and not (letter == "K" and mot == 330):
                raise BlockError(f"{letter} word with no G2 or G3 to use it", words[letter][1])
        if mot == 330:
            if "K" not in words:
                raise BlockError("K word missing with g33/g33.1", groups.get(1, (0, None))[1])
            if "F" in words:
                raise BlockError("F word used with a g33/g33.1", words["F"][1])
        if "R" in words and not (arc or cyc or g0 == 100):
            raise BlockError("R word with no G code that uses it", words["R"][1])
        if "D" in words and groups.get(7, (400,))[0] == 400 and 14 not in groups:
            raise BlockError("D word with no G41, G41.1, G42, G42.1 or G96 to use it",
                             words["D"][1])
        if "L" in words and not (cyc or g0 == 100 or mot == 52):
            raise BlockError("L word with no canned cycle or G10 to use it", words["L"][1])

    def _base(self):
        """The point unspecified axes keep: the programmed point for the axes of the
        compensation plane once compensation has moved (LinuxCNC find_ends)."""
        if self.comp.side and not self.comp.firstmove:
            t = list(self.cur)
            p = self.comp.program
            t[0] = p[0]
            if self.plane == 17:
                t[1] = p[1]
            else:
                t[2] = p[2]
            return t
        return list(self.cur)

    def _tool_diameter(self, tool, pos):
        t = self.tool if tool is None or tool == 0 else tool
        if t in self.tool_written_diameter:
            return self.tool_written_diameter[t]
        if self.tool_diameters is None:
            return 0.0
        if tool is None or tool == 0:
            return self.tool_diameters.get(self.tool, 0.0) if self.tool > 0 else 0.0
        if tool not in self.tool_diameters:
            raise BlockError(f"requested tool {tool} not found in the tool table", pos)
        return self.tool_diameters[tool]

    def _target(self, words, g53=False):
        t = self._base()
        base = list(t)
        s = self.scale
        if "@" in words or "^" in words:
            return self._polar_target(words, g53)
        for a, letter in enumerate(AXES):
            w = words.get(letter)
            if w is None:
                continue
            v = w[0]
            if g53:
                t[a] = v - self.origin[a] / s
            elif self.absolute:
                t[a] = v
            else:
                t[a] = base[a] + v
        return t

    def _polar_target(self, words, g53):
        """LinuxCNC's find_ends with ``@`` (radius) / ``^`` (angle, degrees) in G17."""
        if g53:
            raise BlockError("cannot use polar coordinates with G53", None)
        t = self._base()
        if "Z" in words:
            t[2] = words["Z"][0] if self.absolute else t[2] + words["Z"][0]
        px, py = t[0], t[1]
        d2r = math.pi / 180.0
        if self.absolute:
            if "@" in words and "^" in words:
                px = words["@"][0] * math.cos(words["^"][0] * d2r)
                py = words["@"][0] * math.sin(words["^"][0] * d2r)
            elif "@" in words:
                if px == 0 and py == 0:
                    raise BlockError("must specify angle in polar coordinate if at the origin",
                                     words["@"][1])
                th = math.atan2(py, px)
                px, py = words["@"][0] * math.cos(th), words["@"][0] * math.sin(th)
            else:
                rad = math.hypot(py, px)
                px = rad * math.cos(words["^"][0] * d2r)
                py = rad * math.sin(words["^"][0] * d2r)
        else:
            if "@" in words:
                if px == 0 and py == 0:
                    raise BlockError("incremental motion with polar coordinates is "
                                     "indeterminate when at the origin", words["@"][1])
                th = math.atan2(py, px)
                rad = math.hypot(py, px) + words["@"][0]
                px, py = rad * math.cos(th), rad * math.sin(th)
            if "^" in words:
                if px == 0 and py == 0:
                    raise BlockError("G91 motion with polar coordinates is indeterminate "
                                     "when at the origin", words["^"][1])
                th = math.atan2(py, px) + words["^"][0] * d2r
                rad = math.hypot(py, px)
                px, py = rad * math.cos(th), rad * math.sin(th)
        t[0], t[1] = px, py
        return t

    def _feed_mm(self, length_prog, words, pos, what="do G1"):
        if self.inverse_time:
            if "F" not in words:
                raise BlockError("F word missing with inverse time (G93) feed move", pos)
            return words["F"][0] * length_prog * self.scale
        if self.feed == 0.0 and not self.feed_unset:
            raise BlockError(f"cannot {what} with zero feed rate", pos)
        return self.feed * self.scale

    def _motion(self, mot, words, g53, groups):
        pos = groups[1][1] if 1 in groups else None
        end = self._target(words, g53)
        comp = self.comp
        if mot in PROBES:
            if comp.side:
                raise BlockError("cannot probe with cutter radius comp on", pos)
            self._probe(mot, end, pos)
        elif comp.active and mot == 330:
            self._unsupported("G33", "spindle-synchronised motion with cutter radius "
                              "compensation", pos)
        elif comp.active:
            if g53:
                raise BlockError("cannot use G53 with cutter radius comp", groups[0][1])
            if mot in (0, 10):
                feed = 0.0
                if mot == 10:
                    feed = self._feed_mm(math.dist(comp.program, end), words, pos)
                comp.straight(RAPID if mot == 0 else LINEAR, end, feed, self.lineno, pos)
            else:
                if comp.arc_not_allowed:
                    raise BlockError("the move just after exiting cutter compensation mode "
                                     "must be straight, not an arc", pos)
                feed = self._feed_mm(0.0, words, pos, "make arc")
                comp.arc(mot, words, end, feed, self.lineno, pos,
                         lambda start, stop: self._arc_center(mot, start, stop, words, pos))
        elif mot == 0:
            comp.arc_not_allowed = False
            self._emit(RAPID, end)
        elif mot == 10:
            comp.arc_not_allowed = False
            length = math.dist(self.cur, end)
            self._emit(LINEAR, end, feed=self._feed_mm(length, words, pos))
        elif mot == 330:
            comp.arc_not_allowed = False
            self._thread(words, end, pos)
        else:
            self._arc(mot, words, end, pos)

    def _thread(self, words, end, pos):
        """G33 (spindle-synchronised motion, LinuxCNC convert_straight): geometrically a
        straight feed; the axes advance K (program units) per spindle revolution, so the
        feed is |K| x S (mm/min). LinuxCNC's preview prints the F rate in force instead."""
        if self.spindle_dir == 0:
            raise BlockError("Spindle not turning in G33", pos)
        if self.css:
            self._unsupported("G33", "spindle-synchronised motion at constant surface speed "
                              "(G96)", pos)
            return
        self._emit(LINEAR, end, feed=abs(words["K"][0]) * self.spindle * self.scale)

    def _probe(self, mot, end, pos):
        """G38.2..G38.5 as LinuxCNC's preview runs them: a feed move to the target (no
        contact is simulated), after which #5061..#5063 hold the target and #5070 is 0."""
        if self.feed == 0.0:
            raise BlockError("cannot probe with zero feed rate", pos)
        if self.inverse_time:
            raise BlockError("cannot probe with inverse time feed mode", pos)
        if mot in (382, 384) and end == self.cur:
            raise BlockError("start point too close to probe point", pos)
        self._emit(LINEAR, end, feed=self.feed * self.scale)
        for a in range(3):
            self.params[5061 + a] = end[a]
        self.params[5070] = 0.0

    def _arc(self, mot, words, end, pos):
        if self.comp.arc_not_allowed:
            raise BlockError("the move just after exiting cutter compensation mode must be "
                             "straight, not an arc", pos)
        a, b, n = PLANES[self.plane][:3]
        cur = self.cur
        center, p = self._arc_center(mot, cur, end, words, pos)
        length = (arc_length_prog(cur, end, center, a, b, n, mot == 30, p - 1)
                  if self.inverse_time else 0.0)
        feed = self._feed_mm(length, words, pos, "make arc")
        self._emit(CCW if mot == 30 else CW, end, center, p - 1, feed)

    def _arc_center(self, mot, cur, end, words, pos):
        """LinuxCNC's arc_data_ijk / arc_data_r in the active plane: (centre, P turns)."""
        a, b, n, la, lb, ln = PLANES[self.plane]
        if ln in words:
            raise BlockError(f"{ln} word given for arc in the G{self.plane} plane", words[ln][1])
        if "R" in words and AXES[a] not in words and AXES[b] not in words:
            raise BlockError(f"{AXES[a]} and {AXES[b]} words missing for arc in the "
                             f"G{self.plane} plane", pos)
        p = 1
        if "P" in words:
            pv = words["P"][0]
            if abs(pv - round(pv)) > 1e-4 or round(pv) < 1 or pv > 1e6:
                raise BlockError("P value must be a positive integer with G2 or G3",
                                 words["P"][1])
            p = int(round(pv))
        s = self.scale
        if "R" in words:
            if la in words or lb in words:
                raise BlockError("mixed radius and centre (IJK) format for arc", words["R"][1])
            radius = words["R"][0]
            c1, c2 = self._arc_r(mot, cur[a], cur[b], end[a], end[b], radius,
                                 RADIUS_TOL[s], words["R"][1])
        else:
            i = words[la][0] if la in words else 0.0
            j = words[lb][0] if lb in words else 0.0
            if self.ijk_absolute:
                c1, c2 = i, j
            else:
                c1, c2 = cur[a] + i, cur[b] + j
            r1 = math.hypot(c1 - cur[a], c2 - cur[b])
            r2 = math.hypot(c1 - end[a], c2 - end[b])
            if r1 < RADIUS_TOL[s] or r2 < RADIUS_TOL[s]:
                raise BlockError(f"zero-radius arc (r1={r1:.4f} r2={r2:.4f})", pos)
            abs_err = abs(r1 - r2)
            rel_err = abs_err / max(r1, r2)
            if abs_err > SPIRAL_ABS_TOL[s] * 100.0 or (rel_err > SPIRAL_REL_TOL and
                                                      abs_err > SPIRAL_ABS_TOL[s]):
                raise BlockError(
                    f"radius to end of arc differs from radius to start: r1={r1:.4f} "
                    f"r2={r2:.4f} abs_err={abs_err:.4g} rel_err={rel_err * 100:.4f}%", pos)
        center = [0.0, 0.0, 0.0]
        center[a], center[b], center[n] = c1, c2, cur[n]
        return center, p

    @staticmethod
    def _arc_r(mot, cx, cy, ex, ey, radius, tol, pos):
        if ex == cx and ey == cy:
            raise BlockError("current point same as end point of arc (R format)", pos)
        ar = abs(radius)
        mx, my = (ex + cx) / 2.0, (ey + cy) / 2.0
        half = math.hypot(mx - ex, my - ey)
        if half - ar > tol:
            raise BlockError(f"arc radius too small to reach end point (R{radius:g}, half "
                             f"chord {half:.6g})", pos)
        if ar == 0 or half / ar > 1 - TINY:
            half = ar
        if (mot == 20 and radius > 0) or (mot == 30 and radius < 0):
            theta = math.atan2(ey - cy, ex - cx) - math.pi / 2
        else:
            theta = math.atan2(ey - cy, ex - cx) + math.pi / 2
        turn2 = math.asin(half / ar)
        off = ar * math.cos(turn2)
        return mx + off * math.cos(theta), my + off * math.sin(theta)

    # ---- canned cycles (LinuxCNC convert_cycle_xy / _yz / _zx)
    def _cycle(self, mot, words, groups):
        pos = groups[1][1] if 1 in groups else None
        if self.inverse_time:
            raise BlockError("cannot use canned cycles with inverse time feed (G93)", pos)
        a, b, n = {17: (0, 1, 2), 18: (2, 0, 1), 19: (1, 2, 0)}[self.plane]
        la, lb, ln = AXES[a], AXES[b], AXES[n]
        first = self.motion != mot
        if "R" in words:
            rword = words["R"][0]
        elif not first and self.cycle_r is not None:
            rword = self.cycle_r
        else:
            raise BlockError("R clearance plane unspecified in canned cycle", pos)
        if ln in words:
            zword = words[ln][0]
        elif not first and self.cycle_cc is not None:
            zword = self.cycle_cc
        else:
            raise BlockError(f"{ln} value unspecified in canned cycle", pos)
        reps = 1
        if "L" in words:
            lv = words["L"][0]
            if abs(lv - round(lv)) > 1e-4 or round(lv) < 0:
                raise BlockError("L word must be a non-negative integer", words["L"][1])
            reps = int(round(lv))
            if reps == 0:
                raise BlockError("cannot do zero repeats of a canned cycle", words["L"][1])
        p = q = None
        if mot in (820, 890):
            if "P" in words:
                p = words["P"][0]
            elif not first and self.cycle_p is not None:
                p = self.cycle_p
            else:
                raise BlockError(f"dwell time P word missing with {_gname(mot)}", pos)
        if mot in (830, 730):
            if "Q" in words:
                q = words["Q"][0]
            elif not first and self.cycle_q is not None:
                q = self.cycle_q
            else:
                raise BlockError(f"Q word missing with {_gname(mot)}", pos)
            if q <= 0:
                raise BlockError("negative or zero Q value used", words.get("Q", (0, pos))[1])
        cur = self.cur
        current_cc = cur[n]
        if self.cycle_il is None:               # LinuxCNC's initial level (cycle_il)
            self.cycle_il = current_cc
        old_cc = self.cycle_il
        rad_inc = th_inc = 0.0
        polar = "@" in words or "^" in words
        if self.absolute:
            inc_a = inc_b = 0.0
            r = rword
            cc = zword
            aa = words[la][0] if la in words else cur[a]
            bb = words[lb][0] if lb in words else cur[b]
            if polar:
                rad = words["@"][0] if "@" in words else math.hypot(cur[1], cur[0])
                th = (words["^"][0] * (math.pi / 180.0) if "^" in words
                      else math.atan2(cur[1], cur[0]))
                aa, bb = rad * math.cos(th), rad * math.sin(th)
        else:
            inc_a = words[la][0] if la in words else 0.0
            inc_b = words[lb][0] if lb in words else 0.0
            rad_inc = words["@"][0] if "@" in words else 0.0
            th_inc = words["^"][0] * (math.pi / 180.0) if "^" in words else 0.0
            r = rword + old_cc
            cc = r + zword
            aa, bb = cur[a], cur[b]
        if r < cc:
            raise BlockError(f"R less than {ln} in canned cycle", pos)

        def pt(u, v, w):
            t = [0.0, 0.0, 0.0]
            t[a], t[b], t[n] = u, v, w
            return t

        if old_cc < r:
            self._emit(RAPID, pt(cur[a], cur[b], r))
            old_cc = current_cc = r
        clear_cc = r if self.retract_r else old_cc
        feed = self._feed_mm(0.0, words, pos, "feed")
        delta_fast = G83_RAPID_DELTA_INCH * (MM_PER_INCH if self.scale == 1.0 else 1.0)
        for rep in range(reps):
            aa += inc_a
            bb += inc_b
            if rad_inc or th_inc:
                if aa == 0 and bb == 0:
                    raise BlockError("incremental motion with polar coordinates is "
                                     "indeterminate when at the origin", pos)
                t = math.atan2(bb, aa) + th_inc
                rad = math.hypot(bb, aa) + rad_inc
                aa, bb = rad * math.cos(t), rad * math.sin(t)
            if rep == 0 and current_cc > r:
                self._emit(RAPID, pt(aa, bb, current_cc))
                self._emit(RAPID, pt(aa, bb, r))
            else:
                self._emit(RAPID, pt(aa, bb, clear_cc))
                if clear_cc > r:
                    self._emit(RAPID, pt(aa, bb, r))
            if mot == 810:
                self._emit(LINEAR, pt(aa, bb, cc), feed=feed)
                self._emit(RAPID, pt(aa, bb, clear_cc))
            elif mot == 820:
                self._emit(LINEAR, pt(aa, bb, cc), feed=feed)
                self.dwell += p
                self._emit(RAPID, pt(aa, bb, clear_cc))
            elif mot in (830, 730):
                depth = r - q
                while depth > cc:
                    self._emit(LINEAR, pt(aa, bb, depth), feed=feed)
                    if mot == 830:
                        self._emit(RAPID, pt(aa, bb, r))
                    self._emit(RAPID, pt(aa, bb, depth + delta_fast))
                    depth -= q
                self._emit(LINEAR, pt(aa, bb, cc), feed=feed)
                self._emit(RAPID, pt(aa, bb, clear_cc))
            elif mot == 850:
                self._emit(LINEAR, pt(aa, bb, cc), feed=feed)
                self._emit(LINEAR, pt(aa, bb, r), feed=feed)
                self._emit(RAPID, pt(aa, bb, clear_cc))
            elif mot == 890:
                self._emit(LINEAR, pt(aa, bb, cc), feed=feed)
                self.dwell += p
                self._emit(LINEAR, pt(aa, bb, clear_cc), feed=feed)
        self.cur = pt(aa, bb, clear_cc)
        self.cycle_r = rword
        self.cycle_cc = zword
        if p is not None:
            self.cycle_p = p
        if q is not None:
            self.cycle_q = q

    # ---- splines (sim.gcode.splines): LinuxCNC's convert_spline / convert_nurbs
    def _spline_feed(self, words, pos, what):
        """The feed rate of a spline's straight pieces (mm/min): the modal rate, or under
        G93 the rate canon last got (LinuxCNC sets none for a spline: the last inverse-time
        move's)."""
        if self.inverse_time:
            if what == "make arc" and "F" not in words:
                raise BlockError("F word missing with inverse time arc move", pos)
            for rows in [self.rows] + self.chunks[::-1]:
                for r in reversed(rows):
                    if r[0] != RAPID:
                        return float(r[6])
            return 0.0
        if self.feed == 0.0 and not self.feed_unset:
            raise BlockError("cannot make a NURBS with 0 feedrate" if what == "NURBS"
                             else "cannot make arc with zero feed rate", pos)
        return self.feed * self.scale

    def _emit_nurbs(self, pts, k, feed):
        z = self.cur[2]
        for x, y in nurbs_points(pts, k):
            self._emit(LINEAR, [x, y, z], feed=feed)

    def _spline(self, mot, words, pos):
        """G5 / G5.1: one cubic / quadratic NURBS from the current point (XY plane only)."""
        if self.comp.side:
            raise BlockError("cannot convert spline with cutter radius compensation", pos)
        feed = self._spline_feed(words, pos, "make arc")
        if self.plane != 17:
            raise BlockError("splines must be in the XY plane", pos)
        if "Z" in words:
            raise BlockError("splines may not have motion in Z, A, B, or C", words["Z"][1])
        x0, y0 = self.cur[0], self.cur[1]
        has_i, has_j = "I" in words, "J" in words
        if mot == 51:
            if not (has_i and has_j):
                raise BlockError("must specify both I and J with G5.1", pos)
            end = self._target(words)
            pts = [(x0, y0, 1.0), (x0 + words["I"][0], y0 + words["J"][0], 1.0),
                   (end[0], end[1], 1.0)]
            self._emit_nurbs(pts, 3, feed)
            return
        if has_i and has_j:
            i, j = words["I"][0], words["J"][0]
        elif has_i or has_j:
            raise BlockError("must specify both I and J, or neither", pos)
        else:
            i, j = self.spline_ij
        end = self._target(words)
        if "P" not in words or "Q" not in words:
            raise BlockError("must specify both P and Q with G5", pos)
        p, q = words["P"][0], words["Q"][0]
        pts = [(x0, y0, 1.0), (x0 + i, y0 + j, 1.0), (end[0] + p, end[1] + q, 1.0),
               (end[0], end[1], 1.0)]
        self._emit_nurbs(pts, 4, feed)
        self.spline_ij = (-p, -q)

    def _nurbs_point(self, words, pos):
        """G5.2: one more control point (X Y, weight P, order L); nothing moves until G5.3.
        Incremental X/Y count from the point before the G5.2 blocks, as LinuxCNC's do."""
        has_x, has_y = "X" in words, "Y" in words
        if has_x != has_y:
            raise BlockError("you must specify both X and Y coordinates for control points",
                             pos)
        p = words["P"][0] if "P" in words else -1.0
        if not has_x and p > 0 and self.nurbs:
            raise BlockError("can specify P without X and Y only for the first control point",
                             pos)
        if p <= 0 and self.nurbs:
            raise BlockError("must specify positive weight P for every control point", pos)
        self._spline_feed(words, pos, "NURBS")
        if self.motion != 52:
            self.nurbs = []
        if not self.nurbs:
            self.nurbs.append((self.cur[0], self.cur[1], p if not has_x and p > 0 else 1.0))
            self.nurbs_order = 3
        if "L" in words and words["L"][0] > 3:
            self.nurbs_order = int(words["L"][0])
        if has_x:
            end = self._target(words)
            self.nurbs.append((end[0], end[1], p))

    def _nurbs_end(self, pos):
        """G5.3: feed the collected NURBS."""
        if self.motion != 52:
            raise BlockError("cannot use G5.3 without G5.2 first", pos)
        if len(self.nurbs) < self.nurbs_order:
            raise BlockError("you must specify a number of control points at least equal to "
                             f"the order L = {self.nurbs_order}", pos)
        self._emit_nurbs(self.nurbs, self.nurbs_order, self._spline_feed({}, pos, ""))
        self.nurbs = []
        self.motion = None

    # ---- tool table writes and tool length offsets (LinuxCNC convert_setup_tool,
    # convert_tool_length_offset). Moves stay the programmed (controlled) point, as the
    # reference reports them; a new offset shifts the current point by the change.
    def _check_tool(self, tool, pos):
        ok = (0 <= tool <= 999 if self.tool_diameters is None
              else tool == 0 or tool in self.tool_diameters or tool in self.tool_offsets
              or tool in self.tool_written_diameter)
        if not ok:
            raise BlockError(f"requested tool {tool} not found in the tool table", pos)

    def _setup_tool(self, L, words, pos):
        pv = words["P"][0] if "P" in words else -1.0
        tool = int(pv + 0.5) if pv >= 0 else int(pv - 0.5)
        if abs(pv - tool) > 0.0001:
            raise BlockError("P value not an integer with G10", words["P"][1])
        if tool < 1:
            raise BlockError(f"P value out of range with G10 L{L}", pos)
        self._check_tool(tool, pos)
        if not any(k in words for k in "XYZRQIJ"):
            raise BlockError("G10 L1 without offsets has no effect", pos)
        s = self.scale
        off = self.tool_offsets.setdefault(tool, [0.0, 0.0, 0.0])
        if L == 1:
            for a, letter in enumerate(AXES):
                if letter in words:
                    off[a] = words[letter][0] * s
        else:
            k = 8 if L == 11 else self.cs
            for a, letter in enumerate(AXES):
                if letter in words:
                    nose = self.cur[a] * s + self.origin[a] + self.tlo[a]
                    base = self.coord[k][a] + (0.0 if L == 11 else self.g92[a])
                    off[a] = nose - base - words[letter][0] * s
        if "R" in words:
            self.tool_written_diameter[tool] = 2.0 * words["R"][0] * s

    def _tool_length(self, code, words, pos):
        s = self.scale
        new = [0.0, 0.0, 0.0]
        if code == 431:                         # G43.1: the offsets are the axis words
            for a, letter in enumerate(AXES):
                if letter in words:
                    new[a] = words[letter][0] * s
        elif code in (430, 432):
            if "H" in words:
                hv = words["H"][0]
                h = round(hv)
                if hv < 0 or abs(hv - h) > 0.0001:
                    raise BlockError("H word must be a non-negative integer", words["H"][1])
            else:
                h = max(self.tool, 0)           # the tool in the spindle (none: zeros)
            if h != 0:
                self._check_tool(h, pos)
            tab = self.tool_offsets.get(h, [0.0, 0.0, 0.0]) if h != 0 else [0.0, 0.0, 0.0]
            base = self.tlo if code == 432 else [0.0, 0.0, 0.0]
            new = [base[a] + tab[a] for a in range(3)]
        for a in range(3):
            self.cur[a] += (self.tlo[a] - new[a]) / s
        self.tlo = new

    # ---- group 0
    def _home(self, code, words):
        mid = self._target(words)
        self._emit(RAPID, mid)
        home = self.home[code]
        s = self.scale
        given = [letter in words for letter in AXES]
        if not any(given):
            given = [True, True, True]
        end = [home[a] / s - self.origin[a] / s if given[a] else mid[a] for a in range(3)]
        self._emit(RAPID, end)

    def _g92(self, code, words, pos):
        s = self.scale
        if code == 920:
            if not any(letter in words for letter in AXES):
                raise BlockError("all axes missing with G92", pos)
            for a, letter in enumerate(AXES):
                if letter in words:
                    self.g92[a] = self.g92[a] + (self.cur[a] - words[letter][0]) * s
            self.g92_saved = list(self.g92)
        elif code == 921:
            self.g92 = [0.0, 0.0, 0.0]
            self.g92_saved = [0.0, 0.0, 0.0]
        elif code == 922:
            self.g92 = [0.0, 0.0, 0.0]
        else:
            self.g92 = list(self.g92_saved)
        for a in range(3):
            self.params[5211 + a] = self.g92_saved[a] / s
        self._set_origin()

    def _g10(self, words, pos):
        if "L" not in words:
            raise BlockError("L word missing with G10", pos)
        L = round(words["L"][0])
        if L in (1, 10, 11):
            return self._setup_tool(L, words, pos)
        if L not in (2, 20):
            raise BlockError(f"G10 L{L} is not supported", words["L"][1])
        if "P" not in words:
            raise BlockError("P word missing with G10 L2/L20", pos)
        pn = round(words["P"][0])
        if pn < 0 or pn > 9 or abs(words["P"][0] - pn) > 1e-4:
            raise BlockError("P value out of range with G10 L2/L20", words["P"][1])
        if "R" in words and words["R"][0] != 0:
            self._unsupported(f"R{words['R'][0]:g}", "coordinate system rotation", words["R"][1])
        k = self.cs if pn == 0 else pn - 1
        s = self.scale
        for a, letter in enumerate(AXES):
            if letter in words:
                v = words[letter][0] * s
                if L == 2:
                    self.coord[k][a] = v
                else:
                    self.coord[k][a] = self.mpos[a] - self.g92[a] - v
        if k == self.cs:
            self._set_origin()

def arc_length_prog(start, end, center, a, b, n, ccw, turns):
    sweep = arc_sweep(start[a] - center[a], start[b] - center[b],
                      end[a] - center[a], end[b] - center[b], ccw, turns)
    r = math.hypot(start[a] - center[a], start[b] - center[b])
    return math.hypot(abs(sweep) * r, end[n] - start[n])


def arc_sweep(u0, v0, u1, v1, ccw, turns):
    """Signed sweep angle as LinuxCNC's canon computes it (start == end: a full circle)."""
    t0 = math.atan2(v0, u0)
    t1 = math.atan2(v1, u1)
    if ccw:
        if t1 <= t0:
            t1 += 2 * math.pi
        return t1 - t0 + 2 * math.pi * turns
    if t1 >= t0:
        t1 -= 2 * math.pi
    return t1 - t0 - 2 * math.pi * turns
