"""Tiled sweeps: throughput against tile size and workers, tiling overhead, memory.

    PYTHONPATH=. .venv/bin/python benchmarks/bench_scale.py [--resolution 0.05]
        [--tiles 256,512,1024] [--workers 1,2] [--memory-run 0.003]

Prints a table: for tiger.nc (67,424 moves, flat d = 2.5) at ``--resolution`` mm, the untiled
sweep (sim.simulation.simulate, in memory) and the tiled sweep (sim.tiled.simulate_tiled into
heightmap.zarr) per tile size and engine: wall seconds of the sweep, nodes/s, segment.tile
visits/s, overhead against the untiled run of the same process (same grid, Taichi already
warm), and the 1 -> 2 worker efficiency (Dask LocalCluster; t1 / (2 t2)).  Each figure is the
best of ``--repeat`` runs.  ``--memory-run DX`` then runs ``dexelmill simulate tiger.nc
--resolution DX --tile auto --memory 4`` as a child process and samples the resident memory of
its whole process tree every 0.2 s (psutil), printing the peak.  ``--analysis-run DX`` does
the same for ``simulate`` with a design (a cylinder and a raster from tests/_cases.py,
``--analysis-size`` mm long) untiled and with ``--tile N`` (``--analysis-tiles``): the peak of
the design analysis tile by tile against the whole map.  The machine and command are
printed with the figures.
"""
from __future__ import annotations

import argparse
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
TIGER = ROOT.parent / "shared" / "data" / "gcode" / "tiger.nc"


def _job(dx):
    from cam.tools import Cutter
    from sim.gcode import parse_file
    from sim.pipeline import auto_box
    moves = parse_file(str(TIGER)).moves
    tool = Cutter(2.5, 0.0)
    lo, hi = auto_box(moves, None, 1.25)
    return moves, tool, (*lo, *hi)


def untiled(moves, tool, box, dx):
    from sim.simulation import simulate
    from sim.stock import Stock
    st = Stock.box(*box, dx)
    t0, c0 = time.perf_counter(), time.process_time()
    simulate(moves, tool, st, progress=False)
    return (time.perf_counter() - t0, time.process_time() - c0), st


def tiled(moves, tool, box, dx, tile, out, engine=None):
    from sim.tiled import simulate_tiled
    from sim.tiles import tile_grid
    nx = int(np.floor((box[3] - box[0]) / dx + 1e-9)) + 1      # as Stock.box
    ny = int(np.floor((box[4] - box[1]) / dx + 1e-9)) + 1
    g = tile_grid(float(box[0]), float(box[1]), dx, nx, ny, tile)
    t0, c0 = time.perf_counter(), time.process_time()
    tr = simulate_tiled(moves, tool, g, top=box[5], bottom=box[2], out=out, engine=engine)
    return (time.perf_counter() - t0, time.process_time() - c0), tr


def memory_run(dx, mem_gb=4.0):
    """The CLI at ``dx`` with --tile auto --memory; peak RSS of the process tree (psutil)."""
    out = Path(tempfile.mkdtemp(prefix="bench_scale_mem_"))
    cmd = [sys.executable, "-m", "sim.cli", "simulate", str(TIGER), "--tool", "flat:d=2.5",
           "--resolution", str(dx), "--tile", "auto", "--memory", str(mem_gb), "--out",
           str(out), "--mesh", "ply"]
    return _peak_run(cmd, out)


def _analysis_job(folder: Path, size_mm: float):
    """A convex cylinder design (radius 20 mm, walls to 40 degrees, ``size_mm`` long) and a
    ball d = 2 raster over it 0.5 mm apart (tests/_cases.py), with one gouging plunge."""
    sys.path.insert(0, str(ROOT / "tests"))
    from _cases import cylinder_design, cylinder_passes, raster_program
    from cam.design.design_io import save_design
    save_design(cylinder_design(20.0, 40.0, True, 0.0, size_mm), folder / "cyl.json")
    passes = cylinder_passes(20.0, 0.5, 40.0, True, R=1.0)
    k = len(passes) // 2
    y, z = passes[k]
    text, _ = raster_program(passes, x_start=-0.5, x_end=size_mm + 0.5, extra={
        k: [f"G1 X{0.4 * size_mm:.3f}", f"G1 Z{z - 0.01:.4f}", f"G1 X{0.45 * size_mm:.3f}",
            f"G1 Z{z:.4f}", f"G1 X{size_mm + 0.5:.3f}"]})
    (folder / "cyl.nc").write_text(text)
    return folder / "cyl.nc", folder / "cyl.json"


def analysis_runs(dx, size_mm, tiles, repeat=1):
    """The design analysis' memory and time: ``dexelmill simulate`` with a design on a fine
    grid (the fast deviation path), untiled and ``--tile N`` for each N, alternately
    ``repeat`` times; per run the peak RSS of the process tree, the analysis' wall and CPU
    seconds (report timing_s / cpu_s .analysis: this process's threads, Taichi's included)
    and the 1-minute load average when it ended.  Returns [(tile, [run, ...])]."""
    rows = {t: [] for t in [None] + list(tiles)}
    folder = Path(tempfile.mkdtemp(prefix="bench_scale_an_"))
    try:
        prog, design = _analysis_job(folder, size_mm)
        for _ in range(max(1, repeat)):
            for tile in rows:
                out = folder / f"out_{tile}"
                cmd = [sys.executable, "-m", "sim.cli", "simulate", str(prog), "--design",
                       str(design), "--tool", "ball:d=2", "--resolution", str(dx), "--out",
                       str(out), "--mesh", "none", "--no-render", "--no-images"]
                if tile:
                    cmd += ["--tile", str(tile)]
                r = _peak_run(cmd, out)
                r["load"] = os.getloadavg()[0]
                rows[tile].append(r)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return list(rows.items())


def _peak_run(cmd, out):
    """Run ``cmd`` (a child process) sampling the resident memory of its process tree every
    0.2 s (psutil); its report and the size of its heightmap.zarr."""
    import psutil
    env = dict(os.environ, PYTHONPATH=str(ROOT), TI_SKIP_VERSION_CHECK="ON")
    t0 = time.perf_counter()
    p = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True)
    peak = [0]
    stop = threading.Event()

    def sample():
        pp = psutil.Process(p.pid)
        while not stop.is_set():
            try:
                rss = pp.memory_info().rss + sum(c.memory_info().rss
                                                 for c in pp.children(recursive=True))
                peak[0] = max(peak[0], rss)
            except psutil.Error:
                pass
            stop.wait(0.2)
    th = threading.Thread(target=sample, daemon=True)
    th.start()
    so, se = p.communicate()
    stop.set()
    th.join()
    wall = time.perf_counter() - t0
    import json
    rep = json.loads((out / "report.json").read_text()) if p.returncode == 0 else {}
    size = sum(f.stat().st_size for f in (out / "heightmap.zarr").rglob("*") if f.is_file()) \
        if (out / "heightmap.zarr").exists() else 0
    shutil.rmtree(out, ignore_errors=True)
    return {"cmd": " ".join(cmd[1:]), "rc": p.returncode, "stderr": se[-400:], "wall_s": wall,
            "peak_rss_gb": peak[0] / 1e9, "report": rep, "zarr_gb": size / 1e9}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--resolution", type=float, default=0.05)
    ap.add_argument("--tiles", default="256,512,1024")
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--memory-run", type=float, default=None, metavar="DX")
    ap.add_argument("--skip-table", action="store_true")
    ap.add_argument("--analysis-run", type=float, default=None, metavar="DX",
                    help="design analysis memory, untiled against --analysis-tiles")
    ap.add_argument("--analysis-size", type=float, default=30.0, metavar="MM")
    ap.add_argument("--analysis-tiles", default="512")
    ap.add_argument("--analysis-repeat", type=int, default=1, metavar="N",
                    help="runs of each (untiled, tiled) alternated; the best CPU is shown")
    a = ap.parse_args()
    print(f"load before: {os.getloadavg()[0]:.2f}")
    print(f"machine: {platform.node()} {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}; python {platform.python_version()}")
    print(f"command: {' '.join(sys.argv)}")
    if not a.skip_table:
        from kernels import sweep as K
        K.init("cpu")
        moves, tool, box = _job(a.resolution)
        untiled(moves, tool, box, a.resolution)        # compile / warm up (the timed job)
        runs = [untiled(moves, tool, box, a.resolution) for _ in range(a.repeat)]
        tu = min(r[0][0] for r in runs)
        cu = min(r[0][1] for r in runs)
        st = runs[-1][1]
        nodes = st.nx * st.ny
        print(f"\ntiger.nc at {a.resolution} mm: {st.nx} x {st.ny} = {nodes:.3g} nodes; wall and "
              "CPU seconds of this process (all threads), best of each")
        print(f"{'run':28s} {'tiles':>6s} {'wall s':>8s} {'CPU s':>7s} {'Mnodes/s':>9s} "
              f"{'visits':>8s} {'visits/s':>9s} {'wall ratio':>10s} {'CPU ratio':>9s}")
        print(f"{'untiled (in memory)':28s} {1:6d} {tu:8.2f} {cu:7.2f} {nodes / tu / 1e6:9.2f} "
              f"{'':>8s} {'':>9s} {'1.00':>10s} {'1.00':>9s}")
        tmp = Path(tempfile.mkdtemp(prefix="bench_scale_"))
        best = {}
        try:
            for n in [int(v) for v in a.tiles.split(",")]:
                for label, out in (("in-process, in memory", None),
                                   ("in-process, zarr", str(tmp / f"t{n}.zarr"))):
                    rr = [tiled(moves, tool, box, a.resolution, n, out) for _ in range(a.repeat)]
                    t = min(r[0][0] for r in rr)
                    c = min(r[0][1] for r in rr)
                    tr = rr[-1][1]
                    v = tr.info["segment_tile_visits"]
                    print(f"{label + f' {n}':28s} {tr.info['count']:6d} {t:8.2f} {c:7.2f} "
                          f"{nodes / t / 1e6:9.2f} {v:8d} {v / t:9.0f} {t / tu:10.2f} "
                          f"{c / cu:9.2f}")
                    best[(label, n)] = t
            from sim.engine import DaskEngine
            ws = [int(v) for v in a.workers.split(",")]
            n = int(a.tiles.split(",")[1 if "," in a.tiles else 0])
            tw = {}
            for k in ws:
                eng = DaskEngine(workers=k)
                try:
                    tiled(moves, tool, box, a.resolution, n, str(tmp / "w.zarr"), eng)  # warm
                    t = min(tiled(moves, tool, box, a.resolution, n, str(tmp / "w.zarr"),
                                  eng)[0][0] for _ in range(a.repeat))
                finally:
                    eng.close()
                tw[k] = t
                print(f"{f'dask LocalCluster({k}) {n}':28s} {'':6s} {t:8.2f} {'':7s} "
                      f"{nodes / t / 1e6:9.2f} {'':8s} {'':9s} {t / tu:10.2f}")
            if 1 in tw and 2 in tw:
                print(f"\n1 -> 2 workers efficiency: {tw[1] / (2 * tw[2]):.2f} "
                      f"(t1 {tw[1]:.2f} s, t2 {tw[2]:.2f} s; {os.cpu_count()} cores)")
            per_node = min(best.values()) / nodes
            print(f"per-node cost of the best tiled run: {per_node * 1e9:.1f} ns/node")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    print(f"load after the table: {os.getloadavg()[0]:.2f}")
    if a.memory_run:
        r = memory_run(a.memory_run)
        rep = r["report"]
        print(f"\nmemory run: {r['cmd']}")
        print(f"  exit {r['rc']}, wall {r['wall_s']:.0f} s, peak RSS of the process tree "
              f"{r['peak_rss_gb']:.2f} GB, heightmap.zarr {r['zarr_gb']:.2f} GB")
        if rep:
            g = rep["grid"]
            print(f"  grid {g['nx']} x {g['ny']} = {g['nx'] * g['ny']:.3g} nodes; tiles "
                  f"{rep['tiles']['tile']} x {rep['tiles']['count']}; phases "
                  f"{rep['tiles']['timing_s']}; timing {rep['timing_s']}")
        else:
            print("  " + r["stderr"])
    if a.analysis_run:
        rows = analysis_runs(a.analysis_run, a.analysis_size,
                             [int(v) for v in a.analysis_tiles.split(",")], a.analysis_repeat)
        print(f"\ndesign analysis: cylinder {a.analysis_size} mm long, ball d = 2, "
              f"--resolution {a.analysis_run} (fast deviation path); runs alternated, "
              f"{a.analysis_repeat} each; best CPU of the analysis phase (median in brackets); "
              f"wall of that run; ratios against the untiled best")
        print(f"{'run':14s} {'nodes':>10s} {'tiles':>6s} {'peak RSS GB':>11s} "
              f"{'analysis CPU s':>18s} {'wall s':>7s} {'CPU/untiled':>11s} "
              f"{'wall/untiled':>12s} {'job s':>7s} {'B/node':>7s} {'load':>5s}  same report")
        ref = base = None
        for tile, runs in rows:
            good = [r for r in runs if r["report"]]
            if not good:
                print(f"{str(tile):14s} failed: {runs[0]['stderr']}")
                continue
            cpus = sorted(r["report"]["cpu_s"].get("analysis", 0) for r in good)
            r = min(good, key=lambda q: q["report"]["cpu_s"].get("analysis", 0))
            rep = r["report"]
            n = rep["grid"]["nx"] * rep["grid"]["ny"]
            core = {k: rep.get(k) for k in ("deviation_mm", "normal_deviation_mm",
                                            "scallop_mm", "gouge")}
            for sec in core.values():
                for key in ("mean", "rms"):
                    if isinstance(sec, dict) and sec.get(key) is not None:
                        sec[key] = round(sec[key], 12)
            same = "" if ref is None else ("yes" if core == ref else "NO")
            ref = core if ref is None else ref
            cpu, wall = rep["cpu_s"].get("analysis", 0), rep["timing_s"].get("analysis", 0)
            base = (cpu, wall) if base is None else base
            peak = max(q["peak_rss_gb"] for q in good)
            print(f"{'untiled' if tile is None else f'--tile {tile}':14s} {n:10.3g} "
                  f"{rep.get('tiles', {}).get('count', 1):6d} {peak:11.2f} "
                  f"{cpu:8.2f} [{cpus[len(cpus) // 2]:6.2f}]  {wall:7.2f} "
                  f"{cpu / base[0]:11.2f} {wall / base[1]:12.2f} {r['wall_s']:7.1f} "
                  f"{peak * 1e9 / n:7.0f} {r['load']:5.1f}  {same}")
            print(f"  {'':12s} analysis phases (wall s): {rep['analysis'].get('timing_s')}")

if __name__ == "__main__":
    main()
