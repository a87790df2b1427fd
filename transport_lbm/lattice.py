"""The D3Q7 velocity set, declared as data.

Directions (reference study, Appendix A, eq. 26): 0 rest, 1 +x, 2 -x, 3 +y, 4 -y, 5 +z, 6 -z.
Weights w_0 = 1/4, w_1..6 = 1/8; sound speed c_s^2 = sum_i w_i c_ix^2 = 1/4 (not 1/3, the
D3Q19 value), so D = c_s^2 (tau_g - 1/2) = (tau_g - 1/2)/4 in lattice units.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Lattice", "D3Q7"]


@dataclass(frozen=True)
class Lattice:
    """A discrete velocity set.

    Attributes
    ----------
    name : str
        Name of the set.
    c : ndarray, shape (Q, 3), int64
        Lattice velocities.
    w : ndarray, shape (Q,), float64
        Weights.
    cs2 : float
        Squared lattice sound speed (the second moment of the weights).
    opposite : ndarray, shape (Q,), int64
        Index of the opposite direction.
    """

    name: str
    c: np.ndarray
    w: np.ndarray
    cs2: float
    opposite: np.ndarray = field(repr=False)

    @property
    def q(self) -> int:
        """Number of velocities."""
        return int(self.c.shape[0])

    def equilibrium(self, conc, u):
        """Linear advection-diffusion equilibrium ``g_i = w_i c (1 + c_i . u / c_s^2)``.

        Parameters
        ----------
        conc : ndarray, shape S
            Concentration.
        u : ndarray, shape (3,) + S
            Velocity.

        Returns
        -------
        ndarray, shape (Q,) + S
        """
        conc = np.asarray(conc, dtype=float)
        cu = np.tensordot(self.c.astype(float), np.asarray(u, dtype=float), axes=(1, 0))
        w = self.w.reshape((-1,) + (1,) * conc.ndim)
        return w * conc[None] * (1.0 + cu / self.cs2)


def _d3q7() -> Lattice:
    c = np.array([[0, 0, 0], [1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]],
                 dtype=np.int64)
    w = np.array([1 / 4] + [1 / 8] * 6)
    opp = np.array([np.flatnonzero((c == -ci).all(axis=1))[0] for ci in c], dtype=np.int64)
    return Lattice(name="D3Q7", c=c, w=w, cs2=0.25, opposite=opp)


#: The D3Q7 lattice used by the transport solver.
D3Q7 = _d3q7()
