"""``dexelmill check``: simulate, then exit 0 if all limits hold, 1 if any is exceeded."""
from __future__ import annotations

import sys


def add_arguments(p) -> None:
    from sim.cli.simulate import add_arguments as sim_args
    sim_args(p)
    p.add_argument("--max-scallop", type=float, metavar="MM", help="largest allowed scallop")
    p.add_argument("--max-gouge", type=float, metavar="MM", help="largest allowed gouge depth")
    p.add_argument("--max-excess", type=float, metavar="MM",
                   help="largest allowed material left (vertical) over the design")


def run(args) -> int:
    from cam.errors import InputError
    from sim.cli.simulate import run_pipeline
    from sim.testing import check_limits

    if getattr(args, "design", None) is None:
        raise InputError("check needs --design D.json")
    for name in ("max_scallop", "max_gouge", "max_excess"):
        v = getattr(args, name)
        if v is not None and v < 0:
            raise InputError(f"--{name.replace('_', '-')} must be >= 0")
    if args.max_scallop is None and args.max_gouge is None and args.max_excess is None:
        raise InputError("give at least one of --max-scallop, --max-gouge, --max-excess")
    report = run_pipeline(args, quiet=True)
    bad = check_limits(report, args.max_scallop, args.max_gouge, args.max_excess)
    sc, g, d = report["scallop_mm"], report["gouge"], report["deviation_mm"]
    summary = (f"scallop max {_f(sc.get('max'))} mm, gouge max "
               f"{_f((g.get('worst') or {}).get('depth_mm', 0.0))} mm ({g['cells']} cells), "
               f"excess max {_f(d.get('max_excess'))} mm")
    if bad:
        for v in bad:
            print(f"FAIL: {v.message()}")
        print(summary)
        return 1
    print(f"OK: {summary}")
    return 0


def _f(v):
    return "n/a" if v is None else f"{v:.4f}"


if __name__ == "__main__":  # pragma: no cover
    sys.exit(1)
