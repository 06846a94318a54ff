"""Scallop height, side step and forward step formulas (DESIGN.md, "Reference formulas").

All functions are vectorised over NumPy arrays and use millimetres.  Sign convention for a
curvature ``kappa`` (1/mm) is the project's: positive = convex seen from +Z (a dome), negative
= concave (a bowl), zero = flat.  ``rho`` is always a (positive) radius of curvature.

Ball radius ``R``, side step ``s`` (distance between adjacent contact points measured along the
surface, i.e. the arc between them), scallop height ``h`` (measured along the normal):

- flat:    h = R - sqrt(R^2 - (s/2)^2),                s = 2 sqrt(2Rh - h^2)
- convex:  cos t = [(rho+R)^2 + (rho+h)^2 - R^2] / [2 (rho+R)(rho+h)],  s = 2 rho t
- concave: cos t = [(rho-R)^2 + (rho-h)^2 - R^2] / [2 (rho-R)(rho-h)],  s = 2 rho t   (rho > R)
- approximately s ~ sqrt(8Rh) sqrt(rho / (rho +- R))
- forward step for chord tolerance delta on a curve of radius rho: L = 2 sqrt(2 rho delta - delta^2)

Checked: the convex/concave laws of cosines follow from the triangle (centre of curvature O,
ball centre C at |OC| = rho +- R, cusp P at |OP| = rho +- h, |CP| = R, angle at O = t); the
exact inverses used by :func:`scallop_height` are the roots nearer the surface.

Effective radius (flat and bull-nose cutters).  DESIGN.md states R_eff = (R - r)/sin(theta) + r
"on a surface tilted by theta across the feed".  Checked against the torus geometry: this is the
principal radius of curvature of the cutter's torus (or, r = 0, of the flat end's rim ellipse)
in the *horizontal* direction at the contact point where the surface normal is tilted by theta
from the tool axis.  So it is the radius to use across the feed when the tilt lies along the
feed direction (the contact section across the feed is horizontal).  When the tilt lies across
the feed the section across the feed runs down the torus tube, radius r (for a flat end mill a
sharp corner: the passes leave a staircase, see :func:`staircase_side_step`).  In between,
Euler's formula combines the two principal curvatures: :func:`cutter_normal_curvature`.
"""
from __future__ import annotations

import numpy as np

__all__ = [
    "scallop_height_flat", "side_step_flat", "side_step_convex", "side_step_concave",
    "side_step", "scallop_height", "side_step_approx", "forward_step", "chord_deviation",
    "effective_radius", "cutter_normal_curvature", "staircase_side_step",
    "scallop_height_convex", "scallop_height_concave",
]


def _f(x):
    return np.asarray(x, dtype=float)


def scallop_height_flat(R, s):
    """Scallop height of a ball of radius R with side step s on flat ground."""
    R, s = _f(R), _f(s)
    return R - np.sqrt(np.maximum(R * R - (s / 2.0) ** 2, 0.0))


def side_step_flat(R, h):
    """Side step on flat ground: s = 2 sqrt(2Rh - h^2)."""
    R, h = _f(R), _f(h)
    return 2.0 * np.sqrt(np.maximum(2.0 * R * h - h * h, 0.0))


def side_step_convex(R, rho, h):
    """Side step (arc length between contact points) on a convex section of radius rho.

    Evaluated in the cancellation-free half-angle form of the law of cosines:
    sin^2(t/2) = (2Rh - h^2) / (4 (rho+R)(rho+h)).
    """
    R, rho, h = _f(R), _f(rho), _f(h)
    a, b = rho + R, rho + h
    s2 = np.clip((2.0 * R * h - h * h) / (4.0 * a * b), 0.0, 1.0)
    return 2.0 * rho * 2.0 * np.arcsin(np.sqrt(s2))


def side_step_concave(R, rho, h):
    """Side step on a concave section of radius rho > R (NaN where rho <= R: the ball gouges).

    Half-angle form: sin^2(t/2) = (2Rh - h^2) / (4 (rho-R)(rho-h)).
    """
    R, rho, h = _f(R), _f(rho), _f(h)
    a, b = rho - R, rho - h
    with np.errstate(divide="ignore", invalid="ignore"):
        s2 = np.clip((2.0 * R * h - h * h) / (4.0 * a * b), 0.0, 1.0)
        s = 2.0 * rho * 2.0 * np.arcsin(np.sqrt(s2))
    return np.where(rho > R, s, np.nan)


def side_step(R, h, kappa):
    """Side step for a ball of radius R (may be inf) and scallop h at signed curvature kappa.

    kappa > 0 convex, < 0 concave, 0 flat (see module docstring).  Concave with 1/|kappa| <= R
    returns NaN (the tool cannot follow that section).  R = inf returns inf.
    """
    R, h, k = (np.array(a, dtype=float) for a in np.broadcast_arrays(_f(R), _f(h), _f(kappa)))
    shape = R.shape
    R, h, k = R.reshape(-1), h.reshape(-1), k.reshape(-1)
    out = np.empty(R.shape, dtype=float)
    ak = np.abs(k)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.where(ak > 0, 1.0 / np.where(ak > 0, ak, 1.0), np.inf)
        flat = (ak * R < 1e-9) | ~np.isfinite(rho)
        out[:] = side_step_flat(R, h)
        cv = ~flat & (k > 0)
        cc = ~flat & (k < 0)
        out[cv] = side_step_convex(R[cv], rho[cv], h[cv])
        out[cc] = side_step_concave(R[cc], rho[cc], h[cc])
    out[np.isinf(R)] = np.inf
    out = out.reshape(shape)
    return out if out.ndim else float(out)


def _quad_small_root(B, C):
    return 2.0 * C / (B + np.sqrt(np.maximum(B * B - 4.0 * C, 0.0)))


def scallop_height_convex(R, rho, s):
    """Exact inverse of :func:`side_step_convex`: scallop height for arc step s.

    From 4 (rho+R)(rho+h) S = 2Rh - h^2 with S = sin^2(s / (4 rho)): the smaller root of
    h^2 - (2R - 4aS) h + 4 a rho S = 0, a = rho + R.
    """
    R, rho, s = _f(R), _f(rho), _f(s)
    S = np.sin(s / (4.0 * rho)) ** 2
    a = rho + R
    return _quad_small_root(2.0 * R - 4.0 * a * S, 4.0 * a * rho * S)


def scallop_height_concave(R, rho, s):
    """Exact inverse of :func:`side_step_concave` (rho > R)."""
    R, rho, s = _f(R), _f(rho), _f(s)
    S = np.sin(s / (4.0 * rho)) ** 2
    a = rho - R
    return _quad_small_root(2.0 * R + 4.0 * a * S, 4.0 * a * rho * S)


def scallop_height(R, s, kappa):
    """Scallop height for ball radius R, arc side step s, signed curvature kappa."""
    R, s, k = (np.array(a, dtype=float) for a in np.broadcast_arrays(_f(R), _f(s), _f(kappa)))
    shape = R.shape
    R, s, k = R.reshape(-1), s.reshape(-1), k.reshape(-1)
    out = np.array(scallop_height_flat(R, s), dtype=float)
    ak = np.abs(k)
    nz = ak * R >= 1e-9
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = 1.0 / np.where(nz, ak, 1.0)
    cv, cc = nz & (k > 0), nz & (k < 0)
    out[cv] = scallop_height_convex(R[cv], rho[cv], s[cv])
    out[cc] = scallop_height_concave(R[cc], rho[cc], s[cc])
    out = out.reshape(shape)
    return out if out.ndim else float(out)


def side_step_approx(R, h, rho, convex: bool = True):
    """s ~ sqrt(8Rh) sqrt(rho/(rho +- R)) (+ convex, - concave)."""
    R, h, rho = _f(R), _f(h), _f(rho)
    return np.sqrt(8.0 * R * h) * np.sqrt(rho / (rho + R if convex else rho - R))


def forward_step(rho, delta):
    """Chord length L = 2 sqrt(2 rho delta - delta^2) whose sagitta on radius rho is delta."""
    rho, delta = _f(rho), _f(delta)
    with np.errstate(invalid="ignore"):
        L = 2.0 * np.sqrt(np.maximum(2.0 * rho * delta - delta * delta, 0.0))
    L = np.where(np.isinf(rho), np.inf, L)
    return L if L.ndim else float(L)


def chord_deviation(rho, L):
    """Sagitta of a chord of length L on a circle of radius rho (inverse of forward_step)."""
    rho, L = _f(rho), _f(L)
    return rho - np.sqrt(np.maximum(rho * rho - (L / 2.0) ** 2, 0.0))


def effective_radius(R, r, theta):
    """R_eff = (R - r)/sin(theta) + r: horizontal principal radius of the cutter at tilt theta.

    theta (radians) is the angle between the tool axis and the surface normal; inf at theta = 0.
    Use it across the feed when the tilt is along the feed (see module docstring).
    """
    R, r, theta = _f(R), _f(r), _f(theta)
    st = np.sin(np.abs(theta))
    with np.errstate(divide="ignore"):
        out = np.where(R - r <= 0, r, (R - r) / st + r)
    return out if out.ndim else float(out)


def cutter_normal_curvature(R, r, theta, beta):
    """Normal curvature (1/mm) of a bull-nose cutter's surface at its contact point.

    theta: tilt of the surface normal from the tool axis; beta: angle between the direction of
    interest (tangent to the surface) and the steepest-descent direction (the torus tube's
    section).  Euler: k = cos^2(beta)/r + sin^2(beta) / R_eff(theta).  r = 0 gives inf unless
    beta = 90 degrees (flat end mill corner).  A ball (r = R) gives 1/R everywhere.
    """
    R, r, theta, beta = _f(R), _f(r), _f(theta), _f(beta)
    c2, s2 = np.cos(beta) ** 2, np.sin(beta) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        k_tube = np.where(r > 0, 1.0 / np.where(r > 0, r, 1.0), np.inf)
        k_circ = np.sin(np.abs(theta)) / ((R - r) + r * np.sin(np.abs(theta)))
        k_circ = np.where((R - r) <= 0, 1.0 / R, k_circ)
        out = np.where(c2 > 1e-12, c2 * k_tube, 0.0) + s2 * k_circ
    return out if out.ndim else float(out)


def staircase_side_step(h, slope_across, nz=1.0):
    """Largest horizontal step of a flat end mill on ground sloping across the feed.

    Adjacent passes leave steps of vertical height step*slope; the corner stands off the
    surface by step*slope*nz along the normal (nz = cos of the tilt).  Returns h/(slope*nz).
    """
    h, sl, nz = _f(h), np.abs(_f(slope_across)), _f(nz)
    with np.errstate(divide="ignore"):
        out = np.where(sl * nz > 0, h / (sl * nz), np.inf)
    return out if out.ndim else float(out)
