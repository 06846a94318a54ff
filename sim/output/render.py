"""render.png: the machined surface as a shaded relief, coloured by the normal deviation.

A plan view of the height map, hill-shaded (``matplotlib.colors.LightSource``, light from the
north-west) so the form, the passes and the scallops read as relief, and coloured by the normal
deviation on a diverging map centred on zero (colour bar in µm); nodes deeper than the gouge
tolerance are magenta; a scale bar in mm.  The view is cropped to the design's footprint and
the frame has the part's aspect ratio, so the part fills it.  Without a design the colours
are the height.

The map is reduced in the caller to at most one node per pixel of the picture (block means;
the gouge test uses each block's deepest node, so a gouge a node wide still shows) and drawn
as one image (``imshow``): a fraction of a second of drawing, where the earlier orthographic
3-D quad mesh took 1.5-3 s and hid the gouges behind the form.

:func:`render_job` builds the (small, picklable) job and :func:`draw_render_png` draws it.
``simulate`` hands the job to its image child process (:class:`sim.output.report.ImageWorker`,
started at the beginning of the job, so Python's start-up and matplotlib's import overlap
the sweep); :func:`render_surface` / :func:`start_render` draw it in a child process of their
own (``python -m sim.output.render JOB.pkl OUT.png``).  On any failure a warning is issued
and ``render_surface`` / ``RenderJob.wait`` return False.
"""
from __future__ import annotations

import math
import os
import pickle
import subprocess
import sys
import tempfile
import warnings

import numpy as np

RENDER_MAP_PX = 800         # the map's longer side; the frame is sized around it
RENDER_DPI = 100
# layout in inches: title band, margins, colour bar and its label
_TOP, _BOTTOM, _LEFT, _RIGHT_PAD = 0.72, 0.12, 0.12, 0.12
_CB_GAP, _CB_W, _CB_LAB = 0.18, 0.22, 0.85
_MIN_W, _MIN_H = 6.0, 3.5   # the title and the colour bar need this much (in)


def render_layout(width_mm: float, height_mm: float, map_px: int = RENDER_MAP_PX,
                  dpi: int = RENDER_DPI):
    """(figure size (in), map axes rectangle, colour-bar rectangle (fractions), map size in
    pixels (w, h)): the map at the part's aspect ratio, its longer side ``map_px`` pixels, and
    the frame around it (title band above, colour bar right), so the part fills the frame."""
    aspect = min(max(width_mm / max(height_mm, 1e-9), 0.1), 10.0)
    side = map_px / dpi
    map_w, map_h = (side, side / aspect) if aspect >= 1 else (side * aspect, side)
    extra_w = _LEFT + _CB_GAP + _CB_W + _CB_LAB + _RIGHT_PAD
    W = max(map_w + extra_w, _MIN_W)
    H = max(_TOP + map_h + _BOTTOM, _MIN_H)
    # the map centred in the space left of the colour bar, vertically in its band
    x_map = _LEFT + (W - extra_w - map_w) / 2
    y_map = _BOTTOM + (H - _TOP - _BOTTOM - map_h) / 2
    f = lambda x0, y0, w, h: [x0 / W, y0 / H, w / W, h / H]  # noqa: E731
    ax_map = f(x_map, y_map, map_w, map_h)
    cb_h = max(map_h, 2.5)
    ax_cb = f(x_map + map_w + _CB_GAP, _BOTTOM + (H - _TOP - _BOTTOM - cb_h) / 2, _CB_W, cb_h)
    return (W, H), ax_map, ax_cb, (int(map_w * dpi), int(map_h * dpi))


def _block_stats(a, s):
    """(mean, min) of the finite values in s x s blocks (the last blocks may be partial;
    all-NaN blocks give NaN)."""
    a = np.asarray(a, dtype=np.float64)
    if s == 1:
        return a, a
    ny, nx = a.shape
    my, mx = -(-ny // s) * s, -(-nx // s) * s
    if (my, mx) != (ny, nx):
        a = np.pad(a, ((0, my - ny), (0, mx - nx)), constant_values=np.nan)
    b = a.reshape(my // s, s, mx // s, s)
    fin = np.isfinite(b)
    n = fin.sum(axis=(1, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(fin, b, 0.0).sum(axis=(1, 3)) / n
        lo = np.fmin.reduce(np.fmin.reduce(b, axis=3), axis=1)
    mean[n == 0] = np.nan
    return mean, lo


def render_job(path, z, x0, y0, dx, deviation=None, gouge_mm: float | None = None,
               map_px: int = RENDER_MAP_PX, z_exaggeration: float = 1.0,
               label: str = "normal deviation [µm]") -> dict:
    """Everything :func:`draw_render_png` needs, the maps cropped to the design's footprint
    (the finite deviation; without one, the whole stock) and reduced to at most one node per
    pixel of the map: small, so it can be drawn in another process.

    ``deviation`` (mm, full grid: an array or anything ``np.asarray`` materialises)."""
    z = np.asarray(z)
    ny, nx = z.shape
    dv = None
    if deviation is not None:
        dv = np.asarray(deviation, dtype=np.float64)
        if dv.shape != z.shape:
            raise ValueError(f"deviation {dv.shape} and height map {z.shape} differ")
        fin = np.isfinite(dv)
        rows, cols = np.flatnonzero(fin.any(axis=1)), np.flatnonzero(fin.any(axis=0))
        if rows.size == 0:
            dv = None
    if dv is None:
        fin = np.isfinite(z)
        rows, cols = np.flatnonzero(fin.any(axis=1)), np.flatnonzero(fin.any(axis=0))
        if rows.size == 0:
            rows, cols = np.arange(ny), np.arange(nx)
    j0, j1, i0, i1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    zc = z[j0:j1, i0:i1]
    w_mm, h_mm = (i1 - i0) * dx, (j1 - j0) * dx
    _, _, _, (pw, ph) = render_layout(w_mm, h_mm, map_px)
    s = max(1, int(math.ceil(max((j1 - j0) / max(ph, 1), (i1 - i0) / max(pw, 1)))))
    if dv is not None:
        dc = dv[j0:j1, i0:i1]
        cv, lo = _block_stats(dc, s)
        zz, _ = _block_stats(np.where(np.isfinite(dc), zc, np.nan), s)   # footprint only
    else:
        zz, _ = _block_stats(zc, s)
        cv = lo = None
    f32 = lambda a: None if a is None else np.asarray(a, np.float32)  # noqa: E731
    return {"kind": "render", "path": str(path), "z": f32(zz * z_exaggeration), "c": f32(cv),
            "low": f32(lo), "s": s, "x0": float(x0 + i0 * dx), "y0": float(y0 + j0 * dx),
            "dx": float(dx), "ny": j1 - j0, "nx": i1 - i0, "map_px": int(map_px),
            "gouge_mm": None if gouge_mm is None else float(gouge_mm), "label": label}


def _nice(x: float) -> float:
    e = 10 ** math.floor(math.log10(x))
    for m in (1, 2, 5, 10):
        if m * e >= x:
            return m * e
    return 10 * e


def draw_render_png(job: dict) -> None:
    """Draw and write (atomically) the picture of a :func:`render_job`."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.colors import LightSource, Normalize, to_rgb
    from matplotlib.patches import Rectangle

    from cam.fileio import atomic_path
    from sim.output.report import GOUGE_COLOUR

    zz = np.asarray(job["z"], np.float64)
    s, dx = job["s"], job["dx"]
    x0, y0, nx, ny = job["x0"], job["y0"], job["nx"], job["ny"]
    gouge = job.get("gouge_mm")
    has_dev = job.get("c") is not None
    zfin = np.isfinite(zz)
    if has_dev:
        um = np.asarray(job["c"], np.float64) * 1000.0
        fin = np.isfinite(um)
        vlim = 1.0
        if fin.any():
            lo_, hi_ = np.percentile(um[fin], [0.5, 99.5])
            vlim = max(abs(lo_), abs(hi_), 1.0)
        norm = Normalize(-vlim, vlim)           # diverging, centred on zero
        cmap = matplotlib.colormaps["RdBu_r"]
        val, label = um, job["label"]
    else:
        fin = zfin
        zmin, zmax = (float(zz[fin].min()), float(zz[fin].max())) if fin.any() else (0.0, 1.0)
        norm = Normalize(zmin, zmax if zmax > zmin else zmin + 1e-3)
        cmap = matplotlib.colormaps["cividis"]
        val, label = zz, "height z [mm]"
    rgb = cmap(norm(np.where(fin, val, norm.vmin)))[..., :3]
    # hillshading: the relief of the machined surface (light from the north-west)
    zf = np.where(zfin, zz, np.nanmin(zz) if zfin.any() else 0.0)
    step = s * dx
    ls = LightSource(azdeg=315, altdeg=45)
    shaded = ls.shade_rgb(rgb, zf, fraction=1.0, blend_mode="soft", vert_exag=1.0,
                          dx=step, dy=step)
    gm = np.zeros(zz.shape, bool)
    if has_dev and gouge is not None and job.get("low") is not None:
        with np.errstate(invalid="ignore"):
            gm = np.isfinite(job["low"]) & (np.asarray(job["low"]) < -gouge)
        shaded[gm] = to_rgb(GOUGE_COLOUR)       # unshaded: a colour no one can miss
    rgba = np.concatenate([shaded, np.where(fin | zfin, 1.0, 0.0)[..., None]], axis=-1)

    w_mm, h_mm = nx * dx, ny * dx
    (W, H), r_map, r_cb, _ = render_layout(w_mm, h_mm, job.get("map_px", RENDER_MAP_PX))
    fig = plt.figure(figsize=(W, H), dpi=RENDER_DPI)
    ax = fig.add_axes(r_map)
    extent = (x0 - dx / 2, x0 + (nx - 0.5) * dx, y0 - dx / 2, y0 + (ny - 0.5) * dx)
    ax.imshow(rgba, origin="lower", extent=(extent[0], extent[0] + zz.shape[1] * step,
                                            extent[2], extent[2] + zz.shape[0] * step),
              interpolation="nearest", aspect="equal")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_facecolor("#e6e6e6")
    for sp in ax.spines.values():   # a dark frame (tests find the map by it)
        sp.set_color("#333333")
    ax.set_xticks([])
    ax.set_yticks([])
    if gm.any():
        jj, ii = np.nonzero(gm)
        if len(jj) <= 400:   # small gouges: ringed as well
            ax.scatter(extent[0] + (ii + 0.5) * step, extent[2] + (jj + 0.5) * step, s=70,
                       facecolors="none", edgecolors=GOUGE_COLOUR, linewidths=1.5)
    # scale bar: a round length, bottom left, on a white box
    L = _nice(0.2 * w_mm)
    pad = 0.03 * min(w_mm, h_mm)
    bx, by = extent[0] + 2 * pad, extent[2] + 2 * pad
    ax.add_patch(Rectangle((bx - pad, by - pad), L + 2 * pad, 0.07 * h_mm + 2 * pad,
                           facecolor="white", edgecolor="none", alpha=0.8, zorder=3))
    ax.plot([bx, bx + L], [by, by], color="black", lw=4, solid_capstyle="butt", zorder=4)
    ax.text(bx + L / 2, by + 0.015 * h_mm, f"{L:g} mm", ha="center", va="bottom", fontsize=10,
            zorder=4)
    cax = fig.add_axes(r_cb)
    sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
    cb = fig.colorbar(sm, cax=cax, extend="both" if has_dev else "neither")
    cb.set_label(label)
    view = (f"plan view of {w_mm:.1f} × {h_mm:.1f} mm (x right, y up), shaded relief "
            "(light from the north-west)")
    if has_dev:
        title = ("Machined surface coloured by the normal deviation, machined − design [µm]\n"
                 "red: material left, blue: below the design"
                 + (f", magenta: a node deeper than {gouge * 1000:.1f} µm (gouge)"
                    if gouge is not None else "") + "\n" + view)
    else:
        title = "Machined surface coloured by its height [mm] (no design given)\n" + view
    fig.text(0.01, 1 - 0.05 / H, title, fontsize=9, va="top", linespacing=1.3)
    with atomic_path(job["path"]) as tmp:
        fig.savefig(tmp, dpi=RENDER_DPI, format="png")
    plt.close(fig)


# ------------------------------------------------------------- in a child process of its own

def render_surface(path, z, x0, y0, dx, deviation=None, map_px: int = RENDER_MAP_PX,
                   timeout_s: float = 120.0, z_exaggeration: float = 1.0,
                   gouge_mm: float | None = None, **_ignored) -> bool:
    """Render the height map (colours from ``deviation``, mm) to PNG ``path`` in a child
    process; True on success (a warning otherwise)."""
    return start_render(path, z, x0, y0, dx, deviation=deviation, map_px=map_px,
                        timeout_s=timeout_s, z_exaggeration=z_exaggeration,
                        gouge_mm=gouge_mm).wait()


class RenderJob:
    """A render running in a child process; ``wait()`` -> True on success (warns otherwise)."""

    def __init__(self, path, tmp, proc, timeout_s, error=None):
        self.path, self.tmp, self.proc = path, tmp, proc
        self.timeout_s, self.error = timeout_s, error

    def wait(self) -> bool:
        try:
            if self.error is not None:
                raise self.error
            try:
                _, err = self.proc.communicate(timeout=self.timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.communicate()
                raise RuntimeError(f"renderer timed out after {self.timeout_s:.0f} s")
            if self.proc.returncode != 0 or not os.path.exists(self.path) \
                    or not os.path.getsize(self.path):
                tail = (err or "").strip().splitlines()[-1:] or ["?"]
                raise RuntimeError(f"renderer exit {self.proc.returncode}: {tail[0]}")
            return True
        except Exception as exc:  # noqa: BLE001 - graceful fallback is the contract
            warnings.warn(f"render skipped ({exc})", RuntimeWarning, stacklevel=2)
            return False
        finally:
            if self.tmp is not None:
                try:
                    os.unlink(self.tmp)
                except OSError:
                    pass


def start_job(job: dict, timeout_s: float = 120.0) -> RenderJob:
    """Draw a :func:`render_job` in a child process; returns at once."""
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(suffix=".pkl", prefix="dexelmill_render_")
        with os.fdopen(fd, "wb") as fh:
            pickle.dump(job, fh, protocol=pickle.HIGHEST_PROTOCOL)
        env = dict(os.environ, MPLBACKEND="Agg")
        root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env["PYTHONPATH"] = os.pathsep.join([root] + ([env["PYTHONPATH"]]
                                                      if env.get("PYTHONPATH") else []))
        proc = subprocess.Popen([sys.executable, "-m", "sim.output.render", tmp],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                env=env)
        return RenderJob(job["path"], tmp, proc, timeout_s)
    except Exception as exc:  # noqa: BLE001 - reported by wait()
        return RenderJob(job.get("path"), tmp, None, timeout_s, error=exc)


def start_render(path, z, x0, y0, dx, deviation=None, map_px: int = RENDER_MAP_PX,
                 timeout_s: float = 120.0, z_exaggeration: float = 1.0,
                 gouge_mm: float | None = None, label: str = "normal deviation [µm]",
                 **_ignored) -> RenderJob:
    """Start the render of :func:`render_surface` in a child process and return at once."""
    try:
        job = render_job(path, z, x0, y0, dx, deviation=deviation, gouge_mm=gouge_mm,
                         map_px=map_px, z_exaggeration=z_exaggeration, label=label)
    except Exception as exc:  # noqa: BLE001 - reported by wait()
        return RenderJob(str(path), None, None, timeout_s, error=exc)
    return start_job(job, timeout_s)


def _child(pkl: str) -> int:
    with open(pkl, "rb") as fh:
        job = pickle.load(fh)
    draw_render_png(job)
    return 0


if __name__ == "__main__":
    sys.exit(_child(sys.argv[1]))
