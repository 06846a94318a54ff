"""Reading one G-code block (line) the way LinuxCNC's RS274NGC interpreter reads it.

LinuxCNC removes spaces and tabs outside comments before it parses a line (``X4 0`` is
``X40``; ``N0001 00`` is the line number 100), ignores case outside comments, allows ``( )``
comments anywhere (not nested) and a ``;`` comment to the end of the line, takes ``/`` at the
start of a block as block delete, ``%`` lines as program delimiters and ``O`` words as
program-flow control. Values are numbers, ``#n`` / ``#<name>`` parameters, ``[ ]`` expressions
and unary functions (``SIN[...]``, ``ATAN[a]/[b]``).

This module turns one raw line into a :class:`Block` (letters with values, G and M codes,
parameter assignments, comment, message). It knows nothing about machine state except the
parameter values it reads.
"""
from __future__ import annotations

import math
import re

from cam.errors import InputError


class GcodeError(InputError):
    """A syntax or semantic error in a G-code program (``FILE:LINE:COL: message``).

    ``errors`` holds every error found (more than one only with ``keep_going``).
    """

    def __init__(self, message, file=None, line=None, col=None, errors=None):
        super().__init__(message, file=file, line=line, col=col)
        self.errors = list(errors) if errors else [self]

    def __str__(self) -> str:
        base = super().__str__()
        if len(self.errors) > 1:
            base += f" (and {len(self.errors) - 1} more errors)"
        return base

    def lines(self) -> list[str]:
        """One ``FILE:LINE:COL: message`` string per error."""
        return [InputError.__str__(e) for e in self.errors]


class BlockError(Exception):
    """Internal: an error inside a block, with the index into the cleaned text."""

    def __init__(self, message, pos=None):
        super().__init__(message)
        self.message = message
        self.pos = pos


_WS = {ord(" "): None, ord("\t"): None, ord("\r"): None, ord("\v"): None, ord("\f"): None}
_SIMPLE_WORDS = re.compile(r"(?:[A-Z][-+]?(?:\d+\.?\d*|\.\d+))*")
_SIMPLE_WORD = re.compile(r"([A-Z])([-+]?(?:\d+\.?\d*|\.\d+))")
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)")
_NAME = re.compile(r"<([^>]*)>")

# G codes (value * 10) -> modal group; LinuxCNC's groups
G_GROUP = {
    0: 1, 10: 1, 20: 1, 30: 1, 40: 0, 50: 1, 51: 1, 52: 1, 53: 0, 70: 15, 80: 15,
    100: 0, 170: 2, 171: 2, 180: 2, 181: 2, 190: 2, 191: 2, 200: 6, 210: 6,
    280: 0, 281: 0, 300: 0, 301: 0, 330: 1, 331: 1, 382: 1, 383: 1, 384: 1, 385: 1,
    400: 7, 410: 7, 411: 7, 420: 7, 421: 7, 430: 8, 431: 8, 432: 8, 490: 8,
    530: 0, 540: 12, 550: 12, 560: 12, 570: 12, 580: 12, 590: 12, 591: 12, 592: 12, 593: 12,
    610: 13, 611: 13, 640: 13, 730: 1, 740: 1, 760: 1, 800: 1, 810: 1, 820: 1, 830: 1, 840: 1,
    850: 1, 860: 1, 870: 1, 880: 1, 890: 1, 900: 3, 901: 4, 910: 3, 911: 4,
    920: 0, 921: 0, 922: 0, 923: 0, 930: 5, 940: 5, 950: 5, 960: 14, 970: 14, 980: 10, 990: 10,
}
M_GROUP = {0: 4, 1: 4, 2: 4, 30: 4, 60: 4, 3: 7, 4: 7, 5: 7, 6: 6, 61: 6, 7: 8, 8: 8, 9: 8,
           48: 9, 49: 9, 50: 9, 51: 9, 52: 9, 53: 9, 62: 5, 63: 5, 64: 5, 65: 5, 66: 5, 67: 5,
           68: 5, 70: 7, 71: 7, 72: 7, 73: 7, 19: 7, 98: 10, 99: 4}

# letters that may carry a value in a block (LinuxCNC's set), with those we simulate
AXIS_LETTERS = "XYZ"
KNOWN_LETTERS = set("ABCDEFGHIJKLMNPQRSTUVWXYZ@^")   # @ polar radius, ^ polar angle (deg)
TOLERANCE_EQUAL = 0.0001       # LinuxCNC: EQ / NE compare within this

def _checked(name, ok, f):
    def g(v):
        if not ok(v):
            raise BlockError(name)
        return f(v)
    return g


def _round(v):
    """LinuxCNC's ROUND: (int)(v +- 0.5), i.e. half away from zero, truncated to an int."""
    r = v + (-0.5 if v < 0.0 else 0.5)
    return float(math.trunc(r))


_UNARY = {"ABS": abs,
          "ACOS": _checked("argument to ACOS out of range", lambda v: -1.0 <= v <= 1.0,
                           lambda v: math.acos(v) * 180.0 / math.pi),
          "ASIN": _checked("argument to ASIN out of range", lambda v: -1.0 <= v <= 1.0,
                           lambda v: math.asin(v) * 180.0 / math.pi),
          "COS": lambda v: math.cos(v * math.pi / 180.0), "EXP": math.exp,
          "FIX": math.floor, "FUP": math.ceil,
          "LN": _checked("zero or negative argument to LN", lambda v: v > 0.0, math.log),
          "ROUND": _round,
          "SIN": lambda v: math.sin(v * math.pi / 180.0),
          "SQRT": _checked("negative argument to SQRT", lambda v: v >= 0.0, math.sqrt),
          "TAN": lambda v: math.tan(v * math.pi / 180.0)}
_UNARY_NAMES = sorted(list(_UNARY) + ["ATAN", "EXISTS"], key=len, reverse=True)
# binary operators by precedence (LinuxCNC: ** highest, then * / MOD, + -, relational, logical)
_BINOPS = [("**", 4), ("*", 3), ("/", 3), ("MOD", 3), ("+", 2), ("-", 2),
           ("EQ", 1), ("NE", 1), ("GT", 1), ("GE", 1), ("LT", 1), ("LE", 1),
           ("AND", 0), ("OR", 0), ("XOR", 0)]


def _binop(op, a, b):
    if op == "**":
        if a < 0.0 and math.floor(b) != b:
            raise BlockError("attempt to raise negative to non-integer power")
        return math.pow(a, b)
    if op == "*":
        return a * b
    if op == "/":
        if b == 0:
            raise BlockError("attempt to divide by zero")
        return a / b
    if op == "MOD":                       # LinuxCNC: always a non-negative answer
        r = math.fmod(a, b) if b else math.nan
        return r + abs(b) if r < 0.0 else r
    if op == "+":
        return a + b
    if op == "-":
        return a - b
    if op == "EQ":
        return float(abs(a - b) < TOLERANCE_EQUAL)
    if op == "NE":
        return float(abs(a - b) >= TOLERANCE_EQUAL)
    if op == "GT":
        return float(a > b)
    if op == "GE":
        return float(a >= b)
    if op == "LT":
        return float(a < b)
    if op == "LE":
        return float(a <= b)
    if op == "AND":
        return float(a != 0 and b != 0)
    if op == "OR":
        return float(a != 0 or b != 0)
    return float((a != 0) != (b != 0))  # XOR


class Block:
    """One parsed line: ``words`` letter -> (value, pos), ``g`` and ``m`` lists of
    (code*10 for G / code for M, pos), ``assigns`` [(key, value)], ``comment``, ``message``,
    ``oword`` (text) and ``text`` (the cleaned, upper-case line)."""

    __slots__ = ("words", "g", "m", "assigns", "comment", "message", "oword", "text",
                 "deleted", "percent", "n", "opos", "comments")

    def __init__(self):
        self.words = {}
        self.g = []
        self.m = []
        self.assigns = []
        self.comment = None
        self.message = None
        self.oword = None
        self.opos = 0
        self.comments = ()
        self.text = ""
        self.deleted = False
        self.percent = False
        self.n = None


def clean_line(raw: str) -> tuple[str, list[str], str | None]:
    """Remove comments and whitespace and upper-case what is left.

    Returns (text, comments, semicolon_comment). Raises BlockError for a nested or unclosed
    ``(`` comment (LinuxCNC rejects both)."""
    if "(" not in raw and ";" not in raw and ")" not in raw:
        return raw.translate(_WS).upper(), [], None
    out = []
    comments = []
    semi = None
    i, n = 0, len(raw)
    while i < n:
        c = raw[i]
        if c == "(":
            j = raw.find(")", i + 1)
            if j < 0:
                raise BlockError("unclosed comment found", _clean_pos(raw, i))
            body = raw[i + 1:j]
            if "(" in body:
                raise BlockError("nested comment found", _clean_pos(raw, i))
            comments.append(body)
            i = j + 1
            continue
        if c == ";":
            semi = raw[i + 1:]
            break
        out.append(c)
        i += 1
    return "".join(out).translate(_WS).upper(), comments, semi


def _clean_pos(raw, i):
    return -1 - i  # negative: a column in the raw line (see column_of)


def column_of(raw: str, pos: int | None) -> int | None:
    """1-based column in the raw line of index ``pos`` of the cleaned text (or a raw index
    encoded as ``-1 - i``)."""
    if pos is None:
        return None
    if pos < 0:
        return -pos
    k = 0
    i, n = 0, len(raw)
    while i < n:
        c = raw[i]
        if c == "(":
            j = raw.find(")", i + 1)
            i = n if j < 0 else j + 1
            continue
        if c == ";":
            break
        if c in " \t\r\v\f":
            i += 1
            continue
        if k == pos:
            return i + 1
        k += 1
        i += 1
    return min(i, n) + 1 if n else 1


class Reader:
    """Reads the cleaned text of one block. ``params`` is the interpreter's numbered
    parameter dict, ``named`` the named ones."""

    def __init__(self, params: dict, named: dict, lookup=None, numbered=None):
        self.params = params
        self.named = named
        # lookup(name) -> value or None: scoped and system named parameters (the
        # interpreter's); numbered(key) -> value or None: computed numbered ones
        self.lookup = lookup if lookup is not None else named.get
        self.numbered = numbered

    # ---- public
    def read(self, raw: str, block_delete: bool) -> Block:
        b = Block()
        text, comments, semi = clean_line(raw)
        b.text = text
        if comments:
            b.comments = comments
            last = comments[-1]
            b.comment = last
            for c in comments:
                s = c.lstrip()
                if s[:4].upper() == "MSG,":
                    b.message = s[4:].strip()
        if not text:
            return b
        i = 0
        if text[0] == "/":
            if block_delete:
                b.deleted = True
                return b
            i = 1
            if len(text) == 1:
                return b
        if text == "%":
            b.percent = True
            return b
        if text[i] != "O" and _SIMPLE_WORDS.fullmatch(text, i):
            for m in _SIMPLE_WORD.finditer(text, i):
                self._store(b, m.group(1), float(m.group(2)), m.start(), first=(m.start() == i))
            return b
        self.s = text
        self.i = i
        first = True
        while self.i < len(text):
            c = text[self.i]
            pos = self.i
            if c == "#":
                self.i += 1
                key = self._param_key()
                if self._peek() != "=":
                    raise BlockError("equal sign missing in parameter setting", self.i)
                self.i += 1
                b.assigns.append((key, self._real()))
            elif c == "O" and first:
                b.oword = text[self.i:]
                b.opos = self.i
                self.i = len(text)
            elif "A" <= c <= "Z" or c == "@" or c == "^":
                self.i += 1
                if self.i >= len(text):
                    raise BlockError(f"missing value after {c} word", pos)
                v = self._real()
                self._store(b, c, v, pos, first)
            else:
                raise BlockError(f"bad character '{c}' used", pos)
            first = False
        return b

    def _store(self, b: Block, letter: str, v: float, pos: int, first: bool):
        if letter == "G":
            code = round(v * 10)
            grp = G_GROUP.get(code)
            if abs(v * 10 - code) > 1e-4 or grp is None:
                raise BlockError(f"unknown G code G{_fmt(v)}", pos)
            for k, (other, _) in enumerate(b.g):
                if G_GROUP[other] == grp:
                    if grp == 1 and 800 in (code, other):   # LinuxCNC drops G80 beside
                        if code != 800:                      # another motion code
                            b.g[k] = (code, pos)
                        return
                    raise BlockError(f"two G codes from the same modal group: "
                                     f"{_gname(other)} and {_gname(code)}", pos)
            b.g.append((code, pos))
        elif letter == "M":
            code = round(v)
            if abs(v - code) > 1e-4:
                raise BlockError(f"non-integer value for M word M{_fmt(v)}", pos)
            grp = M_GROUP.get(code)
            if grp is not None and grp != 8:
                for other, _ in b.m:
                    if M_GROUP.get(other) == grp:
                        raise BlockError(f"two M codes from the same modal group: "
                                         f"M{other} and M{code}", pos)
            b.m.append((code, pos))
        elif letter == "N":
            if not first:
                raise BlockError("line number (N word) must be the first word of a block", pos)
            b.n = v
        elif letter not in KNOWN_LETTERS:
            raise BlockError(f"unknown word starting with {letter}", pos)
        else:
            if letter in b.words:
                raise BlockError(f"multiple {letter} words on one line", pos)
            b.words[letter] = (v, pos)

    # ---- values
    def _peek(self):
        return self.s[self.i] if self.i < len(self.s) else ""

    def _real(self) -> float:
        """A value; like LinuxCNC, a NaN or infinite value is an error wherever it appears."""
        pos = self.i
        v = self._value()
        if not math.isfinite(v):
            raise BlockError("calculation resulted in 'not a number'" if v != v else
                             "calculation resulted in 'infinity'", pos)
        return v

    def _value(self) -> float:
        s, i = self.s, self.i
        c = s[i] if i < len(s) else ""
        if c == "[":
            self.i += 1
            v = self._expr()
            return v
        if c == "#":
            self.i += 1
            return self._param_value()
        if c.isalpha():
            return self._unary()
        if c in "+-" and i + 1 < len(s) and (s[i + 1] in "#[+-" or s[i + 1].isalpha()):
            self.i += 1                      # LinuxCNC accepts a sign before #1, [..], SIN[..]
            v = self._real()
            return -v if c == "-" else v
        m = _NUMBER.match(s, i)
        if not m:
            raise BlockError("bad number format", i)
        self.i = m.end()
        return float(m.group())

    def _param_key(self):
        s = self.s
        if self._peek() == "<":
            m = _NAME.match(s, self.i)
            if not m:
                raise BlockError("named parameter not terminated", self.i)
            self.i = m.end()
            return m.group(1).lower()
        pos = self.i
        v = self._real()
        k = round(v)
        if abs(v - k) > 1e-4 or k < 1 or k > 5601:
            raise BlockError(f"parameter number #{_fmt(v)} out of range", pos)
        return k

    def _param_value(self):
        pos = self.i
        key = self._param_key()
        if isinstance(key, str):
            v = self.lookup(key)
            if v is None:
                raise BlockError(f"named parameter #<{key}> not defined", pos)
            return v
        if self.numbered is not None:
            v = self.numbered(key)
            if v is not None:
                return v
        return self.params.get(key, 0.0)

    def start(self, text: str, i: int):
        """Read values from ``text`` at index ``i`` (O-word lines)."""
        self.s = text
        self.i = i

    def real(self) -> float:
        """One value at the current index (a number, parameter, expression or function)."""
        return self._real()

    def _unary(self):
        s, i = self.s, self.i
        for name in _UNARY_NAMES:
            if s.startswith(name, i):
                self.i = i + len(name)
                if name == "EXISTS":
                    if s[self.i:self.i + 2] != "[#" or "]" not in s[self.i:]:
                        raise BlockError("EXISTS needs [#<name>]", self.i)
                    self.i += 2
                    m = _NAME.match(s, self.i)
                    if not m or self._peek_at(m.end()) != "]":
                        raise BlockError("EXISTS needs [#<name>]", self.i)
                    self.i = m.end() + 1
                    return float(self.lookup(m.group(1).lower()) is not None)
                if self._peek() != "[":
                    raise BlockError(f"left bracket missing after {name}", self.i)
                self.i += 1
                a = self._expr()
                if name == "ATAN":
                    if s[self.i:self.i + 2] != "/[":
                        raise BlockError("slash missing after first ATAN argument", self.i)
                    self.i += 2
                    b = self._expr()
                    return math.degrees(math.atan2(a, b))
                try:
                    return float(_UNARY[name](a))
                except BlockError as exc:
                    exc.pos = i
                    raise
                except (ValueError, OverflowError):
                    raise BlockError(f"argument out of range for {name}", i) from None
        raise BlockError(f"unknown word or function at '{s[i:i + 6]}'", i)

    def _peek_at(self, j):
        return self.s[j] if j < len(self.s) else ""

    def _expr(self) -> float:
        """After '[': parse to the matching ']' with LinuxCNC precedence."""
        vals = [self._real()]
        ops = []
        s = self.s
        while True:
            if self.i >= len(s):
                raise BlockError("unclosed expression", self.i)
            if s[self.i] == "]":
                self.i += 1
                break
            for op, prec in _BINOPS:
                if s.startswith(op, self.i):
                    self.i += len(op)
                    break
            else:
                raise BlockError("unknown operation", self.i)
            while ops and ops[-1][1] >= prec:
                o, _ = ops.pop()
                b2 = vals.pop()
                vals.append(self._apply(o, vals.pop(), b2))
            ops.append((op, prec))
            vals.append(self._real())
        while ops:
            o, _ = ops.pop()
            b2 = vals.pop()
            vals.append(self._apply(o, vals.pop(), b2))
        return vals[0]

    def _apply(self, op, a, b):
        try:
            return float(_binop(op, a, b))
        except BlockError as exc:
            exc.pos = self.i if exc.pos is None else exc.pos
            raise
        except (OverflowError, ValueError, ZeroDivisionError, TypeError):
            raise BlockError(f"arithmetic error in '{op}'", self.i) from None


def _gname(code: int) -> str:
    return f"G{code // 10}" + (f".{code % 10}" if code % 10 else "")


def _fmt(v: float) -> str:
    return f"{v:g}"
