"""Timing of the planner (not a test): prints a table.

    .venv/bin/python benchmarks/bench_plan.py [--points N] [--no-plan] [--baseline REV [--repeat K]]

Rows:
- the demo's planning step (``make demo``: ``dexelmill plan data/designs/cubic_bezier_die.json
  --tool ball:d=5 --tolerance 0.02 --scallop 0.06 --angle 90``), run in this process through
  the CLI, import of the planner included;
- the exact drop-cutter (``DropCutter.drop``, ball d=5, cold cache) on a fixed batch of N xy
  points (a seeded random set over the die's footprint), and the same points through
  ``_Ctx.cl_z`` (the planner's CL query: the drop plus the footprint-boundary search);
- the reference: a pure-NumPy brute-force drop on the same points (the die sampled on a
  0.05 mm parameter grid, every sample within R a candidate), with the largest amount by which
  it exceeds the exact drop (it must not: the exact drop is the maximum over the continuum,
  the samples are a subset; positive values are round-off) and the largest amount below it
  (its sampling error).

With ``--baseline REV`` (a git revision, e.g. ``main`` or ``HEAD~3``) the demo's planning step
is also run as its own process (``python -m sim.cli plan ...``, start-up and imports included,
as ``make demo`` runs it) from this tree and from REV's tree (``git archive``, in a temporary
folder), alternately ``--repeat`` times each, and the table gives each one's CPU seconds (the
child's user + system time), wall seconds, and the baseline's CPU over this tree's, with the
plans' pass counts and predicted scallop, and whether every run wrote the same G-code, byte for
byte (a change that only makes the planner faster must not change the plan).  Beside it, the
planning step's fixed set-up as its own process from each tree (``STARTUP``: the CLI's imports,
``Design.bounds``, the curvature analysis, the drop-cutter's sampling, the footprint boundary and
the height field, as ``cam.plan.planner.plan`` builds them), alternately ``--repeat`` times.

Each figure is wall clock and the process's CPU time (time.process_time); the planner is
single-threaded NumPy, so on a machine loaded by other work the CPU time is the better guide
to the idle wall time.  The ratio column is the brute force's CPU time over the row's.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DIE = ROOT / "data" / "designs" / "cubic_bezier_die.json"
PLAN_ARGS = ["plan", str(DIE), "--tool", "ball:d=5", "--tolerance", "0.02", "--scallop", "0.06",
             "--angle", "90"]


def timed(fn):
    c0 = time.process_time()
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0, time.process_time() - c0


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def brute_drop(design, R, x, y, step=0.05):
    """Ball drop by brute force: max over surface samples within R of z - (R - sqrt(R^2 - d^2))."""
    from scipy.spatial import cKDTree

    pts = []
    for p in design.patches:
        P = p.points
        lu = np.linalg.norm(np.diff(P, axis=0), axis=-1).sum(axis=0).max()
        lw = np.linalg.norm(np.diff(P, axis=1), axis=-1).sum(axis=1).max()
        U, W = np.meshgrid(np.linspace(0, 1, int(lu / step) + 2), np.linspace(0, 1, int(lw / step) + 2),
                           indexing="ij")
        pts.append(p.evaluate(U.ravel(), W.ravel(), order=0).S)
    S = np.concatenate(pts)
    tree = cKDTree(S[:, :2])
    z = np.full(x.size, -np.inf)
    for i, nb in enumerate(tree.query_ball_point(np.column_stack([x, y]), R)):
        if nb:
            q = S[nb]
            d2 = (q[:, 0] - x[i]) ** 2 + (q[:, 1] - y[i]) ** 2
            z[i] = np.max(q[:, 2] - R + np.sqrt(np.maximum(R * R - d2, 0.0)))
    return z


#: the planning step's set-up (a child process from one tree; its CPU is the fixed cost)
STARTUP = """
import sys
from cam.open3d_stub import install
install()
import sim.cli.plan, sim.api, cam.plan.planner
from cam.design.design_io import load_design
from cam.design.differential import analyze_design
from cam.design.heightfield import make_height_field
from cam.plan.boundary import _Boundary
from cam.plan.cutter_location import CutterShape, DropCutter
d = load_design(sys.argv[1])
d.bounds
analyze_design(d, grid=49)
make_height_field(d)
DropCutter(d, CutterShape(2.5, 2.5))
_Boundary(d, 2.5)
"""


def _child_cpu(cmd, env, cwd):
    """(CPU s, wall s) of a child process (user + system time)."""
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(cmd, env=env, cwd=cwd, check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    t = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), t


def _startup_process(tree: Path):
    """The planning step's set-up (``STARTUP``) as its own process from ``tree``: (CPU s, wall s)."""
    env = dict(os.environ, PYTHONPATH=str(tree))
    return _child_cpu([sys.executable, "-c", STARTUP, str(tree / "data" / "designs" / DIE.name)],
                      env, str(tree))


def _plan_process(tree: Path, out: Path):
    """Run the demo's planning step as its own process from ``tree``: (CPU s, wall s, stats)."""
    stats = out.with_suffix(".json")
    env = dict(os.environ, PYTHONPATH=str(tree))
    cmd = [sys.executable, "-m", "sim.cli"] + PLAN_ARGS[:1] + [str(tree / "data" / "designs" / DIE.name)] \
        + PLAN_ARGS[2:] + ["--out", str(out), "--stats", str(stats)]
    cpu, t = _child_cpu(cmd, env, str(tree))
    try:
        st = json.loads(stats.read_text())
    except (OSError, ValueError):
        st = {}
    return cpu, t, st


def side_by_side(rev: str, repeat: int):
    """The planning step from REV's tree and from this one, alternately, in child processes."""
    with tempfile.TemporaryDirectory() as tmp:
        from _trees import compile_tree, export_tree
        base = export_tree(rev, Path(tmp) / "base")
        compile_tree(ROOT)
        res = {"base": [], "this": []}
        sup = {"base": [], "this": []}
        for i in range(repeat):
            for key, tree in (("base", base), ("this", ROOT)) if i % 2 == 0 else \
                    (("this", ROOT), ("base", base)):
                res[key].append(_plan_process(tree, Path(tmp) / f"{key}{i}.nc"))
                sup[key].append(_startup_process(tree))
        progs = {p.name: p.read_bytes() for p in Path(tmp).glob("*.nc")}
    same = len(set(progs.values())) == 1 and len(progs) == 2 * repeat
    print(f"demo planning step as its own process (python -m sim.cli plan ...), {repeat} run(s) "
          f"each, alternately; baseline = git {rev}")
    print(f"{'tree':<22}  {'CPU s (each run)':<28}  {'wall s (each run)':<28}  passes  "
          f"predicted scallop mm")
    for key, label in (("base", f"baseline ({rev})"), ("this", "this tree")):
        cs = " ".join(f"{c:.2f}" for c, _, _ in res[key])
        ws = " ".join(f"{t:.2f}" for _, t, _ in res[key])
        st = res[key][-1][2]
        print(f"{label:<22}  {cs:<28}  {ws:<28}  {st.get('passes', '?')!s:>6}  "
              f"{st.get('predicted_scallop_mm', '?')}")
    cb = min(c for c, _, _ in res["base"])
    ct = min(c for c, _, _ in res["this"])
    print(f"baseline CPU / this tree's CPU (best of each): {cb / ct:.2f}")
    print("the planning step's set-up (imports, bounds, curvature analysis, drop-cutter, boundary, "
          "height field) as its own process:")
    for key, label in (("base", f"baseline ({rev})"), ("this", "this tree")):
        print(f"{label:<22}  CPU s " + " ".join(f"{c:.2f}" for c, _ in sup[key])
              + "   wall s " + " ".join(f"{t:.2f}" for _, t in sup[key]))
    print(f"G-code written by every run byte for byte the same: {'yes' if same else 'NO'}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=2000, help="drop-cutter batch (default 2000)")
    ap.add_argument("--no-plan", action="store_true", help="skip the demo planning row")
    ap.add_argument("--baseline", metavar="REV", help="also time the planning step of git REV's "
                    "tree beside this one's, each as its own process")
    ap.add_argument("--repeat", type=int, default=2, help="runs of each with --baseline (default 2)")
    a = ap.parse_args(argv)
    print(f"dexelmill planner benchmark: {cpu_name()}, {os.cpu_count()} CPU(s), "
          f"python {platform.python_version()}, numpy {np.__version__}; "
          f"load average before: {os.getloadavg()[0]:.1f} (other processes share the cores)")
    print(f"command: python benchmarks/bench_plan.py --points {a.points}"
          + (" --no-plan" if a.no_plan else "")
          + (f" --baseline {a.baseline} --repeat {a.repeat}" if a.baseline else ""))
    if a.baseline:
        side_by_side(a.baseline, a.repeat)
    rows = []
    if not a.no_plan:
        from sim.cli import main as cli_main

        with tempfile.TemporaryDirectory() as tmp:
            rc, t, c = timed(lambda: cli_main(PLAN_ARGS + ["--out", str(Path(tmp) / "finish.nc")]))
        rows.append(("demo planning step (dexelmill plan ..., in process)", t, c, None))

    from cam.design.design_io import load_design
    from cam.design.heightfield import HeightField
    from cam.plan.boundary import _Boundary
    from cam.plan.cutter_location import CutterShape, DropCutter, profile_height
    from cam.plan.forward import _Ctx

    design = load_design(DIE)
    R = 2.5
    shape = CutterShape(R, R)
    b = design.bounds
    rng = np.random.default_rng(16)
    x = rng.uniform(b[0, 0] - 1.0, b[1, 0] + 1.0, a.points)
    y = rng.uniform(b[0, 1] - 1.0, b[1, 1] + 1.0, a.points)
    dc, tb, cb = timed(lambda: DropCutter(design, shape))
    rows.append(("DropCutter set-up (sampling, buckets)", tb, cb, None))
    res, t, c = timed(lambda: dc.drop(x, y))
    rows.append((f"DropCutter.drop, {a.points} points (cold cache)", t, c, a.points))
    _, t, c = timed(lambda: dc.drop(x, y))
    rows.append((f"DropCutter.drop, same {a.points} points again (cache)", t, c, a.points))
    hf = HeightField(design)
    bnd = _Boundary(design, float(profile_height(R, R, R)))
    floor = float(b[0, 2] - profile_height(R, R, R))
    ctx = _Ctx(design, shape, hf, DropCutter(design, shape), 0.02, 0.06, floor, 2.0, 0.0,
               [], bnd)
    _, t, c = timed(lambda: ctx.cl_z(x, y))
    rows.append((f"_Ctx.cl_z (drop + boundary search), {a.points} points", t, c, a.points))
    zb, tbf, cbf = timed(lambda: brute_drop(design, R, x, y))
    rows.append((f"brute-force NumPy drop (0.05 mm samples), {a.points} points", tbf, cbf, a.points))
    t_ok = res.touched & np.isfinite(zb)
    over = float(np.max(zb[t_ok] - res.z[t_ok], initial=-np.inf))
    under = float(np.max(res.z[t_ok] - zb[t_ok], initial=-np.inf))
    print(f"load average after: {os.getloadavg()[0]:.1f}")
    w0 = max(len(r[0]) for r in rows)
    print(f"{'operation':<{w0}}  {'wall s':>8}  {'CPU s':>8}  {'us/point CPU':>12}  {'brute/this CPU':>14}")
    for label, t, c, n in rows:
        per = f"{c / n * 1e6:12.1f}" if n else f"{'':12}"
        ratio = f"{cbf / c:14.2f}" if n else f"{'':14}"
        print(f"{label:<{w0}}  {t:8.3f}  {c:8.3f}  {per}  {ratio}")
    print(f"exact drop vs brute force on {int(t_ok.sum())} touched points: brute above exact by at "
          f"most {over:.2e} mm (must be <= round-off), below by at most {under:.2e} mm "
          f"(its sampling error)")


if __name__ == "__main__":
    main()
