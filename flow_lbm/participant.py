"""Adapter of the D3Q19 flow solver to the coupler (:class:`coupler.participant.Participant`).

One stage, ``step`` (coupler.contract): with the membrane of the previous step (positions
``X^n``, forces ``F^n`` on the fluid)

1. viscosity contrast (``viscosity_ratio != 1`` only): inside flags of ``X^n``
   (:func:`runtime.geometry.inside_flags_box`) -> relaxation time per node
   ``tau = 1/2 + lambda (tau_out - 1/2)`` inside, ``tau_out`` outside, updated on the box
   around the membrane only (the previous box reset, the current one computed: no
   full-lattice pass per step; equal bit for bit to the full computation, tested);
2. support of ``X^n`` (:class:`flow_lbm.ib.Support`: nodes and delta weights, computed once
   per step, with the fluid mask when the scene has solid nodes) and spreading
   ``f(x) = sum_p F_p delta_h(x - X_p)`` into the solver's force field (Guo forcing);
3. one collide-and-stream step; with mass-flux openings everywhere (cross-slot) the interior
   mass is levelled (:meth:`flow_lbm.solver.FlowSolver.level_mass`, to the mass after set-up)
   every ``check_every`` steps at absolute solver steps (``time_step % check_every == 0``, the
   spin-up included), as :func:`flow_lbm.scenes.run_scene` does, so a restart or a replay
   levels at the same steps;
4. ``flow.velocity`` (when a partner reads it): the Guo velocity ``u = (sum_i f_i c_i +
   f/2) / rho`` that the collision of this step used (state at the start of the step, force
   ``F^n``), written by the fused bulk kernel (:meth:`FlowSolver.step` ``velocity_out``) into
   the transport's shared-memory slot when it has one (no separate pass, no copy); the
   opening face nodes get their prescribed values. The transport thus advances from t^n on
   u^n (explicit in the velocity);
5. velocity after the step on the box around the membrane (the solver's ``velocity_box``)
   and interpolation at the nodes
   ``U_p = sum_x u(x) delta_h(x - X_p)`` with the same support (the points did not move;
   Peskin 2002 eqs. 4.7-4.8): interpolation is the transpose of the spreading, masked nodes
   included.

Scenes (``[flow] scene``):

* ``"shear"``: a box periodic in x and y between two plates z = 0 and z = nz - 1 whose node
  layers carry the prescribed velocities ``-+U`` along x (non-equilibrium extrapolation,
  :class:`flow_lbm.boundaries.Inlet` used as a velocity boundary), so ``u_x = shear_rate
  (z - zc)`` with ``zc = (nz - 1)/2`` and ``U = shear_rate (nz - 1)/2``. The flow core has no
  moving Bouzidi wall; the NEE plates impose the wall velocity exactly at the node layer.
  Started from the exact linear profile.
* ``"crossslot"``: :func:`flow_lbm.crossslot.crossslot`, velocity profiles at the four
  openings; ``spinup_steps`` steps of the flow alone before the coupled run (the cell
  enters a developed flow), from rest plus, with ``perturbation``, the swirl that seeds the
  spiral vortex (:meth:`flow_lbm.crossslot.CrossSlot.swirl`); the spun-up flow is cached
  (``background``, :meth:`FlowParticipant.background_key`), so a sweep over the membrane's
  parameters spins the flow up once. Lattices whose cell Reynolds number ``U/nu = Re/W``
  exceeds :data:`flow_lbm.crossslot.MAX_CELL_RE` (known to blow up) are refused, naming
  the resolution that works.
* ``"periodic"``: a fully periodic box with a uniform ``body_force``.

``flow.velocity`` is a required contract field; when no partner reads it, the array returned
each step is refreshed only every ``check_every`` steps (and the box around the membrane every
step, for the interpolation), which saves a full-lattice pass per step.

Before anything runs, the section refuses what cannot work: a cross-slot Mach number
``2.09626 U / c_s`` above 0.1, an inner relaxation time ``1/2 + lambda (tau - 1/2)`` below
0.505, a shear plate speed >= 0.1; :meth:`FlowSection.sphere_clearance` tells the membrane's
adapter whether its cell lies in the fluid. Blow-ups (:data:`runtime.errors.SPEED_BOUND`):
the velocity on the box around the membrane is checked every step (it is computed for the
interpolation anyway), the whole lattice, spin-up included, every :func:`check_interval` steps
(derived from the fastest speed; on the velocity the fused collision writes, no extra pass);
a failure raises :class:`~runtime.errors.InstabilityError` with the step, the node and |u|.

Storage and ranks. The solver comes from :func:`flow_lbm.parallel.make_solver` and is used
through :class:`flow_lbm.interface.FlowSolverInterface` only: ``flow.storage`` picks dense or
sparse populations (the same results bit for bit), ``flow.precision`` their type (float64 or
float32; the interface fields stay float64). Built with ``comm`` of several ranks
(``FlowParticipant(section, case, comm)``), the lattice lies in MPI slabs
(:class:`flow_lbm.parallel.DistributedFlowSolver`): every rank runs the same coupled loop on
the same whole-lattice interface fields (the solver assembles the velocity on every rank), the
force and relaxation-time fields are computed on the whole lattice and copied into each slab
on the membrane's box, and rank 0 writes; the one-process result bit for bit (tested). The
coupler's MPI transport does not yet start a participant on several ranks.

Checkpoints of a coupled run (:mod:`coupler.restart`): the solver state
(:meth:`FlowSolver.state_arrays`: populations, time step and so the AA parity, force field,
relaxation times per node), the velocity field last returned (it is refreshed only every
``check_every`` steps when unread), the box of the last spreading, the step counter, the last
checked speed, the step of the next blow-up check and the mass-levelling target. A restarted
run skips the spin-up (the state replaces it).
"""

from __future__ import annotations

import functools
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numba
import numpy as np
from numba import njit, prange

from coupler.contract import Declaration
from coupler.participant import Participant
from flow_lbm.background import DEFAULT_DIR, key_hash
from flow_lbm.boundaries import Inlet
from flow_lbm.collision import WALL_MAGIC
from flow_lbm.crossslot import MAX_CELL_RE, arm_layers, crossslot, min_stable_resolution
from flow_lbm.ib import KERNELS, Support, sheet_magic
from flow_lbm.interface import STORAGES
from flow_lbm.parallel import DistributedFlowSolver, NullWriter, is_root, make_solver
from flow_lbm.prolong import prolong_fields
from flow_lbm.units import CS, MACH_LIMIT, SQUARE_DUCT_PEAK_RATIO
from runtime.caseio import build, require
from runtime.checkpoint import has_checkpoint, load_checkpoint, save_checkpoint
from runtime.errors import SPEED_BOUND, CaseError, InstabilityError
from runtime.geometry import inside_flags_box, mesh_box
from runtime.numba_env import numba_threads
from runtime.output import RunWriter, resume_run_writer
from runtime.progress import Progress

__all__ = ["FlowParticipant", "FlowSection", "macroscopic_velocity"]

SCENES = ("shear", "crossslot", "periodic")
#: ``flow.precision`` values: the solvers' population types.
PRECISIONS = ("float64", "float32")

#: ``flow.background = "auto"`` caches spin-ups of at least this many steps: shorter ones
#: (tests, smoke runs) are not worth a lattice-sized file in the cache.
BACKGROUND_MIN_STEPS = 1000
#: Format version in every cached spin-up's key: bump it when the spin-up changes meaning.
BACKGROUND_FORMAT = "coupled-flow-spinup-1"


@dataclass(frozen=True)
class FlowSection:
    """The ``[flow]`` table of a coupled case (lattice units).

    Attributes
    ----------
    scene : str
        ``"shear"``, ``"crossslot"`` or ``"periodic"`` (module docstring).
    shape : tuple of float
        Lattice (nx, ny, nz), integers (shear and periodic scenes).
    shear_rate : float
        Shear scene: ``du_x/dz`` (>= 0); the plates move at ``-+shear_rate (nz - 1)/2``.
    body_force : tuple of float
        Periodic scene: uniform force density.
    tau : float
        Relaxation time of the outer fluid (> 0.505); ``nu = (tau - 1/2)/3``.
    collision : str
        ``"trt"`` (default) or ``"bgk"``.
    magic : float, optional
        TRT magic parameter Lambda (> 0). Default (absent): :attr:`resolved_magic`, which
        depends on the scene: the wall-exact 3/16 in the cross-slot (bounce-back walls), and
        in the wall-free shear and periodic scenes the value of the delta kernel at which a
        membrane moves at its sharp-interface velocity (:func:`flow_lbm.ib.sheet_magic`: 1.90
        for peskin4), which removes most of the first-order IB error of a cell's deformation
        (docs/validation/capsule_shear.md: +7.8 % -> +3.5 % in D at a = 8). In the cross-slot
        that value would cost the walls their accuracy (duct L2 error 2e-4 -> 1.4e-2 at 32
        across): there the membrane gets it through ``membrane_magic`` instead.
    membrane_magic : float, optional
        TRT Lambda of the nodes around the membrane (its support box grown by
        :attr:`flow_lbm.solver.FlowSolver.MAGIC_MARGIN` nodes, never at or next to a wall),
        every other node keeping ``magic``: one configuration right at the walls and at the
        membrane (docs/validation/capsule_shear.md, "One configuration"). Default
        (:attr:`resolved_membrane_magic`): :func:`flow_lbm.ib.sheet_magic` in the cross-slot
        with TRT, none elsewhere (the whole lattice uses ``magic``); > 0.
    kernel : str
        Immersed-boundary delta kernel (:data:`flow_lbm.ib.KERNELS`, default ``"peskin4"``).
    viscosity_ratio : float
        lambda = mu_in / mu_out (> 0); 1 skips the inside flags.
    resolution : int
        Cross-slot: fluid nodes across each arm.
    arm_length : float
        Cross-slot: arm length in units of l.
    u_mean : float
        Cross-slot: mean inlet speed (lattice units); 0 with ``re`` > 0: from ``re``.
    re : float
        Cross-slot: Re = U W / nu; with ``u_mean`` = 0, ``u_mean = re nu / W``.
    wall_offset : float
        Cross-slot wall distance beyond the last node rows, (0, 1].
    spinup_steps : int
        Flow-only steps before the coupled run (cross-slot), >= 0.
    spinup_coarse : int
        Cross-slot, grid sequencing (:mod:`flow_lbm.prolong`): with ``k > 0`` the spin-up runs
        on the lattice with half the nodes across (same U and Re, ``tau - 1/2`` halved) for
        ``spinup_steps / 2`` of its steps (the same time in units of ``l / U``), is interpolated
        onto this lattice and relaxes there for ``k`` steps. 0 (default): ``spinup_steps``
        steps from rest on this lattice. Needs an even ``resolution`` of at least 16, walls at
        ``wall_offset = 0.5`` and arms whose node count halves. At Re 40, 40 across, 1.5 l/U
        of relaxation leave the flow within 0.2 % (RMS) of the 10 l/U spin-up from rest, closer
        than that spin-up's own change from 10 to 12 l/U, at 1/5.7 of its cost
        (docs/validation/spinup_prolongation.md).
    perturbation : float
        Cross-slot: amplitude, in units of U, of the swirl about the outlet axis added to
        the fluid at rest at the start of the spin-up
        (:meth:`flow_lbm.crossslot.CrossSlot.swirl`, deterministic), in [-0.5, 0.5]; 0 (the
        default) keeps the mirror-symmetric start, which above the critical Re (about 42)
        converges to the unstable symmetric state; 0.1 lets the spiral vortex grow (the
        study's Re 80 regime; 12 across at Re 48 it reaches the steady spiral in about 25000
        steps, docs/validation/crossslot_stability.md). Its sign picks the spiral's sense
        (positive: ``omega_z > 0``).
    background : str
        Cached steady background flow of the cross-slot spin-up (:mod:`flow_lbm.background`
        layout): ``"auto"`` (default) looks the spun-up flow up under a key of the
        flow-relevant parameters only (:meth:`FlowParticipant.background_key`: resolution,
        geometry, tau, U, Re, collision, magic, precision, perturbation, spin-up steps and
        levelling; not the membrane or the transport, so a sweep over Ca or eta spins the
        flow up once) and loads it, or spins up and saves it, when ``spinup_steps >=``
        :data:`BACKGROUND_MIN_STEPS`; ``"on"``: the same for any spin-up; ``"off"``: never.
        A loaded flow equals the spun-up one bit for bit (tested).
    background_dir : str
        Folder of the cache (relative to the working directory); default
        ``build/flow-cache/`` in the repository.
    check_every : int
        Steps between refreshes of an unread ``flow.velocity`` and mass levellings, and the
        longest interval between two whole-lattice blow-up checks (|u| finite and below
        :data:`runtime.errors.SPEED_BOUND`; they run every :func:`check_interval` steps,
        derived from the fastest speed; the box around the membrane is checked every step),
        >= 1.
    output_every : int
        Write velocity and density to ``<out>/flow.h5`` (+ ``flow.xdmf`` for ParaView) every
        this many steps, and at the start and the end; 0: never.
    threads : int, optional
        numba threads of the bulk kernel (default: the coupler's thread count).
    spinup_threads : int, optional
        numba threads of the flow-only spin-up, during which the other participants wait
        (default: every thread this process may start, ``NUMBA_NUM_THREADS``, which the
        launcher sets to the run's cores for the flow process). The populations are the same
        bits at any count (each node's update is independent, the mass levelling sums in one
        fixed order, :mod:`flow_lbm.mass`).
    storage : str
        Population storage (:data:`flow_lbm.interface.STORAGES`): ``"dense"`` (default, the
        whole lattice) or ``"sparse"`` (the fluid nodes only, :mod:`flow_lbm.sparse`; a
        third of the cross-slot's lattice is fluid). Same results (bitwise, tested); the
        checkpoints and the cached spin-up of one storage do not load into the other.
    precision : str
        Floating-point type of the populations, force and relaxation-time fields:
        ``"float64"`` (default) or ``"float32"`` (half the memory; the coarse spin-up too).
        The interface fields (``flow.velocity``, ``membrane.velocities``) stay float64;
        checkpoints and cached spin-ups hold the populations in this type and load only
        into a run of the same precision (part of :meth:`FlowParticipant.background_key`).
        On the Re 40 cross-slot at 16 across, float32 stays within 1e-6 of float64 on
        D_XZ(t) and 1e-5 (relative) on c-bar (tests/coupler/test_participant_options.py).
    """

    scene: str = "shear"
    shape: tuple[float, ...] = (32.0, 16.0, 32.0)
    shear_rate: float = 0.0
    body_force: tuple[float, ...] = (0.0, 0.0, 0.0)
    tau: float = 1.0
    collision: str = "trt"
    magic: Optional[float] = None
    membrane_magic: Optional[float] = None
    kernel: str = "peskin4"
    viscosity_ratio: float = 1.0
    resolution: int = 16
    arm_length: float = 3.0
    u_mean: float = 0.0
    re: float = 0.0
    wall_offset: float = 0.5
    spinup_steps: int = 0
    spinup_coarse: int = 0
    perturbation: float = 0.0
    background: str = "auto"
    background_dir: str = ""
    check_every: int = 100
    output_every: int = 0
    threads: Optional[int] = None
    spinup_threads: Optional[int] = None
    storage: str = "dense"
    precision: str = "float64"

    def __post_init__(self):
        require(self.scene in SCENES, "scene", f"{self.scene!r} is not one of {', '.join(SCENES)}")
        require(len(self.shape) == 3 and all(s >= 4 and s == int(s) for s in self.shape),
                "shape", f"needs 3 integers >= 4, got {self.shape}")
        require(self.shear_rate >= 0.0, "shear_rate", "must be >= 0")
        require(len(self.body_force) == 3, "body_force", "needs 3 components")
        require(self.tau >= 0.505, "tau", f"must be >= 0.505, got {self.tau}")
        require(self.collision in ("trt", "bgk"), "collision", f"{self.collision!r}: trt or bgk")
        require(self.magic is None or self.magic > 0, "magic", f"must be > 0, got {self.magic}")
        require(self.membrane_magic is None or self.membrane_magic > 0, "membrane_magic",
                f"must be > 0, got {self.membrane_magic}")
        require(self.membrane_magic is None or self.collision == "trt", "membrane_magic",
                "needs collision = 'trt'")
        require(self.kernel in KERNELS, "kernel", f"{self.kernel!r} is not one of {', '.join(KERNELS)}")
        require(self.viscosity_ratio > 0.0, "viscosity_ratio", "must be > 0")
        require(self.resolution >= 4, "resolution", "must be >= 4")
        require(self.arm_length > 0, "arm_length", "must be > 0")
        require(self.u_mean >= 0, "u_mean", f"must be >= 0, got {self.u_mean}")
        require(self.re >= 0, "re", f"must be >= 0, got {self.re}")
        require(self.scene != "crossslot" or self.u_mean > 0 or self.re > 0, "u_mean",
                "the cross-slot needs u_mean or re")
        if self.scene == "crossslot" and self.u_mean > 0 and self.re > 0:
            re = self.u_mean * (self.resolution - 1 + 2 * self.wall_offset) / self.nu
            require(abs(re / self.re - 1) < 0.01, "re",
                    f"{self.re:g} given, but u_mean W / nu = {re:.4g} (give one of them, or tau "
                    "to match)")
        require(0.0 < self.wall_offset <= 1.0, "wall_offset", "must lie in (0, 1]")
        require(self.spinup_steps >= 0, "spinup_steps", "must be >= 0")
        require(self.spinup_coarse >= 0, "spinup_coarse", "must be >= 0 (0: from rest)")
        if self.spinup_coarse:
            require(self.scene == "crossslot", "spinup_coarse", "only the cross-slot scene has one")
            require(self.resolution % 2 == 0 and self.resolution >= 16, "spinup_coarse",
                    f"needs an even resolution >= 16 (the coarse lattice has half), got "
                    f"{self.resolution}")
            require(self.wall_offset == 0.5, "spinup_coarse",
                    f"needs halfway walls (wall_offset = 0.5), got {self.wall_offset}")
            m_f, m_c = (arm_layers(n, self.arm_length, self.wall_offset)
                        for n in (self.resolution, self.resolution // 2))
            require(m_f == 2 * m_c, "spinup_coarse",
                    f"the arms have {m_f} node layers here and {m_c} on the coarse lattice; "
                    "choose an arm_length whose layers halve")
        require(0.0 <= abs(self.perturbation) <= 0.5, "perturbation",
                f"must lie in [-0.5, 0.5] (units of U), got {self.perturbation}")
        require(self.perturbation == 0.0 or self.scene == "crossslot", "perturbation",
                "only the cross-slot scene has one")
        require(self.background in ("auto", "on", "off"), "background",
                f"{self.background!r}: auto, on or off")
        if self.scene == "crossslot":
            width = self.resolution - 1 + 2 * self.wall_offset
            cell = self.crossslot_u_mean() / self.nu
            require(cell <= MAX_CELL_RE * (1 + 1e-12), "resolution",
                    f"{self.resolution} nodes across is too coarse for flow.re = "
                    f"{cell * width:.4g}: the cell Reynolds number U/nu = Re/W = {cell:.3g} "
                    f"exceeds {MAX_CELL_RE}, where the cross-slot is known to blow up; use "
                    f"flow.resolution >= {min_stable_resolution(cell * width, self.wall_offset)}"
                    f" (case.nodes_across in a case given in groups) or flow.re <= "
                    f"{MAX_CELL_RE * width:.4g} at this resolution")
        require(self.check_every >= 1, "check_every", "must be >= 1")
        require(self.output_every >= 0, "output_every", "must be >= 0")
        require(self.threads is None or self.threads >= 1, "threads", "must be >= 1")
        require(self.spinup_threads is None or self.spinup_threads >= 1, "spinup_threads",
                "must be >= 1")
        require(self.storage in STORAGES, "storage", f"{self.storage!r}: {' or '.join(STORAGES)}")
        require(self.precision in PRECISIONS, "precision",
                f"{self.precision!r}: {' or '.join(PRECISIONS)}")
        if self.scene == "shear":
            speed = self.shear_rate * 0.5 * (self.shape[2] - 1)
            require(speed < 0.1, "shear_rate", f"plate speed {speed:.3g} >= 0.1 (Mach limit)")
        if self.scene == "crossslot":
            u = self.crossslot_u_mean()
            mach = SQUARE_DUCT_PEAK_RATIO * u / CS
            require(mach <= MACH_LIMIT * (1 + 1e-12), "u_mean" if self.u_mean > 0 else "re",
                    f"Mach number u_max/c_s = {mach:.3g} (u_mean = {u:.4g}, u_max = "
                    f"{SQUARE_DUCT_PEAK_RATIO} u_mean) exceeds {MACH_LIMIT}: needs u_mean <= "
                    f"{MACH_LIMIT * CS / SQUARE_DUCT_PEAK_RATIO:.4g} (lower re or raise tau)")
        if self.viscosity_ratio != 1.0:
            tau_in = 0.5 + self.viscosity_ratio * (self.tau - 0.5)
            require(tau_in >= 0.505, "viscosity_ratio",
                    f"{self.viscosity_ratio:g} gives the inner fluid tau = 1/2 + lambda (tau - "
                    f"1/2) = {tau_in:.4g} < 0.505 (unstable); raise tau or viscosity_ratio")

    @property
    def nu(self) -> float:
        """Kinematic viscosity of the outer fluid, ``(tau - 1/2)/3``."""
        return (self.tau - 0.5) / 3.0

    @property
    def resolved_magic(self) -> float:
        """The TRT magic parameter used: ``magic``, or the scene's default (``magic``)."""
        if self.magic is not None:
            return float(self.magic)
        if self.scene == "crossslot":
            return WALL_MAGIC

        return sheet_magic(self.kernel)

    @property
    def resolved_membrane_magic(self) -> Optional[float]:
        """The TRT Lambda around the membrane (``membrane_magic``, or the scene's default:
        :func:`flow_lbm.ib.sheet_magic` in the cross-slot with TRT), None for none."""
        if self.membrane_magic is not None:
            return float(self.membrane_magic)
        if self.scene == "crossslot" and self.collision == "trt":
            return sheet_magic(self.kernel)
        return None

    @property
    def lattice_shape(self) -> tuple:
        """Lattice (nx, ny, nz): ``shape``, or that of :func:`flow_lbm.crossslot.crossslot`
        (``(n + 2m, n, n + 2m)``, ``m = max(2, round(arm_length l))``), without building it."""
        if self.scene != "crossslot":
            return tuple(int(v) for v in self.shape)
        n = self.resolution
        m = arm_layers(n, self.arm_length, self.wall_offset)
        return (n + 2 * m, n, n + 2 * m)

    @property
    def reference_speed(self) -> float:
        """Largest speed the scene drives (lattice units): the peak ``2.09626 U`` of the
        developed inlet profile (cross-slot), the plate speed (shear), 0 (periodic: its body
        force sets no steady speed)."""
        if self.scene == "crossslot":
            return SQUARE_DUCT_PEAK_RATIO * self.crossslot_u_mean()
        if self.scene == "shear":
            return self.shear_rate * 0.5 * (self.shape[2] - 1)
        return 0.0

    def sphere_clearance(self, center) -> tuple:
        """Distance from ``center`` (node coordinates) to the nearest wall, plate, opening
        or periodic image boundary of the scene's fluid, and what that boundary is.

        A cell of radius ``a`` at ``center`` lies in the fluid when ``a`` is below it.
        Cross-slot: the fluid is the union of the x and z bars ``|z - cz| < l`` or
        ``|x - cx| < l`` with ``|y - cy| < l`` (``l`` the half width, walls ``wall_offset``
        beyond the node rows), between the opening layers ``0`` and ``n - 1`` along x and z.
        Shear: between the plate layers ``z = 0`` and ``nz - 1``; periodic axes: half the
        period (a larger cell touches its own image). A negative distance: ``center`` is not
        in the fluid.
        """
        shape = self.lattice_shape
        p = [float(v) for v in center]
        cands = []
        if self.scene == "crossslot":
            half = 0.5 * (self.resolution - 1 + 2 * self.wall_offset)
            c = [(n - 1) / 2.0 for n in shape]
            cands.append((half - abs(p[1] - c[1]), "channel wall along y"))
            inside = abs(p[0] - c[0]) < half or abs(p[2] - c[2]) < half
            corner = min(math.hypot(max(0.0, half - sx * (p[0] - c[0])),
                                    max(0.0, half - sz * (p[2] - c[2])))
                         for sx in (-1, 1) for sz in (-1, 1))
            cands.append((corner if inside else -corner, "channel wall in x-z"))
            for a in (0, 2):
                cands.append((min(p[a], shape[a] - 1 - p[a]), f"opening along {'xyz'[a]}"))
        else:
            periodic = (True, True, self.scene != "shear")
            for a in range(3):
                if not 0.0 <= p[a] <= shape[a] - 1:
                    cands.append((-1.0, f"lattice end along {'xyz'[a]}"))
                elif periodic[a]:
                    cands.append((0.5 * shape[a], f"half the period along {'xyz'[a]}"))
                else:
                    cands.append((min(p[a], shape[a] - 1 - p[a]), "plate along z"))
        return min(cands)

    def crossslot_u_mean(self) -> float:
        """Mean inlet speed of the cross-slot (``u_mean``, or ``re nu / W``)."""
        if self.u_mean > 0:
            return self.u_mean
        width = self.resolution - 1 + 2 * self.wall_offset
        return self.re * self.nu / width


@njit(cache=True, nogil=True, parallel=True)
def _speed_scan(u, lo0, hi0, lo1, hi1, lo2, hi2, bound, row_max, row_bad):
    """Per x row ``i`` of the box [lo, hi) of the field ``u`` (3, nx, ny, nz): the largest
    ``|u|^2`` into ``row_max[i]`` and the flat lattice index of the first node whose speed is
    not finite or above ``bound`` into ``row_bad[i]`` (-1: none). One read of the box, no
    allocation (the blow-up check, :meth:`FlowParticipant._scan`)."""
    b2 = bound * bound
    ny, nz = u.shape[2], u.shape[3]
    for i in prange(lo0, hi0):
        m = 0.0
        bad = -1
        for j in range(lo1, hi1):
            for k in range(lo2, hi2):
                s2 = u[0, i, j, k] * u[0, i, j, k] + u[1, i, j, k] * u[1, i, j, k] \
                    + u[2, i, j, k] * u[2, i, j, k]
                if s2 > m:
                    m = s2
                if bad < 0 and not s2 <= b2:  # NaN compares false
                    bad = (i * ny + j) * nz + k
        row_max[i] = m
        row_bad[i] = bad


def check_interval(speed: float, bound: float, longest: int, accel: float = 0.0) -> int:
    """Steps until the next full-lattice blow-up check when the fastest speed is ``speed``.

    Model: between two checks the fastest speed grows at most as ``u_{n+1} = g u_n + a``:
    a disturbance is amplified by at most ``g = 1 + bound / c_s`` per step (``c_s^2 = 1/3``,
    D3Q19; the departure from equilibrium that the collision amplifies is of relative order
    Ma = |u|/c_s, below ``bound / c_s`` until the check fails), and a uniform body force adds
    ``a = |F| / rho`` per step. From ``u_0 = speed`` this reaches ``bound`` after no fewer than

        k = ln((bound + b) / (u_0 + b)) / ln g,   b = a / (g - 1)

    steps, so a check every ``floor(k)`` steps (at least 1, at most ``longest``) sees a
    blow-up within about one interval of its crossing the bound, while the values are finite
    (from the bound the quadratic equilibrium still needs ~10 steps to overflow). With
    ``bound = 0.3`` (g = 1.52): ``u_max = 0.052`` (the demo cross-slot) -> 4 steps, 0.025 (a
    shear plate) -> 5, 0.005 -> 9; at rest without a force: ``longest``.
    """
    g = 1.0 + bound / math.sqrt(1.0 / 3.0)
    b = max(accel, 0.0) / (g - 1.0)
    u0 = max(speed, 0.0) + b
    if not u0 > 0.0:
        return longest
    if speed >= bound:
        return 1
    return max(1, min(longest, int(math.log((bound + b) / u0) / math.log(g))))


def macroscopic_velocity(solver, out, box=None):
    """Velocity of ``solver`` into ``out`` (3, nx, ny, nz), on ``box = ((lo0, hi0), (lo1,
    hi1), (lo2, hi2))`` or everywhere: :meth:`flow_lbm.interface.FlowSolverInterface.velocity_box`."""
    return solver.velocity_box(out, box)


@njit(cache=True, nogil=True)
def _contrast_reset(inside, tau, tau_out, lo0, hi0, lo1, hi1, lo2, hi2):
    """Outside flags and ``tau = tau_out`` on the box [lo, hi) (the previous membrane box)."""
    for i in range(lo0, hi0):
        for j in range(lo1, hi1):
            for k in range(lo2, hi2):
                inside[i, j, k] = False
                tau[i, j, k] = tau_out


@njit(cache=True, nogil=True)
def _contrast_tau(inside, tau, tau_in, tau_out, lo0, hi0, lo1, hi1, lo2, hi2):
    """Relaxation time per node on the box [lo, hi): ``tau_in = 1/2 + lambda (tau_out - 1/2)``
    (``nu = c_s^2 (tau - 1/2)``, c_s^2 = 1/3, so ``nu_in = lambda nu_out``) where the node is
    inside the membrane, ``tau_out`` elsewhere."""
    for i in range(lo0, hi0):
        for j in range(lo1, hi1):
            for k in range(lo2, hi2):
                tau[i, j, k] = tau_in if inside[i, j, k] else tau_out


def support_box(x, width, shape, periodic):
    """Index box ``((lo0, hi0), (lo1, hi1), (lo2, hi2))`` (half-open) covering the delta
    supports of the points ``x`` (N, 3) for a kernel of ``width`` 2, 3 or 4: the support of
    X along an axis is ``ceil(X - w/2) .. ceil(X - w/2) + w - 1``, inside
    ``[ceil(X - w/2), floor(X + w/2)]``, the box of the union of the supports. That bound
    is mirror-symmetric (the box of the mirror image of ``x`` about a node or a half-node
    plane is the mirror image of the box), which a symmetric scene needs wherever the box
    decides something (the membrane's TRT Lambda region, :meth:`FlowSolver.set_force_magic_box`).
    Clipped to the lattice; the whole axis where the supports cross a periodic boundary."""
    box = []
    half = 0.5 * width
    for a in range(3):
        lo = int(math.ceil(x[:, a].min() - half))
        hi = int(math.floor(x[:, a].max() + half)) + 1
        if lo < 0 or hi > shape[a]:
            lo, hi = max(lo, 0), min(hi, shape[a])
            if periodic[a]:
                lo, hi = 0, shape[a]
        box.append((lo, hi))
    return tuple(box)


class FlowParticipant(Participant):
    """The flow role of a coupled run (module docstring)."""

    role = "flow"

    def __init__(self, section: dict, case=None, comm=None):
        self.cfg = build(FlowSection, dict(section), "flow")
        # several ranks: the lattice in MPI slabs (flow_lbm.parallel), every rank stepping the
        # same coupled loop on the same interface fields, rank 0 writing
        self.comm = comm
        c = self.cfg
        self._cs = None
        if c.scene == "crossslot":
            # the lattice of flow_lbm.crossslot.crossslot, without building it (declare is cheap)
            n = c.resolution
            m = arm_layers(n, c.arm_length, c.wall_offset)
            self.shape = (n + 2 * m, n, n + 2 * m)
        else:
            self.shape = tuple(int(n) for n in c.shape)
        self.solver = None
        self.timings = {"support": 0.0, "spread": 0.0, "slot": 0.0, "lbm": 0.0, "velocity": 0.0,
                        "interpolate": 0.0, "geometry": 0.0}

    # ------------------------------------------------------------------ contract
    def declare(self):
        writes = {"flow.velocity": ((3,) + self.shape, "float64"),
                  "membrane.velocities": (("N", 3), "float64")}
        if self.cfg.viscosity_ratio != 1.0:
            writes["flow.inside"] = (self.shape, "bool")
        if self.cfg.scene == "crossslot":  # the walls, for a transport on the same lattice
            writes["flow.solid"] = (self.shape, "uint8")
            writes["flow.wall_offset"] = ((1,), "float64")
        return Declaration(self.role, writes=writes, reads={
            "membrane.positions": False, "membrane.forces": False, "membrane.triangles": False})

    # ------------------------------------------------------------------ set-up
    def _build(self, threads):
        """The scene's solver, of storage ``flow.storage`` and type ``flow.precision``, through
        :func:`flow_lbm.parallel.make_solver` (in MPI slabs when ``self.comm`` has several
        ranks)."""
        c = self.cfg
        FlowSolver = functools.partial(make_solver, storage=c.storage, comm=self.comm,
                                       dtype=np.dtype(c.precision))
        common = dict(collision=c.collision, magic=c.resolved_magic, force_field=True,
                      threads=c.threads or threads, force_magic=c.resolved_membrane_magic)
        if c.scene == "shear":
            nz = self.shape[2]
            speed = c.shear_rate * 0.5 * (nz - 1)
            s = FlowSolver(self.shape, c.tau, periodic=(True, True, False),
                           inlets=(Inlet(2, "low", (-speed, 0.0, 0.0)),
                                   Inlet(2, "high", (speed, 0.0, 0.0))), **common)
            u0 = np.zeros((3,) + self.shape)
            u0[0] = c.shear_rate * (np.arange(nz) - 0.5 * (nz - 1))[None, None, :]
            s.initialize(1.0, u0)
            self.periodic = (True, True, False)
        elif c.scene == "periodic":
            s = FlowSolver(self.shape, c.tau, periodic=(True, True, True),
                           body_force=c.body_force, **common)
            self.periodic = (True, True, True)
        else:
            self._cs = cs = crossslot(c.resolution, c.arm_length, c.crossslot_u_mean(),
                                      c.wall_offset)
            if tuple(cs.shape) != self.shape:  # pragma: no cover - guards the formula above
                raise RuntimeError(f"cross-slot lattice {cs.shape} != declared {self.shape}")
            ins = tuple(o.boundary(cs.shape) for o in cs.openings)
            s = FlowSolver(cs.shape, c.tau, solid=cs.solid, boundary_links=cs.links,
                           periodic=(False, False, False), inlets=ins, **common)
            self.periodic = (False, False, False)
        # slab bounds (x0, x1) of a decomposed solver, whose force and tau fields are its slab's
        self._slab = s.bounds if isinstance(s, DistributedFlowSolver) else None
        self._force = None if self._slab is None else np.zeros((3,) + self.shape, s.dtype)
        return s

    def initialize(self, context, inputs):
        self.context = context
        self.solver = s = self._build(context.threads)
        s.set_field_box(((0, 0),) * 3)  # zero force, no tau field until a membrane comes
        self.fluid = ~s.solid
        self.ib_mask = None if not s.solid.any() else self.fluid
        self.support = Support(self.cfg.kernel, self.periodic, mask=self.ib_mask)
        self.mass_target = None
        if self._cs is not None and self._levels_mass(s):
            self.mass_target = s.interior_mass()
        self.background = {"status": "none"}
        if context.restart_step is None:  # a restart restores the state after it
            self.background = self._spin_up()
        self.u = np.zeros((3,) + self.shape)
        self.u_after = np.zeros((3,) + self.shape)  # velocity after the step (box / output)
        self.velocity_read = "flow.velocity" in context.plan.readers
        self.triangles = None
        self.x = None
        self.un = None
        self.tau_field = None
        self.contrast_box = None  # box of the last contrast update (None: whole lattice)
        self.force_box = None
        self.inside = None
        self.step_count = 0
        self.max_speed = 0.0
        self.spread_total = np.zeros(3)
        s.velocity_box(self.u)
        self.max_speed = self._scan(self.u, None, 0, "flow velocity")
        self.next_check = self._interval(self.max_speed)
        self.writer = None
        if self.cfg.output_every and context.out_dir is not None:
            if not is_root(s):
                self.writer = NullWriter()  # the fields are collective: every rank assembles them
                self._write(0)
            elif context.restart_step is None:
                self.writer = RunWriter(context.out_dir, "flow")
                self._write(0)
            else:
                self.writer = resume_run_writer(context.out_dir, "flow", context.restart_step)
        out = {"flow.velocity": self.u}
        if "membrane.triangles" in inputs:
            self.triangles = np.array(inputs["membrane.triangles"], dtype=np.int64)
            self.x = np.array(inputs["membrane.positions"], dtype=np.float64)
            self.un = np.zeros_like(self.x)
            self._update_support(self.x, 0)
            self._interpolate(self.x)
            if self.cfg.viscosity_ratio != 1.0:
                self._contrast(self.x)
            self._declare_field_box()
        if "membrane.velocities" in context.plan.init_outputs(self.role):
            out["membrane.velocities"] = self.un
        if "flow.inside" in context.plan.init_outputs(self.role):
            if self.inside is None:
                self.inside = np.zeros(self.shape, dtype=bool)
            out["flow.inside"] = self.inside
        if "flow.solid" in context.plan.init_outputs(self.role):
            out["flow.solid"] = s.solid.astype(np.uint8)
            out["flow.wall_offset"] = np.array([self.cfg.wall_offset])
        return out

    # ------------------------------------------------------------------ spin-up
    def background_key(self) -> dict:
        """What the spun-up cross-slot flow depends on (JSON-able; the cache key).

        Resolution, arm length and wall offset (the geometry), tau, the resolved U and Re,
        collision, the resolved magic parameter, precision (the solver's dtype), the
        perturbation, the number of spin-up steps and the mass-levelling period (the
        levelling steps are part of the state), the solver class (its population layout)
        and :data:`BACKGROUND_FORMAT`. Not in it: the membrane, the transport, the viscosity
        ratio and the IB kernel (they act only after the spin-up), threads and output.
        """
        c = self.cfg
        s = self.solver
        u = c.crossslot_u_mean()
        width = c.resolution - 1 + 2 * c.wall_offset
        return {"format": BACKGROUND_FORMAT, "scene": c.scene, "resolution": int(c.resolution),
                "arm_length": float(c.arm_length), "wall_offset": float(c.wall_offset),
                "tau": float(c.tau), "u_mean": float(u), "re": float(u * width / c.nu),
                "collision": c.collision, "magic": float(c.resolved_magic),
                "precision": np.dtype(s.dtype).name, "perturbation": float(c.perturbation),
                "spinup_steps": int(c.spinup_steps), "spinup_coarse": int(c.spinup_coarse),
                "level_every": int(c.check_every) if self.mass_target is not None else 0,
                "solver": type(s).__name__}

    def _perturb(self):
        """The swirl of ``flow.perturbation`` on the fluid at rest (an even, first step)."""
        c = self.cfg
        if c.perturbation != 0.0 and self._cs is not None:
            u0 = self._cs.swirl(c.perturbation * c.crossslot_u_mean())
            self.solver.initialize(1.0, u0)

    def _spin_up(self) -> dict:
        """Perturbation and ``spinup_steps`` flow-only steps, or the cached result of the
        same (``flow.background``); returns what was done: ``status`` "off" (no cache),
        "loaded", "saved", "saved (replaced: why)" (a file under this key's folder refused:
        other key, other lattice, unreadable) or "not saved (not finite)", with the cache
        folder ``path`` and the ``key`` hash. The cached state is the populations and the
        time step (the force field is zero and there is no tau field during the spin-up)."""
        c, s = self.cfg, self.solver
        n = c.spinup_steps
        use = (self._cs is not None and n > 0
               and (c.background == "on" or (c.background == "auto" and n >= BACKGROUND_MIN_STEPS)))
        if not use:
            self._spin_from_start()
            return {"status": "off"}
        key = self.background_key()
        h = key_hash(key)
        where = (Path(c.background_dir) if c.background_dir else DEFAULT_DIR) / h
        out = {"path": str(where), "key": h}
        why = "missing"
        if has_checkpoint(where, "flow"):
            try:
                arrays, meta = load_checkpoint(where, "flow")
                pop = arrays["populations"]
                if meta.get("key") != json.loads(json.dumps(key)):
                    why = "its key differs"
                elif (pop.shape, pop.dtype) != s.state_layout():
                    why = "its populations do not match the lattice"
                else:
                    s.load_state({"populations": pop, "time_step": arrays["time_step"]})
                    print(f"flow: started from the cached spun-up flow {where}", file=sys.stderr)
                    return {**out, "status": "loaded"}
            except (CaseError, OSError, KeyError, ValueError) as exc:
                why = f"unreadable ({exc})"
            print(f"flow: cached background flow {where} refused: {why}; spinning up",
                  file=sys.stderr)
        self._spin_from_start()
        st = s.state_arrays()
        if not np.isfinite(st["populations"]).all():
            return {**out, "status": "not saved (not finite)"}
        save_checkpoint(where, "flow", {"populations": st["populations"],
                                        "time_step": st["time_step"]},
                        {"step": int(s.time_step), "key": key, "hash": h})
        print(f"flow: saved the spun-up flow to {where} (flow.background)", file=sys.stderr)
        return {**out, "status": "saved" if why == "missing" else f"saved (replaced: {why})"}

    def _spin_from_start(self):
        """The spin-up itself: ``spinup_steps`` from rest (with the perturbation), or the
        coarse spin-up prolonged onto this lattice and ``spinup_coarse`` steps here, on
        ``flow.spinup_threads`` threads (the coupled steps keep the solver's own count)."""
        c, s = self.cfg, self.solver
        n = min(c.spinup_threads or numba.config.NUMBA_NUM_THREADS,
                numba.config.NUMBA_NUM_THREADS)
        saved = s.threads
        s.threads = n
        try:
            with numba_threads(n):
                if c.spinup_coarse and c.spinup_steps:
                    self._spin_coarse()
                    self._spin_steps(c.spinup_coarse)
                else:
                    self._perturb()
                    self._spin_steps(c.spinup_steps)
        finally:
            s.threads = saved

    def _spin_coarse(self):
        """``spinup_steps / 2`` steps on the cross-slot with half the nodes across (same U and
        Re: ``tau - 1/2`` halves; the perturbation and the mass levelling as here, every
        ``check_every / 2`` steps), its density and velocity prolonged onto this lattice
        (:func:`flow_lbm.prolong.prolong_fields`) as the equilibrium the spin-up continues
        from."""
        c = self.cfg
        u = c.crossslot_u_mean()
        cs = crossslot(c.resolution // 2, c.arm_length, u, c.wall_offset)
        ins = tuple(o.boundary(cs.shape) for o in cs.openings)
        sc = make_solver(cs.shape, 0.5 + 0.5 * (c.tau - 0.5), storage=c.storage,
                         dtype=np.dtype(c.precision), collision=c.collision,
                         magic=c.resolved_magic, solid=cs.solid,
                         boundary_links=cs.links, periodic=(False, False, False), inlets=ins,
                         threads=self.solver.threads)
        target = sc.interior_mass() if self._levels_mass(sc) else None
        if c.perturbation != 0.0:
            sc.initialize(1.0, cs.swirl(c.perturbation * u))
        every = max(1, c.check_every // 2)
        n = int(round(c.spinup_steps / 2))
        bar = Progress(n, "flow coarse spin-up",
                       enabled=bool(getattr(getattr(self, "context", None), "progress", False)))
        while n > 0:
            m = min(n, every - sc.time_step % every)
            sc.step(m)
            n -= m
            if target is not None and sc.time_step % every == 0:
                sc.level_mass(target)
            bar.update(sc.time_step)
        bar.close()
        try:
            sc.check_finite()
        except InstabilityError as e:
            raise InstabilityError("flow velocity (coarse spin-up)", sc.time_step,
                                   "the half-resolution lattice", str(e)) from e
        rho, vel = prolong_fields(sc.density(), sc.velocity(), cs.solid, self.shape, 2)
        self.solver.initialize(rho, vel)

    # ------------------------------------------------------------------ pieces
    @staticmethod
    def _levels_mass(s):
        """Whether no opening of ``s`` fixes the density (all mass-flux / velocity
        openings), so the mass needs levelling, and the layout allows it."""
        return bool(s.needs_mass_levelling() and s.can_level_mass)

    def _spin_steps(self, n):
        """``n`` flow-only spin-up steps, the velocity checked for a blow-up (``|u| <``
        :data:`runtime.errors.SPEED_BOUND`, finite) after every :func:`check_interval` steps
        (from the fastest speed measured and the scene's :attr:`FlowSection.reference_speed`),
        on the velocity the collision of the last step of each interval used (written by the
        fused bulk kernel); the same states as one ``_step_solver(n)``."""
        if n <= 0:
            return
        s = self.solver
        u = np.zeros((3,) + self.shape)
        s.velocity_box(u)
        what = "flow velocity (spin-up)"
        speed = self._scan(u, None, s.time_step, what)
        context = getattr(self, "context", None)
        bar = Progress(n, "flow spin-up", enabled=bool(getattr(context, "progress", False)))
        total, done = n, 0
        while n > 0:
            m = min(n, self._interval(speed))
            # the last collision writes the velocity it used: no separate pass
            self._step_solver(m, velocity_out=u)
            s.face_velocity(u)
            n -= m
            done += m
            speed = self._scan(u, None, s.time_step - 1, what)
            bar.update(done, f"|u|max {speed:.3g}")
        bar.close(f"done (|u|max {speed:.3g})" if done == total else "stopped")

    def _interval(self, speed):
        """:func:`check_interval` from ``speed`` or the scene's reference speed, whichever is
        larger, with the body force's acceleration (periodic scene)."""
        c = self.cfg
        accel = math.sqrt(sum(f * f for f in c.body_force)) if c.scene == "periodic" else 0.0
        return check_interval(max(speed, c.reference_speed), SPEED_BOUND, c.check_every, accel)

    def _scan(self, u, box, step, what):
        """Largest speed of ``u`` on ``box`` (None: the whole lattice); raises
        :class:`InstabilityError` (``what``, ``step``, the first node, its speed) when a speed
        is not finite or above :data:`runtime.errors.SPEED_BOUND`."""
        if getattr(self, "_row_max", None) is None:
            self._row_max = np.zeros(self.shape[0])
            self._row_bad = np.zeros(self.shape[0], dtype=np.int64)
        if box is None:
            box = tuple((0, n) for n in self.shape)
        (lo0, hi0), (lo1, hi1), (lo2, hi2) = box
        _speed_scan(u, lo0, hi0, lo1, hi1, lo2, hi2, SPEED_BOUND, self._row_max,
                    self._row_bad)
        rows = self._row_bad[lo0:hi0]
        if rows.max() >= 0:
            flat = int(rows[int(np.argmax(rows >= 0))])
            node = tuple(int(v) for v in np.unravel_index(flat, self.shape))
            value = float(np.sqrt(sum(float(u[(c,) + node]) ** 2 for c in range(3))))
            raise InstabilityError(what, step, f"node {node}",
                                   f"|u| = {value:.4g}; finite and < {SPEED_BOUND} expected")
        return float(np.sqrt(self._row_max[lo0:hi0].max()))

    def _step_solver(self, n, velocity_out=None):
        """``n`` solver steps, levelling the mass after each absolute solver step that is
        a multiple of ``check_every`` (when the scene needs it); ``velocity_out`` receives
        the velocity the last step's collision used (:meth:`FlowSolver.step`), its solid
        nodes set to 0 only the first time this participant gives that buffer (this
        participant's own arrays and the transport's slots, which only the flow writes, and
        only at fluid nodes: :meth:`face_velocity`, :meth:`velocity_box` write 0 there too)."""
        s, k = self.solver, self.cfg.check_every
        zero = True
        if velocity_out is not None:
            if getattr(self, "_zeroed", None) is None:
                self._zeroed = set()
            key = (velocity_out.__array_interface__["data"][0], velocity_out.shape)
            zero = key not in self._zeroed
            self._zeroed.add(key)
        while n > 0:
            m = n if self.mass_target is None else min(n, k - s.time_step % k)
            s.step(m, velocity_out=velocity_out if m == n else None, zero_solid=zero)
            n -= m
            if self.mass_target is not None and s.time_step % k == 0:
                s.level_mass(self.mass_target)

    def _update_support(self, x, step):
        """Support of the points ``x`` and ``self.box``, the index box around it (spreading
        and the after-step velocity use both)."""
        t0 = time.perf_counter()
        try:
            self.support.update(x, self.shape, "membrane position")
        except ValueError as e:
            raise InstabilityError("membrane position", step, "immersed boundary", str(e)) from e
        self.box = self._box(x)
        if getattr(self.solver, "force_magic", None) is not None:
            self.solver.set_force_magic_box(self.box)
        self.timings["support"] += time.perf_counter() - t0

    def _box(self, x):
        """Index box covering the delta supports of points ``x`` (:func:`support_box`)."""
        return support_box(x, KERNELS[self.cfg.kernel].width, self.shape, self.periodic)

    def _contrast(self, x):
        """Inside flags and relaxation times of the membrane at ``x``, on its box only.

        Equal bit for bit to the full computation (``inside = inside_flags(x)``, ``tau =
        where(inside, tau_in, tau_out)`` cast to the solver's precision): every node outside
        :func:`runtime.geometry.mesh_box` is outside the closed mesh, so only the previous
        box (reset to outside / ``tau_out``) and the current one (flags and tau computed)
        can change. The first call, and the first after a restore, reset the whole lattice
        once (``self.contrast_box`` None)."""
        t0 = time.perf_counter()
        s = self.solver
        tau_out = self.cfg.tau
        tau_in = 0.5 + self.cfg.viscosity_ratio * (tau_out - 0.5)
        if self.inside is None:
            self.inside = np.zeros(self.shape, dtype=bool)
        if s.tau_field is None:
            s.set_tau(np.full(self.shape, tau_out))
        if self._slab is None:
            self.tau_field = s.tau_field
        elif self.tau_field is None:  # the lattice's field here, the slab's in the solver
            self.tau_field = np.full(self.shape, tau_out, dtype=s.dtype)
        old = self.contrast_box
        if old is None:
            old = tuple((0, n) for n in self.shape)
        box = mesh_box(x, self.shape)
        _contrast_reset(self.inside, self.tau_field, tau_out, *(v for ab in old for v in ab))
        inside_flags_box(x, self.triangles, self.shape, self.inside, box)
        _contrast_tau(self.inside, self.tau_field, tau_in, tau_out,
                      *(v for ab in box for v in ab))
        if self._slab is not None:
            for b in (old, box):
                self._to_slab(s.tau_field, self.tau_field, tuple(slice(lo, hi) for lo, hi in b))
        self.contrast_box = box
        self.timings["geometry"] += time.perf_counter() - t0

    def _to_slab(self, local, field, sl):
        """Copy the lattice field ``field``'s region ``sl`` (slices, the x one last-but-two, a
        leading component axis allowed) into this rank's slab array ``local``."""
        x0, x1 = self._slab
        lead = field.ndim - 3
        sx = sl[lead]
        lo, hi = max(sx.start or 0, x0), min(self.shape[0] if sx.stop is None else sx.stop, x1)
        if hi > lo:
            g = sl[:lead] + (slice(lo, hi),) + sl[lead + 1:]
            loc = sl[:lead] + (slice(lo - x0, hi - x0),) + sl[lead + 1:]
            local[loc] = field[g]

    def _interpolate(self, x):
        """Node velocities at ``x``, the points of the last :meth:`_update_support`, from the
        velocity after the step on the box around them (``self.box``)."""
        t0 = time.perf_counter()
        self.solver.velocity_box(self.u_after, self.box)
        t1 = time.perf_counter()
        self.support.interpolate(self.u_after, out=self.un)
        t2 = time.perf_counter()
        self.timings["velocity"] += t1 - t0
        self.timings["interpolate"] += t2 - t1

    # ------------------------------------------------------------------ stage
    def advance(self, stage, step, inputs):
        s = self.solver
        have_membrane = "membrane.forces" in inputs
        if have_membrane:
            np.copyto(self.x, inputs["membrane.positions"])
            self._check_inside(step)
            if self.cfg.viscosity_ratio != 1.0:
                self._contrast(self.x)
            self._update_support(self.x, step)
            t0 = time.perf_counter()
            # only the nodes the previous spreading touched can be non-zero
            force = s.force if self._slab is None else self._force
            old = (slice(None),) * 4 if self.force_box is None else self.force_box
            force[old] = 0.0
            self.support.spread(inputs["membrane.forces"], force)
            self.force_box = (slice(None),) + tuple(slice(lo, hi) for lo, hi in self.box)
            if self._slab is not None:
                self._to_slab(s.force, force, old)
                self._to_slab(s.force, force, self.force_box)
            self.timings["spread"] += time.perf_counter() - t0
            self._declare_field_box()
        t0 = time.perf_counter()
        if self.velocity_read:
            # the field comes out of the collision (no pass of its own), straight into the
            # transport's shared-memory slot when it has one (no copy)
            buf = self.context.output_buffer("flow.velocity", step)
            if buf is not None:
                self.u = buf
            t1 = time.perf_counter()
            self.timings["slot"] += t1 - t0  # waiting for the reader to free the slot
            t0 = t1
            self._step_solver(1, velocity_out=self.u)
            s.face_velocity(self.u)  # the openings' prescribed values, as before the step
        elif self.step_count + 1 >= self.next_check:
            # a blow-up check: the collision writes the velocity it uses (three stores per
            # node) for the check instead of a separate pass over the populations after it
            self._step_solver(1, velocity_out=self.u)
            s.face_velocity(self.u)
        else:
            self._step_solver(1)
        self.timings["lbm"] += time.perf_counter() - t0
        self.step_count += 1
        refresh = self.step_count % self.cfg.check_every == 0
        check = self.step_count >= self.next_check
        if not self.velocity_read and (refresh or not have_membrane):
            t0 = time.perf_counter()
            s.velocity_box(self.u)
            self.timings["velocity"] += time.perf_counter() - t0
        if check:
            self._check(step)
        if self.writer is not None and (self.step_count % self.cfg.output_every == 0
                                        or self.step_count == self.context.nsteps):
            s.velocity_box(self.u_after)
            self._write(self.step_count, self.u_after)
        out = {"flow.velocity": self.u}
        if have_membrane:
            self._interpolate(self.x)
            # the box around the membrane, where the forcing acts, every step (computed anyway)
            self._scan(self.u_after, self.box, step, "flow velocity (at the membrane)")
            out["membrane.velocities"] = self.un
        if "flow.inside" in self.context.plan.outputs(self.role, "step"):
            out["flow.inside"] = self.inside
        return out

    def _declare_field_box(self):
        """Tell the solver where the force field and the relaxation-time field can differ from
        0 and tau (:meth:`flow_lbm.interface.FlowSolverInterface.set_field_box`): the box the
        forces were spread on and the viscosity contrast's box (outside both, :meth:`_contrast`
        has reset tau and :meth:`advance` zeroed the force)."""
        boxes = [b for b in (self.box, self.contrast_box) if b is not None]
        boxes = [b for b in boxes if all(hi > lo for lo, hi in b)]
        if not boxes:
            self.solver.set_field_box(((0, 0),) * 3)
            return
        self.solver.set_field_box(tuple((min(b[a][0] for b in boxes), max(b[a][1] for b in boxes))
                                        for a in range(3)))

    def _check_inside(self, step):
        """Refuse a membrane that left the lattice across a bounded face (e.g. through an
        outlet): its forces would be lost."""
        for a in range(3):
            if self.periodic[a]:
                continue
            lo, hi = float(self.x[:, a].min()), float(self.x[:, a].max())
            if lo < 0.0 or hi > self.shape[a] - 1:
                raise InstabilityError("membrane position", step, f"axis {'xyz'[a]}",
                                       f"nodes span [{lo:.3g}, {hi:.3g}], outside the lattice "
                                       f"[0, {self.shape[a] - 1}]: the cell left the domain "
                                       "(end the run earlier or lengthen the domain)")

    def _write(self, step, u=None):
        fields = {"velocity": self.u if u is None else u, "density": self.solver.density()}
        if self.solver.solid.any():
            fields["solid"] = self.solver.solid.astype(np.uint8)
        if self.inside is not None:
            fields["inside"] = self.inside.astype(np.uint8)
        self.writer.write_lattice(step, float(step), fields)

    def _check(self, step):
        """The whole-lattice blow-up check of ``self.u``; schedules the next one
        :func:`check_interval` steps on (from the speed found and the scene's
        :attr:`FlowSection.reference_speed`)."""
        self.max_speed = m = self._scan(self.u, None, step, "flow velocity")
        self.next_check = self.step_count + self._interval(m)

    def diagnostics(self, step):
        return {"max_velocity": self.max_speed}

    def finalize(self):
        if self.writer is not None:
            self.writer.close()
        out = {"steps": self.step_count, "nodes": int(np.prod(self.shape)),
               "fluid_nodes": int(self.fluid.sum()), "tau": self.cfg.tau,
               "nu": self.cfg.nu, "magic": self.cfg.resolved_magic,
               "membrane_magic": self.cfg.resolved_membrane_magic}
        if self.cfg.scene == "shear":
            out["shear_rate"] = self.cfg.shear_rate
        if self._cs is not None:
            out["u_mean"] = self.cfg.crossslot_u_mean()
            out["re"] = self.cfg.crossslot_u_mean() * self._cs.width / self.cfg.nu
        out.update({f"time_{k}_s": v for k, v in self.timings.items()})
        return out

    def checkpoint_state(self):
        arrays = {f"solver.{k}": v for k, v in self.solver.state_arrays().items()}
        arrays["u"] = self.u
        if self.force_box is not None:
            arrays["force_box"] = np.array([(b.start, b.stop) for b in self.force_box[1:]],
                                           dtype=np.int64)
        return arrays, {"step_count": self.step_count, "max_speed": float(self.max_speed),
                        "next_check": int(self.next_check),
                        "mass_target": None if self.mass_target is None
                        else float(self.mass_target)}

    def restore_state(self, arrays, meta):
        self.solver.load_state({k[7:]: v for k, v in arrays.items() if k.startswith("solver.")})
        if self._slab is not None and "solver.force" in arrays:
            self._force[...] = arrays["solver.force"]
        # an array of its own: under MPI self.u may have been a window slot
        self.u = np.array(arrays["u"], dtype=np.float64, order="C")
        self._zeroed = None  # new arrays: their solid nodes are set to 0 again once
        box = arrays.get("force_box")
        self.force_box = None if box is None else (slice(None),) + tuple(
            slice(int(lo), int(hi)) for lo, hi in box)
        self.step_count = int(meta["step_count"])
        self.max_speed = float(meta["max_speed"])
        self.next_check = int(meta.get("next_check", self.step_count + 1))
        self.contrast_box = None  # the restored tau field is not the one of the last box
        self.mass_target = meta["mass_target"]
