"""O-word program flow as LinuxCNC 2.9 runs it: ``sub``/``endsub``/``call``/``return``,
``if``/``elseif``/``else``/``endif``, ``while``/``endwhile``, ``do``/``while``,
``repeat``/``endrepeat``, ``break``/``continue``.

LinuxCNC does not build a tree of the program: it reads the file line by line and, to skip a
branch or a subroutine definition, sets a *skipping* label and ignores every line until it
meets an O-word line with that label. Loops jump back to the line of their opening O-word
(remembered in an offset table the first time it is met); a call to a subroutine that is not
yet in the table skips forward to its ``sub`` line, in this file or in ``NAME.ngc`` found on
the subroutine search path. This module reproduces that state machine, quirks included (the
tests compare it with LinuxCNC row for row). It knows nothing about motion: the interpreter
gives it parsed O-lines (:class:`OLine`) and it answers by moving the interpreter's read
position (``interp.jump``) and by call frames.

Labels of ``if``/``while``/``do``/``repeat`` are local to the subroutine they appear in
(LinuxCNC qualifies them as ``SUB#LABEL``); ``sub``/``endsub``/``call``/``return`` labels are
global. ``#1``..``#30`` are the call arguments, saved and restored around every call; named
parameters without a leading ``_`` are local to a call frame. Fanuc-style ``M98 P<n> L<k>``
calls (:meth:`Flow.m98`) run the bare ``O<n>`` block up to ``M99`` (:meth:`Flow.m99`) with
the caller's #1..#30, repeating k times.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

from sim.gcode.lexer import BlockError

# keywords in the order LinuxCNC tries them (a prefix match on the rest of the line)
KEYWORDS = ("SUB", "ENDSUB", "CALL", "DO", "WHILE", "REPEAT", "IF", "ELSEIF", "ELSE", "ENDIF",
            "BREAK", "CONTINUE", "ENDWHILE", "ENDREPEAT", "RETURN")
GLOBAL = {"SUB", "", "ENDSUB", "CALL", "RETURN"}
TESTED = {"WHILE", "REPEAT", "IF", "ELSEIF"}
SUB_PARAMS = 30            # #1..#30
SUB_LEVELS = 10            # LinuxCNC INTERP_SUB_ROUTINE_LEVELS: call_level must stay below
HEAD_CACHE = 1 << 16       # O-line heads remembered (emptied when full)
_UNSIGNED = re.compile(r"(?:\d+\.?\d*|\.\d+)")


@dataclass
class OLine:
    """One O-word line: ``kind`` (a KEYWORDS entry, ``""`` for a bare ``O123``, None for an
    unknown word), ``name`` (qualified label), ``label`` (as written), ``value`` (the
    ``[expr]`` of if/while/repeat/elseif/return/endsub, None if absent), ``args`` (call)."""
    kind: str | None
    name: str
    label: str
    value: float | None = None
    args: list = field(default_factory=list)


@dataclass
class Offset:
    """Where an O-word was first met: its kind, source index and 0-based line index."""
    kind: str
    src: int
    index: int
    repeat_count: int = -1


@dataclass
class Frame:
    """One call level: the subroutine's name, the caller's #1..#30, where to return, the
    frame's local named parameters and its M70/M73 saved modal state."""
    sub_name: str | None = None
    saved_params: list | None = None
    ret_src: int = 0
    ret_index: int = 0
    ret_line: int = 0
    named: dict = field(default_factory=dict)
    context: dict | None = None
    context_valid: bool = False
    restore_on_return: bool = False
    call_type: str = ""          # "" (main program), "CALL" (O... call) or "M98"
    m98_loop: int = -1           # remaining M98 L repeats of the call made from this frame


class Flow:
    """LinuxCNC's skipping state, offset table and call stack."""

    def __init__(self):
        self.offsets: dict[str, Offset] = {}
        self.skipping_o: str | None = None
        self.skipping_to_sub: str | None = None
        self.skipping_start = 0
        self.executed_if = False
        self.doing_break = False
        self.doing_continue = False
        self.defining_sub = False
        self.sub_name: str | None = None
        self.test_value = 0.0
        self.return_value = 0.0
        self.value_returned = 0
        self.frames = [Frame()]
        self._heads = {}       # (text, index) -> static (label, keyword, index after) or False

    @property
    def level(self) -> int:
        return len(self.frames) - 1

    # ------------------------------------------------------------------ reading
    def read(self, reader, text: str, i: int) -> OLine:
        """Parse the O-line ``text`` (cleaned, upper case) whose ``O`` is at ``i``, evaluating
        its expressions only where LinuxCNC does (not while skipping to another label)."""
        key = (text, i)
        head = self._heads.get(key)
        if head is None:
            head = _static_head(text, i)
            if len(self._heads) >= HEAD_CACHE:
                self._heads.clear()
            self._heads[key] = head
        if head is False:
            label, kind, i = self._head(reader, text, i)
        else:
            label, kind, i = head
        return self._rest(reader, text, label, kind, i)

    def _head(self, reader, text: str, i: int):
        """(label, keyword, index after it) of the O-line, the label's value evaluated."""
        i += 1
        if i < len(text) and text[i] == "<":
            j = text.find(">", i)
            if j < 0:
                raise BlockError("named parameter not terminated", i)
            label = text[i + 1:j].lower()
            i = j + 1
        else:
            reader.start(text, i)
            v = reader.real()
            n = round(v)
            if abs(v - n) > 0.0001:
                raise BlockError("non-integer value for integer", i)
            label = str(int(n))
            i = reader.i
        kind = None
        for kw in KEYWORDS:
            if text.startswith(kw, i):
                kind = kw
                i += len(kw)
                break
        else:
            if i >= len(text):
                kind = ""
        return label, kind, i

    def _rest(self, reader, text: str, label: str, kind, i: int) -> OLine:
        if kind in GLOBAL:
            name = label
        else:
            if self.level:
                sub = self.frames[-1].sub_name or ""
            elif self.defining_sub:
                sub = self.sub_name or ""
            else:
                sub = ""
            name = f"{sub}#{label}"
        ol = OLine(kind, name, label)
        skip_other = self.skipping_o is not None and self.skipping_o != name
        if kind in ("SUB", ""):
            if self.defining_sub:
                raise BlockError("nested subroutine definition", 0)
        elif kind in ("ENDSUB", "RETURN"):
            if skip_other:
                return ol
            if i < len(text) and text[i] == "[":
                reader.start(text, i)
                ol.value = reader.real()
                i = reader.i
                self.return_value = ol.value
                self.value_returned = 1
            else:
                self.return_value = 0.0
                self.value_returned = 0
        elif self.defining_sub:
            ol.kind = None
        elif kind == "CALL":
            if self.skipping_o is not None:
                ol.kind = None
                return ol
            while i < len(text) and text[i] == "[":
                if len(ol.args) >= SUB_PARAMS:
                    raise BlockError("too many subroutine parameters", i)
                reader.start(text, i)
                ol.args.append(reader.real())
                i = reader.i
        elif kind in TESTED:
            if skip_other:
                return ol
            if i >= len(text) or text[i] != "[":
                raise BlockError(f"left bracket missing after '{kind.lower()}'", i)
            reader.start(text, i)
            ol.value = reader.real()
            i = reader.i
            self.test_value = ol.value
        if self.skipping_o is not None:
            return ol
        if i < len(text):
            raise BlockError("unexpected character after O-word", i)
        return ol

    # ------------------------------------------------------------------ executing
    def control(self, interp, ol: OLine, src: int, index: int, lineno: int):
        """LinuxCNC's convert_control_functions for the O-line at (src, index), 1-based
        ``lineno``. ``interp`` provides jump(src, index, lineno), open_sub(name) -> src or
        None, params (dict), restore_context(frame) and the current read position."""
        kind, name = ol.kind, ol.name
        if self.skipping_o is not None and self.skipping_o != name:
            return
        if self.skipping_to_sub is not None and kind not in ("SUB", ""):
            return
        offsets = self.offsets
        if kind is None:
            return
        if kind in ("SUB", ""):
            ct = self.frames[-1].call_type
            if kind == "" and ct not in ("", "M98"):
                raise BlockError("Fanuc 'O....' subroutine must be called with 'M98'", 0)
            if kind == "SUB" and ct not in ("", "CALL"):
                raise BlockError("'O.... sub' subroutine must be called with 'O.... call'", 0)
            if self.skipping_o is not None:
                self._save(name, kind, src, index, lineno, interp)
                self.skipping_o = None
            self.skipping_to_sub = None
            if kind == "":
                return
            if self.level == 0:
                self._save(name, kind, src, index, lineno, interp)
                self.skipping_o = name
                self.skipping_start = lineno
                self.defining_sub = True
                self.sub_name = name
            return
        if kind in ("ENDSUB", "RETURN"):
            if self.level == 0 and self.sub_name is None:
                raise BlockError(f"not in a subroutine definition: 'O{ol.label} "
                                 f"{kind.lower()}'", 0)
            if self.frames[-1].call_type == "M98":
                raise BlockError("Fanuc 'O....' subroutine definition must end with 'M99'", 0)
            self._return(interp, ol)
            return
        if kind == "CALL":
            if self.level + 1 >= SUB_LEVELS:
                raise BlockError(f"too many subroutine levels (LinuxCNC allows "
                                 f"{SUB_LEVELS - 1} nested calls)", 0)
            params = interp.params
            caller = self.frames[-1]
            caller.saved_params = [params.get(k, 0.0) for k in range(1, SUB_PARAMS + 1)]
            for k in range(SUB_PARAMS):
                params[k + 1] = ol.args[k] if k < len(ol.args) else 0.0
            caller.ret_src, caller.ret_index, caller.ret_line = interp.position()
            self.frames.append(Frame(sub_name=name, call_type="CALL"))
            self._back_to(interp, ol, lineno)
            return
        if kind == "DO":
            self.skipping_o = None
            if name not in offsets:
                self._save(name, kind, src, index, lineno, interp)
            return
        if kind in ("REPEAT", "WHILE"):
            op = offsets.get(name)
            if op is not None:
                if (kind == "REPEAT" or op.kind != "DO") and not (op.src == src
                                                                  and op.index == index):
                    raise BlockError(f"duplicate O-word label: 'O{ol.label}' - defined in line "
                                     f"{op.index + 1}", 0)
            else:
                op = self._save(name, kind, src, index, lineno, interp)
            self.skipping_o = None
            if op.kind == kind:
                if kind == "REPEAT":
                    if op.repeat_count == -1:
                        op.repeat_count = _round_int(self.test_value)
                    if op.repeat_count > 0:
                        op.repeat_count -= 1
                    else:
                        self.skipping_o = name
                        self.skipping_start = lineno
                        op.repeat_count = -1
                elif self.test_value == 0.0:
                    self.skipping_o = name
                    self.skipping_start = lineno
            else:                                    # the 'while' that ends a 'do'
                if self.test_value != 0.0 and not self.doing_break:
                    self._back_to(interp, ol, lineno)
                else:
                    self.doing_break = False
            return
        if kind == "IF":
            op = offsets.get(name)
            if op is not None:
                if not (op.src == src and op.index == index):
                    raise BlockError(f"duplicate O-word label - already defined in line "
                                     f"{op.index + 1}: 'O{ol.label} if'", 0)
            else:
                self._save(name, kind, src, index, lineno, interp)
            if self.test_value != 0.0:
                self.skipping_o = None
                self.executed_if = True
            else:
                self.skipping_o = name
                self.skipping_start = lineno
                self.executed_if = False
            return
        op = offsets.get(name)
        if op is None:
            raise BlockError(f"undefined O-word label: 'O{ol.label} {kind.lower()}'", 0)
        if kind in ("ELSEIF", "ELSE", "ENDIF"):
            if op.kind != "IF":
                raise BlockError(f"no matching 'if' label: 'O{ol.label} {kind.lower()}' "
                                 f"(found '{op.kind.lower()}' in line {op.index + 1})", 0)
            if kind == "ELSEIF":
                if self.skipping_o is not None and self.skipping_o != name:
                    return
                if self.executed_if:
                    self.skipping_o = name
                    self.skipping_start = lineno
                    return
                if self.test_value != 0.0:
                    self.skipping_o = None
                    self.executed_if = True
            elif kind == "ELSE":
                if self.executed_if:
                    self.skipping_o = name
                    self.skipping_start = lineno
                    return
                if self.skipping_o == name:
                    self.executed_if = True
                    self.skipping_o = None
            else:
                self.skipping_o = None
                self.executed_if = True
            return
        if kind in ("BREAK", "CONTINUE"):
            if op.kind not in ("WHILE", "DO"):
                raise BlockError(f"no matching while/do label: 'O{ol.label} {kind.lower()}' "
                                 f"(found '{op.kind.lower()}' in line {op.index + 1})", 0)
            if kind == "BREAK":
                self.skipping_o = name
                self.skipping_start = lineno
                self.doing_break = True
            else:
                if self.skipping_o == name:
                    return
                self.skipping_o = name
                self.skipping_start = lineno
                self.doing_continue = True
            return
        # ENDWHILE / ENDREPEAT
        want = "REPEAT" if kind == "ENDREPEAT" else "WHILE"
        if op.kind != want:
            raise BlockError(f"no matching label: 'O{ol.label} {kind.lower()}' "
                             f"(found '{op.kind.lower()}' in line {op.index + 1})", 0)
        if self.skipping_o == name:
            self.skipping_o = None
            if self.doing_continue:
                self.doing_continue = False
                self._back_to(interp, ol, lineno)
            return
        self._back_to(interp, ol, lineno)

    # ------------------------------------------------------------------ M98 / M99
    def m98(self, interp, number: int, loops: int | None, lineno: int):
        """Fanuc-style ``M98 P<number> [L<loops>]`` (LinuxCNC 2.9's CT_NGC_M98_SUB): a call
        to the bare ``O<number>`` program that ends with M99. #1..#30 are the caller's (not
        saved, not replaced); with L the call repeats by returning to the M98 line."""
        if self.level + 1 >= SUB_LEVELS:
            raise BlockError(f"too many subroutine levels (LinuxCNC allows {SUB_LEVELS - 1} "
                             "nested calls)", 0)
        caller = self.frames[-1]
        caller.ret_src, caller.ret_index, caller.ret_line = interp.position()
        if loops is not None:
            if caller.m98_loop == -1:
                caller.m98_loop = loops
            caller.m98_loop -= 1
            if caller.m98_loop > 0:
                caller.ret_index -= 1            # come back to this M98 line
            else:
                caller.m98_loop = -1
            if loops == 0:
                return                           # M98 L0: no call
        name = str(number)
        self.frames.append(Frame(sub_name=name, call_type="M98"))
        self._back_to(interp, OLine("CALL", name, name), lineno)

    def m99(self, interp):
        """``M99`` at the start of a line inside a subprogram: return from it."""
        if self.frames[-1].call_type != "M98":
            raise BlockError("'O.... endsub' or 'O.... return' must follow 'O.... sub' "
                             "subroutine definition", 0)
        self.return_value = 0.0
        self.value_returned = 0
        leaving = self.frames.pop()
        caller = self.frames[-1]
        interp.jump(caller.ret_src, caller.ret_index)
        if leaving.restore_on_return and leaving.context_valid:
            interp.restore_context(leaving.context)
        self.sub_name = caller.sub_name

    # ------------------------------------------------------------------ helpers
    def _save(self, name, kind, src, index, lineno, interp):
        op = self.offsets.get(name)
        if op is not None:
            if op.src == src and op.index == index:
                raise BlockError(f"sub O{name} found in illegal location", 0)
            raise BlockError(f"redefining sub: O<{name}> already defined in "
                             f"{interp.source_name(op.src)}", 0)
        op = Offset(kind, src, index)
        self.offsets[name] = op
        return op

    def _back_to(self, interp, ol: OLine, lineno: int):
        """LinuxCNC's control_back_to: jump to a known label, else open NAME.ngc on the
        search path (or stay in this file) and skip forward to its ``sub`` line."""
        op = self.offsets.get(ol.name)
        if op is not None:
            interp.jump(op.src, op.index)
            return
        src = interp.open_sub(ol.name)
        if src is not None:
            interp.jump(src, 0)
        self.skipping_o = ol.name
        self.skipping_to_sub = ol.name
        self.skipping_start = lineno

    def _return(self, interp, ol: OLine):
        if self.skipping_o is not None and ol.kind == "ENDSUB":
            self.skipping_o = None
        if self.level:
            leaving = self.frames.pop()
            caller = self.frames[-1]
            params = interp.params
            for k in range(SUB_PARAMS):
                params[k + 1] = caller.saved_params[k]
            interp.jump(caller.ret_src, caller.ret_index)
            if leaving.restore_on_return and leaving.context_valid:
                interp.restore_context(leaving.context)
            self.sub_name = caller.sub_name
        elif ol.kind == "ENDSUB":
            if not self.defining_sub:
                raise BlockError("not in subroutine definition", 0)
            self.skipping_o = None
            self.defining_sub = False
            self.sub_name = None


def _static_head(text: str, i: int):
    """(label, keyword, index after it) of the O-line at ``i`` when its label is a name or a
    plain number (what Flow._head reads there without evaluating anything), else False."""
    i += 1
    if i < len(text) and text[i] == "<":
        j = text.find(">", i)
        if j < 0:
            return False
        label = text[i + 1:j].lower()
        i = j + 1
    else:
        m = _UNSIGNED.match(text, i)
        if not m:
            return False
        v = float(m.group())
        if not math.isfinite(v):
            return False
        n = round(v)
        if abs(v - n) > 0.0001:
            return False
        label = str(int(n))
        i = m.end()
    for kw in KEYWORDS:
        if text.startswith(kw, i):
            return label, kw, i + len(kw)
    return label, ("" if i >= len(text) else None), i


def _round_int(v: float) -> int:
    """LinuxCNC's round_to_int: (int) floor(v + 0.5)."""
    return int(math.floor(v + 0.5))
