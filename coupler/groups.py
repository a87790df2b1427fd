"""The reference study's cross-slot scene in its own dimensionless groups, and their conversion
to the lattice values of every participant (docs/paper_scene.md).

A coupled case whose ``[case]`` table has ``scene = "crossslot"`` is given in the groups of the
reference study (Lu, Yu & Sui, Soft Matter 20, 4057, 2024, section 2.4) and the resolution;
:func:`expand_case` turns it into the ``[flow]``, ``[membrane]`` and ``[transport]`` tables (lattice
units) and ``coupling.steps`` before they are validated (:func:`coupler.config.case_from_dict`).
The lattice has spacing ``dx = 1``, time step ``dt = 1`` and density ``rho = 1``.

Definitions (the study's where it gives them):

* ``Re = 2 rho U l / mu_out = U W / nu_out``, ``U`` the mean speed of each arm, ``W = 2l`` its
  width (``W = nodes_across`` with the walls half a spacing beyond the last node rows);
* ``Ca = mu_out U / G_s``; ``lambda_mu = mu_in / mu_out``; ``eta = mu_s / (mu_in a)``;
  ``a/l``; Skalak ``C`` (``K_s = (1 + 2C) G_s``); ``k_c / (G_s a^2)``; ``mu'_s / mu_s``;
  ``Y_D``, ``Y_C`` in units of ``G_s`` (as :class:`membrane_fem.config.DamageConfig` takes them);
* ``k'_p = k_p a / D`` (not defined by the study; chosen because ``P a / D`` is the parameter of
  the study's uptake series, eq. (25) as corrected, so ``k'_p d`` is the membrane's Biot number,
  and because a constant ``k'_p`` across the three regimes then means the same solute and
  membrane, ``k_p`` being a property of both and not of the flow);
* ``Pe = U a / D`` (not given by the study; with one solute ``D`` is fixed, so ``Pe`` scales with
  ``U``: the shipped cases use ``Pe = 2, 20, 28`` at ``U0, 10 U0, 14 U0``; refused above
  a cell Peclet number ``U/D`` of :data:`CELL_PECLET_MAX`);
* start: the cell centre lies ``start * l`` downstream of the inlet plane (the study: "the
  cross-section S_c, which is 2l away from the inlet S_i1"), ``offset * l`` off the axis along
  ``+z`` (the study: 0.02 l);
* time: ``t U / l`` with ``t = 0`` when a membrane node first reaches the plane ``x = -l``.

The lattice time step is fixed by exactly one of ``tau`` (relaxation time of the outer fluid) or
``mach`` (``u_max / c_s`` of the inlet profile, ``u_max = 2.09626 U``). Refused before anything is
written (:class:`~runtime.errors.CaseError`, one line naming the key): a relaxation time (outer or
inner) below :data:`TAU_LIMIT` of the collision model, ``Ma > 0.1``, a cell Reynolds number
``Re / W`` above :data:`flow_lbm.crossslot.MAX_CELL_RE`, a mean mesh edge outside
:data:`EDGE_RANGE` lattice spacings, a membrane beyond the explicit stability estimate
(:func:`membrane_stability`), a Maxwell time shorter than :data:`MAXWELL_MIN_STEPS` steps or too
stiff for that estimate, a cell that does not fit the arm or the cross-section, and a case
outside the measured stable region of the scene (:data:`MEASURED_BOUNDS`,
docs/validation/stability_map.md; warned where the map measured it merely inaccurate).
"""

from __future__ import annotations

import json
import math
import warnings
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path
from typing import Optional

import numpy as np

from flow_lbm.crossslot import MAX_CELL_RE, arm_layers, min_stable_resolution
from flow_lbm.ib import KERNELS, phi
from flow_lbm.units import CS, MACH_LIMIT, SQUARE_DUCT_PEAK_RATIO, AccuracyWarning, lattice_units
from membrane_fem.mesh import edges_of, octahedron_sphere
from runtime.caseio import build, require
from runtime.errors import CaseError
from runtime.output import read_diagnostics
from transport_lbm.membrane_bc import DEFAULT_REFILL, DEFAULT_SCHEME

__all__ = ["CrossSlotGroups", "TAU_LIMIT", "EDGE_RANGE", "STABILITY_LIMIT", "MAXWELL_MIN_STEPS",
           "MEASURED_BOUNDS", "measured_bounds", "weber_max",
           "MAXWELL_ACCURACY", "resolve", "expand_case", "groups_from_sections", "membrane_stability",
           "faxen_speed_ratio", "mean_edge", "describe", "time_origin", "is_groups_case"]

SCENE = "crossslot"
TAU_LIMIT = {"trt": 0.505, "bgk": 0.52}
"""Smallest relaxation time per collision model: TRT the project's accuracy/stability limit
(:data:`flow_lbm.units.TAU_MIN`); BGK the limit below which the project warns for TRT
(:data:`flow_lbm.units.TAU_WARN`), since BGK is TRT with ``Lambda = (tau - 1/2)^2`` and its odd
modes lose their damping as ``tau -> 1/2``."""
EDGE_RANGE = (0.5, 2.0)
"""Admissible mean mesh edge in lattice spacings: finer leaves membrane modes the kernel cannot
see (undamped by the fluid), coarser lets fluid leak between the nodes."""
STABILITY_LIMIT = 0.5
"""Largest admissible ratio of :func:`membrane_stability`. Measured onset (the shipped cases at
16 across, refinement 3, G_s and k_c scaled up, 400 coupled steps): Re 40 stable at 0.62 and
0.74, unstable at 0.88 (step 60), 1.05 (step 14), 1.25 (step 7); Re 0.4 stable at 0.66 and
0.93, unstable at 1.14 (step 11). The limit keeps a factor 1.8 in the ratio (3 in G_s) below
the lowest onset."""
MEASURED_BOUNDS = {"weber": 20.0, "weber_nodes": 16, "weber_exponent": 2.982,
                   "weber_nodes_max": 24, "weber_eta": 10.0, "lattice_G_s": 0.6068459215611192,
                   "tau_min": 0.51, "soft_ca": 0.5, "soft_tau": 2.0, "eta_max": 10.0,
                   "eta_nodes_max": 16, "tau_high": 1.0, "weber_accurate": 8.0,
                   "cell_re_accurate": 2.5, "t_end_coarse": 1.5, "coarse_nodes": 40,
                   "tau_solute_accurate": 0.505, "spiral_re": 43.0, "late_nodes": 80,
                   "t_end_late": 1.3, "bgk_nodes": 40, "t_end_bgk": 1.9}
"""The coupled scene's measured bounds (docs/validation/stability_map.md, fitted from
docs/validation/stability_map.json by docs/validation/stability_map.py): the Re 40 case
(lambda_mu = 5, damage on) at 12-24 across run to t U/l = 1.5.

Refused (:func:`measured_bounds`): the inertial capillary number ``We = Re Ca = 2 rho U^2 l /
G_s`` above ``weber (n / weber_nodes)^weber_exponent`` for ``n <= weber_nodes_max`` across and
``eta < weber_eta`` (the stretched membrane tangles or its node force passes the coupling's bound;
above ``weber_nodes_max`` nothing was measured and nothing is refused; the membrane viscosity
``eta >= weber_eta`` was measured stable beyond it); a lattice ``G_s`` above
``lattice_G_s`` (the node force of a stiff membrane passes the bound); a relaxation time (outer
or inner) below ``tau_min`` (the flow blows up in the spin-up, though the cell Reynolds number
is inside :data:`~flow_lbm.crossslot.MAX_CELL_RE`); ``Ca`` above ``soft_ca`` with ``tau_out``
above ``soft_tau`` (the soft membrane's node force passes the bound); ``eta`` above ``eta_max``
at up to ``eta_nodes_max`` across with the default Maxwell time (the node force passes the bound
within the first 40 steps; with some explicit Maxwell times it did not: a warning). Warned (AccuracyWarning):
``tau_out`` above ``tau_high`` (the membrane volume drifts by more than 2 %: the immersed
boundary leaks at large tau), ``We`` above ``weber_accurate`` at ``weber_nodes`` across and up to
``weber_nodes_max`` and ``eta < weber_eta`` (the same), the cell Reynolds number ``Re / W``
above ``cell_re_accurate`` (the same, near :data:`~flow_lbm.crossslot.MAX_CELL_RE`), ``t_end`` beyond ``t_end_coarse`` with damage below
``coarse_nodes`` across (the fully damaged cell loses volume or tangles late; refused at
``Re Ca >= weber_accurate``, where it tangled at 24 and 32 across), ``t_end`` beyond
``t_end_late`` with damage above ``spiral_re`` (the spiral regime, outside the map, whose points
keep the symmetric flow) below ``late_nodes`` across (the study's resolution) at ``eta <
weber_eta`` (the Re 80 cell of cases/paper/study/re80_eta.toml tangled at t U/l = 1.40 at 40
across and its node force passed the coupling's bound at 1.31 at 48 across; at eta = 10 it ran
to 4.5 at 40 across; nothing measured between 48 and 80 across), the solute's
relaxation time ``tau_g = 4 D + 1/2`` below ``tau_solute_accurate`` (the transport alone in the
scene's flow undershoots below zero by more than 1 % of the peak).

The BGK collision (``flow.collision = "bgk"``) with damage at ``Re Ca >= weber_accurate`` and
``eta < weber_eta`` beyond ``t_end_bgk``: refused up to ``bgk_nodes`` across, warned above (not
measured there). The Re 40, Ca 0.2 cell at 40 across stopped on the membrane force at t U/l =
1.93 with BGK where TRT ran to 3.8 (docs/validation/swapped_solvers.md)."""
CELL_PECLET_MAX = 3.75
"""Largest admissible cell Peclet number of the solute, ``U / D = Pe / a`` in lattice units. The
bulk D3Q7 hybrid scheme is linearly stable at these speeds for any ``D`` here
(:func:`transport_lbm.stability.spectral_radius` = 1), but the moving membrane's condition
(link flux and the first-order refill of the nodes that change side) is not: the Re 40 case at 40
across (a = 8, D3Q7 hybrid, link flux) blew up at ``U/D = 12.5`` (Pe 100: c = -14.6 next to the
membrane at step 900 of 2053) and ran to its end at 3.75 (Pe 30) and 1.25 (Pe 10). The limit is
the largest measured stable value; the bracket (3.75, 12.5) is not resolved further."""
TRANSPORT_GAIN_UD = 1.0
"""``U/D`` (lattice) from which the transport's default moving-membrane treatment (``link_flux``
with the ``linear`` refill) gives a warning: as the cell crosses the cross-slot it was measured
to gain solute inside that never crossed the membrane, uptake balance at the exit 1.087 at
``U/D`` = 1.25 (Re 40, eta 10, 80 across), 1.26 at 2.5 (40 across), 1.29 at 3.1 (32 across,
and exponential growth down the outlet arm after the exit); the Re 0.4 cell (``U/D`` 0.25 at 40
across) within 1 % (docs/transport_membrane_bc.md, "Moving membrane over long distances")."""
MAXWELL_MIN_STEPS = 2.0
"""Shortest Maxwell time in lattice steps (:mod:`membrane_fem.viscosity`: t_M >= a few dt)."""
MAXWELL_ACCURACY = 0.1
"""Largest ``t_M U / l`` without an accuracy warning (the branch's error is O(omega t_M) at the
deformation rate omega ~ U / l)."""
_DUCT_FAXEN = 6.0 * 0.562308 / 4.0  # 6 * U l^2 mu / (G l^4): see faxen_speed_ratio


#: Default ``transport.window`` of a case given in groups (cell radii beyond the membrane).
WINDOW = 1.5
#: Default ``flow.storage`` of a case given in groups.
FLOW_STORAGE = "sparse"
#: Default relaxation after the half-resolution spin-up (``l / U``): 1.5 leaves the Re 40 flow
#: at 40 across within 0.2 % (RMS) of the 10 l/U spin-up from rest, closer than that spin-up's
#: own change from 10 to 12 l/U (docs/validation/spinup_prolongation.md).
SPINUP_RELAX = 1.5


def is_groups_case(data: dict) -> bool:
    """Whether a parsed case file is given in the groups (``[case] scene = "crossslot"``)."""
    table = data.get("case")
    return isinstance(table, dict) and table.get("scene") == SCENE


@dataclass(frozen=True)
class CrossSlotGroups:
    """The ``[case]`` table of the cross-slot scene in the study's groups.

    Attributes
    ----------
    scene : str
        ``"crossslot"`` (marks a case given in groups).
    description : str
        Free text.
    re : float
        ``Re = 2 rho U l / mu_out`` (> 0).
    lambda_mu : float
        ``mu_in / mu_out`` (> 0).
    pe : float
        ``Pe = U a / D`` of the solute (> 0).
    ca : float
        ``Ca = mu_out U / G_s`` (> 0).
    eta : float
        ``mu_s / (mu_in a)`` (>= 0; 0: hyperelastic, no ``[membrane.viscosity]``).
    a_over_l : float
        Cell radius over the half width, in (0, 1).
    C : float
        Skalak area parameter, ``K_s = (1 + 2C) G_s`` (>= 0).
    kc : float
        ``k_c / (G_s a^2)`` (>= 0; 0: no bending).
    mu_dil_ratio : float
        ``mu'_s / mu_s`` (>= 0).
    damage : bool
        Membrane damage on (``Y_D``, ``Y_C``, ``kp``) or off (the study's reference curves).
    Y_D, Y_C : float
        Damage threshold and hardening modulus in units of ``G_s``.
    kp : float
        ``k'_p = k_p a / D`` (>= 0).
    start : float
        Distance of the cell centre from the inlet plane, in ``l``.
    offset : float
        Off-axis distance of the cell centre along ``+z``, in ``l``.
    t_end : float
        Run until ``t U / l = t_end`` (t = 0: a membrane node reaches ``x = -l``), > 0.
    spinup : float
        Flow-only time before the cell is released, in ``l / U`` (>= 0).
    spinup_relax : float, optional
        Grid sequencing of the spin-up (``flow.spinup_coarse``, :mod:`flow_lbm.prolong`): the
        ``spinup`` runs on the lattice with half the nodes across, then the flow relaxes for
        ``spinup_relax`` (in ``l / U``) on this one. Default (None): :data:`SPINUP_RELAX` when
        ``nodes_across`` is even and at least 32, else 0; 0: the whole spin-up here, from rest.
    nodes_across : int
        Lattice nodes across ``2l`` (the study: 80; sweeps: 40), >= 4.
    tau : float, optional
        Relaxation time of the outer fluid (fixes the time step); give this or ``mach``.
    mach : float, optional
        ``u_max / c_s`` of the inlet profile (fixes the time step); give this or ``tau``.
    arm_length : float
        Length of each arm beyond the central square, in ``l`` (> 0).
    refinement : int
        Octahedron subdivisions of the membrane mesh (``4 * 4**r + 2`` nodes); -1: the one whose
        mean edge is closest to the lattice spacing.
    maxwell_time : float
        Maxwell time of the membrane viscosity in ``l / U`` (>= 0); 0: twice the shortest the
        membrane stability estimate admits (and at least :data:`MAXWELL_MIN_STEPS` steps).
    """

    re: float
    lambda_mu: float
    pe: float
    scene: str = SCENE
    description: str = ""
    ca: float = 0.2
    eta: float = 0.0
    a_over_l: float = 0.4
    C: float = 1.0
    kc: float = 0.004
    mu_dil_ratio: float = 3.0
    damage: bool = True
    Y_D: float = 0.02
    Y_C: float = 2.0
    kp: float = 0.17
    start: float = 2.0
    offset: float = 0.02
    t_end: float = 2.0
    spinup: float = 10.0
    spinup_relax: Optional[float] = None
    nodes_across: int = 80
    tau: Optional[float] = None
    mach: Optional[float] = None
    arm_length: float = 4.0
    refinement: int = -1
    maxwell_time: float = 0.0

    def __post_init__(self):
        require(self.scene == SCENE, "scene", f"{self.scene!r}: only {SCENE!r} is given in groups")
        for name in ("re", "lambda_mu", "pe", "ca", "Y_C", "t_end", "arm_length", "start"):
            require(getattr(self, name) > 0.0, name, f"must be > 0, got {getattr(self, name)}")
        for name in ("eta", "C", "kc", "mu_dil_ratio", "Y_D", "kp", "spinup", "maxwell_time"):
            require(getattr(self, name) >= 0.0, name, f"must be >= 0, got {getattr(self, name)}")
        require(0.0 < self.a_over_l < 1.0, "a_over_l", f"must lie in (0, 1), got {self.a_over_l}")
        require(abs(self.offset) < 1.0, "offset", f"must lie in (-1, 1), got {self.offset}")
        require(self.nodes_across >= 4, "nodes_across", f"must be >= 4, got {self.nodes_across}")
        require(self.spinup_relax is None or self.spinup_relax >= 0.0, "spinup_relax",
                f"must be >= 0 (0: from rest), got {self.spinup_relax}")
        require((self.tau is None) != (self.mach is None), "tau",
                "give exactly one of tau (outer relaxation time) and mach (u_max/c_s): it fixes "
                "the lattice time step")
        require(self.tau is None or self.tau > 0.5, "tau", f"must be > 0.5, got {self.tau}")
        require(self.mach is None or self.mach > 0.0, "mach", f"must be > 0, got {self.mach}")
        require(-1 <= self.refinement <= 7, "refinement",
                f"must be in -1..7 (-1: automatic), got {self.refinement}")

    @property
    def time_key(self) -> str:
        """The key that fixes the lattice time step (``case.tau`` or ``case.mach``)."""
        return "case.tau" if self.tau is not None else "case.mach"


def faxen_speed_ratio(a_over_l: float) -> float:
    """Speed of a free sphere on the axis of the square duct over the mean speed ``U``.

    Faxen's first law ``u_s = u(0) + (a^2/6) lap u(0)`` with the duct's ``u(0) = 2.09626 U`` and
    ``lap u = -G / mu = -U / (0.140577 l^2)`` (``U = 0.140577 G l^2 / mu``, the series solution,
    :func:`flow_lbm.units.duct_body_force`): ``u_s / U = 2.09626 - (a/l)^2 / 0.843462``. Wall
    hindrance and deformation are neglected (both slow the cell a little more).
    """
    return SQUARE_DUCT_PEAK_RATIO - a_over_l ** 2 / _DUCT_FAXEN


@lru_cache(maxsize=None)
def _unit_edge(refinement: int) -> float:
    """Mean edge of the octahedron sphere mesh of radius 1
    (:func:`membrane_fem.mesh.octahedron_sphere`)."""
    x, t = octahedron_sphere(refinement)
    e = edges_of(t)
    return float(np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1).mean())


def mean_edge(radius: float, refinement: int) -> float:
    """Mean edge length of the octahedron sphere mesh of ``radius`` at ``refinement``."""
    return radius * _unit_edge(refinement)


def _auto_refinement(radius: float) -> int:
    """Refinement whose mean edge is closest (in ratio) to the lattice spacing.

    The mean edge at unit radius is ``c_r / 2^r`` with ``c_r`` from 1.414 (r = 0) to 1.936
    (r -> oo); ``c_4`` stands for r >= 4 (within 0.2 %), so no mesh above r = 4 is built here.
    """
    def approx(r):
        return radius * (_unit_edge(r) if r <= 4 else _unit_edge(4) * 2.0 ** (4 - r))

    return min(range(8), key=lambda r: abs(math.log(approx(r))))


@lru_cache(maxsize=None)
def _kernel_transfer(kernel: str, points: int = 256):
    """Wavenumbers ``k`` in (0, pi] and the kernel's factors there (:func:`membrane_stability`).

    ``T(k) = Phi(k) P(k)``: spreading a sheet mode ``e^{ikx}`` onto the lattice multiplies it by
    the kernel's Fourier transform ``Phi(k) = int phi(r) cos(kr) dr``, interpolating it back by
    ``P(k)``, the mean over point positions ``X`` of ``sum_j phi(X - j) cos(k (j - X))``;
    ``N(k)``, the mean over sheet positions of ``sum_jj' phi_j phi_j' exp(-k |j - j'|)`` (the
    smoothing of the sheet's Stokes response across it); ``m = sum_j phi_j^2`` (3/8 for
    peskin4), the inverse of the fluid mass per area that one step's force accelerates.
    """
    w = KERNELS[kernel].width
    k = np.linspace(math.pi / points, math.pi, points)
    r = np.linspace(-0.5 * w, 0.5 * w, 801)
    big_phi = np.trapezoid(phi(kernel, r)[None, :] * np.cos(k[:, None] * r[None, :]), r, axis=1)
    xs = (np.arange(32) + 0.5) / 32
    j = np.arange(-w, w + 1, dtype=float)
    d = j[None, :] - xs[:, None]                                 # (positions, nodes)
    wts = phi(kernel, -d.ravel()).reshape(d.shape)
    p = (wts[None] * np.cos(k[:, None, None] * d[None])).sum(axis=2).mean(axis=1)
    e = np.exp(-k[:, None, None] * np.abs(j[:, None] - j[None, :])[None])
    n = np.einsum("pi,kij,pj->kp", wts, e, wts).mean(axis=1)
    m = float((wts ** 2).sum(axis=1).mean())
    return k, big_phi * p, n, m


def membrane_stability(*, G_s, C, k_c, mu_in, mu_out, edge, G_1=0.0, K_1=0.0, rho=1.0, dt=1.0,
                       kernel="peskin4"):
    """Explicit-step stability estimate of the immersed membrane (docs/paper_scene.md).

    A membrane mode of wavenumber ``k`` (``0 < k <= pi / h``, ``h = max(edge, dx)``) has the
    restoring stiffness per area ``S(k) = max((K_s + G_s + K_1 + G_1) k^2, k_c k^4)``: in-plane
    longitudinal modes (2-D modulus ``K + G`` of the linearised Skalak law, ``K_s = (1 + 2C)
    G_s``, plus the Maxwell branch's ``K_1 = mu'_s / t_M``, ``G_1 = mu_s / t_M``) and bending
    (Helfrich, zero spontaneous curvature). The membrane moves with the interpolated fluid
    velocity (``x += dt u``), so one step displaces the mode by ``-S T(k) R x`` with ``T`` the
    kernel's spread-and-interpolate factor and ``R`` the fluid's response over one step, which
    is bounded by both of

    * inertial: a force per area accelerates at most the fluid within the kernel, mass
      ``rho / m`` per area (``m = sum_j phi_j^2``), so ``R <= m dt^2 / (2 rho)``;
    * viscous (Stokes): the steady response of a sheet between two fluids, ``f / (2k (mu_in +
      mu_out))``, smoothed across the sheet by ``N(k)``, so ``R <= N dt / (2k (mu_in + mu_out))``
      (the unsteady response rises monotonically to the steady one).

    Explicit Euler is stable while ``S T R <= 2``: the mode is unstable only when both
    ``omega dt / 2 = sqrt(S T m / rho) dt / 2`` and ``sigma dt / 2 = S T N dt / (4k (mu_in +
    mu_out))`` exceed 1. The kernel factors come from :func:`_kernel_transfer`.

    Returns
    -------
    dict
        ``ratio``: ``max_k min(omega dt / 2, sigma dt / 2)`` (unstable above about 0.8;
        :func:`resolve` admits :data:`STABILITY_LIMIT`), ``inertial`` and
        ``viscous`` at that ``k``, ``k``, ``stiffness`` ``S(k)`` and ``bending_bound`` (whether
        bending gives ``S`` there).
    """
    k, T, N, m = _kernel_transfer(kernel)
    h = max(edge, 1.0)
    sel = k <= math.pi / h + 1e-12
    k, T, N = k[sel], T[sel], N[sel]
    K_s = (1.0 + 2.0 * C) * G_s
    s_plane = (K_s + G_s + K_1 + G_1) * k * k
    s_bend = k_c * k ** 4
    S = np.maximum(s_plane, s_bend)
    inertial = 0.5 * np.sqrt(np.maximum(S * T, 0.0) * m / rho) * dt
    viscous = S * T * N * dt / (4.0 * k * (mu_in + mu_out))
    ratio = np.minimum(inertial, viscous)
    i = int(np.argmax(ratio))
    return {"ratio": float(ratio[i]), "inertial": float(inertial[i]),
            "viscous": float(viscous[i]), "k": float(k[i]), "stiffness": float(S[i]),
            "bending_bound": bool(s_bend[i] > s_plane[i])}


def weber_max(nodes_across: int, bounds: dict | None = None) -> float:
    """Largest measured-stable ``Re Ca`` at ``nodes_across`` (:data:`MEASURED_BOUNDS`): the
    power law through the largest stable points at 16 and 24 across; ``inf`` above the
    measured resolutions."""
    b = MEASURED_BOUNDS if bounds is None else bounds
    if nodes_across > b["weber_nodes_max"]:
        return math.inf
    return b["weber"] * (nodes_across / b["weber_nodes"]) ** b["weber_exponent"]


def measured_bounds(g: "CrossSlotGroups", *, tau: float, u: float, G_s: float,
                    tkey: str, collision: str = "trt") -> list[str]:
    """Refuse a case outside the measured stable region of the coupled scene; return the
    accuracy warnings of one inside it but outside the measured accurate region
    (:data:`MEASURED_BOUNDS`, docs/validation/stability_map.md).

    Raises
    ------
    CaseError
        ``case.nodes_across`` (``Re Ca`` above :func:`weber_max`); ``case.t_end`` (beyond
        ``t_end_coarse`` with damage below ``coarse_nodes`` across at ``Re Ca >=
        weber_accurate``: the damaged cell tangles late); ``tkey`` (``case.mach`` or
        ``case.tau``: the lattice ``G_s`` above the measured bound, a relaxation time below
        ``tau_min``, a soft membrane at a large ``tau_out``); ``case.eta`` (above ``eta_max``
        with the default Maxwell time); ``flow.collision`` (BGK with late damage up to
        ``bgk_nodes`` across).
    """
    b = MEASURED_BOUNDS
    if b is None:
        return []
    n = g.nodes_across
    we = g.re * g.ca
    cap = weber_max(n) if g.eta < b["weber_eta"] else math.inf
    page = "docs/validation/stability_map.md"
    if we > cap * (1 + 1e-12):
        need = b["weber_nodes"] * (we / b["weber"]) ** (1.0 / b["weber_exponent"])
        need = min(int(math.ceil(need - 1e-9)), b["weber_nodes_max"] + 1)
        raise CaseError(
            f"case.nodes_across: {n} across is below the measured stable bound for the inertial "
            f"capillary number Re Ca = {we:.4g}: at most {cap:.4g} = {b['weber']:g} (n/"
            f"{b['weber_nodes']})^{b['weber_exponent']:g} there (the stretched membrane tangles "
            f"or its node force passes the coupling's bound; {page}); use nodes_across >= {need} "
            f"or ca <= {cap / g.re:.4g} (or eta >= {b['weber_eta']:g})")
    if G_s > b["lattice_G_s"] * (1 + 1e-12):
        raise CaseError(
            f"{tkey}: the membrane's lattice modulus G_s = {G_s:.4g} is above the measured "
            f"stable bound {b['lattice_G_s']:g} (Re = {g.re:g}, Ca = {g.ca:g}, {n} across: the "
            f"node force passes the coupling's bound; {page}); G_s = mu_out U / Ca falls as U^2 "
            "at fixed groups: lower mach (or tau)")
    tau_in = 0.5 + g.lambda_mu * (tau - 0.5)
    if min(tau, tau_in) < b["tau_min"]:
        raise CaseError(
            f"{tkey}: the relaxation time {min(tau, tau_in):.5f} is below the measured stable "
            f"bound {b['tau_min']:g} of the coupled cross-slot (tau 0.505 blew up in the spin-up "
            f"at Re 40, 16 across; {page}); raise "
            + ("tau" if g.tau is not None else "mach") + " or nodes_across")
    if g.ca > b["soft_ca"] and tau > b["soft_tau"]:
        raise CaseError(
            f"{tkey}: Ca = {g.ca:g} > {b['soft_ca']:g} with tau_out = {tau:.4g} > "
            f"{b['soft_tau']:g} is outside the measured stable region (the soft membrane's node "
            f"force passed the coupling's bound at tau_out 3.8, Re 0.4, Ca 1; {page}); lower "
            + ("tau" if g.tau is not None else "mach") + f" to tau_out <= {b['soft_tau']:g}")
    out = []
    if g.eta > b["eta_max"] and n <= b["eta_nodes_max"]:
        msg = (f"case.eta: {g.eta:g} at {n} across is above the measured stable {b['eta_max']:g} "
               "with the default Maxwell time (the node force passed the coupling's bound in the "
               f"first 40 steps at eta 20 and 40, Re 40, 16 across; {page})")
        if g.maxwell_time == 0.0:
            raise CaseError(msg + f"; use eta <= {b['eta_max']:g}, or an explicit maxwell_time")
        out.append(msg + "; with this maxwell_time the run may hold (eta 40 at t_M of 3.5 and "
                   "7 steps did, at 1.8 and 14 steps it did not)")
    if tau > b["tau_high"]:
        out.append(f"{tkey}: tau_out = {tau:.4g} > {b['tau_high']:g}, where the membrane volume "
                   f"was measured to drift by more than 2 % ({page}: the immersed boundary leaks "
                   "at large tau); a lower mach (or tau) lowers it")
    if n <= b["weber_nodes_max"] and we > b["weber_accurate"] and g.eta < b["weber_eta"]:
        out.append(f"case.ca: Re Ca = {we:.4g} at {n} across is above the measured accurate "
                   f"bound {b['weber_accurate']:g} (16 and 24 across): the stretched membrane's "
                   f"volume drifts by more than 2 % ({page}); more nodes_across")
    if g.re / n > b["cell_re_accurate"] * (1 + 1e-12):
        out.append(f"case.nodes_across: the cell Reynolds number Re/W = {g.re / n:.3g} at {n} "
                   f"across is above the measured accurate {b['cell_re_accurate']:g}: the "
                   f"membrane volume drifted by more than 2 % at 4.19 ({page}); nodes_across >= "
                   f"{int(math.ceil(g.re / b['cell_re_accurate'] - 1e-9))}")
    tau_g = 4.0 * (u * g.a_over_l * 0.5 * n / g.pe) + 0.5
    if tau_g < b["tau_solute_accurate"]:
        out.append(f"case.pe: the solute's tau_g = {tau_g:.5f} is below "
                   f"{b['tau_solute_accurate']:g}, where the transport alone in the scene's flow "
                   f"undershoots below zero by more than 1 % of the peak ({page}); a lower pe")
    if g.damage and n < b["coarse_nodes"] and g.t_end > b["t_end_coarse"]:
        msg = (f"case.t_end: {g.t_end:g} beyond t U/l = {b['t_end_coarse']:g} with damage at "
               f"{n} across (< {b['coarse_nodes']}): the fully damaged cell was measured to "
               f"lose volume (11 % at 16 across) or tangle (the membrane force at Re Ca = 8: "
               f"24 across at t U/l = 1.9, 32 across at 2.1; {page})")
        if we >= b["weber_accurate"] * (1 - 1e-12) and g.eta < b["weber_eta"]:
            raise CaseError(msg + f"; use nodes_across >= {b['coarse_nodes']} or t_end <= "
                            f"{b['t_end_coarse']:g}")
        out.append(msg)
    if (collision == "bgk" and g.damage and we >= b["weber_accurate"] * (1 - 1e-12)
            and g.eta < b["weber_eta"] and g.t_end > b["t_end_bgk"]):
        msg = (f"flow.collision: 'bgk' with damage at Re Ca = {we:.4g} (>= "
               f"{b['weber_accurate']:g}) and case.t_end = {g.t_end:g} beyond t U/l = "
               f"{b['t_end_bgk']:g}: the Re 40, Ca 0.2 cell stopped on the membrane force at t U/l "
               f"= 1.93 at 40 across with BGK, where TRT ran to 3.8 "
               "(docs/validation/swapped_solvers.md, stability_map.md)")
        if n <= b["bgk_nodes"]:
            raise CaseError(msg + f"; use flow.collision = 'trt' or t_end <= {b['t_end_bgk']:g}")
        out.append(msg + f"; not measured above {b['bgk_nodes']} across")
    if (g.damage and n < b["late_nodes"] and g.t_end > b["t_end_late"] and g.eta < b["weber_eta"]
            and g.re > b["spiral_re"]):
        out.append(
            f"case.t_end: {g.t_end:g} beyond t U/l = {b['t_end_late']:g} with damage at Re = "
            f"{g.re:g} > {b['spiral_re']:g} (the spiral regime once flow.perturbation seeds it) "
            f"and {n} across (< {b['late_nodes']}): outside the measured map; there the damaged "
            f"cell's mesh tangled at t U/l = 1.40 (Re 80, Ca 0.2, eta 0, 40 across; {page}) and its "
            f"node force passed the coupling's bound at 1.31 at 48 across, where eta = 10 ran to "
            f"4.5 (40 across); eta >= {b['weber_eta']:g}, or nodes_across >= {b['late_nodes']} "
            "(the study's; not measured)")
    return out


def _shortest_maxwell_time(common: dict, mu_s: float, mu_s_dil: float) -> float:
    """Smallest Maxwell time (steps) with the :func:`membrane_stability` ratio at most
    :data:`STABILITY_LIMIT` (bisection in ``log t_M``; the ratio falls as ``t_M`` grows)."""
    def ratio(t):
        return membrane_stability(**common, G_1=mu_s / t, K_1=mu_s_dil / t)["ratio"]

    lo, hi = 1e-6, 1e12
    if ratio(hi) > STABILITY_LIMIT:
        return math.inf
    if ratio(lo) <= STABILITY_LIMIT:
        return lo
    for _ in range(60):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if ratio(mid) > STABILITY_LIMIT else (lo, mid)
    return hi


def resolve(g: CrossSlotGroups, collision: str = "trt", kernel: str = "peskin4") -> dict:
    """Every lattice value of the scene from the groups (module docstring).

    Parameters
    ----------
    g : CrossSlotGroups
    collision : str
        The flow's collision model (``flow.collision``), for the relaxation-time limit.
    kernel : str
        The immersed-boundary kernel (``flow.kernel``), for the cell's clearance of the inlet.

    Returns
    -------
    dict
        ``{"groups": ..., "lattice": ..., "checks": ...}`` (JSON-able; written to
        ``case.resolved.json`` under ``case``).

    Raises
    ------
    CaseError
        The refusals of the module docstring, naming the key.
    """
    tkey = g.time_key
    n = g.nodes_across
    W = float(n)  # n - 1 + 2 * wall_offset, wall_offset = 1/2
    l = 0.5 * W
    if g.tau is not None:
        nu = (g.tau - 0.5) / 3.0
        u = g.re * nu / W
    else:
        u = g.mach * CS / SQUARE_DUCT_PEAK_RATIO
        nu = u * W / g.re
    mach = SQUARE_DUCT_PEAK_RATIO * u / CS
    require(mach <= MACH_LIMIT * (1 + 1e-12), tkey,
            f"Mach number u_max/c_s = {mach:.4g} exceeds {MACH_LIMIT:g} (Re = {g.re:g}, "
            f"{n} across, U = {u:.4g}); "
            + ("lower tau" if g.tau is not None else f"lower mach to <= {MACH_LIMIT:g}"))
    tau = 0.5 + 3.0 * nu
    tau_in = 0.5 + g.lambda_mu * (tau - 0.5)
    lim = TAU_LIMIT.get(collision)
    if lim is None:
        raise CaseError(f"flow.collision: {collision!r} is not one of {', '.join(TAU_LIMIT)}")
    low = min(tau, tau_in)
    if low < lim:
        which = "outer" if tau <= tau_in else f"inner (lambda_mu = {g.lambda_mu:g})"
        need = 0.5 + (lim - 0.5) / min(1.0, g.lambda_mu)
        fix = (f"raise tau to >= {need:.4g}" if g.tau is not None
               else f"raise mach (needs tau_out >= {need:.4g}) or nodes_across")
        raise CaseError(f"{tkey}: {which} relaxation time {low:.5f} is below {lim} for the "
                        f"{collision} collision (Re = {g.re:g}, {n} across, U = {u:.4g}); {fix}")
    require(g.re / W <= MAX_CELL_RE * (1 + 1e-12), "case.nodes_across",
            f"{n} across is too coarse for Re = {g.re:g}: the cell Reynolds number U/nu = Re/W = "
            f"{g.re / W:.3g} exceeds {MAX_CELL_RE}, where the cross-slot is known to blow up; "
            f"use nodes_across >= {min_stable_resolution(g.re)}")
    with warnings.catch_warnings():  # the limits above are this scene's; no duplicate warning
        warnings.simplefilter("ignore")
        lat = lattice_units(n, re=g.re, u_mean=u, keys={"re": "case.re", "tau": tkey,
                                                        "u_mean": tkey,
                                                        "resolution": "case.nodes_across"})
    mu_out = nu  # rho = 1
    mu_in = g.lambda_mu * mu_out
    a = g.a_over_l * l
    G_s = mu_out * u / g.ca
    k_c = g.kc * G_s * a * a
    mu_s = g.eta * mu_in * a
    mu_s_dil = g.mu_dil_ratio * mu_s
    D = u * a / g.pe
    k_p = g.kp * D / a
    steps_per_t = l / u  # lattice steps per unit of t U / l

    # the membrane mesh
    if g.refinement >= 0:
        r, rkey = g.refinement, "case.refinement"
    else:
        r, rkey = _auto_refinement(a), "case.nodes_across"
    edge = mean_edge(a, r)
    lo, hi = EDGE_RANGE
    require(lo <= edge <= hi, rkey,
            f"the mesh's mean edge {edge:.3g} (refinement {r}, a = {a:.4g}) is outside "
            f"[{lo:g}, {hi:g}] lattice spacings; "
            + (f"use refinement {_auto_refinement(a)}" if g.refinement >= 0 else "change a/l"))

    # the membrane's explicit stability, elastic part first (its knob is the time step)
    half = 0.5 * KERNELS[kernel].width if kernel in KERNELS else 2.0
    common = dict(G_s=G_s, C=g.C, k_c=k_c, mu_in=mu_in, mu_out=mu_out, edge=edge,
                  kernel=kernel if kernel in KERNELS else "peskin4")
    el = membrane_stability(**common)
    if el["ratio"] > STABILITY_LIMIT:
        what = "bending" if el["bending_bound"] else "in-plane"
        raise CaseError(
            f"{tkey}: the membrane is beyond its explicit stability estimate ({what} mode k = "
            f"{el['k']:.3g}: inertial omega dt/2 = {el['inertial']:.3g} and viscous sigma dt/2 = "
            f"{el['viscous']:.3g}, the smaller must be <= {STABILITY_LIMIT:g}; G_s = {G_s:.4g}, "
            f"k_c = {k_c:.4g}); a smaller time step (lower tau or mach) or more nodes_across "
            "lowers them")
    for msg in measured_bounds(g, tau=tau, u=u, G_s=G_s, tkey=tkey, collision=collision):
        warnings.warn(msg, AccuracyWarning, stacklevel=3)
    t_m = 0.0
    visc = None
    if g.eta > 0.0:
        t_min = _shortest_maxwell_time(common, mu_s, mu_s_dil)
        if g.maxwell_time > 0.0:
            t_m = g.maxwell_time * steps_per_t
        else:
            t_m = max(2.0 * t_min, MAXWELL_MIN_STEPS)
        require(t_m >= MAXWELL_MIN_STEPS, "case.maxwell_time",
                f"t_M = {t_m:.3g} steps is shorter than {MAXWELL_MIN_STEPS:g} steps, too short "
                f"for the explicit update (raise maxwell_time to >= "
                f"{MAXWELL_MIN_STEPS / steps_per_t:.3g})")
        visc = membrane_stability(**common, G_1=mu_s / t_m, K_1=mu_s_dil / t_m)
        require(visc["ratio"] <= STABILITY_LIMIT, "case.maxwell_time",
                f"t_M = {t_m:.4g} steps makes the Maxwell branch (G_1 = {mu_s / t_m:.3g}, K_1 = "
                f"{mu_s_dil / t_m:.3g}) too stiff for the explicit step (inertial "
                f"{visc['inertial']:.3g}, viscous {visc['viscous']:.3g}: the smaller must be <= "
                f"{STABILITY_LIMIT:g}); use "
                f"maxwell_time >= {t_min / steps_per_t:.4g} (or 0: automatic)")
        if t_m / steps_per_t > MAXWELL_ACCURACY:
            # at fixed groups t_M U/l falls with U: a lower mach (or tau) shortens it
            warnings.warn(
                f"case.maxwell_time: t_M U/l = {t_m / steps_per_t:.3g} > {MAXWELL_ACCURACY:g}: "
                "the Maxwell branch relaxes slowly against the flow time l/U, so the membrane "
                "viscosity acts partly as an extra elastic spring; a lower mach (or tau) "
                "shortens it", AccuracyWarning, stacklevel=3)

    # the geometry: arms of m layers beyond the central n x n square (FlowParticipant's formula)
    m = arm_layers(n, g.arm_length)
    nx = nz = n + 2 * m
    cx, cy, cz = g.start * l, 0.5 * (n - 1), 0.5 * (nz - 1) + g.offset * l
    x_minus_l = 0.5 * (nx - 1) - l  # node coordinate of the plane x = -l
    require(a + abs(g.offset) * l + 1.0 <= l, "case.a_over_l",
            f"the cell (a = {a:.4g}, offset {g.offset * l:.3g}) does not fit the {W:g}-wide arm "
            "with a lattice spacing to spare")
    require(cx - a - half >= 1.0, "case.start",
            f"the cell's trailing edge and its {kernel} support ({half:g}) reach the inlet layer "
            f"(centre {cx:.4g} lattice units from it, a = {a:.4g}); start >= "
            f"{(a + half + 1.0) / l:.3g}")
    need = (cx + a + 1.5) / l  # leading edge at least one spacing before x = -l
    require(cx + a + 1.0 <= x_minus_l, "case.arm_length",
            f"the cell does not fit the arm: its leading edge at {cx + a:.4g} lies beyond "
            f"x = -l at {x_minus_l:.4g} (arm of {m} layers); arm_length >= {need:.3g}")

    # the solute: the moving membrane's transport condition (CELL_PECLET_MAX)
    require(u / D <= CELL_PECLET_MAX, "case.pe",
            f"the solute's cell Peclet number U/D = Pe/a = {u / D:.3g} is above "
            f"{CELL_PECLET_MAX:g}, where the moving membrane's transport condition is unstable "
            f"(blew up at 12.5); use pe <= {CELL_PECLET_MAX * a:.3g} at this resolution, or more "
            "nodes_across (U/D halves when they double)")

    # time: t = 0 when the leading edge reaches x = -l, at the Faxen speed of the cell
    ratio = faxen_speed_ratio(g.a_over_l)
    distance = x_minus_l - (cx + a)
    t0_step = int(round(distance / (ratio * u)))
    steps = t0_step + int(math.ceil(g.t_end * steps_per_t))
    spinup_steps = int(round(g.spinup * steps_per_t))
    n = g.nodes_across
    # FlowSection's own condition for flow.spinup_coarse (halfway walls: wall_offset 0.5)
    halves = (n % 2 == 0 and n >= 16
              and arm_layers(n, g.arm_length) == 2 * arm_layers(n // 2, g.arm_length))
    relax = g.spinup_relax
    if relax is None:
        relax = SPINUP_RELAX if halves and n >= 32 else 0.0
    require(relax == 0.0 or halves, "case.spinup_relax",
            f"the spin-up on the half-resolution lattice needs an even nodes_across >= 16 whose "
            f"arms halve (nodes_across = {n}, arm_length = {g.arm_length:g}); set 0")
    spinup_coarse = int(round(relax * steps_per_t)) if spinup_steps and relax else 0
    t0_latest = int(math.ceil(distance / u))  # the cell cannot be slower than U on the axis
    groups = asdict(g)
    groups["refinement"] = r
    groups["maxwell_time"] = t_m / steps_per_t
    groups["tau"], groups["mach"] = tau, mach
    lattice = {
        "nodes_across": n, "width": W, "l": l, "shape": [nx, n, nz], "arm_layers": m,
        "u_mean": u, "u_max": lat.u_max, "mach": mach, "tau_out": tau, "tau_in": tau_in,
        "nu_out": nu, "nu_in": g.lambda_mu * nu, "mu_out": mu_out, "mu_in": mu_in,
        "radius": a, "G_s": G_s, "K_s": (1.0 + 2.0 * g.C) * G_s, "k_c": k_c,
        "mu_s": mu_s, "mu_s_dil": mu_s_dil, "maxwell_time": t_m,
        "Y_D": g.Y_D, "Y_C": g.Y_C, "k_p": k_p, "diffusivity": D, "tau_solute": 4.0 * D + 0.5,
        "refinement": r, "membrane_nodes": 4 * 4 ** r + 2, "triangles": 8 * 4 ** r,
        "mean_edge": edge, "center": [cx, cy, cz], "x_minus_l": x_minus_l,
        "steps_per_t": steps_per_t, "spinup_steps": spinup_steps, "spinup_coarse": spinup_coarse,
        "spinup_relax": relax, "t0_step": t0_step,
        "t0_step_latest": t0_latest, "steps": steps, "cell_speed_ratio": ratio,
    }
    checks = {"tau_limit": lim, "collision": collision, "kernel": kernel,
              "membrane_ratio": el["ratio"], "membrane_viscous": el["viscous"],
              "membrane_inertial": el["inertial"], "membrane_mode_k": el["k"],
              "bending_bound": el["bending_bound"]}
    if visc is not None:
        checks.update(maxwell_ratio=visc["ratio"], maxwell_viscous=visc["viscous"],
                      maxwell_inertial=visc["inertial"], maxwell_G_over_mu=t_m * G_s / mu_s)
    return {"scene": SCENE, "groups": groups, "lattice": lattice, "checks": checks}


_BOUNDARIES = {"x_lo": {"kind": "inflow", "value": 1.0}, "x_hi": {"kind": "inflow", "value": 1.0},
               "y_lo": {"kind": "zero_flux"}, "y_hi": {"kind": "zero_flux"},
               "z_lo": {"kind": "outflow"}, "z_hi": {"kind": "outflow"}}


def _sections(res: dict, g: CrossSlotGroups) -> tuple[dict, dict, dict]:
    """The derived ``[flow]``, ``[membrane]``, ``[transport]`` tables and the defaults a case may
    change (the transport's faces and initial values)."""
    L = res["lattice"]
    flow = {"scene": "crossslot", "resolution": L["nodes_across"], "arm_length": g.arm_length,
            "u_mean": L["u_mean"], "tau": L["tau_out"], "viscosity_ratio": g.lambda_mu,
            "wall_offset": 0.5, "spinup_steps": L["spinup_steps"]}
    if L["spinup_coarse"]:
        flow["spinup_coarse"] = L["spinup_coarse"]
    mem = {"law": "skalak", "C": g.C, "G_s": L["G_s"],
           "mesh": {"kind": "octahedron", "refinement": L["refinement"], "radius": L["radius"],
                    "center": list(L["center"])}}
    if g.kc > 0.0:
        mem["bending"] = {"k_c": L["k_c"]}
    if g.eta > 0.0:
        mem["viscosity"] = {"mu_s": L["mu_s"], "mu_s_dil": L["mu_s_dil"],
                            "maxwell_time": L["maxwell_time"]}
    if g.damage:
        mem["damage"] = {"Y_D": g.Y_D, "Y_C": g.Y_C, "k_p": L["k_p"]}
    tr = {"diffusivity": L["diffusivity"]}
    # the window follows the cell 1.5 radii beyond it: c-bar within 0.2 % of the whole box
    # (docs/validation/transport_window.md); a case may set transport.window = 0
    tr_defaults = {"initial_outside": 1.0, "initial_inside": 0.0, "boundaries": _BOUNDARIES,
                   "window": WINDOW}
    return flow, mem, (tr, tr_defaults)


def _merge(derived: dict, user: dict, where: str) -> dict:
    """``derived`` with the user's other keys; a user key that the groups set is refused."""
    out = dict(user)
    for k, v in derived.items():
        if k in user:
            if isinstance(v, dict) and isinstance(user[k], dict):
                out[k] = _merge(v, user[k], f"{where}.{k}")
                continue
            raise CaseError(f"{where}.{k}: set by the groups of [case] (scene = {SCENE!r}); "
                            "change [case] instead")
        out[k] = v
    return out


def _warn_transport_gain(res: dict, tr: dict, g) -> None:
    """AccuracyWarning where the membrane's uptake is measured to carry the default moving-
    membrane treatment's gain (:data:`TRANSPORT_GAIN_UD`)."""
    lat = res["lattice"]
    ud = lat["u_mean"] / lat["diffusivity"]
    scheme = tr.get("membrane_scheme", DEFAULT_SCHEME)
    refill = tr.get("membrane_refill", DEFAULT_REFILL)
    if g.damage and ud >= TRANSPORT_GAIN_UD and scheme == "link_flux" and refill == "linear":
        warnings.warn(
            f"transport.membrane_scheme: U/D = {ud:.3g} >= {TRANSPORT_GAIN_UD:g} with link_flux "
            "and the linear refill: c-bar was measured to gain solute that never crossed the "
            "membrane (uptake balance at the exit 1.09 at U/D 1.25, 1.26 at 2.5; more after the "
            "exit); 'gradient' kept it within 1.2 % (transport.uptake_balance reports it; "
            "docs/transport_membrane_bc.md)", AccuracyWarning, stacklevel=3)


def expand_case(data: dict) -> dict:
    """The case file with its ``[case]`` groups turned into lattice tables.

    The derived ``[flow]``, ``[membrane]`` (or ``[cell]``), ``[transport]`` tables and
    ``coupling.steps`` replace nothing the user gave: the user's tables add the other keys
    (output, checks, collision model, kernel, the transport's faces); a key the groups set is
    refused. ``case`` becomes the resolved record of :func:`resolve`.

    Raises
    ------
    CaseError
        An invalid ``[case]``, a refusal of :func:`resolve`, or a derived key set by hand.
    """
    g = build(CrossSlotGroups, data["case"], "case")
    flow_user = data.get("flow") or {}
    mem_name = "cell" if "cell" in data and "membrane" not in data else "membrane"
    mem_user = data.get(mem_name) or {}
    tr_user = data.get("transport") or {}
    for name, tab in (("flow", flow_user), (mem_name, mem_user), ("transport", tr_user)):
        if not isinstance(tab, dict):
            raise CaseError(f"{name}: expected a table, got {type(tab).__name__}")
    if "damage" in mem_user and not g.damage:
        raise CaseError(f"{mem_name}.damage: given, but case.damage = false")
    res = resolve(g, collision=flow_user.get("collision", "trt"),
                  kernel=flow_user.get("kernel", "peskin4"))
    flow, mem, (tr, tr_defaults) = _sections(res, g)
    out = dict(data)
    # a default the case may change: the sparse storage computes the fluid nodes only (a third
    # of the cross-slot box; 2.0x the dense step at 40 across, bitwise the same flow)
    out["flow"] = {"storage": FLOW_STORAGE, **_merge(flow, flow_user, "flow")}
    out[mem_name] = _merge(mem, mem_user, mem_name)
    out["transport"] = {**tr_defaults, **_merge(tr, tr_user, "transport")}
    _warn_transport_gain(res, out["transport"], g)
    coupling = dict(data.get("coupling") or {})
    if "steps" in coupling:
        raise CaseError("coupling.steps: set by case.t_end (and the start position) in a case "
                        "given in groups; change case.t_end (or run --steps N)")
    run = data.get("run")
    if isinstance(run, dict) and "steps" in run:
        raise CaseError("run.steps: set by case.t_end in a case given in groups")
    coupling["steps"] = res["lattice"]["steps"]
    out["coupling"] = coupling
    out["case"] = res
    return out


def groups_from_sections(flow: dict, membrane: dict, transport: dict) -> dict:
    """The groups recomputed from the lattice tables (the inverse of :func:`resolve`).

    Reads the tables :func:`expand_case` writes; used to check the conversion round trip.
    """
    n = flow["resolution"]
    W = n - 1 + 2 * flow.get("wall_offset", 0.5)
    l = 0.5 * W
    nu = (flow["tau"] - 0.5) / 3.0
    u = flow["u_mean"]
    lam = flow["viscosity_ratio"]
    mesh = membrane["mesh"]
    a = mesh["radius"]
    G_s = membrane["G_s"]
    D = transport["diffusivity"]
    m = arm_layers(n, flow["arm_length"], flow.get("wall_offset", 0.5))
    nz = n + 2 * m
    out = {"re": u * W / nu, "ca": nu * u / G_s, "lambda_mu": lam, "a_over_l": a / l,
           "C": membrane["C"], "pe": u * a / D, "nodes_across": n, "tau": flow["tau"],
           "mach": 2.09626 * u / math.sqrt(1.0 / 3.0), "start": mesh["center"][0] / l,
           "offset": (mesh["center"][2] - 0.5 * (nz - 1)) / l, "arm_length": flow["arm_length"],
           "refinement": mesh["refinement"]}
    bend = membrane.get("bending")
    out["kc"] = bend["k_c"] / (G_s * a * a) if bend else 0.0
    visc = membrane.get("viscosity")
    out["eta"] = visc["mu_s"] / (lam * nu * a) if visc else 0.0
    if visc and visc["mu_s"] > 0:
        out["mu_dil_ratio"] = visc["mu_s_dil"] / visc["mu_s"]
    dmg = membrane.get("damage")
    if dmg:
        out.update(Y_D=dmg["Y_D"], Y_C=dmg["Y_C"], kp=dmg["k_p"] * a / D)
    return out


def describe(res: dict) -> str:
    """The resolved groups and lattice values as lines of text (``cellflow plan``)."""
    g, L, c = res["groups"], res["lattice"], res["checks"]
    tm = (f", maxwell_time t_M = {g['maxwell_time']:.4g} l/U = {L['maxwell_time']:.4g} steps"
          if g["eta"] > 0 else "")
    lines = [
        f"groups ({res['scene']}): Re = {g['re']:g}, Ca = {g['ca']:g}, lambda_mu = "
        f"{g['lambda_mu']:g}, eta = {g['eta']:g}, a/l = {g['a_over_l']:g}, C = {g['C']:g}, "
        f"k_c/(G_s a^2) = {g['kc']:g}, mu'_s/mu_s = {g['mu_dil_ratio']:g}, damage = "
        f"{g['damage']} (Y_D = {g['Y_D']:g}, Y_C = {g['Y_C']:g} G_s), k'_p = k_p a/D = "
        f"{g['kp']:g}, Pe = U a/D = {g['pe']:g}",
        f"  start {g['start']:g} l from the inlet, offset {g['offset']:g} l along z, run to "
        f"t U/l = {g['t_end']:g} (t = 0: a node reaches x = -l), spin-up {g['spinup']:g} l/U, "
        f"{g['nodes_across']} nodes across 2l, arms {g['arm_length']:g} l",
        f"lattice: {L['shape'][0]} x {L['shape'][1]} x {L['shape'][2]} nodes, l = {L['l']:g}, "
        f"U = {L['u_mean']:.6g}, u_max = {L['u_max']:.6g}, Ma = {L['mach']:.4g}, tau_out = "
        f"{L['tau_out']:.6g}, tau_in = {L['tau_in']:.6g} (limit {c['tau_limit']} for "
        f"{c['collision']})",
        f"  nu_out = {L['nu_out']:.6g}, nu_in = {L['nu_in']:.6g}, G_s = {L['G_s']:.6g}, K_s = "
        f"{L['K_s']:.6g}, k_c = {L['k_c']:.6g}, mu_s = {L['mu_s']:.6g}, mu'_s = "
        f"{L['mu_s_dil']:.6g}{tm}",
        f"  D = {L['diffusivity']:.6g} (tau_g = {L['tau_solute']:.6g}), k_p = {L['k_p']:.6g}, "
        f"Y_D = {L['Y_D']:g} G_s, Y_C = {L['Y_C']:g} G_s",
        f"  cell: a = {L['radius']:.6g}, octahedron refinement {L['refinement']} "
        f"({L['membrane_nodes']} nodes, {L['triangles']} triangles, mean edge "
        f"{L['mean_edge']:.4g}), centre ({L['center'][0]:.6g}, {L['center'][1]:.6g}, "
        f"{L['center'][2]:.6g}), x = -l at node {L['x_minus_l']:.6g}",
        f"  membrane stability estimate (<= {STABILITY_LIMIT:g}): {c['membrane_ratio']:.3g} at k = "
        f"{c['membrane_mode_k']:.3g} (inertial {c['membrane_inertial']:.3g}, viscous "
        f"{c['membrane_viscous']:.3g})"
        + (f"; with the Maxwell branch {c['maxwell_ratio']:.3g}" if "maxwell_ratio" in c else ""),
        f"time: l/U = {L['steps_per_t']:.6g} steps, spin-up {L['spinup_steps']} steps"
        + (f" (on the half-resolution lattice, {L['spinup_steps'] // 2} of its steps, then "
           f"{L['spinup_coarse']} here)" if L.get("spinup_coarse") else "") + ", t = 0 "
        f"at step {L['t0_step']} (estimate: Faxen speed {L['cell_speed_ratio']:.4g} U; "
        f"{L['t0_step_latest']} at U), {L['steps']} coupled steps",
    ]
    return "\n".join(lines)


def time_origin(run_dir) -> dict:
    """The step of ``t = 0`` of a finished run, from its membrane diagnostics.

    ``t = 0`` is the first time a membrane node reaches the plane ``x = -l``: the first row of
    ``run.h5`` whose leading edge reaches ``lattice.x_minus_l`` of ``case.resolved.json``,
    interpolated linearly in time between that row and the one before (rows that only hold the
    last value between two ``diagnostics_every`` steps are left out). The leading edge is
    ``membrane.x_max`` (largest node x) when the membrane reports it, otherwise
    ``membrane.cx + membrane.a1 / 2`` (volume centroid plus half the x extent, exact for a shape
    symmetric in x; approximate for the cell's bullet-like shape in the duct). Diagnostics are
    held between ``diagnostics_every`` rows.

    Returns
    -------
    dict
        ``time`` (the run's time axis, steps) of ``t = 0`` (None if never reached),
        ``estimate`` (the converter's ``t0_step``), ``steps_per_t`` (``l / U``), so that
        ``t U / l = (time - t0) / steps_per_t``, and ``from`` (which leading edge was used).
    """
    run = Path(run_dir)
    res = json.loads((run / "case.resolved.json").read_text())["extra"]["case"]
    diag = read_diagnostics(run / "run.h5")
    t = np.asarray(diag["time"], dtype=float)
    if "membrane.x_max" in diag:
        xm = np.asarray(diag["membrane.x_max"], dtype=float)
        how = "x_max"
    else:  # volume centroid + half the x extent: exact for a shape symmetric in x
        xm = np.asarray(diag["membrane.cx"], dtype=float) + 0.5 * np.asarray(
            diag["membrane.a1"], dtype=float)
        how = "cx + a1/2"
    target = res["lattice"]["x_minus_l"]
    # rows between two diagnostics steps hold the last value: interpolate between fresh ones
    fresh = np.concatenate(([True], np.diff(xm) != 0))
    t, xm = t[fresh], xm[fresh]
    hit = np.nonzero(xm >= target)[0]
    t0 = None
    if hit.size:
        i = int(hit[0])
        if i == 0:
            t0 = float(t[0])
        else:
            f = (target - xm[i - 1]) / (xm[i] - xm[i - 1])
            t0 = float(t[i - 1] + f * (t[i] - t[i - 1]))
    return {"time": t0, "estimate": res["lattice"]["t0_step"],
            "steps_per_t": res["lattice"]["steps_per_t"], "from": how}
