"""Planner: closed loop (plan -> G-code -> our interpreter -> simulation -> compare with the
design), side step vs the DESIGN.md formula, G-code read identically by LinuxCNC."""
import pathlib
import shutil
import subprocess

import numpy as np
import pytest
from scipy.ndimage import binary_erosion

from cam.plan import scallop_formulas as sf
from cam.output.gcode_writer import gcode_text
from cam.design.heightfield import HeightField
from cam.plan.planner import plan
from sim.gcode import parse_string
from cam.tools import BallCutter, BullCutter, FlatCutter
from test_planner_surfaces import cylinder, plane

ROOT = pathlib.Path(__file__).resolve().parents[1]
LCNC = pathlib.Path("/work/shared/tools/lcnc/lcnc_moves.sh")

SURF = {
    "plane": lambda: plane(x1=8, y1=6),
    "convex": lambda: cylinder(rho=8.0, convex=True, length=6),
    "concave": lambda: cylinder(rho=8.0, convex=False, length=6),
    # a cutter with a flat bottom of radius a leaves at least the sagitta a^2/(2 rho) in a bowl:
    # gentle troughs for those (flat d=6: rho 200; bull d=6 r=2: rho 30)
    "concave30": lambda: cylinder(rho=30.0, half_angle_deg=12, convex=False, length=6),
    "concave200": lambda: cylinder(rho=200.0, half_angle_deg=2, convex=False, length=6),
    "case_study": lambda: __import__("cam.design.design_io", fromlist=["x"]).load_design(
        ROOT / "data" / "designs" / "case_study_corrected.json"),
}
_cache = {}


def closed_loop(surface, cutter, delta, h, angle, dx=0.05, strategy="zigzag", iso_direction="u"):
    """Plan, write, interpret and simulate; worst normal scallop and gouge in the finished
    region (mm)."""
    from sim.simulation import simulate
    from sim.stock import Stock
    key = (surface, cutter.spec, delta, h, angle, dx, strategy, iso_direction)
    if key in _cache:
        return _cache[key]
    d = SURF[surface]()
    hf = HeightField(d)
    tp = plan(d, cutter, delta, h, angle_deg=angle, strategy=strategy, iso_direction=iso_direction,
              heightfield=hf)
    text, _ = gcode_text(tp)
    prog = parse_string(text)
    b = d.bounds
    st = Stock.box(b[0, 0] - 0.5, b[0, 1] - 0.5, b[0, 2] - cutter.radius - 1,
                   b[1, 0] + 0.5, b[1, 1] + 0.5, b[1, 2] + 1, dx)
    simulate(prog.moves, cutter, st, progress=False)
    X, Y = np.meshgrid(st.xs, st.ys)
    q = hf.query(X, Y)
    dev = st.z - q.z
    # the finished region: inside the footprint, two nodes in from its edge (grid bound)
    m = binary_erosion(q.inside, iterations=2) & (q.normal[..., 2] > 0.2)
    scallop = float(np.max((dev * q.normal[..., 2])[m]))
    # depths along the design normal (DESIGN.md's scallop definition); vertical for the record
    gouge = float(max(-np.min((dev * q.normal[..., 2])[m]), 0.0))
    gouge_v = float(max(-np.min(dev[m]), 0.0))
    out = dict(tp=tp, scallop=scallop, gouge=gouge, gouge_vertical=gouge_v, prog=prog, text=text,
               d=d)
    # gouge over the whole footprint, its edges included (no erosion), at the nodes (the exact
    # signed distance: on steep walls near the edges dev * n_z is only first order; it is never
    # larger than the vertical depth, so nodes less than delta / 2 deep are not candidates) ...
    from sim.analysis.deviation import signed_distance_points
    cand = q.inside & (dev < -0.5 * delta)
    gouge_nodes = 0.0
    if np.any(cand):
        sd, _ = signed_distance_points(d, hf, X[cand], Y[cand], st.z[cand])
        gouge_nodes = float(max(-np.nanmin(np.asarray(sd, float)), 0.0))
    # ... and exactly along the footprint's edges, where a tool that reaches just over an edge
    # cuts a sliver narrower than any grid: the swept envelope of every move at points on the
    # edges and just inside them, signed distance to the design
    out["gouge_edge"] = max(gouge_nodes, edge_gouge(d, prog.moves, cutter, hf))
    _cache[key] = out
    return out


def _edge_envelope(d, moves, cutter, n=1201, insets=(0.0, 2e-4, 2e-3, 2e-2)):
    """Points on the patch edges and at parameter insets just inside them, and the exact
    swept envelope of the program's linearised feed moves there (inf out of reach)."""
    from scipy.spatial import cKDTree
    from kernels.reference import segment_envelope
    from sim.gcode import linearize
    t = np.linspace(0.0, 1.0, n)
    pts = []
    for p in d.patches:
        for s_ in insets:
            a, b = np.full_like(t, s_), np.full_like(t, 1.0 - s_)
            for uu, ww in ((a, t), (b, t), (t, a), (t, b)):
                pts.append(p.evaluate(uu, ww, order=0).S)
    P = np.concatenate(pts)
    P = P[np.all(np.isfinite(P), axis=1)]
    segs, _ = linearize(moves[moves["kind"] != 0])
    env = np.full(len(P), np.inf)
    tree = cKDTree(P[:, :2])
    R = cutter.radius
    for p0, p1 in segs:
        mid, half = 0.5 * (p0[:2] + p1[:2]), 0.5 * np.hypot(*(p1[:2] - p0[:2]))
        idx = tree.query_ball_point(mid, half + R)
        if idx:
            idx = np.asarray(idx)
            env[idx] = np.minimum(env[idx], segment_envelope(P[idx, 0], P[idx, 1], p0, p1, R,
                                                             cutter.corner))
    return P, env


def edge_gouge(d, moves, cutter, hf, n=1201, insets=(0.0, 2e-4, 2e-3, 2e-2)):
    """Deepest gouge (mm, along the normal) of the program at points on the patch edges and
    at parameter insets just inside them (exact envelopes of the linearised moves)."""
    from sim.analysis.deviation import signed_distance_points
    P, env = _edge_envelope(d, moves, cutter, n, insets)
    cut = np.isfinite(env) & (env < P[:, 2])
    if not np.any(cut):
        return 0.0
    sd, _ = signed_distance_points(d, hf, P[cut, 0], P[cut, 1], env[cut])
    sd = np.asarray(sd, float)
    return float(max(-np.nanmin(sd), 0.0))


def edge_scallop(d, moves, cutter, hf, n=1201, insets=(0.0, 2e-4, 2e-3, 2e-2)):
    """Largest scallop (mm, the exact signed distance of the swept envelope above the design)
    at points on the patch edges and just inside them, where the grid check two nodes in does
    not look (the worst scallop of a pass next to the footprint's edge is on the edge)."""
    from sim.analysis.deviation import signed_distance_points
    P, env = _edge_envelope(d, moves, cutter, n, insets)
    ok = np.isfinite(env)
    sd, _ = signed_distance_points(d, hf, P[ok, 0], P[ok, 1], env[ok])
    return float(max(np.nanmax(np.asarray(sd, float)), 0.0))


# (surface, cutter, angle): the feed runs along the curvature for the flat end mill (a flat end
# across a slope leaves a staircase) and across it for the others
CASES = [
    ("plane", BallCutter(5), 90), ("convex", BallCutter(5), 90), ("concave", BallCutter(5), 90),
    ("plane", FlatCutter(6), 0), ("convex", FlatCutter(6), 0), ("concave200", FlatCutter(6), 0),
    ("plane", BullCutter(6, 1), 0), ("convex", BullCutter(6, 1), 0), ("concave30", BullCutter(6, 2), 0),
]
PAIRS = [(0.01, 0.03), (0.02, 0.05)]

# the simulated scallop (crests reconstructed exactly between nodes) must not exceed h
SCALLOP_BOUND = 1.0


@pytest.mark.parametrize("pair", PAIRS, ids=lambda p: f"d{p[0]}-h{p[1]}")
@pytest.mark.parametrize("surface,cutter,angle", CASES,
                         ids=[f"{s}-{c.shape}" for s, c, a in CASES])
def test_closed_loop(surface, cutter, angle, pair):
    delta, h = pair
    r = closed_loop(surface, cutter, delta, h, angle)
    tp = r["tp"]
    print(f"{surface} {cutter.spec} delta={delta} h={h}: passes {len(tp.passes)}, "
          f"max scallop {r['scallop']:.4f}, gouge {r['gouge']:.4f} (vertical {r['gouge_vertical']:.4f}), "
          f"forward deviation {tp.forward_deviation:.4f}")
    assert tp.forward_deviation <= delta * (1 + 1e-9)
    assert r["gouge"] <= delta
    assert r["scallop"] <= SCALLOP_BOUND * h


# the corrected thesis die: the thesis's cutter and scallop (ball d=5, 0.02 / 0.06 mm) and flat
# and bull-nose cutters, two (delta, h) pairs each, on a 0.1 mm grid (the scallop at the nodes,
# two nodes in from the edge; the gouge over the whole footprint and exactly along its edges)
CASE_STUDY = [
    (BallCutter(5), 0.02, 0.06), (BallCutter(5), 0.05, 0.15),
    (FlatCutter(6), 0.02, 0.1), (FlatCutter(6), 0.05, 0.15),
    (BullCutter(6, 2), 0.02, 0.1), (BullCutter(6, 2), 0.05, 0.15),
]


@pytest.mark.parametrize("cutter,delta,h", CASE_STUDY,
                         ids=[f"{c.shape}-d{d_}-h{h_}" for c, d_, h_ in CASE_STUDY])
def test_closed_loop_case_study(cutter, delta, h):
    """Regression: where the tool reached just over the footprint's edge at a steep wall, the
    drop-cutter's sampling found no contact and the CL point was put at the floor outside the
    design (0.36 mm below the true drop for the ball at (28.98, 7.55)): a 0.107 mm gouge on the
    edge at (0.02, 0.06) that no eroded grid check saw."""
    r = closed_loop("case_study", cutter, delta, h, 0, dx=0.1)
    tp = r["tp"]
    print(f"case study {cutter.spec} delta={delta} h={h}: passes {len(tp.passes)}, max scallop "
          f"{r['scallop']:.4f}, gouge {r['gouge']:.4f} (whole footprint and edges "
          f"{r['gouge_edge']:.4f}), forward deviation {tp.forward_deviation:.4f}")
    assert tp.forward_deviation <= delta * (1 + 1e-9)
    assert r["gouge_edge"] <= delta
    assert r["scallop"] <= SCALLOP_BOUND * h
    # and exactly on the footprint's edges (a pass that does not reach the design once hid the
    # edge from the side-step search: 0.0610 mm for the ball d=5 at 0.02 / 0.06 at the corner
    # (3.75, 0)); the cusps that consecutive passes leave ON the steep end walls, facing along
    # the pass, are held by the planner's exact measure there (cam.plan.walls.hold_walls)
    se = edge_scallop(r["d"], r["prog"].moves, cutter, HeightField(r["d"]))
    print(f"  scallop on the edges {se:.4f}")
    assert se <= SCALLOP_BOUND * h


# isoparametric strategy, ball and bull-nose: curves of constant u (straight, along the
# cylinders' axes) and of constant w (across the curvature: the forward step is exercised, and
# the bull's offset CL jumps by 2 (R - r) over the convex crest)
ISO_CASES = [("plane", BallCutter(5), "u"), ("convex", BallCutter(5), "u"),
             ("concave", BallCutter(5), "u"), ("convex", BullCutter(6, 1), "u"),
             ("concave30", BullCutter(6, 2), "u"), ("convex", BallCutter(5), "w"),
             ("concave", BallCutter(5), "w"), ("convex", BullCutter(6, 1), "w"),
             ("concave30", BullCutter(6, 2), "w")]


@pytest.mark.parametrize("pair", PAIRS, ids=lambda p: f"d{p[0]}-h{p[1]}")
@pytest.mark.parametrize("surface,cutter,direction", ISO_CASES,
                         ids=[f"{s}-{c.shape}-{k}" for s, c, k in ISO_CASES])
def test_closed_loop_isoparametric(surface, cutter, direction, pair):
    delta, h = pair
    r = closed_loop(surface, cutter, delta, h, 0, strategy="isoparametric", iso_direction=direction)
    tp = r["tp"]
    print(f"isoparametric {surface} {cutter.spec} delta={delta} h={h}: passes {len(tp.passes)}, "
          f"max scallop {r['scallop']:.4f}, gouge {r['gouge']:.4f} (whole footprint and edges "
          f"{r['gouge_edge']:.4f}), forward deviation {tp.forward_deviation:.4f}")
    assert tp.forward_deviation <= delta * (1 + 1e-9)
    assert r["gouge_edge"] <= delta
    assert r["scallop"] <= SCALLOP_BOUND * h


def test_isoparametric_links_obey_tolerance(monkeypatch):
    """The links between passes run along the patch edges: routed through the drop-cutter CL
    line they are held to delta like the passes (forward deviation and the gouge measured
    exactly on the edges).  Straight links (the former behaviour) cut 0.0144 mm into the convex
    cylinder at any delta (their depth depends on the side step only): the check sees that."""
    import cam.plan.isoparametric as iso
    delta, h = 0.005, 0.05
    r = closed_loop("convex", BallCutter(5), delta, h, 0, strategy="isoparametric")
    assert r["tp"].forward_deviation <= delta * (1 + 1e-9)
    assert r["gouge_edge"] <= delta
    assert r["scallop"] <= SCALLOP_BOUND * h
    d = r["d"]
    hf = HeightField(d)
    monkeypatch.setattr(iso, "_route_links", lambda ctx, passes: None)
    tp = plan(d, BallCutter(5), delta, h, strategy="isoparametric", heightfield=hf)
    g = edge_gouge(d, parse_string(gcode_text(tp)[0]).moves, BallCutter(5), hf)
    assert g > 2 * delta


def test_isoparametric_refuses_flat_end_mill():
    from cam.plan.planner import PlanError
    with pytest.raises(PlanError, match="flat end mills"):
        plan(SURF["convex"](), FlatCutter(6), 0.01, 0.03, strategy="isoparametric")


def test_flat_ground_ball_side_step_equals_formula():
    R, h = 2.5, 0.03
    tp = closed_loop("plane", BallCutter(5), 0.01, h, 90)["tp"]
    s = tp.side_steps[1:-1]       # away from the edges
    expect = sf.side_step_flat(R, h)
    assert expect == pytest.approx(2 * np.sqrt(2 * R * h - h * h))
    assert np.median(s) == pytest.approx(expect, rel=2e-3)


def test_stats_keys():
    r = closed_loop("plane", BallCutter(5), 0.01, 0.03, 90)
    st = r["tp"].stats(program=r["prog"], file_bytes=len(r["text"]), gcode_blocks=10)
    for k in ("cc_points", "segments", "passes", "path_length_mm", "gcode_blocks", "file_bytes",
              "forward_step_mm", "side_step_mm", "min_radius_of_curvature_mm", "machining_time_s"):
        assert k in st
    for k in ("forward_step_mm", "side_step_mm"):
        assert set(st[k]) == {"min", "mean", "max"}


@pytest.mark.skipif(not LCNC.exists() or shutil.which("sh") is None, reason="LinuxCNC reference not set up")
def test_gcode_read_identically_by_linuxcnc(tmp_path):
    r = closed_loop("plane", BallCutter(5), 0.01, 0.03, 90)
    f = tmp_path / "p.ngc"
    f.write_text(r["text"])
    try:
        out = subprocess.run([str(LCNC), str(f)], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired) as e:
        pytest.skip(f"LinuxCNC reference not runnable: {e}")
    if out.returncode != 0 and "ERROR" not in out.stderr:
        pytest.skip(f"LinuxCNC reference not runnable: {out.stderr[:200]}")
    assert out.returncode == 0, out.stderr
    rows = [l.split("\t") for l in out.stdout.splitlines()]
    ref = [(int(c[0]), c[1], [float(v) for v in c[2:5]]) for c in rows if len(c) > 4 and c[1] in ("RAPID", "FEED")]
    mv = r["prog"].moves
    ours = [(int(m["line"]), "RAPID" if m["kind"] == 0 else "FEED", list(m["end"] - m["offset"])) for m in mv]
    # LinuxCNC drops moves that do not move; compare the moves that do
    ours = [o for i, o in enumerate(ours) if i == 0 or not np.allclose(o[2], ours[i - 1][2], atol=0)]
    ref = [o for i, o in enumerate(ref) if i == 0 or not np.allclose(o[2], ref[i - 1][2], atol=0)]
    assert len(ours) == len(ref)
    for a, b in zip(ours, ref):
        assert a[0] == b[0] and a[1] == b[1]
        assert np.allclose(a[2], b[2], atol=1e-6)


def test_cli_plan_writes_outputs(tmp_path):
    from sim.cli import main
    d = ROOT / "data" / "designs" / "case_study_corrected.json"
    if not d.exists():
        pytest.skip("case study design missing")
    rc = main(["plan", str(d), "--tool", "ball:d=5", "--tolerance", "0.05", "--scallop", "0.3",
               "--out", str(tmp_path / "p.nc"), "--dxf", str(tmp_path / "p.dxf"),
               "--stats", str(tmp_path / "s.json"), "--compare-thesis"])
    assert rc == 0
    import json
    st = json.loads((tmp_path / "s.json").read_text())
    assert st["passes"] > 3 and st["gcode_blocks"] > 10 and st["thesis_die"] == "cubic_bezier"
    text = (tmp_path / "p.nc").read_text()
    assert text.startswith("%\n") and "G21 G90 G17" in text and "M6" in text and "M3" in text
    import ezdxf
    doc = ezdxf.readfile(str(tmp_path / "p.dxf"))
    layers = {e.dxf.layer for e in doc.modelspace()}
    assert {"CC", "CL"} <= layers


def test_bad_options_exit_2(tmp_path, capsys):
    from sim.cli import main
    d = ROOT / "data" / "designs" / "case_study_corrected.json"
    rc = main(["plan", str(d), "--tool", "ball:d=5", "--tolerance", "-1", "--scallop", "0.1"])
    assert rc == 2


def test_floor_follows_boundary_no_gouge_at_edges():
    """Regression: outside the tool's reach of the design the tip stays at the per-point floor
    z(nearest boundary point) - height(R).  With one floor z_min - height(R) the CL jumped at
    the reach boundary of a design whose boundary is higher than its bottom (here the rims of a
    deep trough, crossed by the feed, and its open ends), the forward step could not converge on
    the jump and the leftover chords gouged the design along its edges (2 mm here)."""
    from scipy.spatial import cKDTree
    from sim.simulation import simulate
    from sim.stock import Stock
    cutter, R = BallCutter(5), 2.5
    delta, h = 0.02, 0.1
    d = cylinder(rho=5.0, half_angle_deg=88.0, convex=False, length=2.5)
    tp = plan(d, cutter, delta, h, angle_deg=0)
    # the footprint boundary (the patch's four edges), densely
    p, t = d.patches[0], np.linspace(0.0, 1.0, 4001)
    o, l = np.zeros_like(t), np.ones_like(t)
    B = np.concatenate([p.evaluate(a, b, order=0).S for a, b in ((o, t), (l, t), (t, o), (t, l))])
    tree = cKDTree(B[:, :2])
    assert tp.floor == pytest.approx(B[:, 2].min() - R, abs=1e-3)
    hf = HeightField(d)
    cl = tp.cl_polyline()
    dist, j = tree.query(cl[:, :2])
    outside = ~hf.query(cl[:, 0], cl[:, 1]).inside
    assert np.any(outside & (dist > R))
    # no CL point outside the footprint lies below floor(x, y)
    assert np.all(cl[outside, 2] >= B[j[outside], 2] - R - 0.02)
    # every emitted pass reaches into the design (none only grazes its boundary at distance R)
    for ps in tp.passes:
        dd, _ = tree.query(ps.cl[:, :2])
        assert np.any(hf.query(ps.cl[:, 0], ps.cl[:, 1]).inside | (dd < R - 1e-3))
    assert tp.forward_deviation <= delta * (1 + 1e-9)
    # closed loop: no gouge along the normal anywhere in the footprint, its edges included
    text, _ = gcode_text(tp)
    prog = parse_string(text)
    b = d.bounds
    st = Stock.box(b[0, 0] - 0.5, b[0, 1] - 0.5, b[0, 2] - R - 1, b[1, 0] + 0.5, b[1, 1] + 0.5,
                   b[1, 2] + 1, 0.05)
    simulate(prog.moves, cutter, st, progress=False)
    X, Y = np.meshgrid(st.xs, st.ys)
    q = hf.query(X, Y)
    gouge = float(max(-np.min(((st.z - q.z) * q.normal[..., 2])[q.inside]), 0.0))
    assert gouge <= delta
