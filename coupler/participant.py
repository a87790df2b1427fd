"""The participant library: the interface a solver implements and the one loop that drives it.

A solver joins a coupled run through a small adapter class (``<package>/participant.py``)
deriving from :class:`Participant`.  The adapter declares the interface fields it
writes and reads (:meth:`Participant.declare`), builds its solver and gives the
initial values (:meth:`Participant.initialize`), and advances one stage of a step
(:meth:`Participant.advance`).  It never talks to its partners: :func:`run_participant`
is the standard loop (initialize -> for each step: read inputs, advance, write
outputs -> finalize), the same for every transport (:mod:`coupler.transports`).

Arrays handed to the participant as inputs are valid until its next stage (they may
be receive buffers or views of a shared-memory window): copy what must be kept
(``once`` fields such as the triangles are the participant's to keep).  Arrays
returned as outputs are copied or sent before the participant runs again, so a
participant may return views of its own state.

A participant that implements :meth:`Participant.checkpoint_state` and
:meth:`Participant.restore_state` can be checkpointed every ``checkpoint_every`` steps
and restarted bitwise (:mod:`coupler.restart`); the loop does the rest.
"""

from __future__ import annotations

import abc
import contextlib
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, ClassVar, Mapping

import numpy as np

from coupler.contract import INIT, ContractError, Declaration, Plan, Scheme, check_array, \
    check_declarations
from coupler.restart import CHECKPOINTS, inflight_fields, inflight_receivers, init_receivers, \
    load_restart, save_coupled
from runtime.errors import CaseError

__all__ = ["Participant", "Context", "Result", "run_participant", "apply_threads", "Aborted",
           "Interrupted", "ParticipantFailed", "RunTimeout", "RunInterrupted", "StopRequested",
           "supports_checkpoint", "require_checkpointing"]


class Aborted(RuntimeError):
    """This participant stopped because another participant failed."""


class Interrupted(Aborted):
    """This participant stopped at the step boundary its transport asked for (a signal,
    a timeout), after a final checkpoint when the run checkpoints.

    Attributes
    ----------
    step : int
        Completed steps.
    checkpoint : bool
        Whether this participant saved a checkpoint of ``step``.
    """

    def __init__(self, step: int, checkpoint: bool):
        self.step, self.checkpoint = int(step), bool(checkpoint)
        super().__init__(f"stopped after step {step}")


@dataclass(frozen=True)
class Context:
    """What the coupler tells a participant at initialization.

    Attributes
    ----------
    role : str
        The contract role it fills.
    nsteps : int
        Steps of the run.
    scheme : Scheme
        Coupling scheme.
    threads : int
        Threads this participant may use (numba / OpenMP); already applied to
        numba in the calling thread.
    out_dir : Path or None
        Run folder, for the participant's own field output (``RunWriter(out_dir, role)``).
    plan : Plan
        The checked routing (shapes of every routed field).
    link : Link, optional
        The transport (for :meth:`output_buffer`).
    restart_step : int or None
        None for a new run; ``k`` when the run continues from the checkpoint of step
        ``k``: :meth:`Participant.restore_state` follows :meth:`Participant.initialize`,
        so initialize may skip work whose result it replaces (a spin-up) and must not
        write again what the earlier run wrote (the first frame of its output files:
        :func:`runtime.output.resume_run_writer` keeps the earlier frames up to ``k``).
    progress : bool
        Whether the participant may report the progress of long work of its own on stderr
        (the flow's spin-up); False under ``--quiet``.
    """

    role: str
    nsteps: int
    scheme: Scheme
    threads: int
    out_dir: Path | None
    plan: Plan
    link: object = None
    restart_step: int | None = None
    progress: bool = False

    def output_buffer(self, name: str, step: int):
        """An array the participant may fill with its write of ``name`` at ``step``
        and return as that output, so the transport need not copy it; None when the
        transport has none (then return an array of your own).

        Under MPI with shared memory this is the window slot the reader will see:
        fill it only after asking for it in the same step, do not keep writing to it
        after returning it, and ask again next step (the slots alternate).
        """
        if self.link is None or step < 0:
            return None
        return self.link.buffer(name, step)


class Participant(abc.ABC):
    """Base class of a coupled solver's adapter.

    Subclasses set :attr:`role` and implement :meth:`declare`, :meth:`initialize`
    and :meth:`advance`; :meth:`diagnostics` and :meth:`finalize` are optional, and
    so are :meth:`checkpoint_state` and :meth:`restore_state` (needed for
    ``coupling.checkpoint_every > 0``).
    The registry (:mod:`coupler.registry`) builds it as ``cls(section, case)``
    with ``section`` the raw TOML table of its role and ``case`` the
    :class:`coupler.config.CoupledCase`.
    """

    role: ClassVar[str]

    @abc.abstractmethod
    def declare(self) -> Declaration:
        """Fields written (with concrete shapes where the participant owns the size) and read.

        Called before :meth:`initialize` (the launcher checks every declaration
        before it starts anything), so it must be cheap: sizes from the
        configuration, not from a built solver.
        """

    @abc.abstractmethod
    def initialize(self, context: Context, inputs: Mapping[str, np.ndarray]) -> dict:
        """Build the solver; return the values written at initialization.

        Parameters
        ----------
        context : Context
        inputs : mapping
            ``context.plan.init_inputs(role)``: the ``once`` fields read (e.g.
            ``membrane.triangles``, the participant's to keep) and the initial
            values of the fields read from roles that initialize before it
            (membrane -> flow -> transport: the flow gets the initial positions,
            the transport also the initial velocity; copy what you keep).

        Returns
        -------
        dict
            ``{field: array}`` for every written ``once`` or ``initial`` field
            (``context.plan.init_outputs(role)``).
        """

    @abc.abstractmethod
    def advance(self, stage: str, step: int, inputs: Mapping[str, np.ndarray]) -> dict:
        """Advance one stage of ``step``; return ``{field: array}`` of the stage's outputs.

        ``inputs`` holds ``context.plan.inputs(role, stage)``; the outputs must be
        exactly ``context.plan.outputs(role, stage)``.
        """

    def diagnostics(self, step: int) -> dict:
        """Scalars of the end of ``step`` (same keys every step) for the run's time series."""
        return {}

    def finalize(self) -> dict:
        """Release resources; return scalar results for ``summary.json``."""
        return {}

    def checkpoint_state(self) -> tuple[dict, dict]:
        """Everything the later steps depend on, at the end of a step (optional).

        Called after all the participant's stages of a checkpoint step.  The in-flight
        interface fields and the diagnostics series are saved by the loop; the
        participant gives its own state: whatever :meth:`advance`, :meth:`diagnostics`
        or :meth:`finalize` read later that is not rebuilt by :meth:`initialize` from the
        case alone (fields, counters, held values).

        Returns
        -------
        arrays : dict
            ``{key: ndarray}`` (keys without ``/``), stored exactly; copies or views
            (they are written before the participant runs again).
        meta : dict
            JSON-able scalars (floats round-trip exactly through JSON).
        """
        raise NotImplementedError(f"{type(self).__name__} cannot be checkpointed")

    def restore_state(self, arrays: Mapping[str, np.ndarray], meta: dict) -> None:
        """Restore what :meth:`checkpoint_state` returned (optional).

        Called after :meth:`initialize` (with ``context.restart_step`` set) and before
        the first step of the restarted run; afterwards the participant must be in the
        state it had at the checkpoint, so the restarted run is bitwise the
        uninterrupted one.
        """
        raise NotImplementedError(f"{type(self).__name__} cannot be restored")


@dataclass
class Result:
    """What one participant hands back at the end of its loop.

    Attributes
    ----------
    role : str
    steps : list of int
        Steps with a diagnostics row.
    diagnostics : dict
        ``{name: list of float}``, names prefixed ``<role>.``.
    summary : dict
        From :meth:`Participant.finalize`, keys prefixed ``<role>.``.
    timings : dict
        Seconds spent per stage, in exchange (send/receive/wait) and in total;
        ``timings["fields"]`` splits the exchange by field (``"recv NAME"``: waiting for
        and receiving it, ``"send NAME"``: recording and sending it) and ``"release"``.
    warm : dict
        The same timings (``"loop"``) and the participant's own ``timings`` attribute
        (``"participant"``, when it has one) as they stood after step ``"step"`` (a quarter
        of the run, from 8 steps on; ``{}`` otherwise), with ``"since_start_s"``: steady
        per-step costs are ``(end - warm) / (nsteps - step)``, free of start-up costs
        (first calls, first touch of memory, partners still setting up).
    first_step : int
        The first step this run computed: 0, or the checkpoint's step after a restart
        (``steps`` and ``diagnostics`` then include the rows restored from it).
    """

    role: str
    steps: list = field(default_factory=list)
    diagnostics: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    warm: dict = field(default_factory=dict)
    first_step: int = 0


def supports_checkpoint(participant) -> bool:
    """Whether ``participant`` implements ``checkpoint_state`` and ``restore_state``."""
    cls = type(participant)
    return all(callable(getattr(cls, m, None)) and getattr(cls, m) is not getattr(Participant, m)
               for m in ("checkpoint_state", "restore_state"))


def require_checkpointing(participants, why: str = "coupling.checkpoint_every") -> None:
    """Refuse participants that cannot be checkpointed.

    Raises
    ------
    CaseError
        Naming ``why`` and the first role without the methods.
    """
    for p in participants:
        if not supports_checkpoint(p):
            raise CaseError(f"{why}: participant {p.role!r} ({type(p).__name__}) has no "
                            "checkpoint_state/restore_state, so the run cannot be checkpointed "
                            "(set coupling.checkpoint_every = 0)")


def apply_threads(threads: int) -> None:
    """Give the calling thread ``threads`` numba threads (when numba is loaded).

    The process-wide caps (``NUMBA_NUM_THREADS``, ``OMP_NUM_THREADS``) are set by
    the launcher before the process starts; this only lowers numba's count for
    the calling thread, as in-process participants share one process.
    """
    numba = sys.modules.get("numba")
    if numba is not None and threads > 0:
        numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))


def _check_outputs(plan: Plan, role: str, where: str, outputs, expected) -> dict:
    if not isinstance(outputs, Mapping):
        raise ContractError(f"{role}.{where}: returned {type(outputs).__name__}, expected a dict "
                            f"of {', '.join(expected) or 'no fields'}")
    missing = [n for n in expected if n not in outputs]
    if missing:
        raise ContractError(f"{missing[0]}: {role} did not write it at {where}")
    extra = [n for n in outputs if n not in expected]
    if extra:
        raise ContractError(f"{extra[0]}: {role} wrote it at {where}, where the contract "
                            f"expects only {', '.join(expected) or 'nothing'}")
    return {n: check_array(plan, n, outputs[n]) for n in expected}


def run_participant(participant: Participant, link, nsteps: int, scheme=Scheme.SERIAL, *,
                    threads: int = 1, out_dir=None, recorder=None,
                    on_step: Callable[[int], None] | None = None, checkpoint_every: int = 0,
                    restart: bool = False, progress: bool = False, compute_lock=None) -> Result:
    """The standard loop of one participant.

    initialize -> for each step, for each of its stages: read inputs, advance,
    write outputs -> diagnostics (-> checkpoint) -> finalize.

    Parameters
    ----------
    participant : Participant
    link : coupler.transports.Link
        Moves the fields (in-process queues, MPI, or a replayed recording).
    nsteps : int
    scheme : Scheme or str
    threads : int
        numba threads of this participant.
    out_dir : path-like, optional
        Run folder given to the participant.
    recorder : coupler.record.Recorder, optional
        Records this participant's writes.
    on_step : callable, optional
        Called with the step number after each step (progress).
    checkpoint_every : int
        Save a checkpoint into ``out_dir/checkpoints`` after each step ``s`` with
        ``(s + 1) % checkpoint_every == 0`` (:mod:`coupler.restart`); 0: never.
    restart : bool
        Continue from this participant's checkpoint in ``out_dir/checkpoints``.
    progress : bool
        :attr:`Context.progress`: the participant may report long work of its own.
    compute_lock : context manager, optional
        Held around every call into the participant (initialize, restore, advance,
        diagnostics, checkpoint, finalize): participants in threads of one process that must
        not compute at the same time share one (:func:`coupler.transports.inprocess.run_inprocess`
        under a threading layer that is not threadsafe); None: none.

    Returns
    -------
    Result

    Raises
    ------
    Interrupted
        The link refused to start a step (:meth:`Link.begin_step`: the run is being
        stopped, every participant at that step); with ``checkpoint_every`` the step was
        checkpointed first, so a restart continues from it.
    """
    role = participant.role
    apply_threads(threads)
    timings = {"exchange": 0.0}
    t_start = time.perf_counter()
    restored = None
    if checkpoint_every or restart:
        why = "--restart" if restart else "coupling.checkpoint_every"
        require_checkpointing([participant], why)
        if checkpoint_every and out_dir is None:
            raise CaseError("coupling.checkpoint_every: the checkpoints need a run folder")
    declarations = link.gather_declarations(participant.declare())
    plan = check_declarations(declarations, scheme)
    if restart:
        restored = load_restart(out_dir, role, plan, nsteps)
    link.setup(plan, nsteps)
    if recorder is not None:
        recorder.start(plan, nsteps, declarations,
                       restart_step=None if restored is None else restored.step)
    try:
        return _loop(participant, link, plan, nsteps, threads, out_dir, recorder, on_step,
                     timings, t_start, int(checkpoint_every), restored, progress,
                     contextlib.nullcontext() if compute_lock is None else compute_lock)
    finally:
        if recorder is not None:
            recorder.close()


def _loop(participant, link, plan, nsteps, threads, out_dir, recorder, on_step, timings, t_start,
          every=0, restored=None, progress=False, guard=contextlib.nullcontext()):
    role = participant.role
    first = 0 if restored is None else restored.step
    context = Context(role=role, nsteps=int(nsteps), scheme=plan.scheme, threads=int(threads),
                      out_dir=None if out_dir is None else Path(out_dir), plan=plan, link=link,
                      restart_step=None if restored is None else first,
                      progress=bool(progress))

    fields = timings.setdefault("fields", {})

    def write(name, step, array, receivers=None, record=True):
        t = time.perf_counter()
        if recorder is not None and record:
            recorder.write(name, step, array)
        if receivers is None:
            receivers = plan.receivers(name, step, nsteps)
            if receivers or link.wants_all:
                link.send(name, step, array, receivers)
        elif receivers:
            link.send(name, step, array, receivers)
        key = f"send {name}"
        fields[key] = fields.get(key, 0.0) + time.perf_counter() - t

    def read(name, src):
        t = time.perf_counter()
        a = link.recv(name, src)
        key = f"recv {name}"
        fields[key] = fields.get(key, 0.0) + time.perf_counter() - t
        return a

    t0 = time.perf_counter()
    init_in = {n: link.recv(n, INIT) for n in plan.init_inputs(role)}
    timings["exchange"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    with guard:
        init_out = participant.initialize(context, init_in)
    init_out = _check_outputs(plan, role, "initialize", init_out, plan.init_outputs(role))
    timings["initialize"] = time.perf_counter() - t0
    apply_threads(threads)  # numba may have been imported by initialize
    result = Result(role=role, first_step=first)
    t0 = time.perf_counter()
    for name, array in init_out.items():
        # a restart sends them only to the readers that read them inside initialize
        write(name, INIT, array, None if restored is None else init_receivers(plan, name, nsteps))
    timings["exchange"] += time.perf_counter() - t0
    if restored is not None:
        t0 = time.perf_counter()
        with guard:
            participant.restore_state(restored.arrays, restored.meta)
        timings["initialize"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        for name, array in restored.inflight.items():
            write(name, first - 1, array, inflight_receivers(plan, name, first, nsteps),
                  record=False)
        timings["exchange"] += time.perf_counter() - t0
        result.steps = list(restored.steps)
        result.diagnostics = {k: list(v) for k, v in restored.diagnostics.items()}
    if every:
        inflight = set(inflight_fields(plan, role))
        kept = {}
        timings["checkpoint"] = 0.0
    stages = plan.stages_of(role)
    for s in stages:
        timings[s] = 0.0
    warm_step = nsteps // 4 if nsteps >= 8 else -1
    last = {}  # the latest in-flight writes (references), for a checkpoint when stopped
    for step in range(first, nsteps):
        if not link.begin_step(step):
            with guard:
                _stop(participant, role, plan, step, first, every, out_dir, last, result)
        saving = every and (step + 1) % every == 0
        for stage in stages:
            t0 = time.perf_counter()
            inputs = {}
            for n in plan.inputs(role, stage):
                src = plan.source(n, role, step)
                inputs[n] = init_in[n] if src == INIT and n in init_in else read(n, src)
            t1 = time.perf_counter()
            try:
                with guard:
                    outputs = participant.advance(stage, step, inputs)
                outputs = _check_outputs(plan, role, stage, outputs, plan.outputs(role, stage))
            except Exception as exc:
                exc.add_note(f"in {role}.{stage} at step {step}")
                raise
            t2 = time.perf_counter()
            link.release(inputs)
            fields["release"] = fields.get("release", 0.0) + time.perf_counter() - t2
            for name, array in outputs.items():
                write(name, step, array)
                if every and name in inflight:
                    last[name] = array
                    if saving:
                        kept[name] = np.array(array, copy=True)
            t3 = time.perf_counter()
            timings[stage] += t2 - t1
            timings["exchange"] += (t1 - t0) + (t3 - t2)
        with guard:
            diag = participant.diagnostics(step)
        if diag:
            keys = [f"{role}.{k}" for k in diag]
            if result.diagnostics and keys != list(result.diagnostics):
                raise ContractError(f"{role}.diagnostics: keys at step {step} ({', '.join(keys)}) "
                                    f"differ from before ({', '.join(result.diagnostics)})")
            result.steps.append(step)
            for key, value in diag.items():
                result.diagnostics.setdefault(f"{role}.{key}", []).append(float(value))
        if saving:
            t0 = time.perf_counter()
            with guard:
                save_coupled(Path(out_dir) / CHECKPOINTS, role, plan.roles, step + 1,
                             participant, kept, result, plan.scheme.value)
            kept = {}
            timings["checkpoint"] += time.perf_counter() - t0
        if step + 1 == warm_step:
            result.warm = {"step": warm_step, "since_start_s": time.perf_counter() - t_start,
                           "loop": {k: (dict(v) if isinstance(v, dict) else v)
                                    for k, v in timings.items()},
                           "participant": dict(getattr(participant, "timings", None) or {})}
        if on_step is not None:
            on_step(step)
    with guard:
        summary = participant.finalize() or {}
    result.summary = {f"{role}.{k}": v for k, v in summary.items()}
    t0 = time.perf_counter()
    link.finish()
    timings["exchange"] += time.perf_counter() - t0
    timings["total"] = time.perf_counter() - t_start
    result.timings = timings
    return result


def _stop(participant, role, plan, done, first, every, out_dir, last, result):
    """Stop the loop before step ``done``; checkpoint that step when the run checkpoints and
    the loop has not just done so.  The in-flight writes are those of step ``done - 1``,
    unchanged since (the participant has not run again)."""
    saved = False
    if every and done > first and done % every:
        save_coupled(Path(out_dir) / CHECKPOINTS, role, plan.roles, done, participant,
                     {n: np.array(a, copy=True) for n, a in last.items()}, result,
                     plan.scheme.value)
        saved = True
    raise Interrupted(done, saved or bool(every and done > first))


def default_threads() -> int:
    """Cores available to this process."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


class RunTimeout(RuntimeError):
    """The run exceeded its time limit and every participant was stopped."""


class StopRequested(BaseException):
    """Raised in the launcher's main thread by its SIGINT/SIGTERM handler (like
    ``KeyboardInterrupt``, not an ``Exception``)."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        self.name = signal.Signals(signum).name
        super().__init__(self.name)


class RunInterrupted(RuntimeError):
    """A signal stopped the run; every participant was stopped.

    Attributes
    ----------
    signal : str
        ``"SIGINT"`` or ``"SIGTERM"``.
    exit_code : int
        ``128 + signal number``, the shell's convention.
    summary : dict
        What ``summary.json`` says about it (``"status": "interrupted"``).
    """

    def __init__(self, message: str, signal_name: str, exit_code: int, summary: dict):
        self.signal, self.exit_code, self.summary = signal_name, int(exit_code), summary
        super().__init__(message)


class ParticipantFailed(RuntimeError):
    """A participant of a coupled run failed; the run was stopped.

    Parameters
    ----------
    role : str
        The participant that failed first.
    message : str
        Its error (type and message, with where it happened).
    detail : str
        Its traceback, when known.
    """

    def __init__(self, role: str, message: str, detail: str = ""):
        self.role, self.message, self.detail = role, message, detail
        super().__init__(f"participant {role!r} failed: {message}")


def describe_exception(exc: BaseException) -> str:
    """``Type: message (notes)`` of an exception, on one line."""
    notes = "; ".join(getattr(exc, "__notes__", ()) or ())
    return f"{type(exc).__name__}: {exc}" + (f" ({notes})" if notes else "")
