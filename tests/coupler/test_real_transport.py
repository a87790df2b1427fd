"""The real transport adapter (transport_lbm.participant) in the coupler: uptake through a
permeable membrane, none through an intact one, conservation, and bitwise replay."""

import numpy as np
import pytest

from coupler.config import case_from_dict
from coupler.record import Recorder
from coupler.registry import create
from coupler.transports.inprocess import run_inprocess
from coupler.transports.replay import run_replay

SHAPE = (16, 12, 16)
CENTER = [(n - 1) / 2 for n in SHAPE]


def tiny_case(steps=12, damage=0.5, rate=2e-3, **transport):
    d = {"coupling": {"steps": steps, "transport": "inprocess"},
         "flow": {"scene": "shear", "shape": list(SHAPE), "shear_rate": rate},
         "membrane": {"law": "neohookean", "G_s": 5e-3,
                      "mesh": {"kind": "octahedron", "refinement": 2, "radius": 3.0,
                               "center": CENTER},
                      "damage": {"Y_D": 1e30, "k_p": 0.02}, "initial_damage": damage},
         "transport": {"diffusivity": 0.1, **transport}}
    return case_from_dict(d)


def run(case, with_membrane=False):
    ps = [create(r, case) for r in case.roles]
    res = {r.role: r for r in run_inprocess(ps, case.coupling.steps)}
    if with_membrane:
        return ps[-1], res["transport"].diagnostics, res["membrane"].diagnostics
    return ps[-1], res["transport"].diagnostics


def test_uptake_through_a_damaged_membrane_and_none_through_an_intact_one():
    tp, d = run(tiny_case(60, damage=0.5))
    c = np.array(d["transport.c_inside"])
    assert c[0] > 0 and np.all(np.diff(c) > 0) and c[-1] < 1
    # nodes that change side as the cell deforms are refilled from their new side
    # (transport_lbm.membrane_bc.refill_flipped), which is not conservative: the solute lost
    # is at most c_out per flipped node
    tot = np.array(d["transport.total_solute"])
    flipped = abs(d["transport.inside_nodes"][-1] - d["transport.inside_nodes"][0])
    assert abs(tot[-1] - tot[0]) <= 1.0 * flipped + 1e-9
    tp0, d0 = run(tiny_case(60, damage=0.0))
    assert max(abs(v) for v in d0["transport.c_inside"]) < 1e-3
    assert c[-1] > 20 * max(abs(v) for v in d0["transport.c_inside"])


def test_uptake_rate_matches_the_permeability_at_the_first_step():
    """At the first step the inside is empty and the outside full: the solute moved in is
    P A c_out (A the membrane area, P = k_p d = 0.01), less the half-cell diffusion resistance
    of the link flux (about P / (2 D) = 5 %); at rest the total solute is conserved."""
    tp, d, dm = run(tiny_case(20, damage=0.5, rate=0.0), with_membrane=True)
    tot = np.array(d["transport.total_solute"])
    np.testing.assert_allclose(tot, tot[0], rtol=1e-13)
    expected = 0.01 * dm["membrane.area"][0]
    np.testing.assert_allclose(d["transport.membrane_flux"][0], expected, rtol=0.15)
    n = np.array(d["transport.solute_inside"])
    assert np.all(np.diff(n) > 0) and np.diff(n)[-1] < np.diff(n)[0]  # slows as c-bar grows


@pytest.mark.parametrize("scheme", ["serial", "concurrent"])
def test_transport_replay_is_bitwise(tmp_path, scheme):
    case = tiny_case(10)
    ps = [create(r, case) for r in case.roles]
    recs = {p.role: Recorder(tmp_path / "interface", p.role) for p in ps}
    live = {r.role: r for r in run_inprocess(ps, 10, scheme, recorders=recs)}
    result, diffs = run_replay(create("transport", case), tmp_path / "interface")
    assert diffs == {}  # the transport writes nothing: its diagnostics are the check
    assert result.diagnostics == live["transport"].diagnostics
    assert live["transport"].diagnostics["transport.c_inside"][-1] > 0


def test_uptake_balance_compares_the_solute_gained_inside_with_the_membrane_inflow():
    # transport.uptake_balance = (solute inside - its initial value) / (membrane_flux summed
    # over every step): 1 where solute enters only through the membrane. The link-flux scheme
    # is conservative at rest, so after the first step it is 1 to round-off; the deforming
    # cell's refilled nodes then move it by a few per cent (measured 1.05-1.11 here)
    tp, d = run(tiny_case(40, damage=0.5))
    b = np.array(d["transport.uptake_balance"])
    total = np.array(d["transport.membrane_inflow_total"])
    flux = np.array(d["transport.membrane_flux"])
    assert abs(b[0] - 1.0) < 1e-4
    assert np.all((b > 0.95) & (b < 1.15))
    assert total[-1] == pytest.approx(flux.sum(), rel=1e-12)  # diagnostics every step here
    sin = np.array(d["transport.solute_inside"])  # the gains between samples add up
    assert np.allclose(b[1:] * total[1:] - b[0] * total[0], sin[1:] - sin[0], rtol=1e-9,
                       atol=1e-12)
    # the run's end names a balance off by more than BALANCE_WARN (here within it: silent)
    from transport_lbm.participant import BALANCE_WARN

    assert abs(b[-1] - 1.0) < BALANCE_WARN
    # an intact membrane lets nothing in: no balance to take
    _, d0 = run(tiny_case(6, damage=0.0))
    assert np.all(np.isnan(d0["transport.uptake_balance"]))
    assert np.all(np.array(d0["transport.membrane_inflow_total"]) == 0.0)


def test_an_uptake_balance_off_by_more_than_its_bound_is_named_at_the_end(capsys, monkeypatch):
    """finalize says so on stderr when |uptake_balance - 1| > BALANCE_WARN (the bound lowered
    here below the tiny case's measured 1.05-1.11)."""
    import transport_lbm.participant as tp

    monkeypatch.setattr(tp, "BALANCE_WARN", 0.01)
    run(tiny_case(40, damage=0.5))
    err = capsys.readouterr().err
    assert "transport: the solute inside the membrane is" in err and "uptake_balance" in err
