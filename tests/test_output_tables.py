"""The fast paths of the image and report.html tables give what the plain library calls give.

References written here from NumPy / SciPy directly: ``numpy.histogram`` of the selected
values (image histograms), ``scipy.ndimage.maximum_filter`` peaks (scallop table),
``scipy.ndimage.label`` + ``minimum_position`` (gouge table), a recursive JSON clean-up.
"""
from __future__ import annotations

import math
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from sim.analysis import deviation as DV
from sim.output import html as H
from sim.output import report as R


def _maps(rng):
    """Maps with NaN, +-inf, signed zeros, values on bin edges and a constant one."""
    out = []
    for k in range(6):
        a = rng.normal(0.0, 0.01, (90, 130))
        if k % 2:
            a = np.round(a, 4)                      # many ties and values on the edges
        a[rng.random(a.shape) < 0.1] = np.nan
        a[0, :5] = [np.inf, -np.inf, np.nan, 0.0, -0.0]
        where = rng.random(a.shape) < 0.7 if k < 3 else None
        if k == 5:
            a[:] = 0.002
        out.append((a, where))
    a = np.full((20, 30), np.nan)                    # nothing to count
    out.append((a, None))
    return out


def test_histogram_kernel_matches_numpy(monkeypatch):
    pytest.importorskip("taichi")
    monkeypatch.setattr(DV, "KERNEL_STATS_NODES", 0)   # the kernel path on small maps
    rng = np.random.default_rng(11)
    for a, where in _maps(rng):
        got = R._histogram(a, where)
        v = a[where] if where is not None else a
        v = v[np.isfinite(v)].ravel() * 1000.0
        if v.size == 0:
            assert got is None
            continue
        lo, hi = float(v.min()), float(v.max())
        if hi <= lo:
            hi = lo + 1e-3
        counts, edges = np.histogram(v, bins=R.HIST_BINS, range=(lo, hi))
        assert np.array_equal(got[0], counts) and got[0].dtype == counts.dtype
        assert np.array_equal(got[1], edges)


def _block_extreme_reference(a, s, where):
    """Per s x s block (whole blocks only): the non-NaN value of largest magnitude (the min
    when |min| > |max|, else the max), NaN for a block with none; values outside ``where``
    count as NaN."""
    ny, nx = a.shape
    out = np.full((ny // s, nx // s), np.nan)
    for p in range(ny // s):
        for q in range(nx // s):
            b = a[p * s:(p + 1) * s, q * s:(q + 1) * s]
            if where is not None:
                b = b[where[p * s:(p + 1) * s, q * s:(q + 1) * s]]
            b = b[~np.isnan(b)]
            if b.size:
                lo, hi = b.min(), b.max()
                out[p, q] = lo if abs(lo) > abs(hi) else hi
    return out


def test_image_reduction_and_histogram_in_one_pass(monkeypatch):
    """map_image_job's one-pass kernel (block extremes + histogram, the histogram's range
    given): numpy.histogram of the selected values and the block extremes by their
    definition, on maps with NaN, infinities, ties, a remainder of rows and columns."""
    pytest.importorskip("taichi")
    monkeypatch.setattr(DV, "KERNEL_STATS_NODES", 0)
    rng = np.random.default_rng(12)
    for k, (a, where) in enumerate(_maps(rng)):
        wb = where if k % 2 else None                 # the block mask and the histogram's differ
        wh = where if k != 1 else None
        v = a[wh] if wh is not None else a
        v = v[np.isfinite(v)].ravel()
        if v.size == 0:
            assert R._reduce_and_histogram(a, None, wb, wh, (0, None, None),
                                           max_nodes=37) is None
            continue
        got = R._reduce_and_histogram(a, None, wb, wh, (v.size, v.min(), v.max()),
                                      max_nodes=37)
        assert got is not None
        (red, m, s), (counts, edges) = got
        assert s == math.ceil(max(a.shape) / 37) and m is None
        np.testing.assert_array_equal(red, _block_extreme_reference(a, s, wb))
        lo, hi = float(v.min()) * 1000.0, float(v.max()) * 1000.0
        if hi <= lo:
            hi = lo + 1e-3
        ref_c, ref_e = np.histogram(v * 1000.0, bins=R.HIST_BINS, range=(lo, hi))
        assert np.array_equal(counts, ref_c) and np.array_equal(edges, ref_e)


def _peaks_reference(a, size, count):
    """scipy's maximum-filter peaks (positive, finite), highest first, C order in ties."""
    b = np.where(np.isfinite(a), a, -np.inf)
    peak = (b == ndimage.maximum_filter(b, size=size, mode="nearest")) & np.isfinite(b) & (b > 0)
    jj, ii = np.nonzero(peak)
    order = np.argsort(-b[jj, ii], kind="stable")[:count]
    return list(jj[order] * a.shape[1] + ii[order])


def test_scallop_peaks_match_maximum_filter():
    rng = np.random.default_rng(5)
    for t in range(30):
        ny, nx = (int(v) for v in rng.integers(5, 260, 2))
        a = rng.random((ny, nx))
        if t % 3 == 0:
            a = np.round(a, 1)                       # ties
        if t % 4 == 1:
            a[rng.random(a.shape) < 0.5] = np.nan
        if t % 5 == 2:
            a -= 0.7                                 # mostly not positive
        if t == 7:
            a[:] = np.nan
        size = int(rng.choice([3, 5, 21, 51, 201]))
        assert H._map_peaks(a, size, 40)[:40] == _peaks_reference(a, size, 40), t


def _gouge_rows_reference(res, grid, k, lines):
    """The table's rows from full-map labelling and scipy's minimum positions."""
    g = res.report["gouge"]
    rows = []
    w = g.get("worst")
    if w:
        rows.append({"x": w["x"], "y": w["y"], "z": w.get("z"), "value_um": w["depth_mm"] * 1e3,
                     "line": w.get("line"), "lines": [w["line"]], "exact": True})
    gm = res.gouges.mask
    if not gm.any():
        return rows
    lab, n = ndimage.label(gm)
    nd = np.where(gm, res.dev.normal, np.inf)
    idx = ndimage.minimum_position(nd, lab, index=np.arange(1, n + 1))
    dxa = grid["dx"] * k
    lw = -1
    if w:
        i, j = int(round((w["x"] - grid["x0"]) / dxa)), int(round((w["y"] - grid["y0"]) / dxa))
        if 0 <= j < lab.shape[0] and 0 <= i < lab.shape[1]:
            lw = lab[j, i] or -1
    for j, i in sorted(idx, key=lambda ji: nd[ji]):
        x, y = grid["x0"] + i * dxa, grid["y0"] + j * dxa
        if rows and math.hypot(x - rows[0]["x"], y - rows[0]["y"]) < 3 * dxa:
            continue
        if rows and w and lab[j, i] == lw:
            continue
        ln = int(lines[res.mv[j, i]]) if res.mv[j, i] >= 0 else None
        rows.append({"x": x, "y": y, "z": float(res.dev.design_z[j, i]),
                     "value_um": float(-res.dev.normal[j, i] * 1e3), "line": ln,
                     "lines": [ln] if ln else [], "exact": False})
        if len(rows) >= H.TABLE_ROWS:
            break
    return rows


def test_gouge_rows_match_labelled_minimum():
    rng = np.random.default_rng(8)
    lines = np.array([3, 4, 5, 6, 8])
    grid = {"x0": 1.0, "y0": 2.0, "dx": 0.1}
    for t in range(40):
        ny, nx = (int(v) for v in rng.integers(3, 150, 2))
        nd = rng.normal(0.0, 1.0, (ny, nx))         # no two depths equal
        gm = nd < rng.choice([-2.5, -1.5, -0.5, 5.0])
        if t % 3 == 0:
            gm[:] = False
            gm[rng.integers(0, ny, 4), rng.integers(0, nx, 4)] = True
        w = None
        if t % 2 and gm.any():
            fj, fi = np.nonzero(gm)
            q = int(rng.integers(0, fj.size))
            w = {"x": 1.0 + fi[q] * 0.1, "y": 2.0 + fj[q] * 0.1, "depth_mm": 3.0, "line": 7}
        mv = rng.integers(-1, 5, (ny, nx)).astype(np.int32)
        res = types.SimpleNamespace(report={"gouge": {"worst": w}}, mv=mv,
                                    gouges=types.SimpleNamespace(mask=gm),
                                    dev=types.SimpleNamespace(normal=nd,
                                                              design_z=rng.random((ny, nx))))
        got = H._gouge_rows(res, grid, 1, H._LinesAt(mv, lines))
        want = _gouge_rows_reference(res, grid, 1, lines)
        assert [(r["x"], r["y"], r["value_um"], r["line"]) for r in got] == \
            [(r["x"], r["y"], r["value_um"], r["line"]) for r in want], t


def _clean_reference(o):
    if isinstance(o, dict):
        return {str(k): _clean_reference(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean_reference(v) for v in o]
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, (np.floating, float)):
        return float(o) if math.isfinite(float(o)) else None
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return _clean_reference(o.tolist())
    return o


def test_clean_rows_as_the_recursive_clean_up():
    o = {"a": [1.5, None, float("nan"), float("inf"), -0.0], "b": [[1, 2, 3], ["x", None, True]],
         "c": [np.float64(2.0), np.int32(3), np.bool_(True), 4.0, None], 1: (1.0, 2.0),
         "d": np.array([[1.0, np.nan], [np.inf, 2.0]]), "e": [], "f": [[None, 1.0], [2, 3.5]],
         "g": [10 ** 400, 1.0]}
    got = R._clean(o)
    assert got == _clean_reference(o)
    assert [type(v) for v in got["c"]] == [float, int, bool, float, type(None)]


def test_open3d_viewer_deferred():
    pytest.importorskip("open3d")
    code = ("import sys; from cam.open3d_stub import install; install(); import open3d; "
            "a = 'dash' in sys.modules or 'plotly' in sys.modules; "
            "m = sys.modules['open3d.visualization.draw_plotly']; "
            "f = m.get_point_object; print(a, 'plotly' in sys.modules, callable(f))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split() == ["False", "True", "True"]


def test_library_loads_open3d_without_its_viewer():
    """A script that calls the library (no command-line tool: nothing installed the stand-in)
    gets open3d without plotly and Dash, and open3d's KD-tree answers as brute force does."""
    pytest.importorskip("open3d")
    code = ("import sys, numpy as np; from cam.design.nearest import NearestPoints; "
            "r = np.random.default_rng(4); p = r.random((500, 3)); q = r.random((50, 3)); "
            "d, j = NearestPoints(p).query(q); "
            "D = np.sqrt(((q[:, None, :] - p[None]) ** 2).sum(-1)); "
            "print('dash' in sys.modules, 'plotly' in sys.modules, "
            "bool((j == D.argmin(1)).all()), float(np.abs(d - D.min(1)).max()))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=str(Path(__file__).resolve().parents[1]))
    dash, plotly, same, err = out.stdout.split()
    assert (dash, plotly, same) == ("False", "False", "True")
    assert float(err) == 0.0


def test_reduced_gouge_mask_marks_the_blocks_with_a_gouge():
    rng = np.random.default_rng(2)
    for t in range(6):
        ny, nx = (int(v) for v in rng.integers(1201, 1900, 2))
        m = rng.random((ny, nx)) < rng.choice([1e-5, 1e-3, 0.3])
        if t == 3:
            m[:] = False
        s = max(1, int(np.ceil(max(ny, nx) / R.MAX_IMAGE_NODES)))
        my, mx = (ny // s) * s, (nx // s) * s
        want = m[:my, :mx].reshape(my // s, s, mx // s, s).any(axis=(1, 3))
        _, got, s_got = R._reduce(np.zeros((ny, nx)), m)
        assert s_got == s and np.array_equal(got, want), t


def test_report_colour_scale_is_matplotlibs_rdbu_r():
    """report.html's colours (computed without importing matplotlib) are those of the PNGs,
    matplotlib's ``colormaps["RdBu_r"]``: within 2e-5 of its continuous interpolation (a
    10^6-entry table), within 0.013 of its default 256-entry table, at the eleven ColorBrewer
    colours exactly; the plotly colour scales are built from them."""
    import matplotlib
    fine = matplotlib.colormaps["RdBu_r"].resampled(1_000_001)
    coarse = matplotlib.colormaps["RdBu_r"]
    ts = np.concatenate([np.linspace(0.0, 1.0, 2049), [0.5, 1.0, 1 - 1e-12, 1e-12]])
    for t in ts:
        got = np.array(H._rdbu_r(float(t)))
        assert np.abs(got - fine(float(t))[:3]).max() <= 2e-5, t
        assert np.abs(got - coarse(float(t))[:3]).max() <= 0.013, t
    brewer = matplotlib.colormaps["RdBu"].resampled(11)
    for k in range(11):
        assert np.abs(np.array(H._rdbu_r(1 - k / 10)) - brewer(k)[:3]).max() <= 1e-12, k
    def reference(vlim, lo=None, hi=None, n=11):
        lo_t = 0.0 if lo is None else max(0.0, 0.5 - 0.5 * lo / vlim)
        hi_t = 1.0 if hi is None else min(1.0, 0.5 + 0.5 * hi / vlim)
        ts = sorted(set([lo_t, hi_t, 0.5] + [lo_t + (hi_t - lo_t) * k / (n - 1)
                                              for k in range(n)]))
        out = [[0.0, H.GOUGE_COLOUR], [lo_t, H.GOUGE_COLOUR]] if lo_t > 0 else []
        out += [[t, "#%02x%02x%02x" % tuple(int(round(255 * x)) for x in fine(t)[:3])]
                for t in ts if lo_t <= t <= hi_t]
        return out + ([[hi_t, H.OVER_COLOUR], [1.0, H.OVER_COLOUR]] if hi_t < 1 else [])
    for args in ((12.3,), (5.0, 3.0, 4.0), (2.0, None, 1.5), (1.0, 0.25, None), (7.0, 9.0, 9.0)):
        got, want = H.diverging_scale(*args), reference(*args)
        assert [t for t, _ in got] == [t for t, _ in want], args
        for (_, a), (_, b) in zip(got, want):   # hex channels, within one unit of rounding
            assert max(abs(int(a[i:i + 2], 16) - int(b[i:i + 2], 16)) for i in (1, 3, 5)) <= 1, \
                (args, a, b)
