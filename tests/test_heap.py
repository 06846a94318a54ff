"""sim.heap.job_heap: a job's large arrays come from malloc's heap (and go back to it), the
usual mmap-per-array behaviour before and after; checked in /proc/self/maps."""
import numpy as np
import pytest

from sim import heap


def _region(addr):
    """The /proc/self/maps line of the mapping holding ``addr``."""
    with open("/proc/self/maps") as fh:
        for line in fh:
            lo, hi = (int(v, 16) for v in line.split()[0].split("-"))
            if lo <= addr < hi:
                return line.strip()
    raise AssertionError(f"{addr:#x} in no mapping")


def _in_heap(a):
    return _region(a.ctypes.data).endswith("[heap]")


pytestmark = pytest.mark.skipif(heap._glibc() is None, reason="not glibc: job_heap changes nothing")


def test_large_arrays_come_from_the_heap_during_a_job_only():
    n = 80 * 2 ** 20 // 8          # 80 MB: above any mmap threshold glibc uses
    before = np.ones(n)
    assert not _in_heap(before)    # glibc's usual: an mmap of its own
    with heap.job_heap() as on:
        assert on
        a = np.ones(n)
        assert _in_heap(a)
        addr = a.ctypes.data
        del a
        b = np.ones(n)             # the freed memory again
        assert _in_heap(b) and b.ctypes.data == addr
        del b
    after = np.ones(n)
    assert not _in_heap(after)


def test_switched_off_by_the_environment(monkeypatch):
    monkeypatch.setenv("DEXELMILL_HEAP", "0")
    with heap.job_heap() as on:
        assert on is False
        assert not _in_heap(np.ones(80 * 2 ** 20 // 8))
