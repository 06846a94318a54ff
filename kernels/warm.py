"""Fill Taichi's offline cache with every kernel dexelmill uses (run once after installing).

``python -m kernels.warm`` (``make deps`` runs it) builds and runs, on tiny inputs, the sweep
kernels for the ball, flat and bull-nose tools in float64 and float32, the analysis
kernels, the machined-height kernel (:mod:`kernels.machined`) and the patch-query kernels
(:mod:`kernels.patch`).  A later process then loads each kernel from the cache (about 1 s)
instead of compiling it (5-10 s each on a 2-core machine).  The cache lives in Taichi's default place (``~/.cache/taichi``, or
``TI_OFFLINE_CACHE_FILE_PATH``); running this again is harmless.
"""
from __future__ import annotations

import sys
import time

import numpy as np


def warm(arch: str = "cpu") -> dict:
    """Build every kernel once; returns {kernel: seconds}."""
    from kernels import analysis as KA
    from kernels import sweep as K
    K.init(arch)
    out = {}
    seg = np.array([[[0.0, 0.0, 0.5], [0.3, 0.1, 0.2]]])
    for name, R, r in (("ball", 1.0, 1.0), ("flat", 1.0, 0.0), ("bull", 1.0, 0.3)):
        for dt in (np.float64, np.float32):
            t0 = time.perf_counter()
            z = np.ones((4, 4), dt)
            for ordering in ("lowest", "index"):     # (ball, flat: two variants)
                K.sweep_segments(z, np.full(z.shape, -1, np.int32), 0.0, 0.0, 0.1, seg,
                                 np.zeros(1, np.int32), R, r, arch=arch, ordering=ordering)
            out[f"sweep {name} {np.dtype(dt).name}"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    a = np.zeros((4, 4))
    KA.row_stats(a, a)
    KA.scallop_rows(a, np.ones(a.shape, bool), np.zeros(a.shape, np.int32), np.ones(2, bool))
    KA.block_extreme(a, 2)
    KA.finite_range(a, np.ones(a.shape, bool))
    KA.histogram_counts(a, np.linspace(0.0, 1.0, 3), 1.0)
    KA.block_histogram(a, 2, np.linspace(0.0, 1.0, 3), 1.0, None, np.ones(a.shape, bool))
    out["analysis statistics"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    c, n = 1, 4
    X = np.zeros((n + 3, n))
    outs = [np.empty((n, n)), np.empty((n, n)), np.empty((n, n), np.float32)]
    KA.interp_deviation(X, X, X, np.zeros((3, c, 4)), np.zeros((n, n)),
                        np.ones((n, n), np.int8), c, 0.1, *outs, Zc=np.zeros((n + 3, n + 3)))
    out["analysis interpolation"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    e = np.array([0.0])
    KA.crest_roots(e, e, e + 0.1, e, np.zeros(1, np.int32), np.zeros(1, np.int32), e + 0.1,
                   np.zeros((1, 11)), np.zeros(1, np.int32), np.ones(1, np.int32), e + 1.0,
                   60, 1e-12)
    out["analysis crest roots"] = time.perf_counter() - t0
    from kernels import machined as KM
    t0 = time.perf_counter()
    tab = KM.segment_table(seg, np.ones(1), np.full(1, 0.3))
    one = np.zeros(1, np.int32)
    KM.lowest(tab, one, np.array([0, 1], np.int32), one, e, e, one, e + 1.0, True)
    out["machined height"] = time.perf_counter() - t0
    from kernels import patch as KP
    t0 = time.perf_counter()
    m = np.zeros((18, 4))     # the bilinear patch S = (u, w, 0): rows S, Su, Sw, ... by x y z
    m[0, 2:] = m[1, 1::2] = m[3] = m[7] = 1.0
    tab = KP.table([m], [(1, 1)], [False])
    h = np.array([0.5])
    KP.newton_xy(*tab, one, e + 0.25, e + 0.75, h, h, 1e-12, 40)
    KP.closest(*tab, one, e + 0.25, e + 0.75, e + 1.0, h, h, 12, 1e-9)
    # the bicubic-only build (every patch of the table bicubic): a bicubic table whose values
    # only have to run the kernel once (its iteration ends at max_iter at the latest)
    m3 = np.zeros((18, 16))
    m3[0] = np.repeat(np.arange(4) / 3.0, 4)
    m3[1] = np.tile(np.arange(4) / 3.0, 4)
    tab3 = KP.table([m3], [(3, 3)], [False])
    KP.newton_xy(*tab3, one, e + 0.25, e + 0.75, h, h, 1e-12, 40)
    # the seed location of the height queries: one triangle in one cell
    KP.locate_seeds(e + 0.25, e + 0.25, np.array([0.0, 0.0, 1.0]), np.array([1, 1], np.int32),
                    np.array([0, 1], np.int32), np.zeros(1, np.int32),
                    np.array([[0.0, 0.0, 1.0, 0.0, 0.0, 1.0]]),
                    np.array([[0.0, 0.0, 1.0, 0.0, 0.0, 1.0]]), np.zeros(1, np.int32))
    out["patch queries"] = time.perf_counter() - t0
    return out


def main() -> int:
    t0 = time.perf_counter()
    done = warm(sys.argv[1] if len(sys.argv) > 1 else "cpu")
    for k, v in done.items():
        print(f"  {k:<26}{v:6.2f} s")
    print(f"Taichi offline cache warm ({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
