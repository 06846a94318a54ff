"""Heights and provenance are bit-identical for 1 and 2 CPU threads and from run to run."""
import os
import subprocess
import sys

import numpy as np

from conftest import ROOT

SCRIPT = r"""
import sys, numpy as np
from kernels.sweep import init, sweep_segments
init("cpu", threads=int(sys.argv[2]))
rng = np.random.default_rng(7)
out = {}
for name, R, r in (("ball", 1.5, 1.5), ("flat", 1.5, 0.0), ("bull", 2.0, 0.5)):
    for dt in (np.float64, np.float32):
        n = 120
        segs = rng.uniform(0, 12, (150, 2, 3))
        segs[..., 2] = rng.uniform(-1, 0.5, (150, 2))
        segs[40:80] = segs[0:40]          # exact repeats: ties must go to the lower index
        segs[90:100, 1] = segs[90:100, 0]  # zero-length and vertical moves
        segs[100:110, 1, :2] = segs[100:110, 0, :2]
        ids = np.arange(150, dtype=np.int32)
        z = np.full((n, n), 1.0, dt); mv = np.full((n, n), -1, np.int32)
        sweep_segments(z, mv, 0.0, 0.0, 0.1, segs, ids, R, r)
        z2 = np.full((n, n), 1.0, dt); mv2 = np.full((n, n), -1, np.int32)
        sweep_segments(z2, mv2, 0.0, 0.0, 0.1, segs, ids, R, r)   # a second run
        assert np.array_equal(z, z2) and np.array_equal(mv, mv2)
        out[f"{name}_{dt.__name__}_z"] = z; out[f"{name}_{dt.__name__}_m"] = mv
np.savez(sys.argv[1], **out)
"""


def _run(tmp_path, threads, tag):
    path = tmp_path / f"{tag}.npz"
    env = dict(os.environ, TI_SKIP_VERSION_CHECK="ON")
    subprocess.run([sys.executable, "-c", SCRIPT, str(path), str(threads)], cwd=ROOT, env=env,
                   check=True, timeout=300)
    return dict(np.load(path))


def test_threads_and_runs_identical(tmp_path):
    a = _run(tmp_path, 1, "t1")
    b = _run(tmp_path, 2, "t2")
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    for k in a:
        if k.endswith("_m"):
            m = a[k]
            # the exact repeats 40..79 never win over their originals 0..39
            assert not np.isin(m, np.arange(40, 80)).any(), k
