"""The demo's finishing program (planned once, frozen in tests/data/demo_finish.nc: cubic-Bezier
die, ball d=5, tolerance 0.02 mm, scallop 0.06 mm, passes across the die axis) checked at four
grids: the largest scallop along the normal is the same at every grid (within 3 µm), it agrees
with a brute-force march against the program's swept ball and shank (tests/_march.py, no
dexelmill code) within 2 µm, and so does the deepest gouge (its ray over the footprint only);
the check at the planned limits passes at every grid (a finer grid once turned it into a false
alarm 26 times too large)."""
from __future__ import annotations

from pathlib import Path

import pytest

from _march import read_moves, thickness
from test_rim_gouge import in_footprint
from sim.pipeline import run_full
from sim.testing import check_limits

ROOT = Path(__file__).resolve().parents[1]
PROGRAM = ROOT / "tests" / "data" / "demo_finish.nc"
DESIGN = ROOT / "data" / "designs" / "cubic_bezier_die.json"
GRIDS = (0.05, 0.03, 0.02, 0.01)
R = 2.5


@pytest.fixture(scope="module")
def reports():
    out = {}
    for g in GRIDS:
        res = run_full(str(PROGRAM), str(DESIGN), "ball:d=5", "auto", None, resolution=g,
                       images=False, render=False, mesh=None)
        out[g] = res.report
    return out


@pytest.fixture(scope="module")
def moves():
    return read_moves(PROGRAM.read_text(), skip_leading=True)


def test_scallop_max_same_at_every_grid(reports):
    vals = {g: r["scallop_mm"]["max"] for g, r in reports.items()}
    assert max(vals.values()) - min(vals.values()) < 3e-3, vals
    for g, r in reports.items():
        assert check_limits(r, max_scallop=0.06, max_gouge=0.02) == [], (g, r["scallop_mm"])


@pytest.mark.parametrize("g", GRIDS)
def test_scallop_max_matches_brute_force(reports, moves, g):
    at = reports[g]["scallop_mm"]["max_at"]
    ref = thickness([at["x"], at["y"], at["z"]], at["normal"], moves, R)
    assert abs(ref - reports[g]["scallop_mm"]["max"]) < 2e-3, (ref, at)
    assert reports[g]["scallop_mm"]["max_lines"]


@pytest.mark.parametrize("g", GRIDS)
def test_gouge_matches_brute_force(reports, moves, g):
    w = reports[g]["gouge"]["worst"]
    assert w is not None and w["line"] is not None
    # the ray over the footprint only (the clipping rule, sim/analysis/inpart.py)
    ref = thickness([w["x"], w["y"], w["z"]], w["normal"], moves, R, gouge=True,
                    inside=in_footprint)
    assert abs(ref - w["depth_mm"]) < 2e-3, (ref, w)
