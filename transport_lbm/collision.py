"""Fused pull-stream + collide kernels of the D3Q7 advection-diffusion scheme, and their registry.

State convention: the planes hold post-collision populations ``g*_i(x, t)``. One step pulls
``g_i(x, t+1) = g*_i(x - c_i, t)`` (halo and membrane links prepared beforehand), takes the moments
``c = sum_i g_i``, ``j = sum_i c_i g_i`` and writes ``g*_i(x, t+1)``. Equilibrium (reference
study, Appendix A): ``g_i^eq = w_i c (1 + c_i . u / c_s^2)`` with ``c_s^2 = 1/4``,
``w_0 = 1/4``, ``w_{1..6} = 1/8``; diffusivity ``D = c_s^2 (tau - 1/2)`` per node.

Because every moving weight is 1/8 and ``1/(8 c_s^2) = 1/2``, a population rebuilt from
``c`` and a first moment ``m`` is ``g_{+-a} = c/8 +- m_a/2``, ``g_0 = c/4``.

The registered kernels walk the fluid runs of each ``(i, j)`` row (``run_ptr, run_lo, run_hi``
of :class:`transport_lbm.walls.WallGeometry`: one run ``[1, nz]`` per row without solids), so
solid nodes are never computed and keep the 0 they hold; the populations a fluid node pulls
from a solid neighbour were set by the halfway bounce-back (:func:`transport_lbm.walls.
bounce_back`) before the kernel.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from numba import njit, prange

__all__ = ["CollisionScheme", "COLLISIONS", "stream_collide_bgk", "stream_collide_hybrid",
           "stream_collide_hybrid_fused", "pull_density"]

CS2 = 0.25


@njit(parallel=True, cache=True, nogil=True)
def stream_collide_bgk(f0, f1, f2, f3, f4, f5, f6, g0, g1, g2, g3, g4, g5, g6, ux, uy, uz, tau,
                       run_ptr, run_lo, run_hi):
    """Pull-stream and BGK-collide every fluid node (the interior nodes of the fluid runs).

    ``g*_i = g_i - (1/tau) (g_i - g_i^eq)`` (reference study eq. 27; Chopard et al.,
    Comput. Phys. Commun. 180, 2009). The constants are in the populations' type
    (:func:`_constants`), so a float32 step's source asks for float32 arithmetic.

    Parameters
    ----------
    f0..f6 : ndarray (nx + 2, ny + 2, nz + 2)
        Post-collision populations at t (halo filled), read.
    g0..g6 : ndarray (nx + 2, ny + 2, nz + 2)
        Post-collision populations at t + 1, written (interior only).
    ux, uy, uz : ndarray (nx, ny, nz)
        Velocity components.
    tau : ndarray (nx, ny, nz)
        Relaxation time per node.
    run_ptr, run_lo, run_hi : int64 ndarray
        Fluid runs (module docstring): row ``r = (i - 1) ny + j - 1`` has the padded ``k``
        ranges ``[run_lo[q], run_hi[q])`` for ``q`` in ``[run_ptr[r], run_ptr[r + 1])``.
    """
    nx = f0.shape[0] - 2
    ny = f0.shape[1] - 2
    half, one, eighth, _, _, quarter = _constants(f0, 0.0)
    for i in prange(1, nx + 1):
        for j in range(1, ny + 1):
            r = (i - 1) * ny + j - 1
            for q in range(run_ptr[r], run_ptr[r + 1]):
                # written as lo + kk with lo = max(., 1): range(lo, hi) does not vectorise
                # (measured 3x slower)
                lo = max(run_lo[q], 1)
                for kk in range(run_hi[q] - lo):
                    k = lo + kk
                    a0 = f0[i, j, k]
                    a1 = f1[i - 1, j, k]
                    a2 = f2[i + 1, j, k]
                    a3 = f3[i, j - 1, k]
                    a4 = f4[i, j + 1, k]
                    a5 = f5[i, j, k - 1]
                    a6 = f6[i, j, k + 1]
                    c = a0 + a1 + a2 + a3 + a4 + a5 + a6
                    om = one / tau[i - 1, j - 1, k - 1]
                    e = eighth * c
                    hx = half * c * ux[i - 1, j - 1, k - 1]
                    hy = half * c * uy[i - 1, j - 1, k - 1]
                    hz = half * c * uz[i - 1, j - 1, k - 1]
                    g0[i, j, k] = a0 - om * (a0 - quarter * c)
                    g1[i, j, k] = a1 - om * (a1 - e - hx)
                    g2[i, j, k] = a2 - om * (a2 - e + hx)
                    g3[i, j, k] = a3 - om * (a3 - e - hy)
                    g4[i, j, k] = a4 - om * (a4 - e + hy)
                    g5[i, j, k] = a5 - om * (a5 - e - hz)
                    g6[i, j, k] = a6 - om * (a6 - e + hz)


@njit(parallel=True, cache=True, nogil=True)
def pull_density(f0, f1, f2, f3, f4, f5, f6, conc):
    """Concentration after streaming, ``c(x, t+1) = sum_i g*_i(x - c_i, t)`` (interior of ``conc``).

    Parameters
    ----------
    f0..f6 : ndarray (nx + 2, ny + 2, nz + 2)
        Post-collision populations at t, halo filled.
    conc : ndarray (nx + 2, ny + 2, nz + 2)
        Written at interior nodes.
    """
    nx = f0.shape[0] - 2
    ny = f0.shape[1] - 2
    nz = f0.shape[2] - 2
    for i in prange(1, nx + 1):
        for j in range(1, ny + 1):
            for k in range(1, nz + 1):
                conc[i, j, k] = (f0[i, j, k] + f1[i - 1, j, k] + f2[i + 1, j, k] + f3[i, j - 1, k]
                                 + f4[i, j + 1, k] + f5[i, j, k - 1] + f6[i, j, k + 1])


@njit(cache=True, nogil=True, inline="always")
def _hybrid_moment(a1, a2, a3, a4, a5, a6, c, cprev, t, ux_, uy_, uz_, bl, dx, dy, dz, k):
    """Post-collision moments of one node of the hybrid-regularised scheme.

    With ``dx, dy, dz`` the centred differences ``c(x + e_a) - c(x - e_a)``: the blended first
    moment ``a = bl (j - c u) + (1 - bl)(-c_s^2 tau grad c - 1/2 d_t(c u))`` and
    ``m = c u / 2 + (1 - 1/tau) a / 2``; returns ``(c/8, m_x, m_y, m_z)`` so that
    ``g*_{+-a} = c/8 +- m_a`` (see :func:`stream_collide_hybrid`). Shared by the two-pass and the
    fused kernels, which differ only in where ``c(t)`` and the differences come from. ``k`` are
    the constants ``(1/2, 1, 1/8, c_s^2)`` in the populations' type (:func:`_constants`): a
    float64 literal types a float32 kernel's arithmetic as float64 in numba (which LLVM narrows
    back for these power-of-two constants: the same speed, docs/validation/transport_speed.md).
    """
    half, one, eighth, cs2 = k
    dc = half * (c - cprev)
    ct = cs2 * t * half
    fx = -ct * dx - ux_ * dc
    fy = -ct * dy - uy_ * dc
    fz = -ct * dz - uz_ * dc
    cux = c * ux_
    cuy = c * uy_
    cuz = c * uz_
    ax = bl * (a1 - a2 - cux) + (one - bl) * fx
    ay = bl * (a3 - a4 - cuy) + (one - bl) * fy
    az = bl * (a5 - a6 - cuz) + (one - bl) * fz
    r = half * (one - one / t)
    return eighth * c, half * cux + r * ax, half * cuy + r * ay, half * cuz + r * az


@njit(cache=True, nogil=True)
def _constants(f, beta):
    """``(1/2, 1, 1/8, c_s^2, 1 - beta, 1/4)`` in the type of the array ``f``."""
    T = f.dtype.type
    return T(0.5), T(1.0), T(0.125), T(CS2), T(1.0 - beta), T(0.25)


@njit(parallel=True, cache=True, nogil=True)
def stream_collide_hybrid(f0, f1, f2, f3, f4, f5, f6, g0, g1, g2, g3, g4, g5, g6, ux, uy, uz, tau,
                          conc, conc_prev, fd_mask, beta):
    """Pull-stream and hybrid-regularised collision (Zhang, Yang, Wang & Shu, Phys. Rev. E 100,
    053307 (2019), as used in the reference study, Appendix A, eqs. 30-33).

    The non-equilibrium part is rebuilt from its first Hermite moment only
    (``g_i^neq = w_i c_i . a1 / c_s^2``, eq. 30 with n = 1), and that moment is the blend

    ``a1 = beta * (j - c u) + (1 - beta) * (-c_s^2 tau grad c - 1/2 d_t(c u))``

    of the projected moment (eq. 31) and its Chapman-Enskog estimate from centred finite
    differences (``grad c`` from ``conc``; ``d_t(c u) ~ u (c^{t+1} - c^t)`` with the stored
    velocity). Post-collision: ``g*_i = g_i^eq + (1 - 1/tau) g_i^neq``, i.e. with
    ``m = c u + (1 - 1/tau) a1``: ``g*_0 = c/4``, ``g*_{+-a} = c/8 +- m_a/2``. Where ``fd_mask`` is
    0 (nodes with a cut link or on a non-periodic face) the differences are not used (beta = 1).

    Parameters
    ----------
    f0..f6, g0..g6, ux, uy, uz, tau
        As in :func:`stream_collide_bgk`.
    conc : ndarray (nx + 2, ny + 2, nz + 2)
        ``c(t+1)`` from :func:`pull_density`, halo filled.
    conc_prev : ndarray (nx + 2, ny + 2, nz + 2)
        ``c(t)``.
    fd_mask : uint8 ndarray (nx, ny, nz)
        1 where finite differences may be used.
    beta : float
        Weight of the projected moment.
    """
    nx = f0.shape[0] - 2
    ny = f0.shape[1] - 2
    nz = f0.shape[2] - 2
    half, one, eighth, cs2, omb, quarter = _constants(f0, beta)
    kc = (half, one, eighth, cs2)
    for i in prange(1, nx + 1):
        for j in range(1, ny + 1):
            for k in range(1, nz + 1):
                a1 = f1[i - 1, j, k]
                a2 = f2[i + 1, j, k]
                a3 = f3[i, j - 1, k]
                a4 = f4[i, j + 1, k]
                a5 = f5[i, j, k - 1]
                a6 = f6[i, j, k + 1]
                c = conc[i, j, k]
                t = tau[i - 1, j - 1, k - 1]
                ux_ = ux[i - 1, j - 1, k - 1]
                uy_ = uy[i - 1, j - 1, k - 1]
                uz_ = uz[i - 1, j - 1, k - 1]
                bl = one - omb * fd_mask[i - 1, j - 1, k - 1]
                e, mx, my, mz = _hybrid_moment(
                    a1, a2, a3, a4, a5, a6, c, conc_prev[i, j, k], t, ux_, uy_, uz_, bl,
                    conc[i + 1, j, k] - conc[i - 1, j, k], conc[i, j + 1, k] - conc[i, j - 1, k],
                    conc[i, j, k + 1] - conc[i, j, k - 1], kc)
                g0[i, j, k] = quarter * c
                g1[i, j, k] = e + mx
                g2[i, j, k] = e - mx
                g3[i, j, k] = e + my
                g4[i, j, k] = e - my
                g5[i, j, k] = e + mz
                g6[i, j, k] = e - mz


@njit(cache=True, nogil=True)
def _pull_slice(f0, f1, f2, f3, f4, f5, f6, m, buf, per_y, per_z, run_ptr, run_lo, run_hi):
    """``buf[j, k] = c(t+1)`` of x-slice ``m`` at its fluid nodes (pull of the post-collision
    populations, same summation order as :func:`pull_density`), with the y/z halo of
    :func:`fill_scalar_halo`. Solid entries keep what they held (finite: values of other
    slices, or the initial 0); only nodes with ``fd_mask = 0`` have solid neighbours."""
    ny = f0.shape[1] - 2
    nz = f0.shape[2] - 2
    for j in range(1, ny + 1):
        r = (m - 1) * ny + j - 1
        for q in range(run_ptr[r], run_ptr[r + 1]):
            # written as lo + kk with lo = max(., 1): range(lo, hi) does not vectorise
            # (measured 3x slower)
            lo = max(run_lo[q], 1)
            for kk in range(run_hi[q] - lo):
                k = lo + kk
                buf[j, k] = (f0[m, j, k] + f1[m - 1, j, k] + f2[m + 1, j, k] + f3[m, j - 1, k]
                             + f4[m, j + 1, k] + f5[m, j, k - 1] + f6[m, j, k + 1])
    for k in range(1, nz + 1):
        buf[0, k] = buf[ny, k] if per_y else buf[1, k]
        buf[ny + 1, k] = buf[1, k] if per_y else buf[ny, k]
    for j in range(0, ny + 2):
        buf[j, 0] = buf[j, nz] if per_z else buf[j, 1]
        buf[j, nz + 1] = buf[j, 1] if per_z else buf[j, nz]


@njit(parallel=True, cache=True, nogil=True)
def stream_collide_hybrid_fused(f0, f1, f2, f3, f4, f5, f6, g0, g1, g2, g3, g4, g5, g6, ux, uy,
                                uz, tau, fd_mask, beta, periodic, ring, run_ptr, run_lo, run_hi):
    """:func:`stream_collide_hybrid` with the concentration pull fused in: same equations
    (Zhang et al. hybrid regularisation, reference study App. A eqs. 30-33), same arithmetic
    (bitwise-identical results given the same ``c(t)``), one pass over the populations instead
    of two, and no stored concentration fields.

    The x-slices are split into ``ring.shape[0]`` contiguous chunks (one per thread); each chunk
    walks its slices in order, keeping ``c(t+1)`` of slices ``i - 1, i, i + 1`` in its own
    three-slice ring buffer (computed one slice ahead, so each slice is pulled once per chunk and
    read from cache for the centred differences). Domain-halo slices follow
    :func:`fill_scalar_halo` (periodic copy, or the boundary value).

    ``c(t)`` for the time derivative is ``sum_i g*_i(x, t)`` of the planes read (the collision
    conserves ``c``), from cache lines the pull touches anyway. At nodes with a cut link the
    membrane condition has overwritten one of those planes, so the sum is not ``c(t)`` there;
    those nodes have ``fd_mask = 0``, where the finite-difference moment has weight 0.

    Parameters
    ----------
    f0..f6, g0..g6, ux, uy, uz, tau, fd_mask, beta
        As in :func:`stream_collide_hybrid`.
    periodic : bool (3,)
        Periodic axes.
    ring : ndarray (nchunks, 3, ny + 2, nz + 2)
        Work buffer (same dtype as the populations).
    run_ptr, run_lo, run_hi : int64 ndarray
        Fluid runs, as in :func:`stream_collide_bgk`: only fluid nodes are pulled and collided.
    """
    nx = f0.shape[0] - 2
    ny = f0.shape[1] - 2
    nz = f0.shape[2] - 2
    nch = ring.shape[0]
    size = (nx + nch - 1) // nch
    per_x = periodic[0]
    per_y = periodic[1]
    per_z = periodic[2]
    half, one, eighth, cs2, omb, quarter = _constants(f0, beta)
    kc = (half, one, eighth, cs2)
    for ch in prange(nch):
        i0 = 1 + ch * size
        i1 = min(nx, i0 + size - 1)
        if i0 > nx:
            continue
        buf = ring[ch]
        for m in range(i0 - 1, i0 + 1):
            mm = m
            if m == 0:
                mm = nx if per_x else 1
            _pull_slice(f0, f1, f2, f3, f4, f5, f6, mm, buf[m % 3], per_y, per_z, run_ptr,
                        run_lo, run_hi)
        for i in range(i0, i1 + 1):
            m = i + 1
            mm = m
            if m == nx + 1:
                mm = 1 if per_x else nx
            _pull_slice(f0, f1, f2, f3, f4, f5, f6, mm, buf[m % 3], per_y, per_z, run_ptr,
                        run_lo, run_hi)
            cm = buf[(i - 1) % 3]
            c0 = buf[i % 3]
            cp = buf[(i + 1) % 3]
            for j in range(1, ny + 1):
                r = (i - 1) * ny + j - 1
                for q in range(run_ptr[r], run_ptr[r + 1]):
                    # written as lo + kk with lo = max(., 1): range(lo, hi) does not vectorise
                    # (measured 3x slower)
                    lo = max(run_lo[q], 1)
                    for kk in range(run_hi[q] - lo):
                        k = lo + kk
                        a1 = f1[i - 1, j, k]
                        a2 = f2[i + 1, j, k]
                        a3 = f3[i, j - 1, k]
                        a4 = f4[i, j + 1, k]
                        a5 = f5[i, j, k - 1]
                        a6 = f6[i, j, k + 1]
                        c = c0[j, k]
                        cprev = (f0[i, j, k] + f1[i, j, k] + f2[i, j, k] + f3[i, j, k]
                                 + f4[i, j, k] + f5[i, j, k] + f6[i, j, k])
                        t = tau[i - 1, j - 1, k - 1]
                        ux_ = ux[i - 1, j - 1, k - 1]
                        uy_ = uy[i - 1, j - 1, k - 1]
                        uz_ = uz[i - 1, j - 1, k - 1]
                        bl = one - omb * fd_mask[i - 1, j - 1, k - 1]
                        e, mx, my, mz = _hybrid_moment(
                            a1, a2, a3, a4, a5, a6, c, cprev, t, ux_, uy_, uz_, bl,
                            cp[j, k] - cm[j, k], c0[j + 1, k] - c0[j - 1, k],
                            c0[j, k + 1] - c0[j, k - 1], kc)
                        g0[i, j, k] = quarter * c
                        g1[i, j, k] = e + mx
                        g2[i, j, k] = e - mx
                        g3[i, j, k] = e + my
                        g4[i, j, k] = e - my
                        g5[i, j, k] = e + mz
                        g6[i, j, k] = e - mz


@dataclass(frozen=True)
class CollisionScheme:
    """An entry of the collision registry.

    Attributes
    ----------
    name : str
        Registry key (the case-file value).
    kernel : callable
        Fused stream-collide kernel.
    needs_density : bool
        Whether the kernel takes the hybrid arguments ``(fd_mask, beta, periodic, ring)`` (the
        registered hybrid kernel is :func:`stream_collide_hybrid_fused`).
    """

    name: str
    kernel: Callable
    needs_density: bool


#: Collision schemes by case-file name.
COLLISIONS = {
    "bgk": CollisionScheme("bgk", stream_collide_bgk, False),
    "hybrid": CollisionScheme("hybrid", stream_collide_hybrid_fused, True),
}
