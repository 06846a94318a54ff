"""Conformance of sim.gcode with LinuxCNC's RS274NGC interpreter (lcnc_moves.sh).

Every corpus program that LinuxCNC accepts must give the same moves row for row: count,
source line, kind, plane, turns, feed, tool, end point and arc centre within 1e-6 mm.
Programs LinuxCNC rejects must be rejected by us too. A set of small programs exercises the
features the corpus does not (canned-cycle corners, offsets, units, expressions, % lines),
each compared with LinuxCNC the same way. The reference runs in parallel subprocesses; nothing
is cached. Skips (with the reason) only where the reference is not installed.
"""
from __future__ import annotations

import os
import subprocess
from pathlib import Path

import pytest

from sim.gcode import GcodeError, parse_file

SHARED = Path(__file__).resolve().parents[2] / "shared"
CORPUS = SHARED / "data" / "gcode"
LCNC = SHARED / "tools" / "lcnc" / "lcnc_moves.sh"
LCNC_HOME = Path(os.environ.get("LCNC_REF", Path.home() / ".cache" / "lcnc-ref"))
HAVE_REF = LCNC.exists() and (LCNC_HOME / "extract").is_dir()
needs_ref = pytest.mark.skipif(
    not HAVE_REF, reason="LinuxCNC reference not installed (sh ../shared/tools/lcnc/setup.sh)")
TOL = 1e-6          # mm, the tolerance
PRINT_TOL = 5e-7    # lcnc_moves prints %.6f
PLANE_LCNC = {17: 1, 19: 2, 18: 3}

CORPUS_FILES = sorted(p for p in CORPUS.rglob("*") if p.suffix in (".nc", ".ngc", ".gcode"))
# LinuxCNC accepts these, but they need features dexelmill recognises and does not simulate
NEEDS_LENIENT = {"mmount.ngc": ("G33.1", 314)}
# LinuxCNC rejects these (its message, and the line)
REJECTED = {"helical-thread-milling.gcode": ("no percent sign or program end", 16)}


# ----------------------------------------------------------------------------- helpers
def start_reference(path, *args, workdir=None):
    """Start lcnc_moves.sh on ``path``. The interpreter keeps its tool table in
    ``$HOME/.tool.mmap`` (HOME = LCNC_REF), so parallel runs each get their own LCNC_REF
    folder linking to the one installation."""
    env = dict(os.environ)
    if workdir is not None:
        home = Path(workdir) / f"lcnc-{Path(path).stem}"
        home.mkdir(exist_ok=True)
        link = home / "extract"
        if not link.exists():
            link.symlink_to(LCNC_HOME / "extract")
        env["LCNC_REF"] = str(home)
    return subprocess.Popen(["sh", str(LCNC), str(path), *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def collect_reference(proc):
    out, err = proc.communicate(timeout=120)
    rows, tool, error = [], -1, None
    for ln in out.splitlines():
        f = ln.split("\t")
        if f[1] in ("RAPID", "FEED", "ARC"):
            rows.append((int(f[0]), f[1], [float(v) for v in f[2:]], tool))
        elif f[1] == "PROBE":      # G38.x: a feed move to the target (feed not printed)
            rows.append((int(f[0]), "FEED", [float(v) for v in f[2:5]] + [None], tool))
        elif f[1] == "TOOL":
            tool = int(f[2])
    for ln in err.splitlines():
        if ln.startswith("ERROR"):
            _, where, msg = ln.split("\t", 2)
            error = (int(where.split()[1]), msg)
    return rows, error


def our_rows(moves):
    rel = moves["end"] - moves["offset"]
    cen = moves["center"] - moves["offset"]
    out = []
    for k in range(len(moves)):
        kind = int(moves["kind"][k])
        line = int(moves["line"][k])
        tool = int(moves["tool"][k])
        x, y, z = (float(v) for v in rel[k])
        if kind == 0:
            out.append((line, "RAPID", [x, y, z], tool))
        elif kind == 1:
            out.append((line, "FEED", [x, y, z, float(moves["feed"][k])], tool))
        else:
            p = int(moves["plane"][k])
            c = cen[k]
            c1, c2 = {17: (c[0], c[1]), 19: (c[1], c[2]), 18: (c[2], c[0])}[p]
            rot = (int(moves["turns"][k]) + 1) * (1 if kind == 3 else -1)
            out.append((line, "ARC", [x, y, z, float(c1), float(c2), rot, PLANE_LCNC[p],
                                      float(moves["feed"][k])], tool))
    return out


def row_mismatch(a, b):
    """None if our row ``a`` equals reference row ``b``, else a description."""
    if a[0] != b[0] or a[1] != b[1]:
        return f"line/kind {a[:2]} != {b[:2]}"
    if a[3] != b[3]:
        return f"tool {a[3]} != {b[3]}"
    va, vb = a[2], b[2]
    names = ["x", "y", "z"] + (["f"] if a[1] == "FEED" else
                               ["c1", "c2", "rot", "plane", "f"] if a[1] == "ARC" else [])
    for name, u, v in zip(names, va, vb):
        if name in ("rot", "plane"):
            if int(u) != int(v):
                return f"{name} {u} != {v}"
        elif name == "f":
            if v is not None and abs(u - v) > PRINT_TOL + 1e-9 * abs(v):
                return f"feed {u} != {v}"
        elif abs(u - v) > TOL + PRINT_TOL:
            return f"{name} {u!r} != {v!r}"
    return None


def scaled(ref, k):
    """Reference rows printed in inches (``--inch``) -> mm."""
    out = []
    for line, kind, v, tool in ref:
        v = list(v)
        idx = [0, 1, 2] + ([3] if kind == "FEED" else [3, 4, 7] if kind == "ARC" else [])
        for i in idx:
            v[i] *= k
        out.append((line, kind, v, tool))
    return out


def compare(ours, ref, limit=5):
    problems = []
    if len(ours) != len(ref):
        problems.append(f"row count {len(ours)} != reference {len(ref)}")
    for k, (a, b) in enumerate(zip(ours, ref)):
        why = row_mismatch(a, b)
        if why:
            problems.append(f"row {k} (line {b[0]}): {why}\n  ours {a}\n  ref  {b}")
            if len(problems) > limit:
                break
    return problems


@pytest.fixture(scope="module")
def corpus_reference(tmp_path_factory):
    if not HAVE_REF:
        pytest.skip("LinuxCNC reference not installed (sh ../shared/tools/lcnc/setup.sh)")
    d = tmp_path_factory.mktemp("lcnc")
    procs = {p.name: start_reference(p, workdir=d) for p in CORPUS_FILES}
    return {name: collect_reference(proc) for name, proc in procs.items()}


# ----------------------------------------------------------------------------- corpus
def test_corpus_present():
    assert len(CORPUS_FILES) >= 16, CORPUS_FILES


@needs_ref
@pytest.mark.parametrize("path", CORPUS_FILES, ids=lambda p: p.name)
def test_corpus_file_matches_linuxcnc(path, corpus_reference):
    ref, ref_error = corpus_reference[path.name]
    if path.name in REJECTED:
        msg, line = REJECTED[path.name]
        assert ref_error is not None and msg in ref_error[1].lower() and ref_error[0] == line
        for lenient in (False, True):
            with pytest.raises(GcodeError):
                parse_file(path, lenient=lenient)
        with pytest.raises(GcodeError, match="program end") as exc:
            parse_file(path, lenient=True)
        assert exc.value.line == line
        return
    assert ref_error is None, f"LinuxCNC rejects {path.name}: {ref_error}"
    if path.name in NEEDS_LENIENT:
        word, line = NEEDS_LENIENT[path.name]
        with pytest.raises(GcodeError, match=word) as exc:
            parse_file(path)
        assert exc.value.line == line and exc.value.col == 1
        return
    prog = parse_file(path)
    problems = compare(our_rows(prog.moves), ref)
    assert not problems, f"{path.name}:\n" + "\n".join(problems)


@needs_ref
def test_mmount_lenient_matches_linuxcnc(corpus_reference):
    """mmount.ngc uses o-word subroutines, G41 cutter compensation (both simulated) and G33.1
    rigid tapping (not simulated; refused on its line, see NEEDS_LENIENT). With --lenient we
    warn about G33.1 only, and every row equals LinuxCNC's (its RIGID_TAP calls end where
    they start, so they add no RAPID/FEED/ARC rows)."""
    path = CORPUS / "mmount.ngc"
    ref, ref_error = corpus_reference[path.name]
    assert ref_error is None
    prog = parse_file(path, lenient=True)
    assert prog.warnings and all("G33.1" in w for w in prog.warnings), prog.warnings
    assert len(ref) > 500
    problems = compare(our_rows(prog.moves), ref)
    assert not problems, "\n".join(problems)


# ----------------------------------------------------------------------------- probes
# Small programs for what the corpus does not cover; each compared with LinuxCNC.
PROBES = {
    "cycles_mm": "G21 G90 G17\nG0 X0 Y0 Z10\nF100\nG83 X1 Y1 Z-5 R2 Q1.5\nG98 G73 X2 Z-3 R1 Q1\n"
                 "G99 G85 X3 Z-2 R1\nG98 G89 X4 Z-2 R1 P0.5\nG82 X5 P1 Z-1 R0.5\nG81 X6 Z-1 R3 L3\n"
                 "G91 G81 X1 Y2 Z-2 R-1 L2\nG90 G80\nG0 Z20\nG18 G81 X1 Z1 Y-3 R2\nG80 G17\n"
                 "G19 G98 G83 Y1 Z2 X-4 R1 Q1.5\nG80\nM2\n",
    "cycles_initial_level": "G21 G90 G98\nG0 Z10\nG81 X1 Z-1 R2 F100\nG99 G81 X2\nG80\n"
                            "G98 G81 X3 Z-1 R2\nG0 Z5\nG81 X3 Z-1 R2\nG1 Z7\nG99 G81 X4 Z-1 R2\n"
                            "G98 X5\nY3\nG80\nM2\n",
    "cycles_below_r": "G21 G90\nG0 Z0\nG81 X1 Z-1 R2 F100\nG98 G83 X2 Z-3 R2.5 Q0.7\n"
                      "G91 G98 G83 X1 Z-3 R1 Q0.7 L2\nG90 G80\nM2\n",
    "cycles_inch_units_switch": "G20 G90\nG0 Z1\nG83 X1 Y1 Z-0.5 R0.1 Q0.2 F10\nG21 G0 Z30\n"
                                "G73 X10 Z-5 R3 Q2\nG20 X1.5\nG80\nM2\n",
    "home": "G21 G90\nG0 X10 Y10 Z10\nG28 Z20\nG0 X5 Y5 Z5\nG28\nG0 X1 Y2 Z3\nG28.1\n"
            "G0 X7 Y7 Z7\nG28 X8\nG30 Y3\nG91 G28 Z1\nG90\nG30.1\nG0 X9\nG30\nM2\n",
    "offsets": "G21 G90\nG0 X1 Y1 Z1\nG92 X0 Y0\nG0 X2 Y2\nG10 L2 P1 X5 Y6 Z7\nG0 X3\n"
               "G10 L20 P2 X1 Y1 Z1\nG55 G0 X0\nG92.2\nG0 X1\nG92.3\nG0 X2\nG92.1\nG0 X3\n"
               "G53 G0 X0 Y0 Z0\nG54 G0 X0\nG10 L2 P0 X-1\nG0 X0\nG59.3 G0 X1\nG10 L2 P9 Y4\n"
               "G0 Y0\nG53 G1 X2 F10\nM30\n",
    "units": "G20 G90\nG0 X1 Y1 Z1\nG21\nG0 X10\nG91 G0 X1\nG20 G0 X1\nG90 G2 X2 Y0 R1.5 F4\n"
             "G3 X1 Y1 R-1\nG2 X1 Y1 I0.5 J0 P2\nG3 X1 Y1 J0.5 Z2\nG18 G2 X0 Z0 I-0.5 K-1\n"
             "G19 G3 Y2 Z0 J0.5 K0.1\nG17 G90.1 G2 X1 Y2 I0.5 J2.5\nG91.1\nM2\n",
    "mixed_units_offsets": "G20\nG0 X1 Y1\nG10 L2 P1 X1\nG21 G0 X10\nG92 X0\nG20 G0 X1\n"
                           "G91 G2 X1 Y1 I1\nM2\n",
    "inverse_time": "G21 G90\nG0 X0 Y0 Z0\nG93 G1 X10 F2\nG2 X20 I5 F1\nG3 X10 Y0 Z3 I-5 F0.5\n"
                    "G94 G1 X30 F100\nM2\n",
    "arcs": "G21 G90 G17\nG0 X0 Y0 Z0 F50\nG2 X10 Y0 R-5.1\nG3 X0 Y0 R5.1\nG2 X0 Y10 R-5\n"
            "G91 G3 X5 Y5 I5 Z-1\nG90 G18 G3 X0 Z10 R7\nG19 G2 Y0 Z5 R-9 X3\n"
            "G17 G2 X0 Y0 I-1.5 P3 Z-3\nG2 I5\nG3 J-2 P2 Z-4\nG2 X10.02 Y0 I5 J0\nM2\n",
    "lexing": "g21 g90\nn0001 00\nG0 X4 0 Y+2. Z-.5\nG1X1Y2Z3F100\nG1 X1 Y2 Z3 \t\n"
              "/G1 X9\nG1 X5 (c1) (c2) ; semi (x)\nG0 X1\r\nG0\tY3\r\nN10 G1 x-1.5 (MSG, hi)\n"
              "O1000\nM2\n",
    "parameters": "#1=2 #2=[#1*3]\nG0 X#1 Y#2\n#<a>=[sin[30]+cos[60]] (x)\n"
                  "G0 X#<a> Y[2**3] Z[atan[1]/[1]]\n"
                  "G0 X[fix[2.7]+fup[2.2]+round[2.5]] Y[7 mod 3] Z[1 lt 2]\n#3 = 4\nG0 X#3\n"
                  "#1 = 3\nG0 X[#1 + 2 * 3] Y[[#1 + 2] * 3] Z[2 ** 2 ** 3]\n"
                  "G0 X[10 - 2 - 3] Y[12 / 3 / 2] Z[-#1]\n"
                  "G0 X[abs[-2]] Y[sqrt[16]] Z[exp[0]+ln[1]]\n"
                  "#<_g> = 5\nG0 X#<_g> Y-#1 Z-[1+1]\n"
                  "G0 X[1 EQ 1 AND 2 GT 1] Y[3 XOR 0] Z[acos[0]]\n"
                  "M2\n",
    "zero_length_and_empty": "G21\nG0 X0 Y0 Z0\nG1 X0 F10\nG0\nG1\nG0 X0\nM2\n",
    "tools_dwell": "T3 M6\nG0 X1\nT4\nG0 X2\nM6\nG0 X3 S500 M3\nG4 P1.5\nT0 M6\nG0 X5\nM5 M9\n"
                   "M8\nM0\nM1\nM2\n",
    "percent_both": "%\nG0 X1\n%\nG0 X2\n",
    "percent_m2_first": "%\nG0 X1\nM2\n%\n",
    "percent_lead_only": "%\nG0 X1\nM2\n",
    "percent_trailing": "G0 X1\nM30\n%\n",
    "err_percent_middle": "G0 X1\n%\nG0 X2\nM2\n",
    "err_percent_lead_no_end": "%\nG0 X1\n",
    "g80_with_g0": "G21 G0 G80 X1\nG81 X2 R1 Z-1 F5\nG80 G0 X3\nG0 G80 X4\nM2\n",
    "g53_modal": "G21 G55\nG10 L2 P2 X10\nG0 X1\nG53 X0\nG1 X2 F20\nM2\n",
    "feed_unset_allowed": "G1 X1\nG2 X3 I1\nG0 Z5\nG81 X1 Z-1 R1\nG80\nM2\n",
    "feed_before_units_switch": "G20 F10\nG21\nG1 X1\nG20 G1 X2\nF5 G21\nG1 X3\nM2\n",
    "feed_modes": "G93\nG0 X1\nG94\nG1 X2 F5\nG93\nG1 X3 F2\nG94 F7\nG1 X4\nM2\n",
    "modal_arc_ijk_only": "G21 G90 G17\nG2 X1 Y1 R2 F1\nI1\nJ1 (x)\nG19 G3 Y3 Z0 J1\nK2\nM2\n",
    "cycle_level_after_fast_run": "G21 G90 G98\nG0 Z10\nG81 X1 Z-1 R2 F100\n"
                                  + "G0 X2 Z3\n" * 14 + "G81 X3 Z-1 R2\nG80\nM2\n",
    # rejected by LinuxCNC (same line expected from us)
    "err_modal_arc_r_only": "G21 G90 G17\nG2 X1 Y1 R2 F1\nI1\nR3\nM2\n",
    "err_modal_line_i_only": "G21 G90 G17\nG1 X1 F1\nI1\nM2\n",
    "err_modal_cycle_r_only": "G21 G90 G17\nG81 X1 Z-1 R1 F1\nR2\nM2\n",
    "err_zero_feed_after_g94": "F100\nG94 G1 X4\nM2\n",
    "err_zero_feed_f0": "F0\nG1 X1\nM2\n",
    "err_zero_feed_after_g93": "G93 G1 X1 F1\nG94\nG1 X2\nM2\n",
    "err_zero_feed_arc": "F0\nG0 Z5\nG2 X1 I1\nM2\n",
    "err_zero_feed_cycle": "G94\nG0 Z5\nG81 X1 Z-1 R1\nM2\n",
    "err_zero_feed_fast_path": "G21 G94\n" + "G0 X1\n" * 20 + "G1 X2\n" * 20 + "M2\n",
    "err_no_end": "G0 X1\n",
    "err_lone_cr": "G0 X1\rG0 X2\rM2\r",
    "err_axis_no_motion": "X1\nM2\n",
    "err_g53_incremental": "G91 G53 G0 X1\nM2\n",
    "err_r_too_small": "G21 G0 X0 Y0\nG2 X10 Y0 R4.996\nM2\n",
    "err_spiral": "G21 G0 X0 Y0\nG2 X10.03 Y0 I5 J0 F1\nM2\n",
    "err_spiral_small": "G21 G0 X0 Y0\nG2 X1.03 Y0 I0.5 J0 F1\nM2\n",
    "err_r_same_point": "G21 G0 X0 Y0\nG2 X0 Y0 R5 F1\nM2\n",
    "err_two_motion": "G0 G1 X1\nM2\n",
    "err_cycle_no_r": "G0 Z5\nG81 X1 Z-1 F5\nM2\n",
    "err_cycle_r_below_z": "G0 Z5\nG81 X1 Z-1 R-2 F5\nM2\n",
    "err_g83_no_q": "G0 Z5\nG83 X1 Z-1 R1 F5\nM2\n",
    "err_g82_no_p": "G0 Z5\nG82 X1 Z-1 R1 F5\nM2\n",
    "err_unclosed_comment": "G0 X1 (oops\nM2\n",
    "err_nested_comment": "G0 X1 (a (b) c)\nM2\n",
    "err_bad_number": "G0 X1.2.3\nM2\n",
    "err_unknown_g": "G0 X1\nG12 X1\nM2\n",
    "err_g80_axes": "G80 X1\nM2\n",
    "err_ijk_without_arc": "G0 X1 I1\nM2\n",
    "err_div_zero": "G0 X[1/0]\nM2\n",
    "err_negative_feed": "G1 X1 F-1\nM2\n",
    "err_k_in_xy": "G0 X0 Y0\nG2 X1 Y1 K1 I1 F1\nM2\n",
    "err_inverse_no_f": "G93 G1 X1 F1\nG1 X2\nM2\n",
}
PROBE_ARGS = {"units": ("--inch",), "lexing": ("--block-delete",)}


@pytest.fixture(scope="module")
def probe_reference(tmp_path_factory):
    if not HAVE_REF:
        pytest.skip("LinuxCNC reference not installed (sh ../shared/tools/lcnc/setup.sh)")
    d = tmp_path_factory.mktemp("probes")
    procs = {}
    for name, text in PROBES.items():
        p = d / f"{name}.ngc"
        p.write_bytes(text.encode())
        procs[name] = (p, start_reference(p, *PROBE_ARGS.get(name, ()), workdir=d))
    return {name: (p, collect_reference(proc)) for name, (p, proc) in procs.items()}


@needs_ref
@pytest.mark.parametrize("name", sorted(PROBES))
def test_probe_matches_linuxcnc(name, probe_reference):
    path, (ref, ref_error) = probe_reference[name]
    args = PROBE_ARGS.get(name, ())
    kw = dict(units="inch" if "--inch" in args else "mm", block_delete="--block-delete" in args)
    if name.startswith("err_"):
        assert ref_error is not None, f"LinuxCNC accepts {name}"
        with pytest.raises(GcodeError) as exc:
            parse_file(path, **kw)
        assert exc.value.line == ref_error[0], (str(exc.value), ref_error)
        return
    assert ref_error is None, f"LinuxCNC rejects {name}: {ref_error}"
    prog = parse_file(path, **kw)
    if "--inch" in args:     # the reference then prints inches with 6 decimals
        global PRINT_TOL
        saved, PRINT_TOL = PRINT_TOL, PRINT_TOL * 25.4
        try:
            problems = compare(our_rows(prog.moves), scaled(ref, 25.4))
        finally:
            PRINT_TOL = saved
    else:
        problems = compare(our_rows(prog.moves), ref)
    assert not problems, f"{name}:\n" + "\n".join(problems)


# ----------------------------------------------------------------------------- differential
def random_program(rnd):
    """A random but mostly valid program: lines, IJK/R arcs in all planes (helices, P turns),
    G90/G91, plane and unit switches, feeds, canned cycles with G98/G99."""
    import math
    planes = {17: (0, 1, 2, "IJ"), 18: (2, 0, 1, "KI"), 19: (1, 2, 0, "JK")}
    cur, absolute, plane = [0.0, 0.0, 0.0], True, 17
    lines = [rnd.choice(["G21", "G20"]), "G90 G17 F100"]
    f = "{:.4f}".format
    for _ in range(rnd.randint(10, 80)):
        pre = ""
        if rnd.random() < 0.05:
            absolute = not absolute
            pre += "G90 " if absolute else "G91 "
        if rnd.random() < 0.05:
            plane = rnd.choice([17, 18, 19])
            pre += f"G{plane} "
        if rnd.random() < 0.03:
            pre += rnd.choice(["G98 ", "G99 ", f"F{rnd.randint(1, 900)} ", "S100 M3 "])
        c = rnd.random()
        if c < 0.45:
            tgt = list(cur)
            axes = rnd.sample("XYZ", rnd.randint(1, 3))
            for a in axes:
                tgt["XYZ".index(a)] = round(rnd.uniform(-10, 10), 3)
            words = " ".join(
                f"{a}{f(tgt['XYZ'.index(a)] - (0 if absolute else cur['XYZ'.index(a)]))}"
                for a in axes)
            lines.append(pre + rnd.choice(["G0 ", "G1 ", "G01 "]) + words)
            cur = tgt
        elif c < 0.9:
            a, b, n, letters = planes[plane]
            r = rnd.uniform(0.5, 8)
            t0, t1 = rnd.uniform(0, 2 * math.pi), rnd.uniform(0, 2 * math.pi)
            ci, cj = round(-r * math.cos(t0), 4), round(-r * math.sin(t0), 4)
            rr = math.hypot(ci, cj)
            tgt = list(cur)
            tgt[a] = round(cur[a] + ci + rr * math.cos(t1), 4)
            tgt[b] = round(cur[b] + cj + rr * math.sin(t1), 4)
            if rnd.random() < 0.3:
                tgt[n] = round(rnd.uniform(-5, 5), 3)
            ws = [f"{'XYZ'[k]}{f(tgt[k] - (0 if absolute else cur[k]))}" for k in range(3)
                  if tgt[k] != cur[k] or rnd.random() < 0.3]
            ws += [f"{letters[0]}{f(ci)}", f"{letters[1]}{f(cj)}"]
            if rnd.random() < 0.1:
                ws.append(f"P{rnd.randint(1, 3)}")
            lines.append(pre + rnd.choice(["G2 ", "G3 ", "G02 ", "G03 "]) + " ".join(ws))
            cur = tgt
        elif absolute and plane == 17:
            z = round(rnd.uniform(-4, 0), 3)
            r = round(z + rnd.uniform(0.1, 5), 3)
            cyc = rnd.choice(["G81", "G82 P0.5", f"G83 Q{rnd.uniform(0.3, 2):.2f}",
                              f"G73 Q{rnd.uniform(0.3, 2):.2f}", "G85", "G89 P0.2"])
            lines += [pre + f"{cyc} X{f(rnd.uniform(-5, 5))} Y{f(rnd.uniform(-5, 5))} "
                      f"Z{f(z)} R{f(r)}", "G80", f"G0 X{f(cur[0])} Y{f(cur[1])} Z{f(cur[2])}"]
    lines.append("M2")
    return "\n".join(lines) + "\n"


@needs_ref
def test_random_programs_match_linuxcnc(tmp_path):
    """24 random programs (fixed seed): accepted ones equal LinuxCNC row for row, rejected
    ones are rejected by us on the same line."""
    import random
    rnd = random.Random(2026)
    procs = []
    for k in range(24):
        p = tmp_path / f"r{k}.ngc"
        p.write_text(random_program(rnd))
        procs.append((p, start_reference(p, workdir=tmp_path)))
    accepted = 0
    for p, proc in procs:
        ref, ref_error = collect_reference(proc)
        if ref_error:
            with pytest.raises(GcodeError) as exc:
                parse_file(p)
            assert exc.value.line == ref_error[0], (p.read_text(), ref_error, str(exc.value))
            continue
        accepted += 1
        problems = compare(our_rows(parse_file(p).moves), ref)
        assert not problems, p.read_text() + "\n".join(problems)
    assert accepted >= 12
