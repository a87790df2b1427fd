"""The interior mass of the flow and its uniform shift (:meth:`FlowSolver.level_mass`), as
kernels over each storage.

The interior mass is

    M = sum_q sum_x f_q(x),   x over the fluid nodes that are not inlet/outlet face nodes,

summed in one fixed order whatever the storage or the number of threads: per direction q and
x-plane i the nodes in C order (j, then k) from 0.0, in float64 (:func:`plane_mass_dense`,
:func:`plane_mass_sparse`, the table ``P[q, i]``), then :func:`ordered_total`, ``sum_q
(sum_i P[q, i])`` in that order. The dense, the sparse and the slab storage therefore give
the same bits, and so the same levelling ``delta`` (the sparse-equals-dense coupled runs).
A plane's sum is serial, the planes run in parallel.

The shift adds ``delta w_q`` to every population of every interior node (the density level
moves, the momentum does not: :meth:`FlowSolver.level_mass`); :func:`shift_sparse` does it on
the sparse storage's runs (each slot written once, so in any order).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

__all__ = ["plane_mass_dense", "plane_mass_table", "plane_mass_sparse", "ordered_total",
           "shift_sparse", "plane_run_ptr"]


@njit(cache=True, nogil=True, parallel=True)
def plane_mass_dense(views, mask, out):
    """``out[q, i] = sum_{j, k: mask[i, j, k]} f_q[i, j, k]`` (float64, C order, from 0) for the
    19 (nx, ny, nz) arrays ``views`` (the storage's pre-collision populations)."""
    nx, ny, nz = mask.shape
    nq = out.shape[0]
    for i in prange(nx):
        for q in range(nq):
            v = views[q]
            s = 0.0
            for j in range(ny):
                for k in range(nz):
                    if mask[i, j, k]:
                        s += np.float64(v[i, j, k])
            out[q, i] = s


def plane_mass_table(views, mask):
    """``P[q, i]`` (19, nx) of :func:`plane_mass_dense` for the arrays ``views``, e.g. a dense
    storage's views or the gathered populations of the slabs."""
    P = np.zeros((len(views), mask.shape[0]))
    plane_mass_dense(tuple(views), mask, P)
    return P


def plane_mass_sparse(F2, runs, offs, plane_ptr, mask_flat, odd, opp, out):
    """:func:`plane_mass_dense` on the sparse storage (:class:`flow_lbm.sparse.SparseFlowSolver`).

    The pre-collision ``f_q`` of the fluid node in slot ``n`` is ``F2[q, n]`` at an even step
    and ``F2[qbar, n + o_qbar]`` at an odd one (``o`` the run's offset towards ``x + c_qbar``,
    two's complement). ``runs[r] = (first slot, length, dense flat index of its first node)``,
    in C order (``runs`` and ``offs`` as int64 views); the runs of plane ``i`` are
    ``plane_ptr[i] .. plane_ptr[i + 1]``; ``mask_flat`` the interior mask over dense flat
    indices.
    """
    _interior_runs(F2, runs, offs, plane_ptr, mask_flat, odd, opp, out,
                   np.zeros(0, F2.dtype), False)


@njit(cache=True, nogil=True)
def ordered_total(P):
    """``sum_q (sum_i P[q, i])``, each sum in index order from 0."""
    total = 0.0
    for q in range(P.shape[0]):
        s = 0.0
        for i in range(P.shape[1]):
            s += P[q, i]
        total += s
    return total


def shift_sparse(F2, runs, offs, plane_ptr, mask_flat, odd, opp, add):
    """``f_q += add[q]`` at every interior fluid node of the sparse storage, in the layout of
    the step's parity (as :func:`plane_mass_sparse` reads it)."""
    _interior_runs(F2, runs, offs, plane_ptr, mask_flat, odd, opp, np.zeros((0, 0)), add, True)


@njit(cache=True, nogil=True, parallel=True)
def _interior_runs(F2, runs, offs, plane_ptr, mask_flat, odd, opp, out, add, shift):
    """The loop of :func:`plane_mass_sparse` (``shift`` False: ``out[q, i]`` the plane sums)
    and :func:`shift_sparse` (True: ``F2 += add[q]``) over the interior nodes' runs, by plane."""
    nx = plane_ptr.shape[0] - 1
    nq = opp.shape[0]
    for i in prange(nx):
        if not shift:
            for q in range(nq):
                out[q, i] = 0.0
        for r in range(plane_ptr[i], plane_ptr[i + 1]):
            s0 = runs[r, 0]
            d0 = runs[r, 2]
            for t in range(runs[r, 1]):
                if mask_flat[d0 + t]:
                    for q in range(nq):
                        qb = opp[q] if odd else q
                        n = s0 + t + offs[r, qb] if odd else s0 + t
                        if shift:
                            F2[qb, n] += add[q]
                        else:
                            out[q, i] += np.float64(F2[qb, n])


def plane_run_ptr(runpos, nx):
    """``ptr`` (nx + 1,): the runs of x-plane ``i`` are ``ptr[i] .. ptr[i + 1]`` (the runs are
    in C order, so their x is non-decreasing)."""
    return np.searchsorted(runpos[:, 0], np.arange(nx + 1), "left").astype(np.int64)
