"""Domain faces: the halo layer of each population plane is filled before the pull stream so the
fused stream-collide kernel needs no branches.

Face kinds (registry ``FACE_KINDS``), with the half-way wall between the boundary node ``x_b`` and
the halo node ``x_b - c_i`` for the incoming direction ``i`` (opposite ``i'``), post-collision
populations ``g*``:

- ``periodic``:  ``g_i(halo) = g*_i(x_b + (n - 1) e)``, the node on the other side;
- ``zero_flux``: bounce-back ``g_i(halo) = g*_{i'}(x_b)``: no diffusive or advective flux
  through the wall (Neumann ``dc/dn = 0``);
- ``fixed`` / ``inflow``: anti-bounce-back ``g_i(halo) = -g*_{i'}(x_b) + 2 w_i c_w``, the
  Dirichlet value ``c_w`` at the half-way wall (the even part of the linear equilibrium
  ``w_i c (1 + c_i.u/c_s^2)`` is ``w_i c``; Ginzburg, Adv. Water Resour. 28, 1171 (2005)).
  ``inflow`` is the same condition, named for inlets where the concentration is given;
- ``outflow``: zero gradient along the normal, ``g_i(x_b, t+1) = g_i(x_b + n, t+1)``, which for
  a pull stream is ``g_i(halo) = g*_i(x_b)``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["FACE_KINDS", "FACES", "fill_halo", "fill_scalar_halo"]

#: Face kind name -> code used by the kernels.
FACE_KINDS = {"periodic": 0, "zero_flux": 1, "fixed": 2, "inflow": 2, "outflow": 3}
#: Face names in kernel order: (axis, low/high).
FACES = ("x-", "x+", "y-", "y+", "z-", "z+")


@njit(cache=True, nogil=True)
def _face(planes, axis, high, kind, cw, n0, n1, n2):
    """Fill the halo of one face for the one population that enters through it (see module doc)."""
    if axis == 0:
        n = n0
    elif axis == 1:
        n = n1
    else:
        n = n2
    if high:
        qin = 2 + 2 * axis
        qout = 1 + 2 * axis
        g = n + 1
        b = n
        per = 1
    else:
        qin = 1 + 2 * axis
        qout = 2 + 2 * axis
        g = 0
        b = 1
        per = n
    fin = planes[qin]
    fout = planes[qout]
    two_w_cw = 0.25 * cw
    if axis == 0:
        for j in range(1, n1 + 1):
            for k in range(1, n2 + 1):
                if kind == 0:
                    fin[g, j, k] = fin[per, j, k]
                elif kind == 1:
                    fin[g, j, k] = fout[b, j, k]
                elif kind == 2:
                    fin[g, j, k] = two_w_cw - fout[b, j, k]
                else:
                    fin[g, j, k] = fin[b, j, k]
    elif axis == 1:
        for i in range(1, n0 + 1):
            for k in range(1, n2 + 1):
                if kind == 0:
                    fin[i, g, k] = fin[i, per, k]
                elif kind == 1:
                    fin[i, g, k] = fout[i, b, k]
                elif kind == 2:
                    fin[i, g, k] = two_w_cw - fout[i, b, k]
                else:
                    fin[i, g, k] = fin[i, b, k]
    else:
        for i in range(1, n0 + 1):
            for j in range(1, n1 + 1):
                if kind == 0:
                    fin[i, j, g] = fin[i, j, per]
                elif kind == 1:
                    fin[i, j, g] = fout[i, j, b]
                elif kind == 2:
                    fin[i, j, g] = two_w_cw - fout[i, j, b]
                else:
                    fin[i, j, g] = fin[i, j, b]


@njit(cache=True, nogil=True)
def fill_halo(planes, kinds, values):
    """Fill the six faces' halos of the D3Q7 planes (post-collision state) for the next pull.

    Parameters
    ----------
    planes : tuple of 7 ndarray (nx + 2, ny + 2, nz + 2)
    kinds : int64 (6,)
        Face kind codes in ``FACES`` order.
    values : float64 (6,)
        Wall concentrations (used by ``fixed`` / ``inflow``).
    """
    n0 = planes[0].shape[0] - 2
    n1 = planes[0].shape[1] - 2
    n2 = planes[0].shape[2] - 2
    for f in range(6):
        _face(planes, f // 2, f % 2 == 1, kinds[f], values[f], n0, n1, n2)


@njit(cache=True, nogil=True)
def fill_scalar_halo(c, periodic):
    """Halo of a scalar field for centred differences: periodic copy on periodic axes, otherwise the
    boundary value (the hybrid scheme does not use differences on non-periodic boundary nodes).

    Parameters
    ----------
    c : ndarray (nx + 2, ny + 2, nz + 2)
    periodic : bool (3,)
    """
    n0 = c.shape[0] - 2
    n1 = c.shape[1] - 2
    n2 = c.shape[2] - 2
    for j in range(1, n1 + 1):
        for k in range(1, n2 + 1):
            c[0, j, k] = c[n0, j, k] if periodic[0] else c[1, j, k]
            c[n0 + 1, j, k] = c[1, j, k] if periodic[0] else c[n0, j, k]
    for i in range(1, n0 + 1):
        for k in range(1, n2 + 1):
            c[i, 0, k] = c[i, n1, k] if periodic[1] else c[i, 1, k]
            c[i, n1 + 1, k] = c[i, 1, k] if periodic[1] else c[i, n1, k]
    for i in range(1, n0 + 1):
        for j in range(1, n1 + 1):
            c[i, j, 0] = c[i, j, n2] if periodic[2] else c[i, j, 1]
            c[i, j, n2 + 1] = c[i, j, 1] if periodic[2] else c[i, j, n2]
