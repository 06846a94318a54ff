"""LinuxCNC's computed parameters: the read-only named ones (``#<_x>``, ``#<_feed>``,
``#<_current_tool>``, ``#<_value>``...) and the numbered ones that mirror machine state
(``#5220`` coordinate system, ``#5221``.. G54..G59.3 origins, ``#5211``.. G92, ``#5161``/
``#5181`` G28/G30 homes, ``#5400`` tool, ``#5420``..``#5428`` current position), all in
program units as LinuxCNC reports them; and the scoping of named parameters (``#<name>``
local to the call frame, ``#<_name>`` global).
"""
from __future__ import annotations

from sim.gcode.lexer import BlockError

READ_ONLY = {
    "_vmajor", "_vminor", "_metric_machine", "_line", "_motion_mode", "_plane", "_ccomp",
    "_metric", "_imperial", "_absolute", "_incremental", "_inverse_time", "_units_per_minute",
    "_units_per_rev", "_coord_system", "_tool_offset", "_retract_r_plane", "_retract_old_z",
    "_spindle_rpm_mode", "_spindle_css_mode", "_ijk_absolute_mode", "_lathe_diameter_mode",
    "_lathe_radius_mode", "_spindle_on", "_spindle_cw", "_mist", "_flood", "_speed_override",
    "_feed_override", "_adaptive_feed", "_feed_hold", "_feed", "_rpm", "_current_tool",
    "_current_pocket", "_selected_pocket", "_selected_tool", "_x", "_y", "_z", "_a", "_b", "_c",
    "_u", "_v", "_w", "_abs_x", "_abs_y", "_abs_z", "_abs_a", "_abs_b", "_abs_c", "_value",
    "_value_returned", "_task", "_call_level", "_remap_level"}


class SystemParams:
    """Parameter lookups bound to one interpreter (``interp``: its state is read live)."""

    def __init__(self, interp):
        self.it = interp

    # ---- named
    def lookup(self, name: str):
        """Value of ``#<name>`` or None if it does not exist."""
        it = self.it
        if name[0] != "_":
            return it.flow.frames[-1].named.get(name)
        v = it.named.get(name)
        if v is not None:
            return v
        if name not in READ_ONLY:
            return None
        return self._system(name)

    def assign(self, name: str, value: float):
        it = self.it
        if name[0] != "_":
            it.flow.frames[-1].named[name] = value
            return
        if name in READ_ONLY:
            raise BlockError(f"cannot assign to read-only parameter #<{name}>", 0)
        it.named[name] = value

    def _system(self, name: str) -> float:
        it = self.it
        s = it.scale
        if name in ("_x", "_y", "_z"):
            return it.cur["xyz".index(name[1])]
        if name in ("_abs_x", "_abs_y", "_abs_z"):
            a = "xyz".index(name[5])
            return it.cur[a] + it.origin[a] / s
        if name in ("_a", "_b", "_c", "_u", "_v", "_w", "_abs_a", "_abs_b", "_abs_c"):
            return 0.0
        f = it.flow
        table = {
            "_vmajor": 2.9, "_vminor": 0.0, "_metric_machine": 1.0,
            "_line": float(it.lineno),
            "_motion_mode": float(800 if it.motion is None else it.motion),
            "_plane": float(it.plane * 10),
            "_ccomp": float(getattr(it, "comp_code", 400)),
            "_metric": float(s == 1.0), "_imperial": float(s != 1.0),
            "_absolute": float(it.absolute), "_incremental": float(not it.absolute),
            "_inverse_time": float(it.inverse_time),
            "_units_per_minute": float(not it.inverse_time), "_units_per_rev": 0.0,
            "_coord_system": float(530 + 10 * (it.cs + 1) if it.cs < 6 else 585 + it.cs),
            "_tool_offset": 0.0,
            "_retract_r_plane": float(it.retract_r), "_retract_old_z": float(not it.retract_r),
            "_spindle_rpm_mode": 1.0, "_spindle_css_mode": 0.0,
            "_ijk_absolute_mode": float(it.ijk_absolute),
            "_lathe_diameter_mode": 0.0, "_lathe_radius_mode": 1.0,
            "_spindle_on": float(it.spindle_dir != 0), "_spindle_cw": float(it.spindle_dir == 1),
            "_mist": float(it.mist), "_flood": float(it.flood),
            "_speed_override": 1.0, "_feed_override": 1.0, "_adaptive_feed": 0.0,
            "_feed_hold": 0.0, "_feed": float(it.feed), "_rpm": abs(float(it.spindle)),
            "_current_tool": float(max(it.tool, 0)), "_current_pocket": float(max(it.tool, 0)),
            "_selected_pocket": float(it.selected) if it.selected else -1.0,
            "_selected_tool": float(it.selected if it.selected_set else -1),
            "_value": float(f.return_value), "_value_returned": float(f.value_returned),
            "_task": 0.0, "_call_level": float(f.level), "_remap_level": 0.0,
        }
        return table[name]

    # ---- numbered
    def numbered(self, key: int):
        """Value of a numbered parameter that mirrors machine state, else None."""
        if key < 5161 or key > 5428:
            return None
        it = self.it
        s = it.scale
        if 5420 <= key <= 5428:
            return it.cur[key - 5420] if key <= 5422 else 0.0
        if key == 5400:
            return float(max(it.tool, 0))
        if 5401 <= key <= 5409:
            return it.tlo[key - 5401] / s if key <= 5403 else 0.0
        if key == 5220:
            return float(it.cs + 1)
        if 5221 <= key <= 5389:
            k, a = divmod(key - 5221, 20)
            if a < 3:
                return it.coord[k][a] / s
            return None
        if 5211 <= key <= 5213:
            return it.g92[key - 5211] / s
        if 5161 <= key <= 5163:
            return it.home[280][key - 5161] / s
        if 5181 <= key <= 5183:
            return it.home[300][key - 5181] / s
        return None
