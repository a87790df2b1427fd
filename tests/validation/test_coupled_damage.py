"""Coupled validation: membrane damage of a neo-Hookean capsule in simple shear.

Continuum damage with Y_D = 0.2, Y_C = 2 (units of G_s; Grandmaison, Brancherie & Salsac,
J. Fluid Mech. 914, A25, 2021), Ca_G = mu gamma_dot a / G_s, the capsule_shear scene at a = 4
to gamma_dot t = 2.5 (default suite, about 20 s). The reference reports no damage at small Ca
and damage appearing first in the two regions of the membrane that contain the vorticity axis
(y here); the full sweep (d_max against Ca up to complete local damage) is
docs/validation/coupled_damage.py, recorded in docs/validation/coupled_damage.md.

Run until steady (docs/validation/paper_damage.json): the steadiness rule of the driver
(``is_steady``) on series of known growth rate (default suite, instant), and, slow, the two
ends of the recorded complete-damage onset bracket at a = 6 rerun until steady: below, d_max
levels off under 1; above, d_max reaches 1 before the cap gamma_dot t = 20.
"""

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

HERE = Path(__file__).resolve().parent
DOCS = HERE.parents[1] / "docs" / "validation"


def _lib():
    spec = importlib.util.spec_from_file_location("capsule_shear_lib",
                                                  HERE / "test_coupled_capsule_shear.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def damage_run(ca_g, gamma_t=2.5):
    lib = _lib()
    data = lib.capsule_shear_case(radius=4.0, ca_g=ca_g, gamma_t=gamma_t,
                                  damage={"Y_D": 0.2, "Y_C": 2.0, "k_p": 0.0},
                                  diagnostics_every=20)
    return lib.run_capsule(data)


def test_no_damage_at_small_capillary_number():
    run = damage_run(0.15)
    assert run["membrane.d_max"].max() == 0.0
    assert run["membrane.first_damage_step"][-1] == -1


def test_damage_appears_first_around_the_vorticity_axis():
    run = damage_run(0.45)
    d_max = run["membrane.d_max"]
    assert 0.05 < d_max[-1] < 1.0, d_max[-1]
    assert np.all(np.diff(d_max) >= 0)  # irreversible
    n = [run[f"membrane.first_damage_n{c}"][-1] for c in "xyz"]
    assert abs(n[1]) > 0.9, n  # the most damaged triangle lies near the y (vorticity) axis
    assert run["membrane.first_damage_step"][-1] >= 0
    assert run["membrane.d_mean"][-1] < d_max[-1]


def _driver():
    spec = importlib.util.spec_from_file_location("coupled_damage_driver",
                                                  DOCS / "coupled_damage.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_steadiness_rule_on_known_growth_rates():
    drv = _driver()
    g = np.linspace(0.0, 12.0, 601)
    w, rate, mean_rate = drv.STEADY_WINDOW, drv.STEADY_RATE, drv.STEADY_MEAN_RATE
    flat_from = g[-1] - w - 1.0
    ramp = np.minimum(g, flat_from)
    # growth at 0.5 x the threshold rates over the last window -> steady
    d_max = 0.05 * ramp + 0.5 * rate * np.maximum(g - flat_from, 0.0)
    d_mean = 0.01 * ramp + 0.5 * mean_rate * np.maximum(g - flat_from, 0.0)
    assert drv.is_steady(g, d_max, d_mean)
    # d_max creeping at 2 x its threshold rate -> not steady
    assert not drv.is_steady(g, 0.1 + 2.0 * rate * g, d_mean)
    # d_max standing still while the damage spreads (d-bar at 2 x its rate) -> not steady
    assert not drv.is_steady(g, d_max, 0.01 + 2.0 * mean_rate * g)
    assert drv.is_steady(g, d_max, None)  # d_max alone would call it steady
    # complete local damage ends the run whatever the strain
    short = g[g < 2.0]
    assert drv.is_steady(short, np.minimum(1.0, short), 0.1 * short)
    # no verdict before STEADY_MIN_GAMMA_T, even for flat series
    early = g[g < drv.STEADY_MIN_GAMMA_T - 0.5]
    assert not drv.is_steady(early, np.zeros_like(early), np.zeros_like(early))
    assert drv.is_steady(g, np.zeros_like(g), np.zeros_like(g))


@pytest.mark.slow
def test_complete_damage_onset_bracket_at_radius_6():
    drv = _driver()
    rec = json.loads((DOCS / "paper_damage.json").read_text())
    lo, hi = rec["onset_bracket"]
    assert hi - lo <= 0.04 + 1e-9
    lib = _lib()
    below = drv.run_until_steady(lib, rec["radius"], lo, cap=rec["cap_gamma_t"])
    d = below["membrane.d_max"]
    assert below["steady"] and d[-1] < 1.0, (lo, d[-1], below["gamma_t"][-1])
    assert below["gamma_t"][-1] < rec["cap_gamma_t"]
    assert np.all(np.diff(d) >= 0)
    assert abs(d[-1] - rec["dmax_inf"][f"{lo:g}"]) < 0.02  # the recorded d_max^inf
    above = drv.run_until_steady(lib, rec["radius"], hi, cap=rec["cap_gamma_t"])
    assert above["membrane.d_max"][-1] >= 1.0, (hi, above["membrane.d_max"][-1])
    assert above["gamma_t"][-1] < rec["cap_gamma_t"]
