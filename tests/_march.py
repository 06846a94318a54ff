"""Independent reference for the thickness along the normal (no dexelmill code).

Reads the straight moves of a simple absolute G-code program (G0/G1 with X/Y/Z words, G21,
G90), sweeps a ball of radius R with its vertical shank along them, and marches along a design
normal until it crosses the boundary of the removed volume:

* a point q is removed by a move whose ball centre runs c0 -> c1 when it is within R of the
  3-D segment (the ball), or when some centre c(t) on it has |q_xy - c_xy(t)| <= R and
  q_z >= c_z(t) (the shank above the ball's equator);
* excess at design point p (normal n): the smallest t with p + t n removed;
* gouge: p is removed; the smallest t with p - t n not removed.

``inside(q)`` (optional): whether a point's xy is over the part's footprint; the ray counts
only there (the measure counts only the part: a point beyond the footprint ends the ray, as
material for a gouge and as removed for an excess).
"""
from __future__ import annotations

import re

import numpy as np

_WORD = re.compile(r"([A-Z])\s*([-+]?\d*\.?\d+)")


def read_moves(text: str, start=(0.0, 0.0, 0.0), skip_leading: bool = False):
    """(line, tip p0, tip p1) of every straight motion (rapid or feed), absolute mm.
    ``skip_leading``: motions before the first one that changes Z are left out (the start
    position is unknown there; the tool is taken to be above the stock)."""
    pos = list(start)
    out = []
    mode = 0
    seen_z = not skip_leading
    for ln, raw in enumerate(text.splitlines(), 1):
        s = re.sub(r"\(.*?\)", "", raw.upper()).split(";")[0]
        words = _WORD.findall(s)
        axes = {}
        for letter, val in words:
            if letter == "G" and float(val) in (0.0, 1.0):
                mode = int(float(val))
            if letter in "XYZ":
                axes[letter] = float(val)
        if not axes:
            continue
        new = [axes.get("X", pos[0]), axes.get("Y", pos[1]), axes.get("Z", pos[2])]
        if new[2] != pos[2]:
            seen_z = True
        if new != pos and seen_z:
            out.append((ln, np.array(pos), np.array(new)))
        pos = new
    return out


def _removed(q, C0, C1, R):
    """Is point q inside the swept ball + shank of any centre segment C0 -> C1 (arrays)?"""
    d = C1 - C0
    L2 = np.einsum("ij,ij->i", d, d)
    w = q[None, :] - C0
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.clip(np.where(L2 > 0, np.einsum("ij,ij->i", w, d) / L2, 0.0), 0.0, 1.0)
    near = C0 + t[:, None] * d - q[None, :]
    if np.any(np.einsum("ij,ij->i", near, near) <= R * R):
        return True
    # shank: the xy interval of t within R of q_xy, lowest centre there
    dxy = d[:, :2]
    a = np.einsum("ij,ij->i", dxy, dxy)
    wxy = w[:, :2]
    b = -2 * np.einsum("ij,ij->i", wxy, dxy)
    c = np.einsum("ij,ij->i", wxy, wxy) - R * R
    flat = a < 1e-18
    ok_flat = flat & (c <= 0) & (q[2] >= np.minimum(C0[:, 2], C1[:, 2]))
    if np.any(ok_flat):
        return True
    disc = b * b - 4 * a * c
    good = ~flat & (disc >= 0)
    if not np.any(good):
        return False
    sq = np.sqrt(np.where(good, disc, 0.0))
    aa = np.where(good, a, 1.0)
    t0 = np.clip((-b - sq) / (2 * aa), 0.0, 1.0)
    t1 = np.clip((-b + sq) / (2 * aa), 0.0, 1.0)
    inter = good & (t0 <= t1) & ((-b + sq) / (2 * aa) >= 0) & ((-b - sq) / (2 * aa) <= 1)
    zlow = np.minimum(C0[:, 2] + t0 * d[:, 2], C0[:, 2] + t1 * d[:, 2])
    return bool(np.any(inter & (q[2] >= zlow)))


def thickness(p, n, moves, R, gouge=False, t_max=0.5, step=2e-4, tol=1e-7, inside=None):
    """Thickness (mm) of material along n from design point p, or gouge depth along -n:
    march in ``step`` increments, then bisect to ``tol``.  NaN when not found within t_max.
    ``inside``: see the module doc (p itself counts as inside)."""
    p = np.asarray(p, float)
    n = np.asarray(n, float)
    n = n / np.linalg.norm(n)
    C0 = np.array([m[1] for m in moves]) + [0, 0, R]
    C1 = np.array([m[2] for m in moves]) + [0, 0, R]
    # moves that can matter: within R + t_max of p
    d = C1 - C0
    L2 = np.maximum(np.einsum("ij,ij->i", d, d), 1e-300)
    t = np.clip(np.einsum("ij,ij->i", p - C0, d) / L2, 0, 1)
    dist_xy = np.hypot(*(C0 + t[:, None] * d - p)[:, :2].T)
    keep = dist_xy <= R + t_max + 1e-9
    C0, C1 = C0[keep], C1[keep]
    sgn = -1.0 if gouge else 1.0

    def state(tt):
        q = p + sgn * tt * n
        if inside is not None and tt > 0 and not inside(q):
            return not gouge        # beyond the part: the ray ends
        return _removed(q, C0, C1, R)

    want = not gouge       # excess: find where it becomes removed; gouge: where it stops
    if state(0.0) == want:
        return 0.0
    lo, hi = 0.0, None
    tt = 0.0
    while tt < t_max:
        tt = min(t_max, tt + step)
        if state(tt) == want:
            hi = tt
            break
        lo = tt
    if hi is None:
        return float("nan")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        if state(mid) == want:
            hi = mid
        else:
            lo = mid
    return 0.5 * (lo + hi)
