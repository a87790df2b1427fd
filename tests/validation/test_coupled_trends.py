"""Coupled trends of issue 6 at small size: Skalak against neo-Hookean, membrane viscosity,
viscosity ratio (deformation and tank-treading).

Scene and conventions as tests/validation/test_coupled_capsule_shear.py (its
:func:`capsule_shear_case`): capsule of radius a = 4 (258 nodes) centred in simple shear,
box 8a x 6a x 12a, Re = gamma_dot a^2 / nu = 0.1, tau = 1.5, ``Ca_G = mu gamma_dot a / G_s
= 0.15`` (Ca = Ca_G / 3 = 0.05 in the E_s convention of the references). Figures in
docs/validation/capsule_shear.md, section "Trends in the default suite".

These are trends, not reference values: each test compares two runs of the same scene that
differ in one thing, with margins well inside the measured differences and well outside the
run-to-run resolution (the runs are deterministic; the margins cover changes of the coupled
scheme that move D by a few percent, e.g. the TRT Lambda: the numbers quoted are for the shear
scene's default, flow_lbm.ib.sheet_magic = 1.90).

Tank-treading frequency: the membrane nodes of the ring in the shear plane (|y - y_c| < 0.5:
the octahedron mesh has an equator there) are followed around the centroid in the x-z plane;
``omega`` is the mean over the ring of the angular rate ``-d phi / dt`` (phi = atan2(z, x)
relative to the centroid, clockwise in this shear) from a line fit over gamma_dot t in
[3, 4] (where D has settled for both lambda: D(3) and D(4) agree to 0.3 %), in units of
gamma_dot. A sphere (and a rigid sphere) would rotate at 1/2; the ring-averaged rate of a
tank-treading ellipsoid lies below. The window is shorter than a tank-treading period
(about 16/gamma_dot here), so omega is the ring average of the instantaneous rates, not
2 pi / period; both runs are measured the same way. Earlier windows give smaller gaps
(lambda = 5 is still settling: [2, 4] gives 0.404 vs 0.376, [1, 3] 0.414 vs 0.400).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.validation.test_coupled_capsule_shear import capsule_shear_case
from membrane_fem.participant import MembraneParticipant

GAMMA_T = 4.0
WINDOW = (3.0, 4.0)


class RingTracker(MembraneParticipant):
    """The membrane participant, plus the angle of each node of the shear-plane ring around
    the node centroid every step (diagnostics ``ring_phi_<k>``)."""

    def initialize(self, context, inputs):
        out = super().initialize(context, inputs)
        x = self.membrane.reference_positions
        self.ring = np.nonzero(np.abs(x[:, 1] - x[:, 1].mean()) < 0.5)[0]
        return out

    def diagnostics(self, step):
        d = dict(super().diagnostics(step))
        x = self.membrane.positions
        c = x.mean(axis=0)
        r = x[self.ring] - c
        phi = np.arctan2(r[:, 2], r[:, 0])
        d.update({f"ring_phi_{k}": float(p) for k, p in enumerate(phi)})
        return d


def run(data: dict) -> dict:
    """Run the case in process with :class:`RingTracker` as the membrane; time series."""
    from coupler.config import case_from_dict
    from coupler.registry import create
    from coupler.transports.inprocess import run_inprocess

    case = case_from_dict(data)
    ps = [RingTracker(case.sections["membrane"], case) if r == "membrane" else create(r, case)
          for r in case.roles]
    t0 = time.perf_counter()
    res = run_inprocess(ps, case.coupling.steps, case.coupling.scheme, threads=case.threads())
    out = {"wall_s": time.perf_counter() - t0}
    mem = [r for r in res if r.role == "membrane"][0]
    out["gamma_t"] = (np.array(mem.steps) + 1) * data["case"]["shear_rate"]
    for k, v in mem.diagnostics.items():
        out[k] = np.array(v)
    return out


def D_at(r: dict, gt: float) -> float:
    return float(np.interp(gt, r["gamma_t"], r["membrane.D_taylor"]))


def tank_treading(r: dict, window=WINDOW) -> float:
    """Ring-averaged angular rate of the membrane nodes around the centroid, in gamma_dot."""
    keys = sorted(k for k in r if k.startswith("membrane.ring_phi_"))
    gt = r["gamma_t"]
    sel = (gt >= window[0]) & (gt <= window[1])
    rates = [-np.polyfit(gt[sel], np.unwrap(r[k])[sel], 1)[0] for k in keys]
    return float(np.mean(rates))


def case(**kw) -> dict:
    kw.setdefault("gamma_t", GAMMA_T)
    # every step: the ring angles need a fine time series (D itself is cheap at 258 nodes)
    return capsule_shear_case(radius=4.0, ca_g=0.15, diagnostics_every=1, **kw)


@pytest.fixture(scope="module")
def neohookean():
    """The reference run: neo-Hookean, no membrane viscosity, lambda = 1, to gamma_dot t = 4."""
    return run(case())


def test_skalak_deforms_less_than_neohookean(neohookean):
    """Skalak (C = 1: strain hardening, nearly area-conserving) against neo-Hookean (strain
    softening) at the same Ca_G: smaller D once the deformation is finite (Barthes-Biesel,
    Diaz & Dhenin, J. Fluid Mech. 460, 211, 2002). Measured: D 0.2165 vs 0.2335 at
    gamma_dot t = 1, 0.2299 vs 0.2608 at 2 (-12 %); asserted: at least 5 % smaller at
    gamma_dot t = 2, the same at small strain (gamma_dot t = 0.2: 0.0898 vs 0.0901, asserted
    within 5 %: both laws agree to first order in the strain)."""
    sk = run(case(law="skalak", gamma_t=2.0))
    d_nh, d_sk = D_at(neohookean, 2.0), D_at(sk, 2.0)
    print(f"D(2): neo-Hookean {d_nh:.4f}, Skalak {d_sk:.4f}")
    assert d_sk < 0.95 * d_nh, (d_nh, d_sk)
    assert abs(D_at(sk, 0.2) / D_at(neohookean, 0.2) - 1) < 0.05
    assert np.abs(sk["membrane.volume_change"]).max() < 0.01


def test_membrane_viscosity_slows_the_deformation(neohookean):
    """Membrane viscosity eta = mu_s / (mu a) = 2 (Maxwell branch, t_M = 2 eta steps: branch
    error t_M G_s / mu_s = 2.8 %) slows the initial deformation: D at gamma_dot t = 0.5 is
    lower (measured 0.131 vs 0.174); asserted: at least 10 % lower,
    and still deforming (D > 0.3 D_neo-Hookean)."""
    data = case(gamma_t=0.5)
    eta = 2.0
    mu = (1.5 - 0.5) / 3.0
    data["membrane"]["viscosity"] = {"mu_s": eta * mu * 4.0, "maxwell_time": 2.0 * eta}
    visc = run(data)
    d0, dv = D_at(neohookean, 0.5), D_at(visc, 0.5)
    print(f"eta 0: D(0.5) = {d0:.4f}; eta 2: D(0.5) = {dv:.4f}")
    assert 0.3 * d0 < dv < 0.9 * d0, (d0, dv)


def test_viscosity_ratio_slows_deformation_and_tank_treading(neohookean):
    """lambda = mu_in / mu_out = 5 against 1 at the same Ca_G: smaller D and slower
    tank-treading (Ramanujan & Pozrikidis 1998; Foessel et al., J. Fluid Mech. 672, 477,
    2011). Measured: D(4) 0.202 vs 0.263, omega 0.369 vs 0.403 gamma_dot (-8.3 %).
    Asserted: D at gamma_dot t = 4 at least 10 % smaller, omega at least 4 % smaller, both
    rates between 0.3 and 0.5 gamma_dot (a sphere: 0.5)."""
    r5 = run(case(viscosity_ratio=5.0))
    d1, d5 = D_at(neohookean, GAMMA_T), D_at(r5, GAMMA_T)
    w1, w5 = tank_treading(neohookean), tank_treading(r5)
    print(f"lambda 1: D = {d1:.4f}, omega = {w1:.4f}; lambda 5: D = {d5:.4f}, omega = {w5:.4f}")
    assert d5 < 0.9 * d1, (d1, d5)
    assert 0.3 < w5 < 0.96 * w1 < 0.5, (w1, w5)
    assert np.abs(r5["membrane.volume_change"]).max() < 0.01
