"""Coupled validation: solute uptake of a capsule held in shear through a uniformly damaged
membrane, against the fixed-sphere solution.

A capsule of radius a = 4 (258 nodes) in the capsule_shear scene at Ca_G = 0.02 (0.04 with the
stiffness halved by the damage: D below 0.1, a small deformation), tank-treading at Re = 0.1,
for gamma_dot t = 0.67; damage d = 0.5 set directly on every triangle (``membrane.initial_damage``; Y_D never reached, so it stays), P = k_p d with
k_p = 0.025 -> P = 0.0125; the transport (D3Q7, D = 0.05 inside and out) holds the outside at
c = 1 (``reservoir``), inside empty at t = 0. The fixed-sphere solution (Crank, sec. 6.3;
transport_lbm.analytic.sphere_uptake) with L = P a / D = 1 and the radius of the sphere of
the mesh's volume gives c-bar(t). Tolerance: 3 % of c-bar at D t / a^2 = 0.25, 0.5, 1 (measured: at most 0.6 %,
docs/validation/coupled_uptake.md).
The same run without flow (shear_rate 0) is the static control.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from transport_lbm.analytic import sphere_uptake

HERE = Path(__file__).resolve().parent
A, D, KP, DAMAGE = 4.0, 0.05, 0.025, 0.5
TIMES = (0.25, 0.5, 1.0)  # D t / a^2


def _lib():
    spec = importlib.util.spec_from_file_location("capsule_shear_lib",
                                                  HERE / "test_coupled_capsule_shear.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def uptake_run(shear: bool = True, radius: float = A):
    lib = _lib()
    steps = int(round(TIMES[-1] * radius ** 2 / D)) + 1
    data = lib.capsule_shear_case(radius=radius, ca_g=0.02, box=(6.0, 6.0, 8.0), steps=steps,
                                  damage={"Y_D": 1e30, "Y_C": 2.0, "k_p": KP},
                                  initial_damage=DAMAGE, diagnostics_every=5,
                                  transport={"diffusivity": D, "reservoir": 1.0})
    if not shear:
        data["flow"]["shear_rate"] = 0.0
    run = lib.run_capsule(data)
    vol = run["membrane.volume"][0]
    a_eq = (3 * vol / (4 * np.pi)) ** (1 / 3)
    t = np.arange(1, steps + 1)
    cbar = run["transport.c_inside"]
    exact = sphere_uptake(t, a_eq, D, KP * DAMAGE)
    return {"t": t, "cbar": cbar, "exact": exact, "a_eq": a_eq, "run": run,
            "D_taylor": run["membrane.D_taylor"][-1], "steps": steps}


def _errors(res):
    idx = [int(round(s * A ** 2 / D)) - 1 for s in TIMES]
    return res["cbar"][idx] / res["exact"][idx] - 1.0


@pytest.fixture(scope="module")
def sheared():
    return uptake_run(shear=True)


def test_uptake_follows_the_fixed_sphere_solution(sheared):
    err = _errors(sheared)
    assert np.all(np.abs(err) < 0.03), err
    assert 0.02 < sheared["D_taylor"] < 0.1  # it deforms, a little
    assert np.all(np.diff(sheared["cbar"]) > 0)


def test_uptake_in_shear_equals_the_static_uptake_when_deformation_is_small(sheared):
    static = uptake_run(shear=False)
    err = _errors(static)
    assert np.all(np.abs(err) < 0.03), err
    # tank-treading and a small deformation change c-bar by less than the discretisation error
    diff = np.abs(sheared["cbar"] - static["cbar"]).max() / static["cbar"][-1]
    assert diff < 0.05, diff
