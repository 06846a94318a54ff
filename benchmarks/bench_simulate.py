"""End-to-end simulate benchmarks (issue 5).

1. thesis-scale finishing job: ~6,500 G1 blocks (ball-normal-offset raster over a 30 x 60 mm
   bicubic design), ball d = 5, 10 µm grid, with the design: parse / sweep / analysis / output.
2. real programs against CAMotics' camsim (2 threads, this kind of machine): tiger.nc (flat
   d = 2.5) 411 s and cameo.nc (ball d = 2) 111 s at a 0.1 mm grid; goal <= a tenth of that.
   ``--fine`` also runs them at 0.01 mm and reports the peak memory (limit: 24 GB).

    .venv/bin/python benchmarks/bench_simulate.py [--only thesis|tiger|cameo] [--fine] [--json F]
    .venv/bin/python benchmarks/bench_simulate.py --baseline REV [--repeat K]
    .venv/bin/python benchmarks/bench_simulate.py --profile [--repeat K]
    .venv/bin/python benchmarks/bench_simulate.py --threads
    .venv/bin/python benchmarks/bench_simulate.py --kernel-builds

``--profile`` runs only the thesis-scale job, in this process: once to warm Taichi and the
caches, then ``--repeat`` times with a timer around each step of the analysis (the functions of
``PROFILE``, nested as listed: a step's row counts its calls from the step listed above it,
or from outside every listed step at depth 0; a worker thread's calls count under the main
thread's step); prints each step's calls, wall and CPU seconds (all threads of
this process; the image child's CPU is not in them) and cores (CPU / wall), the median over the
runs, beside the analysis and sweep phases of the same runs.

``--threads`` runs the thesis-scale job once in this process (a fresh one: Taichi's start
and kernel builds included) and prints its CPU seconds by thread (user and system, from
/proc), the writer thread's and the image child's, and their sum over two cores beside the
job's wall time.

``--kernel-builds`` runs the thesis-scale job twice in this process (a fresh one) with a timer
around each Taichi kernel's Python -> IR step and launches, and prints per kernel the first
run's build: the IR step plus its launches' time in the first run less that in the second
(the offline cache's load and LLVM's code generation, which Taichi 1.7 repeats in every
process), beside the analysis phases of the two runs.

``--baseline REV`` (a git revision) runs only the thesis-scale job, from REV's tree (``git
archive``) and from this one, alternately, each in its own process, K times each; prints every
run's wall / CPU seconds and phases, minor page faults, system time and peak RSS (of the
whole process), the ratios of the best of each, and whether the reports
(report.json without timings, paths and file sizes) are identical.

Prints one JSON line per job, then a table of wall / CPU seconds per phase with the 1-minute
load average before / after each job (other processes on this 2-core machine stretch the wall
time; the CPU seconds are this process's own, all threads; ``child_cpu_s`` is the image-drawing
child process's, which runs beside the analysis on the other core; ``writer`` is the CPU of
the thread that writes the height map and STL beside the analysis, which the analysis phase's
CPU includes: report.json's ``cpu_s.analysis_writer``).  ``--profile`` also prints the analysis'
CPU without the writer against the sweep's CPU.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data" / "gcode"
sys.path.insert(0, str(ROOT))
os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")

CAMOTICS_S = {"tiger": 411.0, "cameo": 111.0}
JOBS = {
    "tiger": ("tiger.nc", "flat:d=2.5", "-2,-1,-32:92,89,0"),
    "cameo": ("cameo.nc", "ball:d=2", "-83.6,-104.153,-7:83.6,103.747,0"),
}


def thesis_design():
    """A 30 x 60 mm bicubic patch, gently curved both ways (z within 0..4 mm)."""
    from cam.design.bezier import BezierPatch, Design
    u = np.linspace(0, 1, 4)
    X, Y = np.meshgrid(30 * u, 60 * u, indexing="ij")
    Z = np.array([[0.0, 2.0, 2.5, 0.5],
                  [1.0, 3.5, 4.0, 1.5],
                  [1.5, 4.0, 3.0, 1.0],
                  [0.5, 1.5, 2.0, 0.0]])
    return Design("bench 30x60 bicubic", [BezierPatch(np.stack([X, Y, Z], -1))])


def thesis_program(design, R=2.5, side=0.5, fwd=30 / 52):
    """Zigzag raster of CC points along x, CL = CC + R n - R z (ball normal offset)."""
    from cam.design.heightfield import HeightField
    hf = HeightField(design)
    xs = np.linspace(0, 30, int(round(30 / fwd)) + 1)
    ys = np.arange(0, 60 + 1e-9, side)
    lines = ["%", "G21 G90 G17", "G0 Z10", "G0 X0 Y0"]
    for k, y in enumerate(ys):
        x = xs if k % 2 == 0 else xs[::-1]
        q = hf.query(x, np.full_like(x, y))
        cl = np.stack([x, np.full_like(x, y), q.z], -1) + R * q.normal
        cl[:, 2] -= R
        if k == 0:
            lines.append("G0 X%.4f Y%.4f" % (cl[0, 0], cl[0, 1]))
            lines.append("G1 Z%.4f F1500" % cl[0, 2])
        for p in cl:
            lines.append("X%.4f Y%.4f Z%.4f" % tuple(p))
    lines += ["G0 Z10", "M2", "%"]
    return "\n".join(lines) + "\n"


def cpu_s() -> float:
    """CPU seconds of this process (user + system, all threads): on a shared, loaded machine
    the wall time overstates the cost; both are reported."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def load_avg() -> float:
    try:
        return round(os.getloadavg()[0], 1)
    except OSError:
        return -1.0


def peak_rss_gb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6


def run_thesis(out_root: Path, exact: bool = True, before_job=None) -> dict:
    """The thesis-scale job (its design and program made first, in this process);
    ``before_job()`` is called just before the job starts."""
    from sim.pipeline import run
    d = thesis_design()
    text = thesis_program(d)
    prog = out_root / "thesis_scale.nc"
    prog.write_text(text)
    blocks = sum(1 for ln in text.splitlines() if ln and ln[0] in "GX")
    if before_job is not None:
        before_job()
    t0, c0, l0 = time.perf_counter(), cpu_s(), load_avg()
    rep = run(str(prog), d, "ball:d=5", "auto", out_root / "thesis", resolution=0.01,
              render=False, mesh="stl", exact=exact)
    wall = time.perf_counter() - t0
    return {"job": "thesis-scale", "blocks": blocks, "nodes": rep["stock"]["nodes"],
            "cpu_s": round(cpu_s() - c0, 2),
            "child_cpu_s": round(rep["cpu_s"].get("children", 0.0), 2),
            "load_avg_before": l0,
            "load_avg_after": load_avg(), "cpu_phase_s": rep["cpu_s"],
            "analysis_detail_s": rep["analysis"]["timing_s"],
            "timing_s": rep["timing_s"], "wall_s": round(wall, 2),
            "analysis_stride": rep["analysis"]["stride"],
            "scallop_max_mm": rep["scallop_mm"]["max"], "gouge_cells": rep["gouge"]["cells"],
            "exact": exact, "goal_s": 10.0}


def exact_cost(out_root: Path, rounds: int = 2) -> None:
    """The cost of settling the maxima on the exact surface (issue: <= 15 % of the
    thesis-scale job): the job alternately without and with it, in this process, after one
    warm-up run; prints each run and the ratio of the mean wall and CPU times."""
    run_thesis(out_root, exact=False)                      # warm-up (Taichi, caches)
    rows = {False: [], True: []}
    for _ in range(rounds):
        for ex in (False, True):
            r = run_thesis(out_root, exact=ex)
            rows[ex].append(r)
            print(json.dumps({k: r[k] for k in ("exact", "wall_s", "cpu_s", "scallop_max_mm",
                                                "load_avg_before")}
                             | {"analysis_s": r["timing_s"]["analysis"]}), flush=True)
    mean = {ex: (np.mean([r["wall_s"] for r in v]), np.mean([r["cpu_s"] for r in v]),
                 np.mean([r["timing_s"]["analysis"] for r in v])) for ex, v in rows.items()}
    print(f"\nthesis-scale job, {rounds} alternating pairs: without exact step wall "
          f"{mean[False][0]:.2f} s cpu {mean[False][1]:.2f} s analysis {mean[False][2]:.2f} s;"
          f" with it wall {mean[True][0]:.2f} s cpu {mean[True][1]:.2f} s analysis "
          f"{mean[True][2]:.2f} s; ratio wall {mean[True][0] / mean[False][0]:.3f}, "
          f"cpu {mean[True][1] / mean[False][1]:.3f} (limit 1.15)")


def run_real(name: str, res: float, out_root: Path) -> dict:
    from sim.pipeline import run
    fname, tool, box = JOBS[name]
    t0, c0, l0 = time.perf_counter(), cpu_s(), load_avg()
    rep = run(str(SHARED / fname), None, tool, box, out_root / f"{name}_{res:g}",
              resolution=res, render=False, mesh="stl" if res >= 0.05 else None)
    wall = time.perf_counter() - t0
    r = {"job": name, "resolution_mm": res, "nodes": rep["stock"]["nodes"],
         "moves": rep["moves"]["total"], "timing_s": rep["timing_s"], "wall_s": round(wall, 2),
         "cpu_s": round(cpu_s() - c0, 2), "load_avg_before": l0, "load_avg_after": load_avg(),
         "cpu_phase_s": rep["cpu_s"], "peak_rss_gb": round(peak_rss_gb(), 2)}
    if res == 0.1:
        r["camotics_s"] = CAMOTICS_S[name]
        r["speedup_vs_camotics"] = round(CAMOTICS_S[name] / wall, 1)
        r["goal_s"] = CAMOTICS_S[name] / 10
    else:
        r["goal_peak_gb"] = 24
    return r


def render_ratio(tmp: Path, job: str = "cameo", repeats: int = 3) -> dict:
    """Default ``simulate`` (report, images, mesh) with and without the render, alternately,
    in one run, after one warm-up run (Taichi's start-up and kernel loading are paid once per
    process, by the first run): the render's share of the wall time (issue 15: at most 1/3),
    from the best run of each kind (and, less sensitive to one lucky run, the medians).
    ``job``: ``cameo`` (0.1 mm, no design: the issue's case) or ``demo`` (the frozen demo
    program with its design, 0.02 mm)."""
    import sim
    if job == "demo":
        prog, tool = ROOT / "tests" / "data" / "demo_finish.nc", "ball:d=5"
        opts = dict(design=str(ROOT / "data" / "designs" / "cubic_bezier_die.json"),
                    resolution=0.02)
    else:
        name, tool, stock = JOBS["cameo"]
        prog = SHARED / name
        opts = dict(stock=stock, resolution=0.1)
    load0 = load_avg()
    sim.simulate(str(prog), tool, out_dir=str(tmp / "ratio_warmup"), render=False, **opts)
    walls = {True: [], False: []}
    cpus = {True: [], False: []}

    def cpu_all():   # this process and its waited-for children (the image process)
        a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime
    for k in range(repeats):
        for render in (True, False):
            t0, c0 = time.perf_counter(), cpu_all()
            r = sim.simulate(str(prog), tool, out_dir=str(tmp / f"ratio_{render}_{k}"),
                             render=render, **opts)
            walls[render].append(time.perf_counter() - t0)
            cpus[render].append(cpu_all() - c0)
            if render and "render_png" not in r.files:
                raise SystemExit("render failed: " + "; ".join(r.report["warnings"]))
    w_r, w_n = min(walls[True]), min(walls[False])
    m_r, m_n = float(np.median(walls[True])), float(np.median(walls[False]))
    out = {"job": f"render_ratio_{job}", "with_render_s": round(w_r, 3),
           "without_render_s": round(w_n, 3), "render_share": round((w_r - w_n) / w_r, 3),
           "with_over_without": round(w_r / w_n, 3),
           "median_render_share": round((m_r - m_n) / m_r, 3),
           "runs": {str(k): [round(x, 3) for x in v] for k, v in walls.items()},
           "cpu_with_render_s": round(min(cpus[True]), 3),
           "cpu_without_render_s": round(min(cpus[False]), 3),
           "cpu_render_share": round(1 - min(cpus[False]) / min(cpus[True]), 3),
           "load_avg_before": load0, "load_avg": load_avg()}
    print(f"render ratio ({job}): with render {w_r:.2f} s, without {w_n:.2f} s (best of "
          f"{repeats}); the render is {100 * out['render_share']:.0f}% of the wall time (goal "
          f"<= 33%), with/without {out['with_over_without']:.2f}; medians {m_r:.2f} / "
          f"{m_n:.2f} s: {100 * out['median_render_share']:.0f}%; CPU seconds (all threads and "
          f"child processes, best of {repeats}) {out['cpu_with_render_s']:.2f} / "
          f"{out['cpu_without_render_s']:.2f}: {100 * out['cpu_render_share']:.0f}%; 1-minute load "
          f"{load0} before, {out['load_avg']} after", flush=True)
    return out


_CHILD = """
import json, resource, sys
from pathlib import Path
sys.path.insert(0, sys.argv[1] + "/benchmarks")
import bench_simulate as b
r = b.run_thesis(Path(sys.argv[2]))
ru = resource.getrusage(resource.RUSAGE_SELF)
r["minflt_m"] = round(ru.ru_minflt / 1e6, 3)       # the process's minor faults, millions
r["system_s"] = round(ru.ru_stime, 2)
r["peak_rss_gb"] = round(ru.ru_maxrss / 1e6, 3)    # ru_maxrss: kB on Linux
print("RESULT " + json.dumps(r))
"""


def _thesis_process(tree: Path, out: Path) -> dict:
    """The thesis-scale job as its own process from ``tree`` (its own ``run_thesis``): the
    result row, with the report it wrote (``out / "thesis" / "report.json"``)."""
    import subprocess
    env = dict(os.environ, PYTHONPATH=str(tree))
    out.mkdir(parents=True, exist_ok=True)
    p = subprocess.run([sys.executable, "-c", _CHILD, str(tree), str(out)], env=env,
                       cwd=str(tree), capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"thesis job from {tree} failed:\n{p.stderr[-3000:]}")
    line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")][-1]
    r = json.loads(line[len("RESULT "):])
    r["report"] = json.loads((out / "thesis" / "report.json").read_text())
    return r


# timings, paths and the sizes of files that hold paths
_VOLATILE = {"timing_s", "cpu_s", "files", "program", "timing", "seconds", "path", "bytes"}


def _same_report(a, b, path="") -> list:
    """Paths where two reports differ (timings and file paths left out)."""
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            if k in _VOLATILE:
                continue
            if k not in a or k not in b:
                out.append(f"{path}/{k}")
            else:
                out += _same_report(a[k], b[k], f"{path}/{k}")
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (u, v) in enumerate(zip(a, b)) for d in _same_report(u, v, f"{path}[{i}]")]
    return [] if a == b else [path]


def side_by_side(rev: str, repeat: int) -> None:
    """The thesis-scale job from REV's tree and from this one, alternately (see the doc)."""
    with tempfile.TemporaryDirectory(prefix="dexelmill_bench_") as tmp:
        from _trees import compile_tree, export_tree
        base = export_tree(rev, Path(tmp) / "base")
        compile_tree(ROOT)
        runs = {"base": [], "this": []}
        for i in range(repeat):
            for key, tree in (("base", base), ("this", ROOT)):
                runs[key].append(_thesis_process(tree, Path(tmp) / f"{key}{i}"))
                r = runs[key][-1]
                c = r["cpu_phase_s"]
                print(f"run {i} {key:<4}  wall {r['wall_s']:6.2f}  CPU {r['cpu_s']:6.2f} "
                      f"(+ image child {r['child_cpu_s']:.2f})  sweep {r['timing_s']['sweep']:.2f}"
                      f"/{c['sweep']:.2f}  analysis {r['timing_s']['analysis']:.2f}/"
                      f"{c['analysis']:.2f} (writer {_writer_cpu(c)})  output "
                      f"{r['timing_s']['output']:.2f}/{c['output']:.2f}"
                      f"  faults {r['minflt_m']:.2f} M  system {r['system_s']:.2f} s  peak "
                      f"{r['peak_rss_gb']:.2f} GB  load {r['load_avg_before']}", flush=True)
    bw = min(r["wall_s"] for r in runs["base"])
    tw = min(r["wall_s"] for r in runs["this"])
    bc = min(r["cpu_s"] for r in runs["base"])
    tc = min(r["cpu_s"] for r in runs["this"])
    ba = min(r["cpu_phase_s"]["analysis"] for r in runs["base"])
    ta = min(r["cpu_phase_s"]["analysis"] for r in runs["this"])
    print(f"thesis-scale job, {repeat} run(s) each, alternately, own processes; baseline = git "
          f"{rev}; best of each: wall {bw:.2f} -> {tw:.2f} s ({tw / bw:.2f}x), CPU {bc:.2f} -> "
          f"{tc:.2f} s ({tc / bc:.2f}x), analysis CPU {ba:.2f} -> {ta:.2f} s ({ta / ba:.2f}x)")
    diff = _same_report(runs["base"][-1]["report"], runs["this"][-1]["report"])
    print("reports (report.json without timings, paths and file sizes): "
          + ("identical" if not diff else f"differ at {len(diff)} keys: {', '.join(diff[:12])}"))


#: the analysis steps that ``--profile`` times: (depth, module, function); a step's time
#: includes the steps listed under it (one level deeper)
PROFILE = (
    (0, "sim.analysis.deviation", "deviation_maps_fast"),
    (1, "sim.analysis.deviation", "_query_threads"),
    (1, "kernels.analysis", "interp_deviation"),
    (1, "sim.analysis.deviation", "_exact_points"),
    (0, "sim.pipeline", "_exact_setup"),
    (1, "sim.analysis.extremes", "fix_clamped"),
    (2, "sim.analysis.inpart", "footprint_crossings"),
    (0, "sim.analysis.deviation", "deviation_stats"),
    (0, "sim.analysis.deviation", "find_gouges"),
    (0, "sim.pipeline", "_exact_gouge"),
    (1, "sim.analysis.inpart", "edge_gouge_candidates"),
    (0, "sim.analysis.scallop", "analyse_scallop"),
    (1, "kernels.analysis", "scallop_rows"),
    (1, "sim.analysis.scallop", "_exact_scallop"),
    (2, "sim.analysis.scallop", "crest_candidates"),
    (3, "sim.analysis.deviation", "_query_threads"),
    (2, "sim.analysis.scallop", "reconstruct_crests"),
    (0, "kernels.analysis", "block_histogram"),
)


def _task_cpu() -> dict:
    """{thread id: (user s, system s)} of this process's threads now (Linux /proc)."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for t in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{t}/stat") as fh:
                f = fh.read().rsplit(")", 1)[1].split()
        except OSError:         # (a thread that ended meanwhile)
            continue
        out[int(t)] = (int(f[11]) / tick, int(f[12]) / tick)
    return out


def threads(out_root: Path) -> None:
    """``--threads``: the thesis-scale job once, in this (fresh) process; its CPU seconds by
    thread (user + system, from /proc; the design and program are made before it), beside its
    phases: on a 2-core machine every thread's seconds, the image child's included, share
    the two cores."""
    import threading
    if not os.path.isdir("/proc/self/task"):
        print("--threads reads /proc/self/task (Linux); not available here")
        return
    main = threading.get_native_id()
    t0 = {}
    r = run_thesis(out_root, before_job=lambda: t0.update(_task_cpu()))
    t1 = _task_cpu()
    rows = []
    for tid, (u, s) in t1.items():
        u0, s0 = t0.get(tid, (0.0, 0.0))
        if (u - u0) + (s - s0) >= 0.01:
            rows.append((tid, u - u0, s - s0))
    rows.sort(key=lambda x: -(x[1] + x[2]))
    ph, cpu = r["timing_s"], r["cpu_phase_s"]
    print(f"thesis-scale job in a fresh process: wall {r['wall_s']:.2f} s (sweep "
          f"{ph['sweep']:.2f}, analysis {ph['analysis']:.2f}, output {ph['output']:.2f}); "
          f"load average before {r['load_avg_before']}")
    print(f"{'thread':<44}{'user s':>8}{'system s':>10}{'CPU s':>8}")
    other = 0.0
    for tid, u, s in rows:
        name = ("main thread (Python, NumPy, Taichi's kernel builds)" if tid == main else
                f"thread {tid} (Taichi's kernel threads, others)")
        print(f"{name:<44}{u:>8.2f}{s:>10.2f}{u + s:>8.2f}")
        other += u + s
    w = float(cpu.get("output_early", 0.0))
    if w:
        print(f"{'height map / STL writer thread (ended)':<44}{'':>8}{'':>10}{w:>8.2f}")
    ch = float(r["child_cpu_s"])
    print(f"{'image child process':<44}{'':>8}{'':>10}{ch:>8.2f}")
    tot = other + w + ch
    print(f"{'all':<44}{'':>8}{'':>10}{tot:>8.2f}  = {tot / 2:.2f} s on 2 cores "
          f"against {r['wall_s']:.2f} s wall")


def kernel_builds(out_root: Path) -> None:
    """``--kernel-builds``: each Taichi kernel's build in a fresh process (module docstring)."""
    from kernels.build_timer import kernel_timer
    with kernel_timer(phases=2) as stat:
        r1 = run_thesis(out_root)
        stat.phase = 1
        r2 = run_thesis(out_root)
    print(f"thesis-scale job twice in a fresh process: analysis {r1['timing_s']['analysis']:.2f}"
          f" s then {r2['timing_s']['analysis']:.2f} s wall, sweep {r1['timing_s']['sweep']:.2f}"
          f" then {r2['timing_s']['sweep']:.2f} s; load average before {r1['load_avg_before']}")
    print(f"{'kernel':<16}{'IR s':>7}{'launches':>10}{'1st run s':>11}{'2nd run s':>11}"
          f"{'build s':>9}")
    rows = []
    for name, e in stat.items():
        (l1, l2), (n1, n2) = e["launch_s"], e["launches"]
        b = e["ir_s"] + l1 - l2 if n1 == n2 else None   # equal launches: the same work
        rows.append((name, e["ir_s"], n1, n2, l1, l2, b))
    rows.sort(key=lambda r: -(r[6] or 0.0))
    for name, ir, n1, n2, l1, l2, b in rows:
        print(f"{name:<16}{ir:>7.3f}{n1:>6}/{n2:<3}{l1:>11.3f}{l2:>11.3f}"
              + (f"{b:>9.3f}" if b is not None else f"{'-':>9}"))
    tot = sum(r[6] for r in rows if r[6] is not None)
    print(f"{'all (equal launches)':<44}{'':>11}{tot:>9.3f}")


def profile(out_root: Path, repeat: int) -> None:
    """``--profile``: the thesis-scale job's analysis step by step (module docstring)."""
    import importlib
    import statistics
    import threading
    run_thesis(out_root)                      # Taichi's start, kernel loads, caches
    acc: dict = {}
    lock = threading.Lock()
    main = ["-"]          # the main thread's profiled steps running now, innermost last
    local = threading.local()

    def timed(name, f):
        def w(*a, **k):
            stack = getattr(local, "stack", None)
            if stack is None:   # a worker thread: its steps count under the main thread's
                stack = local.stack = (main if threading.current_thread() is
                                       threading.main_thread() else [main[-1]])
            key = (name, stack[-1])           # a step counts under the step that called it
            stack.append(name)
            t, c = time.perf_counter(), time.process_time()
            try:
                return f(*a, **k)
            finally:
                stack.pop()
                dt, dc = time.perf_counter() - t, time.process_time() - c
                with lock:
                    e = acc.setdefault(key, [0, 0.0, 0.0, False])
                    e[0] += 1
                    e[1] += dt
                    e[2] += dc
                    e[3] |= stack is not main
        return w

    for mod, name in dict.fromkeys((mod, name) for _, mod, name in PROFILE):
        # each function wrapped once (a step listed under two parents is one function)
        m = importlib.import_module(mod)
        setattr(m, name, timed(name, getattr(m, name)))
    rows: dict = {}
    phases = []
    for _ in range(repeat):
        acc.clear()
        r = run_thesis(out_root)
        c = r["cpu_phase_s"]
        phases.append((r["timing_s"]["sweep"], r["timing_s"]["analysis"], c["analysis"],
                       r["load_avg_before"], c["sweep"], c.get("analysis_writer", 0.0)))
        for key, v in acc.items():
            rows.setdefault(key, []).append(v)
    med = statistics.median
    print(f"thesis-scale job, analysis step by step: median of {repeat} warm run(s) in this "
          f"process (wall / CPU s, all threads; cores = CPU / wall)")
    print(f"{'step':<34}{'calls':>6}{'wall s':>9}{'CPU s':>8}{'cores':>7}")
    parents = []                              # the listed step above each row
    for depth, mod, name in PROFILE:
        del parents[depth:]
        v = rows.get((name, parents[-1] if parents else "-"))
        parents.append(name)
        if not v:
            print(f"{'  ' * depth + name:<34}{'-':>6}")
            continue
        thr = any(x[3] for x in v)
        v = v + [[0, 0.0, 0.0, False]] * (repeat - len(v))   # runs where it was not called
        w, c = med(x[1] for x in v), med(x[2] for x in v)
        print(f"{'  ' * depth + name + (' *' if thr else ''):<34}{med(x[0] for x in v):>6g}"
              f"{w:>9.3f}{c:>8.3f}" + (f"{c / max(w, 1e-9):>7.2f}" if not thr else ""))
    sw, an, ac = (med(p[i] for p in phases) for i in range(3))
    sc, wc = med(p[4] for p in phases), med(p[5] for p in phases)
    own = med(p[2] - p[5] for p in phases)
    print(f"{'analysis phase':<34}{'':>6}{an:>9.3f}{ac:>8.3f}{ac / max(an, 1e-9):>7.2f}")
    print(f"{'  the writer thread beside it':<34}{'':>6}{'':>9}{wc:>8.3f}")
    print(f"{'  the analysis without the writer':<34}{'':>6}{'':>9}{own:>8.3f}")
    print(f"{'sweep phase (warm)':<34}{'':>6}{sw:>9.3f}{sc:>8.3f}{sc / max(sw, 1e-9):>7.2f}")
    print(f"analysis / sweep: wall {an / max(sw, 1e-9):.2f}x, CPU without the writer "
          f"{own / max(sc, 1e-9):.2f}x")
    print("* called in worker threads: seconds summed over the calls, which overlap (the CPU "
          "seconds are the process's during each call)")
    print("load average before the runs: " + ", ".join(f"{p[3]:.1f}" for p in phases))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", choices=("thesis", "tiger", "cameo"))
    ap.add_argument("--fine", action="store_true", help="also the 0.01 mm runs (minutes, GBs)")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--exact-cost", action="store_true",
                    help="thesis-scale job with and without the exact extremes, alternately")
    ap.add_argument("--render-ratio", choices=("cameo", "demo"),
                    help="only: default simulate with and without the 3-D render, alternately")
    ap.add_argument("--baseline", metavar="REV",
                    help="only: the thesis-scale job from git REV's tree and this one, alternately")
    ap.add_argument("--profile", action="store_true",
                    help="only: the thesis-scale job's analysis step by step, warm, in process")
    ap.add_argument("--kernel-builds", action="store_true",
                    help="only: each Taichi kernel's build in a fresh process (thesis job twice)")
    ap.add_argument("--threads", action="store_true",
                    help="only: the thesis-scale job's CPU seconds by thread, fresh process")
    ap.add_argument("--repeat", type=int, default=2,
                    help="runs of each with --baseline; warm runs with --profile")
    a = ap.parse_args(argv)
    if a.baseline:
        side_by_side(a.baseline, a.repeat)
        return 0
    results = []
    with tempfile.TemporaryDirectory(prefix="dexelmill_bench_") as tmp:
        tmp = Path(tmp)
        if a.render_ratio:
            r = render_ratio(tmp, a.render_ratio)
            print(json.dumps(r), flush=True)
            if a.json:
                Path(a.json).write_text(json.dumps(r, indent=2) + "\n")
            return 0
        if a.exact_cost:
            exact_cost(tmp)
            return 0
        if a.profile:
            profile(tmp, a.repeat)
            return 0
        if a.threads:
            threads(tmp)
            return 0
        if a.kernel_builds:
            kernel_builds(tmp)
            return 0
        if a.only in (None, "thesis"):
            results.append(run_thesis(tmp))
            print(json.dumps(results[-1]), flush=True)
        for name in ("tiger", "cameo"):
            if a.only not in (None, name):
                continue
            for res in ((0.1, 0.01) if a.fine else (0.1,)):
                results.append(run_real(name, res, tmp))
                print(json.dumps(results[-1]), flush=True)
    print_table(results)
    if a.json:
        Path(a.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


def _writer_cpu(cpu: dict) -> str:
    """The writer thread's CPU seconds in the analysis phase (report.json's
    ``cpu_s.analysis_writer``), '-' where the job reports none (no writer thread, or a tree
    from before the figure)."""
    w = cpu.get("analysis_writer")
    return "-" if w is None else f"{w:.2f}"


def print_table(results) -> None:
    """Wall and CPU seconds per phase (parse / sweep / analysis / output), with the load.
    CPU seconds count all threads of this process; on a machine shared with other work the
    wall time can exceed them (waiting for a core) -- compare both with the load average.
    ``writer``: the CPU seconds of the height-map / STL writer thread in the analysis phase
    (the sweep's output, written beside the analysis; in the analysis' CPU)."""
    ph = ("parse", "sweep", "analysis", "output")
    print(f"\n{'job':<14}{'res mm':>7}{'nodes':>11}  {'wall s':>7}{'cpu s':>7}{'goal':>6}  "
          + "".join(f"{p + ' w/c':>15}" for p in ph) + f"{'writer':>7}{'ti init':>8}"
          + f"{'compile':>8}{'load':>10}")
    for r in results:
        t, c = r["timing_s"], r["cpu_phase_s"]
        res = r.get("resolution_mm", 0.01)
        goal = r.get("goal_s")
        print(f"{r['job']:<14}{res:>7g}{r['nodes']:>11}  {r['wall_s']:>7.2f}{r['cpu_s']:>7.2f}"
              f"{(f'{goal:g}' if goal else '-'):>6}  "
              + "".join(f"{t.get(p, 0):>7.2f}/{c.get(p, 0):<7.2f}" for p in ph)
              + f"{_writer_cpu(c):>7}{t.get('taichi_init', 0):>8.2f}{t.get('compile', 0):>8.2f}"
              + f"{r['load_avg_before']:>5.1f}/{r.get('load_avg_after', -1):<4.1f}"
              + (f"  peak {r['peak_rss_gb']:.1f} GB" if "peak_rss_gb" in r else ""))


if __name__ == "__main__":
    sys.exit(main())
