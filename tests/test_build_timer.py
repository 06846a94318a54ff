"""kernels.build_timer: the per-kernel timer of ``bench_simulate.py --kernel-builds`` counts
every launch under its phase and puts Taichi's methods back afterwards."""
import numpy as np

from kernels import analysis as KA
from kernels.build_timer import kernel_timer


def test_counts_launches_per_phase_and_restores_taichi():
    a = np.arange(12.0).reshape(3, 4)
    with kernel_timer(phases=2) as stat:
        for _ in range(3):
            n, lo, hi = KA.finite_range(a)
        stat.phase = 1
        for _ in range(2):
            KA.finite_range(a)
    assert (n, lo, hi) == (12, 0.0, 11.0)
    names = [k for k, e in stat.items() if e["launches"] == [3, 2]]
    assert len(names) == 1, stat                       # the range kernel, and no other
    e = stat[names[0]]
    assert all(t > 0 for t in e["launch_s"]) and e["ir_s"] >= 0.0
    # after the block nothing is counted any more (Taichi's own methods are back)
    KA.finite_range(a)
    assert e["launches"] == [3, 2]
