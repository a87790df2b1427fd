"""The cross-slot's flow configuration measured at the walls and at the membrane.

    .venv/bin/python docs/validation/capsule_shear_magic_region.py --duct --shell
    .venv/bin/python docs/validation/capsule_shear_magic_region.py --capsule 0.05 0.1 0.2

Configuration (``flow.FlowSection`` defaults of the cross-slot): TRT with the wall-exact
Lambda = 3/16 on the lattice and ``membrane_magic = flow_lbm.ib.sheet_magic("peskin4")`` (1.90)
on the membrane's support box grown by ``FlowSolver.MAGIC_MARGIN`` nodes, never within
``FlowSolver.MAGIC_WALL_LAYERS`` of a wall-link node.

* ``--duct``: the body-force square duct (tests/validation/test_flow_duct.py) at 32 across,
  wall offset 0.5 and 0.25, in that configuration: relative L2 error of u_x.
* ``--shell``: the l = 2 mobilities of a fixed spherical shell (docs/validation/ib_shell_mobility.py)
  with the region grown by each ``--margins`` value, against the exact 4/35 (radial) and 1/5
  (toroidal); a = 4 in a periodic box of 8 a.
* ``--capsule CA ...``: the neo-Hookean capsule in shear at a = 8 to gamma_dot t = 6
  (tests/validation/test_coupled_capsule_shear.py, ``ONE_CONFIGURATION``), steady D against
  Ramanujan & Pozrikidis.

Results go to ``paper_scene_flow.json`` next to this file (keys updated, others kept).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
OUT = HERE / "paper_scene_flow.json"


def duct_errors():
    sys.path.insert(0, str(ROOT / "tests" / "validation"))
    from test_flow_duct import run_body_force_duct

    from flow_lbm.ib import sheet_magic

    out = {}
    for off in (0.5, 0.25):
        r = run_body_force_duct(32, off, "trt", 1.0, force_field=True, force_magic=sheet_magic("peskin4"))
        out[str(off)] = {"l2": r["l2"], "flow_rate_error": r["q_err"]}
        print(f"duct 32 across, offset {off}: L2 {r['l2']:.3e}, flow rate {r['q_err']:.2e}", flush=True)
    return out


def shell_mobility(radius, margin, box=8.0, tau=1.0, kernel="peskin4"):
    """Radial and toroidal l = 2 mobility errors of the shell with the Lambda region."""
    sys.path.insert(0, str(HERE))
    from ib_shell_mobility import EXACT, mobility

    from flow_lbm.collision import WALL_MAGIC

    m = mobility(radius, WALL_MAGIC, box, tau, kernel, region_margin=margin, names=("R", "T"))
    return {name: m[name][name] / EXACT[name] - 1.0 for name in ("R", "T")}


def capsule_errors(cas):
    sys.path.insert(0, str(ROOT / "tests" / "validation"))
    from test_coupled_capsule_shear import (ONE_CONFIGURATION, STEADY_RP, capsule_shear_case,
                                            run_capsule)

    out = {}
    for ca in cas:
        d = capsule_shear_case(radius=8.0, ca_g=3 * ca, gamma_t=6.0)
        d["flow"].update(ONE_CONFIGURATION)
        r = run_capsule(d)
        steady = float(r["membrane.D_taylor"][r["gamma_t"] >= 5.0].mean())
        out[str(ca)] = {"D": steady, "error": steady / STEADY_RP[ca] - 1.0,
                        "max_volume_change": float(np.abs(r["membrane.volume_change"]).max()),
                        "wall_s": r["wall_s"]}
        print(f"capsule a = 8, Ca = {ca}: D = {steady:.4f}, error {out[str(ca)]['error']:+.2%}",
              flush=True)
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duct", action="store_true")
    p.add_argument("--shell", action="store_true")
    p.add_argument("--margins", type=int, nargs="+", default=[0, 2, 4, 6, 8])
    p.add_argument("--capsule", type=float, nargs="*", default=[])
    args = p.parse_args()
    data = json.loads(OUT.read_text()) if OUT.exists() else {}
    from flow_lbm.solver import FlowSolver

    data["configuration"] = {"magic": 3 / 16, "membrane_magic": "sheet_magic('peskin4') = 1.899",
                             "margin": FlowSolver.MAGIC_MARGIN,
                             "wall_layers": FlowSolver.MAGIC_WALL_LAYERS, "wall_scheme": "cli"}
    if args.duct:
        d = duct_errors()
        data["duct_l2_error_32"] = d["0.5"]["l2"]
        data["duct_32"] = d
    if args.shell:
        rows = {}
        for m in args.margins:
            t0 = time.perf_counter()
            rows[str(m)] = shell_mobility(4.0, m)
            print(f"shell a = 4, margin {m}: radial {rows[str(m)]['R']:+.2%}, toroidal "
                  f"{rows[str(m)]['T']:+.2%} ({time.perf_counter() - t0:.0f} s)", flush=True)
        data["shell_a4_box8_by_margin"] = rows
    if args.capsule:
        c = capsule_errors(args.capsule)
        data.setdefault("capsule_shear_a8", {}).update(c)
        data["capsule_shear_error_a8"] = {k: v["error"] for k, v in sorted(data["capsule_shear_a8"].items())}
    OUT.write_text(json.dumps(data, indent=1) + "\n")
    print(f"wrote {OUT.relative_to(ROOT)}")


if __name__ == "__main__":
    main()
