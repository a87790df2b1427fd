"""In-process transport: every participant in one Python process, one thread each.

Fields move through queues (a copy per write, so a participant may reuse its
arrays).  The data dependencies of the contract fix every value, so the results
do not depend on thread timing and equal those of the MPI transport bitwise.
numba kernels compiled with ``nogil=True`` would overlap across participants (the solvers'
kernels are not, so far: they take turns on the GIL).
"""

from __future__ import annotations

import queue
import threading
import time

import numpy as np

from coupler.contract import Declaration
from coupler.participant import Aborted, ParticipantFailed, RunTimeout, describe_exception, \
    run_participant
from coupler.transports.base import Link

POLL_S = 0.05


class Hub:
    """The shared state of one in-process run: queues, declarations, the abort flag."""

    def __init__(self, roles):
        self.roles = tuple(roles)
        self.declarations: dict[str, Declaration] = {}
        self.barrier = threading.Barrier(len(self.roles))
        self.queues: dict[tuple, queue.Queue] = {}
        self.lock = threading.Lock()
        self.abort = threading.Event()
        self.failure: tuple | None = None

    def queue(self, name: str, role: str) -> queue.Queue:
        """The queue of field ``name`` to reader ``role``."""
        with self.lock:
            return self.queues.setdefault((name, role), queue.Queue())

    def fail(self, role: str, exc: BaseException) -> None:
        """Record the first real failure and stop every participant."""
        with self.lock:
            if self.failure is None and not isinstance(exc, Aborted):
                self.failure = (role, exc)
        self.abort.set()
        self.barrier.abort()


class ThreadLink(Link):
    """One participant's end of an in-process run."""

    def __init__(self, hub: Hub, role: str):
        self.hub, self.role = hub, role

    def gather_declarations(self, declaration):
        self.hub.declarations[self.role] = declaration
        try:
            self.hub.barrier.wait()
        except threading.BrokenBarrierError:
            raise Aborted("another participant failed") from None
        return [self.hub.declarations[r] for r in self.hub.roles]

    def send(self, name, step, array, receivers):
        for role in receivers:
            self.hub.queue(name, role).put((step, np.array(array, copy=True)))

    def recv(self, name, step):
        q = self.hub.queue(name, self.role)
        while True:
            if self.hub.abort.is_set():
                raise Aborted("another participant failed")
            try:
                got, array = q.get(timeout=POLL_S)
            except queue.Empty:
                continue
            if got != step:
                raise RuntimeError(f"{name}: {self.role} expected the write of step {step}, "
                                   f"got step {got} (routing error)")
            return array


def run_inprocess(participants, nsteps, scheme="serial", *, threads=None, out_dir=None,
                  recorders=None, on_step=None, grace_s: float = 5.0,
                  timeout_s: float | None = None, checkpoint_every: int = 0,
                  restart: bool = False) -> list:
    """Run participants coupled in this process.

    Parameters
    ----------
    participants : list of Participant
        One per role present.
    nsteps : int
    scheme : Scheme or str
    threads : dict, optional
        ``{role: threads}``.
    out_dir : path-like, optional
    recorders : dict, optional
        ``{role: Recorder}``.
    on_step : callable, optional
        Progress callback, called by the first participant after each step.
    grace_s : float
        After a failure, how long to wait for the other participants to stop.
    timeout_s : float, optional
        Watchdog: stop every participant after this many seconds.
    checkpoint_every : int
        Checkpoint every participant each this many steps into ``out_dir``; 0: never.
    restart : bool
        Continue from the checkpoints in ``out_dir`` (:mod:`coupler.restart`).

    Returns
    -------
    list of Result
        In the order of ``participants``.

    Raises
    ------
    ParticipantFailed
        The first participant's error (the original exception is its cause).
    RunTimeout
        The watchdog fired.
    """
    roles = [p.role for p in participants]
    hub = Hub(roles)
    results: dict[str, object] = {}
    threads = threads or {}
    recorders = recorders or {}

    def body(p, first):
        try:
            results[p.role] = run_participant(
                p, ThreadLink(hub, p.role), nsteps, scheme, threads=threads.get(p.role, 1),
                out_dir=out_dir, recorder=recorders.get(p.role),
                on_step=on_step if first else None, checkpoint_every=checkpoint_every,
                restart=restart)
        except BaseException as exc:
            hub.fail(p.role, exc)

    workers = [threading.Thread(target=body, args=(p, i == 0), name=f"coupler-{p.role}",
                                daemon=True) for i, p in enumerate(participants)]
    for w in workers:
        w.start()
    t0 = time.monotonic()
    timed_out = False
    try:
        while any(w.is_alive() for w in workers):
            if timeout_s and time.monotonic() - t0 > timeout_s:
                timed_out = True
                hub.abort.set()
                hub.barrier.abort()
            if hub.abort.is_set():
                deadline = time.monotonic() + grace_s
                for w in workers:
                    w.join(max(0.0, deadline - time.monotonic()))
                break
            workers[0].join(POLL_S)
    except KeyboardInterrupt:
        hub.abort.set()
        hub.barrier.abort()
        raise
    if timed_out and hub.failure is None:
        raise RunTimeout(f"coupled run stopped after {timeout_s} s (coupling.timeout_s)")
    if hub.failure is not None:
        role, exc = hub.failure
        raise ParticipantFailed(role, describe_exception(exc)) from exc
    if hub.abort.is_set():
        raise ParticipantFailed("?", "aborted")
    return [results[r] for r in roles]
