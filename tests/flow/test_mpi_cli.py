"""``mpiexec -n K python -m mpi4py -m flow_lbm CASE.toml``: output and checkpoints gathered on
rank 0 equal the one-rank run; a checkpoint written with K = 2 ranks restarts with K = 3.

Tolerances: fields and populations max |difference| <= 1e-12 (float64); diagnostics equal to
1e-12 relative (the mass is a sum over ranks). Every launch has a timeout, so a hang fails.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest

from runtime.checkpoint import load_checkpoint
from runtime.output import read_diagnostics
from flow_lbm.__main__ import main

MPIEXEC = Path(sys.executable).with_name("mpiexec")
pytestmark = [pytest.mark.mpi, pytest.mark.timeout(300)]
if not MPIEXEC.is_file():  # pragma: no cover
    pytestmark.append(pytest.mark.skip(reason="no mpiexec next to sys.executable"))

CASE = """
[flow]
collision = "trt"
[scene]
type = "crossslot"
resolution = 6
re = 10.0
arm_length = 2.0
[run]
steps = 300
check_every = 50
output_every = 100
checkpoint_every = 75
"""


def _mpi(k, *args, timeout=200):
    env = dict(os.environ, NUMBA_NUM_THREADS="1", OMP_NUM_THREADS="1")
    p = subprocess.run([str(MPIEXEC), "-n", str(k), sys.executable, "-m", "mpi4py", "-m", "flow_lbm", *args],
                       capture_output=True, text=True, timeout=timeout, env=env)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return p


def _fields(h5):
    out = {}
    with h5py.File(h5, "r") as f:
        for step in f["fields"]:
            for name, d in f["fields"][step].items():
                out[f"{step}/{name}"] = d[...]
    return out


def test_cli_k2_then_restart_k3_equals_one_rank(tmp_path):
    case = tmp_path / "case.toml"
    case.write_text(CASE)
    a, b = tmp_path / "serial", tmp_path / "mpi"
    assert main([str(case), "--out", str(a), "--quiet"]) == 0
    # K = 2 stops at 100: its last checkpoint is at step 75 (an odd step: ghost planes matter)
    _mpi(2, str(case), "--out", str(b), "--quiet", "--stop-at", "100")
    assert not (b / "summary.json").exists()
    ck, meta = load_checkpoint(b / "checkpoints", "flow")
    assert meta["step"] == 75
    _mpi(3, str(case), "--out", str(b), "--quiet", "--restart")
    fa, fb = _fields(a / "flow.h5"), _fields(b / "flow.h5")
    assert sorted(fa) == sorted(fb) and len(fa) >= 6
    for k in fa:
        assert np.abs(fa[k].astype(float) - fb[k].astype(float)).max() <= 1e-12, k
    da, db = read_diagnostics(a / "flow.h5"), read_diagnostics(b / "flow.h5")
    assert sorted(da) == sorted(db) and len(da["step"]) == 6
    for k in da:
        np.testing.assert_allclose(db[k], da[k], rtol=1e-12, atol=1e-15, err_msg=k)
    pa, _ = load_checkpoint(a / "checkpoints", "flow")
    pb, _ = load_checkpoint(b / "checkpoints", "flow")
    assert np.abs(pa["state.populations"] - pb["state.populations"]).max() <= 1e-12
    # only rank 0 wrote: one run file, one summary
    assert sorted(p.name for p in b.iterdir() if p.suffix in (".h5", ".json")) == \
        sorted(p.name for p in a.iterdir() if p.suffix in (".h5", ".json"))
