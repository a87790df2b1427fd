"""Cross-slot benchmark: dense against sparse storage, float64/float32, 1 and 2 threads or MPI
ranks, beside the memory-bandwidth limit; immersed-boundary cost against a flow step.

MPI: the dense solver on 1 and 2 ranks (one numba thread each; overlapped halo exchange, and
the blocking exchange on 2 ranks), ``mpi_parallel_efficiency_2 = T1 / (2 T2)``.

    .venv/bin/python bench/crossslot.py            # full: 40 across, arms 6 l (the lead runs it)
    .venv/bin/python bench/crossslot.py --quick    # seconds: 10 across, arms 2 l; *_quick.json

Writes ``bench/results/crossslot.json`` (``crossslot_quick.json`` with --quick) with, besides
every configuration's figures:

* ``sparse_speedup_per_fluid_node``: sparse MLUPS over dense MLUPS, both counted per fluid node
  (MLUPS = fluid nodes x steps / time), float64, the most threads, same scene;
* ``ib_fraction_of_step``: the immersed-boundary cost of one coupled step for 4098 points
  (peskin4: one ``flow_lbm.ib.Support.update`` with the fluid mask, then ``interpolate`` and
  ``spread``, as the coupler pays it; ``ib``, with each part and 1 and 2 threads) over one flow
  step of the cross-slot with the faster storage (float64, the most threads); the fraction of
  the dense step is given beside it (goal: < 0.05); ``ib_one_shot``: the one-shot
  ``ib.interpolate`` + ``ib.spread`` (reported as ``ib`` before);
* ``critical_re``: the bifurcation Reynolds number located by the cross-slot sweep
  (``tests/validation/test_crossslot_bifurcation.py`` writes
  ``docs/validation/crossslot_bifurcation_n<N>.json``; the finest N with a finite value is
  taken, ``critical_re_note`` says which), or null with a note when there is none.

Limits (MLUPS per fluid node) from bandwidths measured in this process (bench/flow.py's
STREAM-like loops): the AA kernels move ``2 * 19 * itemsize`` bytes per stored node and step
(in place, no write-allocate), so ``limit = inplace_GBs / (2 * 19 * itemsize)`` per updated
node; dense updates every lattice node, so its limit per fluid node is that times the fluid
fraction; sparse also reads the neighbour table on odd steps (18 int32 per node every second
step: +36 B per update on average).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "bench" / "results"
Q = 19


def _bench_flow():
    spec = importlib.util.spec_from_file_location("_bench_flow", ROOT / "bench" / "flow.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def build(n, arm, storage, dtype, threads, mpi=False, overlap=True):
    """The cross-slot (velocity at all four openings) with the given storage."""
    from flow_lbm.crossslot import crossslot
    from flow_lbm.parallel import DistributedFlowSolver
    from flow_lbm.solver import FlowSolver
    from flow_lbm.sparse import SparseFlowSolver

    cs = crossslot(n, arm, 0.01, 0.5)
    ins = tuple(o.boundary(cs.shape) for o in cs.openings)
    cls = DistributedFlowSolver if mpi else (SparseFlowSolver if storage == "sparse" else FlowSolver)
    kw = {"overlap": overlap} if mpi else {}
    s = cls(cs.shape, 0.6, collision="trt", dtype=dtype, solid=cs.solid, boundary_links=cs.links,
            periodic=(False, False, False), inlets=ins, threads=threads, **kw)
    return cs, s


def median_time(fn, repeats):
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def time_solver(s, steps, repeats):
    s.step(2)  # compile / load from cache
    t = median_time(lambda: s.step(steps), repeats)
    return t / steps


def mpi_worker(args):
    """Run under mpiexec: dense DistributedFlowSolver, float64, one thread per rank; rank 0
    prints one JSON line."""
    from mpi4py import MPI

    comm = MPI.COMM_WORLD
    cs, s = build(args.n, args.arm, "dense", np.float64, 1, mpi=True, overlap=not args.blocking)
    s.step(2)
    s.exchange_seconds = 0.0
    ts = []
    for _ in range(args.repeats):
        comm.Barrier()
        t0 = time.perf_counter()
        s.step(args.steps)
        comm.Barrier()
        ts.append(time.perf_counter() - t0)
    if comm.Get_rank() == 0:
        print(json.dumps({"ranks": comm.Get_size(), "overlap": s.overlap, "step_s": float(np.median(ts)) / args.steps,
                          "messages_per_step": s.messages_per_step, "bytes_per_message": s.bytes_per_message,
                          "exchange_fraction": s.exchange_seconds / sum(ts)}))


def run_mpi(k, n, arm, steps, repeats, blocking=False):
    mpiexec = Path(sys.executable).with_name("mpiexec")
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    cmd = [str(mpiexec), "-n", str(k), sys.executable, str(Path(__file__).resolve()), "--mpi-worker",
           "--n", str(n), "--arm", str(arm), "--steps", str(steps), "--repeats", str(repeats)] + (["--blocking"] if blocking else [])
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600, env=env)
    if p.returncode != 0:
        return {"ranks": k, "error": p.stderr[-2000:]}
    return json.loads(p.stdout.strip().splitlines()[-1])


def critical_re():
    """(critical Re, note): from the finest-resolution bifurcation file that holds a finite value."""
    files = sorted((ROOT / "docs" / "validation").glob("crossslot_bifurcation_n*.json"),
                   key=lambda p: int(p.stem.rsplit("_n", 1)[1]))
    if not files:
        return None, "no docs/validation/crossslot_bifurcation_n<N>.json (run tests/validation/test_crossslot_bifurcation.py)"
    by_n = {}
    for f in files:
        c = json.loads(f.read_text()).get("critical_re")
        by_n[int(f.stem.rsplit("_n", 1)[1])] = float(c) if isinstance(c, (int, float)) and np.isfinite(c) else None
    finite = [n for n, c in by_n.items() if c is not None]
    if not finite:
        return None, f"no finite critical_re in {[f.name for f in files]}"
    n = max(finite)
    note = f"from docs/validation/crossslot_bifurcation_n{n}.json (resolution {n}); by resolution: {by_n}"
    if n != max(by_n):
        note += f"; the finer n{max(by_n)} file holds no finite value (sweep unfinished or no jump found)"
    return by_n[n], note


def ib_time(u, center, radius, points, repeats, fluid, thread_list):
    """Immersed-boundary cost per coupled step, as ``flow_lbm/participant.py`` pays it: one
    ``Support.update`` (peskin4, bounded axes, the fluid nodes as mask) shared by
    ``Support.interpolate`` and ``Support.spread``; each part alone and the three in sequence
    (``step_s``, what the fraction uses), with every thread count of ``thread_list``, beside
    the same Support without the mask and the one-shot ``ib.interpolate`` + ``ib.spread``
    (each builds its own Support: the figure reported before). Medians over 9 rounds of
    the round medians (each round visits every thread count and variant in turn, ``repeats``
    x 5 calls each, so that episodes of load on the shared machine hit all alike); the
    smallest round median beside (``*_best_s``)."""
    import numba

    from flow_lbm import ib

    i = np.arange(points) + 0.5
    phi = np.arccos(1 - 2 * i / points)
    theta = np.pi * (1 + 5 ** 0.5) * i
    p = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
    pts = np.ascontiguousarray(np.asarray(center) + radius * p)
    F = np.random.default_rng(1).standard_normal(pts.shape)
    force = np.zeros_like(u)
    out = np.empty_like(pts)
    per = (False, False, False)
    shape = u.shape[1:]
    sups = {"coupler": ib.Support("peskin4", per, mask=fluid), "no_mask": ib.Support("peskin4", per)}
    fns = {"one_shot_interpolate": lambda: ib.interpolate(u, pts, "peskin4", per, out=out),
           "one_shot_spread": lambda: ib.spread(F, pts, force, "peskin4", per)}
    for key, sup in sups.items():
        sup.update(pts, shape)
        sup.update(pts, shape)  # reused, as in a run (the mask look-up table is built now)

        def step(sup=sup):
            sup.update(pts, shape)
            sup.interpolate(u, out)
            sup.spread(F, force)

        fns[f"{key}_update"] = lambda sup=sup: sup.update(pts, shape)
        fns[f"{key}_interpolate"] = lambda sup=sup: sup.interpolate(u, out)
        fns[f"{key}_spread"] = lambda sup=sup: sup.spread(F, force)
        fns[f"{key}_step"] = step
    for fn in fns.values():
        fn()  # compile / load from cache
    saved = numba.get_num_threads()
    med = {(t, k): [] for t in thread_list for k in fns}
    try:
        for _ in range(9):  # each round visits every thread count and variant in turn
            for t in thread_list:
                numba.set_num_threads(t)
                for k, fn in fns.items():
                    ts = []
                    for _ in range(5 * repeats):
                        t0 = time.perf_counter()
                        fn()
                        ts.append(time.perf_counter() - t0)
                    med[(t, k)].append(float(np.median(ts)))
    finally:
        numba.set_num_threads(saved)
    res = {}
    for t in thread_list:
        row = {"threads": t}
        for key in ("coupler", "no_mask"):
            r = {f"{part}_s": float(np.median(med[(t, f"{key}_{part}")]))
                 for part in ("update", "interpolate", "spread", "step")}
            r["parts_sum_s"] = r["update_s"] + r["interpolate_s"] + r["spread_s"]
            r["step_best_s"] = float(min(med[(t, f"{key}_step")]))
            row[key] = r
        row["one_shot"] = {"interpolate_s": float(np.median(med[(t, "one_shot_interpolate")])),
                           "spread_s": float(np.median(med[(t, "one_shot_spread")]))}
        res[str(t)] = row
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="seconds: 10 across, arms 2 l")
    ap.add_argument("--no-mpi", action="store_true", help="skip the MPI-rank measurements")
    ap.add_argument("--mpi-worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--blocking", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--n", type=int, default=None)
    ap.add_argument("--arm", type=float, default=None)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=None)
    ap.add_argument("--points", type=int, default=4098)
    args = ap.parse_args(argv)
    n = args.n or (10 if args.quick else 40)
    arm = args.arm or (2.0 if args.quick else 6.0)
    steps = args.steps or (4 if args.quick else 20)
    repeats = args.repeats or (3 if args.quick else 5)
    if args.mpi_worker:
        args.n, args.arm, args.steps, args.repeats = n, arm, steps, repeats
        return mpi_worker(args)
    import numba

    maxthr = numba.config.NUMBA_NUM_THREADS
    thread_list = sorted({1, min(2, maxthr)})
    bf = _bench_flow()
    res = {"quick": args.quick, "resolution": n, "arm_length": arm, "steps": steps, "repeats": repeats,
           "numba_threads_available": maxthr, "configs": [], "bandwidth": {}}
    for t in thread_list:
        res["bandwidth"][str(t)] = bf.bandwidth(2_000_000 if args.quick else 50_000_000, t, repeats)
    shape = fluid = None
    step_best = {}
    for storage in ("dense", "sparse"):
        for dtype in (np.float64, np.float32):
            cs, s = build(n, arm, storage, dtype, None)
            shape, fluid = s.shape, int((~s.solid).sum())
            for t in thread_list:
                s.threads = t
                dt_step = time_solver(s, steps, repeats)
                item = np.dtype(dtype).itemsize
                bw = res["bandwidth"][str(t)]["inplace_GBs"] * 1e9
                per_update = 2 * Q * item + (36 if storage == "sparse" else 0)
                updated = s.lattice_updates_per_step if storage == "sparse" else int(np.prod(shape))
                limit = bw / per_update / 1e6 * fluid / updated
                mlups = fluid / dt_step / 1e6
                row = {"storage": storage, "dtype": np.dtype(dtype).name, "threads": t, "step_s": dt_step,
                       "mlups_per_fluid_node": mlups, "limit_mlups_per_fluid_node": limit,
                       "fraction_of_limit": mlups / limit}
                res["configs"].append(row)
                print(f"{storage:6s} {np.dtype(dtype).name:7s} {t} thr  {mlups:7.1f} MLUPS/fluid node "
                      f"(limit {limit:6.1f}, {100 * mlups / limit:5.1f} %)  step {dt_step * 1e3:8.3f} ms")
                if dtype == np.float64:
                    step_best[(storage, t)] = dt_step
            if storage == "sparse" and dtype == np.float64:
                res["sparse_bytes_per_fluid_node"] = s.bytes_per_node
                res["halo_nodes"] = s.n_halo
            if storage == "dense" and dtype == np.float64:
                res["dense_bytes_per_fluid_node"] = int(round(s._buf.nbytes / fluid))
                u = s.velocity()
                u[0] = 0.01
                center, radius = cs.center, 0.8 * cs.half_width
                ib_mask = ~cs.solid
            del s
    res["lattice_shape"] = list(shape)
    res["machine"] = bf.machine()
    res["cpu_model"] = res["machine"]["cpu_model"]
    res["fluid_nodes"] = fluid
    res["fluid_fraction"] = fluid / int(np.prod(shape))
    tmax = thread_list[-1]
    res["sparse_speedup_per_fluid_node"] = step_best[("dense", tmax)] / step_best[("sparse", tmax)]
    res["sparse_speedup_per_fluid_node_1thread"] = step_best[("dense", 1)] / step_best[("sparse", 1)]
    numba.set_num_threads(tmax)
    ibt = ib_time(u, center, radius, args.points, repeats, ib_mask, thread_list)
    best = min(step_best[("dense", tmax)], step_best[("sparse", tmax)])
    top = ibt[str(tmax)]
    c = top["coupler"]
    res["ib"] = {"points": args.points, "kernel": "peskin4", "threads": tmax,
                 "measure": "per coupled step as flow_lbm/participant.py pays it: one Support.update "
                            "(fluid mask) + Support.interpolate + Support.spread, in sequence (step_s); "
                            "parts timed alone beside; medians",
                 "update_s": c["update_s"], "interpolate_s": c["interpolate_s"], "spread_s": c["spread_s"],
                 "parts_sum_s": c["parts_sum_s"], "step_s": c["step_s"], "step_best_s": c["step_best_s"],
                 "no_mask": top["no_mask"], "by_threads": ibt}
    one = top["one_shot"]
    res["ib_one_shot"] = {"points": args.points, "kernel": "peskin4", "threads": tmax,
                          "measure": "ib.interpolate + ib.spread, each building its own Support (the "
                                     "figure reported as ib before)",
                          "interpolate_s": one["interpolate_s"], "spread_s": one["spread_s"],
                          "sum_s": one["interpolate_s"] + one["spread_s"],
                          "fraction_of_step": (one["interpolate_s"] + one["spread_s"]) / best}
    res["ib_fraction_of_step"] = c["step_s"] / best
    res["ib_fraction_of_dense_step"] = c["step_s"] / step_best[("dense", tmax)]
    for t, row in ibt.items():
        r = row["coupler"]
        print(f"IB {args.points} points, {t} thr: update {1e3 * r['update_s']:.3f} + interpolate "
              f"{1e3 * r['interpolate_s']:.3f} + spread {1e3 * r['spread_s']:.3f} = {1e3 * r['parts_sum_s']:.3f} ms, "
              f"in sequence {1e3 * r['step_s']:.3f} ms (no mask {1e3 * row['no_mask']['step_s']:.3f}; one-shot "
              f"{1e3 * (row['one_shot']['interpolate_s'] + row['one_shot']['spread_s']):.3f})")
    print(f"IB per step = {100 * res['ib_fraction_of_step']:.2f} % of a flow step ({1e3 * best:.3f} ms), "
          f"{100 * res['ib_fraction_of_dense_step']:.2f} % of the dense step")
    if not args.no_mpi:
        res["mpi"] = [run_mpi(k, n, arm, steps, repeats) for k in (1, 2)]
        res["mpi_blocking"] = run_mpi(2, n, arm, steps, repeats, blocking=True)
        ok = [r for r in res["mpi"] if "step_s" in r]
        if len(ok) == 2:
            res["mpi_parallel_efficiency_2"] = ok[0]["step_s"] / (2 * ok[1]["step_s"])
            for r in ok:
                r["mlups_per_fluid_node"] = fluid / r["step_s"] / 1e6
            print(f"MPI dense f64: 1 rank {fluid / ok[0]['step_s'] / 1e6:.1f}, 2 ranks "
                  f"{fluid / ok[1]['step_s'] / 1e6:.1f} MLUPS/fluid node; efficiency "
                  f"{res['mpi_parallel_efficiency_2']:.2f}")
            if "step_s" in res["mpi_blocking"]:
                res["mpi_parallel_efficiency_2_blocking"] = ok[0]["step_s"] / (2 * res["mpi_blocking"]["step_s"])
    res["critical_re"], res["critical_re_note"] = critical_re()
    RESULTS.mkdir(parents=True, exist_ok=True)
    dest = RESULTS / ("crossslot_quick.json" if args.quick else "crossslot.json")
    dest.write_text(json.dumps(res, indent=2) + "\n")
    print(f"sparse_speedup_per_fluid_node = {res['sparse_speedup_per_fluid_node']:.2f}, "
          f"ib_fraction_of_step = {res['ib_fraction_of_step']:.4f}, critical_re = {res['critical_re']}; "
          f"wrote {dest}")
    return res


if __name__ == "__main__":
    main()
