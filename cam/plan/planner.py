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
stay below h minus the current pass's forward-chord excess, as the worst over the pass (so that
h holds everywhere).  The largest such spacing (to 1e-3 relative) is bracketed from the previous
pass's step and found by regula falsi in D^2 (:func:`cam.plan.sidestep._side_step_search`).
For the ball on flat ground this is exactly s = 2 sqrt(2Rh - h^2); on cylinders it is the
convex/concave formula of :mod:`cam.plan.scallop_formulas` (tests show both).

On steep walls that face along the passes (slope above 3:1, the horizontal normal within 60
degrees of the feed) the cross-section model is meaningless: the cusps between passes stand on
the wall, and the passes' heights there are not known between along-samples.  The search leaves
those samples out, and the step it finds is then held exactly (:func:`cam.plan.walls.hold_walls`):
the next pass is planned in full, and at design points between the two passes' contact curves
on the wall the thickness of material along the design normal is solved against the swept
envelope of the passes (:mod:`cam.swept`, the same measure ``check`` reports).  While it
exceeds 0.95 h the step shrinks.  After planning, the same measure on the whole plan (every
pass and link) gives ``ToolPath.wall_excess``; ``predicted_scallop`` is the larger of it and
the cross-section estimate off the walls plus the forward excess.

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

Trimmed B-rep designs (STEP, IGES): the footprint is the union of the used faces minus their
holes, and the tool follows the faces within their trimming loops, with through holes capped by
their face's surface (the passes run over a drilled hole, never into it); see
:mod:`cam.plan.trims`.  Where the CL path rolls over a trimming edge (entering or leaving the
part over its edge, crossing a crease between used faces) the CL curve is steep and the
chord's Euclidean distance from it says little about the depth along the design normal that
``check`` measures: there the gouge side of the forward step is held as kappa dz, dz the chord's
vertical distance below the true CL, kappa the face's n_z or, at a convex crease, the crease
factor n_jz / (n_i . n_j) (:func:`cam.plan.forward._edge_gouge`).  The isoparametric strategy
refuses a B-rep design with more than one face or a trimmed face (its CC curves span the
patches' whole parameter domains): use zig-zag there.

Gouge check: a ball/bull whose radius exceeds the minimum concave radius of the design is
reported with the location (``warnings``), or refused (``refuse_gouge=True``, InputError);
the drop-cutter then lifts the tool there, so the result is excess material, never a gouge.
"""
from __future__ import annotations

import math
from typing import Optional

import numpy as np

from cam.plan.cutter_location import (DropCutter, as_shape, cutter_kind, profile_height)
from cam.plan.boundary import _Boundary
from cam.plan.forward import _Ctx
from cam.plan.isoparametric import _isoparametric
from cam.plan.toolpath import PlanError, PlanPass, ToolPath
from cam.plan.zigzag import _zigzag

__all__ = ["PlanPass", "ToolPath", "plan", "PlanError"]


def _faces_and_trimmed(design) -> tuple[int, int]:
    """(used faces, faces whose loops cut into their parameter domain) of a B-rep design: a
    face is trimmed when it has an inner loop or its outer loop's UV area falls short of the
    rectangle its patches span."""
    faces = np.unique(design.patch_face)
    nt = 0
    for f in faces.tolist():
        loops = design.loops.get(f) or []
        if len(loops) > 1:
            nt += 1
            continue
        if not loops:
            continue
        b = design.patch_box[design.patch_face == f]
        box = (b[:, 1].max() - b[:, 0].min()) * (b[:, 3].max() - b[:, 2].min())
        lp = np.asarray(loops[0], float)
        area = 0.5 * abs(float(np.sum(lp[:-1, 0] * lp[1:, 1] - lp[1:, 0] * lp[:-1, 1])
                               + lp[-1, 0] * lp[0, 1] - lp[0, 0] * lp[-1, 1]))
        if area < box * (1.0 - 1e-6):
            nt += 1
    return int(faces.size), nt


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
    if getattr(design, "kind", "") == "mesh":
        raise PlanError("planning needs Bezier patches (a JSON, STEP or IGES design); a mesh "
                        "design can be checked, not planned on", file=getattr(design, "source", None))
    shape = as_shape(cutter)
    R, r = shape.radius, shape.corner
    if strategy == "isoparametric" and cutter_kind(shape) == "flat":
        # its formula side step collapses for a flat end (measured: 5,002 passes, a 2.15 mm
        # scallop and a 0.88 mm gouge on a convex cylinder of radius 8 mm at 0.01 / 0.03 mm)
        raise PlanError("the isoparametric strategy does not support flat end mills (use "
                        "--strategy zigzag, or a ball or bull-nose cutter)")
    if strategy == "isoparametric" and getattr(design, "kind", "") == "brep":
        nf, nt = _faces_and_trimmed(design)
        if nf > 1 or nt:
            # its CC curves are the patches' iso-parameter lines over their whole parameter
            # domains: on a trimmed face they would run over holes and past the trimming edges
            raise PlanError(f"the isoparametric strategy does not follow trimming loops and this "
                            f"design has {nf} face{'s' if nf > 1 else ''} ({nt} trimmed): use "
                            f"--strategy zigzag", file=getattr(design, "source", None))
    if scallop >= R:
        raise PlanError(f"scallop {scallop} mm must be smaller than the tool radius {R} mm")
    from cam.design.differential import analyze_design
    from cam.design.heightfield import make_height_field

    warnings: list[str] = []
    trimmed = bool(getattr(design, "loops", None))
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
    if heightfield is None:
        hf = make_height_field(design)
        # the planner's queries come in small batches (on the demo's die a median of 2,150
        # points, 2.6e5 in all): in NumPy they cost less than Taichi's start and the kernel's
        # load (about 1 s a process), and the plan does not depend on what ran before in the
        # process (the kernels agree with NumPy to rounding, not bit for bit)
        hf.use_kernel = False
    else:
        hf = heightfield
    if trimmed:
        # trimmed B-rep faces: the drive surface (faces within their loops, through holes
        # capped) and its footprint boundary (cam.plan.trims)
        from cam.plan.trims import TrimBoundary, TrimmedDropCutter
        if not isinstance(dropcutter, TrimmedDropCutter):
            dropcutter = TrimmedDropCutter(design, shape)
    dc = dropcutter if dropcutter is not None else DropCutter(design, shape)
    b = design.bounds
    floor = float(b[0, 2] - profile_height(R, R, r))
    boundary = (TrimBoundary(dc.trims, float(profile_height(R, R, r))) if trimmed else
                _Boundary(design, float(profile_height(R, R, r))))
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


