"""The machine starts at home, above the stock: moves before the first Z change don't cut."""
import numpy as np

from sim.gcode import parse_string
from sim.simulation import simulate
from sim.stock import Stock
from cam.tools import BallCutter


def _run(text, top=0.0):
    stock = Stock.box(-2, -2, -5, 14, 14, top, 0.1)
    res = simulate(parse_string(text).moves, BallCutter(2.0), stock, progress=False)
    return stock, res


def test_leading_xy_rapid_at_start_height_is_above_the_stock():
    # G0 X5 Y5 happens at the start height (machine Z0 = stock top here): it must not count
    # as a rapid through the stock, and the path (0,0)->(5,5) stays uncut.
    stock, res = _run("G0 X5 Y5\nG0 Z2\nG1 Z-1 F100\nG1 X10\nG0 Z5\nM2\n")
    assert res.collisions == []
    assert res.leading_moves_above == 1
    j = lambda y: int(round((y + 2) / 0.1))
    # groove along y=5 from x=5 to 10: ball d=2 tip at z=-1 -> centre line at -1
    assert abs(stock.z[j(5), j(7.5)] - (-1.0)) < 1e-12
    # at 0.5 mm off the centre line: sphere R=1 centred at z=0 -> z = -sqrt(1-0.25)
    assert abs(stock.z[j(5.5), j(7.5)] - (-np.sqrt(0.75))) < 1e-9
    # the straight path from the origin to (5,5) is untouched
    for t in (0.0, 1.0, 2.5, 4.0):
        assert stock.z[j(t), j(t)] == 0.0


def test_first_move_that_changes_z_comes_down_from_above_the_stock():
    # G1 X4 Z-1 as the very first move: it starts above the stock top (0) + 1 mm at its start
    # xy, i.e. the tip runs from (0, 0, 1) to (4, 0, -1): slope m = 1/2, tip z = 0 at x = 2.
    stock, res = _run("G1 X4 Z-1 F100\nM2\n")
    j = lambda v: int(round((v + 2) / 0.1))
    assert res.leading_moves_above == 0
    assert res.collisions == []
    assert abs(stock.z[j(0), j(4)] - (-1.0)) < 1e-12
    # on a ramp of slope m a ball of radius R leaves the tip line lowered by
    # R (sqrt(1 + m^2) - 1) away from the ends
    m, R = 0.5, 1.0
    assert abs(stock.z[j(0), j(2)] - (0.0 - R * (np.sqrt(1 + m * m) - 1))) < 1e-9
    # near the start the tool is above the stock: untouched
    assert stock.z[j(0), j(0)] == 0.0


def test_program_that_never_moves_z_is_swept_as_programmed():
    # stock top at z = 1: the move at the start height Z0 cuts a 1 mm groove from x = 0 to 4
    stock, res = _run("G1 X4 F100\nM2\n", top=1.0)
    j = lambda v: int(round((v + 2) / 0.1))
    assert res.leading_moves_above == 0
    assert stock.z[j(0), j(0)] == 0.0 and stock.z[j(0), j(4)] == 0.0
    assert stock.z[j(0), j(6)] == 1.0
