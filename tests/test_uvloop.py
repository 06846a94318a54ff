"""Exact point-in-loop (cam.design.uvloop) and batched patch evaluation (cam.design.patch_batch)
against independent references: matplotlib's crossing test over every polygon vertex, and
each patch's own evaluation."""
from __future__ import annotations

import numpy as np
from matplotlib.path import Path

from cam.design.bezier import BezierPatch, Design
from cam.design.patch_batch import PatchBatch
from cam.design.uvloop import LoopClassifier


def _star(n, rng, clustered=False):
    """A closed star-shaped polygon of n vertices (first = last), optionally with most of its
    vertices packed on a few short stretches (as trim loops sampled finely along one edge)."""
    t = np.sort(rng.uniform(0, 2 * np.pi, n))
    if clustered:
        t = np.sort(np.concatenate([rng.uniform(0, 2 * np.pi, n // 10),
                                    rng.uniform(1.0, 1.01, n - n // 10)]))
    r = 1.0 + 0.3 * np.sin(7 * t) + 0.05 * rng.standard_normal(n)
    p = np.stack([0.3 + r * np.cos(t), -0.2 + 0.6 * r * np.sin(t)], 1)
    return np.vstack([p, p[:1]])


def test_loop_classifier_matches_matplotlib_everywhere_and_near_the_edges():
    rng = np.random.default_rng(5)
    for n, clustered, cells in ((40, False, 64), (3000, False, 512), (5000, True, 128)):
        lp = _star(n, rng, clustered)
        lo, hi = lp.min(0), lp.max(0)
        far = rng.uniform(lo - 0.1, hi + 0.1, (20000, 2))
        # points within 1e-9 .. 1e-3 of the polygon's vertices and edge midpoints
        k = rng.integers(0, n, 20000)
        mid = 0.5 * (lp[k] + lp[k + 1])
        near = mid + rng.standard_normal((20000, 2)) * 10.0 ** rng.uniform(-9, -3, (20000, 1))
        P = np.vstack([far, near, lp[:-1] + 1e-7 * rng.standard_normal((n, 2))])
        got = LoopClassifier(lp, n=cells).contains(P[:, 0], P[:, 1])
        ref = Path(lp, closed=False).contains_points(P)
        assert np.array_equal(got, ref), (n, np.count_nonzero(got != ref))
        assert 0.2 < ref[:20000].mean() < 0.8


def test_loops_of_a_face_in_one_raster_match_matplotlib_even_odd():
    """A face's outer loop, holes in it and an island in a hole, classified together (one
    raster, as the trimmed faces use it) against matplotlib's crossing test over each loop's
    every vertex, even-odd over the loops."""
    rng = np.random.default_rng(11)
    outer = _star(4000, rng)
    loops = [outer]
    for k, (cx, cy, s) in enumerate([(0.0, -0.2, 0.1), (0.6, -0.1, 0.06), (0.3, 0.1, 0.04),
                                     (0.3, -0.45, 0.08)]):
        lp = _star(300 + 200 * k, rng)
        loops.append(np.stack([cx + s * (lp[:, 0] - 0.3), cy + s * (lp[:, 1] + 0.2)], 1))
    lp = loops[1]                              # an island in the first hole
    loops.append(np.stack([0.3 * (lp[:, 0] - 0.0), -0.2 + 0.3 * (lp[:, 1] + 0.2)], 1))
    allp = np.concatenate(loops)
    lo, hi = allp.min(0), allp.max(0)
    far = rng.uniform(lo - 0.1, hi + 0.1, (30000, 2))
    k = rng.integers(0, len(allp) - 1, 30000)
    near = allp[k] + rng.standard_normal((30000, 2)) * 10.0 ** rng.uniform(-9, -3, (30000, 1))
    P = np.vstack([far, near])
    ref = np.zeros(len(P), bool)
    for lp in loops:
        ref ^= Path(lp, closed=False).contains_points(P)
    for cells in (64, 1024):
        got = LoopClassifier(loops, n=cells).contains(P[:, 0], P[:, 1])
        assert np.array_equal(got, ref), (cells, np.count_nonzero(got != ref))
    # every loop left its mark: points in each hole, and in the island, were drawn
    for lp in loops[1:]:
        assert np.any(Path(lp, closed=False).contains_points(far))
    assert 0.2 < ref[:30000].mean() < 0.8


def test_patch_batch_matches_each_patch_own_evaluation():
    rng = np.random.default_rng(2)
    patches = []
    for k in range(30):  # bicubic, rational biquadratic and bilinear patches mixed
        deg = [(3, 3), (2, 2), (1, 1)][k % 3]
        P = rng.uniform(-5, 5, (deg[0] + 1, deg[1] + 1, 3))
        W = rng.uniform(0.5, 2.0, P.shape[:2]) if k % 3 == 1 else None
        patches.append(BezierPatch(P, W))
    d = Design("mixed", patches)
    for N in (50, 3000, 100000):  # few points per patch (gathered) and many (per patch)
        pk = rng.integers(0, len(patches), N)
        u, w = rng.uniform(0, 1, N), rng.uniform(0, 1, N)
        for order in (0, 1, 2):
            got = PatchBatch(patches, order).evaluate(pk, u, w)
            via_design = d.evaluate(pk, u, w, order=order)
            for k in range(len(patches)):
                m = pk == k
                ref = patches[k].evaluate(u[m], w[m], order)
                for a, b, r in zip(got, via_design, ref):
                    if r is None:
                        continue
                    assert np.allclose(a[m], r, rtol=0, atol=1e-12)
                    assert np.allclose(b[m], r, rtol=0, atol=1e-12)
