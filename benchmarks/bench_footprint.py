"""Timing of the footprint-edge steps' footprint tests (not a test): prints a table.

    .venv/bin/python benchmarks/bench_footprint.py [--baseline TREE]

1. ``footprint_crossings`` (sim/analysis/inpart.py) on the thesis-scale job's design (30 x 60 mm
   bicubic, 0.01 mm lattice) and on the issue-12 solid (benchmarks/bench_cad.py, the check's
   analysis lattice 0.3 mm): with the height query's ``inside`` and with
   ``HeightField.inside`` (cam/design/footprint.py; its raster's build counted), and, with
   ``--baseline TREE`` (a checkout of another revision, e.g. ``git worktree add --detach``),
   that tree's ``footprint_crossings`` with the query, in the same process: CPU seconds,
   footprint-test calls and points, and whether the crossings' inside nodes are the same.
2. The solid's trim-loop classifiers: one raster per loop (``LoopClassifier(loop)``) against
   the face's loops in one raster (``LoopClassifier(loops, n=1024)``, what trimmed designs
   use): build CPU seconds, and 1.2e6 queries (a sixth of them within 1e-9..1e-3 of an edge).
CPU seconds are this process's (``time.process_time``); the 1-minute load average is printed.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def _module(path, name):
    spec = importlib.util.spec_from_file_location(name, path)
    m = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(m)
    return m


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--baseline", metavar="TREE", help="another checkout: its footprint_crossings")
    a = ap.parse_args()
    from bench_cad import solid74
    from bench_simulate import thesis_design

    from cam.design.design_io import load_design
    from cam.design.heightfield import make_height_field
    from cam.design.step import write_shape
    from cam.design.uvloop import LoopClassifier
    import sim.analysis.inpart as ip

    base = _module(Path(a.baseline) / "sim" / "analysis" / "inpart.py", "inpart_base") \
        if a.baseline else None
    p = Path(tempfile.mkdtemp()) / "solid74.step"
    write_shape(solid74(), p)
    solid = load_design(p)
    rows = []
    for name, design, dx in (("thesis design, 0.01 mm", thesis_design(), 0.01),
                             ("issue-12 solid, 0.3 mm", solid, 0.3)):
        runs = [("query", ip, False), ("HeightField.inside", ip, True)]
        if base is not None:
            runs.insert(0, ("baseline tree, query", base, False))
        nodes = {}
        for label, mod, raster in runs:
            hf = make_height_field(design)
            hf.query(np.array([1.0, -1e3]), np.array([1.0, -1e3]))   # scenes built
            calls = []

            def inside(x, y, hf=hf, raster=raster):
                calls.append(np.size(x))
                return hf.inside(x, y) if raster else hf.query(x, y).inside

            c0 = time.process_time()
            e, ins = mod.footprint_crossings(inside, ip._bbox(hf), 0.0, 0.0, dx,
                                             max_fine=ip.EDGE_FINE_NODES)
            c = time.process_time() - c0
            nodes[label] = ins[np.lexsort((ins[:, 0], ins[:, 1]))]
            same = np.array_equal(nodes[label], next(iter(nodes.values())))
            rows.append((f"{name}: {label}", f"{c:.2f} CPU s",
                         f"{len(e)} crossings, {len(calls)} calls, {sum(calls)} points, "
                         f"inside nodes as the first row: {same}"))
    L = solid.loops[2]
    c0 = time.process_time()
    per = [LoopClassifier(lp) for lp in L]
    c_per = time.process_time() - c0
    c0 = time.process_time()
    one = LoopClassifier(list(L), n=1024)
    c_one = time.process_time() - c0
    allp = np.concatenate(L)
    lo, hi = allp.min(0), allp.max(0)
    rng = np.random.default_rng(0)
    k = rng.integers(0, len(allp), 200_000)
    P = np.vstack([rng.uniform(lo, hi, (1_000_000, 2)), allp[k] + rng.standard_normal((200_000, 2))
                   * 10.0 ** rng.uniform(-9, -3, (200_000, 1)) * (hi - lo).max()])
    c0 = time.process_time()
    ref = np.zeros(len(P), bool)
    for c in per:
        l, h = c.lo, c.lo + c.n * c.cell
        i = np.nonzero((P[:, 0] >= l[0]) & (P[:, 0] < h[0]) & (P[:, 1] >= l[1]) & (P[:, 1] < h[1]))[0]
        ref[i] ^= c.contains(P[i, 0], P[i, 1])
    q_per = time.process_time() - c0
    c0 = time.process_time()
    got = one.contains(P[:, 0], P[:, 1])
    q_one = time.process_time() - c0
    rows.append((f"solid's {len(L)} trim loops: one raster per loop", f"{c_per:.2f} CPU s",
                 f"build; 1.2e6 queries {q_per:.2f} CPU s"))
    rows.append(("  the face's loops in one raster (n 1024)", f"{c_one:.2f} CPU s",
                 f"build; 1.2e6 queries {q_one:.2f} CPU s; answers differ: "
                 f"{np.count_nonzero(got != ref)}"))
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.1f} at the end; "
          f"command: benchmarks/bench_footprint.py" + (f" --baseline {a.baseline}" if a.baseline else ""))
    for r in rows:
        print(f"{r[0]:52s} {r[1]:>12s}  {r[2]}")


if __name__ == "__main__":
    main()
