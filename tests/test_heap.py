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
