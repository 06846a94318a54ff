"""Die profiles against the thesis's tables (typed in from the thesis) and the revolution
surfaces against their closed forms."""
import numpy as np
import pytest

from cam.design.design_io import load_design
from cam.design.profiles import (BUNDLED_DIES, CRHSProfile, acrhs_profile, compound_crhs_profile,
                          cubic_bezier_die_profile, dcrhs_profile, revolution_design,
                          ucrhs_profile)
from conftest import ROOT

X = np.arange(14.0)
# Table 5-1 (x = 0..13): Bezier curve, compound CRHS
T51_BEZIER = [27.5, 27.37, 27.02, 26.49, 25.81, 25.03, 24.18, 23.32, 22.48, 21.7, 21.02, 20.48, 20.13, 20]
T51_COMPOUND = [27.5, 27.016, 26.4478, 25.7811, 25, 24.3502, 23.7191, 23.1035, 22.5, 21.7253, 21.1263,
                20.658, 20.291, 20]
# Appendix B: Zn and Rn
B1_Z = [1, 1.0132, 1.0292, 1.0488, 1.0729, 1.1025, 1.1390, 1.1845, 1.2415, 1.3135, 1.4055, 1.5244, 1.6804, 1.8888]
B1_R = [27.5, 27.320, 27.1061, 26.8514, 26.5489, 26.1903, 25.767, 25.267, 24.6803, 23.9942, 23.1960, 22.2731,
        21.2141, 20]
B2_Z = [1, 1.1443, 1.2745, 1.3894, 1.4887, 1.561, 1.6442, 1.7033, 1.7521, 1.7921, 1.8270, 1.8514, 1.8730, 1.8904]
B2_R = [27.5, 25.7076, 24.3582, 23.3299, 22.5386, 21.9249, 21.4461, 21.0706, 20.775, 20.541, 20.3450, 20.2102,
        20.093, 20]
B3_Z = [1, 1.0502, 1.1029, 1.15822, 1.1643, 1.2774, 1.3416, 1.4089, 1.4797, 1.5539, 1.6319, 1.7139, 1.7999, 1.8903]
B3_R = [27.5, 26.8345, 26.1854, 25.5519, 24.9938, 24.3305, 23.7419, 23.1682, 22.6070, 22.0601, 21.5264, 21.0056,
        20.4974, 20]
B4_R = [27.5, 27.016, 26.4478, 25.7811, 25, 24.3502, 23.7191, 23.1035, 22.5, 21.7253, 21.1263, 20.658, 20.291, 20]

# Misprints in the thesis's own tables, shown by its own recurrence Zn = Zn-1 * Z1^(S^(n-1)):
#  B-2 x = 10: Z9 = 1.7921 and Z1 = 1.1443 give Z10 = 1.7921 * 1.1443^(0.8^9) = 1.8248, not 1.8270
#  B-3 x = 4: Z3 = 1.15822 and Z1 = 1.0502 give Z4 = 1.2163 (R4 = 24.934), not 1.1643 / 24.9938
MISPRINTS = {("B-2", 10), ("B-3", 4)}


def check(name, got, table, tol=0.01):
    bad = {(name, int(x)) for x, g, t in zip(X, got, table) if abs(g - t) > tol}
    assert bad <= MISPRINTS, f"{name}: rows beyond {tol} mm: {sorted(bad - MISPRINTS)}"
    return bad


def test_table_5_1_bezier_column():
    p = cubic_bezier_die_profile()
    check("5-1 Bezier", p.R(X), T51_BEZIER)
    assert np.max(np.abs(p.R(X) - T51_BEZIER)) < 0.007


def test_table_5_1_compound_column_and_b4():
    p = compound_crhs_profile()
    check("5-1 compound", p.R(X), T51_COMPOUND)
    check("B-4", p.R(X), B4_R)
    # the maximum difference Bezier - compound is 0.81 mm at x = 4
    diff = cubic_bezier_die_profile().R(X) - p.R(X)
    assert int(np.argmax(diff)) == 4 and diff[4] == pytest.approx(0.81, abs=0.01)


@pytest.mark.parametrize("name,make,S,Zt,Rt", [
    ("B-1", acrhs_profile, 1.2, B1_Z, B1_R),
    ("B-2", dcrhs_profile, 0.8, B2_Z, B2_R),
    ("B-3", ucrhs_profile, 1.0, B3_Z, B3_R)])
def test_appendix_b_tables(name, make, S, Zt, Rt):
    p = make()
    assert p.S == S
    bad = check(name, p.R(X), Rt)
    # the thesis rounded Z1 to 4 decimals; ours is exact
    assert p.Z1 == pytest.approx(Zt[1], abs=6e-5)
    for (tname, x) in bad:  # a misprint: confirm it from the thesis's own neighbours
        z_prev, z1 = Zt[x - 1], Zt[1]
        from_recurrence = z_prev * z1 ** (S ** (x - 1))
        assert abs(from_recurrence - Zt[x]) > 1e-3 and abs(from_recurrence - p.Z(x)) < 2e-3


def test_crhs_recurrence_and_ends():
    for S in (0.8, 1.0, 1.2, 1.5):
        p = CRHSProfile(27.5, 20.0, 13.0, S)
        n = np.arange(1, 14)
        Z = p.Z(n)
        Zp = p.Z(n - 1)
        assert np.allclose(Z / Zp, p.Z1 ** (S ** (n - 1)), rtol=1e-12)   # eq. 4-9 / 4-18
        assert np.allclose(p.Z(n), (27.5 / p.R(n)) ** 2, rtol=1e-12)     # eq. 4-16
        assert p.R(np.array([0.0, 13.0])) == pytest.approx([27.5, 20.0], abs=1e-12)
        # dR is the derivative of R
        x = np.linspace(0.1, 12.9, 7)
        h = 1e-6
        assert np.allclose(p.dR(x), (p.R(x + h) - p.R(x - h)) / (2 * h), atol=1e-6)


@pytest.mark.parametrize("make", [cubic_bezier_die_profile, compound_crhs_profile, dcrhs_profile])
def test_revolution_surface_is_the_profile_swept_exactly(make):
    prof = make()
    d = revolution_design(prof)
    rng = np.random.default_rng(2)
    worst = 0.0
    for p in d.patches:
        u, w = rng.random(300), rng.random(300)
        S = p.evaluate(u, w, order=0).S
        r = np.hypot(S[:, 1], S[:, 2])
        worst = max(worst, float(np.max(np.abs(r - prof.R(S[:, 0])))))
        assert np.all(S[:, 2] <= 1e-12)  # lower half: opening toward +Z
    assert worst <= prof.fit_error + 1e-12
    if make is cubic_bezier_die_profile:
        assert worst < 1e-12
    assert prof.fit_error < 1e-3


def test_bundled_die_files_are_current():
    for fname, make in BUNDLED_DIES.items():
        f = load_design(ROOT / "data" / "designs" / fname)
        g = revolution_design(make())
        assert len(f.patches) == len(g.patches)
        for a, b in zip(f.patches, g.patches):
            assert np.allclose(a.points, b.points, atol=1e-12, rtol=0)
            assert np.allclose(a.weights, b.weights, atol=1e-15, rtol=0)
        assert "+Z" in f.name
