"""The uptake balance of coupled cross-slot runs: the solute gained inside the cell against what
the membrane flux let in, over the run.

    .venv/bin/python docs/validation/uptake_balance.py LABEL=RUN_DIR [LABEL=RUN_DIR ...]

For each run folder (``cellflow run`` output, or a sweep point's ``run``), the balance series
``B(t) = (S_in(t) - S_in(0)) / sum F_in`` (:func:`docs.paper.study.uptake_balance`: the
transport's ``uptake_balance`` diagnostic, or the sampled ``solute_inside`` and
``membrane_flux`` series of runs written without it) against ``t U/l``, with the cell's
centroid z, c-bar and the exit time (``docs/paper/study.py`` :func:`read_run`). B = 1 when the
solute enters only through the membrane; its departure is solute the moving-membrane terms
of the transport create or remove (docs/transport_membrane_bc.md, "Moving membrane over
long distances").

Writes ``docs/validation/uptake_balance.csv`` (one row per run: the balance at the exit and at
the end, c-bar there, U/D of the lattice) and ``uptake_balance.png``.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT / "docs" / "paper"))
sys.path.insert(0, str(ROOT))

from study import read_run, uptake_balance  # noqa: E402


def run_row(label: str, run: Path) -> dict:
    """The balance of one run: at its exit and at its end, with what sets the transport's
    resolution (``U/D`` in lattice units, the membrane scheme)."""
    from runtime.output import read_diagnostics

    rec = read_run(run)
    d = read_diagnostics(run / "run.h5")
    b = uptake_balance(d)
    if b is None:
        raise SystemExit(f"{run}: no transport membrane diagnostics")
    resolved = json.loads((run / "case.resolved.json").read_text())
    lat = resolved["extra"]["case"]["lattice"]
    tr = resolved["sections"].get("transport", {})
    t = rec["series"]["t"]
    c = np.asarray(rec["series"]["c_inside"], dtype=float)

    def at(tt):
        return float(np.interp(tt, t, b)), float(np.interp(tt, t, c))

    end_b, end_c = at(t[-1])
    exit_b, exit_c = at(rec["exit_time"]) if rec["exit_time"] is not None else (None, None)
    u_over_d = float(lat["u_mean"]) / float(tr["diffusivity"]) if "diffusivity" in tr else None
    return {"label": label, "re": rec["re"], "ca": rec["ca"], "eta": rec["eta"], "pe": rec["pe"],
            "nodes_across": rec["nodes_across"],
            "membrane_scheme": tr.get("membrane_scheme", "link_flux"), "u_over_d": u_over_d,
            "exit_time": rec["exit_time"], "balance_exit": exit_b, "cbar_exit": exit_c,
            "t_end": float(t[-1]), "balance_end": end_b, "cbar_end": end_c,
            "series": (t, b, np.asarray(rec["series"]["z_over_l"], dtype=float))}


def plot(rows, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for r in rows:
        t, b, z = r["series"]
        m = np.isfinite(b) & (t >= 0)
        line, = ax[0].semilogy(t[m], b[m], label=r["label"])
        ax[1].semilogy(z[m], b[m], color=line.get_color())
        if r["exit_time"] is not None:
            ax[0].plot([r["exit_time"]], [r["balance_exit"]], "o", mfc="none",
                       color=line.get_color())
    ax[0].set_xlabel("$t U / l$")
    ax[1].set_xlabel("cell centroid $z / l$ (outlet arm from 1)")
    for a in ax:
        a.set_ylabel("uptake balance $B$")
        a.axhline(1.0, color="0.6", lw=0.6)
    ax[0].legend(fontsize=7)
    fig.suptitle("Solute gained inside / membrane inflow (1: all of it through the membrane; "
                 "circles: exit)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", metavar="LABEL=RUN_DIR")
    p.add_argument("--out-csv", default=str(HERE / "uptake_balance.csv"))
    p.add_argument("--out-png", default=str(HERE / "uptake_balance.png"))
    args = p.parse_args(argv)
    rows = []
    for item in args.runs:
        label, sep, path = item.partition("=")
        if not sep:
            p.error(f"{item!r}: expected LABEL=RUN_DIR")
        rows.append(run_row(label, Path(path)))
    cols = [k for k in rows[0] if k != "series"]
    with open(args.out_csv, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{r[k]:.4g}" if isinstance(r[k], float) else r[k]) for k in cols})
    plot(rows, args.out_png)
    for r in rows:
        print({k: v for k, v in r.items() if k != "series"})
    return rows


if __name__ == "__main__":
    main()
