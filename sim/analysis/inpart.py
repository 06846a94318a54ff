"""The normal measure's ray counts only inside the part: clipped where it leaves the footprint.

The design seen from +Z covers a footprint (the union of the used faces' xy projections minus
their holes; a JSON design's patches' projection).  Under the design, inside the footprint, is
the part's solid; beyond the footprint's edge (a side wall, a through hole) is air that was
never part material, so nothing there can be missing (a gouge) or left on the part (an
excess).  The thickness along ``sigma * n`` from a design point p is therefore the length of
the ray inside the material (excess) or inside the removed volume (gouge) *and* over the
footprint: ``min(t, t_exit)``, t_exit the first t at which the ray's xy leaves the footprint.

Where -n (or +n) leans out of the part at an edge (a face rising toward an edge that meets its
side wall at less than 90 degrees), the unclipped ray runs through the air or spare stock
beyond the wall and measures what the tool did there, not to the part.
"""
from __future__ import annotations

import numpy as np

STEP_MM = 0.01       # xy spacing of the samples along a ray (a gap narrower than this is missed)
MAX_SAMPLES = 64
TOL_MM = 1e-7        # exit located to this along the ray


def footprint_exit(inside, p, dirv, t):
    """First ray parameter in (0, t] at which ``p + s dirv`` leaves the footprint, else t.

    ``inside(x, y)`` -> bool array: the footprint test (e.g. ``heightfield.query(x, y).inside``);
    ``p`` (N, 3) design points (taken as inside), ``dirv`` (N, 3) unit ray directions,
    ``t`` (N,) ray lengths (mm; NaN or <= 0 are returned as they are).  Samples at most
    ``STEP_MM`` apart in xy find the first outside sample; bisection locates the exit."""
    p = np.asarray(p, float).reshape(-1, 3)
    dirv = np.asarray(dirv, float).reshape(-1, 3)
    t = np.asarray(t, float).ravel()
    out = t.copy()
    ext = t * np.hypot(dirv[:, 0], dirv[:, 1])
    act = np.nonzero(np.isfinite(t) & (t > 0) & (ext > 1e-12))[0]
    if act.size == 0:
        return out
    K = np.clip(np.ceil(ext[act] / STEP_MM), 1, MAX_SAMPLES).astype(np.int64)
    ray = np.repeat(np.arange(act.size), K)
    k = np.arange(K.sum()) - np.repeat(np.cumsum(K) - K, K) + 1        # 1..K per ray
    s = t[act][ray] * k / K[ray]
    q = p[act][ray, :2] + s[:, None] * dirv[act][ray, :2]
    ins = np.asarray(inside(q[:, 0], q[:, 1]), bool)
    o = np.nonzero(~ins)[0]
    if o.size == 0:
        return out
    # the first outside sample of each ray that has one
    r, first = np.unique(ray[o], return_index=True)
    kk = k[o[first]]
    hi = t[act][r] * kk / K[r]
    lo = t[act][r] * (kk - 1) / K[r]
    pr, dr = p[act][r], dirv[act][r]
    while np.any(hi - lo > TOL_MM):
        mid = 0.5 * (lo + hi)
        qm = pr[:, :2] + mid[:, None] * dr[:, :2]
        im = np.asarray(inside(qm[:, 0], qm[:, 1]), bool)
        lo = np.where(im, mid, lo)
        hi = np.where(im, hi, mid)
    out[act[r]] = lo
    return out


def clip_thickness(heightfield, surface, p, n, sigma, th) -> np.ndarray:
    """Clip a :class:`sim.analysis.surface.Thickness` ``th`` of design points ``p`` along
    ``sigma * n`` to the footprint of ``heightfield`` (in place): t, the hit point, and the move
    (the one lowest at the new hit's xy; no second move).  Returns the mask of clipped rays."""
    p = np.asarray(p, float).reshape(-1, 3)
    n = np.asarray(n, float).reshape(-1, 3)
    sig = np.broadcast_to(np.asarray(sigma, float), (len(p),))
    dirv = n * sig[:, None]

    def inside(x, y):
        return heightfield.query(x, y).inside

    te = footprint_exit(inside, p, dirv, th.t)
    cut = np.isfinite(th.t) & (te < th.t)
    if cut.any():
        k = np.nonzero(cut)[0]
        th.t[k] = te[k]
        th.hit[k] = p[k] + te[k, None] * dirv[k]
        _, mv = surface.height(th.hit[k, 0], th.hit[k, 1])
        th.move[k] = np.where(mv >= 0, mv, th.move[k])
        th.moves2[k] = -1
    return cut
