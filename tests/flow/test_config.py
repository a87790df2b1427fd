"""Flow case validation (flow_lbm.config) and the conversion to lattice units (flow_lbm.units)."""

import math
import warnings

import pytest

from runtime.errors import CaseError
from flow_lbm import units
from flow_lbm.config import (Collision, Drive, SceneType, build_flow_case, accuracy_warnings)


def case(**sections):
    base = {"scene": {"type": "duct", "resolution": 16, "re": 10.0}, "run": {"steps": 100}}
    for name, table in sections.items():
        if table is None:
            base.pop(name)
        else:
            base[name] = {**base.get(name, {}), **table}
    return base


def test_defaults_and_resolved_lattice():
    c = build_flow_case(case())
    assert c.flow.collision is Collision.TRT and c.scene.type is SceneType.DUCT
    assert c.scene.the_drive is Drive.BODY_FORCE and c.scene.duct_length == 4
    lat = c.lattice
    # Re = U W / nu reproduced; preferred tau 0.8 would need U = 0.0625 > Mach limit, so
    # U sits at the limit: u_max = 2.09626 U = 0.1 c_s
    assert math.isclose(lat.u_mean * lat.width / lat.nu, 10.0, rel_tol=1e-12)
    assert math.isclose(lat.mach, 0.1, rel_tol=1e-12)
    assert math.isclose(lat.tau, 0.5 + 3 * lat.nu, rel_tol=1e-12)
    assert 0.6 < lat.tau < 0.8


def test_low_re_keeps_preferred_tau():
    lat = build_flow_case(case(scene={"re": 0.4})).lattice
    assert math.isclose(lat.tau, 0.8, rel_tol=1e-12)
    assert math.isclose(lat.u_mean, 0.4 * 0.1 / 16, rel_tol=1e-12)


def test_tau_and_re_give_u():
    lat = build_flow_case(case(flow={"tau": 0.6}, scene={"re": 1.0})).lattice
    assert math.isclose(lat.u_mean, 1.0 * (0.1 / 3) / 16, rel_tol=1e-12)


@pytest.mark.parametrize("sections, key", [
    ({"scene": {"colour": "red"}}, "scene.colour: unknown key"),
    ({"flow": {"tua": 0.7}}, "flow.tua: unknown key"),
    ({"run": {"stpes": 3}}, "run.stpes: unknown key"),
    ({"scene": {"resolution": "16"}}, "scene.resolution: expected an integer"),
    ({"flow": {"collision": "mrt"}}, "flow.collision: 'mrt' is not one of"),
    ({"run": None}, "run: missing required key"),
    ({"scene": {"type": None}}, None),
    ({"flow": {"tau": 0.5}}, "flow.tau: must be > 0.5"),
    ({"flow": {"tau": 0.45}}, "flow.tau: must be > 0.5"),
    ({"flow": {"tau": 0.502}}, "flow.tau: 0.502 is too close to 1/2"),
    ({"flow": {"tau": 0.7, "viscosity": 0.1}}, "flow.tau: give tau or viscosity"),
    ({"flow": {"viscosity": -0.1}}, "flow.viscosity: must be > 0"),
    ({"scene": {"resolution": -8}}, "scene.resolution: must be a positive number"),
    ({"scene": {"resolution": 0}}, "scene.resolution: must be a positive number"),
    ({"scene": {"mach_max": 0.2}}, "scene.mach_max: must lie in (0, 0.1]"),
    ({"scene": {"wall_offset": 0.0}}, "scene.wall_offset"),
    ({"scene": {"wall_model": "halfway", "wall_offset": 0.25}}, "scene.wall_offset: half-way"),
    ({"scene": {"type": "crossslot", "drive": "body_force"}}, "scene.drive"),
    ({"scene": {"re": -1.0}}, "scene.re: must be > 0"),
    ({"run": {"steps": 0}}, "run.steps: must be >= 1"),
    ({"run": {"steady_tol": -1.0}}, "run.steady_tol"),
    # Mach number above the limit: tau and Re fix U = Re nu / W
    ({"flow": {"tau": 2.0}, "scene": {"re": 10.0}}, "scene.re: Mach number u_max/c_s"),
    ({"flow": {"tau": 0.8}, "scene": {"re": None, "u_mean": 0.1}}, "scene.u_mean: Mach number"),
    # Re too high for the resolution at the Mach limit: tau - 1/2 < 0.005
    ({"scene": {"re": 400.0}}, "scene.re: Re = 400 at resolution 16 needs tau"),
])
def test_bad_cases_name_the_key(sections, key):
    data = case()
    for name, table in sections.items():
        if table is None:
            data.pop(name)
            continue
        for k, v in table.items():
            if v is None:
                data[name].pop(k)
            else:
                data.setdefault(name, {})[k] = v
    with pytest.raises(CaseError) as err:
        build_flow_case(data)
    msg = str(err.value)
    if key is None:
        assert msg.startswith("scene.type: missing required key")
    else:
        assert msg.startswith(key) or key in msg, msg
    assert "\n" not in msg


def test_refusal_says_what_resolution_would_work():
    with pytest.raises(CaseError, match=r"use resolution >= (\d+)") as err:
        build_flow_case(case(scene={"re": 400.0}))
    need = int(err.value.args[0].rsplit(">= ", 1)[1])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", units.AccuracyWarning)
        lat = build_flow_case(case(scene={"re": 400.0, "resolution": need})).lattice
    assert lat.tau >= units.TAU_MIN


def test_close_to_half_warns():
    msgs = accuracy_warnings(case(scene={"re": 40.0}))  # tau = 0.533: no warning
    assert msgs == []
    msgs = accuracy_warnings(case(scene={"re": 150.0}))  # tau ~ 0.5088
    assert len(msgs) == 1 and "close to 1/2" in msgs[0]


def test_periodic_box_needs_tau():
    c = build_flow_case({"flow": {"tau": 0.9}, "scene": {"type": "periodic_box", "resolution": 8},
                         "run": {"steps": 3}})
    assert c.lattice.u_mean == 0.0
    with pytest.raises(CaseError, match="flow.tau: missing"):
        build_flow_case({"scene": {"type": "periodic_box", "resolution": 8}, "run": {"steps": 3}})


def test_duct_body_force_matches_series():
    """G from U: U = 0.140577 G a^2 / mu (series solution, reference README)."""
    G = units.duct_body_force(0.01, 0.1, 20.0)
    assert math.isclose(0.25 * 0.562308 * G * 10.0 ** 2 / 0.1, 0.01, rel_tol=1e-12)
