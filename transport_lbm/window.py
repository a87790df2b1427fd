"""A transport window that follows the cell: the lattice box where the solute is computed.

In the reference study's scene the solute enters with the flow at the inflow concentration
``c_in`` and the whole channel starts at ``c_in`` (the cell empty): away from the cell the
exact solution of ``dc/dt + u . grad c = D lap c`` (with ``div u = 0``) stays ``c = c_in``; only
the cell's uptake changes it, in a layer around the cell and its wake. The window computes the
solute on a box ``B`` around the membrane and holds the rest at ``c_in``:

* nodes outside ``B`` are not computed; they hold the equilibrium
  ``g_i = w_i c_in (1 + c_i . u / c_s^2)`` (D3Q7, ``c_s^2 = 1/4``) in both population buffers;
* the one-node layer ``S`` on the faces of ``B`` that are not faces of the domain is reset to
  that equilibrium with the current velocity after every step (a Dirichlet layer ``c = c_in``;
  faces of ``B`` on the domain's faces keep the domain's boundary condition);
* when ``B`` moves (:func:`follow`), the nodes that enter or leave it are set to the
  equilibrium at ``c_in`` in both buffers.

The error is that of the Dirichlet layer at a distance ``margin`` from the membrane (it removes
the depleted layer and wake beyond it); its size against the full box is measured in
``docs/validation/transport_window.md``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["clip_runs", "shell_nodes", "set_equilibrium_at", "box_difference", "follow"]


def clip_runs(run_ptr, run_lo, run_hi, shape, lo, hi):
    """The fluid runs (:class:`transport_lbm.walls.WallGeometry` layout: row ``r = i ny + j``,
    padded ``k`` ranges ``[run_lo, run_hi)``) restricted to the box ``lo <= (i, j, k) < hi``
    (interior indices); rows outside the box keep no run."""
    nx, ny, nz = shape
    rows = np.repeat(np.arange(nx * ny), np.diff(run_ptr))
    i, j = rows // ny, rows % ny
    klo = np.maximum(run_lo, lo[2] + 1)
    khi = np.minimum(run_hi, hi[2] + 1)
    keep = (i >= lo[0]) & (i < hi[0]) & (j >= lo[1]) & (j < hi[1]) & (khi > klo)
    ptr = np.searchsorted(rows[keep], np.arange(nx * ny + 1)).astype(np.int64)
    return (ptr, np.ascontiguousarray(klo[keep], dtype=np.int64),
            np.ascontiguousarray(khi[keep], dtype=np.int64))


def shell_nodes(shape, lo, hi, solid=None):
    """Padded indices ``(ii, jj, kk)`` of the fluid nodes on the faces of the box
    ``[lo, hi)`` that are not faces of the domain (the Dirichlet layer ``S``)."""
    sub = np.zeros(tuple(h - l for l, h in zip(lo, hi)), dtype=bool)
    for a in range(3):
        idx = [slice(None)] * 3
        if lo[a] > 0:
            idx[a] = 0
            sub[tuple(idx)] = True
        if hi[a] < shape[a]:
            idx[a] = -1
            sub[tuple(idx)] = True
    if solid is not None:
        sub &= ~solid[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    n = np.argwhere(sub) + np.asarray(lo) + 1
    return tuple(np.ascontiguousarray(n[:, a], dtype=np.int64) for a in range(3))


@njit(cache=True, nogil=True)
def set_equilibrium_at(g0, g1, g2, g3, g4, g5, g6, ii, jj, kk, c, ux, uy, uz):
    """``g_i = w_i c (1 + c_i . u / c_s^2)`` (D3Q7, ``w_0 = 1/4``, ``w_{1..6} = 1/8``,
    ``c_s^2 = 1/4``) at the padded nodes ``(ii, jj, kk)``; ``u`` is unpadded."""
    for n in range(ii.shape[0]):
        i, j, k = ii[n], jj[n], kk[n]
        vx = ux[i - 1, j - 1, k - 1]
        vy = uy[i - 1, j - 1, k - 1]
        vz = uz[i - 1, j - 1, k - 1]
        g0[i, j, k] = 0.25 * c
        g1[i, j, k] = 0.125 * c + 0.5 * c * vx
        g2[i, j, k] = 0.125 * c - 0.5 * c * vx
        g3[i, j, k] = 0.125 * c + 0.5 * c * vy
        g4[i, j, k] = 0.125 * c - 0.5 * c * vy
        g5[i, j, k] = 0.125 * c + 0.5 * c * vz
        g6[i, j, k] = 0.125 * c - 0.5 * c * vz


def box_difference(old, new, solid=None):
    """Padded indices of the fluid nodes in exactly one of the boxes ``old`` and ``new``
    (each ``(lo, hi)``): the nodes that enter or leave the window when it moves."""
    lo = np.minimum(old[0], new[0])
    hi = np.maximum(old[1], new[1])
    grid = np.indices(tuple(hi - lo)).reshape(3, -1).T + lo

    def inside(box):
        return np.all((grid >= box[0]) & (grid < box[1]), axis=1)

    pick = inside(old) ^ inside(new)
    n = grid[pick]
    if solid is not None and len(n):
        n = n[~solid[tuple(n.T)]]
    n = n + 1
    return tuple(np.ascontiguousarray(n[:, a], dtype=np.int64) for a in range(3))


def follow(positions, margin, shape, current=None):
    """The window for a membrane at ``positions``: the nodes within ``margin`` of the
    membrane's bounding box (clipped to the domain), kept while the membrane stays at least
    ``margin / 2`` inside the current one (so the window moves in steps of about
    ``margin / 2``, not every time step). Returns ``(lo, hi)`` int arrays (interior, ``hi``
    exclusive)."""
    pmin = positions.min(axis=0)
    pmax = positions.max(axis=0)
    size = np.asarray(shape)
    if current is not None:
        half = 0.5 * margin
        if np.all(pmin - half >= current[0]) and np.all(pmax + half <= current[1] - 1):
            return current
    lo = np.maximum(np.floor(pmin - margin).astype(np.int64), 0)
    hi = np.minimum(np.ceil(pmax + margin).astype(np.int64) + 1, size)
    lo = np.where(lo <= 1, 0, lo)  # a window one node from a face takes the face
    hi = np.where(hi >= size - 1, size, hi)
    return lo, hi


def margin_nodes(radius: float, margin: float) -> int:
    """Window margin in lattice nodes for a margin of ``margin`` cell radii (at least 3: the
    membrane links, the finite differences and the Dirichlet layer)."""
    return max(3, int(math.ceil(margin * radius)))
