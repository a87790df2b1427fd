"""The converter's refusals match the measured stability map (docs/validation/stability_map.md).

``docs/validation/stability_map.json`` holds every point of the map (the ``[case]`` table, the
measured verdict) and, under ``boundaries``, the pairs that bracket each fitted bound: a point
just inside (measured stable) and one just outside (measured unstable). The converter
(:func:`coupler.groups.expand_case`) must accept the first and refuse the second with a
:class:`~runtime.errors.CaseError` naming the bound's key; the accuracy bounds must warn on the
measured-inaccurate point and stay silent on the accurate one. Slow: the just-inside point of the
inertial bound runs to its end.
"""

from __future__ import annotations

import json
import tomllib
import warnings
from pathlib import Path

import pytest

from coupler.groups import MEASURED_BOUNDS, expand_case
from flow_lbm.units import AccuracyWarning
from runtime.errors import CaseError

ROOT = Path(__file__).resolve().parents[2]
MAP = json.loads((ROOT / "docs" / "validation" / "stability_map.json").read_text())
POINTS = {p["id"]: p for p in MAP["points"]}
BOUNDARIES = MAP["boundaries"]
REFUSALS = [b for b in BOUNDARIES if b["kind"] == "refuse"]
WARNINGS = [b for b in BOUNDARIES if b["kind"] == "warn"]


def _expand(point_id: str):
    """The converter on a map point's ``[case]`` table; the accuracy warnings it gave."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        expand_case({"case": dict(POINTS[point_id]["case"])})
    return [str(w.message) for w in caught if issubclass(w.category, AccuracyWarning)]


def test_the_map_has_its_boundaries():
    """Every bound of coupler.groups.MEASURED_BOUNDS is bracketed by two measured points."""
    assert {b["bound"] for b in BOUNDARIES} >= {"weber", "lattice_G_s", "tau_high"}
    for b in REFUSALS:
        assert POINTS[b["inside"]]["verdict"] in ("stable", "stable_inaccurate")
        assert POINTS[b["outside"]]["verdict"] == "unstable"
    for b in WARNINGS:
        assert POINTS[b["inside"]]["verdict"] == "stable"
        assert POINTS[b["outside"]]["verdict"] == "stable_inaccurate"


@pytest.mark.parametrize("b", REFUSALS, ids=lambda b: b["bound"])
def test_just_inside_is_accepted_and_just_outside_refused(b):
    _expand(b["inside"])
    with pytest.raises(CaseError) as err:
        _expand(b["outside"])
    msg = str(err.value)
    assert msg.startswith(b["key"] + ":"), msg
    assert "stability_map.md" in msg and "\n" not in msg


@pytest.mark.parametrize("b", WARNINGS, ids=lambda b: b["bound"])
def test_inaccurate_side_warns(b):
    assert not any(b["marker"] in m for m in _expand(b["inside"]))
    got = _expand(b["outside"])
    assert any(m.startswith(b["key"] + ":") and b["marker"] in m for m in got), got


def test_the_solute_warning_sits_between_the_measured_transport_runs():
    """The transport alone: the smallest tau_g without a 1 % undershoot is accepted silently,
    the next one below it warns (the shipped Re 0.4 case, tau 1, pe chosen for tau_g)."""
    runs = sorted(MAP["transport"], key=lambda r: r["tau_g"])
    ok = min((r for r in runs if r["verdict"] == "stable"), key=lambda r: r["tau_g"])
    bad = max((r for r in runs if r["verdict"] == "stable_inaccurate"), key=lambda r: r["tau_g"])
    assert bad["tau_g"] < ok["tau_g"] and bad["c_min_rel"] < -0.01 <= ok["c_min_rel"]
    data = tomllib.loads((ROOT / "cases" / "paper" / "re0.4.toml").read_text())
    c, n = data["case"], data["case"]["nodes_across"]
    u_a = (c["tau"] - 0.5) / 3.0 * c["re"] / n * c["a_over_l"] * 0.5 * n  # U a, W = n
    for r, warned in ((ok, False), (bad, True)):
        data["case"]["pe"] = u_a / ((r["tau_g"] - 0.5) / 4.0) * (1 - 1e-9)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            out = expand_case(dict(data))
        assert out["case"]["lattice"]["tau_solute"] == pytest.approx(r["tau_g"], rel=1e-6)
        assert any(str(w.message).startswith("case.pe:") for w in caught) == warned


def test_the_bounds_are_the_fitted_ones():
    """The converter's constants are the values fitted from the map (no copy drifts)."""
    for name, value in MAP["fitted"].items():
        assert MEASURED_BOUNDS[name] == pytest.approx(value, rel=1e-9), name


@pytest.mark.parametrize("name", ["re0.4", "re40", "re80"])
def test_shipped_cases_stay_accepted(name):
    data = tomllib.loads((ROOT / "cases" / "paper" / f"{name}.toml").read_text())
    expand_case(data)


@pytest.mark.slow
def test_the_just_inside_point_runs(tmp_path):
    """The stable point next to the inertial bound (Re Ca at 16 across) runs to t U/l = 1.5
    through the cell's largest deformation, with the membrane volume within the measured drift
    (+ 50 %); 34 s on two busy cores."""
    from coupler.config import case_from_dict
    from coupler.launch import run_case

    b = next(b for b in REFUSALS if b["bound"] == "weber")
    p = POINTS[b["inside"]]
    data = {"case": dict(p["case"]), "coupling": {"plots": False, "checkpoint_every": 0},
            "flow": {"output_every": 0, "background_dir": str(tmp_path / "bg")},
            "membrane": {"output_every": 0, "diagnostics_every": 5},
            "transport": {"output_every": 0}}
    case = case_from_dict(data)
    summary = run_case(case, tmp_path / "run", transport="inprocess", progress=False)
    assert summary["status"] == "completed"
    assert summary["steps"] == case.coupling.steps
    drift = abs(summary["final"]["membrane.volume_change"])
    assert drift <= 1.5 * p["measured"]["volume_drift"] + 1e-3


def _late_damage_case(nodes_across, t_end, ca=0.2):
    """The map's Re 40 case (lambda_mu 5, damage on) at a resolution and a length."""
    data = tomllib.loads((ROOT / "cases" / "paper" / "re40.toml").read_text())
    data["case"].update(nodes_across=nodes_across, t_end=t_end, ca=ca, pe=10.0)
    return {"case": data["case"]}


def test_late_damage_below_40_across_is_refused_where_it_tangled():
    """Re Ca = 8 with damage: 24 across tangled at t U/l = 1.9 and 32 across at 2.1 (the
    error-vs-time run to 3.8), every point ran to t_end = 1.5; at Re Ca = 4 nothing was
    measured beyond 1.5, so only a warning; 40 across ran to 4.5."""
    b = MEASURED_BOUNDS
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AccuracyWarning)
        expand_case(_late_damage_case(32, b["t_end_coarse"]))
        expand_case(_late_damage_case(b["coarse_nodes"], 4.5))
        for n in (24, 32):
            with pytest.raises(CaseError) as err:
                expand_case(_late_damage_case(n, 3.8))
            assert str(err.value).startswith("case.t_end:"), str(err.value)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        expand_case(_late_damage_case(32, 3.8, ca=0.1))
    assert any(str(w.message).startswith("case.t_end:") for w in caught)


def test_late_damage_in_the_spiral_regime_below_the_study_resolution_is_warned():
    """Re 80, Ca 0.2, eta 0, damage, with the spiral seeded: the mesh tangled at t U/l = 1.40
    at 40 across (cases/paper/study/re80_eta.toml) and the node force passed the bound at 1.31
    at 48 across, outside the map (its Re 100 points keep the symmetric flow and ran to 1.5): a
    warning naming case.t_end at both; none at t_end 1.3, at eta 10 (ran to 4.5), without
    damage, at Re 40, or at the study's 80 across."""
    b = MEASURED_BOUNDS
    data = tomllib.loads((ROOT / "cases" / "paper" / "re80.toml").read_text())
    case = dict(data["case"], nodes_across=40, t_end=4.5)

    def late(c):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            expand_case({"case": c})
        return [str(w.message) for w in caught if "tangled at t U/l = 1.40" in str(w.message)]

    msg, = late(case)
    assert msg.startswith("case.t_end: 4.5 beyond t U/l = 1.3 with damage at Re = 80"), msg
    assert len(late(dict(case, nodes_across=48))) == 1
    for other in (dict(case, t_end=b["t_end_late"]), dict(case, eta=10.0),
                  dict(case, nodes_across=b["late_nodes"]),
                  dict(case, damage=False), dict(case, re=40.0, lambda_mu=5.0, pe=20.0)):
        assert late(other) == []


def test_bgk_with_late_damage_is_refused_where_it_failed():
    """The Re 40, Ca 0.2 cell (Re Ca = 8, damage) at 40 across with BGK stopped on the membrane
    force at t U/l = 1.93 where TRT ran to 3.8 (docs/validation/swapped_solvers.md): refused
    beyond t_end_bgk up to 40 across, warned above (not measured), accepted with TRT, up to
    t_end_bgk, at Re Ca = 4 and at eta = 10."""
    b = MEASURED_BOUNDS

    def bgk(case, collision="bgk"):
        data = dict(case, flow={"collision": collision})
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            expand_case(data)
        return [str(w.message) for w in caught if str(w.message).startswith("flow.collision:")]

    with pytest.raises(CaseError) as err:
        bgk(_late_damage_case(b["bgk_nodes"], 3.8))
    assert str(err.value).startswith("flow.collision: 'bgk' with damage at Re Ca = 8"), err.value
    assert "swapped_solvers.md" in str(err.value)
    assert len(bgk(_late_damage_case(48, 3.8))) == 1
    for ok in (bgk(_late_damage_case(b["bgk_nodes"], 3.8), collision="trt"),
               bgk(_late_damage_case(b["bgk_nodes"], b["t_end_bgk"])),
               bgk(_late_damage_case(b["bgk_nodes"], 3.8, ca=0.1))):
        assert ok == []
    eta = _late_damage_case(b["bgk_nodes"], 3.8)
    eta["case"]["eta"] = b["weber_eta"]
    assert bgk(eta) == []


@pytest.mark.parametrize("name, transport, warned", [
    ("re0.4", {}, False),                                  # U/D 0.25: balance within 1 %
    ("re40", {}, True),                                    # U/D 1.25: 1.087 at the exit
    ("re80", {}, True),
    ("re40", {"membrane_scheme": "gradient"}, False),      # 1.006 / 0.988 measured
    ("re40", {"membrane_refill": "nearest"}, False),       # bounded (0.86-0.89)
])
def test_the_transport_gain_is_warned_where_it_was_measured(name, transport, warned):
    """The converter warns (transport.membrane_scheme) from U/D = TRANSPORT_GAIN_UD with the
    default link_flux and linear refill, where the uptake balance was measured off by 9-26 %
    (docs/transport_membrane_bc.md), and not for the Re 0.4 cell or the other treatments."""
    data = tomllib.loads((ROOT / "cases" / "paper" / f"{name}.toml").read_text())
    if transport:
        data["transport"] = {**data.get("transport", {}), **transport}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        expand_case(data)
    got = [str(w.message) for w in caught if issubclass(w.category, AccuracyWarning)
           and str(w.message).startswith("transport.membrane_scheme:")]
    assert bool(got) == warned, got
