"""Membrane damage of a neo-Hookean capsule in simple shear against the capillary number.

    .venv/bin/python docs/validation/coupled_damage.py --radius 4 --ca-g 0.15 0.3 0.45 0.6 0.7 0.8

Continuum damage (membrane_fem.damage) with Y_D = 0.2, Y_C = 2 (units of G_s), as in
Grandmaison, Brancherie & Salsac (J. Fluid Mech. 914, A25, 2021), Ca_G = mu gamma_dot a / G_s,
viscosity ratio 1, Re = 0.1, the capsule_shear scene (tests/validation/test_coupled_capsule_shear.py;
the flow's default TRT Lambda of that scene, flow_lbm.ib.sheet_magic, is recorded as ``magic``).
Writes coupled_damage.csv (per Ca: d_max and d_mean at the end, the deformation, where and when
damage first appeared) and coupled_damage.png (d_max against Ca, and d_max against time).

Run until steady (``--until-steady``; the d_max^inf(Ca_G) curve of coupled_damage.md)::

    .venv/bin/python docs/validation/coupled_damage.py --radius 6 --until-steady --cap 20 \\
        --ca-g 0.3 0.4 0.5 0.55 0.6 0.6625 0.75 --bisect 0.65 0.7 --width 0.04 \\
        --tag _steady_a6 --json

Each Ca_G is run in chunks of ``--chunk`` strain units, checkpointed and restarted
(bitwise, coupler.restart) until :func:`is_steady` holds or gamma_dot t reaches ``--cap``
(then reported as not steady). ``--bisect LO HI --width W`` then halves the bracket
[LO, HI] of the complete-damage onset (the smallest Ca_G whose steady d_max is 1) until it is
at most W wide. Writes coupled_damage{tag}.csv (one row per Ca_G with d_max_inf, the
gamma_dot t reached and whether it was steady) and, with ``--json``, paper_damage.json.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent


def _lib():
    path = HERE.parents[1] / "tests" / "validation" / "test_coupled_capsule_shear.py"
    spec = importlib.util.spec_from_file_location("capsule_shear_lib", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


STEADY_RATE = 0.005
"""Steady: d_max grows by less than this per unit of strain over the last STEADY_WINDOW ..."""
STEADY_MEAN_RATE = 0.004
"""... and the mean damage d-bar by less than this per unit of strain."""
STEADY_WINDOW = 4.0
"""Strain units over which the growth is measured."""
STEADY_MIN_GAMMA_T = 6.0
"""No verdict before this strain (damage starts at gamma_dot t ~ 1-2)."""
DEFINITION_OF_STEADY = (
    f"d_max = 1 reached (complete local damage), or, at gamma_dot t >= {STEADY_MIN_GAMMA_T:g}, "
    f"over the last {STEADY_WINDOW:g} units of strain d_max grew by less than "
    f"{STEADY_RATE * STEADY_WINDOW:g} ({STEADY_RATE:g} per unit) and the area-mean damage "
    f"d-bar by less than {STEADY_MEAN_RATE * STEADY_WINDOW:g} ({STEADY_MEAN_RATE:g} per unit); "
    "d_max^inf is d_max there. d_max alone is not enough: near the onset it can stand still "
    "for 8 units of strain while the damage spreads (d-bar rising) and then grow again")


def is_steady(gamma_t: np.ndarray, d_max: np.ndarray, d_mean: np.ndarray | None = None) -> bool:
    """Whether d_max(gamma_dot t) has reached its steady value (DEFINITION_OF_STEADY).

    Parameters
    ----------
    gamma_t, d_max : ndarray
        Strain and maximum damage, increasing in gamma_t.
    d_mean : ndarray, optional
        Area-mean damage on the same strains (None: the d_max condition only).
    """
    if len(d_max) and d_max[-1] >= 1.0:
        return True
    g = gamma_t[-1] if len(gamma_t) else 0.0
    if g < max(STEADY_MIN_GAMMA_T, STEADY_WINDOW + gamma_t[0]):
        return False
    t0 = g - STEADY_WINDOW
    if d_max[-1] - np.interp(t0, gamma_t, d_max) >= STEADY_RATE * STEADY_WINDOW:
        return False
    return bool(d_mean is None or d_mean[-1] - np.interp(t0, gamma_t, d_mean)
                < STEADY_MEAN_RATE * STEADY_WINDOW)


def run_until_steady(lib, radius: float, ca_g: float, cap: float = 20.0, chunk: float = 1.0,
                     first: float = 4.0, work_dir: Path | None = None) -> dict:
    """Run the damage case at ``ca_g`` in chunks until :func:`is_steady` or gamma_dot t = cap.

    Each chunk restarts from the previous chunk's checkpoint (coupler.restart, bitwise), so
    the series is that of one uninterrupted run.

    Returns
    -------
    dict
        The run's series (as ``lib.run_capsule``) plus ``steady`` (bool) and ``wall_s`` of all
        chunks together.
    """
    import shutil
    import tempfile

    from coupler.config import case_from_dict
    from coupler.registry import create
    from coupler.transports.inprocess import run_inprocess

    base = lib.capsule_shear_case(radius=radius, ca_g=ca_g, gamma_t=cap,
                                  damage={"Y_D": 0.2, "Y_C": 2.0, "k_p": 0.0},
                                  diagnostics_every=20)
    rate = base["case"]["shear_rate"]
    per_unit = int(round(1.0 / rate))
    k = max(1, int(round(chunk * per_unit)))
    cap_steps = int(round(cap / rate))
    end = max(k, int(round(first / rate)) // k * k)
    tmp = Path(tempfile.mkdtemp(prefix="damage_", dir=work_dir))
    wall = 0.0
    restart = False
    try:
        while True:
            data = json.loads(json.dumps(base))
            data["coupling"]["steps"] = end
            data["coupling"]["checkpoint_every"] = k
            case = case_from_dict(data)
            ps = [create(r, case) for r in case.roles]
            t0 = time.perf_counter()
            res = run_inprocess(ps, end, case.coupling.scheme, threads=case.threads(),
                                out_dir=tmp, checkpoint_every=k, restart=restart)
            wall += time.perf_counter() - t0
            restart = True
            out = {"summary": {kk: v for r in res for kk, v in r.summary.items()}}
            for r in res:
                if r.role == "membrane":
                    out["gamma_t"] = (np.array(r.steps) + 1) * rate
                for kk, v in r.diagnostics.items():
                    out[kk] = np.array(v)
            steady = is_steady(out["gamma_t"], out["membrane.d_max"], out["membrane.d_mean"])
            print(f"  Ca_G {ca_g:g}: gamma_dot t {out['gamma_t'][-1]:.2f} d_max "
                  f"{out['membrane.d_max'][-1]:.4f} steady {steady} ({wall:.0f} s)", flush=True)
            if steady or end >= cap_steps:
                break
            end = min(end + k, cap_steps)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    out["steady"] = steady
    out["wall_s"] = wall
    out["case"] = base["case"]
    return out


def steady_row(radius: float, ca_g: float, run: dict) -> dict:
    """The summary row of one run-until-steady (:func:`run_until_steady`)."""
    g, d = run["gamma_t"], run["membrane.d_max"]
    full = np.nonzero(d >= 1.0)[0]
    return {"radius": radius, "ca_g": ca_g, "ca_e": ca_g / 3, "d_max_inf": float(d[-1]),
            "gamma_t": float(g[-1]), "steady": bool(run["steady"]),
            "reached_full_damage": bool(len(full) > 0),
            "full_damage_gamma_t": float(g[full[0]]) if len(full) else None,
            "d_max_growth_window": float(d[-1] - np.interp(g[-1] - STEADY_WINDOW, g, d)),
            "d_mean_growth_window": float(run["membrane.d_mean"][-1] - np.interp(
                g[-1] - STEADY_WINDOW, g, run["membrane.d_mean"])),
            "d_mean_end": float(run["membrane.d_mean"][-1]),
            "D_end": float(run["membrane.D_taylor"][-1]),
            "n_full_damage_end": float(run["membrane.n_full_damage"][-1]),
            "volume_drift_max": float(np.abs(run["membrane.volume_change"]).max()),
            "magic": run["summary"]["flow.magic"], "wall_s": run["wall_s"]}


def _steady_rows(path: Path) -> list:
    """The rows of a run-until-steady log, the last one per Ca_G, sorted by Ca_G."""
    rows = {}
    if path.is_file():
        for line in path.read_text().splitlines():
            if line.strip():
                r = json.loads(line)
                rows[round(r["ca_g"], 6)] = r
    return [rows[k] for k in sorted(rows)]


def onset_bracket(rows: list, lo: float, hi: float) -> tuple:
    """The tightest [lo, hi] with a steady d_max^inf < 1 at lo and d_max = 1 reached at hi,
    starting from the given ends (which must have been run)."""
    for r in rows:
        if r["reached_full_damage"] and lo < r["ca_g"] < hi:
            hi = r["ca_g"]
    for r in rows:
        if not r["reached_full_damage"] and r["steady"] and lo < r["ca_g"] < hi:
            lo = r["ca_g"]
    return lo, hi


def write_steady_outputs(args, rows: list) -> None:
    """Table, figure and (``--json``) paper_damage.json of the run-until-steady rows."""
    keys = ["radius", "ca_g", "ca_e", "d_max_inf", "gamma_t", "steady", "reached_full_damage",
            "full_damage_gamma_t", "d_max_growth_window", "d_mean_growth_window", "d_mean_end",
            "D_end", "n_full_damage_end", "volume_drift_max", "magic", "wall_s"]
    with open(HERE / f"coupled_damage{args.tag}.csv", "w") as f:
        f.write(",".join(keys) + "\n")
        for row in rows:
            vals = []
            for k in keys:
                v = row[k]
                if isinstance(v, bool):
                    v = str(v).lower()
                elif isinstance(v, float):
                    v = f"{v:.5g}"
                vals.append("" if v is None else str(v))
            f.write(",".join(vals) + "\n")
    bracket = None
    if args.bisect:
        by_ca = {round(r["ca_g"], 6): r for r in rows}
        lo, hi = args.bisect
        if round(lo, 6) in by_ca and round(hi, 6) in by_ca:
            bracket = onset_bracket(rows, lo, hi)
    if args.json:
        out = {"radius": args.radius,
               "dmax_inf": {f"{r['ca_g']:g}": r["d_max_inf"] for r in rows},
               "steady": {f"{r['ca_g']:g}": r["steady"] for r in rows},
               "dmax_inf_note": "a Ca_G with steady false holds d_max at the cap (still rising)",
               "gamma_t_reached": {f"{r['ca_g']:g}": r["gamma_t"] for r in rows},
               "onset_bracket": None if bracket is None else [bracket[0], bracket[1]],
               "dmax_inf_onset_ca": None if bracket is None
               else round(0.5 * (bracket[0] + bracket[1]), 6),
               "onset_definition": "the smallest Ca_G whose steady d_max is 1; the bracket's "
                                   "lower end is the largest Ca_G run with a steady d_max < 1, "
                                   "its upper end the smallest Ca_G run that reached d_max = 1",
               "definition_of_steady": DEFINITION_OF_STEADY,
               "ca_definition": "Ca_G = mu gamma_dot a / G_s",
               "damage": {"Y_D": 0.2, "Y_C": 2.0, "units": "G_s"},
               "cap_gamma_t": args.cap,
               "reference_onset_ca_g": 0.72}
        (HERE / "paper_damage.json").write_text(json.dumps(out, indent=1) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    ca = np.array([r["ca_g"] for r in rows])
    dinf = np.array([r["d_max_inf"] for r in rows])
    ok = np.array([r["steady"] for r in rows], dtype=bool)
    ax[0].plot(ca, dinf, "-", color="C0")
    ax[0].plot(ca[ok], dinf[ok], "o", color="C0", label=r"$d_{max}^\infty$ (steady)")
    if (~ok).any():
        ax[0].plot(ca[~ok], dinf[~ok], "x", color="C3", ms=8,
                   label=f"not steady at the cap ($\\dot\\gamma t$ = {args.cap:g})")
    if bracket is not None:
        ax[0].axvspan(bracket[0], bracket[1], color="C1", alpha=0.3,
                      label=f"onset bracket [{bracket[0]:g}, {bracket[1]:g}]")
    ax[0].axvline(0.72, color="k", ls=":", lw=1, label="reference onset Ca_G = 0.72")
    ax[0].set_xlabel(r"Ca$_G = \mu\dot\gamma a/G_s$")
    ax[0].set_ylabel(r"$d_{max}^\infty$")
    ax[0].legend(fontsize=8)
    for row in rows:
        d = np.loadtxt(HERE / "coupled_damage_runs" / f"a{args.radius:g}_cag{row['ca_g']:g}"
                       f"{args.tag}.csv", delimiter=",", skiprows=1)
        ax[1].plot(d[:, 0], d[:, 1], label=f"Ca_G={row['ca_g']:g}")
    ax[1].set_xlabel(r"$\dot\gamma t$")
    ax[1].set_ylabel("d_max")
    ax[1].legend(fontsize=7)
    fig.suptitle(f"neo-Hookean capsule in shear, Y_D = 0.2, Y_C = 2, a = {args.radius:g}, "
                 "run until steady")
    fig.tight_layout()
    fig.savefig(HERE / f"coupled_damage{args.tag}.png", dpi=120)


def steady_main(args) -> None:
    """``--until-steady``: each Ca_G in its own process, then the bisection, then outputs."""
    import subprocess
    import sys

    runs_dir = HERE / "coupled_damage_runs"
    runs_dir.mkdir(exist_ok=True)
    log = runs_dir / f"steady{args.tag}.jsonl"
    if args.single:
        lib = _lib()
        ca = args.ca_g[0]
        run = run_until_steady(lib, args.radius, ca, cap=args.cap, chunk=args.chunk,
                               first=args.min_gamma_t)
        np.savetxt(runs_dir / f"a{args.radius:g}_cag{ca:g}{args.tag}.csv",
                   np.column_stack([run["gamma_t"], run["membrane.d_max"],
                                    run["membrane.d_mean"], run["membrane.D_taylor"],
                                    run["membrane.volume_change"]]),
                   delimiter=",", header="gamma_t,d_max,d_mean,D_taylor,volume_change",
                   comments="")
        row = steady_row(args.radius, ca, run)
        with open(log, "a") as f:
            f.write(json.dumps(row) + "\n")
        print(json.dumps(row), flush=True)
        return

    def run_one(ca):
        if args.skip_done and any(abs(r["ca_g"] - ca) < 1e-9 for r in _steady_rows(log)):
            return
        cmd = [sys.executable, __file__, "--until-steady", "--single", "--radius",
               f"{args.radius:g}", "--ca-g", f"{ca:g}", "--cap", f"{args.cap:g}",
               "--chunk", f"{args.chunk:g}", "--min-gamma-t", f"{args.min_gamma_t:g}",
               "--tag", args.tag]
        subprocess.run(cmd, check=True)

    for ca in args.ca_g:
        run_one(ca)
    if args.bisect:
        lo, hi = args.bisect
        for ca in (lo, hi):
            run_one(ca)
        while True:
            lo, hi = onset_bracket(_steady_rows(log), *args.bisect)
            print(f"onset bracket [{lo:g}, {hi:g}]", flush=True)
            if hi - lo <= args.width + 1e-9:
                break
            mid = round(0.5 * (lo + hi), 6)
            run_one(mid)
            rows = {round(r["ca_g"], 6): r for r in _steady_rows(log)}
            r = rows[round(mid, 6)]
            if not r["reached_full_damage"] and not r["steady"]:
                print(f"Ca_G {mid:g} neither steady nor fully damaged at the cap: "
                      "bisection stops", flush=True)
                break
    write_steady_outputs(args, _steady_rows(log))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--radius", type=float, default=4.0)
    p.add_argument("--ca-g", type=float, nargs="*", default=[0.15, 0.3, 0.45, 0.6, 0.7, 0.8])
    p.add_argument("--gamma-t", type=float, default=6.0)
    p.add_argument("--tag", default="")
    p.add_argument("--until-steady", action="store_true",
                   help="run each Ca_G until d_max is steady (is_steady) or --cap")
    p.add_argument("--cap", type=float, default=20.0, help="largest gamma_dot t (--until-steady)")
    p.add_argument("--chunk", type=float, default=1.0,
                   help="strain between two steadiness checks (--until-steady)")
    p.add_argument("--min-gamma-t", type=float, default=STEADY_MIN_GAMMA_T,
                   help="run at least this long before the first steadiness check "
                        "(--until-steady; = --cap: run every Ca_G to the cap)")
    p.add_argument("--bisect", type=float, nargs=2, metavar=("LO", "HI"),
                   help="bisect the complete-damage onset from [LO, HI] (--until-steady)")
    p.add_argument("--width", type=float, default=0.04, help="bracket width to stop at")
    p.add_argument("--skip-done", action="store_true",
                   help="do not rerun a Ca_G already in the run log (--until-steady)")
    p.add_argument("--json", action="store_true", help="write paper_damage.json")
    p.add_argument("--single", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.until_steady:
        steady_main(args)
        return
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
