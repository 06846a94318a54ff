"""The Python API (``import sim``): cheap to import, value objects, same results as the CLI."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from _cases import flat_design, flat_passes, raster_program
from cam.design.design_io import save_design

import sim
from sim.cli import main


def test_import_is_cheap():
    code = ("import sys, sim; heavy = [m for m in ('numpy', 'taichi', 'open3d', 'matplotlib', "
            "'scipy') if m in sys.modules]; print(','.join(heavy))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_api_surface():
    for name in ("simulate", "check", "load_design", "plan"):
        fn = getattr(sim, name)
        assert callable(fn) and fn.__doc__, name
    for cls in (sim.SimulationResult, sim.CheckResult, sim.PlanResult):
        assert dataclasses.is_dataclass(cls)
    import importlib
    importlib.import_module("sim.simulation")  # the driver module does not shadow the API
    assert sim.simulate is sim.api.simulate


@pytest.fixture(scope="module")
def job(tmp_path_factory):
    d = tmp_path_factory.mktemp("api")
    design = d / "flat.json"
    save_design(flat_design(0, 6, 0, 8), design)
    text, _ = raster_program(flat_passes(-1.0, 9.0, 0.8))
    prog = d / "prog.nc"
    prog.write_text(text)
    return d, design, prog


OPTS = dict(resolution=0.05, render=False, mesh=None, images=False)


def test_simulate_and_check_match_cli(job, capsys):
    d, design, prog = job
    res = sim.simulate(str(prog), "ball:d=5", design=str(design), **OPTS)
    assert isinstance(res, sim.SimulationResult)
    assert res.stock.z.shape == (res.report["grid"]["ny"], res.report["grid"]["nx"])
    assert res.scallop_max == res.report["scallop_mm"]["max"] and res.scallop_max > 0
    assert res.files == {}
    chk = sim.check(str(prog), str(design), "ball:d=5", max_scallop=0.2, **OPTS)
    assert isinstance(chk, sim.CheckResult) and chk.ok and chk.violations == []
    bad = sim.check(str(prog), str(design), "ball:d=5", max_scallop=1e-4, **OPTS)
    assert not bad.ok and [v.what for v in bad.violations] == ["scallop"]
    rc = main(["check", str(prog), "--design", str(design), "--tool", "ball:d=5",
               "--resolution", "0.05", "--out", str(d / "cli"), "--no-render", "--mesh",
               "none", "--no-images", "--max-scallop", "0.2"])
    assert rc == 0
    assert capsys.readouterr().out == f"OK: {chk.summary}\n"
    cli = json.loads((d / "cli" / "report.json").read_text())
    for key in ("grid", "moves", "path_length_mm", "scallop_mm", "deviation_mm", "gouge"):
        assert cli[key] == res.report[key], key
    z = np.load(d / "cli" / "heightmap.npz")["z"]
    assert np.array_equal(z, res.stock.z)


def test_plan_matches_cli(tmp_path, capsys):
    from pathlib import Path
    die = Path(__file__).resolve().parents[1] / "data" / "designs" / "case_study_corrected.json"
    design = sim.load_design(die)
    res = sim.plan(design, "ball:d=5", 0.05, 0.15, out=tmp_path / "api.nc",
                   stats=tmp_path / "api.json")
    assert isinstance(res, sim.PlanResult)
    assert res.stats["passes"] == len(res.toolpath.passes) > 0
    assert (tmp_path / "api.nc").read_text() == res.gcode
    assert main(["plan", str(die), "--tool", "ball:d=5", "--tolerance", "0.05", "--scallop",
                 "0.15", "--out", str(tmp_path / "cli.nc"),
                 "--stats", str(tmp_path / "cli.json")]) == 0
    capsys.readouterr()
    assert (tmp_path / "cli.nc").read_text() == res.gcode
    a = json.loads((tmp_path / "api.json").read_text())
    c = json.loads((tmp_path / "cli.json").read_text())
    assert a == c
