"""``python -m transport_lbm CASE.toml --out DIR [--force] [--restart]``: run a transport scene
alone (prescribed velocity and membrane).

A bad case or a folder holding an earlier run (without ``--force``) gives one error line on
stderr and exit status 2; a numerical instability exit status 3.
"""

from __future__ import annotations

import argparse
import sys
import warnings

from runtime.errors import CaseError, InstabilityError


def _parser():
    p = argparse.ArgumentParser(prog="python -m transport_lbm", description=__doc__.splitlines()[0])
    p.add_argument("case", help="TOML case file")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--force", action="store_true", help="overwrite an earlier run in --out")
    p.add_argument("--restart", action="store_true", help="continue from DIR/checkpoints")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.add_argument("--stop-at", type=int, default=None, metavar="STEP", help=argparse.SUPPRESS)
    return p


def main(argv=None) -> int:
    """Entry point; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        # imported after the arguments are parsed: the case's modules load numba (1.1 s), and
        # --help imports only 0.02 s
        from runtime.output import check_output, prepare_run_dir
        from transport_lbm.config import load_transport_case

        case = load_transport_case(args.case)
        check_output(args.out, "transport", force=args.force, restart=args.restart)
        from transport_lbm.scenes import build_scene, run_scene

        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RuntimeWarning)
            scene = build_scene(case)
        for w in caught:
            print(f"warning: {w.message}", file=sys.stderr)
        out = args.out if args.restart else prepare_run_dir(args.out, args.force)
        s = run_scene(scene, out, restart=args.restart, progress=not args.quiet, stop_at=args.stop_at)
    except CaseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except InstabilityError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    extra = f", c-bar inside {s['cbar_inside']:.6g}" if "cbar_inside" in s else ""
    print(f"transport_lbm: {s['steps']} steps, {s['mlups']:.1f} MLUPS, total solute drift "
          f"{s['total_solute_drift']:.3g}{extra}; results in {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
