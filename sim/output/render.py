"""3-D offscreen render of the machined surface coloured by deviation (open3d).

open3d's ``OffscreenRenderer`` runs headless through software Vulkan (llvmpipe) when
``libvulkan1 mesa-vulkan-drivers`` are installed.  Rendering runs in a child process
(``python -m sim.output.render``) so that a crash in the graphics stack (a segfault cannot be caught)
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
                   max_vertices: int = 250_000, timeout_s: float = 120.0,
                   z_exaggeration: float = 1.0) -> bool:
    """Render the height map (colours from ``deviation``, mm) to PNG ``path``; True on success."""
    job = start_render(path, z, x0, y0, dx, deviation=deviation, width=width, height=height,
                       max_vertices=max_vertices, timeout_s=timeout_s,
                       z_exaggeration=z_exaggeration)
    return job.wait()


class RenderJob:
    """A render running in a child process; ``wait()`` -> True on success (warns otherwise)."""

    def __init__(self, path, tmp, proc, out_ctx, out, timeout_s, error=None):
        self.path, self.tmp, self.proc = path, tmp, proc
        self.out_ctx, self.out, self.timeout_s, self.error = out_ctx, out, timeout_s, error

    def wait(self) -> bool:
        try:
            if self.error is not None:
                raise self.error
            try:
                _, err = self.proc.communicate(timeout=self.timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.communicate()
                raise RuntimeError(f"renderer timed out after {self.timeout_s:.0f} s")
            if self.proc.returncode != 0 or not os.path.getsize(self.out):
                tail = (err or "").strip().splitlines()[-1:] or ["?"]
                raise RuntimeError(f"renderer exit {self.proc.returncode}: {tail[0]}")
            self.out_ctx.__exit__(None, None, None)     # rename into place
            return True
        except Exception as exc:  # noqa: BLE001 - graceful fallback is the contract
            if self.out_ctx is not None:
                try:
                    self.out_ctx.__exit__(type(exc), exc, None)
                except Exception:  # noqa: BLE001
                    pass
            warnings.warn(f"3-D render skipped ({exc})", RuntimeWarning, stacklevel=2)
            return False
        finally:
            try:
                os.unlink(self.tmp)
            except OSError:
                pass


def start_render(path, z, x0, y0, dx, deviation=None, width: int = 1024, height: int = 768,
                 max_vertices: int = 250_000, timeout_s: float = 120.0,
                 z_exaggeration: float = 1.0) -> RenderJob:
    """Start the render of :func:`render_surface` in a child process and return at once (the
    child runs on another core while the caller writes its other outputs)."""
    from sim.output.mesh import _pick, deviation_colors, grid_mesh
    from cam.fileio import atomic_path

    verts, faces, (jr, ic) = grid_mesh(z, x0, y0, dx, max_vertices)
    verts[:, 2] *= z_exaggeration
    if deviation is not None:
        cols = deviation_colors(_pick(deviation, jr, ic).ravel())[:, :3]
    else:
        cols = np.full((len(verts), 3), 180, np.uint8)
    fd, tmp = tempfile.mkstemp(suffix=".npz", prefix="dexelmill_render_")
    os.close(fd)
    ctx = None
    try:
        np.savez(tmp, verts=verts, faces=faces.astype(np.int32), cols=cols,
                 size=np.array([width, height]))
        ctx = atomic_path(path)
        out = ctx.__enter__()
        proc = subprocess.Popen([sys.executable, "-m", "sim.output.render", tmp, str(out)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        return RenderJob(path, tmp, proc, ctx, out, timeout_s)
    except Exception as exc:  # noqa: BLE001 - reported by wait()
        return RenderJob(path, tmp, None, ctx, None, timeout_s, error=exc)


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
