"""Transport walls (halfway bounce-back at solid nodes, transport_lbm.walls) against known
advection-diffusion solutions in a duct. Figures: docs/transport_walls.md.

Walls: solid node layers, the wall halfway between the last fluid node and the first solid
one, so a duct of ``W`` fluid nodes across has width ``W`` and fluid node ``y`` sits at
``y + 1/2`` from the wall. Both collision schemes.
"""

import numpy as np
import pytest

from transport_lbm.solver import TransportSolver
from transport_lbm.walls import duct_solid

FACES = {"x-": "periodic", "x+": "periodic", "y-": "zero_flux", "y+": "zero_flux",
         "z-": "zero_flux", "z+": "zero_flux"}
D = 1 / 12  # tau = 5/6


def _cosine_mode_error(width, collision, fourier=0.05):
    """Square duct (walls on y and z), ``c0 = cos(pi (y + 1/2)/W) cos(pi (z + 1/2)/W)``: the
    slowest zero-flux mode, ``c = c0 exp(-2 D (pi/W)^2 t)``; max error at ``D t / W^2 =
    fourier``."""
    shape = (2, width + 2, width + 2)
    solid = duct_solid(shape, 1)
    s = TransportSolver(shape, D, collision=collision, boundaries=FACES, solid=solid)
    y = np.arange(width + 2) - 1.0
    cy = np.cos(np.pi * (y + 0.5) / width)
    c0 = cy[None, :, None] * cy[None, None, :] * np.ones(shape)
    c0[solid] = 0.0
    s.set_concentration(c0)
    steps = int(round(fourier * width**2 / D))
    s.step(steps)
    exact = c0 * np.exp(-2 * D * (np.pi / width) ** 2 * steps)
    assert s.solute_in_solid_max() == 0.0
    return float(np.abs(s.concentration() - exact)[~solid].max())


@pytest.mark.parametrize("collision, tol32", [("bgk", 5e-4), ("hybrid", 4e-4)])
def test_duct_cosine_mode_decays_at_second_order(collision, tol32):
    """Measured max errors at W = 8, 16, 32: bgk 6.18e-3, 1.57e-3, 3.97e-4; hybrid 4.77e-3,
    1.23e-3, 3.14e-4 (orders 1.97-1.99 and 1.95-1.97). A wall a node off (at the last fluid
    node, not halfway) would change the decay rate by O(1/W): first order."""
    errs = [_cosine_mode_error(w, collision) for w in (8, 16, 32)]
    print(collision, errs)
    assert errs[2] < tol32
    assert np.log2(errs[1] / errs[2]) > 1.9 and np.log2(errs[0] / errs[1]) > 1.8


def _step_error(width, collision, fourier=0.02):
    """Diffusion across a duct from a step, ``c0 = 1`` in the first half of the width and 0 in
    the other, zero-flux walls: ``c = 1/2 + sum_n 2 sin(n pi/2)/(n pi) cos(n pi (y + 1/2)/W)
    exp(-D (n pi/W)^2 t)`` (1999 terms), max error at ``D t / W^2 = fourier``."""
    shape = (2, width + 2, 4)
    solid = np.zeros(shape, dtype=bool)
    solid[:, 0] = solid[:, -1] = True
    faces = dict(FACES, **{"z-": "periodic", "z+": "periodic"})
    s = TransportSolver(shape, D, collision=collision, boundaries=faces, solid=solid)
    y = np.arange(width + 2) - 1.0
    c0 = np.where(y + 0.5 < width / 2, 1.0, 0.0)[None, :, None] * np.ones(shape)
    c0[solid] = 0.0
    s.set_concentration(c0)
    m0 = s.total_solute()
    steps = int(round(fourier * width**2 / D))
    s.step(steps)
    yc = y[1:-1] + 0.5
    n = np.arange(1, 2000)[:, None]
    exact = 0.5 + (2 / (n * np.pi) * np.sin(n * np.pi / 2) * np.cos(n * np.pi * yc / width)
                   * np.exp(-D * (n * np.pi / width) ** 2 * steps)).sum(axis=0)
    assert abs(s.total_solute() / m0 - 1) < 1e-13
    return float(np.abs(s.concentration()[0, 1:-1, 0] - exact).max())


@pytest.mark.parametrize("collision, tol64", [("bgk", 1e-4), ("hybrid", 2e-5)])
def test_step_across_a_duct_matches_the_series(collision, tol64):
    """Measured max errors at W = 16, 32, 64: bgk 1.15e-3, 2.87e-4, 7.17e-5 (order 2.00);
    hybrid 1.86e-4, 4.88e-5, 1.23e-5 (order 1.93, 1.98)."""
    errs = [_step_error(w, collision) for w in (16, 32, 64)]
    print(collision, errs)
    assert errs[2] < tol64
    assert np.log2(errs[1] / errs[2]) > 1.9


@pytest.mark.parametrize("collision", ["bgk", "hybrid"])
def test_gaussian_pulse_in_a_plug_flow_stays_one_dimensional(collision):
    """Square duct of 8 x 8 fluid nodes, uniform plug flow U = 0.05 along x (periodic, 128
    nodes), D = 0.05, a Gaussian in x (sigma_0 = 4) uniform across, 400 steps: the solution is
    the 1D Gaussian ``sigma_0/sigma exp(-(x - x_0 - U t)^2 / (2 sigma^2))``, ``sigma^2 =
    sigma_0^2 + 2 D t``, uniform across. Measured: bgk bitwise equal to the same pulse in a
    wall-free periodic box (spread across 0), peak-relative error 1.68e-3; hybrid 3.49e-3,
    spread across 1.4e-5 and 6.9e-5 from the wall-free run (its nodes next to a wall collide
    without the finite-difference part, transport_lbm.walls)."""
    nx, width, u, d, s0, steps, x0 = 128, 8, 0.05, 0.05, 4.0, 400, 40.0
    x = np.arange(nx, dtype=float)
    pulse = np.exp(-(x - x0) ** 2 / (2 * s0**2))
    shape = (nx, width + 2, width + 2)
    solid = duct_solid(shape, 1)
    duct = TransportSolver(shape, d, collision=collision, boundaries=FACES, solid=solid)
    vel = np.zeros((3,) + shape)
    vel[0][~solid] = u
    duct.set_velocity(vel)
    c0 = pulse[:, None, None] * np.ones(shape)
    c0[solid] = 0.0
    duct.set_concentration(c0)
    free = TransportSolver((nx, width, width), d, collision=collision)
    free.set_velocity([u, 0.0, 0.0])
    free.set_concentration(pulse[:, None, None] * np.ones((nx, width, width)))
    duct.step(steps)
    free.step(steps)
    c = duct.concentration()[:, 1:-1, 1:-1]
    sig2 = s0**2 + 2 * d * steps
    exact = s0 / np.sqrt(sig2) * np.exp(-(x - x0 - u * steps) ** 2 / (2 * sig2))
    err = np.abs(c - exact[:, None, None]).max() / exact.max()
    spread = (c.max(axis=(1, 2)) - c.min(axis=(1, 2))).max()
    off = np.abs(c - free.concentration()).max()
    print(collision, err, spread, off)
    assert duct.solute_in_solid_max() == 0.0
    assert abs(duct.total_solute() / c0.sum() - 1) < 1e-13
    if collision == "bgk":
        assert spread == 0.0 and off == 0.0 and err < 2.5e-3
    else:
        assert spread < 3e-5 and off < 1.2e-4 and err < 4.5e-3
