"""``dexelmill plan``: finishing tool path on a design -> G-code, DXF, statistics."""
from __future__ import annotations


def add_arguments(p) -> None:
    p.add_argument("design", help="design file (JSON Bezier patches, STEP, IGES, STL, DXF)")
    p.add_argument("--tool", required=True, help="tool spec, e.g. ball:d=5, flat:d=6, bull:d=10,r=1")
    p.add_argument("--tolerance", type=float, required=True, help="chord tolerance delta (mm)")
    p.add_argument("--scallop", type=float, required=True, help="scallop height h (mm)")
    p.add_argument("--strategy", choices=["zigzag", "isoparametric"], default="zigzag")
    p.add_argument("--angle", type=float, default=0.0, help="zig-zag pass direction in xy (deg from +X)")
    p.add_argument("--feed", type=float, default=1000.0, help="feed rate mm/min (default 1000)")
    p.add_argument("--spindle", type=float, default=10000.0, help="spindle speed rpm")
    p.add_argument("--tool-number", type=int, default=1, help="T number (default 1)")
    p.add_argument("--refuse-gouge", action="store_true",
                   help="fail (exit 2) when the tool is larger than the minimum concave radius")
    p.add_argument("--out", help="G-code output (PROG.nc)")
    p.add_argument("--dxf", help="DXF output with CC and CL polylines")
    p.add_argument("--stats", help="statistics JSON (the rows of the thesis's table 5-2)")
    p.add_argument("--compare-thesis", action="store_true",
                   help="put our statistics beside the thesis's table 5-2 (printed and in --stats)")


def run(args) -> int:
    import math

    from cam.errors import InputError
    from sim.api import plan

    for name in ("tolerance", "scallop"):
        v = getattr(args, name)
        if not (v > 0 and math.isfinite(v)):
            raise InputError(f"--{name} must be a positive number of mm, got {v:g}")
    from sim.progress import Progress
    with Progress("planning", None) as bar:   # a bar on a terminal only
        res = plan(args.design, args.tool, args.tolerance, args.scallop,
                   strategy=args.strategy, angle_deg=args.angle, feed=args.feed,
                   spindle=args.spindle, tool_number=args.tool_number,
                   refuse_gouge=args.refuse_gouge, out=args.out, dxf=args.dxf,
                   stats=args.stats, compare_thesis=args.compare_thesis)
        bar.update(1)
    stats, cutter = res.stats, res.cutter
    for w in res.warnings:
        print(f"dexelmill plan: warning: {w}")
    if args.compare_thesis:
        key = stats["thesis_die"]
        row = res.thesis_row
        if row:
            print(f"{'quantity':28s} {'ours':>14s} {'thesis (' + key + ')':>28s}")
            pairs = [("tolerance mm", args.tolerance, row["tolerance_u_w_mm"]),
                     ("scallop mm", args.scallop, row["scallop_mm"]),
                     ("min radius of curvature mm", stats["min_radius_of_curvature_mm"], row["min_radius_of_curvature_mm"]),
                     ("cutter radius mm", cutter.radius, row["cutter_radius_finishing_mm"]),
                     ("side step mm (mean)", stats["side_step_mm"]["mean"], row["side_step_mm"]),
                     ("forward step mm (mean)", stats["forward_step_mm"]["mean"], row["forward_step_mm"]),
                     ("CC points", stats["cc_points"], row["cc_points"]),
                     ("segments", stats["segments"], row["segments"]),
                     ("passes", stats["passes"], row["passes"]),
                     ("path length mm", stats["path_length_mm"], row["path_length_printed"]),
                     ("G-code blocks", stats["gcode_blocks"], row["gcode_blocks"]),
                     ("file bytes", stats["file_bytes"], row["file_bytes"]),
                     ("finishing time min", stats["machining_time_s"] / 60.0, row["finishing_time_min"])]
            for k, a, b in pairs:
                a_s = f"{a:.4g}" if isinstance(a, float) else str(a)
                print(f"{k:28s} {a_s:>14s} {str(b):>28s}")
        else:
            print("dexelmill plan: --compare-thesis: this design is not one of the thesis's dies")
    print(f"plan: {stats['passes']} passes, {stats['cc_points']} CC points, {stats['segments']} segments, "
          f"{stats['path_length_mm']:.1f} mm, {stats['gcode_blocks']} blocks, "
          f"{stats['machining_time_s'] / 60:.2f} min; side step {stats['side_step_mm']['min']:.4g}.."
          f"{stats['side_step_mm']['max']:.4g} mm, forward deviation {stats['forward_deviation_mm']:.4g} mm")
    return 0
