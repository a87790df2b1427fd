"""Solid walls inside the transport lattice: halfway bounce-back of the D3Q7 populations.

The solid geometry comes from outside the solver (a coupled flow's ``flow.solid`` and
``flow.wall_offset`` once-fields, or a stand-alone case's ``[geometry]``); nothing here knows
how it was built. From the solid flags, set-up builds, once:

* the fluid runs: for every ``(i, j)`` row the intervals of fluid nodes along ``z``, which the
  stream-collide kernels walk instead of the whole row (solid nodes are never computed, so
  they keep exactly ``0``; in the cross-slot more than half of the box is solid);
* the wall links: every fluid node ``x`` and direction ``i`` whose neighbour ``x + c_i`` is
  solid, as a compact list.

Halfway bounce-back (Ginzburg, Adv. Water Resour. 28, 1171 (2005); Zhang, Shi, Guo & Chai,
Phys. Rev. E 85, 016701 (2012)): the population that would have come out of the solid node
is the one that left ``x`` towards it, reflected,

    ``g_{i'}(x, t + 1) = g*_i(x, t)``,

``i'`` the opposite of ``i``. Derivation of what it imposes: with the D3Q7 weights
``w_i = 1/8`` and ``c_s^2 = 1/4``, the first-order Chapman-Enskog post-collision population
is ``g*_i = w_i (c + c_i . c u / c_s^2) - (tau - 1) w_i c_i . grad c``. In the bulk, the
solute carried across the link midpoint ``x_m = x + c_i / 2`` in one step is
``J = g*_i(x) - g*_{i'}(x + c_i)``, and expanding both ends about ``x_m``,

    ``J = w_i (c(x) - c(x + c_i)) + (w_i / c_s^2) c_i . (cu(x) + cu(x + c_i))
          - (tau - 1) w_i c_i . (grad c(x) + grad c(x + c_i))
        = (c u_n) - (tau - 1/2)/4 dc/dn + O(dx^3) = c u_n - D dc/dn + O(dx^3)``

at ``x_m`` (``n = c_i``; the differences and means are centred at ``x_m``, so the error is
third order, and ``D = c_s^2 (tau - 1/2)`` is the scheme's diffusivity). Bounce-back makes
``J = 0`` exactly: no solute crosses a wall link (total solute conserved to round-off), and the
condition imposed is the zero total flux ``c u_n - D dc/dn = 0`` at the link midpoint, to
second order in the wall position; with the flow's no-slip wall there (``u_n = 0``) it is
``dc/dn = 0``. The hybrid scheme's finite differences are switched off at the wall-link nodes
(they would read the solid neighbour), where the collision is the projected one, whose
first-order population is the one above.

The midpoint is the wall only when the wall lies halfway between the fluid node and its solid
neighbour (the flow's ``wall_offset = 0.5``); elsewhere the zero-flux plane is displaced by
``wall_offset - 1/2`` (a first-order error), so the solver refuses other offsets
(:func:`check_wall_offset`).

Implementation (no full-lattice pass): before each step one loop over the link list writes
``g*_i(x)`` into the solid node's slot ``x + c_i`` of plane ``i'``, which is exactly where the
pull stream of ``x`` reads ``g_{i'}(x, t + 1)`` (each solid slot is read by one fluid node
only), and clears the same slots of the other buffer (written the step before), so the state
between steps has zeros in every solid node.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from runtime.errors import CaseError

__all__ = ["WallGeometry", "wall_geometry", "bounce_back", "solid_abs_max", "nodes_abs_max",
           "check_wall_offset", "duct_solid", "crossslot_solid"]

_C = np.array([[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
              dtype=np.int64)


class WallGeometry:
    """Fluid runs and wall links of a solid mask (built once by :func:`wall_geometry`).

    Attributes
    ----------
    solid : ndarray of bool (nx, ny, nz) or None
        Solid nodes (None: no solid).
    run_ptr : int64 (nx * ny + 1,)
        Runs of row ``r = i * ny + j`` (interior indices) are ``run_ptr[r] .. run_ptr[r + 1] - 1``.
    run_lo, run_hi : int64 (R,)
        Padded ``k`` range ``[lo, hi)`` of each run (interior node ``k`` is ``k + 1``).
    solid_node : int64 (L, 3)
        Padded index of the solid node ``x + c_i`` of each wall link (periodic axes wrapped).
    fluid_node : int64 (L, 3)
        Padded index of its fluid node ``x``.
    direction : int64 (L,)
        ``i`` (1..6): the direction from the fluid node to the solid one.
    wall_solid : int64 (B, 3)
        Padded indices of the solid nodes with a fluid neighbour (each once): the only solid
        nodes a step writes (the bounce-back slots), so the cheap check of empty solids.
    """

    def __init__(self, solid, run_ptr, run_lo, run_hi, solid_node, fluid_node, direction):
        self.solid = solid
        self.run_ptr, self.run_lo, self.run_hi = run_ptr, run_lo, run_hi
        self.solid_node, self.fluid_node, self.direction = solid_node, fluid_node, direction
        self.wall_solid = (np.ascontiguousarray(np.unique(solid_node, axis=0), dtype=np.int64)
                           if len(direction) else np.zeros((0, 3), np.int64))

    @property
    def nlinks(self) -> int:
        """Number of wall links."""
        return int(self.direction.shape[0])

    def link_fluid_nodes(self) -> np.ndarray:
        """Interior indices (P, 3) of the fluid nodes with at least one wall link."""
        return np.unique(self.fluid_node - 1, axis=0) if self.nlinks else np.zeros((0, 3), int)


def wall_geometry(shape, solid=None, periodic=(False, False, False)) -> WallGeometry:
    """Fluid runs and wall links of ``solid``.

    Parameters
    ----------
    shape : tuple of 3 int
    solid : array_like of bool (nx, ny, nz), optional
        Solid nodes; None or all False: one run per row, no links.
    periodic : sequence of 3 bool
        Periodic axes (a wall link may wrap around them).

    Returns
    -------
    WallGeometry

    Raises
    ------
    CaseError
        ``geometry.solid`` of the wrong shape, or without a fluid node.
    """
    nx, ny, nz = shape
    rows = nx * ny
    if solid is None or not np.any(solid):
        return WallGeometry(None, np.arange(rows + 1, dtype=np.int64),
                            np.ones(rows, dtype=np.int64), np.full(rows, nz + 1, dtype=np.int64),
                            np.zeros((0, 3), np.int64), np.zeros((0, 3), np.int64),
                            np.zeros(0, np.int64))
    solid = np.ascontiguousarray(solid, dtype=np.bool_)
    if solid.shape != tuple(shape):
        raise CaseError(f"geometry.solid: expected shape {tuple(shape)}, got {solid.shape}")
    if solid.all():
        raise CaseError("geometry.solid: every node is solid")
    fluid = np.zeros((nx, ny, nz + 2), dtype=np.int8)
    fluid[:, :, 1:-1] = ~solid
    d = np.diff(fluid, axis=2)  # +1 where a run starts at k, -1 where it ends before k
    si, sj, sk = np.nonzero(d == 1)
    ei, ej, ek = np.nonzero(d == -1)
    # nonzero walks in C order: starts and ends pair up run by run
    row = si * ny + sj
    run_ptr = np.searchsorted(row, np.arange(rows + 1)).astype(np.int64)
    run_lo = (sk + 1).astype(np.int64)
    run_hi = (ek + 1).astype(np.int64)
    s_nodes, f_nodes, dirs = [], [], []
    fluid_idx = np.argwhere(~solid)
    for p in range(1, 7):
        nb = fluid_idx + _C[p]
        ok = np.ones(len(nb), dtype=bool)
        for a in range(3):
            if periodic[a]:
                nb[:, a] %= shape[a]
            else:
                ok &= (nb[:, a] >= 0) & (nb[:, a] < shape[a])
        hit = np.zeros(len(nb), dtype=bool)
        hit[ok] = solid[tuple(nb[ok].T)]
        s_nodes.append(nb[hit] + 1)
        f_nodes.append(fluid_idx[hit] + 1)
        dirs.append(np.full(int(hit.sum()), p, dtype=np.int64))
    return WallGeometry(solid, run_ptr, run_lo, run_hi,
                        np.ascontiguousarray(np.concatenate(s_nodes), dtype=np.int64),
                        np.ascontiguousarray(np.concatenate(f_nodes), dtype=np.int64),
                        np.concatenate(dirs))


@njit(cache=True, nogil=True)
def bounce_back(src, dst, solid_node, fluid_node, direction):
    """Halfway bounce-back of the wall links (module docstring), before the pull stream.

    ``src[i'][x + c_i] = src[i][x]``: the pull of ``x`` then reads ``g*_i(x)`` as
    ``g_{i'}(x, t + 1)``; ``dst[i'][x + c_i] = 0`` clears what the previous step wrote into the
    buffer the kernel writes now, so that every solid node of the state holds 0.

    Parameters
    ----------
    src, dst : tuple of 7 ndarray (nx + 2, ny + 2, nz + 2)
        Post-collision populations at t (read and written at solid slots), and the buffer of
        t + 1 (cleared at the same slots).
    solid_node, fluid_node : int64 (L, 3)
        Padded indices (:class:`WallGeometry`).
    direction : int64 (L,)
    """
    for n in range(direction.shape[0]):
        p = direction[n]
        o = p + 1 if p % 2 == 1 else p - 1
        si = solid_node[n, 0]
        sj = solid_node[n, 1]
        sk = solid_node[n, 2]
        dst[o][si, sj, sk] = 0.0
        src[o][si, sj, sk] = src[p][fluid_node[n, 0], fluid_node[n, 1], fluid_node[n, 2]]


@njit(cache=True, nogil=True)
def solid_abs_max(f0, f1, f2, f3, f4, f5, f6, solid):
    """``max_x sum_i |g*_i(x)|`` over the solid nodes (0 when none holds any solute)."""
    nx, ny, nz = solid.shape
    m = 0.0
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if solid[i, j, k]:
                    a = (abs(np.float64(f0[i + 1, j + 1, k + 1])) + abs(f1[i + 1, j + 1, k + 1])
                         + abs(f2[i + 1, j + 1, k + 1]) + abs(f3[i + 1, j + 1, k + 1])
                         + abs(f4[i + 1, j + 1, k + 1]) + abs(f5[i + 1, j + 1, k + 1])
                         + abs(f6[i + 1, j + 1, k + 1]))
                    if a > m or a != a:
                        m = a
                        if a != a:
                            return m
    return m


@njit(cache=True, nogil=True)
def nodes_abs_max(f0, f1, f2, f3, f4, f5, f6, nodes):
    """``max sum_i |g*_i|`` over the listed nodes (padded indices (B, 3); NaN-propagating)."""
    m = 0.0
    for n in range(nodes.shape[0]):
        i = nodes[n, 0]
        j = nodes[n, 1]
        k = nodes[n, 2]
        a = (abs(np.float64(f0[i, j, k])) + abs(f1[i, j, k]) + abs(f2[i, j, k])
             + abs(f3[i, j, k]) + abs(f4[i, j, k]) + abs(f5[i, j, k]) + abs(f6[i, j, k]))
        if a > m or a != a:
            m = a
            if a != a:
                return m
    return m


def check_wall_offset(offset: float, key: str = "flow.wall_offset") -> None:
    """Refuse walls that are not halfway between a fluid node and its solid neighbour.

    Raises
    ------
    CaseError
        ``key: ...`` when ``offset != 0.5`` (module docstring: the bounce-back's zero-flux
        plane is the link midpoint).
    """
    if float(offset) != 0.5:
        raise CaseError(f"{key}: the transport's walls are halfway bounce-back (zero flux at "
                        f"the link midpoint), but the walls are {float(offset):g} beyond the "
                        "last fluid nodes; use 0.5 with a transport")


def duct_solid(shape, wall: int = 1) -> np.ndarray:
    """Solid flags of a square duct along ``x``: the outermost ``wall`` node layers of ``y``
    and ``z`` are solid (walls halfway between the last fluid and the first solid layer)."""
    s = np.zeros(tuple(shape), dtype=bool)
    s[:, :wall] = s[:, shape[1] - wall:] = True
    s[:, :, :wall] = s[:, :, shape[2] - wall:] = True
    return s


def crossslot_solid(resolution: int, arm_nodes: int) -> np.ndarray:
    """Solid flags of a cross-slot box of ``(n + 2m, n, n + 2m)`` nodes: inlet arms along ``x``
    (fluid where ``m <= k < m + n``), outlet arms along ``z`` (fluid where ``m <= i < m + n``),
    ``y`` across the depth (all fluid; its walls are the lattice faces), walls halfway beyond
    the last fluid nodes: the four corner blocks are solid."""
    n, m = int(resolution), int(arm_nodes)
    s = np.ones((n + 2 * m, n, n + 2 * m), dtype=bool)
    s[:, :, m:m + n] = False
    s[m:m + n] = False
    return s
