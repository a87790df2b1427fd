"""A planar force sheet in steady shear: the TRT collision's force term and the IB kernel.

Flow: periodic lattice (2, 2, N), a force density ``F_x(z)`` and the steady velocity
``u_x(z)`` it drives, ``nu u'' = -F`` (the mean force removed, the mean velocity subtracted).

1. For any force profile, the steady state of the D3Q19 scheme with Guo forcing is the
   second-order finite-difference solution ``nu (u_{k+1} - 2 u_k + u_{k-1}) = -F_k`` plus a
   local term: ``u = u_FD + (2/3)(Lambda - 3/8) F / nu``, with ``Lambda`` the TRT magic
   parameter (BGK: ``Lambda = (tau - 1/2)^2``). Checked to 1e-8 relative on a seeded random
   profile for every collision model in the registry and several tau and Lambda.
2. For a sheet (``F = f phi(z - z0)``, a delta kernel), the interpolated velocity
   ``sum_k phi(k - z0) u_k`` equals the sharp sheet's ``u(z0) = f N / (12 nu)`` (periodic,
   zero mean) to within 1 % at ``Lambda = flow_lbm.ib.sheet_magic(kernel)``, while the wall-exact
   ``Lambda = 3/16`` leaves it more than 5 % short at N = 64 (the shortfall is
   ``0.43 f/nu``, independent of N, for peskin4).
"""

from __future__ import annotations

import numpy as np
import pytest

from flow_lbm.collision import COLLISIONS
from flow_lbm.ib import phi, sheet_magic
from flow_lbm.solver import FlowSolver


def steady_velocity(force: np.ndarray, tau: float, collision: str, magic: float,
                    tol: float = 1e-10) -> np.ndarray:
    """Steady u_x(z) (mean removed) under the force profile ``force`` (mean removed): run
    until 500 steps change it by less than ``tol`` relative."""
    n = force.size
    s = FlowSolver((2, 2, n), tau, collision=collision, magic=magic, force_field=True)
    s.force[0] = (force - force.mean())[None, None, :]
    old = None
    for _ in range(400):
        s.step(500)
        u = s.velocity()[0, 0, 0, :].copy()
        if old is not None and np.abs(u - old).max() < tol * np.abs(u).max():
            break
        old = u
    else:  # pragma: no cover
        raise AssertionError("no steady state")
    return u - u.mean()


def finite_difference_velocity(force: np.ndarray, nu: float) -> np.ndarray:
    """Periodic solution of ``nu (u_{k+1} - 2 u_k + u_{k-1}) = -(F_k - mean F)``, zero mean."""
    n = force.size
    lap = -2.0 * np.eye(n) + np.roll(np.eye(n), 1, axis=1) + np.roll(np.eye(n), -1, axis=1)
    lap[0, :] += 1.0  # the mean: the singular mode
    u = np.linalg.solve(nu * lap, -(force - force.mean()))
    return u - u.mean()




@pytest.mark.parametrize("collision", sorted(COLLISIONS))
@pytest.mark.parametrize("tau,magic", [(1.0, 3 / 16), (0.8, 1.0), (1.5, 2.5)])
def test_steady_forced_shear_is_finite_differences_plus_the_lambda_term(collision, tau, magic):
    rng = np.random.default_rng(20261214)
    n = 24
    force = 1e-5 * rng.standard_normal(n)
    nu = (tau - 0.5) / 3.0
    lam = (tau - 0.5) ** 2 if collision == "bgk" else magic
    u = steady_velocity(force, tau, collision, magic)
    expected = finite_difference_velocity(force, nu) + (2.0 / 3.0) * (lam - 3 / 8) * (
        force - force.mean()) / nu
    assert np.abs(u - expected).max() < 1e-8 * np.abs(expected).max(), (
        np.abs(u - expected).max() / np.abs(expected).max())


def sheet_error(kernel: str, magic: float, z0: float, n: int = 64, tau: float = 1.0) -> float:
    """Relative error of the interpolated sheet velocity against the sharp sheet."""
    nu = (tau - 0.5) / 3.0
    f = 1e-5
    d = (np.arange(n) - z0 + n / 2) % n - n / 2
    w = phi(kernel, d)
    u = steady_velocity(f * w, tau, "trt", magic)
    return float(w @ u) / (f * n / (12.0 * nu)) - 1.0


@pytest.mark.parametrize("kernel", ["peskin4", "cosine4", "roma3"])
def test_sheet_magic_moves_the_sheet_at_its_sharp_interface_velocity(kernel):
    lam = sheet_magic(kernel)
    for z0 in (20.0, 20.3, 20.5):
        err = sheet_error(kernel, lam, z0)
        assert abs(err) < 0.01, (kernel, z0, err)
    assert sheet_error(kernel, 3 / 16, 20.3) < -0.05


def test_sheet_magic_values():
    """The closed form against the values quoted in the docs (peskin4 1.90, roma3 1.17)."""
    assert sheet_magic("peskin4") == pytest.approx(1.899, abs=2e-3)
    assert sheet_magic("roma3") == pytest.approx(1.173, abs=2e-3)
    with pytest.raises(ValueError, match="unknown delta kernel"):
        sheet_magic("nope")


def test_lambda_on_the_force_nodes_only_is_the_uniform_lambda():
    """Because the Lambda term is local, relaxing only the nodes that carry force with
    ``Lambda*`` (FlowSolver ``force_magic``) and all others with the wall-exact 3/16 gives
    the steady state of a uniform ``Lambda*`` (to 1e-9 here), and the sheet moves at its
    sharp-interface velocity; a pair of opposite sheets keeps the force compact (zero mean)."""
    n, f, tau = 64, 1e-5, 1.2
    nu = (tau - 0.5) / 3.0
    lam = sheet_magic("peskin4")
    w1 = phi("peskin4", (np.arange(n) - 16.3 + n / 2) % n - n / 2)
    w2 = phi("peskin4", (np.arange(n) - 48.3 + n / 2) % n - n / 2)
    force = f * (w1 - w2)
    assert (force == 0).sum() > n // 2
    res = {}
    for name, magic, fm in (("uniform", lam, None), ("region", 3 / 16, lam), ("wall", 3 / 16, None)):
        s = FlowSolver((2, 2, n), tau, collision="trt", magic=magic, force_field=True, force_magic=fm)
        s.force[0] = force[None, None, :]
        if fm is not None:
            s.magic_region[...] = (force != 0)[None, None, :]
        old = None
        for _ in range(400):
            s.step(500)
            u = s.velocity()[0, 0, 0, :].copy()
            if old is not None and np.abs(u - old).max() < 1e-11 * np.abs(u).max():
                break
            old = u
        res[name] = u - u.mean()
    scale = np.abs(res["uniform"]).max()
    assert np.abs(res["region"] - res["uniform"]).max() < 1e-9 * scale
    sharp = 2 * f * n / (8.0 * nu)  # u(z1) - u(z2) of the two sharp sheets
    assert abs(float((w1 - w2) @ res["region"]) / sharp - 1) < 0.005
    assert float((w1 - w2) @ res["wall"]) / sharp - 1 < -0.04
