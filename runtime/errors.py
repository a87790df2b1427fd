"""Error types shared by every solver.

Bad input is a :class:`CaseError` raised before any work starts, with a message
that names the offending key; a refused output folder is a :class:`RunDirError`;
a run that goes numerically unstable raises :class:`InstabilityError` saying
what went wrong, where and at which step.
"""

SPEED_BOUND = 0.3
"""Largest admissible lattice speed |u| (lattice units per step, Mach |u|/c_s = 0.52 on
D3Q19) of the blow-up checks: the flow refuses a velocity above it, the membrane a node force
``|F_p| >= rho SPEED_BOUND`` (spread onto the fluid, it would push one lattice cell of unit mass
past it in one step). A physical scene stays far below (the case checks keep u_max/c_s <= 0.1,
|u| <= 0.06)."""


class CaseError(ValueError):
    """A case file or parameter set that cannot be run; the message names the key."""


class RunDirError(CaseError):
    """The output folder holds an earlier run and overwriting was not asked for."""


class InstabilityError(RuntimeError):
    """A field became non-finite or left its admissible range during a run.

    Parameters
    ----------
    what : str
        The quantity that failed (e.g. ``"density"``).
    step : int
        The time step at which the failure was detected.
    where : str
        Location of the first bad value (e.g. a lattice node ``(i, j, k)``).
    detail : str, optional
        Extra information (the value found, the admissible range).
    """

    def __init__(self, what: str, step: int, where: str, detail: str = ""):
        self.what, self.step, self.where, self.detail = what, step, where, detail
        msg = f"numerical instability: {what} at step {step}, {where}"
        super().__init__(msg + (f" ({detail})" if detail else ""))
