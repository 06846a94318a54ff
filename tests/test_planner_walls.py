"""Planner on steep walls facing along the zig-zag passes: its predicted scallop (exact along
the design normal on those walls, cam.swept) agrees with the simulated exact scallop of the
program it writes (sim.pipeline.run_full: dexel grid + exact maxima along the normal), and it
raises no false "not reachable" warning."""
import numpy as np

from cam.output.gcode_writer import gcode_text
from cam.plan.planner import plan
from cam.tools import BallCutter
from tests.test_planner_surfaces import cylinder


def test_steep_wall_prediction_agrees_with_simulation(tmp_path):
    # convex cylinder to 80 deg from horizontal at its sides, passes along x: they climb and
    # descend the walls (the walls face along the pass, slope up to 5.7:1)
    d = cylinder(rho=8.0, half_angle_deg=80, length=6, convex=True)
    h = 0.06
    tp = plan(d, BallCutter(5), 0.02, h, angle_deg=0)
    assert not [w for w in tp.warnings if "not reachable" in w], tp.warnings
    assert tp.wall_excess is not None and np.isfinite(tp.wall_excess)
    nc = tmp_path / "p.nc"
    nc.write_text(gcode_text(tp)[0])
    from sim.pipeline import run_full
    res = run_full(str(nc), design=d, tool=BallCutter(5), out_dir=str(tmp_path / "o"),
                   resolution=0.05, images=False, render=False, mesh=None, html=False)
    sim = float(res.report["scallop_mm"]["max"])
    print(f"predicted {tp.predicted_scallop:.4f} mm (walls exact {tp.wall_excess:.4f}), "
          f"simulated {sim:.4f} mm")
    # both hold h; the prediction bounds the simulation from above and is within 20 um of it
    assert sim <= h
    assert tp.predicted_scallop <= h
    assert sim <= tp.predicted_scallop + 0.002
    assert tp.predicted_scallop - sim <= 0.02
