"""Cutter radius compensation (G41/G42/G41.1/G42.1/G40) as LinuxCNC 2.9's interpreter does it.

LinuxCNC compensates in the interpreter (``interp_convert.cc`` convert_straight_comp1/2,
convert_arc_comp1/2, ``interp_queue.cc``): the tool path is the programmed path offset by the
tool radius to the left (G41) or right (G42) of the direction of travel, in the active plane
(G17 XY or G18 XZ). Each compensated move waits in a queue until the next one tells how the two
meet:

* the entry move (first move after G41/G42) goes from the current point to the point one
  radius beside the programmed end, perpendicular to the line from the current point (a line),
  or along an arc tangent to the cutter (an arc);
* a convex corner gets an arc of the tool radius around the programmed corner (for G0 a
  straight traverse instead);
* a concave corner trims the waiting move back to where the two offset paths meet (line/line,
  line/arc, arc/line, arc/arc), and fails with LinuxCNC's gouging errors where they do not;
* G40 (or M2/M30) flushes the queue; the next move starts at the programmed point (the move
  after G40 must be straight).

Coordinates here are plane coordinates (first, second, normal axis of the plane, LinuxCNC's
comp_get_current order: XY -> (x, y, z), XZ -> (z, x, y)) in program units. Queued moves are
handed to the interpreter's ``emit_queued`` with the line they came from.
"""
from __future__ import annotations

import math

from cam.moves import CCW, CW, LINEAR, RAPID
from sim.gcode.lexer import BlockError

LEFT, RIGHT = 1, 2
TOLERANCE_CONCAVE_CORNER = 0.05     # radians (interp_internal.hh)
TOLERANCE_EQUAL = 0.0001
PI = math.pi
HALF_PI = math.pi / 2


def tool_inside_arc(side, turn):
    return (side == LEFT and turn > 0) or (side == RIGHT and turn < 0)


def find_turn(x1, y1, cx, cy, turn, x2, y2):
    """LinuxCNC find_turn: signed sweep (radians, CCW positive) of an arc."""
    if turn == 0:
        return 0.0
    alpha = math.atan2(y1 - cy, x1 - cx)
    beta = math.atan2(y2 - cy, x2 - cx)
    if turn > 0:
        if beta <= alpha:
            beta += 2 * PI
        return (beta - alpha) + (turn - 1) * 2 * PI
    if alpha <= beta:
        alpha += 2 * PI
    return (beta - alpha) + (turn + 1) * 2 * PI


class Queued:
    """One waiting canonical move (LinuxCNC queued_canon), plane coordinates."""
    __slots__ = ("kind", "line", "end", "dx", "dy", "center", "turn", "original", "feed")

    def __init__(self, kind, line, end, feed, dx=0.0, dy=0.0, center=None, turn=0,
                 original=0.0):
        self.kind = kind              # RAPID, LINEAR or "arc"
        self.line = line
        self.end = list(end)          # (first, second, normal)
        self.dx, self.dy = dx, dy     # direction of the original motion (lines)
        self.center = center          # (c1, c2) for arcs
        self.turn = turn              # LinuxCNC turn: +n CCW, -n CW
        self.original = original      # sweep before any trimming (0: never checked)
        self.feed = feed              # mm/min


class CutterComp:
    def __init__(self, interp):
        self.it = interp
        self.side = 0
        self.radius = 0.0
        self.firstmove = True
        self.program = [0.0, 0.0, 0.0]    # programmed point, interpreter XYZ, program units
        self.queue = []
        self.endpoint = [0.0, 0.0]
        self.endpoint_valid = False
        self.arc_not_allowed = False

    # ------------------------------------------------------------------ state
    @property
    def active(self):
        """Moves are compensated (LinuxCNC: side set and radius > 0)."""
        return bool(self.side) and self.radius > 0.0

    @property
    def middle(self):
        return bool(self.side) and not self.firstmove

    def _axes(self):
        from sim.gcode.interp import PLANES
        return PLANES[self.it.plane][:3]

    def current(self):
        a, b, n = self._axes()
        c = self.it.cur
        return c[a], c[b], c[n]

    def set_current(self, u, v, w):
        a, b, n = self._axes()
        c = list(self.it.cur)
        c[a], c[b], c[n] = u, v, w
        self.it.cur = c

    def programmed(self):
        a, b, n = self._axes()
        p = self.program
        return p[a], p[b], p[n]

    def set_programmed(self, u, v, w):
        a, b, n = self._axes()
        p = list(self.program)
        p[a], p[b], p[n] = u, v, w
        self.program = p

    def set_endpoint(self, x, y):
        self.endpoint = [x, y]
        self.endpoint_valid = True

    # ------------------------------------------------------------------ G40/G41/G42
    def turn_on(self, code, words, pos, diameter_of):
        """G41/G42 (D = tool number, default the tool in the spindle) or G41.1/G42.1
        (D = diameter). ``diameter_of(tool or None)`` gives a tool-table diameter (mm)."""
        it = self.it
        name = f"G{code // 10}" + (".1" if code % 10 else "")
        if it.plane not in (17, 18):
            raise BlockError("cutter radius compensation allowed only in XY, XZ planes", pos)
        if self.side:
            raise BlockError("cannot turn cutter radius comp on when on", pos)
        side = LEFT if code in (410, 411) else RIGHT
        if code in (411, 421):
            if "D" not in words:
                raise BlockError(f"{name} with no D word", pos)
            radius = words["D"][0] / 2.0
            if "L" in words and it.plane != 18:
                raise BlockError(f"{name} with L word, but plane is not G18", words["L"][1])
        else:
            tool = None
            if "D" in words:
                d, dpos = words["D"]
                t = int(d + 0.5)
                if abs(t - d) >= 0.0001:
                    raise BlockError(f"{name} requires D word to be a whole number", dpos)
                if t < 0:
                    raise BlockError("negative D word tool radius index used", dpos)
                tool = t
            radius = diameter_of(tool, pos) / it.scale / 2.0
        if radius < 0.0:                 # LinuxCNC: negative radius switches the side
            radius = -radius
            side = LEFT if side == RIGHT else RIGHT
        self.radius = radius
        self.side = side

    def turn_off(self, pos):
        """G40: flush the waiting move; the current point becomes the programmed one."""
        if self.side and self.radius > 0.0 and not self.firstmove:
            cx, cy, _ = self.current()
            self.move_endpoint_and_flush(cx, cy, pos)
            self.dequeue()
            self.it.cur = list(self.program)
            self.arc_not_allowed = True
        self.side = 0
        self.firstmove = True

    def program_end(self, pos):
        """M2/M30 (LinuxCNC convert_stop): flush, then compensation is off."""
        cx, cy, _ = self.current()
        self.move_endpoint_and_flush(cx, cy, pos)
        self.dequeue()
        self.side = 0
        self.firstmove = True

    def scale(self, k):
        """G20/G21 with compensation on (LinuxCNC qc_scale, including its scaling of the
        endpoint once per queued entry)."""
        for q in self.queue:
            self.endpoint = [self.endpoint[0] * k, self.endpoint[1] * k]
            q.end = [v * k for v in q.end]
            if q.center is not None:
                q.center = (q.center[0] * k, q.center[1] * k)
        self.program = [v * k for v in self.program]
        self.radius *= k

    # ------------------------------------------------------------------ queue
    def enqueue(self, q):
        self.queue.append(q)

    def dequeue(self):
        self.endpoint_valid = False
        it = self.it
        for q in self.queue:
            if q.kind == "arc":
                it.emit_queued(CCW if q.turn > 0 else CW, q.end, q.center, abs(q.turn) - 1,
                               q.feed, q.line)
            else:
                it.emit_queued(q.kind, q.end, None, 0, q.feed, q.line)
        self.queue = []

    def move_endpoint_and_flush(self, x, y, pos):
        if not self.queue:
            return
        mm = self.it.scale == 1.0
        for q in self.queue:
            if q.kind == "arc":
                c1, c2 = q.center
                r1 = math.hypot(q.end[0] - c1, q.end[1] - c2)
                l1 = q.original
                r2 = math.hypot(x - c1, y - c2)
                l2 = find_turn(self.endpoint[0], self.endpoint[1], c1, c2, q.turn, x, y)
                if abs(r1 - r2) > .01:
                    raise BlockError("BUG: cutter compensation has generated an invalid arc "
                                     f"with mismatched radii r1 {r1:f} r2 {r2:f}", pos)
                if (l1 != 0.0 and self.endpoint_valid
                        and abs(l2) > abs(l1) + (.0254 if mm else .001)):
                    raise BlockError("arc move in concave corner cannot be reached by the tool "
                                     "without gouging", pos)
                q.end[0], q.end[1] = x, y
            else:
                dot = q.dx * (x - self.endpoint[0]) + q.dy * (y - self.endpoint[1])
                if self.endpoint_valid and dot < 0:
                    what = "straight traverse" if q.kind == RAPID else "straight feed"
                    raise BlockError(f"{what} in concave corner cannot be reached by the tool "
                                     "without gouging", pos)
                q.end[0], q.end[1] = x, y
        self.dequeue()
        self.set_endpoint(x, y)

    # ------------------------------------------------------------------ straight moves
    def straight(self, kind, target, feed, line, pos):
        """A G0/G1 to ``target`` (interpreter XYZ) with compensation active."""
        self.arc_not_allowed = False
        a, b, n = self._axes()
        px, py, pz = target[a], target[b], target[n]
        if self.firstmove:
            self._straight1(kind, px, py, pz, feed, line, pos)
        else:
            self._straight2(kind, px, py, pz, feed, line, pos)

    def _straight1(self, kind, px, py, pz, feed, line, pos):
        radius = self.radius
        cx, cy, cz = self.current()
        if math.hypot(px - cx, py - cy) <= radius:
            raise BlockError("length of cutter compensation entry move is not greater than "
                             "the tool radius", pos)
        alpha = math.atan2(py - cy, px - cx) + (HALF_PI if self.side == LEFT else -HALF_PI)
        ex = px + radius * math.cos(alpha)
        ey = py + radius * math.sin(alpha)
        self.set_endpoint(cx, cy)
        self.enqueue(Queued(kind, line, (ex, ey, pz), feed, math.cos(alpha), math.sin(alpha)))
        self.firstmove = False
        self.set_current(ex, ey, pz)
        self.set_programmed(px, py, pz)

    def _straight2(self, kind, px, py, pz, feed, line, pos):
        small = TOLERANCE_CONCAVE_CORNER
        cx, cy, cz = self.current()
        end_x, end_y = cx, cy
        opx, opy, opz = self.programmed()
        if py == opy and px == opx:                 # no XY motion
            self.enqueue(Queued(kind, line, (cx, cy, pz), feed, px - opx, py - opy))
        else:
            side = self.side
            radius = self.radius
            theta = math.atan2(cy - opy, cx - opx)
            alpha = math.atan2(py - opy, px - opx)
            if side == LEFT:
                if theta < alpha:
                    theta += 2 * PI
                beta = (theta - alpha) - HALF_PI
                gamma = HALF_PI
            else:
                if alpha < theta:
                    alpha += 2 * PI
                beta = (alpha - theta) - HALF_PI
                gamma = -HALF_PI
            end_x = px + radius * math.cos(alpha + gamma)
            end_y = py + radius * math.sin(alpha + gamma)
            mid_x = opx + radius * math.cos(alpha + gamma)
            mid_y = opy + radius * math.sin(alpha + gamma)
            front = self.queue[0] if self.queue else None
            if beta < -small or beta > PI + small:
                concave = True
            elif (beta > PI - small and front is not None and front.kind == "arc"
                  and ((side == RIGHT and front.turn > 0) or (side == LEFT and front.turn < 0))):
                concave = True                      # the "h" shape: stay above and beside
            else:
                concave = False
            if not concave and beta > small:        # convex corner: an arc around it
                self.move_endpoint_and_flush(cx, cy, pos)
                if kind == LINEAR:
                    self.enqueue(Queued("arc", line, (mid_x, mid_y, cz), feed, center=(opx, opy),
                                        turn=-1 if side == LEFT else 1))
                else:
                    self.enqueue(Queued(RAPID, line, (mid_x, mid_y, cz), feed))
                self.dequeue()
                self.set_endpoint(mid_x, mid_y)
            elif concave:
                if front is None or front.kind != "arc":        # line -> line
                    halfcorner = (beta + PI) / 2.0
                    if halfcorner == 0.0:
                        raise BlockError("zero degree inside corner is invalid for cutter "
                                         "compensation", pos)
                    retreat = radius / math.tan(halfcorner)
                    mid_x = cx + retreat * math.cos(theta + gamma)
                    mid_y = cy + retreat * math.sin(theta + gamma)
                    self.move_endpoint_and_flush(mid_x, mid_y, pos)
                else:                                           # arc -> line
                    c1, c2 = front.center
                    oldrad = math.hypot(c2 - front.end[1], c1 - front.end[0])
                    base_dir = math.atan2(py - opy, px - opx)
                    th = base_dir + HALF_PI if front.turn > 0 else base_dir - HALF_PI
                    phi = math.atan2(c2 - opy, c1 - opx)
                    inside = tool_inside_arc(side, front.turn)
                    oldrad_uncomp = oldrad + radius if inside else oldrad - radius
                    d = oldrad_uncomp * math.cos(th - phi)
                    msg = ("arc to straight motion makes a corner the compensated tool can't "
                           "fit in without gouging")
                    if inside:
                        ratio = (d - radius) / oldrad
                        if ratio > 1.0 or ratio < -1.0:
                            raise BlockError(msg, pos)
                        ang = (-math.acos(ratio) if front.turn > 0 else math.acos(ratio)) + th + PI
                    else:
                        ratio = (d + radius) / oldrad
                        if ratio > 1.0 or ratio < -1.0:
                            raise BlockError(msg, pos)
                        ang = (math.acos(ratio) if front.turn > 0 else -math.acos(ratio)) + th + PI
                    mid_x = c1 + oldrad * math.cos(ang)
                    mid_y = c2 + oldrad * math.sin(ang)
                    self.move_endpoint_and_flush(mid_x, mid_y, pos)
            else:                   # colinear lines or tangent arc -> line
                self.dequeue()
                self.set_endpoint(cx, cy)
            self.enqueue(Queued(kind, line, (end_x, end_y, pz), feed, px - opx, py - opy))
        self.set_current(end_x, end_y, pz)
        self.set_programmed(px, py, pz)

    # ------------------------------------------------------------------ arcs
    def arc(self, mot, words, target, feed, line, pos, arc_center):
        """A G2/G3 to ``target`` (interpreter XYZ) with compensation active.
        ``arc_center(start_xyz, end_xyz)`` is the interpreter's arc_data_ijk/_r: it gives
        the centre (XYZ) and the P turn count for the programmed arc from ``start``."""
        a, b, n = self._axes()
        ex, ey, ez = target[a], target[b], target[n]
        r_format = "R" in words
        inside_move = (self.side == LEFT and mot == 30) or (self.side == RIGHT and mot == 20)
        if self.firstmove:
            self._arc1(mot, words, ex, ey, ez, feed, line, pos, arc_center, r_format, inside_move)
        else:
            self._arc2(mot, words, ex, ey, ez, feed, line, pos, arc_center, r_format, inside_move)

    def _xyz(self, u, v, w):
        a, b, n = self._axes()
        p = [0.0, 0.0, 0.0]
        p[a], p[b], p[n] = u, v, w
        return p

    def _center(self, mot, words, su, sv, sw, eu, ev, ew, pos, arc_center, r_format,
                inside_move):
        radius_msg = "tool radius not less than arc radius with comp"
        if r_format and abs(words["R"][0]) <= self.radius and inside_move:
            raise BlockError(radius_msg, pos)
        a, b, _ = self._axes()
        center, p = arc_center(self._xyz(su, sv, sw), self._xyz(eu, ev, ew))
        c1, c2 = center[a], center[b]
        if not r_format and math.hypot(c1 - su, c2 - sv) <= self.radius and inside_move:
            raise BlockError(radius_msg, pos)
        return c1, c2, (p if mot == 30 else -p)

    def _arc1(self, mot, words, end_x, end_y, end_z, feed, line, pos, arc_center, r_format,
              inside_move):
        side = self.side
        tool_radius = self.radius
        cx, cy, cz = self.current()
        if math.hypot(end_x - cx, end_y - cy) <= tool_radius:
            raise BlockError("radius of cutter compensation entry arc is not greater than the "
                             "tool radius", pos)
        center_x, center_y, turn = self._center(mot, words, cx, cy, cz, end_x, end_y, end_z,
                                                pos, arc_center, r_format, inside_move)
        if tool_inside_arc(side, turn):
            gamma = math.atan2(center_y - end_y, center_x - end_x)
        else:
            gamma = math.atan2(end_y - center_y, end_x - center_x)
        self.firstmove = False
        self.set_programmed(end_x, end_y, end_z)
        end_x += tool_radius * math.cos(gamma)
        end_y += tool_radius * math.sin(gamma)
        b_len = math.hypot(cy - end_y, cx - end_x) / 2.0
        ab_ang = math.atan2(center_y - end_y, center_x - end_x)
        a_ang = math.atan2(cy - end_y, cx - end_x) - ab_ang
        if abs(math.cos(a_ang)) < TOLERANCE_EQUAL:
            raise BlockError("tool radius not less than arc radius with comp", pos)
        c_len = b_len / math.cos(a_ang)
        center_x = end_x + c_len * math.cos(ab_ang)
        center_y = end_y + c_len * math.sin(ab_ang)
        from sim.gcode.interp import SPIRAL_ABS_TOL
        if abs(math.hypot(center_x - end_x, center_y - end_y)
               - math.hypot(center_x - cx, center_y - cy)) > SPIRAL_ABS_TOL[self.it.scale]:
            raise BlockError("bug in tool radius comp", pos)
        self.enqueue(Queued("arc", line, (end_x, end_y, end_z), feed, center=(center_x, center_y),
                            turn=turn,
                            original=find_turn(cx, cy, center_x, center_y, turn, end_x, end_y)))
        self.set_current(end_x, end_y, end_z)

    def _arc2(self, mot, words, end_x, end_y, end_z, feed, line, pos, arc_center, r_format,
              inside_move):
        small = TOLERANCE_CONCAVE_CORNER
        opx, opy, opz = self.programmed()
        cx, cy, cz = self.current()
        centerx, centery, turn = self._center(mot, words, opx, opy, opz, end_x, end_y, end_z,
                                              pos, arc_center, r_format, False)
        side = self.side
        tool_radius = self.radius
        arc_radius = math.hypot(centerx - end_x, centery - end_y)
        theta = math.atan2(cy - opy, cx - opx)
        theta = theta - HALF_PI if side == LEFT else theta + HALF_PI
        delta = math.atan2(centery - opy, centerx - opx)
        alpha = delta - HALF_PI if mot == 30 else delta + HALF_PI
        beta = theta - alpha if side == LEFT else alpha - theta
        if beta > 1.5 * PI:
            beta -= 2 * PI
        elif beta < -HALF_PI:
            beta += 2 * PI
        if inside_move:
            gamma = math.atan2(centery - end_y, centerx - end_x)
            if arc_radius <= tool_radius:
                raise BlockError("tool radius not less than arc radius with comp", pos)
        else:
            gamma = math.atan2(end_y - centery, end_x - centerx)
            delta = delta + PI
        new_end_x = end_x + tool_radius * math.cos(gamma)
        new_end_y = end_y + tool_radius * math.sin(gamma)
        inside = tool_inside_arc(side, turn)
        front = self.queue[0] if self.queue else None
        sweep = find_turn(opx, opy, centerx, centery, turn, end_x, end_y)
        if beta < -small or beta > PI + small or (abs(beta - PI) < small and not inside):
            # concave
            gouge = "arc move in concave corner cannot be reached by the tool without gouging"
            if front is None or front.kind != "arc":        # line -> arc
                c_y = arc_radius * math.sin(beta - HALF_PI)
                if inside:
                    dist_from_center = arc_radius - tool_radius
                    ratio = (c_y + tool_radius) / dist_from_center
                    if ratio > 1.0 or ratio < -1.0:
                        raise BlockError(gouge, pos)
                    ang = theta + math.asin(ratio) if turn > 0 else theta - math.asin(ratio)
                else:
                    dist_from_center = arc_radius + tool_radius
                    ratio = (c_y - tool_radius) / dist_from_center
                    if ratio > 1.0 or ratio < -1.0:
                        raise BlockError(gouge, pos)
                    ang = (theta + PI - math.asin(ratio) if turn > 0
                           else theta + PI + math.asin(ratio))
                midx = centerx + dist_from_center * math.cos(ang)
                midy = centery + dist_from_center * math.sin(ang)
                self.move_endpoint_and_flush(midx, midy, pos)
            else:                                           # arc -> arc
                p1, p2 = front.center
                oldrad = math.hypot(p2 - front.end[1], p1 - front.end[0])
                newrad = arc_radius - tool_radius if inside else arc_radius + tool_radius
                arc_cc = math.hypot(p2 - centery, p1 - centerx)
                if oldrad == 0 or arc_cc == 0:
                    raise BlockError("arc to arc motion is invalid because the arcs have the "
                                     "same center", pos)
                aa = (oldrad ** 2 + arc_cc ** 2 - newrad ** 2) / (2 * oldrad * arc_cc)
                if aa > 1.0 or aa < -1.0:
                    raise BlockError("arc to arc motion makes a corner the compensated tool "
                                     "can't fit in without gouging", pos)
                pullback = math.acos(aa)
                cc_dir = math.atan2(centery - p2, centerx - p1)
                if tool_inside_arc(side, front.turn):
                    direction = cc_dir + pullback if turn > 0 else cc_dir - pullback
                else:
                    direction = cc_dir - pullback if turn > 0 else cc_dir + pullback
                midx = p1 + oldrad * math.cos(direction)
                midy = p2 + oldrad * math.sin(direction)
                self.move_endpoint_and_flush(midx, midy, pos)
            self.enqueue(Queued("arc", line, (new_end_x, new_end_y, end_z), feed,
                                center=(centerx, centery), turn=turn, original=sweep))
        elif beta > small:                                  # convex: two arcs
            midx = opx + tool_radius * math.cos(delta)
            midy = opy + tool_radius * math.sin(delta)
            self.dequeue()
            self.enqueue(Queued("arc", line, (midx, midy, cz), feed, center=(opx, opy),
                                turn=-1 if side == LEFT else 1))
            self.dequeue()
            self.set_endpoint(midx, midy)
            self.enqueue(Queued("arc", line, (new_end_x, new_end_y, end_z), feed,
                                center=(centerx, centery), turn=turn, original=sweep))
        else:                                               # tangent: one arc
            self.dequeue()
            self.set_endpoint(cx, cy)
            self.enqueue(Queued("arc", line, (new_end_x, new_end_y, end_z), feed,
                                center=(centerx, centery), turn=turn, original=sweep))
        self.set_programmed(end_x, end_y, end_z)
        self.set_current(new_end_x, new_end_y, end_z)
