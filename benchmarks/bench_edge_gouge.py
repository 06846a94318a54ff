"""Cost of the footprint-edge steps of the gouge measure (not a test): prints a table.

    .venv/bin/python benchmarks/bench_edge_gouge.py [--program P --design D --tool T --resolution R]

Runs ``check`` (the demo's finishing program on the cubic-Bezier die by default) twice in one
process: with the steps of :mod:`sim.analysis.inpart` (the gouge ray clipped at the footprint,
the gouge candidates on the footprint's edge), and with both switched off (the clip a no-op,
no edge candidates).  Each figure is the best of 3 runs, the process's CPU time (single
threaded NumPy; the simulation's Taichi kernels run first in both and are warmed up).  The
ratio is of the whole ``check``; the reported gouge of each run is printed beside it.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--program", default=str(ROOT / "tests" / "data" / "demo_finish.nc"))
    ap.add_argument("--design", default=str(ROOT / "data" / "designs" / "cubic_bezier_die.json"))
    ap.add_argument("--tool", default="ball:d=5")
    ap.add_argument("--resolution", type=float, default=0.1)
    a = ap.parse_args()
    from sim import api
    import sim.analysis.inpart as ip
    import sim.analysis.extremes as ex

    def run():
        t = time.process_time()
        cr = api.check(a.program, a.design, a.tool, max_gouge=0.02, resolution=a.resolution)
        return time.process_time() - t, cr.simulation.report["gouge"]["worst"]

    run()                                         # warm-up (Taichi's compile, imports)
    rows = {}
    on = (ip.edge_gouge_candidates, ex.clip_thickness, ex.crossings)
    off = (lambda *a_, **k: np.zeros((0, 3)), lambda *a_, **k: None, lambda *a_, **k: None)
    for name, fns in (("with the edge steps", on), ("without", off)):
        ip.edge_gouge_candidates, ex.clip_thickness, ex.crossings = fns
        res = [run() for _ in range(3)]
        rows[name] = (min(r[0] for r in res), res[0][1])
    ip.edge_gouge_candidates, ex.clip_thickness, ex.crossings = on
    base = rows["without"][0]
    print(f"{'check':24s} {'CPU s':>8s} {'ratio':>6s}  worst gouge (mm) at")
    for name, (cpu, w) in rows.items():
        at = "-" if w is None else f"{w['depth_mm']:.5f} at ({w['x']:.3f}, {w['y']:.5f})"
        print(f"{name:24s} {cpu:8.2f} {cpu / base:6.2f}  {at}")


if __name__ == "__main__":
    main()
