"""Deviation of a machined height map from a Bezier design (DESIGN.md sign convention).

deviation = machined - design; positive is material left (excess, scallop), negative a gouge.

* **Vertical** deviation at node ``(x, y)``: ``z_machined - z_design(x, y)``, the design height
  coming from :class:`cam.design.heightfield.HeightField` (exact, Newton on the patch, not a
  tessellation).
* **Normal** deviation: the signed Euclidean distance from the machined point
  ``P = (x, y, z_machined)`` to the design surface, positive on the tool (+Z normal) side.
  It is computed by Newton's method on the closest-point conditions
  ``(S(u, w) - P) . S_u = (S(u, w) - P) . S_w = 0`` on the patch under ``P``, started at the
  vertical foot ``(u, w)`` that the height field returns.  Newton converges quadratically from
  there (the foot is within ``|v|`` of the closest point); we iterate until the parameter step
  is below 1e-12 (at most ``iters`` steps), which makes the distance exact to about 1e-9 mm.
  Where the closest point would leave the foot's patch the parameters are clamped to the patch
  edge; on a B-rep face's span grid the solve goes on across the edge on the neighbouring
  patch (:func:`_across_seams`).  The nodes whose foot stays clamped (the design's boundary,
  seams between patches that are not neighbours on one face's grid) are flagged; their
  value is then the thickness along the normal (:func:`sim.analysis.extremes.fix_clamped`).

Gouges are nodes whose normal deviation is below ``-tolerance``; the worst gouge names the move
(provenance map) and its 1-based source line.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cam.arrays import nonzero_2d

CHUNK = 1 << 20  # nodes per vectorised batch (bounds temporary memory to ~1 GB)


@dataclass
class DeviationMaps:
    """Node maps (ny, nx); NaN outside the design footprint.  ``design_z`` is an array, or
    (the fast path's) a :class:`DesignHeights`, which indexes like one."""

    design_z: np.ndarray
    vertical: np.ndarray
    normal: np.ndarray
    inside: np.ndarray          # bool: node inside the design footprint
    # z component of the design normal at the vertical foot; float32 on the fast path
    # (deviation_maps_fast: only the steep-wall test reads it, and half a map less memory)
    normal_z: np.ndarray
    timing_s: dict = field(default_factory=dict)
    # flat indices of nodes whose closest point ended clamped on a patch edge: their ``normal``
    # value is a distance to that edge, not a thickness along a normal, until
    # :func:`sim.analysis.extremes.fix_clamped` replaces it with the thickness at the node's design point
    clamped: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))


class DesignHeights:
    """The design's height at the nodes of a map, z - v (mm; NaN where the vertical deviation
    v is, outside the footprint), computed for the nodes asked for from the machined heights
    ``z`` and ``v``: the fast path keeps no map of it (one 8-byte map fewer to fill and fault
    in).  It is the height the path computed there (v = z - height) up to the rounding of
    that subtraction: the same double where z and the height are within a factor 2 of each
    other (Sterbenz), else within an ulp of the larger.  Indexes as an array (``[j, i]``,
    slices, index arrays, masks: float64 values); ``numpy.asarray`` gives the whole map, and
    the other array attributes are the whole map's."""

    __slots__ = ("z", "v")

    def __init__(self, z, v):
        self.z, self.v = z, v

    shape = property(lambda self: self.v.shape)
    ndim = property(lambda self: self.v.ndim)
    size = property(lambda self: self.v.size)
    dtype = np.dtype(np.float64)

    def __len__(self):
        return len(self.v)

    def __getitem__(self, key):
        return np.asarray(self.z[key], np.float64) - self.v[key]

    def __array__(self, dtype=None, copy=None):
        a = np.asarray(self.z, np.float64) - self.v
        return a if dtype is None else a.astype(dtype, copy=False)

    def __getattr__(self, name):
        # anything else an array has (``.max()``, ``.T``, ...): the whole map's
        if name.startswith("__"):
            raise AttributeError(name)
        return getattr(np.asarray(self), name)


def _patches(design):
    return list(design.patches)


def closest_point_distance(design, patch_idx, u, w, px, py, pz, iters: int = 12,
                           tol: float = 1e-9, vsign=None, return_foot: bool = False,
                           use_kernel: bool = True, seams: bool = False):
    """Signed distance from points P to the design, Newton from parameters ``(u, w)``.

    ``patch_idx`` gives the patch of each start point (>= 0).  Returns ``(d, nz)``: the signed
    distance (positive on the +Z side of the surface) and the z component of the unit normal at
    the closest point.  Gauss-Newton steps (first derivatives only; linear convergence with
    rate ~ |d| * curvature, i.e. a few steps for finishing deviations) are used first, then
    full Newton (second derivatives) for the points that have not converged.
    ``vsign``: optional vertical deviation ``v`` of each point: the result then has the sign of
    ``v`` and ``|d| <= |v|`` (exact for a height field; decides the side at vertical walls and
    corners and bounds the local Newton result far from the surface).
    ``return_foot``: also return the foot's parameters ``(u, w)`` and whether Newton ended
    clamped on a patch edge (there the distance is to the edge, not along a normal).
    ``use_kernel``: the iteration runs in :mod:`kernels.patch` (the same steps per point, in
    parallel) for batches that pay a launch (:meth:`cam.design.patch_batch.PatchBatch.kernel_ok`);
    False: in NumPy always (the reference).
    ``seams``: a closest point clamped on an edge between two patches of one face's span grid
    (trimmed B-rep designs) is solved again across it (:func:`_across_seams`); the returned
    foot ``(u, w)`` is then on that neighbour, so callers that need the foot's patch leave it
    False.
    """
    patch_idx = np.asarray(patch_idx)
    if getattr(design, "signed_distance", None) is not None:
        return _mesh_distance(design, patch_idx, px, py, pz, vsign, return_foot)
    d = np.full(px.shape, np.nan)
    nz_out = np.full(px.shape, np.nan)
    fu = np.full(px.shape, np.nan)
    fw = np.full(px.shape, np.nan)
    fedge = np.zeros(px.shape, bool)
    # every patch at once: the points sorted by patch, each evaluated on its own patch
    # (cam.design.patch_batch; the same arithmetic per point as a patch-by-patch loop)
    from cam.design.patch_batch import patch_batch
    sel = np.nonzero(patch_idx >= 0)[0]
    sel = sel[np.argsort(patch_idx[sel], kind="stable")]
    if sel.size:
        pk = patch_idx[sel].astype(np.int64)
        batch = {1: patch_batch(design, 1), 2: patch_batch(design, 2)}
        uu = np.clip(np.asarray(u, float)[sel].copy(), 0.0, 1.0)
        ww = np.clip(np.asarray(w, float)[sel].copy(), 0.0, 1.0)
        P = np.stack([px[sel], py[sel], pz[sel]], axis=-1)
        uu, ww, S, Su, Sw = _closest_solve(batch, pk, uu, ww, P, iters, tol, use_kernel)
        nbr = getattr(design, "patch_neighbours", None) if seams else None
        if nbr is not None:
            pk, uu, ww, S, Su, Sw = _across_seams(nbr(), getattr(design, "inside_trim", None),
                                                  batch, pk, uu, ww, S, Su, Sw, P, iters,
                                                  tol, use_kernel)
        n = np.cross(Su, Sw)
        nn = np.linalg.norm(n, axis=-1, keepdims=True)
        n = n / np.where(nn > 0, nn, 1.0)
        n = np.where(n[:, 2:3] < 0, -n, n)
        r = P - S
        # projection on the normal: at a foot off the closest point by a distance e the error
        # is ~ curvature * e^2 (< 1e-12 mm for the parameter tolerance used), whereas |P - S|
        # would err by e^2 / (2 |d|) for tiny |d|.  On a clamped patch edge the closest point
        # is not along the normal: there the Euclidean distance with the projection's sign.
        s = np.einsum("ij,ij->i", r, n)
        edge = (uu <= 0) | (uu >= 1) | (ww <= 0) | (ww >= 1)
        dist = np.linalg.norm(r, axis=-1)
        sgn = np.where(s >= 0, 1.0, -1.0)
        dk = np.where(edge, sgn * dist, s)
        if vsign is not None:
            # over a height field a point above the surface is on its + side and no farther
            # from it than from its vertical foot: sign(d) = sign(v), |d| <= |v|.  This also
            # bounds the (local) Newton result for points far from the surface (uncut stock).
            vs = np.asarray(vsign, float)[sel]
            dk = np.where(vs != 0, np.sign(vs) * np.minimum(np.abs(dk), np.abs(vs)), dk)
        d[sel] = dk
        nz_out[sel] = n[:, 2]
        fu[sel], fw[sel], fedge[sel] = uu, ww, edge
    if return_foot:
        return d, nz_out, fu, fw, fedge
    return d, nz_out


def _closest_solve(batch, pk, uu, ww, P, iters, tol, use_kernel):
    """The closest-point iteration of :func:`closest_point_distance` on each point's patch
    ``pk`` from ``(uu, ww)`` (clipped to the patch): (u, w, S, Su, Sw) at the end."""
    if use_kernel and batch[1].kernel_ok(pk.size):
        return batch[1].closest(pk, P[:, 0], P[:, 1], P[:, 2], uu, ww, iters, tol)
    active = np.ones(pk.size, bool)
    for it in range(iters):
        idx = np.nonzero(active)[0]
        if idx.size == 0:
            break
        full = it >= 4          # Gauss-Newton first, Newton for the stragglers
        sd = batch[2 if full else 1].evaluate(pk[idx], uu[idx], ww[idx])
        r = sd.S - P[idx]
        gu = np.einsum("ij,ij->i", r, sd.Su)
        gw = np.einsum("ij,ij->i", r, sd.Sw)
        huu = np.einsum("ij,ij->i", sd.Su, sd.Su)
        huw = np.einsum("ij,ij->i", sd.Su, sd.Sw)
        hww = np.einsum("ij,ij->i", sd.Sw, sd.Sw)
        if full:
            huu = huu + np.einsum("ij,ij->i", r, sd.Suu)
            huw = huw + np.einsum("ij,ij->i", r, sd.Suw)
            hww = hww + np.einsum("ij,ij->i", r, sd.Sww)
        det = huu * hww - huw * huw
        ok = np.abs(det) > 1e-30
        det = np.where(ok, det, 1.0)
        du = np.where(ok, -(hww * gu - huw * gw) / det, 0.0)
        dw = np.where(ok, -(-huw * gu + huu * gw) / det, 0.0)
        nu = np.clip(uu[idx] + du, 0.0, 1.0)
        nw = np.clip(ww[idx] + dw, 0.0, 1.0)
        step = np.abs(nu - uu[idx]) + np.abs(nw - ww[idx])
        uu[idx], ww[idx] = nu, nw
        active[idx[step < tol]] = False
    sd = batch[1].evaluate(pk, uu, ww)
    return uu, ww, sd.S, sd.Su, sd.Sw


#: how many patch edges a closest point may cross (:func:`_across_seams`)
SEAM_HOPS = 2


def _across_seams(nb, trim, batch, pk, uu, ww, S, Su, Sw, P, iters, tol, use_kernel):
    """Closest points that ended clamped on an edge between two patches of one face's span
    grid (``nb``: :meth:`cam.design.trimmed.TrimmedDesign.patch_neighbours`) solved again
    on the patch across it, from the same point of the edge; the neighbour's foot is taken
    where it is nearer to P and on its trimmed face (``trim``: the design's ``inside_trim``)
    (up to ``SEAM_HOPS`` edges, e.g. at a corner)."""
    pk, uu, ww = pk.copy(), uu.copy(), ww.copy()
    S, Su, Sw = S.copy(), Su.copy(), Sw.copy()
    for _ in range(SEAM_HOPS):
        side = np.select([uu <= 0, uu >= 1, ww <= 0, ww >= 1], [0, 1, 2, 3], -1)
        e = np.flatnonzero(side >= 0)
        if e.size == 0:
            break
        k2 = nb[pk[e], side[e]]
        m = k2 >= 0
        e, k2, sd = e[m], k2[m], side[e][m]
        if e.size == 0:
            break
        o = np.argsort(k2, kind="stable")
        e, k2, sd = e[o], k2[o], sd[o]
        u2 = np.where(sd == 0, 1.0, np.where(sd == 1, 0.0, uu[e]))
        w2 = np.where(sd == 2, 1.0, np.where(sd == 3, 0.0, ww[e]))
        u2, w2, S2, Su2, Sw2 = _closest_solve(batch, k2, u2, w2, P[e], iters, tol, use_kernel)
        better = (np.linalg.norm(P[e] - S2, axis=-1) < np.linalg.norm(P[e] - S[e], axis=-1))
        if trim is not None and better.any():     # a foot in a hole is no foot
            i = np.flatnonzero(better)
            better[i] = trim(k2[i], u2[i], w2[i])
        if not better.any():
            break
        b, e = np.flatnonzero(better), e[better]
        pk[e], uu[e], ww[e] = k2[b], u2[b], w2[b]
        S[e], Su[e], Sw[e] = S2[b], Su2[b], Sw2[b]
    return pk, uu, ww, S, Su, Sw


def _mesh_distance(design, patch_idx, px, py, pz, vsign, return_foot):
    """closest_point_distance for a mesh design: the exact closest point on the mesh
    (open3d), signed by the facet's +Z side (or by ``vsign``)."""
    px, py, pz = (np.asarray(a, float).ravel() for a in (px, py, pz))
    ok = np.asarray(patch_idx).ravel() >= 0
    d = np.full(px.shape, np.nan)
    nz = np.full(px.shape, np.nan)
    fu = np.full(px.shape, np.nan)
    fw = np.full(px.shape, np.nan)
    if ok.any():
        P = np.stack([px[ok], py[ok], pz[ok]], 1)
        vs = None if vsign is None else np.asarray(vsign, float).ravel()[ok]
        dd, C, fn = design.signed_distance(P, vs)
        p = design.patches[0]
        d[ok], nz[ok] = dd, fn[:, 2]
        fu[ok], fw[ok] = (C[:, 0] - p.x0) / p.lx, (C[:, 1] - p.y0) / p.ly
    if return_foot:
        return d, nz, fu, fw, np.zeros(px.shape, bool)
    return d, nz


def deviation_maps(z, x0, y0, dx, design, heightfield=None, normal: bool = True,
                   iters: int = 12, origin=(0, 0)) -> DeviationMaps:
    """Vertical and normal deviation of height map ``z`` (ny, nx) from ``design``.

    ``origin`` (j0, i0): ``z`` is the window of a larger grid (origin ``x0, y0``) that starts
    at node (j0, i0); node coordinates are computed as on the whole grid (a tile's values are
    bit for bit the whole map's)."""
    import time

    if heightfield is None:
        from cam.design.heightfield import make_height_field
        heightfield = make_height_field(design)
    t0 = time.perf_counter()
    z = np.asarray(z)
    ny, nx = z.shape
    xs = x0 + dx * np.arange(origin[1], origin[1] + nx)
    ys = y0 + dx * np.arange(origin[0], origin[0] + ny)
    design_z = np.full((ny, nx), np.nan)
    vert = np.full((ny, nx), np.nan)
    nrm = np.full((ny, nx), np.nan)
    nz_map = np.full((ny, nx), np.nan)
    inside = np.zeros((ny, nx), bool)
    rows = max(1, CHUNK // max(nx, 1))
    t_query = t_newton = 0.0
    clamped = []
    for j0 in range(0, ny, rows):
        j1 = min(ny, j0 + rows)
        X, Y = np.meshgrid(xs, ys[j0:j1])
        ta = time.perf_counter()
        q = heightfield.query(X.ravel(), Y.ravel())
        tb = time.perf_counter()
        t_query += tb - ta
        ins = np.asarray(q.inside, bool).reshape(X.shape)
        zd = np.where(ins, np.asarray(q.z, float).reshape(X.shape), np.nan)
        zm = z[j0:j1].astype(float)
        v = zm - zd
        design_z[j0:j1] = zd
        vert[j0:j1] = v
        inside[j0:j1] = ins
        qn = np.asarray(q.normal, float).reshape(X.shape + (3,))
        nz_map[j0:j1] = np.where(ins, qn[..., 2], np.nan)
        if normal:
            fi = np.nonzero(ins.ravel())[0]
            if fi.size:
                dd, _, _, _, edge = closest_point_distance(
                    design, np.asarray(q.patch).ravel()[fi], np.asarray(q.u).ravel()[fi],
                    np.asarray(q.w).ravel()[fi], X.ravel()[fi], Y.ravel()[fi],
                    zm.ravel()[fi], iters=iters, vsign=v.ravel()[fi], return_foot=True,
                    seams=True)
                clamped.append(j0 * nx + fi[edge])
                blk = np.full(X.size, np.nan)
                blk[fi] = dd
                nrm[j0:j1] = blk.reshape(X.shape)
        else:
            nrm[j0:j1] = v * nz_map[j0:j1]
        t_newton += time.perf_counter() - tb
    return DeviationMaps(design_z, vert, nrm, inside, nz_map,
                         timing_s={"design_query": t_query, "normal": t_newton,
                                   "total": time.perf_counter() - t0},
                         clamped=(np.concatenate(clamped).astype(np.int64) if clamped
                                  else np.zeros(0, np.int64)))


def _signed_distance_query(design, heightfield, x, y, z, iters: int = 12, edge_out=None,
                           query=None):
    """(signed normal deviation, inside mask, height query) at points (x, y, z), raveled;
    ``edge_out`` (bool array of the points' size): set where the closest point is clamped;
    ``query``: the height query of these points when already made (every point's query is
    its own: the same values as querying them here)."""
    x = np.asarray(x, float).ravel()
    y = np.asarray(y, float).ravel()
    z = np.asarray(z, float).ravel()
    q = heightfield.query(x, y) if query is None else query
    ins = np.asarray(q.inside, bool).ravel()
    out = np.full(x.shape, np.nan)
    fi = np.nonzero(ins)[0]
    if fi.size:
        d, _, _, _, edge = closest_point_distance(
            design, np.asarray(q.patch).ravel()[fi], np.asarray(q.u).ravel()[fi],
            np.asarray(q.w).ravel()[fi], x[fi], y[fi], z[fi], iters=iters,
            vsign=z[fi] - np.asarray(q.z, float).ravel()[fi], return_foot=True, seams=True)
        out[fi] = d
        if edge_out is not None:
            edge_out[fi] = edge
    return out, ins, q


def signed_distance_points(design, heightfield, x, y, z, iters: int = 12, query=None):
    """Signed normal deviation of arbitrary points (x, y, z): NaN outside the footprint.
    ``query``: their :class:`cam.design.heightfield.HeightQuery` (raveled), when known."""
    out, ins, q = _signed_distance_query(design, heightfield, x, y, z, iters, query=query)
    return out, np.where(ins, np.asarray(q.z, float).ravel(), np.nan)


def nan_argext(a, largest: bool = True):
    """Flat index of the first largest (or smallest) non-NaN value of ``a`` in C order, or
    None if all are NaN; in row blocks of ~1M values (no map-sized temporaries)."""
    a = np.asarray(a)
    b2 = a.reshape(a.shape[0], -1) if a.ndim > 1 else a.reshape(1, -1)
    rows = max(1, (1 << 20) // max(b2.shape[1], 1))
    best = None
    bval = None
    for j0 in range(0, b2.shape[0], rows):
        b = b2[j0:j0 + rows]
        red = np.fmax.reduce(b, axis=None) if largest else np.fmin.reduce(b, axis=None)
        if np.isnan(red):
            continue
        if bval is None or (red > bval if largest else red < bval):
            k = int(np.nanargmax(b) if largest else np.nanargmin(b))
            best = j0 * b2.shape[1] + k
            bval = red
    return best


def _stats(a: np.ndarray) -> dict:
    """Statistics of the finite values, in row blocks of ~1M values (no map-sized copies)."""
    a = np.asarray(a)
    if a.ndim != 2:
        a = a.reshape(1, -1)
    rows = max(1, (1 << 20) // max(a.shape[1], 1))
    n = 0
    s1 = s2 = 0.0
    hi, lo = -np.inf, np.inf
    for j0 in range(0, a.shape[0], rows):
        b = a[j0:j0 + rows]
        b = b[np.isfinite(b)].astype(np.float64, copy=False)
        if b.size:
            n += b.size
            s1 += float(b.sum())
            s2 += float(np.dot(b, b))
            hi = max(hi, float(b.max()))
            lo = min(lo, float(b.min()))
    if n == 0:
        return {"max_excess": None, "max_gouge": None, "mean": None, "rms": None}
    return {"max_excess": float(max(hi, 0.0)),
            "max_gouge": float(max(-lo, 0.0)),
            "mean": s1 / n,
            "rms": float(np.sqrt(s2 / n))}


# maps at least this large are reduced by the row-parallel Taichi kernels of kernels.analysis
# (one pass over both maps, two threads); smaller ones by NumPy (no kernel load)
KERNEL_STATS_NODES = 1_000_000


def _kernel_ok(*maps, min_nodes=None) -> bool:
    if min_nodes is None:
        min_nodes = KERNEL_STATS_NODES
    if any(np.ndim(a) != 2 or np.asarray(a).dtype != np.float64 for a in maps):
        return False
    if maps[0].size < min_nodes:
        return False
    try:
        from kernels import analysis as KA
        return KA.available()
    except Exception:  # noqa: BLE001 - NumPy otherwise
        return False


def _stats_rows(r) -> dict:
    """:func:`_stats` from per-row (count, sum, sum of squares, max, min)."""
    n = float(r[:, 0].sum())
    if n == 0:
        return {"max_excess": None, "max_gouge": None, "mean": None, "rms": None}
    s1, s2 = float(r[:, 1].sum()), float(r[:, 2].sum())
    some = r[:, 0] > 0
    hi, lo = float(r[some, 3].max()), float(r[some, 4].min())
    return {"max_excess": float(max(hi, 0.0)), "max_gouge": float(max(-lo, 0.0)),
            "mean": s1 / n, "rms": float(np.sqrt(s2 / n))}


def _range_rows(r):
    """(count, min, max) of the finite values from per-row (count, ..., max, min)."""
    some = r[:, 0] > 0
    if not some.any():
        return 0, None, None
    return int(r[:, 0].sum()), float(r[some, 4].min()), float(r[some, 3].max())


def deviation_stats(maps: DeviationMaps, min_kernel_nodes=None,
                    ranges: dict | None = None) -> tuple[dict, dict]:
    """(vertical, normal) statistics: max_excess, max_gouge (positive depth), mean, rms in mm.

    Large maps go through one row-parallel kernel pass (``kernels.analysis.row_stats``): the
    same maxima and minima; sums per row, then over rows (the mean and rms differ from the
    NumPy path's blocked pairwise sums by rounding only, ~1e-16 relative).  That pass also
    fills ``ranges`` (a dict, when given) with ``{"vertical": (count, min, max), "normal":
    ...}`` of each map's finite values (min/max None when there are none), for the images."""
    if _kernel_ok(maps.vertical, maps.normal, min_nodes=min_kernel_nodes):
        from kernels import analysis as KA
        r = KA.row_stats(maps.vertical, maps.normal)
        if ranges is not None:
            ranges["vertical"] = _range_rows(r[:, :5])
            ranges["normal"] = _range_rows(r[:, 5:])
        return _stats_rows(r[:, :5]), _stats_rows(r[:, 5:])
    return _stats(maps.vertical), _stats(maps.normal)


@dataclass
class GougeResult:
    mask: np.ndarray               # bool (ny, nx): normal deviation < -tolerance
    cells: int
    tolerance: float
    worst: dict | None             # {x, y, depth_mm, line, move}
    lines: list                    # distinct source lines that gouge (worst first), up to 50

    def to_json(self) -> dict:
        return {"cells": self.cells, "tolerance_mm": self.tolerance, "worst": self.worst,
                "lines": self.lines}


def find_gouges(maps: DeviationMaps, move_map, moves, x0, y0, dx,
                tolerance: float = 1e-3) -> GougeResult:
    """Gouge map (normal deviation below ``-tolerance``) and the worst gouge with its line."""
    dev = maps.normal
    lo = np.fmin.reduce(dev, axis=None) if dev.size else np.nan   # one pass, no temporary
    if not (lo < -tolerance):      # no gouge (or no finite value): the mask is empty
        mask = np.zeros(dev.shape, bool)
    else:
        with np.errstate(invalid="ignore"):
            mask = np.isfinite(dev) & (dev < -tolerance)
    cells = int(mask.sum()) if lo < -tolerance else 0
    worst = None
    lines: list = []
    if cells:
        # the smallest finite value is below -tolerance, hence in the mask
        flat = nan_argext(dev, largest=False)
        j, i = np.unravel_index(flat, dev.shape)
        mv = int(move_map[j, i])
        line = int(moves["line"][mv]) if mv >= 0 else None
        worst = {"x": float(x0 + i * dx), "y": float(y0 + j * dx),
                 "depth_mm": float(-dev[j, i]), "line": line, "move": mv,
                 "vertical_depth_mm": float(-maps.vertical[j, i])}
        mv_cells = move_map[mask]
        mv_dev = dev[mask]
        ok = mv_cells >= 0
        if ok.any():
            order = np.argsort(mv_dev[ok])
            seen = [line] if line is not None else []
            for m in mv_cells[ok][order]:
                ln = int(moves["line"][m])
                if ln not in seen:
                    seen.append(ln)
                    if len(seen) >= 50:
                        break
            lines = seen
    return GougeResult(mask, cells, float(tolerance), worst, lines)


# ---------------------------------------------------------------- fast path for fine grids
#
# On fine grids (dx <= 0.02 mm) exact per-node Newton costs a few µs per node in NumPy
# (> 50 s at 10^7 nodes).  There the design height is computed exactly (HeightField Newton)
# on a coarse lattice of every c-th node (spacing h = c dx ~ 0.06 mm) and interpolated to the
# other nodes by the separable cubic Lagrange interpolant of those exact values.  A node is
# interpolated only when its 4 x 4 coarse stencil lies inside the footprint and an a-priori
# error indicator (fourth differences of the exact coarse heights, 0.1 * max(|D4x| + |D4y|)
# over the stencil; the cubic's smooth-case error is 3/128 of that, and a C1 patch seam with
# a curvature jump shows up in the same differences) is below 5e-8 mm; every other node near
# the footprint (seams with curvature jumps, steep walls, the footprint edge) is computed
# exactly, node by node.  Each run also checks 3,000 random interpolated nodes against exact
# Newton and reports the largest errors (``interp_check``); if they exceed 1e-7 mm (height)
# or 1e-6 mm (normal deviation) the caller falls back to the exact path.
# The normal deviation comes from the closest point on the local quadric
# z = f + g.d + d^T H d / 2 of the interpolant (g, H its derivatives), one Newton step from
# the tangent-plane foot (converged to < 2e-10 mm for |v| < 0.1 mm, slopes up to 75 degrees,
# curvatures up to 1/mm); the quadric's own truncation error is ~ |f^(3)| (|v| sin)^3 / 6,
# e.g. < 1e-7 mm for |v| < 0.05 mm; nodes with |v| >= 0.1 mm (uncut stock) get the exact
# closest point.  Measured on the test cylinder: height error < 1e-7, normal < 1e-6 mm
# (tests/test_deviation.py::test_fast_path_matches_exact).
# Implementation: the per-node y-pass, quadric step and clamping run in a Taichi kernel
# (kernels/analysis.py; NumPy fallback kept); the error indicator at a coarse node uses the
# 5-node windows that contain it and lie inside the footprint (one-sided at its edge), and
# cells whose centred stencil leaves the footprint use a stencil shifted one coarse node
# inward when that one passes the indicator with twice the margin (the one-sided cubic's error
# constant is 0.042 against 0.023), so the exact band along the footprint's edge is about
# half a coarse step wide (thesis-scale job: 63k exact nodes of 18M).

def _lagrange(t, der):
    """Cubic Lagrange weights at nodes -1, 0, 1, 2 for fraction t (and derivatives in t)."""
    t = np.asarray(t, float)
    if der == 0:
        return [-t * (t - 1) * (t - 2) / 6, (t + 1) * (t - 1) * (t - 2) / 2,
                -(t + 1) * t * (t - 2) / 2, (t + 1) * t * (t - 1) / 6]
    if der == 1:
        return [-(3 * t * t - 6 * t + 2) / 6, (3 * t * t - 4 * t - 1) / 2,
                -(3 * t * t - 2 * t - 2) / 2, (3 * t * t - 1) / 6]
    return [-(6 * t - 6) / 6, (6 * t - 4) / 2, -(6 * t - 2) / 2, (6 * t) / 6]


def _fmax_window(a, n, axis):
    """Largest non-NaN value of ``a`` over the ``n`` windows of length ``n`` containing each
    index along ``axis`` (``a`` holds one value per window start); NaN where none."""
    from numpy.lib.stride_tricks import sliding_window_view as swv
    pad = [(0, 0)] * a.ndim
    pad[axis] = (n - 1, n - 1)
    ap = np.pad(a, pad, constant_values=np.nan)
    return np.fmax.reduce(swv(ap, n, axis=axis), axis=-1)


def _query_threads(hf, x, y, threads: int, chunk: int | None = None):
    """``hf.query(x, y)`` (1-D arrays) in contiguous ranges of ``chunk`` points (default
    ``QUERY_CHUNK``: few enough calls that a query's fixed cost (seed scene, retries, trim
    test) is small beside its points, two ranges or more for the two threads) spread over
    ``threads`` threads (NumPy releases the GIL), joined in order.  Every point is solved on its own, so the result is the same as
    one call's (bit for bit: tested on the thesis-scale lattice)."""
    from cam.design.heightfield import HeightQuery
    chunk = int(chunk or QUERY_CHUNK)
    n = x.size
    if n <= chunk:
        return hf.query(x, y)
    cuts = list(range(0, n, chunk)) + [n]
    rng = list(zip(cuts[:-1], cuts[1:]))

    def one(ab):
        return hf.query(x[ab[0]:ab[1]], y[ab[0]:ab[1]])

    if threads > 1:
        # one point first, in this thread: lazy set-up in the height field (its ray-casting
        # scene is committed on first use) is then done before the threads share it
        hf.query(x[:1], y[:1])
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(max_workers=min(2, threads)) as ex:
            parts = list(ex.map(one, rng))
    else:
        parts = [one(ab) for ab in rng]
    return HeightQuery(*(np.concatenate([getattr(p, f) for p in parts])
                         for f in HeightQuery._fields))


QUERY_CHUNK = 1 << 17   # points per height query range in the fast path
EXACT_CHUNK = 1 << 14   # exact nodes per range in the fast path


def _win4(a, op):
    """``op`` (np.minimum / np.maximum) over every 4 x 4 window of ``a`` (window start
    (r, s) -> out[r, s]): separably, rows then columns (the same values as a 2-D reduction)."""
    r = op(op(a[:-3], a[1:-2]), op(a[2:-1], a[3:]))
    return op(op(r[:, :-3], r[:, 1:-2]), op(r[:, 2:-1], r[:, 3:]))


def _exact_points(design, hf, px, py, pz, edge_out=None):
    """(signed normal deviation, design z, design normal z) at points, exact (one query)."""
    d, ins, q = _signed_distance_query(design, hf, px, py, pz, edge_out=edge_out)
    zq = np.asarray(q.z, float).ravel()
    nzq = np.asarray(q.normal, float).reshape(-1, 3)[:, 2]
    return d, np.where(ins, zq, np.nan), np.where(ins, nzq, np.nan)


def deviation_maps_fast(z, x0, y0, dx, design, heightfield, coarse_mm: float = 0.06,
                        check_nodes: int = 3000, v_exact: float = 0.1, seed: int = 0,
                        err_tol: float = 5e-8, max_exact: int | None = None,
                        threads: int | None = None, kernel: bool | None = None,
                        origin=(0, 0)):
    """Same result as :func:`deviation_maps` for fine grids, much faster (see above).

    ``origin`` (j0, i0): ``z`` is a window of a larger grid starting at node (j0, i0), both
    multiples of the coarse step ``round(coarse_mm / dx)`` (the coarse lattice is the whole
    grid's); the interpolated values inside the window, a few coarse steps from its edges, are
    the whole map's (the accuracy check samples the window only).

    The per-node interpolation and quadric distance run in a Taichi kernel
    (``kernels.analysis``; ``kernel=False`` forces the NumPy version, row blocks in a thread
    pool).  Returns ``(DeviationMaps, info)`` or ``(None, info)`` when the accuracy check fails.
    """
    import os
    import time
    t0 = time.perf_counter()
    if threads is None:
        threads = min(4, os.cpu_count() or 1)
    hf = heightfield
    z = np.asarray(z)
    ny, nx = z.shape
    c = max(1, int(round(coarse_mm / dx)))
    h = c * dx
    ncx = (nx - 1) // c + 1
    ncy = (ny - 1) // c + 1
    oj, oi = int(origin[0]), int(origin[1])
    if oj % c or oi % c:
        raise ValueError(f"deviation_maps_fast: origin {origin} is not on the coarse lattice "
                         f"(step {c} nodes)")
    cxs = x0 + h * np.arange(oi // c - 1, oi // c + ncx + 2)
    cys = y0 + h * np.arange(oj // c - 1, oj // c + ncy + 2)
    # coarse nodes outside the design's xy bounds are outside the footprint: no query needed
    try:
        bb = np.asarray(design.bounds, float)
        cx_in = (cxs >= bb[0, 0] - 1e-9) & (cxs <= bb[1, 0] + 1e-9)
        cy_in = (cys >= bb[0, 1] - 1e-9) & (cys <= bb[1, 1] + 1e-9)
    except Exception:  # noqa: BLE001 - bounds are an optimisation only
        bb = None
        cx_in = np.ones(cxs.size, bool)
        cy_in = np.ones(cys.size, bool)
    Zc = np.zeros((cys.size, cxs.size))
    Pc = np.full((cys.size, cxs.size), -1, np.int64)
    jq, iq = np.nonzero(cy_in)[0], np.nonzero(cx_in)[0]
    if jq.size and iq.size:
        CX, CY = np.meshgrid(cxs[iq], cys[jq])
        q = _query_threads(hf, CX.ravel(), CY.ravel(), threads)
        ins_c = np.asarray(q.inside, bool).reshape(CX.shape)
        Zc[np.ix_(jq, iq)] = np.where(ins_c, np.asarray(q.z, float).reshape(CX.shape), 0.0)
        Pc[np.ix_(jq, iq)] = np.where(ins_c, np.asarray(q.patch).reshape(CX.shape), -1)
    # a coarse cell (between coarse nodes a and a+1) is valid when its 4x4 stencil is inside
    from numpy.lib.stride_tricks import sliding_window_view as swv
    valid_cell = _win4(Pc, np.minimum) >= 0       # whole stencil inside the footprint
    near_cell = _win4(Pc, np.maximum) >= 0        # some stencil node inside
    # a-priori error indicator: fourth differences of the exact coarse heights (~ h^4 f^(4));
    # the cubic's error is about 3/128 of that; cells above err_tol are computed exactly.
    # At each coarse node: the largest |fourth difference| over the 5-node windows (along x,
    # plus along y) that contain the node and lie inside the footprint -- centred in the
    # interior, one-sided near the footprint's edge, so that the exact band there is just the
    # cells whose interpolation stencil leaves the footprint.
    insd = Pc >= 0
    d4x = Zc[:, :-4] - 4 * Zc[:, 1:-3] + 6 * Zc[:, 2:-2] - 4 * Zc[:, 3:-1] + Zc[:, 4:]
    d4y = Zc[:-4, :] - 4 * Zc[1:-3, :] + 6 * Zc[2:-2, :] - 4 * Zc[3:-1, :] + Zc[4:, :]
    okx = swv(insd, 5, axis=1).all(axis=-1)
    oky = swv(insd, 5, axis=0).all(axis=-1)
    Ex = _fmax_window(np.where(okx, np.abs(d4x), np.nan), 5, 1)
    Ey = _fmax_window(np.where(oky, np.abs(d4y), np.nan), 5, 0)
    E = np.where(insd, Ex + Ey, np.inf)
    E = np.where(np.isfinite(E), E, np.inf)
    # across a patch seam (C1/G1, curvature jump J) the fourth difference is ~ J h^2 / 2 and
    # the cubic's error of the same order: the indicator catches it; a safety factor of ~4 on
    # the smooth-case constant 3/128 covers both
    Emax = _win4(E, np.maximum)
    win_in = valid_cell.copy()                    # 4x4 window starting at (r, s) inside
    valid_cell &= 0.1 * Emax < err_tol
    # cells near the footprint's edge whose centred stencil leaves it: a stencil shifted by
    # one coarse node inward (one-sided cubic, error constant 0.042 instead of 0.023 of
    # h^4 f^(4): twice the indicator margin) when that one is inside and smooth enough.
    # Code per cell: 0 exact, 1 centred, 2 + 3 (sy + 1) + (sx + 1) shifted (kernel path).
    cell_code = valid_cell.astype(np.int8)
    ok_shift = np.zeros((ncy + 2, ncx + 2), bool)  # window start (r, s) -> [r + 1, s + 1]
    ok_shift[1:-1, 1:-1] = win_in & (0.2 * Emax < err_tol)
    for sy, sx in ((0, -1), (0, 1), (-1, 0), (1, 0), (-1, -1), (-1, 1), (1, -1), (1, 1)):
        cand = (cell_code == 0) & ok_shift[1 + sy:1 + sy + ncy, 1 + sx:1 + sx + ncx]
        cell_code[cand] = 2 + 3 * (sy + 1) + (sx + 1)
    t_coarse = time.perf_counter() - t0

    ii = np.arange(nx)
    jj = np.arange(ny)
    ci = ii // c
    cj = jj // c
    # the fractions repeat with period c: both passes are small matrix products
    Wt = [np.stack(_lagrange(np.arange(c) / c, d), axis=1) for d in range(3)]  # (c, 4)
    Zw = swv(Zc, 4, axis=1)                                   # (ncy+3, ncx, 4)
    Xfull = [(Zw @ Wt[d].T).reshape(Zc.shape[0], -1) for d in range(3)]  # (ncy+3, ncx c)
    X = [Xd[:, :nx] for Xd in Xfull]                           # (ncy+3, nx) views
    # node maps of the cell flags: node (j, i) is in cell (j // c, i // c) (< the cell counts)
    assert valid_cell.shape == (ncy, ncx)
    if bb is not None:   # nodes outside the design's xy bounds are outside the footprint
        xs_in = (x0 + dx * (ii + oi) >= bb[0, 0] - 1e-9) & \
            (x0 + dx * (ii + oi) <= bb[1, 0] + 1e-9)
        ys_in = (y0 + dx * (jj + oj) >= bb[0, 1] - 1e-9) & \
            (y0 + dx * (jj + oj) <= bb[1, 1] + 1e-9)
    else:
        xs_in, ys_in = np.ones(nx, bool), np.ones(ny, bool)
    sx = 1.0 / h
    t_quad = 0.0
    use_kernel = kernel
    if use_kernel is None:
        use_kernel = z.dtype in (np.float32, np.float64)
        if use_kernel:
            try:
                from kernels import analysis as KA
                use_kernel = KA.available()
            except Exception:  # noqa: BLE001 - NumPy path otherwise
                use_kernel = False
    if use_kernel:
        from kernels import analysis as KA
        vert = np.empty((ny, nx))
        nrm = np.empty((ny, nx))
        nzm = np.empty((ny, nx), np.float32)
        cls = np.empty((ny, nx), np.uint8)
        code = cell_code.copy()
        code[(cell_code == 0) & near_cell] = -1       # not interpolated, near the footprint
        KA.interp_deviation(Xfull[0], Xfull[1], Xfull[2], np.stack(Wt),
                            np.ascontiguousarray(z), code, c, h, vert, nrm, nzm,
                            Zc=Zc, out_cls=cls, x_in=xs_in, y_in=ys_in, v_exact=v_exact)
        # node classes: 0 outside, 1 exact (invalid stencil near the footprint), 2
        # interpolated, 3 interpolated but |v| >= v_exact (exact closest point)
        valid = cls >= 2
    else:
        valid = np.repeat(np.repeat(valid_cell, c, axis=0)[:ny], c, axis=1)[:, :nx]
        Xw = [swv(Xd, 4, axis=0) for Xd in X]                 # (ncy, nx, 4) views
        vert = np.full((ny, nx), np.nan)
        nrm = np.full((ny, nx), np.nan)
        nzm = np.full((ny, nx), np.nan, np.float32)
        blocks = max(1, (CHUNK // 4) // max(nx * c, 1))   # coarse row blocks (~2.6e5 nodes)

        def block(a0):
            a1 = min(ncy, a0 + blocks)
            j0, j1 = a0 * c, min(ny, a1 * c)
            n = j1 - j0

            def ypass(d, e):
                out = np.matmul(Xw[d][a0:a1], Wt[e].T)        # (A, nx, c)
                return out.transpose(0, 2, 1).reshape(-1, nx)[:n]
            fz = ypass(0, 0)
            gx = ypass(1, 0) * sx
            gy = ypass(0, 1) * sx
            hxx = ypass(2, 0) * (sx * sx)
            hxy = ypass(1, 1) * (sx * sx)
            hyy = ypass(0, 2) * (sx * sx)
            ok = valid[j0:j1]
            v = z[j0:j1] - fz
            dd = _quadric_distance(v, gx, gy, hxx, hxy, hyy)
            dd = np.sign(v) * np.minimum(np.abs(dd), np.abs(v))
            vert[j0:j1] = np.where(ok, v, np.nan)
            nrm[j0:j1] = np.where(ok, dd, np.nan)
            nzm[j0:j1] = np.where(ok, 1.0 / np.sqrt(1.0 + gx * gx + gy * gy), np.nan)

        # disjoint row blocks; NumPy releases the GIL in these array operations
        starts = list(range(0, ncy, blocks))
        if threads > 1 and len(starts) > 1:
            from concurrent.futures import ThreadPoolExecutor
            with ThreadPoolExecutor(max_workers=threads) as ex:
                list(ex.map(block, starts))
        else:
            for a0 in starts:
                block(a0)
    t_interp = time.perf_counter() - t0 - t_coarse - t_quad
    design_z = DesignHeights(z, vert)       # z - v (no map of its own)

    # exact nodes: invalid stencils (seams, footprint boundary) and large |v|
    v = vert
    if use_kernel:
        inside = valid                                  # a fresh map already
        ej, ei = nonzero_2d((cls & 1).view(bool))       # classes 1 and 3 (0/1 bytes)
        n_big = int(np.count_nonzero(cls == 3))
        del cls
    else:
        inside = valid.copy()
        exact = ~valid
        near = np.repeat(np.repeat(near_cell, c, axis=0)[:ny], c, axis=1)[:, :nx]
        # nodes far from the surface (uncut stock): exact closest point on a valid foot
        with np.errstate(invalid="ignore"):
            big = valid & ~((v < v_exact) & (v > -v_exact))     # ~(|v| < v_exact), NaN too
        near &= ys_in[:, None] & xs_in[None, :]
        ej, ei = nonzero_2d((exact & near) | big)
        n_big = int(np.count_nonzero(big))
    n_exact = int(ej.size)
    if max_exact is not None and n_exact > max_exact:
        return None, {"method": "too many exact nodes", "exact_nodes": n_exact,
                      "coarse_step_mm": h}
    def exact_range(s0):
        # nodes are independent (per-point Newton): cache-sized ranges, in two threads
        sj, si = ej[s0:s0 + EXACT_CHUNK], ei[s0:s0 + EXACT_CHUNK]
        px, py = x0 + (si + oi) * dx, y0 + (sj + oj) * dx
        pz = z[sj, si].astype(float)
        edge = np.zeros(px.size, bool)
        d_, zd_, nz_ = _exact_points(design, hf, px, py, pz, edge_out=edge)
        clamped.append(sj[edge].astype(np.int64) * nx + si[edge])
        ok = np.isfinite(zd_)
        inside[sj, si] = ok
        vert[sj, si] = pz - zd_
        nrm[sj, si] = d_
        nzm[sj, si] = nz_

    clamped = []
    starts = list(range(0, ej.size, EXACT_CHUNK))
    if threads > 1 and len(starts) > 1:
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(max_workers=min(2, threads)) as ex:
            list(ex.map(exact_range, starts))
    else:
        for s0 in starts:
            exact_range(s0)
    t_exact = time.perf_counter() - t0 - t_coarse - t_interp - t_quad

    # accuracy check against exact Newton on random interpolated nodes (rejection sampling
    # of uniformly random nodes: no index list of the whole map)
    rng = np.random.default_rng(seed)
    flat_ok = valid.ravel()
    vflat = v.ravel()
    # interpolated nodes with |v| < v_exact (``big`` as computed before the exact pass)
    n_interp = int(np.count_nonzero(valid)) - n_big
    picked = np.zeros(0, np.int64)
    if n_interp:
        want = min(check_nodes, n_interp)
        for _ in range(32):
            cand = rng.integers(0, flat_ok.size, size=max(4 * want, 1024))
            with np.errstate(invalid="ignore"):
                good = flat_ok[cand] & (np.abs(vflat[cand]) < v_exact)
            picked = np.unique(np.concatenate([picked, cand[good]]))
            if picked.size >= want:
                break
        if picked.size < want:   # sparse valid set: enumerate it
            with np.errstate(invalid="ignore"):
                picked = np.flatnonzero(flat_ok & (np.abs(vflat) < v_exact))
        if picked.size > want:
            picked = rng.choice(picked, size=want, replace=False)
    info = {"method": "interpolated", "coarse_step_mm": h, "exact_nodes": n_exact,
            "interpolated_nodes": n_interp,
            "kernel": "taichi" if use_kernel else "numpy"}
    if picked.size:
        sj, si = np.unravel_index(picked, (ny, nx))
        d_, zd_ = signed_distance_points(design, hf, x0 + (si + oi) * dx,
                                         y0 + (sj + oj) * dx,
                                         z[sj, si].astype(float))
        ok = np.isfinite(zd_)
        ez = float(np.max(np.abs(zd_[ok] - design_z[sj, si][ok]))) if ok.any() else 0.0
        ed = float(np.max(np.abs(d_[ok] - nrm[sj, si][ok]))) if ok.any() else 0.0
        info["interp_check"] = {"nodes": int(ok.sum()), "max_height_error_mm": ez,
                                "max_normal_deviation_error_mm": ed}
        if ez > 1e-7 or ed > 1e-6:
            info["method"] = "failed check"
            return None, info
    t_total = time.perf_counter() - t0
    maps = DeviationMaps(design_z, vert, nrm, inside, nzm,
                         timing_s={"design_query": t_coarse, "interpolation": t_interp,
                                   "normal": t_quad, "exact_nodes": t_exact,
                                   "total": t_total},
                         clamped=(np.sort(np.concatenate(clamped)) if clamped
                                  else np.zeros(0, np.int64)))
    return maps, info


def _quadric_distance(v, gx, gy, hxx, hxy, hyy, iters: int = 1):
    """Signed distance from (0, 0, v) to the surface z = g.d + d'Hd/2 (elementwise)."""
    g2 = 1.0 + gx * gx + gy * gy
    ax = v * gx / g2
    ay = v * gy / g2
    for _ in range(iters):
        tx = gx + hxx * ax + hxy * ay
        ty = gy + hxy * ax + hyy * ay
        qv = gx * ax + gy * ay + 0.5 * (hxx * ax * ax + 2 * hxy * ax * ay + hyy * ay * ay) - v
        fx = ax + qv * tx
        fy = ay + qv * ty
        jxx = 1 + tx * tx + qv * hxx
        jxy = tx * ty + qv * hxy
        jyy = 1 + ty * ty + qv * hyy
        det = jxx * jyy - jxy * jxy
        det = np.where(np.abs(det) > 1e-300, det, 1.0)
        ax = ax - (jyy * fx - jxy * fy) / det
        ay = ay - (-jxy * fx + jxx * fy) / det
    qv = gx * ax + gy * ay + 0.5 * (hxx * ax * ax + 2 * hxy * ax * ay + hyy * ay * ay) - v
    return np.sign(-qv) * np.sqrt(ax * ax + ay * ay + qv * qv)
