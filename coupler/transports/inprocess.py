"""In-process transport: every participant in one Python process, one thread each.

Fields move through queues (a copy per write, so a participant may reuse its
arrays).  The data dependencies of the contract fix every value, so the results
do not depend on thread timing and equal those of the MPI transport bitwise.
The solvers' numba kernels are compiled with ``nogil=True``, so participants compute at the
same time on different cores. Parallel kernels launched from several threads at once need a
threadsafe numba threading layer (omp or tbb); under ``workqueue``, numba's fallback where
neither library loads, such launches abort the process, so the participants then take turns
(one lock around every call into them: :func:`parallel_launch_is_threadsafe`).
"""

from __future__ import annotations

import queue
import threading
import time

import numba
import numpy as np
from numba.np.ufunc import parallel as numba_parallel

from coupler.contract import Declaration
from coupler.participant import Aborted, Interrupted, ParticipantFailed, RunTimeout, \
    StopRequested, describe_exception, run_participant
from coupler.transports.base import Link

POLL_S = 0.05


def parallel_launch_is_threadsafe() -> bool:
    """Whether the numba threading layer this process uses lets several Python threads launch
    parallel kernels at once: every layer but ``workqueue`` (numba's documentation, "Selecting
    a threading layer for safe parallel execution"). The layer is the one numba picks at its
    first parallel launch (``NUMBA_THREADING_LAYER``, else tbb, omp, workqueue, the first that
    loads), started here if no kernel has started it yet."""
    numba_parallel._launch_threads()  # idempotent: starts the layer numba would start anyway
    return numba.threading_layer() != "workqueue"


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
        self.started: dict[str, int] = {}
        self.stop_at: int | None = None
        self.stopped: dict[str, Interrupted] = {}

    def begin_step(self, role: str, step: int) -> bool:
        """Record that ``role`` starts ``step``, unless the run stops before it."""
        with self.lock:
            if self.stop_at is not None and step >= self.stop_at:
                return False
            self.started[role] = step
            return True

    def request_stop(self) -> int:
        """Stop every participant at one step: after the step the furthest of them has
        started (it completes it, the others catch up; each checkpoints there)."""
        with self.lock:
            if self.stop_at is None:
                self.stop_at = max(self.started.values(), default=-1) + 1
            return self.stop_at

    def queue(self, name: str, role: str) -> queue.Queue:
        """The queue of field ``name`` to reader ``role``."""
        with self.lock:
            return self.queues.setdefault((name, role), queue.Queue())

    def fail(self, role: str, exc: BaseException) -> None:
        """Record the first real failure and stop every participant."""
        if isinstance(exc, Interrupted):
            with self.lock:
                self.stopped[role] = exc
            return
        with self.lock:
            if self.failure is None and not isinstance(exc, Aborted):
                self.failure = (role, exc)
        self.abort.set()
        self.barrier.abort()


class ThreadLink(Link):
    """One participant's end of an in-process run."""

    def __init__(self, hub: Hub, role: str):
        self.hub, self.role = hub, role

    def begin_step(self, step):
        return self.hub.begin_step(self.role, step)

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
                  restart: bool = False, progress: bool = False) -> list:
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
        Progress callback, called with each step once every participant has completed it.
    grace_s : float
        After a failure, how long to wait for the other participants to stop.
    timeout_s : float, optional
        Watchdog: stop every participant after this many seconds.
    checkpoint_every : int
        Checkpoint every participant each this many steps into ``out_dir``; 0: never.
    restart : bool
        Continue from the checkpoints in ``out_dir`` (:mod:`coupler.restart`).
    progress : bool
        Participants may report long work of their own (the flow's spin-up) on stderr.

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
    StopRequested, KeyboardInterrupt
        Raised in the calling thread by a signal: every participant is stopped at one
        step (:meth:`Hub.request_stop`) and, when the run checkpoints, checkpoints it;
        re-raised once they have stopped (at most ``grace_s`` later).
    """
    roles = [p.role for p in participants]
    hub = Hub(roles)
    compute_lock = None if parallel_launch_is_threadsafe() else threading.Lock()
    results: dict[str, object] = {}
    threads = threads or {}
    recorders = recorders or {}

    done, shown = {}, [-1]

    def stepped(role, step):
        # progress follows the participant furthest behind: the run ends with it
        with hub.lock:
            done[role] = step
            low = min(done.values()) if len(done) == len(roles) else -1
            new = low > shown[0]
            if new:
                shown[0] = low
        if new:
            on_step(low)

    def body(p, first):
        try:
            results[p.role] = run_participant(
                p, ThreadLink(hub, p.role), nsteps, scheme, threads=threads.get(p.role, 1),
                out_dir=out_dir, recorder=recorders.get(p.role),
                on_step=None if on_step is None else (lambda s, r=p.role: stepped(r, s)),
                checkpoint_every=checkpoint_every, restart=restart, progress=progress,
                compute_lock=compute_lock)
        except BaseException as exc:
            hub.fail(p.role, exc)

    workers = [threading.Thread(target=body, args=(p, i == 0), name=f"coupler-{p.role}",
                                daemon=True) for i, p in enumerate(participants)]
    for w in workers:
        w.start()
    t0 = time.monotonic()
    timed_out = False
    stop = None
    try:
        try:
            while any(w.is_alive() for w in workers):
                if timeout_s and time.monotonic() - t0 > timeout_s:
                    timed_out = True
                    hub.request_stop()
                    break
                if hub.abort.is_set():
                    break
                workers[0].join(POLL_S)
        except (StopRequested, KeyboardInterrupt) as exc:
            stop = exc
            hub.request_stop()
        # stopping: every participant completes the agreed step (and checkpoints it)
        deadline = time.monotonic() + grace_s
        for w in workers:
            w.join(max(0.0, deadline - time.monotonic()))
    except (StopRequested, KeyboardInterrupt):  # a second signal: do not wait any longer
        pass
    finally:
        if any(w.is_alive() for w in workers):
            hub.abort.set()
            hub.barrier.abort()
    if hub.failure is not None:
        role, exc = hub.failure
        raise ParticipantFailed(role, describe_exception(exc)) from exc
    if stop is not None and len(results) < len(roles):  # else the run ended first
        stop.step = hub.stop_at
        stop.running = [w.name for w in workers if w.is_alive()]
        raise stop
    if timed_out:
        exc = RunTimeout(f"coupled run stopped after {timeout_s} s (coupling.timeout_s)")
        exc.step = hub.stop_at
        exc.running = [w.name for w in workers if w.is_alive()]
        raise exc
    if hub.abort.is_set() or hub.stopped:
        raise ParticipantFailed("?", "aborted")
    return [results[r] for r in roles]
