"""The coupled flow participant on either population storage (``flow.storage``) and on several
MPI ranks: a cross-slot run with a cell (viscosity contrast, the membrane's TRT Lambda around
it, damage) and solute gives the same flow, membrane and transport fields with ``"sparse"`` as
with ``"dense"``, bit for bit (``np.array_equal`` on every output dataset and diagnostic: both
storages do the same arithmetic); a sparse run checkpointed at an odd solver step and
restarted equals the run in one go, bit for bit; the flow participant with its lattice in MPI
slabs over 2 ranks (dense and sparse) gives the one-process interface fields bit for bit."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from coupler.config import case_from_dict, load_case
from coupler.launch import run_case
from coupler.registry import create
from coupler.transports.inprocess import run_inprocess
from flow_lbm.participant import FlowParticipant
from flow_lbm.sparse import SparseFlowSolver
from runtime.checkpoint import load_checkpoint
from runtime.errors import CaseError
from tests.coupler.test_restart import assert_same_run

CASE = """
[coupling]
steps = 12
scheme = "serial"
checkpoint_every = 6
record_every = 1
plots = false
timeout_s = 120
[flow]
scene = "crossslot"
resolution = 8
arm_length = 1.0
u_mean = 0.02
tau = 0.8
viscosity_ratio = 4.0
spinup_steps = 5
check_every = 3
output_every = 6
storage = "{storage}"
[membrane]
law = "skalak"
G_s = 5e-3
diagnostics_every = 3
output_every = 6
[membrane.mesh]
refinement = 1
radius = 2.0
center = [6.5, 3.5, 7.0]
[membrane.damage]
Y_D = 1e-8
Y_C = 1e-2
k_p = 0.05
[transport]
diffusivity = 0.1
output_every = 6
[transport.boundaries]
x_lo = {{ kind = "inflow", value = 1.0 }}
x_hi = {{ kind = "inflow", value = 1.0 }}
y_lo = {{ kind = "zero_flux" }}
y_hi = {{ kind = "zero_flux" }}
z_lo = {{ kind = "outflow" }}
z_hi = {{ kind = "outflow" }}
"""


def _case(tmp_path, storage, steps=None):
    path = tmp_path / f"{storage}.toml"
    path.write_text(CASE.format(storage=storage))
    return load_case(path, steps=steps) if steps else load_case(path)


def test_sparse_coupled_run_equals_dense_and_restarts_bitwise(tmp_path):
    dense = run_case(_case(tmp_path, "dense"), tmp_path / "dense", transport="inprocess", progress=False)
    flow = FlowParticipant(tomllib.loads(CASE.format(storage="sparse"))["flow"])
    assert flow.cfg.resolved_membrane_magic is not None  # the membrane's Lambda region is on
    assert isinstance(flow._build(1), SparseFlowSolver)
    sparse = run_case(_case(tmp_path, "sparse"), tmp_path / "sparse", transport="inprocess", progress=False)
    assert_same_run(dense, sparse, tmp_path / "dense", tmp_path / "sparse", ("", "interface"))
    run_case(_case(tmp_path, "sparse", steps=6), tmp_path / "rs", transport="inprocess", progress=False)
    rs = run_case(_case(tmp_path, "sparse"), tmp_path / "rs", transport="inprocess", progress=False,
                  restart=True)
    arrays, _ = load_checkpoint(tmp_path / "rs" / "checkpoints", "flow")
    assert int(arrays["state.solver.time_step"]) % 2 == 1  # the AA pattern's odd layout
    assert_same_run(sparse, rs, tmp_path / "sparse", tmp_path / "rs", ("", "interface"))


def test_storage_key_is_validated():
    with pytest.raises(CaseError, match=r"^flow\.storage: 'packed'"):
        FlowParticipant({"scene": "shear", "storage": "packed"})


DRIVER = r'''
import json, sys, tomllib
import numpy as np
from mpi4py import MPI
sys.path.insert(0, sys.argv[2])
from tests.coupler.test_flow_storage import coupled_state
job = json.loads(sys.argv[1])
rank = MPI.COMM_WORLD.Get_rank()
for storage in ("dense", "sparse"):
    res = coupled_state(storage, MPI.COMM_WORLD, out_dir=f"{job['out']}_{storage}_rank{rank}")
    if MPI.COMM_WORLD.Get_rank() == 0:
        np.savez(job["out"] + f"_{storage}.npz", **res)
'''


def coupled_state(storage, comm=None, steps=8, out_dir=None):
    """The flow participant's interface fields after ``steps`` coupled in-process steps of
    :data:`CASE` (flow on the ranks of ``comm``, the membrane and the transport repeated on
    every rank, each rank writing into its own ``out_dir``: the flow into rank 0's only)."""
    data = tomllib.loads(CASE.format(storage=storage))
    data["coupling"]["checkpoint_every"] = 0
    data["flow"]["output_every"] = 4  # collective fields: every rank assembles, rank 0 writes
    case = case_from_dict(data, steps=steps)
    ps = [create(r, case) for r in case.roles]
    flow = next(p for p in ps if p.role == "flow")
    flow.comm = comm
    if out_dir is not None:
        Path(out_dir).mkdir(parents=True)
    run_inprocess(ps, steps, "serial", out_dir=out_dir)
    s = flow.solver
    return {"u": np.array(flow.u), "un": np.array(flow.un), "x": np.array(flow.x),
            "velocity": s.velocity(), "density": s.density(), "size": np.array(1 if comm is None else comm.Get_size())}


@pytest.mark.mpi
@pytest.mark.timeout(300)
def test_flow_participant_on_two_ranks_equals_one_process(tmp_path):
    """The coupled flow participant with its lattice in MPI slabs over 2 ranks (dense and sparse
    slabs): the same flow.velocity, membrane velocities and fields as one process, bitwise;
    only rank 0 writes flow.h5."""
    mpiexec = Path(sys.executable).with_name("mpiexec")
    if not mpiexec.is_file():  # pragma: no cover - the environment ships the mpich wheel
        pytest.skip("no mpiexec next to sys.executable")
    drv = tmp_path / "driver.py"
    drv.write_text(DRIVER)
    root = str(Path(__file__).resolve().parents[2])
    env = dict(os.environ, OMP_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    out = tmp_path / "res"
    p = subprocess.run([str(mpiexec), "-n", "2", sys.executable, "-m", "mpi4py", str(drv),
                        json.dumps({"out": str(out)}), root],
                       capture_output=True, text=True, timeout=240, env=env, cwd=root)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    ref = coupled_state("dense")
    assert np.abs(ref["un"]).max() > 1e-4  # the membrane moves
    for storage in ("dense", "sparse"):
        res = dict(np.load(f"{out}_{storage}.npz"))
        assert int(res["size"]) == 2
        assert (tmp_path / f"res_{storage}_rank0" / "flow.h5").is_file()
        assert not (tmp_path / f"res_{storage}_rank1" / "flow.h5").exists()
        for k in ("u", "un", "x", "velocity", "density"):
            assert np.array_equal(res[k], ref[k]), (storage, k)
