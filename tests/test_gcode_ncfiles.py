"""LinuxCNC's own example programs (``usr/share/linuxcnc/ncfiles`` of the Debian package that
``../shared/tools/lcnc/setup.sh`` unpacks) against LinuxCNC's interpreter, row for row.

The set is every top-level mill program there (the ``lathe*`` files are lathe programs) that
LinuxCNC's interpreter accepts, with ncfiles/ itself as the subroutine path. Each must give the
same moves as ``lcnc_moves.sh`` (count, lines, kinds, end points and centres within 1e-6 mm,
feeds, tools), except the ones in :data:`LEFT_OUT`, each with its reason (docs/accuracy.md
lists them too); a left-out program must still fail with one clear GcodeError naming the
feature, and the share that matches must stay at least MIN_SHARE. The programs in
:data:`EXPLAINED` match with one known difference of the reference's preview module, which
the test locates from the program text and the reference alone and checks on exactly those
rows (every other row must match as usual). Skips (with the reason) only where the reference
is not installed.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import pytest

from sim.gcode import GcodeError, parse_file
from test_gcode_conformance import (HAVE_REF, LCNC_HOME, collect_reference, compare, our_rows,
                                    row_mismatch, start_reference)

NCFILES = LCNC_HOME / "extract" / "usr" / "share" / "linuxcnc" / "ncfiles"
MIN_SHARE = 40 / 42      # the issue asks for 0.95
# program -> (what our interpreter says, the reason it is left out)
LEFT_OUT = {
    "g76.ngc": ("G76", "a lathe threading program (G7 diameter mode, G76 threading)"),
    "mmount.ngc": ("G33.1", "G33.1 rigid tapping is not simulated (with --lenient every other "
                            "row matches, see test_gcode_conformance)"),
}
# Matched, with one difference of the reference's preview module (gcodemodule.cc) explained
# and checked row by row:
# - after M6 the interpreter re-reads the position (read_inputs -> refresh_actual_position ->
#   GET_EXTERNAL_POSITION_*). In LinuxCNC's task that is the machine's position once the
#   queue has drained (emccanon.cc, emcStatus->motion.traj.position), i.e. the arc's end;
#   gcodemodule's ARC_FEED never updates its _pos_* ("XXX: set _pos_*"), so the preview
#   returns the end of the last *straight* move. dexelmill keeps the true position.
TOOL_CHANGE_AFTER_ARC = {"comp-g1.ngc", "comp311.ngc", "comp311_2.ngc"}
# - G33 (spindle-synchronised) rows: the preview prints the F rate in force; the axes advance
#   K per spindle revolution, so the motion's feed is |K| x S (emccanon.cc
#   START_SPEED_FEED_SYNCH), which dexelmill reports. line -> (K inch/rev, S rev/min), read
#   off the program: #4 = 0.05, S400, K#4 and K[sqrt[2]*[#4]]
THREAD_FEEDS = {"threading.ngc": {36: (0.05, 400), 38: (math.sqrt(2) * 0.05, 400),
                                  47: (0.05, 400), 48: (math.sqrt(2) * 0.05, 400),
                                  54: (0.05, 400), 55: (math.sqrt(2) * 0.05, 400)}}
EXPLAINED = TOOL_CHANGE_AFTER_ARC | set(THREAD_FEEDS)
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


def _words(line):
    """The words of a source line as LinuxCNC reads them: no comments, no blanks, upper."""
    return re.sub(r"\(.*?\)|;.*", "", line).replace(" ", "").replace("\t", "").upper()


def stale_rows(path, ref):
    """Reference rows the preview puts at the stale position, found from the program text and
    the reference alone: after an M6 whose last motion before was an arc, every motion row
    until a block that names both X and Y (these programs are G90 throughout). Returns
    {row: (stale xy = last straight row's, true xy = the arc's end)}."""
    src = path.read_text().splitlines()
    assert not any("G91" in _words(ln) for ln in src)
    out = {}
    k = 1
    while k < len(ref):
        if ref[k][3] != ref[k - 1][3]:                     # the tool changed: an M6 between
            assert any("M6" in _words(src[j - 1])
                       for j in range(ref[k - 1][0] + 1, ref[k][0]))
            if ref[k - 1][1] == "ARC":
                last_line = max(j for j in range(k) if ref[j][1] != "ARC")
                stale, true = ref[last_line][2][:2], ref[k - 1][2][:2]
                while k < len(ref):
                    w = _words(src[ref[k][0] - 1])
                    if "X" in w and "Y" in w:
                        break
                    out[k] = (stale, true)
                    k += 1
        k += 1
    return out


def check_tool_change_after_arc(path, ours, ref):
    stale = stale_rows(path, ref)
    assert stale, "no row after a tool change that follows an arc"
    for k, (a, b) in enumerate(zip(ours, ref)):
        if k not in stale:
            assert row_mismatch(a, b) is None, (k, a, b)
            continue
        old, true = stale[k]
        assert old != pytest.approx(true, abs=1e-3)        # the quirk shows on this row
        assert b[2][:2] == pytest.approx(old, abs=1e-6)    # reference: the stale position
        assert a[2][:2] == pytest.approx(true, abs=1e-6)   # ours: the arc's true end
        same = (a[0], a[1], b[2][:2] + a[2][2:], a[3])
        assert row_mismatch(same, b) is None, (k, a, b)     # everything else equal


def check_thread_feeds(path, ours, ref):
    feeds = THREAD_FEEDS[path.name]
    seen = set()
    for k, (a, b) in enumerate(zip(ours, ref)):
        if a[0] in feeds and a[1] == "FEED":
            pitch, speed = feeds[a[0]]
            f_in_force = next(ref[j][2][3] for j in range(k - 1, -1, -1)
                              if ref[j][1] == "FEED" and ref[j][0] not in feeds)
            assert b[2][3] == pytest.approx(f_in_force, abs=1e-6)     # preview: F
            assert a[2][3] == pytest.approx(pitch * speed * 25.4, rel=1e-12)   # |K| x S
            b = (b[0], b[1], b[2][:3] + [a[2][3]], b[3])
            seen.add(a[0])
        assert row_mismatch(a, b) is None, (k, a, b)
    assert seen == set(feeds)


@needs_ref
def test_ncfiles_share_and_left_out_named(reference):
    progs = accepted(reference)
    assert len(progs) >= 40, [p.name for p in progs]
    assert set(LEFT_OUT) | EXPLAINED <= {p.name for p in progs}, "LinuxCNC rejects one"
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
    if path.name in EXPLAINED:
        ours = our_rows(parse_file(path).moves)
        assert len(ours) == len(ref)
        if path.name in TOOL_CHANGE_AFTER_ARC:
            check_tool_change_after_arc(path, ours, ref)
        else:
            check_thread_feeds(path, ours, ref)
        return
    if path.name in LEFT_OUT:
        word, _ = LEFT_OUT[path.name]
        with pytest.raises(GcodeError, match=word.replace(".", r"\.")):
            parse_file(path)
        return
    prog = parse_file(path)
    problems = compare(our_rows(prog.moves), ref)
    assert not problems, f"{path.name}:\n" + "\n".join(problems)
