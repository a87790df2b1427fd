"""The interface contract: start-up checks name the field, routing follows the step order."""

import numpy as np
import pytest

from coupler.contract import FIELDS, INIT, ContractError, Declaration, Scheme, check_array, \
    check_declarations, describe
from coupler.toy import ToyFlow, ToyMembrane, ToyTransport
from coupler.transports.inprocess import run_inprocess
from coupler.participant import ParticipantFailed


def good(n=12, m=20, lat=(4, 5, 6)):
    return [
        Declaration("flow", writes={"flow.velocity": ((3,) + lat, "float64"),
                                    "membrane.velocities": (("N", 3), "float64")},
                    reads={"membrane.positions": True, "membrane.forces": True}),
        Declaration("membrane", writes={"membrane.triangles": ((m, 3), "int64"),
                                        "membrane.positions": ((n, 3), "float64"),
                                        "membrane.forces": ((n, 3), "float64"),
                                        "membrane.permeability": ((m,), "float64")},
                    reads={"membrane.velocities": True}),
        Declaration("transport", writes={}, reads={"flow.velocity": True,
                                                   "membrane.positions": True,
                                                   "membrane.permeability": True,
                                                   "membrane.triangles": True}),
    ]


def replace(decls, role, writes=None, reads=None):
    out = []
    for d in decls:
        if d.role == role:
            d = Declaration(role, writes=dict(d.writes, **(writes or {})),
                            reads=dict(d.reads, **(reads or {})))
        out.append(d)
    return out


def test_contract_lists_the_interface_fields():
    assert {"membrane.triangles", "membrane.positions", "membrane.forces",
            "membrane.velocities", "membrane.permeability", "flow.velocity",
            "flow.inside", "flow.solid", "flow.wall_offset"} == set(FIELDS)
    assert FIELDS["flow.velocity"].shape == (3, "nx", "ny", "nz")
    assert FIELDS["membrane.triangles"].once and FIELDS["membrane.triangles"].dtype == "int64"
    text = describe()
    assert "`membrane.forces`" in text and "serial: membrane.forces -> flow.step" in text


def test_good_declarations_give_concrete_shapes():
    plan = check_declarations(good())
    assert plan.shapes["membrane.velocities"] == (12, 3)
    assert plan.shapes["flow.velocity"] == (3, 4, 5, 6)
    assert plan.roles == ("flow", "membrane", "transport")


@pytest.mark.parametrize("role, writes, reads, match", [
    ("membrane", {"membrane.force": ((12, 3), "float64")}, None, r"membrane\.force: not an "
     r"interface field.*did you mean membrane\.forces"),
    ("membrane", {"membrane.forces": ((12, 2), "float64")}, None,
     r"membrane\.forces: declared shape \(12, 2\).*\(N, 3\)"),
    ("membrane", {"membrane.forces": ((12, 3, 1), "float64")}, None,
     r"membrane\.forces: declared shape .* 3 axes"),
    ("membrane", {"membrane.permeability": ((20,), "float32")}, None,
     r"membrane\.permeability: declared dtype 'float32'"),
    ("membrane", {"membrane.forces": ((11, 3), "float64")}, None,
     r"membrane\.forces: N=11, but membrane\.positions has N=12"),
    ("flow", {"membrane.positions": ((12, 3), "float64")}, None,
     r"membrane\.positions: written by membrane in the contract"),
    ("transport", None, {"membrane.forces": True},
     r"membrane\.forces: participant 'transport' reads it, but the contract's readers are flow"),
])
def test_bad_declarations_name_the_field(role, writes, reads, match):
    with pytest.raises(ContractError, match=match):
        check_declarations(replace(good(), role, writes, reads))


def test_missing_required_write_and_absent_writer_name_the_field():
    decls = good()
    mem = decls[1]
    w = dict(mem.writes)
    del w["membrane.permeability"]
    decls[1] = Declaration("membrane", writes=w, reads=mem.reads)
    with pytest.raises(ContractError, match=r"membrane\.permeability: participant 'membrane' "
                                             "must write it"):
        check_declarations(decls)
    with pytest.raises(ContractError, match=r"membrane\.positions: participant 'flow' requires "
                                             "it, but the scene has no membrane"):
        check_declarations([good()[0]])
    plan = check_declarations([Declaration("flow", good()[0].writes,
                                           {"membrane.positions": False})])
    assert plan.readers == {}


def test_step_order_fixes_the_time_levels():
    serial = check_declarations(good(), Scheme.SERIAL)
    assert serial.stages_of("membrane") == ("forces", "move")
    assert serial.inputs("membrane", "move") == ("membrane.velocities",)
    assert serial.inputs("membrane", "forces") == ()
    assert serial.source("membrane.positions", "flow", 0) == INIT
    assert serial.source("membrane.positions", "flow", 5) == 4
    assert serial.source("membrane.positions", "transport", 5) == 5
    assert serial.source("flow.velocity", "transport", 5) == 5
    assert serial.receivers("flow.velocity", INIT, 10) == ("transport",)  # at initialization
    assert serial.init_inputs("membrane") == ()
    assert serial.init_inputs("flow") == ("membrane.positions",)
    assert set(serial.init_inputs("transport")) == {"membrane.triangles", "membrane.positions",
                                                    "flow.velocity"}
    assert serial.receivers("membrane.velocities", INIT, 10) == ()
    assert serial.receivers("membrane.positions", 9, 10) == ("transport",)
    conc = check_declarations(good(), Scheme.CONCURRENT)
    assert conc.source("flow.velocity", "transport", 0) == INIT
    assert conc.source("flow.velocity", "transport", 5) == 4
    assert conc.source("membrane.permeability", "transport", 5) == 5
    assert conc.receivers("flow.velocity", INIT, 10) == ("transport",)
    assert conc.source("membrane.positions", "transport", 0) == INIT
    assert conc.receivers("flow.velocity", 9, 10) == ()


def test_check_array_names_the_field():
    plan = check_declarations(good())
    check_array(plan, "membrane.forces", np.zeros((12, 3)))
    with pytest.raises(ContractError, match=r"membrane\.forces: written with shape \(12, 2\)"):
        check_array(plan, "membrane.forces", np.zeros((12, 2)))
    with pytest.raises(ContractError, match=r"membrane\.triangles: written with dtype int32"):
        check_array(plan, "membrane.triangles", np.zeros((20, 3), np.int32))
    with pytest.raises(ContractError, match=r"flow\.velocity: written as list"):
        check_array(plan, "flow.velocity", [0.0])


def test_participant_declaring_a_wrong_shape_fails_at_start_up():
    with pytest.raises(ParticipantFailed, match=r"membrane\.forces: declared shape \(12, 2\)"):
        run_inprocess([ToyFlow({}), ToyMembrane({"bad_shape": True}), ToyTransport({})], 5)


class ShortForces(ToyMembrane):
    def advance(self, stage, step, inputs):
        out = super().advance(stage, step, inputs)
        if stage == "forces" and step == 2:
            out["membrane.forces"] = out["membrane.forces"][:-1]
        return out


def test_participant_writing_a_wrong_shape_fails_naming_the_field():
    with pytest.raises(ParticipantFailed) as info:
        run_inprocess([ToyFlow({}), ShortForces({}), ToyTransport({})], 5)
    msg = str(info.value)
    assert info.value.role == "membrane"
    assert "membrane.forces: written with shape (11, 3), expected (12, 3)" in msg
    assert "at step 2" in msg
