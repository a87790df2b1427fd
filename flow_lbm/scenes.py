"""Flow scenes built from a case, and the run loop behind ``python -m flow_lbm``.

Scenes (``scene.type``):

* ``periodic_box``: ``resolution^3`` nodes, periodic on every axis, started with a shear wave
  ``u_x = U sin(2 pi z / N)`` (``U = scene.u_mean``, or the ``U`` that ``scene.re`` gives;
  at rest when neither is given) that decays as ``exp(-nu (2 pi/N)^2 t)``.
* ``duct``: a square duct along x (:func:`flow_lbm.geometry.duct`), ``resolution`` nodes
  across, walls at ``wall_offset``; ``drive = "body_force"``: periodic along x, driven by the
  force density that gives the mean speed ``U`` (:func:`flow_lbm.units.duct_body_force`);
  ``drive = "inlet_outlet"``: the fully developed profile imposed at x = 0 and a pressure
  outlet (density 1) at the last layer (``scene.outlet = "velocity"``: the profile there too).
* ``crossslot``: :mod:`flow_lbm.crossslot`, the profile imposed at the four openings (the
  reference study's choice; ``scene.outlet = "pressure"``: density 1 at the outlets; see
  :class:`flow_lbm.config.SceneConfig` for what each costs).

:func:`run_scene` steps a scene, checks steady state, writes diagnostics, fields and
checkpoints; checkpoint and check steps are multiples of their intervals in absolute step
count, so a restarted run does exactly what the uninterrupted one did.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from runtime.caseio import as_dict
from runtime.checkpoint import load_checkpoint, save_checkpoint
from runtime.errors import CaseError, InstabilityError
from runtime.output import RunWriter, read_lattice, write_resolved_case, write_summary
from runtime.progress import Progress

from flow_lbm import background, parallel
from flow_lbm.boundaries import Inlet, Outlet
from flow_lbm.config import Drive, FlowCase, OutletModel, Precision, SceneType, WallModel
from flow_lbm.crossslot import crossslot
from flow_lbm.geometry import duct

__all__ = ["Scene", "build_scene", "run_scene", "RunResult"]


@dataclass
class Scene:
    """A ready-to-run flow scene.

    Attributes
    ----------
    case : FlowCase
    solver : flow_lbm.solver.FlowSolver
    expected_flow_rate : float
        ``Q = U W^2`` (0 for the periodic box).
    geometry : object
        The duct (:class:`flow_lbm.geometry.Duct`) or cross-slot
        (:class:`flow_lbm.crossslot.CrossSlot`); None for the box.
    """

    case: FlowCase
    solver: object
    expected_flow_rate: float
    geometry: object = None
    extra: dict = field(default_factory=dict)

    @property
    def expected_flow_rate_quadrature(self) -> float:
        """The fully developed profile at the nodes integrated with the same quadrature as
        :meth:`flow_rate` (what a converged run measures; differs from ``Q = U W^2`` by the
        quadrature error, about 1 % at 16 nodes across)."""
        t = self.case.scene.type
        if t is SceneType.DUCT:
            d = self.geometry
            prof = d.profile(self.case.lattice.body_force(), self.case.lattice.nu)
            return float((d.quadrature() * prof).sum())
        if t is SceneType.CROSSSLOT:
            return self.geometry.flow_rate_quadrature
        return 0.0

    def flow_rate(self, u: np.ndarray) -> float:
        """Flow rate of the scene's main channel (duct: a cross-section three quarters
        along; cross-slot: the mean over the four arms; box: 0)."""
        t = self.case.scene.type
        if t is SceneType.DUCT:
            d = self.geometry
            i = min(d.shape[0] - 1, (3 * d.shape[0]) // 4)
            return float((d.quadrature() * u[0, i]).sum())
        if t is SceneType.CROSSSLOT:
            return float(np.mean(list(self.geometry.arm_flow_rates(u).values())))
        return 0.0

    def summary(self, u: np.ndarray) -> dict:
        """Scene-specific scalar results for ``summary.json``."""
        out = {"flow_rate": self.flow_rate(u), "flow_rate_expected": self.expected_flow_rate,
               "flow_rate_expected_quadrature": self.expected_flow_rate_quadrature}
        t = self.case.scene.type
        if t is SceneType.DUCT and self.case.scene.the_drive is Drive.BODY_FORCE:
            lat = self.case.lattice
            d = self.geometry
            ua = d.profile(self.extra["body_force"], lat.nu)
            num = u[0, d.shape[0] // 2]
            out["profile_l2_error"] = float(np.sqrt(((num - ua) ** 2).sum() / (ua ** 2).sum()))
        if t is SceneType.CROSSSLOT:
            cs = self.geometry
            out["arm_flow_rates"] = cs.arm_flow_rates(u)
            out["symmetry_error"] = cs.symmetry_error(u)
            out["center_speed"] = cs.center_speed(u)
            out["order_parameter"] = cs.order_parameter(u)
        return out


def build_scene(case: FlowCase, storage: str | None = None, comm=None) -> Scene:
    """Build the solver and geometry of a validated case.

    ``storage``: ``"dense"`` (default) or ``"sparse"`` (:class:`flow_lbm.sparse.SparseFlowSolver`);
    ``comm``: an MPI communicator with several ranks gives the slab-decomposed
    :class:`flow_lbm.parallel.DistributedFlowSolver` (see :func:`flow_lbm.parallel.solver_class`).
    """
    # dense, sparse (storage) or MPI slabs (comm with several ranks): flow_lbm.parallel
    FlowSolver = parallel.solver_class(case, storage, comm)

    s, f, lat = case.scene, case.flow, case.lattice
    dtype = np.float64 if f.precision is Precision.FLOAT64 else np.float32
    common = dict(collision=f.collision.value, magic=f.magic, dtype=dtype, threads=f.threads)
    halfway = s.wall_model is WallModel.HALFWAY
    offset = 0.5 if halfway else s.wall_offset
    if s.type is SceneType.PERIODIC_BOX:
        N = s.resolution
        solver = FlowSolver((N, N, N), lat.tau, periodic=(True, True, True), **common)
        if lat.u_mean > 0:
            z = np.arange(N)
            u0 = np.zeros((3, N, N, N))
            u0[0] = lat.u_mean * np.sin(2 * np.pi * z / N)[None, None, :]
            solver.initialize(1.0, u0)
        return Scene(case, solver, 0.0)
    if s.type is SceneType.DUCT:
        n = s.resolution
        if s.the_drive is Drive.BODY_FORCE:
            d = duct(n, s.duct_length, offset, periodic_x=True, halfway=halfway)
            G = lat.body_force()
            solver = FlowSolver(d.shape, lat.tau, solid=d.solid, boundary_links=d.links,
                                periodic=d.periodic, body_force=(G, 0.0, 0.0), **common)
            return Scene(case, solver, lat.u_mean * lat.width ** 2, d, {"body_force": G})
        d = duct(n, s.duct_length, offset, periodic_x=False, halfway=halfway)
        G = lat.body_force()
        prof = d.profile(G, lat.nu)
        v = np.zeros((3, n, n))
        v[0] = prof
        if s.the_outlet is OutletModel.PRESSURE:
            ins, outs = (Inlet(0, "low", v),), (Outlet(0, "high", 1.0),)
        else:
            ins, outs = (Inlet(0, "low", v), Inlet(0, "high", v)), ()
        solver = FlowSolver(d.shape, lat.tau, solid=d.solid, boundary_links=d.links,
                            periodic=d.periodic, inlets=ins, outlets=outs, **common)
        u0 = np.zeros((3,) + d.shape)
        u0[0] = prof[None]
        solver.initialize(1.0, u0)
        return Scene(case, solver, lat.u_mean * lat.width ** 2, d, {"body_force": G})
    if s.type is SceneType.CROSSSLOT:
        cs = crossslot(s.resolution, s.arm_length, lat.u_mean, offset, halfway=halfway)
        kind = s.the_outlet.value
        # velocity outlets: mass flux at all four openings; pressure outlets: inlet velocity
        in_kind = "velocity" if kind == "velocity" else "fixed_velocity"
        ins = tuple(o.boundary(cs.shape, in_kind) for o in cs.openings if o.name.startswith("inlet"))
        outs = tuple(o.boundary(cs.shape, kind) for o in cs.openings if o.name.startswith("outlet"))
        if kind == "velocity":
            ins, outs = ins + outs, ()
        solver = FlowSolver(cs.shape, lat.tau, solid=cs.solid, boundary_links=cs.links,
                            periodic=(False, False, False), inlets=ins, outlets=outs, **common)
        solver.initialize(1.0, cs.initial_velocity())
        extra = {}
        if kind == "velocity" and getattr(solver, "can_level_mass", False):
            # no opening fixes the density: hold the mass (FlowSolver.level_mass, run_scene)
            extra["mass_target"] = solver.interior_mass()
        return Scene(case, solver, cs.flow_rate, cs, extra)
    raise CaseError(f"scene.type: {s.type.value!r} has no builder")  # pragma: no cover


@dataclass
class RunResult:
    """What :func:`run_scene` did: steps, whether it reached steady state, its summary."""

    steps: int
    steady: bool
    summary: dict


CHECKPOINT_NAME = "flow"
#: Columns of the diagnostics time series besides step and time.
DIAG_KEYS = ("max_velocity", "mass", "residual")


def _case_key(case: FlowCase) -> dict:
    d = as_dict(case)
    d["run"].pop("steps", None)  # a restart may extend the run
    return d


def run_scene(scene: Scene, out_dir, restart: bool = False, progress: bool = True,
              stop_at: int | None = None) -> RunResult:
    """Run a scene to ``run.steps`` or steady state, writing into ``out_dir``.

    Parameters
    ----------
    scene : Scene
    out_dir : path-like
        Prepared run folder (:func:`runtime.output.prepare_run_dir`), or the folder of an
        earlier run when ``restart``.
    restart : bool
        Continue from ``out_dir/checkpoints`` (the fields and diagnostics the interrupted run
        wrote up to its checkpoint are kept; the case must match).
    progress : bool
        Show progress on stderr (:class:`runtime.progress.Progress`).
    stop_at : int, optional
        Stop after this absolute step as if interrupted (no summary, no final fields);
        for testing restarts.

    Returns
    -------
    RunResult

    Raises
    ------
    InstabilityError
        A non-finite or runaway velocity (|u| > 0.5) at a check.
    CaseError
        ``restart`` without a checkpoint, or with a different case.
    """
    out = Path(out_dir)
    case, solver, r = scene.case, scene.solver, scene.case.run
    root = parallel.is_root(solver)  # an MPI run: every rank steps, rank 0 writes
    ckdir = out / "checkpoints"
    h5name = "flow"
    u = np.zeros((3,) + solver.shape)
    u_prev = np.zeros_like(u)
    have_prev = False
    residual = math.nan
    step0 = 0
    old_h5 = None
    if restart:
        arrays, meta = load_checkpoint(ckdir, CHECKPOINT_NAME)
        if meta.get("case") != json.loads(json.dumps(_case_key(case))):
            raise CaseError("restart: the case differs from the one the checkpoint was written "
                            "with (only run.steps may change)")
        if meta.get("storage", "dense") != getattr(solver, "storage", "dense"):
            raise CaseError(f"restart: the checkpoint holds {meta.get('storage', 'dense')} storage, "
                            f"this run uses {getattr(solver, 'storage', 'dense')} (see --storage)")
        state = {k[6:]: v for k, v in arrays.items() if k.startswith("state.")}
        solver.load_state(state)
        step0 = int(meta["step"])
        have_prev = bool(meta["have_prev"])
        residual = float(meta["residual"]) if meta["residual"] is not None else math.nan
        u_prev[...] = arrays["u_prev"]
        src = out / f"{h5name}.h5"
        if root and src.is_file():
            old_h5 = out / f".{h5name}.h5.before-restart"
            src.replace(old_h5)
    elif root:
        write_resolved_case(out, case)
    bg = {"status": "off"}
    if r.background == "auto" and not restart:
        bg = background.lookup(case, solver, quiet=not (progress and root))
    writer = RunWriter(out, h5name) if root else parallel.NullWriter()
    if old_h5 is not None:
        _copy_until(old_h5, writer, step0)
        old_h5.unlink()
    check = r.check_every
    fluid = ~solver.solid
    n_fluid = int(fluid.sum())
    prog = Progress(r.steps, "flow_lbm", enabled=progress and root)
    stepping = 0.0
    steady = False
    step = step0
    t_wall0 = time.perf_counter()

    def events_after(s):
        cands = [r.steps, s - s % check + check]
        if r.output_every:
            cands.append(s - s % r.output_every + r.output_every)
        if r.checkpoint_every:
            cands.append(s - s % r.checkpoint_every + r.checkpoint_every)
        if stop_at is not None and stop_at > s:
            cands.append(stop_at)
        return min(cands)

    try:
        while step < r.steps:
            nxt = events_after(step)
            t0 = time.perf_counter()
            solver.step(nxt - step)
            stepping += time.perf_counter() - t0
            step = nxt
            if step % check == 0 and "mass_target" in scene.extra:
                solver.level_mass(scene.extra["mass_target"])
            if step % check == 0 or step == r.steps:
                solver.velocity(out=u)
                umax = float(np.sqrt((u ** 2).sum(0)).max())
                if not math.isfinite(umax) or umax > 0.5:
                    bad = ~np.isfinite(u).all(0) | (np.sqrt((u ** 2).sum(0)) > 0.5)
                    node = tuple(int(v) for v in np.argwhere(bad)[0])
                    raise InstabilityError("velocity", step, f"node {node}",
                                           f"|u| = {umax:.3g} (finite and < 0.5 expected)")
                if have_prev:
                    nrm = float(np.sqrt((u ** 2).sum()))
                    residual = float(np.sqrt(((u - u_prev) ** 2).sum())) / nrm if nrm > 0 else 0.0
                u_prev[...] = u
                have_prev = True
                writer.diagnostics(step, float(step), max_velocity=umax, mass=solver.mass(),
                                   residual=residual)
                prog.update(step, f"residual {residual:.2e}")
                if r.steady_tol > 0 and math.isfinite(residual) and residual < r.steady_tol:
                    steady = True
            if r.output_every and step % r.output_every == 0 and not (steady or step == r.steps):
                _write_fields(writer, solver, step)
            if r.checkpoint_every and (step % r.checkpoint_every == 0):
                writer.flush()
                _checkpoint(save_checkpoint if root else _no_save, ckdir, solver, step, u_prev, have_prev,
                            residual, case)
            if steady:
                break
            if stop_at is not None and step >= stop_at:
                writer.close()
                prog.close()
                return RunResult(step, False, {})
        _write_fields(writer, solver, step)
    finally:
        writer.close()
        prog.close()
    wall = time.perf_counter() - t_wall0
    if r.background == "auto" and steady and bg["status"] != "loaded":
        if root:
            bg = background.save(case, solver, step, residual, quiet=not progress)
        else:
            solver.state_arrays()  # collective: the save gathers the state from every rank
    u = solver.velocity()
    done = step - step0
    summary = {
        "scene": case.scene.type.value,
        "steps": step,
        "steps_this_run": done,
        "steady": steady,
        "final_residual": residual,
        "wall_time_s": wall,
        "step_time_s": stepping,
        "fluid_nodes": n_fluid,
        "mlups": n_fluid * done / stepping / 1e6 if stepping > 0 else math.nan,
        "max_velocity": float(np.sqrt((u ** 2).sum(0)).max()),
        "mass": solver.mass(),
        "tau": case.lattice.tau,
        "u_mean": case.lattice.u_mean,
        "re": case.lattice.re,
        "mach": case.lattice.mach,
        "restarted_from": step0 if restart else None,
        "background": {k: v for k, v in bg.items() if k in ("status", "hash", "path", "message")},
    }
    summary.update(scene.summary(u))
    if root:
        write_summary(out, summary)
    return RunResult(step, steady, summary)


def _write_fields(writer, solver, step):
    u = solver.velocity()
    writer.write_lattice(step, float(step), {"velocity": u, "density": solver.density(),
                                             "solid": solver.solid.astype(np.uint8)})


def _no_save(*args, **kwargs):
    """Ranks other than 0 take part in gathering the state but do not write it."""


def _checkpoint(save, ckdir, solver, step, u_prev, have_prev, residual, case):
    arrays = {f"state.{k}": v for k, v in solver.state_arrays().items()}
    arrays["u_prev"] = u_prev
    meta = {"step": int(step), "have_prev": bool(have_prev),
            "residual": None if not math.isfinite(residual) else float(residual),
            "case": _case_key(case), "storage": getattr(solver, "storage", "dense")}
    save(ckdir, CHECKPOINT_NAME, arrays, meta)


def _copy_until(old_h5, writer, step0):
    """Copy the field frames and diagnostics rows of an interrupted run up to ``step0``."""
    with h5py.File(old_h5, "r") as f:
        frames = sorted(int(s) for s in f["fields"]) if "fields" in f else []
        diag = {k: v[...] for k, v in f["diagnostics"].items()} if "diagnostics" in f else {}
    for s in frames:
        if s <= step0:
            with h5py.File(old_h5, "r") as f:
                names = list(f[f"fields/{s:09d}"])
                t = float(f[f"fields/{s:09d}"].attrs["time"])
            writer.write_lattice(s, t, {n: read_lattice(old_h5, s, n) for n in names})
    if diag:
        for i in range(len(diag["step"])):
            if diag["step"][i] > step0:
                continue
            writer.diagnostics(int(diag["step"][i]), float(diag["time"][i]),
                               **{k: float(diag[k][i]) for k in DIAG_KEYS})
