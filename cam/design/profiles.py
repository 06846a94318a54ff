"""Extrusion-die profiles R(x) from the thesis and their surfaces of revolution.

Profiles (x = distance along the die axis, mm; R = die radius, mm):

* :func:`cubic_bezier_die_profile` -- the cubic Bezier profile of Table 5-1, from (0, 27.5) to
  (13, 20) with horizontal end tangents; control polygon (0, 27.5), (13/3, 27.5), (26/3, 20),
  (13, 20). The x control points are equally spaced, so x(t) = 13 t exactly and R(x) is the
  cubic R = 27.5 - 7.5 (3 t^2 - 2 t^3), t = x/13. It reproduces Table 5-1's Bezier column to
  the table's 0.01 mm (the thesis gives no control points for this curve; these are the unique
  cubic with the stated end points, flat ends and uniform x speed, and they match every row).
* :class:`CRHSProfile` -- "constancy of the ratio of successive homogeneous strain increments"
  (section 4.8, eq. 4-9 .. 4-18). With Zn = (R0/Rn)^2 and Zn/Zn-1 = Z1^(S^(n-1)),
  Zn = Z1^(1 + S + ... + S^(n-1)) = Z1^((S^n - 1)/(S - 1)); Z1 follows from the total
  Z_N = (R0/R_N)^2 after N passes. The thesis's passes are 1 mm apart (x = n). Between passes
  the same formula with real n gives a smooth profile. S = 1.2 ACRHS (accelerated), S = 1
  UCRHS (uniform, Zn = Z1^n), S = 0.8 DCRHS (decelerated).
* :func:`compound_crhs_profile` -- Table B-4 / 5-1: ACRHS 27.5 -> 25 over x = 0..4, UCRHS
  25 -> 22.5 over x = 4..8, DCRHS 22.5 -> 20 over x = 8..13 (Zn restarts at 1 in each zone,
  as in table B-4).

:func:`revolution_design` turns a profile into the half cavity of the die as a design: the
profile as cubic Bezier segments (exact for the Bezier profile; for CRHS one cubic Hermite
segment per pass, with the fit error stated in ``profile.fit_error``) swept about the X axis by
two exact rational quadratic quarter circles, so the only approximation is the profile fit.
"""
from __future__ import annotations

import math

import numpy as np

from cam.design.bezier import BezierPatch, Design


class Profile:
    """A die profile R(x) on [x0, x1] with ``R(x)``, ``dR(x)`` and cubic Bezier segments."""
    name = "profile"
    x0 = 0.0
    x1 = 0.0

    def R(self, x):
        raise NotImplementedError

    def dR(self, x):
        raise NotImplementedError

    def bezier_segments(self) -> list[np.ndarray]:
        """Cubic Bezier control polygons (4, 2) of (x, R) covering [x0, x1] in order."""
        raise NotImplementedError

    @property
    def fit_error(self) -> float:
        """Largest |R_fit(x) - R(x)| of ``bezier_segments``, mm (dense sampling of each
        segment, the worst sample refined by a bounded 1-D maximisation)."""
        if getattr(self, "_fit_error", None) is not None:
            return self._fit_error
        from scipy.optimize import minimize_scalar

        def dev(c, t):
            t = np.atleast_1d(t)
            B = np.stack([(1 - t) ** 3, 3 * t * (1 - t) ** 2, 3 * t ** 2 * (1 - t), t ** 3], 1)
            xy = B @ c
            return np.abs(xy[:, 1] - self.R(xy[:, 0]))

        err = 0.0
        t = np.linspace(0, 1, 401)
        for c in self.bezier_segments():
            e = dev(c, t)
            i = int(np.argmax(e))
            lo, hi = t[max(i - 1, 0)], t[min(i + 1, t.size - 1)]
            r = minimize_scalar(lambda s: -dev(c, s)[0], bounds=(lo, hi), method="bounded",
                                options=dict(xatol=1e-12))
            err = max(err, float(e[i]), float(-r.fun))
        self._fit_error = err
        return err


def _hermite_segments(f, df, knots) -> list[np.ndarray]:
    segs = []
    for a, b in zip(knots[:-1], knots[1:]):
        h = b - a
        ra, rb = float(f(a)), float(f(b))
        # one-sided slopes at the ends of the segment (zones may meet at a kink)
        sa, sb = float(df(a + 1e-12 * h)), float(df(b - 1e-12 * h))
        segs.append(np.array([[a, ra], [a + h / 3, ra + h / 3 * sa],
                              [b - h / 3, rb - h / 3 * sb], [b, rb]]))
    return segs


class CubicBezierProfile(Profile):
    """R(x) given by one cubic Bezier curve in the (x, R) plane, x(t) increasing."""

    def __init__(self, ctrl, name="cubic Bezier profile"):
        self.ctrl = np.asarray(ctrl, dtype=np.float64).reshape(4, 2)
        self.name = name
        self.x0, self.x1 = float(self.ctrl[0, 0]), float(self.ctrl[3, 0])
        dx = np.diff(self.ctrl[:, 0])
        if not np.all(dx >= 0) or dx.sum() <= 0:
            raise ValueError("profile x control points must increase")

    @staticmethod
    def _basis(t, d=0):
        t = np.asarray(t, dtype=np.float64)
        s = 1 - t
        if d == 0:
            return np.stack([s ** 3, 3 * t * s ** 2, 3 * t ** 2 * s, t ** 3], -1)
        return np.stack([-3 * s ** 2, 3 * s ** 2 - 6 * t * s, 6 * t * s - 3 * t ** 2, 3 * t ** 2], -1)

    def t_of_x(self, x):
        x = np.asarray(x, dtype=np.float64)
        cx = self.ctrl[:, 0]
        t = np.clip((x - self.x0) / (self.x1 - self.x0), 0, 1)
        for _ in range(60):  # Newton, safeguarded by clipping (x(t) is monotone)
            fx = self._basis(t) @ cx - x
            d = self._basis(t, 1) @ cx
            step = np.where(np.abs(d) > 1e-300, fx / np.where(d == 0, 1, d), 0.0)
            t = np.clip(t - step, 0, 1)
            if np.all(np.abs(step) < 1e-16):
                break
        return t

    def R(self, x):
        return self._basis(self.t_of_x(x)) @ self.ctrl[:, 1]

    def dR(self, x):
        t = self.t_of_x(x)
        d = self._basis(t, 1) @ self.ctrl
        return d[..., 1] / d[..., 0]

    def bezier_segments(self):
        return [self.ctrl.copy()]


class CRHSProfile(Profile):
    """CRHS zone: R0 -> R_end over [x0, x0 + length] in ``passes`` equal passes, rate S."""

    def __init__(self, R0, R_end, length, S, x0=0.0, passes=None, name=None):
        self.R0, self.R_end, self.S = float(R0), float(R_end), float(S)
        self.x0, self.x1 = float(x0), float(x0) + float(length)
        self.passes = int(round(length)) if passes is None else int(passes)
        kind = "UCRHS" if S == 1 else ("ACRHS" if S > 1 else "DCRHS")
        self.name = name or f"{kind} (S = {S:g}) profile R {R0:g} -> {R_end:g} mm"
        self.Z_total = (self.R0 / self.R_end) ** 2

    def _f(self, n):
        N, S = self.passes, self.S
        if S == 1.0:
            return n / N
        return (S ** n - 1.0) / (S ** N - 1.0)

    def _df(self, n):
        N, S = self.passes, self.S
        if S == 1.0:
            return np.full_like(n, 1.0 / N)
        return S ** n * math.log(S) / (S ** N - 1.0)

    def n_of_x(self, x):
        return (np.asarray(x, dtype=np.float64) - self.x0) * self.passes / (self.x1 - self.x0)

    @property
    def Z1(self) -> float:
        """Z after the first pass: Z1 = Z_N^((S - 1)/(S^N - 1)) (Z_N^(1/N) for S = 1)."""
        return float(self.Z_total ** self._f(1.0))

    def Z(self, x):
        """Zn = (R0/Rn)^2 = Z1^((S^n - 1)/(S - 1)) at n = pass number of x (real n between)."""
        return self.Z_total ** self._f(self.n_of_x(x))

    def R(self, x):
        return self.R0 / np.sqrt(self.Z(x))

    def dR(self, x):
        n = self.n_of_x(x)
        return (-0.5 * self.R(x) * math.log(self.Z_total) * self._df(n)
                * self.passes / (self.x1 - self.x0))

    def bezier_segments(self):
        knots = np.linspace(self.x0, self.x1, self.passes + 1)
        return _hermite_segments(self.R, self.dR, knots)


class CompoundProfile(Profile):
    """Consecutive profiles (x ranges meeting end to start)."""

    def __init__(self, parts, name="compound profile"):
        self.parts = list(parts)
        self.name = name
        self.x0, self.x1 = self.parts[0].x0, self.parts[-1].x1
        for a, b in zip(self.parts[:-1], self.parts[1:]):
            if abs(a.x1 - b.x0) > 1e-12:
                raise ValueError("compound profile parts must be contiguous")

    def _dispatch(self, meth, x):
        x = np.asarray(x, dtype=np.float64)
        out = np.empty_like(x)
        idx = np.searchsorted([p.x1 for p in self.parts[:-1]], x, side="left")
        for k, p in enumerate(self.parts):
            m = idx == k
            if np.any(m):
                out[m] = getattr(p, meth)(x[m])
        return out

    def R(self, x):
        return self._dispatch("R", x)

    def dR(self, x):
        return self._dispatch("dR", x)

    def bezier_segments(self):
        return [s for p in self.parts for s in p.bezier_segments()]


R_IN, R_OUT, LENGTH = 27.5, 20.0, 13.0  # section 5.2: external 27.5 mm, internal 20 mm


def cubic_bezier_die_profile() -> CubicBezierProfile:
    """Table 5-1 Bezier column: (0, 27.5), (13/3, 27.5), (26/3, 20), (13, 20)."""
    return CubicBezierProfile([[0.0, R_IN], [LENGTH / 3, R_IN], [2 * LENGTH / 3, R_OUT], [LENGTH, R_OUT]],
                              name="cubic Bezier die profile (Table 5-1)")


def acrhs_profile() -> CRHSProfile:
    """Table B-1: S = 1.2, 27.5 -> 20 mm over 13 passes of 1 mm."""
    return CRHSProfile(R_IN, R_OUT, LENGTH, 1.2, name="ACRHS die profile S = 1.2 (Table B-1)")


def dcrhs_profile() -> CRHSProfile:
    """Table B-2: S = 0.8."""
    return CRHSProfile(R_IN, R_OUT, LENGTH, 0.8, name="DCRHS die profile S = 0.8 (Table B-2)")


def ucrhs_profile() -> CRHSProfile:
    """Table B-3: S = 1."""
    return CRHSProfile(R_IN, R_OUT, LENGTH, 1.0, name="UCRHS die profile S = 1 (Table B-3)")


def compound_crhs_profile() -> CompoundProfile:
    """Table B-4 / 5-1: ACRHS 27.5->25 (x 0..4), UCRHS 25->22.5 (4..8), DCRHS 22.5->20 (8..13)."""
    return CompoundProfile([CRHSProfile(27.5, 25.0, 4.0, 1.2, x0=0.0),
                            CRHSProfile(25.0, 22.5, 4.0, 1.0, x0=4.0),
                            CRHSProfile(22.5, 20.0, 5.0, 0.8, x0=8.0)],
                           name="compound-CRHS die profile (Table B-4): ACRHS 0-4, UCRHS 4-8, DCRHS 8-13 mm")


PROFILES = {"bezier": cubic_bezier_die_profile, "acrhs": acrhs_profile, "dcrhs": dcrhs_profile,
            "ucrhs": ucrhs_profile, "compound": compound_crhs_profile}

_S2 = math.sqrt(0.5)
# lower half circle (y, z) = (cos phi, -sin phi), phi 0 -> pi, as two rational quadratic arcs
_QUARTERS = [(np.array([[1.0, 0.0], [1.0, -1.0], [0.0, -1.0]]), np.array([1.0, _S2, 1.0])),
             (np.array([[0.0, -1.0], [-1.0, -1.0], [-1.0, 0.0]]), np.array([1.0, _S2, 1.0]))]


def revolution_design(profile: Profile, name: str | None = None, z_top: float = 0.0) -> Design:
    """Half cavity of the die: the profile swept about the X axis, opening toward +Z.

    Surface points (x, R(x) cos phi, z_top - R(x) sin phi), phi in [0, pi]: the lower half of
    the bore, so the design is a height field over xy (|y| <= R(x)), concave seen from +Z, with
    the parting plane at z = z_top and vertical tangent planes along its rim |y| = R(x).
    Patches: one per profile segment and quarter circle, degree (3, 2), rational (weights
    1, sqrt(1/2), 1 across); u runs along x, w along the arc. Exact up to ``profile.fit_error``.
    """
    patches = []
    for seg in profile.bezier_segments():
        for ctrl, wts in _QUARTERS:
            P = np.empty((4, 3, 3))
            P[:, :, 0] = seg[:, 0][:, None]
            P[:, :, 1] = seg[:, 1][:, None] * ctrl[None, :, 0]
            P[:, :, 2] = z_top + seg[:, 1][:, None] * ctrl[None, :, 1]
            patches.append(BezierPatch(P, np.tile(wts, (4, 1))))
    if name is None:
        name = (f"{profile.name}: half-cavity of revolution about the X axis, opening toward +Z "
                f"(parting plane z = {z_top:g}, bottom z = -R(x)), x = {profile.x0:g}..{profile.x1:g} mm; "
                f"profile fit error {profile.fit_error:.1e} mm, arcs exact (rational)")
    return Design(name=name, patches=patches)


BUNDLED_DIES = {"cubic_bezier_die.json": cubic_bezier_die_profile,
                "compound_crhs_die.json": compound_crhs_profile,
                "acrhs_die.json": acrhs_profile,
                "dcrhs_die.json": dcrhs_profile,
                "ucrhs_die.json": ucrhs_profile}


def write_bundled_dies(folder) -> list[str]:
    """(Re)write the die designs shipped in data/designs/ (``python -m cam.design.profiles DIR``)."""
    from pathlib import Path

    from cam.design.design_io import save_design

    out = []
    for fname, make in BUNDLED_DIES.items():
        path = Path(folder) / fname
        save_design(revolution_design(make()), path)
        out.append(str(path))
    return out


if __name__ == "__main__":
    import sys

    for p in write_bundled_dies(sys.argv[1] if len(sys.argv) > 1 else "data/designs"):
        print(p)
