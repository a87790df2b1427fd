"""Solute conservation with the membrane condition in a closed box (zero-flux walls), for both
membrane schemes. Figures: docs/validation/transport_conservation.md.

The link-flux scheme is conservative by construction and is held to the issue's goals (leak
< 1e-6 over 1e4 steps at P = 0, total drift < 1e-4 with P > 0). The gradient scheme
(Zhang & Misbah's reconstruction) is not conservative; its tests bound the measured
non-conservation (leak 5.1e-4, drift 3.8e-2) so that a regression shows, and record that it misses
the goals. The gradient scheme's two tests (1e4 steps each) are ``slow``: it is not the default.
"""

import numpy as np
import pytest

from transport_lbm.meshes import octasphere
from transport_lbm.solver import TransportSolver

ZERO_FLUX = {f: "zero_flux" for f in ("x-", "x+", "y-", "y+", "z-", "z+")}
N = 24
CENTRE = (N - 1) / 2


def _box(perm, collision, membrane):
    p, t = octasphere(4, 8.0, (CENTRE + 0.3, CENTRE - 0.2, CENTRE + 0.1))
    s = TransportSolver((N, N, N), 0.02, 0.05, collision=collision, boundaries=ZERO_FLUX,
                        membrane=membrane)
    s.set_membrane(p, t, perm)
    return s


def _leak(collision, membrane, steps=10_000):
    """P = 0, c = 1 + (x - x_c)/16 inside (a gradient along the membrane, so a scheme that
    rebuilds populations from gradients is exercised), 0 outside."""
    s = _box(0.0, collision, membrane)
    x = np.arange(N, dtype=float)[:, None, None] * np.ones((1, N, N))
    s.set_concentration(np.where(s.flags, 1.0 + (x - CENTRE) / 16.0, 0.0))
    inside0 = s.solute_inside()
    s.step(steps)
    return s, inside0, abs(s.solute_inside() / inside0 - 1)


@pytest.mark.parametrize("collision", ["hybrid", "bgk"])
def test_impermeable_link_flux_does_not_leak(collision):
    """Link flux, P = 0, 1e4 steps: inside solute changes by < 1e-6 relative (measured: round-off,
    4e-14; bounce-back moves nothing across) and the outside stays empty."""
    s, inside0, leak = _leak(collision, "link_flux")
    print("leak", leak)
    assert leak < 1e-6
    assert abs(s.total_solute() - s.solute_inside()) < 1e-9 * inside0


@pytest.mark.slow
def test_impermeable_gradient_scheme_leak_is_bounded():
    """Gradient scheme, P = 0, 1e4 steps: nothing reaches the outside (< 1e-9), but the inside
    solute is not conserved while it has gradients at the membrane (the rebuilt population carries
    the extrapolated midpoint gradient of the tangential/curvature terms): measured 5.05e-4
    relative (misses the issue's 1e-6 goal); bound 1e-3."""
    s, inside0, leak = _leak("hybrid", "gradient")
    print("leak", leak)
    assert leak < 1e-3
    assert abs(s.total_solute() - s.solute_inside()) < 1e-9 * inside0


def _drift(membrane, steps=10_000):
    s = _box(0.0, "hybrid", membrane)
    rng = np.random.default_rng(3)
    perm = 0.02 * rng.random(s.triangles.shape[0])
    s.set_membrane(s.positions, s.triangles, perm)
    s.set_concentration(np.where(s.flags, 1.0, 0.0))
    m0 = s.total_solute()
    inside0 = s.solute_inside()
    s.step(steps)
    return abs(s.total_solute() / m0 - 1), s.solute_inside() / inside0


def test_permeable_link_flux_conserves_total():
    """P random in [0, 0.02] per triangle, 1e4 steps: total solute drift < 1e-4 relative
    (measured ~2e-16), while most of the solute crosses the membrane."""
    drift, left = _drift("link_flux")
    print("drift", drift, "inside fraction left", left)
    assert drift < 1e-4
    assert left < 0.5


@pytest.mark.slow
def test_permeable_gradient_scheme_drift_is_bounded():
    """Same case, gradient scheme: drift measured 3.79e-2 (about 4.5 % of the solute that crossed:
    the two sides evaluate the flux at the same link midpoint from different extrapolated fields,
    an O(dx / a) mismatch); misses the 1e-4 goal; bound 0.06."""
    drift, left = _drift("gradient")
    print("drift", drift, "inside fraction left", left)
    assert drift < 0.06
    assert left < 0.5
