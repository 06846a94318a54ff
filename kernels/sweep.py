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

Modules: this one (the entry point: batching, launches, GPU fields, statistics),
:mod:`kernels.sweep_prepare` (segment parameters and row bands, NumPy),
:mod:`kernels.sweep_kernel` (the Taichi kernels), :mod:`kernels.taichi_runtime` (Taichi's
start-up, shared with :mod:`kernels.analysis`).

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
on a GPU); a task takes the segments whose reach (xy distance <= R) crosses its band of rows
and computes analytically the node interval of the row inside each segment's reach (stadium
chord); only those nodes are evaluated.  Each node is written only by its own task, with a
strict ``<``: heights and provenance are bit-identical for any thread count, without atomics.
Order: in program order on a GPU and for the bull-nose; on the CPU's ball/flat path a band's
segments likeliest to end lowest come first (:func:`kernels.sweep_prepare.band_order`: lowest
tip z plus the tool's height at the band's y gap; the rest are then mostly culled: short-
segment raster 14.3 M -> 6.8 M evaluations, thesis raster 472 M -> 244 M), with ties to the
lower move (``ties``): heights and provenance are those of program order bit for bit, because
a node's height is the least value whatever the order and its provenance the earliest segment
attaining it -- given ascending moves and no later move on the map already (else program
order: :func:`_ordering`).  Culling, per chunk of 64 nodes of a row: a lower bound of the
segment's envelope over the chunk (its lowest tip z plus the tool's height at the least xy
distance between the segment's and the chunk's bounding boxes, less a few ulps) is compared
with the chunk's maximum height, and a chunk the segment cannot lower is skipped.  The maxima
are taken at the start of the launch and kept current by the task itself, so passes over
already-finished ground cost one comparison per chunk (thesis-scale raster: 3x fewer node
evaluations).  On rows along an x-aligned ball segment the bound is the envelope's least
value over the chunk itself (it falls to the segment's lowest point and rises after it).

Straight passes cut into pieces (ball; consecutive x-aligned or y-aligned segments sharing an
end point B and continuing the line): where a piece's value comes from the ball at B, the
piece before it -- applied to the row earlier -- reaches the node from a contact point at
least delta from B, so its envelope lies below the ball at B by delta^2 / (2 R) or more (a
row's section of the ball has curvature >= 1/R), more than twice both computed values' error
bounds; those nodes (x-aligned: an end of the piece's row interval; y-aligned: whole rows) are
skipped without changing a bit (short-segment raster: 35 % fewer node evaluations).  The
mirror image, the successor skip, drops a piece's nodes ahead of B where the next piece cuts
deeper by the same margin (short raster: 48.6 M -> 14.3 M evaluations); heights and
provenance stay bit for bit, but the two pieces' removed depths change, so it applies only to
pairs outside ``removed_exact`` (the simulation needs the removed depths of rapids only).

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
import time

import numpy as np

from kernels import taichi_runtime as _R
from kernels.sweep_kernel import CHUNK, build as _build
from kernels.sweep_prepare import BAND, prepare as _prepare
from kernels.taichi_runtime import _state, init, timings

BATCH = 16384         # segments per kernel launch

_stats: dict = {}
_acc: dict = {"prepare_s": 0.0, "kernel_s": 0.0, "kernel_cpu_s": 0.0, "orderings": set()}


def last_stats() -> dict:
    """Figures of the last ``sweep_segments`` call: node evaluations, segments, launches..."""
    return dict(_stats)





def _fields(shape, real_name):
    """Taichi fields holding the map during a GPU sweep, one set per precision, reused while
    the map fits (a field set stays on the device between launches).  Capacity: at least 1024 x 1024, rounded up to 64;
    a set more than 4x larger than needed is replaced."""
    ti = _R._ti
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


def _warm(real_name: str, kind: int, shape, ties: int = 1):
    """Compile (or load from the offline cache) the kernels for this precision, tool kind,
    order (``ties``: out of program order, the CPU's ball/flat path only) and (GPU) field set;
    timed as compile time."""
    cpu = _state["arch"] == "cpu"
    fz = fm = None
    if not cpu:
        fz, fm = _fields(shape, real_name)
    ties = int(ties and cpu and kind != 2)
    key = (real_name, kind, "nd" if cpu else id(fz), ties)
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
    acc = {k: _acc[k] for k in ("prepare_s", "kernel_s", "kernel_cpu_s")}  # (not the sweep's)
    _launch(z if cpu else fz, mv if cpu else fm, z.shape, dt, 0.0, 0.0, 1.0, segs,
            np.zeros(1, np.int32), 1.0, {0: 1.0, 1: 0.0, 2: 0.5}[kind], kind,
            ordering="lowest" if ties else "index", warm=False)
    if not cpu:
        store(fz, fm, z, mv)
    _acc.update(acc)
    done.add(key)
    _state["compile_s"] += time.perf_counter() - t0


#: "auto" orders a launch's band lists lowest first when its segments' row stretches (x extent
#: + 2 R) average this many nodes or more: the sort costs per (band, segment) pair, a culled
#: visit saves up to a stretch of evaluations (the realistic programs of
#: benchmarks/bench_sweep.py at several grids, alternated: stretches of 275-560 nodes gained
#: 1.2-1.5x, of 20-106 nodes lost up to 16 %)
ORDER_MIN_STRETCH = 150


def _ordering(mt, seg_move, kind, gpu, want, exact, segments, R, dx):
    """The band lists' order for a launch (:func:`kernels.sweep_prepare.band_order`):
    "lowest" first where the result cannot depend on it -- the CPU's chunked ball/flat path,
    ``seg_move`` ascending and no provenance on the map above the launch's first move (a tie
    then goes to the earlier segment as in index order: the lower move, or the same one) and
    not every segment in ``exact`` (each of those keeps its place) -- else "index".
    ``want``: "auto" (default: "lowest" where it pays, :data:`ORDER_MIN_STRETCH`), "lowest",
    "index" or "reverse" (tests)."""
    if (want == "index" or gpu or kind == 2 or not isinstance(mt, np.ndarray)
            or len(seg_move) == 0 or (exact is not None and np.all(exact))):
        return "index"
    if want == "auto":
        sx = np.abs(segments[:, 1, 0] - segments[:, 0, 0])
        if (np.mean(sx) + 2.0 * R) / dx < ORDER_MIN_STRETCH:
            return "index"
        want = "lowest"
    sm = np.asarray(seg_move)
    if np.any(sm[1:] < sm[:-1]) or (mt.size and int(mt.max()) > int(sm[0])):
        return "index"
    return want


def _launch(zt, mt, shape, dtype, x0, y0, dx, segments, seg_move, R, r, kind, origin=(0, 0),
            exact=None, ordering="auto", warm=True):
    """One kernel launch; ``zt``, ``mt``: the map as numpy arrays (CPU) or fields (GPU).
    ``warm``: first load the kernel variant it needs (:func:`_warm`, timed apart)."""
    ny, nx = shape
    real_name = "f32" if dtype == np.float32 else "f64"
    gpu = _state["arch"] != "cpu"
    ordering = _ordering(mt, seg_move, kind, gpu, ordering, exact, segments, R, dx)
    if warm:
        _warm(real_name, kind, shape, int(ordering != "index"))
    t0 = time.perf_counter()
    segf, segi, bptr, bseg, n_in = _prepare(segments, seg_move, x0, y0, dx, ny, nx, R, r, kind,
                                            dtype, origin, exact, ordering)
    _acc["prepare_s"] += time.perf_counter() - t0
    cblock = 256 if gpu else max(CHUNK, ((nx + CHUNK - 1) // CHUNK) * CHUNK)
    ncb = (nx + cblock - 1) // cblock
    rowmax = np.empty((ny, (nx + CHUNK - 1) // CHUNK), dtype)
    evals = np.zeros(ny * ncb, np.int64)
    rem = np.zeros(len(segf), dtype)
    t0, c0 = time.perf_counter(), time.process_time()
    nd = isinstance(zt, np.ndarray)
    # CPU: the chunked, vectorised ball/flat path; GPU: node by node (no large local arrays)
    with _R.LAUNCH:
        _kernel(real_name)[3 if nd else 0](zt, mt, rowmax, segf, segi, bptr, bseg, evals, rem, nx,
                                           ny, ncb, cblock, BAND, dx, R, r,
                                           int(ordering != "index"), kind, int(not gpu))
        if gpu:
            _R._ti.sync()
    _acc["kernel_s"] += time.perf_counter() - t0
    _acc["kernel_cpu_s"] += time.process_time() - c0
    _acc["orderings"].add(ordering)
    return int(evals.sum()), n_in, rem


def sweep_segments(z, move, x0, y0, dx, segments, seg_move, radius, corner, arch="cpu",
                   progress=None, removed=None, origin=(0, 0), removed_exact=None,
                   ordering="auto") -> None:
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
    ``removed_exact``: optional bool (N,), the segments whose ``removed`` entry is needed
    (e.g. the rapids); default: all of them when ``removed`` is given, none otherwise.  A
    ball piece outside it whose successor (the next segment, continuing the same x- or
    y-aligned line) is outside it too skips the nodes the successor provably lowers further
    (the successor skip): heights and provenance are bit for bit the same, ``removed`` of
    such a pair is not the in-order value (the successor's grows by what the piece left).
    ``ordering``: the order in which a row band's segments are applied: "lowest" (those
    likely to end lowest first, so that more of the rest are culled; used where it cannot
    change the result, see :func:`_ordering`), "auto" (default: "lowest" where the segments'
    row stretches are long enough for it to pay), "index" (program order) or "reverse"
    (tests).  Heights and provenance are bit for bit the same in every order (a tie goes to
    the earlier segment); ``removed`` entries outside ``removed_exact`` are the depths
    removed in the order applied.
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
    segments = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 3)
    seg_move = np.asarray(seg_move).reshape(-1)
    if len(seg_move) != len(segments):
        raise ValueError("seg_move must have one entry per segment")
    cpu = _state["arch"] == "cpu"
    if not cpu:   # (before the map goes into the field set: the warm-up uses its corner)
        _warm(real_name, kind, z.shape, 0)
    t0 = time.perf_counter()
    c0 = _state["compile_s"]      # (the CPU loads a kernel variant at its first launch)
    _acc.update(prepare_s=0.0, kernel_s=0.0, kernel_cpu_s=0.0, orderings=set())
    copy_s = 0.0
    if cpu:                       # the kernel works on the caller's arrays
        zt, mt = z, move
    else:                         # the map stays in device fields between launches
        zt, mt = _fields(z.shape, real_name)
        _sweep, load, store, _sweep_nd = _kernel(real_name)
        tc = time.perf_counter()
        load(zt, mt, z, move)
        copy_s = time.perf_counter() - tc
    if removed_exact is None:
        exact = None if removed is None else np.ones(len(segments), bool)
    else:
        exact = np.asarray(removed_exact, bool).reshape(-1)
        if len(exact) != len(segments):
            raise ValueError("removed_exact must have one entry per segment")
    total_evals = 0
    n_in = 0
    launches = 0
    for b in range(0, len(segments), BATCH):
        ev, ni, rem = _launch(zt, mt, z.shape, z.dtype, x0, y0, dx, segments[b:b + BATCH],
                              seg_move[b:b + BATCH], R, r, kind, origin,
                              None if exact is None else exact[b:b + BATCH], ordering)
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
                  launches=launches,
                  sweep_s=time.perf_counter() - t0 - (_state["compile_s"] - c0), copy_s=copy_s,
                  prepare_s=_acc["prepare_s"], kernel_s=_acc["kernel_s"],
                  kernel_cpu_s=_acc["kernel_cpu_s"], arch=_state["arch"],
                  precision=real_name, kind=("ball", "flat", "bull")[kind],
                  ordering=",".join(sorted(_acc["orderings"])))


__all__ = ["sweep_segments", "init", "timings", "last_stats"]