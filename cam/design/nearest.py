"""Exact k nearest neighbours among a fixed set of points (2-D or 3-D, mm).

:class:`NearestPoints` ``(pts)`` builds open3d's KD-tree (nanoflann) over ``pts`` (M, D);
``query(q, k=1, distance_upper_bound=inf)`` gives each row of ``q`` its ``k`` nearest points,
nearest first, as ``scipy.spatial.cKDTree.query`` does: (distances, indices), (N,) arrays for
k = 1, else (N, k).  The KD-tree picks a few more than asked (so that exact ties are all
seen); their distances are recomputed as sqrt(sum of squared coordinate differences) in
coordinate order (bit for bit what cKDTree returns), and each row is ordered by (distance,
index): of equally near points the first in ``pts`` comes first (cKDTree leaves that order to
its tree).  Neighbours farther than ``distance_upper_bound`` come back as distance inf and
index M, cKDTree's convention; ``k`` above M gives M columns.

open3d is loaded by every height field already (its ray casting seeds the height queries);
SciPy's spatial package would cost about 0.5 s of import in every process that checks or
plans a part.
"""
from __future__ import annotations

import numpy as np


class NearestPoints:
    """The k nearest of the points ``pts`` (M, D) float64 (module doc)."""

    #: extra neighbours searched beyond the k asked for (ties: points sampled more than once)
    extra = 3

    def __init__(self, pts):
        from cam.open3d_stub import load as _load_open3d
        o3d = _load_open3d()

        self.pts = np.ascontiguousarray(pts, dtype=np.float64)
        if self.pts.ndim != 2 or self.pts.shape[0] == 0:
            raise ValueError("NearestPoints needs a non-empty (M, D) array of points")
        self._o3d = o3d
        self._nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(self.pts))
        self._nns.knn_index()

    def __len__(self) -> int:
        return self.pts.shape[0]

    def query(self, q, k: int = 1, distance_upper_bound: float = np.inf):
        """(distances, indices) of the ``k`` nearest points of each row of ``q`` (N, D), nearest
        first; beyond ``distance_upper_bound`` (mm): inf and M."""
        q = np.ascontiguousarray(q, dtype=np.float64).reshape(-1, self.pts.shape[1])
        M = self.pts.shape[0]
        k = int(min(k, M))
        kq = int(min(k + self.extra, M))
        if q.shape[0] == 0:
            j = np.zeros((0, kq), np.int64)
        else:
            j = self._nns.knn_search(self._o3d.core.Tensor(q), kq)[0].numpy().astype(np.int64)
        j = j.reshape(q.shape[0], kq)
        d2 = np.zeros(j.shape)
        for a in range(self.pts.shape[1]):
            e = q[:, a, None] - self.pts[j, a]
            d2 += e * e
        d = np.sqrt(d2)
        o = np.lexsort((j, d), axis=1)[:, :k]
        d, j = np.take_along_axis(d, o, 1), np.take_along_axis(j, o, 1)
        if distance_upper_bound < np.inf:
            far = d > distance_upper_bound
            d[far] = np.inf
            j[far] = M
        return (d[:, 0], j[:, 0]) if k == 1 else (d, j)


__all__ = ["NearestPoints"]
