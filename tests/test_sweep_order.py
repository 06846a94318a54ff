"""The order in which the sweep kernel applies a row band's segments: heights and provenance
must be bit for bit those of program order in every order (kernels.sweep ``ordering``: a tie
goes to the earlier segment), the removed depths of the segments in ``removed_exact`` too, and
the default order ("lowest": the segments likely to end lowest first) must cull more.  The
order may only change where it cannot change the result (kernels.sweep._ordering)."""
import numpy as np
import pytest

from kernels.sweep import last_stats, sweep_segments

NX, NY, DX = 150, 130, 0.05


def _program(rng, n):
    """n straight segments: x- and y-aligned pieces, any direction, plunges and ramps."""
    W, H = (NX - 1) * DX, (NY - 1) * DX
    p0 = np.stack([rng.uniform(-0.5, W + 0.5, n), rng.uniform(-0.5, H + 0.5, n),
                   rng.uniform(-1.0, 0.5, n)], 1)
    d = rng.normal(size=(n, 3)) * np.array([1.5, 1.5, 0.4])
    kind = rng.integers(5, size=n)
    d[kind == 0, 1] = 0.0                 # x-aligned
    d[kind == 1, 0] = 0.0                 # y-aligned
    d[kind == 2, :2] = 0.0                # plunge
    d[kind == 3, 2] = 0.0                 # level
    return np.stack([p0, p0 + d], 1)


def _run(segs, ids, R, r, dtype, ordering, exact=None, z0=0.8, mv0=-1):
    z = np.full((NY, NX), z0, dtype)
    mv = np.full(z.shape, mv0, np.int32)
    rem = None if exact is None else np.zeros(len(segs), dtype)
    sweep_segments(z, mv, 0.0, 0.0, DX, segs, ids, R, r, removed=rem, removed_exact=exact,
                   ordering=ordering)
    return z, mv, rem, last_stats()


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("tool", ["ball", "flat"])
def test_every_order_gives_program_orders_result_ties_included(dtype, tool):
    """A program followed by a shuffled copy of itself (later moves): every node the copy
    reaches is an exact tie with the original, which is earlier, so the copy never holds a
    node -- in any order of application."""
    rng = np.random.default_rng(5 if tool == "ball" else 6)
    R, r = (0.6, 0.6) if tool == "ball" else (0.5, 0.0)
    base = _program(rng, 120)
    n = len(base)
    segs = np.concatenate([base, base[rng.permutation(n)]])
    ids = np.arange(2 * n, dtype=np.int32)
    z, mv, _, st = _run(segs, ids, R, r, dtype, "index")
    assert st["ordering"] == "index"
    assert (mv >= 0).mean() > 0.5 and mv.max() < n          # the copy holds no node
    for ordering in ("lowest", "reverse"):
        z2, mv2, _, st2 = _run(segs, ids, R, r, dtype, ordering)
        assert st2["ordering"] == ordering
        assert np.array_equal(z2, z) and np.array_equal(mv2, mv), ordering
    # several segments per move (a move cut into pieces): the same
    ids3 = (np.arange(2 * n) // 3).astype(np.int32)
    z3, mv3, _, _ = _run(segs, ids3, R, r, dtype, "index")
    for ordering in ("lowest", "reverse"):
        z4, mv4, _, _ = _run(segs, ids3, R, r, dtype, ordering)
        assert np.array_equal(z4, z3) and np.array_equal(mv4, mv3), ordering


@pytest.mark.parametrize("tool", ["ball", "flat"])
def test_removed_depths_of_exact_segments_are_program_orders(tool):
    """With removed depths needed for some segments (the rapids): those segments keep their
    place in every order, so their depths are those of applying the program one segment at a
    time, in program order."""
    rng = np.random.default_rng(7)
    R, r = (0.6, 0.6) if tool == "ball" else (0.5, 0.0)
    segs = _program(rng, 150)
    ids = np.arange(len(segs), dtype=np.int32)
    exact = rng.random(len(segs)) < 0.15
    z1 = np.full((NY, NX), 0.8)
    mv1 = np.full(z1.shape, -1, np.int32)
    rem1 = np.zeros(len(segs))
    for k in range(len(segs)):            # one call per segment: program order, nothing else
        rk = np.zeros(1)
        sweep_segments(z1, mv1, 0.0, 0.0, DX, segs[k:k + 1], ids[k:k + 1], R, r, removed=rk)
        rem1[k] = rk[0]
    for ordering in ("index", "lowest", "reverse"):
        z, mv, rem, st = _run(segs, ids, R, r, np.float64, ordering, exact=exact)
        assert st["ordering"] == ordering
        assert np.array_equal(z, z1) and np.array_equal(mv, mv1), ordering
        assert np.array_equal(rem[exact], rem1[exact]), ordering
    assert (rem1[exact] > 0).sum() >= 5                       # depths that matter


def test_order_kept_where_it_could_change_the_result():
    """Program order where a tie could go another way: moves not ascending, a map already
    holding a later move, every removed depth needed, the bull-nose (warm starts)."""
    rng = np.random.default_rng(8)
    segs = _program(rng, 60)
    n = len(segs)
    up = np.arange(n, dtype=np.int32)
    assert _run(segs, up, 0.6, 0.6, np.float64, "lowest")[3]["ordering"] == "lowest"
    assert _run(segs, up[::-1].copy(), 0.6, 0.6, np.float64, "lowest")[3]["ordering"] == "index"
    assert _run(segs, up, 0.6, 0.6, np.float64, "lowest", mv0=n + 5)[3]["ordering"] == "index"
    assert _run(segs, up, 0.6, 0.6, np.float64, "lowest", mv0=0)[3]["ordering"] == "lowest"
    assert _run(segs, up, 0.6, 0.6, np.float64, "lowest",
                exact=np.ones(n, bool))[3]["ordering"] == "index"
    assert _run(segs, up, 0.6, 0.2, np.float64, "lowest")[3]["ordering"] == "index"


@pytest.mark.parametrize("tool", ["ball", "flat"])
def test_lowest_first_culls_more_on_a_raster(tool):
    """A zig-zag raster of 0.25 mm pieces whose passes overlap (step 0.2 mm, tool width
    1.2 mm): applying the band's lowest segments first leaves fewer to evaluate, the same
    result bit for bit."""
    R, r = (0.6, 0.6) if tool == "ball" else (0.6, 0.0)
    W, H = (NX - 1) * DX, (NY - 1) * DX
    pts = []
    for k, y in enumerate(np.arange(0.0, H + 1e-9, 0.2)):
        xs = np.linspace(0.0, W, int(W / 0.25) + 1)
        xs = xs if k % 2 == 0 else xs[::-1]
        pts.extend((x, y, 0.3 * np.sin(x) * np.cos(0.7 * y)) for x in xs)
    pts = np.array(pts)
    segs = np.stack([pts[:-1], pts[1:]], 1)
    ids = np.arange(len(segs), dtype=np.int32)
    z, mv, _, st = _run(segs, ids, R, r, np.float64, "index")
    z2, mv2, _, st2 = _run(segs, ids, R, r, np.float64, "lowest")
    assert np.array_equal(z2, z) and np.array_equal(mv2, mv)
    assert st2["evals"] < 0.8 * st["evals"], (st2["evals"], st["evals"])


def test_auto_orders_lowest_first_where_the_row_stretches_are_long():
    """The default order: lowest first where a segment's row stretch (x extent + 2 R) is
    150 nodes or more on average (a fine grid), program order on a coarse one; the same
    result either way."""
    from kernels.sweep import ORDER_MIN_STRETCH
    segs = np.array([[[0.1 + 0.3 * k, 0.2 + 0.05 * k, 0.0], [2.1 + 0.3 * k, 0.2 + 0.05 * k, 0.1]]
                     for k in range(8)])
    ids = np.arange(len(segs), dtype=np.int32)
    for dx, want in ((0.01, "lowest"), (0.1, "index")):
        assert ((2.0 + 1.2) / dx >= ORDER_MIN_STRETCH) == (want == "lowest")
        n = int(5.0 / dx)
        got = {}
        for ordering in ("auto", "index"):
            z = np.full((n // 4, n), 1.0)
            mv = np.full(z.shape, -1, np.int32)
            sweep_segments(z, mv, 0.0, 0.0, dx, segs, ids, 0.6, 0.6, ordering=ordering)
            got[ordering] = (z, mv, last_stats()["ordering"])
        assert got["auto"][2] == want
        assert np.array_equal(got["auto"][0], got["index"][0])
        assert np.array_equal(got["auto"][1], got["index"][1])
