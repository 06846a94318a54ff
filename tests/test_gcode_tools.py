"""G10 L1/L10/L11 tool-table writes and G43 H / G43.1 / G43.2 / G49 tool length offsets as
LinuxCNC 2.9 applies them: the moves stay the programmed point (as the reference reports
them) and a change of offset shifts the current point by the change. Row for row against
``lcnc_moves.sh`` (skipped without the reference)."""
from __future__ import annotations

import pytest

from sim.gcode import GcodeError, parse_string
from test_gcode_conformance import needs_ref
from test_gcode_dialect import same_as_linuxcnc


def P(text, **kw):
    return parse_string(text, "t.ngc", **kw)


def test_g43_shifts_the_current_point_and_g10_l10_sets_it():
    prog = P("G21 G0 X0 Y0 Z10\nT1 M6\nG10 L10 P1 Z2\nG43 H1\nG0 X1\nG43.2 H1\nG0 X2\n"
             "G49\nG0 X3\nM2")
    assert prog.moves["end"][:, 2].tolist() == [10, 2, -6, 10]


def test_g10_l1_radius_feeds_cutter_compensation():
    prog = P("G21 G0 X0 Y-10 Z1\nT1 M6\nG10 L1 P1 R3\nG41\nG1 X0 Y0 F100\nX20\nM2")
    assert prog.moves["end"][1][0] == pytest.approx(-3.0)


@pytest.mark.parametrize("text,msg", [
    ("G10 L1 P0 Z5\nM2", "out of range"), ("G43 H1000\nM2", "tool 1000 not found"),
    ("G10 L1 P3\nM2", "no effect"),
])
def test_tool_errors(text, msg):
    with pytest.raises(GcodeError, match=msg):
        P(text)


PROGRAMS = {
    "l10_l11_l1": "G21 G0 X0 Y0 Z10\nT1 M6\nG10 L10 P1 Z2\nG43 H1\nG0 X1\nG10 L2 P1 Z3\n"
                  "G10 L11 P2 Z1\nG43 H2\nG0 X2\nG10 L1 P1 Z7\nG0 X3\nG43 H1\nG0 X4\nG49\n"
                  "G0 X5\nM2\n",
    "g43_current_tool_g43_2_g43_1": "G21 G0 X0 Y0 Z10\nT1 M6\nG10 L1 P1 Z5 X1\nG43\nG0 X1\n"
                                    "G43.2 H1\nG0 X2\nG49\nG0 X3\nG43.1 Z2\nG0 X4\nM2\n",
    "inch": "G20 G0 X0 Y0 Z1\nT1 M6\nG10 L1 P1 Z0.5\nG43 H1\nG0 X1\nG10 L10 P2 Z0.1\n"
            "G43 H2\nG0 X2\nM2\n",
    "g92_l10_l11": "G21 G0 X0 Y0 Z10\nT1 M6\nG92 Z4\nG10 L10 P1 Z1\nG43 H1\nG0 X1\n"
                   "G10 L11 P2 Z1\nG43 H2\nG0 X2\nM2\n",
    "comp_radius_loaded": "G21 G0 X0 Y-10 Z1\nT1 M6\nG10 L1 P1 R3\nG41\nG1 X0 Y0 F100\nX20\n"
                          "Y20\nX0\nY0\nG40 G0 X-10\nM2\n",
    "comp_radius_d": "G21 G0 X0 Y-10 Z1\nT1 M6\nG10 L1 P2 R2\nG41 D2\nG1 X0 Y0 F100\nX20\n"
                     "Y20\nX0\nY0\nG40 G0 X-10\nM2\n",
    "err_p0": "G21 G0 X0 Y0 Z10\nG10 L1 P0 Z5\nM2\n",
    "err_h1000": "G21 G0 X0 Y0 Z10\nG43 H1000\nM2\n",
    "err_no_offsets": "G21 G0 X0 Y0 Z10\nG10 L1 P3\nM2\n",
}


@needs_ref
@pytest.mark.parametrize("name", sorted(PROGRAMS))
def test_tool_program_matches_linuxcnc(name, tmp_path):
    prog = same_as_linuxcnc(tmp_path, PROGRAMS[name])
    assert (prog is None) == name.startswith("err_"), "LinuxCNC accepts/rejects unexpectedly"
