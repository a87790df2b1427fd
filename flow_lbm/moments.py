"""Macroscopic velocity kernels of the flow solvers (solver side: they read the population
storage, which only :mod:`flow_lbm.solver`, :mod:`flow_lbm.sparse` and
:mod:`flow_lbm.parallel` know).

* :func:`velocity_box_dense` / :func:`velocity_runs_sparse`: the Guo velocity
  ``u = (sum_i f_i c_i + F/2) / rho`` on an index box, from the dense padded planes or from
  the sparse fluid runs (the same arithmetic in the same order, so both storages give the same
  bits);
* :func:`face_kernel`: the velocity the inlet/outlet face nodes report (prescribed or
  extrapolated), from per-parity index tables of where each population lives.

The moment sums are written out for the D3Q19 order of :data:`flow_lbm.lattice.D3Q19`
(checked at import).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .lattice import D3Q19

__all__ = ["velocity_box_dense", "velocity_runs_sparse", "face_kernel",
           "zero_solid_box", "parity_planes"]

_WANT = [(0, 0, 0), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1),
         (1, 1, 0), (-1, -1, 0), (1, -1, 0), (-1, 1, 0), (1, 0, 1), (-1, 0, -1), (1, 0, -1),
         (-1, 0, 1), (0, 1, 1), (0, -1, -1), (0, 1, -1), (0, -1, 1)]
if [tuple(int(v) for v in ci) for ci in D3Q19.c] != _WANT:  # pragma: no cover
    raise ImportError("flow_lbm.moments: the D3Q19 velocity order changed; update the moment sums")


def parity_planes(time_step, shape):
    """Slot ``plane[i]`` and padded flat offset ``offset[i]`` where f_i of the dense AA state
    lives (even step: slot i at x; odd step: slot opposite(i) at x - c_i)."""
    c = D3Q19.c
    ny, nz = shape[1], shape[2]
    if time_step % 2 == 0:
        return np.arange(D3Q19.q, dtype=np.int64), np.zeros(D3Q19.q, dtype=np.int64)
    offset = -((c[:, 0] * (ny + 2) + c[:, 1]) * (nz + 2) + c[:, 2]).astype(np.int64)
    return D3Q19.opposite.astype(np.int64), offset


@njit(cache=True, nogil=True, parallel=True)
def velocity_box_dense(p0, p1, p2, p3, p4, p5, p6, p7, p8, p9, p10, p11, p12, p13, p14, p15, p16,
                       p17, p18, offset, fx, fy, fz, bx, by, bz, mask,
                       lo0, hi0, lo1, hi1, lo2, hi2, out):
    """Guo velocity ``u = (sum_i f_i c_i + F/2) / rho`` on the box [lo, hi) of the lattice.

    ``f_i(x) = p_i[p(x) + offset[i]]`` with ``p_i`` the flat padded plane the AA pattern reads
    for velocity i at this parity and ``p(x)`` the flat index of ``x`` in the padded plane
    (:func:`parity_planes`); ``F = (b + f) * mask`` (uniform body force plus the force field,
    zero at solid nodes) and ``u = 0`` at solid nodes, as
    :meth:`flow_lbm.solver.FlowSolver.velocity`. The 19 planes are separate arguments so the
    inner z loop vectorises.
    """
    ny2 = out.shape[2] + 2
    nz2 = out.shape[3] + 2
    for i in prange(lo0, hi0):
        for j in range(lo1, hi1):
            row = ((i + 1) * ny2 + (j + 1)) * nz2 + 1
            for k in range(lo2, hi2):
                r = row + k
                f0 = p0[r + offset[0]]
                f1 = p1[r + offset[1]]
                f2 = p2[r + offset[2]]
                f3 = p3[r + offset[3]]
                f4 = p4[r + offset[4]]
                f5 = p5[r + offset[5]]
                f6 = p6[r + offset[6]]
                f7 = p7[r + offset[7]]
                f8 = p8[r + offset[8]]
                f9 = p9[r + offset[9]]
                f10 = p10[r + offset[10]]
                f11 = p11[r + offset[11]]
                f12 = p12[r + offset[12]]
                f13 = p13[r + offset[13]]
                f14 = p14[r + offset[14]]
                f15 = p15[r + offset[15]]
                f16 = p16[r + offset[16]]
                f17 = p17[r + offset[17]]
                f18 = p18[r + offset[18]]
                rho = (f0 + f1 + f2 + f3 + f4 + f5 + f6 + f7 + f8 + f9 + f10 + f11 + f12 + f13
                       + f14 + f15 + f16 + f17 + f18)
                jx = f1 - f2 + f7 - f8 + f9 - f10 + f11 - f12 + f13 - f14
                jy = f3 - f4 + f7 - f8 - f9 + f10 + f15 - f16 + f17 - f18
                jz = f5 - f6 + f11 - f12 - f13 + f14 + f15 - f16 - f17 + f18
                if mask[i, j, k] == 0:
                    out[0, i, j, k] = 0.0
                    out[1, i, j, k] = 0.0
                    out[2, i, j, k] = 0.0
                else:
                    out[0, i, j, k] = (jx + 0.5 * (bx + fx[i, j, k])) / rho
                    out[1, i, j, k] = (jy + 0.5 * (by + fy[i, j, k])) / rho
                    out[2, i, j, k] = (jz + 0.5 * (bz + fz[i, j, k])) / rho


@njit(cache=True, nogil=True, parallel=True)
def zero_solid_box(mask, lo0, hi0, lo1, hi1, lo2, hi2, out):
    """``u = 0`` at the solid nodes (``mask`` 0) of the box [lo, hi) (the sparse storage holds
    no populations there)."""
    for i in prange(lo0, hi0):
        for j in range(lo1, hi1):
            for k in range(lo2, hi2):
                if mask[i, j, k] == 0:
                    out[0, i, j, k] = 0.0
                    out[1, i, j, k] = 0.0
                    out[2, i, j, k] = 0.0


@njit(cache=True, nogil=True, parallel=True)
def velocity_runs_sparse(p0, p1, p2, p3, p4, p5, p6, p7, p8, p9, p10, p11, p12, p13, p14, p15,
                         p16, p17, p18, runs, offs, col, runpos, fx, fy, fz, bx, by, bz,
                         lo0, hi0, lo1, hi1, lo2, hi2, out):
    """:func:`velocity_box_dense` on the fluid runs of :class:`flow_lbm.sparse.SparseFlowSolver`.

    ``f_i(x_n) = p_i[n + o_i]`` for the fluid node in slot ``n`` of run ``r``, ``o_i =
    offs[r, col[i]]`` (odd step: the offset towards ``x - c_i``) or 0 (``col[i] < 0``, even
    step); ``runpos[r] = (i, j, k0)`` the node of the run's first slot; fields ``fx, fy, fz``
    flat dense (index ``runs[r, 2] + t``). Same sums in the same order as the dense kernel, so
    the same bits. Solid nodes are not visited (:func:`zero_solid_box`).
    """
    nr = runs.shape[0]
    for r in prange(nr):
        i = runpos[r, 0]
        j = runpos[r, 1]
        if i < lo0 or i >= hi0 or j < lo1 or j >= hi1:
            continue
        k0 = runpos[r, 2]
        length = np.int64(runs[r, 1])
        t0 = max(np.int64(0), lo2 - k0)
        t1 = min(length, hi2 - k0)
        if t1 <= t0:
            continue
        s0 = runs[r, 0]
        l0 = runs[r, 2]
        o0 = offs[r, col[0]] if col[0] >= 0 else np.uint64(0)
        o1 = offs[r, col[1]] if col[1] >= 0 else np.uint64(0)
        o2 = offs[r, col[2]] if col[2] >= 0 else np.uint64(0)
        o3 = offs[r, col[3]] if col[3] >= 0 else np.uint64(0)
        o4 = offs[r, col[4]] if col[4] >= 0 else np.uint64(0)
        o5 = offs[r, col[5]] if col[5] >= 0 else np.uint64(0)
        o6 = offs[r, col[6]] if col[6] >= 0 else np.uint64(0)
        o7 = offs[r, col[7]] if col[7] >= 0 else np.uint64(0)
        o8 = offs[r, col[8]] if col[8] >= 0 else np.uint64(0)
        o9 = offs[r, col[9]] if col[9] >= 0 else np.uint64(0)
        o10 = offs[r, col[10]] if col[10] >= 0 else np.uint64(0)
        o11 = offs[r, col[11]] if col[11] >= 0 else np.uint64(0)
        o12 = offs[r, col[12]] if col[12] >= 0 else np.uint64(0)
        o13 = offs[r, col[13]] if col[13] >= 0 else np.uint64(0)
        o14 = offs[r, col[14]] if col[14] >= 0 else np.uint64(0)
        o15 = offs[r, col[15]] if col[15] >= 0 else np.uint64(0)
        o16 = offs[r, col[16]] if col[16] >= 0 else np.uint64(0)
        o17 = offs[r, col[17]] if col[17] >= 0 else np.uint64(0)
        o18 = offs[r, col[18]] if col[18] >= 0 else np.uint64(0)
        for t in range(t0, t1):
            n = s0 + np.uint64(t)
            k = k0 + t
            f0 = p0[n + o0]
            f1 = p1[n + o1]
            f2 = p2[n + o2]
            f3 = p3[n + o3]
            f4 = p4[n + o4]
            f5 = p5[n + o5]
            f6 = p6[n + o6]
            f7 = p7[n + o7]
            f8 = p8[n + o8]
            f9 = p9[n + o9]
            f10 = p10[n + o10]
            f11 = p11[n + o11]
            f12 = p12[n + o12]
            f13 = p13[n + o13]
            f14 = p14[n + o14]
            f15 = p15[n + o15]
            f16 = p16[n + o16]
            f17 = p17[n + o17]
            f18 = p18[n + o18]
            rho = (f0 + f1 + f2 + f3 + f4 + f5 + f6 + f7 + f8 + f9 + f10 + f11 + f12 + f13
                   + f14 + f15 + f16 + f17 + f18)
            jx = f1 - f2 + f7 - f8 + f9 - f10 + f11 - f12 + f13 - f14
            jy = f3 - f4 + f7 - f8 - f9 + f10 + f15 - f16 + f17 - f18
            jz = f5 - f6 + f11 - f12 - f13 + f14 + f15 - f16 - f17 + f18
            li = l0 + np.uint64(t)
            out[0, i, j, k] = (jx + 0.5 * (bx + fx[li])) / rho
            out[1, i, j, k] = (jy + 0.5 * (by + fy[li])) / rho
            out[2, i, j, k] = (jz + 0.5 * (bz + fz[li])) / rho


@njit(cache=True, nogil=True)
def face_kernel(F2, plane, idx_f, idx_ff, mode, ub, rhob, ni, nj, nk, fi, fj, fk, out, a, b):
    """Velocity at the inlet/outlet face nodes ``n`` as :meth:`FlowSolver.velocity` reports
    it: the prescribed ``u_b`` (velocity openings, mode 0), ``rho0 u_b / rho_b`` (mass-flux
    openings, mode 3, ``rho_b = 2 rho_f - rho_ff`` from the densities ``sum_i f_i`` of the
    inner nodes ``f`` and ``ff``, as :meth:`FlowSolver._face_density`, summed in the same
    order), otherwise the velocity of the inner node ``f`` (pressure / extrapolation
    outlets, already in ``out``). ``f_i`` of the inner nodes is ``F2[plane[i], idx_f[i, n]]``
    (``idx_ff`` for ``ff``): the storage's position of that population at this parity, one
    row at a time, into the scratch densities ``a``, ``b`` (one entry per face node)."""
    nn = mode.shape[0]
    for n in range(nn):
        a[n] = 0.0
        b[n] = 0.0
    for q in range(plane.shape[0]):
        row = F2[plane[q]]
        for n in range(nn):
            if mode[n] == 3:
                a[n] += row[idx_f[q, n]]
                b[n] += row[idx_ff[q, n]]
    for n in range(nn):
        m = mode[n]
        if m == 0 or m == 3:
            scale = 1.0
            if m == 3:
                scale = rhob[n] / (2.0 * a[n] - b[n])
            for c in range(3):
                out[c, ni[n], nj[n], nk[n]] = ub[n, c] * scale
        else:
            for c in range(3):
                out[c, ni[n], nj[n], nk[n]] = out[c, fi[n], fj[n], fk[n]]
