"""The machined height kernel (kernels.machined, MachinedSurface.height) against a brute force.

Brute force, written here: at every point the lowest of ``kernels.reference.segment_envelope``
over ALL segments of the program (no bucket grid, no pruning) and the stock top; and, as a
check of those closed forms from first principles, the tool's own height at densely sampled
positions along each segment (every sampled tool position is above the envelope, so the
machined height can never be above their minimum).  The kernel's height agrees with the brute
force within 1e-12 mm (measured: <= 5e-14 mm on these programs; the same closed forms, with
Taichi's fast-math rounding).  Its move is one that attains the minimum, the brute force's own
where that is unique by more than 1e-12 mm, and the NumPy path's (``use_kernel = False``)
wherever the two are not tied to rounding; the second move within 1e-7 mm (arg2) is the brute
force's first such segment in program order.
"""
import numpy as np
import pytest

from cam.swept import MachinedSurface
from kernels import machined as KM
from kernels.reference import segment_envelope

TOP = 8.0
TOL = 1e-12


def _raster(z0=1.0, R=2.5):
    """Zigzag passes along x with a gentle slope, a plunge (vertical) at each pass's start."""
    segs, mv = [], []
    m = 0
    for k, y in enumerate(np.arange(0.0, 6.01, 1.5)):
        xs = np.linspace(0.0, 10.0, 8)
        zs = z0 + 0.15 * xs + 0.1 * np.sin(k + xs)
        if k % 2:
            xs, zs = xs[::-1], zs[::-1]
        segs.append([[xs[0], y, zs[0] + 3.0], [xs[0], y, zs[0]]])      # plunge
        mv.append(m)
        m += 1
        for i in range(len(xs) - 1):
            segs.append([[xs[i], y, zs[i]], [xs[i + 1], y, zs[i + 1]]])
            mv.append(m)
            m += 1
    return np.array(segs, float), np.array(mv)


def _program(kind):
    """(segments, seg_move, R (S,), r (S,)) of a test program."""
    seg, mv = _raster()
    S = len(seg)
    R = np.full(S, 2.5)
    if kind == "ball":
        r = R.copy()
    elif kind == "flat":
        R[:] = 2.0
        r = np.zeros(S)
    elif kind == "bull":
        R[:] = 3.0
        r = np.full(S, 1.0)
    else:                                 # mixed: ball, bull and flat segments in one program
        R = np.where(np.arange(S) % 3 == 0, 2.5, np.where(np.arange(S) % 3 == 1, 3.0, 2.0))
        r = np.where(np.arange(S) % 3 == 0, 2.5, np.where(np.arange(S) % 3 == 1, 0.8, 0.0))
    # steep sloped diagonal segments (bull-nose footprint tests) and horizontal passes that tie
    extra = np.array([[[1.0, 9.0, 2.0], [8.0, 12.0, 4.5]],
                      [[8.0, 12.0, 4.5], [3.0, 14.0, 0.5]],
                      [[0.0, 16.0, 0.7], [10.0, 16.0, 0.7]],     # y = 16 and y = 18: tie at 17
                      [[0.0, 18.0, 0.7], [10.0, 18.0, 0.7]],
                      [[4.0, 2.0, 1.2], [4.0, 2.0, 0.9]]])      # a short vertical plunge
    seg = np.concatenate([seg, extra])
    mv = np.concatenate([mv, mv[-1] + 1 + np.arange(len(extra))])
    R = np.concatenate([R, np.full(len(extra), R[1])])
    r = np.concatenate([r, np.full(len(extra), r[1])])
    # a later move repeating an earlier one exactly: exact ties (the earlier move wins)
    seg = np.concatenate([seg, seg[3:5]])
    mv = np.concatenate([mv, [mv[-1] + 1] * 2])
    R = np.concatenate([R, R[3:5]])
    r = np.concatenate([r, r[3:5]])
    return seg, mv, R, r


def _points(seg, R, rng, n=3000):
    """Random points over the program and beyond its reach, on the plunges, on the tie line,
    and near the footprint's edge of the sloped segments (R +- 1e-6 .. 0.1 mm)."""
    pts = [rng.uniform([-4, -4], [15, 22], (n, 2))]
    vert = np.flatnonzero(np.hypot(*(seg[:, 1, :2] - seg[:, 0, :2]).T) == 0)
    pts.append(seg[vert, 0, :2])
    pts.append(seg[vert, 0, :2] + rng.normal(0, 0.3, (len(vert), 2)))
    pts.append(np.column_stack([rng.uniform(-1, 11, 200), np.full(200, 17.0)]))
    for s in (len(seg) - 7, len(seg) - 6):
        a, b = seg[s, 0, :2], seg[s, 1, :2]
        e = (b - a) / np.linalg.norm(b - a)
        nrm = np.array([-e[1], e[0]])
        t = rng.uniform(-0.2, 1.2, 300)
        off = R[s] + rng.choice([-1, 1], 300) * 10.0 ** rng.uniform(-6, -1, 300)
        pts.append(a + t[:, None] * (b - a) + (rng.choice([-1, 1], 300) * off)[:, None] * nrm)
    return np.concatenate(pts)


def _brute(seg, R, r, x, y):
    """(S, N) envelope of every segment at every point (reference closed forms)."""
    return np.stack([segment_envelope(x, y, seg[s, 0], seg[s, 1], R[s], r[s])
                     for s in range(len(seg))])


@pytest.fixture(scope="module", params=["ball", "flat", "bull", "mixed"])
def case(request):
    rng = np.random.default_rng({"ball": 1, "flat": 2, "bull": 3, "mixed": 4}[request.param])
    seg, mv, R, r = _program(request.param)
    xy = _points(seg, R, rng)
    E = _brute(seg, R, r, xy[:, 0], xy[:, 1])
    return request.param, seg, mv, R, r, xy, E


def _surface(seg, mv, R, r, kernel):
    ms = MachinedSurface(seg, mv, R, r, TOP)
    ms.use_kernel = ms.use_kernel_thickness = kernel
    return ms


def test_kernel_serves_height():
    assert KM.available()
    seg, mv, R, r = _program("ball")
    ms = _surface(seg, mv, R, r, True)
    assert ms._kernel_ok(1000) and not _surface(seg, mv, R, r, False)._kernel_ok(1000)


def test_height_against_brute_force(case):
    name, seg, mv, R, r, xy, E = case
    x, y = xy[:, 0], xy[:, 1]
    z, move = _surface(seg, mv, R, r, True).height(x, y)
    best = np.minimum(E.min(axis=0), TOP)
    assert np.all(np.isfinite(z))
    err = np.abs(z - best)
    assert err.max() <= TOL, (name, err.max())
    # the cases the points were built for occur
    assert (best == TOP).sum() > 50 and (best < TOP).sum() > 1000
    # the move: one attaining the minimum (-1 the top), the brute force's where unique
    per_move = np.full((mv.max() + 1, len(x)), np.inf)
    for s in range(len(seg)):
        per_move[mv[s]] = np.minimum(per_move[mv[s]], E[s])
    at_top = move == -1
    assert np.all(np.abs(z[at_top] - TOP) <= TOL)
    got = per_move[np.maximum(move, 0), np.arange(len(x))]
    assert np.all(np.abs(got[~at_top] - best[~at_top]) <= TOL)
    order = np.sort(np.vstack([per_move, np.full(len(x), TOP)]), axis=0)
    unique = order[1] - order[0] > TOL
    bm = np.where(per_move.min(axis=0) < TOP, per_move.argmin(axis=0), -1)
    assert unique.sum() > 0.75 * len(x)
    assert np.array_equal(move[unique], bm[unique])


def test_height_against_sampled_tool_positions(case):
    """Every sampled position of the tool along a segment is above the envelope: the height
    is never above the sampled minimum, and close below it (sampling resolution)."""
    name, seg, mv, R, r, xy, E = case
    k = np.arange(0, len(xy), 20)
    x, y = xy[k, 0], xy[k, 1]
    z, _ = _surface(seg, mv, R, r, True).height(x, y)
    t = np.linspace(0.0, 1.0, 2001)
    samp = np.full(len(x), TOP)
    for s in range(len(seg)):
        tip = seg[s, 0][None, :] + t[:, None] * (seg[s, 1] - seg[s, 0])[None, :]
        rho = np.hypot(x[:, None] - tip[None, :, 0], y[:, None] - tip[None, :, 1])
        a = R[s] - r[s]
        q = np.clip(rho - a, 0.0, None)
        h = r[s] - np.sqrt(np.clip(r[s] ** 2 - q * q, 0.0, None)) if r[s] > 0 else 0 * rho
        zz = np.where(rho <= R[s], tip[None, :, 2] + h, np.inf)
        samp = np.minimum(samp, zz.min(axis=1))
    assert np.all(z <= samp + TOL), name
    gap = samp - z
    assert np.quantile(gap[z < TOP], 0.9) < 2e-3, (name, np.quantile(gap, 0.9))


def test_moves_agree_with_numpy_path(case):
    name, seg, mv, R, r, xy, E = case
    x, y = xy[:, 0], xy[:, 1]
    zk, mk = _surface(seg, mv, R, r, True).height(x, y)
    zn, mn = _surface(seg, mv, R, r, False).height(x, y)
    assert np.abs(zk - zn).max() <= TOL
    # differing moves only where the two are tied to rounding
    per_move = np.full((mv.max() + 2, len(x)), np.inf)
    for s in range(len(seg)):
        per_move[mv[s]] = np.minimum(per_move[mv[s]], E[s])
    per_move[-1] = TOP
    diff = mk != mn
    assert diff.mean() < 0.01
    gk = per_move[mk[diff], np.flatnonzero(diff)]
    gn = per_move[mn[diff], np.flatnonzero(diff)]
    assert np.all(np.abs(gk - gn) <= TOL)
    # the exact ties (a move repeated later, two passes 2 mm apart) go to the earlier move
    on_line = np.abs(y - 17.0) < 1e-12
    tied = on_line & (mn >= 0)
    assert tied.sum() > 50 and np.array_equal(mk[tied], mn[tied])


def test_second_move_against_brute_force(case):
    """arg2: the first segment in program order, other than arg, whose move differs from
    arg's and whose envelope is within 1e-7 mm of the lowest (kernel and NumPy path)."""
    name, seg, mv, R, r, xy, E = case
    x, y = xy[:, 0], xy[:, 1]
    ms = _surface(seg, mv, R, r, True)
    zt = np.full(len(x), TOP)
    zk, ak, a2k = ms._kernel_lowest(x, y, zt, want2=True)
    pi, si = ms._pairs(x, y, np.zeros(len(x)), zt)
    zp, ap, a2p = ms._lowest(x, y, pi, si, len(x))        # the kernel over pair lists
    zn, an, a2n = _surface(seg, mv, R, r, False)._lowest(x, y, pi, si, len(x))
    assert np.array_equal(ak, ap) and np.array_equal(a2k, a2p) and np.array_equal(zk, zp)
    best = E.min(axis=0)
    # the brute force's arg2, where no value lies within rounding of best + 1e-7
    # and best is below the top by more than the tie (so the top prunes none of them)
    arg = np.where(ak >= 0, ak, 0)
    cand = (E <= best + 1e-7) & (mv[:, None] != mv[arg][None, :])
    cand[arg, np.arange(len(x))] = False
    has = cand.any(axis=0)
    first = np.where(has, cand.argmax(axis=0), -1)
    clear = ((np.abs(E - (best + 1e-7)) > 1e-11).all(axis=0) & (best < TOP - 2e-7)
             & (ak >= 0))
    assert clear.sum() > 0.8 * (ak >= 0).sum()
    assert np.array_equal(a2k[clear], first[clear])
    assert (a2k[clear] >= 0).sum() > 50          # crests and exact ties occur
    same = (ak == an) & clear
    assert same.sum() > 0.95 * clear.sum()
    assert np.array_equal(a2k[same], a2n[same])
    assert np.abs(zk - zn).max() <= TOL


def test_small_queries_and_empty():
    seg, mv, R, r = _program("bull")
    ms = _surface(seg, mv, R, r, True)
    x = np.array([5.0, 100.0])
    z, m = ms.height(x, np.array([3.0, 100.0]))      # below KERNEL_MIN_POINTS: NumPy
    assert m[1] == -1 and z[1] == TOP and m[0] >= 0
    empty = MachinedSurface(np.zeros((0, 2, 3)), np.zeros(0), 2.0, 0.0, TOP)
    z, m = empty.height(np.zeros(500), np.zeros(500))
    assert np.all(z == TOP) and np.all(m == -1)


def test_thickness_kernel_against_numpy_and_brute_force(case):
    """The thickness root on the kernel's heights (``_f`` and the hit's move over the ray's
    pair lists) against the NumPy path: the same roots to the root's tolerance, the same
    moves but for ties; the hit lies on the brute-force surface."""
    name, seg, mv, R, r, xy, E = case
    rng = np.random.default_rng(7)
    k = rng.choice(len(xy), 1500, replace=False)
    x, y = xy[k, 0], xy[k, 1]
    zb = np.minimum(E[:, k].min(axis=0), TOP)
    n = rng.normal(0, 1, (len(k), 3))
    n[:, 2] = np.abs(n[:, 2]) + 0.2
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    sig = rng.choice([-1.0, 1.0], len(k))
    p = np.column_stack([x, y, zb - sig * rng.uniform(0.0, 0.2, len(k))])
    tk = _surface(seg, mv, R, r, True).thickness(p, n, sig, t_hint=np.full(len(k), 0.05))
    tn = _surface(seg, mv, R, r, False).thickness(p, n, sig, t_hint=np.full(len(k), 0.05))
    ok = np.isfinite(tn.t)
    assert np.array_equal(ok, np.isfinite(tk.t)) and ok.sum() > 0.5 * len(k)
    assert np.abs(tk.t[ok] - tn.t[ok]).max() <= 1e-9, name
    hit = tk.hit[ok]
    Eh = _brute(seg, R, r, hit[:, 0], hit[:, 1])
    zh = np.minimum(Eh.min(axis=0), TOP)
    assert np.median(np.abs(zh - hit[:, 2])) < 1e-9
    same = (tk.move == tn.move)[ok]
    assert same.mean() > 0.97
    # a differing move is the other's second move (a crest: within 1e-7 mm of the height),
    # or the hit lies on a footprint's edge (a wall of a flat or bull-nose tool, where the
    # surface jumps): 1e-8 mm along x or y, one of the two moves comes in or out of reach
    ia = np.flatnonzero(ok)[~same]
    for j in ia:
        a, b = tk.move[j], tn.move[j]
        if a == tn.moves2[j] and b == tk.moves2[j]:
            continue
        h = tk.hit[j]
        d = np.array([[0, 0], [1, 0], [-1, 0], [0, 1], [0, -1]]) * 1e-8
        Ed = _brute(seg, R, r, h[0] + d[:, 0], h[1] + d[:, 1])
        fin = [np.isfinite(Ed[mv == m].min(axis=0)) for m in (a, b) if m >= 0]
        assert any(f.any() and not f.all() for f in fin), (name, j, a, b)


def test_callable_top_with_gaps():
    """A callable top (an initial height map) that is NaN or +inf in places: the kernel path
    gives what the NumPy path gives (a NaN top: no candidates, +inf; a +inf top: no cap)."""
    seg, mv, R, r = _program("ball")

    def top(x, y):
        x = np.asarray(x, float)
        return np.where(x < 2.0, np.nan, np.where(x > 8.0, np.inf, TOP))
    rng = np.random.default_rng(5)
    x, y = rng.uniform(-3, 13, 2000), rng.uniform(-3, 9, 2000)
    out = []
    for kern in (True, False):
        ms = MachinedSurface(seg, mv, R, r, top)
        ms.use_kernel = kern
        out.append(ms.height(x, y))
    (zk, mk), (zn, mn) = out
    g = np.isfinite(zn)
    assert np.array_equal(g, np.isfinite(zk)) and (~g).sum() > 100 and (x > 8).sum() > 100
    assert np.abs(zk[g] - zn[g]).max() <= TOL and (mk[~g] == -1).all() and (mn[~g] == -1).all()
