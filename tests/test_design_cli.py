"""``dexelmill design``: bad files exit 2 with one clear line; the report and the mesh."""
import json
import subprocess
import sys

import numpy as np
import pytest

from cam.design.design_io import DesignError, load_design, save_design
from conftest import ROOT
from sim.cli import main

DESIGNS = ROOT / "data" / "designs"
GOOD = {"name": "t", "patches": [{"degree": [1, 2],
                                  "points": [[[0, 0, 0], [0, 1, 1], [0, 2, 0]],
                                             [[1, 0, 0], [1, 1, 1], [1, 2, 0]]]}]}


def variant(**changes):
    doc = json.loads(json.dumps(GOOD))
    p = doc["patches"][0]
    for k, v in changes.items():
        if k == "top":
            doc.update(v)
        elif v is None:
            p.pop(k, None)
        else:
            p[k] = v
    return doc


BAD = [
    ("ragged", variant(points=[[[0, 0, 0], [0, 1, 1], [0, 2, 0]], [[1, 0, 0], [1, 1, 1]]]),
     ["patch 0", "points[1]", "ragged"]),
    ("degree", variant(degree=[2, 2]), ["patch 0", "degree [2, 2]", "2 x 3"]),
    ("nan", '{"patches":[{"points":[[[0,0,0],[0,1,NaN]],[[1,0,0],[1,1,1]]]}]}', ["patch 0", "points[0][1]", "NaN"]),
    ("inf", '{"patches":[{"points":[[[0,0,0],[0,1,1]],[[1,0,Infinity],[1,1,1]]]}]}', ["points[1][0]", "inf"]),
    ("string", variant(points=[[[0, 0, 0], [0, 1, "1"], [0, 2, 0]], [[1, 0, 0], [1, 1, 1], [1, 2, 0]]]),
     ["points[0][1]", "not a number"]),
    ("bool", variant(points=[[[0, 0, 0], [0, 1, True], [0, 2, 0]], [[1, 0, 0], [1, 1, 1], [1, 2, 0]]]),
     ["points[0][1]", "not a number"]),
    ("two coords", variant(points=[[[0, 0], [0, 1, 1], [0, 2, 0]], [[1, 0, 0], [1, 1, 1], [1, 2, 0]]]),
     ["points[0][0]", "[x, y, z]"]),
    ("weight zero", variant(weights=[[1, 1, 1], [1, 0, 1]]), ["patch 0", "weights[1][1]", "> 0"]),
    ("weight negative", variant(weights=[[1, 1, 1], [1, -2, 1]]), ["weights[1][1]"]),
    ("weights shape", variant(weights=[[1, 1], [1, 1]]), ["weights[0]"]),
    ("one row", variant(degree=None, points=[[[0, 0, 0], [0, 1, 1]]]), ["at least 2 x 2"]),
    ("no patches", {"name": "x", "patches": []}, ["patches"]),
    ("not object", [1, 2], ["JSON object"]),
    ("units", variant(top={"units": "furlong"}), ["units"]),
    ("syntax", '{"patches": [\n  {"points": [[[0,0,0],]]}\n]}', [":2:"]),
]


@pytest.mark.parametrize("label,doc,expect", BAD, ids=[b[0] for b in BAD])
def test_bad_design_exit_2_one_line(tmp_path, capsys, label, doc, expect):
    f = tmp_path / "bad.json"
    f.write_text(doc if isinstance(doc, str) else json.dumps(doc))
    assert main(["design", str(f)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert err[0].startswith(str(f)), err[0]
    for e in expect:
        assert e in err[0], (e, err[0])
    with pytest.raises(DesignError):
        load_design(f)


def test_missing_file_exit_2(tmp_path, capsys):
    assert main(["design", str(tmp_path / "nope.json")]) == 2
    assert "no such design file" in capsys.readouterr().err


def test_second_patch_named(tmp_path, capsys):
    doc = variant()
    bad = json.loads(json.dumps(doc["patches"][0]))
    bad["points"][1][2][0] = None
    doc["patches"].append(bad)
    f = tmp_path / "two.json"
    f.write_text(json.dumps(doc))
    assert main(["design", str(f)]) == 2
    assert "patch 1: points[1][2]: coordinate 0" in capsys.readouterr().err


def test_json_report_corrected_case_study(capsys):
    assert main(["design", str(DESIGNS / "case_study_corrected.json"), "--json", "--grid", "49"]) == 0
    r = json.loads(capsys.readouterr().out)
    for k in ("patches", "bounds", "min_radius_of_curvature_mm", "min_concave_radius_mm", "height_field",
              "degenerate_points", "area_fractions", "convex", "concave", "saddle"):
        assert k in r, k
    assert r["patches"] == 1 and r["degrees"] == [[3, 3]]
    assert np.allclose(r["bounds"], [[0, 0, 0], [27.5, 13, 15]], atol=1e-9)
    assert r["min_radius_of_curvature_mm"] == pytest.approx(7.5, abs=1e-6)
    assert r["height_field"] is True and r["degenerate_points"] == []
    assert sum(r["area_fractions"].values()) == pytest.approx(1.0)


def test_text_report_printed_case_study_and_mesh(tmp_path):
    import trimesh

    out = tmp_path / "m.stl"
    p = subprocess.run([sys.executable, "-m", "sim.cli", "design", str(DESIGNS / "case_study_printed.json"),
                        "--mesh", str(out), "--chord-tol", "0.02", "--grid", "33"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert p.returncode == 0, p.stderr
    assert "degenerate points (zero normal): 1" in p.stdout and "(27.5, 6.5, 0)" in p.stdout
    assert "chord tolerance 0.02 mm" in p.stdout
    m = trimesh.load(out)
    assert len(m.faces) > 100
    assert np.allclose(m.bounds, [[0, 0, 0], [27.5, 13, 15]], atol=0.02)
    assert not list(tmp_path.glob(".*part*"))  # written atomically, no leftovers


def test_save_load_roundtrip(tmp_path):
    d = load_design(DESIGNS / "compound_crhs_die.json")
    save_design(d, tmp_path / "c.json")
    e = load_design(tmp_path / "c.json")
    assert e.name == d.name and len(e.patches) == len(d.patches)
    for a, b in zip(d.patches, e.patches):
        assert np.array_equal(a.points, b.points) and np.array_equal(a.weights, b.weights)
