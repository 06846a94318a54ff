"""``dexelmill moves``: CSV columns, stdout vs --csv (atomic), options, error lines and exit 2."""
from __future__ import annotations

import csv
import io
import subprocess
import sys
from pathlib import Path

from sim.cli import main

ROOT = Path(__file__).resolve().parents[1]
COLUMNS = "line,kind,x,y,z,cx,cy,cz,plane,turns,feed,tool,file".split(",")


def write(tmp_path, text, name="p.ngc"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_stdout_csv_rows(tmp_path, capsys):
    p = write(tmp_path, "G21 G90\nG10 L2 P1 X100\nT3 M6\nG0 X1 Y2 Z3\nG1 Z0 F200\n"
                        "G18 G2 X3 Z0 I1 K0\nG19 G3 Y2 Z0 J0 K1 P2\nM2\n")
    assert main(["moves", str(p)]) == 0
    out = capsys.readouterr().out
    rows = list(csv.DictReader(io.StringIO(out)))
    assert list(rows[0].keys()) == COLUMNS
    assert [r["kind"] for r in rows] == ["rapid", "linear", "cw", "ccw"]
    r0, r1, r2, r3 = rows
    assert (r0["line"], r0["x"], r0["y"], r0["z"], r0["cx"], r0["feed"], r0["tool"]) == \
        ("4", "1.000000", "2.000000", "3.000000", "", "", "3")     # relative to G54 X100
    assert float(r1["feed"]) == 200 and r1["plane"] == "xy"
    assert (r2["plane"], float(r2["cx"]), float(r2["cz"])) == ("zx", 2.0, 0.0)
    assert (r3["plane"], r3["turns"], float(r3["cz"])) == ("yz", "1", 1.0)


def test_csv_file_atomic_and_summary(tmp_path, capsys):
    p = write(tmp_path, "G0 X1\nG1 X11 F600\nG4 P2\nM30\n")
    out = tmp_path / "sub" / "moves.csv"
    assert main(["moves", str(p), "--csv", str(out), "--summary", "--rapid-rate", "600"]) == 0
    cap = capsys.readouterr()
    assert cap.out == ""
    assert "2 moves (1 rapid, 1 linear, 0 arc)" in cap.err
    assert "machining time 3.1 s" in cap.err       # 0.1 s rapid + 1 s feed + 2 s dwell
    text = out.read_text()
    assert text.splitlines()[0] == ",".join(COLUMNS) and len(text.splitlines()) == 3
    assert [f.name for f in out.parent.iterdir()] == ["moves.csv"]   # no temporary left


def test_options_inch_block_delete(tmp_path, capsys):
    p = write(tmp_path, "G0 X1\n/G0 X2\nM2\n")
    assert main(["moves", str(p), "--inch", "--block-delete"]) == 0
    rows = list(csv.DictReader(io.StringIO(capsys.readouterr().out)))
    assert [r["x"] for r in rows] == ["25.400000"]


def test_error_one_line_exit_2_no_output(tmp_path, capsys):
    p = write(tmp_path, "G0 X1\nX2 G33.1 Z-1 K1\nM2\n")
    out = tmp_path / "m.csv"
    assert main(["moves", str(p), "--csv", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"{p}:2:4: G33.1 (rigid tapping)")
    assert not out.exists()
    assert main(["moves", str(p), "--lenient", "--csv", str(out)]) == 0
    assert "warning: G33.1" in capsys.readouterr().err and out.exists()


def test_keep_going_reports_every_error(tmp_path, capsys):
    p = write(tmp_path, "G0 X[1/0]\nG12 X1\nG0 X1 (open\nG0 X2\n")
    assert main(["moves", str(p), "--keep-going"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert [e.split(":")[1] for e in err] == ["1", "2", "3", "4"]
    assert "program end" in err[-1]


def test_missing_file_and_console_script(tmp_path):
    r = subprocess.run([sys.executable, "-m", "sim.cli", "moves", str(tmp_path / "none.nc")],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "cannot read G-code file" in r.stderr and r.stdout == ""
