"""Cost of the coupled flow's viscosity-contrast update per step, on the membrane's box only
against the full-lattice computation it replaced (issue 10 point 5).

The scene of ``bench/coupled.py`` at 80 across (cross-slot, arms 1.5 l: a 200 x 80 x 200
lattice) with its 4098-node cell (radius 16, octahedron refinement 5), viscosity ratio 5.
Each round moves the cell by a fraction of a lattice spacing (so the box moves, as in a run)
and times

* ``full``: what ``FlowParticipant._contrast`` did before: :func:`runtime.geometry.inside_flags`
  over the lattice, ``np.where(inside, tau_in, tau_out)`` into the tau field and
  ``FlowSolver.set_tau`` (a copy and a check over the lattice);
* ``box``: ``FlowParticipant._contrast`` now: the previous box reset, the flags and tau of the
  current box (:func:`runtime.geometry.inside_flags_box`, numba kernels);

with the tau field of both checked equal after every round. Medians of ``--repeats`` rounds;
one numba thread (the kernels are serial).

    .venv/bin/python bench/contrast.py              # writes bench/results/contrast.json
    .venv/bin/python bench/contrast.py --quick      # 40 across, 1026-node cell; _quick.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "bench" / "results"
SIZES = {80: (16.0, 5), 40: (8.0, 4)}  # resolution -> (radius, refinement), as bench/coupled.py


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="40 across, 1026-node cell")
    ap.add_argument("--repeats", type=int, default=None)
    args = ap.parse_args(argv)
    from runtime.geometry import inside_flags
    from flow_lbm.participant import FlowParticipant
    from membrane_fem.mesh import octahedron_sphere

    n = 40 if args.quick else 80
    repeats = args.repeats or (10 if args.quick else 20)
    radius, refinement = SIZES[n]
    u, ratio = 0.025, 5.0
    tau = 0.5 + 3 * u * n / 40.0
    p = FlowParticipant({"scene": "crossslot", "resolution": n, "arm_length": 1.5, "u_mean": u,
                         "tau": tau, "viscosity_ratio": ratio, "threads": 1})
    p.solver = s = p._build(1)
    x0, tri = octahedron_sphere(refinement, radius, (0.0, 0.0, 0.0))
    p.triangles, p.inside, p.tau_field, p.contrast_box = tri, None, None, None
    shape = p.shape
    center = np.array([0.5 * p._cs.m + radius, 0.5 * (shape[1] - 1), 0.5 * (shape[2] - 1) + 0.5])
    tau_in = 0.5 + ratio * (tau - 0.5)
    field = np.full(shape, tau)
    ref = p._build(1)

    def full(x):
        inside = inside_flags(x, tri, shape)
        np.copyto(field, np.where(inside, tau_in, tau))
        ref.set_tau(field)

    def box(x):
        p._contrast(x)

    times = {"full": [], "box": []}
    for r in range(repeats + 2):  # two warm-up rounds (compilation / cache load)
        x = x0 + center + np.array([0.37 * r, 0.05 * r, -0.11 * r])
        for name, fn in (("full", full), ("box", box)):
            t0 = time.perf_counter()
            fn(x)
            if r >= 2:
                times[name].append(time.perf_counter() - t0)
        if not np.array_equal(s.tau_field, ref.tau_field):
            raise AssertionError(f"round {r}: the box update differs from the full computation")
    res = {"quick": args.quick, "resolution": n, "lattice_shape": list(shape),
           "lattice_nodes": int(np.prod(shape)), "membrane_nodes": int(x0.shape[0]),
           "radius": radius, "viscosity_ratio": ratio, "repeats": repeats,
           "box_nodes": int(np.prod([b - a for a, b in p.contrast_box])),
           "full_s": float(np.median(times["full"])), "box_s": float(np.median(times["box"])),
           "full_best_s": float(min(times["full"])), "box_best_s": float(min(times["box"]))}
    res["speedup"] = res["full_s"] / res["box_s"]
    from _stream import machine

    res["machine"] = machine()
    res["cpu_model"] = res["machine"]["cpu_model"]
    RESULTS.mkdir(parents=True, exist_ok=True)
    dest = RESULTS / ("contrast_quick.json" if args.quick else "contrast.json")
    dest.write_text(json.dumps(res, indent=2) + "\n")
    print(f"contrast update per step, {shape} lattice, {x0.shape[0]}-node cell: full "
          f"{1e3 * res['full_s']:.2f} ms, box {1e3 * res['box_s']:.3f} ms "
          f"(x{res['speedup']:.0f}); wrote {dest}")
    return res


if __name__ == "__main__":
    main()
