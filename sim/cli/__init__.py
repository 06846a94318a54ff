"""The ``dexelmill`` command line (contract in DESIGN.md).

Each subcommand lives in its own module ``sim.cli.<name>`` exposing ``add_arguments(parser)``
and ``run(args) -> int``; heavy imports happen inside ``run`` so that ``--help`` stays fast.
Exit codes: 0 success, 1 a ``check`` limit exceeded, 2 bad input or usage.

The commands are a thin layer over the Python API of :mod:`sim` (``sim.simulate``,
``sim.check``, ``sim.load_design``, ``sim.plan``) and the modules below it; they parse
arguments, call, and print. May import anything in ``sim`` and ``cam``; nothing outside
``sim.cli`` imports it (the console script and ``python -m sim.cli`` enter here).
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from cam.errors import InputError

COMMANDS = {
    "simulate": ("sim.cli.simulate", "sweep a tool through stock along a G-code program"),
    "check": ("sim.cli.check", "simulate and check scallop/gouge/excess limits (exit 1 if exceeded)"),
    "moves": ("sim.cli.moves", "interpret a G-code program and list its canonical moves"),
    "design": ("sim.cli.design", "describe a Bezier design (bounds, curvature, height field)"),
    "plan": ("sim.cli.plan", "plan a finishing tool path on a design and write G-code/DXF"),
    "demo": ("sim.cli.demo", "plan, simulate and check the bundled die; results in out/demo"),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="dexelmill", description=__doc__.splitlines()[0])
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (modname, helptext) in COMMANDS.items():
        p = sub.add_parser(name, help=helptext, description=helptext)
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show tracebacks on errors")
        try:
            mod = importlib.import_module(modname)
        except ModuleNotFoundError as exc:  # a command not built yet
            if exc.name != modname:
                raise
            p.set_defaults(_module=None)
            continue
        mod.add_arguments(p)
        p.set_defaults(_module=mod)
    return parser


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    parser = build_parser()
    args = parser.parse_args(argv)
    if args._module is None:
        print(f"dexelmill: '{args.command}' is not available in this build", file=sys.stderr)
        return 2
    try:
        return int(args._module.run(args) or 0)
    except InputError as exc:
        if args.debug:
            raise
        print(f"dexelmill: {exc}" if not exc.file else str(exc), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dexelmill: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
