"""Stability map of the coupled cross-slot scene (docs/validation/stability_map.md).

For each point of :data:`POINTS` (overrides of the ``[case]`` table of cases/paper/re40.toml) a
groups case is written, run briefly at low resolution (16-24 nodes across) to ``t U/l = 1.5``
(through the cell's largest deformation) and classified:

* ``unstable``: a participant raised (:class:`runtime.errors.InstabilityError`, or any other
  failure): the participant, the step and the message are kept;
* ``stable_inaccurate``: it ran, but outside an accuracy bound (:func:`accuracy`): the membrane
  volume drifting by more than :data:`VOLUME_ACCURATE`, or ``D_xz`` at ``t U/l = 1`` more than :data:`DXZ_ACCURATE` away from
  the same groups at a reference time step (the ``ref`` of the point);
* ``stable``.

The run ignores the converter's refusals (the limits of :mod:`coupler.groups` and of the flow
adapter are lifted in the child process that runs the point), so that points the converter
refuses are measured too; the converter's own verdict on the point is recorded beside the
measured one (``converter``). Each point is one child process, one at a time, ``nice -n 19``,
one numba thread; finished points are skipped on a re-run (the JSON is written after each)::

    python docs/validation/stability_map.py                 # all points -> stability_map.json
    python docs/validation/stability_map.py --only re_ca    # one series
    python docs/validation/stability_map.py --transport     # the standalone transport near 1/2
    python docs/validation/stability_map.py --figures       # figures from the JSON

Run folders go under ``--work`` (default ``$CELLFLOW_STABILITY_DIR`` or ``./stability-runs``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import time
import tomllib
import warnings
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
BASE = ROOT / "cases" / "paper" / "re40.toml"
OUT_JSON = HERE / "stability_map.json"

#: Accuracy bounds of the classification.
VOLUME_ACCURATE = 0.02       # |V - V0| / V0 over the run
DXZ_ACCURATE = 0.05          # |D_xz(t=1) - D_xz,ref(t=1)|, absolute
T_END = 1.5
#: Common overrides of every point: Pe = 10 keeps U/D = Pe/a below case.pe's bound at 16 across.
COMMON = {"pe": 10.0, "t_end": T_END, "nodes_across": 16, "mach": 0.1}


def _p(series, **kw):
    return {"series": series, **kw}


#: The points, in the order they run (the most informative first, so a partial map is useful).
POINTS = [
    # Re x Ca at 16 across, Mach 0.1 (tau_out = 0.5 + 1.32 / Re)
    *[_p("re_ca", re=re, ca=ca) for re in (40.0, 0.4, 4.0, 67.0) for ca in (0.2, 1.0, 0.05, 0.01)],
    # between the stable and the tangling Ca at Re 40 and 67, and at Re 0.4
    _p("re_ca", re=40.0, ca=0.5),
    _p("re_ca", re=67.0, ca=0.4),
    _p("re_ca", re=40.0, ca=0.35),
    _p("re_ca", re=0.4, ca=0.5),
    # resolution at Re 40 to t U/l = 2 (the late blow-up) and beyond the cell-Re bound
    _p("resolution", re=40.0, ca=0.2, nodes_across=16, t_end=2.0),
    _p("resolution", re=40.0, ca=0.2, nodes_across=20, t_end=2.0),
    _p("resolution", re=40.0, ca=0.2, nodes_across=24, t_end=2.0),
    _p("resolution", re=40.0, ca=0.2, nodes_across=12, t_end=2.0, pe=7.0),
    _p("resolution", re=40.0, ca=1.0, nodes_across=24),
    _p("re_ca", re=80.0, ca=0.2, nodes_across=16),
    _p("resolution", re=67.0, ca=1.0, nodes_across=24),
    _p("resolution", re=40.0, ca=1.0, nodes_across=20),
    _p("eta", re=40.0, ca=0.2, eta=20.0),
    _p("maxwell", re=40.0, ca=0.2, eta=40.0, maxwell_factor=1.0),
    _p("maxwell", re=40.0, ca=0.2, eta=10.0, maxwell_factor=4.0),
    _p("maxwell", re=40.0, ca=0.2, eta=10.0, maxwell_factor=8.0),
    _p("re_ca", re=100.0, ca=0.2, nodes_across=24),
    _p("resolution", re=100.0, ca=1.0, nodes_across=24),
    # the explicit membrane bound: stiff membranes (Ca below the study's range)
    _p("ratio", re=0.4, ca=0.003),
    _p("ratio", re=0.4, ca=0.002),
    _p("ratio", re=0.4, ca=0.0015),
    _p("ratio", re=0.4, ca=0.001),
    _p("ratio", re=40.0, ca=0.001),
    # membrane viscosity at Re 40: eta 10, 40 at Ca 0.05, 0.2, 1 (Maxwell time: the default)
    *[_p("eta", re=40.0, ca=ca, eta=eta) for eta in (10.0, 40.0) for ca in (0.2, 1.0, 0.05)],
    # Maxwell times below the default (twice the estimate's shortest): factors of t_min
    _p("maxwell", re=40.0, ca=0.2, eta=40.0, maxwell_factor=0.5),
    _p("maxwell", re=40.0, ca=0.2, eta=40.0, maxwell_factor=0.25),
    # tau_out x Re through tau (the Mach number follows): towards 1/2 at Re 40 and 67, up to 2
    _p("tau", re=40.0, ca=0.2, tau=0.52, ref="re_ca:re=40.0,ca=0.2", spinup=4.0),
    _p("tau", re=40.0, ca=0.2, tau=0.51, ref="re_ca:re=40.0,ca=0.2", spinup=4.0),
    _p("tau", re=40.0, ca=0.2, tau=0.505, ref="re_ca:re=40.0,ca=0.2", spinup=4.0),
    _p("tau", re=67.0, ca=0.2, tau=0.51, ref="re_ca:re=67.0,ca=0.2", spinup=4.0),
    _p("tau", re=0.4, ca=0.2, tau=2.0, ref="re_ca:re=0.4,ca=0.2", spinup=2.0),
    _p("tau", re=4.0, ca=0.2, tau=0.6, ref="re_ca:re=4.0,ca=0.2", spinup=4.0),
    _p("tau", re=40.0, ca=0.2, tau=0.503, ref="re_ca:re=40.0,ca=0.2", spinup=4.0),
    _p("tau", re=0.4, ca=0.2, tau=1.0, spinup=2.0),
    _p("tau", re=0.4, ca=1.0, tau=1.0, spinup=2.0),
    _p("tau", re=0.4, ca=1.0, tau=2.0, spinup=2.0),
]


#: References of the points whose series has a more accurate time step elsewhere in the map.
REFS = {"re_ca:re=0.4,ca=0.2": "tau:re=0.4,ca=0.2,tau=1.0,spinup=2.0",
        "tau:re=0.4,ca=0.2,tau=2.0,spinup=2.0": "tau:re=0.4,ca=0.2,tau=1.0,spinup=2.0"}


def point_id(p: dict) -> str:
    """A stable name of a point: its series and the overrides."""
    keys = [k for k in p if k not in ("series", "ref")]
    return p["series"] + ":" + ",".join(f"{k}={p[k]}" for k in keys)


def case_table(p: dict) -> dict:
    """The ``[case]`` table of a point (cases/paper/re40.toml with the overrides)."""
    data = tomllib.loads(BASE.read_text())
    case = dict(data["case"])
    case.update(COMMON)
    for k, v in p.items():
        if k in ("series", "ref", "maxwell_factor"):
            continue
        case[k] = v
    if "tau" in p:
        case.pop("mach", None)
    return case


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    return repr(v)


def write_case(p: dict, path: Path) -> dict:
    """Write the point's case file (the base file's other tables, output every few steps)."""
    data = tomllib.loads(BASE.read_text())
    case = case_table(p)
    if "maxwell_factor" in p:
        case["maxwell_time"] = p["maxwell_factor"] * shortest_maxwell(case)
    lines = ["[case]"] + [f"{k} = {_toml_value(v)}" for k, v in case.items()]
    lines += ["", "[coupling]", 'scheme = "serial"', "checkpoint_every = 0",
              "", "[flow]", "output_every = 100000", "check_every = 100",
              "", "[membrane]", "output_every = 100000", "diagnostics_every = 5",
              "", "[transport]", "output_every = 100000", ""]
    path.write_text("\n".join(lines))
    return case


def shortest_maxwell(case: dict) -> float:
    """The shortest Maxwell time the membrane estimate admits, in ``l / U`` (the converter's
    default is twice this)."""
    from coupler import groups as G
    data = {"case": {k: v for k, v in case.items() if k != "maxwell_time"}}
    g = G.build(G.CrossSlotGroups, data["case"], "case")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = G.resolve(g)
    return res["groups"]["maxwell_time"] / 2.0


def converter_verdict(case: dict) -> dict:
    """What :func:`coupler.groups.expand_case` says of the point: accepted, warned, refused."""
    from coupler.groups import expand_case
    from runtime.errors import CaseError
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            out = expand_case({"case": dict(case)})
        except CaseError as exc:
            return {"verdict": "refused", "message": str(exc)}
    msgs = [str(w.message) for w in caught]
    res = out["case"]
    return {"verdict": "warned" if msgs else "accepted", "message": "; ".join(msgs),
            "lattice": {k: res["lattice"][k] for k in ("tau_out", "tau_in", "mach", "u_mean",
                                                       "G_s", "radius", "mean_edge", "steps",
                                                       "steps_per_t", "refinement")},
            "checks": {k: v for k, v in res["checks"].items() if isinstance(v, (int, float))}}


def lift_limits() -> None:
    """Lift the refusals of the converter and the flow adapter (child process only)."""
    import flow_lbm.participant as fp
    import flow_lbm.units as fu
    from coupler import groups as G
    fu.TAU_MIN = 0.5 + 1e-6
    G.TAU_LIMIT = {k: 0.5 + 1e-6 for k in G.TAU_LIMIT}
    G.MAX_CELL_RE = fp.MAX_CELL_RE = math.inf
    G.STABILITY_LIMIT = math.inf
    G.MAXWELL_MIN_STEPS = 0.0
    if hasattr(G, "MEASURED_BOUNDS"):
        G.MEASURED_BOUNDS = None


def child(case_path: str, out: str) -> int:
    """Run one point in this process with the limits lifted; one JSON line on stdout."""
    lift_limits()
    from coupler.config import load_case
    from coupler.launch import run_case
    from coupler.participant import ParticipantFailed
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        case = load_case(case_path)
        try:
            s = run_case(case, out, transport="inprocess", force=True, progress=False)
            rec = {"ran": True, "steps": s["steps"]}
        except ParticipantFailed as exc:
            m = re.search(r"at step (\d+)", exc.message)
            rec = {"ran": False, "participant": exc.role, "message": exc.message[:400],
                   "step": int(m.group(1)) if m else None,
                   "instability": "InstabilityError" in exc.message}
    rec["wall_s"] = time.perf_counter() - t0
    print("RESULT " + json.dumps(rec))
    return 0


def measures(run: Path) -> dict:
    """What a finished run says about accuracy."""
    import h5py
    import numpy as np
    from coupler.groups import time_origin
    from runtime.output import read_diagnostics
    d = read_diagnostics(run / "run.h5")
    vol = np.asarray(d["membrane.volume"], float)
    t = np.asarray(d["time"], float)
    org = time_origin(run)
    t0 = org["time"] if org["time"] is not None else org["estimate"]
    tu = (t - t0) / org["steps_per_t"]
    dxz = np.asarray(d["membrane.D_xz"], float)
    out = {"volume_drift": float(np.max(np.abs(vol / vol[0] - 1.0))),
           "dxz_max": float(np.max(dxz)), "dxz_t1": float(np.interp(1.0, tu, dxz)),
           "d_max": float(np.asarray(d["membrane.d_max"])[-1]),
           "area_ratio_max": float(np.max(np.asarray(d["membrane.area"]) / d["membrane.area"][0])),
           "u_max": float(np.max(np.asarray(d["flow.max_velocity"]))), "t_end_reached":
           float(tu[-1])}
    with h5py.File(run / "transport.h5", "r") as f:
        last = sorted(f["fields"])[-1]
        c = f["fields"][last]["concentration"][...]
    out["c_min"] = float(np.min(c))
    return out


def accuracy(rec: dict, done: dict) -> list[str]:
    """The accuracy bounds a run that ran is outside of (empty: stable and accurate)."""
    why = []
    m = rec["measured"]
    if m["volume_drift"] > VOLUME_ACCURATE:
        why.append(f"membrane volume drift {m['volume_drift']:.3g} > {VOLUME_ACCURATE}")
    ref = rec["point"].get("ref") or REFS.get(rec["id"])
    if ref and ref in done and done[ref].get("measured"):
        e = abs(m["dxz_t1"] - done[ref]["measured"]["dxz_t1"])
        rec["measured"]["dxz_t1_error"] = e
        if e > DXZ_ACCURATE:
            why.append(f"D_xz(t=1) {e:.3g} from the reference time step > {DXZ_ACCURATE}")
    return why


def lattice_of(case: dict) -> dict:
    """The lattice values of a point with the limits lifted (for points the converter refuses)."""
    code = ("import json,sys,warnings;sys.path.insert(0,%r);import stability_map as S;"
            "S.lift_limits();from coupler.groups import expand_case;warnings.simplefilter('ignore');"
            "r=expand_case({'case':json.loads(sys.argv[1])})['case'];"
            "print(json.dumps({'lattice':{k:r['lattice'][k] for k in ('tau_out','tau_in','mach',"
            "'u_mean','G_s','radius','mean_edge','steps','steps_per_t','refinement')},"
            "'checks':{k:v for k,v in r['checks'].items() if isinstance(v,(int,float))}}))"
            % str(HERE))
    r = subprocess.run([sys.executable, "-c", code, json.dumps(case)], capture_output=True,
                       text=True, cwd=ROOT)
    if r.returncode:
        return {"error": r.stderr.strip().splitlines()[-1] if r.stderr.strip() else "?"}
    return json.loads(r.stdout.strip().splitlines()[-1])


def load() -> dict:
    if OUT_JSON.exists():
        return {p["id"]: p for p in json.loads(OUT_JSON.read_text())["points"]}
    return {}


def save(done: dict, extra: dict | None = None) -> None:
    old = json.loads(OUT_JSON.read_text()) if OUT_JSON.exists() else {}
    body = {"description": "coupled cross-slot stability map (docs/validation/stability_map.md)",
            "base_case": "cases/paper/re40.toml", "common": COMMON,
            "bounds": {"volume_accurate": VOLUME_ACCURATE,
                       "dxz_accurate": DXZ_ACCURATE},
            "points": list(done.values()),
            "transport": (extra or {}).get("transport", old.get("transport", [])),
            "fitted": old.get("fitted", {}), "boundaries": old.get("boundaries", [])}
    OUT_JSON.write_text(json.dumps(body, indent=1) + "\n")


def run_point(p: dict, work: Path, done: dict, timeout: float) -> dict:
    pid = point_id(p)
    folder = work / re.sub(r"[^A-Za-z0-9_.=-]+", "_", pid)
    folder.mkdir(parents=True, exist_ok=True)
    case = write_case(p, folder / "case.toml")
    rec = {"id": pid, "point": p, "case": case, "converter": converter_verdict(case)}
    if rec["converter"]["verdict"] == "refused":
        rec.update(lattice_of(case))
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    cmd = ["nice", "-n", "19", sys.executable, str(Path(__file__).resolve()), "--child",
           str(folder / "case.toml"), str(folder / "run")]
    t0 = time.perf_counter()
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT,
                           timeout=timeout)
        line = [x for x in r.stdout.splitlines() if x.startswith("RESULT ")]
        res = json.loads(line[-1][7:]) if line else {
            "ran": False, "participant": None, "step": None,
            "message": (r.stderr.strip().splitlines() or ["no result"])[-1][:400]}
    except subprocess.TimeoutExpired:
        res = {"ran": False, "participant": None, "step": None, "message": "timeout",
               "timeout": True}
    res["wall_s_total"] = time.perf_counter() - t0
    rec["run"] = res
    if res["ran"]:
        rec["measured"] = measures(folder / "run")
        why = accuracy(rec, done)
        rec["verdict"] = "stable_inaccurate" if why else "stable"
        rec["why"] = why
    elif res.get("timeout"):
        rec["verdict"] = "timeout"
    elif "CaseError" in res.get("message", ""):
        rec["verdict"] = "not_run"  # a participant's own refusal that lift_limits leaves
        rec["first_failing"] = None
    else:
        rec["verdict"] = "unstable"
        rec["first_failing"] = res.get("participant")
    return rec


def run_transport(work: Path, taus, steps: int) -> list:
    """The standalone transport (transport_lbm) in the cross-slot at 16 across with the
    scene's flow (the spun-up velocity of the Re 40 point), a solute blob carried into the
    centre, ``tau_g`` from 0.5005 to 0.6: its minimum, its mass error, blow-up."""
    import h5py
    import numpy as np
    src = None
    for cand in sorted(work.glob("re_ca_re=40.0_ca=0.2*/run/flow.h5")):
        src = cand
    if src is None:
        raise SystemExit("run the point re_ca:re=40.0,ca=0.2 first (its flow is the velocity)")
    with h5py.File(src, "r") as f:
        shape = f["fields/000000000/velocity"].shape[:3]
    n, m = 16, (shape[0] - 16) // 2
    out = []
    for tg in taus:
        D = (tg - 0.5) / 4.0
        folder = work / f"transport_tau{tg}"
        folder.mkdir(parents=True, exist_ok=True)
        case = f"""[lattice]
shape = [{shape[0]}, {shape[1]}, {shape[2]}]

[transport]
diffusivity = {D!r}
collision = "hybrid"

[transport.boundaries]
x_lo = {{ kind = "inflow", value = 0.0 }}
x_hi = {{ kind = "inflow", value = 0.0 }}
y_lo = {{ kind = "zero_flux" }}
y_hi = {{ kind = "zero_flux" }}
z_lo = {{ kind = "outflow" }}
z_hi = {{ kind = "outflow" }}

[initial]
kind = "gaussian"
centre = [{m + 4.0}, {0.5 * (n - 1)}, {0.5 * (shape[2] - 1)}]
width = 2.0
value = 1.0

[velocity]
kind = "file"
file = "{src}"
step = 0

[geometry]
kind = "crossslot"
resolution = {n}
arm_nodes = {m}

[run]
steps = {steps}
diagnostics_every = 10
output_every = {steps}
"""
        (folder / "case.toml").write_text(case)
        env = dict(os.environ, NUMBA_NUM_THREADS="1")
        t0 = time.perf_counter()
        r = subprocess.run(["nice", "-n", "19", sys.executable, "-m", "transport_lbm",
                            str(folder / "case.toml"), "--out", str(folder / "run"), "--force",
                            "--quiet"], capture_output=True, text=True, env=env, cwd=ROOT)
        rec = {"tau_g": tg, "diffusivity": D, "steps": steps,
               "wall_s": time.perf_counter() - t0, "rc": r.returncode}
        if r.returncode == 0:
            with h5py.File(folder / "run" / "transport.h5", "r") as f:
                frames = sorted(f["fields"])
                c0 = f["fields"][frames[0]]["concentration"][...]
                c1 = f["fields"][frames[-1]]["concentration"][...]
            rec["c_min"] = float(np.min(c1))
            rec["c_max"] = float(np.max(c1))
            rec["c_min_rel"] = float(np.min(c1) / np.max(c0))
            rec["mass_error"] = float(abs(c1.sum() / c0.sum() - 1.0))
            bad = []
            if rec["c_min_rel"] < -0.01:
                bad.append(f"negative concentration {rec['c_min_rel']:.3g} of the peak")
            if rec["mass_error"] > 0.01:
                bad.append(f"mass error {rec['mass_error']:.3g}")
            rec["verdict"] = "stable_inaccurate" if bad else "stable"
            rec["why"] = bad
        else:
            rec["verdict"] = "unstable" if r.returncode == 3 else "error"
            rec["message"] = (r.stderr.strip().splitlines() or [""])[-1][:300]
        out.append(rec)
        print(json.dumps(rec), flush=True)
    return out


def reclassify(done: dict) -> None:
    """The verdicts of the runs that ran again from their measures (the accuracy bounds may
    have changed), and the converter's verdicts again (it may have changed)."""
    for rec in done.values():
        rec["converter"] = {**converter_verdict(rec["case"]),
                            **({} if rec["converter"].get("lattice") is None else
                               {"lattice": rec["converter"]["lattice"],
                                "checks": rec["converter"]["checks"]})}
        if rec["run"]["ran"]:
            why = accuracy(rec, done)
            rec["verdict"], rec["why"] = ("stable_inaccurate" if why else "stable"), why
        elif "CaseError" in rec["run"].get("message", ""):
            rec["verdict"], rec["first_failing"] = "not_run", None


def _we(p):
    return p["case"]["re"] * p["case"]["ca"]


def fit(done: dict, transport: list) -> tuple[dict, list]:
    """The bounds of :data:`coupler.groups.MEASURED_BOUNDS` from the points, and the pairs of
    points that bracket each (module docstring of docs/validation/stability_map.md)."""
    pts = list(done.values())
    ran = [p for p in pts if p["run"]["ran"]]
    bad = [p for p in pts if p["verdict"] == "unstable"]

    def plain(p, n):
        c = p["case"]
        return (c["nodes_across"] == n and c["t_end"] == T_END and c.get("eta", 0) == 0
                and c["re"] >= 4.0 and "tau" not in c)

    pairs, fitted = [], {}
    # the inertial bound Re Ca at 16 and 24 across (Re >= 4: at Re 0.4 the Mach-0.1 time step
    # has tau_out = 3.8 and the stiff-force bound binds first)
    caps = {}
    for n in (16, 24):
        ok = [p for p in ran if plain(p, n)]
        no = [p for p in bad if plain(p, n) and p["run"].get("participant") == "membrane"]
        inside = max(ok, key=_we)
        outside = min((p for p in no if _we(p) > _we(inside)), key=_we, default=None)
        caps[n] = (inside, outside)
    we16, we24 = _we(caps[16][0]), _we(caps[24][0])
    fitted.update(weber=we16, weber_nodes=16,
                  weber_exponent=round(math.log(we24 / we16) / math.log(24 / 16), 3),
                  weber_nodes_max=24)
    for n, (i, o) in caps.items():
        if o is not None:
            pairs.append({"bound": "weber" if n == 16 else f"weber_{n}", "kind": "refuse",
                          "key": "case.nodes_across", "inside": i["id"], "outside": o["id"]})
    # the lattice G_s of a stiff membrane (the node-force bound)
    def gs(p):
        return (p["converter"].get("lattice") or p["lattice"])["G_s"]
    stiff_ok = [p for p in ran if p["case"]["ca"] <= 0.05]
    stiff_no = [p for p in bad if p["case"]["ca"] <= 0.05 and "membrane force" in
                p["run"].get("message", "")]
    i = max(stiff_ok, key=gs)
    o = min((p for p in stiff_no if gs(p) > gs(i)), key=gs)
    fitted["lattice_G_s"] = gs(i)
    pairs.append({"bound": "lattice_G_s", "kind": "refuse", "key": "case.mach",
                  "inside": i["id"], "outside": o["id"]})
    # large tau: the volume drift (Ca 0.2, 16 across)
    def tau_of(p):
        return (p["converter"].get("lattice") or p["lattice"])["tau_out"]
    series = [p for p in ran if p["case"]["ca"] == 0.2 and p["case"]["nodes_across"] == 16
              and p["case"]["t_end"] == T_END and p["case"].get("eta", 0) == 0
              and tau_of(p) > 0.6]
    acc = [p for p in series if p["measured"]["volume_drift"] <= VOLUME_ACCURATE]
    inacc = [p for p in series if p["measured"]["volume_drift"] > VOLUME_ACCURATE]
    i = max(acc, key=tau_of)
    o = min((p for p in inacc if tau_of(p) > tau_of(i)), key=tau_of)
    fitted["tau_high"] = round(tau_of(i), 4)
    pairs.append({"bound": "tau_high", "kind": "warn", "key": "case.mach", "marker": "tau_out",
                  "inside": i["id"], "outside": o["id"]})
    # the accurate Re Ca at 16 across
    ok = [p for p in ran if plain(p, 16) and p["verdict"] == "stable"]
    inacc = [p for p in ran if plain(p, 16) and p["measured"]["volume_drift"] > VOLUME_ACCURATE
             and _we(p) > max(_we(q) for q in ok) and tau_of(p) > 0.52]
    i = max(ok, key=_we)
    o = min(inacc, key=_we)
    fitted["weber_accurate"] = _we(i)
    pairs.append({"bound": "weber_accurate", "kind": "warn", "key": "case.ca",
                  "marker": "accurate bound", "inside": i["id"], "outside": o["id"]})
    # the membrane viscosity that was stable beyond the hyperelastic bound at 16 across
    visc = [p for p in ran if p["case"]["nodes_across"] == 16 and p["case"].get("eta", 0) > 0
            and "maxwell_factor" not in p["point"] and _we(p) > we16]
    i = min(visc, key=lambda p: (p["case"]["eta"], -_we(p)))
    fitted["weber_eta"] = i["case"]["eta"]
    o = next(p for p in bad if plain(p, 16) and _we(p) == _we(i) and p["case"]["re"] ==
             i["case"]["re"])
    pairs.append({"bound": "weber_eta", "kind": "refuse", "key": "case.nodes_across",
                  "inside": i["id"], "outside": o["id"]})
    # the relaxation time: the smallest that ran, the largest below it that blew up
    low = [p for p in ran if tau_of(p) < 0.52]
    i = min(low, key=tau_of)
    o = max((p for p in bad if tau_of(p) < tau_of(i)), key=tau_of)
    fitted["tau_min"] = round(tau_of(i), 4)
    pairs.append({"bound": "tau_min", "kind": "refuse", "key": "case.tau", "inside": i["id"],
                  "outside": o["id"]})
    # the soft membrane at large tau (Re 0.4, Ca 1): the largest tau that ran at Ca > soft_ca
    soft_ca = max(p["case"]["ca"] for p in ran if tau_of(p) > 2.0)
    soft = [p for p in pts if p["case"]["ca"] > soft_ca and p["case"]["re"] < 4.0]
    i = max((p for p in soft if p["run"]["ran"]), key=tau_of)
    o = min((p for p in soft if p["verdict"] == "unstable" and tau_of(p) > tau_of(i)),
            key=tau_of)
    fitted.update(soft_ca=soft_ca, soft_tau=round(tau_of(i), 4))
    pairs.append({"bound": "soft_tau", "kind": "refuse", "key": "case.mach", "inside": i["id"],
                  "outside": o["id"]})
    # the membrane viscosity with the default Maxwell time at 16 across
    ev = [p for p in pts if p["case"]["nodes_across"] == 16 and p["case"].get("eta", 0) > 0
          and "maxwell_factor" not in p["point"]]
    i = max((p for p in ev if p["run"]["ran"]), key=lambda p: p["case"]["eta"])
    o = min((p for p in ev if p["verdict"] == "unstable" and p["case"]["eta"] >
             i["case"]["eta"] and p["case"]["ca"] == i["case"]["ca"]),
            key=lambda p: p["case"]["eta"])
    fitted.update(eta_max=i["case"]["eta"], eta_nodes_max=16)
    pairs.append({"bound": "eta_max", "kind": "refuse", "key": "case.eta", "inside": i["id"],
                  "outside": o["id"]})
    # the same groups at two resolutions: the bound's growth with n
    same = [(p, q) for p in ran for q in bad if p["case"]["nodes_across"] >
            q["case"]["nodes_across"] >= 16 and plain(p, p["case"]["nodes_across"])
            and plain(q, q["case"]["nodes_across"]) and _we(p) == _we(q)
            and p["case"]["re"] == q["case"]["re"]]
    for i, o in same[:1]:
        pairs.append({"bound": "weber_resolution", "kind": "refuse", "key": "case.nodes_across",
                      "inside": i["id"], "outside": o["id"]})
    for b in pairs:
        if b["key"] == "case.mach" and "tau" in done[b["outside"]]["case"]:
            b["key"] = "case.tau"
    # the accurate cell Reynolds number Re / W (the volume drift near the flow's bound)
    def cre(p):
        return p["case"]["re"] / p["case"]["nodes_across"]
    flat = [p for p in ran if p["case"]["t_end"] == T_END and _we(p) <= fitted["weber_accurate"]
            and tau_of(p) <= fitted["tau_high"]]
    i = max((p for p in flat if p["verdict"] == "stable"), key=cre)
    o = min((p for p in flat if p["verdict"] == "stable_inaccurate" and cre(p) > cre(i)),
            key=cre)
    fitted["cell_re_accurate"] = cre(i)
    pairs.append({"bound": "cell_re_accurate", "kind": "warn", "key": "case.nodes_across",
                  "marker": "cell Reynolds", "inside": i["id"], "outside": o["id"]})
    fitted.update(t_end_coarse=T_END, coarse_nodes=40)
    tr = [r for r in transport if r["verdict"] == "stable"]
    if tr:
        fitted["tau_solute_accurate"] = min(r["tau_g"] for r in tr)
    return fitted, pairs


COLOURS = {"stable": "tab:green", "stable_inaccurate": "tab:orange", "unstable": "tab:red",
           "timeout": "tab:gray", "not_run": "white"}
MARKERS = {"accepted": "o", "warned": "s", "refused": "X"}


def _scatter(ax, pts, xf, yf):
    for p in pts:
        try:
            x, y = xf(p), yf(p)
        except (KeyError, TypeError):
            continue
        ax.scatter([x], [y], c=COLOURS[p["verdict"]], marker=MARKERS[p["converter"]["verdict"]],
                   s=60, edgecolors="k", linewidths=0.5, zorder=3)


def _legend(ax):
    from matplotlib.lines import Line2D
    h = [Line2D([], [], ls="", marker="o", color=c, label=v.replace("_", " "))
         for v, c in COLOURS.items() if v not in ("timeout", "not_run")]
    h += [Line2D([], [], ls="", marker=m, color="k", mfc="none", label=f"converter: {v}")
          for v, m in MARKERS.items()]
    ax.legend(handles=h, fontsize=7, loc="best")


def _lat(p, key):
    lat = p["converter"].get("lattice") or p.get("lattice")
    return lat[key]


def _checks(p, key):
    c = p["converter"].get("checks") or p.get("checks")
    return c[key]


def figures(body: dict) -> None:
    """The figures of docs/validation/stability_map.md from the JSON."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    from coupler import groups as G
    pts = body["points"]
    b = getattr(G, "MEASURED_BOUNDS", None) or {}

    # Re x Ca at 16 across, Mach 0.1, eta 0
    fig, ax = plt.subplots(figsize=(5, 3.8))
    sel = [p for p in pts if p["case"]["nodes_across"] == 16 and p["case"].get("eta", 0) == 0
           and "tau" not in p["case"]]
    _scatter(ax, sel, lambda p: p["case"]["re"], lambda p: p["case"]["ca"])
    re = np.logspace(np.log10(0.3), np.log10(120), 100)
    u = 0.1 * math.sqrt(1.0 / 3.0) / 2.09626
    if b:
        ax.plot(re, G.weber_max(16) / re, "k--", lw=1)
        ax.text(60, G.weber_max(16) / 60 * 1.15, "Re Ca = %.3g" % G.weber_max(16), fontsize=7)
        ax.plot(re, u * u * 16 / (re * b["lattice_G_s"]), "b--", lw=1)
        ax.text(0.45, u * u * 16 / (0.45 * b["lattice_G_s"]) * 0.55, "G_s = %.3g" %
                b["lattice_G_s"], fontsize=7, color="b")
    ax.axvline(G.MAX_CELL_RE * 16, color="k", ls=":", lw=1)
    ax.set(xscale="log", yscale="log", xlabel="Re", ylabel="Ca", ylim=(5e-4, 2),
           title="Re x Ca, 16 across, Ma 0.1, eta 0")
    _legend(ax)
    fig.tight_layout()
    fig.savefig(HERE / "stability_map_re_ca.png", dpi=90)
    plt.close(fig)

    # tau_out x Re
    fig, ax = plt.subplots(figsize=(5, 3.8))
    sel = [p for p in pts if p["case"]["nodes_across"] == 16 and p["case"]["ca"] == 0.2
           and p["case"].get("eta", 0) == 0]
    _scatter(ax, sel, lambda p: p["case"]["re"], lambda p: _lat(p, "tau_out") - 0.5)
    if b:
        ax.axhline(b["tau_min"] - 0.5, color="k", ls="--", lw=1)
        ax.text(0.35, (b["tau_min"] - 0.5) * 1.15, "tau_min = %g" % b["tau_min"], fontsize=7)
        ax.axhline(b["tau_high"] - 0.5, color="tab:orange", ls=":", lw=1)
        ax.text(0.35, (b["tau_high"] - 0.5) * 1.15, "tau_high = %g" % b["tau_high"], fontsize=7)
    re = np.logspace(np.log10(0.3), np.log10(120), 100)
    ax.plot(re, 3 * 0.1 * math.sqrt(1 / 3) / 2.09626 * 16 / re, "b-.", lw=1, label="Ma = 0.1")
    ax.set(xscale="log", yscale="log", xlabel="Re", ylabel="tau_out - 1/2",
           title="tau_out x Re, 16 across, Ca 0.2")
    _legend(ax)
    fig.tight_layout()
    fig.savefig(HERE / "stability_map_tau_re.png", dpi=90)
    plt.close(fig)

    # membrane: the explicit-step ratio against Ca, eta
    fig, axs = plt.subplots(1, 2, figsize=(8.5, 3.6))
    sel = [p for p in pts if p["case"]["nodes_across"] == 16 and "tau" not in p["case"]]
    shift = {0.25: 0.6, 0.5: 0.75, 1.0: 1.3, 4.0: 1.3, 8.0: 1.7}
    _scatter(axs[0], [p for p in sel if p["case"]["re"] == 40.0],
             lambda p: p["case"]["ca"] * shift.get(p["point"].get("maxwell_factor"), 1.0),
             lambda p: p["case"].get("eta", 0.0))
    if b:
        axs[0].axhline(b["eta_max"], color="k", ls="--", lw=1)
    axs[0].set(xscale="log", xlabel="Ca (Maxwell-time variants shifted: < 1 shorter t_M)",
               ylabel="eta", title="Ca x eta, Re 40, 16 across")
    _scatter(axs[1], sel, lambda p: p["case"]["ca"],
             lambda p: max(_checks(p, "membrane_ratio"), _checks(p, "maxwell_ratio")
                           if "maxwell_ratio" in (p["converter"].get("checks") or
                                                  p.get("checks")) else 0.0))
    axs[1].axhline(G.STABILITY_LIMIT, color="k", ls="--", lw=1)
    axs[1].set(xscale="log", yscale="log", xlabel="Ca", ylabel="membrane ratio (estimate)",
               title="explicit membrane estimate")
    _legend(axs[1])
    fig.tight_layout()
    fig.savefig(HERE / "stability_map_membrane.png", dpi=90)
    plt.close(fig)

    tr = body.get("transport") or []
    if tr:
        fig, ax = plt.subplots(figsize=(5, 3.5))
        for r in tr:
            y = -r["c_min_rel"] if "c_min_rel" in r else 1.0
            ax.scatter([r["tau_g"] - 0.5], [max(y, 1e-8)], c=COLOURS.get(r["verdict"], "k"),
                       s=60, edgecolors="k", linewidths=0.5)
        ax.axhline(0.01, color="tab:orange", ls=":", lw=1)
        ax.set(xscale="log", yscale="log", xlabel="tau_g - 1/2",
               ylabel="-min c / peak c", title="transport alone, cross-slot flow Re 40")
        fig.tight_layout()
        fig.savefig(HERE / "stability_map_transport.png", dpi=90)
        plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--child", nargs=2, metavar=("CASE", "OUT"), help=argparse.SUPPRESS)
    ap.add_argument("--work", default=os.environ.get("CELLFLOW_STABILITY_DIR", "stability-runs"))
    ap.add_argument("--only", default=None, help="run only this series")
    ap.add_argument("--redo", action="append", default=[], help="run this point id again")
    ap.add_argument("--timeout", type=float, default=900.0, help="seconds per point")
    ap.add_argument("--transport", action="store_true", help="the standalone transport series")
    ap.add_argument("--figures", action="store_true", help="figures from the JSON")
    args = ap.parse_args(argv)
    if args.child:
        return child(*args.child)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    done = load()
    for pid in args.redo:
        done.pop(pid, None)
    if args.figures:
        reclassify(done)
        save(done)
        body = json.loads(OUT_JSON.read_text())
        fitted, pairs = fit(done, body["transport"])
        body.update(fitted=fitted, boundaries=pairs)
        OUT_JSON.write_text(json.dumps(body, indent=1) + "\n")
        print(json.dumps({"fitted": fitted, "boundaries": pairs}, indent=1))
        figures(body)
        return 0
    if args.transport:
        tr = run_transport(work, (0.6, 0.52, 0.51, 0.505, 0.503, 0.501, 0.5005), 600)
        save(done, {"transport": tr})
        return 0
    for p in POINTS:
        if args.only and p["series"] != args.only:
            continue
        pid = point_id(p)
        if pid in done:
            continue
        rec = run_point(p, work, done, args.timeout)
        done[pid] = rec
        save(done)
        r = rec["run"]
        print(f"{pid}: {rec['verdict']} (converter {rec['converter']['verdict']}) "
              f"{r.get('participant') or ''} {r.get('step') or ''} {rec.get('why', '')} "
              f"{r.get('message', '')[:160]} [{r['wall_s_total']:.0f} s]", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
