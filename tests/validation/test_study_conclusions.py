"""The reference study's four conclusions (Lu, Yu & Sui 2024, section 5), checked on the runs
recorded in ``docs/paper/results.csv`` (written by ``docs/paper/study.py`` from the sweeps of
``cases/paper/study/``; Ca = 0.2, 40 nodes across 2l unless stated; docs/paper/README.md).

1. More deformation and damage in the inertial regime than in the viscous one for eta <= 10.
2. Membrane viscosity slows the deformation and cuts the damage, most in the inertial regime.
3. At eta = 40 the viscous regime is the more effective (more damage, more uptake).
4. At Re 40 (eta = 0) more damage, yet a lower c-bar at the exit, than at Re 0.4.

A conclusion this project does not reproduce is an ``xfail(strict=True)`` whose reason states
the evidence: it fails the suite the day the runs start to agree, so the note cannot go stale.
The margins below are stated per check; they are not tuned to the runs.
"""

import csv
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "paper" / "results.csv"
SERIES = ROOT / "docs" / "paper" / "series"


def _rows():
    with RESULTS.open(newline="") as fh:
        return list(csv.DictReader(fh))


def run(re, eta, nodes=40, ca=0.2):
    """The recorded run at (Re, eta, Ca, nodes across) with damage, as floats."""
    hits = [r for r in _rows() if float(r["re"]) == re and float(r["eta"]) == eta
            and float(r["ca"]) == ca and int(r["nodes_across"]) == nodes
            and r["damage"] == "True"
            and float(r["lambda_mu"] or 0) in (0.5, 5.0, 7.0)]  # the study's three cells
    assert hits, f"no recorded run at Re {re}, eta {eta}, Ca {ca}, {nodes} across in {RESULTS}"
    r = hits[-1]
    out = {k: (float(v) if v not in ("", None) and k not in ("figure", "point", "damage")
               else v) for k, v in r.items()}
    return out


def series(rec):
    name = rec["point"].replace("/", "__")
    data = np.genfromtxt(SERIES / f"{name}.csv", delimiter=",", names=True)
    return {n: np.atleast_1d(data[n]) for n in data.dtype.names}


def deformation(rec):
    """The study's deformation measure of a regime: D_XZ max, and a3/2a in the spiral (Re 80,
    its section 4.3: the long axis leaves the plane y = 0)."""
    return rec["height_max"] if rec["re"] >= 60 else rec["dxz_max"]


@pytest.mark.parametrize("eta", [
    0.0,
    pytest.param(10.0, marks=pytest.mark.xfail(strict=True, reason=(
        "at eta = 10 the Re 40 cell deforms and is damaged less than the Re 0.4 one (D_XZ max "
        "0.352 against 0.400, d-bar max 0.016 against 0.032, 40 across): here Re 40 falls below "
        "Re 0.4 between eta = 5 (0.424, 0.041) and 10, where the study finds it from eta >= 20; "
        "the spiral regime (Re 80) still damages most (next test)")))])
def test_1_inertial_regime_deforms_and_damages_more_for_low_eta(eta):
    """Re 40 against Re 0.4 at eta = 0 and 10: D_XZ max and d-bar max larger by more than 5 %."""
    visc, inert = run(0.4, eta), run(40.0, eta)
    assert inert["dxz_max"] > 1.05 * visc["dxz_max"]
    assert inert["dbar_max"] > 1.05 * visc["dbar_max"]


def test_1_spiral_regime_damages_most_at_eta_10():
    """Fig. 16 (eta = 10): the Re 80 cell has the largest d-bar max of the three regimes (by more
    than 5 %) and a higher c-bar at exit than the Re 40 one. (Its a3/2a max, 1.398, is 2 % below
    the Re 0.4 cell's 1.430, where the study has Re 80 deform most: not asserted.)"""
    spiral, inert, visc = run(80.0, 10.0), run(40.0, 10.0), run(0.4, 10.0)
    assert spiral["dbar_max"] > 1.05 * max(inert["dbar_max"], visc["dbar_max"])
    assert spiral["cbar_exit"] > inert["cbar_exit"]


def test_fig15_the_spiral_turns_the_cell_about_the_outlet_axis():
    """Fig. 15: the study's cell turns about 540 degrees about the z-axis before it leaves; here
    within 25 % of that at eta = 10 and 40, and less than 5 degrees at Re 40 (straight through)."""
    for eta in (10.0, 40.0):
        assert run(80.0, eta)["turn_deg"] == pytest.approx(540.0, rel=0.25), eta
        assert run(40.0, eta)["turn_deg"] < 5.0


@pytest.mark.parametrize("ca", [0.05, 0.1, 0.15, 0.2])
def test_fig13_inertial_regime_deforms_and_damages_more_at_every_ca(ca):
    """Fig. 13: "for all G_s values considered" the Re 40 cell deforms and is damaged more than
    the Re 0.4 one (D_XZ max and d-bar max larger by more than 5 %, eta = 0, 40 across)."""
    visc, inert = run(0.4, 0.0, ca=ca), run(40.0, 0.0, ca=ca)
    assert inert["dxz_max"] > 1.05 * visc["dxz_max"]
    assert inert["dbar_max"] > 1.05 * visc["dbar_max"]


@pytest.mark.parametrize("ca", [0.1, 0.15])
def test_fig13_more_damage_yet_less_uptake_at_re40_below_the_runaway(ca):
    """Fig. 13 / conclusion 4 at Ca = 0.1 and 0.15, where the 40-across Re 40 damage does not
    run away: d-bar max larger at Re 40, c-bar at exit lower (each by more than 10 %)."""
    visc, inert = run(0.4, 0.0, ca=ca), run(40.0, 0.0, ca=ca)
    assert inert["dbar_max"] > 1.1 * visc["dbar_max"]
    assert inert["cbar_exit"] < 0.9 * visc["cbar_exit"]


def test_1_at_the_study_resolution():
    """eta = 0 with Re 40 at 80 across (the study's resolution; Re 0.4 at 40)."""
    visc, inert = run(0.4, 0.0), run(40.0, 0.0, nodes=80)
    assert inert["dxz_max"] > 1.05 * visc["dxz_max"]
    assert inert["dbar_max"] > 1.05 * visc["dbar_max"]


@pytest.mark.parametrize("re, etas", [(0.4, (0.0, 10.0, 40.0)),
                                      (40.0, (0.0, 5.0, 10.0, 20.0, 40.0)),
                                      (80.0, (10.0, 40.0))])
def test_2_membrane_viscosity_cuts_deformation_and_damage(re, etas):
    """At each Re the deformation and d-bar max fall with every step up in eta (by more than 2 %
    each). Re 80 from eta = 10: at eta = 0 its mesh tangles at 40 across (docs/paper/README.md)."""
    rr = [run(re, eta) for eta in etas]
    for a, b in zip(rr, rr[1:]):
        assert b["dbar_max"] < 0.98 * a["dbar_max"], (a["eta"], b["eta"])
        assert deformation(b) < 0.98 * deformation(a), (a["eta"], b["eta"])


@pytest.mark.parametrize("re", [0.4, 40.0])
def test_2_membrane_viscosity_slows_deformation(re):
    """The time at which D_XZ first reaches 0.8 of the eta = 40 run's maximum is later with
    eta = 40 than with eta = 0 (by more than 0.05 l/U)."""
    r0, r40 = run(re, 0.0), run(re, 40.0)
    level = 0.8 * r40["dxz_max"]

    def first(rec):
        s = series(rec)
        m = s["t"] >= 0
        hit = np.nonzero(s["D_xz"][m] >= level)[0]
        assert hit.size, rec["point"]
        return s["t"][m][hit[0]]

    assert first(r40) > first(r0) + 0.05


@pytest.mark.parametrize("eta_from", [0.0, 10.0])
def test_2_viscosity_cuts_most_in_the_inertial_regime(eta_from):
    """The relative cut of D_XZ max and d-bar max from eta = 0 (and from 10, clear of the
    40-across runaway at Re 40, eta = 0) to 40 is larger at Re 40 than at Re 0.4."""
    for key in ("dxz_max", "dbar_max"):
        cut = {re: 1.0 - run(re, 40.0)[key] / run(re, eta_from)[key] for re in (0.4, 40.0)}
        assert cut[40.0] > cut[0.4], (key, cut)


def test_3_viscous_regime_more_effective_at_eta_40():
    """eta = 40: d-bar max and c-bar at exit larger at Re 0.4 than at Re 40 and Re 80."""
    visc = run(0.4, 40.0)
    for re in (40.0, 80.0):
        inert = run(re, 40.0)
        assert visc["dbar_max"] > inert["dbar_max"], re
        assert visc["cbar_exit"] > inert["cbar_exit"], re


def test_4_more_damage_yet_less_uptake_at_re40():
    """eta = 0, Re 40 at 80 across against Re 0.4: d-bar max larger, c-bar at exit lower (each
    by more than 10 %)."""
    visc, inert = run(0.4, 0.0), run(40.0, 0.0, nodes=80)
    assert inert["dbar_max"] > 1.1 * visc["dbar_max"]
    assert inert["cbar_exit"] < 0.9 * visc["cbar_exit"]


@pytest.mark.xfail(strict=True, reason=(
    "at 40 across the Re 40 damage runs away (d-bar max 0.59 against 0.12 at 80 across, "
    "docs/paper/README.md) and the runaway cell takes up more, not less: c-bar at exit 0.071 "
    "against 0.050 at Re 0.4; the conclusion holds at the study's resolution (test above)"))
def test_4_at_the_sweep_resolution():
    visc, inert = run(0.4, 0.0), run(40.0, 0.0)
    assert inert["dbar_max"] > 1.1 * visc["dbar_max"]
    assert inert["cbar_exit"] < 0.9 * visc["cbar_exit"]


@pytest.mark.parametrize("nodes", [40, 80])
def test_fig8_the_damaged_cell_deforms_more_than_the_undamaged_one(nodes):
    """Fig. 8(a), Re 40, Ca 0.2: D_XZ max of the damaged cell above the reference curve without
    damage (by more than 2 %; measured 3 % at the study's 80 across, 23 % at 40), and D_XZ(t)
    not below it from t U/l = 1.5 to the undamaged cell's exit (beyond 1e-3: the two agree
    to 0.006 before the damage saturates)."""
    dam = run(40.0, 0.0, nodes=nodes)
    nod = [r for r in _rows() if float(r["re"]) == 40.0 and r["damage"] == "False"
           and int(r["nodes_across"]) == nodes]
    assert nod, f"no recorded no-damage run at Re 40, {nodes} across in {RESULTS}"
    nod = {k: (float(v) if v not in ("", None) and k not in ("figure", "point", "damage")
               else v) for k, v in nod[-1].items()}
    assert dam["dxz_max"] > 1.02 * nod["dxz_max"]
    a, b = series(dam), series(nod)
    t = b["t"][(b["t"] >= 1.5) & (b["t"] <= nod["exit_time"])]
    assert t.size > 10
    assert np.all(np.interp(t, a["t"], a["D_xz"]) >= np.interp(t, b["t"], b["D_xz"]) - 1e-3)


def test_1_eta_10_differs_at_the_study_resolution_too():
    """The eta = 10 difference of conclusion 1 is not the 40-across resolution: at 80 across the
    Re 40 cell deforms as at 40 (D_XZ max within 2 %) and stays below the Re 0.4 cell (40 across)
    in D_XZ max and d-bar max by more than 5 %."""
    visc, fine, coarse = run(0.4, 10.0), run(40.0, 10.0, nodes=80), run(40.0, 10.0)
    assert fine["dxz_max"] == pytest.approx(coarse["dxz_max"], rel=0.02)
    assert fine["dxz_max"] < 0.95 * visc["dxz_max"]
    assert fine["dbar_max"] < 0.95 * visc["dbar_max"]


def test_fig16_the_spiral_damages_and_takes_up_more_than_re40_at_80_across():
    """Fig. 16 at the study's resolution (eta = 10, 80 across): the Re 80 cell's d-bar max and
    a3/2a max above the Re 40 cell's by more than 5 %, and its c-bar at exit higher, also as
    c-bar / B (the solute that came through the membrane, B the uptake balance)."""
    spiral, inert = run(80.0, 10.0, nodes=80), run(40.0, 10.0, nodes=80)
    assert spiral["dbar_max"] > 1.05 * inert["dbar_max"]
    assert spiral["height_max"] > 1.05 * inert["height_max"]
    assert spiral["cbar_exit"] > inert["cbar_exit"]
    assert (spiral["cbar_exit"] / spiral["uptake_balance"]
            > inert["cbar_exit"] / inert["uptake_balance"])


def _balanced(min_re, max_re):
    rows = [r for r in _rows() if r.get("uptake_balance") not in ("", None)
            and min_re <= float(r["re"]) <= max_re]
    assert rows, f"no run with an uptake balance at Re {min_re}-{max_re} in {RESULTS}"
    return [(r["point"], float(r["uptake_balance"])) for r in rows]


def test_uptake_balance_of_the_viscous_regime_runs():
    """Re 0.4 (the cell slow through the cross-slot): the solute gained inside by the exit is
    what came through the membrane within 3 % (uptake_balance; measured 0.98-1.01)."""
    for point, b in _balanced(0.0, 1.0):
        assert abs(b - 1.0) < 0.03, point


@pytest.mark.xfail(strict=True, reason=(
    "the transport's default (link_flux, linear refill) gains solute that never crossed the "
    "membrane as the inertial-regime cell moves far and fast: uptake_balance at the exit 1.087 "
    "(Re 40, eta 10) and 1.26 (Re 80, eta 10) at 80 across, 1.26 at 40 across "
    "(docs/transport_membrane_bc.md); their c-bar at exit is high by that factor"))
def test_uptake_balance_of_the_inertial_regime_runs():
    """Re 40 and 80: uptake_balance at the exit within 3 % of 1, as at Re 0.4."""
    for point, b in _balanced(10.0, 100.0):
        assert abs(b - 1.0) < 0.03, point


def _no_damage(re, nodes):
    nod = [r for r in _rows() if float(r["re"]) == re and r["damage"] == "False"
           and int(r["nodes_across"]) == nodes]
    assert nod, f"no recorded no-damage run at Re {re}, {nodes} across in {RESULTS}"
    return {k: (float(v) if v not in ("", None) and k not in ("figure", "point", "damage")
                else v) for k, v in nod[-1].items()}


def _largest_gap(dam, nod):
    """max |D_XZ,damaged(t) - D_XZ,undamaged(t)| over 0 <= t <= the undamaged cell's exit."""
    a, b = series(dam), series(nod)
    t = b["t"][(b["t"] >= 0.0) & (b["t"] <= nod["exit_time"])]
    return float(np.max(np.abs(np.interp(t, a["t"], a["D_xz"]) - np.interp(t, b["t"], b["D_xz"]))))


def test_fig8_at_re04_damage_leaves_the_deformation_as_it_is():
    """Fig. 8(a): "in the viscous regime, due to the relatively small membrane damage, there is
    visually no difference" between D_XZ(t) with and without damage. Here (40 across) the two
    differ by less than 5 % of the peak over the cross-slot (measured 0.0067, 1.6 %), less than
    a third of the Re 40 cell's gap at 80 across (0.024)."""
    gap04 = _largest_gap(run(0.4, 0.0), _no_damage(0.4, 40))
    gap40 = _largest_gap(run(40.0, 0.0, nodes=80), _no_damage(40.0, 80))
    assert gap04 < 0.05 * _no_damage(0.4, 40)["dxz_max"]
    assert gap04 < gap40 / 3.0
