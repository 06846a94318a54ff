"""Unit tests of sim.gcode, one feature at a time, expected moves worked out by hand."""
from __future__ import annotations

import math

import numpy as np
import pytest

from cam.errors import InputError
from sim.gcode import (CCW, CW, LINEAR, MOVE_DTYPE, RAPID, GcodeError, Program, linearize,
                       machining_time, move_counts, parse_file, parse_string, path_lengths)


def P(text, **kw):
    if "M2" not in text and "M30" not in text and "%" not in text:
        text += "\nM2\n"
    return parse_string(text, "t.ngc", **kw)


def ends(prog):
    return [tuple(round(float(v), 9) for v in e) for e in prog.moves["end"] - prog.moves["offset"]]


def rel_center(prog, k):
    return tuple(round(float(v), 9) for v in prog.moves["center"][k] - prog.moves["offset"][k])


# --------------------------------------------------------------------------- API shape
def test_move_dtype_fields():
    names = ["kind", "start", "end", "center", "plane", "turns", "feed", "tool", "line", "offset",
             "file"]
    assert list(MOVE_DTYPE.names) == names
    assert MOVE_DTYPE["kind"] == np.int8 and MOVE_DTYPE["plane"] == np.int8
    assert MOVE_DTYPE["start"].shape == (3,) and MOVE_DTYPE["offset"].shape == (3,)
    assert MOVE_DTYPE["turns"] == np.int32 and MOVE_DTYPE["line"] == np.int32
    assert issubclass(GcodeError, InputError)


def test_program_fields_and_line_numbers():
    prog = P("G21 G90\nG0 X1 Y2 Z3\nG1 X4 F100\n")
    assert isinstance(prog, Program) and prog.source == "t.ngc"
    assert list(prog.moves["line"]) == [2, 3]
    assert list(prog.moves["kind"]) == [RAPID, LINEAR]
    assert ends(prog) == [(1, 2, 3), (4, 2, 3)]
    assert tuple(prog.moves["start"][1]) == (1, 2, 3)
    assert prog.moves["feed"][1] == 100 and prog.moves["feed"][0] == 0
    assert list(prog.moves["tool"]) == [-1, -1]


# --------------------------------------------------------------------------- lexing
def test_spaces_removed_like_linuxcnc():
    prog = P("G0 X4 0 Y 1 . 5\nN0001 00\nG0 Z - 2")
    assert ends(prog) == [(40, 1.5, 0), (40, 1.5, -2)]


def test_packed_lowercase_signs_trailing_dots():
    prog = P("g1x1.y+2z-.5f100.\nG01X-1.Y2")
    assert ends(prog) == [(1, 2, -0.5), (-1, 2, -0.5)]
    assert prog.moves["feed"][0] == 100


def test_comments_semicolon_and_messages():
    prog = P("G0 X1 (move ; text)\nG0 (MSG, hello) X2 ; Y9 ignored\n(only a comment)\n;")
    assert ends(prog) == [(1, 0, 0), (2, 0, 0)]
    with pytest.raises(GcodeError, match="nested comment"):
        P("G0 X1 (a (b) c)")
    with pytest.raises(GcodeError, match="unclosed comment") as exc:
        P("G0 X1 (oops")
    assert (exc.value.line, exc.value.col) == (1, 7)


def test_crlf_mixed_endings_and_lone_cr():
    prog = parse_string("G0 X1\r\nG0 X2\nG0 X3\r\nM2\r\n")
    assert ends(prog) == [(1, 0, 0), (2, 0, 0), (3, 0, 0)]
    assert list(prog.moves["line"]) == [1, 2, 3]
    with pytest.raises(GcodeError, match="same modal group"):
        parse_string("G0 X1\rG0 X2\rM2\r")      # a lone CR is not a line break (LinuxCNC)


def test_block_delete_switch():
    text = "G0 X1\n/G0 X2\n/ G0 X3\nM2\n"
    assert ends(parse_string(text)) == [(1, 0, 0), (2, 0, 0), (3, 0, 0)]
    assert ends(parse_string(text, block_delete=True)) == [(1, 0, 0)]


def test_percent_lines_and_program_numbers():
    assert ends(parse_string("%\nO1234\nG0 X1\n%\nG0 X9 garbage\n")) == [(1, 0, 0)]
    assert ends(parse_string("G0 X1\nM30\n%\n")) == [(1, 0, 0)]
    with pytest.raises(GcodeError, match="'%'") as exc:
        parse_string("G0 X1\n%\nM2\n")
    assert exc.value.line == 2


def test_program_end_required_and_text_after_end_ignored():
    with pytest.raises(GcodeError, match="program end") as exc:
        parse_string("G0 X1\nG0 X2\n")
    assert exc.value.line == 2
    prog = parse_string("G0 X1\nM30\nthis is not G-code (\n")
    assert len(prog.moves) == 1


# --------------------------------------------------------------------------- motion
def test_modal_motion_and_axes():
    prog = P("G1 X1 F60\nY2\nZ-1\nG0 X0\nY0")
    assert list(prog.moves["kind"]) == [LINEAR, LINEAR, LINEAR, RAPID, RAPID]
    assert ends(prog) == [(1, 0, 0), (1, 2, 0), (1, 2, -1), (0, 2, -1), (0, 0, -1)]
    assert list(prog.moves["feed"]) == [60, 60, 60, 0, 0]


def test_axis_words_need_a_motion_mode():
    with pytest.raises(GcodeError, match="without a G code") as exc:
        P("X1")
    assert (exc.value.line, exc.value.col) == (1, 1)


def test_g0_g1_without_axes_and_zero_length_moves():
    # LinuxCNC executes an explicit G0/G1 without axis words as a move to where it is
    prog = P("G0\nG1 F10\nG1 X0\nF20\nS100")
    assert ends(prog) == [(0, 0, 0)] * 3 and list(prog.moves["line"]) == [1, 2, 3]


def test_arc_ijk_centre_and_direction():
    prog = P("G0 X0 Y0\nG2 X10 Y0 I5 J0 F100\nG3 X0 Y0 I-5")
    assert list(prog.moves["kind"]) == [RAPID, CW, CCW]
    assert rel_center(prog, 1) == (5, 0, 0) and rel_center(prog, 2) == (5, 0, 0)
    assert list(prog.moves["plane"]) == [17, 17, 17]


def test_arc_r_format_small_and_large_arc():
    # chord (0,0)-(10,0), R 5.1: centre 5 +- sqrt(5.1^2 - 25) = 1.004988 off the chord
    off = math.sqrt(5.1 ** 2 - 25)
    prog = P("G0 X0 Y0\nG2 X10 R5.1 F1\nG2 X0 R-5.1\nG3 X10 R5.1")
    c = [prog.moves["center"][k] for k in (1, 2, 3)]
    assert np.allclose(c[0], (5, -off, 0))      # G2, R>0: the centre right of travel
    assert np.allclose(c[1], (5, -off, 0))      # G2 back, R<0: the larger arc
    assert np.allclose(c[2], (5, off, 0))       # G3, R>0: centre left of travel


def test_arc_full_circle_turns_and_helix():
    prog = P("G0 X0 Y0 Z0\nG2 I5 F1\nG3 I5 P3 Z-3\nG2 X10 Y0 I5 Z1")
    assert ends(prog)[1] == (0, 0, 0) and prog.moves["turns"][1] == 0
    assert prog.moves["turns"][2] == 2 and ends(prog)[2] == (0, 0, -3)
    assert rel_center(prog, 2) == (5, 0, 0)          # centre's Z = the start's Z
    assert rel_center(prog, 3) == (5, 0, -3)
    assert path_lengths(prog.moves[1:2])["feed"] == pytest.approx(10 * math.pi)
    assert path_lengths(prog.moves[2:3])["feed"] == pytest.approx(math.hypot(30 * math.pi, 3))
    assert path_lengths(prog.moves[3:4])["feed"] == pytest.approx(math.hypot(5 * math.pi, 4))


def test_arc_planes():
    prog = P("G0 X0 Y0 Z0\nG18 G2 X10 Z0 I5 K0 F1\nG19 G3 Y10 Z0 J5 K0\nG17")
    assert list(prog.moves["plane"][1:]) == [18, 19]
    assert rel_center(prog, 1) == (5, 0, 0) and rel_center(prog, 2) == (10, 5, 0)
    with pytest.raises(GcodeError, match="K word given"):
        P("G17 G2 X1 Y1 I1 K1 F1")


def test_arc_radius_mismatch_is_an_error_naming_the_line():
    with pytest.raises(GcodeError, match="radius to end of arc differs") as exc:
        P("G21 G0 X0 Y0\nG2 X10.1 Y0 I5 J0 F1")
    assert exc.value.line == 2 and "t.ngc:2:" in str(exc.value)
    with pytest.raises(GcodeError, match="too small"):
        P("G0 X0 Y0\nG2 X10 Y0 R4.99 F1")
    P("G21 G0 X0 Y0\nG2 X10.02 Y0 I5 J0 F1")          # within LinuxCNC's tolerance


def test_distance_modes():
    prog = P("G91 G0 X1 Y1\nX1\nG90 X5\nG91 G2 X2 Y0 I1 J0 F1\nG90.1 G90 G3 X5 Y1 I6 J1")
    assert ends(prog)[:4] == [(1, 1, 0), (2, 1, 0), (5, 1, 0), (7, 1, 0)]
    assert rel_center(prog, 3) == (6, 1, 0)
    assert rel_center(prog, 4) == (6, 1, 0)


def test_inch_programs_converted_to_mm():
    prog = P("G20 G0 X1 Y2\nG1 Z-0.5 F10\nG21 G0 X10\nG20 G91 G0 X1")
    assert ends(prog) == [(25.4, 50.8, 0), (25.4, 50.8, -12.7), (10, 50.8, -12.7),
                          (35.4, 50.8, -12.7)]
    assert prog.moves["feed"][1] == pytest.approx(254)
    prog = parse_string("G0 X1\nM2\n", units="inch")
    assert ends(prog) == [(25.4, 0, 0)]


# --------------------------------------------------------------------------- coordinates
def test_work_offsets_g10_l2_l20_and_machine_coordinates():
    prog = P("G10 L2 P2 X10 Y20 Z30\nG55 G0 X1 Y1 Z1\nG53 G0 X0 Y0 Z0\nG54 G0 X0\n"
             "G10 L20 P1 X5\nG0 Y0\nG59.3 G0 X0")
    m = prog.moves
    assert tuple(m["end"][0]) == (11, 21, 31) and tuple(m["offset"][0]) == (10, 20, 30)
    assert tuple(m["end"][1]) == (0, 0, 0)                # G53: machine coordinates
    assert tuple(m["end"][2]) == (0, 0, 0) and tuple(m["offset"][2]) == (0, 0, 0)
    # L20: current machine X 0 shall read X5 -> G54 X offset -5
    assert tuple(m["offset"][3]) == (-5, 0, 0) and ends(prog)[3] == (5, 0, 0)
    assert tuple(m["end"][4]) == (0, 0, 0)                 # G59.3 offsets are zero
    with pytest.raises(GcodeError, match="G53 incremental"):
        P("G91 G53 G0 X1")


def test_g92_family():
    prog = P("G0 X10 Y10\nG92 X0 Y0\nG0 X1\nG92.2\nG0 X1\nG92.3\nG0 X2\nG92.1\nG0 X3")
    m = prog.moves
    assert tuple(m["offset"][1]) == (10, 10, 0) and tuple(m["end"][1]) == (11, 10, 0)
    assert tuple(m["offset"][2]) == (0, 0, 0) and tuple(m["end"][2]) == (1, 10, 0)
    assert tuple(m["offset"][3]) == (10, 10, 0) and tuple(m["end"][3]) == (12, 10, 0)
    assert tuple(m["offset"][4]) == (0, 0, 0) and tuple(m["end"][4]) == (3, 10, 0)


def test_g28_g30_via_intermediate_point():
    prog = P("G0 X5 Y5 Z5\nG28 Z10\nG0 X1 Y2 Z3\nG28.1\nG0 X7\nG28 X8\nG30\nG91 G30 Z1")
    assert ends(prog) == [(5, 5, 5), (5, 5, 10), (5, 5, 0), (1, 2, 3), (7, 2, 3), (8, 2, 3),
                          (1, 2, 3), (1, 2, 3), (0, 0, 0), (0, 0, 1), (0, 0, 0)]
    assert set(prog.moves["kind"]) == {RAPID}


# --------------------------------------------------------------------------- feed, tools
def test_inverse_time_feed():
    prog = P("G0 X0 Y0\nG93 G1 X10 F2\nG2 X20 I5 F1\nG94 G1 X30 F100")
    assert list(prog.moves["feed"][1:]) == pytest.approx([20, 5 * math.pi, 100])
    with pytest.raises(GcodeError, match="F word missing"):
        P("G93 G1 X1 F1\nG1 X2")


def test_spindle_tools_and_length_offsets():
    prog = P("S1000 M3\nT5 M6 G43 H5\nG0 X1\nT7\nG0 X2\nM6\nG43.1 Z0.5\nG0 X3 M4\nG49 M5\n"
             "T0 M6\nG0 X4\nM61 Q9\nG0 X5")
    assert list(prog.moves["tool"]) == [5, 5, 7, -1, 9]
    assert prog.tools_used == [5, 7, 9]           # T0 = empty spindle (-1), not a tool
    # G43.1 Z0.5: the controlled point moves 0.5 down the tool, the current Z reads -0.5
    assert ends(prog)[2] == (3, 0, -0.5)
    assert ends(prog)[3] == (4, 0, 0)            # G49: back


def test_zero_feed_rules_as_linuxcnc():
    P("G1 X1\nG2 X3 I1")                                 # no F yet: allowed (feed 0)
    for text, msg in [("F0\nG1 X1", "G1 with zero feed"), ("F9\nG94\nG1 X1", "G1 with zero"),
                      ("F9\nG93\nG94\nG2 X2 I1", "arc with zero"),
                      ("G94\nG0 Z1\nG81 X1 Z-1 R0", "feed with zero")]:
        with pytest.raises(GcodeError, match=msg):
            P(text)
    P("G94 F5 G1 X1")                                     # G94 first, then F (same block)


def test_tool_change_after_arc_keeps_the_true_position():
    """Deliberate difference: lcnc_moves.sh (LinuxCNC's AXIS preview module) re-reads the
    position after M6 from the end of the last *straight* move, so ``G1 Y1`` after an arc and
    a tool change goes back to X1 there; a real controller (and dexelmill) stays at X3."""
    prog = P("G0 X1\nG2 X3 I1 F10\nM6 T1\nG1 Y1")
    assert ends(prog)[-1] == (3, 1, 0)


def test_dwell_and_stops():
    prog = P("G4 P1.5\nG0 X1\nM0\nM1\nG0 X2\nM5 M9\nM8\nG4 P0.5")
    assert prog.dwell_s == pytest.approx(2.0) and len(prog.moves) == 2
    with pytest.raises(GcodeError, match="P word missing"):
        P("G4")


# --------------------------------------------------------------------------- canned cycles
def test_g81_g98_g99_expansion():
    prog = P("G0 X0 Y0 Z10\nG98 G81 X1 Y1 Z-2 R1 F50\nX2\nG99 X3\nY2\nG80\nG0 Z10")
    rows = list(zip(prog.moves["kind"], ends(prog)))
    assert rows == [
        (RAPID, (0, 0, 10)),
        (RAPID, (1, 1, 10)), (RAPID, (1, 1, 1)), (LINEAR, (1, 1, -2)), (RAPID, (1, 1, 10)),
        (RAPID, (2, 1, 10)), (RAPID, (2, 1, 1)), (LINEAR, (2, 1, -2)), (RAPID, (2, 1, 10)),
        (RAPID, (3, 1, 10)), (RAPID, (3, 1, 1)), (LINEAR, (3, 1, -2)), (RAPID, (3, 1, 1)),
        (RAPID, (3, 2, 1)), (LINEAR, (3, 2, -2)), (RAPID, (3, 2, 1)),
        (RAPID, (3, 2, 10))]
    assert set(prog.moves["line"][1:5]) == {2}
    with pytest.raises(GcodeError, match="without a G code"):
        P("G81 X1 Z-1 R1 F1\nG80\nX2")


def test_g83_peck_clearance_mm_and_inch():
    # R2, Q1.5 to Z-4: pecks to 0.5, -1, -2.5, then the bottom; between pecks a rapid out to R
    # and back down to 0.254 mm (0.010 in) above the last depth
    prog = P("G21 G0 X0 Y0 Z5\nG83 Z-4 R2 Q1.5 F10")
    z = [e[2] for e in ends(prog)[1:]]
    assert z == [5, 2, 0.5, 2, 0.754, -1, 2, -0.746, -2.5, 2, -2.246, -4, 2]
    prog = P("G20 G0 X0 Y0 Z1\nG83 Z-0.4 R0.1 Q0.2 F10")
    z = [round(e[2] / 25.4, 9) for e in ends(prog)[1:]]
    assert z == [1, 0.1, -0.1, 0.1, -0.09, -0.3, 0.1, -0.29, -0.4, 0.1]


def test_g73_g82_g85_g89_and_repeats():
    prog = P("G0 Z5\nG73 X1 Z-2 R1 Q1.5 F10\nG80\nG0 Z5\nG82 X2 Z-1 R1 P0.5\nG80\nG0 Z5\n"
             "G98 G85 X3 Z-1 R1\nG89 X4 Z-1 R1 P2\nG91 G81 X1 Z-1 R-4 L2\nG90 G80")
    z = [(int(k), e[0], e[2]) for k, e in zip(prog.moves["kind"], ends(prog))]
    assert z[:7] == [(0, 0, 5), (0, 1, 5), (0, 1, 1), (1, 1, -0.5), (0, 1, -0.246), (1, 1, -2),
                     (0, 1, 1)]
    assert z[8:12] == [(0, 2, 5), (0, 2, 1), (1, 2, -1), (0, 2, 1)]
    assert z[13:18] == [(0, 3, 5), (0, 3, 1), (1, 3, -1), (1, 3, 1), (0, 3, 5)]
    assert z[18:22] == [(0, 4, 5), (0, 4, 1), (1, 4, -1), (1, 4, 5)]
    # G91: R is relative to the initial level 5, Z relative to R; X steps per repeat
    assert z[22:] == [(0, 5, 5), (0, 5, 1), (1, 5, 0), (0, 5, 5), (0, 6, 5), (0, 6, 1),
                      (1, 6, 0), (0, 6, 5)]
    assert prog.dwell_s == pytest.approx(2.5)


def test_cycle_errors():
    for text, msg in [("G81 X1 Z-1 F1", "R clearance"), ("G81 X1 R1 F1", "Z value"),
                      ("G81 X1 Z1 R0 F1", "R less than Z"), ("G83 X1 Z-1 R1 F1", "Q word"),
                      ("G82 X1 Z-1 R1 F1", "P word"), ("G81 X1 Z-1 R1 L0 F1", "zero repeats"),
                      ("G83 X1 Z-1 R1 Q-1 F1", "Q value")]:
        with pytest.raises(GcodeError, match=msg):
            P(text)


# --------------------------------------------------------------------------- parameters
def test_parameters_and_expressions():
    prog = P("#2=-1.5\nG1 Z#2 F1\n#1=2 #2=[#1*3]\nG0 X#2\nG0 X[1+2*3] Y[2**3] Z[-#1]\n"
             "#<depth> = [#1 / 4]\nG0 Z-#<depth>\nG0 X[sin[90]] Y[atan[1]/[1]] Z[abs[-3] MOD 2]")
    # both settings on line 3 read the old #1 (0): #2 = 0, as LinuxCNC does
    assert ends(prog) == [(0, 0, -1.5), (0, 0, -1.5), (7, 8, -2), (7, 8, -0.5),
                          (1, 45, 1)]
    with pytest.raises(GcodeError, match="divide by zero") as exc:
        P("G0 X[1/0]")
    assert exc.value.col is not None
    with pytest.raises(GcodeError, match="not defined"):
        P("G0 X#<nope>")


# --------------------------------------------------------------------------- unsupported
@pytest.mark.parametrize("text,word,col", [
    ("G0 X1\nM19", "M19", 1),
    ("G0 X1\nG33.1 Z-1 K1", "G33.1", 1), ("G0 X1\nG0 A10", "A10", 4),
    ("G0 X1\nG86 X1 Z-1 R1", "G86", 1), ("G0 X1\nG84 X1 Z-1 R1", "G84", 1),
])
def test_recognised_but_unsupported(text, word, col):
    with pytest.raises(GcodeError) as exc:
        P(text)
    e = exc.value
    assert e.line == 2 and e.col == col and word in e.message and "--lenient" in e.message
    prog = P(text, lenient=True)
    assert len(prog.warnings) >= 1 and word in prog.warnings[0]
    assert prog.warnings[0].startswith(f"t.ngc:2:{col}: warning:")


def test_subroutine_definition_is_skipped_and_call_runs_it():
    """The body runs only when called, with #1 = the first argument, and #1 is restored."""
    prog = P("#1=7\no100 sub\nG0 X[#1*99]\no100 endsub\nG0 X1\no100 call [2]\nG0 Y#1\nM2")
    assert ends(prog) == [(1, 0, 0), (198, 0, 0), (198, 7, 0)]
    assert prog.moves["line"].tolist() == [5, 3, 7] and not prog.warnings


def test_unknown_codes_are_errors():
    for text, msg in [("G12 X1", "unknown G code G12"), ("M123", "user-defined M code"),
                      ("M47", "unknown M code M47"), ("G0 X1.2.3", "bad character"),
                      ("G0 G1 X1", "same modal group"), ("G0 X1 X2", "multiple X"),
                      ("G0 X", "missing value"), ("G0 I1", "I word"), ("G0 $1", "bad character"),
                      ("G1 X1 F-2", "negative F")]:
        with pytest.raises(GcodeError, match=msg):
            P(text)


# --------------------------------------------------------------------------- errors
def test_error_format_and_keep_going():
    text = "G0 X1\nG0 X[1/0]\nG12\nG0 X2 (open\nM2\n"
    with pytest.raises(GcodeError) as exc:
        parse_string(text, "prog.nc")
    assert str(exc.value).startswith("prog.nc:2:") and len(exc.value.errors) == 1
    with pytest.raises(GcodeError) as exc:
        parse_string(text, "prog.nc", keep_going=True)
    lines = exc.value.lines()
    assert [ln.split(":")[1] for ln in lines] == ["2", "3", "4"]
    assert lines[1].startswith("prog.nc:3:1: unknown G code G12")
    assert "(and 2 more errors)" in str(exc.value)


def test_parse_file_missing(tmp_path):
    with pytest.raises(GcodeError, match="cannot read"):
        parse_file(tmp_path / "nope.nc")


def test_parse_file_reads_bytes(tmp_path):
    p = tmp_path / "a.nc"
    p.write_bytes(b"(caf\xe9)\r\nG0 X1\r\nM2\r\n")
    prog = parse_file(p)
    assert ends(prog) == [(1, 0, 0)] and prog.source == str(p)


# --------------------------------------------------------------------------- geometry
def test_linearize_lines_and_arcs_within_tolerance():
    prog = P("G0 X0 Y0 Z0\nG1 X10 F1\nG3 X0 Y10 I-10 J0 Z-2\nG2 I0 J-10 P2\n"
             "G18 G2 X-10 Z-2 I-5 K0\nG19 G3 Y-10 Z-2 J-10 K0")
    tol = 1e-3
    seg, idx = linearize(prog.moves, chord_tol=tol)
    assert seg.shape[1:] == (2, 3) and seg.dtype == np.float64 and idx.dtype == np.int32
    assert np.all(np.diff(idx) >= 0) and set(idx) == set(range(len(prog.moves)))
    assert np.array_equal(seg[1:, 0], seg[:-1, 1])             # continuous
    assert np.array_equal(seg[idx == 1][0], prog.moves[["start", "end"]][1].tolist())
    for k in range(2, len(prog.moves)):
        m = prog.moves[k]
        s = seg[idx == k]
        assert np.allclose(s[0, 0], m["start"]) and np.allclose(s[-1, 1], m["end"])
        a, b, n = {17: (0, 1, 2), 18: (2, 0, 1), 19: (1, 2, 0)}[int(m["plane"])]
        r = math.hypot(*(m["start"][[a, b]] - m["center"][[a, b]]))
        mid = 0.5 * (s[:, 0] + s[:, 1])
        for pts in (s[:, 0], s[:, 1]):
            rr = np.hypot(pts[:, a] - m["center"][a], pts[:, b] - m["center"][b])
            assert np.allclose(rr, r, atol=1e-9)
        rm = np.hypot(mid[:, a] - m["center"][a], mid[:, b] - m["center"][b])
        assert np.all(r - rm <= tol + 1e-12) and np.all(r - rm > tol / 4)
    # a full double circle of radius 10 at 1 um: n = ceil(4 pi / (2 acos(1 - 1e-4)))
    n = math.ceil(4 * math.pi / (2 * math.acos(1 - tol / 10)))
    assert np.sum(idx == 3) == n


def test_linearize_direction_of_arcs():
    prog = P("G0 X10 Y0\nG3 X0 Y10 I-10 F1\nG2 X10 Y0 I0 J-10")
    seg, idx = linearize(prog.moves, 0.01)
    ccw = seg[idx == 1]
    assert np.all(ccw[:, 1, 0] <= 10) and np.all(ccw[:, 1, 1] >= 0)   # first quadrant
    cw = seg[idx == 2]
    assert np.all(cw[:, 1, 0] >= 0) and np.all(cw[:, 1, 1] >= 0)


def test_path_lengths_counts_and_time():
    prog = P("G0 X0 Y0 Z10\nG1 Z0 F100\nG1 X30 F600\nG2 X30 Y0 I-10 F300\nG0 Z10\nG4 P3")
    c = move_counts(prog.moves)
    assert c == {"total": 5, "rapid": 2, "linear": 2, "arc": 1}
    L = path_lengths(prog.moves)
    assert L["rapid"] == pytest.approx(20) and L["feed"] == pytest.approx(40 + 20 * math.pi)
    t = machining_time(prog.moves, rapid_rate_mm_min=1200, dwell_s=prog.dwell_s)
    expect = 60 * (10 / 100 + 30 / 600 + 20 * math.pi / 300 + 20 / 1200) + 3
    assert t == pytest.approx(expect)
    empty = np.zeros(0, MOVE_DTYPE)
    assert move_counts(empty)["total"] == 0 and path_lengths(empty) == {"feed": 0, "rapid": 0}
    assert linearize(empty)[0].shape == (0, 2, 3)


def test_fast_path_matches_general_path():
    """The vectorised scan (runs of plain blocks) and the block reader agree."""
    import random
    rnd = random.Random(5)
    lines = ["G21 G90 G94"]
    for k in range(400):
        w = []
        if rnd.random() < 0.3:
            w.append(f"N{k}")
        if rnd.random() < 0.5:
            w.append(rnd.choice(["G0", "G1", "G00", "G01"]))
        for ax in "XYZ":
            if rnd.random() < 0.6:
                w.append(f"{ax}{rnd.uniform(-100, 100):.{rnd.randint(0, 5)}f}")
        if rnd.random() < 0.2:
            w.append(f"F{rnd.randint(1, 900)}")
        if k % 97 == 50:
            w.append("(c)")           # a complex line now and then
        lines.append(" ".join(w))
        if k == 200:
            lines.append("G91")
    lines.insert(1, "G1 F100")
    text = "\n".join(lines) + "\nM2\n"
    fast = parse_string(text)
    slow = parse_string(text.replace("\n", " ;\n"))     # every line complex
    assert len(fast.moves) == len(slow.moves)
    for name in MOVE_DTYPE.names:
        assert np.array_equal(fast.moves[name], slow.moves[name]), name


@pytest.mark.parametrize("name", ["botomata_bottom.nc", "LHchips4.ngc", "ordbot_handle.nc",
                                  "rgh.ngc", "cameo.nc"])
def test_fast_path_matches_general_path_on_corpus(name, monkeypatch):
    """Same moves from the vectorised path, from the block reader alone (every line made
    complex by a trailing ';'), and when the file is read in many small pieces."""
    from pathlib import Path

    import sim.gcode.interp
    path = Path(__file__).resolve().parents[2] / "shared" / "data" / "gcode" / name
    if not path.exists():
        pytest.skip(f"corpus file {path} not found")
    text = path.read_text()
    fast = parse_string(text)
    slow = parse_string("\n".join(ln + " ;" for ln in text.split("\n")))
    monkeypatch.setattr(sim.gcode.interp, "CHUNK_LINES", 101)
    pieces = parse_string(text)
    for field in MOVE_DTYPE.names:
        assert np.array_equal(fast.moves[field], slow.moves[field]), field
        assert np.array_equal(fast.moves[field], pieces.moves[field]), field
