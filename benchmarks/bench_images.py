"""Drawing the map images (the image process's work), in fresh processes.

    .venv/bin/python benchmarks/bench_images.py [--repeat N] [--baseline REV]

Three image jobs of a thesis-size map (6,001 x 3,001 nodes at 10 µm, scallop-like ridges,
a gouge patch, limits drawn) are made once (``sim.output.report.map_image_job``: the
reduction and histogram, in this process) and pickled; each child is the image process of a
job (``python -m sim.output.report``, the tree's own), which is handed the three job files on
its standard input and writes the three PNGs.  Wall and CPU seconds of each child, imports
included; with ``--baseline REV`` REV's tree draws the same jobs, the trees taking turns.
Prints a table; not a test.
"""
from __future__ import annotations

import argparse
import os
import pickle
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def make_jobs(out: Path) -> list[str]:
    from sim.output import report as R
    ny, nx, dx = 3001, 6001, 0.01
    y, x = np.mgrid[0:ny, 0:nx] * dx
    dev = 0.006 * (1 + np.cos(2 * np.pi * y / 0.5)) + 0.0005 * np.sin(x)   # ridges, mm
    dev[:, :40] = np.nan
    dev[1400:1500, 2000:2300] = -0.03                                     # a gouge
    gm = np.nan_to_num(dev) < -0.02
    where = np.isfinite(dev)
    limits = [(-20.0, "gouge limit 20.0 µm"), (60.0, "scallop limit 60.0 µm")]
    rng = (int(where.sum()), float(np.nanmin(dev)), float(np.nanmax(dev)))
    paths = []
    for k, title in enumerate(("normal deviation", "vertical deviation", "scallop")):
        job = R.map_image_job(out / f"{k}.png", dev, 0.0, 0.0, dx, title, gouge_mask=gm,
                              worst={"x": 21.0, "y": 14.5, "depth_mm": 0.03, "line": 12},
                              where=where, limits_um=limits, hist_range=rng)
        p = out / f"{k}.pkl"
        p.write_bytes(pickle.dumps(job))
        paths.append(str(p))
    return paths


def draw(tree: Path, jobs: list[str]) -> tuple[float, float]:
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "sim.output.report"], check=True, text=True,
                         input="".join(j + "\n" for j in jobs), capture_output=True,
                         env=dict(os.environ, MPLBACKEND="Agg", PYTHONPATH=str(tree))).stdout
    if out.count("ok ") != len(jobs):
        raise SystemExit(f"the image process of {tree} drew {out.count('ok ')} of {len(jobs)}")
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.perf_counter() - t0, r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=4)
    ap.add_argument("--baseline", help="also draw with git REV's tree, alternately")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="dexelmill_bench_") as tmp:
        tmp = Path(tmp)
        jobs = make_jobs(tmp)
        from _trees import compile_tree, export_tree
        compile_tree(ROOT)
        trees = {"this tree": ROOT}
        if a.baseline:
            trees[f"baseline ({a.baseline})"] = export_tree(a.baseline, tmp / "base")
        runs = {k: [] for k in trees}
        draw(ROOT, jobs)                                  # warm-up (font cache, page cache)
        for i in range(a.repeat):
            for k in (list(trees) if i % 2 == 0 else list(trees)[::-1]):
                runs[k].append(draw(trees[k], jobs))
    print(f"three map images of a 6001 x 3001 map drawn in a fresh process (imports included), "
          f"{a.repeat} runs each, alternately; load average {os.getloadavg()[0]:.1f}")
    print(f"{'tree':<28}{'wall s best':>12}{'median':>8}{'CPU s best':>12}{'median':>8}")
    for k, r in runs.items():
        w, c = np.array(r).T
        print(f"{k:<28}{w.min():>12.2f}{np.median(w):>8.2f}{c.min():>12.2f}{np.median(c):>8.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
