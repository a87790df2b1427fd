"""Small hand-written kernels run around the bulk step: periodic ghost layers and boundary fills.

All take the population buffer as a 2-D view ``F2[q, p]`` (plane q, padded flat index
p = (i * nyp + j) * nzp + k) and run serially: they touch O(surface) entries.
"""

import numpy as np
from numba import njit, prange

from ..lattice import D3Q19

# numba freezes global arrays into the compiled code as constants: the fill's 19-direction
# loops then unroll with the velocities and weights known (1.4x faster than with them passed
# as arguments, the same bits)
_C = np.ascontiguousarray(D3Q19.c, dtype=np.int64)
_W = np.ascontiguousarray(D3Q19.w, dtype=np.float64)
_OPP = np.ascontiguousarray(D3Q19.opposite, dtype=np.int64)


@njit(cache=True, nogil=True, parallel=True)
def ghost_fill(F2, nxp, nyp, nzp, axis, slots_hi, slots_lo):
    """Copy periodic images into the ghost layers along ``axis`` for the slots the odd step reads.

    High ghost (index n+1) slot i with c_i[axis] = +1 gets interior index 1; low ghost (0)
    slot i with c_i[axis] = -1 gets interior index n. Run axis 0, 1, 2 in order over the full
    padded extent of the other axes so edges and corners end up right.
    """
    dims = (nxp, nyp, nzp)
    n = dims[axis] - 2
    a_dims = (nyp, nzp) if axis == 0 else ((nxp, nzp) if axis == 1 else (nxp, nyp))
    for u in prange(a_dims[0]):
        for v in range(a_dims[1]):
            for side in range(2):
                dst = n + 1 if side == 0 else 0
                src = 1 if side == 0 else n
                if axis == 0:
                    pd = (dst * nyp + u) * nzp + v
                    ps = (src * nyp + u) * nzp + v
                elif axis == 1:
                    pd = (u * nyp + dst) * nzp + v
                    ps = (u * nyp + src) * nzp + v
                else:
                    pd = (u * nyp + v) * nzp + dst
                    ps = (u * nyp + v) * nzp + src
                slots = slots_hi if side == 0 else slots_lo
                for s in slots:
                    F2[s, pd] = F2[s, ps]


@njit(cache=True, nogil=True, parallel=True)
def ghost_fold(F2, nxp, nyp, nzp, axis, slots_hi, slots_lo):
    """Move what the odd step pushed into the ghost layers back onto the periodic images.

    The reverse of :func:`ghost_fill`: slot i (c_i[axis] = +1) at n+1 goes to 1, slot i
    (c_i[axis] = -1) at 0 goes to n. Axis 0, 1, 2 in order.
    """
    dims = (nxp, nyp, nzp)
    n = dims[axis] - 2
    a_dims = (nyp, nzp) if axis == 0 else ((nxp, nzp) if axis == 1 else (nxp, nyp))
    for u in prange(a_dims[0]):
        for v in range(a_dims[1]):
            for side in range(2):
                src = n + 1 if side == 0 else 0
                dst = 1 if side == 0 else n
                if axis == 0:
                    pd = (dst * nyp + u) * nzp + v
                    ps = (src * nyp + u) * nzp + v
                elif axis == 1:
                    pd = (u * nyp + dst) * nzp + v
                    ps = (u * nyp + src) * nzp + v
                else:
                    pd = (u * nyp + v) * nzp + dst
                    ps = (u * nyp + v) * nzp + src
                slots = slots_hi if side == 0 else slots_lo
                for s in slots:
                    F2[s, pd] = F2[s, ps]


@njit(cache=True, nogil=True)
def copy_entries(F2, slot, src, dst):
    """F2[slot[n], dst[n]] = F2[slot[n], src[n]]: refresh periodic ghost images of entries the
    fills wrote after the bulk kernel had already filled that row's z ghosts."""
    for n in range(slot.shape[0]):
        F2[slot[n], dst[n]] = F2[slot[n], src[n]]


@njit(cache=True, nogil=True, inline="always")
def _bouzidi_link(F2, odd_next, i, ib, x, s, xm, bo, be, ca, cb, cc):
    """One wall link of :func:`bouzidi_fill` (shared by the serial and parallel loops), given
    its entries and coefficients as scalars: an inlined helper that takes the eleven link
    arrays costs 15x more in a serial loop (their reference counts, per link), not in prange."""
    if odd_next:
        F2[i, s] = ca * F2[ib, x] + cb * F2[ib, bo] + cc * F2[i, x]
    else:
        F2[ib, x] = ca * F2[i, s] + cb * F2[i, be] + cc * F2[ib, xm]


@njit(cache=True, nogil=True)
def bouzidi_fill(F2, odd_next, dirs, opp, px, ps, pxm, pbo, pbe, ca, cb, cc):
    r"""Interpolated bounce-back for the wall links (coefficients from
    :func:`flow_lbm.boundaries.prepare_links`).

    For the link from fluid node x along c_i to the wall at x + q c_i, the population that
    enters x along -c_i is ``f_ibar(x) = ca A + cb B + cc C`` with A = f*_i(x),
    B = f*_i(x - c_i), C = f*_ibar(x) (post-collision). Default, central linear interpolation
    (Ginzburg & d'Humieres, Phys. Rev. E 68, 066614, 2003): ca = 1,
    cb = -cc = (1 - 2q)/(1 + 2q); or Bouzidi, Firdaouss & Lallemand (Phys. Fluids 13, 3452,
    2001): q < 1/2: f_ibar(x) = 2q A + (1 - 2q) B, q >= 1/2: A/(2q) + (2q - 1)/(2q) C. q = 1/2
    is half-way bounce-back (ca = 1, cb = cc = 0); without a fluid node at x - c_i, q < 1/2
    falls back to half-way and q >= 1/2 to the second BFL form. B is read at ``pbo`` / ``pbe`` (odd_next / not): x - c_i's entry
    when that node is fluid, otherwise an entry a fluid node wrote (cb = 0 then, and a solid
    node's value, which nothing keeps finite, must not enter even as 0 * B).

    ``odd_next`` True: the state is the even step's output (f*_i(y) in slot ibar at y);
    the value goes to slot i at s = x + c_i where the odd step pulls it.
    False: the state is the odd step's output (f*_i(y) pushed to slot i at y + c_i); the
    value goes to slot ibar at x where the even step reads it.
    """
    for n in range(dirs.shape[0]):
        i = dirs[n]
        _bouzidi_link(F2, odd_next, i, opp[i], px[n], ps[n], pxm[n], pbo[n], pbe[n], ca[n], cb[n],
                      cc[n])


@njit(cache=True, nogil=True, parallel=True)
def bouzidi_fill_par(F2, odd_next, dirs, opp, px, ps, pxm, pbo, pbe, ca, cb, cc):
    """Parallel twin of :func:`bouzidi_fill` (every link writes its own target)."""
    for n in prange(dirs.shape[0]):
        i = dirs[n]
        _bouzidi_link(F2, odd_next, i, opp[i], px[n], ps[n], pxm[n], pbo[n], pbe[n], ca[n], cb[n],
                      cc[n])


@njit(cache=True, nogil=True, inline="always")
def _nee_node(F2, odd_next, b, f, ff, R, Rff, T, ub, rhob_n, mode_n, n):
    """One face node ``n`` of :func:`nee_fill` (shared by the serial and parallel loops): its
    entries ``b, f, ff``, ``rhob_n`` and ``mode_n`` as scalars (fewer arrays into an inlined
    helper: 1.35x faster in the serial loop, see :func:`_bouzidi_link`)."""
    c, w, opp = _C, _W, _OPP
    Q = 19
    rf = 0.0
    jx = 0.0
    jy = 0.0
    jz = 0.0
    for i in range(Q):
        v = F2[opp[i], f] if odd_next else F2[i, R[n, i]]
        rf += v
        jx += v * c[i, 0]
        jy += v * c[i, 1]
        jz += v * c[i, 2]
    rff = 0.0
    for i in range(Q):
        rff += F2[opp[i], ff] if odd_next else F2[i, Rff[n, i]]
    ufx, ufy, ufz = jx / rf, jy / rf, jz / rf
    if mode_n == 0:
        rb = 2.0 * rf - rff
        ubx, uby, ubz = ub[n, 0], ub[n, 1], ub[n, 2]
    elif mode_n == 3:
        rb = 2.0 * rf - rff
        sc = rhob_n / rb
        ubx, uby, ubz = sc * ub[n, 0], sc * ub[n, 1], sc * ub[n, 2]
    elif mode_n == 1:
        rb = rhob_n
        ubx, uby, ubz = ufx, ufy, ufz
    else:
        rb = rf
        ubx, uby, ubz = ufx, ufy, ufz
    usf = 1.5 * (ufx * ufx + ufy * ufy + ufz * ufz)
    usb = 1.5 * (ubx * ubx + uby * uby + ubz * ubz)
    for i in range(Q):
        cuf = 3.0 * (c[i, 0] * ufx + c[i, 1] * ufy + c[i, 2] * ufz)
        cub = 3.0 * (c[i, 0] * ubx + c[i, 1] * uby + c[i, 2] * ubz)
        eb = w[i] * rb * (1.0 + cub + 0.5 * cub * cub - usb)
        ef = w[i] * rf * (1.0 + cuf + 0.5 * cuf * cuf - usf)
        v = F2[opp[i], f] if odd_next else F2[i, R[n, i]]
        val = eb + v - ef
        if odd_next:
            F2[opp[i], b] = val
        else:
            F2[i, T[n, i]] = val


@njit(cache=True, nogil=True)
def nee_fill(F2, odd_next, pb, pf, pff, R, Rff, T, ub, rhob, mode):
    r"""Non-equilibrium extrapolation (Guo, Zheng & Shi, Chin. Phys. 11, 366, 2002).

    Boundary node b with inner neighbour f along the inward normal:
    f*_i(b) = f^eq_i(rho_b, u_b) + [f*_i(f) - f^eq_i(rho_f, u_f)], with rho_f, u_f the
    moments of f*(f). mode 0 (velocity inlet): u_b prescribed, rho_b = 2 rho_f - rho_ff
    extrapolated linearly from the next two nodes inward (Guo et al. take rho_b = rho_f; that
    zeroth-order value misses the pressure gradient and the inlet then passes a flow rate short
    by ~ (G/2) per node, i.e. by ~ 3.6 nu / a^2 relative in a square duct of half-width a);
    mode 1 (pressure outlet): rho_b prescribed, u_b = u_f; mode 2 (extrapolation outlet):
    rho_b = rho_f, u_b = u_f, i.e. f*(b) = f*(f); mode 3 (mass-flux opening, inlet or
    outlet): rho_b = 2 rho_f - rho_ff as mode 0 and the momentum prescribed,
    rho_b u_b = rhob ub, i.e. u_b = rhob ub / rho_b. With equal rhob int ub . n at every
    opening, what enters leaves (to the O(h^2) flux errors of the fill); mode 0 at all
    openings passes rho_in Q in and rho_out Q out, and the pressure drop rho_in > rho_out
    makes the mass grow without bound.

    ``odd_next`` True: read slot ibar at f, write slot ibar at b (local, post-even layout).
    False: read slot i at R[n, i] (= f + c_i) (and Rff for ff), write slot i at T[n, i] (= b + c_i).
    """
    for n in range(pb.shape[0]):
        _nee_node(F2, odd_next, pb[n], pf[n], pff[n], R, Rff, T, ub, rhob[n], mode[n], n)


@njit(cache=True, nogil=True, parallel=True)
def nee_fill_par(F2, odd_next, pb, pf, pff, R, Rff, T, ub, rhob, mode):
    """Parallel twin of :func:`nee_fill` (every face node writes its own targets)."""
    for n in prange(pb.shape[0]):
        _nee_node(F2, odd_next, pb[n], pf[n], pff[n], R, Rff, T, ub, rhob[n], mode[n], n)
