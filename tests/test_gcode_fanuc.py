"""Fanuc-style subprograms ``M98 P<n> [L<count>]`` / ``O<n>`` ... ``M99`` as LinuxCNC 2.9
reads them, row for row against ``lcnc_moves.sh`` (skipped without the reference)."""
from __future__ import annotations

import pytest

from sim.gcode import GcodeError, parse_string
from test_gcode_conformance import needs_ref
from test_gcode_dialect import same_as_linuxcnc


def P(text, **kw):
    return parse_string(text, "t.ngc", **kw)


def test_m98_loops_and_shares_the_parameters():
    prog = P("G0 X0 Y0\n#1=5\nM98 P100 L3\nG0 X9\nM30\nO100\nG91 G1 X#1 F10\n#1=[#1+1]\n"
             "G90\nM99\n")
    assert prog.moves["end"][:, 0].tolist() == [0, 5, 11, 18, 9]
    assert prog.moves["line"].tolist() == [1, 7, 7, 7, 4]


def test_m99_in_the_main_program_ends_it():
    assert len(P("G0 X0 Y0\nG1 X1 F10\nM99\nG0 X5\n").moves) == 2


@pytest.mark.parametrize("text,msg,line", [
    ("G0 X0\nG1 X1 F10 M98 P100\nM30\nO100\nM99\n", "M98", 2),
    ("G0 X0\nM98\nM30\n", "no P-word", 2),
    ("G0 X0\nM98 P100\nM30\nO100 sub\nG1 X1 F10\nO100 endsub\n", "called with 'O.... call'", 4),
    ("G0 X0\nO100 call\nM30\nO100\nG1 X1 F10\nM99\n", "called with 'M98'", 4),
    ("G0 X0\nM98 P100\nM30\nO100\nG1 X1 F10\nO100 endsub\n", "must end with 'M99'", 6),
    ("G0 X0\nM98 P100\nM30\n", "seeking o-word O<100>", 2),
])
def test_m98_errors(text, msg, line):
    with pytest.raises(GcodeError, match=msg) as exc:
        P(text)
    assert exc.value.line == line


PROGRAMS = {
    "call": "G0 X0 Y0\nM98 P100\nG0 X9\nM30\nO100\nG1 X1 F10\nM99\n",
    "loop_params": "G0 X0 Y0\n#1=5\nM98 P100 L3\nG0 X9\nM30\nO100\nG91 G1 X#1 F10\n"
                   "#1=[#1+1]\nG90\nM99\n",
    "l0": "G0 X0 Y0\nM98 P100 L0\nG0 X9\nM30\nO100\nG1 X1 F10\nM99\n",
    "m99_main": "G0 X0 Y0\nG1 X1 F10\nM99\nG0 X5\n",
    "run_into_o": "G0 X0 Y0\nO100\nG1 X1 F10\nM99\nG0 X5\n",
    "nested_beside_o_sub": "G0 X0 Y0\nM98 P200\nM30\nO100 sub\nG1 X1 F10\nO100 endsub\n"
                           "O200\nM98 P300\nG0 Y2\nM99\nO300\nG0 Z3\nM99\n",
    "extra_words_and_n": "G0 X0 Y0\nN10 M98 P100 X3\nM30\nO100\nG1 X1 F10\nM99\n",
    "nested_loops": "G0 X0 Y0\nM98 P100 L2\nM30\nO100\nM98 P200 L2\nG0 Y1\nM99\nO200\n"
                    "G1 X1 F10\nG0 X0\nM99\n",
    "twice": "G0 X0 Y0\nM98 P100 L2\nM98 P100 L2\nM30\nO100\nG1 X1 F10\nM99\n",
    "percent_program": "%\nO1000\nG0 X0 Y0\nM98 P1001 L2\nG0 X3\nM30\nO1001\n"
                       "G91 G1 X1 F10\nG90\nM99\n%\n",
    "err_not_first": "G0 X0 Y0\nG1 X1 F10 M98 P100\nM30\nO100\nG1 X1 F10\nM99\n",
    "err_no_p": "G0 X0 Y0\nM98\nM30\n",
    "err_o_sub": "G0 X0 Y0\nM98 P100\nM30\nO100 sub\nG1 X1 F10\nO100 endsub\n",
    "err_o_call": "G0 X0 Y0\nO100 call\nM30\nO100\nG1 X1 F10\nM99\n",
    "err_endsub": "G0 X0 Y0\nM98 P100\nM30\nO100\nG1 X1 F10\nO100 endsub\n",
    "err_m99_not_first": "G0 X0 Y0\nM98 P100\nM30\nO100\nG1 X1 F10 M99\nM99\n",
    "err_missing": "G0 X0 Y0\nM98 P100\nM30\n",
    "err_p_fraction": "G0 X0 Y0\nM98 P100.5\nM30\n",
}


@needs_ref
@pytest.mark.parametrize("name", sorted(PROGRAMS))
def test_fanuc_program_matches_linuxcnc(name, tmp_path):
    prog = same_as_linuxcnc(tmp_path, PROGRAMS[name])
    assert (prog is None) == name.startswith("err_"), "LinuxCNC accepts/rejects unexpectedly"
