"""Run the ``dexelmill`` command in the test's own process and capture what it prints."""
from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass


@dataclass
class CliRun:
    """Exit status and the text written to stdout and stderr by one ``dexelmill`` call."""

    returncode: int
    stdout: str
    stderr: str


def run_cli(*args) -> CliRun:
    """``dexelmill ARGS...`` in this process (no subprocess: the kernels stay warm)."""
    from sim.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([str(a) for a in args])
    return CliRun(rc, out.getvalue(), err.getvalue())
