"""The planner batches its queries freely (a pass's points with their first test points, a
pass's sections with the side-step search's first candidates, both edge-drop seeds): that is
only sound because each point's answer is its own, bit for bit, whatever else is in the
batch.  These tests hold the drop-cutter, the box-filtered height query and the patch
evaluation to that, against the same points asked alone, in pairs, in other orders and
through an independent path."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cam.design.bezier import _products
from cam.design.design_io import load_design
from cam.plan.cutter_location import CutterShape, DropCutter

ROOT = Path(__file__).resolve().parents[1]
DIE = ROOT / "data" / "designs" / "cubic_bezier_die.json"


@pytest.fixture(scope="module")
def die():
    return load_design(DIE)


def _points(design, n, seed):
    b = design.bounds
    rng = np.random.default_rng(seed)
    return (rng.uniform(b[0, 0] - 2.0, b[1, 0] + 2.0, n),
            rng.uniform(b[0, 1] - 2.0, b[1, 1] + 2.0, n))


def _same(a, b):
    return all(np.array_equal(p, q, equal_nan=True) for p, q in zip(a, b))


@pytest.mark.parametrize("shape", [CutterShape(2.5, 2.5), CutterShape(3.0, 1.0)],
                         ids=["ball", "bull"])
def test_drop_is_per_point_whatever_the_batch(die, shape):
    x, y = _points(die, 120, 7)
    dc = DropCutter(die, shape)
    whole = dc.drop(x, y, cache=False)
    assert whole.touched.sum() > 60            # most points reach the die
    rng = np.random.default_rng(3)
    perm = rng.permutation(x.size)
    shuffled = dc.drop(x[perm], y[perm], cache=False)
    assert _same([a[perm] for a in whole], shuffled)
    for sel in (np.arange(0, x.size, 7), rng.choice(x.size, 2, replace=False)):
        part = dc.drop(x[sel], y[sel], cache=False)
        assert _same([a[sel] for a in whole], part)
    one = dc.drop(x[5:6], y[5:6], cache=False)
    assert _same([a[5:6] for a in whole], one)
    # the cached path gives the same results, repeats included
    cached = dc.drop(np.r_[x, x[:10]], np.r_[y, y[:10]])
    assert _same([np.r_[a, a[:10]] for a in whole], cached)


def test_box_filtered_height_query_matches_the_query(die):
    from cam.design.heightfield import make_height_field
    from cam.plan.boundary import query_on_box

    hf = make_height_field(die)
    b = die.bounds
    x, y = _points(die, 400, 11)
    # points just inside and just outside the bounds' edges too
    x = np.r_[x, b[0, 0] + 1e-9, b[1, 0] - 1e-9, b[0, 0] - 1e-3, b[1, 0] + 1e-3]
    y = np.r_[y, 0.5 * (b[0, 1] + b[1, 1]) * np.ones(4)]
    off = (x < b[0, 0]) | (x > b[1, 0]) | (y < b[0, 1]) | (y > b[1, 1])
    assert off.sum() > 50 and (~off).sum() > 200
    ref = hf.query(x, y)
    got = query_on_box(hf, die, x, y)
    assert _same(ref, got)
    assert not ref.inside[off].any()           # what the filter assumes, from the query itself
    X, Y = x[:300].reshape(15, 20), y[:300].reshape(15, 20)
    assert _same(hf.query(X, Y), query_on_box(hf, die, X, Y))


@pytest.mark.parametrize("order", [0, 1, 2])
def test_mixed_patch_batch_equals_each_patch_alone(die, order):
    rng = np.random.default_rng(order)
    n = 57
    u, w = rng.random(n), rng.random(n)
    u[:5], w[5:9] = 0.0, 1.0
    patch = rng.integers(0, len(die.patches), n)
    mixed = die.evaluate(patch, u, w, order)
    flat = die.evaluate_flat(patch, u, w, order)
    for k, p in enumerate(die.patches):
        sel = np.flatnonzero(patch == k)
        alone = p.evaluate(u[sel], w[sel], order)          # the single-patch path
        for a, b_, f in zip(mixed, alone, flat):
            if a is None:
                assert b_ is None
                continue
            assert np.array_equal(a[sel], b_)
            assert np.array_equal(f[sel], b_)
    bad = patch.copy()
    bad[::4] = -1
    d = die.evaluate(bad, u, w, order)
    assert np.all(np.isnan(d.S[::4])) and np.array_equal(d.S[bad >= 0], mixed.S[bad >= 0])


@pytest.mark.parametrize("degree", [(3, 2), (2, 3), (1, 4), (3, 3), (5, 1)])
def test_bernstein_products_against_powers(degree):
    n, m = degree
    rng = np.random.default_rng(n * 10 + m)
    u, w = rng.random(31), rng.random(31)
    u[0], w[1] = 0.0, 1.0
    E = _products(u, w, degree)
    i = np.arange(n + 1)[:, None, None]
    j = np.arange(m + 1)[None, :, None]
    ref = (np.power(u, i) * np.power(1.0 - u, n - i) * np.power(w, j)
           * np.power(1.0 - w, m - j)).reshape(-1, u.size)
    assert E.shape == ref.shape
    assert np.max(np.abs(E - ref)) <= 1e-15
