"""Membrane viscosity (the study's eqn (5)) by a Maxwell branch in parallel with the elastic law.

Target (Kelvin-Voigt) viscous tension: tau_v = mu_s [2D - tr(D) P] + mu_s' tr(D) P.

An explicit immersed-boundary step cannot evaluate tau_v from the nodal velocities it is about to
compute, so, following Yazdani & Bagchi (J. Fluid Mech. 718, 569, 2013; the approach of the study),
the dashpot is replaced by a Maxwell element, a stiff spring in series with the dashpot, turning the
Kelvin-Voigt membrane into a standard linear solid. Per triangle, with E = (C - I)/2 the in-plane
Green-Lagrange strain (2x2, local reference frame) and E_v the dashpot strain (state),

    W_M = A0 [ G_1 dev(e):dev(e) + (K_1/2) tr(e)**2 ],   e = E - E_v,
    G_1 = mu_s / t_M,  K_1 = mu_s' / t_M,
    dE_v/dt = (E - E_v) / t_M      (shear and dilatational branches share the time t_M).

Nodal forces are -dW_M/dx at fixed E_v (exact gradient, 2nd Piola-Kirchhoff S = dW_M/dE,
dW_M/dF = F S, dW_M/d(x_1, x_2) = F S Dm^-T); the update integrates E_v exactly for E varying linearly
over the step (:func:`viscous_update`), unconditionally stable and second order in dt.

Approximation and its error (small strain): the branch stress obeys t_M dS/dt + S = mu E_dot, so it
is mu E_dot (1 - exp(-t/t_M)) after a start-up and, at frequency omega, mu E_dot / (1 + i omega t_M):
relative error O(omega t_M), and in creep/recovery the Kelvin-Voigt time mu/G is reproduced to
O(t_M G/mu) (tests/validation/test_membrane_viscous.py measures it). t_M -> 0 recovers Kelvin-Voigt;
it must stay large enough for the explicit coupled step, whose stiffness is G_1 = mu_s/t_M.
At finite strain the branch is a St-Venant-Kirchhoff-type spring on Green-Lagrange strains, so its
rate measure is E_dot = F^T D F instead of D: it differs from eqn (5) by O(strain). The branch is
not degraded by damage (the study degrades only the elastic energy, eqn (8)).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["viscous_forces", "viscous_update", "update_coefficients", "green_strain", "viscous_forces_numpy"]


@njit(cache=True, nogil=True)
def _strain(x, tri, Dm_inv, t):
    i0 = tri[t, 0]; i1 = tri[t, 1]; i2 = tri[t, 2]
    a = Dm_inv[t, 0]; b = Dm_inv[t, 1]; c = Dm_inv[t, 2]; d = Dm_inv[t, 3]
    # F = Ds Dm^-1, Ds columns e1 = x1 - x0, e2 = x2 - x0
    f0x = (x[i1, 0] - x[i0, 0]) * a + (x[i2, 0] - x[i0, 0]) * c
    f0y = (x[i1, 1] - x[i0, 1]) * a + (x[i2, 1] - x[i0, 1]) * c
    f0z = (x[i1, 2] - x[i0, 2]) * a + (x[i2, 2] - x[i0, 2]) * c
    f1x = (x[i1, 0] - x[i0, 0]) * b + (x[i2, 0] - x[i0, 0]) * d
    f1y = (x[i1, 1] - x[i0, 1]) * b + (x[i2, 1] - x[i0, 1]) * d
    f1z = (x[i1, 2] - x[i0, 2]) * b + (x[i2, 2] - x[i0, 2]) * d
    e11 = 0.5 * (f0x * f0x + f0y * f0y + f0z * f0z - 1.0)
    e22 = 0.5 * (f1x * f1x + f1y * f1y + f1z * f1z - 1.0)
    e12 = 0.5 * (f0x * f1x + f0y * f1y + f0z * f1z)
    return f0x, f0y, f0z, f1x, f1y, f1z, e11, e22, e12


@njit(cache=True, nogil=True)
def viscous_forces(x, tri, area0, Dm_inv, Ev, G1, K1, out_f):
    """Add the Maxwell-branch force -dW_M/dx (module docstring) to out_f (N, 3); return sum W_M.

    Ev : (M, 3) dashpot strain (E11, E22, E12) per triangle, local reference frame.
    """
    energy = 0.0
    for t in range(tri.shape[0]):
        f0x, f0y, f0z, f1x, f1y, f1z, e11, e22, e12 = _strain(x, tri, Dm_inv, t)
        e11 -= Ev[t, 0]; e22 -= Ev[t, 1]; e12 -= Ev[t, 2]
        tr = e11 + e22
        d11 = e11 - 0.5 * tr
        d22 = e22 - 0.5 * tr
        a0 = area0[t]
        energy += a0 * (G1 * (d11 * d11 + d22 * d22 + 2.0 * e12 * e12) + 0.5 * K1 * tr * tr)
        s11 = a0 * (2.0 * G1 * d11 + K1 * tr)
        s22 = a0 * (2.0 * G1 * d22 + K1 * tr)
        s12 = a0 * 2.0 * G1 * e12
        # P = F S (3x2)
        p0x = f0x * s11 + f1x * s12; p1x = f0x * s12 + f1x * s22
        p0y = f0y * s11 + f1y * s12; p1y = f0y * s12 + f1y * s22
        p0z = f0z * s11 + f1z * s12; p1z = f0z * s12 + f1z * s22
        a = Dm_inv[t, 0]; b = Dm_inv[t, 1]; c = Dm_inv[t, 2]; d = Dm_inv[t, 3]
        # H = P Dm^-T: column 0 -> node 1, column 1 -> node 2
        h1x = p0x * a + p1x * b; h2x = p0x * c + p1x * d
        h1y = p0y * a + p1y * b; h2y = p0y * c + p1y * d
        h1z = p0z * a + p1z * b; h2z = p0z * c + p1z * d
        i0 = tri[t, 0]; i1 = tri[t, 1]; i2 = tri[t, 2]
        out_f[i1, 0] -= h1x; out_f[i1, 1] -= h1y; out_f[i1, 2] -= h1z
        out_f[i2, 0] -= h2x; out_f[i2, 1] -= h2y; out_f[i2, 2] -= h2z
        out_f[i0, 0] += h1x + h2x; out_f[i0, 1] += h1y + h2y; out_f[i0, 2] += h1z + h2z
    return energy


@njit(cache=True, nogil=True)
def viscous_update(x_old, x_new, tri, Dm_inv, Ev, decay, phi):
    """Advance the dashpot strain over one step, exactly for E linear in time between the strains
    E^n of x_old and E^{n+1} of x_new:

        E_v <- decay E_v + (1 - decay) E^n + phi (E^{n+1} - E^n),
        decay = exp(-dt/t_M),  phi = 1 - (t_M/dt)(1 - decay)

    (the solution of dE_v/dt = (E - E_v)/t_M; second order in dt, unconditionally stable).
    """
    for t in range(tri.shape[0]):
        r0 = _strain(x_old, tri, Dm_inv, t)
        r1 = _strain(x_new, tri, Dm_inv, t)
        for k in range(3):
            e0 = r0[6 + k]
            e1 = r1[6 + k]
            Ev[t, k] = decay * Ev[t, k] + (1.0 - decay) * e0 + phi * (e1 - e0)


def update_coefficients(dt: float, t_M: float) -> tuple[float, float]:
    """(decay, phi) of :func:`viscous_update` for a step dt."""
    decay = float(np.exp(-dt / t_M))
    return decay, float(1.0 - (t_M / dt) * (1.0 - decay)) if dt > 0 else 0.0


@njit(cache=True, nogil=True)
def green_strain(x, tri, Dm_inv, out_E):
    """Green-Lagrange strain (E11, E22, E12) of every triangle into out_E (M, 3)."""
    for t in range(tri.shape[0]):
        r = _strain(x, tri, Dm_inv, t)
        out_E[t, 0] = r[6]
        out_E[t, 1] = r[7]
        out_E[t, 2] = r[8]


def viscous_forces_numpy(x, tri, area0, Dm_inv, Ev, G1, K1):
    """Vectorised numpy version of :func:`viscous_forces`: returns (forces (N, 3), W_M)."""
    x0, x1, x2 = x[tri[:, 0]], x[tri[:, 1]], x[tri[:, 2]]
    Ds = np.stack([x1 - x0, x2 - x0], axis=2)  # (M, 3, 2)
    Dmi = Dm_inv.reshape(-1, 2, 2)
    F = Ds @ Dmi
    E = 0.5 * (np.swapaxes(F, 1, 2) @ F - np.eye(2))
    e = E - np.stack([np.stack([Ev[:, 0], Ev[:, 2]], 1), np.stack([Ev[:, 2], Ev[:, 1]], 1)], 1)
    tr = e[:, 0, 0] + e[:, 1, 1]
    dev = e - 0.5 * tr[:, None, None] * np.eye(2)
    energy = np.sum(area0 * (G1 * np.einsum("mij,mij->m", dev, dev) + 0.5 * K1 * tr**2))
    S = area0[:, None, None] * (2.0 * G1 * dev + K1 * tr[:, None, None] * np.eye(2))
    H = F @ S @ np.swapaxes(Dmi, 1, 2)  # (M, 3, 2)
    grad = np.stack([-(H[:, :, 0] + H[:, :, 1]), H[:, :, 0], H[:, :, 1]], axis=1)
    N = x.shape[0]
    flat = tri.ravel()
    f = -np.stack([np.bincount(flat, weights=grad[:, :, c].ravel(), minlength=N) for c in range(3)], 1)
    return f, energy
