"""The largest excess (scallop) and the deepest gouge, exact along the design normal.

The maps of :mod:`sim.analysis.deviation` sample the normal measure at the grid's nodes; on steep walls
and at the footprint's edge those samples are sparse on the design (a node step dx is
dx / cos(slope) along a wall), and a crest point reconstructed between two nodes' moves can
stand above the true surface where a third move, between the nodes, cut lower.  The figures
that limits are checked against are therefore settled here, on the exact machined surface of
:mod:`sim.analysis.surface`:

1. **Candidates with upper bounds.**  A node's closest-point distance ``d`` (its machined point
   is on the surface) and a crest point's (a point on or above the surface) bound the
   thickness at their foot from above: the ray from the foot along the normal leaves the
   material no later than at that point.
2. **Exact values, best first.**  Candidates are taken in decreasing order of their bound (an
   infinite bound: always evaluated); each
   gets its design point (closest point on the patches, seeded from the design's tessellation),
   its normal, and the exact thickness along it (:meth:`MachinedSurface.thickness`).  When the
   next bound is no larger than the best exact value, no remaining candidate can beat it.
3. **Refinement between samples.**  From the best few places (0.5 mm apart), a pattern search over the patch
   parameters (steps from about a node's footprint on the design down to 1e-4 mm) maximises
   the exact thickness; the patch domain bounds it, so the search reaches the footprint's edge.

A scallop counts only where the surface was left by a feed move (the hit point's move is not a
rapid and not the stock's top); a gouge wherever any move cut below the design.  Every result
carries the design point, its normal, the thickness and the moves responsible.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim.analysis.inpart import clip_thickness, crossings

REFINE_START = 8          # places refined by pattern search down to REFINE_MIN_STEP
REFINE_POOL = 16          # places refined first down to REFINE_COARSE_STEP
REFINE_COARSE_STEP = 0.005
REFINE_FLOOR = 1e-4       # mm: smaller maxima are not refined
REFINE_MIN_STEP = 1e-4    # mm: final compass step on the design
BATCH = 512               # candidates evaluated exactly per round
AHEAD = 16                 # rounds whose candidates are evaluated together (then replayed)
SEED_POOL = 512           # best exact candidates the refinement seeds are chosen from
SEED_SPREAD_MM = 0.5      # refinement seeds at least this far apart on the design


@dataclass
class Extreme:
    """A maximum of the normal measure (mm) at a design point."""

    value: float                 # thickness (excess) or depth (gouge), >= 0
    point: tuple                 # design point (x, y, z)
    normal: tuple                # unit design normal there (tool side, n_z >= 0)
    hit: tuple                   # where the normal meets the machined surface
    moves: tuple = ()            # move indices whose envelopes form the surface at the hit
    patch: int = -1
    uw: tuple = (np.nan, np.nan)
    evaluated: int = 0           # exact thickness evaluations spent
    extra: dict = field(default_factory=dict)

    def to_json(self, moves=None) -> dict:
        lines = []
        if moves is not None:
            lines = sorted({int(moves["line"][m]) for m in self.moves if m >= 0})
        return {"x": self.point[0], "y": self.point[1], "z": self.point[2],
                "normal": list(self.normal), "thickness_mm": self.value,
                "surface_point": list(self.hit), "moves": [int(m) for m in self.moves],
                "lines": lines}


class DesignFeet:
    """Closest design points of arbitrary 3-D points, and the frame (point, normal) at
    patch parameters.  Seeds come from the height field's tessellation (a k-d tree over its
    vertices, :class:`cam.design.nearest.NearestPoints`), then Newton on the patch (:func:`sim.analysis.deviation.closest_point_distance`)."""

    def __init__(self, design, heightfield):
        from cam.design.nearest import NearestPoints

        self.design = design
        self.hf = heightfield
        self.orientation = np.asarray(heightfield.orientation, float)
        self._tree = NearestPoints(heightfield._verts3d)
        self._params = heightfield._params

    def frame(self, patch, u, w):
        """(S (N, 3), unit normal (N, 3) oriented to +Z, |S_u|, |S_w|) at patch parameters."""
        patch = np.asarray(patch, np.int64).ravel()
        S = np.full((patch.size, 3), np.nan)
        n = np.full((patch.size, 3), np.nan)
        lu = np.full(patch.size, np.nan)
        lw = np.full(patch.size, np.nan)
        u = np.asarray(u, float).ravel()
        w = np.asarray(w, float).ravel()
        bezier = all(hasattr(p, "_matrix") for p in self.design.patches)
        # Bezier patches: all in one evaluation (Design.evaluate batches them); else per patch
        groups = ([np.nonzero(patch >= 0)[0]] if bezier else
                  [np.nonzero(patch == k)[0] for k in np.unique(patch) if k >= 0])
        for sel in groups:
            if sel.size == 0:
                continue
            if bezier:
                d = self.design.evaluate(patch[sel], u[sel], w[sel], order=1)
            else:
                d = self.design.patches[int(patch[sel[0]])].evaluate(u[sel], w[sel], order=1)
            c = np.cross(d.Su, d.Sw) * self.orientation[patch[sel]][:, None]
            c /= np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-300)
            c = np.where(c[:, 2:3] < 0, -c, c)
            S[sel], n[sel] = d.S, c
            lu[sel] = np.linalg.norm(d.Su, axis=1)
            lw[sel] = np.linalg.norm(d.Sw, axis=1)
        return S, n, lu, lw

    def feet(self, P, k: int = 3, on_face: bool = False):
        """Closest design points of points P (N, 3): (patch, u, w, signed distance, clamped).
        ``k`` tessellation seeds per point; the nearest interior solution wins.  ``on_face``:
        also return whether each foot lies on its trimmed face (not in a hole)."""
        from sim.analysis.deviation import closest_point_distance

        P = np.asarray(P, float).reshape(-1, 3)
        N = len(P)
        best_d = np.full(N, np.inf)
        out = (np.full(N, -1, np.int64), np.full(N, np.nan), np.full(N, np.nan),
               np.full(N, np.nan), np.ones(N, bool))
        if N == 0:
            return out + ((np.zeros(N, bool),) if on_face else ())
        k = min(k, len(self._params))
        # the points' nearest seeds (each query on its own: the same seeds in any batch)
        _, idx = self._tree.query(P, k=k)
        idx = np.asarray(idx).reshape(N, k)
        patch, uo, wo, do, eo = out
        # the k seeds of every point in one Newton solve (pointwise: the same result as k
        # solves), then per seed in order: interior beats clamped; then the nearer
        par = self._params[idx.T.ravel()]
        pk = par[:, 0].astype(np.int64)
        PP = np.tile(P, (k, 1))
        d, _, fu, fw, edge = closest_point_distance(
            self.design, pk, par[:, 1], par[:, 2], PP[:, 0], PP[:, 1], PP[:, 2],
            return_foot=True)
        # a foot in a trimmed-out part of a face (a hole) counts as clamped
        trim = getattr(self.design, "inside_trim", None)
        face = np.ones(pk.size, bool) if trim is None else trim(pk, fu, fw)
        edge = edge | ~face
        fo = np.zeros(N, bool)
        for j in range(k):
            s = slice(j * N, (j + 1) * N)
            pj, dj, ej = pk[s], d[s], edge[s]
            key = np.abs(dj) + np.where(ej, 1e6, 0.0)
            better = np.isfinite(dj) & (key < best_d)
            best_d = np.where(better, key, best_d)
            patch[better], uo[better], wo[better] = pj[better], fu[s][better], fw[s][better]
            do[better], eo[better] = dj[better], ej[better]
            fo[better] = face[s][better]
        return (patch, uo, wo, do, eo) + ((fo,) if on_face else ())


def _moves_of(th, i):
    return tuple(int(m) for m in (th.move[i], th.moves2[i]) if m >= 0)


class ExactExtremes:
    """Settles the largest excess / deepest gouge (see module doc).

    ``surface``: :class:`sim.analysis.surface.MachinedSurface`; ``move_kind``: kind per move (0 rapid);
    ``region_ok(x, y)``: optional extra test on a design point's xy (the eroded scallop region
    of a ``--margin``)."""

    def __init__(self, surface, design, heightfield, move_kind, dx, region_ok=None):
        self.surface = surface
        self.feet = DesignFeet(design, heightfield)
        self.kind = np.asarray(move_kind)
        self.dx = float(dx)
        self.region_ok = region_ok
        self.evaluations = 0

    # ---------------------------------------------------------------- exact values
    def _values(self, patch, u, w, sigma, hint, on_face=None):
        """``on_face``: whether (patch, u, w) lie on their trimmed faces, when known."""
        S, n, lu, lw = self.feet.frame(patch, u, w)
        th = self.surface.thickness(S, n, sigma, t_hint=hint)
        clip_thickness(self.feet.hf, self.surface, S, n, sigma, th)   # the ray in the part
        self.evaluations += len(S)
        ok = np.isfinite(th.t)
        if sigma > 0:
            # a scallop only where a feed move left the surface
            mv = th.move
            feed = (mv >= 0) & (self.kind[np.maximum(mv, 0)] != 0)
            ok &= feed
        else:
            ok &= th.move >= 0
        if self.region_ok is not None and ok.any():
            ok &= np.asarray(self.region_ok(S[:, 0], S[:, 1]), bool)
        trim = getattr(self.feet.design, "inside_trim", None)
        if trim is not None and ok.any():  # trimmed faces: a hole is not design
            ok &= trim(patch, u, w) if on_face is None else on_face
        val = np.where(ok, th.t, -np.inf)
        return val, S, n, lu, lw, th

    def best(self, P, bound, sigma: int, floor: float = -np.inf,
             floor_extreme: Extreme | None = None) -> Extreme | None:
        """The exact maximum over candidate points ``P`` (N, 3) with upper bounds ``bound``
        (N,) of the thickness at their feet (``sigma`` +1 excess, -1 gouge), refined between
        samples.  ``floor``: a value already established (candidates bounded below it are
        skipped)."""
        found = self.evaluate(P, bound, sigma, floor)
        return self.refine(found, sigma, floor_extreme)

    def evaluate(self, P, bound, sigma: int, floor: float = -np.inf, found=None) -> list:
        """Exact thickness at the feet of candidates ``P`` in decreasing order of ``bound``,
        until no remaining bound exceeds the best value (and ``floor``).  Returns the list
        ``found`` of (value, patch, u, w), extended."""
        P = np.asarray(P, float).reshape(-1, 3)
        bound = np.asarray(bound, float).ravel()
        order = np.argsort(-bound, kind="stable")
        found = [] if found is None else found
        best_v = max([floor] + [f[0] for f in found])
        pos = 0
        ahead = 1
        while pos < order.size:
            # ``ahead`` rounds' candidates (those above the current best) evaluated in one go
            # (every step is pointwise), then the rounds replayed one by one as if each had
            # been evaluated on its own: the same candidates, found entries and count.  The
            # look-ahead doubles from one round up to AHEAD: a search that stops after a
            # round or two (the usual case) evaluates little more than it needs
            chunk = order[pos:pos + ahead * BATCH]
            ahead = min(AHEAD, 2 * ahead)
            sel = bound[chunk] > best_v
            if not sel.any():
                break
            res = self._foot_values(P[chunk[sel]], sigma)
            slot = np.cumsum(sel) - 1          # chunk position -> row of res
            for c0 in range(0, chunk.size, BATCH):
                loc = np.arange(c0, min(c0 + BATCH, chunk.size))
                loc = loc[bound[chunk[loc]] > best_v]
                if loc.size == 0:
                    return found
                pos += BATCH
                r = slot[loc]
                good = res[0][r] >= 0
                self.evaluations += int(good.sum())
                if not good.any():
                    continue
                rg = r[good]
                val = res[4][rg]
                for q in np.nonzero(np.isfinite(val))[0]:
                    found.append((float(val[q]), int(res[0][rg[q]]), float(res[1][rg[q]]),
                                  float(res[2][rg[q]])))
                if np.isfinite(val).any():
                    best_v = max(best_v, float(val.max()))
        return found

    def _foot_values(self, P, sigma):
        """(patch, u, w, clamped, exact value or -inf) at the feet of points ``P`` (the
        evaluation count is left to the caller)."""
        patch, u, w, d, edge, face = self.feet.feet(P, on_face=True)
        val = np.full(len(P), -np.inf)
        good = patch >= 0
        if good.any():
            n0 = self.evaluations
            val[good] = self._values(patch[good], u[good], w[good], sigma,
                                     np.where(edge[good], np.abs(d[good]) * 2,
                                              np.abs(d[good])), face[good])[0]
            self.evaluations = n0
        return patch, u, w, edge, val

    def refine(self, found, sigma, floor_extreme: Extreme | None = None) -> Extreme | None:
        """Pattern search from the best few distinct places of ``found`` (none when the best
        exact value is below REFINE_FLOOR: a tenth of a micrometre is reported as sampled)."""
        if not found:
            return floor_extreme
        found = sorted(found, key=lambda f: -f[0])[:SEED_POOL]
        if found[0][0] < REFINE_FLOOR:
            found = found[:1]
        # the best few, at least SEED_SPREAD_MM apart on the design (several places, not one
        # place many times)
        pts = self.feet.frame(np.array([f[1] for f in found]), np.array([f[2] for f in found]),
                              np.array([f[3] for f in found]))[0]
        seeds, where = [], []
        for f, q in zip(found, pts):
            if len(seeds) >= REFINE_POOL:
                break
            if all(np.linalg.norm(q - w) > SEED_SPREAD_MM for w in where):
                seeds.append(f)
                where.append(q)
        # two stages: every place to REFINE_COARSE_STEP, then the best REFINE_START to the end
        if found[0][0] < REFINE_FLOOR:
            ext = self._refine(seeds[:1], sigma, min_step=np.inf)
        elif len(seeds) > REFINE_START:
            coarse = self._refine(seeds, sigma, min_step=REFINE_COARSE_STEP, states=True)
            coarse.sort(key=lambda f: -f[0])
            ext = self._refine(coarse[:REFINE_START], sigma, step0=2 * REFINE_COARSE_STEP)
        else:
            ext = self._refine(seeds, sigma)
        if floor_extreme is not None and (ext is None or floor_extreme.value >= ext.value):
            return floor_extreme
        return ext

    def _refine(self, seeds, sigma, min_step: float = REFINE_MIN_STEP, step0=None,
                states: bool = False):
        """Pattern search from each seed: the 3 x 3 offsets around it (steps in mm on the
        design, along u and w) are evaluated exactly; it moves to the best, or halves the step
        when the centre is best, down to ``min_step``.  Returns the best :class:`Extreme`, or
        with ``states`` every seed's final (value, patch, u, w)."""
        patch = np.array([s[1] for s in seeds], np.int64)
        u = np.array([s[2] for s in seeds])
        w = np.array([s[3] for s in seeds])
        val, S, n, lu, lw, th = self._values(patch, u, w, sigma, np.array([s[0] for s in seeds]))
        # first step: about one node's footprint on the design (dx / n_z on walls), <= 0.5 mm
        if step0 is None:
            step = np.clip(self.dx / np.maximum(n[:, 2], 0.05), 0.5 * self.dx, 0.5)
        else:
            step = np.full(val.size, float(step0))
        g = np.arange(-1, 2, dtype=float)
        off = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)   # (25, 2)
        off = off[np.argsort(np.abs(off).sum(axis=1), kind="stable")]        # centre first
        no = len(off)
        act = np.isfinite(val) & (val > -np.inf)
        for _ in range(60):
            ia = np.nonzero(act)[0]
            if ia.size == 0:
                break
            m = ia.size
            cu = np.clip(u[ia, None] + off[None, 1:, 0] * (step[ia] / lu[ia])[:, None], 0, 1)
            cw = np.clip(w[ia, None] + off[None, 1:, 1] * (step[ia] / lw[ia])[:, None], 0, 1)
            cp = np.repeat(patch[ia], no - 1)
            hint = np.repeat(np.maximum(val[ia], 1e-6) * 1.5 + 3 * step[ia], no - 1)
            v2, S2, n2, lu2, lw2, th2 = self._values(cp, cu.ravel(), cw.ravel(), sigma, hint)
            v2 = v2.reshape(m, no - 1)
            j = np.argmax(v2, axis=1)
            gain = v2[np.arange(m), j] > val[ia] + 1e-13
            gi = ia[gain]
            sel = np.arange(m)[gain] * (no - 1) + j[gain]
            u[gi], w[gi], val[gi] = cu.ravel()[sel], cw.ravel()[sel], v2.ravel()[sel]
            lu[gi], lw[gi] = lu2[sel], lw2[sel]
            S[gi], n[gi] = S2[sel], n2[sel]
            th.t[gi], th.move[gi], th.moves2[gi] = th2.t[sel], th2.move[sel], th2.moves2[sel]
            th.hit[gi] = th2.hit[sel]
            ng = ia[~gain]
            step[ng] /= 2.0
            act[ng] = step[ng] >= min_step
            # a seed that cannot catch up with the best within a few steps is dropped (the
            # thickness changes by about the distance moved at most, for slopes up to 1)
            act &= val >= val.max() - 3 * step
        if states:
            return [(float(val[k]), int(patch[k]), float(u[k]), float(w[k]))
                    for k in range(val.size) if np.isfinite(val[k])]
        if not np.isfinite(val).any() or val.max() == -np.inf:
            return None
        b = int(np.argmax(val))
        return Extreme(float(val[b]), tuple(float(v) for v in S[b]), tuple(float(v) for v in n[b]),
                       tuple(float(v) for v in th.hit[b]), _moves_of(th, b), int(patch[b]),
                       (float(u[b]), float(w[b])), self.evaluations)


def fix_clamped(dev, surface, heightfield, x0, y0, dx, origin=(0, 0)) -> int:
    """Replace the normal value of nodes whose closest point was clamped on a patch edge (a
    distance to the edge, not a thickness) by the exact thickness along the normal at the
    node's own design point.  Returns how many nodes were replaced.  ``origin`` (j0, i0):
    the maps are a window of a larger grid starting at that node."""
    idx = np.asarray(getattr(dev, "clamped", np.zeros(0, np.int64)), np.int64)
    if idx.size == 0:
        return 0
    ny, nx = dev.normal.shape
    j, i = np.divmod(idx, nx)
    zd = dev.design_z[j, i]
    v = dev.vertical[j, i]
    ok = np.isfinite(zd) & np.isfinite(v)
    j, i, zd, v = j[ok], i[ok], zd[ok], v[ok]
    if j.size == 0:
        return 0
    x = x0 + (i + origin[1]) * dx
    y = y0 + (j + origin[0]) * dx
    q = heightfield.query(x, y)
    n = np.asarray(q.normal, float).reshape(-1, 3)
    p = np.stack([x, y, zd], axis=1)
    sig = np.where(v >= 0, 1.0, -1.0)
    th = surface.thickness(p, n, sig, t_hint=np.maximum(np.abs(v) * np.maximum(n[:, 2], 1e-3),
                                                        1e-6))
    crossings(heightfield, x0, y0, dx)          # the footprint's edge on this lattice, once
    clip_thickness(heightfield, surface, p, n, sig, th)    # a gouge's ray inside the part only
    t = np.where(np.isfinite(th.t), th.t, np.abs(dev.normal[j, i]))
    dev.normal[j, i] = sig * t
    return int(j.size)
