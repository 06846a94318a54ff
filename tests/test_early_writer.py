"""The height-map writer thread that runs beside the analysis (sim.pipeline._EarlyWriter):
its files, and the CPU it reports so far (read from the thread's own CPU clock, from outside
it), which the pipeline reports beside the analysis phase's CPU as the share of it that is the
sweep's output (report.json's ``cpu_s.analysis_writer``)."""
import time
from types import SimpleNamespace

import numpy as np
import pytest

from sim.pipeline import _EarlyWriter


def _stock(n):
    yy, xx = np.mgrid[0:n, 0:n]
    z = -0.5 + 0.1 * np.sin(xx / 17.0) * np.cos(yy / 23.0)
    return SimpleNamespace(stock=SimpleNamespace(z=z, x0=-1.0, y0=2.0, dx=0.05,
                                                 move=np.zeros((n, n), np.int32)))


@pytest.mark.skipif(not hasattr(time, "pthread_getcpuclockid"), reason="no per-thread CPU clock")
def test_cpu_so_far_reads_the_running_thread_then_its_total(tmp_path):
    res = _stock(1500)
    w = _EarlyWriter(res, tmp_path, "stl", 200_000)
    w.start()
    seen = []
    while w.thread is not None and w.thread.is_alive():
        seen.append(w.cpu_so_far())
        time.sleep(0.005)
    w.finish()
    assert w.exc is None and w.cpu > 0
    assert len(seen) >= 3              # it was read while it ran
    # the thread's clock only grows; read from outside while it runs it is at most what
    # the thread measured itself at its end (its clock also counts the few instructions of
    # the thread's start before its first reading: 5 ms of slack)
    assert all(b >= a for a, b in zip(seen, seen[1:]))
    assert all(0.0 <= s <= w.cpu + 5e-3 for s in seen)
    assert w.cpu_so_far() == w.cpu       # ended: its own total
    with np.load(tmp_path / "heightmap.npz") as d:
        assert np.array_equal(d["z"], res.stock.z) and float(d["dx"]) == 0.05
    assert (tmp_path / "machined.stl").stat().st_size > 84


def test_cpu_so_far_without_a_thread_is_its_total(tmp_path):
    w = _EarlyWriter(_stock(50), tmp_path, None, 1000)
    w.run()                              # in this thread: no thread to read from
    assert w.cpu_so_far() == w.cpu >= 0.0


def test_cpu_so_far_without_per_thread_clocks_is_none_while_it_runs(tmp_path, monkeypatch):
    w = _EarlyWriter(_stock(1500), tmp_path, "stl", 200_000)
    monkeypatch.delattr(time, "pthread_getcpuclockid", raising=False)
    w.start()
    got = w.cpu_so_far()
    alive = w.thread.is_alive()
    w.finish()
    if alive and got is not None:        # it ended between the two lines: its total
        assert got == w.cpu
    elif alive:
        assert got is None
    assert w.cpu_so_far() == w.cpu > 0
