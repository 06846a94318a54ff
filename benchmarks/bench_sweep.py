"""Benchmark of the exact swept-tool kernels (prints a table; not a test).

Job: a 2000 x 4000 node height map (dx = 0.05 mm, 200 x 100 mm) and a zig-zag finishing
raster of ~3,300 straight segments (300 passes along X at 1/3 mm side step, 10 segments
per pass following a dome z = 5 sin(pi x / 200) sin(pi y / 100), plus the links), swept by
ball d=5, flat d=6 and bull-nose d=10 r=1 with the Taichi kernel (float64 and float32 maps)
and with the plain NumPy reference (float64) in the same run.

"Node evaluations" = the exact envelope evaluations the kernel performs: nodes inside each
segment's reach (xy distance <= R), counted by the kernel itself; the NumPy rate uses the same
count over its wall time (it evaluates the whole bounding box of each segment).

Realistic programs (``--only programs``; the default runs them after the raster table): the same
kernels on CAM-like jobs, each with the NumPy reference timed on every 4th of its
segments in the same run, and the cost per segment:

* short-segment raster: 41 passes of 80 segments of 0.5 mm (40 x 20 mm, 0.5 mm side step,
  dome z = 5 sin sin, plus the 40 links: 3,320 segments), ball d = 5, 2001 x 1001 nodes at
  0.02 mm;
* the long-segment raster above (ball d = 5), for comparison;
* the demo's planned program (tests/data/demo_finish.nc), ball d = 5 at 0.02 mm over the feed
  moves' extent + R;
* tiger.nc (flat d = 2.5) and cameo.nc (ball d = 2) from ../shared/data/gcode at 0.1 mm on the
  stock boxes of bench_simulate.py.

``--process`` times whole ``dexelmill simulate`` processes (start-up included; no images,
render or mesh): the short-segment raster written as G-code, against the NumPy reference's
time for the whole raster (extrapolated from its part), and a small job (9 moves, 151 x 91
nodes) for the start-up alone.

``--against TREE`` (with ``--threads 1`` for steady CPU figures): the realistic programs swept
in one process alternately by TREE's kernels (another checkout's ``kernels/sweep*.py``, loaded
under other module names) and this tree's, CPU seconds best / median of ``--repeat`` runs
each, node evaluations, and whether heights, provenance and removed depths are bit-identical
(``np.array_equal``); ``--skip-removed``: this tree's runs without removed depths (as
``simulate`` sweeps feed moves: the successor skip applies), heights and provenance compared.

Usage: python benchmarks/bench_sweep.py [--threads N] [--numpy-fraction F] [--arch cpu|cuda]
       [--only raster|programs|process] [--repeat N]
       [--against TREE [--jobs NAME,...] [--skip-removed] [--float32]]
"""
import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("TI_SKIP_VERSION_CHECK", "ON")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

NY, NX, DX = 2000, 4000, 0.05
TOOLS = [("ball d=5", 2.5, 2.5), ("flat d=6", 3.0, 0.0), ("bull d=10 r=1", 5.0, 1.0)]


def raster(passes=300, per_pass=10):
    W, H = (NX - 1) * DX, (NY - 1) * DX
    f = lambda x, y: 5.0 * np.sin(np.pi * x / W) * np.sin(np.pi * y / H)  # noqa: E731
    pts = []
    ys = np.linspace(0.0, H, passes)
    for k, y in enumerate(ys):
        xs = np.linspace(0.0, W, per_pass + 1)
        if k % 2:
            xs = xs[::-1]
        pts.extend((x, y, f(x, y)) for x in xs)
    pts = np.array(pts)
    return np.stack([pts[:-1], pts[1:]], axis=1)


def rotated(segs, deg=20.0, scale=0.8):
    """The same raster turned by ``deg`` about the grid centre: general segment directions."""
    c = np.array([(NX - 1) * DX / 2, (NY - 1) * DX / 2])
    th = np.radians(deg)
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    out = segs.copy()
    out[..., :2] = (segs[..., :2] - c) @ rot.T * scale + c
    return out


ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data" / "gcode"


def dome_raster(W, H, passes, per_pass, amp=5.0):
    """Zig-zag raster along X over a W x H mm dome z = amp sin(pi x / W) sin(pi y / H):
    ``passes`` passes of ``per_pass`` equal segments, joined by links (N, 2, 3)."""
    f = lambda x, y: amp * np.sin(np.pi * x / W) * np.sin(np.pi * y / H)  # noqa: E731
    pts = []
    for k, y in enumerate(np.linspace(0.0, H, passes)):
        xs = np.linspace(0.0, W, per_pass + 1)
        if k % 2:
            xs = xs[::-1]
        pts.extend((x, y, f(x, y)) for x in xs)
    pts = np.array(pts)
    return np.stack([pts[:-1], pts[1:]], axis=1)


def _gcode_segments(path):
    from sim.gcode import linearize, parse_file
    prog = parse_file(path)
    segs, seg_move = linearize(prog.moves, chord_tol=1e-3)
    return segs, np.asarray(seg_move, np.int32), prog.moves


def programs():
    """[(name, segments, ids, R, r, (ny, nx), x0, y0, dx, top)] of the realistic jobs."""
    out = []
    s = dome_raster(40.0, 20.0, 41, 80)
    out.append(("short raster 0.5 mm, ball d=5", s, np.arange(len(s), dtype=np.int32), 2.5,
                2.5, (1001, 2001), 0.0, 0.0, 0.02, 6.0))
    s = raster()
    out.append(("long raster 20 mm, ball d=5", s, np.arange(len(s), dtype=np.int32), 2.5, 2.5,
                (NY, NX), 0.0, 0.0, DX, 6.0))
    demo = ROOT / "tests" / "data" / "demo_finish.nc"
    if demo.exists():
        s, m, mv = _gcode_segments(demo)
        feed = mv["kind"] != 0
        pts = np.concatenate([mv["start"][feed], mv["end"][feed]])
        lo, hi = pts[:, :2].min(0) - 2.5, pts[:, :2].max(0) + 2.5
        dx = 0.02
        shape = (int((hi[1] - lo[1]) / dx) + 1, int((hi[0] - lo[0]) / dx) + 1)
        out.append(("demo finish.nc, ball d=5", s, m, 2.5, 2.5, shape, lo[0], lo[1], dx,
                    float(pts[:, 2].max()) + 1.0))
    for name, R, r, box in (("tiger.nc", 1.25, 0.0, (-2, -1, 92, 89)),
                            ("cameo.nc", 1.0, 1.0, (-83.6, -104.153, 83.6, 103.747))):
        if (SHARED / name).exists():
            s, m, _ = _gcode_segments(SHARED / name)
            dx = 0.1
            shape = (int((box[3] - box[1]) / dx + 1e-9) + 1, int((box[2] - box[0]) / dx + 1e-9) + 1)
            tool = "flat d=2.5" if r == 0 else "ball d=2"
            out.append((f"{name}, {tool}", s, m, R, r, shape, box[0], box[1], dx, 0.0))
    return out


def run_programs(K, arch, repeat, frac):
    from kernels.reference import sweep_segments_numpy
    threads = K.timings()["threads"]
    print(f"\nrealistic programs (float64 maps, {threads} threads; kernel: best of {repeat} after "
          f"a warm-up run, spread = slowest / best; NumPy reference on every "
          f"{max(1, int(round(1 / frac)))}th segment; load average before "
          f"{os.getloadavg()[0]:.1f})")
    print(f"{'job':<32}{'nodes':>10}{'segs':>7}{'evals':>8}{'wall s':>8}{'spread':>7}{'cpu s':>7}"
          f"{'us/seg':>8}{'M/s':>6}{'(cpu)':>6}{'NumPy s':>10}{'x NumPy':>8}{'(cpu)':>6}")
    rows = []
    for name, S, I, R, r, shape, x0, y0, dx, top in programs():
        walls, cpus = [], []
        for k in range(repeat + 1):
            z = np.full(shape, top)
            mv = np.full(shape, -1, np.int32)
            t0, c0 = time.perf_counter(), time.process_time()
            K.sweep_segments(z, mv, x0, y0, dx, S, I, R, r, arch=arch)
            if k:
                walls.append(time.perf_counter() - t0)
                cpus.append(time.process_time() - c0)
        ev = K.last_stats()["evals"]
        w, c = min(walls), min(cpus)
        step = max(1, int(round(1 / frac)))      # every step-th segment: a fair sample
        n = len(S[::step])
        z = np.full(shape, top)
        mv = np.full(shape, -1, np.int32)
        t0, c0 = time.perf_counter(), time.process_time()
        sweep_segments_numpy(z, mv, x0, y0, dx, S[::step], I[::step], R, r)
        t_np, c_np = time.perf_counter() - t0, time.process_time() - c0
        t_full, c_full = t_np * len(S) / n, c_np * len(S) / n   # NumPy's cost is per segment
        rate, rate_cpu = ev / w, ev / (c / threads)
        rows.append((name, ev, w, t_full))
        print(f"{name:<32}{shape[0] * shape[1] / 1e6:>9.1f}M{len(S):>7}{ev / 1e6:>7.0f}M{w:>8.3f}"
              f"{max(walls) / w:>7.2f}{c:>7.2f}{1e6 * w / len(S):>8.1f}{rate / 1e6:>6.0f}"
              f"{rate_cpu / 1e6:>6.0f}{t_full:>10.1f}{t_full / w:>8.1f}{c_full / c:>6.1f}")
    print("us/seg = kernel wall time per segment; M/s = million node evaluations per second, "
          "(cpu) = per CPU second of this process x threads (what an idle machine would give); "
          "NumPy s = the reference's wall time for the whole job, extrapolated from its sample by "
          "the segment count (its cost is per segment: each one's bounding box); x NumPy = "
          "NumPy s / kernel wall, (cpu) = the same in CPU seconds (the kernel's all threads). "
          f"Load average after {os.getloadavg()[0]:.1f}.")
    return rows


SMALL_NC = """G21 G90 G17
G0 Z5
G0 X0 Y0
G1 Z-0.5 F600
G1 X10
G1 Y2
G1 X0
G1 Y4
G1 X10
G0 Z5
M2
"""


def _raster_gcode(segs) -> str:
    lines = ["G21 G90 G17", "G0 Z10", "G0 X%.4f Y%.4f" % tuple(segs[0, 0, :2]),
             "G1 Z%.4f F2000" % segs[0, 0, 2]]
    lines += ["G1 X%.4f Y%.4f Z%.4f" % tuple(p) for p in segs[:, 1]]
    return "\n".join(lines + ["G0 Z10", "M2"]) + "\n"


def run_process(numpy_full_s, repeat):
    """Whole ``dexelmill simulate`` processes: the short raster and a small job."""
    import resource
    import subprocess
    import tempfile
    segs = dome_raster(40.0, 20.0, 41, 80)
    env = dict(os.environ, PYTHONPATH=str(ROOT), TI_SKIP_VERSION_CHECK="ON")
    print(f"\nwhole simulate processes (python -m sim.cli simulate ... --no-images --no-render "
          f"--mesh none), {repeat} runs each after a warm-up run; load average before "
          f"{os.getloadavg()[0]:.1f}")
    with tempfile.TemporaryDirectory(prefix="dexelmill_bench_") as tmp:
        tmp = Path(tmp)
        (tmp / "raster.nc").write_text(_raster_gcode(segs))
        (tmp / "small.nc").write_text(SMALL_NC)
        jobs = [("short raster (2001 x 1001 nodes)", "raster.nc", "0,0,-10:40,20,6", "0.02"),
                ("small job (151 x 91 nodes)", "small.nc", "-2.5,-2.5,-5:12.5,6.5,0", "0.1")]
        for name, prog, box, res in jobs:
            walls, cpus = [], []
            for k in range(repeat + 1):
                r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
                t0 = time.perf_counter()
                subprocess.run([sys.executable, "-m", "sim.cli", "simulate", str(tmp / prog),
                                "--tool", "ball:d=5", "--stock", box, "--resolution", res,
                                "--no-images", "--no-render", "--mesh", "none", "--out",
                                str(tmp / "out")], env=env, check=True, cwd=ROOT,
                               stdout=subprocess.DEVNULL)
                r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
                if k:
                    walls.append(time.perf_counter() - t0)
                    cpus.append(r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime)
            w = min(walls)
            ratio = (f", NumPy (whole raster, extrapolated) {numpy_full_s:.1f} s: "
                     f"{numpy_full_s / w:.1f}x" if numpy_full_s and "raster" in name else "")
            print(f"  {name:<34} wall best {w:.2f} s (runs {', '.join(f'{x:.2f}' for x in walls)}),"
                  f" CPU {min(cpus):.2f} s{ratio}")
    print(f"  load average after {os.getloadavg()[0]:.1f}")


def _load_tree(tree):
    """Another checkout's sweep modules (kernels/sweep*.py) under other module names; they
    share this process's Taichi runtime (kernels.taichi_runtime)."""
    import types
    names = [("kernels.sweep_prepare", "against_sweep_prepare"),
             ("kernels.sweep_kernel", "against_sweep_kernel"), ("kernels.sweep", "against_sweep")]
    mod = None
    for old, new in names:
        path = Path(tree) / (old.replace(".", "/") + ".py")
        src = path.read_text()
        for a, b in names[:2]:
            src = src.replace(a, b)
        mod = types.ModuleType(new)
        mod.__file__ = str(path)
        sys.modules[new] = mod
        exec(compile(src, str(path), "exec"), mod.__dict__)
    return mod


def run_against(K, tree, repeat, jobs, skip_removed=False, dtype=np.float64):
    """This tree's kernels against TREE's on the realistic programs, alternating in one
    process (float64 maps): CPU s best / median and bit-identity of every output.
    ``skip_removed``: this tree's runs need no removed depth (``removed_exact`` none, as
    ``simulate`` for feed moves: the successor skip applies); heights and provenance are
    compared, and removed depths are not."""
    from kernels import taichi_runtime as TR
    import inspect
    KA = _load_tree(tree)
    their_exact = "removed_exact" in inspect.signature(KA.sweep_segments).parameters
    caches = {"A": ({}, set()), "B": ({}, set())}
    print(f"\nthis tree against {tree} ({np.dtype(dtype).name} maps, {K.timings()['threads']} threads, "
          f"{repeat} runs each after a warm-up, alternating; load average before "
          f"{os.getloadavg()[0]:.1f})")
    print(f"{'job':<32}{'evals':>9}{'(them)':>9}{'CPU s best':>11}{'med':>7}{'(them)':>8}"
          f"{'med':>7}{'x best':>8}{'x med':>7}  identical")
    for name, S, I, R, r, shape, x0, y0, dx, top in programs():
        if jobs and not any(name.startswith(j) for j in jobs):
            continue
        cpu = {"A": [], "B": []}
        out, ev = {}, {}
        for k in range(repeat + 1):
            for tag, mod in ((("A", KA), ("B", K)) if k % 2 == 0 else (("B", K), ("A", KA))):
                TR._state["kernels"], TR._state["compiled"] = caches[tag]
                z = np.full(shape, top, dtype)
                mv = np.full(shape, -1, np.int32)
                rem = np.zeros(len(S), dtype)
                c0 = time.process_time()
                kw = ({"removed_exact": np.zeros(len(S), bool)}
                      if skip_removed and (tag == "B" or their_exact) else {})
                mod.sweep_segments(z, mv, x0, y0, dx, S, I, R, r, removed=rem, **kw)
                if k:
                    cpu[tag].append(time.process_time() - c0)
                out[tag], ev[tag] = (z, mv, rem), mod.last_stats()["evals"]
        same = all(np.array_equal(a, b) for a, b in
                   list(zip(out["A"], out["B"]))[:2 if skip_removed else 3])
        a, b = np.array(cpu["A"]), np.array(cpu["B"])
        print(f"{name:<32}{ev['B'] / 1e6:>8.1f}M{ev['A'] / 1e6:>8.1f}M{b.min():>11.3f}"
              f"{np.median(b):>7.3f}{a.min():>8.3f}{np.median(a):>7.3f}{a.min() / b.min():>8.2f}"
              f"{np.median(a) / np.median(b):>7.2f}  {same}")
    TR._state["kernels"], TR._state["compiled"] = caches["B"]
    print(f"x = their CPU / ours. Load average after {os.getloadavg()[0]:.1f}.")


def _time_kernel(K, segs, ids, R, r, dt, arch, repeat):
    best = None
    for _ in range(repeat + 1):                # the first run also loads/compiles
        z = np.full((NY, NX), 6.0, dt)
        mv = np.full(z.shape, -1, np.int32)
        t0, c0 = time.perf_counter(), time.process_time()
        K.sweep_segments(z, mv, 0.0, 0.0, DX, segs, ids, R, r, arch=arch)
        w, c = time.perf_counter() - t0, time.process_time() - c0
        st = K.last_stats()
        if best is None or w < best[1]:
            best = (st["evals"], w, c, st, z)
    return best


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--arch", default="cpu")
    ap.add_argument("--numpy-fraction", type=float, default=None,
                    help="time the NumPy reference on this fraction of the segments "
                         "(default: 0.5 for ball/flat, 0.1 for bull)")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--no-rotated", action="store_true")
    ap.add_argument("--only", choices=("raster", "programs", "process"))
    ap.add_argument("--programs-numpy-fraction", type=float, default=0.25)
    ap.add_argument("--against", metavar="TREE",
                    help="compare with another checkout's kernels on the realistic programs")
    ap.add_argument("--jobs", default="", help="with --against: job name prefixes, comma-separated")
    ap.add_argument("--float32", action="store_true", help="with --against: float32 maps")
    ap.add_argument("--skip-removed", action="store_true",
                    help="with --against: this tree's runs without removed depths (the successor "
                         "skip on); heights and provenance compared")
    args = ap.parse_args()
    from kernels import sweep as K

    arch = K.init(args.arch, threads=args.threads)
    if args.against:
        run_against(K, args.against, args.repeat, [j for j in args.jobs.split(",") if j],
                    args.skip_removed, np.float32 if args.float32 else np.float64)
        return
    if args.only in (None, "raster"):
        raster_table(K, arch, args)
    numpy_full = None
    if args.only in (None, "programs", "process"):
        rows = run_programs(K, arch, args.repeat, args.programs_numpy_fraction)
        numpy_full = rows[0][3]
    if args.only in (None, "process"):
        run_process(numpy_full, args.repeat)


def raster_table(K, arch, args):
    from kernels.reference import sweep_segments_numpy
    segs = raster()
    ids = np.arange(len(segs), dtype=np.int32)
    threads = K.timings()["threads"]
    print(f"grid {NY} x {NX} (dx {DX} mm), {len(segs)} segments, arch {arch}, threads {threads}, "
          f"load average before {os.getloadavg()[0]:.1f}")
    print("M/s = million exact node evaluations per second of wall time; 'cpu' = per second "
          "of this process's CPU time x threads (what an idle machine would give)\n")
    hdr = (f"{'tool':<14}{'raster':<9}{'evals':>8}{'f64 s':>7}{'f64 M/s':>8}{'(cpu)':>7}"
           f"{'f32 s':>7}{'f32 M/s':>8}{'(cpu)':>7}{'NumPy M/s':>10}{'(cpu)':>7}{'x f64':>7}"
           f"{'x f32':>7}{'(cpu)':>7}"
           f"{'|k-np|':>9}{'|32-64|':>9}")
    print(hdr)
    where = []
    for name, R, r in TOOLS:
        jobs = [("zigzag", segs)] + ([] if args.no_rotated else [("rot20", rotated(segs))])
        for label, S in jobs:
            e64, w64, c64, st64, z64 = _time_kernel(K, S, ids, R, r, np.float64, arch, args.repeat)
            e32, w32, c32, st32, z32 = _time_kernel(K, S, ids, R, r, np.float32, arch, args.repeat)
            d32 = float(np.abs(z32 - z64).max())
            np_rate = np_cpu = ratio64 = ratio32 = ratio_cpu = err = float("nan")
            if label == "zigzag":
                frac = args.numpy_fraction or (0.1 if 0 < r < R else 0.5)
                n = max(1, int(len(S) * frac))
                z = np.full((NY, NX), 6.0)
                mv = np.full(z.shape, -1, np.int32)
                t0, c0 = time.perf_counter(), time.process_time()
                sweep_segments_numpy(z, mv, 0.0, 0.0, DX, S[:n], ids[:n], R, r)
                t_np, c_np = time.perf_counter() - t0, time.process_time() - c0
                zz = np.full((NY, NX), 6.0)
                mm = np.full(zz.shape, -1, np.int32)
                K.sweep_segments(zz, mm, 0.0, 0.0, DX, S[:n], ids[:n], R, r, arch=arch)
                np_rate = K.last_stats()["evals"] / t_np
                np_cpu = K.last_stats()["evals"] / c_np
                err = float(np.abs(zz - z).max())
                ratio64, ratio32 = e64 / w64 / np_rate, e32 / w32 / np_rate
            cpu64 = e64 / (c64 / threads) if c64 > 0 else float("nan")
            cpu32 = e32 / (c32 / threads) if c32 > 0 else float("nan")
            if label == "zigzag":
                ratio_cpu = cpu32 / np_cpu
            print(f"{name:<14}{label:<9}{e64 / 1e6:>7.0f}M{w64:>7.3f}{e64 / w64 / 1e6:>8.0f}"
                  f"{cpu64 / 1e6:>7.0f}{w32:>7.3f}{e32 / w32 / 1e6:>8.0f}{cpu32 / 1e6:>7.0f}"
                  f"{np_rate / 1e6:>10.1f}{np_cpu / 1e6:>7.1f}{ratio64:>7.1f}{ratio32:>7.1f}"
                  f"{ratio_cpu:>7.1f}{err:>9.1e}{d32:>9.1e}")
            where.append((name, label, st32, c64 / e64, c32 / e32))
    print("\nwhere the time goes (f32 runs): NumPy set-up of segment parameters and row bands, "
          "copy of the map into/out of the Taichi fields (GPU only), kernel; CPU time per node "
          "evaluation (all threads)")
    for name, label, st, ns64, ns32 in where:
        print(f"  {name:<14}{label:<8} prepare {st['prepare_s']:.3f} s  copy {st['copy_s']:.3f} s"
              f"  kernel {st['kernel_s']:.3f} s   CPU per node f64 {ns64 * 1e9:.2f} ns, "
              f"f32 {ns32 * 1e9:.2f} ns")
    t = K.timings()
    print(f"\nTaichi init {t['init_s']:.2f} s, kernel compilation/cache load {t['compile_s']:.2f} s "
          f"(once per process). NumPy reference timed on part of the zigzag job (rate only). "
          f"Load average after {os.getloadavg()[0]:.1f}.")
    print("Arithmetic limit of this machine: about 2.2 G sqrt/s (2 threads, vectorised f64). "
          "The ball and flat loops are vectorised (AVX2: 4 f64 / 8 f32 lanes); per node: ball 1 "
          "sqrt (0 in the interior of x-aligned rows), flat 1 (0 x-aligned); the bull-nose is "
          "scalar: 2-3 sqrt + 2 Newton steps (general rows).")
    print("|32-64| counts nodes on the rim of reach (the tool's vertical wall), where float32 "
          "moves the wall by ~1e-6 R; off the last 0.1% of R the float32 error is ~1e-6 mm.")


if __name__ == "__main__":
    main()
