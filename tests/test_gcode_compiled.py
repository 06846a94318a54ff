"""The compiled reader (sim.gcode.compiled) against the Reader it mirrors (sim.gcode.lexer):
on random lines -- words with numbers, parameters, expressions of every operator and
function, assignments, G/M codes, O-words, and broken text -- the compiled form gives the very
same Block (every field, values bit for bit, word columns) or, where the Reader raises, the
same error; lines that share a shape with other numbers give their own values; O-word
expressions give the Reader's value and end index. Whole programs give identical moves with
and without it."""
from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import sim.gcode.compiled as compiled
import sim.gcode.interp as interp
from sim.gcode import parse_string
from sim.gcode.compiled import FastReader
from sim.gcode.lexer import BlockError, Reader
from test_gcode_dialect import BINARY, UNARY

FIELDS = ("words", "g", "m", "assigns", "comment", "message", "oword", "text", "deleted",
          "percent", "n", "opos")
NAMED = {"loc": 0.25, "_glob": 3.0, "yscale": -1.5}
PARAMS = {1: 1.5, 2: -2.0, 5220: 1.0}


def readers():
    params, named = dict(PARAMS), dict(NAMED)

    def numbered(k):
        return 7.0 if k == 5420 else None
    return (Reader(params, named, named.get, numbered),
            FastReader(params, named, named.get, numbered))


def outcome(reader, raw):
    try:
        b = reader.read(raw, False)
    except BlockError as exc:
        return ("error", exc.message, exc.pos)
    return tuple(getattr(b, f) for f in FIELDS)


number = st.one_of(st.integers(-999, 999).map(str),
                   st.floats(-99, 99, allow_nan=False).map(lambda v: f"{v:.4f}"),
                   st.sampled_from(["1.", ".5", "-.25", "+3", "0", "007", "1e3", "1.2.3"]))
leaf = st.one_of(number, st.sampled_from(["#1", "#2", "#5220", "#5420", "#<loc>", "#<_glob>",
                                          "#<YScale>", "#<nope>", "#[1+1]", "#0", "#-1"]))


def _tree(children):
    return st.one_of(
        st.tuples(st.sampled_from(UNARY), children).map(lambda t: f"{t[0]}[{t[1]}]"),
        st.tuples(children, st.sampled_from(BINARY), children).map(
            lambda t: f"[{t[0]} {t[1]} {t[2]}]"),
        st.tuples(children, children).map(lambda t: f"ATAN[{t[0]}]/[{t[1]}]"),
        st.sampled_from(["EXISTS[#<loc>]", "EXISTS[#<nope>]", "[1e308*1e308]",
                         "ATAN[1e308*10]/[1]", "[1/0]", "SQRT[-1]"]),
        children.map(lambda c: f"-{c}"))


expr = st.recursive(leaf, _tree, max_leaves=5)
word = st.tuples(st.sampled_from("XYZFGMNSTPQRIJKDL@^ABO"), expr).map(lambda t: t[0] + t[1])
item = st.one_of(word, word, st.tuples(st.sampled_from(["#3", "#<loc>", "#<_new>", "#[2*2]",
                                                        "#<_x>", "#6000"]), expr).map(
    lambda t: f"{t[0]}={t[1]}"),
    st.sampled_from(["G1", "G0", "G2", "M3", "M6", "G17 G18", "(c)", "(msg, hi)", ";x",
                     "N10", "X1 X2", "o100 while [#1 LT 3]", "O<s> call [1] [#2]", "G1.5",
                     "M3.5", "%", "/", "$", "[", "]", "#", "X", " ", "o1 endwhile"]))
line = st.lists(item, min_size=1, max_size=5).map(lambda ws: " ".join(ws))


@pytest.fixture
def compile_at_once(monkeypatch):
    monkeypatch.setattr(compiled, "COMPILE_AFTER", 0)


@settings(max_examples=100, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.lists(line, min_size=1, max_size=6))
def test_compiled_lines_read_as_the_reader_reads_them(compile_at_once, lines):
    slow, fast = readers()
    for raw in lines + lines:            # the second time from the caches
        assert outcome(fast, raw) == outcome(slow, raw), raw


@settings(max_examples=40, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.lists(st.tuples(number, number, number), min_size=2, max_size=6))
def test_one_shape_many_numbers(compile_at_once, nums):
    slow, fast = readers()
    for k, (a, b, c) in enumerate(nums):
        raw = f"N{k}Y[#<yscale>*{b}]Z[#2*-{c}]F[{a}/{c}]"
        assert outcome(fast, raw) == outcome(slow, raw), raw


@settings(max_examples=80, deadline=None, suppress_health_check=list(HealthCheck))
@given(expr, st.sampled_from(["", "]", "X1", " LT 3]"]))
def test_o_word_expressions_as_the_reader(compile_at_once, e, tail):
    slow, fast = readers()
    text = ("O1WHILE[" + e + tail).upper().replace(" ", "")
    for _ in range(2):
        got = []
        for r in (slow, fast):
            r.start(text, 7)
            try:
                got.append((r.real(), r.i))
            except BlockError as exc:
                got.append(("error", exc.message, exc.pos))
        assert got[0] == got[1], text


LOOP = """G21 G90 F500
o<step> sub
  o1 if [[#1 MOD 3] EQ 0]
    G1 X[#2*COS[#1*7.2]] Y[#2*SIN[#1*7.2]] Z[-#1/50]
  o1 elseif [#1 GT 30]
    G0 X[#<_x> + 1] (far)
  o1 else
    G1 X#1 Y[#2 ** 2 MOD 7]
  o1 endif
o<step> endsub
#<i> = 0
o100 while [#<i> LT 50]
  o<step> call [#<i>] [10 + #<i>/10]
  #<i> = [#<i> + 1]
  o101 repeat [2]
    G91 G1 Z0.1
    G90
  o101 endrepeat
o100 endwhile
M2
"""


def test_whole_program_identical_with_and_without(monkeypatch):
    fast = parse_string(LOOP).moves
    monkeypatch.setattr(interp, "FastReader", Reader)
    slow = parse_string(LOOP).moves
    assert len(fast) == 50 + 100 and fast.tobytes() == slow.tobytes()
