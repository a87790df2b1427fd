"""Sparse fluid storage (flow_lbm.sparse): same result as the dense solver, mass conservation,
restart, and the generated kernels in step with the dense generator.

Tolerances: float64 max |difference| <= 1e-12 against the dense solver (same arithmetic: in
practice 0); float32 <= 1e-6; mass of the closed periodic duct conserved to 1e-12 relative
over 200 steps (float64).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flow_lbm.config import build_flow_case
from flow_lbm.geometry import duct
from flow_lbm.scenes import build_scene
from flow_lbm.solver import FlowSolver
from flow_lbm.sparse import SparseFlowSolver

SCENES = {
    "duct_body_force": {"type": "duct", "resolution": 8, "re": 10.0, "length": 6},
    "duct_inlet": {"type": "duct", "resolution": 8, "re": 10.0, "drive": "inlet_outlet", "length": 16},
    "crossslot": {"type": "crossslot", "resolution": 6, "re": 10.0, "arm_length": 2.0},
    "crossslot_pressure": {"type": "crossslot", "resolution": 6, "re": 10.0, "arm_length": 2.0,
                           "outlet": "pressure"},
}


def _pair(scene, collision="trt", precision="float64"):
    """The scene built twice: dense, and with ``storage = "sparse"``."""
    case = build_flow_case({"flow": {"collision": collision, "precision": precision},
                            "scene": scene, "run": {"steps": 1}})
    dense = build_scene(case).solver
    sparse = build_scene(case, storage="sparse").solver
    assert type(dense) is FlowSolver and type(sparse) is SparseFlowSolver
    return dense, sparse


def _diff(a, b):
    return max(np.abs(a.velocity() - b.velocity()).max(), np.abs(a.density() - b.density()).max())


@pytest.mark.parametrize("name", list(SCENES))
def test_sparse_equals_dense(name):
    dense, sparse = _pair(SCENES[name])
    assert sparse.n_fluid == int((~dense.solid).sum())
    for n in (31, 2):  # odd and even time steps: both AA layouts
        dense.step(n)
        sparse.step(n)
        assert sparse.time_step == dense.time_step
        assert _diff(dense, sparse) <= 1e-12
        assert abs(dense.mass() - sparse.mass()) <= 1e-12 * dense.mass()
    assert np.abs(dense.velocity()).max() > 1e-3  # the flow is not trivially at rest


@pytest.mark.slow  # compiles the float32 kernels of both storages for this test alone
def test_sparse_equals_dense_float32():
    dense, sparse = _pair(SCENES["crossslot"], precision="float32")
    dense.step(21)
    sparse.step(21)
    assert _diff(dense, sparse) <= 1e-6


def test_force_field_and_tau_field_bgk(rng):
    """Guo forcing from a force field plus a body force, a relaxation time per node, BGK,
    half-way walls and Bouzidi walls at offset 0.3, against the dense solver."""
    d = duct(7, 5, offset=0.3, periodic_x=True)
    tau = 0.6 + 0.4 * rng.random(d.shape)
    force = 1e-5 * rng.standard_normal((3,) + d.shape)
    out = []
    for cls in (FlowSolver, SparseFlowSolver):
        s = cls(d.shape, 0.8, collision="bgk", solid=d.solid, boundary_links=d.links,
                periodic=d.periodic, body_force=(1e-5, 0, 0), force_field=True, tau_field=tau)
        s.force[...] = force
        s.step(25)
        out.append(s)
    assert _diff(*out) <= 1e-12


def test_mass_conserved_periodic_duct():
    _, s = _pair(SCENES["duct_body_force"])
    m0 = s.mass()
    s.step(200)
    assert abs(s.mass() - m0) <= 1e-12 * m0
    assert np.abs(s.velocity()[0]).max() > 1e-4


def test_restart_is_bitwise(tmp_path):
    _, a = _pair(SCENES["crossslot"])
    _, b = _pair(SCENES["crossslot"])
    a.step(13)
    state = a.state_arrays()
    a.step(10)
    b.load_state(state)
    b.step(10)
    assert np.array_equal(a.velocity(), b.velocity()) and np.array_equal(a.density(), b.density())


def test_storage_is_smaller_on_the_crossslot():
    dense, sparse = _pair(SCENES["crossslot"])
    dense_bytes = dense._buf.nbytes
    sparse_bytes = sparse.bytes_per_node * sparse.n_fluid
    frac = sparse.n_fluid / np.prod(dense.shape)
    assert frac < 0.6
    assert sparse_bytes < dense_bytes
    assert len(sparse.runs) < sparse.n_fluid / 3  # runs along z, a few index bytes per node
    # the runs reproduce the neighbour relation: slot of x + c_q for every fluid node
    from flow_lbm.lattice import D3Q19

    x = np.stack(np.unravel_index(sparse.lin, dense.shape), -1)
    for q in (1, 5, 12):
        y = x + D3Q19.c[q]
        inside = ((y >= 0) & (y < np.array(dense.shape))).all(1)
        yin = y[inside]
        fl = ~dense.solid[tuple(yin.T)]
        lin_y = np.ravel_multi_index(tuple(yin[fl].T), dense.shape)
        want = sparse.fluid_slots[np.searchsorted(sparse.lin, lin_y)]
        assert np.array_equal(sparse.neighbour_slots(q)[inside][fl], want)


def test_generated_kernels_are_up_to_date():
    """The module a sparse kernel is imported from (build area) holds what the generator writes."""
    import inspect

    from flow_lbm.sparse_kernels import _generate, sparse_bulk_kernel

    key = ("even", "trt", "field", "scalar", "f64")
    path = Path(inspect.getfile(sparse_bulk_kernel(*key).py_func))
    assert path.read_text() == _generate.module_source(*key)[1]


CLI_CASE = """
[flow]
collision = "trt"
[scene]
type = "crossslot"
resolution = 6
re = 10.0
arm_length = 2.0
[run]
steps = 200
check_every = 50
output_every = 100
checkpoint_every = 75
"""


def test_cli_storage_sparse_equals_dense_and_restarts(tmp_path):
    """``python -m flow_lbm CASE --storage sparse``: same fields and diagnostics as dense; a
    sparse checkpoint restarts sparse (bitwise) and is refused by a dense restart."""
    import h5py

    from runtime.output import read_diagnostics
    from flow_lbm.__main__ import main

    case = tmp_path / "case.toml"
    case.write_text(CLI_CASE)
    a, b = tmp_path / "dense", tmp_path / "sparse"
    assert main([str(case), "--out", str(a), "--quiet"]) == 0
    assert main([str(case), "--out", str(b), "--quiet", "--storage", "sparse", "--stop-at", "100"]) == 0
    assert main([str(case), "--out", str(b), "--quiet", "--restart"]) == 2  # dense from a sparse checkpoint
    assert main([str(case), "--out", str(b), "--quiet", "--restart", "--storage", "sparse"]) == 0

    def fields(h5):
        with h5py.File(h5, "r") as f:
            return {f"{s}/{n}": d[...] for s in f["fields"] for n, d in f["fields"][s].items()}

    fa, fb = fields(a / "flow.h5"), fields(b / "flow.h5")
    assert sorted(fa) == sorted(fb) and len(fa) >= 6
    for k in fa:
        assert np.abs(fa[k].astype(float) - fb[k].astype(float)).max() <= 1e-12, k
    da, db = read_diagnostics(a / "flow.h5"), read_diagnostics(b / "flow.h5")
    for k in da:
        np.testing.assert_allclose(db[k], da[k], rtol=1e-12, atol=1e-15, err_msg=k)


def test_field_box_steps_the_outside_with_the_plain_kernel_to_the_same_bits():
    """``set_field_box``: a cross-slot whose force, tau contrast and membrane Lambda region lie
    in one box, stepped with the box declared (the runs outside on the plain kernel) and without
    (the field kernel everywhere): the same populations and velocity output, bit for bit, at
    both parities; the declared box really splits the runs."""
    from flow_lbm.crossslot import crossslot

    rng = np.random.default_rng(20261217)
    cs = crossslot(8, 2.0, 0.02, 0.5)
    ins = tuple(o.boundary(cs.shape) for o in cs.openings)
    box = ((10, 14), (2, 6), (9, 13))
    sl = tuple(slice(lo, hi) for lo, hi in box)
    tau = np.full(cs.shape, 0.8)
    tau[sl] = 0.5 + 5 * 0.3
    force = 1e-5 * rng.standard_normal((3, 4, 4, 4)) * ~cs.solid[sl]
    runs = []
    for declared in (None, box):
        s = SparseFlowSolver(cs.shape, 0.8, collision="trt", solid=cs.solid, boundary_links=cs.links,
                             periodic=(False, False, False), inlets=ins, force_field=True,
                             tau_field=tau, force_magic=0.25)
        s.force[(slice(None),) + sl] = force
        s.set_force_magic_box(((11, 13), (3, 5), (10, 12)), margin=1)
        s.set_field_box(declared)
        u = np.zeros((2, 3) + cs.shape)
        s.step(5, velocity_out=u[0])
        s.step(4, velocity_out=u[1])
        runs.append((s.state_arrays()["populations"], u, s))
    assert len(runs[0][2]._segments()) == 1 and len(runs[1][2]._segments()) == 3
    assert np.array_equal(runs[0][0], runs[1][0])
    assert np.array_equal(runs[0][1], runs[1][1])
    assert np.abs(runs[0][1]).max() > 1e-3


def test_zero_solid_false_leaves_the_solid_nodes_and_writes_the_same_fluid_velocity():
    """``step(velocity_out=u, zero_solid=False)``: the caller's promise that the solid nodes of
    ``u`` hold 0 already, so the sparse storage skips its pass over them; the fluid nodes get
    the same bits as with the default (which sets the solid nodes to 0), at both parities."""
    from flow_lbm.crossslot import crossslot

    cs = crossslot(8, 2.0, 0.02, 0.5)
    ins = tuple(o.boundary(cs.shape) for o in cs.openings)
    solvers = [SparseFlowSolver(cs.shape, 0.8, solid=cs.solid, boundary_links=cs.links,
                                periodic=(False, False, False), inlets=ins) for _ in range(2)]
    marked = np.full((3,) + cs.shape, 7.0)  # not 0: shows which nodes a step wrote
    fluid = ~cs.solid
    for n in (3, 2):  # ends on an odd, then on an even step
        ref, kept = np.full_like(marked, 7.0), marked
        solvers[0].step(n, velocity_out=ref)
        solvers[1].step(n, velocity_out=kept, zero_solid=False)
        assert np.all(ref[:, cs.solid] == 0.0) and np.all(kept[:, cs.solid] == 7.0)
        assert np.array_equal(ref[:, fluid], kept[:, fluid])
        assert np.abs(ref[:, fluid]).max() > 1e-3
