"""cam.output: files a planned path is written to — G-code for LinuxCNC/Fanuc-style 3-axis
controls (``gcode_writer``) and DXF with the CC and CL polylines (``dxf_writer``).

May import: ``cam.plan`` (the path and cutter descriptions), ``cam.fileio`` (atomic writes),
``cam.errors``; ezdxf lazily. Not ``sim`` or ``kernels``.
"""
