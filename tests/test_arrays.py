"""cam.arrays.nonzero_2d against numpy.nonzero and a hand-listed map."""
import numpy as np
import pytest

from cam.arrays import nonzero_2d


def test_hand_listed_map():
    m = np.zeros((3, 4), bool)
    for j, i in ((0, 3), (1, 0), (1, 2), (2, 3)):
        m[j, i] = True
    r, c = nonzero_2d(m)
    assert r.tolist() == [0, 1, 1, 2] and c.tolist() == [3, 0, 2, 3]
    assert r.dtype == np.int64 and c.dtype == np.int64


@pytest.mark.parametrize("shape", [(1, 1), (7, 1), (1, 9), (37, 53), (0, 5), (5, 0)])
@pytest.mark.parametrize("density", [0.0, 0.01, 0.5, 1.0])
def test_as_numpy_nonzero(shape, density):
    rng = np.random.default_rng(shape[0] * 100 + shape[1])
    m = rng.random(shape) < density
    for arr in (m, m.view(np.uint8), m[:, ::-1], np.asfortranarray(m), m.astype(float) * 3.5):
        r, c = nonzero_2d(arr)
        rr, cc = np.nonzero(arr)
        assert np.array_equal(r, rr) and np.array_equal(c, cc)


def test_rejects_other_ranks():
    with pytest.raises(ValueError):
        nonzero_2d(np.ones(4, bool))
