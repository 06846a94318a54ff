"""render.png: the machined surface as a shaded relief, coloured by the normal deviation.

A plan view of the height map, hill-shaded (light from the north-west, blended as soft light
so that a level surface keeps its colour exactly) so the form, the passes and the scallops
read as relief, and coloured by the normal deviation on a diverging map centred on zero
(RdBu_r, colour bar in µm); nodes deeper than the gouge tolerance are magenta (and ringed
when there are few); a scale bar in mm.  The view is cropped to the design's footprint and
the frame is sized around the map at the part's aspect ratio, so the part fills it.  Without a
design the colours are the height (viridis, mm).

The map is reduced to at most one node per pixel of the picture (block means; the gouge test
uses each block's deepest node, so a gouge one node wide still shows) and drawn with numpy and
Pillow only: about 0.15 s of CPU and no matplotlib import (1.2 s of CPU on these machines),
where the earlier matplotlib orthographic 3-D view of 16,000 quads took 1.5-3 s of drawing
and hid the gouges behind the form.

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

RENDER_MAP_PX = 800         # the map's longer side; the frame is sized around it
RENDER_DPI = 100
# layout in inches: title band, margins, colour bar and its label
_TOP, _BOTTOM, _LEFT, _RIGHT_PAD = 0.72, 0.32, 0.12, 0.12   # the scale bar below the map
_CB_GAP, _CB_W, _CB_LAB = 0.18, 0.22, 0.85
_MIN_W, _MIN_H = 6.0, 3.5   # the title and the colour bar need this much (in)
ROTATE_BELOW = 0.6          # parts narrower than this (width / height) are shown turned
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
    turn = w_mm < ROTATE_BELOW * h_mm     # a tall part is shown turned, to fill a wide frame
    _, _, _, (pw, ph) = render_layout(*((h_mm, w_mm) if turn else (w_mm, h_mm)), map_px)
    if turn:
        pw, ph = ph, pw
    s = max(1, int(math.ceil(max((j1 - j0) / max(ph, 1), (i1 - i0) / max(pw, 1)))))
    if dv is not None:
        dc = dv[j0:j1, i0:i1]
        cv, lo = _block_stats(dc, s, want_min=gouge_mm is not None)
        zz, _ = _block_stats(np.where(np.isfinite(dc), zc, np.nan), s, False)   # footprint only
    else:
        zz, _ = _block_stats(zc, s, False)
        cv = lo = None
    f32 = lambda a: None if a is None else np.asarray(a, np.float32)  # noqa: E731
    return {"kind": "render", "path": str(path), "z": f32(zz * z_exaggeration), "c": f32(cv),
            "low": f32(lo), "s": s, "x0": float(x0 + i0 * dx), "y0": float(y0 + j0 * dx),
            "dx": float(dx), "ny": j1 - j0, "nx": i1 - i0, "map_px": int(map_px), "turn": bool(turn),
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


def draw_render_png(job: dict) -> None:
    """Draw and write (atomically) the picture of a :func:`render_job` (numpy and Pillow)."""
    from PIL import Image, ImageDraw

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
        vmin, vmax, anchors = -vlim, vlim, _RDBU_R      # diverging, centred on zero
        val, label = um, job["label"]
    else:
        fin = zfin
        vmin, vmax = (float(zz[fin].min()), float(zz[fin].max())) if fin.any() else (0.0, 1.0)
        if vmax <= vmin:
            vmax = vmin + 1e-3
        anchors, val, label = _VIRIDIS, zz, "height z [mm]"
    gm = np.zeros(zz.shape, bool)
    if has_dev and gouge is not None and job.get("low") is not None:
        with np.errstate(invalid="ignore"):
            gm = np.isfinite(job["low"]) & (np.asarray(job["low"]) < -gouge)
    gj, gi = np.nonzero(gm)
    # to the screen: row 0 at the top; a tall part turned a quarter turn clockwise (y to the
    # right, x down: a rotation, not a mirror image)
    turn = bool(job.get("turn"))
    scr = (lambda a: a.T) if turn else (lambda a: a[::-1])  # noqa: E731
    zz, val, fin, zfin, gm = scr(zz), scr(val), scr(fin), scr(zfin), scr(gm)
    rgb = colour_map((np.where(fin, val, vmin) - vmin) / (vmax - vmin), anchors)
    step = s * dx
    zf = np.where(zfin, zz, np.nanmin(zz) if zfin.any() else 0.0)
    # light from the upper left of the picture (hillshade() takes row 0 as the south)
    shaded = _soft_light(rgb, hillshade(zf[::-1], step)[::-1])
    shaded[gm] = _rgb(GOUGE_COLOUR)            # unshaded: a colour no one can miss
    grey = np.array([230, 230, 230], np.uint8)   # the axes' background: no data
    pix = np.where((fin | zfin)[..., None], np.clip(shaded * 255 + 0.5, 0, 255).astype(np.uint8),
                   grey)

    w_mm, h_mm = nx * dx, ny * dx          # the part's extent along x and y
    sw_mm, sh_mm = (h_mm, w_mm) if turn else (w_mm, h_mm)   # on the screen
    (W, H), r_map, r_cb, (pw, ph) = render_layout(sw_mm, sh_mm,
                                                  job.get("map_px", RENDER_MAP_PX))
    Wp, Hp = int(round(W * RENDER_DPI)), int(round(H * RENDER_DPI))
    box = lambda r: (int(round(r[0] * Wp)), int(round((1 - r[1] - r[3]) * Hp)),  # noqa: E731
                     int(round((r[0] + r[2]) * Wp)), int(round((1 - r[1]) * Hp)))
    img = Image.new("RGB", (Wp, Hp), "white")
    d = ImageDraw.Draw(img)
    mx0, my0, mx1, my1 = box(r_map)
    pw, ph = mx1 - mx0, my1 - my0
    # the reduced map covers zz.shape * s nodes (the last blocks partly outside the part)
    # the reduced map covers s times its shape in nodes: the last blocks reach past the part's
    # top (right when turned) and right (bottom when turned) edges, cropped off here
    sn_x, sn_y = (ny, nx) if turn else (nx, ny)
    fw, fh = zz.shape[1] * s / sn_x, zz.shape[0] * s / sn_y
    tile = Image.fromarray(pix).resize((max(1, round(pw * fw)), max(1, round(ph * fh))),
                                       Image.NEAREST)
    tile = tile.crop((0, 0, pw, ph) if turn else (0, tile.height - ph, pw, tile.height))
    img.paste(tile, (mx0, my0))
    px_mm = pw / sw_mm                              # pixels per mm (equal in x and y)
    if 0 < len(gj) <= MAX_RINGS:   # small gouges: ringed as well
        for j, i in zip(gj, gi):
            u, v = (j + 0.5) * step * px_mm, (i + 0.5) * step * px_mm   # along y, along x
            cx, cy = (mx0 + u, my0 + v) if turn else (mx0 + v, my1 - u)
            d.ellipse((cx - 10, cy - 10, cx + 10, cy + 10), outline=GOUGE_COLOUR, width=3)
    d.rectangle((mx0 - 1, my0 - 1, mx1, my1), outline="#333333", width=1)   # a dark frame
    f_small, f_mid = _font(12), _font(13)
    # scale bar: a round length, below the map's left end (it hides no data)
    L = _nice(0.2 * sw_mm)
    Lp = L * px_mm
    bx, by = mx0, my1 + 14
    d.rectangle((bx, by - 2, bx + Lp, by + 2), fill="black")
    d.line((bx, by - 6, bx, by + 6), fill="black", width=2)
    d.line((bx + Lp, by - 6, bx + Lp, by + 6), fill="black", width=2)
    d.text((bx + Lp + 8, by), f"{L:g} mm", fill="black", font=f_mid, anchor="lm")
    # colour bar, with the ends pointed where values go beyond it
    cx0, cy0, cx1, cy1 = box(r_cb)
    tri = (cx1 - cx0) if has_dev else 0
    gy0, gy1 = cy0 + tri, cy1 - tri
    t = np.linspace(1.0, 0.0, max(gy1 - gy0, 2))
    bar = (colour_map(t, anchors) * 255 + 0.5).astype(np.uint8)
    img.paste(Image.fromarray(np.repeat(bar[:, None, :], cx1 - cx0, axis=1)), (cx0, gy0))
    if tri:
        top, bot = colour_map(1.0, anchors), colour_map(0.0, anchors)
        d.polygon([(cx0, gy0), (cx1, gy0), ((cx0 + cx1) / 2, cy0)],
                  fill=tuple(int(v * 255) for v in top), outline="#333333")
        d.polygon([(cx0, gy1), (cx1, gy1), ((cx0 + cx1) / 2, cy1)],
                  fill=tuple(int(v * 255) for v in bot), outline="#333333")
    d.rectangle((cx0, gy0, cx1, gy1), outline="#333333", width=1)
    ticks, tstep = _ticks(vmin, vmax)
    for v in ticks:
        ty = gy1 - (v - vmin) / (vmax - vmin) * (gy1 - gy0)
        d.line((cx1, ty, cx1 + 5, ty), fill="black", width=1)
        d.text((cx1 + 8, ty), _fmt_tick(v, tstep), fill="black", font=f_mid, anchor="lm")
    lab_w = int(d.textlength(label, font=f_mid)) + 4
    lab = Image.new("RGB", (lab_w, 18), "white")
    ImageDraw.Draw(lab).text((2, 9), label, fill="black", font=f_mid, anchor="lm")
    lab = lab.rotate(90, expand=True)
    img.paste(lab, (min(cx1 + 58, Wp - lab.width - 2), (cy0 + cy1 - lab.height) // 2))
    view = (f"plan view of {w_mm:.1f} × {h_mm:.1f} mm ("
            + ("turned a quarter turn clockwise: y to the right, x down" if turn
               else "x to the right, y up") + "), shaded relief (light from the upper left)")
    if has_dev:
        title = ("Machined surface coloured by the normal deviation, machined − design [µm]\n"
                 "red: material left, blue: below the design"
                 + (f", magenta: a node deeper than {gouge * 1000:.1f} µm (gouge)"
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
