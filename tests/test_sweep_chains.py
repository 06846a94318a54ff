"""Straight passes cut into pieces (x- and y-aligned chains): the kernel skips the nodes a
ball piece provably cannot lower behind the point it shares with the piece before it
(kernels.sweep_kernel.pred_trim / pred_row_skip).  Heights, provenance and removed depths must
be bit for bit those of applying the pieces one call at a time (a call of one segment has no
predecessor, so nothing is skipped), and the chained call must evaluate fewer nodes.  The same
with the successor skip (the pieces ahead of the shared point, where the next piece cuts
deeper; only where the removed depths are not needed): heights and provenance bit for bit."""
import numpy as np
import pytest

from kernels.sweep import last_stats, sweep_segments


def _chains(rng, n_pass, nx, ny, dx):
    """Passes along x and along y over the grid, pieces of random length, z profiles with
    peaks, valleys, flats and steep steps; a few passes doubled back on themselves."""
    W, H = (nx - 1) * dx, (ny - 1) * dx
    segs = []
    for p in range(n_pass):
        along_x = p % 2 == 0
        n = int(rng.integers(4, 12))
        t = np.sort(rng.uniform(-1.0, (W if along_x else H) + 1.0, n + 1))
        if rng.random() < 0.5:
            t = t[::-1]
        c = rng.uniform(-0.5, (H if along_x else W) + 0.5)
        if rng.random() < 0.2:      # on the node lines: rows at zero cross-track offset
            c = np.round(c / dx) * dx
        kind = rng.integers(4)
        if kind == 0:
            z = rng.uniform(-1.0, 0.5) + 0.8 * np.sin(rng.uniform(0.5, 3.0) * t)
        elif kind == 1:
            z = np.full(n + 1, rng.uniform(-1.0, 0.5))            # flat pass
        elif kind == 2:
            z = rng.uniform(-1.5, 0.5, n + 1)                      # steep, zig-zag in z
        else:
            z = -0.3 * np.abs(t - t.mean())                        # one peak
        pts = np.stack([t, np.full_like(t, c), z], 1) if along_x else \
            np.stack([np.full_like(t, c), t, z], 1)
        s = np.stack([pts[:-1], pts[1:]], 1)
        if kind == 3 and rng.random() < 0.5:
            s = np.concatenate([s, s[::-1, ::-1]])                 # and back again
        segs.append(s)
    return np.concatenate(segs)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
@pytest.mark.parametrize("R", [0.4, 1.7])
def test_chains_bit_identical_to_one_segment_calls(dtype, R):
    rng = np.random.default_rng(11 if dtype == np.float64 else 12)
    nx, ny, dx = 140, 120, 0.05
    segs = _chains(rng, 10, nx, ny, dx)
    ids = np.arange(len(segs), dtype=np.int32)
    z = np.full((ny, nx), 0.8, dtype)
    mv = np.full(z.shape, -1, np.int32)
    rem = np.zeros(len(segs), dtype)
    sweep_segments(z, mv, 0.0, 0.0, dx, segs, ids, R, R, removed=rem)
    chained = last_stats()["evals"]
    z1 = np.full((ny, nx), 0.8, dtype)
    mv1 = np.full(z.shape, -1, np.int32)
    rem1 = np.zeros(len(segs), dtype)
    single = 0
    for k in range(len(segs)):
        r = np.zeros(1, dtype)
        sweep_segments(z1, mv1, 0.0, 0.0, dx, segs[k:k + 1], ids[k:k + 1], R, R, removed=r)
        rem1[k] = r[0]
        single += last_stats()["evals"]
    assert np.array_equal(z, z1)
    assert np.array_equal(mv, mv1)
    assert np.array_equal(rem, rem1)
    assert (mv >= 0).mean() > 0.5                  # the passes cover the grid
    if dtype == np.float64:                        # (float32's margins are wider)
        assert chained < single, (chained, single)
    # the successor skip (removed depths needed for some segments only): heights and
    # provenance still those of the one-segment calls, removed depths of the needed ones too
    need = rng.random(len(segs)) < 0.3
    for exact, r2 in ((need, np.zeros(len(segs), dtype)), (None, None)):
        z2 = np.full((ny, nx), 0.8, dtype)
        mv2 = np.full(z.shape, -1, np.int32)
        sweep_segments(z2, mv2, 0.0, 0.0, dx, segs, ids, R, R, removed=r2, removed_exact=exact)
        assert np.array_equal(z2, z1)
        assert np.array_equal(mv2, mv1)
        if r2 is not None:
            assert np.array_equal(r2[need], rem1[need])
        else:
            assert last_stats()["evals"] < chained, (last_stats()["evals"], chained)
