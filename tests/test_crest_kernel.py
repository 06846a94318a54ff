"""The crest roots of ball tools in the Taichi kernel (kernels.analysis.crest_roots) against
the crest's definition, evaluated here from first principles: at a crest point the lower
envelopes of the two neighbouring moves meet (env_a = env_b) and the crest height is that
common value; and the kernel finds the same crests (same edges, same move pairs) as the
NumPy iteration."""
from __future__ import annotations

import numpy as np

from sim.analysis import scallop as SC


def _ball_env(x, y, p0, p1, R):
    """Lowest z of a ball of radius R (tip p0 -> p1) over (x, y): brute force over 4001
    positions along the segment plus the exact end spheres (an independent reference to
    about 1e-7 mm, and exact at the crest of parallel passes whose lowest points are the
    perpendicular feet)."""
    s = np.linspace(0.0, 1.0, 4001)
    c = p0[None, :] + s[:, None] * (p1 - p0)[None, :]
    c[:, 2] += R
    d2 = (x[:, None] - c[None, :, 0]) ** 2 + (y[:, None] - c[None, :, 1]) ** 2
    z = np.where(d2 <= R * R, c[None, :, 2] - np.sqrt(np.maximum(R * R - d2, 0.0)), np.inf)
    return z.min(axis=1)


def test_crest_kernel_matches_definition_and_numpy():
    R = 2.5
    # a zigzag of 6 passes along x, 0.7 mm apart, tilted in z (different z per pass), on a
    # grid of 0.01 mm
    passes = []
    for k in range(6):
        y = 0.7 * k
        z0, z1 = 0.05 * k, 0.3 + 0.02 * k
        a, b = (np.array([0.0, y, z0]), np.array([8.0, y, z1]))
        passes.append((a, b) if k % 2 == 0 else (b, a))
    segs = np.array([[a, b] for a, b in passes])
    n_moves = len(passes)
    geom = SC.MoveGeometry.build(n_moves, segs, np.arange(n_moves), np.full(n_moves, R),
                                 np.full(n_moves, R))
    dx = 0.01
    xs = np.arange(0.5, 7.5, dx)
    ys = np.arange(0.0, 3.5 + 1e-9, dx)
    X, Y = np.meshgrid(xs, ys)
    env = np.stack([geom.envelope(X.ravel(), Y.ravel(), np.full(X.size, m)) for m in
                    range(n_moves)])
    mv = np.argmin(env, axis=0).reshape(X.shape).astype(np.int32)
    region = np.ones(X.shape, bool)
    old = SC.CREST_KERNEL
    try:
        SC.CREST_KERNEL = True
        ck = SC.reconstruct_crests(mv, region, xs[0], ys[0], dx, geom)
        SC.CREST_KERNEL = False
        cn = SC.reconstruct_crests(mv, region, xs[0], ys[0], dx, geom)
    finally:
        SC.CREST_KERNEL = old
    assert ck.x.size > 3000          # 5 crest lines crossed by 700 grid columns
    # the same crests (edges and move pairs) as the NumPy iteration, within its tolerance
    assert ck.x.size == cn.x.size
    assert np.array_equal(ck.move_a, cn.move_a) and np.array_equal(ck.move_b, cn.move_b)
    assert np.max(np.abs(ck.z - cn.z)) < 1e-9
    assert np.max(np.hypot(ck.x - cn.x, ck.y - cn.y)) < 1e-8
    # the definition: both envelopes meet at the crest point, at the crest height
    pick = np.random.default_rng(0).choice(ck.x.size, 300, replace=False)
    for k in pick:
        a, b = passes[ck.move_a[k]], passes[ck.move_b[k]]
        px, py = np.array([ck.x[k]]), np.array([ck.y[k]])
        ea = _ball_env(px, py, a[0], a[1], R)[0]
        eb = _ball_env(px, py, b[0], b[1], R)[0]
        assert abs(ea - eb) < 1e-6
        assert abs(ck.z[k] - min(ea, eb)) < 1e-6


def test_crests_of_a_window_are_the_whole_maps_with_mixed_tools():
    """Each edge's crest is that edge's alone: with ball and bull moves side by side (the
    kernel takes the ball pairs, NumPy the others) the crests of every tile window of a 3 x 3
    tiling, joined, are the whole map's, bit for bit and in the same order per tile."""
    R = 2.5
    passes, radius, corner = [], [], []
    for k in range(6):
        y = 0.7 * k
        a, b = np.array([0.0, y, 0.05 * k]), np.array([8.0, y, 0.3 + 0.02 * k])
        passes.append((a, b) if k % 2 == 0 else (b, a))
        radius.append(R)
        corner.append(R if k < 4 else 1.0)        # two bull-nose passes at the end
    segs = np.array([[a, b] for a, b in passes])
    geom = SC.MoveGeometry.build(6, segs, np.arange(6), np.array(radius), np.array(corner))
    dx = 0.02
    xs = np.arange(0.5, 7.5, dx)
    ys = np.arange(0.0, 3.5 + 1e-9, dx)
    X, Y = np.meshgrid(xs, ys)
    env = np.stack([geom.envelope(X.ravel(), Y.ravel(), np.full(X.size, m)) for m in range(6)])
    mv = np.argmin(env, axis=0).reshape(X.shape).astype(np.int32)
    region = np.ones(X.shape, bool)
    whole = SC.reconstruct_crests(mv, region, xs[0], ys[0], dx, geom)
    pairs = set(zip(whole.move_a.tolist(), whole.move_b.tolist()))
    assert {(0, 1), (1, 2)} <= pairs and {(3, 4), (4, 3)} <= pairs   # ball-ball, ball-bull
    key = lambda c: np.stack([c.x, c.y, c.z, c.move_a, c.move_b])   # noqa: E731
    ny, nx = mv.shape
    tiles = []
    for j0, j1 in ((0, ny // 3), (ny // 3, 2 * ny // 3), (2 * ny // 3, ny)):
        for i0, i1 in ((0, nx // 3), (nx // 3, 2 * nx // 3), (2 * nx // 3, nx)):
            wj1, wi1 = min(ny, j1 + 1), min(nx, i1 + 1)      # the edge to the next node
            c = SC.reconstruct_crests(mv[j0:wj1, i0:wi1], region[j0:wj1, i0:wi1], xs[0],
                                      ys[0], dx, geom, origin=(j0, i0),
                                      box=(0, j1 - j0, 0, i1 - i0))
            tiles.append(key(c))
    joined = np.concatenate(tiles, axis=1)
    ref = key(whole)
    assert joined.shape == ref.shape
    o1 = np.lexsort(joined[::-1])
    o2 = np.lexsort(ref[::-1])
    assert np.array_equal(joined[:, o1], ref[:, o2])
