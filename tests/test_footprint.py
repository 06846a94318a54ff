"""The inside-only footprint test (HeightField.inside, cam.design.footprint) against closed forms
(a rectangle under non-affine patches, a quadrilateral of bilinear patches) and OCP's own
ray/face intersection on a trimmed STEP part with a hole and a pocket; and the lattice
crossings' bisection path on a disk (many crossings)."""
from __future__ import annotations

import numpy as np
import pytest

from cam.design.bezier import BezierPatch, Design
from cam.design.heightfield import HeightField


def _rect_patch():
    """Bicubic over x 0..30, y 0..60 with x(u), y(w) monotone but not linear, z curved."""
    u = np.linspace(0, 1, 4)
    xs = 30 * np.array([0.0, 0.1, 0.55, 1.0])
    ys = 60 * np.array([0.0, 0.5, 0.8, 1.0])
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    Z = 2 + np.outer(np.sin(3 * u), np.cos(2 * u))
    return BezierPatch(np.stack([X, Y, Z], -1))


def _quad_design():
    """2 x 2 bilinear patches splitting the convex quadrilateral ABCD at its edge midpoints and
    its bilinear centre (z a tilted plane)."""
    A, B, C, D = (np.array(p, float) for p in ((0, 0), (20, -3), (24, 18), (-2, 15)))

    def at(s, t):   # the bilinear map of the whole quadrilateral
        return (1 - s) * (1 - t) * A + s * (1 - t) * B + s * t * C + (1 - s) * t * D

    pts = []
    for a in (0, 0.5):
        for b in (0, 0.5):
            P = np.array([[at(a + i * 0.5, b + j * 0.5) for j in (0, 1)] for i in (0, 1)])
            Z = 1 + 0.1 * P[..., 0] + 0.05 * P[..., 1]
            pts.append(BezierPatch(np.concatenate([P, Z[..., None]], -1)))
    return Design("quad", pts), np.array([A, B, C, D])


def _in_convex(P, poly):
    e = np.roll(poly, -1, 0) - poly
    cr = e[None, :, 0] * (P[:, None, 1] - poly[None, :, 1]) - e[None, :, 1] * (P[:, None, 0] - poly[None, :, 0])
    return np.all(cr > 0, axis=1) | np.all(cr < 0, axis=1)


def _near_edges(poly, rng, n, scale):
    k = rng.integers(0, len(poly), n)
    t = rng.uniform(0, 1, n)
    e = np.roll(poly, -1, 0) - poly
    base = poly[k] + t[:, None] * e[k]
    return base + rng.standard_normal((n, 2)) * scale * 10.0 ** rng.uniform(-8, 1, (n, 1))


@pytest.mark.parametrize("case", ["rect", "quad"])
def test_inside_matches_the_closed_form_footprint(case):
    rng = np.random.default_rng(4)
    if case == "rect":
        d = Design("rect", [_rect_patch()])
        poly = np.array([(0, 0), (30, 0), (30, 60), (0, 60)], float)
    else:
        d, poly = _quad_design()
    hf = HeightField(d)
    lo, hi = poly.min(0) - 2, poly.max(0) + 2
    P = np.vstack([rng.uniform(lo, hi, (40000, 2)), _near_edges(poly, rng, 20000, 0.05)])
    ref = _in_convex(P, poly)
    e = np.roll(poly, -1, 0) - poly
    away = np.min([np.abs(e[k, 0] * (P[:, 1] - poly[k, 1]) - e[k, 1] * (P[:, 0] - poly[k, 0]))
                   / np.linalg.norm(e[k]) for k in range(len(poly))], axis=0)
    got = hf.inside(P[:, 0], P[:, 1])
    ok = away > 1e-5    # the closed form (the query itself may err within ~1e-6 mm of an edge)
    assert np.array_equal(got[ok], ref[ok]), np.count_nonzero(got[ok] != ref[ok])
    assert np.array_equal(got, hf.query(P[:, 0], P[:, 1]).inside)
    st = hf._footprint.lookup(P[:, 0], P[:, 1])
    # most points are answered by the raster, inside and outside; near the edge the query
    assert np.mean(st[:40000] >= 0) > 0.9 and np.any(st == 1) and np.any(st == 0)
    # within a thousandth of a cell of an edge: the query; a few cells off it: the raster too
    g = hf._footprint.g
    assert np.all(st[away < 1e-3 * g] < 0) and np.sum(away < 1e-3 * g) > 100
    few = (away > 3 * g) & (away < 6 * g)
    assert np.mean(st[few] >= 0) > 0.5 and np.sum(few) > 100


def test_inside_on_a_trimmed_step_part_matches_ocp():
    pytest.importorskip("OCP", reason="needs the dexelmill[cad] extra (cadquery-ocp-novtk)")
    import tempfile
    from pathlib import Path

    from cam.design.design_io import load_design
    from cam.design.heightfield import make_height_field
    from cam.design.step import write_shape
    from test_cad_step import box_part, ray_reference

    shape = box_part()
    p = Path(tempfile.mkdtemp()) / "box.step"
    write_shape(shape, p)
    hf = make_height_field(load_design(p))
    rng = np.random.default_rng(9)
    g = None
    x = rng.uniform(-3, 103, 2500)
    y = rng.uniform(-3, 63, 2500)
    got = hf.inside(x, y)
    g = hf._footprint.g
    # points a few raster cells from the hole's rim (r 6 at (25, 30)) and the pocket's walls
    a = rng.uniform(0, 2 * np.pi, 1000)
    r = 6 + rng.choice([-1, 1], 1000) * rng.uniform(2, 6, 1000) * g
    xh, yh = 25 + r * np.cos(a), 30 + r * np.sin(a)
    xs = np.concatenate([x, xh])
    ys = np.concatenate([y, yh])
    got = np.concatenate([got, hf.inside(xh, yh)])
    zr, _ = ray_reference(shape, xs, ys, 100.0)
    # OCP's ray meets the part's top or the pocket's floor: the footprint (the walls are not
    # met by a vertical ray; no point lies on them)
    ref = np.isfinite(zr)
    assert np.array_equal(got, ref), np.count_nonzero(got != ref)
    st = hf._footprint.lookup(xs, ys)
    in_hole = np.hypot(xs - 25, ys - 30) < 6
    assert np.all(~got[in_hole]) and np.mean(st[in_hole] == 0) > 0.5   # the raster knows the hole
    assert np.mean(st[:2500] >= 0) > 0.8 and np.any(st == 1)


def test_crossings_by_bisection_on_a_disk():
    from sim.analysis import inpart

    def disk(x, y):
        return np.hypot(x - 0.1, y + 0.2) <= 2.0

    dx, x0, y0 = 0.004, -3.0013, -2.9987
    e, a = inpart.footprint_crossings(disk, (-1.9, -2.2, 2.1, 1.8), x0, y0, dx)
    assert inpart._round_bits(len(e)) == 1            # thousands of crossings: bisection
    r = np.hypot(e[:, 0] - 0.1, e[:, 1] + 0.2)
    assert np.all(r <= 2.0) and np.all(r >= 2.0 - dx / 2 ** inpart.EDGE_BISECT * 1.01)
    assert np.all(disk(a[:, 0], a[:, 1]))
    assert np.all(np.linalg.norm(a - e, axis=1) <= dx * (1 + 1e-9))
    xs = x0 + dx * np.arange(2000)
    ys = y0 + dx * np.arange(2000)
    count = 2 * np.sum(np.abs(xs - 0.1) < 2) + 2 * np.sum(np.abs(ys + 0.2) < 2)
    assert len(e) == count, (len(e), count)
