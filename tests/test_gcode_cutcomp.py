"""Cutter radius compensation (G41/G42/G41.1/G42.1/G40, :mod:`sim.gcode.cutcomp`) against
LinuxCNC's interpreter: small profiles run through ``lcnc_moves.sh`` with the same tool table
(T1 6 mm, T2 20 mm) and compared row for row; the error cases must give LinuxCNC's message
on LinuxCNC's line. The reference tests skip, saying so, only where it is not installed; the
geometric and CLI tests need no reference."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim.cli import main
from sim.gcode import GcodeError, parse_string
from test_gcode_conformance import collect_reference, compare, needs_ref, our_rows, start_reference

TABLE = "T1 P1 Z0 D6\nT2 P2 Z0 D20\n"
TOOLS = {1: 6.0, 2: 20.0}

HEAD = "G21 G90 G17\nT1 M6\n"
PROGRAMS = {
    # a 50 x 40 rectangle with R10 corners (centres (0,0) (40,0) (40,20) (0,20)), CCW
    "outside_rounded_rectangle": HEAD + (
        "G0 X-20 Y-20 Z5\nG1 Z-1 F300\nG42 G1 X0 Y-10\nG1 X40\nG3 X50 Y0 R10\nG1 Y20\n"
        "G3 X40 Y30 I-10 J0\nG1 X0\nG3 X-10 Y20 J-10\nG1 Y0\nG3 X0 Y-10 I10\nG1 X5\n"
        "G40 G1 X-20 Y-20\nG0 Z5\nM2\n"),
    "inside_rounded_rectangle": HEAD + (
        "G0 X20 Y10 Z5\nG1 Z-1 F300\nG41 G1 X20 Y0\nG1 X40\nG3 X50 Y10 R10\nG1 Y20\n"
        "G3 X40 Y30 I-10 J0\nG1 X0\nG3 X-10 Y20 J-10\nG1 Y10\nG3 X0 Y0 I10\nG1 X20\n"
        "G40 G1 X20 Y10\nG0 Z5\nM2\n"),
    # a rectangular pocket whose top edge bulges in with a concave R10 arc
    "pocket_with_concave_arc": HEAD + (
        "G0 X25 Y15 Z5\nG1 Z-1 F200\nG41 G1 X25 Y0\nG1 X50\nG1 Y30\nG1 X35\nG2 X15 Y30 R10\n"
        "G1 X0\nG1 Y0\nG1 X25\nG40 G1 X25 Y15\nG0 Z5\nM2\n"),
    # sharp convex corners (inserted arcs, Z on the line), a Z-only move, G0 corners,
    # G42.1 D, arc -> line -> arc -> full circle, incremental moves
    "corners_and_d_word": HEAD + (
        "G0 X-10 Y-10 Z2\nG41 G1 X0 Y0 F100\nG1 Y20\nG1 X30 Z-1\nG1 Y0\nG1 X0\nG0 Z5\nG1 Y5\n"
        "G40 G0 X-10 Y-10\nG42.1 D4 G1 X0 Y0\nG2 X10 Y10 R10\nG1 X20\nG2 X30 Y0 I0 J-10\n"
        "G2 X30 Y0 I-15 J0\nG91 G1 X5 Y-5\nG90 G40 G1 X40 Y-10\nM2\n"),
    "arc_entry_and_arc_to_arc": HEAD + (
        "G0 X-20 Y0 Z0\nF150\nG41 G3 X0 Y-20 R20\nG3 X20 Y0 R20\nG2 X40 Y20 R20\n"
        "G3 X60 Y0 I20\nG40 G1 X80 Y0\nG42 G0 X60 Y-10\nG1 X40\nM0\nG1 Y-30\nG40 X0\nM30\n"),
    "inch_and_xz_plane": "G20 G90\nT1 M6\nG0 X-1 Y-1 Z0\nG41 G1 X0 Y0 F10\nG1 X2\nG1 Y1\n"
                         "G40 G1 X3 Y2\nG18 G0 X0 Z1\nG41 G1 X0 Z0\nG1 X2\nG1 Z-1\n"
                         "G40 G1 X3 Z-2\nM2\n",
}
ERRORS = {
    # a 4 mm step in a concave notch, tool 20 mm: LinuxCNC's gouging error
    "gouging_concave_corner": ("G21 G90 G17\nT2 M6\nG0 X5 Y20 Z5\nG1 Z-1 F200\n"
                               "G41 G1 X0 Y0\nG1 X40\nG1 Y8\nG1 X44\nG1 Y-20\n"
                               "G40 G1 X60 Y-40\nM2\n", 8,
                               "straight feed in concave corner cannot be reached by the tool "
                               "without gouging"),
    "arc_too_small_for_tool": ("G21 G90 G17\nT2 M6\nG0 X0 Y30 Z5\nG41 G1 X0 Y0 F100\nG1 X40\n"
                               "G3 X44 Y4 R4\nG1 Y30\nG40 G1 X60 Y40\nM2\n", 6,
                               "tool radius not less than arc radius with comp"),
    "entry_shorter_than_radius": ("G21 G90\nT2 M6\nG0 X5 Y5 Z5\nG41 G1 X0 Y0 F200\nM2\n", 4,
                                  "length of cutter compensation entry move is not greater "
                                  "than the tool radius"),
    "arc_right_after_g40": ("G21 G90\nT1 M6\nG0 X-10 Y-10\nG41 G1 X0 Y0 F100\nG1 X20\n"
                            "G40\nG2 X30 Y10 R10\nM2\n", 7,
                            "the move just after exiting cutter compensation mode must be "
                            "straight, not an arc"),
    "tool_change_with_comp_on": ("G21\nT1 M6\nG41 G1 X10 F100\nT2 M6\nM2\n", 4,
                                 "cannot change tools with cutter radius compensation on"),
    "comp_on_when_on": ("G21\nT1 M6\nG41\nG42\nM2\n", 4,
                        "cannot turn cutter radius comp on when on"),
}


def reference(tmp_path, name, text):
    tbl = tmp_path / "tools.tbl"
    tbl.write_text(TABLE)
    p = tmp_path / f"{name}.ngc"
    p.write_text(text)
    return p, collect_reference(start_reference(p, "--tooltable", str(tbl), workdir=tmp_path))


@needs_ref
@pytest.mark.parametrize("name", sorted(PROGRAMS))
def test_compensated_path_matches_linuxcnc(name, tmp_path):
    p, (ref, err) = reference(tmp_path, name, PROGRAMS[name])
    assert err is None, err
    prog = parse_string(PROGRAMS[name], str(p), tools=TOOLS)
    problems = compare(our_rows(prog.moves), ref)
    assert not problems, "\n".join(problems)
    # and compensation changed the path (the table's diameters reached both interpreters)
    plain = parse_string(PROGRAMS[name].replace("G41", "G40").replace("G42.1 D4", "G40")
                         .replace("G42", "G40"), str(p))
    assert compare(our_rows(plain.moves), ref)


@needs_ref
@pytest.mark.parametrize("name", sorted(ERRORS))
def test_compensation_errors_as_linuxcnc(name, tmp_path):
    text, line, message = ERRORS[name]
    p, (ref, err) = reference(tmp_path, name, text)
    assert err is not None and err[0] == line and err[1].lower() == message, err
    with pytest.raises(GcodeError) as exc:
        parse_string(text, str(p), tools=TOOLS)
    assert exc.value.line == line and message in str(exc.value)


def test_outside_profile_keeps_the_tool_radius_from_the_part():
    """Independent of the reference: every compensated point of the outside profile lies
    one tool radius (3 mm) outside the rounded rectangle, arcs included."""
    from sim.gcode import linearize
    prog = parse_string(PROGRAMS["outside_rounded_rectangle"], tools=TOOLS)
    m = prog.moves
    cut = np.flatnonzero((m["line"] >= 6) & (m["line"] <= 14))
    seg, idx = linearize(m[cut], 1e-4)
    pts = np.concatenate([seg[:, 0], seg[:, 1]])[:, :2]

    def dist_to_part(x, y):         # signed distance to the rounded rectangle
        qx = abs(x - 20) - 20
        qy = abs(y - 10) - 10
        return math.hypot(max(qx, 0), max(qy, 0)) + min(max(qx, qy), 0) - 10

    d = np.array([dist_to_part(x, y) for x, y in pts])
    assert np.allclose(d, 3.0, atol=1e-6), (d.min(), d.max())


def test_without_a_table_tools_have_diameter_zero():
    text = PROGRAMS["outside_rounded_rectangle"]
    comp = parse_string(text).moves
    plain = parse_string(text.replace("G42", "G40")).moves
    assert np.array_equal(comp["end"], plain["end"])
    with pytest.raises(GcodeError, match="requested tool 7 not found"):
        parse_string("G21\nT1 M6\nG41 D7\nM2\n", tools=TOOLS)


def test_gouging_error_is_one_line_exit_2(tmp_path, capsys):
    text, line, message = ERRORS["gouging_concave_corner"]
    p = tmp_path / "gouge.ngc"
    p.write_text(text)
    tbl = tmp_path / "t.tbl"
    tbl.write_text("T1 P1 D6\nT2 P2 D20\n")
    assert main(["moves", str(p), "--tools", str(tbl)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"{p}:{line}:1: {message}"], err
