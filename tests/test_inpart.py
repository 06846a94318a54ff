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


def _circle_exit(o, d, lo, hi):
    """The disk's exit along o + s d (xy): the positive root of |o + s d| = 1 (closed form)."""
    A = d[:, 0] ** 2 + d[:, 1] ** 2
    B = 2 * (o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1])
    C = o[:, 0] ** 2 + o[:, 1] ** 2 - 1
    return (-B + np.sqrt(B * B - 4 * A * C)) / (2 * A)


def test_predicted_brackets_are_the_exact_rounds_own():
    """_bracket with a predictor of the exits gives the very brackets of the exact rounds,
    whether the prediction is right, off, missing or garbage, in fewer footprint tests."""
    from sim.analysis import inpart

    rng = np.random.default_rng(5)
    n = 600
    a = rng.uniform(0, 2 * np.pi, n)
    s0 = rng.uniform(1e-4, 0.02, n)                  # the exit this far along the ray
    b = a + rng.uniform(-1.2, 1.2, n)
    d = np.stack([np.cos(b), np.sin(b)], 1) * rng.uniform(0.2, 3, (n, 1))
    o = np.stack([np.cos(a), np.sin(a)], 1) * (1 - 1e-3)
    lo = np.zeros(n)
    hi = np.full(n, 0.05) / np.hypot(d[:, 0], d[:, 1])
    ok = ~_disk(*(o + hi[:, None] * d).T)
    o, d, lo, hi = o[ok], d[ok], lo[ok], hi[ok]
    calls = []

    def disk(x, y):
        calls.append(np.size(x))
        return _disk(x, y)

    for bits, tol in ((4, 1e-5), (1, 2.0 ** -14)):
        calls.clear()
        want = inpart._bracket(disk, o, d, lo, hi, tol, bits=bits)
        n_exact = len(calls)
        good = _circle_exit(o, d, lo, hi)
        off = good + rng.choice([0.0, 1e-3], good.size) * (hi - lo)    # some 1/1000 off
        junk = np.where(rng.uniform(size=good.size) < 0.3, np.nan, rng.uniform(lo, hi))
        for pred in (good, off, junk):
            calls.clear()
            got = inpart._bracket(disk, o, d, lo, hi, tol, bits=bits,
                                  locate=lambda *_, p=pred: p)
            assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
            if pred is good:
                assert len(calls) == 1 < n_exact           # one call: the final ends
        assert np.all(want[1] - want[0] <= tol) and len(o) > 100


def test_footprint_exit_with_the_raster_predictor_is_the_exact_one():
    """On a single patch's rectangle (x(u), y(w) monotone, not affine) the raster's predictor
    (Newton on the patch's edges) leaves footprint_exit's answers as they are, and those are
    the rectangle's closed form within TOL_MM."""
    from test_footprint import _rect_patch

    from cam.design.bezier import Design
    from cam.design.heightfield import HeightField
    from sim.analysis import inpart

    hf = HeightField(Design("rect", [_rect_patch()]))
    rng = np.random.default_rng(8)
    n = 400
    # points just inside the edges x = 30 and y = 0, rays leaving through them
    side = rng.integers(0, 2, n)
    p = np.where(side[:, None] == 0,
                 np.stack([30 - rng.uniform(0, 0.02, n), rng.uniform(1, 59, n)], 1),
                 np.stack([rng.uniform(1, 29, n), rng.uniform(0, 0.02, n)], 1))
    ang = np.where(side == 0, 0.0, -np.pi / 2) + rng.uniform(-1.3, 1.3, n)
    dz = -rng.uniform(0.05, 1, n)
    dv = np.stack([np.cos(ang), np.sin(ang), dz], 1)
    dv /= np.linalg.norm(dv, axis=1, keepdims=True)
    P = np.column_stack([p, np.zeros(n)])
    t = rng.uniform(0, 0.05, n)
    want = inpart.footprint_exit(hf.inside, P, dv, t)
    calls = []

    def inside(x, y):
        calls.append(np.size(x))
        return hf.inside(x, y)

    got = inpart.footprint_exit(inside, P, dv, t, locate=inpart._locator(hf))
    assert np.array_equal(got, want)
    assert len(calls) == 1          # the samples and the predicted brackets' ends at once
    sx = np.where(side == 0, (30 - p[:, 0]) / dv[:, 0], (0 - p[:, 1]) / dv[:, 1])
    ref = np.minimum(t, sx)
    assert np.all(want <= ref + 1e-9) and np.max(ref - want) < inpart.TOL_MM
    assert np.sum(sx < t) > 100
    # the predictor itself: the closed-form crossing of the edges
    r = hf._footprint
    leave = sx < t
    s = r.crossing(p[leave], dv[leave, :2], np.zeros(leave.sum()), t[leave])
    assert np.max(np.abs(s - sx[leave])) < 1e-9


def test_exits_into_a_trimmed_hole_with_the_predictor_are_the_exact_ones():
    """A STEP part's top face with a hole (r 6 at (25, 30)) and a pocket: rays leaving toward
    the hole meet its circle (closed form, within the trim polygons' chord error), and
    footprint_exit gives the same answers with the raster's predictor (Newton on the trim
    segments' images) as without it."""
    import pytest
    pytest.importorskip("OCP", reason="needs the dexelmill[cad] extra (cadquery-ocp-novtk)")
    import tempfile
    from pathlib import Path

    from test_cad_step import box_part

    from cam.design.design_io import load_design
    from cam.design.heightfield import make_height_field
    from cam.design.step import write_shape
    from sim.analysis import inpart

    p = Path(tempfile.mkdtemp()) / "box.step"
    write_shape(box_part(), p)
    hf = make_height_field(load_design(p))
    rng = np.random.default_rng(11)
    n = 300
    a = rng.uniform(0, 2 * np.pi, n)
    rr = 6 + rng.uniform(1e-4, 0.02, n)             # just outside the hole's rim
    o = np.stack([25 + rr * np.cos(a), 30 + rr * np.sin(a)], 1)
    b = a + np.pi + rng.uniform(-1.0, 1.0, n)       # toward the hole's inside
    dv = np.stack([np.cos(b), np.sin(b), -rng.uniform(0.1, 1, n)], 1)
    dv /= np.linalg.norm(dv, axis=1, keepdims=True)
    P = np.column_stack([o, np.zeros(n)])
    t = rng.uniform(0.01, 0.06, n)
    hf.inside(o[:, 0], o[:, 1])                      # (the raster, and its predictor)
    want = inpart.footprint_exit(hf.inside, P, dv, t)
    got = inpart.footprint_exit(hf.inside, P, dv, t, locate=inpart._locator(hf))
    assert np.array_equal(got, want)
    # closed form: |o + s d - c| = 6, the first root
    d2 = dv[:, :2]
    w = o - np.array([25.0, 30.0])
    A = np.sum(d2 * d2, 1)
    B = 2 * np.sum(w * d2, 1)
    C = np.sum(w * w, 1) - 36
    disc = B * B - 4 * A * C
    s = np.where(disc >= 0, (-B - np.sqrt(np.maximum(disc, 0))) / (2 * A), np.inf)
    s = np.where(s >= 0, s, np.inf)
    leave = s < t
    assert np.sum(leave) > 100
    # the trim polygon is within its tolerance (1e-4 mm) of the circle: along the ray that
    # is 1e-4 / sin(angle); rays at a grazing angle are left out of the comparison
    cosang = np.abs(np.sum((o + s[:, None] * d2 - [25, 30]) / 6 * d2, 1)) / np.sqrt(A)
    m = leave & (cosang > 0.3)
    tol = 1e-4 / cosang[m] / np.sqrt(A[m])
    assert np.all(np.abs(want[m] - s[m]) < tol + inpart.TOL_MM), np.max(np.abs(want[m] - s[m]))
    pred = hf._footprint.crossing(o[m], d2[m], np.zeros(m.sum()), t[m])
    assert np.mean(np.isfinite(pred)) > 0.9
    fin = np.isfinite(pred)
    assert np.all(np.abs(pred[fin] - s[m][fin]) < tol[fin])
