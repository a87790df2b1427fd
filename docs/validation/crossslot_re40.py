"""The shipped Re 40 case (cases/paper/re40.toml) at a given resolution: D_XZ, d-bar, d_max and
c-bar against t U/l from a finished run, into ``crossslot_re40_n<N>.csv`` / ``.json`` next to
this file (the record the 40-vs-80 comparison reads).

    sed 's/^nodes_across = 80 .*/nodes_across = 40/' cases/paper/re40.toml > re40_n40.toml
    .venv/bin/cellflow run re40_n40.toml --out runs/re40_n40
    .venv/bin/python docs/validation/crossslot_re40.py runs/re40_n40

``compare(a, b)`` gives the largest difference of D_XZ(t U/l) between two records over their
common window (linear interpolation of the finer record onto the coarser one's times).
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
KEYS = ("membrane.D_xz", "membrane.d_mean", "membrane.d_max", "transport.c_inside",
        "membrane.cx", "membrane.cz", "membrane.volume_change")


def record(run_dir) -> dict:
    from coupler.groups import time_origin
    from runtime.output import read_diagnostics

    run = Path(run_dir)
    d = read_diagnostics(run / "run.h5")
    t0 = time_origin(run)
    resolved = json.loads((run / "case.resolved.json").read_text())["extra"]["case"]
    lat = resolved["lattice"]
    t = (d["time"] - t0["time"]) / t0["steps_per_t"]
    summary = json.loads((run / "summary.json").read_text())
    cols = {"t": t, **{k: d[k] for k in KEYS if k in d}}
    l, centre = lat["l"], 0.5 * (lat["shape"][0] - 1)
    return {"nodes_across": lat["nodes_across"], "groups": resolved["groups"],
            "t0_step": t0["time"], "t0_estimate": t0["estimate"], "steps_per_t": t0["steps_per_t"],
            "wall_s": summary.get("wall_s"), "status": summary.get("status"),
            "D_xz_max": float(np.nanmax(d["membrane.D_xz"])),
            "d_mean_max": float(np.nanmax(d["membrane.d_mean"])),
            "d_max_end": float(d["membrane.d_max"][-1]),
            "c_bar_end": float(d["transport.c_inside"][-1]),
            "t_end": float(t[-1]),
            "x_end_over_l": float((d["membrane.cx"][-1] - centre) / l),
            "z_end_over_l": float((d["membrane.cz"][-1] - centre) / l),
            "columns": cols}


def write(rec: dict) -> Path:
    n = rec["nodes_across"]
    cols = rec.pop("columns")
    keep = slice(None, None, 5)  # every 5th diagnostics row: the figures, not the raw series
    path = HERE / f"crossslot_re40_n{n}.csv"
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(cols))
        for row in zip(*(np.asarray(v)[keep] for v in cols.values())):
            w.writerow([f"{x:.6g}" for x in row])
    (HERE / f"crossslot_re40_n{n}.json").write_text(json.dumps(rec, indent=1) + "\n")
    return path


def compare(coarse_csv, fine_csv, key="membrane.D_xz", t_max=None) -> float:
    """Largest |D_XZ difference| over the common window ``0 <= t (<= t_max)`` of two records."""
    def load(p):
        with open(p) as fh:
            rows = list(csv.DictReader(fh))
        return np.array([float(r["t"]) for r in rows]), np.array([float(r[key]) for r in rows])
    tc, vc = load(coarse_csv)
    tf, vf = load(fine_csv)
    m = (tc >= 0) & (tc <= min(tc[-1], tf[-1], np.inf if t_max is None else t_max))
    return float(np.max(np.abs(vc[m] - np.interp(tc[m], tf, vf))))


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("run")
    args = p.parse_args()
    rec = record(args.run)
    print(write(rec), json.dumps({k: v for k, v in rec.items() if k != "groups"}, indent=1))
