"""Differential geometry of parametric surfaces: normals, principal curvatures, classification.

Conventions (DESIGN.md / contracts):
* ``normal`` is the unit normal oriented toward +Z (n_z >= 0), the side the tool comes from.
* Principal curvatures ``k1 >= k2`` are signed so that **positive = convex seen from +Z**
  (a dome, z = -x^2 has k = +2 at the top) and negative = concave (a bowl). With the upward
  normal n this is k = -II(t, t)/I(t, t), II built from n (the usual formula with the normal
  pointing into the material).
* ``gaussian = k1 k2`` (independent of the sign convention), ``mean = (k1 + k2)/2`` (signed as
  above: positive on a dome).
* ``degenerate``: points where |Su x Sw| is (relatively) zero, e.g. a collapsed control-net
  corner. There the normal is taken from the second derivatives when possible (the limit
  along the non-degenerate direction) and curvatures are NaN -- flagged, never silent.
* Classification with tolerance ``eps`` (1/mm): flat if |k1|, |k2| <= eps; convex if
  k1 > eps and k2 >= -eps; concave if k2 < -eps and k1 <= eps; saddle if k1 > eps and
  k2 < -eps (a cylinder is convex or concave, parabolic points count with their curved side).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

FLAT, CONVEX, CONCAVE, SADDLE, DEGENERATE = 0, 1, 2, 3, 4
CLASS_NAMES = {FLAT: "flat", CONVEX: "convex", CONCAVE: "concave", SADDLE: "saddle",
               DEGENERATE: "degenerate"}
DEGENERATE_RTOL = 1e-9
CURVATURE_EPS = 1e-6  # 1/mm: radius 1 km counts as flat


class SurfaceProps(NamedTuple):
    normal: np.ndarray    # (..., 3) unit, n_z >= 0
    k1: np.ndarray        # (...) larger principal curvature (1/mm), + convex from +Z
    k2: np.ndarray        # (...) smaller
    dir1: np.ndarray      # (..., 3) unit principal direction of k1
    dir2: np.ndarray      # (..., 3) unit principal direction of k2 (= normal x dir1)
    gaussian: np.ndarray  # (...) k1 k2
    mean: np.ndarray      # (...) (k1 + k2)/2
    degenerate: np.ndarray  # (...) bool
    area_element: np.ndarray  # (...) |Su x Sw| (mm^2 per unit parameter area)

    def classification(self, eps: float = CURVATURE_EPS) -> np.ndarray:
        """int8 codes FLAT/CONVEX/CONCAVE/SADDLE/DEGENERATE (see module doc)."""
        return classify(self.k1, self.k2, self.degenerate, eps)

    def radius_of_curvature(self) -> np.ndarray:
        """Smallest radius of curvature at each point, 1/max(|k1|, |k2|) (inf where flat)."""
        with np.errstate(divide="ignore"):
            return 1.0 / np.maximum(np.abs(self.k1), np.abs(self.k2))


def classify(k1, k2, degenerate=None, eps: float = CURVATURE_EPS) -> np.ndarray:
    k1 = np.asarray(k1)
    k2 = np.asarray(k2)
    c = np.full(k1.shape, FLAT, dtype=np.int8)
    pos = k1 > eps
    neg = k2 < -eps
    c[pos & ~neg] = CONVEX
    c[neg & ~pos] = CONCAVE
    c[pos & neg] = SADDLE
    if degenerate is not None:
        c[np.asarray(degenerate) | ~np.isfinite(k1) | ~np.isfinite(k2)] = DEGENERATE
    return c


def _dot(a, b):
    return np.einsum("...k,...k->...", a, b)


def _unit(v):
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n


def surface_properties(d, orientation=None, rtol: float = DEGENERATE_RTOL) -> SurfaceProps:
    """Normals and curvatures from derivatives ``d`` (a SurfaceDerivs with order 2).

    ``orientation``: optional +1/-1 (broadcastable to the point shape) multiplying Su x Sw
    before use; by default each point's normal is flipped to n_z >= 0 individually. Passing
    the patch's orientation avoids arbitrary flips where the surface is vertical (n_z = 0).
    """
    if d.Suu is None:
        raise ValueError("surface_properties needs second derivatives (evaluate with order=2)")
    Su, Sw = d.Su, d.Sw
    cr = np.cross(Su, Sw)
    area = np.linalg.norm(cr, axis=-1)
    scale = np.maximum(_dot(Su, Su), _dot(Sw, Sw))
    degenerate = ~(area > rtol * scale) | ~np.isfinite(area)
    # fallback normals at degenerate points: limit along the good parameter direction
    if np.any(degenerate):
        alt = np.where((_dot(Su, Su) < _dot(Sw, Sw))[..., None],
                       np.cross(d.Suu, Sw), np.cross(Su, d.Sww))
        cr = np.where(degenerate[..., None], alt, cr)
    if orientation is None:
        sgn = np.where(cr[..., 2] < 0, -1.0, 1.0)
    else:
        sgn = np.broadcast_to(np.asarray(orientation, dtype=np.float64), area.shape)
    n = _unit(cr * sgn[..., None])
    E, F, G = _dot(Su, Su), _dot(Su, Sw), _dot(Sw, Sw)
    # minus sign: positive curvature = convex seen from +Z (normal points toward the tool)
    L, M, N = -_dot(d.Suu, n), -_dot(d.Suw, n), -_dot(d.Sww, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        det = E * G - F * F
        H = (E * N - 2 * F * M + G * L) / (2 * det)
        K = (L * N - M * M) / det
        disc = np.sqrt(np.maximum(H * H - K, 0.0))
        k1, k2 = H + disc, H - disc
        # principal direction of k1 in (du, dw): rows of (II - k I) are orthogonal to it
        a1 = np.stack([M - k1 * F, -(L - k1 * E)], -1)
        a2 = np.stack([N - k1 * G, -(M - k1 * F)], -1)
        use2 = np.linalg.norm(a2, axis=-1) > np.linalg.norm(a1, axis=-1)
        a = np.where(use2[..., None], a2, a1)
        t1 = Su * a[..., 0:1] + Sw * a[..., 1:2]
        t1n = np.linalg.norm(t1, axis=-1)
        umb = ~(t1n > 1e-9 * np.sqrt(np.maximum(E, G)) * np.linalg.norm(a, axis=-1)) | (disc <= 1e-12 * (np.abs(H) + 1e-300))
        t1 = np.where(umb[..., None], Su, t1)   # umbilic: any direction; take Su
        dir1 = _unit(t1 - n * _dot(t1, n)[..., None])
        dir2 = np.cross(n, dir1)
    nanv = np.full(area.shape, np.nan)
    k1 = np.where(degenerate, nanv, k1)
    k2 = np.where(degenerate, nanv, k2)
    K = np.where(degenerate, nanv, k1 * k2)
    Hm = np.where(degenerate, nanv, 0.5 * (k1 + k2))
    return SurfaceProps(n, k1, k2, dir1, dir2, K, Hm, degenerate, area)


def normal_curvature(d, tangent, orientation=None) -> np.ndarray:
    """Signed normal curvature (positive convex from +Z) along 3-D tangent vectors.

    ``tangent`` (..., 3) is projected on the tangent plane and expressed in (du, dw) by least
    squares; k_n = -II(t, t)/I(t, t) with the +Z normal.
    """
    Su, Sw = d.Su, d.Sw
    cr = np.cross(Su, Sw)
    if orientation is None:
        sgn = np.where(cr[..., 2] < 0, -1.0, 1.0)
    else:
        sgn = np.broadcast_to(np.asarray(orientation, dtype=np.float64), cr.shape[:-1])
    n = _unit(cr * sgn[..., None])
    E, F, G = _dot(Su, Su), _dot(Su, Sw), _dot(Sw, Sw)
    bu, bw = _dot(tangent, Su), _dot(tangent, Sw)
    with np.errstate(invalid="ignore", divide="ignore"):
        det = E * G - F * F
        du = (G * bu - F * bw) / det
        dw = (E * bw - F * bu) / det
        II = -(_dot(d.Suu, n) * du * du + 2 * _dot(d.Suw, n) * du * dw + _dot(d.Sww, n) * dw * dw)
        I = E * du * du + 2 * F * du * dw + G * dw * dw
        return II / I


def patch_orientation(patch, n: int = 9) -> float:
    """+1 if Su x Sw points mostly toward +Z on this patch, else -1 (area-weighted vote)."""
    U, W, d = patch.grid(n, n, order=1)
    cz = np.cross(d.Su, d.Sw)[..., 2]
    return 1.0 if np.sum(cz) >= 0 else -1.0


def _props_at(patch, orient, u, w):
    d = patch.evaluate(np.atleast_1d(u), np.atleast_1d(w), order=2)
    return surface_properties(d, orientation=orient)


#: the compass search's grid: offsets (25,) of a 5 x 5 grid on [-1, 1]^2 (centre at index 12)
_GRID_U, _GRID_W = (a.ravel() for a in np.meshgrid(np.linspace(-1, 1, 5), np.linspace(-1, 1, 5),
                                                   indexing="ij"))


def _refine_extreme(patch, orient, u0, w0, score, h0: float = 1.0 / 16, tol: float = 1e-10,
                    max_iter: int = 400):
    """Maximise score(props) (a scalar per point) over [0,1]^2 from (u0, w0); returns
    (value, u, w).  A compass search: a 5 x 5 grid of half-width h about the best point
    (clipped to the square) is evaluated at once; it moves to the grid's best point while that
    raises the value and halves h where the centre stays best, from ``h0`` until h < ``tol``
    (in parameter: the value is then within ~|score''| tol^2 of the local maximum)."""
    u, w = float(u0), float(w0)
    best = score(_props_at(patch, orient, u, w))[0]
    best = best if np.isfinite(best) else -np.inf
    h = float(h0)
    for _ in range(max_iter):
        if h < tol:
            break
        U = np.clip(u + h * _GRID_U, 0.0, 1.0)
        W = np.clip(w + h * _GRID_W, 0.0, 1.0)
        v = score(_props_at(patch, orient, U, W))
        v = np.where(np.isfinite(v), v, -np.inf)
        j = int(np.argmax(v))
        if v[j] > best:
            best, u, w = float(v[j]), float(U[j]), float(W[j])
        else:
            h *= 0.5
    return best, u, w


def analyze_design(design, grid: int = 97, refine: bool = True, eps: float = CURVATURE_EPS) -> dict:
    """Curvature summary of a design over a (grid x grid) parameter sample of every patch.

    Returns a dict: ``min_radius_of_curvature_mm`` (1 / the largest |k|), ``min_radius_at``
    ({patch, u, w, xyz}), ``min_concave_radius_mm`` (1 / the largest -k2 over points concave in
    some direction, saddles included: what limits a ball; None if nowhere concave),
    ``min_concave_at``, ``area_fractions`` {convex, concave, saddle, flat, degenerate}
    (area-weighted), ``area_mm2``, ``degenerate_points`` [{patch, u, w, xyz}], and
    ``max_curvature_per_mm``. Extremes found on the grid are refined by a compass search
    (:func:`_refine_extreme`); degenerate points (and their NaN curvature) are excluded from
    the extremes and listed instead; curvature is unbounded next to them, so on patches that
    have one the extremes come from the grid outside a neighbourhood of grid // 16 cells
    (flagged by ``extremes_exclude_degenerate_neighbourhood``).
    """
    wts = np.ones(grid)
    wts[0] = wts[-1] = 0.5  # trapezoid rule weights for areas
    wts = np.outer(wts, wts) / (grid - 1) ** 2
    acc = {FLAT: 0.0, CONVEX: 0.0, CONCAVE: 0.0, SADDLE: 0.0, DEGENERATE: 0.0}
    kmax = (-np.inf, None)
    cmax = (-np.inf, None)
    degen = []
    has_degenerate = set()
    for k, p in enumerate(design.patches):
        o = patch_orientation(p)
        U, W, d = p.grid(grid, grid, order=2)
        pr = surface_properties(d, orientation=o)
        cls = pr.classification(eps)
        area = pr.area_element * wts
        for c in acc:
            acc[c] += float(np.sum(area[cls == c]))
        kabs = np.maximum(np.abs(pr.k1), np.abs(pr.k2))
        # curvature is unbounded next to a degenerate point: exclude its grid neighbourhood
        near = pr.degenerate.copy()
        if near.any():
            from scipy.ndimage import binary_dilation
            near = binary_dilation(near, iterations=max(2, grid // 16))
            has_degenerate.add(k)
        kabs = np.where(near, -np.inf, kabs)
        i = np.unravel_index(np.argmax(kabs), kabs.shape)
        if kabs[i] > kmax[0]:
            kmax = (float(kabs[i]), (k, U[i], W[i], o))
        conc = np.where(near | ~(pr.k2 < -eps), -np.inf, -pr.k2)
        i = np.unravel_index(np.argmax(conc), conc.shape)
        if conc[i] > cmax[0]:
            cmax = (float(conc[i]), (k, U[i], W[i], o))
        for (a, b) in np.argwhere(pr.degenerate):
            degen.append(dict(patch=k, u=float(U[a, b]), w=float(W[a, b]), xyz=d.S[a, b].tolist()))
    total = sum(acc.values())

    def where(k, u, w):
        S = design.patches[k].evaluate(np.array([u]), np.array([w]), order=0).S[0]
        return dict(patch=int(k), u=float(u), w=float(w), xyz=[float(v) for v in S])

    out = dict(area_mm2=total,
               area_fractions={CLASS_NAMES[c]: (acc[c] / total if total > 0 else 0.0) for c in acc},
               degenerate_points=degen[:50], degenerate_count=len(degen),
               extremes_exclude_degenerate_neighbourhood=bool(has_degenerate))
    if kmax[1] is not None and np.isfinite(kmax[0]):
        k, u, w, o = kmax[1]
        v = kmax[0]
        if refine and k not in has_degenerate:
            v, u, w = _refine_extreme(design.patches[k], o, u, w,
                                      lambda pr: np.where(pr.degenerate, -np.inf,
                                                          np.maximum(np.abs(pr.k1), np.abs(pr.k2))),
                                      h0=1.0 / (grid - 1))
        out["max_curvature_per_mm"] = v
        out["min_radius_of_curvature_mm"] = 1.0 / v if v > 0 else None
        out["min_radius_at"] = where(k, u, w)
    else:
        out["max_curvature_per_mm"] = None
        out["min_radius_of_curvature_mm"] = None
        out["min_radius_at"] = None
    if cmax[1] is not None and np.isfinite(cmax[0]):
        k, u, w, o = cmax[1]
        v = cmax[0]
        if refine and k not in has_degenerate:
            v, u, w = _refine_extreme(design.patches[k], o, u, w,
                                      lambda pr: np.where(pr.degenerate | ~(pr.k2 < -eps), -np.inf, -pr.k2),
                                      h0=1.0 / (grid - 1))
        out["min_concave_radius_mm"] = 1.0 / v
        out["min_concave_at"] = where(k, u, w)
    else:
        out["min_concave_radius_mm"] = None
        out["min_concave_at"] = None
    return out


def find_creases(design, n: int = 33, angle_tol_deg: float = 0.5, dist_tol: float = 1e-7) -> list:
    """Tangent discontinuities where patches meet: list of {patches, angle_deg, kind, xyz}.

    Boundary samples of every patch are matched to samples of other patches at the same
    point (within ``dist_tol`` mm); where the +Z normals differ by more than ``angle_tol_deg``
    the edge is a crease, ``concave`` (a valley seen from +Z: a ball cannot reach into it)
    or ``convex`` (a ridge). One entry per patch pair sharing an edge, the worst sample.
    """
    from scipy.spatial import cKDTree

    t = np.linspace(0, 1, n)
    pts, nrm, inward, owner = [], [], [], []
    for k, p in enumerate(design.patches):
        o = patch_orientation(p)
        for (u, w, sgn_u, sgn_w) in ((np.zeros(n), t, 1, 0), (np.ones(n), t, -1, 0),
                                     (t, np.zeros(n), 0, 1), (t, np.ones(n), 0, -1)):
            d = p.evaluate(u, w, order=1)
            cr = np.cross(d.Su, d.Sw) * o
            cr = cr * np.where(cr[:, 2:3] < 0, -1.0, 1.0)
            pts.append(d.S)
            nrm.append(_unit(cr))
            inward.append(_unit(d.Su * sgn_u + d.Sw * sgn_w))
            owner.append(np.full(n, k))
    pts, nrm, inward, owner = map(np.concatenate, (pts, nrm, inward, owner))
    tree = cKDTree(pts)
    out = {}
    hits = {}
    for i, j in tree.query_pairs(dist_tol, output_type="ndarray"):
        a, b = owner[i], owner[j]
        if a == b or not (np.all(np.isfinite(nrm[i])) and np.all(np.isfinite(nrm[j]))):
            continue
        ang = float(np.degrees(np.arccos(np.clip(np.dot(nrm[i], nrm[j]), -1, 1))))
        if ang <= angle_tol_deg:
            continue
        key = (min(a, b), max(a, b))
        hits.setdefault(key, set()).add(tuple(np.round(pts[i], 6)))
        if key not in out or out[key]["angle_deg"] < ang:
            kind = "concave" if np.dot(nrm[i], inward[j]) > 0 else "convex"
            out[key] = dict(patches=[int(key[0]), int(key[1])], angle_deg=ang, kind=kind,
                            xyz=[float(v) for v in pts[i]])
    # a shared edge, not a single shared corner point
    return sorted((v for k, v in out.items() if len(hits[k]) >= 2), key=lambda c: -c["angle_deg"])
