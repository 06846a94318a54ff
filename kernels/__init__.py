"""dexelmill.kernels: Taichi kernels behind a small Python API, with NumPy references.

Nothing outside this package imports taichi.
"""
