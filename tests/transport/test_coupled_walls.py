"""The transport in the coupled cross-slot takes the flow's walls through the contract
(flow.solid, flow.wall_offset): closed-box conservation with the developed flow, empty solid
nodes, the halfway-wall refusal, and a scene with flow and transport but no membrane."""

import numpy as np
import pytest

from coupler.config import case_from_dict
from coupler.contract import ContractError, Declaration, check_declarations
from coupler.registry import create
from coupler.transports.inprocess import run_inprocess

FACES = ("x_lo", "x_hi", "y_lo", "y_hi", "z_lo", "z_hi")
DEMO_FACES = {"x_lo": {"kind": "inflow", "value": 1.0}, "x_hi": {"kind": "inflow", "value": 1.0},
              "y_lo": {"kind": "zero_flux"}, "y_hi": {"kind": "zero_flux"},
              "z_lo": {"kind": "outflow"}, "z_hi": {"kind": "outflow"}}


def crossslot_case(steps, boundaries, wall_offset=0.5, **transport):
    d = {"coupling": {"steps": steps, "transport": "inprocess"},
         "flow": {"scene": "crossslot", "resolution": 6, "arm_length": 1.0, "u_mean": 0.02,
                  "tau": 0.8, "spinup_steps": 100, "wall_offset": wall_offset},
         "transport": {"diffusivity": 0.02, "boundaries": boundaries, **transport}}
    return case_from_dict(d)


def run(case):
    ps = [create(r, case) for r in case.roles]
    res = {r.role: r for r in run_inprocess(ps, case.coupling.steps)}
    return ps, res


def test_flow_and_transport_without_membrane_run_on_the_flows_walls():
    """[flow] + [transport], no [membrane] (refused before: the node velocities the flow
    writes had no size): the run goes, the transport's solid nodes are the flow's and stay
    empty, and the inlets fill the channel."""
    case = crossslot_case(30, DEMO_FACES, initial_outside=0.0)
    assert case.roles == ("flow", "transport")
    ps, res = run(case)
    flow, tp = ps
    assert np.array_equal(tp.solver.solid, flow.solver.solid) and tp.solver.solid.any()
    d = res["transport"].diagnostics
    assert max(d["transport.solute_in_solid_max"]) == 0.0
    tot = np.array(d["transport.total_solute"])
    assert tot[0] > 0 and np.all(np.diff(tot) > 0)
    assert res["transport"].summary["transport.solute_in_solid_max"] == 0.0


def test_closed_crossslot_with_flow_conserves_solute_to_round_off():
    """Every face zero-flux (openings closed for the solute), the developed cross-slot flow
    advecting: 200 steps, total solute constant to 1e-13 relative, no solute in a solid node
    (figure: solute_in_solid_max = 0.0 at every diagnostics step)."""
    case = crossslot_case(200, {f: {"kind": "zero_flux"} for f in FACES})
    ps, res = run(case)
    d = res["transport"].diagnostics
    tot = np.array(d["transport.total_solute"])
    print("drift", np.abs(tot / tot[0] - 1).max(), "solid max", max(d["transport.solute_in_solid_max"]))
    assert np.abs(tot / tot[0] - 1).max() < 1e-13
    assert max(d["transport.solute_in_solid_max"]) == 0.0
    c = ps[1].solver.concentration()
    assert np.all(c[ps[1].solver.solid] == 0.0)
    assert c[~ps[1].solver.solid].max() > 1.01  # the flow did move solute about


def test_walls_off_halfway_are_refused():
    """Refused when the transport is built from the case (before any output), and by the
    transport of any flow that writes flow.wall_offset != 0.5 at initialization."""
    from runtime.errors import CaseError
    from coupler.participant import ParticipantFailed
    from transport_lbm.participant import TransportParticipant

    case = crossslot_case(2, DEMO_FACES, wall_offset=0.4)
    msg = r"flow.wall_offset: the transport's walls are halfway .* 0.4 beyond the last fluid"
    with pytest.raises(CaseError, match="^" + msg):
        create("transport", case)
    flow = create("flow", case)
    with pytest.raises(ParticipantFailed, match=msg):
        run_inprocess([flow, TransportParticipant(case.sections["transport"])], 2)


def test_contract_drops_an_optional_read_of_unsized_fields_and_keeps_required_ones():
    lat = (8, 6, 8)
    flow = Declaration("flow", writes={"flow.velocity": ((3,) + lat, "float64"),
                                       "membrane.velocities": (("N", 3), "float64")})
    tp = Declaration("transport", writes={}, reads={"flow.velocity": True,
                                                    "membrane.velocities": False})
    plan = check_declarations([flow, tp])
    assert plan.roles == ("flow", "transport")
    assert "membrane.velocities" not in plan.readers
    assert plan.inputs("transport", "step") == ("flow.velocity",)
    need = Declaration("transport", writes={}, reads={"flow.velocity": True,
                                                      "membrane.velocities": True})
    with pytest.raises(ContractError, match="membrane.velocities: size N is not fixed"):
        check_declarations([flow, need])


def test_crossslot_transport_restart_is_bitwise(tmp_path):
    """Flow + transport with walls, checkpointed at step 5 of 12: the restart gives the
    concentration of the run in one go, bitwise (the solid nodes come again from the flow's
    once-fields; the largest solute-in-solid value seen is carried over)."""
    from coupler.config import load_case
    from coupler.launch import run_case
    from runtime.output import read_lattice

    path = tmp_path / "case.toml"
    faces = "\n".join(f"{k} = {{ kind = \"{v['kind']}\"" + (f", value = {v['value']}" if "value" in v
                      else "") + " }" for k, v in DEMO_FACES.items())
    path.write_text("\n".join([
        "[coupling]", "steps = 12", "checkpoint_every = 5", "plots = false",
        "[flow]", 'scene = "crossslot"', "resolution = 6", "arm_length = 1.0", "u_mean = 0.02",
        "tau = 0.8", "spinup_steps = 6",
        "[transport]", "diffusivity = 0.02", "initial_outside = 0.0", "output_every = 4",
        "[transport.boundaries]", faces]) + "\n")
    full = run_case(load_case(path), tmp_path / "full", transport="inprocess", progress=False)
    run_case(load_case(path, steps=5), tmp_path / "rs", transport="inprocess", progress=False)
    rs = run_case(load_case(path), tmp_path / "rs", transport="inprocess", progress=False,
                  restart=True)
    a = read_lattice(tmp_path / "full" / "transport.h5", 12, "concentration")
    b = read_lattice(tmp_path / "rs" / "transport.h5", 12, "concentration")
    np.testing.assert_array_equal(a, b)
    assert a.max() > 0
    for s in (full, rs):
        assert s["final"]["transport.solute_in_solid_max"] == 0.0
