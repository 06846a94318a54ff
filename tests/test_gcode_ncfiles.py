"""LinuxCNC's own example programs (``usr/share/linuxcnc/ncfiles`` of the Debian package that
``../shared/tools/lcnc/setup.sh`` unpacks) against LinuxCNC's interpreter, row for row.

The set is every top-level mill program there (the ``lathe*`` files are lathe programs) that
LinuxCNC's interpreter accepts, with ncfiles/ itself as the subroutine path. Each must give the
same moves as ``lcnc_moves.sh`` (count, lines, kinds, end points and centres within 1e-6 mm,
feeds, tools), except the ones in :data:`LEFT_OUT`, each with its reason (docs/accuracy.md
lists them too); a left-out program must still fail with one clear GcodeError naming the
feature, and the share that matches must stay at least MIN_SHARE. Skips (with the reason)
only where the reference is not installed.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from sim.gcode import GcodeError, parse_file
from test_gcode_conformance import (HAVE_REF, LCNC_HOME, collect_reference, compare, our_rows,
                                    row_mismatch, start_reference)

NCFILES = LCNC_HOME / "extract" / "usr" / "share" / "linuxcnc" / "ncfiles"
MIN_SHARE = 36 / 42      # raise as features land; the issue asks for 0.95
# program -> (what our interpreter says, the reason it is left out)
TOOL_CHANGE_AFTER_ARC = ("", "deliberate difference: after T4 M6 that follows an arc, the "
                        "reference's preview module re-reads the position from the last "
                        "straight move; dexelmill keeps the true one (test_gcode.py "
                        "test_tool_change_after_arc_keeps_the_true_position)")
LEFT_OUT = {
    "comp-g1.ngc": TOOL_CHANGE_AFTER_ARC,
    "comp311.ngc": TOOL_CHANGE_AFTER_ARC,
    "comp311_2.ngc": TOOL_CHANGE_AFTER_ARC,
    "g76.ngc": ("G76", "a lathe threading program (G7 diameter mode, G76 threading)"),
    "mmount.ngc": ("G33.1", "G33.1 rigid tapping is not simulated (with --lenient every other "
                            "row matches, see test_gcode_conformance)"),
    "threading.ngc": ("G33", "spindle-synchronised threading (G33) is not simulated"),
}
# LinuxCNC rejects these for an error inside a called subroutine: lcnc_moves.sh reports the
# line of its last canonical call, not the failing line; we name the failing line itself
ERROR_IN_SUB = {"cone.ngc": 6, "daisy.ngc": 25}
needs_ref = pytest.mark.skipif(
    not HAVE_REF, reason="LinuxCNC reference not installed (sh ../shared/tools/lcnc/setup.sh)")


def mill_programs():
    if not NCFILES.is_dir():
        return []
    return sorted(p for p in NCFILES.glob("*.ngc") if not p.name.startswith("lathe"))


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    if not HAVE_REF:
        pytest.skip("LinuxCNC reference not installed (sh ../shared/tools/lcnc/setup.sh)")
    d = tmp_path_factory.mktemp("ncfiles")
    procs = {p.name: start_reference(p, workdir=d) for p in mill_programs()}
    return {name: collect_reference(proc) for name, proc in procs.items()}


def accepted(reference):
    return [p for p in mill_programs() if reference[p.name][1] is None]


@needs_ref
def test_ncfiles_share_and_left_out_named(reference):
    progs = accepted(reference)
    assert len(progs) >= 40, [p.name for p in progs]
    assert set(LEFT_OUT) <= {p.name for p in progs}, "a left-out program LinuxCNC rejects"
    matched = len(progs) - len(LEFT_OUT)
    assert matched / len(progs) >= MIN_SHARE, (matched, len(progs))


@needs_ref
@pytest.mark.parametrize("path", mill_programs(), ids=lambda p: p.name)
def test_ncfile_matches_linuxcnc(path, reference):
    ref, ref_error = reference[path.name]
    if ref_error is not None:         # LinuxCNC rejects it: so must we, on the same line
        with pytest.raises(GcodeError) as exc:
            parse_file(path)
        assert exc.value.line == ERROR_IN_SUB.get(path.name, ref_error[0]), \
            (str(exc.value), ref_error)
        return
    if LEFT_OUT.get(path.name) is TOOL_CHANGE_AFTER_ARC:
        # the only rows that differ are the ones LinuxCNC's preview puts at the stale
        # position (the end of the last straight move) where we keep the arc's end
        ours = our_rows(parse_file(path).moves)
        assert len(ours) == len(ref)
        bad = [k for k in range(len(ref)) if row_mismatch(ours[k], ref[k])]
        assert 1 <= len(bad) <= 2, bad
        for k in bad:
            last_arc = max(j for j in range(k) if ref[j][1] == "ARC")
            last_line = max(j for j in range(k) if ref[j][1] != "ARC")
            assert ours[k][2][:2] == pytest.approx(ref[last_arc][2][:2], abs=1e-6)
            assert ref[k][2][:2] == pytest.approx(ref[last_line][2][:2], abs=1e-6)
            assert ours[k][2][2] == pytest.approx(ref[k][2][2], abs=1e-6)
        return
    if path.name in LEFT_OUT:
        word, _ = LEFT_OUT[path.name]
        with pytest.raises(GcodeError, match=word.replace(".", r"\.")):
            parse_file(path)
        return
    prog = parse_file(path)
    problems = compare(our_rows(prog.moves), ref)
    assert not problems, f"{path.name}:\n" + "\n".join(problems)
