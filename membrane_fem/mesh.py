"""Closed triangle meshes of the membrane: subdivided polyhedra projected on a sphere, meshio input,
and the closedness / orientation checks every mesh passes before it is used.

Convention (docs/ARCHITECTURE.md): positions (N, 3) float64, triangles (M, 3) int64, counter-clockwise
seen from outside, so that ``(x1 - x0) x (x2 - x0)`` points outwards.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from runtime.errors import CaseError

__all__ = [
    "octahedron_sphere",
    "icosahedron_sphere",
    "read_mesh",
    "check_closed_oriented",
    "edges_of",
    "sphere_mesh",
]


def _subdivide(points: np.ndarray, tris: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split every triangle into four through its edge midpoints (midpoints shared between neighbours)."""
    m = tris.shape[0]
    e = np.concatenate([tris[:, [0, 1]], tris[:, [1, 2]], tris[:, [2, 0]]])  # (3M, 2)
    key = np.sort(e, axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    mid = points.shape[0] + inv
    new_points = np.concatenate([points, 0.5 * (points[uniq[:, 0]] + points[uniq[:, 1]])])
    m01, m12, m20 = mid[:m], mid[m : 2 * m], mid[2 * m :]
    a, b, c = tris[:, 0], tris[:, 1], tris[:, 2]
    new_tris = np.concatenate(
        [
            np.stack([a, m01, m20], axis=1),
            np.stack([m01, b, m12], axis=1),
            np.stack([m20, m12, c], axis=1),
            np.stack([m01, m12, m20], axis=1),
        ]
    )
    return new_points, new_tris


def _project(points, tris, refinement, radius, center):
    for _ in range(int(refinement)):
        points, tris = _subdivide(points, tris)
        points = points / np.linalg.norm(points, axis=1)[:, None]
    points = radius * points + np.asarray(center, dtype=np.float64)[None, :]
    return np.ascontiguousarray(points, dtype=np.float64), np.ascontiguousarray(tris, dtype=np.int64)


def octahedron_sphere(refinement: int, radius: float = 1.0, center=(0.0, 0.0, 0.0)):
    """Sphere mesh from a regular octahedron subdivided ``refinement`` times and projected on the sphere.

    Parameters
    ----------
    refinement : int
        Number of 1-to-4 midpoint subdivisions r >= 0: 8 * 4**r triangles and 4 * 4**r + 2 nodes
        (r = 5: 8192 triangles, 4098 nodes, the mesh of Ramanujan & Pozrikidis used by the study).
    radius : float
        Sphere radius (lattice units).
    center : sequence of 3 floats
        Sphere centre.

    Returns
    -------
    positions : (N, 3) float64
    triangles : (M, 3) int64, counter-clockwise seen from outside.
    """
    if int(refinement) < 0:
        raise CaseError(f"refinement: must be >= 0, got {refinement}")
    p = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)
    t = np.array(
        [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]],
        dtype=np.int64,
    )
    return _project(p, t, refinement, radius, center)


def icosahedron_sphere(refinement: int, radius: float = 1.0, center=(0.0, 0.0, 0.0)):
    """Sphere mesh from a regular icosahedron subdivided ``refinement`` times (20 * 4**r triangles,
    10 * 4**r + 2 nodes), projected on the sphere. Same returns as :func:`octahedron_sphere`."""
    if int(refinement) < 0:
        raise CaseError(f"refinement: must be >= 0, got {refinement}")
    g = (1.0 + 5.0**0.5) / 2.0
    p = np.array(
        [[-1, g, 0], [1, g, 0], [-1, -g, 0], [1, -g, 0], [0, -1, g], [0, 1, g],
         [0, -1, -g], [0, 1, -g], [g, 0, -1], [g, 0, 1], [-g, 0, -1], [-g, 0, 1]],
        dtype=np.float64,
    )
    p /= np.linalg.norm(p, axis=1)[:, None]
    t = np.array(
        [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
         [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
         [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]],
        dtype=np.int64,
    )
    return _project(p, t, refinement, radius, center)


def sphere_mesh(kind: str, refinement: int, radius: float = 1.0, center=(0.0, 0.0, 0.0)):
    """Dispatch on ``kind`` in {"octahedron", "icosahedron"}."""
    if kind == "octahedron":
        return octahedron_sphere(refinement, radius, center)
    if kind == "icosahedron":
        return icosahedron_sphere(refinement, radius, center)
    raise CaseError(f"mesh.kind: unknown sphere mesh {kind!r} (octahedron, icosahedron, file)")


def edges_of(triangles: np.ndarray) -> np.ndarray:
    """Unique undirected edges (E, 2) int64, sorted per row."""
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def check_closed_oriented(positions: np.ndarray, triangles: np.ndarray, where: str = "mesh") -> None:
    """Refuse a mesh that is not a closed, consistently and outward oriented 2-manifold.

    Checks: shapes and index range; no degenerate triangle; every directed edge used once and its
    reverse used once (closed, manifold, consistent orientation); positive enclosed volume (outward
    normals). Raises :class:`runtime.errors.CaseError` naming ``where`` and the first offender.
    """
    x = np.asarray(positions)
    t = np.asarray(triangles)
    if x.ndim != 2 or x.shape[1] != 3:
        raise CaseError(f"{where}: positions must have shape (N, 3), got {x.shape}")
    if t.ndim != 2 or t.shape[1] != 3 or t.shape[0] < 4:
        raise CaseError(f"{where}: triangles must have shape (M >= 4, 3), got {t.shape}")
    if t.min() < 0 or t.max() >= x.shape[0]:
        raise CaseError(f"{where}: triangle indices outside 0..{x.shape[0] - 1}")
    if not np.all(np.isfinite(x)):
        raise CaseError(f"{where}: positions contain NaN or inf")
    n = np.cross(x[t[:, 1]] - x[t[:, 0]], x[t[:, 2]] - x[t[:, 0]])
    area2 = np.linalg.norm(n, axis=1)
    scale = np.max(np.ptp(x, axis=0)) ** 2
    bad = np.flatnonzero(area2 <= 1e-14 * scale)
    if bad.size:
        raise CaseError(f"{where}: degenerate triangle {int(bad[0])} (zero area)")
    if np.any(t[:, 0] == t[:, 1]) or np.any(t[:, 1] == t[:, 2]) or np.any(t[:, 0] == t[:, 2]):
        raise CaseError(f"{where}: a triangle repeats a node")
    nn = x.shape[0]
    directed = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    code = directed[:, 0] * nn + directed[:, 1]
    uniq, counts = np.unique(code, return_counts=True)
    if np.any(counts > 1):
        c = int(uniq[np.argmax(counts > 1)])
        raise CaseError(
            f"{where}: directed edge ({c // nn}, {c % nn}) used twice: inconsistent orientation or "
            "non-manifold edge"
        )
    rev = directed[:, 1] * nn + directed[:, 0]
    missing = ~np.isin(rev, uniq)
    if np.any(missing):
        i = int(np.flatnonzero(missing)[0])
        raise CaseError(
            f"{where}: surface is open: edge ({int(directed[i, 0])}, {int(directed[i, 1])}) has no "
            "neighbouring triangle"
        )
    used = np.zeros(nn, dtype=bool)
    used[t.ravel()] = True
    if not used.all():
        raise CaseError(f"{where}: node {int(np.flatnonzero(~used)[0])} belongs to no triangle")
    vol = np.einsum("ij,ij->", x[t[:, 0]], np.cross(x[t[:, 1]], x[t[:, 2]])) / 6.0
    if vol <= 0.0:
        raise CaseError(
            f"{where}: enclosed volume {vol:.3e} <= 0: triangles are clockwise seen from outside "
            "(inward normals); reverse the node order of every triangle"
        )


def read_mesh(path, where: str = "mesh.file", scale: float = 1.0, center=None):
    """Read a closed triangle surface through meshio and check it.

    Parameters
    ----------
    path : str or Path
        Any format meshio reads (STL, OBJ, PLY, VTK, Gmsh, ...). Only "triangle" cells are used;
        nodes no triangle uses are dropped and duplicated STL vertices are merged.
    scale : float
        Multiplies the coordinates.
    center : sequence of 3 floats or None
        If given, the mesh is translated so that its node centroid sits there.

    Returns
    -------
    positions (N, 3) float64, triangles (M, 3) int64 (checked by :func:`check_closed_oriented`).
    """
    import meshio  # imported on use: 0.11 s, and only a mesh file needs it

    p = Path(path)
    if not p.is_file():
        raise CaseError(f"{where}: no such file {str(p)!r}")
    try:
        m = meshio.read(p)
    except Exception as exc:  # meshio raises many types
        raise CaseError(f"{where}: meshio cannot read {str(p)!r}: {exc}") from exc
    blocks = [c.data for c in m.cells if c.type == "triangle"]
    if not blocks:
        raise CaseError(f"{where}: {str(p)!r} holds no triangle cells")
    t = np.concatenate(blocks).astype(np.int64)
    x = np.asarray(m.points, dtype=np.float64)[:, :3]
    # merge coincident vertices (STL stores each triangle's corners separately)
    key = np.round(x / (np.max(np.ptp(x, axis=0)) * 1e-9)).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    t = inv.reshape(-1)[t]
    used = np.unique(t)
    remap = -np.ones(first.size, dtype=np.int64)
    remap[used] = np.arange(used.size)
    x = x[first][used] * float(scale)
    t = remap[t]
    if center is not None:
        x = x - x.mean(axis=0) + np.asarray(center, dtype=np.float64)
    x = np.ascontiguousarray(x)
    t = np.ascontiguousarray(t)
    check_closed_oriented(x, t, where)
    return x, t
