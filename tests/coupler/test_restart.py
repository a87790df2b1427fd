"""Checkpoint and restart of a coupled run: a run stopped at a checkpoint and restarted ends
bitwise equal to the uninterrupted run (diagnostics series, summaries, output files, interface
recordings); a failed run keeps its last complete checkpoint; bad restarts are refused before
anything is written."""

import json
from pathlib import Path

import h5py
import numpy as np
import pytest

from coupler import registry
from coupler.__main__ import main
from runtime.checkpoint import load_checkpoint, read_manifest, save_checkpoint
from coupler.config import case_from_dict, load_case
from coupler.contract import Declaration
from runtime.errors import CaseError
from coupler.launch import mpiexec, run_case
from runtime.output import read_diagnostics
from coupler.participant import Participant, ParticipantFailed, Result
from coupler.restart import save_coupled
from tests.coupler.h5files import h5_datasets

ROLES = ("flow", "membrane", "transport")


def assert_same_run(full: dict, restarted: dict, a: Path, b: Path, folders=("",)):
    """Participants' summaries (timings aside), run.h5 and the h5 files of ``folders`` equal."""
    keys = [k for k in full if "." in k and k.split(".")[0] in ROLES and ".time_" not in k]
    assert keys
    for k in keys:
        assert restarted[k] == full[k] or (full[k] != full[k] and restarted[k] != restarted[k]), k
    da, db = read_diagnostics(a / "run.h5"), read_diagnostics(b / "run.h5")
    assert da.keys() == db.keys() and len(da["step"]) == full["steps"]
    for k in da:
        np.testing.assert_array_equal(da[k], db[k], err_msg=k)
    for sub in folders:
        ta, tb = h5_datasets(a / sub), h5_datasets(b / sub)
        assert ta.keys() == tb.keys(), sub
        for k in ta:
            np.testing.assert_array_equal(ta[k], tb[k], err_msg=k)


@pytest.mark.parametrize("value, match", [
    (-1, r"coupling\.checkpoint_every: must be >= 0"),
    (2.5, r"coupling\.checkpoint_every: expected an integer"),
])
def test_checkpoint_every_is_validated(value, match):
    with pytest.raises(CaseError, match=match):
        case_from_dict({"coupling": {"steps": 4, "checkpoint_every": value}, "flow": {}})


@pytest.mark.parametrize("scheme", ["serial", "concurrent"])
def test_toy_restart_is_bitwise(toy_case, tmp_path, scheme):
    """12 steps in one go against 8 steps (checkpoints at 4 and 8) plus a restart to 12:
    the diagnostics series, the summaries and the interface recording are equal, and the
    restarted run goes on checkpointing."""
    path = toy_case(steps=12, coupling={"scheme": scheme, "checkpoint_every": 4,
                                        "record_every": 1, "plots": False, "timeout_s": 60})
    full = run_case(load_case(path), tmp_path / "full", transport="inprocess", progress=False)
    run_case(load_case(path, steps=8), tmp_path / "rs", transport="inprocess", progress=False)
    ckpt = tmp_path / "rs" / "checkpoints"
    assert {r: e["step"] for r, e in read_manifest(ckpt).items()} == dict.fromkeys(ROLES, 8)
    _, meta = load_checkpoint(ckpt, "membrane")
    # in flight at the end of a step: the moved positions, read by the next flow step
    assert "membrane.positions" in meta["inflight"]
    rs = run_case(load_case(path), tmp_path / "rs", transport="inprocess", progress=False,
                  restart=True)
    assert rs["restarted_from"] == 8 and rs["steps"] == 12
    assert_same_run(full, rs, tmp_path / "full", tmp_path / "rs", ("interface",))
    assert {e["step"] for e in read_manifest(ckpt).values()} == {12}


REAL = """
[coupling]
steps = 20
scheme = "{scheme}"
checkpoint_every = 7
record_every = 1
plots = false
timeout_s = 120
[flow]
scene = "shear"
shape = [12, 10, 14]
shear_rate = 0.012
viscosity_ratio = 3.0
check_every = 3
output_every = 7
[membrane]
law = "skalak"
G_s = 5e-3
diagnostics_every = 3
output_every = 7
[membrane.mesh]
refinement = 1
radius = 3.0
center = [5.5, 4.5, 7.5]
[membrane.damage]
Y_D = 1e-8
Y_C = 1e-2
k_p = 0.05
[membrane.viscosity]
mu_s = 0.05
maxwell_time = 4.0
[transport]
diffusivity = 0.1
diffusivity_inside = 0.05
output_every = 7
"""


@pytest.mark.parametrize("scheme, transport", [("serial", True), ("concurrent", True),
                                               ("serial", False)])
def test_real_solvers_restart_is_bitwise(tmp_path, scheme, transport):
    """Flow (viscosity contrast), membrane (damage growing, Maxwell viscosity, held
    diagnostics) and transport (diffusivity contrast, nodes changing side): 7 steps, a
    checkpoint at the odd step 7 (the flow's AA pattern at odd parity), a restart to 20
    (another checkpoint at 14) equal the 20 steps in one go, output files (frames at 0, 7,
    14, 20) and recordings included. Without the transport nobody reads flow.velocity, which
    the flow then refreshes only every check_every steps (recorded every step)."""
    path = tmp_path / "case.toml"
    text = REAL.format(scheme=scheme)
    path.write_text(text if transport else text[:text.index("[transport]")])
    full = run_case(load_case(path), tmp_path / "full", transport="inprocess", progress=False)
    d = read_diagnostics(tmp_path / "full" / "run.h5")
    assert d["membrane.d_mean"][6] < d["membrane.d_mean"][-1] < 1  # damage grows across it
    if transport:
        assert d["transport.c_inside"][-1] > 0.1
        assert len(set(d["transport.inside_nodes"])) > 1
    run_case(load_case(path, steps=7), tmp_path / "rs", transport="inprocess", progress=False)
    rs = run_case(load_case(path), tmp_path / "rs", transport="inprocess", progress=False,
                  restart=True)
    assert_same_run(full, rs, tmp_path / "full", tmp_path / "rs", ("", "interface"))
    with h5py.File(tmp_path / "rs" / "flow.h5") as f:
        assert sorted(f["fields"]) == [f"{s:09d}" for s in (0, 7, 14, 20)]


def test_crossslot_flow_restart_after_a_spinup_is_bitwise(tmp_path):
    """Cross-slot flow alone (walls with interpolated bounce-back, velocity openings) after a
    spin-up, checkpointed at an odd solver step: the restart skips the spin-up (the state
    replaces it) and equals the run in one go."""
    path = tmp_path / "case.toml"
    path.write_text("\n".join([
        "[coupling]", "steps = 13", "checkpoint_every = 5", "record_every = 1", "plots = false",
        "[flow]", 'scene = "crossslot"', "resolution = 6", "arm_length = 1.0", "u_mean = 0.02",
        "tau = 0.8", "spinup_steps = 6", "check_every = 4", "output_every = 5"]) + "\n")
    full = run_case(load_case(path), tmp_path / "full", transport="inprocess", progress=False)
    run_case(load_case(path, steps=5), tmp_path / "rs", transport="inprocess", progress=False)
    arrays, _ = load_checkpoint(tmp_path / "rs" / "checkpoints", "flow")
    assert int(arrays["state.solver.time_step"]) == 11  # odd: 6 spin-up + 5 coupled steps
    rs = run_case(load_case(path), tmp_path / "rs", transport="inprocess", progress=False,
                  restart=True)
    assert_same_run(full, rs, tmp_path / "full", tmp_path / "rs", ("", "interface"))


@pytest.mark.mpi
@pytest.mark.timeout(120)
def test_mpi_restart_is_bitwise(toy_case, tmp_path):
    """MPMD with the volume fields in shared memory, concurrent scheme (the velocity, the
    inside flags and the node velocities are in flight): 6 steps, a restart to 12, equal to
    12 steps in process."""
    try:
        mpiexec()
    except CaseError:  # pragma: no cover - the environment ships the mpich wheel
        pytest.skip("no mpiexec next to sys.executable")
    path = toy_case(steps=12, coupling={"scheme": "concurrent", "checkpoint_every": 3,
                                        "record_every": 1, "plots": False, "timeout_s": 60})
    full = run_case(load_case(path), tmp_path / "full", transport="inprocess", progress=False)
    run_case(load_case(path, steps=6), tmp_path / "rs", transport="mpi", transfer="shared",
             progress=False, capture=True)
    _, meta = load_checkpoint(tmp_path / "rs" / "checkpoints", "flow")
    assert {"flow.velocity", "flow.inside", "membrane.velocities"} <= set(meta["inflight"])
    rs = run_case(load_case(path), tmp_path / "rs", transport="mpi", transfer="shared",
                  progress=False, capture=True, restart=True)
    assert rs["transport"] == "mpi" and rs["restarted_from"] == 6
    full.pop("flow.zero_copy_writes")  # a count of the transport's slots, not a result
    assert_same_run(full, rs, tmp_path / "full", tmp_path / "rs", ("interface",))


def test_failed_run_keeps_its_last_complete_checkpoint(toy_case, tmp_path):
    """A participant that fails at step 9 stops the run with its message; the checkpoints
    left are one complete set (all at one step) and restart to the same numbers."""
    path = toy_case(steps=12, coupling={"checkpoint_every": 4, "plots": False, "timeout_s": 60},
                    flow={"fail_at_step": 9, "sleep_s": 0.02})
    with pytest.raises(ParticipantFailed, match=r"toy flow fails on purpose at step 9"):
        run_case(load_case(path), tmp_path / "rs", transport="inprocess", progress=False)
    steps = {e["step"] for e in read_manifest(tmp_path / "rs" / "checkpoints").values()}
    assert len(steps) == 1 and steps <= {4, 8}
    full = run_case(load_case(path, steps=9), tmp_path / "full", transport="inprocess",
                    progress=False)
    rs = run_case(load_case(path, steps=9), tmp_path / "rs", transport="inprocess",
                  progress=False, restart=True)
    assert_same_run(full, rs, tmp_path / "full", tmp_path / "rs")


class _Saving(Participant):
    role = "flow"

    def declare(self):
        return Declaration(self.role, writes={})

    def initialize(self, context, inputs):
        return {}

    def advance(self, stage, step, inputs):
        return {}

    def checkpoint_state(self):
        return {"x": np.arange(3.0)}, {"n": 1}

    def restore_state(self, arrays, meta):
        pass


def test_a_checkpoint_counts_only_once_every_participant_wrote_it(tmp_path):
    """A participant running ahead writes its later checkpoints aside; the committed set
    moves only when the last participant has written the same step."""
    d, p, result = tmp_path / "checkpoints", _Saving(), Result(role="flow")
    assert not save_coupled(d, "flow", ("flow", "membrane"), 2, p, {}, result, "serial")
    assert read_manifest(d) == {}
    assert not save_coupled(d, "flow", ("flow", "membrane"), 4, p, {}, result, "serial")
    assert save_coupled(d, "membrane", ("flow", "membrane"), 2, p, {}, result, "serial")
    assert {r: e["step"] for r, e in read_manifest(d).items()} == {"flow": 2, "membrane": 2}
    assert [q.name for q in (d / ".pending").iterdir()] == ["000000004"]
    assert save_coupled(d, "membrane", ("flow", "membrane"), 4, p, {}, result, "serial")
    assert {e["step"] for e in read_manifest(d).values()} == {4}
    arrays, meta = load_checkpoint(d, "flow")
    assert meta["state"] == {"n": 1} and np.array_equal(arrays["state.x"], np.arange(3.0))


def test_restart_refusals_leave_the_earlier_run_untouched(toy_case, tmp_path, capsys):
    path = toy_case(steps=8, coupling={"checkpoint_every": 4, "plots": False})
    out = tmp_path / "rs"
    run_case(load_case(path), out, transport="inprocess", progress=False)
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}

    with pytest.raises(CaseError, match="--restart and --force exclude each other"):
        run_case(load_case(path), out, transport="inprocess", force=True, restart=True)
    assert main(["run", str(path), "--out", str(out), "--transport", "inprocess", "--restart",
                 "--force"]) == 2
    assert "exclude each other" in capsys.readouterr().err
    with pytest.raises(CaseError, match=r"coupling\.steps: 3 is before the checkpoint at step 8"):
        run_case(load_case(path, steps=3), out, transport="inprocess", restart=True)
    changed = toy_case(name="changed.toml", steps=12,
                       coupling={"checkpoint_every": 4, "plots": False}, flow={"mobility": 0.4})
    with pytest.raises(CaseError, match=r"flow\.mobility: differs from the run .* a restart may "
                                        r"change only coupling\.steps"):
        run_case(load_case(changed), out, transport="inprocess", restart=True)
    concurrent = toy_case(name="scheme.toml", steps=12,
                          coupling={"checkpoint_every": 4, "plots": False, "scheme": "concurrent"})
    with pytest.raises(CaseError, match=r"coupling\.scheme: differs .*was 'serial', now "
                                        "'concurrent'"):
        run_case(load_case(concurrent), out, transport="inprocess", restart=True)

    ckpt = out / "checkpoints"
    arrays, meta = load_checkpoint(ckpt, "transport")
    save_checkpoint(ckpt, "transport", arrays, {**meta, "step": 4})
    with pytest.raises(CaseError, match=r"different steps \(flow at step 8, membrane at step 8, "
                                        r"transport at step 4\)"):
        run_case(load_case(path), out, transport="inprocess", restart=True)
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before

    plain = tmp_path / "plain"
    run_case(load_case(toy_case(name="plain.toml", steps=4, coupling={"plots": False})), plain,
             transport="inprocess", progress=False)
    with pytest.raises(CaseError, match=r"--restart: no checkpoint of 'flow' in .*checkpoints"):
        run_case(load_case(path), plain, transport="inprocess", restart=True)
    with pytest.raises(CaseError, match="no checkpoint of 'flow'"):
        run_case(load_case(path), tmp_path / "nothing", transport="inprocess", restart=True)
    assert not (tmp_path / "nothing").exists()


def test_restart_from_the_command_line(toy_case, tmp_path, capsys):
    path = toy_case(steps=6, coupling={"checkpoint_every": 3, "plots": False})
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--transport", "inprocess", "--quiet",
                 "--steps", "3"]) == 0
    assert main(["run", str(path), "--out", str(out), "--transport", "inprocess", "--quiet",
                 "--restart"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["restarted_from"] == 3 and summary["steps"] == 6
    assert len(read_diagnostics(out / "run.h5")["step"]) == 6


class _Plain(Participant):
    """A transport stand-in without checkpoint methods."""

    role = "transport"

    def __init__(self, section, case=None):
        pass

    def declare(self):
        return Declaration(self.role, writes={}, reads={"flow.velocity": True})

    def initialize(self, context, inputs):
        return {}

    def advance(self, stage, step, inputs):
        return {}


def test_participant_without_checkpoint_methods_is_refused_at_start_up(tmp_path, monkeypatch):
    monkeypatch.setitem(registry.REGISTRY, "plain_transport_test", _Plain)
    data = {"coupling": {"steps": 4, "checkpoint_every": 2,
                         "solvers": {"flow": "toy_flow", "transport": "plain_transport_test"}},
            "flow": {}, "transport": {}}
    with pytest.raises(CaseError, match=r"coupling\.checkpoint_every: participant 'transport' "
                                        r"\(_Plain\) has no checkpoint_state/restore_state"):
        run_case(case_from_dict(data), tmp_path / "run", transport="inprocess", progress=False)
    assert not (tmp_path / "run").exists()
    data["coupling"]["checkpoint_every"] = 0
    run_case(case_from_dict(data), tmp_path / "run", transport="inprocess", progress=False)
