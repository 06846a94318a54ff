"""``heightmap.zarr``: the height map of a tiled job, a Zarr v3 group.

Arrays ``z`` (ny, nx; the stock top in mm, float64 or float32) and ``move`` (ny, nx; int32
provenance, -1 where nothing cut), both chunked by tile and compressed (Blosc lz4 with byte
shuffle); attrs ``x0``, ``y0``, ``dx`` (mm), ``bottom`` (mm; -inf: none), ``tile`` [ty, tx],
``job`` (fingerprint of the inputs, for ``--resume``), ``complete`` (True once every tile is
in).  ``preview/z`` holds the map downsampled by attr ``preview_step`` (every step-th node;
absent when the step is 1: the map is then its own preview), from which images and meshes
are drawn.

Tile commits: the task that computes tile (a, b) writes its chunks, then its marker
``tiles_done/a_b.json`` (the tile's small results; beside it ``a_b.npy``, its part of the
preview) by writing a temporary file and renaming it,
so a marker exists only for a tile whose chunks are whole.  ``done_tiles`` lists them.

Paths are local paths or fsspec URLs (a shared or object-store path that every worker sees).
"""
from __future__ import annotations

import json
import math
import os
import uuid

import numpy as np

DONE = "tiles_done"


def _fs(url):
    import fsspec
    return fsspec.core.url_to_fs(str(url))


def _codecs():
    from zarr.codecs import BloscCodec
    # lz4 with byte shuffle: as small as zstd level 3 on height maps (9:1) and 4x faster to
    # write (docs/performance.md)
    return [BloscCodec(cname="lz4", clevel=5, shuffle="shuffle")]


def create(url, grid, dtype, job: str, bottom=-math.inf, initial_from=None):
    """A new, empty heightmap.zarr for ``grid`` (a :class:`sim.tiles.TileGrid`); an existing
    one at ``url`` is removed first.  ``initial_from``: also an ``initial`` array (the heights
    before the program, same chunks) to be filled by the caller."""
    import zarr
    fs, path = _fs(url)
    if fs.exists(path):
        fs.rm(path, recursive=True)
    _OPEN.pop(str(url), None)
    g = zarr.open_group(str(url), mode="w", zarr_format=3)
    shape, chunks = (grid.ny, grid.nx), (grid.ty, grid.tx)
    g.create_array("z", shape=shape, chunks=chunks, dtype=np.dtype(dtype),
                   compressors=_codecs(), fill_value=np.nan)
    g.create_array("move", shape=shape, chunks=chunks, dtype=np.int32, compressors=_codecs(),
                   fill_value=-1)
    if initial_from is not None:
        g.create_array("initial", shape=shape, chunks=chunks, dtype=np.dtype(dtype),
                       compressors=_codecs(), fill_value=np.nan)
    g.attrs.update({"x0": grid.x0, "y0": grid.y0, "dx": grid.dx,
                    "bottom": bottom if math.isfinite(bottom) else None,
                    "tile": [grid.ty, grid.tx], "job": job, "complete": False})
    fs.makedirs(f"{path}/{DONE}", exist_ok=True)
    return g


def open_group(url, mode="r"):
    import zarr
    try:
        return zarr.open_group(str(url), mode=mode)
    except (FileNotFoundError, ValueError, KeyError) as exc:
        from cam.errors import InputError
        raise InputError(f"cannot open height map: {exc}", str(url)) from None


def job_of(url):
    """The job fingerprint of an existing store, or None (no store)."""
    fs, path = _fs(url)
    if not fs.exists(f"{path}/zarr.json"):
        return None
    try:
        return open_group(url).attrs.get("job")
    except Exception:  # noqa: BLE001 - an unreadable store is no store to resume
        return None


_OPEN: dict = {}


def write_tile(url, grid, a, b, z, move, info: dict, preview=None) -> None:
    """Write tile (a, b)'s chunks (and its part of the preview, ``tiles_done/a_b.npy``), then
    commit its marker atomically."""
    g = _OPEN.get(str(url))
    if g is None:      # opened once per process (a worker writes many tiles)
        g = _OPEN[str(url)] = open_group(url, mode="r+")
    j0, j1, i0, i1 = grid.bounds(a, b)
    g["z"][j0:j1, i0:i1] = z
    g["move"][j0:j1, i0:i1] = move
    fs, path = _fs(url)
    if preview is not None:
        import io
        buf = io.BytesIO()
        np.save(buf, np.ascontiguousarray(preview))
        fs.pipe_file(f"{path}/{DONE}/{a}_{b}.npy", buf.getvalue())
    tmp = f"{path}/{DONE}/.{a}_{b}.{uuid.uuid4().hex}.tmp"
    with fs.open(tmp, "w") as fh:
        json.dump(info, fh)
    fs.mv(tmp, f"{path}/{DONE}/{a}_{b}.json")


def done_tiles(url) -> dict:
    """{(a, b): the marker's info} for the committed tiles."""
    fs, path = _fs(url)
    out = {}
    try:
        names = fs.ls(f"{path}/{DONE}", detail=False)
    except FileNotFoundError:
        return out
    for n in names:
        base = os.path.basename(n)
        if base.endswith(".json") and not base.startswith("."):
            a, b = base[:-5].split("_")
            with fs.open(n, "r") as fh:
                out[(int(a), int(b))] = json.load(fh)
    return out


def read_preview(url, a, b):
    """Tile (a, b)'s part of the preview (written by :func:`write_tile`)."""
    import io
    fs, path = _fs(url)
    return np.load(io.BytesIO(fs.cat_file(f"{path}/{DONE}/{a}_{b}.npy")))


def read_window(url, name, j0, j1, i0, i1):
    return np.asarray(open_group(url)[name][j0:j1, i0:i1])


def finish(url, preview, step) -> None:
    """Store the downsampled preview (when it is not the map itself) and mark the store
    complete."""
    g = open_group(url, mode="r+")
    g.attrs["preview_step"] = int(step)
    if step <= 1:
        g.attrs["complete"] = True
        return
    pg = g.require_group("preview")
    a = pg.create_array("z", shape=preview.shape, chunks=preview.shape, dtype=preview.dtype,
                        compressors=_codecs(), overwrite=True)
    a[...] = preview
    a.attrs["step"] = int(step)
    g.attrs["complete"] = True


def is_zarr(path) -> bool:
    p = str(path).rstrip("/")
    return p.endswith(".zarr") or os.path.isdir(p) and os.path.exists(os.path.join(p, "zarr.json"))


def load_heightmap(url):
    """(x0, y0, dx, bottom, z array, move array) of a heightmap.zarr, arrays lazy (zarr)."""
    g = open_group(url)
    if g.attrs.get("complete") is False:
        from cam.errors import InputError
        raise InputError("height map is incomplete (its run was interrupted: finish it with "
                         "--resume)", str(url))
    try:
        at = g.attrs
        bottom = at.get("bottom")
        return (float(at["x0"]), float(at["y0"]), float(at["dx"]),
                -math.inf if bottom is None else float(bottom), g["z"],
                g["move"] if "move" in g else None)
    except KeyError as exc:
        from cam.errors import InputError
        raise InputError(f"not a dexelmill height map (missing {exc})", str(url)) from None


__all__ = ["create", "open_group", "job_of", "write_tile", "done_tiles", "read_window",
           "finish", "is_zarr", "load_heightmap", "read_preview"]
