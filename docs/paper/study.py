"""Tables and figures of the reference study's cross-slot results from finished sweep folders.

    .venv/bin/python docs/paper/study.py runs/study          # every sweep folder under it
    .venv/bin/python docs/paper/study.py runs/study --run 8=runs/re40_n80   # and a plain run

Each point of a sweep (``cellflow sweep cases/paper/study/<name>.toml --out runs/study/<name>``)
is read from its run folder: the diagnostics time series (``run.h5``), the membrane frames
(``membrane.h5``) and the resolved case (``case.resolved.json``: the study's groups and the
lattice values). Written next to this file:

* ``results.csv``: one row per run (``figure, re, ca, eta, nodes_across, damage, dxz_max,
  height_max, dbar_max, dmax, lysis_fraction, cbar_exit, exit_time, t_end, wall_s,
  restarted_from, point``: ``wall_s`` sums a sweep point's segments; for a plain run continued
  with ``--restart`` it is the last segment's, from step ``restarted_from``);
* ``series/<point>.csv``: t U/l, D_XZ, d-bar, d_max, c-bar, the centroid (x, z)/l of each run;
* ``fig8.png`` / ``fig8.csv``, ``fig13.png`` / ``fig13.csv`` when their runs are there.

Definitions (the study's, section 4): ``t = 0`` when a membrane node first reaches the plane
``x = -l`` and the cell has left the cross-slot region when no membrane node is inside the
central square ``|x - x_c| < l, |z - z_c| < l``; both are found from the membrane frames
(linear interpolation between frames), so their resolution is ``membrane.output_every`` steps.
``dxz_max`` and ``height_max`` (the largest ``membrane.height`` = a3/2a, a3 the cell's z extent)
are taken over ``0 <= t <= t_exit`` (the whole run after t = 0 when the cell has not
left); ``dbar_max`` is the largest area-averaged damage, ``dmax`` the largest nodal damage at the
end (damage never heals), ``lysis_fraction`` the fraction of membrane triangles with d = 1 at the
end, ``cbar_exit`` the volume-averaged solute concentration inside the cell at ``t_exit``
(in units of the inflow concentration).
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import h5py
import numpy as np

HERE = Path(__file__).resolve().parent
COLUMNS = ("figure", "re", "ca", "eta", "nodes_across", "damage", "dxz_max", "height_max",
           "dbar_max", "dmax", "lysis_fraction", "cbar_exit", "exit_time", "t_end", "wall_s",
           "restarted_from", "point")


def _crossing(t, v, target):
    """First time at which ``v(t)`` reaches ``target`` from below (linear between samples)."""
    hit = np.nonzero(v >= target)[0]
    if not hit.size:
        return None
    i = int(hit[0])
    if i == 0:
        return float(t[0])
    f = (target - v[i - 1]) / (v[i] - v[i - 1])
    return float(t[i - 1] + f * (t[i] - t[i - 1]))


def frame_extents(membrane_h5, centre, l):
    """Per membrane frame: the time (steps), the largest node x, and the number of nodes
    inside the central square of half-width ``l`` around ``centre = (x_c, z_c)``."""
    out = []
    with h5py.File(membrane_h5, "r") as f:
        for key in sorted(f["mesh"]):
            if key.startswith("topology"):
                continue
            g = f["mesh"][key]
            p = g["points"][...]
            inside = (np.abs(p[:, 0] - centre[0]) < l) & (np.abs(p[:, 2] - centre[1]) < l)
            out.append((float(g.attrs["time"]), float(p[:, 0].max()), int(inside.sum())))
    return np.array(out, dtype=float).reshape(-1, 3)


def _wall(run: Path, summary: dict) -> dict:
    """``wall_s`` of the whole run: the sum of a sweep point's segments (``../point.json``),
    else the summary's, which after a restart covers only the steps from ``restarted_from``."""
    point = run.parent / "point.json"
    if point.exists():
        segs = json.loads(point.read_text()).get("runs", [])
        if segs and all(r.get("wall_s") is not None for r in segs):
            return {"wall_s": float(sum(r["wall_s"] for r in segs)), "restarted_from": 0}
    return {"wall_s": summary.get("wall_s"), "restarted_from": summary.get("restarted_from", 0)}


def read_run(run_dir) -> dict:
    """One run's record (module docstring): scalars and the time series."""
    from runtime.output import read_diagnostics

    run = Path(run_dir)
    res = json.loads((run / "case.resolved.json").read_text())["extra"]["case"]
    g, lat = res["groups"], res["lattice"]
    d = read_diagnostics(run / "run.h5")
    summary = json.loads((run / "summary.json").read_text()) if (run / "summary.json").exists() else {}
    l = float(lat["l"])
    shape = lat["shape"]
    centre = (0.5 * (shape[0] - 1), 0.5 * (shape[2] - 1))
    fr = frame_extents(run / "membrane.h5", centre, l)
    t0 = _crossing(fr[:, 0], fr[:, 1], lat["x_minus_l"])
    spt = float(lat["steps_per_t"])
    t_exit = None
    if t0 is not None:
        entered = np.nonzero(fr[:, 2] > 0)[0]
        if entered.size:
            after = np.nonzero((np.arange(len(fr)) > entered[0]) & (fr[:, 2] == 0))[0]
            if after.size:
                i = int(after[0])  # between the last frame with nodes inside and the first without
                t_exit = float(0.5 * (fr[i - 1, 0] + fr[i, 0]))
    time = np.asarray(d["time"], dtype=float)
    t = (time - (t0 if t0 is not None else lat["t0_step"])) / spt
    window = (t >= 0) & ((t <= (t_exit - t0) / spt) if t_exit is not None else True)
    if not window.any():
        window = t >= t[0]
    a = float(lat["radius"])
    c_in = np.asarray(d.get("transport.c_inside", np.full_like(t, np.nan)), dtype=float)
    exit_t = (t_exit - t0) / spt if t_exit is not None else None
    rec = {
        "re": g["re"], "ca": g["ca"], "eta": g["eta"], "nodes_across": lat["nodes_across"],
        "damage": bool(g.get("damage", True)),
        "dxz_max": float(np.nanmax(np.asarray(d["membrane.D_xz"])[window])),
        "height_max": float(np.nanmax(np.asarray(d["membrane.height"])[window])),
        "dbar_max": float(np.nanmax(d["membrane.d_mean"])),
        "dmax": float(d["membrane.d_max"][-1]),
        "lysis_fraction": float(d["membrane.n_full_damage"][-1]) / int(lat["triangles"]),
        "cbar_exit": float(np.interp(exit_t, t, c_in)) if exit_t is not None else None,
        "exit_time": exit_t,
        "t_end": float(t[-1]),
        **_wall(run, summary),
        "status": summary.get("status"),
        "t0_step": t0, "steps_per_t": spt,
        "series": {"t": t, "D_xz": d["membrane.D_xz"], "d_mean": d["membrane.d_mean"],
                   "d_max": d["membrane.d_max"], "c_inside": c_in,
                   "x_over_l": (np.asarray(d["membrane.cx"]) - centre[0]) / l,
                   "z_over_l": (np.asarray(d["membrane.cz"]) - centre[1]) / l},
    }
    return rec


def sweep_points(root):
    """``(sweep name, point name, run folder)`` of every finished point under ``root``."""
    for sweep in sorted(Path(root).iterdir()):
        if not sweep.is_dir():
            continue
        for point in sorted(sweep.iterdir()):
            run = point / "run"
            if not all((run / f).exists() for f in ("summary.json", "run.h5", "membrane.h5")):
                continue
            if json.loads((run / "summary.json").read_text()).get("status") == "completed":
                yield sweep.name, point.name, run


def figure_of(sweep: str, rec: dict) -> str:
    """Which of the study's figures a run belongs to (the sweep files' naming)."""
    if sweep.endswith("_ca") or sweep.endswith("_nodamage"):
        return "8" if rec["ca"] == 0.2 else "13"
    if sweep.endswith("_eta"):
        return "14"
    return sweep


def write_series(name, rec):
    (HERE / "series").mkdir(exist_ok=True)
    s = rec["series"]
    keep = slice(None, None, max(1, len(s["t"]) // 400))
    with (HERE / "series" / f"{name}.csv").open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(list(s))
        for row in zip(*(np.asarray(v)[keep] for v in s.values())):
            w.writerow([f"{x:.6g}" for x in row])


def plot_fig8(recs, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    for r in sorted(recs, key=lambda r: (r["re"], not r["damage"])):
        s = r["series"]
        lab = (f"Re = {r['re']:g}, {r['nodes_across']} across"
               + ("" if r["damage"] else ", no damage"))
        ls = ("-" if r["nodes_across"] >= 80 else "-.") if r["damage"] else "--"
        m = s["t"] >= -0.2
        for k, (key, name) in enumerate((("D_xz", "$D_{XZ}$"), ("d_mean", r"$\bar d$"),
                                         ("c_inside", r"$\bar c$"))):
            if key != "D_xz" and not r["damage"]:
                continue
            line, = ax[k].plot(s["t"][m], np.asarray(s[key])[m], ls, label=lab)
            if r["exit_time"] is not None:
                ax[k].plot([r["exit_time"]], [np.interp(r["exit_time"], s["t"], s[key])], "o",
                           mfc="none", color=line.get_color())
            ax[k].set_xlabel("$t U / l$")
            ax[k].set_ylabel(name)
    for a, lab in zip(ax, "abc"):
        a.set_title(f"({lab})", loc="left")
    ax[0].legend(fontsize=8)
    fig.suptitle("Fig. 8: Ca = 0.2 (circles: the cell has left the cross-slot)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_vs(recs, key_x, path, title):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    for re in sorted({r["re"] for r in recs}):
        rr = sorted((r for r in recs if r["re"] == re and r["damage"]), key=lambda r: r[key_x])
        x = [r[key_x] for r in rr]
        for k, (key, name) in enumerate((("dxz_max", "$D_{XZ}^{max}$"),
                                         ("dbar_max", r"$\bar d_{max}$"),
                                         ("cbar_exit", r"$\bar c$ at exit"))):
            y = [np.nan if r[key] is None else r[key] for r in rr]
            ax[k].plot(x, y, "o-", label=f"Re = {re:g}")
            ax[k].set_xlabel({"ca": "Ca", "eta": r"$\eta$"}[key_x])
            ax[k].set_ylabel(name)
    for a, lab in zip(ax, "abc"):
        a.set_title(f"({lab})", loc="left")
    ax[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_table(path, rows, columns):
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(columns), extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if r.get(k) is None else
                            f"{r[k]:.6g}" if isinstance(r.get(k), float) else r.get(k))
                        for k in columns})


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("root", help="folder holding the sweep folders")
    p.add_argument("--run", action="append", default=[], metavar="FIGURE=DIR",
                   help="a finished run folder outside the sweeps and the study's figure it "
                        "belongs to (repeatable)")
    args = p.parse_args(argv)
    recs = []
    for item in args.run:
        fig, _, path = item.partition("=")
        rec = read_run(Path(path))
        rec["figure"], rec["point"] = fig, Path(path).name
        write_series(Path(path).name, rec)
        recs.append(rec)
    for sweep, point, run in sweep_points(args.root):
        rec = read_run(run)
        rec["figure"], rec["point"] = figure_of(sweep, rec), f"{sweep}/{point}"
        write_series(f"{sweep}__{point}", rec)
        recs.append(rec)
        print(json.dumps({k: v for k, v in rec.items() if k != "series"}), file=sys.stderr)
    if not recs:
        raise SystemExit(f"no finished runs under {args.root}")
    recs.sort(key=lambda r: (int(r["figure"]) if r["figure"].isdigit() else 99, r["re"], r["ca"],
                             r["eta"], r["nodes_across"], not r["damage"]))
    write_table(HERE / "results.csv", recs, COLUMNS)
    f8 = [r for r in recs if r["figure"] == "8"]
    if f8:
        plot_fig8(f8, HERE / "fig8.png")
        write_table(HERE / "fig8.csv", f8, COLUMNS)
    f13 = [r for r in recs if r["figure"] in ("8", "13") and r["damage"]
           and r["nodes_across"] == 40]
    if len(f13) > 1:
        plot_vs(f13, "ca", HERE / "fig13.png",
                f"Fig. 13: against Ca, {f13[0]['nodes_across']} nodes across 2l")
        write_table(HERE / "fig13.csv", sorted(f13, key=lambda r: (r["re"], r["ca"])), COLUMNS)
    print(f"wrote {HERE / 'results.csv'} ({len(recs)} runs)")


if __name__ == "__main__":
    main()
