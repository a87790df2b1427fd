"""Mesh-lattice geometry: which lattice nodes lie inside a closed triangle mesh, and which lattice
links the mesh cuts (where, through which triangle, with which normal).

Both lattices need it: the flow solver for the inside/outside viscosity contrast, the transport
solver for the inside/outside diffusivity and for the membrane flux condition on cut links.

Method (ray parity, one set of rays per lattice axis)
-----------------------------------------------------
For a lattice axis ``a`` with transverse axes ``(t1, t2)`` every lattice line
``{x_t1 = m, x_t2 = n}`` is intersected with the triangles whose bounding box (projected on the
``(t1, t2)`` plane) covers it; nothing else is tested, so the cost is
``O(M + number of crossings)`` instead of nodes x triangles. A node is inside when the number of
crossings of its z-line below it is odd (Jordan parity of a closed surface). A link between
neighbours ``k`` and ``k + 1`` along axis ``a`` is cut when an odd number of the a-line's
crossings lies between them.

Degenerate hits (a ray through a mesh vertex or edge, a vertex exactly on a node -- both happen for
a sphere centred on a node) are removed by evaluating everything at the perturbed node positions
``(i + e_x, j + e_y, k + e_z)`` with small fixed irrational-looking offsets ``e`` (about
1e-7 lattice units), the same offsets for all three axes. In exact arithmetic the three ray
families then see one and the same point set, so the flags and the cuts are consistent: the two
ends of every reported cut link have opposite flags (tested). Distance fractions are reported
relative to the unperturbed nodes and clipped into ``(0, 1)``.

The mesh must be closed and oriented counter-clockwise seen from outside (docs/ARCHITECTURE.md);
parts of it outside the lattice are simply ignored (no periodic wrap).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["CutLinks", "inside_flags", "inside_flags_box", "mesh_box", "cut_links",
           "mesh_lattice_geometry", "PERTURBATION"]

#: Offsets added to node coordinates before the parity tests (see the module docstring).
PERTURBATION = np.array([1.3291e-7, 2.7183e-7, 0.7071e-7])

_B_EPS = 1e-9


@dataclass(frozen=True)
class CutLinks:
    """Lattice links cut by the mesh, one row per directed link ``(node, direction)``.

    Every cut is reported twice, once from each end (``node``, ``+a``) and
    (``node + e_a``, ``-a``), with fractions ``b`` and ``1 - b``.

    Attributes
    ----------
    node : ndarray, shape (K, 3), int64
        Lattice indices (i, j, k) of the node the link starts from.
    axis : ndarray, shape (K,), int8
        Axis of the link (0, 1, 2 for x, y, z).
    sign : ndarray, shape (K,), int8
        +1 or -1: the link goes from ``node`` to ``node + sign * e_axis``.
    direction : ndarray, shape (K,), int8
        The same direction as a D3Q7 index: ``1 + 2 * axis + (sign < 0)`` (1 = +x, 2 = -x, ...,
        6 = -z).
    b : ndarray, shape (K,), float64
        Distance from ``node`` to the crossing along the link, in (0, 1).
    triangle : ndarray, shape (K,), int64
        Index of the crossed triangle.
    normal : ndarray, shape (K, 3), float64
        Unit outward normal of that triangle.
    inside : ndarray, shape (K,), bool
        Whether ``node`` is inside the mesh (the other end is then outside).
    """

    node: np.ndarray
    axis: np.ndarray
    sign: np.ndarray
    direction: np.ndarray
    b: np.ndarray
    triangle: np.ndarray
    normal: np.ndarray
    inside: np.ndarray

    def __len__(self) -> int:
        return int(self.b.shape[0])


@njit(cache=True, nogil=True)
def _cast(positions, triangles, axis, shape, eps):
    """Crossings of all lattice lines parallel to ``axis`` with the triangles.

    A line ``{x_t1 = m + e_t1, x_t2 = n + e_t2}`` crosses triangle ``(p0, p1, p2)`` when the
    projected point lies strictly inside the projected triangle (all three 2-D edge functions of
    one sign); the crossing coordinate is the barycentric interpolation
    ``s = l0 p0_a + l1 p1_a + l2 p2_a``. Only lines inside each triangle's projected bounding box
    are tested.

    Returns
    -------
    lo1, lo2, n1, n2 : int
        The window of lines (bounding box of the whole mesh, clipped to the lattice).
    start : int64 (n1 * n2 + 1,)
        CSR offsets of each line's crossings (line id ``(m - lo1) * n2 + (n - lo2)``).
    s : float64 (C,), tri : int64 (C,)
        Crossing coordinates (sorted per line) and triangle indices.
    """
    t1 = (axis + 1) % 3
    t2 = (axis + 2) % 3
    if t1 > t2:
        t1, t2 = t2, t1
    nt1 = shape[t1]
    nt2 = shape[t2]
    m_tri = triangles.shape[0]
    lo1 = nt1
    hi1 = -1
    lo2 = nt2
    hi2 = -1
    for p in range(positions.shape[0]):
        a1 = int(np.floor(positions[p, t1]))
        b1 = int(np.ceil(positions[p, t1]))
        a2 = int(np.floor(positions[p, t2]))
        b2 = int(np.ceil(positions[p, t2]))
        lo1 = min(lo1, a1)
        hi1 = max(hi1, b1)
        lo2 = min(lo2, a2)
        hi2 = max(hi2, b2)
    lo1 = max(lo1, 0)
    lo2 = max(lo2, 0)
    hi1 = min(hi1, nt1 - 1)
    hi2 = min(hi2, nt2 - 1)
    n1 = max(hi1 - lo1 + 1, 0)
    n2 = max(hi2 - lo2 + 1, 0)
    counts = np.zeros(n1 * n2 + 1, dtype=np.int64)
    for sweep in range(2):
        if sweep == 1:
            total = 0
            for q in range(n1 * n2):
                c = counts[q]
                counts[q] = total
                total += c
            counts[n1 * n2] = total
            s_out = np.empty(total, dtype=np.float64)
            tri_out = np.empty(total, dtype=np.int64)
            fill = counts[:-1].copy()
        for t in range(m_tri):
            i0 = triangles[t, 0]
            i1 = triangles[t, 1]
            i2 = triangles[t, 2]
            x0 = positions[i0, t1]
            y0 = positions[i0, t2]
            x1 = positions[i1, t1]
            y1 = positions[i1, t2]
            x2 = positions[i2, t1]
            y2 = positions[i2, t2]
            ma = max(int(np.ceil(min(x0, x1, x2) - eps[t1])), lo1)
            mb = min(int(np.floor(max(x0, x1, x2) - eps[t1])), hi1)
            na = max(int(np.ceil(min(y0, y1, y2) - eps[t2])), lo2)
            nb = min(int(np.floor(max(y0, y1, y2) - eps[t2])), hi2)
            area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
            if area == 0.0:
                continue
            for m in range(ma, mb + 1):
                px = m + eps[t1]
                for n in range(na, nb + 1):
                    py = n + eps[t2]
                    w0 = (x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)
                    w1 = (x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)
                    w2 = (x0 - px) * (y1 - py) - (x1 - px) * (y0 - py)
                    if area > 0.0:
                        hit = w0 > 0.0 and w1 > 0.0 and w2 > 0.0
                    else:
                        hit = w0 < 0.0 and w1 < 0.0 and w2 < 0.0
                    if not hit:
                        continue
                    line = (m - lo1) * n2 + (n - lo2)
                    if sweep == 0:
                        counts[line] += 1
                    else:
                        s = (w0 * positions[i0, axis] + w1 * positions[i1, axis]
                             + w2 * positions[i2, axis]) / area
                        pos = fill[line]
                        s_out[pos] = s
                        tri_out[pos] = t
                        fill[line] = pos + 1
    # insertion sort of each line's few crossings
    for q in range(n1 * n2):
        a = counts[q]
        b = counts[q + 1]
        for u in range(a + 1, b):
            sv = s_out[u]
            tv = tri_out[u]
            v = u - 1
            while v >= a and s_out[v] > sv:
                s_out[v + 1] = s_out[v]
                tri_out[v + 1] = tri_out[v]
                v -= 1
            s_out[v + 1] = sv
            tri_out[v + 1] = tv
    return lo1, lo2, n1, n2, counts, s_out, tri_out


@njit(cache=True, nogil=True)
def _flags_from_z(shape, eps, lo1, lo2, n1, n2, start, s):
    """Inside flag by parity: node (i, j, k) is inside when an odd number of the crossings of its
    z-line lie below ``k + e_z``."""
    flags = np.zeros((shape[0], shape[1], shape[2]), dtype=np.bool_)
    nz = shape[2]
    for a in range(n1):
        i = lo1 + a
        for c in range(n2):
            j = lo2 + c
            q = a * n2 + c
            u0 = start[q]
            u1 = start[q + 1]
            inside = False
            u = u0
            for k in range(nz):
                zk = k + eps[2]
                while u < u1 and s[u] < zk:
                    inside = not inside
                    u += 1
                flags[i, j, k] = inside
    return flags


@njit(cache=True, nogil=True)
def _cuts_from_axis(axis, shape, eps, lo1, lo2, n1, n2, start, s, tri, flags, normals):
    """Directed cut links along ``axis``: a link ``k -> k + 1`` is cut when an odd number of crossings
    lies in ``(k + e_a, k + 1 + e_a]``; the first of them gives ``b`` and the triangle."""
    t1 = (axis + 1) % 3
    t2 = (axis + 2) % 3
    if t1 > t2:
        t1, t2 = t2, t1
    na = shape[axis]
    ea = eps[axis]
    count = 0
    for sweep in range(2):
        if sweep == 1:
            node = np.empty((2 * count, 3), dtype=np.int64)
            sign = np.empty(2 * count, dtype=np.int8)
            bb = np.empty(2 * count, dtype=np.float64)
            tt = np.empty(2 * count, dtype=np.int64)
            nn = np.empty((2 * count, 3), dtype=np.float64)
            ins = np.empty(2 * count, dtype=np.bool_)
            count = 0
        for a in range(n1):
            for c in range(n2):
                q = a * n2 + c
                u = start[q]
                u1 = start[q + 1]
                while u < u1:
                    k = int(np.floor(s[u] - ea))
                    v = u + 1
                    while v < u1 and int(np.floor(s[v] - ea)) == k:
                        v += 1
                    if (v - u) % 2 == 1 and k >= 0 and k + 1 < na:
                        if sweep == 1:
                            b = min(max(s[u] - k, _B_EPS), 1.0 - _B_EPS)
                            t = tri[u]
                            r = 2 * count
                            for side in range(2):
                                idx = r + side
                                node[idx, t1] = lo1 + a
                                node[idx, t2] = lo2 + c
                                node[idx, axis] = k + side
                                sign[idx] = 1 - 2 * side
                                bb[idx] = b if side == 0 else 1.0 - b
                                tt[idx] = t
                                nn[idx, 0] = normals[t, 0]
                                nn[idx, 1] = normals[t, 1]
                                nn[idx, 2] = normals[t, 2]
                                ins[idx] = flags[node[idx, 0], node[idx, 1], node[idx, 2]]
                        count += 1
                    u = v
    return node, sign, bb, tt, nn, ins


@njit(cache=True, nogil=True)
def _triangle_normals(positions, triangles):
    """Unit normals ``n_t = (p1 - p0) x (p2 - p0) / |...|`` of the triangles (0 for a
    degenerate triangle), in one pass."""
    m = triangles.shape[0]
    out = np.empty((m, 3))
    for t in range(m):
        i0, i1, i2 = triangles[t, 0], triangles[t, 1], triangles[t, 2]
        ax = positions[i1, 0] - positions[i0, 0]
        ay = positions[i1, 1] - positions[i0, 1]
        az = positions[i1, 2] - positions[i0, 2]
        bx = positions[i2, 0] - positions[i0, 0]
        by = positions[i2, 1] - positions[i0, 1]
        bz = positions[i2, 2] - positions[i0, 2]
        cx = ay * bz - az * by
        cy = az * bx - ax * bz
        cz = ax * by - ay * bx
        n = np.sqrt(cx * cx + cy * cy + cz * cz)
        if n == 0.0:
            n = 1.0
        out[t, 0] = cx / n
        out[t, 1] = cy / n
        out[t, 2] = cz / n
    return out


def _prepare(positions, triangles, shape):
    pos = np.ascontiguousarray(positions, dtype=np.float64)
    tri = np.ascontiguousarray(triangles, dtype=np.int64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"positions must have shape (N, 3), got {pos.shape}")
    if tri.ndim != 2 or tri.shape[1] != 3:
        raise ValueError(f"triangles must have shape (M, 3), got {tri.shape}")
    shp = np.asarray(tuple(int(n) for n in shape), dtype=np.int64)
    if shp.shape != (3,) or np.any(shp < 1):
        raise ValueError(f"shape must be three positive integers, got {shape}")
    return pos, tri, shp


def inside_flags(positions: np.ndarray, triangles: np.ndarray, shape) -> np.ndarray:
    """Inside/outside flag of every lattice node.

    Parameters
    ----------
    positions : ndarray, shape (N, 3)
        Mesh node positions in lattice coordinates (node (i, j, k) sits at (i, j, k)).
    triangles : ndarray, shape (M, 3)
        Closed, consistently oriented triangle mesh.
    shape : tuple of int
        Lattice shape (nx, ny, nz).

    Returns
    -------
    ndarray of bool, shape (nx, ny, nz)
        True where the node lies inside the mesh.
    """
    pos, tri, shp = _prepare(positions, triangles, shape)
    lo1, lo2, n1, n2, start, s, _ = _cast(pos, tri, 2, shp, PERTURBATION)
    return _flags_from_z(shp, PERTURBATION, lo1, lo2, n1, n2, start, s)


@njit(cache=True, nogil=True)
def _flags_in_box(eps, lo1, lo2, n1, n2, start, s, b0, e0, b1, e1, b2, e2, flags):
    """Inside flags of the nodes of the box ``[b0, e0) x [b1, e1) x [b2, e2)`` into ``flags``
    (nothing outside the box is touched), by the parity rule of :func:`_flags_from_z`: the
    same crossings, counted in the same order, so each flag equals the full computation's."""
    for i in range(b0, e0):
        a = i - lo1
        for j in range(b1, e1):
            c = j - lo2
            u = 0
            u1 = 0
            if 0 <= a < n1 and 0 <= c < n2:
                q = a * n2 + c
                u = start[q]
                u1 = start[q + 1]
            inside = False
            for k in range(b2, e2):
                zk = k + eps[2]
                while u < u1 and s[u] < zk:
                    inside = not inside
                    u += 1
                flags[i, j, k] = inside


def mesh_box(positions: np.ndarray, shape) -> tuple:
    """Smallest index box holding every node a closed mesh can have inside.

    Parameters
    ----------
    positions : ndarray, shape (N, 3)
        Mesh node positions in lattice coordinates.
    shape : tuple of int
        Lattice shape.

    Returns
    -------
    tuple
        ``((lo0, hi0), (lo1, hi1), (lo2, hi2))``, half-open, ``lo = floor(min x)``,
        ``hi = floor(max x) + 1``, clipped to the lattice (empty when the mesh lies outside).
        A node outside it lies outside the mesh's bounding box (the parity offsets
        :data:`PERTURBATION` are far below one lattice spacing), so its flag is False.
    """
    lo, hi = _floor_extent(np.ascontiguousarray(positions, dtype=np.float64))
    out = []
    for a in range(3):
        l, h = max(int(lo[a]), 0), min(int(hi[a]) + 1, int(shape[a]))
        out.append((l, max(h, l)))
    return tuple(out)


@njit(cache=True, nogil=True)
def _floor_extent(positions):
    """``floor`` of the smallest and largest coordinate along each axis, in one pass."""
    lo = np.empty(3, dtype=np.int64)
    hi = np.empty(3, dtype=np.int64)
    for a in range(3):
        mn = positions[0, a]
        mx = positions[0, a]
        for p in range(1, positions.shape[0]):
            v = positions[p, a]
            mn = min(mn, v)
            mx = max(mx, v)
        lo[a] = int(np.floor(mn))
        hi[a] = int(np.floor(mx))
    return lo, hi


def inside_flags_box(positions: np.ndarray, triangles: np.ndarray, shape, flags: np.ndarray,
                     box=None) -> tuple:
    """Inside flags of the nodes of a box only, written into an existing flag array.

    The flags inside ``box`` equal those of :func:`inside_flags` bit for bit (the same
    crossings and parity rule); nothing outside ``box`` is read or written, so the cost is
    that of the box, not of the lattice. With ``box`` at least :func:`mesh_box` (the
    default), every node outside it is outside the (closed) mesh: a caller that clears the
    previous box keeps the whole array equal to :func:`inside_flags`.

    Parameters
    ----------
    positions, triangles, shape
        As in :func:`inside_flags`.
    flags : ndarray of bool, shape ``shape``
        Updated in place on ``box``.
    box : tuple, optional
        ``((lo0, hi0), (lo1, hi1), (lo2, hi2))``, half-open, inside the lattice; default
        :func:`mesh_box` of ``positions``.

    Returns
    -------
    tuple
        The box written.
    """
    pos, tri, shp = _prepare(positions, triangles, shape)
    if flags.shape != tuple(shp) or flags.dtype != np.bool_:
        raise ValueError(f"flags must be a bool array of shape {tuple(shp)}, got "
                         f"{flags.dtype} {flags.shape}")
    if box is None:
        box = mesh_box(pos, shp)
    (b0, e0), (b1, e1), (b2, e2) = box
    if not all(0 <= lo <= hi <= n for (lo, hi), n in zip(box, shp)):
        raise ValueError(f"box {box} is not inside the lattice {tuple(shp)}")
    lo1, lo2, n1, n2, start, s, _ = _cast(pos, tri, 2, shp, PERTURBATION)
    _flags_in_box(PERTURBATION, lo1, lo2, n1, n2, start, s, b0, e0, b1, e1, b2, e2, flags)
    return box


def mesh_lattice_geometry(positions: np.ndarray, triangles: np.ndarray, shape):
    """Inside flags and cut links in one pass (the rays along z serve both).

    Parameters
    ----------
    positions, triangles, shape
        As in :func:`inside_flags`.

    Returns
    -------
    flags : ndarray of bool, shape (nx, ny, nz)
    cuts : CutLinks
        All directed links cut by the mesh, sorted by axis then by line.
    """
    pos, tri, shp = _prepare(positions, triangles, shape)
    normals = _triangle_normals(pos, tri)
    parts = []
    flags = None
    for axis in (2, 0, 1):
        lo1, lo2, n1, n2, start, s, tr = _cast(pos, tri, axis, shp, PERTURBATION)
        if axis == 2:
            flags = _flags_from_z(shp, PERTURBATION, lo1, lo2, n1, n2, start, s)
        parts.append((axis, _cuts_from_axis(axis, shp, PERTURBATION, lo1, lo2, n1, n2, start, s, tr,
                                            flags, normals)))
    parts.sort(key=lambda p: p[0])
    node = np.concatenate([p[1][0] for p in parts])
    sign = np.concatenate([p[1][1] for p in parts])
    axis = np.concatenate([np.full(p[1][1].shape[0], p[0], dtype=np.int8) for p in parts])
    direction = (1 + 2 * axis + (sign < 0)).astype(np.int8)
    cuts = CutLinks(node=node, axis=axis, sign=sign, direction=direction,
                    b=np.concatenate([p[1][2] for p in parts]),
                    triangle=np.concatenate([p[1][3] for p in parts]),
                    normal=np.concatenate([p[1][4] for p in parts]).reshape(-1, 3),
                    inside=np.concatenate([p[1][5] for p in parts]))
    return flags, cuts


def cut_links(positions: np.ndarray, triangles: np.ndarray, shape) -> CutLinks:
    """The lattice links cut by the mesh (see :class:`CutLinks`).

    Parameters
    ----------
    positions, triangles, shape
        As in :func:`inside_flags`.

    Returns
    -------
    CutLinks
    """
    return mesh_lattice_geometry(positions, triangles, shape)[1]
