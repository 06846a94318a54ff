"""report.html in a real headless Chromium (Debian's chromium + chromium-driver, selenium), on
the frozen demo program (issue 15).

What the page must do, checked against the report and the provenance map, not against the
page's own data: no console errors; after the scripts run the page holds the worst gouge's
G-code line and the largest scallop; hovering a known node shows that node's line (the line of
``stock.move`` at that node, looked up here); clicking the first row of the gouge table zooms
the maps to the worst gouge; a screenshot is kept under ``out/test-artifacts/``.

Where the browser cannot start, the tests skip and say why; they never pass without it.
"""
from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PROGRAM = ROOT / "tests" / "data" / "demo_finish.nc"
DESIGN = ROOT / "data" / "designs" / "cubic_bezier_die.json"
ARTIFACTS = ROOT / "out" / "test-artifacts"
LIMITS = {"max_scallop": 0.06, "max_gouge": 0.02}


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The demo's check on the frozen program (the demo's grid, 0.02 mm)."""
    from sim.api import check
    out = tmp_path_factory.mktemp("html")
    r = check(str(PROGRAM), str(DESIGN), "ball:d=5", resolution=0.02, out_dir=str(out),
              images=False, render=False, mesh=None, **LIMITS)
    return out, r


def _driver():
    try:
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service
    except ImportError as exc:  # pragma: no cover - make test installs it
        pytest.skip(f"browser tests need selenium ({exc}); run make test")
    binary = shutil.which("chromium") or shutil.which("chromium-browser")
    drv = shutil.which("chromedriver")
    if not binary or not drv:
        pytest.skip("browser tests need Debian's chromium and chromium-driver "
                    "(make sysdeps installs them); not found on PATH")
    opts = webdriver.ChromeOptions()
    opts.binary_location = binary
    for a in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage",
              "--window-size=1400,1000", "--enable-unsafe-swiftshader",
              "--use-angle=swiftshader", "--disable-gpu-sandbox"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    try:
        return webdriver.Chrome(service=Service(drv), options=opts)
    except Exception as exc:  # noqa: BLE001 - say why, never pass silently
        pytest.skip(f"headless chromium could not start: {str(exc).splitlines()[0]}")


@pytest.fixture(scope="module")
def page(demo):
    from selenium.webdriver.support.ui import WebDriverWait
    out, _ = demo
    d = _driver()
    try:
        d.get((out / "report.html").resolve().as_uri())
        WebDriverWait(d, 120).until(
            lambda drv: drv.execute_script("return document.body.dataset.ready === '1'"))
        yield d
    finally:
        d.quit()


def test_self_contained_and_small(demo):
    out, r = demo
    text = (out / "report.html").read_text(encoding="utf-8")
    size = (out / "report.html").stat().st_size
    assert size <= 20e6, size
    # nothing loaded from the network: no tag of the page has a src or href (the URLs
    # inside plotly.js's own source are strings, not loads)
    from html.parser import HTMLParser

    class Tags(HTMLParser):
        refs = []

        def handle_starttag(self, tag, attrs):
            self.refs += [(tag, k, v) for k, v in attrs if k in ("src", "href")]
    t = Tags()
    t.feed(text)
    assert t.refs == [], t.refs
    assert not re.search(r"<script[^>]*\ssrc=", text)
    assert not re.search(r"<link[^>]*\shref=", text)
    assert r.report["files"]["report_html"] == "report.html"
    assert (out / "report.json").exists()


def test_no_console_errors(page):
    logs = page.get_log("browser")
    bad = [e for e in logs if e["level"] == "SEVERE"]
    assert not bad, bad


def test_page_holds_worst_gouge_line_and_max_scallop(page, demo):
    _, r = demo
    rep = r.report
    w = rep["gouge"]["worst"]
    body = page.find_element("tag name", "body").text
    row = page.find_element("css selector", "#gouge-table tbody tr").text
    assert str(w["line"]) in row.split()
    assert f"{w['depth_mm'] * 1000:.1f}" in row
    srow = page.find_element("css selector", "#scallop-table tbody tr").text
    assert f"{rep['scallop_mm']['max'] * 1000:.1f}" in srow
    assert f"{rep['scallop_mm']['max'] * 1000:.1f} µm" in body
    # the verdict per limit: value, limit and outcome, judged here from report.json
    values = {"scallop": rep["scallop_mm"]["max"],
              "gouge": (rep["gouge"].get("worst") or {}).get("depth_mm", 0.0),
              "excess": rep["normal_deviation_mm"]["max_excess"]}
    rows = {tr.find_elements("tag name", "td")[0].text: tr.text for tr in
            page.find_elements("css selector", "#verdict tbody tr")}
    assert set(rows) == {"scallop", "gouge", "excess"}, rows
    for name, key in (("scallop", "max_scallop"), ("gouge", "max_gouge"),
                      ("excess", "max_excess")):
        row = rows[name]
        assert f"{values[name] * 1000:.1f} µm" in row, (name, row)
        if key in LIMITS:
            assert f"{LIMITS[key] * 1000:.1f} µm" in row
            assert ("PASS" if values[name] <= LIMITS[key] else "FAIL") in row, (name, row)
        else:
            assert "no limit given" in row and "PASS" not in row and "FAIL" not in row
    # the listing marks the worst gouge's line and the largest scallop's
    cls = page.find_element("id", f"L{w['line']}").get_attribute("class")
    assert "gouge" in cls
    for ln in rep["scallop_mm"]["max_lines"]:
        assert page.find_element("id", f"L{ln}").get_attribute("class") in ("scallop", "gouge")
    assert page.find_element("id", "L1").get_attribute("class") == ""


def test_maps_zoomable_and_3d_surface_is_webgl_and_decimated(page, demo):
    """The maps zoom by scrolling and by dragging a box (plotly's zoom mode); the 3-D surface
    is drawn by WebGL and carries at most SURFACE_CELLS vertices."""
    from sim.output.html import SURFACE_CELLS
    info = json.loads(page.execute_script("""
        const gd = document.getElementById('map-normal'), s = document.getElementById('surface');
        const tr = s.data[0];
        const cv = s.querySelector('canvas');
        let gl = false;
        if (cv) { gl = !!(cv.getContext('webgl2') || cv.getContext('webgl')
                          || cv.getContext('experimental-webgl')); }
        return JSON.stringify({scroll: gd._context.scrollZoom, drag: gd._fullLayout.dragmode,
          type: tr.type, nz: tr.z.length, nx: tr.z[0].length, canvas: !!cv, gl: gl});"""))
    assert info["scroll"] in (True, "cartesian") and info["drag"] == "zoom", info
    assert info["type"] == "surface" and info["canvas"] and info["gl"], info
    assert 0 < info["nz"] * info["nx"] <= SURFACE_CELLS * 1.05, info


def _node_pixel(d, div, x, y):
    """Viewport pixel of the part's point (x, y) on a plotly map (a tall part's maps are
    turned a quarter turn: y along the screen's horizontal axis, x down)."""
    return d.execute_script("""
        const gd = document.getElementById(arguments[0]);
        const fl = gd._fullLayout, r = gd.getBoundingClientRect();
        const [a, b] = TURN ? [arguments[2], arguments[1]] : [arguments[1], arguments[2]];
        return [r.left + fl.xaxis._offset + fl.xaxis.l2p(a),
                r.top + fl.yaxis._offset + fl.yaxis.l2p(b)];""", div, x, y)


def test_hover_shows_the_line_of_the_move_that_cut_the_node(page, demo):
    out, r = demo
    res_stock = r.simulation.stock
    data = json.loads(page.execute_script(
        "return JSON.stringify({x: D.x, y: D.y, step: D.step})"))
    k = r.report["analysis"]["stride"]
    dxa = r.report["grid"]["dx"] * k
    # a node in the middle of the die, cut by a move; its line from the provenance map here
    from sim.gcode import parse_file
    moves = parse_file(str(PROGRAM)).moves
    ci, cj = len(data["x"]) // 3, len(data["y"]) // 2
    x, y = data["x"][ci], data["y"][cj]
    J, I = int(round((y - r.report["grid"]["y0"]) / r.report["grid"]["dx"])), \
        int(round((x - r.report["grid"]["x0"]) / r.report["grid"]["dx"]))
    m = int(np.asarray(res_stock.move)[J, I])
    assert m >= 0
    line = int(moves["line"][m])
    block = PROGRAM.read_text().splitlines()[line - 1].strip()
    page.execute_script("document.getElementById('map-normal').scrollIntoView({block:'center'})")
    px, py = _node_pixel(page, "map-normal", x, y)
    from selenium.webdriver.common.actions.action_builder import ActionBuilder
    import time
    txt = ""
    for dx_px in (0, 1, 0):   # a nudge if the first move lands before plotly binds its handlers
        ab = ActionBuilder(page)
        ab.pointer_action.move_to_location(int(round(px)) + dx_px, int(round(py)))
        ab.perform()
        time.sleep(0.5)
        txt = page.execute_script(
            "const h = document.querySelector('#map-normal .hovertext');"
            "return h ? h.textContent : ''")
        if txt:
            break
    assert f"G-code line {line}:" in txt, (txt, line)
    assert block[:20] in txt
    assert f"x {x:.3f} mm" in txt and f"y {y:.3f} mm" in txt
    v = r.simulation.deviation.normal[J // k, I // k] * 1000
    assert f"{v:.1f} µm" in txt


def test_click_first_gouge_row_zooms_there(page, demo):
    _, r = demo
    w = r.report["gouge"]["worst"]
    before = page.execute_script(
        "return document.getElementById('map-normal')._fullLayout.xaxis.range.slice()")
    page.execute_script("document.getElementById('gouge-table').scrollIntoView()")
    page.find_element("css selector", "#gouge-table tbody tr").click()
    hr = page.execute_script(
        "return document.getElementById('map-normal')._fullLayout.xaxis.range.slice()")
    vr = sorted(page.execute_script(
        "return document.getElementById('map-normal')._fullLayout.yaxis.range.slice()"))
    # the screen's axes: (x, y), or (y, x) for a tall part's turned maps (the demo's die)
    turn = page.execute_script("return TURN")
    a, b = (w["y"], w["x"]) if turn else (w["x"], w["y"])
    assert hr[0] < a < hr[1] and vr[0] < b < vr[1], (hr, vr, turn)
    assert (hr[1] - hr[0]) < 0.5 * (before[1] - before[0])
    ctx = page.find_element("id", "context").text
    assert f"{w['line']}" in ctx
    block = PROGRAM.read_text().splitlines()[w["line"] - 1].strip()
    assert block in ctx


def test_screenshot_artifact(page):
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    page.execute_script("window.scrollTo(0, 0)")
    p = ARTIFACTS / "report_html.png"
    assert page.save_screenshot(str(p))
    page.execute_script("document.getElementById('surface').scrollIntoView()")
    page.save_screenshot(str(ARTIFACTS / "report_html_3d.png"))
    import matplotlib.image as mpimg
    img = mpimg.imread(p)
    assert img.shape[0] >= 700 and img[..., :3].std() > 0.05


# ------------------------------------------------------------------ without a design

PLAIN = """G21 G90 G17
G0 Z5
G0 X0 Y0
G1 Z-1 F300
G1 X20
G1 Y10
G2 X10 Y10 I-5 J0
G1 X0 Y15
G0 Z5
M2
"""


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    """simulate without a design: report.html holds the machined height map."""
    from sim.api import simulate
    d = tmp_path_factory.mktemp("plain")
    prog = d / "plain.nc"
    prog.write_text(PLAIN)
    r = simulate(str(prog), "ball:d=4", resolution=0.05, out_dir=str(d / "out"), images=False,
                 render=False, mesh=None)
    return d / "out", prog, r


def test_simulate_without_design_writes_report_html(plain):
    out, _, r = plain
    assert (out / "report.html").exists() and r.report["files"]["report_html"] == "report.html"
    text = (out / "report.html").read_text(encoding="utf-8")
    assert not re.search(r"<script[^>]*\ssrc=", text)


def test_page_without_design_hover_shows_the_line(plain):
    """No console errors; no verdict or gouge table (nothing to judge); hovering a node of the
    height map shows x, y, z and the G-code line and block of the move that cut it (from the
    height map's provenance, read here from heightmap.npz)."""
    from selenium.webdriver.common.actions.action_builder import ActionBuilder
    from selenium.webdriver.support.ui import WebDriverWait
    import time
    out, prog, r = plain
    hm = np.load(out / "heightmap.npz")
    from sim.gcode import parse_file
    moves = parse_file(str(prog)).moves
    d = _driver()
    try:
        d.get((out / "report.html").resolve().as_uri())
        WebDriverWait(d, 120).until(
            lambda drv: drv.execute_script("return document.body.dataset.ready === '1'"))
        assert not [e for e in d.get_log("browser") if e["level"] == "SEVERE"]
        assert not d.find_elements("id", "verdict") and not d.find_elements("id", "gouge-table")
        assert d.execute_script("return document.getElementById('surface').data[0].type") \
            == "surface"
        data = json.loads(d.execute_script("return JSON.stringify({x: D.x, y: D.y})"))
        # a node on the G1 X20 pass (y = 0, x = 10): cut by that move
        i = int(np.argmin(np.abs(np.array(data["x"]) - 10.0)))
        j = int(np.argmin(np.abs(np.array(data["y"]) - 0.0)))
        x, y = data["x"][i], data["y"][j]
        I = int(round((x - float(hm["x0"])) / float(hm["dx"])))
        J = int(round((y - float(hm["y0"])) / float(hm["dx"])))
        m = int(hm["move"][J, I])
        assert m >= 0
        line = int(moves["line"][m])
        assert PLAIN.splitlines()[line - 1] == "G1 X20"
        d.execute_script("document.getElementById('map-height').scrollIntoView({block:'center'})")
        px, py = _node_pixel(d, "map-height", x, y)
        txt = ""
        for nudge in (0, 1, 0):
            ab = ActionBuilder(d)
            ab.pointer_action.move_to_location(int(round(px)) + nudge, int(round(py)))
            ab.perform()
            time.sleep(0.5)
            txt = d.execute_script("const h = document.querySelector('#map-height .hovertext');"
                                   "return h ? h.textContent : ''")
            if txt:
                break
        assert f"G-code line {line}: G1 X20" in txt, (txt, line)
        assert f"x {x:.3f} mm" in txt and f"y {y:.3f} mm" in txt
        assert f"z {float(hm['z'][J, I]):.4f} mm" in txt
        ARTIFACTS.mkdir(parents=True, exist_ok=True)
        d.save_screenshot(str(ARTIFACTS / "report_html_no_design.png"))
    finally:
        d.quit()
