"""dexelmill.cam: the CAM side — what the part is and how to cut it.

Rooms:

* ``cam.design``: Bezier designs, curvature, height-field queries, design files, die profiles.
* ``cam.plan``: the finishing-path planner, drop-cutter / CC->CL, scallop formulas.
* ``cam.output``: G-code and DXF writers.
* ``cam.tools``: cutter profiles and tool tables, shared by planning and simulation.
* ``cam.moves``: the canonical move record (``MOVE_DTYPE``) and its statistics (path lengths,
  machining time, move counts), shared by the planner and the G-code interpreter.
* ``cam.fileio``: atomic file writes, used by every writer above it.
* ``cam.arrays``: index finding on large boolean maps (``nonzero_2d``), used by the analysis.
* ``cam.errors``: ``InputError``, the one error type the command line turns into exit code 2.

Layering: ``kernels`` <- ``cam`` <- ``sim``. Nothing in ``cam`` imports ``sim`` or taichi;
``tests/test_layering.py`` checks it.
"""
