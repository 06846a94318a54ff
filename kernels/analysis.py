"""Per-node analysis kernels (Taichi): the fast deviation path's interpolation and local
quadric distance (see ``sim.deviation.deviation_maps_fast`` for the maths and error budget).

``interp_deviation(X0, X1, X2, W, z, valid_cell, c, h, out_dz, out_v, out_n, out_nz)``
evaluates, for every node (j, i) of ``z`` (ny, nx), the y-pass of the separable cubic
interpolant whose x-pass results are ``X0, X1, X2`` ((ncy + 3, nx) float64: value, d/dt, d2/dt2
along x at the coarse rows), with the Lagrange weights ``W`` (3, c, 4) (derivative order,
fraction index, tap), giving the design height f, gradient g and Hessian H (scaled by 1/h);
then v = z - f, the signed distance d from (0, 0, v) to z = g.d + d'Hd/2 (one Newton step
from the tangent-plane foot), clamped to sign(v) min(|d|, |v|), and the z component of the
unit normal 1/sqrt(1 + |g|^2).  Nodes whose coarse cell (j // c, i // c) is not valid get NaN.
All arithmetic in float64, in the same order of terms as the NumPy version, divisions as
products with one reciprocal (the results agree to a few ulps).  Parallel over rows; no state.
"""

import time

import numpy as np

from kernels import sweep as _S

_k: dict = {}
_timing = {"compile_s": 0.0}


def _build(zdt):
    ti = _S._ti

    @ti.kernel
    def interp(X0: ti.types.ndarray(dtype=ti.f64, ndim=2),
               X1: ti.types.ndarray(dtype=ti.f64, ndim=2),
               X2: ti.types.ndarray(dtype=ti.f64, ndim=2),
               W: ti.types.ndarray(dtype=ti.f64, ndim=3),
               z: ti.types.ndarray(dtype=zdt, ndim=2),
               vc: ti.types.ndarray(dtype=ti.i8, ndim=2),
               c: ti.i32, sx: ti.f64,
               odz: ti.types.ndarray(dtype=ti.f64, ndim=2),
               ov: ti.types.ndarray(dtype=ti.f64, ndim=2),
               on: ti.types.ndarray(dtype=ti.f64, ndim=2),
               onz: ti.types.ndarray(dtype=ti.f64, ndim=2)):
        ny = z.shape[0]
        nx = z.shape[1]
        nvy = vc.shape[0]
        nvx = vc.shape[1]
        nan = ti.cast(0.0, ti.f64) / ti.cast(0.0, ti.f64)
        for j in range(ny):
            a = j // c
            k = j - a * c
            av = ti.min(a, nvy - 1)
            w00 = W[0, k, 0]
            w01 = W[0, k, 1]
            w02 = W[0, k, 2]
            w03 = W[0, k, 3]
            w10 = W[1, k, 0]
            w11 = W[1, k, 1]
            w12 = W[1, k, 2]
            w13 = W[1, k, 3]
            w20 = W[2, k, 0]
            w21 = W[2, k, 1]
            w22 = W[2, k, 2]
            w23 = W[2, k, 3]
            s2 = sx * sx
            cell = 0      # i // c and i % c, kept incrementally (no integer division per node)
            kk = 0
            for i in range(nx):
                cv = vc[av, ti.min(cell, nvx - 1)]
                kk += 1
                if kk == c:
                    kk = 0
                    cell += 1
                if cv == 0:
                    odz[j, i] = nan
                    ov[j, i] = nan
                    on[j, i] = nan
                    onz[j, i] = nan
                else:
                    p0 = X0[a, i]
                    p1 = X0[a + 1, i]
                    p2 = X0[a + 2, i]
                    p3 = X0[a + 3, i]
                    q0 = X1[a, i]
                    q1 = X1[a + 1, i]
                    q2 = X1[a + 2, i]
                    q3 = X1[a + 3, i]
                    fz = p0 * w00 + p1 * w01 + p2 * w02 + p3 * w03
                    gx = (q0 * w00 + q1 * w01 + q2 * w02 + q3 * w03) * sx
                    gy = (p0 * w10 + p1 * w11 + p2 * w12 + p3 * w13) * sx
                    hxx = (X2[a, i] * w00 + X2[a + 1, i] * w01 + X2[a + 2, i] * w02
                           + X2[a + 3, i] * w03) * s2
                    hxy = (q0 * w10 + q1 * w11 + q2 * w12 + q3 * w13) * s2
                    hyy = (p0 * w20 + p1 * w21 + p2 * w22 + p3 * w23) * s2
                    v = ti.cast(z[j, i], ti.f64) - fz
                    g2 = 1.0 + gx * gx + gy * gy
                    ig2 = 1.0 / g2
                    ax = v * gx * ig2
                    ay = v * gy * ig2
                    tx = gx + hxx * ax + hxy * ay
                    ty = gy + hxy * ax + hyy * ay
                    qv = gx * ax + gy * ay + 0.5 * (hxx * ax * ax + 2 * hxy * ax * ay
                                                    + hyy * ay * ay) - v
                    fx = ax + qv * tx
                    fy = ay + qv * ty
                    jxx = 1 + tx * tx + qv * hxx
                    jxy = tx * ty + qv * hxy
                    jyy = 1 + ty * ty + qv * hyy
                    det = jxx * jyy - jxy * jxy
                    if not (ti.abs(det) > 1e-300):
                        det = 1.0
                    idet = 1.0 / det
                    ax = ax - (jyy * fx - jxy * fy) * idet
                    ay = ay - (-jxy * fx + jxx * fy) * idet
                    qv = gx * ax + gy * ay + 0.5 * (hxx * ax * ax + 2 * hxy * ax * ay
                                                    + hyy * ay * ay) - v
                    d = ti.sqrt(ax * ax + ay * ay + qv * qv)
                    if qv > 0:
                        d = -d
                    elif qv == 0:
                        d = 0.0
                    # sign(v) * min(|d|, |v|)
                    dd = ti.min(ti.abs(d), ti.abs(v))
                    if v < 0:
                        dd = -dd
                    elif v == 0:
                        dd = 0.0
                    odz[j, i] = fz
                    ov[j, i] = v
                    on[j, i] = dd
                    onz[j, i] = ti.sqrt(ig2)

    return interp


def interp_deviation(X0, X1, X2, W, z, valid_cell, c, h, out_dz, out_v, out_n, out_nz):
    """See the module docstring.  Outputs are (ny, nx) float64 C-contiguous arrays."""
    _S.init(_S._state.get("requested") or "cpu")
    key = str(z.dtype)
    kern = _k.get(key)
    first = kern is None
    if first:
        kern = _build(_S._ti.f32 if z.dtype == np.float32 else _S._ti.f64)
        _k[key] = kern
    t0 = time.perf_counter()
    kern(np.ascontiguousarray(X0), np.ascontiguousarray(X1), np.ascontiguousarray(X2),
         np.ascontiguousarray(W, np.float64), z, np.ascontiguousarray(valid_cell, np.int8),
         int(c), float(1.0 / h), out_dz, out_v, out_n, out_nz)
    if first:   # the first call compiles (or loads from Taichi's offline cache)
        _timing["compile_s"] += time.perf_counter() - t0


def timings() -> dict:
    """Seconds spent in the first call of each kernel (compile or offline-cache load + run)."""
    return dict(_timing)


def available() -> bool:
    try:
        _S.init(_S._state.get("requested") or "cpu")
        return True
    except Exception:  # noqa: BLE001 - NumPy path otherwise
        return False
