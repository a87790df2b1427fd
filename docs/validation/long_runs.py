"""Long runs of the coupled cross-slot (issue 14 point 4): drift of the flow's mass, the total
solute and the membrane volume against time, through and after the cell's exit.

Each run is a shipped groups case (``cases/paper/NAME.toml``) with overrides, run in one
process (serial coupling, no output but the series); the flow's mass is summed over its fluid
nodes every ``--every`` steps inside the flow participant's own diagnostics call (so it is read
between steps; the series are recorded there too, so a run that fails keeps them). Writes ``<out>/<label>.csv`` (the series, one row per ``--every`` steps) and
``<out>/<label>.json`` (the case, the exit step, the drifts and the wall time)::

    NUMBA_NUM_THREADS=1 .venv/bin/python docs/validation/long_runs.py re40 \\
        --set nodes_across=16 pe=10 t_end=10 --label re40_n16 --out docs/validation/long_runs

The drifts (:func:`drifts`): the flow mass's largest relative departure from its value at
``t = 0`` (the coupled start, after the spin-up); the total solute's and the solute inside's
largest relative change after the exit; the membrane volume change's largest magnitude before
the exit and its change after it; the total solute's and the mass's largest relative change
over the last ``2 l/U`` of the run (the late drift); the total solute over the mass at the
end, minus 1 (0 when c = 1 at every fluid node of density 1: the box full of the inflow's
solute, as it becomes once the cell, with its c = 0 inside, has gone).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from coupler.config import case_from_dict  # noqa: E402
from coupler.groups import expand_case  # noqa: E402
from coupler.participant import ParticipantFailed  # noqa: E402
from coupler.registry import create  # noqa: E402
from coupler.transports.inprocess import run_inprocess  # noqa: E402

COLUMNS = ("step", "t", "mass", "total_solute", "solute_inside", "volume_change", "cz", "exited",
           "d_max", "max_velocity")


def case_data(name: str, overrides: dict) -> dict:
    """The shipped groups case ``name`` with ``overrides`` of its ``[case]`` keys (a key
    ``role.key`` sets that participant's key), output off, diagnostics every step."""
    data = tomllib.loads((ROOT / "cases" / "paper" / f"{name}.toml").read_text())
    for k, v in overrides.items():
        role, _, key = k.rpartition(".")
        data[role or "case"][key] = v
    for role in ("flow", "membrane", "transport"):
        data.setdefault(role, {})["output_every"] = 0
    data["membrane"]["diagnostics_every"] = 1
    data["coupling"].update(checkpoint_every=0, plots=False)
    return data


def run(data: dict, every: int = 20) -> dict:
    """Run the case; return the series (:data:`COLUMNS`, every ``every`` steps and the last;
    ``full``: every step), the lattice values, the exit step, the wall time and, for a run
    that failed, the failure (the series then stop at the last step every participant did)."""
    lattice = expand_case(data)["case"]["lattice"]
    case = case_from_dict(data)
    ps = {r: create(r, case) for r in case.roles}
    flow = ps["flow"]
    rows = {r: [] for r in ps}

    def recorded(role, plain):
        def diagnostics(step):
            d = dict(plain(step))
            if role == "flow":
                s = flow.solver
                d["mass"] = float(s.density()[~s.solid].sum(dtype=np.float64)) \
                    if step % every == 0 else float("nan")
            rows[role].append(d)
            return d
        return diagnostics

    for role, p in ps.items():
        p.diagnostics = recorded(role, p.diagnostics)
    t0 = time.perf_counter()
    failure = None
    try:
        run_inprocess(list(ps.values()), case.coupling.steps, "serial")
    except ParticipantFailed as exc:
        failure = str(exc)
    wall = time.perf_counter() - t0
    n = min(len(v) for v in rows.values())
    col = {(r, k): np.array([row[k] for row in v[:n]], dtype=float)
           for r, v in rows.items() for k in v[0]} if n else {}
    steps = np.arange(n)
    t = (steps - lattice["t0_step"]) / lattice["steps_per_t"]
    src = {"mass": ("flow", "mass"), "total_solute": ("transport", "total_solute"),
           "solute_inside": ("transport", "solute_inside"),
           "volume_change": ("membrane", "volume_change"), "cz": ("membrane", "cz"),
           "exited": ("membrane", "exited"), "d_max": ("membrane", "d_max"),
           "max_velocity": ("flow", "max_velocity")}
    full = {"step": steps, "t": t, **{k: col[v] for k, v in src.items()}}
    keep = (steps % every == 0) | (steps == n - 1)
    exit_step = int(col["membrane", "exit_step"][-1]) if n else -1
    return {"series": {k: v[keep] for k, v in full.items()}, "full": full, "lattice": lattice,
            "wall_s": wall, "exit_step": exit_step, "steps": n, "failure": failure}


def drifts(full: dict, t0_step: int, exit_step: int) -> dict:
    """Relative drifts of one run (module docstring); the exit keys only with an exit."""
    steps, t = full["step"], full["t"]
    after0 = steps >= max(t0_step, 0)
    late = after0 & (t >= t[-1] - 2.0)
    known = np.isfinite(full["mass"])
    mass = full["mass"][after0 & known]
    out = {"mass_rel_max": float(np.abs(mass / mass[0] - 1.0).max())}
    m = full["mass"][late & known]
    out["mass_last_2_rel"] = float(np.abs(m / m[0] - 1.0).max())
    before = steps < exit_step if exit_step >= 0 else np.ones_like(steps, bool)
    out["volume_change_max_before_exit"] = float(np.abs(full["volume_change"][before]).max())
    if exit_step >= 0:
        after = steps >= exit_step
        for k in ("total_solute", "solute_inside"):
            v = full[k][after]
            out[f"{k}_after_exit"] = float(np.abs(v - v[0]).max() / max(abs(v[0]), 1e-300))
        v = full["volume_change"][after]
        out["volume_change_after_exit"] = float(np.abs(v - v[0]).max())
    ts = full["total_solute"][after0]
    out["total_solute_rel_range"] = float((ts.max() - ts.min()) / abs(ts[0]))
    ts = full["total_solute"][late]
    out["total_solute_last_2_rel"] = float(np.abs(ts / ts[0] - 1.0).max())
    # with the cell gone the solute tends to the inflow's c = 1 everywhere: sum c -> sum rho
    out["total_solute_over_mass_end"] = float(full["total_solute"][known][-1] /
                                              full["mass"][known][-1] - 1.0)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("name", help="cases/paper/NAME.toml")
    ap.add_argument("--set", nargs="*", default=[], help="key=value overrides (TOML values)")
    ap.add_argument("--label", required=True)
    ap.add_argument("--out", default=str(ROOT / "docs" / "validation" / "long_runs"))
    ap.add_argument("--every", type=int, default=20)
    a = ap.parse_args(argv)
    over = {k: tomllib.loads(f"v = {v}")["v"] for k, v in (s.split("=", 1) for s in a.set)}
    data = case_data(a.name, over)
    res = run(data, a.every)
    L = res["lattice"]
    d = drifts(res["full"], L["t0_step"], res["exit_step"])
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / f"{a.label}.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        s = res["series"]
        for i in range(len(s["step"])):
            w.writerow([int(s["step"][i])] + [f"{float(s[c][i]):.10g}" for c in COLUMNS[1:]])
    summary = {"case": a.name, "overrides": over, "shape": L["shape"],
               "steps_per_t": L["steps_per_t"], "t0_step": L["t0_step"], "steps": res["steps"],
               "t_end_run": (res["steps"] - 1 - L["t0_step"]) / L["steps_per_t"],
               "exit_step": res["exit_step"],
               "exit_t": (res["exit_step"] - L["t0_step"]) / L["steps_per_t"]
               if res["exit_step"] >= 0 else None,
               "wall_s": round(res["wall_s"], 1), "failure": res["failure"], "drifts": d}
    (out / f"{a.label}.json").write_text(json.dumps(summary, indent=1) + "\n")
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
