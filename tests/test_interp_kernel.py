"""kernels.analysis.interp_deviation (the fast deviation path's per-node kernel) against a
per-node evaluation written here from the module's definition: the separable cubic
interpolant's y-pass (centred cells) or the 4 x 4 Lagrange stencil from the coarse heights
(shifted cells), one Newton step on the local quadric from the tangent-plane foot, the clamp
sign(v) min(|d|, |v|), n_z = 1 / sqrt(1 + |g|^2) and the node classes.  The cell codes come in
runs of every length (the kernel evaluates runs of centred cells in blocks of
``kernels.analysis.BLOCK`` nodes), the row length is no multiple of the cell or the block."""
import numpy as np
import pytest

from kernels import analysis as KA


def lagrange(t, der):
    t = float(t)
    if der == 0:
        return np.array([-t * (t - 1) * (t - 2) / 6, (t + 1) * (t - 1) * (t - 2) / 2,
                         -(t + 1) * t * (t - 2) / 2, (t + 1) * t * (t - 1) / 6])
    if der == 1:
        return np.array([-(3 * t * t - 6 * t + 2) / 6, (3 * t * t - 4 * t - 1) / 2,
                         -(3 * t * t - 2 * t - 2) / 2, (3 * t * t - 1) / 6])
    return np.array([-(6 * t - 6) / 6, (6 * t - 4) / 2, -(6 * t - 2) / 2, (6 * t) / 6])


def quadric_step(v, gx, gy, hxx, hxy, hyy):
    """Signed distance from (0, 0, v) to z = g.d + d'Hd/2 after one Newton step on the foot
    equations from the tangent plane's foot (positive where the point is above)."""
    q = lambda ax, ay: gx * ax + gy * ay + 0.5 * (hxx * ax * ax + 2 * hxy * ax * ay  # noqa: E731
                                                  + hyy * ay * ay) - v
    g2 = 1.0 + gx * gx + gy * gy
    ax, ay = v * gx / g2, v * gy / g2
    tx, ty = gx + hxx * ax + hxy * ay, gy + hxy * ax + hyy * ay
    qv = q(ax, ay)
    F = np.array([ax + qv * tx, ay + qv * ty])
    J = np.array([[1 + tx * tx + qv * hxx, tx * ty + qv * hxy],
                  [tx * ty + qv * hxy, 1 + ty * ty + qv * hyy]])
    ax, ay = np.array([ax, ay]) - np.linalg.solve(J, F)
    qv = q(ax, ay)
    return -np.sign(qv) * np.sqrt(ax * ax + ay * ay + qv * qv)


@pytest.mark.skipif(not KA.available(), reason="Taichi is not available")
def test_interp_kernel_runs_blocks_and_codes():
    rng = np.random.default_rng(11)
    c, h = 6, 0.06
    sx = 1.0 / h
    ncy, ncx = 9, 61
    ny, nx = ncy * c - 2, ncx * c - 5           # the last cells partly outside the map
    Zc = 0.3 * np.sin(np.arange(ncy + 3)[:, None] * 0.7) * np.cos(np.arange(ncx + 3)[None] * 0.3)
    Zc += 0.01 * rng.standard_normal(Zc.shape)
    X0, X1, X2 = (rng.normal(0, s, (ncy + 3, ncx * c)) for s in (0.2, 0.3, 0.5))
    W = np.stack([np.stack([lagrange(k / c, d) for k in range(c)]) for d in range(3)])
    # cell codes in runs: long centred runs (several blocks), single cells, every code
    codes = []
    for a in range(ncy):
        row, i = [], 0
        while len(row) < ncx:
            kind = rng.choice(["run", "one"], p=[0.4, 0.6])
            if kind == "run":
                row += [1] * int(rng.integers(1, 40))
            else:
                row.append(int(rng.choice([-1, 0, 1, 2, 3, 5, 6, 7, 9, 10])))
        codes.append(row[:ncx])
    vc = np.array(codes, np.int8)
    for a, cell in zip(*np.nonzero(vc >= 2)):     # a shifted stencil stays on the coarse grid
        sy, sxh = divmod(int(vc[a, cell]) - 2, 3)
        if not (0 <= a + sy - 1 and a + sy + 2 < ncy + 3 and 0 <= cell + sxh - 1
                and cell + sxh + 2 < ncx + 3):
            vc[a, cell] = 1
    z = rng.uniform(-0.2, 0.2, (ny, nx)) + 0.1
    z[0, 5] = 0.0                                  # v = 0 somewhere is harmless
    x_in = rng.random(nx) > 0.2
    y_in = rng.random(ny) > 0.2
    vex = 0.15
    outs = [np.full((ny, nx), 7.0), np.full((ny, nx), 7.0), np.full((ny, nx), 7.0, np.float32)]
    cls = np.full((ny, nx), 9, np.uint8)
    KA.interp_deviation(X0, X1, X2, W, z, vc, c, h, *outs, Zc=Zc, out_cls=cls, x_in=x_in,
                        y_in=y_in, v_exact=vex)
    vv, nn, nz = outs
    seen = set()
    for j in range(ny):
        a, k = divmod(j, c)
        for i in range(nx):
            cell = min(i // c, ncx - 1)
            cv = int(vc[a, cell])
            seen.add(cv)
            if cv <= 0:
                assert np.isnan(vv[j, i]) and np.isnan(nn[j, i])
                assert np.isnan(nz[j, i])
                assert cls[j, i] == (1 if cv < 0 and x_in[i] and y_in[j] else 0)
                continue
            if cv == 1:
                f = W[0, k] @ X0[a:a + 4, i]
                gx = W[0, k] @ X1[a:a + 4, i] * sx
                gy = W[1, k] @ X0[a:a + 4, i] * sx
                hxx = W[0, k] @ X2[a:a + 4, i] * sx * sx
                hxy = W[1, k] @ X1[a:a + 4, i] * sx * sx
                hyy = W[2, k] @ X0[a:a + 4, i] * sx * sx
            else:
                sy, sxh = divmod(cv - 2, 3)
                sy, sxh = sy - 1, sxh - 1
                ty, tx = k / c - sy, (i - (i // c) * c) / c - sxh
                Z = Zc[a + sy:a + sy + 4, i // c + sxh:i // c + sxh + 4]
                wy = [lagrange(ty, d) for d in range(3)]
                wx = [lagrange(tx, d) for d in range(3)]
                f = wy[0] @ Z @ wx[0]
                gx, gy = wy[0] @ Z @ wx[1] * sx, wy[1] @ Z @ wx[0] * sx
                hxx = wy[0] @ Z @ wx[2] * sx * sx
                hxy = wy[1] @ Z @ wx[1] * sx * sx
                hyy = wy[2] @ Z @ wx[0] * sx * sx
            v = z[j, i] - f
            d = quadric_step(v, gx, gy, hxx, hxy, hyy)
            d = np.sign(v) * min(abs(d), abs(v))
            tol = 1e-12
            assert abs((z[j, i] - vv[j, i]) - f) <= tol * (1 + abs(f)), (j, i, cv)
            assert abs(vv[j, i] - v) <= tol * (1 + abs(v)), (j, i, cv)
            assert abs(nn[j, i] - d) <= 1e-10 * (1 + abs(d)), (j, i, cv, nn[j, i], d)
            # the normal's z component is stored as float32: the float64 value rounded once
            nz64 = 1 / np.sqrt(1 + gx * gx + gy * gy)
            assert abs(float(nz[j, i]) - nz64) <= 2.0 ** -24 * nz64 + tol, (j, i, cv)
            assert cls[j, i] == (2 if abs(v) < vex else 3), (j, i, cv)
    assert seen >= {-1, 0, 1, 2, 3, 5, 6, 7, 9, 10}
    # the centred runs reach several blocks of the kernel's vectorised loop
    runs = max(len(r) for row in vc.tolist() for r in "".join("1" if v == 1 else "." for v in row).split("."))
    assert runs * c > 2 * KA.BLOCK
