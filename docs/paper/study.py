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
(in units of the inflow concentration), ``uptake_balance`` the solute gained inside by
``t_exit`` over what the membrane flux let in (the transport's ``uptake_balance``; for runs
written without it, from the sampled ``solute_inside`` and ``membrane_flux`` series): 1 when
the solute enters only through the membrane (docs/paper/README.md, "Uptake balance").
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
COLUMNS = ("figure", "re", "ca", "eta", "lambda_mu", "pe", "nodes_across", "damage", "dxz_max", "height_max",
           "dbar_max", "dmax", "lysis_fraction", "cbar_exit", "uptake_balance", "exit_time",
           "turn_deg", "t_end", "wall_s", "restarted_from", "point")
INTS = ("nodes_across", "restarted_from")
#: lambda_mu and Pe of the study's three cells, for rows of results.csv without those columns
STUDY_CELLS = {0.4: (0.5, 2.0), 40.0: (5.0, 20.0), 80.0: (7.0, 28.0)}
#: the design map's cell (cases/paper/study/design_map_inertial.toml): at fixed a, G_s, mu_in,
#: D and density, lambda_mu = 5 sqrt((Re/40)(0.2/Ca)) and Pe = 20 sqrt(Re Ca / 8); a run is
#: on the map when its lambda_mu and Pe are within MAP_RTOL of these (the study rounds Re 80's
#: 7.07 and 28.3 to 7 and 28)
MAP_RTOL = 0.015
#: how far past the exit (t U/l) Figs. 16/17 draw c-bar
C_AFTER_EXIT = 0.25
#: the map's planned points (the two design_map sweep files and the study's Ca = 0.2 runs)
MAP_GRID = {"re": (0.4, 4.0, 40.0, 80.0), "ca": (0.05, 0.1, 0.2), "eta": (0.0, 40.0)}
#: the minimum distance from the outlet axis, in l, at which the centroid's angle about it counts
TURN_R_MIN = 0.05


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


def turn_series(x, y, r_min=TURN_R_MIN):
    """The angle, in degrees, the point ``(x, y)`` (in l, from the outlet axis) has turned about
    the axis since the first sample: the running sum of the angle steps between consecutive
    samples that both lie at least ``r_min`` from it (an angle near the axis means nothing)."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.size < 2:
        return np.zeros_like(x)
    phi = np.arctan2(y, x)
    ok = np.hypot(x, y) >= r_min
    step = np.angle(np.exp(1j * np.diff(phi)))
    step[~(ok[1:] & ok[:-1])] = 0.0
    return np.degrees(np.concatenate([[0.0], np.cumsum(step)]))


def turn_angle(x, y, r_min=TURN_R_MIN):
    """How far the point turns about the outlet axis in all (:func:`turn_series`), in degrees,
    as an absolute value."""
    return float(abs(turn_series(x, y, r_min)[-1])) if np.size(x) else 0.0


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


def _finite_or_none(v):
    return v if v is not None and np.isfinite(v) else None


def uptake_balance(d):
    """The series of the solute gained inside over the membrane's inflow so far, from the
    diagnostics ``d`` (:func:`runtime.output.read_diagnostics`): the transport's own
    ``uptake_balance`` when written, else ``(S_in - S_in[0]) / integral of membrane_flux`` from
    the sampled series (trapezoids over the steps); None without a transport membrane. NaN
    where nothing has come in yet."""
    if "transport.uptake_balance" in d:
        return np.asarray(d["transport.uptake_balance"], dtype=float)
    if "transport.solute_inside" not in d or "transport.membrane_flux" not in d:
        return None
    s_in = np.asarray(d["transport.solute_inside"], dtype=float)
    flux = np.asarray(d["transport.membrane_flux"], dtype=float)
    step = np.asarray(d["step"], dtype=float)
    inflow = np.concatenate([[0.0], np.cumsum(0.5 * (flux[1:] + flux[:-1]) * np.diff(step))])
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(np.abs(inflow) > 1e-12, (s_in - s_in[0]) / inflow, np.nan)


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
    y_centre = 0.5 * (shape[1] - 1)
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
    balance = uptake_balance(d)
    x_l = (np.asarray(d["membrane.cx"]) - centre[0]) / l
    y_l = ((np.asarray(d["membrane.cy"]) - y_centre) / l if "membrane.cy" in d
           else np.full_like(t, np.nan))
    z_l = (np.asarray(d["membrane.cz"]) - centre[1]) / l
    rec = {
        "re": g["re"], "ca": g["ca"], "eta": g["eta"], "lambda_mu": g.get("lambda_mu"),
        "pe": g.get("pe"), "nodes_across": lat["nodes_across"],
        "damage": bool(g.get("damage", True)),
        "dxz_max": float(np.nanmax(np.asarray(d["membrane.D_xz"])[window])),
        "height_max": float(np.nanmax(np.asarray(d["membrane.height"])[window])),
        "dbar_max": float(np.nanmax(d["membrane.d_mean"])),
        "dmax": float(d["membrane.d_max"][-1]),
        "lysis_fraction": float(d["membrane.n_full_damage"][-1]) / int(lat["triangles"]),
        "cbar_exit": float(np.interp(exit_t, t, c_in)) if exit_t is not None else None,
        "uptake_balance": _finite_or_none(
            None if balance is None else
            float(np.interp(exit_t if exit_t is not None else t[-1], t, balance))),
        "exit_time": exit_t,
        "turn_deg": (turn_angle(x_l[window], y_l[window]) if "membrane.cy" in d else None),
        "t_end": float(t[-1]),
        **_wall(run, summary),
        "status": summary.get("status"),
        "t0_step": t0, "steps_per_t": spt,
        "series": {"t": t, "D_xz": d["membrane.D_xz"], "height": d["membrane.height"],
                   "d_mean": d["membrane.d_mean"], "d_max": d["membrane.d_max"],
                   "c_inside": c_in, "x_over_l": x_l, "y_over_l": y_l, "z_over_l": z_l},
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
    """The first of the study's figures a run belongs to (the sweep files' naming): the Ca sweeps
    8 (Ca = 0.2) and 13, the eta sweeps 14 at Re 0.4 and 40 and 15 at Re 80 (they also make
    Figs. 16-18), the design map's sweeps ``map``. A sweep at another resolution than the
    sweep file it repeats carries ``_n<nodes across>`` after its name (``re40_eta_n80``)."""
    head, _, tail = sweep.rpartition("_n")
    if head and tail.isdigit():
        sweep = head
    if sweep.endswith("_ca") or sweep.endswith("_nodamage"):
        return "8" if rec["ca"] == 0.2 else "13"
    if sweep.endswith("_eta"):
        return "15" if rec["re"] >= 60 else "14"
    if sweep.startswith("design_map"):
        return "map"
    return sweep


def series_name(point: str) -> str:
    """The file name (without ``.csv``) of a run's series under ``series/``."""
    return point.replace("/", "__")


def read_recorded(here: Path) -> list:
    """The records already in ``here/results.csv``, with their ``series/`` where written: runs
    whose folders are gone stay in the tables and the figures."""
    path = Path(here) / "results.csv"
    if not path.exists():
        return []
    recs = []
    with path.open(newline="") as fh:
        for row in csv.DictReader(fh):
            rec = {}
            for k, v in row.items():
                if k in ("figure", "point"):
                    rec[k] = v
                elif k == "damage":
                    rec[k] = v == "True"
                elif v in ("", None):
                    rec[k] = None
                else:
                    rec[k] = int(float(v)) if k in INTS else float(v)
            if rec.get("lambda_mu") is None and rec.get("re") in STUDY_CELLS:
                rec["lambda_mu"], rec["pe"] = STUDY_CELLS[rec["re"]]
            ser = Path(here) / "series" / f"{series_name(rec['point'])}.csv"
            if ser.exists():
                data = np.genfromtxt(ser, delimiter=",", names=True)
                rec["series"] = {n: np.atleast_1d(data[n]) for n in data.dtype.names}
            recs.append(rec)
    return recs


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
    """Fig. 8: D_XZ, d-bar and c-bar against t U/l; one colour per Re and resolution in every
    panel, the run without damage in its damaged twin's colour, dashed or dotted."""
    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    pairs = sorted({(r["re"], r["nodes_across"]) for r in recs})
    colour = {key: f"C{k}" for k, key in enumerate(pairs)}
    for r in sorted(recs, key=lambda r: (r["re"], not r["damage"])):
        s = r["series"]
        lab = (f"Re = {r['re']:g}, {r['nodes_across']} across"
               + ("" if r["damage"] else ", no damage"))
        ls = ("-" if r["nodes_across"] >= 80 else "-.") if r["damage"] else \
            ("--" if r["nodes_across"] >= 80 else ":")
        m = s["t"] >= -0.2
        for k, (key, name) in enumerate((("D_xz", "$D_{XZ}$"), ("d_mean", r"$\bar d$"),
                                         ("c_inside", r"$\bar c$"))):
            if key != "D_xz" and not r["damage"]:
                continue
            c = colour[(r["re"], r["nodes_across"])]
            ax[k].plot(s["t"][m], np.asarray(s[key])[m], ls, color=c, label=lab)
            if r["exit_time"] is not None:
                ax[k].plot([r["exit_time"]], [np.interp(r["exit_time"], s["t"], s[key])], "o",
                           mfc="none", color=c)
            ax[k].set_xlabel("$t U / l$")
            ax[k].set_ylabel(name)
    for a, lab in zip(ax, "abc"):
        a.set_title(f"({lab})", loc="left")
    ax[0].legend(fontsize=8)
    fig.suptitle("Fig. 8: Ca = 0.2 (circles: the cell has left the cross-slot)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_vs(recs, key_x, path, title, extra=()):
    """D_XZ max, d-bar max and c-bar at exit against ``key_x`` (Figs. 13, 14), one curve per
    Re; ``extra`` runs (another resolution) as open squares."""
    plt = _plt()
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
    for r in extra:
        for k, key in enumerate(("dxz_max", "dbar_max", "cbar_exit")):
            if r[key] is not None:
                ax[k].plot([r[key_x]], [r[key]], "s", mfc="none", color="k",
                           label=f"Re = {r['re']:g}, {r['nodes_across']} across" if k == 0 else None)
    for a, lab in zip(ax, "abc"):
        a.set_title(f"({lab})", loc="left")
    ax[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def plot_regimes(recs, eta, path, title, fine=()):
    """Figs. 16/17: a3/2a, d-bar and c-bar against t U/l for each Re at one eta; c-bar up to
    ``C_AFTER_EXIT`` past the exit (further on, as the cell nears the outlet plane, it rises
    steeply: docs/paper/README.md). ``fine``: runs at a finer resolution, drawn solid in their
    Re's colour, ``recs`` then dashed."""
    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.6))
    colours = {re_: f"C{k}" for k, re_ in enumerate(sorted({r["re"] for r in (*recs, *fine)}))}
    runs = [(r, "--" if fine else "-") for r in sorted(recs, key=lambda r: r["re"])]
    runs += [(r, "-") for r in sorted(fine, key=lambda r: r["re"])]
    for r, style in runs:
        s = r.get("series")
        if s is None or "height" not in s:
            continue
        m = s["t"] >= -0.2
        label = f"Re = {r['re']:g}" + (f", {r['nodes_across']} across" if fine else "")
        for k, key in enumerate(("height", "d_mean", "c_inside")):
            mk = m.copy()
            if key == "c_inside" and r["exit_time"] is not None:
                mk &= s["t"] <= r["exit_time"] + C_AFTER_EXIT
            ax[k].plot(s["t"][mk], np.asarray(s[key])[mk], style, color=colours[r["re"]],
                       label=label)
            if r["exit_time"] is not None:
                ax[k].plot([r["exit_time"]], [np.interp(r["exit_time"], s["t"], s[key])], "o",
                           mfc="none", color=colours[r["re"]])
    for a, lab, name in zip(ax, "abc", ("$a_3 / 2a$", r"$\bar d$", r"$\bar c$")):
        a.set_title(f"({lab})", loc="left")
        a.set_xlabel("$t U / l$")
        a.set_ylabel(name)
    ax[0].legend(fontsize=8)
    fig.suptitle(title + f" (eta = {eta:g}; circles: the cell has left the cross-slot)",
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_fig18(recs, path, title, extra=()):
    """Fig. 18: d-bar max against eta, one curve per Re; ``extra`` runs as open squares."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.6, 3.6))
    for re in sorted({r["re"] for r in recs}):
        rr = sorted((r for r in recs if r["re"] == re), key=lambda r: r["eta"])
        ax.plot([r["eta"] for r in rr], [r["dbar_max"] for r in rr], "o-", label=f"Re = {re:g}")
    for r in extra:
        ax.plot([r["eta"]], [r["dbar_max"]], "s", mfc="none", color="k",
                label=f"Re = {r['re']:g}, {r['nodes_across']} across")
    ax.set_xlabel(r"$\eta$")
    ax.set_ylabel(r"$\bar d_{max}$")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.set_title(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_turn(recs, path, title):
    """Fig. 15's trajectory: the mass centre seen along the outlet (z) axis, and the angle it
    has turned about that axis against t U/l (:func:`turn_series`), one curve per run."""
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.8))
    for r in sorted(recs, key=lambda r: r["re"]):
        s = r.get("series")
        if s is None or "y_over_l" not in s or not np.isfinite(s["y_over_l"]).any():
            continue
        m = s["t"] >= 0
        if r["exit_time"] is not None:
            m &= s["t"] <= r["exit_time"]
        lab = f"Re = {r['re']:g}, eta = {r['eta']:g}"
        ax[0].plot(s["x_over_l"][m], s["y_over_l"][m], "-", label=lab)
        ax[1].plot(s["t"][m], turn_series(s["x_over_l"][m], s["y_over_l"][m]), "-",
                   label=lab + f" ({r['turn_deg']:.0f} deg)" if r.get("turn_deg") is not None
                   else lab)
    ax[0].plot([-1, 1, 1, -1, -1], [-1, -1, 1, 1, -1], "k-", lw=0.8)
    ax[0].set_aspect("equal")
    ax[0].set_xlabel("x / l")
    ax[0].set_ylabel("y / l")
    ax[0].set_title("(a) mass centre, seen along z (t = 0 to the exit)", fontsize=8.5)
    ax[1].set_xlabel("$t U / l$")
    ax[1].set_ylabel("turn about the z-axis (deg)")
    ax[1].set_title("(b)", loc="left")
    ax[1].legend(fontsize=7)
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


def map_cell(re: float, ca: float) -> tuple:
    """``(lambda_mu, Pe)`` of the design map's fixed cell at ``(Re, Ca)`` (see ``MAP_RTOL``)."""
    return 5.0 * np.sqrt(re / 40.0 * 0.2 / ca), 20.0 * np.sqrt(re * ca / 8.0)


def on_map(r) -> bool:
    """Whether a run is a point of the design map: the fixed cell, damage, 40 across."""
    if not r["damage"] or r["nodes_across"] != 40 or r.get("lambda_mu") is None:
        return False
    lam, pe = map_cell(r["re"], r["ca"])
    return (abs(r["lambda_mu"] / lam - 1) <= MAP_RTOL and abs(r["pe"] / pe - 1) <= MAP_RTOL)


def plot_design_map(recs, path, title):
    """The design map: c-bar at exit, d-bar max and the lysed fraction (membrane at d = 1) on
    the Re x Ca plane, one row per eta; the value written at each point, an empty circle
    where a point of ``MAP_GRID`` has no run yet. Re is drawn as equally spaced categories
    (its values 0.4, 4, 40, 80 are not evenly spread on any scale, and the labels of 40 and 80
    would overlap on a log axis)."""
    plt = _plt()
    etas = sorted({r["eta"] for r in recs} | set(MAP_GRID["eta"]))
    res = sorted({r["re"] for r in recs} | set(MAP_GRID["re"]))
    cas = sorted({r["ca"] for r in recs} | set(MAP_GRID["ca"]))
    fig, axes = plt.subplots(len(etas), 3, figsize=(12, 3.4 * len(etas)), squeeze=False)
    cols = (("cbar_exit", r"$\bar c$ at exit", "{:.3g}"), ("dbar_max", r"$\bar d_{max}$", "{:.2g}"),
            ("lysis_fraction", "lysed fraction (d = 1)", "{:.2g}"))
    for i, eta in enumerate(etas):
        for j, (key, name, fmt) in enumerate(cols):
            ax = axes[i, j]
            have = {(r["re"], r["ca"]): r for r in recs if r["eta"] == eta}
            vals = [have[k][key] for k in have if have[k][key] is not None]
            vmax = max(vals) if vals and max(vals) > 0 else 1.0
            for xi, re in enumerate(res):
                for ca in cas:
                    r = have.get((re, ca))
                    v = None if r is None else r[key]
                    if v is None:
                        ax.plot(xi, ca, "o", mfc="none", mec="0.6", ms=16)
                        continue
                    ax.scatter([xi], [ca], c=[v], cmap="viridis", vmin=0.0, vmax=vmax, s=260)
                    ax.annotate(fmt.format(v), (xi, ca), textcoords="offset points",
                                xytext=(0, 11), ha="center", fontsize=7.5)
            ax.set_xticks(range(len(res)), [f"{re:g}" for re in res])
            ax.set_xlim(-0.5, len(res) - 0.5)
            ax.set_ylim(0, max(cas) * 1.25)
            ax.set_xlabel("Re")
            ax.set_ylabel("Ca")
            ax.set_title(f"{name}, eta = {eta:g}", fontsize=9)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def design_map(recs):
    """The design map's points (:func:`on_map`, at the eta of ``MAP_GRID``), one per
    (Re, Ca, eta) (the latest-listed where two runs share a point), sorted."""
    pts = {}
    for r in recs:
        if on_map(r) and r["eta"] in MAP_GRID["eta"]:
            pts[(r["eta"], r["re"], r["ca"])] = r
    return [pts[k] for k in sorted(pts)]


#: the columns of the README's tables: (header, key, format)
MD_COLUMNS = (("Re", "re", "{:g}"), ("Ca", "ca", "{:g}"), ("eta", "eta", "{:g}"),
              ("lambda_mu", "lambda_mu", "{:.4g}"), ("Pe", "pe", "{:.4g}"),
              ("across", "nodes_across", "{:d}"), ("D_XZ max", "dxz_max", "{:.3f}"),
              ("a3/2a max", "height_max", "{:.3f}"), ("d-bar max", "dbar_max", "{:.3g}"),
              ("d_max", "dmax", "{:.3g}"), ("at d = 1", "lysis_fraction", "{:.3g}"),
              ("exit t U/l", "exit_time", "{:.2f}"), ("c-bar at exit", "cbar_exit", "{:.3g}"),
              ("turn (deg)", "turn_deg", "{:.0f}"), ("wall s", "wall_s", "{:.0f}"))


def markdown_table(rows) -> str:
    """The rows as a Markdown table of ``MD_COLUMNS`` (empty cells: no value, e.g. no exit)."""
    head = "| " + " | ".join(h for h, _, _ in MD_COLUMNS) + " |"
    rule = "|" + "|".join("---:" for _ in MD_COLUMNS) + "|"
    body = ["| " + " | ".join("" if r.get(k) is None else f.format(r[k])
                              for _, k, f in MD_COLUMNS) + " |" for r in rows]
    return "\n".join([head, rule, *body])


def update_readme(path: Path, tables: dict) -> list:
    """Replace each ``<!-- study.py: NAME -->`` ... ``<!-- /study.py -->`` block of ``path`` by
    ``tables[NAME]``; returns the names replaced (a block without a table is left)."""
    path = Path(path)
    if not path.exists():
        return []
    text, done = path.read_text(), []
    for name, table in tables.items():
        start, end = f"<!-- study.py: {name} -->", "<!-- /study.py -->"
        i = text.find(start)
        if i < 0:
            continue
        j = text.find(end, i)
        if j < 0:
            raise SystemExit(f"{path}: {start} has no {end}")
        text = text[:i] + start + "\n" + table + "\n" + text[j:]
        done.append(name)
    path.write_text(text)
    return done


def _sort_key(r):
    return (int(r["figure"]) if str(r["figure"]).isdigit() else 99, r["re"], r["ca"], r["eta"],
            r["nodes_across"], not r["damage"])


def write_figures(recs, here):
    """Every figure whose runs are in ``recs`` (PNG, and its numbers as CSV next to it);
    returns the README's tables (:func:`update_readme`) by name."""
    tables = {}
    f8 = [r for r in recs if r["figure"] == "8"]
    if f8:
        plot_fig8(f8, here / "fig8.png")
        write_table(here / "fig8.csv", f8, COLUMNS)
    f13 = [r for r in recs if r["figure"] in ("8", "13") and r["damage"]
           and r["nodes_across"] == 40 and r["eta"] == 0]
    if len(f13) > 1:
        plot_vs(f13, "ca", here / "fig13.png",
                f"Fig. 13: against Ca, {f13[0]['nodes_across']} nodes across 2l")
        write_table(here / "fig13.csv", sorted(f13, key=lambda r: (r["re"], r["ca"])), COLUMNS)
    # the eta figures: Ca = 0.2 with damage at 40 across (eta = 0 from the Ca sweeps)
    visc = [r for r in recs if r["damage"] and r["nodes_across"] == 40 and r["ca"] == 0.2
            and r["figure"] in ("8", "14", "15")]
    f14 = [r for r in visc if r["re"] < 60]
    fine = [r for r in recs if r["damage"] and r["nodes_across"] > 40 and r["ca"] == 0.2
            and r["figure"] in ("8", "14", "15")]
    if len({r["eta"] for r in f14}) > 1:
        plot_vs(f14, "eta", here / "fig14.png", "Fig. 14: against eta, Ca = 0.2, 40 nodes across 2l"
                " (squares: finer)", extra=[r for r in fine if r["re"] < 60])
        write_table(here / "fig14.csv", sorted(f14, key=lambda r: (r["re"], r["eta"])), COLUMNS)
    if visc:
        tables["eta"] = markdown_table(sorted(visc + fine, key=lambda r: (r["re"], r["eta"],
                                                                           r["nodes_across"])))
    for fig, eta in (("16", 10.0), ("17", 40.0)):
        rr = [r for r in visc if r["eta"] == eta]
        ff = [r for r in fine if r["eta"] == eta]
        if len(rr) > 1:
            res = "40 nodes across 2l" + (
                f" (dashed) and {', '.join(sorted({str(r['nodes_across']) for r in ff}))} "
                "(solid)" if ff else "")
            plot_regimes(rr, eta, here / f"fig{fig}.png",
                         f"Fig. {fig}: the three regimes, Ca = 0.2, {res}", fine=ff)
            write_table(here / f"fig{fig}.csv",
                        sorted(rr + ff, key=lambda r: (r["nodes_across"], r["re"])), COLUMNS)
    if len({r["eta"] for r in visc}) > 1:
        plot_fig18(visc, here / "fig18.png", "Fig. 18: Ca = 0.2, 40 nodes across 2l", extra=fine)
        write_table(here / "fig18.csv", sorted(visc, key=lambda r: (r["re"], r["eta"])), COLUMNS)
    dm = design_map(recs)
    if dm:
        cost = sum(r["wall_s"] or 0.0 for r in dm)
        plot_design_map(dm, here / "design_map.png",
                        f"Delivery design map: one cell (lambda_mu, Pe from Re and Ca), 40 nodes "
                        f"across 2l; {len(dm)} runs, {cost / 3600:.1f} h of run time")
        write_table(here / "design_map.csv", dm, COLUMNS)
        tables["design_map"] = markdown_table(dm) + (
            f"\n\n{len(dm)} of {np.prod([len(v) for v in MAP_GRID.values()])} points; "
            f"run time {cost:.0f} s ({cost / 3600:.2f} h) summed over the runs' wall_s, "
            "each on the 2-core machine it ran on")
    turn = [r for r in visc if r["eta"] == 10.0]
    if any(r["re"] >= 60 for r in turn):
        plot_turn(turn, here / "fig15_turn.png",
                  "Fig. 15: the mass centre's path, eta = 10, Ca = 0.2, 40 nodes across 2l")
        write_table(here / "fig15_turn.csv", sorted(turn, key=lambda r: r["re"]), COLUMNS)
    return tables


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("root", help="folder holding the sweep folders")
    p.add_argument("--run", action="append", default=[], metavar="FIGURE=DIR",
                   help="a finished run folder outside the sweeps and the study's figure it "
                        "belongs to (repeatable)")
    p.add_argument("--no-recorded", action="store_true",
                   help="tabulate only the run folders found, not the rows already in "
                        "results.csv whose folders are not there")
    args = p.parse_args(argv)
    recs = []
    for item in args.run:
        fig, _, path = item.partition("=")
        rec = read_run(Path(path))
        rec["figure"], rec["point"] = fig, Path(path).name
        write_series(series_name(rec["point"]), rec)
        recs.append(rec)
    for sweep, point, run in sweep_points(args.root):
        rec = read_run(run)
        rec["figure"], rec["point"] = figure_of(sweep, rec), f"{sweep}/{point}"
        write_series(series_name(rec["point"]), rec)
        recs.append(rec)
        print(json.dumps({k: v for k, v in rec.items() if k != "series"}), file=sys.stderr)
    found = len(recs)
    if not args.no_recorded:
        have = {r["point"] for r in recs}
        recs += [r for r in read_recorded(HERE) if r["point"] not in have]
    if not recs:
        raise SystemExit(f"no finished runs under {args.root}")
    recs.sort(key=_sort_key)
    write_table(HERE / "results.csv", recs, COLUMNS)
    tables = write_figures(recs, HERE)
    done = update_readme(HERE / "README.md", tables)
    print(f"wrote {HERE / 'results.csv'} ({len(recs)} runs, {found} from run folders, "
          f"{len(recs) - found} kept from the table); README tables: {', '.join(done) or 'none'}")


if __name__ == "__main__":
    main()
