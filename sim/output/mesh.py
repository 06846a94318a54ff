"""Machined surface as a triangle mesh (STL, or PLY with deviation colours) via trimesh.

A 10^7-node height map would make a 2 x 10^7-triangle mesh (about 1 GB of STL); we keep every
``stride``-th node in each direction (always the last row and column too) so the mesh has at
most ``max_vertices`` vertices (default 500,000: a binary PLY of about 25 MB).
"""
from __future__ import annotations

import numpy as np

from cam.fileio import atomic_path


def grid_stride(ny: int, nx: int, max_vertices: int) -> int:
    return max(1, int(np.ceil(np.sqrt(ny * nx / max(int(max_vertices), 4)))))


def _take(n: int, s: int) -> np.ndarray:
    idx = np.arange(0, n, s)
    if idx[-1] != n - 1:
        idx = np.append(idx, n - 1)
    return idx


def grid_mesh(z, x0, y0, dx, max_vertices: int = 500_000):
    """(vertices (V, 3), faces (F, 3), (row_idx, col_idx)) of the down-sampled height map."""
    z = np.asarray(z)
    ny, nx = z.shape
    s = grid_stride(ny, nx, max_vertices)
    jr, ic = _take(ny, s), _take(nx, s)
    zz = z[np.ix_(jr, ic)].astype(float)
    X, Y = np.meshgrid(x0 + ic * dx, y0 + jr * dx)
    verts = np.stack([X.ravel(), Y.ravel(), zz.ravel()], axis=1)
    m, n = zz.shape
    a = (np.arange(m - 1)[:, None] * n + np.arange(n - 1)[None, :]).ravel()
    faces = np.concatenate([np.stack([a, a + 1, a + n + 1], 1), np.stack([a, a + n + 1, a + n], 1)])
    return verts, faces.astype(np.int64), (jr, ic)


def deviation_colors(values_mm, vlim_mm=None):
    """RGBA uint8 colours of deviation values (diverging map centred on zero; NaN grey)."""
    import matplotlib
    v = np.asarray(values_mm, float)
    fin = np.isfinite(v)
    if vlim_mm is None:
        vlim_mm = robust_limit(v)
    cmap = matplotlib.colormaps["RdBu_r"]
    t = np.clip(0.5 + 0.5 * np.where(fin, v, 0.0) / vlim_mm, 0, 1)
    rgba = (cmap(t) * 255).astype(np.uint8)
    rgba[~fin] = (170, 170, 170, 255)
    return rgba


def robust_limit(v) -> float:
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return 1e-3
    lo, hi = np.percentile(v, [0.5, 99.5])
    lim = max(abs(lo), abs(hi), abs(v.min()) if v.min() < 0 else 0.0)
    return float(max(lim, 1e-4))


def write_mesh(path, z, x0, y0, dx, deviation=None, max_vertices: int = 500_000) -> dict:
    """Write the machined surface to ``path`` (.stl, or .ply with per-vertex deviation colours).

    Returns ``{"path", "vertices", "faces", "stride"}``.
    """
    verts, faces, (jr, ic) = grid_mesh(z, x0, y0, dx, max_vertices)
    if str(path).lower().endswith(".stl"):
        with atomic_path(path) as tmp:
            write_binary_stl(tmp, verts, faces)
        stride = int(jr[1] - jr[0]) if len(jr) > 1 else 1
        return {"path": str(path), "vertices": int(len(verts)), "faces": int(len(faces)),
                "stride": stride}
    import trimesh

    colors = None
    if deviation is not None and str(path).lower().endswith(".ply"):
        colors = deviation_colors(_pick(deviation, jr, ic).ravel())
    mesh = trimesh.Trimesh(vertices=verts, faces=faces, vertex_colors=colors, process=False)
    with atomic_path(path) as tmp:
        mesh.export(str(tmp))
    stride = int(jr[1] - jr[0]) if len(jr) > 1 else 1
    return {"path": str(path), "vertices": int(len(verts)), "faces": int(len(faces)),
            "stride": stride}


STL_DTYPE = np.dtype([("normal", "<f4", (3,)), ("vertices", "<f4", (3, 3)),
                      ("attributes", "<u2")])


def write_binary_stl(path, verts, faces, chunk: int = 1 << 18) -> None:
    """Binary STL of a triangle mesh, written with NumPy in blocks of faces: the same bytes
    as trimesh's exporter for the body (unit face normals from the vertex cross product,
    zero for degenerate faces; float32 coordinates), without building a trimesh object."""
    verts = np.asarray(verts, float)
    faces = np.asarray(faces)
    with open(path, "wb") as fh:
        fh.write(bytes(80))                      # zero header, as trimesh writes it
        fh.write(np.uint32(len(faces)).tobytes())
        for f0 in range(0, len(faces), chunk):
            tri = verts[faces[f0:f0 + chunk]]                     # (F, 3, 3) float64
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            ln = np.sqrt(np.einsum("ij,ij->i", n, n))
            ok = ln > 1e-12
            n[ok] /= ln[ok, None]
            n[~ok] = 0.0
            rec = np.zeros(len(tri), STL_DTYPE)
            rec["normal"] = n
            rec["vertices"] = tri
            fh.write(rec.tobytes())


def _pick(values, jr, ic):
    """values[np.ix_(jr, ic)] for arrays and for lazily indexed coarse maps."""
    if isinstance(values, np.ndarray):
        return values[np.ix_(jr, ic)]
    return np.asarray(values[np.ix_(jr, ic)])
