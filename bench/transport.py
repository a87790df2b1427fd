"""Transport solver benchmark: D3Q7 step MLUPS beside a measured bandwidth ceiling, the cost of
the membrane condition, and run time against error for the sphere-uptake case.

Usage::

    .venv/bin/python bench/transport.py            # full (quiet machine)
    .venv/bin/python bench/transport.py --quick    # seconds, smoke test

Writes bench/results/transport.json (``--quick``: bench/results/transport_quick.json) with
``roofline_fraction`` (hybrid... see ``roofline_basis``) and ``membrane_bc_ms``.

Bandwidth ceiling: a STREAM-like triad ``a = b + s c`` in the same process and thread count;
its rate counts 4 streams (the write-allocate read included). The D3Q7 two-buffer pull step
moves per node 7 reads + 7 writes (+ 7 write-allocate reads) of populations plus 3 velocity
components and 1 relaxation time read: ``(21 + 4) * itemsize`` bytes (200 B in float64).
The hybrid kernel pulls c(t+1) one x-slice ahead in the same pass (a per-thread ring buffer in
cache) and takes c(t) from the planes it reads, so it moves the same streams plus a uint8 mask.

``before_after`` (full mode, and ``--quick``) times, in the same process and interleaved, the
former step sequence (separate density pass + two c fields for the hybrid scheme, a full serial
finiteness check after every ``step()`` call) against the current one, for ``step(1)`` calls (the
coupler's pattern) and ``step(10)``: compare the ratios, the machine may be shared.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numba
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from transport_lbm.meshes import octasphere  # noqa: E402
from transport_lbm.solver import TransportSolver  # noqa: E402
from _stream import bandwidth, times  # noqa: E402


def _median_time(fn, repeats):
    return float(np.median(times(fn, repeats)))


def triad_gbs(n, dtype, repeats):
    """Triad bandwidth counting write-allocate, GB/s (see bench/_stream.py)."""
    return bandwidth(n, numba.get_num_threads(), repeats, dtype)["triad_GBs_with_write_allocate"]


def step_mlups(shape, collision, dtype, steps, repeats):
    s = TransportSolver(shape, 0.05, collision=collision, dtype=dtype, check_interval=0)
    rng = np.random.default_rng(1)
    s.set_velocity(0.02 * rng.standard_normal((3,) + shape))
    s.set_concentration(1.0)
    s.step(2)
    t = _median_time(lambda: s.step(steps), repeats)
    return np.prod(shape) * steps / t / 1e6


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
            for _ in range(repeats):
                for tag, f in funcs.items():
                    t = time.perf_counter()
                    for _ in range(max(1, calls // n)):
                        f()
                    best[tag] = min(best[tag], (time.perf_counter() - t) / (max(1, calls // n) * n))
            row = {"collision": coll, "steps_per_call": n, "threads": threads,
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
    args = ap.parse_args(argv)
    quick = args.quick
    shape = (40, 16, 16) if quick else (200, 80, 80)
    steps, repeats = (2, 2) if quick else (20, 5)
    res = {"shape": shape, "quick": quick, "threads_available": numba.config.NUMBA_NUM_THREADS,
           "step": []}
    for threads in (1, 2):
        if threads > numba.config.NUMBA_NUM_THREADS:
            continue
        numba.set_num_threads(threads)
        for dtype in (np.float64, np.float32):
            bw = triad_gbs(2_000_000 if quick else int(np.prod(shape)) * 8, dtype, repeats)
            item = np.dtype(dtype).itemsize
            ceiling = bw * 1e9 / (25 * item) / 1e6
            for coll in ("bgk", "hybrid"):
                m = step_mlups(shape, coll, dtype, steps, repeats)
                row = {"threads": threads, "dtype": np.dtype(dtype).name, "collision": coll,
                       "mlups": m, "triad_gbs": bw, "ceiling_mlups": ceiling,
                       "fraction": m / ceiling}
                res["step"].append(row)
                print(json.dumps(row), flush=True)
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    ref = [r for r in res["step"] if r["threads"] == min(2, numba.config.NUMBA_NUM_THREADS)
           and r["dtype"] == "float64"]
    res["roofline_fraction"] = max(r["fraction"] for r in ref if r["collision"] == "bgk")
    res["roofline_fraction_hybrid"] = max(r["fraction"] for r in ref if r["collision"] == "hybrid")
    res["before_after"] = before_after(shape, min(2, numba.config.NUMBA_NUM_THREADS),
                                       2 if quick else 7)
    res["roofline_basis"] = ("D3Q7 BGK step, float64, 2 threads, MLUPS / (triad GB/s / 200 B); "
                             "hybrid given separately")
    mems = [membrane_cost((200, 80, 80) if not quick else (48, 40, 40), 16.0,
                          5 if not quick else 3, 10 if not quick else 2, repeats, scheme)
            for scheme in ("link_flux", "gradient")]
    mem = mems[0]
    res.update(membrane=mem, membrane_bc_ms=mem["membrane_bc_ms"], membrane_gradient=mems[1],
               membrane_bc_ms_gradient=mems[1]["membrane_bc_ms"])
    print(json.dumps(mems), flush=True)
    res["sphere_runtime_vs_error"] = sphere_table((4.0,) if quick else (5.0, 7.5, 10.0))
    print(json.dumps(res["sphere_runtime_vs_error"]), flush=True)
    out = ROOT / "bench" / "results" / ("transport_quick.json" if quick else "transport.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
