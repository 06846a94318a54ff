"""The normal measure on steep walls and up to the footprint's edge (DESIGN.md): closed-form
scallops of ball rasters along horizontal-axis cylinders whose footprint ends on an 80 deg or
an 89.9 deg wall, a deliberate gouge pushed 0.03 mm into an 85 deg wall, and the brute-force
march of tests/_march.py (no dexelmill code) at the reported maxima."""
from __future__ import annotations

import math

import numpy as np
import pytest

from _cases import R_BALL, raster_program, scallop_closed_form
from _march import read_moves, thickness
from cam.design.bezier import BezierPatch, Design
from sim.pipeline import run_full

DX = 0.04
OFFSETS = [0.013, 0.029]


def arc_cylinder(rho, phi0_deg, phi1_deg, convex, x0=0.0, x1=6.0):
    """Exact circular cylinder (axis along x) over the angles phi0..phi1 from the vertical
    through the axis (the surface's slope at angle phi is phi): rational quadratic in w.
    Convex: axis at z = -rho (top at z = 0); concave: axis at z = +rho (bottom at z = 0)."""
    a0, a1 = math.radians(phi0_deg), math.radians(phi1_deg)
    half = 0.5 * (a1 - a0)
    am = 0.5 * (a0 + a1)
    sgn = 1.0 if convex else -1.0
    cz = -rho if convex else rho

    def pt(a, r):
        return (r * math.sin(a), cz + sgn * r * math.cos(a))

    yz = [pt(a0, rho), pt(am, rho / math.cos(half)), pt(a1, rho)]
    P = np.array([[[x, y, z] for (y, z) in yz] for x in (x0, x1)], float)
    W = np.array([[1.0, math.cos(half), 1.0]] * 2)
    return Design("arc cylinder", [BezierPatch(P, W)])


def wall_passes(rho, s, phi0_deg, phi1_deg, convex, R=R_BALL):
    """Ball tip (y, z) of passes whose contacts are s apart (arc), the first on the edge
    phi1, down to one step past phi0."""
    dphi = s / rho
    out = []
    k = 0
    while True:
        phi = math.radians(phi1_deg) - k * dphi
        if convex:
            cy, cz = (rho + R) * math.sin(phi), -rho + (rho + R) * math.cos(phi)
        else:
            cy, cz = (rho - R) * math.sin(phi), rho - (rho - R) * math.cos(phi)
        out.append((cy, cz - R))
        if phi < math.radians(phi0_deg) - dphi:
            break
        k += 1
    return out


def _run(tmp_path, design, passes, offset, name, extra=None):
    b = np.asarray(design.bounds)
    safe = b[1][2] + 6.0
    text, first = raster_program(passes, safe=safe, extra=extra)
    prog = tmp_path / f"{name}.nc"
    prog.write_text(text)
    zlo = min(z for _, z in passes) - 1.0
    lo = np.array([b[0][0] - R_BALL, b[0][1] - R_BALL, zlo]) - offset
    hi = np.array([b[1][0] + R_BALL, b[1][1] + R_BALL, b[1][2] + 1.0])
    res = run_full(str(prog), design, "ball:d=5", (lo, hi), None, resolution=DX,
                   images=False, render=False, mesh=None)
    return res, text, first


def _march_at(at, text, gouge=False):
    return thickness([at["x"], at["y"], at["z"]], at["normal"], read_moves(text), R_BALL,
                     gouge=gouge)


@pytest.mark.parametrize("offset", OFFSETS)
@pytest.mark.parametrize("case", [(True, 40.0, 80.0), (True, 75.0, 89.9), (False, 40.0, 80.0)],
                         ids=["convex-80", "convex-89.9", "concave-80"])
def test_wall_scallop_closed_form(tmp_path, case, offset):
    convex, phi0, phi1 = case
    rho, s = 20.0, 0.9
    d = arc_cylinder(rho, phi0, phi1, convex)
    # the footprint ends on the wall: its slope there is phi1
    n = d.patches[0].evaluate(np.array([0.5]), np.array([1.0]), order=1)
    nrm = np.cross(n.Su, n.Sw)[0]
    slope = math.degrees(math.acos(abs(nrm[2]) / np.linalg.norm(nrm)))
    assert abs(slope - phi1) < 1e-6
    res, text, _ = _run(tmp_path, d, wall_passes(rho, s, phi0, phi1, convex), offset,
                        f"wall{phi1}")
    h = scallop_closed_form(R_BALL, s, rho, convex)
    sc = res.report["scallop_mm"]
    assert abs(sc["max"] - h) < 1e-3 * 1.0, (sc["max"], h)     # within 1 µm
    at = sc["max_at"]
    # the maximum is a design point with its normal, on this design
    assert abs(np.linalg.norm(at["normal"]) - 1) < 1e-9
    r_axis = math.hypot(at["y"], at["z"] - (-rho if convex else rho))
    assert abs(r_axis - rho) < 1e-6
    # the brute-force march from that design point agrees
    assert abs(_march_at(at, text) - sc["max"]) < 2e-3 * 0.5
    # no gouge: the passes are tangent to the cylinder
    g = res.report["gouge"]
    assert g["cells"] == 0
    assert res.report["normal_deviation_mm"]["max_gouge"] < 1e-4


@pytest.mark.parametrize("offset", OFFSETS)
def test_gouge_on_85_degree_wall(tmp_path, offset):
    """A pass pushed 0.03 mm along -n into an 85 deg planar wall for 2 mm: the gouge is
    reported 0.03 mm deep along the normal (+-1 µm) with the pushed moves' lines."""
    ang = math.radians(85.0)
    ylen = 5.0 / math.tan(ang)                       # the wall drops 5 mm
    u = np.linspace(0, 1, 4)
    X, Y = np.meshgrid(6.0 * u, ylen * u, indexing="ij")
    Z = -Y * math.tan(ang)
    d = Design("85 deg wall", [BezierPatch(np.stack([X, Y, Z], -1))])
    nrm = np.array([0.0, math.sin(ang), math.cos(ang)])   # tool side, n_z > 0
    passes = []
    for yc in (0.12, 0.22, 0.32):
        p = np.array([0.0, yc, -yc * math.tan(ang)])
        c = p + R_BALL * nrm
        passes.append((c[1], c[2] - R_BALL))
    k = 1
    y, z = passes[k]
    py, pz = y - 0.03 * nrm[1], z - 0.03 * nrm[2]
    extra = {k: ["G1 X2.0", f"G1 Y{py:.6f} Z{pz:.6f}", "G1 X4.0", f"G1 Y{y:.6f} Z{z:.6f}",
                 "G1 X9.0"]}
    res, text, first = _run(tmp_path, d, passes, offset, "gouge85", extra=extra)
    pushed = {first[k] + 1, first[k] + 2, first[k] + 3}
    g = res.report["gouge"]
    w = g["worst"]
    assert w is not None and g["cells"] > 0
    assert abs(w["depth_mm"] - 0.03) < 1e-3, w
    assert w["line"] in pushed, (w, pushed)
    assert abs(res.report["normal_deviation_mm"]["max_gouge"] - 0.03) < 1e-3
    # the design point and its normal: on the wall, normal = the wall's
    assert abs(w["z"] + w["y"] * math.tan(ang)) < 1e-6
    assert np.allclose(w["normal"], nrm, atol=1e-9)
    assert abs(_march_at(w, text, gouge=True) - w["depth_mm"]) < 1e-3


def edge_thickness(rho, phi, phi_c, convex, R=R_BALL):
    """Closed form, in the cross-section: from the design point at angle ``phi`` along its
    normal, the distance to a ball tangent to the cylinder at angle ``phi_c`` (the circle of
    radius R about its centre) or to its shank (the vertical band |y - c_y| <= R above the
    centre), whichever comes first."""
    sgn = 1.0 if convex else -1.0
    cz = -rho if convex else rho
    C = rho + R if convex else rho - R
    p = np.array([rho * math.sin(phi), cz + sgn * rho * math.cos(phi)])
    n = np.array([math.sin(phi), math.cos(phi)]) if convex else \
        np.array([-math.sin(phi), math.cos(phi)])
    c = np.array([C * math.sin(phi_c), cz + sgn * C * math.cos(phi_c)])
    w = p - c
    b = float(w @ n)
    disc = b * b - (float(w @ w) - R * R)
    t_ball = -b - math.sqrt(disc) if disc >= 0 else math.inf
    t_ball = t_ball if t_ball >= 0 else math.inf
    t_shank = math.inf
    for side in (-1.0, 1.0):           # the band's walls y = c_y +- R
        if abs(n[0]) > 1e-15:
            t = (c[0] + side * R - p[0]) / n[0]
            if t >= 0 and p[1] + t * n[1] >= c[1]:
                t_shank = min(t_shank, t)
    return min(t_ball, t_shank)


@pytest.mark.parametrize("offset", OFFSETS)
@pytest.mark.parametrize("convex", [True, False], ids=["convex", "concave"])
def test_wall_edge_scallop_closed_form(tmp_path, convex, offset):
    """The footprint ends on an 80 deg wall between two passes whose crest lies beyond the
    edge (off the design): the largest thickness on the design is at the edge itself, on the
    flank of the last pass inside, larger than the interior scallops -- measured exactly."""
    rho, s, phi0, phi1 = 20.0, 0.9, 40.0, 80.0
    dphi = s / rho
    d2 = 3 * dphi
    phi_a = math.radians(phi1) - 0.3 * d2
    phis = [math.radians(phi1) + 0.7 * d2] + [phi_a - k * dphi for k in range(40)
                                             if phi_a - k * dphi > math.radians(phi0) - 2 * dphi]
    R = R_BALL
    passes = []
    for phi in phis:
        if convex:
            cy, cz = (rho + R) * math.sin(phi), -rho + (rho + R) * math.cos(phi)
        else:
            cy, cz = (rho - R) * math.sin(phi), rho - (rho - R) * math.cos(phi)
        passes.append((cy, cz - R))
    d = arc_cylinder(rho, phi0, phi1, convex)
    res, text, _ = _run(tmp_path, d, passes, offset, "edge80")
    want = min(edge_thickness(rho, math.radians(phi1), phi, convex) for phi in phis)
    assert want > 2 * scallop_closed_form(R, s, rho, convex)    # the edge is the maximum
    sc = res.report["scallop_mm"]
    assert abs(sc["max"] - want) < 1e-3 * 1.0, (sc["max"], want)
    at = sc["max_at"]
    # at the edge: angle phi1 on the cylinder
    cz = -rho if convex else rho
    ang = math.degrees(math.atan2(at["y"], (at["z"] - cz) * (1 if convex else -1)))
    assert abs(ang - phi1) < 1e-6, ang
    assert abs(_march_at(at, text) - sc["max"]) < 1e-3
