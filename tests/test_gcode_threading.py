"""G33 spindle-synchronised motion against LinuxCNC's interpreter (``lcnc_moves.sh``).

G33 is geometrically a straight feed (LinuxCNC convert_straight: START_SPEED_FEED_SYNCH,
STRAIGHT_FEED, STOP_SPEED_FEED_SYNCH); the axes advance K per spindle revolution, so the
feed is |K| x S. LinuxCNC's preview prints the F rate in force for those rows instead: the
comparison below checks that, and that ours is |K| x S from the numbers written in the test,
and every other column and row as usual. Errors give LinuxCNC's message on its line. Tapping
and boring cycles stay refused, naming the line. Reference tests skip, saying so, only where
it is not installed.
"""
from __future__ import annotations

import pytest

from sim.gcode import GcodeError, parse_string
from test_gcode_conformance import (collect_reference, needs_ref, our_rows, row_mismatch,
                                    start_reference)

# text, the F in force (mm/min), {line: |K| x S in mm/min written out by hand}
PROGRAMS = {
    "mm_modal_and_incremental": (
        "G21 G90\nS500 M3\nF100\nG0 X0 Y0 Z5\nG33 Z-10 K1.5\nX2 Z-12 K0.5\nG91 G33 Y3 K2\n"
        "G90 G1 X5\nG33 X1 Y1 Z1 K1\nS250 M4\nG33 Z-3 K-1.25\nG0 Z5\nM2\n", 100.0,
        {5: 1.5 * 500, 6: 0.5 * 500, 7: 2 * 500, 9: 1 * 500, 11: 1.25 * 250}),
    "inch_with_offsets": (
        "G20 G90\nG10 L2 P1 X1 Y2 Z0.5\nS100 M3\nF10\nG0 X0 Y0 Z1\nG33 Z-1 K0.1\nS200\n"
        "G33 X1 K.05\nG92 X0\nG33 X2 Y1 K0.02\nM5 M2\n", 254.0,
        {6: 0.1 * 100 * 25.4, 8: 0.05 * 200 * 25.4, 10: 0.02 * 200 * 25.4}),
}
ERRORS = {
    "spindle_off": "G21\nG0 X1\nG33 Z-1 K1\nM2\n",
    "k_missing": "G21\nS100 M3\nG33 Z-1\nM2\n",
    "f_word": "G21\nS100 M3\nG33 Z-1 K1 F10\nM2\n",
    "modal_without_k": "G21\nS100 M3\nG33 Z-1 K1\nZ-2\nM2\n",
    "i_word": "G21\nS100 M4\nG33 Z-1 K1 I1\nM2\n",
}


def reference(tmp_path, name, text):
    p = tmp_path / f"{name}.ngc"
    p.write_text(text)
    return collect_reference(start_reference(p, workdir=tmp_path))


@needs_ref
@pytest.mark.parametrize("name", sorted(PROGRAMS))
def test_g33_matches_linuxcnc_feed_is_pitch_times_speed(name, tmp_path):
    text, f_in_force, feeds = PROGRAMS[name]
    ref, err = reference(tmp_path, name, text)
    assert err is None, err
    ours = our_rows(parse_string(text).moves)
    assert len(ours) == len(ref)
    seen = set()
    for k, (a, b) in enumerate(zip(ours, ref)):
        if a[0] in feeds:
            assert b[2][3] == pytest.approx(f_in_force, abs=1e-6)      # the preview: F
            assert a[2][3] == pytest.approx(feeds[a[0]], rel=1e-12)    # the motion: |K| S
            b = (b[0], b[1], b[2][:3] + [a[2][3]], b[3])
            seen.add(a[0])
        assert row_mismatch(a, b) is None, (k, a, b)
    assert seen == set(feeds)


@needs_ref
@pytest.mark.parametrize("name", sorted(ERRORS))
def test_g33_errors_as_linuxcnc(name, tmp_path):
    ref, err = reference(tmp_path, name, ERRORS[name])
    assert err is not None
    with pytest.raises(GcodeError) as exc:
        parse_string(ERRORS[name])
    assert exc.value.line == err[0], (str(exc.value), err)
    if name != "i_word":      # (ours names only G2/G3 among the codes that use I)
        assert str(exc.value).endswith(err[1]), (str(exc.value), err)


@pytest.mark.parametrize("code,what", [("G33.1 Z-1 K1", "G33.1"), ("G84 Z-1 R1", "G84"),
                                       ("G74 Z-1 R1", "G74"), ("G86 Z-1 R1 P1", "G86"),
                                       ("G87 Z-1 R1 I1 J1 K1", "G87"), ("G88 Z-1 R1 P1", "G88")])
def test_tapping_and_boring_refused_naming_the_line(code, what):
    text = f"G21 F10\nS100 M3\nG0 X1 Y1 Z1\n{code}\nM2\n"
    with pytest.raises(GcodeError, match=f"{what} .*is not simulated") as exc:
        parse_string(text, "p.ngc")
    assert exc.value.line == 4 and exc.value.col == 1
    assert str(exc.value).startswith("p.ngc:4:1: ")
    prog = parse_string(text, "p.ngc", lenient=True)
    assert len(prog.moves) == 1 and any(what in w for w in prog.warnings)


def test_g33_refused_with_active_compensation_and_constant_surface_speed():
    comp = "G21\nT1 M6\nS100 M3\nG0 X-10 Y0\nG41 G1 X0 Y0 F100\nG33 X10 K1\nG40 G1 X20\nM2\n"
    with pytest.raises(GcodeError, match="G33 .*compensation.*not simulated") as exc:
        parse_string(comp, tools={1: 6.0})
    assert exc.value.line == 6
    parse_string(comp)              # diameter 0: LinuxCNC runs plain G33 there, so do we
    with pytest.raises(GcodeError, match="G96") as exc:
        parse_string("G21\nG96 S100 D2000 M3\nG33 Z-1 K1\nM2\n")
    assert exc.value.line == 3
