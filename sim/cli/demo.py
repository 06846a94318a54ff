"""``dexelmill demo``: the whole job on the bundled default, written to ``--out``.

1. ``plan`` a zig-zag finishing path with a 5 mm ball (the thesis's finishing cutter) on the
   thesis's cubic-Bezier profile die (``data/designs/cubic_bezier_die.json``, the half cavity
   opening toward +Z), passes across the die axis (``--angle 90``), for a chord tolerance of
   0.02 mm and a scallop of 0.06 mm (table 5-2's scallop): ``finish.nc``, ``finish.dxf``,
   ``plan_stats.json`` with the thesis beside it;
2. ``check`` the program: simulate it through a stock at 0.02 mm, analyse it against the design
   and hold it to the scallop and tolerance it was planned for (heightmap, report, images,
   render, mesh).

Exit status is the check's (0: the planned program meets its own limits).
"""
from __future__ import annotations

from pathlib import Path

DATA = Path(__file__).resolve().parents[2] / "data"
DESIGN = DATA / "designs" / "cubic_bezier_die.json"
ANGLE = 90.0         # degrees: passes across the die axis, along its circular sections
TOOL = "ball:d=5"
TOLERANCE = 0.02     # mm, chord tolerance asked of the planner = gouge limit of the check
SCALLOP = 0.06       # mm, scallop height asked of the planner
RESOLUTION = 0.02    # mm, simulation grid
# The check holds the program to the scallop it was planned for and to the chord tolerance as
# the deepest gouge.
CHECK_SCALLOP = SCALLOP
MARGIN = 0.0


def add_arguments(p) -> None:
    p.add_argument("--out", default="out/demo", metavar="DIR",
                   help="output folder (default out/demo)")
    p.add_argument("--arch", choices=("auto", "cpu", "cuda", "vulkan"), default="cpu",
                   help="Taichi backend for the simulation")


def steps(out: Path, arch: str = "cpu") -> list[list[str]]:
    """The two command lines the demo runs, as argument lists for ``dexelmill``."""
    program = out / "finish.nc"
    return [
        ["plan", str(DESIGN), "--tool", TOOL, "--tolerance", str(TOLERANCE),
         "--scallop", str(SCALLOP), "--angle", str(ANGLE), "--out", str(program),
         "--dxf", str(out / "finish.dxf"),
         "--stats", str(out / "plan_stats.json"), "--compare-thesis"],
        ["check", str(program), "--design", str(DESIGN), "--tool", TOOL,
         "--resolution", str(RESOLUTION), "--out", str(out), "--arch", arch,
         "--max-scallop", str(CHECK_SCALLOP), "--max-gouge", str(TOLERANCE)]
        + (["--margin", str(MARGIN)] if MARGIN else []),
    ]


def run(args) -> int:
    import sys
    import time

    from sim.cli import build_parser

    out = Path(args.out)
    parser = build_parser()
    t0 = time.perf_counter()
    for argv in steps(out, args.arch):
        print("$ dexelmill " + " ".join(argv), file=sys.stderr)
        sub = parser.parse_args(argv)
        rc = int(sub._module.run(sub) or 0)
        if rc:
            print(f"demo: '{argv[0]}' exited {rc}", file=sys.stderr)
            return rc
    print(f"demo: done in {time.perf_counter() - t0:.1f} s; results in {out}/", file=sys.stderr)
    return 0
