"""Quasi-static equilibrium of a closed membrane under internal pressure, by Newton's method on the
scikit-fem energy gradient and tangent matrix (:mod:`.elastic_skfem`), with the enclosed volume
prescribed (volume control passes limit points of softening, damaged membranes) and the pressure as
its Lagrange multiplier:

    find x, p:   dE/dx - p dV/dx = 0,   V(x) = V_target,

the rigid-body null space removed by a 3-2-1 support of six components. Newton matrix
[[K - p d2V/dx2, -dV/dx], [-dV/dx^T, 0]] (K the scikit-fem tangent), solved by block elimination
with one SuperLU factorisation of the free-free block per iteration. With damage the problem is solved staggered: Newton at frozen d, update d (eqn (13)) at the
solution, repeat until d stops changing (an exact solution of the damaged equilibrium, since d
depends on the state only through Y_max).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse.linalg import splu

from runtime.errors import InstabilityError

from .elastic_skfem import SkfemElastic, volume, volume_gradient, volume_hessian

__all__ = ["VolumeControlledInflation"]


class VolumeControlledInflation:
    """Newton solver of the pressurised membrane at prescribed volume.

    Parameters
    ----------
    membrane : membrane_fem.solver.Membrane
        Its positions are updated in place; its damage state is used and updated.
    tol : float
        Newton stops when |residual| <= tol * G_s * a (nodal force scale).
    max_iter : int
        Newton iterations per solve.
    """

    def __init__(self, membrane, tol: float = 1e-10, max_iter: int = 40):
        self.m = membrane
        self.sk = membrane._skfem or SkfemElastic(membrane.reference_positions, membrane.triangles, membrane.law)
        X = membrane.reference_positions
        self.V0 = volume(X, membrane.triangles)
        self.R0 = (3.0 * self.V0 / (4.0 * math.pi)) ** (1.0 / 3.0)
        self.tol = tol * membrane.law.params[0] * (4.0 * math.pi * self.R0**2 / membrane.n_triangles) / self.R0
        self.max_iter = max_iter
        self.p = 0.0
        self.free = self._free_dofs(X)

    @staticmethod
    def _free_dofs(X):
        """3-2-1 support: node a all components, the farthest node b its two components across
        a-b, the node c farthest from line a-b its component along the normal of plane a-b-c.
        Total force and torque of the membrane and pressure forces vanish identically, so the
        six reactions vanish at equilibrium (checked: the full residual is tested)."""
        a = 0
        b = int(np.argmax(np.linalg.norm(X - X[a], axis=1)))
        ab = X[b] - X[a]
        dist = np.linalg.norm(np.cross(X - X[a], ab), axis=1)
        c = int(np.argmax(dist))
        nrm = np.cross(ab, X[c] - X[a])
        i = int(np.argmax(np.abs(ab)))
        fixed = [3 * a, 3 * a + 1, 3 * a + 2] + [3 * b + k for k in range(3) if k != i]
        fixed.append(3 * c + int(np.argmax(np.abs(nrm))))
        free = np.ones(3 * X.shape[0], dtype=bool)
        free[fixed] = False
        return free

    def solve_volume(self, V_target: float) -> int:
        """Newton at the current damage factor; returns the iterations used."""
        m = self.m
        tri = m.triangles
        x = m.positions.copy()
        fr = self.free
        for it in range(self.max_iter):
            g, _ = self.sk.gradient(x, m.factor)
            gV = volume_gradient(x, tri).ravel()
            r1 = g.ravel() - self.p * gV
            r2 = -(volume(x, tri) - V_target)
            if np.abs(r1).max() <= self.tol and abs(r2) <= 1e-13 * V_target:
                m.positions[:] = x
                return it
            K = (self.sk.hessian(x, m.factor) - self.p * volume_hessian(x, tri)).tocsc()
            try:
                lu = splu(K[fr][:, fr].tocsc())
            except RuntimeError as exc:
                raise InstabilityError("inflation Newton", it, "membrane", f"singular tangent: {exc}") from None
            y1 = lu.solve(-r1[fr])
            y2 = lu.solve(gV[fr])
            dp = (r2 - gV[fr] @ y1) / (gV[fr] @ y2)
            dx = np.zeros_like(r1)
            dx[fr] = y1 + y2 * dp
            if not (np.all(np.isfinite(dx)) and np.isfinite(dp)):
                raise InstabilityError("inflation Newton", it, "membrane", "singular tangent matrix")
            x = x + dx.reshape(-1, 3)
            self.p += dp
        raise InstabilityError("inflation Newton", self.max_iter, "membrane",
                               f"no convergence to V = {V_target:.6g} (residual {np.abs(r1).max():.3e})")

    def solve_stretch(self, lam: float, max_stagger: int = 200, d_tol: float = 1e-10) -> dict:
        """Equilibrium at mean stretch lam = (V/V0)^(1/3), damage staggered to convergence."""
        m = self.m
        c = m.positions.mean(axis=0)
        V_now = volume(m.positions, m.triangles)
        s = (lam**3 * self.V0 / V_now) ** (1.0 / 3.0)
        m.positions[:] = c + s * (m.positions - c)  # scaled initial guess
        iters = 0
        for k in range(max_stagger):
            iters += self.solve_volume(lam**3 * self.V0)
            if m.damage_params is None:
                break
            d_old = m.d.copy()
            m.update_damage()
            if np.abs(m.d - d_old).max() <= d_tol:
                break
        else:
            raise InstabilityError("inflation damage iteration", max_stagger, "membrane",
                                   "damage did not converge (past the complete-damage limit?)")
        return {"lam": lam, "p": self.p, "newton_iterations": iters, "stagger": k + 1}
