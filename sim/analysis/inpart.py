"""A gouge along the normal counts only inside the part: the ray is clipped where it leaves
the footprint; and the gouge candidates on the footprint's edge.

The design seen from +Z covers a footprint (the union of the used faces' xy projections minus
their holes; a JSON design's patches' projection).  Under the design, over the footprint, is
the part's solid; beyond the footprint's edge (a side wall, a through hole) is air that was
never part material, so nothing there can be missing.  The gouge depth along -n from a design
point p is therefore the length of the ray inside the removed volume *and* over the
footprint: ``min(t, t_exit)``, t_exit the first t at which the ray's xy leaves the footprint.
Where -n leans out of the part at an edge (a face rising toward an edge that meets its side
wall at less than 90 degrees) the unclipped ray runs through the air beyond the wall and
measures what the tool cut there (spare stock), not the part.  This holds on walls too (a
design point with n_z near 0): where a cavity's wall rises to the footprint's edge (the demo
die's rim, vertical there) the only part material behind the wall is the sliver between the
wall and the edge, about z^2 / 2 rho wide at depth z below a rim of radius rho; beyond
the edge the design says nothing, and the program cuts there as over air (the die's passes run
their ball centre at the rim's height beyond it).  Unclipped, such a ray either meets a sliver
of stock left between a pass's roll over the rim and its cut beyond (about 10 um on the demo)
or runs on through that cut air for millimetres: a measure that jumps from a few micrometres to
the length of the pass's cut beyond the rim within a tenth of a millimetre up the wall.

The excess is not clipped: material along +n from p is never part material, wherever the ray
runs; it starts on the surface at p and is what is left on it (on a convex edge whose +n
points out over the edge, the last pass's flank leaves material on the part that lies beyond
the footprint's xy: ``tests/test_wall_measure.py``'s edge closed forms).
"""
from __future__ import annotations

import weakref

import numpy as np

STEP_MM = 0.01       # xy spacing of the samples along a ray (a gap narrower than this is missed)
MAX_SAMPLES = 64
TOL_MM = 1e-5        # exit located to this along the ray (0.01 um)


def footprint_exit(inside, p, dirv, t, near=None, locate=None):
    """First ray parameter in (0, t] at which ``p + s dirv`` leaves the footprint, else t.

    ``inside(x, y)`` -> bool array: the footprint test (e.g. ``heightfield.query(x, y).inside``);
    ``p`` (N, 3) design points (taken as inside), ``dirv`` (N, 3) unit ray directions,
    ``t`` (N,) ray lengths (mm; NaN or <= 0 are returned as they are); ``near`` (N,) bool:
    only these rays can leave (the others are returned as they are).  Samples at most
    ``STEP_MM`` apart in xy find the first outside sample; :func:`_bracket` locates the exit
    (``locate``: its predictor of the exits, see there)."""
    p = np.asarray(p, float).reshape(-1, 3)
    dirv = np.asarray(dirv, float).reshape(-1, 3)
    t = np.asarray(t, float).ravel()
    out = t.copy()
    ext = t * np.hypot(dirv[:, 0], dirv[:, 1])
    act = np.isfinite(t) & (t > 0) & (ext > 1e-12)
    act = np.nonzero(act if near is None else act & np.asarray(near, bool))[0]
    if act.size == 0:
        return out
    K = np.clip(np.ceil(ext[act] / STEP_MM), 1, MAX_SAMPLES).astype(np.int64)
    ray = np.repeat(np.arange(act.size), K)
    k = np.arange(K.sum()) - np.repeat(np.cumsum(K) - K, K) + 1        # 1..K per ray
    s = t[act][ray] * k / K[ray]
    q = p[act][ray, :2] + s[:, None] * dirv[act][ray, :2]
    if locate is not None:
        # the exits predicted first: the samples and the predicted brackets' final ends in
        # one call (:func:`_one_call`), else the samples' answers go on as below
        done, ins = _one_call(inside, p[act, :2], dirv[act, :2], t[act], K, ray, k, q, locate)
        if done is not None:
            out[act] = np.where(np.isnan(done), out[act], done)
            return out
    else:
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
    lo, hi = _bracket(inside, pr[:, :2], dr[:, :2], lo, hi, TOL_MM, locate=locate)
    out[act[r]] = lo
    return out


def _one_call(inside, o, d, t, K, ray, k, q, locate):
    """:func:`footprint_exit`'s samples ``q`` (of rays o + s d, s = t k / K) and, in the same
    call, the final ends of the brackets that the predicted exits give (the first outside
    sample where s >= s*, then :func:`_bracket`'s replay).  Returns (exits (NaN: the ray does
    not leave), the samples' answers) when the samples' first outside ones are the predicted
    ones and every end is as replayed (the exact rounds' result, see :func:`_bracket`), else
    (None, the samples' answers)."""
    n = len(t)
    sp = np.asarray(locate(o, d, np.zeros(n), t), float).ravel()
    lv = np.flatnonzero(np.isfinite(sp))
    if lv.size:
        kp = np.ceil(sp[lv] / t[lv] * K[lv]).astype(np.int64)     # about the first s_k >= s*
        kp = np.clip(kp, 1, K[lv])
        for _ in range(2):       # (the float s_k, not the ratio, decides)
            kp = np.where((kp > 1) & (t[lv] * (kp - 1) / K[lv] >= sp[lv]), kp - 1, kp)
            kp = np.where((kp < K[lv]) & (t[lv] * kp / K[lv] < sp[lv]), kp + 1, kp)
        hi0 = t[lv] * kp / K[lv]
        lo0 = t[lv] * (kp - 1) / K[lv]
        spl = sp[lv]
        hist = _rounds(lambda x, rows: x < spl[rows, None], lo0, hi0, TOL_MM, SECTION_BITS)[3]
        plo, phi = hist[-1]
        tl = np.flatnonzero(plo != lo0)
        th = np.flatnonzero(phi != hi0)
        ends = np.concatenate([o[lv[tl]] + plo[tl, None] * d[lv[tl]],
                               o[lv[th]] + phi[th, None] * d[lv[th]]])
    else:
        kp = np.zeros(0, np.int64)
        ends = np.zeros((0, 2))
    allq = np.concatenate([q, ends])
    got = np.asarray(inside(allq[:, 0], allq[:, 1]), bool)
    ins = got[:len(q)]
    # the samples' first outside ones against the predicted ones
    first = np.zeros(n, np.int64)                   # 0: none outside
    o_ = np.nonzero(~ins)[0]
    if o_.size:
        r, f = np.unique(ray[o_], return_index=True)
        first[r] = k[o_[f]]
    want = np.zeros(n, np.int64)
    want[lv] = kp
    ve = got[len(q):]
    if not np.array_equal(first, want) or not (np.all(ve[:tl.size]) and not np.any(ve[tl.size:])
                                               if lv.size else True):
        return None, ins
    out = np.full(n, np.nan)
    if lv.size:
        out[lv] = plo
    return out, ins


SECTION_BITS = 4   # bits per round of the ray exits' brackets (15 samples a round, one call)
CALL_POINTS = 1000    # a footprint test call costs about as much as this many points


def _bracket(inside, o, d, lo, hi, tol, bits=SECTION_BITS, locate=None):
    """Shrink brackets [lo, hi] of the first exit of o + s d (lo inside, hi outside) to ``tol``:
    each round tests 2^bits - 1 evenly spaced points of every bracket in one call and keeps
    the sub-interval before the first outside one (``bits`` = 1: bisection).

    ``locate(o, d, lo, hi)`` (optional) predicts each exit s* (NaN: none; e.g.
    :meth:`cam.design.footprint.FootprintRaster.crossing`): the rounds are replayed with
    "inside where s < s*" (no test), and the replayed final brackets' ends are tested in one
    call (lo inside, hi outside; an end still at the given lo / hi is that end's given
    state).  Where both agree the result is the rounds' own: every point a round tests lies
    outside [lo', hi'] of the final bracket, on the side the replay put it, when the ray does
    not leave and re-enter the footprint within [lo, hi] (a gap narrower than the bracket,
    which the sampling before it misses too).  The other brackets run the rounds with the
    exact test, as many as the whole batch's (the round count is the batch's)."""
    lo, hi = lo.astype(float).copy(), hi.astype(float).copy()
    if locate is None or lo.size == 0:
        return _rounds(_ray_test(inside, o, d), lo, hi, tol, bits)[:2]
    sp = np.asarray(locate(o, d, lo, hi), float).ravel()
    known = np.isfinite(sp)
    if not known.any():
        return _rounds(_ray_test(inside, o, d), lo, hi, tol, bits)[:2]
    # (rows without a prediction replayed as "inside before the middle": only their widths
    # matter here, for the round count)
    sref = np.where(known, sp, 0.5 * (lo + hi))
    _, _, need, hist = _rounds(lambda s, rows: s < sref[rows, None], lo, hi, tol, bits)
    R = len(hist) - 1
    plo, phi = hist[-1]
    k = np.flatnonzero(known)
    tl = k[plo[k] != lo[k]]                      # ends to test: those the rounds moved
    th = k[phi[k] != hi[k]]
    sq = np.concatenate([plo[tl], phi[th]])
    rq = np.concatenate([tl, th])
    ok = known.copy()
    if rq.size:
        q = o[rq] + sq[:, None] * d[rq]
        ins = np.asarray(inside(q[:, 0], q[:, 1]), bool)
        ok[tl[~ins[:tl.size]]] = False
        ok[th[ins[tl.size:]]] = False
    rest = np.flatnonzero(~ok)
    if rest.size == 0:
        return plo, phi
    # the others with the exact test, R rounds; the batch's exact round count is the most
    # any bracket needs (the replayed ones' counts are their own, the exact ones' are these)
    _, _, need_r, hist_r = _rounds(_ray_test(inside, o[rest], d[rest]), lo[rest], hi[rest],
                                   tol, bits, rounds=R)
    Rt = int(max(need[ok].max(initial=0), need_r.max(initial=0)))
    if Rt > R:      # (an exact bracket needs more rounds than any replayed one: all exact)
        return _rounds(_ray_test(inside, o, d), lo, hi, tol, bits)[:2]
    plo, phi = hist[Rt][0].copy(), hist[Rt][1].copy()
    plo[rest], phi[rest] = hist_r[Rt]
    return plo, phi


def _ray_test(inside, o, d):
    """The exact test of points s (rows, k) along the rays o + s d (rows: which rays)."""
    def test(s, rows):
        q = o[rows][:, None, :] + s[..., None] * d[rows][:, None, :]
        return np.asarray(inside(q[..., 0].ravel(), q[..., 1].ravel()), bool).reshape(s.shape)
    return test


def _rounds(test, lo, hi, tol, bits, rounds=None):
    """The rounds of :func:`_bracket` with the test ``test(s (rows, k), rows)`` -> inside,
    while a bracket is wider than ``tol`` (``rounds``: exactly that many): (lo, hi, the
    rounds each bracket needs to reach ``tol`` (R + 1 where R rounds did not), the brackets
    after 0, 1, .. R rounds)."""
    lo, hi = lo.astype(float).copy(), hi.astype(float).copy()
    f = np.arange(1, 2 ** bits) / 2 ** bits
    rows = np.arange(lo.size)
    need = np.where(hi - lo > tol, -1, 0)
    hist = [(lo, hi)]
    r = 0
    while lo.size and (np.any(hi - lo > tol) if rounds is None else r < rounds):
        s = lo[:, None] + (hi - lo)[:, None] * f[None, :]
        ins = test(s, rows)
        out = ~ins
        has = out.any(axis=1)
        k = np.argmax(out, axis=1)                      # first outside sample
        new_hi = np.where(has, s[rows, k], hi)
        new_lo = np.where(has, np.where(k > 0, s[rows, np.maximum(k - 1, 0)], lo), s[:, -1])
        lo, hi = new_lo, new_hi
        r += 1
        need = np.where((need < 0) & ~(hi - lo > tol), r, need)
        hist.append((lo, hi))
    need = np.where(need < 0, r + 1, need)
    return lo, hi, need, hist


def _round_bits(m: int) -> int:
    """Bits per round for ``m`` brackets that minimise the cost per bit, (CALL_POINTS + m
    (2^b - 1)) / b: bisection for many brackets, wider rounds for a few."""
    return min(range(1, 5), key=lambda b: (CALL_POINTS + m * (2 ** b - 1)) / b)


def clip_thickness(heightfield, surface, p, n, sigma, th) -> np.ndarray:
    """Clip the gouges (``sigma`` < 0) of a :class:`sim.analysis.surface.Thickness` ``th`` of
    design points ``p`` along ``sigma * n`` to the footprint of ``heightfield`` (in place): t,
    the hit point, and the move (the one lowest at the new hit's xy; no second move).  Excess
    rays are left as they are (module doc).  Returns the mask of clipped rays."""
    p = np.asarray(p, float).reshape(-1, 3)
    n = np.asarray(n, float).reshape(-1, 3)
    sig = np.broadcast_to(np.asarray(sigma, float), (len(p),))
    dirv = n * sig[:, None]
    g = sig < 0
    if not g.any():
        return np.zeros(len(p), bool)

    inside = _inside_test(heightfield)
    te = np.asarray(th.t, float).copy()
    # only rays that reach within a lattice cell of the footprint's boundary can leave it
    tree, h = _boundary_index(heightfield)
    ext = np.nan_to_num(np.abs(th.t[g])) * np.hypot(dirv[g, 0], dirv[g, 1])
    if tree is None:
        near = np.zeros(int(g.sum()), bool)
    else:
        dist, _ = tree.query(p[g, :2], distance_upper_bound=float(ext.max() + 2 * h) + 1e-9)
        near = dist <= ext + 1.5 * h + 1e-9
    te[g] = footprint_exit(inside, p[g], dirv[g], th.t[g], near, locate=_locator(heightfield))
    cut = g & np.isfinite(th.t) & (te < th.t)
    if cut.any():
        k = np.nonzero(cut)[0]
        th.t[k] = te[k]
        th.hit[k] = p[k] + te[k, None] * dirv[k]
        _, mv = surface.height(th.hit[k, 0], th.hit[k, 1])
        th.move[k] = np.where(mv >= 0, mv, th.move[k])
        th.moves2[k] = -1
    return cut


EDGE_COARSE_MM = 0.25     # lattice spacing of the first footprint test (features below it: see doc)
EDGE_COARSE_NODES = 400_000
EDGE_FINE_NODES = 4_000_000   # fine footprint tests at most (else a coarser lattice, see crossings)
EDGE_BISECT = 14          # a crossing located to dx / 2^14 along the lattice line
EDGE_OFFSETS_MM = (1e-4, 3e-4, 1e-3, 3e-3, 1e-2, 1.0)   # in from the edge (<= dx / 2)
EDGE_MAX = 512            # gouge candidates on the edge (the deepest vertically first)
EDGE_STEEP_NZ = 0.3       # an edge point steeper than this: its stepped-in points exact


def footprint_crossings(inside, bbox, x0, y0, dx, max_fine=None, locate=None):
    """Points (M, 2) on the footprint's boundary where it crosses the lines of the analysis
    lattice (x0 + i dx, y0 + j dx) between two neighbouring nodes, each on the inside end of
    its bracket (located to dx / 2^EDGE_BISECT), and the inside node of each (M, 2).

    ``inside(x, y)``: the footprint test; ``bbox`` (xmin, ymin, xmax, ymax) bounds the
    footprint.  The lattice is tested first every ``c`` nodes (about EDGE_COARSE_MM); the fine
    nodes of every coarse cell with both kinds of corner, and of its 8 neighbours, follow.
    A hole or island that fits between coarse nodes without touching a neighbour cell's
    corners is missed.  ``max_fine``: returns None when more fine nodes than that would be
    tested; ``locate``: the brackets' predictor (:func:`_bracket`)."""
    xmin, ymin, xmax, ymax = bbox
    i0 = int(np.floor((xmin - x0) / dx)) - 2
    j0 = int(np.floor((ymin - y0) / dx)) - 2
    i1 = int(np.ceil((xmax - x0) / dx)) + 2
    j1 = int(np.ceil((ymax - y0) / dx)) + 2
    c = max(1, int(round(EDGE_COARSE_MM / dx)))
    while ((i1 - i0) // c + 2) * ((j1 - j0) // c + 2) > EDGE_COARSE_NODES:
        c *= 2
    ci = np.arange(i0, i1 + c, c)
    cj = np.arange(j0, j1 + c, c)
    CI, CJ = np.meshgrid(ci, cj)
    cin = np.asarray(inside(x0 + CI * dx, y0 + CJ * dx), bool).reshape(CI.shape)
    mixed = (cin[:-1, :-1] != cin[1:, :-1]) | (cin[:-1, :-1] != cin[:-1, 1:]) | \
            (cin[:-1, :-1] != cin[1:, 1:])
    if not mixed.any():
        return np.zeros((0, 2)), np.zeros((0, 2))
    from cam.design.footprint import dilate3x3
    g2 = dilate3x3(mixed)
    cy, cx = np.nonzero(g2)
    if max_fine is not None and cy.size * (c + 1) ** 2 > max_fine:
        return None
    # the fine nodes of the chosen (closed) cells, each once: node (ky, kx) of the half-open
    # block of cell (cy, cx) (offsets 0..c-1) is kept when a chosen closed cell holds it (the
    # cell itself, or with kx = 0 / ky = 0 its -x / -y / -x-y neighbour); the blocks are those
    # of the chosen cells and of their +x / +y / +x+y neighbours
    ny, nx = g2.shape
    P = np.zeros((ny + 2, nx + 2), bool)      # P[cy + 1, cx + 1]: cell (cy, cx) chosen
    P[1:-1, 1:-1] = g2
    own, wx, wy, wxy = P[1:, 1:], P[1:, :-1], P[:-1, 1:], P[:-1, :-1]   # (ny + 1, nx + 1)
    D = own | wx | wy | wxy
    by, bx = np.nonzero(D)                    # the blocks, row-major
    nb = by.size
    pos = np.full(D.shape, -1, np.int64)
    pos[by, bx] = np.arange(nb)
    k = np.arange(c)
    kx0 = (k == 0)[None, :]                   # (ky, kx) masks of a block
    ky0 = (k == 0)[:, None]
    keep = (own[by, bx][:, None, None]
            | (wx[by, bx][:, None, None] & kx0[None])
            | (wy[by, bx][:, None, None] & ky0[None])
            | (wxy[by, bx][:, None, None] & (kx0 & ky0)[None]))           # (nb, c, c)
    keep = keep.ravel()
    node = np.nonzero(keep)[0]                # node id = block * c^2 + ky * c + kx
    blk, r = np.divmod(node, c * c)
    ky, kx = np.divmod(r, c)
    gi = ci[0] + bx[blk] * c + kx             # lattice indices of the kept nodes
    gj = cj[0] + by[blk] * c + ky
    fin_n = np.asarray(inside(x0 + gi * dx, y0 + gj * dx), bool)
    fin = np.zeros(keep.size, bool)
    fin[node] = fin_n
    A, B = [], []
    for ax in (0, 1):                         # x neighbours, y neighbours
        kk = kx if ax == 0 else ky
        last = kk == c - 1
        nby = by[blk] + np.where(last, ax, 0)
        nbx = bx[blk] + np.where(last, 1 - ax, 0)
        inb = (nby < D.shape[0]) & (nbx < D.shape[1])
        nbk = np.where(inb, pos[np.minimum(nby, D.shape[0] - 1), np.minimum(nbx, D.shape[1] - 1)], -1)
        step = 1 if ax == 0 else c
        nid = np.where(last, nbk * (c * c) + r - (c - 1) * step, node + step)
        ok = (~last | (nbk >= 0))
        ok[ok] = keep[nid[ok]]
        a_, b_ = node[ok], nid[ok]
        dd = fin[a_] != fin[b_]
        a_, b_ = a_[dd], b_[dd]
        A.append(np.where(fin[a_], a_, b_))   # the inside end
        B.append(np.where(fin[a_], b_, a_))
    A, B = np.concatenate(A), np.concatenate(B)
    ab, ar = np.divmod(A, c * c)
    aky, akx = np.divmod(ar, c)
    bb, br = np.divmod(B, c * c)
    bky, bkx = np.divmod(br, c)
    pa = np.stack([x0 + (ci[0] + bx[ab] * c + akx) * dx, y0 + (cj[0] + by[ab] * c + aky) * dx], 1)
    pb = np.stack([x0 + (ci[0] + bx[bb] * c + bkx) * dx, y0 + (cj[0] + by[bb] * c + bky) * dx], 1)
    # (the brackets all have the same width: rounds of _round_bits(M) bits, bisection for
    # thousands of crossings; the number of crossings is that of the lattice, not of a batch)
    sl, _ = _bracket(inside, pa, pb - pa, np.zeros(len(pa)), np.ones(len(pa)),
                     2.0 ** -EDGE_BISECT, bits=_round_bits(len(pa)), locate=locate)
    lo = pa + sl[:, None] * (pb - pa)
    o = np.lexsort((lo[:, 0], lo[:, 1]))
    return lo[o], pa[o]


_CROSSINGS = weakref.WeakKeyDictionary()    # height field -> {(x0, y0, dx): (edge, inside)}
BOUNDARY_DX = 0.05                          # lattice of the boundary index when none is cached


def _bbox(heightfield):
    V = np.asarray(heightfield._verts3d)
    return (V[:, 0].min(), V[:, 1].min(), V[:, 0].max(), V[:, 1].max())


def _inside_test(heightfield):
    """The footprint test of ``heightfield``: its inside-only ``inside(x, y)`` where it has one
    (:meth:`cam.design.heightfield.HeightField.inside`, the same answers), else
    ``query(x, y).inside``."""
    f = getattr(heightfield, "inside", None)
    if callable(f):
        return f
    return lambda x, y: heightfield.query(x, y).inside


def _locator(heightfield):
    """The exit predictor of ``heightfield``'s footprint: its raster's
    (:meth:`cam.design.footprint.FootprintRaster.crossing`, the raster built by the first
    ``inside`` call, looked up when called), NaN where it has none."""
    def locate(o, d, lo, hi):
        r = getattr(heightfield, "__dict__", {}).get("_footprint")
        f = getattr(r, "crossing", None)
        if not callable(f):
            return np.full(len(lo), np.nan)
        return f(o, d, lo, hi)
    return locate


def crossings(heightfield, x0, y0, dx):
    """:func:`footprint_crossings` of ``heightfield``'s footprint on the lattice (x0, y0, dx),
    computed once per height field and lattice."""
    c = _CROSSINGS.setdefault(heightfield, {})
    key = (float(x0), float(y0), float(dx))
    if key not in c:
        inside = _inside_test(heightfield)
        # a lattice at most 2^k times coarser where the fine stage would be too large (a
        # metre-sized footprint at 10 um): its crossings, a lattice step apart along the edge
        h = float(dx)
        while True:
            r = footprint_crossings(inside, _bbox(heightfield), x0, y0, h,
                                    max_fine=EDGE_FINE_NODES, locate=_locator(heightfield))
            if r is not None:
                break
            h *= 2.0
        c[key] = r
        c[("step", key)] = h
    return c[key]


def _boundary_index(heightfield):
    """(k-d tree over points of the footprint's boundary at most a lattice cell apart along it,
    the lattice step h): every boundary point is within 1.5 h of one (sqrt(2) h, a cell's
    diagonal).  From a cached lattice (the analysis's), else one of BOUNDARY_DX."""
    from cam.design.nearest import NearestPoints
    c = _CROSSINGS.setdefault(heightfield, {})
    tree = c.get("tree")
    if tree is None:
        keys = [k for k in c if isinstance(k, tuple) and k[0] != "step"]
        if not keys:
            x0, y0 = _bbox(heightfield)[:2]
            keys = [(float(x0), float(y0), BOUNDARY_DX)]
            crossings(heightfield, *keys[0])
        k = min(keys, key=lambda k: c[("step", k)])
        e = c[k][0]
        tree = c["tree"] = ((NearestPoints(e) if len(e) else None), c[("step", k)])
    return tree


def edge_gouge_candidates(heightfield, surface, x0, y0, dx):
    """Gouge candidates (M, 3) at design points on the footprint's edge and stepped in from it
    (EDGE_OFFSETS_MM, the last half-way to the inside node) where the machined surface is below
    the design (a gouge there or in the band between the edge and the first nodes, which the
    node maps do not see); the deepest EDGE_MAX (vertical depth times n_z), in a fixed order
    (the tiled and untiled analyses hand the same ones over).  Their design is linear between
    the edge point and the inside node, exact where the edge is steeper than EDGE_STEEP_NZ
    (walls included).  Each is given as the point v n_z below its design point along -n (v the
    vertical depth): its foot is the design point, and its distance the exact step's first
    guess of the depth."""
    e, a = crossings(heightfield, x0, y0, dx)
    if len(e) == 0:
        return np.zeros((0, 3))
    # the edge and points stepped in from it (toward the inside node): where -n leans out of
    # the part the deepest in-part depth is a little inside the edge (the ray ends at the wall)
    # (the design at the edge point and the inside node, linear between them: the candidates
    # are only seeds, their feet on the design are found exactly)
    L = np.maximum(np.linalg.norm(a - e, axis=1), 1e-300)
    q = heightfield.query(np.concatenate([e[:, 0], a[:, 0]]), np.concatenate([e[:, 1], a[:, 1]]))
    ok2 = np.asarray(q.inside, bool).reshape(2, -1).all(axis=0)
    z2 = np.asarray(q.z).reshape(2, -1)
    n2 = np.asarray(q.normal, float).reshape(2, -1, 3)
    # (offsets above dx / 2 fall on dx / 2: each distinct offset once)
    off = np.unique(np.concatenate([[0.0], np.minimum(np.array(EDGE_OFFSETS_MM), 0.5 * dx)]))
    w = np.minimum(off[:, None] / L[None, :], 1.0).reshape(-1)        # (offsets x crossings)
    k = np.tile(np.arange(len(e)), off.size)
    xy = e[k] + w[:, None] * (a[k] - e[k])
    z = (1 - w) * z2[0, k] + w * z2[1, k]
    n = (1 - w)[:, None] * n2[0, k] + w[:, None] * n2[1, k]
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    ok = ok2[k]
    # where the design is steep at the edge (a wall rising to it: z ~ -sqrt(2 rho s) at s in
    # from a rim of radius rho) the linear design is far off: the exact one at those points
    st = np.nonzero(ok & (n2[0, k, 2] < EDGE_STEEP_NZ) & (w > 0))[0]
    if st.size:
        qs = heightfield.query(xy[st, 0], xy[st, 1])
        ins = np.asarray(qs.inside, bool)
        z[st] = np.where(ins, qs.z, z[st])
        n[st] = np.where(ins[:, None], np.asarray(qs.normal, float).reshape(-1, 3), n[st])
        ok[st] &= ins
    # walls included: a wall rising to the edge (a cavity's rim) is gouged in its sliver of part
    # between the wall and the edge, which the nodes (dx apart, the wall z^2 / 2 rho from the
    # edge) do not see
    xy, z, n = xy[ok], z[ok], n[ok]
    zm, _ = surface.height(xy[:, 0], xy[:, 1])
    v = (z - zm) * n[:, 2]        # the vertical depth across the surface: a first guess
    keep = np.nonzero(v > 0)[0]
    if keep.size > EDGE_MAX:
        keep = keep[np.argsort(-v[keep], kind="stable")[:EDGE_MAX]]
    est = np.clip(v[keep], 1e-6, 0.3)
    return np.column_stack([xy[keep], z[keep]]) - est[:, None] * n[keep]


def with_edge(P, bound, edge):
    """Gouge candidates ``P`` (N, 3) with their bounds, the edge points (M, 3) in front with
    infinite bounds (always evaluated)."""
    P = np.asarray(P, float).reshape(-1, 3)
    return (np.concatenate([np.asarray(edge, float).reshape(-1, 3), P]),
            np.concatenate([np.full(len(edge), np.inf), np.asarray(bound, float).ravel()]))
