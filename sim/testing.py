"""Limits on a finishing program, for users' own pytest suites.

    from sim.testing import assert_within_limits

    def test_finishing_program():
        assert_within_limits("finish.nc", "die.json", "ball:d=5",
                             max_scallop=0.01, max_gouge=0.002, resolution=0.02)

The same simulation and analysis as ``dexelmill check``; on failure an ``AssertionError``
lists each exceeded limit, by how much, where, and the G-code lines.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass
class Violation:
    what: str            # "scallop" | "gouge" | "excess"
    value: float         # mm
    limit: float         # mm
    x: float | None
    y: float | None
    lines: list

    def message(self) -> str:
        where = "" if self.x is None else f" at x={self.x:.4f} y={self.y:.4f}"
        lines = f", G-code line(s) {', '.join(str(v) for v in self.lines)}" if self.lines else ""
        return (f"max {self.what} {self.value:.4f} mm exceeds the limit {self.limit:.4f} mm by "
                f"{self.value - self.limit:.4f} mm{where}{lines}")


def check_limits(report: dict, max_scallop=None, max_gouge=None, max_excess=None) -> list:
    """The limits exceeded by a report (from :func:`sim.pipeline.run`)."""
    out = []
    if "scallop_mm" not in report:
        raise ValueError("the report has no design analysis (give a design)")
    sc = report["scallop_mm"]
    if max_scallop is not None and sc.get("max") is not None and sc["max"] > max_scallop:
        at = sc.get("max_at") or {}
        out.append(Violation("scallop", sc["max"], max_scallop, at.get("x"), at.get("y"),
                             sc.get("max_lines", [])))
    g = report["gouge"]
    w = g.get("worst")
    if max_gouge is not None and w is not None and w["depth_mm"] > max_gouge:
        lines = list(g.get("lines") or ([w["line"]] if w.get("line") else []))[:10]
        out.append(Violation("gouge", w["depth_mm"], max_gouge, w["x"], w["y"], lines))
    # excess along the design normal (DESIGN.md: the measure every limit uses); reports that
    # predate it carry the vertical measure only
    d = report.get("normal_deviation_mm") or report["deviation_mm"]
    if max_excess is not None and d.get("max_excess") is not None and d["max_excess"] > max_excess:
        at = d.get("max_excess_at") or {}
        ln = list(at.get("lines") or ([at["line"]] if at.get("line") else []))
        out.append(Violation("excess", d["max_excess"], max_excess, at.get("x"), at.get("y"), ln))
    return out


def assert_within_limits(program, design, tool, max_scallop=None, max_gouge=None,
                         max_excess=None, **simulate_options) -> dict:
    """Simulate ``program`` with ``tool`` against ``design``; raise AssertionError if a limit is
    exceeded.  ``simulate_options`` go to :func:`sim.pipeline.run` (resolution, stock, margin,
    tcp, tools, out_dir, ...).  Returns the report."""
    from sim.pipeline import run

    opts = dict(simulate_options)
    opts.setdefault("images", False)
    opts.setdefault("render", False)
    opts.setdefault("mesh", None)
    out_dir = opts.pop("out_dir", None)
    stock = opts.pop("stock", "auto")
    if tool is None and "tools" not in opts:
        raise ValueError("give a tool spec or tools=TABLE")
    report = run(program, design, tool, stock, out_dir, **opts)
    bad = check_limits(report, max_scallop, max_gouge, max_excess)
    if bad:
        raise AssertionError("; ".join(v.message() for v in bad))
    return report
