"""Command line of the coupler (also installed as ``cellflow``).

::

    python -m coupler run CASE.toml --out DIR [--transport inprocess|mpi] [--force | --restart]
    python -m coupler replay CASE.toml --role membrane --recording RUN/interface --out DIR
    python -m coupler sweep CASE.toml --set case.ca=0.1,0.2 --set case.eta=0,10 --out DIR
                                          # [--jobs N] [--restart]: coupler.sweep
    python -m coupler contract            # the interface contract as a table
    python -m coupler plan CASE.toml      # groups and lattice values (a case in groups),
                                          # participants, threads and the mpiexec line

``participant`` is internal: the launcher starts each MPI process with it.
"""

from __future__ import annotations

import argparse
import os
import sys

from runtime.errors import CaseError


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cellflow", description="Coupled cell-in-flow simulations.")
    sub = p.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run a coupled case")
    run.add_argument("case", help="case file (TOML)")
    run.add_argument("--out", required=True, help="run folder")
    run.add_argument("--transport", choices=("inprocess", "mpi"), default=None,
                     help="override coupling.transport")
    run.add_argument("--transfer", choices=("auto", "shared", "messages"), default=None,
                     help="override coupling.transfer (MPI volume fields)")
    run.add_argument("--steps", type=int, default=None, help="override coupling.steps")
    run.add_argument("--timeout", type=float, default=None, help="override coupling.timeout_s")
    run.add_argument("--force", action="store_true", help="overwrite an earlier run in --out")
    run.add_argument("--restart", action="store_true",
                     help="continue the run in --out from its checkpoints (coupling.checkpoint_every)")
    run.add_argument("--quiet", action="store_true", help="no progress line")
    rep = sub.add_parser("replay", help="run one participant on a recorded interface")
    rep.add_argument("case")
    rep.add_argument("--role", required=True, choices=("flow", "membrane", "transport"))
    rep.add_argument("--recording", required=True, help="folder <run>/interface")
    rep.add_argument("--out", required=True)
    rep.add_argument("--verify", choices=("raise", "report", "off"), default="raise")
    rep.add_argument("--steps", type=int, default=None)
    rep.add_argument("--force", action="store_true")
    sw = sub.add_parser("sweep", help="run a case over the product of key values (coupler.sweep)")
    sw.add_argument("case", help="base case file, or a sweep file with a [sweep] table")
    sw.add_argument("--set", action="append", metavar="KEY=V1,V2,...",
                    help="a dotted case key and its values (repeat for more keys)")
    sw.add_argument("--together", action="append", metavar="KEY=V1,V2,...",
                    help="keys varied together, point by point (one axis; lists of one length)")
    sw.add_argument("--out", required=True, help="sweep folder")
    sw.add_argument("--jobs", type=int, default=None,
                    help="points side by side (default: cores // cores per run)")
    sw.add_argument("--transport", choices=("inprocess", "mpi"), default=None)
    sw.add_argument("--restart", action="store_true",
                    help="continue the sweep in --out (completed points are skipped)")
    sw.add_argument("--retry-failed", action="store_true", help="run failed points again")
    sw.add_argument("--outputs", default=None,
                    help="columns: NAME, NAME:max|min|mean|final, summary.KEY (comma separated)")
    sw.add_argument("--max-points", type=int, default=None,
                    help="run at most this many points now (the others stay for --restart)")
    sw.add_argument("--no-plots", action="store_true", help="no plots/<output>.png")
    sub.add_parser("contract", help="print the interface contract")
    pl = sub.add_parser("plan", help="print what `run` would start")
    pl.add_argument("case")
    pl.add_argument("--out", default="OUT")
    part = sub.add_parser("participant", help=argparse.SUPPRESS)
    part.add_argument("role")
    part.add_argument("case")
    part.add_argument("--out", required=True)
    part.add_argument("--steps", type=int, default=None)
    part.add_argument("--transfer", default=None)
    part.add_argument("--quiet", action="store_true")
    part.add_argument("--restart", action="store_true")
    return p


def main(argv=None) -> int:
    """Entry point of ``python -m coupler`` and ``cellflow``; returns the exit status."""
    args = _parser().parse_args(argv)
    # the subcommands' modules imported on use: coupler.launch takes 1.2 s to import (numba,
    # h5py, the solvers' units), coupler.participant 0.3 s; --help imports only 0.01 s
    if args.command == "participant":
        from coupler.launch import worker_main

        return worker_main(args.role, args.case, args.out, args.steps, args.transfer, args.quiet,
                           args.restart)
    from coupler.participant import ParticipantFailed, RunInterrupted, RunTimeout

    try:
        if args.command == "contract":
            from coupler.contract import describe

            print(describe())
            return 0
        if args.command == "sweep":
            from coupler.sweep import sweep_main

            return sweep_main(args)
        from coupler.config import load_case

        case = load_case(args.case, steps=getattr(args, "steps", None))
        if args.command == "plan":
            from coupler.launch import mpi_command

            if isinstance(case.extra.get("case"), dict) and "lattice" in case.extra["case"]:
                from coupler.groups import describe

                print(describe(case.extra["case"]))
            print("participants:", ", ".join(f"{r} ({case.solver(r)}, {t} threads)"
                                             for r, t in case.threads().items()))
            print(" ".join(mpi_command(case, args.out, steps=case.coupling.steps)))
            return 0
        if args.command == "run":
            from coupler.launch import run_case

            summary = run_case(case, args.out, transport=args.transport, force=args.force,
                               transfer=args.transfer, timeout_s=args.timeout,
                               progress=not args.quiet, restart=args.restart)
        else:
            from coupler.launch import replay_case

            summary = replay_case(case, args.role, args.recording, args.out,
                                  verify=args.verify, force=args.force)
        print(f"done: {summary['steps']} steps of {', '.join(summary['roles'])} "
              f"({summary['transport']}) in {summary['wall_s']:.2f} s -> {args.out}")
        return 0
    except RunInterrupted as exc:
        print(f"interrupted: {exc}", file=sys.stderr)
        _exit_now_if_threads_run(exc, exc.exit_code)
        if argv is None:
            # the command line after a signal: outputs, checkpoint and summary are complete;
            # the interpreter's shutdown after an interrupted in-process run was seen to hang
            # (about 1 in 17 SIGTERMs, in native code), so the process ends here
            _exit_now(exc.exit_code)
        return exc.exit_code
    except KeyboardInterrupt:  # before the run started or after it ended: nothing to stop
        print("interrupted", file=sys.stderr)
        return 130
    except (CaseError, ParticipantFailed, RunTimeout) as exc:
        print(f"error: {exc}", file=sys.stderr)
        _exit_now_if_threads_run(exc, 1)
        return 2 if isinstance(exc, CaseError) else 1


def _exit_now(code: int) -> None:
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def _exit_now_if_threads_run(exc, code: int) -> None:
    """An in-process participant that did not stop in time (inside a long kernel) would keep
    the interpreter's shutdown waiting on its locks: end the process at once (the outputs
    and the summary are complete)."""
    if getattr(exc, "running", None):
        _exit_now(code)


if __name__ == "__main__":
    sys.exit(main())
