"""Tiled jobs on a real Dask cluster (``--scheduler``) and ``--resume`` after SIGKILL
(issue 14): the outputs are bit for bit those of the untiled, uninterrupted run."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, SHARED
from sim.stock import Stock

TIGER = SHARED / "data" / "gcode" / "tiger.nc"
BIN = Path(sys.executable).parent


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _env():
    return dict(os.environ, PYTHONPATH=str(ROOT), TI_SKIP_VERSION_CHECK="ON",
                DEXELMILL_THREADS="1")


def _cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "sim.cli", "simulate", *map(str, args)],
                          cwd=ROOT, env=_env(), capture_output=True, text=True, timeout=300,
                          **kw)


JOB = [TIGER, "--tool", "flat:d=2.5", "--resolution", "0.2", "--mesh", "none", "--no-render"]


@pytest.fixture(scope="module")
def untiled(tmp_path_factory):
    d = tmp_path_factory.mktemp("untiled")
    r = _cli(*JOB, "--out", d)
    assert r.returncode == 0, r.stderr
    return np.load(d / "heightmap.npz"), json.loads((d / "report.json").read_text())


def test_scheduler_two_workers(untiled, tmp_path):
    port = _free_port()
    addr = f"tcp://127.0.0.1:{port}"
    procs = []
    try:
        procs.append(subprocess.Popen([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1",
                                       "--port", str(port), "--dashboard-address", ":0",
                                       "--no-show"],
                                      env=_env(), stdout=subprocess.DEVNULL,
                                      stderr=subprocess.DEVNULL))
        for _ in range(2):
            procs.append(subprocess.Popen([str(BIN / "dask"), "worker", addr, "--nthreads",
                                           "1", "--nworkers", "1", "--host", "127.0.0.1",
                                           "--no-dashboard", "--memory-limit", "2GB"],
                                          env=_env(), cwd=ROOT, stdout=subprocess.DEVNULL,
                                          stderr=subprocess.DEVNULL))
        from distributed import Client
        deadline = time.time() + 90
        while True:
            try:
                with Client(addr, timeout="5s") as c:
                    if len(c.scheduler_info()["workers"]) >= 2:
                        break
            except OSError:
                pass
            assert time.time() < deadline, "the Dask cluster did not come up"
            time.sleep(1)
        r = _cli(*JOB, "--out", tmp_path / "c", "--tile", "128", "--scheduler", addr)
        assert r.returncode == 0, r.stderr
    finally:
        for p in reversed(procs):          # exactly the processes this test started
            p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
    npz, rep_u = untiled
    st = Stock.load(tmp_path / "c" / "heightmap.zarr")
    assert np.array_equal(st.z, npz["z"]) and np.array_equal(st.move, npz["move"])
    rep = json.loads((tmp_path / "c" / "report.json").read_text())
    assert rep["tiles"]["workers"] == 2
    assert len(rep["tiles"]["peak_rss_mb"]) == 2          # both workers ran tiles
    assert rep["rapid_collisions"] == rep_u["rapid_collisions"]


def test_resume_after_sigkill(untiled, tmp_path):
    out = tmp_path / "r"
    args = [sys.executable, "-m", "sim.cli", "simulate", *map(str, JOB), "--out", str(out),
            "--tile", "64"]
    p = subprocess.Popen(args, cwd=ROOT, env=_env(), stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    done = out / "heightmap.zarr" / "tiles_done"
    try:
        deadline = time.time() + 120
        while not (done.is_dir() and len(list(done.glob("*.json"))) >= 10):
            assert p.poll() is None, "the run ended before it could be killed"
            assert time.time() < deadline
            time.sleep(0.05)
    finally:
        os.killpg(p.pid, signal.SIGKILL)        # the run's own process group
        p.wait()
    n_before = len(list(done.glob("*.json")))
    # the killed run's store does not pass for a finished height map
    r = _cli(*JOB, "--out", tmp_path / "x", "--initial", out / "heightmap.zarr")
    assert r.returncode == 2 and "incomplete" in r.stderr and "Traceback" not in r.stderr
    total = 0
    r = _cli(*JOB, "--out", out, "--tile", "64", "--resume")
    assert r.returncode == 0, r.stderr
    rep = json.loads((out / "report.json").read_text())
    total = rep["tiles"]["count"]
    assert 10 <= rep["tiles"]["resumed"] < total
    assert rep["tiles"]["resumed"] >= n_before - 1
    npz, rep_u = untiled
    st = Stock.load(out / "heightmap.zarr")
    assert np.array_equal(st.z, npz["z"]) and np.array_equal(st.move, npz["move"])
    assert rep["rapid_collisions"] == rep_u["rapid_collisions"]
    # a resume of another job is refused with one line, exit 2
    r = _cli(*JOB[:3], "--resolution", "0.25", *JOB[5:], "--out", out, "--tile", "64",
             "--resume")
    assert r.returncode == 2 and "another job" in r.stderr and "Traceback" not in r.stderr
