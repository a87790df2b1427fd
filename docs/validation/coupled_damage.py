"""Membrane damage of a neo-Hookean capsule in simple shear against the capillary number.

    .venv/bin/python docs/validation/coupled_damage.py --radius 4 --ca-g 0.15 0.3 0.45 0.6 0.7 0.8

Continuum damage (membrane_fem.damage) with Y_D = 0.2, Y_C = 2 (units of G_s), as in
Grandmaison, Brancherie & Salsac (J. Fluid Mech. 914, A25, 2021), Ca_G = mu gamma_dot a / G_s,
viscosity ratio 1, Re = 0.1, the capsule_shear scene (tests/validation/test_coupled_capsule_shear.py;
the flow's default TRT Lambda of that scene, flow_lbm.ib.sheet_magic, is recorded as ``magic``).
Writes coupled_damage.csv (per Ca: d_max and d_mean at the end, the deformation, where and when
damage first appeared) and coupled_damage.png (d_max against Ca, and d_max against time).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def _lib():
    path = HERE.parents[1] / "tests" / "validation" / "test_coupled_capsule_shear.py"
    spec = importlib.util.spec_from_file_location("capsule_shear_lib", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--radius", type=float, default=4.0)
    p.add_argument("--ca-g", type=float, nargs="+", default=[0.15, 0.3, 0.45, 0.6, 0.7, 0.8])
    p.add_argument("--gamma-t", type=float, default=6.0)
    p.add_argument("--tag", default="")
    args = p.parse_args()
    lib = _lib()
    runs_dir = HERE / "coupled_damage_runs"
    runs_dir.mkdir(exist_ok=True)
    rows = []
    for ca in args.ca_g:
        data = lib.capsule_shear_case(radius=args.radius, ca_g=ca, gamma_t=args.gamma_t,
                                      damage={"Y_D": 0.2, "Y_C": 2.0, "k_p": 0.0},
                                      diagnostics_every=20)
        r = lib.run_capsule(data)
        g = r["gamma_t"]
        tag = f"a{args.radius:g}_cag{ca:g}{args.tag}"
        np.savetxt(runs_dir / f"{tag}.csv",
                   np.column_stack([g, r["membrane.d_max"], r["membrane.d_mean"],
                                    r["membrane.D_taylor"], r["membrane.volume_change"]]),
                   delimiter=",", header="gamma_t,d_max,d_mean,D_taylor,volume_change",
                   comments="")
        step = r["membrane.first_damage_step"][-1]
        row = {"radius": args.radius, "ca_g": ca, "ca_e": ca / 3, "gamma_t": float(g[-1]),
               "d_max_end": float(r["membrane.d_max"][-1]),
               "d_mean_end": float(r["membrane.d_mean"][-1]),
               "damaged_fraction_end": float(r["membrane.damaged_fraction"][-1]),
               "D_end": float(r["membrane.D_taylor"][-1]),
               "first_damage_gamma_t": None if step < 0 else float((step + 1)
                                                                   * data["case"]["shear_rate"]),
               "first_damage_n": [float(r[f"membrane.first_damage_n{c}"][-1]) for c in "xyz"],
               "n_full_damage_end": float(r["membrane.n_full_damage"][-1]),
               "volume_drift_max": float(np.abs(r["membrane.volume_change"]).max()),
               "magic": r["summary"]["flow.magic"], "wall_s": r["wall_s"]}
        rows.append(row)
        with open(runs_dir / "runs.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")
        print(json.dumps(row), flush=True)
    keys = ["radius", "ca_g", "ca_e", "gamma_t", "d_max_end", "d_mean_end",
            "damaged_fraction_end", "D_end", "first_damage_gamma_t", "first_damage_n",
            "n_full_damage_end", "volume_drift_max", "magic", "wall_s"]
    with open(HERE / f"coupled_damage{args.tag}.csv", "w") as f:
        f.write(",".join(keys) + "\n")
        for row in rows:
            vals = []
            for k in keys:
                v = row[k]
                if isinstance(v, list):
                    v = " ".join(f"{x:.3f}" for x in v)
                elif isinstance(v, float):
                    v = f"{v:.5g}"
                vals.append("" if v is None else str(v))
            f.write(",".join(vals) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ax[0].plot([r["ca_g"] for r in rows], [r["d_max_end"] for r in rows], "o-", label="d_max")
    ax[0].plot([r["ca_g"] for r in rows], [r["d_mean_end"] for r in rows], "s--", label="d_mean")
    ax[0].axvline(0.72, color="k", ls=":", lw=1, label="reference: d_max = 1 at Ca_G = 0.72")
    ax[0].set_xlabel(r"Ca$_G = \mu\dot\gamma a/G_s$")
    ax[0].set_ylabel(fr"damage at $\dot\gamma t$ = {args.gamma_t:g}")
    ax[0].legend(fontsize=8)
    for row in rows:
        d = np.loadtxt(runs_dir / f"a{args.radius:g}_cag{row['ca_g']:g}{args.tag}.csv",
                       delimiter=",", skiprows=1)
        ax[1].plot(d[:, 0], d[:, 1], label=f"Ca_G={row['ca_g']:g}")
    ax[1].set_xlabel(r"$\dot\gamma t$")
    ax[1].set_ylabel("d_max")
    ax[1].legend(fontsize=8)
    fig.suptitle(f"neo-Hookean capsule in shear, Y_D = 0.2, Y_C = 2, a = {args.radius:g}")
    fig.tight_layout()
    fig.savefig(HERE / f"coupled_damage{args.tag}.png", dpi=120)


if __name__ == "__main__":
    main()
