"""Benchmark of the reference scene itself: ``cases/paper/re40.toml`` at 80 nodes across.

    .venv/bin/python bench/coupled_paper.py                    # 80 across, 3 timed runs
    .venv/bin/python bench/coupled_paper.py --nodes-across 40  # the sweep resolution
    .venv/bin/python bench/coupled_paper.py --quick            # 40 across, one short run

The shipped case as it is (lambda_mu = 5, bending, membrane viscosity as the case sets it,
damage, transport, arms of 4 l, the cell 2 l from the inlet), run by ``cellflow``'s own launcher
(MPMD, each participant with the threads the case's plan gives it) for ``--steps`` coupled steps
without the spin-up, then once more with ``--spinup-steps`` flow-only steps to time the spin-up.

Reported (``bench/results/coupled_paper.json``):

* ``step_s``: wall time per coupled step, median of ``--repeat`` runs, each over the steps
  after the participants' warm-up snapshot (:func:`bench.coupled.split`), with the split by
  participant (flow collide-and-stream, IB, geometry, membrane, transport, exchange);
* ``bytes_per_step``: the bytes each participant's kernels must move per step, counted from the
  arrays they read and write once each (no write-allocate): the flow's AA kernel reads and
  writes its 19 populations in place and reads the solid mask, the force field, the relaxation
  time field and the magic-region mask and writes the velocity the transport reads, over every
  node of its storage (the whole box for the dense storage, the fluid nodes for the sparse
  one, the case's default); the D3Q7 transport reads 7 populations, the velocity and its
  relaxation time and writes 7 (the hybrid kernel's ``pull7_mask`` pattern) over the nodes it
  computes (its window's, ``transport.window``, or every fluid node); the membrane is counted
  from its arrays (a few MB);
* ``bandwidth_limited_step_s``: each participant's bytes divided by the bandwidth of its own
  access pattern on all cores (:func:`bench._stream.pattern_ceilings`, ``inplace19`` for the
  flow, ``pull7_mask`` for the transport, measured in the same run), summed: the participants
  share the memory system, so the step cannot be shorter than that;
  ``fraction_of_limit = bandwidth_limited_step_s / step_s``;
* ``peak_rss_gib``: the largest sum of the resident sets of all participant processes seen
  during a run (sampled from ``/proc`` every 0.2 s);
* ``re40_run_wall_s_estimate``: the shipped case's coupled steps times ``step_s`` plus its
  spin-up times the measured flow-only time per step of this lattice: with grid sequencing
  (``case.spinup_relax``, the default) the relaxation steps here plus the half-resolution
  lattice's ``spinup_steps / 2`` steps counted at 1/8 of this lattice's cost (its node count).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
from _stream import machine as _machine  # noqa: E402
from _stream import pattern_ceilings  # noqa: E402
from coupled import split  # noqa: E402

from coupler.config import load_case  # noqa: E402
from coupler.groups import expand_case  # noqa: E402
from flow_lbm.crossslot import crossslot  # noqa: E402
from coupler.launch import run_case  # noqa: E402
from coupler.sweep import dump_toml  # noqa: E402
from runtime.caseio import load_toml  # noqa: E402

CASE = ROOT / "cases" / "paper" / "re40.toml"


class RssSampler(threading.Thread):
    """Largest sum of VmRSS over the processes whose command line names ``marker``."""

    def __init__(self, marker: str, every: float = 0.2):
        super().__init__(daemon=True)
        self.marker, self.every, self.peak, self._halt = marker, every, 0, threading.Event()

    def run(self):
        while not self._halt.is_set():
            total = 0
            for pid in os.listdir("/proc"):
                if not pid.isdigit():
                    continue
                try:
                    cmd = Path(f"/proc/{pid}/cmdline").read_bytes()
                    if self.marker.encode() not in cmd or b"mpiexec" in cmd or b"hydra" in cmd:
                        continue
                    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                        if line.startswith("VmRSS:"):
                            total += int(line.split()[1]) * 1024
                except OSError:
                    continue
            self.peak = max(self.peak, total)
            self._halt.wait(self.every)

    def stop(self):
        self._halt.set()
        self.join()
        return self.peak


def paper_data(nodes_across: int, spinup_steps: int = 0, threads=None) -> dict:
    """The shipped case's tables at ``nodes_across``, outputs, plots and checkpoints off, the
    background cache off, a spin-up of about ``spinup_steps`` flow-only steps and
    ``coupling.threads`` from ``threads`` ({role: count}; default the case's plan)."""
    data = load_toml(CASE)
    if threads:
        data["coupling"].setdefault("threads", {}).update(threads)
    data["case"]["nodes_across"] = nodes_across
    steps_per_t = expand_case(data)["case"]["lattice"]["steps_per_t"]
    data["case"]["spinup"] = spinup_steps / steps_per_t
    data["case"]["spinup_relax"] = 0.0  # time the fine lattice's own flow-only step
    data["coupling"]["checkpoint_every"] = 0
    data["coupling"]["plots"] = False
    for role in ("flow", "membrane", "transport"):
        data.setdefault(role, {})["output_every"] = 0
    data["flow"]["background"] = "off"
    return data


def run_once(nodes_across: int, steps: int, spinup_steps: int = 0, threads=None) -> dict:
    """One MPMD run of ``steps`` coupled steps: the split (:func:`bench.coupled.split`), the
    participants' set-up times and the peak resident set of all of them together."""
    data = paper_data(nodes_across, spinup_steps, threads)
    with tempfile.TemporaryDirectory(prefix="bench-paper-") as tmp:
        # the MPMD participants read the case from its file: write the changed tables to one
        path = Path(tmp) / "case.toml"
        path.write_text(dump_toml(data))
        case = load_case(path, steps=steps)
        sampler = RssSampler(tmp)
        sampler.start()
        t0 = time.perf_counter()
        try:
            summary = run_case(case, Path(tmp) / "run", transport="mpi", progress=False,
                               capture=True)
        finally:
            peak = sampler.stop()
        wall = time.perf_counter() - t0
    out = {"steps": steps, "spinup_steps": spinup_steps, "launch_wall_s": wall,
           "peak_rss_gib": peak / 2 ** 30, "threads": summary.get("threads"),
           "initialize_s": {r: t.get("initialize") for r, t in summary["timings_s"].items()},
           "transport_window_nodes": (summary.get("final") or {}).get("transport.window_nodes")}
    out.update(split(summary, steps))
    return out


def traffic(flow: dict, shape, fluid_nodes: int, membrane_nodes: int, transport_nodes=None,
            itemsize: int = 8) -> dict:
    """Bytes per step each participant's kernels must move (module docstring); the transport
    over its window's nodes when it has one (``transport_nodes``), else over the fluid."""
    nodes = int(np.prod(shape))
    storage = flow.get("storage", "dense")
    flow_nodes = nodes if storage == "dense" else fluid_nodes
    transport_nodes = fluid_nodes if transport_nodes is None else int(transport_nodes)
    per_flow = 2 * 19 * itemsize + 1 + 3 * itemsize + itemsize + 1 + 3 * itemsize
    per_transport = 25 * itemsize + 1
    # positions, velocities, forces, reference state and damage: a few arrays of (N, 3)
    per_membrane = 12 * 3 * 8
    return {"flow_storage": storage, "flow_nodes": flow_nodes, "flow_bytes_per_node": per_flow,
            "flow": flow_nodes * per_flow, "transport_nodes": transport_nodes,
            "transport_bytes_per_node": per_transport, "transport": transport_nodes * per_transport,
            "membrane": membrane_nodes * per_membrane}


def load_spinup_steps(nodes_across: int) -> tuple[int, int]:
    """The shipped case's own spin-up at ``nodes_across``: its steps (of the half-resolution
    lattice's length when it is grid-sequenced) and the relaxation steps on this lattice
    (0: from rest here)."""
    data = load_toml(CASE)
    data["case"]["nodes_across"] = nodes_across
    lat = expand_case(data)["case"]["lattice"]
    return int(lat["spinup_steps"]), int(lat.get("spinup_coarse", 0))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--nodes-across", type=int, default=80)
    p.add_argument("--steps", type=int, default=None, help="coupled steps per timed run")
    p.add_argument("--spinup-steps", type=int, default=None,
                   help="flow-only steps of the spin-up timing run")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--quick", action="store_true", help="40 across, one short run")
    p.add_argument("--threads", action="append", default=[], metavar="ROLE=N",
                   help="coupling.threads.ROLE = N (repeatable; default: the case's plan)")
    args = p.parse_args(argv)
    threads = {}
    for item in args.threads:
        role, _, count = item.partition("=")
        if role not in ("flow", "membrane", "transport") or not count.isdigit() or int(count) < 1:
            p.error(f"--threads {item!r}: want ROLE=N with ROLE flow, membrane or transport, N >= 1")
        threads[role] = int(count)
    n = 40 if args.quick else args.nodes_across
    steps = args.steps or (16 if args.quick else 60)
    spin = args.spinup_steps or (40 if args.quick else 200)
    repeat = 1 if args.quick else args.repeat

    expanded = expand_case(paper_data(n, threads=threads))
    lat, flow = expanded["case"]["lattice"], expanded["flow"]
    runs = []
    for _ in range(repeat):
        runs.append(run_once(n, steps, threads=threads))
        print(json.dumps({k: v for k, v in runs[-1].items() if not isinstance(v, dict)}),
              flush=True)
    spun = run_once(n, steps, spin, threads=threads)
    timed = runs[:]
    runs.append(spun)
    med = sorted(timed, key=lambda r: r["wall_per_step_s"])[repeat // 2]
    spin_s = max(0.0, spun["initialize_s"]["flow"] - med["initialize_s"]["flow"]) / spin

    cs = crossslot(flow["resolution"], flow["arm_length"], flow["u_mean"], flow["wall_offset"])
    shape = tuple(int(x) for x in cs.shape)
    fluid = int((~cs.solid).sum())
    membrane_nodes = int(lat["membrane_nodes"])
    tr = traffic(flow, shape, fluid, membrane_nodes, med.get("transport_window_nodes"))
    del cs
    bw = pattern_ceilings(max(int(np.prod(shape)) // 4, 2 ** 22), os.cpu_count(), 5, np.float64,
                          patterns=("inplace19", "pull7_mask"))
    t_flow = tr["flow"] / (bw["inplace19_GBs"] * 1e9)
    t_transport = tr["transport"] / (bw["pull7_mask_GBs"] * 1e9)
    limited = t_flow + t_transport
    run_steps = int(lat["steps"])
    spin_steps, relax = load_spinup_steps(n)
    # grid-sequenced: spin_steps / 2 steps of the lattice with 1/8 the nodes, then the relaxation
    spin_equiv = (spin_steps / 2 / 8 + relax) if relax else spin_steps
    result = {
        "case": str(CASE.relative_to(ROOT)), "nodes_across": n, "quick": bool(args.quick),
        "nodes": int(np.prod(shape)), "lattice_shape": list(shape), "fluid_nodes": fluid,
        "membrane_nodes": membrane_nodes,
        "step_s": med["wall_per_step_s"],
        "step_s_runs": [r["wall_per_step_s"] for r in timed],
        "split_s": {k: med[k] for k in ("flow_lbm_s", "flow_velocity_s", "ib_s", "geometry_s",
                                        "membrane_s", "transport_s", "exchange_s")},
        "bytes_per_step": tr,
        "bandwidth": {k: bw[k] for k in bw if k.endswith(("_GBs", "threads", "nodes"))},
        "bandwidth_limited_step_s": limited,
        "bandwidth_limited_split_s": {"flow": t_flow, "transport": t_transport},
        "fraction_of_limit": limited / med["wall_per_step_s"],
        "peak_rss_gib": max(r["peak_rss_gib"] for r in runs),
        "spinup_step_s": spin_s,
        "run_coupled_steps": run_steps, "run_spinup_steps": spin_steps,
        "run_spinup_relax_steps": relax,
        "run_spinup_fine_step_equivalents": spin_equiv,
        "re40_run_wall_s_estimate": run_steps * med["wall_per_step_s"] + spin_equiv * spin_s,
        "goals": {"fraction_of_limit": 0.6, "peak_rss_gib": 6.0, "re40_run_wall_s": 1800.0},
        "threads": med["threads"],
        "cpu_count": os.cpu_count(),
        "machine": (machine := _machine()),
        "cpu_model": machine["cpu_model"],
        "runs": runs,
    }
    name = "coupled_paper_quick" if args.quick else (
        "coupled_paper" if n == 80 else f"coupled_paper_{n}")
    if threads:  # another plan than the case's: a file of its own
        name += "_threads_" + "_".join(f"{r}{c}" for r, c in sorted(threads.items()))
    out = ROOT / "bench" / "results" / f"{name}.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if not isinstance(v, (dict, list))}, indent=1))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
