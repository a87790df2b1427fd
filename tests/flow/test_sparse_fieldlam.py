"""The sparse storage's ``"fieldlam"`` bulk kernel (TRT, a second magic parameter at the nodes
``lreg`` marks) against the dense solver, which steps with the dense ``"fieldlam"`` kernel
(:class:`flow_lbm.solver.FlowSolver` with ``force_magic``).

Scene: a periodic 6 x 5 x 7 box, all fluid (so the sparse storage has no halo and the bulk
kernel is the whole step), a random force field on a 3 x 2 x 4 box plus a body force, the
second magic parameter on that box grown by one node, a perturbed initial state; five steps
(even and odd kernels). The sparse kernel is called with the layout of a
:class:`flow_lbm.sparse.SparseFlowSolver` of the same box (``runs``, ``offsets``, slots) and its
own population rows. Tolerance: max |f_sparse - f_dense| over all populations after every step
<= 1e-14 (float64) and 1e-6 (float32); both kernels do the same arithmetic in the same
order, so the difference is 0 in practice.
"""

import numpy as np
import pytest

from flow_lbm.lattice import D3Q19
from flow_lbm.solver import FlowSolver
from flow_lbm.sparse import SparseFlowSolver
from flow_lbm.sparse_kernels import sparse_bulk_kernel

SHAPE = (6, 5, 7)
BOX = ((1, 4), (2, 4), (2, 6))
LW, LM = 3.0 / 16.0, 1.9
TOL = {"f64": 1e-14, "f32": 1e-6}
STEPS = 5


def _sparse_populations(sp, rows, time_step):
    """Pre-collision f_i(x) (19, nx, ny, nz) from sparse rows, as SparseFlowSolver reads them:
    slot i at x (even time step) or slot ibar at x - c_i (odd)."""
    out = np.zeros((D3Q19.q,) + SHAPE, rows.dtype)
    for q in range(D3Q19.q):
        if time_step % 2 == 0:
            vals = rows[q, sp.fluid_slots]
        else:
            qb = D3Q19.opposite[q]
            vals = rows[qb, sp.neighbour_slots(qb)]
        out[q].reshape(-1)[sp.lin] = vals
    return out


@pytest.mark.parametrize("dt, tau_mode", [
    ("f64", "scalar"),
    ("f64", "field"),  # the coupled run's variant (viscosity contrast): compiled there anyway
    pytest.param("f32", "field", marks=pytest.mark.slow),  # 28 s of float32 compile, cold
    pytest.param("f32", "scalar", marks=pytest.mark.slow),
])
def test_sparse_fieldlam_equals_dense(rng, dt, tau_mode):
    dtype = np.float64 if dt == "f64" else np.float32
    scal = np.dtype(dtype).type
    tau = 0.8
    tf = (0.6 + 0.6 * rng.random(SHAPE)).astype(dtype) if tau_mode == "field" else None
    F = np.zeros((3,) + SHAPE)
    F[(slice(None),) + tuple(slice(lo, hi) for lo, hi in BOX)] = 1e-3 * rng.standard_normal(
        (3,) + tuple(hi - lo for lo, hi in BOX))
    body = (1e-4, -2e-5, 0.0)
    dense = FlowSolver(SHAPE, tau, "trt", magic=LW, dtype=dtype, force_field=True, force_magic=LM,
                       tau_field=tf, body_force=body)
    dense.set_force_magic_box(BOX, margin=1)
    region = dense.magic_region
    assert 0 < region.sum() < region.size
    dense.force[...] = F
    dense.initialize(1 + 0.01 * rng.standard_normal(SHAPE), 0.02 * rng.standard_normal((3,) + SHAPE))

    sp = SparseFlowSolver(SHAPE, tau, "trt", magic=LW, dtype=dtype, force_field=True)
    assert sp.n_halo == 0 and sp.n_fluid == np.prod(SHAPE)
    rows = np.zeros((D3Q19.q, sp.n_fluid), dtype)
    f0 = dense.populations()
    for q in range(D3Q19.q):
        rows[q, sp.fluid_slots] = f0[q].reshape(-1)[sp.lin]
    fd = dense.force.astype(dtype)
    wa, wb = dense.model.rates(tau, LW)
    wc = dense.model.rates(tau, LM)[1]
    flat_tau = tf.reshape(-1) if tf is not None else np.zeros(1, dtype)
    args = (*rows, sp.runs, sp.offsets, fd[0].reshape(-1), fd[1].reshape(-1), fd[2].reshape(-1),
            flat_tau, len(sp.runs), scal(wa), scal(wb), scal(LW), scal(body[0]), scal(body[1]),
            scal(body[2]), scal(wc), scal(LM), region.reshape(-1))
    kernels = {p: sparse_bulk_kernel(p, "trt", "fieldlam", tau_mode, dt) for p in ("even", "odd")}
    assert dense.model.kernel_key == "trt"
    for t in range(STEPS):
        kernels["even" if t % 2 == 0 else "odd"](*args)
        dense.step()
        err = np.abs(_sparse_populations(sp, rows, t + 1).astype(float) - dense.populations()).max()
        assert err <= TOL[dt], (t, err)
    moved = np.abs(dense.populations() - f0).max()
    assert moved > 1e3 * TOL[dt]  # the state did change: the comparison is not of two copies
