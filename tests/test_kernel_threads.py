"""Taichi starts, compiles and launches from several threads at once without failing.

The analysis queries the design from two threads; the first height query of a process starts
Taichi and compiles (or loads) the patch kernel.  Taichi allows one start per process and no
launch while another thread's kernel compiles ("Kernels cannot call other kernels"), so
kernels.taichi_runtime.LAUNCH serialises them.  A fresh process is needed: the race is only
at the first calls.
"""
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import threading, numpy as np
from cam.design.design_io import load_design
from cam.design.heightfield import make_height_field
from kernels import analysis as KA
d = load_design("data/designs/cubic_bezier_die.json")
hf = make_height_field(d)
(x0, y0, _), (x1, y1, _) = d.bounds
errs, zs = [], {}
def one(seed):
    r = np.random.default_rng(seed)
    try:
        x = r.uniform(x0, x1, 4000); y = r.uniform(y0, y1, 4000)
        zs[seed] = (x, y, np.asarray(hf.query(x, y)[0]))
        KA.row_stats(np.ones((3, 4)), np.zeros((3, 4)))
    except Exception as e:
        errs.append(type(e).__name__)
ts = [threading.Thread(target=one, args=(s,)) for s in range(3)]
[t.start() for t in ts]; [t.join() for t in ts]
# the same points again, one thread, after everything is compiled
same = all(np.array_equal(np.asarray(hf.query(x, y)[0]), z, equal_nan=True)
           for x, y, z in zs.values())
print("RESULT", errs, len(zs), same, flush=True)
"""


def test_first_kernel_calls_from_three_threads():
    # the race is not certain: without the lock about 3 runs in 4 fail, so run it twice
    for _ in range(2):
        p = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, capture_output=True,
                           text=True, timeout=300)
        line = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT")]
        assert p.returncode == 0, p.stderr[-2000:]
        assert line == ["RESULT [] 3 True"], (p.stdout[-1000:], p.stderr[-2000:])
