"""render.png (sim.output.render): block reduction, a one-node gouge in a large map, the
no-design picture, and the failure contract (issue 15)."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from sim.output import render as R


@pytest.mark.parametrize("s", [2, 5, 7])
@pytest.mark.parametrize("with_nan", [False, True])
def test_block_stats_match_nanmean_nanmin(s, with_nan):
    rng = np.random.default_rng(s)
    a = rng.random((37, 53))
    if with_nan:
        a[rng.random(a.shape) < 0.3] = np.nan
        a[:8, :8] = np.nan
    mean, lo = R._block_stats(a, s)
    assert mean.shape == lo.shape == (-(-37 // s), -(-53 // s))
    for j in range(mean.shape[0]):
        for i in range(mean.shape[1]):
            blk = a[j * s:(j + 1) * s, i * s:(i + 1) * s]
            if np.isfinite(blk).any():
                assert mean[j, i] == pytest.approx(np.nanmean(blk))
                assert lo[j, i] == pytest.approx(np.nanmin(blk))
            else:
                assert np.isnan(mean[j, i]) and np.isnan(lo[j, i])


def _img(path):
    import matplotlib.image as mpimg
    return mpimg.imread(path)[..., :3]


def test_one_node_gouge_in_a_large_map_shows(tmp_path):
    """3000 x 2000 nodes reduced to the picture: a gouge one node wide is still magenta (the
    block's deepest node decides) and ringed; the rest is coloured red/blue by the deviation;
    the view is cropped to the design's footprint."""
    ny, nx, dx = 2000, 3000, 0.01
    y, x = np.mgrid[0:ny, 0:nx] * dx
    z = 0.2 * np.sin(x / 3) * np.cos(y / 4)
    dev = 0.0015 * np.sin(x * 2)                      # ±1.5 µm, within the tolerance
    dev[:, :300] = np.nan                             # outside the design
    dev[1234, 2345] = -0.05                           # one node, 50 µm deep
    job = R.render_job(tmp_path / "r.png", z, 0.0, 0.0, dx, deviation=dev, gouge_mm=0.002)
    assert job["s"] > 1 and max(job["z"].shape) <= R.RENDER_MAP_PX
    assert job["x0"] == pytest.approx(300 * dx)       # cropped to the footprint
    R.draw_render_png(job)
    rgb = _img(tmp_path / "r.png")
    magenta = (rgb[..., 0] > 0.85) & (rgb[..., 2] > 0.85) & (rgb[..., 1] < 0.3)
    assert 20 < magenta.sum() < 2000                  # the pixel and its ring, nothing else
    assert (rgb[..., 0] > rgb[..., 2] + 0.2).sum() > 2000
    assert (rgb[..., 2] > rgb[..., 0] + 0.2).sum() > 2000


def test_without_design_coloured_by_height(tmp_path):
    y, x = np.mgrid[0:300, 0:400] * 0.1
    z = -np.hypot(x - 20, y - 15) / 10
    R.draw_render_png(R.render_job(tmp_path / "h.png", z, 0.0, 0.0, 0.1))
    rgb = _img(tmp_path / "h.png")
    assert 400 <= rgb.shape[1] <= 1200 and 350 <= rgb.shape[0] <= 1200
    assert len(np.unique((rgb * 255).astype(np.uint8).reshape(-1, 3), axis=0)) > 200


def test_failures_warn_and_return_false(tmp_path):
    z = np.zeros((10, 10))
    bad = R.RenderThread(tmp_path / "x.png", z, 0, 0, 0.1, deviation=np.zeros((3, 3)))
    with warnings.catch_warnings(record=True) as wl:
        warnings.simplefilter("always")
        assert bad.wait() is False
    assert any("render skipped" in str(w.message) for w in wl)
    (tmp_path / "a_file").write_text("")
    with warnings.catch_warnings(record=True) as wl:   # the child process fails to write
        warnings.simplefilter("always")
        assert R.render_surface(tmp_path / "a_file" / "x.png", z, 0, 0, 0.1) is False
    assert any("render skipped" in str(w.message) for w in wl)
    assert R.render_surface(tmp_path / "ok.png", z + np.arange(10) * 0.01, 0, 0, 0.1)
    assert (tmp_path / "ok.png").stat().st_size > 1000


def _blue(rgb):
    return (rgb[..., 2] > rgb[..., 0] + 0.2) & (rgb[..., 2] > 0.3)


@pytest.mark.parametrize("tall", [False, True])
def test_a_wall_hides_the_floor_behind_it(tmp_path, tall):
    """A floor (z = 0) with a wall H high across the part's middle, seen from above at the
    elevation el: from either side, the floor within H / tan(el) behind the wall is hidden
    (first principles: the line of sight over the wall's top falls at that slope).  Blue bands
    of depth D = 0.8 H / tan(el) on both sides of the wall: exactly one shows, D sin(el) tall
    on the screen (a parallel projection: px per mm from the part's width across)."""
    import math
    dx, H = 0.05, 4.0
    n_long, n_short = 1200, 600          # 60 x 30 mm (or 30 x 60 mm)
    el = math.radians(R.VIEW_ELEVATION)
    D = 0.8 * H / math.tan(el)
    t = (np.arange(n_short) - n_short / 2) * dx          # across the wall, mm
    wall = np.abs(t) < 0.5
    band = (np.abs(t) >= 0.5) & (np.abs(t) < 0.5 + D)
    z1 = np.where(wall, H, 0.0)
    d1 = np.where(band, -0.004, 0.004)
    z = np.repeat(z1[:, None], n_long, axis=1)          # rows along y: wall along x
    dev = np.repeat(d1[:, None], n_long, axis=1)
    if tall:                                            # the wall along y
        z, dev = z.T.copy(), dev.T.copy()
    job = R.render_job(tmp_path / "w.png", z, 0.0, 0.0, dx, deviation=dev)
    job["offset"] = 0.0                                 # straight across the wall
    R.draw_render_png(job)
    rgb = _img(tmp_path / "w.png")
    part = (rgb.min(axis=2) < 0.97) & (rgb.max(axis=2) > 0.3)
    rows = np.flatnonzero(part[:, :int(0.8 * rgb.shape[1])].sum(axis=1) > 200)
    cols = np.flatnonzero(part[rows[0]:rows[-1]].any(axis=0))
    # the part's width across the picture: the longer side, 60 mm
    px_mm = (np.percentile(cols, 99) - np.percentile(cols, 1)) / (n_long * dx)
    mid = int(np.percentile(cols, 40))                 # a column through the map
    tall_px = np.flatnonzero(_blue(rgb)[:, mid]).size
    expect = D * math.sin(el) * px_mm
    assert 0.75 * expect < tall_px < 1.3 * expect, (tall_px, expect)
