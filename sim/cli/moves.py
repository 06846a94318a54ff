"""``dexelmill moves PROGRAM [--csv OUT.csv]``: interpret a G-code program and list its moves.

One CSV row per canonical motion (canned cycles and G28/G30 expanded), columns
``line,kind,x,y,z,cx,cy,cz,plane,turns,feed,tool,file`` (DESIGN.md; ``file`` is empty for
the program itself and the subroutine file's path for blocks read from one): end point and arc centre in mm
relative to the active G5x/G92 origin, as LinuxCNC's canonical commands report them, so rows
compare one to one with ``../shared/tools/lcnc/lcnc_moves.sh``. A summary (move counts, path
lengths, machining time) goes to stderr with ``--summary``.
"""
from __future__ import annotations

import sys


def add_arguments(parser):
    parser.add_argument("program", help="G-code file (RS274NGC / Fanuc style)")
    parser.add_argument("--csv", metavar="OUT", help="write the CSV here (default: stdout)")
    parser.add_argument("--inch", action="store_true",
                        help="start-up units G20 (inch) instead of G21 (mm)")
    parser.add_argument("--block-delete", action="store_true",
                        help="skip blocks that start with '/' (block delete switch on)")
    parser.add_argument("--lenient", action="store_true",
                        help="warn about recognised but unsimulated features (cutter "
                             "compensation, o-word subroutines, tapping...) instead of failing")
    parser.add_argument("--subroutines", action="append", default=[], metavar="DIR",
                        help="directory searched for NAME.ngc when 'O<NAME> call' names a "
                             "subroutine the program does not define (repeatable, searched "
                             "in order; LinuxCNC's SUBROUTINE_PATH)")
    parser.add_argument("--max-blocks", type=int, default=10 ** 8, metavar="N",
                        help="stop with an error after N executed blocks (a program that "
                             "loops forever; default 100000000)")
    parser.add_argument("--tools", metavar="TABLE",
                        help="tool table (JSON or LinuxCNC .tbl): diameters for G41/G42 "
                             "cutter radius compensation (default: every tool diameter 0)")
    parser.add_argument("--keep-going", action="store_true",
                        help="report every error in the file, not only the first")
    parser.add_argument("--summary", action="store_true",
                        help="print move counts, path lengths and machining time to stderr")
    parser.add_argument("--rapid-rate", type=float, default=5000.0, metavar="MM_MIN",
                        help="rapid traverse rate for the machining-time estimate "
                             "(default 5000 mm/min)")


def run(args) -> int:
    from sim.gcode import (GcodeError, machining_time, move_counts, moves_to_rows, parse_file,
                           path_lengths)
    from cam.fileio import atomic_path

    tools = None
    if args.tools:
        from cam.tools import load_tool_table
        tools = load_tool_table(args.tools)
    try:
        prog = parse_file(args.program, block_delete=args.block_delete, lenient=args.lenient,
                          keep_going=args.keep_going, units="inch" if args.inch else "mm",
                          subroutines=args.subroutines, max_blocks=args.max_blocks,
                          tools=tools)
    except GcodeError as exc:
        if len(exc.errors) > 1 and not getattr(args, "debug", False):
            for line in exc.lines():
                print(line, file=sys.stderr)
            return 2
        raise
    for w in prog.warnings:
        print(w, file=sys.stderr)
    text = "\n".join(moves_to_rows(prog.moves, prog.files)) + "\n"
    if args.csv:
        with atomic_path(args.csv) as tmp:
            with open(tmp, "w", encoding="utf-8", newline="\n") as fh:
                fh.write(text)
    else:
        try:
            sys.stdout.write(text)
            sys.stdout.flush()
        except BrokenPipeError:          # `dexelmill moves x.nc | head`
            return 0
    if args.summary:
        c = move_counts(prog.moves)
        length = path_lengths(prog.moves)
        t = machining_time(prog.moves, args.rapid_rate, dwell_s=prog.dwell_s)
        print(f"{prog.source}: {c['total']} moves ({c['rapid']} rapid, {c['linear']} linear, "
              f"{c['arc']} arc); feed {length['feed']:.3f} mm, rapid {length['rapid']:.3f} mm; "
              f"machining time {t:.1f} s at rapid {args.rapid_rate:g} mm/min", file=sys.stderr)
    return 0
