"""A real public STEP file (data/designs/SOURCES.md: CadQuery's red_cube_blue_cylinder.step,
Apache-2.0): two solids written in metres. Its +Z skin is the cube's top [-10, 0] x [0, 10]
and the cylinder's top disc (centre (10, 5), radius 5), both at z = 10 mm: bounds, area
(100 + 25 pi mm^2) and heights against those closed forms."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("OCP", reason="needs the dexelmill[cad] extra (cadquery-ocp-novtk)")

from cam.design.design_io import load_design  # noqa: E402

STEP = Path(__file__).resolve().parents[1] / "data" / "designs" / "red_cube_blue_cylinder.step"


def test_public_step_file_reports_sensibly():
    d = load_design(STEP)
    assert d.info["file_units"] == "m" and d.info["face_count"] == 9
    assert np.allclose(d.bounds, [[-10, 0, 10], [15, 10, 10]], atol=1e-9, rtol=0)
    assert abs(d.area - (100 + 25 * math.pi)) <= 1e-6 * d.area
    rng = np.random.default_rng(5)
    x, y = rng.uniform(-12, 17, 4000), rng.uniform(-2, 12, 4000)
    q = d.height_field().query(x, y)
    cube = (x > -10) & (x < 0) & (y > 0) & (y < 10)
    disc = np.hypot(x - 10, y - 5) < 5
    near = (np.abs(np.hypot(x - 10, y - 5) - 5) < 1e-4) | (np.minimum.reduce(
        [np.abs(x + 10), np.abs(x), np.abs(y), np.abs(y - 10)]) < 1e-9)
    assert np.array_equal(q.inside[~near], (cube | disc)[~near])
    assert np.allclose(q.z[q.inside], 10.0, atol=1e-12, rtol=0)
    assert np.allclose(q.normal[q.inside], [0, 0, 1], atol=1e-12, rtol=0)
