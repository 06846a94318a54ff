"""Steep walls that face along the passes: where a pass climbs them, the cusps between passes
stand on the wall; the bound on the side step there, the first pass's shift toward the
footprint's edge, and the exact thickness along the normal that the planned passes leave
there (their swept envelope, :mod:`cam.swept`).

Part of :mod:`cam.plan.planner` (see its docstring for the method).
"""
from __future__ import annotations
import dataclasses
import math
import numpy as np
from cam.plan.sidestep import _along_wall

WALL_BUDGET = 0.95    # share of h the exact thickness on a wall between two passes may take
                      # (the rest covers the crest falling between the cross samples)
WALL_SPACING = 0.15    # mm: coarse wall samples' spacing along the patch's control net
WALL_REFINE = 7        # a refined cell: WALL_REFINE x WALL_REFINE points
WALL_REFINE_TOP = 24   # coarse samples refined per check (the thickest)
WALL_GRID_MAX = 1500   # at most this many wall samples per patch parameter
WALL_TRIES = 6        # exact checks (each plans the candidate pass) before the step is kept


class _Polyline:
    """A CL polyline (K, 3) standing in for a pass (``.cl``)."""

    def __init__(self, cl):
        self.cl = np.asarray(cl, float)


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


def _swept_surface(ctx, passes, links: bool = False):
    """The exact machined surface (:class:`cam.swept.MachinedSurface`) of ``passes`` (their
    CL polylines, with the links between them when ``links``)."""
    from cam.swept import MachinedSurface
    passes = [p if hasattr(p, "cl") else _Polyline(p) for p in passes]
    segs = (_pass_segments(passes) if links else
            np.concatenate([_pass_segments([p]) for p in passes]))
    top = float(ctx.design.bounds[1, 2]) + 1.0
    ms = MachinedSurface(segs, np.arange(len(segs)), ctx.R, ctx.r, top, pad=0.5)
    # NumPy, as the planner's height queries (cam.plan.planner): small batches (a median of
    # 1,176 ray samples on the demo's die), no Taichi start, the same plan in any process
    ms.use_kernel = ms.use_kernel_thickness = False
    return ms


def _thickness_on(ctx, ms, pts, nrm):
    """Thickness (mm) along the normals ``nrm`` from ``pts`` to the machined surface ``ms``;
    +inf where the ray does not leave the material within 0.5 mm."""
    if len(pts) == 0:
        return np.zeros(0)
    t = ms.thickness(pts, nrm, 1.0, t_hint=np.full(len(pts), 0.5 * ctx.h)).t
    return np.where(np.isfinite(t), t, np.inf)


def _exact_wall_excess(ctx, passes, pts, nrm, links: bool = False):
    """Exact thickness of material (mm) along the design normal ``nrm`` (K, 3, unit, tool side)
    from design points ``pts`` (K, 3) to the swept envelope of the cutter along ``passes``
    (their CL polylines and links; :class:`cam.swept.MachinedSurface`), per point.  Passes not
    yet planned can only remove material, so with the passes known so far it bounds the final
    thickness from above.  +inf where the ray does not leave the material within 0.5 mm."""
    if len(pts) == 0:
        return np.zeros(0)
    return _thickness_on(ctx, _swept_surface(ctx, passes, links), pts, nrm)


def plan_wall_excess(ctx, passes, pts, nrm, bound, chunk: int = 1000):
    """The largest exact thickness along the normal on the wall samples ``pts`` against the
    whole plan (every pass and the links), and the index of the point that has it.

    ``bound`` (per point) is the thickness each point had when its pass was held
    (:func:`hold_walls`: against the passes known then and the next one).  Passes and links
    added later only remove material, and the thickness along a fixed ray can only fall when
    material is removed, so it bounds the final thickness from above (+inf where it was not
    finite).  The points are measured in decreasing order of their bound until the largest
    exact thickness found is at least every remaining bound: the same maximum as measuring
    every point (to the thickness root's tolerance, 1e-10 mm), on a few of them."""
    bound = np.where(np.isfinite(bound), bound, np.inf)
    order = np.argsort(-bound, kind="stable")
    ms = _swept_surface(ctx, passes, links=True)
    best, arg = -np.inf, -1
    for s0 in range(0, len(order), chunk):
        idx = order[s0:s0 + chunk]
        idx = idx[bound[idx] > best]
        if idx.size == 0:
            break
        t = _thickness_on(ctx, ms, pts[idx], nrm[idx])
        k = int(np.argmax(t))
        if t[k] > best:
            best, arg = float(t[k]), int(idx[k])
    return best, arg


@dataclasses.dataclass
class WallSamples:
    """Design points on the steep walls along the passes (:func:`cam.plan.sidestep._along_wall`),
    on a coarse grid in each patch's parameters, with their unit normals (tool side), the cross
    position ``qt`` (mm) of the tool axis that touches each one (its contact offset: the ball's
    centre at p + R n, a flat or bull cutter's axis at p + r n + (R - r) n_xy / |n_xy|), sorted
    by ``qt``, and their patch parameters for local refinement."""
    pts: np.ndarray
    nrm: np.ndarray
    qt: np.ndarray
    patch: np.ndarray
    uw: np.ndarray          # (K, 2) patch parameters
    step: np.ndarray        # (K, 2) the grid's parameter spacing there
    sign: np.ndarray        # per patch: +1 / -1, the tool side of Su x Sw

    def between(self, qa: float, qb: float) -> slice:
        """The samples touched by a tool axis between cross positions qa <= qb."""
        i, j = np.searchsorted(self.qt, [qa, qb])
        return slice(int(i), int(j))

    def refine(self, design, idx, n: int = WALL_REFINE):
        """Points and normals on an n x n parameter grid spanning one grid cell around each
        sample ``idx`` (the crest between two passes falls between the coarse samples)."""
        t = np.linspace(-0.5, 0.5, n)
        a, b = np.meshgrid(t, t, indexing="ij")
        uw = self.uw[idx][:, None, :] + self.step[idx][:, None, :] * np.stack(
            [a.ravel(), b.ravel()], axis=-1)[None]
        uw = np.clip(uw, 0.0, 1.0).reshape(-1, 2)
        pk = np.repeat(self.patch[idx], n * n)
        dv = design.evaluate(pk, uw[:, 0], uw[:, 1], order=1)
        nn = np.cross(dv.Su, dv.Sw) * self.sign[pk][:, None]
        ln = np.linalg.norm(nn, axis=1)
        ok = ln > 1e-12
        if getattr(design, "loops", None):
            ok &= design.inside_trim(pk, uw[:, 0], uw[:, 1])      # design points only
        return dv.S[ok], nn[ok] / ln[ok, None]


def wall_samples(ctx, d, c) -> WallSamples:
    """The design's wall samples for passes along ``d`` (cross direction ``c``): each patch on a
    parameter grid about ``WALL_SPACING`` mm apart along its control net (at most
    ``WALL_GRID_MAX`` per direction), its edges included, kept where the wall faces along the
    pass."""
    P, N, Q, K, UW, ST = [], [], [], [], [], []
    R, r = ctx.R, ctx.r
    sign = np.ones(len(ctx.design.patches))
    for k, patch in enumerate(ctx.design.patches):
        net = np.asarray(patch.points, float)[..., :3]
        lu = float(np.max(np.sum(np.linalg.norm(np.diff(net, axis=0), axis=-1), axis=0)))
        lw = float(np.max(np.sum(np.linalg.norm(np.diff(net, axis=1), axis=-1), axis=1)))
        nu = int(np.clip(math.ceil(lu / WALL_SPACING) + 1, 8, WALL_GRID_MAX))
        nw = int(np.clip(math.ceil(lw / WALL_SPACING) + 1, 8, WALL_GRID_MAX))
        U, W, dv = patch.grid(nu, nw, order=1)
        n = np.cross(dv.Su, dv.Sw).reshape(-1, 3)
        S = dv.S.reshape(-1, 3)
        ln = np.linalg.norm(n, axis=1)
        ok = ln > 1e-12
        n = np.where(ok[:, None], n / np.where(ok, ln, 1.0)[:, None], np.nan)
        # the tool side: the patch's orientation, from its normals' vertical components
        if np.nansum(n[:, 2]) < 0:
            n, sign[k] = -n, -1.0
        keep = ok & _along_wall(n, d)
        if getattr(ctx.design, "loops", None):
            keep &= ctx.design.inside_trim(np.full(U.size, k), U.reshape(-1), W.reshape(-1))
        if not np.any(keep):
            continue
        S, n = S[keep], n[keep]
        nh = np.hypot(n[:, 0], n[:, 1])
        axis = S[:, :2] + r * n[:, :2] + (R - r) * n[:, :2] / nh[:, None]
        P.append(S)
        N.append(n)
        Q.append(axis[:, 0] * c[0] + axis[:, 1] * c[1])
        K.append(np.full(len(S), k))
        UW.append(np.column_stack([U.reshape(-1)[keep], W.reshape(-1)[keep]]))
        ST.append(np.tile([1.0 / (nu - 1), 1.0 / (nw - 1)], (len(S), 1)))
    if not P:
        z = np.zeros((0, 3))
        return WallSamples(z, z, np.zeros(0), np.zeros(0, int), np.zeros((0, 2)),
                           np.zeros((0, 2)), sign)
    cat = [np.concatenate(a) for a in (P, N, Q, K, UW, ST)]
    o = np.argsort(cat[2], kind="stable")
    return WallSamples(*[a[o] for a in cat], sign)


def wall_thickness(ctx, walls, sel, passes):
    """Exact thickness (mm) along the normal on the wall samples ``sel`` (a slice of
    ``walls``) against the swept envelope of ``passes``: the coarse samples, then a finer grid
    around the ``WALL_REFINE_TOP`` thickest.  Returns (max thickness, points, normals,
    thickness per point) with the refined points included; non-finite thicknesses (a ray
    meeting ground no pass has cut yet) are left out of the maximum (and are +inf per point)."""
    pts, nrm = walls.pts[sel], walls.nrm[sel]
    if len(pts) == 0:
        return None, pts, nrm, np.zeros(0)
    ms = _swept_surface(ctx, passes)
    t = _thickness_on(ctx, ms, pts, nrm)
    fin = np.isfinite(t)
    if not np.any(fin):
        return 0.0, pts, nrm, t
    top = np.nonzero(fin)[0][np.argsort(-t[fin])[:WALL_REFINE_TOP]]
    rp, rn = walls.refine(ctx.design, np.arange(sel.start, sel.stop)[top])
    tr = _thickness_on(ctx, ms, rp, rn)
    ew = float(max(np.max(t[fin]), np.max(tr[np.isfinite(tr)], initial=0.0)))
    return ew, np.concatenate([pts, rp]), np.concatenate([nrm, rn]), np.concatenate([t, tr])


def hold_walls(ctx, walls, q, D, known, line_at, recut):
    """Hold h exactly on the steep walls along the pass between the current pass (cross
    position ``q``) and the next at ``q + D``.  The wall samples a tool axis between the two
    touches (``walls``: :class:`WallSamples`) are measured along the normal against the swept
    envelope of the passes ``known`` (CL polylines, the current one last) and of the next pass
    itself, planned in full (``line_at(q)``: (P, CL, CC, T)).  Passes planned later only remove
    material; the thickness on the whole plan is measured afterwards.  While it exceeds
    ``WALL_BUDGET h`` the step shrinks (the cusp on a wall grows about as the square of the
    spacing).  ``recut(D)`` is called for every new step.  Returns ``(D, e_wall, pts, nrm,
    t)``: the step, the exact wall thickness (None without wall samples), the points, normals
    and thickness per point (an upper bound of the final plan's, :func:`plan_wall_excess`)."""
    budget = WALL_BUDGET * ctx.h
    res = []
    for _ in range(WALL_TRIES):
        sel = walls.between(q, q + D)
        if sel.stop <= sel.start:
            return D, None, walls.pts[sel], walls.nrm[sel], np.zeros(0)
        nxt = line_at(q + D)
        ew, pts, nrm, t = wall_thickness(ctx, walls, sel, known + [nxt[1]])
        res.append((D, ew, pts, nrm, t))
        if ew <= budget:
            return res[-1]
        D = D * float(np.clip(math.sqrt(budget / ew), 0.5, 0.9))
        if D < 1e-3:
            break
        recut(D)
    best = min(res, key=lambda r_: r_[1])
    ctx.warnings.append(f"scallop {ctx.h} mm not reachable near cross position q={q:.3f} mm "
                        f"(estimated {best[1]:.4f} mm exactly on a steep wall along the pass, "
                        f"at step {best[0]:.4f} mm)")
    recut(best[0])
    return best


def _wall_info(ctx, d, c, origin, P, CL, CC, T, q, steep: float = 3.0, fmin: float = 0.5):
    """The steep walls a pass climbs or descends (walls facing along the pass, where the CL
    polyline is steeper than ``steep``), one record per direction (+1 climbing, -1 descending
    along the pass): the contacts' cross offsets from the pass, the cutter's width at the
    contact (horizontal distance of the contact from the axis) and |n.d| / |n| of the design's
    horizontal normal there (0, not a wall, where unknown)."""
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
        out[sgn] = dict(off=off, w=w[idx], f=f)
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
