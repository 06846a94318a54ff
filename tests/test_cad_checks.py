"""Check reports on the demo program (tests/data/demo_finish.nc) with the demo's cubic-Bezier
die given as JSON, as STEP written by dexelmill through OCP, as an STL tessellated within
0.001 mm and as DXF 3DFACEs: the STEP report is the JSON one (figures within 1e-6 mm), the
meshes give the same gouge and excess within 2 um plus their chord error."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from _march import read_moves, thickness
from cam.design.design_io import load_design
from sim.pipeline import run_full
from sim.testing import check_limits
from test_rim_gouge import die_point, in_footprint

ROOT = Path(__file__).resolve().parents[1]
DIE = ROOT / "data" / "designs" / "cubic_bezier_die.json"
PROGRAM = ROOT / "tests" / "data" / "demo_finish.nc"


def _run(design):
    return run_full(str(PROGRAM), str(design), "ball:d=5", "auto", None, resolution=0.1,
                    images=False, render=False, mesh=None).report


@pytest.fixture(scope="module")
def json_report():
    return _run(DIE)


def _leaves(d, path=()):
    if isinstance(d, dict):
        for k, v in d.items():
            yield from _leaves(v, path + (k,))
    elif isinstance(d, (list, tuple)):
        for i, v in enumerate(d):
            yield from _leaves(v, path + (i,))
    else:
        yield path, d


def test_die_json_and_step_give_the_same_check_report(tmp_path, json_report):
    """The demo's cubic-Bezier die written to STEP by dexelmill (write_step) and read back:
    same verdicts, same maxima at the same places (STEP stores 15 significant digits, so
    control points move by ~1e-13 mm and figures by ~1e-8 mm)."""
    pytest.importorskip("OCP", reason="needs the dexelmill[cad] extra (cadquery-ocp-novtk)")
    from cam.design.step import write_step

    step = tmp_path / "die.step"
    write_step(load_design(DIE), step)
    reps = [json_report, _run(step)]
    a, b = (dict(_leaves({k: v for k, v in r.items() if k not in ("timing_s", "design", "cpu_s")}))
            for r in reps)
    assert a.keys() == b.keys()
    # the die is mirror-symmetric about y = 0: a maximum found at a tie may come out at either
    # mirror point (and then names the mirror moves)
    mirror = {"y", 1}
    skip = {"line", "lines", "move", "moves", "max_lines", "max_moves", "clamped_nodes"}
    for k in a:
        if any("timing" in str(p) for p in k) or skip & set(map(str, k)):
            continue
        x, y = a[k], b[k]
        if isinstance(x, float) and isinstance(y, float):
            if k[-1] in mirror and any(str(p).endswith("_at") or p == "worst" for p in k):
                x, y = abs(x), abs(y)
            assert abs(x - y) <= 1e-6, (k, x, y)
        else:
            assert x == y, (k, x, y)
    assert sorted(reps[0]["gouge"]["lines"]) == sorted(reps[1]["gouge"]["lines"])
    for lim in ({"max_scallop": 0.06, "max_gouge": 0.02}, {"max_gouge": 0.001}):
        va, vb = (check_limits(r, **lim) for r in reps)
        assert [(v.what, v.limit, sorted(v.lines)) for v in va] == \
            [(v.what, v.limit, sorted(v.lines)) for v in vb]
        assert all(abs(p.value - q.value) <= 1e-6 and abs(abs(p.y) - abs(q.y)) <= 1e-6
                   for p, q in zip(va, vb))


def _mesh_of_die(chord):
    from cam.design.bezier import tessellate
    import trimesh

    V, F, _, measured = tessellate(load_design(DIE), chord)
    m = trimesh.Trimesh(V, F, process=True)
    return np.asarray(m.vertices), np.asarray(m.faces), measured


def _same_within(ref, rep, tol):
    a, b = ref["normal_deviation_mm"], rep["normal_deviation_mm"]
    assert abs(a["max_excess"] - b["max_excess"]) <= tol, (a["max_excess"], b["max_excess"])
    assert abs(ref["gouge"]["worst"]["depth_mm"] - rep["gouge"]["worst"]["depth_mm"]) <= tol
    assert abs(ref["scallop_mm"]["max"] - rep["scallop_mm"]["max"]) <= tol
    wa, wb = ref["gouge"]["worst"], rep["gouge"]["worst"]
    # the same place (the die is mirror-symmetric about y = 0), or a tie: the deepest gouges
    # lie just below the rim where the passes cross it, within about 0.1 um of each
    # other (tests/test_rim_gouge.py): the exact die's depth (the march over its closed-form
    # footprint) at the mesh's place is the mesh's within tol
    if not (abs(wa["x"] - wb["x"]) < 0.1 and abs(abs(wa["y"]) - abs(wb["y"])) < 0.1):
        p, n = die_point(wb["x"], wb["z"], np.sign(wb["y"]))
        d = thickness(p, n, read_moves(PROGRAM.read_text(), skip_leading=True), 2.5,
                      gouge=True, inside=in_footprint)
        assert abs(d - wb["depth_mm"]) <= tol and d <= wa["depth_mm"] + 5e-4, (d, wa, wb)
    for lim in ({"max_scallop": 0.06, "max_gouge": 0.02}, {"max_gouge": 0.001}):
        assert [v.what for v in check_limits(ref, **lim)] == [v.what for v in check_limits(rep, **lim)]


def test_stl_of_the_die_gives_the_same_gouge_and_excess(tmp_path, json_report):
    import trimesh

    V, F, measured = _mesh_of_die(0.001)
    p = tmp_path / "die.stl"
    trimesh.Trimesh(V, F, process=False).export(str(p))
    assert measured <= 0.001
    rep = _run(p)
    _same_within(json_report, rep, 2e-3)


def test_dxf_3dfaces_of_the_die_give_the_same_report_within_the_chord_error(tmp_path, json_report):
    import ezdxf

    chord = 0.01
    V, F, measured = _mesh_of_die(chord)
    doc = ezdxf.new()
    doc.header["$INSUNITS"] = 4
    msp = doc.modelspace()
    for f in F:
        p = [tuple(map(float, V[i])) for i in f]
        msp.add_3dface(p + [p[-1]])
    path = tmp_path / "die.dxf"
    doc.saveas(path)
    d = load_design(path)
    assert d.info["triangles"] == len(F) and d.info["chord_error_mm"] >= 0.5 * measured
    rep = _run(path)
    _same_within(json_report, rep, chord + 1e-3)
