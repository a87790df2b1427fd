"""The interior mass and its levelling (flow_lbm.mass): one summation order for every storage,
so the dense and the sparse storage give the same bits, at any thread count and parity."""

import math

import numba
import numpy as np
import pytest

from flow_lbm.crossslot import crossslot
from flow_lbm.solver import FlowSolver
from flow_lbm.sparse import SparseFlowSolver


def _pair(dtype):
    cs = crossslot(8, 2.0, 0.02, 0.5)
    ins = tuple(o.boundary(cs.shape) for o in cs.openings)
    rng = np.random.default_rng(20261217)
    u0 = 0.01 * rng.standard_normal((3,) + cs.shape) * ~cs.solid
    out = []
    for cls in (FlowSolver, SparseFlowSolver):
        s = cls(cs.shape, 0.8, collision="trt", solid=cs.solid, boundary_links=cs.links,
                periodic=(False, False, False), inlets=ins, dtype=dtype)
        s.initialize(1.0, u0)
        out.append(s)
    return out


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_interior_mass_and_its_levelling_are_the_same_bits_in_both_storages(dtype):
    """At an odd and an even step: interior_mass equal bit for bit between the storages and to
    an exactly rounded sum (math.fsum) within 1e-13 relative; level_mass then the same delta
    and the same populations (bit for bit), and the mass back at its target to 1e-14."""
    dense, sparse = _pair(dtype)
    target = dense.interior_mass() * 1.001
    for n in (3, 1):
        for s in (dense, sparse):
            s.step(n)
        m = [s.interior_mass() for s in (dense, sparse)]
        assert m[0] == m[1]
        exact = math.fsum(float(v) for v in np.concatenate(
            [p[dense._report_mask] for p in dense._views()]).astype(np.float64))
        assert abs(m[0] / exact - 1) < 1e-13
        deltas = [s.level_mass(target) for s in (dense, sparse)]
        assert deltas[0] == deltas[1] and deltas[0] != 0.0
        fluid = dense._report_mask  # the storages differ at solid and opening-face nodes
        assert np.array_equal(np.stack(dense._views())[:, fluid], np.stack(sparse._views())[:, fluid])
        tol = 1e-14 if dtype == np.float64 else 1e-6
        assert abs(sparse.interior_mass() / target - 1) < tol


def test_interior_mass_does_not_depend_on_the_thread_count():
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs two numba threads")
    _, sparse = _pair(np.float64)
    sparse.step(3)
    got = []
    for n in (1, 2):
        numba.set_num_threads(n)
        try:
            got.append(sparse.interior_mass())
        finally:
            numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    assert got[0] == got[1]
