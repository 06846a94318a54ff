"""The Taichi kernels of the swept-tool envelopes (see :mod:`kernels.sweep` for the method).

``build(real_name)`` -> (sweep on fields, load, store, sweep on ndarrays) for "f32" or "f64":
one kernel body, templated on the tool kind and on the CPU's chunked ball/flat path.  The
segment parameter columns it reads are those of :mod:`kernels.sweep_prepare`.  ``ties`` = 1
(a template: the chunked path with band lists out of program order): a value equal to a
node's height replaces it when its move is lower, and a segment whose culling bound equals
the chunk's maximum is applied, so that a node ends with the earliest segment attaining its
height, as in program order (with ascending moves; kernels.sweep._ordering); ``ties`` = 0:
program order, strict ``<``.
"""
import types

import numpy as np

from kernels import taichi_runtime as _R
from kernels.sweep_prepare import err_consts

CHUNK = 64            # nodes per row chunk of the culling maxima
GROUP = 64            # segments per group of the ball/flat chunk loop (bits of a mask)
WINDOW = 64           # chunks per window of those masks


def build(real_name: str):
    ti = _R._ti
    real = ti.f32 if real_name == "f32" else ti.f64
    big = 1e30
    # Newton stops once a step is below tolq: with quadratic convergence the root is then
    # within ~ (P''/2P') tolq^2, and the envelope value error is second order in that again
    tolq_rel = 1e-4 if real_name == "f32" else 1e-7
    reach_rel = 1e-6 if real_name == "f32" else 1e-12   # reach: d^2 <= R^2 (1 + reach_rel)
    lb_eps = 2e-6 if real_name == "f32" else 4e-15      # slack of the culling lower bound

    @ti.func
    def bull_root(v2, absv, a, rc, M4, C3, C2, CQ1, CQ0, Q0, qw, tolq):
        """Root q in [max(0,|v|-a), rc] of the torus-contact quartic (safeguarded Newton)."""
        lo = ti.max(absv - a, 0.0)
        hi = rc
        q = ti.max(lo, Q0)
        if qw >= lo and qw <= hi:
            q = qw
        else:
            # cold start: the v = 0 root corrected by one fixed-point step of
            # tan(alpha) = m rho / sqrt(rho^2 - v^2), q = r sin(alpha)
            rho0 = a + q
            s0 = ti.sqrt(ti.max(rho0 * rho0 - v2, 1e-12))
            T = ti.sqrt(M4 - 1.0) * rho0 / s0
            q = ti.min(ti.max(rc * T / ti.sqrt(1.0 + T * T), lo), hi)
        c2 = C2 - v2
        for _it in range(60):
            P = (((M4 * q + C3) * q + c2) * q + CQ1) * q + CQ0
            if P == 0:
                break
            dP = ((4.0 * M4 * q + 3.0 * C3) * q + 2.0 * c2) * q + CQ1
            step = P / dP
            if ti.abs(step) <= tolq:
                q = ti.min(ti.max(q - step, lo), hi)
                break
            if P < 0:
                lo = q
            else:
                hi = q
            qn = q - step
            if not (qn > lo and qn < hi):
                qn = 0.5 * (lo + hi)
            q = qn
            if hi - lo <= tolq:
                break
        return q

    @ti.func
    def bull_root_warm(v2, absv, a, rc, M4, C3, C2, CQ1, CQ0, Q0, qp, tolq):
        """Root from a good prediction qp: one Newton step, then a second whose size checks
        convergence (branch-free in the common case); the safeguarded solve otherwise."""
        lo = ti.max(absv - a, 0.0)
        hi = rc
        c2 = C2 - v2
        q = ti.min(ti.max(qp, lo), hi)
        P = (((M4 * q + C3) * q + c2) * q + CQ1) * q + CQ0
        dP = ((4.0 * M4 * q + 3.0 * C3) * q + 2.0 * c2) * q + CQ1
        q = ti.min(ti.max(q - P / dP, lo), hi)
        P = (((M4 * q + C3) * q + c2) * q + CQ1) * q + CQ0
        dP = ((4.0 * M4 * q + 3.0 * C3) * q + 2.0 * c2) * q + CQ1
        step = P / dP
        res = q - step
        # accepting a last step of size d leaves an error ~ (P''/2P') d^2 << d
        if not (ti.abs(step) <= 100.0 * tolq and res >= lo and res <= hi):
            res = bull_root(v2, absv, a, rc, M4, C3, C2, CQ1, CQ0, Q0, q, tolq)
        return res

    @ti.func
    def bull_value(u, v2, sstar, L, z0, m, a, rc, rc2, R2t):
        """Envelope value for the free minimiser s* clamped into [u - L, u]."""
        val = ti.cast(big, real)
        sc = ti.min(ti.max(sstar, u - L), u)
        r2c = v2 + sc * sc
        if r2c <= R2t:
            ee = ti.min(ti.max(ti.sqrt(r2c) - a, 0.0), rc)
            hh = rc - ti.sqrt(ti.max(rc2 - ee * ee, 0.0))
            val = z0 + m * (u - sc) + hh
        return val

    @ti.func
    def bull_general(xl, yl, ex, ey, L, z0, m, a, rc, rc2, R2t, M4, C3, C2, CQ1, CQ0, Q0, qp,
                     tolq, horiz):
        """One node, any segment direction: (value, root q used for the warm start)."""
        u = xl * ex + yl * ey
        v = yl * ex - xl * ey
        v2 = v * v
        val = ti.cast(big, real)
        q = ti.cast(-1.0, real)
        if v2 <= R2t:
            if horiz:
                val = bull_value(u, v2, 0.0, L, z0, m, a, rc, rc2, R2t)
            else:
                if qp >= 0:
                    q = bull_root_warm(v2, ti.abs(v), a, rc, M4, C3, C2, CQ1, CQ0, Q0, qp, tolq)
                else:
                    q = bull_root(v2, ti.abs(v), a, rc, M4, C3, C2, CQ1, CQ0, Q0, qp, tolq)
                rho = a + q
                sstar = ti.sqrt(ti.max(rho * rho - v2, 0.0))
                if u - L <= sstar and sstar <= u:     # free minimiser inside: contact at q
                    val = z0 + m * (u - sstar) + (rc - ti.sqrt(ti.max(rc2 - q * q, 0.0)))
                else:
                    val = bull_value(u, v2, sstar, L, z0, m, a, rc, rc2, R2t)
        return ti.Vector([val, q], dt=real)

    ibits = ti.i32 if real_name == "f32" else ti.i64
    ishift = 31 if real_name == "f32" else 63
    imask = 0x7FFFFFFF if real_name == "f32" else 0x7FFFFFFFFFFFFFFF

    @ti.func
    def okey(x):
        """Integer key of a float, ordered like the float (no NaN): integer max reductions
        vectorise where float ones do not."""
        b = ti.bit_cast(x, ibits)
        return b ^ ((b >> ishift) & ibits(imask))

    @ti.func
    def from_key(k):
        return ti.bit_cast(k ^ ((k >> ishift) & ibits(imask)), real)

    @ti.func
    def put(z: ti.template(), mv: ti.template(), j, i, val, mid, rem):
        zo = z[j, i]
        r = rem
        if val < zo:
            r = ti.max(rem, zo - val)
            z[j, i] = val
            mv[j, i] = mid
        return r

    @ti.func
    def row_interval(segf: ti.template(), segi: ti.template(), s, j, dx, R, R2t, cbeg, cend):
        """Node interval [i0, i1] of row j inside segment s's reach (stadium chord), clipped
        to [cbeg, cend] (empty: i0 > i1)."""
        ic = segi[s, 0]
        jc = segi[s, 1]
        fx = segf[s, 0]
        fy = segf[s, 1]
        ex = segf[s, 2]
        ey = segf[s, 3]
        L = segf[s, 4]
        yl = ti.cast(j - jc, real) * dx - fy
        xa = ti.cast(big, real)
        xb = ti.cast(-big, real)
        if yl * yl <= R2t:
            c0 = ti.sqrt(ti.max(R2t - yl * yl, 0.0))
            xa = ti.min(xa, -c0)
            xb = ti.max(xb, c0)
        y1l = yl - L * ey
        x1l = L * ex
        if y1l * y1l <= R2t:
            c1 = ti.sqrt(ti.max(R2t - y1l * y1l, 0.0))
            xa = ti.min(xa, x1l - c1)
            xb = ti.max(xb, x1l + c1)
        if L > 0:
            blo = ti.cast(-big, real)
            bhi = ti.cast(big, real)
            if ti.abs(ex) > 1e-12:
                a1 = (-yl * ey) / ex
                a2 = (L - yl * ey) / ex
                blo = ti.max(blo, ti.min(a1, a2))
                bhi = ti.min(bhi, ti.max(a1, a2))
            elif yl * ey < 0 or yl * ey > L:
                blo = ti.cast(big, real)
            if ti.abs(ey) > 1e-12:
                b1 = (yl * ex - R) / ey
                b2 = (yl * ex + R) / ey
                blo = ti.max(blo, ti.min(b1, b2))
                bhi = ti.min(bhi, ti.max(b1, b2))
            elif ti.abs(yl * ex) > R:
                blo = ti.cast(big, real)
            if blo <= bhi:
                xa = ti.min(xa, blo)
                xb = ti.max(xb, bhi)
        i0 = 1
        i1 = 0
        if xa <= xb:
            i0 = ti.max(cbeg, ic + ti.cast(ti.ceil((xa + fx) / dx - 1e-3), ti.i32))
            i1 = ti.min(cend, ic + ti.cast(ti.floor((xb + fx) / dx + 1e-3), ti.i32))
        return ti.Vector([i0, i1], dt=ti.i32)

    @ti.func
    def chunk_bound(kind: ti.template(), ca, cb, ic, fx, dx, L, ex, gyr, z0, R, R2, a, rc, rc2):
        """Lower bound of the segment's envelope over nodes ca..cb of the row: lowest tip z
        + the tool's height at the least xy distance between the nodes and the segment
        (bounding boxes), less a few ulps (the bound and the values round differently)."""
        xca = ti.cast(ca - ic, real) * dx - fx
        xcb = ti.cast(cb - ic, real) * dx - fx
        gxc = ti.max(0.0, ti.max(ti.min(0.0, L * ex) - xcb, xca - ti.max(0.0, L * ex)))
        dd2 = gxc * gxc + gyr * gyr
        lb = z0
        if ti.static(kind == 0):
            lb = z0 + R - ti.sqrt(ti.max(R2 - dd2, 0.0))
        elif ti.static(kind == 2):
            ee = ti.sqrt(dd2) - a
            if ee > 0:
                lb = z0 + rc - ti.sqrt(ti.max(rc2 - ee * ee, 0.0))
        return lb - ti.cast(lb_eps, real) * (ti.abs(z0) + R)

    # error bound of a computed ball value against the exact envelope of its (rounded)
    # parameters, per mm of R: square roots of rounded differences (sqrt of a few ulps of
    # R^2) and rounded sums
    err_sqrt, err_sum = err_consts(np.float32 if real_name == "f32" else np.float64)

    u_rel = 1e-5 if real_name == "f32" else 1e-12       # slack of the node offsets u

    @ti.func
    def chunk_lb_xal(ca, cb, ic, dx, fx, ex, L, z0, z1, m, kb, v2r, wr, sbr, Aint, R, R2):
        """Lower bound of the ball's values on nodes ca..cb of a row along an x-aligned
        segment (node_value modes 0, 1): along such a row the envelope falls to u = 0 (the
        lowest tip point) and rises after it, so its least value over the nodes is its value
        at the nearest u to 0 (moved a little nearer, for the nodes' rounded u), less the
        error bound of computed values (err_sqrt, err_sum; kernels.sweep_kernel)."""
        xa = ti.cast(ca - ic, real) * dx - fx
        xb = ti.cast(cb - ic, real) * dx - fx
        du = ti.cast(u_rel, real) * (R + L + ti.abs(xa) + ti.abs(xb))
        ua = xa * ex
        ub = xb * ex
        umin = ti.min(ua, ub)
        umax = ti.max(ua, ub)
        zero = ti.cast(0.0, real)
        val = z0 + R - wr                           # the nodes span u = 0
        if umin > du or umax < -du:
            us = umin - du
            if umax < -du:
                us = -umax - du
            if umax < -du or us < sbr:              # front cap
                val = z0 + R - ti.sqrt(ti.max(R2 - (us * us + v2r), zero))
            elif us <= L + sbr:                     # interior line
                val = Aint + m * us
            else:                                   # back cap
                ul = us - L
                val = z1 + R - ti.sqrt(ti.max(R2 - (ul * ul + v2r), zero))
        return val - ((1.0 + kb) * ti.cast(err_sqrt, real) * R
                      + ti.cast(err_sum, real) * (ti.abs(z0) + ti.abs(z1) + 2.0 * R + m * (R + L)))

    @ti.func
    def pred_row_skip(pf, us, L, dlt, c1s, c1k, R):
        """Whether a row at along-track offset us (s's u; y-aligned s and predecessor k, see
        pred_trim) lies wholly where s cannot lower a node: with xi the row's offset from B
        into s and w = sqrt(R^2 - v^2) in [0, R], s's value there comes from the ball at B
        for xi < +-c1s w (B the start / end of s), and k's contact lies delta or more from B
        for xi <= -+c1k w - delta (B the start / end of k)."""
        ts = c1s
        if pf & 2 == 0:
            ts = -c1s
        tk = -c1k
        if pf & 4 == 0:
            tk = c1k
        xi = us
        if pf & 2 == 0:
            xi = L - us
        c = ti.min(ts, tk)
        return xi < ti.min(c * R, 0.0) - dlt

    @ti.func
    def pred_trim(pf, fx, ex, L, dlt, sbs, sbk, ic, dx, i0, i1):
        """Node interval [i0, i1] of a ball segment s on an x-aligned row, less the nodes on
        the side of the point B it shares with its predecessor k (pf: bits of
        sweep_prepare._predecessors) that s cannot lower: there s's value is that of the
        ball at B, while k (applied to the row earlier, or culled) reaches them with a
        contact point at least delta from B along the row, so that k's envelope lies below
        the ball at B by delta^2 / (2 R) at least (the row's section of a ball has curvature
        >= 1/R) -- more than both computed values' errors (delta: sweep_prepare's
        column _F_DELTA, 0 where s has no such k).  sbs, sbk: s's and k's offsets
        sbr of the tangent point on this row; in s's along-track u, the ball at B serves
        u < sbs (B the start of s) or u > L + sbs (B its end), and k's contact reaches B at
        u = -tk (resp. L + tk), tk = +-sbk (B the start / end of k)."""
        tk = sbk
        if pf & 4 == 0:
            tk = -sbk
        r0 = i0
        r1 = i1
        if pf & 2 != 0:             # B = start of s: skip u < ucut
            ucut = ti.min(sbs, -tk) - dlt
            if ex > 0:
                r0 = ti.max(i0, ic + ti.cast(ti.floor((ucut + fx) / dx), ti.i32))
            else:
                r1 = ti.min(i1, ic + ti.cast(ti.ceil((fx - ucut) / dx), ti.i32))
        else:                       # B = end of s: skip u > ucut
            ucut = L + ti.max(sbs, tk) + dlt
            if ex > 0:
                r1 = ti.min(i1, ic + ti.cast(ti.ceil((ucut + fx) / dx), ti.i32))
            else:
                r0 = ti.max(i0, ic + ti.cast(ti.floor((fx - ucut) / dx), ti.i32))
        return ti.Vector([r0, r1], dt=ti.i32)

    # float32 (8 lanes): all CHUNK lanes of a chunk, a constant trip count (no scalar
    # remainder); float64 (4 lanes): just the nodes in reach (measured faster)
    full_lanes = real_name == "f32"

    @ti.func
    def lane0(k):
        r = k
        if ti.static(full_lanes):
            r = 0
        return r

    @ti.func
    def lane1(k):
        r = k
        if ti.static(full_lanes):
            r = CHUNK
        return r

    @ti.func
    def smax(x, y):
        r = ti.max(x, y)
        if ti.static(full_lanes):        # one instruction instead of max + NaN fix-up
            r = ti.select(x > y, x, y)
        return r

    @ti.func
    def smin(x, y):
        r = ti.min(x, y)
        if ti.static(full_lanes):
            r = ti.select(x < y, x, y)
        return r

    @ti.func
    def closed_form(kind: ti.template(), xal, ca, cb, ic, dx, fx, ex, L, sbr, v2r, R2t):
        """Which closed form serves nodes ca..cb of the row (``node_value`` mode): 0 ball
        interior line, 1 ball x-aligned, 2 ball any direction, 3 flat x-aligned, 4 flat any
        direction; -1: an x-aligned ball row out of reach (nothing to do)."""
        sel = 4
        if ti.static(kind == 0):
            sel = 2
            if xal:
                sel = 1
                ua = (ti.cast(ca - ic, real) * dx - fx) * ex
                ub = (ti.cast(cb - ic, real) * dx - fx) * ex
                if ua >= sbr and ua <= L + sbr and ub >= sbr and ub <= L + sbr:
                    sel = 0
                elif v2r > R2t:
                    sel = -1
        elif xal:
            sel = 3
        return sel

    @ti.func
    def node_value(mode: ti.template(), t, dx, fx, ex, ey, yl, L, z0, z1, m, cw2, kb, v2r, wr,
                   sbr, Aint, R, R2, tolR2, tolL):
        """Envelope value at the node t = i - ic (a float) of the row (big out of reach),
        branch-free; ``mode``: 0
        ball interior line (x-aligned rows), 1 ball x-aligned, 2 ball any direction, 3 flat
        x-aligned, 4 flat any direction (x-aligned rows: v^2 = v2r, w = wr constant)."""
        zero = ti.cast(0.0, real)
        bigr = ti.cast(big, real)
        xl = t * dx - fx
        val = bigr
        if ti.static(mode == 0):
            val = Aint + m * (xl * ex)
        elif ti.static(mode == 1):
            u = xl * ex
            c0 = u < sbr
            c1 = u > L + sbr
            uc = ti.select(c0, u, u - L)
            X = R2 - (uc * uc + v2r)
            capv = ti.select(c0, z0, z1) + R - ti.sqrt(smax(X, zero))
            capv = ti.select(X >= -tolR2, capv, bigr)
            val = ti.select(c0 | c1, capv, Aint + m * u)
        elif ti.static(mode == 2):
            u = xl * ex + yl * ey
            v = yl * ex - xl * ey
            v2 = v * v
            cw = cw2 * smax(R2 - v2, zero)
            ul = u - L
            c0 = (u <= 0) | (u * u <= cw)
            c1 = (ul >= 0) & (ul * ul >= cw)
            A = ti.select(c0, z0 + R, ti.select(c1, z1 + R, z0 + R + m * u))
            B = ti.select(c0 | c1, ti.cast(1.0, real), kb)
            X = ti.select(c0, R2 - (u * u + v2), ti.select(c1, R2 - (ul * ul + v2), R2 - v2))
            val = ti.select(X >= -tolR2, A - B * ti.sqrt(smax(X, zero)), bigr)
        elif ti.static(mode == 3):
            u = xl * ex
            g = u - wr
            ok = (v2r <= R2 + tolR2) & (g <= L + tolL) & (u + wr >= -tolL)
            val = ti.select(ok, z0 + m * smin(smax(g, zero), L), bigr)
        else:
            u = xl * ex + yl * ey
            v = yl * ex - xl * ey
            X = R2 - v * v
            w = ti.sqrt(smax(X, zero))
            g = u - w
            ok = (X >= -tolR2) & (g <= L + tolL) & (u + w >= -tolL)
            val = ti.select(ok, z0 + m * smin(smax(g, zero), L), bigr)
        return val

    def sweep(z: ti.template(), mv: ti.template(),
              rowmax: ti.types.ndarray(dtype=real, ndim=2),
              segf: ti.types.ndarray(dtype=real, ndim=2),
              segi: ti.types.ndarray(dtype=ti.i32, ndim=2),
              bptr: ti.types.ndarray(dtype=ti.i32, ndim=1),
              bseg: ti.types.ndarray(dtype=ti.i32, ndim=1),
              evals: ti.types.ndarray(dtype=ti.i64, ndim=1),
              removed: ti.types.ndarray(dtype=real, ndim=1),
              nx: ti.i32, ny: ti.i32, ncb: ti.i32, cblock: ti.i32, band: ti.i32,
              dx: real, R: real, rc: real, ties: ti.template(), kind: ti.template(),
              chunked: ti.template()):
        R2 = R * R
        tolR2 = R2 * ti.cast(reach_rel, real)
        R2t = R2 + tolR2
        tolL = R * ti.cast(reach_rel, real)
        a = R - rc
        rc2 = rc * rc
        tolq = ti.cast(tolq_rel, real) * ti.max(rc, ti.cast(1e-3, real))
        zero = ti.cast(0.0, real)
        one = ti.cast(1.0, real)
        bigr = ti.cast(big, real)
        for task in range(ny * ncb):
            j = task // ncb
            cbeg = (task - j * ncb) * cblock
            cend = ti.min(nx, cbeg + cblock) - 1
            b = j // band
            e0 = bptr[b]
            e1 = bptr[b + 1]
            nev = ti.cast(0, ti.i64)
            if e1 > e0:
                # culling maxima of this row block, taken at launch start
                for c in range(cbeg // CHUNK, cend // CHUNK + 1):
                    km = okey(-bigr)
                    for i in range(ti.max(c * CHUNK, cbeg), ti.min(c * CHUNK + CHUNK, cend + 1)):
                        km = ti.max(km, okey(z[j, i]))
                    rowmax[j, c] = from_key(km)
                if ti.static(kind == 2 or not chunked):
                    # bull-nose (and any tool on a GPU): segment by segment, node by node
                    # (the bull-nose Newton warm starts run along the row)
                    for e in range(e0, e1):
                        s = bseg[e]
                        if j >= segi[s, 2] and j <= segi[s, 3]:
                            iv = row_interval(segf, segi, s, j, dx, R, R2t, cbeg, cend)
                            i0 = iv[0]
                            i1 = iv[1]
                            if i0 <= i1:
                                ic = segi[s, 0]
                                fx = segf[s, 0]
                                ex = segf[s, 2]
                                ey = segf[s, 3]
                                L = segf[s, 4]
                                z0 = segf[s, 5]
                                yl = ti.cast(j - segi[s, 1], real) * dx - segf[s, 1]
                                mid = segi[s, 4]
                                flags = segi[s, 5]
                                m = segf[s, 7]
                                M4 = segf[s, 10]
                                C3 = segf[s, 11]
                                C2 = segf[s, 12]
                                CQ1 = segf[s, 13]
                                CQ0 = segf[s, 14]
                                Q0 = segf[s, 15]
                                qw = ti.cast(-1.0, real)
                                qw2 = ti.cast(-1.0, real)
                                rem = ti.cast(0.0, real)
                                # rows along an x-aligned segment: v is constant, so the
                                # interior of the sweep is linear in x (one root per row)
                                xal = (flags & 4) != 0
                                vr = yl * ex
                                v2r = vr * vr
                                sr = ti.cast(0.0, real)
                                hr = ti.cast(0.0, real)
                                z1 = segf[s, 6]
                                c1b = segf[s, 8]
                                kb = segf[s, 9]
                                wr = ti.sqrt(ti.max(R2 - v2r, 0.0))
                                sbr = c1b * wr
                                Aint = z0 + R - kb * wr
                                if ti.static(kind == 2):
                                    if xal and v2r <= R2t:
                                        if flags & 2 == 0:
                                            qr = bull_root(v2r, ti.abs(vr), a, rc, M4, C3, C2,
                                                           CQ1, CQ0, Q0, qw, tolq)
                                            rho = a + qr
                                            sr = ti.sqrt(ti.max(rho * rho - v2r, 0.0))
                                        ee = ti.min(ti.max(ti.sqrt(v2r + sr * sr) - a, 0.0), rc)
                                        hr = rc - ti.sqrt(ti.max(rc2 - ee * ee, 0.0))
                                gyr = ti.max(0.0, ti.max(ti.min(0.0, L * ey) - yl,
                                                         yl - ti.max(0.0, L * ey)))
                                for c in range(i0 // CHUNK, i1 // CHUNK + 1):
                                    ca = ti.max(i0, c * CHUNK)
                                    cb = ti.min(i1, c * CHUNK + CHUNK - 1)
                                    lb = chunk_bound(kind, ca, cb, ic, fx, dx, L, ex, gyr, z0, R,
                                                     R2, a, rc, rc2)
                                    if lb < rowmax[j, c]:
                                        nev += cb - ca + 1
                                        cm = ti.cast(-big, real)
                                        if ti.static(kind != 2):
                                            sel = closed_form(kind, xal, ca, cb, ic, dx, fx, ex, L,
                                                              sbr, v2r, R2t)
                                            for mode in ti.static(range(3) if kind == 0 else range(3, 5)):
                                                if sel == mode:
                                                    for i in range(ca, cb + 1):
                                                        val = node_value(mode, ti.cast(i - ic, real), dx, fx, ex,
                                                                         ey, yl, L, z0, z1, m, c1b * c1b, kb,
                                                                         v2r, wr, sbr, Aint, R, R2, tolR2, tolL)
                                                        rem = put(z, mv, j, i, val, mid, rem)
                                                        cm = ti.max(cm, z[j, i])
                                            if sel < 0:
                                                for i in range(ca, cb + 1):
                                                    cm = ti.max(cm, z[j, i])
                                        elif not xal:
                                            # two interleaved warm-start chains (even/odd
                                            # nodes) so consecutive roots overlap in flight
                                            horiz = (flags & 2) != 0
                                            qa1 = ti.cast(-1.0, real)
                                            qa2 = ti.cast(-1.0, real)
                                            qb1 = ti.cast(-1.0, real)
                                            qb2 = ti.cast(-1.0, real)
                                            ii = ca
                                            while ii <= cb:
                                                pa = qa1
                                                if qa2 >= 0:
                                                    pa = 2.0 * qa1 - qa2
                                                xa_ = ti.cast(ii - ic, real) * dx - fx
                                                ra = bull_general(xa_, yl, ex, ey, L, z0, m, a, rc, rc2,
                                                                  R2t, M4, C3, C2, CQ1, CQ0, Q0, pa,
                                                                  tolq, horiz)
                                                qa2 = qa1
                                                qa1 = ra[1]
                                                rem = put(z, mv, j, ii, ra[0], mid, rem)
                                                cm = ti.max(cm, z[j, ii])
                                                if ii + 1 <= cb:
                                                    pb = qb1
                                                    if qb2 >= 0:
                                                        pb = 2.0 * qb1 - qb2
                                                    xb_ = xa_ + dx
                                                    rb = bull_general(xb_, yl, ex, ey, L, z0, m, a, rc,
                                                                      rc2, R2t, M4, C3, C2, CQ1, CQ0,
                                                                      Q0, pb, tolq, horiz)
                                                    qb2 = qb1
                                                    qb1 = rb[1]
                                                    rem = put(z, mv, j, ii + 1, rb[0], mid, rem)
                                                    cm = ti.max(cm, z[j, ii + 1])
                                                ii += 2
                                        else:
                                            for i in range(ca, cb + 1):
                                                u = (ti.cast(i - ic, real) * dx - fx) * ex
                                                val = ti.cast(big, real)
                                                if v2r <= R2t:
                                                    if u - L <= sr and sr <= u:
                                                        val = z0 + m * (u - sr) + hr
                                                    else:
                                                        val = bull_value(u, v2r, sr, L, z0, m, a, rc,
                                                                         rc2, R2t)
                                                rem = put(z, mv, j, i, val, mid, rem)
                                                cm = ti.max(cm, z[j, i])
                                        # a chunk swept whole has a new (lower) maximum
                                        if ca == ti.max(c * CHUNK, cbeg) and cb == ti.min(c * CHUNK + CHUNK - 1, cend):
                                            rowmax[j, c] = cm
                                if rem > 0:
                                    ti.atomic_max(removed[s], rem)
                else:
                    # ball and flat: the band's segments in groups of GROUP; per group, each
                    # segment's node interval and row constants first, then chunk by chunk (a
                    # bit mask per chunk lists the group's segments that reach it): the chunk is
                    # loaded once into local arrays, each of those segments that can lower it
                    # (culling) is applied in order with branch-free loops that LLVM vectorises
                    # (no global store inside them; strict <, so ties keep the earlier segment),
                    # and the chunk is written back once
                    zl = ti.Vector.zero(real, CHUNK)      # heights of the chunk
                    ml = ti.Vector.zero(ti.i32, CHUNK)    # provenance of the chunk
                    cmask = ti.Vector.zero(ti.i64, WINDOW)  # per chunk of a window: segments reaching it
                    gs = ti.Vector.zero(ti.i32, GROUP)    # per segment of the group: index,
                    gi0 = ti.Vector.zero(ti.i32, GROUP)   # node interval,
                    gi1 = ti.Vector.zero(ti.i32, GROUP)
                    gyl = ti.Vector.zero(real, GROUP)     # cross offset of the row (local y),
                    gv2 = ti.Vector.zero(real, GROUP)     # x-aligned rows: v^2, w = sqrt(R^2 - v^2),
                    gw = ti.Vector.zero(real, GROUP)
                    gsb = ti.Vector.zero(real, GROUP)     # ball: end of the front cap, interior line
                    gA = ti.Vector.zero(real, GROUP)
                    ggy = ti.Vector.zero(real, GROUP)     # y gap between the row and the segment's box
                    grem = ti.Vector.zero(real, GROUP)    # largest depth removed
                    for gg in range((e1 - e0 + GROUP - 1) // GROUP):
                        ng = 0
                        lo = cend + 1
                        hi = cbeg - 1
                        for e in range(e0 + gg * GROUP, ti.min(e1, e0 + gg * GROUP + GROUP)):
                            s = bseg[e]
                            if j >= segi[s, 2] and j <= segi[s, 3]:
                                iv = row_interval(segf, segi, s, j, dx, R, R2t, cbeg, cend)
                                if iv[0] <= iv[1]:
                                    ex = segf[s, 2]
                                    ey = segf[s, 3]
                                    L = segf[s, 4]
                                    yl = ti.cast(j - segi[s, 1], real) * dx - segf[s, 1]
                                    vr = yl * ex
                                    v2r = vr * vr
                                    wr = ti.sqrt(ti.max(R2 - v2r, 0.0))
                                    gs[ng] = s
                                    i0 = iv[0]
                                    i1 = iv[1]
                                    if ti.static(kind == 0):
                                        pf = segi[s, 6]
                                        if pf & 8 != 0:
                                            if pred_row_skip(pf, yl * ey, L, segf[s, 16], segf[s, 8],
                                                             segf[s - 1, 8], R):
                                                i1 = i0 - 1
                                        elif pf != 0:
                                            tr = pred_trim(pf, segf[s, 0], ex, L, segf[s, 16], segf[s, 8] * wr,
                                                           segf[s - 1, 8] * wr, segi[s, 0], dx, i0, i1)
                                            i0 = tr[0]
                                            i1 = tr[1]
                                        # successor skip: the same test with the roles of the
                                        # pair swapped (s trimmed, s + 1 applied after it)
                                        sf = segi[s, 7]
                                        if sf & 8 != 0:
                                            if pred_row_skip(sf, yl * ey, L, segf[s, 17], segf[s, 8],
                                                             segf[s + 1, 8], R):
                                                i1 = i0 - 1
                                        elif sf != 0:
                                            tr = pred_trim(sf, segf[s, 0], ex, L, segf[s, 17], segf[s, 8] * wr,
                                                           segf[s + 1, 8] * wr, segi[s, 0], dx, i0, i1)
                                            i0 = tr[0]
                                            i1 = tr[1]
                                    gi0[ng] = i0
                                    gi1[ng] = i1
                                    gyl[ng] = yl
                                    gv2[ng] = v2r
                                    gw[ng] = wr
                                    gsb[ng] = segf[s, 8] * wr
                                    gA[ng] = segf[s, 5] + R - segf[s, 9] * wr
                                    ggy[ng] = ti.max(0.0, ti.max(ti.min(0.0, L * ey) - yl, yl - ti.max(0.0, L * ey)))
                                    grem[ng] = zero
                                    if i0 <= i1:
                                        lo = ti.min(lo, i0)
                                        hi = ti.max(hi, i1)
                                        ng += 1
                        clo = lo // CHUNK
                        chi = hi // CHUNK
                        for wi in range((chi - clo + WINDOW) // WINDOW if ng > 0 else 0):
                            cw0 = clo + wi * WINDOW
                            cw1 = ti.min(cw0 + WINDOW - 1, chi)
                            for t in range(cw1 - cw0 + 1):
                                cmask[t] = ti.i64(0)
                            for q in range(ng):
                                for c in range(ti.max(gi0[q] // CHUNK, cw0), ti.min(gi1[q] // CHUNK, cw1) + 1):
                                    cmask[c - cw0] |= ti.i64(1) << q
                            for c in range(cw0, cw1 + 1):
                                msk = cmask[c - cw0]
                                c0i = ti.max(c * CHUNK, cbeg)
                                c1i = ti.min(c * CHUNK + CHUNK - 1, cend)
                                base = c * CHUNK
                                cmx = rowmax[j, c]
                                loaded = 0
                                dirty = 0
                                while msk != 0:
                                    bit = msk & (-msk)
                                    msk ^= bit
                                    q = ti.cast(63 - ti.math.clz(bit), ti.i32)
                                    ca = ti.max(gi0[q], c0i)
                                    cb = ti.min(gi1[q], c1i)
                                    s = gs[q]
                                    ic = segi[s, 0]
                                    fx = segf[s, 0]
                                    ex = segf[s, 2]
                                    L = segf[s, 4]
                                    z0 = segf[s, 5]
                                    lb = ti.cast(0.0, real)
                                    if ti.static(kind == 0):
                                        if (segi[s, 5] & 4) != 0:
                                            lb = chunk_lb_xal(ca, cb, ic, dx, fx, ex, L, z0, segf[s, 6], segf[s, 7],
                                                              segf[s, 9], gv2[q], gw[q], gsb[q], gA[q], R, R2)
                                        else:
                                            lb = chunk_bound(kind, ca, cb, ic, fx, dx, L, ex, ggy[q], z0, R, R2, a,
                                                             rc, rc2)
                                    else:
                                        lb = chunk_bound(kind, ca, cb, ic, fx, dx, L, ex, ggy[q], z0, R, R2, a, rc,
                                                         rc2)
                                    cut = lb < cmx
                                    if ti.static(ties):
                                        # out of order: a segment whose bound equals the
                                        # maximum may tie a node, so it is applied
                                        cut = lb <= cmx
                                    if cut:
                                        flags = segi[s, 5]
                                        xal = (flags & 4) != 0
                                        ey = segf[s, 3]
                                        z1 = segf[s, 6]
                                        m = segf[s, 7]
                                        kb = segf[s, 9]
                                        nev += cb - ca + 1
                                        if loaded == 0:
                                            for i in range(c0i, c1i + 1):
                                                zl[i - base] = z[j, i]
                                                ml[i - base] = mv[j, i]
                                            loaded = 1
                                        sel = closed_form(kind, xal, ca, cb, ic, dx, fx, ex, L, gsb[q],
                                                          gv2[q], R2t)
                                        mid = segi[s, 4]
                                        c1b = segf[s, 8]
                                        yl = gyl[q]
                                        v2r = gv2[q]
                                        wr = gw[q]
                                        sbr = gsb[q]
                                        Aint = gA[q]
                                        tca = ti.cast(ca - ic, real)      # lanes evaluated: t in [tca, tcb],
                                        tcb = ti.cast(cb - ic, real)      # lanes of the chunk: t in [tc0, tc1]
                                        tc0 = ti.cast(c0i - ic, real)
                                        tc1 = ti.cast(c1i - ic, real)
                                        kdep = ibits(0)
                                        taken = 0
                                        kmin = okey(-bigr)
                                        kmax = kmin
                                        # nodes outside [ca, cb] masked (float32 runs all lanes)
                                        for mode in ti.static(range(3) if kind == 0 else range(3, 5)):
                                            if sel == mode:
                                                for k in range(lane0(ca - base), lane1(cb - base + 1)):
                                                    t = ti.cast(base + k - ic, real)
                                                    val = node_value(mode, t, dx, fx, ex, ey, yl, L, z0, z1, m, c1b * c1b, kb, v2r,
                                                                     wr, sbr, Aint, R, R2, tolR2, tolL)
                                                    zo = zl[k]
                                                    low = val < zo
                                                    if ti.static(ties):
                                                        # out of order: a tie goes to the
                                                        # lower move
                                                        low = low | ((val == zo) & (mid < ml[k]))
                                                    if ti.static(full_lanes):
                                                        low = low & (t >= tca) & (t <= tcb)
                                                    zn = ti.select(low, val, zo)
                                                    zl[k] = zn
                                                    ml[k] = ti.select(low, mid, ml[k])
                                                    kdep = ti.max(kdep, ti.bit_cast(ti.select(low, zo - val, zero), ibits))
                                                    if ti.static(ties):
                                                        taken = ti.max(taken, ti.select(low, 1, 0))
                                                    if ti.static(full_lanes):
                                                        kmax = ti.max(kmax, ti.select((t >= tc0) & (t <= tc1), okey(zn), kmin))
                                                    else:
                                                        kmax = ti.max(kmax, okey(zn))
                                        if ti.static(ties):
                                            if taken > 0:        # (a tie lowers nothing)
                                                dirty = 1
                                        if kdep > 0:
                                            dirty = 1
                                            grem[q] = ti.max(grem[q], ti.bit_cast(kdep, real))
                                            if ti.static(not full_lanes):
                                                if ca > c0i or cb < c1i:
                                                    for k in range(c0i - base, c1i - base + 1):
                                                        kmax = ti.max(kmax, okey(zl[k]))
                                            cmx = from_key(kmax)
                                if dirty:
                                    for i in range(c0i, c1i + 1):
                                        z[j, i] = zl[i - base]
                                        mv[j, i] = ml[i - base]
                                    rowmax[j, c] = cmx
                        for q in range(ng):
                            if grem[q] > 0:
                                ti.atomic_max(removed[gs[q]], grem[q])
            evals[task] = nev

    @ti.kernel
    def load(zf: ti.template(), mf: ti.template(), z: ti.types.ndarray(dtype=real, ndim=2),
             m: ti.types.ndarray(dtype=ti.i32, ndim=2)):
        for j in range(z.shape[0]):
            for i in range(z.shape[1]):
                zf[j, i] = z[j, i]
                mf[j, i] = m[j, i]

    @ti.kernel
    def store(zf: ti.template(), mf: ti.template(), z: ti.types.ndarray(dtype=real, ndim=2),
              m: ti.types.ndarray(dtype=ti.i32, ndim=2)):
        for j in range(z.shape[0]):
            for i in range(z.shape[1]):
                z[j, i] = zf[j, i]
                m[j, i] = mf[j, i]

    # two kernels from one body: z and mv as fields (GPU: the map stays on the device
    # between launches) or as ndarrays (CPU: the caller's arrays, no copies)
    nd = {"z": ti.types.ndarray(dtype=real, ndim=2), "mv": ti.types.ndarray(dtype=ti.i32, ndim=2)}
    g = types.FunctionType(sweep.__code__, sweep.__globals__, sweep.__name__,
                           sweep.__defaults__, sweep.__closure__)
    g.__annotations__ = {**sweep.__annotations__, **nd}
    g.__qualname__, g.__module__, g.__doc__ = sweep.__qualname__, sweep.__module__, sweep.__doc__
    return ti.kernel(sweep), load, store, ti.kernel(g)


__all__ = ["build", "CHUNK"]
