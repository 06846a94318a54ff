"""Start-up: a small job loads only what it uses; Taichi's class-body test still works."""
import json
import subprocess
import sys

import numpy as np
import pytest

SMALL = """G21 G90 G17
G0 Z5
G0 X1 Y1
G1 Z-0.5 F600
G1 X10
G1 Y5
G0 Z5
M2
"""


def test_small_job_imports_only_what_it_uses(tmp_path):
    prog = tmp_path / "small.nc"
    prog.write_text(SMALL)
    code = ("import sys; from sim.cli import main; "
            f"rc = main(['simulate', {str(prog)!r}, '--tool', 'flat:d=2', '--stock', "
            f"'0,0,-2:12,7,0', '--resolution', '0.1', '--no-images', '--no-render', '--mesh', "
            f"'none', '--out', {str(tmp_path / 'out')!r}]); "
            "heavy = ('matplotlib', 'open3d', 'trimesh', 'OCP', 'dask', 'scipy', 'dash', "
            "'taichi'); "
            "print(rc, ','.join(m for m in heavy if m in sys.modules) or '-')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split()[-2:] == ["0", "-"], out.stdout + out.stderr
    rep = json.loads((tmp_path / "out" / "report.json").read_text())
    assert rep["simulation"]["sweep_engine"] == "numpy"     # small: no Taichi at all


def test_taichi_class_kernels_after_the_quick_class_test():
    pytest.importorskip("taichi")
    from kernels import taichi_runtime as R
    R.init("cpu")
    kernel_impl = sys.modules["taichi.lang.kernel_impl"]     # (only kernels/ imports taichi)
    assert kernel_impl._inside_class.__module__ == "kernels.taichi_runtime"
    ti = R._ti

    @ti.data_oriented
    class Filler:
        def __init__(self, n):
            self.x = ti.field(ti.f64, n)

        @ti.kernel
        def fill(self, v: ti.f64):
            for i in self.x:
                self.x[i] = v * i

    f = Filler(5)
    f.fill(1.5)
    assert np.array_equal(f.x.to_numpy(), 1.5 * np.arange(5))

    @ti.kernel
    def plain(a: ti.types.ndarray(dtype=ti.f64, ndim=1)):
        for i in a:
            a[i] = 2.0 * i

    a = np.zeros(4)
    plain(a)
    assert np.array_equal(a, 2.0 * np.arange(4))


def test_small_solves_do_not_start_taichi():
    """Height queries and thickness rays of fewer than KERNEL_START_POINTS points stay in
    NumPy while Taichi is not running (the planner's process); a larger batch starts it and
    runs in the kernel; once it runs, small batches use the kernels too.  In a fresh process,
    with the heights checked against the NumPy path's."""
    pytest.importorskip("taichi")
    code = """
import sys
import numpy as np
from cam.design.design_io import load_design
from cam.design.heightfield import HeightField
from cam.design.patch_batch import KERNEL_START_POINTS
import kernels.patch as KP
calls = []
orig = KP.newton_xy
KP.newton_xy = lambda *a, **k: (calls.append(np.size(a[3])), orig(*a, **k))[1]
d = load_design("data/designs/cubic_bezier_die.json")
hf = HeightField(d)
b = d.bounds
rng = np.random.default_rng(0)
def pts(n):
    return rng.uniform(b[0, 0], b[1, 0], n), rng.uniform(b[0, 1], b[1, 1], n)
x, y = pts(2000)
q_small = hf.query(x, y)
small_ok = ("taichi" not in sys.modules, len(calls))
X, Y = pts(2 * KERNEL_START_POINTS)   # (the points in the footprint are solved)
hf.query(X, Y)
big_ok = ("taichi" in sys.modules, len(calls) > 0)
n0 = len(calls)
q_again = hf.query(x, y)
again = len(calls) > n0
dz = np.nanmax(np.abs(q_small.z - q_again.z))
print(small_ok, big_ok, again, dz < 1e-9, np.array_equal(q_small.inside, q_again.inside))
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split("\n")[-2] == "(True, 0) (True, True) True True True", \
        out.stdout + out.stderr
