"""Fast AA kernels against the numpy two-buffer reference step, and solver-level invariants."""

import numpy as np
import pytest

from runtime.errors import InstabilityError
from flow_lbm.boundaries import Inlet, Outlet
from flow_lbm.geometry import box_sdf, duct, links_from_sdf, planes_sdf, union_sdf
from flow_lbm.kernels.reference import ReferenceSolver
from flow_lbm.solver import FlowSolver

SHAPE = (6, 5, 7)
ROUNDOFF = 1e-14  # populations are O(0.05); agreement to a few ulps


def _pair(rng, shape, tau=0.8, collision="bgk", force_field=None, tau_field=None, nsteps=5, mask=None,
          parallel=False, **kw):
    s = FlowSolver(shape, tau, collision, force_field=force_field is not None, tau_field=tau_field, **kw)
    if parallel:  # exercise the threaded bulk and the parallel fills on a small lattice
        s.SMALL = 0
        s.PARALLEL_FILL = 0
    if force_field is not None:
        s.force[...] = force_field
    s.initialize(1 + 0.01 * rng.standard_normal(shape), 0.02 * rng.standard_normal((3,) + shape))
    r = ReferenceSolver(shape, tau, collision, force=force_field, tau_field=tau_field, **kw)
    r.f = s.populations()
    mask = np.ones(shape, bool) if mask is None else mask
    worst = 0.0
    for _ in range(nsteps):  # odd and even steps both checked
        s.step()
        r.step()
        worst = max(worst, np.abs(s.populations() - r.f)[:, mask].max())
    return s, r, worst


@pytest.mark.parametrize("collision", ["bgk", "trt"])
@pytest.mark.parametrize("force", ["none", "uniform", "field"])
def test_fast_matches_reference_periodic(rng, collision, force):
    kw = {}
    F = None
    if force == "uniform":
        kw["body_force"] = (1e-3, -2e-3, 5e-4)
    elif force == "field":
        F = 1e-3 * rng.standard_normal((3,) + SHAPE)
    _, _, err = _pair(rng, SHAPE, collision=collision, force_field=F, **kw)
    assert err < ROUNDOFF


# BGK with a tau field: also the sparse-vs-dense and velocity-output tests; its own compile
# here is slow-only
@pytest.mark.parametrize("collision", [pytest.param("bgk", marks=pytest.mark.slow), "trt"])
def test_fast_matches_reference_tau_field(rng, collision):
    tau = 0.6 + 0.6 * rng.random(SHAPE)
    _, _, err = _pair(rng, SHAPE, collision=collision, tau_field=tau, body_force=(1e-3, 0, 0))
    assert err < ROUNDOFF


@pytest.mark.parametrize("offset", [0.25, 0.5, 0.8])
def test_fast_matches_reference_duct_walls(rng, offset):
    d = duct(6, 5, offset)
    _, _, err = _pair(rng, d.shape, 0.7, "trt", boundary_links=d.links, periodic=d.periodic,
                      body_force=(1e-4, 0, 0), nsteps=6)
    assert err < ROUNDOFF


def test_fast_matches_reference_solid_mask(rng):
    """A cross of two bars (solid nodes inside the domain, corner links, periodic)."""
    shape = (12, 6, 12)
    sdf = union_sdf(box_sdf((-np.inf, 1.3, 3.2), (np.inf, 4.1, 8.6)), box_sdf((2.6, 1.3, -np.inf), (8.3, 4.1, np.inf)))
    solid, links = links_from_sdf(sdf, shape, (True, True, True))
    assert solid.any() and len(links)
    _, _, err = _pair(rng, shape, 0.7, "bgk", boundary_links=links, solid=solid, body_force=(1e-4, 0, 2e-4),
                      mask=~solid, nsteps=6)
    assert err < ROUNDOFF


@pytest.mark.parametrize("parallel,outlet_density", [(False, 1.0), (True, 1.0), (False, None)])
def test_fast_matches_reference_inlet_outlet(rng, parallel, outlet_density):
    d = duct(6, 8, 0.25, periodic_x=False)
    prof = d.profile(1e-3, 0.1)
    vel = np.stack([prof, 0 * prof, 0 * prof])
    mask = np.zeros(d.shape, bool)
    mask[1:-1] = True  # the inlet/outlet nodes themselves hold no meaningful pre-collision state
    _, _, err = _pair(rng, d.shape, 0.7, "trt", boundary_links=d.links, periodic=d.periodic,
                      inlets=[Inlet(0, "low", vel)], outlets=[Outlet(0, "high", outlet_density)], mask=mask,
                      nsteps=8, parallel=parallel)
    assert err < ROUNDOFF


def test_fast_matches_reference_inlet_periodic_z(rng):
    """Plane channel (walls in y at offsets 0.3), inlet/outlet in x, periodic z: the fills write
    at z = 0 / nz - 1, whose ghost images the even kernel had already filled (touch-up path)."""
    shape = (8, 6, 5)
    solid, links = links_from_sdf(planes_sdf([(1, -0.3, 1), (1, 5.3, -1)]), shape, (False, False, True))
    mask = np.zeros(shape, bool)
    mask[1:-1] = True
    vel = np.zeros((3, 6, 5))
    vel[0] = 0.01
    vel[1] = 0.002 * rng.standard_normal((6, 5))
    _, _, err = _pair(rng, shape, 0.7, "bgk", boundary_links=links, periodic=(False, False, True),
                      inlets=[Inlet(0, "low", vel)], outlets=[Outlet(0, "high", 1.0)], mask=mask, nsteps=8)
    assert err < ROUNDOFF


def test_float32_close_to_float64(rng):
    d = duct(8, 4, 0.25)
    out = []
    for dt in (np.float64, np.float32):
        s = FlowSolver(d.shape, 0.8, "trt", dtype=dt, boundary_links=d.links, periodic=d.periodic,
                       force_field=True)  # the same kernel variant as the float32 mass test: one compile
        s.force[0] = 1e-5
        s.step(60)
        out.append(s.velocity()[0])
    rel = np.abs(out[0] - out[1]).max() / np.abs(out[0]).max()
    assert rel < 1e-3


def test_mass_conserved_periodic(rng):
    shape = (8, 8, 8)
    for dt, tol in ((np.float64, 1e-13), (np.float32, 1e-5)):
        s = FlowSolver(shape, 0.7, "trt", dtype=dt, force_field=True)
        s.force[...] = 1e-4 * rng.standard_normal((3,) + shape)
        s.initialize(1 + 0.01 * rng.standard_normal(shape), 0.03 * rng.standard_normal((3,) + shape))
        m0 = s.mass()
        s.step(101)
        assert abs(s.mass() - m0) / m0 < tol


def test_mass_conserved_halfway_walls():
    d = duct(6, 4, 0.5)
    s = FlowSolver(d.shape, 0.8, "bgk", boundary_links=d.links.halfway(), periodic=d.periodic, body_force=(1e-4, 0, 0))
    m0 = s.mass()
    s.step(101)
    assert abs(s.mass() - m0) / m0 < 1e-13


@pytest.mark.parametrize("collision", ["bgk", "trt"])
def test_uniform_force_accelerates_as_Ft_over_rho(collision):
    F = np.array([1e-5, 2e-5, -3e-5])
    s = FlowSolver((4, 4, 4), 0.9, collision, body_force=F)
    for n in (1, 2, 7):
        s.step(n if n == 1 else n - s.time_step)
        u = s.velocity()
        expect = F * s.time_step / 1.0
        assert np.allclose(u, expect[:, None, None, None], rtol=1e-11, atol=0)
        assert np.allclose(s.density(), 1.0, atol=1e-14)


def test_restart_bitwise(rng):
    d = duct(6, 5, 0.3)
    kw = dict(boundary_links=d.links, periodic=d.periodic, body_force=(1e-4, 0, 0), force_field=True)
    a = FlowSolver(d.shape, 0.8, "trt", **kw)
    a.force[...] = 1e-5 * rng.standard_normal((3,) + d.shape)
    a.step(7)
    state = a.state_arrays()
    a.step(6)
    b = FlowSolver(d.shape, 0.8, "trt", **kw)
    b.load_state(state)
    b.step(6)
    assert b.time_step == a.time_step == 13
    assert np.array_equal(a.state_arrays()["populations"], b.state_arrays()["populations"])
    assert np.array_equal(a.velocity(), b.velocity())


def test_set_tau_switches_to_field():
    s = FlowSolver((4, 4, 4), 0.8, "bgk")
    ref = FlowSolver((4, 4, 4), 0.8, "bgk", tau_field=np.full((4, 4, 4), 0.8))
    s.set_tau(np.full((4, 4, 4), 0.8))
    with pytest.raises(ValueError, match="tau_field"):
        s.set_tau(np.full((4, 4, 4), 0.5))
    assert "tau_field" in s.state_arrays()
    for x in (s, ref):
        x.initialize(1.0, np.stack([0.01 * np.sin(np.arange(4) * 1.0)[None, :, None] * np.ones((4, 4, 4))] * 3))
        x.step(4)
    assert np.array_equal(s.populations(), ref.populations())


def test_check_finite_names_node_and_step():
    s = FlowSolver((4, 5, 6), 0.8, "bgk")
    s.step(3)
    s.check_finite()
    s.planes[4][2, 3, 4] = np.nan  # slot 4 at padded (2,3,4): at odd t that is f_3(x) of x = (1,2,3) + c_3 = (1, 3, 3)
    with pytest.raises(InstabilityError, match=r"step 3, node \(1, 3, 3\)") as exc:
        s.check_finite()
    assert exc.value.step == 3


def test_open_face_refused():
    d = duct(6, 5, 0.5, periodic_x=False)
    with pytest.raises(ValueError, match="open boundary"):
        FlowSolver(d.shape, 0.8, "bgk", boundary_links=d.links, periodic=d.periodic)


def test_bad_arguments():
    with pytest.raises(ValueError, match="tau"):
        FlowSolver((4, 4, 4), 0.5)
    with pytest.raises(ValueError, match="unknown model"):
        FlowSolver((4, 4, 4), 0.8, "mrt")


def test_solid_interior_never_reaches_the_fluid(rng):
    """The bulk kernel runs branch-free over solid nodes too; whatever they hold (here NaN)
    must never enter a fluid node: fluid populations are bitwise those of a clean run."""
    shape = (12, 6, 12)
    sdf = union_sdf(box_sdf((-np.inf, 1.3, 3.2), (np.inf, 4.1, 8.6)), box_sdf((2.6, 1.3, -np.inf), (8.3, 4.1, np.inf)))
    solid, links = links_from_sdf(sdf, shape, (True, True, True))
    u0 = 0.02 * rng.standard_normal((3,) + shape)
    runs = []
    for poison in (False, True):
        s = FlowSolver(shape, 0.7, "trt", boundary_links=links, solid=solid, body_force=(1e-4, 0, 2e-4))
        s.initialize(1.0, u0)
        if poison:
            for p in s.planes:
                p[1:-1, 1:-1, 1:-1][solid] = np.nan
        s.step(9)
        runs.append(s.populations()[:, ~solid])
    assert np.isfinite(runs[1]).all()
    assert np.array_equal(runs[0], runs[1])


def test_links_exact_offsets():
    """Planar walls: every link's q is the exact fraction, axis-aligned and diagonal, corners included."""
    from flow_lbm.geometry import links_from_planes
    from flow_lbm.lattice import D3Q19

    shape = (3, 5, 4)
    planes = [(1, -0.3, 1), (1, 4.6, -1), (2, -0.7, 1), (2, 3.2, -1)]
    solid, links = links_from_planes(planes, shape, (True, False, False))
    assert not solid.any()
    c = D3Q19.c[links.dirs]
    x = links.nodes.astype(float)
    expect = np.full(len(links), np.inf)
    for axis, pos, _ in planes:
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (pos - x[:, axis]) / c[:, axis]
        ok = (c[:, axis] != 0) & (t > 0) & (t <= 1)
        expect[ok] = np.minimum(expect[ok], t[ok])
    assert np.allclose(links.q, expect, atol=1e-12)
    # every link leaving through y or z is there: 5 per face node and direction set
    n_y = sum(1 for i in range(19) if D3Q19.c[i, 1] == -1)
    assert (links.dirs[links.nodes[:, 1] == 0] >= 0).sum() >= n_y * 3 * 4
