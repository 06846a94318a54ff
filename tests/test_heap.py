"""sim.heap.job_heap: a job's large arrays come from malloc's heap (and go back to it), the
usual mmap-per-array behaviour before and after; checked in /proc/self/maps of a fresh
process (one that has run jobs may hold free heap memory that malloc reuses anyway)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sim import heap

ROOT = Path(__file__).resolve().parents[1]

SCRIPT = r"""
import json
import numpy as np
from sim import heap

def region(a):
    addr = a.ctypes.data
    with open("/proc/self/maps") as fh:
        for line in fh:
            lo, hi = (int(v, 16) for v in line.split()[0].split("-"))
            if lo <= addr < hi:
                return line.split()[-1] if len(line.split()) > 5 else "anonymous"
    raise SystemExit("no mapping")

n = 80 * 2 ** 20 // 8          # 80 MB: above any mmap threshold glibc uses
out = {"before": region(np.ones(n))}
with heap.job_heap() as on:
    out["on"] = on
    a = np.ones(n)
    out["inside"] = region(a)
    addr = a.ctypes.data
    del a
    b = np.ones(n)             # the freed memory again
    out["again"] = [region(b), b.ctypes.data == addr]
    del b
big = np.ones(4 * n)           # larger than anything freed in the heap: a fresh mapping
out["after"] = region(big)
print(json.dumps(out))
"""

pytestmark = pytest.mark.skipif(heap._glibc() is None, reason="not glibc: job_heap changes nothing")


def _run(**env):
    p = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                       cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT), **env), check=True)
    return json.loads(p.stdout)


def test_large_arrays_come_from_the_heap_during_a_job_only():
    r = _run()
    assert r["before"] != "[heap]"            # glibc's usual: an mmap of its own
    assert r["on"] is True
    assert r["inside"] == "[heap]"
    assert r["again"] == ["[heap]", True]
    assert r["after"] != "[heap]"


def test_switched_off_by_the_environment():
    r = _run(DEXELMILL_HEAP="0")
    assert r["on"] is False
    assert "[heap]" not in (r["before"], r["inside"], r["after"])


PREFAULT = r"""
import json, resource, sys
import numpy as np
from sim import heap

def faults():
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt

page = 4096
n = 160 * 2 ** 20                      # bytes the job will want
out = {}
with heap.job_heap() as on:
    pf = heap.prefault(n + (8 << 20), on)
    out["started"] = pf is not None
    if pf is not None:
        pf.join()
        out["seconds"] = pf.seconds
    a = np.empty(n, np.uint8)          # the job's map, made by this thread after the sweep
    f0 = faults()
    a[::page] = 1                       # first touch of every page
    out["faults"] = faults() - f0
    out["pages"] = n // page
print(json.dumps(out))
"""


def _prefault(**env):
    p = subprocess.run([sys.executable, "-c", PREFAULT], capture_output=True, text=True,
                       cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT), **env), check=True)
    return json.loads(p.stdout)


def test_prefault_leaves_the_pages_of_a_later_map_faulted_in():
    # minor page faults counted by the kernel (getrusage) while a fresh process touches every
    # page of a 160 MB array made after the prefault: almost none; without it, one a page
    on = _prefault()
    off = _prefault(DEXELMILL_PREFAULT="0")
    assert on["started"] is True and on["seconds"] > 0
    assert off["started"] is False
    assert off["faults"] >= 0.9 * off["pages"]
    assert on["faults"] <= 0.02 * on["pages"]


def test_prefault_only_into_a_job_heap_and_not_for_small_amounts():
    assert heap.prefault(256 << 20, heap_on=False) is None    # freed pages would be unmapped
    assert heap.prefault(heap.PREFAULT_MIN_BYTES - 1, heap_on=True) is None
