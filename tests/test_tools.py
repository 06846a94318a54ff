import json
import math

import numpy as np
import pytest

from cam.errors import InputError
from cam.tools import (BallCutter, BullCutter, Cutter, FlatCutter, load_tool_table,
                       parse_tool_spec)
from conftest import ROOT


def test_parse_specs():
    b = parse_tool_spec("ball:d=5")
    assert isinstance(b, BallCutter) and b.radius == 2.5 and b.corner == 2.5 and b.diameter == 5
    f = parse_tool_spec("flat:d=6")
    assert isinstance(f, FlatCutter) and f.radius == 3 and f.corner == 0
    t = parse_tool_spec(" BULL : d=10 , r=1 ")
    assert isinstance(t, BullCutter) and t.radius == 5 and t.corner == 1 and t.flat_radius == 4
    assert t.spec == "bull:d=10,r=1" and parse_tool_spec(t.spec) == t
    assert parse_tool_spec("bull:d=10,r=5") == BallCutter(10)
    assert parse_tool_spec("bull:d=10,r=0") == FlatCutter(10)


@pytest.mark.parametrize("spec", ["ball", "ball:", "ball:d=", "cone:d=5", "ball:d=-1",
                                  "bull:d=10", "bull:d=10,r=6", "flat:d=6,r=1",
                                  "ball:d=5,x=3", "ball:d=5,d=6", "ball:d=nan"])
def test_bad_specs(spec):
    with pytest.raises(InputError):
        parse_tool_spec(spec)


def test_profiles():
    R, r = 5.0, 1.0
    t = BullCutter(10, 1)
    rho = np.linspace(0, 5, 101)
    h = t.height(rho)
    exp = np.where(rho <= 4, 0.0, 1 - np.sqrt(np.clip(1 - (rho - 4) ** 2, 0, None)))
    assert np.allclose(h, exp, atol=1e-12)
    assert t.height(5.0001) == math.inf and t.height(5.0) == pytest.approx(1.0)
    b = BallCutter(5)
    assert b.height(0) == 0 and b.height(2.5) == pytest.approx(2.5)
    assert b.height(1.5) == pytest.approx(2.5 - 2.0)
    assert FlatCutter(6).height(2.9) == 0 and FlatCutter(6).height(3.1) == math.inf
    # width is the inverse of height on the profile, the shank radius above it
    for c in (t, b):
        hh = np.linspace(0, c.corner, 7)[1:]
        assert np.allclose(c.height(c.width(hh)), hh, atol=1e-9)
        assert c.width(c.corner + 3) == c.radius
    assert FlatCutter(6).width(0.0) == 3


def test_tables(tmp_path):
    j = load_tool_table(ROOT / "data/tools/sample_tools.json")
    t = load_tool_table(ROOT / "data/tools/sample_tools.tbl")
    assert j == t
    assert j[5] == BallCutter(5) and j[1] == FlatCutter(6) and j[10] == BullCutter(10, 1)
    p = tmp_path / "bad.tbl"
    p.write_text("T1 P1 D6 ;flat\nT2 P2 ;ball\n")
    with pytest.raises(InputError) as e:
        load_tool_table(p)
    assert e.value.line == 2 and "bad.tbl:2" in str(e.value)
    p.write_text("T1 P1 D6 ;bull\n")
    with pytest.raises(InputError, match="corner"):
        load_tool_table(p)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps({"tools": {"1": "ball:d=5", "2": "cone:d=3"}}, indent=1))
    with pytest.raises(InputError) as e:
        load_tool_table(p)
    assert e.value.line == 4 and e.value.file.endswith("bad.json")
    p.write_text("{nope")
    with pytest.raises(InputError):
        load_tool_table(p)
    with pytest.raises(InputError):
        load_tool_table(tmp_path / "missing.json")
