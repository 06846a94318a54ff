"""report.json keys (DESIGN.md), images, mesh and render.png (issues 5, 15)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from _cases import flat_design, flat_passes, raster_program

KEYS = {
    "grid": {"x0", "y0", "dx", "nx", "ny"},
    "moves": {"total", "rapid", "linear", "arc"},
    "path_length_mm": {"feed", "rapid"},
    "deviation_mm": {"max_excess", "max_gouge", "mean", "rms"},
    "normal_deviation_mm": {"max_excess", "max_gouge", "mean", "rms"},
    "scallop_mm": {"max", "p99", "mean", "rms"},
    "gouge": {"cells", "worst"},
    "timing_s": {"parse", "sweep", "analysis", "output", "total"},
}


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    from sim.pipeline import run_full
    d = tmp_path_factory.mktemp("report")
    passes = flat_passes(-1.0, 9.0, 0.7)
    k = len(passes) // 2
    text, first = raster_program(passes, extra={k: ["G1 X2", "G1 Z-0.05", "G1 X5", "G1 Z0",
                                                    "G1 X9"]})
    prog = d / "prog.nc"
    prog.write_text(text)
    res = run_full(str(prog), flat_design(0, 6, 0, 8), "ball:d=5", "auto", d / "out",
                   resolution=0.03, mesh="ply")
    return d / "out", res


def test_report_keys(result):
    out, res = result
    rep = json.loads((out / "report.json").read_text())
    for k, sub in KEYS.items():
        assert k in rep, k
        assert sub <= set(rep[k]), (k, rep[k])
    assert "machining_time_s" in rep and rep["machining_time_s"] > 0
    assert set(rep["gouge"]["worst"]) >= {"x", "y", "depth_mm", "line"}
    assert rep["grid"]["dx"] == pytest.approx(0.03)
    assert rep["gouge"]["worst"]["depth_mm"] == pytest.approx(0.05, abs=2e-3)
    z = np.load(out / "heightmap.npz")
    assert set(z.files) >= {"z", "x0", "y0", "dx", "move"}
    assert z["z"].shape == (rep["grid"]["ny"], rep["grid"]["nx"])
    assert z["move"].dtype == np.int32 and (z["move"] >= 0).mean() > 0.9


@pytest.mark.parametrize("name", ["deviation.png", "deviation_vertical.png", "scallop.png"])
def test_images(result, name):
    import matplotlib.image as mpimg
    out, _ = result
    img = mpimg.imread(out / name)
    assert 400 <= img.shape[0] <= 1200 and 400 <= img.shape[1] <= 1600
    rgb = img[..., :3]
    assert rgb.std() > 0.05
    # diverging colours: both reddish and bluish pixels appear, plus the gouge marks
    red = (rgb[..., 0] > rgb[..., 2] + 0.2).sum()
    blue = (rgb[..., 2] > rgb[..., 0] + 0.2).sum()
    assert red > 500 and (blue > 200 or name != "deviation.png")
    assert len(np.unique((rgb * 255).astype(np.uint8).reshape(-1, 3), axis=0)) > 50


def test_mesh_and_render(result):
    import trimesh
    out, res = result
    m = trimesh.load(out / "machined.ply", process=False)
    g = res.report["grid"]
    assert len(m.vertices) == g["nx"] * g["ny"] or len(m.vertices) <= 500_000
    assert m.visual.vertex_colors.shape[0] == len(m.vertices)
    assert len(np.unique(m.visual.vertex_colors[:, :3], axis=0)) > 10
    rp = out / "render.png"
    if not rp.exists():
        pytest.skip("offscreen render unavailable: " + "; ".join(res.report["warnings"]))
    import matplotlib.image as mpimg
    img = mpimg.imread(rp)
    # the frame sized around the map at the part's aspect ratio (6 x 8 mm here)
    assert 400 <= img.shape[1] <= 1200 and 400 <= img.shape[0] <= 1200
    assert img[..., :3].std() > 0.02
    rgb = img[..., :3]
    # coloured by the deviation (not grey): red pixels, and the gouge in magenta
    assert (rgb[..., 0] > rgb[..., 2] + 0.2).sum() > 2000
    magenta = (rgb[..., 0] > 0.85) & (rgb[..., 2] > 0.85) & (rgb[..., 1] < 0.3)
    assert magenta.sum() > 20
    # the view fills the frame: the surface (the largest non-white region, independent of how
    # it was drawn) spans a box of at least 60 % of the picture, and covers most of that box
    # (a flat part here: nothing is hidden)
    from scipy import ndimage
    coloured = rgb.min(axis=2) < 0.995          # the background is white
    lab, n = ndimage.label(coloured)
    sizes = ndimage.sum(coloured, lab, index=np.arange(1, n + 1))
    k = int(np.argmax(sizes)) + 1
    sl = ndimage.find_objects(lab)[k - 1]
    box = (sl[0].stop - sl[0].start) * (sl[1].stop - sl[1].start)
    assert box >= 0.6 * rgb.shape[0] * rgb.shape[1], (sl, rgb.shape)
    assert sizes[k - 1] >= 0.8 * box


def _axes_rectangles(rgb, min_side=100, tol=6):
    """Rectangles framed by dark spines in a PNG (independent of how it was drawn): pairs of
    long dark horizontal runs with the same ends (within ``tol`` pixels: a tick mark at a
    corner lengthens a run), joined by dark vertical runs at both ends."""
    dark = rgb.max(axis=2) < 0.35
    runs = []
    for r in range(dark.shape[0]):
        row = np.concatenate([[0], dark[r].astype(np.int8), [0]])
        d = np.diff(row)
        for c0, c1 in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
            if c1 - c0 >= min_side:
                runs.append((r, c0, c1))

    def vertical(r0, r1, c):
        return max(dark[r0:r1, cc].mean() for cc in range(max(c - 2, 0), min(c + 3, dark.shape[1])))
    rects = []
    for k, (r0, a0, a1) in enumerate(runs):
        for (r1, b0, b1) in runs[k + 1:]:
            if r1 - r0 < min_side or abs(a0 - b0) > tol or abs(a1 - b1) > tol:
                continue
            c0, c1 = max(a0, b0), min(a1, b1)
            if vertical(r0, r1, c0) > 0.9 and vertical(r0, r1, c1 - 1) > 0.9:
                rects.append((r0, r1, c0, c1))
                break
    # nested duplicates (a spine two pixels thick) dropped: keep rectangles that overlap no
    # larger one found earlier
    out = []
    for r in sorted(rects, key=lambda q: -(q[1] - q[0]) * (q[3] - q[2])):
        if not any(r[0] >= o[0] - tol and r[1] <= o[1] + tol and r[2] >= o[2] - tol
                   and r[3] <= o[3] + tol for o in out):
            out.append(r)
    return out


@pytest.mark.parametrize("name,measure", [("deviation.png", "Normal deviation"),
                                          ("deviation_vertical.png", "Vertical deviation"),
                                          ("scallop.png", "along the design normal")])
def test_image_data_area_and_titles(result, name, measure):
    """The plots (map and histogram) cover at least 60 % of the PNG, and the title names the
    measure (normal or vertical) it shows."""
    import matplotlib.image as mpimg
    from sim.output import report as R
    out, res = result
    img = mpimg.imread(out / name)[..., :3]
    rects = _axes_rectangles(img)
    area = sum((r1 - r0) * (c1 - c0) for r0, r1, c0, c1 in rects)
    assert len(rects) >= 2, rects
    assert area / (img.shape[0] * img.shape[1]) >= 0.60, (area, img.shape, rects)
    g = dict(res.report["grid"])
    job = {"deviation.png": lambda: R.deviation_image_job("x", res.dev, res.gouges, g,
                                                           res.report["deviation_mm"]),
           "deviation_vertical.png": lambda: R.vertical_image_job(
               "x", res.dev, res.gouges, g, res.report["deviation_mm"]),
           "scallop.png": lambda: R.scallop_image_job("x", res.dev, res.scallop, res.gouges,
                                                      g)}[name]()
    assert measure in job["title"]
    assert ("normal" in job["title"].lower()) != ("Vertical" in job["title"]) or \
        name == "deviation_vertical.png"


def test_mesh_decimation_bounds_size(tmp_path):
    from sim.output.mesh import write_mesh
    z = np.random.default_rng(0).random((2001, 3001)) * 0.01
    info = write_mesh(tmp_path / "m.stl", z, 0, 0, 0.01, max_vertices=100_000)
    assert info["vertices"] <= 110_000 and info["stride"] >= 7
    assert (tmp_path / "m.stl").stat().st_size < 12e6


def _synthetic_maps(w_mm, h_mm, dx=0.05):
    """A part w x h mm: deviation ±4 µm ripples, one 30 µm deep gouge disc, a 1 mm rim
    outside the design; the vertical deviation 3 x the normal; as the objects the image jobs
    read."""
    from types import SimpleNamespace as NS
    ny, nx = int(round(h_mm / dx)), int(round(w_mm / dx))
    y, x = np.mgrid[0:ny, 0:nx] * dx
    inside = (x > 1) & (x < w_mm - 1) & (y > 1) & (y < h_mm - 1)
    nd = 0.004 + 0.004 * np.sin(x * 6) * np.cos(y * 5)
    gx, gy = 0.3 * w_mm, 0.7 * h_mm
    nd[(x - gx) ** 2 + (y - gy) ** 2 < 1] = -0.03
    nd[~inside] = np.nan
    dev = NS(normal=nd, vertical=3 * nd, inside=inside)
    mask = np.nan_to_num(nd) < -0.001
    gouges = NS(mask=mask, cells=int(mask.sum()), tolerance=0.001,
                worst={"x": gx, "y": gy, "depth_mm": 0.03, "line": 12})
    region = inside & ~mask
    sc = NS(region=region, max=float(np.nanmax(nd)), p99=0.0075, mean=0.004,
            max_xy=(w_mm / 2, h_mm / 2))
    vstats = {"max_excess": 3 * float(np.nanmax(nd)), "max_gouge": 0.09}
    grid = {"x0": 0.0, "y0": 0.0, "dx": dx, "nx": nx, "ny": ny}
    return dev, gouges, sc, vstats, grid


@pytest.mark.parametrize("which", ["deviation", "vertical", "scallop"])
@pytest.mark.parametrize("w_mm,h_mm", [(60.0, 18.0), (18.0, 60.0)], ids=["wide", "tall"])
def test_images_fill_the_figure_for_wide_and_tall_parts(tmp_path, which, w_mm, h_mm):
    """A wide part and a tall one (drawn turned): the map and the histogram cover at least
    60 % of the PNG, the map at the part's aspect ratio (the framed map's sides in the ratio
    of the part's, either way round), and the title names normal or vertical deviation."""
    import matplotlib.image as mpimg
    from sim.output import report as R
    dev, gouges, sc, vstats, grid = _synthetic_maps(w_mm, h_mm)
    limits = {"max_gouge": 0.02, "max_scallop": 0.06}
    path = tmp_path / f"{which}.png"
    job = {"deviation": lambda: R.deviation_image_job(path, dev, gouges, grid, vstats, limits),
           "vertical": lambda: R.vertical_image_job(path, dev, gouges, grid, vstats, limits),
           "scallop": lambda: R.scallop_image_job(path, dev, sc, gouges, grid, limits)}[which]()
    R.draw_map_png(job)
    img = mpimg.imread(path)[..., :3]
    rects = _axes_rectangles(img)
    assert len(rects) >= 2, rects
    area = sum((r1 - r0) * (c1 - c0) for r0, r1, c0, c1 in rects)
    assert area / (img.shape[0] * img.shape[1]) >= 0.60, (area, img.shape, rects)
    # the map: the framed rectangle whose sides are in the part's ratio (60:18 = 3.33)
    ratios = [max(r1 - r0, c1 - c0) / min(r1 - r0, c1 - c0) for r0, r1, c0, c1 in rects]
    assert any(abs(q - 60 / 18) < 0.1 for q in ratios), ratios
    title = job["title"]
    if which == "vertical":
        assert title.startswith("Vertical deviation: machined z − design z")
    else:
        assert "normal deviation" in title.lower() and "along the design normal" in title
        assert "vertical" not in title.lower()
    assert "[µm]" in title


def test_html_page_data_judges_a_failing_gouge(result):
    """report.html's data for the job with the 50 µm dip held to a 20 µm gouge limit: the
    gouge row fails with the report's depth, the scallop row passes or fails by the report's
    maximum, the colour scale takes in the limit (magenta below it), the dip's line is marked
    in the listing, and the worst gouge heads the table."""
    from sim.output import html as H
    _, res = result
    lim = {"max_gouge": 0.02, "max_scallop": 1.0}
    data = H.page_data(res, lim)
    rows = {r["name"]: r for r in data["verdict"]}
    depth = res.report["gouge"]["worst"]["depth_mm"]
    assert rows["gouge"]["value_mm"] == pytest.approx(depth) and rows["gouge"]["ok"] is False
    assert rows["scallop"]["ok"] is (res.report["scallop_mm"]["max"] <= 1.0)
    assert rows["excess"]["ok"] is None
    assert data["vlim"]["normal"] >= 20.0
    assert any(c == H.GOUGE_COLOUR for _, c in data["scale"]["normal"])
    w = res.report["gouge"]["worst"]
    assert data["marked"][str(w["line"])] == "gouge"
    assert data["gouges"][0]["line"] == w["line"]
    assert data["gouges"][0]["value_um"] == pytest.approx(depth * 1000)


@pytest.mark.parametrize("counts", [[1, 40, 3_000, 250_000, 1_200_000], [230, 410, 870]],
                         ids=["decades", "within-a-decade"])
def test_histogram_count_labels_are_matplotlibs_in_plain_text(counts):
    """The histograms' log count axis: the ticks matplotlib's own formatter labels, with its
    values, written as plain text (no mathtext): 10⁶ for $10^{6}$, 2×10² for $2\\times10^{2}$
    -- over several decades (decades labelled) and within one (minor ticks labelled)."""
    import re
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from sim.output.report import plain_log_labels
    sup = dict(zip("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹"))

    def expected(tex):          # matplotlib's mathtext label, typeset by hand
        m = re.fullmatch(r"\$\\mathdefault\{(?:(\d+)\\times)?(\d+)\^\{(-?\d+)\}\}\$", tex)
        assert m, tex
        return (m[1] + "×" if m[1] else "") + m[2] + "".join(sup[ch] for ch in m[3])

    labels = []
    for plain in (False, True):
        fig = Figure()
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        ax.bar(np.arange(len(counts)), counts, log=True)
        if plain:
            plain_log_labels(ax.yaxis)
        fig.canvas.draw()
        labels.append([(round(t.get_position()[1], 9), t.get_text())
                       for t in ax.yaxis.get_ticklabels(minor=False)
                       + ax.yaxis.get_ticklabels(minor=True) if t.get_text()])
    ref, got = labels
    assert len(ref) >= 2 and [p for p, _ in got] == [p for p, _ in ref]
    assert [t for _, t in got] == [expected(t) for _, t in ref]
    assert not any("$" in t for _, t in got)


@pytest.mark.parametrize("counts", [[1, 40, 3_000, 250_000, 1_200_000, 0, 0, 7], [230, 410, 870],
                                    [0, 5, 0, 3], "random80"])
def test_log_bars_are_matplotlibs_bar(counts):
    """The histograms' bars, one collection: the axis limits (both ways), scale and each
    bar's rectangle and colour are those of matplotlib's ``bar(..., log=True)``."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import to_rgba_array
    from matplotlib.figure import Figure
    from sim.output.report import log_bars
    if counts == "random80":
        counts = np.random.default_rng(3).integers(0, 10 ** 6, 80)
    counts = np.asarray(counts)
    edges = np.linspace(-31.5, 12.25, counts.size + 1)
    centres = (edges[:-1] + edges[1:]) / 2
    cols = to_rgba_array([(k / counts.size, 0.3, 1 - k / counts.size) for k in range(counts.size)])
    got = []
    for ours in (False, True):
        fig = Figure()
        FigureCanvasAgg(fig)
        ax = fig.add_subplot()
        if ours:
            pc = log_bars(ax, centres, counts, np.diff(edges), cols, "#555555", 0.3)
            rects = [p.vertices[:4] for p in pc.get_paths()]
            faces = pc.get_facecolors()
        else:
            bars = ax.bar(centres, counts, width=np.diff(edges), color=cols,
                          edgecolor="#555555", linewidth=0.3, log=True)
            rects = [b.get_path().vertices[:4] * [b.get_width(), b.get_height()]
                     + [b.get_x(), b.get_y()] for b in bars]
            faces = np.array([b.get_facecolor() for b in bars])
        fig.canvas.draw()
        got.append((ax.get_ylim(), ax.get_xlim(), ax.get_yscale(), rects, faces))
    (ylb, xlb, sb, rb, fb), (ylo, xlo, so, ro, fo) = got
    assert so == sb == "log"
    assert ylo == pytest.approx(ylb, rel=1e-12) and xlo == pytest.approx(xlb, rel=1e-12)
    assert len(ro) == len(rb) == counts.size
    for a, b in zip(ro, rb):    # the same corners, in any order
        assert sorted(map(tuple, np.round(a, 9))) == sorted(map(tuple, np.round(b, 9)))
    assert np.allclose(fo, fb)


def test_image_process_draws_the_same_pixels(tmp_path):
    """The image process (``ImageWorker``: matplotlib imported without the Artist ``set``
    docstrings' property lists) writes the PNG this process draws from the same job, pixel
    for pixel."""
    import matplotlib.image as mpimg
    from sim.output import report as R
    dev, gouges, sc, vstats, grid = _synthetic_maps(40.0, 20.0)
    limits = {"max_gouge": 0.02, "max_scallop": 0.06}
    jobs = [R.deviation_image_job(tmp_path / f"{k}.png", dev, gouges, grid, vstats, limits)
            for k in ("child", "here")]
    w = R.ImageWorker()
    w.submit(jobs[0])
    assert w.finish() == []                      # drawn by the child
    R.draw_map_png(jobs[1])
    a, b = (mpimg.imread(tmp_path / f"{k}.png") for k in ("child", "here"))
    assert a.shape == b.shape and np.array_equal(a, b)
