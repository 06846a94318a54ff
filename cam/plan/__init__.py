"""cam.plan: finishing tool paths on a design — the planner (zig-zag and isoparametric
strategies, side and forward steps, boundary and wall handling: ``planner``), the exact
drop-cutter / CC->CL offsets (``cutter_location``), the scallop and step formulas
(``scallop_formulas``) and the thesis's table 5-2 (``thesis_table``).

May import: ``cam.design``, ``cam.tools``, ``cam.moves``, ``cam.errors``. Not ``cam.output``
(writers take a planned path, not the other way round), ``sim`` or ``kernels``.
"""
