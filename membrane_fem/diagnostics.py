"""Scalar diagnostics of the membrane the coupler reports (all functions of positions/triangles).

Shape: volume, area, centroid (of the enclosed volume), Taylor deformation in the x-z plane
D_XZ = (a3 - a1)/(a3 + a1), with a1 and a3 the extents (max - min) of the membrane's projection on
the y = 0 plane along x and z, and normalised height a3/(2a) (= 1 for the undeformed sphere of
radius a); the node extents x_min, x_max, z_min, z_max (where the cell is: the study's t = 0 is
the first time x_max reaches x = -l, and the cell has left the cross-slot when no node is in
its central square). Damage: area-averaged d_bar = sum d_t A_t / sum A_t (current areas), maximum d and the
damaged area fraction (area of triangles with d > 0 over total area).
"""

from __future__ import annotations

import numpy as np

__all__ = ["triangle_areas", "volume", "area", "centroid", "taylor_xz", "damage_summary", "shape_summary"]


def triangle_areas(x: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Current area of every triangle, (M,)."""
    return 0.5 * np.linalg.norm(np.cross(x[tri[:, 1]] - x[tri[:, 0]], x[tri[:, 2]] - x[tri[:, 0]]), axis=1)


def volume(x: np.ndarray, tri: np.ndarray) -> float:
    """Enclosed volume, (1/6) sum_t x_0 . (x_1 x x_2) (divergence theorem, outward orientation)."""
    return float(np.einsum("ij,ij->", x[tri[:, 0]], np.cross(x[tri[:, 1]], x[tri[:, 2]])) / 6.0)


def area(x: np.ndarray, tri: np.ndarray) -> float:
    """Total membrane area."""
    return float(triangle_areas(x, tri).sum())


def centroid(x: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Centroid of the enclosed volume: sum over tetrahedra (o, x0, x1, x2) of vol * (o+x0+x1+x2)/4,
    with o the node centroid (exact for any closed oriented mesh)."""
    o = x.mean(axis=0)
    a, b, c = x[tri[:, 0]] - o, x[tri[:, 1]] - o, x[tri[:, 2]] - o
    v = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    return o + (v[:, None] * (a + b + c)).sum(axis=0) / (4.0 * v.sum())


def taylor_xz(x: np.ndarray, radius: float) -> dict:
    """D_XZ = (a3 - a1)/(a3 + a1) and height a3/(2a) from the x and z extents a1, a3, and the
    extents themselves (x_min, x_max, z_min, z_max)."""
    lo, hi = x.min(axis=0), x.max(axis=0)
    a1 = float(hi[0] - lo[0])
    a3 = float(hi[2] - lo[2])
    return {"D_xz": (a3 - a1) / (a3 + a1), "a1": a1, "a3": a3, "height": a3 / (2.0 * radius),
            "x_min": float(lo[0]), "x_max": float(hi[0]), "z_min": float(lo[2]),
            "z_max": float(hi[2])}


def damage_summary(d: np.ndarray, areas: np.ndarray) -> dict:
    """Area-averaged, maximum damage and damaged area fraction."""
    tot = areas.sum()
    return {
        "d_mean": float((d * areas).sum() / tot),
        "d_max": float(d.max()) if d.size else 0.0,
        "damaged_fraction": float(areas[d > 0.0].sum() / tot),
    }


def shape_summary(x: np.ndarray, tri: np.ndarray, radius: float) -> dict:
    """Volume, area, centroid (cx, cy, cz) and the x-z Taylor measures."""
    c = centroid(x, tri)
    out = {"volume": volume(x, tri), "area": area(x, tri), "cx": float(c[0]), "cy": float(c[1]), "cz": float(c[2])}
    out.update(taylor_xz(x, radius))
    return out
