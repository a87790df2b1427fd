"""``python -m membrane_fem CASE.toml --out DIR [--force]``: run a membrane scene alone.

Scenes (``[scene] kind``): "inflation" (quasi-static, Newton on scikit-fem matrices, against the
analytic equibiaxial curve, with damage and load-unload-reload paths), "kinematics" (nodes on a
prescribed planar / uniaxial / shear / rigid-rotation flow map, damage map against the affine
sphere), "viscous" (creep / recovery against Kelvin-Voigt and the standard linear solid).
Writes DIR/membrane.h5 + membrane.xdmf (mesh frames with damage, tensions and permeability as
cell / point data; diagnostics time series), DIR/summary.json and DIR/case.resolved.json.
A bad case or an occupied folder (without --force) gives one error line and exit status 2, a
numerical instability or a rupture with damage.on_full = "stop" exit status 3.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace

import numpy as np

from runtime.errors import CaseError, InstabilityError


def _parser():
    p = argparse.ArgumentParser(prog="python -m membrane_fem", description=__doc__.splitlines()[0])
    p.add_argument("case", help="TOML case file ([membrane] and [scene] tables)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--force", action="store_true", help="overwrite an earlier run in --out")
    return p


def _frame_writer(writer):
    def frame(step, time, m):
        T = m.tensions()
        fac = m.factor if m.damage_params is not None else np.ones(m.n_triangles)
        cell = {"damage": m.d.copy(), "Y_max": m.Y_max.copy(), "lambda1": T[:, 0].copy(),
                "lambda2": T[:, 1].copy(), "tension1": fac * T[:, 2], "tension2": fac * T[:, 3],
                "permeability": m.permeability_triangles()}
        point = {"permeability_node": m.permeability_nodes(), "force": m.forces().copy()}
        writer.write_mesh(step, time, m.positions, m.triangles, point_data=point, cell_data=cell)
        dg = m.diagnostics()
        writer.diagnostics(step, time, **{k: float(v) for k, v in dg.items()})
    return frame


def run_case(case, out_dir) -> dict:
    """Run a validated :class:`membrane_fem.config.MembraneCase` into a prepared folder."""
    # imported on use: scikit-fem (0.5 s), after the case has been validated
    from runtime.output import RunWriter, write_resolved_case, write_summary

    from .scenes import run_inflation, run_kinematics, run_viscous
    from .solver import Membrane

    write_resolved_case(out_dir, case)
    sc = case.scene
    prm = sc.params()
    mcfg = case.membrane
    if sc.kind == "inflation" and mcfg.backend != "skfem":
        mcfg = replace(mcfg, backend="skfem")  # the Newton solve needs the tangent matrix
    m = Membrane.from_config(mcfg)
    if sc.kind == "inflation" and m.k_c > 0.0:
        raise CaseError("membrane.bending: the inflation scene has no bending tangent; remove "
                        "[membrane.bending] (a sphere's bending force vanishes anyway)")
    with RunWriter(out_dir, "membrane") as w:
        frame = _frame_writer(w)
        if sc.kind == "inflation":
            r = run_inflation(m, prm.stretches, prm.tol, frame=frame)
            summary = {"scene": "inflation", "p_rel_err_max": r["p_rel_err_max"], "R0": r["R0"],
                       "lam": r["lam"], "p": r["p"], "p_analytic": r["p_analytic"],
                       "d_mean": r["d_mean"], "d_analytic": r["d_analytic"]}
        elif sc.kind == "kinematics":
            r = run_kinematics(m, prm.flow, prm.rate, prm.steps, prm.dt, prm.output_every, frame=frame)
            summary = {"scene": "kinematics", "flow": prm.flow, "W_err_max": r["W_err_max"],
                       "W_flat_err_max": r["W_flat_err_max"], "max_force": r["max_force"],
                       "D_xz_final": float(r["D_xz"][-1]), "d_max_final": float(r["d_max"][-1]),
                       "d_mean_final": float(r["d_mean"][-1]), "d_err_max": r.get("d_err_max")}
        else:
            r = run_viscous(m, prm.mode, prm.pressure, prm.t_end, prm.dt, prm.output_every, frame=frame)
            summary = {"scene": "viscous", "mode": prm.mode, "err_kelvin_voigt": r["err_kv"],
                       "err_sls": r["err_sls"], "tau_kv": r["tau_kv"], "eps_load": r["eps_load"],
                       "time": r["time"][:: max(1, len(r["time"]) // 200)],
                       "strain": r["strain"][:: max(1, len(r["time"]) // 200)]}
    summary.update({"n_nodes": m.n_nodes, "n_triangles": m.n_triangles, "law": m.law.name,
                    "final": m.diagnostics()})
    write_summary(out_dir, summary)
    return summary


def main(argv=None) -> int:
    """Entry point; returns the exit status."""
    args = _parser().parse_args(argv)
    try:
        # imported after the arguments are parsed: the case's modules load numba and h5py
        # (0.5 s), the scenes scikit-fem (0.5 s more); --help imports only 0.3 s
        from runtime.caseio import load_case
        from runtime.output import check_run_dir, prepare_run_dir

        from .config import MembraneCase

        case = load_case(args.case, MembraneCase)
        check_run_dir(args.out, args.force)
        out = prepare_run_dir(args.out, args.force)
        from .solver import MembraneRuptureError

        try:
            s = run_case(case, out)
        except MembraneRuptureError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 3
    except CaseError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except InstabilityError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    keys = [k for k in ("p_rel_err_max", "W_err_max", "d_max_final", "err_kelvin_voigt", "err_sls") if k in s]
    print(f"membrane_fem: {s['scene']} done in {args.out}: " + ", ".join(f"{k}={s[k]:.3g}" for k in keys))
    return 0


if __name__ == "__main__":
    sys.exit(main())
