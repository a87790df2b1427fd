"""MPMD runs under the mpich wheel's mpiexec: identical to in-process, failures stop the job."""

import json
import time
from pathlib import Path

import numpy as np
import pytest

from coupler.config import load_case
from coupler.launch import mpiexec, run_case
from runtime.output import read_diagnostics
from coupler.participant import ParticipantFailed
from tests.coupler.h5files import h5_datasets

pytestmark = [pytest.mark.mpi, pytest.mark.timeout(120)]

try:
    mpiexec()
except Exception:  # pragma: no cover - the environment ships the mpich wheel
    pytestmark.append(pytest.mark.skip(reason="no mpiexec next to sys.executable"))


@pytest.mark.parametrize("scheme, transfer, shape, slow", [
    ("serial", "auto", (16, 12, 10), 0.0),
    ("serial", "shared", (16, 12, 10), 0.02),  # slow reader: the writer waits for free slots
    ("concurrent", "shared", (16, 12, 10), 0.0),
    ("concurrent", "messages", (40, 32, 24), 0.02),  # 0.7 MB velocity: past the eager limit
])
def test_mpi_run_is_identical_to_inprocess(toy_case, tmp_path, scheme, transfer, shape, slow):
    case = load_case(toy_case(steps=10, coupling={"scheme": scheme, "record_every": 1,
                                                  "plots": False},
                              flow={"shape": list(shape)}, transport={"sleep_s": slow}))
    run_case(case, tmp_path / "inproc", transport="inprocess", progress=False)
    summary = run_case(case, tmp_path / "mpi", transport="mpi", transfer=transfer,
                       capture=True, timeout_s=60)
    assert summary["transport"] == "mpi" and summary["transfer"] == transfer
    if transfer != "messages":
        assert summary["shared_fields"] == ["flow.inside", "flow.velocity"]
        # the toy flow computes its field in the window slot: no copy in any step
        assert summary["flow.zero_copy_writes"] == 10
    else:
        assert summary["shared_fields"] == []
        assert summary["flow.zero_copy_writes"] == 0
    assert summary["flow.process_threads"] == 1
    a = read_diagnostics(tmp_path / "inproc" / "run.h5")
    b = read_diagnostics(tmp_path / "mpi" / "run.h5")
    assert a.keys() == b.keys() and len(a["step"]) == 10
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    ia = h5_datasets(tmp_path / "inproc" / "interface")
    ib = h5_datasets(tmp_path / "mpi" / "interface")
    assert ia.keys() == ib.keys() and "flow/data/flow.velocity" in ia
    for key in ia:
        np.testing.assert_array_equal(ia[key], ib[key], err_msg=key)


def test_failing_participant_stops_every_process_with_its_error(toy_case, tmp_path):
    case = load_case(toy_case(steps=400, flow={"fail_at_step": 3},
                              membrane={"sleep_s": 0.05}, transport={"sleep_s": 0.05}))
    t0 = time.perf_counter()
    with pytest.raises(ParticipantFailed) as info:
        run_case(case, tmp_path / "o", transport="mpi", capture=True, timeout_s=60)
    assert time.perf_counter() - t0 < 15.0
    assert info.value.role == "flow"
    assert "ToyFailure: toy flow fails on purpose at step 3 (in flow.step at step 3)" \
        in str(info.value)
    assert (tmp_path / "o" / "failed.flow.txt").exists()


def test_contract_error_under_mpi_names_the_field(toy_case, tmp_path):
    # the launcher refuses this case before starting; start the processes anyway
    # to check the participants' own start-up check
    from coupler.launch import _run_mpi

    case = load_case(toy_case(steps=3, membrane={"bad_shape": True}))
    (tmp_path / "o").mkdir()
    with pytest.raises(ParticipantFailed, match=r"membrane\.forces: declared shape \(12, 2\)"):
        _run_mpi(case, tmp_path / "o", "auto", 60, True)


def test_scene_without_transport_starts_two_processes(toy_case, tmp_path):
    case = load_case(toy_case(steps=6, roles=("flow", "membrane"),
                              coupling={"plots": False, "cores": 2}))
    summary = run_case(case, tmp_path / "o", transport="mpi", capture=True, timeout_s=60)
    assert summary["roles"] == ["flow", "membrane"]
    assert set(summary["timings_s"]) == {"flow", "membrane"}
    assert summary["threads"] == {"flow": 1, "membrane": 1}
    assert summary["membrane.process_threads"] == 1
    assert summary["shared_fields"] == []
    assert summary["log"].count("coupled run: 6/6") == 1
    alone = run_case(load_case(toy_case(name="alone.toml", steps=4, roles=("flow",),
                                        coupling={"plots": False, "cores": 2})),
                     tmp_path / "alone", transport="mpi", capture=True, timeout_s=60)
    assert alone["roles"] == ["flow"] and alone["flow.process_threads"] == 2
    assert json.loads((tmp_path / "alone" / "summary.json").read_text())["steps"] == 4


def test_crashing_participant_stops_the_job(toy_case, tmp_path):
    case = load_case(toy_case(steps=400, membrane={"fail_at_step": 2, "crash": True},
                              flow={"sleep_s": 0.05}, transport={"sleep_s": 0.05}))
    t0 = time.perf_counter()
    with pytest.raises(ParticipantFailed) as info:
        run_case(case, tmp_path / "o", transport="mpi", capture=True, timeout_s=60)
    assert time.perf_counter() - t0 < 15.0
    assert info.value.role == "membrane"
    assert "crashed: Fatal Python error: Segmentation fault" in str(info.value)
    assert "toy.py" in info.value.detail


def test_watchdog_stops_a_hanging_mpi_run(toy_case, tmp_path):
    from coupler.participant import RunTimeout

    case = load_case(toy_case(steps=10000, flow={"sleep_s": 0.05}, roles=("flow", "membrane")))
    t0 = time.perf_counter()
    with pytest.raises(RunTimeout, match="stopped after 3"):
        run_case(case, tmp_path / "o", transport="mpi", capture=True, timeout_s=3)
    assert time.perf_counter() - t0 < 12.0


def test_solver_entry_point_form_of_the_mpmd_line(toy_case, tmp_path):
    """``mpiexec -n 1 python -m mpi4py <solver main> CASE --out DIR : ...`` via coupled_main."""
    import subprocess
    import sys

    case = toy_case(steps=5, roles=("flow", "membrane"), coupling={"plots": False})
    out = tmp_path / "o"
    out.mkdir()
    cmd = [str(mpiexec())]
    for i, role in enumerate(("flow", "membrane")):
        cmd += ([":"] if i else []) + [
            "-n", "1", sys.executable, "-m", "mpi4py", "-c",
            f"import sys; from coupler.launch import coupled_main; "
            f"sys.exit(coupled_main({role!r}, sys.argv[1:]))", str(case), "--out", str(out)]
    subprocess.run(cmd, check=True, timeout=60, capture_output=True)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["roles"] == ["flow", "membrane"] and summary["steps"] == 5


def test_waiting_participants_do_not_spin(toy_case, tmp_path):
    """3 s of flow work on top of the same run without it: spinning partners would burn 6 s more.

    The start-up (interpreters, imports, MPI) costs the same CPU in both runs, so the
    difference is the waiting alone, whatever the load on the machine.
    """
    import resource

    def cpu_of(sleep_s, name):
        case = load_case(toy_case(steps=60, flow={"sleep_s": sleep_s}, coupling={"plots": False}))
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        run_case(case, tmp_path / name, transport="mpi", capture=True, timeout_s=60)
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        return (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime)

    idle, busy = cpu_of(0.0, "idle"), cpu_of(0.05, "busy")
    assert busy - idle < 1.5, (idle, busy)
