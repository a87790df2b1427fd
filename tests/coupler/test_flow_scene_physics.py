"""The physics of the coupled cross-slot scene (issue 10 point 5), cheaply: the viscosity
contrast updated on the membrane's box only, the cached steady background flow of the spin-up,
the initial perturbation that selects the spiral branch, and the refusal of the lattices known
to blow up."""

import numpy as np
import pytest

from runtime.errors import CaseError
from runtime.geometry import inside_flags, inside_flags_box, mesh_box
from flow_lbm.participant import FlowParticipant
from membrane_fem.mesh import octahedron_sphere


def _contrast_participant(section, triangles):
    p = FlowParticipant(section)
    p.solver = p._build(1)
    p.triangles = triangles
    p.inside = None
    p.tau_field = None
    p.contrast_box = None
    return p


def _moving_membranes(center, steps):
    """A deforming, translating sphere (258 nodes): a fractional shift, a stretch along x and
    a shear each step, so the box grows, shrinks and moves; the last position jumps far (the
    previous and current boxes are disjoint) and the one before crosses the lattice's
    low-x face (the box is clipped)."""
    x0, tri = octahedron_sphere(3, 3.3, (0.0, 0.0, 0.0))
    out = []
    for n in range(steps):
        a = 1.0 + 0.07 * np.sin(0.9 * n)
        x = x0 * np.array([a, 1.0, 1.0 / a])
        x[:, 0] += 0.23 * np.sin(1.7 * n) * x[:, 2]
        out.append(x + np.asarray(center) + np.array([0.37 * n, 0.11 * n, -0.29 * n]))
    out.append(x0 + np.array([1.2, center[1], center[2]]))
    out.append(x0 + np.asarray(center) + np.array([14.6, 0.2, 11.3]))
    return out, tri


@pytest.mark.parametrize("scene", ["shear", "crossslot"])
def test_contrast_on_the_box_equals_the_full_computation(scene):
    """Inside flags and tau per node after each update equal, bitwise, the full-lattice
    computation (inside_flags over the lattice, tau_in inside, tau_out elsewhere) over a
    moving, deforming membrane: nodes that left the box go back to tau_out."""
    if scene == "shear":
        section = {"scene": "shear", "shape": [40, 14, 40], "shear_rate": 1e-3, "tau": 0.8,
                   "viscosity_ratio": 5.0}
    else:
        section = {"scene": "crossslot", "resolution": 12, "arm_length": 1.0, "u_mean": 0.02,
                   "tau": 0.7, "viscosity_ratio": 0.2}
    xs, tri = _moving_membranes((12.5, 6.3, 13.1), 8)
    p = _contrast_participant(section, tri)
    shape = p.shape
    tau_out = section["tau"]
    tau_in = 0.5 + section["viscosity_ratio"] * (tau_out - 0.5)
    seen = 0
    for x in xs:
        p._contrast(x)
        full = inside_flags(x, tri, shape)
        np.testing.assert_array_equal(p.inside, full)
        want = np.where(full, tau_in, tau_out).astype(p.solver.dtype)
        np.testing.assert_array_equal(p.solver.state_arrays()["tau_field"], want)
        seen += int(full.sum())
    assert seen > 8 * 100  # the membrane held nodes at every position


def test_inside_flags_box_touches_only_its_box():
    x, tri = octahedron_sphere(3, 4.0, (10.2, 9.7, 8.4))
    shape = (24, 20, 18)
    full = inside_flags(x, tri, shape)
    box = mesh_box(x, shape)
    assert box == ((6, 15), (5, 14), (4, 13))  # floor(c - r), floor(c + r) + 1
    flags = np.ones(shape, dtype=bool)
    inside_flags_box(x, tri, shape, flags, box)
    sl = tuple(slice(a, b) for a, b in box)
    np.testing.assert_array_equal(flags[sl], full[sl])
    flags[sl] = True
    assert flags.all()  # nothing outside the box written
    assert full.sum() == full[sl].sum() > 200  # every inside node lies in the box
    with pytest.raises(ValueError, match="box"):
        inside_flags_box(x, tri, shape, flags, ((0, 25), (0, 20), (0, 18)))


# ---------------------------------------------------------------- cached background flow
def _crossslot(**kw):
    return {"scene": "crossslot", "resolution": 6, "arm_length": 1.0, "u_mean": 0.02,
            "tau": 0.8, "spinup_steps": 14, "check_every": 4, "perturbation": 0.05, **kw}


def _run_flow(section, steps=5):
    from coupler.config import case_from_dict
    from coupler.registry import create
    from coupler.transports.inprocess import run_inprocess

    case = case_from_dict({"coupling": {"steps": steps}, "flow": section})
    p = create("flow", case)
    run_inprocess([p], steps)
    return p


def test_a_run_from_the_cached_background_equals_one_that_spun_up(tmp_path):
    """flow.background = "on": the first run spins up and saves, the second loads the
    spun-up flow; after the same coupled steps both equal, bitwise, a run that never saw
    the cache (spin-up with the perturbation and the mass levelling at absolute steps)."""
    own = _run_flow(_crossslot(background="off"))
    assert own.background["status"] == "off"
    first = _run_flow(_crossslot(background="on", background_dir=str(tmp_path)))
    second = _run_flow(_crossslot(background="on", background_dir=str(tmp_path)))
    assert first.background["status"] == "saved"
    assert second.background["status"] == "loaded"
    assert first.background["path"] == second.background["path"]
    ref = own.solver.state_arrays()
    for p in (first, second):
        st = p.solver.state_arrays()
        assert int(st["time_step"]) == 14 + 5
        np.testing.assert_array_equal(st["populations"], ref["populations"])
        np.testing.assert_array_equal(p.u, own.u)
    # the split between spin-up and coupled steps does not matter; the perturbation does
    split = _run_flow(_crossslot(background="off", spinup_steps=0), steps=19)
    np.testing.assert_array_equal(split.solver.state_arrays()["populations"], ref["populations"])
    plain = _run_flow(_crossslot(background="off", perturbation=0.0))
    assert np.abs(plain.solver.state_arrays()["populations"] - ref["populations"]).max() > 1e-6


def test_the_background_key_holds_the_flow_parameters_only(tmp_path):
    """A sweep over the membrane / viscosity ratio / IB kernel shares one cached flow; a
    change of a flow parameter (tau, U, resolution, perturbation, spin-up steps, magic,
    levelling period) gets its own."""
    def key(**kw):
        p = FlowParticipant(_crossslot(**kw))
        p.solver = p._build(1)
        p.mass_target = 1.0 if p._levels_mass(p.solver) else None
        return p.background_key()

    base = key()
    for same in ({"viscosity_ratio": 5.0}, {"kernel": "roma3"}, {"threads": 2},
                 {"output_every": 3}, {"background_dir": str(tmp_path)}):
        assert key(**same) == base, same
    changed = [key(tau=0.81), key(u_mean=0.021), key(resolution=7), key(perturbation=0.06),
               key(spinup_steps=15), key(magic=0.25), key(check_every=5), key(arm_length=1.5),
               key(collision="bgk")]
    assert all(k != base for k in changed)
    assert len({json_key(k) for k in changed}) == len(changed)
    assert base["re"] == pytest.approx(0.02 * 6 / ((0.8 - 0.5) / 3))


def json_key(k):
    import json

    return json.dumps(k, sort_keys=True)


def test_the_background_cache_refuses_a_mismatched_file_and_auto_skips_short_spinups(
        tmp_path, capsys):
    from flow_lbm.participant import BACKGROUND_MIN_STEPS

    first = _run_flow(_crossslot(background="on", background_dir=str(tmp_path)))
    folder = tmp_path / first.background["key"]
    # a file saved under this key's folder for other parameters (e.g. an edited cache)
    from runtime.checkpoint import load_checkpoint, save_checkpoint

    arrays, meta = load_checkpoint(folder, "flow")
    meta["key"]["tau"] = 0.9
    save_checkpoint(folder, "flow", arrays, meta)
    again = _run_flow(_crossslot(background="on", background_dir=str(tmp_path)))
    assert again.background["status"] == "saved (replaced: its key differs)"
    assert "refused: its key differs" in capsys.readouterr().err
    np.testing.assert_array_equal(again.solver.state_arrays()["populations"],
                                  first.solver.state_arrays()["populations"])
    assert 14 < BACKGROUND_MIN_STEPS
    auto = _run_flow(_crossslot(background_dir=str(tmp_path / "auto")))
    assert auto.background["status"] == "off" and not (tmp_path / "auto").exists()
    with pytest.raises(CaseError, match=r"^flow\.background: 'yes'"):
        FlowParticipant(_crossslot(background="yes"))


# ---------------------------------------------------------------- perturbation: the spiral
def _order_parameters(re, perturbation, steps=(1000, 1500)):
    """Order parameter of the coupled cross-slot (12 across, arms 3 l, the Mach-limit U)
    after the spin-up with ``flow.perturbation`` and at the later steps."""
    from flow_lbm.participant import macroscopic_velocity
    from flow_lbm.units import lattice_units

    lu = lattice_units(12, re=re, width=12.0)
    p = FlowParticipant({"scene": "crossslot", "resolution": 12, "arm_length": 3.0, "re": re,
                         "tau": lu.tau, "spinup_steps": steps[0], "check_every": 100,
                         "perturbation": perturbation, "background": "off"})
    p.solver = s = p._build(1)
    p.mass_target = s.interior_mass()
    u = np.zeros((3,) + s.shape)
    p._perturb() if steps[0] == 0 else p._spin_up()
    out = []
    for n in steps:
        p._step_solver(n - s.time_step)
        macroscopic_velocity(s, u)
        out.append(p._cs.order_parameter(u))
    return out


def test_the_swirl_seeds_the_spiral_above_the_critical_re_and_decays_below():
    """flow.perturbation = 0.1: omega_z W/U at the centre starts at 4 x 0.1 (the swirl's),
    dips while the flow develops (0.285 at step 1000), then grows at Re 48 (above Re_c ~ 42: the spiral branch;
    run on it reaches the steady spiral, op 20.6, after ~25000 steps, the value of
    docs/validation/crossslot_bifurcation_n12.json at Re 48) and decays at Re 30. Without
    the perturbation the flow stays mirror-symmetric (op at round-off). About 10 s."""
    op0 = _order_parameters(48.0, 0.1, steps=(0,))[0]
    assert op0 == pytest.approx(0.376, abs=0.01)  # 4 A/U times the lattice's central difference
    above = _order_parameters(48.0, 0.1)
    below = _order_parameters(30.0, 0.1, steps=(500, 1000))
    assert above[0] > 0.2 and above[1] > 1.05 * above[0]  # growing: 0.285 -> 0.307
    assert below[1] < 0.75 * below[0]  # decaying: 0.201 -> 0.122
    # the sign picks the sense (the two runs are mirror images); none: no spiral
    plus = _order_parameters(48.0, 0.1, steps=(100,))[0]
    assert _order_parameters(48.0, -0.1, steps=(100,))[0] == pytest.approx(-plus, rel=1e-9)
    assert abs(_order_parameters(48.0, 0.0, steps=(100,))[0]) < 1e-9


# ---------------------------------------------------------------- stability refusal
def _at_mach_limit(n, re):
    width = n - 1 + 2 * 0.5
    from flow_lbm.units import CS, MACH_LIMIT, SQUARE_DUCT_PEAK_RATIO

    u = MACH_LIMIT * CS / SQUARE_DUCT_PEAK_RATIO  # the Mach limit: u_max / c_s = 0.1
    return {"scene": "crossslot", "resolution": n, "re": re, "tau": 0.5 + 3 * u * width / re}


def test_crossslot_known_to_blow_up_is_refused_naming_the_resolution():
    """U/nu = Re/W above MAX_CELL_RE (4.2) is refused before anything is built, with the
    resolution that works; just inside (12 across at Re 50, U/nu = 4.17, ran 12000 steps
    symmetric) accepted; just outside (Re 55, 4.58: its symmetry error grew from 1e-14 to
    3e-7 in 6000 steps) refused, and so is 16 across at Re 80 (blew up after 2000 steps)."""
    from flow_lbm.crossslot import MAX_CELL_RE, min_stable_resolution

    FlowParticipant(_at_mach_limit(12, 50.0))
    FlowParticipant(_at_mach_limit(20, 80.0))
    with pytest.raises(CaseError, match=r"^flow\.resolution: 12 nodes across .* flow\.re = 55"
                                        r".* use flow\.resolution >= 14 .* or flow\.re <= 50\.4 "):
        FlowParticipant(_at_mach_limit(12, 55.0))
    with pytest.raises(CaseError, match=r"^flow\.resolution: .*>= 20 "):
        FlowParticipant(_at_mach_limit(16, 80.0))
    for re in (40.0, 80.0, 120.0):
        n = min_stable_resolution(re)
        assert re / n <= MAX_CELL_RE < re / (n - 1)
        FlowParticipant(_at_mach_limit(n, re))
        with pytest.raises(CaseError, match=r"^flow\.resolution"):
            FlowParticipant(_at_mach_limit(n - 1, re))
