"""dexelmill.sim: the simulation side — run a G-code program through stock and judge the result.

The Python API, for scripts and notebooks (each returns a dataclass; see :mod:`sim.api`):

* ``sim.load_design(path)`` -> ``Design``
* ``sim.plan(design, tool, tolerance, scallop, ...)`` -> ``PlanResult``
* ``sim.simulate(program, tool, design=..., ...)`` -> ``SimulationResult``
* ``sim.check(program, design, tool, max_scallop=..., ...)`` -> ``CheckResult``

``import sim`` is cheap: taichi, open3d and matplotlib are imported when a function runs.

Rooms:

* ``sim.api``: the four functions above and their result types.
* ``sim.gcode``: the RS274NGC interpreter (lexer, scan, interpreter) and its public face,
  ``parse_file`` / ``parse_string`` / ``linearize``.
* ``sim.simulation``: the simulation driver (moves + cutters + stock -> height map, through
  ``kernels.sweep``); ``sim.stock``: the dexel stock (height field) and its files.
* ``sim.analysis``: deviation (vertical and normal), gouges, scallop heights.
* ``sim.output``: report.json, map images, meshes, render.png (shaded relief).
* ``sim.pipeline``: the whole job (parse, simulate, analyse, write) behind ``simulate``/``check``.
* ``sim.cli``: the ``dexelmill`` command line, one module per command.
* ``sim.testing``: limits for users' own pytest suites; ``sim.progress``: the progress bar.

Layering: ``kernels`` <- ``cam`` <- ``sim``. ``sim`` may import ``cam`` and ``kernels``; neither
imports ``sim``, and nothing here imports taichi (``tests/test_layering.py``).
"""

from sim.api import (CheckResult, PlanResult, SimulationResult, check, load_design, plan,
                     simulate)

__all__ = ["simulate", "check", "load_design", "plan", "SimulationResult", "CheckResult",
           "PlanResult"]
