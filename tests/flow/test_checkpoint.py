"""Checkpoint and restart: a run stopped and restarted from its checkpoint ends bitwise
identical to an uninterrupted run (fields, diagnostics, populations)."""

import h5py
import numpy as np
import pytest

from runtime.checkpoint import load_checkpoint
from runtime.output import read_diagnostics
from flow_lbm.__main__ import main

CASES = {
    "duct_body_force": """
[flow]
collision = "trt"
[scene]
type = "duct"
resolution = 8
re = 5.0
length = 2
[run]
steps = 700
check_every = 100
output_every = 200
checkpoint_every = 300
""",
    "crossslot_bgk": """
[flow]
collision = "bgk"
[scene]
type = "crossslot"
resolution = 6
re = 10.0
arm_length = 2.0
[run]
steps = 500
check_every = 50
output_every = 100
checkpoint_every = 150
""",
}


def _fields(h5):
    out = {}
    with h5py.File(h5, "r") as f:
        for step in f["fields"]:
            for name, d in f["fields"][step].items():
                out[f"{step}/{name}"] = d[...]
    return out


@pytest.mark.parametrize("name", list(CASES))
def test_restart_is_bitwise_identical(tmp_path, name):
    case = tmp_path / "case.toml"
    case.write_text(CASES[name])
    a, b = tmp_path / "a", tmp_path / "b"
    assert main([str(case), "--out", str(a), "--quiet"]) == 0
    # interrupted after a step that is not a checkpoint step: the restart goes back to the
    # last checkpoint (300 for the duct, 300 for the cross-slot) and redoes the rest
    stop = 400 if name == "duct_body_force" else 350
    assert main([str(case), "--out", str(b), "--quiet", "--stop-at", str(stop)]) == 0
    assert not (b / "summary.json").exists()
    assert main([str(case), "--out", str(b), "--quiet", "--restart"]) == 0
    fa, fb = _fields(a / "flow.h5"), _fields(b / "flow.h5")
    assert sorted(fa) == sorted(fb) and len(fa) >= 3
    for k in fa:
        assert np.array_equal(fa[k], fb[k]), k
    da, db = read_diagnostics(a / "flow.h5"), read_diagnostics(b / "flow.h5")
    assert sorted(da) == sorted(db)
    for k in da:
        assert np.array_equal(da[k], db[k], equal_nan=True), k
    pa, _ = load_checkpoint(a / "checkpoints", "flow")
    pb, mb = load_checkpoint(b / "checkpoints", "flow")
    assert np.array_equal(pa["state.populations"], pb["state.populations"])
    import json

    sb = json.loads((b / "summary.json").read_text())
    assert sb["restarted_from"] == mb["step"] or sb["restarted_from"] < sb["steps"]


def test_restart_refuses_a_changed_case(tmp_path):
    case = tmp_path / "case.toml"
    case.write_text(CASES["duct_body_force"])
    out = tmp_path / "run"
    assert main([str(case), "--out", str(out), "--quiet", "--stop-at", "300"]) == 0
    case.write_text(CASES["duct_body_force"].replace("re = 5.0", "re = 6.0"))
    assert main([str(case), "--out", str(out), "--quiet", "--restart"]) == 2
    # only run.steps may change: a longer run continues
    case.write_text(CASES["duct_body_force"].replace("steps = 700", "steps = 800"))
    assert main([str(case), "--out", str(out), "--quiet", "--restart"]) == 0
    d = read_diagnostics(out / "flow.h5")
    assert d["step"][-1] == 800 and np.all(np.diff(d["step"]) == 100)
