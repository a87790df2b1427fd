"""Transport solver benchmark: D3Q7 step MLUPS beside a measured bandwidth ceiling, the cost of
the membrane condition, and run time against error for the sphere-uptake case.

Usage::

    .venv/bin/python bench/transport.py            # full (quiet machine)
    .venv/bin/python bench/transport.py --quick    # seconds, smoke test

Writes bench/results/transport.json (``--quick``: bench/results/transport_quick.json) with the
step table, its headlines and ``membrane_bc_ms``.

Ceiling, the two-array pattern (bench/_stream.py), measured in the same process with the same
thread count and dtype, before and after the step rows (the best of both): the larger of a
STREAM-like triad ``a = b + s c`` over 256 MiB arrays, whose rate counts 4 streams (the
write-allocate read included: numba emits ordinary stores), divided by the bytes below, and a
pattern kernel with the step's own streams (7 + 4 planes read, 7 written, + the mask for the
hybrid) and trivial arithmetic over planes of the box's size (also timed in every round of
every row, as many passes in a row as the step's steps, swapping its planes like the step: a
working set that fits in the last-level cache is then in it for kernel and ceiling alike). The D3Q7 two-buffer pull step moves per node 7 reads + 7 writes
(+ 7 write-allocate reads) of populations plus 3 velocity components and 1 relaxation time:
``(21 + 4) * itemsize`` bytes (200 B in float64) for BGK. The hybrid kernel (the default) pulls
c(t+1) one x-slice ahead in the same pass (a per-thread ring buffer in cache) and takes c(t) from
the planes it reads, so it moves the same streams plus a uint8 mask: ``25 * itemsize + 1``.
``fraction`` = median MLUPS / ceiling; a best-of-repeats figure above its ceiling is listed under
``ceiling_violations`` (the ceiling is then wrong). Headlines over every configuration (hybrid
and BGK x float64/float32 x 1/2 threads), never the best: ``hybrid_fraction_worst`` /
``_geomean``, ``bgk_fraction_worst``, ``hybrid_float32_over_float64`` per thread count. Each
row's ``threads`` is the numba thread count the solver's step ran with (recorded inside it).
``cpu_model`` and the load average (start and end) are recorded.

``before_after`` (full mode, and ``--quick``) times, in the same process and interleaved, the
former step sequence (separate density pass + two c fields for the hybrid scheme, a full serial
finiteness check after every ``step()`` call) against the current one, for ``step(1)`` calls (the
coupler's pattern) and ``step(10)``: compare the ratios, the machine may be shared.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numba
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import transport_lbm.solver as _transport_solver  # noqa: E402
from transport_lbm.meshes import octasphere  # noqa: E402
from transport_lbm.solver import TransportSolver  # noqa: E402
from _stream import (Pattern, ThreadProbe, bandwidth, best_of, geomean, load_note, machine, pattern_ceilings,  # noqa: E402
                     times)

PROBE = ThreadProbe(_transport_solver)


def _median_time(fn, repeats):
    return float(np.median(times(fn, repeats)))


def step_row(shape, collision, dtype, threads, steps, repeats):
    """Median and best MLUPS of ``step(steps)`` with ``threads`` threads, the thread count the
    step ran with, and the best MLUPS of the step's own access pattern timed over ``steps``
    passes once per round (load on a shared machine, and the last-level cache, hit both alike)."""
    numba.set_num_threads(threads)
    s = TransportSolver(shape, 0.05, collision=collision, dtype=dtype, check_interval=0,
                        threads=threads)
    rng = np.random.default_rng(1)
    s.set_velocity(0.02 * rng.standard_normal((3,) + shape))
    s.set_concentration(1.0)
    s.step(2)
    pat = Pattern("pull7_mask" if collision == "hybrid" else "pull7", int(np.prod(shape)), dtype)
    PROBE.take()
    ts, pm = [], []
    for _ in range(repeats):
        numba.set_num_threads(threads)
        t0 = time.perf_counter()
        s.step(steps)
        ts.append(time.perf_counter() - t0)
        pm.append(pat.mlups(steps))
    ran = PROBE.take()
    del pat
    nodes = int(np.prod(shape)) * steps
    return {"threads_requested": threads, "threads": ran[0] if len(ran) == 1 else ran,
            "dtype": np.dtype(dtype).name, "collision": collision,
            "mlups": nodes / float(np.median(ts)) / 1e6, "mlups_best": nodes / min(ts) / 1e6,
            "rounds_pattern_mlups_best": max(pm)}


def _legacy_step(s, n, conc):
    """The step sequence before the fusion (reference for ``before_after``)."""
    from transport_lbm import fields
    from transport_lbm.boundaries import fill_halo, fill_scalar_halo
    from transport_lbm.collision import pull_density, stream_collide_hybrid, stream_collide_bgk

    u0, u1, u2 = s.u
    for _ in range(n):
        src, dst = s._src, s._dst
        fill_halo(src, s._kinds, s._values)
        if s.scheme.needs_density:
            nxt, now = conc
            pull_density(*src, nxt)
            fill_scalar_halo(nxt, s._periodic)
            stream_collide_hybrid(*src, *dst, u0, u1, u2, s.tau, nxt, now, s._fd_mask, s.beta)
            conc.reverse()
        else:
            stream_collide_bgk(*src, *dst, u0, u1, u2, s.tau, s.walls.run_ptr, s.walls.run_lo,
                               s.walls.run_hi)
        s._src, s._dst = dst, src
    fields.total(*s._src)


def before_after(shape, threads, repeats, calls=10):
    """Best-of-``repeats`` MLUPS of the former and the current step, interleaved."""
    numba.set_num_threads(threads)
    rows = []
    for coll in ("bgk", "hybrid"):
        s = TransportSolver(shape, 0.05, collision=coll, threads=threads)
        rng = np.random.default_rng(1)
        s.set_velocity(0.02 * rng.standard_normal((3,) + shape))
        s.set_concentration(1.0)
        hshape = s._src[0].shape
        conc = [np.zeros(hshape), np.zeros(hshape)]
        for n in (1, 10):
            best = {"before": np.inf, "after": np.inf}
            funcs = {"before": lambda: _legacy_step(s, n, conc), "after": lambda: s.step(n)}
            for f in funcs.values():
                f()
            PROBE.take()
            for _ in range(repeats):
                for tag, f in funcs.items():
                    t = time.perf_counter()
                    for _ in range(max(1, calls // n)):
                        f()
                    best[tag] = min(best[tag], (time.perf_counter() - t) / (max(1, calls // n) * n))
            ran = PROBE.take()
            row = {"collision": coll, "steps_per_call": n, "threads_requested": threads,
                   "threads": ran[0] if len(ran) == 1 else ran,
                   "mlups_before": float(np.prod(shape) / best["before"] / 1e6),
                   "mlups_after": float(np.prod(shape) / best["after"] / 1e6)}
            row["speedup"] = row["mlups_after"] / row["mlups_before"]
            rows.append(row)
            print(json.dumps(row), flush=True)
    return rows


def membrane_cost(shape, radius, refinement, steps, repeats, scheme="link_flux"):
    """ms per step of the membrane condition (link kernel) and of a geometry update."""
    centre = np.asarray(shape, float) / 2 + np.array([0.13, -0.21, 0.07])
    p, t = octasphere(refinement, radius, centre)
    s = TransportSolver(shape, 0.02, 0.05, check_interval=0, membrane=scheme)
    s.set_membrane(p, t, 0.01)
    s.set_concentration(np.where(s.flags, 1.0, 0.0))
    kern, args = s._membrane.kernel, (s._src,) + s._membrane_args
    kern(*args)
    t_bc = _median_time(lambda: [kern(*args) for _ in range(steps)], repeats) / steps
    s.set_membrane(p + 0.3, t, 0.01)
    t_geo = _median_time(lambda: s.set_membrane(p + 0.3, t, 0.01), repeats)
    return {"scheme": scheme, "nodes": int(len(p)), "triangles": int(len(t)), "radius": radius,
            "cut_links": int(len(s._link_dirs)), "membrane_bc_ms": 1e3 * t_bc,
            "set_membrane_ms": 1e3 * t_geo}


def sphere_table(radii, L=1.0):
    sys.path.insert(0, str(ROOT / "tests" / "validation"))
    from test_transport_sphere import run_sphere

    rows = []
    for a in radii:
        run_sphere(a, L, fractions=(0.05,))
        t = time.perf_counter()
        steps, cbar, ref = run_sphere(a, L)
        wall = time.perf_counter() - t
        rows.append({"radius": a, "L": L, "steps": int(steps[-1]), "wall_s": wall,
                     "max_rel_error": float(np.abs(cbar / ref - 1).max())})
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="tiny sizes, seconds")
    ap.add_argument("--step-only", action="store_true",
                    help="only the step table and its headlines (no before/after, membrane, sphere)")
    args = ap.parse_args(argv)
    quick = args.quick
    shape = (40, 16, 16) if quick else (200, 80, 80)
    steps, repeats = (2, 2) if quick else (20, 5)
    info = machine()
    res = {"shape": shape, "quick": quick, "cpu_model": info["cpu_model"], "machine": info,
           "load_average_start": info["load_average"],
           "threads_available": numba.config.NUMBA_NUM_THREADS, "step": []}
    print(f"cpu {info['cpu_model']} ({info['cpus']} cpus), load average {info['load_average']}")
    thread_list = sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)})
    nbw = 2**20 if quick else 2**25
    npl = int(np.prod(shape))
    dtypes = (np.float64, np.float32)

    def measure_ceilings():
        return ({t: bandwidth(nbw, t, repeats) for t in thread_list},
                {(t, np.dtype(d).name): pattern_ceilings(npl, t, repeats, d, ("pull7", "pull7_mask"))
                 for t in thread_list for d in dtypes})

    bw0, pat0 = measure_ceilings()
    rows = []
    for threads in thread_list:
        for dtype in dtypes:
            for coll in ("hybrid", "bgk"):
                rows.append(step_row(shape, coll, dtype, threads, steps, repeats))
                print(json.dumps(rows[-1]), flush=True)
    bw1, pat1 = measure_ceilings()
    bw = {t: best_of(bw0[t], bw1[t]) for t in thread_list}
    pat = {k: best_of(pat0[k], pat1[k]) for k in pat0}
    res["bandwidth_runs"] = {"before": list(bw0.values()), "after": list(bw1.values())}
    res["bandwidth"] = list(bw.values())
    res["pattern_ceilings_runs"] = {"before": list(pat0.values()), "after": list(pat1.values())}
    res["pattern_ceilings"] = list(pat.values())
    violations = []
    for r in rows:
        item = np.dtype(r["dtype"]).itemsize
        per_node = 25 * item + (1 if r["collision"] == "hybrid" else 0)
        gbs = bw[r["threads_requested"]]["triad_GBs_with_write_allocate"]
        p = max(pat[(r["threads_requested"], r["dtype"])]["pull7_mask_mlups" if r["collision"] == "hybrid"
                                                          else "pull7_mlups"], r["rounds_pattern_mlups_best"])
        r.update({"bytes_per_node": per_node, "triad_gbs_with_write_allocate": gbs,
                  "ceiling_stream_mlups": gbs * 1e9 / per_node / 1e6, "ceiling_pattern_mlups": p})
        r["ceiling_mlups"] = max(r["ceiling_stream_mlups"], p)
        r["fraction"] = r["mlups"] / r["ceiling_mlups"]
        if r["mlups_best"] > r["ceiling_mlups"]:
            violations.append(f"{r['collision']} {r['dtype']} {r['threads']} thr: best "
                              f"{r['mlups_best']:.1f} > ceiling {r['ceiling_mlups']:.1f} MLUPS")
    res["step"] = rows
    res["ceiling_violations"] = violations
    res["thread_mismatches"] = sum(r["threads"] != r["threads_requested"] for r in rows)
    hyb = [r for r in rows if r["collision"] == "hybrid"]
    bgk = [r for r in rows if r["collision"] == "bgk"]
    res["hybrid_fraction_worst"] = min(r["fraction"] for r in hyb)
    res["hybrid_fraction_geomean"] = geomean(r["fraction"] for r in hyb)
    res["bgk_fraction_worst"] = min(r["fraction"] for r in bgk)
    res["bgk_fraction_geomean"] = geomean(r["fraction"] for r in bgk)
    res["fraction_worst"] = min(r["fraction"] for r in rows)
    res["hybrid_float32_over_float64"] = {
        str(t): next(r["mlups"] for r in hyb if r["threads_requested"] == t and r["dtype"] == "float32")
        / next(r["mlups"] for r in hyb if r["threads_requested"] == t and r["dtype"] == "float64")
        for t in thread_list}
    res["headline_basis"] = (
        f"over all {len(rows)} configurations (hybrid (default) and BGK x float64/float32 x "
        f"{'/'.join(map(str, thread_list))} threads), box {'x'.join(map(str, shape))} periodic, "
        "random velocity |u| ~ 0.02: fraction = median MLUPS / ceiling, the larger of triad GB/s "
        "counting write-allocate / bytes_per_node and the MLUPS of the D3Q7 pattern kernel (7+4 planes "
        "read, 7 written; + uint8 mask for the hybrid), best of before and after the step rows and of "
        "every round")
    print(f"{'coll':6s} {'dtype':8s} thr {'MLUPS':>7s} {'ceiling':>7s} {'frac':>5s}")
    for r in rows:
        print(f"{r['collision']:6s} {r['dtype']:8s} {r['threads']!s:>3s} {r['mlups']:7.1f} "
              f"{r['ceiling_mlups']:7.1f} {r['fraction']:5.2f}")
    print(f"hybrid fraction worst {res['hybrid_fraction_worst']:.3f} geomean {res['hybrid_fraction_geomean']:.3f}; "
          f"bgk worst {res['bgk_fraction_worst']:.3f}; hybrid f32/f64 {res['hybrid_float32_over_float64']}")
    if violations:
        print("CEILING VIOLATIONS (the ceiling is wrong, do not quote):\n  " + "\n  ".join(violations))
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    if args.step_only:
        return finish(res, quick, "_step" if not quick else "_quick_step")
    res["before_after"] = before_after(shape, min(2, numba.config.NUMBA_NUM_THREADS),
                                       2 if quick else 7)
    mems = [membrane_cost((200, 80, 80) if not quick else (48, 40, 40), 16.0,
                          5 if not quick else 3, 10 if not quick else 2, repeats, scheme)
            for scheme in ("link_flux", "gradient")]
    mem = mems[0]
    res.update(membrane=mem, membrane_bc_ms=mem["membrane_bc_ms"], membrane_gradient=mems[1],
               membrane_bc_ms_gradient=mems[1]["membrane_bc_ms"])
    print(json.dumps(mems), flush=True)
    res["sphere_runtime_vs_error"] = sphere_table((4.0,) if quick else (5.0, 7.5, 10.0))
    print(json.dumps(res["sphere_runtime_vs_error"]), flush=True)
    finish(res, quick, "_quick" if quick else "")


def finish(res, quick, suffix):
    res["load_average_end"] = list(os.getloadavg())
    note = load_note(res["machine"])
    if note:
        res["note"] = note
    out = ROOT / "bench" / "results" / f"transport{suffix}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    print(f"load average start {res['load_average_start']}, end {res['load_average_end']}; wrote {out}")


if __name__ == "__main__":
    main()
