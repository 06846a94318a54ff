"""Vertical and normal deviation maps; gouge location and source line (issue 5)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from _cases import R_BALL, cylinder_design, flat_design, flat_passes, raster_program


def _hf(design):
    from cam.design.heightfield import HeightField
    return HeightField(design)


@pytest.mark.parametrize("convex", [True, False])
def test_normal_deviation_is_exact_distance(convex):
    """A height map that is the cylinder offset by d along its normal: normal deviation = d."""
    from sim.analysis.deviation import deviation_maps, deviation_stats
    rho = 20.0
    d_off = 0.03
    design = cylinder_design(rho, 20.0, convex)
    x0, y0, dx = 0.5, -6.0, 0.1
    xs = x0 + dx * np.arange(40)
    ys = y0 + dx * np.arange(121)
    Y = np.broadcast_to(ys[:, None], (ys.size, xs.size))
    if convex:   # axis at z = -rho
        z = np.sqrt((rho + d_off) ** 2 - Y ** 2) - rho
        zd = np.sqrt(rho ** 2 - Y ** 2) - rho
    else:        # axis at z = +rho; offset toward the axis
        z = rho - np.sqrt((rho - d_off) ** 2 - Y ** 2)
        zd = rho - np.sqrt(rho ** 2 - Y ** 2)
    m = deviation_maps(z, x0, y0, dx, design, _hf(design))
    ins = m.inside
    half = rho * math.sin(math.radians(20.0))
    assert ins[np.abs(Y) < half - 0.05].all() and not ins[np.abs(Y) > half + 0.05].any()
    assert np.nanmax(np.abs(m.normal[ins] - d_off)) < 1e-8
    assert np.nanmax(np.abs(m.vertical[ins] - (z - zd)[ins])) < 1e-8
    # vertical > normal on the slopes (the normal is tilted)
    assert m.vertical[ins].max() > d_off + 1e-4
    v, n = deviation_stats(m)
    assert abs(n["max_excess"] - d_off) < 1e-8 and n["max_gouge"] == 0.0


def test_dip_is_worst_gouge(tmp_path):
    """A 0.05 mm dip over 3 mm: worst gouge, depth ±2 µm, place and source line."""
    from sim.pipeline import run_full
    design = flat_design(0, 6, 0, 8)
    passes = flat_passes(-1.0, 9.0, 0.5)
    k_dip = passes.index((4.0, 0.0))
    extra = {k_dip: ["G1 X1.5", "G1 Z-0.04", "G1 X4.5 Z-0.05", "G1 Z0", "G1 X9"]}
    text, first = raster_program(passes, extra=extra)
    dip_line = first[k_dip] + 2      # the line "G1 X4.5 Z-0.05"
    assert text.splitlines()[dip_line - 1] == "G1 X4.5 Z-0.05"
    prog = tmp_path / "dip.nc"
    prog.write_text(text)
    res = run_full(str(prog), design, "ball:d=5", ((-2.5, -2.5, -1), (8.5, 10.5, 1)), None,
                   resolution=0.04, images=False, render=False, mesh=None)
    g = res.report["gouge"]
    w = g["worst"]
    assert abs(w["depth_mm"] - 0.05) < 2e-3
    assert abs(w["x"] - 4.5) <= 0.04 and abs(w["y"] - 4.0) <= 0.04
    assert w["line"] == dip_line
    assert g["cells"] > 100
    assert g["lines"][0] == dip_line
    # along the normal, exact between nodes: the tip's lowest point, 0.05 mm below the flat
    assert abs(w["depth_mm"] - 0.05) < 1e-6
    assert abs(res.report["normal_deviation_mm"]["max_gouge"] - w["depth_mm"]) < 1e-12
    # the vertical measure samples the nodes (on flat ground it measures the same thing)
    assert 0 <= w["depth_mm"] - res.report["deviation_mm"]["max_gouge"] < 2e-4
    # the dip runs about 3 mm along x (x = 1.5 .. 4.5 plus the ball's reach)
    xs = res.stock.x0 + res.stock.dx * np.nonzero(res.gouges.mask.any(axis=0))[0]
    assert 2.9 < xs.max() - xs.min() < 3.0 + 2 * math.sqrt(2 * R_BALL * 0.05) + 0.1


def test_gouge_lines_from_provenance():
    from sim.analysis.deviation import DeviationMaps, find_gouges
    dev = np.zeros((5, 6))
    dev[2, 3] = -0.02
    dev[1, 1] = -0.005
    mv = np.full((5, 6), 0, np.int32)
    mv[2, 3] = 2
    mv[1, 1] = 1
    moves = np.zeros(3, dtype=[("line", "i4"), ("kind", "i1")])
    moves["line"] = [10, 20, 30]
    maps = DeviationMaps(dev, dev, dev, np.ones_like(dev, bool), np.ones_like(dev))
    g = find_gouges(maps, mv, moves, 1.0, 2.0, 0.5, tolerance=0.001)
    assert g.cells == 2
    assert g.worst == {"x": 2.5, "y": 3.0, "depth_mm": 0.02, "line": 30, "move": 2,
                       "vertical_depth_mm": 0.02}
    assert g.lines == [30, 20]


def test_fast_path_matches_exact():
    """Fine grids: interpolated exact heights + local quadric == exact Newton (1e-7 mm)."""
    from sim.analysis.deviation import deviation_maps_fast
    design = cylinder_design(20.0, 14.0, True)
    hf = _hf(design)
    x0, y0, dx = 0.0, -5.2, 0.01
    ny, nx = 1041, 120
    ys = y0 + dx * np.arange(ny)
    zd = np.sqrt(400.0 - ys ** 2) - 20.0
    rng = np.random.default_rng(3)
    z = zd[:, None] + rng.uniform(-0.03, 0.05, (ny, nx))
    fast, info = deviation_maps_fast(z, x0, y0, dx, design, hf)
    assert fast is not None and info["method"] == "interpolated", info
    assert info["interpolated_nodes"] > 0.6 * ny * nx
    # exact reference on a sample of nodes
    from sim.analysis.deviation import signed_distance_points
    jj, ii = np.meshgrid(np.arange(0, ny, 7), np.arange(0, nx, 5), indexing="ij")
    d, zref = signed_distance_points(design, hf, x0 + ii * dx, y0 + jj * dx, z[jj, ii])
    ok = np.isfinite(zref)
    assert (np.isfinite(fast.vertical[jj, ii].ravel()) == ok).mean() > 0.999
    both = ok & np.isfinite(fast.vertical[jj, ii].ravel())
    assert np.max(np.abs(fast.design_z[jj, ii].ravel()[both] - zref[both])) < 1e-7
    assert np.max(np.abs(fast.normal[jj, ii].ravel()[both] - d[both])) < 1e-6


def test_kernel_stats_match_numpy():
    """Row-parallel kernel statistics (large maps) == the NumPy path: same extremes, sums to
    rounding; the scallop pass gives the same region, map, first maximum and sums."""
    from sim.analysis.deviation import DeviationMaps, _stats, deviation_stats
    from sim.analysis.scallop import analyse_scallop
    rng = np.random.default_rng(5)
    ny, nx = 61, 77
    v = rng.normal(0.0, 0.01, (ny, nx))
    n = v * 0.9
    ins = rng.random((ny, nx)) > 0.02
    ins[:8, :9] = False
    v[~ins] = np.nan
    n[~ins] = np.nan
    n[3, 4] = np.nan            # inside, NaN normal: counts as 0 in the scallop region
    ins[3, 4] = True
    n[10, 10] = n[10, 20] = np.nanmax(n) + 0.01   # tie: the first in C order wins
    maps = DeviationMaps(v * 0, v, n, ins, v * 0 + 1)
    kv, kn = deviation_stats(maps, min_kernel_nodes=0)
    for k, ref in zip((kv, kn), (_stats(v), _stats(n))):
        assert k["max_excess"] == ref["max_excess"] and k["max_gouge"] == ref["max_gouge"]
        assert k["mean"] == pytest.approx(ref["mean"], rel=1e-12, abs=1e-18)
        assert k["rms"] == pytest.approx(ref["rms"], rel=1e-12)
    mv = np.repeat((np.arange(ny) // 9 % 4)[:, None], nx, axis=1).astype(np.int32)
    mv[40:45, 30:50] = -1
    moves = np.zeros(4, [("kind", "i1"), ("line", "i4")])
    moves["kind"] = [0, 1, 1, 2]
    for margin in (0.0, 0.02):
        a = analyse_scallop(maps, mv, moves, 0.0, 0.0, 0.01, None, None, None,
                            margin_mm=margin, crests=False, min_kernel_nodes=0)
        b = analyse_scallop(maps, mv, moves, 0.0, 0.0, 0.01, None, None, None,
                            margin_mm=margin, crests=False, min_kernel_nodes=10 ** 12)
        assert a.region.sum() > 500 and np.array_equal(a.region, b.region)
        assert np.array_equal(a.map, b.map, equal_nan=True)
        assert (a.max, a.max_xy, a.max_moves, a.p99) == (b.max, b.max_xy, b.max_moves, b.p99)
        assert a.mean == pytest.approx(b.mean, rel=1e-12)
        assert a.rms == pytest.approx(b.rms, rel=1e-12)
        assert a.to_json() == {**b.to_json(), "mean": a.mean, "rms": a.rms}


def test_kernel_image_reduction_matches_numpy(monkeypatch):
    """Block extremes for the images: the kernel (large maps) == the NumPy reduction."""
    import sim.analysis.deviation as D
    from sim.output.report import _reduce
    rng = np.random.default_rng(7)
    a = rng.normal(size=(1003, 1507))
    a[rng.random(a.shape) < 0.3] = np.nan
    a[:40, :40] = np.nan
    a[500:520, 700:730] = -5.0
    where = rng.random(a.shape) < 0.8
    for w in (None, where):
        monkeypatch.setattr(D, "KERNEL_STATS_NODES", 10 ** 12)
        ref, _, s = _reduce(a, None, 300, where=w)
        monkeypatch.setattr(D, "KERNEL_STATS_NODES", 0)
        got, _, s2 = _reduce(a, None, 300, where=w)
        assert s == s2 == 6 and np.isnan(ref).any()
        assert np.array_equal(ref, got, equal_nan=True)


def test_design_heights_index_as_the_map_z_minus_v():
    """The fast path's design heights (no map of their own): z - v at every kind of index,
    the whole map through numpy, array methods, NaN where v is, and a pickle round trip."""
    import pickle
    from sim.analysis.deviation import DesignHeights
    rng = np.random.default_rng(4)
    z = rng.uniform(-3.0, 1.0, (7, 9)).astype(np.float32)
    v = rng.normal(0.0, 0.01, (7, 9))
    v[2, 3] = np.nan
    ref = z.astype(np.float64) - v
    d = DesignHeights(z, v)
    assert d.shape == (7, 9) and d.ndim == 2 and d.size == 63 and len(d) == 7
    assert d[4, 5] == ref[4, 5] and np.isnan(d[2, 3])
    for key in (np.s_[1:5, ::2], (np.array([0, 6, 3]), np.array([8, 0, 3])), ref > -1.0):
        np.testing.assert_array_equal(d[key], ref[key])
    np.testing.assert_array_equal(np.asarray(d), ref)
    assert np.asarray(d).dtype == np.float64
    assert d.T.shape == (9, 7) and np.nanmax(d) == np.nanmax(ref)
    np.testing.assert_array_equal(np.asarray(pickle.loads(pickle.dumps(d))), ref)
