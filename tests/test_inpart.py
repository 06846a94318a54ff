"""The gouge ray's clipping at the footprint's edge and the footprint's lattice crossings
(sim.analysis.inpart) on a disk footprint, against the circle's closed forms."""
from __future__ import annotations

import numpy as np


def _disk(x, y):
    return np.hypot(x, y) <= 1.0


def test_footprint_exit_is_where_the_ray_meets_the_circle():
    from sim.analysis.inpart import footprint_exit

    rng = np.random.default_rng(3)
    n = 400
    r = np.sqrt(rng.uniform(0, 0.98, n))
    a = rng.uniform(0, 2 * np.pi, n)
    p = np.stack([r * np.cos(a), r * np.sin(a), np.zeros(n)], 1)
    d = rng.normal(size=(n, 3))
    d[:, 2] = -np.abs(d[:, 2]) - 0.05
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = rng.uniform(0, 3, n)
    # closed form: |p_xy + s d_xy| = 1, the positive root
    A = d[:, 0] ** 2 + d[:, 1] ** 2
    B = 2 * (p[:, 0] * d[:, 0] + p[:, 1] * d[:, 1])
    C = p[:, 0] ** 2 + p[:, 1] ** 2 - 1
    s = (-B + np.sqrt(B * B - 4 * A * C)) / (2 * A)
    want = np.minimum(t, s)
    got = footprint_exit(_disk, p, d, t)
    assert np.all(got <= want + 1e-12)
    assert np.max(want - got) < 1e-5          # TOL_MM along the ray
    assert np.sum(s < t) > 50 and np.sum(s >= t) > 50    # both kinds of ray were drawn


def test_crossings_lie_on_the_circle_one_per_lattice_line_crossing():
    from sim.analysis.inpart import footprint_crossings

    dx, x0, y0 = 0.05, -3.013, -2.987
    e, a = footprint_crossings(_disk, (-1, -1, 1, 1), x0, y0, dx)
    r = np.hypot(e[:, 0], e[:, 1])
    assert np.all(r <= 1.0) and np.all(r >= 1.0 - dx / 2 ** 14 * 1.01)
    assert np.all(_disk(a[:, 0], a[:, 1]))
    assert np.all(np.linalg.norm(a - e, axis=1) <= dx * (1 + 1e-9))
    # every crossing of a lattice line with the circle (two per line with |x| < 1, |y| < 1)
    xs = x0 + dx * np.arange(200)
    ys = y0 + dx * np.arange(200)
    count = 2 * np.sum(np.abs(xs) < 1) + 2 * np.sum(np.abs(ys) < 1)
    assert len(e) == count, (len(e), count)
