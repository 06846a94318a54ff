"""The footprint's exact steps with and without the exit predictor (not a test): prints a table.

    .venv/bin/python benchmarks/bench_exits.py [--reps N]

``sim.analysis.inpart``'s two users of the exact footprint test, each run the old way (the
rounds of exact tests, ``locate=None``) and with the raster's predictor
(:meth:`cam.design.footprint.FootprintRaster.crossing`), alternately in this process, best
of ``--reps``: the footprint test calls, the points tested, wall and CPU seconds, and whether
the answers are identical (bit for bit).

1. ``footprint_crossings`` on the analysis lattice of the thesis-scale job's design (a 30 x 60
   mm bicubic patch, 0.01 mm, lattice origin on the patch's corner, as the job's stock puts
   it) and of the issue-12 STEP solid (74 faces, 454 patches, trimmed; 0.05 mm).
2. ``footprint_exit`` of gouge rays from design points 0..0.02 mm inside the STEP solid's
   footprint edge (its crossings), in batches of 36 as the refinement's pattern search makes
   them, 20 batches.
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


class Counted:
    """A footprint test that counts its calls and points."""

    def __init__(self, f):
        self.f, self.calls, self.points = f, 0, 0

    def __call__(self, x, y):
        self.calls += 1
        self.points += np.size(x)
        return self.f(x, y)


def timed(fn):
    t, c = time.perf_counter(), time.process_time()
    r = fn()
    return r, time.perf_counter() - t, time.process_time() - c


def compare(name, hf, run, reps, rows):
    from sim.analysis.inpart import _locator
    best = {}
    res = {}
    for _ in range(reps):
        for mode in ("exact rounds", "predicted"):
            ins = Counted(hf.inside)
            r, w, c = timed(lambda: run(ins, _locator(hf) if mode == "predicted" else None))
            b = best.get(mode)
            if b is None or w < b[2]:
                best[mode] = (ins.calls, ins.points, w, c)
            res[mode] = r
    same = all(np.array_equal(a, b) for a, b in zip(res["exact rounds"], res["predicted"]))
    for mode in ("exact rounds", "predicted"):
        calls, pts, w, c = best[mode]
        rows.append((name, mode, calls, pts, w, c, same))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--reps", type=int, default=3)
    a = ap.parse_args()
    import bench_cad
    import bench_simulate
    from cam.design.design_io import load_design
    from cam.design.heightfield import HeightField, make_height_field
    from cam.design.step import write_shape
    from sim.analysis import inpart

    rows = []
    # 1. crossings: the thesis design
    hf = HeightField(bench_simulate.thesis_design())
    hf.inside(np.zeros(1), np.zeros(1))                  # the raster, built once
    bb = inpart._bbox(hf)
    compare("crossings, thesis patch, 0.01 mm", hf,
            lambda ins, loc: inpart.footprint_crossings(ins, bb, 0.0, 0.0, 0.01, locate=loc),
            a.reps, rows)
    # the STEP solid
    tmp = Path(tempfile.mkdtemp())
    write_shape(bench_cad.solid74(), tmp / "solid74.step")
    hs = make_height_field(load_design(tmp / "solid74.step"))
    hs.inside(np.zeros(1), np.zeros(1))
    bs = inpart._bbox(hs)
    compare("crossings, STEP solid, 0.05 mm", hs,
            lambda ins, loc: inpart.footprint_crossings(ins, bs, 0.0, 0.0, 0.05,
                                                         max_fine=inpart.EDGE_FINE_NODES,
                                                         locate=loc),
            a.reps, rows)
    # 2. exits: rays from just inside the STEP solid's edge
    e, ai = inpart.footprint_crossings(hs.inside, bs, 0.013, 0.007, 0.05)
    rng = np.random.default_rng(1)
    pick = rng.choice(len(e), 36 * 20, replace=False)
    f = rng.uniform(0, 1, pick.size)
    L = np.maximum(np.linalg.norm(ai[pick] - e[pick], axis=1), 1e-12)
    xy = e[pick] + (np.minimum(rng.uniform(0, 0.02, pick.size), L) / L)[:, None] * (ai[pick] - e[pick])
    P = np.column_stack([xy, np.zeros(pick.size)])
    out = e[pick] - ai[pick]
    out /= np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-300)
    ang = np.arctan2(out[:, 1], out[:, 0]) + rng.uniform(-1.2, 1.2, pick.size)
    dv = np.column_stack([np.cos(ang), np.sin(ang), -rng.uniform(0.2, 3, pick.size)])
    dv /= np.linalg.norm(dv, axis=1, keepdims=True)
    t = rng.uniform(0.005, 0.08, pick.size)
    del f

    def exits(ins, loc):
        return [inpart.footprint_exit(ins, P[s:s + 36], dv[s:s + 36], t[s:s + 36], locate=loc)
                for s in range(0, pick.size, 36)]
    compare("exits, STEP solid, 20 x 36 rays", hs, exits, a.reps, rows)

    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end; "
          f"command: benchmarks/bench_exits.py --reps {a.reps}")
    print(f"{'what':36s} {'mode':14s} {'calls':>6s} {'points':>9s} {'wall s':>7s} {'CPU s':>7s}"
          f"  identical")
    for name, mode, calls, pts, w, c, same in rows:
        print(f"{name:36s} {mode:14s} {calls:6d} {pts:9d} {w:7.3f} {c:7.3f}  {same}")
    for i in range(0, len(rows), 2):
        print(f"{rows[i][0]:36s} ratio predicted / exact rounds: wall {rows[i + 1][4] / rows[i][4]:.2f}"
              f", CPU {rows[i + 1][5] / rows[i][5]:.2f}, calls {rows[i + 1][2]}/{rows[i][2]}")


if __name__ == "__main__":
    main()
