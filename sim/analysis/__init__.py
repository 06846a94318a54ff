"""sim.analysis: the machined height map against the design — deviation maps and statistics,
vertical and along the design normal, and gouges (``deviation``); scallop heights between
passes from the moves' exact envelopes (``scallop``).

May import: ``cam`` (design height fields, cutter profiles), ``kernels`` (reduction kernels,
NumPy references) and ``sim.analysis`` itself. Not ``sim.output``, ``sim.cli`` or
``sim.pipeline``; no taichi (the kernels wrap it).
"""
