"""Run time against error of the coupled cross-slot scene: which settings to choose.

    .venv/bin/python docs/validation/error_vs_time.py --ref runs/re40_n80 \\
        nodes_across:32=runs/evt/n32 nodes_across:40=runs/evt/n40 \\
        flow.precision:float32@32=runs/evt/n32_flow_f32 ...

Each run is given as ``GROUP:VALUE=DIR``: ``GROUP`` is the choice varied (``nodes_across``
for the resolution curve, otherwise a case key such as ``flow.precision``), ``VALUE`` its
value (``@N`` names the nodes across of a one-factor change) and ``DIR`` a finished run
folder, or a sweep folder holding one point. Every run is the same case (the study's Re = 40,
Ca = 0.2 cell, ``cases/paper/re40.toml`` with ``case.t_end`` given; or its Re = 0.4 cell,
``cases/paper/study/re0.4_resolution.toml``, written to ``--out-json`` and ``--out-csv/png``
of their own) with one choice changed, and is compared with the reference run ``--ref`` (the
finest resolution affordable):

* ``dxz``: ``max |D_XZ(t) - D_XZ,ref(t)| / max D_XZ,ref`` over ``0 <= t U/l <= t_exit,ref``
  (the cross-slot window; the run's series interpolated to the reference's times);
* ``dbar_max``, ``dmax``, ``cbar_exit``: ``|q - q_ref| / |q_ref|`` of the largest
  area-averaged damage, the largest nodal damage at the end and the volume-averaged solute
  concentration inside the cell when it leaves the cross-slot region.

The definitions of t = 0, the exit time and the outputs are those of ``docs/paper/study.py``
(:func:`read_run`). The cost of a run, ``cost_s``, is what it takes from nothing: the flow's
spin-up (``timings_s.flow.initialize`` of the run that computed it; a run that started from the
spun-up flow cache takes the figure of the run that saved it, named in the point's ``log.txt``)
plus the coupled steps it needs to reach the reference's ``t_end`` at the per-step time of
its coupled loop (``(flow.total - flow.initialize) / steps run``, which holds for a restarted
run too), so that runs of different lengths compare. Where a sweep folder
``DIR`` has ``DIR.time`` next to it (``real user sys`` of the whole sweep command, bash's
``time`` with ``TIMEFORMAT="%R %U %S"``), its CPU time is reported too. The observed order of
convergence with resolution is the least-squares slope of ``log e`` against ``log(1/N)`` over the
``nodes_across`` runs (``--order-min-nodes``: only those in the asymptotic range;
``observed_order_all`` keeps the fit over all of them). That slope treats the reference as
exact; ``observed_order_finite_ref`` does not: with ``q(N) = q* + C N^-p`` the error against the
reference's ``N_ref`` is ``e(N) = |C| (N^-p - N_ref^-p)``, fitted for ``p`` (least squares of
``log e``, ``C`` eliminated) over the same runs; it is None where the best ``p`` lies on the
searched range's bounds (0.1, 20). For each output, the cheapest run (by wall time) within 1 %, 5 % and
10 % of the reference is the preset (by ``cost_s``); the reference itself is the fallback.

Run folders need not outlive the table: ``--ref-recorded POINT`` takes the reference from the
study's recorded tables (``docs/paper/results.csv`` and its ``series/POINT.csv``, the series
thinned to at most about 400 samples by ``docs/paper/study.py``) instead of a run folder, and
``--keep-recorded`` keeps the rows of the existing ``--out-json`` whose labels are not given
again (their errors were computed against the same reference, which is checked). Against
that thinned series the D_XZ(t) difference is taken at the run's times, the reference
interpolated (its samples alone would miss the run's largest deviation).

Writes ``docs/validation/error_vs_time.{csv,png}`` and ``bench/results/error_vs_time.json``.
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

from study import read_run  # noqa: E402

OUTPUTS = ("dxz", "dbar_max", "dmax", "cbar_exit")
LEVELS = ((0.01, "preset_1pct"), (0.05, "preset_5pct"), (0.10, "preset_10pct"))


def run_folder(path) -> Path:
    """The run folder of ``path``: itself, or the single point of a sweep folder (finished or
    failed)."""
    p = Path(path)
    if (p / "summary.json").exists():
        return p
    runs = sorted(q / "run" for q in p.iterdir() if (q / "run" / "summary.json").exists()) \
        if p.is_dir() else []
    if len(runs) != 1:
        raise SystemExit(f"{path}: neither a run folder nor a sweep folder with one finished "
                         f"point (found {len(runs)})")
    return runs[0]


def cpu_time(path) -> dict:
    """``{"real_s", "cpu_s"}`` from ``<path>.time`` (the last line), or ``{}``."""
    f = Path(str(Path(path)).rstrip("/") + ".time")
    words = f.read_text().split() if f.exists() else []
    if len(words) < 3:  # absent, or the timing shell was stopped before the command ended
        return {}
    real, user, sys_ = (float(x) for x in words[-3:])
    return {"real_s": real, "cpu_s": user + sys_}


def _spinup_cache(run: Path) -> tuple[str | None, str | None]:
    """``(saved, loaded)``: the spun-up flow cache a run wrote or started from (its point log)."""
    log = run.parent / "log.txt"
    saved = loaded = None
    if log.exists():
        for line in log.read_text().splitlines():
            if "saved the spun-up flow to " in line:
                saved = line.split("saved the spun-up flow to ")[1].split()[0]
            elif "started from the cached spun-up flow " in line:
                loaded = line.split("started from the cached spun-up flow ")[1].split()[0]
    return saved, loaded


def cost(run: Path, spinups: dict, spinup_s: float | None = None,
         steps: int | None = None) -> dict:
    """Spin-up, per-step and total cost of a run from nothing (module docstring); ``spinups``
    maps a spun-up flow cache to the spin-up time of the run that saved it; ``steps``: the
    coupled steps to charge (default: the run's own)."""
    summ = json.loads((run / "summary.json").read_text())
    fl = summ["timings_s"]["flow"]
    ran = int(summ["steps"]) - int(summ.get("restarted_from", 0))
    steps = int(summ["steps"]) if steps is None else int(steps)
    per_step = (fl["total"] - fl["initialize"]) / ran
    if spinup_s is None:
        loaded = _spinup_cache(run)[1]
        spinup_s = spinups.get(loaded) if loaded else fl["initialize"]
    return {"spinup_s": spinup_s, "step_s": per_step, "steps": steps,
            "cost_s": None if spinup_s is None else spinup_s + steps * per_step}


def _failed_step(message: str) -> int | None:
    """The step an instability message names (``... at step N ...``)."""
    import re

    m = re.search(r"at step (\d+)", message)
    return int(m.group(1)) if m else None


def recorded_reference(point: str, here: Path = ROOT / "docs" / "paper") -> dict:
    """The record of ``point`` in ``here/results.csv`` with its series (``--ref-recorded``)."""
    from study import read_recorded

    recs = [r for r in read_recorded(here) if r.get("point") == point]
    if not recs:
        raise SystemExit(f"--ref-recorded {point!r}: no such point in {here / 'results.csv'}")
    rec = recs[0]
    if "series" not in rec:
        raise SystemExit(f"--ref-recorded {point!r}: no series {here / 'series' / point}.csv")
    return rec


def kept_rows(path: Path, ref: dict, labels) -> list:
    """The rows of the earlier result ``path`` whose labels are not in ``labels``, after checking
    that they were computed against ``ref`` (``--keep-recorded``)."""
    if not Path(path).exists():
        raise SystemExit(f"--keep-recorded: {path} does not exist")
    old = json.loads(Path(path).read_text())
    rows = old["runs"]
    base = next((r for r in rows if r["reference"]), None)
    for k in ("dbar_max", "dmax", "cbar_exit", "exit_time", "dxz_max"):
        if base is None or not np.isclose(base[f"{k}_value"], ref[k], rtol=1e-5):
            raise SystemExit(f"--keep-recorded: the rows of {path} were computed against another "
                             f"reference ({k}: {None if base is None else base[f'{k}_value']} "
                             f"against {ref[k]})")
    machine = old.get("cpu_model")
    return [{"cpu_model": machine, **r} for r in rows if r["label"] not in labels]


def errors(rec, ref, at: str = "ref") -> dict:
    """Relative errors of ``rec`` against ``ref`` (module docstring); the D_XZ(t) difference is
    taken at the reference's times (``at="ref"``, the run interpolated) or at the run's
    (``"run"``, the reference interpolated: for a thinned recorded reference, whose samples
    would miss the run's largest deviation)."""
    t_ref, d_ref = np.asarray(ref["series"]["t"]), np.asarray(ref["series"]["D_xz"], float)
    t_run, d_rec = np.asarray(rec["series"]["t"]), np.asarray(rec["series"]["D_xz"], float)
    t_hi = ref["exit_time"] if ref["exit_time"] is not None else t_ref[-1]
    t_hi = min(t_hi, float(t_run[-1]))
    m = (t_ref >= 0.0) & (t_ref <= t_hi)
    if at == "ref":
        diff = np.interp(t_ref[m], t_run, d_rec) - d_ref[m]
    else:
        k = (t_run >= 0.0) & (t_run <= t_hi)
        diff = d_rec[k] - np.interp(t_run[k], t_ref, d_ref)
    out = {"dxz": float(np.max(np.abs(diff)) / np.max(np.abs(d_ref[m])))}
    for k in ("dbar_max", "dmax", "cbar_exit"):
        q, q0 = rec[k], ref[k]
        out[k] = None if q is None or q0 is None else float(abs(q - q0) / abs(q0))
    return out


def observed_order(rows, output, min_nodes: int = 0) -> float | None:
    """Slope of log e against log(1/N) over the resolution runs with at least ``min_nodes``
    across (None with fewer than 2)."""
    pts = [(r["nodes_across"], r[output]) for r in rows
           if r["group"] == "nodes_across" and r.get(output) and not r["reference"]
           and r["nodes_across"] >= min_nodes]
    if len(pts) < 2:
        return None
    n, e = np.array(pts, dtype=float).T
    return float(-np.polyfit(np.log(n), np.log(e), 1)[0])


def observed_order_finite_ref(rows, output, n_ref: int, min_nodes: int = 0) -> float | None:
    """The order ``p`` of ``e(N) = |C| (N^-p - n_ref^-p)`` fitted to the resolution runs with at
    least ``min_nodes`` across (module docstring; None with fewer than 2, or on a bound)."""
    pts = [(r["nodes_across"], r[output]) for r in rows
           if r["group"] == "nodes_across" and r.get(output) and not r["reference"]
           and min_nodes <= r["nodes_across"] < n_ref]
    if len(pts) < 2:
        return None
    n, e = np.array(pts, dtype=float).T
    ps = np.linspace(0.1, 20.0, 19901)
    g = np.log(n[None, :] ** -ps[:, None] - float(n_ref) ** -ps[:, None])
    res = np.log(e)[None, :] - g
    cost = ((res - res.mean(axis=1, keepdims=True)) ** 2).sum(axis=1)
    i = int(np.argmin(cost))
    return None if i in (0, len(ps) - 1) else float(ps[i])


def presets(rows, output) -> dict:
    """The cheapest run within each tolerance of the reference (module docstring)."""
    out = {}
    for tol, key in LEVELS:
        ok = [r for r in rows if r["cost_s"] is not None and (
            r["reference"] or (r.get(output) is not None and r[output] <= tol))]
        best = min(ok, key=lambda r: r["cost_s"])
        out[key] = {"label": best["label"], "group": best["group"], "value": best["value"],
                    "nodes_across": best["nodes_across"], "cost_s": best["cost_s"],
                    "error": 0.0 if best["reference"] else best[output]}
    return out


def plot(rows, path, title="Re 40, Ca 0.2"):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    names = {"dxz": "$D_{XZ}(t)$", "dbar_max": r"$\bar d_{max}$", "dmax": "$d_{max}$",
             "cbar_exit": r"$\bar c$ at exit"}
    fig, axes = plt.subplots(1, len(OUTPUTS), figsize=(15, 3.8))
    res = sorted((r for r in rows if r["group"] == "nodes_across" and not r["reference"]),
                 key=lambda r: r["nodes_across"])
    others = [r for r in rows if r["group"] != "nodes_across"]
    for ax, k in zip(axes, OUTPUTS):
        res = [r for r in res if r["cost_s"] is not None]
        x = [r["cost_s"] for r in res if r.get(k)]
        y = [r[k] for r in res if r.get(k)]
        ax.loglog(x, y, "ko-", label="nodes across (float64, defaults)")
        for r in res:
            if r.get(k):
                ax.annotate(str(r["nodes_across"]), (r["cost_s"], r[k]), fontsize=7,
                            xytext=(3, 3), textcoords="offset points")
        for r in others:
            if r.get(k) and r["cost_s"] is not None:
                ax.loglog([r["cost_s"]], [r[k]], "s", label=f"{r['group']} = {r['value']}")
        for tol, _ in LEVELS:
            ax.axhline(tol, color="0.7", lw=0.6, ls=":")
        ref = next(r for r in rows if r["reference"])
        ax.axvline(ref["cost_s"], color="0.4", lw=0.8, ls="--")
        ax.annotate(f"{ref['nodes_across']} across (reference)", (ref["cost_s"], 0.012),
                    rotation=90, fontsize=6, ha="right")
        bad = [f"{r['label']}: unstable at t U/l = {r['failed_t']:.2f} ({r['failed_role']})"
               for r in rows if r.get("status") == "unstable" and r.get("failed_t") is not None]
        if bad:
            ax.text(0.02, 0.02, "\n".join(bad), transform=ax.transAxes, fontsize=6)
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("cost of the run from nothing [s]")
        ax.set_ylabel(f"relative error of {names[k]}")
        ax.set_title(names[k], fontsize=9)
    axes[0].legend(fontsize=6)
    fig.suptitle(f"{title} cross-slot: error against the finest run, and its cost "
                 "(dotted: 1, 5, 10 %)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument("--ref", help="the reference run folder")
    which.add_argument("--ref-recorded", metavar="POINT",
                       help="the reference from docs/paper/results.csv and series/POINT.csv "
                            "(e.g. re40_n80) when its run folder is gone; needs --keep-recorded "
                            "for its cost")
    p.add_argument("--keep-recorded", action="store_true",
                   help="keep the rows of --out-json whose labels are not given again")
    p.add_argument("--ref-cost-from", metavar="DIR",
                   help="an earlier segment of the reference run (the same case, shorter) whose "
                        "spin-up and per-step time stand for the reference's: a restarted "
                        "reference's summary holds only the restart, here measured while other "
                        "runs shared the machine")
    p.add_argument("--order-min-nodes", type=int, default=0, metavar="N",
                   help="fit the observed order over the resolution runs with at least N across "
                        "only (those in the asymptotic range)")
    p.add_argument("--note", default="", help="a sentence stored with the result")
    p.add_argument("--spinup-from", action="append", default=[], metavar="DIR",
                   help="a run folder (not in the table) that saved a spun-up flow cache other "
                        "runs started from: its spin-up time is charged to them (repeatable)")
    p.add_argument("runs", nargs="*", metavar="GROUP:VALUE=DIR")
    p.add_argument("--out-json", default=str(ROOT / "bench" / "results" / "error_vs_time.json"))
    p.add_argument("--out-csv", default=str(HERE / "error_vs_time.csv"))
    p.add_argument("--out-png", default=str(HERE / "error_vs_time.png"))
    args = p.parse_args(argv)
    from bench._stream import cpu_model

    machine = cpu_model()

    if args.ref_recorded and not args.keep_recorded:
        p.error("--ref-recorded needs --keep-recorded (the reference's cost is a kept row)")
    if not args.runs and not args.keep_recorded:
        p.error("no runs given")
    for item in args.runs:
        label, sep, path = item.partition("=")
        if not sep or not label.partition(":")[2]:
            p.error(f"{item!r}: expected GROUP:VALUE=DIR")
    if args.ref_recorded:
        ref_dir, ref = None, recorded_reference(args.ref_recorded)
    else:
        ref_dir = run_folder(args.ref)
        ref = read_run(ref_dir)
    folders = {item: run_folder(item.partition("=")[2]) for item in args.runs}
    spinups: dict = {}
    for run in [*folders.values(), *(run_folder(d) for d in args.spinup_from)]:
        saved = _spinup_cache(run)[0]
        timings = json.loads((run / "summary.json").read_text()).get("timings_s")
        if saved and timings:  # a failed run's summary has no timings
            spinups[saved] = timings["flow"]["initialize"]
    labels = {item.partition("=")[0] for item in args.runs}
    rows = kept_rows(args.out_json, ref, labels) if args.keep_recorded else []
    if ref_dir is not None:
        ref_cost = cost(ref_dir, spinups)
        if args.ref_cost_from:
            seg = cost(run_folder(args.ref_cost_from), {})
            ref_cost.update(spinup_s=seg["spinup_s"], step_s=seg["step_s"],
                            cost_s=seg["spinup_s"] + ref_cost["steps"] * seg["step_s"])
        rows = [r for r in rows if not r["reference"]]
        rows.insert(0, {"cpu_model": machine,
                        "label": f"nodes_across:{ref['nodes_across']}", "group": "nodes_across",
                        "value": str(ref["nodes_across"]), "reference": True,
                        "status": "completed", "nodes_across": ref["nodes_across"], **ref_cost,
                        **cpu_time(args.ref), **{k: 0.0 for k in OUTPUTS},
                        **{f"{k}_value": ref[k] for k in ("dbar_max", "dmax", "cbar_exit",
                                                          "exit_time", "dxz_max")}})
    for item in args.runs:
        label, sep, path = item.partition("=")
        group, _, value = label.partition(":")
        run = folders[item]
        summ = json.loads((run / "summary.json").read_text())
        if summ.get("status") == "failed":
            lat = json.loads((run / "case.resolved.json").read_text())["extra"]["case"]["lattice"]
            step = _failed_step(summ.get("error", ""))
            rows.append({"cpu_model": machine,
                         "label": label, "group": group, "value": value, "reference": False,
                         "nodes_across": lat["nodes_across"], "cost_s": None,
                         "status": "unstable", "failed_role": summ.get("failed_role"),
                         "failed_t": None if step is None else
                         (step - lat["t0_step"]) / lat["steps_per_t"],
                         "error": summ.get("error")})
            continue
        rec = read_run(run)
        to_ref_end = rec["t0_step"] + ref["t_end"] * rec["steps_per_t"]
        if rec["status"] != "completed":
            raise SystemExit(f"{path}: the run's status is {rec['status']!r}, not completed")
        rows.append({"cpu_model": machine,
                     "label": label, "group": group, "value": value, "reference": False,
                     "status": "completed", "nodes_across": rec["nodes_across"], **cost(run, spinups, steps=round(to_ref_end)),
                     **cpu_time(path),
                     **errors(rec, ref, at="run" if args.ref_recorded else "ref"),
                     **{f"{k}_value": rec[k] for k in ("dbar_max", "dmax", "cbar_exit",
                                                       "exit_time", "dxz_max")}})
    machines = sorted({r["cpu_model"] for r in rows if r.get("cpu_model")})
    result = {"cpu_model": machine, "cpu_models_of_rows": machines,
              "reference": args.ref_recorded or str(Path(args.ref).name),
              "reference_nodes_across": ref["nodes_across"],
              "definitions": __doc__.split("\n\n")[2].strip(),
              "order_min_nodes": args.order_min_nodes, "note": args.note,
              "outputs": {k: {"observed_order": observed_order(rows, k, args.order_min_nodes),
                              "observed_order_all": observed_order(rows, k),
                              "observed_order_finite_ref": observed_order_finite_ref(
                                  rows, k, ref["nodes_across"], args.order_min_nodes),
                              **presets(rows, k)} for k in OUTPUTS},
              "runs": rows}
    Path(args.out_json).write_text(json.dumps(result, indent=1) + "\n")
    cols = ["label", "group", "value", "nodes_across", "status", "failed_role", "failed_t",
            "cost_s", "spinup_s", "step_s", "cpu_s", *OUTPUTS,
            "dxz_max_value", "dbar_max_value", "dmax_value", "cbar_exit_value", "exit_time_value",
            "cpu_model"]
    with open(args.out_csv, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{r[k]:.4g}" if isinstance(r.get(k), float) else r.get(k, ""))
                        for k in cols})
    plot(rows, args.out_png, title=f"Re {ref['re']:g}, Ca {ref['ca']:g}")
    for k in OUTPUTS:
        print(k, json.dumps(result["outputs"][k]))
    return result


if __name__ == "__main__":
    main()
