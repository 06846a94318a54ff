"""Timing of STEP designs (not a test): prints a table.

    .venv/bin/python benchmarks/bench_cad.py [--points N] [--grid G]

Builds with OCP a plate whose top is a B-spline z = f(x, y) through a G x G grid (bicubic:
(G - 3)^2 Bezier patches), with 6 cylindrical through holes and 4 blind pockets, writes it to
STEP, then times: loading it (read, exact conversion, trims, skin), the trimmed height field's
construction, and exact height queries at N random points over the footprint (points/s). The
same query on the bundled single-patch-per-face JSON die (cubic_bezier_die.json, untrimmed
HeightField) gives the reference rate in the same process. Best of 3 runs, wall clock.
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

from cam.design.design_io import load_design  # noqa: E402
from cam.design.heightfield import make_height_field  # noqa: E402


def best(fn, reps=3):
    t = []
    out = None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = fn()
        t.append(time.perf_counter() - t0)
    return min(t), out


def plate(G: int):
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Common, BRepAlgoAPI_Cut
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeShell
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox, BRepPrimAPI_MakeCylinder, BRepPrimAPI_MakeHalfSpace
    from OCP.GeomAPI import GeomAPI_PointsToBSplineSurface
    from OCP.gp import gp_Ax2, gp_Dir, gp_Pnt
    import OCP.collections as C

    arr = C.Array2_gp_Pnt(1, G, 1, G)
    for i in range(G):
        for j in range(G):
            x, y = -5 + 290 * i / (G - 1), -5 + 170 * j / (G - 1)
            arr.SetValue(i + 1, j + 1, gp_Pnt(x, y, 30 + 4 * np.sin(x / 23) * np.cos(y / 17)))
    surf = GeomAPI_PointsToBSplineSurface(arr, 3, 3).Surface()
    hs = BRepPrimAPI_MakeHalfSpace(BRepBuilderAPI_MakeShell(surf).Shell(), gp_Pnt(140, 80, 0)).Solid()
    part = BRepAlgoAPI_Common(BRepPrimAPI_MakeBox(gp_Pnt(0, 0, 0), 280, 160, 60).Shape(), hs).Shape()
    for k in range(6):
        cyl = BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(30 + 44 * k, 25, -1), gp_Dir(0, 0, 1)), 6, 80).Shape()
        part = BRepAlgoAPI_Cut(part, cyl).Shape()
    for k in range(4):
        pk = BRepPrimAPI_MakeBox(gp_Pnt(20 + 65 * k, 70, 18), 40, 60, 60).Shape()
        part = BRepAlgoAPI_Cut(part, pk).Shape()
    return part


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--grid", type=int, default=24)
    a = ap.parse_args()
    from cam.design.step import write_shape

    path = Path(tempfile.mkdtemp()) / "plate.step"
    write_shape(plate(a.grid), path)
    load_design(path)  # warm the imports (OCP, open3d)
    t_load, d = best(lambda: load_design(path))
    t_hf, hf = best(lambda: make_height_field(d))
    rng = np.random.default_rng(1)
    x, y = rng.uniform(0, 280, a.points), rng.uniform(0, 160, a.points)
    hf.query(x[:1000], y[:1000])
    t_q, q = best(lambda: hf.query(x, y))
    die = load_design(ROOT / "data" / "designs" / "cubic_bezier_die.json")
    hd = make_height_field(die)
    b = die.bounds
    xd, yd = rng.uniform(b[0, 0], b[1, 0], a.points), rng.uniform(b[0, 1], b[1, 1], a.points)
    hd.query(xd[:1000], yd[:1000])
    t_d, _ = best(lambda: hd.query(xd, yd))
    faces = d.info["face_count"]
    print(f"machine: {os.cpu_count()} cores; command: benchmarks/bench_cad.py --points {a.points} --grid {a.grid}")
    print(f"{'what':48s} {'value':>14s}")
    print(f"{'STEP plate: faces in file / used / trimmed':48s} {faces:>5d} / {len(d.info['used_faces'])} / {len(d.loops)}")
    print(f"{'STEP plate: Bezier patches of the used faces':48s} {len(d.patches):>14d}")
    print(f"{'load (read, convert, trims, skin) s':48s} {t_load:>14.2f}")
    print(f"{'trimmed height field build s':48s} {t_hf:>14.2f}")
    print(f"{'exact height query, STEP plate, points/s':48s} {a.points / t_q:>14.3e}")
    print(f"{'  (inside the footprint)':48s} {q.inside.mean():>13.1%}")
    print(f"{'exact height query, JSON die (reference), points/s':48s} {a.points / t_d:>14.3e}")
    print(f"{'ratio plate / die':48s} {t_d / t_q:>14.2f}")


if __name__ == "__main__":
    main()
