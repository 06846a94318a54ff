"""Tiles of the stock grid and the segment index that tells each tile which segments reach it.

A :class:`TileGrid` cuts the global grid (``nx`` x ``ny`` nodes at ``(x0 + i dx, y0 + j dx)``)
into tiles of ``ty`` x ``tx`` nodes (the last row/column of tiles shorter); tile ``(a, b)``
covers rows ``a*ty ..`` and columns ``b*tx ..``, which is also the chunk ``(a, b)`` of the
Zarr arrays of a tiled job.

A :class:`SegmentIndex` is a bucket grid (the buckets are the tiles) over the segments' reach:
built once with NumPy, ``index.segments(a, b)`` is the ascending (program-order) array of the
segment numbers whose reach -- the xy points within the tool radius of the segment, with the
kernel's slack -- meets tile (a, b)'s node rectangle.  Candidates come from the reach's
bounding box and are then filtered by the exact xy distance between the segment and the
rectangle, so a long diagonal move does not visit the tiles its box covers but its reach does
not.

:func:`sweep_tile` sweeps one tile: its own nodes, the segments the index gives it, each
cutter run in program order, through :func:`kernels.sweep.sweep_segments` with the tile's
window origin, so its heights and provenance are bit for bit those of the untiled sweep.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# the bull-nose's Newton warm starts run along a row from the start of each chunk of the
# kernel's culling maxima (kernels.sweep.CHUNK nodes): a bull-nose tile is swept over its
# columns widened to that alignment (the kernel's CHUNK when larger), so the chains start where
# the untiled sweep starts them (tests/test_tiles.py fails if the kernel's chains change)
COL_ALIGN = 64


@dataclass(frozen=True)
class TileGrid:
    """The global grid and its tiling (node counts; mm origin and spacing)."""
    x0: float
    y0: float
    dx: float
    nx: int
    ny: int
    tx: int
    ty: int

    @property
    def ntx(self) -> int:
        return -(-self.nx // self.tx)

    @property
    def nty(self) -> int:
        return -(-self.ny // self.ty)

    @property
    def count(self) -> int:
        return self.ntx * self.nty

    def bounds(self, a: int, b: int):
        """(j0, j1, i0, i1): node rows j0..j1-1 and columns i0..i1-1 of tile (a, b)."""
        j0, i0 = a * self.ty, b * self.tx
        return j0, min(j0 + self.ty, self.ny), i0, min(i0 + self.tx, self.nx)

    def tiles(self):
        """Every tile (a, b), row by row."""
        return [(a, b) for a in range(self.nty) for b in range(self.ntx)]


def tile_grid(x0, y0, dx, nx, ny, tile) -> TileGrid:
    """``tile``: N (N x N nodes), or (ty, tx)."""
    if isinstance(tile, (tuple, list)):
        ty, tx = int(tile[0]), int(tile[1])
    else:
        ty = tx = int(tile)
    if ty < 1 or tx < 1:
        raise ValueError("tile size must be at least 1 node")
    return TileGrid(float(x0), float(y0), float(dx), int(nx), int(ny), min(tx, nx), min(ty, ny))


def _seg_rect_dist2(p, q, lo, hi):
    """Squared xy distance between segments p-q (M, 2) and axis-aligned rectangles [lo, hi]
    (M, 2), element-wise (0 where they meet)."""
    def pt_rect(x):
        d = np.maximum(np.maximum(lo - x, x - hi), 0.0)
        return (d * d).sum(1)

    def pt_seg(c):
        v = q - p
        L2 = (v * v).sum(1)
        t = np.where(L2 > 0, ((c - p) * v).sum(1) / np.where(L2 > 0, L2, 1.0), 0.0)
        t = np.clip(t, 0.0, 1.0)
        w = p + t[:, None] * v - c
        return (w * w).sum(1)

    d = np.minimum(pt_rect(p), pt_rect(q))
    for cx, cy in ((0, 0), (0, 1), (1, 0), (1, 1)):
        c = np.stack([np.where(cx, hi[:, 0], lo[:, 0]), np.where(cy, hi[:, 1], lo[:, 1])], 1)
        d = np.minimum(d, pt_seg(c))
    # a segment crossing the rectangle has both ends outside it and no corner near it: test
    # the crossing of the rectangle's diagonals' box directly (Liang-Barsky clipping)
    v = q - p
    t0 = np.zeros(len(p))
    t1 = np.ones(len(p))
    ok = np.ones(len(p), bool)
    for k in range(2):
        with np.errstate(divide="ignore", invalid="ignore"):
            ta = (lo[:, k] - p[:, k]) / v[:, k]
            tb = (hi[:, k] - p[:, k]) / v[:, k]
        par = v[:, k] == 0
        inside_k = (p[:, k] >= lo[:, k]) & (p[:, k] <= hi[:, k])
        ok &= ~par | inside_k
        tmin = np.where(par, -np.inf, np.minimum(ta, tb))
        tmax = np.where(par, np.inf, np.maximum(ta, tb))
        t0 = np.maximum(t0, tmin)
        t1 = np.minimum(t1, tmax)
    d[ok & (t0 <= t1)] = 0.0
    return d


class SegmentIndex:
    """Per tile, the segments (indices into ``segs``) whose reach meets it, ascending.

    ``segs`` (N, 2, 3) tool-tip mm, ``reach`` (N,) the tool radius per segment (mm),
    ``sel`` the segment indices to index (program order; default all).
    """

    def __init__(self, grid: TileGrid, segs, reach, sel=None):
        self.grid = grid
        segs = np.asarray(segs, float).reshape(-1, 2, 3)
        sel = np.arange(len(segs)) if sel is None else np.asarray(sel, np.int64)
        g = grid
        p = segs[sel, 0, :2]
        q = segs[sel, 1, :2]
        R = np.asarray(reach, float).reshape(-1)[sel]
        # slack: the kernel's reach test (d^2 <= R^2 (1 + 1e-6) at most) and its row/column
        # rounding (1e-3 node), generously
        Rs = R * (1 + 1e-5) + 0.01 * g.dx
        ok = np.isfinite(p).all(1) & np.isfinite(q).all(1) & np.isfinite(R)
        lo = np.minimum(p, q) - Rs[:, None]
        hi = np.maximum(p, q) + Rs[:, None]
        # node index boxes -> tile index boxes (clipped to the grid)
        with np.errstate(invalid="ignore"):
            ilo = np.floor((lo[:, 0] - g.x0) / g.dx)
            ihi = np.ceil((hi[:, 0] - g.x0) / g.dx)
            jlo = np.floor((lo[:, 1] - g.y0) / g.dx)
            jhi = np.ceil((hi[:, 1] - g.y0) / g.dx)
        ok &= (ihi >= 0) & (ilo <= g.nx - 1) & (jhi >= 0) & (jlo <= g.ny - 1)
        sel, p, q, Rs = sel[ok], p[ok], q[ok], Rs[ok]
        bx0 = (np.clip(ilo[ok], 0, g.nx - 1) // g.tx).astype(np.int64)
        bx1 = (np.clip(ihi[ok], 0, g.nx - 1) // g.tx).astype(np.int64)
        by0 = (np.clip(jlo[ok], 0, g.ny - 1) // g.ty).astype(np.int64)
        by1 = (np.clip(jhi[ok], 0, g.ny - 1) // g.ty).astype(np.int64)
        nbx = bx1 - bx0 + 1
        cnt = nbx * (by1 - by0 + 1)
        rep = np.repeat(np.arange(len(sel)), cnt)
        k = np.arange(int(cnt.sum())) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        ty_ = by0[rep] + k // nbx[rep]
        tx_ = bx0[rep] + k % nbx[rep]
        # exact test: the xy distance between the segment and the tile's node rectangle
        keep = np.ones(len(rep), bool)
        multi = cnt[rep] > 1
        if multi.any():
            m = np.flatnonzero(multi)
            rlo = np.stack([g.x0 + tx_[m] * g.tx * g.dx, g.y0 + ty_[m] * g.ty * g.dx], 1)
            rhi = np.stack([g.x0 + (np.minimum((tx_[m] + 1) * g.tx, g.nx) - 1) * g.dx,
                            g.y0 + (np.minimum((ty_[m] + 1) * g.ty, g.ny) - 1) * g.dx], 1)
            d2 = _seg_rect_dist2(p[rep[m]], q[rep[m]], rlo, rhi)
            keep[m] = d2 <= Rs[rep[m]] ** 2
        rep, ty_, tx_ = rep[keep], ty_[keep], tx_[keep]
        bucket = ty_ * g.ntx + tx_
        order = np.lexsort((rep, bucket))            # by tile, then program order
        self.seg = sel[rep[order]]
        self.ptr = np.zeros(g.count + 1, np.int64)
        np.add.at(self.ptr, bucket + 1, 1)
        self.ptr = np.cumsum(self.ptr)

    def segments(self, a: int, b: int) -> np.ndarray:
        t = a * self.grid.ntx + b
        return self.seg[self.ptr[t]:self.ptr[t + 1]]

    @property
    def visits(self) -> int:
        """Segment-tile pairs in the index (the segment.tile visits of a tiled sweep)."""
        return int(len(self.seg))


@dataclass
class TileResult:
    """What a tile's sweep returns besides its maps (small): node evaluations, per segment
    that removed material its largest depth (``removed``: {segment: mm}), timings."""
    a: int
    b: int
    evals: int
    segments: int
    removed: dict
    sweep_s: float


def sweep_tile(grid: TileGrid, a: int, b: int, z, move, segs, seg_move, seg_tool, cutters,
               idx, bottom=-math.inf, arch="cpu", removed_tol=0.0, track=None,
               numpy_sweep=False) -> TileResult:
    """Sweep tile (a, b): ``z``/``move`` its maps (rows j0..j1, columns i0..i1 of the global
    grid, modified in place); ``idx`` the segment indices reaching it (program order).
    ``track``: optional bool per segment, the segments whose removed depth is reported (the
    rapids; default all).  ``numpy_sweep``: a small job's tiles are swept by the NumPy
    reference, as the untiled job is (:func:`sim.simulation.numpy_sweep`)."""
    import time
    t0 = time.perf_counter()
    idx = np.asarray(idx, np.int64)
    evals = 0
    removed = {}
    if len(idx):
        tl = seg_tool[idx]
        cuts = np.flatnonzero(np.diff(tl)) + 1
        for part in np.split(idx, cuts):
            c = cutters[int(seg_tool[part[0]])]
            rem, n = (_sweep_part_numpy if numpy_sweep else _sweep_part_kernel)(
                grid, a, b, z, move, segs[part], seg_move[part].astype(np.int32), c, arch,
                None if track is None else track[part])
            evals += n
            hit = rem > removed_tol
            if track is not None:
                hit &= track[part]
            for s in np.flatnonzero(hit):
                k = int(part[s])
                removed[k] = max(removed.get(k, 0.0), float(rem[s]))
    if math.isfinite(bottom):
        np.maximum(z, z.dtype.type(bottom), out=z)
    return TileResult(a, b, int(evals), int(len(idx)), removed, time.perf_counter() - t0)


def _sweep_part_kernel(grid, a, b, z, move, segs, seg_move, c, arch, exact):
    """One cutter's segments through tile (a, b) by :mod:`kernels.sweep`: (removed depth per
    segment, node evaluations)."""
    from kernels import sweep as K
    j0, j1, i0, i1 = grid.bounds(a, b)
    # a bull-nose is swept over the columns widened to COL_ALIGN (see above)
    w0, w1 = i0, i1
    if 0 < c.corner < c.radius:
        al = max(COL_ALIGN, int(getattr(K, "CHUNK", COL_ALIGN)))
        w0 = (i0 // al) * al
        w1 = min(-(-i1 // al) * al, grid.nx)
    if (w0, w1) == (i0, i1):
        zt, mt = z, move
    else:
        zt = np.empty((j1 - j0, w1 - w0), z.dtype)
        mt = np.full(zt.shape, -1, np.int32)
        zt[:, i0 - w0:i1 - w0] = z
        mt[:, i0 - w0:i1 - w0] = move
        # the widened columns lie below everything: nothing lowers them (no removed
        # depth, no provenance) and they do not raise the kernel's chunk maxima
        zt[:, :i0 - w0] = -1e30
        zt[:, i1 - w0:] = -1e30
    rem = np.zeros(len(segs), z.dtype)
    K.sweep_segments(zt, mt, grid.x0, grid.y0, grid.dx, segs, seg_move, c.radius, c.corner,
                     arch=arch, removed=rem, origin=(j0, w0), removed_exact=exact)
    if zt is not z:
        z[...] = zt[:, i0 - w0:i1 - w0]
        move[...] = mt[:, i0 - w0:i1 - w0]
    return rem, K.last_stats().get("evals", 0)


def _sweep_part_numpy(grid, a, b, z, move, segs, seg_move, c, arch, exact):
    """The same by :func:`kernels.reference.sweep_segments_numpy`, the tile as a window of the
    whole grid (its values bit for bit the untiled NumPy sweep's)."""
    from kernels.reference import sweep_segments_numpy
    j0, _, i0, _ = grid.bounds(a, b)
    rem = np.zeros(len(segs))
    n = sweep_segments_numpy(z, move, grid.x0, grid.y0, grid.dx, segs, seg_move, c.radius,
                             c.corner, removed=rem, origin=(j0, i0))
    return rem, n


__all__ = ["TileGrid", "tile_grid", "SegmentIndex", "TileResult", "sweep_tile", "COL_ALIGN"]
