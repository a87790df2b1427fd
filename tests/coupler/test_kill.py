"""``kill -9`` of a real coupled run at a random step after its first checkpoint, then
``--restart``: every output file is readable after the kill and the restarted run's files
(fields, meshes, diagnostics of every step) equal those of the uninterrupted run bitwise,
in process and under MPI."""

import json
import os
import signal

import numpy as np
import pytest

from runtime.errors import CaseError
from coupler.launch import mpiexec, run_processes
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


def _kill_and_restart(reference, tmp_path, transport, seed, launcher_only=False):
    """``launcher_only``: ``kill -9`` of the launcher's group alone (mpiexec and the
    participants must then go by themselves within 5 s); otherwise of every process."""
    case, full = reference
    rng = np.random.default_rng(seed)
    target = int(rng.integers(EVERY + 1, STEPS - 4))
    out = tmp_path / f"run{seed}"
    proc = runs.start(case, out, transport)
    seen = runs.wait_for_step(proc, out, target)
    if launcher_only:
        pids = run_processes(proc.pid)
        assert len(pids) >= 4  # mpiexec, its proxy and three participants
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=10)
    else:
        pids = runs.kill_everything(proc)
    assert runs.wait_gone(pids) < 5.0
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
    """Only the launcher's group is killed: mpiexec gets SIGKILL from the kernel
    (PR_SET_PDEATHSIG) and each participant exits when it sees its launcher gone."""
    _mpi()
    _kill_and_restart(reference, tmp_path, "mpi", seed, launcher_only=True)


@pytest.mark.slow
@pytest.mark.timeout(1200)
@pytest.mark.parametrize("transport", ["inprocess", "mpi"])
def test_kill_and_restart_at_many_random_steps(reference, tmp_path, transport):
    if transport == "mpi":
        _mpi()
    seen = [_kill_and_restart(reference, tmp_path, transport, seed,
                              launcher_only=transport == "mpi" and seed % 2 == 0)
            for seed in range(10, 16)]
    assert len(set(seen)) > 1


WRITER = """
import sys
import numpy as np
from runtime.output import RunWriter
w = RunWriter(sys.argv[1], "flow", diag_flush_every=3)
rng = np.random.default_rng(0)
tri = np.array([[0, 1, 2], [1, 2, 3]])
for s in range(100000):
    w.write_lattice(s, float(s), {"velocity": np.full((3, 16, 12, 10), float(s)),
                                  "density": np.full((16, 12, 10), -float(s))})
    w.write_mesh(s, float(s), np.full((4, 3), float(s)), tri, cell_data={"d": np.full(2, s)})
    w.diagnostics(s, float(s), umax=float(s))
"""


def test_writer_killed_at_random_moments_leaves_a_complete_file(tmp_path):
    """A process writing frames, meshes and diagnostics rows as fast as it can is killed
    (SIGKILL) at 6 seeded random moments: each time the file opens, holds frames 0..k
    complete and in order (the values say which frame), the diagnostics rows are whole
    batches of frames written, and the XDMF index names only what the file holds; the
    restart's repair keeps frames up to a step and drops the spare copy."""
    import subprocess
    import sys
    import time

    import h5py

    from runtime.output import read_diagnostics, resume_run_writer

    script = tmp_path / "writer.py"
    script.write_text(WRITER)
    rng = np.random.default_rng(7)
    counts = []
    for i in range(6):
        out = tmp_path / f"w{i}"
        out.mkdir()
        proc = subprocess.Popen([sys.executable, str(script), str(out)])
        while not (out / "flow.xdmf").exists():
            time.sleep(0.001)
        time.sleep(float(rng.uniform(0.05, 0.6)))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        frames = runs.check_readable(out)
        with h5py.File(out / "flow.h5") as f:
            steps = sorted(int(k) for k in f["fields"])
            assert steps == list(range(len(steps))) and steps
            for s in steps:
                assert (f[f"fields/{s:09d}/velocity"][...] == s).all()
                assert (f[f"fields/{s:09d}/density"][...] == -s).all()
            mesh = sorted(int(k) for k in f["mesh"] if k.isdigit())
            assert mesh in (steps, steps[:-1])
        diag = read_diagnostics(out / "flow.h5")
        if diag:
            assert list(diag["step"]) == list(range(len(diag["step"])))
            assert len(diag["step"]) % 3 == 0 and len(diag["step"]) <= len(steps)
        counts.append(frames["flow.h5"])
        keep = len(mesh) // 2
        resume_run_writer(out, "flow", keep).close()
        with h5py.File(out / "flow.h5") as f:
            assert sorted(int(k) for k in f["fields"]) == list(range(keep + 1))
        assert sorted(p.name for p in out.iterdir()) == ["flow.h5", "flow.xdmf"]
    assert len(set(counts)) > 1  # killed at different moments


def test_restart_sets_aside_a_recording_left_unreadable(toy_case, tmp_path, capsys):
    """A recording is kept open by its writer, so a kill can leave it unreadable: the restart
    keeps it aside, says so, and records afresh instead of failing on it."""
    from coupler.config import load_case
    from coupler.launch import run_case
    from coupler.record import Recording

    path = toy_case(steps=12, coupling={"checkpoint_every": 4, "record_every": 1,
                                        "plots": False})
    out = tmp_path / "run"
    run_case(load_case(path, steps=8), out, transport="inprocess", progress=False)
    rec = out / "interface" / "flow.h5"
    rec.write_bytes(rec.read_bytes()[:1000])  # cut short, as by a kill while it was written
    run_case(load_case(path), out, transport="inprocess", progress=False, restart=True)
    assert (out / "interface" / ".flow.h5.broken").is_file()
    assert "interface/flow.h5 of the interrupted run cannot be read" in capsys.readouterr().err
    Recording(out / "interface").close()  # readable again
