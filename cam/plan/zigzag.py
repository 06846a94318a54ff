"""The zig-zag strategy: parallel vertical planes at an angle, passes alternating direction,
spaced by the side-step search and the wall cap.

Part of :mod:`cam.plan.planner` (see its docstring for the method).
"""
from __future__ import annotations
import math
import numpy as np
from cam.plan.forward import _Ctx, _adaptive_line
from cam.plan.sidestep import (_Section, _along_wall, _first_candidates, _initial_side_step,
                               _scallop_between, _sections_from_drop, _side_step_search)
from cam.plan.toolpath import PlanError, PlanPass
from cam.plan.walls import _edge_wall_shift, _wall_info, hold_walls, plan_wall_excess, wall_samples


def _interp_error(ctx, d, P, CL, CC, T, ps, inside):
    """Error (mm) of the linear interpolation between the along-samples ``ps`` of a pass's CL
    heights, against its true polyline, where the tool axis is over the design.  The intervals
    between samples where the pass touches a steep wall along it (:func:`_along_wall`) are left
    out: there the cross-section model, which this error corrects, is not used (the walls are
    measured exactly on the planned passes)."""
    inr = (P >= ps[0]) & (P <= ps[-1]) & inside
    err = np.abs(np.interp(P, ps, np.interp(ps, P, CL[:, 2])) - CL[:, 2])
    k = np.clip(np.searchsorted(ps, P) - 1, 0, ps.size - 2)
    wall = np.zeros(P.size, bool)
    if np.any(T):
        hq = ctx.hf.query(CC[T, 0], CC[T, 1])
        wall[np.nonzero(T)[0]] = hq.inside & _along_wall(hq.normal, d)
    if np.any(wall):
        # the interval of each wall contact and its neighbours (the contact leads the axis)
        bad = np.unique(np.concatenate([k[wall] - 1, k[wall], k[wall] + 1]))
        inr &= ~np.isin(k, bad)
    return float(np.max(err[inr], initial=0.0))


def _zigzag(ctx: _Ctx, angle_deg: float, progress: bool):
    a = math.radians(angle_deg)
    d = np.array([math.cos(a), math.sin(a)])
    c = np.array([-math.sin(a), math.cos(a)])
    origin = np.zeros(2)
    pts = ctx.dc.pts[:, :2]
    if getattr(ctx.design, "loops", None):
        # trimmed faces: the seed samples stop a sampling step short of the trimming edges;
        # the footprint's extent includes the edges themselves (the boundary's samples)
        pts = np.concatenate([pts, ctx.boundary.xy])
    pp = pts[:, 0] * d[0] + pts[:, 1] * d[1]
    qq = pts[:, 0] * c[0] + pts[:, 1] * c[1]
    pmin, pmax, qmin, qmax = float(pp.min()), float(pp.max()), float(qq.min()), float(qq.max())
    R = ctx.R
    p0, p1 = pmin - R - ctx.overrun, pmax + R + ctx.overrun
    # along-samples for the side-step search (the footprint's along extent plus R each side).
    # The footprint's ends pmin, pmax are samples: the CL curve has a kink there (the tool
    # starts to leave the design), and samples straddling it would make the linear
    # interpolation of the candidate's heights (and its error, which comes off the side-step
    # budget) wrong over the design next to the ends.
    hs = min(0.5, R / 5.0)
    ni = max(int(math.ceil((pmax - pmin) / hs)), 6)
    ne = max(int(math.ceil(R / hs)), 1)
    ps = np.concatenate([np.linspace(pmin - R, pmin, ne + 1)[:-1], np.linspace(pmin, pmax, ni + 1),
                         np.linspace(pmax, pmax + R, ne + 1)[1:]])
    dmax = 2.0 * R * 0.98        # contacts farther apart than the tool's width leave stock
    passes, side, ccside = [], [], []
    worst_pred = 0.0
    # the first pass: a ball starts with its axis a radius outside the edge (it finishes walls
    # down to their foot); flat and bull-nose cutters with the axis on the edge (their flat
    # bottom reaches it)
    q = qmin - R if ctx.kind == "ball" else qmin
    prev_sec = None
    q_prev = None
    k = 0
    guess = _initial_side_step(ctx)
    hint = None              # the last side-step search's result
    qs_out = []              # cross positions of the emitted passes
    emitted = False
    # design points on steep walls along the pass (exact measure), their thickness when held
    wall_pts, wall_nrm, wall_t, wall_next = [], [], [], []
    lines = {}                      # passes planned ahead (the exact wall check), by q
    wsamples = wall_samples(ctx, d, c)

    def line_at(qq):
        if qq not in lines:
            P_, CL_, CC_, T_ = _adaptive_line(ctx, origin, d, c, qq, p0, p1)[:4]
            lines[qq] = (P_, CL_, CC_, T_, ctx.last_excess, ctx.last_inside)
        return lines[qq][:4]

    def take_line(qq):
        line_at(qq)
        P_, CL_, CC_, T_, ctx.last_excess, ctx.last_inside = lines.pop(qq)
        lines.clear()
        return P_, CL_, CC_, T_

    while True:
        P, CL, CC, T = take_line(q)
        e_fwd = ctx.last_excess
        # a pass whose tool never reaches into the design (it only grazes the boundary at
        # distance R) cuts nothing: not emitted, nor part of the envelope that bounds the next
        # pass's scallop
        emitted = bool(np.any(ctx.reaches(CL[:, 0], CL[:, 1], ctx.last_inside)))
        # the first pass that reaches the design, past the footprint's edge q = qmin: where it
        # climbs a steep wall, the cusp between the edge and its contact stands on the wall
        # (the cross-section model sees n_z of it only): the contact no farther than
        # sqrt(2 w h - h^2) along the wall from the edge, else the pass moves toward the edge
        if emitted and not passes and q > qmin + 1e-9:
            for _ in range(4):
                lim = _edge_wall_shift(_wall_info(ctx, d, c, origin, P, CL, CC, T, q), q, qmin,
                                       ctx.h - min(ctx.last_excess, 0.5 * ctx.h))
                if lim <= 1e-6:
                    break
                q = max(q - 1.05 * lim, q_prev + 1e-3 if q_prev is not None else qmin, qmin)
                P, CL, CC, T = take_line(q)
                e_fwd = ctx.last_excess
                emitted = bool(np.any(ctx.reaches(CL[:, 0], CL[:, 1], ctx.last_inside)))
        if emitted:
            fwd = (len(passes) % 2 == 0)
            passes.append(PlanPass(CL if fwd else CL[::-1], CC if fwd else CC[::-1], float(q),
                                   T if fwd else T[::-1]))
            qs_out.append(float(q))
        if progress:
            print(f"  pass {k + 1}: q = {q:.3f} mm, {len(P)} CL points"
                  + ("" if emitted else " (does not reach the design: not emitted)"), flush=True)
        # the programmed (polyline) heights of this pass at the along-samples; the side-step
        # search's first candidates are dropped in the same batch (each point's drop is its
        # own whatever the batch; the search finds them in the cache)
        qs_ = [q]
        if q < qmax + R - 1e-9:
            cap = min(dmax, qmax + R - q)
            qs_ = np.concatenate([[q], q + _first_candidates(min(guess, cap), cap, hint)])
        sec_true, _ = _sections_from_drop(ctx, origin, d, c, qs_, ps)
        cur = _Section(q, np.interp(ps, P, CL[:, 2]), sec_true.ccq[0], sec_true.touched[0])
        cur.polyline = (P, CL[:, 2])
        cur.polyline_cl = CL
        # the candidate pass is known at the along-samples only: the error of its linear
        # interpolation (measured on this pass, whose true polyline is known) and the forward
        # chord excess it will have (this pass's) come off the side-step budget
        e_int = _interp_error(ctx, d, P, CL, CC, T, ps, ctx.last_inside)
        h_side = ctx.h - min(e_fwd + e_int, 0.5 * ctx.h)
        # a pass that is not emitted cuts nothing (its rim grazes the footprint's edge line at
        # most): not part of the envelope that bounds the next pass's scallop
        secs = [s_ for s_ in (prev_sec, cur if emitted else None) if s_ is not None]
        if q >= qmax + R - 1e-9:
            break
        if q >= qmax - 1e-9:
            # the axis is past the edge: stop when the strip up to the edge is finished
            edge = _Section(qmax, np.full(ps.size, np.inf), np.full(ps.size, np.nan),
                            np.zeros(ps.size, bool))
            if _scallop_between(ctx, origin, d, c, ps, secs, cur, edge, qmin, qmax)[0] <= h_side:
                break
        cap = min(dmax, qmax + R - q)
        D, e_D, cand = _side_step_search(ctx, origin, d, c, ps, secs, cur, q, qmin, qmax,
                                         h_side, min(guess, cap), cap, hint=hint)
        hint = D                 # the next pass's search starts from this step
        if emitted:
            # on the steep walls along the pass: exact, against the next pass planned in full
            known = [p_.cl for p_ in passes[-4:]]
            hold = {}

            def recut(D_):
                hold["cand"] = _sections_from_drop(ctx, origin, d, c, q + D_, ps)[0]

            D, e_w, pts_w, nrm_w, t_w = hold_walls(ctx, wsamples, q, D, known, line_at, recut)
            if "cand" in hold:
                cand = hold["cand"]
                e_D = _scallop_between(ctx, origin, d, c, ps, secs, cur, cand, qmin, qmax,
                                       off_walls=True)[0]
            if e_w is not None:
                wall_pts.append(pts_w)
                wall_nrm.append(nrm_w)
                wall_t.append(t_w)
                wall_next.append(q + D)
        worst_pred = max(worst_pred, e_D + e_fwd)
        both = cur.touched[0] & cand.touched[0]
        if np.any(both) and emitted:
            ccside.append(np.abs(cand.ccq[0][both] - cur.ccq[0][both]))
        prev_sec = cur if emitted else None
        q_prev = q
        q = q + D
        k += 1
        if k > 20000:
            raise PlanError("too many passes (scallop too small for this tool?)")
    side = list(np.diff(qs_out))             # spacing between consecutive emitted passes
    if wall_pts:
        # a posteriori on the whole plan (every pass and link): the exact wall excess
        P_ = np.concatenate(wall_pts)
        # a point's thickness when held bounds its final one if the next pass it was held
        # against is part of the plan (the last pass's next one may not be emitted)
        bound = np.concatenate([t_ if qn in qs_out else np.full(t_.size, np.inf)
                                for t_, qn in zip(wall_t, wall_next)])
        ctx.wall_excess, i = plan_wall_excess(ctx, passes, P_, np.concatenate(wall_nrm), bound)
        worst_pred = max(worst_pred, ctx.wall_excess)
        if ctx.wall_excess > ctx.h:
            ctx.warnings.append(f"scallop {ctx.h} mm exceeded on a steep wall along the pass: "
                                f"{ctx.wall_excess:.4f} mm along the design normal at x="
                                f"{P_[i, 0]:.3f} y={P_[i, 1]:.3f} z={P_[i, 2]:.3f} (exact, on the "
                                f"planned passes)")
    return passes, side, (np.concatenate(ccside) if ccside else np.zeros(0)), worst_pred
