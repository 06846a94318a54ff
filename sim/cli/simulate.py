"""``dexelmill simulate``: sweep the tool through stock along a G-code program.

Writes ``heightmap.npz`` (z, x0, y0, dx, move) and ``report.json`` (grid, moves, path lengths,
machining time, timings) to ``--out``; with ``--design`` also the deviation / normal deviation /
scallop / gouge analysis, ``deviation.png``, ``scallop.png``, ``machined.ply`` (deviation
colours) and a 3-D view ``render.png``.  (First version by the issue-4 work; design analysis,
--initial, images and progress added with issue 5.)
"""
from __future__ import annotations


def add_arguments(p) -> None:
    p.add_argument("program", metavar="PROGRAM", help="G-code file")
    p.add_argument("--design", metavar="D", help="design to compare against (optional): .json, "
                   ".step/.stp, .iges/.igs (the cad extra), .stl/.obj/.ply or .dxf")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--tool", metavar="SPEC", help="tool spec, e.g. ball:d=5, flat:d=6, bull:d=10,r=1")
    g.add_argument("--tools", metavar="TABLE", help="tool table (JSON or LinuxCNC .tbl)")
    p.add_argument("--stock", default="auto", metavar="X0,Y0,Z0:X1,Y1,Z1|auto",
                   help="stock box in mm (default auto: the design's footprint + tool radius, "
                        "top at its highest point + --clearance; without a design the feed "
                        "moves' extent + R)")
    p.add_argument("--clearance", type=float, default=1.0, metavar="MM",
                   help="auto stock: material above the highest design point (default 1 mm)")
    p.add_argument("--initial", metavar="HEIGHTMAP",
                   help="continue from an earlier run's heightmap.npz or heightmap.zarr (e.g. "
                        "roughing, then finishing); its grid replaces --stock/--resolution")
    p.add_argument("--resolution", type=float, metavar="MM",
                   help="node spacing in mm (default: about 10^7 nodes, stated in the report)")
    p.add_argument("--out", default="out/simulate", metavar="DIR", help="output folder")
    p.add_argument("--tcp", choices=("tip", "center"), default="tip",
                   help="programmed point: tool tip (default) or ball/corner centre")
    p.add_argument("--arch", choices=("auto", "cpu", "cuda", "vulkan"), default="cpu",
                   help="Taichi backend (GPU archs fall back to the CPU when absent)")
    p.add_argument("--chord-tol", type=float, default=1e-3, metavar="MM",
                   help="chord tolerance for linearising arcs (default 0.001 mm)")
    p.add_argument("--margin", type=float, default=0.0, metavar="MM",
                   help="with --design: boundary margin excluded from the scallop analysis")
    p.add_argument("--gouge-tol", type=float, default=1e-3, metavar="MM",
                   help="with --design: a node gouges when it is deeper than this (default "
                        "0.001 mm)")
    p.add_argument("--mesh", choices=("ply", "stl", "none"), default="ply",
                   help="machined surface mesh: ply with deviation colours (default), stl, none")
    p.add_argument("--no-images", action="store_true", help="skip deviation.png / scallop.png")
    p.add_argument("--no-render", action="store_true", help="skip the 3-D view of the machined surface (render.png)")
    t = p.add_argument_group("tiles (out-of-core and distributed; docs/tiles.md)")
    t.add_argument("--tile", metavar="N|NYxNX|auto",
                   help="sweep in tiles of N x N nodes into heightmap.zarr (auto: only when "
                        "the untiled job would exceed --memory)")
    t.add_argument("--memory", type=float, metavar="GB",
                   help="memory budget for --tile auto (default half the RAM)")
    t.add_argument("--workers", type=int, metavar="K",
                   help="run the tiles on a Dask LocalCluster of K processes")
    t.add_argument("--scheduler", metavar="tcp://HOST:PORT",
                   help="run the tiles on a running Dask cluster (workers need dexelmill and "
                        "the --out path, local or an fsspec URL)")
    t.add_argument("--resume", action="store_true",
                   help="continue a killed tiled run from the tiles already in heightmap.zarr")
    p.add_argument("--subroutines", action="append", default=[], metavar="DIR",
                   help="directory searched for NAME.ngc subroutine files (repeatable; "
                        "LinuxCNC's SUBROUTINE_PATH)")
    p.add_argument("--max-blocks", type=int, default=10 ** 8, metavar="N",
                   help="stop with an error after N executed blocks (default 100000000)")


def check_arguments(args) -> None:
    """Reject bad option values with one clear line (exit 2)."""
    from cam.errors import InputError

    if args.tool is None and args.tools is None:
        raise InputError("give --tool SPEC or --tools TABLE")
    if args.resolution is not None and not args.resolution > 0:
        raise InputError(f"--resolution must be positive, got {args.resolution:g}")
    if not args.chord_tol > 0:
        raise InputError("--chord-tol must be positive")
    if getattr(args, "workers", None) is not None and args.workers < 1:
        raise InputError(f"--workers must be at least 1, got {args.workers}")
    if getattr(args, "workers", None) and getattr(args, "scheduler", None):
        raise InputError("give either --workers or --scheduler, not both")
    if getattr(args, "memory", None) is not None and not args.memory > 0:
        raise InputError(f"--memory must be positive, got {args.memory:g}")
    for name in ("margin", "gouge_tol", "clearance"):
        if getattr(args, name, 0.0) < 0:
            raise InputError(f"--{name.replace('_', '-')} must be >= 0")


def simulate_options(args, quiet: bool = False) -> dict:
    """The keyword arguments of :func:`sim.simulate` / :func:`sim.check` for parsed ``args``."""
    mesh = getattr(args, "mesh", "ply")
    return dict(design=args.design, tools=args.tools, stock=args.stock, out_dir=args.out,
                resolution=args.resolution, tcp=args.tcp, arch=args.arch, margin=args.margin,
                chord_tol=args.chord_tol, progress=not quiet,
                initial=getattr(args, "initial", None),
                clearance=getattr(args, "clearance", 1.0),
                gouge_tolerance=getattr(args, "gouge_tol", 1e-3),
                mesh=None if mesh == "none" else mesh,
                images=not getattr(args, "no_images", False),
                tile=getattr(args, "tile", None), memory=getattr(args, "memory", None),
                workers=getattr(args, "workers", None),
                scheduler=getattr(args, "scheduler", None),
                resume=getattr(args, "resume", False),
                render=not getattr(args, "no_render", False),
                parse_opts=dict(subroutines=getattr(args, "subroutines", []),
                                max_blocks=getattr(args, "max_blocks", 10 ** 8)))


def run_pipeline(args, quiet: bool = False) -> dict:
    """Run the whole job for parsed ``args``; returns the report dict."""
    from sim.api import simulate

    check_arguments(args)
    return simulate(args.program, args.tool, **simulate_options(args, quiet)).report


def run(args) -> int:
    rep = run_pipeline(args)
    g = rep["grid"]
    t = rep.get("timing_s", {})
    print(f"simulated {rep['moves']['total']} moves on {g['nx']} x {g['ny']} nodes "
          f"(dx {g['dx']:g} mm) in {t.get('total', 0):.2f} s (sweep {t.get('sweep', 0):.2f} s); "
          f"results in {args.out}")
    if "scallop_mm" in rep:
        sc, gg, dv = rep["scallop_mm"], rep["gouge"], rep["normal_deviation_mm"]
        w = gg.get("worst")
        print(f"along the design normal: scallop max {_um(sc.get('max'))}, p99 "
              f"{_um(sc.get('p99'))}; excess max {_um(dv.get('max_excess'))}; gouge "
              + (f"max {_um(w['depth_mm'])} at x={w['x']:.3f} y={w['y']:.3f} (line {w['line']}), "
                 f"{gg['cells']} cells" if w else "none"))
    for c in rep.get("rapid_collisions", [])[:10]:
        print(f"collision: rapid at line {c.get('line')} cuts {c.get('depth_mm', 0):.3f} mm")
    for w in rep.get("warnings", []):
        print(f"warning: {w}")
    return 0


def _um(v):
    return "n/a" if v is None else f"{v * 1000:.1f} µm"
