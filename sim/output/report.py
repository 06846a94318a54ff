"""report.json (keys per DESIGN.md) and the deviation / scallop images (matplotlib)."""
from __future__ import annotations

import json
import math
import os

import numpy as np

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
    m = None
    if mask is not None:
        m = mask[:my, :mx].reshape(my // s, s, mx // s, s).any(axis=(1, 3))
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


def map_image_job(path, data_mm, x0, y0, dx, title: str, label: str = "deviation [µm]",
                  gouge_mask=None, worst=None, extra_points=None, vlim_um: float | None = None,
                  where=None) -> dict:
    """Everything :func:`draw_map_png` needs, with the map already reduced for display (small:
    it can be drawn in another process)."""
    data = np.asarray(data_mm)
    red, gm, s = _reduce(data, gouge_mask, where=where)
    ny, nx = data.shape
    return {"path": str(path), "red": red, "gm": gm, "s": s, "x0": float(x0), "y0": float(y0),
            "dx": float(dx), "ny": int(ny), "nx": int(nx), "title": title, "label": label,
            "worst": worst, "extra_points": extra_points, "vlim_um": vlim_um}


def save_map_png(path, data_mm, x0, y0, dx, title: str, label: str = "deviation [µm]",
                 gouge_mask=None, worst=None, extra_points=None, vlim_um: float | None = None):
    """Diverging map (µm) centred on zero, colour bar, axes in mm, title with extremes."""
    draw_map_png(map_image_job(path, data_mm, x0, y0, dx, title, label, gouge_mask, worst,
                               extra_points, vlim_um))


def draw_map_png(job: dict) -> None:
    """Draw and write the image of a :func:`map_image_job`."""
    import matplotlib
    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.colors import TwoSlopeNorm

    red, gm, s = job["red"], job["gm"], job["s"]
    x0, y0, dx, ny, nx = job["x0"], job["y0"], job["dx"], job["ny"], job["nx"]
    worst, extra_points, vlim_um = job["worst"], job["extra_points"], job["vlim_um"]
    um = np.asarray(red, float) * 1000.0
    fin = np.isfinite(um)
    if vlim_um is None:
        if fin.any():
            lo, hi = np.percentile(um[fin], [0.5, 99.5])
            vlim_um = max(abs(lo), abs(hi), 0.1)
        else:
            vlim_um = 1.0
    extent = (x0 - dx / 2, x0 + (nx - 0.5) * dx, y0 - dx / 2, y0 + (ny - 0.5) * dx)
    fig, ax = plt.subplots(figsize=FIG_SIZE_IN, dpi=FIG_DPI)
    cmap = matplotlib.colormaps["RdBu_r"].with_extremes(bad="#d9d9d9")
    im = ax.imshow(np.ma.masked_invalid(um), origin="lower", extent=extent, cmap=cmap,
                   norm=TwoSlopeNorm(0.0, -vlim_um, vlim_um), interpolation="nearest",
                   aspect="equal")
    cb = fig.colorbar(im, ax=ax, shrink=0.85, extend="both")
    cb.set_label(job["label"])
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
    fig.suptitle(job["title"], fontsize=10)
    fig.tight_layout()
    with atomic_path(job["path"]) as tmp:
        fig.savefig(tmp, dpi=FIG_DPI)
    plt.close(fig)


def _fmt_um(v):
    return "n/a" if v is None else f"{v * 1000:.1f} µm"


def deviation_image_job(path, dev_maps, gouges, grid, vstats) -> dict:
    title = (f"vertical deviation (machined − design)\nmax excess {_fmt_um(vstats['max_excess'])}, "
             f"max gouge {_fmt_um(vstats['max_gouge'])}"
             + (f", {gouges.cells} gouge cells" if gouges is not None and gouges.cells else ""))
    return map_image_job(path, dev_maps.vertical, grid["x0"], grid["y0"], grid["dx"], title,
                         gouge_mask=None if gouges is None or not gouges.cells
                         else gouges.mask,
                         worst=None if gouges is None else gouges.worst)


def scallop_image_job(path, dev_maps, scallop, gouges, grid) -> dict:
    title = (f"normal deviation in the finished region\nscallop max {_fmt_um(scallop.max)}, "
             f"p99 {_fmt_um(scallop.p99)}, mean {_fmt_um(scallop.mean)}")
    pts = None
    if scallop.max_xy is not None:
        pts = [(scallop.max_xy[0], scallop.max_xy[1], f"max scallop {_fmt_um(scallop.max)}")]
    return map_image_job(path, dev_maps.normal, grid["x0"], grid["y0"], grid["dx"], title,
                         label="normal deviation [µm]",
                         gouge_mask=None if gouges is None or not gouges.cells
                         else (gouges.mask & scallop.region),
                         worst=None, extra_points=pts, where=scallop.region)


def deviation_image(path, dev_maps, gouges, grid, vstats):
    draw_map_png(deviation_image_job(path, dev_maps, gouges, grid, vstats))


def scallop_image(path, dev_maps, scallop, gouges, grid):
    draw_map_png(scallop_image_job(path, dev_maps, scallop, gouges, grid))


class ImageWorker:
    """Draws map images in a child process (``python -m sim.output.report``), which imports
    matplotlib at once and then draws each job it is sent, on another core than the caller's.

    ``submit(job)`` hands over a :func:`map_image_job` (pickled to a temporary file; only its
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
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot  # noqa: F401 - the import is most of the start-up cost
    for line in sys.stdin:
        name = line.strip()
        if not name:
            continue
        with open(name, "rb") as fh:
            job = pickle.load(fh)
        draw_map_png(job)
        print("ok " + job["path"], flush=True)
    return 0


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


if __name__ == "__main__":
    import sys
    sys.exit(_worker())
