"""Permeable-membrane conditions on the lattice links cut by the membrane, and the refill of nodes
that change side when the membrane moves.

Two schemes (registry ``MEMBRANE_SCHEMES``): ``link_flux`` (default, below: conservative, zero
leak) and ``gradient`` (:func:`apply_gradient`: Zhang & Misbah's reconstruction from the link-
midpoint gradient, extended to D3Q7; second-order in the wall position but not conservative).
Measurements and the choice of the default: docs/transport_membrane_bc.md.

Link-flux scheme
----------------
For a directed cut link from node ``x`` (side A) to ``y = x + c_q`` (side B, the other side of the
membrane), the population that ``x`` would pull from ``y`` across the membrane is replaced by

    g_{q'}(x, t+1) = g*_q(x, t) - c(x) (u_w . c_q) - F_xy,                                  (1)

a bounce-back on a wall moving with velocity ``u_w`` plus an exchanged flux ``F_xy``. The link
from the other side gets ``g_q(y, t+1) = g*_{q'}(y, t) + c(y) (u_w . c_q) + F_xy``, so at rest
(``u_w = 0``) the solute that ``x`` loses is exactly what ``y`` gains: total solute is conserved
to round-off, and with ``P = 0`` (``F = 0``) the scheme is a pure bounce-back, which moves no
solute across the membrane at all (zero leak by construction).

Coefficients for D3Q7 (c_s^2 = 1/4, w = 1/8). Wall term: a wall moving with ``u_w`` carries the
advective flux ``c u_w . c_q`` through the link; for the linear equilibrium the moving-wall
bounce-back correction ``2 w_q c (c_q . u_w)/c_s^2`` is ``2 (1/8) 4 c (c_q . u_w) = c (c_q . u_w)``
(for D3Q19/D2Q9, c_s^2 = 1/3, the same term gives the ``3 u'.c`` factors of the reference study's
eq. 18; here they become 4 w = 1/2 per population pair, i.e. the factor 1 above).
Flux term: the link stands for a unit lattice face normal to ``c_q``; the membrane flux
``j = P (c^- - c^+)`` along the unit normal ``n`` crosses that face as ``j |n . c_q|``, and the
links of the three axes cut per unit membrane area number ``|n_x|, |n_y|, |n_z|``, so the total
``sum_a |n_a| (j |n_a|) = j`` is the membrane flux. With piecewise-linear profiles along ``n``
(flux law eq. 16: ``D^- dc^-/dn = D^+ dc^+/dn = -j``) the node values are
``c(x) = c^- + j b |n_q| / D_x`` and ``c(y) = c^+ - j (1 - b) |n_q| / D_y`` (``b`` the distance
fraction from ``x`` to the cut), hence the series resistance

    F_xy = K (c(x) - c(y)),   K = P |n_q| / (1 + P |n_q| (b / D_x + (1 - b) / D_y)).       (2)

``K`` is symmetric in the two ends, so ``F_yx = -F_xy`` exactly. The time level is explicit
(``c`` at t from the post-collision populations, which conserve ``c``).

Accuracy: the wall sits at the half-way point of each cut link (staircase geometry), so the scheme
is first-order in the membrane position; ``b`` enters only through the resistance (2). The
measured errors against the analytic sphere series are in docs/validation/transport_sphere.md.

Moving membrane: a node whose flag flips gets the equilibrium at a concentration extrapolated
linearly from its neighbours on its new side that did not flip (as in Zhang & Misbah), and the
local velocity (:func:`refill_flipped`). Together with the wall term in (1) this is
conservative to first order (the solute the wall term removes from ``x`` while the membrane
crosses a cell is what the refilled node receives).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from numba import njit

__all__ = ["link_coefficients", "link_wall_velocity", "apply_link_flux", "apply_gradient", "refill_flipped", "REFILLS",
           "DEFAULT_SCHEME", "DEFAULT_REFILL",
           "MembraneScheme", "MEMBRANE_SCHEMES"]

_C = np.array([[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
              dtype=np.int64)


def link_coefficients(normal_q, b, perm, d_x, d_y):
    """Flux coefficient ``K`` of eq. (2) for each directed link (vectorised, set-up time only).

    Parameters
    ----------
    normal_q : ndarray (K,)
        ``|n . c_q|`` of each link.
    b : ndarray (K,)
        Distance fraction from the link's node to the cut.
    perm : ndarray (K,)
        Permeability of the crossed triangle.
    d_x, d_y : ndarray (K,)
        Diffusivities at the two ends (``inf`` or a large value drops that side's resistance).

    Returns
    -------
    ndarray (K,)
    """
    pn = perm * normal_q
    with np.errstate(divide="ignore"):
        res = b / d_x + (1.0 - b) / d_y
    return pn / (1.0 + pn * res)


@njit(cache=True, nogil=True)
def link_wall_velocity(v, triangles, tri, axis, sign):
    """Normal-to-the-link membrane velocity of each cut link: ``u_w = s (v_0 + v_1 + v_2)_a / 3``
    with ``v_k`` the velocities of the nodes of the cut triangle, ``a`` the link's axis and
    ``s`` its sign (the moving-wall term of the link flux)."""
    n = tri.shape[0]
    out = np.empty(n)
    for c in range(n):
        t = tri[c]
        a = axis[c]
        out[c] = sign[c] * (v[triangles[t, 0], a] + v[triangles[t, 1], a]
                            + v[triangles[t, 2], a]) / 3.0
    return out


@njit(cache=True, nogil=True)
def apply_link_flux(planes, nodes, dirs, coef, uwall, inside, values):
    """Overwrite, for every directed cut link, the population its node will pull across the
    membrane, with eq. (1) of the module docstring.

    The pulled value of link ``(x, q)`` is stored at ``planes[q'][x + c_q]``, which no other node
    reads; all new values are computed before any is written because the reverse link reads
    ``planes[q][x]``.

    Parameters
    ----------
    planes : tuple of 7 ndarray (nx + 2, ny + 2, nz + 2)
        Post-collision populations at t (modified in place).
    nodes : int64 (K, 3)
        Padded indices of the link's node ``x``.
    dirs : int64 (K,)
        D3Q7 direction ``q`` from ``x`` towards the other side.
    coef : float64 (K,)
        ``K`` of eq. (2).
    uwall : float64 (K,)
        ``u_w . c_q`` of the membrane at the link.
    inside : bool (K,)
        Whether ``x`` is inside (for the flux diagnostic).
    values : float64 (K,)
        Work array.

    Returns
    -------
    float
        Solute moved into the inside this step by the flux term, ``-sum_{x inside} F_xy``.
    """
    n = dirs.shape[0]
    inflow = 0.0
    for r in range(n):
        i = nodes[r, 0]
        j = nodes[r, 1]
        k = nodes[r, 2]
        q = dirs[r]
        i2 = i + _C[q, 0]
        j2 = j + _C[q, 1]
        k2 = k + _C[q, 2]
        cx = 0.0
        cy = 0.0
        for p in range(7):
            cx += planes[p][i, j, k]
            cy += planes[p][i2, j2, k2]
        flux = coef[r] * (cx - cy)
        values[r] = planes[q][i, j, k] - cx * uwall[r] - flux
        if inside[r]:
            inflow -= flux
    for r in range(n):
        q = dirs[r]
        qo = q + 1 if q % 2 == 1 else q - 1
        planes[qo][nodes[r, 0] + _C[q, 0], nodes[r, 1] + _C[q, 1], nodes[r, 2] + _C[q, 2]] = values[r]
    return inflow


@njit(cache=True, nogil=True)
def _node_c(planes, i, j, k):
    v = 0.0
    for p in range(7):
        v += planes[p][i + 1, j + 1, k + 1]
    return v


@njit(cache=True, nogil=True)
def _usable(changed, new_flags, side, a, b, c):
    nx, ny, nz = new_flags.shape
    if a < 0 or b < 0 or c < 0 or a >= nx or b >= ny or c >= nz:
        return False
    return new_flags[a, b, c] == side and not changed[a, b, c]


#: How :func:`refill_flipped` estimates a flipped node's concentration from its new side.
REFILLS = ("linear", "nearest")
#: The membrane scheme and the refill a solver or a case takes when it names none.
DEFAULT_SCHEME, DEFAULT_REFILL = "link_flux", "linear"


@njit(cache=True, nogil=True)
def refill_flipped(planes, flipped, changed, new_flags, ux, uy, uz, linear=True):
    """Give nodes that changed side the equilibrium ``g_i = w_i c (1 + 4 c_i . u)`` at a
    concentration interpolated from their new side.

    For every lattice direction ``p`` whose neighbour ``x + c_p`` is on the new side and did not
    change side, the estimate is (``linear``) the linear extrapolation
    ``2 c(x + c_p) - c(x + 2 c_p)`` when ``x + 2 c_p`` qualifies too, else (and always with
    ``linear`` False, the ``"nearest"`` refill) ``c(x + c_p)``; ``c`` is the mean of the
    estimates (the node's own value if it has no such neighbour). The linear estimate is
    second order but makes new extrema: where the solute that entered through the membrane
    piles up in a layer against it, each refill at the front of a moving cell extrapolates
    beyond the layer's peak, and a cell that travels far at a high ``U/D`` gains solute that
    never crossed the membrane, exponentially at 32 across in the cross-slot
    (docs/transport_membrane_bc.md, "Moving membrane over long distances"). The nearest
    estimate is first order and bounded by its neighbours' values.

    Parameters
    ----------
    planes : tuple of 7 ndarray (nx + 2, ny + 2, nz + 2)
        Post-collision populations (modified in place).
    flipped : int64 (F, 3)
        Interior indices of the nodes whose flag changed.
    changed : bool (nx, ny, nz)
        True at those nodes.
    new_flags : bool (nx, ny, nz)
        Flags after the move.
    ux, uy, uz : ndarray (nx, ny, nz)
        Velocity.
    linear : bool
        Linear extrapolation (the ``"linear"`` refill) or the neighbours' values
        (``"nearest"``).
    """
    cs = np.empty(flipped.shape[0])
    for r in range(flipped.shape[0]):
        i = flipped[r, 0]
        j = flipped[r, 1]
        k = flipped[r, 2]
        side = new_flags[i, j, k]
        total = 0.0
        cnt = 0
        for p in range(1, 7):
            a = i + _C[p, 0]
            b = j + _C[p, 1]
            c = k + _C[p, 2]
            if not _usable(changed, new_flags, side, a, b, c):
                continue
            v = _node_c(planes, a, b, c)
            if linear and _usable(changed, new_flags, side, a + _C[p, 0], b + _C[p, 1], c + _C[p, 2]):
                v = 2.0 * v - _node_c(planes, a + _C[p, 0], b + _C[p, 1], c + _C[p, 2])
            total += v
            cnt += 1
        cs[r] = total / cnt if cnt > 0 else _node_c(planes, i, j, k)
    for r in range(flipped.shape[0]):
        i = flipped[r, 0]
        j = flipped[r, 1]
        k = flipped[r, 2]
        c = cs[r]
        u0 = ux[i, j, k]
        u1 = uy[i, j, k]
        u2 = uz[i, j, k]
        planes[0][i + 1, j + 1, k + 1] = 0.25 * c
        planes[1][i + 1, j + 1, k + 1] = 0.125 * c + 0.5 * c * u0
        planes[2][i + 1, j + 1, k + 1] = 0.125 * c - 0.5 * c * u0
        planes[3][i + 1, j + 1, k + 1] = 0.125 * c + 0.5 * c * u1
        planes[4][i + 1, j + 1, k + 1] = 0.125 * c - 0.5 * c * u1
        planes[5][i + 1, j + 1, k + 1] = 0.125 * c + 0.5 * c * u2
        planes[6][i + 1, j + 1, k + 1] = 0.125 * c - 0.5 * c * u2


@njit(cache=True, nogil=True)
def _pc(planes, i, j, k):
    """``c = sum_i g*_i`` at padded index (i, j, k) (collision conserves c, so this is c(t))."""
    return (planes[0][i, j, k] + planes[1][i, j, k] + planes[2][i, j, k] + planes[3][i, j, k]
            + planes[4][i, j, k] + planes[5][i, j, k] + planes[6][i, j, k])


@njit(cache=True, nogil=True)
def _side(flags, side, i, j, k):
    """Whether padded index (i, j, k) is an interior node on side ``side``."""
    nx, ny, nz = flags.shape
    if i < 1 or j < 1 or k < 1 or i > nx or j > ny or k > nz:
        return False
    return flags[i - 1, j - 1, k - 1] == side


@njit(cache=True, nogil=True)
def _node_gradient(planes, flags, side, i, j, k, out):
    """``grad c`` at padded node (i, j, k) from nodes on its own side only.

    Per axis: centred ``(c_+ - c_-)/2`` when both neighbours are on the side, else the one-sided
    second-order ``+-(-3 c_0 + 4 c_1 - c_2)/2`` (first-order ``+-(c_1 - c_0)`` without a second
    node), 0 with no neighbour on the side.
    """
    c0 = _pc(planes, i, j, k)
    for a in range(3):
        e0 = _C[2 * a + 1, 0]
        e1 = _C[2 * a + 1, 1]
        e2 = _C[2 * a + 1, 2]
        sp = _side(flags, side, i + e0, j + e1, k + e2)
        sm = _side(flags, side, i - e0, j - e1, k - e2)
        if sp and sm:
            out[a] = 0.5 * (_pc(planes, i + e0, j + e1, k + e2) - _pc(planes, i - e0, j - e1, k - e2))
        elif sp or sm:
            s = 1 if sp else -1
            c1 = _pc(planes, i + s * e0, j + s * e1, k + s * e2)
            if _side(flags, side, i + 2 * s * e0, j + 2 * s * e1, k + 2 * s * e2):
                c2 = _pc(planes, i + 2 * s * e0, j + 2 * s * e1, k + 2 * s * e2)
                out[a] = s * 0.5 * (-3.0 * c0 + 4.0 * c1 - c2)
            else:
                out[a] = s * (c1 - c0)
        else:
            out[a] = 0.0


@njit(cache=True, nogil=True)
def apply_gradient(planes, flags, nodes, dirs, bfrac, nu, perm, dnode, cfix, uwall, inside,
                   values):
    """Zhang & Misbah's gradient reconstruction, extended to D3Q7 (c_s^2 = 1/4): overwrite, for
    every directed cut link ``(x, q)``, the population ``x`` will pull across the membrane.

    With ``u_q = u_w . c_q`` (``c_q`` is a unit vector on D3Q7) and ``D = D_x``::

        g_{q'}(x, t+1) = [(1 - 4 u_q) g*_q(x, t) + D dc/dc_q|_M] / (1 + 4 u_q)          (G1)

    (the reference study's eq. 18 with its ``3 u'.c`` -> ``u'.c / c_s^2 = 4 u'.c``; derivation
    in docs/transport_membrane_bc.md, "Gradient scheme"). The midpoint derivative is

        dc/dc_q|_M = c_q . G_t + (c_q . nu) (dc/dnu|_M - nu . G_t),
        G_t = 3/2 grad c(x) - 1/2 grad c(x - c_q)                                        (G2)

    (tangential part: linear extrapolation to ``M = x + c_q/2``, eq. 21 of the study), and

        dc/dnu|_M = alpha + (1/2 - b)(nu . grad c(x) - nu . grad c(x - c_q))   (b <= 1/2)
                  = alpha / (2 b) + (1 - 1/(2 b)) nu . grad c(x)                (b > 1/2)   (G3)

    with the Neumann value from the flux law (reference eq. 16), ``nu`` the unit normal pointing
    from x's side to the other side, ``c_w`` the wall values extrapolated linearly along the link
    from each side (``c_w^x = c(x) + b (c(x) - c(x - c_q))``,
    ``c_w^y = c(y) + (1 - b)(c(y) - c(y + c_q))``, or the reservoir value ``cfix``)::

        alpha = dc/dnu|_wall = -P (c_w^x - c_w^y) / D_x.                                   (G4)

    Node gradients: :func:`_node_gradient` (own side only). Source: Zhang & Misbah, Computers &
    Fluids 188, 46-59 (2019); Lu, Yu & Sui, Soft Matter 20, 4057 (2024), eqs. 18-21.

    Parameters
    ----------
    planes : tuple of 7 ndarray (nx + 2, ny + 2, nz + 2)
        Post-collision populations at t (modified in place).
    flags : bool ndarray (nx, ny, nz)
        Inside flags.
    nodes, dirs, uwall, inside, values
        As in :func:`apply_link_flux`.
    bfrac : float64 (K,)
        Distance fraction from x to the cut.
    nu : float64 (K, 3)
        Unit normal from x's side to the other side.
    perm : float64 (K,)
        Permeability of the crossed triangle.
    dnode : float64 (K,)
        Diffusivity at x.
    cfix : float64 (K,)
        Concentration held on the other side (reservoir), NaN to extrapolate.

    Returns
    -------
    float
        Diffusive solute moved into the inside this step (sum over inside links of
        ``g_{q'} - g*_q + c_M u_q``, ``c_M = 4 (g_{q'} + g*_q)``).
    """
    n = dirs.shape[0]
    gx = np.empty(3)
    gb = np.empty(3)
    inflow = 0.0
    for r in range(n):
        i = nodes[r, 0]
        j = nodes[r, 1]
        k = nodes[r, 2]
        q = dirs[r]
        e0 = _C[q, 0]
        e1 = _C[q, 1]
        e2 = _C[q, 2]
        side = inside[r]
        b = bfrac[r]
        cx = _pc(planes, i, j, k)
        _node_gradient(planes, flags, side, i, j, k, gx)
        if _side(flags, side, i - e0, j - e1, k - e2):
            cwx = cx + b * (cx - _pc(planes, i - e0, j - e1, k - e2))
            _node_gradient(planes, flags, side, i - e0, j - e1, k - e2, gb)
        else:
            cwx = cx
            gb[0] = gx[0]
            gb[1] = gx[1]
            gb[2] = gx[2]
        if np.isnan(cfix[r]):
            cy = _pc(planes, i + e0, j + e1, k + e2)
            if _side(flags, not side, i + 2 * e0, j + 2 * e1, k + 2 * e2):
                cwy = cy + (1.0 - b) * (cy - _pc(planes, i + 2 * e0, j + 2 * e1, k + 2 * e2))
            else:
                cwy = cy
        else:
            cwy = cfix[r]
        d = dnode[r]
        alpha = -perm[r] * (cwx - cwy) / d
        n0 = nu[r, 0]
        n1 = nu[r, 1]
        n2 = nu[r, 2]
        t0 = 1.5 * gx[0] - 0.5 * gb[0]
        t1 = 1.5 * gx[1] - 0.5 * gb[1]
        t2 = 1.5 * gx[2] - 0.5 * gb[2]
        dnx = n0 * gx[0] + n1 * gx[1] + n2 * gx[2]
        if b <= 0.5:
            dnm = alpha + (0.5 - b) * (dnx - (n0 * gb[0] + n1 * gb[1] + n2 * gb[2]))
        else:
            dnm = alpha / (2.0 * b) + (1.0 - 0.5 / b) * dnx
        nq = n0 * e0 + n1 * e1 + n2 * e2
        dq = (e0 * t0 + e1 * t1 + e2 * t2) + nq * (dnm - (n0 * t0 + n1 * t1 + n2 * t2))
        uq = uwall[r]
        gq = planes[q][i, j, k]
        v = ((1.0 - 4.0 * uq) * gq + d * dq) / (1.0 + 4.0 * uq)
        values[r] = v
        if side:
            inflow += v - gq + 4.0 * (v + gq) * uq
    for r in range(n):
        q = dirs[r]
        qo = q + 1 if q % 2 == 1 else q - 1
        planes[qo][nodes[r, 0] + _C[q, 0], nodes[r, 1] + _C[q, 1], nodes[r, 2] + _C[q, 2]] = values[r]
    return inflow


@dataclass(frozen=True)
class MembraneScheme:
    """An entry of the membrane-scheme registry.

    Attributes
    ----------
    name : str
        Registry key (the case-file value).
    kernel : callable
        ``kernel(planes, *args) -> inflow``; the solver builds ``args`` per scheme
        (:meth:`transport_lbm.solver.TransportSolver.set_membrane`).
    conservative : bool
        Whether the scheme conserves solute exactly at rest (antisymmetric link exchange).
    """

    name: str
    kernel: Callable
    conservative: bool


#: Membrane schemes by case-file name.
MEMBRANE_SCHEMES = {
    "link_flux": MembraneScheme("link_flux", apply_link_flux, True),
    "gradient": MembraneScheme("gradient", apply_gradient, False),
}
