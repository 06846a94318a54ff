"""``dexelmill check``: simulate, then exit 0 if all limits hold, 1 if any is exceeded."""
from __future__ import annotations

import sys


def add_arguments(p) -> None:
    from sim.cli.simulate import add_arguments as sim_args
    sim_args(p)
    for act in p._actions:          # the design is what check compares with: required here
        if act.dest == "design":
            act.help = "design to compare against (required)"
    p.add_argument("--max-scallop", type=float, metavar="MM", help="largest allowed scallop")
    p.add_argument("--max-gouge", type=float, metavar="MM", help="largest allowed gouge depth")
    p.add_argument("--max-excess", type=float, metavar="MM",
                   help="largest allowed material left over the design, along its normal")


def run(args) -> int:
    from cam.errors import InputError
    from sim.api import check
    from sim.cli.simulate import check_arguments, simulate_options

    if getattr(args, "design", None) is None:
        raise InputError("check needs --design D (.json, .step, .iges, .stl, .obj, .ply or .dxf)")
    for name in ("max_scallop", "max_gouge", "max_excess"):
        v = getattr(args, name)
        if v is not None and v < 0:
            raise InputError(f"--{name.replace('_', '-')} must be >= 0")
    if args.max_scallop is None and args.max_gouge is None and args.max_excess is None:
        raise InputError("give at least one of --max-scallop, --max-gouge, --max-excess")
    check_arguments(args)
    opts = simulate_options(args)   # bars on a terminal only
    design = opts.pop("design")
    res = check(args.program, design, args.tool, max_scallop=args.max_scallop,
                max_gouge=args.max_gouge, max_excess=args.max_excess, **opts)
    if not res.ok:
        for v in res.violations:
            print(f"FAIL: {v.message()}")
        print(res.summary)
        return 1
    print(f"OK: {res.summary}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(1)
