"""The flow solver interface (flow_lbm.interface): every storage provides it, and the fields a
partner reads (velocity on a box, opening faces, the collision's velocity) are the same bits in
the dense and the sparse storage.

Tolerances: ``velocity_box`` against ``velocity()`` 1e-15 absolute (other summation order);
dense against sparse: bitwise (``np.array_equal``: the same arithmetic in the same order).
"""

from __future__ import annotations

import numpy as np
import pytest

from flow_lbm.crossslot import crossslot
from flow_lbm.interface import FlowSolverInterface
from flow_lbm.parallel import DistributedFlowSolver
from flow_lbm.solver import FlowSolver
from flow_lbm.sparse import SparseFlowSolver


def _crossslot_pair(rng, **kw):
    """A small cross-slot (mass-flux openings at all four arms, Bouzidi walls) with a random
    force field, built dense and sparse."""
    cs = crossslot(6, 2.0, 0.02, 0.5)
    ins = tuple(o.boundary(cs.shape) for o in cs.openings)
    force = 1e-5 * rng.standard_normal((3,) + cs.shape) * ~cs.solid
    out = []
    for cls in (FlowSolver, SparseFlowSolver):
        s = cls(cs.shape, 0.8, collision="trt", solid=cs.solid, boundary_links=cs.links,
                periodic=(False, False, False), inlets=ins, force_field=True, **kw)
        s.force[...] = force
        out.append(s)
    return out


def test_every_solver_provides_the_interface(rng):
    dense, sparse = _crossslot_pair(rng)
    dist = DistributedFlowSolver((8, 6, 6), 0.8, collision="trt", force_field=True)
    for s in (dense, sparse, dist):
        assert isinstance(s, FlowSolverInterface), type(s).__name__
    assert (dense.storage, sparse.storage) == ("dense", "sparse")
    assert dense.state_layout() == (dense.state_arrays()["populations"].shape, dense.dtype)
    assert sparse.state_layout() == (sparse.state_arrays()["populations"].shape, sparse.dtype)
    assert dist.state_layout() == FlowSolver((8, 6, 6), 0.8).state_layout()


def test_partner_fields_dense_equal_sparse_bitwise(rng):
    """velocity_box (whole lattice and a box), face_velocity, step(velocity_out) and the
    opening nodes: dense == sparse bit for bit, at both parities; velocity_box == velocity()."""
    dense, sparse = _crossslot_pair(rng)
    assert dense.needs_mass_levelling() and sparse.needs_mass_levelling()
    fd, fs = dense.opening_nodes(), sparse.opening_nodes()
    assert all(np.array_equal(a, b) for a, b in zip(fd[0] + fd[1], fs[0] + fs[1]))
    box = ((2, 9), (1, 5), (0, 7))  # reaches the z = 0 opening face
    for n in (7, 1):  # odd, then even time step
        ud, us = np.zeros((3,) + dense.shape), np.zeros((3,) + dense.shape)
        dense.step(n, velocity_out=ud)
        sparse.step(n, velocity_out=us)
        # the face nodes' bulk values depend on what each storage keeps beyond the faces; the
        # participant replaces them with the openings' values, as here
        faces = np.zeros(dense.shape, bool)
        faces[fd[0]] = True
        assert np.array_equal(ud[:, ~faces], us[:, ~faces])
        assert np.array_equal(dense.face_velocity(ud), sparse.face_velocity(us))
        assert np.abs(ud).max() > 1e-3
        vd, vs = np.full_like(ud, np.nan), np.full_like(ud, np.nan)
        dense.velocity_box(vd)
        sparse.velocity_box(vs)
        assert np.array_equal(vd, vs)
        np.testing.assert_allclose(vd, dense.velocity(), rtol=0, atol=1e-15)
        bd, bs = np.full_like(ud, np.nan), np.full_like(ud, np.nan)
        dense.velocity_box(bd, box)
        sparse.velocity_box(bs, box)
        assert np.array_equal(bd, bs, equal_nan=True)
        sl = (slice(None),) + tuple(slice(a, b) for a, b in box)
        assert np.array_equal(bd[sl], vd[sl])
        off = ~faces
        off[sl[1:]] = False
        assert np.isnan(bd[:, off]).all()  # outside the box and off the faces: untouched
        wd, ws = np.zeros_like(ud), np.zeros_like(ud)
        dense.face_velocity(wd)
        sparse.face_velocity(ws)
        assert np.array_equal(wd, ws)
        assert np.array_equal(wd[(slice(None),) + fd[0]], vd[(slice(None),) + fd[0]])


def test_sparse_refuses_force_magic_without_its_kernel(rng, monkeypatch):
    """Until the sparse 'fieldlam' kernel exists, force_magic is refused with a clear error."""
    import flow_lbm.sparse as sp

    def missing(parity, collision, force, tau, dtype):
        raise KeyError(f"no generated sparse bulk kernel for {(parity, collision, force, tau, dtype)}")

    monkeypatch.setattr(sp, "sparse_bulk_kernel", missing)
    with pytest.raises(ValueError, match="force_magic: the sparse storage has no 'fieldlam'"):
        SparseFlowSolver((6, 6, 6), 0.8, collision="trt", force_field=True, force_magic=1.9)
