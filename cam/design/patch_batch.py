"""Evaluate many Bezier patches at once, each point on its own patch.

:meth:`cam.design.bezier.Design.evaluate` finds each patch's points with one full pass over
all points per patch, which dominates with hundreds of patches. Here the points are sorted by
patch once (a no-op when they come sorted, as in the height field's Newton solves) and each
patch evaluates its contiguous run of points in place (:meth:`BezierPatch._eval_block`, the
same arithmetic as :meth:`BezierPatch.evaluate`).
"""
from __future__ import annotations

import numpy as np

from cam.design.bezier import _CHUNK, SurfaceDerivs, _nout


class PatchBatch:
    """The patches of a design evaluated together (module doc); ``order`` 0, 1 or 2."""

    def __init__(self, patches, order: int = 1):
        self.patches = list(patches)
        self.order = int(order)

    def evaluate(self, patch, u, w) -> SurfaceDerivs:
        """S (and derivatives up to ``order``) at 1-D arrays (patch index >= 0, u, w): each
        (N, 3)."""
        patch = np.asarray(patch, np.int64).ravel()
        u = np.asarray(u, np.float64).ravel()
        w = np.asarray(w, np.float64).ravel()
        nout = _nout(self.order)
        N = u.size
        out = np.empty((nout, N, 3))
        if N:
            srt = bool(np.all(patch[1:] >= patch[:-1]))
            if not srt:
                order = np.argsort(patch, kind="stable")
                patch, u, w = patch[order], u[order], w[order]
            cut = np.concatenate([[0], np.flatnonzero(patch[1:] != patch[:-1]) + 1, [N]])
            res = out if srt else np.empty_like(out)
            for s0, e in zip(cut[:-1], cut[1:]):
                p = self.patches[int(patch[s0])]
                for s in range(s0, e, _CHUNK):
                    t = min(e, s + _CHUNK)
                    p._eval_block(u[s:t], w[s:t], self.order, res[:, s:t])
            if not srt:
                out[:, order] = res
        return SurfaceDerivs(*([out[i] for i in range(nout)] + [None] * (6 - nout)))
