"""Start-up of a small job (issue 16: <= 0.8 s), piece by piece, as separate processes.

    .venv/bin/python benchmarks/bench_startup.py [--repeat N] [--trees DIR ...] [--phases]

Times, best of ``--repeat`` runs each (wall and CPU seconds of the child process: user +
system, all threads): ``python -c pass``, ``import numpy``, ``import taichi``, ``import taichi;
ti.init(ti.cpu)`` (what Taichi costs before any kernel), ``import sim.cli`` and a whole
``dexelmill simulate`` of a 9-block program on 241 x 141 nodes (flat d = 2, no design, no
images, render or mesh), for each source tree in ``--trees`` (default: this one), the trees
taking turns so that they share the machine's load.  Prints the 1-minute load average before
and after: on a shared machine the wall times stretch, the CPU seconds much less.
A tree's modules should have their bytecode (``python -m compileall DIR``) as an installed
package has: with ``PYTHONDONTWRITEBYTECODE`` set and no ``__pycache__``, every import
compiles its source again (about 0.5 s of CPU for dexelmill's modules).

``--phases``: the same start-up inside one child process per tool kind, CPU seconds per step
(best of ``--repeat``): NumPy's import, Taichi's import and ``ti.init`` (through
``kernels.taichi_runtime.init``), turning the float64 sweep kernel's Python into Taichi IR
(``ensure_compiled``; Taichi does this before it looks the kernel up in its offline cache) and
its first launch on a 2 x 2 map (the offline cache's load and the JIT compilation of the
kernel's LLVM module).
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PROGRAM = """G21 G90 G17
G0 Z5
G0 X1 Y1
G1 Z-0.5 F600
G1 X10
G1 Y5
G1 X1
G1 Y1
G0 Z5
M2
"""


def _run(cmd, env, cwd, repeat):
    best_c = best_w = float("inf")
    for _ in range(repeat):
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run(cmd, env=env, cwd=cwd, stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, check=True)
        w = time.perf_counter() - t0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        c = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)
        best_c, best_w = min(best_c, c), min(best_w, w)
    return best_w, best_c


PHASES = r"""
import json, sys, time
c = [time.process_time()]
out = {}
def step(name):
    t = time.process_time(); out[name] = t - c[0]; c[0] = t
import numpy as np
step("numpy")
from kernels import taichi_runtime as TR
TR.init("cpu")
step("taichi import + init")
from kernels.sweep_kernel import build
from kernels.sweep_prepare import BAND, prepare
kind = int(sys.argv[1])
R, r = 1.0, (1.0, 0.0, 0.5)[kind]
ker = build("f64")[3]
segf, segi, bptr, bseg, _ = prepare(np.array([[[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]]),
                                    np.zeros(1, np.int32), 0.0, 0.0, 1.0, 2, 2, R, r, kind,
                                    np.float64)
args = (np.zeros((2, 2)), np.full((2, 2), -1, np.int32), np.empty((2, 1)), segf, segi, bptr,
        bseg, np.zeros(2, np.int64), np.zeros(1), 2, 2, 1, 64, BAND, 1.0, R, r, kind, 1)
ker._primal.ensure_compiled(*args)
step("kernel: Python -> IR")
ker(*args)
step("kernel: cache load + JIT")
print(json.dumps(out))
"""


def run_phases(tree, repeat):
    """CPU seconds per start-up step in one child process, per tool kind (best of repeat)."""
    env = dict(os.environ, TI_SKIP_VERSION_CHECK="ON", PYTHONPATH=tree)
    print(f"start-up steps in one process (CPU s, best of {repeat}), tree {tree}, 1-min load "
          f"{os.getloadavg()[0]:.1f}")
    for kind, name in enumerate(("ball", "flat", "bull-nose")):
        best = {}
        for _ in range(repeat):
            res = subprocess.run([sys.executable, "-c", PHASES, str(kind)], env=env, cwd=tree,
                                 capture_output=True, text=True, check=True)
            for k, v in json.loads(res.stdout.strip().splitlines()[-1]).items():
                best[k] = min(best.get(k, float("inf")), v)
        print(f"  {name:<10}" + ", ".join(f"{k} {v:.2f}" for k, v in best.items())
              + f"; sum {sum(best.values()):.2f}")
    print(f"  load after {os.getloadavg()[0]:.1f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--trees", nargs="*", default=[str(ROOT)],
                    help="source trees to time the dexelmill rows with (in turns)")
    ap.add_argument("--phases", action="store_true",
                    help="CPU seconds of each start-up step in one process, per tool kind")
    a = ap.parse_args(argv)
    if a.phases:
        for t in a.trees:
            run_phases(t, a.repeat)
        return 0
    py = sys.executable
    env0 = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")
    load0 = os.getloadavg()[0]
    rows = []
    with tempfile.TemporaryDirectory(prefix="dexelmill_startup_") as tmp:
        prog = Path(tmp) / "small.nc"
        prog.write_text(PROGRAM)
        for label, code in (("python -c pass", "pass"), ("import numpy", "import numpy"),
                            ("import taichi", "import taichi"),
                            ("import taichi; ti.init(ti.cpu)",
                             "import taichi as ti; ti.init(ti.cpu, log_level='error')")):
            rows.append((label, "-") + _run([py, "-c", code], env0, tmp, a.repeat))
        job = ["-m", "sim.cli", "simulate", str(prog), "--tool", "flat:d=2", "--stock",
               "0,0,-2:12,7,0", "--resolution", "0.05", "--no-images", "--no-render", "--mesh",
               "none", "--out"]
        res, phases = {}, {}
        for _ in range(a.repeat):          # the trees in turns
            for n, t in enumerate(a.trees):
                env = dict(env0, PYTHONPATH=t)
                out = str(Path(tmp) / f"out{n}")
                for label, cmd in (("import sim.cli", [py, "-c", "import sim.cli"]),
                                   ("dexelmill simulate (small job)", [py] + job + [out])):
                    w, c = _run(cmd, env, tmp, 1)
                    bw, bc = res.get((t, label), (float("inf"), float("inf")))
                    res[(t, label)] = (min(bw, w), min(bc, c))
                rj = json.loads((Path(out) / "report.json").read_text())
                if c < bc:   # the phases of the best run (report.json's timing_s, wall)
                    phases[t] = {k: rj["timing_s"].get(k, 0.0) for k in
                                 ("taichi_init", "compile", "sweep_kernels", "html", "total")}
        for t in a.trees:
            for label in ("import sim.cli", "dexelmill simulate (small job)"):
                rows.append((label, t) + res[(t, label)])
    print(f"start-up, best of {a.repeat} (wall / CPU s of the child process), 1-min load "
          f"{load0:.1f} before, {os.getloadavg()[0]:.1f} after; {os.cpu_count()} cores")
    print(f"{'what':<34}{'tree':<34}{'wall s':>8}{'cpu s':>8}")
    for label, tree, w, c in rows:
        print(f"{label:<34}{tree[-33:]:<34}{w:>8.2f}{c:>8.2f}")
    for t, ph in phases.items():
        print(f"small job's phases (wall s, report.json), {t}: "
              + ", ".join(f"{k} {v:.2f}" for k, v in ph.items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
