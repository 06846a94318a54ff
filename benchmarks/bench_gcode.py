"""G-code interpreter speed: sim.gcode lines/s on the large corpus files against LinuxCNC's
``rs274`` on the same files.

    python benchmarks/bench_gcode.py [--repeat N] [--strict] [FILES...]

Times are the best of N runs (wall clock). ``ours`` = ``sim.gcode.parse_file`` (reading,
interpreting, building the move array). ``rs274`` = the official standalone interpreter
(``../shared/tools/lcnc/rs274.sh -t tools_generic.tbl -g FILE``, output to /dev/null), whole
process; ``rs274 net`` subtracts its start-up time measured on a two-line program. The issue's
goal is >= 200,000 lines/s on tiger.nc and cameo.nc and at least 2x rs274's whole-process
time there; ``--strict`` exits 1 if either is missed. LinuxCNC's own 3D_Chips.ngc (from the
unpacked reference's ncfiles/) is timed too, lines/s against rs274.
"""
from __future__ import annotations

import argparse
import os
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


def best(fn, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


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
    return best(go, repeat)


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
    with tempfile.TemporaryDirectory() as tmp:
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
        print(f"{'file':<22}{'lines':>8}{'moves':>8}{'ours s':>9}{'lines/s':>11}"
              f"{'rs274 s':>9}{'rs274 net':>10}{'x total':>9}{'x net':>8}")
        ok = True
        for path in files:
            lines = path.read_bytes().count(b"\n")
            prog = parse_file(path, lenient=True)
            t = best(lambda: parse_file(path, lenient=True), args.repeat)
            rate = lines / t
            r = rs274_time(path, args.repeat, home)
            rs = f"{r:9.3f}" if r is not None else f"{'n/a':>9}"
            net = r - startup if r is not None and startup is not None else None
            ns = f"{net:10.3f}" if net is not None else f"{'n/a':>10}"
            sp = f"{r / t:8.1f}x" if r is not None else f"{'n/a':>9}"
            sn = f"{net / t:7.1f}x" if net is not None else f"{'n/a':>8}"
            print(f"{path.name:<22}{lines:>8}{len(prog.moves):>8}{t:9.3f}{rate:11,.0f}{rs}{ns}"
                  f"{sp}{sn}")
            if path.name in ("tiger.nc", "cameo.nc") and (
                    rate < GOAL or (r is not None and r / t < 2.0)):
                ok = False
        if startup is not None:
            print(f"(rs274 start-up on a 2-line program: {startup:.3f} s; x total = rs274 s / "
                  "ours s, x net = rs274 net / ours s; net is noisy for small files)")
        else:
            print("(LinuxCNC reference not installed: sh ../shared/tools/lcnc/setup.sh)")
        print(f"goal >= {GOAL:,} lines/s and >= 2x rs274 on tiger.nc and cameo.nc: "
              f"{'met' if ok else 'MISSED'}")
    return 1 if (args.strict and not ok) else 0


if __name__ == "__main__":
    sys.exit(main())
