"""Per-node analysis kernels (Taichi): the fast deviation path's interpolation and local
quadric distance (see ``sim.analysis.deviation.deviation_maps_fast`` for the maths and error budget).

``interp_deviation(X0, X1, X2, W, z, valid_cell, c, h, out_v, out_n, out_nz, ...)``
evaluates, for every node (j, i) of ``z`` (ny, nx), the y-pass of the separable cubic
interpolant whose x-pass results are ``X0, X1, X2`` ((ncy + 3, nx) float64: value, d/dt, d2/dt2
along x at the coarse rows), with the Lagrange weights ``W`` (3, c, 4) (derivative order,
fraction index, tap), giving the design height f, gradient g and Hessian H (scaled by 1/h);
then v = z - f (f itself is not stored: the caller takes z - v), the signed distance d from
(0, 0, v) to z = g.d + d'Hd/2 (one Newton step from the tangent-plane foot), clamped to
sign(v) min(|d|, |v|), and the z component of the unit normal 1/sqrt(1 + |g|^2) (stored as
float32).  Nodes whose coarse cell (j // c, i // c) is not valid get NaN; cells at the
footprint's edge may use a one-sided (shifted) stencil, evaluated in 2-D from the coarse
heights.
All arithmetic in float64, in the same order of terms as the NumPy version, divisions as
products with one reciprocal (the results agree to a few ulps).  Parallel over rows; no state.
Each row goes in runs of cells of one code: a run of centred cells in blocks of ``BLOCK``
nodes, whose interpolated values are gathered into local arrays, so that the quadric step
runs as a loop without branches or global stores, which LLVM vectorises (2x the scalar
loop on the thesis-scale map).
It also classifies every node (``out_cls``) so that the caller finds the nodes that need the
exact closest point without further passes over the maps.
Taichi compiles with fast math: a change to a kernel's source can move results by an ulp
(the class map's addition moved 0.15 % of the thesis-scale nodes by <= 4.4e-16 mm).
"""

import time

import numpy as np

from kernels import sweep as _S
from kernels import taichi_runtime as _R

_k: dict = {}
_timing = {"compile_s": 0.0}
BLOCK = 64          # nodes per block of the interpolation's vectorised loop


def _build(zdt):
    ti = _R._ti

    @ti.func
    def lag(t, der: ti.template()):
        """Cubic Lagrange weights (nodes -1, 0, 1, 2) at t, or their t-derivatives."""
        w = ti.Vector([0.0, 0.0, 0.0, 0.0], dt=ti.f64)
        if ti.static(der == 0):
            w = ti.Vector([-t * (t - 1) * (t - 2) / 6, (t + 1) * (t - 1) * (t - 2) / 2,
                           -(t + 1) * t * (t - 2) / 2, (t + 1) * t * (t - 1) / 6], dt=ti.f64)
        elif ti.static(der == 1):
            w = ti.Vector([-(3 * t * t - 6 * t + 2) / 6, (3 * t * t - 4 * t - 1) / 2,
                           -(3 * t * t - 2 * t - 2) / 2, (3 * t * t - 1) / 6], dt=ti.f64)
        else:
            w = ti.Vector([-(6 * t - 6) / 6, (6 * t - 4) / 2, -(6 * t - 2) / 2, (6 * t) / 6],
                          dt=ti.f64)
        return w

    @ti.func
    def distance(v, gx, gy, hxx, hxy, hyy, vex):
        """(the clamped signed distance, n_z, class 2 or 3) of one interpolated node from its
        vertical offset v and the design's gradient and Hessian there (module doc); no
        branches (selects), so that a loop over nodes vectorises."""
        g2 = 1.0 + gx * gx + gy * gy
        ig2 = 1.0 / g2
        ax = v * gx * ig2
        ay = v * gy * ig2
        tx = gx + hxx * ax + hxy * ay
        ty = gy + hxy * ax + hyy * ay
        qv = gx * ax + gy * ay + 0.5 * (hxx * ax * ax + 2 * hxy * ax * ay + hyy * ay * ay) - v
        fx = ax + qv * tx
        fy = ay + qv * ty
        jxx = 1 + tx * tx + qv * hxx
        jxy = tx * ty + qv * hxy
        jyy = 1 + ty * ty + qv * hyy
        det = jxx * jyy - jxy * jxy
        det = ti.select(ti.abs(det) > 1e-300, det, 1.0)
        idet = 1.0 / det
        ax = ax - (jyy * fx - jxy * fy) * idet
        ay = ay - (-jxy * fx + jxx * fy) * idet
        qv = gx * ax + gy * ay + 0.5 * (hxx * ax * ax + 2 * hxy * ax * ay + hyy * ay * ay) - v
        d = ti.sqrt(ax * ax + ay * ay + qv * qv)
        d = ti.select(qv > 0, -d, ti.select(qv == 0, 0.0, d))
        # sign(v) * min(|d|, |v|)
        dd = ti.min(ti.abs(d), ti.abs(v))
        dd = ti.select(v < 0, -dd, ti.select(v == 0, 0.0, dd))
        k1 = ti.select((v < vex) & (v > -vex), ti.u8(2), ti.u8(3))
        return dd, ti.sqrt(ig2), k1

    @ti.kernel
    def interp(X0: ti.types.ndarray(dtype=ti.f64, ndim=2),
               X1: ti.types.ndarray(dtype=ti.f64, ndim=2),
               X2: ti.types.ndarray(dtype=ti.f64, ndim=2),
               W: ti.types.ndarray(dtype=ti.f64, ndim=3),
               z: ti.types.ndarray(dtype=zdt, ndim=2),
               vc: ti.types.ndarray(dtype=ti.i8, ndim=2),
               Zc: ti.types.ndarray(dtype=ti.f64, ndim=2),
               c: ti.i32, sx: ti.f64,
               ov: ti.types.ndarray(dtype=ti.f64, ndim=2),
               on: ti.types.ndarray(dtype=ti.f64, ndim=2),
               onz: ti.types.ndarray(dtype=ti.f32, ndim=2),
               ocls: ti.types.ndarray(dtype=ti.u8, ndim=2),
               xin: ti.types.ndarray(dtype=ti.u8, ndim=1),
               yin: ti.types.ndarray(dtype=ti.u8, ndim=1),
               vex: ti.f64):
        ny = z.shape[0]
        nx = z.shape[1]
        nvy = vc.shape[0]
        nvx = vc.shape[1]
        nan = ti.cast(0.0, ti.f64) / ti.cast(0.0, ti.f64)
        s2 = sx * sx
        for j in range(ny):
            a = j // c
            k = j - a * c
            av = ti.min(a, nvy - 1)
            w00 = W[0, k, 0]
            w01 = W[0, k, 1]
            w02 = W[0, k, 2]
            w03 = W[0, k, 3]
            w10 = W[1, k, 0]
            w11 = W[1, k, 1]
            w12 = W[1, k, 2]
            w13 = W[1, k, 3]
            w20 = W[2, k, 0]
            w21 = W[2, k, 1]
            w22 = W[2, k, 2]
            w23 = W[2, k, 3]
            # the row in runs of cells of one kind: runs of centred cells (most of the map)
            # in blocks of BLOCK nodes, gathered into local arrays and evaluated by a loop
            # without branches or global stores (LLVM vectorises it), then stored
            bv = ti.Vector.zero(ti.f64, BLOCK)     # v = z - f
            bgx = ti.Vector.zero(ti.f64, BLOCK)
            bgy = ti.Vector.zero(ti.f64, BLOCK)
            bxx = ti.Vector.zero(ti.f64, BLOCK)
            bxy = ti.Vector.zero(ti.f64, BLOCK)
            byy = ti.Vector.zero(ti.f64, BLOCK)
            bd = ti.Vector.zero(ti.f64, BLOCK)     # the clamped distance
            bn = ti.Vector.zero(ti.f64, BLOCK)     # n_z
            bc = ti.Vector.zero(ti.u8, BLOCK)      # class
            i = 0
            while i < nx:
                cell = i // c
                cv = vc[av, ti.min(cell, nvx - 1)]
                iend = ti.min(nx, (cell + 1) * c)
                if cv <= 0:
                    for ii in range(i, iend):
                        ov[j, ii] = nan
                        on[j, ii] = nan
                        onz[j, ii] = ti.cast(nan, ti.f32)
                        k0 = ti.u8(0)
                        if cv < 0 and xin[ii] != 0 and yin[j] != 0:
                            k0 = ti.u8(1)
                        ocls[j, ii] = k0
                else:
                    if cv == 1:     # a run of centred cells
                        e = cell + 1
                        while e * c < nx and vc[av, ti.min(e, nvx - 1)] == 1:
                            e += 1
                        iend = ti.min(nx, e * c)
                    ib = i
                    while ib < iend:
                        n = ti.min(BLOCK, iend - ib)
                        if cv == 1:
                            for t in range(n):
                                ii = ib + t
                                p0 = X0[a, ii]
                                p1 = X0[a + 1, ii]
                                p2 = X0[a + 2, ii]
                                p3 = X0[a + 3, ii]
                                q0 = X1[a, ii]
                                q1 = X1[a + 1, ii]
                                q2 = X1[a + 2, ii]
                                q3 = X1[a + 3, ii]
                                fz = p0 * w00 + p1 * w01 + p2 * w02 + p3 * w03
                                bv[t] = ti.cast(z[j, ii], ti.f64) - fz
                                bgx[t] = (q0 * w00 + q1 * w01 + q2 * w02 + q3 * w03) * sx
                                bgy[t] = (p0 * w10 + p1 * w11 + p2 * w12 + p3 * w13) * sx
                                bxx[t] = (X2[a, ii] * w00 + X2[a + 1, ii] * w01
                                          + X2[a + 2, ii] * w02 + X2[a + 3, ii] * w03) * s2
                                bxy[t] = (q0 * w10 + q1 * w11 + q2 * w12 + q3 * w13) * s2
                                byy[t] = (p0 * w20 + p1 * w21 + p2 * w22 + p3 * w23) * s2
                        else:
                            # one-sided stencil (footprint edge): 4 x 4 coarse nodes from Zc
                            code = ti.cast(cv, ti.i32) - 2
                            sy = code // 3 - 1
                            sxh = code - (code // 3) * 3 - 1
                            ty = ti.cast(k, ti.f64) / c - sy
                            wy0 = lag(ty, 0)
                            wy1 = lag(ty, 1)
                            wy2 = lag(ty, 2)
                            r0 = a + sy
                            c0 = cell + sxh
                            for t in range(n):
                                ii = ib + t
                                tx = ti.cast(ii - cell * c, ti.f64) / c - sxh
                                wx0 = lag(tx, 0)
                                wx1 = lag(tx, 1)
                                wx2 = lag(tx, 2)
                                fz = ti.cast(0.0, ti.f64)   # (a bare 0.0 would be f32)
                                gx = ti.cast(0.0, ti.f64)
                                gy = ti.cast(0.0, ti.f64)
                                hxx = ti.cast(0.0, ti.f64)
                                hxy = ti.cast(0.0, ti.f64)
                                hyy = ti.cast(0.0, ti.f64)
                                for p in ti.static(range(4)):
                                    r_0 = ti.cast(0.0, ti.f64)
                                    r_1 = ti.cast(0.0, ti.f64)
                                    r_2 = ti.cast(0.0, ti.f64)
                                    for q in ti.static(range(4)):
                                        zq = Zc[r0 + p, c0 + q]
                                        r_0 += wx0[q] * zq
                                        r_1 += wx1[q] * zq
                                        r_2 += wx2[q] * zq
                                    fz += wy0[p] * r_0
                                    gx += wy0[p] * r_1
                                    gy += wy1[p] * r_0
                                    hxx += wy0[p] * r_2
                                    hxy += wy1[p] * r_1
                                    hyy += wy2[p] * r_0
                                bv[t] = ti.cast(z[j, ii], ti.f64) - fz
                                bgx[t] = gx * sx
                                bgy[t] = gy * sx
                                bxx[t] = hxx * s2
                                bxy[t] = hxy * s2
                                byy[t] = hyy * s2
                        for t in range(BLOCK):
                            dd, nz, k1 = distance(bv[t], bgx[t], bgy[t], bxx[t], bxy[t], byy[t],
                                                  vex)
                            bd[t] = dd
                            bn[t] = nz
                            bc[t] = k1
                        for t in range(n):
                            ov[j, ib + t] = bv[t]
                            on[j, ib + t] = bd[t]
                            onz[j, ib + t] = ti.cast(bn[t], ti.f32)
                            ocls[j, ib + t] = bc[t]
                        ib += BLOCK
                i = iend

    return interp


def _build_stats():
    ti = _R._ti
    # Taichi compiles with fast math: comparisons cannot be trusted to see NaN or inf, so
    # these kernels classify values by their bits (integer operations)
    ABS = 0x7FFFFFFFFFFFFFFF
    EXP = 0x7FF0000000000000

    @ti.func
    def finite(x):
        return (ti.bit_cast(x, ti.u64) & ti.u64(ABS)) < ti.u64(EXP)

    @ti.func
    def isnan(x):
        return (ti.bit_cast(x, ti.u64) & ti.u64(ABS)) > ti.u64(EXP)

    @ti.kernel
    def row_stats(a: ti.types.ndarray(dtype=ti.f64, ndim=2),
                  b: ti.types.ndarray(dtype=ti.f64, ndim=2),
                  out: ti.types.ndarray(dtype=ti.f64, ndim=2)):
        """Per row of a and b: count, sum, sum of squares, max, min of the finite values
        (max/min 0 for a row with none: the count says so)."""
        for j in range(a.shape[0]):
            na = 0
            sa = ti.cast(0.0, ti.f64)
            qa = ti.cast(0.0, ti.f64)
            ha = ti.cast(0.0, ti.f64)
            la = ti.cast(0.0, ti.f64)
            nb = 0
            sb = ti.cast(0.0, ti.f64)
            qb = ti.cast(0.0, ti.f64)
            hb = ti.cast(0.0, ti.f64)
            lb = ti.cast(0.0, ti.f64)
            for i in range(a.shape[1]):
                x = a[j, i]
                if finite(x):
                    if na == 0:
                        ha = x
                        la = x
                    na += 1
                    sa += x
                    qa += x * x
                    ha = ti.max(ha, x)
                    la = ti.min(la, x)
                y = b[j, i]
                if finite(y):
                    if nb == 0:
                        hb = y
                        lb = y
                    nb += 1
                    sb += y
                    qb += y * y
                    hb = ti.max(hb, y)
                    lb = ti.min(lb, y)
            out[j, 0] = ti.cast(na, ti.f64)
            out[j, 1] = sa
            out[j, 2] = qa
            out[j, 3] = ha
            out[j, 4] = la
            out[j, 5] = ti.cast(nb, ti.f64)
            out[j, 6] = sb
            out[j, 7] = qb
            out[j, 8] = hb
            out[j, 9] = lb

    @ti.kernel
    def scallop_rows(nd: ti.types.ndarray(dtype=ti.f64, ndim=2),
                     inside: ti.types.ndarray(dtype=ti.u8, ndim=2),
                     mv: ti.types.ndarray(dtype=ti.i32, ndim=2),
                     lut: ti.types.ndarray(dtype=ti.u8, ndim=1),
                     smap: ti.types.ndarray(dtype=ti.f64, ndim=2),
                     region: ti.types.ndarray(dtype=ti.u8, ndim=2),
                     out: ti.types.ndarray(dtype=ti.f64, ndim=2),
                     arg: ti.types.ndarray(dtype=ti.i32, ndim=1)):
        """region = inside & lut[move] (index -1 -> the last entry); smap = max(nd, 0) in the
        region (NaN counts as 0), NaN outside; per row: count, sum, sum of squares, max of
        smap, then the count, min and max of the finite nd values in the region (min/max 0
        when none), and the first column of the max (-1 for an empty row)."""
        nan = ti.bit_cast(ti.u64(0x7FF8000000000000), ti.f64)
        nl = lut.shape[0]
        for j in range(nd.shape[0]):
            n = 0
            s1 = ti.cast(0.0, ti.f64)
            s2 = ti.cast(0.0, ti.f64)
            best = ti.cast(0.0, ti.f64)
            bi = -1
            nf = 0
            lo = ti.cast(0.0, ti.f64)
            hi = ti.cast(0.0, ti.f64)
            for i in range(nd.shape[1]):
                m = mv[j, i]
                if m < 0:
                    m = nl - 1
                if inside[j, i] != 0 and lut[m] != 0:
                    x = nd[j, i]
                    v = ti.cast(0.0, ti.f64)
                    if not isnan(x) and x > 0:     # fmax(x, 0): NaN -> 0
                        v = x
                    if finite(x):
                        if nf == 0:
                            lo = x
                            hi = x
                        nf += 1
                        lo = ti.min(lo, x)
                        hi = ti.max(hi, x)
                    smap[j, i] = v
                    region[j, i] = ti.u8(1)
                    n += 1
                    s1 += v
                    s2 += v * v
                    if bi < 0 or v > best:
                        best = v
                        bi = i
                else:
                    smap[j, i] = nan
                    region[j, i] = ti.u8(0)
            out[j, 0] = ti.cast(n, ti.f64)
            out[j, 1] = s1
            out[j, 2] = s2
            out[j, 3] = best
            out[j, 4] = ti.cast(nf, ti.f64)
            out[j, 5] = lo
            out[j, 6] = hi
            arg[j] = bi

    @ti.func
    def block_value(a: ti.template(), wh: ti.template(), use_wh, j0, i0, s):
        """The value of largest magnitude among the non-NaN values of the s x s block of
        ``a`` at (j0, i0) (only where wh != 0 when use_wh): the block's min if |min| > |max|,
        else its max; NaN for a block with none."""
        hi = ti.cast(0.0, ti.f64)
        lo = ti.cast(0.0, ti.f64)
        got = 0
        for u in range(s):
            for w in range(s):
                j = j0 + u
                i = i0 + w
                x = a[j, i]
                if not isnan(x) and (use_wh == 0 or wh[j, i] != 0):
                    if got == 0:
                        hi = x
                        lo = x
                        got = 1
                    hi = ti.max(hi, x)
                    lo = ti.min(lo, x)
        r = ti.bit_cast(ti.u64(0x7FF8000000000000), ti.f64)
        if got != 0:
            r = hi
            if ti.abs(lo) > ti.abs(hi):
                r = lo
        return r

    @ti.kernel
    def block_extreme(a: ti.types.ndarray(dtype=ti.f64, ndim=2),
                      wh: ti.types.ndarray(dtype=ti.u8, ndim=2),
                      use_wh: ti.i32, s: ti.i32,
                      red: ti.types.ndarray(dtype=ti.f64, ndim=2)):
        """red[p, q] = the value of largest magnitude among the non-NaN values of the s x s
        block (p, q) of a (only where wh != 0 when use_wh): the block's min if |min| > |max|,
        else its max; NaN for a block with none."""
        for p, q in ti.ndrange(red.shape[0], red.shape[1]):
            red[p, q] = block_value(a, wh, use_wh, p * s, q * s, s)

    @ti.kernel
    def hist_range(a: ti.types.ndarray(dtype=ti.f64, ndim=2),
                   wh: ti.types.ndarray(dtype=ti.u8, ndim=2), use_wh: ti.i32,
                   out: ti.types.ndarray(dtype=ti.f64, ndim=2)):
        """Per row: count, min, max of the finite values of a (where wh != 0 when use_wh)."""
        for j in range(a.shape[0]):
            n = 0
            lo = ti.cast(0.0, ti.f64)
            hi = ti.cast(0.0, ti.f64)
            for i in range(a.shape[1]):
                x = a[j, i]
                if finite(x) and (use_wh == 0 or wh[j, i] != 0):
                    if n == 0:
                        lo = x
                        hi = x
                    n += 1
                    lo = ti.min(lo, x)
                    hi = ti.max(hi, x)
            out[j, 0] = ti.cast(n, ti.f64)
            out[j, 1] = lo
            out[j, 2] = hi

    @ti.func
    def hist_add(counts: ti.template(), g, x, scale, edges: ti.template(), nb, first, last,
                 norm):
        """The binning of one value into row g of ``counts`` (:func:`hist_count`'s rule)."""
        if finite(x):
            v = x * scale
            if v >= first and v <= last:
                b = ti.cast((v - first) * norm, ti.i32)   # an estimate: then exact
                b = ti.max(0, ti.min(b, nb - 1))
                while b > 0 and v < edges[b]:
                    b -= 1
                while b < nb - 1 and v >= edges[b + 1]:
                    b += 1
                counts[g, b] = counts[g, b] + 1

    @ti.kernel
    def hist_count(a: ti.types.ndarray(dtype=ti.f64, ndim=2),
                   wh: ti.types.ndarray(dtype=ti.u8, ndim=2), use_wh: ti.i32,
                   scale: ti.f64, edges: ti.types.ndarray(dtype=ti.f64, ndim=1),
                   counts: ti.types.ndarray(dtype=ti.i32, ndim=2)):
        """counts[j, b]: the finite values v = a * scale of row j (where wh != 0 when use_wh)
        with edges[b] <= v < edges[b + 1] (the last bin closed), as numpy.histogram bins
        them; values outside [edges[0], edges[-1]] are not counted."""
        nb = edges.shape[0] - 1
        first = edges[0]
        last = edges[nb]
        norm = nb / (last - first)
        for j in range(a.shape[0]):
            for i in range(a.shape[1]):
                if use_wh == 0 or wh[j, i] != 0:
                    hist_add(counts, j, a[j, i], scale, edges, nb, first, last, norm)

    @ti.kernel
    def block_hist(a: ti.types.ndarray(dtype=ti.f64, ndim=2),
                   whb: ti.types.ndarray(dtype=ti.u8, ndim=2), use_whb: ti.i32,
                   whh: ti.types.ndarray(dtype=ti.u8, ndim=2), use_whh: ti.i32,
                   s: ti.i32, red: ti.types.ndarray(dtype=ti.f64, ndim=2),
                   scale: ti.f64, edges: ti.types.ndarray(dtype=ti.f64, ndim=1),
                   counts: ti.types.ndarray(dtype=ti.i32, ndim=2)):
        """block_extreme (where ``whb``) and hist_count (where ``whh``) in one pass over
        ``a``, by groups of ``s`` rows: ``red`` (ny // s, nx // s) as block_extreme's, and
        ``counts`` (groups, bins) per group of rows as hist_count's per row (their sums over
        the rows are the same counts)."""
        ny = a.shape[0]
        nx = a.shape[1]
        nby = red.shape[0]
        nbx = red.shape[1]
        nb = edges.shape[0] - 1
        first = edges[0]
        last = edges[nb]
        norm = nb / (last - first)
        for g in range(counts.shape[0]):
            j0 = g * s
            if g < nby:
                for q in range(nbx):
                    red[g, q] = block_value(a, whb, use_whb, j0, q * s, s)
            # the group's rows again (in cache now), whole, for the histogram
            for j in range(j0, ti.min(j0 + s, ny)):
                for i in range(nx):
                    if use_whh == 0 or whh[j, i] != 0:
                        hist_add(counts, g, a[j, i], scale, edges, nb, first, last, norm)

    return {"row_stats": row_stats, "scallop_rows": scallop_rows,
            "block_extreme": block_extreme, "hist_range": hist_range,
            "hist_count": hist_count, "block_hist": block_hist}


def _build_crests():
    ti = _R._ti
    ABS = 0x7FFFFFFFFFFFFFFF
    EXP = 0x7FF0000000000000

    @ti.func
    def seg_env(sg: ti.template(), s, R2, x, y):
        """(has, z): the lowest point of ball segment ``s`` above (x, y) (has = 0: out of
        reach); the terms of sim.analysis.scallop.ball_segment_envelope."""
        has = 0
        best = ti.cast(0.0, ti.f64)
        for e in range(2):
            cx = sg[s, 3 * e]
            cy = sg[s, 3 * e + 1]
            cz = sg[s, 3 * e + 2]
            d2 = (x - cx) * (x - cx) + (y - cy) * (y - cy)
            if d2 <= R2:
                v = cz - ti.sqrt(R2 - d2)
                if has == 0 or v < best:
                    best = v
                has = 1
        if sg[s, 10] > 0.0:                      # L > 0
            ex = sg[s, 6]
            ey = sg[s, 7]
            ez = sg[s, 8]
            Ls = sg[s, 9]
            a = 1.0 - ez * ez
            wx = x - sg[s, 0]
            wy = y - sg[s, 1]
            bxy = wx * ex + wy * ey
            cc = wx * wx + wy * wy - bxy * bxy - R2
            disc = (ez * bxy) * (ez * bxy) - a * cc
            if a > 1e-14 and disc >= 0:
                sv = (ez * bxy - ti.sqrt(disc)) / a
                t = (bxy + sv * ez) / Ls
                if t >= 0 and t <= 1:
                    v = sg[s, 2] + sv
                    if has == 0 or v < best:
                        best = v
                    has = 1
        return has, best

    @ti.func
    def env(sg: ti.template(), st: ti.template(), cnt: ti.template(), R2m: ti.template(),
            m, x, y):
        has = 0
        best = ti.cast(0.0, ti.f64)
        for k in range(cnt[m]):
            h, v = seg_env(sg, st[m] + k, R2m[m], x, y)
            if h != 0 and (has == 0 or v < best):
                best = v
                has = 1
        return has, best

    @ti.func
    def diff(ha, ea, hb, eb):
        """(class, value) of ea - eb with +inf for an envelope out of reach: class 0 finite,
        1 +inf, 2 -inf, 3 NaN (inf - inf)."""
        cls = 3
        v = ti.cast(0.0, ti.f64)
        if ha != 0 and hb != 0:
            cls = 0
            v = ea - eb
        elif ha != 0:
            cls = 2
        elif hb != 0:
            cls = 1
        return cls, v

    @ti.kernel
    def roots(xa: ti.types.ndarray(dtype=ti.f64, ndim=1), ya: ti.types.ndarray(dtype=ti.f64, ndim=1),
              xb: ti.types.ndarray(dtype=ti.f64, ndim=1), yb: ti.types.ndarray(dtype=ti.f64, ndim=1),
              ma: ti.types.ndarray(dtype=ti.i32, ndim=1), mb: ti.types.ndarray(dtype=ti.i32, ndim=1),
              seglen: ti.types.ndarray(dtype=ti.f64, ndim=1),
              sg: ti.types.ndarray(dtype=ti.f64, ndim=2),
              st: ti.types.ndarray(dtype=ti.i32, ndim=1), cnt: ti.types.ndarray(dtype=ti.i32, ndim=1),
              R2m: ti.types.ndarray(dtype=ti.f64, ndim=1), max_iter: ti.i32, tol: ti.f64,
              out_t: ti.types.ndarray(dtype=ti.f64, ndim=1),
              out_z: ti.types.ndarray(dtype=ti.f64, ndim=1),
              out_ok: ti.types.ndarray(dtype=ti.u8, ndim=1)):
        for q in range(xa.shape[0]):
            x0 = xa[q]
            y0 = ya[q]
            dxq = xb[q] - x0
            dyq = yb[q] - y0
            a_ = ma[q]
            b_ = mb[q]
            out_ok[q] = ti.u8(0)
            out_t[q] = 0.5
            out_z[q] = 0.0
            c0 = 3
            f0 = ti.cast(0.0, ti.f64)
            lo = ti.cast(0.0, ti.f64)
            hi = ti.cast(1.0, ti.f64)
            clo = 3
            flo = ti.cast(0.0, ti.f64)
            chi = 3
            fhi = ti.cast(0.0, ti.f64)
            side = 0
            zgood = 0
            # one evaluation site (a small kernel to build): pass 0 at A (t = 0), pass 1 at
            # B (t = 1), then the Illinois steps
            for it in range(max_iter + 2):
                tt = ti.cast(0.0, ti.f64)
                if it == 1:
                    tt = 1.0
                elif it >= 2:
                    tt = 0.5 * (lo + hi)
                    if clo == 0 and chi == 0 and fhi - flo > 0:
                        tt = (lo * fhi - hi * flo) / (fhi - flo)
                    tt = ti.min(ti.max(tt, lo), hi)
                px = x0 + tt * dxq
                py = y0 + tt * dyq
                ha, ea = env(sg, st, cnt, R2m, a_, px, py)
                hb, eb = env(sg, st, cnt, R2m, b_, px, py)
                ct, ft = diff(ha, ea, hb, eb)
                if it == 0:
                    c0, f0 = ct, ft
                elif it == 1:
                    # a sign change: a lower at A (f0 <= 0), b lower at B (f1 >= 0), not
                    # both ends out of reach of one of the moves
                    ok0 = (c0 == 0 and f0 <= 0) or c0 == 2
                    ok1 = (ct == 0 and ft >= 0) or ct == 1
                    if not (ok0 and ok1) or ((c0 == 1 or c0 == 2) and (ct == 1 or ct == 2)):
                        break
                    out_ok[q] = ti.u8(2)      # a sign change; 1 once it has a height
                    clo, flo = c0, f0
                    chi, fhi = ct, ft
                else:
                    out_t[q] = tt
                    zgood = 0
                    if ha != 0 or hb != 0:
                        zgood = 1
                        zc = ea
                        if ha == 0 or (hb != 0 and eb < ea):
                            zc = eb
                        out_z[q] = zc
                    neg = (ct == 0 and ft < 0) or ct == 2
                    if neg:
                        lo = tt
                        clo, flo = ct, ft
                        if side == -1:
                            fhi = fhi * 0.5
                        side = -1
                    else:
                        hi = tt
                        if side == 1:
                            flo = flo * 0.5
                        chi, fhi = ct, ft
                        side = 1
                    if (ct == 0 and ti.abs(ft) < tol) or (hi - lo) * seglen[q] < tol:
                        break
            if out_ok[q] == 2 and zgood == 1:
                out_ok[q] = ti.u8(1)

    return roots


def crest_roots(xa, ya, xb, yb, ma, mb, seglen, segs, start, count, R2, max_iter, tol):
    """The Illinois roots of env_a - env_b on the grid edges a -> b of
    :func:`sim.analysis.scallop._crest_roots` for ball tools, edges in parallel.

    ``segs`` (S, 11) per segment: the ball centres at both ends (tip + R z), the unit
    direction, the length (1 where 0) and the length; ``start``/``count`` per move its
    segments, ``R2`` the squared radius per move.  Returns (t, z, state): state 0 no sign
    change, 1 a crest at parameter t with height z, 2 a sign change without a height."""
    ks = _k.get("crests")
    if ks is None:
        _S.init(_S._state.get("requested") or "cpu")
        ks = _k["crests"] = _build_crests()
    n = int(np.size(xa))
    t = np.empty(n)
    z = np.empty(n)
    ok = np.empty(n, np.uint8)
    c = np.ascontiguousarray
    _first_call("crest_roots", ks, c(xa, np.float64), c(ya, np.float64), c(xb, np.float64),
                c(yb, np.float64), c(ma, np.int32), c(mb, np.int32), c(seglen, np.float64),
                c(segs, np.float64), c(start, np.int32), c(count, np.int32), c(R2, np.float64),
                int(max_iter), float(tol), t, z, ok)
    return t, z, ok


def _stats_kernels():
    _S.init(_S._state.get("requested") or "cpu")
    ks = _k.get("stats")
    if ks is None:
        ks = _k["stats"] = _build_stats()
    return ks


def _first_call(name, fn, *args):
    key = "called_" + name
    t0 = time.perf_counter()
    with _R.LAUNCH:
        fn(*args)
    if key not in _k:   # the first call compiles (or loads from Taichi's offline cache)
        _k[key] = True
        _timing["compile_s"] += time.perf_counter() - t0


def row_stats(a, b):
    """(ny, 10) per-row count, sum, sum of squares, max, min of the finite values of the
    (ny, nx) float64 maps a and b (columns 0-4: a, 5-9: b; max/min 0 in a row with none).
    Rows in parallel."""
    ks = _stats_kernels()
    a = np.ascontiguousarray(a, np.float64)
    b = np.ascontiguousarray(b, np.float64)
    out = np.empty((a.shape[0], 10))
    _first_call("row_stats", ks["row_stats"], a, b, out)
    return out


def scallop_rows(nd, inside, move_map, feed_lut):
    """(smap, region, rows (ny, 7): count, sum, sum of squares, max of smap, count, min,
    max of the finite ``nd`` in the region; first argmax per row) -- see the kernel's
    docstring.  ``feed_lut`` is bool per move plus one last entry for
    index -1."""
    ks = _stats_kernels()
    nd = np.ascontiguousarray(nd, np.float64)
    ny, nx = nd.shape
    ins = np.ascontiguousarray(inside, bool).view(np.uint8)
    mv = np.ascontiguousarray(move_map, np.int32)
    lut = np.ascontiguousarray(feed_lut, bool).view(np.uint8)
    smap = np.empty((ny, nx))
    region = np.empty((ny, nx), np.uint8)
    rows = np.empty((ny, 7))
    arg = np.empty(ny, np.int32)
    _first_call("scallop_rows", ks["scallop_rows"], nd, ins, mv, lut, smap, region, rows, arg)
    return smap, region.view(bool), rows, arg


def block_extreme(a, s, where=None):
    """(ny // s, nx // s) block values of largest magnitude of map ``a`` (see the kernel),
    blocks in parallel; ``where`` (bool map): values outside count as NaN."""
    ks = _stats_kernels()
    a = np.ascontiguousarray(a, np.float64)
    ny, nx = a.shape
    red = np.empty((ny // s, nx // s))
    if where is None:
        wh, use = np.zeros((1, 1), np.uint8), 0
    else:
        wh, use = np.ascontiguousarray(where, bool).view(np.uint8), 1
    _first_call("block_extreme", ks["block_extreme"], a, wh, use, int(s), red)
    return red


def block_histogram(a, s, edges, scale=1.0, where_block=None, where_hist=None):
    """(:func:`block_extreme` ``(a, s, where_block)``, :func:`histogram_counts` ``(a, edges,
    scale, where_hist)``) in one parallel pass over the map (groups of ``s`` rows): the same
    values and counts."""
    ks = _stats_kernels()
    a = np.ascontiguousarray(a, np.float64)
    ny, nx = a.shape
    red = np.empty((ny // s, nx // s))
    wb, ub = _where_u8(where_block)
    wh, uh = _where_u8(where_hist)
    edges = np.ascontiguousarray(edges, np.float64)
    # one row of counts per group of s rows, and one for the rows below the last block
    counts = np.zeros((ny // s + (1 if ny % s else 0), edges.size - 1), np.int32)
    _first_call("block_hist", ks["block_hist"], a, wb, ub, wh, uh, int(s), red,
                float(scale), edges, counts)
    return red, counts.sum(axis=0, dtype=np.int64)


def _where_u8(where):
    if where is None:
        return np.zeros((1, 1), np.uint8), 0
    return np.ascontiguousarray(where, bool).view(np.uint8), 1


def finite_range(a, where=None):
    """(count, min, max) of the finite values of the float64 map ``a`` (inside the bool map
    ``where``); min and max None when there are none.  Rows in parallel."""
    ks = _stats_kernels()
    a = np.ascontiguousarray(a, np.float64)
    wh, use = _where_u8(where)
    out = np.empty((a.shape[0], 3))
    _first_call("hist_range", ks["hist_range"], a, wh, use, out)
    got = out[:, 0] > 0
    n = int(out[:, 0].sum())
    if not n:
        return 0, None, None
    return n, float(out[got, 1].min()), float(out[got, 2].max())


def histogram_counts(a, edges, scale=1.0, where=None):
    """numpy.histogram(a[where & finite] * scale, bins=edges)[0] for equal-width ``edges``
    (int64 counts; values outside the edges not counted), rows in parallel."""
    ks = _stats_kernels()
    a = np.ascontiguousarray(a, np.float64)
    wh, use = _where_u8(where)
    edges = np.ascontiguousarray(edges, np.float64)
    counts = np.zeros((a.shape[0], edges.size - 1), np.int32)
    _first_call("hist_count", ks["hist_count"], a, wh, use, float(scale), edges, counts)
    return counts.sum(axis=0, dtype=np.int64)


def interp_deviation(X0, X1, X2, W, z, valid_cell, c, h, out_v, out_n, out_nz,
                     Zc=None, out_cls=None, x_in=None, y_in=None, v_exact=np.inf):
    """See the module docstring.  Outputs are (ny, nx) C-contiguous arrays, float64 but
    ``out_nz`` float32 (the normal's z component, rounded once from float64).
    ``valid_cell`` codes: 0 not interpolated (NaN), -1 the same but near the footprint,
    1 centred stencil, 2 + 3 (sy + 1) + (sx + 1) a stencil shifted by (sy, sx) coarse nodes,
    evaluated from the coarse heights ``Zc`` (ncy + 3, ncx + 3) directly.  ``X0..X2`` may be
    wider than nx (only columns < nx are read).
    ``out_cls`` (uint8 (ny, nx), optional) classifies the nodes for the caller: 0 not
    interpolated, 1 not interpolated in a code -1 cell with x_in[i] and y_in[j] (uint8
    flags), 2 interpolated with |v| < v_exact, 3 interpolated with |v| >= v_exact."""
    if Zc is None:
        Zc = np.zeros((1, 1))
    ny, nx = np.shape(z)
    if out_cls is None:
        out_cls = np.empty((ny, nx), np.uint8)
    x_in = np.ones(nx, np.uint8) if x_in is None else np.ascontiguousarray(x_in, bool).view(np.uint8)
    y_in = np.ones(ny, np.uint8) if y_in is None else np.ascontiguousarray(y_in, bool).view(np.uint8)
    _S.init(_S._state.get("requested") or "cpu")
    key = str(z.dtype)
    kern = _k.get(key)
    first = kern is None
    if first:
        kern = _build(_R._ti.f32 if z.dtype == np.float32 else _R._ti.f64)
        _k[key] = kern
    t0 = time.perf_counter()
    args = (np.ascontiguousarray(X0), np.ascontiguousarray(X1), np.ascontiguousarray(X2),
            np.ascontiguousarray(W, np.float64), z, np.ascontiguousarray(valid_cell, np.int8),
            np.ascontiguousarray(Zc, np.float64), int(c), float(1.0 / h), out_v, out_n,
            out_nz, out_cls, x_in, y_in, float(v_exact))
    with _R.LAUNCH:
        kern(*args)
    if first:   # the first call compiles (or loads from Taichi's offline cache)
        _timing["compile_s"] += time.perf_counter() - t0


def timings() -> dict:
    """Seconds spent in the first call of each kernel (compile or offline-cache load + run)."""
    return dict(_timing)


def available() -> bool:
    try:
        _S.init(_S._state.get("requested") or "cpu")
        return True
    except Exception:  # noqa: BLE001 - NumPy path otherwise
        return False
