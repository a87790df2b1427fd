"""The fused velocity output of the bulk kernels (``FlowSolver.step(n, velocity_out=...)``).

For the generated variants (collision x force mode x tau mode x dtype, even and odd steps;
four in the default suite, all 24 with ``-m slow``):
the array written during the step equals ``FlowSolver.velocity()`` taken just before the
step (to round-off; the kernel computes the same sums in another order), is zero at solid
nodes, and the populations after the step are bitwise those of a step without the output.
"""

import numpy as np
import pytest

from flow_lbm.geometry import box_sdf, links_from_sdf, union_sdf
from flow_lbm.solver import FlowSolver

SHAPE = (12, 6, 12)
TOL = {"f64": 1e-15, "f32": 2e-7}  # |u| ~ 0.02: a few ulps of the velocity


def _solver(rng, collision, force, tau_mode, dtype):
    sdf = union_sdf(box_sdf((-np.inf, 1.3, 3.2), (np.inf, 4.1, 8.6)),
                    box_sdf((2.6, 1.3, -np.inf), (8.3, 4.1, np.inf)))
    solid, links = links_from_sdf(sdf, SHAPE, (True, True, True))
    kw = {"boundary_links": links, "solid": solid,
          "dtype": np.float64 if dtype == "f64" else np.float32}
    if force == "uniform":
        kw["body_force"] = (1e-3, -2e-3, 5e-4)
    tau_field = 0.6 + 0.6 * rng.random(SHAPE) if tau_mode == "field" else None
    s = FlowSolver(SHAPE, 0.8, collision, force_field=force == "field", tau_field=tau_field, **kw)
    if force == "field":
        s.force[...] = 1e-3 * rng.standard_normal((3,) + SHAPE)
    s.initialize(1 + 0.01 * rng.standard_normal(SHAPE), 0.02 * rng.standard_normal((3,) + SHAPE))
    return s, solid


#: Each collision, force mode, tau mode and dtype at least once (the kernels each cost
#: seconds to compile on a cold cache); the whole product is the slow test below.
DEFAULT = [("bgk", "none", "scalar", "f64"), ("trt", "field", "scalar", "f64"),
           ("trt", "field", "field", "f64"), ("bgk", "uniform", "field", "f32")]
ALL = [(c, f, t, d) for c in ("bgk", "trt") for f in ("none", "uniform", "field")
       for t in ("scalar", "field") for d in ("f64", "f32")]


@pytest.mark.parametrize("collision, force, tau_mode, dtype",
                         DEFAULT + [pytest.param(*v, marks=pytest.mark.slow)
                                    for v in ALL if v not in DEFAULT])
def test_velocity_output_is_the_velocity_before_the_step(rng, collision, force, tau_mode, dtype):
    a, solid = _solver(rng, collision, force, tau_mode, dtype)
    b, _ = _solver(np.random.default_rng(20261213), collision, force, tau_mode, dtype)
    b._buf[...] = a._buf
    if force == "field":
        b.force[...] = a.force
    if tau_mode == "field":
        b.set_tau(a._tau_field)
    out = np.full((3,) + SHAPE, np.nan)
    for parity in ("even", "odd"):
        before = a.velocity()
        a.step(1, velocity_out=out)
        b.step(1)
        assert np.all(np.isfinite(out)), parity
        scale = np.abs(before).max()
        assert scale > 1e-3
        assert np.abs(out - before).max() <= TOL[dtype] * 10 * scale, parity
        assert np.all(out[:, solid] == 0.0), parity
        np.testing.assert_array_equal(a._buf, b._buf, err_msg=parity)


def test_velocity_output_over_several_steps_is_the_last_ones(rng):
    a, _ = _solver(rng, "trt", "field", "scalar", "f64")
    a.step(3)  # start from an odd step
    c, _ = _solver(np.random.default_rng(1), "trt", "field", "scalar", "f64")
    c._buf[...] = a._buf
    c.force[...] = a.force
    c.time_step = a.time_step
    c.step(1)
    want = c.velocity()
    c.step(1)
    out = np.zeros((3,) + SHAPE)
    a.step(2, velocity_out=out)
    assert np.abs(out - want).max() <= 1e-14 * np.abs(want).max()
    np.testing.assert_array_equal(a._buf, c._buf)


def test_velocity_output_refuses_a_wrong_array(rng):
    s, _ = _solver(rng, "bgk", "none", "scalar", "f64")
    with pytest.raises(ValueError, match=r"velocity_out: .*shape \(3, 12, 6, 12\), got \(3, 12, 6, 11\)"):
        s.step(1, velocity_out=np.zeros((3, 12, 6, 11)))
    with pytest.raises(ValueError, match="velocity_out: .*float64"):
        s.step(1, velocity_out=np.zeros((3,) + SHAPE, np.float32))
    with pytest.raises(ValueError, match="velocity_out"):
        s.step(1, velocity_out=np.zeros((3,) + SHAPE)[:, ::-1])
    assert s.time_step == 0
