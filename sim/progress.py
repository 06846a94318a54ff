"""A minimal progress bar on stderr, shown only when stderr is a terminal and CI is unset."""
from __future__ import annotations

import os
import sys
import time


class Progress:
    """``with Progress("sweep", total) as p: p.update(n)``; silent when not on a TTY."""

    def __init__(self, label: str, total: int, stream=None, enabled: bool | None = None):
        self.label, self.total = label, max(int(total), 1)
        self.stream = stream or sys.stderr
        if enabled is None:
            enabled = self.stream.isatty() and not os.environ.get("CI")
        self.enabled = enabled
        self.done = 0
        self._last = 0.0
        self._t0 = time.perf_counter()

    def update(self, n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < 0.1 and self.done < self.total:
            return
        self._last = now
        frac = min(self.done / self.total, 1.0)
        bar = "#" * int(30 * frac)
        self.stream.write(f"\r{self.label:>10} [{bar:<30}] {100 * frac:5.1f}% "
                          f"{now - self._t0:6.1f}s")
        self.stream.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()
