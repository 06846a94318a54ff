"""Tensor-product Bezier patches (polynomial or rational) and designs made of several patches.

A patch of degree (n, m) has an (n+1) x (m+1) grid of control points ``P[i, j]`` (first index
along ``u``) and optional positive weights ``w[i, j]``:

    S(u, w) = sum_ij B_i,n(u) B_j,m(w) w_ij P_ij / sum_ij B_i,n(u) B_j,m(w) w_ij      (eq. 3-15)

Evaluation is vectorised through Bernstein basis matrices: for N parameter pairs the basis
values (and their first and second derivatives) form N x (n+1) and N x (m+1) matrices, and
every derivative of S is one matrix product with the control net followed by a row-wise
contraction. Rational derivatives come from the homogeneous ones by the quotient rule.
"""
from __future__ import annotations

import dataclasses
from math import comb
from typing import NamedTuple, Optional

import numpy as np

_CHUNK = 1 << 15  # points per block: keeps the temporaries in cache


class SurfaceDerivs(NamedTuple):
    """Point and partial derivatives of a surface; each array has shape ``u.shape + (3,)``.

    ``Su, Sw`` are None when evaluated with order 0, ``Suu, Suw, Sww`` when order < 2.
    """
    S: np.ndarray
    Su: Optional[np.ndarray]
    Sw: Optional[np.ndarray]
    Suu: Optional[np.ndarray]
    Suw: Optional[np.ndarray]
    Sww: Optional[np.ndarray]


_BINOM = {}


def _binom(k: int) -> np.ndarray:
    if k not in _BINOM:
        _BINOM[k] = np.array([comb(k, i) for i in range(k + 1)], dtype=np.float64)
    return _BINOM[k]


def bernstein(n: int, t: np.ndarray, order: int = 0) -> list[np.ndarray]:
    """Bernstein basis of degree ``n`` at parameters ``t`` (1-D) and its derivatives.

    Returns ``[B, dB, ddB][:order+1]``, each of shape ``(len(t), n+1)``:
    B_i,k = C(k, i) t^i (1-t)^(k-i) (eq. 3-5) from one table of powers of t and 1-t;
    dB_i,n = n (B_i-1,n-1 - B_i,n-1) and ddB_i,n = n (n-1) (B_i-2,n-2 - 2 B_i-1,n-2 + B_i,n-2).
    """
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    N = t.size
    tp = np.empty((N, n + 1))
    sp = np.empty((N, n + 1))
    tp[:, 0] = 1.0
    sp[:, 0] = 1.0
    if n >= 1:
        tp[:, 1] = t
        sp[:, 1] = 1.0 - t
    for i in range(2, n + 1):
        np.multiply(tp[:, i - 1], t, out=tp[:, i])
        np.multiply(sp[:, i - 1], sp[:, 1], out=sp[:, i])

    def basis(k: int) -> np.ndarray:
        b = tp[:, :k + 1] * sp[:, k::-1]
        b *= _binom(k)
        return b

    out = [basis(n)]
    if order >= 1:
        d = np.zeros((N, n + 1))
        if n >= 1:
            bl = basis(n - 1)
            d[:, 1:] = bl
            d[:, :-1] -= bl
            d *= n
        out.append(d)
    if order >= 2:
        dd = np.zeros((N, n + 1))
        if n >= 2:
            bl = basis(n - 2)
            dd[:, 2:] = bl
            dd[:, 1:-1] -= 2.0 * bl
            dd[:, :-2] += bl
            dd *= n * (n - 1)
        out.append(dd)
    return out



_PAIRS = ((0, 0), (1, 0), (0, 1), (2, 0), (1, 1), (0, 2))   # (u order, w order) of S, Su, ..


def _nout(order: int) -> int:
    return 1 + (2 if order >= 1 else 0) + (3 if order >= 2 else 0)


def _elevation(k: int, n: int) -> np.ndarray:
    """L (n+1, k+1): Bernstein coefficients of degree k elevated to degree n >= k,
    sum_j c_j B_j,k = sum_i (L c)_i B_i,n (products of convex one-step elevations
    c'_i = i/(k+1) c_{i-1} + (1 - i/(k+1)) c_i, numerically stable)."""
    L = np.eye(k + 1)
    while k < n:
        E = np.zeros((k + 2, k + 1))
        for i in range(k + 2):
            if i > 0:
                E[i, i - 1] = i / (k + 1)
            if i <= k:
                E[i, i] = 1.0 - i / (k + 1)
        L = E @ L
        k += 1
    return L


def _derivative_net(net: np.ndarray, a: int, b: int) -> np.ndarray:
    """Control net of d^(a+b) S / du^a dw^b in the patch's own degree (n, m): the hodograph
    (forward differences of the net times n!/(n-a)! m!/(m-b)!, degree (n-a, m-b)) elevated back
    to (n, m).  Differences first, so equal neighbours give exact zeros (a level region has
    zero derivatives, not round-off)."""
    n, m = net.shape[0] - 1, net.shape[1] - 1
    if a > n or b > m:
        return np.zeros_like(net)
    d = net
    if a:
        d = np.diff(d, n=a, axis=0) * float(np.prod([n - q for q in range(a)]))
    if b:
        d = np.diff(d, n=b, axis=1) * float(np.prod([m - q for q in range(b)]))
    return np.einsum("ki,lj,ijd->kld", _elevation(n - a, n), _elevation(m - b, m), d)


def _eval_matrix(net: np.ndarray, order: int) -> np.ndarray:
    """M (nout * D, (n+1)(m+1)) with H = M @ E the homogeneous point and partial derivatives
    (columns: S, Su, Sw, Suu, Suw, Sww, each D wide) of a patch with control net ``net``
    (n+1, m+1, D), E the row-wise outer product of the unscaled Bernstein products
    t^i (1-t)^(n-i) of u and w (:func:`_products`): every derivative is expressed in the
    patch's own degree-(n, m) basis, the binomials folded in."""
    n, m = net.shape[0] - 1, net.shape[1] - 1
    D = net.shape[2]
    pairs = _PAIRS[:_nout(order)]
    cu = np.array([comb(n, i) for i in range(n + 1)], float)
    cw = np.array([comb(m, j) for j in range(m + 1)], float)
    M = np.empty((n + 1, m + 1, len(pairs), D))
    for q, (a, b) in enumerate(pairs):
        C = _derivative_net(net, a, b)
        M[:, :, q, :] = C * (cu[:, None] * cw[None, :])[..., None]
    return np.ascontiguousarray(M.reshape((n + 1) * (m + 1), len(pairs) * D).T)


def _products(u: np.ndarray, w: np.ndarray, degree) -> np.ndarray:
    """E ((n+1)(m+1), N): E[i (m+1) + j, p] = u^i (1-u)^(n-i) w^j (1-w)^(m-j) at point p.
    The powers of u and w are formed together (one (2, N) array: the same arithmetic per
    value as :func:`_unscaled` of each, in fewer operations for the small batches of Newton
    solves)."""
    n, m = degree
    N = u.size
    if n == m:
        t = np.empty((2, N))
        t[0] = u
        t[1] = w
        T = _unscaled(t, n)                                   # (n+1, 2, N)
        return (T[:, None, 0, :] * T[None, :, 1, :]).reshape(-1, N)
    k = max(n, m)
    tp = np.empty((k + 1, 2, N))                              # t^i of (u, w)
    sp = np.empty((k + 1, 2, N))                              # (1 - t)^i
    tp[0] = 1.0
    sp[0] = 1.0
    tp[1, 0] = u
    tp[1, 1] = w
    np.subtract(1.0, tp[1], out=sp[1])
    for i in range(2, k + 1):
        np.multiply(tp[i - 1], tp[1], out=tp[i])
        np.multiply(sp[i - 1], sp[1], out=sp[i])
    Eu = tp[:n + 1, 0] * sp[n::-1, 0]
    Ew = tp[:m + 1, 1] * sp[m::-1, 1]
    return (Eu[:, None, :] * Ew[None, :, :]).reshape(-1, N)


def _unscaled(t: np.ndarray, n: int) -> np.ndarray:
    """t^i (1-t)^(n-i), i = 0..n: (n+1,) + t.shape."""
    tp = np.empty((n + 1,) + t.shape)
    sp = np.empty((n + 1,) + t.shape)
    tp[0] = 1.0
    sp[n] = 1.0
    tp[1:] = t
    np.subtract(1.0, t, out=sp[n - 1])
    for i in range(2, n + 1):
        np.multiply(tp[i - 1], t, out=tp[i])
        np.multiply(sp[n - i + 1], sp[n - 1], out=sp[n - i])
    tp *= sp
    return tp


def _finish(H: np.ndarray, order: int, rational: bool, out: np.ndarray) -> None:
    """Cartesian point and derivatives (into ``out`` (nout, N, 3)) from the homogeneous ones
    H (nout * D, N) (rows: S_x, S_y, S_z[, h] per derivative), by the quotient rule where
    rational."""
    nout = out.shape[0]
    N = H.shape[1]
    if not rational:
        out[...] = H.reshape(nout, 3, N).transpose(0, 2, 1)
        return
    H = H.reshape(nout, 4, N)
    A = H[:, :3]                                          # (nout, 3, N)
    h = H[:, 3:]                                          # (nout, 1, N)
    inv = 1.0 / h[0]                                      # (1, N)
    X = np.empty((nout, 3, N))
    S = X[0]
    np.multiply(A[0], inv, out=S)
    if order >= 1:
        np.multiply(A[1:3] - h[1:3] * S, inv, out=X[1:3])
    if order >= 2:
        Su, Sw = X[1], X[2]
        # Suu = (A_uu - 2 h_u Su - h_uu S) / h, Suw = (A_uw - h_u Sw - h_w Su - h_uw S) / h,
        # Sww = (A_ww - 2 h_w Sw - h_ww S) / h
        T = A[3:6] - h[3:6] * S
        T[0::2] -= (2.0 * h[1:3]) * X[1:3]                # the Suu and Sww rows at once
        T[1] -= h[1] * Sw + h[2] * Su
        np.multiply(T, inv, out=X[3:6])
    out[...] = X.transpose(0, 2, 1)


def _apply(spec: str, M: np.ndarray, E: np.ndarray) -> np.ndarray:
    """``np.einsum(spec, M, E)`` (``spec`` "ck,kp->cp" or "pck,kp->cp": H = M E per point p),
    with each point's sum over k in the same order whatever the number of points: for a
    single point einsum's inner loop runs over k with both operands contiguous and sums in
    SIMD lanes (another rounding), so a single point is evaluated as a pair (itself twice)
    and every point's value depends on that point alone, not on the batch it came in."""
    if E.shape[1] == 1:
        E = np.repeat(E, 2, axis=1)
        if M.ndim == 3:
            M = np.repeat(M, 2, axis=0)
        return np.einsum(spec, M, E, optimize=False)[:, :1]
    return np.einsum(spec, M, E, optimize=False)


_GROUP_MIN = 2048   # points from which a mixed block is evaluated patch by patch


def _eval_stacked(stack, patch, u, w, order, out):
    """Points on patches of one degree and kind (``stack`` from ``Design._stack``), each on its
    own patch; NaN where patch < 0.

    Points all on one patch (two or more), or many points (``_GROUP_MIN``): one product per
    patch with its points; else every point on every patch in one product, each point's own
    patch kept (cheaper for a small mixed block).  Each point's values are the same bit for
    bit either way, except in a one-point product, whose sums run in another order: one point
    takes the product with every patch, and a patch with one point of a block is given it
    twice."""
    M, degree, rational = stack
    K, C, _ = M.shape
    N = u.size
    if K > 1 and N > 1:
        lo, hi = int(patch.min()), int(patch.max())
        if hi >= K:
            raise IndexError("patch index out of range")
        if lo == hi and lo >= 0:
            H = _apply("ck,kp->cp", M[lo], _products(u, w, degree))
            _finish(H, order, rational, out)
            return
    if K > 1 and N >= _GROUP_MIN:
        if lo < 0:
            out[:, patch < 0] = np.nan
        for k in range(max(lo, 0), hi + 1):
            sel = np.flatnonzero(patch == k)
            if sel.size == 0:
                continue
            H = _apply("ck,kp->cp", M[k], _products(u[sel], w[sel], degree))
            part = np.empty((out.shape[0], sel.size, 3))
            _finish(H, order, rational, part)
            out[:, sel] = part
        return
    bad = patch < 0
    anybad = bool(bad.any())
    if anybad:
        E = _products(np.where(bad, 0.0, u), np.where(bad, 0.0, w), degree)
    else:
        E = _products(u, w, degree)
    H = _apply("ck,kp->cp", M.reshape(K * C, -1), E)
    if K > 1:
        if N == 1 and int(patch[0]) >= K:
            raise IndexError("patch index out of range")
        # each point's rows of its own patch (a selection: the values are H's)
        pk = np.where(bad, 0, patch) if anybad else patch
        if K == 2:
            H = np.where(pk == 1, H[C:], H[:C])
        else:
            H = np.ascontiguousarray(H.reshape(K, C, N)[pk, :, np.arange(N)].T)
    elif np.any(patch > 0):
        raise IndexError("patch index out of range")
    _finish(H, order, rational, out)
    if anybad:
        out[:, bad] = np.nan

@dataclasses.dataclass
class BezierPatch:
    """One tensor-product Bezier patch; ``points`` (n+1, m+1, 3), ``weights`` (n+1, m+1) or None."""
    points: np.ndarray
    weights: Optional[np.ndarray] = None

    def __post_init__(self):
        self.points = np.ascontiguousarray(self.points, dtype=np.float64)
        if self.points.ndim != 3 or self.points.shape[2] != 3 or min(self.points.shape[:2]) < 2:
            raise ValueError(f"points must be (n+1, m+1, 3) with n, m >= 1, got {self.points.shape}")
        if self.weights is not None:
            self.weights = np.ascontiguousarray(self.weights, dtype=np.float64)
            if self.weights.shape != self.points.shape[:2]:
                raise ValueError("weights shape does not match the control grid")
            if not np.all(self.weights > 0):
                raise ValueError("weights must be positive")
            if np.all(self.weights == self.weights.flat[0]):
                # constant weights are polynomial; keep them but evaluation is the same
                pass
        n, m = self.degree
        if self.weights is None:
            self._net = self.points.reshape((n + 1) * (m + 1), 3)
        else:
            h = np.concatenate([self.points * self.weights[..., None], self.weights[..., None]], axis=2)
            self._net = h.reshape((n + 1) * (m + 1), 4)

    @property
    def degree(self) -> tuple[int, int]:
        return self.points.shape[0] - 1, self.points.shape[1] - 1

    @property
    def rational(self) -> bool:
        return self.weights is not None

    def evaluate(self, u, w, order: int = 2) -> SurfaceDerivs:
        """S and its partial derivatives up to ``order`` (0, 1 or 2) at arrays ``u, w`` (same shape)."""
        u = np.asarray(u, dtype=np.float64)
        w = np.asarray(w, dtype=np.float64)
        if u.shape != w.shape:
            u, w = np.broadcast_arrays(u, w)
        shape = u.shape
        uf, wf = u.reshape(-1), w.reshape(-1)
        N = uf.size
        nout = 1 + (2 if order >= 1 else 0) + (3 if order >= 2 else 0)
        out = np.empty((nout, N, 3))
        for s in range(0, N, _CHUNK):
            e = min(N, s + _CHUNK)
            self._eval_block(uf[s:e], wf[s:e], order, out[:, s:e])
        res = [out[k].reshape(shape + (3,)) for k in range(nout)]
        res += [None] * (6 - nout)
        return SurfaceDerivs(*res)

    def evaluate_flat(self, uf, wf, order: int = 2) -> np.ndarray:
        """:meth:`evaluate` of 1-D float64 arrays as one array (nout, N, 3) (rows S, Su, Sw,
        Suu, Suw, Sww up to ``order``; the same values)."""
        N = uf.size
        out = np.empty((_nout(order), N, 3))
        for s in range(0, N, _CHUNK):
            e = min(N, s + _CHUNK)
            self._eval_block(uf[s:e], wf[s:e], order, out[:, s:e])
        return out

    def _eval_block(self, u: np.ndarray, w: np.ndarray, order: int, out: np.ndarray) -> None:
        M = self._matrix(order)
        # (nout * D, N) homogeneous; a plain loop product, not BLAS (whose threads only add
        # overhead to these thin products)
        H = _apply("ck,kp->cp", M, _products(u, w, self.degree))
        _finish(H, order, self.rational, out)

    def _matrix(self, order: int) -> np.ndarray:
        """The patch's evaluation matrix for ``order`` (cached, see :func:`_eval_matrix`)."""
        cache = self.__dict__.setdefault("_mats", {})
        M = cache.get(order)
        if M is None:
            M = cache[order] = _eval_matrix(self._net.reshape(self.degree[0] + 1, self.degree[1] + 1, -1),
                                            order)
        return M

    def grid(self, nu: int, nw: int, order: int = 0) -> tuple[np.ndarray, np.ndarray, SurfaceDerivs]:
        """Evaluate on a regular (nu, nw) parameter grid; returns (U, W, derivs), U[i, j] = i/(nu-1)."""
        U, W = np.meshgrid(np.linspace(0, 1, nu), np.linspace(0, 1, nw), indexing="ij")
        return U, W, self.evaluate(U, W, order)

    def hull_bounds(self) -> np.ndarray:
        """Bounds of the control net (a patch lies inside it): ndarray (2, 3)."""
        p = self.points.reshape(-1, 3)
        return np.array([p.min(0), p.max(0)])


@dataclasses.dataclass
class Design:
    """A design: named list of patches; ``source`` is the file it came from (or None)."""
    name: str
    patches: list
    source: Optional[str] = None

    def evaluate(self, patch, u, w, order: int = 2) -> SurfaceDerivs:
        """Evaluate points given per-point patch indices (arrays of equal shape)."""
        patch = np.asarray(patch)
        u = np.asarray(u, dtype=np.float64)
        w = np.asarray(w, dtype=np.float64)
        if not patch.shape == u.shape == w.shape:
            patch, u, w = np.broadcast_arrays(patch, u, w)
        shape = u.shape
        out = self.evaluate_flat(patch.reshape(-1), u.reshape(-1), w.reshape(-1), order)
        nout = out.shape[0]
        res = [out[i].reshape(shape + (3,)) for i in range(nout)] + [None] * (6 - nout)
        return SurfaceDerivs(*res)

    def evaluate_flat(self, pf, uf, wf, order: int = 2) -> np.ndarray:
        """:meth:`evaluate` of 1-D arrays (patch indices, float64 u and w of one length N) as
        one array (nout, N, 3): rows S, Su, Sw, Suu, Suw, Sww up to ``order`` (the same values:
        for callers that treat the derivatives as the rows of one array)."""
        nout = _nout(order)
        stack = self._stack(order)
        if stack is not None:
            out = np.empty((nout, uf.size, 3))
            if 0 < uf.size <= _CHUNK:
                _eval_stacked(stack, pf, uf, wf, order, out)
                return out
            for s in range(0, uf.size, _CHUNK):
                e = min(uf.size, s + _CHUNK)
                _eval_stacked(stack, pf[s:e], uf[s:e], wf[s:e], order, out[:, s:e])
        else:  # every patch at once, each point on its own (cam.design.patch_batch)
            from cam.design.patch_batch import patch_batch

            out = np.full((nout, uf.size, 3), np.nan)
            sel = np.nonzero(pf >= 0)[0]
            if sel.size:
                d = patch_batch(self, order).evaluate(pf[sel], uf[sel], wf[sel])
                for i in range(nout):
                    out[i, sel] = d[i]
        return out

    #: most patches evaluated all at once (every point on every patch, then the own one kept)
    STACK_PATCHES = 4

    def _stack(self, order: int):
        """(matrices (K, C, Kb), degree, rational) of all patches for one product per point
        block, where there are at most STACK_PATCHES of one degree and kind; else None."""
        key = (order, tuple(id(p) for p in self.patches))
        cache = self.__dict__.setdefault("_stacks", {})
        if key not in cache:
            ps = self.patches
            ok = (0 < len(ps) <= self.STACK_PATCHES
                  and all(p.degree == ps[0].degree and p.rational == ps[0].rational for p in ps))
            if len(cache) > 8:
                cache.clear()
            cache[key] = ((np.stack([p._matrix(order) for p in ps]), ps[0].degree, ps[0].rational)
                          if ok else None)
        return cache[key]

    @property
    def bounds(self) -> np.ndarray:
        """Axis-aligned bounds of the surface itself, ndarray (2, 3) (not of the control net).

        Branch and bound on the patches' Bernstein nets (:func:`_exact_bounds`): each bound
        lies at most ``BOUNDS_RTOL`` (1e-15) times the extreme's magnitude (at least 1 mm)
        outside the surface's extreme, never inside (bar rounding).
        """
        if getattr(self, "_bounds", None) is None:
            self._bounds = _exact_bounds(self.patches)
        return self._bounds.copy()

    def hull_bounds(self) -> np.ndarray:
        b = np.array([p.hull_bounds() for p in self.patches])
        return np.array([b[:, 0].min(0), b[:, 1].max(0)])


#: how far the bounds :func:`_exact_bounds` returns may lie outside the surface's extremes,
#: relative to the extreme's magnitude (at least 1 mm): 1e-15 of it, about four roundings of
#: the coordinate itself
BOUNDS_RTOL = 1e-15


def _halves(A: np.ndarray, axis: int) -> tuple[np.ndarray, np.ndarray]:
    """de Casteljau at t = 1/2 along ``axis`` (1: u, 2: w) of Bernstein nets ``A``
    (N, n+1, m+1, C): the nets of the two halves (each the same shape)."""
    B = np.moveaxis(A, axis, 0).copy()
    n = B.shape[0] - 1
    lo = np.empty_like(B)
    hi = np.empty_like(B)
    lo[0], hi[n] = B[0], B[n]
    for r in range(1, n + 1):
        B[:n + 1 - r] = 0.5 * (B[:n + 1 - r] + B[1:n + 2 - r])
        lo[r], hi[n - r] = B[0], B[n - r]
    return np.moveaxis(lo, 0, axis), np.moveaxis(hi, 0, axis)


def _exact_bounds(patches, tol: float | None = None, max_cells: int = 1 << 16,
                  max_levels: int = 80) -> np.ndarray:
    """Axis-aligned bounds (2, 3) of the patches' surface by branch and bound on their
    Bernstein nets: a (rational, positive-weight) patch lies within the range of its control
    points' coordinates and passes through its corner control points, so over a set of
    sub-patches (de Casteljau halves) the largest corner coordinate is attained and the
    largest control coordinate is an upper bound.  Sub-patches whose upper bound is within
    ``tol`` (mm; default ``BOUNDS_RTOL`` times the magnitude of that best value, at least 1 mm)
    of the best attained value over all patches are closed, the others halved (along
    the parameter whose net bends most), until none is left: each returned bound is then at
    most ``tol`` outside the surface's extreme and never inside it (bar rounding of the
    coordinates).  Past ``max_levels`` halvings or ``max_cells`` open sub-patches of one
    degree the search stops with the open sub-patches' control range (still outside the
    surface, only looser)."""
    lo_hi = np.empty((2, 3))
    groups: dict = {}
    for p in patches:
        groups.setdefault((p.degree, p.weights is not None), []).append(p)
    best = np.full(6, -np.inf)      # best attained value of s * x_c, task t = 2 c + (s < 0)
    bound = np.full(6, -np.inf)     # largest upper bound of the closed sub-patches
    sgn = np.array([1.0, -1.0] * 3)
    for ((n, m), rational), ps in groups.items():
        P = np.stack([p.points for p in ps])                               # (K, n+1, m+1, 3)
        if rational:
            Wt = np.stack([p.weights for p in ps])[..., None]
            H = np.concatenate([P * Wt, Wt], axis=-1)
        else:
            H = P
        # one net per (patch, task): the task's signed homogeneous coordinate (and the weight)
        task = np.tile(np.arange(6), len(ps))
        c = task // 2
        A = H[np.repeat(np.arange(len(ps)), 6)]                            # (6K, n+1, m+1, D)
        V = A[np.arange(A.shape[0]), :, :, c] * sgn[task][:, None, None]
        A = np.stack([V, A[..., 3]], axis=-1) if rational else V[..., None]
        for level in range(max_levels + 1):
            Q = A[..., 0] / A[..., 1] if rational else A[..., 0]
            ub = Q.max(axis=(1, 2))
            att = np.maximum(np.maximum(Q[:, 0, 0], Q[:, 0, -1]), np.maximum(Q[:, -1, 0], Q[:, -1, -1]))
            np.maximum.at(best, task, att)
            bt = best[task]
            open_ = ub > bt + (BOUNDS_RTOL * np.maximum(1.0, np.abs(bt)) if tol is None else tol)
            np.maximum.at(bound, task[~open_], ub[~open_])
            if not open_.any():
                break
            A, task, Q = A[open_], task[open_], Q[open_]
            if level == max_levels or A.shape[0] > max_cells:
                np.maximum.at(bound, task, Q.max(axis=(1, 2)))
                break
            # halve along the parameter whose net bends most (second differences)
            bu = (np.abs(Q[:, 2:] - 2.0 * Q[:, 1:-1] + Q[:, :-2]).max(axis=(1, 2)) if n >= 2
                  else np.zeros(Q.shape[0]))
            bw = (np.abs(Q[:, :, 2:] - 2.0 * Q[:, :, 1:-1] + Q[:, :, :-2]).max(axis=(1, 2)) if m >= 2
                  else np.zeros(Q.shape[0]))
            along_u = bu >= bw
            parts, tasks = [], []
            for axis, sel in ((1, along_u), (2, ~along_u)):
                if sel.any():
                    parts.extend(_halves(A[sel], axis))
                    tasks.extend([task[sel]] * 2)
            A, task = np.concatenate(parts), np.concatenate(tasks)
    ext = np.maximum(best, bound) * sgn
    lo_hi[0], lo_hi[1] = ext[1::2], ext[0::2]
    return lo_hi


def tessellate(design: Design, chord_tol: float = 0.01, max_n: int = 1500):
    """Triangle mesh of a design within ``chord_tol`` (mm) of the surface.

    Per patch a regular parameter grid whose steps bound the chord error
    e <= (hu^2 |Suu| + 2 hu hw |Suw| + hw^2 |Sww|) / 8 (maxima sampled on a 17x17 grid, with a
    25 % safety factor). Returns (vertices (V, 3), faces (F, 3) int64, patch_of_face (F,),
    measured) where ``measured`` is the largest distance, over every triangle's centroid
    parameters, between the surface and the triangle's plane-point (a check of the bound).
    """
    verts, faces, owner = [], [], []
    off = 0
    measured = 0.0
    for k, p in enumerate(design.patches):
        U, W, d = p.grid(17, 17, order=2)
        a = float(np.max(np.linalg.norm(d.Suu, axis=-1)))
        b = float(np.max(np.linalg.norm(d.Suw, axis=-1)))
        c = float(np.max(np.linalg.norm(d.Sww, axis=-1)))
        # equal split of the budget between the u and w directions
        budget = 8.0 * chord_tol / 1.25
        nu = int(np.clip(np.ceil(np.sqrt((a + b) / (budget / 2)) if a + b > 0 else 1), 1, max_n))
        nw = int(np.clip(np.ceil(np.sqrt((c + b) / (budget / 2)) if c + b > 0 else 1), 1, max_n))
        U, W, d = p.grid(nu + 1, nw + 1, order=0)
        S = d.S
        idx = np.arange((nu + 1) * (nw + 1)).reshape(nu + 1, nw + 1) + off
        i0, i1, i2, i3 = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
        f = np.concatenate([np.stack([i0, i1, i2], 1), np.stack([i0, i2, i3], 1)])
        verts.append(S.reshape(-1, 3))
        faces.append(f)
        owner.append(np.full(len(f), k))
        # check: surface at each triangle's centroid parameters vs the triangle's centroid
        Uf, Wf = U.ravel(), W.ravel()
        fl = f - off
        uc, wc = Uf[fl].mean(1), Wf[fl].mean(1)
        Sc = p.evaluate(uc, wc, order=0).S
        Vf = S.reshape(-1, 3)
        cen = Vf[fl].mean(1)
        nrm = np.cross(Vf[fl[:, 1]] - Vf[fl[:, 0]], Vf[fl[:, 2]] - Vf[fl[:, 0]])
        nn = np.linalg.norm(nrm, axis=1)
        ok = nn > 0
        dist = np.abs(np.einsum("ij,ij->i", Sc[ok] - cen[ok], nrm[ok] / nn[ok, None]))
        if dist.size:
            measured = max(measured, float(dist.max()))
        off += (nu + 1) * (nw + 1)
    return np.concatenate(verts), np.concatenate(faces), np.concatenate(owner), measured
