"""Reading, validating and writing design JSON files (format in DESIGN.md).

```json
{"name": "...", "units": "mm",
 "patches": [{"degree": [3, 3], "points": [[[x, y, z], ...], ...], "weights": [[1, ...], ...]}]}
```
Every problem is an :class:`DesignError` (an InputError) naming the file, the patch and the
index of the offending entry, e.g. ``d.json: patch 0: points[2][3]: coordinate 1 is NaN``.
"""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from cam.design.bezier import BezierPatch, Design
from cam.errors import InputError

UNITS = {"mm": 1.0, "millimeter": 1.0, "millimetre": 1.0, "in": 25.4, "inch": 25.4}


class DesignError(InputError):
    """A design file that cannot be used."""


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _parse_patch(k: int, pd, fname: str, scale: float) -> BezierPatch:
    def err(msg: str) -> DesignError:
        return DesignError(f"patch {k}: {msg}", file=fname)

    if not isinstance(pd, dict):
        raise err(f"must be an object with 'points', got {type(pd).__name__}")
    unknown = set(pd) - {"degree", "points", "weights", "name"}
    if unknown:
        raise err(f"unknown key(s) {sorted(unknown)}")
    pts = pd.get("points")
    if not isinstance(pts, list) or not pts:
        raise err("'points' must be a non-empty list of rows of [x, y, z] points")
    rows = len(pts)
    cols = None
    for i, row in enumerate(pts):
        if not isinstance(row, list) or not row:
            raise err(f"points[{i}] must be a non-empty list of [x, y, z] points")
        if cols is None:
            cols = len(row)
        elif len(row) != cols:
            raise err(f"ragged control grid: points[{i}] has {len(row)} points, points[0] has {cols}")
        for j, p in enumerate(row):
            if not isinstance(p, list) or len(p) != 3:
                raise err(f"points[{i}][{j}] must be [x, y, z], got {json.dumps(p)[:40]}")
            for c, v in enumerate(p):
                if not _is_number(v):
                    raise err(f"points[{i}][{j}]: coordinate {c} is not a number ({json.dumps(v)[:20]})")
                if not math.isfinite(v):
                    what = "NaN" if math.isnan(v) else "infinite"
                    raise err(f"points[{i}][{j}]: coordinate {c} is {what} (must be finite)")
    if rows < 2 or cols < 2:
        raise err(f"a patch needs at least 2 x 2 control points, got {rows} x {cols}")
    deg = pd.get("degree")
    if deg is not None:
        if (not isinstance(deg, list) or len(deg) != 2
                or not all(isinstance(d, int) and not isinstance(d, bool) for d in deg)):
            raise err(f"'degree' must be [n, m] integers, got {json.dumps(deg)[:40]}")
        if deg[0] != rows - 1 or deg[1] != cols - 1:
            raise err(f"degree {deg} does not match the {rows} x {cols} control grid "
                      f"(expected [{rows - 1}, {cols - 1}])")
    weights = pd.get("weights")
    wa = None
    if weights is not None:
        if not isinstance(weights, list) or len(weights) != rows:
            raise err(f"'weights' must be {rows} rows of {cols} numbers")
        for i, row in enumerate(weights):
            if not isinstance(row, list) or len(row) != cols:
                raise err(f"weights[{i}] must have {cols} numbers (one per control point)")
            for j, v in enumerate(row):
                if not _is_number(v):
                    raise err(f"weights[{i}][{j}] is not a number ({json.dumps(v)[:20]})")
                if not math.isfinite(v) or v <= 0:
                    raise err(f"weights[{i}][{j}] = {v}: weights must be finite and > 0")
        wa = np.array(weights, dtype=np.float64)
    return BezierPatch(np.array(pts, dtype=np.float64) * scale, wa)


def parse_design(doc, fname: str = "<design>") -> Design:
    """Validate a decoded JSON document and build the Design."""
    if not isinstance(doc, dict):
        raise DesignError("a design must be a JSON object with 'patches'", file=fname)
    units = doc.get("units", "mm")
    if not isinstance(units, str) or units.lower() not in UNITS:
        raise DesignError(f"unknown units {json.dumps(units)} (use \"mm\" or \"inch\")", file=fname)
    scale = UNITS[units.lower()]
    name = doc.get("name", Path(fname).stem)
    if not isinstance(name, str):
        raise DesignError("'name' must be a string", file=fname)
    patches = doc.get("patches")
    if not isinstance(patches, list) or not patches:
        raise DesignError("'patches' must be a non-empty list of patches", file=fname)
    return Design(name=name, patches=[_parse_patch(k, p, fname, scale) for k, p in enumerate(patches)],
                  source=fname)


CAD_SUFFIXES = (".step", ".stp", ".iges", ".igs")
MESH_SUFFIXES = (".stl", ".obj", ".ply")
DESIGN_SUFFIXES = (".json",) + CAD_SUFFIXES + MESH_SUFFIXES + (".dxf",)


def load_design(path) -> Design:
    """Read a design file by its suffix: JSON (this module), STEP/IGES
    (:mod:`cam.design.step`), STL/OBJ/PLY (:mod:`cam.design.mesh`), DXF
    (:mod:`cam.design.dxf_faces`). Raises DesignError (an InputError) on bad input."""
    fname = os.fspath(path)
    ext = Path(fname).suffix.lower()
    if ext in CAD_SUFFIXES:
        from cam.design.step import load_cad
        return load_cad(fname)
    if ext in MESH_SUFFIXES:
        from cam.design.mesh import load_mesh
        return load_mesh(fname)
    if ext == ".dxf":
        from cam.design.dxf_faces import load_dxf
        return load_dxf(fname)
    return load_json(fname)


def load_json(path) -> Design:
    """Read and validate a design JSON file; raises DesignError (an InputError) on bad input."""
    fname = os.fspath(path)
    try:
        text = Path(fname).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DesignError("no such design file", file=fname) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DesignError(f"cannot read design file: {exc}", file=fname) from None
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DesignError(f"invalid JSON: {exc.msg}", file=fname, line=exc.lineno, col=exc.colno) from None
    return parse_design(doc, fname)


def design_to_json(design: Design) -> dict:
    """The JSON document for a design (weights only for rational patches)."""
    out = []
    for p in design.patches:
        d = {"degree": list(p.degree), "points": p.points.tolist()}
        if p.weights is not None:
            d["weights"] = p.weights.tolist()
        out.append(d)
    return {"name": design.name, "units": "mm", "patches": out}


def save_design(design: Design, path) -> None:
    """Write a design JSON file atomically (one control point per line, readable diffs)."""
    from cam.fileio import write_text

    doc = design_to_json(design)
    lines = ["{", f'  "name": {json.dumps(doc["name"])},', '  "units": "mm",', '  "patches": [']
    for k, p in enumerate(doc["patches"]):
        lines.append("    {")
        lines.append(f'      "degree": {json.dumps(p["degree"])},')
        rows = ["        [" + ", ".join(json.dumps([float(repr_round(c)) for c in pt]) for pt in row) + "]"
                for row in p["points"]]
        lines.append('      "points": [\n' + ",\n".join(rows) + "\n      ]" + ("," if "weights" in p else ""))
        if "weights" in p:
            wrows = ["        " + json.dumps([float(repr_round(v)) for v in row]) for row in p["weights"]]
            lines.append('      "weights": [\n' + ",\n".join(wrows) + "\n      ]")
        lines.append("    }" + ("," if k < len(doc["patches"]) - 1 else ""))
    lines += ["  ]", "}"]
    write_text(path, "\n".join(lines) + "\n")


def repr_round(v: float) -> float:
    """Round away binary noise (e.g. 6.499999999999999 -> 6.5) without losing real digits."""
    r = round(v, 12)
    return r if abs(r - v) <= 4 * np.spacing(abs(v)) else v
