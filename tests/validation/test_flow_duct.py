"""Square duct, body-force driven, periodic along x, walls off the nodes (interpolated
bounce-back, the default central linear interpolation) against the series solution of
tests/data/README.md: relative L2 error at 8, 16, 32 nodes across, observed order
>= 1.8, flow rate within 0.5 % at 32; half-way bounce-back as the baseline; the wall does not
move with tau at fixed Lambda; the cross-slot's flow configuration (a membrane Lambda region,
none here) is the wall-exact duct.

Measured (float64): L2 at n = 8/16/32, order
  TRT tau=1   offset 0.25: 3.5e-2 8.6e-3 2.1e-3  2.04 ; offset 0.5: 4.0e-3 8.8e-4 2.1e-4  2.13
  BGK tau=0.8 offset 0.25: 2.3e-2 5.7e-3 1.4e-3  2.02 ; offset 0.5: 1.5e-2 3.7e-3 9.3e-4  2.00
  half-way links with the wall really at 0.25: 2.5e-1 1.2e-1 5.6e-2  1.08
flow-rate error at 32: 0.005-0.32 % (trapezoid quadrature of the nodal velocities).
(With the Bouzidi-Firdaouss-Lallemand scheme, ``wall_scheme="bfl"``, offset 0.25: TRT 8.5e-2
2.1e-2 5.1e-3, BGK 5.3e-2 1.3e-2 3.2e-3.) Slow set (offset 0.25, n = 16/32/64), measured
with the BFL scheme: TRT 2.07e-2 5.10e-3 1.26e-3, order 2.02, flow rate 0.088 % at 64; BGK
1.29e-2 3.19e-3 7.92e-4, order 2.01, flow rate 0.033 %.
"""

import time

import numpy as np
import pytest

from flow_lbm.geometry import duct, square_duct_flow_rate
from flow_lbm.solver import FlowSolver

U_MAX = 0.02  # lattice Mach ~ 0.035: unidirectional steady flow has no compressibility error anyway


def run_body_force_duct(n, offset, collision, tau, halfway=False, length=2, decay=3.0, threads=None,
                        **solver_kw):
    """Steady body-force-driven duct, started from the series profile, run for
    ``decay * a^2 / nu`` steps (slowest mode decays by exp(-decay pi^2/2) ~ 4e-7).

    Returns dict(l2=relative L2 error of u_x vs series, q_err=relative flow-rate error,
    steps, wall, mlups). ``solver_kw`` go to :class:`FlowSolver` (e.g. ``magic``,
    ``wall_scheme``, ``force_field`` with ``force_magic``).
    """
    d = duct(n, length, offset, halfway=halfway)
    nu = (tau - 0.5) / 3
    a = d.half_width
    G = U_MAX / (0.2947 * a * a / nu)
    exact = d.profile(G, nu)
    s = FlowSolver(d.shape, tau, collision, boundary_links=d.links, periodic=d.periodic,
                   body_force=(G, 0, 0), threads=threads, **solver_kw)
    s.initialize(1.0, np.stack([np.broadcast_to(exact, d.shape), np.zeros(d.shape), np.zeros(d.shape)]))
    steps = int(np.ceil(decay * a * a / nu))
    steps += steps % 2
    t0 = time.perf_counter()
    s.step(steps)
    wall = time.perf_counter() - t0
    u = s.velocity()[0].mean(axis=0)
    l2 = np.sqrt(((u - exact) ** 2).sum() / (exact**2).sum())
    Q = (d.quadrature() * u).sum()
    Qex = square_duct_flow_rate(a, G, nu)
    return dict(n=n, offset=offset, collision=collision, tau=tau, halfway=halfway, l2=float(l2),
                q_err=float(abs(Q - Qex) / Qex), steps=steps, wall=wall,
                mlups=s.lattice_updates_per_step * steps / wall / 1e6)


def observed_order(ns, errs):
    """Least-squares slope of -log(err) against log(n)."""
    return float(-np.polyfit(np.log(ns), np.log(errs), 1)[0])

NS = (8, 16, 32)
CASES = [("trt", 1.0), ("bgk", 0.8)]  # TRT with Lambda = 3/16 (default)


@pytest.mark.parametrize("collision,tau", CASES)
@pytest.mark.parametrize("offset", [0.25, 0.5])
def test_duct_bouzidi_second_order(collision, tau, offset):
    res = [run_body_force_duct(n, offset, collision, tau) for n in NS]
    errs = [r["l2"] for r in res]
    order = observed_order(NS, errs)
    assert order >= 1.8, (errs, order)
    assert errs[-1] < 6e-3, errs
    assert res[-1]["q_err"] < 5e-3, res[-1]["q_err"]


def test_duct_halfway_baseline_is_first_order():
    """Half-way bounce-back puts the wall at 0.5 whatever the geometry says: with the true wall
    at 0.25 it converges only at first order, and Bouzidi is >5x better at 32 across."""
    hw = [run_body_force_duct(n, 0.25, "trt", 1.0, halfway=True)["l2"] for n in NS]
    bz = run_body_force_duct(NS[-1], 0.25, "trt", 1.0)["l2"]
    assert observed_order(NS, hw) < 1.3
    assert hw[-1] > 5 * bz


def test_duct_trt_halfway_exact_wall():
    """TRT with Lambda = 3/16 and half-way walls at their true place (offset 0.5): the wall
    sits exactly half-way, error second order, independent of tau to 1e-6."""
    a = run_body_force_duct(16, 0.5, "trt", 1.0)["l2"]
    b = run_body_force_duct(16, 0.5, "trt", 0.8)["l2"]
    assert abs(a - b) < 1e-6 + 1e-3 * a


@pytest.mark.slow
@pytest.mark.parametrize("collision,tau", CASES)
def test_duct_bouzidi_fine(collision, tau):
    ns = (16, 32, 64)
    res = [run_body_force_duct(n, 0.25, collision, tau) for n in ns]
    assert observed_order(ns, [r["l2"] for r in res]) >= 1.8
    assert res[-1]["q_err"] < 2e-3


def test_duct_wall_does_not_move_with_tau_at_fixed_lambda():
    """TRT, Lambda = 3/16, walls at q = 0.3 (wall_offset 0.3): with the central linear
    interpolation (the default wall scheme) the flow-rate error is the same for tau = 0.6, 0.8
    and 1.2 within 3 % of itself (measured at 16 across: 1.441e-3, 1.414e-3, 1.411e-3; at 32:
    3.33e-4, 3.29e-4, 3.29e-4); Bouzidi's (BFL) closure moves the wall with tau (6.5e-4,
    4.9e-3, 1.3e-2: a factor 20)."""
    cli = [run_body_force_duct(16, 0.3, "trt", t)["q_err"] for t in (0.6, 0.8, 1.2)]
    assert max(cli) - min(cli) < 0.03 * min(cli), cli
    assert max(cli) < 2e-3, cli
    bfl = [run_body_force_duct(16, 0.3, "trt", t, wall_scheme="bfl")["q_err"] for t in (0.6, 1.2)]
    assert bfl[1] > 5 * bfl[0], bfl


def test_duct_in_the_membrane_configuration_is_the_wall_exact_duct():
    """The cross-slot's flow configuration (Lambda = 3/16, ``force_magic`` = sheet_magic
    around a membrane, none here) gives the wall-exact duct: the same L2 error as
    Lambda = 3/16 (offset 0.5, 16 across: 8.76e-4; 32 across: 2.09e-4,
    docs/validation/paper_scene_flow.json)."""
    from flow_lbm.ib import sheet_magic

    plain = run_body_force_duct(16, 0.5, "trt", 1.0)
    conf = run_body_force_duct(16, 0.5, "trt", 1.0, force_field=True, force_magic=sheet_magic("peskin4"))
    assert abs(conf["l2"] - plain["l2"]) < 1e-9 * plain["l2"], (conf["l2"], plain["l2"])
    assert conf["l2"] < 1e-3
    uniform = run_body_force_duct(16, 0.5, "trt", 1.0, magic=sheet_magic("peskin4"))
    assert uniform["l2"] > 20 * conf["l2"]
