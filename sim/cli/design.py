"""``dexelmill design D.json [--json] [--mesh OUT.stl]``: describe a Bezier design.

Reports patches and degrees, exact bounds, the minimum radius of curvature, the minimum
concave radius (what limits a ball end mill's radius), area fractions convex / concave /
saddle / flat as seen from +Z, whether the design is a height field over xy, degenerate
points and creases between patches; ``--mesh`` writes a tessellation within a stated chord
tolerance (STL, or PLY/OBJ by suffix, through trimesh).
"""
from __future__ import annotations

import json
import sys


def add_arguments(p):
    p.add_argument("design", help="design JSON file")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--mesh", metavar="OUT.stl", help="write a triangle mesh of the design")
    p.add_argument("--chord-tol", type=float, default=0.01, metavar="MM",
                   help="mesh chord tolerance in mm (default 0.01)")
    p.add_argument("--grid", type=int, default=97, metavar="N",
                   help="curvature sample grid per patch, N x N (default 97)")


def describe(design, grid: int = 97) -> dict:
    """The report dict of ``dexelmill design --json`` (keys per DESIGN.md and more)."""
    from cam.design.differential import analyze_design, find_creases
    from cam.design.heightfield import HeightField

    a = analyze_design(design, grid=grid)
    hf = HeightField(design)
    hfr = hf.height_field_report()
    b = design.bounds
    fr = a["area_fractions"]
    return {
        "name": design.name,
        "source": design.source,
        "patches": len(design.patches),
        "degrees": [list(p.degree) for p in design.patches],
        "rational": [p.rational for p in design.patches],
        "bounds": b.tolist(),
        "area_mm2": a["area_mm2"],
        "min_radius_of_curvature_mm": a["min_radius_of_curvature_mm"],
        "min_radius_at": a["min_radius_at"],
        "min_concave_radius_mm": a["min_concave_radius_mm"],
        "min_concave_at": a["min_concave_at"],
        "area_fractions": {k: fr[k] for k in ("convex", "concave", "saddle", "flat", "degenerate")},
        "convex": fr["convex"], "concave": fr["concave"], "saddle": fr["saddle"], "flat": fr["flat"],
        "height_field": bool(hfr["height_field"]),
        "height_field_report": hfr,
        "degenerate_points": a["degenerate_points"],
        "degenerate_count": a["degenerate_count"],
        "extremes_exclude_degenerate_neighbourhood": a["extremes_exclude_degenerate_neighbourhood"],
        "creases": find_creases(design),
        "curvature_grid": grid,
        "sign_convention": "curvature > 0 convex seen from +Z, < 0 concave; normals toward +Z",
    }


def _fmt_at(at):
    if not at:
        return ""
    x, y, z = at["xyz"]
    return f" at ({x:.4g}, {y:.4g}, {z:.4g}) [patch {at['patch']}, u={at['u']:.4f}, w={at['w']:.4f}]"


def _text(r: dict) -> str:
    b = r["bounds"]
    degs = {}
    for d, rat in zip(r["degrees"], r["rational"]):
        key = f"{d[0]}x{d[1]}{' rational' if rat else ''}"
        degs[key] = degs.get(key, 0) + 1
    L = [f"design: {r['name']}"]
    if r["source"]:
        L.append(f"file: {r['source']}")
    L.append(f"patches: {r['patches']} (" + ", ".join(f"{n} x degree {k}" for k, n in degs.items()) + ")")
    L.append(f"bounds (mm): x {b[0][0]:.6g} .. {b[1][0]:.6g}, y {b[0][1]:.6g} .. {b[1][1]:.6g}, "
             f"z {b[0][2]:.6g} .. {b[1][2]:.6g}")
    L.append(f"surface area: {r['area_mm2']:.4g} mm^2")
    m = r["min_radius_of_curvature_mm"]
    L.append("min radius of curvature: " + ("none (flat)" if m is None else f"{m:.4f} mm{_fmt_at(r['min_radius_at'])}"))
    c = r["min_concave_radius_mm"]
    L.append("min concave radius (a ball must be smaller): "
             + ("none (nowhere concave)" if c is None else f"{c:.4f} mm{_fmt_at(r['min_concave_at'])}"))
    if r["extremes_exclude_degenerate_neighbourhood"]:
        L.append("  (curvature is unbounded next to the degenerate points; extremes taken outside their neighbourhood)")
    f = r["area_fractions"]
    L.append("area seen from +Z: " + ", ".join(f"{k} {100 * f[k]:.1f} %" for k in ("convex", "concave", "saddle", "flat"))
             + (f", degenerate {100 * f['degenerate']:.1f} %" if f["degenerate"] else ""))
    hf = r["height_field_report"]
    if r["height_field"]:
        L.append(f"height field over xy: yes ({hf['checked_points']} vertical lines checked)")
    else:
        L.append(f"height field over xy: NO ({len(hf['folds'])} fold samples, {len(hf['overlaps'])} overlaps)")
        for fo in hf["folds"][:3]:
            L.append(f"  fold{_fmt_at(fo)}")
        for ov in hf["overlaps"][:3]:
            L.append(f"  overlap at x={ov['x']:.4g} y={ov['y']:.4g}: z = {ov['z']} (patches {ov['patches']})")
    if r["degenerate_count"]:
        L.append(f"degenerate points (zero normal): {r['degenerate_count']}")
        for dp in r["degenerate_points"][:5]:
            x, y, z = dp["xyz"]
            L.append(f"  ({x:.6g}, {y:.6g}, {z:.6g}) [patch {dp['patch']}, u={dp['u']:.4f}, w={dp['w']:.4f}]")
    else:
        L.append("degenerate points: none")
    if r["creases"]:
        L.append(f"creases between patches: {len(r['creases'])}")
        for cr in r["creases"][:6]:
            x, y, z = cr["xyz"]
            L.append(f"  {cr['kind']} {cr['angle_deg']:.2f} deg between patches {cr['patches']} near ({x:.4g}, {y:.4g}, {z:.4g})")
    else:
        L.append("creases between patches: none")
    return "\n".join(L)


def write_mesh(design, path, chord_tol: float) -> dict:
    import trimesh

    from cam.design.bezier import tessellate
    from cam.fileio import atomic_path

    V, F, owner, measured = tessellate(design, chord_tol)
    mesh = trimesh.Trimesh(V, F, process=True)  # merges the vertices shared by patches
    with atomic_path(path) as tmp:
        mesh.export(str(tmp))
    return dict(path=str(path), vertices=int(len(mesh.vertices)), triangles=int(len(mesh.faces)),
                chord_tolerance_mm=chord_tol, measured_max_deviation_mm=measured)


def run(args) -> int:
    from cam.design.design_io import load_design
    from cam.errors import InputError

    if not (args.chord_tol > 0):
        raise InputError("--chord-tol must be > 0")
    if args.grid < 5:
        raise InputError("--grid must be at least 5")
    design = load_design(args.design)
    report = describe(design, grid=args.grid)
    if args.mesh:
        report["mesh"] = write_mesh(design, args.mesh, args.chord_tol)
    if args.json:
        json.dump(report, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(_text(report))
        if args.mesh:
            m = report["mesh"]
            print(f"mesh: {m['path']} ({m['triangles']} triangles, chord tolerance {m['chord_tolerance_mm']} mm, "
                  f"measured max deviation {m['measured_max_deviation_mm']:.2g} mm)")
    return 0
