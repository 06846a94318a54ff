"""The Python API of dexelmill: :func:`simulate`, :func:`check`, :func:`load_design`,
:func:`plan`, each returning a value object (a dataclass). ``import sim`` exposes them.

    import sim

    design = sim.load_design("data/designs/cubic_bezier_die.json")
    p = sim.plan(design, "ball:d=5", tolerance=0.02, scallop=0.06, angle_deg=90,
                 out="out/finish.nc")
    r = sim.check("out/finish.nc", design, "ball:d=5", max_scallop=0.06, max_gouge=0.02,
                  resolution=0.05, out_dir="out/check")
    print(r.ok, r.summary)

The command line (:mod:`sim.cli`) is a thin layer over these functions. Importing this module
is cheap: NumPy, taichi, open3d and the rest are imported inside the functions.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Optional

__all__ = ["simulate", "check", "load_design", "plan", "SimulationResult", "CheckResult",
           "PlanResult"]


# ---------------------------------------------------------------------------- value objects
@dataclass
class SimulationResult:
    """What :func:`simulate` returns.

    ``report``: the content of ``report.json`` (grid, moves, path lengths, machining time,
    timings and, with a design, ``deviation_mm``, ``normal_deviation_mm``, ``scallop_mm``,
    ``gouge``); ``stock``: the machined :class:`sim.stock.Stock` (``z`` heights, ``move``
    provenance, ``x0``, ``y0``, ``dx``); ``deviation``, ``scallop``, ``gouges``: the analysis
    maps (None without a design); ``files``: the files written (name -> path; empty without
    ``out_dir``)."""
    report: dict
    stock: Any = None
    deviation: Any = None
    scallop: Any = None
    gouges: Any = None
    files: dict = field(default_factory=dict)

    @property
    def scallop_max(self) -> Optional[float]:
        """Largest scallop height in mm (along the normal), None without a design."""
        return (self.report.get("scallop_mm") or {}).get("max")

    @property
    def gouge_max(self) -> float:
        """Deepest gouge in mm (positive), 0.0 where nothing gouges; None without a design."""
        g = self.report.get("gouge")
        if g is None:
            return None
        return (g.get("worst") or {}).get("depth_mm", 0.0)

    @property
    def excess_max(self) -> Optional[float]:
        """Largest material left over the design in mm, along the design normal (the measure
        of ``max_excess``); None without a design."""
        return (self.report.get("normal_deviation_mm") or {}).get("max_excess")


@dataclass
class CheckResult:
    """What :func:`check` returns: ``ok`` (every limit holds), ``violations`` (one
    :class:`sim.testing.Violation` per exceeded limit, with its place and G-code lines),
    ``limits`` (the limits asked, mm), ``simulation`` (the :class:`SimulationResult`)."""
    ok: bool
    violations: list
    limits: dict
    simulation: SimulationResult

    @property
    def report(self) -> dict:
        return self.simulation.report

    @property
    def summary(self) -> str:
        """One line: scallop max, gouge max (cells), excess max — what ``dexelmill check``
        prints."""
        report = self.simulation.report
        sc, g, d = report["scallop_mm"], report["gouge"], report["normal_deviation_mm"]
        return (f"scallop max {_f(sc.get('max'))} mm, gouge max "
                f"{_f((g.get('worst') or {}).get('depth_mm', 0.0))} mm ({g['cells']} cells), "
                f"excess max {_f(d.get('max_excess'))} mm")


@dataclass
class PlanResult:
    """What :func:`plan` returns: ``toolpath`` (:class:`cam.plan.planner.ToolPath`: passes, CC
    and CL points), ``cutter``, ``stats`` (the plan statistics, the rows of the thesis's table
    5-2; with ``compare_thesis`` also ``thesis_table_5_2`` and ``thesis_die``), ``gcode`` (the
    program text), ``warnings``, and the paths written (``gcode_path``, ``dxf_path``,
    ``stats_path``; None when not asked)."""
    toolpath: Any
    cutter: Any
    stats: dict
    gcode: str
    warnings: list = field(default_factory=list)
    gcode_path: Optional[str] = None
    dxf_path: Optional[str] = None
    stats_path: Optional[str] = None

    @property
    def thesis_row(self) -> Optional[dict]:
        """The thesis's table 5-2 row for this die (with ``compare_thesis``), else None."""
        key = self.stats.get("thesis_die")
        return self.stats["thesis_table_5_2"].get(key) if key else None


def _f(v):
    return "n/a" if v is None else f"{v:.4f}"


# ---------------------------------------------------------------------------- functions
def load_design(path):
    """Read a design file by its suffix and return a :class:`cam.design.bezier.Design`
    (patches, bounds, name, source): ``.json`` (DESIGN.md's design JSON), ``.step/.stp/.iges/.igs``
    (a :class:`cam.design.trimmed.TrimmedDesign`, needs the ``dexelmill[cad]`` extra),
    ``.stl/.obj/.ply/.dxf`` (a :class:`cam.design.mesh.MeshDesign`). Raises
    :class:`cam.errors.InputError` on a bad file."""
    from cam.design.design_io import load_design as _load

    return _load(path)


def simulate(program, tool=None, *, design=None, tools=None, stock="auto", resolution=None,
             out_dir=None, **options) -> SimulationResult:
    """Sweep ``tool`` through ``stock`` along the G-code ``program`` and, with a ``design``,
    analyse the result against it.

    ``program``: a G-code file path (or a parsed :class:`sim.gcode.Program`); ``tool``: a tool
    spec (``"ball:d=5"``, ``"flat:d=6"``, ``"bull:d=10,r=1"``) or ``tools``: a tool table
    (path or ``{T: spec}``); ``design``: a design path or :class:`~cam.design.bezier.Design`;
    ``stock``: ``"auto"`` or ``"X0,Y0,Z0:X1,Y1,Z1"``; ``resolution``: node spacing in mm
    (default about 10^7 nodes); ``out_dir``: where to write ``heightmap.npz``,
    ``report.json``, images, mesh and render (None: nothing written).

    Other options (as ``dexelmill simulate``): ``tcp`` ("tip"|"center"), ``arch``
    ("cpu"|"cuda"|"vulkan"|"auto"), ``initial`` (an earlier heightmap.npz), ``margin``,
    ``gouge_tolerance``, ``chord_tol``, ``clearance`` (mm), ``images``, ``render`` (bool),
    ``mesh`` ("ply"|"stl"|None), ``progress`` (bool)."""
    from sim.pipeline import run_full

    res = run_full(program, design, tool, stock, out_dir, tools=tools, resolution=resolution,
                   **options)
    return SimulationResult(report=res.report, stock=res.stock, deviation=res.dev,
                            scallop=res.scallop, gouges=res.gouges, files=dict(res.files))


def check(program, design, tool=None, *, max_scallop=None, max_gouge=None, max_excess=None,
          **simulate_options) -> CheckResult:
    """Simulate ``program`` against ``design`` (see :func:`simulate` for the options) and hold
    it to the limits, in mm: ``max_scallop`` (scallop height along the normal), ``max_gouge``
    (gouge depth), ``max_excess`` (material left), all along the design normal. At least one
    limit is needed.
    Returns a :class:`CheckResult`; ``ok`` is False when a limit is exceeded (nothing is
    raised for that: see :func:`sim.testing.assert_within_limits` for tests)."""
    from cam.errors import InputError
    from sim.testing import check_limits

    if design is None:
        raise InputError("check needs a design")
    limits = {"max_scallop": max_scallop, "max_gouge": max_gouge, "max_excess": max_excess}
    if all(v is None for v in limits.values()):
        raise InputError("give at least one of max_scallop, max_gouge, max_excess")
    for name, v in limits.items():
        if v is not None and v < 0:
            raise InputError(f"{name} must be >= 0")
    result = simulate(program, tool, design=design, limits=limits, **simulate_options)
    bad = check_limits(result.report, max_scallop, max_gouge, max_excess)
    return CheckResult(ok=not bad, violations=bad, limits=limits, simulation=result)


def plan(design, tool, tolerance: float, scallop: float, *, strategy: str = "zigzag",
         angle_deg: float = 0.0, feed: float = 1000.0, spindle: float = 10000.0,
         tool_number: int = 1, refuse_gouge: bool = False, out=None, dxf=None, stats=None,
         compare_thesis: bool = False) -> PlanResult:
    """Plan a finishing path on ``design`` (path or Design) for ``tool`` (spec or cutter) at
    chord ``tolerance`` and ``scallop`` height (mm), and write it.

    ``strategy``: "zigzag" (passes at ``angle_deg`` from +X in xy) or "isoparametric";
    ``feed`` (mm/min), ``spindle`` (rpm), ``tool_number``; ``refuse_gouge``: raise instead of
    warning when the tool is larger than the smallest concave radius. ``out``: G-code file,
    ``dxf``: DXF with the CC and CL polylines, ``stats``: statistics JSON; with
    ``compare_thesis`` the statistics carry the thesis's table 5-2 beside ours. The statistics
    come from interpreting the program written (moves, path lengths, machining time)."""
    import json
    import math

    from cam.errors import InputError
    from cam.fileio import write_text
    from cam.output.gcode_writer import gcode_text, write_gcode
    from cam.plan.planner import plan as _plan
    from cam.plan.thesis_table import THESIS_TABLE_5_2, guess_die
    from cam.tools import Cutter, parse_tool_spec
    from sim.gcode import parse_string

    for name, v in (("tolerance", tolerance), ("scallop", scallop)):
        if not (v > 0 and math.isfinite(v)):
            raise InputError(f"{name} must be a positive number of mm, got {v:g}")
    label = str(design) if isinstance(design, (str, os.PathLike)) else ""
    if isinstance(design, (str, os.PathLike)):
        design = load_design(design)
    cutter = tool if isinstance(tool, Cutter) else parse_tool_spec(tool)
    tp = _plan(design, cutter, tolerance, scallop, strategy=strategy, angle_deg=angle_deg,
               feed=feed, spindle=spindle, tool_number=tool_number, refuse_gouge=refuse_gouge)
    if out:
        info = write_gcode(tp, out)
        text = open(out, encoding="ascii").read()
    else:
        text, blocks = gcode_text(tp)
        info = {"gcode_blocks": blocks, "file_bytes": len(text.encode())}
    prog = parse_string(text, filename=str(out) if out else "<plan>")
    st = tp.stats(program=prog, file_bytes=info["file_bytes"], gcode_blocks=info["gcode_blocks"])
    if dxf:
        from cam.output.dxf_writer import write_dxf
        write_dxf(tp, dxf)
    if compare_thesis:
        st["thesis_table_5_2"] = THESIS_TABLE_5_2
        st["thesis_die"] = guess_die(design.name + " " + (label or str(design.source or "")))
    if stats:
        write_text(stats, json.dumps(st, indent=2, default=float) + "\n")
    return PlanResult(toolpath=tp, cutter=cutter, stats=st, gcode=text,
                      warnings=list(tp.warnings), gcode_path=str(out) if out else None,
                      dxf_path=str(dxf) if dxf else None, stats_path=str(stats) if stats else None)
