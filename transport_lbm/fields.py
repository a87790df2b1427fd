"""Whole-lattice operations on the population planes: moments, reductions, initialisation, the
outside reservoir. Each is one numba kernel over the interior nodes."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

__all__ = ["concentration_into", "total", "masked_sum", "set_equilibrium", "clamp_outside",
           "rest_plane_sum", "rest_plane_absmax",
           "first_nonfinite", "max_abs"]


@njit(parallel=True, cache=True, nogil=True)
def concentration_into(f0, f1, f2, f3, f4, f5, f6, out):
    """``c(x) = sum_i g*_i(x)`` at every interior node (collision conserves c), into ``out``
    (nx, ny, nz)."""
    nx, ny, nz = out.shape
    for i in prange(nx):
        for j in range(ny):
            for k in range(nz):
                out[i, j, k] = (f0[i + 1, j + 1, k + 1] + f1[i + 1, j + 1, k + 1]
                                + f2[i + 1, j + 1, k + 1] + f3[i + 1, j + 1, k + 1]
                                + f4[i + 1, j + 1, k + 1] + f5[i + 1, j + 1, k + 1]
                                + f6[i + 1, j + 1, k + 1])


@njit(cache=True, nogil=True)
def total(f0, f1, f2, f3, f4, f5, f6):
    """Total solute ``sum_x sum_i g*_i(x)`` over the interior, accumulated in float64 in a fixed
    order (reproducible)."""
    nx = f0.shape[0] - 2
    ny = f0.shape[1] - 2
    nz = f0.shape[2] - 2
    s = 0.0
    for i in range(1, nx + 1):
        for j in range(1, ny + 1):
            r = 0.0
            for k in range(1, nz + 1):
                r += (np.float64(f0[i, j, k]) + f1[i, j, k] + f2[i, j, k] + f3[i, j, k]
                      + f4[i, j, k] + f5[i, j, k] + f6[i, j, k])
            s += r
    return s


@njit(cache=True, nogil=True)
def masked_sum(f0, f1, f2, f3, f4, f5, f6, mask):
    """Solute and node count where ``mask`` (nx, ny, nz) is True."""
    nx, ny, nz = mask.shape
    s = 0.0
    n = 0
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if mask[i, j, k]:
                    s += (np.float64(f0[i + 1, j + 1, k + 1]) + f1[i + 1, j + 1, k + 1]
                          + f2[i + 1, j + 1, k + 1] + f3[i + 1, j + 1, k + 1]
                          + f4[i + 1, j + 1, k + 1] + f5[i + 1, j + 1, k + 1]
                          + f6[i + 1, j + 1, k + 1])
                    n += 1
    return s, n


@njit(parallel=True, cache=True, nogil=True)
def set_equilibrium(planes, conc, ux, uy, uz):
    """``g_i = w_i c (1 + c_i . u / c_s^2)`` (``c_s^2 = 1/4``) at every interior node."""
    nx, ny, nz = conc.shape
    for i in prange(nx):
        for j in range(ny):
            for k in range(nz):
                c = conc[i, j, k]
                planes[0][i + 1, j + 1, k + 1] = 0.25 * c
                planes[1][i + 1, j + 1, k + 1] = 0.125 * c + 0.5 * c * ux[i, j, k]
                planes[2][i + 1, j + 1, k + 1] = 0.125 * c - 0.5 * c * ux[i, j, k]
                planes[3][i + 1, j + 1, k + 1] = 0.125 * c + 0.5 * c * uy[i, j, k]
                planes[4][i + 1, j + 1, k + 1] = 0.125 * c - 0.5 * c * uy[i, j, k]
                planes[5][i + 1, j + 1, k + 1] = 0.125 * c + 0.5 * c * uz[i, j, k]
                planes[6][i + 1, j + 1, k + 1] = 0.125 * c - 0.5 * c * uz[i, j, k]


@njit(parallel=True, cache=True, nogil=True)
def clamp_outside(planes, inside, value, ux, uy, uz):
    """Reset every outside node to the equilibrium at ``value`` (a well-mixed reservoir outside the
    membrane, for the sphere-uptake validation)."""
    nx, ny, nz = inside.shape
    for i in prange(nx):
        for j in range(ny):
            for k in range(nz):
                if not inside[i, j, k]:
                    c = value
                    planes[0][i + 1, j + 1, k + 1] = 0.25 * c
                    planes[1][i + 1, j + 1, k + 1] = 0.125 * c + 0.5 * c * ux[i, j, k]
                    planes[2][i + 1, j + 1, k + 1] = 0.125 * c - 0.5 * c * ux[i, j, k]
                    planes[3][i + 1, j + 1, k + 1] = 0.125 * c + 0.5 * c * uy[i, j, k]
                    planes[4][i + 1, j + 1, k + 1] = 0.125 * c - 0.5 * c * uy[i, j, k]
                    planes[5][i + 1, j + 1, k + 1] = 0.125 * c + 0.5 * c * uz[i, j, k]
                    planes[6][i + 1, j + 1, k + 1] = 0.125 * c - 0.5 * c * uz[i, j, k]


@njit(parallel=True, cache=True, nogil=True)
def rest_plane_sum(f0):
    """Sum of the rest population over the interior (parallel; a cheap finiteness probe: every
    kernel writes ``g*_0`` from ``c``, which sums all pulled populations, so a non-finite
    population anywhere reaches this plane within one step).

    Parameters
    ----------
    f0 : ndarray (nx + 2, ny + 2, nz + 2)

    Returns
    -------
    float
    """
    nx = f0.shape[0] - 2
    ny = f0.shape[1] - 2
    nz = f0.shape[2] - 2
    s = 0.0
    for i in prange(1, nx + 1):
        r = 0.0
        for j in range(1, ny + 1):
            for k in range(1, nz + 1):
                r += f0[i, j, k]
        s += r
    return s


@njit(parallel=True, cache=True, nogil=True)
def rest_plane_absmax(f0, part):
    """``max |g*_0|`` over the interior (parallel over x; NaN if any entry is NaN): the bound
    probe of a step (every kernel writes ``g*_0`` from ``c``, which sums all pulled
    populations, so a population that grows anywhere shows here within one step).

    Parameters
    ----------
    f0 : ndarray (nx + 2, ny + 2, nz + 2)
    part : float64 ndarray (nx,)
        Work array (one partial maximum per x-slice).

    Returns
    -------
    float
    """
    nx = f0.shape[0] - 2
    ny = f0.shape[1] - 2
    nz = f0.shape[2] - 2
    for i in prange(1, nx + 1):
        r = 0.0
        for j in range(1, ny + 1):
            for k in range(1, nz + 1):
                a = abs(f0[i, j, k])
                if a > r or a != a:
                    r = a
                    if a != a:
                        break
            if r != r:
                break
        part[i - 1] = r
    m = 0.0
    for i in range(nx):
        if part[i] > m or part[i] != part[i]:
            m = part[i]
            if m != m:
                break
    return m


@njit(cache=True, nogil=True)
def first_nonfinite(planes):
    """Interior index (i, j, k) of the first node with a non-finite population, or (-1, -1, -1)."""
    nx = planes[0].shape[0] - 2
    ny = planes[0].shape[1] - 2
    nz = planes[0].shape[2] - 2
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                for p in range(7):
                    if not np.isfinite(planes[p][i + 1, j + 1, k + 1]):
                        return i, j, k
    return -1, -1, -1


@njit(cache=True, nogil=True)
def max_abs(u):
    """``max |u|`` over every entry of a C-contiguous array (NaN if any entry is NaN), in one
    pass without a temporary."""
    flat = u.ravel()
    m = 0.0
    for i in range(flat.shape[0]):
        a = abs(flat[i])
        if a > m or a != a:
            if a != a:
                return a
            m = a
    return m
