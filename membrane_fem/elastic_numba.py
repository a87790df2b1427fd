"""Fused numba kernel: hyperelastic + damage-degraded nodal forces of the linear-triangle membrane.

Energy (the study's eqns (2), (8)): E = sum_t (1 - d_t) A0_t W(I1_t, I2_t), with, per triangle,
I1 = sum_ab K_ab x_a.x_b - 2 and I2 = |n|**2 / (4 A0**2) - 1, n = (x_1 - x_0) x (x_2 - x_0)
(so lambda_1 lambda_2 = A/A0). Its exact gradient:

    dE/dx_a = (1 - d) A0 [ W1 * 2 sum_b K_ab x_b + W2 * (n x V_a) / (2 A0**2) ],  V_a = x_{a+2} - x_{a+1}.

Returned force (on the fluid, the immersed-boundary convention): f_a = -dE/dx_a.
"""

from __future__ import annotations

from numba import njit

from .laws import law_derivs
from .laws import principal_tensions as _tens

__all__ = ["elastic_forces", "energy_density", "strain_energy"]


@njit(cache=True, nogil=True)
def elastic_forces(x, tri, area0, K, factor, code, p0, p1, out_f, out_W):
    """Elastic forces f = -dE/dx with E = sum_t factor_t A0_t W(I1_t, I2_t); accumulates into out_f.

    Parameters
    ----------
    x : (N, 3) float64 positions.
    tri : (M, 3) int64.
    area0 : (M,) reference areas.
    K : (M, 6) P1 stiffness entries (K00, K11, K22, K01, K12, K20), see :mod:`.reference`.
    factor : (M,) energy factor per triangle, 1 - d (damage-degraded energy, eqn (8)).
    code, p0, p1 : law code and parameters (:mod:`.laws`).
    out_f : (N, 3) float64, the forces are ADDED to it (the caller zeroes it once per step).
    out_W : (M,) float64, receives the undamaged energy density W = Y (eqn (9)) of each triangle.

    Returns
    -------
    float, the total (degraded) elastic energy.
    """
    energy = 0.0
    for t in range(tri.shape[0]):
        i0 = tri[t, 0]
        i1 = tri[t, 1]
        i2 = tri[t, 2]
        ax = x[i0, 0]; ay = x[i0, 1]; az = x[i0, 2]
        bx = x[i1, 0]; by = x[i1, 1]; bz = x[i1, 2]
        cx = x[i2, 0]; cy = x[i2, 1]; cz = x[i2, 2]
        k00 = K[t, 0]; k11 = K[t, 1]; k22 = K[t, 2]; k01 = K[t, 3]; k12 = K[t, 4]; k20 = K[t, 5]
        # P1 "K x" products: s_a = sum_b K_ab x_b
        s0x = k00 * ax + k01 * bx + k20 * cx
        s0y = k00 * ay + k01 * by + k20 * cy
        s0z = k00 * az + k01 * bz + k20 * cz
        s1x = k01 * ax + k11 * bx + k12 * cx
        s1y = k01 * ay + k11 * by + k12 * cy
        s1z = k01 * az + k11 * bz + k12 * cz
        s2x = k20 * ax + k12 * bx + k22 * cx
        s2y = k20 * ay + k12 * by + k22 * cy
        s2z = k20 * az + k12 * bz + k22 * cz
        trC = ax * s0x + ay * s0y + az * s0z + bx * s1x + by * s1y + bz * s1z + cx * s2x + cy * s2y + cz * s2z
        e1x = bx - ax; e1y = by - ay; e1z = bz - az
        e2x = cx - ax; e2y = cy - ay; e2z = cz - az
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        a0 = area0[t]
        inv4a2 = 1.0 / (4.0 * a0 * a0)
        I1 = trC - 2.0
        I2 = (nx * nx + ny * ny + nz * nz) * inv4a2 - 1.0
        r = law_derivs(code, I1, I2, p0, p1)
        W = r[0]
        out_W[t] = W
        fac = factor[t]
        energy += fac * a0 * W
        c1 = -fac * a0 * 2.0 * r[1]
        c2 = -fac * a0 * r[2] * 2.0 * inv4a2
        # n x V_a with V_0 = c - b, V_1 = a - c, V_2 = b - a
        vx = cx - bx; vy = cy - by; vz = cz - bz
        out_f[i0, 0] += c1 * s0x + c2 * (ny * vz - nz * vy)
        out_f[i0, 1] += c1 * s0y + c2 * (nz * vx - nx * vz)
        out_f[i0, 2] += c1 * s0z + c2 * (nx * vy - ny * vx)
        vx = ax - cx; vy = ay - cy; vz = az - cz
        out_f[i1, 0] += c1 * s1x + c2 * (ny * vz - nz * vy)
        out_f[i1, 1] += c1 * s1y + c2 * (nz * vx - nx * vz)
        out_f[i1, 2] += c1 * s1z + c2 * (nx * vy - ny * vx)
        vx = bx - ax; vy = by - ay; vz = bz - az
        out_f[i2, 0] += c1 * s2x + c2 * (ny * vz - nz * vy)
        out_f[i2, 1] += c1 * s2y + c2 * (nz * vx - nx * vz)
        out_f[i2, 2] += c1 * s2z + c2 * (nx * vy - ny * vx)
    return energy


@njit(cache=True, nogil=True)
def energy_density(x, tri, area0, K, code, p0, p1, out_W, out_tens):
    """Undamaged W per triangle and its principal stretches/tensions (lambda1, lambda2, tau1, tau2)
    into out_tens (M, 4); for output and the damage update without forces."""
    for t in range(tri.shape[0]):
        i0 = tri[t, 0]
        i1 = tri[t, 1]
        i2 = tri[t, 2]
        trC = 0.0
        kk = (K[t, 0], K[t, 1], K[t, 2], K[t, 3], K[t, 4], K[t, 5])
        for c in range(3):
            a = x[i0, c]
            b = x[i1, c]
            d = x[i2, c]
            trC += kk[0] * a * a + kk[1] * b * b + kk[2] * d * d + 2.0 * (kk[3] * a * b + kk[4] * b * d + kk[5] * d * a)
        e1x = x[i1, 0] - x[i0, 0]; e1y = x[i1, 1] - x[i0, 1]; e1z = x[i1, 2] - x[i0, 2]
        e2x = x[i2, 0] - x[i0, 0]; e2y = x[i2, 1] - x[i0, 1]; e2z = x[i2, 2] - x[i0, 2]
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        a0 = area0[t]
        I1 = trC - 2.0
        I2 = (nx * nx + ny * ny + nz * nz) / (4.0 * a0 * a0) - 1.0
        out_W[t] = law_derivs(code, I1, I2, p0, p1)[0]
        l1, l2, t1, t2 = _tens(code, I1, I2, p0, p1)
        out_tens[t, 0] = l1
        out_tens[t, 1] = l2
        out_tens[t, 2] = t1
        out_tens[t, 3] = t2



@njit(cache=True, nogil=True)
def strain_energy(x, tri, area0, K, code, p0, p1, out_W):
    """Undamaged energy density W = Y per triangle into out_W (M,) (the damage update's input;
    same invariants as :func:`elastic_forces`)."""
    for t in range(tri.shape[0]):
        i0 = tri[t, 0]
        i1 = tri[t, 1]
        i2 = tri[t, 2]
        trC = 0.0
        for c in range(3):
            a = x[i0, c]
            b = x[i1, c]
            d = x[i2, c]
            trC += (K[t, 0] * a * a + K[t, 1] * b * b + K[t, 2] * d * d
                    + 2.0 * (K[t, 3] * a * b + K[t, 4] * b * d + K[t, 5] * d * a))
        e1x = x[i1, 0] - x[i0, 0]; e1y = x[i1, 1] - x[i0, 1]; e1z = x[i1, 2] - x[i0, 2]
        e2x = x[i2, 0] - x[i0, 0]; e2y = x[i2, 1] - x[i0, 1]; e2z = x[i2, 2] - x[i0, 2]
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        a0 = area0[t]
        out_W[t] = law_derivs(code, trC - 2.0, (nx * nx + ny * ny + nz * nz) / (4.0 * a0 * a0) - 1.0, p0, p1)[0]
