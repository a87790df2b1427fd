"""Helfrich bending (the study's eqn (6), spontaneous curvature c0 = 0), discrete and variational.

Discrete energy (area-gradient form of the cotangent mean-curvature normal):

    E_b = (k_c/2) sum_i |g_i|**2 / A_i,   g_i = dA/dx_i = sum_{t ni i} (1/2) nhat_t x V_{t,i},

A the total area, V_{t,i} = x_{i+2} - x_{i+1} the edge of t opposite node i, A_i the barycentric
area A_i = sum_t A_{t,i} with the circumcentric (Voronoi) share of each triangle,
A_{t,a} = Q_a / (32 A_t), Q_a = L_a (L_{a+1} + L_{a+2}) - (L_{a+1} - L_{a+2})**2, L_c = |V_c|**2,
i.e. (1/8) sum_j (cot a_ij + cot b_ij) |x_i - x_j|**2 (Meyer et al.'s Voronoi area; it equals A_t/3
per corner on equilateral triangles, and unlike the barycentric area it keeps the curvature estimate
consistent at irregular (valence 4 or 5) nodes, where the barycentric choice leaves an O(k_c)
spurious point force that does not vanish with refinement). Since dA/dx_i = (1/2) sum_j (cot a_ij + cot b_ij)(x_i - x_j)
is the cotangent Laplacian of the position (Meyer, Desbrun, Schroeder & Barr 2003), g_i / A_i is the
discrete mean-curvature normal 2 H n and E_b -> (k_c/2) int (2H)**2 dA; on a sphere 8 pi k_c.

The force is the EXACT gradient of E_b (no approximation): with u_i = k_c g_i / A_i,
s_i = (k_c/2) |g_i|**2 / A_i**2, and per triangle m = sum_a V_a x u_a, m_perp = m - (m.nhat) nhat,

    dE_b/dx_b = sum_t { (1/2) [ (m_perp x V_b)/|n| + (u_{b+1} - u_{b+2}) x nhat ]
                        - sum_a s_a dA_{t,a}/dx_b },
    dA_{t,a}/dx_b = sum_c (dQ_a/dL_c) dL_c/dx_b / (32 A_t) - Q_a/(32 A_t**2) (1/2) nhat x V_b,
    dL_c/dx_b = 2 V_c (delta_{b,c+2} - delta_{b,c+1}),

derived from dE_b = sum_i u_i . dg_i - sum_i s_i dA_i and (1/2) sum_a u_a . (nhat x V_a) = nhat . m / 2.
Returned force on the fluid: f = -dE_b/dx. Tested against finite differences (tests/membrane). Valid while every
node's Voronoi area stays positive (meshes without strongly obtuse triangles); the solver checks it.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["bending_forces", "bending_energy_numpy", "bending_forces_numpy"]


@njit(cache=True, nogil=True)
def _tri_geom(x, tri, t, V):
    """Edge vectors V[c] opposite corner c and squared lengths V[3, c]; returns (n, |n|)."""
    for c in range(3):
        ib = tri[t, (c + 1) % 3]
        ic = tri[t, (c + 2) % 3]
        for k in range(3):
            V[c, k] = x[ic, k] - x[ib, k]
        V[3, c] = V[c, 0] ** 2 + V[c, 1] ** 2 + V[c, 2] ** 2
    # n = (x1 - x0) x (x2 - x0) = V2 x (-V1)
    nx = -(V[2, 1] * V[1, 2] - V[2, 2] * V[1, 1])
    ny = -(V[2, 2] * V[1, 0] - V[2, 0] * V[1, 2])
    nz = -(V[2, 0] * V[1, 1] - V[2, 1] * V[1, 0])
    return nx, ny, nz, np.sqrt(nx * nx + ny * ny + nz * nz)


@njit(cache=True, nogil=True)
def bending_forces(x, tri, k_c, work_g, work_a, work_v, out_f):
    """Add the bending force -dE_b/dx to out_f (N, 3); return E_b (energy and force in the module
    docstring).

    work_g (N, 3), work_a (N,) and work_v (4, 3) are caller-owned scratch arrays (no allocation
    per step).
    Returns -1.0 if a node's Voronoi area is not positive (the caller raises).
    """
    n_nodes = x.shape[0]
    V = work_v
    L = work_v[3]
    for i in range(n_nodes):
        work_g[i, 0] = 0.0
        work_g[i, 1] = 0.0
        work_g[i, 2] = 0.0
        work_a[i] = 0.0
    m_t = tri.shape[0]
    for t in range(m_t):
        nx, ny, nz, ln = _tri_geom(x, tri, t, V)
        hx = 0.5 * nx / ln; hy = 0.5 * ny / ln; hz = 0.5 * nz / ln
        inv32a = 1.0 / (16.0 * ln)
        for a in range(3):
            ia = tri[t, a]
            vx = V[a, 0]; vy = V[a, 1]; vz = V[a, 2]
            work_g[ia, 0] += hy * vz - hz * vy
            work_g[ia, 1] += hz * vx - hx * vz
            work_g[ia, 2] += hx * vy - hy * vx
            l0 = L[a]; l1 = L[(a + 1) % 3]; l2 = L[(a + 2) % 3]
            work_a[ia] += (l0 * (l1 + l2) - (l1 - l2) ** 2) * inv32a
    energy = 0.0
    for i in range(n_nodes):
        ai = work_a[i]
        if not ai > 0.0:
            return -1.0
        g2 = work_g[i, 0] ** 2 + work_g[i, 1] ** 2 + work_g[i, 2] ** 2
        energy += 0.5 * k_c * g2 / ai
        work_g[i, 0] *= k_c / ai  # now u_i
        work_g[i, 1] *= k_c / ai
        work_g[i, 2] *= k_c / ai
        work_a[i] = 0.5 * k_c * g2 / (ai * ai)  # now s_i
    for t in range(m_t):
        nx, ny, nz, ln = _tri_geom(x, tri, t, V)
        hx = nx / ln; hy = ny / ln; hz = nz / ln
        area = 0.5 * ln
        mx = 0.0; my = 0.0; mz = 0.0
        for a in range(3):
            ia = tri[t, a]
            ux = work_g[ia, 0]; uy = work_g[ia, 1]; uz = work_g[ia, 2]
            mx += V[a, 1] * uz - V[a, 2] * uy
            my += V[a, 2] * ux - V[a, 0] * uz
            mz += V[a, 0] * uy - V[a, 1] * ux
        mn = mx * hx + my * hy + mz * hz
        mx -= mn * hx; my -= mn * hy; mz -= mn * hz
        # Voronoi-area terms: alpha_c = sum_a s_a dQ_a/dL_c / (32 A), beta = -sum_a s_a Q_a / (32 A^2)
        al0 = 0.0; al1 = 0.0; al2 = 0.0; beta = 0.0
        for a in range(3):
            sa = work_a[tri[t, a]]
            l0 = L[a]; l1 = L[(a + 1) % 3]; l2 = L[(a + 2) % 3]
            q = l0 * (l1 + l2) - (l1 - l2) ** 2
            d0 = l1 + l2
            d1 = l0 - 2.0 * (l1 - l2)
            d2 = l0 + 2.0 * (l1 - l2)
            beta -= sa * q
            if a == 0:
                al0 += sa * d0; al1 += sa * d1; al2 += sa * d2
            elif a == 1:
                al1 += sa * d0; al2 += sa * d1; al0 += sa * d2
            else:
                al2 += sa * d0; al0 += sa * d1; al1 += sa * d2
        c32 = 1.0 / (32.0 * area)
        al0 *= c32; al1 *= c32; al2 *= c32
        beta *= c32 / area
        for b in range(3):
            ib0 = tri[t, b]
            ib1 = tri[t, (b + 1) % 3]
            ib2 = tri[t, (b + 2) % 3]
            b1 = (b + 1) % 3
            b2 = (b + 2) % 3
            alb1 = al0 if b1 == 0 else (al1 if b1 == 1 else al2)
            alb2 = al0 if b2 == 0 else (al1 if b2 == 1 else al2)
            vx = V[b, 0]; vy = V[b, 1]; vz = V[b, 2]
            dux = work_g[ib1, 0] - work_g[ib2, 0]
            duy = work_g[ib1, 1] - work_g[ib2, 1]
            duz = work_g[ib1, 2] - work_g[ib2, 2]
            cross_x = 0.5 * (hy * vz - hz * vy)
            cross_y = 0.5 * (hz * vx - hx * vz)
            cross_z = 0.5 * (hx * vy - hy * vx)
            gx = 0.5 * ((my * vz - mz * vy) / ln + (duy * hz - duz * hy))
            gy = 0.5 * ((mz * vx - mx * vz) / ln + (duz * hx - dux * hz))
            gz = 0.5 * ((mx * vy - my * vx) / ln + (dux * hy - duy * hx))
            gx -= 2.0 * alb1 * V[b1, 0] - 2.0 * alb2 * V[b2, 0] + beta * cross_x
            gy -= 2.0 * alb1 * V[b1, 1] - 2.0 * alb2 * V[b2, 1] + beta * cross_y
            gz -= 2.0 * alb1 * V[b1, 2] - 2.0 * alb2 * V[b2, 2] + beta * cross_z
            out_f[ib0, 0] -= gx
            out_f[ib0, 1] -= gy
            out_f[ib0, 2] -= gz
    return energy


def _geom_numpy(x, tri):
    x0, x1, x2 = x[tri[:, 0]], x[tri[:, 1]], x[tri[:, 2]]
    n = np.cross(x1 - x0, x2 - x0)
    ln = np.linalg.norm(n, axis=1)
    nh = n / ln[:, None]
    V = np.stack([x2 - x1, x0 - x2, x1 - x0], axis=1)  # (M, corner, 3)
    L = np.einsum("mck,mck->mc", V, V)
    dA = 0.5 * np.cross(nh[:, None, :], V)
    L0, L1, L2 = L, L[:, [1, 2, 0]], L[:, [2, 0, 1]]
    Q = L0 * (L1 + L2) - (L1 - L2) ** 2  # (M, corner a)
    return ln, nh, V, L, dA, Q


def _nodal(tri, w, N):
    flat = tri.ravel()
    if w.ndim == 2:
        return np.bincount(flat, weights=w.ravel(), minlength=N)
    return np.stack([np.bincount(flat, weights=w[:, :, c].ravel(), minlength=N) for c in range(3)], axis=1)


def bending_energy_numpy(x, tri, k_c):
    """Vectorised numpy E_b (same discrete energy as :func:`bending_forces`)."""
    ln, nh, V, L, dA, Q = _geom_numpy(x, tri)
    N = x.shape[0]
    g = _nodal(tri, dA, N)
    Ai = _nodal(tri, Q / (16.0 * ln[:, None]), N)
    return 0.5 * k_c * np.sum(np.einsum("ij,ij->i", g, g) / Ai)


def bending_forces_numpy(x, tri, k_c):
    """Vectorised numpy version of :func:`bending_forces` (the scikit-fem backend's bending term):
    returns (forces (N, 3), E_b)."""
    ln, nh, V, L, dA, Q = _geom_numpy(x, tri)
    N = x.shape[0]
    g = _nodal(tri, dA, N)
    Ai = _nodal(tri, Q / (16.0 * ln[:, None]), N)
    g2 = np.einsum("ij,ij->i", g, g)
    energy = 0.5 * k_c * np.sum(g2 / Ai)
    u = k_c * g / Ai[:, None]
    s = 0.5 * k_c * g2 / Ai**2
    ut = u[tri]
    m = np.cross(V, ut).sum(axis=1)
    m = m - np.einsum("ij,ij->i", m, nh)[:, None] * nh
    du = ut[:, [1, 2, 0], :] - ut[:, [2, 0, 1], :]
    grad = 0.5 * (np.cross(m[:, None, :], V) / ln[:, None, None] + np.cross(du, nh[:, None, :]))
    st = s[tri]  # (M, a)
    area = 0.5 * ln
    L0, L1, L2 = L, L[:, [1, 2, 0]], L[:, [2, 0, 1]]
    dQ = [L1 + L2, L0 - 2.0 * (L1 - L2), L0 + 2.0 * (L1 - L2)]  # w.r.t. L_a, L_{a+1}, L_{a+2}
    alpha = np.zeros_like(L)
    for k in range(3):
        contrib = st * dQ[k]  # contributes to alpha[(a + k) % 3]
        alpha += np.roll(contrib, k, axis=1)
    alpha /= (32.0 * area)[:, None]
    beta = -np.sum(st * Q, axis=1) / (32.0 * area**2)
    a1 = alpha[:, [1, 2, 0]][:, :, None]
    a2 = alpha[:, [2, 0, 1]][:, :, None]
    grad -= 2.0 * a1 * V[:, [1, 2, 0], :] - 2.0 * a2 * V[:, [2, 0, 1], :] + beta[:, None, None] * dA
    return -_nodal(tri, grad, N), energy
