"""Stand-in participants with the real solvers' interface fields, for testing the coupler.

Their dynamics are simple enough to be solved by hand (see tests/coupler), yet every
field of the contract carries step-dependent values, so a routing error (a field
from the wrong step, a missed delivery) changes the numbers.

- :class:`ToyMembrane` (role ``membrane``): an icosahedron (N = 12, M = 20) of radius
  ``radius`` at ``center``; each node is tied to its reference position by a spring,
  ``forces = -stiffness * (x - x_ref)`` (force on the fluid); damage
  ``d = min(1, damage_rate * (step + 1))``, permeability ``kp * d * (1 + 0.1 j / M)``
  for triangle ``j``; ``move`` sets ``x += velocities``.
- :class:`ToyFlow` (role ``flow``): node velocities ``U + mobility * forces``; lattice
  velocity ``u_c = U_c + gamma * sum(forces_c) + shear * z * [c == 0]``; the
  optional inside indicator ``|r - centroid| < mean node distance``.
- :class:`ToyTransport` (role ``transport``): inside concentration
  ``c += mean(permeability) * (c_out - c)``; a tracer moved by the lattice-mean
  velocity; it reports the mean node velocity it was given.

Each takes ``fail_at_step`` (raise at that step, to test failure handling),
``crash`` (a segmentation fault there instead) and ``sleep_s`` (pause per step, to
test that a failure stops a slow run), and implements ``checkpoint_state`` /
``restore_state`` (coupled checkpoints, :mod:`coupler.restart`).
"""

from __future__ import annotations

import ctypes
import time
from dataclasses import dataclass

import numpy as np

from runtime.caseio import build, require
from coupler.contract import Declaration
from coupler.participant import Participant


class ToyFailure(RuntimeError):
    """The failure a toy participant raises on purpose."""


def icosahedron() -> tuple[np.ndarray, np.ndarray]:
    """Unit icosahedron: vertices (12, 3), triangles (20, 3) counter-clockwise seen from outside."""
    t = (1.0 + 5.0 ** 0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0],
                  [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=np.float64)
    v /= np.linalg.norm(v, axis=1)[:, None]
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11],
                  [1, 5, 9], [5, 11, 4], [11, 10, 2], [10, 7, 6], [7, 1, 8],
                  [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9],
                  [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]], dtype=np.int64)
    return v, f


def _fail(cfg, role, step):
    if step == cfg.fail_at_step:
        if cfg.crash:
            ctypes.string_at(0)  # a segmentation fault, as from a native kernel
        raise ToyFailure(f"toy {role} fails on purpose at step {step}")
    if cfg.sleep_s > 0:
        time.sleep(cfg.sleep_s)


@dataclass(frozen=True)
class ToyMembraneConfig:
    """Toy membrane (section ``[membrane]`` with solver ``toy_membrane``).

    Attributes
    ----------
    radius : float
        Radius of the icosahedron (lattice units).
    center : tuple of float
        Its center.
    stiffness : float
        Spring constant tying nodes to their reference positions.
    damage_rate : float
        Damage growth per step.
    kp : float
        Permeability of fully damaged membrane.
    fail_at_step : int
        Raise :class:`ToyFailure` at this step (-1: never).
    sleep_s : float
        Seconds to sleep per step.
    crash : bool
        At ``fail_at_step``, crash the process with a segmentation fault instead
        of raising (tests the handling of native crashes; MPI transport only).
    bad_shape : bool
        Declare ``membrane.forces`` with shape (N, 2) (tests the start-up check).
    """

    radius: float = 3.0
    center: tuple[float, ...] = (8.0, 6.0, 5.0)
    stiffness: float = 0.05
    damage_rate: float = 0.01
    kp: float = 0.02
    fail_at_step: int = -1
    sleep_s: float = 0.0
    crash: bool = False
    bad_shape: bool = False

    def __post_init__(self):
        require(self.radius > 0, "radius", "must be positive")
        require(len(self.center) == 3, "center", "needs 3 coordinates")


class ToyMembrane(Participant):
    """Toy membrane participant (see module docstring)."""

    role = "membrane"

    def __init__(self, section: dict, case=None):
        self.cfg = build(ToyMembraneConfig, section, "membrane")
        v, self.triangles = icosahedron()
        self.x_ref = v * self.cfg.radius + np.asarray(self.cfg.center)
        self.x = self.x_ref.copy()
        self.weights = 1.0 + 0.1 * np.arange(len(self.triangles)) / len(self.triangles)
        self.damage = 0.0

    def declare(self):
        n, m = len(self.x), len(self.triangles)
        return Declaration(self.role, writes={
            "membrane.triangles": ((m, 3), "int64"),
            "membrane.positions": ((n, 3), "float64"),
            "membrane.forces": ((n, 2 if self.cfg.bad_shape else 3), "float64"),
            "membrane.permeability": ((m,), "float64"),
        }, reads={"membrane.velocities": True})

    def initialize(self, context, inputs):
        return {"membrane.triangles": self.triangles, "membrane.positions": self.x}

    def advance(self, stage, step, inputs):
        if stage == "forces":
            _fail(self.cfg, self.role, step)
            self.damage = min(1.0, self.cfg.damage_rate * (step + 1))
            return {"membrane.forces": -self.cfg.stiffness * (self.x - self.x_ref),
                    "membrane.permeability": self.cfg.kp * self.damage * self.weights}
        self.x += inputs["membrane.velocities"]
        return {"membrane.positions": self.x}

    def diagnostics(self, step):
        c = self.x.mean(axis=0)
        return {"centroid_x": c[0], "centroid_y": c[1], "centroid_z": c[2],
                "d_mean": self.damage}

    def finalize(self):
        return {"d_max": self.damage}

    def checkpoint_state(self):
        return {"x": self.x}, {"damage": self.damage}

    def restore_state(self, arrays, meta):
        self.x[...] = arrays["x"]
        self.damage = float(meta["damage"])


@dataclass(frozen=True)
class ToyFlowConfig:
    """Toy flow (section ``[flow]`` with solver ``toy_flow``).

    Attributes
    ----------
    shape : tuple of float
        Lattice size (nx, ny, nz), integers.
    velocity : tuple of float
        Uniform velocity U.
    mobility : float
        Node velocity per unit force.
    gamma : float
        Lattice velocity per unit total force.
    shear : float
        Shear rate of the x velocity along z.
    inside : bool
        Write the inside indicator ``flow.inside``.
    fail_at_step, sleep_s, crash
        As for the toy membrane.
    """

    shape: tuple[float, ...] = (16.0, 12.0, 10.0)
    velocity: tuple[float, ...] = (0.01, 0.002, -0.003)
    mobility: float = 0.5
    gamma: float = 0.01
    shear: float = 0.001
    inside: bool = True
    fail_at_step: int = -1
    sleep_s: float = 0.0
    crash: bool = False

    def __post_init__(self):
        require(len(self.shape) == 3 and all(s >= 1 and s == int(s) for s in self.shape),
                "shape", "needs 3 positive integers")
        require(len(self.velocity) == 3, "velocity", "needs 3 components")


class ToyFlow(Participant):
    """Toy flow participant (see module docstring)."""

    role = "flow"

    def __init__(self, section: dict, case=None):
        self.cfg = build(ToyFlowConfig, section, "flow")
        self.shape = tuple(int(s) for s in self.cfg.shape)
        self.U = np.asarray(self.cfg.velocity)
        self.velocity = np.empty((3,) + self.shape)
        self.inside = np.zeros(self.shape, dtype=bool)
        self.grid = np.indices(self.shape).astype(np.float64)
        self.momentum = np.zeros(3)
        self.coupled = False
        self.zero_copy_writes = 0

    def declare(self):
        writes = {"flow.velocity": ((3,) + self.shape, "float64"),
                  "membrane.velocities": (("N", 3), "float64")}
        if self.cfg.inside:
            writes["flow.inside"] = (self.shape, "bool")
        return Declaration(self.role, writes=writes, reads={
            "membrane.positions": False, "membrane.forces": False, "membrane.triangles": False})

    def _fill(self, total_force, x):
        for c in range(3):
            self.velocity[c] = self.U[c] + self.cfg.gamma * total_force[c]
        self.velocity[0] += self.cfg.shear * self.grid[2]
        if x is not None:
            centroid = x.mean(axis=0)
            r = np.sqrt(((x - centroid) ** 2).sum(axis=1)).mean()
            d2 = sum((self.grid[c] - centroid[c]) ** 2 for c in range(3))
            self.inside[...] = d2 < r * r

    def initialize(self, context, inputs):
        self.context = context
        x = inputs.get("membrane.positions")
        self._fill(np.zeros(3), x)
        out = {"flow.velocity": self.velocity}
        if self.cfg.inside:
            out["flow.inside"] = self.inside
        if "membrane.velocities" in context.plan.init_outputs(self.role):
            out["membrane.velocities"] = np.broadcast_to(self.U, x.shape).copy()
        return out

    def advance(self, stage, step, inputs):
        _fail(self.cfg, self.role, step)
        out = {}
        buf = self.context.output_buffer("flow.velocity", step)
        if buf is not None:  # the transport's zero-copy slot (the real flow adapter does this)
            self.velocity = buf
            self.zero_copy_writes += 1
        if "membrane.forces" in inputs:
            f = inputs["membrane.forces"]
            x = inputs["membrane.positions"]
            total = f.sum(axis=0)
            self.momentum += total
            out["membrane.velocities"] = self.U + self.cfg.mobility * f
            self._fill(total, x)
        else:
            self._fill(np.zeros(3), None)
        out["flow.velocity"] = self.velocity
        if self.cfg.inside:
            out["flow.inside"] = self.inside
        return out

    def diagnostics(self, step):
        return {"momentum_x": self.momentum[0], "momentum_y": self.momentum[1],
                "momentum_z": self.momentum[2], "u_mean_x": self.velocity[0].mean()}

    def finalize(self):
        return {"zero_copy_writes": self.zero_copy_writes}

    def checkpoint_state(self):
        return ({"velocity": self.velocity, "inside": self.inside, "momentum": self.momentum},
                {"zero_copy_writes": self.zero_copy_writes})

    def restore_state(self, arrays, meta):
        self.velocity = np.array(arrays["velocity"])  # not a window slot of the earlier run
        self.inside[...] = arrays["inside"]
        self.momentum[...] = arrays["momentum"]
        self.zero_copy_writes = int(meta["zero_copy_writes"])


@dataclass(frozen=True)
class ToyTransportConfig:
    """Toy transport (section ``[transport]`` with solver ``toy_transport``).

    Attributes
    ----------
    c_out : float
        Outside concentration.
    fail_at_step, sleep_s, crash
        As for the toy membrane.
    """

    c_out: float = 1.0
    fail_at_step: int = -1
    sleep_s: float = 0.0
    crash: bool = False


class ToyTransport(Participant):
    """Toy transport participant (see module docstring)."""

    role = "transport"

    def __init__(self, section: dict, case=None):
        self.cfg = build(ToyTransportConfig, section, "transport")
        self.c = 0.0
        self.tracer = np.zeros(3)
        self.inside_volume = 0.0
        self.wall_speed_x = 0.0
        self.centroid = np.full(3, np.nan)

    def declare(self):
        return Declaration(self.role, writes={}, reads={
            "flow.velocity": True, "flow.inside": False, "membrane.positions": False,
            "membrane.permeability": False, "membrane.triangles": False,
            "membrane.velocities": False})

    def initialize(self, context, inputs):
        self.triangles = inputs.get("membrane.triangles")
        if "membrane.positions" in inputs:
            self.centroid = inputs["membrane.positions"].mean(axis=0)
        return {}

    def advance(self, stage, step, inputs):
        _fail(self.cfg, self.role, step)
        if "membrane.permeability" in inputs:
            self.c += inputs["membrane.permeability"].mean() * (self.cfg.c_out - self.c)
            self.centroid = inputs["membrane.positions"].mean(axis=0)
        if "flow.inside" in inputs:
            self.inside_volume = float(inputs["flow.inside"].sum())
        if "membrane.velocities" in inputs:
            self.wall_speed_x = float(inputs["membrane.velocities"][:, 0].mean())
        self.tracer += inputs["flow.velocity"].reshape(3, -1).mean(axis=1)
        return {}

    def diagnostics(self, step):
        return {"c_inside": self.c, "tracer_x": self.tracer[0], "tracer_y": self.tracer[1],
                "tracer_z": self.tracer[2], "inside_volume": self.inside_volume,
                "wall_speed_x": self.wall_speed_x,
                "centroid_x": self.centroid[0]}

    def finalize(self):
        return {"c_inside": self.c}

    def checkpoint_state(self):
        return ({"tracer": self.tracer, "centroid": self.centroid},
                {"c": self.c, "inside_volume": self.inside_volume,
                 "wall_speed_x": self.wall_speed_x})

    def restore_state(self, arrays, meta):
        self.tracer[...] = arrays["tracer"]
        self.centroid = np.array(arrays["centroid"])
        self.c = float(meta["c"])
        self.inside_volume = float(meta["inside_volume"])
        self.wall_speed_x = float(meta["wall_speed_x"])
