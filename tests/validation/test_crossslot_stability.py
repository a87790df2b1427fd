"""Where the coupled cross-slot blows up, and the perturbed spin-up reaching the spiral (slow).

The coupled flow adapter's cross-slot (``flow_lbm.participant``: TRT with the wall-exact
Lambda = 3/16, interpolated bounce-back walls, mass-flux openings at all four arms with the
mass levelled every ``check_every`` steps, started from rest), arms 3 l, run for a few
thousand steps at the Mach limit ``U = 0.1 c_s / 2.09626 = 0.0275`` with tau from Re
(``tau - 1/2 = 3 U W / Re``, the default choice of :func:`flow_lbm.units.lattice_units`
when the Mach limit binds). A point is stable when the speed stays finite and the mirror
symmetry error stays at round-off (1e-14); the unstable mode first shows as a growing
symmetry error (1e-10 .. 1e-6), then the run blows up. The bound is on the cell Reynolds
number ``U / nu = Re / W`` (:data:`flow_lbm.crossslot.MAX_CELL_RE` = 4.2, refused by
``flow.resolution``), not on tau alone: at half the Mach-limit U a lower tau is stable at
the same U / nu. Figures: docs/validation/crossslot_stability.md.

Run as a script (writes docs/validation/crossslot_stability.json, about 10 min on one
thread)::

    .venv/bin/python tests/validation/test_crossslot_stability.py

or as the slow test: ``.venv/bin/python -m pytest -m slow tests/validation/test_crossslot_stability.py``.
"""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flow_lbm.units import CS, MACH_LIMIT, SQUARE_DUCT_PEAK_RATIO

ROOT = Path(__file__).resolve().parents[2]
U_MACH = MACH_LIMIT * CS / SQUARE_DUCT_PEAK_RATIO  # u_max / c_s = 0.1, u_max = 2.09626 U

# (nodes across, Re, steps, U): the boundary search of docs/validation/crossslot_stability.md
POINTS = [(12, 40.0, 4000, U_MACH), (12, 50.0, 12000, U_MACH), (12, 55.0, 6000, U_MACH),
          (12, 80.0, 4000, U_MACH), (12, 120.0, 4000, U_MACH),
          (16, 64.0, 6000, U_MACH), (16, 68.0, 10000, U_MACH), (16, 72.0, 6000, U_MACH),
          (16, 80.0, 4000, U_MACH), (16, 120.0, 4000, U_MACH),
          (20, 80.0, 4000, U_MACH), (20, 95.0, 6000, U_MACH), (20, 120.0, 4000, U_MACH),
          (16, 40.0, 6000, U_MACH / 2), (16, 64.0, 8000, U_MACH / 2),
          (16, 80.0, 8000, U_MACH / 2)]


def _participant(n, re, u, arm=3.0, **kw):
    from flow_lbm.participant import FlowParticipant

    width = n - 1 + 2 * 0.5
    sec = {"scene": "crossslot", "resolution": n, "re": re, "tau": 0.5 + 3 * u * width / re,
           "arm_length": arm, "check_every": 100, "background": "off", **kw}
    # built without FlowSection's refusal: this module measures where that refusal belongs
    from flow_lbm import crossslot as cs_mod

    saved = cs_mod.MAX_CELL_RE
    cs_mod.MAX_CELL_RE = math.inf
    try:
        p = FlowParticipant(sec)
    finally:
        cs_mod.MAX_CELL_RE = saved
    p.solver = s = p._build(1)
    p.mass_target = s.interior_mass() if p._levels_mass(s) else None
    return p


def run_point(n, re, steps, u=U_MACH, block=500):
    """Spin up from rest for ``steps``; the last finite speed, symmetry error, order
    parameter, or the step where |u| became non-finite or > 0.3."""
    from flow_lbm.participant import macroscopic_velocity

    p = _participant(n, re, u)
    s, cs = p.solver, p._cs
    v = np.zeros((3,) + s.shape)
    t0 = time.perf_counter()
    rec = {"n": n, "re": re, "u_mean": u, "tau": p.cfg.tau, "cell_re": u / p.cfg.nu,
           "status": "stable"}
    while s.time_step < steps:
        p._step_solver(block)
        macroscopic_velocity(s, v)
        speed = float(np.sqrt((v ** 2).sum(axis=0)).max())
        if not math.isfinite(speed) or speed > 0.3:
            rec.update(status="blew up", step=s.time_step)
            break
        rec.update(step=s.time_step, max_speed_over_u=speed / u,
                   symmetry_error=cs.symmetry_error(v), order_parameter=cs.order_parameter(v))
    if rec["status"] == "stable" and rec["symmetry_error"] > 1e-10:
        rec["status"] = "symmetry error growing"
    rec["wall_s"] = time.perf_counter() - t0
    return rec


def perturbed_spinup(n=12, re=48.0, perturbation=0.1, steps=30000, block=500):
    """Order parameter every ``block`` steps of the spin-up with ``flow.perturbation``."""
    from flow_lbm.participant import macroscopic_velocity

    p = _participant(n, re, U_MACH, perturbation=perturbation)
    s = p.solver
    v = np.zeros((3,) + s.shape)
    p._perturb()
    ops = []
    while s.time_step < steps:
        macroscopic_velocity(s, v)
        ops.append(p._cs.order_parameter(v))
        p._step_solver(block)
    macroscopic_velocity(s, v)
    ops.append(p._cs.order_parameter(v))
    return {"n": n, "re": re, "perturbation": perturbation, "every": block, "order_parameter": ops}


@pytest.mark.slow
def test_the_stability_boundary_and_the_perturbed_spiral():
    """Just inside the refusal (12 across, Re 50, U/nu = 4.17) stable for 12000 steps;
    outside it (16 across, Re 80, 5.0) blown up; the perturbed spin-up at Re 48 reaches the
    steady spiral of the continuation sweep (op 20.7 at 12 across, Re 48, within 3 %)
    (about 4 min on one thread)."""
    from flow_lbm.crossslot import MAX_CELL_RE

    inside = run_point(12, 50.0, 12000)
    assert inside["status"] == "stable" and inside["cell_re"] < MAX_CELL_RE
    outside = run_point(16, 80.0, 4000)
    assert outside["status"] == "blew up" and outside["cell_re"] > MAX_CELL_RE
    sweep = json.loads((ROOT / "docs" / "validation" / "crossslot_bifurcation_n12.json").read_text())
    ref = next(r["order_parameter"] for r in sweep["rows"] if r["re"] == 48.0)
    ops = perturbed_spinup(steps=30000)["order_parameter"]
    assert abs(ops[-1] - ops[-3]) < 1e-3 * abs(ops[-1])  # steady
    assert ops[-1] == pytest.approx(ref, rel=0.03)


def main():
    rows = []
    for n, re, steps, u in POINTS:
        r = run_point(n, re, steps, u)
        print(json.dumps(r), flush=True)
        rows.append(r)
    spiral = perturbed_spinup()
    print(f"perturbed spin-up, 12 across, Re 48: op {spiral['order_parameter'][0]:.3f} -> "
          f"{spiral['order_parameter'][-1]:.3f}")
    out = ROOT / "docs" / "validation" / "crossslot_stability.json"
    out.write_text(json.dumps({"points": rows, "perturbed_spinup": spiral}, indent=1) + "\n")
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
