"""CC -> CL: ball normal offset, exact drop-cutter, cross-check against OpenCAMLib."""
import numpy as np
import pytest

from cam.plan.cutter_location import (CutterShape, DropCutter, ball_cl, profile_height, tessellate)
from test_planner_surfaces import cylinder, cylinder_height, plane

CUTTERS = [CutterShape(2.5, 2.5), CutterShape(3.0, 0.0), CutterShape(3.0, 1.0)]


def test_profile_height():
    assert profile_height(0.0, 3, 1) == 0.0
    assert profile_height(2.0, 3, 1) == 0.0
    assert profile_height(3.0, 3, 1) == pytest.approx(1.0)
    assert np.isinf(profile_height(3.1, 3, 1))
    assert profile_height(2.5 * np.sin(0.3), 2.5, 2.5) == pytest.approx(2.5 * (1 - np.cos(0.3)))


def test_ball_offset_formula():
    cc = np.array([[1.0, 2.0, 3.0]])
    n = np.array([[0.6, 0.0, 0.8]])
    assert np.allclose(ball_cl(cc, n, 2.0), [[2.2, 2.0, 2.6]])


@pytest.mark.parametrize("cut", CUTTERS, ids=["ball", "flat", "bull"])
def test_drop_on_tilted_plane_exact(cut):
    s = 0.4
    d = plane(slope_x=s)
    dc = DropCutter(d, cut)
    x = np.linspace(5, 15, 21)
    res = dc.drop(x, np.full_like(x, 8.0))
    # exact: the tool touches the plane z = 5 + s (x) at the uphill side
    th = np.arctan(s)
    R, r = cut.radius, cut.corner
    # contact on the torus where its normal equals the plane normal
    off = (R - r) + r * np.sin(th)                     # horizontal offset of the contact
    dz = r * (1 - np.cos(th))                          # contact height above the tip
    expect = 5 + s * (x + off) - dz
    assert np.allclose(res.z, expect, atol=1e-9)


@pytest.mark.parametrize("convex", [True, False])
def test_ball_drop_equals_normal_offset(convex):
    d = cylinder(rho=10.0, convex=convex)
    cut = CutterShape(2.5, 2.5)
    dc = DropCutter(d, cut)
    x = np.linspace(2.0, 10.8, 30)
    res = dc.drop(x, np.full_like(x, 8.0))
    n = dc.normals(res)
    assert np.allclose(ball_cl(res.cc, n, 2.5)[:, :2], np.column_stack([x, np.full_like(x, 8.0)]), atol=1e-6)
    assert np.allclose(ball_cl(res.cc, n, 2.5)[:, 2], res.z, atol=1e-7)
    # and the analytic offset cylinder
    rr = 10.0 + 2.5 if convex else 10.0 - 2.5
    dx = x - d.test_axis_x
    zc = d.test_centre_z + (np.sqrt(rr * rr - dx * dx) if convex else -np.sqrt(rr * rr - dx * dx)) - 2.5
    assert np.allclose(res.z, zc, atol=1e-9)


def test_no_penetration_brute_force():
    """The dropped tool never penetrates a dense sample of the surface and touches it."""
    d = cylinder(rho=6.0, convex=True, half_angle_deg=60)
    rng = np.random.default_rng(1)
    U, W, dd = d.patches[0].grid(600, 300, order=0)
    S = dd.S.reshape(-1, 3)
    for cut in CUTTERS:
        dc = DropCutter(d, cut)
        x = rng.uniform(0, 11, 25)
        y = rng.uniform(2, 14, 25)
        res = dc.drop(x, y, floor=-50)
        for i in range(x.size):
            dist = np.hypot(S[:, 0] - x[i], S[:, 1] - y[i])
            gap = res.z[i] + profile_height(dist, cut.radius, cut.corner) - S[:, 2]
            assert gap.min() > -1e-9
            # and it touches: the returned contact point is on the tool's surface
            c = res.cc[i]
            dc_ = np.hypot(c[0] - x[i], c[1] - y[i])
            assert abs(res.z[i] + profile_height(dc_, cut.radius, cut.corner) - c[2]) < 1e-9


def test_against_opencamlib():
    ocl = pytest.importorskip("opencamlib", reason="opencamlib not installed")
    from cam.design.design_io import load_design
    import pathlib
    path = pathlib.Path(__file__).resolve().parents[1] / "data" / "designs" / "case_study_corrected.json"
    design = load_design(path) if path.exists() else cylinder(rho=6.0, half_angle_deg=60)
    tris = tessellate(design, n=120)
    surf = ocl.STLSurf()
    for t in tris:
        surf.addTriangle(ocl.Triangle(*[ocl.Point(*map(float, p)) for p in t]))
    b = design.bounds
    rng = np.random.default_rng(7)
    x = rng.uniform(b[0, 0] + 1, b[1, 0] - 1, 60)
    y = rng.uniform(b[0, 1] + 1, b[1, 1] - 1, 60)
    worst = {}
    for name, cut, oc in [("ball", CutterShape(2.5, 2.5), ocl.BallCutter(5.0, 30)),
                          ("flat", CutterShape(3.0, 0.0), ocl.CylCutter(6.0, 30)),
                          ("bull", CutterShape(3.0, 1.0), ocl.BullCutter(6.0, 1.0, 30))]:
        bdc = ocl.BatchDropCutter()
        bdc.setSTL(surf)
        bdc.setCutter(oc)
        for xi, yi in zip(x, y):
            bdc.appendPoint(ocl.CLPoint(float(xi), float(yi), -100.0))
        bdc.run()
        zo = np.array([p.z for p in bdc.getCLPoints()])
        ours = DropCutter(design, cut).drop(x, y, floor=-100.0).z
        # a tessellation lies below the exact (convex) surface by its chord error: OCL's tip is
        # at most that much lower; elsewhere they agree to the chord error either way
        worst[name] = float(np.max(np.abs(ours - zo)))
        assert np.max(np.abs(ours - zo)) < 0.02, (name, np.max(np.abs(ours - zo)))
    print("drop-cutter vs OpenCAMLib max |dz| (mm):", worst)


def _assert_exact_drop(design, cut, x, y, n=500):
    """No dense surface sample lies above the dropped tool, and the contact is on the tool."""
    S = np.concatenate([p.grid(n, n, order=0)[2].S.reshape(-1, 3) for p in design.patches])
    res = DropCutter(design, cut).drop(x, y)
    assert res.touched.all()
    for i in range(x.size):
        dist = np.hypot(S[:, 0] - x[i], S[:, 1] - y[i])
        gap = res.z[i] + profile_height(dist, cut.radius, cut.corner) - S[:, 2]
        assert gap.min() > -1e-9, (i, gap.min())
        c = res.cc[i]
        dc_ = min(np.hypot(c[0] - x[i], c[1] - y[i]), cut.radius)
        assert abs(res.z[i] + profile_height(dc_, cut.radius, cut.corner) - c[2]) < 1e-9


@pytest.mark.parametrize("cut", CUTTERS, ids=["ball", "flat", "bull"])
def test_drop_across_patch_seam(cut):
    """Points next to the seam of the two-patch die (the same samples repeat on both patches):
    the maximum on the other patch is found (a search confined to the seed's patch stopped on
    the seam, up to 4e-3 mm low)."""
    import pathlib
    from cam.design.design_io import load_design
    path = pathlib.Path(__file__).resolve().parents[1] / "data" / "designs" / "cubic_bezier_die.json"
    design = load_design(path)
    x = np.array([0.412014, 2.589719, 1.77308, 8.850622, 12.661606, 6.0])
    y = np.array([0.122984, 0.122984, -0.122984, -0.061492, 0.061492, -0.3])
    _assert_exact_drop(design, cut, x, y)


def test_flat_drop_on_rim_exact():
    """A flat end mill's contacts on its rim (slopes under the tool's edge, the footprint's
    edges) are exact: on the corrected case study at these points the zoom search alone left
    the tool 5e-3..1.1e-2 mm low; and on a convex cylinder."""
    import pathlib
    from cam.design.design_io import load_design
    path = pathlib.Path(__file__).resolve().parents[1] / "data" / "designs" / "case_study_corrected.json"
    from cam.design.heightfield import HeightField
    x = np.array([24.5856, 0.3342, 21.6434, 0.5436, 26.7702, 0.0851])
    y = np.array([0.0196, 12.9751, 0.0296, 8.4244, 8.3864, 9.3553])
    design = load_design(path)
    cut = CutterShape(3.0, 0.0)
    _assert_exact_drop(design, cut, x, y)
    # the highest design point on the rim circle (exact heights, 7200 angles) is under the tool
    res = DropCutter(design, cut).drop(x, y)
    t = np.linspace(0, 2 * np.pi, 7200, endpoint=False)
    hf = HeightField(design)
    for i in range(x.size):
        q = hf.query(x[i] + 3.0 * (1 - 1e-9) * np.cos(t), y[i] + 3.0 * (1 - 1e-9) * np.sin(t))
        assert res.z[i] >= np.nanmax(np.where(q.inside, q.z, np.nan)) - 1e-7
    d = cylinder(rho=6.0, convex=True, half_angle_deg=60)
    rng = np.random.default_rng(5)
    _assert_exact_drop(d, CutterShape(3.0, 0.0), rng.uniform(1, 10, 12), rng.uniform(3, 13, 12))


def test_refine_from_matches_drop():
    """The public refinement from a drop's own contact parameters returns the drop."""
    d = plane(slope_x=0.4)
    for cut in CUTTERS:
        dc = DropCutter(d, cut)
        x = np.linspace(5, 15, 7)
        y = np.full_like(x, 8.0)
        res = dc.drop(x, y)
        z, u, w = dc.refine_from(x, y, res.patch, res.u, res.w)
        assert np.allclose(z, res.z, atol=1e-12)
