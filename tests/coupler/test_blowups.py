"""Blow-ups are stopped with an InstabilityError that names the participant, step, field,
location and value: real tiny runs of the flow, the membrane and the cross-slot spin-up (the
transport's own blow-up: tests/transport/test_blowup.py).

Also the pieces behind them: the check interval :func:`flow_lbm.participant.check_interval`
(derived from the fastest speed, not a fixed 100) and the fit of a cell in the flow's fluid
(:meth:`flow_lbm.participant.FlowSection.sphere_clearance`) that the case checks use.
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from runtime.errors import SPEED_BOUND, InstabilityError
from flow_lbm.participant import FlowParticipant, FlowSection, check_interval

ROOT = Path(__file__).resolve().parents[2]
LINE = re.compile(r"error: participant '(\w+)' failed: InstabilityError: numerical instability: "
                  r"(.+?) at step (\d+), (.+?) \(\|(\w)\| = ([-+.\w]+);")


def run_coupled(tmp_path, text):
    case = tmp_path / "case.toml"
    case.write_text(text)
    env = dict(os.environ, NUMBA_NUM_THREADS="1")
    proc = subprocess.run([sys.executable, "-m", "coupler", "run", str(case), "--out",
                           str(tmp_path / "out"), "--quiet"], capture_output=True, text=True,
                          env=env, timeout=300, cwd=tmp_path)
    assert proc.returncode == 1, proc.stderr[-3000:]
    assert "Traceback" not in proc.stderr, proc.stderr[-3000:]
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, proc.stderr[-3000:]
    m = LINE.match(lines[0])
    assert m, lines[0]
    role, what, step, where, _, value = m.groups()
    return role, what, int(step), where, float(value)


def test_check_interval_follows_the_speed():
    """k = floor(ln((bound + b)/(u + b)) / ln g), g = 1 + bound/c_s, b = a/(g - 1): the
    docstring's examples, the limits, and never longer than a growth at g per step allows."""
    assert check_interval(0.052, 0.3, 100) == 4
    assert check_interval(0.025, 0.3, 100) == 5
    assert check_interval(0.005, 0.3, 100) == 9
    assert check_interval(0.0, 0.3, 100) == 100
    assert check_interval(1e-30, 0.3, 100) == 100  # capped by check_every
    assert check_interval(0.29, 0.3, 100) == 1 and check_interval(0.5, 0.3, 100) == 1
    assert check_interval(0.0, 0.3, 100, accel=0.01) == 6  # body force from rest
    g = 1.0 + 0.3 / math.sqrt(1.0 / 3.0)
    for u in (1e-4, 1e-3, 0.01, 0.05, 0.1, 0.2):
        k = check_interval(u, 0.3, 10**6)
        assert u * g ** k <= 0.3 < u * g ** (k + 1) or k == 1


def test_sphere_clearance_in_the_demo_cross_slot():
    """The fluid of the demo lattice (16 across, walls half a node beyond: l = 8, centre
    (31.5, 7.5, 31.5)): l on an arm's axis, sqrt(2) l ... at the centre of the cross (the
    corners), the distance to the openings near them, negative in a corner block."""
    f = FlowSection(scene="crossslot", resolution=16, arm_length=3.0, u_mean=0.025, tau=0.53)
    assert f.lattice_shape == (64, 16, 64)
    assert f.sphere_clearance((12.0, 7.5, 31.5))[0] == pytest.approx(8.0)
    assert f.sphere_clearance((12.0, 7.5, 32.5))[0] == pytest.approx(7.0)
    assert f.sphere_clearance((31.5, 7.5, 31.5))[0] == pytest.approx(8.0)  # y walls nearer
    assert f.sphere_clearance((31.5, 7.5, 28.0))[0] == pytest.approx(8.0)
    d, what = f.sphere_clearance((36.5, 7.5, 36.5))  # 5 off centre along x and z
    assert d == pytest.approx(math.hypot(3.0, 3.0)) and "x-z" in what
    assert f.sphere_clearance((2.0, 7.5, 31.5)) == (2.0, "opening along x")
    assert f.sphere_clearance((5.0, 7.5, 5.0))[0] <= 0.0
    shear = FlowSection(scene="shear", shape=(64, 48, 97), shear_rate=1e-4, tau=1.0)
    assert shear.sphere_clearance((31.5, 23.5, 48.0)) == (24.0, "half the period along y")
    assert shear.sphere_clearance((31.5, 23.5, 10.0)) == (10.0, "plate along z")


def test_flow_blowup_is_stopped_at_the_bound(tmp_path):
    """A periodic box driven by a body force F = 0.01 (no walls to balance it) accelerates
    as u = F t: the check interval shrinks as the speed grows (from 6 steps at rest), so the
    run stops within two steps of |u| crossing the bound 0.3 (a fixed 100-step check saw
    |u| = 1.0 at step 99), naming the flow, the field and the node, at a finite value."""
    role, what, step, where, value = run_coupled(tmp_path, "\n".join([
        "[coupling]", "steps = 200", 'transport = "inprocess"', "plots = false",
        "[flow]", 'scene = "periodic"', "shape = [8, 8, 8]", "body_force = [0.01, 0.0, 0.0]",
        "tau = 0.8", ""]))
    assert (role, what) == ("flow", "flow velocity") and where.startswith("node (")
    assert SPEED_BOUND <= value < SPEED_BOUND + 0.02
    assert 28 <= step <= 31


def test_stiff_membrane_blowup_is_a_membrane_instability(tmp_path):
    """G_s = 5 in a fluid of nu = 0.017 (tau = 0.55) is far too stiff for the explicit
    coupling: the node forces double every step or two. The membrane's force check stops the
    run (before: "the cell left the domain" ten steps later, with |u_p| = 20)."""
    role, what, step, where, value = run_coupled(tmp_path, "\n".join([
        "[coupling]", "steps = 60", 'transport = "inprocess"', "plots = false",
        "[flow]", 'scene = "shear"', "shape = [24, 20, 24]", "shear_rate = 2e-3", "tau = 0.55",
        "[membrane]", 'law = "skalak"', "G_s = 5.0",
        "[membrane.mesh]", 'kind = "octahedron"', "refinement = 2", "radius = 5.0",
        "center = [12.0, 10.0, 11.5]", ""]))
    assert (role, what) == ("membrane", "membrane force") and where.startswith("node ")
    assert math.isfinite(value) and SPEED_BOUND <= value < 10 * SPEED_BOUND
    assert step < 30


@pytest.mark.slow  # 20 s; the spin-up's check is the coupled steps' _scan (tested just above)
def test_spinup_blowup_is_caught_in_the_spinup(tmp_path):
    """A cross-slot far beyond its limits (6 across, U = 0.06, tau = 0.505: cell Reynolds
    number 36; the case checks refuse it, so the test builds the participant and then
    changes its section) blows up during the flow-only spin-up: the spin-up's own check
    stops it there, naming the flow and the node, before the membrane ever moves (before:
    a LinAlgError of the membrane)."""
    from coupler.config import case_from_dict
    from coupler.launch import run_case
    from coupler.participant import ParticipantFailed
    from coupler.registry import REGISTRY, register

    def unstable_flow(section, case):
        p = FlowParticipant(section, case)
        object.__setattr__(p.cfg, "u_mean", 0.06)
        object.__setattr__(p.cfg, "tau", 0.505)
        return p

    register("unstable_flow_test", unstable_flow, replace=True)
    try:
        case = case_from_dict({
            "coupling": {"steps": 5, "transport": "inprocess", "plots": False,
                         "solvers": {"flow": "unstable_flow_test"}},
            "flow": {"scene": "crossslot", "resolution": 6, "arm_length": 1.0, "u_mean": 0.01,
                     "tau": 0.6, "spinup_steps": 2000, "background": "off"},
            "membrane": {"G_s": 1e-3, "mesh": {"kind": "octahedron", "refinement": 1,
                                               "radius": 1.5, "center": [5.5, 2.5, 5.5]}}})
        with pytest.raises((ParticipantFailed, InstabilityError)) as info:
            run_case(case, tmp_path / "out", progress=False)
    finally:
        REGISTRY.pop("unstable_flow_test", None)
    text = str(info.value)
    assert "flow velocity (spin-up)" in text and "node (" in text, text
    if isinstance(info.value, ParticipantFailed):
        assert info.value.role == "flow"
    m = re.search(r"at step (\d+), .*\|u\| = ([.\d]+)", text)
    assert m and 0 < int(m.group(1)) < 2000, text
    assert SPEED_BOUND <= float(m.group(2)) < 0.4, text


@pytest.mark.parametrize("transport", ["inprocess", "mpi"])
def test_blowup_keeps_checkpoint_and_readable_outputs(tmp_path, transport):
    """After the stiff membrane blows up (membrane force past the bound near step 13-20) the run
    folder still holds a complete checkpoint set of a step before the failure, every HDF5
    output opens and holds only frames up to the last good step, and summary.json says
    ``"status": "failed"`` naming the membrane."""
    import json

    import h5py

    case = tmp_path / "case.toml"
    case.write_text("\n".join([
        "[coupling]", "steps = 60", f'transport = "{transport}"', "plots = false",
        "checkpoint_every = 4",
        "[flow]", 'scene = "shear"', "shape = [24, 20, 24]", "shear_rate = 2e-3", "tau = 0.55",
        "output_every = 4",
        "[membrane]", 'law = "skalak"', "G_s = 5.0", "output_every = 4",
        "[membrane.mesh]", 'kind = "octahedron"', "refinement = 2", "radius = 5.0",
        "center = [12.0, 10.0, 11.5]", ""]))
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "coupler", "run", str(case), "--out", str(out),
                           "--quiet"], capture_output=True, text=True, cwd=tmp_path,
                          env=dict(os.environ, NUMBA_NUM_THREADS="1"), timeout=300)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr[-3000:]
    step = int(re.search(r"at step (\d+)", proc.stderr).group(1))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["failed_role"] == "membrane", summary
    from runtime.checkpoint import checkpoint_entry

    saved = {checkpoint_entry(out / "checkpoints", role)["step"] for role in ("flow", "membrane")}
    assert len(saved) == 1 and 0 < min(saved) <= step, saved
    for name, group in (("flow", "fields"), ("membrane", "mesh")):
        with h5py.File(out / f"{name}.h5") as f:
            frames = sorted(int(k) for k in f[group] if k.isdigit())
        assert frames and max(frames) <= step, (name, frames)
