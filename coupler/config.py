"""The coupled case: which participants a scene needs and how they are run.

A case file is a TOML document.  Its ``[coupling]`` table (:class:`CouplingConfig`)
says how the run is coupled; the presence of a solver's table says which physics
the scene has: ``[flow]`` the fluid, ``[membrane]`` (or ``[cell]``) the cell,
``[transport]`` the solute.  A table that is absent means that physics is absent
and its participant is not started.  The solver tables are validated by the
solvers themselves (their adapters build their own frozen dataclasses from them).

Example::

    [coupling]
    steps = 200
    scheme = "serial"          # or "concurrent"
    record_every = 0           # 0: no interface recording
    checkpoint_every = 0       # 0: no checkpoints (K: every K steps, for --restart)
    [coupling.threads]
    flow = 2                   # 0 (default): share the cores automatically
    [coupling.solvers]
    flow = "toy_flow"          # registry name (default: the role's name)

    [flow]
    ...
    [membrane]
    ...
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path

from coupler.contract import ROLES, Scheme
from coupler.groups import expand_case, is_groups_case
from coupler.participant import default_threads
from runtime.caseio import build, load_toml, require
from runtime.errors import CaseError

__all__ = ["CouplingConfig", "Threads", "Solvers", "CoupledCase", "load_case", "case_from_dict",
           "ROLE_SECTIONS", "OTHER_SECTIONS"]

ROLE_SECTIONS = {"flow": ("flow",), "membrane": ("membrane", "cell"), "transport": ("transport",)}
"""Top-level tables whose presence starts each participant (aliases in order)."""

OTHER_SECTIONS = ("case", "units", "geometry", "output", "scene", "run", "physics")
"""Further top-level tables allowed in a case file (read by other parts of the project;
``[case]`` with ``scene = "crossslot"`` is a case in the study's groups, :mod:`coupler.groups`)."""


class TransportKind(str, Enum):
    """How the participants are run together."""

    INPROCESS = "inprocess"
    MPI = "mpi"


class Transfer(str, Enum):
    """How volume fields move under MPI."""

    AUTO = "auto"
    SHARED = "shared"
    MESSAGES = "messages"


@dataclass(frozen=True)
class Threads:
    """Threads per participant (numba / OpenMP); 0 shares ``coupling.cores`` automatically.

    Attributes
    ----------
    flow, membrane, transport : int
        Thread count of each participant, >= 0.
    """

    flow: int = 0
    membrane: int = 0
    transport: int = 0

    def __post_init__(self):
        for r in ROLES:
            require(getattr(self, r) >= 0, r, "must be >= 0 (0: automatic)")


@dataclass(frozen=True)
class Solvers:
    """Registry name of the participant filling each role (:mod:`coupler.registry`).

    Attributes
    ----------
    flow, membrane, transport : str
        E.g. ``"flow"`` (the project's solver) or ``"toy_flow"`` (test stand-in).
    """

    flow: str = "flow"
    membrane: str = "membrane"
    transport: str = "transport"


@dataclass(frozen=True)
class CouplingConfig:
    """Table ``[coupling]``.

    Attributes
    ----------
    steps : int
        Number of coupled time steps (lattice time steps), >= 1; when absent,
        ``[run].steps`` of the case (the flow solver's own key).
    scheme : Scheme
        ``"serial"`` (transport after the flow and membrane of the same step) or
        ``"concurrent"`` (transport on the previous step's velocity, overlapping
        the flow step).
    transport : TransportKind
        ``"mpi"`` (one process per participant, default) or ``"inprocess"``;
        ``--transport`` on the command line overrides it.
    transfer : Transfer
        Volume fields under MPI: ``"auto"`` (shared memory on one node),
        ``"shared"`` or ``"messages"``.
    record_every : int
        Record every interface field each ``k`` steps to ``<out>/interface/``;
        0 records nothing; 1 is needed for replay.
    checkpoint_every : int
        Every participant writes a checkpoint ``<out>/checkpoints/<role>.ckpt.h5`` after
        each ``K`` steps (:mod:`coupler.restart`), from which ``--restart`` continues the
        run bitwise; 0 (default): no checkpoints.
    cores : int
        Cores to share between the participants; 0: those of this machine.
    threads : Threads
        Explicit thread counts.
    solvers : Solvers
        Which registered participant fills each role.
    plots : bool
        Write plots of the diagnostics time series at the end.
    timeout_s : float
        Stop the run (all participants) after this many seconds; 0: no limit.
    """

    steps: int
    scheme: Scheme = Scheme.SERIAL
    transport: TransportKind = TransportKind.MPI
    transfer: Transfer = Transfer.AUTO
    record_every: int = 0
    checkpoint_every: int = 0
    cores: int = 0
    threads: Threads = field(default_factory=Threads)
    solvers: Solvers = field(default_factory=Solvers)
    plots: bool = True
    timeout_s: float = 0.0

    def __post_init__(self):
        require(self.steps >= 1, "steps", "must be >= 1")
        require(self.record_every >= 0, "record_every", "must be >= 0 (0: no recording)")
        require(self.checkpoint_every >= 0, "checkpoint_every",
                f"must be >= 0 (0: no checkpoints), got {self.checkpoint_every}")
        require(self.cores >= 0, "cores", "must be >= 0 (0: all cores)")
        require(self.timeout_s >= 0, "timeout_s", "must be >= 0 (0: no limit)")


@dataclass(frozen=True)
class CoupledCase:
    """A validated coupled case.

    Attributes
    ----------
    coupling : CouplingConfig
    sections : dict
        ``{role: raw table}`` of the participants present (validated by them).
    path : str
        The case file ('' when built from a dict).
    extra : dict
        The other top-level tables (:data:`OTHER_SECTIONS`), raw.
    """

    coupling: CouplingConfig
    sections: dict
    path: str = ""
    extra: dict = field(default_factory=dict)

    @property
    def roles(self) -> tuple:
        """Participants the scene needs, in contract order."""
        return tuple(r for r in ROLES if r in self.sections)

    def threads(self) -> dict:
        """``{role: threads}``: explicit counts, the rest share the cores (flow first)."""
        cores = self.coupling.cores or default_threads()
        fixed = {r: getattr(self.coupling.threads, r) for r in self.roles
                 if getattr(self.coupling.threads, r) > 0}
        free = [r for r in self.roles if r not in fixed]
        left = max(cores - sum(fixed.values()), len(free))
        out = dict(fixed)
        for i, r in enumerate(free):
            out[r] = max(1, left // len(free) + (1 if i < left % len(free) else 0))
        return {r: out[r] for r in self.roles}

    def process_threads(self) -> dict:
        """``{role: numba thread cap}`` of each participant's process (``NUMBA_NUM_THREADS``):
        :meth:`threads`, but a flow with a spin-up (``flow.spinup_steps > 0``) may start every
        core of the run, for the flow-only spin-up during which the others wait (``flow.
        spinup_threads``); its coupled steps keep its count of :meth:`threads`."""
        out = self.threads()
        flow = self.sections.get("flow") or {}
        if "flow" in out and int(flow.get("spinup_steps", 0) or 0) > 0:
            out["flow"] = max(out["flow"], self.coupling.cores or default_threads())
        return out

    def solver(self, role: str) -> str:
        """Registry name of the participant filling ``role``."""
        return getattr(self.coupling.solvers, role)


def case_from_dict(data: dict, path: str = "", steps: int | None = None) -> CoupledCase:
    """Validate a parsed case file.

    Parameters
    ----------
    data : dict
        The TOML document.
    path : str
        Where it came from (for the record).
    steps : int, optional
        Override ``coupling.steps``.

    Raises
    ------
    CaseError
        Naming the key: unknown top-level table, a role given twice (``[membrane]``
        and ``[cell]``), no participant at all, or an invalid ``[coupling]``; for a case
        given in groups (``[case] scene = "crossslot"``) a refusal of the converter
        (:func:`coupler.groups.expand_case`).

    Notes
    -----
    A ``[case]`` table with ``scene = "crossslot"`` holds the reference study's groups and the
    resolution; :func:`coupler.groups.expand_case` turns them into the ``[flow]``,
    ``[membrane]`` and ``[transport]`` tables and ``coupling.steps`` first, and
    ``extra["case"]`` then holds the groups and every lattice value (``case.resolved.json``).
    Any other ``[case]`` table is descriptive and unused.
    """
    allowed = {"coupling", *OTHER_SECTIONS, *(s for v in ROLE_SECTIONS.values() for s in v)}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise CaseError(f"{unknown[0]}: unknown table (allowed: {', '.join(sorted(allowed))})")
    if is_groups_case(data):
        data = expand_case(data)
    coupling = dict(data.get("coupling") or {})
    if steps is not None:
        coupling["steps"] = steps
    elif "steps" not in coupling and isinstance(data.get("run"), dict) and "steps" in data["run"]:
        coupling["steps"] = data["run"]["steps"]
    cfg = build(CouplingConfig, coupling, "coupling")
    sections = {}
    for role, names in ROLE_SECTIONS.items():
        given = [n for n in names if n in data]
        if len(given) > 1:
            raise CaseError(f"{given[1]}: the same participant as [{given[0]}]; give one of them")
        if given:
            table = data[given[0]]
            if not isinstance(table, dict):
                raise CaseError(f"{given[0]}: expected a table, got {type(table).__name__}")
            sections[role] = table
    if not sections:
        raise CaseError("case: no participant ([flow], [membrane] or [transport]) in the scene")
    for role in ROLES:
        if role not in sections and getattr(cfg.threads, role) > 0:
            raise CaseError(f"coupling.threads.{role}: set, but the scene has no [{role}]")
    return CoupledCase(coupling=cfg, sections=sections, path=str(path),
                       extra={k: v for k, v in data.items() if k in OTHER_SECTIONS})


def load_case(path, steps: int | None = None) -> CoupledCase:
    """Read and validate a case file (see :func:`case_from_dict`)."""
    return case_from_dict(load_toml(path), str(Path(path).resolve()), steps)
