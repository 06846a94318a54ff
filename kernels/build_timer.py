"""Per-kernel timing of Taichi's Python -> IR step and of each launch, for benchmarks.

``with kernel_timer() as stat:`` wraps Taichi's ``Kernel.materialize`` and
``Kernel.launch_kernel`` for the block; ``stat[name]`` (the kernel function's name) is then
``{"ir_s": seconds in the Python -> IR step, "launch_s": [seconds of launches per phase],
"launches": [launches per phase]}``, the phase being ``stat.phase`` (0 at the start; the caller
sets it).  A first launch in a process includes the kernel's load from the offline cache and
LLVM's code generation.  Diagnostic only: nothing in the package uses it.
"""
import contextlib
import time


class KernelStats(dict):
    """name -> {"ir_s", "launch_s", "launches"}; ``phase``: the index launches count under."""

    def __init__(self, phases: int):
        super().__init__()
        self.phase = 0
        self.phases = phases

    def entry(self, name):
        e = self.get(name)
        if e is None:
            e = self[name] = {"ir_s": 0.0, "launch_s": [0.0] * self.phases,
                              "launches": [0] * self.phases}
        return e


@contextlib.contextmanager
def kernel_timer(phases: int = 2):
    """Time every Taichi kernel's IR step and launches inside the block (module doc)."""
    import taichi.lang.kernel_impl as KI
    materialize, launch = KI.Kernel.materialize, KI.Kernel.launch_kernel
    stat = KernelStats(phases)

    def mat(self, *a, **k):
        t = time.perf_counter()
        try:
            return materialize(self, *a, **k)
        finally:
            stat.entry(self.func.__name__)["ir_s"] += time.perf_counter() - t

    def lau(self, *a, **k):
        t = time.perf_counter()
        try:
            return launch(self, *a, **k)
        finally:
            e = stat.entry(self.func.__name__)
            e["launch_s"][stat.phase] += time.perf_counter() - t
            e["launches"][stat.phase] += 1

    KI.Kernel.materialize, KI.Kernel.launch_kernel = mat, lau
    try:
        yield stat
    finally:
        KI.Kernel.materialize, KI.Kernel.launch_kernel = materialize, launch


__all__ = ["kernel_timer", "KernelStats"]
