"""Flow case files: ``[flow]``, ``[scene]`` and ``[run]`` as frozen, validated dataclasses.

A case file for ``python -m flow_lbm`` looks like::

    [flow]
    collision = "trt"        # or "bgk"
    # tau = 0.8              # optional: derived from scene.re when absent

    [scene]
    type = "duct"            # periodic_box | duct | crossslot
    resolution = 16          # lattice cells across the channel width 2l
    re = 10.0
    drive = "body_force"     # or "inlet_outlet"

    [run]
    steps = 20000
    steady_tol = 1e-7

:func:`load_flow_case` reads and validates it (unknown key, wrong type, missing key, range,
and the conversion to lattice units of :mod:`flow_lbm.units`), raising a
:class:`~runtime.errors.CaseError` that names the key before anything runs.
"""

from __future__ import annotations

import enum
import warnings
from dataclasses import dataclass, field

from runtime.caseio import build, load_toml, require
from runtime.errors import CaseError  # noqa: F401 - re-exported: what every refusal raises

from flow_lbm import units as _units
from flow_lbm.collision import WALL_MAGIC

__all__ = [
    "Collision",
    "Precision",
    "SceneType",
    "WallModel",
    "Drive",
    "OutletModel",
    "FlowConfig",
    "SceneConfig",
    "RunConfig",
    "FlowCase",
    "load_flow_case",
    "build_flow_case",
    "accuracy_warnings",
    "CaseError",
]


class Collision(enum.Enum):
    """Collision operator of the flow core's registry."""

    BGK = "bgk"
    TRT = "trt"


class Precision(enum.Enum):
    """Floating-point type of the populations."""

    FLOAT64 = "float64"
    FLOAT32 = "float32"


class SceneType(enum.Enum):
    """Built-in flow scenes (:mod:`flow_lbm.scenes`)."""

    PERIODIC_BOX = "periodic_box"
    DUCT = "duct"
    CROSSSLOT = "crossslot"


class WallModel(enum.Enum):
    """Wall treatment: interpolated (Bouzidi) or half-way bounce-back."""

    BOUZIDI = "bouzidi"
    HALFWAY = "halfway"


class OutletModel(enum.Enum):
    """What the outlets impose: the fully developed velocity profile, or a density."""

    VELOCITY = "velocity"
    PRESSURE = "pressure"


class Drive(enum.Enum):
    """How a duct is driven."""

    BODY_FORCE = "body_force"
    INLET_OUTLET = "inlet_outlet"


@dataclass(frozen=True)
class FlowConfig:
    """``[flow]``: the lattice-Boltzmann method.

    Attributes
    ----------
    tau : float, optional
        Relaxation time (> 0.5, refused below 0.505). With ``scene.re`` it sets the inlet
        speed; absent, it is chosen from ``scene.re`` (:func:`flow_lbm.units.lattice_units`).
    viscosity : float, optional
        Lattice kinematic viscosity ``nu = (tau - 1/2)/3`` (> 0), instead of ``tau``.
    collision : {"bgk", "trt"}
        Collision operator (default ``"trt"``).
    magic : float
        TRT magic parameter Lambda (> 0; 3/16 puts bounce-back walls exactly half way).
    precision : {"float64", "float32"}
        Population storage type.
    threads : int, optional
        numba threads (>= 1; default: numba's default).
    """

    tau: float | None = None
    viscosity: float | None = None
    collision: Collision = Collision.TRT
    magic: float = WALL_MAGIC
    precision: Precision = Precision.FLOAT64
    threads: int | None = None

    def __post_init__(self):
        require(not (self.tau is not None and self.viscosity is not None), "tau",
                "give tau or viscosity, not both")
        if self.tau is not None:
            require(self.tau > 0.5, "tau", f"must be > 0.5 (zero or negative viscosity), "
                    f"got {self.tau!r}")
            require(self.tau >= _units.TAU_MIN, "tau",
                    f"{self.tau!r} is too close to 1/2 (accuracy limit {_units.TAU_MIN})")
        if self.viscosity is not None:
            require(self.viscosity > 0.0, "viscosity", f"must be > 0, got {self.viscosity!r}")
        require(self.magic > 0.0, "magic", f"must be > 0, got {self.magic!r}")
        if self.threads is not None:
            require(self.threads >= 1, "threads", f"must be >= 1, got {self.threads!r}")


@dataclass(frozen=True)
class SceneConfig:
    """``[scene]``: geometry, walls, drive and the dimensionless groups.

    Attributes
    ----------
    type : {"periodic_box", "duct", "crossslot"}
        The scene (required).
    resolution : int
        Fluid nodes across the channel (required, >= 4); the width is
        ``W = 2l = resolution - 1 + 2 wall_offset`` lattice units (the cells across ``2l``
        for ``wall_offset = 0.5``). For a periodic box its edge length in nodes.
    re : float, optional
        Reynolds number ``Re = 2 rho U l / mu = U W / nu`` (``U`` mean inlet speed), > 0.
    u_mean : float, optional
        Mean inlet speed in lattice units, instead of (or with) ``re``.
    mach_max : float
        Mach limit on ``u_max / c_s`` (``u_max = 2.09626 U``), in (0, 0.1]; default 0.1.
    wall_offset : float
        Distance, in lattice units, from the wall to the nearest fluid node layer, in
        (0, 1]; 0.5 puts the wall half way between nodes.
    wall_model : {"bouzidi", "halfway"}
        Interpolated bounce-back at ``wall_offset`` or half-way bounce-back (needs
        ``wall_offset = 0.5``).
    drive : {"body_force", "inlet_outlet"}, optional
        Duct drive: a body force along a periodic axis (the default), or a velocity inlet
        with the fully developed profile and an outlet. The cross-slot is always
        ``inlet_outlet``; the periodic box ``body_force`` (see :attr:`the_drive`).
    outlet : {"velocity", "pressure"}, optional
        Outlets of an ``inlet_outlet`` scene: ``"velocity"`` imposes the fully developed
        profile carrying ``Q`` out (the reference study's choice; the cross-slot's default),
        ``"pressure"`` the density 1 with the velocity extrapolated (the duct's default).
        Cross-slot ``"velocity"``: every opening imposes the profile as a mass flux
        ``rho_b u_b = u_profile`` (:meth:`flow_lbm.crossslot.Opening.boundary`), so what
        enters leaves; the velocity itself at every opening would pass ``rho_in Q`` in and
        ``rho_out Q`` out, and the pressure drop made the mass grow without bound (+5 % in
        10000 steps at Re = 40, 10 across). Nothing fixes the density level and the fill's
        O(h^2) flux errors still leave a slow drift (-2e-7 per step there), so the scene
        holds the interior mass with a uniform density shift every ``run.check_every``
        steps (:meth:`flow_lbm.solver.FlowSolver.level_mass`; dense solver). The volume
        flow of each arm is then ``Q`` within the density deviation (+-0.35 % at 10 across).
        Pressure outlets fix the density, but started from rest at
        Re = 40 (tau = 0.52) the acoustic waves of the impulsive start are hardly damped and
        the flow rates oscillate by +-10 % for > 30000 steps (from a converged state, as in a
        continuation in Re, they converge).
    length : int, optional
        Duct length in cells along x (default 4 for ``body_force``, ``8 * resolution`` for
        ``inlet_outlet``), >= 1.
    arm_length : float
        Cross-slot arm length in units of ``l``, from the edge of the central square to the
        inlet/outlet plane (> 0; default 6).
    tau_preferred : float
        Relaxation time chosen from ``re`` when the Mach limit allows it (> 0.505).
    """

    type: SceneType
    resolution: int
    re: float | None = None
    u_mean: float | None = None
    mach_max: float = _units.MACH_LIMIT
    wall_offset: float = 0.5
    wall_model: WallModel = WallModel.BOUZIDI
    drive: Drive | None = None
    outlet: OutletModel | None = None
    length: int | None = None
    arm_length: float = 6.0
    tau_preferred: float = 0.8

    def __post_init__(self):
        require(self.resolution > 0, "resolution",
                f"must be a positive number of cells across the channel, got {self.resolution!r}")
        require(self.resolution >= 4, "resolution",
                f"must be >= 4 cells across the channel, got {self.resolution!r}")
        require(0.0 < self.mach_max <= _units.MACH_LIMIT, "mach_max",
                f"must lie in (0, {_units.MACH_LIMIT}], got {self.mach_max!r}")
        require(0.0 < self.wall_offset <= 1.0, "wall_offset",
                f"must lie in (0, 1], got {self.wall_offset!r}")
        if self.wall_model is WallModel.HALFWAY:
            require(self.wall_offset == 0.5, "wall_offset",
                    f"half-way bounce-back puts the wall at 0.5, got {self.wall_offset!r}")
        if self.re is not None:
            require(self.re > 0.0, "re", f"must be > 0, got {self.re!r}")
        if self.u_mean is not None:
            require(self.u_mean > 0.0, "u_mean", f"must be > 0, got {self.u_mean!r}")
        if self.length is not None:
            require(self.length >= 1, "length", f"must be >= 1, got {self.length!r}")
        require(self.arm_length > 0.0, "arm_length", f"must be > 0, got {self.arm_length!r}")
        require(self.tau_preferred >= _units.TAU_MIN, "tau_preferred",
                f"must be >= {_units.TAU_MIN}, got {self.tau_preferred!r}")
        if self.type is SceneType.CROSSSLOT:
            require(self.drive in (None, Drive.INLET_OUTLET), "drive",
                    "the cross-slot is driven by its inlets and outlets (inlet_outlet)")
        if self.type is SceneType.PERIODIC_BOX:
            require(self.drive in (None, Drive.BODY_FORCE), "drive",
                    "a periodic box has no inlet or outlet (use body_force)")

    @property
    def the_drive(self) -> Drive:
        """The drive in effect: ``drive``, or the scene's default."""
        if self.drive is not None:
            return self.drive
        return Drive.INLET_OUTLET if self.type is SceneType.CROSSSLOT else Drive.BODY_FORCE

    @property
    def the_outlet(self) -> OutletModel:
        """The outlet model in effect: ``outlet``, or the scene's default."""
        if self.outlet is not None:
            return self.outlet
        return OutletModel.VELOCITY if self.type is SceneType.CROSSSLOT else OutletModel.PRESSURE

    @property
    def width(self) -> float:
        """Channel width ``W = 2l = resolution - 1 + 2 wall_offset`` (lattice units)."""
        if self.type is SceneType.PERIODIC_BOX:
            return float(self.resolution)
        off = 0.5 if self.wall_model is WallModel.HALFWAY else self.wall_offset
        return self.resolution - 1 + 2.0 * off

    @property
    def duct_length(self) -> int:
        """Duct length in cells (the default when ``length`` is absent)."""
        if self.length is not None:
            return self.length
        return 4 if self.the_drive is Drive.BODY_FORCE else 8 * self.resolution


@dataclass(frozen=True)
class RunConfig:
    """``[run]``: how long, when to stop, what to write.

    Attributes
    ----------
    steps : int
        Largest number of time steps (>= 1, required).
    output_every : int
        Write the fields every this many steps (0: only at the end), >= 0.
    check_every : int
        Steps between diagnostics rows and steady-state checks, >= 1 (default 100).
    steady_tol : float
        Stop when the relative change of the velocity field between two checks,
        ``||u_n - u_{n-1}||_2 / ||u_n||_2``, falls below this (0 disables), >= 0.
    checkpoint_every : int
        Write a checkpoint every this many steps (0: never), >= 0.
    background : {"off", "auto"}
        Cached steady background flow (:mod:`flow_lbm.background`): ``"auto"`` starts from
        the flow saved for the same flow-relevant parameters when there is one, and saves
        the flow of a run that reaches steady state (``steady_tol > 0``) when there is
        none; ``"off"`` (default) neither reads nor writes the cache.
    background_dir : str, optional
        Cache folder (default ``build/flow-cache/`` in the repository).
    """

    steps: int
    output_every: int = 0
    check_every: int = 100
    steady_tol: float = 0.0
    checkpoint_every: int = 0
    background: str = "off"
    background_dir: str | None = None

    def __post_init__(self):
        require(self.steps >= 1, "steps", f"must be >= 1, got {self.steps!r}")
        require(self.output_every >= 0, "output_every", f"must be >= 0, got {self.output_every!r}")
        require(self.check_every >= 1, "check_every", f"must be >= 1, got {self.check_every!r}")
        require(self.steady_tol >= 0.0, "steady_tol", f"must be >= 0, got {self.steady_tol!r}")
        require(self.checkpoint_every >= 0, "checkpoint_every",
                f"must be >= 0, got {self.checkpoint_every!r}")
        require(self.background in ("off", "auto"), "background",
                f"must be 'off' or 'auto', got {self.background!r}")
        if self.background == "auto":
            require(self.steady_tol > 0.0, "steady_tol",
                    "background = 'auto' saves the flow at steady state: give steady_tol > 0")


@dataclass(frozen=True)
class FlowCase:
    """A complete flow case: ``[flow]``, ``[scene]``, ``[run]``.

    Attributes
    ----------
    scene : SceneConfig
    run : RunConfig
    flow : FlowConfig
    lattice : flow_lbm.units.LatticeUnits
        The resolved lattice values (not a case key: computed on construction, so an
        impossible combination is refused with the other errors).
    """

    scene: SceneConfig
    run: RunConfig
    flow: FlowConfig = field(default_factory=FlowConfig)
    lattice: _units.LatticeUnits | None = field(default=None, init=False)

    def __post_init__(self):
        s, f = self.scene, self.flow
        if s.type is SceneType.PERIODIC_BOX and s.re is None and s.u_mean is None:
            require(f.tau is not None or f.viscosity is not None, "flow.tau",
                    "missing: a periodic box without scene.re needs flow.tau or flow.viscosity")
        if s.type is not SceneType.PERIODIC_BOX:
            require(s.re is not None or s.u_mean is not None, "scene.re",
                    "missing required key (or give scene.u_mean with flow.tau)")
        keys = {"re": "scene.re", "tau": "flow.tau", "nu": "flow.viscosity",
                "u_mean": "scene.u_mean", "mach_max": "scene.mach_max",
                "resolution": "scene.resolution"}
        if s.type is SceneType.PERIODIC_BOX and s.re is None and s.u_mean is None:
            tau = f.tau if f.tau is not None else _units.tau_from_viscosity(f.viscosity)
            lat = _units.LatticeUnits(s.resolution, float(s.resolution), tau,
                                      _units.viscosity_from_tau(tau), 0.0, 0.0, 0.0, 0.0)
        else:
            lat = _units.lattice_units(s.resolution, re=s.re, tau=f.tau, nu=f.viscosity,
                                       u_mean=s.u_mean, mach_max=s.mach_max,
                                       tau_preferred=s.tau_preferred, keys=keys,
                                       width=s.width)
        object.__setattr__(self, "lattice", lat)


def build_flow_case(data: dict) -> FlowCase:
    """Validate a parsed case dictionary into a :class:`FlowCase`.

    Raises
    ------
    CaseError
        Any bad key or value, naming it (``scene.resolution: ...``).
    """
    return build(FlowCase, data, "")


def load_flow_case(path) -> FlowCase:
    """Read and validate a TOML flow case file (:func:`build_flow_case`)."""
    return build_flow_case(load_toml(path))


def accuracy_warnings(data: dict) -> list[str]:
    """Validate ``data`` and return the accuracy warnings it raises (as text)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", _units.AccuracyWarning)
        build_flow_case(data)
    return [str(w.message) for w in caught if issubclass(w.category, _units.AccuracyWarning)]

