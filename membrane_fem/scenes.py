"""Standalone scenes of the membrane solver (no flow solver needed) and their analytic references.

* :func:`run_inflation` -- quasi-static inflation (:mod:`.quasistatic`), compared with the
  equibiaxial solution p = 2 (1 - d) T(lambda) / (lambda a), d from eqn (13) with the history
  maximum of W(lambda) (load-unload-reload keeps the damage).
* :func:`run_kinematics` -- prescribed affine flow map; damage map compared with the analytic local
  stretches of the affinely deformed smooth sphere (:func:`analytic_invariants`).
* :func:`run_viscous` -- creep / recovery of the uniform-dilatation mode, compared with the linear
  Kelvin-Voigt response and the exact standard-linear-solid response of the Maxwell-branch model.

Each returns a dict of numpy arrays (time series) and scalars; ``frame(step, time, membrane)``
is called for the output frames.
"""

from __future__ import annotations


import numpy as np
from scipy.linalg import expm

from .diagnostics import area, volume
from .quasistatic import VolumeControlledInflation
from .viscosity import green_strain, update_coefficients, viscous_update

__all__ = ["run_inflation", "analytic_inflation", "velocity_gradient", "analytic_invariants",
           "run_kinematics", "run_viscous", "kelvin_voigt", "standard_linear_solid"]


# ---------------------------------------------------------------------------------------- inflation
def _equibiaxial_W(law, lam):
    return law.derivs(2.0 * lam * lam - 2.0, lam**4 - 1.0, *law.params)[0]


def analytic_inflation(law, stretches, radius, damage=None):
    """p(lambda) along a stretch path: p = 2 (1 - d) T(lambda)/(lambda a), d from eqn (13) applied
    to the running maximum of W(lambda) (d = 0 without damage). Returns (p, d) arrays."""
    G = law.params[0]
    p, d = [], []
    ymax = 0.0
    for lam in stretches:
        ymax = max(ymax, _equibiaxial_W(law, lam))
        dk = 0.0
        if damage is not None and ymax > damage.Y_D * G:
            dk = min(1.0, (ymax - damage.Y_D * G) / (damage.Y_C * G))
        fac = max(1.0 - dk, damage.residual) if damage is not None else 1.0
        p.append(2.0 * fac * law.equibiaxial_tension(lam) / (lam * radius))
        d.append(dk)
    return np.array(p), np.array(d)


def run_inflation(membrane, stretches, tol=1e-10, frame=None) -> dict:
    """Equilibria along the stretch path; the pressure is the volume constraint's multiplier."""
    q = VolumeControlledInflation(membrane, tol=tol)
    out = {k: [] for k in ("lam", "p", "d_mean", "d_max", "d_min", "newton_iterations", "R_spread")}
    c0 = membrane.reference_positions.mean(axis=0)
    for k, lam in enumerate(stretches):
        r = q.solve_stretch(float(lam))
        membrane.step = k
        dg = membrane.diagnostics()
        rad = np.linalg.norm(membrane.positions - c0, axis=1)
        out["lam"].append(lam)
        out["p"].append(r["p"])
        out["d_mean"].append(dg["d_mean"])
        out["d_max"].append(dg["d_max"])
        out["d_min"].append(float(membrane.d.min()))
        out["newton_iterations"].append(r["newton_iterations"])
        out["R_spread"].append(float(np.ptp(rad) / rad.mean()))
        if frame is not None:
            frame(k, float(lam), membrane)
    res = {k: np.array(v) for k, v in out.items()}
    p_an, d_an = analytic_inflation(membrane.law, res["lam"], q.R0, membrane.damage_params)
    res["p_analytic"] = p_an
    res["d_analytic"] = d_an
    res["R0"] = q.R0
    nz = np.abs(p_an) > 1e-12 * membrane.law.params[0] / q.R0
    res["p_rel_err_max"] = float(np.max(np.abs(res["p"][nz] / p_an[nz] - 1.0))) if nz.any() else 0.0
    return res


# ---------------------------------------------------------------------------------------- kinematics
def velocity_gradient(flow: str, rate: float) -> np.ndarray:
    """L of u = L (x - c) for the prescribed flows (see :class:`membrane_fem.config.KinematicsScene`)."""
    L = np.zeros((3, 3))
    if flow == "planar":
        L[0, 0], L[2, 2] = -rate, rate
    elif flow == "uniaxial":
        L[0, 0] = L[1, 1] = -0.5 * rate
        L[2, 2] = rate
    elif flow == "shear":
        L[0, 2] = rate
    elif flow == "rotation":
        L[0, 2], L[2, 0] = rate, -rate
    else:
        raise ValueError(f"unknown flow {flow!r}")
    return L


def analytic_invariants(F: np.ndarray, normals: np.ndarray):
    """In-plane invariants of the smooth surface with unit normals N (K, 3) under x = F X:
    tr C_s = tr(F^T F) - N.F^T F N, det C_s = det(F)^2 |F^-T N|^2. Returns (I1, I2)."""
    C = F.T @ F
    trs = np.trace(C) - np.einsum("ki,ij,kj->k", normals, C, normals)
    cof = np.linalg.det(F) * np.linalg.inv(F).T
    dets = np.sum((normals @ cof.T) ** 2, axis=1)
    return trs - 2.0, dets - 1.0


def run_kinematics(membrane, flow, rate, steps, dt=1.0, output_every=0, frame=None) -> dict:
    """Nodes on the exact flow map x(t) = c + exp(L t)(X - c); damage updated every step; the final
    damage map compared with eqn (13) applied to the analytic W of the smooth sphere at each
    triangle's centroid direction (monotone loading: the history maximum is the final value)."""
    L = velocity_gradient(flow, rate)
    X = membrane.reference_positions
    c = X.mean(axis=0)
    tri = membrane.triangles
    ts, rows = [], []
    for n in range(steps + 1):
        t = n * dt
        F = expm(L * t)
        if n > 0:
            membrane.set_positions(c + (X - c) @ F.T, dt=dt)
        membrane.update_damage()
        if n == steps or (output_every and n % output_every == 0) or n == 0:
            if frame is not None:
                frame(n, t, membrane)
        ts.append(t)
        rows.append(membrane.diagnostics())
    F = expm(L * steps * dt)
    law = membrane.law
    G = law.params[0]
    W_num = membrane._W.copy()
    # smooth sphere: normal along the triangle centroid's direction; flat triangles: their own
    # reference normal (an affine map deforms a flat triangle exactly, so this one is exact)
    cen = X[tri].mean(axis=1) - c
    N_s = cen / np.linalg.norm(cen, axis=1)[:, None]
    n_t = np.cross(X[tri[:, 1]] - X[tri[:, 0]], X[tri[:, 2]] - X[tri[:, 0]])
    N_t = n_t / np.linalg.norm(n_t, axis=1)[:, None]
    Ws = []
    for N in (N_s, N_t):
        I1, I2 = analytic_invariants(F, N)
        Ws.append(np.array([law.derivs(a, b, *law.params)[0] for a, b in zip(I1, I2)]))
    W_an, W_flat = Ws
    f = membrane.forces()
    res = {"time": np.array(ts), "F": F, "W_analytic": W_an, "W_flat": W_flat, "W": W_num,
           "max_force": float(np.abs(f).max())}
    for k in rows[0]:
        res[k] = np.array([r[k] for r in rows])
    res["W_err_max"] = float(np.abs(W_num - W_an).max() / G)
    res["W_flat_err_max"] = float(np.abs(W_num - W_flat).max() / G)
    res["W_max"] = float(W_num.max() / G)
    if membrane.damage_params is not None:
        dp = membrane.damage_params
        d_an = np.clip((W_an - dp.Y_D * G) / (dp.Y_C * G), 0.0, 1.0)
        res["d_analytic"] = d_an
        res["d"] = membrane.d.copy()
        res["d_err_max"] = float(np.abs(membrane.d - d_an).max())
    return res


# ---------------------------------------------------------------------------------------- viscous
def kelvin_voigt(t, eps_load, tau, mode):
    """Linear Kelvin-Voigt strain: creep eps (1 - exp(-t/tau)), recovery eps exp(-t/tau)."""
    t = np.asarray(t)
    return eps_load * (1.0 - np.exp(-t / tau)) if mode == "creep" else eps_load * np.exp(-t / tau)


def standard_linear_solid(t, eps_load, K, K1, t_M, mode):
    """Exact linear response of spring K in parallel with a Maxwell branch (spring K1, time t_M):
    retardation time tau_r = t_M (K + K1)/K; creep eps [1 - K1/(K + K1) exp(-t/tau_r)], recovery
    (branch relaxed before release) eps K1/(K + K1) exp(-t/tau_r)."""
    t = np.asarray(t)
    tau_r = t_M * (K + K1) / K
    w = K1 / (K + K1)
    return eps_load * (1.0 - w * np.exp(-t / tau_r)) if mode == "creep" else eps_load * w * np.exp(-t / tau_r)


def _scaling_residual(m, X, c, lam, pressure, V0, Ev_start, coef, lam_old):
    """dE/dlambda - p dV/dlambda in the uniform-scaling mode, branch advanced from lam_old to lam."""
    x = c + lam * (X - c)
    m.Ev[:] = Ev_start
    viscous_update(c + lam_old * (X - c), x, m.triangles, m.ref.Dm_inv, m.Ev, *coef)
    f = m.forces(x)
    return -np.sum(f * (X - c)) - pressure * 3.0 * lam * lam * V0


def _solve_lambda(m, X, c, lam0, pressure, V0, Ev_start, coef):
    a, b = lam0, lam0 * (1.0 + 1e-4)
    fa = _scaling_residual(m, X, c, a, pressure, V0, Ev_start, coef, lam0)
    fb = _scaling_residual(m, X, c, b, pressure, V0, Ev_start, coef, lam0)
    for _ in range(50):
        if fb == fa:
            break
        a, b, fa = b, b - fb * (b - a) / (fb - fa), fb
        fb = _scaling_residual(m, X, c, b, pressure, V0, Ev_start, coef, lam0)
        if abs(b - a) <= 1e-15 * abs(b):
            break
    return b


def run_viscous(membrane, mode, pressure, t_end, dt, output_every=0, frame=None) -> dict:
    """Creep / recovery of the uniform-dilatation mode x = c + lambda (X - c), massless: each step
    solves dE/dlambda = p dV/dlambda with the branch state advanced exactly over the step
    (exact update for a strain linear over the step, solved together with lambda)."""
    m = membrane
    X = m.reference_positions
    c = X.mean(axis=0)
    V0 = volume(X, m.triangles)
    A0 = area(X, m.triangles)
    law = m.law
    K_s = law.equibiaxial_tension(1.0 + 1e-7) / ((1.0 + 1e-7) ** 2 - 1.0)  # small-strain area modulus
    eps_load = 3.0 * pressure * V0 / (4.0 * A0 * K_s)  # T = 2 K_s eps balances p R / 2
    coef = update_coefficients(dt, m.maxwell_time)
    if mode == "creep":
        lam = 1.0
        p_run = pressure
    else:
        # elastic equilibrium: (decay, phi) = (0, 1) keeps the branch relaxed (E_v = E) at every lambda
        lam = _solve_lambda(m, X, c, 1.0, pressure, V0, np.zeros_like(m.Ev), (0.0, 1.0))
        green_strain(c + lam * (X - c), m.triangles, m.ref.Dm_inv, m.Ev)  # branch fully relaxed
        m.set_positions(c + lam * (X - c))
        p_run = 0.0
    n_steps = int(round(t_end / dt))
    ts, eps = [0.0], [lam - 1.0]
    if frame is not None:
        frame(0, 0.0, m)
    for n in range(1, n_steps + 1):
        Ev0 = m.Ev.copy()
        lam = _solve_lambda(m, X, c, lam, p_run, V0, Ev0, coef)
        m.Ev[:] = Ev0
        m.set_positions(c + lam * (X - c), dt=dt)
        ts.append(n * dt)
        eps.append(lam - 1.0)
        if frame is not None and (n == n_steps or (output_every and n % output_every == 0)):
            frame(n, n * dt, m)
    ts = np.array(ts)
    eps = np.array(eps)
    K1 = m.mu_s_dil / m.maxwell_time
    tau_kv = m.mu_s_dil / K_s
    kv = kelvin_voigt(ts, eps_load, tau_kv, mode)
    sls = standard_linear_solid(ts, eps_load, K_s, K1, m.maxwell_time, mode)
    return {"time": ts, "strain": eps, "kelvin_voigt": kv, "sls": sls, "eps_load": eps_load,
            "tau_kv": tau_kv, "K_s": K_s, "K1": K1,
            "err_kv": float(np.abs(eps - kv)[1:].max() / eps_load),
            "err_sls": float(np.abs(eps - sls)[1:].max() / eps_load)}
