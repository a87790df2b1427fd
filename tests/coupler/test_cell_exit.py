"""The cell reaching an outlet of the coupled cross-slot (membrane.on_exit, issue 14 point 4).

A tiny groups case (Re 40, 16 across, a/l = 0.4, arms 1.6 l, damage off) runs until the cell
has reached the +z outlet and 60 steps beyond: with ``on_exit = "park"`` (the default) the
membrane reports the exit once (diagnostics ``exited`` / ``exit_step``, one line on stderr)
at the first step a node is within the kernel half-width (2) of the outlet layer, spreads
no force from then on, keeps its nodes where they were and is impermeable, and the flow and
the solute go on finite, with the solute inside the parked cell unchanged. ``"stop"`` ends
the run there with an ``InstabilityError`` ("membrane exit"); a bad value names the key.
Without the handling the flow refused the cell 38 steps after the exit step (a node past
the last layer).
"""

from __future__ import annotations

import numpy as np
import pytest

from coupler.config import case_from_dict
from coupler.launch import run_case
from coupler.registry import create
from coupler.transports.inprocess import run_inprocess
from runtime.errors import CaseError, InstabilityError
from runtime.output import read_diagnostics
from tests.coupler.test_restart import assert_same_run
from tests.coupler.test_scene_groups import _paper

#: The cell's leading node enters the outlet's half-width band at step 1031 of 1143.
EXIT = dict(nodes_across=16, refinement=2, spinup=0.5, pe=10.0, arm_length=1.6, start=1.0,
            damage=False, t_end=3.85)


def _data(**membrane):
    data = _paper("re40", **EXIT)
    for role in ("flow", "membrane", "transport"):
        data[role]["output_every"] = 0
    data["membrane"].update(diagnostics_every=1, **membrane)
    data["coupling"].update(checkpoint_every=0, plots=False)
    return data


def _run():
    case = case_from_dict(_data())
    ps = {r: create(r, case) for r in case.roles}
    diag = {}
    for res in run_inprocess(list(ps.values()), case.coupling.steps, "serial"):
        diag.update({k: np.asarray(v, dtype=float) for k, v in res.diagnostics.items()})
    return ps, diag, case


def test_the_cell_is_parked_at_the_outlet_and_the_flow_continues(capfd):
    ps, diag, case = _run()
    nz = ps["flow"].shape[2]
    exited, at = diag["membrane.exited"], diag["membrane.exit_step"]
    e = int(at[-1])
    n = len(exited)
    assert n == case.coupling.steps and 0 < e < n - 50  # the run went on past the exit
    np.testing.assert_array_equal(exited, (np.arange(n) >= e).astype(float))
    np.testing.assert_array_equal(at, np.where(np.arange(n) >= e, float(e), -1.0))
    # the exit step is the first to start with a node within the half-width 2 of the outlet
    # layer (row e - 1: the shape after step e - 1's move, the one step e starts from)
    zmax = diag["membrane.z_max"]
    assert zmax[e - 2] <= nz - 1 - 2.0 < zmax[e - 1] < nz - 1
    # parked: the nodes and the volume stay as they were at the exit, bit for bit
    for k in ("z_max", "cz", "volume_change", "x_max"):
        assert np.all(diag[f"membrane.{k}"][e - 1:] == diag[f"membrane.{k}"][e - 1]), k
    # no force spread any more, nothing blew up, the flow keeps its outflow
    assert not ps["flow"].solver.force.any()
    assert np.isfinite(ps["flow"].u).all() and np.isfinite(ps["transport"].solver.concentration()).all()
    assert np.isfinite(diag["flow.max_velocity"]).all()
    # the solute: no membrane any more (P = inf read as "gone"): no inside nodes, c-bar held at
    # its exit value, and the concentration stays within its inflow and initial values (a
    # membrane left in the through-flow would pile the solute up against it)
    nodes, cbar = diag["transport.inside_nodes"], diag["transport.c_inside"]
    assert nodes[e - 1] > 100 and not nodes[e:].any()
    assert np.isfinite(cbar).all() and np.all(cbar[e:] == cbar[e - 1])
    c = ps["transport"].solver.concentration()
    assert -0.02 < c.min() and c.max() < 1.02  # LB over- and undershoot: 0.94 % measured
    ts = diag["transport.total_solute"][e:]
    assert np.isfinite(ts).all() and np.abs(ts / ts[0] - 1.0).max() < 0.01
    err = capfd.readouterr().err
    assert err.count("membrane: the cell reached the opening") == 1
    assert f"z = {nz - 1}" in err and 'membrane.on_exit = "park"' in err


def _participant(**membrane):
    case = case_from_dict(_data(**membrane))
    p = create("membrane", case)
    p.initialize(type("C", (), {"nsteps": 0})(), {})
    return p


def test_stop_ends_the_run_at_the_exit():
    """A node moved into the outlet's band: "stop" raises at the next stage, naming it."""
    p = _participant(on_exit="stop")
    x = p.membrane.positions
    x[:, 2] += (41 - 2.0 + 0.1) - x[:, 2].max()
    with pytest.raises(InstabilityError, match=r"membrane exit.*opening z = 41 at step 7"):
        p.advance("forces", 7, {})


def test_park_gives_zero_forces_and_keeps_the_nodes():
    p = _participant()
    x = p.membrane.positions
    x[:, 0] -= x[:, 0].min() - 1.5  # into the inlet's band along x
    before = x.copy()
    out = p.advance("forces", 3, {})
    assert not out["membrane.forces"].any() and np.isinf(out["membrane.permeability"]).all()
    u = np.full_like(x, 0.01)
    out = p.advance("move", 3, {"membrane.velocities": u})
    np.testing.assert_array_equal(out["membrane.positions"], before)
    d = p.diagnostics(3)
    assert d["exited"] == 1.0 and d["exit_step"] == 3.0


@pytest.mark.parametrize("value", ["leave", 1])
def test_bad_on_exit_names_the_key(value):
    with pytest.raises(CaseError, match=r"^membrane\.on_exit"):
        case_from_dict(_data(on_exit=value))
        _participant(on_exit=value)


@pytest.mark.slow
def test_restart_after_the_exit_is_bitwise(tmp_path):
    """Checkpointed 9 steps after the exit (step 1031) and restarted: the run in one go, bit
    for bit (the membrane's exit step and the transport's "no membrane" are saved)."""
    def case(steps):
        data = _data()
        data["flow"]["output_every"] = data["transport"]["output_every"] = 20
        data["coupling"].update(checkpoint_every=1040)
        return case_from_dict(data, steps=steps)

    full = run_case(case(1060), tmp_path / "full", transport="inprocess", progress=False)
    run_case(case(1040), tmp_path / "rs", transport="inprocess", progress=False)
    rs = run_case(case(1060), tmp_path / "rs", transport="inprocess", progress=False,
                  restart=True)
    d = read_diagnostics(tmp_path / "full" / "run.h5")
    assert d["membrane.exit_step"][-1] == 1031.0 and d["membrane.exited"][-20:].all()
    assert_same_run(full, rs, tmp_path / "full", tmp_path / "rs")


def test_a_cell_that_leaves_at_the_first_step_keeps_its_initial_c_bar():
    """A raw (non-groups) case whose cell starts within the kernel half-width of the inlet
    layer is gone at step 0, before any diagnostics row: the transport's c-bar is the initial
    inside value (0), not a missing attribute (it was, for bench/coupled.py's 12-across scene,
    whose cell sat at x = 4.5 with radius 3)."""
    bc = {"x_lo": {"kind": "inflow", "value": 1.0}, "x_hi": {"kind": "inflow", "value": 1.0},
          "y_lo": {"kind": "zero_flux"}, "y_hi": {"kind": "zero_flux"},
          "z_lo": {"kind": "outflow"}, "z_hi": {"kind": "outflow"}}
    data = {"coupling": {"steps": 4, "plots": False},
            "flow": {"scene": "crossslot", "resolution": 12, "arm_length": 1.5, "u_mean": 0.025,
                     "tau": 0.5225, "spinup_steps": 2, "check_every": 1000},
            "membrane": {"law": "skalak", "C": 1.0, "G_s": 0.001875, "diagnostics_every": 1,
                         "mesh": {"kind": "octahedron", "refinement": 2, "radius": 3.0,
                                  "center": [4.5, 5.5, 15.0]},  # x from 1.5: within 2 of x = 0
                         "damage": {"Y_D": 0.02, "Y_C": 2.0, "k_p": 0.02}},
            "transport": {"diffusivity": 0.01, "boundaries": bc}}
    case = case_from_dict(data)
    ps = {r: create(r, case) for r in case.roles}
    diag = {}
    for res in run_inprocess(list(ps.values()), case.coupling.steps, "serial"):
        diag.update({k: np.asarray(v, dtype=float) for k, v in res.diagnostics.items()})
    assert diag["membrane.exit_step"][0] == 0.0
    assert np.all(diag["transport.c_inside"] == 0.0)
    assert not diag["transport.inside_nodes"].any()
