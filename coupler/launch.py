"""Launching a coupled run: only the participants the scene needs, each with its threads.

:func:`run_case` validates the run folder, writes the resolved case, then either
runs every participant in this process (:mod:`coupler.transports.inprocess`) or
starts one process per participant through the ``mpiexec`` next to
``sys.executable`` (the mpich wheel's), MPMD::

    mpiexec -n 1 -env NUMBA_NUM_THREADS 1 ... python -m mpi4py -m coupler participant flow CASE --out DIR
          : -n 1 ... membrane ... : -n 1 ... transport ...

A participant that fails writes ``failed.<role>.txt`` and aborts the MPI job, so
every process stops at once (a crash in native code leaves its traceback in
``fatal.<role>.txt`` through :mod:`faulthandler`, and mpiexec stops the others); :func:`run_case` then raises
:class:`~coupler.participant.ParticipantFailed` with that participant's error.
``coupling.timeout_s`` (or ``timeout_s=``) is a watchdog on the whole job.

The launcher owns the run: SIGINT and SIGTERM stop every participant at one agreed step
(checkpointed when the run checkpoints), the summary says ``"status": "interrupted"`` and
:class:`~coupler.participant.RunInterrupted` carries the exit code; mpiexec gets
``PR_SET_PDEATHSIG`` and each MPI participant exits when the launcher's pid is gone, and
mpiexec's session is killed on any way out of :func:`run_case`.  Each MPI participant
reports its state in ``.participant.<role>.json``, so one that dies without an error is
named with its last report.

``coupling.checkpoint_every`` makes every participant checkpoint itself, and
``restart=True`` (``--restart``) continues a run from its checkpoints in the same
folder (:mod:`coupler.restart`): the folder is checked first and nothing of the
earlier run is removed before the checks pass (only its failure reports then).

At the end (:func:`finish_run`) the diagnostics of every participant go into one
time series ``DIR/run.h5`` (group ``diagnostics/``, names ``<role>.<quantity>``),
``summary.json`` gets the final values, the timings and the run's set-up, and
``plots/<role>.png`` shows the time series.
"""

from __future__ import annotations

import argparse
import ctypes
import faulthandler
import json
import math
import os
import re
import signal
import subprocess
import sys
import threading
import time
import traceback
from pathlib import Path

import numpy as np

from coupler.config import CoupledCase, TransportKind, load_case
from coupler.contract import check_declarations
from coupler.participant import Interrupted, ParticipantFailed, RunInterrupted, RunTimeout, \
    StopRequested, describe_exception, require_checkpointing, run_participant
from coupler.record import Recorder, Recording
from coupler.registry import create
from coupler.restart import CHECKPOINTS, PENDING, check_restart, prepare_restart
from coupler.transports.inprocess import run_inprocess
from coupler.transports.replay import run_replay
from runtime.checkpoint import LOCK, read_manifest
from runtime.errors import CaseError, InstabilityError
from runtime.output import RunWriter, check_run_dir, prepare_run_dir, recover_output, \
    write_resolved_case, write_summary
from runtime.progress import Progress

__all__ = ["run_case", "replay_case", "mpiexec", "mpi_command", "participant_env", "finish_run",
           "coupled_main", "worker_main", "RunTimeout", "RunInterrupted", "run_processes",
           "LAUNCHER_PID", "HEARTBEAT_S"]

LAUNCHER_PID = "COUPLER_LAUNCHER_PID"
"""Environment variable giving the MPI participants the launcher's pid: a participant whose
launcher has gone (even by ``kill -9``) exits within :data:`WATCH_S`."""

HEARTBEAT_S = "COUPLER_HEARTBEAT_S"
"""Environment variable: the shortest interval between two reports of an MPI participant in
``.participant.<role>.json`` (default 0.5 s; 0: after every step)."""

STOP_FILE = ".stop"
"""Written into the run folder by the launcher to ask the MPI participants to stop."""

STOP_GRACE_S = 3.5
"""How long the launcher waits for the participants to stop at the agreed step (and
checkpoint it) after a signal or the timeout; then it ends them."""

WATCH_S = 0.2
"""How often a participant checks that its launcher is alive, the launcher its participants."""

THREAD_VARIABLES = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS",
                    "MKL_NUM_THREADS")


def mpiexec() -> Path:
    """The ``mpiexec`` installed next to this Python (the mpich wheel's).

    Raises
    ------
    CaseError
        If there is none (then use ``--transport inprocess``).
    """
    path = Path(sys.executable).parent / "mpiexec"
    if not path.exists():
        raise CaseError(f"--transport mpi: no mpiexec next to {sys.executable} "
                        "(install the mpich wheel, or use --transport inprocess)")
    return path


def participant_env(threads: int, numba_cap: int | None = None) -> dict:
    """Environment variables that cap one participant process at ``threads`` threads
    (numba's at ``numba_cap`` when given: the flow's spin-up, :meth:`CoupledCase.
    process_threads`; the participant sets its own count below it)."""
    env = {v: str(threads) for v in THREAD_VARIABLES}
    if numba_cap is not None:
        env["NUMBA_NUM_THREADS"] = str(max(threads, numba_cap))
    return env


def mpi_command(case: CoupledCase, out_dir, transfer: str | None = None,
                steps: int | None = None, quiet: bool = False, restart: bool = False) -> list:
    """The MPMD ``mpiexec`` command line of ``case`` (one block per participant present)."""
    threads, caps = case.threads(), case.process_threads()
    cmd = [str(mpiexec())]
    for i, role in enumerate(case.roles):
        if i:
            cmd.append(":")
        cmd += ["-n", "1"]
        for k, v in participant_env(threads[role], caps[role]).items():
            cmd += ["-env", k, v]
        cmd += [sys.executable, "-m", "mpi4py", "-m", "coupler", "participant", role,
                case.path, "--out", str(out_dir)]
        if steps is not None:
            cmd += ["--steps", str(steps)]
        if transfer is not None:
            cmd += ["--transfer", transfer]
        if quiet:
            cmd.append("--quiet")
        if restart:
            cmd.append("--restart")
    return cmd


def _recorders(case: CoupledCase, out_dir):
    k = case.coupling.record_every
    if not k or out_dir is None:
        return {}
    return {r: Recorder(Path(out_dir) / "interface", r, k) for r in case.roles}


def run_case(case: CoupledCase, out_dir, *, transport: str | None = None, force: bool = False,
             transfer: str | None = None, timeout_s: float | None = None,
             progress: bool = True, capture: bool = False, restart: bool = False) -> dict:
    """Run a coupled case into ``out_dir``; return the summary.

    Parameters
    ----------
    case : CoupledCase
    out_dir : path-like
        Run folder; refused if it holds an earlier run unless ``force`` (or ``restart``).
    transport : {"inprocess", "mpi"}, optional
        Overrides ``coupling.transport``.
    transfer : {"auto", "shared", "messages"}, optional
        Overrides ``coupling.transfer`` (MPI only).
    timeout_s : float, optional
        Overrides ``coupling.timeout_s``.
    progress : bool
        Progress with the time left on stderr.
    capture : bool
        MPI: capture the participants' output (returned in the summary's
        ``"log"``, or in the error) instead of passing it through.
    restart : bool
        Continue the run in ``out_dir`` from its checkpoints
        (:func:`coupler.restart.check_restart` says what is refused); the run's
        outputs are then those of the whole run, step 0 to ``coupling.steps``.

    Raises
    ------
    CaseError
        Before anything is written: a refused run folder, no mpiexec, or a
        participant's table refused by its adapter, or a contract mismatch
        between the declarations (each participant is built and declares here
        first), a participant that cannot be checkpointed with
        ``checkpoint_every > 0`` or ``restart``, or a refused restart.
    ParticipantFailed
        A participant failed; all were stopped.
    RunTimeout
        The watchdog fired.
    """
    kind = TransportKind(transport or case.coupling.transport)
    if restart:
        check_restart(case, out_dir, force)
    else:
        check_run_dir(out_dir, force)
    if kind is TransportKind.MPI:
        mpiexec()
    participants = [create(r, case) for r in case.roles]
    check_declarations([p.declare() for p in participants], case.coupling.scheme)
    if case.coupling.checkpoint_every or restart:
        require_checkpointing(participants,
                              "--restart" if restart else "coupling.checkpoint_every")
    out = prepare_restart(out_dir) if restart else prepare_run_dir(out_dir, force)
    write_resolved_case(out, case)
    limit = case.coupling.timeout_s if timeout_s is None else timeout_s
    if kind is TransportKind.INPROCESS:
        return _run_inprocess(case, participants, out, progress, limit, restart)
    del participants
    return _run_mpi(case, out, transfer or case.coupling.transfer.value, limit, capture,
                    not progress, restart)


class _Signals:
    """While the run goes, SIGINT and SIGTERM raise :class:`StopRequested` in the main
    thread (the launcher then stops every participant); :meth:`quiet` makes later signals
    only counted, so that the final writing is not broken off."""

    def __init__(self):
        self.old = {}
        self.count = 0

    def _raise(self, signum, frame):
        self.count += 1
        raise StopRequested(signum)

    def _note(self, signum, frame):
        self.count += 1

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self.old[sig] = signal.signal(sig, self._raise)
        return self

    def quiet(self):
        for sig in self.old:
            signal.signal(sig, self._note)

    def __exit__(self, *exc):
        for sig, handler in self.old.items():
            signal.signal(sig, handler)


def _startup_text(case, restart: bool) -> str:
    text = "starting " + ", ".join(case.roles)
    flow = case.sections.get("flow") or {}
    spinup = int(flow.get("spinup_steps", 0) or 0)
    coarse = int(flow.get("spinup_coarse", 0) or 0)
    if spinup and not restart:
        text += (f" (the flow spins up alone first: {spinup // 2} steps on the half-resolution "
                 f"lattice, then {coarse} here)" if coarse else
                 f" (the flow spins up alone for {spinup} steps first)")
    return text


def _checkpoint_step(out: Path, roles) -> int | None:
    """The step of the last complete set of checkpoints in ``out``, or None."""
    entries = read_manifest(out / CHECKPOINTS)
    steps = {entries.get(r, {}).get("step") for r in roles}
    return steps.pop() if len(steps) == 1 and None not in steps else None


def _clean_after_stop(out: Path) -> None:
    """Leave only complete files: each output's spare copy and empty crash reports removed."""
    names = {p.name[1:-len(".h5.spare")] for p in out.glob(".*.h5.spare")}
    names |= {p.name[1:-len(".h5.prev")] for p in out.glob(".*.h5.prev")}
    for name in sorted(names):
        recover_output(out, name)
    for p in out.glob("fatal.*.txt"):
        if not p.stat().st_size:
            p.unlink()
    for p in out.glob(".participant.*.json*"):
        p.unlink(missing_ok=True)
    (out / STOP_FILE).unlink(missing_ok=True)
    clean_checkpoints(out)


def clean_checkpoints(out) -> None:
    """Remove the lock file and an empty ``.pending`` folder of ``out/checkpoints`` (call it
    when no participant runs any more)."""
    ckpt = Path(out) / CHECKPOINTS
    (ckpt / LOCK).unlink(missing_ok=True)
    try:
        (ckpt / PENDING).rmdir()
    except OSError:
        pass


def _stopped(out: Path, case, why: str, exit_code: int, info: dict, reached=None,
             kind: type = RunInterrupted):
    """Write the summary of a run stopped by a signal or the timeout; return the error."""
    _clean_after_stop(out)
    ckpt = _checkpoint_step(out, case.roles)
    summary = {"status": "interrupted",
               "reason": f"timeout after {why} s" if kind is RunTimeout else why, "roles": list(case.roles),
               "steps": case.coupling.steps, **info, "reached_step": reached,
               "checkpoint_step": ckpt}
    write_summary(out, summary)
    at = f" after step {reached} of {case.coupling.steps}" if reached is not None else ""
    more = (f"last checkpoint at step {ckpt} (continue with --restart)" if ckpt is not None
            else "no complete checkpoint yet" if case.coupling.checkpoint_every
            else "no checkpoints (coupling.checkpoint_every = 0)")
    head = (f"coupled run stopped after {why} s (coupling.timeout_s)" if kind is RunTimeout
            else f"coupled run stopped by {why}")
    msg = f"{head}{at}; outputs in {out} readable up to their last frame, {more}"
    if kind is RunTimeout:
        return RunTimeout(msg)
    return RunInterrupted(msg, why, exit_code, summary)


def _failed(out: Path, case, exc: ParticipantFailed, info: dict) -> None:
    _clean_after_stop(out)
    write_summary(out, {"status": "failed", "error": str(exc), "failed_role": exc.role,
                        "roles": list(case.roles), "steps": case.coupling.steps, **info,
                        "checkpoint_step": _checkpoint_step(out, case.roles)})


def _run_inprocess(case, participants, out, progress, limit, restart=False):
    n = case.coupling.steps
    first = _checkpoint_step(out, case.roles) if restart else 0
    bar = Progress(n, "coupled run", enabled=progress, start=first or 0)
    bar.phase(_startup_text(case, restart))
    t0 = time.perf_counter()
    info = {"transport": "inprocess"}
    report = _Report(out, "run", n)

    def on_step(s):
        bar.update(s + 1)
        report.step(s + 1)

    with _Signals() as signals:
        try:
            results = run_inprocess(participants, n, case.coupling.scheme,
                                    threads=case.threads(), out_dir=out,
                                    recorders=_recorders(case, out),
                                    on_step=on_step, timeout_s=limit or None,
                                    grace_s=STOP_GRACE_S,
                                    checkpoint_every=case.coupling.checkpoint_every,
                                    restart=restart, progress=progress)
        except (StopRequested, KeyboardInterrupt) as exc:
            signals.quiet()
            bar.close("interrupted")
            sig = exc if isinstance(exc, StopRequested) else StopRequested(signal.SIGINT)
            info["wall_s"] = time.perf_counter() - t0
            err = _stopped(out, case, sig.name, 128 + sig.signum, info,
                           getattr(exc, "step", None))
            err.running = getattr(exc, "running", [])
            raise err from None
        except RunTimeout as exc:
            signals.quiet()
            bar.close("timed out")
            info["wall_s"] = time.perf_counter() - t0
            err = _stopped(out, case, limit, 1, info, getattr(exc, "step", None), RunTimeout)
            err.running = getattr(exc, "running", [])
            raise err from None
        except ParticipantFailed as exc:
            signals.quiet()
            bar.close("failed")
            _failed(out, case, exc, {**info, "wall_s": time.perf_counter() - t0})
            raise
        signals.quiet()
        bar.close()
        report.path.unlink(missing_ok=True)
        info["wall_s"] = time.perf_counter() - t0
        if restart:
            info["restarted_from"] = results[0].first_step
        bar.phase("writing run.h5, summary.json" + (" and plots" if case.coupling.plots else ""))
        return finish_run(out, case, results, info)


def _failure(out: Path) -> ParticipantFailed | None:
    files = sorted((p for p in out.glob("failed.*.txt") if p.stat().st_size),
                   key=lambda p: p.stat().st_mtime)
    if files:
        head, _, detail = files[0].read_text().partition("\n")
        return ParticipantFailed(files[0].name.split(".")[1], head, detail)
    fatal = [p for p in sorted(out.glob("fatal.*.txt")) if p.stat().st_size]
    if fatal:
        text = fatal[0].read_text()
        return ParticipantFailed(fatal[0].name.split(".")[1],
                                 "crashed: " + text.strip().splitlines()[0], text)
    return None


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs: not a zombie (dead, not yet reaped) and not exiting
    (``PF_EXITING``, set as soon as a killed process starts to exit, before its files are
    closed and its partners can notice)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rpartition(")")[2].split()
            return fields[0] not in ("Z", "X") and not int(fields[6]) & 0x4
    except FileNotFoundError:
        return False
    except OSError:
        try:
            os.kill(pid, 0)
            return True
        except ProcessLookupError:
            return False
        except PermissionError:
            return True


def _reports(out: Path) -> dict:
    """``{role: report}`` of the MPI participants (``.participant.<role>.json``)."""
    found = {}
    for p in out.glob(".participant.*.json"):
        try:
            found[p.name.split(".")[2]] = json.loads(p.read_text())
        except (OSError, ValueError):
            pass
    return found


def run_processes(launcher_pid: int) -> list:
    """Pids of the processes started for the run of the launcher ``launcher_pid`` (mpiexec,
    its proxies and the participants: they carry :data:`LAUNCHER_PID` in their environment)."""
    mark = f"{LAUNCHER_PID}={launcher_pid}".encode()
    pids = []
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == launcher_pid:
            continue
        try:
            with open(f"/proc/{d}/environ", "rb") as fh:
                if mark in fh.read().split(b"\0") and _alive(int(d)):
                    pids.append(int(d))
        except OSError:
            pass
    return pids


def _describe_report(r: dict) -> str:
    ago = time.time() - float(r.get("time", time.time()))
    return f"{r.get('message', r.get('state', '?'))} ({ago:.1f} s before it ended)"


def _pdeathsig():  # pragma: no cover - runs in the child between fork and exec
    """mpiexec gets SIGKILL when the launcher dies, however it dies (Linux)."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _kill_run(proc, out: Path) -> None:
    """SIGKILL mpiexec's session and every participant; wait until all have gone (2 s)."""
    pids = [p for p in run_processes(os.getpid())]
    pids += [int(r["pid"]) for r in _reports(out).values() if "pid" in r]
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass
    for pid in set(pids):
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.02)
    try:
        proc.wait(max(0.0, deadline - time.monotonic()) + 0.5)
    except subprocess.TimeoutExpired:
        pass


_BANNER = (b"=", b"YOUR APPLICATION TERMINATED", b"This typically refers",
           b"Please see the FAQ")


def _relay(stream, chunks: list, bad: list, echo: bool) -> None:
    """Keep mpiexec's output (and pass it on to stderr when ``echo``, without the banner it
    prints when a process dies: the launcher says it in one line); note in ``bad`` the pid
    that banner names."""
    for line in iter(stream.readline, b""):
        chunks.append(line)
        m = re.search(rb"PID (\d+) RUNNING AT", line)
        if m and not bad:
            bad.append(int(m.group(1)))
        if echo and not line.startswith(_BANNER) and line.strip():
            sys.stderr.buffer.write(line)
            sys.stderr.flush()


def _stop_mpi(proc, out: Path, case, signals) -> None:
    """Ask the participants to stop (``DIR/.stop``): they agree on a step, complete it and
    checkpoint it (:meth:`coupler.transports.mpi.MPILink.begin_step`); end them once all
    have, after :data:`STOP_GRACE_S` or at a second signal, whichever comes first."""
    (out / STOP_FILE).write_text("stop\n")
    deadline = time.monotonic() + STOP_GRACE_S
    count = signals.count
    while proc.poll() is None and time.monotonic() < deadline and signals.count == count:
        states = [r.get("state") for r in _reports(out).values()]
        if len(states) == len(case.roles) and all(s in ("stopped", "done") for s in states):
            break
        time.sleep(0.02)
    _kill_run(proc, out)


def _run_mpi(case, out, transfer, limit, capture, quiet=False, restart=False):
    cmd = mpi_command(case, out, transfer, steps=case.coupling.steps, quiet=quiet,
                      restart=restart)
    t0 = time.perf_counter()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PMI_", "HYDI_", "HYDRA_"))}
    env[LAUNCHER_PID] = str(os.getpid())
    for p in out.glob(".participant.*.json"):
        p.unlink()
    (out / STOP_FILE).unlink(missing_ok=True)
    info = {"transport": "mpi", "transfer": transfer}
    chunks: list[bytes] = []
    with _Signals() as signals:
        proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                start_new_session=True, env=env, preexec_fn=_pdeathsig)
        bad = []  # pids mpiexec names in its report of a process that died
        reader = threading.Thread(target=_relay, args=(proc.stdout, chunks, bad, not capture),
                                  daemon=True)
        reader.start()
        died = None  # (role, report) of the first participant seen dead
        try:
            while proc.poll() is None:
                if limit and time.perf_counter() - t0 > limit:
                    signals.quiet()
                    _stop_mpi(proc, out, case, signals)
                    info["wall_s"] = time.perf_counter() - t0
                    raise _stopped(out, case, limit, 1, info,
                                   _reached(out), RunTimeout) from None
                if died is None:
                    gone = [(role, r) for role, r in _reports(out).items()
                            if r.get("state") not in ("done", "stopped")
                            and not _alive(int(r["pid"]))]
                    if gone:  # several at once: mpiexec's banner says which one was first
                        died = gone[0] if len(gone) == 1 else False
                time.sleep(0.005)
        except StopRequested as exc:
            signals.quiet()
            _stop_mpi(proc, out, case, signals)
            if not (proc.returncode == 0 and _completed(out)):  # else the run ended first
                info["wall_s"] = time.perf_counter() - t0
                raise _stopped(out, case, exc.name, 128 + exc.signum, info,
                               _reached(out)) from None
        finally:
            signals.quiet()
            if proc.poll() is None:  # however the launcher leaves, the run goes with it
                _kill_run(proc, out)
        reader.join(2.0)
    log = b"".join(chunks).decode(errors="replace")
    if proc.returncode != 0:
        failed = _failure(out)
        if failed is None:
            reports = _reports(out)
            named = [(r, rep) for r, rep in reports.items() if bad and rep.get("pid") == bad[0]]
            if not died and named:
                died = named[0]
            if not died:
                died = next(((r, rep) for r, rep in _reports(out).items()
                             if rep.get("state") != "done"), None)
            if died is None:
                raise RuntimeError(f"mpiexec exited with code {proc.returncode}: a participant "
                                   "ended without reporting an error (killed, or exited from "
                                   f"native code)\n{log[-4000:]}")
            role, r = died
            failed = ParticipantFailed(role, f"process {r.get('pid')} died without reporting an "
                                             "error (killed by a signal, or a crash in native "
                                             f"code); its last report: {_describe_report(r)}",
                                       log[-4000:])
        failed.log = log
        _failed(out, case, failed, {**info, "wall_s": time.perf_counter() - t0})
        raise failed
    for p in out.glob(".participant.*.json"):
        p.unlink(missing_ok=True)
    summary = _read_json(out / "summary.json")
    summary["wall_s_launcher"] = time.perf_counter() - t0
    if capture:
        summary["log"] = log
    return summary


def _completed(out: Path) -> bool:
    try:
        return _read_json(out / "summary.json").get("status") == "completed"
    except (OSError, ValueError):
        return False


def _reached(out: Path) -> int | None:
    steps = [r.get("step") for r in _reports(out).values() if r.get("step") is not None]
    return min(steps) if steps else None


def _read_json(path):
    return json.loads(Path(path).read_text())


class _Report:
    """This participant's last report, ``DIR/.participant.<role>.json`` (pid, state, step),
    rewritten atomically at most every :data:`HEARTBEAT_S` (and at each change of state):
    the launcher names from it a participant that died without reporting an error."""

    def __init__(self, out: Path, role: str, nsteps: int):
        self.path = out / f".participant.{role}.json"
        self.tmp = out / f".participant.{role}.json.tmp"
        self.role, self.nsteps = role, nsteps
        self.every = float(os.environ.get(HEARTBEAT_S, "0.5"))
        self.last = 0.0
        self.state = None

    def __call__(self, state: str, message: str, step: int | None = None) -> None:
        now = time.time()
        if state == self.state and now - self.last < self.every:
            return
        self.state, self.last = state, now
        try:
            self.tmp.write_text(json.dumps({"role": self.role, "pid": os.getpid(),
                                            "state": state, "step": step, "time": now,
                                            "message": message}))
            os.replace(self.tmp, self.path)
        except OSError:
            pass

    def step(self, done: int) -> None:
        self(f"step", f"completed step {done} of {self.nsteps}", done)


def _watch_launcher(out: Path):
    """A daemon thread: exit this process when the launcher that started the run has gone
    (mpiexec then stops the other participants); when the launcher asks the run to stop
    (``DIR/.stop``), tell the link (:data:`coupler.transports.mpi.STOP_REQUESTED`)."""
    pid = int(os.environ.get(LAUNCHER_PID, "0") or 0)
    if pid <= 0:
        return
    # the MPI transport imported on use: it initialises MPI (0.1 s), not wanted in serial runs
    from coupler.transports.mpi import STOP_REQUESTED

    def watch():
        while _alive(pid):
            if not STOP_REQUESTED.is_set() and (out / STOP_FILE).exists():
                STOP_REQUESTED.set()
            time.sleep(WATCH_S / 2 if STOP_REQUESTED.is_set() else WATCH_S)
        os._exit(1)

    threading.Thread(target=watch, name="coupler-watch-launcher", daemon=True).start()


def worker_main(role: str, case_path, out_dir, steps: int | None = None,
                transfer: str | None = None, quiet: bool = False, restart: bool = False) -> int:
    """One MPI participant process (``python -m mpi4py -m coupler participant ...``).

    On any error it writes ``failed.<role>.txt`` into ``out_dir`` and aborts the
    whole MPI job.  ``restart``: continue from its checkpoint (the launcher has
    checked the folder, :func:`run_case`).  Started by the launcher, it reports its
    state in ``.participant.<role>.json`` and exits when the launcher has gone.
    """
    # MPI imported on use: its import initialises MPI (0.1 s), not wanted in serial runs
    from mpi4py import MPI

    from coupler.transports.mpi import MPILink

    out = Path(out_dir)
    world = MPI.COMM_WORLD
    _watch_launcher(out)
    fatal = open(out / f"fatal.{role}.txt", "w")
    faulthandler.enable(file=fatal)
    report = None
    try:
        case = load_case(case_path, steps=steps)
        n = case.coupling.steps
        report = _Report(out, role, n)
        report("starting", "starting")
        link = MPILink(role, transfer or case.coupling.transfer.value)
        participant = create(role, case)
        first = _checkpoint_step(out, case.roles) if restart else 0
        bar = Progress(n, "coupled run", enabled=world.rank == 0 and not quiet, start=first or 0)
        bar.phase(_startup_text(case, restart))
        report("initializing", "initializing")
        rec = _recorders(case, out).get(role)
        t0 = time.perf_counter()

        def on_step(s):
            bar.update(s + 1)
            report.step(s + 1)

        result = run_participant(participant, link, n, case.coupling.scheme,
                                 threads=case.threads()[role], out_dir=out, recorder=rec,
                                 on_step=on_step,
                                 checkpoint_every=case.coupling.checkpoint_every,
                                 restart=restart, progress=not quiet)
        bar.close()
        report("finishing", f"finishing after step {n}", n)
        result.summary[f"{role}.process_threads"] = int(os.environ.get("NUMBA_NUM_THREADS", 0))
        results = link.gather(result)
        if world.rank == 0:
            info = {"transport": "mpi", "transfer": link.transfer,
                    "shared_fields": sorted(link.shm_readers),
                    "wall_s": time.perf_counter() - t0}
            if restart:
                info["restarted_from"] = results[0].first_step
            bar.phase("writing run.h5, summary.json" + (" and plots" if case.coupling.plots
                                                         else ""))
            finish_run(out, case, results, info)
        report("done", "done", n)
    except Interrupted as exc:
        # stopped at the agreed step (checkpointed): the launcher ends the run once all are
        report("stopped", f"stopped after step {exc.step}", exc.step)
        while True:
            time.sleep(1.0)
    except BaseException as exc:
        msg = describe_exception(exc)
        detail = "".join(traceback.format_exception(exc))
        try:
            # write then rename: another participant's Abort may kill this process
            # mid-write, and the launcher must never read a half-written report
            tmp = out / f".failed.{role}.txt.part"
            tmp.write_text(msg + "\n" + detail)
            os.replace(tmp, out / f"failed.{role}.txt")
            if report is not None:
                report("failed", msg)
        finally:
            # a case or instability error is the user's one line (the traceback stays in
            # failed.<role>.txt); anything unexpected keeps its traceback on the terminal
            known = isinstance(exc, (CaseError, InstabilityError))
            sys.stderr.write(f"[coupler] participant {role!r} failed: {msg}\n"
                             + (f"(details: {out / f'failed.{role}.txt'})\n" if known
                                else detail))
            sys.stderr.flush()
            world.Abort(1)
        return 1
    faulthandler.disable()
    fatal.close()
    (out / f"fatal.{role}.txt").unlink()
    return 0


def finish_run(out_dir, case: CoupledCase, results, info: dict) -> dict:
    """Write the run's diagnostics time series, summary and plots; return the summary."""
    out = Path(out_dir)
    steps = sorted({s for r in results for s in r.steps})
    index = {s: i for i, s in enumerate(steps)}
    series = {}
    for r in results:
        for key, values in r.diagnostics.items():
            col = np.full(len(steps), np.nan)
            col[[index[s] for s in r.steps]] = values
            series[key] = col
    with RunWriter(out, "run") as w:
        for i, s in enumerate(steps):
            w.diagnostics(s, float(s + 1), **{k: float(v[i]) for k, v in series.items()})
    n = case.coupling.steps
    wall = float(info.get("wall_s", math.nan))
    run_steps = n - int(info.get("restarted_from", 0))
    summary = {
        "status": "completed",
        "roles": list(case.roles),
        "solvers": {r: case.solver(r) for r in case.roles},
        "steps": n,
        "scheme": case.coupling.scheme.value,
        **info,
        "threads": case.threads(),
        "time_per_step_s": wall / max(run_steps, 1),
        "timings_s": {r.role: r.timings for r in results},
        "timings_warm_s": {r.role: r.warm for r in results},
        "exchange_fraction": {r.role: r.timings["exchange"] / max(r.timings["total"], 1e-300)
                              for r in results},
        "final": {k: float(v[-1]) for k, v in series.items()},
    }
    for r in results:
        summary.update(r.summary)
    if case.coupling.record_every:
        summary["recording"] = str(out / "interface")
    if case.coupling.checkpoint_every:
        summary["checkpoints"] = str(out / "checkpoints")
    write_summary(out, summary)
    if case.coupling.plots and series:
        plot_diagnostics(out, np.asarray(steps) + 1.0, series)
    clean_checkpoints(out)
    return summary


def plot_diagnostics(out_dir, time_, series: dict) -> list:
    """``plots/<role>.png``: one panel per diagnostic against time; returns the files."""
    try:  # matplotlib: an optional dependency (extra "plot"), 0.7 s for pyplot
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return []
    folder = Path(out_dir) / "plots"
    folder.mkdir(exist_ok=True)
    files = []
    for role in sorted({k.split(".", 1)[0] for k in series}):
        keys = [k for k in series if k.startswith(role + ".")]
        ncol = min(3, len(keys))
        nrow = -(-len(keys) // ncol)
        fig, axes = plt.subplots(nrow, ncol, figsize=(4 * ncol, 2.6 * nrow), squeeze=False)
        for ax, key in zip(axes.flat, keys):
            ax.plot(time_, series[key])
            ax.set_title(key, fontsize=9)
            ax.set_xlabel("time (lattice steps)")
        for ax in list(axes.flat)[len(keys):]:
            ax.set_visible(False)
        fig.tight_layout()
        path = folder / f"{role}.png"
        fig.savefig(path, dpi=80)
        plt.close(fig)
        files.append(path)
    return files


def replay_case(case: CoupledCase, role: str, recording, out_dir, *, verify: str = "raise",
                force: bool = False) -> dict:
    """Run participant ``role`` of ``case`` alone on a recording; return the summary.

    The summary's ``replay_max_difference`` gives, per field the participant writes,
    the largest difference from the recording (0.0: bitwise equal).
    """
    if role not in case.roles:
        raise CaseError(f"--role {role}: the case has no [{role}] section")
    check_run_dir(out_dir, force)
    participant = create(role, case)  # its table validated before --force empties the folder
    rec = Recording(recording)
    try:
        out = prepare_run_dir(out_dir, force)
        write_resolved_case(out, case)
        t0 = time.perf_counter()
        result, diffs = run_replay(participant, rec, case.coupling.steps, verify=verify,
                                   threads=case.threads()[role], out_dir=out)
        sub = CoupledCase(coupling=case.coupling, sections={role: case.sections[role]},
                          path=case.path, extra=case.extra)
        return finish_run(out, sub, [result], {"transport": "replay",
                                               "recording": str(rec.directory),
                                               "replay_max_difference": diffs,
                                               "wall_s": time.perf_counter() - t0})
    finally:
        rec.close()


def coupled_main(role: str, argv=None) -> int:
    """Join an MPMD run from a solver's own ``__main__`` (``python -m flow_lbm ...``).

    A solver package may forward a coupled invocation here, so that
    ``mpiexec -n 1 python -m mpi4py -m flow_lbm CASE --out DIR : -n 1 ... membrane_fem ...``
    runs the same participant loop as ``python -m coupler participant flow CASE --out DIR``.

    Parameters
    ----------
    role : str
        The solver's role.
    argv : list of str, optional
        ``CASE --out DIR [--steps N] [--transfer auto|shared|messages] [--restart]``.
    """
    p = argparse.ArgumentParser(prog=f"coupled {role}")
    p.add_argument("case")
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--transfer", default=None)
    p.add_argument("--restart", action="store_true")
    args = p.parse_args(argv)
    return worker_main(role, args.case, args.out, args.steps, args.transfer,
                       restart=args.restart)
