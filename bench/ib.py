"""Immersed-boundary cost against a flow step (issue 3 goal: under 5 % of the step).

Times interpolation + spreading of 4098 points (a sphere of radius 0.8 l at the centre of the
cross-slot) with each delta kernel, and one flow step of the cross-slot at 40 nodes across
(arms 6 l), on the same machine in the same process. Per kernel: the reference operators
(``before``: weights evaluated twice per point, serial spreading), the public
``ib.interpolate`` / ``ib.spread`` (one-shot: each builds its own
:class:`flow_lbm.ib.Support`), and what a coupled step pays: one ``Support.update`` shared by
``Support.interpolate`` and ``Support.spread``, each part timed alone and the three in
sequence (``step``); with 1 and 2 threads (``by_threads``), and for peskin4 also with the
coupler's fluid mask (``coupler``: ``Support(kernel, mask=fluid)`` as in
``flow_lbm/participant.py``). The top-level figures of a kernel are at the most threads;
``speedup`` is before / step; the largest differences from the reference are round-off.

Times are medians over rounds; every round visits each thread count and each variant in
turn (``--repeats`` calls each; the flow step too), so that episodes of load on the shared
machine hit all alike; the median of the least disturbed round is given beside
(``*_best_s``).
Writes ``bench/results/ib.json``.

    python bench/ib.py            # full: 40 across (about a minute)
    python bench/ib.py --quick    # seconds: 12 across, arms 2 l
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def sphere_points(n, center, radius):
    """Fibonacci-sphere points (quasi-uniform)."""
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5 ** 0.5) * i
    p = np.stack([np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)], 1)
    return np.ascontiguousarray(center + radius * p)


def run_rounds(variants, thread_list, rounds, repeat):
    """Time every variant in ``rounds`` rounds; each round visits every thread count and
    every variant in turn (``repeat`` calls each), so an episode of load on the shared
    machine hits all variants alike instead of a few. Returns ``{key: (median, best)}``
    seconds per call: the median over the rounds of each round's median, and the smallest
    round median. ``variants``: ``{(threads, name): (fn, calls per round or None)}``."""
    import numba

    med = {k: [] for k in variants}
    for _ in range(rounds):
        for t in thread_list:
            numba.set_num_threads(t)
            for k, (fn, calls) in variants.items():
                if k[0] != t:
                    continue
                ts = []
                for _ in range(calls or repeat):
                    t0 = time.perf_counter()
                    fn()
                    ts.append(time.perf_counter() - t0)
                med[k].append(float(np.median(ts)))
    return {k: (float(np.median(v)), float(min(v))) for k, v in med.items()}


def support_variants(sup, pts, shape, u, F, force, out):
    """The per-step calls of a Support: the parts alone and in sequence (one coupled step)."""
    sup.update(pts, shape)
    sup.update(pts, shape)  # a reused Support (the mask look-up table is built on the 2nd)
    sup.interpolate(u, out)
    sup.spread(F, force)

    def step():
        sup.update(pts, shape)
        sup.interpolate(u, out)
        sup.spread(F, force)

    return {"update": lambda: sup.update(pts, shape), "interpolate": lambda: sup.interpolate(u, out),
            "spread": lambda: sup.spread(F, force), "step": step}


def collect(times, t, group, parts):
    """``{part_s, part_best_s, parts_sum_s}`` of one group at ``t`` threads."""
    res = {}
    for part in parts:
        res[f"{part}_s"], res[f"{part}_best_s"] = times[(t, f"{group}:{part}")]
    if "update" in parts:
        res["parts_sum_s"] = res["update_s"] + res["interpolate_s"] + res["spread_s"]
    return res


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--threads", type=int, default=None, help="most threads (default: all numba has)")
    ap.add_argument("--points", type=int, default=4098)
    ap.add_argument("--repeats", type=int, default=None, help="calls per round")
    args = ap.parse_args(argv)
    import numba

    from flow_lbm import ib
    from flow_lbm.config import build_flow_case
    from flow_lbm.scenes import build_scene

    if args.threads:
        numba.set_num_threads(args.threads)
    tmax = numba.get_num_threads()
    thread_list = sorted({1, tmax})
    n, arm, steps = (12, 2.0, 4) if args.quick else (40, 6.0, 10)
    rounds, repeat = (3, 5) if args.quick else (11, args.repeats or 15)
    case = build_flow_case({"flow": {"threads": args.threads} if args.threads else {},
                            "scene": {"type": "crossslot", "resolution": n, "re": 10.0,
                                      "arm_length": arm},
                            "run": {"steps": 1}})
    sc = build_scene(case)
    s = sc.solver
    s.step(2)  # compile
    u = s.velocity()
    force = np.zeros((3,) + s.shape)
    pts = sphere_points(args.points, np.array(sc.geometry.center), 0.8 * sc.geometry.half_width)
    F = np.random.default_rng(1).standard_normal(pts.shape)
    out = np.empty_like(pts)
    per = (False, False, False)
    fluid = ~s.solid
    shape = u.shape[1:]
    variants = {(tmax, "flow:step"): (lambda: s.step(steps), 1)}
    diffs = {}
    for name in ib.kernel_names():
        k = ib.KERNELS[name]
        m1 = ib._NO_MASK

        def ref_interp(k=k):
            ib._interpolate_reference(u, pts, out, k.code, k.width, *per, m1, False, 0)

        def ref_spread(k=k):
            ib._spread_reference(F, pts, force, k.code, k.width, *per, m1, False, 0)

        sup = ib.Support(name, per)
        for fn in (ref_interp, ref_spread):
            fn()  # compile
        force[...] = 0.0
        ref_spread()
        f_ref = force.copy()
        ref_interp()
        u_ref = out.copy()
        force[...] = 0.0
        sup.update(pts, shape)
        sup.interpolate(u, out)
        sup.spread(F, force)
        diffs[name] = (float(np.abs(out - u_ref).max() / np.abs(u_ref).max()),
                       float(np.abs(force - f_ref).max() / np.abs(f_ref).max()))
        fns = {"before_interpolate": (ref_interp, 3), "before_spread": (ref_spread, 3),
               "one_shot_interpolate": (lambda name=name: ib.interpolate(u, pts, name, per, out=out), None),
               "one_shot_spread": (lambda name=name: ib.spread(F, pts, force, name, per), None)}
        fns.update({part: (fn, None) for part, fn in support_variants(sup, pts, shape, u, F, force, out).items()})
        for t in thread_list:
            for part, v in fns.items():
                variants[(t, f"{name}:{part}")] = v
    cfns = support_variants(ib.Support("peskin4", per, mask=fluid), pts, shape, u, F, force, out)
    for t in thread_list:
        for part, fn in cfns.items():
            variants[(t, f"coupler:{part}")] = (fn, None)
    times = run_rounds(variants, thread_list, rounds, repeat)
    numba.set_num_threads(tmax)
    t_step = times[(tmax, "flow:step")][0] / steps
    res = {"machine_threads": tmax, "threads": thread_list, "resolution": n, "arm_length": arm,
           "lattice_shape": list(s.shape), "fluid_nodes": int(fluid.sum()),
           "points": args.points, "flow_step_s": t_step, "flow_step_best_s": times[(tmax, "flow:step")][1] / steps,
           "flow_step_threads": tmax, "rounds": rounds, "repeats_per_round": repeat, "kernels": {}}
    parts = ("before_interpolate", "before_spread", "one_shot_interpolate", "one_shot_spread",
             "update", "interpolate", "spread", "step")
    for name in ib.kernel_names():
        by = {str(t): collect(times, t, name, parts) for t in thread_list}
        top = by[str(tmax)]
        before = top["before_interpolate_s"] + top["before_spread_s"]
        d_interp, d_spread = diffs[name]
        entry = {"before_interpolate_s": top["before_interpolate_s"], "before_spread_s": top["before_spread_s"],
                 "interpolate_s": top["one_shot_interpolate_s"], "spread_s": top["one_shot_spread_s"],
                 "support_update_s": top["update_s"], "support_interpolate_s": top["interpolate_s"],
                 "support_spread_s": top["spread_s"], "shared_support_s": top["step_s"],
                 "shared_support_best_s": top["step_best_s"], "speedup": before / top["step_s"],
                 "max_rel_diff_interpolate": d_interp, "max_rel_diff_spread": d_spread,
                 "fraction_of_step_before": before / t_step, "fraction_of_step": top["step_s"] / t_step,
                 "by_threads": by}
        res["kernels"][name] = entry
        for t in thread_list:
            b = by[str(t)]
            print(f"{name:8s} {t} thr: before {1e3 * (b['before_interpolate_s'] + b['before_spread_s']):6.3f} ms; "
                  f"one-shot {1e3 * (b['one_shot_interpolate_s'] + b['one_shot_spread_s']):6.3f}; "
                  f"Support update {1e3 * b['update_s']:.3f} + interpolate {1e3 * b['interpolate_s']:.3f} + "
                  f"spread {1e3 * b['spread_s']:.3f} = {1e3 * b['parts_sum_s']:.3f}, in sequence "
                  f"{1e3 * b['step_s']:.3f} (best round {1e3 * b['step_best_s']:.3f}) ms")
        print(f"{name:8s} x{entry['speedup']:5.2f}; {100 * entry['fraction_of_step']:6.2f} % of a flow step "
              f"({t_step * 1e3:.2f} ms); diff {max(d_interp, d_spread):.1e}")
    coupler = {str(t): collect(times, t, "coupler", ("update", "interpolate", "spread", "step"))
               for t in thread_list}
    for t in thread_list:
        c = coupler[str(t)]
        print(f"coupler  {t} thr (peskin4, fluid mask): update {1e3 * c['update_s']:.3f} + interpolate "
              f"{1e3 * c['interpolate_s']:.3f} + spread {1e3 * c['spread_s']:.3f} = {1e3 * c['parts_sum_s']:.3f}, "
              f"in sequence {1e3 * c['step_s']:.3f} (best round {1e3 * c['step_best_s']:.3f}) ms")
    res["coupler"] = {"kernel": "peskin4", "mask": "fluid nodes", "by_threads": coupler,
                      "fraction_of_step": coupler[str(tmax)]["step_s"] / t_step}
    res["ib_fraction_of_step"] = res["kernels"]["peskin4"]["fraction_of_step"]
    res["quick"] = args.quick
    from _stream import machine

    res["machine"] = machine()
    res["cpu_model"] = res["machine"]["cpu_model"]
    dest = Path(__file__).resolve().parent / "results" / ("ib_quick.json" if args.quick else "ib.json")
    dest.parent.mkdir(parents=True, exist_ok=True)
    dest.write_text(json.dumps(res, indent=2) + "\n")
    print(f"ib_fraction_of_step (peskin4) = {res['ib_fraction_of_step']:.4f}; with the fluid mask "
          f"{res['coupler']['fraction_of_step']:.4f}; flow step {1e3 * t_step:.2f} ms; wrote {dest}")


if __name__ == "__main__":
    main()
