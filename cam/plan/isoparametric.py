"""The isoparametric strategy: CC points on iso-parameter curves of each patch, the side
step from the closed-form scallop formulas, links along the adaptive drop-cutter line.

Part of :mod:`cam.plan.planner` (see its docstring for the method).
"""
from __future__ import annotations
import numpy as np
from cam.plan import scallop_formulas as sf
from cam.plan.cutter_location import (ball_cl, bull_cl_offset)
from cam.plan.forward import _Ctx, _adaptive_line
from cam.plan.toolpath import PlanPass


# ---------------------------------------------------------------------------- isoparametric
def _isoparametric(ctx: _Ctx, direction: str, progress: bool):
    """Iso-parameter curves of every patch: constant u (curves along w) or constant w."""
    from cam.design.differential import normal_curvature, patch_orientation
    passes, side, ccside = [], [], []
    worst_pred = 0.0
    k = 0
    for pi, patch in enumerate(ctx.design.patches):
        orient = patch_orientation(patch)
        par = 0.0
        while True:
            # adaptive CC curve along the other parameter
            t, CL, CC, T = _adaptive_iso(ctx, pi, patch, direction, par, orient)
            if k % 2:
                CL, CC, T = CL[::-1], CC[::-1], T[::-1]
            passes.append(PlanPass(CL, CC, float(par), T))
            k += 1
            if par >= 1.0:
                break
            # side step across: formula with the cutter's effective radius, arc -> parameter
            tt = np.linspace(0, 1, 41)
            uu, ww = (np.full_like(tt, par), tt) if direction == "u" else (tt, np.full_like(tt, par))
            dd = patch.evaluate(uu, ww, order=2)
            cr = np.cross(dd.Su, dd.Sw) * orient
            n = cr / np.linalg.norm(cr, axis=1, keepdims=True)
            across = dd.Su if direction == "u" else dd.Sw
            along = dd.Sw if direction == "u" else dd.Su
            kap = normal_curvature(dd, across, orientation=orient)
            s = _formula_side_step(ctx, n, along, across, kap)
            speed = np.linalg.norm(across, axis=1)
            dpar = float(np.nanmin(s / np.maximum(speed, 1e-12)))
            dpar = max(dpar, 1e-4)
            side.append(float(np.nanmin(s)))
            ccside.append(s)
            par = min(1.0, par + dpar)
    _route_links(ctx, passes)
    return passes, side, (np.concatenate(ccside) if ccside else np.zeros(0)), worst_pred


def _route_links(ctx: _Ctx, passes):
    """Route the link between consecutive passes (the last CL point of one, the first of the
    next: along a patch edge, or from one patch to the next) through the adaptive drop-cutter
    CL line between them, so that it obeys the same chord tolerance as the passes (a straight
    link cut 0.0144 mm into the convex test cylinder at 0.02 / 0.05 mm).  The link's interior
    CL points are appended to the earlier pass."""
    for k in range(len(passes) - 1):
        pa, pb = passes[k], passes[k + 1]
        if len(pa.cl) == 0 or len(pb.cl) == 0:
            continue
        a, b = np.asarray(pa.cl[-1], float), np.asarray(pb.cl[0], float)
        v = b[:2] - a[:2]
        L = float(np.hypot(*v))
        if L < 1e-9:
            continue
        d = v / L
        c = np.array([-d[1], d[0]])
        _, CL, CC, T, _ = _adaptive_line(ctx, a[:2], d, c, 0.0, 0.0, L)
        if len(CL) <= 2:
            continue
        pa.cl = np.concatenate([pa.cl, CL[1:-1]])
        pa.cc = np.concatenate([pa.cc, np.where(T[1:-1, None], CC[1:-1], np.nan)])
        pa.on_design = np.concatenate([np.asarray(pa.on_design, bool), np.asarray(T[1:-1], bool)])


def _formula_side_step(ctx, n, along, across, kappa):
    """Arc side step from the DESIGN.md formulas with the cutter's effective radius across."""
    R, r, h = ctx.R, ctx.r, ctx.h * 0.9
    if ctx.kind == "ball":
        s = sf.side_step(R, h, kappa)
    else:
        t = across / np.linalg.norm(across, axis=1, keepdims=True)
        t = t - n * np.sum(t * n, axis=1, keepdims=True)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        theta = np.arccos(np.clip(n[:, 2], -1, 1))
        zdir = np.array([0.0, 0.0, 1.0])
        es = zdir[None, :] - n * n[:, 2:3]
        nes = np.linalg.norm(es, axis=1, keepdims=True)
        es = np.where(nes > 1e-9, es / np.maximum(nes, 1e-12), 0.0)
        cb = np.abs(np.sum(t * es, axis=1))
        beta = np.arccos(np.clip(cb, 0, 1))
        kt = sf.cutter_normal_curvature(R, r, theta, beta)
        with np.errstate(divide="ignore"):
            Reff = np.where(kt > 0, 1.0 / kt, np.inf)
        s = np.asarray(sf.side_step(Reff, h, kappa), float)
        flatcap = 2 * (R - r) + (sf.side_step_flat(r, h) if r > 0 else 0.0)
        s = np.minimum(np.where(np.isfinite(s), s, flatcap), max(flatcap, 1e-3))
        if ctx.kind == "flat":
            # sharp corner across a slope: staircase bound (horizontal step -> arc)
            tz = np.abs(t[:, 2])
            th = np.sqrt(np.maximum(1 - tz * tz, 1e-12))
            s = np.minimum(s, sf.staircase_side_step(h, tz / th, n[:, 2]) / th)
    s = np.where(np.isfinite(s) & (s > 0), s, sf.side_step_flat(min(R, max(r, 1e-3)), h))
    return s


def _adaptive_iso(ctx, pi, patch, direction, par, orient):
    """Adaptive CC sampling of an iso-curve; CL by normal offset (ball) / contact offset,
    heights guarded by the drop-cutter; chord checks against the guarded CL curve."""
    def cl_at(t):
        t = np.asarray(t, float)
        uu, ww = (np.full_like(t, par), t) if direction == "u" else (t, np.full_like(t, par))
        dd = patch.evaluate(uu, ww, order=1)
        cr = np.cross(dd.Su, dd.Sw) * orient
        n = cr / np.linalg.norm(cr, axis=1, keepdims=True)
        if ctx.kind == "ball":
            cl = ball_cl(dd.S, n, ctx.R)
        else:
            cl = bull_cl_offset(dd.S, n, ctx.R, ctx.r)
        guard = ctx.cl_z(cl[:, 0], cl[:, 1])
        lifted = guard.z > cl[:, 2] + 1e-7
        cl[:, 2] = np.maximum(cl[:, 2], guard.z)
        return cl, dd.S, lifted

    n0 = 8
    t = np.linspace(0, 1, n0 + 1)
    CL, CC, _ = cl_at(t)
    fr = np.array([0.25, 0.5, 0.75])
    for _ in range(30):
        a, b = t[:-1], t[1:]
        chord = CL[:-1, None, :] + (CL[1:] - CL[:-1])[:, None, :] * fr[None, :, None]
        gouge, dev = _iso_chord_dev(ctx, chord)
        bad = ((gouge > ctx.gouge_budget) | (dev > ctx.excess_budget)) & ((b - a) > 1e-6)
        if not np.any(bad):
            break
        tm = 0.5 * (a[bad] + b[bad])
        cm, ccm, _ = cl_at(tm)
        t = np.concatenate([t, tm])
        o = np.argsort(t)
        t = t[o]
        CL = np.concatenate([CL, cm])[o]
        CC = np.concatenate([CC, ccm])[o]
    fr7 = np.arange(1, 8) / 8.0
    a, b = t[:-1], t[1:]
    chord = CL[:-1, None, :] + (CL[1:] - CL[:-1])[:, None, :] * fr7[None, :, None]
    g, e = _iso_chord_dev(ctx, chord)
    g, e = float(np.max(g, initial=0.0)), float(np.max(e, initial=0.0))
    ctx.worst_dev = max(ctx.worst_dev, g, e)
    ctx.worst_gouge = max(ctx.worst_gouge, g)
    ctx.worst_excess = max(ctx.worst_excess, e)
    return t, CL, CC, np.ones(t.size, bool)


def _iso_chord_dev(ctx, chord):
    """Deviation of the straight CL moves from the true tool path, per segment (rows): at the
    chord's interior points the drop-cutter height at the same xy, the chord below it (gouge
    side) or above it (excess side), vertically.  Measured against the drop at the chord's own
    xy, not against the offset CL curve at the same parameter: a bull's or flat's offset CL
    jumps by 2(R - r) across a point with a vertical normal (a crest) while the tool path
    does not."""
    sh = chord.shape[:-1]
    zt = ctx.cl_z(chord[..., 0].reshape(-1), chord[..., 1].reshape(-1)).z.reshape(sh)
    dz = zt - chord[..., 2]
    return np.max(np.maximum(dz, 0.0), axis=-1), np.max(np.maximum(-dz, 0.0), axis=-1)
