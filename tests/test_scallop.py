"""Max scallop from simulate + analysis equals the closed form (DESIGN.md) within 1 µm,
independently of where the grid nodes fall (crests reconstructed between nodes)."""
from __future__ import annotations

import numpy as np
import pytest

from _cases import (R_BALL, cylinder_design, cylinder_passes, flat_design, flat_passes,
                    raster_program, scallop_closed_form)
from sim.pipeline import run_full

DX = 0.04
# two grid offsets; both put the crests strictly between nodes (checked below)
OFFSETS = [0.013, 0.029]


def _run(tmp_path, design, passes, offset, name):
    text, _ = raster_program(passes)
    prog = tmp_path / f"{name}.nc"
    prog.write_text(text)
    b = design.bounds
    lo = np.array([b[0][0] - R_BALL, b[0][1] - R_BALL, b[0][2] - 1.0]) - offset
    hi = np.array([b[1][0] + R_BALL, b[1][1] + R_BALL, b[1][2] + 1.0])
    res = run_full(str(prog), design, "ball:d=5", (lo, hi), None, resolution=DX,
                   images=False, render=False, mesh=None)
    return res


def _check(res, h_exact):
    sc = res.report["scallop_mm"]
    assert sc["crest_points"] > 0
    err = abs(sc["max"] - h_exact)
    assert err < 1e-3 * 1.0, (sc, h_exact)   # within 1 µm
    return err, h_exact - sc["max_nodes_only"]


@pytest.mark.parametrize("offset", OFFSETS)
def test_flat_raster_scallop(tmp_path, offset):
    s = 1.0
    d = flat_design(0, 6, 0, 8)
    res = _run(tmp_path, d, flat_passes(-1.0, 9.0, s), offset, "flat")
    h = scallop_closed_form(R_BALL, s)
    from cam.plan.scallop_formulas import scallop_height_flat
    assert abs(scallop_height_flat(R_BALL, s) - h) < 1e-12
    err, node_gap = _check(res, h)
    assert err < 1e-6          # exact envelopes: far inside the 1 µm requirement
    # the crests (y = k + 0.5) are not on nodes: the node maximum alone falls short
    assert node_gap > 1e-4
    # away from the crests the flat is met: p99 < max, mean well below
    sc = res.report["scallop_mm"]
    assert sc["mean"] < 0.5 * h
    assert res.report["gouge"]["cells"] == 0


@pytest.mark.parametrize("offset", OFFSETS)
@pytest.mark.parametrize("convex", [True, False], ids=["convex", "concave"])
def test_cylinder_raster_scallop(tmp_path, offset, convex):
    rho, half, s = 20.0, 14.0, 0.9
    d = cylinder_design(rho, half, convex)
    assert d.patches[0].rational
    res = _run(tmp_path, d, cylinder_passes(rho, s, half, convex), offset,
               "convex" if convex else "concave")
    h = scallop_closed_form(R_BALL, s, rho, convex)
    from cam.plan.scallop_formulas import scallop_height
    kappa = 1 / rho if convex else -1 / rho
    assert abs(scallop_height(R_BALL, s, kappa) - h) < 1e-9
    err, node_gap = _check(res, h)
    assert err < 2e-5
    assert res.report["gouge"]["cells"] == 0


def test_node_candidates_are_the_largest_nodes():
    """The exact step's node candidates: the NODE_CANDIDATES largest region values at least
    half the node maximum (ties at the cut in index order), largest first, by a full sort --
    with the 99.9th-percentile shortcut taken and not taken."""
    from sim.analysis import scallop as S
    rng = np.random.default_rng(8)
    for case in range(6):
        smap = np.round(rng.random((300, 211)) ** 3, 3)   # many ties
        smap[rng.random(smap.shape) < 0.2] = np.nan       # outside the region
        if case == 5:
            smap[:] = np.nan
            smap[5, 7] = 0.3
        flat = smap.reshape(-1)
        node_max = float(np.nanmax(smap))
        ok = np.flatnonzero(flat >= 0.5 * node_max)
        # reference: by value descending, then index; the first NODE_CANDIDATES
        ref = ok[np.lexsort((ok, -flat[ok]))][:S.NODE_CANDIDATES]
        vals = flat[~np.isnan(flat)]
        for p999 in (None, float(np.percentile(vals, 99.9)), float(np.percentile(vals, 90)),
                     0.25 * node_max):
            hot = None if p999 is None or case % 2 else (smap >= p999)
            got = S._node_candidates(smap, node_max, p999, hot)
            assert np.array_equal(got, ref), (case, p999)
