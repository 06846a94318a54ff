"""Deviation of a machined height map from a Bezier design (DESIGN.md sign convention).

deviation = machined - design; positive is material left (excess, scallop), negative a gouge.

* **Vertical** deviation at node ``(x, y)``: ``z_machined - z_design(x, y)``, the design height
  coming from :class:`cam.heightfield.HeightField` (exact, Newton on the patch, not a
  tessellation).
* **Normal** deviation: the signed Euclidean distance from the machined point
  ``P = (x, y, z_machined)`` to the design surface, positive on the tool (+Z normal) side.
  It is computed by Newton's method on the closest-point conditions
  ``(S(u, w) - P) . S_u = (S(u, w) - P) . S_w = 0`` on the patch under ``P``, started at the
  vertical foot ``(u, w)`` that the height field returns.  Newton converges quadratically from
  there (the foot is within ``|v|`` of the closest point); we iterate until the parameter step
  is below 1e-12 (at most ``iters`` steps), which makes the distance exact to about 1e-9 mm.
  Where the closest point would leave the foot's patch the parameters are clamped to the patch
  edge; across a tangent-continuous seam the error of that is second order in the distance
  (below 1e-6 mm for deviations under 0.05 mm and curvature radii over 1 mm).

Gouges are nodes whose normal deviation is below ``-tolerance``; the worst gouge names the move
(provenance map) and its 1-based source line.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

CHUNK = 1 << 20  # nodes per vectorised batch (bounds temporary memory to ~1 GB)


@dataclass
class DeviationMaps:
    """Node maps (ny, nx); NaN outside the design footprint."""

    design_z: np.ndarray
    vertical: np.ndarray
    normal: np.ndarray
    inside: np.ndarray          # bool: node inside the design footprint
    normal_z: np.ndarray        # z component of the design normal at the vertical foot
    timing_s: dict = field(default_factory=dict)


def _patches(design):
    return list(design.patches)


def closest_point_distance(design, patch_idx, u, w, px, py, pz, iters: int = 12,
                           tol: float = 1e-9, vsign=None):
    """Signed distance from points P to the design, Newton from parameters ``(u, w)``.

    ``patch_idx`` gives the patch of each start point (>= 0).  Returns ``(d, nz)``: the signed
    distance (positive on the +Z side of the surface) and the z component of the unit normal at
    the closest point.  Gauss-Newton steps (first derivatives only; linear convergence with
    rate ~ |d| * curvature, i.e. a few steps for finishing deviations) are used first, then
    full Newton (second derivatives) for the points that have not converged.
    ``vsign``: optional sign of the vertical deviation, used where the closest point lies on a
    patch edge and the normal there does not decide the side (vertical walls, corners).
    """
    patch_idx = np.asarray(patch_idx)
    d = np.full(px.shape, np.nan)
    nz_out = np.full(px.shape, np.nan)
    patches = _patches(design)
    for k in np.unique(patch_idx):
        if k < 0:
            continue
        sel = np.nonzero(patch_idx == k)[0]
        patch = patches[int(k)]
        uu = np.clip(np.asarray(u, float)[sel].copy(), 0.0, 1.0)
        ww = np.clip(np.asarray(w, float)[sel].copy(), 0.0, 1.0)
        P = np.stack([px[sel], py[sel], pz[sel]], axis=-1)
        active = np.ones(sel.size, bool)
        for it in range(iters):
            idx = np.nonzero(active)[0]
            if idx.size == 0:
                break
            full = it >= 4          # Gauss-Newton first, Newton for the stragglers
            sd = patch.evaluate(uu[idx], ww[idx], order=2 if full else 1)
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
        sd = patch.evaluate(uu, ww, order=1)
        n = np.cross(sd.Su, sd.Sw)
        nn = np.linalg.norm(n, axis=-1, keepdims=True)
        n = n / np.where(nn > 0, nn, 1.0)
        n = np.where(n[:, 2:3] < 0, -n, n)
        r = P - sd.S
        # projection on the normal: at a foot off the closest point by a distance e the error
        # is ~ curvature * e^2 (< 1e-12 mm for the parameter tolerance used), whereas |P - S|
        # would err by e^2 / (2 |d|) for tiny |d|.  On a clamped patch edge the closest point
        # is not along the normal: there the Euclidean distance with the projection's sign.
        s = np.einsum("ij,ij->i", r, n)
        edge = (uu <= 0) | (uu >= 1) | (ww <= 0) | (ww >= 1)
        dist = np.linalg.norm(r, axis=-1)
        sgn = np.where(s >= 0, 1.0, -1.0)
        if vsign is not None:
            vs = np.asarray(vsign, float)[sel]
            sgn = np.where(edge & (np.abs(s) < 0.5 * dist) & (vs != 0), np.sign(vs), sgn)
        d[sel] = np.where(edge, sgn * dist, s)
        nz_out[sel] = n[:, 2]
    return d, nz_out


def deviation_maps(z, x0, y0, dx, design, heightfield=None, normal: bool = True,
                   iters: int = 12) -> DeviationMaps:
    """Vertical and normal deviation of height map ``z`` (ny, nx) from ``design``."""
    import time

    if heightfield is None:
        from cam.heightfield import HeightField
        heightfield = HeightField(design)
    t0 = time.perf_counter()
    z = np.asarray(z)
    ny, nx = z.shape
    xs = x0 + dx * np.arange(nx)
    ys = y0 + dx * np.arange(ny)
    design_z = np.full((ny, nx), np.nan)
    vert = np.full((ny, nx), np.nan)
    nrm = np.full((ny, nx), np.nan)
    nz_map = np.full((ny, nx), np.nan)
    inside = np.zeros((ny, nx), bool)
    rows = max(1, CHUNK // max(nx, 1))
    t_query = t_newton = 0.0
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
                dd, _ = closest_point_distance(
                    design, np.asarray(q.patch).ravel()[fi], np.asarray(q.u).ravel()[fi],
                    np.asarray(q.w).ravel()[fi], X.ravel()[fi], Y.ravel()[fi],
                    zm.ravel()[fi], iters=iters, vsign=v.ravel()[fi])
                blk = np.full(X.size, np.nan)
                blk[fi] = dd
                nrm[j0:j1] = blk.reshape(X.shape)
        else:
            nrm[j0:j1] = v * nz_map[j0:j1]
        t_newton += time.perf_counter() - tb
    return DeviationMaps(design_z, vert, nrm, inside, nz_map,
                         timing_s={"design_query": t_query, "normal": t_newton,
                                   "total": time.perf_counter() - t0})


def signed_distance_points(design, heightfield, x, y, z, iters: int = 12):
    """Signed normal deviation of arbitrary points (x, y, z): NaN outside the footprint."""
    x = np.asarray(x, float).ravel()
    y = np.asarray(y, float).ravel()
    z = np.asarray(z, float).ravel()
    q = heightfield.query(x, y)
    ins = np.asarray(q.inside, bool).ravel()
    out = np.full(x.shape, np.nan)
    fi = np.nonzero(ins)[0]
    if fi.size:
        d, _ = closest_point_distance(design, np.asarray(q.patch).ravel()[fi],
                                      np.asarray(q.u).ravel()[fi], np.asarray(q.w).ravel()[fi],
                                      x[fi], y[fi], z[fi], iters=iters,
                                      vsign=z[fi] - np.asarray(q.z, float).ravel()[fi])
        out[fi] = d
    return out, np.where(ins, np.asarray(q.z, float).ravel(), np.nan)


def _stats(a: np.ndarray) -> dict:
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {"max_excess": None, "max_gouge": None, "mean": None, "rms": None}
    return {"max_excess": float(max(a.max(), 0.0)),
            "max_gouge": float(max(-a.min(), 0.0)),
            "mean": float(a.mean()),
            "rms": float(np.sqrt(np.mean(a * a)))}


def deviation_stats(maps: DeviationMaps) -> tuple[dict, dict]:
    """(vertical, normal) statistics: max_excess, max_gouge (positive depth), mean, rms in mm."""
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
    with np.errstate(invalid="ignore"):
        mask = np.isfinite(dev) & (dev < -tolerance)
    cells = int(mask.sum())
    worst = None
    lines: list = []
    if cells:
        masked = np.where(mask, dev, np.inf)
        flat = int(np.argmin(masked))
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
