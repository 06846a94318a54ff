"""report.json (keys per DESIGN.md) and the deviation / scallop images (matplotlib)."""
from __future__ import annotations

import json
import math

import numpy as np

from sim.output import atomic_path, write_text

FIG_SIZE_IN = (8.0, 6.0)
FIG_DPI = 100            # images are exactly 800 x 600 pixels
MAX_IMAGE_NODES = 1200   # per axis; larger maps are reduced by block extremes


def _reduce(data, mask=None, max_nodes: int = MAX_IMAGE_NODES):
    """Down-sample a map for display keeping the extreme (largest |value|) in each block."""
    ny, nx = data.shape
    s = max(1, int(math.ceil(max(ny, nx) / max_nodes)))
    if s == 1:
        return data, mask, 1
    my, mx = (ny // s) * s, (nx // s) * s
    rows = data[:my, :mx].reshape(my // s, s, mx)
    # block maxima and minima ignoring NaN (fmax/fmin; over the s rows first, contiguous),
    # then the larger in magnitude (all-NaN blocks stay NaN); no transposed copy of the map
    hi = np.fmax.reduce(np.fmax.reduce(rows, axis=1).reshape(my // s, mx // s, s), axis=2)
    lo = np.fmin.reduce(np.fmin.reduce(rows, axis=1).reshape(my // s, mx // s, s), axis=2)
    with np.errstate(invalid="ignore"):
        red = np.where(np.abs(lo) > np.abs(hi), lo, hi)
    m = None
    if mask is not None:
        m = mask[:my, :mx].reshape(my // s, s, mx // s, s).any(axis=(1, 3))
    return red, m, s


def save_map_png(path, data_mm, x0, y0, dx, title: str, label: str = "deviation [µm]",
                 gouge_mask=None, worst=None, extra_points=None, vlim_um: float | None = None):
    """Diverging map (µm) centred on zero, colour bar, axes in mm, title with extremes."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    data = np.asarray(data_mm, float)
    red, gm, s = _reduce(data, gouge_mask)
    um = red * 1000.0
    fin = np.isfinite(um)
    if vlim_um is None:
        if fin.any():
            lo, hi = np.percentile(um[fin], [0.5, 99.5])
            vlim_um = max(abs(lo), abs(hi), 0.1)
        else:
            vlim_um = 1.0
    ny, nx = data.shape
    extent = (x0 - dx / 2, x0 + (nx - 0.5) * dx, y0 - dx / 2, y0 + (ny - 0.5) * dx)
    fig, ax = plt.subplots(figsize=FIG_SIZE_IN, dpi=FIG_DPI)
    cmap = matplotlib.colormaps["RdBu_r"].with_extremes(bad="#d9d9d9")
    im = ax.imshow(np.ma.masked_invalid(um), origin="lower", extent=extent, cmap=cmap,
                   norm=TwoSlopeNorm(0.0, -vlim_um, vlim_um), interpolation="nearest",
                   aspect="equal")
    cb = fig.colorbar(im, ax=ax, shrink=0.85, extend="both")
    cb.set_label(label)
    if gm is not None and gm.any():
        ys_ = y0 + (np.arange(gm.shape[0]) * s + (s - 1) / 2) * dx
        xs_ = x0 + (np.arange(gm.shape[1]) * s + (s - 1) / 2) * dx
        ax.contour(xs_, ys_, gm.astype(float), levels=[0.5], colors="black", linewidths=1.2)
        ax.plot([], [], color="black", lw=1.2, label="gouge (outline)")
    if worst:
        ax.plot([worst["x"]], [worst["y"]], marker="x", color="magenta", ms=12, mew=2.5,
                label=f"worst gouge {worst['depth_mm'] * 1000:.1f} µm"
                      + (f" (line {worst['line']})" if worst.get("line") else ""))
    if extra_points:
        for (px, py, lab) in extra_points:
            ax.plot([px], [py], marker="+", color="darkgreen", ms=12, mew=2, label=lab)
    if (gm is not None and gm.any()) or worst or extra_points:
        ax.legend(loc="upper right", fontsize=8, framealpha=0.8)
    ax.set_xlabel("x [mm]")
    ax.set_ylabel("y [mm]")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=FIG_DPI)
    plt.close(fig)


def _fmt_um(v):
    return "n/a" if v is None else f"{v * 1000:.1f} µm"


def deviation_image(path, dev_maps, gouges, grid, vstats):
    title = (f"vertical deviation (machined − design)\nmax excess {_fmt_um(vstats['max_excess'])}, "
             f"max gouge {_fmt_um(vstats['max_gouge'])}"
             + (f", {gouges.cells} gouge cells" if gouges is not None and gouges.cells else ""))
    save_map_png(path, dev_maps.vertical, grid["x0"], grid["y0"], grid["dx"], title,
                 gouge_mask=None if gouges is None else gouges.mask,
                 worst=None if gouges is None else gouges.worst)


def scallop_image(path, dev_maps, scallop, gouges, grid):
    data = np.where(scallop.region, dev_maps.normal, np.nan)
    title = (f"normal deviation in the finished region\nscallop max {_fmt_um(scallop.max)}, "
             f"p99 {_fmt_um(scallop.p99)}, mean {_fmt_um(scallop.mean)}")
    pts = None
    if scallop.max_xy is not None:
        pts = [(scallop.max_xy[0], scallop.max_xy[1], f"max scallop {_fmt_um(scallop.max)}")]
    save_map_png(path, data, grid["x0"], grid["y0"], grid["dx"], title,
                 label="normal deviation [µm]",
                 gouge_mask=None if gouges is None else (gouges.mask & scallop.region),
                 worst=None, extra_points=pts)


def _clean(o):
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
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
