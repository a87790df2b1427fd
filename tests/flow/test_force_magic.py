"""A second TRT magic parameter around an immersed membrane (FlowSolver ``force_magic``).

The nodes marked in ``magic_region`` relax their odd part with ``force_magic``, every other
node with ``magic``. Checked here: the fast kernels against the numpy oracle with the same
Lambda field (round-off, both tau modes); an empty region is ``magic`` everywhere and a full
one is ``force_magic`` everywhere, bit for bit; the region follows a box (grown by the
margin, off the walls, the old box cleared); bad arguments are refused. The physics (a force
sheet moves as with a uniform ``force_magic``; the duct is unchanged) is in
tests/validation/test_ib_force_sheet.py and tests/validation/test_flow_duct.py.
"""

import numpy as np
import pytest

from flow_lbm.geometry import duct
from flow_lbm.kernels.reference import ReferenceSolver
from flow_lbm.solver import FlowSolver

SHAPE = (6, 5, 7)
ROUNDOFF = 1e-14
LW, LM = 3.0 / 16.0, 1.9


def _run(s, steps, force):
    s.force[...] = force
    s.step(steps)
    return s.populations()


@pytest.mark.parametrize("tau_field", [False, True])
def test_fast_matches_reference_with_a_lambda_region(rng, tau_field):
    d = duct(6, 5, 0.3)
    shape = d.shape
    tf = 0.6 + 0.6 * rng.random(shape) if tau_field else None
    F = 1e-3 * rng.standard_normal((3,) + shape)
    s = FlowSolver(shape, 0.8, "trt", magic=LW, force_field=True, force_magic=LM, tau_field=tf,
                   boundary_links=d.links, periodic=d.periodic, body_force=(1e-4, 0, 0))
    s.set_force_magic_box(((1, 4), (2, 4), (1, 5)), margin=1)
    region = s.magic_region.astype(bool)
    assert region.any() and not region.all()
    s.force[...] = F
    s.initialize(1 + 0.01 * rng.standard_normal(shape), 0.02 * rng.standard_normal((3,) + shape))
    r = ReferenceSolver(shape, 0.8, "trt", magic=np.where(region, LM, LW), force=F, tau_field=tf,
                        boundary_links=d.links, periodic=d.periodic, body_force=(1e-4, 0, 0))
    r.f = s.populations()
    for _ in range(6):  # odd and even steps
        s.step()
        r.step()
        assert np.abs(s.populations() - r.f).max() < ROUNDOFF
    u = np.zeros((3,) + shape)
    s.step(1, velocity_out=u)  # the velocity-output kernels exist for the mode too
    assert np.isfinite(u).all()


def test_empty_and_full_regions_are_the_uniform_lambdas_bit_for_bit(rng):
    F = 1e-3 * rng.standard_normal((3,) + SHAPE)
    out = {}
    for name, magic, fm in (("wall", LW, None), ("mem", LM, None), ("empty", LW, LM), ("full", LW, LM)):
        s = FlowSolver(SHAPE, 0.9, "trt", magic=magic, force_field=True, force_magic=fm)
        if name == "full":
            s.set_force_magic_box(tuple((0, n) for n in SHAPE), margin=0)
            assert s.magic_region.all()
        out[name] = _run(s, 7, F)
    assert np.array_equal(out["empty"], out["wall"])
    assert np.array_equal(out["full"], out["mem"])
    assert not np.array_equal(out["wall"], out["mem"])


def test_region_box_margin_walls_and_reset():
    d = duct(12, 4, 0.5)  # walls around y, z = -0.5 and 11.5: link nodes at 0 and 11
    s = FlowSolver(d.shape, 1.0, "trt", force_field=True, force_magic=LM, boundary_links=d.links,
                   periodic=d.periodic)
    s.set_force_magic_box(((1, 2), (4, 6), (4, 6)), margin=3)
    reg = s.magic_region.astype(bool)
    # grown by 3 and clipped: x 0..4 of 4 nodes, y and z 1..8, minus two wall layers (0, 1)
    want = np.zeros(d.shape, bool)
    want[:, 2:9, 2:9] = True
    assert np.array_equal(reg, want)
    s.set_force_magic_box(((0, 1), (8, 9), (8, 9)), margin=0)
    want = np.zeros(d.shape, bool)
    want[0, 8, 8] = True
    assert np.array_equal(s.magic_region.astype(bool), want)


def test_bad_force_magic_refused():
    with pytest.raises(ValueError, match="force_magic"):
        FlowSolver(SHAPE, 0.8, "bgk", force_field=True, force_magic=1.9)
    with pytest.raises(ValueError, match="force_magic"):
        FlowSolver(SHAPE, 0.8, "trt", force_magic=1.9)
    with pytest.raises(ValueError, match="force_magic"):
        FlowSolver(SHAPE, 0.8, "trt", force_field=True, force_magic=0.0)
    with pytest.raises(ValueError, match="force_magic"):
        FlowSolver(SHAPE, 0.8, "trt", force_field=True).set_force_magic_box(((0, 1),) * 3)
