"""Designs and raster programs with known scallops, shared by the analysis tests (issue 5)."""
from __future__ import annotations

import math

import numpy as np

from cam.design.bezier import BezierPatch, Design

R_BALL = 2.5  # ball d = 5


def flat_design(x0=0.0, x1=6.0, y0=0.0, y1=8.0, z=0.0):
    """A bicubic patch that is the plane z = const over [x0,x1] x [y0,y1]."""
    u = np.linspace(0, 1, 4)
    X, Y = np.meshgrid(x0 + (x1 - x0) * u, y0 + (y1 - y0) * u, indexing="ij")
    P = np.stack([X, Y, np.full_like(X, z)], -1)
    return Design("flat", [BezierPatch(P)])


def cylinder_design(rho, half_angle_deg, convex: bool, x0=0.0, x1=6.0):
    """Rational (1, 2) patch: an exact circular cylinder with its axis along x.

    Convex: axis at z = -rho, top at z = 0 (dome).  Concave: axis at z = +rho, bottom z = 0 (bowl).
    w spans the angle -a..a from the vertical.
    """
    a = math.radians(half_angle_deg)
    if convex:
        c = -rho
        pts_yz = [(-rho * math.sin(a), c + rho * math.cos(a)), (0.0, c + rho / math.cos(a)),
                  (rho * math.sin(a), c + rho * math.cos(a))]
    else:
        c = rho
        pts_yz = [(-rho * math.sin(a), c - rho * math.cos(a)), (0.0, c - rho / math.cos(a)),
                  (rho * math.sin(a), c - rho * math.cos(a))]
    P = np.array([[[x, y, z] for (y, z) in pts_yz] for x in (x0, x1)], float)
    W = np.array([[1.0, math.cos(a), 1.0]] * 2)
    return Design("cylinder", [BezierPatch(P, W)])


def scallop_closed_form(R, s, rho=None, convex=True):
    """DESIGN.md scallop for arc side step s, written out independently of cam/.

    From the triangle (axis, ball centre, crest): R^2 = C^2 + D^2 - 2 C D cos(theta), with C the
    centre distance from the axis (rho +- R), D = rho +- h, theta = s / (2 rho).
    """
    if rho is None:
        return R - math.sqrt(R * R - (s / 2) ** 2)
    th = s / (2 * rho)
    C = rho + R if convex else rho - R
    root = math.sqrt(R * R - (C * math.sin(th)) ** 2)
    # the crest lies between the centre line and the axis (convex) or beyond the centres
    D = C * math.cos(th) - root if convex else C * math.cos(th) + root
    return D - rho if convex else rho - D


def raster_program(passes, x_start=-3.0, x_end=9.0, safe=5.0, feed=1000.0, extra=None):
    """G-code: one pass per (y, z_tip) along x, rapids at ``safe`` between passes.

    ``extra``: optional {pass_index: [G-code lines replacing the pass's single G1 X move]}.
    Returns (text, {pass_index: line_number_of_its_first_cut_line}).
    """
    lines = ["%", "G21 G90 G17", "G0 Z%.4f" % safe]
    first = {}
    for k, (y, z) in enumerate(passes):
        lines.append("G0 X%.4f Y%.6f" % (x_start, y))
        lines.append("G1 Z%.6f F%.1f" % (z, feed))
        first[k] = len(lines) + 1
        if extra and k in extra:
            lines.extend(extra[k])
        else:
            lines.append("G1 X%.4f" % x_end)
        lines.append("G0 Z%.4f" % safe)
    lines += ["M2", "%"]
    return "\n".join(lines) + "\n", first


def flat_passes(y0, y1, s, z=0.0):
    n = int(math.floor((y1 - y0) / s + 1e-9))
    return [(y0 + k * s, z) for k in range(n + 1)]


def cylinder_passes(rho, s, half_angle_deg, convex, R=R_BALL):
    """Ball tip positions for passes whose contact points are s apart (arc length)."""
    dphi = s / rho
    kmax = int(math.ceil(math.radians(half_angle_deg) / dphi)) + 1
    out = []
    for k in range(-kmax, kmax + 1):
        phi = k * dphi
        if convex:
            cy, cz = (rho + R) * math.sin(phi), -rho + (rho + R) * math.cos(phi)
        else:
            cy, cz = (rho - R) * math.sin(phi), rho - (rho - R) * math.cos(phi)
        out.append((cy, cz - R))
    return out
