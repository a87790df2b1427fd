"""The real membrane adapter (membrane_fem.participant) in the coupler: the ellipsoid measures,
prescribed damage, an in-process run with the real flow, and bitwise replay."""

import numpy as np
import pytest

from coupler.config import case_from_dict
from runtime.errors import CaseError
from coupler.record import Recorder
from coupler.registry import create
from coupler.transports.inprocess import run_inprocess
from coupler.transports.replay import run_replay
from membrane_fem.mesh import octahedron_sphere
from membrane_fem.participant import MembraneParticipant, inertia_ellipsoid

SHAPE = (16, 12, 16)
CENTER = [(n - 1) / 2 for n in SHAPE]
RATE = 2e-3


def tiny_case(steps=12, transport=True):
    d = {"coupling": {"steps": steps, "transport": "inprocess"},
         "flow": {"scene": "shear", "shape": list(SHAPE), "shear_rate": RATE},
         "membrane": {"law": "neohookean", "G_s": 5e-3,
                      "mesh": {"kind": "octahedron", "refinement": 2, "radius": 3.0,
                               "center": CENTER},
                      "damage": {"Y_D": 0.0, "Y_C": 2.0, "k_p": 0.02}}}
    if transport:
        d["transport"] = {"diffusivity": 0.1}
    return case_from_dict(d)


def test_inertia_ellipsoid_of_a_rotated_ellipsoid():
    x, t = octahedron_sphere(4)
    axes = np.array([2.0, 1.0, 0.5])
    th = 0.3
    R = np.array([[np.cos(th), 0, -np.sin(th)], [0, 1, 0], [np.sin(th), 0, np.cos(th)]])
    y = (x * axes) @ R.T + [3.0, -1.0, 2.0]
    e = inertia_ellipsoid(y, t)
    # a polyhedron inscribed in the ellipsoid: axes 0.3 % short at 2048 triangles
    np.testing.assert_allclose([e["L"], e["W"], e["B"]], axes, rtol=5e-3)
    assert abs(e["D_taylor"] - 1.5 / 2.5) < 2e-3
    assert abs(e["theta"] - th) < 1e-6
    assert inertia_ellipsoid(x, t)["D_taylor"] < 1e-3


def test_initial_damage_prescribes_the_permeability():
    section = {"law": "neohookean", "G_s": 1e-2, "mesh": {"refinement": 2, "radius": 3.0},
               "damage": {"Y_D": 1e30, "k_p": 0.04}, "initial_damage": 0.25}
    p = MembraneParticipant(section)
    p.initialize(None, {})  # the membrane adapter needs nothing from the context
    out = p.advance("forces", 0, {})
    np.testing.assert_allclose(out["membrane.permeability"], 0.01)
    np.testing.assert_allclose(p.membrane.factor, 0.75)
    with pytest.raises(CaseError, match="membrane.initial_damage"):
        MembraneParticipant({"initial_damage": 0.5})
    with pytest.raises(CaseError, match="membrane.initial_damage"):
        MembraneParticipant({"initial_damage": 2.0, "damage": {}})


def test_capsule_deforms_in_the_real_shear_flow():
    case = tiny_case(200, transport=False)
    ps = [create(r, case) for r in case.roles]
    res = {r.role: r for r in run_inprocess(ps, 200)}
    d = res["membrane"].diagnostics
    D = np.array(d["membrane.D_taylor"])
    assert D[0] < 0.01 and D[-1] > 0.05 and np.all(np.diff(D) > -1e-4)  # grows
    theta = np.degrees(d["membrane.theta"][-1])
    assert 30 < theta < 46  # starts at 45 degrees, turns towards the flow
    assert abs(d["membrane.volume_change"][-1]) < 1e-3
    assert d["membrane.d_max"][-1] > 0  # Y_D = 0: any strain damages
    np.testing.assert_allclose(d["membrane.cz"][-1], CENTER[2], atol=1e-6)


@pytest.mark.parametrize("scheme", ["serial", "concurrent"])
def test_membrane_replay_is_bitwise(tmp_path, scheme):
    case = tiny_case(12)
    ps = [create(r, case) for r in case.roles]
    recs = {p.role: Recorder(tmp_path / "interface", p.role) for p in ps}
    live = {r.role: r for r in run_inprocess(ps, 12, scheme, recorders=recs)}
    result, diffs = run_replay(create("membrane", case), tmp_path / "interface")
    assert set(diffs) == {"membrane.triangles", "membrane.positions", "membrane.forces",
                          "membrane.permeability"}
    assert all(v == 0.0 for v in diffs.values()), diffs
    assert result.diagnostics == live["membrane"].diagnostics
