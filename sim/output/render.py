"""3-D render of the machined surface coloured by the normal deviation (matplotlib).

An orthographic 3-D view of the height map decimated to about 16,000 quads, lit, with a
colour bar in µm, a scale bar and the gouges in magenta: about a second of drawing where the
earlier open3d/Vulkan render took 6-9 s on these machines.  Rendering runs in a child process
(``python -m sim.output.render``) so that a crash in the graphics stack (a segfault cannot be caught)
or a second renderer in one process cannot take the caller down; on any failure a warning is
issued and ``render_surface`` returns False.
"""
from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import warnings

import numpy as np


def render_surface(path, z, x0, y0, dx, deviation=None, width: int = 1000, height: int = 760,
                   max_vertices: int | None = None, timeout_s: float = 120.0,
                   z_exaggeration: float = 1.0, gouge_mm: float | None = None) -> bool:
    """Render the height map (colours from ``deviation``, mm) to PNG ``path``; True on success."""
    job = start_render(path, z, x0, y0, dx, deviation=deviation, width=width, height=height,
                       max_vertices=max_vertices or RENDER_CELLS, timeout_s=timeout_s,
                       z_exaggeration=z_exaggeration, gouge_mm=gouge_mm)
    return job.wait()


class RenderJob:
    """A render running in a child process; ``wait()`` -> True on success (warns otherwise)."""

    def __init__(self, path, tmp, proc, out_ctx, out, timeout_s, error=None):
        self.path, self.tmp, self.proc = path, tmp, proc
        self.out_ctx, self.out, self.timeout_s, self.error = out_ctx, out, timeout_s, error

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
            if self.proc.returncode != 0 or not os.path.getsize(self.out):
                tail = (err or "").strip().splitlines()[-1:] or ["?"]
                raise RuntimeError(f"renderer exit {self.proc.returncode}: {tail[0]}")
            self.out_ctx.__exit__(None, None, None)     # rename into place
            return True
        except Exception as exc:  # noqa: BLE001 - graceful fallback is the contract
            if self.out_ctx is not None:
                try:
                    self.out_ctx.__exit__(type(exc), exc, None)
                except Exception:  # noqa: BLE001
                    pass
            warnings.warn(f"3-D render skipped ({exc})", RuntimeWarning, stacklevel=2)
            return False
        finally:
            try:
                os.unlink(self.tmp)
            except OSError:
                pass


RENDER_CELLS = 16_000   # quads drawn (block extremes of the deviation keep small gouges)


def _blocks(a, s, reduce):
    ny, nx = a.shape
    my, mx = (ny // s) * s, (nx // s) * s
    b = a[:my, :mx].reshape(my // s, s, mx // s, s)
    return reduce(reduce(b, axis=3), axis=1)


def start_render(path, z, x0, y0, dx, deviation=None, width: int = 1000, height: int = 760,
                 max_vertices: int = RENDER_CELLS, timeout_s: float = 120.0,
                 z_exaggeration: float = 1.0, gouge_mm: float | None = None,
                 label: str = "normal deviation [µm]") -> RenderJob:
    """Start the render of :func:`render_surface` in a child process and return at once (the
    child runs on another core while the caller writes its other outputs).

    The surface is drawn with matplotlib (orthographic 3-D, lit) on about ``max_vertices``
    quads; each quad's colour is the deviation of largest magnitude in its block of nodes, so
    a gouge a few nodes wide still shows; nodes deeper than ``gouge_mm`` are magenta."""
    from cam.fileio import atomic_path
    from sim.output.mesh import _pick, grid_stride

    z = np.asarray(z)
    ny, nx = z.shape
    s = grid_stride(ny, nx, max_vertices)
    zz = _blocks(z, s, np.mean) if s > 1 else z.astype(float)
    if deviation is not None:
        dv = deviation if isinstance(deviation, np.ndarray) else \
            _pick(deviation, np.arange(ny), np.arange(nx))
        dv = np.asarray(dv, float)
        if s > 1:   # colour: the block's mean; gouge: its deepest node
            fin = np.isfinite(dv)
            n = _blocks(fin.astype(np.float64), s, np.sum)
            with np.errstate(invalid="ignore", divide="ignore"):
                cv = _blocks(np.where(fin, dv, 0.0), s, np.sum) / n
            cv[n == 0] = np.nan
            lo = _blocks(np.where(fin, dv, np.inf), s, np.min)
            lo[~np.isfinite(lo)] = np.nan
        else:
            cv = lo = dv
        zz = np.where(np.isfinite(cv), zz, np.nan)   # the design's footprint only
    else:
        cv = lo = np.full(zz.shape, np.nan)
    xs = x0 + (np.arange(zz.shape[1]) * s + (s - 1) / 2) * dx
    ys = y0 + (np.arange(zz.shape[0]) * s + (s - 1) / 2) * dx
    fd, tmp = tempfile.mkstemp(suffix=".npz", prefix="dexelmill_render_")
    os.close(fd)
    ctx = None
    try:
        np.savez(tmp, xs=xs, ys=ys, z=zz * z_exaggeration, c=cv, low=lo,
                 size=np.array([width, height]),
                 gouge=np.array(np.nan if gouge_mm is None else gouge_mm),
                 label=np.array(label))
        ctx = atomic_path(path)
        out = ctx.__enter__()
        env = dict(os.environ, MPLBACKEND="Agg")
        proc = subprocess.Popen([sys.executable, "-m", "sim.output.render", tmp, str(out)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                env=env)
        return RenderJob(path, tmp, proc, ctx, out, timeout_s)
    except Exception as exc:  # noqa: BLE001 - reported by wait()
        return RenderJob(path, tmp, None, ctx, None, timeout_s, error=exc)


def _nice(x: float) -> float:
    e = 10 ** math.floor(math.log10(x))
    for m in (1, 2, 5, 10):
        if m * e >= x:
            return m * e
    return 10 * e


def _child(npz: str, out: str) -> int:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LightSource, Normalize

    from sim.output.report import GOUGE_COLOUR

    d = np.load(npz)
    xs, ys, zz, cv = d["xs"], d["ys"], d["z"], d["c"]
    width, height = (int(v) for v in d["size"])
    gouge = float(d["gouge"])
    label = str(d["label"])
    um = cv * 1000.0
    fin = np.isfinite(um)
    vlim = 1.0
    if fin.any():
        lo, hi = np.percentile(um[fin], [0.5, 99.5])
        vlim = max(abs(lo), abs(hi), 1.0)
    norm = Normalize(-vlim, vlim)
    cmap = matplotlib.colormaps["RdBu_r"]
    rgb = cmap(norm(np.where(fin, um, 0.0)))[..., :3]
    if not fin.any():
        rgb[:] = 0.75
    with np.errstate(invalid="ignore"):
        gm = (np.isfinite(d["low"]) & (d["low"] < -gouge)) if np.isfinite(gouge) else \
            np.zeros(um.shape, bool)
    rgb[gm] = matplotlib.colors.to_rgb(GOUGE_COLOUR)
    zf = np.where(np.isfinite(zz), zz, np.nanmin(zz) if np.isfinite(zz).any() else 0.0)
    ls = LightSource(azdeg=300, altdeg=40)
    dxs = float(xs[1] - xs[0]) if len(xs) > 1 else 1.0
    shaded = ls.shade_rgb(rgb, zf, vert_exag=1.0, blend_mode="soft", dx=dxs, dy=dxs)
    X, Y = np.meshgrid(xs, ys)
    dpi = 100
    fig = plt.figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    ax = fig.add_axes([0.0, 0.0, 0.84, 0.93], projection="3d")
    ax.set_proj_type("ortho")
    Z = np.ma.masked_invalid(zz)
    ax.plot_surface(X, Y, Z, facecolors=shaded, rstride=1, cstride=1, linewidth=0,
                    antialiased=False, shade=False)
    ok = np.isfinite(zz)
    if ok.any():
        xr = (X[ok].min(), X[ok].max())
        yr = (Y[ok].min(), Y[ok].max())
        zr = (float(np.nanmin(zz)), float(np.nanmax(zz)))
    else:
        xr, yr, zr = (xs[0], xs[-1]), (ys[0], ys[-1]), (0.0, 1.0)
    ax.set_xlim(*xr)
    ax.set_ylim(*yr)
    ax.set_zlim(*zr)
    ax.set_box_aspect((xr[1] - xr[0], yr[1] - yr[0], max(zr[1] - zr[0], 1e-6)), zoom=1.05)
    ax.view_init(elev=32, azim=-58)
    ax.set_axis_off()
    # scale bar: a round length along x at the top front edge (orthographic, so true to scale
    # along x wherever it is drawn)
    L = _nice(0.25 * (xr[1] - xr[0]))
    yb, zb = yr[0], zr[1]
    ax.plot([xr[0], xr[0] + L], [yb, yb], [zb, zb], color="black", lw=3)
    ax.text(xr[0] + L / 2, yb, zb, f"  {L:g} mm", color="black", fontsize=10, ha="center",
            va="top")
    if gm.any():
        jj, ii = np.nonzero(gm)
        ax.scatter(X[jj, ii], Y[jj, ii], zz[jj, ii], color=GOUGE_COLOUR, s=18,
                   depthshade=False, label="gouge")
    cax = fig.add_axes([0.86, 0.12, 0.025, 0.72])
    sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
    cb = fig.colorbar(sm, cax=cax, extend="both")
    cb.set_label(label)
    fig.text(0.02, 0.97, "Machined surface coloured by the normal deviation "
             "\n(block means; red: material left, blue: below the design"
             + (f", magenta: a node deeper than {gouge * 1000:.1f} µm (gouge)" if np.isfinite(gouge)
                else "") + ")", fontsize=9, va="top")
    fig.savefig(out, dpi=dpi)
    plt.close(fig)
    return 0


if __name__ == "__main__":
    sys.exit(_child(sys.argv[1], sys.argv[2]))
