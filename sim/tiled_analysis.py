"""The design analysis of a tiled job, tile by tile with halos, on the sweep's engine.

The untiled analysis (:func:`sim.pipeline._analyse`) works on whole maps; here every tile is a
task that reads its window of ``heightmap.zarr`` (the tile plus a halo), runs the same analysis
functions on it (:mod:`sim.analysis`, with their ``origin`` argument: node coordinates as on
the whole grid, so every node value is bit for bit the untiled one), keeps the tile's part and
returns small partial results, which this process combines into the report:

* **Halo** (nodes, :func:`halo`): the fast deviation path's coarse stencils and error
  indicator reach 7 coarse steps (its window also starts on the coarse lattice); the steep
  edge's band ``max(2, ceil(0.1 mm / dx))`` + 2; the scallop margin's distance transform
  ``ceil(margin / dx)`` + 2; crests one node (the edge to the next node).  The exact deviation
  measure itself is local: its normal search is Newton on the patch under the node, from the
  node's own vertical foot (``closest_point_distance``), so it needs no neighbours.
* **Analysis tiles** (:func:`analysis_grid`): groups of whole sweep tiles, about
  ``ANALYSIS_TILE`` nodes a side (the halo's share of the work and the per-task costs shrink
  with the size; a task's memory is its window's maps, ~100 bytes per node).
* **Pass 1** per analysis tile (:func:`tile_analysis`), its window read once: deviation maps,
  the tile's clamped nodes fixed (``fix_clamped`` on the window: each node's answer depends on
  that node alone, so the values are the untiled call's), the finished region and the steep
  edge's band (``analysis/creg`` of the store: region | band << 1, read back by the crests and
  a ``--margin``'s region test); then sums, counts and the first extremes in C order (the
  row-parallel kernels of :mod:`kernels.analysis` where the untiled analysis uses them); gouge
  cells and each line's deepest; the deepest nodes and 1 mm block minima of the exact gouge;
  the scallop region's sums, first maximum, largest values (exact percentiles) and the strided
  sample the untiled percentile code draws; the largest nodes and the steep band's points of
  the exact scallop; the hot-node candidates of the crests (the tile's 0.1 % + 2 largest
  scallop values); the maps' preview parts.
* **Pass 2** per analysis tile (with the global 99.9th percentile and the exact nodes'
  floor): the crests on the edges whose first node is in the tile, the candidates above the
  floor, from ``creg`` and the provenance; the hot nodes (scallop >= the 99.9th percentile)
  from the candidates' lists, or, where ties at the percentile fill a list, from the window's
  maps computed again.
* This process: the exact maxima (:class:`sim.analysis.extremes.ExactExtremes`) over the
  combined candidates, in the untiled order, so every maximum and its location is the untiled
  one; means and rms are sums over tiles (equal to rounding).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from cam.arrays import nonzero_2d


def _limits():
    """(largest scallop nodes, deepest gouge nodes) the untiled exact steps take."""
    from sim.analysis.scallop import NODE_CANDIDATES
    from sim.pipeline import GOUGE_CANDIDATES
    return NODE_CANDIDATES, GOUGE_CANDIDATES


@dataclass
class AnalysisJob:
    """What a tile's analysis task needs (pickled once per engine run)."""
    url: str
    grid: object
    design: object
    moves: np.ndarray
    R_m: np.ndarray
    r_m: np.ndarray
    top: float
    chord_tol: float
    margin: float
    gouge_tol: float
    crests: bool
    fast: bool
    coarse_mm: float
    halo: int
    preview_step: int
    ktop: int                 # largest scallop values kept per tile (exact percentiles)
    sample_step: int          # the untiled percentile sample: every sample_step-th flat node
    key: str = ""
    store_creg: bool = False  # write analysis/creg (crests, a --margin's region test)
    hot_k: int = 0            # hot-node candidates kept per tile (0: crests not sampled)
    hot: object = None        # global flat indices of the crests' hot nodes (None: recompute)
    every: int = 1
    p999: float = math.inf
    floor: float = 0.0


_CACHE: dict = {}


def _tools(job):
    """Height field, machined surface, design feet and move geometry: once per process."""
    c = _CACHE.get(job.key)
    if c is None:
        from cam.design.heightfield import make_height_field
        from sim import gcode
        from sim.analysis.extremes import DesignFeet
        from sim.analysis.scallop import MoveGeometry
        from sim.analysis.surface import MachinedSurface
        hf = make_height_field(job.design)
        from sim.pipeline import swept_segments
        segs, seg_move = swept_segments(job.moves, job.chord_tol, job.top)
        surface = MachinedSurface(segs, seg_move, np.asarray(job.R_m)[seg_move],
                                  np.asarray(job.r_m)[seg_move], job.top)
        geom = MoveGeometry.build(len(job.moves), *gcode.linearize(
            job.moves, chord_tol=job.chord_tol), job.R_m, job.r_m) if job.crests else None
        c = {"hf": hf, "surface": surface, "feet": DesignFeet(job.design, hf), "geom": geom}
        _CACHE.clear()
        _CACHE[job.key] = c
        _CACHE[("arrays", job.key)] = {}
    return c


def _arr(job, name, mode="r"):
    """The store's array ``name``, opened once per process and job (zarr's metadata reads
    cost milliseconds each, several times a tile otherwise)."""
    from sim import tilestore
    c = _CACHE.setdefault(("arrays", job.key), {})
    a = c.get((name, mode))
    if a is None:
        g = c.get(("group", mode))
        if g is None:
            g = c[("group", mode)] = tilestore.open_group(job.url, mode=mode)
        a = c[(name, mode)] = g[name]
    return a


#: analysis tiles: groups of whole sweep tiles of about this many nodes a side (the window's
#: maps, ~100 bytes per node, bound a task's memory; the halo's share of the work shrinks
#: with the size); 0 or 1: one analysis tile per sweep tile
ANALYSIS_TILE = 2048

#: bytes per node of an analysis task's window (its maps and the halo; measured ~0.5 GB for
#: a 2048-node side with a design)
WINDOW_BYTES = 120


def analysis_side(memory_gb=None, workers=None) -> int:
    """The analysis tiles' side in nodes: ``ANALYSIS_TILE``, smaller where half of
    ``memory_gb`` (default half the RAM) shared by ``workers`` tasks cannot hold a window."""
    from sim.tiling import total_memory_gb
    mem = float(memory_gb) if memory_gb is not None else total_memory_gb() / 2
    k = max(1, int(workers or 1))
    side = int(math.sqrt(mem * 1e9 / 2 / k / WINDOW_BYTES))
    return max(1, min(ANALYSIS_TILE, side)) if ANALYSIS_TILE and ANALYSIS_TILE > 1 \
        else ANALYSIS_TILE


#: the fast deviation path's accuracy check (deviation_maps_fast's check_nodes): the untiled
#: run checks this many random interpolated nodes of the map, a window its share by size
CHECK_NODES = 3000
CHECK_MIN = 500


def analysis_grid(grid, target=None):
    """The analysis tiles over the sweep's ``grid``: per axis, the sweep tiles in as few
    equal groups as keep a group within ``target`` (default ``ANALYSIS_TILE``) nodes, at
    least one sweep tile."""
    from sim.tiles import tile_grid
    target = ANALYSIS_TILE if target is None else target
    if not target or target <= 1:
        return grid

    def group(t, nt, n):
        per = max(1, int(target) // t)              # sweep tiles within the target
        groups = -(-nt // per)                      # as few groups as that allows
        return t * max(1, -(-nt // groups))         # balanced: no group above ``per``
    return tile_grid(grid.x0, grid.y0, grid.dx, grid.nx, grid.ny,
                     (group(grid.ty, grid.nty, grid.ny), group(grid.tx, grid.ntx, grid.nx)))


def halo(dx, margin, fast, coarse_mm) -> int:
    """Nodes of neighbourhood a tile's analysis needs on each side (module doc)."""
    from sim.analysis.scallop import EDGE_BAND_MM
    h = max(2, int(math.ceil(EDGE_BAND_MM / dx - 1e-9))) + 2
    if margin and margin > 0:
        h = max(h, int(math.ceil(margin / dx)) + 2)
    if fast:
        c = max(1, int(round(coarse_mm / dx)))
        h = max(h, 8 * c)
    return h


def _window(job, a, b, align=1, lo_halo=None, hi_halo=None):
    g = job.grid
    j0, j1, i0, i1 = g.bounds(a, b)
    lh = job.halo if lo_halo is None else lo_halo
    hh = job.halo if hi_halo is None else hi_halo
    wj0, wi0 = max(0, j0 - lh), max(0, i0 - lh)
    wj0 -= wj0 % align
    wi0 -= wi0 % align
    return (j0, j1, i0, i1), (wj0, min(g.ny, j1 + hh), wi0, min(g.nx, i1 + hh))


def _first_ext(a, j0, i0, nx, largest):
    """(value, global j, global i) of the first largest / smallest finite value of ``a`` in
    C order, or None."""
    from sim.analysis.deviation import nan_argext
    k = nan_argext(a, largest=largest)
    if k is None:
        return None
    j, i = divmod(int(k), a.shape[1])
    return (float(a[j, i]), j0 + j, i0 + i)


def _kernels(a):
    """kernels.analysis where the untiled analysis uses it for a map like ``a``, else None."""
    from sim.analysis.deviation import _kernel_ok
    if not _kernel_ok(a):
        return None
    from kernels import analysis as KA
    return KA


def _row_sums(r):
    """(count, sum, sum of squares, max, min) of a map from its rows' (kernels.analysis)."""
    some = r[:, 0] > 0
    if not some.any():
        return (0, 0.0, 0.0, -math.inf, math.inf)
    return (int(r[:, 0].sum()), float(r[:, 1].sum()), float(r[:, 2].sum()),
            float(r[some, 3].max()), float(r[some, 4].min()))


def _row_first(a, count, ext, j0, i0, largest):
    """:func:`_first_ext` from the rows' counts and largest / smallest values: the first row
    holding the extreme, its first such node."""
    some = count > 0
    if not some.any():
        return None
    v = ext[some].max() if largest else ext[some].min()
    j = int(np.flatnonzero(some & (ext == v))[0])
    i = int(np.nanargmax(a[j]) if largest else np.nanargmin(a[j]))
    return (float(a[j, i]), j0 + j, i0 + i)


def _sums(a):
    f = a[np.isfinite(a)]
    if f.size == 0:
        return (0, 0.0, 0.0, -math.inf, math.inf)
    return (int(f.size), float(f.sum()), float(np.dot(f, f)), float(f.max()), float(f.min()))


def tile_analysis(job, a, b, writer=None):
    """Analysis tile (a, b) in one task (module doc): its maps (:func:`_box_maps`), the
    region bits the crests read back written into the store, then the tile's partial
    results."""
    t0 = time.perf_counter()
    tl = _tools(job)
    j0, j1, i0, i1 = job.grid.bounds(a, b)
    info = {"a": a, "b": b}
    maps = _box_maps(job, j0, j1, i0, i1, info)
    if maps is None:
        return info
    N, V, DZ, MV, creg = maps
    info["maps_s"] = time.perf_counter() - t0
    _partials(job, info, tl, j0, j1, i0, i1, N, V, DZ, MV, creg)
    info["time_s"] = time.perf_counter() - t0
    if not job.store_creg:
        return info
    arr = _arr(job, "analysis/creg", "r+")
    if writer is None:
        arr[j0:j1, i0:i1] = creg
        return info

    def write():        # compressed and written while the next tile is analysed
        arr[j0:j1, i0:i1] = creg
        return info
    return writer.submit(write)


def _box_maps(job, j0, j1, i0, i1, info):
    """The maps of the nodes j0:j1, i0:i1 (normal with its clamped nodes fixed, vertical,
    design z, provenance; NaN outside the design) and their ``creg`` (bit 0 the finished
    region, bit 1 the steep edge's band), from the window (the box and its halo) read once;
    every node's value is the untiled one (the clamped nodes' fix too: each node's answer is
    its own).  None when the fast path's check fails (``info['failed']``)."""
    from sim.analysis.deviation import deviation_maps, deviation_maps_fast
    from sim.analysis.extremes import fix_clamped
    from sim.analysis.scallop import finished_region, steep_edge_band
    tl = _tools(job)
    hf = tl["hf"]
    g = job.grid
    dx = g.dx
    c = max(1, int(round(job.coarse_mm / dx))) if job.fast else 1
    wj0, wi0 = max(0, j0 - job.halo), max(0, i0 - job.halo)
    wj0 -= wj0 % c
    wi0 -= wi0 % c
    wj1, wi1 = min(g.ny, j1 + job.halo), min(g.nx, i1 + job.halo)
    z = np.asarray(_arr(job, "z")[wj0:wj1, wi0:wi1])
    mvw = np.asarray(_arr(job, "move")[wj0:wj1, wi0:wi1])
    if job.fast:
        # the accuracy check's random nodes shared between the windows by their size (the
        # untiled run's CHECK_NODES over the whole map; at least CHECK_MIN per window)
        check = max(CHECK_MIN, int(math.ceil(CHECK_NODES * z.size / (g.nx * g.ny))))
        dev, method = deviation_maps_fast(z, g.x0, g.y0, dx, job.design, hf,
                                          coarse_mm=job.coarse_mm, origin=(wj0, wi0),
                                          check_nodes=min(check, CHECK_NODES))
        info["method"] = method
        if dev is None:
            info["failed"] = True
            return None
    else:
        dev = deviation_maps(z, g.x0, g.y0, dx, job.design, hf, origin=(wj0, wi0))
        info["method"] = {"method": "exact"}
    del z
    sl = (slice(j0 - wj0, j1 - wj0), slice(i0 - wi0, i1 - wi0))
    # the box's own clamped nodes (the halo's belong to other tiles)
    nxw = dev.normal.shape[1]
    cj, ci = np.divmod(np.asarray(dev.clamped, np.int64), nxw)
    own = (cj >= sl[0].start) & (cj < sl[0].stop) & (ci >= sl[1].start) & (ci < sl[1].stop)
    dev.clamped = (cj[own] * nxw + ci[own]).astype(np.int64)
    info["clamped"] = fix_clamped(dev, tl["surface"], hf, g.x0, g.y0, dx, origin=(wj0, wi0))
    kind = job.moves["kind"]
    region_w = finished_region(dev.inside, mvw, kind, job.margin, dx)
    band_w = None
    if not (job.margin and job.margin > 0):
        band_w = steep_edge_band(dev.inside, dev.normal_z, mvw, kind, dx)
    creg = region_w[sl].astype(np.uint8)
    if band_w is not None:
        creg |= band_w[sl].astype(np.uint8) << 1
    del region_w, band_w
    return (np.ascontiguousarray(dev.normal[sl]), np.ascontiguousarray(dev.vertical[sl]),
            np.ascontiguousarray(dev.design_z[sl]), np.ascontiguousarray(mvw[sl]), creg)


def _partials(job, info, tl, j0, j1, i0, i1, N, V, DZ, MV, creg):
    """The partial results of tile (j0:j1, i0:i1) from its maps (module doc) into ``info``."""
    g = job.grid
    dx = g.dx
    INS = np.isfinite(DZ)
    REG = (creg & 1).astype(bool)
    BAND = (creg & 2).astype(bool)
    TOP_NODES, DEEP_NODES = _limits()
    nx = g.nx
    info["nodes"] = int(N.size)
    info["inside"] = int(INS.sum())
    KA = _kernels(N)
    if KA is not None:     # one row-parallel pass over both maps, as the untiled statistics
        rs = KA.row_stats(V, N)
        info["vstats"], info["nstats"] = _row_sums(rs[:, :5]), _row_sums(rs[:, 5:])
        info["vmax"] = _row_first(V, rs[:, 0], rs[:, 3], j0, i0, True)
        info["nmax"] = _row_first(N, rs[:, 5], rs[:, 8], j0, i0, True)
        nmin = _row_first(N, rs[:, 5], rs[:, 9], j0, i0, False)
    else:
        info["vstats"] = _sums(V)
        info["nstats"] = _sums(N)
        info["vmax"] = _first_ext(V, j0, i0, nx, True)
        info["nmax"] = _first_ext(N, j0, i0, nx, True)
        nmin = _first_ext(N, j0, i0, nx, False)
    if nmin is not None:
        jj, ii = nmin[1] - j0, nmin[2] - i0
        nmin = nmin + (float(DZ[jj, ii] + V[jj, ii]), int(MV[jj, ii]), float(V[jj, ii]))
    info["nmin"] = nmin
    if info["vmax"] is not None:
        info["vmax"] = info["vmax"] + (int(MV[info["vmax"][1] - j0, info["vmax"][2] - i0]),)
    if info["nmax"] is not None:
        info["nmax"] = info["nmax"] + (int(MV[info["nmax"][1] - j0, info["nmax"][2] - i0]),)
    # gouge cells and, per source line, the deepest of its cells
    with np.errstate(invalid="ignore"):
        mask = np.isfinite(N) & (N < -job.gouge_tol)
        neg = np.isfinite(N) & (N < 0)
    info["gouge_cells"] = int(mask.sum())
    lines = {}
    if info["gouge_cells"]:
        mc, dv = MV[mask], N[mask]
        ok = mc >= 0
        ln = np.asarray(job.moves["line"])[mc[ok]]
        order = np.lexsort((ln, dv[ok]))
        for L, d in zip(ln[order], dv[ok][order]):
            if int(L) not in lines:
                lines[int(L)] = float(d)
    info["gouge_lines"] = lines
    # the deepest nodes and the 1 mm block minima (the exact gouge's candidates)
    fl = np.flatnonzero(neg.reshape(-1))
    info["neg"] = int(fl.size)
    if fl.size > DEEP_NODES:
        fl = fl[np.argpartition(N.reshape(-1)[fl], DEEP_NODES - 1)[:DEEP_NODES]]
    tj, ti = np.divmod(fl, N.shape[1])
    info["deep"] = [(float(N[p, q]), (j0 + p) * nx + i0 + q, float(DZ[p, q] + V[p, q]))
                    for p, q in zip(tj, ti)]
    from sim.pipeline import GOUGE_BLOCK_MM
    bs = max(1, int(round(GOUGE_BLOCK_MM / dx)))
    blocks = []
    if fl.size:
        for by in range(j0 // bs, (j1 - 1) // bs + 1):
            for bx in range(i0 // bs, (i1 - 1) // bs + 1):
                r0, r1 = max(j0, by * bs) - j0, min(j1, (by + 1) * bs) - j0
                c0, c1 = max(i0, bx * bs) - i0, min(i1, (bx + 1) * bs) - i0
                sub = N[r0:r1, c0:c1]
                with np.errstate(invalid="ignore"):
                    m = np.fmin.reduce(sub, axis=None)
                if m < 0:
                    p, q = np.unravel_index(int(np.nanargmin(sub)), sub.shape)
                    blocks.append((by, bx, float(m), j0 + r0 + p, i0 + c0 + q,
                                   float(DZ[r0 + p, c0 + q] + V[r0 + p, c0 + q])))
    info["blocks"] = blocks
    # scallop: the region's sums, first maximum, largest values, the percentile sample
    if KA is not None:     # the region's scallop map and sums in one pass (as untiled)
        smap, _, rows, _ = KA.scallop_rows(N, REG, MV, np.ones(len(job.moves) + 1, bool))
        sv = smap[REG]
        info["reg"] = (int(rows[:, 0].sum()), float(rows[:, 1].sum()),
                       float(rows[:, 2].sum()))
        smax = _row_first(smap, rows[:, 0], rows[:, 3], j0, i0, True)
    else:
        smap = np.fmax(N, 0.0)
        np.copyto(smap, np.nan, where=~REG)
        sv = smap[REG]
        info["reg"] = (int(sv.size), float(sv.sum()), float(np.dot(sv, sv)))
        smax = _first_ext(smap, j0, i0, nx, True)
    if smax is not None:
        smax = smax + (int(MV[smax[1] - j0, smax[2] - i0]),)
    info["smax"] = smax
    top = sv if sv.size <= job.ktop else np.partition(sv, sv.size - job.ktop)[-job.ktop:]
    info["stop"] = np.sort(top)[::-1].copy()
    if job.hot_k:
        # the candidates of the crests' hot nodes (region nodes >= the global 99.9th
        # percentile, at most hot_k of them without ties): the tile's hot_k largest
        fi = np.flatnonzero(REG.reshape(-1))
        hv = smap.reshape(-1)[fi]
        full = fi.size > job.hot_k
        if full:
            k = np.argpartition(-hv, job.hot_k - 1)[:job.hot_k]
            fi, hv = fi[k], hv[k]
        hj, hi = np.divmod(fi, N.shape[1])
        info["hotc"] = (((j0 + hj) * nx + i0 + hi).astype(np.int64), hv.copy(), bool(full))
    info["sample"] = _sample(smap, j0, i0, nx, job.sample_step)
    # node candidates of the exact scallop: the tile's largest, with their machined points
    flat = smap.reshape(-1)
    with np.errstate(invalid="ignore"):
        cand = np.flatnonzero(flat >= 0)
    if cand.size > TOP_NODES:
        cand = cand[np.argpartition(-flat[cand], TOP_NODES - 1)[:TOP_NODES]]
    cj2, ci2 = np.divmod(cand, N.shape[1])
    info["top_nodes"] = (flat[cand].copy(), ((j0 + cj2) * nx + i0 + ci2).astype(np.int64),
                         (DZ[cj2, ci2] + V[cj2, ci2]).astype(float))
    # the steep edge's band: machined points and their distance to the design
    bj, bi = nonzero_2d(BAND)
    band = None
    if bj.size:
        x, y = g.x0 + (bi + i0) * dx, g.y0 + (bj + j0) * dx
        zb = np.asarray(tl["surface"].height(x, y)[0])
        Pb = np.stack([x, y, zb], axis=1)
        _, _, _, db, eb = tl["feet"].feet(Pb, k=2)
        okb = np.isfinite(db) & (db > 0) & ~eb
        band = (((bj + j0) * nx + bi + i0)[okb].astype(np.int64), Pb[okb], db[okb])
    info["band"] = band
    info["band_any"] = bool(bj.size)
    # the preview parts of the maps (images, the page, the mesh colours)
    k = job.preview_step
    pv = {}
    for name, arr in (("normal", N), ("vertical", V), ("design_z", DZ)):
        pv[name] = arr[(-j0) % k::k, (-i0) % k::k].copy()
    pv["creg"] = creg[(-j0) % k::k, (-i0) % k::k].copy()
    pv["gouge"] = mask[(-j0) % k::k, (-i0) % k::k].copy()
    info["preview"] = pv


def _sample(smap, j0, i0, nx, step):
    """The values of ``smap`` (a tile at (j0, i0) of a grid nx wide) at the global flat
    indices that are multiples of ``step`` (the untiled ``flat[::step]``), NaN dropped."""
    ny_t, nx_t = smap.shape
    if step <= 1:
        v = smap.reshape(-1)
        return v[~np.isnan(v)].copy()
    rows = np.arange(ny_t)
    f0 = (j0 + rows) * nx + i0                      # flat index of each row's first node
    first = (-f0) % step                            # offset of its first sampled node
    out = []
    for r in np.nonzero(first < nx_t)[0]:
        v = smap[r, first[r]::step]
        out.append(v[~np.isnan(v)])
    return np.concatenate(out) if out else np.zeros(0)


def tile_phase2(job, a, b, writer=None):
    """Phase 2 of tile (a, b): crest candidates above ``job.floor`` (module doc)."""
    from sim.analysis.scallop import crest_candidates, reconstruct_crests
    tl = _tools(job)
    hf = tl["hf"]
    g = job.grid
    e = max(1, job.every)
    (j0, j1, i0, i1), (wj0, wj1, wi0, wi1) = _window(job, a, b, align=e, lo_halo=0,
                                                      hi_halo=1)
    creg = np.asarray(_arr(job, "analysis/creg")[wj0:wj1, wi0:wi1])
    mv = np.asarray(_arr(job, "move")[wj0:wj1, wi0:wi1])
    region = (creg & 1).astype(bool)
    cr = creg.astype(bool)
    hot = None
    if e > 1 and job.hot is None:
        # more region nodes tie at the 99.9th percentile than a tile listed: the window's
        # normal map again (rare; the same values)
        nd = _box_maps(job, wj0, wj1, wi0, wi1, {})[0]
        with np.errstate(invalid="ignore"):
            hot = region & (np.fmax(nd, 0.0) >= job.p999)
    elif e > 1:
        hot = np.zeros(region.shape, bool)
        hj, hi = np.divmod(job.hot, g.nx)
        m = (hj >= wj0) & (hj < wj1) & (hi >= wi0) & (hi < wi1)
        hot[hj[m] - wj0, hi[m] - wi0] = True
    c = reconstruct_crests(mv, cr, g.x0, g.y0, g.dx, tl["geom"], every=e, hot=hot,
                           origin=(wj0, wi0), box=(j0 - wj0, j1 - wj0, i0 - wi0, i1 - wi0))
    out = {"a": a, "b": b, "crests": int(c.x.size), "inn": None, "out": None}
    if not c.x.size:
        return out
    inn, outside = crest_candidates(job.design, hf, tl["feet"], c, job.floor)
    out["inn"] = inn if inn[0] is not None else None
    out["out"] = outside if outside[0] is not None else None
    return out


# ---------------------------------------------------------------- combining the tiles

def _hot_nodes(parts, p999):
    """The crests' hot nodes (region nodes with a scallop value >= ``p999``) from the tiles'
    candidates, sorted flat indices; None when a tile's list may miss some (it was full and
    all its values reach ``p999``: ties at the percentile)."""
    out = []
    for p in parts:
        if p is None:
            continue
        idx, val, full = p
        with np.errstate(invalid="ignore"):
            if full and val.size and val.min() >= p999:
                return None
            out.append(idx[val >= p999])
    return np.sort(np.concatenate(out)) if out else np.zeros(0, np.int64)


def _merge_first(best, cand, largest):
    """The first (in C order) largest / smallest of two (value, j, i, ...) tuples."""
    if cand is None:
        return best
    if best is None:
        return cand
    if largest:
        better = cand[0] > best[0] or (cand[0] == best[0] and cand[1:3] < best[1:3])
    else:
        better = cand[0] < best[0] or (cand[0] == best[0] and cand[1:3] < best[1:3])
    return cand if better else best


def _stats_of(parts):
    """sim.analysis.deviation._stats from per-tile (count, sum, sum of squares, max, min)."""
    n = sum(p[0] for p in parts)
    if n == 0:
        return {"max_excess": None, "max_gouge": None, "mean": None, "rms": None}
    s1 = sum(p[1] for p in parts)
    s2 = sum(p[2] for p in parts)
    hi = max(p[3] for p in parts if p[0])
    lo = min(p[4] for p in parts if p[0])
    return {"max_excess": float(max(hi, 0.0)), "max_gouge": float(max(-lo, 0.0)),
            "mean": s1 / n, "rms": float(np.sqrt(s2 / n))}


def _percentiles(n, top, samp, qs):
    """sim.analysis.scallop._high_percentiles from the ``top`` largest values (descending,
    at least the n - floor((n - 1) q / 100) largest for every q) and the untiled sample."""
    qmin = min(qs)
    ranks = []
    for q in qs:
        pos = (n - 1) * (q / 100.0)
        r0 = int(np.floor(pos))
        ranks.append((r0, min(r0 + 1, n - 1), pos - r0))
    lo_rank = min(r[0] for r in ranks)

    def full():
        # np.percentile only reads the order statistics at the ranks asked (all in ``top``):
        # the smaller values are filled with the smallest kept one
        arr = np.concatenate([np.full(n - top.size, top[-1]), top[::-1]])
        return tuple(float(x) for x in np.percentile(arr, qs))
    if n < 200_000 or qmin < 90:
        return full()
    if samp.size > 1000:
        t = np.percentile(samp, max(0.0, qmin - 1.0))
        cnt = int(np.count_nonzero(top >= t))
        if cnt >= n - lo_rank:
            out = []
            for r0, r1, frac in ranks:
                lo, hi = top[n - 1 - r0], top[n - 1 - r1]
                out.append(float(lo + (hi - lo) * frac))
            return tuple(out)
    return full()


def _strided_preview(grid, k, parts, name, dtype, fill):
    from sim.tiling import strided_from_tiles
    return strided_from_tiles(grid, k, lambda a, b: parts[(a, b)][name], dtype, fill)


def analyse(res, dsg, moves, R_m, r_m, chord_tol, margin, gouge_tol, crests, trun, engine,
            analysis_nodes, coarse_mm, fast, memory=None, workers=None):
    """The tiled job's design analysis into ``res.report`` (the untiled keys and values;
    see module doc).  Returns False when the fast deviation path fails its check in a tile
    (the caller then runs the untiled analysis on the store), else True.  ``memory`` (GB)
    and ``workers`` bound the analysis tiles' size (:func:`analysis_side`)."""
    from sim import tilestore
    from sim.analysis.deviation import DeviationMaps, GougeResult
    from sim.analysis.extremes import REFINE_FLOOR, ExactExtremes
    from sim.analysis.scallop import ScallopResult, CREST_SPACING_MM
    from sim.pipeline import GOUGE_BLOCK_MM, GOUGE_BLOCKS, NORMAL_DEVIATION_NOTE, \
        settle_worst_gouge
    t_all = time.perf_counter()
    timing = {}
    TOP_NODES, DEEP_NODES = _limits()
    g = analysis_grid(trun.grid, analysis_side(memory, workers))
    dx = g.dx
    url = trun.out
    n_grid = g.nx * g.ny
    for w in getattr(dsg, "info", {}).get("warnings", []):
        res.report["warnings"].append(f"design: {w}")
    top = res.top if getattr(res, "top", None) is not None else \
        float(tilestore.open_group(url).attrs.get("top", 0.0))
    import hashlib
    key = hashlib.sha1(repr((url, time.time())).encode()).hexdigest()[:12]
    pstep = int(trun.step)          # the pyramid's coarsest level: the maps' previews too
    every = max(1, int(round(CREST_SPACING_MM / dx))) if crests else 1
    store_creg = bool(crests) or bool(margin and margin > 0)
    job = AnalysisJob(url, g, dsg, moves, np.asarray(R_m), np.asarray(r_m), float(top),
                      chord_tol, float(margin or 0.0), float(gouge_tol), bool(crests), fast,
                      coarse_mm, halo(dx, margin, fast, coarse_mm), pstep,
                      ktop=int(math.ceil(0.01 * n_grid)) + 2,
                      sample_step=max(1, n_grid // 200_000), key=key,
                      store_creg=store_creg,
                      hot_k=int(math.ceil(0.001 * n_grid)) + 2 if crests and every > 1 else 0)
    tl = _tools(job)    # the height field and the exact machined surface, once per process
    hf = tl["hf"]
    if not getattr(hf, "is_height_field", True):
        res.report["warnings"].append("design is not a height field everywhere over its "
                                      "footprint; deviation uses the top sheet")
    grp = tilestore.open_group(url, mode="r+")
    ag = grp.require_group("analysis")
    from sim.tilestore import _codecs
    # what the crests (and a --margin's region test) read back, chunked by analysis tile:
    # creg (bit 0 the finished region, bit 1 the steep edge's band)
    if job.store_creg:
        ag.create_array("creg", shape=(g.ny, g.nx), chunks=(g.ty, g.tx), dtype=np.uint8,
                        compressors=_codecs(), fill_value=0, overwrite=True)
    t0 = time.perf_counter()
    parts = {}
    P1 = []
    ktop = job.ktop
    topv = np.zeros(0)
    for info in engine.run(tile_analysis, job, g.tiles()):
        if info.get("failed"):
            return False
        parts[(info["a"], info["b"])] = info.pop("preview")
        st = info.pop("stop")
        topv = np.concatenate([topv, st])
        if topv.size > 2 * ktop:
            topv = np.partition(topv, topv.size - ktop)[-ktop:]
        P1.append(info)
    topv = np.sort(topv)[::-1][:ktop]
    timing["tiles"] = time.perf_counter() - t0
    timing["tiles_maps_sum"] = sum(p["maps_s"] for p in P1)
    timing["tiles_sum"] = sum(p["time_s"] for p in P1)
    n_fixed = sum(p["clamped"] for p in P1)
    method = {"method": "exact"}
    if fast:
        ms = [p["method"] for p in P1]
        n_exact = sum(m.get("exact_nodes", 0) for m in ms)
        if analysis_nodes and n_exact > analysis_nodes:
            return False
        chk = [m["interp_check"] for m in ms if "interp_check" in m]
        method = {"method": "interpolated", "coarse_step_mm": ms[0].get("coarse_step_mm"),
                  "exact_nodes": n_exact,
                  "interpolated_nodes": sum(m.get("interpolated_nodes", 0) for m in ms),
                  "kernel": ms[0].get("kernel")}
        if chk:
            method["interp_check"] = {
                "nodes": sum(c["nodes"] for c in chk),
                "max_height_error_mm": max(c["max_height_error_mm"] for c in chk),
                "max_normal_deviation_error_mm": max(c["max_normal_deviation_error_mm"]
                                                     for c in chk)}
    surface = tl["surface"]
    x0, y0, nx = g.x0, g.y0, g.nx
    line_of = np.asarray(moves["line"])

    def line(m):
        return int(line_of[m]) if m >= 0 else None

    region_ok = None
    if margin and margin > 0:
        creg_arr = ag["creg"]

        def region_ok(x, y):
            i = np.clip(np.rint((np.asarray(x) - x0) / dx).astype(np.int64), 0, g.nx - 1)
            j = np.clip(np.rint((np.asarray(y) - y0) / dx).astype(np.int64), 0, g.ny - 1)
            if i.size == 0:
                return np.zeros(0, bool)
            return (np.asarray(creg_arr.get_coordinate_selection((j, i))) & 1).astype(bool)
    ex = ExactExtremes(surface, dsg, hf, moves["kind"], dx, region_ok=region_ok)
    vstats = _stats_of([p["vstats"] for p in P1])
    nstats = _stats_of([p["nstats"] for p in P1])
    # gouges (sim.analysis.deviation.find_gouges)
    t1 = time.perf_counter()
    cells = sum(p["gouge_cells"] for p in P1)
    nmin = None
    for p in P1:
        nmin = _merge_first(nmin, p["nmin"], False)
    worst, lines = None, []
    if cells:
        v, j, i, zm, mv, vv = nmin
        worst = {"x": float(x0 + i * dx), "y": float(y0 + j * dx), "depth_mm": float(-v),
                 "line": line(mv), "move": mv, "vertical_depth_mm": float(-vv)}
        per = {}
        for p in P1:
            for L, d in p["gouge_lines"].items():
                per[L] = min(per.get(L, math.inf), d)
        seen = [worst["line"]] if worst["line"] is not None else []
        for L, _d in sorted(per.items(), key=lambda t: (t[1], t[0])):
            if L not in seen:
                seen.append(L)
                if len(seen) >= 50:
                    break
        lines = seen if per else []
    gmask = _strided_preview(g, pstep, parts, "gouge", bool, False)
    gouges = GougeResult(gmask, cells, float(gouge_tol), worst, lines)
    # the deepest gouge on the exact surface (sim.pipeline._exact_gouge)
    gx = None
    from sim.analysis.inpart import edge_gouge_candidates, with_edge
    edge = edge_gouge_candidates(hf, surface, x0, y0, dx)   # as the untiled analysis
    if (nmin is None or not nmin[0] < 0) and len(edge):
        gx = ex.best(*with_edge(np.zeros((0, 3)), np.zeros(0), edge), -1)
    if nmin is not None and nmin[0] < 0:
        lo = nmin[0]
        if -lo < REFINE_FLOOR:
            _, j, i, zm = nmin[:4]
            gx = ex.best(*with_edge(np.array([[x0 + i * dx, y0 + j * dx, zm]]),
                                    np.array([-lo]), edge), -1)
        else:
            deep = [d for p in P1 for d in p["deep"]]
            if sum(p["neg"] for p in P1) > DEEP_NODES:
                deep = sorted(deep, key=lambda d: (d[0], d[1]))[:DEEP_NODES]
            deep.sort(key=lambda d: d[1])
            b = max(1, int(round(GOUGE_BLOCK_MM / dx)))
            nby, nbx = -(-g.ny // b), -(-nx // b)
            bbest = {}
            for p in P1:
                for by, bx, m, j, i, zm in p["blocks"]:
                    bbest[(by, bx)] = _merge_first(bbest.get((by, bx)), (m, j, i, zm), False)
            bmin = np.full(nby * nbx, np.nan)
            for (by, bx), t in bbest.items():
                bmin[by * nbx + bx] = t[0]
            with np.errstate(invalid="ignore"):
                blocks = np.flatnonzero(bmin < 0)
            if blocks.size > GOUGE_BLOCKS:
                blocks = blocks[np.argpartition(bmin[blocks], GOUGE_BLOCKS - 1)[:GOUGE_BLOCKS]]
            rows = [bbest[divmod(int(bk), nbx)] for bk in blocks]
            cj = np.array([r[1] for r in rows] + [d[1] // nx for d in deep], np.int64)
            ci = np.array([r[2] for r in rows] + [d[1] % nx for d in deep], np.int64)
            zm = np.array([r[3] for r in rows] + [d[2] for d in deep], float)
            bound = np.array([np.inf] * len(rows) + [-d[0] for d in deep], float)
            P = np.stack([x0 + ci * dx, y0 + cj * dx, zm], axis=1)
            gx = ex.best(*with_edge(P, bound, edge), -1)
    if gx is not None and gx.value > 0:
        settle_worst_gouge(gx, surface, line_of, gouges, nstats, gouge_tol)
    timing["gouge"] = time.perf_counter() - t1
    # scallop (sim.analysis.scallop.analyse_scallop with the exact step)
    t1 = time.perf_counter()
    n_reg = sum(p["reg"][0] for p in P1)
    s1 = sum(p["reg"][1] for p in P1)
    s2 = sum(p["reg"][2] for p in P1)
    smax = None
    for p in P1:
        smax = _merge_first(smax, p["smax"], True)
    ncrest = ncand = 0
    if n_reg == 0:
        sc = ScallopResult(None, None, None, None, None, (), None, None, None, 0,
                           float(margin or 0.0), 0)
    else:
        node_max, jk, ik, mvk = smax
        samp = np.concatenate([p["sample"] for p in P1]) if P1 else np.zeros(0)
        p99, p999 = _percentiles(n_reg, topv, samp, (99.0, 99.9))
        vals = np.concatenate([p["top_nodes"][0] for p in P1])
        flat = np.concatenate([p["top_nodes"][1] for p in P1])
        zmap = np.concatenate([p["top_nodes"][2] for p in P1])
        keep = vals >= 0.5 * node_max if node_max > 0 else np.zeros(vals.size, bool)
        vals, flat, zmap = vals[keep], flat[keep], zmap[keep]
        if vals.size > TOP_NODES:
            o = np.lexsort((flat, -vals))[:TOP_NODES]
            vals, flat, zmap = vals[o], flat[o], zmap[o]
        o = np.argsort(flat, kind="stable")
        vals, flat, zmap = vals[o], flat[o], zmap[o]
        cj, ci = np.divmod(flat, nx)
        Pl = [np.stack([x0 + ci * dx, y0 + cj * dx, zmap], axis=1)]
        Bl = [vals]
        bands = [p["band"] for p in P1 if p["band"] is not None]
        if bands:
            bf = np.concatenate([t[0] for t in bands])
            o = np.argsort(bf, kind="stable")
            Pl.append(np.concatenate([t[1] for t in bands])[o])
            Bl.append(np.concatenate([t[2] for t in bands])[o])
        P = np.concatenate(Pl)
        B = np.concatenate(Bl)
        found = ex.evaluate(P, B, +1)
        floor = max([f[0] for f in found], default=0.0)
        ncand = int(P.shape[0])
        if crests:
            job.every, job.p999, job.floor = every, float(p999), float(floor)
            job.hot = _hot_nodes([p.get("hotc") for p in P1], p999) if every > 1 else None
            t2 = time.perf_counter()
            P2 = sorted(engine.run(tile_phase2, job, g.tiles()),
                        key=lambda r: (r["a"], r["b"]))
            timing["tiles_phase2"] = time.perf_counter() - t2
            ncrest = sum(r["crests"] for r in P2)
            Pc, Bc = [], []
            for part in ("inn", "out"):
                for r in P2:
                    if r[part] is not None and len(r[part][1]):
                        Pc.append(r[part][0])
                        Bc.append(r[part][1])
            if Pc:
                Pc = np.concatenate(Pc)
                ncand += int(Pc.shape[0])
                found = ex.evaluate(Pc, np.concatenate(Bc), +1, floor, found=found)
        ext = ex.refine(found, +1)
        if ext is None or not ext.value > 0:
            best, best_xy, best_moves = node_max, (float(x0 + ik * dx), float(y0 + jk * dx)), \
                (mvk,)
            ext = None
        else:
            best, best_xy, best_moves = ext.value, (ext.point[0], ext.point[1]), ext.moves
        sc = ScallopResult(None, None, best, best_xy, node_max, best_moves, s1 / n_reg,
                           float(np.sqrt(s2 / n_reg)), p99, ncrest, float(margin or 0.0), n_reg)
        sc.extreme = ext
        sc.candidates = ncand
    creg_pv = _strided_preview(g, pstep, parts, "creg", np.uint8, 0)
    nd_pv = _strided_preview(g, pstep, parts, "normal", np.float64, np.nan)
    sc.region = (creg_pv & 1).astype(bool)
    smap_pv = np.fmax(nd_pv, 0.0)
    np.copyto(smap_pv, np.nan, where=~sc.region)
    sc.map = smap_pv
    if nstats["max_excess"] is not None:
        nmax = None
        for p in P1:
            nmax = _merge_first(nmax, p["nmax"], True)
        if sc.max is not None and sc.max >= nstats["max_excess"]:
            nstats["max_excess"] = sc.max
            at = dict(sc.to_json()["max_at"] or {})
            at["lines"] = sorted({int(line_of[m]) for m in sc.max_moves if m >= 0})
            at["line"] = at["lines"][0] if at["lines"] else None
            nstats["max_excess_at"] = at
        elif nmax is not None:
            _, j, i, m = nmax
            nstats["max_excess_at"] = {"x": float(x0 + i * dx), "y": float(y0 + j * dx),
                                       "line": line(m),
                                       "where": "node (machined point; the thickness is its "
                                                "distance to the design)"}
    timing["scallop"] = time.perf_counter() - t1
    if vstats["max_excess"] is not None:
        vmax = None
        for p in P1:
            vmax = _merge_first(vmax, p["vmax"], True)
        _, j, i, m = vmax
        vstats["max_excess_at"] = {"x": float(x0 + i * dx), "y": float(y0 + j * dx),
                                   "line": line(m)}
    rep = res.report
    rep["deviation_mm"] = vstats
    rep["normal_deviation_mm"] = nstats
    sj = sc.to_json()
    sj["max_lines"] = sorted({int(line_of[m]) for m in sc.max_moves if m >= 0})
    rep["scallop_mm"] = sj
    rep["gouge"] = gouges.to_json()
    rep["analysis"] = {
        "stride": 1, "dx_mm": dx, "nodes": int(n_grid),
        "design_footprint_nodes": int(sum(p["inside"] for p in P1)),
        "note": "every node analysed" + (" (exact heights on a coarse lattice, cubic "
                                         "interpolation checked against exact Newton; exact "
                                         "Newton at seams/steep/edge nodes)"
                                         if method.get("method") == "interpolated" else ""),
        "design_heights": method,
        "normal_deviation": NORMAL_DEVIATION_NOTE,
        "clamped_nodes": int(n_fixed),
        "exact_evaluations": int(ex.evaluations),
        "scallop_candidates": int(ncand),
        "timing_s": {k: round(float(v), 4) for k, v in timing.items()},
    }
    rep["analysis"]["timing_s"]["total"] = round(time.perf_counter() - t_all, 4)
    # the maps kept for the images, the page and the mesh colours: every pstep-th node
    dz_pv = _strided_preview(g, pstep, parts, "design_z", np.float64, np.nan)
    v_pv = _strided_preview(g, pstep, parts, "vertical", np.float64, np.nan)
    res.dev = DeviationMaps(dz_pv, v_pv, nd_pv, np.isfinite(dz_pv),
                            np.full(dz_pv.shape, np.nan))
    res.scallop, res.gouges = sc, gouges
    res.analysis_stride = pstep
    return True
