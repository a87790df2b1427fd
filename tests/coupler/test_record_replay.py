"""Record every interface field, then replay each participant alone: bitwise the same."""

import h5py
import numpy as np
import pytest

from runtime.errors import CaseError
from coupler.record import Recorder, Recording
from coupler.toy import ToyFlow, ToyMembrane, ToyTransport
from coupler.transports.inprocess import run_inprocess
from coupler.transports.replay import ReplayMismatch, run_replay

FACTORIES = {"flow": ToyFlow, "membrane": ToyMembrane, "transport": ToyTransport}


def live(tmp_path, scheme, nsteps=12, every=1):
    ps = [ToyFlow({}), ToyMembrane({}), ToyTransport({})]
    recs = {p.role: Recorder(tmp_path / "interface", p.role, every) for p in ps}
    res = run_inprocess(ps, nsteps, scheme, recorders=recs)
    return {r.role: r for r in res}, tmp_path / "interface"


@pytest.mark.parametrize("scheme", ["serial", "concurrent"])
def test_replay_of_each_participant_is_bitwise(tmp_path, scheme):
    results, rec = live(tmp_path, scheme)
    with h5py.File(rec / "membrane.h5") as f:
        assert f["data/membrane.positions"].shape == (12, 12, 3)
        assert f["init/membrane.triangles"].dtype == np.int64
        assert f.attrs["scheme"] == scheme
    for role, cls in FACTORIES.items():
        result, diffs = run_replay(cls({}), rec)
        assert result.diagnostics == results[role].diagnostics, role
        assert all(d == 0.0 for d in diffs.values()), (role, diffs)
        if role != "transport":
            assert diffs, role


def test_replay_detects_a_changed_participant(tmp_path):
    _, rec = live(tmp_path, "serial")
    with pytest.raises(ReplayMismatch, match=r"membrane\.forces: replayed membrane differs from "
                                             r"the recording at step 1"):
        run_replay(ToyMembrane({"stiffness": 0.0500001}), rec)
    _, diffs = run_replay(ToyMembrane({"stiffness": 0.0500001}), rec, verify="report")
    assert diffs["membrane.forces"] > 0 and diffs["membrane.triangles"] == 0.0


def test_sparse_recording_is_kept_but_cannot_be_replayed(tmp_path):
    _, rec = live(tmp_path, "serial", nsteps=10, every=3)
    with h5py.File(rec / "flow.h5") as f:
        assert list(f["steps/flow.velocity"][...]) == [0, 3, 6, 9]
    r = Recording(rec)
    with pytest.raises(CaseError, match=r"flow\.velocity: the recording holds no write at step 4"):
        r.value("flow", "flow.velocity", 4)
    with pytest.raises(CaseError, match="replay needs record_every = 1"):
        run_replay(ToyTransport({}), r)
    r.close()


def test_replay_refuses_more_steps_than_recorded(tmp_path):
    _, rec = live(tmp_path, "serial", nsteps=5)
    with pytest.raises(CaseError, match="coupling.steps: 8 steps asked, the recording holds 5"):
        run_replay(ToyFlow({}), rec, 8)


def test_transport_replayed_on_a_run_recorded_without_it(tmp_path):
    ps = [ToyFlow({}), ToyMembrane({})]
    recs = {p.role: Recorder(tmp_path / "interface", p.role) for p in ps}
    run_inprocess(ps, 10, "serial", recorders=recs)
    full, _ = live(tmp_path / "full", "serial", nsteps=10)
    result, diffs = run_replay(ToyTransport({}), tmp_path / "interface")
    assert result.diagnostics == full["transport"].diagnostics
    assert diffs == {}
