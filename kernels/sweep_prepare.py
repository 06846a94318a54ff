"""Segment parameters and row bands for the sweep kernels (NumPy, float64 maths).

``prepare(segments, seg_move, x0, y0, dx, ny, nx, R, r, kind, real_np)`` orients every
segment so that z rises along it and returns (segf (N, 17) in the kernel's precision, segi
(N, 7) int32, bptr, bseg: CSR lists of the segments (ascending) whose reach crosses each band
of BAND rows, number of segments inside the grid).  Coordinates are local to each segment:
the start's nearest node (ic, jc) and its offset (fx, fy) in mm.  For ball tools, segi's last
column flags a predecessor on the same straight pass and segf's last holds the margin delta of
the kernel's predecessor skip (_predecessors, kernels.sweep_kernel.pred_trim).
"""
import numpy as np

from kernels.reference import _profile

VERTICAL_EPS = 1e-9   # mm: shorter xy extent -> vertical segment (tool axis fixed)
BAND = 4              # rows per band of the segment lists

# segment parameter columns
_F_FX, _F_FY, _F_EX, _F_EY, _F_L, _F_Z0, _F_Z1, _F_M, _F_C1, _F_K, _F_M4, _F_C3, _F_C2, \
    _F_CQ1, _F_CQ0, _F_Q0, _F_DELTA, _F_SDELTA = range(18)
_NF = 18


def err_consts(real_np):
    """(err_sqrt, err_sum): a computed ball value lies within (1 + k) err_sqrt R +
    err_sum (|z0| + |z1| + 2 R + k (R + L)) of the exact envelope of its rounded parameters
    (square roots of differences rounded by a few ulps of R^2, rounded sums), with margin."""
    ulp = 2.0 ** -24 if np.dtype(real_np) == np.float32 else 2.0 ** -53
    return 2.0 * (16.0 * ulp) ** 0.5, 64.0 * ulp
_I_IC, _I_JC, _I_JLO, _I_JHI, _I_MOVE, _I_FLAGS, _I_PRED, _I_SUCC = range(8)
_NI = 8


def prepare(segments, seg_move, x0, y0, dx, ny, nx, R, r, kind, real_np, origin=(0, 0),
            exact=None, ordering="index"):
    """Segment parameters (float64 maths, stored in the kernel's precision) and row bands.
    ``origin`` (j0, i0): global node index of the window's first node; (x0, y0) is the global
    grid's origin, so a window computes exactly what the whole grid computes there.
    ``exact``: bool (N,), the segments whose removed depth must be that of applying the
    segments in order (None: none of them); only a pair of consecutive segments both outside it gets
    the successor skip (_successors).
    ``ordering``: the order of each band's list: "index" (ascending), "lowest" (the segments
    likely to end lowest on the band first: :func:`band_order`) or "reverse" (descending,
    for tests); out of index order, each segment of ``exact`` keeps its place between the
    segments before and after it."""
    oj, oi = int(origin[0]), int(origin[1])
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 3)
    mov = np.asarray(seg_move, dtype=np.int64).reshape(-1)
    p0 = seg[:, 0].copy()
    p1 = seg[:, 1].copy()
    flip = p0[:, 2] > p1[:, 2]
    p0[flip], p1[flip] = seg[flip, 1], seg[flip, 0]
    d = p1 - p0
    L = np.hypot(d[:, 0], d[:, 1])
    vert = L < VERTICAL_EPS
    Ls = np.where(vert, 1.0, L)
    ex = np.where(vert, 1.0, d[:, 0] / Ls)
    ey = np.where(vert, 0.0, d[:, 1] / Ls)
    m = np.where(vert, 0.0, d[:, 2] / Ls)
    L = np.where(vert, 0.0, L)
    z1 = np.where(vert, p0[:, 2], p1[:, 2])
    horiz = vert | (m == 0)
    ic = np.rint((p0[:, 0] - x0) / dx)
    jc = np.rint((p0[:, 1] - y0) / dx)
    fx = p0[:, 0] - x0 - ic * dx
    fy = p0[:, 1] - y0 - jc * dx
    ylo = np.minimum(p0[:, 1], p1[:, 1]) - R
    yhi = np.maximum(p0[:, 1], p1[:, 1]) + R
    xlo = np.minimum(p0[:, 0], p1[:, 0]) - R
    xhi = np.maximum(p0[:, 0], p1[:, 0]) + R
    ic -= oi
    jc -= oj
    jlo = np.maximum(np.ceil((ylo - y0) / dx - 1e-3) - oj, 0)
    jhi = np.minimum(np.floor((yhi - y0) / dx + 1e-3) - oj, ny - 1)
    inside = (jlo <= jhi) & (xhi >= x0 + dx * (oi - 1)) & (xlo <= x0 + dx * (oi + nx))
    inside &= np.isfinite(seg).all(axis=(1, 2))
    inside &= (np.abs(ic) < 2 ** 30) & (np.abs(jc) < 2 ** 30)
    k = np.sqrt(1.0 + m * m)
    a = R - r
    M4 = 1.0 + m * m
    m2r2 = m * m * r * r
    segf = np.zeros((len(seg), _NF), np.float64)
    segf[:, _F_FX], segf[:, _F_FY], segf[:, _F_EX], segf[:, _F_EY] = fx, fy, ex, ey
    segf[:, _F_L], segf[:, _F_Z0], segf[:, _F_Z1], segf[:, _F_M] = L, p0[:, 2], z1, m
    segf[:, _F_C1], segf[:, _F_K] = m / k, k
    segf[:, _F_M4], segf[:, _F_C3] = M4, 2 * a * M4
    segf[:, _F_C2], segf[:, _F_CQ1], segf[:, _F_CQ0] = M4 * a * a - m2r2, -2 * a * m2r2, -m2r2 * a * a
    segf[:, _F_Q0] = r * m / np.sqrt(M4)
    segi = np.zeros((len(seg), _NI), np.int64)
    segi[:, _I_IC] = np.where(inside, ic, 0)
    segi[:, _I_JC] = np.where(inside, jc, 0)
    segi[:, _I_JLO] = np.where(inside, jlo, 1)
    segi[:, _I_JHI] = np.where(inside, jhi, 0)
    segi[:, _I_MOVE] = mov
    xal = ~vert & (d[:, 1] == 0)
    segi[:, _I_FLAGS] = (vert.astype(np.int64) | (horiz.astype(np.int64) << 1)
                         | (xal.astype(np.int64) << 2))
    yal = ~vert & (d[:, 0] == 0)
    pred = np.zeros(len(seg), np.int64)
    if kind == 0 and len(seg) > 1:
        pred = _predecessors(seg, flip, xal, yal, inside)
        # delta of the predecessor skip (kernels.sweep_kernel.pred_trim): k's envelope lies
        # below the ball at B by delta^2 / (2 R), twice the error bound of a computed value,
        # twice over; the predecessor must be no shorter than delta
        e_sqrt, e_sum = err_consts(real_np)
        kb = np.maximum(k[1:], k[:-1])
        err = (1.0 + kb) * e_sqrt * R + e_sum * (np.abs(p0[1:, 2]) + np.abs(z1[1:]) + 2.0 * R
                                                + kb * (R + L[1:]))
        dlt = np.sqrt(8.0 * R * err)
        raw = pred.copy()
        pred[1:] = np.where(L[:-1] > dlt, pred[1:], 0)
        segf[1:, _F_DELTA] = np.where(pred[1:] != 0, dlt, 0.0)
        if exact is None or not np.all(exact):
            # successor skip of i - 1 (the trimmed piece) against i: the same pair, the roles
            # swapped; delta from both pieces' error bounds, and i no shorter than delta
            ex_ = np.zeros(len(seg), bool) if exact is None else np.asarray(exact, bool).reshape(-1)
            kb2 = np.maximum(k[1:], k[:-1])
            zs = np.maximum(np.abs(p0[1:, 2]) + np.abs(z1[1:]), np.abs(p0[:-1, 2]) + np.abs(z1[:-1]))
            err2 = (1.0 + kb2) * e_sqrt * R + e_sum * (zs + 2.0 * R
                                                      + kb2 * (R + np.maximum(L[1:], L[:-1])))
            dlt2 = np.sqrt(8.0 * R * err2)
            ok = (raw[1:] != 0) & (L[1:] > dlt2) & ~ex_[1:] & ~ex_[:-1]
            succ = np.zeros(len(seg), np.int64)
            # bit 1: B is the start of the trimmed piece's oriented form (bit 2 of the pair's
            # predecessor bits), bit 2: B is the start of the dominating one's (bit 1)
            succ[:-1] = np.where(ok, (raw[1:] & 9) | ((raw[1:] & 4) >> 1) | ((raw[1:] & 2) << 1), 0)
            segi[:, _I_SUCC] = succ
            segf[:-1, _F_SDELTA] = np.where(ok, dlt2, 0.0)
    segi[:, _I_PRED] = pred
    # row bands: CSR lists of segment indices (ascending) per band of BAND rows
    idx = np.nonzero(inside)[0]
    b0 = (jlo[idx] // BAND).astype(np.int64)
    b1 = (jhi[idx] // BAND).astype(np.int64)
    cnt = b1 - b0 + 1
    nb = (ny + BAND - 1) // BAND
    rep_seg = np.repeat(idx, cnt)
    offs = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    rep_band = np.repeat(b0, cnt) + offs
    # (a stable sort of 16-bit keys is a radix sort: several times faster, the same order)
    order = np.argsort(rep_band.astype(np.uint16) if nb <= 0xFFFF else rep_band, kind="stable")
    bseg = rep_seg[order].astype(np.int32)
    if ordering != "index" and len(bseg):
        rb = rep_band[order]
        bseg = bseg[band_order(bseg, rb, ordering, p0, p1, R, r, y0 + oj * dx, dx,
                               exact)].astype(np.int32)
    bptr = np.zeros(nb + 1, np.int64)
    bptr[1:] = np.bincount(rep_band, minlength=nb)[:nb]
    bptr = np.cumsum(bptr).astype(np.int32)
    if len(bseg) == 0:
        bseg = np.zeros(1, np.int32)
    return (np.ascontiguousarray(segf.astype(real_np)), np.ascontiguousarray(segi.astype(np.int32)),
            bptr, bseg, int(inside.sum()))



def band_order(bseg, band, ordering, p0, p1, R, r, y_first, dx, exact=None):
    """Permutation of the band lists ``bseg`` (segment indices, grouped by ``band`` and
    ascending within each) that keeps the bands and, per band, puts first the segments whose
    lower bound over the band's rows is least (ordering "lowest": the segment's lowest tip z
    plus the tool's height at the y gap between the band's rows and the segment's y extent;
    ties by index), or the segments in descending index ("reverse").  With ``exact`` (bool per
    segment) every segment in it stays between the segments before and after it (the lists
    are ordered within the runs between those segments).  ``p0``, ``p1``: the oriented end
    points (z rising); ``R``, ``r``: the tool's radius and corner radius; ``y_first``: y of
    the window's first row."""
    if ordering == "reverse":
        key = -bseg.astype(np.float64)
    elif ordering == "lowest":
        ylo = np.minimum(p0[:, 1], p1[:, 1])[bseg]
        yhi = np.maximum(p0[:, 1], p1[:, 1])[bseg]
        yb0 = y_first + (band * BAND) * dx
        gy = np.maximum(np.maximum(ylo - (yb0 + (BAND - 1) * dx), yb0 - yhi), 0.0)
        key = p0[bseg, 2] + _profile(np.minimum(gy, R), R, r)
    else:
        raise ValueError(f"unknown band ordering {ordering!r}")
    # one stable sort of a composite key (the lists come grouped by band, ascending: equal
    # keys keep index order): band, then the run between segments of ``exact``, then the key
    band = band.astype(np.float64)
    if exact is not None and np.any(exact):
        ex = np.asarray(exact, bool).reshape(-1)
        cum = np.cumsum(ex)
        band = band * (2.0 * cum[-1] + 1.0) + (2 * (cum - ex) + ex)[bseg]
    key -= key.min()
    return np.argsort(band * (2.0 * key.max() + 1.0) + key, kind="stable")


def _predecessors(seg, flip, xal, yal, inside):
    """Per segment i: nonzero when segment i - 1 of this array ends exactly where i starts,
    both are x-aligned (or both y-aligned) and they continue the same line the other way from
    that shared point B (a straight pass cut into pieces); bit 0: such a predecessor, bit 1: B
    is the start of i's oriented (z-rising) form, bit 2: B is the start of i - 1's, bit 3:
    y-aligned.  The kernel then skips the nodes on B's side where i's value comes from the
    ball at B but i - 1's envelope lies provably below it (kernels.sweep_kernel.pred_trim)."""
    n = len(seg)
    out = np.zeros(n, np.int64)
    if n < 2:
        return out
    a, b = seg[:-1], seg[1:]
    same = (a[:, 1] == b[:, 0]).all(axis=1) & inside[:-1] & inside[1:]
    ox = xal[:-1] & xal[1:] & ((a[:, 0, 0] - a[:, 1, 0]) * (b[:, 1, 0] - b[:, 0, 0]) < 0)
    oy = yal[:-1] & yal[1:] & ((a[:, 0, 1] - a[:, 1, 1]) * (b[:, 1, 1] - b[:, 0, 1]) < 0)
    ok = same & (ox | oy)
    # B is seg[i][0]: the oriented start of i unless i is flipped; B is seg[i-1][1]: the
    # oriented start of i - 1 only if i - 1 is flipped
    bits = (1 | (~flip[1:]).astype(np.int64) << 1 | flip[:-1].astype(np.int64) << 2
            | oy.astype(np.int64) << 3)
    out[1:] = np.where(ok, bits, 0)
    return out


__all__ = ["prepare", "band_order", "BAND", "VERTICAL_EPS"]
