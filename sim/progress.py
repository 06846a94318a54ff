"""Progress bars on stderr (rich), shown only when stderr is a terminal and not in CI.

``with Progress("sweep", total) as p: p.update(n)``; ``total=None`` gives a bar without an end
(planning, whose length is not known beforehand).  Silent (no output, no rich import) when
stderr is not a TTY, when ``CI`` is set to anything but ``0``/``false``, or when
``enabled=False``.
"""
from __future__ import annotations

import os
import sys


def _in_ci() -> bool:
    v = os.environ.get("CI", "")
    return v.strip().lower() not in ("", "0", "false", "no")


def bars_wanted(stream=None) -> bool:
    """True when a progress bar should be drawn on ``stream`` (default stderr)."""
    stream = stream or sys.stderr
    try:
        tty = stream.isatty()
    except (AttributeError, ValueError):
        tty = False
    return bool(tty) and not _in_ci()


class Progress:
    """One labelled bar; ``update(n)`` advances it by ``n`` of ``total``."""

    def __init__(self, label: str, total: int | None, stream=None, enabled: bool | None = None):
        self.label = label
        self.total = None if total is None else max(int(total), 1)
        self.stream = stream or sys.stderr
        self.enabled = bars_wanted(self.stream) if enabled is None else bool(enabled)
        self.done = 0
        self._rp = None
        self._task = None

    def __enter__(self):
        if self.enabled:
            try:
                from rich.console import Console
                from rich.progress import (BarColumn, Progress as _RP, TaskProgressColumn,
                                           TextColumn, TimeElapsedColumn)
                self._rp = _RP(TextColumn("{task.description:>10}"), BarColumn(),
                               TaskProgressColumn(), TimeElapsedColumn(),
                               console=Console(file=self.stream), transient=False)
                self._rp.start()
                self._task = self._rp.add_task(self.label, total=self.total)
            except Exception:  # noqa: BLE001 - a display aid only
                self._rp = None
        return self

    def update(self, n: int = 1) -> None:
        self.done += n
        if self._rp is not None:
            self._rp.update(self._task, advance=n)

    def __exit__(self, *exc):
        if self._rp is not None:
            if self.total is not None and exc[0] is None:
                self._rp.update(self._task, completed=self.total)
            self._rp.stop()
            self._rp = None
        return False
