"""Benchmark of the membrane forces: elastic + damage + bending + viscosity for the reference
study's mesh (r = 5 octahedron: 4098 nodes, 8192 triangles), per term and in total, per backend.

    .venv/bin/python bench/membrane.py            # full figures (lead, quiet machine)
    .venv/bin/python bench/membrane.py --quick    # seconds: fewer repetitions

Terms (one membrane step of the coupled loop):
  damage   -- Membrane.update_damage(): W per triangle, history maximum, d (eqn (13));
  elastic  -- damage-degraded hyperelastic forces (Skalak, C = 1);
  bending  -- Helfrich forces (k_c = 0.004 G_s a^2);
  viscous  -- Maxwell-branch forces + the branch update of move();
  total    -- update_damage() + forces() + the viscous update.
numba runs on one thread (serial kernels; NUMBA_NUM_THREADS=1). Writes bench/results/membrane.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from membrane_fem.laws import get_law  # noqa: E402
from _stream import cpu_model  # noqa: E402
from membrane_fem.mesh import octahedron_sphere  # noqa: E402
from membrane_fem.solver import DamageParams, Membrane  # noqa: E402
from membrane_fem.viscosity import update_coefficients, viscous_update  # noqa: E402


def _time(fn, reps, warm=2):
    for _ in range(warm):
        fn()
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(ts)), 1e3 * float(np.min(ts))


def bench_backend(backend, refinement, reps):
    a = 20.0
    x, t = octahedron_sphere(refinement, radius=a)
    rng = np.random.default_rng(7)
    y = x * (1.0 + 0.03 * rng.standard_normal((len(x), 1)))
    y = np.ascontiguousarray(y * np.array([1.1, 1.0, 0.92]))
    m = Membrane(y, t, get_law("skalak", 1.0, 1.0), reference_positions=x, backend=backend,
                 k_c=0.004 * a * a, mu_s=5.0, maxwell_time=5.0, damage=DamageParams(0.02, 2.0, 0.17))
    m.update_damage()
    f = np.zeros_like(y)
    coef = update_coefficients(1.0, m.maxwell_time)
    x_old = y.copy()

    def term(name):
        def run():
            f[:] = 0.0
            m._add_term(name, m.positions, f)
        return run

    def visc():
        term("viscous")()
        if backend == "numba":
            viscous_update(x_old, m.positions, m.triangles, m.ref.Dm_inv, m.Ev, *coef)

    def total():
        m.update_damage()
        m.forces()
        viscous_update(x_old, m.positions, m.triangles, m.ref.Dm_inv, m.Ev, *coef)

    out = {}
    for name, fn in (("damage", m.update_damage), ("elastic", term("elastic")), ("bending", term("bending")),
                     ("viscous", visc), ("total", total)):
        med, best = _time(fn, reps)
        out[f"{name}_ms"] = med
        out[f"{name}_min_ms"] = best
    out.update(n_nodes=m.n_nodes, n_triangles=m.n_triangles)
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="few repetitions (seconds)")
    p.add_argument("--refinement", type=int, default=5)
    p.add_argument("--out", default=str(ROOT / "bench" / "results" / "membrane.json"))
    args = p.parse_args(argv)
    reps_n, reps_s = (20, 3) if args.quick else (300, 20)
    res = {"numba": bench_backend("numba", args.refinement, reps_n),
           "skfem": bench_backend("skfem", args.refinement, reps_s)}
    doc = {
        "benchmark": "membrane forces: elastic (Skalak) + damage + bending + viscosity",
        "quick": args.quick, "refinement": args.refinement,
        "n_nodes": res["numba"]["n_nodes"], "n_triangles": res["numba"]["n_triangles"],
        "numba_total_ms": res["numba"]["total_ms"], "skfem_total_ms": res["skfem"]["total_ms"],
        "goal_numba_total_ms": 2.0, "numba_threads": 1,
        "per_backend": res,
        "cpu_model": cpu_model(),
        "machine": {"python": platform.python_version(), "processor": platform.processor(),
                    "cpu_model": cpu_model(), "cpu_count": os.cpu_count(),
                    "load_avg": list(os.getloadavg())},
        "timing": "median of repetitions (min also given), milliseconds per call",
    }
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2) + "\n")
    for be in ("numba", "skfem"):
        r = res[be]
        print(f"{be:6s} " + "  ".join(f"{k[:-3]}={r[k]:.3f}" for k in
                                      ("damage_ms", "elastic_ms", "bending_ms", "viscous_ms", "total_ms")) + " ms")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
