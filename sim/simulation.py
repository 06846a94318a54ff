"""Drive the swept-tool kernels along a program: moves -> straight segments -> height map.

``simulate(moves, tools, stock, arch="cpu", chord_tol=1e-3, progress=True) -> SimResult``

* ``moves``: a ``sim.gcode.MOVE_DTYPE`` array (tool-tip positions, machine mm);
* ``tools``: one ``Cutter`` for every move, or ``{T number: Cutter}`` chosen per move by its
  ``tool`` field (a one-tool table also covers moves before any T word);
* ``stock``: a ``sim.stock.Stock``, lowered in place (``z`` and ``move`` provenance, the index
  of the move in ``moves``; ties -> the lowest index).

Arcs are linearised by ``sim.gcode.linearize`` with chord error <= ``chord_tol`` (mm); the
simulated surface then differs from the exact arc sweep by at most ``chord_tol`` times the
largest slope of the tool surface where it is the envelope (<= chord_tol for vertical chord
offsets, e.g. G18/G19 arcs; for XY arcs, chord_tol times the local slope of the cut).  Lines
are exact.  Rapids are swept too (material they remove stays removed); every rapid that removes
more than ``collision_tol`` mm of material is reported in ``SimResult.collisions`` with its
source line.

A small job (a float64 map on the CPU whose segments' boxes hold at most ``NUMPY_SWEEP_NODES``
nodes in all, at most ``NUMPY_SWEEP_SEGMENTS`` segments) is swept by the NumPy reference
(:mod:`kernels.reference`: the same closed-form envelope and tie rule, within 1e-12 mm of the
kernels, ``tests/test_simulate_basic.py``) without starting Taichi; ``SimResult.engine`` and
the report's ``simulation.sweep_engine`` say which swept.

Start position: the interpreter starts at machine (0, 0, 0), LinuxCNC's convention, which on a
mill is home, the top of Z travel. So until the program first moves Z, the tool is taken to
travel above the stock: those leading moves are not swept, and the first move that changes Z
(the very first move included) comes down from above the stock at its start xy
(``SimResult.leading_moves_above`` counts the leading moves not swept). A program that never
moves Z is swept as programmed.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from cam.errors import InputError


@dataclass
class SimResult:
    stock: object
    segments: int = 0
    evals: int = 0
    leading_moves_above: int = 0  # moves before the first Z change, taken as above the stock
    collisions: list = field(default_factory=list)   # [{"move", "line", "depth_mm", "tool"}]
    warnings: list = field(default_factory=list)
    timing_s: dict = field(default_factory=dict)     # linearize, taichi_init, compile, sweep, total
    arch: str = "cpu"
    precision: str = "f64"
    engine: str = "taichi"   # the sweep's: "taichi" kernels, or "numpy" (a small job)

    def to_json(self) -> dict:
        return {"segments": self.segments, "node_evaluations": self.evals,
                "collisions": self.collisions,
                "leading_moves_above": self.leading_moves_above, "arch": self.arch, "precision": self.precision,
                "sweep_engine": self.engine, "timing_s": self.timing_s}


def _cutters_per_move(moves, tools):
    """(list of distinct cutters, index per move into it or -1 if none)."""
    from cam.tools import Cutter
    n = len(moves)
    if isinstance(tools, Cutter):
        return [tools], np.zeros(n, np.int64)
    if not isinstance(tools, dict) or not tools:
        raise InputError("no tool given")
    keys = sorted(tools)
    distinct = []
    slot = {}
    for k in keys:
        c = tools[k]
        if c not in distinct:
            distinct.append(c)
        slot[k] = distinct.index(c)
    idx = np.full(n, -1, np.int64)
    tn = moves["tool"]
    for k in keys:
        idx[tn == k] = slot[k]
    if len(tools) == 1:
        idx[tn < 0] = 0
    return distinct, idx


@dataclass
class SegmentPlan:
    """The straight segments a program sweeps, in program order: ``segs`` (N, 2, 3) tool-tip
    mm, ``seg_move`` (N,) move index, ``seg_tool`` (N,) index into ``cutters`` (-1: none),
    ``sel`` the indices swept (program order), ``feed`` per move."""
    segs: np.ndarray
    seg_move: np.ndarray
    seg_tool: np.ndarray
    sel: np.ndarray
    cutters: list
    feed: np.ndarray
    leading_moves_above: int = 0
    warnings: list = field(default_factory=list)
    linearize_s: float = 0.0


def plan_segments(moves, tools, top, chord_tol=1e-3, rapids=True) -> SegmentPlan:
    """Linearise ``moves`` and pick the segments to sweep (see the module docstring); ``top``
    is the stock's highest point (mm): the first move that changes Z comes down from above it."""
    from sim.gcode import linearize
    moves = np.asarray(moves)
    warns = []
    cutters, cidx = _cutters_per_move(moves, tools)
    feed = moves["kind"] != 0
    missing = feed & (cidx < 0)
    if missing.any():
        k = int(np.flatnonzero(missing)[0])
        raise InputError(f"cutting move with tool T{int(moves['tool'][k])}, which the tool "
                         "table does not define", line=int(moves["line"][k]))
    if (~feed & (cidx < 0)).any():
        warns.append("some rapids have no tool defined; they were not checked for "
                     "collisions")
    t0 = time.perf_counter()
    segs, seg_move = linearize(moves, chord_tol=chord_tol)
    lin_s = time.perf_counter() - t0
    seg_move = np.asarray(seg_move, np.int64)
    seg_tool = cidx[seg_move]
    use = seg_tool >= 0
    k = _first_z_change(moves)
    lead = 0
    if k >= 0:
        use &= seg_move >= k
        first = int(np.searchsorted(seg_move, k))
        segs[first, 0, 2] = max(segs[first, 0, 2], top + 1.0)
        lead = k
    if not rapids:
        use &= feed[seg_move]
    return SegmentPlan(segs, seg_move, seg_tool, np.flatnonzero(use), cutters, feed, lead,
                       warns, lin_s)


def cutter_runs(plan: SegmentPlan, sel=None):
    """Consecutive runs of the same cutter among ``sel`` (default ``plan.sel``), in order:
    a list of (cutter, segment indices)."""
    sel = plan.sel if sel is None else np.asarray(sel)
    if len(sel) == 0:
        return []
    tl = plan.seg_tool[sel]
    cuts = np.flatnonzero(np.diff(tl)) + 1
    return [(plan.cutters[int(plan.seg_tool[part[0]])], part) for part in np.split(sel, cuts)]


def rapid_collisions(plan: SegmentPlan, moves, removed, collision_tol=1e-4):
    """``[{"move", "line", "depth_mm", "tool"}]`` for rapids whose segments removed more than
    ``collision_tol`` mm (``removed``: per segment, the largest depth it removed), and the
    warning line (or None)."""
    rap = ~plan.feed[plan.seg_move] & (removed > collision_tol)
    out = []
    if not rap.any():
        return out, None
    per_move = {}
    for s in np.flatnonzero(rap):
        m = int(plan.seg_move[s])
        per_move[m] = max(per_move.get(m, 0.0), float(removed[s]))
    for m, depth in sorted(per_move.items()):
        out.append({"move": m, "line": int(moves["line"][m]),
                    "depth_mm": depth, "tool": int(moves["tool"][m])})
    lines = ", ".join(str(c["line"]) for c in out[:10])
    more = "" if len(out) <= 10 else f" (+{len(out) - 10} more)"
    return out, f"{len(out)} rapid move(s) cut material: line(s) {lines}{more}"


#: a float64 job on the CPU whose segments' boxes (xy extent + R) hold at most this many nodes
#: in all is swept by the NumPy reference (:mod:`kernels.reference`: the same envelope, one
#: segment at a time, about 25 M nodes/s): below it that takes less than starting Taichi and
#: loading the sweep kernel from its cache (0.6-1 s of CPU in every process)
NUMPY_SWEEP_NODES = 1_000_000
NUMPY_SWEEP_SEGMENTS = 4_000   # (each segment costs the NumPy sweep some 30 µs of overhead)


def numpy_sweep(dtype, shape, x0, y0, dx, segs, runs, arch) -> bool:
    """Whether the job (a map of ``shape`` nodes from ``x0, y0`` at ``dx``; ``runs``:
    :func:`cutter_runs`) is small enough for the NumPy sweep (``NUMPY_SWEEP_NODES``,
    ``NUMPY_SWEEP_SEGMENTS``); else the kernels sweep.  The untiled and the tiled jobs decide
    alike, so they sweep alike."""
    if (arch != "cpu" or np.dtype(dtype) != np.float64 or not runs
            or sum(len(p) for _, p in runs) > NUMPY_SWEEP_SEGMENTS):
        return False
    from kernels.reference import footprint_nodes
    ny, nx = shape
    total = 0
    for c, part in runs:
        total += footprint_nodes(segs[part], c.radius, x0, y0, dx, ny, nx)
        if total > NUMPY_SWEEP_NODES:
            return False
    return True


def start_engine(res: SimResult, timing: dict, arch: str, small: bool) -> None:
    """The sweep's engine for ``res``: none to start for a small job (``small``: the NumPy
    sweep, :func:`numpy_sweep`), else Taichi on ``arch`` (once per process: its start-up time
    in ``timing["taichi_init"]``, 0 when an earlier job started it); ``res.arch`` and
    ``res.engine`` say which."""
    if small:
        timing["taichi_init"] = 0.0
        res.arch, res.engine = "cpu", "numpy"
        return
    from kernels import sweep as K
    started = K.timings()["arch"] is not None     # Taichi starts once per process
    K.init(arch)
    timing["taichi_init"] = 0.0 if started else K.timings()["init_s"]
    res.arch, res.engine = K.timings()["arch"], "taichi"


def simulate(moves, tools, stock, arch="cpu", chord_tol=1e-3, progress=True, *,
             collision_tol=1e-4, rapids=True) -> SimResult:
    """Sweep every move's tool through ``stock`` (see the module docstring)."""
    from sim.progress import Progress
    from kernels import sweep as K

    t_all = time.perf_counter()
    timing = {}
    moves = np.asarray(moves)
    res = SimResult(stock=stock)
    if len(moves) == 0:
        res.warnings.append("program has no moves")
        return res
    top = float(np.nanmax(stock.z)) if stock.z.size else 0.0
    plan = plan_segments(moves, tools, top, chord_tol=chord_tol, rapids=rapids)
    res.warnings += plan.warnings
    res.leading_moves_above = plan.leading_moves_above
    timing["linearize"] = plan.linearize_s
    segs, seg_move = plan.segs, plan.seg_move

    t0 = time.perf_counter()
    res.precision = "f32" if stock.z.dtype == np.float32 else "f64"
    runs = list(cutter_runs(plan))
    small = numpy_sweep(stock.z.dtype, stock.z.shape, stock.x0, stock.y0, stock.dx, segs, runs,
                        arch)
    start_engine(res, timing, arch, small)
    if small:
        from kernels.reference import sweep_segments_numpy as sweep
    else:
        sweep = K.sweep_segments
        compile0 = K.timings()["compile_s"]
    # consecutive runs of the same cutter, in program order
    removed = np.zeros(len(segs))
    evals = 0
    k_wall = k_cpu = 0.0
    with Progress("sweep", max(len(plan.sel), 1), enabled=None if progress else False) as bar:
        for c, part in runs:
            rem = np.zeros(len(part), stock.z.dtype)
            extra = {} if small else {"removed_exact": ~plan.feed[seg_move[part]]}  # rapids
            n = sweep(stock.z, stock.move, stock.x0, stock.y0, stock.dx, segs[part],
                      seg_move[part].astype(np.int32), c.radius, c.corner, arch=arch,
                      progress=bar.update, removed=rem, **extra)
            removed[part] = rem
            if not small:
                st = K.last_stats()
                evals += st.get("evals", 0)
                k_wall += st.get("kernel_s", 0.0)
                k_cpu += st.get("kernel_cpu_s", 0.0)
            else:
                evals += n
    t_sweep = time.perf_counter() - t0
    if not small:   # the kernel launches alone: wall, and CPU of all this process's threads
        timing["kernel"], timing["kernel_cpu"] = k_wall, k_cpu
    timing["compile"] = 0.0 if small else K.timings()["compile_s"] - compile0
    timing["sweep"] = t_sweep - timing["compile"]
    if math.isfinite(stock.bottom):
        np.maximum(stock.z, stock.z.dtype.type(stock.bottom), out=stock.z)

    res.collisions, w = rapid_collisions(plan, moves, removed, collision_tol)
    if w:
        res.warnings.append(w)
    res.segments = len(plan.sel)
    res.evals = int(evals)
    timing["total"] = time.perf_counter() - t_all
    res.timing_s = {k: round(float(v), 6) for k, v in timing.items()}
    return res


def _first_z_change(moves) -> int:
    """Index of the first move whose end z differs from the start position's; -1 if none."""
    z0 = moves["start"][0, 2]
    changed = np.flatnonzero(moves["end"][:, 2] != z0)
    return int(changed[0]) if len(changed) else -1


__all__ = ["simulate", "SimResult", "SegmentPlan", "plan_segments", "cutter_runs",
           "rapid_collisions"]
