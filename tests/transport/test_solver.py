"""TransportSolver: boundaries, conservation, restart, errors, precision."""

import numpy as np
import pytest

from runtime.errors import CaseError, InstabilityError
from transport_lbm.meshes import octasphere
from transport_lbm.solver import TransportSolver, tau_from_diffusivity

ZERO_FLUX = {f: "zero_flux" for f in ("x-", "x+", "y-", "y+", "z-", "z+")}


def test_tau_relation():
    assert tau_from_diffusivity(0.25) == 1.5
    assert tau_from_diffusivity(1 / 80) == pytest.approx(0.55)


@pytest.mark.parametrize("collision", ["bgk", "hybrid"])
def test_periodic_and_zero_flux_conserve(collision, rng):
    s = TransportSolver((10, 8, 6), 0.03, collision=collision, boundaries=ZERO_FLUX)
    s.set_velocity(0.02 * rng.standard_normal((3, 10, 8, 6)))
    s.set_concentration(rng.random((10, 8, 6)))
    m0 = s.total_solute()
    s.step(200)
    assert abs(s.total_solute() / m0 - 1) < 1e-13
    s = TransportSolver((10, 8, 6), 0.03, collision=collision)
    s.set_velocity([0.03, -0.01, 0.02])
    s.set_concentration(rng.random((10, 8, 6)))
    m0 = s.total_solute()
    s.step(200)
    assert abs(s.total_solute() / m0 - 1) < 1e-13


@pytest.mark.parametrize("collision", ["bgk", "hybrid"])
def test_fixed_faces_give_linear_steady_profile(collision):
    """Dirichlet c = 1 and 0 at half-way walls x = -1/2 and x = nx - 1/2: c = 1 - (x + 1/2)/nx."""
    nx = 12
    s = TransportSolver((nx, 4, 4), 0.2, collision=collision,
                        boundaries={"x-": ("fixed", 1.0), "x+": ("fixed", 0.0)})
    s.set_concentration(0.5)
    s.step(4000)
    c = s.concentration()[:, 1, 1]
    np.testing.assert_allclose(c, 1 - (np.arange(nx) + 0.5) / nx, atol=1e-8)


def test_inflow_outflow_carries_inlet_value():
    """Inlet c = 1 at x-, zero-gradient outlet at x+, uniform flow: steady state c = 1."""
    s = TransportSolver((20, 4, 4), 0.02, collision="hybrid",
                        boundaries={"x-": ("inflow", 1.0), "x+": "outflow"})
    s.set_velocity([0.1, 0, 0])
    s.set_concentration(0.0)
    s.step(3000)
    np.testing.assert_allclose(s.concentration(), 1.0, atol=2e-3)


@pytest.mark.parametrize("collision", ["bgk", "hybrid"])
def test_restart_is_bitwise(collision):
    n = 16
    p, t = octasphere(3, 4.5, (7.6, 8.1, 7.9))
    def make():
        s = TransportSolver((n, n, n), 0.02, 0.05, collision=collision, boundaries=ZERO_FLUX)
        s.set_velocity([0.01, 0.0, 0.0])
        s.set_membrane(p, t, 0.01)
        return s
    a = make()
    a.set_concentration(np.where(a.flags, 1.0, 0.0))
    a.step(30)
    state = a.state_arrays()
    a.step(30)
    b = make()
    b.load_state(state)
    b.step(30)
    np.testing.assert_array_equal(a.concentration(), b.concentration())
    assert a.step_count == b.step_count == 60


def test_nan_raises_instability_with_step_and_node():
    s = TransportSolver((6, 6, 6), 0.05, check_interval=5)
    c = np.ones((6, 6, 6))
    s.set_concentration(c)
    s._src[3][3, 4, 2] = np.nan
    with pytest.raises(InstabilityError, match=r"transport concentration at step 5, lattice "
                       r"node \(\d, \d, \d\) \(non-finite population g_\d = nan\)"):
        s.step(7)


def test_float32_runs_and_matches_float64(rng):
    c0 = rng.random((12, 10, 8))
    out = []
    for dt in (np.float64, np.float32):
        s = TransportSolver((12, 10, 8), 0.05, collision="hybrid", dtype=dt)
        s.set_velocity([0.02, 0.01, 0.0])
        s.set_concentration(c0)
        s.step(50)
        out.append(s.concentration())
    assert s._src[0].dtype == np.float32
    np.testing.assert_allclose(out[1], out[0], atol=2e-5)


def test_bad_input_names_the_key():
    with pytest.raises(CaseError, match="collision"):
        TransportSolver((4, 4, 4), 0.1, collision="mrt")
    with pytest.raises(CaseError, match="boundaries.x-"):
        TransportSolver((4, 4, 4), 0.1, boundaries={"x-": "zero_flux"})
    with pytest.raises(CaseError, match="flow.velocity"):
        TransportSolver((4, 4, 4), 0.1).set_velocity(np.zeros((3, 4, 4, 5)))
    with pytest.raises(CaseError, match="diffusivity_inside"):
        TransportSolver((4, 4, 4), 0.1, -1.0)
    with pytest.raises(CaseError, match="permeability"):
        p, t = octasphere(2, 1.5, (2, 2, 2))
        TransportSolver((4, 4, 4), 0.1).set_membrane(p, t, -1.0)


def test_membrane_sets_inside_diffusivity_and_flux_sign():
    n = 16
    p, t = octasphere(3, 5.0, (7.5, 7.5, 7.5))
    s = TransportSolver((n, n, n), 0.02, 0.05, boundaries=ZERO_FLUX)
    s.set_membrane(p, t, 0.02)
    assert np.all(s.tau[s.flags] == tau_from_diffusivity(0.05))
    assert np.all(s.tau[~s.flags] == tau_from_diffusivity(0.02))
    s.set_concentration(np.where(s.flags, 0.0, 1.0))
    before = s.solute_inside()
    s.step(1)
    assert s.membrane_flux() > 0
    assert s.solute_inside() - before == pytest.approx(s.membrane_flux(), rel=1e-12)


def test_set_velocity_borrows_a_float64_field_and_checks_the_bound(rng):
    u = 0.02 * rng.standard_normal((3, 10, 8, 6))
    u.flags.writeable = False  # as a coupler input (a read-only shared-memory view)
    c0 = rng.random((10, 8, 6))
    s = TransportSolver((10, 8, 6), 0.03, boundaries=ZERO_FLUX, check_interval=3)
    s.set_concentration(c0)
    c = TransportSolver((10, 8, 6), 0.03, boundaries=ZERO_FLUX)
    c.set_concentration(c0)
    s.set_velocity(u, borrow=True)
    c.set_velocity(u)
    assert s.u is u and c.u is not u
    s.step(5)
    c.step(5)
    np.testing.assert_array_equal(s.concentration(), c.concentration())
    s.set_velocity([0.01, 0.0, 0.0])  # back to its own array
    assert s.u is not u and np.all(s.u[0] == 0.01)
    f32 = TransportSolver((10, 8, 6), 0.03, dtype=np.float32)
    f32.set_velocity(u, borrow=True)  # needs a conversion: copied
    assert f32.u is not u and f32.u.dtype == np.float32
    fast = np.full((3, 10, 8, 6), 0.3)
    with pytest.raises(CaseError, match=r"flow.velocity: max \|u_i\| = 0.3 > 1/4"):
        TransportSolver((10, 8, 6), 0.03).set_velocity(fast, borrow=True)
    # checked on calls 0, 3, 6, ... (check_interval = 3): call 2 passes, call 3 stops the run;
    # after the first call a bad velocity is a blow-up of the advecting flow, not bad input
    s.set_velocity(fast)
    with pytest.raises(InstabilityError, match=r"transport input flow.velocity at step 5, "
                       r"lattice node \(0, 0, 0\) \(u_x = 0.3, \|u_i\| <= 1/4"):
        s.set_velocity(fast)
    nan = u.copy()
    nan[1, 2, 3, 4] = np.nan
    with pytest.raises(CaseError, match="not finite"):
        TransportSolver((10, 8, 6), 0.03).set_velocity(nan)


def test_link_wall_velocity_is_the_triangle_mean_along_the_link(rng):
    from transport_lbm.membrane_bc import link_wall_velocity

    v = rng.standard_normal((20, 3))
    tris = rng.integers(0, 20, (30, 3))
    tri = rng.integers(0, 30, 50)
    axis = rng.integers(0, 3, 50)
    sign = rng.choice([-1, 1], 50).astype(np.int64)
    want = v[tris].mean(axis=1)[tri][np.arange(50), axis] * sign
    np.testing.assert_allclose(link_wall_velocity(v, tris, tri, axis, sign), want, rtol=1e-15,
                               atol=1e-16)
