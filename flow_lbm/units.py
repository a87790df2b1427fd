"""From the dimensionless groups of a flow case to lattice values.

Definitions (the reference study's, Lu, Yu & Sui 2024; docs/ARCHITECTURE.md):

* ``Re = 2 rho U l / mu = U W / nu`` with ``U`` the mean inlet (duct) speed, ``W = 2 l`` the
  channel width and ``nu = mu / rho`` the kinematic viscosity;
* resolution ``N`` = fluid nodes across the channel; with the walls ``delta`` beyond the
  first and last node rows the width is ``W = N - 1 + 2 delta`` lattice units (``W = N``, the
  cells across ``2 l``, for the usual ``delta = 1/2``);
* lattice viscosity ``nu = c_s^2 (tau - 1/2)`` with ``c_s^2 = 1/3`` (D3Q19);
* Mach number ``Ma = u_max / c_s`` with ``u_max = (u_max/u_mean) U`` the peak speed of the
  fully developed square-duct profile, ``u_max/u_mean = 2.09626``
  (``tests/data/README.md``).

Given the resolution and any two of (``Re``, ``U``, ``tau`` or ``nu``) the third follows. Given
``Re`` alone, :func:`lattice_units` takes the preferred relaxation time (``tau = 0.8`` by
default, accurate for both BGK and TRT walls) and lowers it, raising ``U`` to the Mach limit,
only as far as needed to keep ``Ma`` within the limit. A combination that needs
``tau - 1/2 < 0.005`` (:data:`TAU_MIN`; unstable or inaccurate) or ``Ma`` above the limit is
refused with a :class:`~runtime.errors.CaseError` naming the key and the resolution that
would work; ``tau < 0.52`` (:data:`TAU_WARN`) gives an :class:`AccuracyWarning`.

A body-force-driven square duct needs the force density ``G = -dp/dx`` that gives the mean
speed ``U``: ``Q = 0.562308 G a^4 / mu`` with ``a = W/2`` (series solution), so
``U = Q / W^2 = 0.140577 G a^2 / mu`` and ``G = U rho nu / (0.140577 a^2)``.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

from runtime.errors import CaseError

__all__ = [
    "CS2",
    "CS",
    "SQUARE_DUCT_PEAK_RATIO",
    "SQUARE_DUCT_Q_COEFF",
    "TAU_MIN",
    "TAU_WARN",
    "MACH_LIMIT",
    "AccuracyWarning",
    "LatticeUnits",
    "lattice_units",
    "tau_from_viscosity",
    "viscosity_from_tau",
    "duct_body_force",
]

CS2 = 1.0 / 3.0
CS = math.sqrt(CS2)
#: u_max / u_mean of fully developed flow in a square duct (reference README).
SQUARE_DUCT_PEAK_RATIO = 2.09626
#: Q = SQUARE_DUCT_Q_COEFF * G a^4 / mu for the square duct -a < y, z < a.
SQUARE_DUCT_Q_COEFF = 0.562308
#: Smallest admissible relaxation time (refused below).
TAU_MIN = 0.505
#: Relaxation times below this give an AccuracyWarning.
TAU_WARN = 0.52
#: Largest admissible Mach number u_max / c_s.
MACH_LIMIT = 0.1


class AccuracyWarning(UserWarning):
    """A parameter set that runs but is close to the limits of accuracy."""


def viscosity_from_tau(tau: float) -> float:
    """Lattice kinematic viscosity ``nu = c_s^2 (tau - 1/2)``."""
    return CS2 * (tau - 0.5)


def tau_from_viscosity(nu: float) -> float:
    """Relaxation time ``tau = nu / c_s^2 + 1/2``."""
    return nu / CS2 + 0.5


def duct_body_force(u_mean: float, nu: float, width: float, rho: float = 1.0) -> float:
    """Force density that drives a square duct of width ``width`` at mean speed ``u_mean``.

    ``G = U rho nu / (c a^2)`` with ``a = width/2`` and ``c = 0.562308 / 4`` (from
    ``Q = 0.562308 G a^4 / mu`` and ``U = Q / width^2``; reference README, series solution).
    """
    a = 0.5 * width
    return u_mean * rho * nu / (0.25 * SQUARE_DUCT_Q_COEFF * a * a)


@dataclass(frozen=True)
class LatticeUnits:
    """Lattice values of a flow case.

    Attributes
    ----------
    resolution : int
        Fluid nodes across the channel.
    width : float
        Channel width ``W = 2 l`` in lattice units (``resolution`` for walls half way).
    tau : float
        Relaxation time of the (outer) fluid.
    nu : float
        Lattice kinematic viscosity ``c_s^2 (tau - 1/2)``.
    u_mean : float
        Mean inlet speed ``U`` (lattice units).
    u_max : float
        Peak speed of the fully developed inlet profile, ``2.09626 U``.
    mach : float
        ``u_max / c_s``.
    re : float
        ``U W / nu``.
    """

    resolution: int
    width: float
    tau: float
    nu: float
    u_mean: float
    u_max: float
    mach: float
    re: float

    @property
    def l(self) -> float:  # noqa: E743 - the reference study's name for the half width
        """Half width ``l = W/2``."""
        return 0.5 * self.width

    def body_force(self, rho: float = 1.0) -> float:
        """Force density that drives a square duct at the mean speed ``u_mean``."""
        return duct_body_force(self.u_mean, self.nu, self.width, rho)


def _needed_resolution(re: float, u_at_limit: float, extra: float) -> int:
    # tau - 1/2 = 3 U W / Re >= TAU_MIN - 1/2  ->  W >= (TAU_MIN - 1/2) Re / (3 U)
    return int(math.ceil((TAU_MIN - 0.5) * re / (3.0 * u_at_limit) - extra))


def lattice_units(
    resolution: int,
    re: float | None = None,
    tau: float | None = None,
    nu: float | None = None,
    u_mean: float | None = None,
    mach_max: float = MACH_LIMIT,
    tau_preferred: float = 0.8,
    peak_ratio: float = SQUARE_DUCT_PEAK_RATIO,
    keys: dict | None = None,
    width: float | None = None,
) -> LatticeUnits:
    """Choose the lattice velocity and relaxation time of a flow case.

    Parameters
    ----------
    resolution : int
        Fluid nodes across the channel, > 0.
    re : float, optional
        Reynolds number ``U W / nu``, > 0.
    tau, nu : float, optional
        Relaxation time or lattice viscosity (at most one of them).
    u_mean : float, optional
        Mean inlet speed in lattice units.
    mach_max : float
        Mach limit on ``u_max / c_s``, in (0, 0.1].
    tau_preferred : float
        Relaxation time used when only ``re`` is given and the Mach limit allows it.
    peak_ratio : float
        ``u_max / u_mean`` of the inlet profile.
    keys : dict, optional
        Case-file key names to use in error messages, e.g.
        ``{"re": "scene.re", "tau": "flow.tau"}``.
    width : float, optional
        Channel width ``W`` in lattice units (default ``resolution``: walls half way).

    Returns
    -------
    LatticeUnits

    Raises
    ------
    CaseError
        Under- or over-determined input, a non-positive value, ``tau < TAU_MIN``, or a Mach
        number above ``mach_max``; the message names the key and says what would work.

    Warns
    -----
    AccuracyWarning
        ``tau < TAU_WARN``.
    """
    k = {"re": "re", "tau": "tau", "nu": "viscosity", "u_mean": "u_mean",
         "mach_max": "mach_max", "resolution": "resolution"}
    k.update(keys or {})
    if isinstance(resolution, bool) or not isinstance(resolution, int) or resolution <= 0:
        raise CaseError(f"{k['resolution']}: must be a positive integer (cells across the "
                        f"channel), got {resolution!r}")
    if not (0.0 < mach_max <= MACH_LIMIT):
        raise CaseError(f"{k['mach_max']}: must lie in (0, {MACH_LIMIT}], got {mach_max!r}")
    if tau is not None and nu is not None:
        raise CaseError(f"{k['tau']}: give tau or {k['nu']}, not both")
    if tau is not None and tau <= 0.5:
        raise CaseError(f"{k['tau']}: must be > 0.5 (zero or negative viscosity), got {tau!r}")
    if tau is not None and tau < TAU_MIN:
        raise CaseError(f"{k['tau']}: {tau!r} is too close to 1/2 (below the accuracy limit "
                        f"{TAU_MIN}); raise tau")
    if nu is not None and nu <= 0.0:
        raise CaseError(f"{k['nu']}: must be > 0, got {nu!r}")
    for name, val in (("re", re), ("u_mean", u_mean)):
        if val is not None and not val > 0.0:
            raise CaseError(f"{k[name]}: must be > 0, got {val!r}")
    if tau is not None:
        nu = viscosity_from_tau(tau)
    W = float(resolution if width is None else width)
    u_limit = mach_max * CS / peak_ratio
    given = sum(v is not None for v in (re, nu, u_mean))
    if given == 3:
        raise CaseError(f"{k['re']}: over-determined: give two of {k['re']}, "
                        f"{k['tau']} (or {k['nu']}) and {k['u_mean']}")
    if nu is None and re is None:
        raise CaseError(f"{k['re']}: missing: give {k['re']} (or {k['tau']} and {k['u_mean']})")
    if nu is None and u_mean is None:
        nu = viscosity_from_tau(tau_preferred)
        u_mean = re * nu / W
        if u_mean > u_limit:
            u_mean = u_limit
            nu = u_mean * W / re
    elif nu is None:
        nu = u_mean * W / re
    elif u_mean is None:
        u_mean = re * nu / W if re is not None else 0.0
    tau_v = tau_from_viscosity(nu)
    re_v = u_mean * W / nu
    u_max = peak_ratio * u_mean
    mach = u_max / CS
    if mach > mach_max * (1 + 1e-12):
        who = k["u_mean"] if re is None else k["re"]
        raise CaseError(
            f"{who}: Mach number u_max/c_s = {mach:.4g} exceeds the limit {mach_max:g} "
            f"(U = {u_mean:.4g}, tau = {tau_v:.4g}, resolution {resolution}); lower U or raise "
            f"tau/resolution (needs U <= {u_limit:.4g})")
    if tau_v < TAU_MIN:
        need = _needed_resolution(re_v, u_limit, W - resolution)
        raise CaseError(
            f"{k['re'] if re is not None else k['tau']}: Re = {re_v:.4g} at resolution "
            f"{resolution} needs tau = {tau_v:.5f}, below the accuracy limit {TAU_MIN} "
            f"(tau - 1/2 too close to 0) within Mach {mach_max:g}; use resolution >= {need}")
    if tau_v < TAU_WARN:
        warnings.warn(f"tau = {tau_v:.4f} is close to 1/2 (< {TAU_WARN}): expect reduced "
                      "accuracy; a finer resolution raises it", AccuracyWarning, stacklevel=2)
    return LatticeUnits(resolution=resolution, width=W, tau=tau_v, nu=nu, u_mean=u_mean,
                        u_max=u_max, mach=mach, re=re_v)
