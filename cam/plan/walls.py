"""Steep walls that face along the passes: where a pass climbs them, the cusps between passes
stand on the wall; the bound on the side step there, the first pass's shift toward the
footprint's edge, and the exact thickness along the normal that the planned passes leave
there (their swept envelope, :mod:`cam.swept`).

Part of :mod:`cam.plan.planner` (see its docstring for the method).
"""
from __future__ import annotations
import math
import numpy as np
from cam.plan.sidestep import _scallop_between


def _pass_segments(passes):
    """Tip segments (K, 2, 3) of emitted passes' CL polylines and of the straight links
    between consecutive passes (as the G-code writer emits them)."""
    segs = []
    for i, p in enumerate(passes):
        cl = np.asarray(p.cl, float)
        if i > 0 and len(passes[i - 1].cl):
            segs.append(np.stack([passes[i - 1].cl[-1:], cl[:1]], axis=1))
        if len(cl) > 1:
            segs.append(np.stack([cl[:-1], cl[1:]], axis=1))
    return np.concatenate(segs) if segs else np.zeros((0, 2, 3))


def _exact_wall_excess(ctx, passes, pts, nrm, links: bool = False):
    """Exact thickness of material (mm) along the design normal ``nrm`` (K, 3, unit, tool side)
    from design points ``pts`` (K, 3) to the swept envelope of the cutter along ``passes``
    (their CL polylines and links; :class:`cam.swept.MachinedSurface`), per point.  Passes not
    yet planned can only remove material, so with the passes known so far it bounds the final
    thickness from above.  +inf where the ray does not leave the material within 0.5 mm."""
    from cam.swept import MachinedSurface
    if len(pts) == 0:
        return np.zeros(0)
    segs = (_pass_segments(passes) if links else
            np.concatenate([_pass_segments([p]) for p in passes]))
    top = float(ctx.design.bounds[1, 2]) + 1.0
    ms = MachinedSurface(segs, np.arange(len(segs)), ctx.R, ctx.r, top, pad=0.5)
    t = ms.thickness(pts, nrm, 1.0, t_hint=np.full(len(pts), 0.5 * ctx.h)).t
    return np.where(np.isfinite(t), t, np.inf)


def _wall_points(ctx, origin, d, c, ps, secs, cur, cand, qmin, qmax, wall_pts, wall_nrm):
    """Collect the design points and normals of the cross-section samples between the current
    pass's contacts and the chosen next pass's that lie on steep walls facing along the pass
    (:func:`_along_wall`): they are measured exactly against the finished plan
    (:func:`_exact_wall_excess`).  Returns the cross-section estimate (mm) off those walls."""
    e_off, pts, nrm = _scallop_between(ctx, origin, d, c, ps, secs, cur, cand, qmin, qmax,
                                       walls=True)
    if len(pts):
        wall_pts.append(pts)
        wall_nrm.append(nrm)
    return float(e_off[0])


def _wall_info(ctx, d, c, origin, P, CL, CC, T, q, steep: float = 3.0, fmin: float = 0.5):
    """The steep walls a pass climbs or descends (walls facing along the pass, where the CL
    polyline is steeper than ``steep``), one record per direction (+1 climbing, -1 descending
    along the pass): CL heights, the contacts' cross offsets from the pass, the cutter's width at
    the contact (horizontal distance of the contact from the axis) and |n.d| / |n| of the
    design's horizontal normal there (0, not a wall, where unknown)."""
    out = {}
    if P.size < 2:
        return out
    dz = np.diff(CL[:, 2])
    st = np.abs(dz) > steep * np.abs(np.diff(P))
    w = np.hypot(CC[:, 0] - CL[:, 0], CC[:, 1] - CL[:, 1])
    for sgn in (1, -1):
        seg = np.nonzero(st & (np.sign(dz) == sgn))[0]
        if seg.size == 0:
            continue
        idx = np.unique(np.concatenate([seg, seg + 1]))
        idx = idx[T[idx] & np.isfinite(w[idx]) & (w[idx] > 1e-6)]
        if idx.size == 0:
            continue
        hq = ctx.hf.query(CC[idx, 0], CC[idx, 1])
        nh = hq.normal[:, :2]
        nn = np.hypot(nh[:, 0], nh[:, 1])
        with np.errstate(invalid="ignore", divide="ignore"):
            f = np.abs(nh[:, 0] * d[0] + nh[:, 1] * d[1]) / nn
        f = np.where(hq.inside & np.isfinite(f) & (nn > 1e-9), f, 0.0)
        # walls facing along the pass only (a wall facing across it, or the drop over the
        # footprint's edge, is the cross-section model's)
        keep = f >= fmin
        if not np.any(keep):
            continue
        idx, f = idx[keep], f[keep]
        off = (CC[idx, 0] - origin[0]) * c[0] + (CC[idx, 1] - origin[1]) * c[1] - q
        o = np.argsort(CL[idx, 2])
        out[sgn] = dict(z=CL[idx, 2][o], off=off[o], w=w[idx][o], f=f[o], q=q)
    return out


def _edge_wall_shift(walls, q, qmin, h) -> float:
    """How far (cross) a pass must move toward the footprint's edge q = qmin so that on the
    steep walls of ``walls`` its contacts lie within sqrt(2 w h - h^2) of the edge along the
    wall (the cusp between the edge and the pass, w - sqrt(w^2 - L^2), held to h)."""
    need = 0.0
    for wl in walls.values():
        w = wl["w"]
        ok = h < w
        lmax = np.sqrt(np.maximum(2.0 * w * h - h * h, 0.0))
        L = (q + wl["off"] - qmin) / np.maximum(wl["f"], 1e-3)
        ex = np.where(ok & (L > lmax), (L - lmax) * wl["f"], 0.0)
        need = max(need, float(np.max(ex, initial=0.0)))
    return need


def _wall_cap(walls, prev, h) -> float:
    """Largest side step that holds ``h`` on the steep walls of ``walls`` (``_wall_info``).
    There the cusps between consecutive passes stand ON the wall, horizontally (about along
    its normal), which the cross-section model of the side-step search does not see: for
    circles of the cutter's width w tangent to a straight wall, their centres s_c apart,
    w - sqrt(w^2 - (s_c/2)^2).  A wall that is concave in plan (seen from the tool) spreads the
    contacts and deepens the cusp: its curvature kappa comes from how the contacts' cross
    offsets changed from the previous pass at the same heights, and the width w is replaced by
    w (1 - w kappa).  The centres are s / |n.d| apart along the wall."""
    cap = math.inf
    for sgn, wl in walls.items():
        w = float(np.min(wl["w"]))
        f = float(np.min(wl["f"]))
        kap = 0.0
        pw = prev.get(sgn) if prev else None
        if pw is not None and wl["q"] - pw["q"] > 1e-9:
            dq = wl["q"] - pw["q"]
            zz = wl["z"]
            m = (zz >= pw["z"][0]) & (zz <= pw["z"][-1])
            if np.any(m):
                doff = wl["off"][m] - np.interp(zz[m], pw["z"], pw["off"])
                dyc = dq + doff
                k = np.where(dyc > 1e-9, doff / np.maximum(dyc, 1e-9) / wl["w"][m], 0.0)
                kap = float(np.clip(np.max(k), 0.0, 0.8 / w))
        we = w * (1.0 - w * kap)
        if h < we:
            cap = min(cap, f * 2.0 * math.sqrt(2.0 * we * h - h * h))
    return cap
