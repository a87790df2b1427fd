"""Coupled-step benchmark: wall time per coupled step and its split, for each transport.

    .venv/bin/python bench/coupled.py            # 40 across (1026-node cell) and 80 across
                                                 # (4098-node cell), in-process and MPMD
    .venv/bin/python bench/coupled.py --quick    # tiny scene, seconds; writes coupled_quick.json
    .venv/bin/python bench/coupled.py --sizes 40 # only the 40-across scene
    .venv/bin/python bench/coupled.py --transports replay   # only the replay transport

Scene: the cross-slot (``flow_lbm.crossslot``) with ``resolution`` nodes across each arm, arms of
1.5 l, a Skalak cell of radius 0.4 l at the centre of the -x inlet arm, damage, and the solute
transport (cases/demo.toml's physics at Re = 40); ``spinup`` flow-only steps stand in for the
cached background flow, then ``steps`` coupled steps are timed (serial scheme).

Split per coupled step (seconds, from the participants' own timers, summary.json), over the
steps after the participants' warm-up snapshot (a quarter of the run: ``timed_steps``), so the
start-up (numba kernels loaded from the cache at their first call, first touch of the fields,
partners still setting up) is left out:

* ``flow_lbm``: collide-and-stream, with the velocity field the transport reads written by
  the same kernel (``FlowSolver.step(velocity_out=...)``); ``flow_velocity``: the velocity after
  the step on the box around the cell (for the interpolation; part of ``ib``); ``ib``: support,
  spreading and interpolation (flow_lbm.ib) + that box velocity; ``geometry``: inside flags / cut links (runtime.geometry, in the transport's
  ``set_membrane`` and the flow's viscosity contrast);
* ``membrane``: forces + damage + move; ``transport``: the D3Q7 step without its geometry;
* ``exchange``: the step's wall time not covered by the critical chain of the serial scheme
  (membrane.forces -> flow.step -> membrane.move; the transport overlaps the next step), i.e.
  ``wall - (membrane + flow stage)`` clipped at 0: copies, messages, waits and thread hand-offs
  (the flow's wait for a free shared-memory slot, ``flow.time_slot_s``, counts here, not in the
  flow stage).

``coupling_overhead_fraction = (exchange + geometry + ib) / wall`` per configuration; the
top-level value is the MPMD one at the largest size run (the issue asks for it at 80 across).
Each live configuration runs ``--repeat`` times (default 3); every run is kept in ``runs``, and
the one with the median wall time per step (``median_of_repeats``, with the range of the
fraction over the repeats) gives the reported figures: on the shared 2-core machine the
fraction moves by 0.12-0.155 between single runs at 80 across, mostly through the exchange.
Memory: peak resident set of this process (in-process) or of the largest child (MPMD), MiB.

Replay (``--transports replay``): the same scene is run once in process with every interface
field recorded (``record_every = 1``, ``replay_steps`` steps: the velocity field is recorded
each step, 77 MB a step at 80 across), then each participant is run alone on that recording
(``coupler.launch.replay_case``, ``verify = "raise"``: every write is compared with the
recorded one; ``bitwise`` also compares the participant's final summary values with the live
run's, which is what covers the transport, a participant that writes no interface field). Per replayed participant and step,
after its warm-up snapshot: ``wall_per_step_s``, ``stage_s`` (its own stages) and ``read_s``
(the loop's exchange: reading the recording and comparing the writes). The recording run's own
wall per step is reported as ``recorded_live_wall_per_step_s`` (the cost of recording).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from _stream import machine as _machine  # noqa: E402

SIZES = {  # resolution -> (cell radius, octahedron refinement: 4 * 4**r + 2 nodes)
    12: (3.0, 2),
    40: (8.0, 4),
    80: (16.0, 5),
}


TRANSPORTS = ("inprocess", "mpi", "replay")


def scene(resolution: int, steps: int, spinup: int) -> dict:
    """The benchmark case (TOML-shaped dict), Re = 40 at U = 0.025."""
    radius, refinement = SIZES[resolution]
    width = resolution  # W = n - 1 + 2 * 0.5
    u = 0.025
    nu = u * width / 40.0
    tau = 0.5 + 3 * nu
    from flow_lbm.crossslot import crossslot

    cs = crossslot(resolution, 1.5, u)
    nx, ny, nz = cs.shape
    # mid-arm, but clear of the inlet layer by more than the kernel's half-width (2): at 12
    # across mid-arm is 4.5, and a node within 2 of x = 0 is a cell that has left (on_exit)
    center = [max(0.5 * cs.m, radius + 3.0), 0.5 * (ny - 1), 0.5 * (nz - 1) + 0.5]
    g_s = nu * u / 0.1  # Ca = mu U / G_s = 0.1
    return {
        "coupling": {"steps": steps, "plots": False},
        "flow": {"scene": "crossslot", "resolution": resolution, "arm_length": 1.5,
                 "u_mean": u, "tau": tau, "spinup_steps": spinup, "check_every": 1000},
        "membrane": {"law": "skalak", "C": 1.0, "G_s": g_s,
                     "mesh": {"kind": "octahedron", "refinement": refinement,
                              "radius": radius, "center": center},
                     "damage": {"Y_D": 0.02, "Y_C": 2.0, "k_p": 0.02},
                     "diagnostics_every": 1000},
        "transport": {"diffusivity": 0.01,
                      "boundaries": {"x_lo": {"kind": "inflow", "value": 1.0},
                                     "x_hi": {"kind": "inflow", "value": 1.0},
                                     "y_lo": {"kind": "zero_flux"}, "y_hi": {"kind": "zero_flux"},
                                     "z_lo": {"kind": "outflow"}, "z_hi": {"kind": "outflow"}}},
    }, cs.shape


def _toml(data: dict) -> str:
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        return repr(v)

    lines = []

    def table(prefix, d):
        plain = {k: v for k, v in d.items() if not isinstance(v, dict)}
        sub = {k: v for k, v in d.items() if isinstance(v, dict)}
        lines.append(f"[{prefix}]")
        lines.extend(f"{k} = {val(v)}" for k, v in plain.items())
        for k, v in sub.items():
            table(f"{prefix}.{k}", v)

    for k, v in data.items():
        table(k, v)
    return "\n".join(lines) + "\n"


def _per_step(timings: dict, warm: dict | None, steps: int) -> tuple[dict, int]:
    """Loop timings of one participant per step after its warm-up snapshot."""
    n = steps - (warm["step"] if warm else 0)
    base = warm["loop"] if warm else {}
    per = {k: (v - base.get(k, 0.0)) / n for k, v in timings.items()
           if isinstance(v, float) and k not in ("total", "initialize")}
    start = warm["since_start_s"] if warm else timings.get("initialize", 0.0)
    per["wall"] = (timings["total"] - start) / n
    return per, n


def split(summary: dict, steps: int) -> dict:
    """Steady per-step split of one run's summary (module docstring): the costs of the steps
    after the participants' warm-up snapshot (``timings_warm_s``, a quarter of the run), so
    start-up costs (first calls, first touch of memory) are left out."""
    t, w = summary["timings_s"], summary.get("timings_warm_s") or {}
    warm = all(w.get(r) for r in t)
    per = {r: _per_step(t[r], w[r] if warm else None, steps)[0] for r in t}
    n = steps - (w["flow"]["step"] if warm else 0)

    def own(role, key):  # the participant's own timer, reported as <role>.time_<key>_s
        base = w[role]["participant"].get(key, 0.0) if warm else 0.0
        return (summary.get(f"{role}.time_{key}_s", 0.0) - base) / n

    wall = per["flow"]["wall"]
    flow_vel = own("flow", "velocity")  # the membrane box's velocity after the step
    ib = own("flow", "support") + own("flow", "spread") + own("flow", "interpolate") + flow_vel
    geometry = own("flow", "geometry") + own("transport", "geometry")
    membrane = per["membrane"]["forces"] + per["membrane"]["move"]
    slot = own("flow", "slot")  # inside the flow stage, but a wait for the reader
    flow_stage = per["flow"]["step"] - slot
    exchange = max(0.0, wall - membrane - flow_stage)
    out = {
        "wall_per_step_s": wall,
        "flow_lbm_s": own("flow", "lbm"),
        "flow_velocity_s": flow_vel,
        "ib_s": ib,
        "geometry_s": geometry,
        "membrane_s": membrane,
        "transport_s": own("transport", "step"),
        "exchange_s": exchange,
        "slot_wait_s": slot,
        "timed_steps": n,
    }
    out["coupling_overhead_fraction"] = (exchange + geometry + ib) / wall
    return out


def run_one(resolution: int, transport: str, steps: int, spinup: int) -> dict:
    from coupler.config import load_case
    from coupler.launch import run_case

    data, shape = scene(resolution, steps, spinup)
    with tempfile.TemporaryDirectory(prefix="bench-coupled-") as tmp:
        path = Path(tmp) / "case.toml"
        path.write_text(_toml(data))
        case = load_case(path)
        t0 = time.perf_counter()
        summary = run_case(case, Path(tmp) / "run", transport=transport, progress=False,
                           capture=True)
        wall = time.perf_counter() - t0
    if transport == "inprocess":
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    else:
        rss = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    out = {"resolution": resolution, "transport": transport, "lattice_shape": list(shape),
           "membrane_nodes": 4 * 4 ** data["membrane"]["mesh"]["refinement"] + 2,
           "steps": steps, "spinup_steps": spinup, "threads": summary.get("threads"),
           "launch_wall_s": wall, "peak_rss_mib": rss}
    out.update(split(summary, steps))
    return out


def run_replays(resolution: int, steps: int, spinup: int) -> list[dict]:
    """Record the scene in process, then replay each participant alone on the recording
    (module docstring); one result per participant."""
    from coupler.config import load_case
    from coupler.launch import replay_case, run_case

    data, shape = scene(resolution, steps, spinup)
    data["coupling"]["record_every"] = 1
    out = []
    with tempfile.TemporaryDirectory(prefix="bench-replay-") as tmp:
        path = Path(tmp) / "case.toml"
        path.write_text(_toml(data))
        case = load_case(path)
        live = run_case(case, Path(tmp) / "run", transport="inprocess", progress=False,
                        capture=True)
        rec = Path(tmp) / "run" / "interface"
        rec_mib = sum(f.stat().st_size for f in rec.glob("*.h5")) / 2 ** 20
        live_wall = split(live, steps)["wall_per_step_s"]
        for role in case.roles:
            summary = replay_case(case, role, rec, Path(tmp) / f"replay-{role}")
            per, n = _per_step(summary["timings_s"][role],
                               (summary.get("timings_warm_s") or {}).get(role), steps)
            stages = [k for k in per if k not in ("wall", "exchange", "fields")]
            diffs = summary["replay_max_difference"]
            # the role's final values (not its timers) as in the live run, and its writes
            mine = {k: v for k, v in summary.items() if k.startswith(role + ".")
                    and ".time_" not in k and isinstance(v, (int, float))}
            same = all(live.get(k) == v for k, v in mine.items())
            out.append({"resolution": resolution, "transport": "replay", "role": role,
                        "lattice_shape": list(shape), "steps": steps, "timed_steps": n,
                        "threads": case.threads()[role],
                        "wall_per_step_s": per["wall"],
                        "stage_s": sum(per[k] for k in stages),
                        "stages_s": {k: per[k] for k in stages},
                        "read_s": per.get("exchange", 0.0),
                        "bitwise": same and all(v == 0.0 for v in diffs.values()),
                        "compared": sorted(diffs) + sorted(mine),
                        "recording_mib": rec_mib,
                        "recorded_live_wall_per_step_s": live_wall})
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="tiny scene, seconds")
    p.add_argument("--sizes", type=int, nargs="+", default=None, choices=sorted(SIZES))
    p.add_argument("--transports", nargs="+", default=list(TRANSPORTS),
                   choices=["inprocess", "mpi", "replay"])
    p.add_argument("--replay-steps", type=int, default=None,
                   help="steps of the recorded run for the replay transport (default 48)")
    p.add_argument("--steps", type=int, default=None)
    p.add_argument("--repeat", type=int, default=None,
                   help="runs of each live configuration (default 3; --quick: 1); the figures "
                        "reported are those of the run with the median wall time per step")
    args = p.parse_args(argv)
    repeat = args.repeat or (1 if args.quick else 3)
    sizes = args.sizes or ([12] if args.quick else [40, 80])
    steps = args.steps or (20 if args.quick else 200)
    spinup = 10 if args.quick else 100
    runs = []
    run_one(12, "inprocess", 3, 2)  # warm-up: numba kernels compiled or loaded from the cache
    replay_steps = args.replay_steps or (12 if args.quick else 48)
    for n in sizes:
        for tr in args.transports:
            if tr == "replay":
                new = run_replays(n, replay_steps, spinup)
            else:
                # the shared machine's noise is mostly in the wall time (the exchange is what
                # the stages leave of it): keep every repeat, report the median one
                reps = [run_one(n, tr, steps, spinup) for _ in range(repeat)]
                order = sorted(range(repeat), key=lambda i: reps[i]["wall_per_step_s"])
                for rank, i in enumerate(order):
                    reps[i]["repeat"] = i
                    reps[i]["median_of_repeats"] = rank == repeat // 2
                reps[order[repeat // 2]]["fraction_range_of_repeats"] = [
                    min(r["coupling_overhead_fraction"] for r in reps),
                    max(r["coupling_overhead_fraction"] for r in reps)]
                new = reps
            runs.extend(new)
            for r in new:
                print(json.dumps({k: (round(v, 5) if isinstance(v, float) else v)
                                  for k, v in r.items()}), flush=True)
    live = [r for r in runs if r["transport"] != "replay" and r.get("median_of_repeats", True)]
    main_run = max(live or runs, key=lambda r: (r["resolution"], r["transport"] == "mpi"))
    result = {
        "coupling_overhead_fraction": main_run.get("coupling_overhead_fraction"),
        "coupling_overhead_fraction_at": {"resolution": main_run["resolution"],
                                          "transport": main_run["transport"]},
        "definition": "(exchange + geometry + ib) / wall per coupled step; exchange = wall - "
                      "(membrane stages + flow stage), the part of the step outside the serial "
                      "critical chain (see bench/coupled.py)",
        "quick": bool(args.quick),
        "cpu_count": os.cpu_count(),
        "machine": (machine := _machine()),
        "cpu_model": machine["cpu_model"],
        "runs": runs,
    }
    name = ("coupled_quick" if args.quick else "coupled" if set(args.transports) == set(TRANSPORTS)
            else "coupled_" + "_".join(args.transports))  # a partial run keeps coupled.json
    out = ROOT / "bench" / "results" / f"{name}.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
