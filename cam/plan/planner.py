"""Finishing tool-path planning on a Bezier design for 3-axis ball, flat and bull-nose cutters.

Strategies
----------
``zigzag`` (the thesis's choice): the tool tip (CL) runs in parallel vertical planes at angle
``angle_deg`` to the x axis in xy; passes alternate direction and are linked at their ends,
outside the footprint.  Every CL height comes from the exact drop-cutter of
:mod:`cam.plan.cutter_location`, so every cutter is gouge-free by construction at the CL points; for
the ball the contact point found is the one whose normal offset CC + R n - R z is the tip (the
ball's CC -> CL).  ``isoparametric``: CC points on iso-parameter curves (constant u or w) of
each patch; ball CL by the normal offset, bull CL xy by the local contact offset; heights
guarded by the drop-cutter (the tool is lifted where the offset would gouge elsewhere); chords
checked against the drop-cutter height at their own xy; the links between passes (along the
patch edges) follow the adaptive drop-cutter CL line between the passes' ends, so they obey the
chord tolerance too.  Flat end mills are refused (the formula side step collapses for them).

Forward step (adaptive)
-----------------------
Along a pass the straight CL move between consecutive CL points must stay within the chord
tolerance delta of the true tool path (the drop-cutter CL curve).  The pass starts from
uniform nodes (at most ``max_forward_step`` apart) and every segment is checked at 1/4, 1/2 and
3/4 of its length against the true CL there; a segment whose deviation exceeds the budget is
halved, recursively.  Deviation below the true path (the tool lower than it should be: a
gouge) is held to ``0.95 delta``; above it (material left, adds to the scallop) to
``min(delta, h/10)``.  L = 2 sqrt(2 rho delta - delta^2) at the minimum radius is reported for
comparison only.  The last sweep re-checks every final segment at 7 interior points and reports
the worst deviation (``forward_deviation_mm``).

Side step
---------
The pass spacing is chosen so that the scallop across the feed stays below h everywhere along
the pass: for a candidate next plane the true CL heights are dropped along the pass, and in the
vertical cross-section at each sample the lower envelope of the previous, current and candidate
tool profiles (z_tip + height(|x - q|): the tool's silhouette, which bounds the swept envelope
from above) is compared with the design between the two contact points; the cusp where the two
profiles meet is solved exactly.  The excess (vertical times n_z, i.e. along the normal) must
stay below h minus the current pass's forward-chord excess.  The largest such spacing is found by
bisection, taken as the minimum over the pass (the smallest needed so that h holds everywhere).
For the ball on flat ground this is exactly s = 2 sqrt(2Rh - h^2); on cylinders it is the
convex/concave formula of :mod:`cam.plan.scallop_formulas` (tests show both).

Passes extend past the footprint: along the feed by R + ``overrun`` (the tool fully leaves the
design), across from q_min - R to where the last contact reaches q_max.  Outside the tool's
reach of the design the tip stays at a per-point floor, floor(x, y) = z_b - height(R), z_b the
height of the nearest point of the footprint boundary (the outer edges of the patches, those
not shared with another patch) and height(R) the cutter's profile height at its full radius (R
for a ball, 0 for a flat, r for a bull).  At the reach boundary the dropped tool's rim touches
the boundary edge at exactly that height, so the CL curve is continuous there (the adaptive
forward step converges on it), the tool never plunges below the edge outside the design, and
links never touch the design.  The floor applies only where the tool's disc misses the
footprint: where it reaches over the boundary by less than a few samples of the drop-cutter
(whose sampling can miss the sliver of design under such a disc; on a steep wall at the edge
that sliver holds a contact far above the floor), the contact is completed from the boundary by
:meth:`_Boundary.edge_drop`.  ``ToolPath.floor`` reports the lowest of these floors.  A pass
whose tool never reaches the design (one that only grazes the boundary at distance R, such as
the ball's first pass at q_min - R on a straight edge) is not emitted.

Gouge check: a ball/bull whose radius exceeds the minimum concave radius of the design is
reported with the location (``warnings``), or refused (``refuse_gouge=True``, InputError);
the drop-cutter then lifts the tool there, so the result is excess material, never a gouge.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

from cam.plan import scallop_formulas as sf
from cam.plan.cutter_location import (DropCutter, as_shape, ball_cl, bull_cl_offset, cutter_kind, cutter_spec,
                                 profile_height, xy_newton_step)
from cam.errors import InputError

__all__ = ["PlanPass", "ToolPath", "plan", "PlanError"]


_DEBUG = False
WALL_STEEP = 3.0      # a wall: design slope |n_xy| / n_z above this (as _wall_info's CL slope)
WALL_FMIN = 0.5       # facing along the pass: |n_xy . d| / |n_xy| at least this (within 60 deg)


class PlanError(InputError):
    """The requested plan cannot be made (tool too large for the design, bad options)."""


@dataclasses.dataclass
class PlanPass:
    cl: np.ndarray            # (N, 3) tool-tip positions in machining order
    cc: np.ndarray            # (N, 3) contact points (NaN where the tool touches nothing)
    offset: float             # zig-zag: cross coordinate q of the plane; iso: the parameter
    on_design: np.ndarray     # (N,) bool: the tool touches the design at this CL point


@dataclasses.dataclass
class ToolPath:
    design_name: str
    cutter: object
    strategy: str
    angle_deg: float
    tolerance: float
    scallop: float
    passes: list
    clearance: float
    floor: float
    side_steps: np.ndarray          # spacing between consecutive passes (xy, mm) (zig-zag)
    cc_side_steps: np.ndarray       # distance between CC points of adjacent passes, per sample
    forward_deviation: float        # worst deviation of a straight CL move from the true path
    forward_gouge_side: float       # worst deviation below the true path (tool too low)
    forward_excess_side: float      # worst deviation above
    predicted_scallop: float        # worst scallop (mm): the side-step search's estimate off
                                    # the steep walls along the pass, exact on them (wall_excess)
    min_radius_of_curvature: Optional[float]
    min_concave_radius: Optional[float]
    warnings: list
    feed: float = 1000.0
    plunge_feed: float = 300.0
    spindle: float = 10000.0
    tool_number: int = 1
    design_analysis: Optional[dict] = None
    wall_excess: Optional[float] = None   # exact worst thickness (mm, along the design normal)
                                          # on steep walls along the pass, on the planned passes

    # --------------------------------------------------------------------- derived data
    def cl_polyline(self) -> np.ndarray:
        """All CL points in machining order (passes concatenated; links are straight moves)."""
        return np.concatenate([p.cl for p in self.passes]) if self.passes else np.zeros((0, 3))

    def forward_steps(self, on_design_only: bool = True) -> np.ndarray:
        out = []
        for p in self.passes:
            L = np.linalg.norm(np.diff(p.cl, axis=0), axis=1)
            if on_design_only:
                m = p.on_design[1:] | p.on_design[:-1]
                L = L[m]
            out.append(L)
        return np.concatenate(out) if out else np.zeros(0)

    def cc_points(self) -> int:
        return int(sum(int(np.count_nonzero(p.on_design)) for p in self.passes))

    def stats(self, program=None, file_bytes=None, gcode_blocks=None) -> dict:
        """The rows of the thesis's table 5-2 for this plan (program: a parsed sim.gcode
        Program of the written file, for blocks/time)."""
        fs = self.forward_steps()
        ss = self.side_steps
        cs = self.cc_side_steps

        def mmm(a):
            a = np.asarray(a, float)
            a = a[np.isfinite(a)]
            if a.size == 0:
                return {"min": None, "mean": None, "max": None}
            return {"min": float(a.min()), "mean": float(a.mean()), "max": float(a.max())}

        cl = self.cl_polyline()
        segs = sum(max(len(p.cl) - 1, 0) for p in self.passes) + max(len(self.passes) - 1, 0)
        length = float(np.linalg.norm(np.diff(cl, axis=0), axis=1).sum()) if len(cl) > 1 else 0.0
        out = {
            "design": self.design_name,
            "cutter": cutter_spec(self.cutter),
            "strategy": self.strategy,
            "angle_deg": self.angle_deg,
            "tolerance_mm": self.tolerance,
            "scallop_mm": self.scallop,
            "cc_points": self.cc_points(),
            "segments": int(segs),
            "passes": len(self.passes),
            "path_length_mm": length,
            "forward_step_mm": mmm(fs),
            "side_step_mm": mmm(ss),
            "cc_side_step_mm": mmm(cs),
            "forward_deviation_mm": self.forward_deviation,
            "predicted_scallop_mm": self.predicted_scallop,
            "min_radius_of_curvature_mm": self.min_radius_of_curvature,
            "min_concave_radius_mm": self.min_concave_radius,
            "warnings": list(self.warnings),
        }
        if program is not None:
            from cam.moves import machining_time, move_counts, path_lengths
            out["gcode_blocks"] = gcode_blocks
            out["machining_time_s"] = float(machining_time(program.moves))
            pl = path_lengths(program.moves)
            out["path_length_mm"] = float(pl["feed"] + pl["rapid"])
            out["path_length_feed_mm"] = float(pl["feed"])
            out["moves"] = move_counts(program.moves)
        else:
            out["gcode_blocks"] = gcode_blocks
            out["machining_time_s"] = self.estimate_time()
        out["file_bytes"] = file_bytes
        return out

    def estimate_time(self, rapid_rate: float = 5000.0) -> float:
        cl = self.cl_polyline()
        if len(cl) < 2:
            return 0.0
        L = float(np.linalg.norm(np.diff(cl, axis=0), axis=1).sum())
        return 60.0 * L / self.feed


# ============================================================================ planning
def plan(design, cutter, tolerance: float, scallop: float, strategy: str = "zigzag",
         angle_deg: float = 0.0, *, max_forward_step: Optional[float] = None,
         overrun: float = 0.5, clearance: Optional[float] = None, feed: float = 1000.0,
         plunge_feed: Optional[float] = None, spindle: float = 10000.0, tool_number: int = 1,
         iso_direction: str = "u", refuse_gouge: bool = False, heightfield=None,
         dropcutter=None, progress: bool = False) -> ToolPath:
    """Plan a finishing path on ``design`` for ``cutter`` (radius, corner attributes).

    tolerance: chord tolerance delta (mm); scallop: scallop height h (mm).
    """
    if not (tolerance > 0 and math.isfinite(tolerance)):
        raise PlanError(f"tolerance must be a positive number of mm, got {tolerance!r}")
    if not (scallop > 0 and math.isfinite(scallop)):
        raise PlanError(f"scallop must be a positive number of mm, got {scallop!r}")
    if strategy not in ("zigzag", "isoparametric"):
        raise PlanError(f"unknown strategy {strategy!r} (zigzag or isoparametric)")
    shape = as_shape(cutter)
    R, r = shape.radius, shape.corner
    if strategy == "isoparametric" and cutter_kind(shape) == "flat":
        # its formula side step collapses for a flat end (measured: 5,002 passes, a 2.15 mm
        # scallop and a 0.88 mm gouge on a convex cylinder of radius 8 mm at 0.01 / 0.03 mm)
        raise PlanError("the isoparametric strategy does not support flat end mills (use "
                        "--strategy zigzag, or a ball or bull-nose cutter)")
    if scallop >= R:
        raise PlanError(f"scallop {scallop} mm must be smaller than the tool radius {R} mm")
    from cam.design.differential import analyze_design
    from cam.design.heightfield import HeightField

    warnings: list[str] = []
    ana = analyze_design(design, grid=49)
    rmin = ana.get("min_radius_of_curvature_mm")
    rcon = ana.get("min_concave_radius_mm")
    if rcon is not None and rcon < R:
        at = ana.get("min_concave_at") or {}
        xyz = at.get("xyz")
        where = f" at x={xyz[0]:.3f} y={xyz[1]:.3f} z={xyz[2]:.3f}" if xyz else ""
        msg = (f"tool radius {R:g} mm exceeds the minimum concave radius of curvature "
               f"{rcon:.4g} mm{where}: the tool cannot reach the bottom there; the drop-cutter "
               f"lifts it (no gouge) and leaves material")
        if refuse_gouge:
            raise PlanError(msg, file=getattr(design, "source", None))
        warnings.append(msg)
    hf = heightfield if heightfield is not None else HeightField(design)
    dc = dropcutter if dropcutter is not None else DropCutter(design, shape)
    b = design.bounds
    floor = float(b[0, 2] - profile_height(R, R, r))
    boundary = _Boundary(design, float(profile_height(R, R, r)))
    if clearance is None:
        clearance = float(b[1, 2] + max(5.0, R))
    Lmax = float(max_forward_step) if max_forward_step else float(min(2.0, R))
    ctx = _Ctx(design, shape, hf, dc, tolerance, scallop, floor, Lmax, overrun, warnings, boundary)
    if strategy == "zigzag":
        passes, side, ccside, worst_pred = _zigzag(ctx, angle_deg, progress)
    else:
        passes, side, ccside, worst_pred = _isoparametric(ctx, iso_direction, progress)
    # one line for the passes whose scallop could not be met (steep walls across the feed)
    nr = [w for w in warnings if w.startswith("scallop ") and "not reachable" in w]
    if len(nr) > 1:
        worst = max(float(w.split("estimated ")[1].split(" mm")[0]) for w in nr)
        qs = [float(w.split("q=")[1].split(" mm")[0]) for w in nr]
        warnings[:] = [w for w in warnings if w not in nr] + [
            f"scallop {scallop} mm not reachable on {len(nr)} passes (cross positions "
            f"{min(qs):.3f}..{max(qs):.3f} mm; worst estimate {worst:.4f} mm): steep walls across "
            f"the feed; try another --angle"]
    return ToolPath(
        design_name=design.name, cutter=cutter, strategy=strategy, angle_deg=float(angle_deg),
        tolerance=float(tolerance), scallop=float(scallop), passes=passes,
        clearance=float(clearance), floor=boundary.min_floor, side_steps=np.asarray(side, float),
        cc_side_steps=np.asarray(ccside, float), forward_deviation=ctx.worst_dev,
        forward_gouge_side=ctx.worst_gouge, forward_excess_side=ctx.worst_excess,
        predicted_scallop=float(worst_pred), wall_excess=ctx.wall_excess, min_radius_of_curvature=rmin,
        min_concave_radius=rcon, warnings=warnings, feed=float(feed),
        plunge_feed=float(plunge_feed if plunge_feed else feed / 3.0), spindle=float(spindle),
        tool_number=int(tool_number), design_analysis=ana)


class _Boundary:
    """The footprint boundary of a design: the outer edges of its patches (edges not shared with
    another patch) sampled about every ``step`` mm, xy in a KD-tree, with their heights."""

    def __init__(self, design, h_rim: float, step: float = 0.05):
        from scipy.spatial import cKDTree

        edges = []
        for k, p in enumerate(design.patches):
            P = np.asarray(p.points, float)[..., :3]
            legs = [np.linalg.norm(np.diff(P[0], axis=0), axis=-1).sum(),
                    np.linalg.norm(np.diff(P[-1], axis=0), axis=-1).sum(),
                    np.linalg.norm(np.diff(P[:, 0], axis=0), axis=-1).sum(),
                    np.linalg.norm(np.diff(P[:, -1], axis=0), axis=-1).sum()]
            L = float(np.nanmax(legs)) if np.any(np.isfinite(legs)) else 1.0
            n = int(np.clip(np.ceil(2.0 * L / step), 16, 20000)) + 1
            t = np.linspace(0.0, 1.0, n)
            o, l = np.zeros(n), np.ones(n)
            for uu, ww in ((o, t), (l, t), (t, o), (t, l)):
                S = p.evaluate(uu, ww, order=0).S
                ok = np.all(np.isfinite(S), axis=1)
                S = S[ok]
                if len(S) < 2 or np.linalg.norm(np.diff(S, axis=0), axis=1).sum() < 1e-9:
                    continue                     # a degenerate (collapsed) edge
                edges.append((k, S, np.column_stack([np.full(len(S), k), uu[ok], ww[ok],
                                                     np.full(len(S), 1.0 / (n - 1))])))
        # an edge is shared when all its samples lie on another patch's edges
        keep, keep_par = [], []
        for i, (k, S, par) in enumerate(edges):
            others = [T for j, (kk, T, _) in enumerate(edges) if kk != k]
            shared = False
            if others:
                O = np.concatenate(others)
                seg = float(np.max(np.linalg.norm(np.diff(S, axis=0), axis=1)))
                Omax = max(float(np.max(np.linalg.norm(np.diff(T, axis=0), axis=1))) for T in others)
                dist, _ = cKDTree(O).query(S)
                shared = bool(np.max(dist) <= 0.6 * max(seg, Omax) + 1e-9)
            if not shared:
                keep.append(S)
                keep_par.append(par)
        if not keep:                             # (cannot happen for a bounded surface)
            keep = [S for _, S, _ in edges]
            keep_par = [par for _, _, par in edges]
        B = np.concatenate(keep)
        self.xy, self.z = B[:, :2], B[:, 2]
        par = np.concatenate(keep_par)
        # each sample's patch, parameters (u, w) and the parameter step of its edge sampling
        self.patch, self.u, self.w, self.dt = par[:, 0].astype(np.int64), par[:, 1], par[:, 2], par[:, 3]
        self.h_rim = float(h_rim)
        self.tree = cKDTree(self.xy)
        self.min_floor = float(np.min(self.z) - self.h_rim)

    def nearest(self, x, y):
        """(distance in xy, height) of the nearest boundary point of each (x, y)."""
        dist, j = self.tree.query(np.column_stack([np.ravel(x), np.ravel(y)]))
        return dist, self.z[j]

    def floor(self, x, y):
        """floor(x, y) = z of the nearest boundary point - height(R)."""
        return self.nearest(x, y)[1] - self.h_rim

    def lower_bound(self, x, y, R, r, k: int = 12):
        """Contact heights from the boundary samples alone: (distance to the nearest sample,
        max over the ``k`` nearest of z_b - height(|b_xy - c|) (-inf where none is within R),
        indices (N, k) of those samples, column of the best)."""
        N = np.size(x)
        kk = int(min(k, self.xy.shape[0]))
        dist, j = self.tree.query(np.column_stack([np.ravel(x), np.ravel(y)]), k=kk)
        dist, j = dist.reshape(N, kk), np.minimum(j.reshape(N, kk), self.xy.shape[0] - 1)
        val = np.where(dist <= R, self.z[j] - profile_height(dist, R, r), -np.inf)
        best = np.argmax(val, axis=1)
        return dist[:, 0], val[np.arange(N), best], j, best

    def edge_drop(self, design, R, r, x, y, hf=None, rounds: int = 40, rim_rounds: int = 24):
        """Drop-cutter contact of a tool whose disc (radius R, centre (x, y)) reaches over the
        footprint boundary, found from the boundary: the highest tip position
        max p_z - height(|p_xy - c|) over the design points p under the disc.  It finds the
        contact however thin the part of the footprint under the disc (a sampled drop-cutter
        misses the sliver that a tool reaching just over the edge covers; on a steep wall at
        the edge that sliver holds a contact far above the floor).

        The maximum lies inside the region under the disc, on the footprint boundary or on the
        disc's rim: a pattern search on the patch parameters (clipped to the patch, so it runs
        along the edge), seeded at the nearest boundary sample and at the best of the nearest
        ones, and a zoom search on the rim's angle about the direction of the nearest sample
        (the rim point found by Newton on the patch; the region ends in a cusp at the rim that
        the pattern search cannot enter).  Returns (z, patch, u, w); z = -inf where no
        boundary sample lies within R."""
        x = np.asarray(x, float).reshape(-1)
        y = np.asarray(y, float).reshape(-1)
        N = x.size
        d0, _, jn, jbest = self.lower_bound(x, y, R, r)
        ar = np.arange(N)
        single = len(design.patches) == 1

        def ev(pp, uu, ww, order=0):
            return (design.patches[0].evaluate(uu, ww, order=order) if single
                    else design.evaluate(pp, uu, ww, order=order))

        def value(xx, yy, pp, uu, ww):
            S = ev(pp, uu, ww).S
            v = S[..., 2] - profile_height(np.hypot(S[..., 0] - xx, S[..., 1] - yy), R, r)
            return np.where(np.isfinite(v), v, -np.inf)

        g = np.linspace(-1.0, 1.0, 5)
        G0, G1 = [a.reshape(-1) for a in np.meshgrid(g, g, indexing="ij")]
        bz = np.full(N, -np.inf)
        bp, bu, bw = np.zeros(N, np.int64), np.zeros(N), np.zeros(N)
        js0 = jn[:, 0]
        for js in (js0, jn[ar, jbest]):
            sel = np.nonzero(np.ones(N, bool) if js is js0 else (js != js0))[0]
            if sel.size == 0:
                continue
            pt, u, w = self.patch[js[sel]], self.u[js[sel]].copy(), self.w[js[sel]].copy()
            best = value(x[sel], y[sel], pt, u, w)
            du = 2.0 * self.dt[js[sel]]
            dw = du.copy()
            act = np.isfinite(best)
            for _ in range(rounds):
                ia = np.nonzero(act)[0]
                if ia.size == 0:
                    break
                cu = np.clip(u[ia, None] + G0[None, :] * du[ia, None], 0.0, 1.0)
                cw = np.clip(w[ia, None] + G1[None, :] * dw[ia, None], 0.0, 1.0)
                v = value(x[sel][ia, None], y[sel][ia, None],
                          np.broadcast_to(pt[ia, None], cu.shape), cu, cw)
                jj = np.argmax(v, axis=1)
                ai = np.arange(ia.size)
                vb = v[ai, jj]
                imp = vb > best[ia]
                best[ia] = np.where(imp, vb, best[ia])
                u[ia] = np.where(imp, cu[ai, jj], u[ia])
                w[ia] = np.where(imp, cw[ai, jj], w[ia])
                # keep the step while it improves (it can walk along a thin sliver), halve it
                # when the centre is best
                f = np.where(imp, 1.0, 0.5)
                du[ia] *= f
                dw[ia] *= f
                act[ia] = du[ia] > 1e-10
            better = best > bz[sel]
            ib = sel[better]
            bz[ib], bp[ib], bu[ib], bw[ib] = best[better], pt[better], u[better], w[better]
        # the rim: angle t about the direction of the nearest sample, rim point by Newton
        hR = float(profile_height(R, R, r))
        t = np.arctan2(self.xy[js0, 1] - y, self.xy[js0, 0] - x)
        half = 1.5 * np.arccos(np.clip(d0 / R, -1.0, 1.0)) + 0.02
        pt, u0, w0 = self.patch[js0], self.u[js0].copy(), self.w[js0].copy()
        rz = np.full(N, -np.inf)
        gk = np.linspace(-1.0, 1.0, 9)
        P = np.broadcast_to(pt[:, None], (N, gk.size))
        for it in range(rim_rounds):
            tt = t[:, None] + half[:, None] * gk[None, :]
            tx, ty = x[:, None] + R * np.cos(tt), y[:, None] + R * np.sin(tt)
            if it == 0 and hf is not None:
                # first round from the exact height field (robust on steep walls, where Newton
                # from the edge sample can fail), then Newton from the best point so far
                q = hf.query(tx, ty)
                P = np.where(q.inside, q.patch, P)
                uu = np.where(q.inside, q.u, u0[:, None])
                ww = np.where(q.inside, q.w, w0[:, None])
            else:
                uu = np.broadcast_to(u0[:, None], tt.shape).copy()
                ww = np.broadcast_to(w0[:, None], tt.shape).copy()
                P = np.broadcast_to(pt[:, None], tt.shape)
            for _ in range(2 if (it == 0 and hf is not None) else 4):
                dd = ev(P, uu, ww, order=1)
                su, sw = xy_newton_step(dd.Su, dd.Sw, dd.S[..., 0] - tx, dd.S[..., 1] - ty, 0.1)
                uu = np.clip(uu - su, 0.0, 1.0)
                ww = np.clip(ww - sw, 0.0, 1.0)
            S = ev(P, uu, ww).S
            ok = np.hypot(S[..., 0] - tx, S[..., 1] - ty) < 1e-9
            v = np.where(ok & np.isfinite(S[..., 2]), S[..., 2] - hR, -np.inf)
            jj = np.argmax(v, axis=1)
            vb = v[ar, jj]
            imp = vb > rz
            rz = np.where(imp, vb, rz)
            t = np.where(imp, tt[ar, jj], t)
            pt = np.where(imp, P[ar, jj], pt)
            u0 = np.where(imp, uu[ar, jj], u0)
            w0 = np.where(imp, ww[ar, jj], w0)
            half = np.where(imp & (jj != gk.size // 2), half * 0.7, half * 0.5)
        better = rz > bz
        bz = np.where(better, rz, bz)
        bp = np.where(better, pt, bp)
        bu = np.where(better, u0, bu)
        bw = np.where(better, w0, bw)
        return bz, bp, bu, bw


class _Ctx:
    def __init__(self, design, shape, hf, dc, delta, h, floor, Lmax, overrun, warnings, boundary):
        self.design, self.shape, self.hf, self.dc = design, shape, hf, dc
        self.boundary = boundary
        self.delta, self.h, self.floor, self.Lmax, self.overrun = delta, h, floor, Lmax, overrun
        self.warnings = warnings
        self.R, self.r = shape.radius, shape.corner
        self.kind = cutter_kind(shape)
        self.gouge_budget = 0.95 * delta
        self.excess_budget = 0.95 * min(delta, 0.1 * h)
        self.min_seg = 1e-6
        self.worst_dev = 0.0
        self.worst_gouge = 0.0
        self.worst_excess = 0.0
        self.wall_excess = None      # exact worst excess on steep walls along the pass (mm)

    def H(self, d):
        return profile_height(d, self.R, self.r)

    # true CL height (drop-cutter; where the tool reaches nothing, the per-point floor)
    def cl_z(self, x, y):
        x = np.atleast_1d(np.asarray(x, float)).reshape(-1)
        y = np.atleast_1d(np.asarray(y, float)).reshape(-1)
        fl = np.full(x.size, self.floor)
        res = self.dc.drop(x, y, floor=fl)
        # where the disc reaches over the footprint boundary by less than a few samples of the
        # drop-cutter, its sampling can miss the contact (or the whole sliver of design under
        # the disc): the contact found from the boundary is taken where it is higher
        dist, lb, jn, _ = self.boundary.lower_bound(x, y, self.R, self.r)
        zb = self.boundary.z[jn[:, 0]]
        near = (dist < self.R) & (~res.touched | (lb > res.z + 1e-12))
        if np.any(near):
            i = np.nonzero(near)[0]
            ez, ep, eu, ew = self.boundary.edge_drop(self.design, self.R, self.r, x[i], y[i], self.hf)
            win = ez > np.where(res.touched[i], res.z[i], -np.inf)
            if np.any(win):
                iw = i[win]
                z, patch, u, w = res.z.copy(), res.patch.copy(), res.u.copy(), res.w.copy()
                touched, cc = res.touched.copy(), res.cc.copy()
                z[iw], patch[iw], u[iw], w[iw] = np.maximum(ez[win], fl[iw]), ep[win], eu[win], ew[win]
                touched[iw] = True
                cc[iw] = self.design.evaluate(patch[iw], u[iw], w[iw], order=0).S
                res = res._replace(z=z, patch=patch, u=u, w=w, touched=touched, cc=cc)
        off = ~res.touched
        if np.any(off):
            # out of reach: the boundary is farther than R, so the tool touches nothing at
            # any height; within reach the drop is >= this floor (the nearest boundary point
            # is within R and height() grows with the distance)
            fl[off] = zb[off] - self.boundary.h_rim
            res = res._replace(z=np.where(off, fl, res.z))
        return res

    def reaches(self, x, y, inside):
        """Whether the tool at (x, y) reaches into the design (more than grazing its boundary
        at distance R)."""
        dist, _ = self.boundary.nearest(x, y)
        return np.asarray(inside, bool) | (dist < self.R * (1.0 - 1e-9) - 1e-9)


# ---------------------------------------------------------------------------- forward step
def _chord_dev(pa, za, pb, zb, pt, zt):
    """Distance of true CL points (pt, zt) (rows: segments) from the straight segments
    (pa, za)-(pb, zb) in the pass plane, split into (below the true path: gouge side,
    above: excess side).  Euclidean, so a vertical move at a jump of the CL curve counts as
    the small horizontal distance it really has."""
    ax, az = pa[:, None], za[:, None]
    vx, vz = (pb - pa)[:, None], (zb - za)[:, None]
    L2 = vx * vx + vz * vz
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.clip(((pt - ax) * vx + (zt - az) * vz) / np.where(L2 > 0, L2, 1.0), 0.0, 1.0)
    dist = np.hypot(pt - (ax + t * vx), zt - (az + t * vz))
    with np.errstate(invalid="ignore", divide="ignore"):
        zc = az + vz * np.where(vx != 0, (pt - ax) / np.where(vx != 0, vx, 1.0), 0.5)
    below = zt > zc
    return np.where(below, dist, 0.0), np.where(below, 0.0, dist)


def _insert_points(P, Z, CC, T, pm, rt, j):
    """Insert pass parameters ``pm`` (drop results ``rt`` at indices ``j``) into the sorted CL
    polyline (P, Z, CC, T); returns the new arrays and the sorting permutation used."""
    newP = np.concatenate([P, pm])
    order = np.argsort(newP, kind="stable")
    return (newP[order], np.concatenate([Z, rt.z[j]])[order],
            np.concatenate([CC, rt.cc[j]])[order],
            np.concatenate([T, rt.touched[j]])[order], order)


def _adaptive_line(ctx: _Ctx, origin, d, q_dir, q, p0, p1):
    """Adaptive CL polyline along the line origin + p d + q c, p in [p0, p1]."""
    n0 = max(int(math.ceil((p1 - p0) / ctx.Lmax)), 1)
    P = np.linspace(p0, p1, n0 + 1)

    def xy(p):
        return origin[0] + p * d[0] + q * q_dir[0], origin[1] + p * d[1] + q * q_dir[1]

    res = ctx.cl_z(*xy(P))
    Z, CC, T = res.z, res.cc, res.touched
    todo = np.ones(P.size - 1, dtype=bool)
    fr = np.array([0.25, 0.5, 0.75])
    for _ in range(64):
        idx = np.nonzero(todo)[0]
        if idx.size == 0:
            break
        a, bb = P[idx], P[idx + 1]
        pt = a[:, None] + (bb - a)[:, None] * fr[None, :]
        rt = ctx.cl_z(*xy(pt.reshape(-1)))
        zt = rt.z.reshape(pt.shape)
        gouge, excess = _chord_dev(P[idx], Z[idx], P[idx + 1], Z[idx + 1], pt, zt)
        gouge, excess = gouge.max(axis=1), excess.max(axis=1)
        bad = ((gouge > ctx.gouge_budget) | (excess > ctx.excess_budget)) & ((bb - a) > 2 * ctx.min_seg)
        if not np.any(bad):
            break
        j = np.nonzero(bad)[0] * 3 + 1          # the midpoint results, already computed
        pm = pt.reshape(-1)[j]
        P, Z, CC, T, order = _insert_points(P, Z, CC, T, pm, rt, j)
        flag = np.concatenate([np.zeros(Z.size - pm.size, bool), np.ones(pm.size, bool)])[order]
        todo = np.zeros(P.size - 1, dtype=bool)
        pos = np.nonzero(flag)[0]
        todo[pos - 1] = True
        todo[np.minimum(pos, P.size - 2)] = True
    # final verification at 7 interior points of every segment; split any that fail
    fr7 = np.arange(1, 8) / 8.0
    check = np.ones(P.size - 1, dtype=bool)
    G = np.zeros(P.size - 1)
    E = np.zeros(P.size - 1)
    for _ in range(12):
        idx = np.nonzero(check)[0]
        a, bb = P[idx], P[idx + 1]
        pt = a[:, None] + (bb - a)[:, None] * fr7[None, :]
        rt = ctx.cl_z(*xy(pt.reshape(-1)))
        zt = rt.z.reshape(pt.shape)
        gg, ee = _chord_dev(P[idx], Z[idx], P[idx + 1], Z[idx + 1], pt, zt)
        G[idx], E[idx] = gg.max(axis=1), ee.max(axis=1)
        bad = ((G[idx] > ctx.delta) | (E[idx] > ctx.excess_budget / 0.95)) & ((bb - a) > 2 * ctx.min_seg)
        if not np.any(bad):
            break
        j = np.nonzero(bad)[0] * 7 + 3
        pm = pt.reshape(-1)[j]
        P, Z, CC, T, order = _insert_points(P, Z, CC, T, pm, rt, j)
        nold = Z.size - pm.size
        inv = np.empty(order.size, dtype=np.int64)
        inv[order] = np.arange(order.size)
        G2 = np.zeros(P.size - 1)
        E2 = np.zeros(P.size - 1)
        old_seg = np.arange(nold - 1)
        G2[inv[old_seg]] = G        # unsplit segments keep their verified values
        E2[inv[old_seg]] = E
        G, E = G2, E2
        flag = np.zeros(P.size, dtype=bool)
        flag[inv[nold:]] = True
        check = np.zeros(P.size - 1, dtype=bool)
        pos = np.nonzero(flag)[0]
        check[pos - 1] = True
        check[np.minimum(pos, P.size - 2)] = True
    g = float(np.max(G)) if G.size else 0.0
    e = float(np.max(E)) if E.size else 0.0
    ctx.worst_gouge = max(ctx.worst_gouge, g)
    ctx.worst_excess = max(ctx.worst_excess, e)
    ctx.worst_dev = max(ctx.worst_dev, g, e)
    X, Y = xy(P)
    CL = np.column_stack([X, Y, Z])
    # the excess that matters for the scallop: where the tool axis is over the design
    ins = ctx.hf.query(X, Y).inside
    ctx.last_inside = ins
    segin = ins[:-1] & ins[1:]
    ctx.last_excess = float(np.max(E[segin], initial=0.0))
    return P, CL, CC, T, max(e, 0.0)


# ---------------------------------------------------------------------------- side step
class _Section:
    """CL heights of one or more passes (axis 0: candidates) at the along-samples, with the
    cross coordinate of each contact point (NaN where the tool touches nothing)."""

    def __init__(self, q, z, ccq, touched):
        self.q = np.atleast_1d(np.asarray(q, float))
        self.z = np.atleast_2d(z)
        self.ccq = np.atleast_2d(ccq)
        self.touched = np.atleast_2d(touched)

    polyline = None          # (P, Z) of the programmed pass, when known

    def take(self, i):
        return _Section(self.q[i], self.z[i], self.ccq[i], self.touched[i])


def _swept(ctx, ps, sec, Pp, X, nt: int = 33):
    """Lower envelope of the tool moved along pass ``sec`` (per candidate row), at points
    (Pp along, X across): min over the tool positions p' within reach of
    z(p') + height(sqrt((p' - p)^2 + (x - q)^2)), with the exact ends of the reach included
    (the flat end's rim).  z(p') from the programmed polyline where known, else by linear
    interpolation of the dropped heights at the along-samples."""
    C = sec.q.size
    out = np.full(X.shape, np.inf)
    tt = np.linspace(-1.0, 1.0, nt)
    rows = range(X.shape[0])
    for row in rows:
        ci = row if C == X.shape[0] else 0
        q = sec.q[ci]
        xr = X[row] - q
        pr = Pp[row]
        reach = np.sqrt(np.maximum(ctx.R * ctx.R - xr * xr, 0.0))
        inr = np.abs(xr) <= ctx.R
        T = reach[..., None] * tt
        PP = pr[..., None] + T
        if sec.polyline is not None:
            zz = np.interp(PP, sec.polyline[0], sec.polyline[1])
        else:
            zz = np.interp(PP, ps, sec.z[ci])
        val = zz + ctx.H(np.sqrt(T * T + (xr * xr)[..., None]) * (1 - 1e-12))
        e = np.min(val, axis=-1)
        out[row] = np.where(inr, e, np.inf)
    return out


def _sections_from_drop(ctx, origin, d, c, qs, ps):
    qs = np.atleast_1d(np.asarray(qs, float))
    P = np.broadcast_to(ps[None, :], (qs.size, ps.size))
    Q = np.broadcast_to(qs[:, None], P.shape)
    res = ctx.cl_z((origin[0] + P * d[0] + Q * c[0]).reshape(-1),
                   (origin[1] + P * d[1] + Q * c[1]).reshape(-1))
    ccq = np.where(res.touched, (res.cc[:, 0] - origin[0]) * c[0] + (res.cc[:, 1] - origin[1]) * c[1],
                   np.nan)
    sh = P.shape
    return _Section(qs, res.z.reshape(sh), ccq.reshape(sh), res.touched.reshape(sh)), res


def _along_wall(normal, d, steep: float = WALL_STEEP, fmin: float = WALL_FMIN):
    """Whether design normals ``normal`` (..., 3) belong to a steep wall facing ALONG the pass
    direction ``d``: slope |n_xy| / n_z above ``steep`` and the horizontal normal within
    acos(``fmin``) of +-d.  There the cross-section model (vertical gap times n_z, candidate
    heights linear between along-samples 0.5 mm apart) is meaningless (a 1.8 mm vertical gap on
    a climb of several mm), so those points are measured exactly instead
    (:func:`_exact_wall_excess`)."""
    nh = np.hypot(normal[..., 0], normal[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.abs(normal[..., 0] * d[0] + normal[..., 1] * d[1]) / nh
        return (nh > steep * np.abs(normal[..., 2])) & (f >= fmin)


def _scallop_between(ctx, origin, d, c, ps, secs, a_sec, cands, qmin, qmax, nx: int = 10,
                     walls: bool = False, off_walls: bool = False):
    """Worst normal excess (mm), per candidate, between the contacts of ``a_sec`` (one pass) and
    of each candidate pass, under the lower envelope of the silhouettes of ``secs`` + candidate,
    vertical gap times n_z.  The side-step search takes every sample (its steps on steep walls
    facing along the pass stay conservative); ``off_walls=True`` (or ``walls=True``) leaves out
    the samples on those walls (:func:`_along_wall`), where this model is meaningless, for the
    predicted scallop and the warnings; ``walls=True`` also returns the design points (K, 3)
    and unit normals (K, 3) of those wall samples of candidate 0, for the exact measure."""
    C = cands.q.size
    M = ps.size
    qa = a_sec.q[0]
    qb = cands.q[:, None] * np.ones((1, M))
    lo = np.where(np.isfinite(a_sec.ccq[0]), a_sec.ccq[0], qa)[None, :] * np.ones((C, 1))
    hi = np.where(np.isfinite(cands.ccq), cands.ccq, qb)
    lo, hi = np.minimum(lo, hi), np.maximum(lo, hi)
    lo = np.maximum(lo, qmin)
    hi = np.minimum(hi, qmax)
    # the ends of the cross range too: on the footprint's edge next to a pass that does not
    # reach the design, the excess is largest right at the edge
    t = np.concatenate([[0.0], (np.arange(nx) + 0.5) / nx, [1.0]])
    X = lo[..., None] + (hi - lo)[..., None] * t
    # cusp: where the two silhouettes meet.  Their difference is monotone wherever both are
    # defined (|x - qa|, |x - qb| <= R), so bisect on x over that range within the contacts: on
    # a slope across the feed the cusp lies beyond the uphill pass's axis (outside [qa, qb])
    za = a_sec.z[0][None, :]
    zb = cands.z
    xl = np.maximum(lo, qb - ctx.R)
    xr = np.maximum(np.minimum(hi, qa + ctx.R), xl)
    for _ in range(40):
        xm = 0.5 * (xl + xr)
        f = (za + ctx.H(np.abs(xm - qa))) - (zb + ctx.H(np.abs(qb - xm)))
        f = np.where(np.isnan(f), 1.0, f)
        left = f < 0
        xl = np.where(left, xm, xl)
        xr = np.where(left, xr, xm)
    X = np.concatenate([X, (0.5 * (xl + xr))[..., None]], axis=-1)
    X = np.clip(X, lo[..., None], hi[..., None])
    Pp = np.broadcast_to(ps[None, :, None], X.shape)
    hq = ctx.hf.query(origin[0] + Pp * d[0] + X * c[0], origin[1] + Pp * d[1] + X * c[1])
    env = _swept(ctx, ps, cands, Pp, X)
    # a candidate whose tool touches the design nowhere (it grazes the boundary at distance R)
    # cuts nothing: its rim meets the edge line only in the limit, so it is no part of the
    # envelope (it would hide the excess the other pass leaves right at the edge)
    env = np.where(np.any(cands.touched, axis=1)[:, None, None], env, np.inf)
    for s_ in secs:
        env = np.minimum(env, _swept(ctx, ps, s_, Pp, X))
    with np.errstate(invalid="ignore"):
        ex = (env - hq.z) * hq.normal[..., 2]
    inside = hq.inside & ((hi - lo) > 1e-9)[..., None]
    wall = inside & _along_wall(hq.normal, d)
    ok = inside & np.isfinite(ex) & ~(wall if (walls or off_walls) else False)
    ex = np.where(ok, ex, -np.inf).reshape(C, -1).max(axis=1)
    if not walls:
        return ex
    w0 = wall[0]
    pts = np.column_stack([(origin[0] + Pp * d[0] + X * c[0])[0][w0],
                           (origin[1] + Pp * d[1] + X * c[1])[0][w0], hq.z[0][w0]])
    return ex, pts, hq.normal[0][w0]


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


def _zigzag(ctx: _Ctx, angle_deg: float, progress: bool):
    a = math.radians(angle_deg)
    d = np.array([math.cos(a), math.sin(a)])
    c = np.array([-math.sin(a), math.cos(a)])
    origin = np.zeros(2)
    pts = ctx.dc.pts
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
    prev_walls = None
    q_prev = None
    k = 0
    guess = _initial_side_step(ctx)
    qs_out = []              # cross positions of the emitted passes
    emitted = False
    wall_pts, wall_nrm = [], []     # design points on steep walls along the pass (exact measure)
    while True:
        P, CL, CC, T = _adaptive_line(ctx, origin, d, c, q, p0, p1)[:4]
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
                P, CL, CC, T = _adaptive_line(ctx, origin, d, c, q, p0, p1)[:4]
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
        # the programmed (polyline) heights of this pass at the along-samples
        sec_true, _ = _sections_from_drop(ctx, origin, d, c, q, ps)
        cur = _Section(q, np.interp(ps, P, CL[:, 2]), sec_true.ccq[0], sec_true.touched[0])
        cur.polyline = (P, CL[:, 2])
        # the candidate pass is known at the along-samples only: the error of its linear
        # interpolation (measured on this pass, whose true polyline is known) and the forward
        # chord excess it will have (this pass's) come off the side-step budget
        e_int = float(np.max(np.abs(np.interp(P, ps, np.interp(ps, P, CL[:, 2])) - CL[:, 2])[
            (P >= ps[0]) & (P <= ps[-1]) & ctx.last_inside], initial=0.0))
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
        walls = _wall_info(ctx, d, c, origin, P, CL, CC, T, q)
        cap = min(dmax, qmax + R - q)
        wcap = _wall_cap(walls, prev_walls, ctx.h - e_fwd)
        prev_walls = walls
        D, e_D, cand = _side_step_search(ctx, origin, d, c, ps, secs, cur, q, qmin, qmax,
                                         h_side, min(guess, cap), cap)
        if D > wcap:
            # the cusps on a steep wall along the pass would exceed h: search again below
            # the wall's cap (a search capped from the start takes other candidates)
            cap = min(cap, wcap)
            D, e_D, cand = _side_step_search(ctx, origin, d, c, ps, secs, cur, q, qmin, qmax,
                                             h_side, min(guess, cap), cap)
        if emitted:
            e_D = _wall_points(ctx, origin, d, c, ps, secs, cur, cand, qmin, qmax, wall_pts,
                               wall_nrm)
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
        tw = _exact_wall_excess(ctx, passes, np.concatenate(wall_pts), np.concatenate(wall_nrm),
                                links=True)
        ctx.wall_excess = float(np.max(tw))
        worst_pred = max(worst_pred, ctx.wall_excess)
        if ctx.wall_excess > ctx.h:
            P_ = np.concatenate(wall_pts)
            i = int(np.argmax(tw))
            ctx.warnings.append(f"scallop {ctx.h} mm exceeded on a steep wall along the pass: "
                                f"{ctx.wall_excess:.4f} mm along the design normal at x="
                                f"{P_[i, 0]:.3f} y={P_[i, 1]:.3f} z={P_[i, 2]:.3f} (exact, on the "
                                f"planned passes)")
    return passes, side, (np.concatenate(ccside) if ccside else np.zeros(0)), worst_pred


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


def _side_step_search(ctx, origin, d, c, ps, secs, cur, q, qmin, qmax, h_side, guess, cap,
                      ncand: int = 6, rounds: int = 4):
    """Largest spacing D <= cap whose scallop stays <= h_side (candidates in batches)."""
    lo_D = 0.0
    cands = np.unique(np.clip(guess * 1.25 ** np.arange(-3, ncand - 3), 1e-3, cap))
    best = None
    for rnd in range(rounds):
        sec, _ = _sections_from_drop(ctx, origin, d, c, q + cands, ps)
        ex = _scallop_between(ctx, origin, d, c, ps, secs, cur, sec, qmin, qmax)
        ok = ex <= h_side
        if _DEBUG:
            print("   cands", np.round(cands, 4), "ex", np.round(ex, 4), "h_side", h_side)
        # the largest candidate below the first failure
        fail = np.nonzero(~ok)[0]
        nok = fail[0] if fail.size else cands.size
        if nok > 0:
            best = (cands[nok - 1], ex[nok - 1], sec.take(nok - 1))
            lo_D = cands[nok - 1]
        if nok == cands.size:
            if cands[-1] >= cap - 1e-12:
                break
            hi_D = min(cands[-1] * 2.0, cap)
            cands = np.linspace(cands[-1], hi_D, ncand + 1)[1:]
            continue
        hi_D = cands[nok]
        if nok == 0 and lo_D == 0.0:
            if hi_D <= 1e-3 + 1e-12:
                break
            cands = np.unique(np.clip(hi_D * 0.5 ** np.arange(ncand, 0, -1), 1e-3, cap))
            continue
        if hi_D - lo_D < 1e-3 * hi_D:
            break
        cands = np.linspace(lo_D, hi_D, ncand + 2)[1:-1]
    if best is None:
        D = max(0.25 * guess, 1e-3)
        sec, _ = _sections_from_drop(ctx, origin, d, c, q + D, ps)
        e_all = _scallop_between(ctx, origin, d, c, ps, secs, cur, sec, qmin, qmax)[0]
        # the warning reads the samples off the steep walls along the pass only (those are
        # measured exactly on the planned passes, :func:`_exact_wall_excess`)
        e = _scallop_between(ctx, origin, d, c, ps, secs, cur, sec, qmin, qmax, off_walls=True)[0]
        if e > h_side:       # (the excess need not grow with the step: it may hold here)
            ctx.warnings.append(f"scallop {ctx.h} mm not reachable near cross position q={q:.3f} mm "
                                f"(estimated {e:.4f} mm at the minimum step)")
        best = (D, e_all, sec)
    return best

def _initial_side_step(ctx: _Ctx) -> float:
    R, r, h = ctx.R, ctx.r, ctx.h
    if ctx.kind == "ball":
        return float(sf.side_step_flat(R, h))
    if ctx.kind == "flat":
        return 2.0 * R * 0.5
    return float(2 * (R - r) * 0.5 + sf.side_step_flat(r, h))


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
