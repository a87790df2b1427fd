"""Continuum damage (the study's eqns (7)-(13); Grandmaison et al. 2021, Marigo 1981).

Per triangle: Y = W of the undamaged law (eqn (9)); history maximum Y_max = max over time of Y;
threshold kappa(d) = G_s (Y_D + Y_C d) (eqn (11)); the KKT conditions f = Y - kappa <= 0,
d_dot >= 0, f d_dot = 0 (eqn (12)) give eqn (13), capped at 1:

    d = 0                                   if Y_max <= Y_D G_s,
    d = min(1, (Y_max - Y_D G_s) / (Y_C G_s))  otherwise;

irreversible because Y_max never decreases. Degraded energy (1 - d) W (eqn (8)).
Fully damaged triangles (d = 1): the energy factor used in the forces is max(1 - d, r) with r the
case's residual stiffness fraction (0 allowed), so what happens at d = 1 is stated, not a silent
collapse; the solver reports the event (count, first step) and, if the case says so, stops.
Permeability P = k_p d per triangle; per node the average over adjacent triangles weighted by their
current area.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["update_damage", "node_average"]


@njit(cache=True, nogil=True)
def update_damage(Y, Y_max, d, Y_D_Gs, Y_C_Gs, residual, factor):
    """Update Y_max <- max(Y_max, Y), d from eqn (13) capped at 1, never decreasing; the energy factor
    max(1 - d, residual). Returns the number of fully damaged triangles (d == 1)."""
    n_full = 0
    for t in range(Y.shape[0]):
        if Y[t] > Y_max[t]:
            Y_max[t] = Y[t]
        if Y_max[t] > Y_D_Gs:
            dn = (Y_max[t] - Y_D_Gs) / Y_C_Gs
            if dn > 1.0:
                dn = 1.0
            if dn > d[t]:
                d[t] = dn
        if d[t] >= 1.0:
            n_full += 1
        fac = 1.0 - d[t]
        factor[t] = fac if fac > residual else residual
    return n_full


def node_average(tri: np.ndarray, values: np.ndarray, weights: np.ndarray, n_nodes: int) -> np.ndarray:
    """Weighted average of per-triangle values at the nodes (weights e.g. current triangle areas)."""
    flat = tri.ravel()
    num = np.bincount(flat, weights=np.repeat(values * weights, 3), minlength=n_nodes)
    den = np.bincount(flat, weights=np.repeat(weights, 3), minlength=n_nodes)
    return num / den
