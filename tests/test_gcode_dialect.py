"""LinuxCNC's dialect beyond plain motion: o-word flow, named and system parameters,
expressions, subroutine files, limits. Random programs (Hypothesis) are compared with
LinuxCNC's interpreter through ``lcnc_moves.sh`` row for row; those tests skip, saying so,
only where the reference is not installed."""
from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sim.cli import main
from sim.gcode import GcodeError, parse_string
from test_gcode_conformance import (collect_reference, compare, needs_ref, our_rows,
                                    start_reference)


def reference(tmp_path, text, name="p"):
    p = tmp_path / f"{name}.ngc"
    p.write_text(text)
    return p, collect_reference(start_reference(p, workdir=tmp_path))


def same_as_linuxcnc(tmp_path, text):
    p, (ref, err) = reference(tmp_path, text)
    if err is not None:
        with pytest.raises(GcodeError) as exc:
            parse_string(text, str(p))
        # inside a subroutine LinuxCNC unwinds to the top-level call before it reports
        assert (exc.value.line == err[0]
                or f"called from line {err[0]})" in exc.value.message), \
            (text, err, str(exc.value))
        return None
    prog = parse_string(text, str(p))
    problems = compare(our_rows(prog.moves), ref)
    assert not problems, text + "\n" + "\n".join(problems)
    return prog


# ------------------------------------------------------------------ expressions
UNARY = ["ABS", "ACOS", "ASIN", "COS", "EXP", "FIX", "FUP", "LN", "ROUND", "SIN", "SQRT", "TAN"]
BINARY = ["+", "-", "*", "/", "MOD", "**", "EQ", "NE", "GT", "GE", "LT", "LE", "AND", "OR",
          "XOR"]
leaf = st.one_of(st.integers(-9, 9).map(str),
                 st.floats(-9, 9, allow_nan=False).map(lambda v: f"{v:.3f}"),
                 st.sampled_from(["#1", "#2", "#<_x>", "#<loc>", "#<_glob>", "#5420"]))


def _tree(children):
    return st.one_of(
        st.tuples(st.sampled_from(UNARY), children).map(lambda t: f"{t[0]}[{t[1]}]"),
        st.tuples(children, st.sampled_from(BINARY), children).map(
            lambda t: f"[{t[0]} {t[1]} {t[2]}]"),
        st.tuples(children, children).map(lambda t: f"ATAN[{t[0]}]/[{t[1]}]"),
        children.map(lambda c: f"-{c}"))


expr = st.recursive(leaf, _tree, max_leaves=6)


@needs_ref
@settings(max_examples=10, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.lists(expr, min_size=4, max_size=12))
def test_random_expressions_evaluate_as_linuxcnc(tmp_path_factory, exprs):
    """Each expression becomes an X word; values (or the line of the first error) equal
    LinuxCNC's. The values are kept small so that the reference's %.6f print is exact."""
    lines = ["G21 G90", "#1=1.5 #2=-2", "#<loc>=0.25", "#<_glob>=3", "G0 X1 Y2 Z3"]
    for k, e in enumerate(exprs):
        lines.append(f"#3=[{e}]")
        lines.append(f"o{k + 10} if [[ABS[#3] LT 1000000] AND [#3 EQ #3]]")   # huge or NaN:
        lines.append("G0 X#3")                                              # skipped
        lines.append(f"o{k + 10} endif")
    lines.append("M2")
    same_as_linuxcnc(tmp_path_factory.mktemp("expr"), "\n".join(lines) + "\n")


# ------------------------------------------------------------------ flow control
def _block(depth):
    leaf_ = st.sampled_from(["G1 X[#<_x>+1] F100", "G0 Y[#<_y>+1]", "#<c>=[#<c>+1]",
                             "G0 Z[#<c>]"])
    if depth == 0:
        return st.lists(leaf_, min_size=1, max_size=3)
    inner = _block(depth - 1)

    def wrap(t):
        kind, body, n, other = t
        lab = f"o{100 + depth}"
        if kind == "if":
            return ([f"{lab} if [#<c> MOD 2 EQ {n % 2}]"] + body + [f"{lab} elseif [#<c> GT {n}]"]
                    + other + [f"{lab} else", "G0 X[#<_x>-1]", f"{lab} endif"])
        if kind == "repeat":
            return [f"{lab} repeat [{n % 4}]"] + body + [f"{lab} endrepeat"]
        if kind == "while":
            v = f"#<w{depth}>"
            return ([f"{v}=0", f"{lab} while [{v} LT {n % 4}]", f"{v}=[{v}+1]"] + body
                    + [f"{lab} if [{v} EQ 2]", f"{lab} continue", f"{lab} endif"]
                    + [f"{lab} endwhile"])
        v = f"#<d{depth}>"
        return ([f"{v}=0", f"{lab} do", f"{v}=[{v}+1]"] + body
                + [f"{lab} if [{v} GT 5]", f"{lab} break", f"{lab} endif",
                   f"{lab} while [{v} LT {n % 3}]"])
    nested = st.tuples(st.sampled_from(["if", "repeat", "while", "do"]), inner,
                       st.integers(0, 7), inner).map(wrap)
    return st.lists(st.one_of(leaf_.map(lambda s: [s]), nested), min_size=1, max_size=3).map(
        lambda parts: [ln for p in parts for ln in p])


@needs_ref
@settings(max_examples=10, deadline=None, suppress_health_check=list(HealthCheck))
@given(_block(3), st.booleans())
def test_random_nesting_gives_linuxcncs_moves(tmp_path_factory, body, in_sub):
    """Random nestings of if/elseif/else, repeat, while (with continue) and do/while (with
    break) with counters: the same moves as LinuxCNC, row for row (hence the same counts)."""
    head = ["G21 G90", "#<c>=0", "G0 X0 Y0 Z0"]
    if in_sub:       # the same body as a subroutine (local labels and parameters)
        text = head + ["o<body> sub", "#<c>=0"] + body + ["o<body> endsub",
                                                           "o<body> call", "o<body> call"]
    else:
        text = head + body
    same_as_linuxcnc(tmp_path_factory.mktemp("flow"), "\n".join(text + ["M2"]) + "\n")


PROGRAMS = {
    "return_value": "o<sq> sub\no<sq> return [#1*#1]\no<sq> endsub\no<sq> call [3]\n"
                    "G0 X#<_value> Y#<_value_returned>\no<sq> call [2]\nG0 X#<_value>\nM2\n",
    "call_before_definition": "G0 X1\no<later> call [4]\nG0 Y1\nM2\no<later> sub\nG0 X#1\n"
                              "o<later> endsub\n",
    "locals_and_globals": "#<a>=1 #<_g>=2\no<s> sub\n#<a>=5\n#<_g>=[#<_g>+1]\n"
                          "G0 X[EXISTS[#<a>]] Y#<_g>\no<s> endsub\no<s> call\n"
                          "G0 X#<a> Y#<_g> Z#<_call_level>\nM2\n",
    "system_params": "G21 G90 G0 X1 Y2 Z3\nG10 L2 P2 X5\nG55\nG0 X[#5420+#5221] "
                     "Y[#<_coord_system>/100] Z#5220\nG20 G0 X#<_x> Y#<_metric>\nM2\n",
    "m7x_restore": "G21 G90 F100\no<s> sub\nM73\nG91 G20 F5 G18\nG1 X1\no<s> endsub\n"
                   "G0 X0 Y0 Z0\no<s> call\nG1 X1\nM70\nG20 F3.27 G91\nG1 X1\nM72\nG1 X2\nM2\n",
    "polar": "G21 G90 G0 X10 Y0\nG1 @5 ^30 F10\n^60\nG91 @1\n^-15\nG90 G81 @8 ^45 R1 Z-1\n"
             "G91 G81 ^90 R1 Z-1 L3\nG80\nM2\n",
    "err_recursion_depth": "o<r> sub\nG0 X#1\no<r> call [#1+1]\no<r> endsub\no<r> call [0]\nM2\n",
    "err_undefined_sub": "G0 X1\no<nowhere> call\nM2\n",
    "err_endif_without_if": "G0 X1\no1 endif\nM2\n",
    "err_unexpected_after_oword": "o1 if [1] G0 X1\no1 endif\nM2\n",
    "err_polar_with_x": "G0 X1 @2\nM2\n",
    "err_m72_without_m70": "G0 X1\nM72\nM2\n",
    "err_readonly_assign": "#<_x>=3\nM2\n",
    "err_probe_same_point": "F10\nG0 X1\nG38.2 X1\nM2\n",
}


@needs_ref
@pytest.mark.parametrize("name", sorted(PROGRAMS))
def test_dialect_program_matches_linuxcnc(name, tmp_path):
    prog = same_as_linuxcnc(tmp_path, PROGRAMS[name])
    assert (prog is None) == name.startswith("err_"), "LinuxCNC accepts/rejects unexpectedly"


# ------------------------------------------------------------------ files and limits
def test_subroutine_file_on_search_path_and_file_column(tmp_path, capsys):
    lib1, lib2 = tmp_path / "a", tmp_path / "b"
    lib1.mkdir()
    lib2.mkdir()
    (lib2 / "peck.ngc").write_text("(the sub)\no<peck> sub\nG1 Z-#1 F50\nG0 Z1\n"
                                   "o<peck> endsub\nM2\n")
    main_ = tmp_path / "main.ngc"
    main_.write_text("G21\nG0 X1 Z1\no<peck> call [2]\nG0 X2\nM2\n")
    prog = parse_string(main_.read_text(), str(main_), subroutines=[lib1, lib2])
    assert prog.moves["line"].tolist() == [2, 3, 4, 4]
    assert prog.moves["file"].tolist() == [0, 1, 1, 0]
    assert prog.files == [str(main_), str(lib2 / "peck.ngc")]
    assert math.isclose(prog.moves["end"][1][2], -2.0)
    with pytest.raises(GcodeError, match="seeking o-word O<peck>") as exc:
        parse_string(main_.read_text(), str(main_))
    assert exc.value.line == 3
    assert main(["moves", str(main_), "--subroutines", str(lib1),
                 "--subroutines", str(lib2)]) == 0
    rows = capsys.readouterr().out.splitlines()
    assert rows[0].endswith(",tool,file") and rows[2].endswith(f",{lib2 / 'peck.ngc'}")
    assert rows[1].endswith(",-1,")


def test_endless_loop_stops_at_max_blocks_exit_2_one_line(tmp_path, capsys):
    p = tmp_path / "loop.ngc"
    p.write_text("G21\no<spin> sub\no1 while [1]\nG0 X[#<_x>+1]\no1 endwhile\no<spin> endsub\n"
                 "o<spin> call\nM2\n")
    with pytest.raises(GcodeError, match="more than 1000 blocks") as exc:
        parse_string(p.read_text(), str(p), max_blocks=1000)
    assert "O<spin>" in exc.value.message and exc.value.line in (3, 4, 5)
    assert main(["moves", str(p), "--max-blocks", "500"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"{p}:") and "--max-blocks" in err[0]
    assert "Traceback" not in err[0]
