"""Property tests of sim.gcode (hypothesis).

1. Random valid programs (lines, arcs in all planes with helices and extra turns, inch or mm)
   written by a small writer with LinuxCNC's lexical freedoms (spaces anywhere outside
   comments, lower case, packed words, leading '+', trailing '.', N words, comments, CRLF)
   parse back to exactly the moves the writer meant.
2. Random bytes, and random text over the G-code alphabet, never raise anything but
   GcodeError.
"""
from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim.gcode import CCW, CW, LINEAR, RAPID, GcodeError, parse_string

PLANES = {17: (0, 1, 2, "IJ"), 18: (2, 0, 1, "KI"), 19: (1, 2, 0, "JK")}
AX = "XYZ"


def fmt_number(v, draw):
    """A decimal string for v (<= 4 decimals) in one of the spellings LinuxCNC accepts."""
    s = f"{v:.4f}".rstrip("0")
    if float(s.rstrip(".") or 0) == 0:
        s = "0."
    if s.endswith("."):
        s = s if draw(st.booleans()) else s[:-1]      # '75.' or '75'
    if s.startswith("0.") and draw(st.booleans()):
        s = s[1:]                                     # '.5'
    elif s.startswith("-0.") and draw(st.booleans()):
        s = "-" + s[2:]                               # '-.5'
    if s in ("", "-", "."):
        s = "0"
    if not s.startswith("-") and draw(st.booleans()):
        s = "+" + s
    return s


def spaced(word, draw):
    """Insert spaces/tabs anywhere (LinuxCNC removes them before reading)."""
    if not draw(st.booleans()):
        return word
    k = draw(st.integers(0, len(word)))
    return word[:k] + draw(st.sampled_from([" ", "\t", "  "])) + word[k:]


@st.composite
def programs(draw):
    inch = draw(st.booleans())
    scale = 25.4 if inch else 1.0
    cur = [0.0, 0.0, 0.0]
    lines = ["G20" if inch else "G21", "G90 G94 G17"]
    expect = []
    feed = None
    plane = 17
    n = draw(st.integers(1, 40))
    coord = st.integers(-20000, 20000).map(lambda k: k / 100.0)   # exact 2-decimal values
    for _ in range(n):
        kind = draw(st.sampled_from(["rapid", "linear", "linear", "linear", "arc"]))
        words = []
        if kind in ("rapid", "linear"):
            target = list(cur)
            axes = draw(st.lists(st.sampled_from(AX), min_size=1, max_size=3, unique=True))
            for a in axes:
                target[AX.index(a)] = draw(coord)
            words.append("G0" if kind == "rapid" else draw(st.sampled_from(["G1", "G01"])))
            for a in AX:
                if a in axes:
                    words.append(a + fmt_number(target[AX.index(a)], draw))
            if kind == "linear" and (feed is None or draw(st.booleans())):
                feed = draw(st.integers(1, 5000))
                words.append("F" + fmt_number(float(feed), draw))
            expect.append((RAPID if kind == "rapid" else LINEAR, target, None, 0, plane,
                           0.0 if kind == "rapid" else feed * scale))
            cur = target
        else:
            p = draw(st.sampled_from([17, 18, 19]))
            if p != plane:
                words.append(f"G{p}")
                plane = p
            a, b, nrm, letters = PLANES[p]
            r = draw(st.integers(50, 5000)) / 100.0
            t0 = draw(st.integers(0, 359))
            t1 = draw(st.integers(0, 359))
            # centre from the start, rounded to what the writer prints
            ci = round(-r * math.cos(math.radians(t0)), 4)
            cj = round(-r * math.sin(math.radians(t0)), 4)
            center = list(cur)
            center[a] += ci
            center[b] += cj
            rr = math.hypot(ci, cj)
            target = list(cur)
            target[a] = round(center[a] + rr * math.cos(math.radians(t1)), 4)
            target[b] = round(center[b] + rr * math.sin(math.radians(t1)), 4)
            if draw(st.booleans()):
                target[nrm] = draw(coord)                    # a helix
            turns = draw(st.sampled_from([0, 0, 0, 1, 2]))
            g = draw(st.sampled_from([2, 3]))
            words.append(f"G{g}")
            for ax in AX:
                if ax != AX[nrm] or target[nrm] != cur[nrm] or draw(st.booleans()):
                    words.append(ax + fmt_number(target[AX.index(ax)], draw))
            words.append(letters[0] + fmt_number(ci, draw))
            words.append(letters[1] + fmt_number(cj, draw))
            if turns:
                words.append(f"P{turns + 1}")
            if feed is None:
                feed = draw(st.integers(1, 5000))
                words.append(f"F{feed}")
            center[nrm] = cur[nrm]
            expect.append((CW if g == 2 else CCW, target, center, turns, p, feed * scale))
            cur = target
        if draw(st.booleans()):
            words = draw(st.permutations(words))   # word order does not matter
        if draw(st.integers(0, 5)) == 0:
            words.insert(draw(st.integers(0, len(words))), "(note)")
        sep = "" if draw(st.booleans()) else " "
        text = sep.join(spaced(w, draw) for w in words)
        if draw(st.booleans()):
            text = text.lower()
        if draw(st.integers(0, 3)) == 0:
            text = f"N{draw(st.integers(1, 99999))} " + text
        lines.append(text)
    lines.append(draw(st.sampled_from(["M2", "M30", "m30"])))
    eol = draw(st.sampled_from(["\n", "\r\n"]))
    return eol.join(lines) + eol, expect, scale


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(programs())
def test_written_programs_round_trip(case):
    text, expect, scale = case
    prog = parse_string(text)
    m = prog.moves
    assert len(m) == len(expect), text
    for k, (kind, end, center, turns, plane, feed) in enumerate(expect):
        assert m["kind"][k] == kind, (k, text)
        assert np.allclose(m["end"][k], np.array(end) * scale, rtol=0, atol=1e-9), (k, text)
        assert m["line"][k] == k + 3
        if kind >= CW:
            assert np.allclose(m["center"][k], np.array(center) * scale, rtol=0, atol=1e-9)
            assert m["turns"][k] == turns and m["plane"][k] == plane
        if kind != RAPID:
            assert m["feed"][k] == feed
    assert np.array_equal(m["start"][1:], m["end"][:-1])


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_raise_only_gcode_errors(data):
    try:
        parse_string(data.decode("utf-8", errors="replace"))
    except GcodeError as exc:
        assert "internal error" not in str(exc)


ALPHABET = "GXYZFIJKRPQLNMTSOHD0123456789.+-[]#<>=()/;% \t\r\nabcsinmod*"


@settings(max_examples=200, deadline=None)
@given(st.text(alphabet=ALPHABET, max_size=300), st.booleans(), st.booleans())
def test_random_gcode_text_raises_only_gcode_errors(text, lenient, keep_going):
    try:
        parse_string(text + "\nM2\n", lenient=lenient, keep_going=keep_going)
    except GcodeError as exc:
        assert exc.errors and all(e.line is not None for e in exc.errors)
        assert not any("internal error" in e.message for e in exc.errors), exc.lines()


def test_deeply_nested_expression_is_an_error_not_a_crash():
    try:
        parse_string("G0 X" + "[" * 5000 + "1" + "]" * 5000 + "\nM2\n")
    except GcodeError as exc:
        assert exc.line == 1
