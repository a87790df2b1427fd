"""Adapter of the D3Q7 transport solver to the coupler (:class:`coupler.participant.Participant`).

One stage, ``step`` (coupler.contract): set the advecting velocity ``flow.velocity``, place the
membrane (``membrane.positions``, ``membrane.permeability`` per triangle, ``membrane.velocities``
for the moving-wall term; :meth:`transport_lbm.solver.TransportSolver.set_membrane` recomputes
the inside flags and cut links with :mod:`runtime.geometry` and refills the nodes that changed
side), then one D3Q7 step. In the ``serial`` scheme these are the values of the same step (the
moved membrane, the new velocity); in ``concurrent`` those of the previous step.

A permeability ``inf`` on every triangle means that the cell has left the lattice
(``membrane.on_exit = "park"``, :mod:`membrane_fem.participant`): the membrane is removed once
(its inside nodes become outside fluid, refilled from their neighbours as any node that changes
side) and not placed again; ``c_inside`` then holds its value at the exit, and the checkpoints
keep that state.

Without a membrane in the scene the transport is a passive scalar in the flow. The lattice is the
flow's (its shape is taken from ``flow.velocity``). Where the flow has walls it writes the
once-fields ``flow.solid`` (uint8 flags) and ``flow.wall_offset``: the transport then keeps the
solid nodes empty and bounces its populations back at the wall links (zero flux,
:mod:`transport_lbm.walls`; walls must be halfway, ``wall_offset = 0.5``), and its face
boundaries act only on the fluid nodes of each face (the openings of a cross-slot). The
transport writes no interface field.

Diagnostics: ``c_inside`` (volume-averaged concentration inside the membrane, c-bar),
``solute_inside``, ``total_solute``, ``membrane_flux`` (solute moved inwards in the step),
``membrane_inflow_total`` (its sum over every step), ``uptake_balance`` (the solute gained
inside over that sum: 1 when solute enters only through the membrane, also in the summary;
held at the exit like ``c_inside``), ``window_nodes`` (the fluid nodes computed, with
``transport.window``); with
walls ``solute_in_solid_max`` (the most solute in a solid node next to the fluid, the only
solid nodes a step writes; 0 by construction; the summary has its largest value over the run
and the final value over every solid node).

Checkpoints of a coupled run (:mod:`coupler.restart`): the populations with their halos, the
counters, the last membrane flux and what the next membrane placement starts from (positions,
inside flags, relaxation times, finite-difference mask: :meth:`TransportSolver.checkpoint_arrays`),
and the initial total solute of the summary.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from coupler.contract import Declaration
from coupler.participant import Participant
from runtime.caseio import build, require
from runtime.errors import CaseError
from runtime.output import RunWriter, resume_run_writer

from .config import Boundaries
from .membrane_bc import DEFAULT_REFILL, DEFAULT_SCHEME, MEMBRANE_SCHEMES, REFILLS
from .solver import TransportSolver
from .walls import check_wall_offset
from .window import follow, margin_nodes

__all__ = ["TransportParticipant", "TransportSection"]


#: |uptake_balance - 1| above which the run's end says that c_inside is not the membrane's uptake
BALANCE_WARN = 0.1


def _json_float(v):
    """``v`` for a checkpoint's JSON meta: None for None and NaN (not JSON)."""
    return None if v is None or v != v else float(v)


@dataclass(frozen=True)
class TransportSection:
    """The ``[transport]`` table of a coupled case (lattice units).

    Attributes
    ----------
    diffusivity : float
        Diffusivity outside the membrane (everywhere without one); tau = 4 D + 1/2.
    diffusivity_inside : float, optional
        Diffusivity inside (default: ``diffusivity``).
    collision : str
        ``"hybrid"`` (default) or ``"bgk"``.
    beta : float
        Hybrid scheme: weight of the projected first moment, in [0, 1].
    reservoir : float, optional
        Hold the outside of the membrane at this concentration (well-mixed bath).
    initial_outside, initial_inside : float
        Initial concentration outside / inside the membrane.
    boundaries : Boundaries
        Domain faces (``x_lo`` ... ``z_hi`` = ``{kind, value}``); default periodic.
    membrane_scheme : str
        Condition on the links the membrane cuts (registry
        :data:`transport_lbm.membrane_bc.MEMBRANE_SCHEMES`): ``"link_flux"`` (default, the
        conservative link-flux bounce-back) or ``"gradient"`` (Zhang & Misbah's
        midpoint-gradient reconstruction, not conservative; docs/transport_membrane_bc.md).
    membrane_refill : str
        How a node the moving membrane passes over is refilled from its new side
        (:data:`transport_lbm.membrane_bc.REFILLS`): ``"linear"`` (default: linear
        extrapolation) or ``"nearest"`` (the neighbours' values, bounded; the measured uptake
        balance of each: docs/transport_membrane_bc.md).
    precision : str
        ``"float64"`` or ``"float32"``.
    output_every : int
        Write the concentration (and inside flags) to ``<out>/transport.h5`` + ``.xdmf``
        every this many steps, at the start and the end; 0: never.
    window : float
        Compute the solute only on a box that follows the membrane, reaching ``window`` cell
        radii beyond the membrane's bounding box (at least 3 nodes), and hold the rest at
        ``initial_outside`` (:mod:`transport_lbm.window`); 0 (default): the whole box. Needs a
        membrane and an outside that starts at the inflow concentration (every ``inflow`` or
        ``fixed`` face at ``initial_outside``, no reservoir). Measured error of ``c_inside``
        against the whole box: docs/validation/transport_window.md.
    """

    diffusivity: float
    diffusivity_inside: Optional[float] = None
    collision: str = "hybrid"
    beta: float = 0.95
    reservoir: Optional[float] = None
    initial_outside: float = 1.0
    initial_inside: float = 0.0
    boundaries: Boundaries = field(default_factory=Boundaries)
    membrane_scheme: str = DEFAULT_SCHEME
    membrane_refill: str = DEFAULT_REFILL
    precision: str = "float64"
    output_every: int = 0
    window: float = 0.0

    def __post_init__(self):
        require(self.diffusivity > 0, "diffusivity", f"must be > 0, got {self.diffusivity}")
        require(self.diffusivity_inside is None or self.diffusivity_inside > 0,
                "diffusivity_inside", "must be > 0")
        require(0.0 <= self.beta <= 1.0, "beta", "must lie in [0, 1]")
        require(self.membrane_scheme in MEMBRANE_SCHEMES, "membrane_scheme",
                f"{self.membrane_scheme!r} is not one of {', '.join(MEMBRANE_SCHEMES)}")
        require(self.membrane_refill in REFILLS, "membrane_refill",
                f"{self.membrane_refill!r} is not one of {', '.join(REFILLS)}")
        require(self.precision in ("float64", "float32"), "precision", "float64 or float32")
        require(self.output_every >= 0, "output_every", "must be >= 0")
        require(self.window >= 0.0, "window", f"must be >= 0 (0: the whole box), got {self.window}")
        if self.window > 0.0:
            require(self.reservoir is None, "window", "a window needs the outside computed: not "
                    "with a reservoir")
            for face, (kind, value) in self.boundaries.as_solver_dict().items():
                require(kind not in ("inflow", "fixed") or value == self.initial_outside, "window",
                        f"the outside must start at the inflow concentration: face {face} holds "
                        f"{value}, initial_outside = {self.initial_outside}")


class TransportParticipant(Participant):
    """The transport role of a coupled run (module docstring)."""

    role = "transport"

    def __init__(self, section: dict, case=None):
        self.cfg = build(TransportSection, dict(section), "transport")
        flow = (getattr(case, "sections", None) or {}).get("flow")
        if isinstance(flow, dict) and isinstance(flow.get("wall_offset"), (int, float)):
            # the refusal of initialize (from the flow's flow.wall_offset), made here too so
            # that it comes before anything is created or deleted
            check_wall_offset(flow["wall_offset"])
        self.solver = None
        self.timings = {"geometry": 0.0, "step": 0.0}

    def declare(self):
        return Declaration(self.role, writes={}, reads={
            "flow.velocity": True, "flow.inside": False, "flow.solid": False,
            "flow.wall_offset": False, "membrane.positions": False,
            "membrane.permeability": False, "membrane.triangles": False,
            "membrane.velocities": False})

    def initialize(self, context, inputs):
        c = self.cfg
        shape = tuple(context.plan.shapes["flow.velocity"][1:])
        solid = None
        if "flow.solid" in inputs:
            if "flow.wall_offset" not in inputs:
                raise CaseError("flow.wall_offset: the flow gives its solid nodes but not where "
                                "its walls are; the transport needs both")
            check_wall_offset(float(np.asarray(inputs["flow.wall_offset"]).reshape(-1)[0]))
            solid = np.asarray(inputs["flow.solid"]) != 0
        self.solver = s = TransportSolver(
            shape, c.diffusivity, c.diffusivity_inside, collision=c.collision, beta=c.beta,
            boundaries=c.boundaries.as_solver_dict(), dtype=np.dtype(c.precision),
            membrane=c.membrane_scheme, reservoir=c.reservoir, solid=solid,
            refill=c.membrane_refill)
        self.solid_max = 0.0
        s.set_velocity(inputs["flow.velocity"])
        self.triangles = None
        if "membrane.triangles" in inputs:
            self.triangles = np.array(inputs["membrane.triangles"], dtype=np.int64)
            m = self.triangles.shape[0]
            s.set_membrane(np.array(inputs["membrane.positions"]), self.triangles, np.zeros(m),
                           inputs.get("membrane.velocities"))
            s.set_concentration(np.where(s.flags, c.initial_inside, c.initial_outside))
            # c-bar so far: a cell that leaves before the first diagnostics keeps this one
            self.gone, self.c_inside = False, s.mean_inside()
            # the uptake balance: solute gained inside against what the membrane let in
            self.inside0, self.inflow_total, self.balance = s.solute_inside(), 0.0, float("nan")
        else:
            s.set_concentration(c.initial_outside)
        self.margin = 0
        if c.window > 0.0:
            if self.triangles is None:
                raise CaseError("transport.window: a window follows the membrane; the scene has none")
            x = np.asarray(inputs["membrane.positions"], dtype=np.float64)
            self.margin = margin_nodes(float(np.max(np.linalg.norm(x - x.mean(axis=0), axis=1))),
                                       c.window)
            self._follow(x)
        self.total0 = s.total_solute()
        self.nsteps = context.nsteps
        self.writer = None
        if c.output_every and context.out_dir is not None:
            if context.restart_step is None:
                self.writer = RunWriter(context.out_dir, "transport")
                self._write()
            else:
                self.writer = resume_run_writer(context.out_dir, "transport",
                                                context.restart_step)
        return {}

    def _follow(self, positions):
        s = self.solver
        cur = None if s.window is None else s.window[:2]
        lo, hi = follow(np.asarray(positions), self.margin, s.shape, cur)
        s.set_window(lo, hi, self.cfg.initial_outside)

    def _write(self):
        s = self.solver
        self.writer.write_lattice(s.step_count, float(s.step_count),
                                  {"concentration": s.concentration(),
                                   "inside": s.flags.astype(np.uint8)})

    def advance(self, stage, step, inputs):
        s = self.solver
        # read in place: the input (a shared-memory slot under MPI) is valid for this stage
        s.set_velocity(inputs["flow.velocity"], borrow=True)
        if self.triangles is not None:
            t0 = time.perf_counter()
            perm = inputs["membrane.permeability"]
            if not self.gone and np.isinf(perm).all():
                # P = inf on every triangle: the cell has left (membrane.on_exit = "park"); its
                # inside becomes outside fluid (refilled from the neighbours) and stays so
                s.set_membrane(inputs["membrane.positions"], self.triangles[:0], 0.0)
                self.gone = True
            elif not self.gone:
                s.set_membrane(inputs["membrane.positions"], self.triangles, perm,
                               inputs.get("membrane.velocities"))
            if self.margin:
                self._follow(inputs["membrane.positions"])
            self.timings["geometry"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        s.step(1)
        self.timings["step"] += time.perf_counter() - t0
        if self.triangles is not None and not self.gone:
            self.inflow_total += s.membrane_flux()
        if self.writer is not None and (s.step_count % self.cfg.output_every == 0
                                        or s.step_count == self.nsteps):
            self._write()
        return {}

    def diagnostics(self, step):
        s = self.solver
        out = {"total_solute": s.total_solute()}
        if s.solid is not None:
            out["solute_in_solid_max"] = m = s.solute_in_solid_max(full=False)
            self.solid_max = max(self.solid_max, m)
        if self.triangles is not None:
            if not self.gone:  # a cell that has left keeps its c-bar and balance at the exit
                self.c_inside = s.mean_inside()
                self.balance = self._uptake_balance()
            out.update(c_inside=self.c_inside, solute_inside=s.solute_inside(),
                       membrane_flux=s.membrane_flux(), inside_nodes=float(s.flags.sum()),
                       membrane_inflow_total=self.inflow_total, uptake_balance=self.balance)
        if self.margin:
            out["window_nodes"] = float(s.window_nodes)
        return out

    def _uptake_balance(self):
        """``(S_in(t) - S_in(0)) / sum_steps F_in``: the solute gained inside over what the
        membrane flux moved in (``membrane_flux`` summed over every step). 1 when the solute
        enters only through the membrane; the moving-membrane terms (the wall term of
        ``link_flux``, the refill of nodes that change side) move it away from 1
        (docs/transport_membrane_bc.md). NaN until the membrane has let any solute in."""
        if not abs(self.inflow_total) > 1e-12 * max(1.0, abs(self.inside0)):
            return float("nan")
        return (self.solver.solute_inside() - self.inside0) / self.inflow_total

    def finalize(self):
        if self.writer is not None:
            self.writer.close()
        s = self.solver
        out = {"total_solute": s.total_solute(), "total_solute0": self.total0}
        if s.solid is not None:
            out["solute_in_solid_max"] = max(self.solid_max, s.solute_in_solid_max())
        if self.triangles is not None:
            out["c_inside"] = self.c_inside if self.gone else s.mean_inside()
            out["uptake_balance"] = b = self.balance if self.gone else self._uptake_balance()
            if abs(b - 1.0) > BALANCE_WARN:  # False for NaN: nothing came in
                print(f"transport: the solute inside the membrane is {b:.3g} times what crossed "
                      f"it (transport.uptake_balance): c_inside carries solute made or lost at "
                      f"the moving membrane (transport.membrane_scheme = "
                      f"{self.cfg.membrane_scheme!r}, membrane_refill = "
                      f"{self.cfg.membrane_refill!r}; docs/transport_membrane_bc.md)",
                      file=sys.stderr)
        out.update({f"time_{k}_s": v for k, v in self.timings.items()})
        return out

    def checkpoint_state(self):
        return self.solver.checkpoint_arrays(), {"total_solute0": self.total0,
                                                 "solute_in_solid_max": self.solid_max,
                                                 "window_margin": self.margin,
                                                 "membrane_gone": getattr(self, "gone", False),
                                                 "c_inside": getattr(self, "c_inside", None),
                                                 "inside0": getattr(self, "inside0", None),
                                                 "inflow_total": _json_float(getattr(self, "inflow_total", 0.0)),
                                                 "uptake_balance": _json_float(getattr(self, "balance", None))}

    def restore_state(self, arrays, meta):
        if meta.get("membrane_gone", False):  # a cell that had left (membrane.on_exit)
            self.gone, self.c_inside = True, meta["c_inside"]
            self.solver.load_checkpoint_arrays(arrays, self.triangles[:0])
            self.solver.set_membrane(arrays["positions"], self.triangles[:0], 0.0)
            return self._restore_meta(meta)
        self.solver.load_checkpoint_arrays(arrays, self.triangles)
        self._restore_meta(meta)

    def _restore_meta(self, meta):
        self.total0 = float(meta["total_solute0"])
        if self.triangles is not None:
            if meta.get("inside0") is None:  # a checkpoint written without the balance
                self.inflow_total = float("nan")
            else:
                f = meta.get("inflow_total")
                self.inside0 = float(meta["inside0"])
                self.inflow_total = float("nan") if f is None else float(f)
            b = meta.get("uptake_balance")
            self.balance = float("nan") if b is None else float(b)
        self.solid_max = float(meta.get("solute_in_solid_max", 0.0))
        self.margin = int(meta.get("window_margin", 0))
