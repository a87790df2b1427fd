"""The interface contract between the solvers, in one place.

Every field exchanged between participants is listed in :data:`FIELDS` with its
shape (symbols ``N`` membrane nodes, ``M`` triangles, ``nx, ny, nz`` lattice
size), dtype, units (lattice units throughout: spacing 1, time step 1), the
role that writes it and the roles that read it.  The step order of each
coupling scheme is :data:`SCHEMES`.  :func:`check_declarations` is the start-up
check: a participant that declares a field outside the contract, or with a
wrong shape or dtype, fails at once with a :class:`ContractError` naming the
field; :func:`check_array` is the same check for every array written at run
time.

Time-levels follow from the stage order alone (:meth:`Plan.source`): a read at
stage ``r`` of step ``n`` sees the latest write that precedes it in the serial
order of events, i.e. the write of step ``n`` if the writing stage comes first
in the step, else that of step ``n - 1`` (or the initial value at step 0).
"""

from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from enum import Enum
from typing import Mapping

import numpy as np

from runtime.errors import CaseError

ROLES = ("flow", "membrane", "transport")
"""Contract roles (the order of processes and of outputs)."""

INIT_ORDER = ("membrane", "flow", "transport")
"""Initialization order: at initialization a role receives the values written at
initialization (``once`` fields and initial values) by the roles before it, so the
flow starts from the initial membrane and the transport from both."""

INIT = -1
"""Step number of the values written at initialization."""


class ContractError(CaseError):
    """A participant's declaration or data does not match the contract; names the field."""


@dataclass(frozen=True)
class FieldSpec:
    """One interface field.

    Attributes
    ----------
    name : str
        ``"<owner>.<quantity>"``.
    shape : tuple of (int or str)
        Shape expression; ints are literal, strings are dimension symbols.
    dtype : str
        numpy dtype name.
    units : str
        Lattice units of the values.
    writer : str
        Role that writes it.
    readers : tuple of str
        Roles that may read it.
    write_stage : str or None
        Stage (of ``writer``) that writes it each step; None: written once, at
        initialization (``once`` fields).
    initial : bool
        Also written at initialization (needed when a reader's stage precedes
        the writing stage in the step).
    optional : bool
        The writer may leave it out (e.g. the inside indicator when there is no
        viscosity or diffusivity contrast).
    volume : bool
        A lattice field: moved through an MPI shared-memory window when the
        participants share a node.
    doc : str
        Meaning of the values.
    """

    name: str
    shape: tuple
    dtype: str
    units: str
    writer: str
    readers: tuple
    write_stage: str | None
    initial: bool = False
    optional: bool = False
    volume: bool = False
    doc: str = ""

    @property
    def once(self) -> bool:
        """True when written only at initialization."""
        return self.write_stage is None

    def shape_text(self) -> str:
        """Shape expression as text, e.g. ``(N, 3)``."""
        inner = ", ".join(str(s) for s in self.shape)
        return f"({inner},)" if len(self.shape) == 1 else f"({inner})"


_VEL = "lattice velocity (lattice spacing per time step)"
_LAT = ("nx", "ny", "nz")
FIELDS: dict[str, FieldSpec] = {
    f.name: f
    for f in (
        FieldSpec("membrane.triangles", ("M", 3), "int64", "node indices", "membrane",
                  ("flow", "transport"), None,
                  doc="triangle connectivity, counter-clockwise seen from outside"),
        FieldSpec("membrane.positions", ("N", 3), "float64", "lattice spacing", "membrane",
                  ("flow", "transport"), "move", initial=True,
                  doc="node positions in lattice coordinates (node (i,j,k) at (i,j,k))"),
        FieldSpec("membrane.forces", ("N", 3), "float64", "lattice force (mass*spacing/step^2)",
                  "membrane", ("flow",), "forces",
                  doc="force ON THE FLUID at each node (minus the membrane's elastic force)"),
        FieldSpec("membrane.permeability", ("M",), "float64", "lattice spacing per time step",
                  "membrane", ("transport",), "forces",
                  doc="membrane permeability per triangle, P = k_p d"),
        FieldSpec("membrane.velocities", ("N", 3), "float64", _VEL, "flow",
                  ("membrane", "transport"), "step", initial=True,
                  doc="fluid velocity interpolated at the membrane nodes (the membrane moves "
                      "with it; the transport's moving-wall term)"),
        FieldSpec("flow.velocity", (3,) + _LAT, "float64", _VEL, "flow", ("transport",),
                  "step", initial=True, volume=True,
                  doc="fluid velocity at the lattice nodes, component first"),
        FieldSpec("flow.inside", _LAT, "bool", "flag", "flow", ("transport",), "step",
                  initial=True, optional=True, volume=True,
                  doc="inside flag of the cell at the lattice nodes (runtime.geometry."
                      "inside_flags of the positions the flow used this step)"),
        FieldSpec("flow.solid", _LAT, "uint8", "flag", "flow", ("transport",), None,
                  optional=True,
                  doc="1 at the solid (wall) nodes of the flow's geometry, 0 at fluid nodes; "
                      "written by scenes with solid nodes (the cross-slot), with "
                      "flow.wall_offset"),
        FieldSpec("flow.wall_offset", (1,), "float64", "lattice spacing", "flow",
                  ("transport",), None, optional=True,
                  doc="distance from the last fluid node to the straight walls next to "
                      "flow.solid (0.5: halfway between a fluid node and its solid "
                      "neighbour)"),
    )
}


class Scheme(str, Enum):
    """Coupling scheme: the order of the stages within a step."""

    SERIAL = "serial"
    CONCURRENT = "concurrent"


SCHEMES: dict[Scheme, tuple[tuple[str, str], ...]] = {
    # membrane forces+damage -> flow spreads, steps, interpolates -> membrane moves
    # -> transport advances with the new velocity and the moved membrane.
    Scheme.SERIAL: (("membrane", "forces"), ("flow", "step"), ("membrane", "move"),
                    ("transport", "step")),
    # transport advances on the previous step's velocity, so it needs nothing from
    # this step's flow stage and runs while the flow steps.
    Scheme.CONCURRENT: (("membrane", "forces"), ("transport", "step"), ("flow", "step"),
                        ("membrane", "move")),
}


def spec(name: str) -> FieldSpec:
    """The contract entry of field ``name``.

    Raises
    ------
    ContractError
        If ``name`` is not a contract field (with the closest names).
    """
    try:
        return FIELDS[name]
    except KeyError:
        close = difflib.get_close_matches(name, FIELDS, n=2)
        hint = f" (did you mean {' or '.join(close)}?)" if close else ""
        raise ContractError(
            f"{name}: not an interface field of the contract{hint}; fields: {', '.join(FIELDS)}"
        ) from None


@dataclass(frozen=True)
class Declaration:
    """What one participant writes and reads.

    Attributes
    ----------
    role : str
        Contract role the participant fills (``flow``, ``membrane``, ``transport``).
    writes : dict
        ``{field: (shape, dtype)}``; shape entries are ints (sizes the participant
        owns, e.g. its lattice) or the contract's symbols for sizes it gets from
        a partner (e.g. ``("N", 3)`` for node velocities); such a field is
        written only when a partner fixes that size (no membrane: no node
        velocities).
    reads : dict
        ``{field: required}``; a required read whose writer is absent from the
        scene is an error, an optional one is simply not delivered.
    """

    role: str
    writes: Mapping[str, tuple]
    reads: Mapping[str, bool] = field(default_factory=dict)


@dataclass(frozen=True)
class Plan:
    """The checked routing of one run: who sends what to whom, and when.

    Attributes
    ----------
    roles : tuple of str
        Participants present, in :data:`ROLES` order.
    scheme : Scheme
    stages : tuple of (role, stage)
        Stage order within one step, restricted to the roles present.
    shapes : dict
        ``{field: concrete shape}`` of every written field whose sizes are known
        (every routed field).
    dtypes : dict
        ``{field: numpy dtype}``.
    readers : dict
        ``{field: tuple of reading roles present}``, only fields with a reader.
    written : dict
        ``{role: tuple of fields it writes}`` (routed or not; those of a size no
        participant fixes are left out).
    """

    roles: tuple
    scheme: Scheme
    stages: tuple
    shapes: dict
    dtypes: dict
    readers: dict
    written: dict

    def stage_index(self, role: str, stage: str) -> int:
        """Position of ``(role, stage)`` in the step."""
        return self.stages.index((role, stage))

    def stages_of(self, role: str) -> tuple:
        """Stages of ``role``, in step order."""
        return tuple(s for r, s in self.stages if r == role)

    def reading_stage(self, name: str, role: str) -> str:
        """The stage of ``role`` that reads per-step field ``name``.

        It is the first stage of ``role`` after the writing stage, cyclically:
        the membrane's ``move`` reads the velocities the flow wrote after its
        ``forces``; a stage before the writer reads the previous step's value.
        """
        f = FIELDS[name]
        w = self.stage_index(f.writer, f.write_stage)
        own = [self.stage_index(role, s) for s in self.stages_of(role)]
        later = [i for i in own if i > w]
        return self.stages[min(later) if later else min(own)][1]

    def inputs(self, role: str, stage: str) -> tuple:
        """Per-step fields ``role`` receives just before ``stage``."""
        return tuple(n for n, rs in self.readers.items()
                     if role in rs and not FIELDS[n].once
                     and self.reading_stage(n, role) == stage)

    def outputs(self, role: str, stage: str) -> tuple:
        """Per-step fields ``role`` writes at ``stage`` (routed or not)."""
        return tuple(n for n in self.written[role]
                     if FIELDS[n].write_stage == stage)

    def init_outputs(self, role: str) -> tuple:
        """Fields ``role`` writes at initialization."""
        return tuple(n for n in self.written[role]
                     if FIELDS[n].once or FIELDS[n].initial)

    def init_inputs(self, role: str) -> tuple:
        """Fields ``role`` receives at initialization.

        The ``once`` fields it reads and the initial values of the fields it reads
        that are written by a role before it in :data:`INIT_ORDER`.
        """
        me = INIT_ORDER.index(role)
        return tuple(n for n, rs in self.readers.items()
                     if role in rs and (FIELDS[n].once or FIELDS[n].initial)
                     and INIT_ORDER.index(FIELDS[n].writer) < me)

    def source(self, name: str, role: str, step: int) -> int:
        """Step whose write of ``name`` ``role`` reads at ``step`` (``INIT``: the initial value)."""
        f = FIELDS[name]
        if f.once:
            return INIT
        w = self.stage_index(f.writer, f.write_stage)
        r = self.stage_index(role, self.reading_stage(name, role))
        src = step if w < r else step - 1
        return INIT if src < 0 else src

    def receivers(self, name: str, step: int, nsteps: int) -> tuple:
        """Roles to which the write of ``name`` at ``step`` (or ``INIT``) is delivered."""
        f = FIELDS[name]
        out = []
        for role in self.readers.get(name, ()):
            if f.once:
                if step == INIT:
                    out.append(role)
                continue
            w = self.stage_index(f.writer, f.write_stage)
            r = self.stage_index(role, self.reading_stage(name, role))
            if step == INIT:
                target = 0 if w > r or name in self.init_inputs(role) else None
            else:
                target = step if w < r else step + 1
            if target is not None and target < nsteps:
                out.append(role)
        return tuple(out)


def _dtype_ok(declared, expected: str) -> bool:
    try:
        return np.dtype(declared) == np.dtype(expected)
    except TypeError:
        return False


def check_declarations(declarations, scheme: Scheme | str = Scheme.SERIAL) -> Plan:
    """Check every participant's declaration against the contract and route the fields.

    Parameters
    ----------
    declarations : iterable of Declaration
        One per participant present in the scene.
    scheme : Scheme or str
        Coupling scheme.

    Returns
    -------
    Plan

    Raises
    ------
    ContractError
        Naming the field: unknown name, written by the wrong role, wrong shape
        rank or size, wrong dtype, inconsistent sizes between participants, a
        required field not written, or a required read whose writer is absent.
    """
    scheme = Scheme(scheme)
    decls = {}
    for d in declarations:
        if d.role not in ROLES:
            raise ContractError(f"role {d.role!r}: not a contract role; roles: {', '.join(ROLES)}")
        if d.role in decls:
            raise ContractError(f"role {d.role!r}: two participants fill it")
        decls[d.role] = d
    roles = tuple(r for r in ROLES if r in decls)
    dims: dict[str, tuple[int, str]] = {}
    for d in decls.values():
        for name, decl in d.writes.items():
            f = spec(name)
            if f.writer != d.role:
                raise ContractError(f"{name}: written by {f.writer} in the contract, "
                                    f"but participant {d.role!r} declares it")
            shape, dtype = decl
            shape = tuple(shape)
            if not _dtype_ok(dtype, f.dtype):
                raise ContractError(f"{name}: declared dtype {dtype!r}, contract says {f.dtype}")
            if len(shape) != len(f.shape):
                raise ContractError(f"{name}: declared shape {shape} has {len(shape)} axes, "
                                    f"contract says {f.shape_text()}")
            for got, want in zip(shape, f.shape):
                if isinstance(want, int):
                    if got != want:
                        raise ContractError(f"{name}: declared shape {shape}, contract says "
                                            f"{f.shape_text()}")
                elif isinstance(got, str):
                    if got != want:
                        raise ContractError(f"{name}: declared shape {shape}, contract says "
                                            f"{f.shape_text()}")
                else:
                    got = int(got)
                    if got < 1:
                        raise ContractError(f"{name}: size {want}={got} must be positive")
                    if want in dims and dims[want][0] != got:
                        raise ContractError(
                            f"{name}: {want}={got}, but {dims[want][1]} has {want}={dims[want][0]}")
                    dims.setdefault(want, (got, name))
        for name, f in FIELDS.items():
            if f.writer == d.role and not f.optional and name not in d.writes:
                raise ContractError(f"{name}: participant {d.role!r} must write it "
                                    f"(contract: {f.shape_text()} {f.dtype})")
    readers: dict[str, list] = {}
    required_by: dict[str, list] = {}
    for d in decls.values():
        for name, required in d.reads.items():
            f = spec(name)
            if d.role not in f.readers:
                raise ContractError(f"{name}: participant {d.role!r} reads it, but the contract's "
                                    f"readers are {', '.join(f.readers)}")
            writer = decls.get(f.writer)
            if writer is None or name not in writer.writes:
                if required:
                    why = ("the scene has no " + f.writer) if writer is None else \
                        f"{f.writer} does not write it"
                    raise ContractError(f"{name}: participant {d.role!r} requires it, but {why}")
                continue
            readers.setdefault(name, []).append(d.role)
            if required:
                required_by.setdefault(name, []).append(d.role)
    shapes, dtypes = {}, {}
    for name in [n for d in decls.values() for n in d.writes]:
        f = FIELDS[name]
        dtypes[name] = np.dtype(f.dtype)
        missing = [s for s in f.shape if isinstance(s, str) and s not in dims]
        if not missing:
            shapes[name] = tuple(s if isinstance(s, int) else dims[s][0] for s in f.shape)
        elif name in required_by:
            raise ContractError(f"{name}: size {missing[0]} is not fixed by any participant")
        else:
            # read only optionally, and no partner fixes its size (e.g. node velocities
            # without a membrane): not written, so not delivered
            readers.pop(name, None)
    stages = tuple(rs for rs in SCHEMES[scheme] if rs[0] in decls)
    plan = Plan(roles=roles, scheme=scheme, stages=stages, shapes=shapes, dtypes=dtypes,
                readers={n: tuple(r for r in ROLES if r in rs) for n, rs in readers.items()},
                written={r: tuple(n for n in FIELDS if n in decls[r].writes and n in shapes)
                         for r in roles})
    for name, rs in plan.readers.items():
        f = FIELDS[name]
        if f.once:
            for r in rs:
                if INIT_ORDER.index(f.writer) > INIT_ORDER.index(r):
                    raise ContractError(f"{name}: read once by {r}, which initializes before "
                                        f"its writer {f.writer}")
            continue
        for r in rs:
            if plan.source(name, r, 0) == INIT and not f.initial:
                raise ContractError(f"{name}: read by {r} before {f.writer} writes it in the "
                                    f"{scheme.value} scheme, and it has no initial value")
    return plan


def check_array(plan: Plan | None, name: str, array, shape=None) -> np.ndarray:
    """Check one written array against the contract (and the plan's sizes).

    Returns the array as a C-contiguous ndarray.

    Raises
    ------
    ContractError
        Naming the field on a wrong type, dtype or shape.
    """
    f = spec(name)
    if not isinstance(array, np.ndarray):
        raise ContractError(f"{name}: written as {type(array).__name__}, expected numpy array "
                            f"{f.shape_text()} {f.dtype}")
    if array.dtype != np.dtype(f.dtype):
        raise ContractError(f"{name}: written with dtype {array.dtype}, contract says {f.dtype}")
    want = shape if shape is not None else (plan.shapes.get(name) if plan else None)
    if want is not None and array.shape != tuple(want):
        raise ContractError(f"{name}: written with shape {array.shape}, expected {tuple(want)} "
                            f"= {f.shape_text()}")
    if len(array.shape) != len(f.shape):
        raise ContractError(f"{name}: written with shape {array.shape}, contract says "
                            f"{f.shape_text()}")
    return np.ascontiguousarray(array)


def describe() -> str:
    """The contract as a Markdown table (used by docs/COUPLER.md and ``coupler contract``)."""
    rows = ["| field | shape | dtype | units | writer (stage) | readers |",
            "|---|---|---|---|---|---|"]
    for f in FIELDS.values():
        when = f.write_stage or "once, at initialization"
        if f.initial:
            when += " + initial"
        opt = " (optional)" if f.optional else ""
        rows.append(f"| `{f.name}`{opt} | {f.shape_text()} | {f.dtype} | {f.units} | "
                    f"{f.writer} ({when}) | {', '.join(f.readers)} |")
    for s, st in SCHEMES.items():
        rows.append("")
        rows.append(f"{s.value}: " + " -> ".join(f"{r}.{x}" for r, x in st))
    return "\n".join(rows)
