"""Timing of STEP designs (not a test): prints a table.

    .venv/bin/python benchmarks/bench_cad.py [--points N] [--grid G] [--no-check]
                                             [--only-check] [--check-reps N]
                                             [--check-resolution MM] [--numpy-too]
                                             [--kernel-rate N] [--write-reports DIR]

1. Builds with OCP a plate whose top is a B-spline z = f(x, y) fitted through a G x G grid,
   with 6 cylindrical through holes and 4 blind pockets, writes it to STEP, then times: loading
   it (read, exact conversion, trims, skin), the trimmed height field's construction, and exact
   height queries at N random points over the footprint (points/s). The same query on the
   bundled JSON die (cubic_bezier_die.json, untrimmed HeightField) gives the reference rate in
   the same process. Best of 3 runs; wall clock and CPU seconds (all threads).
2. The issue-12 solid: a 280 x 160 mm block whose top interpolates a 29 x 17 grid (28 x 16
   bicubic spans), 38 through holes and 6 blind pockets: 74 faces, 454 Bezier patches on the
   faces seen from +Z. Times ``load_design`` on its STEP file (best of 3).
3. ``sim.check`` of a raster program (41 passes along x, 4 mm apart, following the top 0.3 mm
   above it, ball d = 10) over that solid at 0.05 mm (about 1.8e7 nodes), and of the same
   program against a single bicubic patch over the same 280 x 160 mm as a JSON design (same
   stock, same node count), in the same process after a 0.2 mm warm-up of each (Taichi
   compiles), the two alternated ``--check-reps`` times: the ratio STEP / JSON of the best
   wall and of the best CPU seconds, and of the medians.  ``--only-check``: only 3. (and the
   solid's STEP file it needs); ``--write-reports DIR``: both checks' reports without timings, for diffing.
   ``--numpy-too``: the two checks also with the patch solves in NumPy
   (``PatchBatch.use_kernel = False``: the Newton of the height query and the closest points
   without :mod:`kernels.patch`), all four alternated, and the ratio of each path.
4. ``--kernel-rate N``: on the issue-12 solid, points/s of the exact solves with
   :mod:`kernels.patch` and in NumPy, the same points in the same process, alternated (best
   of 3, CPU seconds of all threads too): the height query at N random points, its Newton
   alone (``HeightField._newton_many`` on the query's seeded points) and
   ``closest_point_distance`` from the query's feet to points 0.01 .. 0.3 mm above them.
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
    """((best wall s, its CPU s), result) of ``reps`` runs."""
    t = []
    out = None
    for _ in range(reps):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        t.append((time.perf_counter() - t0, time.process_time() - c0))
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


def top(x, y):
    """Top of the issue-12 solid, mm."""
    return 30 + 4 * np.sin(x / 23) * np.cos(y / 17)


def solid74():
    """The issue-12 solid (module doc, 2.): 74 faces, 454 Bezier patches seen from +Z."""
    from OCP.BRepAlgoAPI import BRepAlgoAPI_Common, BRepAlgoAPI_Cut
    from OCP.BRepBuilderAPI import BRepBuilderAPI_MakeShell
    from OCP.BRepPrimAPI import BRepPrimAPI_MakeBox, BRepPrimAPI_MakeCylinder, BRepPrimAPI_MakeHalfSpace
    from OCP.GeomAPI import GeomAPI_PointsToBSplineSurface
    from OCP.gp import gp_Ax2, gp_Dir, gp_Pnt
    import OCP.collections as C

    gx, gy, holes, pockets = 29, 17, 38, 6
    arr = C.Array2_gp_Pnt(1, gx, 1, gy)
    for i in range(gx):
        for j in range(gy):
            x, y = -5 + 290 * i / (gx - 1), -5 + 170 * j / (gy - 1)
            arr.SetValue(i + 1, j + 1, gp_Pnt(x, y, float(top(x, y))))
    b = GeomAPI_PointsToBSplineSurface()
    b.Interpolate(arr)
    hs = BRepPrimAPI_MakeHalfSpace(BRepBuilderAPI_MakeShell(b.Surface()).Shell(), gp_Pnt(140, 80, 0)).Solid()
    part = BRepAlgoAPI_Common(BRepPrimAPI_MakeBox(gp_Pnt(0, 0, 0), 280, 160, 60).Shape(), hs).Shape()
    tools = C.List_TopoDS_Shape()
    for k in range(holes):  # two rows of through holes, r 5, at y = 18 and 142
        cx = 14 + 252 / (holes // 2 - 1) * (k // 2)
        tools.Append(BRepPrimAPI_MakeCylinder(gp_Ax2(gp_Pnt(cx, 18 if k % 2 == 0 else 142, -1),
                                                     gp_Dir(0, 0, 1)), 5, 80).Shape())
    w = 260 / pockets
    for k in range(pockets):  # a row of blind pockets to z = 18 across the middle
        tools.Append(BRepPrimAPI_MakeBox(gp_Pnt(12 + w * k, 45, 18), w - 8, 70, 60).Shape())
    args = C.List_TopoDS_Shape()
    args.Append(part)
    cut = BRepAlgoAPI_Cut()
    cut.SetArguments(args)
    cut.SetTools(tools)
    cut.Build()
    return cut.Shape()


def raster_program(path: Path, step_y: float = 4.0, step_x: float = 20.0, above: float = 0.3):
    """A zig-zag finishing raster over 0..280 x 0..160 following ``top`` (G-code file)."""
    lines = ["G21 G90 G17", "G0 Z50", "G0 X0 Y0", f"G1 Z{top(0, 0) + above:.4f} F2000"]
    xs = np.arange(0.0, 280.0 + 1e-9, step_x)
    for j, y in enumerate(np.arange(0.0, 160.0 + 1e-9, step_y)):
        for x in (xs if j % 2 == 0 else xs[::-1]):
            lines.append(f"G1 X{x:.3f} Y{y:.3f} Z{top(x, y) + above:.4f}")
    lines += ["G0 Z50", "M2"]
    path.write_text("\n".join(lines) + "\n")
    return len(lines)


def single_patch_json(path: Path):
    """One bicubic patch over 0..280 x 0..160 (z near ``top``) as a JSON design."""
    from cam.design.bezier import BezierPatch, Design
    from cam.design.design_io import save_design

    u = np.linspace(0, 1, 4)
    X, Y = np.meshgrid(280 * u, 160 * u, indexing="ij")
    P = np.stack([X, Y, top(X, Y)], -1)
    save_design(Design("single bicubic patch 280 x 160", [BezierPatch(P)]), path)


def _without_timings(rep):
    """The report without its timing entries (for diffing two runs)."""
    if isinstance(rep, dict):
        return {k: _without_timings(v) for k, v in rep.items()
                if k not in ("timing_s", "timings", "cpu_s", "sweep_kernels", "linearize")}
    if isinstance(rep, list):
        return [_without_timings(v) for v in rep]
    return rep


def _numbers(rep, path=""):
    """{path: number} of a report (timings left out)."""
    out = {}
    if isinstance(rep, dict):
        for k, v in rep.items():
            out.update(_numbers(v, f"{path}/{k}"))
    elif isinstance(rep, list):
        for i, v in enumerate(rep):
            out.update(_numbers(v, f"{path}[{i}]"))
    elif isinstance(rep, (int, float)) and not isinstance(rep, bool):
        out[path] = float(rep)
    return out


def _report_diff(runs, np_runs):
    """The largest difference between a number of the kernel runs' reports and the NumPy
    runs' (first run of each)."""
    big = 0.0
    for i in (0, 1):
        a = _numbers(_without_timings(runs[0][i][2].report))
        b = _numbers(_without_timings(np_runs[0][i][2].report))
        for k in set(a) & set(b):
            if a[k] != b[k] and not (np.isnan(a[k]) and np.isnan(b[k])):
                big = max(big, abs(a[k] - b[k]))
    return big


def kernel_rates(design, n, row):
    """Section 4 (module doc): rows of points/s, kernel vs NumPy."""
    from cam.design.heightfield import HeightField
    from cam.design.patch_batch import PatchBatch
    from sim.analysis.deviation import closest_point_distance

    hf = make_height_field(design)
    rng = np.random.default_rng(4)
    b = design.bounds
    x, y = rng.uniform(b[0, 0], b[1, 0], n), rng.uniform(b[0, 1], b[1, 1], n)
    seeded = []
    orig = HeightField._newton_many

    def spy(self, pk, xx, yy, u, w):
        if not seeded:
            seeded.append((pk.copy(), xx.copy(), yy.copy(), np.array(u), np.array(w)))
        return orig(self, pk, xx, yy, u, w)
    HeightField._newton_many = spy
    try:
        q = hf.query(x, y)
    finally:
        HeightField._newton_many = orig
    i = np.flatnonzero(q.inside)
    pz = q.z[i] + rng.uniform(0.01, 0.3, i.size)
    jobs = [("height query (seed, Newton, trims, retries)", n, lambda: hf.query(x, y)),
            ("  its Newton alone (HeightField._newton_many)", seeded[0][0].size,
             lambda: hf._newton_many(*seeded[0])),
            ("closest_point_distance from the feet", i.size,
             lambda: closest_point_distance(design, q.patch[i], q.u[i], q.w[i], x[i], y[i], pz))]
    for what, m, fn in jobs:
        fn()
        t = {True: [], False: []}
        res = {}
        for _ in range(3):
            for k in (True, False):
                PatchBatch.use_kernel = k
                try:
                    (tt, cc), res[k] = best(fn, reps=1)
                finally:
                    PatchBatch.use_kernel = True
                t[k].append((tt, cc))
        tk, ck = min(v[0] for v in t[True]), min(v[1] for v in t[True])
        tn, cn = min(v[0] for v in t[False]), min(v[1] for v in t[False])
        row(f"{what}, {m:.2g} pts", f"{m / tk / 1e6:.2f} M/s",
            f"kernel; NumPy {m / tn / 1e6:.2f} M/s; wall x{tn / tk:.2f}, CPU x{cn / ck:.2f} "
            f"({m / ck / 1e6:.2f} vs {m / cn / 1e6:.2f} M per CPU s)")


def timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    return time.perf_counter() - t0, time.process_time() - c0, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--points", type=int, default=1_000_000)
    ap.add_argument("--grid", type=int, default=24)
    ap.add_argument("--no-check", action="store_true", help="skip the 1.8e7-node check timing")
    ap.add_argument("--only-check", action="store_true", help="only the check timing (3.)")
    ap.add_argument("--check-reps", type=int, default=1, help="best of this many checks each")
    ap.add_argument("--check-resolution", type=float, default=0.05)
    ap.add_argument("--write-reports", metavar="DIR", help="write both checks' reports, "
                    "timings left out, as DIR/report_json.json and DIR/report_step.json")
    ap.add_argument("--numpy-too", action="store_true",
                    help="also time both checks with the patch solves in NumPy")
    ap.add_argument("--kernel-rate", type=int, default=0, metavar="N",
                    help="points/s of the patch solves, kernel vs NumPy, at N points")
    a = ap.parse_args()
    from cam.design.step import write_shape

    tmp = Path(tempfile.mkdtemp())
    rows = []

    def row(what, value, note=""):
        rows.append((what, value, note))

    if not a.only_check:
        path = tmp / "plate.step"
        write_shape(plate(a.grid), path)
        load_design(path)  # warm the imports (OCP, open3d)
        (t_load, c_load), d = best(lambda: load_design(path))
        (t_hf, c_hf), hf = best(lambda: make_height_field(d))
        rng = np.random.default_rng(1)
        x, y = rng.uniform(0, 280, a.points), rng.uniform(0, 160, a.points)
        hf.query(x[:1000], y[:1000])
        (t_q, c_q), q = best(lambda: hf.query(x, y))
        die = load_design(ROOT / "data" / "designs" / "cubic_bezier_die.json")
        hd = make_height_field(die)
        b = die.bounds
        xd, yd = rng.uniform(b[0, 0], b[1, 0], a.points), rng.uniform(b[0, 1], b[1, 1], a.points)
        hd.query(xd[:1000], yd[:1000])
        (t_d, c_d), _ = best(lambda: hd.query(xd, yd))
        n = a.points
        row("STEP plate: faces in file / used / trimmed",
            f"{d.info['face_count']} / {len(d.info['used_faces'])} / {len(d.loops)}")
        row("STEP plate: Bezier patches of the used faces", f"{len(d.patches)}")
        row("  load (read, convert, trims, skin)", f"{t_load:.2f} s", f"{c_load:.2f} CPU s")
        row("  trimmed height field build", f"{t_hf:.2f} s", f"{c_hf:.2f} CPU s")
        row(f"  exact height query, {n:.0e} random points", f"{n / t_q / 1e6:.3f} M/s",
            f"{n / c_q / 1e6:.3f} M per CPU s; {q.inside.mean():.1%} inside")
        row("  JSON die HeightField, same query (reference)", f"{n / t_d / 1e6:.3f} M/s",
            f"{n / c_d / 1e6:.3f} M per CPU s")
        row("  ratio plate rate / die rate", f"{t_d / t_q:.2f}", f"CPU {c_d / c_q:.2f}")

    s74 = tmp / "solid74.step"
    write_shape(solid74(), s74)
    (t74, c74), d74 = best(lambda: load_design(s74), reps=1 if a.only_check or a.kernel_rate else 3)
    row("issue-12 solid: faces in file / used / patches",
        f"{d74.info['face_count']} / {len(d74.info['used_faces'])} / {len(d74.patches)}")
    if not a.only_check:
        row("  load_design (goal < 3 s)", f"{t74:.2f} s", f"{c74:.2f} CPU s")

    if a.kernel_rate:
        kernel_rates(d74, a.kernel_rate, row)

    if not a.no_check:
        import sim
        from cam.design.patch_batch import PatchBatch

        prog = tmp / "raster.ngc"
        nlines = raster_program(prog)
        js = tmp / "single_patch.json"
        single_patch_json(js)
        dj = load_design(js)
        opts = dict(stock="0,0,0:280,160,40", max_gouge=0.05)
        for dd in (dj, d74):  # warm-up: Taichi kernels, scenes (0.2 mm: a job the sweep
            # kernels run, not the NumPy sweep of small jobs)
            sim.check(str(prog), dd, "ball:d=10", resolution=0.2, **opts)
        def both():
            return (timed(lambda: sim.check(str(prog), dj, "ball:d=10",
                                            resolution=a.check_resolution, **opts)),
                    timed(lambda: sim.check(str(prog), d74, "ball:d=10",
                                            resolution=a.check_resolution, **opts)))

        runs = []   # the two checks alternated, best of --check-reps each
        np_runs = []
        for _ in range(a.check_reps):
            runs.append(both())
            if a.numpy_too:
                PatchBatch.use_kernel = False
                try:
                    np_runs.append(both())
                finally:
                    PatchBatch.use_kernel = True
        # best wall and best CPU of each, over the alternated runs
        tj, rj = min(r[0][0] for r in runs), runs[0][0][2]
        ts, rs = min(r[1][0] for r in runs), runs[0][1][2]
        cj, cs = min(r[0][1] for r in runs), min(r[1][1] for r in runs)
        if a.write_reports:
            import json
            out = Path(a.write_reports)
            out.mkdir(parents=True, exist_ok=True)
            for name, r in (("json", rj), ("step", rs)):
                (out / f"report_{name}.json").write_text(json.dumps(
                    _without_timings(r.report), indent=1, sort_keys=True, default=str) + "\n")
        g = rs.report["grid"]
        nodes = g.get("nx", 0) * g.get("ny", 0)
        row(f"check at {a.check_resolution} mm: program lines / nodes", f"{nlines} / {nodes:.3g}",
            f"best (and median) wall and CPU of {a.check_reps} alternated runs")
        row("  single-patch JSON design", f"{tj:.1f} s", f"{cj:.1f} CPU s")
        row("  issue-12 STEP solid (trimmed)", f"{ts:.1f} s", f"{cs:.1f} CPU s")
        row("  ratio STEP / JSON (goal <= 2)", f"{ts / tj:.2f}", f"CPU {cs / cj:.2f}")
        # the medians too: on a shared machine one lucky run moves a best-of ratio
        med = [float(np.median([r[i][c] for r in runs])) for i in (0, 1) for c in (0, 1)]
        row("  median ratio STEP / JSON", f"{med[2] / med[0]:.2f}",
            f"CPU {med[3] / med[1]:.2f}; medians {med[0]:.2f} / {med[2]:.2f} s")
        if np_runs:
            tjn, tsn = min(r[0][0] for r in np_runs), min(r[1][0] for r in np_runs)
            cjn, csn = min(r[0][1] for r in np_runs), min(r[1][1] for r in np_runs)
            row("  patch solves in NumPy: single-patch JSON", f"{tjn:.1f} s", f"{cjn:.1f} CPU s")
            row("  patch solves in NumPy: issue-12 STEP solid", f"{tsn:.1f} s", f"{csn:.1f} CPU s")
            row("  patch solves in NumPy: ratio STEP / JSON", f"{tsn / tjn:.2f}",
                f"CPU {csn / cjn:.2f}")
            same = all(_without_timings(x[i][2].report) == _without_timings(y[i][2].report)
                       for x, y in zip(runs, np_runs) for i in (0, 1))
            row("  reports kernel == NumPy (bit for bit)", "yes" if same else "no",
                "" if same else f"largest difference {_report_diff(runs, np_runs):.2g} mm")
        for name, r in (("JSON", rj), ("STEP", rs)):
            tm = dict(r.report.get("timings", {}) or r.report.get("timing_s", {}))
            tm.update(r.report.get("analysis", {}).get("timing_s", {}))
            top = sorted(((k, v) for k, v in tm.items() if isinstance(v, (int, float))
                          and k not in ("total", "deviation_total")), key=lambda kv: -kv[1])[:7]
            row(f"  {name} largest timings (s)", ", ".join(f"{k} {v:.2f}" for k, v in top))

    load = os.getloadavg()[0]
    print(f"machine: {os.cpu_count()} cores, load average {load:.1f} at the end; command: "
          f"benchmarks/bench_cad.py --points {a.points} --grid {a.grid}"
          + (" --no-check" if a.no_check else f" --check-resolution {a.check_resolution}")
          + (" --only-check" if a.only_check else "") + f" --check-reps {a.check_reps}"
          + (" --numpy-too" if a.numpy_too else "")
          + (f" --kernel-rate {a.kernel_rate}" if a.kernel_rate else ""))
    print(f"{'what':50s} {'value':>14s}  note")
    for what, value, note in rows:
        print(f"{what:50s} {value:>14s}  {note}")


if __name__ == "__main__":
    main()
