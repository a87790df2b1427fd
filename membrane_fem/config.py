"""Case-file sections of the membrane solver: frozen dataclasses built through :mod:`runtime.caseio`.

A ``[membrane]`` table describes the membrane; its optional sub-tables switch physics on: no
``[membrane.bending]`` means no bending term, no ``[membrane.viscosity]`` no viscous branch, no
``[membrane.damage]`` no damage. Lattice units throughout.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from runtime.caseio import require

from .laws import LAWS
from .mesh import read_mesh

__all__ = ["MeshConfig", "BendingConfig", "ViscosityConfig", "DamageConfig", "MembraneConfig",
           "InflationScene", "KinematicsScene", "ViscousScene", "SceneConfig", "MembraneCase"]


@dataclass(frozen=True)
class MeshConfig:
    """The membrane mesh.

    Attributes
    ----------
    kind : str
        "octahedron" or "icosahedron" (subdivided, projected on a sphere of ``radius`` at ``center``),
        or "file" (any closed triangle surface meshio reads, ``file``; ``scale`` multiplies it and
        ``center`` places its node centroid).
    refinement : int
        Subdivisions r (octahedron: 8*4**r triangles, 4*4**r+2 nodes; r = 5 is the study's mesh).
    radius : float
        Sphere radius a (lattice units).
    center : tuple of 3 floats
        Sphere centre / file mesh centroid.
    file : str
        Mesh file for kind = "file".
    scale : float
        Scale factor for kind = "file".
    """

    kind: str = "octahedron"
    refinement: int = 5
    radius: float = 1.0
    center: tuple[float, ...] = (0.0, 0.0, 0.0)
    file: str = ""
    scale: float = 1.0

    def __post_init__(self):
        require(self.kind in ("octahedron", "icosahedron", "file"), "kind",
                f"{self.kind!r} is not one of octahedron, icosahedron, file")
        require(0 <= self.refinement <= 7, "refinement", f"must be in 0..7, got {self.refinement}")
        require(self.radius > 0.0, "radius", f"must be > 0, got {self.radius}")
        require(len(self.center) == 3, "center", "must have 3 values")
        require(self.kind != "file" or bool(self.file), "file", "required when kind = 'file'")
        require(self.scale > 0.0, "scale", f"must be > 0, got {self.scale}")


@dataclass(frozen=True)
class BendingConfig:
    """Helfrich bending, E_b = (k_c/2) int (2H)^2 dA (spontaneous curvature 0).

    Attributes
    ----------
    k_c : float
        Bending modulus (energy; the study uses 0.004 G_s a^2).
    """

    k_c: float = 0.0

    def __post_init__(self):
        require(self.k_c >= 0.0, "k_c", f"must be >= 0, got {self.k_c}")


@dataclass(frozen=True)
class ViscosityConfig:
    """Membrane viscosity (eqn (5)) through a Maxwell branch (see :mod:`membrane_fem.viscosity`).

    Attributes
    ----------
    mu_s : float
        Surface shear viscosity (mass/time in lattice units).
    mu_s_dil : float
        Surface dilatational viscosity mu_s'; negative means 3 mu_s (the study's choice).
    maxwell_time : float
        Relaxation time t_M of the Maxwell branch (time steps): the branch stiffness is
        G_1 = mu_s / t_M. Error O(t_M G_s / mu_s) against Kelvin-Voigt; needs t_M >= a few dt
        for the explicit coupled step to stay stable.
    """

    mu_s: float = 0.0
    mu_s_dil: float = -1.0
    maxwell_time: float = 10.0

    def __post_init__(self):
        require(self.mu_s >= 0.0, "mu_s", f"must be >= 0, got {self.mu_s}")
        require(self.maxwell_time > 0.0, "maxwell_time", f"must be > 0, got {self.maxwell_time}")

    @property
    def dilatational(self) -> float:
        return 3.0 * self.mu_s if self.mu_s_dil < 0.0 else self.mu_s_dil


@dataclass(frozen=True)
class DamageConfig:
    """Continuum damage (eqns (7)-(13)) and permeability P = k_p d.

    Attributes
    ----------
    Y_D : float
        Damage threshold (in units of G_s; the study: 0.02, its capsule validation 0.2).
    Y_C : float
        Hardening modulus (units of G_s; the study: 2).
    k_p : float
        Permeability of fully damaged membrane (P = k_p d), lattice units (length/time).
    on_full : str
        What a triangle at d = 1 does: "residual" (the run goes on, the triangle keeps the energy
        fraction ``residual``) or "stop" (the run stops with MembraneRuptureError).
    residual : float
        Residual energy fraction of a fully damaged triangle, 0 <= residual < 1 (factor
        max(1 - d, residual) in the forces).
    """

    Y_D: float = 0.02
    Y_C: float = 2.0
    k_p: float = 0.0
    on_full: str = "residual"
    residual: float = 0.0

    def __post_init__(self):
        require(self.Y_D >= 0.0, "Y_D", f"must be >= 0, got {self.Y_D}")
        require(self.Y_C > 0.0, "Y_C", f"must be > 0, got {self.Y_C}")
        require(self.k_p >= 0.0, "k_p", f"must be >= 0, got {self.k_p}")
        require(self.on_full in ("residual", "stop"), "on_full",
                f"{self.on_full!r} is not one of residual, stop")
        require(0.0 <= self.residual < 1.0, "residual", f"must be in [0, 1), got {self.residual}")


@dataclass(frozen=True)
class MembraneConfig:
    """The ``[membrane]`` table.

    Attributes
    ----------
    law : str
        Elastic law from the registry (:data:`membrane_fem.laws.LAWS`: "skalak", "neohookean").
    G_s : float
        Surface shear modulus (lattice units).
    C : float
        Skalak area-dilatation parameter (K_s = (1 + 2C) G_s); ignored by neo-Hookean.
    backend : str
        "numba" (fused kernels, the per-step path) or "skfem" (scikit-fem assembly).
    mesh : MeshConfig
    bending, viscosity, damage : optional sub-tables; absent = that physics is off.
    """

    law: str = "skalak"
    G_s: float = 1.0
    C: float = 1.0
    backend: str = "numba"
    mesh: MeshConfig = field(default_factory=MeshConfig)
    bending: Optional[BendingConfig] = None
    viscosity: Optional[ViscosityConfig] = None
    damage: Optional[DamageConfig] = None

    def __post_init__(self):
        require(self.law in LAWS, "law", f"{self.law!r} is not one of {', '.join(LAWS)}")
        require(self.G_s > 0.0, "G_s", f"must be > 0, got {self.G_s}")
        require(self.C >= 0.0, "C", f"must be >= 0, got {self.C}")
        require(self.backend in ("numba", "skfem"), "backend",
                f"{self.backend!r} is not one of numba, skfem")


@dataclass(frozen=True)
class InflationScene:
    """Quasi-static inflation by internal pressure (Newton on scikit-fem matrices, volume control).

    Attributes
    ----------
    stretches : tuple of floats
        Path of the mean stretch lambda = (V/V0)^(1/3), one equilibrium per value; a path that goes
        up, down and up again is a load-unload-reload cycle.
    tol : float
        Newton tolerance on the nodal force, relative to G_s times the mean triangle area / a.
    """

    stretches: tuple[float, ...] = (1.0, 1.05, 1.1, 1.2, 1.3, 1.5)
    tol: float = 1e-10

    def __post_init__(self):
        require(len(self.stretches) >= 1, "stretches", "needs at least one value")
        require(all(s > 0.2 for s in self.stretches), "stretches", "values must be > 0.2")
        require(self.tol > 0.0, "tol", f"must be > 0, got {self.tol}")


@dataclass(frozen=True)
class KinematicsScene:
    """Prescribed kinematics: the nodes follow the flow map x = c + exp(L t)(X - c) of a steady
    linear velocity field u = L (x - c).

    Attributes
    ----------
    flow : str
        "planar" (L = rate diag(-1, 0, 1)), "uniaxial" (rate diag(-1/2, -1/2, 1)),
        "shear" (u_x = rate z) or "rotation" (rigid rotation about y at angular speed rate).
    rate : float
        Strain rate / shear rate / angular speed (1/time step).
    steps : int
        Number of time steps.
    dt : float
        Time step.
    output_every : int
        Mesh frame every this many steps (0: first and last only).
    """

    flow: str = "planar"
    rate: float = 1e-3
    steps: int = 200
    dt: float = 1.0
    output_every: int = 20

    def __post_init__(self):
        require(self.flow in ("planar", "uniaxial", "shear", "rotation"), "flow",
                f"{self.flow!r} is not one of planar, uniaxial, shear, rotation")
        require(self.steps >= 1, "steps", f"must be >= 1, got {self.steps}")
        require(self.dt > 0.0, "dt", f"must be > 0, got {self.dt}")
        require(self.output_every >= 0, "output_every", "must be >= 0")


@dataclass(frozen=True)
class ViscousScene:
    """Creep or recovery of a viscous spherical membrane in its uniform-dilatation mode
    (massless, quasi-static: elastic + Maxwell-branch forces balance the pressure each step).

    Attributes
    ----------
    mode : str
        "creep" (pressure stepped from 0 to ``pressure`` at t = 0) or "recovery" (relaxed under
        ``pressure``, released at t = 0).
    pressure : float
        Pressure step (lattice units); keep the strain small to compare with linear Kelvin-Voigt.
    t_end : float
        Duration.
    dt : float
        Time step.
    output_every : int
        Mesh frame every this many steps (0: first and last only).
    """

    mode: str = "creep"
    pressure: float = 1e-3
    t_end: float = 50.0
    dt: float = 0.05
    output_every: int = 0

    def __post_init__(self):
        require(self.mode in ("creep", "recovery"), "mode", f"{self.mode!r} is not one of creep, recovery")
        require(self.t_end > 0.0 and self.dt > 0.0, "dt", "t_end and dt must be > 0")
        require(self.output_every >= 0, "output_every", "must be >= 0")


@dataclass(frozen=True)
class SceneConfig:
    """The ``[scene]`` table: ``kind`` picks one of the optional sub-tables (default values when
    the sub-table is absent).

    Attributes
    ----------
    kind : str
        "inflation", "kinematics" or "viscous".
    inflation, kinematics, viscous : optional scene parameters.
    """

    kind: str = "inflation"
    inflation: Optional[InflationScene] = None
    kinematics: Optional[KinematicsScene] = None
    viscous: Optional[ViscousScene] = None

    def __post_init__(self):
        require(self.kind in ("inflation", "kinematics", "viscous"), "kind",
                f"{self.kind!r} is not one of inflation, kinematics, viscous")

    def params(self):
        """The selected scene's parameters (defaults if its table is absent)."""
        got = getattr(self, self.kind)
        return got if got is not None else {"inflation": InflationScene, "kinematics": KinematicsScene,
                                            "viscous": ViscousScene}[self.kind]()


@dataclass(frozen=True)
class MembraneCase:
    """A standalone membrane case file: ``[membrane]`` and ``[scene]``.

    Attributes
    ----------
    membrane : MembraneConfig
    scene : SceneConfig
    """

    membrane: MembraneConfig = field(default_factory=MembraneConfig)
    scene: SceneConfig = field(default_factory=SceneConfig)

    def __post_init__(self):
        # what the scenes would refuse once running, refused here: before the output folder
        # is touched
        require(not (self.scene.kind == "inflation" and self.membrane.bending is not None
                     and self.membrane.bending.k_c > 0.0), "membrane.bending",
                "the inflation scene has no bending tangent; remove [membrane.bending] (a "
                "sphere's bending force vanishes anyway)")
        mc = self.membrane.mesh
        if mc.kind == "file":
            read_mesh(mc.file, "membrane.mesh.file", mc.scale, mc.center)
