"""The side step from a scallop height: the lower envelope of neighbouring passes in the
cross-section, the excess it leaves on the design, and the search for the largest
spacing that holds h.

Part of :mod:`cam.plan.planner` (see its docstring for the method).
"""
from __future__ import annotations
import math
import numpy as np
from cam.plan import scallop_formulas as sf
from cam.plan.forward import _Ctx


_DEBUG = False


WALL_STEEP = 3.0      # a wall: design slope |n_xy| / n_z above this (as _wall_info's CL slope)


WALL_FMIN = 0.5       # facing along the pass: |n_xy . d| / |n_xy| at least this (within 60 deg)


def _along_wall(normal, d, steep: float = WALL_STEEP, fmin: float = WALL_FMIN):
    """Whether design normals ``normal`` (..., 3) belong to a steep wall facing ALONG the pass
    direction ``d``: slope |n_xy| / n_z above ``steep`` and the horizontal normal within
    acos(``fmin``) of +-d.  There the cross-section model (vertical gap times n_z, candidate
    heights linear between along-samples 0.5 mm apart) is meaningless (a 1.8 mm vertical gap on
    a climb of several mm), so those points are measured exactly instead
    (:func:`cam.plan.walls.hold_walls`)."""
    nh = np.hypot(normal[..., 0], normal[..., 1])
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.abs(normal[..., 0] * d[0] + normal[..., 1] * d[1]) / nh
        return (nh > steep * np.abs(normal[..., 2])) & (f >= fmin)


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
        # zz + height(sqrt(T^2 + xr^2) (1 - 1e-12)), in place (PP is spent)
        dd = np.multiply(T, T, out=PP)
        dd += (xr * xr)[..., None]
        np.sqrt(dd, out=dd)
        dd *= (1 - 1e-12)
        zz += ctx.H(dd)
        e = zz.min(axis=-1)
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


def _scallop_between(ctx, origin, d, c, ps, secs, a_sec, cands, qmin, qmax, nx: int = 10,
                     off_walls: bool = False):
    """Worst normal excess (mm), per candidate, between the contacts of ``a_sec`` (one pass) and
    of each candidate pass, under the lower envelope of the silhouettes of ``secs`` + candidate,
    vertical gap times n_z.  ``off_walls=True`` leaves out the samples on steep walls facing
    along the pass (:func:`_along_wall`), where this model is meaningless (the side-step search,
    its warnings and the predicted scallop; those walls are measured exactly,
    :func:`cam.plan.walls.hold_walls`); the zig-zag's last-pass check takes every sample."""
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
    dx = np.empty((2,) + xl.shape)               # both tools' distances, one profile call
    for _ in range(40):
        xm = 0.5 * (xl + xr)
        np.subtract(xm, qa, out=dx[0])
        np.subtract(qb, xm, out=dx[1])
        hh = ctx.H(np.abs(dx, out=dx))
        # (NaN: not left, as a value of 1)
        left = ((za + hh[0]) - (zb + hh[1])) < 0
        xl = np.where(left, xm, xl)
        xr = np.where(left, xr, xm)
    X = np.concatenate([X, (0.5 * (xl + xr))[..., None]], axis=-1)
    X = np.clip(X, lo[..., None], hi[..., None])
    Pp = np.broadcast_to(ps[None, :, None], X.shape)
    hq = ctx.query(origin[0] + Pp * d[0] + X * c[0], origin[1] + Pp * d[1] + X * c[1])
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
    ok = inside & np.isfinite(ex) & ~(wall if off_walls else False)
    return np.where(ok, ex, -np.inf).reshape(C, -1).max(axis=1)


def _first_candidates(guess, cap, hint=None):
    """The side-step search's first candidate spacings (:func:`_side_step_search`, as its
    ``run`` takes them: sorted, unique, within [1e-3, cap])."""
    g0 = float(min(hint if hint else guess, cap))
    cands = g0 * np.array([0.9, 1.0, 1.1]) if hint else guess * 1.25 ** np.arange(-3, 3)
    return np.unique(np.clip(np.asarray(cands, float), 1e-3, cap))


def _side_step_search(ctx, origin, d, c, ps, secs, cur, q, qmin, qmax, h_side, guess, cap,
                      hint=None, rounds: int = 10, rel: float = 1e-3):
    """Largest spacing D <= cap whose cross-section scallop stays <= h_side, on the samples off
    the steep walls along the pass (:func:`_along_wall`): on those the zig-zag measures the
    chosen pass exactly instead (:func:`cam.plan.walls.hold_walls`).

    The result is a tested spacing that holds, with a tested failing one less than ``rel``
    (relative) above it, or ``cap``.  The search brackets the root of excess(D) = h_side from
    ``hint`` (the previous pass's step; ``guess``, the flat-ground formula, without one) and
    closes the bracket by regula falsi in D^2 (the cusp grows about as the square of the
    spacing), two candidates a round placed just either side of the predicted root, so that
    a good prediction closes it at once.  The excess need not grow with the step: the
    bracket's lower end is the largest holding spacing below the smallest failing one."""
    tested = {}                       # D -> (excess, section row)

    def run(cands):
        cands = np.unique(np.clip(np.asarray(cands, float), 1e-3, cap))
        cands = np.array([D_ for D_ in cands if D_ not in tested])
        if cands.size == 0:
            return
        sec, _ = _sections_from_drop(ctx, origin, d, c, q + cands, ps)
        ex = _scallop_between(ctx, origin, d, c, ps, secs, cur, sec, qmin, qmax, off_walls=True)
        if _DEBUG:
            print("   cands", np.round(cands, 5), "ex", np.round(ex, 5), "h_side", h_side)
        for i, D_ in enumerate(cands):
            tested[float(D_)] = (float(ex[i]), sec.take(i))

    def bracket():
        Ds = np.array(sorted(tested))
        ok = np.array([tested[D_][0] <= h_side for D_ in Ds])
        hi = Ds[~ok][0] if np.any(~ok) else None
        below = Ds[ok] if hi is None else Ds[ok & (Ds < hi)]
        return (below[-1] if below.size else None), hi

    def sq_root(D0, e0, D1, e1):
        """Root of the excess linear in D^2 through (D0, e0), (D1, e1)."""
        den = e1 - e0
        if not (np.isfinite(den) and den != 0):
            return None
        t = (h_side - e0) / den
        v = D0 * D0 + t * (D1 * D1 - D0 * D0)
        return math.sqrt(v) if np.isfinite(v) and v > 0 else None

    run(_first_candidates(guess, cap, hint))
    width = None
    for _ in range(rounds):
        lo, hi = bracket()
        if lo is not None and (lo >= cap - 1e-12 or (hi is not None and hi - lo < rel * hi)):
            break
        if hi is not None and hi <= 1e-3 + 1e-12:
            break                      # fails down to the smallest step
        if lo is not None and hi is not None:
            wn = (hi - lo) / hi
            if width is not None and wn > 0.5 * width:
                # the prediction missed on one side: split the bracket instead
                cands = np.linspace(lo, hi, 5)[1:-1]
            else:
                pred = sq_root(lo, tested[lo][0], hi, tested[hi][0])
                pred = 0.5 * (lo + hi) if pred is None else pred
                w = max(0.4 * rel, 0.5 * wn * wn)
                cands = np.clip(pred * np.array([1 - w, 1 + w]), lo + 0.05 * (hi - lo),
                                hi - 0.05 * (hi - lo))
            width = wn
        elif hi is None:               # every step tried holds: grow toward the cap
            e = tested[lo][0]
            pred = lo * math.sqrt(h_side / e) if e > 0 and np.isfinite(e) else 2.0 * lo
            pred = min(max(pred, 1.1 * lo), 2.0 * lo)
            cands = [pred * 0.98, pred * 1.02] if pred < cap - 1e-12 else [cap]
        else:                          # every step tried fails: shrink (the excess may not
            e = tested[hi][0]          # fall as the step does: spread down too)
            pred = hi * math.sqrt(h_side / e) if e > 0 and np.isfinite(e) else 0.5 * hi
            cands = [min(pred, 0.9 * hi), 0.7 * hi, 0.45 * hi, 0.2 * hi]
        run(cands)
    lo, _ = bracket()
    if lo is not None:
        return lo, tested[lo][0], tested[lo][1]
    D = max(0.25 * guess, 1e-3)
    sec, _ = _sections_from_drop(ctx, origin, d, c, q + D, ps)
    e = _scallop_between(ctx, origin, d, c, ps, secs, cur, sec, qmin, qmax, off_walls=True)[0]
    if e > h_side:       # (the excess need not grow with the step: it may hold here)
        ctx.warnings.append(f"scallop {ctx.h} mm not reachable near cross position q={q:.3f} mm "
                            f"(estimated {e:.4f} mm at the minimum step)")
    return D, e, sec


def _initial_side_step(ctx: _Ctx) -> float:
    R, r, h = ctx.R, ctx.r, ctx.h
    if ctx.kind == "ball":
        return float(sf.side_step_flat(R, h))
    if ctx.kind == "flat":
        return 2.0 * R * 0.5
    return float(2 * (R - r) * 0.5 + sf.side_step_flat(r, h))
