"""PatchBatch: many patches evaluated together give each point's own evaluation bit for bit."""
import numpy as np
import pytest

from cam.design.bezier import BezierPatch
from cam.design.patch_batch import PatchBatch


def _patches(n, rng):
    out = []
    for k in range(n):
        g = np.linspace(0, 10, 4)
        X, Y = np.meshgrid(g + 10 * (k % 20), g + 10 * (k // 20), indexing="ij")
        P = np.stack([X, Y, rng.normal(0, 3, X.shape)], -1)
        W = rng.uniform(0.5, 2.0, X.shape) if k % 7 == 0 else None   # some rational
        out.append(BezierPatch(P, W))
    out.append(BezierPatch(np.array([[[0, 0, 1], [0, 5, 1]], [[5, 0, 2], [5, 5, 2]]], float)))
    return out


@pytest.mark.parametrize("order", [0, 1, 2])
def test_batch_equals_each_point_alone(order):
    """Runs of every length (1 to 200 points a patch, unsorted input) against each point
    evaluated alone on its own patch (BezierPatch.evaluate of one point)."""
    rng = np.random.default_rng(7)
    ps = _patches(120, rng)
    lengths = rng.choice([1, 2, 5, 15, 16, 31, 32, 33, 47, 48, 90, 200], len(ps))
    pk = np.repeat(np.arange(len(ps)), lengths)
    rng.shuffle(pk)
    u, w = rng.random(pk.size), rng.random(pk.size)
    d = PatchBatch(ps, order).evaluate(pk, u, w)
    keys = ("S", "Su", "Sw", "Suu", "Suw", "Sww")[:[1, 3, 6][order]]
    for q in range(pk.size):
        one = ps[pk[q]].evaluate(u[q:q + 1], w[q:q + 1], order)
        for k in keys:
            assert np.array_equal(getattr(d, k)[q], getattr(one, k)[0]), (q, k)
