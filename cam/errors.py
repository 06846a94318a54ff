"""The one error type for bad user input (design files, G-code, tool specs, options)."""
from __future__ import annotations


class InputError(Exception):
    """Bad input, reported to the user as one line ``FILE:LINE:COL: message``.

    ``file``, ``line`` (1-based) and ``col`` (1-based) are optional; only those known are shown.
    """

    def __init__(self, message: str, file: str | None = None,
                 line: int | None = None, col: int | None = None):
        super().__init__(message)
        self.message = message
        self.file = None if file is None else str(file)
        self.line = line
        self.col = col

    def __str__(self) -> str:
        where = [p for p in (self.file, self.line, self.col) if p is not None]
        prefix = ":".join(str(p) for p in where)
        return f"{prefix}: {self.message}" if prefix else self.message
