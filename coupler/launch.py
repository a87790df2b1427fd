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

import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from coupler.config import CoupledCase, TransportKind
from coupler.contract import check_declarations
from coupler.errors import CaseError
from coupler.output import RunWriter, check_run_dir, prepare_run_dir, write_resolved_case, \
    write_summary
from coupler.participant import ParticipantFailed, RunTimeout

__all__ = ["run_case", "replay_case", "mpiexec", "mpi_command", "participant_env", "finish_run",
           "coupled_main",
           "worker_main", "RunTimeout"]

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


def participant_env(threads: int) -> dict:
    """Environment variables that cap one participant process at ``threads`` threads."""
    return {v: str(threads) for v in THREAD_VARIABLES}


def mpi_command(case: CoupledCase, out_dir, transfer: str | None = None,
                steps: int | None = None, quiet: bool = False, restart: bool = False) -> list:
    """The MPMD ``mpiexec`` command line of ``case`` (one block per participant present)."""
    threads = case.threads()
    cmd = [str(mpiexec())]
    for i, role in enumerate(case.roles):
        if i:
            cmd.append(":")
        cmd += ["-n", "1"]
        for k, v in participant_env(threads[role]).items():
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
    from coupler.record import Recorder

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
    from coupler.registry import create
    from coupler.restart import check_restart, prepare_restart, require_checkpointing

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


def _run_inprocess(case, participants, out, progress, limit, restart=False):
    from coupler.progress import Progress
    from coupler.transports.inprocess import run_inprocess

    n = case.coupling.steps
    bar = Progress(n, "coupled run", enabled=progress)
    t0 = time.perf_counter()
    results = run_inprocess(participants, n, case.coupling.scheme, threads=case.threads(),
                            out_dir=out, recorders=_recorders(case, out),
                            on_step=lambda s: bar.update(s + 1), timeout_s=limit or None,
                            checkpoint_every=case.coupling.checkpoint_every, restart=restart)
    bar.close()
    info = {"transport": "inprocess", "wall_s": time.perf_counter() - t0}
    if restart:
        info["restarted_from"] = results[0].first_step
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


def _run_mpi(case, out, transfer, limit, capture, quiet=False, restart=False):
    cmd = mpi_command(case, out, transfer, steps=case.coupling.steps, quiet=quiet,
                      restart=restart)
    t0 = time.perf_counter()
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PMI_", "HYDI_", "HYDRA_"))}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE if capture else None,
                            stderr=subprocess.STDOUT if capture else None,
                            start_new_session=True, env=env)
    try:
        log, _ = proc.communicate(timeout=limit or None)
    except subprocess.TimeoutExpired:
        _kill(proc)
        log, _ = proc.communicate()
        raise RunTimeout(f"coupled run stopped after {limit} s (coupling.timeout_s)"
                         + (f"\n{log.decode(errors='replace')[-4000:]}" if log else "")) from None
    except BaseException:
        _kill(proc)
        raise
    log = log.decode(errors="replace") if log else ""
    if proc.returncode != 0:
        failed = _failure(out)
        if failed is None:
            raise RuntimeError(f"mpiexec exited with code {proc.returncode}: a participant "
                               "ended without reporting an error (killed, or exited from "
                               f"native code)\n{log[-4000:]}")
        failed.log = log
        raise failed
    summary = _read_json(out / "summary.json")
    summary["wall_s_launcher"] = time.perf_counter() - t0
    if capture:
        summary["log"] = log
    return summary


def _kill(proc):
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(3)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _read_json(path):
    import json

    return json.loads(Path(path).read_text())


def worker_main(role: str, case_path, out_dir, steps: int | None = None,
                transfer: str | None = None, quiet: bool = False, restart: bool = False) -> int:
    """One MPI participant process (``python -m mpi4py -m coupler participant ...``).

    On any error it writes ``failed.<role>.txt`` into ``out_dir`` and aborts the
    whole MPI job.  ``restart``: continue from its checkpoint (the launcher has
    checked the folder, :func:`run_case`).
    """
    from mpi4py import MPI

    from coupler.config import load_case
    from coupler.participant import describe_exception, run_participant
    from coupler.progress import Progress
    from coupler.registry import create
    from coupler.transports.mpi import MPILink

    import faulthandler

    out = Path(out_dir)
    world = MPI.COMM_WORLD
    fatal = open(out / f"fatal.{role}.txt", "w")
    faulthandler.enable(file=fatal)
    try:
        case = load_case(case_path, steps=steps)
        link = MPILink(role, transfer or case.coupling.transfer.value)
        participant = create(role, case)
        n = case.coupling.steps
        bar = Progress(n, "coupled run", enabled=world.rank == 0 and not quiet)
        rec = _recorders(case, out).get(role)
        t0 = time.perf_counter()
        result = run_participant(participant, link, n, case.coupling.scheme,
                                 threads=case.threads()[role], out_dir=out, recorder=rec,
                                 on_step=lambda s: bar.update(s + 1),
                                 checkpoint_every=case.coupling.checkpoint_every,
                                 restart=restart)
        bar.close()
        result.summary[f"{role}.process_threads"] = int(os.environ.get("NUMBA_NUM_THREADS", 0))
        results = link.gather(result)
        if world.rank == 0:
            info = {"transport": "mpi", "transfer": link.transfer,
                    "shared_fields": sorted(link.shm_readers),
                    "wall_s": time.perf_counter() - t0}
            if restart:
                info["restarted_from"] = results[0].first_step
            finish_run(out, case, results, info)
    except BaseException as exc:
        msg = describe_exception(exc)
        import traceback

        detail = "".join(traceback.format_exception(exc))
        try:
            # write then rename: another participant's Abort may kill this process
            # mid-write, and the launcher must never read a half-written report
            tmp = out / f".failed.{role}.txt.part"
            tmp.write_text(msg + "\n" + detail)
            os.replace(tmp, out / f"failed.{role}.txt")
        finally:
            sys.stderr.write(f"[coupler] participant {role!r} failed: {msg}\n{detail}")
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
    return summary


def plot_diagnostics(out_dir, time_, series: dict) -> list:
    """``plots/<role>.png``: one panel per diagnostic against time; returns the files."""
    try:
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
    from coupler.record import Recording
    from coupler.registry import create
    from coupler.transports.replay import run_replay

    if role not in case.roles:
        raise CaseError(f"--role {role}: the case has no [{role}] section")
    check_run_dir(out_dir, force)
    rec = Recording(recording)
    try:
        out = prepare_run_dir(out_dir, force)
        write_resolved_case(out, case)
        t0 = time.perf_counter()
        result, diffs = run_replay(create(role, case), rec, case.coupling.steps, verify=verify,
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
    import argparse

    p = argparse.ArgumentParser(prog=f"coupled {role}")
    p.add_argument("case")
    p.add_argument("--out", required=True)
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--transfer", default=None)
    p.add_argument("--restart", action="store_true")
    args = p.parse_args(argv)
    return worker_main(role, args.case, args.out, args.steps, args.transfer,
                       restart=args.restart)
