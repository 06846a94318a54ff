"""A tiled sweep job: the program's segments, their tile index, the tiles run by an engine
(:mod:`sim.engine`) into ``heightmap.zarr`` (:mod:`sim.tilestore`) or into memory.

``simulate_tiled(moves, tools, grid, ...) -> TiledRun``; heights and provenance are bit for bit
those of :func:`sim.simulation.simulate` on the same grid (see :mod:`sim.tiles`).
"""
from __future__ import annotations

import hashlib
import math
import os
import resource
import socket
import time
from dataclasses import dataclass, field

import numpy as np

from cam.errors import InputError

from sim.tilestore import PREVIEW_NODES     # nodes of the pyramid's coarsest level (at most)


@dataclass
class TileJob:
    """Everything a tile task needs (pickled once, scattered to the workers)."""
    grid: object
    segs: np.ndarray
    seg_move: np.ndarray
    seg_tool: np.ndarray
    cutters: list
    index: object
    bottom: float
    top: float
    dtype: str
    out: str | None = None          # heightmap.zarr URL (None: tiles come back in memory)
    initial: str | None = None      # zarr group URL whose array ``initial_name`` holds the
    initial_name: str = "z"         # heights before the program (None: a flat top)
    initial_array: np.ndarray | None = None   # in memory (in-process engine only)
    arch: str = "cpu"
    threads: int | None = None
    key: str = ""
    levels: tuple = ()              # pyramid levels (every 2^L-th node) each tile writes
    rapid: np.ndarray | None = None  # per segment: a rapid (its removed depth is reported)
    numpy_sweep: bool = False       # a small job: NumPy sweeps, no Taichi (as untiled)


def run_tile(job: TileJob, a: int, b: int, writer=None):
    """Sweep tile (a, b) of ``job``; write it to the store (with its commit marker) or
    return its maps.  Returns the tile's small results -- or, with ``writer`` (an executor),
    the future of the write and commit, which then overlap the next tile's sweep."""
    from kernels import sweep as K
    from sim.tiles import sweep_tile
    from sim import tilestore
    t_init = time.perf_counter()
    threads = job.threads or (int(os.environ["DEXELMILL_THREADS"])
                              if os.environ.get("DEXELMILL_THREADS") else None)
    if not job.numpy_sweep:
        K.init(job.arch, threads=threads)     # once per process (a worker's first tile)
    t0 = time.perf_counter()
    t_init = t0 - t_init
    g = job.grid
    j0, j1, i0, i1 = g.bounds(a, b)
    dt = np.dtype(job.dtype)
    if job.initial_array is not None:
        z = np.array(job.initial_array[j0:j1, i0:i1], dtype=dt)
    elif job.initial is not None:
        z = np.ascontiguousarray(tilestore.open_group(job.initial)[job.initial_name]
                                 [j0:j1, i0:i1], dtype=dt)
    else:
        z = np.full((j1 - j0, i1 - i0), job.top, dt)
    mv = np.full(z.shape, -1, np.int32)
    t_read = time.perf_counter() - t0
    tr = sweep_tile(g, a, b, z, mv, job.segs, job.seg_move, job.seg_tool, job.cutters,
                    job.index.segments(a, b), bottom=job.bottom, arch=job.arch,
                    track=job.rapid, numpy_sweep=job.numpy_sweep)
    info = {"a": a, "b": b, "evals": tr.evals, "segments": tr.segments,
            "removed": {str(k): v for k, v in tr.removed.items()},
            "init_s": t_init, "read_s": t_read, "sweep_s": tr.sweep_s,
            "worker": _worker_name()}
    if job.out is None:
        info["z"], info["move"] = z, mv
        info["rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        return info

    def write():
        t1 = time.perf_counter()
        info["write_s"] = 0.0
        info["rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        tilestore.write_tile(job.out, g, a, b, z, mv, info, levels=job.levels)
        info["write_s"] = time.perf_counter() - t1
        info["rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        return info
    return writer.submit(write) if writer is not None else write()


_WORKER = []


def _worker_name() -> str:
    """host:pid of this process (gethostname costs milliseconds on a loaded machine)."""
    if not _WORKER or _WORKER[0][0] != os.getpid():
        _WORKER[:] = [(os.getpid(), f"{socket.gethostname()}:{os.getpid()}")]
    return _WORKER[0][1]


@dataclass
class TiledRun:
    """The outcome of a tiled sweep: ``sim`` (a :class:`sim.simulation.SimResult`; its stock
    is the assembled map for an in-memory run, else None), ``preview`` (z every ``step``-th
    node), ``info`` (the report's ``tiles`` section)."""
    sim: object
    grid: object
    preview: np.ndarray | None = None
    step: int = 1
    info: dict = field(default_factory=dict)
    out: str | None = None


def fingerprint(plan, grid, dtype, bottom, top, initial) -> str:
    h = hashlib.sha1()
    for a in (plan.segs, plan.seg_move, plan.seg_tool, plan.sel):
        h.update(np.ascontiguousarray(a).tobytes())
    h.update(repr([(c.radius, c.corner) for c in plan.cutters]).encode())
    h.update(repr((grid, str(dtype), bottom, top, str(initial))).encode())
    return h.hexdigest()


def preview_step(ny: int, nx: int, preview_nodes=None) -> int:
    """The pyramid's coarsest step (a power of two; 1: the map is its own preview)."""
    from sim.tilestore import pyramid_levels
    lv = pyramid_levels(ny, nx, PREVIEW_NODES if preview_nodes is None else preview_nodes)
    return 1 << lv[-1] if lv else 1


def simulate_tiled(moves, tools, grid, *, top, bottom=-math.inf, dtype=np.float64,
                   initial=None, out=None, engine=None, resume=False, arch="cpu",
                   chord_tol=1e-3, progress=False, collision_tol=1e-4,
                   preview_nodes=None) -> TiledRun:
    """Sweep ``moves`` tile by tile over ``grid`` (:class:`sim.tiles.TileGrid`).

    ``top``: the stock's highest point (a box's top face: also every node's start height when
    ``initial`` is None); ``initial``: the heights before the program, a path of a
    heightmap.zarr or an in-memory array; ``out``: heightmap.zarr URL (None: the map is
    assembled in memory); ``engine``: :mod:`sim.engine` engine (default in-process);
    ``resume``: keep the tiles already committed in ``out`` when its job fingerprint matches;
    ``preview_nodes``: the pyramid's coarsest level has at most this many nodes (default
    ``PREVIEW_NODES``).
    """
    from sim import tilestore
    from sim.engine import InProcess
    from sim.progress import Progress
    from sim.simulation import SimResult, cutter_runs, numpy_sweep, plan_segments, \
        rapid_collisions, start_engine
    from sim.stock import Stock
    from sim.tiles import SegmentIndex

    t_all = time.perf_counter()
    timing = {}
    moves = np.asarray(moves)
    engine = engine or InProcess()
    res = SimResult(stock=None)
    t0 = time.perf_counter()
    plan = plan_segments(moves, tools, top, chord_tol=chord_tol)
    res.warnings += plan.warnings
    res.leading_moves_above = plan.leading_moves_above
    timing["linearize"] = plan.linearize_s
    reach = np.array([c.radius for c in plan.cutters])[np.maximum(plan.seg_tool, 0)] \
        if plan.cutters else np.zeros(len(plan.segs))
    index = SegmentIndex(grid, plan.segs, reach, plan.sel)
    timing["index"] = time.perf_counter() - t0 - plan.linearize_s
    dts = np.dtype(dtype).name
    init_url = None
    init_arr = None
    if initial is not None and not isinstance(initial, np.ndarray):
        init_url = str(initial)
    elif initial is not None:
        init_arr = initial
    key = fingerprint(plan, grid, dts, bottom, top, init_url or ("array" if init_arr is not None
                                                                  else None))
    done = {}
    levels = tuple(tilestore.pyramid_levels(grid.ny, grid.nx, PREVIEW_NODES if preview_nodes
                                            is None else preview_nodes))
    if out is not None:
        if resume and tilestore.job_of(out) == key:
            done = tilestore.done_tiles(out)
        elif resume and tilestore.job_of(out) is not None:
            raise InputError("--resume: the existing height map is of another job (program, "
                             "tools, grid or tiles differ); run without --resume", str(out))
        else:
            tilestore.create(out, grid, dts, key, bottom, initial_from=init_arr, levels=levels)
            if init_arr is not None:     # the initial map goes into the store by tile
                g = tilestore.open_group(out, mode="r+")
                for a, b in grid.tiles():
                    j0, j1, i0, i1 = grid.bounds(a, b)
                    g["initial"][j0:j1, i0:i1] = init_arr[j0:j1, i0:i1]
        if init_arr is not None:
            init_url, init_arr = str(out), None
    job = TileJob(grid, plan.segs, plan.seg_move, plan.seg_tool, plan.cutters, index, bottom,
                  float(top), dts, out=None if out is None else str(out), initial=init_url,
                  initial_name="initial" if (init_url == (None if out is None else str(out)))
                  else "z", initial_array=init_arr, arch=arch, key=key[:12],
                  levels=levels,
                  threads=getattr(engine, "threads", None),
                  rapid=~plan.feed[plan.seg_move],
                  numpy_sweep=bool(numpy_sweep(dts, (grid.ny, grid.nx), grid.x0, grid.y0,
                                               grid.dx, plan.segs, cutter_runs(plan), arch)))
    if out is None and not isinstance(engine, InProcess):
        raise InputError("a tiled run on a Dask cluster needs an output folder (--out)")
    start_engine(res, timing, arch, job.numpy_sweep)
    res.precision = "f32" if dts == "float32" else "f64"
    zfull = mfull = None
    if out is None:
        zfull = np.empty((grid.ny, grid.nx), dts)
        mfull = np.empty((grid.ny, grid.nx), np.int32)
    todo = [t for t in grid.tiles() if t not in done]
    infos = list(done.values())
    t0 = time.perf_counter()
    with Progress("tiles", max(grid.count, 1), enabled=None if progress else False) as bar:
        bar.update(len(done))
        for info in engine.run(run_tile, job, todo):
            if out is None:
                j0, j1, i0, i1 = grid.bounds(info["a"], info["b"])
                zfull[j0:j1, i0:i1] = info.pop("z")
                mfull[j0:j1, i0:i1] = info.pop("move")
            infos.append(info)
            bar.update(1)
    timing["tiles"] = time.perf_counter() - t0
    # per-segment removed depth: the largest over the tiles
    removed = np.zeros(len(plan.segs))
    for info in infos:
        for k, v in info["removed"].items():
            removed[int(k)] = max(removed[int(k)], v)
    res.collisions, w = rapid_collisions(plan, moves, removed, collision_tol)
    if w:
        res.warnings.append(w)
    res.segments = len(plan.sel)
    res.evals = int(sum(i["evals"] for i in infos))
    step = 1 << levels[-1] if levels else 1
    t0 = time.perf_counter()
    if out is None:
        res.stock = Stock(grid.x0, grid.y0, grid.dx, zfull, mfull, bottom)
        preview = zfull[::step, ::step]
    else:
        preview = tilestore.finish(out, grid)
    timing["preview"] = time.perf_counter() - t0
    timing["total"] = time.perf_counter() - t_all
    res.timing_s = {k: round(float(v), 6) for k, v in timing.items()}
    workers = {}
    for info in infos:
        w = info.get("worker", "?")
        workers[w] = max(workers.get(w, 0.0), float(info.get("rss_mb", 0.0)))
    tinfo = {"tile": [grid.ty, grid.tx], "count": grid.count, "grid_tiles": [grid.nty, grid.ntx],
             "resumed": len(done), "engine": engine.name, "workers": engine.workers,
             "segment_tile_visits": index.visits,
             "timing_s": {"index": round(timing["index"], 4), "tiles": round(timing["tiles"], 4),
                          "worker_init": round(sum(i.get("init_s", 0.0) for i in infos), 4),
                          "tile_read": round(sum(i.get("read_s", 0.0) for i in infos), 4),
                          "tile_sweep": round(sum(i.get("sweep_s", 0.0) for i in infos), 4),
                          "tile_write": round(sum(i.get("write_s", 0.0) for i in infos), 4),
                          "preview": round(timing["preview"], 4)},
             "peak_rss_mb": {w: round(v, 1) for w, v in sorted(workers.items())},
             "store": None if out is None else os.path.basename(str(out).rstrip("/"))}
    return TiledRun(res, grid, preview, step, tinfo, None if out is None else str(out))


__all__ = ["TileJob", "run_tile", "TiledRun", "simulate_tiled", "PREVIEW_NODES"]
