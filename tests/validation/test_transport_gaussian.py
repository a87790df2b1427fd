"""Advection-diffusion of a Gaussian pulse in a periodic box against the analytic solution, and
the stability of BGK and the hybrid-regularised collision near tau = 1/2.

Recorded figures: docs/validation/transport_gaussian.md.
"""

import numpy as np
import pytest

from runtime.errors import InstabilityError
from transport_lbm.analytic import gaussian_pulse
from transport_lbm.solver import TransportSolver
from transport_lbm.stability import spectral_radius


def _pulse_error(collision, n, beta=0.95):
    """Diffusive scaling from a 12^3 base case: dx ~ 1/n, dt ~ dx^2, u ~ dx, tau fixed (0.7)."""
    r = n / 12
    d = 0.05
    u = np.array([0.04, 0.02, 0.01]) * 0.75 / r
    t0, steps = 5.6 * r * r, int(22.5 * r * r)
    centre = np.full(3, n / 2)
    s = TransportSolver((n, n, n), d, collision=collision, beta=beta)
    s.set_velocity(u)
    s.set_concentration(gaussian_pulse((n,) * 3, centre, u, d, t0, 0.0), with_gradient=True)
    s.step(steps)
    ref = gaussian_pulse((n,) * 3, centre, u, d, t0, steps)
    return np.linalg.norm(s.concentration() - ref) / np.linalg.norm(ref)


@pytest.mark.parametrize("collision", ["bgk", "hybrid"])
def test_second_order_convergence(collision):
    """Observed order between 12^3, 24^3, 48^3 above 1.85; 48^3 error below 1 %."""
    errs = np.array([_pulse_error(collision, n) for n in (12, 24, 48)])
    order = np.log2(errs[:-1] / errs[1:])
    print(collision, errs, order)
    assert np.all(order > 1.85), (errs, order)
    assert errs[-1] < 1e-2


def test_linear_stability_limits():
    """Von Neumann spectral radius (uniform u): BGK is neutrally stable (rho = 1) down to
    tau = 1/2 + 4e-7; the hybrid scheme with the default beta = 0.95 is unstable below
    tau ~ 0.507 at |u| = 0.1 and 0.57 at 0.2; beta <= 0.6 is stable at every tau tested."""
    tol = 1e-9
    for u in ([0.1, 0, 0], [0.2, 0, 0]):
        for d in (1e-2, 1e-4, 1e-7):
            assert spectral_radius("bgk", 4 * d + 0.5, u, nk=7) <= 1 + tol
            assert spectral_radius("hybrid", 4 * d + 0.5, u, beta=0.5, nk=7) <= 1 + tol
    assert spectral_radius("hybrid", 4 * 3e-3 + 0.5, [0.1, 0, 0], beta=0.95, nk=7) <= 1 + tol
    assert spectral_radius("hybrid", 4 * 1e-4 + 0.5, [0.1, 0, 0], beta=0.95, nk=7) > 1 + 1e-3
    assert spectral_radius("hybrid", 4 * 1e-2 + 0.5, [0.2, 0, 0], beta=0.95, nk=7) > 1 + 1e-4


def _noise_after(collision, beta, d, steps=2000, n=16):
    rng = np.random.default_rng(7)
    s = TransportSolver((n, n, n), d, collision=collision, beta=beta, check_interval=500)
    x = np.arange(n)
    u = np.zeros((3, n, n, n))
    u[0] = 0.15 * np.sin(2 * np.pi * x / n)[None, None, :]
    u[1] = 0.1 * np.cos(2 * np.pi * x / n)[:, None, None]
    s.set_velocity(u)
    s.set_concentration(1 + 0.01 * rng.standard_normal((n, n, n)))
    try:
        s.step(steps)
    except InstabilityError:
        return np.inf
    return float(np.abs(s.concentration() - 1).max())


def test_near_half_tau_in_shear_flow():
    """tau = 1/2 + 4e-5 (D = 1e-5) in a steady cellular shear flow, 1 % white noise at t = 0:
    hybrid (beta = 0.5) damps the noise below 1e-3 (the grid-scale modes are relaxed by the
    finite-difference moment), BGK keeps it (> 5e-3, undamped odd-even modes at omega ~ 2),
    hybrid with beta = 0.95 blows up (InstabilityError or growth)."""
    assert _noise_after("hybrid", 0.5, 1e-5) < 1e-3
    assert _noise_after("bgk", 1.0, 1e-5) > 5e-3
    assert _noise_after("hybrid", 0.95, 1e-5) > 1.0
