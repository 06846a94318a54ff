"""cam.plan: finishing tool paths on a design.

- ``planner``: :func:`plan`, the entry point (options, checks, the strategy, the warnings);
- ``toolpath``: the result (``ToolPath``, ``PlanPass``) and its statistics (table 5-2's rows);
- ``zigzag`` and ``isoparametric``: the two strategies;
- ``forward``: one pass at the chord tolerance (the adaptive forward step);
- ``sidestep``: the side step from a scallop height (the cross-section envelope and search);
- ``walls``: steep walls facing along the passes (the wall-cusp cap, the exact wall excess);
- ``boundary``: the footprint's edge (floors, contacts completed from the edge);
- ``cutter_location``: the exact drop-cutter and CC->CL offsets;
- ``scallop_formulas``: the closed-form scallop and step formulas; ``thesis_table``: table 5-2.

May import: ``cam.design``, ``cam.tools``, ``cam.moves``, ``cam.swept``, ``cam.errors``. Not
``cam.output`` (writers take a planned path, not the other way round) or ``sim``.
"""
