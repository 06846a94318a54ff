"""Mesh designs (STL/OBJ/PLY through trimesh, DXF faces through ezdxf), queried through
open3d: heights and signed distances against brute force written here (barycentric
interpolation on a known grid mesh, point-triangle distances over every triangle), the
chord-error estimate against the closed form of a faceted cylinder, bad input."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from cam.design.design_io import load_design
from _cli import run_cli

ROOT = Path(__file__).resolve().parents[1]


def grid_mesh(n=20, L=40.0):
    """z = 5 sin(x/7) cos(y/9) sampled on an n x n grid over [0, L]^2, cells split 0-2."""
    t = np.linspace(0, L, n + 1)
    X, Y = np.meshgrid(t, t, indexing="ij")
    Z = 5 * np.sin(X / 7) * np.cos(Y / 9)
    V = np.stack([X.ravel(), Y.ravel(), Z.ravel()], 1)
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return V, F, (n, L, Z)


def height_reference(x, y, n, L, Z):
    """Barycentric height on the grid mesh: cell (i, j), triangle below/above the diagonal."""
    h = L / n
    i = np.minimum((x // h).astype(int), n - 1)
    j = np.minimum((y // h).astype(int), n - 1)
    s, t = x / h - i, y / h - j
    z00, z10, z11, z01 = Z[i, j], Z[i + 1, j], Z[i + 1, j + 1], Z[i, j + 1]
    lower = t <= s   # triangle (00, 10, 11)
    return np.where(lower, z00 + s * (z10 - z00) + t * (z11 - z10),
                    z00 + t * (z01 - z00) + s * (z11 - z01))


def point_triangle_distance(p, A, B, C):
    """Distance from p to each triangle (A, B, C arrays (T, 3)): the plane where the
    projection falls inside, else the nearest of the three edges."""
    n = np.cross(B - A, C - A)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    dp = np.einsum("ij,ij->i", p - A, n)
    q = p - dp[:, None] * n

    def inside(q):
        c1 = np.einsum("ij,ij->i", np.cross(B - A, q - A), n)
        c2 = np.einsum("ij,ij->i", np.cross(C - B, q - B), n)
        c3 = np.einsum("ij,ij->i", np.cross(A - C, q - C), n)
        return (c1 >= 0) & (c2 >= 0) & (c3 >= 0)

    def seg(P0, P1):
        d = P1 - P0
        t = np.clip(np.einsum("ij,ij->i", p - P0, d) / np.einsum("ij,ij->i", d, d), 0, 1)
        return np.linalg.norm(p - (P0 + t[:, None] * d), axis=1)

    edge = np.minimum(np.minimum(seg(A, B), seg(B, C)), seg(C, A))
    return np.where(inside(q), np.abs(dp), edge)


@pytest.fixture(scope="module")
def grid_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("mesh")
    V, F, ref = grid_mesh()
    out = {}
    for ext in ("stl", "obj", "ply"):
        p = d / f"grid.{ext}"
        trimesh.Trimesh(V, F, process=False).export(str(p))
        out[ext] = p
    return out, ref


@pytest.mark.parametrize("ext", ["stl", "obj", "ply"])
def test_mesh_heights_and_signed_distance_are_exact_to_the_mesh(grid_files, ext):
    files, (n, L, Z) = grid_files
    design = load_design(files[ext])
    V, F = design.vertices, design.triangles
    rng = np.random.default_rng(3)
    x, y = rng.uniform(-2, L + 2, 3000), rng.uniform(-2, L + 2, 3000)
    q = design.height_field().query(x, y)
    inside = (x >= 0) & (x <= L) & (y >= 0) & (y <= L)
    edge = (np.minimum.reduce([x, y, L - x, L - y]) < 1e-4)
    assert np.array_equal(q.inside[~edge], inside[~edge])
    # the reference is the mesh as stored: float32 in STL and trimesh's PLY, 8 decimals in OBJ
    # (the grid's x and y are exact in both)
    Zs = np.round(Z, 8) if ext == "obj" else Z.astype(np.float32).astype(float)
    zr = height_reference(x[inside], y[inside], n, L, Zs)
    assert np.max(np.abs(q.z[inside] - zr)) < 1e-9
    # signed distance of points off the surface against all triangles
    P = np.stack([x[inside][:150], y[inside][:150], zr[:150] + rng.uniform(-0.5, 0.5, 150)], 1)
    d, C, fn = design.signed_distance(P)
    A, B, Cc = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    ref = np.array([point_triangle_distance(p[None, :], A, B, Cc).min() for p in P])
    assert np.max(np.abs(np.abs(d) - ref)) < 1e-6
    assert np.all(np.sign(d) == np.sign(P[:, 2] - zr[:150]))


def test_chord_error_estimate_of_a_faceted_cylinder():
    """Half-cylinder of radius 10 with 48 facets around: sag R (1 - cos(pi/n))."""
    from cam.design.mesh import estimate_chord_error

    R, n, m = 10.0, 96, 10
    th = np.linspace(np.pi, 2 * np.pi, n // 2 + 1)
    xs = np.linspace(0, 30, m + 1)
    T, X = np.meshgrid(th, xs, indexing="ij")
    V = np.stack([X.ravel(), R * np.cos(T).ravel(), R * np.sin(T).ravel()], 1)
    idx = np.arange(V.shape[0]).reshape(T.shape)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    est = estimate_chord_error(V, F)
    exact = R * (1 - np.cos(np.pi / n))
    # an estimate, on the safe side: triangles of neighbouring strips have centroids farther
    # apart than the strip's width
    assert exact <= est < 2.0 * exact, (est, exact)


def test_dxf_3dfaces_units_and_skipped_entities(tmp_path):
    import ezdxf

    V, F, (n, L, Z) = grid_mesh(8, 4.0)
    doc = ezdxf.new()
    doc.header["$INSUNITS"] = 1   # inches
    msp = doc.modelspace()
    for f in F:
        p = [tuple(V[i]) for i in f]
        msp.add_3dface(p + [p[-1]])
    msp.add_line((0, 0, 0), (1, 1, 0))
    p = tmp_path / "grid_in.dxf"
    doc.saveas(p)
    d = load_design(p)
    assert d.info["file_units"] == "inch" and d.info["triangles"] == len(F)
    assert np.allclose(d.bounds[1, :2], [4.0 * 25.4, 4.0 * 25.4])
    assert d.info["warnings"] == ["skipped 1 LINE entity (not a surface)"]
    x = np.array([1.3, 2.7]) * 25.4
    y = np.array([0.4, 3.1]) * 25.4
    zr = height_reference(x / 25.4, y / 25.4, 8, 4.0, Z) * 25.4
    assert np.allclose(d.height_field().query(x, y).z, zr, atol=1e-9, rtol=0)


def test_bad_meshes_exit_2_one_line(tmp_path):
    import ezdxf

    lines_only = tmp_path / "lines.dxf"
    doc = ezdxf.new()
    doc.modelspace().add_line((0, 0, 0), (1, 0, 0))
    doc.saveas(lines_only)
    garbage = tmp_path / "junk.stl"
    garbage.write_text("solid x\n facet normal 0 0 1\n  outer loop\n   vertex 0 0\n")
    notdxf = tmp_path / "junk.dxf"
    notdxf.write_text("0\nSECTION\n2\nENTITIES\n0\n3DFACE\n8\n0\n10\nabc\n")
    for p in (lines_only, garbage, notdxf, tmp_path / "none.ply"):
        r = run_cli("design", p)
        assert r.returncode == 2, (p, r.stderr)
        out = r.stderr.strip().splitlines()
        assert len(out) == 1 and str(p) in out[0] and "Traceback" not in r.stderr, r.stderr


def test_design_json_keys_for_a_mesh(grid_files):
    import json
    files, _ = grid_files
    r = run_cli("design", files["stl"], "--json")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    for k in ("bounds", "area_mm2", "patches", "triangles", "faces", "trimmed_faces",
              "height_field", "height_field_report", "units", "chord_error_mm"):
        assert k in rep, k
    assert rep["triangles"] == 800 and rep["height_field"] is True and rep["watertight"] is False
