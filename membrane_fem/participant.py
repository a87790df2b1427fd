"""Adapter of the membrane solver to the coupler (:class:`coupler.participant.Participant`).

Stages (coupler.contract): ``forces`` -- update the damage from the current shape (eqn (13)),
then return the force ON THE FLUID at every node (-dE/dx, :mod:`membrane_fem.solver`) and the
permeability per triangle P = k_p d; ``move`` -- advance the nodes with the interpolated fluid
velocities (x += dt u, dt = 1) and the viscous branch, return the positions.

The ``[membrane]`` table is a :class:`membrane_fem.config.MembraneConfig`, plus two keys of the
coupled run read here (and removed before the solver's validation):

``initial_damage`` : float in [0, 1], optional
    Uniform damage d set on every triangle at the start (with the stiffness factor
    ``max(1 - d, residual)``); with a ``[membrane.damage]`` whose ``Y_D`` is never reached it
    stays fixed, so P = k_p d is prescribed (the uptake validation).
``output_every`` : int, optional
    Write the mesh (positions; cell data d, permeability; point data velocity) to
    ``<out>/membrane.h5`` + ``membrane.xdmf`` every this many steps, at the start and the end
    (default 0: never).
``diagnostics_every`` : int, optional
    Steps between the shape diagnostics (volume, area, centroid, D_xz, Taylor D, inclination);
    the values are held in between (default 1).
``on_exit`` : str, optional
    What happens when the cell reaches an opening of the project's cross-slot (any node closer
    than the delta kernel's half-width ``flow.kernel`` width / 2 to an inlet or outlet layer,
    where its spreading would lose support nodes and a few steps later the flow would refuse
    nodes outside the lattice). ``"park"`` (default): the cell is gone and the flow
    continues: from that step on the membrane returns zero forces and the permeability
    ``inf`` on every triangle, which the transport reads as "no membrane" (the cell's inside
    becomes outside fluid, refilled from its neighbours; its c-bar is held at the exit
    value), and its nodes, damage and viscous branch stay as they were (the positions are
    still written: the flow interpolates there, spreads zero force, and keeps its inside
    flags, the viscosity contrast, on the parked cell in the outlet arm; the transport's
    window parks on them). ``"stop"``: the run stops there with an ``InstabilityError`` ("membrane
    exit") naming the step and the face. Either way the exit is reported once on stderr
    and in the diagnostics ``exited`` (0, then 1) and ``exit_step`` (-1 before).

Diagnostics per step: those of :meth:`membrane_fem.solver.Membrane.diagnostics` (volume, area,
centroid cx/cy/cz, D_xz, a1, a3, height, the node extents x_min/x_max/z_min/z_max, d_mean,
d_max, damaged_fraction, ...), where damage
first appeared (``first_damage_step``; ``first_damage_nx/ny/nz``, the unit vector from the
centroid to the most damaged triangle then; -1 and zeros before), and, from the
inertia tensor of the enclosed volume (:func:`inertia_ellipsoid`), the Taylor deformation
``D_taylor = (L - B)/(L + B)`` of the equivalent ellipsoid's axes in the shear (x-z) plane
and the inclination ``theta`` (radians, of the major axis to the x axis), the measures the
capsule-in-shear literature reports.

Checks: the three keys above are type-checked like the rest (a string or ``2.5`` for an integer
names the key); with the project's flow in the case, a cell whose centre is not in the fluid or
whose radius reaches a wall, plate, opening or half the period is refused before the run
(``membrane.mesh.center`` / ``membrane.mesh.radius``, :meth:`flow_lbm.participant.FlowSection.
sphere_clearance`). Every step the node forces (:meth:`Membrane.check_forces`: finite and
``|F_p| < rho`` :data:`runtime.errors.SPEED_BOUND`) and the node velocities are checked, so a
membrane too stiff for the explicit coupling stops as a ``membrane force`` instability.

Checkpoints of a coupled run (:mod:`coupler.restart`): :meth:`Membrane.state_arrays` (positions,
damage history and factor, viscous branch, step and time), the held diagnostics (with
``diagnostics_every > 1``), the first-damage record, the reference volume and the exit step.
"""

from __future__ import annotations

import sys
from typing import Optional

import numpy as np

from coupler.contract import Declaration
from coupler.participant import Participant
from flow_lbm.ib import KERNELS
from flow_lbm.participant import FlowSection
from runtime.caseio import build, require, take
from runtime.errors import InstabilityError
from runtime.output import RunWriter, resume_run_writer

from .config import MembraneConfig
from .diagnostics import volume
from .mesh import read_mesh
from .solver import Membrane

__all__ = ["EXIT_CHOICES", "MembraneParticipant", "inertia_ellipsoid"]

#: ``membrane.on_exit``: what a cell that reaches an opening of the cross-slot does.
EXIT_CHOICES = ("park", "stop")


def inertia_ellipsoid(x: np.ndarray, tri: np.ndarray) -> dict:
    """Equivalent ellipsoid of a closed oriented surface from its volume's second moments.

    ``S = int (x - x_c)(x - x_c)^T dV`` summed over the tetrahedra (x_c, p0, p1, p2):
    ``S_t = V_t / 20 (sum_k p_k p_k^T + (sum_k p_k)(sum_k p_k)^T)`` with the apex at the origin
    (p relative to x_c). An ellipsoid of semi-axes a_i has ``S = V/5 diag(a_i^2)``, so
    ``a_i = sqrt(5 s_i / V)`` for the eigenvalues ``s_i`` of S (Ramanujan & Pozrikidis 1998).

    Returns
    -------
    dict
        ``D_taylor`` = (L - B)/(L + B) of the two axes whose eigenvectors lie closest to the
        x-z plane, ``theta`` the angle of the larger one to the x axis in (-pi/2, pi/2],
        ``L``, ``B`` and ``W`` (the third axis).
    """
    xc = x.mean(axis=0)
    p0, p1, p2 = x[tri[:, 0]] - xc, x[tri[:, 1]] - xc, x[tri[:, 2]] - xc
    v = np.einsum("ij,ij->i", p0, np.cross(p1, p2)) / 6.0
    vol = v.sum()
    s = p0 + p1 + p2
    S = (np.einsum("t,ti,tj->ij", v, p0, p0) + np.einsum("t,ti,tj->ij", v, p1, p1)
         + np.einsum("t,ti,tj->ij", v, p2, p2) + np.einsum("t,ti,tj->ij", v, s, s)) / 20.0
    m = v @ s / 4.0  # first moment about x_c: shift S to the volume centroid
    S -= np.outer(m, m) / vol
    w, e = np.linalg.eigh(S)
    axes = np.sqrt(np.maximum(5.0 * w / vol, 0.0))
    iy = int(np.argmax(np.abs(e[1])))  # the axis along the vorticity (y)
    k = [i for i in range(3) if i != iy]
    iL, iB = (k[1], k[0]) if axes[k[1]] >= axes[k[0]] else (k[0], k[1])
    L, B = float(axes[iL]), float(axes[iB])
    theta = float(np.arctan2(e[2, iL], e[0, iL]))
    if theta > np.pi / 2:
        theta -= np.pi
    elif theta <= -np.pi / 2:
        theta += np.pi
    return {"D_taylor": (L - B) / (L + B), "theta": theta, "L": L, "B": B, "W": float(axes[iy])}


class MembraneParticipant(Participant):
    """The membrane role of a coupled run."""

    role = "membrane"

    def __init__(self, section: dict, case=None):
        section = dict(section)
        self.initial_damage = take(section, "initial_damage", Optional[float], None, "membrane")
        self.diagnostics_every = take(section, "diagnostics_every", int, 1, "membrane")
        self.output_every = take(section, "output_every", int, 0, "membrane")
        require(self.output_every >= 0, "membrane.output_every", "must be >= 0")
        if self.initial_damage is not None:
            require(0.0 <= self.initial_damage <= 1.0, "membrane.initial_damage",
                    f"must be a number in [0, 1], got {self.initial_damage!r}")
        require(self.diagnostics_every >= 1, "membrane.diagnostics_every", "must be >= 1")
        self.on_exit = take(section, "on_exit", str, "park", "membrane")
        require(self.on_exit in EXIT_CHOICES, "membrane.on_exit",
                f"{self.on_exit!r} is not one of {', '.join(EXIT_CHOICES)}")
        self._faces = ()  # (axis, lowest, highest coordinate a node may take before it exits)
        self.cfg = build(MembraneConfig, section, "membrane")
        require(self.initial_damage is None or self.cfg.damage is not None,
                "membrane.initial_damage", "needs a [membrane.damage] table (k_p, Y_D)")
        if case is not None and "flow" in getattr(case, "sections", {}) \
                and case.solver("flow") == "flow":
            self._check_fits(case.sections["flow"])
        self.membrane = None
        self._diag = None

    def _extent(self):
        """Centre and radius of the sphere that holds the initial mesh."""
        mc = self.cfg.mesh
        if mc.kind != "file":
            return np.asarray(mc.center, dtype=float), float(mc.radius)
        x, _ = read_mesh(mc.file, "membrane.mesh.file", mc.scale, mc.center)
        c = x.mean(axis=0)
        return c, float(np.sqrt(((x - c) ** 2).sum(axis=1)).max())

    def _check_fits(self, flow_table):
        """Refuse, before the run, a cell whose centre is not in the project flow's fluid or
        that does not fit between its walls (:meth:`flow_lbm.participant.FlowSection.
        sphere_clearance`): it would fail at step 0 or leave the lattice."""
        flow = build(FlowSection, dict(flow_table), "flow")
        if flow.scene == "crossslot":
            half = 0.5 * KERNELS[flow.kernel].width
            shape = flow.lattice_shape
            self._faces = tuple((a, half, shape[a] - 1 - half) for a in (0, 2))
        center, radius = self._extent()
        clearance, what = flow.sphere_clearance(center)
        c = ", ".join(f"{v:g}" for v in center)
        require(clearance > 0.0, "membrane.mesh.center",
                f"({c}) is not in the fluid of the {flow.scene} lattice {flow.lattice_shape} "
                f"(beyond the nearest {what})")
        require(radius < clearance, "membrane.mesh.radius",
                f"a cell of radius {radius:g} at ({c}) does not fit in the {flow.scene} fluid: "
                f"nearest is the {what}, {clearance:.3g} from its centre")

    def _sizes(self):
        mc = self.cfg.mesh
        if mc.kind == "octahedron":
            return 4 * 4**mc.refinement + 2, 8 * 4**mc.refinement
        if mc.kind == "icosahedron":
            return 10 * 4**mc.refinement + 2, 20 * 4**mc.refinement
        x, t = read_mesh(mc.file, "membrane.mesh.file", mc.scale, mc.center)
        return len(x), len(t)

    def declare(self):
        n, m = self._sizes()
        return Declaration(self.role, writes={
            "membrane.triangles": ((m, 3), "int64"),
            "membrane.positions": ((n, 3), "float64"),
            "membrane.forces": ((n, 3), "float64"),
            "membrane.permeability": ((m,), "float64"),
        }, reads={"membrane.velocities": True})

    def initialize(self, context, inputs):
        self.membrane = m = Membrane.from_config(self.cfg)
        if self.initial_damage is not None:
            m.d[:] = float(self.initial_damage)
            m.factor[:] = np.maximum(1.0 - m.d, m.damage_params.residual)
        m.forces()  # compiles (or loads) the force kernels here, not in the first step's timing
        self._perm = np.zeros(m.n_triangles)
        self.volume0 = None
        self.exit_step = -1
        self.first_damage = None if self.initial_damage is None else (-1, 0.0, 0.0, 0.0)
        self.nsteps = getattr(context, "nsteps", 0)
        self.writer = None
        self._vel = np.zeros_like(m.positions)
        if self.output_every and getattr(context, "out_dir", None) is not None:
            restart = getattr(context, "restart_step", None)
            if restart is None:
                self.writer = RunWriter(context.out_dir, "membrane")
                self._write()
            else:
                self.writer = resume_run_writer(context.out_dir, "membrane", restart)
        return {"membrane.triangles": m.triangles, "membrane.positions": m.positions}

    def advance(self, stage, step, inputs):
        m = self.membrane
        if self.exit_step < 0 and self._faces:
            self._check_exit(step)
        if self.exit_step >= 0:
            return self._parked(stage, step, inputs)
        if stage == "forces":
            m.update_damage()
            if self.first_damage is None and m.damage_params is not None and m.d.max() > 0:
                self._locate_first_damage(step)
            f = m.forces()
            m.check_forces(f, step)
            m.permeability_triangles(out=self._perm)
            return {"membrane.forces": f, "membrane.permeability": self._perm}
        m.check_velocities(inputs["membrane.velocities"], step)
        m.move(inputs["membrane.velocities"], dt=1.0)
        if self.writer is not None and (m.step % self.output_every == 0 or m.step == self.nsteps):
            self._vel[...] = inputs["membrane.velocities"]
            self._write()
        return {"membrane.positions": m.positions}

    def _check_exit(self, step):
        """Mark the cell gone (``on_exit = "park"``) or stop the run (``"stop"``) once a node
        is within the kernel half-width of an opening layer."""
        x = self.membrane.positions
        for a, lo, hi in self._faces:
            xmin, xmax = float(x[:, a].min()), float(x[:, a].max())
            if xmin >= lo and xmax <= hi:
                continue
            side = f"{'xyz'[a]} = {0 if xmin < lo else hi + lo:g}"
            what = (f"the cell reached the opening {side} at step {step} (a node within the "
                    f"kernel half-width {lo:g} of it; nodes span [{xmin:.3g}, {xmax:.3g}])")
            if self.on_exit == "stop":
                raise InstabilityError("membrane exit", step, f"axis {'xyz'[a]}",
                                       what + '; membrane.on_exit = "park" lets the flow continue')
            self._park(step)
            print(f"membrane: {what}; the cell is gone from now on: no forces, permeability "
                  'inf (no membrane for the solute), nodes parked where they are '
                  '(membrane.on_exit = "park")', file=sys.stderr)
            return

    def _park(self, step):
        self.exit_step = step
        self._zero_forces = np.zeros_like(self.membrane.positions)
        self._perm[:] = np.inf

    def _parked(self, stage, step, inputs):
        """The stages of a cell that has left: zero forces, infinite permeability, fixed nodes (the
        interpolated velocities are still checked: they are the flow's at the outlet)."""
        m = self.membrane
        if stage == "forces":
            return {"membrane.forces": self._zero_forces, "membrane.permeability": self._perm}
        m.check_velocities(inputs["membrane.velocities"], step)
        m.step += 1
        m.time += 1.0
        if self.writer is not None and (m.step % self.output_every == 0 or m.step == self.nsteps):
            self._vel[...] = inputs["membrane.velocities"]
            self._write()
        return {"membrane.positions": m.positions}

    def _locate_first_damage(self, step):
        """Step and direction (unit vector from the centroid, x flow, y vorticity, z gradient)
        of the most damaged triangle when damage first appears."""
        m = self.membrane
        t = int(np.argmax(m.d))
        r = m.positions[m.triangles[t]].mean(axis=0) - m.positions.mean(axis=0)
        r = r / np.linalg.norm(r)
        self.first_damage = (step, float(r[0]), float(r[1]), float(r[2]))

    def _write(self):
        m = self.membrane
        self.writer.write_mesh(m.step, float(m.step), m.positions, m.triangles,
                               point_data={"velocity": self._vel},
                               cell_data={"damage": m.d, "permeability":
                                          m.permeability_triangles()})

    def diagnostics(self, step):
        if self._diag is None or (step + 1) % self.diagnostics_every == 0:
            d = {k: float(v) for k, v in self.membrane.diagnostics().items()}
            d.update(inertia_ellipsoid(self.membrane.positions, self.membrane.triangles))
            if self.volume0 is None:
                self.volume0 = volume(self.membrane.reference_positions, self.membrane.triangles)
            d["volume_change"] = d["volume"] / self.volume0 - 1.0
            fd = self.first_damage or (-1, 0.0, 0.0, 0.0)
            d.update(first_damage_step=float(fd[0]), first_damage_nx=fd[1],
                     first_damage_ny=fd[2], first_damage_nz=fd[3])
            self._diag = d
        if self._diag.get("exit_step") != float(self.exit_step):
            self._diag = {**self._diag, "exited": float(self.exit_step >= 0),
                          "exit_step": float(self.exit_step)}
        return self._diag

    def finalize(self):
        if self.writer is not None:
            self.writer.close()
        d = self.membrane.diagnostics()
        out = {"membrane_" + k: v for k, v in d.items()}
        out.update({"membrane_" + k: v for k, v in
                    inertia_ellipsoid(self.membrane.positions, self.membrane.triangles).items()})
        return out

    def checkpoint_state(self):
        arrays = self.membrane.state_arrays()
        keys = None if self._diag is None else list(self._diag)
        if keys is not None:
            arrays["held_diagnostics"] = np.array([self._diag[k] for k in keys], dtype=np.float64)
        return arrays, {"held_diagnostics": keys,
                        "volume0": None if self.volume0 is None else float(self.volume0),
                        "exit_step": self.exit_step,
                        "first_damage": None if self.first_damage is None
                        else list(self.first_damage)}

    def restore_state(self, arrays, meta):
        self.membrane.load_state(arrays)
        keys = meta["held_diagnostics"]
        self._diag = None if keys is None else {
            k: float(v) for k, v in zip(keys, arrays["held_diagnostics"])}
        self.volume0 = meta["volume0"]
        self.exit_step = -1
        if int(meta.get("exit_step", -1)) >= 0:
            self._park(int(meta["exit_step"]))
        fd = meta["first_damage"]
        self.first_damage = None if fd is None else (int(fd[0]), *(float(v) for v in fd[1:]))
