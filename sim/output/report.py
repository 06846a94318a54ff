"""report.json (keys per DESIGN.md) and the deviation / scallop images (matplotlib)."""
from __future__ import annotations

import json
import math
import os

import numpy as np

from cam.arrays import nonzero_2d
from cam.fileio import atomic_path, write_text

FIG_SIZE_IN = (8.0, 6.0)
FIG_DPI = 100            # images are exactly 800 x 600 pixels
MAX_IMAGE_NODES = 1200   # per axis; larger maps are reduced by block extremes


def _reduce(data, mask=None, max_nodes: int = MAX_IMAGE_NODES, where=None):
    """Down-sample a map for display keeping the extreme (largest |value|) in each block.

    ``where`` (bool map, optional): values outside it count as NaN (no map-sized copy is
    made: the map is reduced in blocks of rows)."""
    ny, nx = data.shape
    s = max(1, int(math.ceil(max(ny, nx) / max_nodes)))
    if s == 1:
        if where is not None:
            data = np.where(where, data, np.nan)
        return data, mask, 1
    my, mx = (ny // s) * s, (nx // s) * s
    m = _reduce_mask(mask, s, my, mx)
    from sim.analysis.deviation import _kernel_ok
    if _kernel_ok(data):       # large float64 maps: one parallel pass, the same values
        from kernels import analysis as KA
        return KA.block_extreme(data, s, where), m, s
    red = np.empty((my // s, mx // s))
    # blocks of whole reduction rows, about 2^20 values each
    step = max(1, (1 << 20) // max(s * mx, 1))
    for b0 in range(0, my // s, step):
        b1 = min(my // s, b0 + step)
        rows = data[b0 * s:b1 * s, :mx]
        if where is not None:
            rows = np.where(where[b0 * s:b1 * s, :mx], rows, np.nan)
        rows = rows.reshape(b1 - b0, s, mx)
        # block maxima and minima ignoring NaN (fmax/fmin; over the s rows first,
        # contiguous), then the larger in magnitude (all-NaN blocks stay NaN)
        hi = np.fmax.reduce(np.fmax.reduce(rows, axis=1).reshape(b1 - b0, mx // s, s), axis=2)
        lo = np.fmin.reduce(np.fmin.reduce(rows, axis=1).reshape(b1 - b0, mx // s, s), axis=2)
        with np.errstate(invalid="ignore"):
            red[b0:b1] = np.where(np.abs(lo) > np.abs(hi), lo, hi)
    return red, m, s


def _reduce_mask(mask, s, my, mx):
    """The blocks (my // s, mx // s) of :func:`_reduce` holding a True node of ``mask`` (from
    the few True nodes, not a pass per block); None without a mask."""
    if mask is None:
        return None
    jj, ii = nonzero_2d(np.asarray(mask, bool))
    ok = (jj < my) & (ii < mx)
    m = np.zeros((my // s, mx // s), bool)
    m[jj[ok] // s, ii[ok] // s] = True
    return m


def _hist_edges(lo_mm, hi_mm, bins):
    """The histogram's bin edges (µm) over the values' range in mm."""
    # min and max of the values in µm are those in mm times 1000 (rounding is monotone)
    lo, hi = lo_mm * 1000.0, hi_mm * 1000.0
    if hi <= lo:
        hi = lo + 1e-3
    return np.histogram_bin_edges(np.empty(0), bins=bins, range=(lo, hi))


def _reduce_and_histogram(data, mask, where, hist_where, value_range, bins=None,
                          max_nodes: int = MAX_IMAGE_NODES):
    """(:func:`_reduce` ``(data, mask, where=where)``, :func:`_histogram` ``(data,
    hist_where)``) of a large float64 map whose histogram range (``value_range``: count, min,
    max) is known: one kernel pass for both (the same values and counts); None when that does
    not apply (the caller then makes the two)."""
    from sim.analysis.deviation import _kernel_ok
    bins = HIST_BINS if bins is None else bins
    ny, nx = data.shape
    s = max(1, int(math.ceil(max(ny, nx) / max_nodes)))
    if (value_range is None or not value_range[0] or s == 1 or not _kernel_ok(data)
            or any(w is not None and np.shape(w) != data.shape for w in (where, hist_where))):
        return None
    from kernels import analysis as KA
    edges = _hist_edges(value_range[1], value_range[2], bins)
    red, counts = KA.block_histogram(data, s, edges, 1000.0, where, hist_where)
    m = _reduce_mask(mask, s, (ny // s) * s, (nx // s) * s)
    return (red, m, s), (counts, edges)


HIST_BINS = 80
# zlib level of the map PNGs (Pillow's default is 6): the same pixels, about half the
# encoding time of a 1300 x 1100 image for a file about 25 % larger
PNG_COMPRESS_LEVEL = 3


def _histogram(data_mm, where=None, bins: int = HIST_BINS, value_range=None):
    """(counts, edges in µm) of the finite values of the full map (inside ``where``).
    Large float64 maps: two row-parallel kernel passes (range, then counts), the same counts
    and edges as numpy.histogram of the selected values; ``value_range`` (count, min, max)
    of those values in mm, when known already, saves the first pass."""
    v = np.asarray(data_mm)
    from sim.analysis.deviation import _kernel_ok
    if _kernel_ok(v) and (where is None or np.shape(where) == v.shape):
        from kernels import analysis as KA
        n, lo, hi = value_range if value_range is not None else KA.finite_range(v, where)
        if not n:
            return None
        edges = _hist_edges(lo, hi, bins)
        return KA.histogram_counts(v, edges, 1000.0, where), edges
    if where is not None:
        v = v[np.asarray(where)]
    v = v[np.isfinite(v)].ravel() * 1000.0
    if v.size == 0:
        return None
    lo, hi = float(v.min()), float(v.max())
    if hi <= lo:
        hi = lo + 1e-3
    counts, edges = np.histogram(v, bins=bins, range=(lo, hi))
    return counts, edges


def map_image_job(path, data_mm, x0, y0, dx, title: str, label: str = "deviation [µm]",
                  gouge_mask=None, worst=None, extra_points=None, vlim_um: float | None = None,
                  where=None, limits_um=None, hist_where=None,
                  hist_label: str = "nodes in the design footprint", hist_range=None) -> dict:
    """Everything :func:`draw_map_png` needs, with the map already reduced for display (small:
    it can be drawn in another process).  ``limits_um``: ``[(value_um, label)]`` drawn as
    contour lines and marked on the colour bar; the histogram is of the full map's values
    inside ``hist_where`` (default ``where``); ``hist_range``: (count, min, max) of those
    values (mm), when known."""
    data = np.asarray(data_mm)
    hw = hist_where if hist_where is not None else where
    both = _reduce_and_histogram(data, gouge_mask, where, hw, hist_range)
    if both is not None:       # one pass over the map for the image and its histogram
        (red, gm, s), hist = both
    else:
        red, gm, s = _reduce(data, gouge_mask, where=where)
        hist = _histogram(data, hw, value_range=hist_range)
    ny, nx = data.shape
    return {"path": str(path), "red": red, "gm": gm, "s": s, "x0": float(x0), "y0": float(y0),
            "dx": float(dx), "ny": int(ny), "nx": int(nx), "title": title, "label": label,
            "worst": worst, "extra_points": extra_points, "vlim_um": vlim_um,
            "limits_um": list(limits_um or []), "hist": hist,
            "hist_label": hist_label}


def save_map_png(path, data_mm, x0, y0, dx, title: str, label: str = "deviation [µm]",
                 gouge_mask=None, worst=None, extra_points=None, vlim_um: float | None = None):
    """Diverging map (µm) centred on zero, colour bar, axes in mm, title with extremes."""
    draw_map_png(map_image_job(path, data_mm, x0, y0, dx, title, label, gouge_mask, worst,
                               extra_points, vlim_um))


GOUGE_COLOUR = "#ff00ff"    # gouges: a colour no one can miss
OVER_COLOUR = "#ffd000"     # beyond the scallop limit


def limit_cmap(vlim_um, low_limit_um=None, high_limit_um=None):
    """RdBu_r over [-vlim, vlim] with the limits in the scale: magenta below ``-low_limit``,
    yellow above ``high_limit`` (where they fall inside the range)."""
    import matplotlib
    from matplotlib.colors import LinearSegmentedColormap
    base = matplotlib.colormaps["RdBu_r"]
    lo_t = 0.0 if not low_limit_um else max(0.0, 0.5 - 0.5 * low_limit_um / vlim_um)
    hi_t = 1.0 if not high_limit_um else min(1.0, 0.5 + 0.5 * high_limit_um / vlim_um)
    pts = []
    if lo_t > 0:
        pts += [(0.0, GOUGE_COLOUR), (lo_t, GOUGE_COLOUR)]
    for q in np.linspace(lo_t, hi_t, 33):
        pts.append((float(q), base(float(q))))
    if hi_t < 1:
        pts += [(hi_t, OVER_COLOUR), (1.0, OVER_COLOUR)]
    return LinearSegmentedColormap.from_list("dexelmill", pts, N=512)


TURN_BELOW = 0.6   # parts narrower than this (width / height) are drawn a quarter turn round


def _layout(width_mm: float, height_mm: float):
    """Figure size (in) and axes rectangles (fractions) of the map, its colour bar and the
    histogram, so that the map has the part's aspect ratio (``width_mm`` across the screen)
    and, with the histogram beside it (to the right, or under a wide map), fills most of the
    figure: of the two arrangements the one whose plots cover more of the figure."""
    aspect = min(max(width_mm / max(height_mm, 1e-9), 0.2), 8.0)
    top, bottom, left = 0.95, 0.5, 0.75          # title + legend band, x labels, y labels
    cbar_gap, cbar_w, cbar_lab = 0.1, 0.16, 0.75
    # (a) the histogram right of the map and its colour bar, as tall as the map
    map_h = 6.6
    map_w = map_h * aspect
    if map_w > 9.0:
        map_w, map_h = 9.0, 9.0 / aspect
    gap, right, hist_w = 0.55, 0.75, 3.6
    W = left + map_w + cbar_gap + cbar_w + cbar_lab + gap + hist_w + right
    H = bottom + map_h + top
    frac = (map_w + hist_w) * map_h / (W * H)
    best = (frac, W, H, (left, bottom, map_w, map_h),
            (left + map_w + cbar_gap, bottom, cbar_w, map_h),
            (W - right - hist_w, bottom, hist_w, map_h))
    # (b) the histogram under the map, as wide as the map
    map_w = 11.0
    map_h = map_w / aspect
    if map_h > 6.0:
        map_h, map_w = 6.0, 6.0 * aspect
    hist_h = max(2.6, min(3.4, 0.6 * map_h))
    mid, right = 0.6, 0.15                      # the map's x labels; right of the colour bar
    W = left + map_w + cbar_gap + cbar_w + cbar_lab + right
    H = bottom + hist_h + mid + map_h + top
    frac_b = map_w * (map_h + hist_h) / (W * H)
    if frac_b > best[0]:
        y_map = bottom + hist_h + mid
        best = (frac_b, W, H, (left, y_map, map_w, map_h),
                (left + map_w + cbar_gap, y_map, cbar_w, map_h),
                (left, bottom, map_w, hist_h))
    _, W, H, r_map, r_cb, r_hist = best
    f = lambda r: [r[0] / W, r[1] / H, r[2] / W, r[3] / H]  # noqa: E731
    return (W, H), f(r_map), f(r_cb), f(r_hist)


def draw_map_png(job: dict) -> None:
    """Draw and write the image of a :func:`map_image_job`: the map at the part's aspect
    ratio, its colour bar (µm, limits marked), and beside it the histogram of the values."""
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure    # no pyplot: no figure manager, no backend to pick

    red, gm, s = job["red"], job["gm"], job["s"]
    x0, y0, dx, ny, nx = job["x0"], job["y0"], job["dx"], job["ny"], job["nx"]
    worst, extra_points, vlim_um = job["worst"], job["extra_points"], job["vlim_um"]
    limits = job.get("limits_um") or []
    um = np.asarray(red, float) * 1000.0
    fin = np.isfinite(um)
    if vlim_um is None:
        if fin.any():
            lo, hi = np.percentile(um[fin], [0.5, 99.5])
            vlim_um = max(abs(lo), abs(hi), 0.1)
        else:
            vlim_um = 1.0
    low = next((-v for v, _ in limits if v < 0), None)
    high = next((v for v, _ in limits if v > 0), None)
    lo_d = float(np.nanmin(um)) if fin.any() else 0.0
    hi_d = float(np.nanmax(um)) if fin.any() else 0.0
    # a limit near the data's range, or one the data go beyond, is brought into the colour
    # scale (the nodes beyond it then show in the limit's colour)
    for L, beyond in ((low, low is not None and lo_d < -low),
                      (high, high is not None and hi_d > high)):
        if L and (L < 2 * vlim_um or beyond):
            vlim_um = max(vlim_um, 1.15 * L)
    extent = (x0 - dx / 2, x0 + (nx - 0.5) * dx, y0 - dx / 2, y0 + (ny - 0.5) * dx)
    w_mm, h_mm = extent[1] - extent[0], extent[3] - extent[2]
    # a tall part is drawn a quarter turn clockwise (y to the right, x down: a rotation, not a
    # mirror image), so that it fills a wide figure
    turn = w_mm < TURN_BELOW * h_mm
    if turn:
        P = lambda x, y: (y, x)                                   # noqa: E731
        disp = lambda a: np.asarray(a).T                          # noqa: E731
        d_extent, origin = (extent[2], extent[3], extent[1], extent[0]), "upper"
    else:
        P = lambda x, y: (x, y)                                   # noqa: E731
        disp = lambda a: np.asarray(a)                            # noqa: E731
        d_extent, origin = extent, "lower"
    (W, H), r_map, r_cb, r_hist = _layout(*((h_mm, w_mm) if turn else (w_mm, h_mm)))
    fig = Figure(figsize=(W, H), dpi=FIG_DPI)
    ax = fig.add_axes(r_map)
    cax = fig.add_axes(r_cb)
    hax = fig.add_axes(r_hist)
    cmap = limit_cmap(vlim_um, low, high).with_extremes(bad="#d9d9d9")
    norm = Normalize(-vlim_um, vlim_um)
    im = ax.imshow(disp(np.ma.masked_invalid(um)), origin=origin, extent=d_extent, cmap=cmap,
                   norm=norm, interpolation="nearest", aspect="equal")

    def contour(xs_, ys_, arr, **kw):
        if turn:
            ax.contour(ys_, xs_, arr.T, **kw)
        else:
            ax.contour(xs_, ys_, arr, **kw)
    ax.set_facecolor("#d9d9d9")
    cb = fig.colorbar(im, cax=cax, extend="both")
    cb.set_label(job["label"])
    handles = []
    from matplotlib.lines import Line2D
    for v, lab in limits:
        if fin.any() and np.nanmin(um) < v < np.nanmax(um):
            ys_ = y0 + (np.arange(um.shape[0]) * s + (s - 1) / 2) * dx
            xs_ = x0 + (np.arange(um.shape[1]) * s + (s - 1) / 2) * dx
            contour(xs_, ys_, np.ma.masked_invalid(um), levels=[v], colors="black",
                    linewidths=1.0, linestyles="--")
        if -vlim_um < v < vlim_um:
            cax.axhline(v, color="black", lw=1.5, ls="--")
        reached = fin.any() and (np.nanmin(um) <= v if v < 0 else np.nanmax(um) >= v)
        handles.append(Line2D([], [], color="black", lw=1.0, ls="--",
                              label=lab + ("" if reached else " (not reached)")))
    if gm is not None and gm.any():
        ys_ = y0 + (np.arange(gm.shape[0]) * s + (s - 1) / 2) * dx
        xs_ = x0 + (np.arange(gm.shape[1]) * s + (s - 1) / 2) * dx
        contour(xs_, ys_, gm.astype(float), levels=[0.5], colors=GOUGE_COLOUR,
                linewidths=1.6)
        handles.append(Line2D([], [], color=GOUGE_COLOUR, lw=1.6, label="gouge (outline)"))
    if worst:
        px_, py_ = P(worst["x"], worst["y"])
        h, = ax.plot([px_], [py_], marker="X", markerfacecolor=GOUGE_COLOUR,
                     markeredgecolor="black", ms=13, mew=1.2, ls="none",
                     label=f"worst gouge {worst['depth_mm'] * 1000:.1f} µm"
                           + (f" (line {worst['line']})" if worst.get("line") else ""))
        handles.append(h)
    if extra_points:
        for (px, py, lab) in extra_points:
            px, py = P(px, py)
            h, = ax.plot([px], [py], marker="+", color="darkgreen", ms=14, mew=2.5, ls="none",
                         label=lab)
            handles.append(h)
    ax.set_xlim(d_extent[0], d_extent[1])
    ax.set_ylim(d_extent[2], d_extent[3])
    if turn:
        ax.set_xlabel("y [mm]   (the map turned a quarter turn clockwise: y to the right, "
                      "x down)")
        ax.set_ylabel("x [mm]")
    else:
        ax.set_xlabel("x [mm]")
        ax.set_ylabel("y [mm]")
    hist = job.get("hist")
    if hist is not None:
        counts, edges = hist
        centres = (edges[:-1] + edges[1:]) / 2
        cols = cmap(norm(np.clip(centres, -vlim_um, vlim_um)))
        log_bars(hax, centres, np.maximum(counts, 0), np.diff(edges), cols,
                 edgecolor="#555555", linewidth=0.3)
        lo_e, hi_e = float(edges[0]), float(edges[-1])
        span = hi_e - lo_e
        x_lo, x_hi = lo_e - 0.02 * span, hi_e + 0.02 * span
        far = []
        for v, lab in limits:   # a limit within a span of the data: drawn, the axis widened
            if lo_e - span <= v <= hi_e + span:
                x_lo, x_hi = min(x_lo, v - 0.03 * span), max(x_hi, v + 0.03 * span)
            else:
                far.append((v, lab))
        hax.set_xlim(x_lo, x_hi)
        for v, lab in limits:
            if x_lo <= v <= x_hi:
                hax.axvline(v, color="black", ls="--", lw=1.0)
        for v, lab in far:      # beyond: named at the edge it lies past
            hax.annotate(f"{lab} →" if v > 0 else f"← {lab}",
                         xy=(0.995 if v > 0 else 0.005, 0.97 if v > 0 else 0.90),
                         xycoords="axes fraction", ha="right" if v > 0 else "left", va="top",
                         fontsize=8)
    hax.set_xlabel(job["label"])
    hax.set_ylabel("nodes (log scale)")
    hax.text(0.01, 0.97, job.get("hist_label", "nodes"), transform=hax.transAxes, ha="left",
             va="top", fontsize=8)
    hax.set_facecolor("#f4f6f8")
    hax.yaxis.set_label_position("right")     # (under a wide map: below its colour bar)
    hax.yaxis.tick_right()
    plain_log_labels(hax.yaxis)
    fig.suptitle(job["title"], fontsize=10, y=1 - 0.06 / H)
    if handles:   # the legend in the band above the plots, outside the data
        fig.legend(handles=handles, loc="upper center", ncol=min(len(handles), 3),
                   fontsize=8, frameon=False, bbox_to_anchor=(0.5, 1 - 0.55 / H))
    with atomic_path(job["path"]) as tmp:
        fig.savefig(tmp, dpi=FIG_DPI, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})


def log_bars(ax, centres, heights, widths, colors, edgecolor, linewidth):
    """``ax.bar(centres, heights, width=widths, color=colors, edgecolor=edgecolor,
    linewidth=linewidth, log=True)`` drawn as one collection of rectangles instead of one
    patch per bar (about 0.1 s less per histogram of 80 bins): the same log scale (values
    <= 0 clipped), the same rectangles from 0 up, the same data limits and the same sticky
    edge at 0, so the axis autoscales to the limits ``bar`` gives.  Returns the collection."""
    from matplotlib.collections import PolyCollection
    ax.set_yscale("log", nonpositive="clip")
    c = np.asarray(centres, float)
    h = np.asarray(heights, float)
    half = np.asarray(widths, float) / 2
    left, right, zero = c - half, c + half, np.zeros_like(h)
    verts = np.stack([np.stack(p, 1) for p in ((left, zero), (left, h), (right, h),
                                                (right, zero))], 1)
    pc = PolyCollection(verts, closed=True, facecolors=colors, edgecolors=edgecolor,
                        linewidths=linewidth)
    pc.sticky_edges.y.append(0.0)
    ax.add_collection(pc, autolim=True)
    ax._request_autoscale_view()
    return pc


_SUPERSCRIPT = str.maketrans("-0123456789", "⁻⁰¹²³⁴⁵⁶⁷⁸⁹")


def plain_log_labels(axis) -> None:
    """Label a log-scale matplotlib ``axis`` (the histograms' node counts) as its default
    formatters do -- the same ticks labelled, the same values -- in plain Unicode text
    (``10⁶``, ``2×10³``) instead of mathtext, whose parser costs 0.2-0.4 s per process."""
    axis.set_major_formatter(_plain_log_formatter())
    axis.set_minor_formatter(_plain_log_formatter(labelOnlyBase=False))


def _plain_log_formatter(**kw):
    """matplotlib's ``LogFormatterSciNotation`` (a log axis's default) writing plain text."""
    import re

    from matplotlib.ticker import LogFormatterSciNotation

    power = re.compile(r"(\d+)\^\{(-?\d+)\}")

    class PlainLog(LogFormatterSciNotation):
        def __call__(self, x, pos=None):
            label = super().__call__(x, pos)
            if label.startswith("$\\mathdefault{") and label.endswith("}$"):
                label = label[len("$\\mathdefault{"):-2].replace("\\times", "×")
                label = power.sub(lambda m: m.group(1) + m.group(2).translate(_SUPERSCRIPT),
                                  label)
            return label

    return PlainLog(10.0, **kw)


def _fmt_um(v):
    return "n/a" if v is None else f"{v * 1000:.1f} µm"


def _limits_um(limits: dict | None, which: str) -> list:
    """[(value_um, label)] of the check limits that apply to a map."""
    limits = limits or {}
    out = []
    if which in ("normal",) and limits.get("max_gouge") is not None:
        out.append((-limits["max_gouge"] * 1000, f"gouge limit {limits['max_gouge'] * 1000:.1f} µm"))
    if which in ("normal", "scallop") and limits.get("max_scallop") is not None:
        out.append((limits["max_scallop"] * 1000,
                    f"scallop limit {limits['max_scallop'] * 1000:.1f} µm"))
    # the excess limit is along the normal too (DESIGN.md: every limit uses the normal measure)
    if which == "normal" and limits.get("max_excess") is not None:
        out.append((limits["max_excess"] * 1000,
                    f"excess limit {limits['max_excess'] * 1000:.1f} µm"))
    return out


def _footprint_range(dev_maps, ranges, which):
    """(count, min, max) of map ``which``'s finite values in the footprint from ``ranges``
    (:func:`sim.analysis.deviation.deviation_stats`'s, of the whole map): the maps are NaN
    outside the footprint, so when as many values are finite as nodes are inside, the two
    sets are one.  None when not known so."""
    r = (ranges or {}).get(which)
    if r is None or r[0] != int(np.count_nonzero(dev_maps.inside)):
        return None
    return r


def deviation_image_job(path, dev_maps, gouges, grid, vstats=None, limits=None,
                        ranges=None) -> dict:
    """deviation.png: the NORMAL deviation (the measure every limit uses).  ``ranges``:
    :func:`sim.analysis.deviation.deviation_stats`'s value ranges of the maps, when known."""
    nd = dev_maps.normal
    rn = (ranges or {}).get("normal")
    w = None if gouges is None else gouges.worst
    if rn is not None:             # the whole map's finite values, from the stats pass
        hi = rn[2]
        deep = w["depth_mm"] if w else (max(0.0, -rn[1]) if rn[0] else None)
    else:
        hi = float(np.nanmax(nd)) if np.isfinite(nd).any() else None
        deep = (w["depth_mm"] if w else (max(0.0, -float(np.nanmin(nd)))
                                          if np.isfinite(nd).any() else None))
    title = ("Normal deviation: thickness along the design normal, machined − design "
             "[µm] (+ material left, − gouge)\n"
             f"largest excess (nodes) {_fmt_um(hi)}, deepest gouge {_fmt_um(deep)}"
             + (f" at line {w['line']}" if w and w.get("line") else "")
             + (f", {gouges.cells} gouge nodes" if gouges is not None and gouges.cells else ""))
    return map_image_job(path, nd, grid["x0"], grid["y0"], grid["dx"], title,
                         label="normal deviation [µm]",
                         gouge_mask=None if gouges is None or not gouges.cells
                         else gouges.mask, worst=w,
                         limits_um=_limits_um(limits, "normal"), hist_where=dev_maps.inside,
                         hist_range=_footprint_range(dev_maps, ranges, "normal"))


def vertical_image_job(path, dev_maps, gouges, grid, vstats, limits=None,
                       ranges=None) -> dict:
    """deviation_vertical.png: the VERTICAL deviation (machined z − design z)."""
    title = ("Vertical deviation: machined z − design z at each node [µm] "
             "(large on steep walls; the limits use the normal deviation)\n"
             f"max above {_fmt_um(vstats['max_excess'])}, max below "
             f"{_fmt_um(vstats['max_gouge'])}")
    return map_image_job(path, dev_maps.vertical, grid["x0"], grid["y0"], grid["dx"], title,
                         label="vertical deviation [µm]", where=dev_maps.inside,
                         limits_um=_limits_um(limits, "vertical"),
                         hist_range=_footprint_range(dev_maps, ranges, "vertical"))


def scallop_image_job(path, dev_maps, scallop, gouges, grid, limits=None) -> dict:
    title = ("Scallop height: normal deviation (thickness along the design normal, machined "
             "− design) in the finished region [µm]\n"
             f"max {_fmt_um(scallop.max)} (exact), p99 {_fmt_um(scallop.p99)}, "
             f"mean {_fmt_um(scallop.mean)}")
    pts = None
    if scallop.max_xy is not None:
        pts = [(scallop.max_xy[0], scallop.max_xy[1], f"max scallop {_fmt_um(scallop.max)}")]
    return map_image_job(path, dev_maps.normal, grid["x0"], grid["y0"], grid["dx"], title,
                         label="normal deviation [µm]",
                         gouge_mask=None if gouges is None or not gouges.cells
                         else (gouges.mask & scallop.region),
                         worst=None, extra_points=pts, where=scallop.region,
                         limits_um=_limits_um(limits, "scallop"),
                         hist_label="nodes in the finished region",
                         hist_range=getattr(scallop, "normal_range", None))


def deviation_image(path, dev_maps, gouges, grid, vstats, limits=None):
    draw_map_png(deviation_image_job(path, dev_maps, gouges, grid, vstats, limits))


def vertical_image(path, dev_maps, gouges, grid, vstats, limits=None):
    draw_map_png(vertical_image_job(path, dev_maps, gouges, grid, vstats, limits))


def scallop_image(path, dev_maps, scallop, gouges, grid, limits=None):
    draw_map_png(scallop_image_job(path, dev_maps, scallop, gouges, grid, limits))


class ImageWorker:
    """Draws map images in a child process (``python -m sim.output.report``), which imports
    matplotlib at once and then draws each job it is sent, on another core than the caller's.

    ``submit(job)`` hands over a :func:`map_image_job` or a :func:`sim.output.render.render_job`
    (pickled to a temporary file; only its
    name goes through the pipe, so the caller never blocks); ``finish()`` waits and returns
    the jobs that were not drawn, which the caller draws itself (same code, same images)."""

    def __init__(self, timeout_s: float = 120.0):
        import subprocess
        import sys
        self.timeout_s = timeout_s
        self.jobs: list = []
        self.files: list = []
        env = dict(os.environ, MPLBACKEND="Agg")
        # the child imports this package from where this process found it
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env["PYTHONPATH"] = os.pathsep.join([root] + ([env["PYTHONPATH"]]
                                                      if env.get("PYTHONPATH") else []))
        try:
            self.proc = subprocess.Popen([sys.executable, "-m", "sim.output.report"],
                                         stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         stderr=subprocess.DEVNULL, text=True, env=env)
        except Exception:  # noqa: BLE001 - drawn in process then
            self.proc = None

    def submit(self, job: dict) -> None:
        import pickle
        import tempfile
        self.jobs.append(job)
        if self.proc is None:
            return
        try:
            fd, tmp = tempfile.mkstemp(suffix=".pkl", prefix="dexelmill_image_")
            self.files.append(tmp)
            with os.fdopen(fd, "wb") as fh:
                pickle.dump(job, fh, protocol=pickle.HIGHEST_PROTOCOL)
            self.proc.stdin.write(tmp + "\n")
            self.proc.stdin.flush()
        except Exception:  # noqa: BLE001 - drawn in process then
            self.kill()

    def __del__(self):
        # a worker dropped unfinished (the job failed before its images): no orphan child
        if getattr(self, "proc", None) is not None:
            self.kill()

    def kill(self) -> None:
        if self.proc is not None:
            try:
                self.proc.kill()
                self.proc.communicate()
            except Exception:  # noqa: BLE001
                pass
            self.proc = None
        self._cleanup()

    def _cleanup(self):
        for f in self.files:
            try:
                os.unlink(f)
            except OSError:
                pass
        self.files = []

    def finish(self) -> list:
        """Wait for the child; returns the jobs it did not complete (to draw in process)."""
        import subprocess
        done: set = set()
        if self.proc is not None:
            try:
                out, _ = self.proc.communicate(timeout=self.timeout_s)
                done = {ln[3:] for ln in out.splitlines() if ln.startswith("ok ")}
            except (subprocess.TimeoutExpired, OSError, ValueError):
                self.kill()
            self.proc = None
        self._cleanup()
        return [j for j in self.jobs if j["path"] not in done or not os.path.exists(j["path"])]


def _worker() -> int:
    """Child side of :class:`ImageWorker`: one pickled job file name per stdin line."""
    import pickle
    import sys
    _no_artist_docs()
    import matplotlib.backends.backend_agg  # noqa: F401 - the imports are most of the start-up
    import matplotlib.figure  # noqa: F401
    for line in sys.stdin:
        name = line.strip()
        if not name:
            continue
        with open(name, "rb") as fh:
            job = pickle.load(fh)
        if job.get("kind") == "render":      # render.png (sim.output.render)
            from sim.output.render import draw_render_png
            draw_render_png(job)
        else:
            draw_map_png(job)
        print("ok " + job["path"], flush=True)
    return 0


def _no_artist_docs() -> None:
    """For the image process only (it draws, nobody reads its docstrings): matplotlib writes
    the property list of every Artist class's ``set`` docstring (``matplotlib.artist.kwdoc``,
    inspecting each setter's docstring) as the class is defined, about 0.15 s of the 0.8-1.1 s
    that importing its figure and Agg modules costs; here the lists are left empty."""
    import matplotlib.artist
    matplotlib.artist.kwdoc = lambda artist: ""


_FLOAT_OR_NONE = {float, type(None)}
_PLAIN = {int, str, bool, type(None)}


class JSONRows(list):
    """A list already JSON-clean (Python floats, ints, None; no NaN or inf), e.g. a map's rows
    from ``sim.output.html._rounded``: :func:`_clean` passes it through untouched."""


def _clean(o):
    """``o`` with NumPy scalars and arrays as Python values and non-finite floats as None
    (JSON-able); lists of plain floats (the maps of report.html) in one comprehension."""
    if type(o) is JSONRows:
        return o
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        if o:
            kinds = set(map(type, o))
            if kinds <= _FLOAT_OR_NONE:      # a row of a map (floats, None for no value)
                isf = math.isfinite
                return [v if v is None or isf(v) else None for v in o]
            if kinds <= _PLAIN:              # ints, strings, ...: nothing to convert
                return list(o)
        return [_clean(v) for v in o]
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating, float)):
        f = float(o)
        return f if math.isfinite(f) else None
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, np.ndarray):
        return _clean(o.tolist())
    return o


def write_report(path, report: dict) -> None:
    write_text(path, json.dumps(_clean(report), indent=2) + "\n")


def to_json(report: dict) -> dict:
    return _clean(report)


if __name__ == "__main__":
    import sys
    sys.exit(_worker())
