"""cam.design.nearest.NearestPoints (k nearest points: the footprint boundary's samples, the
analysis's seeds) against brute force."""
import numpy as np

from cam.design.nearest import NearestPoints as _Nearest


def brute(pts, q, k):
    d = np.sqrt(((q[:, None, :] - pts[None, :, :]) ** 2).sum(-1))
    j = np.lexsort((np.broadcast_to(np.arange(len(pts)), d.shape), d), axis=1)[:, :k]
    return np.take_along_axis(d, j, 1), j


def test_k_nearest_exact_with_duplicates_and_far_queries():
    rng = np.random.default_rng(7)
    t = rng.uniform(0, 2 * np.pi, 3000)
    pts = np.column_stack([20 * np.cos(t), 9 * np.sin(t)])           # samples on a curve
    pts = np.concatenate([pts, pts[:40], pts[100:103]])                # repeated samples: ties
    q = np.concatenate([rng.uniform(-30, 30, (1500, 2)), pts[:60] + 0.0,
                        rng.uniform(-300, 300, (50, 2))])               # on samples, far away
    tree = _Nearest(pts)
    for k in (1, 12):
        d, j = tree.query(q, k=k)
        db, jb = brute(pts, q, k)
        if k == 1:
            db, jb = db[:, 0], jb[:, 0]
        assert np.array_equal(j, jb)                # ties: the first in pts order
        assert np.array_equal(d, db) or np.max(np.abs(d - db)) <= 1e-15 * np.max(np.abs(db))


def test_three_d_and_edge_cases():
    rng = np.random.default_rng(8)
    pts = rng.normal(size=(500, 3))
    q = rng.normal(size=(200, 3))
    d, j = _Nearest(pts).query(q, k=5)
    db, jb = brute(pts, q, 5)
    assert np.array_equal(j, jb) and np.allclose(d, db, rtol=1e-15, atol=0)
    d, j = _Nearest(pts[:3]).query(q, k=12)       # fewer points than k: all of them
    assert j.shape == (200, 3)
    d, j = _Nearest(pts).query(np.zeros((0, 3)))
    assert d.shape == (0,) and j.shape == (0,)


def test_distance_upper_bound_as_ckdtree():
    """Neighbours beyond the bound: distance inf, index M (scipy.spatial.cKDTree's convention);
    those within it exactly the brute force's."""
    rng = np.random.default_rng(9)
    pts = rng.uniform(0, 10, (800, 2))
    q = rng.uniform(-2, 12, (400, 2))
    bound = 0.4
    d, j = _Nearest(pts).query(q, k=4, distance_upper_bound=bound)
    db, jb = brute(pts, q, 4)
    near = db <= bound
    assert near.any() and (~near).any()
    assert np.array_equal(j[near], jb[near]) and np.array_equal(d[near], db[near])
    assert np.all(np.isinf(d[~near])) and np.all(j[~near] == len(pts))
    d1, j1 = _Nearest(pts).query(q, distance_upper_bound=bound)     # k = 1: (N,) arrays
    assert d1.shape == (400,) and np.array_equal(j1, j[:, 0])
