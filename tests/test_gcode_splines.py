"""G5 / G5.1 / G5.2-G5.3 splines (sim.gcode.splines): the straight feeds LinuxCNC 2.9's
preview emits, row for row against ``lcnc_moves.sh`` (skipped without the reference), and
the geometry checked on its own where the reference is absent."""
from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim.gcode import GcodeError, parse_string
from sim.gcode.splines import knot_vector, nurbs_points
from test_gcode_conformance import compare, needs_ref, our_rows, row_mismatch
from test_gcode_dialect import reference, same_as_linuxcnc


def P(text, **kw):
    return parse_string(text, "t.ngc", **kw)


# ------------------------------------------------------------------ without the reference
def test_quadratic_spline_is_the_bezier_in_45_feeds():
    prog = P("G21 G0 X0 Y0 Z1\nG1 F100 Z0\nG5.1 X10 Y0 I5 J5\nM2")
    m = prog.moves[2:]
    assert len(m) == 45 and set(m["line"].tolist()) == {3} and set(m["feed"]) == {100.0}
    for k, (x, y, z) in enumerate(m["end"][:-1]):
        u = (k + 1) / 45
        bx = 2 * u * (1 - u) * 5 + u * u * 10
        by = 2 * u * (1 - u) * 5
        assert x == pytest.approx(bx, abs=1e-9) and y == pytest.approx(by, abs=1e-9) and z == 0
    assert tuple(m["end"][-1]) == (10, 0, 0)


def test_cubic_spline_continues_with_the_last_pq():
    """G5 without I/J takes the previous G5's -P/-Q as its first control offset."""
    a = P("G0 X0 Y0\nG5 X10 Y0 I2 J5 P-2 Q5 F100\nG5 X20 Y0 P-2 Q-5\nM2").moves
    b = P("G0 X0 Y0\nG5 X10 Y0 I2 J5 P-2 Q5 F100\nG5 X20 Y0 I2 J-5 P-2 Q-5\nM2").moves
    assert len(a) == 1 + 2 * 60 and (a["end"] == b["end"]).all()


def test_nurbs_knots_and_end_point():
    assert knot_vector(4, 3) == [0, 0, 0, 1, 2, 3, 3, 3]
    pts = [(0, 0, 1), (1, 1, 2), (2, 0, 1), (3, 1, 1)]
    out = nurbs_points(pts, 3)
    assert len(out) == 60 and out[-1] == (3, 1)


def test_spline_keeps_the_motion_mode_and_g5_3_ends_nurbs():
    prog = P("G0 X0 Y0\nG0 X1\nG5.1 X5 Y0 I1 J2 F100\nX7 Y3\nM2")
    assert prog.moves["kind"][-1] == 0            # G0 again: G5.1 is not modal
    with pytest.raises(GcodeError, match="without a G code"):
        P("G0 X0 Y0\nG5.2 X1 Y1 P1 F100\nX2 Y0 P1\nX3 Y1 P1\nG5.3\nX5 Y5\nM2")


@pytest.mark.parametrize("text,msg,line", [
    ("G0 X0 Y0\nG5.1 X1 Y1 F100 I1\nM2", "both I and J with G5.1", 2),
    ("G0 X0 Y0\nG5 X1 Y1 F100 I1 J1 P1\nM2", "both P and Q with G5", 2),
    ("G0 X0 Y0\nG18 G5.1 X1 Y1 F100 I1 J1\nM2", "XY plane", 2),
    ("G0 X0 Y0\nG5.1 X1 Y1 Z1 F100 I1 J1\nM2", "motion in Z", 2),
    ("G0 X0 Y0\nG5.3\nM2", "without G5.2 first", 2),
    ("G0 X0 Y0\nG5.2 X1 Y1 F100 P1 L5\nX2 Y2 P1\nG5.3\nM2", "order L = 5", 4),
    ("G0 X0 Y0\nG5.2 X1 Y1 F100 P1\nX2 Y2\nM2", "positive weight", 3),
    ("G0 X0 Y0\nG41 D0 G1 X1 F100\nG5.1 X2 Y2 I1 J1\nM2", "cutter radius", 3),
])
def test_spline_errors(text, msg, line):
    with pytest.raises(GcodeError, match=msg) as exc:
        P(text)
    assert exc.value.line == line


# ------------------------------------------------------------------ against LinuxCNC
PROGRAMS = {
    "g5_1": "G21 G17 G90\nG0 X0 Y0 Z1\nG1 Z0 F100\nG5.1 X10 Y0 I5 J5\nG5.1 X20 Y10 I0 J5\n"
            "G91 G5.1 X-5 Y5 I-2 J0\nG90\nX3 Y3\nM2\n",
    "g5": "G21 G17 G90\nG0 X0 Y0 Z1\nG1 Z0 F100\nG5 X10 Y0 I2 J5 P-2 Q5\nG5 X20 Y0 P-2 Q-5\n"
          "G5 X30 Y5 I1 J1 P0 Q3\nM2\n",
    "g5_inch_offsets": "G20 G0 X0 Y0 Z0.5\nG92 X1 Y1\nG1 F10 X2\nG5 X3 Y2 I0.5 J0.5 P0.5 "
                       "Q-0.5\nG5 X4 Y1 P1 Q1\nG91 G5 X1 Y1 P0 Q1\nG90 G55 G5.1 X0 Y0 I1 J1\n"
                       "M2\n",
    "g5_2_orders": "G21 G0 X0 Y0 Z1\nG1 Z0 F100\nG5.2 P1 X0 Y1 L3\nX2 Y3 P1\nX5 Y3 P2\n"
                   "X7 Y1 P1\nG5.3\nG1 X0 Y0\nG5.2 X1 Y1 P1 L4\nX3 Y-1 P0.5\nX4 Y2 P1\n"
                   "X6 Y0 P3\nX8 Y1 P1\nG5.3\nM2\n",
    "g5_2_first_weight": "G0 X0 Y0\nG5.2 P2 F100\nX1 Y1 P1 L4\nX2 Y0 P3\nX3 Y1 P1\nX4 Y0 P1\n"
                         "X5 Y2 P0.5\nG5.3\nM2\n",
    "g5_2_incremental": "G0 X0 Y0\nG91 G5.2 X1 Y1 F100 P1\nX2 Y0 P1\nX3 Y1 P1\nG5.3\nG90 M2\n",
    "g5_2_repeated_point": "G0 X0 Y0\nG5.2 X1 Y1 F100 P1\nX2 Y0 P1\nX3 Y1 P1\nX4 Y1 P1\n"
                           "X5 Y-1 P1\nX5 Y-1 P1\nX8 Y1 P2\nG5.3\nM2\n",
    "g5_3_with_axis_words": "G0 X0 Y0\nG5.2 X1 Y1 F100 P1\nX2 Y2 P1\nG5.3 X3 Y3 P1\nM2\n",
    "g93_stale_rate": "G0 X0 Y0\nG93 G1 X1 F2\nG5.1 X5 Y0 I1 J2 F3\nG5.2 X6 Y1 P1 F4\n"
                      "X7 Y0 P1\nX8 Y1 P1\nG5.3\nM2\n",
    "after_cycle": "G0 X0 Y0\nG81 X1 Y1 Z-1 R1 F100\nG5.1 X2 Y2 I1 J1\nX3 Y3\nM2\n",
    "err_g5_3_first": "G0 X0 Y0\nG5.3\nM2\n",
    "err_between": "G0 X0 Y0\nG5.2 X1 Y1 F100 P1\nX2 Y2 P1\nG5.3 G1 X3\nM2\n",
    "err_zero_feed": "G0 X0 Y0\nG1 X1 F2\nG5.1 X6 Y1 I1 J1 F0\nM2\n",
    "err_nurbs_zero_feed": "G0 X0 Y0\nG1 X1 F2\nG5.2 X6 Y1 P1 F0\nX7 Y0 P1\nX8 Y1 P1\n"
                           "G5.3\nM2\n",
    "err_comp": "G0 X0 Y0\nG41 D0 G1 X1 F100\nG5.1 X2 Y2 I1 J1\nM2\n",
    "err_x_only": "G0 X0 Y0\nG5.2 X1 F100 P1\nM2\n",
    "err_k_word": "G0 X0 Y0\nG5.1 X1 Y1 F100 I1 J1 K1\nM2\n",
}


@needs_ref
@pytest.mark.parametrize("name", sorted(PROGRAMS))
def test_spline_program_matches_linuxcnc(name, tmp_path):
    prog = same_as_linuxcnc(tmp_path, PROGRAMS[name])
    assert (prog is None) == name.startswith("err_"), "LinuxCNC accepts/rejects unexpectedly"


@needs_ref
@pytest.mark.parametrize("text,z", [
    ("G21 G10 L2 P2 Z5\nG0 X0 Y0 Z1\nG55 G5.1 X1 Y1 I1 J0 F100\nM2\n", -4.0),
    ("G21 G0 X0 Y0 Z1\nG17 G2 X0 Y0 I1 J0 Z3 F100\nG5.1 X1 Y1 I1 J0 F100\nM2\n", 3.0),
])
def test_spline_z_is_the_true_one(text, z, tmp_path):
    """Deliberate difference: LinuxCNC's preview puts the spline at the Z of its last
    straight move (1 here, in the old coordinates); dexelmill keeps the true Z."""
    p, (ref, err) = reference(tmp_path, text)
    assert err is None
    ours = our_rows(parse_string(text, str(p)).moves)
    assert len(ours) == len(ref)
    n = len(ref) - 45
    assert not compare(ours[:n], ref[:n])
    for a, b in zip(ours[n:], ref[n:]):
        assert b[2][2] == pytest.approx(1.0) and a[2][2] == pytest.approx(z)
        a[2][2] = b[2][2]
        assert row_mismatch(a, b) is None


coord = st.integers(-50, 50).map(lambda v: f"{v / 7:.4f}")
weight = st.integers(1, 40).map(lambda v: f"{v / 10:g}")


@st.composite
def spline_block(draw):
    kind = draw(st.sampled_from(["G5.1", "G5", "G5.2"]))
    x, y, i, j, p, q = (draw(coord) for _ in range(6))
    if kind == "G5.1":
        return [f"G5.1 X{x} Y{y} I{i} J{j}"]
    if kind == "G5":
        return [f"G5 X{x} Y{y} I{i} J{j} P{p} Q{q}"]
    n = draw(st.integers(2, 7))
    order = draw(st.integers(3, min(n + 1, 5)))
    lines = [f"G5.2 X{x} Y{y} P{draw(weight)} L{order}"]
    lines += [f"X{draw(coord)} Y{draw(coord)} P{draw(weight)}" for _ in range(n - 1)]
    return lines + ["G5.3"]


@needs_ref
@settings(max_examples=10, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.lists(spline_block(), min_size=1, max_size=4), st.booleans())
def test_random_splines_match_linuxcnc(tmp_path_factory, blocks, inch):
    text = ["G20" if inch else "G21", "G0 X1 Y2 Z0.5", "G1 F33"]
    text += [ln for b in blocks for ln in b]
    same_as_linuxcnc(tmp_path_factory.mktemp("spl"), "\n".join(text + ["M2"]) + "\n")
