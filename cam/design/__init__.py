"""cam.design: the part to be made — Bezier patches and their derivatives (``bezier``),
normals and curvature (``differential``), exact height/normal queries over xy
(``heightfield``), the design JSON reader/writer (``design_io``) and the thesis's die
profiles and surfaces of revolution (``profiles``).

May import: ``cam.errors``, ``cam.fileio`` and the rest of ``cam.design``; NumPy/SciPy and,
lazily, open3d. Not ``cam.plan``, ``cam.output``, ``sim`` or ``kernels``.
"""
