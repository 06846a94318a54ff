"""The deepest gouge of the demo's finishing program (tests/data/demo_finish.nc) on the
cubic-Bezier die lies on the cavity's near-vertical wall just below its rim, where the ray along
-n leaves the footprint within a few micrometres (the wall is z^2 / 2R inside the rim at depth
z).  References, no dexelmill code: the die in closed form (circle sections y^2 + z^2 = R(x)^2,
z <= 0, with x = 13 u and R(u) the cubic Bernstein sum of the design file's radii), and the
brute-force march of tests/_march.py with the ray over that footprint only (0 <= x <= 13,
|y| <= R(x)).

The reference maximum (1.038, 27.361, -0.416) was found by a brute-force scan of the rim band
(x every 0.05 mm, z every 0.01 mm down to -0.8 mm, both sides; then every 0.002 mm around the
three best places; the ray's depth as the union of its intervals in every swept ball, clipped
at the closed-form footprint): 0.00306 mm.  The march recomputes it here."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from _march import read_moves, thickness
from sim.pipeline import run_full

ROOT = Path(__file__).resolve().parents[1]
PROGRAM = ROOT / "tests" / "data" / "demo_finish.nc"
DIE = ROOT / "data" / "designs" / "cubic_bezier_die.json"
R_BALL = 2.5
# the brute-force scan's deepest place (module doc): x and z on the die, y > 0
REF_XZ = (1.038, -0.416)


def _radii():
    pts = json.loads(DIE.read_text())["patches"][0]["points"]
    x = np.array([row[0][0] for row in pts])
    r = np.array([row[0][1] for row in pts])
    assert np.allclose(x, np.linspace(0, 13, 4))      # x = 13 u
    return r


RADII = _radii()


def radius(x):
    """R(x) and dR/dx of the die's profile (cubic Bernstein in u = x / 13)."""
    u = np.asarray(x, float) / 13.0
    B = np.array([(1 - u) ** 3, 3 * u * (1 - u) ** 2, 3 * u ** 2 * (1 - u), u ** 3])
    dB = np.array([-3 * (1 - u) ** 2, 3 * (1 - u) ** 2 - 6 * u * (1 - u),
                   6 * u * (1 - u) - 3 * u ** 2, 3 * u ** 2])
    return float(RADII @ B), float(RADII @ dB) / 13.0


def die_point(x, z, side=1.0):
    """The die's point at (x, z) on the side sign(y) = side, and its unit normal (tool side)."""
    r, dr = radius(x)
    y = side * np.sqrt(r * r - z * z)
    g = np.array([-r * dr, y, z])                 # grad (y^2 + z^2 - R(x)^2) / 2
    return np.array([x, y, z]), -g / np.linalg.norm(g)


def in_footprint(q):
    return 0.0 <= q[0] <= 13.0 and abs(q[1]) <= radius(q[0])[0]


@pytest.fixture(scope="module")
def report():
    return run_full(str(PROGRAM), str(DIE), "ball:d=5", "auto", None, resolution=0.1,
                    images=False, render=False, mesh=None).report


@pytest.fixture(scope="module")
def moves():
    return read_moves(PROGRAM.read_text(), skip_leading=True)


def test_worst_gouge_is_the_march_over_the_footprint_at_its_point(report, moves):
    w = report["gouge"]["worst"]
    p, n = np.array([w["x"], w["y"], w["z"]]), np.array(w["normal"])
    # the design point is on the die and its normal is the die's
    r, _ = radius(p[0])
    assert abs(np.hypot(p[1], p[2]) - r) < 1e-7, w
    q, nq = die_point(p[0], p[2], np.sign(p[1]))
    assert np.allclose(n, nq, atol=1e-6), (n, nq)
    ref = thickness(p, n, moves, R_BALL, gouge=True, inside=in_footprint)
    assert abs(ref - w["depth_mm"]) < 5e-4, (ref, w)


def test_worst_gouge_reaches_the_brute_force_maximum(report, moves):
    p, n = die_point(*REF_XZ)
    ref = thickness(p, n, moves, R_BALL, gouge=True, inside=in_footprint)
    assert 0.0029 < ref < 0.0032, ref                     # the scan's 0.00306 mm
    assert report["gouge"]["worst"]["depth_mm"] > ref - 5e-4, (ref, report["gouge"]["worst"])
    assert report["normal_deviation_mm"]["max_gouge"] > ref - 5e-4
