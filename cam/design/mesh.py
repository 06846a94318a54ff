"""Triangle-mesh designs: STL, OBJ and PLY through trimesh (DXF faces: :mod:`cam.design.dxf_faces`).

A :class:`MeshDesign` answers the analysis's queries exactly for the mesh, through open3d's
``RaycastingScene``: heights and facet normals by a vertical ray from above (the first
triangle met), closest points and signed distances by ``compute_closest_points`` (the sign:
the side of the facet's +Z normal). The mesh is only as close to the part as its own chord
error: :func:`estimate_chord_error` estimates it from the dihedral angles between adjacent
facets (sag kappa w^2 / 8 across each shared edge with kappa = angle / w, w the distance
between the two facets' centroids; creases over 30 degrees are features, not chords).

For the analysis, which works on patches with parameters (u, w) in [0, 1], the mesh is one
height-field patch over its xy bounding box: S(u, w) = (x0 + u Lx, y0 + w Ly, z_mesh(x, y)),
piecewise linear (second derivatives zero).
"""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import NamedTuple, Optional

import numpy as np

from cam.design.bezier import Design, SurfaceDerivs
from cam.errors import InputError

CREASE_DEG = 30.0


class MeshError(InputError):
    """A mesh file that cannot be used."""


class _Scene:
    """open3d scenes of the mesh: 3-D (rays, closest points)."""

    def __init__(self, V, F):
        from cam.open3d_stub import load as _load_open3d
        o3d = _load_open3d()

        self.o3d = o3d
        self.scene = o3d.t.geometry.RaycastingScene()
        self.scene.add_triangles(o3d.core.Tensor(V.astype(np.float32)),
                                 o3d.core.Tensor(F.astype(np.uint32)))


class MeshPatch:
    """The mesh as one height-field patch over its xy box (module doc)."""

    def __init__(self, design: "MeshDesign"):
        self.design = design
        b = design.bounds
        self.x0, self.y0 = float(b[0, 0]), float(b[0, 1])
        self.lx = max(float(b[1, 0] - b[0, 0]), 1e-9)
        self.ly = max(float(b[1, 1] - b[0, 1]), 1e-9)
        self.points = np.array([[[b[0, 0], b[0, 1], b[0, 2]], [b[0, 0], b[1, 1], b[0, 2]]],
                                [[b[1, 0], b[0, 1], b[1, 2]], [b[1, 0], b[1, 1], b[1, 2]]]])
        self.weights = None

    degree = (1, 1)
    rational = False

    def hull_bounds(self):
        return self.design.bounds

    def evaluate(self, u, w, order: int = 2) -> SurfaceDerivs:
        u = np.asarray(u, float)
        w = np.asarray(w, float)
        u, w = np.broadcast_arrays(u, w)
        shape = u.shape
        x = self.x0 + u.ravel() * self.lx
        y = self.y0 + w.ravel() * self.ly
        z, n, _ = self.design.ray_down(x, y)
        S = np.stack([x, y, z], 1)
        out = [S.reshape(shape + (3,))]
        if order >= 1:
            with np.errstate(divide="ignore", invalid="ignore"):
                zx, zy = -n[:, 0] / n[:, 2], -n[:, 1] / n[:, 2]
            Su = np.stack([np.full_like(x, self.lx), np.zeros_like(x), self.lx * zx], 1)
            Sw = np.stack([np.zeros_like(x), np.full_like(x, self.ly), self.ly * zy], 1)
            out += [Su.reshape(shape + (3,)), Sw.reshape(shape + (3,))]
        if order >= 2:
            out += [np.zeros(shape + (3,))] * 3
        out += [None] * (6 - len(out))
        return SurfaceDerivs(*out)


@dataclasses.dataclass
class MeshDesign(Design):
    """A triangle mesh (mm): ``vertices`` (V, 3), ``triangles`` (F, 3); ``info`` the reader's
    report (format, units, triangles, area, watertight, chord error estimate)."""
    vertices: np.ndarray = None
    triangles: np.ndarray = None
    info: dict = dataclasses.field(default_factory=dict)
    kind: str = "mesh"

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, float)
        self.triangles = np.ascontiguousarray(self.triangles, np.int64)
        self._bounds = np.array([self.vertices.min(0), self.vertices.max(0)])
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        n = np.cross(b - a, c - a)
        nn = np.linalg.norm(n, axis=1, keepdims=True)
        n = n / np.where(nn > 0, nn, 1.0)
        self._fn = np.where(n[:, 2:3] < 0, -n, n)  # facet normals toward +Z
        self._scene = _Scene(self.vertices, self.triangles)
        self._top = float(self._bounds[1, 2]) + 1.0
        self.patches = [MeshPatch(self)]

    @property
    def bounds(self) -> np.ndarray:
        return self._bounds.copy()

    def ray_down(self, x, y):
        """(z, facet normal toward +Z, hit) of the first triangle below (x, y); NaN if none."""
        o3d = self._scene.o3d
        x = np.asarray(x, float).ravel()
        y = np.asarray(y, float).ravel()
        rays = np.zeros((x.size, 6), np.float32)
        rays[:, 0], rays[:, 1], rays[:, 2], rays[:, 5] = x, y, self._top, -1.0
        r = self._scene.scene.cast_rays(o3d.core.Tensor(rays))
        prim = r["primitive_ids"].numpy().astype(np.int64)
        hit = np.isfinite(r["t_hit"].numpy())
        z = np.full(x.size, np.nan)
        n = np.full((x.size, 3), np.nan)
        if hit.any():
            # z on the facet's plane in double precision (the ray runs in float32)
            t = self.triangles[prim[hit]]
            a = self.vertices[t[:, 0]]
            fn = self._fn[prim[hit]]
            z[hit] = a[:, 2] - (fn[:, 0] * (x[hit] - a[:, 0]) + fn[:, 1] * (y[hit] - a[:, 1])) / fn[:, 2]
            n[hit] = fn
        return z, n, hit

    def closest(self, P):
        """(closest point (N, 3), facet normal toward +Z, triangle id) on the mesh."""
        o3d = self._scene.o3d
        P = np.asarray(P, float).reshape(-1, 3)
        r = self._scene.scene.compute_closest_points(o3d.core.Tensor(P.astype(np.float32)))
        prim = r["primitive_ids"].numpy().astype(np.int64)
        uv = r["primitive_uvs"].numpy().astype(float)
        t = self.triangles[prim]
        A, B, Cc = (self.vertices[t[:, i]] for i in range(3))
        # open3d answers in float32: project P onto the found facet in double precision,
        # clamped to the triangle through its barycentric coordinates
        C = (1 - uv[:, :1] - uv[:, 1:2]) * A + uv[:, :1] * B + uv[:, 1:2] * Cc
        fn = self._fn[prim]
        inside = (uv[:, 0] > 1e-6) & (uv[:, 1] > 1e-6) & (uv.sum(1) < 1 - 1e-6)
        Cp = P - np.einsum("ij,ij->i", P - A, fn)[:, None] * fn
        C = np.where(inside[:, None], Cp, C)
        return C, fn, prim

    def signed_distance(self, P, vsign=None):
        """Signed distance (mm) of points P to the mesh, + on the facets' +Z side."""
        C, fn, _ = self.closest(P)
        r = np.asarray(P, float).reshape(-1, 3) - C
        d = np.linalg.norm(r, axis=1)
        s = np.einsum("ij,ij->i", r, fn)
        sgn = np.where(s >= 0, 1.0, -1.0)
        if vsign is not None:
            vs = np.asarray(vsign, float).ravel()
            sgn = np.where(vs != 0, np.sign(vs), sgn)
            d = np.where(vs != 0, np.minimum(d, np.abs(vs)), d)
        return sgn * d, C, fn

    def height_field(self):
        return MeshHeightField(self)


class HeightQuery(NamedTuple):
    z: np.ndarray
    normal: np.ndarray
    inside: np.ndarray
    patch: np.ndarray
    u: np.ndarray
    w: np.ndarray


class MeshHeightField:
    """z(x, y) of a mesh: the first triangle below (exact to the mesh)."""

    def __init__(self, design: MeshDesign):
        self.design = design
        p = design.patches[0]
        self.orientation = np.array([1.0])
        self._verts3d = design.vertices
        self._params = np.stack([np.zeros(len(design.vertices)),
                                 (design.vertices[:, 0] - p.x0) / p.lx,
                                 (design.vertices[:, 1] - p.y0) / p.ly], 1)
        self.margin = 0.0
        self._hf_report = None

    def query(self, x, y):
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        x, y = np.broadcast_arrays(x, y)
        shape = x.shape
        z, n, hit = self.design.ray_down(x.ravel(), y.ravel())
        p = self.design.patches[0]
        u = np.where(hit, (x.ravel() - p.x0) / p.lx, np.nan)
        w = np.where(hit, (y.ravel() - p.y0) / p.ly, np.nan)
        return HeightQuery(z.reshape(shape), n.reshape(shape + (3,)), hit.reshape(shape),
                           np.where(hit, 0, -1).reshape(shape), u.reshape(shape), w.reshape(shape))

    def __call__(self, x, y):
        return self.query(x, y).z

    def curvature_across(self, x, y, direction_xy):
        """Facets are flat: 0 inside the footprint, NaN outside."""
        q = self.query(x, y)
        return np.where(q.inside, 0.0, np.nan)

    @property
    def is_height_field(self) -> bool:
        return self.height_field_report()["height_field"]

    def height_field_report(self, samples: int = 200_000) -> dict:
        """Vertical lines meeting the mesh more than once (counted on a random sample over
        the xy bounds; for a closed mesh only the upward-facing facets count)."""
        if self._hf_report is None:
            d = self.design
            o3d = d._scene.o3d
            V, F = d.vertices, d.triangles
            a, b, c = (V[F[:, i]] for i in range(3))
            nz = np.cross(b - a, c - a)[:, 2]
            keep = nz > 0 if d.info.get("watertight") else np.abs(nz) > 0
            sc = o3d.t.geometry.RaycastingScene()
            sc.add_triangles(o3d.core.Tensor(V.astype(np.float32)),
                             o3d.core.Tensor(F[keep].astype(np.uint32)))
            bb = d.bounds
            rng = np.random.default_rng(12345)
            xs = rng.uniform(bb[0, 0], bb[1, 0], samples)
            ys = rng.uniform(bb[0, 1], bb[1, 1], samples)
            rays = np.zeros((samples, 6), np.float32)
            rays[:, 0], rays[:, 1], rays[:, 2], rays[:, 5] = xs, ys, d._top, -1.0
            cnt = sc.count_intersections(o3d.core.Tensor(rays)).numpy()
            many = cnt > 1
            lost = float(many.mean() * (bb[1, 0] - bb[0, 0]) * (bb[1, 1] - bb[0, 1]))
            self._hf_report = dict(height_field=not many.any(), folds=[], overlaps=[
                dict(x=float(xs[i]), y=float(ys[i]), crossings=int(cnt[i]))
                for i in np.nonzero(many)[0][:20]], checked_points=samples,
                undercut_faces=[], footprint_area_lost_mm2=lost)
        return self._hf_report


def estimate_chord_error(V, F) -> Optional[float]:
    """Estimated largest distance (mm) between the mesh and the smooth surface it samples
    (module doc); None when no two facets share an edge at under CREASE_DEG."""
    import trimesh

    m = trimesh.Trimesh(V, F, process=False)
    adj = m.face_adjacency
    if len(adj) == 0:
        return None
    ang = m.face_adjacency_angles
    smooth = (ang < np.radians(CREASE_DEG)) & (ang > 0)
    if not smooth.any():
        return 0.0 if (ang == 0).all() else None
    cen = m.triangles_center
    dc = np.linalg.norm(cen[adj[smooth, 0]] - cen[adj[smooth, 1]], axis=1)
    # curvature across the edge kappa = angle / dc, facet width across it ~ dc:
    # sag = kappa dc^2 / 8 = angle dc / 8 (a cylinder of n facets: R (pi/n)^2 / 2)
    return float(np.max(ang[smooth] * dc / 8.0))


def make_mesh_design(V, F, fname: str, fmt: str, units: str = "mm (assumed)",
                     warnings=None) -> MeshDesign:
    """Validate (V, F) and build the MeshDesign with its report."""
    import trimesh

    V = np.asarray(V, float)
    F = np.asarray(F, np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or len(F) == 0:
        raise MeshError("the file holds no triangles", file=fname)
    if not np.isfinite(V).all():
        i = int(np.nonzero(~np.isfinite(V).all(1))[0][0])
        raise MeshError(f"vertex {i} has a non-finite coordinate", file=fname)
    m = trimesh.Trimesh(V, F, process=True)  # merges duplicate vertices (STL)
    m.update_faces(m.nondegenerate_faces())
    if len(m.faces) == 0:
        raise MeshError("every triangle is degenerate (zero area)", file=fname)
    V2, F2 = np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)
    info = dict(format=fmt, file_units=units, triangles=int(len(F2)), vertices=int(len(V2)),
                area_mm2=float(m.area), watertight=bool(m.is_watertight),
                chord_error_mm=estimate_chord_error(V2, F2), warnings=list(warnings or []))
    return MeshDesign(name=Path(fname).stem, patches=[], source=fname, vertices=V2,
                      triangles=F2, info=info)


def load_mesh(path) -> MeshDesign:
    """Read an STL, OBJ or PLY file (through trimesh) as a MeshDesign."""
    import trimesh

    fname = os.fspath(path)
    if not Path(fname).exists():
        raise MeshError("no such design file", file=fname)
    try:
        m = trimesh.load(fname, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many kinds for bad files
        raise MeshError(f"cannot read the mesh: {exc}", file=fname) from None
    if not isinstance(m, trimesh.Trimesh) or len(getattr(m, "faces", [])) == 0:
        raise MeshError("the file holds no triangles", file=fname)
    return make_mesh_design(m.vertices, m.faces, fname, Path(fname).suffix[1:].upper())
