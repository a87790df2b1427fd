"""Spiral-vortex bifurcation of the square cross-slot (slow; run on purpose).

Order parameter (Haward et al., Phys. Rev. E 93, 031101(R), 2016): the vorticity about the
outlet axis at the centre, ``omega_z W / U`` with ``omega_z = du_y/dx - du_x/dy``. Below the
critical Reynolds number the steady flow is mirror-symmetric and the order parameter is zero;
above it a steady spiral vortex forms and ``|omega_z| W/U`` grows like ``sqrt(Re - Re_c)``
near a supercritical pitchfork; for aspect ratio 1 Haward et al. find the transition first
order (a jump, with hysteresis). The sweep goes up in Re by continuation (each Re starts from
the previous steady state plus a small swirl that seeds the asymmetric branch); ``Re_c`` is
where the order parameter jumps (:func:`locate_critical_re`, +- half the Re spacing), and the
zero of a line through ``(omega_z W/U)^2`` against Re is reported beside it.
Literature (``tests/data/README.md``): Re_c ~ 40-43 for aspect ratio 1 (reference
study: onset above Re ~ 43; Haward et al. 20 < Re_c < 100 over aspect ratios 0.4-3.9).

Outlets: pressure (density 1; nothing else anchors the density in runs this long, see
``scene.outlet``). Arms 3 l long.

Stability limit found while writing this (TRT, Bouzidi walls, NEE openings): at the Mach limit
``tau - 1/2 = 0.0826 n / Re``; runs with ``tau < 0.52`` (``n / Re < 0.24``) lose the mirror
symmetry through a growing non-physical mode (symmetry error 1e-10 -> 0.2 in 4000 steps at
n = 8, Re = 40, with the order parameter staying ~1e-4) and blow up. The sweep therefore skips
the Re a resolution cannot carry: n = 12 goes to Re = 48, n = 16 to Re = 64, n = 20 to 80.

Recorded (2026-12-13, docs/validation/crossslot_bifurcation_n12.json, _n16.json, figure
docs/crossslot_bifurcation.png): both resolutions symmetric up to Re = 40 (|op| <= 3e-4) and a
steady spiral from Re = 44 (op = 17.3 at 12 across, 20.4 at 16 across), so Re_c = 42 +- 2 at
both, against 40-43 in the literature; op at Re = 48: 20.7 (12) and 23.9 (16). At 20 across,
Re = 80: op = 38.3 (pictures docs/crossslot_re80_y0.png, _z0.png). Wall time on one thread
of the shared 2-core machine: 6 min (n = 12), 16 min (n = 16), 5 min (n = 20, Re = 80 only).

Run as a script (writes docs/validation/crossslot_bifurcation_n<N>.json and, with --pictures,
docs/crossslot_re80_y0.png, docs/crossslot_re80_z0.png and docs/crossslot_bifurcation.png)::

    .venv/bin/python tests/validation/test_crossslot_bifurcation.py --n 12 16
    .venv/bin/python tests/validation/test_crossslot_bifurcation.py --n 20 --re 80 --pictures
    .venv/bin/python tests/validation/test_crossslot_bifurcation.py --quick   # seconds, smoke

or as the slow test: ``.venv/bin/python -m pytest -m slow tests/validation/test_crossslot_bifurcation.py``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
RE_SWEEP = (30.0, 36.0, 40.0, 44.0, 48.0, 56.0, 64.0, 80.0)
TAU_STABLE = 0.52  # below this the coarse cross-slot runs went unstable (module docstring)


def _case(n, re, arm):
    from flow_lbm.config import build_flow_case

    return build_flow_case({"flow": {"collision": "trt"},
                            "scene": {"type": "crossslot", "resolution": n, "re": re,
                                      "arm_length": arm, "outlet": "pressure"},
                            "run": {"steps": 1}})


def _swirl(cs, amplitude):
    """A small swirl about the outlet (z) axis centred in the cross: seeds the spiral."""
    nx, ny, nz = cs.shape
    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    x, y, z = cs.physical(i, j, k)
    g = np.exp(-(x ** 2 + y ** 2 + z ** 2) / (cs.half_width ** 2))
    u = np.zeros((3,) + cs.shape)
    u[0] = -amplitude * y / cs.half_width * g
    u[1] = amplitude * x / cs.half_width * g
    u[:, cs.solid] = 0.0
    return u


def steady_order_parameter(n, re, arm=3.0, state=None, block=1000, max_steps=200_000,
                           op_tol=2e-4, res_tol=1e-6, seed=0.05, log=None):
    """Run one Re to steady state; return (order parameter, steps, scene, velocity).

    ``state``: the previous Re's velocity (same geometry, lattice values rescaled to this
    Re's U) to continue from; a swirl of ``seed * U`` is added either way.
    """
    from flow_lbm.scenes import build_scene

    sc = build_scene(_case(n, re, arm))
    s, cs = sc.solver, sc.geometry
    U = sc.case.lattice.u_mean
    u0 = (state if state is not None else np.zeros((3,) + cs.shape)) + _swirl(cs, seed * U)
    s.initialize(1.0, u0)
    prev_u, prev_op = None, math.nan
    op = math.nan
    while s.time_step < max_steps:
        s.step(block)
        u = s.velocity()
        op = cs.order_parameter(u)
        if not np.isfinite(u).all():
            raise RuntimeError(f"Re = {re}, n = {n}: blew up at step {s.time_step}")
        if prev_u is not None:
            res = float(np.sqrt(((u - prev_u) ** 2).sum() / (u ** 2).sum()))
            if log:
                log(f"  n={n} Re={re:g} step {s.time_step}: op {op:+.5f} residual {res:.2e}")
            if res < res_tol and abs(op - prev_op) < op_tol:
                return op, s.time_step, sc, u
        prev_u, prev_op = u, op
    return op, s.time_step, sc, prev_u


def locate_critical_re(res, ops, threshold=0.05):
    """Critical Re of an upward sweep: the midpoint between the last Re with
    ``|op| <= threshold`` and the first with ``|op| > threshold`` (where the symmetric state
    stops being the steady state reached). Haward et al. find the transition first order for
    aspect ratio 1 (sixth-order Landau potential, a jump with hysteresis), so the jump is the
    meaningful location; its uncertainty is half the sweep spacing. NaN if no jump."""
    res, ops = np.asarray(res, float), np.abs(np.asarray(ops, float))
    asym = ops > threshold
    if not asym.any():
        return math.nan
    k = int(np.argmax(asym))
    return float(0.5 * (res[k] + res[k - 1])) if k > 0 else math.nan  # no symmetric point below


def fit_supercritical_re(res, ops, threshold=0.05):
    """Zero of the least-squares line through (Re, op^2) over the asymmetric points (the
    supercritical-pitchfork estimate, for comparison); NaN with fewer than two points."""
    res, ops = np.asarray(res, float), np.abs(np.asarray(ops, float))
    asym = ops > threshold
    if asym.sum() < 2:
        return math.nan
    a, b = np.polyfit(res[asym], ops[asym] ** 2, 1)
    return float(-b / a)


def sweep(n, re_list=RE_SWEEP, arm=3.0, log=print, **kw):
    """Continuation sweep in Re at resolution ``n``; returns a JSON-able dict."""
    rows, state, U_prev = [], None, None
    last = None
    t0 = time.perf_counter()
    keep = [re for re in re_list if _case(n, re, arm).lattice.tau >= TAU_STABLE]
    if len(keep) < len(re_list):
        log(f"n={n}: skipping Re {sorted(set(re_list) - set(keep))} (tau < {TAU_STABLE})")
    for re in keep:
        if state is not None:
            state = state * (_case(n, re, arm).lattice.u_mean / U_prev)
        t = time.perf_counter()
        op, steps, sc, u = steady_order_parameter(n, re, arm, state, log=log, **kw)
        state, U_prev = u, sc.case.lattice.u_mean
        rows.append({"re": re, "order_parameter": op, "steps": steps,
                     "symmetry_error": sc.geometry.symmetry_error(u),
                     "tau": sc.case.lattice.tau, "wall_s": time.perf_counter() - t})
        log(f"n={n} Re={re:g}: order parameter {op:+.4f} after {steps} steps "
            f"({time.perf_counter() - t:.0f} s)")
        last = (sc, u)
    rr, oo = [r["re"] for r in rows], [r["order_parameter"] for r in rows]
    rc = locate_critical_re(rr, oo)
    return {"resolution": n, "arm_length": arm, "rows": rows, "critical_re": rc,
            "critical_re_supercritical_fit": fit_supercritical_re(rr, oo),
            "wall_s": time.perf_counter() - t0}, last


def pictures(sc, u, results, dest=ROOT / "docs"):
    # file names say re80 as issue 3 asks for the Re = 80 run; the title gives the actual Re
    """y = 0 plane (streamlines of u_x, u_z), the z = 0 cross-section (u_x, u_y: the swirl
    seen along the outlet axis) and the order parameter against Re."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cs = sc.geometry
    jc = int(round(cs.center[1]))
    kc = int(round(cs.center[2]))
    nx, ny, nz = cs.shape
    x = np.arange(nx) - cs.center[0]
    z = np.arange(nz) - cs.center[2]
    y = np.arange(ny) - cs.center[1]
    l = cs.half_width
    U = sc.case.lattice.u_mean
    fig, ax = plt.subplots(figsize=(6, 6))
    sp = np.sqrt(u[0, :, jc] ** 2 + u[2, :, jc] ** 2).T / U
    v = max(float(np.abs(u[1, :, jc]).max() / U), 1e-12)
    ax.pcolormesh(x / l, z / l, np.ma.masked_where(cs.solid[:, jc].T, u[1, :, jc].T / U),
                  cmap="coolwarm", shading="auto", vmin=-v, vmax=v)
    ax.streamplot(x / l, z / l, u[0, :, jc].T, u[2, :, jc].T, color=sp, cmap="viridis",
                  density=1.4, linewidth=0.8)
    ax.set(xlabel="x / l", ylabel="z / l", aspect="equal",
           title=f"cross-slot, Re = {sc.case.lattice.re:g}: plane y = 0 (colour: u_y / U)")
    fig.savefig(dest / "crossslot_re80_y0.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    ax.pcolormesh(x / l, y / l, u[2, :, :, kc].T / U, cmap="coolwarm", shading="auto")
    ax.streamplot(x / l, y / l, u[0, :, :, kc].T, u[1, :, :, kc].T, color="k", density=1.2,
                  linewidth=0.7)
    ax.set(xlabel="x / l", ylabel="y / l", aspect="equal",
           title="plane z = 0 seen along the outlet axis (colour: u_z / U)")
    fig.savefig(dest / "crossslot_re80_z0.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    if any(len(r["rows"]) > 1 for r in results):  # a one-Re run has no curve to draw
        plot_order_parameter(results, dest / "crossslot_bifurcation.png")


def plot_order_parameter(results, path):
    """|order parameter| against Re for each sweep (one curve per resolution)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for r in results:
        ax.plot([row["re"] for row in r["rows"]], [abs(row["order_parameter"]) for row in r["rows"]],
                "o-", label=f"{r['resolution']} across, Re_c = {r['critical_re']:.1f}")
    ax.axvspan(40, 43, color="0.85", label="literature Re_c ~ 40-43")
    ax.set(xlabel="Re", ylabel="|omega_z| W / U at the centre", title="spiral-vortex bifurcation")
    ax.legend(fontsize=8)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)


@pytest.mark.slow
def test_bifurcation_two_resolutions():
    """Symmetric at Re = 30, a clear spiral at the largest Re, Re_c between 30 and 56 at 12 and
    16 across, and the two resolutions within 15 % of each other (about 25 min)."""
    results = []
    for n in (12, 16):
        r, _ = sweep(n, log=lambda *a: None)
        (ROOT / "docs" / "validation").mkdir(parents=True, exist_ok=True)
        (ROOT / "docs" / "validation" / f"crossslot_bifurcation_n{n}.json").write_text(
            json.dumps(r, indent=2) + "\n")
        ops = {row["re"]: abs(row["order_parameter"]) for row in r["rows"]}
        assert ops[30.0] < 0.01
        assert ops[max(ops)] > 0.2
        assert 30.0 < r["critical_re"] < 56.0
        results.append(r)
    a, b = results[0]["critical_re"], results[1]["critical_re"]
    assert abs(a - b) < 0.15 * b


def main(argv=None):
    ap = argparse.ArgumentParser(description="cross-slot spiral-vortex bifurcation sweep")
    ap.add_argument("--n", type=int, nargs="+", default=[12, 16], help="nodes across")
    ap.add_argument("--re", type=float, nargs="+", default=list(RE_SWEEP))
    ap.add_argument("--arm", type=float, default=3.0)
    ap.add_argument("--pictures", action="store_true")
    ap.add_argument("--quick", action="store_true", help="smoke run: 10 across, Re 10 and 30, 3000 steps")
    args = ap.parse_args(argv)
    kw = {}
    if args.quick:
        args.n, args.re, args.arm = [10], [10.0, 30.0], 2.0
        kw = {"max_steps": 3000, "block": 500}
    results = []
    last = None
    for n in args.n:
        r, last = sweep(n, args.re, args.arm, **kw)
        results.append(r)
        print(f"n = {n}: critical Re = {r['critical_re']:.2f} ({r['wall_s']:.0f} s)")
        if not args.quick:
            out = ROOT / "docs" / "validation" / f"crossslot_bifurcation_n{n}.json"
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(json.dumps(r, indent=2) + "\n")
    if args.pictures and last is not None:
        dest = ROOT / "build" if args.quick else ROOT / "docs"  # smoke pictures stay out of docs/
        dest.mkdir(exist_ok=True)
        pictures(*last, results, dest)
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
