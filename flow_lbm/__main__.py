"""``python -m flow_lbm CASE.toml --out DIR [--force] [--restart]``: run a flow scene alone.

Validates the case (:mod:`flow_lbm.config`) and the output folder before anything runs or is
written; a bad case or a folder holding an earlier run (without ``--force``) gives one error
line on stderr and exit status 2; a numerical instability exit status 3. With ``--restart`` the
run continues from ``DIR/checkpoints`` (the case may only change ``run.steps``).

``mpiexec -n K python -m mpi4py -m flow_lbm CASE.toml --out DIR`` splits the lattice into K
slabs along x (:mod:`flow_lbm.parallel`; rank 0 writes, checkpoints restart with any K);
``--storage sparse`` stores and updates only the fluid nodes (:mod:`flow_lbm.sparse`).
"""

from __future__ import annotations

import argparse
import sys
import warnings

from runtime.errors import CaseError, InstabilityError

from flow_lbm.units import AccuracyWarning


def _parser():
    p = argparse.ArgumentParser(prog="python -m flow_lbm", description=__doc__.splitlines()[0])
    p.add_argument("case", help="TOML case file")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--force", action="store_true", help="overwrite an earlier run in --out")
    p.add_argument("--restart", action="store_true",
                   help="continue the run in --out from its last checkpoint")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--storage", choices=("dense", "sparse"), default=None,
                   help="populations on the whole lattice (dense, default) or on the fluid nodes only")
    p.add_argument("--stop-at", type=int, default=None, metavar="STEP",
                   help=argparse.SUPPRESS)  # testing: stop as if interrupted after STEP
    return p


def main(argv=None) -> int:
    """Entry point; returns the exit status."""
    args = _parser().parse_args(argv)
    # imported after the arguments are parsed, so that --help imports only 0.05 s: the case and
    # output modules take 0.5 s to import, the solvers (numba, the kernels) 0.65 s more
    from flow_lbm.parallel import launched_comm

    comm = launched_comm()  # several ranks (mpiexec -n K python -m mpi4py -m flow_lbm): MPI slabs
    rank = 0 if comm is None else comm.Get_rank()
    try:
        from runtime.output import check_output, prepare_run_dir
        from flow_lbm.config import load_flow_case

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", AccuracyWarning)
            case = load_flow_case(args.case)
        for w in caught if rank == 0 else ():
            print(f"warning: {w.message}", file=sys.stderr)
        check_output(args.out, "flow", force=args.force, restart=args.restart)
        from flow_lbm.scenes import build_scene, run_scene

        if comm is not None:
            comm.Barrier()  # every rank has checked the folder before rank 0 writes into it
        scene = build_scene(case, storage=args.storage, comm=comm)
        if args.restart or rank != 0:
            out = args.out
        else:
            out = prepare_run_dir(args.out, args.force)
        res = run_scene(scene, out, restart=args.restart, progress=not args.quiet,
                        stop_at=args.stop_at)
    except CaseError as exc:
        if rank == 0:  # the same error on every rank
            print(f"error: {exc}", file=sys.stderr)
        return 2
    except InstabilityError as exc:
        if rank == 0:
            print(f"error: {exc}", file=sys.stderr)
        return 3
    if res.summary and rank == 0:
        s = res.summary
        print(f"flow_lbm: {s['steps']} steps{' (steady)' if s['steady'] else ''}, "
              f"residual {s['final_residual']:.3g}, {s['mlups']:.1f} MLUPS, "
              f"flow rate {s['flow_rate']:.6g} (expected {s['flow_rate_expected']:.6g}); "
              f"results in {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
