"""Run the capsule-in-shear validation cases and write their time series and figures.

    .venv/bin/python docs/validation/capsule_shear_run.py run --radius 8 --ca 0.05 0.1 0.2
    .venv/bin/python docs/validation/capsule_shear_run.py run --radius 4 6 8 --ca 0.05 --gamma-t 4
    .venv/bin/python docs/validation/capsule_shear_run.py report

Each run writes ``capsule_shear_runs/a<radius>_ca<ca>.csv`` (gamma_t, D_taylor, theta_deg,
volume_change, D_xz) and a JSON line to ``capsule_shear_runs/runs.jsonl`` (parameters,
steady D, reference, error, volume drift, wall time, per-stage timings); ``report`` turns them
into ``capsule_shear.csv`` and ``capsule_shear.png``. The case builder and runner are those of
tests/validation/test_coupled_capsule_shear.py.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RUNS = HERE / "capsule_shear_runs"


def _lib():
    path = HERE.parents[1] / "tests" / "validation" / "test_coupled_capsule_shear.py"
    spec = importlib.util.spec_from_file_location("capsule_shear_lib", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def run(args):
    lib = _lib()
    RUNS.mkdir(exist_ok=True)
    for a in args.radius:
        for ca in args.ca:
            data = lib.capsule_shear_case(radius=a, ca_g=3 * ca, re=args.re, tau=args.tau,
                                          box=tuple(args.box), gamma_t=args.gamma_t)
            if args.magic is not None:
                data["flow"]["magic"] = args.magic
            r = lib.run_capsule(data)
            g = r["gamma_t"]
            tag = f"a{a:g}_ca{ca:g}" + (f"_{args.tag}" if args.tag else "")
            np.savetxt(RUNS / f"{tag}.csv",
                       np.column_stack([g, r["membrane.D_taylor"], np.degrees(r["membrane.theta"]),
                                        r["membrane.volume_change"], r["membrane.D_xz"]]),
                       delimiter=",", header="gamma_t,D_taylor,theta_deg,volume_change,D_xz",
                       comments="")
            late = g >= g[-1] - 1.0
            steady = float(r["membrane.D_taylor"][late].mean())
            ref = lib.STEADY_RP.get(ca)
            tr, dr = lib.reference_curve(ca)
            ref_end = float(np.interp(g[-1], tr, dr))
            row = {"tag": tag, "radius": a, "ca_e": ca, "ca_g": 3 * ca, "re": args.re,
                   "magic": r["summary"]["flow.magic"],
                   "tau": args.tau, "box": args.box, "gamma_t": float(g[-1]),
                   "steps": data["case"]["steps"], "shape": data["flow"]["shape"],
                   "nodes": int(data["membrane"]["mesh"]["refinement"]),
                   "D_end": float(r["membrane.D_taylor"][-1]), "D_late_mean": steady,
                   "theta_end_deg": float(np.degrees(r["membrane.theta"][-1])),
                   "D_ref_steady": ref, "D_ref_at_end": ref_end,
                   "error_vs_steady": None if ref is None else steady / ref - 1,
                   "error_at_end": float(r["membrane.D_taylor"][-1]) / ref_end - 1,
                   "volume_drift_max": float(np.abs(r["membrane.volume_change"]).max()),
                   "wall_s": r["wall_s"], "timings": r["timings"]}
            with open(RUNS / "runs.jsonl", "a") as f:
                f.write(json.dumps(row) + "\n")
            print(json.dumps({k: row[k] for k in ("tag", "D_late_mean", "D_ref_steady",
                                                  "error_vs_steady", "error_at_end",
                                                  "volume_drift_max", "wall_s")}), flush=True)


def report(args):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    lib = _lib()
    rows = [json.loads(line) for line in (RUNS / "runs.jsonl").read_text().splitlines() if line]
    latest = {}
    for row in rows:
        latest[row["tag"]] = row
    rows = sorted(latest.values(), key=lambda r: (r["ca_e"], r["radius"]))
    keys = ["tag", "radius", "ca_e", "ca_g", "re", "tau", "magic", "gamma_t", "steps",
            "D_late_mean",
            "D_ref_steady", "error_vs_steady", "D_end", "D_ref_at_end", "error_at_end",
            "theta_end_deg", "volume_drift_max", "wall_s"]
    with open(HERE / "capsule_shear.csv", "w") as f:
        f.write(",".join(keys) + "\n")
        for r in rows:
            f.write(",".join("" if r[k] is None else (f"{r[k]:.6g}" if isinstance(r[k], float)
                                                      else str(r[k])) for k in keys) + "\n")
    fig, ax = plt.subplots(1, 3, figsize=(16, 4.4))
    colors = {0.025: "C4", 0.05: "C0", 0.1: "C1", 0.2: "C2"}
    for ca in sorted({r["ca_e"] for r in rows}):
        tr, dr = lib.reference_curve(ca)
        ax[0].plot(tr, dr, "k--", lw=1)
        for r in rows:
            if r["ca_e"] != ca:
                continue
            d = np.loadtxt(RUNS / f"{r['tag']}.csv", delimiter=",", skiprows=1)
            ls = {4.0: ":", 6.0: "-.", 8.0: "-", 12.0: (0, (5, 1))}.get(r["radius"], "-")
            if r["re"] != 0.1:
                ls = (0, (1, 3))
            old = abs(r["magic"] - 3 / 16) < 1e-12  # the wall-exact Lambda, for comparison
            color = "0.6" if old else colors.get(ca, "C3")
            ax[0].plot(d[:, 0], d[:, 1], linestyle=ls, color=color, lw=0.8 if old else 1.5,
                       label=f"Ca={ca:g} (Ca_G={3 * ca:g}), a={r['radius']:g}, Re={r['re']:g}, "
                             f"Lambda={r['magic']:.3g}")
            ax[1].plot(d[:, 0], 100 * d[:, 3], linestyle=ls, color=color)
    ax[0].set_xlabel(r"$\dot\gamma t$")
    ax[0].set_ylabel("Taylor deformation D")
    ax[0].set_title("LBM-IB-FEM (lines; grey: Lambda = 3/16) vs Ramanujan & Pozrikidis 1998 "
                    "(dashed)", fontsize=9)
    ax[0].legend(fontsize=7)
    ax[1].set_xlabel(r"$\dot\gamma t$")
    ax[1].set_ylabel("volume change (%)")
    # convergence at Ca = 0.05, Re = 0.1: steady D against 1/a for each Lambda
    for lam in sorted({r["magic"] for r in rows}):
        sel = sorted((r for r in rows if r["ca_e"] == 0.05 and r["re"] == 0.1
                      and r["magic"] == lam), key=lambda r: r["radius"])
        if sel:
            ax[2].plot([1 / r["radius"] for r in sel], [r["D_late_mean"] for r in sel], "o-",
                       label=f"Lambda = {lam:.3g}")
    ax[2].axhline(lib.STEADY_RP[0.05], color="k", ls="--", lw=1, label="R&P 1998")
    ax[2].axhspan(0.95 * lib.STEADY_RP[0.05], 1.05 * lib.STEADY_RP[0.05], color="0.9")
    ax[2].set_xlim(left=0)
    ax[2].set_xlabel("1 / a (lattice units)")
    ax[2].set_ylabel("steady D, Ca = 0.05")
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(HERE / "capsule_shear.png", dpi=120)
    print((HERE / "capsule_shear.csv").read_text())


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("--radius", type=float, nargs="+", default=[8.0])
    r.add_argument("--ca", type=float, nargs="+", default=[0.05, 0.1, 0.2],
                   help="Ca = mu gamma_dot a / E_s (E_s = 3 G_s)")
    r.add_argument("--re", type=float, default=0.1)
    r.add_argument("--tau", type=float, default=1.5)
    r.add_argument("--box", type=float, nargs=3, default=[8.0, 6.0, 12.0])
    r.add_argument("--gamma-t", type=float, default=6.0)
    r.add_argument("--tag", default="")
    r.add_argument("--magic", type=float, default=None,
                   help="TRT Lambda (default: the flow adapter's, sheet_magic of the kernel)")
    sub.add_parser("report")
    args = p.parse_args()
    {"run": run, "report": report}[args.cmd](args)


if __name__ == "__main__":
    main()
