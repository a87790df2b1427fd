"""The coupled flow participant on either population storage (``flow.storage``): a cross-slot
run with a cell (viscosity contrast, the membrane's TRT Lambda around it, damage) and solute
gives the same flow, membrane and transport fields with ``"sparse"`` as with ``"dense"``, bit
for bit (``np.array_equal`` on every output dataset and diagnostic: both storages do the same
arithmetic), and a sparse run checkpointed at an odd solver step and restarted equals the run
in one go, bit for bit."""

from __future__ import annotations

import tomllib

import pytest

from coupler.config import load_case
from coupler.launch import run_case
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
