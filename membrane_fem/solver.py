"""The membrane solver's state and per-step operations (:class:`Membrane`).

Force sign convention: :meth:`Membrane.forces` returns, at every node, the force the membrane
exerts ON THE FLUID (the immersed-boundary Lagrangian force to spread):

    f_i = -dE/dx_i,   E = E_elastic(with damage) + E_bending + E_viscous-branch,

i.e. minus the gradient of the membrane's discrete energy. A membrane stretched beyond its
reference shape pulls its nodes back, so a uniformly inflated sphere gives inward forces
(f_i . (x_i - centre) < 0) that the fluid receives. An external load (e.g. a pressure p acting on
the membrane) balances it in equilibrium: f + p dV/dx = 0.

A coupled step: ``update_damage()`` (history from the current shape), ``forces()``, the flow
solver's spreading/collision/interpolation, then ``move(velocities, dt)`` (nodes advected, the
viscous branch relaxed). Everything the next step needs is in :meth:`Membrane.state_arrays`, so a
restart from it is bitwise identical.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from runtime.errors import SPEED_BOUND, InstabilityError

from . import diagnostics as diag
from .bending import bending_forces, bending_forces_numpy
from .damage import node_average, update_damage
from .elastic_numba import elastic_forces, energy_density, strain_energy
from .laws import Law, get_law
from .mesh import check_closed_oriented, read_mesh, sphere_mesh
from .reference import build_reference
from .viscosity import update_coefficients, viscous_forces, viscous_forces_numpy, viscous_update

__all__ = ["Membrane", "MembraneRuptureError", "DamageParams"]


@njit(cache=True, nogil=True)
def _axpy(x, v, dt):
    """x += dt * v in place (no temporary)."""
    for i in range(x.shape[0]):
        for k in range(3):
            x[i, k] += dt * v[i, k]


@njit(cache=True, nogil=True)
def _row_scan(a):
    """Largest squared row norm of the (N, 3) array ``a``, its row, and the first row whose
    norm is not finite (-1: none); one pass, no allocation."""
    m = 0.0
    im = 0
    bad = -1
    for i in range(a.shape[0]):
        s2 = a[i, 0] * a[i, 0] + a[i, 1] * a[i, 1] + a[i, 2] * a[i, 2]
        if s2 > m:
            m = s2
            im = i
        if bad < 0 and not math.isfinite(s2):
            bad = i
    return m, im, bad


class MembraneRuptureError(RuntimeError):
    """A triangle reached d = 1 and the case asked to stop (damage.on_full = "stop")."""


class DamageParams:
    """Damage parameters (see :class:`membrane_fem.config.DamageConfig`)."""

    def __init__(self, Y_D=0.02, Y_C=2.0, k_p=0.0, on_full="residual", residual=0.0):
        self.Y_D, self.Y_C, self.k_p = float(Y_D), float(Y_C), float(k_p)
        self.on_full, self.residual = on_full, float(residual)


class Membrane:
    """A closed membrane of linear triangles: state, forces, damage, motion, diagnostics.

    Parameters
    ----------
    positions : (N, 3) array
        Initial node positions (copied).
    triangles : (M, 3) int array
        Counter-clockwise seen from outside; checked closed and outward oriented.
    law : Law
        From :func:`membrane_fem.laws.get_law`.
    reference_positions : (N, 3) array, optional
        Stress-free shape (default: ``positions``).
    backend : {"numba", "skfem"}
        Force backend.
    k_c : float
        Bending modulus (0: no bending term).
    mu_s, mu_s_dil : float
        Shear and dilatational membrane viscosity (0: no viscous term); ``mu_s_dil=None`` means 3 mu_s.
    maxwell_time : float
        Maxwell-branch relaxation time t_M (:mod:`membrane_fem.viscosity`).
    damage : DamageParams, DamageConfig or None
        Anything with Y_D, Y_C, k_p, on_full, residual; None: no damage.
    radius : float, optional
        Reference radius a for the normalised height (default: from the reference volume).
    """

    def __init__(self, positions, triangles, law: Law, *, reference_positions=None, backend="numba",
                 k_c=0.0, mu_s=0.0, mu_s_dil=None, maxwell_time=10.0, damage=None, radius=None):
        self.triangles = np.ascontiguousarray(triangles, dtype=np.int64)
        self.positions = np.array(positions, dtype=np.float64, order="C")
        ref = self.positions if reference_positions is None else np.asarray(reference_positions, dtype=np.float64)
        check_closed_oriented(ref, self.triangles, "membrane.mesh")
        self.reference_positions = np.array(ref, dtype=np.float64, order="C")
        self.ref = build_reference(self.reference_positions, self.triangles)
        if backend not in ("numba", "skfem"):
            raise ValueError(f"backend must be 'numba' or 'skfem', got {backend!r}")
        self.backend = backend
        self.law = law
        self._params = law.params_array
        self.k_c = float(k_c)
        self.mu_s = float(mu_s)
        self.mu_s_dil = 3.0 * self.mu_s if mu_s_dil is None else float(mu_s_dil)
        self.maxwell_time = float(maxwell_time)
        self.damage_params = damage
        n, m = self.positions.shape[0], self.triangles.shape[0]
        self.n_nodes, self.n_triangles = n, m
        self.radius = float(radius) if radius is not None else (3.0 * diag.volume(ref, self.triangles) / (4.0 * math.pi)) ** (1.0 / 3.0)
        # state
        self.Y_max = np.zeros(m)
        self.d = np.zeros(m)
        self.Ev = np.zeros((m, 3))
        self.step = 0
        self.time = 0.0
        self.first_full_step = -1
        # per-step buffers (no allocation in the numba path)
        self.factor = np.ones(m)
        self._W = np.zeros(m)
        self._f = np.zeros((n, 3))
        self._x_old = np.zeros((n, 3))
        self._fterm = np.zeros((n, 3))
        self._work_g = np.zeros((n, 3))
        self._work_a = np.zeros(n)
        self._work_v = np.zeros((4, 3))
        self._tens = np.zeros((m, 4))
        self.energies = {}
        self._skfem = None
        if backend == "skfem":
            # scikit-fem imported on use: 0.5 s, and the per-step (numba) backend never needs it
            from .elastic_skfem import SkfemElastic

            self._skfem = SkfemElastic(self.reference_positions, self.triangles, law)

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_config(cls, cfg, positions=None):
        """Build from a :class:`membrane_fem.config.MembraneConfig` (mesh generated or read)."""
        mc = cfg.mesh
        if mc.kind == "file":
            x, t = read_mesh(mc.file, "membrane.mesh.file", mc.scale, mc.center)
            radius = None
        else:
            x, t = sphere_mesh(mc.kind, mc.refinement, mc.radius, mc.center)
            radius = mc.radius
        law = get_law(cfg.law, cfg.G_s, cfg.C)
        kw = {}
        if cfg.bending is not None:
            kw["k_c"] = cfg.bending.k_c
        if cfg.viscosity is not None:
            kw.update(mu_s=cfg.viscosity.mu_s, mu_s_dil=cfg.viscosity.dilatational,
                      maxwell_time=cfg.viscosity.maxwell_time)
        if cfg.damage is not None:
            dc = cfg.damage
            kw["damage"] = DamageParams(dc.Y_D, dc.Y_C, dc.k_p, dc.on_full, dc.residual)
        return cls(x if positions is None else positions, t, law, reference_positions=x,
                   backend=cfg.backend, radius=radius, **kw)

    # ------------------------------------------------------------------ forces
    @property
    def has_viscosity(self) -> bool:
        return self.mu_s > 0.0 or self.mu_s_dil > 0.0

    def _x(self, positions):
        if positions is None:
            return self.positions
        return np.ascontiguousarray(positions, dtype=np.float64)

    def force_terms(self, positions=None) -> dict:
        """Per-term forces on the fluid {"elastic", "bending", "viscous"} (new arrays; terms that are
        off are absent) and their energies in ``self.energies``."""
        x = self._x(positions)
        out = {}
        for name in ("elastic", "bending", "viscous"):
            f = np.zeros_like(x)
            if self._add_term(name, x, f):
                out[name] = f
        return out

    def _add_term(self, name, x, f) -> bool:
        tri, ref = self.triangles, self.ref
        if name == "elastic":
            if self.backend == "numba":
                e = elastic_forces(x, tri, ref.area, ref.K, self.factor, self.law.code,
                                   self._params[0], self._params[1], f, self._W)
            else:
                g, W = self._skfem.gradient(x, self.factor)
                f -= g
                self._W[:] = W
                e = float(np.sum(self.factor * ref.area * W))
            self.energies["elastic"] = e
            return True
        if name == "bending":
            if self.k_c == 0.0:
                return False
            if self.backend == "numba":
                e = bending_forces(x, tri, self.k_c, self._work_g, self._work_a, self._work_v, f)
                if e < 0.0:
                    raise InstabilityError("bending", self.step, "membrane",
                                           "a node's Voronoi area is not positive (mesh tangled)")
            else:
                fb, e = bending_forces_numpy(x, tri, self.k_c)
                f += fb
            self.energies["bending"] = e
            return True
        if name == "viscous":
            if not self.has_viscosity:
                return False
            G1 = self.mu_s / self.maxwell_time
            K1 = self.mu_s_dil / self.maxwell_time
            if self.backend == "numba":
                e = viscous_forces(x, tri, ref.area, ref.Dm_inv, self.Ev, G1, K1, f)
            else:
                fv, e = viscous_forces_numpy(x, tri, ref.area, ref.Dm_inv, self.Ev, G1, K1)
                f += fv
            self.energies["viscous"] = e
            return True
        raise KeyError(name)

    def forces(self, positions=None) -> np.ndarray:
        """Total force ON THE FLUID at every node, (N, 3): -d(E_el + E_b + E_visc)/dx.

        Parameters
        ----------
        positions : (N, 3) array, optional
            Evaluate there instead of at the current positions (state unchanged).

        Returns
        -------
        (N, 3) array, owned by the membrane and overwritten by the next call (copy to keep it).
        """
        x = self._x(positions)
        f = self._f
        f[:] = 0.0
        for name in ("elastic", "bending", "viscous"):
            self._add_term(name, x, f)
        if not np.isfinite(self.energies["elastic"]):
            raise InstabilityError("membrane.forces", self.step, "membrane", "non-finite elastic energy")
        return f

    def energy(self, positions=None) -> float:
        """Total discrete energy whose negative gradient is :meth:`forces` (damage factor and the
        viscous branch state frozen)."""
        self.forces(positions)
        return float(sum(self.energies.values()))

    # ------------------------------------------------------------------ blow-up checks
    def _refuse(self, a, step, what, symbol, bound, why):
        m, im, bad = _row_scan(a)
        if bad < 0 and m < bound * bound:
            return math.sqrt(m)
        p = bad if bad >= 0 else im
        x = self.positions[p]
        value = float(np.sqrt((np.asarray(a[p], dtype=np.float64) ** 2).sum()))
        raise InstabilityError(what, step, f"node {p} at ({x[0]:.4g}, {x[1]:.4g}, {x[2]:.4g})",
                               f"|{symbol}| = {value:.3g}; {why}")

    def check_forces(self, forces, step: int, bound: float = SPEED_BOUND) -> float:
        """Refuse a membrane that blows up: a non-finite node force, or one with
        ``|F_p| >= rho bound`` (``rho = 1``; :data:`runtime.errors.SPEED_BOUND`).

        Spread onto the fluid (delta weights summing to 1) such a force accelerates the
        lattice cell of unit mass nearest to the node by up to ``|F_p|`` in one step (Guo
        forcing, ``du = F dt / rho``), past the speed the flow admits: the explicit
        membrane-fluid coupling is unstable (membrane too stiff for the time step). Checked
        every step: one pass over the N nodes, before the flow receives the forces.

        Returns
        -------
        float
            The largest node force magnitude.

        Raises
        ------
        InstabilityError
            ``membrane force`` at ``step``, naming the node, its position and the force.
        """
        return self._refuse(forces, step, "membrane force", "F", bound,
                            f"finite and < rho {bound} expected: spread onto the fluid it "
                            "pushes a lattice cell past the speed bound in one step, the "
                            "membrane is too stiff for the explicit coupling; lower G_s or "
                            "raise flow.tau")

    def check_velocities(self, velocities, step: int, bound: float = SPEED_BOUND) -> float:
        """Refuse non-finite node velocities or ``|u_p| >= bound`` (the flow's speed bound:
        a node would cross the delta support in a few steps); returns the largest speed."""
        return self._refuse(velocities, step, "membrane node velocity", "u", bound,
                            f"finite and < {bound} expected")

    # ------------------------------------------------------------------ damage
    def update_damage(self, positions=None) -> int:
        """Update Y_max and d from the current shape (eqn (13)); return the number of triangles at
        d = 1. Raises MembraneRuptureError the first time one appears if damage.on_full = "stop"."""
        if self.damage_params is None:
            return 0
        x = self._x(positions)
        strain_energy(x, self.triangles, self.ref.area, self.ref.K, self.law.code,
                      self._params[0], self._params[1], self._W)
        dp = self.damage_params
        G = self.law.params[0]
        n_full = update_damage(self._W, self.Y_max, self.d, dp.Y_D * G, dp.Y_C * G, dp.residual, self.factor)
        if n_full and self.first_full_step < 0:
            self.first_full_step = self.step
            if dp.on_full == "stop":
                raise MembraneRuptureError(
                    f"membrane: {n_full} triangle(s) fully damaged (d = 1) at step {self.step}; "
                    "damage.on_full = 'stop'")
        self.n_full = n_full
        return n_full

    def permeability_triangles(self, out=None) -> np.ndarray:
        """P = k_p d per triangle, (M,) (into ``out`` if given, without allocating)."""
        kp = 0.0 if self.damage_params is None else self.damage_params.k_p
        return np.multiply(self.d, kp, out=out)

    def permeability_nodes(self) -> np.ndarray:
        """Per-node permeability: current-area-weighted mean of the adjacent triangles' P, (N,)."""
        return node_average(self.triangles, self.permeability_triangles(),
                            diag.triangle_areas(self.positions, self.triangles), self.n_nodes)

    # ------------------------------------------------------------------ motion
    def move(self, velocities, dt: float = 1.0) -> None:
        """x <- x + dt v (explicit, as in the IB method); advance the viscous branch over the step."""
        v = np.asarray(velocities)
        if v.shape != self.positions.shape:
            raise ValueError(f"membrane.velocities: expected shape {self.positions.shape}, got {v.shape}")
        if self.has_viscosity:
            self._x_old[:] = self.positions
        _axpy(self.positions, v, float(dt))
        if self.has_viscosity:
            viscous_update(self._x_old, self.positions, self.triangles, self.ref.Dm_inv, self.Ev,
                           *update_coefficients(dt, self.maxwell_time))
        self.step += 1
        self.time += dt

    def set_positions(self, positions, dt: float | None = None) -> None:
        """Impose positions (prescribed kinematics); with dt, relax the viscous branch as in move()."""
        if dt is not None and self.has_viscosity:
            self._x_old[:] = self.positions
        self.positions[:] = positions
        if dt is not None:
            if self.has_viscosity:
                viscous_update(self._x_old, self.positions, self.triangles, self.ref.Dm_inv, self.Ev,
                               *update_coefficients(dt, self.maxwell_time))
            self.step += 1
            self.time += dt

    # ------------------------------------------------------------------ output
    def tensions(self, positions=None) -> np.ndarray:
        """(M, 4): principal stretches lambda1 >= lambda2 and Cauchy tensions tau1, tau2 of the
        undamaged law (multiply by 1 - d for the degraded tensions)."""
        x = self._x(positions)
        W = np.zeros(self.n_triangles)
        T = np.zeros((self.n_triangles, 4))
        energy_density(x, self.triangles, self.ref.area, self.ref.K, self.law.code,
                       self._params[0], self._params[1], W, T)
        return T

    def diagnostics(self) -> dict:
        """Shape and damage scalars (:mod:`membrane_fem.diagnostics`) plus the d = 1 event."""
        x, t = self.positions, self.triangles
        out = diag.shape_summary(x, t, self.radius)
        out.update(diag.damage_summary(self.d, diag.triangle_areas(x, t)))
        out["n_full_damage"] = int(np.count_nonzero(self.d >= 1.0))
        out["first_full_damage_step"] = int(self.first_full_step)
        return out

    def state_arrays(self) -> dict:
        """Everything a bitwise restart needs (copies)."""
        return {
            "positions": self.positions.copy(), "Y_max": self.Y_max.copy(), "d": self.d.copy(),
            "factor": self.factor.copy(), "Ev": self.Ev.copy(),
            "counters": np.array([self.step, self.first_full_step], dtype=np.int64),
            "time": np.array([self.time]),
        }

    def load_state(self, arrays: dict) -> None:
        """Restore :meth:`state_arrays` output (same mesh and parameters)."""
        for k in ("positions", "Y_max", "d", "factor", "Ev"):
            a = np.asarray(arrays[k], dtype=np.float64)
            if a.shape != getattr(self, k).shape:
                raise ValueError(f"membrane state {k}: shape {a.shape} != {getattr(self, k).shape}")
            getattr(self, k)[...] = a
        self.step = int(arrays["counters"][0])
        self.first_full_step = int(arrays["counters"][1])
        self.time = float(arrays["time"][0])
