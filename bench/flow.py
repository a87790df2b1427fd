"""Flow-solver benchmark: memory bandwidth, our step's MLUPS, lbmpy's generated kernel, and the
duct's run time against its error -- all in one run.

    .venv/bin/python bench/flow.py            # full (the lead runs it on a quiet machine)
    .venv/bin/python bench/flow.py --quick    # tiny sizes, seconds; writes *_quick files

Writes bench/results/flow.json (flow_quick.json with --quick): ``roofline_fraction`` and
``speedup_vs_lbmpy`` for the best float64 configuration on 2 threads, plus every
configuration's figures; bench/results/flow_duct_error.csv and .png (the run-time/error table).

Bytes per lattice update: our AA kernel reads and writes each of the 19 populations once in
place, 19 * 2 * 8 = 304 B (float64) / 152 B (float32), no write-allocate. lbmpy streams
between two arrays with ordinary stores: 19 * 3 * 8 = 456 B counting the write-allocate read.
Limits (MLUPS) from the bandwidths measured here, in this process:
  limit_rw      = triad bandwidth (counting write-allocate) / (19 * 2 * itemsize)  [the issue's ~137]
  limit_inplace = in-place update bandwidth / (19 * 2 * itemsize)                  [stricter, for AA]
  limit_2buf    = triad bandwidth (counting write-allocate) / (19 * 3 * itemsize)  [lbmpy-type kernels]
``roofline_fraction`` divides by limit_rw; ``roofline_fraction_inplace`` by limit_inplace.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import sys
import time
from pathlib import Path

import numba
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from flow_lbm.geometry import duct, square_duct_flow_rate  # noqa: E402
from flow_lbm.solver import FlowSolver  # noqa: E402
from _stream import bandwidth, times  # noqa: E402

RESULTS = ROOT / "bench" / "results"
Q = 19


# ----------------------------------------------------------------------------- bandwidth
def median_time(fn, repeats):
    return float(np.median(times(fn, repeats)))


# ----------------------------------------------------------------------------- our kernel
def our_mlups(case, shape, dtype, threads, collision, steps, repeats):
    if case == "duct":
        d = duct(shape[1], shape[0], 0.25)
        s = FlowSolver(d.shape, 0.8, collision, dtype=dtype, boundary_links=d.links, periodic=d.periodic,
                       body_force=(1e-6, 0, 0), threads=threads)
    else:
        s = FlowSolver(shape, 0.8, collision, dtype=dtype, threads=threads)
    s.step(2)  # compile / load from cache
    t = median_time(lambda: s.step(steps), repeats)
    mlups = s.lattice_updates_per_step * steps / t / 1e6
    s.check_finite()
    del s
    return mlups


# ----------------------------------------------------------------------------- lbmpy
def lbmpy_kernel(shape, dtype, threads, omega):
    """lbmpy 2.0's D3Q19 TRT kernel in its fair configuration (lbmpy's fastest CPU set-up):
    compressible, cse_global, fzyx layout, AVX-512 SIMD, OpenMP, inner stride one, 64-byte
    aligned arrays, pull streaming between two fields. Returns (callable step, info)."""
    import pystencils as ps
    from lbmpy import LBMConfig, LBMOptimisation, LBStencil, Method, Stencil
    from lbmpy.creationfunctions import create_lb_ast
    from lbmpy.relaxationrates import relaxation_rate_from_magic_number

    dt = "float64" if dtype == np.float64 else "float32"
    lbm_config = LBMConfig(stencil=LBStencil(Stencil.D3Q19), method=Method.TRT,
                           relaxation_rates=[omega, relaxation_rate_from_magic_number(omega)], compressible=True)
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
    return step, {"build_s": build, "target": str(ps.Target.auto_cpu())}


def lbmpy_mlups(shape, dtype, threads, steps, repeats, omega=1 / 0.8):
    step, info = lbmpy_kernel(shape, dtype, threads, omega)
    t = median_time(lambda: step(steps), repeats)
    return int(np.prod(shape)) * steps / t / 1e6, info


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
def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help="tiny sizes (in cache: figures meaningless), lbmpy on the box only; results *_quick.*")
    ap.add_argument("--no-lbmpy", action="store_true", help="skip lbmpy (not installed)")
    args = ap.parse_args(argv)
    quick = args.quick
    suffix = "_quick" if quick else ""
    RESULTS.mkdir(parents=True, exist_ok=True)
    max_threads = numba.config.NUMBA_NUM_THREADS
    thread_list = sorted({1, min(2, max_threads)})
    repeats = 3 if quick else 7

    out = {"quick": quick, "machine": {"platform": platform.platform(), "cpus": os.cpu_count(),
                                       "numba_threads": max_threads, "numba": numba.__version__}}
    # 1. bandwidth
    nbw = 2**20 if quick else 2**26  # full: 3 x 512 MiB arrays, far beyond the last-level cache
    bw = {t: bandwidth(nbw, t, repeats) for t in thread_list}
    out["bandwidth"] = list(bw.values())
    for t, b in bw.items():
        print(f"bandwidth {t} thread(s): copy {b['copy_GBs']:.1f} GB/s, triad {b['triad_GBs']:.1f} "
              f"({b['triad_GBs_with_write_allocate']:.1f} with write-allocate), in place {b['inplace_GBs']:.1f}")

    # 2. configurations
    if quick:
        cases = {"box128": ("box", (16, 16, 16)), "duct200x80x80": ("duct", (24, 12, 12))}
        steps = 4
    else:
        cases = {"box128": ("box", (128, 128, 128)), "duct200x80x80": ("duct", (200, 80, 80)),
                 "box200": ("box", (200, 200, 200))}
        steps = 10
    configs = []
    have_lbmpy = not args.no_lbmpy
    if have_lbmpy:
        try:
            import lbmpy  # noqa: F401
        except ImportError:
            print("lbmpy not installed: skipping it (pip install 'lbmpy==2.0.*' 'pystencils==2.0.*' py-cpuinfo)")
            have_lbmpy = False
    for name, (kind, shape) in cases.items():
        for dtype in (np.float64, np.float32):
            item = np.dtype(dtype).itemsize
            for t in thread_list:
                if name == "box200" and t == 1:
                    continue
                b = bw[t]
                lim_rw = b["triad_GBs_with_write_allocate"] * 1e9 / (Q * 2 * item) / 1e6
                lim_in = b["inplace_GBs"] * 1e9 / (Q * 2 * item) / 1e6
                lim_2b = b["triad_GBs_with_write_allocate"] * 1e9 / (Q * 3 * item) / 1e6
                rec = {"case": name, "shape": list(shape), "dtype": np.dtype(dtype).name, "threads": t,
                       "bytes_per_update": Q * 2 * item, "limit_rw_mlups": lim_rw,
                       "limit_inplace_mlups": lim_in, "limit_two_buffer_mlups": lim_2b}
                for coll in ("trt", "bgk"):
                    m = our_mlups(kind, shape, dtype, t, coll, steps, repeats)
                    rec[f"ours_{coll}_mlups"] = m
                rec["ours_mlups"] = rec["ours_trt_mlups"]
                rec["roofline_fraction"] = rec["ours_mlups"] / lim_rw
                rec["roofline_fraction_inplace"] = rec["ours_mlups"] / lim_in
                if have_lbmpy and name != "box200" and not (quick and name != "box128"):
                    lshape = shape  # lbmpy runs a periodic-box kernel (bulk only) of the same size
                    lm, info = lbmpy_mlups(lshape, dtype, t, steps, repeats)
                    rec.update({"lbmpy_trt_mlups": lm, "lbmpy_bytes_per_update": Q * 3 * item,
                                "lbmpy_build_s": info["build_s"], "lbmpy_target": info["target"],
                                "speedup_vs_lbmpy": rec["ours_mlups"] / lm})
                configs.append(rec)
                print(f"{name:14s} {rec['dtype']:8s} {t} thr: ours TRT {rec['ours_trt_mlups']:7.1f} "
                      f"BGK {rec['ours_bgk_mlups']:7.1f} MLUPS, limit {lim_rw:6.1f} (rw) / {lim_in:6.1f} (in place), "
                      f"fraction {rec['roofline_fraction']:.2f}"
                      + (f", lbmpy {rec['lbmpy_trt_mlups']:6.1f}, ours/lbmpy {rec['speedup_vs_lbmpy']:.2f}"
                         if "lbmpy_trt_mlups" in rec else ""))
    out["configurations"] = configs
    best = [c for c in configs if c["dtype"] == "float64" and c["threads"] == max(thread_list)
            and "speedup_vs_lbmpy" in c]
    if not best:
        best = [c for c in configs if c["dtype"] == "float64" and c["threads"] == max(thread_list)]
    best = max(best, key=lambda c: c["ours_mlups"])
    out["best_float64"] = {k: best[k] for k in ("case", "threads", "ours_mlups", "limit_rw_mlups",
                                                 "limit_inplace_mlups", "roofline_fraction",
                                                 "roofline_fraction_inplace") if k in best}
    out["roofline_fraction"] = best["roofline_fraction"]
    out["roofline_fraction_inplace"] = best["roofline_fraction_inplace"]
    out["speedup_vs_lbmpy"] = best.get("speedup_vs_lbmpy")

    # 3. duct: run time against error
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

    json_path = RESULTS / f"flow{suffix}.json"
    json_path.write_text(json.dumps(out, indent=2))
    print(f"roofline_fraction {out['roofline_fraction']:.3f} (in place {out['roofline_fraction_inplace']:.3f}), "
          f"speedup_vs_lbmpy {out['speedup_vs_lbmpy']}")
    print(f"wrote {json_path}, {csv_path}")


if __name__ == "__main__":
    main()
