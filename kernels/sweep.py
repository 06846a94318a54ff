"""Exact swept-tool lower envelopes into a height map, in parallel with Taichi.

Public API (the only Taichi-facing entry point of dexelmill):

``sweep_segments(z, move, x0, y0, dx, segments, seg_move, radius, corner, arch="cpu")``
    lowers ``z`` (ny, nx; float32 or float64, modified in place) to the lower envelope of the
    tool (radius R, corner radius r: r = R ball, r = 0 flat, else bull-nose) whose tip moves
    along each straight segment of ``segments`` (N, 2, 3), and sets ``move`` (ny, nx, int32)
    to ``seg_move`` of the segment that produced the final height (ties -> the earlier
    segment, i.e. the lowest move index when segments come in program order).  Optional
    ``progress`` (callable, segments done per launch) and ``removed`` (float array (N,) that
    receives each segment's largest removed depth: rapids that cut).

``init(arch="cpu", threads=None)`` starts Taichi once per process (called implicitly);
``timings()`` returns {"init_s", "compile_s", "arch", "threads"}; ``last_stats()`` the node
evaluations and culling figures of the last sweep.

Method (see kernels/reference.py for the maths, which is the same): every segment is oriented
so that z rises along it; per node the envelope is a closed form (ball: capsule lower surface,
one square root; flat: end of the feasible interval, one square root) or, for the bull-nose, a
Newton solve of a quartic for the torus contact (warm-started from the previous nodes of the
row, two interleaved chains, safeguarded by bisection) and two or three square roots.  No time
stepping.  Rows along x-aligned segments (the usual zig-zag raster) use per-row closed forms:
the cross-track distance is constant there, so the interior of the sweep is linear in x and the
bull-nose root is solved once per row.

Parallel layout: one Taichi task per (row, column block) (the whole row on the CPU, 256 nodes
on a GPU); a task takes, in segment order, the segments whose reach (xy distance <= R) crosses
its band of rows and computes analytically the node interval of the row inside each segment's
reach (stadium chord); only those nodes are evaluated.  Each node is written only by its own
task, in segment order, with a strict ``<``: heights and provenance are bit-identical for any
thread count, without atomics.  Culling, per chunk of 64 nodes of a row: a lower bound of the
segment's envelope over the chunk (its lowest tip z plus the tool's height at the least xy
distance between the segment's and the chunk's bounding boxes, less a few ulps) is compared
with the chunk's maximum height, and a chunk the segment cannot lower is skipped.  The maxima
are taken at the start of the launch and kept current by the task itself, so passes over
already-finished ground cost one comparison per chunk (thesis-scale raster: 3x fewer node
evaluations).

Ball and flat (the hot path): the row's segments are taken in groups of 64; for each group the
node intervals and per-row constants come first, then the row is walked chunk by chunk (a bit
mask per chunk lists the group's segments that reach it, in order).  A chunk is loaded once into
local arrays, every segment of the mask that passes the culling test is applied to it by a
branch-free loop (closed forms chosen per chunk: the x-aligned interior line with no square
root, the x-aligned caps, any direction; z = min(z, value) and provenance by selects, removed
depth and chunk maximum as integer-key reductions), and the chunk is written back once if it
changed.  No global store sits inside those loops, so LLVM vectorises them (AVX2: 4 float64 or
8 float32 lanes; float32 runs all 64 lanes with the nodes out of reach masked).  The chunk
maximum is then exact after every segment.  The bull-nose keeps the node-by-node order (its
Newton warm starts run along the row).  On the CPU the kernel works on the caller's arrays
(Taichi ndarrays: no copies); on a GPU the map lives in Taichi fields during a call (copied in
and out once; cached per precision).  Segments go in launches of 16384.

Precision: computations happen in z's dtype, with coordinates local to each segment (node
offsets are exact small integers times dx).  float64: within 1e-13 mm of the NumPy reference
(measured 4e-14), bull-nose roots to ~1e-9 mm (value error far below that).  float32: within
2e-6 mm + 8 ulp(|z|) + 8 * 2^-24 * (R + L) * slope of the NumPy float64 result for nodes off the
last 0.1 % of the radius; on that rim (the tool's vertical wall) the wall itself moves by
~1e-6 R.  A point is in reach when d_xy^2 <= R^2 (1 + 1e-12) (float32: 1 + 1e-6).
Memory on the CPU: the caller's map and provenance only (12 bytes/node in float64, 8 in
float32) and the chunk maxima (1/64 of the map); on a GPU the field copies double that.
"""
import contextlib
import ctypes.util
import io
import math
import os
import sys
import time
import types

import numpy as np

VERTICAL_EPS = 1e-9   # mm: shorter xy extent -> vertical segment (tool axis fixed)
CHUNK = 64            # nodes per row chunk of the culling maxima
GROUP = 64            # segments per group of the ball/flat chunk loop (bits of a mask)
WINDOW = 64           # chunks per window of those masks
BAND = 4              # rows per band of the segment lists
BATCH = 16384         # segments per kernel launch

_ti = None
_state: dict = {"arch": None, "threads": None, "init_s": 0.0, "compile_s": 0.0,
                "kernels": {}, "requested": None}
_stats: dict = {}
_acc: dict = {"prepare_s": 0.0, "kernel_s": 0.0}

# segment parameter columns
_F_FX, _F_FY, _F_EX, _F_EY, _F_L, _F_Z0, _F_Z1, _F_M, _F_C1, _F_K, _F_M4, _F_C3, _F_C2, \
    _F_CQ1, _F_CQ0, _F_Q0 = range(16)
_NF = 16
_I_IC, _I_JC, _I_JLO, _I_JHI, _I_MOVE, _I_FLAGS = range(6)
_NI = 6


def _gpu_present(arch: str) -> bool:
    if arch == "cuda":
        return ctypes.util.find_library("cuda") is not None or os.path.exists("/dev/nvidia0")
    if arch == "vulkan":
        return ctypes.util.find_library("vulkan") is not None
    return True


def init(arch: str = "cpu", threads=None) -> str:
    """Start Taichi once for this process on ``arch`` (cpu | cuda | vulkan | auto).

    A GPU arch that is not present falls back to the CPU with a one-line message on stderr.
    Later calls with another arch keep the first one (Taichi starts once per process).
    Returns the arch actually used ("cpu", "cuda" or "vulkan").
    """
    global _ti
    arch = (arch or "cpu").lower()
    if arch in ("x64", "cpu"):
        arch = "cpu"
    if arch in ("auto", "gpu"):
        arch = "cuda" if _gpu_present("cuda") else "cpu"
    if arch not in ("cpu", "cuda", "vulkan"):
        raise ValueError(f"unknown arch {arch!r} (cpu, cuda, vulkan, auto)")
    if _ti is not None:
        return _state["arch"]
    os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")
    if threads is None and os.environ.get("DEXELMILL_THREADS"):
        threads = int(os.environ["DEXELMILL_THREADS"])
    t0 = time.perf_counter()
    import taichi as ti
    want = arch
    if arch != "cpu" and not _gpu_present(arch):
        print(f"dexelmill: no {arch} device found; running the sweep on the CPU", file=sys.stderr)
        arch = "cpu"
    kw = dict(log_level="error", offline_cache=True)
    if threads:
        kw["cpu_max_num_threads"] = int(threads)
    with contextlib.redirect_stdout(io.StringIO()):
        ti.init(arch={"cpu": ti.cpu, "cuda": ti.cuda, "vulkan": ti.vulkan}[arch], **kw)
    got = ti.lang.impl.current_cfg().arch
    actual = {ti.x64: "cpu", ti.cuda: "cuda", ti.vulkan: "vulkan"}.get(got, str(got))
    if actual != arch:
        print(f"dexelmill: {arch} unavailable; running the sweep on the CPU", file=sys.stderr)
    _ti = ti
    _state.update(arch=actual, requested=want, threads=threads or os.cpu_count(),
                  init_s=time.perf_counter() - t0)
    return actual


def timings() -> dict:
    """Taichi start-up and compilation times of this process (seconds) and the arch."""
    return {"init_s": _state["init_s"], "compile_s": _state["compile_s"],
            "arch": _state["arch"], "threads": _state["threads"]}


def last_stats() -> dict:
    """Figures of the last ``sweep_segments`` call: node evaluations, segments, launches..."""
    return dict(_stats)


# ----------------------------------------------------------------------------------------
# kernel
# ----------------------------------------------------------------------------------------
def _build(real_name: str):
    ti = _ti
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
              dx: real, R: real, rc: real, kind: ti.template(), chunked: ti.template()):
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
                                    gi0[ng] = iv[0]
                                    gi1[ng] = iv[1]
                                    gyl[ng] = yl
                                    gv2[ng] = v2r
                                    gw[ng] = wr
                                    gsb[ng] = segf[s, 8] * wr
                                    gA[ng] = segf[s, 5] + R - segf[s, 9] * wr
                                    ggy[ng] = ti.max(0.0, ti.max(ti.min(0.0, L * ey) - yl, yl - ti.max(0.0, L * ey)))
                                    grem[ng] = zero
                                    lo = ti.min(lo, iv[0])
                                    hi = ti.max(hi, iv[1])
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
                                    lb = chunk_bound(kind, ca, cb, ic, fx, dx, L, ex, ggy[q], z0, R, R2, a, rc, rc2)
                                    if lb < cmx:
                                        nev += cb - ca + 1
                                        if loaded == 0:
                                            for i in range(c0i, c1i + 1):
                                                zl[i - base] = z[j, i]
                                                ml[i - base] = mv[j, i]
                                            loaded = 1
                                        flags = segi[s, 5]
                                        xal = (flags & 4) != 0
                                        sel = closed_form(kind, xal, ca, cb, ic, dx, fx, ex, L, gsb[q],
                                                          gv2[q], R2t)
                                        mid = segi[s, 4]
                                        ey = segf[s, 3]
                                        z1 = segf[s, 6]
                                        m = segf[s, 7]
                                        c1b = segf[s, 8]
                                        kb = segf[s, 9]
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
                                                    if ti.static(full_lanes):
                                                        low = low & (t >= tca) & (t <= tcb)
                                                    zn = ti.select(low, val, zo)
                                                    zl[k] = zn
                                                    ml[k] = ti.select(low, mid, ml[k])
                                                    kdep = ti.max(kdep, ti.bit_cast(ti.select(low, zo - val, zero), ibits))
                                                    if ti.static(full_lanes):
                                                        kmax = ti.max(kmax, ti.select((t >= tc0) & (t <= tc1), okey(zn), kmin))
                                                    else:
                                                        kmax = ti.max(kmax, okey(zn))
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


def _fields(shape, real_name):
    """Taichi fields holding the map during a GPU sweep, one set per precision, reused while
    the map fits (a field set stays on the device between launches).  Capacity: at least 1024 x 1024, rounded up to 64;
    a set more than 4x larger than needed is replaced."""
    ti = _ti
    ny, nx = int(shape[0]), int(shape[1])
    cache = _state.setdefault("fields", {})
    have = cache.get(real_name)
    if have is not None:
        fz, fm, (cy, cx), tree = have
        if ny <= cy and nx <= cx and cy * cx <= max(4 * ny * nx, 1 << 20):
            return fz, fm
        tree.destroy()
        del cache[real_name]
    cy = -(-max(ny, 1024 if ny * nx <= 1 << 20 else ny) // 64) * 64
    cx = -(-max(nx, 1024 if ny * nx <= 1 << 20 else nx) // 64) * 64
    fb = ti.FieldsBuilder()
    fz = ti.field(ti.f32 if real_name == "f32" else ti.f64)
    fm = ti.field(ti.i32)
    fb.dense(ti.ij, (cy, cx)).place(fz)
    fb.dense(ti.ij, (cy, cx)).place(fm)
    tree = fb.finalize()
    cache[real_name] = (fz, fm, (cy, cx), tree)
    return fz, fm


def _kernel(real_name: str):
    k = _state["kernels"].get(real_name)
    if k is None:
        k = _build(real_name)
        _state["kernels"][real_name] = k
    return k


def _warm(real_name: str, kind: int, shape):
    """Compile (or load from the offline cache) the kernels for this precision, tool kind and
    (GPU) field set; timed as compile time."""
    cpu = _state["arch"] == "cpu"
    fz = fm = None
    if not cpu:
        fz, fm = _fields(shape, real_name)
    key = (real_name, kind, "nd" if cpu else id(fz))
    done = _state.setdefault("compiled", set())
    if key in done:
        return
    t0 = time.perf_counter()
    dt = np.float32 if real_name == "f32" else np.float64
    z = np.zeros((2, 2), dt)              # a corner of the field set is enough
    mv = np.full((2, 2), -1, np.int32)
    segs = np.array([[[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]])
    sweep, load, store, sweep_nd = _kernel(real_name)
    if not cpu:
        load(fz, fm, z, mv)
    _launch(z if cpu else fz, mv if cpu else fm, z.shape, dt, 0.0, 0.0, 1.0, segs,
            np.zeros(1, np.int32), 1.0, {0: 1.0, 1: 0.0, 2: 0.5}[kind], kind)
    if not cpu:
        store(fz, fm, z, mv)
    done.add(key)
    _state["compile_s"] += time.perf_counter() - t0


def _prepare(segments, seg_move, x0, y0, dx, ny, nx, R, r, kind, real_np, origin=(0, 0)):
    """Segment parameters (float64 maths, stored in the kernel's precision) and row bands.
    ``origin`` (j0, i0): global node index of the window's first node; (x0, y0) is the global
    grid's origin, so a window computes exactly what the whole grid computes there."""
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
    # row bands: CSR lists of segment indices (ascending) per band of BAND rows
    idx = np.nonzero(inside)[0]
    b0 = (jlo[idx] // BAND).astype(np.int64)
    b1 = (jhi[idx] // BAND).astype(np.int64)
    cnt = b1 - b0 + 1
    nb = (ny + BAND - 1) // BAND
    rep_seg = np.repeat(idx, cnt)
    offs = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    rep_band = np.repeat(b0, cnt) + offs
    order = np.argsort(rep_band, kind="stable")
    bseg = rep_seg[order].astype(np.int32)
    bptr = np.zeros(nb + 1, np.int64)
    np.add.at(bptr, rep_band + 1, 1)
    bptr = np.cumsum(bptr).astype(np.int32)
    if len(bseg) == 0:
        bseg = np.zeros(1, np.int32)
    return (np.ascontiguousarray(segf.astype(real_np)), np.ascontiguousarray(segi.astype(np.int32)),
            bptr, bseg, int(inside.sum()))


def _launch(zt, mt, shape, dtype, x0, y0, dx, segments, seg_move, R, r, kind, origin=(0, 0)):
    """One kernel launch; ``zt``, ``mt``: the map as numpy arrays (CPU) or fields (GPU)."""
    ny, nx = shape
    real_name = "f32" if dtype == np.float32 else "f64"
    t0 = time.perf_counter()
    segf, segi, bptr, bseg, n_in = _prepare(segments, seg_move, x0, y0, dx, ny, nx, R, r, kind,
                                            dtype, origin)
    _acc["prepare_s"] += time.perf_counter() - t0
    gpu = _state["arch"] != "cpu"
    cblock = 256 if gpu else max(CHUNK, ((nx + CHUNK - 1) // CHUNK) * CHUNK)
    ncb = (nx + cblock - 1) // cblock
    rowmax = np.empty((ny, (nx + CHUNK - 1) // CHUNK), dtype)
    evals = np.zeros(ny * ncb, np.int64)
    rem = np.zeros(len(segf), dtype)
    t0 = time.perf_counter()
    nd = isinstance(zt, np.ndarray)
    # CPU: the chunked, vectorised ball/flat path; GPU: node by node (no large local arrays)
    _kernel(real_name)[3 if nd else 0](zt, mt, rowmax, segf, segi, bptr, bseg, evals, rem, nx, ny,
                                       ncb, cblock, BAND, dx, R, r, kind, int(not gpu))
    if gpu:
        _ti.sync()
    _acc["kernel_s"] += time.perf_counter() - t0
    return int(evals.sum()), n_in, rem


def sweep_segments(z, move, x0, y0, dx, segments, seg_move, radius, corner, arch="cpu",
                   progress=None, removed=None, origin=(0, 0)) -> None:
    """Lower ``z`` in place to the envelope of the tool swept along ``segments``; set ``move``.

    ``z``: (ny, nx) float32/float64 C-contiguous (computations in that precision);
    ``move``: (ny, nx) int32; nodes at (x0 + i dx, y0 + j dx); ``segments`` (N, 2, 3) tool-tip
    positions in mm; ``seg_move`` (N,) int (the move index written into ``move``);
    ``radius`` R, ``corner`` r (r >= R ball, r <= 0 flat).  ``progress``: optional callable
    receiving the number of segments done after each launch.  ``removed``: optional float
    array (N,) that receives, per segment, the largest depth of material it removed when it
    was applied (0 where it removed nothing) -- used to flag rapids that cut.
    ``origin`` (j0, i0): ``z`` is the window of a larger grid (origin x0, y0) whose first node
    is that grid's node (j0, i0); the window gets bit for bit what the whole grid gets there
    (segment coordinates stay relative to the whole grid's nodes).
    """
    if z.dtype not in (np.float32, np.float64) or z.ndim != 2 or not z.flags.c_contiguous:
        raise ValueError("z must be a C-contiguous 2-D float32 or float64 array")
    if move.shape != z.shape or move.dtype != np.int32 or not move.flags.c_contiguous:
        raise ValueError("move must be a C-contiguous int32 array shaped like z")
    R = float(radius)
    r = min(max(float(corner), 0.0), R)
    if not R > 0:
        raise ValueError("tool radius must be positive")
    kind = 0 if r >= R else (1 if r <= 0 else 2)
    init(arch)
    real_name = "f32" if z.dtype == np.float32 else "f64"
    _warm(real_name, kind, z.shape)
    segments = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 3)
    seg_move = np.asarray(seg_move).reshape(-1)
    if len(seg_move) != len(segments):
        raise ValueError("seg_move must have one entry per segment")
    t0 = time.perf_counter()
    _acc.update(prepare_s=0.0, kernel_s=0.0)
    copy_s = 0.0
    cpu = _state["arch"] == "cpu"
    if cpu:                       # the kernel works on the caller's arrays
        zt, mt = z, move
    else:                         # the map stays in device fields between launches
        zt, mt = _fields(z.shape, real_name)
        _sweep, load, store, _sweep_nd = _kernel(real_name)
        tc = time.perf_counter()
        load(zt, mt, z, move)
        copy_s = time.perf_counter() - tc
    total_evals = 0
    n_in = 0
    launches = 0
    for b in range(0, len(segments), BATCH):
        ev, ni, rem = _launch(zt, mt, z.shape, z.dtype, x0, y0, dx, segments[b:b + BATCH],
                              seg_move[b:b + BATCH], R, r, kind, origin)
        if removed is not None:
            removed[b:b + len(rem)] = rem
        total_evals += ev
        n_in += ni
        launches += 1
        if progress is not None:
            progress(min(BATCH, len(segments) - b))
    if not cpu:
        tc = time.perf_counter()
        store(zt, mt, z, move)
        copy_s += time.perf_counter() - tc
    _stats.clear()
    _stats.update(evals=total_evals, segments=len(segments), segments_in_grid=n_in,
                  launches=launches, sweep_s=time.perf_counter() - t0, copy_s=copy_s,
                  prepare_s=_acc["prepare_s"], kernel_s=_acc["kernel_s"], arch=_state["arch"],
                  precision=real_name, kind=("ball", "flat", "bull")[kind])


__all__ = ["sweep_segments", "init", "timings", "last_stats"]
