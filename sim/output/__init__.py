"""sim.output: what a simulation writes — ``report.json`` and the deviation/scallop map images
(``report``, whose image worker runs as ``python -m sim.output.report``), the machined surface
as STL/PLY with deviation colours (``mesh``) and the 3-D render through open3d in a child
process (``render``, ``python -m sim.output.render``).

May import: ``cam.fileio`` (atomic writes), ``sim.analysis`` (map data), ``kernels``
(reductions); matplotlib, trimesh and open3d lazily. Not ``sim.cli`` or ``sim.pipeline``.
"""
