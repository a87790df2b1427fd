"""Scene-driven launch: case validation, thread split, the MPMD command, the CLI in-process."""

import json
import sys

import numpy as np
import pytest

from coupler import registry
from coupler.__main__ import main
from coupler.config import case_from_dict, load_case
from runtime.errors import CaseError, RunDirError
from coupler.launch import mpi_command, replay_case, run_case
from runtime.output import read_diagnostics
from coupler.toy import ToyFlow


def test_sections_decide_the_participants(toy_case):
    assert load_case(toy_case()).roles == ("flow", "membrane", "transport")
    assert load_case(toy_case(roles=("flow", "membrane"))).roles == ("flow", "membrane")
    assert load_case(toy_case(roles=("flow",))).roles == ("flow",)
    case = case_from_dict({"coupling": {"steps": 3}, "flow": {}, "cell": {}})
    assert case.roles == ("flow", "membrane")


@pytest.mark.parametrize("data, match", [
    ({"coupling": {"steps": 3}, "flow": {}, "fluid": {}}, r"fluid: unknown table"),
    ({"coupling": {"steps": 3}, "membrane": {}, "cell": {}}, r"cell: the same participant"),
    ({"coupling": {"steps": 0}, "flow": {}}, r"coupling\.steps: must be >= 1"),
    ({"coupling": {"steps": 3, "scheme": "parallel"}, "flow": {}},
     r"coupling\.scheme: 'parallel' is not one of"),
    ({"coupling": {"steps": 3, "threads": {"transport": 1}}, "flow": {}},
     r"coupling\.threads\.transport: set, but the scene has no \[transport\]"),
    ({"coupling": {"steps": 3}}, r"no participant"),
    ({"flow": {}}, r"coupling\.steps: missing required key"),
])
def test_case_errors_name_the_key(data, match):
    with pytest.raises(CaseError, match=match):
        case_from_dict(data)


def test_thread_split_never_oversubscribes():
    def split(cores, roles, **threads):
        data = {"coupling": {"steps": 1, "cores": cores, "threads": threads}}
        data.update({r: {} for r in roles})
        return case_from_dict(data).threads()

    assert split(2, ("flow", "membrane", "transport")) == {"flow": 1, "membrane": 1,
                                                           "transport": 1}
    assert split(2, ("flow",)) == {"flow": 2}
    assert split(8, ("flow", "membrane", "transport")) == {"flow": 3, "membrane": 3,
                                                           "transport": 2}
    assert split(8, ("flow", "membrane"), membrane=1) == {"flow": 7, "membrane": 1}


def test_mpmd_command_has_one_block_per_needed_participant(toy_case, tmp_path):
    case = load_case(toy_case(roles=("flow", "membrane"), coupling={"cores": 4}))
    cmd = mpi_command(case, tmp_path / "out")
    assert cmd[0].endswith("mpiexec")
    blocks = " ".join(cmd[1:]).split(" : ")
    assert len(blocks) == 2
    assert "participant flow" in blocks[0] and "participant membrane" in blocks[1]
    assert "-env NUMBA_NUM_THREADS 2" in blocks[0] and "-env OMP_NUM_THREADS 2" in blocks[1]
    assert f"{sys.executable} -m mpi4py -m coupler" in blocks[0]
    assert "transport" not in " ".join(cmd)


def test_a_flow_with_a_spinup_may_start_every_core_for_it(tmp_path):
    # the flow-only spin-up runs while the others wait: the flow process's numba cap is the
    # run's cores, its coupled count (and every other cap) the thread split's
    def blocks(cores, **flow):
        case = case_from_dict({"coupling": {"steps": 1, "cores": cores}, "flow": flow,
                               "membrane": {}, "transport": {}})
        return case.process_threads(), " ".join(mpi_command(case, tmp_path / "o")).split(" : ")

    caps, cmd = blocks(2, spinup_steps=100)
    assert caps == {"flow": 2, "membrane": 1, "transport": 1}
    assert "-env NUMBA_NUM_THREADS 2 -env OMP_NUM_THREADS 1" in cmd[0]
    assert "-env NUMBA_NUM_THREADS 1" in cmd[1] and "-env NUMBA_NUM_THREADS 1" in cmd[2]
    assert blocks(2)[0] == {"flow": 1, "membrane": 1, "transport": 1}
    assert blocks(8, spinup_steps=100)[0] == {"flow": 8, "membrane": 3, "transport": 2}


def test_registry_swaps_a_participant(toy_case, tmp_path):
    class FastFlow(ToyFlow):
        pass

    registry.register("fast_flow_test", FastFlow, replace=True)
    case = load_case(toy_case(roles=("flow",)))
    case = case_from_dict({"coupling": {"steps": 2, "solvers": {"flow": "fast_flow_test"}},
                           "flow": {}})
    assert isinstance(registry.create("flow", case), FastFlow)
    bad = case_from_dict({"coupling": {"steps": 2, "solvers": {"flow": "toy_membrane"}},
                          "flow": {}})
    with pytest.raises(CaseError, match=r"coupling\.solvers\.flow: 'toy_membrane' fills role "
                                        "'membrane'"):
        registry.create("flow", bad)
    with pytest.raises(CaseError, match=r"coupling\.solvers\.flow: 'nope' is not a registered"):
        registry.create("flow", case_from_dict({"coupling": {"steps": 2,
                                                             "solvers": {"flow": "nope"}},
                                                "flow": {}}))
    with pytest.raises(ValueError, match="already registered"):
        registry.register("toy_flow", FastFlow)


def test_unknown_toy_key_is_a_case_error(toy_case, tmp_path):
    case = load_case(toy_case(flow={"mobilty": 0.1}))
    with pytest.raises(CaseError, match=r"flow\.mobilty: unknown key"):
        registry.create("flow", case)


def test_cli_run_inprocess_writes_the_run_folder(toy_case, tmp_path, capsys):
    path = toy_case(steps=8, coupling={"record_every": 1})
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--transport", "inprocess",
                 "--quiet"]) == 0
    assert "done: 8 steps of flow, membrane, transport (inprocess)" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    assert summary["roles"] == ["flow", "membrane", "transport"]
    assert summary["final"]["membrane.d_mean"] == pytest.approx(0.08)
    assert set(summary["timings_s"]["membrane"]) >= {"forces", "move", "exchange", "total"}
    # the warm-up snapshot after a quarter of the run, below the end totals
    for role, warm in summary["timings_warm_s"].items():
        assert warm["step"] == 2, role
        end = summary["timings_s"][role]
        assert 0 < warm["since_start_s"] <= end["total"]
        assert all(warm["loop"][k] <= end[k] for k in end if k not in ("fields", "total"))
    diag = read_diagnostics(out / "run.h5")
    assert list(diag["step"]) == list(range(8))
    np.testing.assert_array_equal(diag["time"], np.arange(1, 9))
    assert len(diag["transport.c_inside"]) == 8
    resolved = json.loads((out / "case.resolved.json").read_text())
    assert resolved["coupling"]["scheme"] == "serial" and "transport" in resolved["sections"]
    assert (out / "plots" / "membrane.png").stat().st_size > 1000
    assert sorted(p.name for p in (out / "interface").iterdir()) == [
        "flow.h5", "membrane.h5", "transport.h5"]
    assert main(["run", str(path), "--out", str(out), "--transport", "inprocess"]) == 2
    assert "holds an earlier run" in capsys.readouterr().err
    with pytest.raises(RunDirError):
        run_case(load_case(path), out, transport="inprocess")
    rep = replay_case(load_case(path), "transport", out / "interface", tmp_path / "replay")
    assert rep["final"]["transport.c_inside"] == summary["final"]["transport.c_inside"]
    assert main(["replay", str(path), "--role", "flow", "--recording", str(out / "interface"),
                 "--out", str(tmp_path / "replay2")]) == 0


def test_cli_reports_the_failing_participant(toy_case, tmp_path, capsys):
    path = toy_case(transport={"fail_at_step": 2})
    assert main(["run", str(path), "--out", str(tmp_path / "o"), "--transport", "inprocess",
                 "--quiet"]) == 1
    err = capsys.readouterr().err
    assert "participant 'transport' failed: ToyFailure: toy transport fails on purpose at step 2" \
        in err


def test_cli_contract_and_plan(toy_case, capsys):
    assert main(["contract"]) == 0
    assert "membrane.permeability" in capsys.readouterr().out
    assert main(["plan", str(toy_case(roles=("flow",)))]) == 0
    out = capsys.readouterr().out
    assert "participants: flow (toy_flow" in out and "membrane" not in out


def test_steps_default_to_the_run_table():
    case = case_from_dict({"run": {"steps": 7}, "flow": {}})
    assert case.coupling.steps == 7
    assert case_from_dict({"run": {"steps": 7}, "flow": {}}, steps=3).coupling.steps == 3


def test_bad_participant_table_is_refused_before_anything_is_written(toy_case, tmp_path):
    case = load_case(toy_case(transport={"c_outside": 1.0}))
    for kind in ("inprocess", "mpi"):
        with pytest.raises(CaseError, match=r"transport\.c_outside: unknown key"):
            run_case(case, tmp_path / kind, transport=kind)
        assert not (tmp_path / kind).exists()


def test_contract_mismatch_is_refused_before_launch(toy_case, tmp_path):
    case = load_case(toy_case(membrane={"bad_shape": True}))
    with pytest.raises(CaseError, match=r"membrane\.forces: declared shape \(12, 2\)"):
        run_case(case, tmp_path / "o", transport="mpi")
    assert not (tmp_path / "o").exists()
    lonely = load_case(toy_case(name="m.toml", roles=("membrane",)))
    with pytest.raises(CaseError, match=r"membrane\.velocities: participant 'membrane' requires "
                                        "it, but the scene has no flow"):
        run_case(lonely, tmp_path / "m", transport="inprocess")
