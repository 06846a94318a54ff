"""The command line a user meets (issue 15): values that start with '-' in the space form,
--help in a user's words, --version, progress bars only on a terminal."""
from __future__ import annotations

import io
import subprocess
import sys

import pytest

from sim.cli import build_parser, join_dash_values, main


def _parse(argv):
    p = build_parser()
    return p.parse_args(join_dash_values(p, argv))


@pytest.mark.parametrize("form", ["space", "equals"])
def test_stock_with_negative_corner(form):
    box = "-2,-1,-32:92,89,0"
    tail = ["--stock", box] if form == "space" else [f"--stock={box}"]
    for cmd in ("simulate", "check"):
        a = _parse([cmd, "p.nc", "--tool", "ball:d=5", *tail, "--resolution", "0.1"])
        assert a.stock == box and a.resolution == 0.1 and a.tool == "ball:d=5"


def test_stock_box_is_read_as_given():
    """The joined value reaches the stock parser unchanged (independent: the numbers typed)."""
    from sim.pipeline import parse_box
    a = _parse(["simulate", "p.nc", "--tool", "flat:d=6", "--stock", "-2,-1,-32:92,89,0"])
    lo, hi = parse_box(a.stock)
    assert list(lo) == [-2, -1, -32] and list(hi) == [92, 89, 0]


@pytest.mark.parametrize("argv,attr,value", [
    (["plan", "d.json", "--tool", "ball:d=5", "--tolerance", "0.02", "--scallop", "0.06",
      "--angle", "-30"], "angle", -30.0),
    (["plan", "d.json", "--tool", "ball:d=5", "--tolerance", "0.02", "--scallop", "0.06",
      "--angle", "-.5"], "angle", -0.5),
    (["plan", "d.json", "--tool", "ball:d=5", "--tolerance", "0.02", "--scallop", "0.06",
      "--angle", "-1e1"], "angle", -10.0),
    (["simulate", "p.nc", "--tool", "ball:d=5", "--out", "-odd-dir"], "out", "-odd-dir"),
    (["simulate", "p.nc", "--tool", "ball:d=5", "--margin", "-1"], "margin", -1.0),
    (["simulate", "p.nc", "--tool", "ball:d=5", "--clearance", "-0.5"], "clearance", -0.5),
    (["simulate", "p.nc", "--tool", "ball:d=5", "--resolution", "-0.1"], "resolution", -0.1),
    (["check", "p.nc", "--design", "d.json", "--tool", "ball:d=5", "--max-gouge", "-0.01"],
     "max_gouge", -0.01),
    (["simulate", "p.nc", "--tool", "ball:d=5", "--stock", "-5,-5,-5:5,5,0",
      "--no-render"], "stock", "-5,-5,-5:5,5,0"),
    (["simulate", "p.nc", "--tool", "ball:d=5", "--stoc", "-5,-5,-5:5,5,0"], "stock",
     "-5,-5,-5:5,5,0"),
    (["moves", "p.nc", "--rapid-rate", "-1"], "rapid_rate", -1.0),
])
def test_dash_values_accepted(argv, attr, value):
    assert getattr(_parse(argv), attr) == value


def test_flags_after_an_option_are_still_flags():
    a = _parse(["simulate", "p.nc", "--tool", "ball:d=5", "--no-render", "--no-images"])
    assert a.no_render and a.no_images and a.tool == "ball:d=5"


def test_negative_values_then_rejected_with_one_line(capsys, tmp_path):
    """A value joined by the fix that is out of range still gets the clear exit-2 message."""
    prog = tmp_path / "p.nc"
    prog.write_text("G0 Z5\nG1 X1 F100\nM2\n")
    rc = main(["simulate", str(prog), "--tool", "ball:d=5", "--resolution", "-0.1",
               "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert rc == 2 and "resolution must be positive" in err and "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_help_in_users_words():
    out = subprocess.run([sys.executable, "-m", "sim.cli", "--help"], capture_output=True,
                         text=True, check=True).stdout
    assert "DESIGN.md" not in out
    for word in ("G-code", "design", "report.html", "gouge", "scallop", "millimetres"):
        assert word in out, word
    for cmd in ("simulate", "check", "moves", "design", "plan", "demo"):
        assert f"    {cmd}" in out
        sub = subprocess.run([sys.executable, "-m", "sim.cli", cmd, "--help"],
                             capture_output=True, text=True, check=True).stdout
        assert "DESIGN.md" not in sub and "issue" not in sub.lower(), (cmd, sub)


def test_version():
    from importlib.metadata import version
    r = subprocess.run([sys.executable, "-m", "sim.cli", "--version"], capture_output=True,
                       text=True)
    assert r.returncode == 0
    assert r.stdout.strip() == f"dexelmill {version('dexelmill')}"


class _Stream(io.StringIO):
    def __init__(self, tty):
        super().__init__()
        self._tty = tty

    def isatty(self):
        return self._tty


@pytest.mark.parametrize("tty,ci,shown", [(True, None, True), (True, "true", False),
                                          (False, None, False), (True, "0", True)])
def test_progress_only_on_a_terminal(monkeypatch, tty, ci, shown):
    from sim.progress import Progress
    if ci is None:
        monkeypatch.delenv("CI", raising=False)
    else:
        monkeypatch.setenv("CI", ci)
    s = _Stream(tty)
    with Progress("sweep", 10, stream=s) as bar:
        for _ in range(10):
            bar.update(1)
    text = s.getvalue()
    assert ("sweep" in text) == shown
    assert (text == "") == (not shown)
