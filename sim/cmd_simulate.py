"""``dexelmill simulate``: sweep the tool through stock along a G-code program.

Writes ``heightmap.npz`` (z, x0, y0, dx, move) and ``report.json`` (grid, moves, path lengths,
machining time, timings; with ``--design`` also the deviation/scallop analysis) to ``--out``.
"""
from __future__ import annotations


def add_arguments(p) -> None:
    p.add_argument("program", metavar="PROGRAM", help="G-code file")
    p.add_argument("--design", metavar="D.json", help="design to compare against (optional)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--tool", metavar="SPEC", help="tool spec, e.g. ball:d=5, flat:d=6, bull:d=10,r=1")
    g.add_argument("--tools", metavar="TABLE", help="tool table (JSON or LinuxCNC .tbl)")
    p.add_argument("--stock", default="auto", metavar="X0,Y0,Z0:X1,Y1,Z1|auto",
                   help="stock box in mm (default auto: the moves' or design's extent + R)")
    p.add_argument("--resolution", type=float, metavar="MM",
                   help="node spacing in mm (default: about 10^7 nodes)")
    p.add_argument("--out", default="out/simulate", metavar="DIR", help="output folder")
    p.add_argument("--tcp", choices=("tip", "center"), default="tip",
                   help="programmed point: tool tip (default) or ball/corner centre")
    p.add_argument("--arch", choices=("auto", "cpu", "cuda", "vulkan"), default="cpu",
                   help="Taichi backend (GPU archs fall back to the CPU when absent)")
    p.add_argument("--chord-tol", type=float, default=1e-3, metavar="MM",
                   help="chord tolerance for linearising arcs (default 0.001 mm)")
    p.add_argument("--margin", type=float, default=0.0, metavar="MM",
                   help="with --design: boundary margin excluded from the scallop analysis")


def run_pipeline(args, quiet: bool = False) -> dict:
    """Run the whole job for parsed ``args``; returns the report dict."""
    from cam.errors import InputError
    from sim import pipeline

    if args.tool is None and args.tools is None:
        raise InputError("give --tool SPEC or --tools TABLE")
    if args.resolution is not None and not args.resolution > 0:
        raise InputError(f"--resolution must be positive, got {args.resolution:g}")
    if not args.chord_tol > 0:
        raise InputError("--chord-tol must be positive")
    return pipeline.run(args.program, design=args.design, tool=args.tool, tools=args.tools,
                        stock=args.stock, out_dir=args.out, resolution=args.resolution,
                        tcp=args.tcp, arch=args.arch, margin=args.margin,
                        chord_tol=args.chord_tol, progress=not quiet)


def run(args) -> int:
    rep = run_pipeline(args)
    g = rep["grid"]
    t = rep.get("timing_s", {})
    print(f"simulated {rep['moves']['total']} moves on {g['nx']} x {g['ny']} nodes "
          f"(dx {g['dx']:g} mm) in {t.get('sweep', 0):.2f} s; results in {args.out}")
    for w in rep.get("warnings", []):
        print(f"warning: {w}")
    return 0
