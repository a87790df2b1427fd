"""Long run of the coupled cross-slot through the cell's exit (issue 14 point 4,
docs/validation/long_runs.md): the Re 40 case at 16 across (pe 10, damage off: with damage
the converter refuses t_end beyond 1.5 below 40 across) to 5 times its t_end (t U/l = 10).

Measured (docs/validation/long_runs/re40_n16.json): exit at t U/l = 4.86 (step 1645 of 3139);
the flow's mass within 5.8e-6 of its value at t = 0 (6.9e-7 over the last 2 l/U); the total
solute within 4.7e-3 over the run (the cell's c = 0 inside refilled once it has gone) and
3.6e-6 over the last 2 l/U, ending at the mass (c = 1 everywhere) to 1.7e-6; |volume change|
<= 0.023 before the exit, unchanged after it. The bounds below hold those with a margin of 2
or more. About 1 minute on one core (the spun-up flow cached in build/flow-cache after the
first run).
"""

from __future__ import annotations

import runpy
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]

#: Stated bounds of docs/validation/long_runs.md (Re 40, 16 across, t U/l = 10).
BOUNDS = {"mass_rel_max": 5e-5, "mass_last_2_rel": 5e-6, "total_solute_rel_range": 1e-2,
          "total_solute_last_2_rel": 5e-5, "volume_change_max_before_exit": 0.05}


def _module():
    """docs/validation/long_runs.py's functions (a script, not a package module)."""
    return SimpleNamespace(**runpy.run_path(str(ROOT / "docs" / "validation" / "long_runs.py")))


@pytest.mark.slow
def test_re40_runs_five_times_its_length_without_drift():
    lr = _module()
    data = lr.case_data("re40", {"nodes_across": 16, "pe": 10.0, "t_end": 10.0, "damage": False})
    res = lr.run(data, every=20)
    L, full = res["lattice"], res["full"]
    assert res["steps"] == data_steps(data) and full["t"][-1] >= 10.0 - 1.0 / L["steps_per_t"]
    e = res["exit_step"]
    exit_t = (e - L["t0_step"]) / L["steps_per_t"]
    assert 4.0 < exit_t < 6.0  # the cell reached the +z outlet, 4 l down the arm
    assert full["t"][-1] - exit_t > 4.0  # and the flow went on for over 4 l/U
    np.testing.assert_array_equal(full["exited"], (full["step"] >= e).astype(float))
    assert np.isfinite(full["max_velocity"]).all() and np.isfinite(full["total_solute"]).all()
    d = lr.drifts(full, L["t0_step"], e)
    for k, bound in BOUNDS.items():
        assert d[k] < bound, (k, d[k], bound)
    assert d["volume_change_after_exit"] == 0.0 and d["solute_inside_after_exit"] == 0.0
    # the cell gone, the box fills with the inflow's solute: sum c -> sum rho
    assert abs(d["total_solute_over_mass_end"]) < 2e-5


def data_steps(data):
    from coupler.groups import expand_case
    return expand_case(data)["coupling"]["steps"]
