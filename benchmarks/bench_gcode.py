"""G-code interpreter speed: sim.gcode blocks/s on the large corpus files, LinuxCNC's own
3D_Chips.ngc and a generated loop program, against LinuxCNC's ``rs274`` on the same files.

    python benchmarks/bench_gcode.py [--repeat N] [--strict] [FILES...]

Times are the best of N runs, wall clock and CPU seconds. ``ours`` = ``sim.gcode.parse_file``
(reading, interpreting, building the move array; CPU = process time). ``rs274`` = the official
standalone interpreter (``../shared/tools/lcnc/rs274.sh -t tools_generic.tbl -g FILE``, output
to /dev/null), whole process (CPU = the child's user + system time); its start-up, measured
on a two-line program, is printed below the table. ``blocks`` = blocks executed (a loop's
body counts each time). The issue's goal is >= 200,000 lines/s on tiger.nc and cameo.nc and at
least 2x rs274's whole-process time there; ``--strict`` exits 1 if either is missed. The
1-minute load average is printed before and after (the machine may be shared): compare the
CPU columns when it is high. ``loops.ngc`` (written by this script) runs 20,000 calls of a
subroutine with an if/else and trigonometric expressions from a while loop.
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
SHARED = ROOT.parent / "shared"
CORPUS = SHARED / "data" / "gcode"
RS274 = SHARED / "tools" / "lcnc" / "rs274.sh"
TOOLS = SHARED / "tools" / "lcnc" / "tools_generic.tbl"
DEFAULT = ["tiger.nc", "cameo.nc", "flower_mold.nc", "LHchips4.ngc", "botomata_bottom.nc",
           "ordbot_handle.nc"]
GOAL = 200_000
NCFILES = (Path(os.environ.get("LCNC_REF", Path.home() / ".cache/lcnc-ref")) / "extract" / "usr"
           / "share" / "linuxcnc" / "ncfiles")


LOOPS = """G21 G90 G17 F500
o<step> sub
  o1 if [[#1 MOD 2] EQ 0]
    G1 X[#2*COS[#1*0.36]] Y[#2*SIN[#1*0.36]] Z[-#1/20000]
  o1 else
    G1 X[#2*COS[#1*0.36]] Y[#2*SIN[#1*0.36]]
  o1 endif
o<step> endsub
#<i> = 0
o100 while [#<i> LT 20000]
  o<step> call [#<i>] [10 + #<i>/1000]
  #<i> = [#<i> + 1]
o100 endwhile
G0 Z5
M2
"""


def best(fn, repeat, cpu=time.process_time):
    """(best wall s, best CPU s) of ``repeat`` runs; ``cpu()`` reads the CPU clock."""
    walls, cpus = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), cpu()
        fn()
        walls.append(time.perf_counter() - t)
        cpus.append(cpu() - c)
    return min(walls), min(cpus)


def child_cpu():
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def rs274_time(path, repeat, home):
    if not RS274.exists() or not (Path(os.environ.get("LCNC_REF", Path.home() / ".cache/lcnc-ref"))
                                  / "extract").is_dir():
        return None
    env = dict(os.environ)
    if home:
        env["LCNC_REF"] = home

    def go():
        subprocess.run(["sh", str(RS274), "-t", str(TOOLS), "-g", str(path)], env=env,
                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                       stdin=subprocess.DEVNULL, check=False)
    return best(go, repeat, child_cpu)


def blocks_executed(path):
    from sim.gcode.interp import Interpreter
    it = Interpreter(str(path), lenient=True)
    it.run(Path(path).read_bytes().decode("utf-8", errors="replace"))
    return it.blocks


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("files", nargs="*", help="G-code files (default: the large corpus files)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--strict", action="store_true", help="exit 1 if the goal is missed")
    args = ap.parse_args(argv)
    from sim.gcode import parse_file

    files = [Path(f) for f in args.files] or [CORPUS / f for f in DEFAULT]
    if not args.files and (NCFILES / "3D_Chips.ngc").exists():
        files.append(NCFILES / "3D_Chips.ngc")
    print(f"load average before: {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        if not args.files:
            loops = Path(tmp) / "loops.ngc"
            loops.write_text(LOOPS)
            files.append(loops)
        # private $HOME for rs274 (it writes .tool.mmap there), linking the installation
        home = None
        ref = Path(os.environ.get("LCNC_REF", Path.home() / ".cache/lcnc-ref")) / "extract"
        if ref.is_dir():
            home = os.path.join(tmp, "lcnc")
            os.mkdir(home)
            os.symlink(ref, os.path.join(home, "extract"))
        tiny = Path(tmp) / "tiny.ngc"
        tiny.write_text("G0 X1\nM2\n")
        startup = rs274_time(tiny, args.repeat, home)
        print(f"{'file':<20}{'blocks':>8}{'moves':>8}{'ours s':>8}{'blocks/s':>10}"
              f"{'rs274 s':>9}{'x wall':>8}{'ours cpu':>10}{'rs274 cpu':>10}{'x cpu':>7}")
        ok = True
        for path in files:
            nblocks = blocks_executed(path)
            prog = parse_file(path, lenient=True)
            t, tc = best(lambda: parse_file(path, lenient=True), args.repeat)
            r = rs274_time(path, args.repeat, home)
            rate = nblocks / t
            if r is None:
                ref_cols = f"{'n/a':>9}{'n/a':>8}{tc:10.3f}{'n/a':>10}{'n/a':>7}"
            else:
                ref_cols = (f"{r[0]:9.3f}{r[0] / t:7.1f}x{tc:10.3f}{r[1]:10.3f}"
                            f"{r[1] / tc:6.1f}x")
            print(f"{path.name:<20}{nblocks:>8}{len(prog.moves):>8}{t:8.3f}{rate:10,.0f}"
                  f"{ref_cols}")
            if path.name in ("tiger.nc", "cameo.nc") and (
                    rate < GOAL or (r is not None and r[0] / t < 2.0)):
                ok = False
        if startup is not None:
            print(f"(rs274 start-up on a 2-line program: {startup[0]:.3f} s wall, "
                  f"{startup[1]:.3f} s CPU; x = rs274 / ours)")
        else:
            print("(LinuxCNC reference not installed: sh ../shared/tools/lcnc/setup.sh)")
        print(f"load average after: {os.getloadavg()[0]:.2f}")
        print(f"goal >= {GOAL:,} lines/s and >= 2x rs274 on tiger.nc and cameo.nc: "
              f"{'met' if ok else 'MISSED'}")
    return 1 if (args.strict and not ok) else 0


if __name__ == "__main__":
    sys.exit(main())
