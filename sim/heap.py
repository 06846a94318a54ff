"""The memory of a job: large arrays reuse freed memory instead of fresh pages, in small ones.

glibc's malloc serves every request above its mmap threshold (128 KiB to 32 MiB) with a
fresh ``mmap`` and returns it with ``munmap`` when freed.  A job makes and drops maps of
10^7-10^8 bytes by the dozen (the deviation maps, their temporaries, the scallop map), so each
one is faulted in page by page again: on this project's 2-core VMs about 0.16 s of system time
per 180 MB map, 2.6-3.2 s per thesis-scale job.  :func:`job_heap` has malloc take large
requests from its heap for the job (``M_MMAP_MAX`` = 0) and keep the freed memory there
(``M_TRIM_THRESHOLD`` 2 GiB), so a map dropped by one step is reused by the next; after the
job the usual thresholds come back and ``malloc_trim`` hands the free memory back to the
system.  Measured (the thesis-scale job in its own process, alternated with
``DEXELMILL_HEAP=0``): system time 1.8-2.3 s against 2.6-3.0 s, wall 9.3-9.6 s against
9.8-10.9 s (docs/performance.md).

Only where the C library is glibc (elsewhere, or with ``DEXELMILL_HEAP=0``, nothing changes).
The settings are the process's: with jobs at once in threads of one process, the first to
end restores the defaults for all (only their speed changes).  They govern the main heap, the
one the job's own thread allocates from: a worker thread allocates from an arena of its own,
whose heaps hold at most 64 MiB, and glibc (2.36) ``mmap``s a larger request there whatever
``M_MMAP_MAX`` says and unmaps it when freed (measured: docs/performance.md).

:func:`job_heap` also asks NumPy not to back its large arrays with huge pages
(:func:`no_hugepages`), for the process from then on.
"""
from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os

M_TRIM_THRESHOLD = -1       # mallopt parameters (glibc's malloc.h)
M_MMAP_MAX = -4
JOB_TRIM_BYTES = 2 ** 31 - 1     # free memory kept at the heap's top during a job
DEFAULT_TRIM_BYTES = 128 * 1024  # glibc's defaults
DEFAULT_MMAP_MAX = 65536

_libc = []


def _glibc():
    """glibc's handle, or None (another C library, or none found)."""
    if not _libc:
        lib = None
        try:
            name = ctypes.util.find_library("c")
            cand = ctypes.CDLL(name) if name else None
            if cand is not None and hasattr(cand, "gnu_get_libc_version") and \
                    hasattr(cand, "mallopt") and hasattr(cand, "malloc_trim"):
                lib = cand
        except OSError:
            lib = None
        _libc.append(lib)
    return _libc[0]


def no_hugepages():
    """Ask NumPy not to madvise(MADV_HUGEPAGE) its large arrays.  On these VMs (THP defrag
    = madvise) a huge-page fault compacts memory synchronously: a fresh 180 MB map costs
    0.33 s of system time with huge pages against 0.09 s without, and a 10^7-node job
    allocates a few GB.  ``DEXELMILL_HUGEPAGES=1`` keeps NumPy's default."""
    if os.environ.get("DEXELMILL_HUGEPAGES", "") == "1":
        return
    try:
        from numpy._core import multiarray as _ma
    except ImportError:  # older NumPy
        from numpy.core import multiarray as _ma
    try:
        _ma._set_madvise_hugepage(False)
    except Exception:  # noqa: BLE001 - a performance hint only
        pass


@contextlib.contextmanager
def job_heap():
    """Large allocations from malloc's heap, kept there when freed, for the ``with`` block;
    the usual behaviour and a ``malloc_trim`` after it.  Yields whether the heap was set.
    NumPy's large arrays get no huge pages (:func:`no_hugepages`)."""
    no_hugepages()
    lib = _glibc() if os.environ.get("DEXELMILL_HEAP", "") != "0" else None
    on = bool(lib is not None and lib.mallopt(M_MMAP_MAX, 0) == 1
              and lib.mallopt(M_TRIM_THRESHOLD, JOB_TRIM_BYTES) == 1)
    try:
        yield on
    finally:
        if lib is not None:
            lib.mallopt(M_MMAP_MAX, DEFAULT_MMAP_MAX)
            lib.mallopt(M_TRIM_THRESHOLD, DEFAULT_TRIM_BYTES)
            lib.malloc_trim(0)
