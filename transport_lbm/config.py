"""Case file of a stand-alone transport run (``python -m transport_lbm CASE.toml``).

Tables (all lattice units; see cases/transport_*.toml)::

    [lattice]   shape, dtype
    [transport] diffusivity, diffusivity_inside, collision, beta, membrane_scheme, reservoir
    [transport.boundaries] x_lo, x_hi, y_lo, y_hi, z_lo, z_hi = { kind = ..., value = ... }
    [initial]   kind = "uniform" | "inside_outside" | "gaussian", ...
    [velocity]  kind = "none" | "uniform" | "shear" | "file", ...
    [membrane]  kind = "sphere" | "file", ...        (absent: no membrane)
    [geometry]  kind = "none" | "duct" | "crossslot", wall, resolution, arm_nodes   (solid walls)
    [run]       steps, output_every, diagnostics_every, checkpoint_every
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from runtime.caseio import load_case, require
from transport_lbm.boundaries import FACE_KINDS
from transport_lbm.collision import COLLISIONS
from transport_lbm.membrane_bc import DEFAULT_REFILL, DEFAULT_SCHEME, MEMBRANE_SCHEMES, REFILLS
from transport_lbm.walls import crossslot_solid, duct_solid

__all__ = ["Face", "Boundaries", "Lattice", "Transport", "Initial", "Velocity", "Membrane", "Run",
           "Geometry", "TransportCase", "load_transport_case"]


@dataclass(frozen=True)
class Face:
    """One domain face.

    Attributes
    ----------
    kind : str
        ``periodic``, ``zero_flux``, ``fixed`` (concentration ``value`` at the half-way wall),
        ``inflow`` (the same, for inlets) or ``outflow`` (zero normal gradient).
    value : float
        Wall concentration for ``fixed`` / ``inflow``.
    """

    kind: str = "periodic"
    value: float = 0.0

    def __post_init__(self):
        require(self.kind in FACE_KINDS, "kind", f"{self.kind!r} is not one of {sorted(FACE_KINDS)}")


@dataclass(frozen=True)
class Boundaries:
    """The six faces (``lo`` at index 0, ``hi`` at index n - 1 of each axis); periodic faces come
    in pairs."""

    x_lo: Face = field(default_factory=Face)
    x_hi: Face = field(default_factory=Face)
    y_lo: Face = field(default_factory=Face)
    y_hi: Face = field(default_factory=Face)
    z_lo: Face = field(default_factory=Face)
    z_hi: Face = field(default_factory=Face)

    def __post_init__(self):
        for ax in "xyz":
            lo, hi = getattr(self, f"{ax}_lo"), getattr(self, f"{ax}_hi")
            require((lo.kind == "periodic") == (hi.kind == "periodic"), f"{ax}_lo.kind",
                    f"periodic faces come in pairs ({ax}_lo and {ax}_hi)")

    def as_solver_dict(self) -> dict:
        """The solver's ``boundaries`` argument."""
        names = {"x_lo": "x-", "x_hi": "x+", "y_lo": "y-", "y_hi": "y+", "z_lo": "z-", "z_hi": "z+"}
        return {v: (getattr(self, k).kind, getattr(self, k).value) for k, v in names.items()}


@dataclass(frozen=True)
class Lattice:
    """Lattice.

    Attributes
    ----------
    shape : tuple of 3 int
        (nx, ny, nz).
    dtype : str
        ``float64`` or ``float32`` populations.
    """

    shape: tuple[int, int, int]
    dtype: str = "float64"

    def __post_init__(self):
        require(min(self.shape) >= 2, "shape", f"every size must be >= 2, got {self.shape}")
        require(self.dtype in ("float64", "float32"), "dtype", f"float64 or float32, got {self.dtype!r}")


@dataclass(frozen=True)
class Transport:
    """Solute transport parameters.

    Attributes
    ----------
    diffusivity : float
        Diffusivity outside the membrane (everywhere without one); tau = 4 D + 1/2.
    diffusivity_inside : float, optional
        Diffusivity inside (default: ``diffusivity``).
    collision : str
        ``hybrid`` (hybrid-regularised) or ``bgk``.
    beta : float
        Hybrid scheme: weight of the projected first moment (0.95 default; linearly unstable
        for tau < ~0.51 at |u| = 0.1, use beta <= 0.6 there, docs/validation/transport_gaussian.md).
    membrane_scheme : str
        ``link_flux`` (default: the conservative link-flux bounce-back) or ``gradient``
        (Zhang & Misbah's midpoint-gradient reconstruction, not conservative); see
        transport_lbm.membrane_bc and docs/transport_membrane_bc.md.
    membrane_refill : str
        ``linear`` (default) or ``nearest``: how a node the moving membrane passes over is
        refilled from its new side (transport_lbm.membrane_bc.refill_flipped).
    reservoir : float, optional
        Hold the outside of the membrane at this concentration (well-mixed bath).
    boundaries : Boundaries
        Domain faces.
    """

    diffusivity: float
    diffusivity_inside: Optional[float] = None
    collision: str = "hybrid"
    beta: float = 0.95
    membrane_scheme: str = DEFAULT_SCHEME
    membrane_refill: str = DEFAULT_REFILL
    reservoir: Optional[float] = None
    boundaries: Boundaries = field(default_factory=Boundaries)

    def __post_init__(self):
        require(self.diffusivity > 0, "diffusivity", f"must be > 0, got {self.diffusivity}")
        require(self.diffusivity_inside is None or self.diffusivity_inside > 0, "diffusivity_inside",
                f"must be > 0, got {self.diffusivity_inside}")
        require(self.collision in COLLISIONS, "collision", f"{self.collision!r} is not one of {sorted(COLLISIONS)}")
        require(0.0 <= self.beta <= 1.0, "beta", f"must lie in [0, 1], got {self.beta}")
        require(self.membrane_scheme in MEMBRANE_SCHEMES, "membrane_scheme",
                f"{self.membrane_scheme!r} is not one of {sorted(MEMBRANE_SCHEMES)}")
        require(self.membrane_refill in REFILLS, "membrane_refill",
                f"{self.membrane_refill!r} is not one of {', '.join(REFILLS)}")


@dataclass(frozen=True)
class Initial:
    """Initial concentration.

    Attributes
    ----------
    kind : str
        ``uniform`` (``value``), ``inside_outside`` (``inside`` / ``outside`` of the membrane) or
        ``gaussian`` (``value * exp(-|x - centre|^2 / (2 width^2))``).
    value, inside, outside : float
    centre : tuple of 3 float, optional
        Gaussian centre (default: box centre).
    width : float
        Gaussian standard deviation.
    """

    kind: str = "uniform"
    value: float = 0.0
    inside: float = 0.0
    outside: float = 0.0
    centre: Optional[tuple[float, float, float]] = None
    width: float = 3.0

    def __post_init__(self):
        require(self.kind in ("uniform", "inside_outside", "gaussian"), "kind",
                f"{self.kind!r} is not uniform, inside_outside or gaussian")
        require(self.width > 0, "width", "must be > 0")


@dataclass(frozen=True)
class Velocity:
    """Prescribed velocity.

    Attributes
    ----------
    kind : str
        ``none``, ``uniform`` (``value``), ``shear`` (``u_x = rate (z - z0)``, ``z0`` the box's
        mid-plane unless given) or ``file`` (field ``field`` of frame ``step``, default the last,
        of a flow output HDF5 file written by runtime.output).
    value : tuple of 3 float
    rate : float
    z0 : float, optional
    file : str
    field : str
    step : int, optional
    """

    kind: str = "none"
    value: tuple[float, float, float] = (0.0, 0.0, 0.0)
    rate: float = 0.0
    z0: Optional[float] = None
    file: str = ""
    field: str = "velocity"
    step: Optional[int] = None

    def __post_init__(self):
        require(self.kind in ("none", "uniform", "shear", "file"), "kind",
                f"{self.kind!r} is not none, uniform, shear or file")
        require(self.kind != "file" or self.file != "", "file", "needed for kind = 'file'")


@dataclass(frozen=True)
class Membrane:
    """Prescribed membrane.

    Attributes
    ----------
    kind : str
        ``sphere`` (octahedron sphere, moving rigidly with ``velocity``; it must stay inside
        the box for the whole run, :class:`TransportCase`) or ``file`` (the mesh
        frames of a membrane output HDF5 file, one per ``file_every`` transport steps; cell data
        ``permeability`` used when present and ``permeability`` < 0).
    radius : float
    centre : tuple of 3 float, optional
        Default: box centre.
    refinement : int
        Subdivisions of the octahedron (5: 4098 nodes).
    permeability : float
        P on every triangle (lattice units).
    velocity : tuple of 3 float
        Rigid translation speed.
    file : str
    file_every : int
        Transport steps per membrane frame.
    """

    kind: str = "sphere"
    radius: float = 10.0
    centre: Optional[tuple[float, float, float]] = None
    refinement: int = 5
    permeability: float = 0.0
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    file: str = ""
    file_every: int = 1

    def __post_init__(self):
        require(self.kind in ("sphere", "file"), "kind", f"{self.kind!r} is not sphere or file")
        require(self.radius > 0, "radius", "must be > 0")
        require(0 <= self.refinement <= 7, "refinement", "must lie in 0..7")
        require(self.kind != "file" or self.file != "", "file", "needed for kind = 'file'")
        require(self.file_every >= 1, "file_every", "must be >= 1")
        require(self.kind == "file" or self.permeability >= 0, "permeability", "must be >= 0")


@dataclass(frozen=True)
class Run:
    """Run control.

    Attributes
    ----------
    steps : int
        Time steps to run (>= 1).
    output_every : int
        Steps between concentration fields written (0: first and last only).
    diagnostics_every : int
        Steps between diagnostics rows (c-bar inside, total solute, membrane flux).
    checkpoint_every : int
        Steps between checkpoints (0: none).
    """

    steps: int
    output_every: int = 0
    diagnostics_every: int = 10
    checkpoint_every: int = 0

    def __post_init__(self):
        require(self.steps >= 1, "steps", f"must be >= 1, got {self.steps}")
        require(self.output_every >= 0, "output_every", "must be >= 0")
        require(self.diagnostics_every >= 1, "diagnostics_every", "must be >= 1")
        require(self.checkpoint_every >= 0, "checkpoint_every", "must be >= 0")


@dataclass(frozen=True)
class Geometry:
    """Solid walls inside the lattice (halfway bounce-back, transport_lbm.walls).

    Attributes
    ----------
    kind : str
        ``none`` (no solid node), ``duct`` (a square duct along x: the outermost ``wall`` node
        layers of y and z are solid) or ``crossslot`` (the cross-slot box of
        flow_lbm.crossslot with halfway walls: inlet arms along x, outlet arms along z, the
        four corner blocks solid; the lattice must be ``(n + 2m, n, n + 2m)``).
    wall : int
        Duct: solid node layers on each side (>= 1).
    resolution : int
        Cross-slot: fluid nodes ``n`` across an arm.
    arm_nodes : int
        Cross-slot: node layers ``m`` of each arm beyond the central square.
    """

    kind: str = "none"
    wall: int = 1
    resolution: int = 0
    arm_nodes: int = 0

    def __post_init__(self):
        require(self.kind in ("none", "duct", "crossslot"), "kind",
                f"{self.kind!r} is not none, duct or crossslot")
        require(self.wall >= 1, "wall", f"must be >= 1, got {self.wall}")
        require(self.kind != "crossslot" or (self.resolution >= 2 and self.arm_nodes >= 1),
                "resolution", "the crossslot needs resolution >= 2 and arm_nodes >= 1")

    def solid(self, shape):
        """Solid flags (nx, ny, nz) bool, or None for ``none``."""
        if self.kind == "duct":
            return duct_solid(shape, self.wall)
        if self.kind == "crossslot":
            return crossslot_solid(self.resolution, self.arm_nodes)
        return None


@dataclass(frozen=True)
class TransportCase:
    """A stand-alone transport case."""

    lattice: Lattice
    transport: Transport
    run: Run
    initial: Initial = field(default_factory=Initial)
    velocity: Velocity = field(default_factory=Velocity)
    membrane: Optional[Membrane] = None
    geometry: Geometry = field(default_factory=Geometry)

    def __post_init__(self):
        require(self.initial.kind != "inside_outside" or self.membrane is not None, "initial.kind",
                "inside_outside needs a [membrane]")
        require(self.velocity.kind != "uniform" or max(abs(v) for v in self.velocity.value) <= 0.25,
                "velocity.value", "|u| > 1/4 makes the D3Q7 equilibrium negative")
        shape = tuple(self.lattice.shape)
        m = self.membrane
        if m is not None and m.kind == "sphere":
            centre = [0.5 * (n - 1) for n in shape] if m.centre is None else list(m.centre)
            require(len(centre) == 3, "membrane.centre", f"needs 3 coordinates, got {centre}")
            for a, (c, n) in enumerate(zip(centre, shape)):
                require(c - m.radius >= 0 and c + m.radius <= n - 1, "membrane.radius",
                        f"a sphere of radius {m.radius:g} around {tuple(centre)} does not fit in "
                        f"the box: along {'xyz'[a]} it spans [{c - m.radius:g}, {c + m.radius:g}], "
                        f"the lattice [0, {n - 1}]")
                v = m.velocity[a]
                end = c + v * self.run.steps
                require(end - m.radius >= 0 and end + m.radius <= n - 1, "membrane.velocity",
                        f"the sphere moving at {v:g} along {'xyz'[a]} leaves the box within the "
                        f"{self.run.steps} steps (centre {end:g} at the end, radius "
                        f"{m.radius:g}, lattice [0, {n - 1}]); shorten run.steps")
        g = self.geometry
        if g.kind == "duct":
            require(2 * g.wall < min(shape[1], shape[2]), "geometry.wall",
                    f"{g.wall} solid layers on each side leave no fluid in {shape}")
        elif g.kind == "crossslot":
            want = (g.resolution + 2 * g.arm_nodes, g.resolution, g.resolution + 2 * g.arm_nodes)
            require(shape == want, "geometry.resolution",
                    f"a cross-slot of {g.resolution} across with {g.arm_nodes} arm nodes needs "
                    f"lattice.shape = {list(want)}, got {list(shape)}")


def load_transport_case(path) -> TransportCase:
    """Read and validate a transport case file (CaseError names the bad key)."""
    return load_case(path, TransportCase)
