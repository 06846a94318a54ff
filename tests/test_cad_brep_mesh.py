"""``design PART.step --mesh``: OpenCascade's mesh of the used faces, inside their trims.

Reference: OCP's own point-to-surface projection (GeomAPI_ProjectPointOnSurf) of the mesh's
triangle centres and vertices onto each face's surface, and the part's known hole and pocket.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("OCP", reason="needs the dexelmill[cad] extra (cadquery-ocp-novtk)")

from OCP.BRep import BRep_Tool  # noqa: E402
from OCP.GeomAPI import GeomAPI_ProjectPointOnSurf  # noqa: E402
from OCP.gp import gp_Pnt  # noqa: E402

from cam.design.step import faces_of, read_shape, write_shape  # noqa: E402
from sim.cli import main  # noqa: E402
from test_cad_step import box_part, f_top  # noqa: E402


@pytest.mark.parametrize("chord", [0.05, 0.005])
def test_step_mesh_follows_trims_within_its_chord(tmp_path, capsys, chord):
    import trimesh

    step = tmp_path / "box.step"
    write_shape(box_part(), step)
    out = tmp_path / "box.stl"
    assert main(["design", str(step), "--mesh", str(out), "--chord-tol", str(chord), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    m = trimesh.load(out)
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    cen = V[F].mean(1)
    # the top face (B-spline z = f) and the pocket floor (z = 12) only; no side walls
    nrm = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert np.all(nrm[:, 2] > 0.9 * np.linalg.norm(nrm, axis=1))
    top = np.abs(cen[:, 2] - 12.0) > 1e-6
    assert np.all(np.abs(cen[top, 2] - f_top(cen[top, 0], cen[top, 1])) < 0.05)
    # nothing of the mesh in the hole (r 6 at (25, 30)), nor top-face triangles over the pocket
    assert np.all((cen[:, 0] - 25) ** 2 + (cen[:, 1] - 30) ** 2 > 6.0 ** 2)
    over = (cen[:, 0] > 55) & (cen[:, 0] < 85) & (cen[:, 1] > 15) & (cen[:, 1] < 45)
    assert np.all(np.abs(cen[over, 2] - 12.0) < 1e-9)
    # the boundary vertices lie on the hole's edge (STL stores float32: 1e-5 mm at 30 mm)
    rh = np.hypot(V[:, 0] - 25, V[:, 1] - 30)
    near = np.abs(rh - 6.0) < 0.5
    assert near.sum() > 8 and np.all(np.abs(rh[near] - 6.0) < 1e-5)
    # area: the top face's is the plate's minus the hole's and pocket's footprints, lifted
    xy = 0.5 * np.abs(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])[:, 2])
    assert xy.sum() == pytest.approx(100 * 60 - np.pi * 36, rel=2e-3)
    # the stated chord error is what OCP measures from the triangles' centres to the surfaces
    shape, _ = read_shape(str(step))
    faces = faces_of(shape)
    surf = {k: BRep_Tool.Surface_s(faces[k]) for k in rep["used_faces"]}
    dist = []
    for c in cen[:: max(1, len(cen) // 1500)]:
        dist.append(min(GeomAPI_ProjectPointOnSurf(gp_Pnt(*c), s).LowerDistance()
                        for s in surf.values()))
    stated = rep["mesh"]["measured_max_deviation_mm"]
    assert stated <= chord * (1 + 1e-6)
    assert max(dist) <= stated * (1 + 1e-6) + 1e-12
    assert max(dist) > 0.3 * chord        # a mesh at the asked chord, not a finer or coarser one
