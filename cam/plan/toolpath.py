"""The planned tool path as a value: passes (CL and CC points), the plan's statistics
(the rows of the thesis's table 5-2) and the planner's error.

Part of :mod:`cam.plan.planner` (see its docstring for the method).
"""
from __future__ import annotations
import dataclasses
from typing import Optional
import numpy as np
from cam.plan.cutter_location import cutter_spec
from cam.errors import InputError


class PlanError(InputError):
    """The requested plan cannot be made (tool too large for the design, bad options)."""


@dataclasses.dataclass
class PlanPass:
    cl: np.ndarray            # (N, 3) tool-tip positions in machining order
    cc: np.ndarray            # (N, 3) contact points (NaN where the tool touches nothing)
    offset: float             # zig-zag: cross coordinate q of the plane; iso: the parameter
    on_design: np.ndarray     # (N,) bool: the tool touches the design at this CL point


@dataclasses.dataclass
class ToolPath:
    design_name: str
    cutter: object
    strategy: str
    angle_deg: float
    tolerance: float
    scallop: float
    passes: list
    clearance: float
    floor: float
    side_steps: np.ndarray          # spacing between consecutive passes (xy, mm) (zig-zag)
    cc_side_steps: np.ndarray       # distance between CC points of adjacent passes, per sample
    forward_deviation: float        # worst deviation of a straight CL move from the true path
    forward_gouge_side: float       # worst deviation below the true path (tool too low)
    forward_excess_side: float      # worst deviation above
    predicted_scallop: float        # worst scallop (mm): the side-step search's estimate off
                                    # the steep walls along the pass, exact on them (wall_excess)
    min_radius_of_curvature: Optional[float]
    min_concave_radius: Optional[float]
    warnings: list
    feed: float = 1000.0
    plunge_feed: float = 300.0
    spindle: float = 10000.0
    tool_number: int = 1
    design_analysis: Optional[dict] = None
    wall_excess: Optional[float] = None   # exact worst thickness (mm, along the design normal)
                                          # on steep walls along the pass, on the planned passes

    # --------------------------------------------------------------------- derived data
    def cl_polyline(self) -> np.ndarray:
        """All CL points in machining order (passes concatenated; links are straight moves)."""
        return np.concatenate([p.cl for p in self.passes]) if self.passes else np.zeros((0, 3))

    def forward_steps(self, on_design_only: bool = True) -> np.ndarray:
        out = []
        for p in self.passes:
            L = np.linalg.norm(np.diff(p.cl, axis=0), axis=1)
            if on_design_only:
                m = p.on_design[1:] | p.on_design[:-1]
                L = L[m]
            out.append(L)
        return np.concatenate(out) if out else np.zeros(0)

    def cc_points(self) -> int:
        return int(sum(int(np.count_nonzero(p.on_design)) for p in self.passes))

    def stats(self, program=None, file_bytes=None, gcode_blocks=None) -> dict:
        """The rows of the thesis's table 5-2 for this plan (program: a parsed sim.gcode
        Program of the written file, for blocks/time)."""
        fs = self.forward_steps()
        ss = self.side_steps
        cs = self.cc_side_steps

        def mmm(a):
            a = np.asarray(a, float)
            a = a[np.isfinite(a)]
            if a.size == 0:
                return {"min": None, "mean": None, "max": None}
            return {"min": float(a.min()), "mean": float(a.mean()), "max": float(a.max())}

        cl = self.cl_polyline()
        segs = sum(max(len(p.cl) - 1, 0) for p in self.passes) + max(len(self.passes) - 1, 0)
        length = float(np.linalg.norm(np.diff(cl, axis=0), axis=1).sum()) if len(cl) > 1 else 0.0
        out = {
            "design": self.design_name,
            "cutter": cutter_spec(self.cutter),
            "strategy": self.strategy,
            "angle_deg": self.angle_deg,
            "tolerance_mm": self.tolerance,
            "scallop_mm": self.scallop,
            "cc_points": self.cc_points(),
            "segments": int(segs),
            "passes": len(self.passes),
            "path_length_mm": length,
            "forward_step_mm": mmm(fs),
            "side_step_mm": mmm(ss),
            "cc_side_step_mm": mmm(cs),
            "forward_deviation_mm": self.forward_deviation,
            "predicted_scallop_mm": self.predicted_scallop,
            "min_radius_of_curvature_mm": self.min_radius_of_curvature,
            "min_concave_radius_mm": self.min_concave_radius,
            "warnings": list(self.warnings),
        }
        if program is not None:
            from cam.moves import machining_time, move_counts, path_lengths
            out["gcode_blocks"] = gcode_blocks
            out["machining_time_s"] = float(machining_time(program.moves))
            pl = path_lengths(program.moves)
            out["path_length_mm"] = float(pl["feed"] + pl["rapid"])
            out["path_length_feed_mm"] = float(pl["feed"])
            out["moves"] = move_counts(program.moves)
        else:
            out["gcode_blocks"] = gcode_blocks
            out["machining_time_s"] = self.estimate_time()
        out["file_bytes"] = file_bytes
        return out

    def estimate_time(self, rapid_rate: float = 5000.0) -> float:
        cl = self.cl_polyline()
        if len(cl) < 2:
            return 0.0
        L = float(np.linalg.norm(np.diff(cl, axis=0), axis=1).sum())
        return 60.0 * L / self.feed
