"""The real flow adapter (flow_lbm.participant) in the coupler: kernels, scenes, in-process runs
with the real membrane, the viscosity contrast, and bitwise replay of a recorded run."""

import numpy as np
import pytest

from coupler.config import case_from_dict
from runtime.errors import CaseError
from coupler.record import Recorder
from coupler.registry import create
from coupler.transports.inprocess import run_inprocess
from coupler.transports.replay import run_replay
from flow_lbm.participant import FlowParticipant, macroscopic_velocity

SHAPE = (16, 12, 16)
CENTER = [(n - 1) / 2 for n in SHAPE]
RATE = 2e-3


def tiny_case(steps=12, transport=True, **flow):
    """A capsule (radius 3, 66 nodes) in shear on a 16 x 12 x 16 lattice, optionally with solute."""
    d = {"coupling": {"steps": steps, "transport": "inprocess"},
         "flow": {"scene": "shear", "shape": list(SHAPE), "shear_rate": RATE, **flow},
         "membrane": {"law": "neohookean", "G_s": 5e-3,
                      "mesh": {"kind": "octahedron", "refinement": 2, "radius": 3.0,
                               "center": CENTER},
                      "damage": {"Y_D": 1e30, "k_p": 0.02}, "initial_damage": 0.5}}
    if transport:
        d["transport"] = {"diffusivity": 0.1, "boundaries": {"z_lo": {"kind": "fixed", "value": 1.0},
                                                            "z_hi": {"kind": "fixed", "value": 1.0}}}
    return case_from_dict(d)


def participants(case):
    return [create(r, case) for r in case.roles]


def live(tmp_path, scheme, steps=12):
    case = tiny_case(steps)
    ps = participants(case)
    recs = {p.role: Recorder(tmp_path / "interface", p.role) for p in ps}
    res = run_inprocess(ps, steps, scheme, recorders=recs)
    return case, {r.role: r for r in res}, tmp_path / "interface"


def test_velocity_kernel_equals_the_solver_velocity(rng):
    p = FlowParticipant({"scene": "shear", "shape": list(SHAPE), "shear_rate": RATE})
    s = p._build(1)
    s.force[...] = 1e-4 * rng.standard_normal(s.force.shape)
    u = np.zeros((3,) + SHAPE)
    for _ in range(2):  # even and odd time steps (the AA pattern reads differently)
        s.step(1)
        macroscopic_velocity(s, u)
        np.testing.assert_allclose(u, s.velocity(), rtol=0, atol=1e-15)
    box = ((3, 9), (2, 7), (4, 12))
    v = np.full_like(u, np.nan)
    macroscopic_velocity(s, v, box)
    sl = (slice(None),) + tuple(slice(a, b) for a, b in box)
    np.testing.assert_array_equal(v[sl], u[sl])
    assert np.isnan(v[:, 0, :, 1:-1]).all()  # outside the box: untouched (face nodes are set)


def test_flow_alone_keeps_the_plane_shear():
    """The NEE plates hold the linear profile u_x = rate (z - zc) (exact solution of LB)."""
    case = case_from_dict({"coupling": {"steps": 50}, "flow": {"scene": "shear",
                                                               "shape": list(SHAPE),
                                                               "shear_rate": RATE,
                                                               "check_every": 10}})
    (p,) = participants(case)
    run_inprocess([p], 50)
    u = p.solver.velocity()
    z = np.arange(SHAPE[2]) - CENTER[2]
    np.testing.assert_allclose(u[0], np.broadcast_to(RATE * z, SHAPE), atol=1e-12)
    assert np.abs(u[1:]).max() < 1e-12


def test_section_errors_name_the_key():
    with pytest.raises(CaseError, match="flow.scene"):
        FlowParticipant({"scene": "couette"})
    with pytest.raises(CaseError, match="flow.shear_rate: plate speed"):
        FlowParticipant({"scene": "shear", "shape": [8, 8, 101], "shear_rate": 0.01})
    with pytest.raises(CaseError, match="flow.nonsense"):
        FlowParticipant({"nonsense": 1})
    with pytest.raises(CaseError, match="flow.magic: must be > 0"):
        FlowParticipant({"scene": "shear", "magic": 0.0})


def test_default_magic_follows_the_scene():
    """Wall-free scenes: the sheet-consistent Lambda of the kernel (a membrane moves at its
    sharp-interface velocity); the cross-slot: the wall-exact 3/16; a given value wins."""
    from flow_lbm.ib import sheet_magic

    assert FlowParticipant({"scene": "shear"}).cfg.resolved_magic == sheet_magic("peskin4")
    assert FlowParticipant({"scene": "periodic", "kernel": "roma3"}).cfg.resolved_magic == \
        sheet_magic("roma3")
    crossslot = {"scene": "crossslot", "re": 10.0, "tau": 0.53}  # Mach 0.02: a feasible case
    assert FlowParticipant(crossslot).cfg.resolved_magic == 3 / 16
    assert FlowParticipant({"scene": "shear", "magic": 0.25}).cfg.resolved_magic == 0.25


def test_coupled_step_spreads_and_interpolates():
    """Step 0 node velocities are the linear shear at the nodes (peskin4 interpolates linear
    fields exactly); the spread force equals the membrane force in total (momentum)."""
    case = tiny_case(3, transport=False)
    ps = participants(case)
    res = {r.role: r for r in run_inprocess(ps, 3)}
    flow, mem = ps
    x0 = mem.membrane.reference_positions
    assert np.isfinite(flow.un).all()
    # the forces of step 2 were spread at the positions after two moves
    f = mem.membrane.forces(flow.x)
    np.testing.assert_allclose(flow.solver.force.reshape(3, -1).sum(axis=1), f.sum(axis=0),
                               atol=1e-15)
    np.testing.assert_allclose(np.abs(f).sum(), np.abs(flow.solver.force).sum(), rtol=0.5)
    # the cell moved with the shear: top nodes to +x, bottom nodes to -x
    dx = mem.membrane.positions[:, 0] - x0[:, 0]
    top = x0[:, 2] > CENTER[2] + 2
    assert dx[top].mean() > 0 > dx[x0[:, 2] < CENTER[2] - 2].mean()
    np.testing.assert_allclose(dx[top].mean(), 3 * RATE * (x0[top, 2] - CENTER[2]).mean(),
                               rtol=0.1)
    assert res["flow"].timings["step"] > 0


def test_viscosity_contrast_sets_tau_inside():
    case = tiny_case(2, transport=False, viscosity_ratio=5.0, tau=0.8)
    ps = participants(case)
    run_inprocess(ps, 2)
    flow = ps[0]
    tau_in = 0.5 + 5.0 * 0.3
    inside = flow.inside
    from runtime.geometry import inside_flags

    np.testing.assert_array_equal(inside, inside_flags(flow.x, flow.triangles, SHAPE))
    assert 60 < inside.sum() < 4 / 3 * np.pi * 27
    st = flow.solver.state_arrays()["tau_field"]
    np.testing.assert_allclose(st[inside], tau_in)
    np.testing.assert_allclose(st[~inside], 0.8)
    assert "flow.inside" in flow.declare().writes
    assert "flow.inside" not in FlowParticipant(case.sections["flow"] | {"viscosity_ratio": 1.0}
                                                ).declare().writes


@pytest.mark.parametrize("scheme", ["serial", "concurrent"])
def test_flow_replay_is_bitwise(tmp_path, scheme):
    case, results, rec = live(tmp_path, scheme)
    result, diffs = run_replay(create("flow", case), rec)
    assert diffs and all(d == 0.0 for d in diffs.values()), diffs
    assert set(diffs) >= {"flow.velocity", "membrane.velocities"}
    assert result.diagnostics == results["flow"].diagnostics


def crossslot_flow(**kw):
    """The demo's cross-slot (mass-flux openings at all four arms), small: 8 across."""
    return {"scene": "crossslot", "resolution": 8, "arm_length": 2.0, "u_mean": 0.02,
            "tau": 0.8, **kw}


def test_velocity_kernel_equals_the_solver_velocity_at_mass_flux_faces(rng):
    """At the mass-flux face nodes the kernel reports rho0 u_b / rho_b, as FlowSolver.velocity
    (not the extrapolated inner velocity): equal everywhere to round-off, both parities."""
    p = FlowParticipant(crossslot_flow())
    s = p._build(1)
    assert s.needs_mass_levelling()  # mass-flux openings everywhere: no density fixed
    s.step(30)
    s.force[...] = 1e-5 * rng.standard_normal(s.force.shape) * ~s.solid
    u = np.zeros((3,) + s.shape)
    for _ in range(2):
        s.step(1)
        macroscopic_velocity(s, u)
        v = s.velocity()
        np.testing.assert_allclose(u, v, rtol=0, atol=1e-15)
        nodes, inner_nodes = s.opening_nodes()
        faces = (slice(None),) + nodes
        inner = (slice(None),) + inner_nodes
        assert np.abs(v[faces] - v[inner]).max() > 1e-6  # the face value is not the inner one


def test_crossslot_levels_the_mass_at_absolute_steps():
    """Mass-flux openings fix no density: the adapter levels the interior mass to its value
    after set-up every check_every absolute solver steps (spin-up included), as run_scene
    does, so the split between spin-up and coupled steps does not change the state."""
    def run(spinup, steps):
        case = case_from_dict({"coupling": {"steps": steps},
                               "flow": crossslot_flow(spinup_steps=spinup, check_every=5)})
        (p,) = participants(case)
        run_inprocess([p], steps)
        return p

    a, b = run(7, 23), run(0, 30)
    target = a._build(1).interior_mass()
    assert a.mass_target == target == b.mass_target
    assert a.solver.time_step == b.solver.time_step == 30  # a levelling step
    np.testing.assert_allclose(a.solver.interior_mass(), target, rtol=1e-14)
    np.testing.assert_array_equal(a.solver.state_arrays()["populations"],
                                  b.solver.state_arrays()["populations"])
    free = a._build(1)  # the same flow, never levelled, drifts
    free.step(30)
    assert abs(free.interior_mass() / target - 1) > 1e-7


def test_one_support_serves_spreading_and_interpolation():
    """The node velocities from the step's shared Support equal ib.interpolate at the same
    points (round-off), and the spread force equals ib.spread of the forces."""
    from flow_lbm import ib

    case = tiny_case(4, transport=False)
    ps = participants(case)
    run_inprocess(ps, 4)
    flow, mem = ps
    ref = ib.interpolate(flow.u_after, flow.x, kernel=flow.cfg.kernel, periodic=flow.periodic)
    np.testing.assert_allclose(flow.un, ref, rtol=0, atol=1e-16)
    f = mem.membrane.forces(flow.x)
    field = np.zeros_like(flow.solver.force)
    ib.spread(f, flow.x, field, kernel=flow.cfg.kernel, periodic=flow.periodic)
    np.testing.assert_allclose(flow.solver.force, field, rtol=0, atol=1e-18)
    assert flow.timings["support"] > 0


@pytest.mark.parametrize("kernel", ["peskin4", "cosine4", "roma3", "linear2"])
def test_support_box_holds_every_support_node(rng, kernel):
    """The box the adapter zeroes and fills with the after-step velocity contains every node
    that spreading touches (points in the bulk, on integer and half-integer coordinates, and
    across a periodic face)."""
    from flow_lbm import ib
    from flow_lbm.participant import support_box

    shape, periodic = (24, 20, 22), (True, False, False)
    width = ib.KERNELS[kernel].width
    for x in (rng.uniform(4.0, 16.0, (200, 3)),
              np.round(rng.uniform(4.0, 16.0, (200, 3)) * 2) / 2,
              np.c_[rng.uniform(-0.4, 0.4, 50) % 24, rng.uniform(4, 15, (50, 2))]):
        field = np.zeros((3,) + shape)
        ib.spread(np.ones((len(x), 3)), x, field, kernel=kernel, periodic=periodic)
        box = support_box(x, width, shape, periodic)
        inside = np.zeros(shape, bool)
        inside[tuple(slice(lo, hi) for lo, hi in box)] = True
        assert np.all(field[:, ~inside] == 0.0), (kernel, box)
        # and it is tight: at most one layer (the zero weight at |r| = w/2) beyond the
        # touched nodes on each side
        touched = np.argwhere(np.any(field != 0, axis=0))
        for a in range(3):
            if box[a] != (0, shape[a]):
                assert 0 <= touched[:, a].min() - box[a][0] <= 1
                assert 0 <= box[a][1] - 1 - touched[:, a].max() <= 1
