"""Timing of the design geometry (not a test): prints a table.

    .venv/bin/python benchmarks/bench_bezier.py [--points N]

Rows: patch evaluation of N points with first and second derivatives (bicubic, rational
bicubic-by-quadratic, degree 5x5), surface properties (normals + principal curvatures) from
those derivatives, and HeightField.query on an N-point xy grid over each bundled design.
Each figure is the best of 3 runs: wall clock and the process's CPU time (the evaluation is
single-threaded NumPy, so on a machine loaded by other work the CPU time is the idle figure;
open3d's ray casting in HeightField may use several threads).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cam.design.bezier import BezierPatch  # noqa: E402
from cam.design.design_io import load_design  # noqa: E402
from cam.design.differential import surface_properties  # noqa: E402


def best(fn, reps=3):
    """(best wall seconds, CPU seconds of that run): on a loaded machine the CPU time of this
    (single-threaded NumPy) code is what it would take on an idle core."""
    t = []
    for _ in range(reps):
        c0 = time.process_time()
        t0 = time.perf_counter()
        fn()
        t.append((time.perf_counter() - t0, time.process_time() - c0))
    return min(t)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=1_000_000)
    a = ap.parse_args(argv)
    N = a.points
    rng = np.random.default_rng(0)
    u, w = rng.random(N), rng.random(N)
    D = ROOT / "data" / "designs"
    case = load_design(D / "case_study_corrected.json").patches[0]
    die = load_design(D / "cubic_bezier_die.json").patches[0]
    p55 = BezierPatch(rng.uniform(-10, 10, (6, 6, 3)))
    rows = []
    print(f"dexelmill design-geometry benchmark: N = {N:,} points, {os.cpu_count()} CPU(s), "
          f"numpy {np.__version__}, load average before: {os.getloadavg()[0]:.1f} "
          f"(other processes share the cores; figures scale with it)")
    for label, p in (("bicubic 3x3 (case study)", case), ("rational 3x2 (die)", die),
                     ("polynomial 5x5", p55)):
        for order in (0, 1, 2):
            p.evaluate(u[:1000], w[:1000], order)
            t = best(lambda: p.evaluate(u, w, order))
            rows.append((f"evaluate {label}, order {order}", t, N))
    d = case.evaluate(u, w, 2)
    rows.append(("surface_properties (normals, k1, k2, dirs)", best(lambda: surface_properties(d)), N))
    from cam.design.heightfield import HeightField

    side = int(round(np.sqrt(N)))
    for name in ("case_study_corrected", "cubic_bezier_die", "compound_crhs_die"):
        des = load_design(D / f"{name}.json")
        t0 = time.perf_counter()
        hf = HeightField(des)
        tb = time.perf_counter() - t0
        b = des.bounds
        X, Y = np.meshgrid(np.linspace(b[0, 0], b[1, 0], side), np.linspace(b[0, 1], b[1, 1], side))
        t = best(lambda: hf.query(X, Y), reps=2)
        q = hf.query(X, Y)
        rows.append((f"HeightField.query {name} grid ({q.inside.mean():.0%} inside; build {tb:.2f} s)",
                     t, X.size))
    print(f"load average after: {os.getloadavg()[0]:.1f}")
    w0 = max(len(r[0]) for r in rows)
    print(f"{'operation':<{w0}}  {'points':>10}  {'wall s':>8}  {'CPU s':>8}  {'us/point':>8}")
    for label, (t, c), n in rows:
        print(f"{label:<{w0}}  {n:>10,}  {t:>8.3f}  {c:>8.3f}  {t / n * 1e6:>8.3f}")


if __name__ == "__main__":
    main()
