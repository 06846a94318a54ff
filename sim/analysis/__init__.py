"""sim.analysis: the machined height map against the design — deviation maps and statistics,
vertical and along the design normal, and gouges (``deviation``); scallop heights between
passes from the moves' exact envelopes (``scallop``); the exact machined surface of every
move at any xy and the thickness of material along the design normal (``surface``); the
largest scallop and deepest gouge settled on it, between nodes and up to the footprint's edge
(``extremes``).

May import: ``cam`` (design height fields, cutter profiles), ``kernels`` (reduction kernels,
NumPy references) and ``sim.analysis`` itself. Not ``sim.output``, ``sim.cli`` or
``sim.pipeline``; no taichi (the kernels wrap it).
"""
