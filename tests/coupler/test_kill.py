"""``kill -9`` of a real coupled run at a random step after its first checkpoint, then
``--restart``: every output file is readable after the kill and the restarted run's files
(fields, meshes, diagnostics of every step) equal those of the uninterrupted run bitwise,
in process and under MPI."""

import json

import numpy as np
import pytest

from coupler.errors import CaseError
from coupler.launch import mpiexec
from tests.coupler import runs
from tests.coupler.h5files import h5_datasets

STEPS, EVERY = 36, 6


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The uninterrupted run (in process; MPI gives the same bits, tests/coupler/test_mpi.py)."""
    d = tmp_path_factory.mktemp("kill")
    case = runs.write_scene(d / "case.toml", STEPS, EVERY)
    runs.run(case, d / "full", "inprocess")
    return case, h5_datasets(d / "full")


def _kill_and_restart(reference, tmp_path, transport, seed):
    case, full = reference
    rng = np.random.default_rng(seed)
    target = int(rng.integers(EVERY + 1, STEPS - 4))
    out = tmp_path / f"run{seed}"
    proc = runs.start(case, out, transport)
    seen = runs.wait_for_step(proc, out, target)
    pids = runs.kill_everything(proc)
    runs.wait_gone(pids)
    assert not (out / "summary.json").exists(), "the run ended before it was killed"
    frames = runs.check_readable(out)
    assert {"flow.h5", "membrane.h5", "transport.h5"} <= set(frames)
    assert frames["flow.h5"] >= 1 + EVERY // 3  # the frames up to the first checkpoint at least
    runs.run(case, out, transport, "--restart")
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["restarted_from"] >= EVERY
    assert summary["restarted_from"] <= seen
    got = h5_datasets(out)
    assert got.keys() == full.keys()
    for k in full:
        np.testing.assert_array_equal(got[k], full[k], err_msg=k)
    leftovers = [p.name for p in out.rglob(".*")]
    assert leftovers == [], leftovers
    return seen


def _mpi():
    try:
        mpiexec()
    except CaseError:  # pragma: no cover - the environment ships the mpich wheel
        pytest.skip("no mpiexec next to sys.executable")


@pytest.mark.timeout(300)
@pytest.mark.parametrize("seed", [1])
def test_kill_inprocess_run_and_restart_is_bitwise(reference, tmp_path, seed):
    _kill_and_restart(reference, tmp_path, "inprocess", seed)


@pytest.mark.mpi
@pytest.mark.timeout(300)
@pytest.mark.parametrize("seed", [2])
def test_kill_mpi_run_and_restart_is_bitwise(reference, tmp_path, seed):
    _mpi()
    _kill_and_restart(reference, tmp_path, "mpi", seed)


@pytest.mark.slow
@pytest.mark.timeout(1200)
@pytest.mark.parametrize("transport", ["inprocess", "mpi"])
def test_kill_and_restart_at_many_random_steps(reference, tmp_path, transport):
    if transport == "mpi":
        _mpi()
    seen = [_kill_and_restart(reference, tmp_path, transport, seed) for seed in range(10, 16)]
    assert len(set(seen)) > 1
