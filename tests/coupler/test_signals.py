"""SIGINT and SIGTERM to the launcher of a real coupled run (in process and MPI): every process
of the run stops within 5 s, the outputs are readable, summary.json says "interrupted", the
launcher prints one line (no traceback) and exits with 128 + the signal; the participants
agree on a step, checkpoint it, and the restart from it equals the uninterrupted run.
A participant killed on its own is named in the error with its last report (``kill -9`` of
the launcher's group: tests/coupler/test_kill.py)."""

import json
import os
import signal
import time

import numpy as np
import pytest

from runtime.errors import CaseError
from coupler.launch import mpiexec, run_processes
from tests.coupler import runs
from tests.coupler.h5files import h5_datasets

STEPS, EVERY = 400, 10


def _mpi(transport):
    if transport == "mpi":
        try:
            mpiexec()
        except CaseError:  # pragma: no cover - the environment ships the mpich wheel
            pytest.skip("no mpiexec next to sys.executable")


def _one_line(stderr: str, start: str) -> str:
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith(start), stderr[-3000:]
    assert "Traceback" not in stderr
    return lines[0]


@pytest.mark.timeout(300)
@pytest.mark.parametrize("transport, sig", [
    pytest.param("inprocess", signal.SIGINT),
    pytest.param("inprocess", signal.SIGTERM),
    pytest.param("mpi", signal.SIGINT, marks=pytest.mark.mpi),
    pytest.param("mpi", signal.SIGTERM, marks=pytest.mark.mpi),
])
def test_signal_stops_the_run_and_leaves_it_readable(tmp_path, transport, sig):
    _mpi(transport)
    case = runs.write_scene(tmp_path / "case.toml", STEPS, EVERY)
    out = tmp_path / "run"
    proc = runs.start(case, out, transport)
    runs.wait_for_step(proc, out, EVERY + 3)
    pids = run_processes(proc.pid)
    t0 = time.monotonic()
    os.kill(proc.pid, sig)
    _, err = proc.communicate(timeout=30)
    stopped = time.monotonic() - t0
    runs.wait_gone(pids, timeout=max(0.1, 5.0 - stopped))
    assert stopped < 5.0
    assert proc.returncode == 128 + sig
    line = _one_line(err, f"interrupted: coupled run stopped by {signal.Signals(sig).name}")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["reason"] == signal.Signals(sig).name
    assert summary["checkpoint_step"] is not None and summary["checkpoint_step"] >= EVERY
    assert f"last checkpoint at step {summary['checkpoint_step']}" in line
    runs.check_readable(out)
    assert not list(out.glob(".*.h5.*")), "spare copies left"
    # every participant stopped at one step and checkpointed it
    assert summary["checkpoint_step"] == summary["reached_step"]
    if sig == signal.SIGINT:
        _restart_equals_uninterrupted(tmp_path, case, out, summary["checkpoint_step"], transport)


def _restart_equals_uninterrupted(tmp_path, case, out, step, transport):
    """The restart from the signal's checkpoint to ``step + 6`` equals ``step + 6`` steps in
    one go (the final checkpoint holds the in-flight fields of the step it stopped at)."""
    end = step + 6
    runs.run(case, tmp_path / "full", "inprocess", "--steps", str(end))
    runs.run(case, out, transport, "--restart", "--steps", str(end))
    a, b = h5_datasets(tmp_path / "full"), h5_datasets(out)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.mpi
@pytest.mark.timeout(300)
def test_a_killed_participant_is_named_with_its_last_report(tmp_path):
    _mpi("mpi")
    case = runs.write_scene(tmp_path / "case.toml", STEPS, EVERY)
    out = tmp_path / "run"
    proc = runs.start(case, out, "mpi")
    runs.wait_for_step(proc, out, 5)
    pid = runs.report(out, "membrane")["pid"]
    pids = run_processes(proc.pid)
    os.kill(pid, signal.SIGKILL)
    _, err = proc.communicate(timeout=30)
    runs.wait_gone(pids)
    assert proc.returncode == 1
    line = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(line) == 1 and "Traceback" not in err, err[-3000:]
    assert line[0].startswith(f"error: participant 'membrane' failed: process {pid} died "
                              "without reporting an error"), err
    assert "its last report: completed step" in line[0]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["failed_role"] == "membrane"
    runs.check_readable(out)


@pytest.mark.timeout(120)
def test_a_participant_stuck_in_a_step_does_not_hold_the_launcher(toy_case, tmp_path):
    """In process, a participant inside a 30 s step cannot stop at a step boundary: the
    launcher still exits within 5 s of SIGTERM (3.5 s of grace), with the summary written."""
    case = toy_case(steps=4, coupling={"checkpoint_every": 2, "plots": False},
                    flow={"sleep_s": 30.0})
    out = tmp_path / "run"
    proc = runs.start(case, out, "inprocess")
    while not (out / "case.resolved.json").exists():
        assert proc.poll() is None
        time.sleep(0.01)
    time.sleep(1.0)  # the flow is in its first step
    t0 = time.monotonic()
    os.kill(proc.pid, signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert time.monotonic() - t0 < 5.0 and proc.returncode == 143
    _one_line(err, "interrupted: coupled run stopped by SIGTERM")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["checkpoint_step"] is None


@pytest.mark.timeout(120)
@pytest.mark.parametrize("transport", ["inprocess", pytest.param("mpi", marks=pytest.mark.mpi)])
def test_timeout_stops_at_a_checkpointed_step(toy_case, tmp_path, transport):
    """``coupling.timeout_s`` stops the run as a signal does: every participant at one step,
    checkpointed; the summary says why; the restart completes the run."""
    _mpi(transport)
    from coupler.config import load_case
    from coupler.launch import run_case
    from coupler.participant import RunTimeout

    path = toy_case(steps=400, coupling={"checkpoint_every": 7, "plots": False},
                    flow={"sleep_s": 0.01})
    out = tmp_path / "run"
    with pytest.raises(RunTimeout, match=r"stopped after 4\.0 s \(coupling\.timeout_s\) after "
                                         r"step \d+ of 400.*last checkpoint at step \d+"):
        run_case(load_case(path), out, transport=transport, timeout_s=4.0, progress=False,
                 capture=True)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and summary["reason"] == "timeout after 4.0 s"
    assert summary["checkpoint_step"] == summary["reached_step"] > 0
    done = run_case(load_case(path, steps=summary["reached_step"] + 3), out,
                    transport="inprocess", progress=False, restart=True)
    assert done["restarted_from"] == summary["reached_step"]
