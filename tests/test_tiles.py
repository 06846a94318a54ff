"""Tiled sweeps (issue 14): heights, provenance, rapid collisions and reports bit for bit those
of the untiled sweep, for tile sizes 1 x N, 7 x 7, 64, 512 and auto, tiles smaller than the
tool, ball / flat / bull-nose and tool changes; heightmap.zarr and --initial from it.

The reference is the untiled sweep of the same program on the same grid (itself checked
against the NumPy closed forms in test_sweep.py); the tile index is checked against a brute
force distance test written here."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from conftest import SHARED
from cam.tools import Cutter
from sim.gcode import parse_string
from sim.simulation import simulate
from sim.stock import Stock
from sim.tiled import simulate_tiled
from sim.tiles import SegmentIndex, tile_grid

TIGER = SHARED / "data" / "gcode" / "tiger.nc"


def _random_program(seed, n=60):
    """Random G0/G1/G2/G3 moves over a 12 x 10 mm block with a tool change (T1 -> T2)."""
    rng = np.random.default_rng(seed)
    lines = ["G21 G90 G17", "T1 M6", "G0 Z3", "G0 X1 Y1"]
    cx, cy = 1.0, 1.0
    for k in range(n):
        if k == n // 2:
            lines += ["G0 Z3", "T2 M6", "G0 Z3"]
        x, y = rng.uniform(0, 12), rng.uniform(0, 10)
        z = rng.uniform(-1.5, 0.3)
        kind = rng.choice(["G0", "G1", "G1", "G2", "G3", "G1X"])
        if kind == "G1X":      # an x-aligned pass (the kernel's per-row closed forms)
            lines.append(f"G1 X{x:.4f} Z{z:.4f} F800")
            cx = float(f"{x:.4f}")
            continue
        elif kind in ("G2", "G3"):
            r = max(0.5 * math.hypot(x - cx, y - cy) * rng.uniform(1.05, 2.0), 0.5)
            lines.append(f"{kind} X{x:.4f} Y{y:.4f} Z{z:.4f} R{r:.4f} F800")
        else:
            lines.append(f"{kind} X{x:.4f} Y{y:.4f} Z{z:.4f} F800")
        cx, cy = float(f"{x:.4f}"), float(f"{y:.4f}")
    lines.append("M2")
    return parse_string("\n".join(lines) + "\n").moves


def _untiled(moves, tools, box, dx, dtype=np.float64):
    st = Stock.box(*box, dx, dtype=dtype)
    res = simulate(moves, tools, st, progress=False)
    return st, res


def _tiled(moves, tools, box, dx, tile, dtype=np.float64, **kw):
    st0 = Stock.box(*box, dx)
    g = tile_grid(st0.x0, st0.y0, st0.dx, st0.nx, st0.ny, tile)
    return simulate_tiled(moves, tools, g, top=box[5], bottom=box[2], dtype=dtype, **kw)


TOOLSETS = {
    "ball+flat": {1: Cutter(3.0, 1.5), 2: Cutter(2.0, 0.0)},
    "bull+ball": {1: Cutter(4.0, 0.5), 2: Cutter(1.6, 0.8)},
}


@pytest.mark.parametrize("tools", sorted(TOOLSETS))
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_random_programs_bit_identical(tools, dtype):
    cutters = TOOLSETS[tools]
    box = (-0.37, -0.21, -2.0, 12.4, 10.3, 0.0)
    dx = 0.13
    for seed in (1,):
        moves = _random_program(seed)
        st, res = _untiled(moves, cutters, box, dx, dtype)
        assert res.collisions, "the random program has rapids through the stock"
        # 1 x N rows, 7 x 7 (smaller than every tool), a column strip, 64, 512 (one tile)
        for tile in [(1, st.nx), (7, 7), (st.ny, 5), 64, 512]:
            tr = _tiled(moves, cutters, box, dx, tile, dtype)
            t = tr.sim.stock
            assert t.z.dtype == st.z.dtype
            assert np.array_equal(t.z, st.z), (seed, tile)
            assert np.array_equal(t.move, st.move), (seed, tile)
            assert tr.sim.collisions == res.collisions, (seed, tile)
            assert tr.info["count"] == math.ceil(st.ny / min(tile if isinstance(tile, int)
                                                             else tile[0], st.ny)) * \
                math.ceil(st.nx / min(tile if isinstance(tile, int) else tile[1], st.nx))


def test_segment_index_against_brute_force():
    """Every (segment, tile) pair whose xy distance is within the reach is indexed, in
    program order, and pairs farther than the reach plus a node are not."""
    rng = np.random.default_rng(5)
    n = 400
    segs = rng.uniform(-2, 14, (n, 2, 3))
    segs[::7, 1, :2] = segs[::7, 0, :2]                # vertical plunges
    R = rng.uniform(0.2, 3.0, n)
    g = tile_grid(0.0, 0.0, 0.1, 121, 97, (13, 17))
    idx = SegmentIndex(g, segs, R)
    # brute force: dense sampling of each segment against each tile's rectangle
    t = np.linspace(0, 1, 801)
    for a, b in g.tiles():
        j0, j1, i0, i1 = g.bounds(a, b)
        lo = np.array([i0 * g.dx, j0 * g.dx])
        hi = np.array([(i1 - 1) * g.dx, (j1 - 1) * g.dx])
        got = idx.segments(a, b)
        assert np.all(np.diff(got) > 0)
        for s in range(n):
            p = segs[s, 0, :2] + t[:, None] * (segs[s, 1, :2] - segs[s, 0, :2])
            d = np.hypot(*np.maximum(np.maximum(lo - p, p - hi), 0).T).min()
            if d <= R[s] * 0.999:
                assert s in got, (a, b, s, d, R[s])
            elif d > R[s] + g.dx:
                assert s not in got, (a, b, s, d, R[s])


@pytest.fixture(scope="module")
def tiger():
    from sim.gcode import parse_file
    return parse_file(str(TIGER)).moves


def test_tiger_005_bit_identical(tiger, tmp_path):
    """tiger.nc (67,424 moves, flat d = 2.5) at 0.05 mm: 1,883 x 1,821 nodes."""
    tool = Cutter(2.5, 0.0)
    from sim.pipeline import auto_box
    lo, hi = auto_box(tiger, None, 1.25)
    box = (*lo, *hi)
    st, res = _untiled(tiger, tool, box, 0.05)
    assert st.nx * st.ny > 3_000_000
    for tile, out in [(512, tmp_path / "t512.zarr")]:
        tr = _tiled(tiger, tool, box, 0.05, tile, out=None if out is None else str(out))
        if out is None:
            z, mv = tr.sim.stock.z, tr.sim.stock.move
        else:
            import zarr
            grp = zarr.open_group(str(out), mode="r")
            assert grp["z"].chunks == (512, 512) and grp["move"].chunks == (512, 512)
            assert grp.attrs["x0"] == st.x0 and grp.attrs["dx"] == 0.05
            assert grp.attrs["complete"] is True
            z, mv = grp["z"][...], grp["move"][...]
        assert np.array_equal(z, st.z), tile
        assert np.array_equal(mv, st.move), tile
        assert tr.sim.collisions == res.collisions


def _report_core(rep):
    """The report without timings, files, tiles and the host's figures."""
    drop = {"timing_s", "cpu_s", "files", "tiles", "simulation", "html", "mesh"}
    out = {k: v for k, v in rep.items() if k not in drop}
    if "analysis" in out:
        out["analysis"] = {k: v for k, v in out["analysis"].items() if k != "timing_s"}
    return out


def test_cli_tile_auto_and_design_reports_identical(tmp_path, monkeypatch):
    """simulate --tile 64 and (API) 7 x 7 with a design, --tile auto with a small --memory
    without: the maps and every reported maximum, location and line equal the untiled
    run's."""
    from _cases import flat_design, flat_passes, raster_program
    from cam.design.design_io import save_design
    from sim.cli import main
    design = tmp_path / "flat.json"
    save_design(flat_design(0, 6, 0, 8), design)
    passes = flat_passes(-1.0, 9.0, 0.8)
    k = len(passes) // 2
    text, first = raster_program(passes, extra={k: ["G1 X2", "G1 Z-0.03", "G1 X3", "G1 Z0",
                                                    "G1 X9"]})
    prog = tmp_path / "prog.nc"
    prog.write_text(text)
    common = ["--design", str(design), "--tool", "ball:d=5", "--resolution", "0.05",
              "--no-render", "--mesh", "none", "--no-images"]
    assert main(["simulate", str(prog), *common, "--out", str(tmp_path / "u")]) == 0
    from sim import tiled_analysis as TA
    monkeypatch.setattr(TA, "ANALYSIS_TILE", 1)    # analysed by sweep tile: 20 seams
    assert main(["simulate", str(prog), *common, "--out", str(tmp_path / "t"), "--tile",
                 "64"]) == 0
    ru = json.loads((tmp_path / "u" / "report.json").read_text())
    rt = json.loads((tmp_path / "t" / "report.json").read_text())
    assert rt["tiles"]["tile"] == [64, 64] and rt["tiles"]["count"] == 5 * 4
    # clamped_nodes too: the nodes exactly on the footprint edge x = 6 get the same foot in a
    # window as in the whole map (test_node_answer_independent_of_its_batch)
    assert ru["analysis"]["clamped_nodes"] > 0
    _assert_same_report(rt, ru, "--tile 64")
    # 7 x 7 tiles (1,184 of them, smaller than the tool), in memory through the API
    import sim
    r7 = sim.simulate(str(prog), "ball:d=5", design=str(design), resolution=0.05, tile=7)
    r1 = sim.simulate(str(prog), "ball:d=5", design=str(design), resolution=0.05)
    assert r7.report["tiles"]["count"] == 32 * 38
    assert _report_core(r7.report) == _report_core(r1.report)
    assert _report_core(r1.report)["gouge"] == _report_core(ru)["gouge"]
    assert np.array_equal(r7.stock.z, r1.stock.z) and np.array_equal(r7.stock.move,
                                                                      r1.stock.move)
    assert ru["gouge"]["worst"]["line"] in (first[k] + 1, first[k] + 2)   # the plunge, its pass
    hu = np.load(tmp_path / "u" / "heightmap.npz")
    st = Stock.load(tmp_path / "t" / "heightmap.zarr")
    assert np.array_equal(st.z, hu["z"]) and np.array_equal(st.move, hu["move"])
    # --tile auto: a 0.01 GB budget tiles this 0.5 M-node job; no design
    assert main(["simulate", str(prog), "--tool", "ball:d=5", "--resolution", "0.02",
                 "--mesh", "none", "--no-render", "--out", str(tmp_path / "a"), "--tile",
                 "auto", "--memory", "0.01"]) == 0
    assert main(["simulate", str(prog), "--tool", "ball:d=5", "--resolution", "0.02",
                 "--mesh", "none", "--no-render", "--out", str(tmp_path / "a0")]) == 0
    ra = json.loads((tmp_path / "a" / "report.json").read_text())
    assert ra["tiles"]["count"] > 1
    a = Stock.load(tmp_path / "a" / "heightmap.zarr")
    a0 = np.load(tmp_path / "a0" / "heightmap.npz")
    assert np.array_equal(a.z, a0["z"]) and np.array_equal(a.move, a0["move"])
    assert not (tmp_path / "a" / "heightmap.npz").exists()
    # --initial from the zarr: a second pass over it, tiled and untiled, agree
    # (and from the npz, tiled: the npz goes into the store by tile)
    for d, extra, init in (("i1", [], "a/heightmap.zarr"), ("i2", ["--tile", "50"],
                                                             "a/heightmap.zarr"),
                           ("i3", ["--tile", "64x40"], "a0/heightmap.npz")):
        assert main(["simulate", str(prog), "--tool", "flat:d=1", "--mesh", "none",
                     "--no-render", "--initial", str(tmp_path / init),
                     "--out", str(tmp_path / d), *extra]) == 0
    i1 = np.load(tmp_path / "i1" / "heightmap.npz")
    for d in ("i2", "i3"):
        i2 = Stock.load(tmp_path / d / "heightmap.zarr")
        assert np.array_equal(i2.z, i1["z"]) and np.array_equal(i2.move, i1["move"]), d
    assert (i1["z"] <= a0["z"]).all() and (i1["z"] < a0["z"]).any()


def test_strided_analysis_reads_the_store_not_the_map(tmp_path):
    """A design job above ``analysis_nodes`` is analysed on every k-th node with full-grid
    windows around the worst gouge and excess: the tiled job serves those from heightmap.zarr
    (the map is never whole in memory) and its report equals the untiled one."""
    import sim
    from _cases import flat_design, flat_passes, raster_program
    from cam.design.design_io import save_design
    from sim.tiling import LazyStock
    design = tmp_path / "flat.json"
    save_design(flat_design(0, 6, 0, 8), design)
    passes = flat_passes(-1.0, 9.0, 0.7)
    text, first = raster_program(passes, extra={5: ["G1 X4.3", "G1 Z-0.02", "G1 X4.6",
                                                    "G1 Z0", "G1 X9"]})
    prog = tmp_path / "prog.nc"
    prog.write_text(text)
    kw = dict(design=str(design), resolution=0.04, analysis_nodes=20_000, mesh="ply",
              render=True, images=True)
    u = sim.simulate(str(prog), "ball:d=5", out_dir=str(tmp_path / "u"), **kw)
    t = sim.simulate(str(prog), "ball:d=5", out_dir=str(tmp_path / "t"), tile=(37, 53), **kw)
    assert isinstance(t.stock, LazyStock)
    assert u.report["analysis"]["stride"] > 1
    assert _report_core(t.report) == _report_core(u.report)
    assert t.report["gouge"]["worst"]["line"] in (first[5] + 1, first[5] + 2)
    for f in ("deviation.png", "scallop.png", "render.png", "machined.ply", "report.html"):
        assert (tmp_path / "t" / f).stat().st_size > 0, f


# ------------------------------------------------------------ the analysis tile by tile

_DIAGNOSTICS = {"exact_evaluations", "design_heights"}


def _assert_same_report(rt, ru, ctx="", also=()):
    """Tiled report == untiled report: every key and value, maxima and their locations
    bit for bit; means and rms to rounding (sums over tiles); the exact step's evaluation
    count and the fast path's per-window diagnostics aside (they count work, not results),
    and the ``also`` keys of the analysis section."""
    skip = _DIAGNOSTICS | set(also)

    def walk(a, b, path):
        if isinstance(a, dict):
            assert isinstance(b, dict) and set(a) == set(b), (ctx, path, set(a) ^ set(b))
            for k in a:
                if k in skip and path.endswith("analysis"):
                    continue
                walk(a[k], b[k], f"{path}/{k}")
        elif isinstance(a, list):
            assert isinstance(b, list) and len(a) == len(b), (ctx, path, a, b)
            for n, (x, y) in enumerate(zip(a, b)):
                walk(x, y, f"{path}[{n}]")
        elif path.rsplit("/", 1)[-1] in ("mean", "rms") and isinstance(a, float):
            assert b == pytest.approx(a, rel=1e-12, abs=1e-18), (ctx, path, a, b)
        else:
            assert a == b, (ctx, path, a, b)
    walk(_report_core(ru), _report_core(rt), "")


def _cylinder_job(tmp_path, x1=4.0, half=40.0, rho=8.0):
    """A convex cylinder (radius ``rho`` mm, walls to ``half`` degrees: a steep edge band),
    ball d = 2 passes 0.7 mm apart with one gouging plunge (crests and the gouge cross tile
    seams)."""
    from _cases import cylinder_design, cylinder_passes, raster_program
    from cam.design.design_io import save_design
    design = tmp_path / "cyl.json"
    save_design(cylinder_design(rho, half, True, 0.0, x1), design)
    passes = cylinder_passes(rho, 0.7, half, True, R=1.0)
    k = len(passes) // 2 + 1
    y, z = passes[k]
    text, first = raster_program(passes, x_start=-0.6, x_end=x1 + 0.6, extra={
        k: [f"G1 X{0.4 * x1:.3f}", f"G1 Z{z - 0.012:.4f}", f"G1 X{0.45 * x1:.3f}",
            f"G1 Z{z:.4f}", f"G1 X{x1 + 0.6:.3f}"]})
    prog = tmp_path / "cyl.nc"
    prog.write_text(text)
    return prog, design, first[k]


def test_tiled_analysis_equals_untiled(tmp_path, monkeypatch):
    """The design analysis run tile by tile with halos (sim.tiled_analysis): 1 x N rows,
    7 x 7 and 3 x 3 tiles (smaller than the 4-node halo), a column strip give the untiled
    report (exact deviation path; with and without a scallop margin, whose 5-node halo is
    larger than 4 x 9 tiles), analysis tiles = sweep tiles; and analysis tiles grouping
    several sweep tiles of 7 x 7 (ANALYSIS_TILE 20: up to 21 x 21 nodes), reduced by the
    row-parallel kernels as large tiles are."""
    import sim
    from sim import tiled_analysis as TA
    monkeypatch.setattr(TA, "ANALYSIS_TILE", 1)
    prog, design, line = _cylinder_job(tmp_path, x1=1.0, half=35.0, rho=3.0)
    kw = dict(design=str(design), resolution=0.1, mesh=None, render=False, images=False,
              html=False)
    u = sim.simulate(str(prog), "ball:d=2", out_dir=str(tmp_path / "u"), **kw)
    ru = u.report
    assert ru["analysis"]["stride"] == 1 and ru["gouge"]["cells"] > 0
    assert ru["gouge"]["worst"]["line"] in (line + 1, line + 2)
    assert ru["scallop_mm"]["crest_points"] > 0 and ru["analysis"]["clamped_nodes"] > 0
    ny, nx = ru["grid"]["ny"], ru["grid"]["nx"]
    for tile in [(1, nx), (7, 7), (3, 3), (ny, 11)]:
        t = sim.simulate(str(prog), "ball:d=2", out_dir=str(tmp_path / "t"), tile=tile, **kw)
        assert t.report["tiles"]["count"] > 1
        _assert_same_report(t.report, ru, tile)
        assert t.report["scallop_mm"]["max_at"] == ru["scallop_mm"]["max_at"]
        assert t.report["gouge"]["worst"] == ru["gouge"]["worst"]
    monkeypatch.setattr(TA, "ANALYSIS_TILE", 20)
    ag = TA.analysis_grid(tile_grid(0.0, 0.0, 0.1, nx, ny, 7))
    assert ag.ty % 7 == 0 and ag.tx % 7 == 0 and ag.ty * ag.tx > 49 and ag.count > 1
    from sim.analysis import deviation
    monkeypatch.setattr(deviation, "KERNEL_STATS_NODES", 0)   # the tiles' kernel reductions
    t = sim.simulate(str(prog), "ball:d=2", out_dir=str(tmp_path / "tg"), tile=7, **kw)
    _assert_same_report(t.report, ru, "grouped")
    monkeypatch.undo()
    monkeypatch.setattr(TA, "ANALYSIS_TILE", 1)
    # a scallop margin: the region is eroded by a distance transform (its own halo)
    kw["margin"] = 0.3
    u = sim.simulate(str(prog), "ball:d=2", out_dir=str(tmp_path / "um"), **kw)
    t = sim.simulate(str(prog), "ball:d=2", out_dir=str(tmp_path / "tm"), tile=(4, 9), **kw)
    assert u.report["scallop_mm"]["region_nodes"] < ru["scallop_mm"]["region_nodes"]
    _assert_same_report(t.report, u.report, "margin")


def test_pyramid_levels_per_tile(tmp_path):
    """heightmap.zarr's pyramid (every 2^L-th node, L = 1.. down to at most preview_nodes
    nodes) written by the tiles as they complete, chunked by tile where the step divides the
    tile and assembled from the tiles' parts otherwise, equals the untiled map's every
    2^L-th node; the preview and LazyMap's strided reads come from it."""
    import zarr
    from sim.tiling import LazyMap
    cutters = TOOLSETS["ball+flat"]
    box = (-0.37, -0.21, -2.0, 12.4, 10.3, 0.0)
    moves = _random_program(2, n=30)
    st, _ = _untiled(moves, cutters, box, 0.2)
    assert 64 * 100 > st.nx * st.ny > 16 * 100
    for tile in (64, (7, 7), (12, 20)):
        out = tmp_path / f"p{tile}.zarr"
        tr = _tiled(moves, cutters, box, 0.2, tile, out=str(out), preview_nodes=100)
        g = zarr.open_group(str(out), mode="r")
        levels = g.attrs["levels"]
        assert levels == [1, 2, 3]
        ms = g.attrs["multiscales"][0]
        assert [d["path"] for d in ms["datasets"]] == ["z", "pyramid/1/z", "pyramid/2/z",
                                                       "pyramid/3/z"]
        assert ms["datasets"][2]["coordinateTransformations"][0]["scale"] == [0.8, 0.8]
        for L in levels:
            s = 1 << L
            assert np.array_equal(g[f"pyramid/{L}/z"][...], st.z[::s, ::s]), (tile, L)
            assert np.array_equal(g[f"pyramid/{L}/move"][...], st.move[::s, ::s]), (tile, L)
        assert tr.step == 8 and g.attrs["preview_step"] == 8
        assert np.array_equal(tr.preview, st.z[::8, ::8])
        lm = LazyMap(str(out), "move", tr.grid)
        assert np.array_equal(lm[::4, ::4], st.move[::4, ::4])
        assert np.array_equal(lm[::3, ::3], st.move[::3, ::3])    # no such level: by tile


def test_fsspec_urls_out_and_initial(tmp_path):
    """--out as an fsspec URL: file:// (heightmap.zarr through zarr's fsspec store, the other
    outputs in that folder) and memory:// (in-process only: each process has its own; the
    small outputs are uploaded after the job); --initial from a URL; bit for bit the local
    runs' maps."""
    import fsspec
    from _cases import flat_passes, raster_program
    from sim.cli import main
    text, _ = raster_program(flat_passes(-1.0, 5.0, 0.8, z=-0.2), x_start=-1.0, x_end=6.0)
    prog = tmp_path / "p.nc"
    prog.write_text(text)
    common = ["--mesh", "none", "--no-render", "--resolution", "0.1"]
    url = "file://" + str(tmp_path / "url job")
    assert main(["simulate", str(prog), "--tool", "ball:d=3", *common, "--out", url,
                 "--tile", "32"]) == 0
    assert main(["simulate", str(prog), "--tool", "ball:d=3", *common, "--out",
                 str(tmp_path / "u")]) == 0
    t = Stock.load(url + "/heightmap.zarr")
    u = np.load(tmp_path / "u" / "heightmap.npz")
    assert np.array_equal(t.z, u["z"]) and np.array_equal(t.move, u["move"])
    assert json.loads((tmp_path / "url job" / "report.json").read_text())["tiles"]["count"] > 1
    mem = "memory://dexelmill-test-tiles/i"
    assert main(["simulate", str(prog), "--tool", "flat:d=1", *common[:3], "--initial",
                 url + "/heightmap.zarr", "--out", mem, "--tile", "40"]) == 0
    assert main(["simulate", str(prog), "--tool", "flat:d=1", *common[:3], "--initial",
                 str(tmp_path / "u" / "heightmap.npz"), "--out", str(tmp_path / "i0")]) == 0
    i = Stock.load(mem + "/heightmap.zarr")
    i0 = np.load(tmp_path / "i0" / "heightmap.npz")
    assert np.array_equal(i.z, i0["z"]) and np.array_equal(i.move, i0["move"])
    assert (i.z < t.z).any()
    fs = fsspec.filesystem("memory")
    rep = json.loads(fs.cat_file("/dexelmill-test-tiles/i/report.json"))
    assert rep["files"]["heightmap"] == "heightmap.zarr" and rep["tiles"]["count"] > 1
    fs.rm("/dexelmill-test-tiles", recursive=True)


def test_tiled_analysis_fast_path_equals_untiled(tmp_path, monkeypatch):
    """The fast deviation path (dx <= 0.02 mm: exact heights on a coarse lattice, cubic
    interpolation) on windows that start on the coarse lattice with an 8-coarse-step halo:
    the tiled report equals the untiled one."""
    import sim
    from sim import tiled_analysis as TA
    monkeypatch.setattr(TA, "ANALYSIS_TILE", 1)
    prog, design, line = _cylinder_job(tmp_path, x1=0.5, half=25.0, rho=3.0)
    kw = dict(design=str(design), resolution=0.02, mesh=None, render=False, images=False,
              html=False)
    u = sim.simulate(str(prog), "ball:d=2", out_dir=str(tmp_path / "u"), **kw)
    assert u.report["analysis"]["design_heights"]["method"] == "interpolated"
    assert u.report["gouge"]["worst"]["line"] in (line + 1, line + 2)
    t = sim.simulate(str(prog), "ball:d=2", out_dir=str(tmp_path / "t"), tile=(40, 56), **kw)
    assert t.report["tiles"]["count"] > 6
    assert t.report["analysis"]["design_heights"]["method"] == "interpolated"
    _assert_same_report(t.report, u.report, "fast")
    # crests every 2nd edge plus the hot nodes' (top 0.1 %): from the tiles' candidate
    # lists, or (ties at the percentile) from the windows' normal maps computed again
    calls = []
    hot_nodes = TA._hot_nodes
    monkeypatch.setattr(TA, "_hot_nodes", lambda parts, p999: calls.append(
        hot_nodes(parts, p999).size) and None)
    monkeypatch.setattr(TA, "ANALYSIS_TILE", 100)
    t = sim.simulate(str(prog), "ball:d=2", out_dir=str(tmp_path / "t2"), tile=(40, 56), **kw)
    assert calls and calls[0] > 0
    _assert_same_report(t.report, u.report, "fast, hot nodes recomputed")


def _two_plane_patches():
    """The plane z = 0 over [0, 6] x [0, 8] as two bicubic patches meeting at x = 3."""
    from _cases import flat_design
    from cam.design.bezier import Design
    return Design("two", [flat_design(0, 3, 0, 8).patches[0], flat_design(3, 6, 0, 8).patches[0]])


@pytest.mark.parametrize("case", ["plane", "two patches", "cylinder"])
def test_node_answer_independent_of_its_batch(case):
    """A node's deviation values and whether its foot is clamped depend on that node alone,
    not on the other nodes of its height-field / closest-point batch: the deviation maps of
    every window of a 1 x N, 7 x 7, column-strip and 64 x 64 tiling (``origin``) equal the
    whole map's bit for bit, clamped nodes included, on grids with a node column exactly on
    the footprint edge x = 6 (and on the seam x = 3 of two patches), and a node queried alone
    gets the parameters it gets among all the others.  (Before, a Newton iteration whose
    last active point was alone evaluated it with einsum's SIMD sum: u = 1 or 1 - 1 ulp,
    clamped_nodes 518 against 519.)"""
    from _cases import cylinder_design, flat_design
    from cam.design.heightfield import make_height_field
    from sim.analysis.deviation import deviation_maps
    design = {"plane": lambda: flat_design(0, 6, 0, 8), "two patches": _two_plane_patches,
              "cylinder": lambda: cylinder_design(3.0, 35.0, True, 0.0, 1.0)}[case]()
    hf = make_height_field(design)
    dx, x0, y0, nx, ny = 0.05, -0.5, -0.5, 141, 170
    edge = 30 if case == "cylinder" else 130
    assert x0 + dx * edge == (1.0 if case == "cylinder" else 6.0)   # a node on the edge
    assert x0 + dx * 70 == 3.0                                      # and on the seam
    rng = np.random.default_rng(1)
    z = rng.uniform(-0.05, 0.05, (ny, nx))
    full = deviation_maps(z, x0, y0, dx, design, hf)
    assert full.clamped.size > 0
    for ty, tx in [(1, nx), (7, 7), (ny, 11), (64, 64)]:
        clamped = []
        for j0 in range(0, ny, ty):
            for i0 in range(0, nx, tx):
                w = deviation_maps(z[j0:j0 + ty, i0:i0 + tx], x0, y0, dx, design, hf,
                                   origin=(j0, i0))
                s = (slice(j0, j0 + ty), slice(i0, i0 + tx))
                for name in ("design_z", "vertical", "normal", "normal_z"):
                    np.testing.assert_array_equal(getattr(w, name), getattr(full, name)[s],
                                                  err_msg=f"{case} {(ty, tx)} {name}")
                cj, ci = np.divmod(w.clamped, w.normal.shape[1])
                clamped += ((cj + j0) * nx + ci + i0).tolist()
        assert sorted(clamped) == sorted(full.clamped.tolist()), (case, (ty, tx))
    # the footprint-edge column, every node alone against all nodes in one query
    X, Y = np.meshgrid(x0 + dx * np.arange(nx), y0 + dx * np.arange(ny))
    q = hf.query(X, Y)
    for j in range(0, ny, 3):
        for i in (edge, 70):
            q1 = hf.query(X[j:j + 1, i], Y[j:j + 1, i])
            for name in ("z", "u", "w", "patch"):
                np.testing.assert_array_equal(getattr(q1, name)[0], getattr(q, name)[j, i],
                                              err_msg=f"{case} node {(j, i)} {name}")


def test_analysis_windows_follow_the_memory_budget():
    """An analysis task's window (side s plus halo, WINDOW_BYTES per node) fits in half the
    --memory budget shared by the workers; groups of whole sweep tiles never exceed the side."""
    from sim import tiled_analysis as TA
    for mem, k in ((0.5, 1), (1.0, 4), (64.0, 1), (0.01, 2)):
        s = TA.analysis_side(mem, k)
        assert 1 <= s <= TA.ANALYSIS_TILE
        assert s * s * TA.WINDOW_BYTES <= mem * 1e9 / 2 / k
        assert s == TA.ANALYSIS_TILE or (s + 1) ** 2 * TA.WINDOW_BYTES > mem * 1e9 / 2 / k
        g = TA.analysis_grid(tile_grid(0.0, 0.0, 0.01, 9000, 7000, 256), s)
        assert g.tx >= 256 and g.ty >= 256            # whole sweep tiles, at least one
        assert g.tx <= max(256, s) and g.ty <= max(256, s)
