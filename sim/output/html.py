"""report.html: one self-contained interactive page (plotly.js inline, no network).

What it holds (DESIGN.md, "report.html"): the verdict per limit; the normal-deviation and
scallop maps (zoomable; hovering a node shows x, y, the value and the G-code line and block of
the move that cut it, from the provenance map); a table of the worst gouges and scallops
(clicking a row zooms the maps there and shows the program lines around it); the 3-D machined
surface coloured by the normal deviation (WebGL); the program listing with the lines that
gouged or exceeded a limit marked.  Without a design (:func:`page_data_plain`): the machined
height map with the same hover, the 3-D surface coloured by height, the listing with the rapids
that cut material marked.  A tall part's maps are shown a quarter turn clockwise (y to the
right, x down), so that they are wide.

The maps are shown on every ``s``-th node of the analysis grid (``s`` chosen so that a map has
at most :data:`MAP_CELLS` cells: the demo's page stays well under 20 MB); every cell shown is
a real node with its own value and provenance (no averaging), and the worst places in the
table are the report's exact maxima.  The data go into the page once, as JSON; the hover texts
are built in the browser from the line map and the program text.
"""
from __future__ import annotations

import html as _html
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from cam.fileio import write_text

MAP_CELLS = 200_000      # cells per map shown (every s-th node)
SURFACE_CELLS = 40_000   # vertices of the 3-D surface
TABLE_ROWS = 10
GOUGE_COLOUR = "#ff00ff"   # gouges beyond the limit: a colour no one can miss
OVER_COLOUR = "#ffd000"    # material left beyond the scallop limit


def _um(a):
    """mm array -> µm, rounded to 0.01 µm, NaN -> None (JSON null), as nested lists."""
    return _rounded(np.asarray(a, float) * 1000.0, 2)


def _rounded(a, nd: int):
    """``a`` rounded to ``nd`` decimals as nested lists of floats, None where not finite
    (JSON-clean already: marked so that the page's clean-up does not walk it again)."""
    from sim.output.report import JSONRows
    v = np.round(np.asarray(a, float), nd)
    out = v.astype(object)
    out[~np.isfinite(v)] = None
    return JSONRows(out.tolist())


def _step(ny: int, nx: int, cells: int) -> int:
    return max(1, int(math.ceil(math.sqrt(ny * nx / max(cells, 1)))))


def _rdbu_r(t: float) -> tuple:
    """The (r, g, b) in [0, 1] of ColorBrewer's RdBu reversed (blue at 0, red at 1) at ``t``,
    from plotly's colour tools (the PNGs use matplotlib's "RdBu_r", the same eleven colours;
    plotly interpolates them linearly, matplotlib through a 256-entry table: they differ by
    less than 0.013 per channel).  The job's process does not import matplotlib for this."""
    from plotly.colors import sample_colorscale
    return tuple(sample_colorscale("RdBu_r", [min(max(float(t), 0.0), 1.0)],
                                   colortype="tuple")[0])


def diverging_scale(vlim_um: float, low_limit_um=None, high_limit_um=None, n: int = 11):
    """A plotly colour scale over [-vlim, vlim]: RdBu (blue = gouge side, red = material
    left) centred on zero, with values below ``-low_limit`` in :data:`GOUGE_COLOUR` and above
    ``high_limit`` in :data:`OVER_COLOUR` (the limits in the colour scale)."""
    cmap = _rdbu_r
    lo_t = 0.0 if low_limit_um is None else max(0.0, 0.5 - 0.5 * low_limit_um / vlim_um)
    hi_t = 1.0 if high_limit_um is None else min(1.0, 0.5 + 0.5 * high_limit_um / vlim_um)
    ts = sorted(set([lo_t, hi_t, 0.5] + [lo_t + (hi_t - lo_t) * k / (n - 1) for k in range(n)]))
    scale = []
    if lo_t > 0:
        scale += [[0.0, GOUGE_COLOUR], [lo_t, GOUGE_COLOUR]]
    for t in ts:
        if lo_t <= t <= hi_t:
            c = cmap(t)
            scale.append([t, "#%02x%02x%02x" % tuple(int(round(255 * x)) for x in c[:3])])
    if hi_t < 1:
        scale += [[hi_t, OVER_COLOUR], [1.0, OVER_COLOUR]]
    return scale


def _vlim(um_values, *limits_um) -> float:
    """Half-range of the colour scale (µm): the 0.5-99.5 percentiles' larger magnitude, widened
    to take in each signed limit (negative: a gouge limit) that the data go beyond, so that
    the nodes past it show in the limit's colour."""
    v = np.asarray(um_values, float)
    v = v[np.isfinite(v)]
    lim = 1.0
    if v.size:
        lo, hi = np.percentile(v, [0.5, 99.5])
        lim = max(abs(lo), abs(hi), 1.0)
        for L in limits_um:
            if L is not None and ((L < 0 and v.min() < L) or (L > 0 and v.max() > L)):
                lim = max(lim, 1.15 * abs(L))
    return float(lim)


def limit_lines(xs, ys, z, level):
    """The contour of ``z`` at ``level`` as one polyline with None between pieces (x, y
    lists), from contourpy (matplotlib's contouring), for a plain plotly line trace."""
    import contourpy
    a = np.asarray(z, float)
    if not np.isfinite(a).any() or not (np.nanmin(a) < level < np.nanmax(a)):
        return [], []
    gen = contourpy.contour_generator(np.asarray(xs), np.asarray(ys), np.ma.masked_invalid(a))
    X, Y = [], []
    for seg in gen.lines(level):
        X += np.round(seg[:, 0], 4).tolist() + [None]
        Y += np.round(seg[:, 1], 4).tolist() + [None]
    return X, Y


def _line_of(move_idx, lines):
    m = np.asarray(move_idx)
    out = np.zeros(m.shape, np.int32)
    ok = m >= 0
    out[ok] = np.asarray(lines)[m[ok]]
    return out


def verdict(report: dict, limits: dict | None) -> list:
    """Rows ``{name, measure, value_mm, limit_mm, ok}`` for scallop, gouge and excess."""
    sc = report.get("scallop_mm") or {}
    g = report.get("gouge") or {}
    d = report.get("normal_deviation_mm") or report.get("deviation_mm") or {}
    limits = limits or {}
    rows = [
        ("scallop", "largest scallop, along the design normal", sc.get("max"),
         limits.get("max_scallop")),
        ("gouge", "deepest gouge, along the design normal",
         (g.get("worst") or {}).get("depth_mm", 0.0) if g else None, limits.get("max_gouge")),
        ("excess", "most material left, along the design normal",
         d.get("max_excess"), limits.get("max_excess")),
    ]
    out = []
    for name, measure, value, limit in rows:
        ok = None if limit is None or value is None else bool(value <= limit)
        out.append({"name": name, "measure": measure, "value_mm": value, "limit_mm": limit,
                    "ok": ok})
    return out


def _gouge_rows(res, grid, k, lines_map_a) -> list:
    """The worst gouge (exact, from the report) and the deepest node of each other gouge
    region of the analysis grid, deepest first (a region's deepest node: the first in C
    order among equal depths)."""
    rep = res.report
    g = rep.get("gouge") or {}
    rows = []
    w = g.get("worst")
    if w:
        rows.append({"x": w["x"], "y": w["y"], "z": w.get("z"), "value_um": w["depth_mm"] * 1e3,
                     "line": w.get("line"), "lines": w.get("lines") or
                     ([w["line"]] if w.get("line") else []), "exact": True})
    gm = getattr(res.gouges, "mask", None)
    dev = res.dev
    flat = np.flatnonzero(np.asarray(gm)) if gm is not None else np.zeros(0, np.int64)
    if flat.size:
        from scipy import ndimage
        gm = np.asarray(gm)
        ny, nx = gm.shape
        jj, ii = np.divmod(flat, nx)
        # the regions labelled on the gouge nodes' bounding box: the same regions, numbered
        # in the same (C) order as on the whole map
        j0, i0 = int(jj.min()), int(ii.min())
        box = (j0, i0)
        lab, n = ndimage.label(gm[j0:int(jj.max()) + 1, i0:int(ii.max()) + 1])
        if n:
            labs = lab[jj - j0, ii - i0]
            vals = np.asarray(dev.normal)[jj, ii]
            # per region its deepest node: sorted by region, depth, C order; the first of each
            order = np.lexsort((flat, vals, labs))
            ls = labs[order]
            first = order[np.r_[True, ls[1:] != ls[:-1]]]          # regions 1..n in order
            first = first[np.argsort(vals[first], kind="stable")]   # deepest first
            dxa = grid["dx"] * k
            wl = _label_at(lab, grid, dxa, w["x"], w["y"], box) if rows and w else None
            for q in first:
                j, i = int(jj[q]), int(ii[q])
                x, y = grid["x0"] + i * dxa, grid["y0"] + j * dxa
                if rows and any(math.hypot(x - r["x"], y - r["y"]) < 3 * dxa for r in rows[:1]):
                    continue
                if rows and w and labs[q] == wl:
                    continue
                ln = int(lines_map_a[j, i]) or None
                rows.append({"x": x, "y": y, "z": float(dev.design_z[j, i]),
                             "value_um": float(-dev.normal[j, i] * 1e3), "line": ln,
                             "lines": [ln] if ln else [], "exact": False})
                if len(rows) >= TABLE_ROWS:
                    break
    return rows


def _label_at(lab, grid, dxa, x, y, box=(0, 0)):
    """The region label at (x, y) mm (-1 for none); ``lab`` covers the analysis grid from node
    ``box`` (j0, i0) on."""
    i = int(round((x - grid["x0"]) / dxa)) - box[1]
    j = int(round((y - grid["y0"]) / dxa)) - box[0]
    if 0 <= j < lab.shape[0] and 0 <= i < lab.shape[1]:
        return lab[j, i] or -1
    return -1


def _map_peaks(smap, size: int, count: int):
    """Flat indices of the ``count`` highest positive nodes of ``smap`` (NaN: no value) that
    are the largest of the ``size`` x ``size`` window around them (clipped at the map's
    edges: ``scipy.ndimage.maximum_filter(mode="nearest")``'s peaks), highest first (C order
    among equal values; more than ``count`` where the last value is shared).

    A peak is the largest node of every block of ``size // 2 + 1`` nodes that holds it (the
    block lies in its window), so only the largest nodes of the blocks, in the order of the
    blocks' maxima, are tested against their windows."""
    a = np.asarray(smap)
    ny, nx = a.shape
    h = size // 2
    b = h + 1
    with np.errstate(invalid="ignore"):
        # along the rows first (contiguous: 15x faster than down the columns first)
        bm = np.fmax.reduceat(np.fmax.reduceat(a, np.arange(0, nx, b), axis=1),
                              np.arange(0, ny, b), axis=0)
        blocks = np.flatnonzero(bm.reshape(-1) > 0)
    blocks = blocks[np.argsort(-bm.reshape(-1)[blocks], kind="stable")]
    nbx = bm.shape[1]
    found = []          # (value, flat index)
    for q in blocks:
        v = bm.flat[q]
        if not np.isfinite(v):
            continue
        if len(found) >= count and v < found[count - 1][0]:
            break
        by, bx = divmod(int(q), nbx)
        sub = a[by * b:(by + 1) * b, bx * b:(bx + 1) * b]
        for jj, ii in zip(*np.nonzero(sub == v)):
            j, i = by * b + int(jj), bx * b + int(ii)
            win = a[max(0, j - h):j + h + 1, max(0, i - h):i + h + 1]
            with np.errstate(invalid="ignore"):
                if v >= np.fmax.reduce(win, axis=None):
                    found.append((v, j * nx + i))    # values in descending order
    found.sort(key=lambda t: (-t[0], t[1]))
    return [f for _, f in found]


def _scallop_rows(res, grid, k, lines_map_a) -> list:
    """The largest scallop (exact, from the report) and the highest node crests elsewhere
    (local maxima of the scallop map at least 2 mm apart), highest first."""
    rep = res.report
    sc = rep.get("scallop_mm") or {}
    rows = []
    at = sc.get("max_at")
    if sc.get("max") is not None and at:
        ml = sc.get("max_lines") or []
        rows.append({"x": at["x"], "y": at["y"], "z": at.get("z"), "value_um": sc["max"] * 1e3,
                     "line": ml[0] if ml else None, "lines": ml, "exact": True})
    smap = getattr(res.scallop, "map", None)
    if smap is None:
        return rows
    dxa = grid["dx"] * k
    smap = np.asarray(smap)
    size = max(3, int(round(2.0 / dxa)) | 1)
    nx = smap.shape[1]
    for f in _map_peaks(smap, size, 4 * TABLE_ROWS)[: 4 * TABLE_ROWS]:
        j, i = divmod(int(f), nx)
        x, y = grid["x0"] + i * dxa, grid["y0"] + j * dxa
        if any(math.hypot(x - r["x"], y - r["y"]) < 2.0 for r in rows):
            continue
        ln = int(lines_map_a[j, i]) or None
        rows.append({"x": x, "y": y, "z": float(res.dev.design_z[j, i]),
                     "value_um": float(smap[j, i] * 1e3), "line": ln, "lines": [ln] if ln else [],
                     "exact": False})
        if len(rows) >= TABLE_ROWS:
            break
    return rows


class _LinesAt:
    """``[j, i]``: the G-code line of the move that cut node (j, i) of the provenance map
    (0 for none), computed for the nodes asked for only."""

    def __init__(self, move_map, line_of_move):
        self.mv, self.lines = move_map, np.asarray(line_of_move)

    def __getitem__(self, key):
        return _line_of(self.mv[key], self.lines)


def _program_lines(report: dict, program=None) -> list:
    src = program if program is not None else report.get("program")
    if not src or not os.path.isfile(str(src)):
        return []
    with open(str(src), encoding="utf-8", errors="replace") as fh:
        return fh.read().splitlines()


def page_data(res, limits: dict | None = None) -> dict:
    """Everything the page shows, as one JSON-able dict (maps in µm)."""
    rep = res.report
    st = res.stock
    grid = rep["grid"]
    # the maps' stride (a tiled job analysed by tile keeps every k-th node of its maps)
    k = int(getattr(res, "analysis_stride", None) or (rep.get("analysis") or {}).get("stride", 1))
    dxa = grid["dx"] * k
    line_of_move = np.asarray(res.moves["line"])
    mv_a = np.asarray(st.move[::k, ::k])     # a tiled job's map is read strided, not whole
    z_a = np.asarray(st.z[::k, ::k])
    dev = res.dev
    ny, nx = dev.normal.shape
    mv_a = mv_a[:ny, :nx]
    z_a = z_a[:ny, :nx]
    lines_a = _LinesAt(mv_a, line_of_move)
    s = _step(ny, nx, MAP_CELLS)
    sel = (slice(None, None, s), slice(None, None, s))
    xs = (grid["x0"] + np.arange(0, nx, s) * dxa).round(4).tolist()
    ys = (grid["y0"] + np.arange(0, ny, s) * dxa).round(4).tolist()
    normal = dev.normal[sel]
    vertical = np.where(dev.inside[sel], dev.vertical[sel], np.nan)
    smap = res.scallop.map[sel] if res.scallop is not None else np.full(normal.shape, np.nan)
    limits = dict(limits or {})
    lim_um = {key: (None if v is None else v * 1e3) for key, v in limits.items()}
    s3 = _step(ny, nx, SURFACE_CELLS)
    z3 = np.where(dev.inside[::s3, ::s3], z_a[::s3, ::s3], np.nan)
    c3 = dev.normal[::s3, ::s3]
    prog = _program_lines(rep)
    vl_normal = _vlim(normal * 1e3, -(lim_um.get("max_gouge") or 0) or None,
                      lim_um.get("max_scallop"))
    vl_scallop = _vlim(smap * 1e3, lim_um.get("max_scallop"))
    vl_vertical = _vlim(vertical * 1e3)
    contours = {"normal": [], "scallop": []}
    for key, arr in (("normal", normal), ("scallop", smap)):
        for name, v in (("max_gouge", -1), ("max_scallop", 1)):
            L = lim_um.get(name)
            if L is None or (key == "scallop" and v < 0):
                continue
            cx, cy = limit_lines(xs, ys, arr * 1e3, v * L)
            contours[key].append({"name": ("gouge" if v < 0 else "scallop") +
                                  f" limit {v * L:+.1f} µm", "x": cx, "y": cy})
    g = rep.get("gouge") or {}
    sc = rep.get("scallop_mm") or {}
    marked = {}
    for ln in (g.get("lines") or []):
        marked[int(ln)] = "gouge"
    for ln in (sc.get("max_lines") or []):
        marked.setdefault(int(ln), "scallop")
    grows = _gouge_rows(res, grid, k, lines_a)
    srows = _scallop_rows(res, grid, k, lines_a)
    for r in grows:
        for ln in r["lines"]:
            marked.setdefault(int(ln), "gouge")
    for r in srows[:1]:
        for ln in r["lines"]:
            marked.setdefault(int(ln), "scallop")
    return {
        "mode": "design",
        "title": Path(str(rep.get("program") or "program")).name,
        "program_path": rep.get("program"),
        "design": rep.get("design"),
        "tool": rep.get("tool"),
        "grid": grid, "analysis_dx": dxa, "step": s, "dx_shown": dxa * s,
        "x": xs, "y": ys,
        "normal": _um(normal), "scallop": _um(smap), "vertical": _um(vertical),
        "lines": lines_a[sel].tolist(),
        "vlim": {"normal": vl_normal, "scallop": vl_scallop, "vertical": vl_vertical},
        "scale": {"normal": diverging_scale(vl_normal, lim_um.get("max_gouge"),
                                            lim_um.get("max_scallop")),
                  "scallop": diverging_scale(vl_scallop, None, lim_um.get("max_scallop")),
                  "vertical": diverging_scale(vl_vertical)},
        "limits_um": lim_um, "contours": contours,
        "surface": {"x": (grid["x0"] + np.arange(0, nx, s3) * dxa).round(4).tolist(),
                    "y": (grid["y0"] + np.arange(0, ny, s3) * dxa).round(4).tolist(),
                    "z": _rounded(z3, 4),
                    "c": _um(c3), "step": s3},
        "verdict": verdict(rep, limits if limits else None),
        "gouges": grows, "scallops": srows,
        "summary": {
            "normal_deviation_mm": rep.get("normal_deviation_mm"),
            "deviation_mm": rep.get("deviation_mm"),
            "scallop_mm": {key: sc.get(key) for key in ("max", "p99", "mean", "rms")},
            "gouge_cells": g.get("cells"),
            "moves": rep.get("moves"), "machining_time_s": rep.get("machining_time_s"),
            "nodes": (rep.get("stock") or {}).get("nodes"),
        },
        "program": prog,
        "marked": {str(key): v for key, v in sorted(marked.items())},
    }


def page_data_plain(res) -> dict:
    """What the page shows for a job without a design: the machined height map (hover: x, y,
    z and the G-code line and block of the move that cut the node), the 3-D surface coloured
    by its height, and the program listing with the rapids that cut material marked.  No
    deviation, no verdict (nothing to compare with)."""
    rep = res.report
    st = res.stock
    grid = dict(rep["grid"])
    dx = grid["dx"]
    trun = getattr(res, "tiled", None)
    if st is not None and not hasattr(st.z, "lazy"):
        z, mv = np.asarray(st.z), np.asarray(st.move)
    else:
        # a tiled job without the map in memory: its preview (every step-th node; the
        # provenance of those nodes is not kept, so their hover names no line)
        z = np.asarray(trun.preview)
        mv = np.full(z.shape, -1, np.int32)
        dx = dx * trun.step
        grid["dx"] = dx
    ny, nx = z.shape
    lines_full = np.asarray(res.moves["line"])
    s = _step(ny, nx, MAP_CELLS)
    zm = z[::s, ::s]
    lines = _line_of(mv[::s, ::s], lines_full)
    s3 = _step(ny, nx, SURFACE_CELLS)
    fin = np.isfinite(zm)
    zlo, zhi = (float(zm[fin].min()), float(zm[fin].max())) if fin.any() else (0.0, 1.0)
    marked = {}
    for c in rep.get("rapid_collisions") or []:
        if c.get("line"):
            marked[int(c["line"])] = "gouge"
    return {
        "mode": "plain",
        "title": Path(str(rep.get("program") or "program")).name,
        "program_path": rep.get("program"), "design": None, "tool": rep.get("tool"),
        "grid": grid, "analysis_dx": dx, "step": s, "dx_shown": dx * s,
        "x": (grid["x0"] + np.arange(0, nx, s) * dx).round(4).tolist(),
        "y": (grid["y0"] + np.arange(0, ny, s) * dx).round(4).tolist(),
        "height": _rounded(zm, 4), "lines": lines.tolist(), "zrange": [zlo, zhi],
        "surface": {"x": (grid["x0"] + np.arange(0, nx, s3) * dx).round(4).tolist(),
                    "y": (grid["y0"] + np.arange(0, ny, s3) * dx).round(4).tolist(),
                    "z": _rounded(z[::s3, ::s3], 4), "step": s3},
        "collisions": [{"line": c.get("line"), "depth_mm": c.get("depth_mm")}
                       for c in (rep.get("rapid_collisions") or [])[:TABLE_ROWS]],
        "summary": {"moves": rep.get("moves"), "machining_time_s": rep.get("machining_time_s"),
                    "nodes": (rep.get("stock") or {}).get("nodes")},
        "program": _program_lines(rep),
        "marked": {str(k): v for k, v in sorted(marked.items())},
    }


def _dumps(obj) -> str:
    from sim.output.report import _clean
    return json.dumps(_clean(obj), separators=(",", ":"), allow_nan=False).replace("</", "<\\/")


def render_html(data: dict) -> str:
    from plotly.offline import get_plotlyjs
    head = (f"<title>dexelmill report: {_html.escape(data['title'])}</title>")
    return (PAGE.replace("%%HEAD%%", head)
            .replace("%%PLOTLYJS%%", get_plotlyjs().replace("</script", "<\\/script"))
            .replace("%%DATA%%", _dumps(data)))


def write_html(path, res, limits: dict | None = None) -> dict:
    """Write report.html for a :class:`sim.pipeline.PipelineResult` (with a design analysis,
    or without one: the machined height map); returns ``{"bytes", "seconds", "map_step",
    "surface_step"}``."""
    t0 = time.perf_counter()
    data = page_data(res, limits) if res.dev is not None else page_data_plain(res)
    text = render_html(data)
    write_text(path, text)
    return {"bytes": len(text.encode()), "seconds": round(time.perf_counter() - t0, 3),
            "map_step": data["step"], "surface_step": data["surface"]["step"]}


PAGE = r"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
%%HEAD%%
<style>
body{font-family:system-ui,-apple-system,"Segoe UI",sans-serif;margin:0;color:#222;background:#fafafa}
header{background:#263238;color:#fff;padding:10px 18px}
header h1{font-size:18px;margin:0}
header p{margin:4px 0 0;font-size:13px;color:#cfd8dc}
main{padding:10px 18px}
section{background:#fff;border:1px solid #ddd;border-radius:4px;margin:10px 0;padding:8px 12px}
h2{font-size:15px;margin:4px 0 8px}
table{border-collapse:collapse;font-size:13px}
th,td{border-bottom:1px solid #e5e5e5;padding:3px 8px;text-align:right}
th{background:#f0f0f0}
td.t,th.t{text-align:left}
.pass{color:#fff;background:#2e7d32;padding:1px 6px;border-radius:3px}
.fail{color:#fff;background:#c62828;padding:1px 6px;border-radius:3px}
.none{color:#555}
.row{display:flex;flex-wrap:wrap;gap:12px}
.map{width:760px;height:560px}
.hist{width:380px;height:560px}
table.worst tbody tr{cursor:pointer}
table.worst tbody tr:hover{background:#e3f2fd}
table.worst tbody tr.sel{background:#bbdefb}
pre{font-size:12px;margin:0}
#context{background:#263238;color:#eceff1;padding:6px;min-height:40px;border-radius:3px;white-space:pre}
#listing{height:420px;overflow:auto;border:1px solid #ddd;background:#fcfcfc}
#listing div{white-space:pre;font-family:monospace;font-size:12px;padding:0 4px}
#listing div.gouge{background:#fce4ec;color:#ad1457;font-weight:bold}
#listing div.scallop{background:#fff8e1;color:#8d6e00}
#listing div.here{outline:2px solid #1976d2}
#listing span.n{display:inline-block;width:56px;color:#999;text-align:right;margin-right:8px}
.note{font-size:12px;color:#555}
</style></head><body>
<header><h1 id="title">dexelmill report</h1><p id="subtitle"></p></header>
<main>
<section class="plain-only" id="plain-section"><h2>Machined surface (no design given)</h2>
<p class="note" id="plain-note"></p>
<div class="row"><div id="map-height" class="map"></div></div></section>

<section class="design-only" id="verdict-section"><h2>Verdict per limit</h2><table id="verdict"><thead><tr>
<th class="t">quantity</th><th class="t">measure</th><th>value</th><th>limit</th><th>verdict</th>
</tr></thead><tbody></tbody></table><p class="note" id="summary"></p></section>

<section class="design-only"><h2>Deviation along the design normal (machined &minus; design; blue: gouge, red: material left)</h2>
<div class="row"><div id="map-normal" class="map"></div><div id="hist-normal" class="hist"></div></div>
<p class="note" id="map-note"></p></section>

<section class="design-only"><h2>Worst places (click a row: the maps zoom there and the program lines around it show)</h2>
<div class="row"><div><h2>Gouges (depth along the normal)</h2>
<table class="worst" id="gouge-table"><thead><tr><th>#</th><th>x [mm]</th><th>y [mm]</th><th>depth [µm]</th><th>G-code line</th><th class="t">how found</th></tr></thead><tbody></tbody></table></div>
<div><h2>Scallops (height along the normal)</h2>
<table class="worst" id="scallop-table"><thead><tr><th>#</th><th>x [mm]</th><th>y [mm]</th><th>height [µm]</th><th>G-code line</th><th class="t">how found</th></tr></thead><tbody></tbody></table></div></div>
<h2>Program around the selected place</h2><pre id="context">(click a row above)</pre></section>

<section class="design-only"><h2>Scallop height in the finished region (along the design normal)</h2>
<div id="map-scallop" class="map"></div></section>

<section><h2 id="surface-title">3-D machined surface coloured by the normal deviation (drag to turn, scroll to zoom)</h2>
<div id="surface" style="width:1000px;height:640px"></div></section>

<section class="design-only"><h2>Vertical deviation (machined z &minus; design z; large on steep walls, not the measure the limits use)</h2>
<div id="map-vertical" class="map"></div></section>

<section><h2>Program listing <span class="design-only">(<span style="background:#fce4ec;color:#ad1457">gouged</span>,
<span style="background:#fff8e1;color:#8d6e00">largest scallop</span>)</span><span class="plain-only">(<span
style="background:#fce4ec;color:#ad1457">rapid moves that cut material</span>)</span></h2><div id="listing"></div></section>
</main>
<script>%%PLOTLYJS%%</script>
<script type="application/json" id="report-data">%%DATA%%</script>
<script>
"use strict";
const D = JSON.parse(document.getElementById("report-data").textContent);
const DESIGN = D.mode === "design";
document.querySelectorAll(DESIGN ? ".plain-only" : ".design-only").forEach(e => e.remove());
const fmt = (v, d) => (v === null || v === undefined) ? "n/a" : Number(v).toFixed(d);
const um = v => (v === null || v === undefined) ? "n/a" : (1000 * v).toFixed(1) + " µm";
const nth = k => k === 1 ? "every node" : "every " + k + (k % 10 === 2 && k % 100 !== 12 ? "nd"
  : k % 10 === 3 && k % 100 !== 13 ? "rd" : "th") + " node";
document.getElementById("title").textContent = "dexelmill report: " + D.title;
document.getElementById("subtitle").textContent =
  "program " + (D.program_path || "?") + " · design " + (D.design || "none") + " · grid " +
  D.grid.nx + " × " + D.grid.ny + " nodes at " + D.grid.dx + " mm";

// verdict
if (DESIGN) (function () {
  const tb = document.querySelector("#verdict tbody");
  for (const r of D.verdict) {
    const tr = document.createElement("tr");
    const v = r.ok === null ? '<span class="none">no limit given</span>'
            : (r.ok ? '<span class="pass">PASS</span>' : '<span class="fail">FAIL</span>');
    tr.innerHTML = `<td class="t">${r.name}</td><td class="t">${r.measure}</td>` +
      `<td>${um(r.value_mm)}</td><td>${r.limit_mm === null ? "–" : um(r.limit_mm)}</td><td>${v}</td>`;
    tb.appendChild(tr);
  }
  const s = D.summary, nd = s.normal_deviation_mm || {}, vd = s.deviation_mm || {};
  document.getElementById("summary").textContent =
    `normal deviation: max excess ${um(nd.max_excess)}, max gouge ${um(nd.max_gouge)}, ` +
    `rms ${um(nd.rms)} · scallop max ${um(s.scallop_mm.max)}, p99 ${um(s.scallop_mm.p99)} · ` +
    `vertical deviation (not used by the limits): max excess ${um(vd.max_excess)}, ` +
    `max gouge ${um(vd.max_gouge)} · gouge cells ${s.gouge_cells} · ` +
    `${s.moves ? s.moves.total : "?"} moves, machining time ${fmt(s.machining_time_s / 60, 1)} min`;
  document.getElementById("map-note").textContent =
    `Maps show ${nth(D.step)} of the ${D.analysis_dx} mm analysis grid ` +
    `(${D.dx_shown.toFixed(3)} mm apart); each cell is a real node with its own value and the ` +
    `move that cut it. Grey: outside the design. Colour scale: ` +
    (D.limits_um.max_gouge && D.limits_um.max_gouge < D.vlim.normal ? `magenta below −${D.limits_um.max_gouge.toFixed(1)} µm (gouge limit); ` : "") +
    (D.limits_um.max_scallop && D.limits_um.max_scallop < D.vlim.normal ? `yellow above ${D.limits_um.max_scallop.toFixed(1)} µm (scallop limit); ` : "") +
    `black lines: the limits as contours (where the data reach them). Limits: ` +
    (D.limits_um.max_gouge ? `gouge ${D.limits_um.max_gouge.toFixed(1)} µm, ` : "") +
    (D.limits_um.max_scallop ? `scallop ${D.limits_um.max_scallop.toFixed(1)} µm` : "none given");
})();

// hover texts: line and block of the move that cut each node
const P = D.program;
function blockText(ln) {
  if (!ln) return "not cut by the program";
  const t = (P[ln - 1] || "").trim();
  return "G-code line " + ln + ": " + (t.length > 60 ? t.slice(0, 60) + "…" : t);
}
const HOVER = D.lines.map(row => row.map(blockText));

// a tall part is shown a quarter turn clockwise (y to the right, x down: a rotation, not a
// mirror image), so that its maps are wide; S(x, y) -> the screen axes' coordinates
const TURN = (D.x[D.x.length - 1] - D.x[0]) < 0.6 * (D.y[D.y.length - 1] - D.y[0]);
const transpose = a => a.length ? a[0].map((_, i) => a.map(r => r[i])) : a;
const S = (x, y) => TURN ? [y, x] : [x, y];
const SX = TURN ? D.y : D.x, SY = TURN ? D.x : D.y;
const onScreen = a => TURN ? transpose(a) : a;
const HOVER_S = onScreen(HOVER);
const XY = TURN ? "x %{y:.3f} mm, y %{x:.3f} mm" : "x %{x:.3f} mm, y %{y:.3f} mm";
function mapAxes() {
  return {xaxis: {title: {text: TURN ? "y [mm]  (map turned a quarter turn clockwise: y to the right, x down)"
                                     : "x [mm]"}, constrain: "domain"},
          yaxis: {title: {text: TURN ? "x [mm]" : "y [mm]"}, scaleanchor: "x", scaleratio: 1,
                  constrain: "domain", autorange: TURN ? "reversed" : true}};
}
function sizeMap(div) {   // the plot area at the part's aspect ratio, wide parts wider
  const a = (SX[SX.length - 1] - SX[0]) / Math.max(SY[SY.length - 1] - SY[0], 1e-9);
  const w = a > 1.4 ? 1150 : 760;
  const el = document.getElementById(div);
  el.style.width = w + "px";
  el.style.height = Math.round(Math.min(720, Math.max(340, (w - 170) / a + 140))) + "px";
}

function mapFigure(div, key, label, limits) {
  sizeMap(div);
  const traces = [{
    type: "heatmap", x: SX, y: SY, z: onScreen(D[key]), text: HOVER_S, colorscale: D.scale[key],
    zmin: -D.vlim[key], zmax: D.vlim[key], zsmooth: false, hoverongaps: false,
    colorbar: {title: {text: label + " [µm]", side: "right"}},
    hovertemplate: XY + "<br>" + label + " %{z:.1f} µm<br>%{text}<extra></extra>",
  }];
  for (const C of (D.contours[key] || [])) {
    traces.push({type: "scatter", mode: "lines", x: TURN ? C.y : C.x, y: TURN ? C.x : C.y, name: C.name,
      line: {color: "black", width: 1.2}, hoverinfo: "skip", connectgaps: false});
  }
  const mk = (rows, name, sym, col) => ({type: "scatter", mode: "markers", name: name,
    x: rows.slice(0, 1).map(r => S(r.x, r.y)[0]), y: rows.slice(0, 1).map(r => S(r.x, r.y)[1]),
    marker: {symbol: sym, size: 14, color: col, line: {width: 2, color: "black"}},
    hovertemplate: name + "<br>" + XY + "<extra></extra>"});
  if (key !== "vertical") {
    if (D.gouges.length > 1) traces.push({type: "scatter", mode: "markers", name: "other gouges",
      x: D.gouges.slice(1).map(r => S(r.x, r.y)[0]), y: D.gouges.slice(1).map(r => S(r.x, r.y)[1]),
      marker: {symbol: "circle-open", size: 10, color: GOUGE, line: {width: 2}},
      hovertemplate: "gouge<br>" + XY + "<extra></extra>"});
    if (D.gouges.length) traces.push(mk(D.gouges, "worst gouge " + D.gouges[0].value_um.toFixed(1) + " µm", "x", GOUGE));
    if (D.scallops.length) traces.push(mk(D.scallops, "max scallop " + D.scallops[0].value_um.toFixed(1) + " µm", "cross", "#00c853"));
  }
  const layout = Object.assign({margin: {l: 60, r: 10, t: 30, b: 50},
    legend: {orientation: "h", x: 0, y: 1.02, yanchor: "bottom", font: {size: 11}},
    hovermode: "closest", plot_bgcolor: "#d9d9d9"}, mapAxes());
  return Plotly.newPlot(div, traces, layout, {responsive: false, displaylogo: false,
                                              scrollZoom: true});
}
const GOUGE = "#ff00ff";
const LIM = D.limits_um || {};
const nlim = [], slim = [];
if (LIM.max_gouge) nlim.push({v: -LIM.max_gouge, name: "gouge limit −" + LIM.max_gouge.toFixed(1) + " µm"});
if (LIM.max_scallop) { nlim.push({v: LIM.max_scallop, name: "scallop limit " + LIM.max_scallop.toFixed(1) + " µm"});
                       slim.push({v: LIM.max_scallop, name: "scallop limit " + LIM.max_scallop.toFixed(1) + " µm"}); }
const ready = [];
const T0 = performance.now(); const TIMES = {};
const timed = (name, p) => { ready.push(p.then(() => { TIMES[name] = performance.now() - T0; })); };
if (DESIGN) {
  timed("normal", mapFigure("map-normal", "normal", "normal deviation", nlim));
  timed("scallop", mapFigure("map-scallop", "scallop", "scallop height", slim));
  timed("vertical", mapFigure("map-vertical", "vertical", "vertical deviation", []));
} else {
  // no design: the machined height map, hover with the line that cut each node
  const s = D.summary;
  document.getElementById("plain-note").textContent =
    `Height z of the machined surface at ${nth(D.step)} of the ${D.grid.dx} mm grid ` +
    `(${D.dx_shown.toFixed(3)} mm apart; each cell a real node). Hover a point: x, y, z and ` +
    `the G-code line and block of the move that cut it. ${s.moves ? s.moves.total : "?"} moves, ` +
    `machining time ${fmt(s.machining_time_s / 60, 1)} min. ` +
    (D.collisions.length ? `Rapid moves that cut material: lines ` +
      D.collisions.map(c => c.line).join(", ") + ". " : "No rapid move cut material. ") +
    "Give --design to compare with a design: deviation, scallops, gouges, verdicts.";
  sizeMap("map-height");
  timed("height", Plotly.newPlot("map-height", [{type: "heatmap", x: SX, y: SY, z: onScreen(D.height),
    text: HOVER_S, colorscale: "Viridis", zmin: D.zrange[0], zmax: D.zrange[1], zsmooth: false,
    hoverongaps: false, colorbar: {title: {text: "height z [mm]", side: "right"}},
    hovertemplate: XY + "<br>z %{z:.4f} mm<br>%{text}<extra></extra>"}],
    Object.assign({margin: {l: 60, r: 10, t: 30, b: 50},
     hovermode: "closest", plot_bgcolor: "#d9d9d9"}, mapAxes()),
    {responsive: false, displaylogo: false, scrollZoom: true}));
}

// histogram of the normal deviation in the design footprint (under a wide map: as wide)
if (DESIGN) (function () {
  const m = document.getElementById("map-normal"), h = document.getElementById("hist-normal");
  if (parseInt(m.style.width) > 1000) { h.style.width = m.style.width; h.style.height = "320px"; }
  const v = [];
  for (const row of D.normal) for (const x of row) if (x !== null) v.push(x);
  const sh = [];
  for (const L of nlim) sh.push({type: "line", x0: L.v, x1: L.v, yref: "paper", y0: 0, y1: 1,
                                 line: {color: "black", dash: "dash"}});
  ready.push(Plotly.newPlot("hist-normal", [{type: "histogram", x: v, nbinsx: 80,
    marker: {color: "#5c6bc0"}, hovertemplate: "%{x} µm: %{y} nodes<extra></extra>"}],
    {margin: {l: 60, r: 10, t: 30, b: 50}, shapes: sh, bargap: 0,
     xaxis: {title: {text: "normal deviation [µm]"}}, yaxis: {title: {text: "nodes shown"}, type: "log"},
     title: {text: "nodes in the design footprint", font: {size: 12}}},
    {displaylogo: false, displayModeBar: false}));
})();

// 3-D surface
(function () {
  const S = D.surface;
  const col = DESIGN ? {surfacecolor: S.c, colorscale: D.scale.normal, cmin: -D.vlim.normal,
    cmax: D.vlim.normal, colorbar: {title: {text: "normal deviation [µm]", side: "right"}},
    hovertemplate: "x %{x:.2f} mm, y %{y:.2f} mm, z %{z:.3f} mm<br>%{surfacecolor:.1f} µm<extra></extra>"}
    : {colorscale: "Viridis", colorbar: {title: {text: "height z [mm]", side: "right"}},
       hovertemplate: "x %{x:.2f} mm, y %{y:.2f} mm, z %{z:.3f} mm<extra></extra>"};
  if (!DESIGN) document.getElementById("surface-title").textContent =
    "3-D machined surface coloured by its height (drag to turn, scroll to zoom)";
  ready.push(Plotly.newPlot("surface", [Object.assign({type: "surface", x: S.x, y: S.y, z: S.z,
    lighting: {ambient: 0.55, diffuse: 0.7, specular: 0.15, roughness: 0.6}}, col)],
    {margin: {l: 0, r: 0, t: 0, b: 0},
     scene: {aspectmode: "data", xaxis: {title: {text: "x [mm]"}}, yaxis: {title: {text: "y [mm]"}},
             zaxis: {title: {text: "z [mm]"}}, camera: {eye: {x: -0.9, y: -1.4, z: 1.0}}}},
    {displaylogo: false}));
})();

// program listing
(function () {
  const L = document.getElementById("listing");
  const frag = document.createDocumentFragment();
  for (let i = 0; i < P.length; i++) {
    const d = document.createElement("div");
    d.id = "L" + (i + 1);
    const cls = D.marked[String(i + 1)];
    if (cls) d.className = cls;
    const n = document.createElement("span"); n.className = "n"; n.textContent = i + 1;
    d.appendChild(n); d.appendChild(document.createTextNode(P[i]));
    frag.appendChild(d);
  }
  L.appendChild(frag);
  if (!P.length) L.textContent = "(program text not available)";
})();

function showLines(ln) {
  const ctx = document.getElementById("context");
  if (!ln) { ctx.textContent = "(no move cut this place)"; return; }
  const out = [];
  for (let i = Math.max(1, ln - 4); i <= Math.min(P.length, ln + 4); i++)
    out.push((i === ln ? "▶ " : "  ") + String(i).padStart(6) + "  " + P[i - 1]);
  ctx.textContent = out.join("\n");
  document.querySelectorAll("#listing div.here").forEach(e => e.classList.remove("here"));
  const el = document.getElementById("L" + ln);
  if (el) { el.classList.add("here"); el.parentNode.scrollTop = el.offsetTop - el.parentNode.offsetTop - 100; }
}

function zoomTo(x, y) {
  const w = Math.max(1.0, 12 * D.dx_shown);
  for (const id of ["map-normal", "map-scallop", "map-vertical", "map-height"])
    if (document.getElementById(id)) {
      const [a, b] = S(x, y);
      Plotly.relayout(id, {"xaxis.range": [a - w, a + w],
                           "yaxis.range": TURN ? [b + w, b - w] : [b - w, b + w]});
    }
}

function fillTable(id, rows) {
  const tb = document.querySelector("#" + id + " tbody");
  rows.forEach((r, k) => {
    const tr = document.createElement("tr");
    tr.dataset.x = r.x; tr.dataset.y = r.y; tr.dataset.line = r.line || "";
    tr.innerHTML = `<td>${k + 1}</td><td>${fmt(r.x, 3)}</td><td>${fmt(r.y, 3)}</td>` +
      `<td>${fmt(r.value_um, 1)}</td><td>${r.line || "–"}</td>` +
      `<td class="t">${r.exact ? "exact, on the machined surface" : "deepest node of its region"}</td>`;
    tr.addEventListener("click", () => {
      document.querySelectorAll("table.worst tr.sel").forEach(e => e.classList.remove("sel"));
      tr.classList.add("sel");
      zoomTo(r.x, r.y); showLines(r.line);
    });
    tb.appendChild(tr);
  });
  if (!rows.length) tb.innerHTML = '<tr><td colspan="6" class="t">none</td></tr>';
}
if (DESIGN) { fillTable("gouge-table", D.gouges); fillTable("scallop-table", D.scallops); }
Promise.all(ready).then(() => { document.body.dataset.ready = "1";
  document.body.dataset.times = JSON.stringify(TIMES); });
</script></body></html>
"""
