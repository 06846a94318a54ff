"""HeightField: exact z(x, y) and normals at arbitrary xy, footprint mask, height-field check."""
import math

import numpy as np
import pytest

from cam.design.bezier import BezierPatch, Design
from cam.design.design_io import load_design
from cam.design.heightfield import HeightField
from conftest import ROOT

DESIGNS = ROOT / "data" / "designs"


@pytest.fixture(scope="module")
def case_hf():
    return HeightField(load_design(DESIGNS / "case_study_corrected.json"))


@pytest.fixture(scope="module")
def die_hf():
    return HeightField(load_design(DESIGNS / "cubic_bezier_die.json"))


def roundtrip(hf, n=20000, seed=0):
    d = hf.design
    rng = np.random.default_rng(seed)
    k = rng.integers(0, len(d.patches), n)
    u, w = rng.random(n), rng.random(n)
    e = d.evaluate(k, u, w, order=1)
    q = hf.query(e.S[:, 0], e.S[:, 1])
    nrm = np.cross(e.Su, e.Sw)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    nrm *= np.where(nrm[:, 2:3] < 0, -1, 1)
    return e, q, nrm


@pytest.mark.parametrize("name", ["case_study_corrected", "cubic_bezier_die", "compound_crhs_die",
                                  "case_study_printed"])
def test_roundtrip_exact(name, case_hf, die_hf):
    hf = {"case_study_corrected": case_hf, "cubic_bezier_die": die_hf}.get(name) \
        or HeightField(load_design(DESIGNS / f"{name}.json"))
    e, q, nrm = roundtrip(hf)
    assert q.inside.all()
    err = np.abs(q.z - e.S[:, 2])
    # exact to 1e-9 mm wherever the slope |grad z| < 1000 (n_z > 1e-3); closer to a vertical
    # wall z is ill-conditioned in xy by nature, the residual is 1e-12 mm times the slope
    ok = nrm[:, 2] > 1e-3
    assert np.max(err[ok]) < 1e-9
    slope = np.sqrt(1 - nrm[~ok, 2] ** 2) / np.maximum(nrm[~ok, 2], 1e-300)
    if (~ok).any():
        assert np.all(err[~ok] <= 1e-9 + 1e-11 * slope)
    good = ok & (np.linalg.norm(np.cross(e.Su, e.Sw), axis=1) > 1e-6)
    assert np.max(np.abs(q.normal[good] - nrm[good])) < 1e-9
    assert np.all(q.normal[q.inside, 2] >= 0)


def test_die_height_closed_form(die_hf):
    """z = -sqrt(R(x)^2 - y^2) with the Table 5-1 cubic R = 27.5 - 7.5 (3t^2 - 2t^3), t = x/13."""
    rng = np.random.default_rng(4)
    x = rng.uniform(0, 13, 50000)
    t = x / 13
    R = 27.5 - 7.5 * (3 * t ** 2 - 2 * t ** 3)
    y = R * rng.uniform(-0.95, 0.95, x.size)
    q = die_hf.query(x, y)
    assert q.inside.all()
    assert np.max(np.abs(q.z + np.sqrt(R ** 2 - y ** 2))) < 1e-9
    # normal points from the surface toward the axis (up out of the cavity)
    nref = -np.stack([np.zeros_like(x), y, q.z], 1)
    dRdx = -7.5 * (6 * t - 6 * t ** 2) / 13
    nref[:, 0] = R * dRdx  # gradient of F = y^2 + z^2 - R(x)^2, negated, /2
    nref /= np.linalg.norm(nref, axis=1, keepdims=True)
    assert np.max(np.abs(q.normal - nref)) < 1e-9
    # outside the footprint
    q = die_hf.query(np.array([-0.5, 14.0, 6.0, 6.0, 0.0]), np.array([0.0, 0.0, 27.0, -27.0, 27.5 + 1e-6]))
    assert not q.inside.any() and np.all(np.isnan(q.z)) and np.all(q.patch == -1)
    q = die_hf.query(np.array([0.0, 13.0]), np.array([27.5 - 1e-6, 0.0]))
    assert q.inside.all()


def test_footprint_boundary_mask(case_hf):
    """Just inside / just outside the curved w = 0 boundary of the case-study net."""
    p = case_hf.design.patches[0]
    u = np.linspace(0.02, 0.98, 49)
    e = p.evaluate(u, np.zeros_like(u), order=1)
    t = e.Su[:, :2] / np.linalg.norm(e.Su[:, :2], axis=1, keepdims=True)
    out = np.stack([t[:, 1], -t[:, 0]], 1)   # perpendicular to the boundary in xy
    inner = p.evaluate(u, np.full_like(u, 0.5), order=0).S[:, :2]
    sgn = np.sign(np.einsum("ij,ij->i", inner - e.S[:, :2], out))
    out *= -sgn[:, None]                      # make it point away from the patch
    for dist, expect in ((1e-6, False), (-1e-6, True), (0.3, False), (-0.3, True)):
        xy = e.S[:, :2] + dist * out
        q = case_hf.query(xy[:, 0], xy[:, 1])
        assert np.all(q.inside == expect), (dist, np.sum(q.inside != expect))


def test_grid_query_shape_and_mask(case_hf):
    X, Y = np.meshgrid(np.linspace(-1, 28.5, 120), np.linspace(-1, 14, 80))
    q = case_hf.query(X, Y)
    assert q.z.shape == X.shape and q.normal.shape == X.shape + (3,)
    assert np.all(np.isnan(q.z[~q.inside])) and np.all(np.isfinite(q.z[q.inside]))
    assert not q.inside[0, 0] and q.inside[40, 60]
    assert np.all((q.z[q.inside] >= -1e-12) & (q.z[q.inside] <= 15 + 1e-12))


def test_curvature_across_on_die(die_hf):
    x = np.array([0.0, 2.0, 6.5, 11.0])
    y = np.zeros_like(x)
    t = x / 13
    R = 27.5 - 7.5 * (3 * t ** 2 - 2 * t ** 3)
    R1 = -7.5 * (6 * t - 6 * t ** 2) / 13
    R2 = -7.5 * (6 - 12 * t) / 169
    # along the axis at the bottom: section z = -R(x), curvature R'' / (1 + R'^2)^1.5
    k = die_hf.curvature_across(x, y, np.array([1.0, 0.0]))
    assert np.allclose(k, R2 / (1 + R1 ** 2) ** 1.5, atol=1e-9)
    # across: the circle of radius R, concave (normal section through the axis), with the
    # meridian slope: k_n = -1 / (R sqrt(1 + R'^2))
    k = die_hf.curvature_across(x, y, np.array([0.0, 1.0]))
    assert np.allclose(k, -1 / (R * np.sqrt(1 + R1 ** 2)), atol=1e-9)


def test_is_height_field_and_reports():
    for name in ("case_study_corrected", "cubic_bezier_die"):
        assert HeightField(load_design(DESIGNS / f"{name}.json")).is_height_field
    # an S-shaped overhang folds over in x
    P = np.zeros((4, 2, 3))
    P[:, 0] = [(0, 0, 0), (10, 0, 1), (-5, 0, 2), (5, 0, 3)]
    P[:, 1] = P[:, 0] + (0, 5, 0)
    r = HeightField(Design("fold", [BezierPatch(P)])).height_field_report()
    assert not r["height_field"] and r["folds"]

    # two flat patches stacked over the same xy square
    def flat(z, x0):
        Q = np.zeros((2, 2, 3))
        Q[..., 0] = [[x0, x0], [x0 + 10, x0 + 10]]
        Q[..., 1] = [[0, 10], [0, 10]]
        Q[..., 2] = z
        return BezierPatch(Q)

    r = HeightField(Design("overlap", [flat(0, 0), flat(1, 5)])).height_field_report()
    assert not r["height_field"] and not r["folds"] and r["overlaps"]
    ov = r["overlaps"][0]
    assert 5 <= ov["x"] <= 10 and ov["z"] == [0.0, 1.0]


def test_seed_location_kernel_against_brute_force(die_hf):
    """:func:`kernels.patch.locate_seeds` against a brute force written here: for random
    points over the die (and beyond it), every seed triangle of the tessellation tested for
    containment with its barycentric coordinates in float64; the kernel's triangle (the first
    of its bin) must contain the point (within its 1e-9 tolerance), and a point the kernel
    leaves without one must lie in no triangle by a margin; its seed (u, w) is the
    barycentric mix of the triangle's corner parameters."""
    pytest.importorskip("taichi")
    from kernels import patch as KP
    hf = die_hf
    bins = hf._seed_bins()
    V, T = hf._verts3d[:, :2], hf._tris
    lo, hi = V.min(0), V.max(0)
    rng = np.random.default_rng(7)
    n = 3000
    x = rng.uniform(lo[0] - 1, hi[0] + 1, n)
    y = rng.uniform(lo[1] - 1, hi[1] + 1, n)
    pk, u, w = KP.locate_seeds(x, y, *bins)
    A, B, C = V[T[:, 0]], V[T[:, 1]], V[T[:, 2]]
    det = (B[:, 1] - C[:, 1]) * (A[:, 0] - C[:, 0]) + (C[:, 0] - B[:, 0]) * (A[:, 1] - C[:, 1])
    ok = det != 0
    A, B, C, det = A[ok], B[ok], C[ok], det[ok]
    tid = np.flatnonzero(ok)
    uv = hf._tri_uv[ok]
    found_any = 0
    for k in range(n):
        l1 = ((B[:, 1] - C[:, 1]) * (x[k] - C[:, 0]) + (C[:, 0] - B[:, 0]) * (y[k] - C[:, 1])) / det
        l2 = ((C[:, 1] - A[:, 1]) * (x[k] - C[:, 0]) + (A[:, 0] - C[:, 0]) * (y[k] - C[:, 1])) / det
        l3 = 1 - l1 - l2
        m = np.minimum(np.minimum(l1, l2), l3)
        if pk[k] < 0:
            assert m.max() < -1e-10, (k, m.max())
            continue
        found_any += 1
        # a triangle of the kernel's patch holds the point, and the seed is its mix
        cand = np.flatnonzero((m >= -1e-8) & (hf._tri_patch[tid] == pk[k]))
        assert cand.size, k
        su = l1[cand] * uv[cand, 0, 0] + l2[cand] * uv[cand, 1, 0] + l3[cand] * uv[cand, 2, 0]
        sw = l1[cand] * uv[cand, 0, 1] + l2[cand] * uv[cand, 1, 1] + l3[cand] * uv[cand, 2, 1]
        su, sw = np.clip(su, 1e-3, 1 - 1e-3), np.clip(sw, 1e-3, 1 - 1e-3)
        assert np.min(np.hypot(su - u[k], sw - w[k])) < 1e-9, k
    assert 0.5 * n < found_any < n          # points on the die and beyond it


@pytest.mark.parametrize("name", ["cubic_bezier_die", "compound_crhs_die"])
def test_kernel_seeded_query_is_the_per_block_query(name):
    """A large query (the analysis's lattices: seeds and Newton of all points in the kernels
    at once, the rest per block) gives every point bit for bit what the per-block path gives
    it, and what it gets queried alone, on a lattice over the whole die (patch seams, creases,
    walls and the ground beyond the footprint's edge)."""
    pytest.importorskip("taichi")
    d = load_design(DESIGNS / f"{name}.json")
    hf = HeightField(d)
    bb = np.asarray(d.bounds, float)
    X, Y = np.meshgrid(np.arange(bb[0, 0] - 0.5, bb[1, 0] + 0.5, 0.37),
                       np.arange(bb[0, 1] - 0.5, bb[1, 1] + 0.5, 0.41))
    assert X.size >= hf.kernel_seed_min
    big = hf.query(X, Y)
    hf2 = HeightField(d)
    hf2.kernel_seed_min = X.size + 1          # the per-block path for the same points
    blk = hf2.query(X, Y)
    assert 0.3 * X.size < big.inside.sum() < X.size
    for f in big._fields:
        np.testing.assert_array_equal(getattr(big, f), getattr(blk, f), err_msg=f)
    rng = np.random.default_rng(3)
    for k in rng.choice(X.size, 40, replace=False):
        one = hf.query(X.flat[k:k + 1], Y.flat[k:k + 1])
        for f in big._fields:
            np.testing.assert_array_equal(getattr(one, f)[0], getattr(big, f).reshape(
                (-1,) + getattr(big, f).shape[2:])[k], err_msg=f"{f} {k}")
