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


def test_planner_runs_without_taichi_and_plans_the_same_with_it():
    """The planner's height queries and thickness rays stay in NumPy (small batches: Taichi's
    start would cost more): a plan does not start Taichi, and the same plan comes out, byte for
    byte, in a process where Taichi already runs (its kernels agree with NumPy to rounding
    only, so a planner that used them there would depend on what ran before).  In a fresh
    process."""
    pytest.importorskip("taichi")
    code = """
import sys
from cam.design.design_io import load_design
from cam.plan.planner import plan
from cam.tools import parse_tool_spec
from cam.output.gcode_writer import gcode_text
d = load_design("data/designs/cubic_bezier_die.json")
kw = dict(tolerance=0.1, scallop=0.3, angle_deg=90.0)
a = gcode_text(plan(d, parse_tool_spec("ball:d=5"), **kw))[0]
before = "taichi" in sys.modules
from kernels import analysis as KA
assert KA.available()                       # Taichi running now
b = gcode_text(plan(load_design("data/designs/cubic_bezier_die.json"), parse_tool_spec("ball:d=5"), **kw))[0]
print(before, a == b, len(a.splitlines()) > 100)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.split("\n")[-2] == "False True True", out.stdout + out.stderr
