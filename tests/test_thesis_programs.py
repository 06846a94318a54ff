"""The three thesis SURFCAM programs simulate with a 5 mm ball; moves, path length and
machining time appear in the report (issue 5)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from sim.cli import main

THESIS = Path(__file__).resolve().parents[2] / "shared" / "data" / "gcode" / "thesis"
PROGRAMS = sorted(THESIS.glob("*.nc"))


@pytest.mark.skipif(not PROGRAMS, reason="thesis programs not available")
@pytest.mark.parametrize("prog", PROGRAMS, ids=lambda p: p.stem)
def test_thesis_program_simulates(prog, tmp_path):
    out = tmp_path / "out"
    rc = main(["simulate", str(prog), "--tool", "ball:d=5", "--resolution", "0.2",
               "--out", str(out), "--no-images", "--no-render",
               "--mesh", "none"])
    assert rc == 0
    rep = json.loads((out / "report.json").read_text())
    mv = rep["moves"]
    assert mv["total"] > 100 and mv["linear"] > 100 and mv["rapid"] >= 2
    assert mv["total"] == mv["rapid"] + mv["linear"] + mv["arc"]
    assert rep["path_length_mm"]["feed"] > 100 and rep["path_length_mm"]["rapid"] > 10
    assert rep["machining_time_s"] > 1
    assert (out / "heightmap.npz").exists()
    assert set(rep["timing_s"]) >= {"parse", "sweep", "analysis", "output", "total"}
