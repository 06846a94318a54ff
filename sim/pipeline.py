"""The whole job: parse, simulate, analyse against the design, write the outputs.

``run(program, design, tool, stock, out_dir, **options) -> dict`` (the report) is what
``dexelmill simulate`` / ``check`` / ``demo`` and :mod:`sim.testing` call;
``run_full`` returns a :class:`PipelineResult` with the maps as well.
"""
from __future__ import annotations

import math
import os
import threading
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cam.errors import InputError

DEFAULT_NODES = 1.0e7
# Exact per-node analysis (Newton on the patches, NumPy) costs a few µs per node; grids larger
# than this are analysed on every k-th node (k = ceil(sqrt(nodes / ANALYSIS_NODES))), with the
# crests still reconstructed exactly and the worst gouge / largest excess refined on the full
# grid around the sampled extreme.
ANALYSIS_NODES = 600_000
# Fine grids (dx <= FAST_COARSE_MM / 3) use sim.analysis.deviation.deviation_maps_fast: exact heights on
# a coarse lattice, cubic interpolation with an a-priori error indicator and an a-posteriori
# check, exact Newton where the indicator or the check says so (seams, steep walls, edges).
FAST_COARSE_MM = 0.06
FAST_MAX_NODES = 60_000_000


_ANALYSIS_COMPILE_SEEN = [0.0]


@dataclass
class PipelineResult:
    report: dict
    stock: object = None
    moves: np.ndarray = None
    program: object = None
    dev: object = None
    scallop: object = None
    gouges: object = None
    sim: object = None
    files: dict = field(default_factory=dict)


# ---------------------------------------------------------------- inputs

def load_program(program, **parse_opts):
    from sim import gcode
    if hasattr(program, "moves"):
        return program
    if isinstance(program, np.ndarray):
        return gcode.Program(moves=program, warnings=[], source="<moves>", tools_used=[]) \
            if hasattr(gcode, "Program") else program
    p = Path(program)
    if not p.exists():
        raise InputError("no such G-code file", file=str(p))
    return gcode.parse_file(str(p), **parse_opts)


def load_design(design):
    if design is None:
        return None
    if hasattr(design, "patches"):
        return design
    from cam.design.design_io import load_design as _ld
    p = Path(design)
    if not p.exists():
        raise InputError("no such design file", file=str(p))
    return _ld(str(p))


def load_tools(tool=None, tools=None):
    """A Cutter, a tool spec string, a dict {T: Cutter|spec}, or a tool-table path."""
    from cam import tools as T
    if tool is not None and tools is not None:
        raise InputError("give either a tool spec or a tool table, not both")
    t = tool if tool is not None else tools
    if t is None:
        raise InputError("no tool given (use --tool SPEC or --tools TABLE)")
    if isinstance(t, dict):
        return {int(k): (T.parse_tool_spec(v) if isinstance(v, str) else v) for k, v in t.items()}
    if isinstance(t, (str, os.PathLike)):
        s = str(t)
        if tools is not None or (os.path.exists(s) and ":" not in Path(s).name):
            return T.load_tool_table(s)
        return T.parse_tool_spec(s)
    return t


def tool_of_moves(moves, tools):
    """(radius, corner) arrays per move; NaN for moves with no tool defined."""
    n = len(moves)
    if isinstance(tools, dict):
        R = np.full(n, np.nan)
        r = np.full(n, np.nan)
        tn = moves["tool"]
        for k, c in tools.items():
            sel = tn == k
            R[sel] = c.radius
            r[sel] = c.corner
        if len(tools) == 1:  # a one-tool table also covers moves before any T word
            c = next(iter(tools.values()))
            none = tn < 0
            R[none] = c.radius
            r[none] = c.corner
        return R, r
    return np.full(n, float(tools.radius)), np.full(n, float(tools.corner))


def parse_box(text: str):
    try:
        a, b = text.split(":")
        p0 = [float(v) for v in a.split(",")]
        p1 = [float(v) for v in b.split(",")]
        assert len(p0) == 3 and len(p1) == 3
    except Exception:
        raise InputError(f"bad stock box {text!r}: expected X0,Y0,Z0:X1,Y1,Z1 in mm")
    lo = np.minimum(p0, p1)
    hi = np.maximum(p0, p1)
    if np.any(hi[:2] - lo[:2] <= 0):
        raise InputError(f"stock box {text!r} is empty")
    return lo, hi


def auto_box(moves, design, radius: float, clearance: float = 1.0):
    """Design footprint + tool radius, top at the highest design point + clearance;
    without a design, the feed moves' xy extent + radius, top at their highest z."""
    if design is not None:
        b = np.asarray(design.bounds, float)
        lo = np.array([b[0, 0] - radius, b[0, 1] - radius, b[0, 2] - 1.0])
        hi = np.array([b[1, 0] + radius, b[1, 1] + radius, b[1, 2] + clearance])
        return lo, hi
    feed = moves[moves["kind"] != 0]
    if len(feed) == 0:
        raise InputError("stock auto: the program has no feed moves and no design is given")
    pts = np.concatenate([feed["start"], feed["end"]])
    lo = pts.min(0) - np.array([radius, radius, 1.0])
    hi = pts.max(0) + np.array([radius, radius, 0.0])
    return lo, hi


def default_resolution(lo, hi, nodes: float = DEFAULT_NODES) -> float:
    area = float((hi[0] - lo[0]) * (hi[1] - lo[1]))
    dx = math.sqrt(area / nodes)
    e = math.floor(math.log10(dx))
    return round(dx / 10 ** e, 1) * 10 ** e  # two significant digits


def stock_box(stock, moves, design, radius, resolution, clearance=1.0):
    """The stock's box and grid step: ``(lo, hi, dx, how)``, lo/hi (3,) mm, dx mm, how "auto"
    (from the moves and the design, :func:`auto_box`) or "box" (``stock`` as text
    ``X0,Y0,Z0:X1,Y1,Z1`` or a pair of points)."""
    if stock is None or stock == "auto":
        lo, hi = auto_box(moves, design, radius, clearance)
        how = "auto"
    elif isinstance(stock, str):
        lo, hi = parse_box(stock)
        how = "box"
    else:
        lo, hi = np.asarray(stock[0], float), np.asarray(stock[1], float)
        how = "box"
    dx = float(resolution) if resolution else default_resolution(lo, hi)
    if not dx > 0:
        raise InputError(f"resolution must be positive, got {resolution}")
    return lo, hi, dx, how


def make_stock(stock, moves, design, radius, resolution, initial, clearance=1.0):
    from sim.stock import Stock
    if initial is not None:
        st = Stock.load(str(initial)) if hasattr(Stock, "load") else None
        if st is None:
            d = np.load(str(initial))
            st = Stock(x0=float(d["x0"]), y0=float(d["y0"]), dx=float(d["dx"]),
                       z=np.array(d["z"], float), move=np.full(d["z"].shape, -1, np.int32))
        # provenance refers to the earlier program: this run starts unattributed
        st.move = np.full(np.asarray(st.z).shape, -1, np.int32)
        return st, "initial"
    lo, hi, dx, how = stock_box(stock, moves, design, radius, resolution, clearance)
    nodes = (int((hi[0] - lo[0]) / dx) + 1) * (int((hi[1] - lo[1]) / dx) + 1)
    if nodes > 2.0e9:
        raise InputError(f"resolution {dx} mm gives {nodes:.3g} nodes; use a coarser grid")
    return Stock.box(lo[0], lo[1], lo[2], hi[0], hi[1], hi[2], dx), how


def tcp_to_tip(moves, R_corner):
    """--tcp center: programmed points are the corner/ball centre; shift them down to the tip."""
    m = moves.copy()
    dz = np.nan_to_num(R_corner)
    for f in ("start", "end", "center"):
        m[f][:, 2] -= dz
    return m


# ---------------------------------------------------------------- main entry

def run(program, design=None, tool=None, stock="auto", out_dir=None, **opts) -> dict:
    """Simulate ``program`` and (with a design) analyse it; write outputs to ``out_dir``.

    Returns the report dict (the content of report.json).  See :func:`run_full` for options.
    """
    return run_full(program, design, tool, stock, out_dir, **opts).report


def run_full(program, design=None, tool=None, stock="auto", out_dir=None, *, tools=None,
             resolution=None, tcp="tip", arch="cpu", initial=None, margin=0.0,
             gouge_tolerance=1e-3, chord_tol=1e-3, clearance=1.0, images=True, mesh="ply",
             render=True, progress=False, crests=True, parse_opts=None,
             max_mesh_vertices=500_000, analysis_nodes=ANALYSIS_NODES,
             exact=True, limits=None, html=True, tile=None, memory=None, workers=None,
             scheduler=None, resume=False) -> PipelineResult:
    """Options: ``tools`` (table path/dict, instead of ``tool``), ``resolution`` (mm; default
    about 10^7 nodes), ``tcp`` ('tip'|'center'), ``arch``, ``initial`` (heightmap.npz to
    continue from), ``margin`` (mm, scallop boundary margin), ``gouge_tolerance`` (mm),
    ``images``/``render`` (bool), ``mesh`` ('ply'|'stl'|None), ``progress`` (bool),
    ``analysis_nodes`` (largest grid analysed node by node; see :func:`_analyse`), ``exact``
    (settle the maxima on the exact machined surface, :mod:`sim.analysis.extremes`; False keeps the
    node and crest samples only, for benchmarks), ``limits`` (``{max_scallop, max_gouge,
    max_excess}`` in mm, from ``check``: drawn in the images and judged in report.html),
    ``html`` (write report.html).  Tiles (:mod:`sim.tiled`): ``tile`` (N, (ty, tx) or 'auto'),
    ``memory`` (GB; default half the RAM), ``workers`` (a Dask LocalCluster of K processes),
    ``scheduler`` (tcp://HOST:PORT of a running Dask cluster), ``resume``."""
    out_url = None
    if out_dir is not None and "://" in str(out_dir):
        # an fsspec URL: heightmap.zarr goes there directly (tiles write their own chunks);
        # the other outputs are written locally (file://: its own folder) and uploaded
        out_url, out_dir = _url_outputs(str(out_dir))
    from sim.heap import job_heap
    try:
        with job_heap():
            res = _run_full(program, design, tool, stock, out_dir, tools=tools,
                            resolution=resolution, tcp=tcp, arch=arch, initial=initial,
                            margin=margin, gouge_tolerance=gouge_tolerance, chord_tol=chord_tol,
                            clearance=clearance, images=images, mesh=mesh, render=render,
                            progress=progress, crests=crests, parse_opts=parse_opts,
                            max_mesh_vertices=max_mesh_vertices, analysis_nodes=analysis_nodes,
                            exact=exact, limits=limits, html=html, tile=tile, memory=memory,
                            workers=workers, scheduler=scheduler, resume=resume,
                            zarr_out=out_url)
        if out_url is not None:
            _upload(res, out_url, out_dir)
    finally:
        if out_url is not None and not out_url.startswith("file://"):
            import shutil
            shutil.rmtree(out_dir, ignore_errors=True)
    return res


def _url_outputs(url):
    """(url, local folder) for an ``--out`` URL: a file:// URL's own path, else a temporary
    folder whose files :func:`_upload` copies to the URL."""
    if url.startswith("file://"):
        import fsspec
        return url.rstrip("/"), fsspec.core.url_to_fs(url)[1]
    import tempfile
    return url.rstrip("/"), tempfile.mkdtemp(prefix="dexelmill-out-")


def _upload(res, url, local):
    """The outputs written in ``local`` copied to ``url`` (not for file://: the same folder);
    ``res.files`` then name the URL's files."""
    if url.startswith("file://"):
        return
    import fsspec
    fs, path = fsspec.core.url_to_fs(url)
    fs.makedirs(path, exist_ok=True)
    for f in sorted(Path(local).iterdir()):
        if f.is_file():
            fs.put_file(str(f), f"{path}/{f.name}")
    res.files = {k: (url + "/" + os.path.basename(v)) for k, v in res.files.items()}


def _run_full(program, design, tool, stock, out_dir, *, tools, resolution, tcp, arch, initial,
              margin, gouge_tolerance, chord_tol, clearance, images, mesh, render, progress,
              crests, parse_opts, max_mesh_vertices, analysis_nodes, exact, limits, html, tile,
              memory, workers, scheduler, resume, zarr_out=None) -> PipelineResult:
    from sim import gcode
    from sim.simulation import simulate

    t_start = time.perf_counter()
    c_start = time.process_time()
    c_children = _children_cpu()
    timing = {}
    cpu = {}
    t0, c0 = time.perf_counter(), time.process_time()
    from sim.progress import Progress
    cutters = load_tools(tool, tools)
    parse_opts = dict(parse_opts or {})
    if isinstance(cutters, dict):              # a tool table: G41/G42 diameters
        parse_opts.setdefault("tools", cutters)
    with Progress("parse", 1, enabled=None if progress else False) as bar:
        prog = load_program(program, **parse_opts)
        bar.update(1)
    moves = prog.moves
    timing["parse"] = time.perf_counter() - t0
    cpu["parse"] = time.process_time() - c0
    dsg = load_design(design)
    # the images (and the render, sent after them) are drawn by a child process: started now,
    # it imports matplotlib on the other core while the stock is sized and swept, and draws
    # each image as soon as its maps are final
    worker = None
    if out_dir is not None and images and dsg is not None:
        from sim.output.report import ImageWorker
        worker = ImageWorker()
    R_m, r_m = tool_of_moves(moves, cutters)
    cutting = moves["kind"] != 0
    bad = cutting & ~np.isfinite(R_m)
    if bad.any():
        k = int(np.nonzero(bad)[0][0])
        raise InputError(f"cutting move with no tool defined (T{int(moves['tool'][k])})",
                         file=getattr(prog, "source", None), line=int(moves["line"][k]))
    if tcp not in ("tip", "center"):
        raise InputError(f"--tcp must be tip or center, got {tcp!r}")
    if tcp == "center":
        moves = tcp_to_tip(moves, r_m)
    radius = float(np.nanmax(R_m)) if np.isfinite(R_m).any() else 0.0
    from sim import tiling as TL
    spec = TL.stock_spec(stock, moves, dsg, radius, resolution, initial, clearance)
    tiles = TL.choose_tiles(tile, memory, spec, dsg is not None, workers, scheduler,
                            analysis_nodes)
    trun = None
    engine = None
    t0, c0 = time.perf_counter(), time.process_time()
    if tiles is None:
        st, stock_how = make_stock(stock, moves, dsg, radius, resolution, initial, clearance)
        top = _stock_top(st, stock_how) if dsg is not None else None
        t0, c0 = time.perf_counter(), time.process_time()
        simres = simulate(moves, cutters, st, arch=arch, chord_tol=chord_tol, progress=progress)
    else:
        stock_how = spec.how
        from sim.engine import make_engine
        engine = make_engine(workers, scheduler)   # the sweep's, and the analysis' tiles
        try:
            trun = TL.run_tiled(moves, cutters, spec, tiles, zarr_out or out_dir,
                                workers=workers,
                                scheduler=scheduler, resume=resume, arch=arch,
                                chord_tol=chord_tol, progress=progress, engine=engine)
        except BaseException:
            engine.close()
            raise
        simres = trun.sim
        st = simres.stock if simres.stock is not None else TL.assemble(trun, spec, dsg,
                                                                          analysis_nodes)
        top = None
        if dsg is not None:
            top = _stock_top(TL.initial_stock(spec), stock_how) if stock_how == "initial" \
                else spec.top
    if st is not None:      # the untiled grid (or the tiled one read back) as swept
        spec.x0, spec.y0, spec.dx = float(st.x0), float(st.y0), float(st.dx)
        spec.ny, spec.nx = st.z.shape
    ny, nx = spec.ny, spec.nx
    timing["sweep"] = time.perf_counter() - t0
    cpu["sweep"] = time.process_time() - c0

    grid = {"x0": float(spec.x0), "y0": float(spec.y0), "dx": float(spec.dx), "nx": int(nx),
            "ny": int(ny)}
    report = {
        "program": str(getattr(prog, "source", "")),
        "design": None if dsg is None else (getattr(dsg, "source", None) or dsg.name),
        "tool": _tool_json(cutters),
        "tcp": tcp,
        "stock": {"how": stock_how, "resolution_mm": float(spec.dx),
                  "resolution_default": resolution is None and initial is None,
                  "nodes": int(nx * ny)},
        "grid": grid,
        "moves": {k: int(v) for k, v in gcode.move_counts(moves).items()},
        "path_length_mm": {k: float(v) for k, v in gcode.path_lengths(moves).items()},
        "machining_time_s": float(gcode.machining_time(moves)),
        "warnings": list(getattr(prog, "warnings", []) or []),
    }
    report["rapid_collisions"] = _collisions(simres, moves)
    if hasattr(simres, "to_json"):
        sj = simres.to_json()
        sj.pop("collisions", None)
        report["simulation"] = sj
    if trun is not None:
        report["tiles"] = trun.info
    for w in _sim_warnings(simres):
        report["warnings"].append(w)

    res = PipelineResult(report, st, moves, prog, sim=simres)
    res.top = top
    # the height map (and an STL, which has no colours) depend on the sweep only: written by a
    # background thread while the analysis runs (file I/O and NumPy release the GIL)
    early = None
    if trun is not None:
        res.tiled = trun
    st_t = dict(getattr(simres, "timing_s", {}) or {})     # the simulation's own timings
    if out_dir is not None and dsg is not None and trun is None and \
            _overlap_ok(cpu["sweep"], timing["sweep"], st_t.get("kernel_cpu"),
                        st_t.get("kernel")):
        early = _EarlyWriter(res, Path(out_dir), mesh if mesh == "stl" else None,
                             max_mesh_vertices)
        early.start()
    t0, c0 = time.perf_counter(), time.process_time()
    html_done = []    # report.html, when written during the output phase: its info
    imgs = _Images(Path(out_dir), res, worker) if worker is not None else None
    if imgs is not None:
        imgs.limits = dict(limits or {})
    try:
        if dsg is not None:
            with Progress("analysis", 1, enabled=None if progress else False) as bar:
                done = False
                if trun is not None and trun.out is not None and exact and \
                        TL.analysis_reads_whole(spec, analysis_nodes):
                    # tile by tile with halos, on the sweep's engine (sim.tiled_analysis)
                    from sim import tiled_analysis as TA
                    fast = spec.dx * 3 <= FAST_COARSE_MM and nx * ny <= FAST_MAX_NODES
                    done = TA.analyse(res, dsg, moves, R_m, r_m, chord_tol, margin,
                                      gouge_tolerance, crests, trun, engine, analysis_nodes,
                                      FAST_COARSE_MM, fast, memory=memory,
                                      workers=workers)
                    if not done:
                        res.report["warnings"].append(
                            "tiled analysis: the fast deviation path failed its check in a "
                            "tile; the untiled analysis ran on the map read from the store")
                if not done:
                    _analyse(res, dsg, moves, R_m, r_m, chord_tol, margin, gouge_tolerance,
                             crests, analysis_nodes, images=imgs, exact=exact)
                bar.update(1)
        timing["analysis"] = time.perf_counter() - t0
        cpu["analysis"] = time.process_time() - c0
        if early is not None:   # the writer's CPU so far: in "analysis", not the analysis'
            wc = early.cpu_so_far()
            if wc is not None:
                cpu["analysis_writer"] = wc

        t0, c0 = time.perf_counter(), time.process_time()
        if out_dir is not None:
            with Progress("output", 1, enabled=None if progress else False) as bar:
                if early is not None:
                    early.finish()
                _write_outputs(res, Path(out_dir), images, mesh, render, max_mesh_vertices,
                               early=early, imgs=imgs, worker=worker,
                               before_wait=(lambda: html_done.append(
                                   _write_html(res, Path(out_dir), limits, register=False)))
                               if html else None)
                bar.update(1)
    finally:
        if worker is not None:
            worker.kill()
        if engine is not None:
            engine.close()
    timing["output"] = time.perf_counter() - t0
    cpu["output"] = time.process_time() - c0
    timing["total"] = time.perf_counter() - t_start
    cpu["total"] = time.process_time() - c_start
    # the image and render child processes (their CPU is not in this process's figures)
    cpu["children"] = _children_cpu() - c_children
    if early is not None:   # height map / STL writing, overlapped with the analysis
        timing["output_early"] = early.wall
        cpu["output_early"] = early.cpu
    # parts of "sweep": Taichi's start-up and kernel compilation (or offline-cache load),
    # once per process (0 when an earlier run in this process paid them); and of "analysis":
    # the first call of the analysis kernels (st_t: the simulation's own timings, above)
    timing["taichi_init"] = float(st_t.get("taichi_init", 0.0))
    timing["compile"] = float(st_t.get("compile", 0.0))
    timing["sweep_kernels"] = float(st_t.get("sweep", timing["sweep"]))
    try:
        from kernels import analysis as _KA
        ka = _KA.timings()["compile_s"]
        timing["analysis_compile"] = ka - _ANALYSIS_COMPILE_SEEN[0]
        _ANALYSIS_COMPILE_SEEN[0] = ka
    except Exception:  # noqa: BLE001 - timing detail only
        pass
    report["timing_s"] = {k: round(float(v), 4) for k, v in timing.items()}
    # CPU seconds of this process, all threads (the wall times above include waiting on a
    # shared machine); the image and render child processes are counted under "children"
    report["cpu_s"] = {k: round(float(v), 4) for k, v in cpu.items()}
    if out_dir is not None:
        from sim.output.report import write_report
        if html:   # with a design or without (the height map)
            if html_done:    # written while the image process drew (its time overlapped)
                _register_html(res, Path(out_dir), *html_done[0])
            else:
                _write_html(res, Path(out_dir), limits)
        write_report(Path(out_dir) / "report.json", report)
        res.files["report"] = str(Path(out_dir) / "report.json")
        _publish([res.files["report"]])
    from sim.output.report import to_json
    res.report = to_json(report)
    return res


def _stock_top(st, how):
    """The stock's top before the program, for the exact machined surface: a box's top face,
    or an initial height map (bilinear between its nodes)."""
    z = np.asarray(st.z)
    if how != "initial":
        return float(z.flat[0])
    z0 = np.array(z, dtype=float, copy=True)
    x0, y0, dx = st.x0, st.y0, st.dx
    ny, nx = z0.shape

    def top(x, y):
        fx = np.clip((np.asarray(x) - x0) / dx, 0, nx - 1)
        fy = np.clip((np.asarray(y) - y0) / dx, 0, ny - 1)
        i = np.minimum(fx.astype(np.int64), nx - 2) if nx > 1 else np.zeros_like(fx, np.int64)
        j = np.minimum(fy.astype(np.int64), ny - 2) if ny > 1 else np.zeros_like(fy, np.int64)
        a, b = fx - i, fy - j
        i1, j1 = np.minimum(i + 1, nx - 1), np.minimum(j + 1, ny - 1)
        return ((1 - a) * (1 - b) * z0[j, i] + a * (1 - b) * z0[j, i1]
                + (1 - a) * b * z0[j1, i] + a * b * z0[j1, i1])
    return top


def _children_cpu() -> float:
    """CPU seconds of the child processes waited for so far (user + system)."""
    try:
        import resource
        r = resource.getrusage(resource.RUSAGE_CHILDREN)
        return r.ru_utime + r.ru_stime
    except (ImportError, OSError):  # pragma: no cover - not POSIX
        return 0.0


def _tool_json(cutters):
    def one(c):
        return {"type": type(c).__name__, "diameter": float(c.diameter),
                "corner": float(c.corner)}
    if isinstance(cutters, dict):
        return {str(k): one(c) for k, c in cutters.items()}
    return one(cutters)


def _collisions(simres, moves):
    col = getattr(simres, "collisions", None)
    if col is None:
        col = getattr(simres, "rapid_collisions", None)
    out = []
    for c in (col or []):
        if isinstance(c, dict):
            out.append(c)
        elif isinstance(c, (int, np.integer)):
            out.append({"move": int(c), "line": int(moves["line"][int(c)])})
        else:
            d = getattr(c, "__dict__", None) or (c._asdict() if hasattr(c, "_asdict") else
                                                {"value": str(c)})
            out.append(dict(d))
    return out


def _sim_warnings(simres):
    return list(getattr(simres, "warnings", []) or [])


def _refine(z, mv, x0, y0, dx, dsg, hf, j, i, k, which):
    """Exact deviation on the full grid in a (2k+1)^2 window around node (j, i) (full-grid
    indices); returns (value, j, i) of the most negative normal deviation (which='gouge') or the
    largest vertical deviation (which='excess')."""
    from sim.analysis.deviation import deviation_maps
    ny, nx = z.shape
    j0, j1 = max(0, j - k), min(ny, j + k + 1)
    i0, i1 = max(0, i - k), min(nx, i + k + 1)
    m = deviation_maps(z[j0:j1, i0:i1], x0 + i0 * dx, y0 + j0 * dx, dx, dsg, hf,
                       normal=(which == "gouge"))
    a = m.normal if which == "gouge" else m.vertical
    if not np.isfinite(a).any():
        return None
    if which == "gouge":
        jj, ii = np.unravel_index(int(np.nanargmin(a)), a.shape)
    else:
        jj, ii = np.unravel_index(int(np.nanargmax(a)), a.shape)
    return float(a[jj, ii]), float(m.vertical[jj, ii]), j0 + jj, i0 + ii


def settle_worst_gouge(gx, surface, line_of, gouges, nstats, gouge_tol) -> None:
    """Record the exact deepest gouge ``gx`` (an extremes result with value > 0) as
    ``gouges.worst``, its line first in ``gouges.lines``, and ``nstats["max_gouge"]``
    (``line_of``: G-code line of each move; ``surface``: the job's exact machined surface)."""
    m = gx.moves[0] if gx.moves else -1
    zm_p, _ = surface.height(np.array([gx.point[0]]), np.array([gx.point[1]]))
    worst = {"x": gx.point[0], "y": gx.point[1], "z": gx.point[2],
             "normal": list(gx.normal), "depth_mm": gx.value,
             "surface_point": list(gx.hit), "move": int(m),
             "line": int(line_of[m]) if m >= 0 else None,
             "lines": sorted({int(line_of[q]) for q in gx.moves if q >= 0}),
             "vertical_depth_mm": float(gx.point[2] - zm_p[0])}
    if gx.value > gouge_tol or gouges.worst is not None:
        if gouges.cells == 0:
            gouges.cells = 1
        if not gouges.lines and worst["line"] is not None:
            gouges.lines = [worst["line"]]
        elif worst["line"] is not None and worst["line"] in gouges.lines:
            gouges.lines.remove(worst["line"])
            gouges.lines.insert(0, worst["line"])
        gouges.worst = worst
    nstats["max_gouge"] = max(nstats["max_gouge"] or 0.0, gx.value)


def _analyse(res, dsg, moves, R_m, r_m, chord_tol, margin, gouge_tol, crests,
             analysis_nodes=ANALYSIS_NODES, images=None, exact=True):
    from cam.design.heightfield import make_height_field
    from sim import gcode
    from sim.analysis.deviation import deviation_maps, deviation_stats, find_gouges
    from sim.analysis.scallop import MoveGeometry, analyse_scallop

    st = res.stock
    timing = {}
    hf = make_height_field(dsg)
    for w in getattr(dsg, "info", {}).get("warnings", []):
        res.report["warnings"].append(f"design: {w}")
    if not getattr(hf, "is_height_field", True):
        res.report["warnings"].append("design is not a height field everywhere over its "
                                      "footprint; deviation uses the top sheet")
    # a tiled job's map (sim.tiling.LazyMap) stays on disk: read strided and in windows
    zf = st.z if hasattr(st.z, "lazy") else np.asarray(st.z)
    mvf = st.move if hasattr(st.move, "lazy") else np.asarray(st.move)
    ny, nx = zf.shape
    k = 1
    if analysis_nodes and ny * nx > analysis_nodes:
        k = int(math.ceil(math.sqrt(ny * nx / analysis_nodes)))
    dev = None
    method = {"method": "exact"}
    if st.dx * 3 <= FAST_COARSE_MM and ny * nx <= FAST_MAX_NODES:
        from sim.analysis.deviation import deviation_maps_fast
        dev, method = deviation_maps_fast(zf, st.x0, st.y0, st.dx, dsg, hf,
                                          coarse_mm=FAST_COARSE_MM, max_exact=analysis_nodes)
        if dev is not None:
            k = 1
        else:
            res.report["warnings"].append(f"fast deviation path not used ({method['method']}); "
                                          "exact analysis on a strided grid")
    z, mv, dxa = zf[::k, ::k], mvf[::k, ::k], st.dx * k
    if dev is None:
        dev = deviation_maps(z, st.x0, st.y0, dxa, dsg, hf)
        method = {"method": "exact", **({"fast_path": method} if "exact_nodes" in method
                                        else {})}
    timing.update({f"deviation_{key}": v for key, v in dev.timing_s.items()})
    # the exact machined surface (every move, at any xy) and the exact extremes on it
    t1 = time.perf_counter()
    surface = ex = None
    n_fixed = 0
    if exact:
        surface, ex, n_fixed = _exact_setup(res, dsg, moves, R_m, r_m, chord_tol, margin, dev,
                                            mv, hf, st, dxa, zf)
    timing["exact_setup"] = time.perf_counter() - t1
    ranges = {}     # the maps' finite value ranges, from the stats pass (for the images)
    vstats, nstats = deviation_stats(dev, ranges=ranges)
    res.dev_ranges = ranges
    t1 = time.perf_counter()
    gouges = find_gouges(dev, mv, moves, st.x0, st.y0, dxa, tolerance=gouge_tol)
    if k > 1 and gouges.worst is not None:
        j = int(round((gouges.worst["y"] - st.y0) / st.dx))
        i = int(round((gouges.worst["x"] - st.x0) / st.dx))
        r = _refine(zf, mvf, st.x0, st.y0, st.dx, dsg, hf, j, i, k, "gouge")
        if r is not None and -r[0] > gouges.worst["depth_mm"]:
            m = int(mvf[r[2], r[3]])
            gouges.worst.update({"x": st.x0 + r[3] * st.dx, "y": st.y0 + r[2] * st.dx,
                                 "depth_mm": -r[0], "vertical_depth_mm": -r[1], "move": m,
                                 "line": int(moves["line"][m]) if m >= 0 else None})
            nstats["max_gouge"] = max(nstats["max_gouge"] or 0.0, -r[0])
            vstats["max_gouge"] = max(vstats["max_gouge"] or 0.0, -r[1])
    # the deepest gouge along the normal, settled on the exact surface (between nodes too)
    gx = _exact_gouge(dev, st.x0, st.y0, dxa, ex) if ex else None
    if gx is not None and gx.value > 0:
        settle_worst_gouge(gx, surface, moves["line"], gouges, nstats, gouge_tol)
    timing["gouge"] = time.perf_counter() - t1
    if images is not None and k == 1:
        # final already (only strided grids refine the excess and the gouge below): the
        # deviation image is drawn while the scallop is analysed
        t1 = time.perf_counter()
        images.deviation(dev, gouges, vstats, st.dx, ranges)
        timing["deviation_image_job"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    geom = None
    if crests:
        segs, seg_move = gcode.linearize(moves, chord_tol=chord_tol)
        geom = MoveGeometry.build(len(moves), segs, seg_move, R_m, r_m)
    sc = analyse_scallop(dev, mv, moves, st.x0, st.y0, dxa, dsg, hf, geom,
                         margin_mm=margin, crests=crests, exact=ex)
    # where the largest excess along the normal is (the --max-excess limit's measure): the
    # scallop's exact maximum when it is the largest, else the node's
    if nstats["max_excess"] is not None:
        from sim.analysis.deviation import nan_argext
        if sc.max is not None and sc.max >= nstats["max_excess"]:
            nstats["max_excess"] = sc.max
            at = dict(sc.to_json()["max_at"] or {})
            at["lines"] = sorted({int(moves["line"][m]) for m in sc.max_moves if m >= 0})
            at["line"] = at["lines"][0] if at["lines"] else None
            nstats["max_excess_at"] = at
        elif (kf := nan_argext(dev.normal, largest=True)) is not None:
            j, i = np.unravel_index(kf, dev.normal.shape)
            m = int(mv[j, i])
            nstats["max_excess_at"] = {"x": float(st.x0 + i * dxa), "y": float(st.y0 + j * dxa),
                                       "line": int(moves["line"][m]) if m >= 0 else None,
                                       "where": "node (machined point; the thickness is its "
                                                "distance to the design)"}
    timing["scallop"] = time.perf_counter() - t1
    if images is not None and k == 1:   # final too: drawn while the rest is written
        t1 = time.perf_counter()
        images.scallop(dev, sc, gouges, st.dx)
        timing["scallop_image_job"] = time.perf_counter() - t1
    # where the largest excess is, for check's messages
    if vstats["max_excess"] is not None:
        from sim.analysis.deviation import nan_argext
        j, i = np.unravel_index(nan_argext(dev.vertical, largest=True), dev.vertical.shape)
        j, i = j * k, i * k
        if k > 1:
            r = _refine(zf, mvf, st.x0, st.y0, st.dx, dsg, hf, j, i, k, "excess")
            if r is not None and r[0] > vstats["max_excess"]:
                vstats["max_excess"] = r[0]
                j, i = r[2], r[3]
        m = int(mvf[j, i])
        vstats["max_excess_at"] = {"x": float(st.x0 + i * st.dx), "y": float(st.y0 + j * st.dx),
                                   "line": int(moves["line"][m]) if m >= 0 else None}
    rep = res.report
    rep["deviation_mm"] = vstats
    rep["normal_deviation_mm"] = nstats
    sj = sc.to_json()
    sj["max_lines"] = sorted({int(moves["line"][m]) for m in sc.max_moves if m >= 0})
    rep["scallop_mm"] = sj
    gj = gouges.to_json()
    if k > 1:
        gj["cells_analysed"] = gj["cells"]
        gj["cells"] = int(gj["cells"] * k * k)   # estimate on the full grid
    rep["gouge"] = gj
    rep["analysis"] = {
        "stride": k, "dx_mm": dxa, "nodes": int(z.size),
        "design_footprint_nodes": int(np.count_nonzero(dev.inside)),
        "note": ("every node analysed" + (" (exact heights on a coarse lattice, cubic "
                                          "interpolation checked against exact Newton; exact "
                                          "Newton at seams/steep/edge nodes)"
                                          if method.get("method") == "interpolated" else "")
                 if k == 1 else
                 f"deviation maps on every {k}th node (grid above {analysis_nodes} nodes); "
                 "crests exact; worst gouge and largest excess refined on the full grid; "
                 "gouge cells scaled by stride^2"),
        "design_heights": method,
        "normal_deviation": NORMAL_DEVIATION_NOTE,
        "clamped_nodes": int(n_fixed),
        "exact_evaluations": int(ex.evaluations) if ex else 0,
        "scallop_candidates": int(getattr(sc, "candidates", 0)),
        "timing_s": {key: round(float(v), 4) for key, v in timing.items()},
    }
    res.dev, res.scallop, res.gouges = dev, sc, gouges
    res.analysis_stride = k


#: the report's ``analysis.normal_deviation``: how the normal measure was computed
NORMAL_DEVIATION_NOTE = ("maps: signed distance to the design (Gauss-Newton/Newton closest "
                         "point on the patch from the vertical foot, parameter step < 1e-9); "
                         "nodes whose foot is clamped on a patch edge: thickness along the "
                         "normal at the node's design point on the exact surface; maxima: "
                         "thickness along the normal on the exact surface")


def swept_segments(moves, chord_tol, top):
    """The chords (N, 2, 3) and their moves that the simulation sweeps
    (:func:`sim.simulation.plan_segments`): the leading moves before the first Z change are
    not (the tool travels above the stock), and that first move comes down from above the
    stock (``top``, mm, or the chords' highest point) at its start xy.  The exact machined
    surface is built from these, so that it is the surface the dexel maps sampled."""
    from sim import gcode
    from sim.simulation import _first_z_change
    segs, seg_move = gcode.linearize(moves, chord_tol=chord_tol)
    seg_move = np.asarray(seg_move, np.int64)
    k = _first_z_change(np.asarray(moves)) if len(moves) else -1
    if k >= 0 and len(segs):
        keep = seg_move >= k
        segs, seg_move = np.array(segs[keep]), seg_move[keep]
        if len(segs):
            hi = max(float(top), float(np.nanmax(segs[:, :, 2])))
            segs[0, 0, 2] = max(segs[0, 0, 2], hi + 1.0)
    return segs, seg_move


def _exact_setup(res, dsg, moves, R_m, r_m, chord_tol, margin, dev, mv, hf, st, dxa, zf):
    """The exact machined surface (every move, at any xy), the clamped nodes replaced by
    their thickness along the normal, and the exact-extremes solver on it."""
    from sim.analysis.extremes import ExactExtremes, fix_clamped
    from sim.analysis.surface import MachinedSurface
    top = getattr(res, "top", None)
    top = top if top is not None else float(np.nanmax(zf))
    segs, seg_move = swept_segments(moves, chord_tol, top if not callable(top)
                                    else float(np.nanmax(zf)))
    surface = MachinedSurface(segs, seg_move, np.asarray(R_m)[seg_move],
                              np.asarray(r_m)[seg_move], top)
    n_fixed = fix_clamped(dev, surface, hf, st.x0, st.y0, dxa)
    region_ok = None
    if margin and margin > 0:
        from sim.analysis.scallop import finished_region
        reg = finished_region(dev.inside, mv, moves["kind"], margin, dxa)

        def region_ok(x, y, reg=reg):
            i = np.clip(np.rint((np.asarray(x) - st.x0) / dxa).astype(np.int64), 0,
                        reg.shape[1] - 1)
            j = np.clip(np.rint((np.asarray(y) - st.y0) / dxa).astype(np.int64), 0,
                        reg.shape[0] - 1)
            return reg[j, i]
    exact = ExactExtremes(surface, dsg, hf, moves["kind"], dxa, region_ok=region_ok)
    return surface, exact, n_fixed


GOUGE_CANDIDATES = 256   # deepest nodes handed to the exact gouge step
GOUGE_BLOCKS = 64        # and the deepest node of this many of the deepest blocks
GOUGE_BLOCK_MM = 1.0     # block size (mm)


def _exact_gouge(dev, x0, y0, dx, exact):
    """The deepest gouge along the normal on the exact surface, from the deepest nodes (their
    closest-point depths bound the depth at their feet) refined between them."""
    from sim.analysis.inpart import edge_gouge_candidates, with_edge
    nd = dev.normal
    lo = np.fmin.reduce(nd, axis=None) if nd.size else np.nan
    # the footprint's edge, between it and the first nodes: evaluated whatever the nodes say
    edge = edge_gouge_candidates(exact.feet.hf, exact.surface, x0, y0, dx)
    if not (lo < 0):
        return exact.best(*with_edge(np.zeros((0, 3)), np.zeros(0), edge), -1) \
            if len(edge) else None
    from sim.analysis.extremes import REFINE_FLOOR
    if -lo < REFINE_FLOOR:
        # nothing deeper than a tenth of a micrometre at the nodes: the deepest one, exact
        from sim.analysis.deviation import nan_argext
        kf = nan_argext(nd, largest=False)
        j, i = np.divmod(np.array([kf]), nd.shape[1])
        zm = dev.design_z[j, i] + dev.vertical[j, i]
        return exact.best(*with_edge(np.stack([x0 + i * dx, y0 + j * dx, zm], axis=1),
                                     -nd[j, i], edge), -1)
    with np.errstate(invalid="ignore"):
        cand = np.flatnonzero(nd.reshape(-1) < 0)
    if cand.size > GOUGE_CANDIDATES:
        cand = cand[np.argpartition(nd.reshape(-1)[cand], GOUGE_CANDIDATES - 1)
                    [:GOUGE_CANDIDATES]]
    # and the deepest node of each of the GOUGE_BLOCKS deepest 1 mm blocks, evaluated whatever
    # their bound: a gouge between sparse nodes (a steep wall) can be deeper than its nodes
    ny, nx = nd.shape
    b = max(1, int(round(GOUGE_BLOCK_MM / dx)))
    nbx = -(-nx // b)
    with np.errstate(invalid="ignore"):
        # along the rows first (contiguous), then over the (ny, blocks x) result
        bmin = np.fmin.reduceat(np.fmin.reduceat(nd, np.arange(0, nx, b), axis=1),
                                np.arange(0, ny, b), axis=0)       # (blocks y, blocks x)
        blocks = np.flatnonzero(bmin.reshape(-1) < 0)
    if blocks.size > GOUGE_BLOCKS:
        blocks = blocks[np.argpartition(bmin.reshape(-1)[blocks], GOUGE_BLOCKS - 1)
                        [:GOUGE_BLOCKS]]
    extra = []
    for bk in blocks:
        by, bx = divmod(int(bk), nbx)
        sub = nd[by * b:(by + 1) * b, bx * b:(bx + 1) * b]
        jj, ii = np.unravel_index(int(np.nanargmin(sub)), sub.shape)
        extra.append((by * b + jj) * nx + bx * b + ii)
    cand = np.concatenate([np.asarray(extra, np.int64), cand])
    j, i = np.divmod(cand, nx)
    zm = dev.design_z[j, i] + dev.vertical[j, i]
    P = np.stack([x0 + i * dx, y0 + j * dx, zm], axis=1)
    bound = -nd[j, i]
    bound[:len(extra)] = np.inf
    return exact.best(*with_edge(P, bound, edge), -1)


class _LazyIndex:
    """``a[np.ix_(jr, ic)]`` on a coarse map addressed with full-grid indices."""

    def __init__(self, a, jj, ii):
        self.a, self.jj, self.ii = a, jj, ii

    def __array__(self, dtype=None, copy=None):  # materialise only if really asked
        return self.a[np.ix_(self.jj, self.ii)]

    def __getitem__(self, key):
        jr, ic = key
        return self.a[np.ix_(self.jj[jr.ravel()], self.ii[ic.ravel()])]


def _overlap_ok(cpu_s: float, wall_s: float, kernel_cpu_s=None, kernel_s=None) -> bool:
    """Overlap output writing with the analysis only when a second core is really free: the
    sweep kernels' threads got more than 1.3 cores (``kernel_cpu_s`` against ``kernel_s``,
    the launches alone: Taichi's single-threaded start and kernel loads left out; on the
    thesis-scale job two threads get 1.8-1.9 on 2 cores beside this job's own image process,
    which imports matplotlib meanwhile, 1.36 beside one busy process, 0.96 beside two), else
    the sweep phase's own figures (``cpu_s``, ``wall_s``), else when the machine's 1-minute
    load average leaves a core idle; on a machine loaded by other processes a writer thread
    only adds GIL contention.  ``DEXELMILL_OVERLAP=0|1`` forces."""
    env = os.environ.get("DEXELMILL_OVERLAP", "")
    if env in ("0", "1"):
        return env == "1"
    ncpu = os.cpu_count() or 1
    if ncpu < 2:
        return False
    if kernel_s is not None and kernel_cpu_s is not None and kernel_s > 0.2:
        return kernel_cpu_s > 1.3 * kernel_s
    if wall_s > 0.2 and cpu_s > 1.3 * wall_s:
        return True
    try:
        return os.getloadavg()[0] < ncpu - 1
    except OSError:  # pragma: no cover - no load average on this platform
        return False


class _EarlyWriter:
    """Writes heightmap.npz (and an STL mesh) from the swept stock, optionally in a thread."""

    def __init__(self, res, out: Path, mesh, max_mesh_vertices):
        self.res, self.out, self.mesh, self.maxv = res, out, mesh, max_mesh_vertices
        self.thread = None
        self.exc = None
        self.wall = self.cpu = 0.0
        self.mesh_info = None
        # held by cpu_so_far while it reads the thread's clock, and by the thread when it
        # marks its end: a clock is only read while its thread is alive
        self._lock = threading.Lock()
        self._ended = False

    def start(self):
        self.thread = threading.Thread(target=self.run, name="dexelmill-write", daemon=True)
        self.thread.start()

    def run(self):
        t0, c0 = time.perf_counter(), time.thread_time()
        try:
            st = self.res.stock
            self.out.mkdir(parents=True, exist_ok=True)
            from cam.fileio import atomic_path
            from sim.output.npz import savez_stored   # numpy.savez's file, GIL-light
            with atomic_path(self.out / "heightmap.npz") as tmp:
                with open(tmp, "wb") as fh:
                    savez_stored(fh, z=np.asarray(st.z), x0=float(st.x0), y0=float(st.y0),
                                 dx=float(st.dx), move=np.asarray(st.move, np.int32))
            if self.mesh == "stl":
                from sim.output.mesh import write_mesh
                self.mesh_info = write_mesh(self.out / "machined.stl", st.z, st.x0, st.y0,
                                            st.dx, deviation=None, max_vertices=self.maxv)
        except BaseException as exc:  # noqa: BLE001 - re-raised in finish()
            self.exc = exc
        self.wall = time.perf_counter() - t0
        self.cpu = time.thread_time() - c0
        with self._lock:
            self._ended = True

    def cpu_so_far(self) -> float | None:
        """CPU seconds the writer has used so far (all of it once it has ended; its thread's
        own CPU clock while it runs): the share of the analysis phase's CPU that is the sweep's
        output, not the analysis.  None while it runs on a platform without per-thread CPU
        clocks."""
        with self._lock:
            if self._ended or self.thread is None:
                return self.cpu
            try:   # alive: it cannot pass its end while this lock is held
                return time.clock_gettime(time.pthread_getcpuclockid(self.thread.ident))
            except (AttributeError, OSError):   # no per-thread CPU clock here
                return None

    def finish(self):
        if self.thread is not None:
            self.thread.join()
            self.thread = None
        if self.exc is not None:
            raise self.exc


class _Images:
    """deviation.png and scallop.png, drawn by a :class:`sim.output.report.ImageWorker` child (the
    jobs it does not complete are drawn in this process, by :func:`_write_outputs`)."""

    def __init__(self, out: Path, res, worker=None):
        from sim.output.report import ImageWorker
        self.out, self.res = out, res
        self.worker = worker if worker is not None else ImageWorker()
        self.sent: set = set()

    def _grid(self, dx):
        g = dict(self.res.report["grid"])
        g["dx"] = dx
        return g

    limits: dict = {}

    def deviation(self, dev, gouges, vstats, dx, ranges=None):
        """deviation.png (normal deviation) and deviation_vertical.png (vertical);
        ``ranges``: the maps' value ranges from ``deviation_stats``, when known."""
        from sim.output.report import deviation_image_job, vertical_image_job
        self.out.mkdir(parents=True, exist_ok=True)
        self.worker.submit(deviation_image_job(self.out / "deviation.png", dev, gouges,
                                               self._grid(dx), vstats, self.limits, ranges))
        self.worker.submit(vertical_image_job(self.out / "deviation_vertical.png", dev,
                                              gouges, self._grid(dx), vstats, self.limits,
                                              ranges))
        self.sent.add("deviation")

    def scallop(self, dev, sc, gouges, dx):
        from sim.output.report import scallop_image_job
        self.out.mkdir(parents=True, exist_ok=True)
        self.worker.submit(scallop_image_job(self.out / "scallop.png", dev, sc, gouges,
                                             self._grid(dx), self.limits))
        self.sent.add("scallop")



def _write_outputs(res, out: Path, images, mesh, render, max_mesh_vertices, early=None,
                   imgs=None, worker=None, before_wait=None):
    """The maps' files; ``before_wait`` (a callable, optional) runs once the mesh is written,
    before waiting for the image process (report.html: written while the images are drawn)."""
    out.mkdir(parents=True, exist_ok=True)
    st = res.stock
    trun = getattr(res, "tiled", None)
    pstep = 1
    if trun is not None and (st is None or hasattr(st.z, "lazy")):
        # a tiled job without the map in memory: the mesh and the render from the preview
        from sim.stock import Stock
        g = trun.grid
        pstep = trun.step
        st = Stock(g.x0, g.y0, g.dx * pstep, np.ascontiguousarray(trun.preview))
    if imgs is not None:
        worker = imgs.worker
    if images and res.dev is not None:
        # hand the images to the drawing process first; the mesh is written meanwhile
        if imgs is None:
            imgs = _Images(out, res, worker)
            worker = imgs.worker
        dxa = res.report["grid"]["dx"] * _map_stride(res)
        if "deviation" not in imgs.sent:
            imgs.deviation(res.dev, res.gouges, res.report["deviation_mm"], dxa,
                           getattr(res, "dev_ranges", None))
        if "scallop" not in imgs.sent:
            imgs.scallop(res.dev, res.scallop, res.gouges, dxa)
    jj = ii = None
    if res.dev is not None and _map_stride(res) > 1:
        # nearest analysed node for each full-grid node (mesh and render colours)
        k = _map_stride(res)
        ny, nx = np.asarray(st.z).shape       # (a tiled job: the preview, every pstep-th node)
        jj = np.minimum(np.arange(ny) * pstep // k, res.dev.vertical.shape[0] - 1)
        ii = np.minimum(np.arange(nx) * pstep // k, res.dev.vertical.shape[1] - 1)
    rjob = child = None
    render_warnings = []
    if render:
        # drawn meanwhile (numpy + Pillow, a fraction of a second): by the image process when
        # one runs (after the maps), else in a thread of this process beside the mesh writing
        from sim.output.render import RenderThread, render_job
        nd_vals = None
        if res.dev is not None:   # coloured by the normal deviation (the limits' measure)
            nd_vals = res.dev.normal if jj is None else _LazyIndex(res.dev.normal, jj, ii)
        gmm = getattr(res.gouges, "tolerance", None) if res.gouges is not None else None
        if worker is not None and worker.proc is not None:
            try:
                rjob = render_job(out / "render.png", st.z, st.x0, st.y0, st.dx,
                                  deviation=nd_vals, gouge_mm=gmm)
                worker.submit(rjob)
            except Exception as exc:  # noqa: BLE001 - the render is optional
                render_warnings.append(f"render skipped ({exc})")
        else:
            child = RenderThread(out / "render.png", st.z, st.x0, st.y0, st.dx,
                                 deviation=nd_vals, gouge_mm=gmm)
    if trun is not None:              # the tiles wrote heightmap.zarr
        early = _EarlyWriter(res, out, None, max_mesh_vertices)
        res.files["heightmap"] = trun.out
    else:
        if early is None:
            early = _EarlyWriter(res, out, None, max_mesh_vertices)
            early.run()
            early.finish()
        elif early.thread is not None:
            early.finish()
        res.files["heightmap"] = str(out / "heightmap.npz")
    dev_vals = None
    if res.dev is not None:
        dev_vals = res.dev.vertical if jj is None else _LazyIndex(res.dev.vertical, jj, ii)
    if res.dev is not None and _map_stride(res) == 1:
        dev_vals = res.dev.normal   # mesh colours: the normal deviation too
    try:
        if mesh:
            from sim.output.mesh import write_mesh
            name = "machined.ply" if mesh == "ply" else "machined.stl"
            if early.mesh_info is not None and name == "machined.stl":
                info = early.mesh_info
            else:
                info = write_mesh(out / name, st.z, st.x0, st.y0, st.dx, deviation=dev_vals,
                                  max_vertices=max_mesh_vertices)
            res.report["mesh"] = info
            res.files["mesh"] = str(out / name)
        if before_wait is not None:
            before_wait()
        left = worker.finish() if worker is not None else []
        if rjob is not None and any(j is rjob for j in left):
            from sim.output.render import start_job   # the image process did not draw it
            child = start_job(rjob)
        from sim.output.report import draw_map_png
        for j in left:
            if j is not rjob:
                draw_map_png(j)
        if images and res.dev is not None:
            res.files["deviation_png"] = str(out / "deviation.png")
            res.files["deviation_vertical_png"] = str(out / "deviation_vertical.png")
            res.files["scallop_png"] = str(out / "scallop.png")
    except BaseException:
        if child is not None and child.proc is not None:
            child.proc.kill()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                child.wait()
        raise
    ok = rjob is not None and not render_warnings
    if child is not None:
        with warnings.catch_warnings(record=True) as wl:
            warnings.simplefilter("always")
            ok = child.wait()
        render_warnings += [str(w.message) for w in wl]
    if ok:
        res.files["render_png"] = str(out / "render.png")
    for w in render_warnings:
        res.report["warnings"].append(w)
        warnings.warn(w, RuntimeWarning)
    res.report["files"] = {k: os.path.basename(v) for k, v in res.files.items()}
    _publish(res.files.values())


def _map_stride(res) -> int:
    """The stride of the maps in ``res.dev`` (every k-th node): the analysis' stride, or the
    preview's for a tiled job analysed tile by tile (its report says stride 1)."""
    return int(getattr(res, "analysis_stride", None) or res.report["analysis"]["stride"])


def _write_html(res, out: Path, limits, register: bool = True):
    """report.html (sim.output.html), timed under timing_s.html; ``register=False`` returns
    (info, seconds) for :func:`_register_html` to enter in the report later."""
    from sim.output.html import write_html
    t0 = time.perf_counter()
    info = write_html(out / "report.html", res, limits)
    got = (info, time.perf_counter() - t0)
    if register:
        _register_html(res, out, *got)
    return got


def _register_html(res, out: Path, info, seconds):
    """report.html's entries in the report and its file list."""
    res.files["report_html"] = str(out / "report.html")
    res.report.setdefault("files", {})["report_html"] = "report.html"
    res.report["html"] = info
    res.report["timing_s"]["html"] = round(seconds, 4)
    _publish([res.files["report_html"]])


def _publish(paths):
    """Result files get the usual permissions (mkstemp creates them 0600)."""
    mask = os.umask(0)
    os.umask(mask)
    for p in paths:
        if os.path.isdir(p):          # heightmap.zarr
            continue
        try:
            os.chmod(p, 0o666 & ~mask)
        except OSError:
            pass
