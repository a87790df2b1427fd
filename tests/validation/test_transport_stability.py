"""Where BGK fails and the hybrid-regularised collision works: axis-aligned flow beyond the
positivity limit of the linear D3Q7 equilibrium (|u_a| > c_s^2 = 1/4, where w (1 - u_a/c_s^2) < 0),
at tau near 1/2. Figures and the full map: docs/validation/transport_stability.md.

The solver's ``set_velocity`` rejects |u| > 1/4 (the guard stays; it is what keeps BGK stable),
so these tests write the velocity array directly on purpose.
"""

import numpy as np
import pytest

from runtime.errors import InstabilityError
from transport_lbm.solver import TransportSolver
from transport_lbm.stability import spectral_radius


def _noise(collision, beta, d, u, steps=2000, shape=(32, 8, 8)):
    """max |c - 1| after ``steps`` from 1 % white noise in a uniform flow (inf if it blew up)."""
    s = TransportSolver(shape, d, collision=collision, beta=beta, check_interval=100)
    s.u[...] = np.asarray(u, dtype=float)[:, None, None, None]  # bypasses the |u| <= 1/4 guard
    rng = np.random.default_rng(2)
    s.set_concentration(1 + 0.01 * rng.standard_normal(shape))
    try:
        s.step(steps)
    except InstabilityError:
        return np.inf
    return float(np.abs(s.concentration() - 1).max())


@pytest.mark.parametrize("u", [0.3, 0.35])
def test_bgk_fails_where_hybrid_low_beta_works(u):
    """u = (0.3 or 0.35, 0, 0), D = 1e-5 (tau = 0.50004): BGK blows up (measured > 1e200 or NaN),
    hybrid beta = 0.3 damps the noise to ~1e-3 (measured 1.1e-3); beta = 0.95 blows up too."""
    d = 1e-5
    assert _noise("bgk", 1.0, d, [u, 0, 0]) > 1.0
    assert _noise("hybrid", 0.95, d, [u, 0, 0]) > 1.0
    assert _noise("hybrid", 0.3, d, [u, 0, 0]) < 5e-3


def test_linear_analysis_agrees():
    """Von Neumann spectral radius at u = (0.3, 0, 0): BGK unstable for tau <= 0.54 (rho 1.18 at
    D = 1e-2, 1.30 at 1e-5) but stable at D = 0.1; hybrid beta = 0.3 stable at every D; within the
    guard (u = (0.2, 0.2, 0)) BGK is neutral (rho = 1) and beta = 0.95 unstable."""
    tol = 1e-9
    u = [0.3, 0, 0]
    assert spectral_radius("bgk", 4 * 0.1 + 0.5, u, nk=7) <= 1 + tol
    for d in (1e-2, 1e-5):
        assert spectral_radius("bgk", 4 * d + 0.5, u, nk=7) > 1.1
        assert spectral_radius("hybrid", 4 * d + 0.5, u, beta=0.3, nk=7) <= 1 + tol
    assert spectral_radius("bgk", 4 * 1e-5 + 0.5, [0.2, 0.2, 0], nk=7) <= 1 + tol
    assert spectral_radius("hybrid", 4 * 1e-5 + 0.5, [0.2, 0.2, 0], beta=0.95, nk=7) > 1.01
