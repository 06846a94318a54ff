"""The pipeline's side of tiles: the stock's grid without allocating it, ``--tile N|auto``
with ``--memory GB``, and the tiled sweep into ``OUT/heightmap.zarr``.

Memory model (bytes per node; measured on tiger.nc, see docs/performance.md): the untiled
sweep holds z (8) and provenance (4); the outputs and the design analysis roughly
``UNTILED_BYTES`` more per node with a design and ``UNTILED_BYTES_NODESIGN`` without.  A tile
task holds its maps, a widened copy for bull-nose tools and the compressed chunks: about
``TILE_BYTES`` per tile node.
"""
from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from cam.errors import InputError

UNTILED_BYTES = 160          # per node, with a design (maps of the analysis)
UNTILED_BYTES_NODESIGN = 40  # per node, sweep + mesh + render
TILE_BYTES = 48              # per tile node in a task
TILE_MAX = 4096              # auto tiles: at most TILE_MAX x TILE_MAX nodes
TILE_MIN = 256


@dataclass
class StockSpec:
    """The stock's grid (global node counts, mm), its top and bottom, and where its initial
    heights come from (None: a box; a heightmap.npz / .zarr path)."""
    x0: float
    y0: float
    dx: float
    nx: int
    ny: int
    top: float
    bottom: float
    how: str
    initial: str | None = None


def stock_spec(stock, moves, design, radius, resolution, initial, clearance=1.0) -> StockSpec:
    """As :func:`sim.pipeline.make_stock` without allocating the map."""
    from sim import tilestore
    from sim.pipeline import stock_box
    if initial is not None:
        p = str(initial)
        if tilestore.is_zarr(p):
            x0, y0, dx, bottom, z, _m = tilestore.load_heightmap(p)
            ny, nx = z.shape
            top = _zarr_max(z)
        else:
            from sim.stock import Stock
            st = Stock.load(p)
            x0, y0, dx, bottom = st.x0, st.y0, st.dx, st.bottom
            ny, nx = st.z.shape
            top = float(np.nanmax(st.z)) if st.z.size else 0.0
        return StockSpec(x0, y0, dx, nx, ny, top, bottom, "initial", p)
    lo, hi, dx, how = stock_box(stock, moves, design, radius, resolution, clearance)
    nx = int(math.floor((hi[0] - lo[0]) / dx + 1e-9)) + 1     # as Stock.box
    ny = int(math.floor((hi[1] - lo[1]) / dx + 1e-9)) + 1
    return StockSpec(float(lo[0]), float(lo[1]), dx, nx, ny, float(hi[2]), float(lo[2]), how)


def _zarr_max(z) -> float:
    """Largest value of a zarr array, chunk row by chunk row."""
    ch = z.chunks[0]
    m = -math.inf
    for j in range(0, z.shape[0], ch):
        blk = np.asarray(z[j:j + ch])
        if blk.size and np.isfinite(blk).any():
            m = max(m, float(np.nanmax(blk)))
    return m if math.isfinite(m) else 0.0


def total_memory_gb() -> float:
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 1e9
    except (ValueError, OSError, AttributeError):  # pragma: no cover - not POSIX
        return 8.0


def untiled_gb(spec: StockSpec, design: bool) -> float:
    return spec.nx * spec.ny * (UNTILED_BYTES if design else UNTILED_BYTES_NODESIGN) / 1e9


def choose_tiles(tile, memory, spec: StockSpec, design: bool, workers=None, scheduler=None,
                 analysis_nodes=None):
    """The tile size (ty, tx) of the job, or None for an untiled job.

    ``tile``: None (untiled unless ``workers``/``scheduler`` ask for a cluster, which implies
    auto), an int N (N x N), (ty, tx), or 'auto': tiles whenever the untiled job would need
    more than ``memory`` GB (default half the RAM), sized so that every worker's tile fits
    in that memory too."""
    mem = float(memory) if memory is not None else total_memory_gb() / 2
    if not mem > 0:
        raise InputError(f"--memory must be positive, got {memory}")
    if tile is None and not workers and not scheduler:
        if spec.nx * spec.ny > 2.0e9:
            raise InputError(f"resolution {spec.dx} mm gives {spec.nx * spec.ny:.3g} nodes; "
                             "use a coarser grid or --tile auto")
        return None
    if tile is None or (isinstance(tile, str) and tile == "auto"):
        if not workers and not scheduler and untiled_gb(spec, design) <= mem:
            return None
        k = max(1, int(workers or 1))
        n = int(math.sqrt(mem * 1e9 / 2 / k / TILE_BYTES)) // 64 * 64
        n = max(TILE_MIN, min(TILE_MAX, n))
        return _analysable((n, n), spec, design, mem, analysis_nodes)
    if isinstance(tile, str):
        try:
            parts = [int(v) for v in tile.lower().replace("x", ",").split(",")]
        except ValueError:
            raise InputError(f"bad --tile {tile!r} (expected N, NYxNX or auto)") from None
        tile = parts[0] if len(parts) == 1 else tuple(parts[:2])
    ty, tx = (tile, tile) if isinstance(tile, int) else (int(tile[0]), int(tile[1]))
    if ty < 1 or tx < 1:
        raise InputError("--tile must be at least 1 node")
    return _analysable((ty, tx), spec, design, mem, analysis_nodes)


def _analysable(tiles, spec, design, mem, analysis_nodes=None):
    """The design analysis of a tiled job runs tile by tile (:mod:`sim.tiled_analysis`) or
    on a strided sample served from the store: no grid is refused for its analysis."""
    return tiles


def run_tiled(moves, cutters, spec: StockSpec, tiles, out_dir, *, workers=None, scheduler=None,
              resume=False, arch="cpu", chord_tol=1e-3, progress=False, engine=None):
    """The tiled sweep of the job into ``out_dir/heightmap.zarr`` (in memory without an
    output folder); returns a :class:`sim.tiled.TiledRun`.  ``engine``: an engine of
    :mod:`sim.engine` kept open for the caller (default: one made and closed here)."""
    from pathlib import Path
    from sim.engine import make_engine
    from sim.tiled import simulate_tiled
    from sim.tiles import tile_grid
    grid = tile_grid(spec.x0, spec.y0, spec.dx, spec.nx, spec.ny, tiles)
    out = None
    if out_dir is not None:
        s = str(out_dir)
        out = (s.rstrip("/") + "/heightmap.zarr") if "://" in s else str(Path(s) / "heightmap.zarr")
        if "://" not in s:
            Path(s).mkdir(parents=True, exist_ok=True)
    initial = None
    if spec.initial is not None:
        from sim import tilestore
        if tilestore.is_zarr(spec.initial):
            initial = spec.initial
        else:
            initial = initial_stock(spec).z
    own = engine is None
    engine = make_engine(workers, scheduler) if own else engine
    try:
        return simulate_tiled(moves, cutters, grid, top=spec.top, bottom=spec.bottom,
                              initial=initial, out=out, engine=engine, resume=resume, arch=arch,
                              chord_tol=chord_tol, progress=progress)
    finally:
        if own:
            engine.close()


def initial_stock(spec: StockSpec):
    """The initial map in memory (npz or zarr), provenance reset."""
    from sim.stock import Stock
    st = Stock.load(spec.initial)
    st.move = np.full(st.z.shape, -1, np.int32)
    return st


def analysis_reads_whole(spec: StockSpec, analysis_nodes=None) -> bool:
    """Whether the untiled design analysis works on every node of the map: grids of at most
    ``ANALYSIS_NODES`` nodes, and the fast deviation path's fine grids up to
    ``FAST_MAX_NODES``; a tiled job analyses those tile by tile with halos
    (:mod:`sim.tiled_analysis`).  Larger grids are analysed on every k-th node with full-grid
    windows around the worst gouge and excess, which a :class:`LazyMap` serves from the
    store."""
    from sim.pipeline import ANALYSIS_NODES, FAST_COARSE_MM, FAST_MAX_NODES
    n = spec.nx * spec.ny
    an = ANALYSIS_NODES if analysis_nodes is None else analysis_nodes
    return not an or n <= an or (spec.dx * 3 <= FAST_COARSE_MM and n <= FAST_MAX_NODES)


class LazyMap:
    """A 2-D array of a heightmap.zarr read on demand: ``a[::k, ::k]`` tile by tile (every
    k-th node of the global grid), windows ``a[j0:j1, i0:i1]``, single nodes ``a[j, i]``."""
    lazy = True
    ndim = 2

    def __init__(self, url, name, grid):
        from sim import tilestore
        self.arr = tilestore.open_group(url)[name]
        self.url, self.name = url, name
        self.grid = grid
        self.shape = tuple(self.arr.shape)
        self.dtype = self.arr.dtype

    def __getitem__(self, key):
        if not isinstance(key, tuple) or len(key) != 2:
            raise TypeError("LazyMap takes two indices")
        kj, ki = key
        if isinstance(kj, slice) and isinstance(ki, slice) and (kj.step or 1) > 1 and \
                kj == slice(None, None, kj.step) and ki == slice(None, None, kj.step):
            return self._strided(kj.step)
        return np.asarray(self.arr[kj, ki])

    def _strided(self, k):
        """Every k-th node: the pyramid's level when the store has one of step k, else read
        tile by tile."""
        from sim import tilestore
        lv = tilestore.level_array(self.url, self.name, k) if self.name in ("z", "move") \
            else None
        if lv is not None:
            return np.asarray(lv[...])
        arr, g = self.arr, self.grid
        return strided_from_tiles(g, k, lambda a, b: _strided_block(arr, g, a, b, k),
                                  self.dtype)

    def __array__(self, dtype=None, copy=None):   # the whole map (small grids only)
        a = np.asarray(self.arr[...])
        return a if dtype is None else a.astype(dtype)


def _strided_block(arr, g, a, b, k):
    j0, j1, i0, i1 = g.bounds(a, b)
    return np.asarray(arr[j0 + (-j0) % k:j1, i0 + (-i0) % k:i1])[::k, ::k]


def strided_from_tiles(grid, k, block, dtype, fill=None):
    """Every k-th node of the global grid (``a[::k, ::k]``), assembled from each tile's part:
    ``block(a, b)`` returns tile (a, b)'s nodes whose global indices are multiples of k (its
    rows from ``j0 + (-j0) % k``, columns likewise, every k-th).  Tiles without such a node
    are not asked.  ``fill``: the value of nodes no block provides (default: uninitialised)."""
    g = grid
    shape = (-(-g.ny // k), -(-g.nx // k))
    out = np.empty(shape, dtype) if fill is None else np.full(shape, fill, dtype)
    for a in range(g.nty):
        for b in range(g.ntx):
            j0, j1, i0, i1 = g.bounds(a, b)
            sj, si = (-j0) % k, (-i0) % k
            if j0 + sj >= j1 or i0 + si >= i1:
                continue
            blk = block(a, b)
            pj, pi = (j0 + sj) // k, (i0 + si) // k
            out[pj:pj + blk.shape[0], pi:pi + blk.shape[1]] = blk
    return out


@dataclass
class LazyStock:
    """The machined stock of a tiled job for the analysis: ``z``, ``move`` as LazyMaps."""
    x0: float
    y0: float
    dx: float
    z: object
    move: object
    bottom: float

    @property
    def nx(self):
        return self.z.shape[1]

    @property
    def ny(self):
        return self.z.shape[0]


def assemble(trun, spec: StockSpec, design, analysis_nodes=None):
    """The machined map for the design analysis (None without a design: the outputs then
    come from the preview): the in-memory run's stock, else a :class:`LazyStock` on the
    store (analysed tile by tile, or strided with windows; see :func:`analysis_reads_whole`)."""
    if design is None:
        return None
    from sim import tilestore
    from sim.stock import Stock
    if trun.out is None:
        return trun.sim.stock
    x0, y0, dx, bottom, z, mv = tilestore.load_heightmap(trun.out)
    return LazyStock(x0, y0, dx, LazyMap(trun.out, "z", trun.grid),
                     LazyMap(trun.out, "move", trun.grid), bottom)


__all__ = ["StockSpec", "stock_spec", "choose_tiles", "run_tiled", "initial_stock", "assemble",
           "untiled_gb", "total_memory_gb", "strided_from_tiles", "analysis_reads_whole"]
