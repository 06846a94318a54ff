"""sim.output: what a simulation writes — ``report.json`` and the deviation/scallop map images
(``report``, whose image worker runs as ``python -m sim.output.report``), the machined surface
as STL/PLY with deviation colours (``mesh``) and render.png, the shaded relief coloured by the
deviation, drawn with numpy and Pillow by the image worker or in a child process of its own
(``render``, ``python -m sim.output.render``).

May import: ``cam.fileio`` (atomic writes), ``sim.analysis`` (map data), ``kernels``
(reductions); matplotlib, Pillow, trimesh and open3d lazily. Not ``sim.cli`` or ``sim.pipeline``.
"""
