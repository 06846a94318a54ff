"""Milling cutters (OpenCAMLib-style) and tool tables.

A cutter is described by its profile: ``height(r)`` is the height of the cutting surface above
the tool tip at radial distance ``r`` from the axis (``inf`` beyond the radius), ``width(h)`` the
radius of the cutting surface at height ``h`` above the tip.  Above the cutting profile every
tool has a vertical cylindrical shank of the tool radius (tool axis +Z, 3-axis), so the lowest
point of the tool above a point at distance ``r <= R`` from the axis is always ``height(r)``.

Shapes (R = radius = d/2, r = corner radius):

* ``BallCutter(d)``:  height = R - sqrt(R^2 - r^2)
* ``FlatCutter(d)``:  height = 0 for r <= R
* ``BullCutter(d, r)``: flat bottom of radius a = R - r, then a torus of tube radius r:
  height = 0 for rho <= a, r - sqrt(r^2 - (rho - a)^2) for a < rho <= R.
  ``BullCutter(d, d/2)`` is a ball, ``BullCutter(d, 0)`` a flat end mill (same numbers).

Specs: ``ball:d=5``, ``flat:d=6``, ``bull:d=10,r=1`` (mm).  Tool tables: JSON
``{"tools": {"5": "ball:d=5"}}`` or LinuxCNC ``.tbl`` lines ``T5 P5 D5.0 ;ball`` with the shape in
the comment (``;ball``, ``;flat``, ``;bull r=1``; no shape word means a flat end mill).
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

from cam.plan.cutter_location import profile_height
from cam.errors import InputError


class ToolSpecError(InputError):
    """A tool spec or tool table that cannot be understood."""


class Cutter:
    """Base class: a rotationally symmetric cutter with radius ``radius`` and corner ``corner``.

    The profile is the bull-nose one (which covers ball and flat as limits); subclasses only
    fix ``shape``.
    """

    shape = "bull"

    def __init__(self, diameter: float, corner: float):
        diameter = float(diameter)
        corner = float(corner)
        if not (math.isfinite(diameter) and diameter > 0):
            raise ToolSpecError(f"tool diameter must be a positive number, got {diameter!r}")
        if not (math.isfinite(corner) and 0 <= corner <= diameter / 2 * (1 + 1e-12)):
            raise ToolSpecError(f"corner radius must be within 0..d/2 = {diameter / 2:g}, got {corner!r}")
        self.diameter = diameter
        self.radius = diameter / 2
        self.corner = min(corner, self.radius)

    # -- profile ---------------------------------------------------------------------------
    @property
    def flat_radius(self) -> float:
        """Radius a = R - r of the flat bottom."""
        return self.radius - self.corner

    @property
    def profile_height(self) -> float:
        """Height of the top of the cutting profile above the tip (= corner radius)."""
        return self.corner

    def height(self, r):
        """Height of the cutting surface above the tip at radial distance ``r`` (inf beyond R;
        ``cam.plan.cutter_location.profile_height``, the one implementation of the profile)."""
        h = profile_height(np.abs(np.asarray(r, dtype=float)), self.radius, self.corner)
        return float(h) if np.ndim(h) == 0 else h

    def width(self, h):
        """Radius of the cutting surface at height ``h`` above the tip: the profile's radius for
        0 <= h < corner, R at and above the profile (the shank), 0 for h < 0."""
        hh = np.asarray(h, dtype=float)
        a, c = self.flat_radius, self.corner
        inside = np.clip(c * c - (c - np.clip(hh, 0.0, c)) ** 2, 0.0, None)
        w = a + np.sqrt(inside)
        w = np.where(hh >= c, self.radius, w)
        w = np.where(hh < 0, 0.0, w)
        return float(w) if np.ndim(w) == 0 else w

    # -- identity --------------------------------------------------------------------------
    @property
    def spec(self) -> str:
        if self.shape == "bull":
            return f"bull:d={self.diameter:g},r={self.corner:g}"
        return f"{self.shape}:d={self.diameter:g}"

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.spec!r})"

    def __eq__(self, other) -> bool:
        return (isinstance(other, Cutter) and self.radius == other.radius
                and self.corner == other.corner)

    def __hash__(self) -> int:
        return hash((self.radius, self.corner))

    def to_json(self) -> dict:
        return {"spec": self.spec, "shape": self.shape, "diameter": self.diameter,
                "corner_radius": self.corner}


class BallCutter(Cutter):
    shape = "ball"

    def __init__(self, diameter: float):
        super().__init__(diameter, float(diameter) / 2)


class FlatCutter(Cutter):
    shape = "flat"

    def __init__(self, diameter: float):
        super().__init__(diameter, 0.0)


class BullCutter(Cutter):
    shape = "bull"

    def __init__(self, diameter: float, corner: float):
        super().__init__(diameter, corner)


_SHAPES = ("ball", "flat", "bull")
_NUM = r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?"


def _make(shape: str, d: float | None, r: float | None, what: str) -> Cutter:
    if d is None:
        raise ToolSpecError(f"{what}: missing diameter d=")
    if shape == "ball":
        if r is not None and abs(r - d / 2) > 1e-9:
            raise ToolSpecError(f"{what}: a ball's corner radius is d/2")
        return BallCutter(d)
    if shape == "flat":
        if r is not None and r != 0:
            raise ToolSpecError(f"{what}: a flat end mill has no corner radius (use bull)")
        return FlatCutter(d)
    if r is None:
        raise ToolSpecError(f"{what}: a bull-nose cutter needs its corner radius r=")
    return BullCutter(d, r)


def parse_tool_spec(spec: str, *, file: str | None = None, line: int | None = None) -> Cutter:
    """``"ball:d=5"`` | ``"flat:d=6"`` | ``"bull:d=10,r=1"`` -> Cutter (InputError if bad)."""
    text = str(spec).strip()
    m = re.fullmatch(r"(?i)\s*([a-z]+)\s*:\s*(.*)", text)
    if not m:
        raise ToolSpecError(f"bad tool spec {text!r} (expected e.g. ball:d=5, flat:d=6, "
                            f"bull:d=10,r=1)", file, line)
    shape = m.group(1).lower()
    if shape not in _SHAPES:
        raise ToolSpecError(f"unknown tool shape {shape!r} in {text!r} (ball, flat or bull)",
                            file, line)
    vals: dict[str, float] = {}
    for part in filter(None, (p.strip() for p in m.group(2).split(","))):
        kv = re.fullmatch(rf"(?i)([a-z]+)\s*=\s*({_NUM})", part)
        if not kv or kv.group(1).lower() not in ("d", "r"):
            raise ToolSpecError(f"bad tool parameter {part!r} in {text!r} (use d=, r=)", file, line)
        key = kv.group(1).lower()
        if key in vals:
            raise ToolSpecError(f"parameter {key}= given twice in {text!r}", file, line)
        vals[key] = float(kv.group(2))
    try:
        return _make(shape, vals.get("d"), vals.get("r"), f"tool spec {text!r}")
    except ToolSpecError as exc:
        raise ToolSpecError(exc.message, file, line) from None


def _parse_tbl(path: Path, text: str) -> dict[int, Cutter]:
    tools: dict[int, Cutter] = {}
    for lineno, raw in enumerate(text.splitlines(), 1):
        body, _, comment = raw.partition(";")
        if not body.strip():
            continue
        words: dict[str, float] = {}
        for w in body.split():
            m = re.fullmatch(rf"(?i)([a-z])({_NUM})", w)
            if not m:
                raise ToolSpecError(f"bad tool table word {w!r}", str(path), lineno)
            words[m.group(1).upper()] = float(m.group(2))
        if "T" not in words:
            raise ToolSpecError("tool table line without a T number", str(path), lineno)
        tnum = words["T"]
        if tnum != int(tnum) or tnum < 0:
            raise ToolSpecError(f"bad tool number T{tnum:g}", str(path), lineno)
        if "D" not in words:
            raise ToolSpecError(f"tool T{int(tnum)} has no diameter D", str(path), lineno)
        d = words["D"]
        cw = comment.strip().split()
        shape = cw[0].lower() if cw and cw[0].lower() in _SHAPES else "flat"
        r = None
        for w in cw[1:] if cw and cw[0].lower() in _SHAPES else []:
            m = re.fullmatch(rf"(?i)r\s*=\s*({_NUM})", w)
            if m:
                r = float(m.group(1))
        try:
            cutter = _make(shape, d, r, f"tool T{int(tnum)}")
        except ToolSpecError as exc:
            raise ToolSpecError(exc.message, str(path), lineno) from None
        if int(tnum) in tools:
            raise ToolSpecError(f"tool T{int(tnum)} defined twice", str(path), lineno)
        tools[int(tnum)] = cutter
    return tools


def _json_line(text: str, key: str) -> int | None:
    for i, ln in enumerate(text.splitlines(), 1):
        if f'"{key}"' in ln:
            return i
    return None


def _parse_json(path: Path, text: str) -> dict[int, Cutter]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ToolSpecError(f"bad JSON: {exc.msg}", str(path), exc.lineno, exc.colno) from None
    table = data.get("tools") if isinstance(data, dict) else None
    if not isinstance(table, dict):
        raise ToolSpecError('tool table JSON must be {"tools": {"5": "ball:d=5", ...}}', str(path))
    tools: dict[int, Cutter] = {}
    for key, spec in table.items():
        line = _json_line(text, key)
        k = str(key).strip().upper().lstrip("T")
        if not k.isdigit():
            raise ToolSpecError(f"bad tool number {key!r}", str(path), line)
        if not isinstance(spec, str):
            raise ToolSpecError(f"tool {key}: spec must be a string like 'ball:d=5'", str(path), line)
        tools[int(k)] = parse_tool_spec(spec, file=str(path), line=line)
    return tools


def load_tool_table(path) -> dict[int, Cutter]:
    """Read a tool table (JSON or LinuxCNC .tbl) -> {T number: Cutter}."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ToolSpecError(f"cannot read tool table: {exc.strerror or exc}", str(path)) from None
    if path.suffix.lower() == ".json" or text.lstrip().startswith("{"):
        tools = _parse_json(path, text)
    else:
        tools = _parse_tbl(path, text)
    if not tools:
        raise ToolSpecError("tool table defines no tools", str(path))
    return tools


__all__ = ["Cutter", "BallCutter", "FlatCutter", "BullCutter", "ToolSpecError",
           "parse_tool_spec", "load_tool_table"]
