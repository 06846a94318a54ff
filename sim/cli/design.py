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
    p.add_argument("design", help="design file: .json, .step/.stp, .iges/.igs, .stl/.obj/.ply, .dxf")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--mesh", metavar="OUT.stl", help="write a triangle mesh of the design")
    p.add_argument("--chord-tol", type=float, default=0.01, metavar="MM",
                   help="mesh chord tolerance in mm (default 0.01)")
    p.add_argument("--grid", type=int, default=97, metavar="N",
                   help="curvature sample grid per patch, N x N (default 97)")


def describe(design, grid: int = 97) -> dict:
    """The report dict of ``dexelmill design --json`` (keys per DESIGN.md and more)."""
    from cam.design.differential import analyze_design, find_creases
    from cam.design.heightfield import make_height_field

    kind = getattr(design, "kind", "json")
    if kind == "mesh":
        return _describe_mesh(design)
    a = analyze_design(design, grid=grid)
    hf = make_height_field(design)
    hfr = dict(hf.height_field_report())
    hfr.setdefault("undercut_faces", [])
    hfr.setdefault("footprint_area_lost_mm2", 0.0)
    b = design.bounds
    fr = a["area_fractions"]
    info = getattr(design, "info", {})
    if kind == "brep":
        faces = info["faces"]
        extra = {"format": info["format"], "file_units": info["file_units"],
                 "faces": len(info["used_faces"]), "faces_in_file": info["face_count"],
                 "used_faces": info["used_faces"], "trimmed_faces": info["trimmed_faces"],
                 "face_list": faces, "conversion_error_mm": info["conversion_error_mm"],
                 "analytic_distance_mm": info["analytic_distance_mm"],
                 "trim_tolerance_mm": info["trim_tolerance_mm"], "warnings": info["warnings"]}
        area = design.area
    else:
        extra = {"format": "JSON", "file_units": getattr(design, "file_units", "mm"),
                 "faces": len(design.patches), "trimmed_faces": [], "warnings": []}
        area = a["area_mm2"]
    return {
        "name": design.name,
        "source": design.source,
        **extra,
        "units": "mm",
        "triangles": None,
        "patches": len(design.patches),
        "degrees": [list(p.degree) for p in design.patches],
        "rational": [p.rational for p in design.patches],
        "bounds": b.tolist(),
        "area_mm2": area,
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


def _describe_mesh(design) -> dict:
    """The same keys for a triangle mesh (no patches, no curvature: the mesh is exact only to
    its own chord error)."""
    hf = design.height_field()
    hfr = hf.height_field_report()
    info = design.info
    return {"name": design.name, "source": design.source, "format": info["format"],
            "file_units": info["file_units"], "units": "mm", "patches": 0,
            "triangles": info["triangles"], "faces": info["triangles"], "trimmed_faces": [],
            "bounds": design.bounds.tolist(), "area_mm2": info["area_mm2"],
            "min_radius_of_curvature_mm": None, "min_concave_radius_mm": None,
            "degenerate_points": [], "degenerate_count": 0,
            "height_field": bool(hfr["height_field"]), "height_field_report": hfr,
            "watertight": info["watertight"], "chord_error_mm": info["chord_error_mm"],
            "accuracy": "exact to the mesh; the mesh is within its chord error of the part",
            "warnings": info["warnings"]}


def _fmt_at(at):
    if not at:
        return ""
    x, y, z = at["xyz"]
    return f" at ({x:.4g}, {y:.4g}, {z:.4g}) [patch {at['patch']}, u={at['u']:.4f}, w={at['w']:.4f}]"


def _text_mesh(r: dict) -> str:
    b = r["bounds"]
    ce = r["chord_error_mm"]
    L = [f"design: {r['name']}", f"file: {r['source']}",
         f"mesh ({r['format']}): {r['triangles']} triangles, watertight: {'yes' if r['watertight'] else 'no'}",
         f"bounds (mm): x {b[0][0]:.6g} .. {b[1][0]:.6g}, y {b[0][1]:.6g} .. {b[1][1]:.6g}, "
         f"z {b[0][2]:.6g} .. {b[1][2]:.6g}",
         f"surface area: {r['area_mm2']:.4g} mm^2",
         "estimated chord error (deflection): " + ("unknown" if ce is None else f"{ce:.3g} mm")
         + " -- queries are exact to the mesh, the mesh is this close to the part",
         "height field over xy: " + ("yes" if r["height_field"] else
                                     f"NO (footprint area lost to undercuts {r['height_field_report']['footprint_area_lost_mm2']:.4g} mm^2)")]
    return "\n".join(L)


def _text(r: dict) -> str:
    if r["patches"] == 0:
        return _text_mesh(r)
    b = r["bounds"]
    degs = {}
    for d, rat in zip(r["degrees"], r["rational"]):
        key = f"{d[0]}x{d[1]}{' rational' if rat else ''}"
        degs[key] = degs.get(key, 0) + 1
    L = [f"design: {r['name']}"]
    if r["source"]:
        L.append(f"file: {r['source']}")
    if r.get("format") in ("STEP", "IGES"):
        L.append(f"{r['format']} ({r['file_units']}): {r['faces']} of {r['faces_in_file']} faces seen from +Z "
                 f"(faces {r['used_faces']}), trimmed: {r['trimmed_faces'] or 'none'}; "
                 f"conversion error {r['conversion_error_mm']:.2g} mm")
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
        L.append(f"height field over xy: NO ({len(hf['folds'])} fold samples, {len(hf['overlaps'])} overlaps, "
                 f"{len(hf.get('undercut_faces', []))} undercut faces, footprint area lost "
                 f"{hf.get('footprint_area_lost_mm2', 0.0):.4g} mm^2)")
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

    note = None
    if getattr(design, "kind", "") == "mesh":
        V, F, measured = design.vertices, design.triangles, 0.0
    elif getattr(design, "kind", "") == "brep" and getattr(design, "source", None):
        # STEP/IGES: OpenCascade meshes the used faces inside their trimming loops
        from cam.design.brep_mesh import mesh_used_faces
        V, F, _, measured = mesh_used_faces(design, chord_tol)
        note = ("meshed by OpenCascade (BRepMesh) inside the faces' trimming loops, boundary "
                "vertices on the edges; measured_max_deviation_mm is the mesher's own measure")
    else:
        V, F, _, measured = tessellate(design, chord_tol)
    mesh = trimesh.Trimesh(V, F, process=True)  # merges the vertices shared by patches
    with atomic_path(path) as tmp:
        mesh.export(str(tmp))
    out = dict(path=str(path), vertices=int(len(mesh.vertices)), triangles=int(len(mesh.faces)),
               chord_tolerance_mm=chord_tol, measured_max_deviation_mm=measured)
    if note:
        out["note"] = note
    return out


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
            if m.get("note"):
                print(f"  {m['note']}")
        for w in report.get("warnings", []):
            print(f"dexelmill design: warning: {w}", file=sys.stderr)
    return 0
