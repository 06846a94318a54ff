"""3-D offscreen render of the machined surface coloured by deviation (open3d).

open3d's ``OffscreenRenderer`` runs headless through software Vulkan (llvmpipe) when
``libvulkan1 mesa-vulkan-drivers`` are installed.  Rendering runs in a child process
(``python -m sim.render``) so that a crash in the graphics stack (a segfault cannot be caught)
or a second renderer in one process cannot take the caller down; on any failure a warning is
issued and ``render_surface`` returns False.
"""
from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import warnings

import numpy as np


def render_surface(path, z, x0, y0, dx, deviation=None, width: int = 1024, height: int = 768,
                   max_vertices: int = 400_000, timeout_s: float = 120.0,
                   z_exaggeration: float = 1.0) -> bool:
    """Render the height map (colours from ``deviation``, mm) to PNG ``path``; True on success."""
    from sim.meshout import _pick, deviation_colors, grid_mesh

    verts, faces, (jr, ic) = grid_mesh(z, x0, y0, dx, max_vertices)
    verts[:, 2] *= z_exaggeration
    if deviation is not None:
        cols = deviation_colors(_pick(deviation, jr, ic).ravel())[:, :3]
    else:
        cols = np.full((len(verts), 3), 180, np.uint8)
    fd, tmp = tempfile.mkstemp(suffix=".npz", prefix="dexelmill_render_")
    os.close(fd)
    try:
        np.savez(tmp, verts=verts, faces=faces.astype(np.int32), cols=cols,
                 size=np.array([width, height]))
        from sim.output import atomic_path
        with atomic_path(path) as out:
            try:
                proc = subprocess.run([sys.executable, "-m", "sim.render", tmp, str(out)],
                                      capture_output=True, text=True, timeout=timeout_s)
            except subprocess.TimeoutExpired:
                raise RuntimeError(f"renderer timed out after {timeout_s:.0f} s")
            if proc.returncode != 0 or not os.path.getsize(out):
                tail = (proc.stderr or proc.stdout or "").strip().splitlines()[-1:] or ["?"]
                raise RuntimeError(f"renderer exit {proc.returncode}: {tail[0]}")
        return True
    except Exception as exc:  # noqa: BLE001 - graceful fallback is the contract
        warnings.warn(f"3-D render skipped ({exc})", RuntimeWarning, stacklevel=2)
        return False
    finally:
        try:
            os.unlink(tmp)
        except OSError:
            pass


def _child(npz: str, out: str) -> int:
    import open3d as o3d

    d = np.load(npz)
    verts, faces, cols = d["verts"], d["faces"], d["cols"]
    width, height = (int(v) for v in d["size"])
    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(verts.astype(np.float64)),
                                     o3d.utility.Vector3iVector(faces.astype(np.int32)))
    mesh.vertex_colors = o3d.utility.Vector3dVector(cols.astype(np.float64) / 255.0)
    mesh.compute_vertex_normals()
    r = o3d.visualization.rendering.OffscreenRenderer(width, height)
    r.scene.set_background([1.0, 1.0, 1.0, 1.0])
    mat = o3d.visualization.rendering.MaterialRecord()
    mat.shader = "defaultLit"
    r.scene.add_geometry("surface", mesh, mat)
    lo, hi = verts.min(0), verts.max(0)
    c = (lo + hi) / 2
    ext = float(np.linalg.norm(hi - lo))
    eye = c + np.array([-0.55, -0.85, 0.75]) * ext
    r.setup_camera(40.0, c.tolist(), eye.tolist(), [0.0, 0.0, 1.0])
    img = r.render_to_image()
    o3d.io.write_image(out, img)
    return 0


if __name__ == "__main__":
    sys.exit(_child(sys.argv[1], sys.argv[2]))
