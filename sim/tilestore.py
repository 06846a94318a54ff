"""``heightmap.zarr``: the height map of a tiled job, a Zarr v3 group.

Arrays ``z`` (ny, nx; the stock top in mm, float64 or float32) and ``move`` (ny, nx; int32
provenance, -1 where nothing cut), both chunked by tile and compressed (Blosc lz4 with byte
shuffle); attrs ``x0``, ``y0``, ``dx`` (mm), ``bottom`` (mm; -inf: none), ``tile`` [ty, tx],
``job`` (fingerprint of the inputs, for ``--resume``), ``complete`` (True once every tile is
in).  The pyramid: groups ``pyramid/L`` (L = 1, 2, ...) hold arrays ``z`` and ``move`` of every
2^L-th node of the grid, down to the first level of at most ``PREVIEW_NODES`` nodes (none when
the map itself is that small); attr ``multiscales`` describes the levels as OME-NGFF 0.4 does
(datasets ``z``, ``pyramid/1/z``, ... with their scale and translation in mm) and attr
``preview_step`` is the coarsest level's step, from which the render, the mesh and the page's
height maps are drawn.  Each tile writes its own part of every level with its chunks: levels
whose step divides the tile size are chunked by tile (each tile writes whole chunks; no two
tasks share one), the others are assembled by :func:`finish` from the tiles' parts
(``tiles_done/a_b.L.npz``).

Tile commits: the task that computes tile (a, b) writes its chunks, then its marker
``tiles_done/a_b.json`` (the tile's small results) by writing a temporary file and renaming it,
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
PREVIEW_NODES = 4_000_000     # nodes of the pyramid's coarsest level (at most)


def pyramid_levels(ny, nx, preview_nodes=PREVIEW_NODES) -> list:
    """Levels 1, 2, ... (every 2^L-th node) down to the first with at most ``preview_nodes``
    nodes; none when the map has at most that many."""
    out, L = [], 0
    n = ny * nx
    while n > preview_nodes:
        L += 1
        out.append(L)
        n = (-(-ny // (1 << L))) * (-(-nx // (1 << L)))
    return out


def _direct(grid, L) -> bool:
    """Level L chunked by tile: its step divides the tile size."""
    s = 1 << L
    return grid.ty % s == 0 and grid.tx % s == 0


def _multiscales(grid, levels) -> list:
    ds = [{"path": "z", "coordinateTransformations": [
        {"type": "scale", "scale": [grid.dx, grid.dx]},
        {"type": "translation", "translation": [grid.y0, grid.x0]}]}]
    for L in levels:
        ds.append({"path": f"pyramid/{L}/z", "coordinateTransformations": [
            {"type": "scale", "scale": [grid.dx * (1 << L)] * 2},
            {"type": "translation", "translation": [grid.y0, grid.x0]}]})
    return [{"version": "0.4", "name": "heightmap", "type": "every 2^L-th node",
             "axes": [{"name": "y", "type": "space", "unit": "millimeter"},
                      {"name": "x", "type": "space", "unit": "millimeter"}],
             "datasets": ds}]


def _fs(url):
    import fsspec
    return fsspec.core.url_to_fs(str(url))


def _opts(url) -> dict:
    """zarr's storage options for ``url``: a file:// URL's folders are made as needed (zarr's
    fsspec store does not make them); none for plain paths and other URLs."""
    return {"storage_options": {"auto_mkdir": True}} if str(url).startswith("file://") else {}


def _codecs():
    from zarr.codecs import BloscCodec
    # lz4 with byte shuffle: as small as zstd level 3 on height maps (9:1) and 4x faster to
    # write (docs/performance.md)
    return [BloscCodec(cname="lz4", clevel=5, shuffle="shuffle")]


def create(url, grid, dtype, job: str, bottom=-math.inf, initial_from=None, levels=()):
    """A new, empty heightmap.zarr for ``grid`` (a :class:`sim.tiles.TileGrid`); an existing
    one at ``url`` is removed first.  ``initial_from``: also an ``initial`` array (the heights
    before the program, same chunks) to be filled by the caller.  ``levels``: the pyramid's
    (:func:`pyramid_levels`)."""
    import zarr
    fs, path = _fs(url)
    if fs.exists(path):
        fs.rm(path, recursive=True)
    _OPEN.pop(str(url), None)
    g = zarr.open_group(str(url), mode="w", zarr_format=3, **_opts(url))
    shape, chunks = (grid.ny, grid.nx), (grid.ty, grid.tx)
    g.create_array("z", shape=shape, chunks=chunks, dtype=np.dtype(dtype),
                   compressors=_codecs(), fill_value=np.nan)
    g.create_array("move", shape=shape, chunks=chunks, dtype=np.int32, compressors=_codecs(),
                   fill_value=-1)
    if initial_from is not None:
        g.create_array("initial", shape=shape, chunks=chunks, dtype=np.dtype(dtype),
                       compressors=_codecs(), fill_value=np.nan)
    for L in levels:
        st = 1 << L
        shp = (-(-grid.ny // st), -(-grid.nx // st))
        ch = (grid.ty // st, grid.tx // st) if _direct(grid, L) else \
            (min(shp[0], 2048), min(shp[1], 2048))
        pg = g.require_group(f"pyramid/{L}")
        pg.create_array("z", shape=shp, chunks=ch, dtype=np.dtype(dtype), compressors=_codecs(),
                        fill_value=np.nan)
        pg.create_array("move", shape=shp, chunks=ch, dtype=np.int32, compressors=_codecs(),
                        fill_value=-1)
    g.attrs.update({"x0": grid.x0, "y0": grid.y0, "dx": grid.dx,
                    "bottom": bottom if math.isfinite(bottom) else None,
                    "tile": [grid.ty, grid.tx], "job": job, "complete": False,
                    "levels": list(levels), "multiscales": _multiscales(grid, levels)})
    fs.makedirs(f"{path}/{DONE}", exist_ok=True)
    return g


def open_group(url, mode="r"):
    import zarr
    try:
        return zarr.open_group(str(url), mode=mode, **_opts(url))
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


def write_tile(url, grid, a, b, z, move, info: dict, levels=()) -> None:
    """Write tile (a, b)'s chunks and its part of every pyramid level, then commit its marker
    atomically."""
    g = _OPEN.get(str(url))
    if g is None:      # opened once per process (a worker writes many tiles)
        g = _OPEN[str(url)] = open_group(url, mode="r+")
    j0, j1, i0, i1 = grid.bounds(a, b)
    g["z"][j0:j1, i0:i1] = z
    g["move"][j0:j1, i0:i1] = move
    fs, path = _fs(url)
    for L in levels:
        st = 1 << L
        pz = z[(-j0) % st::st, (-i0) % st::st]
        pm = move[(-j0) % st::st, (-i0) % st::st]
        if _direct(grid, L):          # whole chunks of this tile's own
            g[f"pyramid/{L}/z"][j0 // st:j0 // st + pz.shape[0], i0 // st:i0 // st + pz.shape[1]] = pz
            g[f"pyramid/{L}/move"][j0 // st:j0 // st + pm.shape[0],
                                   i0 // st:i0 // st + pm.shape[1]] = pm
        elif pz.size:
            import io
            buf = io.BytesIO()
            np.savez(buf, z=np.ascontiguousarray(pz), move=np.ascontiguousarray(pm))
            fs.pipe_file(f"{path}/{DONE}/{a}_{b}.{L}.npz", buf.getvalue())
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


def read_part(url, a, b, L, name):
    """Tile (a, b)'s part of pyramid level L (a level not chunked by tile)."""
    import io
    fs, path = _fs(url)
    return np.load(io.BytesIO(fs.cat_file(f"{path}/{DONE}/{a}_{b}.{L}.npz")))[name]


def level_array(url, name, step):
    """The pyramid level of ``step`` (a power of two) for array ``name`` ('z', 'move'), or None
    when the store has no such level."""
    L = int(step).bit_length() - 1
    if step < 2 or (1 << L) != step:
        return None
    g = open_group(url)
    if L not in (g.attrs.get("levels") or []):
        return None
    return g[f"pyramid/{L}/{name}"]


def read_window(url, name, j0, j1, i0, i1):
    return np.asarray(open_group(url)[name][j0:j1, i0:i1])


def finish(url, grid) -> np.ndarray:
    """Assemble the pyramid levels not chunked by tile from the tiles' parts, mark the store
    complete; returns the coarsest level's heights (the preview; the map itself without
    levels)."""
    from sim.tiling import strided_from_tiles
    g = open_group(url, mode="r+")
    levels = list(g.attrs.get("levels") or [])
    for L in levels:
        if _direct(grid, L):
            continue
        for name, dt, fill in (("z", g["z"].dtype, np.nan), ("move", np.int32, -1)):
            arr = strided_from_tiles(grid, 1 << L, lambda a, b, L=L, name=name:
                                     read_part(url, a, b, L, name), dt, fill)
            g[f"pyramid/{L}/{name}"][...] = arr
    step = 1 << levels[-1] if levels else 1
    g.attrs["preview_step"] = int(step)
    g.attrs["complete"] = True
    if levels:
        return np.asarray(g[f"pyramid/{levels[-1]}/z"][...])
    return np.asarray(g["z"][...])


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
           "finish", "is_zarr", "load_heightmap", "read_part", "level_array", "pyramid_levels",
           "PREVIEW_NODES"]
