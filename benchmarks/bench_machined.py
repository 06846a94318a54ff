"""Exact machined height at arbitrary points: the Taichi kernel against the NumPy path (not a
test): prints a table.

    .venv/bin/python benchmarks/bench_machined.py [--points N] [--repeat K]

The thesis-scale finishing program (``bench_simulate.thesis_program``: ball d = 5, 0.5 mm
side step, 0.58 mm segments, ~100 candidate segments per point) as a
:class:`cam.swept.MachinedSurface`; ``height`` at N random points over the part, with the
kernel (``use_kernel``, after one warm-up call that loads it from Taichi's cache) and in
NumPy, alternately, in this process.  Figures: best of K, wall and CPU seconds (all threads:
the kernel runs on every core, NumPy on one); the largest height difference and the share of
points whose move differs (ties to rounding at the raster's crests).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    import bench_simulate as bs
    from sim import gcode
    from sim.analysis.surface import from_moves
    d = bs.thesis_design()
    moves = gcode.parse_string(bs.thesis_program(d)).moves
    ms = from_moves(moves, np.full(len(moves), 2.5), np.full(len(moves), 2.5), 10.0)
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 30, a.points)
    y = rng.uniform(0, 60, a.points)
    ms.height(x[:100], y[:100])                   # warm-up: Taichi start, kernel load
    rows = {"kernel": [], "numpy": []}
    out = {}
    for _ in range(a.repeat):
        for name, use in (("kernel", True), ("numpy", False)):
            ms.use_kernel = use
            t, c = time.perf_counter(), time.process_time()
            out[name] = ms.height(x, y)
            rows[name].append((time.perf_counter() - t, time.process_time() - c))
    dz = float(np.abs(out["kernel"][0] - out["numpy"][0]).max())
    dm = float((out["kernel"][1] != out["numpy"][1]).mean())
    kw, kc = (min(r[i] for r in rows["kernel"]) for i in (0, 1))
    nw, nc = (min(r[i] for r in rows["numpy"]) for i in (0, 1))
    print(f"MachinedSurface.height, thesis-scale raster ({len(ms.seg)} segments), "
          f"{a.points} points, best of {a.repeat}")
    print(f"{'path':8s} {'wall s':>8s} {'CPU s':>8s} {'us/pt (CPU)':>12s}")
    for name, (w, c) in (("numpy", (nw, nc)), ("kernel", (kw, kc))):
        print(f"{name:8s} {w:8.3f} {c:8.3f} {1e6 * c / a.points:12.2f}")
    print(f"ratio numpy/kernel: wall {nw / kw:.1f}x, CPU {nc / kc:.1f}x; "
          f"max |dz| {dz:.2e} mm; moves differ at {100 * dm:.3f} % of the points")
    return 0


if __name__ == "__main__":
    sys.exit(main())
