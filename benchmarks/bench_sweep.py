"""Benchmark of the exact swept-tool kernels (prints a table; not a test).

Job: a 2000 x 4000 node height map (dx = 0.05 mm, 200 x 100 mm) and a zig-zag finishing
raster of ~3,300 straight segments (300 passes along X at 1/3 mm side step, 10 segments
per pass following a dome z = 5 sin(pi x / 200) sin(pi y / 100), plus the links), swept by
ball d=5, flat d=6 and bull-nose d=10 r=1 with the Taichi kernel (float64 and float32 maps)
and with the plain NumPy reference (float64) in the same run.

"Node evaluations" = the exact envelope evaluations the kernel performs: nodes inside each
segment's reach (xy distance <= R), counted by the kernel itself; the NumPy rate uses the same
count over its wall time (it evaluates the whole bounding box of each segment).

Usage: python benchmarks/bench_sweep.py [--threads N] [--numpy-fraction F] [--arch cpu|cuda]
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
    args = ap.parse_args()
    from kernels import sweep as K
    from kernels.reference import sweep_segments_numpy

    arch = K.init(args.arch, threads=args.threads)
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
