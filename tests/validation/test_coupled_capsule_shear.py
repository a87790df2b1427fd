"""Coupled validation: an initially spherical neo-Hookean capsule in simple shear.

Scene (cases/capsule_shear.toml): the flow's ``shear`` scene -- periodic in x (flow) and y
(vorticity), two plates at z = 0 and z = nz - 1 moving at -+U (their node layers carry the
velocity through non-equilibrium extrapolation; the flow core has no moving Bouzidi wall), so
``u_x = gamma_dot (z - zc)``. The capsule (radius a, centre at the box centre, where u = 0)
is a neo-Hookean membrane (no bending, no membrane viscosity), viscosity ratio 1.

Capillary number: ``Ca_G = mu gamma_dot a / G_s`` (G_s the surface shear modulus, the
project's and the damage study's convention). The boundary-integral references
(Ramanujan & Pozrikidis 1998, tests/data/) use ``Ca = mu gamma_dot a / E_s`` with
``E_s = 3 G_s``: ``Ca_G = 3 Ca``. Reynolds number ``Re = gamma_dot a^2 / nu``.

Deformation: the Taylor parameter ``D = (L - B)/(L + B)`` of the ellipsoid with the same
second moments of volume as the capsule (L, B its axes in the shear plane;
:func:`membrane_fem.participant.inertia_ellipsoid`), against ``gamma_dot t``.

Flow: TRT with the shear scene's default Lambda, ``flow_lbm.ib.sheet_magic("peskin4")`` = 1.90
(the value at which a force sheet moves at its sharp-interface velocity; with the wall-exact
3/16 the IB error of the membrane's velocity shows as +6 to +9 % in D,
docs/validation/capsule_shear.md).

Default suite (about 40 s on 2 shared cores): a = 4 lattice units (258 nodes), Ca = 0.05
(Ca_G = 0.15), to gamma_dot t = 3: the capsule deforms, the volume is kept within 1 %
(measured 0.13 %), D grows monotonically and lies within 5 % of the boundary-integral curve
at gamma_dot t = 1, 2, 3 (measured +2.0, -0.1, -0.0 %); lambda = 5 deforms less.
Slow (``pytest -m slow``, about 15 min): a = 8 (1026 nodes) at Ca = 0.05, 0.1, 0.2
(Ca_G = 0.15, 0.3, 0.6) to gamma_dot t = 6 in the cross-slot's flow configuration
(:data:`ONE_CONFIGURATION`: wall-exact Lambda = 3/16 on the lattice, sheet_magic around the
membrane), the steady D within 4 % of Ramanujan & Pozrikidis (measured in
docs/validation/paper_scene_flow.json), and the self-convergence of D at Ca = 0.05 from a = 4
to 8.
"""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest

from flow_lbm.collision import WALL_MAGIC
from flow_lbm.ib import sheet_magic

#: Digitised reference curves (sources in tests/data/README.md).
REFERENCE = Path(__file__).resolve().parents[1] / "data"

#: Late-time (steady) D of Ramanujan & Pozrikidis (1998), by Ca = mu gamma_dot a / E_s.
STEADY_RP = {0.025: 0.150, 0.05: 0.261, 0.1: 0.384, 0.2: 0.500}

#: The cross-slot's default flow configuration (flow.FlowSection.resolved_membrane_magic):
#: Lambda = 3/16 everywhere but around the membrane, sheet_magic("peskin4") there.
ONE_CONFIGURATION = {"magic": WALL_MAGIC, "membrane_magic": sheet_magic("peskin4")}


def reference_curve(ca_e: float) -> tuple[np.ndarray, np.ndarray]:
    """Ramanujan & Pozrikidis (1998) D(gamma_dot t) at Ca = ca_e (E_s convention), sorted."""
    data = np.loadtxt(REFERENCE / f"pozrikidis1998_ca_{ca_e}.csv", delimiter=",")
    data = data[np.argsort(data[:, 0])]
    return data[:, 0], data[:, 1]


def refinement_for(radius: float) -> int:
    """Octahedron subdivisions giving a mean edge near one lattice spacing (a = 4: 258 nodes,
    a = 8: 1026 nodes, a = 16: 4098 nodes)."""
    return int(np.clip(round(3 + math.log2(radius / 4.0)), 1, 6))


def capsule_shear_case(radius: float = 4.0, ca_g: float = 0.15, re: float = 0.1,
                       tau: float = 1.5, box=(8.0, 6.0, 12.0), gamma_t: float = 3.0,
                       refinement: int | None = None, law: str = "neohookean",
                       viscosity_ratio: float = 1.0, damage: dict | None = None,
                       transport: dict | None = None, initial_damage: float | None = None,
                       diagnostics_every: int = 20, steps: int | None = None) -> dict:
    """The coupled case (a TOML-shaped dict) of a capsule in simple shear.

    Parameters
    ----------
    radius : float
        Capsule radius a (lattice units).
    ca_g : float
        ``Ca_G = mu gamma_dot a / G_s`` (3 x the reference's Ca).
    re : float
        ``Re = gamma_dot a^2 / nu``.
    tau : float
        Relaxation time (nu = (tau - 1/2)/3).
    box : tuple of float
        Box edge lengths in units of a: x (flow, periodic), y (vorticity, periodic), z (the
        plate distance H = nz - 1).
    gamma_t : float
        Duration in units of 1/gamma_dot (used when ``steps`` is None).
    refinement : int, optional
        Octahedron subdivisions (default :func:`refinement_for`).

    Returns
    -------
    dict
        With ``["case"]`` holding the derived lattice values (shear rate, G_s, steps).
    """
    nu = (tau - 0.5) / 3.0
    rate = re * nu / radius ** 2
    mu = nu  # rho = 1
    g_s = mu * rate * radius / ca_g
    nx, ny = int(round(box[0] * radius)), int(round(box[1] * radius))
    nz = int(round(box[2] * radius)) + 1
    shape = [nx, ny, nz]
    center = [0.5 * (n - 1) for n in shape]
    n_steps = int(round(gamma_t / rate)) if steps is None else int(steps)
    membrane = {"law": law, "G_s": g_s, "C": 1.0,
                "mesh": {"kind": "octahedron", "radius": float(radius), "center": center,
                         "refinement": refinement_for(radius) if refinement is None else refinement},
                "diagnostics_every": diagnostics_every}
    if damage is not None:
        membrane["damage"] = damage
    if initial_damage is not None:
        membrane["initial_damage"] = initial_damage
    d = {"coupling": {"steps": n_steps, "transport": "inprocess", "plots": False},
         "case": {"radius": radius, "ca_g": ca_g, "ca_e": ca_g / 3.0, "re": re, "tau": tau,
                  "shear_rate": rate, "G_s": g_s, "box": list(box), "steps": n_steps},
         "flow": {"scene": "shear", "shape": shape, "shear_rate": rate, "tau": tau,
                  "viscosity_ratio": viscosity_ratio, "check_every": 500},
         "membrane": membrane}
    if transport is not None:
        d["transport"] = transport
    return d


def run_capsule(data: dict, threads: int | dict | None = None) -> dict:
    """Run a capsule case in process; return the time series and timings.

    ``threads``: numba threads per role (``{role: n}``, or one count for every role; default
    the case's).

    Returns
    -------
    dict
        ``gamma_t`` (array), every membrane/transport diagnostic (arrays, unprefixed
        ``membrane.`` / ``transport.`` keys kept), ``wall_s``, ``timings`` per role.
    """
    from coupler.config import case_from_dict
    from coupler.registry import create
    from coupler.transports.inprocess import run_inprocess

    case = case_from_dict(data)
    ps = [create(r, case) for r in case.roles]
    if isinstance(threads, int):
        threads = {r: threads for r in case.roles}
    t0 = time.perf_counter()
    res = run_inprocess(ps, case.coupling.steps, case.coupling.scheme,
                        threads=threads or case.threads())
    wall = time.perf_counter() - t0
    out = {"wall_s": wall, "timings": {r.role: r.timings for r in res},
           "summary": {k: v for r in res for k, v in r.summary.items()}}
    rate = data["case"]["shear_rate"]
    for r in res:
        if r.role == "membrane":
            out["gamma_t"] = (np.array(r.steps) + 1) * rate
        for k, v in r.diagnostics.items():
            out[k] = np.array(v)
    if "transport" in [r.role for r in res]:
        tr = [r for r in res if r.role == "transport"][0]
        out["transport_gamma_t"] = (np.array(tr.steps) + 1) * rate
    return out


def relative_errors(run: dict, ca_e: float, at=(1.0, 2.0, 3.0)) -> np.ndarray:
    """(D_lbm - D_ref)/D_ref at the given gamma_dot t (both interpolated)."""
    tr, dr = reference_curve(ca_e)
    d = np.interp(at, run["gamma_t"], run["membrane.D_taylor"])
    return d / np.interp(at, tr, dr) - 1.0


@pytest.fixture(scope="module")
def small_run():
    return run_capsule(capsule_shear_case(radius=4.0, ca_g=0.15, gamma_t=3.0))


def test_capsule_deforms_toward_the_reference(small_run):
    D = small_run["membrane.D_taylor"]
    assert D[0] < 0.02 and np.all(np.diff(D) > -2e-3)
    err = relative_errors(small_run, 0.05)
    assert np.all(np.abs(err) < 0.05), err
    theta = np.degrees(small_run["membrane.theta"][-1])
    assert 25 < theta < 40, theta  # the references: about 30 degrees at steady state


def test_capsule_volume_is_kept(small_run):
    dv = np.abs(small_run["membrane.volume_change"]).max()
    assert dv < 0.01, dv
    # the centre stays at the zero-velocity plane
    assert abs(small_run["membrane.cz"][-1] - small_run["membrane.cz"][0]) < 0.05


@pytest.mark.slow
@pytest.mark.parametrize("ca_e", [0.05, 0.1, 0.2])
def test_steady_deformation_at_radius_8(ca_e):
    d = capsule_shear_case(radius=8.0, ca_g=3 * ca_e, gamma_t=6.0)
    d["flow"].update(ONE_CONFIGURATION)
    run = run_capsule(d)
    steady = run["membrane.D_taylor"][run["gamma_t"] >= 5.0].mean()
    assert abs(steady / STEADY_RP[ca_e] - 1) < 0.04, (ca_e, steady)
    assert np.abs(run["membrane.volume_change"]).max() < 0.01


@pytest.mark.slow
def test_deformation_converges_with_resolution():
    """D at gamma_dot t = 4, Ca = 0.05, at a = 4, 6, 8: the change from 6 to 8 is less than
    half the change from 4 to 6 (self-convergence; the remaining difference from the reference
    is the scene's, docs/validation/capsule_shear.md), and every error is within 5 %."""
    d = []
    for a in (4.0, 6.0, 8.0):
        run = run_capsule(capsule_shear_case(radius=a, ca_g=0.15, gamma_t=4.0))
        d.append(float(np.interp(4.0, run["gamma_t"], run["membrane.D_taylor"])))
        assert abs(relative_errors(run, 0.05, at=(4.0,))[0]) < 0.05, (a, d[-1])
    assert abs(d[2] - d[1]) < 0.5 * abs(d[1] - d[0]), d


def test_viscosity_contrast_reduces_the_deformation(small_run):
    """lambda = mu_in / mu_out = 5 (inside flags each step -> tau inside): at the same Ca_G the
    capsule deforms less and its inclination is smaller (e.g. Foessel et al., J. Fluid Mech.
    672, 477, 2011), and the volume is still kept."""
    run5 = run_capsule(capsule_shear_case(radius=4.0, ca_g=0.15, gamma_t=3.0, viscosity_ratio=5.0))
    d1, d5 = small_run["membrane.D_taylor"][-1], run5["membrane.D_taylor"][-1]
    assert d5 < 0.9 * d1, (d1, d5)
    assert run5["membrane.theta"][-1] < small_run["membrane.theta"][-1]
    assert np.abs(run5["membrane.volume_change"]).max() < 0.01
