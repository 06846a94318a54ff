"""Blocks and expressions compiled once into generated Python, for lines that are read again
and again (loop bodies, subroutines) or that share one shape (generated programs whose lines
differ only in their numbers, such as ``Y[#<yscale>*-56.12]Z[#<zscale>*-27.725]``).

:class:`~sim.gcode.lexer.Reader` stays the definition of what a line means: this module
mirrors its grammar step for step (the same precedence, the same finiteness checks on the same
operands, the same helper functions for every operator and function) and is used only where
it succeeds. Any error while compiling or evaluating makes the caller re-read the line with
the Reader, which then raises its own exact message and column. No state is changed while a
compiled line is evaluated (values are only read), so falling back is always safe.

A line is compiled on its *shape*: the cleaned text with every unsigned number replaced by
:data:`HOLE` (``<names>`` kept as written). The compiled block takes the line's numbers as a
list of floats. O-word expressions are compiled on their own text (numbers as constants).
Compiling costs more than reading a line once, so a shape or an O-word expression is
compiled only when it has been met COMPILE_AFTER times.
"""
from __future__ import annotations

import math
import re
from itertools import accumulate

from sim.gcode.lexer import (_BINOPS, _NAME, _NUMBER, _UNARY, _UNARY_NAMES, KNOWN_LETTERS, Block,
                             BlockError, Reader, _binop, clean_line)

HOLE = "\0"
LINE_CACHE = 1 << 16         # raw lines remembered (the dict is emptied when full)
COMPILE_AFTER = 8            # a shape is compiled when met the 9th time (compiling costs)
# unsigned numbers as Reader's _NUMBER reads them, and <names> (kept in the shape)
_SPLIT = re.compile(r"(<[^>]*>|\d+\.?\d*|\.\d+)")
_SPLIT_PLAIN = re.compile(r"(\d+\.?\d*|\.\d+)")
_NAME_DIGIT = re.compile(r"<[^>\d]*\d")


class CompileError(Exception):
    """The line cannot be compiled (the Reader reports why)."""


def split_shape(text: str):
    """(shape, number strings) of a cleaned line."""
    if "<" not in text or not _NAME_DIGIT.search(text):
        parts = _SPLIT_PLAIN.split(text)          # no digit inside a <name>
        return HOLE.join(parts[0::2]), parts[1::2]
    parts = _SPLIT.split(text)
    out = [parts[0]]
    nums = []
    for k in range(1, len(parts), 2):
        tok = parts[k]
        if tok[0] == "<":
            out.append(tok)
        else:
            nums.append(tok)
            out.append(HOLE)
        out.append(parts[k + 1])
    return "".join(out), nums


def _fin(v):
    if v - v != 0.0:                  # inf or nan: the Reader raises
        raise BlockError("not finite")
    return v


def _undefined():
    raise BlockError("undefined")


def _div(a, b):
    if b == 0:
        raise BlockError("divide by zero")
    return a / b


def _bin(op, a, b):
    return float(_binop(op, a, b))


def _atan(a, b):
    return math.degrees(math.atan2(a, b))


class Compiler:
    """Compiles the Reader's grammar into Python: a block into one function of the line's
    numbers ``n`` returning its values, an expression into ``lambda n: ...``. ``lookup(name)``,
    ``numbered(key)`` and ``params`` are the Reader's; the generated code calls them and the
    same operator and function helpers as the Reader (names are inserted with repr, numbers
    as float reprs or ``n[k]``)."""

    def __init__(self, lookup, numbered, params):
        def number(v):
            k = round(v)
            if abs(v - k) > 1e-4 or k < 1 or k > 5601:
                raise BlockError("parameter out of range")
            return k

        def value(v):
            return at(number(v))

        def at(k):
            x = numbered(k) if numbered is not None else None
            return params.get(k, 0.0) if x is None else x
        self.ns = {"_lookup": lookup, "_key": number, "_num": value, "_at": at, "_fin": _fin,
                   "_undefined": _undefined, "_div": _div, "_bin": _bin, "_atan": _atan,
                   "_U": _UNARY, "__builtins__": {"float": float}}

    def _make(self, src):
        try:
            return eval(compile(src, "<g-code>", "eval"), self.ns)
        except Exception:          # too deeply nested for Python's compiler, ...
            raise CompileError from None

    # ---- blocks
    def block(self, s: str, i: int):
        """The function ``build(n, b, e, text, store)`` that fills Block ``b`` for the line
        whose numbers are ``n``, ``e[k]`` being the length of the first k number strings
        (a text index is the shape's minus the holes before plus ``e`` of them) and ``store``
        the Reader's ``_store``. Words the Reader stores plainly (not G, M, N) are written
        straight into ``b.words``; a repeated letter or an unknown one is left to the
        Reader."""
        self.s = s
        self.h = 0
        body = []
        first = True
        n = len(s)
        seen = set()
        while i < n:
            c = s[i]
            at = f"{i - self.h} + e[{self.h}]"
            if c == "#":
                i, (kind, key) = self._param_key(i + 1)
                if i >= n or s[i] != "=":
                    raise CompileError
                i, val = self._real(i + 1)
                key = repr(key) if kind == "name" else f"_key({key})"
                body.append(f"b.assigns.append(({key}, {val}))")
            elif c == "O" and first:
                body.append(f"b.opos = {at}")
                body.append("b.oword = text[b.opos:]")
                i = n
            elif "A" <= c <= "Z" or c == "@" or c == "^":
                if i + 1 >= n:
                    raise CompileError
                i, val = self._real(i + 1)
                if c in "GM":
                    body.append(f"store(b, {c!r}, {val}, {at}, {first})")
                elif c == "N":
                    if not first:
                        raise CompileError
                    body.append(f"b.n = {val}")
                else:
                    if c in seen or c not in KNOWN_LETTERS:
                        raise CompileError
                    seen.add(c)
                    body.append(f"b.words[{c!r}] = ({val}, {at})")
            else:
                raise CompileError
            first = False
        src = "def build(n, b, e, text, store):\n" + "".join(f" {ln}\n" for ln in body or ["pass"])
        ns = dict(self.ns)
        try:
            exec(compile(src, "<g-code>", "exec"), ns)
        except Exception:          # too deeply nested for Python's compiler, ...
            raise CompileError from None
        return ns["build"]

    def expression(self, s: str, i: int):
        """(end index, function) of the value at index ``i`` of text ``s``."""
        self.s = s
        self.h = 0
        i, src = self._real(i)
        return i, self._make("lambda n: " + src)

    # ---- values (mirroring Reader._real, _value, _expr, _unary, _param_*)
    def _real(self, i):
        i, src, finite = self._value(i)
        return i, (src if finite else f"_fin({src})")

    def _value(self, i):
        """(next index, source, known finite)."""
        s = self.s
        c = s[i] if i < len(s) else ""
        if c == "[":
            i, src = self._expr(i + 1)
            return i, src, False
        if c == "#":
            i, src = self._param_value(i + 1)
            return i, src, False
        if c.isalpha():
            i, src = self._unary(i)
            return i, src, False
        if c == HOLE:
            self.h += 1
            return i + 1, f"n[{self.h - 1}]", True
        if c in "+-" and i + 1 < len(s):
            d = s[i + 1]
            if d in "#[+-" or d.isalpha():
                i, src = self._real(i + 1)
                return i, (f"(-{src})" if c == "-" else src), True
            if d == HOLE:
                self.h += 1
                return i + 2, (f"(-n[{self.h - 1}])" if c == "-" else f"n[{self.h - 1}]"), True
        m = _NUMBER.match(s, i)
        if not m:
            raise CompileError
        v = float(m.group())
        if not math.isfinite(v):
            raise CompileError
        return m.end(), f"({v!r})", True

    def _param_key(self, i):
        """(next index, ("name", name) or ("number", source of the number's value))."""
        s = self.s
        if i < len(s) and s[i] == "<":
            m = _NAME.match(s, i)
            if not m:
                raise CompileError
            return m.end(), ("name", m.group(1).lower())
        i, src = self._real(i)
        return i, ("number", src)

    def _param_value(self, i):
        i, (kind, key) = self._param_key(i)
        if kind == "name":
            return i, f"(_v if (_v := _lookup({key!r})) is not None else _undefined())"
        try:
            v = float(key.strip("()"))         # a constant: #1, #5220
        except ValueError:
            return i, f"_num({key})"
        k = round(v)
        if abs(v - k) > 1e-4 or k < 1 or k > 5601:
            raise CompileError
        return i, f"_at({k})"

    def _unary(self, i):
        s = self.s
        for name in _UNARY_NAMES:
            if s.startswith(name, i):
                i += len(name)
                if name == "EXISTS":
                    if s[i:i + 2] != "[#" or "]" not in s[i:]:
                        raise CompileError
                    m = _NAME.match(s, i + 2)
                    if not m or s[m.end():m.end() + 1] != "]":
                        raise CompileError
                    return m.end() + 1, f"float(_lookup({m.group(1).lower()!r}) is not None)"
                if s[i:i + 1] != "[":
                    raise CompileError
                i, a = self._expr(i + 1)
                if name == "ATAN":
                    if s[i:i + 2] != "/[":
                        raise CompileError
                    i, b = self._expr(i + 2)
                    return i, f"_atan({a}, {b})"
                return i, f"float(_U[{name!r}]({a}))"
        raise CompileError

    def _expr(self, i):
        """After '[': to the matching ']' with the Reader's precedence."""
        s = self.s
        i, src = self._real(i)
        vals = [src]
        ops = []
        while True:
            if i >= len(s):
                raise CompileError
            if s[i] == "]":
                i += 1
                break
            for op, prec in _BINOPS:
                if s.startswith(op, i):
                    i += len(op)
                    break
            else:
                raise CompileError
            while ops and ops[-1][1] >= prec:
                o, _ = ops.pop()
                b2 = vals.pop()
                vals.append(_combine(o, vals.pop(), b2))
            ops.append((op, prec))
            i, src = self._real(i)
            vals.append(src)
        while ops:
            o, _ = ops.pop()
            b2 = vals.pop()
            vals.append(_combine(o, vals.pop(), b2))
        return i, vals[0]


def _combine(op, a, b):
    """The source of ``a op b`` (Reader._apply: float(_binop(op, a, b)))."""
    if op in ("*", "+", "-"):
        return f"({a} {op} {b})"
    if op == "/":
        return f"_div({a}, {b})"
    return f"_bin({op!r}, {a}, {b})"


_SLOW = "slow"
_PENDING = "pending"


class FastReader(Reader):
    """A :class:`Reader` that evaluates lines compiled by :class:`Compiler` where it can: a
    line's shape is compiled once it has been met COMPILE_AFTER times, a raw line's cleaning
    and numbers are remembered, and O-word expressions are compiled on their text. Anything
    the compiled form cannot do (an error, a NUL in the text, ``/`` or ``%`` lines) goes to
    the Reader."""

    def __init__(self, params: dict, named: dict, lookup=None, numbered=None):
        super().__init__(params, named, lookup, numbered)
        self.compiler = Compiler(self.lookup, self.numbered, self.params)
        self._lines = {}
        self._shapes = {}
        self._exprs = {}

    def read(self, raw: str, block_delete: bool) -> Block:
        plan = self._lines.get(raw)
        if plan is None or plan is _PENDING:
            plan = self._plan(raw)
            if len(self._lines) >= LINE_CACHE:
                self._lines.clear()
            self._lines[raw] = plan
        if plan is _SLOW or plan is _PENDING:
            return Reader.read(self, raw, block_delete)
        text, comments, build, n, extra = plan
        b = Block()
        b.text = text
        if comments:
            b.comments = comments
            b.comment = comments[-1]
            for c in comments:
                c = c.lstrip()
                if c[:4].upper() == "MSG,":
                    b.message = c[4:].strip()
        try:
            build(n, b, extra, text, self._store)
        except Exception:
            return Reader.read(self, raw, block_delete)
        return b

    def _plan(self, raw):
        try:
            text, comments, _ = clean_line(raw)
        except BlockError:
            return _SLOW
        if not text or text[0] in "/%" or HOLE in text:
            return _SLOW
        shape, nums = split_shape(text)
        compiled = self._shapes.get(shape, 0)
        if compiled.__class__ is int:
            if compiled < COMPILE_AFTER:
                if len(self._shapes) >= LINE_CACHE:
                    self._shapes.clear()
                self._shapes[shape] = compiled + 1
                return _PENDING
            try:
                compiled = self.compiler.block(shape, 0)
            except (CompileError, RecursionError):
                compiled = _SLOW
            self._shapes[shape] = compiled
        if compiled is _SLOW:
            return _SLOW
        try:
            n = list(map(float, nums))
        except ValueError:
            return _SLOW
        if len(text) > 300:
            total = sum(n)
            if total - total != 0.0:               # a number too long for a double
                return _SLOW
        return text, comments, compiled, n, list(accumulate(map(len, nums), initial=0))

    def real(self) -> float:
        """One value at the current index (O-word lines), compiled on its text."""
        key = (self.s, self.i)
        hit = self._exprs.get(key, 0)
        if hit.__class__ is int:
            if hit < COMPILE_AFTER:
                if len(self._exprs) >= LINE_CACHE:
                    self._exprs.clear()
                self._exprs[key] = hit + 1
                return self._real()
            try:
                if HOLE in self.s:
                    raise CompileError
                end, f = self.compiler.expression(self.s, self.i)
                hit = (f, end)
            except (CompileError, RecursionError):
                hit = False
            self._exprs[key] = hit
        if hit:
            f, end = hit
            try:
                v = f(None)
            except Exception:
                return self._real()
            self.i = end
            return v
        return self._real()
