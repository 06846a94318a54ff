"""``dexelmill check`` exit codes 0 / 1 / 2, and a rapid through the stock (issue 5)."""
from __future__ import annotations

import json
import re

import pytest

from _cases import flat_design, flat_passes, raster_program
from cam.design.design_io import save_design
from sim.cli import main


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    d = tmp_path_factory.mktemp("check")
    design = d / "flat.json"
    save_design(flat_design(0, 6, 0, 8), design)
    passes = flat_passes(-1.0, 9.0, 0.8)
    k = len(passes) // 2
    extra = {k: ["G1 X2", "G1 Z-0.03", "G1 X3", "G1 Z0", "G1 X9"]}
    text, first = raster_program(passes, extra=extra)
    prog = d / "prog.nc"
    prog.write_text(text)
    return d, design, prog, first[k] + 2


def _check(job, *limits, capsys=None):
    d, design, prog, _ = job
    return main(["check", str(prog), "--design", str(design), "--tool", "ball:d=5",
                 "--resolution", "0.05", "--out", str(d / "out"), "--no-render", "--mesh",
                 "none", *limits])


def test_check_ok(job, capsys):
    assert _check(job, "--max-scallop", "0.2", "--max-gouge", "0.05") == 0
    assert capsys.readouterr().out.startswith("OK")


def test_check_exceeded_names_lines(job, capsys):
    _, _, _, gouge_line = job
    rc = _check(job, "--max-scallop", "0.01", "--max-gouge", "0.01", "--max-excess", "0.5")
    out = capsys.readouterr().out
    assert rc == 1
    assert "max scallop" in out and "max gouge" in out
    assert re.search(rf"max gouge .* line\(s\) [0-9, ]*\b{gouge_line}\b", out), out
    assert "exceeds the limit 0.0100 mm by" in out


def test_check_bad_input(job, capsys, tmp_path):
    d, design, prog, _ = job
    assert main(["check", str(tmp_path / "missing.nc"), "--design", str(design),
                 "--tool", "ball:d=5", "--max-scallop", "0.1"]) == 2
    assert main(["check", str(prog), "--design", str(design), "--tool", "ball:d=-5",
                 "--max-scallop", "0.1"]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    assert main(["check", str(prog), "--design", str(bad), "--tool", "ball:d=5",
                 "--max-scallop", "0.1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") >= 3


def test_rapid_through_stock_reported(tmp_path):
    prog = tmp_path / "rapid.nc"
    prog.write_text("G21 G90\nG0 Z5\nG0 X-5 Y5\nG0 Z-1\nG0 X15\nG0 Z5\nM2\n")
    out = tmp_path / "out"
    rc = main(["simulate", str(prog), "--tool", "flat:d=4", "--stock", "0,0,-5:10,10,0",
               "--resolution", "0.1", "--out", str(out), "--no-render", "--mesh", "none"])
    assert rc == 0
    rep = json.loads((out / "report.json").read_text())
    col = rep["rapid_collisions"]
    assert col and any(c.get("line") == 5 for c in col)


def test_initial_heightmap_continues(tmp_path):
    """--initial: a finishing run continues from an earlier run's heightmap.npz."""
    import numpy as np
    rough = tmp_path / "rough.nc"
    rough.write_text("G21 G90\nG0 Z5\nG0 X-3 Y2\nG1 Z-1 F500\nG1 X13\nG0 Z5\nM2\n")
    finish = tmp_path / "finish.nc"
    finish.write_text("G21 G90\nG0 Z5\nG0 X-3 Y8\nG1 Z-2 F500\nG1 X13\nG0 Z5\nM2\n")
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["simulate", str(rough), "--tool", "flat:d=4", "--stock", "0,0,-5:10,10,0",
                 "--resolution", "0.1", "--out", str(a), "--no-render", "--mesh", "none"]) == 0
    assert main(["simulate", str(finish), "--tool", "flat:d=4", "--initial",
                 str(a / "heightmap.npz"), "--out", str(b), "--no-render", "--mesh", "none"]) == 0
    za = np.load(a / "heightmap.npz")
    zb = np.load(b / "heightmap.npz")
    assert zb["z"].shape == za["z"].shape and float(zb["dx"]) == float(za["dx"])
    j_r, j_f = int(round(2 / 0.1)), int(round(8 / 0.1))
    assert np.allclose(zb["z"][j_r, 10:90], -1.0) and np.allclose(zb["z"][j_f, 10:90], -2.0)
    # provenance refers to this run's moves only: the rough cut is unattributed here
    assert (zb["move"][j_r, 10:90] == -1).all() and (zb["move"][j_f, 10:90] >= 0).all()


def test_assert_within_limits(job):
    from sim.testing import assert_within_limits
    _, design, prog, gouge_line = job
    rep = assert_within_limits(prog, design, "ball:d=5", max_scallop=0.2, max_gouge=0.05,
                               resolution=0.05)
    assert rep["gouge"]["worst"]["depth_mm"] == pytest.approx(0.03, abs=2e-3)
    with pytest.raises(AssertionError, match=rf"max gouge .*line\(s\) [0-9, ]*{gouge_line}"):
        assert_within_limits(prog, design, "ball:d=5", max_gouge=0.01, resolution=0.05)
