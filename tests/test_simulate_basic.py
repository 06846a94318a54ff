"""simulate(): moves -> segments -> kernels, per-move tools, rapid collisions; the CLI."""
import json

import numpy as np
import pytest

from cam.errors import InputError
from kernels.sweep import sweep_segments
from sim.gcode import linearize, parse_string
from sim.simulation import simulate
from sim.stock import Stock
from cam.tools import BallCutter, FlatCutter, parse_tool_spec

PROG = """G21 G90 G17
T5 M6
G0 X0 Y0 Z5
G1 Z-1 F200
G1 X10 Y2 Z-1.5
G3 X14 Y6 I0 J4
G18 G2 X20 Z-1.5 I3 K0
G17 G0 Z5
G0 X2 Y10
G0 Z-0.7
G0 X4 Y12
G0 Z5
M2
"""


def _stock():
    return Stock.box(-5, -5, -3, 25, 15, 0, 0.1)


def test_simulate_matches_kernel_and_flags_rapid_collisions(monkeypatch):
    import sim.simulation as S
    monkeypatch.setattr(S, "NUMPY_SWEEP_NODES", 0)     # the kernels, not the small-job path
    prog = parse_string(PROG)
    st = _stock()
    res = simulate(prog.moves, BallCutter(5), st, progress=False)
    assert res.engine == "taichi"
    segs, sm = linearize(prog.moves, 1e-3)
    z = np.full_like(st.z, 0.0)
    mv = np.full(z.shape, -1, np.int32)
    sweep_segments(z, mv, st.x0, st.y0, st.dx, segs, sm, 2.5, 2.5)
    assert z.min() < -3.0                # the G18 arc dips below the stock bottom ...
    z = np.maximum(z, -3.0)              # ... where the stock is cut through
    assert np.array_equal(z, st.z) and np.array_equal(mv, st.move)
    lines = [c["line"] for c in res.collisions]
    assert lines == [10, 11]            # the plunging rapid and the rapid through the stock
    assert res.collisions[0]["depth_mm"] == pytest.approx(0.7)
    assert st.z.min() == -3.0
    assert set(np.unique(st.move)) <= set(range(-1, len(prog.moves)))
    assert {"linearize", "taichi_init", "compile", "sweep", "total"} <= set(res.timing_s)
    assert res.evals > 0 and res.segments == len(segs)
    # the kernel launches alone, timed within the sweep phase (their CPU: all threads')
    t = res.timing_s
    assert 0 < t["kernel"] <= t["sweep"] and t["kernel_cpu"] > 0


def test_output_overlaps_the_analysis_when_the_sweep_found_a_free_core(monkeypatch):
    from sim.pipeline import _overlap_ok
    monkeypatch.delenv("DEXELMILL_OVERLAP", raising=False)
    monkeypatch.setattr("os.cpu_count", lambda: 2)
    monkeypatch.setattr("os.getloadavg", lambda: (5.0, 5.0, 5.0))   # a busy machine's load
    # the kernels' two threads on the thesis-scale job (measured): beside the job's own image
    # process 1.85 cores, beside one busy process 1.36, beside two 0.96; the sweep phase as a
    # whole (Taichi's start, kernel loads) counts no more
    assert _overlap_ok(3.16, 2.34, 1.78, 0.95)
    assert _overlap_ok(2.0, 2.34, 1.78, 0.95)
    assert _overlap_ok(2.2, 2.11, 1.21, 0.89)
    assert not _overlap_ok(3.16, 2.34, 1.41, 1.47)
    # a sweep too short to tell: the phase's figures, then the load average
    assert _overlap_ok(0.5, 0.3, 0.01, 0.01)
    assert not _overlap_ok(0.3, 0.3, 0.01, 0.01)
    monkeypatch.setattr("os.getloadavg", lambda: (0.2, 0.2, 0.2))
    assert _overlap_ok(0.3, 0.3, 0.01, 0.01) and _overlap_ok(0.3, 0.3)
    monkeypatch.setenv("DEXELMILL_OVERLAP", "0")
    assert not _overlap_ok(3.16, 2.34, 1.78, 0.95)


def test_tool_table_per_move_and_bottom():
    prog = parse_string("G21 G90\nT1 M6\nG0 X0 Y0 Z1\nG1 Z-2.5 F100\nG1 X8\nG0 Z1\nT5 M6\n"
                        "G0 Z1\nG0 X0 Y8\nG1 Z-1 F100\nG1 X8\nG0 Z5\nM2\n")
    st = Stock.box(-5, -5, -2, 15, 15, 0, 0.1)
    res = simulate(prog.moves, {1: FlatCutter(4), 5: BallCutter(5)}, st, progress=False)
    j = int(round((0 - st.y0) / st.dx))
    row = st.z[j, int(round(2 / 0.1)) + 50:int(round(6 / 0.1)) + 50]
    assert np.all(row == -2.0)          # flat cut through the bottom: clamped to the stock bottom
    j = int(round((8 - st.y0) / st.dx))
    i = int(round((4 - st.x0) / st.dx))
    assert st.z[j, i] == pytest.approx(-1.0)
    jj = int(round((8 + 1.5 - st.y0) / st.dx))
    assert st.z[jj, i] == pytest.approx(-1 + 2.5 - np.sqrt(2.5 ** 2 - 1.5 ** 2))
    assert res.collisions == []
    with pytest.raises(InputError):
        simulate(prog.moves, {1: FlatCutter(4)}, _stock(), progress=False)


def test_cli_simulate_writes_outputs(tmp_path):
    from sim.cli import main
    p = tmp_path / "p.nc"
    p.write_text(PROG)
    out = tmp_path / "out"
    rc = main(["simulate", str(p), "--tool", "ball:d=5", "--stock=-5,-5,-3:25,15,0",
               "--resolution", "0.25", "--out", str(out)])
    assert rc == 0
    with np.load(out / "heightmap.npz") as f:
        assert {"z", "x0", "y0", "dx", "move"} <= set(f.files)
        z = f["z"]
        assert z.shape == (81, 121) and float(f["dx"]) == 0.25 and f["move"].dtype == np.int32
    rep = json.loads((out / "report.json").read_text())
    assert rep["grid"] == {"x0": -5.0, "y0": -5.0, "dx": 0.25, "nx": 121, "ny": 81}
    assert rep["moves"]["total"] == len(parse_string(PROG).moves)
    assert {"parse", "sweep", "total"} <= set(rep["timing_s"])
    assert [c["line"] for c in rep["rapid_collisions"]] == [10, 11]
    assert main(["simulate", str(p), "--tool", "cone:d=5", "--out", str(out)]) == 2


@pytest.mark.parametrize("spec,tol", [("ball:d=5", 1e-12), ("flat:d=4", 1e-12),
                                      ("bull:d=6,r=1", 1e-7)])
def test_small_jobs_sweep_in_numpy_as_the_kernels_do(monkeypatch, spec, tol):
    """A small job is swept by the NumPy reference without starting Taichi: the same heights
    as the kernels (bull-nose: both solve the torus contact to their own tolerance), the
    same rapid collisions, and the same provenance except where the two moves named leave
    the same height to rounding (each move's envelope there, from the reference's closed
    form; or the stock's top where one of them cut nothing by a few ulps)."""

    import sim.simulation as S
    from kernels.reference import segment_envelope
    prog = parse_string(PROG)
    cutter = parse_tool_spec(spec)
    runs = {}
    for engine, limit in (("numpy", S.NUMPY_SWEEP_NODES), ("taichi", 0)):
        monkeypatch.setattr(S, "NUMPY_SWEEP_NODES", limit)
        st = _stock()
        res = simulate(prog.moves, cutter, st, progress=False)
        assert res.engine == engine
        runs[engine] = (st, res)
    (sn, rn), (sk, rk) = runs["numpy"], runs["taichi"]
    assert np.abs(sn.z - sk.z).max() <= tol
    assert [c["line"] for c in rn.collisions] == [c["line"] for c in rk.collisions] == [10, 11]
    assert np.allclose([c["depth_mm"] for c in rn.collisions],
                       [c["depth_mm"] for c in rk.collisions], rtol=0, atol=tol)
    # where the two name other moves, both moves reach the node's height
    plan = S.plan_segments(prog.moves, cutter, 0.0)
    jj, ii = np.nonzero(sn.move != sk.move)
    assert jj.size < 0.02 * sn.z.size
    for j, i in zip(jj[:200], ii[:200]):
        x, y = sn.x0 + i * sn.dx, sn.y0 + j * sn.dx
        for m in (sn.move[j, i], sk.move[j, i]):
            if m < 0:       # not cut by the one: the other's cut is the stock's top, 0
                assert abs(sn.z[j, i]) <= max(tol, 1e-9) and abs(sk.z[j, i]) <= max(tol, 1e-9)
                continue
            segs = plan.segs[plan.sel][plan.seg_move[plan.sel] == m]
            e = min(float(segment_envelope(np.array(x), np.array(y), a, b, cutter.radius,
                                           cutter.corner)) for a, b in segs)
            assert abs(max(e, sn.bottom) - sn.z[j, i]) <= max(tol, 1e-9)
