"""render.png: a 3-D view of the machined surface, coloured by the normal deviation.

An oblique parallel projection of the height map seen from above (:data:`VIEW_ELEVATION`
degrees), the part's longer side across the picture; of the six views tried (from the front
or the back, straight or :data:`VIEW_OFFSET` degrees to either side) the one whose surface
fills its frame best is drawn (:func:`choose_view`), and the frame is sized around it, so the
design fills the picture.  Each pixel column is ray-cast through the height map by the horizon
method (:func:`raster`: exact occlusion for a parallel projection, up to the sampling).  The
surface is Lambert-shaded (light over the viewer's left shoulder, blended as soft light so
that a level surface keeps its colour exactly) and coloured by the normal deviation on a
diverging map centred on zero (RdBu_r, colour bar in µm); nodes deeper than the gouge
tolerance are magenta, unshaded, and ringed when there are few (a thin ring where the
surface hides them from this side).  A scale bar (lengths across the picture are true in a
parallel projection) and the x, y, z directions.  Cropped to the design's footprint; without
a design the whole stock, coloured by the height (viridis, mm).

The map is reduced to at most :data:`RENDER_MAP_PX` nodes along its longer side (block
means; the gouge test uses each block's deepest node, so a gouge one node wide still shows)
and drawn with numpy and Pillow only (no matplotlib import): about 0.3-0.5 s of CPU on these
machines.

:func:`render_job` builds the (small, picklable) job and :func:`draw_render_png` draws it.
``simulate`` hands the job to its image process (:class:`sim.output.report.ImageWorker`,
started at the beginning of the job when there is a design), after the maps; without one it
draws it in a thread (:class:`RenderThread`) beside the mesh writing.  :func:`render_surface` /
:func:`start_render` draw it in a child process of their own
(``python -m sim.output.render JOB.pkl``).  On any failure a warning is issued and
``render_surface`` / ``wait()`` return False.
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

from cam.arrays import nonzero_2d

RENDER_MAP_PX = 800         # the map's longer side; the frame is sized around it
RENDER_DPI = 100
# layout in inches: title band, margins, colour bar and its label
_TOP, _BOTTOM, _LEFT, _RIGHT_PAD = 0.95, 0.32, 0.12, 0.12   # the scale bar below the map
_CB_GAP, _CB_W, _CB_LAB = 0.18, 0.22, 0.85
_MIN_W, _MIN_H = 6.0, 3.5   # the title and the colour bar need this much (in)
MAX_RINGS = 150             # gouge blocks ringed when there are at most this many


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


def _strided(x, s, axis, ufunc):
    """``ufunc`` over runs of ``s`` along ``axis`` (the last run may be shorter): the first
    of each run, combined in place with the k-th of each run, k = 1..s-1 (strided slices:
    much faster than ``reduceat`` along the rows)."""
    x = np.moveaxis(x, axis, 0)
    out = np.array(x[0::s], dtype=np.float64)
    for k in range(1, s):
        part = x[k::s]
        ufunc(out[:len(part)], part, out=out[:len(part)])
    return np.moveaxis(out, 0, axis)


def _block_stats(a, s, want_min: bool = True):
    """(mean, min or None) of the finite values in s x s blocks (the last blocks may be
    partial; all-NaN blocks give NaN), over the rows, then the columns, by strided slices (no
    padded copy; a map without NaN skips the masking): some 20 ms for 3.5 million nodes."""
    a = np.asarray(a, dtype=np.float64)
    if s == 1:
        return a, (a if want_min else None)
    ny, nx = a.shape

    def red(x, ufunc):
        return _strided(_strided(x, s, 0, ufunc), s, 1, ufunc)
    fin = np.isfinite(a)
    if fin.all():
        cnt = lambda n: np.diff(np.append(np.arange(0, n, s), n))  # noqa: E731
        mean = red(a, np.add) / np.outer(cnt(ny), cnt(nx))
    else:
        n = red(fin.astype(np.float64), np.add)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = red(np.where(fin, a, 0.0), np.add) / n
        mean[n == 0] = np.nan
    lo = red(a, np.fmin) if want_min else None
    return mean, lo


def render_job(path, z, x0, y0, dx, deviation=None, gouge_mm: float | None = None,
               map_px: int = RENDER_MAP_PX, z_exaggeration: float = 1.0,
               label: str = "normal deviation [µm]") -> dict:
    """Everything :func:`draw_render_png` needs, the maps cropped to the design's footprint
    (the finite deviation; without one, the whole stock) and reduced to at most ``map_px``
    nodes along the longer side (block means; ``low``: each block's deepest deviation, so a
    gouge one node wide still shows): small, so it can be drawn in another process.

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
    s = max(1, int(math.ceil(max(j1 - j0, i1 - i0) / max(map_px, 1))))
    if dv is not None:
        dc = dv[j0:j1, i0:i1]
        cv, lo = _block_stats(dc, s, want_min=gouge_mm is not None)
        zz, _ = _block_stats(np.where(np.isfinite(dc), zc, np.nan), s, False)  # footprint only
    else:
        zz, _ = _block_stats(zc, s, False)
        cv = lo = None
    f32 = lambda a: None if a is None else np.asarray(a, np.float32)  # noqa: E731
    return {"kind": "render", "path": str(path), "z": f32(zz * z_exaggeration), "c": f32(cv),
            "low": f32(lo), "s": s, "x0": float(x0 + i0 * dx), "y0": float(y0 + j0 * dx),
            "dx": float(dx), "ny": j1 - j0, "nx": i1 - i0, "map_px": int(map_px),
            "z_exaggeration": float(z_exaggeration),
            "gouge_mm": None if gouge_mm is None else float(gouge_mm), "label": label}


def _nice(x: float) -> float:
    e = 10 ** math.floor(math.log10(x))
    for m in (1, 2, 5, 10):
        if m * e >= x:
            return m * e
    return 10 * e


# colour maps as their anchor colours, interpolated linearly (matplotlib's RdBu_r is exactly
# this interpolation of ColorBrewer's 11 RdBu colours; viridis sampled at 9 points), so the
# render needs no matplotlib: numpy and Pillow only (a tenth of matplotlib's import time)
_RDBU_R = ["#053061", "#2166ac", "#4393c3", "#92c5de", "#d1e5f0", "#f7f7f7", "#fddbc7",
           "#f4a582", "#d6604d", "#b2182b", "#67001f"]
_VIRIDIS = ["#440154", "#472d7b", "#3b528b", "#2c728e", "#21918c", "#28ae80", "#5ec962",
            "#addc30", "#fde725"]


def _rgb(hex_colour: str) -> np.ndarray:
    h = hex_colour.lstrip("#")
    return np.array([int(h[k:k + 2], 16) for k in (0, 2, 4)], np.float64) / 255.0


def colour_map(t, anchors) -> np.ndarray:
    """RGB (..., 3) in [0, 1] of ``t`` in [0, 1] on the colours ``anchors`` (linear)."""
    a = np.array([_rgb(c) for c in anchors])
    q = np.linspace(0.0, 1.0, len(a))
    t = np.clip(np.asarray(t, np.float64), 0.0, 1.0)
    return np.stack([np.interp(t, q, a[:, k]) for k in range(3)], axis=-1)


def hillshade(z, step, azdeg: float = 315.0, altdeg: float = 45.0) -> np.ndarray:
    """Relative illumination of the surface (0.5 on a level surface, darker facing away from
    the light, lighter facing it; clipped to [0, 1])."""
    gy, gx = np.gradient(z, step, step)
    az, alt = np.radians(azdeg), np.radians(altdeg)
    # light from the azimuth (clockwise from north = +y), the normal (-gx, -gy, 1)/|n|
    lx, ly, lz = np.cos(alt) * np.sin(az), np.cos(alt) * np.cos(az), np.sin(alt)
    intensity = (-gx * lx - gy * ly + lz) / np.sqrt(1.0 + gx * gx + gy * gy)
    return np.clip(0.5 + (intensity - lz), 0.0, 1.0)


def _soft_light(rgb, i):
    """Pegtop soft light: a level surface (i = 0.5) keeps its colour exactly."""
    i = i[..., None]
    return 2.0 * i * rgb + (1.0 - 2.0 * i) * rgb * rgb


def _font(px: int):
    from PIL import ImageFont
    import importlib.util
    cands = []
    spec = importlib.util.find_spec("matplotlib")   # its bundled DejaVu Sans, not imported
    if spec is not None and spec.submodule_search_locations:
        cands.append(os.path.join(list(spec.submodule_search_locations)[0], "mpl-data", "fonts",
                                  "ttf", "DejaVuSans.ttf"))
    cands.append("DejaVuSans.ttf")                  # Pillow searches the system's fonts
    for c in cands:
        try:
            return ImageFont.truetype(c, px)
        except OSError:
            continue
    try:
        return ImageFont.load_default(size=px)
    except TypeError:
        return ImageFont.load_default()


def _ticks(vmin: float, vmax: float, n: int = 6):
    step = _nice((vmax - vmin) / n)
    k0, k1 = math.ceil(vmin / step - 1e-9), math.floor(vmax / step + 1e-9)
    return [k * step for k in range(k0, k1 + 1)], step


def _fmt_tick(v: float, step: float) -> str:
    d = max(0, -int(math.floor(math.log10(step)))) if step < 1 else 0
    s = f"{v:.{d}f}"
    return "0" if float(s) == 0 else s.replace("-", "−")


VIEW_ELEVATION = 60.0       # degrees above the horizon
VIEW_OFFSET = 20.0          # degrees between the viewing direction and the part's short axis


def view_vectors(width_mm: float, height_mm: float, elevation: float = VIEW_ELEVATION,
                 offset: float = VIEW_OFFSET, side: int = 1):
    """(h, r, elevation in rad): the horizontal viewing direction ``h`` (unit, from the
    camera into the scene) and the screen's right ``r``, chosen so that the part's longer
    side runs across the picture (x for a wide part, y for a tall one); the camera looks
    ``offset`` degrees off the shorter side, from the front (``side`` 1) or the back (-1),
    from above at ``elevation``."""
    a = math.radians(offset)
    if width_mm >= height_mm:     # looking roughly along +y (side 1): x runs to the right
        h = side * np.array([math.sin(a), math.cos(a)])
    else:                         # looking roughly along -x (side 1): y runs to the right
        h = side * np.array([-math.cos(a), math.sin(a)])
    r = np.array([h[1], -h[0]])
    return h, r, math.radians(elevation)


def _frame(zz, X0, Y0, step, h, r, el):
    """(umin, umax, vmin, vmax) in mm: every node projected, half a node of margin."""
    jj, ii = nonzero_2d(np.isfinite(zz))
    if jj.size == 0:
        return -1.0, 1.0, -1.0, 1.0
    U, V, _ = project(X0 + ii * step, Y0 + jj * step, zz[jj, ii], h, r, el)
    pad = 0.5 * step
    return float(U.min()) - pad, float(U.max()) + pad, float(V.min()) - pad, float(V.max()) + pad


def choose_view(zz, X0, Y0, step, width_mm, height_mm, elevation=VIEW_ELEVATION,
                offset=None, probe_px: int = 160):
    """The view (h, r, el) that fills its frame best: from the front or the back, straight
    or ``VIEW_OFFSET`` degrees to either side (the longer side of the part across), each
    drawn small (``probe_px`` wide) and scored by the share of its frame the surface covers
    (a slope that falls away from the camera faster than the line of sight hides what lies
    behind it, and an open end lets one see through)."""
    offs = (VIEW_OFFSET, -VIEW_OFFSET, 0.0) if offset is None else (offset,)
    # the probes on every q-th node (about probe_px / 2 nodes along the longer side)
    q = max(1, int(max(zz.shape) // max(probe_px // 2, 1)))
    zq = zz[::q, ::q]
    best = None
    for side in (1, -1):
        for off in offs:
            h, r, el = view_vectors(width_mm, height_mm, elevation, off, side)
            u0, u1, v0, v1 = _frame(zq, X0, Y0, step * q, h, r, el)
            px_mm = probe_px / max(u1 - u0, 1e-9)
            ph = max(2, int(round((v1 - v0) * px_mm)))
            jn, _, _ = raster(zq, X0, Y0, step * q, h, r, el, px_mm, probe_px, ph, u0, v1,
                              oversample=1.0)
            score = float((jn >= 0).mean())
            if best is None or score > best[0] + 0.02:   # ties: the earlier (oblique) view
                best = (score, h, r, el)
    return best[1], best[2], best[3]


def project(x, y, z, h, r, el):
    """Parallel projection: (u across the picture, v up the picture, t depth along the
    ground, away from the camera), all in mm."""
    u = x * r[0] + y * r[1]
    t = x * h[0] + y * h[1]
    v = t * math.sin(el) + z * math.cos(el)
    return u, v, t


def _bilinear(a, fj, fi):
    """``a`` at fractional indices (row fj, column fi), bilinear where the four nodes are
    finite, else the nearest node (NaN outside)."""
    ny, nx = a.shape
    j = np.clip(np.floor(fj).astype(np.int64), 0, max(ny - 2, 0))
    i = np.clip(np.floor(fi).astype(np.int64), 0, max(nx - 2, 0))
    j1, i1 = np.minimum(j + 1, ny - 1), np.minimum(i + 1, nx - 1)
    b, c = np.clip(fj - j, 0, 1), np.clip(fi - i, 0, 1)
    out = ((1 - b) * ((1 - c) * a[j, i] + c * a[j, i1])
           + b * ((1 - c) * a[j1, i] + c * a[j1, i1]))
    bad = ~np.isfinite(out)
    if bad.any():
        jn = np.clip(np.rint(fj[bad]).astype(np.int64), 0, ny - 1)
        inn = np.clip(np.rint(fi[bad]).astype(np.int64), 0, nx - 1)
        out[bad] = a[jn, inn]
    outside = (fj < -0.5) | (fj > ny - 0.5) | (fi < -0.5) | (fi > nx - 0.5)
    out[outside] = np.nan
    return out


def raster(zz, x0, y0, step, h, r, el, px_mm, width_px, height_px, umin, vmax,
           oversample: float = 1.5):
    """Ray-cast the height map ``zz`` (rows along y, spacing ``step`` mm, node (0, 0) at
    (x0, y0)) in parallel projection onto ``height_px`` x ``width_px`` pixels (pixel
    column c at u = umin + (c + 0.5) / px_mm, row p at v = vmax - (p + 0.5) / px_mm).
    Returns (row index, column index) of the node each pixel sees, -1 where it sees
    nothing, and the depth t (mm) of that point.

    Each pixel column is a vertical plane of constant u; the surface is sampled along it
    from the camera outward, and a pixel at height v sees the first sample whose projected
    height reaches v (a running maximum and a search: the horizon method of height-field
    renderers, exact for a parallel projection up to the sampling)."""
    ny, nx = zz.shape
    xs = x0 + np.array([0, nx - 1, 0, nx - 1]) * step
    ys = y0 + np.array([0, 0, ny - 1, ny - 1]) * step
    tc = xs * h[0] + ys * h[1]
    tmin, tmax = float(tc.min()), float(tc.max())
    sin_el = math.sin(el)
    dt = min(step, 1.0 / (px_mm * max(sin_el, 1e-3))) / oversample
    nt = max(2, int(math.ceil((tmax - tmin) / dt)) + 1)
    u = umin + (np.arange(width_px) + 0.5) / px_mm
    t = tmin + np.arange(nt) * dt
    # world xy of the samples: (u, t) -> (x, y), the inverse of the orthonormal (r, h)
    X = u[:, None] * r[0] + t[None, :] * h[0]
    Y = u[:, None] * r[1] + t[None, :] * h[1]
    fi, fj = (X - x0) / step, (Y - y0) / step
    Z = _bilinear(zz, fj.ravel(), fi.ravel()).reshape(X.shape)
    V = t[None, :] * sin_el + Z * math.cos(el)
    fin = np.isfinite(V)
    vfloor = vmax - (height_px + 2) / px_mm
    V = np.where(fin, V, vfloor - 1.0)
    H = np.maximum.accumulate(V, axis=1)        # the horizon, from the camera outward
    span = float(np.max(H) - (vfloor - 1.0)) + 10.0
    off = (np.arange(width_px) * span)[:, None]
    vq = vmax - (np.arange(height_px) + 0.5) / px_mm
    k = np.searchsorted((H - vfloor + 1.0 + off).ravel(),
                        ((vq[None, :] - vfloor + 1.0) + off).ravel()).reshape(width_px, height_px)
    k -= (np.arange(width_px) * nt)[:, None]
    hit = (k >= 0) & (k < nt)
    kk = np.clip(k, 0, nt - 1)
    cc = np.broadcast_to(np.arange(width_px)[:, None], k.shape)
    # a ray that first meets the surface at its edge (no sample of the surface just before)
    # and more than a pixel below its top sees the section of the part there, not its
    # surface: left empty
    prev = np.zeros_like(fin)
    prev[:, 1:] = fin[:, :-1]
    hit &= prev[cc, kk] | (V[cc, kk] - vq[None, :] <= 1.0 / px_mm)
    jn = np.rint(fj[cc, kk]).astype(np.int64)
    inn = np.rint(fi[cc, kk]).astype(np.int64)
    hit &= (jn >= 0) & (jn < ny) & (inn >= 0) & (inn < nx)
    jn = np.where(hit, np.clip(jn, 0, ny - 1), -1)
    inn = np.where(hit, np.clip(inn, 0, nx - 1), -1)
    depth = np.where(hit, t[kk], np.nan)
    return jn.T, inn.T, depth.T


def node_shading(zz, step, h, r, el):
    """Lambert light on each node (light from above, behind the viewer's left shoulder),
    mapped to 0.5 on a level surface (soft light keeps its colour), darker facing away."""
    zf = np.where(np.isfinite(zz), zz, np.nanmean(zz) if np.isfinite(zz).any() else 0.0)
    gy, gx = np.gradient(zf, step, step) if min(zz.shape) > 1 else (np.zeros_like(zf),) * 2
    L = np.array([-0.45 * h[0] - 0.55 * r[0], -0.45 * h[1] - 0.55 * r[1], 0.75])
    L /= np.linalg.norm(L)
    lam = (-gx * L[0] - gy * L[1] + L[2]) / np.sqrt(1.0 + gx * gx + gy * gy)
    return np.clip(0.5 + 0.9 * (lam - L[2]), 0.05, 0.95)


def draw_render_png(job: dict) -> None:
    """Draw and write (atomically) the picture of a :func:`render_job` (numpy and Pillow): an
    oblique parallel projection of the machined surface, seen from above at
    :data:`VIEW_ELEVATION` with the part's longer side across the picture, shaded, coloured by
    the normal deviation (diverging, centred on zero) or, without a design, by the height."""
    from PIL import Image, ImageDraw

    from cam.fileio import atomic_path
    from sim.output.report import GOUGE_COLOUR

    zz = np.asarray(job["z"], np.float64)
    s, dx = job["s"], job["dx"]
    step = s * dx
    # the node (block centre) coordinates
    X0, Y0 = job["x0"] + (s - 1) / 2 * dx, job["y0"] + (s - 1) / 2 * dx
    nx, ny = job["nx"], job["ny"]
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
        vmin, vmax_c, anchors = -vlim, vlim, _RDBU_R      # diverging, centred on zero
        val, label = um, job["label"]
    else:
        fin = zfin
        vmin, vmax_c = (float(zz[fin].min()), float(zz[fin].max())) if fin.any() else (0.0, 1.0)
        if vmax_c <= vmin:
            vmax_c = vmin + 1e-3
        anchors, val, label = _VIRIDIS, zz, "height z [mm]"
    gm = np.zeros(zz.shape, bool)
    if has_dev and gouge is not None and job.get("low") is not None:
        with np.errstate(invalid="ignore"):
            gm = np.isfinite(job["low"]) & (np.asarray(job["low"]) < -gouge)
    gj, gi = nonzero_2d(gm)

    w_mm, h_mm = nx * dx, ny * dx
    elev = float(job.get("elevation", VIEW_ELEVATION))
    hvec, rvec, el = choose_view(zz, X0, Y0, step, w_mm, h_mm, elev, job.get("offset"))
    # node colours: the deviation's (grey: the stock around the design), shaded
    rgb = colour_map((np.where(fin, val, vmin) - vmin) / (vmax_c - vmin), anchors)
    rgb[~fin] = _rgb("#b8b8b8")        # (not drawn: no height there)
    shaded = _soft_light(rgb, node_shading(zz, step, hvec, rvec, el))
    shaded[gm] = _rgb(GOUGE_COLOUR)            # unshaded: a colour no one can miss
    node_pix = np.clip(shaded * 255 + 0.5, 0, 255).astype(np.uint8)

    # the picture's extent: every node projected
    umin, umax, vmin_p, vmax_p = _frame(zz, X0, Y0, step, hvec, rvec, el)
    sw_mm, sh_mm = umax - umin, vmax_p - vmin_p
    (W, H), r_map, r_cb, _ = render_layout(sw_mm, sh_mm, job.get("map_px", RENDER_MAP_PX))
    Wp, Hp = int(round(W * RENDER_DPI)), int(round(H * RENDER_DPI))
    box = lambda rr: (int(round(rr[0] * Wp)), int(round((1 - rr[1] - rr[3]) * Hp)),  # noqa: E731
                      int(round((rr[0] + rr[2]) * Wp)), int(round((1 - rr[1]) * Hp)))
    mx0, my0, mx1, my1 = box(r_map)
    pw, ph = mx1 - mx0, my1 - my0
    px_mm = min(pw / sw_mm, ph / sh_mm)
    jn, inn, depth = raster(zz, X0, Y0, step, hvec, rvec, el, px_mm, pw, ph, umin, vmax_p)
    hit = jn >= 0
    pix = np.full((ph, pw, 3), 255, np.uint8)
    pix[hit] = node_pix[jn[hit], inn[hit]]
    img = Image.new("RGB", (Wp, Hp), "white")
    img.paste(Image.fromarray(pix), (mx0, my0))
    d = ImageDraw.Draw(img)
    to_px = lambda u, v: (mx0 + (u - umin) * px_mm, my0 + (vmax_p - v) * px_mm)  # noqa: E731
    # gouges: ringed when few (dimmer where the surface hides them from this side)
    if 0 < len(gj) <= MAX_RINGS:
        gu, gv, gt = project(X0 + gi * step, Y0 + gj * step, zz[gj, gi], hvec, rvec, el)
        kept = []     # one ring for the cells within 12 px of each other (deepest first)
        for q in np.argsort(np.asarray(job["low"])[gj, gi]):
            cx, cy = to_px(gu[q], gv[q])
            if all((cx - a) ** 2 + (cy - b) ** 2 > 144 for a, b, _ in kept):
                kept.append((cx, cy, gt[q]))
        for cx, cy, t in kept:
            c_, r_ = int(cx - mx0), int(cy - my0)
            seen = (0 <= r_ < ph and 0 <= c_ < pw and np.isfinite(depth[r_, c_])
                    and depth[r_, c_] > t - 3 * step)
            d.ellipse((cx - 10, cy - 10, cx + 10, cy + 10), outline=GOUGE_COLOUR,
                      width=3 if seen else 1)
    f_small, f_mid = _font(12), _font(13)
    # scale bar: lengths across the picture are true (a parallel projection)
    L = _nice(0.2 * sw_mm)
    Lp = L * px_mm
    bx, by = mx0 + 4, my1 + 14
    d.rectangle((bx, by - 2, bx + Lp, by + 2), fill="black")
    d.line((bx, by - 6, bx, by + 6), fill="black", width=2)
    d.line((bx + Lp, by - 6, bx + Lp, by + 6), fill="black", width=2)
    d.text((bx + Lp + 8, by), f"{L:g} mm (across the picture)", fill="black", font=f_mid,
           anchor="lm")
    # axes: the directions of x, y and z on the screen
    axes = [(name, col, side, project(vec[0], vec[1], vec[2], hvec, rvec, el)[:2])
            for vec, name, col, side in (((1, 0, 0), "x", "#c62828", 1),
                                         ((0, 1, 0), "y", "#2e7d32", 1),
                                         ((0, 0, 1), "z", "#1565c0", -1))]
    # the origin placed so that the arrows and their labels stay inside the map's corner
    ox = mx1 - 12 - 50 * max(0.0, max(a[3][0] for a in axes))
    oy = my1 - 12 - 50 * max(0.0, -min(a[3][1] for a in axes))
    for name, col, side, (du, dv) in axes:
        ex, ey = ox + 38 * du, oy - 38 * dv
        d.line((ox, oy, ex, ey), fill=col, width=3)
        n = math.hypot(du, dv) or 1.0     # the label beside the tip (z: on the other side)
        d.text((ex + 9 * du / n - side * 9 * dv / n, ey - 9 * dv / n - side * 9 * du / n), name,
               fill=col, font=f_mid, anchor="mm")
    # colour bar, with the ends pointed where values go beyond it
    cx0, cy0, cx1, cy1 = box(r_cb)
    tri = (cx1 - cx0) if has_dev else 0
    gy0, gy1 = cy0 + tri, cy1 - tri
    tt = np.linspace(1.0, 0.0, max(gy1 - gy0, 2))
    bar = (colour_map(tt, anchors) * 255 + 0.5).astype(np.uint8)
    img.paste(Image.fromarray(np.repeat(bar[:, None, :], cx1 - cx0, axis=1)), (cx0, gy0))
    if tri:
        top, bot = colour_map(1.0, anchors), colour_map(0.0, anchors)
        d.polygon([(cx0, gy0), (cx1, gy0), ((cx0 + cx1) / 2, cy0)],
                  fill=tuple(int(v * 255) for v in top), outline="#333333")
        d.polygon([(cx0, gy1), (cx1, gy1), ((cx0 + cx1) / 2, cy1)],
                  fill=tuple(int(v * 255) for v in bot), outline="#333333")
    d.rectangle((cx0, gy0, cx1, gy1), outline="#333333", width=1)
    ticks, tstep = _ticks(vmin, vmax_c)
    for v in ticks:
        ty = gy1 - (v - vmin) / (vmax_c - vmin) * (gy1 - gy0)
        d.line((cx1, ty, cx1 + 5, ty), fill="black", width=1)
        d.text((cx1 + 8, ty), _fmt_tick(v, tstep), fill="black", font=f_mid, anchor="lm")
    lab_w = int(d.textlength(label, font=f_mid)) + 4
    lab = Image.new("RGB", (lab_w, 18), "white")
    ImageDraw.Draw(lab).text((2, 9), label, fill="black", font=f_mid, anchor="lm")
    lab = lab.rotate(90, expand=True)
    img.paste(lab, (min(cx1 + 58, Wp - lab.width - 2), (cy0 + cy1 - lab.height) // 2))
    ex = job.get("z_exaggeration", 1.0)
    view = (f"3-D view of {w_mm:.1f} × {h_mm:.1f} mm from above at {elev:.0f}°, "
            + ("x" if w_mm >= h_mm else "y") + " across the picture, parallel projection"
            + (f", z × {ex:g}" if ex != 1 else "") + ", shaded")
    if has_dev:
        title = ("Machined surface coloured by the normal deviation, machined − design [µm]\n"
                 "red: material left, blue: below the design"
                 + (f",\nmagenta: deeper than {gouge * 1000:.1f} µm (gouge; "
                    f"{len(gj)} display cells" + (", ringed" if 0 < len(gj) <= MAX_RINGS
                                                  else "") + ")"
                    if gouge is not None else "") + "\n" + view)
    else:
        title = "Machined surface coloured by its height [mm] (no design given)\n" + view
    d.multiline_text((8, 6), title, fill="black", font=f_small, spacing=4)
    with atomic_path(job["path"]) as tmp:
        img.save(tmp, format="PNG", compress_level=1)   # fast; about 0.5 MB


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


class RenderThread:
    """The render built and drawn in a thread of the caller (numpy's reductions and Pillow's
    PNG encoder release the GIL, so it runs beside the caller's mesh writing); ``wait()`` ->
    True on success (warns otherwise).  No process start-up: what ``simulate`` uses when no
    image process is running."""

    proc = None

    def __init__(self, path, z, x0, y0, dx, **opts):
        import threading
        self.path, self.error = str(path), None
        args = (path, z, x0, y0, dx)

        def run():
            try:
                draw_render_png(render_job(*args, **opts))
            except BaseException as exc:  # noqa: BLE001 - reported by wait()
                self.error = exc
        self.thread = threading.Thread(target=run, name="dexelmill-render", daemon=True)
        self.thread.start()

    def wait(self) -> bool:
        self.thread.join()
        if self.error is not None:
            warnings.warn(f"render skipped ({self.error})", RuntimeWarning, stacklevel=2)
            return False
        return True


def _child(pkl: str) -> int:
    with open(pkl, "rb") as fh:
        job = pickle.load(fh)
    draw_render_png(job)
    return 0


if __name__ == "__main__":
    sys.exit(_child(sys.argv[1]))
