"""Membrane state: restart, motion, config, diagnostics."""

import math

import numpy as np
import pytest

from runtime.caseio import build
from runtime.errors import CaseError
from membrane_fem.config import MembraneConfig
from membrane_fem.diagnostics import area, centroid, taylor_xz, volume
from membrane_fem.laws import get_law
from membrane_fem.mesh import octahedron_sphere
from membrane_fem.solver import DamageParams, Membrane


def _step(m, rng_state):
    m.update_damage()
    f = m.forces()
    c = m.positions.mean(axis=0)
    v = 0.01 * f + 0.02 * (m.positions - c) * np.array([1.0, -0.5, -0.5])  # toy mobility + extension
    m.move(v, dt=1.0)


def test_bitwise_restart():
    x, t = octahedron_sphere(3, radius=4.0)
    mk = lambda: Membrane(x, t, get_law("skalak", 0.5, 1.0), k_c=0.05, mu_s=2.0, maxwell_time=4.0,
                          damage=DamageParams(0.001, 0.5, k_p=0.1))
    a = mk()
    for _ in range(20):
        _step(a, None)
    state = a.state_arrays()
    for _ in range(15):
        _step(a, None)
    b = mk()
    b.load_state(state)
    for _ in range(15):
        _step(b, None)
    assert a.d.max() > 0.0
    for k, v in a.state_arrays().items():
        np.testing.assert_array_equal(v, b.state_arrays()[k], err_msg=k)
    np.testing.assert_array_equal(a.forces(), b.forces())


def test_rigid_rotation_no_force_no_damage():
    x, t = octahedron_sphere(3, radius=3.0)
    m = Membrane(x, t, get_law("skalak", 1.0, 1.0), k_c=0.1, mu_s=1.0, maxwell_time=2.0,
                 damage=DamageParams(1e-9, 1.0))  # threshold far below any real strain
    fb0 = m.force_terms()["bending"]
    for k in range(1, 30):
        th = 0.05 * k
        R = np.array([[math.cos(th), 0, math.sin(th)], [0, 1, 0], [-math.sin(th), 0, math.cos(th)]])
        m.set_positions(x @ R.T + [0.1 * k, 0.0, 0.0], dt=1.0)
        m.update_damage()
        terms = m.force_terms()
    assert np.all(m.d == 0.0) and m.Y_max.max() < 1e-13
    assert np.abs(terms["elastic"]).max() < 1e-12
    assert np.abs(terms["viscous"]).max() < 1e-12
    np.testing.assert_allclose(terms["bending"], fb0 @ R.T, atol=1e-12)


def test_move_checks_shape():
    x, t = octahedron_sphere(1)
    m = Membrane(x, t, get_law("neohookean"))
    with pytest.raises(ValueError, match="velocities"):
        m.move(np.zeros((3, 3)))


def test_config_from_toml_dict():
    cfg = build(MembraneConfig, {"law": "neohookean", "G_s": 2.0, "mesh": {"refinement": 2, "radius": 3.0},
                                 "damage": {"Y_D": 0.2, "k_p": 0.1}, "bending": {"k_c": 0.01}}, "membrane")
    m = Membrane.from_config(cfg)
    assert m.n_nodes == 66 and m.k_c == 0.01 and m.damage_params.Y_D == 0.2 and not m.has_viscosity
    assert m.radius == 3.0


@pytest.mark.parametrize("data,key", [
    ({"law": "hooke"}, "membrane.law"),
    ({"G_s": -1.0}, "membrane.G_s"),
    ({"mesh": {"refinement": 9}}, "membrane.mesh.refinement"),
    ({"damage": {"on_full": "explode"}}, "membrane.damage.on_full"),
    ({"viscosity": {"maxwell_time": 0.0}}, "membrane.viscosity.maxwell_time"),
    ({"bogus": 1}, "membrane.bogus"),
])
def test_config_errors_name_key(data, key):
    with pytest.raises(CaseError, match=key.replace(".", r"\.")):
        build(MembraneConfig, data, "membrane")


def test_viscosity_default_dilatational():
    cfg = build(MembraneConfig, {"viscosity": {"mu_s": 2.0}}, "membrane")
    assert cfg.viscosity.dilatational == 6.0


@pytest.mark.parametrize("abc", [(1.0, 1.0, 1.0), (1.3, 0.9, 0.7), (0.8, 1.0, 1.6)])
def test_diagnostics_ellipsoid(abc):
    """Ellipsoid x^2/a^2 + y^2/b^2 + z^2/c^2 = 1 (a scaled sphere mesh): D_XZ = (c - a)/(c + a)
    exactly from the extents; volume and area converge to 4/3 pi abc and Thomsen's formula... here
    the exact area from scipy's elliptic integrals (Legendre form)."""
    from scipy.special import ellipeinc, ellipkinc

    a, b, c = abc
    x, t = octahedron_sphere(5)
    y = x * np.array(abc) + [2.0, -1.0, 0.5]
    tx = taylor_xz(y, radius=1.0)
    assert tx["D_xz"] == pytest.approx((c - a) / (c + a), abs=1e-12)
    assert tx["height"] == pytest.approx(c, rel=1e-12)
    # the node extents: the sphere's nodes include its six poles
    assert (tx["x_min"], tx["x_max"]) == pytest.approx((2.0 - a, 2.0 + a), abs=1e-12)
    assert (tx["z_min"], tx["z_max"]) == pytest.approx((0.5 - c, 0.5 + c), abs=1e-12)
    assert volume(y, t) == pytest.approx(4 / 3 * np.pi * a * b * c, rel=2e-3)
    np.testing.assert_allclose(centroid(y, t), [2.0, -1.0, 0.5], atol=1e-12)
    s = sorted(abc, reverse=True)
    A, B, C = s
    if A - C < 1e-12:
        exact = 4 * np.pi * A**2
    else:
        phi = np.arccos(C / A)
        k2 = A**2 * (B**2 - C**2) / (B**2 * (A**2 - C**2))
        exact = 2 * np.pi * C**2 + 2 * np.pi * A * B / np.sin(phi) * (
            ellipeinc(phi, k2) * np.sin(phi) ** 2 + ellipkinc(phi, k2) * np.cos(phi) ** 2)
    assert area(y, t) == pytest.approx(exact, rel=2e-3)
