"""The stock: a dexel height map (one vertical dexel per node, its top is the stock surface).

``z[j, i]`` is the top of the stock at node ``(x0 + i*dx, y0 + j*dx)``; ``move[j, i]`` is the
index of the move that produced that height (-1 where nothing cut).  ``bottom`` is the stock's
bottom face: heights are clamped to it after a sweep (a cut through the stock leaves nothing).

Quantisation: a float32 map stores heights to within half a unit in the last place,
|z| * 2**-24 (3.8e-6 mm at |z| < 64 mm); float64 to |z| * 2**-53.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cam.errors import InputError


@dataclass
class Stock:
    x0: float
    y0: float
    dx: float
    z: np.ndarray
    move: np.ndarray = field(default=None)
    bottom: float = -math.inf

    def __post_init__(self):
        self.x0, self.y0, self.dx = float(self.x0), float(self.y0), float(self.dx)
        self.z = np.ascontiguousarray(self.z)
        if self.z.ndim != 2 or self.z.dtype not in (np.float32, np.float64):
            raise ValueError("Stock.z must be a 2-D float32 or float64 array")
        if self.move is None:
            self.move = np.full(self.z.shape, -1, dtype=np.int32)
        self.move = np.ascontiguousarray(self.move, dtype=np.int32)
        if self.move.shape != self.z.shape:
            raise ValueError("Stock.move must have the shape of Stock.z")

    @classmethod
    def box(cls, x0, y0, z0, x1, y1, z1, dx, dtype=np.float64) -> "Stock":
        """A rectangular block [x0,x1] x [y0,y1] x [z0,z1] sampled every ``dx`` mm.

        Nodes start at (x0, y0) and cover the box (the last node is at or before x1, y1).
        """
        vals = [float(v) for v in (x0, y0, z0, x1, y1, z1, dx)]
        if not all(math.isfinite(v) for v in vals):
            raise InputError("stock box values must be finite numbers")
        x0, y0, z0, x1, y1, z1, dx = vals
        if not (x1 > x0 and y1 > y0 and z1 > z0):
            raise InputError(f"empty stock box {x0:g},{y0:g},{z0:g}:{x1:g},{y1:g},{z1:g} "
                             "(need X0<X1, Y0<Y1, Z0<Z1)")
        if not dx > 0:
            raise InputError(f"resolution must be positive, got {dx:g}")
        nx = int(math.floor((x1 - x0) / dx + 1e-9)) + 1
        ny = int(math.floor((y1 - y0) / dx + 1e-9)) + 1
        if nx * ny > 2_000_000_000:
            raise InputError(f"stock of {nx} x {ny} nodes is too large; use a coarser resolution")
        z = np.full((ny, nx), z1, dtype=dtype)
        return cls(x0, y0, dx, z, None, z0)

    # -- geometry ------------------------------------------------------------------------
    @property
    def ny(self) -> int:
        return self.z.shape[0]

    @property
    def nx(self) -> int:
        return self.z.shape[1]

    @property
    def xs(self) -> np.ndarray:
        return self.x0 + self.dx * np.arange(self.nx)

    @property
    def ys(self) -> np.ndarray:
        return self.y0 + self.dx * np.arange(self.ny)

    @property
    def x1(self) -> float:
        return self.x0 + self.dx * (self.nx - 1)

    @property
    def y1(self) -> float:
        return self.y0 + self.dx * (self.ny - 1)

    def grid(self) -> dict:
        return {"x0": self.x0, "y0": self.y0, "dx": self.dx, "nx": self.nx, "ny": self.ny}

    def copy(self) -> "Stock":
        return Stock(self.x0, self.y0, self.dx, self.z.copy(), self.move.copy(), self.bottom)

    # -- files ---------------------------------------------------------------------------
    def save(self, path) -> None:
        """Write ``heightmap.npz`` (keys z, x0, y0, dx, move, bottom) atomically."""
        from cam.fileio import atomic_path
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, z=self.z, x0=self.x0, y0=self.y0, dx=self.dx,
                                    move=self.move, bottom=self.bottom)

    @classmethod
    def load(cls, path) -> "Stock":
        """Read ``heightmap.npz`` or a tiled job's ``heightmap.zarr`` (whole, into memory)."""
        from sim import tilestore
        if tilestore.is_zarr(path):          # a path or an fsspec URL
            x0, y0, dx, bottom, z, move = tilestore.load_heightmap(path)
            return cls(x0, y0, dx, np.asarray(z[...]), None if move is None else
                       np.asarray(move[...]), bottom)
        path = Path(path)
        try:
            with np.load(path) as f:
                z = f["z"]
                move = f["move"] if "move" in f else None
                bottom = float(f["bottom"]) if "bottom" in f else -math.inf
                return cls(float(f["x0"]), float(f["y0"]), float(f["dx"]), z, move, bottom)
        except (OSError, KeyError, ValueError) as exc:
            raise InputError(f"cannot read height map: {exc}", str(path)) from None


def parse_stock_box(text: str) -> tuple[float, ...]:
    """``"X0,Y0,Z0:X1,Y1,Z1"`` -> (x0, y0, z0, x1, y1, z1)."""
    try:
        a, b = str(text).split(":")
        lo = [float(v) for v in a.split(",")]
        hi = [float(v) for v in b.split(",")]
        if len(lo) != 3 or len(hi) != 3:
            raise ValueError
    except ValueError:
        raise InputError(f"bad --stock {text!r} (expected X0,Y0,Z0:X1,Y1,Z1 or auto)") from None
    return (*lo, *hi)


__all__ = ["Stock", "parse_stock_box"]
