"""The ``dexelmill`` command line.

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
import textwrap

from cam.errors import InputError

DESCRIPTION = """\
dexelmill checks a 3-axis milling program before it runs on a machine.  It sweeps the tool
through a block of stock along the G-code, compares the machined surface with the design
(along the design's normal, as a part-to-CAD comparison does), and tells you how much
material is left (scallops), where the tool cut too deep (gouges) and which G-code lines did
it.  Results go to an output folder: report.html (open it in a browser: maps, 3-D view,
worst places, program listing), report.json, images, a height map and a mesh.  Lengths are
in millimetres."""

EPILOG = """\
examples:
  dexelmill demo --out out/demo
  dexelmill check part.nc --design part.json --tool ball:d=5 --max-scallop 0.06 \\
      --max-gouge 0.02 --out out/part
  dexelmill simulate part.nc --tool flat:d=6 --stock -2,-1,-32:92,89,0 --out out/part
  dexelmill plan part.json --tool ball:d=5 --tolerance 0.02 --scallop 0.06 --out part.nc

'dexelmill COMMAND --help' describes each command's options."""

# name -> (module, one line for the list of commands, what the command does for the user)
COMMANDS = {
    "simulate": ("sim.cli.simulate", "cut the stock along a G-code program and measure it",
                 "Cut a block of stock with the tool along a G-code program and write what "
                 "comes out to --out: the machined height map, report.json and report.html, "
                 "a mesh and images.  With --design the result is compared with the design: "
                 "deviation along the design normal, scallops, gouges and the G-code lines "
                 "responsible."),
    "check": ("sim.cli.check", "simulate and hold the result to limits (exit 1 if exceeded)",
              "Simulate the program against the design (as 'simulate' does) and hold the "
              "result to your limits: --max-scallop, --max-gouge, --max-excess, in mm.  "
              "Prints OK or one FAIL line per exceeded limit with its place and G-code "
              "lines; exit status 0 when every limit holds, 1 when one is exceeded, 2 on bad "
              "input.  report.html shows the verdict per limit."),
    "moves": ("sim.cli.moves", "read a G-code program and list its moves",
              "Read a G-code program (LinuxCNC dialect) and list every motion it makes: line, "
              "kind (rapid, linear, arc), end point, arc centre, feed and tool, as CSV."),
    "design": ("sim.cli.design", "describe a design: size, curvature, whether 3-axis works",
               "Describe a design file: its bounds, the smallest radius of curvature (the "
               "largest ball that fits the concave parts), whether it is a height field (can "
               "be milled from +Z), degenerate points and creases; --mesh writes a mesh."),
    "plan": ("sim.cli.plan", "plan a finishing tool path on a design and write G-code",
             "Plan a finishing tool path on a design for a given chord tolerance and scallop "
             "height, and write it as G-code (and DXF, and statistics)."),
    "demo": ("sim.cli.demo", "plan, simulate and check the bundled die (about 2 minutes)",
             "Plan a finishing path on the bundled thesis die, simulate it and check it "
             "against the scallop and tolerance it was planned for; everything goes to "
             "--out (default out/demo).  Open out/demo/report.html afterwards."),
}


def _version() -> str:
    try:
        from importlib.metadata import version
        return version("dexelmill")
    except Exception:  # noqa: BLE001 - running from a source tree that is not installed
        return "unknown"


class _VersionAction(argparse.Action):
    """``--version``: like argparse's "version" action, but the version is looked up (in
    the installed package's metadata: importlib.metadata, 0.1-0.3 s) only when asked for."""

    def __init__(self, option_strings, dest=argparse.SUPPRESS, default=argparse.SUPPRESS,
                 help="show program's version number and exit"):
        super().__init__(option_strings=option_strings, dest=dest, default=default, nargs=0,
                         help=help)

    def __call__(self, parser, namespace, values, option_string=None):
        parser._print_message(f"dexelmill {_version()}\n", sys.stdout)
        parser.exit()


def build_parser() -> argparse.ArgumentParser:
    fmt = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(prog="dexelmill", description=DESCRIPTION, epilog=EPILOG,
                                     formatter_class=fmt)
    parser.add_argument("--version", action=_VersionAction)
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True,
                                title="commands")
    for name, (modname, helptext, longtext) in COMMANDS.items():
        p = sub.add_parser(name, help=helptext,
                           description=textwrap.fill(longtext, 92))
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


def _option_map(parser: argparse.ArgumentParser) -> dict:
    return {s: a for a in parser._actions for s in a.option_strings}


def _subparsers(parser: argparse.ArgumentParser) -> dict:
    for a in parser._actions:
        if isinstance(a, argparse._SubParsersAction):
            return dict(a.choices)
    return {}


def _resolve(opts: dict, token: str):
    """The action an option token names (exact, or an unambiguous long prefix), else None."""
    name = token.split("=", 1)[0]
    if name in opts:
        return opts[name]
    if name.startswith("--") and len(name) > 2:
        hits = {id(a): a for s, a in opts.items() if s.startswith(name)}
        if len(hits) == 1:
            return next(iter(hits.values()))
    return None


def join_dash_values(parser: argparse.ArgumentParser, argv: list[str]) -> list[str]:
    """``--stock -2,-1,-32:92,89,0`` -> ``--stock=-2,-1,-32:92,89,0``: argparse takes a value
    that starts with ``-`` (and is not a plain negative number) for an option of its own.
    For every option that takes one value, a following token that starts with ``-`` and is
    not itself an option of the command is joined to it."""
    subs = _subparsers(parser)
    opts = _option_map(parser)
    in_sub = False
    out: list[str] = []
    k = 0
    while k < len(argv):
        t = argv[k]
        if t == "--":
            out.extend(argv[k:])
            break
        if not in_sub and t in subs:
            opts, in_sub = _option_map(subs[t]), True
            out.append(t)
            k += 1
            continue
        act = _resolve(opts, t) if t.startswith("-") else None
        nxt = argv[k + 1] if k + 1 < len(argv) else None
        if (act is not None and act.nargs is None and act.option_strings and "=" not in t
                and not isinstance(act, (argparse._StoreConstAction, argparse._VersionAction,
                                         argparse._HelpAction, argparse._CountAction))
                and nxt is not None and nxt.startswith("-") and len(nxt) > 1
                and _resolve(opts, nxt) is None):
            out.append(f"{t}={nxt}" if t.startswith("--") else t + nxt)
            k += 2
            continue
        out.append(t)
        k += 1
    return out


def main(argv: list[str] | None = None) -> int:
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    from cam.open3d_stub import install
    install()       # before anything imports open3d (cam.open3d_stub.load does it too)
    parser = build_parser()
    args = parser.parse_args(join_dash_values(parser, sys.argv[1:] if argv is None
                                              else list(argv)))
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
