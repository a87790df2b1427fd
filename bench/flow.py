"""Flow-solver benchmark: our D3Q19 step against lbmpy's generated kernel, each beside the
memory-bandwidth ceiling of its own access pattern, and the duct's run time against its error --
all measured in one process.

    .venv/bin/python bench/flow.py            # full (figures to quote need a quiet machine)
    .venv/bin/python bench/flow.py --quick    # tiny sizes (in cache), seconds; *_quick files

Configurations: box 128^3 (periodic) and duct 200 x 80 x 80 (Bouzidi walls at offset 0.25,
periodic along x, body force) x TRT and BGK x float64 and float32 x 1 and 2 threads. For each,
our step and lbmpy 2.0's kernel (TRT, or SRT beside our BGK; the fair configuration of
shared/reference/PEERS.md: a periodic box of the same size, kernel only) are timed interleaved
(ours, lbmpy, ours, lbmpy, ...), ``repeats`` rounds of ``steps`` steps; MLUPS are medians, the
ratio ``speedup_vs_lbmpy`` is the median of the per-round ratios.

Ceilings (bench/_stream.py, same thread count and dtype, the best of the measurements before
and after the kernels, planes of 2 Mi nodes), each the larger of a one-array
STREAM estimate and a pattern kernel with the same 19 plane streams and trivial arithmetic (the
latter also timed in every round of every configuration over as many nodes and as many passes
in a row as the kernels' steps, the two-buffer pattern swapping its planes like a step: a working
set that fits in the last-level cache is then in it for kernel and ceiling alike):

* ours, the AA kernel (the populations updated in place, no write-allocate):
  ``limit_inplace_mlups = max(in-place GB/s / (19 * 2 * itemsize), inplace19 MLUPS)``
  (304 B per update in float64);
* lbmpy (pull between two arrays with ordinary stores, which pay the write-allocate read):
  ``limit_two_buffer_mlups = max(triad GB/s counting write-allocate / (19 * 3 * itemsize),
  copy19 MLUPS)`` (456 B per update in float64).

A best-round figure above its ceiling is listed under ``ceiling_violations`` (the ceiling is then
wrong and the run is not to be quoted). Headlines are over every configuration, never the best:
``speedup_vs_lbmpy_geomean`` / ``_worst``, ``inplace_fraction_geomean`` / ``_worst``, with the
full table in ``configurations``; ``cpu_model`` and the load average (start and end) are recorded.
Writes bench/results/flow.json (flow_quick.json with --quick), flow_duct_error.csv and .png.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import sys
import time
from pathlib import Path

import numba
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import flow_lbm.solver as _flow_solver  # noqa: E402
from flow_lbm.geometry import duct, square_duct_flow_rate  # noqa: E402
from flow_lbm.solver import FlowSolver  # noqa: E402
from _stream import (Pattern, ThreadProbe, bandwidth, best_of, geomean, load_note, machine, pattern_ceilings,  # noqa: E402,F401
                     times)

RESULTS = ROOT / "bench" / "results"
Q = 19
TAU = 0.8
PROBE = ThreadProbe(_flow_solver)


def median_time(fn, repeats):
    return float(np.median(times(fn, repeats)))


# ----------------------------------------------------------------------------- our kernel
def our_solver(case, shape, dtype, threads, collision):
    """Our solver for one configuration, warmed up (kernels compiled or loaded from cache)."""
    if case == "duct":
        d = duct(shape[1], shape[0], 0.25)
        s = FlowSolver(d.shape, TAU, collision, dtype=dtype, boundary_links=d.links, periodic=d.periodic,
                       body_force=(1e-6, 0, 0), threads=threads)
    else:
        s = FlowSolver(shape, TAU, collision, dtype=dtype, threads=threads)
    s.step(2)
    return s


# ----------------------------------------------------------------------------- lbmpy
def lbmpy_kernel(shape, dtype, threads, method, omega=1 / TAU):
    """lbmpy 2.0's D3Q19 kernel in its fair configuration (see shared/reference/PEERS.md):
    TRT (magic number 3/16) or SRT, compressible, cse_global, fzyx layout, SIMD (the best target
    pystencils finds), OpenMP with ``threads`` threads, inner stride one, 64-byte aligned
    arrays, pull streaming between two fields. Returns (callable step(n), info)."""
    import pystencils as ps
    from lbmpy import LBMConfig, LBMOptimisation, LBStencil, Method, Stencil
    from lbmpy.creationfunctions import create_lb_ast
    from lbmpy.relaxationrates import relaxation_rate_from_magic_number

    dt = "float64" if dtype == np.float64 else "float32"
    if method == "trt":
        lbm_config = LBMConfig(stencil=LBStencil(Stencil.D3Q19), method=Method.TRT,
                               relaxation_rates=[omega, relaxation_rate_from_magic_number(omega)],
                               compressible=True)
    else:
        lbm_config = LBMConfig(stencil=LBStencil(Stencil.D3Q19), method=Method.SRT,
                               relaxation_rate=omega, compressible=True)
    opt = LBMOptimisation(cse_global=True, field_layout="fzyx", field_size=tuple(shape))
    cfg = ps.CreateKernelConfig(target=ps.Target.auto_cpu(), default_dtype=dt)
    cfg.cpu.openmp.enable = True
    cfg.cpu.openmp.num_threads = int(threads)
    cfg.cpu.vectorize.enable = True
    cfg.cpu.vectorize.assume_inner_stride_one = True
    t0 = time.perf_counter()
    ast = create_lb_ast(lbm_config=lbm_config, lbm_optimisation=opt, config=cfg)
    kernel = ast.compile()
    build = time.perf_counter() - t0

    def aligned(shape4):
        n = int(np.prod(shape4))
        item = np.dtype(dtype).itemsize
        raw = np.zeros(n + 64 // item, dtype=dtype)
        off = (-raw.ctypes.data % 64) // item
        return raw[off:off + n].reshape(shape4)

    nx, ny, nz = shape
    # fzyx: f slowest, x fastest; numpy view indexed (x, y, z, f)
    src = aligned((Q, nz + 2, ny + 2, nx + 2)).transpose(3, 2, 1, 0)
    dst = aligned((Q, nz + 2, ny + 2, nx + 2)).transpose(3, 2, 1, 0)
    w = np.array([1 / 3] + [1 / 18] * 6 + [1 / 36] * 12, dtype=dtype)
    src[...] = w
    dst[...] = w
    bufs = [src, dst]

    def step(n):
        for _ in range(n):
            kernel(src=bufs[0], dst=bufs[1])
            bufs.reverse()

    step(2)
    assert np.isfinite(bufs[0][1:-1, 1:-1, 1:-1]).all()
    return step, {"build_s": build, "target": str(ps.Target.auto_cpu()), "omp_threads": int(threads),
                  "method": "TRT" if method == "trt" else "SRT"}


def have_lbmpy():
    try:
        import lbmpy  # noqa: F401
        import pystencils  # noqa: F401
    except ImportError:
        return False
    return True


# ----------------------------------------------------------------------------- one configuration
def measure(case, shape, dtype, threads, collision, steps, repeats, with_lbmpy):
    """Our step and lbmpy's, interleaved, for one configuration: medians, bests, per-round ratio;
    each round also times ``steps`` passes of the in-place and two-buffer 19-plane patterns over
    as many nodes (so that load on a shared machine, and the last-level cache, hit the kernels and
    their ceilings alike)."""
    numba.set_num_threads(threads)
    s = our_solver(case, shape, dtype, threads, collision)
    nodes = s.lattice_updates_per_step
    lb_step = info = None
    if with_lbmpy:
        lb_step, info = lbmpy_kernel(shape, dtype, threads, collision)
        lb_nodes = int(np.prod(shape))
    pats = [Pattern(name, int(np.prod(shape)), dtype) for name in ("inplace19", "copy19")]
    pat_mlups = {p.name: [] for p in pats}
    PROBE.take()
    t_ours, t_lb = [], []
    for _ in range(repeats):
        numba.set_num_threads(threads)
        t0 = time.perf_counter()
        s.step(steps)
        t_ours.append(time.perf_counter() - t0)
        if lb_step is not None:
            t0 = time.perf_counter()
            lb_step(steps)
            t_lb.append(time.perf_counter() - t0)
        for p in pats:
            pat_mlups[p.name].append(p.mlups(steps))
    ran = PROBE.take() or [numba.get_num_threads()]
    s.check_finite()
    del s, pats
    ours = [nodes * steps / t / 1e6 for t in t_ours]
    rec = {"case": case, "shape": list(shape), "collision": collision, "dtype": np.dtype(dtype).name,
           "threads_requested": threads, "threads": ran[0] if len(ran) == 1 else ran,
           "updates_per_step": int(nodes), "steps": steps, "repeats": repeats,
           "ours_mlups": float(np.median(ours)), "ours_mlups_best": float(max(ours)),
           "rounds_inplace19_mlups_best": max(pat_mlups["inplace19"]),
           "rounds_copy19_mlups_best": max(pat_mlups["copy19"])}
    if lb_step is not None:
        lb = [lb_nodes * steps / t / 1e6 for t in t_lb]
        rec.update({"lbmpy_method": info["method"], "lbmpy_mlups": float(np.median(lb)),
                    "lbmpy_mlups_best": float(max(lb)), "lbmpy_threads": info["omp_threads"],
                    "lbmpy_target": info["target"], "lbmpy_build_s": info["build_s"],
                    "speedup_vs_lbmpy": float(np.median(np.array(ours) / np.array(lb)))})
    return rec


# ----------------------------------------------------------------------------- duct error table
def duct_error(n, offset, collision, tau, threads, u_max=0.02, decay=3.0):
    d = duct(n, 2, offset)
    nu = (tau - 0.5) / 3
    a = d.half_width
    G = u_max / (0.2947 * a * a / nu)
    exact = d.profile(G, nu)
    s = FlowSolver(d.shape, tau, collision, boundary_links=d.links, periodic=d.periodic,
                   body_force=(G, 0, 0), threads=threads)
    zero = np.zeros(d.shape)
    s.initialize(1.0, np.stack([np.broadcast_to(exact, d.shape), zero, zero]))
    s.step(2)
    steps = int(np.ceil(decay * a * a / nu))
    steps += steps % 2
    t0 = time.perf_counter()
    s.step(steps)
    wall = time.perf_counter() - t0
    u = s.velocity()[0].mean(axis=0)
    l2 = float(np.sqrt(((u - exact) ** 2).sum() / (exact**2).sum()))
    Q_ = float((d.quadrature() * u).sum())
    q_err = abs(Q_ - square_duct_flow_rate(a, G, nu)) / square_duct_flow_rate(a, G, nu)
    return {"n": n, "offset": offset, "collision": collision, "tau": tau, "steps": steps,
            "wall_s": wall, "l2_error": l2, "flow_rate_error": q_err}


# ----------------------------------------------------------------------------- main
def ceilings(rec, bw, pat):
    """Ceilings of both access patterns for ``rec``'s dtype and threads (the larger of the
    one-array STREAM estimate and the 19-plane pattern), fractions, and violations."""
    item = np.dtype(rec["dtype"]).itemsize
    in_stream = bw["inplace_GBs"] * 1e9 / (Q * 2 * item) / 1e6
    tb_stream = bw["triad_GBs_with_write_allocate"] * 1e9 / (Q * 3 * item) / 1e6
    lim_in = max(in_stream, pat["inplace19_mlups"], rec["rounds_inplace19_mlups_best"])
    lim_2b = max(tb_stream, pat["copy19_mlups"], rec["rounds_copy19_mlups_best"])
    rec.update({"bytes_per_update": Q * 2 * item, "limit_inplace_mlups": lim_in,
                "limit_inplace_stream_mlups": in_stream, "limit_inplace_19planes_mlups": max(pat["inplace19_mlups"], rec["rounds_inplace19_mlups_best"]),
                "inplace_fraction": rec["ours_mlups"] / lim_in, "limit_two_buffer_mlups": lim_2b,
                "limit_two_buffer_stream_mlups": tb_stream, "limit_two_buffer_19planes_mlups": max(pat["copy19_mlups"], rec["rounds_copy19_mlups_best"])})
    bad = []
    if rec["ours_mlups_best"] > lim_in:
        bad.append(f"ours {rec['ours_mlups_best']:.1f} > in-place limit {lim_in:.1f}")
    if "lbmpy_mlups" in rec:
        rec.update({"lbmpy_bytes_per_update": Q * 3 * item,
                    "lbmpy_two_buffer_fraction": rec["lbmpy_mlups"] / lim_2b})
        if rec["lbmpy_mlups_best"] > lim_2b:
            bad.append(f"lbmpy {rec['lbmpy_mlups_best']:.1f} > two-buffer limit {lim_2b:.1f}")
    return bad


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="tiny sizes (in cache: figures meaningless); results *_quick.*")
    ap.add_argument("--no-lbmpy", action="store_true", help="skip lbmpy")
    ap.add_argument("--no-duct-error", action="store_true", help="skip the duct run-time/error table")
    args = ap.parse_args(argv)
    quick = args.quick
    suffix = "_quick" if quick else ""
    RESULTS.mkdir(parents=True, exist_ok=True)
    max_threads = numba.config.NUMBA_NUM_THREADS
    thread_list = sorted({1, min(2, max_threads)})
    repeats = 3 if quick else 7
    with_lbmpy = not args.no_lbmpy and have_lbmpy()
    if not args.no_lbmpy and not with_lbmpy:
        print("lbmpy not installed: skipping it (pip install -e '.[bench]')")

    info = machine()
    out = {"quick": quick, "cpu_model": info["cpu_model"], "machine": info,
           "load_average_start": info["load_average"]}
    print(f"cpu {info['cpu_model']} ({info['cpus']} cpus), load average {info['load_average']}")
    # 1. bandwidth, before the kernels (and again after them: the ceiling is the best of both)
    nbw = 2**20 if quick else 2**25  # full: 256 MiB per array (3 of them for the triad)
    npl = 2**14 if quick else 2**21  # full: 19 planes of 2 Mi nodes, 304 MiB in float64
    dtypes = (np.float64, np.float32)

    def measure_ceilings():
        return ({t: bandwidth(nbw, t, repeats) for t in thread_list},
                {(t, np.dtype(d).name): pattern_ceilings(npl, t, repeats, d) for t in thread_list for d in dtypes})

    bw0, pat0 = measure_ceilings()

    # 2. configurations
    if quick:
        cases = {"box": (16, 16, 16), "duct": (24, 12, 12)}
        steps = 4
    else:
        cases = {"box": (128, 128, 128), "duct": (200, 80, 80)}
        steps = 10
    configs = []
    for case, shape in cases.items():
        for dtype in dtypes:
            for t in thread_list:
                for coll in ("trt", "bgk"):
                    configs.append(measure(case, shape, dtype, t, coll, steps, repeats, with_lbmpy))
                    r = configs[-1]
                    print(f"{case:5s} {str(tuple(shape)):16s} {coll} {r['dtype']:8s} {r['threads']} thr: "
                          f"ours {r['ours_mlups']:7.1f} MLUPS"
                          + (f", lbmpy {r['lbmpy_method']} {r['lbmpy_mlups']:7.1f}, ratio {r['speedup_vs_lbmpy']:.2f}"
                             if "lbmpy_mlups" in r else ""), flush=True)
    bw1, pat1 = measure_ceilings()
    bw = {t: best_of(bw0[t], bw1[t]) for t in thread_list}
    pat = {k: best_of(pat0[k], pat1[k]) for k in pat0}
    out["bandwidth_runs"] = {"before": list(bw0.values()), "after": list(bw1.values())}
    out["bandwidth"] = list(bw.values())
    out["pattern_ceilings_runs"] = {"before": list(pat0.values()), "after": list(pat1.values())}
    out["pattern_ceilings"] = list(pat.values())
    for t, b in bw.items():
        print(f"bandwidth {t} thread(s): in place {b['inplace_GBs']:.1f} GB/s, triad {b['triad_GBs']:.1f} "
              f"({b['triad_GBs_with_write_allocate']:.1f} with write-allocate), copy {b['copy_GBs']:.1f}")
    for p in pat.values():
        print(f"19-plane patterns {p['threads']} thread(s) {p['dtype']}: in place {p['inplace19_mlups']:.1f} MLUPS "
              f"({p['inplace19_GBs']:.1f} GB/s), two-buffer {p['copy19_mlups']:.1f} MLUPS ({p['copy19_GBs']:.1f} GB/s)")
    violations = []
    for r in configs:
        for v in ceilings(r, bw[r["threads_requested"]], pat[(r["threads_requested"], r["dtype"])]):
            violations.append(f"{r['case']} {r['collision']} {r['dtype']} {r['threads']} thr: {v}")
    out["configurations"] = configs
    out["ceiling_violations"] = violations
    wrong_threads = [r for r in configs if r["threads"] != r["threads_requested"]]
    out["thread_mismatches"] = len(wrong_threads)

    # headlines over every configuration
    frac = [r["inplace_fraction"] for r in configs]
    out["inplace_fraction_geomean"] = geomean(frac)
    out["inplace_fraction_worst"] = min(frac)
    worst = min(configs, key=lambda r: r["inplace_fraction"])
    out["inplace_fraction_worst_config"] = {k: worst[k] for k in ("case", "collision", "dtype", "threads")}
    if with_lbmpy:
        ratio = [r["speedup_vs_lbmpy"] for r in configs]
        out["speedup_vs_lbmpy_geomean"] = geomean(ratio)
        out["speedup_vs_lbmpy_worst"] = min(ratio)
        worst = min(configs, key=lambda r: r["speedup_vs_lbmpy"])
        out["speedup_vs_lbmpy_worst_config"] = {k: worst[k] for k in ("case", "collision", "dtype", "threads")}
        out["lbmpy_two_buffer_fraction_geomean"] = geomean(r["lbmpy_two_buffer_fraction"] for r in configs)
    out["headline_basis"] = (
        f"over all {len(configs)} configurations (box/duct x TRT/BGK x float64/float32 x "
        f"{'/'.join(map(str, thread_list))} threads): inplace_fraction = our median MLUPS / "
        "in-place limit (the larger of in-place STREAM GB/s / (19*2*itemsize) and the 19-plane in-place "
        "pattern's MLUPS, best of before and after the kernels and of every round); speedup_vs_lbmpy = median over interleaved rounds of "
        "ours / lbmpy (TRT beside TRT, SRT beside BGK; lbmpy on a periodic box of the same size)")
    print(f"{'case':5s} {'coll':4s} {'dtype':8s} thr {'ours':>7s} {'limit':>7s} {'frac':>5s} "
          f"{'lbmpy':>7s} {'ratio':>5s}")
    for r in configs:
        print(f"{r['case']:5s} {r['collision']:4s} {r['dtype']:8s} {r['threads']!s:>3s} {r['ours_mlups']:7.1f} "
              f"{r['limit_inplace_mlups']:7.1f} {r['inplace_fraction']:5.2f} "
              + (f"{r['lbmpy_mlups']:7.1f} {r['speedup_vs_lbmpy']:5.2f}" if "lbmpy_mlups" in r else ""))

    # 3. duct: run time against error
    if not args.no_duct_error:
        ns = (8,) if quick else (8, 16, 32, 64)
        rows = []
        for coll, tau in (("trt", 1.0), ("bgk", 0.8)):
            for offset in (0.25, 0.5):
                for n in ns:
                    r = duct_error(n, offset, coll, tau, max(thread_list))
                    rows.append(r)
                    print(f"duct n={n:3d} offset={offset} {coll}: {r['steps']:6d} steps {r['wall_s']:8.2f} s "
                          f"L2 {r['l2_error']:.3e} flow rate {r['flow_rate_error']:.2e}")
        out["duct_error"] = rows
        write_duct_error(rows, suffix)

    out["load_average_end"] = list(os.getloadavg())
    note = load_note(info)
    if note:
        out["note"] = note
    json_path = RESULTS / f"flow{suffix}.json"
    json_path.write_text(json.dumps(out, indent=2))
    print(f"inplace_fraction geomean {out['inplace_fraction_geomean']:.3f} worst {out['inplace_fraction_worst']:.3f}"
          + (f"; speedup_vs_lbmpy geomean {out['speedup_vs_lbmpy_geomean']:.3f} worst "
             f"{out['speedup_vs_lbmpy_worst']:.3f}" if with_lbmpy else ""))
    if violations:
        print("CEILING VIOLATIONS (the ceiling is wrong, do not quote):\n  " + "\n  ".join(violations)
              + ("\n  (--quick: tiny in-cache sizes, expected)" if quick else ""))
    if wrong_threads:
        print(f"{len(wrong_threads)} configurations ran on another thread count than requested")
    print(f"load average start {out['load_average_start']}, end {out['load_average_end']}; wrote {json_path}")


def write_duct_error(rows, suffix):
    csv_path = RESULTS / f"flow_duct_error{suffix}.csv"
    with open(csv_path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(6, 4.5))
        for coll in ("trt", "bgk"):
            for offset in (0.25, 0.5):
                rr = [r for r in rows if r["collision"] == coll and r["offset"] == offset]
                ax.loglog([r["wall_s"] for r in rr], [r["l2_error"] for r in rr], "o-",
                          label=f"{coll.upper()}, wall offset {offset}")
                for r in rr:
                    ax.annotate(str(r["n"]), (r["wall_s"], r["l2_error"]), fontsize=7)
        ax.set_xlabel("wall time to steady state [s]")
        ax.set_ylabel("relative L2 error vs series")
        ax.set_title("square duct, Bouzidi walls (labels: nodes across)")
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(RESULTS / f"flow_duct_error{suffix}.png", dpi=120)
    except ImportError:
        print("matplotlib missing: no plot")
    print(f"wrote {csv_path}")


if __name__ == "__main__":
    main()
