"""Stand-alone transport scenes: a prescribed velocity and a prescribed membrane drive the solver;
the driver writes fields, diagnostics, checkpoints and the summary through runtime.output."""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from runtime.caseio import as_dict
from runtime.checkpoint import load_checkpoint, save_checkpoint
from runtime.errors import CaseError
from runtime.output import RunWriter, read_lattice, write_resolved_case, write_summary
from runtime.progress import Progress
from transport_lbm.config import TransportCase
from transport_lbm.meshes import octasphere
from transport_lbm.solver import TransportSolver, tau_from_diffusivity
from transport_lbm.stability import spectral_radius

__all__ = ["Scene", "build_scene", "run_scene", "prescribed_velocity", "MembraneSource"]


def prescribed_velocity(case: TransportCase) -> np.ndarray:
    """The velocity field (3, nx, ny, nz) of the case's ``[velocity]`` table."""
    v = case.velocity
    shape = case.lattice.shape
    u = np.zeros((3,) + tuple(shape))
    if v.kind == "uniform":
        u[...] = np.asarray(v.value)[:, None, None, None]
    elif v.kind == "shear":
        z0 = 0.5 * (shape[2] - 1) if v.z0 is None else v.z0
        u[0] = v.rate * (np.arange(shape[2]) - z0)[None, None, :]
    elif v.kind == "file":
        path = Path(v.file)
        if not path.is_file():
            raise CaseError(f"velocity.file: not found: {path}")
        try:
            u = read_lattice(path, v.step, v.field)
        except KeyError as exc:
            raise CaseError(f"velocity.file: no field {v.field!r} (step {v.step}) in {path}") from exc
        if u.shape != (3,) + tuple(shape):
            raise CaseError(f"velocity.file: field shape {u.shape} differs from {(3,) + tuple(shape)}")
    if np.max(np.abs(u)) > 0.25:
        raise CaseError("velocity: |u| > 1/4 makes the D3Q7 equilibrium negative")
    return u


class MembraneSource:
    """Membrane positions at each step: a rigidly moving sphere or frames of a membrane file.

    Parameters
    ----------
    case : TransportCase
    """

    def __init__(self, case: TransportCase):
        m = case.membrane
        self.m = m
        shape = np.asarray(case.lattice.shape, dtype=float)
        if m.kind == "sphere":
            centre = 0.5 * (shape - 1) if m.centre is None else np.asarray(m.centre)
            self.p0, self.triangles = octasphere(m.refinement, m.radius, centre)
            self.perm = np.full(self.triangles.shape[0], m.permeability)
            self.speed = np.asarray(m.velocity, dtype=float)
            self.moving = bool(np.any(self.speed != 0))
        else:
            path = Path(m.file)
            if not path.is_file():
                raise CaseError(f"membrane.file: not found: {path}")
            with h5py.File(path, "r") as f:
                if "mesh" not in f:
                    raise CaseError(f"membrane.file: no mesh frames in {path}")
                self.frames = sorted(k for k in f["mesh"] if k.isdigit())
                topo = sorted(k for k in f["mesh"] if k.startswith("topology_"))
                if not self.frames or not topo:
                    raise CaseError(f"membrane.file: no mesh frames in {path}")
                self.triangles = f[f"mesh/{topo[0]}"][...].astype(np.int64)
            self.path = path
            self.moving = len(self.frames) > 1
            self.speed = np.zeros(3)

    def at(self, step: int):
        """(positions, triangles, permeability, velocities) at time step ``step``."""
        m = self.m
        if m.kind == "sphere":
            pos = self.p0 + self.speed * step
            return pos, self.triangles, self.perm, np.tile(self.speed, (len(pos), 1))
        idx = min(step // m.file_every, len(self.frames) - 1)
        nxt = min(idx + 1, len(self.frames) - 1)
        with h5py.File(self.path, "r") as f:
            g = f[f"mesh/{self.frames[idx]}"]
            pos = g["points"][...]
            pos_next = f[f"mesh/{self.frames[nxt]}/points"][...]
            if m.permeability < 0 and "permeability" in g:
                perm = g["permeability"][...].astype(float)
            else:
                perm = np.full(self.triangles.shape[0], max(m.permeability, 0.0))
        vel = (pos_next - pos) / m.file_every if nxt != idx else np.zeros_like(pos)
        return pos, self.triangles, perm, vel


@dataclass
class Scene:
    """A built scene: the case, the solver and the membrane source (or None)."""

    case: TransportCase
    solver: TransportSolver
    membrane: MembraneSource | None


def build_scene(case: TransportCase) -> Scene:
    """Create the solver, set velocity, membrane and initial concentration."""
    t = case.transport
    solver = TransportSolver(case.lattice.shape, t.diffusivity, t.diffusivity_inside,
                             collision=t.collision, beta=t.beta,
                             boundaries=t.boundaries.as_solver_dict(),
                             dtype=np.dtype(case.lattice.dtype), membrane=t.membrane_scheme,
                             reservoir=t.reservoir, solid=case.geometry.solid(case.lattice.shape),
                             refill=t.membrane_refill)
    u = prescribed_velocity(case)
    solver.set_velocity(u)
    _warn_if_unstable(case, float(np.sqrt((u**2).sum(axis=0)).max()))
    source = None
    if case.membrane is not None:
        source = MembraneSource(case)
        solver.set_membrane(*source.at(0))
    ini = case.initial
    shape = case.lattice.shape
    if ini.kind == "uniform":
        c0 = np.full(shape, ini.value)
    elif ini.kind == "inside_outside":
        c0 = np.where(solver.flags, ini.inside, ini.outside)
    else:
        centre = 0.5 * (np.asarray(shape) - 1) if ini.centre is None else np.asarray(ini.centre)
        grids = np.meshgrid(*(np.arange(n) for n in shape), indexing="ij")
        r2 = sum((g - c) ** 2 for g, c in zip(grids, centre))
        c0 = ini.value * np.exp(-r2 / (2 * ini.width**2))
    solver.set_concentration(c0)
    return Scene(case, solver, source)


def _warn_if_unstable(case: TransportCase, umax: float) -> None:
    """Warn when the linear stability analysis (:mod:`transport_lbm.stability`) says the
    collision scheme amplifies some mode at the smallest tau and the largest speed of the case."""
    t = case.transport
    d = min(t.diffusivity, t.diffusivity_inside or t.diffusivity)
    tau = tau_from_diffusivity(d)
    for direction in (np.array([1.0, 0, 0]), np.ones(3) / np.sqrt(3)):
        rho = spectral_radius(t.collision, tau, umax * direction, t.beta, nk=7)
        if rho > 1 + 1e-9:
            warnings.warn(f"transport.beta: the {t.collision} scheme is linearly unstable at "
                          f"tau = {tau:.4g}, |u| = {umax:.3g} (amplification {rho:.6f} per step); "
                          "lower beta (<= 0.6 is stable for |u| <= 0.2) or raise the diffusivity",
                          RuntimeWarning, stacklevel=2)
            return


def _diagnostics(solver: TransportSolver) -> dict:
    d = {"total_solute": solver.total_solute()}
    if solver.solid is not None:
        d["solute_in_solid_max"] = solver.solute_in_solid_max()
    if solver.positions is not None:
        d["cbar_inside"] = solver.mean_inside()
        d["solute_inside"] = solver.solute_inside()
        d["membrane_flux"] = solver.membrane_flux()
    return d


def run_scene(scene: Scene, out_dir, restart: bool = False, progress: bool = True,
              stop_at: int | None = None) -> dict:
    """Run the scene and write ``transport.h5`` / ``transport.xdmf``, ``summary.json``,
    ``case.resolved.json`` and checkpoints into ``out_dir``.

    Returns
    -------
    dict
        The summary.
    """
    case, solver, source = scene.case, scene.solver, scene.membrane
    out = Path(out_dir)
    ckpt = out / "checkpoints"
    if restart:
        arrays, meta = load_checkpoint(ckpt, "transport")
        if source is not None:
            solver.positions = None
            solver.set_membrane(*source.at(int(meta["step"])))
        solver.load_state(arrays)
    else:
        write_resolved_case(out, case)
    r = case.run
    m0 = solver.total_solute()
    writer = RunWriter(out, "transport")
    bar = Progress(r.steps, "transport", enabled=progress)
    t_start = time.perf_counter()
    first = solver.step_count
    try:
        if not restart:
            writer.write_lattice(0, 0.0, {"concentration": solver.concentration()})
            writer.diagnostics(0, 0.0, **_diagnostics(solver))
        while solver.step_count < r.steps:
            n = solver.step_count
            if source is not None and source.moving:
                solver.step()
                solver.set_membrane(*source.at(n + 1))
            else:
                chunk = r.diagnostics_every - n % r.diagnostics_every
                if r.output_every:
                    chunk = min(chunk, r.output_every - n % r.output_every)
                if r.checkpoint_every:
                    chunk = min(chunk, r.checkpoint_every - n % r.checkpoint_every)
                solver.step(min(chunk, r.steps - n))
            n = solver.step_count
            if n % r.diagnostics_every == 0 or n == r.steps:
                writer.diagnostics(n, float(n), **_diagnostics(solver))
            if (r.output_every and n % r.output_every == 0) or n == r.steps:
                writer.write_lattice(n, float(n), {"concentration": solver.concentration()})
                if source is not None:
                    writer.write_mesh(n, float(n), solver.positions, solver.triangles)
            if r.checkpoint_every and n % r.checkpoint_every == 0:
                solver.check_finite()  # never checkpoint a blown-up state
                save_checkpoint(ckpt, "transport", solver.state_arrays(), {"step": n})
            bar.update(n)
            if stop_at is not None and n >= stop_at:
                break
        solver.check_finite()
    finally:
        writer.close()
        bar.close()
    wall = time.perf_counter() - t_start
    nodes = int(np.prod(case.lattice.shape))
    summary = {
        "steps": solver.step_count,
        "total_solute": solver.total_solute(),
        "total_solute_initial": m0,
        "total_solute_drift": (solver.total_solute() / m0 - 1.0) if m0 else 0.0,
        "wall_time_s": wall,
        "mlups": nodes * (solver.step_count - first) / wall / 1e6 if wall > 0 else 0.0,
        "case": as_dict(case),
    }
    if solver.solid is not None:
        summary["solute_in_solid_max"] = solver.solute_in_solid_max()
    if source is not None:
        summary["cbar_inside"] = solver.mean_inside()
        summary["inside_nodes"] = int(solver.flags.sum())
    write_summary(out, summary)
    return summary
